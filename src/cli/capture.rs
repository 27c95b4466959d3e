//! `railcal capture --lidar SPEC --rail SPEC --plan START:END:STEP (or --stops A,B,…)
//! --revolutions N --out S.json [--solve]`: the automated capture (move, settle, capture, save per stop)
//! with a one-line progress bar on stderr. `--lidar sim --rail sim` (the default) runs the
//! simulated rig; a run that stopped (unplugged device) continues when started again with
//! the same `--out`.

use std::path::PathBuf;
use std::str::FromStr;
use std::time::Duration;

use clap::{Args, Parser};

use super::{CliError, Output};
use crate::device::clock::Clock;
use crate::device::rail_driver::RailHandle;
use crate::device::sequencer::{
    CaptureConfig, CapturePlan, Outcome, Phase, Progress, SequencerEvent, SequencerHandle,
};
use crate::device::sim_rig::{SimRig, SimRigConfig};
use crate::device::source::{LidarHandle, no_waker};
use crate::model::RailToward;

/// A lidar on the command line: `sim`, or `PROTO:PORT[@BAUD]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LidarSpec {
    /// The simulated rig's lidar.
    Sim,
    /// A serial lidar.
    Serial {
        /// `delta` (Delta-2 family), `ld06` (LDROBOT family) or `rplidar`.
        protocol: LidarProtocol,
        /// The port path, e.g. `/dev/ttyUSB0`.
        port: String,
        /// The baud rate; `None` auto-detects or uses the protocol's default.
        baud: Option<u32>,
    },
}

/// Lidar protocols the CLI names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LidarProtocol {
    /// 3irobotix Delta-2A/2B/2D/2G.
    Delta,
    /// LDROBOT LD06/LD19/STL-19P/STL-27L.
    Ld06,
    /// Slamtec RPLIDAR.
    Rplidar,
}

/// A rail on the command line: `sim`, `manual` or `grbl:PORT[@BAUD]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RailSpec {
    /// The simulated rig's rail.
    Sim,
    /// Moved by hand, confirmed by the operator.
    Manual,
    /// A GRBL controller.
    Grbl {
        /// The port path.
        port: String,
        /// The baud rate (GRBL's default is 115200).
        baud: Option<u32>,
    },
}

fn split_port(spec: &str, rest: &str) -> Result<(String, Option<u32>), String> {
    let (port, baud) = match rest.rsplit_once('@') {
        Some((p, b)) => {
            let baud = b
                .parse::<u32>()
                .ok()
                .filter(|b| *b > 0)
                .ok_or_else(|| format!("{spec}: baud rate {b:?} is not a positive integer"))?;
            (p, Some(baud))
        }
        None => (rest, None),
    };
    if port.is_empty() {
        return Err(format!("{spec}: missing port, e.g. {spec}/dev/ttyUSB0"));
    }
    Ok((port.to_owned(), baud))
}

impl FromStr for LidarSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "sim" {
            return Ok(Self::Sim);
        }
        let Some((proto, rest)) = s.split_once(':') else {
            return Err(format!(
                "{s:?}: expected sim or PROTO:PORT[@BAUD] with PROTO delta, ld06 or rplidar"
            ));
        };
        let protocol = match proto {
            "delta" => LidarProtocol::Delta,
            "ld06" => LidarProtocol::Ld06,
            "rplidar" => LidarProtocol::Rplidar,
            other => {
                return Err(format!(
                    "{other:?}: unknown lidar protocol; choose delta, ld06, rplidar or sim"
                ));
            }
        };
        let (port, baud) = split_port(&format!("{proto}:"), rest)?;
        Ok(Self::Serial {
            protocol,
            port,
            baud,
        })
    }
}

impl FromStr for RailSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "sim" => return Ok(Self::Sim),
            "manual" => return Ok(Self::Manual),
            _ => {}
        }
        match s.split_once(':') {
            Some(("grbl", rest)) => {
                let (port, baud) = split_port("grbl:", rest)?;
                Ok(Self::Grbl { port, baud })
            }
            _ => Err(format!("{s:?}: expected sim, manual or grbl:PORT[@BAUD]")),
        }
    }
}

/// A plan on the command line: `START:END:STEP` (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanRange {
    /// First stop, mm.
    pub start_mm: f64,
    /// Last stop, mm.
    pub end_mm: f64,
    /// Step, mm (> 0).
    pub step_mm: f64,
}

impl FromStr for PlanRange {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let parts: Vec<&str> = s.split(':').map(str::trim).collect();
        let [a, b, c] = parts.as_slice() else {
            return Err(format!(
                "{s:?}: expected START:END:STEP in mm, e.g. 0:170:5"
            ));
        };
        let num = |t: &str| {
            t.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("{s:?}: {t:?} is not a number"))
        };
        let r = Self {
            start_mm: num(a)?,
            end_mm: num(b)?,
            step_mm: num(c)?,
        };
        CapturePlan::from_range(r.start_mm, r.end_mm, r.step_mm).map_err(|e| e.to_string())?;
        Ok(r)
    }
}

/// Arguments of `railcal capture`.
#[derive(Debug, Args)]
pub struct CaptureArgs {
    /// The lidar: `sim`, or `delta:PORT[@BAUD]`, `ld06:PORT[@BAUD]`, `rplidar:PORT[@BAUD]`.
    #[arg(long, default_value = "sim")]
    pub lidar: LidarSpec,
    /// The rail: `sim`, `manual` or `grbl:PORT[@BAUD]`.
    #[arg(long, default_value = "sim")]
    pub rail: RailSpec,
    /// Rail stops START:END:STEP, mm (END included when a whole number of steps away).
    #[arg(long, allow_hyphen_values = true, required_unless_present = "stops")]
    pub plan: Option<PlanRange>,
    /// Rail stops as an explicit list instead of --plan: A,B,C… mm, in capture order.
    #[arg(
        long,
        allow_hyphen_values = true,
        value_delimiter = ',',
        conflicts_with = "plan"
    )]
    pub stops: Option<Vec<f64>>,
    /// Complete revolutions recorded per stop.
    #[arg(long, default_value_t = 1)]
    pub revolutions: usize,
    /// The session file: created, or continued when it exists (stops already in it are
    /// skipped).
    #[arg(long)]
    pub out: PathBuf,
    /// Solve the session when the capture completes (as `railcal solve OUT`).
    #[arg(long)]
    pub solve: bool,
    /// Wait after each move before the settle guard, s.
    #[arg(long, default_value_t = CapturePlan::default().settle_s)]
    pub settle_s: f64,
    /// Settle guard: scans are steady when the median |Δrange| between consecutive
    /// revolutions is below this, mm.
    #[arg(long, default_value_t = CapturePlan::default().steady_tolerance_mm)]
    pub steady_tolerance_mm: f64,
    /// Radius of the calibration sphere written to the session, mm (default for the
    /// simulated rig: its ball's radius).
    #[arg(long)]
    pub sphere_radius_mm: Option<f64>,
    /// Which side of the scan plane increasing rail_mm moves the lidar toward: +z or -z.
    #[arg(long, default_value = "+z", value_parser = parse_toward)]
    pub rail_toward: RailToward,
    /// Simulated rig: run this many times faster than real time.
    #[arg(long, default_value_t = 1.0)]
    pub sim_speed: f64,
    /// Simulated rig: the true direction v as VX,VY,VZ (normalised).
    #[arg(long, allow_hyphen_values = true, value_parser = parse_vec3)]
    pub sim_direction: Option<[f64; 3]>,
    /// Simulated rig: noise seed.
    #[arg(long, default_value_t = 1)]
    pub sim_seed: u64,
}

fn parse_toward(s: &str) -> Result<RailToward, String> {
    match s {
        "+z" => Ok(RailToward::PlusZ),
        "-z" => Ok(RailToward::MinusZ),
        _ => Err(format!("{s:?}: expected +z or -z")),
    }
}

fn parse_vec3(s: &str) -> Result<[f64; 3], String> {
    let v: Result<Vec<f64>, _> = s.split(',').map(|t| t.trim().parse::<f64>()).collect();
    match v.as_deref() {
        Ok([x, y, z]) if x.is_finite() && y.is_finite() && z.is_finite() => Ok([*x, *y, *z]),
        _ => Err(format!("{s:?}: expected VX,VY,VZ")),
    }
}

const NOT_BUILT: &str =
    "is not available yet in this build (the serial-port drivers are not merged); use sim";

/// Runs `railcal capture`.
pub fn run(args: &CaptureArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let input = |s: String| CliError::Input(s);
    if let LidarSpec::Serial { port, .. } = &args.lidar {
        return Err(input(format!("--lidar on {port} {NOT_BUILT}")));
    }
    match &args.rail {
        RailSpec::Sim => {}
        RailSpec::Manual => return Err(input(format!("--rail manual {NOT_BUILT}"))),
        RailSpec::Grbl { port, .. } => {
            return Err(input(format!("--rail grbl:{port} {NOT_BUILT}")));
        }
    }
    if args.revolutions == 0 {
        return Err(input("--revolutions: must be >= 1".into()));
    }
    if !(args.sim_speed.is_finite() && args.sim_speed > 0.0 && args.sim_speed <= 1000.0) {
        return Err(input(format!(
            "--sim-speed {}: must be in (0, 1000]",
            args.sim_speed
        )));
    }
    let clock = Clock::scaled(args.sim_speed);
    let mut rig_cfg = SimRigConfig::default().with_clock(clock);
    rig_cfg.seed = args.sim_seed;
    rig_cfg.sim.rail_toward = args.rail_toward;
    if let Some(v) = args.sim_direction {
        rig_cfg = rig_cfg.with_direction(v);
    } else if args.rail_toward == RailToward::MinusZ {
        let v = rig_cfg.sim.direction;
        rig_cfg = rig_cfg.with_direction([v[0], v[1], -v[2]]);
    }
    let rig = SimRig::new(&rig_cfg).map_err(|e| input(format!("simulated rig: {e}")))?;
    let sphere_radius_mm = match args.sphere_radius_mm {
        Some(r) if r.is_finite() && r > 0.0 => Some(r),
        Some(r) => return Err(input(format!("--sphere-radius-mm {r}: must be > 0"))),
        None => rig_cfg.sim.written_sphere_radius_mm(),
    };
    let mut plan = match (&args.plan, &args.stops) {
        (Some(r), _) => CapturePlan::from_range(r.start_mm, r.end_mm, r.step_mm)
            .map_err(|e| input(format!("--plan: {e}")))?,
        (None, Some(list)) => CapturePlan {
            stops_mm: list.clone(),
            ..CapturePlan::default()
        },
        (None, None) => return Err(input("--plan or --stops: required".into())),
    };
    plan.revolutions_per_stop = args.revolutions;
    plan.settle_s = args.settle_s;
    plan.steady_tolerance_mm = args.steady_tolerance_mm;
    plan.validate().map_err(|e| input(e.to_string()))?;
    let limits = crate::device::rail::RailLogic::limits(&rig.rail);
    if let Some(t) = plan.stops_mm.iter().find(|t| !limits.contains(**t)) {
        return Err(input(format!(
            "stop {t} mm is outside the rail's travel [{}, {}] mm",
            limits.min_mm, limits.max_mm
        )));
    }
    let lidar = LidarHandle::spawn(rig.lidar, no_waker())
        .map_err(|e| input(format!("starting the lidar thread: {e}")))?;
    let rail = RailHandle::spawn(rig.rail, no_waker())
        .map_err(|e| input(format!("starting the rail thread: {e}")))?;
    let cfg = CaptureConfig {
        plan,
        out: args.out.clone(),
        sphere_radius_mm,
        rail_toward: args.rail_toward,
        notes: Some(format!(
            "railcal capture --lidar sim --rail sim (seed {}, true v {:?})",
            args.sim_seed,
            rig_cfg.true_direction().unwrap_or(rig_cfg.sim.direction)
        )),
        clock,
    };
    let handle =
        SequencerHandle::spawn(lidar, rail, cfg, no_waker()).map_err(|e| input(e.to_string()))?;
    let (outcome, stops_in_file) = loop {
        match handle.recv_timeout(Duration::from_millis(100)) {
            Ok(SequencerEvent::Progress(p)) => {
                write!(io.err, "\r{}", progress_line(&p, clock.speed())).ok();
                io.err.flush().ok();
            }
            Ok(SequencerEvent::Started {
                total,
                already_captured,
            }) if already_captured > 0 => {
                writeln!(
                    io.err,
                    "railcal: continuing {}: {already_captured} of {total} stops already captured",
                    args.out.display()
                )
                .ok();
            }
            Ok(SequencerEvent::Warning(w)) => {
                writeln!(io.err, "\nrailcal: warning: {w}").ok();
            }
            Ok(SequencerEvent::Finished {
                outcome,
                stops_in_file,
            }) => break (outcome, stops_in_file),
            Ok(_) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                break (
                    Outcome::Failed("the capture thread ended without a result".into()),
                    0,
                );
            }
        }
    };
    writeln!(io.err).ok();
    drop(handle);
    match outcome {
        Outcome::Completed => {
            writeln!(
                io.err,
                "railcal: captured {stops_in_file} stops into {}",
                args.out.display()
            )
            .ok();
        }
        Outcome::Cancelled => {
            return Err(input(format!(
                "capture cancelled; {stops_in_file} stops are in {}",
                args.out.display()
            )));
        }
        Outcome::Failed(why) => {
            return Err(input(format!(
                "capture stopped: {why} ({stops_in_file} stops are in {})",
                args.out.display()
            )));
        }
    }
    if args.solve {
        let path = args.out.to_string_lossy().into_owned();
        let cli = super::Cli::try_parse_from(["railcal", "solve", path.as_str()])
            .map_err(|e| input(format!("--solve: {e}")))?;
        if let Some(super::Command::Solve(solve_args)) = cli.command {
            return super::solve::run(&solve_args, io);
        }
    }
    Ok(())
}

/// `capture [########--------] stop 5 of 18  moving   ETA 12 s` (ETA in wall seconds:
/// clock seconds over the clock's `speed`).
fn progress_line(p: &Progress, speed: f64) -> String {
    const WIDTH: usize = 24;
    let filled = (p.done * WIDTH)
        .checked_div(p.total)
        .unwrap_or(0)
        .min(WIDTH);
    let bar: String = "#".repeat(filled) + &"-".repeat(WIDTH - filled);
    let phase = match p.phase {
        Phase::Moving => "moving",
        Phase::Settling => "settling",
        Phase::Capturing => "capturing",
        Phase::Paused => "paused",
        Phase::Done => "done",
    };
    let stop = p.current.map_or(p.done, |c| c + 1).min(p.total);
    let eta = p.eta_s.map_or_else(
        || "ETA --".to_owned(),
        |e| format!("ETA {:.0} s", (e / speed).max(0.0)),
    );
    format!(
        "capture [{bar}] stop {stop} of {}  {phase:<9} {eta:<12}",
        p.total
    )
}
