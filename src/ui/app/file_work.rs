//! The workbench's files, never touched on the UI thread: the settings written, sessions
//! opened and saved, the exports and the report, which recent files still exist, and the
//! native file dialog, each on a worker thread that reports back.

use crate::i18n::tr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use super::{Level, Workbench};
use crate::files;
use crate::model::Session;
use crate::ui::document::{CloudFile, Document};
use crate::ui::jobs::Reporter;
use crate::ui::panel::FileAction;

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

impl Workbench {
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
                match crate::ui::document::export_cloud(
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

    pub(super) fn poll_files(&mut self) {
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
                        .filter(|p| crate::ui::panel::was_there(&self.recent_exist.0, p));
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

    pub(super) fn poll_dialog(&mut self) {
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
            crate::ui::document::support_warnings(run, detection, self.settings.noise_mm);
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
