//! What a simulated session really contains: the true direction, sphere, and per-beam
//! labels, written as a `railcal-truth` JSON document (the labels stay in memory).

use serde::{Deserialize, Serialize};

use crate::model::RailToward;
use crate::sim::SimConfig;
use crate::sim::lidar::{ReturnKind, ReturnLabel};
use crate::sim::rail::RailPath;

/// Value of [`Truth::format`].
pub const TRUTH_FORMAT: &str = "railcal-truth";

/// Counts over the whole simulated session.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TruthStats {
    /// Number of stops.
    pub stops: usize,
    /// Number of scans (revolutions) over all stops.
    pub scans: usize,
    /// Number of beams over all scans.
    pub rays: usize,
    /// Beams with a valid (non-zero) range.
    pub valid_returns: usize,
    /// Clean returns of the sphere (not dropped, mixed or an outlier), per stop.
    pub clean_sphere_returns_per_stop: Vec<usize>,
    /// Sum of `clean_sphere_returns_per_stop`.
    pub clean_sphere_returns: usize,
    /// Beams dropped.
    pub dropouts: usize,
    /// Beams that returned a random range (always a valid return).
    pub outliers: usize,
    /// Beams whose footprint straddled two objects (evaluated only with mixed pixels on).
    pub silhouette_beams: usize,
    /// Mixed-pixel returns.
    pub mixed_pixels: usize,
    /// h_k: signed distance from the scan plane of stop k to the sphere centre,
    /// c_z − o_k,z with o_k the true lidar origin (d_k v on an ideal rail; see
    /// [`crate::sim::RailError`]). Empty without a sphere.
    pub h_mm_per_stop: Vec<f64>,
    /// d_k = `rail_mm[k] − rail_mm[0]`.
    pub d_mm_per_stop: Vec<f64>,
    /// The true circle the scan plane of stop k cuts from the sphere, in stop k's own
    /// frame: centre (c_x − o_k,x, c_y − o_k,y) (= c − d_k v on an ideal rail) and radius √(r² − h_k²); `None` when
    /// the plane misses the sphere (|h_k| ≥ r). Empty without a sphere.
    pub circle_per_stop: Vec<Option<TrueCircle>>,
}

/// A circle in a stop's scan plane (paper eq. 3-4 without noise).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TrueCircle {
    /// Centre (x_k, y_k) in the stop's own lidar frame, mm.
    pub center_mm: [f64; 2],
    /// Radius r_k, mm.
    pub radius_mm: f64,
}

/// Ground truth of a simulated session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// Always "railcal-truth".
    pub format: String,
    /// Always 1.
    pub version: u32,
    /// Scenario name (`SimConfig::name`).
    pub scenario: String,
    /// The seed the session was drawn with.
    pub seed: u64,
    /// True unit direction v of rail travel in the lidar frame.
    pub direction: [f64; 3],
    /// Sign convention (matches the sign of v_z).
    pub rail_toward: RailToward,
    /// Angle between v and the scan-plane normal, degrees.
    pub angle_from_scan_normal_deg: f64,
    /// True sphere centre in frame 0, mm.
    pub sphere_center_mm: Option<[f64; 3]>,
    /// True sphere radius, mm.
    pub sphere_radius_mm: Option<f64>,
    /// The radius written to the session file, mm.
    pub file_sphere_radius_mm: Option<f64>,
    /// The configuration simulated.
    pub config: SimConfig,
    /// Counts.
    pub stats: TruthStats,
    /// The sweep of a continuous session and its true lidar-rail time offset; `None` (and
    /// not written) for stop-and-go sessions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub continuous: Option<crate::sim::continuous::SweepTruth>,
    /// Per stop, per scan, per beam: what happened (not written to JSON: it is large).
    #[serde(skip)]
    pub labels: Vec<Vec<Vec<ReturnLabel>>>,
    /// Per stop, per scan, per beam: whether the return is a clean return of the sphere
    /// (the set a perfect sphere finder would select). Not written to JSON.
    #[serde(skip)]
    pub sphere_hits: Vec<Vec<Vec<bool>>>,
}

impl Truth {
    pub(crate) fn new(
        cfg: &SimConfig,
        seed: u64,
        direction: [f64; 3],
        labels: Vec<Vec<Vec<ReturnLabel>>>,
    ) -> Truth {
        let d_mm_per_stop: Vec<f64> = cfg
            .rail_mm
            .iter()
            .map(|r| r - cfg.rail_mm.first().copied().unwrap_or(0.0))
            .collect();
        let sphere = cfg.scene.sphere.as_ref();
        // The true lidar origins (d·v on an ideal rail).
        let path = RailPath::new(cfg, direction);
        let origins: Vec<_> = d_mm_per_stop.iter().map(|&d| path.origin_mm(d)).collect();
        let h_mm_per_stop = match sphere {
            Some(s) => origins.iter().map(|o| s.center_mm[2] - o.z).collect(),
            None => Vec::new(),
        };
        let circle_per_stop = match sphere {
            Some(s) => origins
                .iter()
                .zip(&h_mm_per_stop)
                .map(|(o, h)| {
                    let r2 = s.radius_mm * s.radius_mm - h * h;
                    (r2 > 0.0).then(|| TrueCircle {
                        center_mm: [s.center_mm[0] - o.x, s.center_mm[1] - o.y],
                        radius_mm: r2.sqrt(),
                    })
                })
                .collect(),
            None => Vec::new(),
        };
        let sphere_hits: Vec<Vec<Vec<bool>>> = labels
            .iter()
            .map(|stop| {
                stop.iter()
                    .map(|scan| scan.iter().map(ReturnLabel::is_clean_sphere).collect())
                    .collect()
            })
            .collect();
        let clean_sphere_returns_per_stop: Vec<usize> = sphere_hits
            .iter()
            .map(|stop| {
                stop.iter()
                    .map(|scan| scan.iter().filter(|&&b| b).count())
                    .sum()
            })
            .collect();
        let all = || labels.iter().flatten().flatten();
        let count = |k: ReturnKind| all().filter(|l| l.kind == k).count();
        let stats = TruthStats {
            stops: labels.len(),
            scans: labels.iter().map(Vec::len).sum(),
            rays: all().count(),
            valid_returns: all()
                .filter(|l| {
                    matches!(
                        l.kind,
                        ReturnKind::Clean | ReturnKind::Mixed | ReturnKind::Outlier
                    )
                })
                .count(),
            clean_sphere_returns: clean_sphere_returns_per_stop.iter().sum(),
            clean_sphere_returns_per_stop,
            dropouts: count(ReturnKind::Dropout),
            outliers: count(ReturnKind::Outlier),
            silhouette_beams: all().filter(|l| l.silhouette).count(),
            mixed_pixels: count(ReturnKind::Mixed),
            h_mm_per_stop,
            d_mm_per_stop,
            circle_per_stop,
        };
        Truth {
            format: TRUTH_FORMAT.to_owned(),
            version: 1,
            scenario: cfg.name.clone(),
            seed,
            direction,
            rail_toward: cfg.rail_toward,
            angle_from_scan_normal_deg: direction[2].abs().min(1.0).acos().to_degrees(),
            sphere_center_mm: sphere.map(|s| s.center_mm),
            sphere_radius_mm: sphere.map(|s| s.radius_mm),
            file_sphere_radius_mm: cfg.written_sphere_radius_mm(),
            config: cfg.clone(),
            stats,
            continuous: None,
            labels,
            sphere_hits,
        }
    }
}
