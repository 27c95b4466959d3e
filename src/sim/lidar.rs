//! One revolution of a simulated 2D lidar.
//!
//! Beam i of a revolution has angle θᵢ = θ_start + i·Δθ (wrapped to [0°, 360°) and rounded
//! to `angle_resolution_deg`; the stored angle is exactly the one cast), direction
//! u = (cos θ, sin θ, 0) in frame 0 (the lidar frames at all stops are parallel) and starts
//! at the lidar origin o. Per beam, in this order:
//!
//! 1. dropout with probability `dropout_prob`: range 0;
//! 2. otherwise an outlier with probability `outlier_prob`: a range drawn uniformly from
//!    [min_range, max_range] (or, with `outlier_spread_mm = s`, uniformly within ±s of the
//!    true range when the beam hits something, clamped to the window); an outlier is
//!    always a valid return;
//! 3. otherwise the ray is cast. When `mixed_pixel_prob > 0` the two edges of the beam's
//!    footprint, θ ± α with α = `beam_half_angle_deg`, are cast too; if both hit, but
//!    different objects, the beam straddles a depth edge (a silhouette) and with
//!    probability `mixed_pixel_prob` returns a mixed pixel: the edge angle θ_e inside the
//!    footprint is found by bisection, w = (θ_e − (θ − α))/(2α) is the share of the
//!    footprint on the θ − α side, and the true range is w·t₋ + (1 − w)·t₊, where t₋ and
//!    t₊ are the ranges of the rays through the middles of the two parts of the footprint
//!    (the noise then uses the incidence of the larger part);
//! 4. range noise from [`RangeNoise`]: ρ = t + bias + σ_ρ(ι)·N(0, 1) with
//!    σ_ρ = σ₀/max(cos ι, f), cos ι = |u·n|; then quantisation ρ ← q·round(ρ/q);
//! 5. a measured range outside [min_range, max_range] reads 0 (no return).
//!
//! Intensity (0-255, integer valued): 255·R·(0.4 + 0.6 cos ι)/(1 + (ρ/4 m)²) with R the
//! object's reflectivity, times a 5 % log-normal speckle; 0 for no return, low random
//! values for outliers, the footprint-weighted blend for mixed pixels.

use nalgebra::{Point3, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::model::Scan;
use crate::sim::scene::{Hit, ObjectId, PreparedScene, Ray};
use crate::solver::noise::RangeNoise;

/// Serde mirror of [`RangeNoise`] (which lives in the solver and has no serde derive).
#[derive(Serialize, Deserialize)]
#[serde(remote = "RangeNoise")]
struct RangeNoiseDef {
    sigma_mm: f64,
    grazing_floor: f64,
    quantisation_mm: f64,
}

/// The simulated lidar: angular sampling, range limits and every error it makes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LidarModel {
    /// Model name written to the session. Default: "railcal-sim".
    pub model: String,
    /// Δθ between consecutive beams; a revolution has round(360/Δθ) beams. Default: 0.72.
    pub angle_step_deg: f64,
    /// Angles are rounded to multiples of this (0 for none). Default: 1e-4.
    pub angle_resolution_deg: f64,
    /// Whether each revolution starts at a uniformly random angle in [0°, 360°);
    /// otherwise at 0°. Default: true.
    pub random_start: bool,
    /// Returns nearer than this read 0. Default: 70.
    pub min_range_mm: f64,
    /// Returns farther than this read 0. Default: 8000.
    pub max_range_mm: f64,
    /// Range noise: σ₀, grazing floor f and quantisation q. Default: the Delta-2's.
    #[serde(with = "RangeNoiseDef")]
    pub noise: RangeNoise,
    /// Added to every true range before noise (a calibration offset of the device), mm.
    /// Default: 0.
    pub range_bias_mm: f64,
    /// Probability that a beam returns nothing. Default: 0.
    pub dropout_prob: f64,
    /// Probability that a (not dropped) beam returns a random range. Default: 0.
    pub outlier_prob: f64,
    /// `None`: outlier ranges are uniform in [min_range, max_range]. `Some(s)`: uniform
    /// within ±s of the true range (uniform over the range window when the beam hits
    /// nothing). Default: `None`.
    #[serde(default)]
    pub outlier_spread_mm: Option<f64>,
    /// Probability that a beam straddling a depth edge returns a blend of the two ranges.
    /// Default: 0.
    pub mixed_pixel_prob: f64,
    /// Half-angle α of the beam footprint (its divergence). Default: 0.3·Δθ.
    pub beam_half_angle_deg: f64,
}

impl Default for LidarModel {
    /// The paper's 3irobotix Delta-2: 0.72° step, 70-8000 mm, σ₀ = 0.8 mm, f = 0.2,
    /// q = 0.25 mm, and no dropouts, outliers, mixed pixels or bias.
    fn default() -> Self {
        LidarModel {
            model: "railcal-sim".to_owned(),
            angle_step_deg: 0.72,
            angle_resolution_deg: 1e-4,
            random_start: true,
            min_range_mm: 70.0,
            max_range_mm: 8000.0,
            noise: RangeNoise::default(),
            range_bias_mm: 0.0,
            dropout_prob: 0.0,
            outlier_prob: 0.0,
            outlier_spread_mm: None,
            mixed_pixel_prob: 0.0,
            beam_half_angle_deg: 0.3 * 0.72,
        }
    }
}

/// A lidar model that cannot be simulated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LidarError {
    /// A parameter is outside its valid range.
    #[error("lidar.{field} = {value}: {why}")]
    BadParameter {
        /// Field name.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        why: &'static str,
    },
}

impl LidarModel {
    /// Beams per revolution: round(360/Δθ).
    pub fn rays_per_revolution(&self) -> usize {
        // Validated in `check`: 360/Δθ is finite and at least 1.
        (360.0 / self.angle_step_deg).round().max(1.0) as usize
    }

    /// The same lidar without any error: no noise, quantisation, bias, dropouts,
    /// outliers or mixed pixels.
    pub fn noise_free(&self) -> LidarModel {
        LidarModel {
            noise: RangeNoise {
                sigma_mm: 0.0,
                quantisation_mm: 0.0,
                ..self.noise
            },
            range_bias_mm: 0.0,
            dropout_prob: 0.0,
            outlier_prob: 0.0,
            mixed_pixel_prob: 0.0,
            ..self.clone()
        }
    }

    /// Checks every parameter.
    ///
    /// # Errors
    /// The first parameter outside its valid range.
    pub fn check(&self) -> Result<(), LidarError> {
        let bad = |field, value, why| Err(LidarError::BadParameter { field, value, why });
        let prob = |field, p: f64| {
            if (0.0..=1.0).contains(&p) {
                Ok(())
            } else {
                bad(field, p, "must be in [0, 1]")
            }
        };
        if !(self.angle_step_deg > 0.0 && self.angle_step_deg <= 360.0) {
            return bad("angle_step_deg", self.angle_step_deg, "must be in (0, 360]");
        }
        if !(self.angle_resolution_deg >= 0.0 && self.angle_resolution_deg < self.angle_step_deg) {
            return bad(
                "angle_resolution_deg",
                self.angle_resolution_deg,
                "must be in [0, angle_step_deg)",
            );
        }
        if !(self.min_range_mm >= 0.0 && self.min_range_mm.is_finite()) {
            return bad("min_range_mm", self.min_range_mm, "must be finite and >= 0");
        }
        if !(self.max_range_mm > self.min_range_mm && self.max_range_mm.is_finite()) {
            return bad(
                "max_range_mm",
                self.max_range_mm,
                "must be finite and > min_range_mm",
            );
        }
        if !(self.noise.sigma_mm >= 0.0 && self.noise.sigma_mm.is_finite()) {
            return bad(
                "noise.sigma_mm",
                self.noise.sigma_mm,
                "must be finite and >= 0",
            );
        }
        if !(self.noise.grazing_floor > 0.0 && self.noise.grazing_floor <= 1.0) {
            return bad(
                "noise.grazing_floor",
                self.noise.grazing_floor,
                "must be in (0, 1]",
            );
        }
        if !(self.noise.quantisation_mm >= 0.0 && self.noise.quantisation_mm.is_finite()) {
            return bad(
                "noise.quantisation_mm",
                self.noise.quantisation_mm,
                "must be finite and >= 0",
            );
        }
        if !self.range_bias_mm.is_finite() {
            return bad("range_bias_mm", self.range_bias_mm, "must be finite");
        }
        prob("dropout_prob", self.dropout_prob)?;
        prob("outlier_prob", self.outlier_prob)?;
        prob("mixed_pixel_prob", self.mixed_pixel_prob)?;
        if let Some(s) = self.outlier_spread_mm
            && !(s > 0.0 && s.is_finite())
        {
            return bad("outlier_spread_mm", s, "must be finite and > 0");
        }
        if !(self.beam_half_angle_deg >= 0.0
            && self.beam_half_angle_deg < 0.5 * self.angle_step_deg)
            && self.mixed_pixel_prob > 0.0
        {
            return bad(
                "beam_half_angle_deg",
                self.beam_half_angle_deg,
                "must be in [0, angle_step_deg/2)",
            );
        }
        Ok(())
    }
}

/// What happened to one beam.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReturnKind {
    /// A normal return of the object hit by the beam's centre (with range noise).
    Clean,
    /// A blend of the two objects at a silhouette.
    Mixed,
    /// A random range.
    Outlier,
    /// Dropped (range 0).
    Dropout,
    /// Nothing hit (range 0).
    NoHit,
    /// The measured range fell outside [min_range, max_range] (range 0).
    OutOfRange,
}

/// Ground truth of one beam.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReturnLabel {
    /// What happened.
    pub kind: ReturnKind,
    /// The object the beam's centre ray hit, if any (whatever `kind` says).
    pub object: Option<ObjectId>,
    /// Exact distance to that hit, mm.
    pub true_range_mm: Option<f64>,
    /// cos ι at that hit.
    pub cos_incidence: Option<f64>,
    /// Whether the footprint edges hit two different objects (only evaluated when
    /// `mixed_pixel_prob > 0`; false otherwise).
    pub silhouette: bool,
}

impl ReturnLabel {
    /// Whether this is a clean, valid return of the sphere.
    pub fn is_clean_sphere(&self) -> bool {
        self.kind == ReturnKind::Clean && self.object == Some(ObjectId::Sphere)
    }
}

/// Beam direction u = (cos θ, sin θ, 0) for an angle in degrees, exactly as a reader of
/// the session computes it.
pub fn beam_dir(angle_deg: f64) -> Vector3<f64> {
    let a = angle_deg.to_radians();
    Vector3::new(a.cos(), a.sin(), 0.0)
}

fn wrap_deg(a: f64, resolution_deg: f64) -> f64 {
    let mut a = a.rem_euclid(360.0);
    if resolution_deg > 0.0 {
        let n = (a / resolution_deg).round();
        a = n * resolution_deg;
        // Round to the shortest decimal when the resolution is a power of ten, so the
        // files stay small: n / (1/res) is exact for res = 1e-k.
        let inv = (1.0 / resolution_deg).round();
        if (inv * resolution_deg - 1.0).abs() < 1e-12 {
            a = n / inv;
        }
        if a >= 360.0 {
            a -= 360.0;
        }
    }
    a
}

fn intensity(hit_reflectivity: f64, cos_inc: f64, range_mm: f64, speckle: f64) -> f64 {
    let falloff = 1.0 / (1.0 + (range_mm / 4000.0).powi(2));
    let raw = 255.0 * hit_reflectivity * (0.4 + 0.6 * cos_inc) * falloff;
    (raw * speckle).round().clamp(1.0, 255.0)
}

fn quantise(range_mm: f64, q: f64) -> f64 {
    if q > 0.0 {
        (range_mm / q).round() * q
    } else {
        range_mm
    }
}

/// Simulates one revolution and labels every beam with its ground truth.
///
/// `origin_mm` is the lidar origin in frame 0 (d_k·v at stop k); `start_angle_deg` the
/// first beam's angle (callers draw it when `lidar.random_start`). The lidar model must
/// have passed [`LidarModel::check`].
pub fn scan_revolution_labelled(
    scene: &PreparedScene,
    lidar: &LidarModel,
    origin_mm: Point3<f64>,
    start_angle_deg: f64,
    rng: &mut impl Rng,
) -> (Scan, Vec<ReturnLabel>) {
    scan_revolution_moving(scene, lidar, |_| origin_mm, start_angle_deg, rng)
}

/// [`scan_revolution_labelled`] with the lidar origin of beam i at `origin_of_beam(i)`
/// (frame 0): a lidar that moves during the revolution (a continuous sweep). The RNG is
/// consumed exactly as for a fixed origin.
pub fn scan_revolution_moving(
    scene: &PreparedScene,
    lidar: &LidarModel,
    origin_of_beam: impl Fn(usize) -> Point3<f64>,
    start_angle_deg: f64,
    rng: &mut impl Rng,
) -> (Scan, Vec<ReturnLabel>) {
    let n = lidar.rays_per_revolution();
    let mut angles = Vec::with_capacity(n);
    let mut ranges = Vec::with_capacity(n);
    let mut intensities = Vec::with_capacity(n);
    let mut labels = Vec::with_capacity(n);
    for i in 0..n {
        let origin = origin_of_beam(i);
        let cast = |angle_deg: f64| {
            scene.cast(&Ray {
                origin,
                dir: beam_dir(angle_deg),
            })
        };
        let angle = wrap_deg(
            start_angle_deg + i as f64 * lidar.angle_step_deg,
            lidar.angle_resolution_deg,
        );
        let dir = beam_dir(angle);
        let hit = cast(angle);
        let cos_inc = hit.map(|h| h.cos_incidence(&dir));
        let mut label = ReturnLabel {
            kind: ReturnKind::NoHit,
            object: hit.map(|h| h.object),
            true_range_mm: hit.map(|h| h.t_mm),
            cos_incidence: cos_inc,
            silhouette: false,
        };
        let u_drop: f64 = rng.random();
        let u_out: f64 = rng.random();
        let (range, inten) = if u_drop < lidar.dropout_prob {
            label.kind = ReturnKind::Dropout;
            (0.0, 0.0)
        } else if u_out < lidar.outlier_prob {
            label.kind = ReturnKind::Outlier;
            let r = match (lidar.outlier_spread_mm, hit) {
                (Some(s), Some(h)) => h.t_mm + rng.random_range(-s..=s),
                _ => rng.random_range(lidar.min_range_mm..=lidar.max_range_mm),
            };
            let r = quantise(
                r.clamp(lidar.min_range_mm, lidar.max_range_mm),
                lidar.noise.quantisation_mm,
            );
            // Quantisation may step just outside the window; stay inside and positive.
            let r = r
                .clamp(lidar.min_range_mm, lidar.max_range_mm)
                .max(f64::MIN_POSITIVE);
            (r, f64::from(rng.random_range(1u8..=40)))
        } else {
            measure(&cast, angle, hit, &dir, lidar, rng, &mut label)
        };
        angles.push(angle);
        ranges.push(range);
        intensities.push(inten);
        labels.push(label);
    }
    let scan = Scan {
        angle_deg: angles,
        range_mm: ranges,
        intensity: Some(intensities),
        t_s: None,
    };
    (scan, labels)
}

/// Simulates one revolution (see [`scan_revolution_labelled`] for the truth per beam).
pub fn scan_revolution(
    scene: &PreparedScene,
    lidar: &LidarModel,
    origin_mm: Point3<f64>,
    start_angle_deg: f64,
    rng: &mut impl Rng,
) -> Scan {
    scan_revolution_labelled(scene, lidar, origin_mm, start_angle_deg, rng).0
}

/// A normal (possibly mixed) measurement of a beam that was neither dropped nor an
/// outlier. Returns (range, intensity) and completes `label`.
fn measure(
    cast: &impl Fn(f64) -> Option<Hit>,
    angle: f64,
    hit: Option<Hit>,
    dir: &Vector3<f64>,
    lidar: &LidarModel,
    rng: &mut impl Rng,
    label: &mut ReturnLabel,
) -> (f64, f64) {
    // The quantities that define the return: true range, cos ι, reflectivity.
    let mut target = hit.map(|h| (h.t_mm, h.cos_incidence(dir), h.reflectivity));
    let mut kind = ReturnKind::Clean;
    if lidar.mixed_pixel_prob > 0.0 && lidar.beam_half_angle_deg > 0.0 {
        let alpha = lidar.beam_half_angle_deg;
        let lo = cast(angle - alpha);
        let hi = cast(angle + alpha);
        if let (Some(a), Some(b)) = (lo, hi)
            && a.object != b.object
        {
            label.silhouette = true;
            let u_mix: f64 = rng.random();
            if u_mix < lidar.mixed_pixel_prob {
                // Bisect for the edge: invariant cast(l) hits a.object, cast(h) does not.
                let (mut l, mut h) = (angle - alpha, angle + alpha);
                for _ in 0..30 {
                    let m = 0.5 * (l + h);
                    if cast(m).is_some_and(|x| x.object == a.object) {
                        l = m;
                    } else {
                        h = m;
                    }
                }
                let edge = 0.5 * (l + h);
                let w = ((edge - (angle - alpha)) / (2.0 * alpha)).clamp(0.0, 1.0);
                // Each side is represented by the ray through the middle of its part of
                // the footprint (falling back to the footprint edge).
                let (mid_a, mid_b) = (0.5 * (angle - alpha + edge), 0.5 * (edge + angle + alpha));
                let a = cast(mid_a)
                    .filter(|x| x.object == a.object)
                    .map_or((a, angle - alpha), |x| (x, mid_a));
                let b = cast(mid_b)
                    .filter(|x| x.object == b.object)
                    .map_or((b, angle + alpha), |x| (x, mid_b));
                let (ca, cb) = (
                    a.0.cos_incidence(&beam_dir(a.1)),
                    b.0.cos_incidence(&beam_dir(b.1)),
                );
                let (a, b) = (a.0, b.0);
                let t = w * a.t_mm + (1.0 - w) * b.t_mm;
                let c = if w >= 0.5 { ca } else { cb };
                let refl = w * a.reflectivity + (1.0 - w) * b.reflectivity;
                target = Some((t, c, refl));
                kind = ReturnKind::Mixed;
            }
        }
    }
    let Some((t, cos_inc, refl)) = target else {
        label.kind = ReturnKind::NoHit;
        return (0.0, 0.0);
    };
    let z: f64 = if lidar.noise.sigma_mm > 0.0 {
        rng.sample(StandardNormal)
    } else {
        0.0
    };
    let rho = t + lidar.range_bias_mm + lidar.noise.gaussian_sigma_mm(cos_inc) * z;
    let rho = quantise(rho, lidar.noise.quantisation_mm);
    if !(rho >= lidar.min_range_mm && rho <= lidar.max_range_mm) || rho <= 0.0 {
        label.kind = ReturnKind::OutOfRange;
        return (0.0, 0.0);
    }
    label.kind = kind;
    let speckle: f64 = (0.05 * rng.sample::<f64, _>(StandardNormal)).exp();
    (rho, intensity(refl, cos_inc, rho, speckle))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scene::{PlaneShape, Scene, SphereShape};
    use rand::SeedableRng;
    use rand_chacha::ChaCha20Rng;

    fn wall_scene() -> PreparedScene {
        Scene {
            planes: vec![PlaneShape {
                name: "wall".into(),
                normal: [0.0, -1.0, 0.0],
                offset_mm: -1000.0,
                bounds: None,
                reflectivity: 0.6,
            }],
            ..Scene::default()
        }
        .prepare()
        .unwrap()
    }

    #[test]
    fn angles_wrap_round_and_stay_short() {
        assert_eq!(wrap_deg(360.5, 1e-4), 0.5);
        assert_eq!(wrap_deg(-0.72, 1e-4), 359.28);
        assert_eq!(wrap_deg(359.99999, 1e-4), 0.0);
        assert_eq!(
            serde_json::to_string(&wrap_deg(319.9534 + 0.72 * 7.0, 1e-4)).unwrap(),
            "324.9934"
        );
    }

    #[test]
    fn revolution_has_the_configured_beams_in_angle_order() {
        let lidar = LidarModel::default();
        let mut rng = ChaCha20Rng::seed_from_u64(1);
        let (scan, labels) =
            scan_revolution_labelled(&wall_scene(), &lidar, Point3::origin(), 300.0, &mut rng);
        assert_eq!(scan.angle_deg.len(), 500);
        assert_eq!(labels.len(), 500);
        assert_eq!(scan.angle_deg[0], 300.0);
        assert_eq!(scan.angle_deg[100], 12.0);
        let hits = labels
            .iter()
            .filter(|l| l.kind == ReturnKind::Clean)
            .count();
        // The wall y = 1000 is hit from θ ≈ 7.2° (range 8000) to 172.8°.
        assert!((225..=245).contains(&hits), "{hits}");
        for (i, l) in labels.iter().enumerate() {
            assert_eq!(scan.is_valid(i), l.kind == ReturnKind::Clean);
        }
    }

    #[test]
    fn noise_free_wall_ranges_are_exact() {
        let lidar = LidarModel::default().noise_free();
        let mut rng = ChaCha20Rng::seed_from_u64(2);
        let scan = scan_revolution(
            &wall_scene(),
            &lidar,
            Point3::new(0.0, 0.0, 5.0),
            0.0,
            &mut rng,
        );
        let mut n = 0;
        for (a, r) in scan.angle_deg.iter().zip(&scan.range_mm) {
            if *r > 0.0 {
                let y = r * a.to_radians().sin();
                assert!((y - 1000.0).abs() < 1e-9, "{y}");
                n += 1;
            }
        }
        assert!(n > 200);
    }

    #[test]
    fn mixed_pixels_lie_between_foreground_and_background() {
        let scene = Scene {
            sphere: Some(SphereShape {
                center_mm: [0.0, 500.0, 0.0],
                radius_mm: 114.0,
                reflectivity: 0.9,
            }),
            planes: vec![PlaneShape {
                name: "wall".into(),
                normal: [0.0, -1.0, 0.0],
                offset_mm: -1000.0,
                bounds: None,
                reflectivity: 0.6,
            }],
            ..Scene::default()
        }
        .prepare()
        .unwrap();
        let lidar = LidarModel {
            mixed_pixel_prob: 1.0,
            ..LidarModel::default().noise_free()
        };
        let mut rng = ChaCha20Rng::seed_from_u64(3);
        let mut mixed = 0;
        for rev in 0..20 {
            let start = rev as f64 * 0.0371;
            let (scan, labels) =
                scan_revolution_labelled(&scene, &lidar, Point3::origin(), start, &mut rng);
            for (i, l) in labels.iter().enumerate() {
                if l.silhouette {
                    assert_eq!(l.kind, ReturnKind::Mixed);
                    let r = scan.range_mm[i];
                    // Between the sphere's near side (386) and the wall (≤ 1040 here).
                    assert!(r > 386.0 && r < 1040.0, "mixed range {r}");
                    mixed += 1;
                }
            }
        }
        // Two silhouettes per revolution; the footprint (0.6 of a step wide) contains an
        // edge for 0.6 beams on average, so about 1.2 mixed beams per revolution.
        assert!((14..=34).contains(&mixed), "{mixed}");
    }

    #[test]
    fn bad_parameters_are_rejected() {
        let ok = LidarModel::default();
        assert!(ok.check().is_ok());
        assert!(
            LidarModel {
                angle_step_deg: 0.0,
                ..ok.clone()
            }
            .check()
            .is_err()
        );
        assert!(
            LidarModel {
                dropout_prob: 1.5,
                ..ok.clone()
            }
            .check()
            .is_err()
        );
        assert!(
            LidarModel {
                max_range_mm: 10.0,
                ..ok.clone()
            }
            .check()
            .is_err()
        );
        assert!(
            LidarModel {
                noise: RangeNoise {
                    grazing_floor: 0.0,
                    ..ok.noise
                },
                ..ok.clone()
            }
            .check()
            .is_err()
        );
    }
}
