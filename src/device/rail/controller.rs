//! [`GrblRail`]: the sans-IO logic of a rail driven by GRBL 1.1 (or grblHAL / FluidNC).
//!
//! The caller owns the port and the clock:
//!
//! ```text
//! loop {
//!     let n = port.read(&mut buf)?;          // with a short timeout
//!     rail.on_bytes(&buf[..n], now_s());     // monotonic seconds
//!     port.write_all(&rail.poll(now_s()))?;  // status polls, queued commands, timeouts
//!     while let Some(ev) = rail.next_event() { … }
//! }
//! ```
//!
//! Commands ([`GrblRail::connect`], [`move_to`](GrblRail::move_to), …) validate and queue;
//! nothing leaves before the next [`poll`](GrblRail::poll), which also starts their timers.
//!
//! # State machine
//!
//! | Link | Entered by | Leaves to |
//! |---|---|---|
//! | `Closed` (Disconnected) | start, [`disconnect`](GrblRail::disconnect), timeouts | `Connecting` on [`connect`](GrblRail::connect) |
//! | `Connecting` | `connect` (sends `?`, or 0x18 with [`GrblConfig::reset_on_connect`]), [`reset`](GrblRail::reset), any banner | `Ready` on the first status report (after a banner, or at once when the `?` probe finds a running controller); after [`GrblConfig::banner_timeout_s`] with nothing, one soft reset and a second wait, then `Closed` with [`RailError::NoBanner`] |
//! | `Ready` | first status report; with [`GrblConfig::read_settings`] `$$` is read first (still reported as Connecting) | `Connecting` on a banner (an unasked one is [`RailError::UnexpectedReset`] unless an alarm explains it); `Closed` when no status report arrives for [`GrblConfig::silence_timeout_s`] ([`RailError::NoStatus`]) |
//!
//! Within `Ready` the public [`RailState`] follows the last status report and the
//! operation in progress: Alarm (latched by `ALARM:N` or an `Alarm` report, cleared by
//! `$X`'s `ok`, a completed homing, or an `Idle` report), Homing, Hold, Moving, Idle.
//!
//! A move is "really stopped" ([`RailEvent::MoveDone`]) only when, after its `ok`, a status
//! report says `Idle` with the position within [`GrblConfig::tolerance_mm`] of the target.
//! An `Idle` away from the target before any `Run`/`Jog` was seen is GRBL's known race
//! (status served before the cycle starts) and is waited out; after `Run`/`Jog` it means the
//! rail stopped short ([`RailError::StoppedShort`], or [`RailError::Cancelled`] after
//! [`stop_now`](GrblRail::stop_now)).
//!
//! After a critical alarm (ALARM:1/2) GRBL answers nothing until a soft reset, so the silence
//! timeout is suspended; likewise during homing (`?` is not answered while homing).

use std::collections::{BTreeMap, VecDeque};

use super::grbl::{
    self, AxisPosition, GrblCommand, GrblLine, HomingCycle, LineSplitter, MachineState,
    PositionTracker, StatusReport,
};
use super::{RailError, RailEvent, RailLogic, RailState, TravelLimits};

pub use super::grbl::{Axis, Coordinates};

/// Which command moves the rail.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MoveCommand {
    /// `$J=…` jogs. Default: with soft limits an out-of-travel jog is only refused
    /// (error:15) instead of raising a critical alarm, and 0x85 cancels it cleanly.
    #[default]
    Jog,
    /// `G90 G21 G1 …` feed moves.
    Feed,
}

/// What [`GrblRail::stop_now`] does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StopMode {
    /// Feed hold (`!`; for a jog, jog cancel 0x85). Default: a held G1 move can resume.
    #[default]
    Hold,
    /// Feed hold, then a soft reset once stopped (flushes the planner; GRBL may then be in
    /// ALARM:3 and need `$X`).
    HoldThenReset,
}

/// How a [`GrblRail`] talks to its controller.
#[derive(Debug, Clone, PartialEq)]
pub struct GrblConfig {
    /// The rail's axis. Default: Z.
    pub axis: Axis,
    /// Feed rate for moves, mm/min. Default: 600.
    pub feed_mm_per_min: f64,
    /// Travel limits, in `coordinates`. Default: [0, 1000] mm.
    pub limits: TravelLimits,
    /// Work or machine coordinates for targets and positions. Default: work.
    pub coordinates: Coordinates,
    /// Jog or G1 moves. Default: jog.
    pub move_command: MoveCommand,
    /// `$H` or `$H<axis>`. Default: `$H`.
    pub homing: HomingCycle,
    /// What stop-now does. Default: feed hold.
    pub stop_mode: StopMode,
    /// Soft reset at connect instead of probing with `?` first. Default: false.
    pub reset_on_connect: bool,
    /// Status poll interval, s. Default: 0.2 (5 Hz, as the GRBL docs recommend).
    pub status_interval_s: f64,
    /// Wait for a banner (each of two tries), s. Default: 2.5 (Arduino bootloader ≈ 2 s).
    pub banner_timeout_s: f64,
    /// Wait for `ok`/`error` of a line, s. Default: 3.
    pub response_timeout_s: f64,
    /// Silence that counts as a disconnect while polling, s. Default: 2.
    pub silence_timeout_s: f64,
    /// Wait for homing to finish, s. Default: 120.
    pub homing_timeout_s: f64,
    /// Margin on top of the move's time at the feed rate before it counts as stuck, s.
    /// Default: 10.
    pub move_timeout_margin_s: f64,
    /// How close to the target counts as there, mm. Default: 0.01.
    pub tolerance_mm: f64,
    /// Read the settings (`$$`) at connect, to learn `$13` (reports in inches) and let
    /// callers see `$20`/`$22`/`$13x`. Optional because FluidNC has few numeric settings; a
    /// missing or rejected answer is not an error. Default: true.
    pub read_settings: bool,
}

impl Default for GrblConfig {
    fn default() -> Self {
        Self {
            axis: Axis::Z,
            feed_mm_per_min: 600.0,
            limits: TravelLimits {
                min_mm: 0.0,
                max_mm: 1000.0,
            },
            coordinates: Coordinates::Work,
            move_command: MoveCommand::Jog,
            homing: HomingCycle::All,
            stop_mode: StopMode::Hold,
            reset_on_connect: false,
            status_interval_s: 0.2,
            banner_timeout_s: 2.5,
            response_timeout_s: 3.0,
            silence_timeout_s: 2.0,
            homing_timeout_s: 120.0,
            move_timeout_margin_s: 10.0,
            tolerance_mm: 0.01,
            read_settings: true,
        }
    }
}

/// Most positions we will put in a command (keeps lines far below 79 characters).
const MAX_ABS_POSITION_MM: f64 = 1.0e6;
/// Highest feed rate we will put in a command, mm/min (same reason).
const MAX_FEED_MM_PER_MIN: f64 = 1.0e6;
/// Longest status poll interval during a sweep, s (20 Hz: a continuous capture's rail
/// track needs at least 10 Hz).
pub const SWEEP_STATUS_INTERVAL_S: f64 = 0.05;
/// Millimetres per inch (`$13=1` reports).
const MM_PER_INCH: f64 = 25.4;

impl GrblConfig {
    /// Checks the numbers.
    ///
    /// # Errors
    /// [`RailError::InvalidConfig`] naming the first bad value.
    pub fn validate(&self) -> Result<(), RailError> {
        let positive = [
            ("feed_mm_per_min", self.feed_mm_per_min),
            ("status_interval_s", self.status_interval_s),
            ("banner_timeout_s", self.banner_timeout_s),
            ("response_timeout_s", self.response_timeout_s),
            ("silence_timeout_s", self.silence_timeout_s),
            ("homing_timeout_s", self.homing_timeout_s),
            ("move_timeout_margin_s", self.move_timeout_margin_s),
            ("tolerance_mm", self.tolerance_mm),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(RailError::InvalidConfig(format!(
                    "{name} = {v}: must be a positive number"
                )));
            }
        }
        if self.feed_mm_per_min > MAX_FEED_MM_PER_MIN {
            return Err(RailError::InvalidConfig(format!(
                "feed_mm_per_min = {}: above {MAX_FEED_MM_PER_MIN}",
                self.feed_mm_per_min
            )));
        }
        TravelLimits::new(self.limits.min_mm, self.limits.max_mm)?;
        if self.limits.min_mm.abs() > MAX_ABS_POSITION_MM
            || self.limits.max_mm.abs() > MAX_ABS_POSITION_MM
        {
            return Err(RailError::InvalidConfig(format!(
                "travel limits beyond ±{MAX_ABS_POSITION_MM} mm"
            )));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Link {
    Closed,
    Connecting {
        /// When the current wait started (stamped at the next poll).
        since_s: Option<f64>,
        /// Total wait so far from earlier tries, s.
        waited_s: f64,
        reset_sent: bool,
        banner_seen: bool,
    },
    Ready,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum LineKind {
    Unlock,
    Home,
    Move,
    /// `$$` at connect.
    Settings,
    /// The empty line after an error (clears grblHAL's latched error); its answer is
    /// swallowed, and a missing one is not an error.
    Flush,
}

#[derive(Debug, Clone, PartialEq)]
struct Pending {
    kind: LineKind,
    text: String,
    sent_s: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct MoveOp {
    target_mm: f64,
    accepted: bool,
    seen_motion: bool,
    stop_requested: bool,
    /// Expected duration at the feed rate plus the margin, s.
    budget_s: f64,
    accepted_s: Option<f64>,
    /// A sweep ([`RailLogic::sweep_to`]): status is polled at least every
    /// [`SWEEP_STATUS_INTERVAL_S`] until it ends.
    sweep: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Op {
    None,
    Unlock,
    Home { started_s: Option<f64> },
    Move(MoveOp),
}

/// The GRBL rail logic (see the module docs).
///
/// # Example
/// The emulator stands in for the serial port:
/// ```
/// use railcal::device::rail::{
///     EmulatorConfig, GrblConfig, GrblEmulator, GrblRail, RailError, RailEvent, RailLogic,
///     RailState,
/// };
///
/// let mut rail = GrblRail::new(GrblConfig::default())?;
/// let mut port = GrblEmulator::new(EmulatorConfig::default());
/// rail.connect();
/// let (mut now_s, mut asked, mut done) = (0.0, false, None);
/// for _ in 0..500 {
///     now_s += 0.01;
///     port.advance(0.01);
///     rail.on_bytes(&port.take_output(), now_s);
///     port.receive(&rail.poll(now_s));
///     if rail.state() == RailState::Idle && !asked {
///         // Out of travel is refused before anything is sent.
///         assert!(matches!(rail.move_to(-1.0), Err(RailError::OutOfTravel { .. })));
///         rail.move_to(5.0)?;
///         asked = true;
///     }
///     while let Some(event) = rail.next_event() {
///         if let RailEvent::MoveDone { position_mm, .. } = event {
///             done = Some(position_mm);
///         }
///     }
/// }
/// assert_eq!(done, Some(5.0));
/// # Ok::<(), RailError>(())
/// ```
#[derive(Debug, Clone)]
pub struct GrblRail {
    cfg: GrblConfig,
    link: Link,
    op: Op,
    pending: VecDeque<Pending>,
    outbox: Vec<u8>,
    splitter: LineSplitter,
    tracker: PositionTracker,
    events: VecDeque<RailEvent>,
    machine: Option<MachineState>,
    position: AxisPosition,
    /// The alarm latched (code, or 0 when only a status report said Alarm).
    alarm: Option<u16>,
    critical_alarm: bool,
    /// Ready, but the `$$` read at connect is still running (reported as Connecting).
    identifying: bool,
    /// Settings lines seen (`$n=v`), by key.
    settings: BTreeMap<String, String>,
    /// Stop-now asked for a soft reset once GRBL reports `Hold:0`.
    reset_after_hold: bool,
    /// When the last valid status report arrived (garbage does not keep the link alive).
    last_status_s: Option<f64>,
    next_status_s: Option<f64>,
    reported_state: RailState,
    /// Lines received that we could not parse (garbage on the line).
    pub unrecognized_lines: u64,
    /// `ok`/`error` answers that matched no line we sent (e.g. after a reset).
    pub stray_responses: u64,
}

impl GrblRail {
    /// A disconnected rail.
    ///
    /// # Errors
    /// [`RailError::InvalidConfig`] / [`RailError::InvalidLimits`] from
    /// [`GrblConfig::validate`].
    pub fn new(cfg: GrblConfig) -> Result<Self, RailError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            link: Link::Closed,
            op: Op::None,
            pending: VecDeque::new(),
            outbox: Vec::new(),
            splitter: LineSplitter::new(),
            tracker: PositionTracker::new(),
            events: VecDeque::new(),
            machine: None,
            position: AxisPosition::default(),
            alarm: None,
            critical_alarm: false,
            identifying: false,
            settings: BTreeMap::new(),
            reset_after_hold: false,
            last_status_s: None,
            next_status_s: None,
            reported_state: RailState::Disconnected,
            unrecognized_lines: 0,
            stray_responses: 0,
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &GrblConfig {
        &self.cfg
    }

    /// The last machine state GRBL reported.
    #[must_use]
    pub fn machine_state(&self) -> Option<&MachineState> {
        self.machine.as_ref()
    }

    /// The last position in machine coordinates, mm.
    #[must_use]
    pub fn machine_position_mm(&self) -> Option<f64> {
        self.position.machine_mm
    }

    /// The cached work coordinate offset of the rail axis, mm.
    #[must_use]
    pub fn wco_mm(&self) -> Option<f64> {
        let scale = if self.reports_inches() {
            MM_PER_INCH
        } else {
            1.0
        };
        self.tracker
            .wco_mm()
            .and_then(|w| w.get(self.cfg.axis.index()).copied())
            .map(|w| w * scale)
    }

    /// The settings GRBL printed (`$$`), by key (`"13"`, `"130"`, FluidNC's paths …).
    #[must_use]
    pub fn settings(&self) -> &BTreeMap<String, String> {
        &self.settings
    }

    /// Whether GRBL reports in inches (`$13=1`); positions are converted to mm.
    #[must_use]
    pub fn reports_inches(&self) -> bool {
        self.settings.get("13").is_some_and(|v| v.trim() == "1")
    }

    /// Lines sent and not yet answered.
    #[must_use]
    pub fn outstanding_lines(&self) -> usize {
        self.pending.len()
    }

    /// Starts connecting (the port was just opened). Probes with `?` (a running controller
    /// answers with a status report), falling back to a soft reset and the banner; with
    /// [`GrblConfig::reset_on_connect`] it soft-resets at once.
    pub fn connect(&mut self) {
        self.clear_link();
        self.settings.clear();
        let reset = self.cfg.reset_on_connect;
        self.outbox.push(if reset {
            grbl::SOFT_RESET
        } else {
            grbl::STATUS_QUERY
        });
        self.link = Link::Connecting {
            since_s: None,
            waited_s: 0.0,
            reset_sent: reset,
            banner_seen: false,
        };
        self.update_state();
    }

    /// The port closed (or the caller gives up): fails the operation in progress.
    pub fn disconnect(&mut self) {
        if self.link == Link::Closed {
            return;
        }
        self.fail_op(RailError::Disconnected);
        self.clear_link();
        self.link = Link::Closed;
        self.update_state();
    }

    /// Soft reset (0x18): flushes GRBL's buffers, forgets pending lines, waits for the
    /// banner. A move in progress fails with [`RailError::Cancelled`].
    ///
    /// # Errors
    /// [`RailError::NotConnected`].
    pub fn reset(&mut self) -> Result<(), RailError> {
        if self.link == Link::Closed {
            return Err(RailError::NotConnected);
        }
        self.fail_op(RailError::Cancelled);
        self.send_reset();
        Ok(())
    }

    /// `$X`: clears the alarm lock without homing.
    ///
    /// # Errors
    /// [`RailError::NotConnected`], [`RailError::Busy`], and [`RailError::Alarm`] after a
    /// critical alarm (reset first).
    pub fn unlock(&mut self) -> Result<(), RailError> {
        self.check_ready_for_command()?;
        self.check_no_critical()?;
        self.send_line(GrblCommand::Unlock, LineKind::Unlock);
        self.op = Op::Unlock;
        Ok(())
    }

    /// The status poll interval now: the configured one, at most
    /// [`SWEEP_STATUS_INTERVAL_S`] while a sweep is under way.
    fn status_interval_s(&self) -> f64 {
        match self.op {
            Op::Move(MoveOp { sweep: true, .. }) => {
                self.cfg.status_interval_s.min(SWEEP_STATUS_INTERVAL_S)
            }
            _ => self.cfg.status_interval_s,
        }
    }

    /// Feeds received bytes at monotonic time `now_s`.
    pub fn on_bytes(&mut self, bytes: &[u8], now_s: f64) {
        if self.link == Link::Closed || bytes.is_empty() {
            return;
        }
        let mut lines = Vec::new();
        self.splitter.push(bytes, &mut lines);
        for line in lines {
            self.on_line(&line, now_s);
        }
        self.update_state();
    }

    /// Runs the timers at `now_s` and returns the bytes to write (maybe none).
    pub fn poll(&mut self, now_s: f64) -> Vec<u8> {
        self.stamp(now_s);
        self.check_timeouts(now_s);
        if self.link == Link::Ready && !self.critical_alarm {
            let due = self.next_status_s.is_none_or(|t| now_s >= t);
            if due {
                self.outbox.push(grbl::STATUS_QUERY);
                self.next_status_s = Some(now_s + self.status_interval_s());
            }
        }
        self.update_state();
        std::mem::take(&mut self.outbox)
    }

    /// The next event, oldest first.
    pub fn next_event(&mut self) -> Option<RailEvent> {
        self.events.pop_front()
    }

    // ---- internals -------------------------------------------------------------------

    fn clear_link(&mut self) {
        self.op = Op::None;
        self.pending.clear();
        self.outbox.clear();
        self.splitter.clear();
        self.tracker.clear();
        self.machine = None;
        self.alarm = None;
        self.critical_alarm = false;
        self.identifying = false;
        self.reset_after_hold = false;
        self.last_status_s = None;
        self.next_status_s = None;
    }

    fn send_reset(&mut self) {
        self.pending.clear();
        self.op = Op::None;
        self.outbox.push(grbl::SOFT_RESET);
        self.critical_alarm = false;
        self.reset_after_hold = false;
        self.tracker.clear();
        self.link = Link::Connecting {
            since_s: None,
            waited_s: 0.0,
            reset_sent: true,
            banner_seen: false,
        };
        self.update_state();
    }

    fn send_line(&mut self, cmd: GrblCommand, kind: LineKind) {
        let text = grbl::line_text(&cmd).unwrap_or_default();
        log::debug!(target: "railcal::device::grbl", "> {text}");
        grbl::encode(&cmd, &mut self.outbox);
        self.pending.push_back(Pending {
            kind,
            text,
            sent_s: None,
        });
    }

    fn stamp(&mut self, now_s: f64) {
        for p in &mut self.pending {
            p.sent_s.get_or_insert(now_s);
        }
        if let Link::Connecting { since_s, .. } = &mut self.link {
            since_s.get_or_insert(now_s);
        }
        match &mut self.op {
            Op::Home { started_s } => {
                started_s.get_or_insert(now_s);
            }
            Op::Move(m) if m.accepted => {
                m.accepted_s.get_or_insert(now_s);
            }
            _ => {}
        }
    }

    fn check_timeouts(&mut self, now_s: f64) {
        match self.link {
            Link::Closed => {}
            Link::Connecting {
                since_s: Some(since),
                waited_s,
                reset_sent,
                banner_seen,
            } => {
                let elapsed = now_s - since;
                if elapsed > self.cfg.banner_timeout_s {
                    if banner_seen || reset_sent {
                        let after_s = waited_s + elapsed;
                        let err = if banner_seen {
                            RailError::NoStatus { after_s }
                        } else {
                            RailError::NoBanner { after_s }
                        };
                        self.events.push_back(RailEvent::Error(err));
                        self.clear_link();
                        self.link = Link::Closed;
                    } else {
                        self.outbox.push(grbl::SOFT_RESET);
                        self.link = Link::Connecting {
                            since_s: Some(now_s),
                            waited_s: waited_s + elapsed,
                            reset_sent: true,
                            banner_seen: false,
                        };
                    }
                }
            }
            Link::Connecting { since_s: None, .. } => {}
            Link::Ready => self.check_ready_timeouts(now_s),
        }
    }

    fn check_ready_timeouts(&mut self, now_s: f64) {
        let homing = matches!(self.op, Op::Home { .. });
        // Line answers.
        if let Some(front) = self.pending.front()
            && let Some(sent) = front.sent_s
        {
            let limit = if front.kind == LineKind::Home {
                self.cfg.homing_timeout_s
            } else {
                self.cfg.response_timeout_s
            };
            let waited = now_s - sent;
            if waited > limit && !self.critical_alarm {
                let front = front.clone();
                self.pending.pop_front();
                match front.kind {
                    LineKind::Flush => {} // grblHAL variants may not answer it
                    LineKind::Settings => {
                        self.identifying = false;
                        self.events.push_back(RailEvent::Message(
                            "no answer to $$: settings unknown (reports assumed in mm)".to_owned(),
                        ));
                    }
                    LineKind::Home => {
                        self.op = Op::None;
                        self.events
                            .push_back(RailEvent::Error(RailError::HomingTimeout {
                                after_s: limit,
                            }));
                    }
                    LineKind::Unlock | LineKind::Move => {
                        let err = RailError::NoResponse {
                            command: front.text,
                            after_s: waited,
                        };
                        self.fail_op_or_report(err);
                    }
                }
                return;
            }
        }
        // Silence: status requests unanswered. While GRBL legitimately ignores `?`
        // (homing, critical alarm) the clock restarts, so silence counts from the end.
        if homing || self.critical_alarm {
            self.last_status_s = Some(now_s);
        } else if let Some(last) = self.last_status_s {
            let silent = now_s - last;
            if silent > self.cfg.silence_timeout_s {
                self.fail_op(RailError::Disconnected);
                self.events
                    .push_back(RailEvent::Error(RailError::NoStatus { after_s: silent }));
                self.clear_link();
                self.link = Link::Closed;
                return;
            }
        }
        // Stuck move.
        if let Op::Move(m) = self.op
            && let Some(t0) = m.accepted_s
            && !self.is_held()
            && now_s - t0 > m.budget_s
        {
            self.fail_op(RailError::MoveTimeout {
                target_mm: m.target_mm,
                after_s: now_s - t0,
            });
        }
    }

    fn is_held(&self) -> bool {
        matches!(self.machine, Some(MachineState::Hold(_)))
    }

    /// Fails the move in progress with `err` (as `MoveFailed`), or reports `err` alone.
    fn fail_op_or_report(&mut self, err: RailError) {
        if matches!(self.op, Op::Move(_)) {
            self.fail_op(err);
        } else {
            self.op = Op::None;
            self.events.push_back(RailEvent::Error(err));
        }
    }

    /// Ends the operation in progress; a move reports `MoveFailed { error }`.
    fn fail_op(&mut self, error: RailError) {
        if let Op::Move(m) = self.op {
            self.events.push_back(RailEvent::MoveFailed {
                target_mm: m.target_mm,
                error,
            });
        }
        self.op = Op::None;
    }

    fn on_line(&mut self, line: &str, now_s: f64) {
        // Status reports come at the poll rate: trace, not debug.
        if line.starts_with('<') {
            log::trace!(target: "railcal::device::grbl", "< {line}");
        } else {
            log::debug!(target: "railcal::device::grbl", "< {line}");
        }
        match grbl::parse_line(line) {
            GrblLine::Banner(banner) => self.on_banner(banner.text),
            GrblLine::Status(report) => self.on_status(&report, now_s),
            GrblLine::Ok => self.on_response(None, now_s),
            GrblLine::Error(code) => self.on_response(Some(code), now_s),
            GrblLine::Alarm(code) => self.on_alarm(code),
            GrblLine::Message(msg) => {
                if msg == "Reset to continue" {
                    self.critical_alarm = true;
                }
                self.events.push_back(RailEvent::Message(msg));
            }
            GrblLine::Setting { key, value } => {
                self.settings.insert(key, value);
            }
            GrblLine::Feedback { .. } | GrblLine::StartupLine(_) => {}
            GrblLine::Unrecognized(_) => self.unrecognized_lines += 1,
        }
    }

    fn on_banner(&mut self, text: String) {
        match self.link {
            Link::Closed => {}
            Link::Connecting { .. } => {}
            // After ALARM:3/6/8/9 the reset is expected (the alarm was already reported).
            Link::Ready if self.alarm.is_some() => self.fail_op(RailError::UnexpectedReset),
            Link::Ready => {
                // GRBL reset itself (power glitch, someone else's Ctrl-X).
                self.fail_op_or_report(RailError::UnexpectedReset);
            }
        }
        self.pending.clear();
        self.op = Op::None;
        self.critical_alarm = false;
        self.tracker.clear();
        self.machine = None;
        self.link = Link::Connecting {
            since_s: None,
            waited_s: 0.0,
            reset_sent: true,
            banner_seen: true,
        };
        // Ask for the state at once: the banner means GRBL listens again.
        self.outbox.push(grbl::STATUS_QUERY);
        self.events
            .push_back(RailEvent::Connected { firmware: text });
    }

    fn on_response(&mut self, error: Option<u16>, now_s: f64) {
        if !matches!(self.link, Link::Ready) {
            // Stray answers around a reset belong to lines GRBL has flushed.
            self.stray_responses += 1;
            return;
        }
        let Some(p) = self.pending.pop_front() else {
            self.stray_responses += 1;
            return;
        };
        if p.kind == LineKind::Settings {
            // Rejected (FluidNC) or answered: either way connecting is done.
            self.identifying = false;
            return;
        }
        if let Some(code) = error {
            if p.kind == LineKind::Flush {
                return;
            }
            let err = RailError::Rejected {
                command: p.text,
                code,
                message: grbl::error_message(code),
            };
            self.fail_op_or_report(err);
            // grblHAL latches a G-code error until an empty line clears it.
            self.send_line(GrblCommand::EmptyLine, LineKind::Flush);
            return;
        }
        match (p.kind, self.op) {
            (LineKind::Move, Op::Move(mut m)) => {
                if m.stop_requested {
                    // Stop-now came before GRBL took the line: the real-time byte may have
                    // been handled before the move began, so send it again.
                    self.push_stop_byte();
                }
                m.accepted = true;
                m.accepted_s = Some(now_s);
                self.op = Op::Move(m);
                self.events.push_back(RailEvent::MoveAccepted {
                    target_mm: m.target_mm,
                });
                // Ask at once rather than wait for the next poll slot.
                self.next_status_s = Some(now_s);
            }
            (LineKind::Unlock, Op::Unlock) => {
                self.op = Op::None;
                self.alarm = None;
                self.next_status_s = Some(now_s);
            }
            (LineKind::Home, Op::Home { .. }) => {
                self.op = Op::None;
                self.alarm = None;
                self.events.push_back(RailEvent::Homed);
                self.next_status_s = Some(now_s);
            }
            _ => {}
        }
    }

    fn on_alarm(&mut self, code: u16) {
        let message = grbl::alarm_message(code);
        self.alarm = Some(code);
        if grbl::alarm_is_critical(code) {
            self.critical_alarm = true;
            // The line that caused it gets no ok until after the reset.
            self.pending.clear();
        }
        self.events.push_back(RailEvent::Alarm {
            code,
            message: message.clone(),
        });
        match self.op {
            Op::Move(_) => self.fail_op(RailError::Alarm { code, message }),
            Op::Home { .. } | Op::Unlock => self.op = Op::None,
            Op::None => {}
        }
    }

    fn on_status(&mut self, report: &StatusReport, now_s: f64) {
        let Some(state) = report.state.clone() else {
            return;
        };
        self.last_status_s = Some(now_s);
        if let Link::Connecting { banner_seen, .. } = self.link {
            // A status answer while connecting: either after the banner, or a running
            // controller answering the probe.
            if !banner_seen {
                self.events.push_back(RailEvent::Connected {
                    firmware: "GRBL (already running: answered a status request)".to_owned(),
                });
            }
            self.link = Link::Ready;
            self.next_status_s = Some(now_s + self.cfg.status_interval_s);
            if self.cfg.read_settings {
                self.send_line(GrblCommand::Settings, LineKind::Settings);
                self.identifying = true;
            }
        }
        self.position = self.tracker.update(report, self.cfg.axis);
        if self.reports_inches() {
            self.position.machine_mm = self.position.machine_mm.map(|v| v * MM_PER_INCH);
            self.position.work_mm = self.position.work_mm.map(|v| v * MM_PER_INCH);
        }
        let position = self.position.get(self.cfg.coordinates);
        if let Some(p) = position {
            self.events.push_back(RailEvent::Position {
                position_mm: p,
                received_s: Some(now_s),
            });
        }
        match state {
            MachineState::Alarm if self.alarm.is_none() => self.alarm = Some(0),
            MachineState::Idle if !matches!(self.op, Op::Unlock) => self.alarm = None,
            _ => {}
        }
        self.machine = Some(state.clone());
        if let Op::Move(mut m) = self.op {
            match state {
                MachineState::Run | MachineState::Jog | MachineState::Hold(_) => {
                    m.seen_motion = true;
                    self.op = Op::Move(m);
                }
                MachineState::Idle if m.accepted => {
                    let at_target =
                        position.is_some_and(|p| (p - m.target_mm).abs() <= self.cfg.tolerance_mm);
                    if at_target {
                        self.op = Op::None;
                        self.events.push_back(RailEvent::MoveDone {
                            target_mm: m.target_mm,
                            position_mm: position.unwrap_or(m.target_mm),
                        });
                    } else if m.seen_motion || m.stop_requested {
                        let err = if m.stop_requested {
                            RailError::Cancelled
                        } else {
                            RailError::StoppedShort {
                                target_mm: m.target_mm,
                                position_mm: position.unwrap_or(f64::NAN),
                            }
                        };
                        self.fail_op(err);
                    }
                }
                _ => {}
            }
        }
        if self.reset_after_hold && matches!(self.machine, Some(MachineState::Hold(Some(0)))) {
            self.fail_op(RailError::Cancelled);
            self.send_reset();
        }
    }

    fn public_state(&self) -> RailState {
        match self.link {
            Link::Closed => RailState::Disconnected,
            Link::Connecting { .. } => RailState::Connecting,
            Link::Ready if self.identifying => RailState::Connecting,
            Link::Ready => {
                if matches!(self.op, Op::Home { .. })
                    || matches!(self.machine, Some(MachineState::Home))
                {
                    // Homing from Alarm is the way out of it.
                    RailState::Homing
                } else if self.alarm.is_some() || matches!(self.machine, Some(MachineState::Alarm))
                {
                    RailState::Alarm
                } else if self.is_held() {
                    RailState::Hold
                } else if matches!(self.op, Op::Move(_))
                    || matches!(self.machine, Some(MachineState::Run | MachineState::Jog))
                {
                    RailState::Moving
                } else {
                    RailState::Idle
                }
            }
        }
    }

    fn update_state(&mut self) {
        let s = self.public_state();
        if s != self.reported_state {
            self.reported_state = s;
            self.events.push_back(RailEvent::State(s));
        }
    }

    fn check_ready_for_command(&self) -> Result<(), RailError> {
        if self.link != Link::Ready || self.identifying {
            return Err(RailError::NotConnected);
        }
        let doing = match self.op {
            Op::None => None,
            Op::Unlock => Some("unlocking".to_owned()),
            Op::Home { .. } => Some("homing".to_owned()),
            Op::Move(m) => Some(format!("a move to {} mm is in progress", m.target_mm)),
        };
        if let Some(doing) = doing {
            return Err(RailError::Busy {
                state: self.public_state(),
                doing,
            });
        }
        if self.pending.iter().any(|p| p.kind != LineKind::Flush) {
            return Err(RailError::Busy {
                state: self.public_state(),
                doing: "waiting for the controller to answer".to_owned(),
            });
        }
        Ok(())
    }

    /// Pushes jog cancel (when jogging; returns true) or feed hold (returns false).
    fn push_stop_byte(&mut self) -> bool {
        let jogging = matches!(self.machine, Some(MachineState::Jog))
            || (matches!(self.op, Op::Move(_)) && self.cfg.move_command == MoveCommand::Jog);
        self.outbox.push(if jogging {
            grbl::JOG_CANCEL
        } else {
            grbl::FEED_HOLD
        });
        jogging
    }

    fn check_no_critical(&self) -> Result<(), RailError> {
        if self.critical_alarm {
            let code = self.alarm.unwrap_or(0);
            return Err(RailError::Alarm {
                code,
                message: format!(
                    "{}; GRBL ignores everything until a soft reset",
                    grbl::alarm_message(code)
                ),
            });
        }
        Ok(())
    }

    /// Queues a move to `target_mm` at `feed` mm/min; `sweep` polls status faster while
    /// it lasts.
    fn start_move(&mut self, target_mm: f64, feed: f64, sweep: bool) -> Result<(), RailError> {
        // Limits first: an out-of-travel target is refused whatever the state.
        self.cfg.limits.check(target_mm)?;
        self.check_ready_for_command()?;
        if let Some(code) = self.alarm {
            return Err(if code == 0 {
                RailError::Locked
            } else {
                RailError::Alarm {
                    code,
                    message: grbl::alarm_message(code),
                }
            });
        }
        match &self.machine {
            Some(MachineState::Idle) => {}
            Some(other) => {
                return Err(RailError::Busy {
                    state: self.public_state(),
                    doing: format!("the controller reports {other:?}, not Idle"),
                });
            }
            None => return Err(RailError::NotConnected),
        }
        // "Really stopped at the target" compares positions in the configured coordinates;
        // in work coordinates that needs the offset (WCO), which GRBL reports only every
        // few status reports. Accepting the move before then would compare against nothing.
        if self.position_mm().is_none() {
            return Err(RailError::Busy {
                state: self.public_state(),
                doing: format!(
                    "waiting for the controller to report the {:?} position (the work offset comes every few status reports); try again in a moment",
                    self.cfg.coordinates
                ),
            });
        }
        let (axis, coordinates) = (self.cfg.axis, self.cfg.coordinates);
        let cmd = match self.cfg.move_command {
            MoveCommand::Jog => GrblCommand::JogTo {
                axis,
                target_mm,
                feed_mm_per_min: feed,
                coordinates,
            },
            MoveCommand::Feed => GrblCommand::MoveTo {
                axis,
                target_mm,
                feed_mm_per_min: feed,
                coordinates,
            },
        };
        let distance = self
            .position_mm()
            .map_or(self.cfg.limits.max_mm - self.cfg.limits.min_mm, |p| {
                (target_mm - p).abs()
            });
        let budget_s = distance / feed * 60.0 * 1.5 + self.cfg.move_timeout_margin_s;
        self.send_line(cmd, LineKind::Move);
        self.op = Op::Move(MoveOp {
            target_mm,
            accepted: false,
            seen_motion: false,
            stop_requested: false,
            budget_s,
            accepted_s: None,
            sweep,
        });
        self.update_state();
        Ok(())
    }
}

impl RailLogic for GrblRail {
    fn limits(&self) -> TravelLimits {
        self.cfg.limits
    }

    fn state(&self) -> RailState {
        self.public_state()
    }

    fn position_mm(&self) -> Option<f64> {
        self.position.get(self.cfg.coordinates)
    }

    /// Queues a move to `target_mm` (in [`GrblConfig::coordinates`]): a `$J=` jog or a `G1`
    /// line per [`GrblConfig::move_command`].
    fn move_to(&mut self, target_mm: f64) -> Result<(), RailError> {
        self.start_move(target_mm, self.cfg.feed_mm_per_min, false)
    }

    /// As [`move_to`](RailLogic::move_to) at `feed_mm_per_min`, with the status polled at
    /// least every [`SWEEP_STATUS_INTERVAL_S`] while the move lasts: `?` is a real-time
    /// command that GRBL answers from its interrupt without touching the planner, so 20 Hz
    /// costs the motion nothing, and each report is stamped when its bytes are read.
    fn sweep_to(&mut self, target_mm: f64, feed_mm_per_min: f64) -> Result<(), RailError> {
        if !(feed_mm_per_min.is_finite()
            && feed_mm_per_min > 0.0
            && feed_mm_per_min <= MAX_FEED_MM_PER_MIN)
        {
            return Err(RailError::InvalidConfig(format!(
                "sweep feed {feed_mm_per_min} mm/min: must be in (0, {MAX_FEED_MM_PER_MIN}]"
            )));
        }
        self.start_move(target_mm, feed_mm_per_min, true)?;
        // Poll at the sweep rate from now on, not after the current (slower) interval.
        self.next_status_s = None;
        Ok(())
    }

    /// Feed hold `!` (for a jog: jog cancel 0x85, which ends the jog); with
    /// [`StopMode::HoldThenReset`] a soft reset follows once GRBL reports `Hold:0`. During
    /// homing (which ignores feed hold) a soft reset at once (GRBL then raises ALARM:6).
    fn stop_now(&mut self) {
        if self.link == Link::Closed {
            return;
        }
        if matches!(self.op, Op::Home { .. }) || matches!(self.machine, Some(MachineState::Home)) {
            self.op = Op::None;
            self.send_reset();
            return;
        }
        if !self.push_stop_byte() && self.cfg.stop_mode == StopMode::HoldThenReset {
            self.reset_after_hold = true;
        }
        if let Op::Move(mut m) = self.op {
            m.stop_requested = true;
            self.op = Op::Move(m);
        }
        self.next_status_s = None;
    }

    fn resume(&mut self) -> Result<(), RailError> {
        if !self.is_held() {
            return Err(RailError::NotHeld {
                state: self.public_state(),
            });
        }
        self.outbox.push(grbl::CYCLE_START);
        self.reset_after_hold = false;
        if let Op::Move(mut m) = self.op {
            m.stop_requested = false;
            self.op = Op::Move(m);
        }
        Ok(())
    }

    /// Queues `$H` (or `$H<axis>`); [`RailEvent::Homed`] follows its `ok`.
    fn home(&mut self) -> Result<(), RailError> {
        self.check_ready_for_command()?;
        self.check_no_critical()?;
        self.send_line(GrblCommand::Home(self.cfg.homing), LineKind::Home);
        self.op = Op::Home { started_s: None };
        self.update_state();
        Ok(())
    }

    fn next_event(&mut self) -> Option<RailEvent> {
        GrblRail::next_event(self)
    }
}

#[cfg(test)]
mod tests {
    //! One test per transition, fed literal GRBL 1.1h lines (not the emulator).
    use super::*;

    const BANNER: &[u8] = b"\r\nGrbl 1.1h ['$' for help]\r\n";

    fn rail() -> GrblRail {
        GrblRail::new(GrblConfig {
            read_settings: false,
            ..GrblConfig::default()
        })
        .unwrap()
    }

    fn drain(r: &mut GrblRail) -> Vec<RailEvent> {
        std::iter::from_fn(|| r.next_event()).collect()
    }

    /// Connected and Idle at Z = 0 (work = machine, WCO 0).
    fn ready() -> GrblRail {
        let mut r = rail();
        r.connect();
        assert_eq!(r.poll(0.0), b"?");
        r.on_bytes(BANNER, 0.1);
        assert_eq!(r.poll(0.1), b"?");
        r.on_bytes(
            b"<Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>\r\n",
            0.12,
        );
        assert_eq!(r.state(), RailState::Idle);
        drain(&mut r);
        r
    }

    #[test]
    fn closed_to_connecting_to_idle() {
        let mut r = rail();
        assert_eq!(r.state(), RailState::Disconnected);
        r.connect();
        assert_eq!(r.state(), RailState::Connecting);
        r.poll(0.0);
        // Pre-banner junk (corrupt EEPROM dump) is tolerated.
        r.on_bytes(b"error:7\r\n$0=10\r\n", 0.05);
        r.on_bytes(BANNER, 0.1);
        assert_eq!(r.state(), RailState::Connecting);
        r.on_bytes(
            b"<Idle|MPos:0.000,0.000,5.000|FS:0,0|WCO:0.000,0.000,0.000>\r\n",
            0.15,
        );
        assert_eq!(r.state(), RailState::Idle);
        assert_eq!(r.position_mm(), Some(5.0));
        let ev = drain(&mut r);
        assert!(ev.contains(&RailEvent::Connected {
            firmware: "Grbl 1.1h ['$' for help]".into()
        }));
        assert_eq!(r.stray_responses, 1, "the pre-banner error:7");
    }

    #[test]
    fn connecting_to_alarm_on_locked_power_up() {
        let mut r = rail();
        r.connect();
        r.poll(0.0);
        r.on_bytes(
            b"Grbl 1.1h ['$' for help]\r\n[MSG:'$H'|'$X' to unlock]\r\n",
            0.1,
        );
        r.on_bytes(b"<Alarm|MPos:0.000,0.000,0.000|FS:0,0>\r\n", 0.2);
        assert_eq!(r.state(), RailState::Alarm);
        assert_eq!(r.move_to(1.0), Err(RailError::Locked));
        r.unlock().unwrap();
        // The `?` asked for by the banner goes out first.
        assert_eq!(r.poll(0.3), b"?$X\n");
        r.on_bytes(b"[MSG:Caution: Unlocked]\r\nok\r\n", 0.31);
        // The state follows GRBL's next report, asked for at once.
        assert_eq!(r.poll(0.32), b"?");
        r.on_bytes(b"<Idle|MPos:0.000,0.000,0.000|FS:0,0>\r\n", 0.33);
        assert_eq!(r.state(), RailState::Idle);
    }

    #[test]
    fn connecting_times_out_to_a_reset_then_to_closed() {
        let mut r = rail();
        r.connect();
        assert_eq!(r.poll(0.0), b"?");
        assert!(r.poll(2.4).is_empty());
        assert_eq!(r.poll(2.6), [grbl::SOFT_RESET]);
        assert_eq!(r.state(), RailState::Connecting);
        r.poll(5.2);
        assert_eq!(r.state(), RailState::Disconnected);
        assert!(matches!(
            drain(&mut r).as_slice(),
            [.., RailEvent::Error(RailError::NoBanner { after_s }), RailEvent::State(RailState::Disconnected)] if *after_s > 5.0
        ));
    }

    #[test]
    fn work_coordinate_moves_wait_for_the_offset() {
        // Default: work coordinates. A status without WCO gives no work position yet.
        let mut r = rail();
        r.connect();
        r.poll(0.0);
        r.on_bytes(BANNER, 0.1);
        r.on_bytes(b"<Idle|MPos:0.000,0.000,5.000|FS:0,0>\r\n", 0.12);
        drain(&mut r);
        assert_eq!(r.position_mm(), None);
        assert!(matches!(r.move_to(10.0), Err(RailError::Busy { .. })));
        // Once the offset arrives the work position is known and the move is accepted.
        r.on_bytes(
            b"<Idle|MPos:0.000,0.000,5.000|FS:0,0|WCO:0.000,0.000,2.000>\r\n",
            0.3,
        );
        assert_eq!(r.position_mm(), Some(3.0));
        r.move_to(10.0).unwrap();
    }

    #[test]
    fn g1_race_idle_before_run_is_not_done() {
        let mut r = GrblRail::new(GrblConfig {
            move_command: MoveCommand::Feed,
            read_settings: false,
            ..GrblConfig::default()
        })
        .unwrap();
        r.connect();
        r.poll(0.0);
        r.on_bytes(BANNER, 0.1);
        r.on_bytes(
            b"<Idle|MPos:0.000,0.000,0.000|WCO:0.000,0.000,0.000>\r\n",
            0.12,
        );
        drain(&mut r);
        r.move_to(10.0).unwrap();
        assert_eq!(r.poll(1.0), b"?G90 G21 G1 Z10.000 F600.000\n?");
        r.on_bytes(b"ok\r\n", 1.01);
        // The status request raced the cycle start: Idle at the old position.
        r.on_bytes(b"<Idle|MPos:0.000,0.000,0.000|FS:0,0>\r\n", 1.02);
        assert_eq!(r.state(), RailState::Moving);
        r.on_bytes(b"<Run|MPos:0.000,0.000,4.000|FS:600,0>\r\n", 1.4);
        assert!(
            !drain(&mut r)
                .iter()
                .any(|e| matches!(e, RailEvent::MoveDone { .. }))
        );
        r.on_bytes(b"<Idle|MPos:0.000,0.000,10.000|FS:0,0>\r\n", 2.1);
        assert!(drain(&mut r).contains(&RailEvent::MoveDone {
            target_mm: 10.0,
            position_mm: 10.0
        }));
        assert_eq!(r.state(), RailState::Idle);
    }

    #[test]
    fn idle_at_target_before_ok_is_not_done() {
        let mut r = ready();
        r.on_bytes(b"<Idle|MPos:0.000,0.000,0.000>\r\n", 0.2);
        r.move_to(0.0).unwrap();
        r.poll(0.3);
        // A report answered before the line was taken: not accepted yet.
        r.on_bytes(b"<Idle|MPos:0.000,0.000,0.000>\r\n", 0.31);
        assert_eq!(r.state(), RailState::Moving);
        r.on_bytes(b"ok\r\n<Idle|MPos:0.000,0.000,0.000>\r\n", 0.32);
        assert!(drain(&mut r).contains(&RailEvent::MoveDone {
            target_mm: 0.0,
            position_mm: 0.0
        }));
    }

    #[test]
    fn moving_to_hold_and_back() {
        let mut r = GrblRail::new(GrblConfig {
            move_command: MoveCommand::Feed,
            read_settings: false,
            ..GrblConfig::default()
        })
        .unwrap();
        r.connect();
        r.poll(0.0);
        r.on_bytes(BANNER, 0.1);
        r.on_bytes(
            b"<Idle|MPos:0.000,0.000,0.000|WCO:0.000,0.000,0.000>\r\n",
            0.12,
        );
        r.move_to(10.0).unwrap();
        r.poll(0.2);
        r.on_bytes(b"ok\r\n<Run|MPos:0.000,0.000,1.000>\r\n", 0.3);
        r.stop_now();
        assert_eq!(r.poll(0.31), b"!?");
        r.on_bytes(b"<Hold:1|MPos:0.000,0.000,2.000>\r\n", 0.35);
        assert_eq!(r.state(), RailState::Hold);
        r.on_bytes(b"<Hold:0|MPos:0.000,0.000,2.500>\r\n", 0.5);
        assert_eq!(r.state(), RailState::Hold);
        r.resume().unwrap();
        assert_eq!(r.poll(0.51), b"~?");
        r.on_bytes(b"<Run|MPos:0.000,0.000,3.000>\r\n", 0.6);
        assert_eq!(r.state(), RailState::Moving);
    }

    #[test]
    fn critical_alarm_suspends_the_silence_timeout_and_reset_recovers() {
        let mut r = ready();
        r.move_to(100.0).unwrap();
        r.poll(0.2);
        r.on_bytes(b"ok\r\n<Jog|MPos:0.000,0.000,3.000>\r\n", 0.3);
        r.on_bytes(b"ALARM:1\r\n", 0.4);
        assert_eq!(r.state(), RailState::Alarm);
        r.on_bytes(b"[MSG:Reset to continue]\r\n", 0.9);
        // No `?` while GRBL ignores them, and no disconnect for the silence.
        assert!(r.poll(10.0).is_empty());
        assert_eq!(r.state(), RailState::Alarm);
        r.reset().unwrap();
        assert_eq!(r.poll(10.1), [grbl::SOFT_RESET]);
        assert_eq!(r.state(), RailState::Connecting);
        r.on_bytes(b"ok\r\n", 10.12); // stray
        r.on_bytes(
            b"Grbl 1.1h ['$' for help]\r\n[MSG:'$H'|'$X' to unlock]\r\n",
            10.15,
        );
        r.poll(10.16);
        r.on_bytes(
            b"<Alarm|MPos:0.000,0.000,3.000|WCO:0.000,0.000,0.000>\r\n",
            10.2,
        );
        assert_eq!(r.state(), RailState::Alarm);
        let ev = drain(&mut r);
        assert!(ev.iter().any(|e| matches!(
            e,
            RailEvent::MoveFailed {
                error: RailError::Alarm { code: 1, .. },
                ..
            }
        )));
        assert_eq!(r.stray_responses, 1);
    }

    #[test]
    fn ready_to_closed_on_silence() {
        let mut r = ready();
        assert_eq!(r.poll(0.5), b"?");
        r.poll(2.0);
        assert_eq!(r.state(), RailState::Idle);
        r.poll(2.2);
        assert_eq!(r.state(), RailState::Disconnected);
    }

    #[test]
    fn garbage_alone_does_not_keep_the_link_alive() {
        let mut r = ready();
        for i in 1..=30 {
            let t = 0.12 + f64::from(i) * 0.1;
            r.on_bytes(b"\xfe\x01noise\r\n", t);
            r.poll(t);
        }
        assert_eq!(r.state(), RailState::Disconnected);
        assert!(r.unrecognized_lines >= 20);
    }

    #[test]
    fn homing_to_idle_without_status_answers() {
        let mut r = ready();
        r.home().unwrap();
        assert_eq!(r.state(), RailState::Homing);
        assert_eq!(r.poll(0.2), b"$H\n");
        // Silent for 10 s while homing: fine.
        r.poll(10.0);
        assert_eq!(r.state(), RailState::Homing);
        r.on_bytes(b"<Home|MPos:0.000,0.000,-1.000>\r\nok\r\n", 11.0);
        assert!(drain(&mut r).contains(&RailEvent::Homed));
        r.on_bytes(b"<Idle|MPos:0.000,0.000,-1.000>\r\n", 11.1);
        assert_eq!(r.state(), RailState::Idle);
        assert_eq!(r.position_mm(), Some(-1.0));
    }

    #[test]
    fn no_ok_for_a_move_times_out() {
        let mut r = ready();
        r.move_to(1.0).unwrap();
        r.poll(0.2);
        for i in 0..20 {
            let t = 0.3 + f64::from(i) * 0.2;
            r.on_bytes(b"<Idle|MPos:0.000,0.000,0.000>\r\n", t);
            r.poll(t);
        }
        let ev = drain(&mut r);
        assert!(ev.iter().any(|e| matches!(e, RailEvent::MoveFailed { error: RailError::NoResponse { command, .. }, .. } if command.starts_with("$J="))), "{ev:?}");
        assert_eq!(r.state(), RailState::Idle);
    }

    #[test]
    fn stop_before_the_ok_repeats_the_jog_cancel() {
        let mut r = ready();
        r.move_to(50.0).unwrap();
        r.poll(0.2);
        r.stop_now();
        assert_eq!(r.poll(0.21), [grbl::JOG_CANCEL, grbl::STATUS_QUERY]);
        r.on_bytes(b"ok\r\n", 0.22);
        assert_eq!(r.poll(0.23), [grbl::JOG_CANCEL, grbl::STATUS_QUERY]);
        r.on_bytes(b"<Idle|MPos:0.000,0.000,0.400>\r\n", 0.25);
        assert!(drain(&mut r).iter().any(|e| matches!(
            e,
            RailEvent::MoveFailed {
                error: RailError::Cancelled,
                ..
            }
        )));
    }
}
