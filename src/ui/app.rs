//! The workbench's state and frame loop: panels as tabs, a menu bar, a status line, and
//! the background work (devices, capture, sphere finding, solving) polled every frame.
//! The panels ([`super::registry`]) draw from a [`PanelCtx`] and push [`Action`]s, applied
//! here after drawing; the devices are driven in `app/rig.rs`, the sphere search, the solve,
//! the diagnostics and the validation in `app/analysis.rs`, the files in `app/file_work.rs`.

mod analysis;
mod file_work;
mod rig;

use analysis::{FindDone, SolveDone};
use file_work::{DialogResult, FileDone};

use crate::i18n::{Language, tr};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use egui::{Key, KeyboardShortcut, Modifiers, Ui};

use super::capture::CapturePanel;
use super::document::{Analysis, CloudFile, Document};
use super::jobs::{JobSlot, Spawner};
use super::live_feed::LiveFeed;
use super::panel::{Action, Event, FileAction, Panel, PanelCtx, PanelId, RigPhase, RigView, Work};
use super::registry::Panels;
use super::rig_state::RigState;
use super::settings::Settings;
pub use super::status::{Level, StatusEntry};
use super::validation::{MeasuredScan, Validation};
use crate::device::source::Waker;
use crate::model::{IterationRecord, Method};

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
            live: &$app.live,
            work: $work,
            live_curve: &$app.live_curve,
            validation: &$app.validation,
            resume_offer: $app.resume_offer.as_deref(),
            jobs: &$app.jobs,
        }
    };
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
    /// What the lidar sends, and the ball found in it.
    pub live: LiveFeed,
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
    find_job: JobSlot<FindDone>,
    solve_job: JobSlot<SolveDone, (Method, IterationRecord)>,
    /// The diagnostics of a joint solution, tagged with the generation they belong to.
    diagnostics_job: JobSlot<(u64, crate::solver::diagnostics::Diagnostics)>,
    /// Which solution the diagnostics belong to.
    diagnostics_generation: u64,
    /// Measuring the validation scan.
    measure_job: JobSlot<Result<MeasuredScan, String>>,
    dialog_job: JobSlot<DialogResult>,
    /// Reading and writing files (one at a time, never on the UI thread).
    file_job: JobSlot<FileDone>,
    /// Writing the settings.
    settings_job: JobSlot<Result<(), String>>,
    /// Checking which recent files (and the unfinished capture) still exist.
    recent_job: JobSlot<Vec<(PathBuf, bool)>>,
    /// The last answer of that check, and when it was asked.
    recent_exist: (Vec<(PathBuf, bool)>, Option<Instant>),
    /// Bumped whenever the data or the options change; stale results are dropped.
    generation: u64,
    waker: Waker,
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
            live: LiveFeed::default(),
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
            Action::SetPlannerInputs {
                distance_mm,
                equator_mm,
            } => {
                if let Some(capture) = self.panels.get_mut::<CapturePanel>() {
                    capture.planner.set_inputs(distance_mm, equator_mm);
                }
            }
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

    /// Makes `doc` the document and analyses it.
    pub fn set_document(&mut self, doc: Document) {
        self.doc = Some(doc);
        self.analysis = Analysis::default();
        self.panels.tell(Event::DocumentReplaced);
        self.start_find();
    }

    /// Takes in everything the workers have reported. Called at the start of every frame;
    /// tests call it to step the app without a window.
    pub fn poll(&mut self) {
        self.poll_rig();
        self.live.update_circle(self.settings.sphere_radius_mm);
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
