//! `railcal capture --lidar SPEC --rail SPEC --plan START:END:STEP (or --stops A,B,…)
//! --revolutions N --out S.json [--solve]`: the automated capture (move, settle, capture, save per stop)
//! with a one-line progress bar on stderr. `--lidar sim --rail sim` (the default) runs the
//! simulated rig; a run that stopped (unplugged device) continues when started again with
//! the same `--out`.
//!
//! Real devices run in real time: a serial lidar (`delta:`, `ld06:`, `rplidar:PORT[@BAUD]`,
//! `--mirror`, `--angle-offset-deg`) with a GRBL rail (`grbl:PORT[@BAUD]`, `--axis`,
//! `--feed`, `--coordinates`, `--min-mm/--max-mm` as `railcal rail`) or a manual one
//! (`manual`: the operator is prompted on stderr for each stop and answers on stdin,
//! Enter = at the target or the position typed in mm; end of input cancels). The plan is
//! checked against `--min-mm/--max-mm` before any port is opened, and the capture starts
//! once the controller is ready with a known position. The session records when the
//! capture began (`captured_utc`), the lidar's metadata (model, protocol, port and its
//! `/dev/serial/by-id` name `port_by_id`, baud, mounting, the identity an RPLIDAR or a
//! YDLIDAR reports: model code, firmware, hardware, serial number; the RPLIDAR's scan mode)
//! and the rail's (model, axis, port, `port_by_id`, baud, feed, limits, firmware).
//!
//! Exit codes: 2 bad input or an unusable port (missing, denied, busy, silent, no GRBL
//! answer; the message names the port); 1 a run that failed or was cancelled after it
//! started (the captured stops stay in `--out`).

use std::path::PathBuf;
use std::str::FromStr;
use std::sync::mpsc::{Receiver, TryRecvError};
use std::time::Duration;

use clap::{Args, Parser};

use super::rail::GrblArgs;
use super::{CliError, Output, interrupt};
use crate::device::lidar::revolution::Mounting;
use crate::device::port::Protocol;
use crate::device::rail::TravelLimits;
use crate::device::rig::{self, LidarChoice, RailChoice, RigChoice, RigError, SimChoice};
use crate::device::sequencer::{
    CaptureConfig, CapturePlan, Outcome, Phase, Progress, SequencerCommand, SequencerEvent,
    SequencerHandle, SweepPlan,
};
use crate::device::source::no_waker;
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
    /// YDLIDAR X2 / X4 / T-mini.
    Ydlidar,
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
                "{s:?}: expected sim or PROTO:PORT[@BAUD] with PROTO delta, ld06, rplidar or ydlidar"
            ));
        };
        let protocol = match proto {
            "delta" => LidarProtocol::Delta,
            "ld06" => LidarProtocol::Ld06,
            "rplidar" => LidarProtocol::Rplidar,
            "ydlidar" => LidarProtocol::Ydlidar,
            other => {
                return Err(format!(
                    "{other:?}: unknown lidar protocol; choose delta, ld06, rplidar, ydlidar or sim"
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

/// The ends of a sweep on the command line: `START:END` (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepRange {
    /// Where the first pass starts, mm.
    pub start_mm: f64,
    /// Where it ends, mm.
    pub end_mm: f64,
}

impl FromStr for SweepRange {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let num = |t: &str| {
            t.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("{s:?}: {t:?} is not a number"))
        };
        match s.split(':').collect::<Vec<_>>().as_slice() {
            [a, b] => Ok(Self {
                start_mm: num(a)?,
                end_mm: num(b)?,
            }),
            _ => Err(format!("{s:?}: expected START:END in mm, e.g. 0:300")),
        }
    }
}

/// Arguments of `railcal capture`.
#[derive(Debug, Args)]
pub struct CaptureArgs {
    /// The lidar: `sim`, or `delta:PORT[@BAUD]`, `ld06:PORT[@BAUD]`, `rplidar:PORT[@BAUD]`,
    /// `ydlidar:PORT[@BAUD]`.
    #[arg(long, default_value = "sim")]
    pub lidar: LidarSpec,
    /// The rail: `sim`, `manual` or `grbl:PORT[@BAUD]`.
    #[arg(long, default_value = "sim")]
    pub rail: RailSpec,
    /// Rail stops START:END:STEP, mm (END included when a whole number of steps away).
    #[arg(
        long,
        allow_hyphen_values = true,
        required_unless_present_any = ["stops", "continuous"]
    )]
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
    /// Continuous capture: the rail sweeps --sweep START:END --passes times (there and
    /// back) at --sweep-feed while the lidar spins; every revolution is kept with its
    /// returns' times and the rail's reports, and the solve calibrates the lidar–rail
    /// time offset too.
    #[arg(long, requires = "sweep", conflicts_with_all = ["plan", "stops", "revolutions"])]
    pub continuous: bool,
    /// Continuous capture: the ends of the sweep START:END, mm.
    #[arg(long, allow_hyphen_values = true, requires = "continuous")]
    pub sweep: Option<SweepRange>,
    /// Continuous capture: the feed, mm/min; a list F1,F2… sweeps there and back at each
    /// in turn (two feeds let the diagnostics tell backlash from latency).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "1200",
        requires = "continuous"
    )]
    pub sweep_feed: Vec<f64>,
    /// Continuous capture: traversals of the sweep (2 = there and back; 1 cannot tell
    /// the time offset apart, see `railcal capture --help`).
    #[arg(long, default_value_t = 2, requires = "continuous")]
    pub passes: usize,
    /// Continuous capture: recorded standing still before the first pass and after the
    /// last, s.
    #[arg(long, default_value_t = 0.5, requires = "continuous")]
    pub dwell_s: f64,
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
    /// Serial lidar: the unit is mounted upside down (angles mirrored).
    #[arg(long)]
    pub mirror: bool,
    /// Serial lidar: added to every angle (after mirroring), degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub angle_offset_deg: f64,
    /// RPLIDAR scan mode, by the device's name for it (e.g. Standard, Boost) or its id;
    /// default: the best mode the device offers.
    #[arg(long)]
    pub mode: Option<String>,
    /// GRBL rail (axis, feed, coordinates) and GRBL or manual rail (travel limits).
    #[command(flatten)]
    pub grbl: GrblArgs,
}

pub(super) fn parse_toward(s: &str) -> Result<RailToward, String> {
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

/// Runs `railcal capture`.
pub fn run(args: &CaptureArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let input = |s: String| CliError::input(s);
    if args.revolutions == 0 {
        return Err(input("--revolutions: must be >= 1".into()));
    }
    if let Some(r) = args.sphere_radius_mm
        && !(r.is_finite() && r > 0.0)
    {
        return Err(input(format!("--sphere-radius-mm {r}: must be > 0")));
    }
    let mut plan = match (&args.plan, &args.stops, &args.sweep) {
        (Some(r), _, _) => CapturePlan::from_range(r.start_mm, r.end_mm, r.step_mm)
            .map_err(|e| input(format!("--plan: {e}")))?,
        (None, Some(list), _) => CapturePlan {
            stops_mm: list.clone(),
            ..CapturePlan::default()
        },
        (None, None, Some(r)) if args.continuous => {
            let mut sweep =
                SweepPlan::new(r.start_mm, r.end_mm, args.sweep_feed.clone(), args.passes)
                    .map_err(|e| input(format!("--sweep: {e}")))?;
            sweep.dwell_s = args.dwell_s;
            CapturePlan::continuous(sweep)
        }
        _ => {
            return Err(input(
                "--plan, --stops or --continuous --sweep: required".into(),
            ));
        }
    };
    if args.continuous && matches!(args.rail, RailSpec::Manual) {
        return Err(input(
            "--continuous: a manual rail cannot sweep at a set feed; use --rail grbl:PORT or sim"
                .into(),
        ));
    }
    if let Some(note) = plan.sweep.as_ref().and_then(SweepPlan::offset_note) {
        writeln!(io.err, "railcal: warning: {note}").ok();
    }
    plan.revolutions_per_stop = args.revolutions;
    plan.settle_s = args.settle_s;
    plan.steady_tolerance_mm = args.steady_tolerance_mm;
    plan.validate().map_err(|e| input(e.to_string()))?;
    match (&args.lidar, &args.rail) {
        (LidarSpec::Sim, RailSpec::Manual | RailSpec::Grbl { .. }) => {
            return Err(input(
                "--lidar sim sees the simulated rig's scene: it needs --rail sim".into(),
            ));
        }
        (LidarSpec::Serial { port, .. }, RailSpec::Sim) => {
            return Err(input(format!(
                "--rail sim moves only the simulated lidar, not the lidar on {port}: use --rail grbl:PORT or --rail manual"
            )));
        }
        _ => {}
    }
    let choice = rig_choice(args)?;
    choice.check().map_err(|e| input(e.to_string()))?;
    // Everything checkable without the devices is checked before a port is opened.
    if let Some(limits) = choice.configured_limits() {
        check_plan(&plan, limits)?;
    }
    let rig = rig::connect(&choice, no_waker()).map_err(|e| match e {
        RigError::Input(m) => CliError::input(m),
        RigError::Device(m) => CliError::device(m),
    })?;
    if choice.configured_limits().is_none() {
        check_plan(&plan, rig.rail.limits())?;
    }
    for w in &rig.warnings {
        writeln!(io.err, "railcal: warning: {w}").ok();
    }
    let sphere_radius_mm = args.sphere_radius_mm.or(rig.sphere_radius_mm);
    let notes = format!("railcal capture: {}", rig.notes);
    let clock = rig.clock;
    let cfg = CaptureConfig {
        plan,
        out: args.out.clone(),
        sphere_radius_mm,
        rail_toward: args.rail_toward,
        notes: Some(notes),
        clock,
    };
    let handle = SequencerHandle::spawn(rig.lidar, rig.rail, cfg, no_waker())
        .map_err(|e| input(e.to_string()))?;
    let mut operator = Operator::default();
    let ctrl_c = interrupt::Watch::start();
    let mut interrupted = false;
    let mut progress = ProgressWriter {
        unit: if args.continuous { "pass" } else { "stop" },
        ..ProgressWriter::default()
    };
    let (outcome, stops_in_file) = loop {
        if let Some(answer) = operator.answer(io)
            && let Err(e) = handle.send(answer)
        {
            writeln!(io.err, "\nrailcal: answer not sent: {e}").ok();
        }
        if ctrl_c.interrupted() && !interrupted {
            // The stop being written is written whole (atomic replace); the one being
            // captured is abandoned and captured again on resuming.
            interrupted = true;
            writeln!(
                io.err,
                "\nrailcal: interrupted: keeping the stops already saved, stopping the rail"
            )
            .ok();
            if let Err(e) = handle.send(SequencerCommand::StopNow) {
                writeln!(io.err, "railcal: the stop was not sent: {e}").ok();
            }
        }
        match handle.recv_timeout(Duration::from_millis(100)) {
            Ok(SequencerEvent::OperatorPrompt { target_mm }) => operator.prompt(target_mm, io),
            Ok(SequencerEvent::Progress(p)) => {
                if p.phase != Phase::Moving {
                    operator.answered_mm = None;
                }
                progress.write(&p, clock.speed(), io);
            }
            Ok(SequencerEvent::Started {
                total,
                already_captured,
            }) if already_captured > 0 => {
                writeln!(
                    io.err,
                    "railcal: continuing {}: {already_captured} of {total} {}s already captured",
                    args.out.display(),
                    progress.unit
                )
                .ok();
            }
            Ok(SequencerEvent::Warning(w)) => {
                writeln!(io.err, "\nrailcal: warning: {w}").ok();
                operator.warned(&w, io);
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
    if io.err_is_terminal {
        writeln!(io.err).ok(); // end the redrawn progress line
    }
    handle.shutdown();
    // A continuous session holds one stop per revolution.
    let noun = if args.continuous {
        "revolutions"
    } else {
        "stops"
    };
    match outcome {
        Outcome::Completed => {
            writeln!(
                io.err,
                "railcal: captured {stops_in_file} {noun} into {}",
                args.out.display()
            )
            .ok();
        }
        Outcome::Cancelled if interrupted => {
            return Err(CliError::interrupted(format!(
                "interrupted; {stops_in_file} {noun} are in {}: run the same command again to resume",
                args.out.display()
            )));
        }
        Outcome::Cancelled => {
            return Err(CliError::device(format!(
                "capture cancelled; {stops_in_file} {noun} are in {}",
                args.out.display()
            )));
        }
        Outcome::Failed(why) => {
            return Err(CliError::device(format!(
                "capture stopped: {why} ({stops_in_file} {noun} are in {})",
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

/// Refuses a plan with a stop outside the rail's travel (before anything moves).
fn check_plan(plan: &CapturePlan, limits: TravelLimits) -> Result<(), CliError> {
    match plan.first_outside(limits) {
        Some(t) => Err(CliError::input(format!(
            "stop {t} mm is outside the rail's travel [{}, {}] mm (--min-mm/--max-mm)",
            limits.min_mm, limits.max_mm
        ))),
        None => Ok(()),
    }
}

/// The rig these arguments describe.
fn rig_choice(args: &CaptureArgs) -> Result<RigChoice, CliError> {
    let lidar = match &args.lidar {
        LidarSpec::Sim if args.mode.is_some() => {
            return Err(CliError::input(
                "--mode: scan modes are an RPLIDAR setting; the simulated lidar has none",
            ));
        }
        LidarSpec::Sim => LidarChoice::Sim,
        LidarSpec::Serial {
            protocol,
            port,
            baud,
        } => {
            let protocol = match protocol {
                LidarProtocol::Delta => Protocol::Delta,
                LidarProtocol::Ld06 => Protocol::Ld06,
                LidarProtocol::Rplidar => Protocol::Rplidar,
                LidarProtocol::Ydlidar => Protocol::Ydlidar,
            };
            LidarChoice::Serial {
                protocol,
                port: port.clone(),
                baud: *baud,
                mounting: Mounting {
                    mirrored: args.mirror,
                    angle_offset_deg: args.angle_offset_deg,
                },
                scan_mode: super::scan::scan_mode_choice(args.mode.as_deref(), protocol)?,
            }
        }
    };
    let rail = match &args.rail {
        RailSpec::Sim => RailChoice::Sim,
        RailSpec::Manual => RailChoice::Manual {
            limits: args.grbl.limits()?,
        },
        RailSpec::Grbl { port, baud } => RailChoice::Grbl {
            port: port.clone(),
            baud: baud.unwrap_or(115_200),
            config: args.grbl.config()?,
        },
    };
    Ok(RigChoice {
        lidar,
        rail,
        sim: SimChoice {
            speed: args.sim_speed,
            seed: args.sim_seed,
            direction: args.sim_direction,
        },
        rail_toward: args.rail_toward,
    })
}

/// The operator of a manual rail: prompted on stderr, answering on stdin (Enter: at the
/// target; a number: the position in mm). End of input cancels the capture.
#[derive(Default)]
struct Operator {
    lines: Option<Receiver<Option<String>>>,
    /// The open prompt's target.
    target_mm: Option<f64>,
    /// The last prompt answered with a position, until the rail moves on (a refused
    /// position gives a warning and the prompt stays open).
    answered_mm: Option<f64>,
}

impl Operator {
    fn prompt(&mut self, target_mm: f64, io: &mut Output<'_>) {
        self.target_mm = Some(target_mm);
        if self.lines.is_none() {
            let (tx, rx) = std::sync::mpsc::sync_channel(4);
            // Blocks on stdin; ends with the process (or at end of input).
            let spawned = std::thread::Builder::new()
                .name("stdin".into())
                .spawn(move || {
                    let stdin = std::io::stdin();
                    loop {
                        let mut line = String::new();
                        match stdin.read_line(&mut line) {
                            Ok(0) | Err(_) => {
                                tx.send(None).ok();
                                return;
                            }
                            Ok(_) => {
                                if tx.send(Some(line)).is_err() {
                                    return;
                                }
                            }
                        }
                    }
                });
            if spawned.is_ok() {
                self.lines = Some(rx);
            }
        }
        write!(
            io.err,
            "\nrailcal: move the rail to {target_mm} mm, then press Enter (or type where it is, mm): "
        )
        .ok();
        io.err.flush().ok();
    }

    /// A warning arrived: a refused position reopens the prompt.
    fn warned(&mut self, warning: &str, io: &mut Output<'_>) {
        if warning.contains("not accepted")
            && let Some(t) = self.answered_mm.take()
        {
            self.prompt(t, io);
        }
    }

    /// The operator's answer to the open prompt, if one arrived.
    fn answer(&mut self, io: &mut Output<'_>) -> Option<SequencerCommand> {
        let target = self.target_mm?;
        let rx = self.lines.as_ref()?;
        let line = match rx.try_recv() {
            Ok(Some(line)) => line,
            Ok(None) | Err(TryRecvError::Disconnected) => {
                self.target_mm = None;
                writeln!(io.err, "\nrailcal: end of input: cancelling").ok();
                return Some(SequencerCommand::Cancel);
            }
            Err(TryRecvError::Empty) => return None,
        };
        let text = line.trim();
        if text.is_empty() {
            self.target_mm = None;
            return Some(SequencerCommand::ConfirmRail(None));
        }
        match text.parse::<f64>() {
            Ok(p) if p.is_finite() => {
                self.target_mm = None;
                self.answered_mm = Some(target);
                Some(SequencerCommand::ConfirmRail(Some(p)))
            }
            _ => {
                write!(
                    io.err,
                    "railcal: {text:?} is not a position in mm; move the rail to {target} mm, then press Enter (or type where it is, mm): "
                )
                .ok();
                io.err.flush().ok();
                None
            }
        }
    }
}

/// Progress on stderr: one line redrawn in place on a terminal; elsewhere (a log, a pipe)
/// a plain line each time a stop is done, so a log holds no carriage-return redraws.
#[derive(Debug, Default)]
struct ProgressWriter {
    /// Stops (passes) done at the last plain line.
    logged_done: Option<usize>,
    /// What the plan counts: "stop" or "pass".
    unit: &'static str,
}

impl ProgressWriter {
    fn write(&mut self, p: &Progress, speed: f64, io: &mut Output<'_>) {
        if io.err_is_terminal {
            write!(io.err, "\r{}", progress_line(p, speed, self.unit)).ok();
        } else if self.logged_done != Some(p.done) {
            self.logged_done = Some(p.done);
            let line = progress_line(p, speed, self.unit);
            writeln!(io.err, "railcal: {}", line.trim_end()).ok();
        }
        io.err.flush().ok();
    }
}

/// `capture [########--------] stop 5 of 18  moving   ETA 12 s` (ETA in wall seconds:
/// clock seconds over the clock's `speed`).
fn progress_line(p: &Progress, speed: f64, unit: &str) -> String {
    const WIDTH: usize = 24;
    let filled = (p.done * WIDTH)
        .checked_div(p.total)
        .unwrap_or(0)
        .min(WIDTH);
    let bar: String = "#".repeat(filled) + &"-".repeat(WIDTH - filled);
    let phase = p.phase.as_str();
    let stop = p.current.map_or(p.done, |c| c + 1).min(p.total);
    let eta = p.eta_s.map_or_else(
        || "ETA --".to_owned(),
        |e| format!("ETA {:.0} s", (e / speed).max(0.0)),
    );
    format!(
        "capture [{bar}] {unit} {stop} of {}  {phase:<9} {eta:<12}",
        p.total
    )
}
