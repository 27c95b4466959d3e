//! The Files panel: open and save the session, export the calibration and the PLY cloud
//! (native dialogs, or a typed path where no desktop file dialog exists), recent files,
//! and the log of every action's outcome.

use crate::i18n::tr;
use std::path::PathBuf;

use egui::Ui;

use super::document::CloudFile;
use super::panel::{Action, FileAction, Panel, PanelCtx, PanelId};
use super::widgets;

/// Seconds between checks of which recent files are still there.
const RECENT_CHECK_S: f64 = 3.0;

/// The Files panel and the path typed into it.
#[derive(Debug, Default)]
pub struct FilesPanel {
    /// Text of the path field (for machines without file dialogs).
    pub path_input: String,
}

impl FilesPanel {
    /// The panel's id.
    pub const ID: PanelId = PanelId("files");
}

impl Panel for FilesPanel {
    fn id(&self) -> PanelId {
        Self::ID
    }

    fn title(&self) -> &'static str {
        tr!("Files")
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        ui.heading(tr!("Session"));
        match ctx.doc {
            Some(doc) => {
                let s = &doc.session;
                ui.label(tr!(
                    "{}: {} stops, sphere radius {}, rail toward {}{}",
                    doc.title(),
                    s.stops.len(),
                    s.sphere_radius_mm
                        .map_or_else(|| tr!("not given").into(), |r| format!("{r} mm")),
                    s.rail_toward.as_str(),
                    if doc.dirty {
                        tr!(" (unsaved changes)")
                    } else {
                        ""
                    }
                ));
            }
            None => {
                ui.label(tr!(
                    "No session open. Drop a session file onto the window, or open one."
                ));
            }
        }
        ui.horizontal(|ui| {
            for (label, tip, action) in dialog_buttons() {
                if ui.button(label).on_hover_text(tip).clicked() {
                    actions.push(Action::AskPath(action));
                }
            }
        });
        ui.add_space(6.0);
        ui.label(tr!(
            "Or type a path (for machines without a desktop file dialog):"
        ));
        ui.horizontal(|ui| {
            widgets::text(
                ui,
                tr!("path"),
                &mut self.path_input,
                520.0,
                tr!("A file path for the buttons below it."),
            );
        });
        ui.horizontal(|ui| {
            let path = PathBuf::from(self.path_input.trim());
            let typed = !self.path_input.trim().is_empty();
            for (label, action) in path_buttons() {
                if ui.add_enabled(typed, egui::Button::new(label)).clicked() {
                    actions.push(Action::File(action, path.clone()));
                }
            }
        });
        ui.add_space(6.0);
        ui.heading(tr!("Recent files"));
        if ctx.settings.recent_files.is_empty() {
            ui.label(tr!("none yet"));
        }
        // Which files are still there is asked of the file thread every few seconds.
        if ctx.recent_checked_s.is_none_or(|s| s > RECENT_CHECK_S) {
            actions.push(Action::CheckRecentFiles);
        }
        for p in &ctx.settings.recent_files {
            if ui
                .add_enabled(
                    ctx.recent_exists(p),
                    egui::Button::new(p.display().to_string()),
                )
                .on_disabled_hover_text(tr!("the file is no longer there"))
                .clicked()
            {
                actions.push(Action::File(FileAction::Open, p.clone()));
            }
        }
        ui.add_space(6.0);
        ui.heading(tr!("Log"));
        egui::ScrollArea::vertical()
            .id_salt("log")
            .stick_to_bottom(true)
            .show(ui, |ui| {
                for e in ctx.status {
                    ui.colored_label(e.level.color(ui.visuals()), &e.text);
                }
            });
    }
}

/// The buttons that ask a file dialog: label, tooltip, action.
pub(super) fn dialog_buttons() -> [(&'static str, &'static str, FileAction); 8] {
    [
        (
            tr!("Open…"),
            tr!("Open a session file (Ctrl+O)."),
            FileAction::Open,
        ),
        (
            tr!("Save as…"),
            tr!("Save the session (Ctrl+S saves to its own file)."),
            FileAction::SaveSession,
        ),
        (
            tr!("Export calibration…"),
            tr!("Write the calibration JSON of the current solution."),
            FileAction::ExportCalibration,
        ),
        (
            tr!("Export PLY…"),
            tr!("Write every return, assembled with the solved v, as a binary PLY cloud."),
            FileAction::ExportCloud(CloudFile::Ply),
        ),
        (
            tr!("Export PCD…"),
            tr!("The same cloud as a binary PCD file (mm, with intensity) for PCL and Open3D."),
            FileAction::ExportCloud(CloudFile::Pcd),
        ),
        (
            tr!("Export PointCloud2…"),
            tr!(
                "The same cloud as one ROS 2 sensor_msgs/msg/PointCloud2 (m, frame railcal_stop0, topic /railcal/cloud) in an MCAP file that RViz and Foxglove open."
            ),
            FileAction::ExportCloud(CloudFile::Mcap),
        ),
        (
            tr!("Export URDF…"),
            tr!(
                "The calibration as a URDF prismatic joint: axis v in the lidar frame at stop 0, joint value (rail_mm − rail_mm of stop 0) / 1000 m."
            ),
            FileAction::ExportUrdf,
        ),
        (
            tr!("Write report…"),
            tr!(
                "One self-contained HTML file: setup, charts, results with uncertainty, stops, diagnostics and validation."
            ),
            FileAction::Report,
        ),
    ]
}

/// The buttons that use the typed path: label, action.
fn path_buttons() -> [(&'static str, FileAction); 8] {
    [
        (tr!("Open"), FileAction::Open),
        (tr!("Save session"), FileAction::SaveSession),
        (tr!("Export calibration"), FileAction::ExportCalibration),
        (tr!("Export PLY"), FileAction::ExportCloud(CloudFile::Ply)),
        (tr!("Export PCD"), FileAction::ExportCloud(CloudFile::Pcd)),
        (
            tr!("Export PointCloud2"),
            FileAction::ExportCloud(CloudFile::Mcap),
        ),
        (tr!("Export URDF"), FileAction::ExportUrdf),
        (tr!("Write report"), FileAction::Report),
    ]
}
