//! What the calibration solvers return: [`Solution`] (estimate, uncertainty, per-stop
//! statistics, error curve, termination), [`SolveError`] (invalid input only) and the input
//! checks both solvers share.
//!
//! Uncertainty: the parameter covariance is σ̂² (JᵀWJ)⁻¹ at the final estimate, with J the
//! Jacobian of [`super::geometry`] (of the residual the solver used), W the noise weights
//! (unit without a noise model), and σ̂² = Σ w e² / (N − p) the weighted residual variance
//! with N points and p parameters (5, or 6 with a free radius); with a robust loss σ̂² is
//! Huber's M-estimator scale instead ([`super::crlb::covariance_at`]). The paper's method
//! reports the same quantities at its final estimate.
//!
//! `direction_sigma_deg` is √(trace Σ_vv) in degrees, Σ_vv the 2×2 covariance of the
//! tangent parameters (a, b) of v. Since a and b are small rotations of v in orthonormal
//! tangent directions, the angle between the estimate and the truth is √(a² + b²), so this is
//! the RMS angular error (the "1-σ cone half-angle" of the calibration file). It does not
//! depend on the choice of tangent basis.

use nalgebra::{DMatrix, Matrix2, Point3, Vector3};

use super::StopPoints;
use super::geometry::{self, RailSphere};
use crate::model::{Calibration, IterationRecord, Method, RailToward};

/// Fewest points a stop needs to be used.
pub const MIN_POINTS_PER_STOP: usize = 3;
/// Fewest usable stops.
pub const MIN_STOPS: usize = 3;
/// Fewest points in total.
pub const MIN_POINTS: usize = 9;

/// Why a calibration could not be computed (invalid or degenerate input; not convergence).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    /// Fewer than [`MIN_STOPS`] stops with at least [`MIN_POINTS_PER_STOP`] points.
    #[error("too few usable stops: {usable} of {total} (need at least {required})")]
    TooFewStops {
        /// Usable stops.
        usable: usize,
        /// Stops given.
        total: usize,
        /// Stops required.
        required: usize,
    },
    /// Every usable stop is at the same rail position: the direction is undetermined.
    #[error(
        "all {stops} usable stops are at one rail position ({travel_mm} mm): the rail direction is undetermined"
    )]
    OnePosition {
        /// Usable stops.
        stops: usize,
        /// Their common travel.
        travel_mm: f64,
    },
    /// Too few points overall.
    #[error("too few points: {points} (need at least {required})")]
    TooFewPoints {
        /// Points given.
        points: usize,
        /// Points required.
        required: usize,
    },
    /// A point coordinate or travel is NaN or infinite.
    #[error("non-finite input at stop {stop_index}: {what}")]
    NonFinite {
        /// The offending stop.
        stop_index: usize,
        /// What was not finite.
        what: String,
    },
    /// The normal equations are singular or the geometry is degenerate.
    #[error("degenerate geometry: {0}")]
    Degenerate(String),
    /// A solver produced a non-finite number (never returned as a result).
    #[error("the solver produced a non-finite result: {0}")]
    NonFiniteResult(String),
    /// The sphere radius is needed but absent, non-finite or not positive.
    #[error(
        "a sphere radius is required (got {radius_mm} mm): give a positive radius or estimate it"
    )]
    MissingRadius {
        /// The value given.
        radius_mm: f64,
    },
    /// An option is out of range.
    #[error("invalid option: {0}")]
    InvalidOption(String),
    /// The paper's method needs the reference stop (travel 0) among the usable stops.
    #[error(
        "the paper's method needs a usable stop at travel 0 (the reference frame); none among {stops} usable stops"
    )]
    NoReferenceStop {
        /// Usable stops.
        stops: usize,
    },
}

/// Which convergence test stopped the iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Convergence {
    /// The step fell below the step tolerance.
    StepSize,
    /// The relative cost decrease fell below the cost tolerance.
    CostChange,
    /// The gradient fell below the gradient tolerance.
    Gradient,
    /// No damped step lowered the cost any further (a minimum to machine precision).
    NoFurtherDecrease,
}

/// Why the iteration stopped. In every case the last iterate is returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    /// A convergence test was met.
    Converged {
        /// Which one.
        criterion: Convergence,
    },
    /// The iteration limit was reached first.
    MaxIterations,
    /// The cancel flag was raised.
    Cancelled,
}

impl Termination {
    /// Whether the solver converged.
    pub fn was_successful(&self) -> bool {
        matches!(self, Termination::Converged { .. })
    }
}

/// Why the solver stopped, in words (the CLI's summary and the workbench say the same).
impl std::fmt::Display for Termination {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Termination::Converged { criterion } => match criterion {
                Convergence::StepSize => "converged: step below tolerance",
                Convergence::CostChange => "converged: cost no longer falling",
                Convergence::Gradient => "converged: gradient below tolerance",
                Convergence::NoFurtherDecrease => "converged: no step lowers the cost",
            },
            Termination::MaxIterations => "stopped at the iteration limit, not converged",
            Termination::Cancelled => "cancelled",
        })
    }
}

/// Something the caller should know about a solution that is not an error.
#[derive(Debug, Clone, PartialEq)]
pub enum SolveWarning {
    /// A stop was not used.
    StopSkipped {
        /// The stop.
        stop_index: usize,
        /// Why.
        reason: String,
    },
    /// The radius was estimated but every stop lies on one side of the sphere centre.
    RadiusWeaklyDetermined,
    /// The residuals are much larger than the noise model (or than 1% of the radius).
    LargeResiduals {
        /// RMS residual, mm.
        rms_mm: f64,
        /// What it was compared with, mm.
        expected_mm: f64,
    },
    /// The iteration stopped before converging.
    NotConverged(Termination),
    /// Free text from a solver.
    Other(String),
}

impl std::fmt::Display for SolveWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SolveWarning::StopSkipped { stop_index, reason } => {
                write!(f, "stop {stop_index} skipped: {reason}")
            }
            SolveWarning::RadiusWeaklyDetermined => write!(
                f,
                "all stops lie on one side of the sphere centre: the radius is weakly determined"
            ),
            SolveWarning::LargeResiduals {
                rms_mm,
                expected_mm,
            } => write!(
                f,
                "large residuals: RMS {rms_mm:.3} mm against {expected_mm:.3} mm expected"
            ),
            SolveWarning::NotConverged(t) => write!(f, "the iteration did not converge: {t:?}"),
            SolveWarning::Other(s) => write!(f, "{s}"),
        }
    }
}

/// Residual statistics of one stop at the final estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct StopResidual {
    /// The stop's index in the session.
    pub stop_index: usize,
    /// d_k.
    pub travel_mm: f64,
    /// Points used.
    pub points: usize,
    /// Signed distance from the sphere centre to this stop's scan plane, positive on the +z
    /// side: (c − d_k v)_z.
    pub h_mm: f64,
    /// Radius of the sphere's slice by this scan plane, predicted: √(r² − h²) (0 if |h| > r).
    pub circle_radius_mm: f64,
    /// Radius of the circle fitted to the stop's points, when the solver fitted one.
    pub fitted_circle_radius_mm: Option<f64>,
    /// RMS of the geometric residuals.
    pub rms_mm: f64,
    /// Mean |residual|.
    pub mean_abs_mm: f64,
    /// Largest |residual|.
    pub max_abs_mm: f64,
}

/// Parameter covariance at the final estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Covariance {
    /// p×p covariance of θ = (c_x, c_y, c_z, a, b[, r]) (p = 5 or 6), mm² / rad².
    pub parameters: DMatrix<f64>,
    /// The 2×2 block of the tangent parameters (a, b) of v, rad².
    pub direction_tangent: Matrix2<f64>,
    /// The tangent basis (e₁, e₂) the parameters a, b refer to.
    pub tangent_basis: [Vector3<f64>; 2],
    /// σ̂²: the weighted residual variance (≈ 1 when a correct noise model weights the fit).
    pub residual_variance: f64,
    /// Degrees of freedom N − p.
    pub degrees_of_freedom: usize,
}

/// The result of a calibration solve.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// Which solver produced it.
    pub method: Method,
    /// Unit rail direction v in the lidar frame, v_z's sign set by `rail_toward`.
    pub direction: Vector3<f64>,
    /// The sign convention applied.
    pub rail_toward: RailToward,
    /// Sphere centre in the frame of stop 0.
    pub sphere_center_mm: Point3<f64>,
    /// Sphere radius (given, or estimated when `radius_estimated`).
    pub sphere_radius_mm: f64,
    /// Whether the radius was estimated.
    pub radius_estimated: bool,
    /// 1-σ of the radius, when estimated.
    pub radius_sigma_mm: Option<f64>,
    /// Covariance of the parameters.
    pub covariance: Covariance,
    /// √(trace of the 2×2 v-tangent covariance), degrees: the RMS angular error of v.
    pub direction_sigma_deg: f64,
    /// The paper's E (eq. 11) at the final estimate, over every point used.
    pub mean_abs_residual_mm: f64,
    /// RMS geometric residual at the final estimate, over every point used.
    pub rms_residual_mm: f64,
    /// The error curve: E_m and v_m, m = 0 the initial estimate.
    pub iterations: Vec<IterationRecord>,
    /// Why the iteration stopped.
    pub termination: Termination,
    /// Per-stop statistics, in input order.
    pub stops: Vec<StopResidual>,
    /// Stops used.
    pub stops_used: usize,
    /// Points used.
    pub points_used: usize,
    /// Warnings.
    pub warnings: Vec<SolveWarning>,
}

impl Solution {
    /// The model (centre, direction, radius) of the final estimate.
    pub fn model(&self) -> RailSphere {
        RailSphere {
            center_mm: self.sphere_center_mm,
            direction: self.direction,
            radius_mm: self.sphere_radius_mm,
        }
    }

    /// Angle between v and the scan-plane normal (0, 0, ±1), degrees.
    pub fn angle_from_scan_normal_deg(&self) -> f64 {
        self.direction.z.abs().clamp(0.0, 1.0).acos().to_degrees()
    }

    /// The calibration file's content.
    pub fn to_calibration(&self) -> Calibration {
        Calibration {
            direction: [self.direction.x, self.direction.y, self.direction.z],
            rail_toward: self.rail_toward,
            angle_from_scan_normal_deg: self.angle_from_scan_normal_deg(),
            sphere_center_mm: [
                self.sphere_center_mm.x,
                self.sphere_center_mm.y,
                self.sphere_center_mm.z,
            ],
            sphere_radius_mm: self.sphere_radius_mm,
            radius_estimated: self.radius_estimated,
            method: self.method,
            mean_abs_residual_mm: self.mean_abs_residual_mm,
            rms_residual_mm: self.rms_residual_mm,
            direction_uncertainty_deg: self.direction_sigma_deg,
            stops_used: self.stops_used,
            points_used: self.points_used,
            iterations: self.iterations.clone(),
            time_offset: None,
            provenance: None,
            extra: serde_json::Map::new(),
        }
    }
}

/// The stops a solver may use, after the shared checks.
pub(crate) struct Usable<'a> {
    pub stops: Vec<&'a StopPoints>,
    pub warnings: Vec<SolveWarning>,
    pub points: usize,
}

/// Shared input checks: finite input, enough points, at least [`MIN_STOPS`] stops with
/// [`MIN_POINTS_PER_STOP`] points, at least two rail positions. Stops with too few points
/// are skipped with a warning.
pub(crate) fn usable_stops(stops: &[StopPoints]) -> Result<Usable<'_>, SolveError> {
    for s in stops {
        if !s.travel_mm.is_finite() {
            return Err(SolveError::NonFinite {
                stop_index: s.stop_index,
                what: format!("travel {} mm", s.travel_mm),
            });
        }
        if let Some((i, p)) = s
            .points_mm
            .iter()
            .enumerate()
            .find(|(_, p)| !p.x.is_finite() || !p.y.is_finite())
        {
            return Err(SolveError::NonFinite {
                stop_index: s.stop_index,
                what: format!("point {i} = ({}, {})", p.x, p.y),
            });
        }
    }
    let total_points: usize = stops.iter().map(|s| s.points_mm.len()).sum();
    if total_points < MIN_POINTS {
        return Err(SolveError::TooFewPoints {
            points: total_points,
            required: MIN_POINTS,
        });
    }
    let mut warnings = Vec::new();
    let mut used = Vec::with_capacity(stops.len());
    for s in stops {
        if s.points_mm.len() < MIN_POINTS_PER_STOP {
            warnings.push(SolveWarning::StopSkipped {
                stop_index: s.stop_index,
                reason: format!(
                    "{} points (need at least {MIN_POINTS_PER_STOP})",
                    s.points_mm.len()
                ),
            });
        } else {
            used.push(s);
        }
    }
    check_stop_set(&used, stops.len())?;
    let points = used.iter().map(|s| s.points_mm.len()).sum();
    Ok(Usable {
        stops: used,
        warnings,
        points,
    })
}

/// Enough stops, more than one rail position.
pub(crate) fn check_stop_set(used: &[&StopPoints], total: usize) -> Result<(), SolveError> {
    if used.len() < MIN_STOPS {
        return Err(SolveError::TooFewStops {
            usable: used.len(),
            total,
            required: MIN_STOPS,
        });
    }
    let d0 = used[0].travel_mm;
    let tol = 1e-9 * (1.0 + d0.abs());
    if used.iter().all(|s| (s.travel_mm - d0).abs() <= tol) {
        return Err(SolveError::OnePosition {
            stops: used.len(),
            travel_mm: d0,
        });
    }
    Ok(())
}

/// Per-stop residual statistics of `stops` at `model`, built as [`Solution::stops`] are
/// (the same function): points, h_k = (c − d_k v)_z, the predicted slice radius
/// √(r² − h_k²), RMS, mean and largest |residual|. `fitted_circle_radius_mm` is left `None`.
/// For a report or a view of a calibration read from a file, with
/// [`RailSphere::from_calibration`] as `model`.
pub fn stop_residuals(stops: &[StopPoints], model: &RailSphere) -> Vec<StopResidual> {
    let refs: Vec<&StopPoints> = stops.iter().collect();
    residual_statistics(&refs, model).0
}

/// Per-stop statistics and the global E and RMS at `model`.
pub(crate) fn residual_statistics(
    stops: &[&StopPoints],
    model: &RailSphere,
) -> (Vec<StopResidual>, f64, f64) {
    let mut out = Vec::with_capacity(stops.len());
    let (mut sum_abs, mut sum_sq, mut n) = (0.0, 0.0, 0usize);
    let r = model.radius_mm;
    for s in stops {
        let (mut sa, mut ss, mut mx) = (0.0, 0.0, 0.0f64);
        for p in &s.points_mm {
            let e = model.residual_mm(p, s.travel_mm);
            sa += e.abs();
            ss += e * e;
            mx = mx.max(e.abs());
        }
        let m = s.points_mm.len();
        sum_abs += sa;
        sum_sq += ss;
        n += m;
        let h = model.center_mm.z - s.travel_mm * model.direction.z;
        let mf = m.max(1) as f64;
        out.push(StopResidual {
            stop_index: s.stop_index,
            travel_mm: s.travel_mm,
            points: m,
            h_mm: h,
            circle_radius_mm: (r * r - h * h).max(0.0).sqrt(),
            fitted_circle_radius_mm: None,
            rms_mm: (ss / mf).sqrt(),
            mean_abs_mm: sa / mf,
            max_abs_mm: mx,
        });
    }
    let nf = n.max(1) as f64;
    (out, sum_abs / nf, (sum_sq / nf).sqrt())
}

/// Whether the stops' scan planes all lie on one side of the sphere centre (by more than
/// 1% of the radius), i.e. h_k never changes sign.
pub(crate) fn one_sided(stats: &[StopResidual], radius_mm: f64) -> bool {
    let margin = 0.01 * radius_mm;
    let above = stats.iter().any(|s| s.h_mm > margin);
    let below = stats.iter().any(|s| s.h_mm < -margin);
    !(above && below)
}

/// Puts v_z on the side `rail_toward` asks for (mirroring the centre with it).
pub(crate) fn apply_rail_toward(model: RailSphere, rail_toward: RailToward) -> RailSphere {
    if model.direction.z * rail_toward.sign() < 0.0 {
        model.mirrored()
    } else {
        model
    }
}

/// Everything [`Solution`] reports about a final estimate, shared by both solvers.
pub(crate) struct Assembly<'a> {
    pub method: Method,
    pub stops: &'a [&'a StopPoints],
    pub model: RailSphere,
    pub rail_toward: RailToward,
    pub free_radius: bool,
    pub noise: Option<&'a super::noise::RangeNoise>,
    pub residual_model: geometry::ResidualModel,
    pub loss: geometry::Loss,
    pub iterations: Vec<IterationRecord>,
    pub termination: Termination,
    pub warnings: Vec<SolveWarning>,
}

/// Builds the [`Solution`]: covariance, statistics, warnings; checks everything is finite.
pub(crate) fn assemble(a: Assembly<'_>) -> Result<Solution, SolveError> {
    let model = apply_rail_toward(a.model, a.rail_toward);
    if !model.is_finite() || model.radius_mm <= 0.0 {
        return Err(SolveError::NonFiniteResult(format!(
            "centre {:?}, direction {:?}, radius {}",
            model.center_mm, model.direction, model.radius_mm
        )));
    }
    let covariance = super::crlb::covariance_at(
        a.stops,
        &model,
        a.noise,
        a.residual_model,
        a.loss,
        a.free_radius,
    )?;
    let (stats, mean_abs, rms) = residual_statistics(a.stops, &model);
    let mut warnings = a.warnings;
    if a.free_radius && one_sided(&stats, model.radius_mm) {
        warnings.push(SolveWarning::RadiusWeaklyDetermined);
    }
    let expected = match a.noise {
        Some(n) => 2.0 * n.range_sigma_mm(1.0),
        None => 0.01 * model.radius_mm,
    };
    if rms > expected.max(0.01 * model.radius_mm) {
        warnings.push(SolveWarning::LargeResiduals {
            rms_mm: rms,
            expected_mm: expected,
        });
    }
    if !a.termination.was_successful() {
        warnings.push(SolveWarning::NotConverged(a.termination));
    }
    let direction_sigma_deg = covariance
        .direction_tangent
        .trace()
        .max(0.0)
        .sqrt()
        .to_degrees();
    let radius_sigma_mm = a.free_radius.then(|| {
        covariance.parameters[(geometry::RADIUS, geometry::RADIUS)]
            .max(0.0)
            .sqrt()
    });
    let finite = direction_sigma_deg.is_finite()
        && mean_abs.is_finite()
        && rms.is_finite()
        && radius_sigma_mm.is_none_or(f64::is_finite)
        && covariance.parameters.iter().all(|x| x.is_finite());
    if !finite {
        return Err(SolveError::NonFiniteResult(format!(
            "statistics: σ_v {direction_sigma_deg}°, E {mean_abs} mm, RMS {rms} mm"
        )));
    }
    let points_used = a.stops.iter().map(|s| s.points_mm.len()).sum();
    Ok(Solution {
        method: a.method,
        direction: model.direction,
        rail_toward: a.rail_toward,
        sphere_center_mm: model.center_mm,
        sphere_radius_mm: model.radius_mm,
        radius_estimated: a.free_radius,
        radius_sigma_mm,
        covariance,
        direction_sigma_deg,
        mean_abs_residual_mm: mean_abs,
        rms_residual_mm: rms,
        iterations: a.iterations,
        termination: a.termination,
        stops: stats,
        stops_used: a.stops.len(),
        points_used,
        warnings,
    })
}

/// An iteration record of `model` over `stops`.
pub(crate) fn record(m: usize, stops: &[&StopPoints], model: &RailSphere) -> IterationRecord {
    IterationRecord {
        m,
        mean_abs_residual_mm: geometry::mean_abs_residual_mm(stops, model),
        direction: [model.direction.x, model.direction.y, model.direction.z],
    }
}
