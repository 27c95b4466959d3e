//! The paper's method (Liu et al. 2025, sections 1.2-1.4 and 2.1), reproduced as written,
//! weaknesses included: it is our baseline.
//!
//! 1. Per stop, a least-squares circle (eq. 3; [`fit_circle`]): centre (x_k, y_k), radius r_k.
//! 2. h_k = ±√(r_B² − r_k²) (eq. 4; 0 when noise makes r_k > r_B), signs from the rail order
//!    ([`signed_heights`]); O_B(k) = (x_k, y_k, h_k) in frame k.
//! 3. v_k = (O_B(0) − O_B(k)) / d_k, normalised (eq. 5/6; d_k signed so stops on either side
//!    of stop 0 work; stops at d_k = 0 skipped), v₀ = normalised Σ v_k (eq. 7) over the stops
//!    left after excluding those nearest the sphere centre ([`Exclude`]).
//! 4. Iterate (section 1.4 steps 2-5): map every point to frame 0 with v_m (eq. 8); with v_m
//!    fixed, Gauss-Newton fit of the centre with the known radius (eq. 9) started from
//!    O_B,m; with that centre O_B,m+1 fixed, the linear least squares of eq. 10 over every
//!    point of the stops with d_k ≠ 0, normalised, is v_m+1. Stop after `max_iterations`
//!    or when ‖v_m+1 − v_m‖ < e.
//!
//! # The error curve E_m (eq. 11)
//! E_m pairs v_m with O_B,m, exactly as eq. 11 and step 2 write it: O_B,0 is the centre
//! obtained with the initial estimate, i.e. O_B(0) = (x_0, y_0, h_0) of the reference stop,
//! and for m ≥ 1 O_B,m is the centre fitted with v_m−1 (the one v_m was solved from). As in
//! eq. 11 the mean runs over the points of stops k = 1..K, i.e. every stop but the
//! reference stop 0. (This pairing reproduces the paper's large E_0 of Table 1; the
//! [`Solution`]'s `mean_abs_residual_mm` is over every point, as for the joint method.)
//!
//! # Final estimate
//! v = v_M and centre O_B,M (the last pair). The [`Solution`]'s covariance and statistics are
//! evaluated there with the same residual, Jacobian and noise model as the joint method,
//! so the two can be compared honestly; they describe the estimate's local fit and do not
//! account for the method's bias.
//!
//! # Gauss-Newton safeguard
//! The paper's Gauss-Newton step for the centre is taken in full unless it raises the
//! cost, in which case it is halved (up to 30 times). On well-posed data full steps are
//! always accepted, so the safeguard changes nothing there.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::{Matrix3, Point3, Vector3};

use super::StopPoints;
use super::circle::fit_circle;
use super::geometry::{Loss, RailSphere, ResidualModel};
use super::noise::RangeNoise;
use super::solution::{
    Assembly, Convergence, Solution, SolveError, SolveWarning, Termination, assemble,
    check_stop_set, usable_stops,
};
use crate::model::{IterationRecord, Method, RailToward};

/// The paper excluded 18 of its 35 stops (those nearest the centre) from eq. 7.
pub const PAPER_EXCLUDED: (usize, usize) = (18, 35);

/// Which stops eq. 7 leaves out (those nearest the sphere centre, where h_k = √(r_B² − r_k²)
/// is ill-conditioned). At least two stops always remain.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Exclude {
    /// The paper's fraction: round(18/35 × stops) nearest the centre (default).
    #[default]
    PaperFraction,
    /// The n stops with the smallest |h_k|.
    NearestCount(usize),
    /// Every stop with |h_k| below this, mm.
    AbsHBelowMm(f64),
}

/// Options of [`solve`].
#[derive(Debug, Clone)]
pub struct PaperOptions {
    /// Which stops the initial estimate (eq. 7) excludes. Default: the paper's fraction.
    pub exclude: Exclude,
    /// Iteration limit (the paper: 20). Default: 20.
    pub max_iterations: usize,
    /// e: stop when ‖v_m+1 − v_m‖ < e. Default: 1e-9.
    pub tolerance: f64,
    /// r_B, mm. No default: `Default` leaves NaN, which [`solve`] rejects.
    pub radius_mm: f64,
    /// Sign convention of v_z. Default: +z.
    pub rail_toward: RailToward,
    /// Noise model for the reported covariance only (the paper's estimate is unweighted).
    /// Default: none.
    pub noise: Option<RangeNoise>,
    /// Raised by another thread to stop early; checked every iteration. Default: none.
    pub cancel: Option<Arc<AtomicBool>>,
}

impl Default for PaperOptions {
    fn default() -> Self {
        PaperOptions {
            exclude: Exclude::PaperFraction,
            max_iterations: 20,
            tolerance: 1e-9,
            radius_mm: f64::NAN,
            rail_toward: RailToward::PlusZ,
            noise: None,
            cancel: None,
        }
    }
}

impl PaperOptions {
    /// Default options with radius r_B.
    pub fn with_radius(radius_mm: f64) -> PaperOptions {
        PaperOptions {
            radius_mm,
            ..PaperOptions::default()
        }
    }
}

/// Signed h_k (eq. 4) of stops with rail travel `travel_mm[k]` and fitted circle radius
/// `circle_radius_mm[k]` on a sphere of `sphere_radius_mm`.
///
/// |h_k| = √(r_B² − r_k²), 0 when r_k > r_B. h_k = (c − d_k v)_z is the centre's height over
/// the stop's plane; it falls as travel rises when v_z > 0 (`rail_toward` = +z) and rises
/// when v_z < 0. The stop with the largest circle (the first one, in rail order, on ties)
/// is nearest the centre: stops at smaller travel get sign +s, stops at larger travel −s
/// (s = `rail_toward.sign()`). The largest circle itself, and any stop at its position:
/// - at the end of travel (no stop on one side), every other stop is on one side of the
///   centre, with |h| linear in travel; the peak is on their side (−s if it is first, +s if
///   last: all on one side) unless their |h| trend, extrapolated to the peak's travel, has
///   crossed zero (the centre lies between the peak and its neighbour): then the opposite
///   sign. With fewer than two other rail positions: all on one side;
/// - otherwise its neighbours' circles decide: the centre lies toward the neighbour with
///   the larger circle (mean over stops at the nearest travel on each side), so with the
///   smaller-travel neighbour's circle larger the stop is past the centre (−s), with the
///   larger-travel neighbour's larger it is before it (+s), and with equal neighbours it is
///   at the centre (h = 0).
pub fn signed_heights(
    travel_mm: &[f64],
    circle_radius_mm: &[f64],
    sphere_radius_mm: f64,
    rail_toward: RailToward,
) -> Vec<f64> {
    let n = travel_mm.len().min(circle_radius_mm.len());
    let s = rail_toward.sign();
    let magnitude: Vec<f64> = (0..n)
        .map(|k| {
            (sphere_radius_mm.powi(2) - circle_radius_mm[k].powi(2))
                .max(0.0)
                .sqrt()
        })
        .collect();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| travel_mm[a].total_cmp(&travel_mm[b]));
    let Some(&peak) = order.iter().reduce(|best, k| {
        if circle_radius_mm[*k] > circle_radius_mm[*best] {
            k
        } else {
            best
        }
    }) else {
        return Vec::new();
    };
    let d_peak = travel_mm[peak];
    let tol = 1e-9 * (1.0 + d_peak.abs());
    let mean_radius_at = |d: f64| -> f64 {
        let (sum, count) = (0..n)
            .filter(|&k| (travel_mm[k] - d).abs() <= tol)
            .fold((0.0, 0usize), |(s, c), k| (s + circle_radius_mm[k], c + 1));
        sum / count.max(1) as f64
    };
    let left = (0..n)
        .filter(|&k| travel_mm[k] < d_peak - tol)
        .map(|k| travel_mm[k])
        .reduce(f64::max);
    let right = (0..n)
        .filter(|&k| travel_mm[k] > d_peak + tol)
        .map(|k| travel_mm[k])
        .reduce(f64::min);
    // At an end of travel all other stops lie on one side of the centre, so their |h| is
    // linear in travel; extrapolated to the peak it stays ≥ 0 if the peak is on their side
    // too, and goes negative if the line crossed zero (the centre) before the peak.
    let end_sign = |same_side: f64, crossed: f64| -> f64 {
        let others: Vec<usize> = (0..n)
            .filter(|&k| (travel_mm[k] - d_peak).abs() > tol)
            .collect();
        let m = others.len() as f64;
        let mean_d = others.iter().map(|&k| travel_mm[k]).sum::<f64>() / m.max(1.0);
        let mean_h = others.iter().map(|&k| magnitude[k]).sum::<f64>() / m.max(1.0);
        let sdd: f64 = others
            .iter()
            .map(|&k| (travel_mm[k] - mean_d).powi(2))
            .sum();
        let sdh: f64 = others
            .iter()
            .map(|&k| (travel_mm[k] - mean_d) * (magnitude[k] - mean_h))
            .sum();
        if others.len() < 2 || sdd <= tol * tol {
            return same_side;
        }
        let predicted = mean_h + sdh / sdd * (d_peak - mean_d);
        if predicted >= 0.0 { same_side } else { crossed }
    };
    let peak_sign = match (left, right) {
        (None, _) => end_sign(-s, s),
        (Some(_), None) => end_sign(s, -s),
        (Some(l), Some(r)) => {
            let (rl, rr) = (mean_radius_at(l), mean_radius_at(r));
            if rl > rr {
                -s
            } else if rl < rr {
                s
            } else {
                0.0
            }
        }
    };
    (0..n)
        .map(|k| {
            let sign = if travel_mm[k] < d_peak - tol {
                s
            } else if travel_mm[k] > d_peak + tol {
                -s
            } else {
                peak_sign
            };
            sign * magnitude[k]
        })
        .collect()
}

/// Which stops eq. 7 excludes, by `exclude` and the `heights` |h_k|. Ties in |h| (several
/// circles clamped to h = 0) rank the larger circle nearer, then the smaller travel, so the
/// choice never depends on input order.
fn excluded_set(exclude: Exclude, heights: &[f64], radii: &[f64], travel: &[f64]) -> Vec<bool> {
    let n = heights.len();
    let mut by_abs: Vec<usize> = (0..n).collect();
    by_abs.sort_by(|&a, &b| {
        heights[a]
            .abs()
            .total_cmp(&heights[b].abs())
            .then(radii[b].total_cmp(&radii[a]))
            .then(travel[a].total_cmp(&travel[b]))
    });
    let count = match exclude {
        Exclude::PaperFraction => {
            (PAPER_EXCLUDED.0 as f64 * n as f64 / PAPER_EXCLUDED.1 as f64).round() as usize
        }
        Exclude::NearestCount(c) => c,
        Exclude::AbsHBelowMm(x) => heights.iter().filter(|h| h.abs() < x).count(),
    };
    let mut out = vec![false; n];
    for &k in by_abs.iter().take(count.min(n)) {
        out[k] = true;
    }
    out
}

/// One stop with its circle.
struct CircleStop<'a> {
    stop: &'a StopPoints,
    center: (f64, f64),
    radius_mm: f64,
    h_mm: f64,
}

/// The paper's method without an observer. See [`solve_with_observer`].
///
/// # Errors
/// Invalid input (see [`SolveError`]): also when no usable stop is at travel 0, or fewer than
/// two stops away from it remain for eq. 7.
pub fn solve(stops: &[StopPoints], opts: &PaperOptions) -> Result<Solution, SolveError> {
    solve_with_observer(stops, opts, &mut |_| {})
}

/// The paper's method; `observer` sees E_m and v_m for m = 0 (the initial estimate) and every
/// iteration.
///
/// # Errors
/// As [`solve`].
pub fn solve_with_observer(
    stops: &[StopPoints],
    opts: &PaperOptions,
    observer: &mut dyn FnMut(&IterationRecord),
) -> Result<Solution, SolveError> {
    let r_b = opts.radius_mm;
    if !(r_b.is_finite() && r_b > 0.0) {
        return Err(SolveError::MissingRadius { radius_mm: r_b });
    }
    if opts.tolerance.is_nan() || opts.tolerance < 0.0 {
        return Err(SolveError::InvalidOption(format!(
            "tolerance e must be ≥ 0, got {}",
            opts.tolerance
        )));
    }
    if let Exclude::AbsHBelowMm(x) = opts.exclude
        && x.is_nan()
    {
        return Err(SolveError::InvalidOption(
            "exclusion threshold is NaN".into(),
        ));
    }
    let usable = usable_stops(stops)?;
    let mut warnings = usable.warnings;

    // Eq. 3: circles.
    let mut circles: Vec<CircleStop<'_>> = Vec::with_capacity(usable.stops.len());
    for s in &usable.stops {
        match fit_circle(&s.points_mm) {
            Ok(fit) => circles.push(CircleStop {
                stop: s,
                center: (fit.circle.center_mm.x, fit.circle.center_mm.y),
                radius_mm: fit.circle.radius_mm,
                h_mm: 0.0,
            }),
            Err(e) => warnings.push(SolveWarning::StopSkipped {
                stop_index: s.stop_index,
                reason: format!("no circle: {e}"),
            }),
        }
    }
    let used: Vec<&StopPoints> = circles.iter().map(|c| c.stop).collect();
    check_stop_set(&used, stops.len())?;
    let tol_d = |d: f64| d.abs() <= 1e-9;
    let Some(reference) = circles.iter().position(|c| tol_d(c.stop.travel_mm)) else {
        return Err(SolveError::NoReferenceStop {
            stops: circles.len(),
        });
    };

    // Eq. 4: signed heights.
    let travel: Vec<f64> = circles.iter().map(|c| c.stop.travel_mm).collect();
    let radii: Vec<f64> = circles.iter().map(|c| c.radius_mm).collect();
    let heights = signed_heights(&travel, &radii, r_b, opts.rail_toward);
    for (c, h) in circles.iter_mut().zip(&heights) {
        c.h_mm = *h;
    }
    let centre_in_frame = |c: &CircleStop<'_>| Vector3::new(c.center.0, c.center.1, c.h_mm);

    // Eq. 6/7 with the near-centre exclusion, keeping at least two stops.
    let excluded = excluded_set(opts.exclude, &heights, &radii, &travel);
    let candidate = |k: usize| k != reference && !tol_d(circles[k].stop.travel_mm);
    let mut chosen: Vec<usize> = (0..circles.len())
        .filter(|&k| candidate(k) && !excluded[k])
        .collect();
    if chosen.len() < 2 {
        let mut back: Vec<usize> = (0..circles.len())
            .filter(|&k| candidate(k) && excluded[k])
            .collect();
        back.sort_by(|&a, &b| heights[b].abs().total_cmp(&heights[a].abs()));
        for k in back {
            if chosen.len() >= 2 {
                break;
            }
            chosen.push(k);
        }
        warnings.push(SolveWarning::Other(format!(
            "the near-centre exclusion left fewer than 2 stops for eq. 7; using {}",
            chosen.len()
        )));
    }
    if chosen.len() < 2 {
        return Err(SolveError::Degenerate(format!(
            "eq. 7 needs at least 2 stops away from stop 0's rail position, found {}",
            chosen.len()
        )));
    }
    let o_ref = centre_in_frame(&circles[reference]);
    let mut sum = Vector3::zeros();
    for &k in &chosen {
        let w = (o_ref - centre_in_frame(&circles[k])) / circles[k].stop.travel_mm;
        let norm = w.norm();
        if norm > 0.0 && norm.is_finite() {
            sum += w / norm;
        }
    }
    let mut v = normalized(sum, "eq. 7 (the v_k cancel out)")?;
    let mut center = Point3::from(o_ref);

    // Eq. 11 runs over stops k = 1..K: all but the reference.
    let error_stops: Vec<&StopPoints> = (0..circles.len())
        .filter(|&k| k != reference)
        .map(|k| circles[k].stop)
        .collect();
    let moving: Vec<&StopPoints> = circles
        .iter()
        .filter(|c| !tol_d(c.stop.travel_mm))
        .map(|c| c.stop)
        .collect();
    let model_of = |v: Vector3<f64>, c: Point3<f64>| RailSphere {
        center_mm: c,
        direction: v,
        radius_mm: r_b,
    };
    let mut iterations = Vec::with_capacity(opts.max_iterations + 1);
    let first = super::solution::record(0, &error_stops, &model_of(v, center));
    observer(&first);
    iterations.push(first);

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
        // Step 3 (eq. 8, 9): centre by Gauss-Newton with v_m fixed.
        center = fit_centre(&used, &v, center, r_b)?;
        // Step 4 (eq. 10): v by linear least squares with the centre fixed.
        let v_next = solve_eq10(&moving, &center, r_b)?;
        let change = (v_next - v).norm();
        v = v_next;
        let rec = super::solution::record(m, &error_stops, &model_of(v, center));
        observer(&rec);
        iterations.push(rec);
        if change < opts.tolerance {
            termination = Termination::Converged {
                criterion: Convergence::StepSize,
            };
            break;
        }
    }

    let mut solution = assemble(Assembly {
        method: Method::Paper,
        stops: &used,
        model: model_of(v, center),
        rail_toward: opts.rail_toward,
        free_radius: false,
        noise: opts.noise.as_ref(),
        residual_model: ResidualModel::AlongBeam,
        loss: Loss::None,
        iterations,
        termination,
        warnings,
    })?;
    for (stat, c) in solution.stops.iter_mut().zip(&circles) {
        stat.fitted_circle_radius_mm = Some(c.radius_mm);
    }
    Ok(solution)
}

fn normalized(v: Vector3<f64>, what: &str) -> Result<Vector3<f64>, SolveError> {
    let n = v.norm();
    if n > 0.0 && n.is_finite() {
        Ok(v / n)
    } else {
        Err(SolveError::Degenerate(format!(
            "zero or non-finite direction from {what}"
        )))
    }
}

/// Eq. 9: Gauss-Newton for the centre of the sphere of known radius through the points
/// mapped to frame 0 with `v` (eq. 8), from `start`.
fn fit_centre(
    stops: &[&StopPoints],
    v: &Vector3<f64>,
    start: Point3<f64>,
    radius_mm: f64,
) -> Result<Point3<f64>, SolveError> {
    let cost = |c: &Point3<f64>| -> f64 {
        let mut total = 0.0;
        for s in stops {
            for p in &s.points_mm {
                let q = Point3::new(p.x, p.y, 0.0) + v * s.travel_mm;
                total += ((q - c).norm() - radius_mm).powi(2);
            }
        }
        total
    };
    let mut c = start;
    let mut current = cost(&c);
    for _ in 0..100 {
        let mut jtj = Matrix3::<f64>::zeros();
        let mut jte = Vector3::<f64>::zeros();
        for s in stops {
            for p in &s.points_mm {
                let q = Point3::new(p.x, p.y, 0.0) + v * s.travel_mm - c;
                let dist = q.norm();
                if dist <= 0.0 {
                    continue;
                }
                let g = -q / dist;
                jtj += g * g.transpose();
                jte += g * (dist - radius_mm);
            }
        }
        let step = jtj.cholesky().map(|ch| ch.solve(&(-jte))).ok_or_else(|| {
            SolveError::Degenerate(
                "eq. 9: singular Gauss-Newton normal equations for the sphere centre".into(),
            )
        })?;
        let mut t = 1.0;
        let mut accepted = false;
        for _ in 0..30 {
            let trial = c + step * t;
            let trial_cost = cost(&trial);
            if trial_cost.is_finite() && trial_cost <= current {
                c = trial;
                current = trial_cost;
                accepted = true;
                break;
            }
            t *= 0.5;
        }
        let small = step.norm() * t <= 1e-13 * (1.0 + c.coords.norm());
        if !accepted || small {
            break;
        }
    }
    if c.iter().all(|x| x.is_finite()) {
        Ok(c)
    } else {
        Err(SolveError::NonFiniteResult(format!("eq. 9 centre {c:?}")))
    }
}

/// Eq. 10: with the centre fixed, 2 d_k (x − x_B, y − y_B, −z_B)·v = r_B² − (x − x_B)² −
/// (y − y_B)² − z_B² − d_k² over every point of `stops` (d_k ≠ 0), least squares, normalised.
fn solve_eq10(
    stops: &[&StopPoints],
    center: &Point3<f64>,
    radius_mm: f64,
) -> Result<Vector3<f64>, SolveError> {
    let mut ata = Matrix3::<f64>::zeros();
    let mut atb = Vector3::<f64>::zeros();
    for s in stops {
        let d = s.travel_mm;
        for p in &s.points_mm {
            let (dx, dy) = (p.x - center.x, p.y - center.y);
            let row = Vector3::new(dx, dy, -center.z) * (2.0 * d);
            let rhs = radius_mm * radius_mm - dx * dx - dy * dy - center.z * center.z - d * d;
            ata += row * row.transpose();
            atb += row * rhs;
        }
    }
    let v = ata.cholesky().map(|ch| ch.solve(&atb)).ok_or_else(|| {
        SolveError::Degenerate("eq. 10: singular least-squares system for v".into())
    })?;
    normalized(v, "eq. 10")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::synth::{Scene, angle_between};
    use rand::SeedableRng;
    use rand_chacha::ChaCha20Rng;

    const R: f64 = 100.0;

    /// Circle radii of planes at heights `h` on a sphere of radius R.
    fn radii(h: &[f64]) -> Vec<f64> {
        h.iter().map(|h| (R * R - h * h).sqrt()).collect()
    }

    fn assert_heights(got: &[f64], want: &[f64]) {
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-9, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn heights_with_the_largest_circle_in_the_middle() {
        // v_z > 0: h = c_z − d v_z falls as travel rises; the centre lies between stops 2 and 3,
        // closer to 2 (the largest circle), so stop 2 is before the centre: +.
        let travel = [0.0, 10.0, 20.0, 30.0, 40.0];
        let h = [24.0, 14.0, 4.0, -6.0, -16.0];
        let got = signed_heights(&travel, &radii(&h), R, RailToward::PlusZ);
        assert_heights(&got, &h);
        // The largest circle past the centre: its smaller-travel neighbour is the larger one.
        let h = [26.0, 16.0, 6.0, -4.0, -14.0];
        let got = signed_heights(&travel, &radii(&h), R, RailToward::PlusZ);
        assert_heights(&got, &h);
        // −z flips every sign.
        let mirrored: Vec<f64> = h.iter().map(|x| -x).collect();
        let got = signed_heights(&travel, &radii(&mirrored), R, RailToward::MinusZ);
        assert_heights(&got, &mirrored);
    }

    #[test]
    fn heights_follow_rail_order_not_input_order() {
        let travel = [20.0, -10.0, 0.0, 10.0, 30.0];
        let h = [-6.0, 24.0, 14.0, 4.0, -16.0];
        let got = signed_heights(&travel, &radii(&h), R, RailToward::PlusZ);
        assert_heights(&got, &h);
    }

    #[test]
    fn heights_with_the_largest_circle_at_either_end() {
        let travel = [0.0, 10.0, 20.0, 30.0];
        // The centre is at or before the first stop: all negative (v_z > 0).
        let h = [-2.0, -12.0, -22.0, -32.0];
        assert_heights(
            &signed_heights(&travel, &radii(&h), R, RailToward::PlusZ),
            &h,
        );
        // The centre is at or past the last stop: all positive.
        let h = [32.0, 22.0, 12.0, 2.0];
        assert_heights(
            &signed_heights(&travel, &radii(&h), R, RailToward::PlusZ),
            &h,
        );
        // The centre between the last two stops, nearer the last: the others' |h| trend
        // (26, 16, 6) crosses zero before travel 30, so the last stop is on the other side.
        let h = [26.0, 16.0, 6.0, -4.0];
        assert_heights(
            &signed_heights(&travel, &radii(&h), R, RailToward::PlusZ),
            &h,
        );
        // The same at the first stop, with −z (h rises with travel).
        let h = [-4.0, 6.0, 16.0, 26.0];
        assert_heights(
            &signed_heights(&travel, &radii(&h), R, RailToward::MinusZ),
            &h,
        );
        // Only one other rail position: all on one side (the centre before the first stop).
        let got = signed_heights(&[0.0, 10.0], &radii(&[3.0, 13.0]), R, RailToward::PlusZ);
        assert_heights(&got, &[-3.0, -13.0]);
    }

    #[test]
    fn heights_with_ties() {
        let travel = [0.0, 10.0, 20.0, 30.0];
        // Two equal largest circles: the centre is midway; the first in rail order is before it.
        let h = [15.0, 5.0, -5.0, -15.0];
        assert_heights(
            &signed_heights(&travel, &radii(&h), R, RailToward::PlusZ),
            &h,
        );
        // Equal neighbours: the largest circle is at the centre, h = 0.
        let travel = [0.0, 10.0, 20.0];
        let h = [10.0, 0.0, -10.0];
        assert_heights(
            &signed_heights(&travel, &radii(&h), R, RailToward::PlusZ),
            &h,
        );
        // A circle larger than the sphere (noise) gives h = 0.
        let got = signed_heights(
            &[0.0, 10.0, 20.0],
            &[90.0, 100.5, 90.0],
            R,
            RailToward::PlusZ,
        );
        assert_eq!(got[1], 0.0);
    }

    #[test]
    fn exclusion_counts() {
        let h: Vec<f64> = (0..35).map(|k| 85.0 - 5.0 * k as f64).collect();
        let zeros = vec![0.0; h.len()];
        let ex = excluded_set(Exclude::PaperFraction, &h, &zeros, &zeros);
        assert_eq!(ex.iter().filter(|x| **x).count(), 18);
        // The 18 with the smallest |h|.
        assert!(ex[17] && !ex[0] && !ex[34]);
        let ex = excluded_set(Exclude::AbsHBelowMm(12.0), &h, &zeros, &zeros);
        assert_eq!(ex.iter().filter(|x| **x).count(), 5);
        let ex = excluded_set(Exclude::NearestCount(40), &h, &zeros, &zeros);
        assert!(ex.iter().all(|x| *x));
    }

    #[test]
    fn noise_free_paper_method_is_exact() {
        let mut rng = ChaCha20Rng::seed_from_u64(8);
        let mut scene = Scene::paper_like();
        scene.noise = None;
        let stops = scene.scan(&mut rng);
        let sol = solve(&stops, &PaperOptions::with_radius(114.0)).expect("paper");
        let angle = angle_between(&sol.direction, &scene.direction);
        // Exact on noise-free data with the right h signs: rounding only.
        assert!(angle < 1e-9, "{angle} < 1e-9?");
        assert!(sol.iterations.len() >= 2);
        assert!(
            sol.stops
                .iter()
                .all(|s| s.fitted_circle_radius_mm.is_some())
        );
        assert_eq!(sol.method, Method::Paper);
    }

    #[test]
    fn missing_reference_stop_and_radius_are_errors() {
        let mut rng = ChaCha20Rng::seed_from_u64(9);
        let mut stops = Scene::paper_like().scan(&mut rng);
        assert!(matches!(
            solve(&stops, &PaperOptions::default()),
            Err(SolveError::MissingRadius { .. })
        ));
        stops.remove(0);
        assert!(matches!(
            solve(&stops, &PaperOptions::with_radius(114.0)),
            Err(SolveError::NoReferenceStop { .. })
        ));
    }
}
