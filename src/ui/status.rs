//! The status log's lines: what happened, how serious, when.

use std::time::Instant;

/// How serious a status message is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// Something worked.
    Info,
    /// Worth a look.
    Warning,
    /// Something failed.
    Error,
}

impl Level {
    /// The colour the level is drawn in.
    #[must_use]
    pub fn color(self, visuals: &egui::Visuals) -> egui::Color32 {
        match self {
            Level::Info => visuals.text_color(),
            Level::Warning => visuals.warn_fg_color,
            Level::Error => visuals.error_fg_color,
        }
    }
}

/// One line of the status log.
#[derive(Debug, Clone)]
pub struct StatusEntry {
    /// How serious.
    pub level: Level,
    /// What happened.
    pub text: String,
    /// When.
    pub at: Instant,
}
