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
        });
        ui.add_space(6.0);
        ui.label("Or type a path (for machines without a desktop file dialog):");
        ui.horizontal(|ui| {
            widgets::text(
                ui,
                "path",
                &mut self.path_input,
                420.0,
                "A file path for the buttons beside it.",
            );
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
        });
        ui.add_space(6.0);
        ui.heading("Recent files");
        let recent = self.settings.recent_files.clone();
        if recent.is_empty() {
            ui.label("none yet");
        }
        for p in recent {
            let exists = p.exists();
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
