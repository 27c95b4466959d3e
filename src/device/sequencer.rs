//! The capture sequencer: move, settle, capture, save, for every stop of a plan, on its
//! own thread (`capture`).
//!
//! For each stop of the [`CapturePlan`] that is not already in the session file:
//! 1. [`RailCommand::MoveTo`] the target and wait for [`RailEvent::MoveDone`] (a refusal,
//!    a failed move, an alarm or a timeout ends the run with a clear message);
//! 2. wait [`CapturePlan::settle_s`], then the **settle guard**: revolutions received
//!    after that (the first one is discarded, it may have started earlier) are compared
//!    pairwise, consecutive ones; the scans are steady when the median |Δrange| of
//!    matching beams ([`scan_difference_mm`]) is below [`CapturePlan::steady_tolerance_mm`];
//! 3. capture the next [`CapturePlan::revolutions_per_stop`] revolutions;
//! 4. append the stop (at the rail's reported position) to the session and write the
//!    whole session atomically ([`files::write_session`]): a crash or unplug never leaves
//!    a half-written file, and every captured stop is on disk;
//! 5. report [`SequencerEvent::StopCaptured`] and [`SequencerEvent::Progress`] (stop i of
//!    N, ETA from the mean time per stop so far).
//!
//! Commands: [`SequencerCommand::Pause`] (takes effect before the next move),
//! [`Resume`](SequencerCommand::Resume), [`Cancel`](SequencerCommand::Cancel) (abandons
//! the stop in progress; the rail finishes its move) and
//! [`StopNow`](SequencerCommand::StopNow) (feed hold, then as cancel), and for a manual
//! rail [`ConfirmRail`](SequencerCommand::ConfirmRail) in answer to
//! [`SequencerEvent::OperatorPrompt`]. A lidar or rail
//! [`Disconnected`](LidarEvent::Disconnected) event ends the run at once with
//! [`Outcome::Failed`]; the stops captured so far stay on disk. Running again with the same
//! output file continues it: stops whose target is within
//! [`CapturePlan::match_tolerance_mm`] of a stop already in the file are skipped.
//!
//! The sequencer owns the two device handles for the run: dropping the
//! [`SequencerHandle`] stops the run and them (without waiting for the threads), [`SequencerHandle::into_devices`] gives them
//! back (the workbench keeps showing live scans after a capture). Durations are in [`Clock`] seconds.
//!
//! ```
//! use railcal::device::clock::Clock;
//! use railcal::device::rail_driver::RailHandle;
//! use railcal::device::sequencer::*;
//! use railcal::device::sim_rig::{SimRig, SimRigConfig};
//! use railcal::device::source::{LidarHandle, no_waker};
//!
//! let dir = tempfile::tempdir().unwrap();
//! let clock = Clock::scaled(50.0); // the simulated rig, 50x faster than real time
//! let rig = SimRig::new(&SimRigConfig::default().with_clock(clock)).unwrap();
//! let lidar = LidarHandle::spawn(rig.lidar, no_waker()).unwrap();
//! let rail = RailHandle::spawn(rig.rail, no_waker()).unwrap();
//! let cfg = CaptureConfig {
//!     plan: CapturePlan::from_range(0.0, 40.0, 20.0).unwrap(),
//!     out: dir.path().join("s.json"),
//!     sphere_radius_mm: Some(114.0),
//!     rail_toward: railcal::model::RailToward::PlusZ,
//!     notes: None,
//!     clock,
//! };
//! let capture = SequencerHandle::spawn(lidar, rail, cfg, no_waker()).unwrap();
//! let outcome = loop {
//!     match capture.recv_timeout(std::time::Duration::from_secs(10)).unwrap() {
//!         SequencerEvent::Finished { outcome, stops_in_file } => {
//!             assert_eq!(stops_in_file, 3);
//!             break outcome;
//!         }
//!         _ => {}
//!     }
//! };
//! assert_eq!(outcome, Outcome::Completed);
//! let session = railcal::files::read_session(&dir.path().join("s.json")).unwrap().session;
//! assert_eq!(session.stops.len(), 3);
//! ```

use crate::i18n::tr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

mod sweep;

pub use sweep::{END_TOLERANCE_MM, MAX_PASSES, SweepPlan, completed_passes};

use super::clock::Clock;
use super::lidar::revolution::empty_revolutions_warning;
use super::rail::{RailEvent, RailState, TravelLimits};
use super::rail_driver::{RailCommand, RailHandle, RailHandleEvent};
use super::source::{LidarEvent, LidarHandle, Revolution, Waker, send_until_delivered};
use super::worker::{SendError, Worker, WorkerEnds};
use crate::files;
use crate::model::{RailToward, Scan, Session, Stop};

/// What to capture.
#[derive(Debug, Clone, PartialEq)]
pub struct CapturePlan {
    /// Rail targets in capture order, mm.
    pub stops_mm: Vec<f64>,
    /// Complete revolutions kept per stop (≥ 1). Default: 1.
    pub revolutions_per_stop: usize,
    /// Wait after the rail reports the move done, before the settle guard, clock s.
    /// Default: 0.2.
    pub settle_s: f64,
    /// Steady when the median |Δrange| of consecutive revolutions is below this, mm.
    /// Default: 2.4 (3σ of a Delta-2 class lidar, σ ≈ 0.8 mm; the median |Δ| of pure noise
    /// is about 1.35σ). `f64::INFINITY` disables the guard.
    pub steady_tolerance_mm: f64,
    /// Longest wait for steady scans after the settle time, clock s. Default: 10.
    pub steady_timeout_s: f64,
    /// Longest wait for a move to finish, clock s. Default: 120.
    pub move_timeout_s: f64,
    /// Longest wait for one revolution before the lidar counts as silent, clock s.
    /// Default: 3.
    pub revolution_timeout_s: f64,
    /// A stop in the file within this of a target counts as that target captured
    /// (resume), mm. Default: 0.05.
    pub match_tolerance_mm: f64,
    /// A continuous capture instead of stops: the rail sweeps while the lidar spins
    /// (`stops_mm`, `revolutions_per_stop` and the settle guard are then not used).
    /// Default: none.
    pub sweep: Option<SweepPlan>,
}

impl Default for CapturePlan {
    fn default() -> Self {
        Self {
            stops_mm: Vec::new(),
            revolutions_per_stop: 1,
            settle_s: 0.2,
            steady_tolerance_mm: 2.4,
            steady_timeout_s: 10.0,
            move_timeout_s: 120.0,
            revolution_timeout_s: 3.0,
            match_tolerance_mm: 0.05,
            sweep: None,
        }
    }
}

/// A plan that cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// Start, end or step not usable.
    #[error("plan {0}")]
    Range(String),
    /// Some other field.
    #[error("plan: {0}")]
    Invalid(String),
}

/// Most stops a plan may have.
pub const MAX_STOPS: usize = 100_000;

impl CapturePlan {
    /// Stops from `start_mm` to `end_mm` (inclusive, when a whole number of steps away,
    /// within 1e-9 of a step) every `step_mm` (> 0; the sign follows start → end).
    ///
    /// ```
    /// use railcal::device::sequencer::CapturePlan;
    /// let p = CapturePlan::from_range(0.0, 10.0, 2.5).unwrap();
    /// assert_eq!(p.stops_mm, vec![0.0, 2.5, 5.0, 7.5, 10.0]);
    /// let down = CapturePlan::from_range(10.0, 0.0, 5.0).unwrap();
    /// assert_eq!(down.stops_mm, vec![10.0, 5.0, 0.0]);
    /// assert!(CapturePlan::from_range(0.0, 10.0, 0.0).is_err());
    /// ```
    ///
    /// # Errors
    /// [`PlanError::Range`] for non-finite values, a step ≤ 0, or more than [`MAX_STOPS`].
    pub fn from_range(start_mm: f64, end_mm: f64, step_mm: f64) -> Result<Self, PlanError> {
        if !(start_mm.is_finite() && end_mm.is_finite() && step_mm.is_finite()) {
            return Err(PlanError::Range(format!(
                "{start_mm}:{end_mm}:{step_mm}: every value must be a finite number"
            )));
        }
        if step_mm <= 0.0 {
            return Err(PlanError::Range(format!(
                "{start_mm}:{end_mm}:{step_mm}: the step must be > 0 mm"
            )));
        }
        let span = (end_mm - start_mm).abs();
        let n = (span / step_mm + 1e-9).floor();
        if n >= MAX_STOPS as f64 {
            return Err(PlanError::Range(format!(
                "{start_mm}:{end_mm}:{step_mm}: more than {MAX_STOPS} stops"
            )));
        }
        let sign = if end_mm >= start_mm { 1.0 } else { -1.0 };
        let stops_mm = (0..=n as usize)
            .map(|k| start_mm + sign * k as f64 * step_mm)
            .collect();
        Ok(Self {
            stops_mm,
            ..Self::default()
        })
    }

    /// The first stop outside the rail's travel, if any (checked before anything moves).
    #[must_use]
    pub fn first_outside(&self, limits: TravelLimits) -> Option<f64> {
        let ends = self.sweep.as_ref().map(|s| [s.from_mm, s.to_mm]);
        self.stops_mm
            .iter()
            .copied()
            .chain(ends.into_iter().flatten())
            .find(|t| !limits.contains(*t))
    }

    /// A continuous capture of `sweep`.
    #[must_use]
    pub fn continuous(sweep: SweepPlan) -> Self {
        Self {
            sweep: Some(sweep),
            ..Self::default()
        }
    }

    /// Checks the plan.
    ///
    /// # Errors
    /// [`PlanError::Invalid`] naming the first bad field.
    pub fn validate(&self) -> Result<(), PlanError> {
        let bad = |s: String| Err(PlanError::Invalid(s));
        if let Some(sweep) = &self.sweep {
            sweep.validate()?;
        } else if self.stops_mm.is_empty() {
            return bad("no stops".into());
        }
        if self.stops_mm.len() > MAX_STOPS {
            return bad(format!("more than {MAX_STOPS} stops"));
        }
        if let Some(x) = self.stops_mm.iter().find(|x| !x.is_finite()) {
            return bad(format!("stop {x} is not a finite number"));
        }
        if self.revolutions_per_stop == 0 {
            return bad("revolutions per stop must be >= 1".into());
        }
        for (name, v) in [
            ("settle_s", self.settle_s),
            ("match_tolerance_mm", self.match_tolerance_mm),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} = {v} must be a number >= 0"));
            }
        }
        for (name, v) in [
            ("steady_timeout_s", self.steady_timeout_s),
            ("move_timeout_s", self.move_timeout_s),
            ("revolution_timeout_s", self.revolution_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} = {v} must be a positive number"));
            }
        }
        if self.steady_tolerance_mm.is_nan() || self.steady_tolerance_mm <= 0.0 {
            return bad(format!(
                "steady_tolerance_mm = {} must be > 0",
                self.steady_tolerance_mm
            ));
        }
        Ok(())
    }
}

/// Where and how to record.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureConfig {
    /// What to capture.
    pub plan: CapturePlan,
    /// The session file (created, or continued when it exists).
    pub out: PathBuf,
    /// The calibration sphere's radius written to a new session, mm.
    pub sphere_radius_mm: Option<f64>,
    /// Sign convention written to a new session.
    pub rail_toward: RailToward,
    /// Notes written to a new session.
    pub notes: Option<String>,
    /// The time base (must be the devices' clock for a simulated rig).
    pub clock: Clock,
}

/// Commands to a running capture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SequencerCommand {
    /// Pause before the next move.
    Pause,
    /// Continue after a pause.
    Resume,
    /// Abandon the stop in progress and end (captured stops stay on disk).
    Cancel,
    /// Feed hold the rail now, then as cancel.
    StopNow,
    /// Manual rail: the operator confirms the position asked for by
    /// [`SequencerEvent::OperatorPrompt`] (`None`: exactly at the target). A position the
    /// rail refuses (outside its limits) gives a [`SequencerEvent::Warning`] and the prompt
    /// stays open.
    ConfirmRail(Option<f64>),
}

/// Progress of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Stops of the plan that are done (captured now or already in the file).
    pub done: usize,
    /// Stops in the plan.
    pub total: usize,
    /// The stop being worked on (0-based index into the plan), if any.
    pub current: Option<usize>,
    /// What is happening.
    pub phase: Phase,
    /// Estimated clock seconds left (`None` before the first stop of this run is done).
    pub eta_s: Option<f64>,
}

/// What the sequencer is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Moving to the stop.
    Moving,
    /// Waiting for the scans to be steady.
    Settling,
    /// Capturing revolutions.
    Capturing,
    /// Paused between stops.
    Paused,
    /// Finished.
    Done,
}

impl Phase {
    /// The phase in one lowercase word.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Phase::Moving => "moving",
            Phase::Settling => "settling",
            Phase::Capturing => "capturing",
            Phase::Paused => "paused",
            Phase::Done => "done",
        }
    }
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Every stop of the plan is in the file.
    Completed,
    /// Cancelled or stopped on request.
    Cancelled,
    /// Something went wrong (device unplugged, move failed, file error…): the text says
    /// what; the stops captured before it are in the file.
    Failed(String),
}

/// What a capture reports.
#[derive(Debug, Clone, PartialEq)]
pub enum SequencerEvent {
    /// The run started: `already_captured` stops of the plan were found in the file.
    Started {
        /// Stops in the plan.
        total: usize,
        /// Stops of the plan already in the file (skipped).
        already_captured: usize,
    },
    /// The session the run writes, as it stands before its first new stop (the stops of
    /// an unfinished capture it continues included). Sent once, after `Started`; with the
    /// stops of [`SequencerEvent::StopCaptured`] it is the file, without reading it back.
    Session(Box<Session>),
    /// Progress changed.
    Progress(Progress),
    /// A stop was captured and the session written.
    StopCaptured {
        /// The stop, as appended to the file.
        stop: Box<Stop>,
        /// Index of the stop in the plan.
        plan_index: usize,
        /// The rail's reported position, mm.
        rail_mm: f64,
        /// Revolutions rejected by the settle guard before capture.
        unsteady_revolutions: usize,
        /// Stops now in the file.
        stops_in_file: usize,
    },
    /// Manual rail: put the carriage at `target_mm` and confirm with
    /// [`SequencerCommand::ConfirmRail`].
    OperatorPrompt {
        /// Where the operator should put the rail, mm.
        target_mm: f64,
    },
    /// A live revolution, for display (droppable).
    Revolution(Arc<Revolution>),
    /// A warning that does not stop the run (e.g. revolutions dropped).
    Warning(String),
    /// The run ended; the thread is about to exit.
    Finished {
        /// How it ended.
        outcome: Outcome,
        /// Stops in the file.
        stops_in_file: usize,
    },
}

/// The median |Δrange| (mm) between matching beams of two revolutions, or `None` when
/// fewer than 10 beams match.
///
/// Each valid beam of `a` is matched to `b` at the same angle by linear interpolation
/// between the two neighbouring valid beams of `b` that bracket it within 2 angle steps
/// and agree within 50 mm of each other (no interpolation across an edge). `b` must be
/// sorted by angle (lidars yield revolutions in angle order); unsorted input just matches
/// fewer beams.
#[must_use]
pub fn scan_difference_mm(a: &Scan, b: &Scan) -> Option<f64> {
    let mut bv: Vec<(f64, f64)> = (0..b.range_mm.len())
        .filter(|&i| b.is_valid(i))
        .filter_map(|i| Some((*b.angle_deg.get(i)?, *b.range_mm.get(i)?)))
        .filter(|(t, _)| t.is_finite())
        .map(|(t, r)| (t.rem_euclid(360.0), r))
        .collect();
    bv.sort_by(|x, y| x.0.total_cmp(&y.0));
    if bv.len() < 2 {
        return None;
    }
    let step = 360.0 / bv.len().max(1) as f64;
    let max_gap = (2.5 * step).max(0.1);
    let mut diffs = Vec::new();
    for i in (0..a.range_mm.len()).filter(|&i| a.is_valid(i)) {
        let (Some(&t), Some(&r)) = (a.angle_deg.get(i), a.range_mm.get(i)) else {
            continue;
        };
        let t = t.rem_euclid(360.0);
        let j = bv.partition_point(|p| p.0 <= t);
        let (Some(&(t0, r0)), Some(&(t1, r1))) = (
            j.checked_sub(1).and_then(|k| bv.get(k)),
            bv.get(j).or(bv.first()),
        ) else {
            continue;
        };
        let t1 = if t1 < t0 { t1 + 360.0 } else { t1 };
        let gap = t1 - t0;
        if gap > max_gap || (r1 - r0).abs() > 50.0 {
            continue;
        }
        let w = if gap > 0.0 { (t - t0) / gap } else { 0.0 };
        diffs.push((r - (r0 + w * (r1 - r0))).abs());
    }
    if diffs.len() < 10 {
        return None;
    }
    let mid = diffs.len() / 2;
    diffs.select_nth_unstable_by(mid, f64::total_cmp);
    diffs.get(mid).copied()
}

/// A capture running on its own thread (`capture`).
pub struct SequencerHandle {
    worker: Worker<SequencerCommand, SequencerEvent, (LidarHandle, RailHandle)>,
    progress: Arc<Mutex<Option<Progress>>>,
}

impl std::fmt::Debug for SequencerHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SequencerHandle")
            .field("progress", &self.progress())
            .finish_non_exhaustive()
    }
}

impl SequencerHandle {
    /// Starts a capture with `lidar` and `rail`, which it owns until it ends.
    ///
    /// # Errors
    /// The plan is invalid (nothing started), or the OS refused a thread.
    pub fn spawn(
        lidar: LidarHandle,
        rail: RailHandle,
        cfg: CaptureConfig,
        waker: Waker,
    ) -> Result<Self, SpawnError> {
        cfg.plan.validate()?;
        let progress = Arc::new(Mutex::new(None));
        let shared = Arc::clone(&progress);
        let worker = Worker::spawn(
            "capture",
            8,
            256,
            move |ends: WorkerEnds<SequencerCommand, SequencerEvent>| {
                let mut run = Run {
                    lidar,
                    rail,
                    cfg,
                    cmd_rx: ends.commands,
                    event_tx: ends.events,
                    cancel: ends.cancel,
                    waker,
                    progress: shared,
                    session: None,
                    journal: None,
                    paused: false,
                    recent: Vec::new(),
                    last_dropped: 0,
                };
                run.run();
                (run.lidar, run.rail)
            },
        )
        .map_err(SpawnError::Thread)?;
        Ok(Self { worker, progress })
    }

    /// Sends a command without waiting.
    ///
    /// # Errors
    /// The queue is full or the run has ended.
    pub fn send(&self, cmd: SequencerCommand) -> Result<(), SendError> {
        self.worker.send(cmd)
    }

    /// The latest progress.
    #[must_use]
    pub fn progress(&self) -> Option<Progress> {
        self.progress.lock().ok().and_then(|p| *p)
    }

    /// The next event if one is waiting.
    ///
    /// # Errors
    /// [`TryRecvError::Empty`] or [`TryRecvError::Disconnected`] (run ended, all read).
    pub fn try_recv(&self) -> Result<SequencerEvent, TryRecvError> {
        self.worker.try_recv()
    }

    /// The next event, waiting at most `timeout`.
    ///
    /// # Errors
    /// As [`Receiver::recv_timeout`].
    pub fn recv_timeout(&self, timeout: Duration) -> Result<SequencerEvent, RecvTimeoutError> {
        self.worker.recv_timeout(timeout)
    }

    /// Whether the thread is still running.
    #[must_use]
    pub fn is_running(&self) -> bool {
        self.worker.is_running()
    }

    /// Ends the run (cancelling it if it is still going) and gives the two device handles
    /// back, still connected unless a device failed, e.g. for live display after a capture.
    /// `None` if the capture thread panicked. Waits for the thread: on the UI thread,
    /// call it once [`SequencerHandle::is_running`] is false.
    #[must_use]
    pub fn into_devices(self) -> Option<(LidarHandle, RailHandle)> {
        self.worker.shutdown()
    }

    /// Stops the run and both devices and waits for the three threads (the ports are
    /// released and a queued rail stop applied when it returns). Not for the UI thread.
    pub fn shutdown(self) {
        if let Some((lidar, rail)) = self.into_devices() {
            // A device thread that panicked has nothing more to release.
            lidar.shutdown();
            rail.shutdown();
        }
    }
}

/// Why a capture did not start.
#[derive(Debug, thiserror::Error)]
pub enum SpawnError {
    /// The plan is invalid.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// The OS refused to start a thread.
    #[error("starting the capture thread: {0}")]
    Thread(#[source] std::io::Error),
}

/// Why a stop could not be captured (ends the run).
enum Abort {
    Cancelled,
    Failed(String),
}

struct Run {
    lidar: LidarHandle,
    rail: RailHandle,
    cfg: CaptureConfig,
    cmd_rx: Receiver<SequencerCommand>,
    event_tx: SyncSender<SequencerEvent>,
    cancel: Arc<AtomicBool>,
    waker: Waker,
    progress: Arc<Mutex<Option<Progress>>>,
    session: Option<Session>,
    /// The journal every new stop is appended to (compacted into `out` at the end).
    journal: Option<files::CaptureJournal>,
    paused: bool,
    /// Revolutions received, not yet consumed (oldest first).
    recent: Vec<Arc<Revolution>>,
    last_dropped: u64,
}

/// Waits at most this much wall time for device events at a time (bounds command latency).
const TICK: Duration = Duration::from_millis(5);

impl Run {
    fn run(&mut self) {
        let outcome = match self.run_plan() {
            Ok(()) => Outcome::Completed,
            Err(Abort::Cancelled) => Outcome::Cancelled,
            Err(Abort::Failed(m)) => Outcome::Failed(m),
        };
        let outcome = match (self.compact(), outcome) {
            (Ok(()), o) => o,
            (Err(e), Outcome::Failed(m)) => Outcome::Failed(tr!("{m}; and {e}")),
            (Err(e), _) => Outcome::Failed(e),
        };
        let stops_in_file = self.session.as_ref().map_or(0, |s| s.stops.len());
        if let Some(mut p) = self.current_progress() {
            p.phase = Phase::Done;
            p.current = None;
            p.eta_s = (outcome == Outcome::Completed).then_some(0.0);
            self.set_progress(p);
        }
        send_until_delivered(
            &self.event_tx,
            SequencerEvent::Finished {
                outcome,
                stops_in_file,
            },
            &self.cancel,
            &self.waker,
        );
    }

    /// Folds the journal into the session file (the end of every run, whatever its
    /// outcome). A run that captured nothing into a new file leaves no file.
    fn compact(&mut self) -> Result<(), String> {
        let Some(journal) = self.journal.take() else {
            return Ok(());
        };
        let path = journal.path().to_owned();
        match self.session.as_ref().filter(|s| !s.stops.is_empty()) {
            Some(s) => journal.compact(&self.cfg.out, s).map_err(|e| {
                tr!("the session file could not be written ({e}): everything captured is in {}; run the same capture again to fold it in",
                    path.display()
                )
            }),
            None => {
                drop(journal);
                std::fs::remove_file(&path)
                    .map_err(|e| format!("cannot remove {}: {e}", path.display()))
            }
        }
    }

    /// Starts the journal holding the session as it stands (after any recovery).
    fn start_journal(&mut self) -> Result<(), Abort> {
        let session = self.session_mut().clone();
        let journal = files::CaptureJournal::create(&self.cfg.out, &session)
            .map_err(|e| Abort::Failed(tr!("starting the capture journal: {e}")))?;
        self.journal = Some(journal);
        Ok(())
    }

    fn emit(&self, ev: SequencerEvent) {
        send_until_delivered(&self.event_tx, ev, &self.cancel, &self.waker);
    }

    fn current_progress(&self) -> Option<Progress> {
        self.progress.lock().ok().and_then(|p| *p)
    }

    fn set_progress(&self, p: Progress) {
        if let Ok(mut g) = self.progress.lock() {
            *g = Some(p);
        }
        self.emit(SequencerEvent::Progress(p));
    }

    fn phase(&self, phase: Phase, current: Option<usize>) {
        if let Some(mut p) = self.current_progress() {
            p.phase = phase;
            p.current = current;
            self.set_progress(p);
        }
    }

    fn load_existing(&mut self) -> Result<(), Abort> {
        let out = &self.cfg.out;
        match files::recover(out) {
            Ok(Some(r)) => self.emit(SequencerEvent::Warning(tr!(
                "{}: folded in the journal of an interrupted capture ({} stops in the file now{})",
                out.display(),
                r.stops,
                if r.dropped_torn_line {
                    tr!("; the record being written when it stopped was incomplete and is dropped")
                } else {
                    ""
                }
            ))),
            Ok(None) => {}
            Err(e) => {
                return Err(Abort::Failed(tr!(
                    "cannot fold in the journal of an interrupted capture: {e}"
                )));
            }
        }
        if !out.exists() {
            return Ok(());
        }
        let loaded = files::read_session(out).map_err(|e| {
            Abort::Failed(tr!(
                "cannot continue the existing session (move it away to start afresh): {e}"
            ))
        })?;
        if let (Some(a), Some(b)) = (loaded.session.sphere_radius_mm, self.cfg.sphere_radius_mm)
            && (a - b).abs() > 1e-9
        {
            return Err(Abort::Failed(tr!(
                "{}: the existing session has sphere radius {a} mm, this capture {b} mm: use another --out",
                out.display()
            )));
        }
        if loaded.session.rail_toward != self.cfg.rail_toward {
            return Err(Abort::Failed(tr!(
                "{}: the existing session has rail_toward {}, this capture {}",
                out.display(),
                loaded.session.rail_toward.as_str(),
                self.cfg.rail_toward.as_str()
            )));
        }
        self.session = Some(loaded.session);
        Ok(())
    }

    fn is_captured(&self, target_mm: f64) -> bool {
        self.session.as_ref().is_some_and(|s| {
            s.stops
                .iter()
                .any(|st| (st.rail_mm - target_mm).abs() <= self.cfg.plan.match_tolerance_mm)
        })
    }

    fn run_plan(&mut self) -> Result<(), Abort> {
        if let Some(dir) = self.cfg.out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| Abort::Failed(tr!("cannot create {}: {e}", dir.display())))?;
        }
        self.load_existing()?;
        if let Some(sweep) = self.cfg.plan.sweep.clone() {
            return self.run_sweep(&sweep);
        }
        self.start_journal()?;
        self.wait_rail_settled()?;
        let plan = self.cfg.plan.clone();
        let total = plan.stops_mm.len();
        let todo: Vec<usize> = (0..total)
            .filter(|&i| plan.stops_mm.get(i).is_some_and(|&t| !self.is_captured(t)))
            .collect();
        let already = total - todo.len();
        self.emit(SequencerEvent::Started {
            total,
            already_captured: already,
        });
        let session = self.session_mut().clone();
        self.emit(SequencerEvent::Session(Box::new(session)));
        self.set_progress(Progress {
            done: already,
            total,
            current: None,
            phase: Phase::Moving,
            eta_s: None,
        });
        let clock = self.cfg.clock;
        let t_start = clock.now_s();
        let mut done_now = 0usize;
        for (k, &i) in todo.iter().enumerate() {
            self.wait_if_paused()?;
            let target = plan.stops_mm.get(i).copied().unwrap_or_default();
            let (rail_mm, unsteady, scans) = self.capture_stop(i, target)?;
            let empty = scans.iter().filter(|s| s.valid_count() == 0).count();
            if let Some(w) = empty_revolutions_warning(empty, scans.len()) {
                self.emit(SequencerEvent::Warning(tr!("stop at {rail_mm} mm: {w}")));
            }
            let (stops_in_file, stop) = self.append_and_save(rail_mm, scans)?;
            done_now += 1;
            let per_stop = (clock.now_s() - t_start) / done_now as f64;
            let left = todo.len() - k - 1;
            self.emit(SequencerEvent::StopCaptured {
                stop: Box::new(stop),
                plan_index: i,
                rail_mm,
                unsteady_revolutions: unsteady,
                stops_in_file,
            });
            self.set_progress(Progress {
                done: already + done_now,
                total,
                current: None,
                phase: Phase::Moving,
                eta_s: Some(per_stop * left as f64),
            });
        }
        Ok(())
    }

    /// The session being written: the file's (when continuing one), else a new one with
    /// this rig's metadata and no stops yet.
    fn session_mut(&mut self) -> &mut Session {
        self.session.get_or_insert_with(|| Session {
            sphere_radius_mm: self.cfg.sphere_radius_mm,
            rail_toward: self.cfg.rail_toward,
            lidar: Some(self.lidar.info().clone()),
            rail: Some(self.rail.info().clone()),
            notes: self.cfg.notes.clone(),
            captured_utc: Some(crate::report::rfc3339_now()),
            motion: crate::model::Motion::StopAndGo,
            rail_track: None,
            stops: Vec::new(),
        })
    }

    /// Appends a stop to the journal and the session; the stops now in it and a copy of
    /// the new one. Costs the same for the first stop as for the thousandth.
    fn append_and_save(&mut self, rail_mm: f64, scans: Vec<Scan>) -> Result<(usize, Stop), Abort> {
        let stop = Stop { rail_mm, scans };
        if let Some(j) = self.journal.as_mut() {
            // Not on disk: do not pretend it is.
            j.append_stop(&stop)
                .map_err(|e| Abort::Failed(tr!("saving the stop: {e}")))?;
        }
        let session = self.session_mut();
        session.stops.push(stop.clone());
        Ok((session.stops.len(), stop))
    }

    /// Waits while the rail is still moving or homing (e.g. finishing the move of a run
    /// cancelled just before), so the first move is not refused as busy.
    fn wait_rail_settled(&mut self) -> Result<(), Abort> {
        let clock = self.cfg.clock;
        let t0 = clock.now_s();
        while matches!(
            self.rail.status().state,
            RailState::Moving | RailState::Homing
        ) {
            self.poll_commands()?;
            if clock.now_s() - t0 > self.cfg.plan.move_timeout_s {
                return Err(Abort::Failed(tr!(
                    "the rail was still moving after {} s before the first stop",
                    self.cfg.plan.move_timeout_s
                )));
            }
            self.pump_devices(Duration::from_millis(5))?;
        }
        Ok(())
    }

    /// Handles commands; `Err` on cancel / stop-now.
    fn poll_commands(&mut self) -> Result<(), Abort> {
        if self.cancel.load(Ordering::SeqCst) {
            return Err(Abort::Cancelled);
        }
        loop {
            match self.cmd_rx.try_recv() {
                Ok(SequencerCommand::Pause) => self.paused = true,
                Ok(SequencerCommand::Resume) => self.paused = false,
                Ok(SequencerCommand::Cancel) => return Err(Abort::Cancelled),
                Ok(SequencerCommand::StopNow) => {
                    // A rail thread that has ended shows as its Disconnected event.
                    self.rail.send_waiting(RailCommand::StopNow).ok();
                    return Err(Abort::Cancelled);
                }
                Ok(SequencerCommand::ConfirmRail(p)) => {
                    // As above: an ended rail thread reports itself.
                    self.rail.send_waiting(RailCommand::Confirm(p)).ok();
                }
                Err(TryRecvError::Empty) => return Ok(()),
                Err(TryRecvError::Disconnected) => return Err(Abort::Cancelled),
            }
        }
    }

    fn wait_if_paused(&mut self) -> Result<(), Abort> {
        self.poll_commands()?;
        if !self.paused {
            return Ok(());
        }
        let current = self.current_progress().and_then(|p| p.current);
        self.phase(Phase::Paused, current);
        while self.paused {
            self.poll_commands()?;
            // Keep draining the devices: a disconnect while paused ends the run too.
            self.pump_devices(TICK)?;
            self.recent.clear();
        }
        Ok(())
    }

    /// Drains both devices for up to `wait`; returns the rail events seen.
    fn pump_devices(&mut self, wait: Duration) -> Result<Vec<RailEvent>, Abort> {
        let mut rail_events = Vec::new();
        let deadline = Instant::now() + wait;
        loop {
            let mut any = false;
            loop {
                match self.lidar.try_recv() {
                    Ok(LidarEvent::Revolution(r)) => {
                        any = true;
                        match self
                            .event_tx
                            .try_send(SequencerEvent::Revolution(Arc::clone(&r)))
                        {
                            Ok(()) => (self.waker)(),
                            Err(TrySendError::Full(_)) => {}
                            Err(TrySendError::Disconnected(_)) => return Err(Abort::Cancelled),
                        }
                        self.recent.push(r);
                    }
                    Ok(LidarEvent::Health(h)) => {
                        if h.dropped_revolutions > self.last_dropped {
                            self.emit(SequencerEvent::Warning(tr!(
                                "{} lidar revolutions dropped (capture thread behind)",
                                h.dropped_revolutions - self.last_dropped
                            )));
                            self.last_dropped = h.dropped_revolutions;
                        }
                    }
                    Ok(LidarEvent::Disconnected(why)) => {
                        return Err(Abort::Failed(tr!(
                            "the lidar was disconnected ({why}); the captured stops are saved, run the same capture again to continue"
                        )));
                    }
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => {
                        return Err(Abort::Failed(
                            tr!("the lidar thread ended; the captured stops are saved").into(),
                        ));
                    }
                }
            }
            loop {
                match self.rail.try_recv() {
                    Ok(RailHandleEvent::Rail(ev)) => {
                        any = true;
                        rail_events.push(ev);
                    }
                    Ok(RailHandleEvent::Refused {
                        command: RailCommand::Confirm(p),
                        error,
                    }) => {
                        // The operator can retype: the prompt stays open.
                        self.emit(SequencerEvent::Warning(tr!(
                            "position {p:?} not accepted: {error}"
                        )));
                    }
                    Ok(RailHandleEvent::Refused { command, error }) => {
                        return Err(Abort::Failed(tr!("the rail refused {command:?}: {error}")));
                    }
                    Ok(RailHandleEvent::Disconnected(why)) => {
                        return Err(Abort::Failed(tr!(
                            "the rail was disconnected ({why}); the captured stops are saved, run the same capture again to continue"
                        )));
                    }
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => {
                        return Err(Abort::Failed(
                            tr!("the rail thread ended; the captured stops are saved").into(),
                        ));
                    }
                }
            }
            for ev in &rail_events {
                if let RailEvent::Alarm { code, message } = ev {
                    return Err(Abort::Failed(tr!("rail alarm {code}: {message}")));
                }
            }
            if any || Instant::now() >= deadline {
                return Ok(rail_events);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn capture_stop(
        &mut self,
        index: usize,
        target_mm: f64,
    ) -> Result<(f64, usize, Vec<Scan>), Abort> {
        let clock = self.cfg.clock;
        let plan = self.cfg.plan.clone();
        let rail_mm = self.move_and_wait(index, target_mm)?;
        self.settle(Some(index))?;
        // The first revolution after the settle time may have started before it: skip it.
        let mut skip_first = true;
        let mut previous: Option<Arc<Revolution>> = None;
        let mut unsteady = 0usize;
        let t_steady = clock.now_s();
        let guard = plan.steady_tolerance_mm.is_finite();
        let mut last_rev_s = clock.now_s();
        let first_kept: Option<Arc<Revolution>> = loop {
            self.poll_commands()?;
            self.check_rail_still(target_mm)?;
            let revs = self.next_revolutions(&mut last_rev_s)?;
            let mut steady_found = None;
            let mut revs = revs.into_iter();
            for r in revs.by_ref() {
                if skip_first {
                    skip_first = false;
                    continue;
                }
                if !guard {
                    steady_found = Some(r);
                    break;
                }
                if let Some(p) = &previous {
                    // Two revolutions without a single return (a covered lidar) agree: the
                    // stop is kept, and warned about once captured.
                    let both_empty = p.scan.valid_count() == 0 && r.scan.valid_count() == 0;
                    match scan_difference_mm(&p.scan, &r.scan)
                        .map(|d| d <= plan.steady_tolerance_mm)
                        .or(both_empty.then_some(true))
                    {
                        Some(true) => {
                            steady_found = Some(r);
                            break;
                        }
                        _ => unsteady += 1,
                    }
                }
                previous = Some(r);
            }
            if let Some(r) = steady_found {
                // Revolutions after the steady one are capture material.
                let mut rest: Vec<_> = revs.collect();
                rest.append(&mut self.recent);
                self.recent = rest;
                break Some(r);
            }
            if clock.now_s() - t_steady > plan.steady_timeout_s {
                return Err(Abort::Failed(tr!(
                    "the scans at {rail_mm} mm did not become steady within {} s (median |Δrange| between revolutions above {} mm): is something moving in the scene?",
                    plan.steady_timeout_s,
                    plan.steady_tolerance_mm
                )));
            }
        };
        // 3. Capture: the steady revolution and the ones after it.
        self.phase(Phase::Capturing, Some(index));
        let mut scans: Vec<Scan> = first_kept.iter().map(|r| r.scan.without_times()).collect();
        while scans.len() < plan.revolutions_per_stop {
            self.poll_commands()?;
            self.check_rail_still(target_mm)?;
            for r in self.next_revolutions(&mut last_rev_s)? {
                if scans.len() < plan.revolutions_per_stop {
                    scans.push(r.scan.without_times());
                }
            }
        }
        Ok((rail_mm, unsteady, scans))
    }

    /// Moves to `target_mm` (at the rail's ordinary feed) and waits until the rail reports
    /// it done; the reported position. Revolutions received meanwhile are not kept.
    fn move_and_wait(&mut self, index: usize, target_mm: f64) -> Result<f64, Abort> {
        let clock = self.cfg.clock;
        let timeout_s = self.cfg.plan.move_timeout_s;
        self.phase(Phase::Moving, Some(index));
        self.pump_devices(Duration::ZERO)?;
        // An ended rail thread reports itself on the next pump.
        self.rail.send_waiting(RailCommand::MoveTo(target_mm)).ok();
        let t_move = clock.now_s();
        loop {
            self.poll_commands()?;
            let evs = self.pump_devices(TICK)?;
            // Scans taken while moving are never kept: do not hoard them.
            self.recent.clear();
            for ev in evs {
                match ev {
                    RailEvent::MoveDone {
                        target_mm: t,
                        position_mm,
                    } if (t - target_mm).abs() < 1e-9 => return Ok(position_mm),
                    RailEvent::MoveFailed {
                        target_mm: t,
                        error,
                    } => {
                        return Err(Abort::Failed(tr!("the move to {t} mm failed: {error}")));
                    }
                    RailEvent::Error(e) => {
                        return Err(Abort::Failed(tr!("rail: {e}")));
                    }
                    RailEvent::AwaitingOperator { target_mm: t } => {
                        self.emit(SequencerEvent::OperatorPrompt { target_mm: t });
                    }
                    _ => {}
                }
            }
            if clock.now_s() - t_move > timeout_s {
                return Err(Abort::Failed(tr!(
                    "the move to {target_mm} mm did not finish within {timeout_s} s (rail {})",
                    self.rail.status().state
                )));
            }
        }
    }

    /// The fixed wait after a move ([`CapturePlan::settle_s`]); revolutions received
    /// meanwhile are not kept.
    fn settle(&mut self, index: Option<usize>) -> Result<(), Abort> {
        self.phase(Phase::Settling, index);
        let settle_until = Instant::now() + self.cfg.clock.wall(self.cfg.plan.settle_s);
        while Instant::now() < settle_until {
            self.poll_commands()?;
            self.pump_devices(TICK.min(settle_until.saturating_duration_since(Instant::now())))?;
        }
        self.recent.clear();
        Ok(())
    }

    /// Fails when the rail left Idle during settle or capture (moved by someone else).
    fn check_rail_still(&self, target_mm: f64) -> Result<(), Abort> {
        match self.rail.status().state {
            RailState::Idle => Ok(()),
            s => Err(Abort::Failed(tr!(
                "the rail left idle ({s}) while capturing at {target_mm} mm"
            ))),
        }
    }

    /// Waits for revolutions (at least one, or fails after the revolution timeout).
    fn next_revolutions(&mut self, last_rev_s: &mut f64) -> Result<Vec<Arc<Revolution>>, Abort> {
        let clock = self.cfg.clock;
        loop {
            self.pump_devices(TICK)?;
            if !self.recent.is_empty() {
                *last_rev_s = clock.now_s();
                return Ok(std::mem::take(&mut self.recent));
            }
            if clock.now_s() - *last_rev_s > self.cfg.plan.revolution_timeout_s {
                return Err(Abort::Failed(tr!(
                    "no revolution from the lidar for {} s",
                    self.cfg.plan.revolution_timeout_s
                )));
            }
            self.poll_commands()?;
        }
    }
}
