//! The Capture panel: the plan (stops, or a continuous sweep), jogging and go-to, the
//! run's controls (Start, Pause, Resume, Cancel, Stop now), progress with ETA, the
//! operator prompt of a manual rail, and the offer to resume an unfinished capture.

use crate::i18n::tr;
use egui::Ui;

use super::panel::{Action, Panel, PanelCtx, PanelId, RigPhase};
use super::planning::Planner;
use super::rig_state::CaptureStatus;
use super::settings::{CaptureMode, Settings};
use super::status::Level;
use super::widgets;
use crate::device::rail_driver::RailCommand;
use crate::device::sequencer::SequencerCommand;

/// The Capture panel: the go-to target, the operator's typed position, and the planner.
#[derive(Default)]
pub struct CapturePanel {
    /// The go-to target, mm.
    pub goto_mm: f64,
    /// The operator's typed position for a manual rail (empty: at the target).
    pub prompt_input: String,
    /// The predicted uncertainty of the plan.
    pub planner: Planner,
}

impl CapturePanel {
    /// The panel's id.
    pub const ID: PanelId = PanelId("capture");
}

impl Panel for CapturePanel {
    fn id(&self) -> PanelId {
        Self::ID
    }

    fn title(&self) -> &'static str {
        tr!("Capture")
    }

    fn poll(&mut self, _ctx: &PanelCtx<'_>, _actions: &mut Vec<Action>) {
        self.planner.poll();
    }

    fn busy(&self) -> bool {
        self.planner.is_running()
    }

    /// The settings are edited as a copy, handed back before the commands of the frame
    /// (which may read them).
    fn ui(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        let mut s = ctx.settings.clone();
        let mut commands = Vec::new();
        resume_banner(ui, ctx, &mut commands);
        let capturing = ctx.rig.phase == RigPhase::Capturing;
        ui.heading(tr!("Plan"));
        ui.add_enabled_ui(!capturing, |ui| plan_editor(ui, ctx, &mut s));
        ui.add_space(8.0);
        ui.heading(tr!("Predicted uncertainty"));
        self.planner.ui(ui, ctx, &mut s, &mut commands);
        ui.add_space(8.0);
        ui.heading(tr!("Rail"));
        self.jog(ui, ctx, &mut s, &mut commands);
        ui.add_space(8.0);
        ui.heading(tr!("Run"));
        self.run_controls(ui, ctx, &mut commands);
        if s != *ctx.settings {
            actions.push(Action::SetSettings(Box::new(s)));
        }
        actions.extend(commands);
    }
}

/// The offer to resume an unfinished capture.
fn resume_banner(ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
    let Some(path) = ctx.resume_offer else {
        return;
    };
    let Some(u) = ctx.settings.unfinished_capture.as_ref() else {
        return;
    };
    let have = ctx
        .doc
        .filter(|d| d.path.as_deref() == Some(path))
        .map(|d| d.session.stops.len());
    let (text, tip) = match &u.sweep {
        Some(sweep) => (
            tr!(
                "An unfinished sweep: {}{} (plan: {}). Connect the same rig and resume to sweep the passes not yet done into the same file.",
                path.display(),
                have.map_or_else(String::new, |n| tr!(" holds {n} revolutions")),
                sweep.summary(ctx.rig.revolutions_per_s)
            ),
            tr!(
                "Sweep the plan's remaining passes into the same file (the passes already done are counted from its rail track; an interrupted pass is swept again)."
            ),
        ),
        None => (
            tr!(
                "An unfinished capture: {}{} of {} stops. Connect the same rig and resume to capture the rest into the same file.",
                path.display(),
                have.map_or_else(String::new, |n| tr!(" holds {n}")),
                u.stops_mm.len()
            ),
            tr!(
                "Capture the plan's missing stops into the same file (stops already there are skipped)."
            ),
        ),
    };
    egui::Frame::group(ui.style()).show(ui, |ui| {
        ui.label(text);
        ui.horizontal(|ui| {
            if ui
                .add_enabled(
                    ctx.rig.phase == RigPhase::Connected,
                    egui::Button::new(tr!("Resume capture")),
                )
                .on_hover_text(tip)
                .clicked()
            {
                actions.push(Action::ResumeCapture);
            }
            if ui.button(tr!("Dismiss")).clicked() {
                actions.push(Action::DismissResume);
            }
        });
    });
}

/// The plan: stop and go or a sweep, and its figures.
fn plan_editor(ui: &mut Ui, ctx: &PanelCtx<'_>, s: &mut Settings) {
    ui.horizontal(|ui| {
            let mode = &mut s.capture_mode;
            ui.selectable_value(mode, CaptureMode::Stops, tr!("Stop and go"))
                .on_hover_text(tr!("Stop and go: move, settle and record at every stop (the paper's way)."));
            ui.selectable_value(mode, CaptureMode::Sweep, tr!("Sweep"))
                .on_hover_text(tr!("Continuous: the rail sweeps there and back while the lidar spins; every revolution is recorded with its returns' times and the rail's track, and the solve estimates the lidar–rail time offset too."));
        });
    match s.capture_mode {
        CaptureMode::Stops => stops_editor(ui, s),
        CaptureMode::Sweep => sweep_editor(ui, ctx, s),
    }
    ui.label(tr!("Every {} is saved as it is captured, into {}",
            match s.capture_mode {
                CaptureMode::Stops => tr!("stop"),
                CaptureMode::Sweep => tr!("revolution"),
            },
            s.capture_dir.display()
        ))
        .on_hover_text(tr!("A crash or an unplugged device never loses what was captured; resume continues the same file."));
}

/// A sweep's span, passes, dwell and feeds.
fn sweep_editor(ui: &mut Ui, ctx: &PanelCtx<'_>, s: &mut Settings) {
    let rate = ctx.rig.revolutions_per_s;
    let w = &mut s.sweep;
    ui.horizontal(|ui| {
            widgets::number(ui, tr!("sweep from"), &mut w.from_mm, " mm", 1.0, tr!("Where the first pass starts (the second comes back here)."));
            widgets::number(ui, tr!("sweep to"), &mut w.to_mm, " mm", 1.0, tr!("Where the first pass ends."));
            widgets::count(ui, tr!("passes"), &mut w.passes, 1..=10_000, tr!("Traversals of the span, there and back in turn: two or more let the solve tell the time offset from a shift of the rail."));
            widgets::number(ui, tr!("dwell"), &mut w.dwell_s, " s", 0.05, tr!("Recorded standing still before the first pass and after the last."));
        });
    ui.horizontal(|ui| {
            widgets::number(ui, tr!("feed"), &mut w.feed_mm_per_min, " mm/min", 10.0, tr!("The rail's speed during the passes (every pass, or every first one when alternating)."));
            ui.checkbox(&mut w.alternate, tr!("alternate with"))
                .on_hover_text(tr!("Sweep every second pass at another feed: two speeds observe the time offset even better than reversing alone."));
            ui.add_enabled_ui(w.alternate, |ui| {
                widgets::number(ui, tr!("second feed"), &mut w.second_feed_mm_per_min, " mm/min", 10.0, tr!("The feed of every second pass."));
            });
        });
    ui.horizontal(|ui| {
        settle_and_radius_ui(ui, s, tr!("Wait after the move to the start of the sweep."));
    });
    match s.plan() {
        Ok(p) => {
            ui.label(s.sweep.summary(rate)).on_hover_text(tr!("Rig time at the feeds plus the dwells (ramps and the move to the start not counted); revolutions at {rate:.1} rev/s{}.",
                    if ctx.rig.lidar_health.is_some() { tr!(", as measured") } else { tr!(", assumed") }
                ));
            if let Some(note) = p.sweep.as_ref().and_then(|s| s.offset_note()) {
                ui.colored_label(ui.visuals().warn_fg_color, note);
            }
        }
        Err(e) => {
            ui.colored_label(ui.visuals().error_fg_color, e);
        }
    }
}

/// The stops' span, count or step, revolutions and settle.
fn stops_editor(ui: &mut Ui, s: &mut Settings) {
    ui.horizontal(|ui| {
        widgets::number(
            ui,
            tr!("from"),
            &mut s.plan_start_mm,
            " mm",
            1.0,
            tr!("The first stop's rail position."),
        );
        widgets::number(
            ui,
            tr!("to"),
            &mut s.plan_end_mm,
            " mm",
            1.0,
            tr!("The last stop's rail position."),
        );
        ui.checkbox(&mut s.plan_by_count, tr!("by count"))
            .on_hover_text(tr!(
                "Give the number of stops instead of the step between them."
            ));
        if s.plan_by_count {
            widgets::count(
                ui,
                tr!("stops"),
                &mut s.plan_count,
                2..=10_000,
                tr!("Stops, evenly spaced from start to end."),
            );
        } else {
            widgets::number(
                ui,
                tr!("step"),
                &mut s.plan_step_mm,
                " mm",
                0.5,
                tr!("Distance between stops."),
            );
        }
    });
    ui.horizontal(|ui| {
        widgets::count(
            ui,
            tr!("revolutions per stop"),
            &mut s.plan_revolutions,
            1..=1000,
            tr!("Complete revolutions recorded at each stop (more lowers the noise)."),
        );
        settle_and_radius_ui(
            ui,
            s,
            tr!("Wait after each move before the settle guard checks the scans are steady."),
        );
    });
    match s.plan() {
        Ok(p) => {
            let n = p.stops_mm.len();
            let (a, b) = (
                p.stops_mm.first().copied().unwrap_or(0.0),
                p.stops_mm.last().copied().unwrap_or(0.0),
            );
            ui.label(tr!(
                "{n} stops from {a:.1} to {b:.1} mm, {} revolution(s) each",
                p.revolutions_per_stop
            ));
        }
        Err(e) => {
            ui.colored_label(ui.visuals().error_fg_color, e);
        }
    }
}

impl CapturePanel {
    fn jog(
        &mut self,
        ui: &mut Ui,
        ctx: &PanelCtx<'_>,
        s: &mut Settings,
        actions: &mut Vec<Action>,
    ) {
        let connected = ctx.rig.phase == RigPhase::Connected;
        let pos = ctx.rig.rail.and_then(|(_, p)| p);
        ui.add_enabled_ui(connected, |ui| {
            ui.horizontal(|ui| {
                widgets::number(
                    ui,
                    tr!("jog step"),
                    &mut s.jog_step_mm,
                    " mm",
                    0.5,
                    tr!("How far one jog button moves the rail."),
                );
                let step = s.jog_step_mm.abs();
                for (label, sign) in [(tr!("jog −"), -1.0), (tr!("jog +"), 1.0)] {
                    if ui
                        .button(label)
                        .on_hover_text(tr!("Move the rail by one jog step."))
                        .clicked()
                    {
                        actions.push(match pos {
                            Some(p) => Action::Rail(RailCommand::MoveTo(p + sign * step)),
                            None => Action::Say(
                                Level::Warning,
                                tr!("the rail's position is not known yet").into(),
                            ),
                        });
                    }
                }
                if ui
                    .button(tr!("Home"))
                    .on_hover_text(tr!("Run the controller's homing cycle."))
                    .clicked()
                {
                    actions.push(Action::Rail(RailCommand::Home));
                }
                if ui
                    .button(tr!("Stop"))
                    .on_hover_text(tr!("Stop the rail now (feed hold)."))
                    .clicked()
                {
                    actions.push(Action::Rail(RailCommand::StopNow));
                }
            });
            ui.horizontal(|ui| {
                let mut target = self.goto_mm;
                widgets::number(
                    ui,
                    tr!("go to"),
                    &mut target,
                    " mm",
                    1.0,
                    tr!("A rail position to move to."),
                );
                self.goto_mm = target;
                if ui.button(tr!("Go")).clicked() {
                    actions.push(Action::Rail(RailCommand::MoveTo(target)));
                }
                if let Some(p) = pos {
                    ui.label(tr!("rail at {p:.3} mm"));
                }
            });
        });
    }

    fn run_controls(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        let connected = ctx.rig.phase == RigPhase::Connected;
        let mut start = false;
        match &ctx.rig.capture {
            Some(run) => run_ui(ui, run, &mut self.prompt_input, actions),
            None => {
                ui.horizontal(|ui| {
                    if ui
                        .add_enabled(connected, egui::Button::new(tr!("Start capture")))
                        .on_hover_text(match ctx.settings.capture_mode {
                            CaptureMode::Stops => tr!("Move, settle, capture and save every stop of the plan. (Ctrl+Enter)"),
                            CaptureMode::Sweep => tr!("Move to the start, then sweep the passes, saving every revolution with the rail's track. (Ctrl+Enter)"),
                        })
                        .clicked()
                    {
                        start = true;
                    }
                    if !connected {
                        ui.label(tr!("connect the lidar and the rail first (Connect)"));
                    }
                });
            }
        }
        if start {
            actions.push(Action::StartCapture);
        }
    }
}

/// A capture in progress: pause, resume, cancel and stop now, the progress with its ETA,
/// and a manual rail's prompt to move the carriage and confirm (`prompt_input` holds the
/// position typed). Shared by the Capture panel and the Guide.
pub fn run_ui(
    ui: &mut Ui,
    run: &CaptureStatus,
    prompt_input: &mut String,
    actions: &mut Vec<Action>,
) {
    let mut command: Option<SequencerCommand> = None;
    let mut confirm: Option<Option<f64>> = None;
    let (resume_tip, pause_tip, cancel_tip) = if run.continuous {
        (
            tr!("Continue with the next pass."),
            tr!("Pause at the end of the current pass (nothing is recorded while paused)."),
            tr!(
                "End the run now; the revolutions captured stay on disk, and resuming sweeps the interrupted pass again. (Ctrl+Enter)"
            ),
        )
    } else {
        (
            tr!("Continue with the next stop."),
            tr!("Pause before the next move."),
            tr!("End the run after the current move; captured stops stay on disk. (Ctrl+Enter)"),
        )
    };
    ui.horizontal(|ui| {
        if run.paused {
            if ui.button(tr!("Resume")).on_hover_text(resume_tip).clicked() {
                command = Some(SequencerCommand::Resume);
            }
        } else if ui.button(tr!("Pause")).on_hover_text(pause_tip).clicked() {
            command = Some(SequencerCommand::Pause);
        }
        if ui.button(tr!("Cancel")).on_hover_text(cancel_tip).clicked() {
            command = Some(SequencerCommand::Cancel);
        }
        if ui
            .button(tr!("Stop now"))
            .on_hover_text(tr!("Feed-hold the rail at once, then end the run."))
            .clicked()
        {
            command = Some(SequencerCommand::StopNow);
        }
    });
    if let Some(p) = run.progress {
        let frac = if p.total > 0 {
            p.done as f32 / p.total as f32
        } else {
            0.0
        };
        let phase =
            if run.paused && run.continuous && p.phase != crate::device::sequencer::Phase::Paused {
                tr!("pausing at the end of the pass")
            } else {
                super::words::phase(p.phase)
            };
        let eta = p.eta_s.map_or_else(
            || tr!("ETA after the first {}", run.unit()),
            |s| tr!("ETA {}", widgets::duration(s / run.clock_speed)),
        );
        let current = p.current.map_or(p.done, |c| c + 1).min(p.total);
        let revolutions = if run.continuous {
            tr!(" · {} revolutions captured", run.stops_in_file)
        } else {
            String::new()
        };
        ui.add(egui::ProgressBar::new(frac).text(tr!(
            "{} {current} of {}{revolutions} · {phase} · {eta}",
            run.unit(),
            p.total
        )));
    }
    ui.label(tr!(
        "saving every {} to {}",
        if run.continuous {
            tr!("revolution")
        } else {
            tr!("stop")
        },
        run.out.display()
    ));
    if let Some(target) = run.prompt_mm {
        egui::Frame::group(ui.style()).show(ui, |ui| {
            ui.label(tr!("Move the carriage to {target:.2} mm, then confirm."));
            ui.horizontal(|ui| {
                widgets::text(
                    ui,
                    tr!("actual position (mm, empty = at target)"),
                    prompt_input,
                    80.0,
                    tr!("Type where the carriage really is if it is not exactly at the target."),
                );
                if ui.button(tr!("Confirm position")).clicked() {
                    let typed = prompt_input.trim();
                    confirm = Some(if typed.is_empty() {
                        None
                    } else {
                        typed.parse::<f64>().ok()
                    });
                    prompt_input.clear();
                }
            });
        });
    }
    if let Some(c) = command {
        actions.push(Action::Capture(c));
    }
    if let Some(c) = confirm {
        actions.push(Action::Capture(SequencerCommand::ConfirmRail(c)));
    }
}

/// The settle time (`settle_tip` says when it is waited) and the sphere radius, shared by
/// both plan editors.
fn settle_and_radius_ui(ui: &mut Ui, s: &mut Settings, settle_tip: &str) {
    widgets::number(
        ui,
        tr!("settle"),
        &mut s.plan_settle_s,
        " s",
        0.05,
        settle_tip,
    );
    widgets::number(
        ui,
        tr!("sphere radius"),
        &mut s.sphere_radius_mm,
        " mm",
        0.1,
        tr!("The calibration ball's radius, written to the session."),
    );
}
