//! What the workbench works out, each on a worker thread: the sphere in the document, the
//! solve (then the diagnostics of every new joint solution,
//! [`crate::solver::diagnostics`]), and the validation of a calibration on a known object
//! (its files read on the file thread, its measurement on a worker).

use crate::i18n::tr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use super::file_work::FileDone;
use super::{Level, Workbench};
use crate::files;
use crate::model::{Calibration, IterationRecord, Method, Session};
use crate::pipeline::{self, CalibrateOptions};
use crate::solver::continuous::OffsetChoice;
use crate::solver::diagnostics::{self, DiagnosticOptions};
use crate::solver::joint::Loss;
use crate::solver::sphere_find::{Roi, SphereDetection};
use crate::ui::document::SolveRun;
use crate::ui::jobs::Reporter;
use crate::ui::panel::Event;
use crate::ui::settings::{LossSetting, MethodSetting};
use crate::ui::validation::ValidationCalibration;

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

impl Workbench {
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
            roi: self.live.roi,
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
        self.live.roi = roi;
        if self.doc.is_some() {
            self.start_find();
        }
    }

    pub(super) fn poll_analysis(&mut self) {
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
                    self.analysis.find_failed(e);
                }
            },
            Some(Err(e)) => {
                self.say(Level::Error, e.clone());
                self.analysis.find_failed(e);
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
