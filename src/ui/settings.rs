//! What the workbench remembers between runs: device choices, the capture plan, solve
//! options, recent files. Stored as JSON in the user's config folder (window size and
//! panel layout are kept by eframe itself).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::device::sequencer::CapturePlan;

/// Lidar protocols offered in the Connect panel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum LidarKind {
    /// The built-in simulated rig.
    #[default]
    Simulated,
    /// 3irobotix Delta-2A/2B/2D/2G.
    Delta2,
    /// LDROBOT LD06/LD19/STL.
    Ldrobot,
    /// Slamtec RPLIDAR.
    Rplidar,
    /// YDLIDAR X2 / X4 / T-mini.
    Ydlidar,
}

impl LidarKind {
    /// All choices, in menu order.
    pub const ALL: [LidarKind; 5] = [
        LidarKind::Simulated,
        LidarKind::Delta2,
        LidarKind::Ldrobot,
        LidarKind::Rplidar,
        LidarKind::Ydlidar,
    ];

    /// The name shown in menus.
    #[must_use]
    pub fn label(self) -> &'static str {
        match self {
            LidarKind::Simulated => "Simulated rig",
            LidarKind::Delta2 => "3irobotix Delta-2",
            LidarKind::Ldrobot => "LDROBOT LD06/LD19/STL",
            LidarKind::Rplidar => "Slamtec RPLIDAR",
            LidarKind::Ydlidar => "YDLIDAR X2/X4/T-mini",
        }
    }
}

/// Rail kinds offered in the Connect panel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum RailKind {
    /// The simulated rig's rail.
    #[default]
    Simulated,
    /// A GRBL 1.1 controller.
    Grbl,
    /// Moved by hand, confirmed in the Capture panel.
    Manual,
}

impl RailKind {
    /// All choices, in menu order.
    pub const ALL: [RailKind; 3] = [RailKind::Simulated, RailKind::Grbl, RailKind::Manual];

    /// The name shown in menus.
    #[must_use]
    pub fn label(self) -> &'static str {
        match self {
            RailKind::Simulated => "Simulated rail",
            RailKind::Grbl => "GRBL 1.1 controller",
            RailKind::Manual => "Manual (by hand)",
        }
    }
}

/// Which solver(s) the Solve panel runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum MethodSetting {
    /// The joint maximum-likelihood fit.
    #[default]
    Joint,
    /// The paper's alternating method.
    Paper,
    /// Both, overlaid in the chart.
    Both,
}

/// Robust loss choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum LossSetting {
    /// Plain least squares.
    #[default]
    None,
    /// Huber.
    Huber,
    /// Cauchy.
    Cauchy,
}

/// Everything the workbench remembers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Settings {
    /// Lidar protocol.
    pub lidar: LidarKind,
    /// Lidar serial port.
    pub lidar_port: String,
    /// Lidar baud rate; 0 = automatic.
    pub lidar_baud: u32,
    /// The lidar is mounted upside down.
    pub lidar_mirrored: bool,
    /// Added to every angle, degrees.
    pub lidar_angle_offset_deg: f64,
    /// Rail kind.
    pub rail: RailKind,
    /// GRBL serial port.
    pub rail_port: String,
    /// GRBL baud rate.
    pub rail_baud: u32,
    /// GRBL axis letter.
    pub rail_axis: char,
    /// GRBL feed rate, mm/min.
    pub rail_feed_mm_per_min: f64,
    /// Rail travel limits, mm.
    pub rail_min_mm: f64,
    /// Rail travel limits, mm.
    pub rail_max_mm: f64,
    /// Increasing rail_mm moves the lidar toward −z (not +z).
    pub rail_toward_minus_z: bool,
    /// Simulated rig speed-up.
    pub sim_speed: f64,
    /// Simulated rig noise seed.
    pub sim_seed: u64,
    /// Plan: first stop, mm.
    pub plan_start_mm: f64,
    /// Plan: last stop, mm.
    pub plan_end_mm: f64,
    /// Plan: step, mm (used unless `plan_by_count`).
    pub plan_step_mm: f64,
    /// Plan: number of stops (used when `plan_by_count`).
    pub plan_count: usize,
    /// Plan by a count of stops instead of a step.
    pub plan_by_count: bool,
    /// Revolutions recorded per stop.
    pub plan_revolutions: usize,
    /// Settle time after each move, s.
    pub plan_settle_s: f64,
    /// Jog step, mm.
    pub jog_step_mm: f64,
    /// The sphere radius for new captures, mm.
    pub sphere_radius_mm: f64,
    /// Where captures are autosaved.
    pub capture_dir: PathBuf,
    /// Solver(s).
    pub method: MethodSetting,
    /// Estimate the radius too.
    pub free_radius: bool,
    /// Robust loss.
    pub loss: LossSetting,
    /// Robust loss scale, mm.
    pub loss_scale_mm: f64,
    /// Range noise σ₀, mm.
    pub noise_mm: f64,
    /// Live scan: older revolutions fade out instead of vanishing.
    pub live_decay: bool,
    /// Live scan: how many revolutions are kept when fading.
    pub live_history: usize,
    /// Most recent first.
    pub recent_files: Vec<PathBuf>,
    /// A capture that has not finished: its file and plan, to offer a resume.
    pub unfinished_capture: Option<UnfinishedCapture>,
}

/// A capture that stopped before its plan was done.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnfinishedCapture {
    /// The session file it writes.
    pub path: PathBuf,
    /// Its rail targets, mm.
    pub stops_mm: Vec<f64>,
    /// Revolutions per stop.
    pub revolutions: usize,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            lidar: LidarKind::Simulated,
            lidar_port: String::new(),
            lidar_baud: 0,
            lidar_mirrored: false,
            lidar_angle_offset_deg: 0.0,
            rail: RailKind::Simulated,
            rail_port: String::new(),
            rail_baud: 115_200,
            rail_axis: 'Z',
            rail_feed_mm_per_min: 600.0,
            rail_min_mm: 0.0,
            rail_max_mm: 200.0,
            rail_toward_minus_z: false,
            sim_speed: 20.0,
            sim_seed: 1,
            plan_start_mm: 0.0,
            plan_end_mm: 170.0,
            plan_step_mm: 5.0,
            plan_count: 35,
            plan_by_count: false,
            plan_revolutions: 1,
            plan_settle_s: CapturePlan::default().settle_s,
            jog_step_mm: 10.0,
            sphere_radius_mm: 114.0,
            capture_dir: default_capture_dir(),
            method: MethodSetting::Joint,
            free_radius: false,
            loss: LossSetting::None,
            loss_scale_mm: 2.0,
            noise_mm: 0.8,
            live_decay: true,
            live_history: 8,
            recent_files: Vec::new(),
            unfinished_capture: None,
        }
    }
}

/// At most this many recent files are remembered.
pub const RECENT_FILES: usize = 8;

impl Settings {
    /// Reads settings from `path`; missing or unreadable settings give the defaults and,
    /// for an unreadable file, a message saying why.
    #[must_use]
    pub fn load(path: &Path) -> (Settings, Option<String>) {
        match std::fs::read_to_string(path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => (Settings::default(), None),
            Err(e) => (
                Settings::default(),
                Some(format!("{}: {e}; using default settings", path.display())),
            ),
            Ok(text) => match serde_json::from_str(&text) {
                Ok(s) => (s, None),
                Err(e) => (
                    Settings::default(),
                    Some(format!(
                        "{}: not valid settings ({e}); using defaults",
                        path.display()
                    )),
                ),
            },
        }
    }

    /// Writes settings to `path` atomically, creating its folder.
    ///
    /// # Errors
    /// The folder or file cannot be written.
    pub fn save(&self, path: &Path) -> Result<(), String> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        }
        let text = serde_json::to_string_pretty(self).map_err(|e| e.to_string())?;
        crate::files::write_atomic(path, text.as_bytes()).map_err(|e| e.to_string())
    }

    /// Puts `path` first in the recent files.
    pub fn remember(&mut self, path: &Path) {
        self.recent_files.retain(|p| p != path);
        self.recent_files.insert(0, path.to_path_buf());
        self.recent_files.truncate(RECENT_FILES);
    }

    /// The capture plan these settings describe.
    ///
    /// # Errors
    /// The plan is not usable (message says which field).
    pub fn plan(&self) -> Result<CapturePlan, String> {
        let mut plan = if self.plan_by_count {
            let n = self.plan_count;
            if n < 2 {
                return Err("plan: at least 2 stops".into());
            }
            let (a, b) = (self.plan_start_mm, self.plan_end_mm);
            CapturePlan {
                stops_mm: (0..n)
                    .map(|i| a + (b - a) * i as f64 / (n - 1) as f64)
                    .collect(),
                ..CapturePlan::default()
            }
        } else {
            CapturePlan::from_range(self.plan_start_mm, self.plan_end_mm, self.plan_step_mm)
                .map_err(|e| e.to_string())?
        };
        plan.revolutions_per_stop = self.plan_revolutions;
        plan.settle_s = self.plan_settle_s;
        plan.validate().map_err(|e| e.to_string())?;
        Ok(plan)
    }
}

/// Where the settings live: `$RAILCAL_CONFIG_DIR`, else `$XDG_CONFIG_HOME/railcal`, else
/// `%APPDATA%/railcal` (Windows), else `.config/railcal` in the user's home folder (found
/// by the OS even without `$HOME`: the user database, or the Windows profile), else a
/// `railcal-config` folder in the temporary folder, never the working directory.
#[must_use]
pub fn default_settings_path() -> PathBuf {
    let non_empty = |name: &str| std::env::var_os(name).filter(|v| !v.is_empty());
    let dir = non_empty("RAILCAL_CONFIG_DIR")
        .map(PathBuf::from)
        .or_else(|| non_empty("XDG_CONFIG_HOME").map(|d| PathBuf::from(d).join("railcal")))
        .or_else(|| {
            cfg!(windows)
                .then(|| non_empty("APPDATA").map(|d| PathBuf::from(d).join("railcal")))
                .flatten()
        })
        .or_else(|| std::env::home_dir().map(|h| h.join(".config").join("railcal")))
        .unwrap_or_else(|| std::env::temp_dir().join("railcal-config"));
    dir.join("settings.json")
}

/// Captures are autosaved to `railcal-captures` in the user's home folder (found by the OS
/// even without `$HOME`), else in the temporary folder.
#[must_use]
pub fn default_capture_dir() -> PathBuf {
    std::env::home_dir()
        .unwrap_or_else(std::env::temp_dir)
        .join("railcal-captures")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_round_trip_and_recent_files_stay_unique_and_short() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("sub/settings.json");
        let mut s = Settings::default();
        for i in 0..12 {
            s.remember(Path::new(&format!("/tmp/{i}.json")));
        }
        s.remember(Path::new("/tmp/3.json"));
        assert_eq!(s.recent_files.len(), RECENT_FILES);
        assert_eq!(s.recent_files[0], Path::new("/tmp/3.json"));
        s.lidar = LidarKind::Rplidar;
        s.save(&path).expect("save");
        let (back, msg) = Settings::load(&path);
        assert_eq!(msg, None);
        assert_eq!(back, s);
    }

    #[test]
    fn bad_settings_fall_back_to_defaults_with_a_message() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("settings.json");
        std::fs::write(&path, "{ not json").expect("write");
        let (s, msg) = Settings::load(&path);
        assert_eq!(s, Settings::default());
        assert!(msg.expect("message").contains("settings.json"));
    }

    #[test]
    fn plan_by_count_spans_start_to_end() {
        let s = Settings {
            plan_by_count: true,
            plan_count: 5,
            plan_start_mm: 10.0,
            plan_end_mm: 50.0,
            ..Settings::default()
        };
        assert_eq!(
            s.plan().expect("plan").stops_mm,
            vec![10.0, 20.0, 30.0, 40.0, 50.0]
        );
        let bad = Settings {
            plan_step_mm: 0.0,
            ..Settings::default()
        };
        assert!(bad.plan().is_err());
    }
}
