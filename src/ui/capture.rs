//! The Capture panel: the plan, jogging and go-to, the run's controls (Start, Pause,
//! Resume, Cancel, Stop now), progress with ETA, the operator prompt of a manual rail, and
//! the offer to resume an unfinished capture.

use egui::Ui;

use super::app::{Level, Workbench};
use super::rig_state::RigState;
use super::widgets;
use crate::device::rail_driver::RailCommand;
use crate::device::sequencer::SequencerCommand;

impl Workbench {
    pub(super) fn capture_panel(&mut self, ui: &mut Ui) {
        self.resume_banner(ui);
        let capturing = matches!(self.rig, RigState::Capturing(_));
        ui.heading("Plan");
        ui.add_enabled_ui(!capturing, |ui| self.plan_editor(ui));
        ui.add_space(8.0);
        ui.heading("Predicted uncertainty");
        self.planner_section(ui);
        ui.add_space(8.0);
        ui.heading("Rail");
        self.jog(ui);
        ui.add_space(8.0);
        ui.heading("Run");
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
        egui::Frame::group(ui.style()).show(ui, |ui| {
            ui.label(format!(
                "An unfinished capture: {}{} of {} stops. Connect the same rig and resume to capture the rest into the same file.",
                path.display(),
                have.map_or_else(String::new, |n| format!(" holds {n}")),
                u.stops_mm.len()
            ));
            ui.horizontal(|ui| {
                if ui
                    .add_enabled(matches!(self.rig, RigState::Connected(..)), egui::Button::new("Resume capture"))
                    .on_hover_text("Capture the plan's missing stops into the same file (stops already there are skipped).")
                    .clicked()
                {
                    self.resume_capture();
                }
                if ui.button("Dismiss").clicked() {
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
        let (Some(first), Some(last)) = (u.stops_mm.first(), u.stops_mm.last()) else {
            return;
        };
        self.settings.plan_by_count = true;
        self.settings.plan_count = u.stops_mm.len();
        self.settings.plan_start_mm = *first;
        self.settings.plan_end_mm = *last;
        self.settings.plan_revolutions = u.revolutions;
        if self.settings.plan().map(|p| p.stops_mm) != Ok(u.stops_mm.clone()) {
            self.say(Level::Warning, "the unfinished plan is not evenly spaced; resuming with the same start, end and count");
        }
        self.start_capture_into(u.path);
    }

    fn plan_editor(&mut self, ui: &mut Ui) {
        let s = &mut self.settings;
        ui.horizontal(|ui| {
            widgets::number(
                ui,
                "from",
                &mut s.plan_start_mm,
                " mm",
                1.0,
                "The first stop's rail position.",
            );
            widgets::number(
                ui,
                "to",
                &mut s.plan_end_mm,
                " mm",
                1.0,
                "The last stop's rail position.",
            );
            ui.checkbox(&mut s.plan_by_count, "by count")
                .on_hover_text("Give the number of stops instead of the step between them.");
            if s.plan_by_count {
                widgets::count(
                    ui,
                    "stops",
                    &mut s.plan_count,
                    2..=10_000,
                    "Stops, evenly spaced from start to end.",
                );
            } else {
                widgets::number(
                    ui,
                    "step",
                    &mut s.plan_step_mm,
                    " mm",
                    0.5,
                    "Distance between stops.",
                );
            }
        });
        ui.horizontal(|ui| {
            widgets::count(
                ui,
                "revolutions per stop",
                &mut s.plan_revolutions,
                1..=1000,
                "Complete revolutions recorded at each stop (more lowers the noise).",
            );
            widgets::number(
                ui,
                "settle",
                &mut s.plan_settle_s,
                " s",
                0.05,
                "Wait after each move before the settle guard checks the scans are steady.",
            );
            widgets::number(
                ui,
                "sphere radius",
                &mut s.sphere_radius_mm,
                " mm",
                0.1,
                "The calibration ball's radius, written to the session.",
            );
        });
        match self.settings.plan() {
            Ok(p) => {
                let n = p.stops_mm.len();
                let (a, b) = (
                    p.stops_mm.first().copied().unwrap_or(0.0),
                    p.stops_mm.last().copied().unwrap_or(0.0),
                );
                ui.label(format!(
                    "{n} stops from {a:.1} to {b:.1} mm, {} revolution(s) each",
                    p.revolutions_per_stop
                ));
            }
            Err(e) => {
                ui.colored_label(ui.visuals().error_fg_color, e);
            }
        }
        ui.label(format!(
            "Every stop is saved as it is captured, into {}",
            self.settings.capture_dir.display()
        ))
        .on_hover_text("A crash or an unplugged device never loses a captured stop; resume continues the same file.");
    }

    fn jog(&mut self, ui: &mut Ui) {
        let connected = matches!(self.rig, RigState::Connected(..));
        let pos = self.rail_line().and_then(|(_, p)| p);
        ui.add_enabled_ui(connected, |ui| {
            ui.horizontal(|ui| {
                widgets::number(
                    ui,
                    "jog step",
                    &mut self.settings.jog_step_mm,
                    " mm",
                    0.5,
                    "How far one jog button moves the rail.",
                );
                let step = self.settings.jog_step_mm.abs();
                for (label, sign) in [("jog −", -1.0), ("jog +", 1.0)] {
                    if ui
                        .button(label)
                        .on_hover_text("Move the rail by one jog step.")
                        .clicked()
                    {
                        match pos {
                            Some(p) => self.rail_command(RailCommand::MoveTo(p + sign * step)),
                            None => {
                                self.say(Level::Warning, "the rail's position is not known yet")
                            }
                        }
                    }
                }
                if ui
                    .button("Home")
                    .on_hover_text("Run the controller's homing cycle.")
                    .clicked()
                {
                    self.rail_command(RailCommand::Home);
                }
                if ui
                    .button("Stop")
                    .on_hover_text("Stop the rail now (feed hold).")
                    .clicked()
                {
                    self.rail_command(RailCommand::StopNow);
                }
            });
            ui.horizontal(|ui| {
                let mut target = self.goto_mm;
                widgets::number(
                    ui,
                    "go to",
                    &mut target,
                    " mm",
                    1.0,
                    "A rail position to move to.",
                );
                self.goto_mm = target;
                if ui.button("Go").clicked() {
                    self.rail_command(RailCommand::MoveTo(target));
                }
                if let Some(p) = pos {
                    ui.label(format!("rail at {p:.3} mm"));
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
                ui.horizontal(|ui| {
                    if run.paused {
                        if ui.button("Resume").on_hover_text("Continue with the next stop.").clicked() {
                            command = Some(SequencerCommand::Resume);
                        }
                    } else if ui.button("Pause").on_hover_text("Pause before the next move.").clicked() {
                        command = Some(SequencerCommand::Pause);
                    }
                    if ui.button("Cancel").on_hover_text("End the run after the current move; captured stops stay on disk. (Ctrl+Enter)").clicked() {
                        command = Some(SequencerCommand::Cancel);
                    }
                    if ui.button("Stop now").on_hover_text("Feed-hold the rail at once, then end the run.").clicked() {
                        command = Some(SequencerCommand::StopNow);
                    }
                });
                if let Some(p) = run.progress {
                    let frac = if p.total > 0 {
                        p.done as f32 / p.total as f32
                    } else {
                        0.0
                    };
                    let phase = p.phase.as_str();
                    let eta = p.eta_s.map_or_else(
                        || "ETA after the first stop".into(),
                        |s| format!("ETA {}", widgets::duration(s / run.meta.clock.speed())),
                    );
                    let current = p.current.map_or(p.done, |c| c + 1).min(p.total);
                    ui.add(
                        egui::ProgressBar::new(frac)
                            .text(format!("stop {current} of {} · {phase} · {eta}", p.total)),
                    );
                }
                ui.label(format!("saving every stop to {}", run.out.display()));
                if let Some(target) = run.prompt_mm {
                    egui::Frame::group(ui.style()).show(ui, |ui| {
                        ui.label(format!("Move the carriage to {target:.2} mm, then confirm."));
                        ui.horizontal(|ui| {
                            widgets::text(ui, "actual position (mm, empty = at target)", &mut run.prompt_input, 80.0, "Type where the carriage really is if it is not exactly at the target.");
                            if ui.button("Confirm position").clicked() {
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
                        .add_enabled(connected, egui::Button::new("Start capture"))
                        .on_hover_text(
                            "Move, settle, capture and save every stop of the plan. (Ctrl+Enter)",
                        )
                        .clicked()
                    {
                        start = true;
                    }
                    if !connected {
                        ui.label("connect the lidar and the rail first (Connect)");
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
