//! Rail controllers: the GRBL 1.1 protocol, and a manual rail moved by the operator.
//!
//! Everything here is sans-IO: no port, no thread, no clock. A controller is fed what it
//! receives (with a monotonic time in seconds passed in by the caller), says what to send,
//! and reports [`RailEvent`]s. The threaded driver, which owns the port, is a thin loop on
//! top (not in this module).
//!
//! - [`grbl`]: the GRBL 1.1 wire protocol (pure encoder, line splitter, line parser, error
//!   and alarm code tables), also covering grblHAL and FluidNC lines.
//! - [`controller`]: [`GrblRail`], the GRBL rail logic (connect, unlock, home, moves that
//!   are refused before anything is sent when out of travel, "really stopped" detection,
//!   feed hold / resume, timeouts).
//! - [`grbl_emulator`]: [`GrblEmulator`], a sans-IO GRBL 1.1 firmware emulator for tests.
//! - [`manual`]: [`ManualRail`], the operator moves the rail by hand and confirms.
//! - [`emulated`]: [`EmulatedGrblRail`], a `GrblRail` wired in-process to the emulator: a
//!   simulated rail through the real protocol path.
//!
//! All rails speak the same vocabulary ([`RailState`], [`RailEvent`], [`RailError`]) and
//! implement [`RailLogic`], so the capture sequencer can drive any of them. Positions are
//! in mm along the rail, in the controller's configured coordinate space.

pub mod controller;
pub mod emulated;
pub mod grbl;
pub mod grbl_emulator;
pub mod manual;

pub use controller::{GrblConfig, GrblRail, MoveCommand, StopMode};
pub use emulated::EmulatedGrblRail;
pub use grbl::{Axis, Coordinates, HomingCycle};
pub use grbl_emulator::{EmulatorConfig, GrblEmulator};
pub use manual::ManualRail;

/// Travel limits no command may exceed, in mm (inclusive at both ends).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TravelLimits {
    /// Lowest allowed target, mm.
    pub min_mm: f64,
    /// Highest allowed target, mm.
    pub max_mm: f64,
}

impl TravelLimits {
    /// Limits `[min_mm, max_mm]`.
    ///
    /// # Errors
    /// [`RailError::InvalidLimits`] when either bound is not finite or `min_mm > max_mm`.
    pub fn new(min_mm: f64, max_mm: f64) -> Result<Self, RailError> {
        if !min_mm.is_finite() || !max_mm.is_finite() || min_mm > max_mm {
            return Err(RailError::InvalidLimits { min_mm, max_mm });
        }
        Ok(Self { min_mm, max_mm })
    }

    /// Whether `target_mm` is finite and inside the limits.
    #[must_use]
    pub fn contains(&self, target_mm: f64) -> bool {
        target_mm.is_finite() && target_mm >= self.min_mm && target_mm <= self.max_mm
    }

    /// Checks a target before anything is sent.
    ///
    /// # Errors
    /// [`RailError::InvalidTarget`] for a non-finite target, [`RailError::OutOfTravel`]
    /// for one outside the limits.
    pub fn check(&self, target_mm: f64) -> Result<(), RailError> {
        if !target_mm.is_finite() {
            return Err(RailError::InvalidTarget { target_mm });
        }
        if !self.contains(target_mm) {
            return Err(RailError::OutOfTravel {
                target_mm,
                min_mm: self.min_mm,
                max_mm: self.max_mm,
            });
        }
        Ok(())
    }
}

/// What a rail is doing, as the rest of the program sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RailState {
    /// No link (never connected, port closed, or the controller went silent).
    Disconnected,
    /// Waiting for the controller to introduce itself (banner or first status report).
    Connecting,
    /// Running a homing cycle.
    Homing,
    /// Stopped and ready for a move.
    Idle,
    /// A move is under way (for a manual rail: waiting for the operator).
    Moving,
    /// Feed hold: stopping or stopped mid-move; `resume` continues the move.
    Hold,
    /// The controller is in alarm: nothing moves until it is unlocked, homed or reset.
    Alarm,
}

impl RailState {
    /// A short lowercase name (`"idle"`, `"moving"` …) for logs and the UI.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Disconnected => "disconnected",
            Self::Connecting => "connecting",
            Self::Homing => "homing",
            Self::Idle => "idle",
            Self::Moving => "moving",
            Self::Hold => "hold",
            Self::Alarm => "alarm",
        }
    }
}

impl std::fmt::Display for RailState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What a rail reports.
#[derive(Debug, Clone, PartialEq)]
pub enum RailEvent {
    /// The controller introduced itself; `firmware` is its banner (or a note that it was
    /// found already running).
    Connected {
        /// The banner text, e.g. `Grbl 1.1h ['$' for help]`.
        firmware: String,
    },
    /// The state changed (sent once per change).
    State(RailState),
    /// A fresh position reading, mm.
    Position {
        /// Position along the rail, mm, in the configured coordinate space.
        position_mm: f64,
        /// When the report was received, in seconds of the rail's [`Clock`](crate::device::clock::Clock)
        /// (for GRBL: when its bytes were read). A continuous capture builds its rail track
        /// from these. `None` where the rail has no clock (a manual rail).
        received_s: Option<f64>,
    },
    /// The controller accepted a move (GRBL answered `ok`; it has been planned, not done).
    MoveAccepted {
        /// The commanded target, mm.
        target_mm: f64,
    },
    /// The rail has really stopped at the target: the controller reported Idle at the
    /// target (within the tolerance) after accepting the move, or the operator confirmed.
    MoveDone {
        /// The commanded target, mm.
        target_mm: f64,
        /// The position reported when stopped, mm.
        position_mm: f64,
    },
    /// A move did not complete.
    MoveFailed {
        /// The commanded target, mm.
        target_mm: f64,
        /// Why.
        error: RailError,
    },
    /// A homing cycle completed.
    Homed,
    /// The controller raised an alarm.
    Alarm {
        /// The alarm number (`ALARM:N`).
        code: u16,
        /// What it means and what to do.
        message: String,
    },
    /// An informational message from the controller (`[MSG:…]`), verbatim.
    Message(String),
    /// Manual rail: the operator should move the rail to `target_mm` and confirm.
    AwaitingOperator {
        /// Where the operator should put the rail, mm.
        target_mm: f64,
    },
    /// A failure not tied to a move (timeouts, disconnects, rejected commands).
    Error(RailError),
}

impl RailEvent {
    /// (received_s, position_mm) of a position report stamped on receipt; `None` for any
    /// other event or an unstamped report. What a continuous capture's track is made of.
    #[must_use]
    pub fn stamped_position(&self) -> Option<(f64, f64)> {
        match self {
            RailEvent::Position {
                position_mm,
                received_s: Some(s),
            } => Some((*s, *position_mm)),
            _ => None,
        }
    }
}

/// Why a rail command was refused or failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RailError {
    /// Travel limits that are not finite or have min > max.
    #[error("invalid travel limits [{min_mm}, {max_mm}] mm: need finite min <= max")]
    InvalidLimits {
        /// The lower bound given.
        min_mm: f64,
        /// The upper bound given.
        max_mm: f64,
    },
    /// A target that is not a finite number.
    #[error("invalid target {target_mm} mm: not a finite number; nothing was sent")]
    InvalidTarget {
        /// The target given.
        target_mm: f64,
    },
    /// A target outside the configured travel limits; nothing was sent.
    #[error(
        "target {target_mm} mm is outside the travel limits [{min_mm}, {max_mm}] mm; nothing was sent"
    )]
    OutOfTravel {
        /// The target given.
        target_mm: f64,
        /// The configured lower limit.
        min_mm: f64,
        /// The configured upper limit.
        max_mm: f64,
    },
    /// A configuration value that cannot work.
    #[error("invalid rail configuration: {0}")]
    InvalidConfig(String),
    /// The rail is not connected.
    #[error("the rail is not connected")]
    NotConnected,
    /// The rail is busy with another command or in a state that forbids this one.
    #[error("the rail is busy ({state}): {doing}")]
    Busy {
        /// The state at the time.
        state: RailState,
        /// What it is doing, e.g. "a move to 12.5 mm is in progress".
        doing: String,
    },
    /// The rail is in alarm; it must be unlocked, homed or reset first.
    #[error("alarm {code}: {message}")]
    Alarm {
        /// The alarm number.
        code: u16,
        /// What it means and what to do.
        message: String,
    },
    /// The rail is in alarm for a reason we did not see (e.g. at power-up).
    #[error(
        "the controller is in alarm: unlock ($X) or home ($H) first (homing is needed after power-up when enabled)"
    )]
    Locked,
    /// The controller rejected a command line with `error:N`.
    #[error("the controller rejected `{command}` with error:{code}: {message}")]
    Rejected {
        /// The line sent (without the newline).
        command: String,
        /// The error number.
        code: u16,
        /// What it means.
        message: String,
    },
    /// Nothing that looks like a banner or status report arrived.
    #[error(
        "no answer from the controller within {after_s:.1} s (no GRBL banner or status report, even after a soft reset): is this the right port and baud rate, and is it powered?"
    )]
    NoBanner {
        /// How long we waited in all, s.
        after_s: f64,
    },
    /// A command line got neither `ok` nor `error`.
    #[error("no ok/error for `{command}` within {after_s:.1} s")]
    NoResponse {
        /// The line sent.
        command: String,
        /// How long we waited, s.
        after_s: f64,
    },
    /// The controller stopped answering status requests: treated as a disconnect.
    #[error(
        "no data from the controller for {after_s:.1} s (status requests unanswered): disconnected?"
    )]
    NoStatus {
        /// How long the line was silent, s.
        after_s: f64,
    },
    /// A homing cycle took too long.
    #[error("homing did not finish within {after_s:.0} s")]
    HomingTimeout {
        /// The configured limit, s.
        after_s: f64,
    },
    /// A move did not end at its target in time.
    #[error("the move to {target_mm} mm did not finish within {after_s:.1} s")]
    MoveTimeout {
        /// The target, mm.
        target_mm: f64,
        /// How long we waited, s.
        after_s: f64,
    },
    /// The rail stopped (Idle) short of the target without being asked to.
    #[error("the rail stopped at {position_mm} mm, short of the target {target_mm} mm")]
    StoppedShort {
        /// The target, mm.
        target_mm: f64,
        /// Where it stopped, mm.
        position_mm: f64,
    },
    /// The move was abandoned on request (stop now, reset).
    #[error("the move was cancelled on request")]
    Cancelled,
    /// The controller reset itself (a new banner arrived unasked).
    #[error("the controller reset unexpectedly (new banner): pending commands were lost")]
    UnexpectedReset,
    /// The link went away (the caller reported the port closed).
    #[error("the rail was disconnected")]
    Disconnected,
    /// `resume` without a feed hold to resume from.
    #[error("nothing to resume: the rail is {state}, not in feed hold")]
    NotHeld {
        /// The state at the time.
        state: RailState,
    },
    /// The rail cannot do this (e.g. homing a manual rail).
    #[error("not supported by this rail: {0}")]
    Unsupported(&'static str),
}

/// The logic every rail offers (GRBL, manual, simulated), so the capture sequencer can
/// drive any of them. Byte- and time-level plumbing is specific to each controller
/// ([`GrblRail::on_bytes`] / [`GrblRail::poll`], [`ManualRail::confirm`]).
///
/// Commands only validate and queue; outcomes arrive as events from
/// [`next_event`](RailLogic::next_event).
pub trait RailLogic {
    /// The configured travel limits.
    fn limits(&self) -> TravelLimits;
    /// The current state.
    fn state(&self) -> RailState;
    /// The last known position, mm (`None` until known).
    fn position_mm(&self) -> Option<f64>;
    /// Starts a move to `target_mm`; completion is [`RailEvent::MoveDone`] or
    /// [`RailEvent::MoveFailed`].
    ///
    /// # Errors
    /// Refuses before anything is sent: [`RailError::OutOfTravel`] /
    /// [`RailError::InvalidTarget`] for a bad target, [`RailError::NotConnected`],
    /// [`RailError::Busy`], [`RailError::Alarm`] / [`RailError::Locked`].
    fn move_to(&mut self, target_mm: f64) -> Result<(), RailError>;
    /// Starts a sweep: a move to `target_mm` at `feed_mm_per_min`, during which the rail
    /// reports its position often enough (≥ 10 Hz) to build a continuous capture's rail
    /// track. Completion as for [`move_to`](RailLogic::move_to).
    ///
    /// # Errors
    /// As for `move_to`, plus [`RailError::InvalidConfig`] for a feed that is not a
    /// positive number; [`RailError::Unsupported`] where the rail cannot sweep (a manual
    /// rail).
    fn sweep_to(&mut self, target_mm: f64, feed_mm_per_min: f64) -> Result<(), RailError> {
        let _ = (target_mm, feed_mm_per_min);
        Err(RailError::Unsupported(
            "sweeps at a set feed (a continuous capture)",
        ))
    }
    /// Stops now (feed hold, or cancels the operator prompt). Never fails.
    fn stop_now(&mut self);
    /// Resumes after [`stop_now`](RailLogic::stop_now) where the rail supports it.
    ///
    /// # Errors
    /// [`RailError::NotHeld`] when there is nothing to resume.
    fn resume(&mut self) -> Result<(), RailError>;
    /// Runs the homing cycle.
    ///
    /// # Errors
    /// [`RailError::Unsupported`] where there is none; otherwise as for `move_to`.
    fn home(&mut self) -> Result<(), RailError>;
    /// The next event, oldest first.
    fn next_event(&mut self) -> Option<RailEvent>;
}

/// A rail whose logic is another rail's: a controller behind a byte link, an emulated
/// controller, a device carrying extra metadata. Implementing this (two accessors) gives
/// the whole of [`RailLogic`], forwarded to [`RailLogicVia::logic`], in one place.
pub trait RailLogicVia {
    /// The rail that does the work.
    type Logic: RailLogic;
    /// The rail that does the work.
    fn logic(&self) -> &Self::Logic;
    /// The rail that does the work, mutably.
    fn logic_mut(&mut self) -> &mut Self::Logic;
}

impl<T: RailLogicVia> RailLogic for T {
    fn limits(&self) -> TravelLimits {
        self.logic().limits()
    }
    fn state(&self) -> RailState {
        self.logic().state()
    }
    fn position_mm(&self) -> Option<f64> {
        self.logic().position_mm()
    }
    fn move_to(&mut self, target_mm: f64) -> Result<(), RailError> {
        self.logic_mut().move_to(target_mm)
    }
    fn sweep_to(&mut self, target_mm: f64, feed_mm_per_min: f64) -> Result<(), RailError> {
        self.logic_mut().sweep_to(target_mm, feed_mm_per_min)
    }
    fn stop_now(&mut self) {
        self.logic_mut().stop_now();
    }
    fn resume(&mut self) -> Result<(), RailError> {
        self.logic_mut().resume()
    }
    fn home(&mut self) -> Result<(), RailError> {
        self.logic_mut().home()
    }
    fn next_event(&mut self) -> Option<RailEvent> {
        self.logic_mut().next_event()
    }
}
