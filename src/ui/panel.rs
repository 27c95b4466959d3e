//! What a panel is: a struct owning its own state that draws from a read-only
//! [`PanelCtx`] and asks for changes by pushing [`Action`]s, which the
//! [`Workbench`](super::Workbench) applies after the frame is drawn (the shape of
//! egui_demo_app's `Command`s and rerun's `SystemCommand`s). A panel never reaches into
//! another panel or into the workbench; it imports this module and the plain data it
//! shows, never `app`.

use std::path::{Path, PathBuf};

use egui::Ui;

use super::document::{Analysis, Document};
use super::jobs::Spawner;
use super::settings::Settings;
use super::status::{Level, StatusEntry};
use crate::device::rail::RailState;
use crate::device::source::LidarHealth;

/// The file actions, each asked for with a dialog or a typed path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileAction {
    /// Open a session.
    Open,
    /// Save the session.
    SaveSession,
    /// Write the calibration JSON.
    ExportCalibration,
    /// Write the assembled cloud (PLY, PCD or PointCloud2 in MCAP).
    ExportCloud(super::document::CloudFile),
    /// Write the calibration as a URDF prismatic joint.
    ExportUrdf,
    /// Write the HTML report.
    Report,
}

impl FileAction {
    /// Whether the action writes the file (a save dialog) rather than reads it.
    #[must_use]
    pub fn writes(self) -> bool {
        self != FileAction::Open
    }
}

/// A change a panel asks for; applied by the workbench after drawing.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Ask a native file dialog for the path, then do the action.
    AskPath(FileAction),
    /// Do the action with this path.
    File(FileAction, PathBuf),
    /// Check again which recent files exist.
    CheckRecentFiles,
    /// Add a line to the status log.
    Say(Level, String),
    /// Replace the settings (a panel edited a copy).
    SetSettings(Box<Settings>),
    /// Connect the devices the settings describe.
    Connect,
    /// Disconnect them (cancelling a capture).
    Disconnect,
    /// Include (or exclude) a stop in the solve, and solve again.
    SetIncluded(usize, bool),
    /// Set (or clear) the region of interest, and search again.
    SetRoi(Option<crate::solver::sphere_find::Roi>),
}

/// Where the devices are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RigPhase {
    /// Nothing connected.
    Disconnected,
    /// Opening the ports.
    Connecting,
    /// Both devices running.
    Connected,
    /// A capture owns them.
    Capturing,
}

/// The devices as panels see them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigView {
    /// Where they are.
    pub phase: RigPhase,
    /// The lidar's latest health figures.
    pub lidar_health: Option<LidarHealth>,
    /// The rail's state and position, when connected (not capturing).
    pub rail: Option<(RailState, Option<f64>)>,
}

/// What panels may read while they draw.
pub struct PanelCtx<'a> {
    /// The settings.
    pub settings: &'a Settings,
    /// The open session.
    pub doc: Option<&'a Document>,
    /// What has been worked out from it.
    pub analysis: &'a Analysis,
    /// The status log, newest last.
    pub status: &'a [StatusEntry],
    /// Which recent files were there at the last check, and how old that check is (s).
    pub recent_exist: &'a [(PathBuf, bool)],
    /// Seconds since the recent files were last checked (`None`: never).
    pub recent_checked_s: Option<f64>,
    /// The devices.
    pub rig: RigView,
    /// Starts background jobs a panel owns.
    pub jobs: &'a Spawner,
}

impl PanelCtx<'_> {
    /// The sphere radius to use: the session's, else the settings', mm.
    #[must_use]
    pub fn radius_mm(&self) -> f64 {
        self.doc
            .and_then(|d| d.session.sphere_radius_mm)
            .unwrap_or(self.settings.sphere_radius_mm)
    }

    /// Whether `path` was there at the last check (`false` until checked).
    #[must_use]
    pub fn recent_exists(&self, path: &Path) -> bool {
        was_there(self.recent_exist, path)
    }
}

/// Whether a check of files (`(path, exists)` pairs) found `path`.
#[must_use]
pub fn was_there(checked: &[(PathBuf, bool)], path: &Path) -> bool {
    checked.iter().any(|(p, e)| *e && p.as_path() == path)
}

/// A panel of the workbench.
pub trait Panel {
    /// Draws the panel from `ctx`, pushing what it wants changed onto `actions`.
    fn ui(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>);
}
