//! Before a capture: the predicted 1σ cone of v for the plan (the Cramér-Rao bound of the
//! planned stops, [`crate::solver::planner`]) and a suggested plan that reaches a target;
//! for a sweep, σ(v) and σ(τ) of the lidar–rail time offset
//! ([`crate::solver::sweep_planner`]) and the quickest sweep that reaches the target.
//! After a solve: the diagnostics of the calibration data ([`crate::solver::diagnostics`]).
//! All run on worker threads.
//!
//! The sweep planner simulates the sweep on the rig the stop planner's [`PlanSpec`]
//! describes ([`sweep_planner::sweep_config`]: the ball at the ball distance, its equator
//! at the given rail position, the spec's lidar), with the lidar's measured revolution
//! rate, rail reports at the sequencer's 20 Hz and ramps of [`SWEEP_RAMP_MM_S2`].

use crate::i18n::tr;
use egui::Ui;

use super::app::{Level, Workbench};
use super::jobs::{JobSlot, Reporter};
use super::settings::{CaptureMode, SweepSettings};
use super::widgets;
use crate::device::sequencer::SweepPlan;
use crate::model::Method;
use crate::pipeline;
use crate::sim::continuous::{ContinuousConfig, Sweep};
use crate::solver::diagnostics::{self, DiagnosticOptions, Diagnostics, Verdict};
use crate::solver::planner::{self, Plan, PlanPrediction, PlanSpec, SuggestLimits, Suggestion};
use crate::solver::sweep_planner::{self, SweepPrediction, SweepSuggestion};

/// Acceleration assumed for the sweep's ramps, mm/s² (the simulated rig's and `railcal
/// plan --sweep`'s default; GRBL's `$12x` on a real rail): ramps are a small part of a
/// sweep, so the prediction barely depends on it.
pub const SWEEP_RAMP_MM_S2: f64 = 500.0;
/// Rail status reports per second during a sweep (the sequencer polls GRBL at 20 Hz).
const SWEEP_REPORT_HZ: f64 = 20.0;

/// The planner's inputs and results.
#[derive(Default)]
pub struct PlanningState {
    /// Approximate in-plane range to the ball's centre, mm (0: not set).
    pub distance_mm: f64,
    /// Rail position where the scan plane cuts the ball's equator, mm.
    pub equator_mm: f64,
    /// The target cone, degrees.
    pub target_deg: f64,
    /// The prediction for the current plan.
    pub prediction: Option<Result<PlanPrediction, String>>,
    /// The suggestion.
    pub suggestion: Option<Result<Suggestion, String>>,
    pub(super) predict_job: JobSlot<Result<PlanPrediction, String>>,
    pub(super) suggest_job: JobSlot<Result<Suggestion, String>>,
    /// The prediction for the current sweep.
    pub sweep_prediction: Option<Result<SweepPrediction, String>>,
    /// The quickest sweep reaching the target.
    pub sweep_suggestion: Option<Result<SweepSuggestion, String>>,
    pub(super) sweep_predict_job: JobSlot<Result<SweepPrediction, String>>,
    pub(super) sweep_suggest_job: JobSlot<Result<SweepSuggestion, String>>,
    /// The diagnostics of the current joint solution.
    pub diagnostics: Option<Diagnostics>,
    pub(super) diagnostics_job: JobSlot<(u64, Diagnostics)>,
    /// Which solution the diagnostics belong to.
    pub(super) diagnostics_generation: u64,
}

impl Workbench {
    fn plan_spec(&self) -> PlanSpec {
        let s = &self.settings;
        let p = &self.planning;
        let (lo, hi) = match self.rig_limits() {
            Some(l) => (l.min_mm, l.max_mm),
            None => (
                s.plan_start_mm.min(s.plan_end_mm),
                s.plan_start_mm.max(s.plan_end_mm),
            ),
        };
        let mut spec = PlanSpec::new(s.sphere_radius_mm, p.distance_mm, lo, hi);
        spec.equator_rail_mm = Some(p.equator_mm);
        spec.noise.sigma_mm = s.noise_mm.max(1e-3);
        spec.free_radius = s.free_radius;
        spec
    }

    /// The simulated rig and sweep the sweep planner predicts (module docs).
    fn sweep_config(&self, plan: &SweepPlan) -> ContinuousConfig {
        let sweep = Sweep {
            start_mm: plan.from_mm,
            end_mm: plan.to_mm,
            passes: plan.passes,
            feeds_mm_s: plan.feeds_mm_per_min.iter().map(|f| f / 60.0).collect(),
            accel_mm_s2: SWEEP_RAMP_MM_S2,
            run_up: false,
            revolutions_per_s: self.revolutions_per_s(),
            report_hz: SWEEP_REPORT_HZ,
            report_jitter_s: 0.0,
            report_drop_prob: 0.0,
            time_offset_s: 0.0,
            exact_track: false,
            clock_origin_s: 0.0,
        };
        sweep_planner::sweep_config(&self.plan_spec(), sweep)
    }

    /// Predicts σ(v) and σ(τ) of the settings' sweep on a worker thread.
    pub fn start_predict_sweep(&mut self) {
        let plan = match self.settings.sweep.plan() {
            Ok(p) => p,
            Err(e) => {
                self.planning.sweep_prediction = Some(Err(e));
                return;
            }
        };
        let cfg = self.sweep_config(&plan);
        let job = self.planning.sweep_predict_job.start(
            &self.jobs,
            "sweep-planner",
            move |_: &Reporter<()>, _| {
                sweep_planner::predict_sweep(&cfg).map_err(|e| e.to_string())
            },
        );
        if let Err(e) = job {
            self.say(Level::Error, e);
        }
    }

    /// Searches for the quickest sweep over the settings' span reaching the target cone on
    /// a worker thread.
    pub fn start_suggest_sweep(&mut self) {
        let plan = match self.settings.sweep.plan() {
            Ok(p) => p,
            Err(e) => {
                self.planning.sweep_suggestion = Some(Err(e));
                return;
            }
        };
        let cfg = self.sweep_config(&plan);
        let target = self.planning.target_deg;
        let job = self.planning.sweep_suggest_job.start(
            &self.jobs,
            "sweep-planner",
            move |_: &Reporter<()>, _| {
                sweep_planner::suggest_sweep(&cfg, target, None).map_err(|e| e.to_string())
            },
        );
        if let Err(e) = job {
            self.say(Level::Error, e);
        }
    }

    /// Fills the planner's distance and equator from the current solution (or defaults).
    fn planner_defaults(&mut self) {
        if self.planning.target_deg > 0.0 {
            return;
        }
        self.planning.target_deg = 0.1;
        self.planning.distance_mm = 600.0;
        self.planning.equator_mm = 0.5 * (self.settings.plan_start_mm + self.settings.plan_end_mm);
        if let (Some(run), Some(doc)) = (self.analysis.best(), self.doc.as_ref()) {
            let c = run.solution.sphere_center_mm;
            let v = run.solution.direction;
            self.planning.distance_mm = c.x.hypot(c.y);
            if v.z.abs() > 1e-6
                && let Some(s0) = doc.session.stops.first()
            {
                self.planning.equator_mm = s0.rail_mm + c.z / v.z;
            }
        }
    }

    /// Predicts the cone of v for the settings' plan on a worker thread.
    pub fn start_predict(&mut self) {
        let spec = self.plan_spec();
        let plan = match self.settings.plan() {
            Ok(p) => Plan {
                first_rail_mm: p.stops_mm.first().copied().unwrap_or(0.0),
                last_rail_mm: p.stops_mm.last().copied().unwrap_or(0.0),
                stops: p.stops_mm.len(),
                revolutions_per_stop: p.revolutions_per_stop,
            },
            Err(e) => {
                self.planning.prediction = Some(Err(e));
                return;
            }
        };
        let job =
            self.planning
                .predict_job
                .start(&self.jobs, "planner", move |_: &Reporter<()>, _| {
                    planner::predict(&spec, &plan).map_err(|e| e.to_string())
                });
        if let Err(e) = job {
            self.say(Level::Error, e);
        }
    }

    /// Searches for the cheapest plan reaching the target cone on a worker thread.
    pub fn start_suggest(&mut self) {
        let spec = self.plan_spec();
        let target = self.planning.target_deg;
        let job =
            self.planning
                .suggest_job
                .start(&self.jobs, "planner", move |_: &Reporter<()>, _| {
                    planner::suggest_plan(&spec, target, &SuggestLimits::default())
                        .map_err(|e| e.to_string())
                });
        if let Err(e) = job {
            self.say(Level::Error, e);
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
        let stops = crate::pipeline::included_points(det, Some(&doc.included));
        let solution = run.solution.clone();
        let radius = self.analysis.radius_mm.unwrap_or_else(|| self.radius_mm());
        let opts = self.calibrate_options(Method::Joint);
        let session = std::sync::Arc::clone(&doc.session);
        let generation = self.generation;
        let job = self.planning.diagnostics_job.start(
            &self.jobs,
            "diagnostics",
            move |_: &Reporter<()>, cancel| {
                let joint = pipeline::joint_options(
                    &session,
                    radius,
                    &opts,
                    Some(std::sync::Arc::clone(cancel)),
                );
                (
                    generation,
                    diagnostics::run_all(&stops, &solution, &DiagnosticOptions::new(joint)),
                )
            },
        );
        if let Err(e) = job {
            self.say(Level::Error, e);
        }
    }

    pub(super) fn poll_planning(&mut self) {
        // A dead planner thread is an error of the result it owed.
        if let Some(r) = self.planning.predict_job.poll() {
            self.planning.prediction = Some(r.and_then(|r| r));
        }
        if let Some(r) = self.planning.suggest_job.poll() {
            self.planning.suggestion = Some(r.and_then(|r| r));
        }
        if let Some(r) = self.planning.sweep_predict_job.poll() {
            self.planning.sweep_prediction = Some(r.and_then(|r| r));
        }
        if let Some(r) = self.planning.sweep_suggest_job.poll() {
            self.planning.sweep_suggestion = Some(r.and_then(|r| r));
        }
        match self.planning.diagnostics_job.poll() {
            Some(Ok((generation, d))) if generation == self.generation => {
                self.planning.diagnostics = Some(d);
                self.planning.diagnostics_generation = generation;
            }
            Some(Err(e)) => self.say(Level::Error, e),
            Some(Ok(_)) | None => {}
        }
        // A new joint solution gets its diagnostics.
        if self.analysis.joint.is_some()
            && !self.planning.diagnostics_job.is_running()
            && self.planning.diagnostics_generation != self.generation
            && !self.is_busy()
        {
            self.planning.diagnostics = None;
            self.planning.diagnostics_generation = self.generation;
            self.start_diagnostics();
        }
    }

    /// Whether a planner or diagnostics job is running.
    #[must_use]
    pub fn is_planning(&self) -> bool {
        self.planning.predict_job.is_running()
            || self.planning.suggest_job.is_running()
            || self.planning.sweep_predict_job.is_running()
            || self.planning.sweep_suggest_job.is_running()
            || self.planning.diagnostics_job.is_running()
    }

    pub(super) fn planner_section(&mut self, ui: &mut Ui) {
        self.planner_defaults();
        ui.horizontal(|ui| {
            widgets::number(
                ui,
                tr!("ball distance"),
                &mut self.planning.distance_mm,
                " mm",
                5.0,
                tr!("Approximate range from the lidar to the ball's centre, in the scan plane."),
            );
            widgets::number(
                ui,
                tr!("equator at rail"),
                &mut self.planning.equator_mm,
                " mm",
                1.0,
                tr!("The rail position where the scan plane passes through the ball's centre."),
            );
            widgets::number(
                ui,
                tr!("target cone"),
                &mut self.planning.target_deg,
                "°",
                0.005,
                tr!("The 1σ cone of v the calibration should reach."),
            );
        });
        if self.settings.capture_mode == CaptureMode::Sweep {
            self.sweep_planner_section(ui);
            return;
        }
        ui.horizontal(|ui| {
            if ui
                .add_enabled(!self.planning.predict_job.is_running(), egui::Button::new(tr!("Predict this plan")))
                .on_hover_text(tr!("The Cramér-Rao bound of the planned stops: the smallest 1σ cone of v any unbiased solver can reach with them."))
                .clicked()
            {
                self.start_predict();
            }
            if ui
                .add_enabled(!self.planning.suggest_job.is_running(), egui::Button::new(tr!("Suggest a plan")))
                .on_hover_text(tr!("The quickest plan (stops, span, revolutions) whose predicted cone reaches the target."))
                .clicked()
            {
                self.start_suggest();
            }
            if self.planning.predict_job.is_running() || self.planning.suggest_job.is_running() {
                ui.spinner();
            }
        });
        match &self.planning.prediction {
            Some(Ok(p)) => {
                ui.label(tr!("predicted 1σ cone of v for this plan: {:.4}° (known radius {:.4}°, free radius {:.4}°)",
                    p.direction_sigma_deg, p.known_radius_sigma_deg, p.free_radius_sigma_deg
                ));
            }
            Some(Err(e)) => {
                ui.colored_label(ui.visuals().error_fg_color, e);
            }
            None => {}
        }
        let mut apply: Option<Plan> = None;
        match &self.planning.suggestion {
            Some(Ok(s)) => {
                let p = &s.prediction.plan;
                let text = if s.reached {
                    tr!("suggested: {}", s.message)
                } else {
                    tr!("the target cannot be reached: {}", s.message)
                };
                ui.label(text);
                if ui.button(tr!("Use the suggested plan")).clicked() {
                    apply = Some(*p);
                }
            }
            Some(Err(e)) => {
                ui.colored_label(ui.visuals().error_fg_color, e);
            }
            None => {}
        }
        if let Some(p) = apply {
            let s = &mut self.settings;
            s.plan_by_count = true;
            s.plan_count = p.stops;
            s.plan_start_mm = p.first_rail_mm;
            s.plan_end_mm = p.last_rail_mm;
            s.plan_revolutions = p.revolutions_per_stop;
            self.planning.prediction = None;
            self.say(
                Level::Info,
                tr!("the suggested plan is now the capture plan"),
            );
        }
    }

    fn sweep_planner_section(&mut self, ui: &mut Ui) {
        let p = &self.planning;
        let (predicting, suggesting) = (
            p.sweep_predict_job.is_running(),
            p.sweep_suggest_job.is_running(),
        );
        ui.horizontal(|ui| {
            if ui
                .add_enabled(!predicting, egui::Button::new(tr!("Predict this sweep")))
                .on_hover_text(tr!("The Cramér-Rao bounds of the sweep: the smallest σ(v) and σ(τ) (the lidar–rail time offset) any unbiased solver can reach with it, from a noise-free simulation of the sweep on this rig."))
                .clicked()
            {
                self.start_predict_sweep();
            }
            if ui
                .add_enabled(!suggesting, egui::Button::new(tr!("Suggest a sweep")))
                .on_hover_text(tr!("The quickest sweep over this span (there and back, one feed) whose predicted σ(v) reaches the target cone."))
                .clicked()
            {
                self.start_suggest_sweep();
            }
            if predicting || suggesting {
                ui.spinner();
            }
        });
        match &self.planning.sweep_prediction {
            Some(Ok(p)) => {
                let tau = p.time_offset_sigma_s.map_or_else(
                    || tr!("σ(τ) not determined (one pass at one speed): held at 0").to_owned(),
                    |s| format!("σ(τ) {:.3} ms", 1e3 * s),
                );
                ui.label(tr!("predicted for this sweep: σ(v) {:.4}°, {tau} (σ(v) with τ known {:.4}°; {} sphere returns, {} of motion)",
                    p.usable_direction_sigma_deg(),
                    p.direction_known_offset_deg,
                    p.sphere_returns,
                    widgets::duration(p.seconds)
                ));
            }
            Some(Err(e)) => {
                ui.colored_label(ui.visuals().error_fg_color, e);
            }
            None => {}
        }
        let mut apply: Option<SweepSettings> = None;
        match &self.planning.sweep_suggestion {
            Some(Ok(s)) => {
                if s.reached {
                    ui.label(tr!("suggested: {}", s.message));
                    let w = &s.prediction.sweep;
                    if ui.button(tr!("Use the suggested sweep")).clicked() {
                        apply = Some(SweepSettings {
                            from_mm: w.start_mm,
                            to_mm: w.end_mm,
                            feed_mm_per_min: w.feeds_mm_s.first().copied().unwrap_or(20.0) * 60.0,
                            alternate: false,
                            passes: w.passes,
                            ..self.settings.sweep.clone()
                        });
                    }
                } else {
                    ui.label(tr!("the target cannot be reached: {}", s.message));
                }
            }
            Some(Err(e)) => {
                ui.colored_label(ui.visuals().error_fg_color, e);
            }
            None => {}
        }
        if let Some(sweep) = apply {
            self.settings.sweep = sweep;
            self.planning.sweep_prediction = None;
            self.say(
                Level::Info,
                tr!("the suggested sweep is now the capture plan"),
            );
        }
    }

    pub(super) fn diagnostics_section(&self, ui: &mut Ui) {
        ui.label(tr!("Diagnostics")).on_hover_text(tr!("Checks of the calibration data itself: do subsets agree, is the rail's scale right, is it straight, do the ranges read true, is the ball the stated size?"));
        let Some(d) = &self.planning.diagnostics else {
            if self.planning.diagnostics_job.is_running() {
                ui.horizontal(|ui| {
                    ui.spinner();
                    ui.label(tr!("running the diagnostics…"));
                });
            } else if let Some(e) = self.planning.diagnostics_job.died() {
                ui.colored_label(ui.visuals().error_fg_color, e);
            } else {
                ui.label(tr!("solve with the joint method to run them"));
            }
            return;
        };
        egui::Grid::new("diagnostics")
            .striped(true)
            .num_columns(4)
            .show(ui, |ui| {
                for h in [tr!("check"), tr!("value"), tr!("evidence"), tr!("verdict")] {
                    ui.strong(h);
                }
                ui.end_row();
                for s in d.summaries() {
                    ui.label(s.name).on_hover_text(&s.reason);
                    ui.monospace(&s.value).on_hover_text(&s.reason);
                    ui.label(s.sigmas.map_or_else(|| "–".into(), |z| format!("{z:.1}σ")));
                    let (text, color) = match s.verdict {
                        Some(Verdict::Ok) => (tr!("ok"), egui::Color32::from_rgb(80, 200, 80)),
                        Some(Verdict::Warn) => (tr!("warn"), ui.visuals().warn_fg_color),
                        Some(Verdict::Fail) => (tr!("FAIL"), ui.visuals().error_fg_color),
                        None => (tr!("n/a"), ui.visuals().weak_text_color()),
                    };
                    ui.colored_label(color, text).on_hover_text(&s.reason);
                    ui.end_row();
                }
            });
        ui.label(tr!(
            "overall: {} (hover a row for its reason)",
            d.worst().label()
        ));
    }

    fn rig_limits(&self) -> Option<crate::device::rail::TravelLimits> {
        match &self.rig {
            super::rig_state::RigState::Connected(_, meta) => Some(meta.limits),
            super::rig_state::RigState::Capturing(run) => Some(run.meta.limits),
            _ => None,
        }
    }
}
