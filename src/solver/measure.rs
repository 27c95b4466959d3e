//! Measuring a known object with a calibration (the paper's section 2.2): assemble the
//! scans with v, find the planes, and report every pairwise angle and the separation of
//! near-parallel planes, each with its uncertainty from the plane fits and from the 1-sigma
//! cone of v.
//!
//! # Quantities
//! - Angle: θ = atan2(‖n_a × n_b‖, n_a·n_b) ∈ [0°, 180°], the angle between the two
//!   (oriented) normals. With normals pointing out of the scanned side (see
//!   [`measure_cloud`]), a box's adjacent faces give 90°, the table and the box top 0°.
//! - Near-parallel: θ ≤ [`PARALLEL_TOLERANCE_DEG`] or θ ≥ 180° − that, whatever the
//!   normals' signs. For such a pair the separation is the mean distance of each plane's
//!   inliers from the other plane, averaged over the two planes:
//!   D = ½ (|n_b·(c_a − c_b)| + |n_a·(c_b − c_a)|), with c the inlier centroids (the mean
//!   distance of a plane's inliers from a plane is the distance of their centroid). For
//!   exactly parallel planes this is |d_a − s d_b| (s = sign of n_a·n_b); when they are
//!   slightly tilted it is the separation where the data are, not at an arbitrary origin.
//!
//! # Uncertainty
//! Two independent contributions, combined in quadrature ([`Sigma::total`]):
//! - fit: each plane's covariance ([`PlaneCovariance`](super::planes::PlaneCovariance):
//!   tilt (a, b) and shift t at the centroid) propagated by a central-difference Jacobian
//!   of D and θ. For a near-parallel pair θ ≥ 0 is the length of the relative tilt, so its
//!   σ is the cone √(trace Σ_a + trace Σ_b), the expected RMS angle (like
//!   `direction_uncertainty_deg` for v).
//! - direction: the calibration's cone σ_v (`direction_uncertainty_deg`, the RMS angle
//!   error of v) read as an isotropic 2×2 tangent covariance (σ_v²/2) I. Four sigma points
//!   v± = cos s·v ± sin s·e_k (s = σ_v/√2, e₁ ⟂ e₂ ⟂ v) re-assemble the cloud, every plane
//!   is refitted on its own inliers, and σ² = Σ_k ((m(v₊ₖ) − m(v₋ₖ))/2)² (for a
//!   near-parallel angle, of the relative tilt vector). Since a change of v shears the
//!   cloud linearly (X ↦ X + (X_z/v_z) δv), this is exact to first order and independent
//!   of the choice of e₁, e₂.

use nalgebra::{Point2, Point3, Vector3};

use super::assemble::{PlacedReturn, Placement, PlacementError, placed_at_stops, placed_returns};
use super::planes::{self, PlaneError, PlaneFit, PlaneOptions};
use crate::model::{Session, Stop};

/// Planes within this angle of parallel (or antiparallel) get a separation, degrees.
pub const PARALLEL_TOLERANCE_DEG: f64 = 5.0;

/// Central-difference steps of the fit Jacobian: tilt (rad) and shift (mm).
const TILT_STEP_RAD: f64 = 1e-6;
const SHIFT_STEP_MM: f64 = 1e-4;

/// A 1-sigma uncertainty and where it comes from.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sigma {
    /// From the plane fits (residual noise).
    pub fit: f64,
    /// From the 1-sigma cone of the rail direction v.
    pub direction: f64,
}

impl Sigma {
    /// Both contributions in quadrature.
    pub fn total(&self) -> f64 {
        self.fit.hypot(self.direction)
    }
}

/// What one pair of planes measures.
#[derive(Debug, Clone, PartialEq)]
pub struct PairMeasurement {
    /// Index of the first plane (a < b).
    pub a: usize,
    /// Index of the second plane.
    pub b: usize,
    /// Angle between the normals, degrees in [0, 180].
    pub angle_deg: f64,
    /// Its 1-sigma uncertainty, degrees.
    pub angle_sigma_deg: Sigma,
    /// Mean separation of near-parallel planes, mm; `None` otherwise.
    pub distance_mm: Option<f64>,
    /// Its 1-sigma uncertainty, mm.
    pub distance_sigma_mm: Option<Sigma>,
}

/// Angle between two unit normals, radians in [0, π].
pub fn angle_between_rad(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

/// Whether an angle between normals (degrees) is within [`PARALLEL_TOLERANCE_DEG`] of 0°
/// or 180°.
pub fn is_near_parallel(angle_deg: f64) -> bool {
    angle_deg <= PARALLEL_TOLERANCE_DEG || angle_deg >= 180.0 - PARALLEL_TOLERANCE_DEG
}

/// D = ½ (|n_b·(c_a − c_b)| + |n_a·(c_b − c_a)|): mean separation (module docs), mm.
pub fn separation_mm(a: &PlaneFit, b: &PlaneFit) -> f64 {
    separation_of(&a.normal, &a.centroid_mm, &b.normal, &b.centroid_mm)
}

fn separation_of(na: &Vector3<f64>, ca: &Point3<f64>, nb: &Vector3<f64>, cb: &Point3<f64>) -> f64 {
    let d = ca - cb;
    0.5 * (nb.dot(&d).abs() + na.dot(&d).abs())
}

/// The relative tilt of near-parallel normals: n_a − s n_b with s the sign of n_a·n_b.
fn relative_tilt(a: &Vector3<f64>, b: &Vector3<f64>) -> Vector3<f64> {
    let s = if a.dot(b) >= 0.0 { 1.0 } else { -1.0 };
    a - b * s
}

/// A plane moved by parameter `k` (0, 1: tilt along e₁, e₂; 2: shift along n) by `h`.
fn perturbed(p: &PlaneFit, k: usize, h: f64) -> (Vector3<f64>, Point3<f64>) {
    let [e1, e2] = p.covariance.tangent_basis;
    match k {
        0 => ((p.normal + e1 * h).normalize(), p.centroid_mm),
        1 => ((p.normal + e2 * h).normalize(), p.centroid_mm),
        _ => (p.normal, p.centroid_mm + p.normal * h),
    }
}

/// A function of two planes given by (normal, point): n_a, c_a, n_b, c_b.
type PairFn = dyn Fn(&Vector3<f64>, &Point3<f64>, &Vector3<f64>, &Point3<f64>) -> f64;

/// Variance of f(plane a, plane b) from the fit covariances, by central differences.
fn fit_variance(a: &PlaneFit, b: &PlaneFit, f: &PairFn) -> f64 {
    let mut var = 0.0;
    for (which, p) in [a, b].into_iter().enumerate() {
        let mut g = [0.0; 3];
        for (k, gk) in g.iter_mut().enumerate() {
            let h = if k < 2 { TILT_STEP_RAD } else { SHIFT_STEP_MM };
            let (np, cp) = perturbed(p, k, h);
            let (nm, cm) = perturbed(p, k, -h);
            let (fp, fm) = if which == 0 {
                (
                    f(&np, &cp, &b.normal, &b.centroid_mm),
                    f(&nm, &cm, &b.normal, &b.centroid_mm),
                )
            } else {
                (
                    f(&a.normal, &a.centroid_mm, &np, &cp),
                    f(&a.normal, &a.centroid_mm, &nm, &cm),
                )
            };
            *gk = (fp - fm) / (2.0 * h);
        }
        let c = &p.covariance;
        let t = c.normal_tangent;
        var += g[0] * g[0] * t[(0, 0)]
            + 2.0 * g[0] * g[1] * t[(0, 1)]
            + g[1] * g[1] * t[(1, 1)]
            + g[2] * g[2] * c.centroid_shift_var_mm2;
    }
    var.max(0.0)
}

/// Angle and (for near-parallel pairs) separation of two planes, with the fit-only
/// uncertainty (`direction` contributions 0).
pub fn measure_pair(a_index: usize, a: &PlaneFit, b_index: usize, b: &PlaneFit) -> PairMeasurement {
    let angle_deg = angle_between_rad(&a.normal, &b.normal).to_degrees();
    let parallel = is_near_parallel(angle_deg);
    let angle_fit = if parallel {
        (a.covariance.normal_tangent.trace() + b.covariance.normal_tangent.trace())
            .max(0.0)
            .sqrt()
            .to_degrees()
    } else {
        fit_variance(a, b, &|na, _, nb, _| angle_between_rad(na, nb))
            .sqrt()
            .to_degrees()
    };
    let (distance_mm, distance_sigma_mm) = if parallel {
        let sigma = fit_variance(a, b, &separation_of).sqrt();
        (
            Some(separation_mm(a, b)),
            Some(Sigma {
                fit: sigma,
                direction: 0.0,
            }),
        )
    } else {
        (None, None)
    };
    PairMeasurement {
        a: a_index,
        b: b_index,
        angle_deg,
        angle_sigma_deg: Sigma {
            fit: angle_fit,
            direction: 0.0,
        },
        distance_mm,
        distance_sigma_mm,
    }
}

/// Every pair (a < b) of `planes`, fit-only uncertainty (see [`measure_pair`]).
pub fn measure_pairs(planes: &[PlaneFit]) -> Vec<PairMeasurement> {
    let mut out = Vec::new();
    for (i, a) in planes.iter().enumerate() {
        for (j, b) in planes.iter().enumerate().skip(i + 1) {
            out.push(measure_pair(i, a, j, b));
        }
    }
    out
}

/// Where the true plane n·X = d appears in a cloud assembled with the direction `used_v`
/// when the rail really moves along `true_v` (both unit, `true_v.z` ≠ 0): a return at X
/// (X_z = d_k v_z) is placed at X' = A X with A = I + (v_used − v_true) e_zᵀ / v_true,z, a
/// shear, so the plane becomes (A⁻ᵀ n)·X' = d, normalised. `None` when A is singular.
/// This predicts the distortion of an uncalibrated (v = (0, 0, 1)) measurement exactly.
pub fn plane_seen_with_direction(
    normal: &Vector3<f64>,
    offset_mm: f64,
    true_v: &Vector3<f64>,
    used_v: &Vector3<f64>,
) -> Option<(Vector3<f64>, f64)> {
    if true_v.z == 0.0 {
        return None;
    }
    let a = nalgebra::Matrix3::identity() + (used_v - true_v) * Vector3::z().transpose() / true_v.z;
    let m = a.try_inverse()?.transpose() * normal;
    let len = m.norm();
    (len.is_finite() && len > 0.0).then(|| (m / len, offset_mm / len))
}

/// The four sigma points of an isotropic cone σ (radians) around unit `v`:
/// cos s·v ± sin s·e_k, s = σ/√2, for the two unit e_k ⟂ v.
pub fn direction_sigma_points(v: &Vector3<f64>, sigma_rad: f64) -> [Vector3<f64>; 4] {
    let v = v.normalize();
    let helper = if v.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = v.cross(&helper).normalize();
    let e2 = v.cross(&e1);
    let s = sigma_rad / std::f64::consts::SQRT_2;
    let (sn, cs) = s.sin_cos();
    [
        v * cs + e1 * sn,
        v * cs - e1 * sn,
        v * cs + e2 * sn,
        v * cs - e2 * sn,
    ]
}

/// Every valid return of a session as the rail sees it: in-plane point and travel per
/// return, so the cloud can be re-assembled with any direction. Point i is point i of
/// [`super::assemble::assemble`] for the same stops.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RailCloud {
    /// (ρ cos θ, ρ sin θ) in the return's own lidar plane, mm.
    pub plane_mm: Vec<Point2<f64>>,
    /// d_i of the return (its stop's d_k in a stop-and-go session), mm.
    pub travel_mm: Vec<f64>,
    /// Index of the return's stop.
    pub stop_index: Vec<usize>,
}

impl RailCloud {
    /// The valid returns of stop-and-go `stops` (the same selection and order as
    /// [`super::assemble::assemble`]).
    pub fn from_stops(stops: &[Stop]) -> RailCloud {
        RailCloud::from_placed(placed_at_stops(stops))
    }

    /// The valid returns of `session` placed by `placement` (a continuous sweep with its
    /// track and the calibration's time offset, [`super::assemble::Placement`]).
    ///
    /// # Errors
    /// As [`super::assemble::placed_returns`].
    pub fn from_session(
        session: &Session,
        placement: &Placement<'_>,
    ) -> Result<RailCloud, PlacementError> {
        Ok(RailCloud::from_placed(placed_returns(
            &session.stops,
            placement,
        )?))
    }

    fn from_placed(returns: Vec<PlacedReturn>) -> RailCloud {
        let mut c = RailCloud::default();
        for r in returns {
            c.plane_mm.push(r.plane_mm);
            c.travel_mm.push(r.travel_mm);
            c.stop_index.push(r.stop_index);
        }
        c
    }

    /// Number of returns.
    pub fn len(&self) -> usize {
        self.plane_mm.len()
    }

    /// Whether there are no returns.
    pub fn is_empty(&self) -> bool {
        self.plane_mm.is_empty()
    }

    /// The cloud in the frame of stop 0 with direction `v` (eq. 8).
    pub fn assemble(&self, v: &Vector3<f64>) -> Vec<Point3<f64>> {
        self.plane_mm
            .iter()
            .zip(&self.travel_mm)
            .map(|(p, &d)| Point3::new(p.x + d * v.x, p.y + d * v.y, d * v.z))
            .collect()
    }

    /// The lidar position d_k·v of every return's stop, in frame 0 (eq. 2).
    pub fn sensors_mm(&self, v: &Vector3<f64>) -> Vec<Point3<f64>> {
        self.travel_mm
            .iter()
            .map(|&d| Point3::from(v * d))
            .collect()
    }

    /// Mean lidar position (d̄·v) over the returns `indices`: the side they were seen from.
    pub fn mean_sensor_mm(&self, indices: &[usize], v: &Vector3<f64>) -> Point3<f64> {
        let sum: f64 = indices.iter().filter_map(|&i| self.travel_mm.get(i)).sum();
        Point3::from(v * (sum / indices.len().max(1) as f64))
    }
}

/// Options of [`measure_cloud`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MeasureOptions {
    /// Plane extraction.
    pub planes: PlaneOptions,
    /// 1-sigma cone of v, degrees (the calibration's `direction_uncertainty_deg`; 0 leaves
    /// the direction contribution out).
    pub direction_sigma_deg: f64,
}

/// The planes found in a cloud and what they measure.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// The unit rail direction the cloud was assembled with.
    pub direction: Vector3<f64>,
    /// Its 1-sigma cone, degrees.
    pub direction_sigma_deg: f64,
    /// Returns in the cloud.
    pub points: usize,
    /// The planes, largest first, normals out of their scanned side.
    pub planes: Vec<PlaneFit>,
    /// Every pair of planes, with both uncertainty contributions.
    pub pairs: Vec<PairMeasurement>,
}

/// Why a measurement could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeasureError {
    /// The direction is zero or not finite.
    #[error("the rail direction {0:?} is zero or not finite")]
    BadDirection([f64; 3]),
    /// The direction's sigma is negative or not finite.
    #[error("the direction uncertainty {0}° is negative or not finite")]
    BadSigma(f64),
    /// The session has no valid returns.
    #[error("no valid returns to measure")]
    NoPoints,
    /// No plane was found.
    #[error("no plane found among {0} returns")]
    NoPlanes(usize),
    /// A plane could not be fitted.
    #[error(transparent)]
    Plane(#[from] PlaneError),
}

/// Assembles `stops` with `direction` and measures them ([`measure_cloud`]).
///
/// # Errors
/// As [`measure_cloud`].
pub fn measure_stops(
    stops: &[Stop],
    direction: &Vector3<f64>,
    opts: &MeasureOptions,
) -> Result<Measurement, MeasureError> {
    measure_cloud(&RailCloud::from_stops(stops), direction, opts)
}

/// Assembles `cloud` with `direction`, extracts its planes with the beam of every return
/// ([`planes::extract_planes_seen_from`]),
/// points every normal toward the mean lidar position of the returns that saw the plane
/// (out of the visible side), and measures every pair with both uncertainty contributions
/// (module docs).
///
/// # Errors
/// A bad direction or sigma, an empty cloud, or no plane found.
pub fn measure_cloud(
    cloud: &RailCloud,
    direction: &Vector3<f64>,
    opts: &MeasureOptions,
) -> Result<Measurement, MeasureError> {
    let n = direction.norm();
    if !(n.is_finite() && n > 0.0) {
        return Err(MeasureError::BadDirection([
            direction.x,
            direction.y,
            direction.z,
        ]));
    }
    let sigma_deg = opts.direction_sigma_deg;
    if !(sigma_deg.is_finite() && sigma_deg >= 0.0) {
        return Err(MeasureError::BadSigma(sigma_deg));
    }
    if cloud.is_empty() {
        return Err(MeasureError::NoPoints);
    }
    let v = direction / n;
    let points = cloud.assemble(&v);
    let sensors = cloud.sensors_mm(&v);
    let mut found = planes::extract_planes_seen_from(&points, &sensors, &opts.planes)?;
    if found.is_empty() {
        return Err(MeasureError::NoPlanes(points.len()));
    }
    for p in &mut found {
        let eye = cloud.mean_sensor_mm(&p.inliers, &v);
        p.orient_toward(&eye);
    }
    let mut pairs = measure_pairs(&found);
    if sigma_deg > 0.0 {
        let shifted: Vec<Vec<PlaneFit>> = direction_sigma_points(&v, sigma_deg.to_radians())
            .iter()
            .map(|w| {
                let moved = cloud.assemble(w);
                found
                    .iter()
                    .map(|p| planes::refit_plane(&moved, p))
                    .collect::<Result<Vec<_>, _>>()
            })
            .collect::<Result<_, _>>()?;
        for pair in &mut pairs {
            let (a, b) = (pair.a, pair.b);
            let parallel = pair.distance_mm.is_some();
            let mut var_angle = 0.0;
            let mut var_dist = 0.0;
            for k in 0..2 {
                let (p, m) = (&shifted[2 * k], &shifted[2 * k + 1]);
                if parallel {
                    let dt = (relative_tilt(&p[a].normal, &p[b].normal)
                        - relative_tilt(&m[a].normal, &m[b].normal))
                        * 0.5;
                    var_angle += dt.norm_squared();
                    let dd = 0.5 * (separation_mm(&p[a], &p[b]) - separation_mm(&m[a], &m[b]));
                    var_dist += dd * dd;
                } else {
                    let da = 0.5
                        * (angle_between_rad(&p[a].normal, &p[b].normal)
                            - angle_between_rad(&m[a].normal, &m[b].normal));
                    var_angle += da * da;
                }
            }
            pair.angle_sigma_deg.direction = var_angle.sqrt().to_degrees();
            if let Some(s) = &mut pair.distance_sigma_mm {
                s.direction = var_dist.sqrt();
            }
        }
    }
    Ok(Measurement {
        direction: v,
        direction_sigma_deg: sigma_deg,
        points: points.len(),
        planes: found,
        pairs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigma_points_lie_on_the_cone_and_are_orthogonal_pairs() {
        let v = Vector3::new(0.064, -0.0778, 0.9949).normalize();
        let s = 0.2f64.to_radians();
        let pts = direction_sigma_points(&v, s);
        for w in &pts {
            assert!((w.norm() - 1.0).abs() < 1e-12);
            let a = angle_between_rad(w, &v);
            assert!((a - s / std::f64::consts::SQRT_2).abs() < 1e-12, "{a}");
        }
        let d1 = pts[0] - pts[1];
        let d2 = pts[2] - pts[3];
        assert!(d1.dot(&d2).abs() < 1e-15);
        assert!(d1.dot(&v).abs() < 1e-15);
    }

    #[test]
    fn parallel_tolerance_applies_to_both_signs() {
        assert!(is_near_parallel(0.0) && is_near_parallel(4.9) && is_near_parallel(175.5));
        assert!(!is_near_parallel(5.1) && !is_near_parallel(90.0) && !is_near_parallel(174.0));
    }
}
