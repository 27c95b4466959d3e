//! The joint model with extra parameters, for the rail-scale, range-bias and radius checks.
//!
//! Model: a return at range ρ along beam u of a stop at reported travel d lies, in frame 0,
//! at P = (ρ − β) u + s d v, and should lie on the sphere (c, r). s is the true travel per
//! reported rail mm (1 for a correct rail), β the lidar's range bias (ρ reads β too long).
//! For fixed (s, β) this is the joint model of [`crate::solver::geometry`] on transformed
//! stops (points p − β u, travels s d), so the residual and its c, v, r gradient are
//! [`geometry::term_with`]'s; the extra columns follow from the chain rule:
//!
//! - ∂e/∂s = −d (∂e/∂c)·v, since e depends on c and s d v only through c − s d v (true of the
//!   geometric and of the along-beam residual, whose ρ_model depends on c − d v);
//! - ∂e/∂β = κ for the along-beam residual ẽ = −κ(‖p′‖ − ρ_model) (‖p′‖ = ρ − β), and −n·u
//!   for the geometric one (n the outward normal at the point).
//!
//! Parameters θ = (c_x, c_y, c_z, a, b[, r][, s][, β]) in that order; the fit is Levenberg-
//! Marquardt from a warm start (the calibration's solution), with the solver's per-point
//! noise statistics refreshed at the first [`NOISE_REFRESHES`] iterations, and the
//! covariance σ̂² (JᵀWJ)⁻¹ with σ̂² = Σ w e² / (N − p).

use nalgebra::{DMatrix, DVector, Point2, Vector3};

use crate::solver::StopPoints;
use crate::solver::crlb::inverse_spd;
use crate::solver::geometry::{self, PointNoise, RailSphere, TangentBasis};
use crate::solver::joint::{JointOptions, NOISE_REFRESHES};
use crate::solver::solution::SolveError;

/// Which extra parameters are free.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Extra {
    /// The sphere radius r.
    pub radius: bool,
    /// The rail scale s.
    pub scale: bool,
    /// The range bias β.
    pub bias: bool,
}

/// The result of [`fit`].
#[derive(Debug, Clone, PartialEq)]
pub struct ExtendedFit {
    /// Centre, direction, radius at the estimate (on the transformed stops).
    pub model: RailSphere,
    /// s (1 when not free).
    pub scale: f64,
    /// β, mm (0 when not free).
    pub bias_mm: f64,
    /// σ̂² (JᵀWJ)⁻¹ in the layout of the module docs.
    pub covariance: DMatrix<f64>,
    /// Index of r in θ, when free.
    pub radius_index: Option<usize>,
    /// Index of s in θ, when free.
    pub scale_index: Option<usize>,
    /// Index of β in θ, when free.
    pub bias_index: Option<usize>,
    /// σ̂².
    pub residual_variance: f64,
    /// Whether a convergence test was met (else the iteration limit).
    pub converged: bool,
}

impl ExtendedFit {
    /// 1-σ of parameter `i` (0 when absent).
    pub fn sigma(&self, index: Option<usize>) -> f64 {
        index.map_or(0.0, |i| self.covariance[(i, i)].max(0.0).sqrt())
    }
}

/// The stops with travels s d and points p − β u.
pub fn transformed(stops: &[&StopPoints], scale: f64, bias_mm: f64) -> Vec<StopPoints> {
    stops
        .iter()
        .map(|s| StopPoints {
            stop_index: s.stop_index,
            travel_mm: scale * s.travel_mm,
            points_mm: s
                .points_mm
                .iter()
                .map(|p| {
                    let rho = p.coords.norm();
                    if rho > 0.0 && bias_mm != 0.0 {
                        Point2::from(p.coords * ((rho - bias_mm) / rho))
                    } else {
                        *p
                    }
                })
                .collect(),
        })
        .collect()
}

struct Layout {
    p: usize,
    radius: Option<usize>,
    scale: Option<usize>,
    bias: Option<usize>,
}

impl Layout {
    fn new(extra: Extra) -> Layout {
        let mut p = 5;
        let mut next = || {
            p += 1;
            p - 1
        };
        let radius = extra.radius.then(&mut next);
        let scale = extra.scale.then(&mut next);
        let bias = extra.bias.then(&mut next);
        Layout {
            p,
            radius,
            scale,
            bias,
        }
    }
}

/// One point's residual and Jacobian row in the extended layout. `p` is the transformed
/// point, `d` the reported travel and `d_scaled` = s d.
#[allow(clippy::too_many_arguments)]
fn row(
    model: &RailSphere,
    basis: &TangentBasis,
    layout: &Layout,
    p: &Point2<f64>,
    d: f64,
    d_scaled: f64,
    pn: &PointNoise,
    out: &mut DVector<f64>,
) -> f64 {
    let (e, g) = geometry::term_with(model, basis, p, d_scaled, pn);
    for k in 0..5 {
        out[k] = g[k];
    }
    if let Some(i) = layout.radius {
        out[i] = g[geometry::RADIUS];
    }
    if let Some(i) = layout.scale {
        let v = &model.direction;
        out[i] = -d * (g[0] * v.x + g[1] * v.y + g[2] * v.z);
    }
    if let Some(i) = layout.bias {
        let range = p.coords.norm();
        let along = pn.beam_cos > 0.0 && range > 0.0 && {
            let hit = geometry::beam_hit(model, p, d_scaled);
            hit.hits && hit.cos_incidence > 0.0
        };
        out[i] = if along {
            pn.beam_cos
        } else if range > 0.0 {
            let q =
                Vector3::new(p.x, p.y, 0.0) + model.direction * d_scaled - model.center_mm.coords;
            let n = q.try_normalize(0.0).unwrap_or_else(Vector3::zeros);
            -(n.x * p.x + n.y * p.y) / range
        } else {
            0.0
        };
    }
    e
}

struct Normal {
    h: DMatrix<f64>,
    g: DVector<f64>,
    cost: f64,
    weighted_sq: f64,
    points: usize,
}

fn normal_equations(
    stops: &[&StopPoints],
    state: &State,
    layout: &Layout,
    terms: &[PointNoise],
    opts: &JointOptions,
    robust: bool,
) -> Normal {
    let moved = transformed(stops, state.scale, state.bias_mm);
    let basis = TangentBasis::at(&state.model.direction);
    let mut h = DMatrix::zeros(layout.p, layout.p);
    let mut g = DVector::zeros(layout.p);
    let mut r = DVector::zeros(layout.p);
    let (mut cost, mut weighted_sq, mut i) = (0.0, 0.0, 0usize);
    for (orig, s) in stops.iter().zip(&moved) {
        for p in &s.points_mm {
            let pn = terms.get(i).copied().unwrap_or(PointNoise::UNIT);
            i += 1;
            let e = row(
                &state.model,
                &basis,
                layout,
                p,
                orig.travel_mm,
                s.travel_mm,
                &pn,
                &mut r,
            );
            let t = pn.loss_scale;
            let w = if robust {
                pn.weight * opts.loss.irls_weight(t * e)
            } else {
                pn.weight
            };
            h.ger(w, &r, &r, 1.0);
            g.axpy(w * e, &r, 1.0);
            cost += pn.weight * opts.loss.rho(t * e) / (t * t);
            weighted_sq += w * e * e;
        }
    }
    Normal {
        h,
        g,
        cost,
        weighted_sq,
        points: i,
    }
}

fn cost(stops: &[&StopPoints], state: &State, terms: &[PointNoise], opts: &JointOptions) -> f64 {
    let moved = transformed(stops, state.scale, state.bias_mm);
    let refs: Vec<&StopPoints> = moved.iter().collect();
    geometry::cost(&refs, &state.model, Some(terms), opts.loss).0
}

#[derive(Debug, Clone, Copy)]
struct State {
    model: RailSphere,
    scale: f64,
    bias_mm: f64,
}

fn retract(state: &State, layout: &Layout, step: &DVector<f64>) -> State {
    let basis = TangentBasis::at(&state.model.direction);
    let mut s6 = nalgebra::Vector6::zeros();
    for k in 0..5 {
        s6[k] = step[k];
    }
    if let Some(i) = layout.radius {
        s6[geometry::RADIUS] = step[i];
    }
    State {
        model: geometry::retract(&state.model, &basis, &s6, layout.radius.is_some()),
        scale: state.scale + layout.scale.map_or(0.0, |i| step[i]),
        bias_mm: state.bias_mm + layout.bias.map_or(0.0, |i| step[i]),
    }
}

fn refresh(stops: &[&StopPoints], state: &State, opts: &JointOptions, terms: &mut Vec<PointNoise>) {
    let moved = transformed(stops, state.scale, state.bias_mm);
    let refs: Vec<&StopPoints> = moved.iter().collect();
    geometry::noise_terms_into(
        &refs,
        &state.model,
        opts.noise.as_ref(),
        opts.residual,
        terms,
    );
}

/// Fits the extended model from `start` (s = 1, β = 0). With `extra.radius` false the
/// radius is held at `start.radius_mm`.
///
/// # Errors
/// Singular normal equations (a parameter the data cannot determine), too few points.
pub fn fit(
    stops: &[&StopPoints],
    start: &RailSphere,
    opts: &JointOptions,
    extra: Extra,
) -> Result<ExtendedFit, SolveError> {
    fit_with(stops, start, opts, extra, true)
}

/// [`fit`], with the noise statistics either refreshed like the solver's (`refresh`) or
/// frozen at `start` for the whole fit, apart from beams that turn (nearly) tangent
/// ([`geometry::revalidate_noise_terms`], as in the solver); the covariance is still
/// evaluated at the estimate. Frozen statistics make fits of subsets of one session differ by their data
/// only, not by how grazing beams' weights moved with the estimate.
///
/// # Errors
/// As [`fit`].
pub fn fit_with(
    stops: &[&StopPoints],
    start: &RailSphere,
    opts: &JointOptions,
    extra: Extra,
    refresh_noise: bool,
) -> Result<ExtendedFit, SolveError> {
    let layout = Layout::new(extra);
    let mut state = State {
        model: *start,
        scale: 1.0,
        bias_mm: 0.0,
    };
    let mut terms = Vec::new();
    let mut lambda = 1e-4;
    let mut converged = false;
    for m in 0..100 {
        if (refresh_noise && m < NOISE_REFRESHES) || terms.is_empty() {
            refresh(stops, &state, opts, &mut terms);
        } else if let Some(n) = &opts.noise {
            // As the solver does: beams that turned (nearly) tangent get fresh statistics.
            let moved = transformed(stops, state.scale, state.bias_mm);
            let refs: Vec<&StopPoints> = moved.iter().collect();
            geometry::revalidate_noise_terms(&refs, &state.model, n, opts.residual, &mut terms);
        }
        let ne = normal_equations(stops, &state, &layout, &terms, opts, true);
        if ne.points <= layout.p {
            return Err(SolveError::TooFewPoints {
                points: ne.points,
                required: layout.p + 1,
            });
        }
        let sigma2 = ne.weighted_sq / (ne.points - layout.p) as f64;
        let mut accepted = None;
        while lambda < 1e16 {
            let mut damped = ne.h.clone();
            for j in 0..layout.p {
                damped[(j, j)] += lambda * ne.h[(j, j)].max(1e-300);
            }
            let Some(step) = damped.cholesky().map(|c| c.solve(&(-&ne.g))) else {
                lambda *= 10.0;
                continue;
            };
            if !step.iter().all(|x| x.is_finite()) {
                lambda *= 10.0;
                continue;
            }
            let trial = retract(&state, &layout, &step);
            let c = cost(stops, &trial, &terms, opts);
            if c.is_finite() && c <= ne.cost && trial.model.radius_mm > 0.0 && trial.scale > 0.0 {
                lambda = (lambda / 3.0).max(1e-12);
                accepted = Some((trial, step, c));
                break;
            }
            lambda *= 4.0;
        }
        let Some((trial, step, trial_cost)) = accepted else {
            converged = true;
            break;
        };
        let mahalanobis2 = step.dot(&(&ne.h * &step));
        let scale = state.model.center_mm.coords.norm() + state.model.radius_mm;
        let tiny = step.iter().take(3).map(|x| x * x).sum::<f64>().sqrt() / scale < 1e-12
            && step.iter().skip(3).all(|x| x.abs() < 1e-12);
        state = trial;
        if (m >= NOISE_REFRESHES || !refresh_noise)
            && (mahalanobis2 <= 1e-12 * sigma2 || tiny || ne.cost - trial_cost <= 1e-15 * ne.cost)
        {
            converged = true;
            break;
        }
    }
    // Covariance at the estimate with fresh statistics and no robust re-weighting.
    refresh(stops, &state, opts, &mut terms);
    let ne = normal_equations(stops, &state, &layout, &terms, opts, false);
    if ne.points <= layout.p {
        return Err(SolveError::TooFewPoints {
            points: ne.points,
            required: layout.p + 1,
        });
    }
    let residual_variance = ne.weighted_sq / (ne.points - layout.p) as f64;
    let covariance = inverse_spd(&ne.h)? * residual_variance;
    Ok(ExtendedFit {
        model: state.model,
        scale: state.scale,
        bias_mm: state.bias_mm,
        covariance,
        radius_index: layout.radius,
        scale_index: layout.scale,
        bias_index: layout.bias,
        residual_variance,
        converged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::geometry::ResidualModel;
    use crate::solver::noise::RangeNoise;
    use nalgebra::Point3;

    /// Central differences in f64; see `geometry`'s tests.
    const JAC_TOL: f64 = 1e-5;
    const FD_STEP: f64 = 1e-6;

    #[test]
    fn extra_columns_match_central_differences() {
        let model = RailSphere {
            center_mm: Point3::new(30.0, 500.0, 60.0),
            direction: Vector3::new(0.06, -0.08, 1.0).normalize(),
            radius_mm: 114.0,
        };
        let layout = Layout::new(Extra {
            radius: true,
            scale: true,
            bias: true,
        });
        let basis = TangentBasis::at(&model.direction);
        let noise = RangeNoise::default();
        let mut checked = 0;
        for (k, d) in [0.0, 20.0, 45.0, 90.0, 130.0].into_iter().enumerate() {
            let ck = model.center_mm - model.direction * d;
            for j in -6..=6 {
                let theta = ck.y.atan2(ck.x) + 0.03 * j as f64;
                let u = Point2::new(theta.cos(), theta.sin());
                let hit = geometry::beam_hit(&model, &u, d);
                if !hit.hits {
                    continue;
                }
                let rho = hit.range_mm + 0.7 * ((k + 1) as f64) - 1.5;
                let p = Point2::from(u.coords * rho);
                for residual in [ResidualModel::AlongBeam, ResidualModel::FirstOrder] {
                    let pn = PointNoise::at(&noise, residual, hit.cos_incidence, 114.0);
                    let mut r = DVector::zeros(layout.p);
                    row(&model, &basis, &layout, &p, d, d, &pn, &mut r);
                    // Residual of the point at (s, β) = (1 + δs, δβ).
                    let at = |ds: f64, db: f64| {
                        let rho = p.coords.norm();
                        let q = Point2::from(p.coords * ((rho - db) / rho));
                        geometry::residual_with(&model, &q, (1.0 + ds) * d, &pn)
                    };
                    for (col, (ds, db)) in [
                        (layout.scale, (FD_STEP, 0.0)),
                        (layout.bias, (0.0, FD_STEP)),
                    ] {
                        let fd = (at(ds, db) - at(-ds, -db)) / (2.0 * FD_STEP);
                        let i = col.expect("free");
                        let err = (fd - r[i]).abs();
                        assert!(err < JAC_TOL, "{residual:?} d {d}: fd {fd} vs {}", r[i]);
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 150, "{checked}");
    }
}
