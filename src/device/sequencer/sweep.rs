//! Continuous capture: the rail sweeps between two positions while the lidar spins, and
//! every revolution is recorded with its returns' times and the rail's reports
//! (`docs/formats.md`, "Continuous motion").
//!
//! A run of a [`SweepPlan`]:
//! 1. moves (at the rail's ordinary feed) to where the next pass starts and waits
//!    [`CapturePlan::settle_s`](super::CapturePlan::settle_s);
//! 2. records still for [`SweepPlan::dwell_s`], then sweeps pass after pass
//!    ([`RailCommand::SweepTo`] at the pass's feed: GRBL is polled at 20 Hz meanwhile),
//!    turning straight round at each end, then records still for `dwell_s` again;
//! 3. all the while keeps every rail report (its receipt time and position) as the rail
//!    track, and every revolution as its own stop, once the track covers it: a revolution
//!    waits until a report later than its last return has arrived, so that everything in
//!    the journal can be interpolated. The stop's `rail_mm` is the track at its first
//!    return (the solver interpolates each return itself).
//!
//! Times: the lidar's per-return `t_s` and the rail's `received_s` are seconds of the
//! same [`Clock`](super::Clock); the session stores them shifted so that a new session
//! starts near 0 and a continued one carries on one second after its last report (the
//! track stays strictly increasing across runs). A lidar source that gives no per-return
//! times gets them from the revolution's receipt, spread evenly over one revolution
//! period, with a warning: such times carry the receipt's jitter.
//!
//! Resume: the passes already done are counted from the track of the session in the file
//! ([`completed_passes`]): a pass counts when the rail went from one end to the other. An
//! interrupted pass is swept again from its start; what it recorded stays in the file.

use crate::i18n::tr;
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use super::{Abort, Phase, PlanError, Progress, Run, SequencerEvent, TICK};
use crate::device::rail::RailEvent;
use crate::device::rail_driver::RailCommand;
use crate::device::source::Revolution;
use crate::model::{Motion, RailTrack, Scan};

/// A continuous capture: `passes` traversals between `from_mm` and `to_mm`.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepPlan {
    /// Where the first pass starts, mm.
    pub from_mm: f64,
    /// Where it ends (the second pass comes back), mm.
    pub to_mm: f64,
    /// Feeds, mm/min (at least one): each in turn for a pass there and back, pass k at
    /// `feeds_mm_per_min[(k / 2) % len]`, so that every feed is swept both ways (what lets
    /// the diagnostics tell backlash from latency).
    pub feeds_mm_per_min: Vec<f64>,
    /// Traversals, either way (≥ 1).
    pub passes: usize,
    /// Recorded standing still before the first pass and after the last, clock s.
    /// Default: 0.5.
    pub dwell_s: f64,
}

/// Longest plan, in passes.
pub const MAX_PASSES: usize = 10_000;
/// How close to an end of the sweep the track must come for a pass to count as done, mm.
pub const END_TOLERANCE_MM: f64 = 0.5;
/// Gap between the last report of a continued session and the first of the new run, s.
const RESUME_GAP_S: f64 = 1.0;

impl SweepPlan {
    /// `passes` sweeps between `from_mm` and `to_mm` at `feeds_mm_per_min` (each there and
    /// back, in turn).
    ///
    /// ```
    /// use railcal::device::sequencer::SweepPlan;
    /// let p = SweepPlan::new(0.0, 300.0, vec![1200.0, 600.0], 4).unwrap();
    /// assert_eq!((p.pass_start(1), p.pass_end(1), p.feed(1)), (300.0, 0.0, 1200.0));
    /// assert_eq!((p.pass_start(2), p.feed(2), p.feed(3)), (0.0, 600.0, 600.0));
    /// assert!(p.offset_observable());
    /// assert!(SweepPlan::new(0.0, 300.0, vec![1200.0], 1).unwrap().offset_note().is_some());
    /// assert!(SweepPlan::new(0.0, 0.0, vec![1200.0], 2).is_err());
    /// ```
    ///
    /// # Errors
    /// As [`SweepPlan::validate`].
    pub fn new(
        from_mm: f64,
        to_mm: f64,
        feeds_mm_per_min: Vec<f64>,
        passes: usize,
    ) -> Result<Self, PlanError> {
        let plan = Self {
            from_mm,
            to_mm,
            feeds_mm_per_min,
            passes,
            dwell_s: 0.5,
        };
        plan.validate()?;
        Ok(plan)
    }

    /// Checks the plan.
    ///
    /// # Errors
    /// [`PlanError::Invalid`] naming the first bad field.
    pub fn validate(&self) -> Result<(), PlanError> {
        let bad = |s: String| Err(PlanError::Invalid(s));
        if !(self.from_mm.is_finite() && self.to_mm.is_finite()) {
            return bad("the sweep's ends must be finite numbers of mm".into());
        }
        if (self.to_mm - self.from_mm).abs() < 2.0 * END_TOLERANCE_MM {
            return bad(format!(
                "the sweep {}:{} mm is shorter than {} mm",
                self.from_mm,
                self.to_mm,
                2.0 * END_TOLERANCE_MM
            ));
        }
        if self.feeds_mm_per_min.is_empty() {
            return bad("a sweep needs a feed".into());
        }
        if let Some(f) = self
            .feeds_mm_per_min
            .iter()
            .find(|f| !(f.is_finite() && **f > 0.0))
        {
            return bad(format!("feed {f} mm/min: must be a positive number"));
        }
        if self.passes == 0 || self.passes > MAX_PASSES {
            return bad(format!(
                "passes {}: must be in 1..={MAX_PASSES}",
                self.passes
            ));
        }
        if !(self.dwell_s.is_finite() && self.dwell_s >= 0.0) {
            return bad(format!("dwell {} s: must be a number >= 0", self.dwell_s));
        }
        Ok(())
    }

    /// Where pass `k` (0-based) starts, mm.
    #[must_use]
    pub fn pass_start(&self, k: usize) -> f64 {
        if k.is_multiple_of(2) {
            self.from_mm
        } else {
            self.to_mm
        }
    }

    /// Where pass `k` ends, mm.
    #[must_use]
    pub fn pass_end(&self, k: usize) -> f64 {
        self.pass_start(k + 1)
    }

    /// The feed of pass `k`, mm/min.
    #[must_use]
    pub fn feed(&self, k: usize) -> f64 {
        let n = self.feeds_mm_per_min.len().max(1);
        self.feeds_mm_per_min
            .get((k / 2) % n)
            .copied()
            .unwrap_or(1.0)
    }

    /// Clock seconds passes `k..` take at their feeds (ramps and dwell not counted).
    #[must_use]
    pub fn motion_s_from(&self, k: usize) -> f64 {
        let span = (self.to_mm - self.from_mm).abs();
        (k..self.passes).map(|j| span / self.feed(j) * 60.0).sum()
    }

    /// Whether the time offset can be told from the rail positions: a constant offset at
    /// one constant speed shifts every position equally, exactly as a shifted rail origin
    /// would, so the plan must reverse (two passes or more) to tell them apart.
    #[must_use]
    pub fn offset_observable(&self) -> bool {
        self.passes >= 2
    }

    /// Why the time offset will not be determined, when it will not.
    #[must_use]
    pub fn offset_note(&self) -> Option<String> {
        (!self.offset_observable()).then(|| {
            "one pass at one speed cannot tell the lidar–rail time offset from a shift of the rail's origin: the solve will hold it at 0. Sweep there and back (2 passes or more) to calibrate it".to_owned()
        })
    }

    /// The ends of the sweep, low then high.
    fn span(&self) -> (f64, f64) {
        (self.from_mm.min(self.to_mm), self.from_mm.max(self.to_mm))
    }
}

/// Passes of `plan` the track has done: end-to-end traversals, counted each time the
/// track reaches one end of the sweep (within [`END_TOLERANCE_MM`]) after the other.
///
/// ```
/// use railcal::device::sequencer::{SweepPlan, completed_passes};
/// use railcal::model::RailTrack;
/// let plan = SweepPlan::new(0.0, 100.0, vec![600.0], 4).unwrap();
/// let track = RailTrack { t_s: vec![0.0, 1.0, 2.0, 3.0, 4.0], rail_mm: vec![0.0, 50.0, 100.0, 60.0, 20.0] };
/// assert_eq!(completed_passes(&track, &plan), 1); // there, and half way back
/// ```
#[must_use]
pub fn completed_passes(track: &RailTrack, plan: &SweepPlan) -> usize {
    let near = |x: f64, end: f64| (x - end).abs() <= END_TOLERANCE_MM;
    let mut last_end: Option<bool> = None; // true: at `to_mm`
    let mut passes = 0;
    for &x in &track.rail_mm {
        let here = if near(x, plan.from_mm) {
            Some(false)
        } else if near(x, plan.to_mm) {
            Some(true)
        } else {
            None
        };
        if let Some(end) = here {
            if last_end.is_some_and(|e| e != end) {
                passes += 1;
            }
            last_end = Some(end);
        }
    }
    passes
}

/// What a sweep has received but not yet saved.
struct Recorder {
    /// Session time = clock time + shift, s.
    shift_s: f64,
    /// Rail reports received since the last save (session time, mm).
    new_track: Vec<(f64, f64)>,
    /// The last report's session time (the track must increase strictly).
    last_report_s: f64,
    /// Revolutions waiting for a report after their last return.
    pending: VecDeque<Scan>,
    /// Whether revolutions are taken (not before the first pass's dwell).
    taking: bool,
    /// The lidar's revolution period, from receipts, for sources without per-return times.
    period: ReceiptPeriod,
    warned_untimed: bool,
}

/// A smoothed revolution period from consecutive receipts.
#[derive(Default)]
struct ReceiptPeriod {
    last: Option<Instant>,
    period_s: Option<f64>,
}

impl ReceiptPeriod {
    fn update(&mut self, received: Instant, clock: super::Clock) -> f64 {
        if let Some(prev) = self.last {
            let dt = clock.clock_s(received.saturating_duration_since(prev));
            if dt > 0.0 {
                self.period_s = Some(match self.period_s {
                    // A slow average: receipts jitter, the motor speed does not.
                    Some(p) => 0.9 * p + 0.1 * dt,
                    None => dt,
                });
            }
        }
        self.last = Some(received);
        self.period_s.unwrap_or(0.1)
    }
}

impl Run {
    /// Runs a continuous capture (see the module docs).
    pub(super) fn run_sweep(&mut self, plan: &SweepPlan) -> Result<(), Abort> {
        if let Some(s) = &self.session
            && s.motion != Motion::Continuous
        {
            return Err(Abort::Failed(tr!(
                "{} is a stop-and-go session: record the continuous capture into another --out",
                self.cfg.out.display()
            )));
        }
        let done_before = self
            .session
            .as_ref()
            .and_then(|s| s.rail_track.as_ref())
            .map_or(0, |t| completed_passes(t, plan))
            .min(plan.passes);
        self.session_mut().motion = Motion::Continuous;
        self.start_journal()?;
        self.wait_rail_settled()?;
        self.emit(SequencerEvent::Started {
            total: plan.passes,
            already_captured: done_before,
        });
        let session = self.session_mut().clone();
        self.emit(SequencerEvent::Session(Box::new(session)));
        if done_before >= plan.passes {
            return Ok(());
        }
        let progress =
            |done: usize, current: Option<usize>, phase: Phase, eta: Option<f64>| Progress {
                done,
                total: plan.passes,
                current,
                phase,
                eta_s: eta,
            };
        let eta = |k: usize| Some(plan.motion_s_from(k) + plan.dwell_s);
        self.set_progress(progress(
            done_before,
            Some(done_before),
            Phase::Moving,
            eta(done_before),
        ));
        // 1. To the start of the next pass, and settle.
        self.move_and_wait(done_before, plan.pass_start(done_before))?;
        self.settle(Some(done_before))?;
        // 2. Record: still, the passes, still.
        let clock = self.cfg.clock;
        let now = clock.now_s();
        let last_in_file = self
            .session
            .as_ref()
            .and_then(|s| s.rail_track.as_ref())
            .and_then(|t| t.t_s.last().copied());
        let mut rec = Recorder {
            shift_s: last_in_file.map_or(-now, |last| last + RESUME_GAP_S - now),
            new_track: Vec::new(),
            last_report_s: last_in_file.unwrap_or(f64::NEG_INFINITY),
            pending: VecDeque::new(),
            taking: true,
            period: ReceiptPeriod::default(),
            warned_untimed: false,
        };
        self.recent.clear();
        self.set_progress(progress(
            done_before,
            Some(done_before),
            Phase::Capturing,
            eta(done_before),
        ));
        self.record_for(&mut rec, plan.dwell_s)?;
        let (lo, hi) = plan.span();
        for k in done_before..plan.passes {
            self.wait_if_paused_recording(&mut rec)?;
            let (target_mm, feed) = (plan.pass_end(k), plan.feed(k));
            self.set_progress(progress(k, Some(k), Phase::Capturing, eta(k)));
            // An ended rail thread reports itself on the next pump.
            self.rail
                .send_waiting(RailCommand::SweepTo {
                    target_mm,
                    feed_mm_per_min: feed,
                })
                .ok();
            let budget_s = (hi - lo) / feed * 60.0 * 1.5 + self.cfg.plan.move_timeout_s;
            let t0 = clock.now_s();
            loop {
                self.poll_commands()?;
                let done = self.record_step(&mut rec, Some(target_mm))?;
                if done {
                    break;
                }
                if clock.now_s() - t0 > budget_s {
                    return Err(Abort::Failed(tr!(
                        "the sweep to {target_mm} mm at {feed} mm/min did not finish within {budget_s:.0} s (rail {})",
                        self.rail.status().state
                    )));
                }
            }
        }
        self.set_progress(progress(
            plan.passes,
            None,
            Phase::Capturing,
            Some(plan.dwell_s),
        ));
        self.record_for(&mut rec, plan.dwell_s)?;
        rec.taking = false;
        self.drain_pending(&mut rec)?;
        // Revolutions that began before the first report are the recording's start, not a
        // loss; one still waiting at the end is.
        if !rec.pending.is_empty() {
            self.emit(SequencerEvent::Warning(tr!(
                "the last {} revolution(s) were not kept: no rail report came after them",
                rec.pending.len()
            )));
        }
        self.flush_track(&mut rec)?;
        Ok(())
    }

    /// Records for `duration_s` clock seconds.
    fn record_for(&mut self, rec: &mut Recorder, duration_s: f64) -> Result<(), Abort> {
        let until = Instant::now() + self.cfg.clock.wall(duration_s);
        while Instant::now() < until {
            self.poll_commands()?;
            self.record_step(rec, None)?;
        }
        Ok(())
    }

    /// Takes no new revolutions and gives those still waiting the reports of a little more
    /// time (at most two revolution timeouts).
    fn drain_pending(&mut self, rec: &mut Recorder) -> Result<(), Abort> {
        let clock = self.cfg.clock;
        let t0 = clock.now_s();
        while !rec.pending.is_empty()
            && clock.now_s() - t0 < 2.0 * self.cfg.plan.revolution_timeout_s
        {
            self.poll_commands()?;
            self.record_step(rec, None)?;
        }
        Ok(())
    }

    /// While paused between passes, the rail stands still: reports are still kept (the
    /// track stays continuous), revolutions are not.
    fn wait_if_paused_recording(&mut self, rec: &mut Recorder) -> Result<(), Abort> {
        self.poll_commands()?;
        if !self.paused {
            return Ok(());
        }
        let current = self.current_progress().and_then(|p| p.current);
        // The pass's last revolutions are saved before the pause is announced: paused
        // means everything of the pass is in.
        rec.taking = false;
        self.drain_pending(rec)?;
        self.phase(Phase::Paused, current);
        while self.paused {
            self.poll_commands()?;
            self.record_step(rec, None)?;
        }
        rec.taking = true;
        self.phase(Phase::Capturing, current);
        Ok(())
    }

    /// One pump of the devices: keeps reports and revolutions, saves what the track
    /// covers. `true` when the sweep to `sweep_target` reported done.
    fn record_step(
        &mut self,
        rec: &mut Recorder,
        sweep_target: Option<f64>,
    ) -> Result<bool, Abort> {
        let events = self.pump_devices(TICK)?;
        let mut done = false;
        for ev in events {
            if let Some((t, position_mm)) = ev.stamped_position() {
                let t = t + rec.shift_s;
                if t > rec.last_report_s && position_mm.is_finite() {
                    rec.new_track.push((t, position_mm));
                    rec.last_report_s = t;
                }
                continue;
            }
            match ev {
                RailEvent::MoveDone { target_mm, .. }
                    if sweep_target.is_some_and(|s| (s - target_mm).abs() < 1e-9) =>
                {
                    done = true;
                }
                RailEvent::MoveFailed { target_mm, error } => {
                    return Err(Abort::Failed(tr!(
                        "the sweep to {target_mm} mm failed: {error}"
                    )));
                }
                RailEvent::Error(e) => return Err(Abort::Failed(tr!("rail: {e}"))),
                _ => {}
            }
        }
        let revolutions = std::mem::take(&mut self.recent);
        if rec.taking {
            for r in revolutions {
                if let Some(scan) = self.timed_scan(rec, &r) {
                    rec.pending.push_back(scan);
                }
            }
        }
        self.save_covered(rec)?;
        Ok(done)
    }

    /// The revolution's scan with its times on the session clock; `None` for a scan with
    /// no return at all (nothing to place).
    fn timed_scan(&mut self, rec: &mut Recorder, r: &Arc<Revolution>) -> Option<Scan> {
        let n = r.scan.angle_deg.len();
        if n == 0 {
            return None;
        }
        let clock = self.cfg.clock;
        let period_s = rec.period.update(r.received, clock);
        let mut scan = r.scan.clone();
        let times = match scan.t_s.take().filter(|t| t.len() == n) {
            Some(t) => t,
            None => {
                if !rec.warned_untimed {
                    rec.warned_untimed = true;
                    self.emit(SequencerEvent::Warning(
                        tr!("the lidar gives no time per return: times are taken from each revolution's receipt, spread over one revolution (less accurate)").into(),
                    ));
                }
                let end = clock.at_s(r.received);
                (0..n)
                    .map(|i| end - period_s * (n - 1 - i) as f64 / n as f64)
                    .collect()
            }
        };
        let mut prev = f64::NEG_INFINITY;
        let times: Vec<f64> = times
            .into_iter()
            .map(|t| {
                // Non-decreasing, as the format requires (a device clock may step back by
                // a rounding unit).
                prev = (t + rec.shift_s).max(prev);
                prev
            })
            .collect();
        if !times.iter().all(|t| t.is_finite()) {
            return None;
        }
        scan.t_s = Some(times);
        Some(scan)
    }

    /// Saves (journal, then the in-memory session) every pending revolution the track
    /// covers, the reports first.
    fn save_covered(&mut self, rec: &mut Recorder) -> Result<(), Abort> {
        let first_report = self
            .session
            .as_ref()
            .and_then(|s| s.rail_track.as_ref())
            .and_then(|t| t.t_s.first().copied())
            .or(rec.new_track.first().map(|p| p.0));
        while let Some(scan) = rec.pending.front() {
            let times = scan.t_s.as_deref().unwrap_or_default();
            let (Some(&first), Some(&last)) = (times.first(), times.last()) else {
                rec.pending.pop_front();
                continue;
            };
            if first_report.is_none_or(|f| first < f) {
                // Began before the rail's first report: before the recording, in effect.
                rec.pending.pop_front();
                continue;
            }
            if last > rec.last_report_s {
                break;
            }
            let Some(scan) = rec.pending.pop_front() else {
                break;
            };
            self.flush_track(rec)?;
            let rail_mm = self
                .session
                .as_ref()
                .and_then(|s| s.rail_track.as_ref())
                .and_then(|t| t.sample(first))
                .map_or(0.0, |s| s.rail_mm);
            let (stops_in_file, stop) = self.append_and_save(rail_mm, vec![scan])?;
            let pass = self.current_progress().and_then(|p| p.current).unwrap_or(0);
            self.emit(SequencerEvent::StopCaptured {
                stop: Box::new(stop),
                plan_index: pass,
                rail_mm,
                unsteady_revolutions: 0,
                stops_in_file,
            });
        }
        Ok(())
    }

    /// Appends the reports received since the last save to the journal and the session.
    fn flush_track(&mut self, rec: &mut Recorder) -> Result<(), Abort> {
        if rec.new_track.is_empty() {
            return Ok(());
        }
        let (t_s, rail_mm): (Vec<f64>, Vec<f64>) = rec.new_track.drain(..).unzip();
        if let Some(j) = self.journal.as_mut() {
            j.append_track(&t_s, &rail_mm)
                .map_err(|e| Abort::Failed(tr!("saving the rail track: {e}")))?;
        }
        let track = self
            .session_mut()
            .rail_track
            .get_or_insert_with(RailTrack::default);
        track.t_s.extend(t_s);
        track.rail_mm.extend(rail_mm);
        Ok(())
    }
}
