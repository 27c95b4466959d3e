//! The egui workbench: panels and app state, talking to worker threads over channels.
//!
//! [`app::Workbench`] holds the state and draws one frame ([`app::Workbench::show`]); each
//! panel is a struct in its own module that owns its state, draws from a read-only
//! [`panel::PanelCtx`] and asks for changes with [`panel::Action`]s; [`registry`] lists
//! them. Devices run on their own threads ([`crate::device`]), the sphere search and the
//! solver on job threads ([`jobs`]); the UI polls them every frame and never waits.

pub mod app;
pub mod capture;
pub mod checklist;
pub mod colormap;
pub mod connect;
pub mod document;
pub mod files_panel;
pub mod fonts;
pub mod framing;
pub mod guide;
pub mod jobs;
pub mod live;
pub mod live_feed;
pub mod panel;
pub mod planning;
mod plots;
pub mod registry;
pub mod review;
pub mod rig_state;
pub mod scene;
pub mod settings;
pub mod solve;
pub mod status;
pub mod stops;
pub mod validate;
pub mod validation;
pub mod view3d;
mod widgets;
pub mod words;

pub use app::Workbench;
pub use connect::PortList;
pub use solve::result_rows;

use crate::i18n::tr;
use std::path::PathBuf;

/// The application id: the window's Wayland app id / X11 class, and the name of
/// `assets/railcal.desktop` and its icon.
pub const APP_ID: &str = "railcal";

/// The window icon, `assets/railcal.png` (the same picture as `assets/railcal.svg`).
#[must_use]
pub fn window_icon() -> egui::IconData {
    // The PNG is part of the binary and checked by a test; an unreadable one would only
    // cost the icon.
    eframe::icon_data::from_png_bytes(include_bytes!("../../assets/railcal.png"))
        .unwrap_or_default()
}

/// Opens the workbench window (on the simulated rig until other devices are chosen);
/// `open` is a session file to open at once.
///
/// # Errors
/// The window could not be created (no display, no OpenGL).
pub fn run(open: Option<PathBuf>) -> Result<(), String> {
    let settings_path = settings::default_settings_path();
    let (settings, warning) = settings::Settings::load(&settings_path);
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("railcal workbench")
            .with_app_id(APP_ID)
            .with_icon(std::sync::Arc::new(window_icon()))
            .with_inner_size([1400.0, 900.0])
            .with_min_inner_size([800.0, 500.0])
            .with_drag_and_drop(true),
        ..eframe::NativeOptions::default()
    };
    eframe::run_native(
        "railcal",
        options,
        Box::new(move |cc| {
            let mut app = Workbench::for_context(&cc.egui_ctx, settings, Some(settings_path));
            app.use_system_environment();
            crate::i18n::set_language(app.language());
            cc.egui_ctx.send_viewport_cmd(egui::ViewportCommand::Title(
                tr!("railcal workbench").into(),
            ));
            if let Some(w) = warning {
                app.say(app::Level::Warning, w);
            }
            match open {
                Some(p) => {
                    app.open_path(&p);
                    app.show_panel(solve::SolvePanel::ID);
                }
                None => app.connect(),
            }
            Ok(Box::new(app))
        }),
    )
    .map_err(|e| tr!("cannot open the workbench window: {e}"))
}
