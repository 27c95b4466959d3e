//! The Capture panel: the plan (stops, or a continuous sweep), jogging and go-to, the
//! run's controls (Start, Pause, Resume, Cancel, Stop now), progress with ETA, the
//! operator prompt of a manual rail, and the offer to resume an unfinished capture.

use crate::i18n::tr;
use egui::Ui;

use super::app::{Level, Workbench};
use super::rig_state::RigState;
use super::settings::{ASSUMED_REVOLUTIONS_PER_S, CaptureMode};
use super::widgets;
use crate::device::rail_driver::RailCommand;
use crate::device::sequencer::SequencerCommand;

impl Workbench {
    pub(super) fn capture_panel(&mut self, ui: &mut Ui) {
        self.resume_banner(ui);
        let capturing = matches!(self.rig, RigState::Capturing(_));
        ui.heading(tr!("Plan"));
        ui.add_enabled_ui(!capturing, |ui| self.plan_editor(ui));
        ui.add_space(8.0);
        ui.heading(tr!("Predicted uncertainty"));
        self.planner_section(ui);
        ui.add_space(8.0);
        ui.heading(tr!("Rail"));
        self.jog(ui);
        ui.add_space(8.0);
        ui.heading(tr!("Run"));
        self.run_controls(ui);
    }

    fn resume_banner(&mut self, ui: &mut Ui) {
        let Some(path) = self.resume_offer.clone() else {
            return;
        };
        let Some(u) = self.settings.unfinished_capture.clone() else {
            self.resume_offer = None;
            return;
        };
        let have = self
            .doc
            .as_ref()
            .filter(|d| d.path.as_deref() == Some(path.as_path()))
            .map(|d| d.session.stops.len());
        let (text, tip) = match &u.sweep {
            Some(sweep) => (
                tr!(
                    "An unfinished sweep: {}{} (plan: {}). Connect the same rig and resume to sweep the passes not yet done into the same file.",
                    path.display(),
                    have.map_or_else(String::new, |n| tr!(" holds {n} revolutions")),
                    sweep.summary(self.revolutions_per_s())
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
                        matches!(self.rig, RigState::Connected(..)),
                        egui::Button::new(tr!("Resume capture")),
                    )
                    .on_hover_text(tip)
                    .clicked()
                {
                    self.resume_capture();
                }
                if ui.button(tr!("Dismiss")).clicked() {
                    self.resume_offer = None;
                    self.settings.unfinished_capture = None;
                    self.save_settings();
                }
            });
        });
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

    fn plan_editor(&mut self, ui: &mut Ui) {
        ui.horizontal(|ui| {
            let mode = &mut self.settings.capture_mode;
            ui.selectable_value(mode, CaptureMode::Stops, tr!("Stop and go"))
                .on_hover_text(tr!("Stop and go: move, settle and record at every stop (the paper's way)."));
            ui.selectable_value(mode, CaptureMode::Sweep, tr!("Sweep"))
                .on_hover_text(tr!("Continuous: the rail sweeps there and back while the lidar spins; every revolution is recorded with its returns' times and the rail's track, and the solve estimates the lidar–rail time offset too."));
        });
        match self.settings.capture_mode {
            CaptureMode::Stops => self.stops_editor(ui),
            CaptureMode::Sweep => self.sweep_editor(ui),
        }
        ui.label(tr!("Every {} is saved as it is captured, into {}",
            match self.settings.capture_mode {
                CaptureMode::Stops => tr!("stop"),
                CaptureMode::Sweep => tr!("revolution"),
            },
            self.settings.capture_dir.display()
        ))
        .on_hover_text(tr!("A crash or an unplugged device never loses what was captured; resume continues the same file."));
    }

    fn sweep_editor(&mut self, ui: &mut Ui) {
        let rate = self.revolutions_per_s();
        let s = &mut self.settings;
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
        match self.settings.plan() {
            Ok(p) => {
                ui.label(self.settings.sweep.summary(rate)).on_hover_text(tr!("Rig time at the feeds plus the dwells (ramps and the move to the start not counted); revolutions at {rate:.1} rev/s{}.",
                    if self.live.health.is_some() { tr!(", as measured") } else { tr!(", assumed") }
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

    /// The lidar's revolutions per rig second: measured when connected (the health's
    /// rate is per wall second), else [`ASSUMED_REVOLUTIONS_PER_S`].
    pub(super) fn revolutions_per_s(&self) -> f64 {
        let speed = match &self.rig {
            RigState::Connected(_, meta) => meta.clock.speed(),
            RigState::Capturing(run) => run.meta.clock.speed(),
            _ => return ASSUMED_REVOLUTIONS_PER_S,
        };
        self.live
            .health
            .map(|h| h.revolutions_per_s / speed)
            .filter(|r| r.is_finite() && *r > 0.0)
            .unwrap_or(ASSUMED_REVOLUTIONS_PER_S)
    }

    fn stops_editor(&mut self, ui: &mut Ui) {
        let s = &mut self.settings;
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
        match self.settings.plan() {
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

    fn jog(&mut self, ui: &mut Ui) {
        let connected = matches!(self.rig, RigState::Connected(..));
        let pos = self.rail_line().and_then(|(_, p)| p);
        ui.add_enabled_ui(connected, |ui| {
            ui.horizontal(|ui| {
                widgets::number(
                    ui,
                    tr!("jog step"),
                    &mut self.settings.jog_step_mm,
                    " mm",
                    0.5,
                    tr!("How far one jog button moves the rail."),
                );
                let step = self.settings.jog_step_mm.abs();
                for (label, sign) in [(tr!("jog −"), -1.0), (tr!("jog +"), 1.0)] {
                    if ui
                        .button(label)
                        .on_hover_text(tr!("Move the rail by one jog step."))
                        .clicked()
                    {
                        match pos {
                            Some(p) => self.rail_command(RailCommand::MoveTo(p + sign * step)),
                            None => self
                                .say(Level::Warning, tr!("the rail's position is not known yet")),
                        }
                    }
                }
                if ui
                    .button(tr!("Home"))
                    .on_hover_text(tr!("Run the controller's homing cycle."))
                    .clicked()
                {
                    self.rail_command(RailCommand::Home);
                }
                if ui
                    .button(tr!("Stop"))
                    .on_hover_text(tr!("Stop the rail now (feed hold)."))
                    .clicked()
                {
                    self.rail_command(RailCommand::StopNow);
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
                    self.rail_command(RailCommand::MoveTo(target));
                }
                if let Some(p) = pos {
                    ui.label(tr!("rail at {p:.3} mm"));
                }
            });
        });
    }

    fn run_controls(&mut self, ui: &mut Ui) {
        let connected = matches!(self.rig, RigState::Connected(..));
        let mut command: Option<SequencerCommand> = None;
        let mut confirm: Option<Option<f64>> = None;
        let mut start = false;
        match &mut self.rig {
            RigState::Capturing(run) => {
                let (resume_tip, pause_tip, cancel_tip) = if run.continuous {
                    (
                        tr!("Continue with the next pass."),
                        tr!(
                            "Pause at the end of the current pass (nothing is recorded while paused)."
                        ),
                        tr!(
                            "End the run now; the revolutions captured stay on disk, and resuming sweeps the interrupted pass again. (Ctrl+Enter)"
                        ),
                    )
                } else {
                    (
                        tr!("Continue with the next stop."),
                        tr!("Pause before the next move."),
                        tr!(
                            "End the run after the current move; captured stops stay on disk. (Ctrl+Enter)"
                        ),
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
                    let phase = if run.paused
                        && run.continuous
                        && p.phase != crate::device::sequencer::Phase::Paused
                    {
                        tr!("pausing at the end of the pass")
                    } else {
                        super::words::phase(p.phase)
                    };
                    let eta = p.eta_s.map_or_else(
                        || tr!("ETA after the first {}", run.unit()),
                        |s| tr!("ETA {}", widgets::duration(s / run.meta.clock.speed())),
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
                            widgets::text(ui, tr!("actual position (mm, empty = at target)"), &mut run.prompt_input, 80.0, tr!("Type where the carriage really is if it is not exactly at the target."));
                            if ui.button(tr!("Confirm position")).clicked() {
                                let typed = run.prompt_input.trim();
                                confirm = Some(if typed.is_empty() { None } else { typed.parse::<f64>().ok() });
                                run.prompt_input.clear();
                            }
                        });
                    });
                }
            }
            _ => {
                ui.horizontal(|ui| {
                    if ui
                        .add_enabled(connected, egui::Button::new(tr!("Start capture")))
                        .on_hover_text(match self.settings.capture_mode {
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
        if let Some(c) = command {
            self.capture_command(c);
        }
        if let Some(c) = confirm {
            self.capture_command(SequencerCommand::ConfirmRail(c));
        }
        if start {
            self.start_capture();
        }
    }
}

/// The settle time (`settle_tip` says when it is waited) and the sphere radius, shared by
/// both plan editors.
fn settle_and_radius_ui(ui: &mut Ui, s: &mut super::settings::Settings, settle_tip: &str) {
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
