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
//! # Noise model, weights and the along-beam residual
//! The lidar sits at the origin of its own frame, so the beam direction of p is u = p/‖p‖
//! (a translation leaves it unchanged in frame 0). The incidence cosine is cos ι = |u·n| with
//! n the normal where that beam meets the model sphere ([`beam_hit`]; not the normal at the
//! noisy point, whose tilt correlates with the noise). [`ResidualModel`] turns the range
//! noise into per-point statistics ([`PointNoise`], frozen for an iteration): first order
//! (σ_g = [`RangeNoise::geometric_sigma_mm`], the Cramér-Rao bound's model), second order
//! (bias and variance of e from the quadratic term in the range error), or the along-beam
//! residual ẽ = −κ (ρ − ρ_model(θ)) (the range likelihood, to first order equal to e, with
//! its gradient from [`point_term`] at the beam's hit point: [`term_with`]).
//!
//! # Continuous sweeps: the time offset τ
//! When the rail moves during a revolution, return i stamped t_i has its own travel
//! d_i = x(t_i + τ) − x_ref, x the interpolated rail track and τ the lidar-rail time offset
//! (docs/formats.md "Continuous motion"). The residual is the same function of (c, v, r)
//! at d_i, and θ gains a seventh entry τ ([`TIME_OFFSET`]). Every residual model above
//! depends on c and d only through c_k = c − d v (the centre seen from the lidar), so
//! ∂e/∂d = −v·∂e/∂c and, by the chain rule through d_i(τ),
//!
//! ∂e/∂τ = −(v·∂e/∂c) ẋ(t_i + τ) (= (n·v) ẋ for the geometric residual),
//!
//! ẋ the track's speed at the return ([`offset_derivative`]). At one constant speed this
//! column is a fixed combination of the centre's columns (−ẋ v·∂e/∂c): τ and c_along-v
//! cannot be told apart, and τ is observable only where the speed changes.
//!
//! Units: mm for lengths, radians for the tangent parameters, seconds for τ.

use nalgebra::{Matrix6, Point2, Point3, SMatrix, SVector, Vector3, Vector6};

use super::StopPoints;
use super::noise::RangeNoise;

/// Index of c_x in θ (c_y, c_z follow).
pub const CENTER: usize = 0;
/// Index of the first tangent parameter a of v in θ (b follows).
pub const DIRECTION: usize = 3;
/// Index of the radius in θ.
pub const RADIUS: usize = 5;
/// Index of the time offset τ in the continuous model's θ (after the radius).
pub const TIME_OFFSET: usize = 6;

/// ∂e/∂τ of a return whose travel is d(τ) = x(t + τ) − x_ref, from the residual's gradient
/// `gradient` (any residual model of this module) and the track's speed ẋ there:
/// −(v·∂e/∂c) ẋ (module docs, "Continuous sweeps").
#[inline]
pub fn offset_derivative(model: &RailSphere, gradient: &Vector6<f64>, speed_mm_s: f64) -> f64 {
    let g_c = Vector3::new(gradient[CENTER], gradient[CENTER + 1], gradient[CENTER + 2]);
    -model.direction.dot(&g_c) * speed_mm_s
}

/// Residual and gradient over θ = (c, a, b, r, τ) of point `p` at travel d(τ) =
/// `travel_mm` where the track moves at `speed_mm_s`, under frozen statistics `pn`
/// ([`term_with`] plus the τ entry of [`offset_derivative`]).
#[inline]
pub fn timed_term(
    model: &RailSphere,
    basis: &TangentBasis,
    p: &Point2<f64>,
    travel_mm: f64,
    speed_mm_s: f64,
    pn: &PointNoise,
) -> (f64, SVector<f64, 7>) {
    let (e, g6) = term_with(model, basis, p, travel_mm, pn);
    let mut g = SVector::<f64, 7>::zeros();
    g.fixed_rows_mut::<6>(0).copy_from(&g6);
    g[TIME_OFFSET] = offset_derivative(model, &g6, speed_mm_s);
    (e, g)
}

/// Gauss-Newton normal equations of the continuous model, θ = (c, a, b, r, τ), over
/// returns given one per entry of `returns` (a [`StopPoints`] of one point at its own
/// travel d_i) with the track speed ẋ_i in `speeds_mm_s`. Nothing is held fixed here: the
/// caller removes the rows of fixed parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedNormalEquations {
    /// Jᵀ W J, 7×7.
    pub jtwj: SMatrix<f64, 7, 7>,
    /// Jᵀ W ψ(e).
    pub gradient: SVector<f64, 7>,
    /// Σ w ρ(e).
    pub cost: f64,
    /// Σ w_noise w_irls e².
    pub weighted_sq: f64,
    /// Number of points accumulated.
    pub points: usize,
}

/// Accumulates [`TimedNormalEquations`] at `model` (residuals as [`normal_equations`]).
pub fn timed_normal_equations(
    returns: &[&StopPoints],
    speeds_mm_s: &[f64],
    model: &RailSphere,
    basis: &TangentBasis,
    noise: Option<&[PointNoise]>,
    loss: Loss,
) -> TimedNormalEquations {
    let mut jtwj = SMatrix::<f64, 7, 7>::zeros();
    let mut gradient = SVector::<f64, 7>::zeros();
    let (mut cost, mut weighted_sq, mut i) = (0.0, 0.0, 0usize);
    for (s, &speed) in returns.iter().zip(speeds_mm_s) {
        for p in &s.points_mm {
            let pn = noise
                .and_then(|w| w.get(i))
                .copied()
                .unwrap_or(PointNoise::UNIT);
            i += 1;
            let (e, g) = timed_term(model, basis, p, s.travel_mm, speed, &pn);
            let t = pn.loss_scale;
            let w = pn.weight * loss.irls_weight(t * e);
            for c in 0..7 {
                let wg = w * g[c];
                for r in c..7 {
                    jtwj[(r, c)] += wg * g[r];
                }
            }
            gradient += g * (w * e);
            cost += pn.weight * loss.rho(t * e) / (t * t);
            weighted_sq += w * e * e;
        }
    }
    for c in 0..7 {
        for r in (c + 1)..7 {
            jtwj[(c, r)] = jtwj[(r, c)];
        }
    }
    TimedNormalEquations {
        jtwj,
        gradient,
        cost,
        weighted_sq,
        points: i,
    }
}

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

    /// The model a calibration file holds: its sphere centre (frame of stop 0), direction
    /// and radius, as solved.
    pub fn from_calibration(c: &crate::model::Calibration) -> RailSphere {
        RailSphere {
            center_mm: Point3::from(c.sphere_center_mm),
            direction: Vector3::from(c.direction),
            radius_mm: c.sphere_radius_mm,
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
    /// cos ι = |u·n| of the point's beam u at the model sphere ([`beam_cos_incidence`]).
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
    let (residual_mm, gradient) = geometric_term(model, basis, p, travel_mm);
    PointTerm {
        residual_mm,
        gradient,
        cos_incidence: beam_cos_incidence(model, p, travel_mm),
    }
}

/// The residual and gradient of [`point_term`] without the incidence (which costs a beam
/// intersection the solver's inner loop does not need).
#[inline]
fn geometric_term(
    model: &RailSphere,
    basis: &TangentBasis,
    p: &Point2<f64>,
    travel_mm: f64,
) -> (f64, Vector6<f64>) {
    let q = offset(model, p, travel_mm);
    let dist = q.norm();
    let n = if dist > 0.0 {
        q / dist
    } else {
        Vector3::zeros()
    };
    (
        dist - model.radius_mm,
        Vector6::new(
            -n.x,
            -n.y,
            -n.z,
            travel_mm * n.dot(&basis.e1),
            travel_mm * n.dot(&basis.e2),
            -1.0,
        ),
    )
}

/// Where the beam of point `p` (from the lidar at d v, direction u = p/‖p‖) meets the model
/// sphere. With c_k = c − d v the centre seen from the lidar, a = u·c_k the centre's
/// distance along the beam and δ² = ‖c_k‖² − a² the beam's closest approach:
/// ρ_model = a − √(r² − δ²) and cos ι = √(r² − δ²)/r. For a beam that misses (δ > r) the
/// square root is taken as 0, which continues ρ_model and cos ι continuously.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeamHit {
    /// ρ_model, mm.
    pub range_mm: f64,
    /// |u·n| at the hit (0 for a miss).
    pub cos_incidence: f64,
    /// Whether the beam meets the sphere.
    pub hits: bool,
}

/// The beam of `p` against the model sphere ([`BeamHit`]). A point at the origin (no beam)
/// is reported as a head-on hit at its own range.
#[inline]
pub fn beam_hit(model: &RailSphere, p: &Point2<f64>, travel_mm: f64) -> BeamHit {
    let range = p.coords.norm();
    let r = model.radius_mm;
    if range <= 0.0 || r <= 0.0 {
        return BeamHit {
            range_mm: range,
            cos_incidence: 1.0,
            hits: true,
        };
    }
    let (ux, uy) = (p.x / range, p.y / range);
    let c = &model.center_mm;
    let v = &model.direction;
    let ck = Vector3::new(
        c.x - travel_mm * v.x,
        c.y - travel_mm * v.y,
        c.z - travel_mm * v.z,
    );
    let along = ux * ck.x + uy * ck.y;
    let depth_sq = r * r - (ck.norm_squared() - along * along);
    let depth = depth_sq.max(0.0).sqrt();
    BeamHit {
        range_mm: along - depth,
        cos_incidence: (depth / r).min(1.0),
        hits: depth_sq > 0.0,
    }
}

/// cos ι of the beam through `p` where it meets the model sphere ([`beam_hit`]). It depends
/// on the beam angle and the parameters only, not on the point's range noise: the normal
/// at the noisy point itself would tilt by (range error)/r, which at grazing incidence
/// changes the weight 1/σ_g² by a large factor in step with the residual's sign and biases
/// the fit.
#[inline]
pub fn beam_cos_incidence(model: &RailSphere, p: &Point2<f64>, travel_mm: f64) -> f64 {
    beam_hit(model, p, travel_mm).cos_incidence
}

/// Smallest model incidence cosine at which [`ResidualModel::AlongBeam`] uses the
/// along-beam residual; below it (and for beams that miss) the second-order geometric one.
/// The along-beam residual's curvature in the parameters grows like 1/(r cos² ι), so this
/// only keeps the beams within ~r·cos²/2 (≈ 6·10⁻⁵ mm for r = 114) of tangency away from
/// it. It must be small: near-tangent beams carry a large share of the information (their
/// range moves like 1/cos ι with the sphere; on the paper-like scenario the beams with
/// cos ι < 0.05, ~2 per session, hold ~25 % of the Fisher information of v), and the
/// second-order geometric residual uses little of it. With 0.03 here the paper-like joint
/// RMS error was 1.030× the Cramér-Rao bound, with 0.001 1.014× (same 10 000 draws of the
/// simulator; 1.033× → 1.018× with the test generator).
pub const ALONG_BEAM_MIN_COS: f64 = 0.001;

/// How the range-noise model turns a point into a weighted residual.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ResidualModel {
    /// Geometric residual e, mean 0, σ_g = [`RangeNoise::geometric_sigma_mm`]: the model of
    /// the Cramér-Rao bound (to first order every model below has this Fisher information).
    FirstOrder,
    /// Geometric residual to second order in the range error s along the beam:
    /// e ≈ −s cos ι + s² sin²ι/(2r), so E(e) = σ_ρ² sin²ι/(2r) (subtracted) and
    /// Var e = σ_g² + σ_ρ⁴ sin⁴ι/(2r²). At grazing incidence the range noise is largest
    /// (σ₀/f) and the quadratic term rivals the linear one.
    SecondOrder,
    /// The range error along the beam, scaled to the surface normal: ẽ = −κ (ρ − ρ_model(θ))
    /// with κ = cos ι frozen at the current estimate, σ = σ_g(κ). It is exactly linear in the
    /// range noise, so it is the Gaussian likelihood of the measured ranges (the efficient
    /// estimator); to first order ẽ = e. Beams with cos ι < [`ALONG_BEAM_MIN_COS`] (or
    /// missing the model sphere) use [`ResidualModel::SecondOrder`]. The solvers' choice.
    #[default]
    AlongBeam,
}

/// Per-point residual statistics from the noise model, frozen for one iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointNoise {
    /// 1/Var of the residual, 1/mm².
    pub weight: f64,
    /// Expected geometric residual, subtracted (second order only), mm.
    pub offset_mm: f64,
    /// κ > 0: use the along-beam residual scaled by κ; 0: the geometric residual.
    pub beam_cos: f64,
    /// t = σ_ref/σ_i (σ_ref: the range σ at normal incidence): the robust loss sees t·e, so
    /// its scale (in mm at normal incidence) is applied in units of each point's own σ.
    /// 1 without a noise model.
    pub loss_scale: f64,
}

impl PointNoise {
    /// Unit weight, geometric residual, no offset (no noise model).
    pub const UNIT: PointNoise = PointNoise {
        weight: 1.0,
        offset_mm: 0.0,
        beam_cos: 0.0,
        loss_scale: 1.0,
    };

    /// The statistics of a point whose beam meets the model sphere at `cos_incidence`
    /// (0 for a miss) on a sphere of `radius_mm`.
    pub fn at(
        noise: &RangeNoise,
        model: ResidualModel,
        cos_incidence: f64,
        radius_mm: f64,
    ) -> Self {
        let c = cos_incidence.abs().min(1.0);
        let sg = noise.geometric_sigma_mm(c);
        let sigma_ref = noise.range_sigma_mm(1.0);
        let first = PointNoise {
            weight: 1.0 / (sg * sg),
            offset_mm: 0.0,
            beam_cos: 0.0,
            loss_scale: sigma_ref / sg,
        };
        let second = || {
            let sr2 = noise.range_sigma_mm(c).powi(2);
            let sin2 = 1.0 - c * c;
            let r = radius_mm.max(f64::MIN_POSITIVE);
            let var = sg * sg + sr2 * sr2 * sin2 * sin2 / (2.0 * r * r);
            PointNoise {
                weight: 1.0 / var,
                offset_mm: sr2 * sin2 / (2.0 * r),
                beam_cos: 0.0,
                loss_scale: sigma_ref * var.sqrt().recip(),
            }
        };
        match model {
            ResidualModel::FirstOrder => first,
            ResidualModel::SecondOrder => second(),
            ResidualModel::AlongBeam if c >= ALONG_BEAM_MIN_COS => PointNoise {
                beam_cos: c,
                ..first
            },
            ResidualModel::AlongBeam => second(),
        }
    }
}

/// The residual of point `p` under frozen statistics `pn`: the along-beam ẽ = −κ (‖p‖ −
/// ρ_model) when `pn.beam_cos` = κ > 0, else the geometric e − E(e).
#[inline]
pub fn residual_with(model: &RailSphere, p: &Point2<f64>, travel_mm: f64, pn: &PointNoise) -> f64 {
    if pn.beam_cos > 0.0 {
        let hit = beam_hit(model, p, travel_mm);
        -pn.beam_cos * (p.coords.norm() - hit.range_mm)
    } else {
        model.residual_mm(p, travel_mm) - pn.offset_mm
    }
}

/// Residual and gradient of point `p` under frozen statistics `pn`. For the along-beam
/// residual, implicit differentiation of E(θ, ρ_model(θ)) = 0 (E the geometric residual of
/// the point at range ρ on the beam, ∂E/∂ρ = u·n = −cos ι) gives ∂ρ_model/∂θ = ∇E(H)/cos ι
/// at the hit H, so ∂ẽ/∂θ = κ ∇E(H) / cos ι: the geometric gradient of [`point_term`] at H.
#[inline]
pub fn term_with(
    model: &RailSphere,
    basis: &TangentBasis,
    p: &Point2<f64>,
    travel_mm: f64,
    pn: &PointNoise,
) -> (f64, Vector6<f64>) {
    if pn.beam_cos > 0.0 {
        let hit = beam_hit(model, p, travel_mm);
        let range = p.coords.norm();
        if hit.hits && hit.cos_incidence > 0.0 && range > 0.0 {
            let at_hit = Point2::from(p.coords * (hit.range_mm / range));
            let (_, gradient) = geometric_term(model, basis, &at_hit, travel_mm);
            let e = -pn.beam_cos * (range - hit.range_mm);
            return (e, gradient * (pn.beam_cos / hit.cos_incidence));
        }
    }
    let (e, gradient) = geometric_term(model, basis, p, travel_mm);
    (e - pn.offset_mm, gradient)
}

/// A robust loss ρ applied to each residual of the least-squares cost. Without a noise model
/// the cost is Σ ρ(e) with e in mm; with one it is Σ ρ(t e)/σ_ref², t = σ_ref/σ_i, i.e. the
/// residual in units of its own σ, expressed in mm at normal incidence (σ_ref = the range σ
/// there): the scale is "mm for a point seen head-on", and a silhouette point with a
/// quarter of that σ is cut at a quarter of the scale. For plain least squares both are
/// Σ w e²/2.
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

    /// ψ'(e) = ρ''(e).
    #[inline]
    pub fn psi_prime(&self, e: f64) -> f64 {
        match *self {
            Loss::None => 1.0,
            Loss::Huber { scale_mm: s } => {
                if e.abs() <= s {
                    1.0
                } else {
                    0.0
                }
            }
            Loss::Cauchy { scale_mm: s } => {
                let u = e * e / (s * s);
                (1.0 - u) / ((1.0 + u) * (1.0 + u))
            }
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

/// Recomputes the per-point noise statistics at `model` into `out` (one per point, stops in
/// order, points in order; unit weights without a noise model). Reuses the allocation.
pub fn noise_terms_into(
    stops: &[&StopPoints],
    model: &RailSphere,
    noise: Option<&RangeNoise>,
    residual: ResidualModel,
    out: &mut Vec<PointNoise>,
) {
    out.clear();
    for s in stops {
        for p in &s.points_mm {
            out.push(match noise {
                Some(n) => {
                    let cos = beam_cos_incidence(model, p, s.travel_mm);
                    PointNoise::at(n, residual, cos, model.radius_mm)
                }
                None => PointNoise::UNIT,
            });
        }
    }
}

/// Keeps frozen along-beam statistics honest: every point using the along-beam residual whose
/// beam, under `model`, now meets the sphere at cos ι below [`ALONG_BEAM_MIN_COS`] or below
/// half its frozen κ gets fresh statistics (usually the second-order geometric residual).
/// Near tangency ∂ρ_model/∂θ grows like 1/cos ι, and a fit could otherwise chase one
/// grazing beam's residual by turning that beam tangent. Returns how many points changed.
pub fn revalidate_noise_terms(
    stops: &[&StopPoints],
    model: &RailSphere,
    noise: &RangeNoise,
    residual: ResidualModel,
    terms: &mut [PointNoise],
) -> usize {
    let mut changed = 0;
    let mut i = 0usize;
    for s in stops {
        for p in &s.points_mm {
            if let Some(pn) = terms.get_mut(i)
                && pn.beam_cos > 0.0
            {
                let cos = beam_cos_incidence(model, p, s.travel_mm);
                if cos < ALONG_BEAM_MIN_COS || cos < 0.5 * pn.beam_cos {
                    *pn = PointNoise::at(noise, residual, cos, model.radius_mm);
                    changed += 1;
                }
            }
            i += 1;
        }
    }
    changed
}

/// Accumulates the normal equations at `model`. `noise` holds per-point statistics as from
/// [`noise_terms_into`] (`None`: unit weights, geometric residual); the residual of each
/// point is [`term_with`]'s; `loss` adds IRLS weights.
pub fn normal_equations(
    stops: &[&StopPoints],
    model: &RailSphere,
    basis: &TangentBasis,
    noise: Option<&[PointNoise]>,
    loss: Loss,
    free_radius: bool,
) -> NormalEquations {
    let mut jtwj = Matrix6::<f64>::zeros();
    let mut gradient = Vector6::<f64>::zeros();
    let mut cost = 0.0;
    let mut weighted_sq = 0.0;
    let mut i = 0usize;
    let mut add = |e: f64, g: Vector6<f64>, w: f64, rho: f64| {
        // Symmetric rank-1 update, lower triangle only; mirrored below.
        for c in 0..6 {
            let wg = w * g[c];
            for r in c..6 {
                jtwj[(r, c)] += wg * g[r];
            }
        }
        gradient += g * (w * e);
        cost += rho;
        weighted_sq += w * e * e;
    };
    for s in stops {
        for p in &s.points_mm {
            if let Some(noise) = noise {
                let pn = noise.get(i).copied().unwrap_or(PointNoise::UNIT);
                let (e, g) = term_with(model, basis, p, s.travel_mm, &pn);
                let w_noise = pn.weight;
                let t = pn.loss_scale;
                let w = w_noise * loss.irls_weight(t * e);
                add(e, g, w, w_noise * loss.rho(t * e) / (t * t));
            } else {
                // Unit statistics: the same sums without multiplying and dividing by 1.
                let (e, g) = geometric_term(model, basis, p, s.travel_mm);
                add(e, g, loss.irls_weight(e), loss.rho(e));
            }
            i += 1;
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

/// The cost Σ w ρ(residual) at `model` with frozen per-point noise statistics, and the
/// paper's E (mean |geometric residual|) in the same pass (no allocation).
pub fn cost(
    stops: &[&StopPoints],
    model: &RailSphere,
    noise: Option<&[PointNoise]>,
    loss: Loss,
) -> (f64, f64) {
    let mut total = 0.0;
    let mut sum_abs = 0.0;
    let mut i = 0usize;
    for s in stops {
        for p in &s.points_mm {
            let geometric = model.residual_mm(p, s.travel_mm);
            sum_abs += geometric.abs();
            if let Some(noise) = noise {
                let pn = noise.get(i).copied().unwrap_or(PointNoise::UNIT);
                let e = if pn.beam_cos > 0.0 {
                    residual_with(model, p, s.travel_mm, &pn)
                } else {
                    geometric - pn.offset_mm
                };
                let t = pn.loss_scale;
                total += pn.weight * loss.rho(t * e) / (t * t);
            } else {
                // Unit statistics, as in `normal_equations`.
                total += loss.rho(geometric);
            }
            i += 1;
        }
    }
    (total, if i == 0 { 0.0 } else { sum_abs / i as f64 })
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
    /// The along-beam residual is more curved (∝ 1/(r cos³ι)); cos ι ≥ 0.1 keeps the
    /// central-difference truncation error below this.
    const JAC_TOL_ALONG_BEAM: f64 = 1e-5;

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
    fn along_beam_jacobian_matches_central_differences() {
        // Points near (not on) the sphere of a random model, seen along their beams; κ frozen.
        let mut rng = ChaCha20Rng::seed_from_u64(43);
        let noise = RangeNoise::default();
        let mut checked = 0;
        for _ in 0..400 {
            let model = random_model(&mut rng);
            let basis = TangentBasis::at(&model.direction);
            let d: f64 = rng.random_range(-150.0..150.0);
            let ck = model.center_mm - model.direction * d;
            // A beam in the scan plane toward a point of the sphere's slice, range perturbed.
            let theta = ck.y.atan2(ck.x) + rng.random_range(-0.15..0.15);
            let u = Vector3::new(theta.cos(), theta.sin(), 0.0);
            let probe = Point2::new(u.x, u.y);
            let hit = beam_hit(&model, &probe, d);
            if !hit.hits || hit.cos_incidence < 0.1 {
                continue;
            }
            let rho = hit.range_mm + rng.random_range(-3.0..3.0);
            let p = Point2::new(rho * u.x, rho * u.y);
            let pn = PointNoise::at(
                &noise,
                ResidualModel::AlongBeam,
                hit.cos_incidence,
                model.radius_mm,
            );
            assert!(pn.beam_cos > 0.0);
            let (e, g) = term_with(&model, &basis, &p, d, &pn);
            assert!((e - residual_with(&model, &p, d, &pn)).abs() < 1e-12);
            for k in 0..6 {
                let mut step = Vector6::zeros();
                step[k] = FD_STEP;
                let plus = residual_with(&retract(&model, &basis, &step, true), &p, d, &pn);
                let minus = residual_with(&retract(&model, &basis, &(-step), true), &p, d, &pn);
                let fd = (plus - minus) / (2.0 * FD_STEP);
                let err = (fd - g[k]).abs();
                assert!(
                    err < JAC_TOL_ALONG_BEAM,
                    "param {k}: fd {fd} vs {}: {err} < {JAC_TOL_ALONG_BEAM}?",
                    g[k]
                );
                checked += 1;
            }
        }
        assert!(checked >= 600, "only {checked} derivatives checked");
    }

    #[test]
    fn along_beam_residual_is_the_range_error_times_cos() {
        // A head-on beam: ρ_model = distance − r, κ = 1, so ẽ = −(ρ − ρ_model) = e exactly.
        let model = RailSphere {
            center_mm: Point3::new(0.0, 500.0, 0.0),
            direction: Vector3::z(),
            radius_mm: 100.0,
        };
        let noise = RangeNoise::default();
        let pn = PointNoise::at(&noise, ResidualModel::AlongBeam, 1.0, 100.0);
        let p = Point2::new(0.0, 402.5);
        assert!((residual_with(&model, &p, 0.0, &pn) - (-2.5)).abs() < 1e-12);
        assert!((model.residual_mm(&p, 0.0) - (-2.5)).abs() < 1e-12);
        // Grazing beams fall back to the second-order geometric residual.
        let pn = PointNoise::at(
            &noise,
            ResidualModel::AlongBeam,
            0.5 * ALONG_BEAM_MIN_COS,
            100.0,
        );
        assert_eq!(pn.beam_cos, 0.0);
        assert!(pn.offset_mm > 0.0);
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
                let d2 = (loss.rho(e + h) - 2.0 * loss.rho(e) + loss.rho(e - h)) / (h * h);
                if (e.abs() - 1.5).abs() > 1e-3 {
                    assert!(
                        (d2 - loss.psi_prime(e)).abs() < 1e-3,
                        "{loss:?} ψ' at {e}: {d2}"
                    );
                }
                assert!(
                    (d - loss.irls_weight(e) * e).abs() < 1e-7,
                    "{loss:?} at {e}"
                );
            }
        }
    }
}
