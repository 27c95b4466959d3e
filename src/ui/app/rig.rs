//! The workbench's devices: connecting on a worker thread, the rail's commands, the
//! capture run (start, resume, commands, its stops taken into the document), and the
//! devices' events polled every frame.

use crate::i18n::tr;
use std::path::PathBuf;
use std::time::Instant;

use super::{Level, Workbench};
use crate::device::rail::{RailEvent, RailState};
use crate::device::rail_driver::{RailCommand, RailHandleEvent};
use crate::device::rig::{self, Rig};
use crate::device::sequencer::{
    CaptureConfig, Outcome, SequencerCommand, SequencerEvent, SequencerHandle,
};
use crate::device::source::{LidarEvent, LidarHealth};
use crate::model::{RailToward, Session, Stop};
use crate::ui::document::Document;
use crate::ui::jobs::{JobSlot, Reporter};
use crate::ui::live::LiveScan;
use crate::ui::panel::Event;
use crate::ui::rig_state::{CaptureRun, CaptureStatus, RigMeta, RigState, rig_choice};
use crate::ui::settings::{CaptureMode, LidarKind, RailKind, UnfinishedCapture};

/// A sweep being captured redraws its 3D cloud every this many revolutions.
const SWEEP_REDRAW_STOPS: usize = 100;

impl Workbench {
    /// Connects the rig the settings describe, on a worker thread.
    pub fn connect(&mut self) {
        if self.rig.is_active() {
            return;
        }
        let choice = match rig_choice(&self.settings).and_then(|c| {
            c.check().map_err(|e| e.to_string())?;
            Ok(c)
        }) {
            Ok(c) => c,
            Err(e) => {
                self.say(Level::Error, tr!("cannot connect: {e}"));
                return;
            }
        };
        let waker = self.waker.clone();
        let mut slot = JobSlot::new();
        match slot.start(&self.jobs, "connect", move |_: &Reporter<()>, _| {
            rig::connect(&choice, waker)
        }) {
            Ok(_) => {
                self.rig = RigState::Connecting(slot);
                self.say(Level::Info, tr!("connecting…"));
            }
            Err(e) => self.say(Level::Error, tr!("cannot connect: {e}")),
        }
        self.save_settings();
    }

    /// Disconnects (cancels a capture first; its stops are already on disk).
    pub fn disconnect(&mut self) {
        if let RigState::Capturing(run) = &self.rig {
            // Dropping the handle below cancels the run even if this finds no room.
            run.handle.send(SequencerCommand::Cancel).ok();
        }
        self.rig = RigState::Disconnected;
        self.live.clear();
        if let Some(view) = self.panels.get_mut::<LiveScan>() {
            view.clear();
        }
        self.say(Level::Info, tr!("disconnected"));
    }

    /// Sends a rail command (jog, go to, home, stop) when connected and not capturing.
    pub fn rail_command(&mut self, cmd: RailCommand) {
        match &self.rig {
            RigState::Connected(rig, meta) => {
                if let RailCommand::MoveTo(t) = cmd
                    && !meta.limits.contains(t)
                {
                    let text = tr!(
                        "{t:.2} mm is outside the rail's travel [{}, {}] mm",
                        meta.limits.min_mm,
                        meta.limits.max_mm
                    );
                    self.say(Level::Warning, text);
                    return;
                }
                if let Err(e) = rig.rail.send(cmd) {
                    self.say(Level::Error, tr!("rail command not sent: {e}"));
                }
            }
            RigState::Capturing(_) => {
                self.say(Level::Warning, tr!("the capture is moving the rail"))
            }
            _ => self.say(Level::Warning, tr!("connect a rail first")),
        }
    }

    /// Starts the capture when connected, stops it when capturing.
    pub fn toggle_capture(&mut self) {
        match &self.rig {
            RigState::Capturing(_) => self.capture_command(SequencerCommand::Cancel),
            _ => self.start_capture(),
        }
    }

    /// Continues the unfinished capture into its file (with its own plan).
    pub fn resume_capture(&mut self) {
        let Some(u) = self.settings.unfinished_capture.clone() else {
            return;
        };
        if let Some(sweep) = u.sweep {
            self.settings.capture_mode = CaptureMode::Sweep;
            self.settings.sweep = sweep;
            self.start_capture_into(u.path);
            return;
        }
        self.settings.capture_mode = CaptureMode::Stops;
        let (Some(first), Some(last)) = (u.stops_mm.first(), u.stops_mm.last()) else {
            return;
        };
        self.settings.plan_by_count = true;
        self.settings.plan_count = u.stops_mm.len();
        self.settings.plan_start_mm = *first;
        self.settings.plan_end_mm = *last;
        self.settings.plan_revolutions = u.revolutions;
        if self.settings.plan().map(|p| p.stops_mm) != Ok(u.stops_mm.clone()) {
            self.say(Level::Warning, tr!("the unfinished plan is not evenly spaced; resuming with the same start, end and count"));
        }
        self.start_capture_into(u.path);
    }

    /// Forgets the unfinished capture and stops offering it.
    pub fn dismiss_resume(&mut self) {
        self.resume_offer = None;
        self.settings.unfinished_capture = None;
        self.save_settings();
    }

    /// Starts a capture of the settings' plan into a new autosaved file.
    pub fn start_capture(&mut self) {
        let path = self.new_capture_path();
        self.start_capture_into(path);
    }

    /// A fresh file name in the capture folder (the time to the millisecond: unique
    /// without asking the file system, which the UI thread never does).
    #[must_use]
    pub fn new_capture_path(&self) -> PathBuf {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let name = format!(
            "capture-{}-{:03}.session.json",
            now.as_secs(),
            now.subsec_millis()
        );
        self.settings.capture_dir.join(name)
    }

    /// Starts (or continues) a capture of the settings' plan into `out`.
    pub fn start_capture_into(&mut self, out: PathBuf) {
        let plan = match self.settings.plan() {
            Ok(p) => p,
            Err(e) => {
                self.say(Level::Error, tr!("cannot capture: {e}"));
                return;
            }
        };
        let state = std::mem::take(&mut self.rig);
        let (rig, meta) = match state {
            RigState::Connected(rig, meta) => (rig, meta),
            other => {
                self.rig = other;
                self.say(Level::Warning, tr!("connect the lidar and the rail first"));
                return;
            }
        };
        if let Some(t) = plan.first_outside(meta.limits) {
            let text = tr!(
                "the plan's {} {t} mm is outside the rail's travel [{}, {}] mm",
                if plan.sweep.is_some() {
                    tr!("sweep end")
                } else {
                    tr!("stop")
                },
                meta.limits.min_mm,
                meta.limits.max_mm
            );
            self.rig = RigState::Connected(rig, meta);
            self.say(Level::Error, text);
            return;
        }
        let Rig {
            lidar, rail, clock, ..
        } = *rig;
        let rail_toward = if self.settings.rail_toward_minus_z {
            RailToward::MinusZ
        } else {
            RailToward::PlusZ
        };
        let cfg = CaptureConfig {
            plan: plan.clone(),
            out: out.clone(),
            sphere_radius_mm: meta
                .sphere_radius_mm
                .or(Some(self.settings.sphere_radius_mm)),
            rail_toward,
            notes: Some(tr!("railcal workbench: {}", meta.notes)),
            clock,
        };
        match SequencerHandle::spawn(lidar, rail, cfg, self.waker.clone()) {
            Ok(handle) => {
                let continuous = plan.sweep.is_some();
                self.settings.unfinished_capture = Some(UnfinishedCapture {
                    path: out.clone(),
                    stops_mm: plan.stops_mm.clone(),
                    revolutions: plan.revolutions_per_stop,
                    sweep: continuous.then(|| self.settings.sweep.clone()),
                });
                self.resume_offer = None;
                self.save_settings();
                let what = match &plan.sweep {
                    Some(s) => tr!(
                        "sweeping {} passes; every revolution is saved to {}",
                        s.passes,
                        out.display()
                    ),
                    None => tr!(
                        "capturing {} stops; every stop is saved to {}",
                        plan.stops_mm.len(),
                        out.display()
                    ),
                };
                self.say(Level::Info, what);
                let clock_speed = meta.clock.speed();
                self.rig = RigState::Capturing(Box::new(CaptureRun {
                    handle,
                    meta,
                    status: CaptureStatus {
                        out,
                        progress: None,
                        prompt_mm: None,
                        paused: false,
                        continuous,
                        stops_in_file: 0,
                        clock_speed,
                    },
                    started: Instant::now(),
                    finished: None,
                    header: None,
                    pending: Vec::new(),
                }));
            }
            Err(e) => {
                // The devices went with the failed spawn only if the thread started.
                self.say(Level::Error, tr!("capture not started: {e}"));
                self.rig = RigState::Disconnected;
            }
        }
    }

    /// Sends a command to the running capture.
    pub fn capture_command(&mut self, cmd: SequencerCommand) {
        let RigState::Capturing(run) = &mut self.rig else {
            return;
        };
        match run.handle.send(cmd) {
            Ok(()) => match cmd {
                SequencerCommand::Pause => run.status.paused = true,
                SequencerCommand::Resume => run.status.paused = false,
                SequencerCommand::ConfirmRail(_) => run.status.prompt_mm = None,
                _ => {}
            },
            Err(e) => self.say(Level::Error, tr!("capture command not sent: {e}")),
        }
    }

    pub(super) fn poll_rig(&mut self) {
        match &mut self.rig {
            RigState::Disconnected => {}
            RigState::Connecting(job) => {
                let Some(result) = job.poll() else {
                    return;
                };
                match result.and_then(|r| r.map_err(|e| e.to_string())) {
                    Ok(rig) => {
                        let meta = RigMeta {
                            clock: rig.clock,
                            sphere_radius_mm: rig.sphere_radius_mm,
                            notes: rig.notes.clone(),
                            limits: rig.rail.limits(),
                            simulated: self.settings.lidar == LidarKind::Simulated,
                            manual: self.settings.rail == RailKind::Manual,
                        };
                        let warnings = rig.warnings.clone();
                        let text = tr!(
                            "connected: {} and {}",
                            self.settings.lidar.label(),
                            self.settings.rail.label()
                        );
                        self.rig = RigState::Connected(Box::new(rig), meta);
                        self.say(Level::Info, text);
                        for w in warnings {
                            self.say(Level::Warning, w);
                        }
                    }
                    Err(e) => {
                        self.rig = RigState::Disconnected;
                        self.say(Level::Error, tr!("cannot connect: {e}"));
                    }
                }
            }
            RigState::Connected(..) => self.poll_connected(),
            RigState::Capturing(_) => self.poll_capture(),
        }
    }

    fn poll_connected(&mut self) {
        let RigState::Connected(rig, _) = &mut self.rig else {
            return;
        };
        let live = &mut self.live;
        let mut lost: Option<String> = None;
        let mut messages: Vec<(Level, String)> = Vec::new();
        while let Ok(ev) = rig.lidar.try_recv() {
            match ev {
                LidarEvent::Revolution(r) => live.push(r, &self.settings),
                LidarEvent::Health(h) => live.health = Some(h),
                LidarEvent::Disconnected(why) => lost = Some(tr!("lidar lost: {why}")),
            }
        }
        live.health = Some(rig.lidar.health());
        while let Ok(ev) = rig.rail.try_recv() {
            match ev {
                RailHandleEvent::Rail(RailEvent::Alarm { code, message }) => {
                    messages.push((Level::Error, tr!("rail ALARM {code}: {message}")));
                }
                RailHandleEvent::Rail(RailEvent::MoveFailed { target_mm, error }) => {
                    messages.push((Level::Error, tr!("move to {target_mm} mm failed: {error}")));
                }
                RailHandleEvent::Rail(RailEvent::MoveDone { position_mm, .. }) => {
                    messages.push((Level::Info, tr!("rail at {position_mm:.3} mm")));
                }
                RailHandleEvent::Rail(RailEvent::Error(e)) => {
                    messages.push((Level::Error, tr!("rail: {e}")));
                }
                RailHandleEvent::Rail(RailEvent::Message(m)) => {
                    messages.push((Level::Info, tr!("rail: {m}")));
                }
                RailHandleEvent::Refused { error, .. } => {
                    messages.push((Level::Warning, tr!("rail refused: {error}")));
                }
                RailHandleEvent::Disconnected(why) => lost = Some(tr!("rail lost: {why}")),
                RailHandleEvent::Rail(_) => {}
            }
        }
        for (l, m) in messages {
            self.say(l, m);
        }
        if let Some(why) = lost {
            self.rig = RigState::Disconnected;
            self.say(Level::Error, tr!("{why}; disconnected"));
        }
    }

    fn poll_capture(&mut self) {
        let RigState::Capturing(run) = &mut self.rig else {
            return;
        };
        let live = &mut self.live;
        let mut finished: Option<(Outcome, usize)> = None;
        let mut stops: Vec<Stop> = std::mem::take(&mut run.pending);
        let mut messages: Vec<(Level, String)> = Vec::new();
        let units = run.status.units();
        while let Ok(ev) = run.handle.try_recv() {
            match ev {
                SequencerEvent::Progress(p) => run.status.progress = Some(p),
                SequencerEvent::Revolution(r) => live.push(r, &self.settings),
                SequencerEvent::Session(session) => run.header = Some(*session),
                SequencerEvent::StopCaptured {
                    stop,
                    stops_in_file,
                    ..
                } => {
                    stops.push(*stop);
                    run.status.stops_in_file = stops_in_file;
                }
                SequencerEvent::OperatorPrompt { target_mm } => {
                    run.status.prompt_mm = Some(target_mm);
                }
                SequencerEvent::Warning(w) => messages.push((Level::Warning, w)),
                SequencerEvent::Started {
                    total,
                    already_captured,
                } if already_captured > 0 => messages.push((
                    Level::Info,
                    tr!("continuing: {already_captured} of {total} {units} already captured"),
                )),
                SequencerEvent::Started { .. } => {}
                SequencerEvent::Finished {
                    outcome,
                    stops_in_file,
                } => finished = Some((outcome, stops_in_file)),
            }
        }
        let out = run.status.out.clone();
        let continuous = run.status.continuous;
        let header = if stops.is_empty() && finished.is_none() {
            None
        } else {
            run.header.take()
        };
        for (l, m) in messages {
            self.say(l, m);
        }
        let held = if !stops.is_empty() || finished.is_some() {
            self.append_captured(&out, header, stops, finished.is_some(), continuous)
        } else {
            Vec::new()
        };
        let RigState::Capturing(run) = &mut self.rig else {
            return;
        };
        run.pending = held;
        if finished.is_some() {
            run.finished = finished;
        }
        // The devices come back once the thread has ended: taking them never waits.
        if run.finished.is_none() {
            return;
        }
        if run.handle.is_running() {
            // Look again soon: the thread ends right after its last event.
            (self.waker)();
            return;
        }
        let RigState::Capturing(run) = std::mem::take(&mut self.rig) else {
            return;
        };
        let run = *run;
        let Some((outcome, stops_in_file)) = run.finished.clone() else {
            return;
        };
        let stops = stops_in_file;
        let stops = if run.status.continuous {
            tr!("{stops} revolutions")
        } else {
            tr!("{stops} stops")
        };
        match &outcome {
            Outcome::Completed => {
                self.settings.unfinished_capture = None;
                self.say(
                    Level::Info,
                    tr!("capture complete: {stops} in {}", out.display()),
                );
            }
            Outcome::Cancelled => self.say(
                Level::Warning,
                tr!("capture stopped: {stops} are in {}", out.display()),
            ),
            Outcome::Failed(why) => self.say(
                Level::Error,
                tr!("capture failed: {why} ({stops} are in {})", out.display()),
            ),
        }
        self.save_settings();
        if run.status.continuous && stops_in_file > 0 {
            // The file holds the track the events did not carry (compacted before
            // `Finished`): read it back on the file thread; it opens as the document.
            self.open_path(&out);
        }
        let meta = run.meta;
        self.rig = match run.handle.into_devices() {
            Some((lidar, rail)) if lidar.is_running() && rail.is_running() => RigState::Connected(
                Box::new(Rig {
                    lidar,
                    rail,
                    clock: meta.clock,
                    sphere_radius_mm: meta.sphere_radius_mm,
                    notes: meta.notes.clone(),
                    warnings: Vec::new(),
                }),
                meta,
            ),
            _ => {
                self.say(
                    Level::Warning,
                    tr!("the devices are disconnected after the capture"),
                );
                RigState::Disconnected
            }
        };
    }

    /// Adds the stops the sequencer sent to the capture's document (made from `header`,
    /// the session it announced, at its first stops): the file is never read back.
    /// Returns the stops it holds back: while a worker (a search, a solve) shares the
    /// document's session, adding to it would copy it whole, on every frame of a sweep
    /// that sends revolutions at the lidar's rate; they are added once it is free, or
    /// when the run `finished`.
    ///
    /// Searches for the sphere from the third stop on, one search at a time (a search
    /// still running is not restarted), and when the run `finished`. A `continuous`
    /// capture is not searched here: its revolutions arrive tens a second, its time
    /// offset needs the passes there and back, and the rail track it is solved with is
    /// in the file only (the sequencer's events carry the revolutions, not the track), so
    /// the finished sweep is read back and opened ([`Workbench::open_path`]).
    fn append_captured(
        &mut self,
        out: &std::path::Path,
        header: Option<Session>,
        stops: Vec<Stop>,
        finished: bool,
        continuous: bool,
    ) -> Vec<Stop> {
        let added = stops.len();
        let current = self.doc.as_mut().filter(|d| d.path.as_deref() == Some(out));
        match (header, current) {
            (Some(mut session), old) => {
                if session.stops.is_empty() && stops.is_empty() {
                    return Vec::new();
                }
                session.stops.extend(stops);
                let mut doc = Document::new(session, Some(out.to_path_buf()), Vec::new());
                // Keep the user's exclusions for stops already seen.
                if let Some(old) = old {
                    for (f, inc) in doc.included.iter_mut().zip(&old.included) {
                        *f = *inc;
                    }
                }
                self.doc = Some(doc);
            }
            (None, Some(doc)) => {
                match std::sync::Arc::get_mut(&mut doc.session) {
                    Some(session) => session.stops.extend(stops),
                    None if !finished => return stops,
                    // The last stops: one copy, not a re-read.
                    None => std::sync::Arc::make_mut(&mut doc.session)
                        .stops
                        .extend(stops),
                }
                doc.sync_included();
            }
            // Another session was opened meanwhile: the capture goes on in its file.
            (None, None) => return Vec::new(),
        }
        self.settings.remember(out);
        let n = self.doc.as_ref().map_or(0, |d| d.session.stops.len());
        // The 3D view assembles every stop on the UI thread: a sweep's cloud is rebuilt
        // every SWEEP_REDRAW_STOPS revolutions, not on every frame's few.
        if !continuous || finished || n / SWEEP_REDRAW_STOPS != (n - added) / SWEEP_REDRAW_STOPS {
            self.panels.tell(Event::DataChanged);
        }
        let searching = self.find_job.is_running() || self.is_solving();
        if !continuous && (finished || (n >= 3 && !searching)) {
            self.start_find();
        }
        Vec::new()
    }

    /// The health figures of the lidar, when connected.
    #[must_use]
    pub fn lidar_health(&self) -> Option<LidarHealth> {
        self.live.health
    }

    /// The rail's state and position, when connected.
    #[must_use]
    pub fn rail_line(&self) -> Option<(RailState, Option<f64>)> {
        self.rig.rail_status().map(|s| (s.state, s.position_mm))
    }
}
