//! The Guide: the guided calibration, the first screen a technician sees. Three steps on
//! one page, each drawn from what the workbench really knows:
//!
//! 1. **Check the rig**: the [`checklist`] of the lidar, the rail, the ball in the live
//!    scan, the plan against the ball's equator and the planner's predicted cone, rebuilt
//!    every frame from the context ([`RigFacts`]), with the buttons each item's fix needs
//!    beside it (connect, move the rail to a second position, predict again, put the live
//!    ball into the planner).
//! 2. **Capture** the settings' plan (the Capture panel's), once the list is done or when
//!    the technician chooses to start anyway; the progress and a manual rail's prompt are
//!    the Capture panel's own widget ([`super::capture::run_ui`]).
//! 3. **Review** the session the capture wrote, once the workbench has found the ball,
//!    solved and diagnosed it (it does all three by itself after a capture):
//!    [`review_ui`], its export buttons, and the calibration written beside the session.
//!
//! The ball's slices are recorded ([`BallTrack`]) only while the rail stands still: one
//! slice each time it stands, from the second revolution after it stopped (the revolution
//! under way when it stopped began while it moved). One slice a standing, not one a
//! revolution: with every revolution's noise the equator's side, judged at 2σ, would flip
//! between settled and not, and the list with it, while nothing moves; "Forget the slices"
//! starts the track again after the ball itself was moved. The prediction runs the planner ([`planner::predict`]) on the plan with
//! the ball's distance and equator read off those slices ([`planner_inputs`]); while the
//! side of the equator is not settled it predicts for both candidates and keeps the worse.

use crate::i18n::tr;
use egui::Ui;

use super::checklist::{
    self, BallSlice, BallTrack, Equator, Item, ItemKind, ItemState, RigFacts, planner_inputs,
};
use super::jobs::{JobSlot, Reporter};
use super::panel::{Action, FileAction, Panel, PanelCtx, PanelId, RigPhase};
use super::review::{review, review_ui};
use super::settings::CaptureMode;
use super::status::Level;
use crate::device::rail::RailState;
use crate::device::rail_driver::RailCommand;
use crate::device::sequencer::CapturePlan;
use crate::solver::planner::{self, PlanPrediction, PlanSpec};

/// A prediction whose ball distance or equator candidates have since moved by more than
/// this is made again, mm: a step of the default plan (5 mm) moves a stop across the ball's
/// edge, less than that barely changes which stops see the ball. The track changes only
/// when the rail has stood at a new position, so this never re-predicts on noise alone.
pub const PREDICTION_STALE_MM: f64 = 5.0;

/// The planner's prediction for one plan and the inputs it was made with.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// The plan predicted for.
    pub plan: CapturePlan,
    /// The ball's distance used, mm.
    pub distance_mm: f64,
    /// The equator positions predicted for (two while the side is not settled), mm.
    pub candidates_mm: Vec<f64>,
    /// Everything else it depends on: the planner's spec with the ball's distance and
    /// equator left out (radius, noise, free radius, travel), see [`rig_key`].
    pub rig_key: PlanSpec,
    /// The worst of their predictions and the equator it was for, or why there is none.
    pub result: Result<(PlanPrediction, f64), String>,
}

/// The Guide's state: the ball's track, the prediction, the capture's prompt input.
#[derive(Debug, Default)]
pub struct GuidePanel {
    /// The ball's slices seen with the rail standing still.
    pub track: BallTrack,
    /// The checklist as last drawn.
    pub items: Vec<Item>,
    /// The prediction for the plan, when one has been made.
    pub prediction: Option<Prediction>,
    /// The technician chose to capture before the list is done.
    pub start_anyway: bool,
    /// The position typed for a manual rail's prompt.
    pub prompt_input: String,
    /// The rail standing still: its position, the revolution count when it was first seen
    /// there, and whether this standing's slice is recorded.
    still: Option<(f64, u64, bool)>,
    /// The prediction being made: what it is for, its result still to come.
    predicting: Option<Prediction>,
    predict_job: JobSlot<Result<(PlanPrediction, f64), String>>,
}

impl GuidePanel {
    /// The panel's id.
    pub const ID: PanelId = PanelId("guide");

    /// Records the live ball's slice of a new revolution while the rail stands still, and
    /// forgets the track when the devices are disconnected.
    fn observe(&mut self, ctx: &PanelCtx<'_>) {
        if ctx.rig.phase == RigPhase::Disconnected {
            self.track.clear();
            self.still = None;
            return;
        }
        let seen = ctx.live.revolutions_seen;
        let Some((RailState::Idle, Some(rail_mm))) = ctx.rig.rail else {
            self.still = None;
            return;
        };
        let (since, recorded) = match self.still {
            Some((at, since, recorded)) if (at - rail_mm).abs() < checklist::SAME_POSITION_MM => {
                (since, recorded)
            }
            _ => (seen, false),
        };
        let record = !recorded && seen > since + 1 && ctx.live.circle.is_some();
        if record && let Some(c) = &ctx.live.circle {
            self.track.push(BallSlice::from_live(rail_mm, c));
        }
        self.still = Some((rail_mm, since, recorded || record));
    }

    /// The prediction, if it is for `plan` and for the ball as the track sees it now: as
    /// many equator candidates (a settled side makes the worse-of-two prediction stale),
    /// each and the ball's distance within [`PREDICTION_STALE_MM`].
    fn current_prediction(&self, ctx: &PanelCtx<'_>, plan: &CapturePlan) -> Option<&Prediction> {
        let inputs = planner_inputs(&self.track, ctx.settings.sphere_radius_mm)?;
        let candidates = inputs.equator.candidates_mm();
        let near = |a: f64, b: f64| (a - b).abs() <= PREDICTION_STALE_MM;
        let key = rig_key(ctx);
        self.prediction.as_ref().filter(|p| {
            p.plan == *plan
                && p.rig_key == key
                && near(p.distance_mm, inputs.distance_mm)
                && p.candidates_mm.len() == candidates.len()
                && p.candidates_mm
                    .iter()
                    .zip(&candidates)
                    .all(|(a, b)| near(*a, *b))
        })
    }

    /// Starts the prediction of `plan` for the live ball (every equator candidate).
    fn start_predict(&mut self, ctx: &PanelCtx<'_>, plan: &CapturePlan, actions: &mut Vec<Action>) {
        let Some(inputs) = planner_inputs(&self.track, ctx.settings.sphere_radius_mm) else {
            return;
        };
        let candidates = inputs.equator.candidates_mm();
        if candidates.is_empty() || self.predict_job.is_running() {
            return;
        }
        let record = |result| Prediction {
            plan: plan.clone(),
            distance_mm: inputs.distance_mm,
            candidates_mm: candidates.clone(),
            rig_key: rig_key(ctx),
            result,
        };
        if ctx.settings.capture_mode == CaptureMode::Sweep {
            self.prediction = Some(record(Err(tr!(
                "The Guide predicts stop-and-go plans: predict the sweep in Capture."
            )
            .into())));
            return;
        }
        let stops = match super::planning::stop_plan(ctx.settings) {
            Ok(p) => p,
            Err(e) => {
                self.prediction = Some(record(Err(e)));
                return;
            }
        };
        let specs: Vec<(planner::PlanSpec, f64)> = candidates
            .iter()
            .map(|&e| {
                let spec = super::planning::plan_spec(ctx, ctx.settings, inputs.distance_mm, e);
                (spec, e)
            })
            .collect();
        let job = self
            .predict_job
            .start(ctx.jobs, "guide-planner", move |_: &Reporter<()>, _| {
                worst_prediction(&specs, &stops)
            });
        match job {
            Ok(_) => self.predicting = Some(record(Err(String::new()))),
            // Kept as the prediction, so that the next frame does not try (and say) it again.
            Err(e) => {
                actions.push(Action::Say(Level::Error, e.clone()));
                self.prediction = Some(record(Err(e)));
            }
        }
    }

    /// Takes in the prediction when it is made.
    fn poll_prediction(&mut self) {
        if let Some(r) = self.predict_job.poll()
            && let Some(made) = self.predicting.take()
        {
            self.prediction = Some(Prediction {
                result: r.and_then(|r| r),
                ..made
            });
        }
    }
}

/// What a prediction depends on besides the plan and the live ball: the planner's spec
/// with the ball's distance and equator left out.
fn rig_key(ctx: &PanelCtx<'_>) -> PlanSpec {
    super::planning::plan_spec(ctx, ctx.settings, 0.0, 0.0)
}

/// What the buttons under the items asked of the panel itself.
#[derive(Debug, Default)]
struct Asked {
    /// Predict again with the ball as seen now.
    predict: bool,
    /// Forget the ball's slices.
    forget: bool,
}

/// The planner's predictions of `stops` for every `(spec, equator)`: the one with the widest
/// cone, with its equator.
fn worst_prediction(
    specs: &[(planner::PlanSpec, f64)],
    stops: &planner::Plan,
) -> Result<(PlanPrediction, f64), String> {
    let mut worst: Option<(PlanPrediction, f64)> = None;
    for (spec, e) in specs {
        let p = planner::predict(spec, stops).map_err(|e| e.to_string())?;
        if worst
            .as_ref()
            .is_none_or(|(w, _)| p.direction_sigma_deg > w.direction_sigma_deg)
        {
            worst = Some((p, *e));
        }
    }
    worst.ok_or_else(|| tr!("no equator position to predict for").into())
}

/// Where to move the rail to see the ball from another position: a quarter of the ball's
/// radius from `rail_mm` toward the middle of the plan `plan_mid_mm`, inside `limits`
/// (the other way when the travel ends there).
fn next_position_mm(
    rail_mm: f64,
    plan_mid_mm: f64,
    radius_mm: f64,
    limits: Option<crate::device::rail::TravelLimits>,
) -> f64 {
    let step = 0.25 * radius_mm;
    let toward = if plan_mid_mm >= rail_mm { step } else { -step };
    let inside = |t: f64| limits.is_none_or(|l| l.contains(t));
    if inside(rail_mm + toward) {
        rail_mm + toward
    } else {
        rail_mm - toward
    }
}

/// The middle of a plan's rail positions, mm.
fn plan_mid_mm(plan: &CapturePlan) -> f64 {
    let pos = checklist::plan_positions(plan);
    let lo = pos.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = pos.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    0.5 * (lo + hi)
}

/// Where the calibration is written beside the session `path`: `x.session.json` →
/// `x.calibration.json`.
#[must_use]
pub fn calibration_beside(path: &std::path::Path) -> std::path::PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let stem = name
        .strip_suffix(".session.json")
        .or_else(|| name.strip_suffix(".json"))
        .unwrap_or(&name);
    path.with_file_name(format!("{stem}.calibration.json"))
}

impl Panel for GuidePanel {
    fn id(&self) -> PanelId {
        Self::ID
    }

    fn title(&self) -> &'static str {
        tr!("Guide")
    }

    fn poll(&mut self, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        self.poll_prediction();
        self.observe(ctx);
        // The prediction follows the live ball by itself: made once the ball's equator is
        // known, again when the plan changes or the side of the equator settles.
        if ctx.rig.phase != RigPhase::Connected {
            return;
        }
        let Ok(plan) = ctx.settings.plan() else {
            return;
        };
        let radius_mm = ctx.settings.sphere_radius_mm;
        let known = !self.track.equator(radius_mm).candidates_mm().is_empty();
        if known && !self.predict_job.is_running() && self.current_prediction(ctx, &plan).is_none()
        {
            self.start_predict(ctx, &plan, actions);
        }
    }

    fn busy(&self) -> bool {
        self.predict_job.is_running()
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        egui::ScrollArea::vertical()
            .id_salt("guide")
            .show(ui, |ui| {
                ui.heading(tr!("1. Check the rig"));
                ui.horizontal(|ui| {
                    super::connect::connection_ui(ui, ctx, actions);
                    if ctx.rig.phase == RigPhase::Disconnected {
                        ui.label(tr!(
                            "with the devices chosen in Connect: {} and {}",
                            ctx.settings.lidar.label(),
                            ctx.settings.rail.label()
                        ));
                    }
                });
                let done = self.checklist_step(ui, ctx, actions);
                ui.add_space(10.0);
                ui.heading(tr!("2. Capture"));
                self.capture_step(ui, ctx, done, actions);
                ui.add_space(10.0);
                ui.heading(tr!("3. Review"));
                review_step(ui, ctx, actions);
            });
    }
}

impl GuidePanel {
    /// The checklist with each item's fix; whether every item is done.
    fn checklist_step(
        &mut self,
        ui: &mut Ui,
        ctx: &PanelCtx<'_>,
        actions: &mut Vec<Action>,
    ) -> bool {
        let radius_mm = ctx.settings.sphere_radius_mm;
        let plan = ctx.settings.plan();
        let prediction = plan
            .as_ref()
            .ok()
            .and_then(|p| self.current_prediction(ctx, p));
        let capturing = ctx.rig.phase == RigPhase::Capturing;
        let facts = RigFacts {
            lidar: ctx.rig.lidar_health.as_ref(),
            rail: ctx.rig.rail,
            limits: ctx.rig.limits,
            track: &self.track,
            ball_in_view: ctx.live.framed_ball().is_some(),
            radius_mm,
            plan: plan.as_ref().map_err(String::as_str),
            prediction: prediction
                .map(|p| p.result.as_ref().map(|(p, _)| p).map_err(String::as_str)),
            target_deg: None,
        };
        let items = checklist::checklist(&facts);
        if capturing {
            // The sequencer owns the devices: the list stands as it was.
            ui.label(tr!(
                "The capture owns the devices now; the list is checked again after it."
            ));
            return checklist::all_done(&self.items);
        }
        let mut asked = Asked::default();
        checklist::checklist_ui(ui, &items, |ui, item| {
            self.fix_ui(ui, ctx, item, prediction, &mut asked, actions);
        });
        if asked.forget {
            self.track.clear();
            self.still = None;
        }
        if asked.predict
            && let Ok(p) = &plan
        {
            self.start_predict(ctx, p, actions);
        }
        let done = checklist::all_done(&items);
        self.items = items;
        done
    }

    /// The buttons that fix `item`, under it.
    fn fix_ui(
        &self,
        ui: &mut Ui,
        ctx: &PanelCtx<'_>,
        item: &Item,
        prediction: Option<&Prediction>,
        asked: &mut Asked,
        actions: &mut Vec<Action>,
    ) {
        let radius_mm = ctx.settings.sphere_radius_mm;
        let connected = ctx.rig.phase == RigPhase::Connected;
        let alarm = ctx.rig.rail.is_some_and(|(s, _)| s == RailState::Alarm);
        if item.kind == ItemKind::Rail
            && connected
            && alarm
            && ui
                .button(tr!("Home the rail"))
                .on_hover_text(tr!(
                    "Run the controller's homing cycle (it clears the alarm)."
                ))
                .clicked()
        {
            actions.push(Action::Rail(RailCommand::Home));
        }
        match item.kind {
            ItemKind::Equator => {
                if !self.track.slices().is_empty()
                    && ui
                        .button(tr!("Forget the slices"))
                        .on_hover_text(tr!("Start the ball's track again (after moving the ball): one slice is recorded each time the rail stands still."))
                        .clicked()
                {
                    asked.forget = true;
                }
                let (ItemState::Waiting, Some((RailState::Idle, Some(rail_mm))), Ok(plan)) =
                    (item.state, ctx.rig.rail, ctx.settings.plan())
                else {
                    return;
                };
                if !matches!(self.track.equator(radius_mm), Equator::EitherSide { .. }) {
                    return;
                }
                let target =
                    next_position_mm(rail_mm, plan_mid_mm(&plan), radius_mm, ctx.rig.limits);
                if ui
                    .add_enabled(connected, egui::Button::new(tr!("Move the rail to {target:.0} mm")))
                    .on_hover_text(tr!("Watch the ball from another rail position: how its slice grows or shrinks tells which side the equator is on (three positions settle it)."))
                    .clicked()
                {
                    actions.push(Action::Rail(RailCommand::MoveTo(target)));
                }
            }
            ItemKind::Prediction => {
                ui.horizontal(|ui| {
                    if let Some(p) = prediction {
                        let equator = match &p.result {
                            Ok((_, e)) => tr!(", equator at {e:.1} mm"),
                            Err(_) => String::new(),
                        };
                        ui.label(tr!(
                            "for the ball at {:.0} mm{equator}",
                            p.distance_mm
                        ))
                        .on_hover_text(tr!("The inputs the planner had, read off the live ball; while the equator's side is not settled, the worse of its two positions."));
                    }
                    let running = self.predict_job.is_running();
                    if running {
                        ui.spinner();
                    }
                    let inputs = planner_inputs(&self.track, radius_mm);
                    if ui
                        .add_enabled(
                            !running && inputs.is_some(),
                            egui::Button::new(tr!("Predict again")),
                        )
                        .on_hover_text(tr!("Predict the plan's cone with the ball as it is seen now."))
                        .clicked()
                    {
                        asked.predict = true;
                    }
                    let settled = inputs.and_then(|i| match i.equator {
                        Equator::Found { rail_mm, .. } => Some((i.distance_mm, rail_mm)),
                        _ => None,
                    });
                    if ui
                        .add_enabled(settled.is_some(), egui::Button::new(tr!("Use these in the planner")))
                        .on_hover_text(tr!("Put the ball's distance and its equator's rail position into the Capture panel's planner."))
                        .on_disabled_hover_text(tr!("The equator's side is not settled yet."))
                        .clicked()
                        && let Some((distance_mm, equator_mm)) = settled
                    {
                        actions.push(Action::SetPlannerInputs {
                            distance_mm,
                            equator_mm,
                        });
                        actions.push(Action::Say(
                            Level::Info,
                            tr!("the planner now has the ball at {distance_mm:.0} mm, its equator at {equator_mm:.1} mm"),
                        ));
                    }
                });
            }
            _ => {}
        }
    }

    /// Start capture (once the list is done, or anyway), then the run's progress.
    fn capture_step(
        &mut self,
        ui: &mut Ui,
        ctx: &PanelCtx<'_>,
        done: bool,
        actions: &mut Vec<Action>,
    ) {
        if let Some(run) = &ctx.rig.capture {
            super::capture::run_ui(ui, run, &mut self.prompt_input, actions);
            return;
        }
        let connected = ctx.rig.phase == RigPhase::Connected;
        let plan = ctx.settings.plan();
        match &plan {
            Ok(p) => {
                ui.label(tr!("The plan: {}", plan_summary(ctx, p)))
                    .on_hover_text(tr!("Change it in Capture."));
            }
            Err(e) => {
                ui.colored_label(ui.visuals().error_fg_color, e);
            }
        }
        ui.horizontal(|ui| {
            let ready = connected && plan.is_ok() && (done || self.start_anyway);
            if ui
                .add_enabled(ready, egui::Button::new(tr!("Start capture")))
                .on_hover_text(tr!("Capture the plan, saving every stop as it is captured; the ball is found and solved when it ends."))
                .clicked()
            {
                actions.push(Action::StartCapture);
            }
            if connected && !done {
                ui.checkbox(&mut self.start_anyway, tr!("start anyway"))
                    .on_hover_text(tr!("Capture although the list is not done (you know why it is not)."));
            }
            if !connected {
                ui.label(tr!("connect first"));
            }
        });
    }
}

/// The plan in a few words (the Capture panel's).
fn plan_summary(ctx: &PanelCtx<'_>, p: &CapturePlan) -> String {
    if p.sweep.is_some() {
        return ctx.settings.sweep.summary(ctx.rig.revolutions_per_s);
    }
    let n = p.stops_mm.len();
    let (a, b) = (
        p.stops_mm.first().copied().unwrap_or(0.0),
        p.stops_mm.last().copied().unwrap_or(0.0),
    );
    tr!(
        "{n} stops from {a:.1} to {b:.1} mm, {} revolution(s) each",
        p.revolutions_per_stop
    )
}

/// The review of the open session, once it is found, solved and diagnosed.
fn review_step(ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
    let Some(doc) = ctx.doc else {
        ui.label(tr!(
            "After the capture: the result, what the diagnostics say, and the exports."
        ));
        return;
    };
    if ctx.rig.phase == RigPhase::Capturing {
        ui.label(tr!("Capturing…"));
        return;
    }
    ui.label(tr!("Session: {}", doc.title()));
    if ctx.work.finding || ctx.work.solving {
        ui.horizontal(|ui| {
            ui.spinner();
            ui.label(tr!("finding the ball and solving…"));
        });
        return;
    }
    let a = ctx.analysis;
    let diagnostics_due =
        a.joint.is_some() && a.diagnostics.is_none() && a.diagnostics_error.is_none();
    if ctx.work.diagnosing || diagnostics_due {
        // The verdict waits for them (a joint solution always gets them; they may start a
        // frame or two late while a file is written): without them it is "not checked".
        ui.horizontal(|ui| {
            ui.spinner();
            ui.label(tr!("running the diagnostics…"));
        });
        return;
    }
    let included = doc.included.iter().filter(|i| **i).count();
    let r = review(
        ctx.analysis,
        ctx.analysis.diagnostics.as_ref(),
        (included, doc.included.len()),
        ctx.settings.noise_mm,
    );
    if let Some(e) = &ctx.analysis.diagnostics_error {
        ui.colored_label(
            ui.visuals().error_fg_color,
            tr!("the diagnostics failed: {e}"),
        );
    }
    review_ui(ui, &r, actions);
    if let (Some(path), Some(_)) = (&doc.path, ctx.analysis.best()) {
        let out = calibration_beside(path);
        if ui
            .button(tr!("Write the calibration beside the session"))
            .on_hover_text(tr!("Write the calibration JSON to {}", out.display()))
            .clicked()
        {
            actions.push(Action::File(FileAction::ExportCalibration, out));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::rail::TravelLimits;
    use std::path::Path;

    #[test]
    fn the_calibration_goes_beside_the_session() {
        assert_eq!(
            calibration_beside(Path::new("/d/capture-1.session.json")),
            Path::new("/d/capture-1.calibration.json")
        );
        assert_eq!(
            calibration_beside(Path::new("/d/x.json")),
            Path::new("/d/x.calibration.json")
        );
    }

    #[test]
    fn while_the_side_is_open_the_worse_of_the_two_equators_is_predicted() {
        let stops = planner::Plan {
            first_rail_mm: 0.0,
            last_rail_mm: 170.0,
            stops: 35,
            revolutions_per_stop: 1,
        };
        let spec = |e: f64| {
            let mut s = planner::PlanSpec::new(114.0, 600.0, -200.0, 400.0);
            s.equator_rail_mm = Some(e);
            (s, e)
        };
        // The plan spans the ball around 85 mm; around −85 mm only its first stops cut it.
        let (inside, _) = worst_prediction(&[spec(85.0)], &stops).unwrap();
        let (worse, e) = worst_prediction(&[spec(85.0), spec(-85.0)], &stops).unwrap();
        assert_eq!(e, -85.0);
        assert!(
            worse.direction_sigma_deg > inside.direction_sigma_deg,
            "{} > {}?",
            worse.direction_sigma_deg,
            inside.direction_sigma_deg
        );
        assert!(worse.stops_seeing_ball < inside.stops_seeing_ball);
        assert!(worst_prediction(&[], &stops).is_err());
    }

    #[test]
    fn the_next_position_heads_for_the_plan_and_stays_inside_the_travel() {
        let l = TravelLimits::new(0.0, 200.0).ok();
        assert_eq!(next_position_mm(0.0, 85.0, 100.0, l), 25.0);
        assert_eq!(next_position_mm(150.0, 85.0, 100.0, l), 125.0);
        // At the end of the travel it goes back.
        assert_eq!(next_position_mm(190.0, 250.0, 100.0, l), 165.0);
    }
}
