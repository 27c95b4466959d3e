//! Before a capture: the predicted 1σ cone of v for the plan (the Cramér-Rao bound of the
//! planned stops, [`crate::solver::planner`]) and a suggested plan that reaches a target;
//! for a sweep, σ(v) and σ(τ) of the lidar–rail time offset
//! ([`crate::solver::sweep_planner`]) and the quickest sweep that reaches the target.
//! Part of the Capture panel; its jobs are its own, on worker threads.
//!
//! The sweep planner simulates the sweep on the rig the stop planner's [`PlanSpec`]
//! describes ([`sweep_planner::sweep_config`]: the ball at the ball distance, its equator
//! at the given rail position, the spec's lidar), with the lidar's measured revolution
//! rate, rail reports at the sequencer's 20 Hz and ramps of [`SWEEP_RAMP_MM_S2`].

use crate::i18n::tr;
use egui::Ui;

use super::jobs::{JobSlot, Reporter};
use super::panel::{Action, PanelCtx};
use super::settings::{CaptureMode, Settings, SweepSettings};
use super::status::Level;
use super::widgets;
use crate::device::sequencer::SweepPlan;
use crate::sim::continuous::{ContinuousConfig, Sweep};
use crate::solver::planner::{self, Plan, PlanPrediction, PlanSpec, SuggestLimits, Suggestion};
use crate::solver::sweep_planner::{self, SweepPrediction, SweepSuggestion};

/// Acceleration assumed for the sweep's ramps, mm/s² (the simulated rig's and `railcal
/// plan --sweep`'s default; GRBL's `$12x` on a real rail): ramps are a small part of a
/// sweep, so the prediction barely depends on it.
pub const SWEEP_RAMP_MM_S2: f64 = 500.0;
/// The target cone until the operator sets one, degrees.
pub const DEFAULT_TARGET_DEG: f64 = 0.1;
/// Rail status reports per second during a sweep (the sequencer polls GRBL at 20 Hz).
const SWEEP_REPORT_HZ: f64 = 20.0;

/// The planner's inputs and results.
#[derive(Default)]
pub struct Planner {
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
    predict_job: JobSlot<Result<PlanPrediction, String>>,
    suggest_job: JobSlot<Result<Suggestion, String>>,
    /// The prediction for the current sweep.
    pub sweep_prediction: Option<Result<SweepPrediction, String>>,
    /// The quickest sweep reaching the target.
    pub sweep_suggestion: Option<Result<SweepSuggestion, String>>,
    sweep_predict_job: JobSlot<Result<SweepPrediction, String>>,
    sweep_suggest_job: JobSlot<Result<SweepSuggestion, String>>,
}

/// The rig the planner predicts for: the settings' ball and noise, the ball `distance_mm`
/// from the lidar with its equator at rail position `equator_mm`, over the rail's travel
/// (the plan's span when the rail's limits are not known).
#[must_use]
pub fn plan_spec(ctx: &PanelCtx<'_>, s: &Settings, distance_mm: f64, equator_mm: f64) -> PlanSpec {
    let (lo, hi) = match ctx.rig.limits {
        Some(l) => (l.min_mm, l.max_mm),
        None => (
            s.plan_start_mm.min(s.plan_end_mm),
            s.plan_start_mm.max(s.plan_end_mm),
        ),
    };
    let mut spec = PlanSpec::new(s.sphere_radius_mm, distance_mm, lo, hi);
    spec.equator_rail_mm = Some(equator_mm);
    spec.noise.sigma_mm = s.noise_mm.max(1e-3);
    spec.free_radius = s.free_radius;
    spec
}

/// The settings' stop-and-go plan as the planner counts it.
///
/// # Errors
/// Why the settings give no plan (the message of [`Settings::plan`]).
pub fn stop_plan(s: &Settings) -> Result<Plan, String> {
    s.plan().map(|p| Plan {
        first_rail_mm: p.stops_mm.first().copied().unwrap_or(0.0),
        last_rail_mm: p.stops_mm.last().copied().unwrap_or(0.0),
        stops: p.stops_mm.len(),
        revolutions_per_stop: p.revolutions_per_stop,
    })
}

impl Planner {
    fn plan_spec(&self, ctx: &PanelCtx<'_>, s: &Settings) -> PlanSpec {
        plan_spec(ctx, s, self.distance_mm, self.equator_mm)
    }

    /// Takes the ball's distance and its equator's rail position (read off the live ball),
    /// forgetting the predictions made for the old ones.
    pub fn set_inputs(&mut self, distance_mm: f64, equator_mm: f64) {
        if self.target_deg <= 0.0 {
            self.target_deg = DEFAULT_TARGET_DEG;
        }
        self.distance_mm = distance_mm;
        self.equator_mm = equator_mm;
        self.prediction = None;
        self.suggestion = None;
        self.sweep_prediction = None;
        self.sweep_suggestion = None;
    }

    /// The simulated rig and sweep the sweep planner predicts (module docs).
    fn sweep_config(&self, ctx: &PanelCtx<'_>, s: &Settings, plan: &SweepPlan) -> ContinuousConfig {
        let sweep = Sweep {
            start_mm: plan.from_mm,
            end_mm: plan.to_mm,
            passes: plan.passes,
            feeds_mm_s: plan.feeds_mm_per_min.iter().map(|f| f / 60.0).collect(),
            accel_mm_s2: SWEEP_RAMP_MM_S2,
            run_up: false,
            revolutions_per_s: ctx.rig.revolutions_per_s,
            report_hz: SWEEP_REPORT_HZ,
            report_jitter_s: 0.0,
            report_drop_prob: 0.0,
            time_offset_s: 0.0,
            exact_track: false,
            clock_origin_s: 0.0,
        };
        sweep_planner::sweep_config(&self.plan_spec(ctx, s), sweep)
    }

    /// Predicts σ(v) and σ(τ) of the settings' sweep on a worker thread.
    fn start_predict_sweep(&mut self, ctx: &PanelCtx<'_>, s: &Settings, actions: &mut Vec<Action>) {
        let plan = match s.sweep.plan() {
            Ok(p) => p,
            Err(e) => {
                self.sweep_prediction = Some(Err(e));
                return;
            }
        };
        let cfg = self.sweep_config(ctx, s, &plan);
        let job =
            self.sweep_predict_job
                .start(ctx.jobs, "sweep-planner", move |_: &Reporter<()>, _| {
                    sweep_planner::predict_sweep(&cfg).map_err(|e| e.to_string())
                });
        if let Err(e) = job {
            actions.push(Action::Say(Level::Error, e));
        }
    }

    /// Searches for the quickest sweep over the settings' span reaching the target cone on
    /// a worker thread.
    fn start_suggest_sweep(&mut self, ctx: &PanelCtx<'_>, s: &Settings, actions: &mut Vec<Action>) {
        let plan = match s.sweep.plan() {
            Ok(p) => p,
            Err(e) => {
                self.sweep_suggestion = Some(Err(e));
                return;
            }
        };
        let cfg = self.sweep_config(ctx, s, &plan);
        let target = self.target_deg;
        let job =
            self.sweep_suggest_job
                .start(ctx.jobs, "sweep-planner", move |_: &Reporter<()>, _| {
                    sweep_planner::suggest_sweep(&cfg, target, None).map_err(|e| e.to_string())
                });
        if let Err(e) = job {
            actions.push(Action::Say(Level::Error, e));
        }
    }

    /// Fills the planner's distance and equator from the current solution (or defaults).
    fn defaults(&mut self, ctx: &PanelCtx<'_>, s: &Settings) {
        if self.target_deg > 0.0 {
            return;
        }
        self.target_deg = DEFAULT_TARGET_DEG;
        self.distance_mm = 600.0;
        self.equator_mm = 0.5 * (s.plan_start_mm + s.plan_end_mm);
        if let (Some(run), Some(doc)) = (ctx.analysis.best(), ctx.doc) {
            let c = run.solution.sphere_center_mm;
            let v = run.solution.direction;
            self.distance_mm = c.x.hypot(c.y);
            if v.z.abs() > 1e-6
                && let Some(s0) = doc.session.stops.first()
            {
                self.equator_mm = s0.rail_mm + c.z / v.z;
            }
        }
    }

    /// Predicts the cone of v for the settings' plan on a worker thread.
    fn start_predict(&mut self, ctx: &PanelCtx<'_>, s: &Settings, actions: &mut Vec<Action>) {
        let spec = self.plan_spec(ctx, s);
        let plan = match stop_plan(s) {
            Ok(p) => p,
            Err(e) => {
                self.prediction = Some(Err(e));
                return;
            }
        };
        let job = self
            .predict_job
            .start(ctx.jobs, "planner", move |_: &Reporter<()>, _| {
                planner::predict(&spec, &plan).map_err(|e| e.to_string())
            });
        if let Err(e) = job {
            actions.push(Action::Say(Level::Error, e));
        }
    }

    /// Searches for the cheapest plan reaching the target cone on a worker thread.
    fn start_suggest(&mut self, ctx: &PanelCtx<'_>, s: &Settings, actions: &mut Vec<Action>) {
        let spec = self.plan_spec(ctx, s);
        let target = self.target_deg;
        let job = self
            .suggest_job
            .start(ctx.jobs, "planner", move |_: &Reporter<()>, _| {
                planner::suggest_plan(&spec, target, &SuggestLimits::default())
                    .map_err(|e| e.to_string())
            });
        if let Err(e) = job {
            actions.push(Action::Say(Level::Error, e));
        }
    }

    /// Takes in what the planner's jobs sent; a dead planner thread is an error of the
    /// result it owed.
    pub fn poll(&mut self) {
        if let Some(r) = self.predict_job.poll() {
            self.prediction = Some(r.and_then(|r| r));
        }
        if let Some(r) = self.suggest_job.poll() {
            self.suggestion = Some(r.and_then(|r| r));
        }
        if let Some(r) = self.sweep_predict_job.poll() {
            self.sweep_prediction = Some(r.and_then(|r| r));
        }
        if let Some(r) = self.sweep_suggest_job.poll() {
            self.sweep_suggestion = Some(r.and_then(|r| r));
        }
    }

    /// Whether a planner job is running.
    #[must_use]
    pub fn is_running(&self) -> bool {
        self.predict_job.is_running()
            || self.suggest_job.is_running()
            || self.sweep_predict_job.is_running()
            || self.sweep_suggest_job.is_running()
    }

    /// The planner's inputs, buttons and results; "use the suggestion" edits `s`, the
    /// settings being edited.
    pub fn ui(
        &mut self,
        ui: &mut Ui,
        ctx: &PanelCtx<'_>,
        s: &mut Settings,
        actions: &mut Vec<Action>,
    ) {
        self.defaults(ctx, s);
        ui.horizontal(|ui| {
            widgets::number(
                ui,
                tr!("ball distance"),
                &mut self.distance_mm,
                " mm",
                5.0,
                tr!("Approximate range from the lidar to the ball's centre, in the scan plane."),
            );
            widgets::number(
                ui,
                tr!("equator at rail"),
                &mut self.equator_mm,
                " mm",
                1.0,
                tr!("The rail position where the scan plane passes through the ball's centre."),
            );
            widgets::number(
                ui,
                tr!("target cone"),
                &mut self.target_deg,
                "°",
                0.005,
                tr!("The 1σ cone of v the calibration should reach."),
            );
        });
        if s.capture_mode == CaptureMode::Sweep {
            self.sweep_ui(ui, ctx, s, actions);
            return;
        }
        ui.horizontal(|ui| {
            if ui
                .add_enabled(!self.predict_job.is_running(), egui::Button::new(tr!("Predict this plan")))
                .on_hover_text(tr!("The Cramér-Rao bound of the planned stops: the smallest 1σ cone of v any unbiased solver can reach with them."))
                .clicked()
            {
                self.start_predict(ctx, s, actions);
            }
            if ui
                .add_enabled(!self.suggest_job.is_running(), egui::Button::new(tr!("Suggest a plan")))
                .on_hover_text(tr!("The quickest plan (stops, span, revolutions) whose predicted cone reaches the target."))
                .clicked()
            {
                self.start_suggest(ctx, s, actions);
            }
            if self.predict_job.is_running() || self.suggest_job.is_running() {
                ui.spinner();
            }
        });
        match &self.prediction {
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
        match &self.suggestion {
            Some(Ok(suggestion)) => {
                let p = &suggestion.prediction.plan;
                let text = if suggestion.reached {
                    tr!("suggested: {}", suggestion.message)
                } else {
                    tr!("the target cannot be reached: {}", suggestion.message)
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
            s.plan_by_count = true;
            s.plan_count = p.stops;
            s.plan_start_mm = p.first_rail_mm;
            s.plan_end_mm = p.last_rail_mm;
            s.plan_revolutions = p.revolutions_per_stop;
            self.prediction = None;
            actions.push(Action::Say(
                Level::Info,
                tr!("the suggested plan is now the capture plan").into(),
            ));
        }
    }

    fn sweep_ui(
        &mut self,
        ui: &mut Ui,
        ctx: &PanelCtx<'_>,
        s: &mut Settings,
        actions: &mut Vec<Action>,
    ) {
        let (predicting, suggesting) = (
            self.sweep_predict_job.is_running(),
            self.sweep_suggest_job.is_running(),
        );
        ui.horizontal(|ui| {
            if ui
                .add_enabled(!predicting, egui::Button::new(tr!("Predict this sweep")))
                .on_hover_text(tr!("The Cramér-Rao bounds of the sweep: the smallest σ(v) and σ(τ) (the lidar–rail time offset) any unbiased solver can reach with it, from a noise-free simulation of the sweep on this rig."))
                .clicked()
            {
                self.start_predict_sweep(ctx, s, actions);
            }
            if ui
                .add_enabled(!suggesting, egui::Button::new(tr!("Suggest a sweep")))
                .on_hover_text(tr!("The quickest sweep over this span (there and back, one feed) whose predicted σ(v) reaches the target cone."))
                .clicked()
            {
                self.start_suggest_sweep(ctx, s, actions);
            }
            if predicting || suggesting {
                ui.spinner();
            }
        });
        match &self.sweep_prediction {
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
        match &self.sweep_suggestion {
            Some(Ok(suggestion)) => {
                if suggestion.reached {
                    ui.label(tr!("suggested: {}", suggestion.message));
                    let w = &suggestion.prediction.sweep;
                    if ui.button(tr!("Use the suggested sweep")).clicked() {
                        apply = Some(SweepSettings {
                            from_mm: w.start_mm,
                            to_mm: w.end_mm,
                            feed_mm_per_min: w.feeds_mm_s.first().copied().unwrap_or(20.0) * 60.0,
                            alternate: false,
                            passes: w.passes,
                            ..s.sweep.clone()
                        });
                    }
                } else {
                    ui.label(tr!("the target cannot be reached: {}", suggestion.message));
                }
            }
            Some(Err(e)) => {
                ui.colored_label(ui.visuals().error_fg_color, e);
            }
            None => {}
        }
        if let Some(sweep) = apply {
            s.sweep = sweep;
            self.sweep_prediction = None;
            actions.push(Action::Say(
                Level::Info,
                tr!("the suggested sweep is now the capture plan").into(),
            ));
        }
    }
}
