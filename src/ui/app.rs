//! The workbench's state and frame loop: panels as tabs, a menu bar, a status line, and
//! the background work (devices, capture, sphere finding, solving) polled every frame.
//! The panels ([`super::registry`]) draw from a [`PanelCtx`] and push [`Action`]s, applied
//! here after drawing; the devices are driven in `app/rig.rs`, the diagnostics and the
//! validation in `app/analysis.rs`.

mod analysis;
mod rig;

use crate::i18n::{Language, tr};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use egui::{Key, KeyboardShortcut, Modifiers, Ui};

use super::document::{Analysis, CloudFile, Document, SolveRun};
use super::jobs::{JobSlot, Reporter, Spawner};
use super::live::LiveScan;
use super::panel::{Action, Event, FileAction, Panel, PanelCtx, PanelId, RigPhase, RigView, Work};
use super::registry::Panels;
use super::rig_state::RigState;
use super::settings::{LossSetting, MethodSetting, Settings};
pub use super::status::{Level, StatusEntry};
use super::validation::{MeasuredScan, Validation};
use crate::device::source::Waker;
use crate::files;
use crate::model::Method;
use crate::model::{IterationRecord, Session};
use crate::pipeline::{self, CalibrateOptions};
use crate::solver::continuous::OffsetChoice;
use crate::solver::joint::Loss;
use crate::solver::sphere_find::{Roi, SphereDetection};

/// The context the panels draw from: the workbench's fields, lent (a macro, not a
/// method, so that the panels can be borrowed beside it).
macro_rules! panel_ctx {
    ($app:ident, $rig:expr, $work:expr) => {
        PanelCtx {
            settings: &$app.settings,
            doc: $app.doc.as_ref(),
            analysis: &$app.analysis,
            status: &$app.status,
            recent_exist: &$app.recent_exist.0,
            recent_checked_s: $app.recent_exist.1.map(|t| t.elapsed().as_secs_f64()),
            rig: $rig,
            work: $work,
            live_curve: &$app.live_curve,
            validation: &$app.validation,
            resume_offer: $app.resume_offer.as_deref(),
            jobs: &$app.jobs,
        }
    };
}

/// The result of a sphere search.
pub(super) struct FindDone {
    generation: u64,
    radius_mm: f64,
    result: Result<SphereDetection, String>,
}

/// The result of a solve.
pub(super) struct SolveDone {
    generation: u64,
    joint: Option<Result<SolveRun, String>>,
    paper: Option<Result<SolveRun, String>>,
}

/// The workbench.
pub struct Workbench {
    /// What is remembered between runs.
    pub settings: Settings,
    /// Where the settings are saved (`None`: not saved, e.g. in tests).
    pub settings_path: Option<PathBuf>,
    /// The panels, and the one shown.
    pub panels: Panels,
    /// The devices.
    pub rig: RigState,
    /// The open session.
    pub doc: Option<Document>,
    /// What has been worked out from it.
    pub analysis: Analysis,
    /// The validation of a calibration on a known object.
    pub validation: Validation,
    /// Status log, newest last.
    pub status: Vec<StatusEntry>,
    /// Error curves of the solve in progress, per method.
    pub live_curve: Vec<(Method, IterationRecord)>,
    pub(super) find_job: JobSlot<FindDone>,
    pub(super) solve_job: JobSlot<SolveDone, (Method, IterationRecord)>,
    /// The diagnostics of a joint solution, tagged with the generation they belong to.
    diagnostics_job: JobSlot<(u64, crate::solver::diagnostics::Diagnostics)>,
    /// Which solution the diagnostics belong to.
    diagnostics_generation: u64,
    /// Measuring the validation scan.
    measure_job: JobSlot<Result<MeasuredScan, String>>,
    pub(super) dialog_job: JobSlot<DialogResult>,
    /// Reading and writing files (one at a time, never on the UI thread).
    pub(super) file_job: JobSlot<FileDone>,
    /// Writing the settings.
    settings_job: JobSlot<Result<(), String>>,
    /// Checking which recent files (and the unfinished capture) still exist.
    recent_job: JobSlot<Vec<(PathBuf, bool)>>,
    /// The last answer of that check, and when it was asked.
    pub(super) recent_exist: (Vec<(PathBuf, bool)>, Option<Instant>),
    /// Bumped whenever the data or the options change; stale results are dropped.
    pub(super) generation: u64,
    pub(super) waker: Waker,
    /// Starts the background jobs.
    pub jobs: Spawner,
    /// The offer to resume an unfinished capture is showing.
    pub resume_offer: Option<PathBuf>,
    /// The language of "follow the system" (English unless [`Self::use_system_environment`]).
    system_language: Language,
    /// Whether the system's CJK font is looked for (else the bundled subset alone).
    system_fonts: bool,
    /// The CJK font installed, once the first frame has installed the fonts.
    pub fonts: Option<super::fonts::CjkFont>,
}

/// What a file worker did.
pub(super) enum FileDone {
    /// A session was read.
    Opened(PathBuf, Result<Document, String>),
    /// The session was written.
    Saved(PathBuf, Arc<Session>, Result<(), String>),
    /// Something else was written: what to say, or why not.
    Wrote(Result<String, String>),
    /// The Validate panel's calibration was read.
    ValidationCalibration(PathBuf, Result<crate::model::Calibration, String>),
    /// The Validate panel's scan was read.
    ValidationSession(PathBuf, Result<Session, String>),
}

/// A file dialog's answer: the action it was for and the path chosen (`None`: none).
pub(super) type DialogResult = (FileAction, Option<PathBuf>);

/// Keyboard shortcuts.
pub const OPEN: KeyboardShortcut = KeyboardShortcut::new(Modifiers::COMMAND, Key::O);
/// Save the session.
pub const SAVE: KeyboardShortcut = KeyboardShortcut::new(Modifiers::COMMAND, Key::S);
/// Solve.
pub const SOLVE: KeyboardShortcut = KeyboardShortcut::new(Modifiers::COMMAND, Key::R);
/// Start or stop the capture.
pub const CAPTURE: KeyboardShortcut = KeyboardShortcut::new(Modifiers::COMMAND, Key::Enter);

impl Workbench {
    /// A workbench with these settings; `waker` repaints the UI when a worker reports
    /// (e.g. `ctx.request_repaint()`).
    #[must_use]
    pub fn new(settings: Settings, settings_path: Option<PathBuf>, waker: Waker) -> Self {
        let mut app = Self {
            settings,
            settings_path,
            panels: Panels::default(),
            rig: RigState::Disconnected,
            doc: None,
            analysis: Analysis::default(),
            validation: Validation::default(),
            status: Vec::new(),
            live_curve: Vec::new(),
            find_job: JobSlot::new(),
            solve_job: JobSlot::new(),
            diagnostics_job: JobSlot::new(),
            diagnostics_generation: 0,
            measure_job: JobSlot::new(),
            dialog_job: JobSlot::new(),
            file_job: JobSlot::new(),
            settings_job: JobSlot::new(),
            recent_job: JobSlot::new(),
            recent_exist: (Vec::new(), None),
            generation: 0,
            jobs: Spawner::new(waker.clone()),
            waker,
            resume_offer: None,
            system_language: Language::English,
            system_fonts: false,
            fonts: None,
        };
        // The unfinished capture is offered once the check finds its file.
        app.check_recent_files();
        app
    }

    /// A workbench for `egui`: repaints `ctx` when workers report, at most about 30 times
    /// a second (a fast lidar or the sped-up simulated rig reports far more often).
    #[must_use]
    pub fn for_context(ctx: &egui::Context, settings: Settings, path: Option<PathBuf>) -> Self {
        let ctx = ctx.clone();
        Self::new(
            settings,
            path,
            Arc::new(move || ctx.request_repaint_after(std::time::Duration::from_millis(33))),
        )
    }

    /// Follows the machine it runs on, as the real window does: the system's locale is the
    /// language of "follow the system", and the system's CJK font is used when installed.
    /// Without this (tests), "follow the system" is English and the bundled CJK subset is
    /// the only CJK font, whatever the machine has.
    pub fn use_system_environment(&mut self) {
        self.system_language = crate::i18n::system_language();
        self.system_fonts = true;
    }

    /// The interface language: the settings' choice, else the system's.
    #[must_use]
    pub fn language(&self) -> Language {
        self.settings.language.unwrap_or(self.system_language)
    }

    /// Adds a line to the status log.
    pub fn say(&mut self, level: Level, text: impl Into<String>) {
        self.status.push(StatusEntry {
            level,
            text: text.into(),
            at: Instant::now(),
        });
        if self.status.len() > 200 {
            self.status.remove(0);
        }
    }

    /// The newest status line.
    #[must_use]
    pub fn last_status(&self) -> Option<&StatusEntry> {
        self.status.last()
    }

    /// Saves the settings (if they have a path) on a worker thread; failures go to the
    /// status line.
    pub fn save_settings(&mut self) {
        let Some(path) = self.settings_path.clone() else {
            return;
        };
        let settings = self.settings.clone();
        if let Err(e) =
            self.settings_job
                .start(&self.jobs, "settings", move |_: &Reporter<()>, _| {
                    settings.save(&path)
                })
        {
            self.say(Level::Warning, tr!("settings not saved: {e}"));
        }
    }

    /// Waits up to `limit` for the settings being written (at exit, and in tests): `true`
    /// when none is being written any more.
    pub fn flush_settings(&mut self, limit: std::time::Duration) -> bool {
        let t0 = Instant::now();
        while self.settings_job.is_running() && t0.elapsed() < limit {
            std::thread::sleep(std::time::Duration::from_millis(2));
            self.poll_files();
        }
        !self.settings_job.is_running()
    }

    // ---- files -------------------------------------------------------------------

    /// Runs `work` on the file thread; refused (with a message) while another file job
    /// runs, so nothing a user asked for is dropped unseen.
    pub(super) fn file_job(&mut self, work: impl FnOnce() -> FileDone + Send + 'static) {
        if self.file_job.is_running() {
            self.say(
                Level::Warning,
                tr!("still busy with the last file: try again when it is done"),
            );
            return;
        }
        if let Err(e) = self
            .file_job
            .start(&self.jobs, "files", move |_: &Reporter<()>, _| work())
        {
            self.say(Level::Error, e);
        }
    }

    /// Whether a file is being read or written.
    #[must_use]
    pub fn is_busy_with_files(&self) -> bool {
        self.file_job.is_running() || self.settings_job.is_running()
    }

    /// Does a file action with `path`.
    pub fn file_action(&mut self, action: FileAction, path: &Path) {
        match action {
            FileAction::Open => self.open_path(path),
            FileAction::SaveSession => self.save_session_to(path),
            FileAction::ExportCalibration => self.export_calibration_to(path),
            FileAction::ExportCloud(format) => self.export_cloud_to(path, format),
            FileAction::ExportUrdf => self.export_urdf_to(path),
            FileAction::Report => self.write_report_to(path),
        }
    }

    /// The devices as panels see them.
    #[must_use]
    pub fn rig_view(&self) -> RigView {
        let health = self.lidar_health();
        RigView {
            phase: match self.rig {
                RigState::Disconnected => RigPhase::Disconnected,
                RigState::Connecting(_) => RigPhase::Connecting,
                RigState::Connected(..) => RigPhase::Connected,
                RigState::Capturing(_) => RigPhase::Capturing,
            },
            lidar_health: health,
            rail: self.rail_line(),
            limits: self.rig.meta().map(|m| m.limits),
            revolutions_per_s: self.rig.revolutions_per_s(health),
            capture: match &self.rig {
                RigState::Capturing(run) => Some(run.status.clone()),
                _ => None,
            },
        }
    }

    /// The background work, as panels see it.
    #[must_use]
    pub fn work(&self) -> Work {
        Work {
            finding: self.find_job.is_running(),
            solving: self.solve_job.is_running(),
            files: self.is_busy_with_files(),
            diagnosing: self.diagnostics_job.is_running(),
            measuring: self.measure_job.is_running(),
        }
    }

    /// Shows the panel `id` (`false` when there is none).
    pub fn show_panel(&mut self, id: PanelId) -> bool {
        self.panels.show(id)
    }

    /// The panel of type `T`.
    #[must_use]
    pub fn panel<T: Panel>(&self) -> Option<&T> {
        self.panels.get::<T>()
    }

    /// The panel of type `T`, to change.
    pub fn panel_mut<T: Panel>(&mut self) -> Option<&mut T> {
        self.panels.get_mut::<T>()
    }

    /// Applies what the panels asked for while drawing.
    pub fn apply(&mut self, action: Action) {
        match action {
            Action::AskPath(a) => self.ask_path(a),
            Action::File(a, path) => self.file_action(a, &path),
            Action::CheckRecentFiles => self.check_recent_files(),
            Action::Say(level, text) => self.say(level, text),
            Action::SetSettings(s) => self.settings = *s,
            Action::Connect => self.connect(),
            Action::Disconnect => self.disconnect(),
            Action::SetIncluded(stop, included) => self.set_included(stop, included),
            Action::SetRoi(roi) => self.set_roi(roi),
            Action::Solve => self.start_solve(),
            Action::CancelSolve => self.cancel_solve(),
            Action::StartCapture => self.start_capture(),
            Action::ResumeCapture => self.resume_capture(),
            Action::DismissResume => self.dismiss_resume(),
            Action::Capture(cmd) => self.capture_command(cmd),
            Action::Rail(cmd) => self.rail_command(cmd),
            Action::ValidateSolution => self.validate_with_current_solution(),
            Action::ReadValidationCalibration(path) => self.validate_calibration_file(&path),
            Action::ReadValidationScan(path) => self.validate_session_file(&path),
            Action::Measure { max_planes } => self.start_measure(max_planes),
            Action::PickPlane(indices) => self.add_picked_plane(&indices),
            Action::SetNominal(pair, nominal) => {
                self.validation.nominal.insert(pair, nominal);
            }
            Action::SetTolerances { mm, deg } => {
                self.validation.tolerance_mm = mm;
                self.validation.tolerance_deg = deg;
            }
        }
    }

    /// Opens a session file on the file thread: then replaces the document and starts
    /// finding the sphere.
    pub fn open_path(&mut self, path: &Path) {
        let path = path.to_path_buf();
        self.say(Level::Info, tr!("opening {}…", path.display()));
        self.file_job(move || {
            let doc = Document::open(&path).map_err(|e| e.to_string());
            FileDone::Opened(path, doc)
        });
    }

    /// Takes in an opened session.
    fn opened(&mut self, path: &Path, doc: Document) {
        let n = doc.session.stops.len();
        for w in &doc.warnings {
            self.say(Level::Warning, w.clone());
        }
        self.say(Level::Info, tr!("opened {} ({n} stops)", path.display()));
        self.settings.remember(path);
        self.resume_offer = self
            .settings
            .unfinished_capture
            .as_ref()
            .filter(|u| u.path == path)
            .map(|u| u.path.clone());
        self.set_document(doc);
    }

    /// Makes `doc` the document and analyses it.
    pub fn set_document(&mut self, doc: Document) {
        self.doc = Some(doc);
        self.analysis = Analysis::default();
        self.panels.tell(Event::DocumentReplaced);
        self.start_find();
    }

    /// Saves the session to `path` on the file thread.
    pub fn save_session_to(&mut self, path: &Path) {
        let Some(doc) = self.doc.as_ref() else {
            self.say(Level::Warning, tr!("no session to save"));
            return;
        };
        let session = Arc::clone(&doc.session);
        let path = path.to_path_buf();
        self.file_job(move || {
            let r = files::write_session(&path, &session).map_err(|e| e.to_string());
            FileDone::Saved(path, session, r)
        });
    }

    /// Writes the best solution's calibration JSON to `path` on the file thread.
    pub fn export_calibration_to(&mut self, path: &Path) {
        let Some(run) = self.analysis.best() else {
            self.say(Level::Warning, tr!("nothing to export: solve first"));
            return;
        };
        let mut cal = run.calibration();
        let session_path = self.doc.as_ref().and_then(|d| d.path.clone());
        let path = path.to_path_buf();
        self.file_job(move || {
            let mut options = serde_json::Map::new();
            options.insert("method".into(), cal.method.as_str().into());
            options.insert("sphere_radius_mm".into(), cal.sphere_radius_mm.into());
            options.insert("free_radius".into(), cal.radius_estimated.into());
            options.insert("made_in".into(), "workbench".into());
            // The session file is hashed here, on the file thread.
            cal.provenance = Some(match &session_path {
                Some(p) => files::provenance::provenance_of(p, options.clone())
                    .unwrap_or_else(|_| files::provenance::provenance_now(options)),
                None => files::provenance::provenance_now(options),
            });
            FileDone::Wrote(match files::write_calibration(&path, &cal) {
                Ok(()) => Ok(tr!(
                    "calibration ({} method) written to {}",
                    cal.method.as_str(),
                    path.display()
                )),
                Err(e) => Err(tr!("calibration not written: {e}")),
            })
        });
    }

    /// Writes the session assembled with the best solution (v, and a sweep's time offset)
    /// as a cloud file, on the file thread.
    pub fn export_cloud_to(&mut self, path: &Path, format: CloudFile) {
        let (Some(doc), Some(run)) = (self.doc.as_ref(), self.analysis.best()) else {
            self.say(
                Level::Warning,
                tr!("nothing to export: open a session and solve first"),
            );
            return;
        };
        let v = run.solution.direction;
        let time_offset = run.time_offset;
        let session = Arc::clone(&doc.session);
        let path = path.to_path_buf();
        self.file_job(move || {
            FileDone::Wrote(
                match super::document::export_cloud(
                    &path,
                    &session,
                    &v,
                    time_offset.as_ref(),
                    format,
                ) {
                    Ok(n) => Ok(tr!("{n} points written to {}", path.display())),
                    Err(e) => Err(tr!("cloud not written: {e}")),
                },
            )
        });
    }

    /// Writes the best solution as a URDF prismatic joint (`railcal export-ros --urdf`),
    /// its travel the session's, on the file thread, and logs its `static_transform_publisher`
    /// command.
    pub fn export_urdf_to(&mut self, path: &Path) {
        let (Some(doc), Some(run)) = (self.doc.as_ref(), self.analysis.best()) else {
            self.say(
                Level::Warning,
                tr!("nothing to export: open a session and solve first"),
            );
            return;
        };
        let calibration = run.calibration();
        let spec = files::ros::JointSpec::for_session(&doc.session);
        let path = path.to_path_buf();
        self.file_job(move || {
            let urdf = files::ros::urdf(&calibration, &spec);
            let tf = files::ros::static_transform_command(&calibration, &spec);
            FileDone::Wrote(match files::write_atomic(&path, urdf.as_bytes()) {
                Ok(()) => Ok(tr!(
                    "URDF joint written to {}; the same rail frame as a static transform: {tf}",
                    path.display()
                )),
                Err(e) => Err(tr!("URDF not written: {e}")),
            })
        });
    }

    /// Asks the file thread which recent files (and the unfinished capture) exist.
    pub(super) fn check_recent_files(&mut self) {
        if self.recent_job.is_running() {
            return;
        }
        let mut paths = self.settings.recent_files.clone();
        paths.extend(
            self.settings
                .unfinished_capture
                .as_ref()
                .map(|u| u.path.clone()),
        );
        self.recent_exist.1 = Some(Instant::now());
        if let Err(e) =
            self.recent_job
                .start(&self.jobs, "recent-files", move |_: &Reporter<()>, _| {
                    paths
                        .into_iter()
                        .map(|p| {
                            let e = p.exists();
                            (p, e)
                        })
                        .collect()
                })
        {
            self.say(Level::Warning, e);
        }
    }

    fn poll_files(&mut self) {
        if let Some(Err(e)) = self.settings_job.poll().map(|r| r.and_then(|r| r)) {
            self.say(Level::Warning, tr!("settings not saved: {e}"));
        }
        match self.recent_job.poll() {
            Some(Ok(found)) => {
                let first_check = self.recent_exist.0.is_empty();
                self.recent_exist.0 = found;
                if first_check && self.doc.is_none() && !self.rig.is_active() {
                    self.resume_offer = self
                        .settings
                        .unfinished_capture
                        .as_ref()
                        .map(|u| u.path.clone())
                        .filter(|p| super::panel::was_there(&self.recent_exist.0, p));
                }
            }
            Some(Err(e)) => self.say(Level::Warning, e),
            None => {}
        }
        let done = match self.file_job.poll() {
            None => return,
            Some(Ok(done)) => done,
            Some(Err(e)) => {
                self.say(Level::Error, e);
                return;
            }
        };
        match done {
            FileDone::Opened(path, Ok(doc)) => self.opened(&path, doc),
            FileDone::Opened(_, Err(e)) => self.say(Level::Error, tr!("cannot open: {e}")),
            FileDone::Saved(path, session, Ok(())) => {
                if let Some(doc) = self
                    .doc
                    .as_mut()
                    .filter(|d| Arc::ptr_eq(&d.session, &session))
                {
                    doc.path = Some(path.clone());
                    doc.dirty = false;
                }
                self.settings.remember(&path);
                self.say(Level::Info, tr!("saved {}", path.display()));
            }
            FileDone::Saved(_, _, Err(e)) => self.say(Level::Error, tr!("not saved: {e}")),
            FileDone::Wrote(Ok(text)) => self.say(Level::Info, text),
            FileDone::Wrote(Err(text)) => self.say(Level::Error, text),
            FileDone::ValidationCalibration(path, r) => self.validation_calibration_read(&path, r),
            FileDone::ValidationSession(path, r) => self.validation_session_read(path, r),
        }
    }

    /// Opens a native file dialog on a worker thread (never blocks a frame); without a
    /// desktop portal it answers "no dialog" and the path field in Files is the way.
    pub(super) fn ask_path(&mut self, action: FileAction) {
        let save = action.writes();
        if self.dialog_job.is_running() {
            return;
        }
        let start_dir = self
            .doc
            .as_ref()
            .and_then(|d| d.path.as_ref())
            .and_then(|p| p.parent().map(Path::to_path_buf));
        let job = self
            .dialog_job
            .start(&self.jobs, "file-dialog", move |_: &Reporter<()>, _| {
                let mut dialog = rfd::FileDialog::new();
                if let Some(d) = start_dir {
                    dialog = dialog.set_directory(d);
                }
                let path = if save {
                    dialog.save_file()
                } else {
                    dialog
                        .add_filter(tr!("railcal session"), &["json"])
                        .add_filter(tr!("any file"), &["*"])
                        .pick_file()
                };
                (action, path)
            });
        if let Err(e) = job {
            self.say(Level::Error, tr!("no file dialog: {e}"));
        }
    }

    fn poll_dialog(&mut self) {
        let result = match self.dialog_job.poll() {
            None => return,
            Some(Ok(r)) => r,
            Some(Err(e)) => {
                self.say(Level::Error, e);
                return;
            }
        };
        let no_dialog =
            tr!("no file chosen (without a desktop file dialog, type the path in Files)");
        match result {
            (action, Some(p)) => self.file_action(action, &p),
            (_, None) => self.say(Level::Info, no_dialog),
        }
    }

    // ---- analysis ----------------------------------------------------------------

    /// The options of the Solve panel, for one method.
    #[must_use]
    pub fn calibrate_options(&self, method: Method) -> CalibrateOptions {
        let s = &self.settings;
        let scale_mm = s.loss_scale_mm.max(1e-3);
        CalibrateOptions {
            method,
            free_radius: s.free_radius && method == Method::Joint,
            loss: match (method, s.loss) {
                (Method::Paper, _) | (_, LossSetting::None) => Loss::None,
                (_, LossSetting::Huber) => Loss::Huber { scale_mm },
                (_, LossSetting::Cauchy) => Loss::Cauchy { scale_mm },
            },
            roi: self.panels.get::<LiveScan>().and_then(|l| l.roi),
            noise_mm: s.noise_mm.max(1e-3),
            ..CalibrateOptions::default()
        }
    }

    /// The sphere radius to use: the session's, else the settings'.
    #[must_use]
    pub fn radius_mm(&self) -> f64 {
        self.doc
            .as_ref()
            .and_then(|d| d.session.sphere_radius_mm)
            .unwrap_or(self.settings.sphere_radius_mm)
    }

    /// Finds the sphere in the document on a worker thread (then solves).
    pub fn start_find(&mut self) {
        self.generation += 1;
        self.solve_job.clear();
        let Some(doc) = self.doc.as_ref() else {
            return;
        };
        let session: Arc<Session> = Arc::clone(&doc.session);
        let radius_mm = self.radius_mm();
        let opts = self.calibrate_options(Method::Joint);
        let generation = self.generation;
        let job = self
            .find_job
            .start(&self.jobs, "find-sphere", move |_: &Reporter<()>, _| {
                let result = pipeline::find(&session, radius_mm, &opts).map_err(|e| e.to_string());
                FindDone {
                    generation,
                    radius_mm,
                    result,
                }
            });
        if let Err(e) = job {
            self.say(Level::Error, e);
        }
    }

    /// Solves with the Solve panel's options on the solver thread.
    pub fn start_solve(&mut self) {
        self.generation += 1;
        let (Some(doc), Some(det)) = (self.doc.as_ref(), self.analysis.detection.as_ref()) else {
            if !self.find_job.is_running() {
                self.say(
                    Level::Warning,
                    tr!("nothing to solve: open or capture a session first"),
                );
            }
            return;
        };
        let stops = crate::pipeline::included_points(det, Some(&doc.included));
        // A sweep: every return at its own time on the rail track, the offset estimated.
        let sweep = crate::pipeline::continuous_data(&doc.session, det, Some(&doc.included));
        let session: Arc<Session> = Arc::clone(&doc.session);
        let radius_mm = self.analysis.radius_mm.unwrap_or_else(|| self.radius_mm());
        let methods: Vec<Method> = match self.settings.method {
            MethodSetting::Joint => vec![Method::Joint],
            MethodSetting::Paper => vec![Method::Paper],
            MethodSetting::Both => vec![Method::Joint, Method::Paper],
        };
        let options: Vec<CalibrateOptions> =
            methods.iter().map(|m| self.calibrate_options(*m)).collect();
        let generation = self.generation;
        self.live_curve.clear();
        let job = self.solve_job.start(
            &self.jobs,
            "solver",
            move |rep: &Reporter<(Method, IterationRecord)>, cancel| {
                let mut done = SolveDone {
                    generation,
                    joint: None,
                    paper: None,
                };
                for opts in options {
                    let t0 = Instant::now();
                    let mut curve = Vec::new();
                    let method = opts.method;
                    let mut observe = |rec: &IterationRecord| {
                        curve.push(rec.clone());
                        rep.report((method, rec.clone()));
                    };
                    let solved = match &sweep {
                        Some(data) => pipeline::solve_continuous(
                            &session,
                            data,
                            radius_mm,
                            &opts,
                            OffsetChoice::Estimate,
                            Some(Arc::clone(cancel)),
                            &mut observe,
                        )
                        .map(|s| (s.solution, Some(s.time_offset))),
                        None => pipeline::solve(
                            &session,
                            &stops,
                            radius_mm,
                            &opts,
                            Some(Arc::clone(cancel)),
                            &mut observe,
                        )
                        .map(|s| (s, None)),
                    };
                    let result = solved
                        .map(|(solution, time_offset)| SolveRun {
                            solution,
                            curve,
                            elapsed_s: t0.elapsed().as_secs_f64(),
                            stops_used: stops.iter().map(|s| s.stop_index).collect(),
                            time_offset,
                        })
                        .map_err(|e| e.to_string());
                    match method {
                        Method::Joint => done.joint = Some(result),
                        Method::Paper => done.paper = Some(result),
                    }
                }
                done
            },
        );
        if let Err(e) = job {
            self.say(Level::Error, e);
        }
    }

    /// Whether a solve is running.
    #[must_use]
    pub fn is_solving(&self) -> bool {
        self.solve_job.is_running()
    }

    /// Whether anything is still being worked out (file, sphere search or solve).
    #[must_use]
    pub fn is_busy(&self) -> bool {
        self.find_job.is_running() || self.solve_job.is_running() || self.is_busy_with_files()
    }

    /// Cancels the running solve.
    pub fn cancel_solve(&mut self) {
        if self.solve_job.is_running() {
            self.say(Level::Info, tr!("solve cancelled"));
        }
        self.solve_job.clear();
    }

    /// Includes or excludes a stop and re-solves.
    pub fn set_included(&mut self, stop: usize, included: bool) {
        let Some(doc) = self.doc.as_mut() else {
            return;
        };
        if let Some(flag) = doc.included.get_mut(stop)
            && *flag != included
        {
            *flag = included;
            self.start_solve();
        }
    }

    /// Sets (or clears) the region of interest and searches again.
    pub fn set_roi(&mut self, roi: Option<Roi>) {
        if let Some(live) = self.panels.get_mut::<LiveScan>() {
            live.roi = roi;
        }
        if self.doc.is_some() {
            self.start_find();
        }
    }

    fn poll_analysis(&mut self) {
        match self.find_job.poll() {
            Some(Ok(done)) if done.generation == self.generation => match done.result {
                Ok(det) => {
                    self.analysis.detection = Some(det);
                    self.analysis.radius_mm = Some(done.radius_mm);
                    self.analysis.find_error = None;
                    self.start_solve();
                }
                Err(e) => {
                    self.say(Level::Error, tr!("sphere not found: {e}"));
                    self.analysis.detection = None;
                    self.analysis.find_error = Some(e);
                }
            },
            Some(Err(e)) => {
                self.say(Level::Error, e.clone());
                self.analysis.find_error = Some(e);
            }
            Some(Ok(_)) | None => {}
        }
        self.live_curve.extend(self.solve_job.progress());
        match self.solve_job.poll() {
            Some(Ok(done)) if done.generation == self.generation => self.take_solve(done),
            Some(Err(e)) => {
                self.say(Level::Error, e.clone());
                self.analysis.solve_error = Some(e);
            }
            Some(Ok(_)) | None => {}
        }
    }

    /// Takes in a finished solve of the current data.
    fn take_solve(&mut self, done: SolveDone) {
        self.analysis.clear_solutions();
        self.panels.tell(Event::DataChanged);
        let mut errors = Vec::new();
        for (joint, result) in [(true, done.joint), (false, done.paper)] {
            let name = if joint { tr!("joint") } else { tr!("paper") };
            match result {
                Some(Ok(run)) => {
                    let s = &run.solution;
                    let text = tr!(
                        "{name} solve: v = [{:.6}, {:.6}, {:.6}] ± {:.4}°, E = {:.4} mm ({} stops, {:.1} ms)",
                        s.direction.x,
                        s.direction.y,
                        s.direction.z,
                        s.direction_sigma_deg,
                        s.mean_abs_residual_mm,
                        s.stops_used,
                        run.elapsed_s * 1e3
                    );
                    self.say(Level::Info, text);
                    if joint {
                        self.analysis.joint = Some(run);
                    } else {
                        self.analysis.paper = Some(run);
                    }
                }
                Some(Err(e)) => errors.push(tr!("{name} solve failed: {e}")),
                None => {}
            }
        }
        if !errors.is_empty() {
            let text = errors.join("; ");
            self.say(Level::Error, text.clone());
            self.analysis.solve_error = Some(text);
        }
    }

    /// Takes in everything the workers have reported. Called at the start of every frame;
    /// tests call it to step the app without a window.
    pub fn poll(&mut self) {
        self.poll_rig();
        let radius_mm = self.settings.sphere_radius_mm;
        if let Some(live) = self.panels.get_mut::<LiveScan>() {
            live.update_circle(radius_mm);
        }
        self.poll_analysis();
        self.poll_validation();
        self.poll_diagnostics();
        self.poll_dialog();
        self.poll_files();
        if self.settings.unfinished_capture.is_none() {
            self.resume_offer = None;
        }
        let mut actions = Vec::new();
        let (rig, work) = (self.rig_view(), self.work());
        let ctx = panel_ctx!(self, rig, work);
        self.panels.poll(&ctx, &mut actions);
        for a in actions {
            self.apply(a);
        }
    }

    // ---- frame -------------------------------------------------------------------

    /// Draws the whole workbench into `ui` (the root of the window).
    pub fn show(&mut self, ui: &mut Ui) {
        // Everything this frame says (and the workers' results it takes in) is in the
        // chosen language.
        crate::i18n::set_language(self.language());
        if self.fonts.is_none() {
            // egui's fonts have no CJK glyphs: install ours, and draw nothing until they
            // are in (the discarded pass is redone at once, within the same frame).
            self.fonts = Some(super::fonts::install(ui.ctx(), self.system_fonts));
            ui.ctx().request_discard("installing the fonts");
            return;
        }
        self.poll();
        self.shortcuts(ui);
        self.dropped_files(ui);
        egui::Panel::top("menu").show(ui, |ui| self.menu_bar(ui));
        egui::Panel::bottom("status").show(ui, |ui| self.status_line(ui));
        let mut actions = Vec::new();
        let (rig, work) = (self.rig_view(), self.work());
        egui::CentralPanel::default().show(ui, |ui| {
            let ctx = panel_ctx!(self, rig, work);
            self.panels.ui(ui, &ctx, &mut actions);
        });
        for a in actions {
            self.apply(a);
        }
        if self.rig.is_active()
            || self.is_busy()
            || self.dialog_job.is_running()
            || self.recent_job.is_running()
            || self.measure_job.is_running()
            || self.is_planning()
        {
            // Device threads wake us on events; this keeps ETA and rates ticking.
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_millis(250));
        }
    }

    fn shortcuts(&mut self, ui: &mut Ui) {
        let (open, save, solve, capture) = ui.input_mut(|i| {
            (
                i.consume_shortcut(&OPEN),
                i.consume_shortcut(&SAVE),
                i.consume_shortcut(&SOLVE),
                i.consume_shortcut(&CAPTURE),
            )
        });
        if open {
            self.ask_path(FileAction::Open);
        }
        if save {
            match self.doc.as_ref().and_then(|d| d.path.clone()) {
                Some(p) => self.save_session_to(&p),
                None => self.ask_path(FileAction::SaveSession),
            }
        }
        if solve {
            self.start_solve();
        }
        if capture {
            self.toggle_capture();
        }
    }

    fn dropped_files(&mut self, ui: &mut Ui) {
        let dropped: Vec<PathBuf> = ui.input(|i| {
            i.raw
                .dropped_files
                .iter()
                .map(|f| f.path().to_path_buf())
                .filter(|p| !p.as_os_str().is_empty())
                .collect()
        });
        if let Some(p) = dropped.first() {
            self.open_path(p);
        }
    }

    fn menu_bar(&mut self, ui: &mut Ui) {
        egui::MenuBar::new().ui(ui, |ui| {
            ui.menu_button(tr!("File"), |ui| {
                if ui.button(tr!("Open session…  (Ctrl+O)")).clicked() {
                    self.ask_path(FileAction::Open);
                }
                if ui.button(tr!("Save session as…  (Ctrl+S)")).clicked() {
                    self.ask_path(FileAction::SaveSession);
                }
                if ui.button(tr!("Export calibration…")).clicked() {
                    self.ask_path(FileAction::ExportCalibration);
                }
                if ui.button(tr!("Export PLY cloud…")).clicked() {
                    self.ask_path(FileAction::ExportCloud(CloudFile::Ply));
                }
                if ui.button(tr!("Export PCD cloud…")).clicked() {
                    self.ask_path(FileAction::ExportCloud(CloudFile::Pcd));
                }
                if ui.button(tr!("Export PointCloud2 (MCAP)…")).clicked() {
                    self.ask_path(FileAction::ExportCloud(CloudFile::Mcap));
                }
                if ui.button(tr!("Export URDF joint…")).clicked() {
                    self.ask_path(FileAction::ExportUrdf);
                }
                if ui.button(tr!("Write report…")).clicked() {
                    self.ask_path(FileAction::Report);
                }
                ui.separator();
                let recent = self.settings.recent_files.clone();
                ui.menu_button(tr!("Recent"), |ui| {
                    if recent.is_empty() {
                        ui.label(tr!("no recent files"));
                    }
                    for p in recent {
                        if ui.button(p.display().to_string()).clicked() {
                            self.open_path(&p);
                        }
                    }
                });
            });
            self.language_menu(ui);
            ui.separator();
            self.panels.tabs_ui(ui);
            ui.separator();
            ui.label(self.rig.summary());
        });
    }

    /// The language menu. Its title is in both languages, so that whoever landed in the
    /// wrong one finds it.
    fn language_menu(&mut self, ui: &mut Ui) {
        ui.menu_button("语言 Language", |ui| {
            let mut choice = self.settings.language;
            let system = format!(
                "{} ({})",
                tr!("Follow the system"),
                self.system_language.native_name()
            );
            ui.radio_value(&mut choice, None, system);
            for language in Language::ALL {
                ui.radio_value(&mut choice, Some(language), language.native_name());
            }
            if choice != self.settings.language {
                self.settings.language = choice;
                crate::i18n::set_language(self.language());
                ui.ctx().send_viewport_cmd(egui::ViewportCommand::Title(
                    tr!("railcal workbench").into(),
                ));
                self.save_settings();
            }
        });
    }

    fn status_line(&mut self, ui: &mut Ui) {
        ui.horizontal(|ui| {
            if let Some(doc) = &self.doc {
                let dirty = if doc.dirty { tr!(" (unsaved)") } else { "" };
                ui.label(format!("{}{dirty}", doc.title()));
                ui.separator();
            }
            if self.file_job.is_running() {
                ui.spinner();
                ui.label(tr!("reading or writing a file…"));
            } else if self.find_job.is_running() {
                ui.spinner();
                ui.label(tr!("finding the sphere…"));
            } else if self.solve_job.is_running() {
                ui.spinner();
                ui.label(tr!("solving…"));
            }
            match self.status.last() {
                Some(e) => {
                    ui.colored_label(e.level.color(ui.visuals()), &e.text);
                }
                None => {
                    ui.label(tr!("ready"));
                }
            }
        });
    }
}

impl Workbench {
    /// Writes the calibration report (one self-contained HTML file) of the open session
    /// and its best solution, with the diagnostics and the validation when they exist.
    pub fn write_report_to(&mut self, path: &std::path::Path) {
        use crate::report::{self, ReportInput, ValidationInput};
        let (Some(doc), Some(run)) = (self.doc.as_ref(), self.analysis.best()) else {
            self.say(
                Level::Warning,
                tr!("nothing to report: open a session and solve first"),
            );
            return;
        };
        let calibration = run.calibration();
        let detection = self.analysis.detection.as_ref();
        let residuals = detection.map_or_else(
            || run.solution.stops.clone(),
            |d| crate::solver::solution::stop_residuals(&d.stop_points(), &run.solution.model()),
        );
        let method = calibration.method.as_str();
        let mut curves: Vec<(&str, &[crate::model::IterationRecord])> = vec![(method, &run.curve)];
        // The best run is the joint one when both ran: the paper's curve goes beside it.
        let other = match (&self.analysis.joint, &self.analysis.paper) {
            (Some(_), Some(p)) => Some((tr!("paper"), p)),
            _ => None,
        };
        if let Some((name, r)) = other {
            curves.push((name, &r.curve));
        }
        let validation_source = self
            .validation
            .session
            .as_ref()
            .map_or_else(String::new, |(p, _)| p.display().to_string());
        let validation = self
            .validation
            .result
            .as_ref()
            .map(|(m, _)| ValidationInput {
                source: &validation_source,
                measurement: m,
                nominal: self.validation.checks(),
            });
        let title = doc.title();
        let notes: Vec<String> =
            super::document::support_warnings(run, detection, self.settings.noise_mm);
        let input = ReportInput {
            session_source: &title,
            session: &doc.session,
            calibration_source: tr!("solved in the workbench"),
            calibration: &calibration,
            radius_sigma_mm: run.solution.radius_sigma_mm,
            detection,
            stop_residuals: &residuals,
            included: &doc.included,
            iterations: &curves,
            diagnostics: self.analysis.diagnostics.as_ref(),
            validation,
            notes,
            software_version: env!("CARGO_PKG_VERSION"),
            generated_at: report::utc_now(),
        };
        let html = report::render_html(&input);
        let path = path.to_path_buf();
        self.file_job(move || {
            FileDone::Wrote(match report::write_report(&path, &html) {
                Ok(()) => Ok(tr!("report written to {}", path.display())),
                Err(e) => Err(tr!("report not written: {e}")),
            })
        });
    }
}

impl eframe::App for Workbench {
    fn ui(&mut self, ui: &mut Ui, _frame: &mut eframe::Frame) {
        self.show(ui);
    }

    fn save(&mut self, _storage: &mut dyn eframe::Storage) {
        self.save_settings();
    }

    fn on_exit(&mut self, _gl: Option<&eframe::glow::Context>) {
        // The window is closing: the one place the UI thread waits (briefly) for a file.
        if !self.flush_settings(std::time::Duration::from_secs(2)) {
            eprintln!("railcal: the settings were still being written at exit");
        }
    }
}
