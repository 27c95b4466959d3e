//! The joint method: maximum-likelihood estimate of (sphere centre c, rail direction v[,
//! radius r]) by Levenberg-Marquardt on the geometric residual e = ‖p + d_k v − c‖ − r
//! (model, parameterisation and Jacobian in [`super::geometry`]).
//!
//! Cost: Σ w_i ρ(e_i) with ρ the robust loss (applied to the residual in mm). Without a noise
//! model e_i is the geometric residual with unit weights. With one, each point's residual
//! and weight follow [`ResidualModel`] at the incidence angle the current estimate predicts
//! for its beam; the default, [`ResidualModel::AlongBeam`], uses the range error along the
//! beam scaled to the surface normal (to first order the geometric residual, exactly linear
//! in the range noise: the Gaussian likelihood of the ranges), w_i = 1/σ_g,i², and the
//! second-order geometric residual for grazing beams. The geometric residual with
//! first-order weights 1/σ_g² alone is not enough: at grazing incidence σ_g → 0 while the
//! residual's quadratic term in the (then largest) range noise does not; on the paper-like
//! scenario it lands 4.1× the Cramér-Rao bound (1.57× with σ_g taken at the noisy point's
//! own normal), the second-order geometric residual 1.055×, the along-beam residual 1.014×
//! (10 000 draws of `sim::scenario("paper-like")`; see [`geometry::ALONG_BEAM_MIN_COS`] for
//! why it must be used down to nearly tangent beams). The robust loss sees each residual in units of its own σ
//! (see [`Loss`]).
//!
//! Each iteration builds JᵀWJ (with the loss's IRLS weights) and Jᵀ W ψ(e) point by point
//! (no dense Jacobian, no allocation in the loop) and tries damped steps
//! (JᵀWJ + λ diag JᵀWJ) δ = −g until the cost, with the same frozen noise statistics,
//! falls (λ then updated from the gain ratio, Nielsen 1999). The noise statistics are
//! recomputed at the current estimate for the first [`NOISE_REFRESHES`] iterations, then
//! kept (see there).
//!
//! Start: [`super::initial::closed_form`]. The cost is mirror-symmetric in (v_z, c_z); the
//! sign `rail_toward` asks for is applied at the end. Termination is data
//! ([`Termination`]); the last iterate is always returned.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::Vector6;

use super::StopPoints;
use super::geometry::{self, RailSphere, TangentBasis};
pub use super::geometry::{Loss, ResidualModel};
use super::initial::closed_form_on;
use super::noise::RangeNoise;
use super::solution::{
    Assembly, Convergence, Solution, SolveError, Termination, apply_rail_toward, assemble, record,
    usable_stops,
};
use crate::model::{IterationRecord, Method, RailToward};

/// Convergence tolerances of the joint solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerances {
    /// Stop when the step is below this, relative: ‖δc‖/(‖c‖ + r), ‖(δa, δb)‖ (rad) and
    /// |δr|/r all below it. Default: 1e-10.
    pub step: f64,
    /// Stop when the step is below this many standard deviations of the estimate:
    /// √(δᵀ JᵀWJ δ) ≤ this × σ̂, σ̂² the weighted residual variance. It never triggers on
    /// noise-free data (σ̂ → 0), where `step` ends the iteration. Default: 1e-4.
    pub step_sigma: f64,
    /// Stop when the cost falls by less than this fraction. Default: 1e-15.
    pub cost: f64,
    /// Stop when every gradient entry, scaled by √diag(JᵀWJ), is below this times √cost.
    /// Default: 1e-12.
    pub gradient: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Tolerances {
            step: 1e-10,
            step_sigma: 1e-4,
            cost: 1e-15,
            gradient: 1e-12,
        }
    }
}

impl Tolerances {
    /// The stopping rules after an accepted step, shared by the Levenberg-Marquardt solvers:
    /// every relative step component in `steps` at most `step`, or the step within
    /// `step_sigma` standard deviations (δᵀHδ = `mahalanobis2` against σ̂² =
    /// `weighted_sq` / `dof`), or the cost falling from `cost` to `trial_cost` by less than
    /// the fraction `cost`. `None`: go on.
    pub(crate) fn converged(
        &self,
        steps: &[f64],
        mahalanobis2: f64,
        (weighted_sq, dof): (f64, usize),
        (cost, trial_cost): (f64, f64),
    ) -> Option<Termination> {
        let sigma2 = weighted_sq / dof.max(1) as f64;
        let within_sigma = mahalanobis2 <= self.step_sigma * self.step_sigma * sigma2;
        if steps.iter().all(|&s| s <= self.step) || within_sigma {
            return Some(Termination::Converged {
                criterion: Convergence::StepSize,
            });
        }
        (cost - trial_cost <= self.cost * cost).then_some(Termination::Converged {
            criterion: Convergence::CostChange,
        })
    }
}

/// Options of [`solve`].
#[derive(Debug, Clone)]
pub struct JointOptions {
    /// Sphere radius, mm: fixed, or ignored (the closed form starts it) with `free_radius`.
    /// No default: `Default` leaves NaN, which [`solve`] rejects unless `free_radius`.
    pub radius_mm: f64,
    /// Estimate the radius too. Default: false.
    pub free_radius: bool,
    /// Robust loss. Default: none.
    pub loss: Loss,
    /// Range-noise model for per-point weights 1/σ_g². Default: none (unit weights).
    pub noise: Option<RangeNoise>,
    /// How the noise model weights each point (with `noise` only). Default: along-beam.
    /// [`ResidualModel::FirstOrder`] is the Cramér-Rao bound's model but a poor fit weighting
    /// (it trusts silhouette points far too much).
    pub residual: ResidualModel,
    /// Sign convention of v_z. Default: +z.
    pub rail_toward: RailToward,
    /// Iteration limit. Default: 100.
    pub max_iterations: usize,
    /// Convergence tolerances.
    pub tolerances: Tolerances,
    /// Raised by another thread to stop early; checked every iteration. Default: none.
    pub cancel: Option<Arc<AtomicBool>>,
}

impl Default for JointOptions {
    fn default() -> Self {
        JointOptions {
            radius_mm: f64::NAN,
            free_radius: false,
            loss: Loss::None,
            noise: None,
            residual: ResidualModel::AlongBeam,
            rail_toward: RailToward::PlusZ,
            max_iterations: 100,
            tolerances: Tolerances::default(),
            cancel: None,
        }
    }
}

impl JointOptions {
    /// Default options with a known radius.
    pub fn with_radius(radius_mm: f64) -> JointOptions {
        JointOptions {
            radius_mm,
            ..JointOptions::default()
        }
    }
}

/// Joint solve without an observer. See [`solve_with_observer`].
///
/// # Errors
/// Invalid input only (see [`SolveError`]).
pub fn solve(stops: &[StopPoints], opts: &JointOptions) -> Result<Solution, SolveError> {
    solve_with_observer(stops, opts, &mut |_| {})
}

/// Joint solve; `observer` sees E_m and v_m of the initial estimate (m = 0) and of every
/// accepted iteration.
///
/// # Errors
/// Invalid input only: too few usable stops or points, one rail position, non-finite input,
/// a missing radius, invalid options, singular normal equations.
pub fn solve_with_observer(
    stops: &[StopPoints],
    opts: &JointOptions,
    observer: &mut dyn FnMut(&IterationRecord),
) -> Result<Solution, SolveError> {
    check_options(opts)?;
    let usable = usable_stops(stops)?;
    let start = closed_form_start(&usable, opts)?;
    finish(usable, start, opts, observer)
}

/// The closed-form estimate the solver starts from (with the known radius unless free).
fn closed_form_start(
    usable: &super::solution::Usable<'_>,
    opts: &JointOptions,
) -> Result<RailSphere, SolveError> {
    let radius = (!opts.free_radius).then_some(opts.radius_mm);
    let init = closed_form_on(&usable.stops, usable.points, radius, opts.rail_toward)?;
    Ok(RailSphere {
        center_mm: init.center_mm,
        direction: init.direction,
        radius_mm: init.radius_mm,
    })
}

/// The joint estimate alone (Levenberg-Marquardt from `start`, else from the closed form;
/// the sign `rail_toward` asks for), for callers that need the sphere and not its
/// statistics: no covariance, residual statistics or warnings are computed ([`solve`]
/// spends about a fifth of a small problem's time on them). The sphere finder's
/// preliminary fits use it, each started from the fit of nearly the same points before it
/// (or of the same points with the radius known), which saves a few iterations and gives
/// the same minimum to the solver's tolerances. With a known radius the start's radius is
/// replaced by `opts.radius_mm`.
///
/// # Errors
/// As [`solve_with_observer`], and a non-finite or non-positive-radius result; not the
/// statistics' errors (a singular covariance).
pub(crate) fn fit(
    stops: &[StopPoints],
    start: Option<&RailSphere>,
    opts: &JointOptions,
) -> Result<RailSphere, SolveError> {
    check_options(opts)?;
    let usable = usable_stops(stops)?;
    let start = match start.and_then(|s| warm_start(s, opts)) {
        Some(s) => s,
        None => closed_form_start(&usable, opts)?,
    };
    let (model, _, _) = levenberg_marquardt(&usable.stops, start, opts, &mut |_| {});
    let model = apply_rail_toward(model, opts.rail_toward);
    if !model.is_finite() || model.radius_mm <= 0.0 {
        return Err(SolveError::NonFiniteResult(format!(
            "centre {:?}, direction {:?}, radius {}",
            model.center_mm, model.direction, model.radius_mm
        )));
    }
    Ok(model)
}

/// Joint solve started from `start` instead of the closed form: a warm start from the
/// solution of a related problem (the same session less a stop, half of it, the radius
/// freed). With a known radius the start's radius is replaced by `opts.radius_mm`.
///
/// # Errors
/// As [`solve_with_observer`], and a non-finite or degenerate start.
pub fn solve_from(
    stops: &[StopPoints],
    start: &RailSphere,
    opts: &JointOptions,
) -> Result<Solution, SolveError> {
    check_options(opts)?;
    let Some(start) = warm_start(start, opts) else {
        return Err(SolveError::InvalidOption(format!(
            "warm start: centre {:?}, direction {:?}, radius {} mm",
            start.center_mm, start.direction, start.radius_mm
        )));
    };
    let usable = usable_stops(stops)?;
    finish(usable, start, opts, &mut |_| {})
}

/// `start` made a start for `opts`: the direction normalised, the radius replaced by
/// `opts.radius_mm` when known; `None` when it is not finite, has no direction or no
/// positive radius.
fn warm_start(start: &RailSphere, opts: &JointOptions) -> Option<RailSphere> {
    let start = RailSphere {
        center_mm: start.center_mm,
        direction: start.direction.try_normalize(1e-12)?,
        radius_mm: if opts.free_radius {
            start.radius_mm
        } else {
            opts.radius_mm
        },
    };
    (start.is_finite() && start.radius_mm > 0.0).then_some(start)
}

/// The option checks shared by both entry points.
fn check_options(opts: &JointOptions) -> Result<(), SolveError> {
    let radius_ok = opts.radius_mm.is_finite() && opts.radius_mm > 0.0;
    if !opts.free_radius && !radius_ok {
        return Err(SolveError::MissingRadius {
            radius_mm: opts.radius_mm,
        });
    }
    if !opts.loss.is_valid() {
        return Err(SolveError::InvalidOption(format!(
            "loss {:?}: scale must be > 0",
            opts.loss
        )));
    }
    if let Some(n) = &opts.noise
        && !(n.sigma_mm.is_finite() && n.sigma_mm > 0.0)
    {
        return Err(SolveError::InvalidOption(format!(
            "noise σ₀ must be positive, got {} mm",
            n.sigma_mm
        )));
    }
    Ok(())
}

/// LM from `start` on the usable stops, then the [`Solution`].
fn finish(
    usable: super::solution::Usable<'_>,
    start: RailSphere,
    opts: &JointOptions,
    observer: &mut dyn FnMut(&IterationRecord),
) -> Result<Solution, SolveError> {
    let (model, iterations, termination) =
        levenberg_marquardt(&usable.stops, start, opts, observer);
    assemble(Assembly {
        method: Method::Joint,
        stops: &usable.stops,
        model,
        rail_toward: opts.rail_toward,
        free_radius: opts.free_radius,
        noise: opts.noise.as_ref(),
        residual_model: opts.residual,
        loss: opts.loss,
        iterations,
        termination,
        warnings: usable.warnings,
    })
}

/// The per-point noise statistics (weights, κ, offsets) are recomputed at the first this
/// many iterations and then kept. Recomputing them every iteration turns LM into a
/// fixed-point iteration that converges only linearly (the weights of grazing beams are
/// very sensitive to the estimate: factor ~0.6 per iteration on the paper-like scenario);
/// after two refreshes the weights come from an estimate within a few % of σ of the final
/// one, and the estimate moves by a few % of σ against full re-weighting, with no gain in
/// Monte-Carlo accuracy from re-weighting every iteration (`examples/accuracy.rs`). After that only along-beam points whose beam has turned
/// (nearly) tangent are refreshed ([`geometry::revalidate_noise_terms`]).
pub const NOISE_REFRESHES: usize = 2;

/// Initial damping, relative to diag(JᵀWJ).
const LAMBDA_START: f64 = 1e-4;
/// Damping above which no step is tried any more.
const LAMBDA_MAX: f64 = 1e16;

/// Nielsen's (1999) damping update after an accepted step: the gain ratio ρ = actual over
/// predicted decrease (`predicted` = δᵀ(λ D δ − g), twice the model's decrease) scales λ by
/// max(1 − (2ρ − 1)³, 1/3), floored at 1e-12.
pub(crate) fn nielsen_damping(lambda: f64, actual_decrease: f64, predicted: f64) -> f64 {
    let gain = actual_decrease / (0.5 * predicted).max(f64::MIN_POSITIVE);
    let factor = (1.0 - (2.0 * gain - 1.0).powi(3)).max(1.0 / 3.0);
    (lambda * factor).max(1e-12)
}

/// LM on `stops` from `start`. Returns the last iterate, the error curve, the termination.
pub(crate) fn levenberg_marquardt(
    stops: &[&StopPoints],
    start: RailSphere,
    opts: &JointOptions,
    observer: &mut dyn FnMut(&IterationRecord),
) -> (RailSphere, Vec<IterationRecord>, Termination) {
    let noise = opts.noise.as_ref();
    let tol = opts.tolerances;
    let mut model = start;
    let mut iterations = Vec::with_capacity(opts.max_iterations.min(1000) + 1);
    let first = record(0, stops, &model);
    observer(&first);
    iterations.push(first);
    let total: usize = stops.iter().map(|s| s.points_mm.len()).sum();
    let mut weights = Vec::with_capacity(total);
    let mut lambda = LAMBDA_START;
    let mut termination = Termination::MaxIterations;
    for m in 1..=opts.max_iterations {
        if opts
            .cancel
            .as_ref()
            .is_some_and(|c| c.load(Ordering::Relaxed))
        {
            termination = Termination::Cancelled;
            break;
        }
        if m <= NOISE_REFRESHES {
            geometry::noise_terms_into(stops, &model, noise, opts.residual, &mut weights);
        } else if let Some(n) = noise {
            geometry::revalidate_noise_terms(stops, &model, n, opts.residual, &mut weights);
        }
        let w = noise.map(|_| weights.as_slice());
        let basis = TangentBasis::at(&model.direction);
        let ne = geometry::normal_equations(stops, &model, &basis, w, opts.loss, opts.free_radius);
        // Scaled gradient test: |g_j| / √H_jj against √cost.
        let grad_small = (0..6).all(|j| {
            let h = ne.jtwj[(j, j)].max(f64::MIN_POSITIVE);
            ne.gradient[j].abs() / h.sqrt() <= tol.gradient * (2.0 * ne.cost).sqrt().max(1e-300)
        });
        if grad_small || ne.cost == 0.0 {
            termination = Termination::Converged {
                criterion: Convergence::Gradient,
            };
            break;
        }
        let mut accepted = None;
        while lambda <= LAMBDA_MAX {
            let mut damped = ne.jtwj;
            for j in 0..6 {
                damped[(j, j)] += lambda * ne.jtwj[(j, j)].max(1e-300);
            }
            let step: Option<Vector6<f64>> = damped.cholesky().map(|c| c.solve(&(-ne.gradient)));
            let Some(step) = step.filter(|s| s.iter().all(|x| x.is_finite())) else {
                lambda *= 10.0;
                continue;
            };
            let trial = geometry::retract(&model, &basis, &step, opts.free_radius);
            let (trial_cost, trial_mean_abs) = geometry::cost(stops, &trial, w, opts.loss);
            if trial_cost.is_finite() && trial_cost < ne.cost && trial.radius_mm > 0.0 {
                // Nielsen's damping update from the gain ratio (actual over predicted
                // decrease): λ shrinks by up to 3 when the quadratic model is good and
                // grows when it is poor. Near-tangent beams make the model poor (their
                // residual bends like 1/cos² ι); always shrinking λ then zig-zags for
                // tens of iterations.
                let mut predicted = 0.0;
                for j in 0..6 {
                    predicted +=
                        step[j] * (lambda * ne.jtwj[(j, j)].max(1e-300) * step[j] - ne.gradient[j]);
                }
                lambda = nielsen_damping(lambda, ne.cost - trial_cost, predicted);
                accepted = Some((trial, trial_cost, trial_mean_abs, step));
                break;
            }
            lambda *= 4.0;
        }
        let Some((trial, trial_cost, trial_mean_abs, step)) = accepted else {
            termination = Termination::Converged {
                criterion: Convergence::NoFurtherDecrease,
            };
            break;
        };
        model = trial;
        let rec = IterationRecord {
            m,
            mean_abs_residual_mm: trial_mean_abs,
            direction: [model.direction.x, model.direction.y, model.direction.z],
        };
        observer(&rec);
        iterations.push(rec);
        let scale = model.center_mm.coords.norm() + model.radius_mm;
        let dc = step.fixed_rows::<3>(geometry::CENTER).norm() / scale;
        let dv = step.fixed_rows::<2>(geometry::DIRECTION).norm();
        let dr = if opts.free_radius {
            step[geometry::RADIUS].abs() / model.radius_mm
        } else {
            0.0
        };
        let dof = ne
            .points
            .saturating_sub(crate::solver::crlb::parameter_count(opts.free_radius));
        let mahalanobis2 = step.dot(&(ne.jtwj * step));
        if let Some(t) = tol.converged(
            &[dc, dv, dr],
            mahalanobis2,
            (ne.weighted_sq, dof),
            (ne.cost, trial_cost),
        ) {
            termination = t;
            break;
        }
    }
    (model, iterations, termination)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::synth::{Scene, angle_between};
    use nalgebra::Vector3;
    use rand::SeedableRng;
    use rand_chacha::ChaCha20Rng;

    const EXACT_ANGLE_RAD: f64 = 1e-9;
    const EXACT_MM: f64 = 1e-7;

    #[test]
    fn noise_free_joint_is_exact_with_known_and_free_radius() {
        let mut rng = ChaCha20Rng::seed_from_u64(5);
        let mut scene = Scene::paper_like();
        scene.noise = None;
        let stops = scene.scan(&mut rng);
        for free in [false, true] {
            let opts = JointOptions {
                free_radius: free,
                ..JointOptions::with_radius(114.0)
            };
            let sol = solve(&stops, &opts).expect("solve");
            let angle = angle_between(&sol.direction, &scene.direction);
            assert!(angle < EXACT_ANGLE_RAD, "{angle} < {EXACT_ANGLE_RAD}?");
            assert!((sol.sphere_center_mm - scene.center_mm).norm() < EXACT_MM);
            assert!((sol.sphere_radius_mm - 114.0).abs() < EXACT_MM);
            assert!(sol.termination.was_successful(), "{:?}", sol.termination);
            assert!(sol.rms_residual_mm < 1e-8);
            assert_eq!(sol.radius_estimated, free);
        }
    }

    #[test]
    fn the_bare_fit_is_the_solutions_sphere() {
        let mut rng = ChaCha20Rng::seed_from_u64(7);
        let stops = Scene::paper_like().scan(&mut rng);
        for (free, rail_toward) in [
            (false, RailToward::PlusZ),
            (true, RailToward::PlusZ),
            (false, RailToward::MinusZ),
        ] {
            let opts = JointOptions {
                free_radius: free,
                rail_toward,
                loss: Loss::Huber { scale_mm: 1.6 },
                ..JointOptions::with_radius(114.0)
            };
            let sol = solve(&stops, &opts).expect("solve");
            let model = fit(&stops, None, &opts).expect("fit");
            assert_eq!(model.center_mm, sol.sphere_center_mm);
            assert_eq!(model.direction, sol.direction);
            assert_eq!(model.radius_mm, sol.sphere_radius_mm);
            // Started from a sphere 2 mm and 1° off (the radius 3 mm off, replaced when
            // known), the fit reaches the same minimum.
            let tilt = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), 1f64.to_radians());
            let start = RailSphere {
                center_mm: model.center_mm + Vector3::new(2.0, -1.0, 1.0),
                direction: tilt * model.direction,
                radius_mm: model.radius_mm + 3.0,
            };
            let warm = fit(&stops, Some(&start), &opts).expect("warm fit");
            let dc = (warm.center_mm - model.center_mm).norm();
            let dv = (warm.direction - model.direction).norm();
            let dr = (warm.radius_mm - model.radius_mm).abs();
            let sc = sol.covariance.parameters[(0, 0)].sqrt();
            let sv = sol.covariance.direction_tangent[(0, 0)].sqrt();
            // The same minimum to the solver's tolerance: within 10⁻⁴ standard deviations.
            let tolerance = JointOptions::default().tolerances.step_sigma;
            assert!(dc <= tolerance * sc, "{free}: centre {dc:e} mm (σ {sc:e})");
            assert!(dv <= tolerance * sv, "{free}: direction {dv:e} (σ {sv:e})");
            assert!(dr <= tolerance * sc, "{free}: radius {dr:e} mm");
        }
        assert!(fit(&stops[..1], None, &JointOptions::with_radius(114.0)).is_err());
    }

    #[test]
    fn observer_sees_every_iteration_and_cancel_stops_at_once() {
        let mut rng = ChaCha20Rng::seed_from_u64(6);
        let stops = Scene::paper_like().scan(&mut rng);
        let mut seen = Vec::new();
        let opts = JointOptions {
            noise: Some(RangeNoise::default()),
            ..JointOptions::with_radius(114.0)
        };
        let sol = solve_with_observer(&stops, &opts, &mut |r| seen.push(r.clone())).expect("solve");
        assert!(seen.len() >= 2);
        assert_eq!(seen, sol.iterations);
        assert_eq!(seen[0].m, 0);
        let cancel = Arc::new(AtomicBool::new(true));
        let opts = JointOptions {
            cancel: Some(cancel),
            ..opts
        };
        let sol = solve(&stops, &opts).expect("solve");
        assert_eq!(sol.termination, Termination::Cancelled);
        assert_eq!(sol.iterations.len(), 1);
        assert!(sol.direction.iter().all(|x| x.is_finite()));
    }
}
