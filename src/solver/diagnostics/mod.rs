//! Diagnostics from the calibration data itself: does the session agree with the model the
//! solver assumed (a straight rail reporting true positions, an unbiased lidar, a ball of
//! the stated radius), and is the estimate of v stable?
//!
//! Every check takes the sphere points the solver used ([`StopPoints`]), its [`Solution`]
//! and [`DiagnosticOptions`] (holding the [`JointOptions`] the solution was made with), and
//! returns a plain struct: the figure, its 1-σ, the evidence in σ-equivalents
//! ([`stats::sigmas_from_ln_p`]), a [`Verdict`] with a one-sentence reason, and per-stop
//! data for charts. They are pure functions (no I/O, no threads); a GUI runs
//! [`run_all_with_progress`] on its solver worker and shows [`Diagnostics::summaries`].
//!
//! # The checks
//! - **Leave-one-stop-out** ([`leave_one_out`]): v re-solved without each stop (warm start
//!   from the full solution). For nested least-squares estimates, Cov(v₋ₖ − v) = Σ₋ₖ − Σ
//!   (Σ the 2×2 tangent covariance of v, both at the full fit's σ̂²), so
//!   χ²ₖ = Δₖᵀ (Σ₋ₖ − Σ)⁻¹ Δₖ is χ² with 2 degrees of freedom. Both informations are taken
//!   at one reference fit and the re-fits keep its noise statistics, so the Δₖ hold only
//!   what leaving the stop out changes. The χ²ₖ are scaled down when their median exceeds
//!   χ²₂'s (grazing beams make the estimate slightly nonlinear), and the worst stop's
//!   p-value is multiplied by the number of stops (Bonferroni) before it becomes a verdict.
//! - **Split half** ([`split_half`]): v from two disjoint halves of the stops (sorted by
//!   travel: alternate stops, [`Split::OddEven`], which have the same geometry and test
//!   the noise level and the reported σ; and the lower and upper halves of the travel,
//!   [`Split::LowerUpper`], which test for a change along the rail, e.g. a bent rail, a ball
//!   that moved or a wrong radius, to which one-sided halves are most sensitive). Δ = v_A − v_B
//!   against Σ_A + Σ_B: χ² with 2 degrees of freedom.
//! - **Rail scale** ([`rail_scale`]): the joint model with the true travel s·d in place of d
//!   (s = lidar-measured travel per reported rail mm), s fitted with the rest
//!   ([`extended`]). s is seen through the rate at which the scan plane moves through the
//!   sphere (the circle radii r_k = √(r² − h_k²), h_k = c_z − s d_k v_z) and through the
//!   circle-centre track; a known radius is what fixes the length scale.
//! - **Rail straightness** ([`rail_straightness`]): each stop's circle centre m_k (its own
//!   circle fit) against a straight track m(d) = a + b u, u = (d − d_mid)/half-span, by
//!   generalised least squares with each centre's covariance (the noise model's variances
//!   at each point's incidence, scaled by the solution's σ̂²). A parabola term q u² measures a
//!   bow: q is the lidar origin's lateral deviation at mid travel from the line through the
//!   end positions (the circle centres move opposite to the lidar), tested by χ²₂ with its
//!   covariance inflated by the reduced χ² of the fit when above 1; the scatter about the
//!   parabola (χ² with 2K − 6 degrees of freedom) catches wobble, and warns (never fails)
//!   only from `fail_sigmas` on, because its scale is the noise model's.
//! - **Range bias** ([`range_bias`]): the joint model with ranges ρ − β, β fitted (known
//!   radius); per stop, the fitted circle radius against the solved sphere's slice
//!   √(r² − h_k²) for charts. Seen from afar a bias is nearly a translation of the ball
//!   along the view, so β is weakly determined (σ ≈ 0.3 mm on the paper-like scene), and it
//!   trades off against the radius: ranges reading long fit like a larger ball (on the
//!   paper-like scene a 2 mm bias moves a free radius by +0.5 mm; a ball 2.5 mm larger than
//!   stated fits as β ≈ +10 mm). The fit with both free is reported too.
//! - **Radius** ([`radius_check`]): the free-radius estimate against the stated radius.
//!
//! h_k = ±√(r² − r_k²) from a circle radius has a sign ambiguity; the solved sphere centre
//! resolves it (the sign of the solution's h_k = (c − d_k v)_z).
//!
//! # Verdicts
//! With z the evidence in σ-equivalents: [`Verdict::Ok`] when z < `warn_sigmas` (3: a clean
//! session warns once in 370 checks); [`Verdict::Fail`] when z ≥ `fail_sigmas` (5) and the
//! effect is at least its [`FaultTolerances`] entry (large enough to matter); otherwise
//! [`Verdict::Warn`] (significant but small, or between 3 and 5 σ).

mod extended;
pub mod stats;
mod sweep;

pub use sweep::run_sweep;

use crate::i18n::tr;
use nalgebra::{Matrix2, Matrix3, Point2, SMatrix, SVector, Vector2, Vector3};

use super::StopPoints;
use super::geometry::{self, PointNoise, ResidualModel};
use super::joint::{self, JointOptions};
use super::solution::{MIN_POINTS_PER_STOP, Solution, SolveError};
use crate::solver::circle::fit_circle;

pub use extended::{ExtendedFit, Extra};

/// The outcome of a check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Verdict {
    /// No evidence of a fault.
    Ok,
    /// Some evidence, or a significant but small effect.
    Warn,
    /// Strong evidence of an effect large enough to matter.
    Fail,
}

impl Verdict {
    /// "ok", "warn" or "fail".
    pub fn as_str(&self) -> &'static str {
        match self {
            Verdict::Ok => "ok",
            Verdict::Warn => "warn",
            Verdict::Fail => "fail",
        }
    }

    /// The verdict as the interface shows it, in the thread's language ([`Self::as_str`]
    /// in English).
    pub fn label(&self) -> &'static str {
        match self {
            Verdict::Ok => tr!("ok"),
            Verdict::Warn => tr!("warn"),
            Verdict::Fail => tr!("fail"),
        }
    }
}

/// The size of an effect worth a [`Verdict::Fail`] (smaller significant effects warn).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultTolerances {
    /// |s − 1| of the rail scale. Default: 0.002 (0.4 mm over 200 mm of travel).
    pub rail_scale: f64,
    /// Bow of the rail (lateral deviation at mid travel), mm. Default: 0.3.
    pub bow_mm: f64,
    /// |β| of the range bias, mm. Default: 0.5.
    pub range_bias_mm: f64,
    /// |r − r_stated|, mm. Default: 0.5.
    pub radius_mm: f64,
    /// Backlash (a direction-dependent position error) a sweep's offsets by speed imply,
    /// mm. Default: 0.1.
    pub backlash_mm: f64,
    /// Angle by which one stop (leave-one-out) or one half (split half) moves v, as a
    /// fraction of the solution's 1-σ cone. Default: 1.
    pub direction_fraction_of_sigma: f64,
}

impl Default for FaultTolerances {
    fn default() -> Self {
        FaultTolerances {
            rail_scale: 0.002,
            bow_mm: 0.3,
            range_bias_mm: 0.5,
            radius_mm: 0.5,
            backlash_mm: 0.1,
            direction_fraction_of_sigma: 1.0,
        }
    }
}

/// Options of the diagnostics.
#[derive(Debug, Clone)]
pub struct DiagnosticOptions {
    /// The joint options the solution was made with (radius, noise model, loss,
    /// `rail_toward`, cancel flag); every re-solve uses them.
    pub joint: JointOptions,
    /// Evidence (σ-equivalents) from which a check warns. Default: 3.
    pub warn_sigmas: f64,
    /// Evidence from which a check fails (with an effect above tolerance). Default: 5.
    pub fail_sigmas: f64,
    /// Effect sizes worth failing for.
    pub tolerances: FaultTolerances,
}

impl DiagnosticOptions {
    /// Default thresholds around the solver's options.
    pub fn new(joint: JointOptions) -> DiagnosticOptions {
        DiagnosticOptions {
            joint,
            warn_sigmas: 3.0,
            fail_sigmas: 5.0,
            tolerances: FaultTolerances::default(),
        }
    }

    fn verdict(&self, sigmas: f64, large_enough: bool) -> Verdict {
        if sigmas.is_nan() || sigmas < self.warn_sigmas {
            Verdict::Ok
        } else if sigmas >= self.fail_sigmas && large_enough {
            Verdict::Fail
        } else {
            Verdict::Warn
        }
    }

    fn cancelled(&self) -> bool {
        self.joint
            .cancel
            .as_ref()
            .is_some_and(|c| c.load(std::sync::atomic::Ordering::Relaxed))
    }
}

/// Why a check could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DiagnosticError {
    /// A re-solve or fit failed (degenerate data for that subset or model).
    #[error(transparent)]
    Solve(#[from] SolveError),
    /// The session has too little data for this check.
    #[error("not enough data: {0}")]
    NotEnoughData(String),
    /// The cancel flag was raised.
    #[error("cancelled")]
    Cancelled,
    /// The check does not apply to this kind of session (the text says why).
    #[error("{0}")]
    NotApplicable(String),
}

/// v re-solved without one stop.
#[derive(Debug, Clone, PartialEq)]
pub struct LeaveOneOutStop {
    /// The stop left out.
    pub stop_index: usize,
    /// Its d_k.
    pub travel_mm: f64,
    /// v without it.
    pub direction: Vector3<f64>,
    /// Angle between that v and the full solution's, degrees.
    pub angle_deg: f64,
    /// Expected RMS of that angle, √trace(Σ₋ₖ − Σ), degrees.
    pub expected_deg: f64,
    /// Δᵀ (Σ₋ₖ − Σ)⁻¹ Δ (χ² with 2 degrees of freedom on a correct model).
    pub chi2: f64,
    /// Its σ-equivalent for this stop alone.
    pub sigmas: f64,
    /// Whether its σ-equivalent after correcting for the number of stops reaches
    /// `warn_sigmas`: an influential (or bad) stop.
    pub influential: bool,
}

/// Leave-one-stop-out stability of v.
#[derive(Debug, Clone, PartialEq)]
pub struct LeaveOneOut {
    /// One entry per usable stop, in input order.
    pub stops: Vec<LeaveOneOutStop>,
    /// The stop with the largest χ².
    pub worst_stop_index: usize,
    /// The largest angle, degrees.
    pub max_angle_deg: f64,
    /// σ-equivalent of the worst stop after the Bonferroni correction.
    pub sigmas: f64,
    /// The verdict.
    pub verdict: Verdict,
    /// One sentence.
    pub reason: String,
}

/// How the stops are split in two.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Split {
    /// Alternate stops in travel order: two halves with the same geometry.
    OddEven,
    /// The lower and the upper half of the travel.
    LowerUpper,
}

impl Split {
    /// A short name.
    pub fn as_str(&self) -> &'static str {
        match self {
            Split::OddEven => tr!("odd/even stops"),
            Split::LowerUpper => tr!("lower/upper travel"),
        }
    }
}

/// One half's solve.
#[derive(Debug, Clone, PartialEq)]
pub struct HalfSolve {
    /// Its stops.
    pub stop_indices: Vec<usize>,
    /// Its v.
    pub direction: Vector3<f64>,
    /// Its 1-σ cone, degrees.
    pub direction_sigma_deg: f64,
}

/// Agreement of v between two halves of the session.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitHalf {
    /// How the stops were split.
    pub split: Split,
    /// The two halves.
    pub halves: [HalfSolve; 2],
    /// Angle between their v, degrees.
    pub angle_deg: f64,
    /// √trace(Σ_A + Σ_B): the expected RMS of that angle, degrees.
    pub combined_sigma_deg: f64,
    /// Δᵀ (Σ_A + Σ_B)⁻¹ Δ (χ² with 2 degrees of freedom).
    pub chi2: f64,
    /// Its σ-equivalent.
    pub sigmas: f64,
    /// The verdict.
    pub verdict: Verdict,
    /// One sentence.
    pub reason: String,
}

/// One stop's travel as the sphere measures it (for charts).
#[derive(Debug, Clone, PartialEq)]
pub struct StopTravel {
    /// The stop.
    pub stop_index: usize,
    /// d_k from the rail, mm.
    pub reported_travel_mm: f64,
    /// (c_z − h_k)/v_z with h_k = ±√(r² − r_k²) from the stop's circle radius (sign from the
    /// solution), mm; `None` without a circle.
    pub measured_travel_mm: Option<f64>,
    /// Its 1-σ (large near the sphere's equator, where h_k is ill-conditioned), mm.
    pub sigma_mm: Option<f64>,
}

/// The rail-scale check.
#[derive(Debug, Clone, PartialEq)]
pub struct RailScale {
    /// s: lidar-measured travel per reported rail mm.
    pub scale: f64,
    /// Its 1-σ.
    pub sigma: f64,
    /// σ-equivalent of |s − 1|.
    pub sigmas: f64,
    /// v with s fitted.
    pub direction: Vector3<f64>,
    /// Per-stop travel from the circles (charts: measured against reported).
    pub per_stop: Vec<StopTravel>,
    /// The verdict.
    pub verdict: Verdict,
    /// One sentence.
    pub reason: String,
}

/// One stop's circle centre against the straight track.
#[derive(Debug, Clone, PartialEq)]
pub struct StopTrack {
    /// The stop.
    pub stop_index: usize,
    /// d_k, mm.
    pub travel_mm: f64,
    /// The circle centre in the stop's own frame, mm.
    pub circle_center_mm: Point2<f64>,
    /// Circle centre minus the fitted straight track, mm (lidar-plane x, y).
    pub deviation_mm: Vector2<f64>,
    /// 1-σ of the centre in x and y, mm.
    pub sigma_mm: Vector2<f64>,
}

/// The rail-straightness check.
#[derive(Debug, Clone, PartialEq)]
pub struct Straightness {
    /// Per stop with a circle.
    pub per_stop: Vec<StopTrack>,
    /// RMS of |deviation| over the stops, mm.
    pub rms_deviation_mm: f64,
    /// Expected RMS of |deviation| from the centres' covariances, mm.
    pub expected_rms_mm: f64,
    /// The lidar origin's in-plane deviation at mid travel from the line through the end
    /// positions (the parabola term), mm.
    pub bow_mm: Vector2<f64>,
    /// |bow|, mm.
    pub bow_magnitude_mm: f64,
    /// 1-σ of the bow along its direction, mm.
    pub bow_sigma_mm: f64,
    /// σ-equivalent of the bow (χ²₂).
    pub bow_sigmas: f64,
    /// χ² of the centres about the parabola.
    pub scatter_chi2: f64,
    /// Its degrees of freedom, 2K − 6.
    pub scatter_dof: usize,
    /// σ-equivalent of the scatter.
    pub scatter_sigmas: f64,
    /// The verdict.
    pub verdict: Verdict,
    /// One sentence.
    pub reason: String,
}

/// One stop's circle radius against the sphere's slice.
#[derive(Debug, Clone, PartialEq)]
pub struct StopRadius {
    /// The stop.
    pub stop_index: usize,
    /// d_k, mm.
    pub travel_mm: f64,
    /// The solution's h_k, mm.
    pub h_mm: f64,
    /// Radius of the circle fitted to the stop's points, mm.
    pub fitted_radius_mm: f64,
    /// Its 1-σ, mm.
    pub sigma_mm: f64,
    /// √(r² − h_k²) of the solved sphere, mm.
    pub predicted_radius_mm: f64,
}

/// Range bias and radius fitted together (they are confounded for head-on beams).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BiasAndRadius {
    /// β, mm.
    pub bias_mm: f64,
    /// Its 1-σ, mm.
    pub bias_sigma_mm: f64,
    /// r, mm.
    pub radius_mm: f64,
    /// Its 1-σ, mm.
    pub radius_sigma_mm: f64,
}

/// The range-bias check.
#[derive(Debug, Clone, PartialEq)]
pub struct RangeBias {
    /// β (ranges read β too long), with the stated radius, mm.
    pub bias_mm: f64,
    /// Its 1-σ, mm.
    pub sigma_mm: f64,
    /// σ-equivalent of |β|.
    pub sigmas: f64,
    /// β and r both free, when the data determine them.
    pub with_free_radius: Option<BiasAndRadius>,
    /// Per-stop circle radii (charts: fitted against predicted).
    pub per_stop: Vec<StopRadius>,
    /// The verdict.
    pub verdict: Verdict,
    /// One sentence.
    pub reason: String,
}

/// The radius check.
#[derive(Debug, Clone, PartialEq)]
pub struct RadiusCheck {
    /// The radius the session states (or the user gave), mm.
    pub stated_mm: f64,
    /// The free-radius estimate, mm.
    pub estimated_mm: f64,
    /// Its 1-σ, mm.
    pub sigma_mm: f64,
    /// σ-equivalent of the difference.
    pub sigmas: f64,
    /// Whether every stop lies on one side of the sphere centre (radius weakly determined).
    pub one_sided: bool,
    /// The verdict.
    pub verdict: Verdict,
    /// One sentence.
    pub reason: String,
}

/// A sweep's time offset estimated separately at its slowest and fastest speed. A
/// latency is one time, whatever the speed; a position error that depends on the direction
/// of travel (backlash b: reports read b long moving back) looks, at one speed u, exactly
/// like a latency of b/(2u) (with a rail origin shifted by b/2), so the offsets found at two
/// speeds differ by (b/2)(1/u₁ − 1/u₂). At one speed the two cannot be told apart.
#[derive(Debug, Clone, PartialEq)]
pub struct OffsetBySpeed {
    /// The two speeds, mm/s (slow, fast).
    pub speeds_mm_s: [f64; 2],
    /// τ at each, s.
    pub offsets_s: [f64; 2],
    /// Their 1-σ, s.
    pub offset_sigmas_s: [f64; 2],
    /// Revolutions at each.
    pub revolutions: [usize; 2],
    /// The backlash that explains the difference, mm (reports moving back read this long).
    pub backlash_mm: f64,
    /// Its 1-σ, mm.
    pub backlash_sigma_mm: f64,
    /// σ-equivalent of the difference.
    pub sigmas: f64,
    /// The verdict.
    pub verdict: Verdict,
    /// One sentence.
    pub reason: String,
}

/// Every check; each may be unavailable (too little data, degenerate subset, cancelled).
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnostics {
    /// Leave-one-stop-out.
    pub leave_one_out: Result<LeaveOneOut, DiagnosticError>,
    /// Odd/even split.
    pub split_odd_even: Result<SplitHalf, DiagnosticError>,
    /// Lower/upper split.
    pub split_lower_upper: Result<SplitHalf, DiagnosticError>,
    /// The time offset at two speeds (sweeps only; `None` for stop-and-go).
    pub offset_by_speed: Option<Result<OffsetBySpeed, DiagnosticError>>,
    /// Rail scale.
    pub rail_scale: Result<RailScale, DiagnosticError>,
    /// Rail straightness.
    pub straightness: Result<Straightness, DiagnosticError>,
    /// Range bias.
    pub range_bias: Result<RangeBias, DiagnosticError>,
    /// Radius.
    pub radius: Result<RadiusCheck, DiagnosticError>,
}

/// Which check a [`CheckSummary`] is (so a front end can add its own advice to a line
/// without matching on its translated name).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Check {
    /// [`leave_one_out`].
    LeaveOneOut,
    /// [`split_half`] with [`Split::OddEven`].
    SplitOddEven,
    /// [`split_half`] with [`Split::LowerUpper`].
    SplitLowerUpper,
    /// The time offset at two speeds (sweeps).
    OffsetBySpeed,
    /// [`rail_scale`].
    RailScale,
    /// [`rail_straightness`].
    Straightness,
    /// [`range_bias`].
    RangeBias,
    /// [`radius_check`].
    Radius,
}

/// One line of a diagnostics table.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckSummary {
    /// Which check.
    pub kind: Check,
    /// The check's name.
    pub name: &'static str,
    /// The figure with its 1-σ and unit, formatted ("1.0102 ± 0.0011").
    pub value: String,
    /// Evidence, σ-equivalents (`None` when unavailable).
    pub sigmas: Option<f64>,
    /// The verdict (`None` when the check could not be computed).
    pub verdict: Option<Verdict>,
    /// The one-sentence reason (or why it is unavailable).
    pub reason: String,
}

impl Diagnostics {
    /// One line per check, in a fixed order.
    pub fn summaries(&self) -> Vec<CheckSummary> {
        fn line<T>(
            (kind, name): (Check, &'static str),
            r: &Result<T, DiagnosticError>,
            f: impl Fn(&T) -> (String, f64, Verdict, String),
        ) -> CheckSummary {
            match r {
                Ok(x) => {
                    let (value, sigmas, verdict, reason) = f(x);
                    CheckSummary {
                        kind,
                        name,
                        value,
                        sigmas: Some(sigmas),
                        verdict: Some(verdict),
                        reason,
                    }
                }
                Err(e) => CheckSummary {
                    kind,
                    name,
                    value: "-".into(),
                    sigmas: None,
                    verdict: None,
                    reason: tr!("not available: {e}."),
                },
            }
        }
        let split = |s: &SplitHalf| {
            (
                tr!("{:.4}° apart (σ {:.4}°)", s.angle_deg, s.combined_sigma_deg),
                s.sigmas,
                s.verdict,
                s.reason.clone(),
            )
        };
        let mut lines = vec![
            line(
                (Check::LeaveOneOut, tr!("leave-one-stop-out")),
                &self.leave_one_out,
                |l| {
                    (
                        tr!("max {:.4}° (stop {})", l.max_angle_deg, l.worst_stop_index),
                        l.sigmas,
                        l.verdict,
                        l.reason.clone(),
                    )
                },
            ),
            line(
                (Check::SplitOddEven, tr!("split half (odd/even)")),
                &self.split_odd_even,
                split,
            ),
            line(
                (Check::SplitLowerUpper, tr!("split half (lower/upper)")),
                &self.split_lower_upper,
                split,
            ),
        ];
        if let Some(o) = &self.offset_by_speed {
            lines.push(line(
                (Check::OffsetBySpeed, tr!("time offset by speed")),
                o,
                |o| {
                    (
                        tr!(
                            "{:.1}/{:.1} ms; backlash {:+.3} ± {:.3} mm",
                            1e3 * o.offsets_s[0],
                            1e3 * o.offsets_s[1],
                            o.backlash_mm,
                            o.backlash_sigma_mm
                        ),
                        o.sigmas,
                        o.verdict,
                        o.reason.clone(),
                    )
                },
            ));
        }
        lines.extend([
            line(
                (Check::RailScale, tr!("rail scale")),
                &self.rail_scale,
                |s| {
                    (
                        format!("{:.5} ± {:.5}", s.scale, s.sigma),
                        s.sigmas,
                        s.verdict,
                        s.reason.clone(),
                    )
                },
            ),
            line(
                (Check::Straightness, tr!("rail straightness")),
                &self.straightness,
                |s| {
                    (
                        tr!(
                            "bow {:.3} ± {:.3} mm, RMS {:.3} mm",
                            s.bow_magnitude_mm,
                            s.bow_sigma_mm,
                            s.rms_deviation_mm
                        ),
                        s.bow_sigmas,
                        s.verdict,
                        s.reason.clone(),
                    )
                },
            ),
            line(
                (Check::RangeBias, tr!("range bias")),
                &self.range_bias,
                |b| {
                    (
                        format!("{:+.3} ± {:.3} mm", b.bias_mm, b.sigma_mm),
                        b.sigmas,
                        b.verdict,
                        b.reason.clone(),
                    )
                },
            ),
            line((Check::Radius, tr!("sphere radius")), &self.radius, |r| {
                (
                    format!("{:.3} ± {:.3} mm", r.estimated_mm, r.sigma_mm),
                    r.sigmas,
                    r.verdict,
                    r.reason.clone(),
                )
            }),
        ]);
        lines
    }

    /// The worst verdict over the checks that could be computed (`Ok` when none could).
    pub fn worst(&self) -> Verdict {
        self.summaries()
            .iter()
            .filter_map(|s| s.verdict)
            .max()
            .unwrap_or(Verdict::Ok)
    }
}

/// Runs every check. See [`run_all_with_progress`].
pub fn run_all(stops: &[StopPoints], solution: &Solution, opts: &DiagnosticOptions) -> Diagnostics {
    run_all_with_progress(stops, solution, opts, &mut |_, _, _| {})
}

/// Runs every check; `progress(name, done, total)` is called before each check (`done`
/// of `total` checks finished). A raised cancel flag (in `opts.joint`) makes the remaining
/// checks [`DiagnosticError::Cancelled`].
pub fn run_all_with_progress(
    stops: &[StopPoints],
    solution: &Solution,
    opts: &DiagnosticOptions,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Diagnostics {
    const TOTAL: usize = 7;
    let mut step = 0;
    let mut next = |name: &str| {
        progress(name, step, TOTAL);
        step += 1;
    };
    next(tr!("leave-one-stop-out"));
    let leave_one_out = leave_one_out(stops, solution, opts);
    next(tr!("split half (odd/even)"));
    let split_odd_even = split_half(stops, solution, opts, Split::OddEven);
    next(tr!("split half (lower/upper)"));
    let split_lower_upper = split_half(stops, solution, opts, Split::LowerUpper);
    next(tr!("rail scale"));
    let rail_scale = rail_scale(stops, solution, opts);
    next(tr!("rail straightness"));
    let straightness = rail_straightness(stops, solution, opts);
    next(tr!("range bias"));
    let range_bias = range_bias(stops, solution, opts);
    next(tr!("sphere radius"));
    let radius = radius_check(stops, solution, opts);
    progress(tr!("done"), TOTAL, TOTAL);
    Diagnostics {
        leave_one_out,
        split_odd_even,
        split_lower_upper,
        offset_by_speed: None,
        rail_scale,
        straightness,
        range_bias,
        radius,
    }
}

/// The stops the solvers use (enough points), in input order.
fn usable(stops: &[StopPoints]) -> Vec<&StopPoints> {
    stops
        .iter()
        .filter(|s| s.points_mm.len() >= MIN_POINTS_PER_STOP)
        .collect()
}

/// The information JᵀWJ (p×p) of `stops` at `model` with the solver's residual model and
/// noise weights (unit weights without a noise model).
fn information(
    stops: &[&StopPoints],
    model: &geometry::RailSphere,
    opts: &DiagnosticOptions,
    free_radius: bool,
) -> nalgebra::DMatrix<f64> {
    let mut terms = Vec::new();
    geometry::noise_terms_into(
        stops,
        model,
        opts.joint.noise.as_ref(),
        opts.joint.residual,
        &mut terms,
    );
    let basis = geometry::TangentBasis::at(&model.direction);
    let ne = geometry::normal_equations(
        stops,
        model,
        &basis,
        Some(&terms),
        geometry::Loss::None,
        free_radius,
    );
    let p = crate::solver::crlb::parameter_count(free_radius);
    nalgebra::DMatrix::from_fn(p, p, |r, c| ne.jtwj[(r, c)])
}

/// (e₁·v, e₂·v): small rotations of v about the reference in the reference's tangent basis.
fn tangent_coords(basis: &[Vector3<f64>; 2], v: &Vector3<f64>) -> Vector2<f64> {
    Vector2::new(basis[0].dot(v), basis[1].dot(v))
}

/// A solution's 2×2 tangent covariance expressed in another tangent basis.
fn covariance_in(solution: &Solution, basis: &[Vector3<f64>; 2]) -> Matrix2<f64> {
    let s = &solution.covariance.tangent_basis;
    let j = Matrix2::new(
        basis[0].dot(&s[0]),
        basis[0].dot(&s[1]),
        basis[1].dot(&s[0]),
        basis[1].dot(&s[1]),
    );
    j * solution.covariance.direction_tangent * j.transpose()
}

/// Δᵀ C⁻¹ Δ with C's eigenvalues floored at `floor` (a near-singular difference covariance
/// must not turn rounding into evidence).
fn mahalanobis2(delta: &Vector2<f64>, c: &Matrix2<f64>, floor: f64) -> f64 {
    let sym = 0.5 * (c + c.transpose());
    let eig = sym.symmetric_eigen();
    let mut total = 0.0;
    for k in 0..2 {
        let lambda = eig.eigenvalues[k].max(floor).max(f64::MIN_POSITIVE);
        let x = eig.eigenvectors.column(k).dot(delta);
        total += x * x / lambda;
    }
    total
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b)).to_degrees()
}

/// The smaller eigenvalue of a leave-one-out difference covariance is floored at this
/// fraction of its trace. Removing a stop near the sphere's equator changes v almost only
/// in one direction; in the other, Σ₋ₖ − Σ is tiny and second-order effects of the grazing
/// beams (whose residual bends like 1/cos³ ι) would pass for evidence: without the floor, 3
/// of 20 clean paper-like simulations failed.
const LOO_MIN_EIGEN_FRACTION: f64 = 0.1;

/// Leave-one-stop-out: v without each stop, against its expected spread (module docs).
///
/// # Errors
/// Fewer than 4 usable stops, a failed re-solve, cancellation.
pub fn leave_one_out(
    stops: &[StopPoints],
    solution: &Solution,
    opts: &DiagnosticOptions,
) -> Result<LeaveOneOut, DiagnosticError> {
    let used = usable(stops);
    if used.len() < 4 {
        return Err(DiagnosticError::NotEnoughData(tr!(
            "{} usable stops; leaving one out needs at least 4",
            used.len()
        )));
    }
    let start = solution.model();
    // The reference is the full set re-solved the same way (warm start, weights refreshed
    // at the start), so the differences hold only what leaving the stop out changes.
    let free = solution.radius_estimated;
    let extra = Extra {
        radius: free,
        ..Extra::default()
    };
    let reference = extended::fit_with(&used, &start, &opts.joint, extra, false)?;
    let basis_at = geometry::TangentBasis::at(&reference.model.direction);
    let basis = [basis_at.e1, basis_at.e2];
    let sigma2 = solution.covariance.residual_variance;
    // Cov(v₋ₖ − v) = σ̂² [(F − Fₖ)⁻¹ − F⁻¹]_vv, both informations at the reference model:
    // exactly nested, so positive semi-definite. (The covariances of the two fits, each at
    // its own estimate, differ by more than that for grazing beams, whose information
    // changes fast with the model.)
    let model = reference.model;
    let info = |skip: Option<usize>| -> nalgebra::DMatrix<f64> {
        let refs: Vec<&StopPoints> = used
            .iter()
            .enumerate()
            .filter(|(i, _)| Some(*i) != skip)
            .map(|(_, s)| *s)
            .collect();
        information(&refs, &model, opts, free)
    };
    let full_inv = crate::solver::crlb::inverse_spd(&info(None))?;
    let dv = geometry::DIRECTION;
    let block = |m: &nalgebra::DMatrix<f64>| {
        Matrix2::new(
            m[(dv, dv)],
            m[(dv, dv + 1)],
            m[(dv + 1, dv)],
            m[(dv + 1, dv + 1)],
        )
    };
    let full = block(&full_inv) * sigma2;
    let floor = 1e-9 * full.trace().max(f64::MIN_POSITIVE);
    let v_ref = tangent_coords(&basis, &reference.model.direction);
    let k = used.len() as f64;
    let mut out = Vec::with_capacity(used.len());
    for (skip, stop) in used.iter().enumerate() {
        if opts.cancelled() {
            return Err(DiagnosticError::Cancelled);
        }
        let rest: Vec<&StopPoints> = used
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != skip)
            .map(|(_, s)| *s)
            .collect();
        // Warm start at the reference, its noise statistics frozen.
        let sol = extended::fit_with(&rest, &model, &opts.joint, extra, false)?;
        let direction = sol.model.direction;
        let diff = match crate::solver::crlb::inverse_spd(&info(Some(skip))) {
            Ok(inv) => block(&inv) * sigma2 - full,
            // Without this stop the rest cannot determine v: any move is expected.
            Err(_) => Matrix2::identity() * f64::INFINITY,
        };
        let delta = tangent_coords(&basis, &direction) - v_ref;
        let chi2 = if diff.iter().all(|x| x.is_finite()) {
            // The linear theory is least accurate in the direction a stop barely informs
            // (a stop at the equator, grazing beams): cap the anisotropy at 10:1.
            mahalanobis2(
                &delta,
                &diff,
                floor.max(LOO_MIN_EIGEN_FRACTION * diff.trace()),
            )
        } else {
            0.0
        };
        out.push(LeaveOneOutStop {
            stop_index: stop.stop_index,
            travel_mm: stop.travel_mm,
            direction,
            angle_deg: angle_deg(&direction, &reference.model.direction),
            expected_deg: diff.trace().max(0.0).sqrt().to_degrees(),
            chi2,
            sigmas: 0.0,
            influential: false,
        });
    }
    // Self-calibration: the χ²ₖ of a clean session run a little above χ²₂ (second-order
    // effects of grazing beams); scale them so that their median is χ²₂'s, 2 ln 2, when it
    // is above. One bad stop barely moves the median.
    let mut sorted: Vec<f64> = out.iter().map(|s| s.chi2).collect();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0);
    let inflation = (median / (2.0 * std::f64::consts::LN_2)).max(1.0);
    for s in &mut out {
        s.chi2 /= inflation;
        let ln_p = stats::ln_chi2_2_upper(s.chi2);
        s.sigmas = stats::sigmas_from_ln_p(ln_p);
        s.influential = stats::sigmas_from_ln_p((ln_p + k.ln()).min(0.0)) >= opts.warn_sigmas;
    }
    let worst = out
        .iter()
        .max_by(|a, b| a.chi2.total_cmp(&b.chi2))
        .ok_or_else(|| DiagnosticError::NotEnoughData(tr!("no stops").into()))?;
    let sigmas = stats::sigmas_from_ln_p((stats::ln_chi2_2_upper(worst.chi2) + k.ln()).min(0.0));
    let large = worst.angle_deg
        >= opts.tolerances.direction_fraction_of_sigma * solution.direction_sigma_deg;
    let verdict = opts.verdict(sigmas, large);
    let reason = match verdict {
        Verdict::Ok => tr!(
            "No single stop moves v by more than expected (worst: stop {}, {:.4}°, {:.1}σ after correcting for {} stops).",
            worst.stop_index,
            worst.angle_deg,
            sigmas,
            out.len()
        ),
        _ => tr!(
            "Leaving out stop {} moves v by {:.4}° ({:.1}σ after correcting for {} stops): check that stop's points.",
            worst.stop_index,
            worst.angle_deg,
            sigmas,
            out.len()
        ),
    };
    let max_angle_deg = out.iter().map(|s| s.angle_deg).fold(0.0, f64::max);
    let worst_stop_index = worst.stop_index;
    Ok(LeaveOneOut {
        stops: out,
        worst_stop_index,
        max_angle_deg,
        sigmas,
        verdict,
        reason,
    })
}

/// Split-half agreement of v (module docs).
///
/// # Errors
/// Fewer than 6 usable stops, a failed half solve (e.g. a half at one rail position),
/// cancellation.
pub fn split_half(
    stops: &[StopPoints],
    solution: &Solution,
    opts: &DiagnosticOptions,
    split: Split,
) -> Result<SplitHalf, DiagnosticError> {
    let mut used = usable(stops);
    if used.len() < 6 {
        return Err(DiagnosticError::NotEnoughData(tr!(
            "{} usable stops; two halves need at least 6",
            used.len()
        )));
    }
    used.sort_by(|a, b| {
        a.travel_mm
            .total_cmp(&b.travel_mm)
            .then(a.stop_index.cmp(&b.stop_index))
    });
    let n = used.len();
    let in_first = |i: usize| match split {
        Split::OddEven => i.is_multiple_of(2),
        Split::LowerUpper => i < n / 2,
    };
    let start = solution.model();
    let mut halves = Vec::with_capacity(2);
    for first in [true, false] {
        if opts.cancelled() {
            return Err(DiagnosticError::Cancelled);
        }
        let half: Vec<StopPoints> = used
            .iter()
            .enumerate()
            .filter(|(i, _)| in_first(*i) == first)
            .map(|(_, s)| (*s).clone())
            .collect();
        let sol = joint::solve_from(&half, &start, &opts.joint)?;
        halves.push((half.iter().map(|s| s.stop_index).collect::<Vec<_>>(), sol));
    }
    let (b_idx, b) = halves.pop().ok_or(DiagnosticError::Cancelled)?;
    let (a_idx, a) = halves.pop().ok_or(DiagnosticError::Cancelled)?;
    Ok(compare_halves(
        split,
        (a_idx, &a),
        (b_idx, &b),
        solution,
        opts,
    ))
}

/// The split-half verdict on two half solutions (shared by stop-and-go and sweeps).
fn compare_halves(
    split: Split,
    (a_idx, a): (Vec<usize>, &Solution),
    (b_idx, b): (Vec<usize>, &Solution),
    solution: &Solution,
    opts: &DiagnosticOptions,
) -> SplitHalf {
    let basis = solution.covariance.tangent_basis;
    let delta = tangent_coords(&basis, &a.direction) - tangent_coords(&basis, &b.direction);
    let combined = covariance_in(a, &basis) + covariance_in(b, &basis);
    let chi2 = mahalanobis2(&delta, &combined, 1e-12 * combined.trace().max(0.0));
    let sigmas = stats::sigmas_from_ln_p(stats::ln_chi2_2_upper(chi2));
    let angle = angle_deg(&a.direction, &b.direction);
    let combined_sigma_deg = combined.trace().max(0.0).sqrt().to_degrees();
    let large = angle >= opts.tolerances.direction_fraction_of_sigma * solution.direction_sigma_deg;
    let verdict = opts.verdict(sigmas, large);
    let reason = match (verdict, split) {
        (Verdict::Ok, _) => tr!(
            "The two halves ({}) agree: {angle:.4}° apart, {sigmas:.1}σ.",
            split.as_str()
        ),
        (_, Split::OddEven) => tr!(
            "Alternate stops disagree: {angle:.4}° apart, {sigmas:.1}σ; the noise is larger than the model says or some stops are bad."
        ),
        (_, Split::LowerUpper) => tr!(
            "The lower and upper halves of the travel disagree: {angle:.4}° apart, {sigmas:.1}σ; the rail, the ball or its radius is not what the model assumes."
        ),
    };
    SplitHalf {
        split,
        halves: [
            HalfSolve {
                stop_indices: a_idx,
                direction: a.direction,
                direction_sigma_deg: a.direction_sigma_deg,
            },
            HalfSolve {
                stop_indices: b_idx,
                direction: b.direction,
                direction_sigma_deg: b.direction_sigma_deg,
            },
        ],
        angle_deg: angle,
        combined_sigma_deg,
        chi2,
        sigmas,
        verdict,
        reason,
    }
}

/// A stop's own circle fit with its covariance.
struct StopCircle<'a> {
    stop: &'a StopPoints,
    center_mm: Point2<f64>,
    radius_mm: f64,
    /// Covariance of (c_x, c_y, r).
    covariance: Matrix3<f64>,
    /// The solution's h_k.
    h_mm: f64,
}

/// Circle fits of every usable stop, with sandwich covariances: the unweighted fit's
/// (JᵀJ)⁻¹ (Σ σᵢ² JᵢᵀJᵢ) (JᵀJ)⁻¹, σᵢ² = σ̂² / wᵢ from the noise model's second-order
/// geometric variance at each point's incidence on the solved sphere (σ̂² the solution's
/// residual variance; unit weights without a noise model).
fn stop_circles<'a>(
    stops: &[&'a StopPoints],
    solution: &Solution,
    opts: &DiagnosticOptions,
) -> Vec<StopCircle<'a>> {
    let model = solution.model();
    let sigma2 = solution.covariance.residual_variance;
    let mut out = Vec::with_capacity(stops.len());
    for s in stops {
        let Ok(fit) = fit_circle(&s.points_mm) else {
            continue;
        };
        let c = fit.circle.center_mm;
        let (mut a, mut b) = (Matrix3::<f64>::zeros(), Matrix3::<f64>::zeros());
        for p in &s.points_mm {
            let d = p - c;
            let dist = d.norm();
            if dist <= 0.0 {
                continue;
            }
            let j = Vector3::new(-d.x / dist, -d.y / dist, -1.0);
            let w = match &opts.joint.noise {
                Some(n) => {
                    let cos = geometry::beam_cos_incidence(&model, p, s.travel_mm);
                    PointNoise::at(n, ResidualModel::SecondOrder, cos, model.radius_mm).weight
                }
                None => 1.0,
            };
            let jj = j * j.transpose();
            a += jj;
            b += jj * (sigma2 / w);
        }
        let Some(inv) = a.try_inverse() else {
            continue;
        };
        let covariance = inv * b * inv;
        out.push(StopCircle {
            stop: s,
            center_mm: c,
            radius_mm: fit.circle.radius_mm,
            covariance,
            h_mm: model.center_mm.z - s.travel_mm * model.direction.z,
        });
    }
    out
}

/// Rail scale: s fitted with the joint model (module docs).
///
/// # Errors
/// A degenerate fit (e.g. the radius free as well and every stop on one side).
pub fn rail_scale(
    stops: &[StopPoints],
    solution: &Solution,
    opts: &DiagnosticOptions,
) -> Result<RailScale, DiagnosticError> {
    if opts.cancelled() {
        return Err(DiagnosticError::Cancelled);
    }
    let used = usable(stops);
    let fit = extended::fit(
        &used,
        &solution.model(),
        &opts.joint,
        Extra {
            radius: solution.radius_estimated,
            scale: true,
            bias: false,
        },
    )?;
    let sigma = fit.sigma(fit.scale_index);
    let sigmas = stats::z_score(fit.scale - 1.0, sigma);
    let large = (fit.scale - 1.0).abs() >= opts.tolerances.rail_scale;
    let verdict = opts.verdict(sigmas, large);
    let reason = match verdict {
        Verdict::Ok => tr!(
            "The lidar travelled {:.5} ± {:.5} mm per reported rail mm: consistent with the rail's positions.",
            fit.scale,
            sigma
        ),
        _ => tr!(
            "The lidar travelled {:.5} ± {:.5} mm per reported rail mm ({sigmas:.1}σ, {:+.2} %): check the rail's steps/mm (a wrong ball radius pulls on this too).",
            fit.scale,
            sigma,
            100.0 * (fit.scale - 1.0)
        ),
    };
    let model = solution.model();
    let r = model.radius_mm;
    let per_stop = {
        let circles = stop_circles(&used, solution, opts);
        used.iter()
            .map(|s| {
                let c = circles.iter().find(|c| c.stop.stop_index == s.stop_index);
                let measured = c.and_then(|c| {
                    let rk = c.radius_mm;
                    let h_abs = (r * r - rk * rk).max(0.0).sqrt();
                    let h = if c.h_mm < 0.0 { -h_abs } else { h_abs };
                    let vz = model.direction.z;
                    (vz.abs() > 1e-9).then(|| {
                        let travel = (model.center_mm.z - h) / vz;
                        let sigma_r = c.covariance[(2, 2)].max(0.0).sqrt();
                        // dh/dr_k = −r_k/h; floored near the equator.
                        let sigma_h = rk * sigma_r / h_abs.max(sigma_r.max(1e-6).sqrt());
                        (travel, sigma_h / vz.abs())
                    })
                });
                StopTravel {
                    stop_index: s.stop_index,
                    reported_travel_mm: s.travel_mm,
                    measured_travel_mm: measured.map(|m| m.0),
                    sigma_mm: measured.map(|m| m.1),
                }
            })
            .collect()
    };
    Ok(RailScale {
        scale: fit.scale,
        sigma,
        sigmas,
        direction: fit.model.direction,
        per_stop,
        verdict,
        reason,
    })
}

/// Rail straightness: the circle-centre track against a straight line (module docs).
///
/// # Errors
/// Fewer than 4 stops with a circle, or all at one rail position.
pub fn rail_straightness(
    stops: &[StopPoints],
    solution: &Solution,
    opts: &DiagnosticOptions,
) -> Result<Straightness, DiagnosticError> {
    if opts.cancelled() {
        return Err(DiagnosticError::Cancelled);
    }
    let used = usable(stops);
    let circles = stop_circles(&used, solution, opts);
    if circles.len() < 4 {
        return Err(DiagnosticError::NotEnoughData(tr!(
            "{} stops with a circle; a track needs at least 4",
            circles.len()
        )));
    }
    let (lo, hi) = circles
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), c| {
            (lo.min(c.stop.travel_mm), hi.max(c.stop.travel_mm))
        });
    let half = 0.5 * (hi - lo);
    if half.is_nan() || half <= 0.0 {
        return Err(DiagnosticError::NotEnoughData(
            tr!("every stop is at one rail position").into(),
        ));
    }
    let mid = 0.5 * (hi + lo);
    // Weighted (GLS) fit of m(u) = a + b u [+ q u²], 2-D, u = (d − mid)/half.
    type M6 = SMatrix<f64, 6, 6>;
    type V6 = SVector<f64, 6>;
    let design = |u: f64| {
        SMatrix::<f64, 2, 6>::from_row_slice(&[
            1.0,
            0.0,
            u,
            0.0,
            u * u,
            0.0, //
            0.0,
            1.0,
            0.0,
            u,
            0.0,
            u * u,
        ])
    };
    let weights: Vec<Matrix2<f64>> = circles
        .iter()
        .map(|c| {
            let cov = c.covariance.fixed_view::<2, 2>(0, 0).into_owned();
            cov.try_inverse().unwrap_or_else(Matrix2::zeros)
        })
        .collect();
    let solve = |params: usize| -> Option<(V6, M6)> {
        let (mut n, mut rhs) = (M6::zeros(), V6::zeros());
        for (c, w) in circles.iter().zip(&weights) {
            let x = design((c.stop.travel_mm - mid) / half);
            n += x.transpose() * w * x;
            rhs += x.transpose() * w * c.center_mm.coords;
        }
        if params < 6 {
            for k in params..6 {
                for j in 0..6 {
                    n[(k, j)] = 0.0;
                    n[(j, k)] = 0.0;
                }
                n[(k, k)] = 1.0;
                rhs[k] = 0.0;
            }
        }
        let inv = n.try_inverse()?;
        Some((inv * rhs, inv))
    };
    let degenerate =
        || DiagnosticError::NotEnoughData(tr!("the circle-centre track is degenerate").into());
    let (line, _) = solve(4).ok_or_else(degenerate)?;
    let (quad, quad_inv) = solve(6).ok_or_else(degenerate)?;
    let mut per_stop = Vec::with_capacity(circles.len());
    let (mut sum_sq, mut expected_sq, mut scatter_chi2) = (0.0, 0.0, 0.0);
    for (c, w) in circles.iter().zip(&weights) {
        let x = design((c.stop.travel_mm - mid) / half);
        let dev = c.center_mm.coords - x * line;
        let dev_q = c.center_mm.coords - x * quad;
        scatter_chi2 += dev_q.dot(&(w * dev_q));
        sum_sq += dev.norm_squared();
        expected_sq += c.covariance[(0, 0)] + c.covariance[(1, 1)];
        per_stop.push(StopTrack {
            stop_index: c.stop.stop_index,
            travel_mm: c.stop.travel_mm,
            circle_center_mm: c.center_mm,
            deviation_mm: dev,
            sigma_mm: Vector2::new(
                c.covariance[(0, 0)].max(0.0).sqrt(),
                c.covariance[(1, 1)].max(0.0).sqrt(),
            ),
        });
    }
    let k = circles.len() as f64;
    let scatter_dof = 2 * circles.len() - 6;
    // The bow's covariance, inflated by the reduced χ² when the centres scatter more than
    // their modelled covariances say (≈ 1.3 on clean paper-like simulations): the bow test
    // then rests on the observed scatter, not on the noise model's absolute level.
    let inflation = if scatter_dof > 0 {
        (scatter_chi2 / scatter_dof as f64).max(1.0)
    } else {
        1.0
    };
    let bow = Vector2::new(quad[4], quad[5]);
    let bow_cov = quad_inv.fixed_view::<2, 2>(4, 4).into_owned() * inflation;
    let bow_magnitude_mm = bow.norm();
    let bow_sigma_mm = match bow.try_normalize(0.0) {
        Some(u) => u.dot(&(bow_cov * u)).max(0.0).sqrt(),
        None => (0.5 * bow_cov.trace()).max(0.0).sqrt(),
    };
    let bow_chi2 = mahalanobis2(&bow, &bow_cov, 0.0);
    let bow_sigmas = stats::sigmas_from_ln_p(stats::ln_chi2_2_upper(bow_chi2));
    let scatter_sigmas = if scatter_dof > 0 {
        stats::sigmas_from_ln_p(stats::ln_chi2_upper(scatter_chi2, scatter_dof))
    } else {
        0.0
    };
    let rms = (sum_sq / k).sqrt();
    let bow_verdict = opts.verdict(bow_sigmas, bow_magnitude_mm >= opts.tolerances.bow_mm);
    // Excess scatter alone (no bow) warns at most, and only on strong evidence: its scale
    // is the noise model's, which describes circle centres only roughly.
    let scatter_verdict = if scatter_sigmas >= opts.fail_sigmas {
        Verdict::Warn
    } else {
        Verdict::Ok
    };
    let verdict = bow_verdict.max(scatter_verdict);
    let reason = if bow_verdict >= scatter_verdict && bow_verdict != Verdict::Ok {
        tr!(
            "The sphere-centre track bows {bow_magnitude_mm:.3} ± {bow_sigma_mm:.3} mm at mid travel ({bow_sigmas:.1}σ): the rail is not straight."
        )
    } else if scatter_verdict != Verdict::Ok {
        tr!(
            "The circle centres scatter about a smooth track more than their noise allows (χ² {scatter_chi2:.0} for {scatter_dof}, {scatter_sigmas:.1}σ; RMS {rms:.3} mm): a wobbling rail or a noisier lidar."
        )
    } else if scatter_sigmas >= opts.warn_sigmas {
        tr!(
            "No bow ({bow_magnitude_mm:.3} ± {bow_sigma_mm:.3} mm); the centres scatter somewhat more than modelled (RMS {rms:.3} mm against {:.3} mm, {scatter_sigmas:.1}σ), not enough to warn.",
            (expected_sq / k).sqrt()
        )
    } else {
        tr!(
            "The sphere-centre track is straight: bow {bow_magnitude_mm:.3} ± {bow_sigma_mm:.3} mm, RMS deviation {rms:.3} mm (expected {:.3} mm).",
            (expected_sq / k).sqrt()
        )
    };
    Ok(Straightness {
        per_stop,
        rms_deviation_mm: rms,
        expected_rms_mm: (expected_sq / k).sqrt(),
        bow_mm: bow,
        bow_magnitude_mm,
        bow_sigma_mm,
        bow_sigmas,
        scatter_chi2,
        scatter_dof,
        scatter_sigmas,
        verdict,
        reason,
    })
}

/// Range bias: β fitted with the stated radius; per-stop circle radii (module docs).
///
/// # Errors
/// A degenerate fit.
pub fn range_bias(
    stops: &[StopPoints],
    solution: &Solution,
    opts: &DiagnosticOptions,
) -> Result<RangeBias, DiagnosticError> {
    if opts.cancelled() {
        return Err(DiagnosticError::Cancelled);
    }
    let used = usable(stops);
    let stated = stated_radius(solution, opts);
    let start = geometry::RailSphere {
        radius_mm: stated,
        ..solution.model()
    };
    let fit = extended::fit(
        &used,
        &start,
        &opts.joint,
        Extra {
            radius: false,
            scale: false,
            bias: true,
        },
    )?;
    let sigma_mm = fit.sigma(fit.bias_index);
    let sigmas = stats::z_score(fit.bias_mm, sigma_mm);
    let with_free_radius = extended::fit(
        &used,
        &start,
        &opts.joint,
        Extra {
            radius: true,
            scale: false,
            bias: true,
        },
    )
    .ok()
    .map(|f| BiasAndRadius {
        bias_mm: f.bias_mm,
        bias_sigma_mm: f.sigma(f.bias_index),
        radius_mm: f.model.radius_mm,
        radius_sigma_mm: f.sigma(f.radius_index),
    });
    let large = fit.bias_mm.abs() >= opts.tolerances.range_bias_mm;
    let verdict = opts.verdict(sigmas, large);
    let reason = match verdict {
        Verdict::Ok => tr!(
            "No range bias: {:+.3} ± {sigma_mm:.3} mm with the stated radius.",
            fit.bias_mm
        ),
        // With the radius fixed, a ball larger than stated also fits as ranges reading
        // long (by several times the radius error: the bias is nearly a translation).
        _ => tr!(
            "Ranges read {:.3} ± {sigma_mm:.3} mm too {} ({sigmas:.1}σ), or the ball is {} than stated: the two look alike (see the radius check).",
            fit.bias_mm.abs(),
            if fit.bias_mm > 0.0 {
                tr!("long")
            } else {
                tr!("short")
            },
            if fit.bias_mm > 0.0 {
                tr!("larger")
            } else {
                tr!("smaller")
            },
        ),
    };
    let model = solution.model();
    let r = model.radius_mm;
    let per_stop = stop_circles(&used, solution, opts)
        .iter()
        .map(|c| StopRadius {
            stop_index: c.stop.stop_index,
            travel_mm: c.stop.travel_mm,
            h_mm: c.h_mm,
            fitted_radius_mm: c.radius_mm,
            sigma_mm: c.covariance[(2, 2)].max(0.0).sqrt(),
            predicted_radius_mm: (r * r - c.h_mm * c.h_mm).max(0.0).sqrt(),
        })
        .collect();
    Ok(RangeBias {
        bias_mm: fit.bias_mm,
        sigma_mm,
        sigmas,
        with_free_radius,
        per_stop,
        verdict,
        reason,
    })
}

/// The radius the calibration was told: `opts.joint.radius_mm` when valid, else the
/// solution's.
fn stated_radius(solution: &Solution, opts: &DiagnosticOptions) -> f64 {
    let r = opts.joint.radius_mm;
    if r.is_finite() && r > 0.0 {
        r
    } else {
        solution.sphere_radius_mm
    }
}

/// Radius check: the free-radius estimate against the stated radius.
///
/// # Errors
/// A failed free-radius solve.
pub fn radius_check(
    stops: &[StopPoints],
    solution: &Solution,
    opts: &DiagnosticOptions,
) -> Result<RadiusCheck, DiagnosticError> {
    if opts.cancelled() {
        return Err(DiagnosticError::Cancelled);
    }
    let stated = stated_radius(solution, opts);
    let free = if solution.radius_estimated {
        solution.clone()
    } else {
        let o = JointOptions {
            free_radius: true,
            ..opts.joint.clone()
        };
        joint::solve_from(stops, &solution.model(), &o)?
    };
    Ok(radius_verdict(&free, stated, opts))
}

/// The radius verdict on a free-radius solution against the stated radius (shared by
/// stop-and-go and sweeps).
fn radius_verdict(free: &Solution, stated: f64, opts: &DiagnosticOptions) -> RadiusCheck {
    let sigma_mm = free.radius_sigma_mm.unwrap_or(0.0);
    let deviation = free.sphere_radius_mm - stated;
    let sigmas = stats::z_score(deviation, sigma_mm);
    let one_sided = free
        .warnings
        .iter()
        .any(|w| matches!(w, super::solution::SolveWarning::RadiusWeaklyDetermined));
    let verdict = opts.verdict(sigmas, deviation.abs() >= opts.tolerances.radius_mm);
    let reason = match verdict {
        Verdict::Ok if one_sided => tr!(
            "Every stop lies on one side of the sphere centre, so the radius is weakly determined: {:.3} ± {sigma_mm:.3} mm against {stated:.3} mm stated.",
            free.sphere_radius_mm
        ),
        Verdict::Ok => tr!(
            "The ball's radius, {:.3} ± {sigma_mm:.3} mm, agrees with the stated {stated:.3} mm.",
            free.sphere_radius_mm
        ),
        _ => tr!(
            "The ball's radius is {:.3} ± {sigma_mm:.3} mm, not the stated {stated:.3} mm ({sigmas:.1}σ): measure the ball (ranges reading {} look similar).",
            free.sphere_radius_mm,
            if deviation > 0.0 {
                tr!("long")
            } else {
                tr!("short")
            }
        ),
    };
    RadiusCheck {
        stated_mm: stated,
        estimated_mm: free.sphere_radius_mm,
        sigma_mm,
        sigmas,
        one_sided,
        verdict,
        reason,
    }
}
