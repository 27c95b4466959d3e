//! The data model shared by every part of railcal: sessions (what was captured) and
//! calibrations (what was solved). Plain data, no I/O: `crate::files` reads and writes
//! these as the version-1 JSON contract of `docs/formats.md`.
//!
//! Frames: a scan point at angle θ (degrees, counter-clockwise seen from +z) and range ρ
//! (mm) is (ρ cos θ, ρ sin θ, 0) in the lidar frame. A fixed world point satisfies
//! P(0) = P(k) + d_k v with d_k = rail_mm\[k\] − rail_mm\[0\] (paper eq. 2).

use serde::{Deserialize, Serialize};

/// Which side of the scan plane increasing `rail_mm` moves the lidar toward; it fixes the
/// sign of v_z, which scans of a sphere cannot tell (the mirror ambiguity).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum RailToward {
    /// v_z > 0 (the default).
    #[default]
    #[serde(rename = "+z")]
    PlusZ,
    /// v_z < 0.
    #[serde(rename = "-z")]
    MinusZ,
}

impl RailToward {
    /// The sign v_z must have: +1 or −1.
    pub fn sign(self) -> f64 {
        match self {
            RailToward::PlusZ => 1.0,
            RailToward::MinusZ => -1.0,
        }
    }

    /// The text used in files and on the command line: "+z" or "-z".
    pub fn as_str(self) -> &'static str {
        match self {
            RailToward::PlusZ => "+z",
            RailToward::MinusZ => "-z",
        }
    }
}

/// Lidar metadata recorded with a session (all optional). Its serde impls (in
/// `crate::files`) write the known fields first, then `extra`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LidarInfo {
    /// Model name, e.g. "Delta-2A".
    pub model: Option<String>,
    /// Range quantisation step of the device.
    pub range_resolution_mm: Option<f64>,
    /// Nominal angular step between returns.
    pub angle_step_deg: Option<f64>,
    /// Fields this version does not know, kept so a round trip loses nothing.
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// Rail metadata recorded with a session (all optional). Its serde impls (in
/// `crate::files`) write the known fields first, then `extra`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RailInfo {
    /// Controller model, e.g. "GRBL".
    pub model: Option<String>,
    /// Controller axis letter, e.g. "Z".
    pub axis: Option<String>,
    /// Fields this version does not know, kept so a round trip loses nothing.
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// One revolution (full or partial) of returns taken at one rail stop.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Scan {
    /// Beam angles, degrees, counter-clockwise seen from +z.
    pub angle_deg: Vec<f64>,
    /// Ranges, mm, parallel to `angle_deg`; 0 (or not finite) marks an invalid return.
    pub range_mm: Vec<f64>,
    /// Return intensities, parallel to `angle_deg` when present.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intensity: Option<Vec<f64>>,
    /// Time of each return, seconds on the session's one clock, parallel to `angle_deg`
    /// and non-decreasing; required in a continuous session ([`Motion::Continuous`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_s: Option<Vec<f64>>,
}

impl Scan {
    /// The scan without its per-return times: what a stop-and-go session keeps (the times
    /// place returns on a moving rail; at a stop they only make the file larger).
    #[must_use]
    pub fn without_times(&self) -> Scan {
        Scan {
            angle_deg: self.angle_deg.clone(),
            range_mm: self.range_mm.clone(),
            intensity: self.intensity.clone(),
            t_s: None,
        }
    }

    /// Whether return `i` is valid: a finite, positive range.
    pub fn is_valid(&self, i: usize) -> bool {
        self.range_mm
            .get(i)
            .is_some_and(|r| r.is_finite() && *r > 0.0)
    }

    /// Number of valid returns.
    pub fn valid_count(&self) -> usize {
        (0..self.range_mm.len())
            .filter(|&i| self.is_valid(i))
            .count()
    }
}

/// How the rail moved during a capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Motion {
    /// The paper's way: the rail stands still at each stop while the lidar scans (the
    /// default; such files carry no `motion` field).
    #[default]
    #[serde(rename = "stop-and-go")]
    StopAndGo,
    /// The rail sweeps while the lidar spins: each revolution is its own stop, every
    /// return has its time `t_s` and its rail position comes from the [`RailTrack`].
    #[serde(rename = "continuous")]
    Continuous,
}

impl Motion {
    /// The text used in files: "stop-and-go" or "continuous".
    pub fn as_str(self) -> &'static str {
        match self {
            Motion::StopAndGo => "stop-and-go",
            Motion::Continuous => "continuous",
        }
    }
}

/// The rail controller's reported positions and the times they were received, on the
/// session's one clock (`t_s` strictly increasing, at least two samples).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RailTrack {
    /// Receipt time of each report, seconds.
    pub t_s: Vec<f64>,
    /// Reported rail position of each report, mm.
    pub rail_mm: Vec<f64>,
}

/// A rail position interpolated from a [`RailTrack`] and the track's speed there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackSample {
    /// x(t), mm.
    pub rail_mm: f64,
    /// ẋ(t): the slope of the report interval holding t, mm/s.
    pub speed_mm_s: f64,
}

impl RailTrack {
    /// x(t) by linear interpolation between the reports around `t_s`, and the slope of that
    /// interval. Before the first report (after the last) the first (last) interval is
    /// extended, so x is continuous and defined everywhere (a solver may try an offset
    /// that reaches a little beyond the track). `None` when the track has fewer than two
    /// reports or the interval's times do not increase.
    ///
    /// Linear interpolation is exact at constant speed; in a ramp of acceleration a
    /// between reports δt apart it is off by at most a·δt²/8.
    ///
    /// ```
    /// use railcal::model::RailTrack;
    ///
    /// let track = RailTrack { t_s: vec![0.0, 0.05, 0.10], rail_mm: vec![0.0, 1.0, 1.5] };
    /// let s = track.sample(0.025).expect("two reports or more");
    /// assert!((s.rail_mm - 0.5).abs() < 1e-12 && (s.speed_mm_s - 20.0).abs() < 1e-9);
    /// // Beyond the last report the last interval is extended (10 mm/s).
    /// assert!((track.sample(0.2).unwrap().rail_mm - 2.5).abs() < 1e-12);
    /// ```
    pub fn sample(&self, t_s: f64) -> Option<TrackSample> {
        let (t, x) = (&self.t_s, &self.rail_mm);
        let n = t.len().min(x.len());
        if n < 2 {
            return None;
        }
        // The interval [t[j], t[j+1]] holding t_s, clamped to the first and last.
        let j = t[..n].partition_point(|&tk| tk <= t_s).clamp(1, n - 1) - 1;
        let dt = t[j + 1] - t[j];
        if dt.is_nan() || dt <= 0.0 {
            return None;
        }
        let speed = (x[j + 1] - x[j]) / dt;
        Some(TrackSample {
            rail_mm: x[j] + speed * (t_s - t[j]),
            speed_mm_s: speed,
        })
    }
}

/// All scans taken while the rail stood still at one position.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Stop {
    /// The rail's reported position.
    pub rail_mm: f64,
    /// One or more scans taken at this position.
    pub scans: Vec<Scan>,
}

impl Stop {
    /// Number of valid returns over all scans of the stop.
    pub fn valid_count(&self) -> usize {
        self.scans.iter().map(Scan::valid_count).sum()
    }
}

/// A capture: scans of a target (normally a sphere of known radius) at several rail stops.
///
/// Its serde impls (in `crate::files`) are the version-1 file form, `format` and `version`
/// included, and deserializing applies the contract's checks.
#[derive(Debug, Clone, PartialEq)]
pub struct Session {
    /// Radius of the calibration sphere; absent for sessions of other objects.
    pub sphere_radius_mm: Option<f64>,
    /// Sign convention for v_z.
    pub rail_toward: RailToward,
    /// Lidar metadata.
    pub lidar: Option<LidarInfo>,
    /// Rail metadata.
    pub rail: Option<RailInfo>,
    /// Free text.
    pub notes: Option<String>,
    /// When the capture began, RFC 3339 UTC (`2026-12-18T16:20:05Z`); a capture continued
    /// later keeps the time it began. `None` when unknown (simulated sessions, older files).
    pub captured_utc: Option<String>,
    /// How the rail moved. Default: stop-and-go.
    pub motion: Motion,
    /// The rail's reported track, required in a continuous session.
    pub rail_track: Option<RailTrack>,
    /// The stops, in capture order; stop 0 defines the reference frame.
    pub stops: Vec<Stop>,
}

impl Session {
    /// d_k = rail_mm\[k\] − rail_mm\[0\] for every stop (paper eq. 2).
    pub fn travel_mm(&self) -> Vec<f64> {
        let base = self.stops.first().map_or(0.0, |s| s.rail_mm);
        self.stops.iter().map(|s| s.rail_mm - base).collect()
    }
}

/// One record of the error curve (the paper's Fig. 4): E_m and v_m at iteration m.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationRecord {
    /// Iteration number; 0 is the initial estimate.
    pub m: usize,
    /// The paper's E (eq. 11) at this iterate.
    pub mean_abs_residual_mm: f64,
    /// v_m.
    pub direction: [f64; 3],
}

/// Which solver produced a calibration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Joint maximum-likelihood estimate of (centre, v[, r]) by Levenberg-Marquardt.
    #[default]
    Joint,
    /// The paper's alternating scheme (eq. 3-11), our baseline.
    Paper,
}

impl Method {
    /// The name used in files and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Joint => "joint",
            Method::Paper => "paper",
        }
    }
}

/// The result of a calibration: the rail direction in the lidar frame and how well it fits.
///
/// Its serde impls (in `crate::files`) are the version-1 file form, `format` and `version`
/// included (never kept in `extra`), and deserializing applies the contract's checks.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Unit direction v of rail travel in the lidar frame.
    pub direction: [f64; 3],
    /// Sign convention that fixed v_z.
    pub rail_toward: RailToward,
    /// Angle between v and the scan-plane normal (0, 0, ±1).
    pub angle_from_scan_normal_deg: f64,
    /// Sphere centre in the frame of stop 0.
    pub sphere_center_mm: [f64; 3],
    /// Sphere radius used (or estimated, when `radius_estimated`).
    pub sphere_radius_mm: f64,
    /// Whether the radius was a free parameter of the fit.
    pub radius_estimated: bool,
    /// Which solver ran.
    pub method: Method,
    /// The paper's E (eq. 11) at the final estimate.
    pub mean_abs_residual_mm: f64,
    /// RMS of the geometric residuals at the final estimate.
    pub rms_residual_mm: f64,
    /// 1-sigma cone half-angle of v.
    pub direction_uncertainty_deg: f64,
    /// Stops that contributed points.
    pub stops_used: usize,
    /// Points that contributed.
    pub points_used: usize,
    /// The error curve, m = 0 first.
    pub iterations: Vec<IterationRecord>,
    /// The lidar-rail time offset of a continuous session; `None` for stop-and-go.
    pub time_offset: Option<TimeOffset>,
    /// When and from what it was made; `None` in files written before it was recorded.
    pub provenance: Option<Provenance>,
    /// Fields this version does not know, kept so a round trip loses nothing.
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// When and with what a calibration was made, so a calibration record can be traced to
/// its session and software (the file's `provenance` object).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// When it was solved: RFC 3339 UTC, e.g. "2026-12-18T16:20:05Z".
    pub created_utc: String,
    /// The program and its version, e.g. "railcal 0.1.0".
    pub software: String,
    /// The session's file name (without its folder), when it came from a file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub session_file: Option<String>,
    /// SHA-256 of the session file's bytes, lower-case hex.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub session_sha256: Option<String>,
    /// The options of the solve (method, loss, radius, noise, region of interest...).
    #[serde(default)]
    pub options: serde_json::Map<String, serde_json::Value>,
}

impl std::fmt::Display for TimeOffset {
    /// "+19.840 ± 0.410 ms (estimated; > 0: the rail's reports arrive late)", or that it
    /// was held.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ms = 1e3 * self.offset_s;
        match (self.estimated, self.uncertainty_s) {
            (true, Some(sigma)) => write!(
                f,
                "{ms:+.3} ± {:.3} ms (estimated; > 0: the rail's reports arrive late)",
                1e3 * sigma
            ),
            _ => write!(f, "{ms:+.3} ms (held, not estimated)"),
        }
    }
}

/// The lidar-rail time offset τ of a continuous calibration: the rail position of a return
/// stamped t is the track at t + τ (τ > 0: the rail's reports arrive late).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeOffset {
    /// τ, seconds (0 when it was not estimated).
    pub offset_s: f64,
    /// Its 1-σ uncertainty, seconds, when it was estimated.
    pub uncertainty_s: Option<f64>,
    /// Whether τ was estimated (false: held at `offset_s`, because the data could not
    /// determine it).
    pub estimated: bool,
}
