//! The rail-sphere model, its residual and its Jacobian, written once and used by the joint
//! Levenberg-Marquardt solver, by every covariance we report and by the Cramér-Rao bound.
//!
//! # Model
//! A scan point p = (x, y, 0) taken at rail travel d (stop k: d = d_k, paper eq. 2) lies, in
//! the frame of stop 0, at P = p + d v. It should lie on the sphere of centre c (frame 0)
//! and radius r, so the geometric residual is
//!
//! e = ‖q‖ − r,  q = p + d v − c,  n = q/‖q‖ (the outward sphere normal at the point).
//!
//! # Parameterisation
//! θ = (c_x, c_y, c_z, a, b, r): the centre, a 2-parameter tangent update of v on the unit
//! sphere, v ← normalize(v + a e₁ + b e₂) with (e₁, e₂) an orthonormal basis of v's tangent
//! plane ([`TangentBasis`]), and the radius (held fixed unless it is estimated).
//!
//! # Jacobian (at a = b = 0)
//! ∂e/∂c = −n, ∂e/∂a = d n·e₁, ∂e/∂b = d n·e₂, ∂e/∂r = −1 (the derivative of
//! normalize(v + a e₁) at a = 0 is e₁ because e₁ ⊥ v and ‖v‖ = 1).
//!
//! # Noise weights
//! The lidar sits at the origin of its own frame, so the beam direction of p is u = p/‖p‖
//! (a translation leaves it unchanged in frame 0). The incidence cosine is cos ι = |u·n| and
//! the residual's σ is [`RangeNoise::geometric_sigma_mm`]; the weight is 1/σ².
//!
//! Units: mm for lengths, radians for the tangent parameters.

use nalgebra::{Matrix6, Point2, Point3, Vector3, Vector6};

use super::StopPoints;
use super::noise::RangeNoise;

/// Index of c_x in θ (c_y, c_z follow).
pub const CENTER: usize = 0;
/// Index of the first tangent parameter a of v in θ (b follows).
pub const DIRECTION: usize = 3;
/// Index of the radius in θ.
pub const RADIUS: usize = 5;

/// The parameters of the model: sphere centre (frame 0), rail direction, radius.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RailSphere {
    /// Sphere centre in the frame of stop 0, mm.
    pub center_mm: Point3<f64>,
    /// Unit rail direction v in the lidar frame.
    pub direction: Vector3<f64>,
    /// Sphere radius, mm.
    pub radius_mm: f64,
}

impl RailSphere {
    /// The mirror image through the scan plane: (v_x, v_y, −v_z), (c_x, c_y, −c_z). It fits
    /// every scan exactly as well (the mirror ambiguity).
    pub fn mirrored(&self) -> RailSphere {
        RailSphere {
            center_mm: Point3::new(self.center_mm.x, self.center_mm.y, -self.center_mm.z),
            direction: Vector3::new(self.direction.x, self.direction.y, -self.direction.z),
            radius_mm: self.radius_mm,
        }
    }

    /// A scan point of a stop at travel `travel_mm`, mapped to frame 0 (paper eq. 8).
    pub fn to_frame0(&self, p: &Point2<f64>, travel_mm: f64) -> Point3<f64> {
        Point3::new(p.x, p.y, 0.0) + self.direction * travel_mm
    }

    /// Geometric residual e = ‖p + d v − c‖ − r of one point.
    #[inline]
    pub fn residual_mm(&self, p: &Point2<f64>, travel_mm: f64) -> f64 {
        offset(self, p, travel_mm).norm() - self.radius_mm
    }

    /// Whether every number of the model is finite.
    pub fn is_finite(&self) -> bool {
        self.center_mm.iter().all(|x| x.is_finite())
            && self.direction.iter().all(|x| x.is_finite())
            && self.radius_mm.is_finite()
    }
}

#[inline]
fn offset(model: &RailSphere, p: &Point2<f64>, travel_mm: f64) -> Vector3<f64> {
    let c = &model.center_mm;
    let v = &model.direction;
    Vector3::new(
        p.x + travel_mm * v.x - c.x,
        p.y + travel_mm * v.y - c.y,
        travel_mm * v.z - c.z,
    )
}

/// An orthonormal basis (e₁, e₂) of the plane tangent to the unit sphere at v, chosen
/// deterministically from v (e₁ ⊥ the coordinate axis least aligned with v, e₂ = v × e₁).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TangentBasis {
    /// First tangent direction.
    pub e1: Vector3<f64>,
    /// Second tangent direction, v × e₁.
    pub e2: Vector3<f64>,
}

impl TangentBasis {
    /// The basis at unit vector `v`.
    pub fn at(v: &Vector3<f64>) -> TangentBasis {
        let (ax, ay, az) = (v.x.abs(), v.y.abs(), v.z.abs());
        let axis = if ax <= ay && ax <= az {
            Vector3::x()
        } else if ay <= az {
            Vector3::y()
        } else {
            Vector3::z()
        };
        let e1 = axis.cross(v).normalize();
        let e2 = v.cross(&e1);
        TangentBasis { e1, e2 }
    }
}

/// Applies an update δθ (layout as in the module docs) to `model`. The radius moves only
/// when `free_radius`.
pub fn retract(
    model: &RailSphere,
    basis: &TangentBasis,
    step: &Vector6<f64>,
    free_radius: bool,
) -> RailSphere {
    let v = model.direction + basis.e1 * step[DIRECTION] + basis.e2 * step[DIRECTION + 1];
    RailSphere {
        center_mm: model.center_mm + Vector3::new(step[CENTER], step[CENTER + 1], step[CENTER + 2]),
        direction: v.normalize(),
        radius_mm: if free_radius {
            model.radius_mm + step[RADIUS]
        } else {
            model.radius_mm
        },
    }
}

/// Residual, gradient and incidence of one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointTerm {
    /// e = ‖p + d v − c‖ − r, mm.
    pub residual_mm: f64,
    /// ∂e/∂θ (layout as in the module docs; the radius entry is −1 even when it is fixed).
    pub gradient: Vector6<f64>,
    /// cos ι = |u·n|, with u the beam direction and n the sphere normal at the point.
    pub cos_incidence: f64,
}

/// Residual, gradient and incidence cosine of point `p` of a stop at `travel_mm`. A point
/// exactly at the centre (no normal) gets a zero centre gradient.
#[inline]
pub fn point_term(
    model: &RailSphere,
    basis: &TangentBasis,
    p: &Point2<f64>,
    travel_mm: f64,
) -> PointTerm {
    let q = offset(model, p, travel_mm);
    let dist = q.norm();
    let n = if dist > 0.0 {
        q / dist
    } else {
        Vector3::zeros()
    };
    let range = p.coords.norm();
    let cos_incidence = if range > 0.0 {
        ((p.x * n.x + p.y * n.y) / range).abs()
    } else {
        1.0
    };
    PointTerm {
        residual_mm: dist - model.radius_mm,
        gradient: Vector6::new(
            -n.x,
            -n.y,
            -n.z,
            travel_mm * n.dot(&basis.e1),
            travel_mm * n.dot(&basis.e2),
            -1.0,
        ),
        cos_incidence,
    }
}

/// Weight 1/σ_g² of a residual at incidence cosine `cos_incidence`; 1 without a noise model.
#[inline]
pub fn noise_weight(noise: Option<&RangeNoise>, cos_incidence: f64) -> f64 {
    match noise {
        Some(n) => {
            let s = n.geometric_sigma_mm(cos_incidence);
            1.0 / (s * s)
        }
        None => 1.0,
    }
}

/// A robust loss ρ applied to each residual (in mm) of the least-squares cost Σ w ρ(e).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Loss {
    /// Plain least squares, ρ(e) = e²/2.
    #[default]
    None,
    /// Huber: quadratic up to `scale_mm`, linear beyond.
    Huber {
        /// Residual at which the loss turns linear, mm.
        scale_mm: f64,
    },
    /// Cauchy (Lorentzian): ρ(e) = s²/2 · ln(1 + (e/s)²).
    Cauchy {
        /// Scale s, mm.
        scale_mm: f64,
    },
}

impl Loss {
    /// ρ(e).
    #[inline]
    pub fn rho(&self, e: f64) -> f64 {
        match *self {
            Loss::None => 0.5 * e * e,
            Loss::Huber { scale_mm: s } => {
                let a = e.abs();
                if a <= s {
                    0.5 * e * e
                } else {
                    s * (a - 0.5 * s)
                }
            }
            Loss::Cauchy { scale_mm: s } => 0.5 * s * s * (e * e / (s * s)).ln_1p(),
        }
    }

    /// The IRLS weight ρ'(e)/e (1 for plain least squares).
    #[inline]
    pub fn irls_weight(&self, e: f64) -> f64 {
        match *self {
            Loss::None => 1.0,
            Loss::Huber { scale_mm: s } => {
                let a = e.abs();
                if a <= s { 1.0 } else { s / a }
            }
            Loss::Cauchy { scale_mm: s } => 1.0 / (1.0 + e * e / (s * s)),
        }
    }

    /// Whether the scale (if any) is finite and positive.
    pub fn is_valid(&self) -> bool {
        match *self {
            Loss::None => true,
            Loss::Huber { scale_mm } | Loss::Cauchy { scale_mm } => {
                scale_mm.is_finite() && scale_mm > 0.0
            }
        }
    }
}

/// Gauss-Newton normal equations of the weighted robust cost, accumulated point by point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalEquations {
    /// Jᵀ W J (6×6; with a fixed radius the radius row and column are zero but for a 1 on
    /// the diagonal, so the matrix stays invertible and the radius step is 0).
    pub jtwj: Matrix6<f64>,
    /// Jᵀ W e: the gradient of the cost Σ w ρ(e).
    pub gradient: Vector6<f64>,
    /// Σ w ρ(e).
    pub cost: f64,
    /// Σ w_noise w_irls e², for the residual variance.
    pub weighted_sq: f64,
    /// Number of points accumulated.
    pub points: usize,
}

/// Recomputes the per-point noise weights of `model` into `weights` (one per point, stops in
/// order, points in order). Reuses the allocation.
pub fn noise_weights_into(
    stops: &[&StopPoints],
    model: &RailSphere,
    noise: Option<&RangeNoise>,
    weights: &mut Vec<f64>,
) {
    weights.clear();
    let basis = TangentBasis::at(&model.direction);
    for s in stops {
        for p in &s.points_mm {
            let w = match noise {
                Some(_) => noise_weight(
                    noise,
                    point_term(model, &basis, p, s.travel_mm).cos_incidence,
                ),
                None => 1.0,
            };
            weights.push(w);
        }
    }
}

/// Accumulates the normal equations at `model`. `weights` are per-point noise weights as from
/// [`noise_weights_into`] (`None`: all 1), `loss` adds IRLS weights.
pub fn normal_equations(
    stops: &[&StopPoints],
    model: &RailSphere,
    basis: &TangentBasis,
    weights: Option<&[f64]>,
    loss: Loss,
    free_radius: bool,
) -> NormalEquations {
    let mut jtwj = Matrix6::<f64>::zeros();
    let mut gradient = Vector6::<f64>::zeros();
    let mut cost = 0.0;
    let mut weighted_sq = 0.0;
    let mut i = 0usize;
    for s in stops {
        for p in &s.points_mm {
            let term = point_term(model, basis, p, s.travel_mm);
            let w_noise = weights.and_then(|w| w.get(i)).copied().unwrap_or(1.0);
            i += 1;
            let e = term.residual_mm;
            let w = w_noise * loss.irls_weight(e);
            let g = &term.gradient;
            // Symmetric rank-1 update, lower triangle only; mirrored below.
            for c in 0..6 {
                let wg = w * g[c];
                for r in c..6 {
                    jtwj[(r, c)] += wg * g[r];
                }
            }
            gradient += g * (w * e);
            cost += w_noise * loss.rho(e);
            weighted_sq += w * e * e;
        }
    }
    for c in 0..6 {
        for r in (c + 1)..6 {
            jtwj[(c, r)] = jtwj[(r, c)];
        }
    }
    if !free_radius {
        for k in 0..6 {
            jtwj[(RADIUS, k)] = 0.0;
            jtwj[(k, RADIUS)] = 0.0;
        }
        jtwj[(RADIUS, RADIUS)] = 1.0;
        gradient[RADIUS] = 0.0;
    }
    NormalEquations {
        jtwj,
        gradient,
        cost,
        weighted_sq,
        points: i,
    }
}

/// The cost Σ w ρ(e) at `model` with frozen per-point weights (no allocation).
pub fn cost(stops: &[&StopPoints], model: &RailSphere, weights: Option<&[f64]>, loss: Loss) -> f64 {
    let mut total = 0.0;
    let mut i = 0usize;
    for s in stops {
        for p in &s.points_mm {
            let w = weights.and_then(|w| w.get(i)).copied().unwrap_or(1.0);
            i += 1;
            total += w * loss.rho(model.residual_mm(p, s.travel_mm));
        }
    }
    total
}

/// The paper's E (eq. 11) over the given stops: mean |e| (0 when there are no points).
pub fn mean_abs_residual_mm(stops: &[&StopPoints], model: &RailSphere) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for s in stops {
        for p in &s.points_mm {
            sum += model.residual_mm(p, s.travel_mm).abs();
            n += 1;
        }
    }
    if n == 0 { 0.0 } else { sum / n as f64 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha20Rng;

    /// Central differences in f64 with a 1e-5 step: truncation O(h²·|e'''|) and rounding
    /// O(ε·|e|/h) are both far below this for mm-scale geometry.
    const JAC_TOL: f64 = 1e-6;
    const FD_STEP: f64 = 1e-5;

    fn random_model(rng: &mut ChaCha20Rng) -> RailSphere {
        let tilt: f64 = rng.random_range(0.0..25f64.to_radians());
        let az: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        RailSphere {
            center_mm: Point3::new(
                rng.random_range(-200.0..200.0),
                rng.random_range(300.0..800.0),
                rng.random_range(-100.0..100.0),
            ),
            direction: Vector3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), tilt.cos()),
            radius_mm: rng.random_range(50.0..150.0),
        }
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let mut rng = ChaCha20Rng::seed_from_u64(42);
        let mut checked = 0;
        for _ in 0..200 {
            let model = random_model(&mut rng);
            let basis = TangentBasis::at(&model.direction);
            let p = Point2::new(
                rng.random_range(-300.0..300.0),
                rng.random_range(100.0..900.0),
            );
            let d: f64 = rng.random_range(-150.0..150.0);
            let term = point_term(&model, &basis, &p, d);
            for k in 0..6 {
                let mut step = Vector6::zeros();
                step[k] = FD_STEP;
                let plus = retract(&model, &basis, &step, true).residual_mm(&p, d);
                let minus = retract(&model, &basis, &(-step), true).residual_mm(&p, d);
                let fd = (plus - minus) / (2.0 * FD_STEP);
                let err = (fd - term.gradient[k]).abs();
                assert!(
                    err < JAC_TOL,
                    "param {k}: fd {fd} vs analytic {}: {err} < {JAC_TOL}?",
                    term.gradient[k]
                );
                checked += 1;
            }
            assert!((term.residual_mm - model.residual_mm(&p, d)).abs() < 1e-12);
        }
        assert_eq!(checked, 1200);
    }

    #[test]
    fn tangent_basis_is_orthonormal() {
        let mut rng = ChaCha20Rng::seed_from_u64(3);
        for _ in 0..100 {
            let v = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
            .normalize();
            let b = TangentBasis::at(&v);
            assert!(b.e1.dot(&v).abs() < 1e-14);
            assert!(b.e2.dot(&v).abs() < 1e-14);
            assert!(b.e1.dot(&b.e2).abs() < 1e-14);
            assert!((b.e1.norm() - 1.0).abs() < 1e-14 && (b.e2.norm() - 1.0).abs() < 1e-14);
        }
    }

    #[test]
    fn incidence_is_one_for_a_beam_through_the_centre() {
        let model = RailSphere {
            center_mm: Point3::new(0.0, 500.0, 0.0),
            direction: Vector3::z(),
            radius_mm: 100.0,
        };
        let basis = TangentBasis::at(&model.direction);
        let t = point_term(&model, &basis, &Point2::new(0.0, 400.0), 0.0);
        assert!((t.cos_incidence - 1.0).abs() < 1e-15);
        assert!(t.residual_mm.abs() < 1e-12);
    }

    #[test]
    fn losses_agree_with_their_irls_weights() {
        // ρ'(e) = w(e)·e, checked by central differences.
        for loss in [
            Loss::None,
            Loss::Huber { scale_mm: 1.5 },
            Loss::Cauchy { scale_mm: 0.7 },
        ] {
            for e in [-5.0, -1.0, -0.2, 0.3, 1.2, 4.0] {
                let h = 1e-6;
                let d = (loss.rho(e + h) - loss.rho(e - h)) / (2.0 * h);
                assert!(
                    (d - loss.irls_weight(e) * e).abs() < 1e-7,
                    "{loss:?} at {e}"
                );
            }
        }
    }
}
