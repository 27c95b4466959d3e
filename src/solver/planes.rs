//! Planes in a point cloud: one least-squares plane through given points ([`fit_plane`],
//! [`fit_plane_indexed`]) and the dominant planes of a whole cloud ([`extract_planes`]).
//!
//! # Model
//! A plane is n·X = d with unit normal n (`normal`) and offset d (`offset_mm`), X in the
//! frame of stop 0 (mm). The fit is total least squares: with the centroid c and the
//! scatter matrix S = Σ (pᵢ − c)(pᵢ − c)ᵀ of eigenvalues λ₁ ≥ λ₂ ≥ λ₃ and unit eigenvectors
//! e₁, e₂, n, the plane passes through c with normal n (the direction of least spread) and
//! its residuals rᵢ = n·pᵢ − d have Σ rᵢ² = λ₃.
//!
//! # Uncertainty
//! With independent residuals of variance σ² estimated as σ̂² = λ₃/(N − 3), first-order
//! perturbation of the eigenvector gives the normal's tilt n ≈ n̂ + a e₁ + b e₂ with
//! var a = σ̂² λ₁/(λ₁ − λ₃)², var b = σ̂² λ₂/(λ₂ − λ₃)², uncorrelated, and uncorrelated with
//! the plane's shift t along n at the centroid, var t = σ̂²/N ([`PlaneCovariance`]). The
//! offset d = n·c then has var d = var t + (e₁·c)² var a + (e₂·c)² var b.
//!
//! # Orientation
//! The sign of n is a convention: [`fit_plane`] and [`extract_planes`] point n toward the
//! origin of frame 0 (d ≤ 0); [`PlaneFit::orient_toward`] points it toward any viewpoint.
//! `crate::solver::measure` points each plane toward the mean lidar position of the stops
//! that saw it, i.e. out of the visible side of the surface (for a box: the outward normal
//! of every scanned face, and "up" for the table and the box top).
//!
//! # Extraction
//! [`extract_planes`] finds planes one after another, largest first, and removes each
//! plane's points before looking for the next:
//! 1. Hypotheses (deterministic RANSAC, `ChaCha20Rng` seeded with [`PlaneOptions::seed`]):
//!    three points from one cell of a grid of [`PlaneOptions::neighbourhood_mm`] (local
//!    sampling: the three points of a hypothesis almost always lie on one surface, so small
//!    planes are found in few tries), rejected when nearly collinear (a scan line). Each is
//!    scored by the number of points within the band [`PlaneOptions::distance_threshold_mm`]
//!    among at most [`PlaneOptions::sample_size`] points drawn from the remaining ones.
//! 2. Refinement on all remaining points: select the points within the band, refit by least
//!    squares, and (with [`PlaneOptions::adaptive_band`]) narrow the band to 3σ̂ with σ̂ the
//!    robust scale (1.4826 × median |r|) of the residuals within the maximal band, until
//!    the selection no longer changes. A noise-free cloud thus ends with a band of
//!    micrometres and edge points of neighbouring faces drop out.
//! 3. Guard against one plane swallowing two parallel layers (a sheet on a table): the
//!    residuals are split in two by 1-D 2-means; when both parts hold ≥ 10 % of the points
//!    and their means lie more than 4 pooled standard deviations apart (a Gaussian gives
//!    2.65, a uniform band 3.46), only the larger part is kept and refined again. Layers
//!    closer than about 4σ of the noise cannot be told apart and are fitted as one.
//! 4. Checks: at least [`PlaneOptions::min_inliers`] points (and
//!    [`PlaneOptions::min_fraction`] of the cloud), else extraction ends. A candidate is
//!    discarded (and its points removed) when it is not a surface: an in-plane spread below
//!    [`MIN_ASPECT`] times its thickness (a scan line, a thin rod); within
//!    [`PlaneOptions::min_angle_from_scan_planes_deg`] of the scan planes z = const (one
//!    scan and its neighbours; hypotheses that close are not even scored); or curved, when
//!    a quadratic trend explains more than [`PlaneOptions::max_curvature_r2`] of its
//!    residual variance ([`curvature_r2`]: a gently curved surface), or when its residuals
//!    fill the band almost uniformly, RMS above [`MAX_RMS_TO_BAND`] of the band (a ring or
//!    strip cut from the ball or a pole, scattered points; noise about a plane, cut at
//!    3σ̂, gives 0.33). A lidar much noisier than the band assumes fails this test: give
//!    it its own band ([`band_for_noise_mm`]).
//! 5. The points within 4σ̂ of the plane are removed from the remaining ones.
//!
//! After extraction the memberships are decided again over the whole cloud (the order of
//! extraction would otherwise leave each plane without the strip its predecessors took):
//! every plane takes the points within its band and within the in-plane rectangle of its
//! extraction inliers grown by 10 mm (not what else its infinite plane cuts), except the points of its edges with the
//! planes it meets at more than [`EDGE_ANGLE_DEG`] (the strips along the box's edges, which
//! belong to one face or the other) and the points nearer a near-parallel plane; every
//! plane is refitted on its points and the planes are sorted by inlier count. Which points
//! are "of an edge" must not depend on their noise, or the selection biases the fit: with
//! the lidar position of every point ([`extract_planes_seen_from`]) it is decided by the
//! beam alone (the beam meets the two planes close together, within the bands divided by
//! the incidence cosines); without ([`extract_planes`]), by the point's distance from the
//! other plane. The checks of step 4 are applied again to the refitted planes.
//!
//! Coplanar patches that are not connected (the table to the left and the right of the box)
//! are one plane, on purpose: they are one physical surface to measure against.

use std::collections::HashMap;

use nalgebra::{Matrix2, Matrix3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

/// Smallest band a plane's inliers are selected with, mm (noise-free clouds).
pub const MIN_BAND_MM: f64 = 1e-6;

/// Smallest ratio of the in-plane spread (√λ₂) to the thickness (√λ₃) of a plane.
pub const MIN_ASPECT: f64 = 5.0;

/// Largest RMS residual as a share of the band: Gaussian noise cut at 3σ gives 0.33, a
/// band filled uniformly (a strip of a curved surface, scattered points) 0.58.
pub const MAX_RMS_TO_BAND: f64 = 0.45;

/// Planes meeting at more than this angle share an edge whose points are dropped from both.
pub const EDGE_ANGLE_DEG: f64 = 10.0;

/// Band in units of the robust residual scale σ̂ (adaptive selection).
const BAND_SIGMAS: f64 = 3.0;

/// Points within this many σ̂ of a found plane are removed before the next search.
const REMOVE_SIGMAS: f64 = 4.0;

/// Median absolute deviation to σ for a Gaussian.
const MAD_TO_SIGMA: f64 = 1.4826;

/// Refinement passes (select, refit, narrow) at most.
const REFINE_PASSES: usize = 24;

/// Layer guard: smallest share of either part, and the separation in pooled σ.
const LAYER_MIN_SHARE: f64 = 0.10;
const LAYER_SEPARATION: f64 = 4.0;

/// Tries to draw a non-degenerate triple, per hypothesis.
const DRAW_TRIES: usize = 20;

/// A plane fitted to points.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneFit {
    /// Unit normal n (see the module docs for its sign).
    pub normal: Vector3<f64>,
    /// d in n·X = d, mm.
    pub offset_mm: f64,
    /// Centroid of the inliers, mm (on the plane).
    pub centroid_mm: Point3<f64>,
    /// Indices of the points the plane was fitted to, ascending.
    pub inliers: Vec<usize>,
    /// RMS of the residuals n·p − d over the inliers, mm.
    pub rms_mm: f64,
    /// Half-width of the band the inliers were selected with, mm (for [`fit_plane`] the
    /// largest |residual|).
    pub band_mm: f64,
    /// RMS spread of the inliers along the two in-plane axes (√(λ₁/N), √(λ₂/N)), mm.
    pub spread_mm: [f64; 2],
    /// Uncertainty of the plane from its residuals.
    pub covariance: PlaneCovariance,
}

/// Uncertainty of a fitted plane (first order, see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneCovariance {
    /// In-plane unit axes e₁ (largest spread) and e₂, orthogonal to the normal.
    pub tangent_basis: [Vector3<f64>; 2],
    /// Covariance of the normal's tilt (a, b) along (e₁, e₂), rad².
    pub normal_tangent: Matrix2<f64>,
    /// Variance of the plane's position along its normal at the centroid, mm².
    pub centroid_shift_var_mm2: f64,
    /// σ̂² = λ₃/(N − 3), mm².
    pub residual_variance_mm2: f64,
}

impl PlaneCovariance {
    /// 1-sigma cone of the normal, degrees: √trace of the tilt covariance.
    pub fn normal_sigma_deg(&self) -> f64 {
        self.normal_tangent.trace().max(0.0).sqrt().to_degrees()
    }

    /// Variance of the offset d = n·c of a plane through `centroid_mm`, mm².
    pub fn offset_var_mm2(&self, centroid_mm: &Point3<f64>) -> f64 {
        let c = centroid_mm.coords;
        let g =
            nalgebra::Vector2::new(self.tangent_basis[0].dot(&c), self.tangent_basis[1].dot(&c));
        self.centroid_shift_var_mm2 + (g.transpose() * self.normal_tangent * g)[(0, 0)]
    }
}

impl PlaneFit {
    /// Signed distance of `p` from the plane along the normal, mm.
    pub fn signed_distance_mm(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset_mm
    }

    /// 1-sigma uncertainty of the offset d, mm.
    pub fn offset_sigma_mm(&self) -> f64 {
        self.covariance
            .offset_var_mm2(&self.centroid_mm)
            .max(0.0)
            .sqrt()
    }

    /// Flips the normal (and offset) so that `viewpoint_mm` is on the positive side; a
    /// viewpoint on the plane leaves it as it is.
    pub fn orient_toward(&mut self, viewpoint_mm: &Point3<f64>) {
        if self.signed_distance_mm(viewpoint_mm) < 0.0 {
            self.flip();
        }
    }

    /// Reverses the normal: n → −n, d → −d (the tilt basis follows).
    pub fn flip(&mut self) {
        self.normal = -self.normal;
        self.offset_mm = -self.offset_mm;
        // Keep (e₁, e₂, n) right-handed; the tilt covariance is unchanged by e₂ → −e₂
        // up to the sign of its off-diagonal term.
        self.covariance.tangent_basis[1] = -self.covariance.tangent_basis[1];
        self.covariance.normal_tangent[(0, 1)] = -self.covariance.normal_tangent[(0, 1)];
        self.covariance.normal_tangent[(1, 0)] = -self.covariance.normal_tangent[(1, 0)];
    }
}

/// Why a plane could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlaneError {
    /// Fewer than 4 points (a residual variance needs N > 3).
    #[error("{0} points cannot determine a plane and its uncertainty (need at least 4)")]
    TooFewPoints(usize),
    /// A coordinate is NaN or infinite.
    #[error("point {0} is not finite")]
    NonFinite(usize),
    /// An index is out of range.
    #[error("point index {index} is out of range (the cloud has {len} points)")]
    BadIndex {
        /// The index.
        index: usize,
        /// The cloud's size.
        len: usize,
    },
    /// The sensor positions do not match the points one to one.
    #[error("{sensors} sensor positions for {points} points")]
    SensorCount {
        /// Sensor positions given.
        sensors: usize,
        /// Points given.
        points: usize,
    },
    /// The points are collinear or coincident: no unique plane.
    #[error("the points are collinear or coincident (in-plane spread {spread_mm:.3e} mm)")]
    Degenerate {
        /// √(λ₂/N), mm.
        spread_mm: f64,
    },
}

/// Options of [`extract_planes`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneOptions {
    /// Most planes to extract. Default: 8.
    pub max_planes: usize,
    /// Largest half-width of the inlier band, mm: the RANSAC score band and the cap of the
    /// adaptive band. Default: 2.5 (≈ 3σ of the Delta-2's 0.8 mm range noise along a
    /// surface normal, plus its 0.25 mm quantisation); see [`band_for_noise_mm`].
    pub distance_threshold_mm: f64,
    /// Narrow each plane's band to 3σ̂ of its own residuals. Default: true.
    pub adaptive_band: bool,
    /// Smallest plane, points. Default: 100.
    pub min_inliers: usize,
    /// Smallest plane as a fraction of the cloud. Default: 0.001.
    pub min_fraction: f64,
    /// RANSAC hypotheses per plane. Default: 400.
    pub iterations: usize,
    /// Points a hypothesis is scored on (a seeded sample of the remaining ones). Default:
    /// 20 000.
    pub sample_size: usize,
    /// Cell size of the local-sampling grid, mm. Default: 80.
    pub neighbourhood_mm: f64,
    /// Smallest angle between a plane and the scan planes, degrees. Every scan of a rail
    /// cloud lies in a plane z = const of frame 0, so one scan (or a few neighbouring ones)
    /// is exactly planar without being a surface; a real surface that close to a scan plane
    /// is only ever seen at grazing incidence (cos ι ≤ sin of this angle). Set 0 for
    /// clouds of another origin. Default: 10.
    pub min_angle_from_scan_planes_deg: f64,
    /// Largest share of the residual variance a quadratic trend over the plane may explain
    /// (R² of r ≈ quadratic(u, v) in in-plane coordinates) before the candidate is taken for
    /// a curved surface (a tangent strip of a ball or a pole) and discarded. Default: 0.5.
    pub max_curvature_r2: f64,
    /// Seed of the RANSAC generator. Default: 1.
    pub seed: u64,
}

impl Default for PlaneOptions {
    fn default() -> Self {
        PlaneOptions {
            max_planes: 8,
            distance_threshold_mm: band_for_noise_mm(0.8, 0.25),
            adaptive_band: true,
            min_inliers: 100,
            min_fraction: 0.001,
            iterations: 400,
            sample_size: 20_000,
            neighbourhood_mm: 80.0,
            min_angle_from_scan_planes_deg: 10.0,
            max_curvature_r2: 0.5,
            seed: 1,
        }
    }
}

/// The inlier band for a lidar of range noise σ₀ and quantisation q: 3σ₀ + q, mm. (Along
/// a surface normal the range noise σ₀/cos ι becomes σ₀, whatever the incidence.)
pub fn band_for_noise_mm(sigma_mm: f64, quantisation_mm: f64) -> f64 {
    3.0 * sigma_mm + quantisation_mm
}

/// Least-squares plane through all of `points`; the normal points toward the origin of
/// frame 0 (d ≤ 0).
///
/// ```
/// use nalgebra::Point3;
/// use railcal::solver::planes::fit_plane;
///
/// let pts: Vec<Point3<f64>> = (0..50)
///     .map(|i| Point3::new((i % 10) as f64 * 10.0, (i / 10) as f64 * 10.0, 200.0))
///     .collect();
/// let plane = fit_plane(&pts).unwrap();
/// assert!((plane.normal.z + 1.0).abs() < 1e-12);
/// assert!((plane.offset_mm + 200.0).abs() < 1e-9);
/// assert_eq!(plane.inliers.len(), 50);
/// ```
///
/// # Errors
/// Fewer than 4 points, a non-finite coordinate, or collinear points.
pub fn fit_plane(points: &[Point3<f64>]) -> Result<PlaneFit, PlaneError> {
    let all: Vec<usize> = (0..points.len()).collect();
    fit_plane_indexed(points, &all)
}

/// Least-squares plane through `points[i]` for i in `indices` (a region picked in a view,
/// say); the normal points toward the origin of frame 0 (d ≤ 0). `inliers` holds the
/// indices, sorted and deduplicated.
///
/// # Errors
/// Fewer than 4 distinct points, an index out of range, a non-finite coordinate, or
/// collinear points.
pub fn fit_plane_indexed(
    points: &[Point3<f64>],
    indices: &[usize],
) -> Result<PlaneFit, PlaneError> {
    let mut idx = indices.to_vec();
    idx.sort_unstable();
    idx.dedup();
    for &i in &idx {
        let Some(p) = points.get(i) else {
            return Err(PlaneError::BadIndex {
                index: i,
                len: points.len(),
            });
        };
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
            return Err(PlaneError::NonFinite(i));
        }
    }
    let mut fit = lsq_plane(points, idx)?;
    fit.band_mm = fit
        .inliers
        .iter()
        .map(|&i| fit.signed_distance_mm(&points[i]).abs())
        .fold(0.0, f64::max);
    fit.orient_toward(&Point3::origin());
    Ok(fit)
}

/// The total-least-squares plane of `points[idx]` (idx sorted, valid, finite), not
/// oriented, `band_mm` 0.
fn lsq_plane(points: &[Point3<f64>], idx: Vec<usize>) -> Result<PlaneFit, PlaneError> {
    let n = idx.len();
    if n < 4 {
        return Err(PlaneError::TooFewPoints(n));
    }
    let mut sum = Vector3::zeros();
    for &i in &idx {
        sum += points[i].coords;
    }
    let c = Point3::from(sum / n as f64);
    let mut s = Matrix3::zeros();
    for &i in &idx {
        let q = points[i] - c;
        s += q * q.transpose();
    }
    let eig = s.symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let lam = order.map(|k| eig.eigenvalues[k].max(0.0));
    let e1: Vector3<f64> = eig.eigenvectors.column(order[0]).into();
    let mut normal: Vector3<f64> = eig.eigenvectors.column(order[2]).into();
    let spread = [(lam[0] / n as f64).sqrt(), (lam[1] / n as f64).sqrt()];
    // Collinear (or coincident) points: the second spread is at the level of the third.
    let scale = lam[0].max(f64::MIN_POSITIVE);
    if !(lam[1] > 1e-18 * scale && lam[1] > 4.0 * lam[2]) {
        return Err(PlaneError::Degenerate {
            spread_mm: spread[1],
        });
    }
    normal.normalize_mut();
    // A right-handed (e₁, e₂, n).
    let e1 = e1.normalize();
    let e2 = normal.cross(&e1).normalize();
    // The residual sum from the residuals themselves: λ₃ from the eigen-decomposition
    // carries an error of ~1e-16 λ₁, which would read as micrometres of noise.
    let ss: f64 = idx
        .iter()
        .map(|&i| normal.dot(&(points[i] - c)).powi(2))
        .sum();
    let lam = [lam[0], lam[1], ss];
    let sigma2 = ss / (n - 3) as f64;
    let var_a = sigma2 * lam[0] / (lam[0] - lam[2]).powi(2);
    let var_b = sigma2 * lam[1] / (lam[1] - lam[2]).powi(2);
    let offset_mm = normal.dot(&c.coords);
    Ok(PlaneFit {
        normal,
        offset_mm,
        centroid_mm: c,
        inliers: idx,
        rms_mm: (ss / n as f64).sqrt(),
        band_mm: 0.0,
        spread_mm: spread,
        covariance: PlaneCovariance {
            tangent_basis: [e1, e2],
            normal_tangent: Matrix2::new(var_a, 0.0, 0.0, var_b),
            centroid_shift_var_mm2: sigma2 / n as f64,
            residual_variance_mm2: sigma2,
        },
    })
}

/// Refits `plane` on its own inliers of `points` (the same indices): used to follow a
/// plane when the cloud moves (e.g. re-assembled with another rail direction). The normal
/// keeps the side of `plane.normal`; `band_mm` is kept.
///
/// # Errors
/// As [`fit_plane_indexed`].
pub fn refit_plane(points: &[Point3<f64>], plane: &PlaneFit) -> Result<PlaneFit, PlaneError> {
    let mut fit = lsq_plane(points, plane.inliers.clone())?;
    fit.band_mm = plane.band_mm;
    if fit.normal.dot(&plane.normal) < 0.0 {
        fit.flip();
    }
    Ok(fit)
}

/// A plane hypothesis: unit normal and offset.
#[derive(Debug, Clone, Copy)]
struct Hyp {
    normal: Vector3<f64>,
    offset_mm: f64,
}

impl Hyp {
    fn distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset_mm
    }
    fn of(fit: &PlaneFit) -> Hyp {
        Hyp {
            normal: fit.normal,
            offset_mm: fit.offset_mm,
        }
    }
}

fn median_abs(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, |a, b| a.abs().total_cmp(&b.abs()));
    m.abs()
}

/// 1-D 2-means split of residuals: `Some(threshold)` when they form two well separated
/// layers (see the module docs), with the larger part below the threshold when `lower`.
fn layer_split(residuals: &[f64]) -> Option<(f64, bool)> {
    let n = residuals.len();
    if n < 20 {
        return None;
    }
    let mut r = residuals.to_vec();
    r.sort_by(f64::total_cmp);
    let mut prefix = Vec::with_capacity(n + 1);
    let mut prefix2 = Vec::with_capacity(n + 1);
    let (mut s, mut s2) = (0.0, 0.0);
    prefix.push(0.0);
    prefix2.push(0.0);
    for &x in &r {
        s += x;
        s2 += x * x;
        prefix.push(s);
        prefix2.push(s2);
    }
    let min_part = ((n as f64 * LAYER_MIN_SHARE).ceil() as usize).max(5);
    let mut best: Option<(f64, usize)> = None;
    for k in min_part..=(n - min_part) {
        let (m1, m2) = (k as f64, (n - k) as f64);
        let ss1 = prefix2[k] - prefix[k] * prefix[k] / m1;
        let ss2 = (prefix2[n] - prefix2[k]) - (prefix[n] - prefix[k]).powi(2) / m2;
        let within = ss1 + ss2;
        if best.is_none_or(|(w, _)| within < w) {
            best = Some((within, k));
        }
    }
    let (within, k) = best?;
    let mean1 = prefix[k] / k as f64;
    let mean2 = (prefix[n] - prefix[k]) / (n - k) as f64;
    let pooled = (within / n as f64).max(0.0).sqrt();
    if mean2 - mean1 > LAYER_SEPARATION * pooled.max(f64::MIN_POSITIVE) {
        let threshold = 0.5 * (r[k - 1] + r[k]);
        Some((threshold, k >= n - k))
    } else {
        None
    }
}

/// Select-refit-narrow on `candidates` from hypothesis `h`; returns the fit (its band set).
fn refine(
    points: &[Point3<f64>],
    candidates: &[usize],
    mut h: Hyp,
    opts: &PlaneOptions,
) -> Option<PlaneFit> {
    let cap = opts.distance_threshold_mm;
    let mut band = cap;
    let mut prev: Vec<usize> = Vec::new();
    let mut fit: Option<PlaneFit> = None;
    let mut split_done = false;
    for _ in 0..REFINE_PASSES {
        let sel: Vec<usize> = candidates
            .iter()
            .copied()
            .filter(|&i| h.distance(&points[i]).abs() <= band)
            .collect();
        if sel == prev {
            break;
        }
        let mut f = lsq_plane(points, sel.clone()).ok()?;
        prev = sel;
        if !split_done {
            let res: Vec<f64> = f
                .inliers
                .iter()
                .map(|&i| f.signed_distance_mm(&points[i]))
                .collect();
            if let Some((t, lower)) = layer_split(&res) {
                split_done = true;
                let keep: Vec<usize> = f
                    .inliers
                    .iter()
                    .zip(&res)
                    .filter(|&(_, &r)| (r <= t) == lower)
                    .map(|(&i, _)| i)
                    .collect();
                f = lsq_plane(points, keep).ok()?;
                prev.clear();
            }
        }
        if opts.adaptive_band {
            let mut window: Vec<f64> = candidates
                .iter()
                .map(|&i| f.signed_distance_mm(&points[i]))
                .filter(|r| r.abs() <= cap)
                .collect();
            let sigma = MAD_TO_SIGMA * median_abs(&mut window);
            band = (BAND_SIGMAS * sigma).clamp(MIN_BAND_MM, cap);
        }
        h = Hyp::of(&f);
        f.band_mm = band;
        fit = Some(f);
    }
    // The last pass may have narrowed the band: select once more with it, so that every
    // inlier lies within `band_mm`.
    let f = fit?;
    let sel: Vec<usize> = candidates
        .iter()
        .copied()
        .filter(|&i| h.distance(&points[i]).abs() <= band)
        .collect();
    if sel == f.inliers {
        return Some(f);
    }
    let mut last = lsq_plane(points, sel).ok()?;
    last.band_mm = band;
    Some(last)
}

/// Largest |n_z| a plane may have ([`PlaneOptions::min_angle_from_scan_planes_deg`]).
fn max_abs_normal_z(opts: &PlaneOptions) -> f64 {
    let a = opts.min_angle_from_scan_planes_deg.clamp(0.0, 90.0);
    if a <= 0.0 {
        f64::INFINITY
    } else {
        a.to_radians().cos()
    }
}

/// R² of the least-squares quadratic r ≈ a u² + b uv + c v² + d u + e v + f of the
/// residuals over in-plane coordinates (u, v) along (e₁, e₂), scaled by the spreads: the
/// share of the residual variance explained by curvature. 0 for residuals without variance.
pub fn curvature_r2(points: &[Point3<f64>], plane: &PlaneFit) -> f64 {
    let [e1, e2] = plane.covariance.tangent_basis;
    let (s1, s2) = (plane.spread_mm[0].max(1e-12), plane.spread_mm[1].max(1e-12));
    let mut ata = nalgebra::SMatrix::<f64, 6, 6>::zeros();
    let mut atb = nalgebra::SVector::<f64, 6>::zeros();
    let (mut sum_r, mut sum_r2) = (0.0, 0.0);
    let n = plane.inliers.len();
    for &i in &plane.inliers {
        let q = points[i] - plane.centroid_mm;
        let (u, v) = (e1.dot(&q) / s1, e2.dot(&q) / s2);
        let r = plane.normal.dot(&q);
        let row = nalgebra::SVector::<f64, 6>::new(u * u, u * v, v * v, u, v, 1.0);
        ata += row * row.transpose();
        atb += row * r;
        sum_r += r;
        sum_r2 += r * r;
    }
    let total = sum_r2 - sum_r * sum_r / n.max(1) as f64;
    if total.is_nan() || total <= 1e-18 * n as f64 {
        return 0.0;
    }
    let Some(chol) = ata.cholesky() else {
        return 0.0;
    };
    let coef = chol.solve(&atb);
    // SS explained = b̂ᵀ Aᵀr − (Σr)²/n for a model with an intercept.
    let explained = coef.dot(&atb) - sum_r * sum_r / n as f64;
    (explained / total).clamp(0.0, 1.0)
}

/// A seeded sample of at most `k` of `items` (partial Fisher-Yates), in sampled order.
fn sample_indices(items: &[usize], k: usize, rng: &mut ChaCha20Rng) -> Vec<usize> {
    let mut v = items.to_vec();
    let k = k.min(v.len());
    for i in 0..k {
        let j = rng.random_range(i..v.len());
        v.swap(i, j);
    }
    v.truncate(k);
    v
}

fn cell_of(p: &Point3<f64>, size: f64) -> (i64, i64, i64) {
    // Saturating float-to-int casts; finite coordinates were checked.
    (
        (p.x / size).floor() as i64,
        (p.y / size).floor() as i64,
        (p.z / size).floor() as i64,
    )
}

/// The best RANSAC hypothesis on the remaining points, or `None` when no non-degenerate
/// triple could be drawn.
fn best_hypothesis(
    points: &[Point3<f64>],
    remaining: &[usize],
    opts: &PlaneOptions,
    rng: &mut ChaCha20Rng,
) -> Option<Hyp> {
    let cell = opts.neighbourhood_mm.max(1e-3);
    let mut grid: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
    for &i in remaining {
        grid.entry(cell_of(&points[i], cell)).or_default().push(i);
    }
    let scoring = sample_indices(remaining, opts.sample_size.max(1), rng);
    let min_area = (0.05 * cell).powi(2);
    let max_abs_nz = max_abs_normal_z(opts);
    let mut best: Option<(usize, Hyp)> = None;
    for _ in 0..opts.iterations.max(1) {
        let mut hyp = None;
        for _ in 0..DRAW_TRIES {
            let i1 = scoring[rng.random_range(0..scoring.len())];
            let p1 = points[i1];
            let Some(members) = grid.get(&cell_of(&p1, cell)) else {
                continue;
            };
            if members.len() < 3 {
                continue;
            }
            let p2 = points[members[rng.random_range(0..members.len())]];
            let p3 = points[members[rng.random_range(0..members.len())]];
            let cross = (p2 - p1).cross(&(p3 - p1));
            let area = cross.norm();
            if area < min_area {
                continue;
            }
            let normal = cross / area;
            if normal.z.abs() > max_abs_nz {
                continue;
            }
            hyp = Some(Hyp {
                normal,
                offset_mm: normal.dot(&p1.coords),
            });
            break;
        }
        let Some(h) = hyp else { continue };
        let score = scoring
            .iter()
            .filter(|&&i| h.distance(&points[i]).abs() <= opts.distance_threshold_mm)
            .count();
        if best.is_none_or(|(s, _)| score > s) {
            best = Some((score, h));
        }
    }
    best.map(|(_, h)| h)
}

/// The dominant planes of `points`, largest first (see the module docs for the method).
/// Normals point toward the origin of frame 0 (d ≤ 0). Deterministic for given options.
///
/// # Errors
/// A non-finite coordinate ([`PlaneError::NonFinite`]). Finding no plane is not an error:
/// the result is empty.
pub fn extract_planes(
    points: &[Point3<f64>],
    opts: &PlaneOptions,
) -> Result<Vec<PlaneFit>, PlaneError> {
    extract(points, None, opts)
}

/// [`extract_planes`] for a cloud whose every point `points[i]` was measured along a beam
/// from `sensors[i]` (the lidar position of its stop): the points of shared edges are
/// then told by their beams, which keeps the planes unbiased at grazing incidence (see
/// the module docs). Normals point toward the origin of frame 0 (d ≤ 0).
///
/// # Errors
/// A non-finite coordinate, or `sensors` not as long as `points`.
pub fn extract_planes_seen_from(
    points: &[Point3<f64>],
    sensors: &[Point3<f64>],
    opts: &PlaneOptions,
) -> Result<Vec<PlaneFit>, PlaneError> {
    if sensors.len() != points.len() {
        return Err(PlaneError::SensorCount {
            sensors: sensors.len(),
            points: points.len(),
        });
    }
    if let Some(i) = sensors
        .iter()
        .position(|p| !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()))
    {
        return Err(PlaneError::NonFinite(i));
    }
    extract(points, Some(sensors), opts)
}

fn extract(
    points: &[Point3<f64>],
    sensors: Option<&[Point3<f64>]>,
    opts: &PlaneOptions,
) -> Result<Vec<PlaneFit>, PlaneError> {
    if let Some(i) = points
        .iter()
        .position(|p| !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()))
    {
        return Err(PlaneError::NonFinite(i));
    }
    let min_inliers = opts
        .min_inliers
        .max((opts.min_fraction * points.len() as f64).ceil() as usize)
        .max(4);
    let mut rng = ChaCha20Rng::seed_from_u64(opts.seed);
    let mut remaining: Vec<usize> = (0..points.len()).collect();
    let mut found: Vec<PlaneFit> = Vec::new();
    let mut attempts = 0usize;
    while found.len() < opts.max_planes
        && remaining.len() >= min_inliers
        && attempts < 2 * opts.max_planes + 4
    {
        attempts += 1;
        let Some(h) = best_hypothesis(points, &remaining, opts, &mut rng) else {
            break;
        };
        let Some(fit) = refine(points, &remaining, h, opts) else {
            // No plane through this hypothesis (its points are degenerate): drop them.
            let before = remaining.len();
            remaining.retain(|&i| h.distance(&points[i]).abs() > opts.distance_threshold_mm);
            if remaining.len() == before {
                break;
            }
            continue;
        };
        if fit.inliers.len() < min_inliers {
            break;
        }
        let sigma = fit.band_mm / BAND_SIGMAS;
        let remove = (REMOVE_SIGMAS * sigma).max(fit.band_mm);
        let hyp = Hyp::of(&fit);
        let before = remaining.len();
        // The inliers lie within the band, so they go too; after a layer split the other
        // layer stays for a later search.
        remaining.retain(|&i| hyp.distance(&points[i]).abs() > remove);
        let accepted = accepted(points, &fit, opts);
        if remaining.len() == before {
            break;
        }
        if accepted {
            found.push(fit);
        }
    }
    Ok(finalize(points, sensors, found, opts))
}

/// Grazing floor f of the range-noise model (σ_ρ = σ₀/max(cos ι, f)) assumed by
/// [`beam_corrected`].
pub const GRAZING_FLOOR: f64 = 0.2;

/// ML iterations of [`beam_corrected`].
const ML_PASSES: usize = 4;

/// Largest weight of a return below the grazing floor in [`beam_corrected`]. The model
/// gives f²/cᵢ² (σ⊥ → 0 at grazing incidence), but trusting it lets a few grazing returns
/// carry a face and makes its fit unstable; 1 keeps unit weights (the correction step
/// still uses cᵢ clamped at f).
const MAX_ML_WEIGHT: f64 = 1.0;

/// The maximum-likelihood plane for range noise along the beams, from a least-squares
/// fit on the same inliers. A return is pᵢ = oᵢ + ρᵢuᵢ with an exact beam (oᵢ, uᵢ) and a
/// range error of σ_ρ = σ₀/max(|cᵢ|, f), cᵢ = n·uᵢ, f = [`GRAZING_FLOOR`]; its residual
/// n·pᵢ − d = cᵢ·(range error) then has σ⊥ = σ₀ |cᵢ|/max(|cᵢ|, f), and
/// −log L = Σ wᵢ (n·pᵢ − d)²/(2σ₀²) − Σ log max(|cᵢ|, f) + const, wᵢ = max(1, f²/cᵢ²)
/// (capped at [`MAX_ML_WEIGHT`], so unit weights in practice).
/// Total least squares keeps only the first sum with w = 1 and is biased at oblique
/// incidence: the part of the noise along the beam that lies in the plane correlates with
/// the residual (a few hundredths of a degree on a box face, a few tenths on a face seen
/// at grazing incidence). Each pass fits the weighted plane for the current weights, then
/// takes one Newton step on the tilt for the remaining gradient, whose expectation over
/// the noise is −Σ (e_k·uᵢ)/cᵢ (from the log term above the floor, from the weights'
/// dependence on n below it): δ_k = σ̂₀² Σ (e_k·uᵢ)/cᵢ / λ_k (cᵢ clamped at f in
/// magnitude), with λ_k the weighted
/// in-plane scatter and σ̂₀² = Σ wᵢrᵢ²/(N − 3). The covariance is the weighted fit's.
/// `sensors[i]` is the beam origin of `points[i]`; returns `fit` itself when the beams
/// are degenerate.
pub fn beam_corrected(points: &[Point3<f64>], sensors: &[Point3<f64>], fit: &PlaneFit) -> PlaneFit {
    let idx = &fit.inliers;
    let mut beams: Vec<Vector3<f64>> = Vec::with_capacity(idx.len());
    for &i in idx {
        let (Some(p), Some(o)) = (points.get(i), sensors.get(i)) else {
            return fit.clone();
        };
        let ray = p - o;
        let len = ray.norm();
        if !(len > 0.0 && len.is_finite()) {
            return fit.clone();
        }
        beams.push(ray / len);
    }
    let f2 = GRAZING_FLOOR * GRAZING_FLOOR;
    let mut normal = fit.normal;
    let mut out = fit.clone();
    for _ in 0..ML_PASSES {
        let w: Vec<f64> = beams
            .iter()
            .map(|u| {
                let c = normal.dot(u).abs().max(1e-3);
                (f2 / (c * c)).clamp(1.0, MAX_ML_WEIGHT)
            })
            .collect();
        let sw: f64 = w.iter().sum();
        let mut sum = Vector3::zeros();
        for (&i, wi) in idx.iter().zip(&w) {
            sum += points[i].coords * *wi;
        }
        let centroid = Point3::from(sum / sw);
        let mut scatter = Matrix3::zeros();
        for (&i, wi) in idx.iter().zip(&w) {
            let q = points[i] - centroid;
            scatter += q * q.transpose() * *wi;
        }
        let eig = scatter.symmetric_eigen();
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let lam = order.map(|k| eig.eigenvalues[k].max(0.0));
        let mut nw: Vector3<f64> = eig.eigenvectors.column(order[2]).into();
        nw.normalize_mut();
        if nw.dot(&normal) < 0.0 {
            nw = -nw;
        }
        let e1: Vector3<f64> = {
            let e: Vector3<f64> = eig.eigenvectors.column(order[0]).into();
            (e - nw * nw.dot(&e)).normalize()
        };
        let e2 = nw.cross(&e1);
        if !(lam[0] > 0.0 && lam[1] > 0.0) || idx.len() < 4 {
            return fit.clone();
        }
        let ss_w: f64 = idx
            .iter()
            .zip(&w)
            .map(|(&i, wi)| wi * nw.dot(&(points[i] - centroid)).powi(2))
            .sum();
        let sigma2 = ss_w / (idx.len() - 3) as f64;
        let (mut g1, mut g2) = (0.0, 0.0);
        for u in &beams {
            let c = nw.dot(u);
            let c = c.signum() * c.abs().max(GRAZING_FLOOR);
            g1 += e1.dot(u) / c;
            g2 += e2.dot(u) / c;
        }
        normal = (nw + e1 * (sigma2 * g1 / lam[0]) + e2 * (sigma2 * g2 / lam[1])).normalize();
        let e1n = (e1 - normal * normal.dot(&e1)).normalize();
        out.normal = normal;
        out.centroid_mm = centroid;
        out.offset_mm = normal.dot(&centroid.coords);
        out.covariance = PlaneCovariance {
            tangent_basis: [e1n, normal.cross(&e1n)],
            normal_tangent: Matrix2::new(sigma2 / lam[0], 0.0, 0.0, sigma2 / lam[1]),
            centroid_shift_var_mm2: sigma2 / sw,
            residual_variance_mm2: sigma2,
        };
    }
    let ss: f64 = idx
        .iter()
        .map(|&i| out.normal.dot(&(points[i] - out.centroid_mm)).powi(2))
        .sum();
    out.rms_mm = (ss / idx.len() as f64).sqrt();
    out
}

/// Whether a candidate is a surface (module docs, step 4).
fn accepted(points: &[Point3<f64>], fit: &PlaneFit, opts: &PlaneOptions) -> bool {
    fit.spread_mm[1] >= MIN_ASPECT * fit.rms_mm
        && fit.rms_mm <= MAX_RMS_TO_BAND * fit.band_mm
        && fit.normal.z.abs() <= max_abs_normal_z(opts)
        && curvature_r2(points, fit) <= opts.max_curvature_r2
}

/// Margin around a plane's extraction inliers within which its final members may lie, mm.
const EXTENT_MARGIN_MM: f64 = 10.0;

/// The in-plane bounding rectangle (along e₁, e₂) of a plane's inliers, grown by
/// [`EXTENT_MARGIN_MM`]: the final members of a plane are its own surface and the strips
/// along its edges, not whatever else its infinite plane cuts (a ball, a wall).
struct InPlaneBox {
    axes: [Vector3<f64>; 2],
    lo: [f64; 2],
    hi: [f64; 2],
}

impl InPlaneBox {
    fn of(points: &[Point3<f64>], plane: &PlaneFit) -> InPlaneBox {
        let axes = plane.covariance.tangent_basis;
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for &i in &plane.inliers {
            for k in 0..2 {
                let x = axes[k].dot(&points[i].coords);
                lo[k] = lo[k].min(x);
                hi[k] = hi[k].max(x);
            }
        }
        for k in 0..2 {
            lo[k] -= EXTENT_MARGIN_MM;
            hi[k] += EXTENT_MARGIN_MM;
        }
        InPlaneBox { axes, lo, hi }
    }

    fn contains(&self, p: &Point3<f64>) -> bool {
        (0..2).all(|k| {
            let x = self.axes[k].dot(&p.coords);
            x >= self.lo[k] && x <= self.hi[k]
        })
    }
}

/// Smallest |cos| of a beam's incidence used to size an edge zone (see [`finalize`]).
const MIN_EDGE_COS: f64 = 0.05;

/// Whether point `k` (seen from `sensor`) lies in the edge zone of planes `p` and `q`
/// (bands `bp`, `bq`): its beam meets the two planes within w = bp/|u·n_p| + bq/|u·n_q|
/// of each other, measured along the beam. Depends only on the beam, not on the range.
fn in_edge_zone(
    point: &Point3<f64>,
    sensor: &Point3<f64>,
    p: &Hyp,
    bp: f64,
    q: &Hyp,
    bq: f64,
) -> bool {
    let ray = point - sensor;
    let len = ray.norm();
    if len.is_nan() || len <= 0.0 {
        return false;
    }
    let u = ray / len;
    let (cp, cq) = (p.normal.dot(&u), q.normal.dot(&u));
    if cp.abs() < 1e-12 || cq.abs() < 1e-12 {
        return false;
    }
    let tp = (p.offset_mm - p.normal.dot(&sensor.coords)) / cp;
    let tq = (q.offset_mm - q.normal.dot(&sensor.coords)) / cq;
    let w = bp / cp.abs().max(MIN_EDGE_COS) + bq / cq.abs().max(MIN_EDGE_COS);
    (tp - tq).abs() < w
}

/// The final memberships (module docs): every plane takes the points of the whole cloud
/// within its band, minus the points of its edges with the other planes (meeting at more
/// than [`EDGE_ANGLE_DEG`]) and minus the points nearer a near-parallel plane; then it is
/// refitted. The planes are sorted by inlier count.
///
/// With `sensors` an edge point is one whose beam lies in the edge zone
/// ([`in_edge_zone`]), a test that does not depend on the measured range; without, one
/// within the other plane's band, which correlates with the range noise (a return that
/// noise moves along its beam toward the other plane is dropped, one moved away kept) and
/// so biases planes seen at grazing incidence by a few hundredths of a degree.
fn finalize(
    points: &[Point3<f64>],
    sensors: Option<&[Point3<f64>]>,
    planes: Vec<PlaneFit>,
    opts: &PlaneOptions,
) -> Vec<PlaneFit> {
    let cos_edge = EDGE_ANGLE_DEG.to_radians().cos();
    let hyps: Vec<(Hyp, f64)> = planes.iter().map(|p| (Hyp::of(p), p.band_mm)).collect();
    let mut out: Vec<PlaneFit> = Vec::with_capacity(planes.len());
    for (i, (hp, bp)) in hyps.iter().enumerate() {
        let extent = InPlaneBox::of(points, &planes[i]);
        let keep: Vec<usize> = (0..points.len())
            .filter(|&k| {
                let rp = hp.distance(&points[k]).abs();
                if rp > *bp || !extent.contains(&points[k]) {
                    return false;
                }
                hyps.iter().enumerate().all(|(j, (hq, bq))| {
                    if j == i {
                        return true;
                    }
                    if hq.normal.dot(&hp.normal).abs() >= cos_edge {
                        // Near-parallel: the nearer plane takes the point.
                        return hq.distance(&points[k]).abs() > rp;
                    }
                    match sensors {
                        Some(s) => !in_edge_zone(&points[k], &s[k], hp, *bp, hq, *bq),
                        None => hq.distance(&points[k]).abs() > *bq,
                    }
                })
            })
            .collect();
        let Ok(mut fit) = lsq_plane(points, keep) else {
            continue;
        };
        if let Some(s) = sensors {
            fit = beam_corrected(points, s, &fit);
        }
        fit.band_mm = *bp;
        if !accepted(points, &fit, opts) {
            continue;
        }
        fit.orient_toward(&Point3::origin());
        out.push(fit);
    }
    out.sort_by(|a, b| {
        b.inliers
            .len()
            .cmp(&a.inliers.len())
            .then(a.offset_mm.total_cmp(&b.offset_mm))
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Normal};

    fn grid_plane(
        origin: Point3<f64>,
        u: Vector3<f64>,
        v: Vector3<f64>,
        n: usize,
        step: f64,
    ) -> Vec<Point3<f64>> {
        let mut out = Vec::new();
        for i in 0..n {
            for j in 0..n {
                out.push(origin + u * (i as f64 * step) + v * (j as f64 * step));
            }
        }
        out
    }

    #[test]
    fn exact_plane_is_recovered_with_zero_residual() {
        let n = Vector3::new(1.0, 2.0, 2.0).normalize();
        let u = n.cross(&Vector3::x()).normalize();
        let v = n.cross(&u);
        let pts = grid_plane(Point3::from(n * 300.0), u, v, 20, 7.0);
        let f = fit_plane(&pts).unwrap();
        assert!((f.normal + n).norm() < 1e-12, "{:?}", f.normal);
        assert!((f.offset_mm + 300.0).abs() < 1e-9);
        assert!(f.rms_mm < 1e-9);
        assert!(f.covariance.normal_sigma_deg() < 1e-9);
    }

    #[test]
    fn covariance_matches_the_spread_of_noisy_fits() {
        let normal = Normal::new(0.0, 0.8).unwrap();
        let mut rng = ChaCha20Rng::seed_from_u64(5);
        let (mut sq_tilt, mut sq_off, mut rep_tilt, mut rep_off) = (0.0, 0.0, 0.0, 0.0);
        let draws = 300;
        for _ in 0..draws {
            let mut pts = grid_plane(
                Point3::new(-100.0, -60.0, 500.0),
                Vector3::x(),
                Vector3::y(),
                15,
                12.0,
            );
            for p in &mut pts {
                p.z += normal.sample(&mut rng);
            }
            let f = fit_plane(&pts).unwrap();
            let tilt = f.normal.cross(&-Vector3::z()).norm();
            sq_tilt += tilt * tilt;
            sq_off += (f.offset_mm + 500.0).powi(2);
            rep_tilt += f.covariance.normal_tangent.trace();
            rep_off += f.covariance.offset_var_mm2(&f.centroid_mm);
        }
        let ratio_tilt = (sq_tilt / rep_tilt).sqrt();
        let ratio_off = (sq_off / rep_off).sqrt();
        assert!((ratio_tilt - 1.0).abs() < 0.12, "tilt ratio {ratio_tilt}");
        assert!((ratio_off - 1.0).abs() < 0.12, "offset ratio {ratio_off}");
    }

    #[test]
    fn degenerate_and_bad_inputs_are_errors() {
        let line: Vec<Point3<f64>> = (0..10).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(matches!(
            fit_plane(&line),
            Err(PlaneError::Degenerate { .. })
        ));
        assert_eq!(fit_plane(&line[..3]), Err(PlaneError::TooFewPoints(3)));
        let mut bad = line.clone();
        bad[0].y = 1.0;
        bad[4].x = f64::NAN;
        assert_eq!(fit_plane(&bad), Err(PlaneError::NonFinite(4)));
        assert_eq!(
            fit_plane_indexed(&line, &[0, 1, 2, 99]),
            Err(PlaneError::BadIndex { index: 99, len: 10 })
        );
        assert_eq!(
            extract_planes(&bad, &PlaneOptions::default()),
            Err(PlaneError::NonFinite(4))
        );
        assert!(
            extract_planes(&[], &PlaneOptions::default())
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn layer_split_tells_two_layers_from_one_gaussian() {
        let normal = Normal::new(0.0, 0.5).unwrap();
        let mut rng = ChaCha20Rng::seed_from_u64(9);
        let one: Vec<f64> = (0..4000).map(|_| normal.sample(&mut rng)).collect();
        assert!(layer_split(&one).is_none());
        let two: Vec<f64> = (0..4000)
            .map(|i| normal.sample(&mut rng) + if i % 3 == 0 { 3.0 } else { 0.0 })
            .collect();
        let (t, lower) = layer_split(&two).unwrap();
        assert!(t > 0.8 && t < 2.2, "{t}");
        assert!(lower, "the larger layer is the lower one");
    }
}
