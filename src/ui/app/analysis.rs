//! What the workbench works out beside the solve: the diagnostics of every new joint
//! solution ([`crate::solver::diagnostics`]), and the validation of a calibration on a
//! known object (its files read on the file thread, its measurement on a worker).

use crate::i18n::tr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::{FileDone, Level, Workbench};
use crate::files;
use crate::model::{Calibration, Method, Session};
use crate::pipeline;
use crate::solver::diagnostics::{self, DiagnosticOptions};
use crate::ui::jobs::Reporter;
use crate::ui::validation::ValidationCalibration;

impl Workbench {
    /// Runs the diagnostics of the current joint solution on a worker thread.
    pub fn start_diagnostics(&mut self) {
        let (Some(doc), Some(det), Some(run)) = (
            self.doc.as_ref(),
            self.analysis.detection.as_ref(),
            self.analysis.joint.as_ref(),
        ) else {
            return;
        };
        let stops = pipeline::included_points(det, Some(&doc.included));
        let solution = run.solution.clone();
        let radius = self.analysis.radius_mm.unwrap_or_else(|| self.radius_mm());
        let opts = self.calibrate_options(Method::Joint);
        let session = Arc::clone(&doc.session);
        let generation = self.generation;
        self.analysis.diagnostics_error = None;
        let job = self.diagnostics_job.start(
            &self.jobs,
            "diagnostics",
            move |_: &Reporter<()>, cancel| {
                let joint =
                    pipeline::joint_options(&session, radius, &opts, Some(Arc::clone(cancel)));
                (
                    generation,
                    diagnostics::run_all(&stops, &solution, &DiagnosticOptions::new(joint)),
                )
            },
        );
        if let Err(e) = job {
            self.analysis.diagnostics_error = Some(e.clone());
            self.say(Level::Error, e);
        }
    }

    /// Takes in the diagnostics, and starts them for a new joint solution.
    pub(super) fn poll_diagnostics(&mut self) {
        match self.diagnostics_job.poll() {
            Some(Ok((generation, d))) if generation == self.generation => {
                self.analysis.diagnostics = Some(d);
                self.diagnostics_generation = generation;
            }
            Some(Err(e)) => {
                self.analysis.diagnostics_error = Some(e.clone());
                self.say(Level::Error, e);
            }
            Some(Ok(_)) | None => {}
        }
        // A new joint solution gets its diagnostics.
        if self.analysis.joint.is_some()
            && !self.diagnostics_job.is_running()
            && self.diagnostics_generation != self.generation
            && !self.is_busy()
        {
            self.analysis.diagnostics = None;
            self.diagnostics_generation = self.generation;
            self.start_diagnostics();
        }
    }

    /// Whether a planner or diagnostics job is running.
    #[must_use]
    pub fn is_planning(&self) -> bool {
        self.diagnostics_job.is_running() || self.panels.busy()
    }

    /// Uses the workbench's current solution as the calibration to validate.
    pub fn validate_with_current_solution(&mut self) {
        match self.analysis.best() {
            Some(run) => {
                self.validation.calibration = Some(ValidationCalibration {
                    source: tr!("the workbench's solution").into(),
                    calibration: run.calibration(),
                });
                self.say(Level::Info, tr!("validating the current solution"));
            }
            None => self.say(
                Level::Warning,
                tr!("no solution yet: solve a calibration session first"),
            ),
        }
    }

    /// Reads the calibration to validate from a file, on the file thread.
    pub fn validate_calibration_file(&mut self, path: &Path) {
        let path = path.to_path_buf();
        self.file_job(move || {
            let r = files::read_calibration(&path).map_err(|e| e.to_string());
            FileDone::ValidationCalibration(path, r)
        });
    }

    /// Takes in the calibration read for validation.
    pub(super) fn validation_calibration_read(
        &mut self,
        path: &Path,
        read: Result<Calibration, String>,
    ) {
        match read {
            Ok(c) => {
                self.validation.calibration = Some(ValidationCalibration {
                    source: path.display().to_string(),
                    calibration: c,
                });
                self.say(
                    Level::Info,
                    tr!("calibration {} loaded for validation", path.display()),
                );
            }
            Err(e) => self.say(Level::Error, tr!("calibration not loaded: {e}")),
        }
    }

    /// Reads the scan of the known object from a file (it may omit the sphere radius), on
    /// the file thread.
    pub fn validate_session_file(&mut self, path: &Path) {
        let path = path.to_path_buf();
        self.file_job(move || {
            let r = files::read_session(&path)
                .map(|l| l.session)
                .map_err(|e| e.to_string());
            FileDone::ValidationSession(path, r)
        });
    }

    /// Takes in the scan read for validation.
    pub(super) fn validation_session_read(&mut self, path: PathBuf, read: Result<Session, String>) {
        match read {
            Ok(session) => {
                let text = tr!("validation scan {} loaded", path.display());
                self.validation.set_scan(path, session);
                self.say(Level::Info, text);
            }
            Err(e) => self.say(Level::Error, tr!("validation scan not loaded: {e}")),
        }
    }

    /// Measures the validation scan with the calibration on a worker thread, looking for
    /// at most `max_planes` planes.
    pub fn start_measure(&mut self, max_planes: usize) {
        let Some(work) = self
            .validation
            .measure_work(self.settings.noise_mm, max_planes)
        else {
            self.say(
                Level::Warning,
                tr!("choose a calibration and a validation scan first"),
            );
            return;
        };
        let job = self
            .measure_job
            .start(&self.jobs, "measure", move |_: &Reporter<()>, _| work());
        if let Err(e) = job {
            self.say(Level::Error, e);
        }
    }

    pub(super) fn poll_validation(&mut self) {
        let Some(result) = self.measure_job.poll() else {
            return;
        };
        match result.and_then(|r| r) {
            Ok((m, cloud)) => {
                self.say(
                    Level::Info,
                    tr!(
                        "measured: {} planes in {} returns",
                        m.planes.len(),
                        m.points
                    ),
                );
                self.validation.set_result((m, cloud));
            }
            Err(e) => self.say(Level::Error, tr!("measuring failed: {e}")),
        }
    }

    /// Fits a plane to points of the validation cloud (indices into it) and adds it.
    pub fn add_picked_plane(&mut self, indices: &[usize]) {
        match self.validation.pick_plane(indices) {
            Some(Ok(text)) => self.say(Level::Info, text),
            Some(Err(text)) => self.say(Level::Warning, text),
            None => {}
        }
    }
}
