//! What the workbench remembers between runs: device choices, the capture plan, solve
//! options, recent files. Stored as JSON in the user's config folder (window size and
//! panel layout are kept by eframe itself).

use crate::i18n::tr;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::device::sequencer::{CapturePlan, SweepPlan};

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
            LidarKind::Simulated => tr!("Simulated rig"),
            LidarKind::Delta2 => tr!("3irobotix Delta-2"),
            LidarKind::Ldrobot => tr!("LDROBOT LD06/LD19/STL"),
            LidarKind::Rplidar => tr!("Slamtec RPLIDAR"),
            LidarKind::Ydlidar => tr!("YDLIDAR X2/X4/T-mini"),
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
            RailKind::Simulated => tr!("Simulated rail"),
            RailKind::Grbl => tr!("GRBL 1.1 controller"),
            RailKind::Manual => tr!("Manual (by hand)"),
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

/// How the Capture panel captures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum CaptureMode {
    /// Stop and go: move, settle, record, at every stop of the plan (the paper's way).
    #[default]
    Stops,
    /// Continuous: the rail sweeps there and back while the lidar spins.
    Sweep,
}

/// The sweep the Capture panel plans (kept with an unfinished capture to resume it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SweepSettings {
    /// Where the first pass starts, mm.
    pub from_mm: f64,
    /// Where it ends (the second pass comes back), mm.
    pub to_mm: f64,
    /// Feed of the first pass (and of every pass without `alternate`), mm/min.
    pub feed_mm_per_min: f64,
    /// Alternate the passes between `feed_mm_per_min` and `second_feed_mm_per_min`.
    pub alternate: bool,
    /// Feed of every second pass when `alternate`, mm/min.
    pub second_feed_mm_per_min: f64,
    /// Traversals, either way.
    pub passes: usize,
    /// Recorded standing still before the first pass and after the last, s.
    pub dwell_s: f64,
}

impl Default for SweepSettings {
    fn default() -> Self {
        Self {
            from_mm: 0.0,
            to_mm: 170.0,
            feed_mm_per_min: 1200.0,
            alternate: true,
            second_feed_mm_per_min: 600.0,
            passes: 4,
            dwell_s: 0.5,
        }
    }
}

/// Lidar revolutions per second assumed when none has been measured (a Delta-2's rate).
pub const ASSUMED_REVOLUTIONS_PER_S: f64 = 10.0;

impl SweepSettings {
    /// The feeds cycled over the passes, mm/min.
    #[must_use]
    pub fn feeds_mm_per_min(&self) -> Vec<f64> {
        if self.alternate {
            vec![self.feed_mm_per_min, self.second_feed_mm_per_min]
        } else {
            vec![self.feed_mm_per_min]
        }
    }

    /// The sequencer's plan of this sweep.
    ///
    /// # Errors
    /// As [`SweepPlan::validate`] (the message names the field).
    pub fn plan(&self) -> Result<SweepPlan, String> {
        let plan = SweepPlan {
            dwell_s: self.dwell_s,
            ..SweepPlan::new(
                self.from_mm,
                self.to_mm,
                self.feeds_mm_per_min(),
                self.passes,
            )
            .map_err(|e| e.to_string())?
        };
        plan.validate().map_err(|e| e.to_string())?;
        Ok(plan)
    }

    /// The sweep in words: passes, span, feeds, the rig time it takes (the moves at the
    /// feeds and both dwells; ramps and the move to the start not counted) and the
    /// revolutions it records at `revolutions_per_s`.
    ///
    /// ```
    /// use railcal::ui::settings::SweepSettings;
    /// let s = SweepSettings { from_mm: 0.0, to_mm: 300.0, passes: 4, dwell_s: 0.0, ..SweepSettings::default() };
    /// assert_eq!(s.summary(10.0), "4 passes from 0 to 300 mm at 1200/600 mm/min, about 1 min 30 s, ~900 revolutions");
    /// ```
    #[must_use]
    pub fn summary(&self, revolutions_per_s: f64) -> String {
        let Ok(plan) = self.plan() else {
            return String::new();
        };
        let seconds = plan.motion_s_from(0) + 2.0 * plan.dwell_s;
        let feeds: Vec<String> = plan
            .feeds_mm_per_min
            .iter()
            .take(plan.passes)
            .map(|f| format!("{f}"))
            .collect();
        let (from, to, feeds) = (plan.from_mm, plan.to_mm, feeds.join("/"));
        let duration = super::widgets::duration(seconds);
        let revolutions = seconds * revolutions_per_s;
        if plan.passes == 1 {
            tr!(
                "1 pass from {from} to {to} mm at {feeds} mm/min, about {duration}, ~{revolutions:.0} revolutions"
            )
        } else {
            tr!(
                "{passes} passes from {from} to {to} mm at {feeds} mm/min, about {duration}, ~{revolutions:.0} revolutions",
                passes = plan.passes
            )
        }
    }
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
    /// The RPLIDAR scan mode by name or id; empty uses the device's best.
    pub rplidar_mode: String,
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
    /// The interface language; `None` follows the system's locale.
    pub language: Option<crate::i18n::Language>,
    /// Stops or a sweep.
    pub capture_mode: CaptureMode,
    /// The sweep, for [`CaptureMode::Sweep`].
    pub sweep: SweepSettings,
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
    /// The sweep, when it is a continuous capture (absent in older settings).
    #[serde(default)]
    pub sweep: Option<SweepSettings>,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            lidar: LidarKind::Simulated,
            lidar_port: String::new(),
            lidar_baud: 0,
            lidar_mirrored: false,
            lidar_angle_offset_deg: 0.0,
            rplidar_mode: String::new(),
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
            language: None,
            capture_mode: CaptureMode::Stops,
            sweep: SweepSettings::default(),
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
                Some(tr!("{}: {e}; using default settings", path.display())),
            ),
            Ok(text) => match serde_json::from_str(&text) {
                Ok(s) => (s, None),
                Err(e) => (
                    Settings::default(),
                    Some(tr!(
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
        if self.capture_mode == CaptureMode::Sweep {
            let plan = CapturePlan {
                settle_s: self.plan_settle_s,
                ..CapturePlan::continuous(self.sweep.plan()?)
            };
            plan.validate().map_err(|e| e.to_string())?;
            return Ok(plan);
        }
        let mut plan = if self.plan_by_count {
            let n = self.plan_count;
            if n < 2 {
                return Err(tr!("plan: at least 2 stops").into());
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

    #[test]
    fn sweep_mode_plans_the_continuous_capture() {
        let s = Settings {
            capture_mode: CaptureMode::Sweep,
            sweep: SweepSettings {
                from_mm: 10.0,
                to_mm: 160.0,
                feed_mm_per_min: 900.0,
                alternate: true,
                second_feed_mm_per_min: 300.0,
                passes: 3,
                dwell_s: 0.25,
            },
            plan_settle_s: 0.4,
            ..Settings::default()
        };
        let plan = s.plan().expect("plan");
        let sweep = plan.sweep.clone().expect("a continuous plan");
        assert_eq!(
            sweep,
            SweepPlan {
                from_mm: 10.0,
                to_mm: 160.0,
                feeds_mm_per_min: vec![900.0, 300.0],
                passes: 3,
                dwell_s: 0.25,
            }
        );
        assert_eq!(plan.settle_s, 0.4);
        assert!(plan.stops_mm.is_empty());
        // One feed without `alternate`; the stops' settings do not leak in.
        let one = Settings {
            sweep: SweepSettings {
                alternate: false,
                ..s.sweep.clone()
            },
            ..s.clone()
        };
        let sweep = one.plan().expect("plan").sweep.expect("continuous");
        assert_eq!(sweep.feeds_mm_per_min, vec![900.0]);
        // Back to stops: the stop plan again.
        let stops = Settings {
            capture_mode: CaptureMode::Stops,
            ..s.clone()
        };
        assert!(stops.plan().expect("plan").sweep.is_none());
        // Bad sweeps are refused naming the field.
        for (bad, word) in [
            (
                SweepSettings {
                    passes: 0,
                    ..s.sweep.clone()
                },
                "passes",
            ),
            (
                SweepSettings {
                    to_mm: 10.0,
                    ..s.sweep.clone()
                },
                "shorter",
            ),
            (
                SweepSettings {
                    second_feed_mm_per_min: 0.0,
                    ..s.sweep.clone()
                },
                "feed",
            ),
            (
                SweepSettings {
                    dwell_s: -1.0,
                    ..s.sweep.clone()
                },
                "dwell",
            ),
        ] {
            let e = Settings {
                sweep: bad,
                ..s.clone()
            }
            .plan()
            .expect_err("refused");
            assert!(e.contains(word), "{e} names {word}?");
        }
    }

    #[test]
    fn a_sweep_is_described_in_words_and_one_pass_is_warned_about() {
        let s = SweepSettings {
            from_mm: 0.0,
            to_mm: 300.0,
            passes: 4,
            dwell_s: 0.5,
            ..SweepSettings::default()
        };
        assert_eq!(
            s.summary(10.0),
            "4 passes from 0 to 300 mm at 1200/600 mm/min, about 1 min 31 s, ~910 revolutions"
        );
        let one = SweepSettings {
            passes: 1,
            ..s.clone()
        };
        assert_eq!(
            one.summary(10.0),
            "1 pass from 0 to 300 mm at 1200 mm/min, about 16 s, ~160 revolutions"
        );
        assert!(one.plan().expect("plan").offset_note().is_some());
        assert!(s.plan().expect("plan").offset_note().is_none());
    }

    #[test]
    fn settings_written_before_sweeps_still_load() {
        // A settings file of the version before sweeps, with an unfinished stop capture.
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("settings.json");
        let old = r#"{
            "lidar": "Simulated", "rail": "Simulated", "sim_speed": 5.0,
            "plan_start_mm": 10.0, "plan_end_mm": 100.0, "plan_step_mm": 10.0,
            "unfinished_capture": {"path": "/tmp/a.session.json", "stops_mm": [10.0, 20.0], "revolutions": 2}
        }"#;
        std::fs::write(&path, old).expect("write");
        let (s, msg) = Settings::load(&path);
        assert_eq!(msg, None);
        assert_eq!(s.sim_speed, 5.0);
        assert_eq!(s.capture_mode, CaptureMode::Stops);
        assert_eq!(s.sweep, SweepSettings::default());
        let u = s
            .unfinished_capture
            .clone()
            .expect("the unfinished capture");
        assert_eq!((u.stops_mm.len(), u.revolutions, u.sweep), (2, 2, None));
        assert_eq!(s.plan().expect("plan").stops_mm.len(), 10);
        // And a sweep survives a round trip, in the settings and with an unfinished capture.
        let mut s = Settings {
            capture_mode: CaptureMode::Sweep,
            ..Settings::default()
        };
        s.sweep.passes = 6;
        s.unfinished_capture = Some(UnfinishedCapture {
            path: "/tmp/b.session.json".into(),
            stops_mm: Vec::new(),
            revolutions: 1,
            sweep: Some(s.sweep.clone()),
        });
        s.save(&path).expect("save");
        assert_eq!(Settings::load(&path), (s, None));
    }
}
