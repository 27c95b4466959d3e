//! What a panel is: a struct owning its own state that draws from a read-only
//! [`PanelCtx`] and asks for changes by pushing [`Action`]s, which the
//! [`Workbench`](super::Workbench) applies after the frame is drawn (the shape of
//! egui_demo_app's `Command`s and rerun's `SystemCommand`s). A panel never reaches into
//! another panel or into the workbench; it imports this module and the plain data it
//! shows, never `app`. What several places need (the analysis, the validation, the
//! capture's progress) is plain data the context lends; the panels are listed, in tab
//! order, in [`super::registry`].

use std::any::Any;
use std::path::{Path, PathBuf};

use egui::Ui;

use super::document::{Analysis, Document};
use super::jobs::Spawner;
use super::live_feed::LiveFeed;
use super::rig_state::CaptureStatus;
use super::settings::Settings;
use super::status::{Level, StatusEntry};
use super::validation::{Nominal, Validation};
use crate::device::rail::{RailState, TravelLimits};
use crate::device::rail_driver::RailCommand;
use crate::device::sequencer::SequencerCommand;
use crate::device::source::LidarHealth;
use crate::model::{IterationRecord, Method};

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
    /// Solve with the settings' options (Ctrl+R).
    Solve,
    /// Cancel the running solve.
    CancelSolve,
    /// Start a capture of the settings' plan into a new file.
    StartCapture,
    /// Continue the unfinished capture into its file.
    ResumeCapture,
    /// Forget the unfinished capture (and stop offering it).
    DismissResume,
    /// Send a command to the running capture (pause, resume, cancel, a manual rail's
    /// position).
    Capture(SequencerCommand),
    /// Send a command to the rail (jog, go to, home, stop) when connected.
    Rail(RailCommand),
    /// Put the ball's distance and its equator's rail position (read off the live ball)
    /// into the Capture panel's planner.
    SetPlannerInputs {
        /// In-plane range from the lidar to the ball's centre, mm.
        distance_mm: f64,
        /// The rail position of the ball's equator, mm.
        equator_mm: f64,
    },
    /// Validate the best solution of the open session.
    ValidateSolution,
    /// Read the calibration to validate from a file.
    ReadValidationCalibration(PathBuf),
    /// Read the scan of the known object from a file.
    ReadValidationScan(PathBuf),
    /// Measure the validation scan with the calibration, looking for at most this many
    /// planes.
    Measure {
        /// Planes to look for.
        max_planes: usize,
    },
    /// Fit one more plane to these points of the validation cloud (indices into it).
    PickPlane(Vec<usize>),
    /// Set the nominal values of the pair of planes (a, b).
    SetNominal((usize, usize), Nominal),
    /// Set the validation's tolerances: mm for distances, degrees for angles.
    SetTolerances {
        /// Distances pass within this, mm.
        mm: f64,
        /// Angles pass within this, degrees.
        deg: f64,
    },
}

/// What happened to the data, told to every panel (caches drawn from it are stale).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// Another session became the document (or none).
    DocumentReplaced,
    /// The document grew, or its solution changed.
    DataChanged,
}

/// The background work of the workbench, as panels see it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Work {
    /// The sphere is being searched for.
    pub finding: bool,
    /// A solve is running.
    pub solving: bool,
    /// A file is being read or written.
    pub files: bool,
    /// The diagnostics of the joint solution are running.
    pub diagnosing: bool,
    /// The validation scan is being measured.
    pub measuring: bool,
}

impl Work {
    /// Whether a file, the sphere search or a solve is still being worked on.
    #[must_use]
    pub fn busy(self) -> bool {
        self.finding || self.solving || self.files
    }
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
#[derive(Debug, Clone, PartialEq)]
pub struct RigView {
    /// Where they are.
    pub phase: RigPhase,
    /// The lidar's latest health figures.
    pub lidar_health: Option<LidarHealth>,
    /// The rail's state and position, when connected (not capturing).
    pub rail: Option<(RailState, Option<f64>)>,
    /// The rail's travel, when connected or capturing.
    pub limits: Option<TravelLimits>,
    /// The lidar's revolutions per rig second: measured when connected, else assumed.
    pub revolutions_per_s: f64,
    /// The capture in progress.
    pub capture: Option<CaptureStatus>,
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
    /// What the lidar sends, and the ball found in it.
    pub live: &'a LiveFeed,
    /// The background work running.
    pub work: Work,
    /// Error curves of the solve in progress, per method.
    pub live_curve: &'a [(Method, IterationRecord)],
    /// The validation of a calibration on a known object.
    pub validation: &'a Validation,
    /// The unfinished capture offered for resuming, when one is.
    pub resume_offer: Option<&'a Path>,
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

/// A panel's stable name: how the workbench and tests select it (never shown, never
/// translated).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PanelId(pub &'static str);

/// A panel of the workbench (`Any`, so that the workbench and tests can find one by its
/// type).
pub trait Panel: Any {
    /// Its stable name.
    fn id(&self) -> PanelId;

    /// Its tab's title, in the interface's language.
    fn title(&self) -> &'static str;

    /// Draws the panel from `ctx`, pushing what it wants changed onto `actions`.
    fn ui(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>);

    /// Takes in what its own jobs have sent; called every frame, shown or not.
    fn poll(&mut self, _ctx: &PanelCtx<'_>, _actions: &mut Vec<Action>) {}

    /// Whether its own background work is running (the frame then keeps ticking).
    fn busy(&self) -> bool {
        false
    }

    /// Hears what happened to the data.
    fn on_event(&mut self, _event: Event) {}
}
