//! A generator of synthetic sphere points straight in the solvers' form ([`StopPoints`]),
//! with no session or scene in between: what the solver's unit tests, the integration
//! tests and the benches draw their ground truth from.
//!
//! The lidar at stop k sits at o_k = d_k v in frame 0 with its axes parallel to frame 0's; a
//! beam at angle θ is the ray o_k + t (cos θ, sin θ, 0). The first hit on the sphere gives the
//! range ρ = t; Gaussian noise of σ_ρ(cos ι) (the `RangeNoise` model) is added along the beam,
//! then ρ is quantised. The point in frame k is ρ (cos θ, sin θ).

use nalgebra::{Point2, Point3, Vector3};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::solver::StopPoints;
use crate::solver::noise::RangeNoise;

/// A synthetic scene and scan pattern.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The sphere's centre in frame 0, mm.
    pub center_mm: Point3<f64>,
    /// The rail direction v (unit).
    pub direction: Vector3<f64>,
    /// The sphere's radius, mm.
    pub radius_mm: f64,
    /// d_k of every stop, in stop order (stop 0 first; need not be 0 or sorted).
    pub travels_mm: Vec<f64>,
    /// Angle between beams, degrees.
    pub angle_step_deg: f64,
    /// Angle of the first beam; each stop adds a random offset in [0, step) when `jitter`.
    pub start_angle_deg: f64,
    /// Whether each stop's first beam is offset at random.
    pub jitter: bool,
    /// None: noise-free, unquantised.
    pub noise: Option<RangeNoise>,
}

impl Scene {
    /// The paper-like scenario: r = 114 mm, 35 stops 5 mm apart straddling the centre, the
    /// centre ~500 mm away, v = the paper's v_20 (≈ 5.8° from the scan normal), σ₀ = 0.8 mm,
    /// 0.72° step, 0.25 mm quantisation.
    pub fn paper_like() -> Scene {
        Scene {
            center_mm: Point3::new(30.0, 500.0, 85.0),
            direction: Vector3::new(0.0640, -0.0778, 0.9949).normalize(),
            radius_mm: 114.0,
            travels_mm: (0..35).map(|k| 5.0 * k as f64).collect(),
            angle_step_deg: 0.72,
            start_angle_deg: 0.0,
            jitter: true,
            noise: Some(RangeNoise::default()),
        }
    }

    /// Scans every stop. `rng` drives the noise and the per-stop angle jitter.
    pub fn scan<R: Rng>(&self, rng: &mut R) -> Vec<StopPoints> {
        let beams = (360.0 / self.angle_step_deg).round() as usize;
        // All offsets first, so a noise-free scan with the same seed has the same beams.
        let offsets: Vec<f64> = self
            .travels_mm
            .iter()
            .map(|_| {
                if self.jitter {
                    rng.random::<f64>() * self.angle_step_deg
                } else {
                    0.0
                }
            })
            .collect();
        self.travels_mm
            .iter()
            .enumerate()
            .map(|(k, &d)| {
                let offset = offsets[k];
                let o = Point3::from(self.direction * d);
                let mut points = Vec::new();
                for i in 0..beams {
                    let theta = (self.start_angle_deg + offset + i as f64 * self.angle_step_deg)
                        .to_radians();
                    let u = Vector3::new(theta.cos(), theta.sin(), 0.0);
                    let Some((t, cos_inc)) = hit(&o, &u, &self.center_mm, self.radius_mm) else {
                        continue;
                    };
                    let rho = match &self.noise {
                        None => t,
                        Some(n) => {
                            let z: f64 = StandardNormal.sample(rng);
                            let r = t + n.gaussian_sigma_mm(cos_inc) * z;
                            if n.quantisation_mm > 0.0 {
                                (r / n.quantisation_mm).round() * n.quantisation_mm
                            } else {
                                r
                            }
                        }
                    };
                    if rho > 0.0 {
                        points.push(Point2::new(rho * theta.cos(), rho * theta.sin()));
                    }
                }
                StopPoints {
                    stop_index: k,
                    travel_mm: d,
                    points_mm: points,
                }
            })
            .collect()
    }

    /// The same beams without noise (for the CRLB: the Jacobian at the true points).
    pub fn scan_noise_free<R: Rng>(&self, rng: &mut R) -> Vec<StopPoints> {
        let mut s = self.clone();
        s.noise = None;
        s.scan(rng)
    }
}

/// First intersection of the ray o + t u (t > 0, u unit) with the sphere, and |cos ι|.
pub fn hit(o: &Point3<f64>, u: &Vector3<f64>, c: &Point3<f64>, r: f64) -> Option<(f64, f64)> {
    let oc = o - c;
    let b = u.dot(&oc);
    let disc = b * b - (oc.norm_squared() - r * r);
    if disc <= 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    if t <= 0.0 {
        return None;
    }
    let n = (oc + u * t) / r;
    Some((t, u.dot(&n).abs()))
}

/// Angle between two unit vectors, radians (robust for tiny angles).
pub fn angle_between(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

/// Replaces about `fraction` of all points by gross outliers: the range moved along the beam
/// by ±(20..150) mm (mixed pixels, reflections). Returns how many were replaced.
pub fn add_outliers<R: Rng>(stops: &mut [StopPoints], fraction: f64, rng: &mut R) -> usize {
    let mut count = 0;
    for s in stops.iter_mut() {
        for p in s.points_mm.iter_mut() {
            if rng.random::<f64>() < fraction {
                let range = p.coords.norm();
                let jump =
                    rng.random_range(20.0..150.0) * if rng.random::<bool>() { 1.0 } else { -1.0 };
                let scale = ((range + jump) / range).max(0.05);
                *p = Point2::from(p.coords * scale);
                count += 1;
            }
        }
    }
    count
}
