//! The Files panel: open and save the session, export the calibration and the PLY cloud
//! (native dialogs, or a typed path where no desktop file dialog exists), recent files,
//! and the log of every action's outcome.

use std::path::PathBuf;

use egui::Ui;

use super::app::{DialogResult, Level, Workbench};
use super::widgets;

impl Workbench {
    pub(super) fn files_panel(&mut self, ui: &mut Ui) {
        ui.heading("Session");
        match &self.doc {
            Some(doc) => {
                let s = &doc.session;
                ui.label(format!(
                    "{}: {} stops, sphere radius {}, rail toward {}{}",
                    doc.title(),
                    s.stops.len(),
                    s.sphere_radius_mm
                        .map_or_else(|| "not given".into(), |r| format!("{r} mm")),
                    s.rail_toward.as_str(),
                    if doc.dirty { " (unsaved changes)" } else { "" }
                ));
            }
            None => {
                ui.label("No session open. Drop a session file onto the window, or open one.");
            }
        }
        ui.horizontal(|ui| {
            if ui
                .button("Open…")
                .on_hover_text("Open a session file (Ctrl+O).")
                .clicked()
            {
                self.ask_path(DialogResult::Open, false);
            }
            if ui
                .button("Save as…")
                .on_hover_text("Save the session (Ctrl+S saves to its own file).")
                .clicked()
            {
                self.ask_path(DialogResult::SaveSession, true);
            }
            if ui
                .button("Export calibration…")
                .on_hover_text("Write the calibration JSON of the current solution.")
                .clicked()
            {
                self.ask_path(DialogResult::ExportCalibration, true);
            }
            if ui
                .button("Export PLY…")
                .on_hover_text(
                    "Write every return, assembled with the solved v, as a binary PLY cloud.",
                )
                .clicked()
            {
                self.ask_path(DialogResult::ExportPly, true);
            }
            if ui
                .button("Write report…")
                .on_hover_text("One self-contained HTML file: setup, charts, results with uncertainty, stops, diagnostics and validation.")
                .clicked()
            {
                self.ask_path(DialogResult::Report, true);
            }
        });
        ui.add_space(6.0);
        ui.label("Or type a path (for machines without a desktop file dialog):");
        ui.horizontal(|ui| {
            widgets::text(
                ui,
                "path",
                &mut self.path_input,
                520.0,
                "A file path for the buttons below it.",
            );
        });
        ui.horizontal(|ui| {
            let path = PathBuf::from(self.path_input.trim());
            let has = !self.path_input.trim().is_empty();
            if ui.add_enabled(has, egui::Button::new("Open")).clicked() {
                self.open_path(&path);
            }
            if ui
                .add_enabled(has, egui::Button::new("Save session"))
                .clicked()
            {
                self.save_session_to(&path);
            }
            if ui
                .add_enabled(has, egui::Button::new("Export calibration"))
                .clicked()
            {
                self.export_calibration_to(&path);
            }
            if ui
                .add_enabled(has, egui::Button::new("Export PLY"))
                .clicked()
            {
                self.export_ply_to(&path);
            }
            if ui
                .add_enabled(has, egui::Button::new("Write report"))
                .clicked()
            {
                self.write_report_to(&path);
            }
        });
        ui.add_space(6.0);
        ui.heading("Recent files");
        let recent = self.settings.recent_files.clone();
        if recent.is_empty() {
            ui.label("none yet");
        }
        // Which files are still there is asked of the file thread every few seconds.
        if self
            .recent_exist
            .1
            .is_none_or(|t| t.elapsed() > std::time::Duration::from_secs(3))
        {
            self.check_recent_files();
        }
        for p in recent {
            let exists = self.recent_exists(&p);
            if ui
                .add_enabled(exists, egui::Button::new(p.display().to_string()))
                .on_disabled_hover_text("the file is no longer there")
                .clicked()
            {
                self.open_path(&p);
            }
        }
        ui.add_space(6.0);
        ui.heading("Log");
        egui::ScrollArea::vertical()
            .id_salt("log")
            .stick_to_bottom(true)
            .show(ui, |ui| {
                for e in &self.status {
                    let color = match e.level {
                        Level::Info => ui.visuals().text_color(),
                        Level::Warning => ui.visuals().warn_fg_color,
                        Level::Error => ui.visuals().error_fg_color,
                    };
                    ui.colored_label(color, &e.text);
                }
            });
    }
}

impl Workbench {
    /// Writes the calibration report (one self-contained HTML file) of the open session
    /// and its best solution, with the diagnostics and the validation when they exist.
    pub fn write_report_to(&mut self, path: &std::path::Path) {
        use crate::report::{self, NominalCheck, NominalKind, ReportInput, ValidationInput};
        let (Some(doc), Some(run)) = (self.doc.as_ref(), self.analysis.best()) else {
            self.say(
                Level::Warning,
                "nothing to report: open a session and solve first",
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
            (Some(_), Some(p)) => Some(("paper", p)),
            _ => None,
        };
        if let Some((name, r)) = other {
            curves.push((name, &r.curve));
        }
        let mut nominal = Vec::new();
        for (&(a, b), n) in &self.validate.nominal {
            if let Some(deg) = n.angle_deg {
                nominal.push(NominalCheck {
                    a,
                    b,
                    kind: NominalKind::AngleDeg,
                    nominal: deg,
                    tolerance: self.validate.tolerance_deg,
                });
            }
            if n.distance_mm > 0.0 {
                nominal.push(NominalCheck {
                    a,
                    b,
                    kind: NominalKind::DistanceMm,
                    nominal: n.distance_mm,
                    tolerance: self.validate.tolerance_mm,
                });
            }
        }
        let validation_source = self
            .validate
            .session
            .as_ref()
            .map_or_else(String::new, |(p, _)| p.display().to_string());
        let validation = self.validate.result.as_ref().map(|(m, _)| ValidationInput {
            source: &validation_source,
            measurement: m,
            nominal,
        });
        let title = doc.title();
        let notes: Vec<String> =
            super::document::support_warnings(run, detection, self.settings.noise_mm);
        let input = ReportInput {
            session_source: &title,
            session: &doc.session,
            calibration_source: "solved in the workbench",
            calibration: &calibration,
            radius_sigma_mm: run.solution.radius_sigma_mm,
            detection,
            stop_residuals: &residuals,
            included: &doc.included,
            iterations: &curves,
            diagnostics: self.planning.diagnostics.as_ref(),
            validation,
            notes,
            software_version: env!("CARGO_PKG_VERSION"),
            generated_at: report::utc_now(),
        };
        let html = report::render_html(&input);
        let path = path.to_path_buf();
        self.file_job(move || {
            super::app::FileDone::Wrote(match report::write_report(&path, &html) {
                Ok(()) => Ok(format!("report written to {}", path.display())),
                Err(e) => Err(format!("report not written: {e}")),
            })
        });
    }
}
