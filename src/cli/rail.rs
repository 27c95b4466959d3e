//! `railcal rail --rail grbl:PORT[@BAUD] [--axis Z] [--feed F] [--min-mm A --max-mm B]
//! status|home|move MM|jog MM`: drives the GRBL rail logic over a serial port (or any
//! pseudo-terminal).
//!
//! The loop is the thin one the controller asks for: poll the logic (status requests,
//! queued lines, timers) and write what it wants sent, read a chunk with a short timeout
//! and feed it with the time, handle events. `jog MM` moves by MM from the current
//! position (with the same travel-limit check as `move`).
//!
//! Exit codes: 0 done; 1 the rail failed (alarm, rejected command, stopped short,
//! timeout), with the alarm or error code in words; 2 bad input, or no usable link (port
//! missing, denied or busy, no GRBL answer, disconnected).

use std::time::{Duration, Instant};

use clap::{Args, Subcommand};

use super::{CliError, Output, write_report};
use crate::device::port::{DeviceSpec, PortError, Protocol, SerialLink};
use crate::device::rail::grbl::{Axis, Coordinates};
use crate::device::rail::{
    GrblConfig, GrblRail, RailError, RailEvent, RailLogic, RailState, TravelLimits,
};

/// Arguments of `railcal rail`.
#[derive(Debug, Args)]
pub struct RailArgs {
    /// The controller: `grbl:PORT` or `grbl:PORT@BAUD` (default 115200).
    #[arg(long)]
    pub rail: String,
    /// Axis, feed, travel limits and coordinates.
    #[command(flatten)]
    pub grbl: GrblArgs,
    /// What to do.
    #[command(subcommand)]
    pub action: RailAction,
}

/// The GRBL rail options shared by `railcal rail` and `railcal capture`.
#[derive(Debug, Clone, Args)]
pub struct GrblArgs {
    /// The rail's axis letter.
    #[arg(long, default_value = "Z")]
    pub axis: String,
    /// Feed rate for moves, mm/min.
    #[arg(long, default_value_t = 600.0)]
    pub feed: f64,
    /// Lowest position any command may reach, mm.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub min_mm: f64,
    /// Highest position any command may reach, mm.
    #[arg(long, default_value_t = 1000.0, allow_hyphen_values = true)]
    pub max_mm: f64,
    /// Coordinates of targets and positions: `machine` (MPos, what GRBL reports by
    /// default) or `work` (WPos = MPos − WCO; the first WCO may take ~2 s to arrive).
    #[arg(long, value_enum, default_value_t = CoordinatesArg::Machine)]
    pub coordinates: CoordinatesArg,
}

impl GrblArgs {
    /// The travel limits `--min-mm/--max-mm`.
    ///
    /// # Errors
    /// Invalid limits (input error).
    pub fn limits(&self) -> Result<TravelLimits, CliError> {
        TravelLimits::new(self.min_mm, self.max_mm)
            .map_err(|e| CliError::input_from("--min-mm/--max-mm", e))
    }

    /// The GRBL configuration these options describe.
    ///
    /// # Errors
    /// A bad axis letter, limits or feed (input error).
    pub fn config(&self) -> Result<GrblConfig, CliError> {
        let axis = self
            .axis
            .chars()
            .next()
            .filter(|_| self.axis.chars().count() == 1)
            .and_then(|c| Axis::from_letter(c.to_ascii_uppercase()))
            .ok_or_else(|| CliError::input(format!("--axis {}: one of X Y Z A B C", self.axis)))?;
        let cfg = GrblConfig {
            axis,
            feed_mm_per_min: self.feed,
            limits: self.limits()?,
            coordinates: match self.coordinates {
                CoordinatesArg::Machine => Coordinates::Machine,
                CoordinatesArg::Work => Coordinates::Work,
            },
            ..GrblConfig::default()
        };
        Ok(cfg)
    }
}

/// `--coordinates`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CoordinatesArg {
    /// Machine coordinates (MPos).
    Machine,
    /// Work coordinates (WPos).
    Work,
}

/// What `railcal rail` does.
#[derive(Debug, Subcommand)]
pub enum RailAction {
    /// Print the state and position.
    Status,
    /// Run the homing cycle ($H).
    Home,
    /// Move to an absolute position, mm (work coordinates).
    Move {
        /// Target, mm.
        #[arg(allow_hyphen_values = true)]
        mm: f64,
    },
    /// Move by a distance from the current position, mm.
    Jog {
        /// Distance, mm (negative: backwards).
        #[arg(allow_hyphen_values = true)]
        mm: f64,
    },
}

/// The longest any one command may take before we give up (the controller's own
/// timeouts normally fire first).
const HARD_CAP: Duration = Duration::from_secs(300);

/// A rail failure (exit code 1).
fn failed(msg: String) -> CliError {
    CliError::device(msg)
}

/// The GRBL logic over a serial link.
struct Rig {
    link: SerialLink,
    rail: GrblRail,
    t0: Instant,
    buf: Vec<u8>,
    firmware: Option<String>,
}

impl Rig {
    fn now_s(&self) -> f64 {
        self.t0.elapsed().as_secs_f64()
    }

    /// One turn of the loop.
    fn pump(&mut self) -> Result<(), CliError> {
        let out = self.rail.poll(self.now_s());
        if !out.is_empty() {
            self.link.write_bytes(&out).map_err(link_lost)?;
        }
        let n = self
            .link
            .read_timeout(&mut self.buf, Duration::from_millis(10))
            .map_err(link_lost)?;
        if n > 0 {
            let now = self.now_s();
            self.rail
                .on_bytes(self.buf.get(..n).unwrap_or_default(), now);
        }
        Ok(())
    }

    /// Pumps until `f` decides, or the deadline passes.
    fn wait_for<T>(
        &mut self,
        what: &str,
        cap: Duration,
        mut f: impl FnMut(&RailEvent, &GrblRail) -> Option<Result<T, CliError>>,
        mut ready: impl FnMut(&GrblRail) -> Option<T>,
    ) -> Result<T, CliError> {
        let deadline = Instant::now() + cap;
        loop {
            self.pump()?;
            while let Some(ev) = RailLogic::next_event(&mut self.rail) {
                if let RailEvent::Connected { firmware } = &ev {
                    self.firmware = Some(firmware.clone());
                }
                if let Some(r) = f(&ev, &self.rail) {
                    return r;
                }
            }
            if let Some(t) = ready(&self.rail) {
                return Ok(t);
            }
            if Instant::now() >= deadline {
                return Err(failed(format!(
                    "{what} did not finish within {:.0} s on {}",
                    cap.as_secs_f64(),
                    self.link.name()
                )));
            }
        }
    }
}

fn link_lost(e: PortError) -> CliError {
    CliError::Input(super::Failure::from_error(e))
}

/// Maps a refused command: bad targets are input errors, everything else a rail failure.
fn refused(e: RailError, port: &str) -> CliError {
    match e {
        RailError::OutOfTravel { .. } | RailError::InvalidTarget { .. } => {
            CliError::Input(super::Failure::from_error(e))
        }
        RailError::NotConnected | RailError::Disconnected => {
            CliError::input(format!("{e} ({port})"))
        }
        other => failed(format!("{other} ({port})")),
    }
}

/// Events that end any wait with a failure.
fn failure_event(ev: &RailEvent, port: &str) -> Option<CliError> {
    match ev {
        RailEvent::Alarm { code, message } => Some(failed(format!(
            "the controller raised ALARM:{code}: {message} ({port})"
        ))),
        RailEvent::Error(
            e @ (RailError::NoBanner { .. } | RailError::NoStatus { .. } | RailError::Disconnected),
        ) => Some(CliError::input(format!("{e} ({port})"))),
        RailEvent::Error(e) => Some(failed(format!("{e} ({port})"))),
        _ => None,
    }
}

/// Runs `railcal rail`.
pub fn run(args: &RailArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let spec = DeviceSpec::parse(&args.rail).map_err(|e| CliError::input(format!("--rail {e}")))?;
    if spec.protocol != Protocol::Grbl {
        return Err(CliError::input(format!(
            "--rail {}: only grbl:PORT is supported here",
            args.rail
        )));
    }
    let cfg = args.grbl.config()?;
    let (axis, limits) = (cfg.axis, cfg.limits);
    let rail = GrblRail::new(cfg).map_err(|e| CliError::Input(super::Failure::from_error(e)))?;
    // Out-of-travel absolute targets are refused before the port is even opened.
    if let RailAction::Move { mm } = args.action {
        limits
            .check(mm)
            .map_err(|e| CliError::Input(super::Failure::from_error(e)))?;
    }
    let baud = spec.baud.unwrap_or(115_200);
    let link = SerialLink::open(&spec.port, baud)
        .map_err(|e| CliError::Input(super::Failure::from_error(e)))?;
    let port = spec.port.clone();
    let mut rig = Rig {
        link,
        rail,
        t0: Instant::now(),
        buf: vec![0; 512],
        firmware: None,
    };
    rig.rail.connect();
    let state = rig.wait_for(
        "connecting",
        Duration::from_secs(10),
        |ev, _| {
            failure_event(ev, &port)
                .filter(|_| !matches!(ev, RailEvent::Alarm { .. }))
                .map(Err)
        },
        |r| {
            // Ready, and the position known (work coordinates need a WCO report first).
            let s = RailLogic::state(r);
            let ready = !matches!(s, RailState::Connecting | RailState::Disconnected);
            (ready && (RailLogic::position_mm(r).is_some() || s == RailState::Alarm)).then_some(s)
        },
    )?;
    let text = match args.action {
        RailAction::Status => {
            // One more status report for a fresh position.
            let position = RailLogic::position_mm(&rig.rail);
            format!(
                "{port}: {} {state}, {} at {} mm{}\n",
                rig.firmware.as_deref().unwrap_or("GRBL"),
                axis.letter(),
                position.map_or_else(|| "?".to_owned(), |p| format!("{p:.3}")),
                rig.rail
                    .machine_position_mm()
                    .map_or_else(String::new, |m| format!(" (machine {m:.3} mm)"))
            )
        }
        RailAction::Home => {
            RailLogic::home(&mut rig.rail).map_err(|e| refused(e, &port))?;
            rig.wait_for(
                "homing",
                HARD_CAP,
                |ev, _| match ev {
                    RailEvent::Homed => Some(Ok(())),
                    other => failure_event(other, &port).map(Err),
                },
                |_| None,
            )?;
            // The position from before homing is stale: wait for the next status report.
            let position = rig.wait_for(
                "reading the position after homing",
                Duration::from_secs(3),
                |ev, _| match ev {
                    RailEvent::Position { position_mm, .. } => Some(Ok(*position_mm)),
                    other => failure_event(other, &port).map(Err),
                },
                |_| None,
            )?;
            format!("{port}: homed, {} at {position:.3} mm\n", axis.letter())
        }
        RailAction::Move { mm } => do_move(&mut rig, mm, &port, axis)?,
        RailAction::Jog { mm } => {
            let Some(p) = RailLogic::position_mm(&rig.rail) else {
                return Err(failed(format!(
                    "the controller reported no position on {port}; cannot jog relative to it"
                )));
            };
            let target = p + mm;
            limits
                .check(target)
                .map_err(|e| CliError::input(format!("jog {mm} mm from {p:.3} mm: {e}")))?;
            do_move(&mut rig, target, &port, axis)?
        }
    };
    if state == RailState::Alarm && matches!(args.action, RailAction::Status) {
        writeln!(
            io.err,
            "railcal: warning: the controller is in alarm: unlock ($X) or home before moving"
        )
        .ok();
    }
    write_report(io, &text)
}

fn do_move(rig: &mut Rig, target: f64, port: &str, axis: Axis) -> Result<String, CliError> {
    RailLogic::move_to(&mut rig.rail, target).map_err(|e| refused(e, port))?;
    let position = rig.wait_for(
        &format!("the move to {target} mm"),
        HARD_CAP,
        |ev, _| match ev {
            RailEvent::MoveDone { position_mm, .. } => Some(Ok(*position_mm)),
            RailEvent::MoveFailed { error, .. } => Some(Err(
                match failure_event(&RailEvent::Error(error.clone()), port) {
                    Some(e) => e,
                    None => failed(format!("the move to {target} mm failed: {error} ({port})")),
                },
            )),
            other => failure_event(other, port).map(Err),
        },
        |_| None,
    )?;
    Ok(format!(
        "{port}: moved, {} at {position:.3} mm\n",
        axis.letter()
    ))
}
