//! The joint maximum-likelihood estimate on a continuous sweep: (c, v[, r]) and the
//! lidar-rail time offset τ, each return at its own rail position.
//!
//! # Model
//! Return i, stamped t_i, sits at d_i = x(t_i + τ) − x_ref, x the rail track interpolated
//! linearly ([`RailTrack::sample`]) and x_ref = `rail_mm` of stop 0 (docs/formats.md
//! "Continuous motion"). The residual is the joint method's, at d_i
//! ([`super::geometry`]: the along-beam range residual with the noise model, robust loss
//! as [`super::joint`]), and θ = (c, a, b[, r], τ) with ∂e/∂τ = −(v·∂e/∂c) ẋ(t_i + τ)
//! ([`geometry::offset_derivative`]).
//!
//! # Procedure
//! 1. The closed form ([`super::initial`]) on every return at its travel with τ = 0.
//! 2. Levenberg-Marquardt with τ held at 0 (or at the offset asked for).
//! 3. Whether τ is determined: its observability 1/(F_ττ (F⁻¹)_ττ) ∈ [0, 1] (the share of
//!    τ's information not explained by the other parameters) with the rail's speed taken
//!    over ±[`SMOOTHING_S`] of the track (the report jitter alone makes the interval
//!    slopes wiggle; that is no real change of speed). At one constant speed it is 0: τ
//!    shifts every return by ẋτ, which is a shift of the centre along v. Below
//!    [`MIN_OFFSET_OBSERVABILITY`] τ stays at 0 with a warning; otherwise
//! 4. Levenberg-Marquardt on all of θ from step 2.
//!
//! The covariance is σ̂² (JᵀWJ)⁻¹ over the free parameters, τ included, so σ(v) carries
//! the correlation with τ. Each return is handed to the shared geometry as a stop of one
//! point at its own travel ("virtual stops"), so the residuals, noise terms, cost and
//! closed form are the joint method's own code.
//!
//! # The paper's method
//! It models one circle per stop at one rail position. In a sweep a revolution spans
//! ẋ/f_rev of travel (2 mm at 20 mm/s and 10 rev/s), the returns of one circle lie at
//! different d, and its h_k and the alternating refinement assume the wrong geometry; on
//! simulated sweeps it costs 1.5-6× the bound and biases v at speed
//! (docs/method.md). railcal refuses it on continuous sessions
//! ([`paper_method_refusal`]) rather than apply it per revolution with an approximation.

use std::sync::atomic::Ordering;

use nalgebra::{DMatrix, DVector, Point2, Vector6};

use super::StopPoints;
use super::assemble::travel_on_track;
use super::crlb::{covariance_of, inverse_spd, robust_residual_variance};
use super::geometry::{self, Loss, PointNoise, RailSphere, ResidualModel, TangentBasis};
use super::initial::closed_form_on;
use super::joint::{JointOptions, NOISE_REFRESHES, nielsen_damping};
use super::noise::RangeNoise;
use super::solution::{
    Assembly, Convergence, Covariance, Solution, SolveError, SolveWarning, StopResidual,
    Termination, assemble, record, usable_stops,
};
use crate::model::{IterationRecord, Method, RailTrack, Session, TimeOffset};

/// One stop's (revolution's) sphere returns and their times.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedStopPoints {
    /// Index of the stop in the session.
    pub stop_index: usize,
    /// The sphere's returns in the lidar plane: (ρ cos θ, ρ sin θ).
    pub points_mm: Vec<Point2<f64>>,
    /// The time of each return, s, parallel to `points_mm`.
    pub t_s: Vec<f64>,
}

/// The sphere returns of a continuous sweep with what places them on the rail.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousData {
    /// The sphere's returns, per stop.
    pub stops: Vec<TimedStopPoints>,
    /// The rail's reported track.
    pub track: RailTrack,
    /// x_ref: `rail_mm` of the session's stop 0 (frame 0 is the lidar frame there).
    pub rail0_mm: f64,
}

/// How the time offset is treated.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum OffsetChoice {
    /// Estimated when the sweep determines it, else held at 0 with a warning. Default.
    #[default]
    Estimate,
    /// Held at this value, seconds (e.g. 0 to see what ignoring it costs).
    Fixed(f64),
}

/// Options of [`solve_continuous`].
#[derive(Debug, Clone, Default)]
pub struct ContinuousOptions {
    /// Radius, loss, noise model, sign convention, iterations, tolerances, cancel flag:
    /// as for the stop-and-go joint method.
    pub joint: JointOptions,
    /// The time offset. Default: estimate it.
    pub offset: OffsetChoice,
}

/// The result of a continuous solve.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousSolution {
    /// Direction, centre, radius, their covariance (θ = (c, a, b[, r][, τ])), residuals.
    /// Its per-stop statistics are at each return's own travel, h_k at the stop's mean
    /// travel. Its error curve holds both fits of the procedure (τ held, then free),
    /// numbered on from m = 0.
    pub solution: Solution,
    /// The time offset used and whether it was estimated.
    pub time_offset: TimeOffset,
    /// τ's observability 1/(F_ττ (F⁻¹)_ττ) at the smoothed rail speed (module docs): 0 at
    /// one constant speed, 1 when τ is uncorrelated with the other parameters.
    pub offset_observability: f64,
}

impl ContinuousSolution {
    /// The calibration file's content, with the time-offset fields.
    pub fn to_calibration(&self) -> crate::model::Calibration {
        crate::model::Calibration {
            time_offset: Some(self.time_offset),
            ..self.solution.to_calibration()
        }
    }
}

/// Observability of τ below which it is not estimated (see the module docs): its σ would
/// be more than 10× what it is without the correlation with the centre. On the simulated
/// paper-like sweeps (seed 1): 9·10⁻⁴ for one pass at a constant 20 mm/s (run-up outside
/// the span), 0.022 for one pass whose 200 mm/s² ramps are recorded, 0.99 forward and back
/// and with two feeds. With the interval slopes instead of the smoothed speed, the 2 ms
/// report jitter alone gives the constant-speed pass 5·10⁻³.
pub const MIN_OFFSET_OBSERVABILITY: f64 = 0.01;

/// Half-width of the window over which the rail's speed is taken for the observability
/// test, s (4 report periods at 20 Hz).
pub const SMOOTHING_S: f64 = 0.1;

/// The message of a warning when τ is held because the sweep cannot determine it.
pub fn undetermined_offset_warning(observability: f64) -> String {
    format!(
        "the time offset is not determined by this sweep (observability {observability:.1e}): at one constant speed it shifts every return equally, like the sphere centre; it is held at 0 s. Sweep forward and back or change speed to calibrate it"
    )
}

/// Why the paper's method is refused on a continuous session: one sentence with the
/// session's largest travel within one revolution.
pub fn paper_method_refusal(session: &Session) -> String {
    let span = revolution_span_mm(session);
    format!(
        "the paper's method fits one circle per stop at one rail position, but in this continuous sweep a revolution spans up to {span:.3} mm of travel: its returns do not lie on one circle. Use the joint method, which places each return at its own position"
    )
}

/// The largest travel within one scan of a continuous session (0 without a track).
pub fn revolution_span_mm(session: &Session) -> f64 {
    let Some(track) = &session.rail_track else {
        return 0.0;
    };
    let at = |t: f64| track.sample(t).map_or(0.0, |s| s.rail_mm);
    session
        .stops
        .iter()
        .flat_map(|s| &s.scans)
        .filter_map(|scan| {
            let t = scan.t_s.as_ref()?;
            Some((at(*t.last()?) - at(*t.first()?)).abs())
        })
        .fold(0.0, f64::max)
}

/// Each return as a stop of one point at its own travel x(t + τ) − x_ref, and the track's
/// speed there (interval slope, or smoothed over ±`smoothing_s` when it is > 0).
pub(crate) struct Returns {
    /// One stop of one point per return.
    pub stops: Vec<StopPoints>,
    /// ẋ at each return, mm/s.
    pub speeds_mm_s: Vec<f64>,
}

impl Returns {
    pub(crate) fn at(
        data: &ContinuousData,
        tau_s: f64,
        smoothing_s: f64,
    ) -> Result<Returns, SolveError> {
        let n: usize = data.stops.iter().map(|s| s.points_mm.len()).sum();
        let mut stops = Vec::with_capacity(n);
        let mut speeds_mm_s = Vec::with_capacity(n);
        for s in &data.stops {
            if s.t_s.len() != s.points_mm.len() {
                return Err(SolveError::InvalidOption(format!(
                    "stop {}: {} times for {} points",
                    s.stop_index,
                    s.t_s.len(),
                    s.points_mm.len()
                )));
            }
            for (p, &t) in s.points_mm.iter().zip(&s.t_s) {
                let at =
                    travel_on_track(&data.track, t, tau_s, data.rail0_mm).ok_or_else(|| {
                        SolveError::Degenerate("the rail track has fewer than two reports".into())
                    })?;
                let speed = if smoothing_s > 0.0 {
                    let x = |t: f64| data.track.sample(t).map_or(0.0, |s| s.rail_mm);
                    (x(t + tau_s + smoothing_s) - x(t + tau_s - smoothing_s)) / (2.0 * smoothing_s)
                } else {
                    at.speed_mm_s
                };
                stops.push(StopPoints {
                    stop_index: s.stop_index,
                    travel_mm: at.travel_mm,
                    points_mm: vec![*p],
                });
                speeds_mm_s.push(speed);
            }
        }
        Ok(Returns { stops, speeds_mm_s })
    }

    pub(crate) fn refs(&self) -> Vec<&StopPoints> {
        self.stops.iter().collect()
    }

    /// Jᵀ W J (no loss) at `model` with the noise terms of `noise` and `residual` there
    /// (unit weights without a noise model), and those terms: the information of the
    /// observability test, of the covariance and of the Cramér-Rao bound.
    pub(crate) fn information(
        &self,
        model: &RailSphere,
        noise: Option<&RangeNoise>,
        residual: ResidualModel,
    ) -> (geometry::TimedNormalEquations, Vec<PointNoise>) {
        let refs = self.refs();
        let mut terms = Vec::new();
        geometry::noise_terms_into(&refs, model, noise, residual, &mut terms);
        let basis = TangentBasis::at(&model.direction);
        let ne = geometry::timed_normal_equations(
            &refs,
            &self.speeds_mm_s,
            model,
            &basis,
            Some(&terms),
            Loss::None,
        );
        (ne, terms)
    }
}

/// The free entries of θ = (c, a, b, r, τ).
fn free_parameters(free_radius: bool, free_offset: bool) -> Vec<usize> {
    let mut free = vec![0, 1, 2, 3, 4];
    if free_radius {
        free.push(geometry::RADIUS);
    }
    if free_offset {
        free.push(geometry::TIME_OFFSET);
    }
    free
}

fn reduced(ne: &geometry::TimedNormalEquations, free: &[usize]) -> (DMatrix<f64>, DVector<f64>) {
    let p = free.len();
    (
        DMatrix::from_fn(p, p, |r, c| ne.jtwj[(free[r], free[c])]),
        DVector::from_fn(p, |r, _| ne.gradient[free[r]]),
    )
}

/// τ's observability at `model`: 1/(F_ττ (F⁻¹)_ττ) with the smoothed rail speed, 0 when
/// the information is singular or τ has none.
fn offset_observability(
    data: &ContinuousData,
    model: &RailSphere,
    tau_s: f64,
    opts: &JointOptions,
) -> Result<f64, SolveError> {
    let smooth = Returns::at(data, tau_s, SMOOTHING_S)?;
    let (ne, _) = smooth.information(model, opts.noise.as_ref(), opts.residual);
    let free = free_parameters(opts.free_radius, true);
    let (f, _) = reduced(&ne, &free);
    let last = free.len() - 1;
    let f_tt = f[(last, last)];
    if f_tt.is_nan() || f_tt <= 0.0 {
        return Ok(0.0);
    }
    Ok(match inverse_spd(&f) {
        Ok(inv) => (1.0 / (f_tt * inv[(last, last)])).clamp(0.0, 1.0),
        Err(_) => 0.0,
    })
}

/// Joint solve of a continuous sweep (module docs).
///
/// # Errors
/// Invalid input only: too few usable stops or points, a track of fewer than two reports,
/// times not parallel to the points, a missing radius, singular normal equations.
pub fn solve_continuous(
    data: &ContinuousData,
    opts: &ContinuousOptions,
    observer: &mut dyn FnMut(&IterationRecord),
) -> Result<ContinuousSolution, SolveError> {
    let jo = &opts.joint;
    let held_s = match opts.offset {
        OffsetChoice::Estimate => 0.0,
        OffsetChoice::Fixed(t) if t.is_finite() => t,
        OffsetChoice::Fixed(t) => {
            return Err(SolveError::InvalidOption(format!("time offset {t} s")));
        }
    };
    // Per-stop checks (enough points and stops, more than one position) at τ = held.
    let per_stop = stops_at_mean_travel(data, held_s)?;
    let usable = usable_stops(&per_stop)?;
    let kept: Vec<usize> = usable.stops.iter().map(|s| s.stop_index).collect();
    let data = ContinuousData {
        stops: data
            .stops
            .iter()
            .filter(|s| kept.contains(&s.stop_index))
            .cloned()
            .collect(),
        track: data.track.clone(),
        rail0_mm: data.rail0_mm,
    };
    let returns = Returns::at(&data, held_s, 0.0)?;
    let refs = returns.refs();
    let radius = (!jo.free_radius).then_some(jo.radius_mm);
    let radius_ok = jo.radius_mm.is_finite() && jo.radius_mm > 0.0;
    if !(jo.free_radius || radius_ok) {
        return Err(SolveError::MissingRadius {
            radius_mm: jo.radius_mm,
        });
    }
    let init = closed_form_on(&refs, refs.len(), radius, jo.rail_toward)?;
    let start = RailSphere {
        center_mm: init.center_mm,
        direction: init.direction,
        radius_mm: init.radius_mm,
    };
    let mut curve = Vec::new();
    let mut watch = |r: &IterationRecord| {
        curve.push(r.clone());
        observer(r);
    };
    let (model, tau, termination, last_m) = lm(&data, start, held_s, false, jo, &mut watch, 0)?;
    let observability = offset_observability(&data, &model, tau, jo)?;
    let estimate = opts.offset == OffsetChoice::Estimate
        && observability >= MIN_OFFSET_OBSERVABILITY
        && termination != Termination::Cancelled;
    let (model, tau, termination) = if estimate {
        let (model, tau, termination, _) = lm(&data, model, tau, true, jo, &mut watch, last_m)?;
        (model, tau, termination)
    } else {
        (model, tau, termination)
    };
    let mut warnings = usable.warnings;
    if opts.offset == OffsetChoice::Estimate && !estimate {
        warnings.push(SolveWarning::Other(undetermined_offset_warning(
            observability,
        )));
    }
    finish(
        &data,
        model,
        tau,
        estimate,
        observability,
        jo,
        curve,
        termination,
        warnings,
    )
}

/// One StopPoints per stop, at the track's position at the stop's mean return time.
fn stops_at_mean_travel(data: &ContinuousData, tau_s: f64) -> Result<Vec<StopPoints>, SolveError> {
    data.stops
        .iter()
        .map(|s| {
            let mean_t = s.t_s.iter().sum::<f64>() / s.t_s.len().max(1) as f64;
            let x = data.track.sample(mean_t + tau_s).ok_or_else(|| {
                SolveError::Degenerate("the rail track has fewer than two reports".into())
            })?;
            Ok(StopPoints {
                stop_index: s.stop_index,
                travel_mm: x.rail_mm - data.rail0_mm,
                points_mm: s.points_mm.clone(),
            })
        })
        .collect()
}

/// Initial damping, relative to diag(JᵀWJ), and the largest tried (as the joint method).
const LAMBDA_START: f64 = 1e-4;
const LAMBDA_MAX: f64 = 1e16;

/// Levenberg-Marquardt on θ with τ free or held at `tau_s`; numbers its records after
/// `m0` (and records the start as m = 0 when `m0` is 0). Returns the last iterate, why it
/// stopped and the number of its last record.
#[allow(clippy::too_many_arguments)]
fn lm(
    data: &ContinuousData,
    start: RailSphere,
    tau_s: f64,
    free_offset: bool,
    opts: &JointOptions,
    observer: &mut dyn FnMut(&IterationRecord),
    m0: usize,
) -> Result<(RailSphere, f64, Termination, usize), SolveError> {
    let tol = opts.tolerances;
    let free = free_parameters(opts.free_radius, free_offset);
    let p = free.len();
    let (mut model, mut tau) = (start, tau_s);
    let mut returns = Returns::at(data, tau, 0.0)?;
    if m0 == 0 {
        observer(&record(0, &returns.refs(), &model));
    }
    let max_speed = returns
        .speeds_mm_s
        .iter()
        .fold(0.0f64, |a, s| a.max(s.abs()));
    let mut weights = Vec::new();
    let mut lambda = LAMBDA_START;
    let mut termination = Termination::MaxIterations;
    let mut last_m = m0;
    for m in 1..=opts.max_iterations {
        if opts
            .cancel
            .as_ref()
            .is_some_and(|c| c.load(Ordering::Relaxed))
        {
            termination = Termination::Cancelled;
            break;
        }
        let refs = returns.refs();
        if m <= NOISE_REFRESHES {
            geometry::noise_terms_into(
                &refs,
                &model,
                opts.noise.as_ref(),
                opts.residual,
                &mut weights,
            );
        } else if let Some(n) = &opts.noise {
            geometry::revalidate_noise_terms(&refs, &model, n, opts.residual, &mut weights);
        }
        let w = opts.noise.as_ref().map(|_| weights.as_slice());
        let basis = TangentBasis::at(&model.direction);
        let ne = geometry::timed_normal_equations(
            &refs,
            &returns.speeds_mm_s,
            &model,
            &basis,
            w,
            opts.loss,
        );
        let (h, g) = reduced(&ne, &free);
        let grad_small = (0..p).all(|j| {
            let hjj = h[(j, j)].max(f64::MIN_POSITIVE);
            g[j].abs() / hjj.sqrt() <= tol.gradient * (2.0 * ne.cost).sqrt().max(1e-300)
        });
        if grad_small || ne.cost == 0.0 {
            termination = Termination::Converged {
                criterion: Convergence::Gradient,
            };
            break;
        }
        let mut accepted = None;
        while lambda <= LAMBDA_MAX {
            let mut damped = h.clone();
            for j in 0..p {
                damped[(j, j)] += lambda * h[(j, j)].max(1e-300);
            }
            let Some(step) = damped
                .cholesky()
                .map(|c| c.solve(&(-&g)))
                .filter(|s| s.iter().all(|x| x.is_finite()))
            else {
                lambda *= 10.0;
                continue;
            };
            let mut full = [0.0; 7];
            for (j, &k) in free.iter().enumerate() {
                full[k] = step[j];
            }
            let step6 = Vector6::from_column_slice(&full[..6]);
            let trial = geometry::retract(&model, &basis, &step6, opts.free_radius);
            let trial_tau = tau + full[geometry::TIME_OFFSET];
            let trial_returns = Returns::at(data, trial_tau, 0.0)?;
            let (trial_cost, trial_mean_abs) =
                geometry::cost(&trial_returns.refs(), &trial, w, opts.loss);
            if trial_cost.is_finite() && trial_cost < ne.cost && trial.radius_mm > 0.0 {
                // Nielsen's damping update, as the joint method.
                let mut predicted = 0.0;
                for j in 0..p {
                    predicted += step[j] * (lambda * h[(j, j)].max(1e-300) * step[j] - g[j]);
                }
                lambda = nielsen_damping(lambda, ne.cost - trial_cost, predicted);
                accepted = Some((
                    trial,
                    trial_tau,
                    trial_returns,
                    trial_cost,
                    trial_mean_abs,
                    step,
                    full,
                ));
                break;
            }
            lambda *= 4.0;
        }
        let Some((trial, trial_tau, trial_returns, trial_cost, trial_mean_abs, step, full)) =
            accepted
        else {
            termination = Termination::Converged {
                criterion: Convergence::NoFurtherDecrease,
            };
            break;
        };
        model = trial;
        tau = trial_tau;
        returns = trial_returns;
        last_m = m0 + m;
        observer(&IterationRecord {
            m: last_m,
            mean_abs_residual_mm: trial_mean_abs,
            direction: [model.direction.x, model.direction.y, model.direction.z],
        });
        let scale = model.center_mm.coords.norm() + model.radius_mm;
        let dc = (full[0].powi(2) + full[1].powi(2) + full[2].powi(2)).sqrt() / scale;
        let dv = (full[3].powi(2) + full[4].powi(2)).sqrt();
        let dr = full[geometry::RADIUS].abs() / model.radius_mm;
        let dt = full[geometry::TIME_OFFSET].abs() * max_speed / scale;
        let dof = ne.points.saturating_sub(p);
        let mahalanobis2 = step.dot(&(&h * &step));
        if let Some(t) = tol.converged(
            &[dc, dv, dr, dt],
            mahalanobis2,
            (ne.weighted_sq, dof),
            (ne.cost, trial_cost),
        ) {
            termination = t;
            break;
        }
    }
    Ok((model, tau, termination, last_m))
}

/// The [`ContinuousSolution`]: the shared assembly on the returns at their travels, then
/// the covariance with τ and the statistics per real stop.
#[allow(clippy::too_many_arguments)]
fn finish(
    data: &ContinuousData,
    model: RailSphere,
    tau_s: f64,
    estimated: bool,
    observability: f64,
    opts: &JointOptions,
    iterations: Vec<IterationRecord>,
    termination: Termination,
    warnings: Vec<SolveWarning>,
) -> Result<ContinuousSolution, SolveError> {
    let returns = Returns::at(data, tau_s, 0.0)?;
    let refs = returns.refs();
    let mut solution = assemble(Assembly {
        method: Method::Joint,
        stops: &refs,
        model,
        rail_toward: opts.rail_toward,
        free_radius: opts.free_radius,
        noise: opts.noise.as_ref(),
        residual_model: opts.residual,
        loss: opts.loss,
        iterations,
        termination,
        warnings,
    })?;
    let model = solution.model();
    let (covariance, tau_sigma) = timed_covariance(&returns, &model, opts, estimated)?;
    solution.direction_sigma_deg = covariance
        .direction_tangent
        .trace()
        .max(0.0)
        .sqrt()
        .to_degrees();
    solution.radius_sigma_mm = opts.free_radius.then(|| {
        covariance.parameters[(geometry::RADIUS, geometry::RADIUS)]
            .max(0.0)
            .sqrt()
    });
    solution.covariance = covariance;
    solution.stops = per_stop_statistics(data, &returns, &model);
    solution.stops_used = data.stops.len();
    Ok(ContinuousSolution {
        solution,
        time_offset: TimeOffset {
            offset_s: tau_s,
            uncertainty_s: tau_sigma,
            estimated,
        },
        offset_observability: observability,
    })
}

/// σ̂² (JᵀWJ)⁻¹ over the free parameters (τ last when estimated), σ̂² as the joint
/// method's ([`super::crlb::covariance_at`]); and σ(τ).
fn timed_covariance(
    returns: &Returns,
    model: &RailSphere,
    opts: &JointOptions,
    estimated: bool,
) -> Result<(Covariance, Option<f64>), SolveError> {
    let refs = returns.refs();
    let (ne, terms) = returns.information(model, opts.noise.as_ref(), opts.residual);
    let basis = TangentBasis::at(&model.direction);
    let free = free_parameters(opts.free_radius, estimated);
    let p = free.len();
    if ne.points <= p {
        return Err(SolveError::Degenerate(format!(
            "{} points cannot determine {p} parameters with a residual variance",
            ne.points
        )));
    }
    let dof = ne.points - p;
    let sigma2 = match opts.loss {
        Loss::None => ne.weighted_sq / dof as f64,
        loss => robust_residual_variance(&refs, model, &basis, &terms, loss, dof),
    };
    let (h, _) = reduced(&ne, &free);
    let parameters = inverse_spd(&h)? * sigma2;
    let tau_sigma = estimated.then(|| parameters[(p - 1, p - 1)].max(0.0).sqrt());
    Ok((covariance_of(parameters, &basis, sigma2, dof), tau_sigma))
}

/// Residual statistics per real stop, each return at its own travel; h_k and the slice
/// radius at the stop's mean travel.
/// Each stop's residual statistics under `model` with every return at its own travel
/// x(t + τ) − x_ref, τ = `tau_s` (the report's view of a continuous calibration).
///
/// # Errors
/// A track of fewer than two reports, or times not parallel to the points.
pub fn stop_residuals_at(
    data: &ContinuousData,
    model: &RailSphere,
    tau_s: f64,
) -> Result<Vec<StopResidual>, SolveError> {
    let returns = Returns::at(data, tau_s, 0.0)?;
    Ok(per_stop_statistics(data, &returns, model))
}

fn per_stop_statistics(
    data: &ContinuousData,
    returns: &Returns,
    model: &RailSphere,
) -> Vec<StopResidual> {
    let r = model.radius_mm;
    let mut out = Vec::with_capacity(data.stops.len());
    let mut next = 0usize;
    for s in &data.stops {
        let n = s.points_mm.len();
        let mine = &returns.stops[next..next + n];
        next += n;
        let (mut sa, mut ss, mut mx, mut sd) = (0.0, 0.0, 0.0f64, 0.0);
        for one in mine {
            let e = model.residual_mm(&one.points_mm[0], one.travel_mm);
            sa += e.abs();
            ss += e * e;
            mx = mx.max(e.abs());
            sd += one.travel_mm;
        }
        let nf = n.max(1) as f64;
        let travel = sd / nf;
        let h = model.center_mm.z - travel * model.direction.z;
        out.push(StopResidual {
            stop_index: s.stop_index,
            travel_mm: travel,
            points: n,
            h_mm: h,
            circle_radius_mm: (r * r - h * h).max(0.0).sqrt(),
            fitted_circle_radius_mm: None,
            rms_mm: (ss / nf).sqrt(),
            mean_abs_mm: sa / nf,
            max_abs_mm: mx,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::noise::RangeNoise;
    use nalgebra::{Point3, Vector3};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha20Rng;

    /// Central differences with a 1e-5 step (mm, rad, s): truncation and rounding are far
    /// below this for mm-scale geometry and track speeds of tens of mm/s.
    const JAC_TOL: f64 = 1e-6;
    const FD_STEP: f64 = 1e-5;

    /// A track with reports 40 ms apart at uneven speeds (forward, back, different feeds).
    fn track(rng: &mut ChaCha20Rng) -> RailTrack {
        let mut t_s = vec![0.0];
        let mut rail_mm = vec![0.0];
        for k in 1..60 {
            t_s.push(k as f64 * 0.04 + rng.random_range(-0.005..0.005));
            let speed: f64 = if k < 30 { 20.0 } else { -35.0 };
            let last = *rail_mm.last().unwrap_or(&0.0);
            rail_mm.push(last + speed * 0.04 * rng.random_range(0.8..1.2));
        }
        RailTrack { t_s, rail_mm }
    }

    #[test]
    fn timed_jacobian_matches_central_differences() {
        let mut rng = ChaCha20Rng::seed_from_u64(7);
        let noise = RangeNoise::default();
        let mut checked = 0;
        for round in 0..300 {
            let track = track(&mut rng);
            let tilt: f64 = rng.random_range(0.0..20f64.to_radians());
            let az: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let model = RailSphere {
                center_mm: Point3::new(
                    rng.random_range(-200.0..200.0),
                    rng.random_range(300.0..800.0),
                    rng.random_range(-100.0..100.0),
                ),
                direction: Vector3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), tilt.cos()),
                radius_mm: rng.random_range(50.0..150.0),
            };
            let basis = TangentBasis::at(&model.direction);
            let tau = rng.random_range(-0.05..0.05);
            // A return time well inside a report interval (no knot within ±FD_STEP).
            let t = rng.random_range(0.1..2.2);
            let knot_near = track.t_s.iter().any(|k| (k - t - tau).abs() < 1e-3);
            if knot_near {
                continue;
            }
            let travel = |tau: f64| track.sample(t + tau).map_or(f64::NAN, |s| s.rail_mm) - 3.0;
            let speed = track.sample(t + tau).map_or(f64::NAN, |s| s.speed_mm_s);
            let p = Point2::new(
                rng.random_range(-300.0..300.0),
                rng.random_range(100.0..900.0),
            );
            // Geometric (unit) and first-order-weighted terms; along-beam on a beam that hits.
            let pn = if round % 2 == 0 {
                geometry::PointNoise::UNIT
            } else {
                geometry::PointNoise::at(&noise, geometry::ResidualModel::FirstOrder, 0.7, 100.0)
            };
            let (e, g) = geometry::timed_term(&model, &basis, &p, travel(tau), speed, &pn);
            let residual =
                |m: &RailSphere, tau: f64| geometry::residual_with(m, &p, travel(tau), &pn);
            assert!((e - residual(&model, tau)).abs() < 1e-12);
            for k in 0..7 {
                let fd = if k == geometry::TIME_OFFSET {
                    (residual(&model, tau + FD_STEP) - residual(&model, tau - FD_STEP))
                        / (2.0 * FD_STEP)
                } else {
                    let mut step = Vector6::zeros();
                    step[k] = FD_STEP;
                    let plus = geometry::retract(&model, &basis, &step, true);
                    let minus = geometry::retract(&model, &basis, &(-step), true);
                    (residual(&plus, tau) - residual(&minus, tau)) / (2.0 * FD_STEP)
                };
                let err = (fd - g[k]).abs();
                assert!(
                    err < JAC_TOL,
                    "param {k}: fd {fd} vs {}: {err} < {JAC_TOL}?",
                    g[k]
                );
                checked += 1;
            }
        }
        assert!(checked >= 7 * 200, "only {checked} derivatives checked");
    }

    #[test]
    fn along_beam_offset_derivative_matches_central_differences() {
        // The along-beam residual depends on d through c − d v as well: check ∂ẽ/∂τ.
        let mut rng = ChaCha20Rng::seed_from_u64(8);
        let noise = RangeNoise::default();
        let mut checked = 0;
        for _ in 0..400 {
            let track = track(&mut rng);
            let model = RailSphere {
                center_mm: Point3::new(
                    rng.random_range(-100.0..100.0),
                    rng.random_range(400.0..700.0),
                    rng.random_range(-50.0..50.0),
                ),
                direction: Vector3::new(0.06, -0.08, 1.0).normalize(),
                radius_mm: 114.0,
            };
            let basis = TangentBasis::at(&model.direction);
            let (t, tau) = (rng.random_range(0.1..2.2), 0.02);
            if track.t_s.iter().any(|k| (k - t - tau).abs() < 1e-3) {
                continue;
            }
            let travel = |tau: f64| track.sample(t + tau).map_or(f64::NAN, |s| s.rail_mm);
            let speed = track.sample(t + tau).map_or(f64::NAN, |s| s.speed_mm_s);
            let d = travel(tau);
            let ck = model.center_mm - model.direction * d;
            let theta = ck.y.atan2(ck.x) + rng.random_range(-0.15..0.15);
            let probe = Point2::new(theta.cos(), theta.sin());
            let hit = geometry::beam_hit(&model, &probe, d);
            if !hit.hits || hit.cos_incidence < 0.1 {
                continue;
            }
            let rho = hit.range_mm + rng.random_range(-2.0..2.0);
            let p = Point2::new(rho * theta.cos(), rho * theta.sin());
            let pn = geometry::PointNoise::at(
                &noise,
                geometry::ResidualModel::AlongBeam,
                hit.cos_incidence,
                114.0,
            );
            let (_, g) = geometry::timed_term(&model, &basis, &p, d, speed, &pn);
            let r = |tau: f64| geometry::residual_with(&model, &p, travel(tau), &pn);
            let fd = (r(tau + FD_STEP) - r(tau - FD_STEP)) / (2.0 * FD_STEP);
            let err = (fd - g[geometry::TIME_OFFSET]).abs();
            assert!(err < 1e-5, "fd {fd} vs {}: {err}", g[geometry::TIME_OFFSET]);
            checked += 1;
        }
        assert!(checked >= 100, "only {checked} checked");
    }
}
