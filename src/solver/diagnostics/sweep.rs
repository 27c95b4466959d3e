//! Diagnostics of a continuous sweep: the checks that hold when every return has its own
//! rail position.
//!
//! A sweep's revolution is a sliver of the ball spread along the rail, not a circle at one
//! position, so the checks built on each stop's own circle (rail straightness, range bias
//! per stop) do not apply, the stop-and-go extended models (rail scale, range bias) have
//! no continuous counterpart yet (they say so),
//! and leave-one-out over hundreds of slivers says what the split halves say at a
//! hundredth of the cost. What runs, each half re-solved by the continuous model with τ
//! held at the full solve's value (a half need not determine τ by itself):
//! - **split half, odd/even**: alternate revolutions in time order; the same geometry, so
//!   it tests the noise level and the reported σ;
//! - **split half, lower/upper**: revolutions below and above the median travel (at their
//!   mean time, with τ): a bent rail, a moved ball, a wrong radius;
//! - **time offset by speed** ([`OffsetBySpeed`]): τ estimated alone on the revolutions at
//!   the slowest and at the fastest sweep speed (each set swept both ways, so each
//!   determines τ). A latency is the same at every speed; backlash b, at one speed u, is
//!   indistinguishable from a latency b/(2u): a return is misplaced by ẋ·(τ_true − τ), the
//!   back passes by b more, and τ' = τ_true + b/(2u) with the origin moved by b/2 fits both
//!   directions exactly. Two speeds tell them apart: b = 2(τ₁ − τ₂)/(1/u₁ − 1/u₂). A sweep
//!   at one speed gets this check marked not applicable, saying so;
//! - **sphere radius**: the continuous solve with the radius free against the stated one.

use super::{
    DiagnosticError, DiagnosticOptions, Diagnostics, OffsetBySpeed, Split, SplitHalf, Verdict,
    compare_halves, radius_verdict, stated_radius, stats,
};
use crate::i18n::tr;
use crate::solver::continuous::{
    ContinuousData, ContinuousOptions, ContinuousSolution, OffsetChoice, TimedStopPoints,
    solve_continuous,
};
use crate::solver::joint::JointOptions;
use crate::solver::solution::MIN_POINTS_PER_STOP;

/// Slower than this, mm/s, a revolution counts as standing still (neither forward nor back).
const STILL_MM_S: f64 = 1.0;
/// Fewest revolutions a half needs.
const MIN_HALF_REVOLUTIONS: usize = 3;

/// Runs the checks of a sweep (module docs); `progress(name, done, total)` as
/// [`super::run_all_with_progress`].
pub fn run_sweep(
    data: &ContinuousData,
    full: &ContinuousSolution,
    opts: &DiagnosticOptions,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Diagnostics {
    const TOTAL: usize = 4;
    let tau = full.time_offset.offset_s;
    let revs = revolutions(data, tau);
    progress(tr!("split half (odd/even)"), 0, TOTAL);
    let split_odd_even = split(data, &revs, full, opts, Split::OddEven);
    progress(tr!("split half (lower/upper)"), 1, TOTAL);
    let split_lower_upper = split(data, &revs, full, opts, Split::LowerUpper);
    progress(tr!("time offset by speed"), 2, TOTAL);
    let offset_by_speed = Some(offset_by_speed(data, &revs, opts));
    progress(tr!("sphere radius"), 3, TOTAL);
    let radius = radius(data, full, opts);
    progress(tr!("done"), TOTAL, TOTAL);
    Diagnostics {
        leave_one_out: Err(DiagnosticError::NotApplicable(
            tr!("a sweep has hundreds of revolutions, each a sliver of the ball: the split halves test the same stability").into(),
        )),
        split_odd_even,
        split_lower_upper,
        offset_by_speed,
        rail_scale: Err(not_here(tr!("its extended fit assumes"))),
        straightness: Err(not_here(tr!("it fits each stop's own circle, which needs"))),
        range_bias: Err(not_here(tr!("its extended fit and per-stop circles assume"))),
        radius,
    }
}

/// Why a check built on the stop-and-go model does not run on a sweep: `what` it assumes.
fn not_here(what: &str) -> DiagnosticError {
    DiagnosticError::NotApplicable(tr!(
        "{what} one rail position per stop (a revolution of a sweep is spread along the rail): run it on a stop-and-go capture of the rig"
    ))
}

/// A revolution's place on the rail: its index in `data.stops`, mean time, travel and
/// speed there (with the offset).
struct Revolution {
    index: usize,
    mean_t_s: f64,
    travel_mm: f64,
    speed_mm_s: f64,
}

fn revolutions(data: &ContinuousData, tau_s: f64) -> Vec<Revolution> {
    let mut out: Vec<Revolution> = data
        .stops
        .iter()
        .enumerate()
        .filter(|(_, s)| s.points_mm.len() >= MIN_POINTS_PER_STOP && !s.t_s.is_empty())
        .filter_map(|(index, s)| {
            let mean_t_s = s.t_s.iter().sum::<f64>() / s.t_s.len() as f64;
            let x = data.track.sample(mean_t_s + tau_s)?;
            Some(Revolution {
                index,
                mean_t_s,
                travel_mm: x.rail_mm - data.rail0_mm,
                speed_mm_s: x.speed_mm_s,
            })
        })
        .collect();
    out.sort_by(|a, b| a.mean_t_s.total_cmp(&b.mean_t_s));
    out
}

/// The two halves of `split` (each a list of indices into `data.stops`).
fn halves(revs: &[Revolution], split: Split) -> [Vec<usize>; 2] {
    let mut a = Vec::new();
    let mut b = Vec::new();
    match split {
        Split::OddEven => {
            for (k, r) in revs.iter().enumerate() {
                if k.is_multiple_of(2) { &mut a } else { &mut b }.push(r.index);
            }
        }
        Split::LowerUpper => {
            let mut by_travel: Vec<&Revolution> = revs.iter().collect();
            by_travel.sort_by(|x, y| x.travel_mm.total_cmp(&y.travel_mm));
            let n = by_travel.len();
            for (k, r) in by_travel.iter().enumerate() {
                if k < n / 2 { &mut a } else { &mut b }.push(r.index);
            }
        }
    }
    [a, b]
}

/// Cruise speeds closer than this ratio count as one sweep speed.
const SAME_SPEED_RATIO: f64 = 1.25;
/// Revolutions whose speeds (sorted) are within this ratio of the next belong to one
/// cruise speed (the track's speed jitters by a few percent with the report stamps).
const LINK_RATIO: f64 = 1.05;

/// The time offset at the slowest and the fastest speed (module docs).
fn offset_by_speed(
    data: &ContinuousData,
    revs: &[Revolution],
    opts: &DiagnosticOptions,
) -> Result<OffsetBySpeed, DiagnosticError> {
    let mut moving: Vec<&Revolution> = revs
        .iter()
        .filter(|r| r.speed_mm_s.abs() > STILL_MM_S)
        .collect();
    moving.sort_by(|a, b| a.speed_mm_s.abs().total_cmp(&b.speed_mm_s.abs()));
    // Cruise speeds: chains of revolutions whose speeds are within LINK_RATIO of the next,
    // holding at least a tenth of the moving ones (the ramps hold few).
    let mut clusters: Vec<Vec<&Revolution>> = Vec::new();
    for r in &moving {
        match clusters.last_mut() {
            Some(c)
                if c.last()
                    .is_some_and(|l| r.speed_mm_s.abs() <= LINK_RATIO * l.speed_mm_s.abs()) =>
            {
                c.push(r);
            }
            _ => clusters.push(vec![r]),
        }
    }
    let min_size = (moving.len() / 10).max(MIN_HALF_REVOLUTIONS);
    clusters.retain(|c| c.len() >= min_size);
    let median = |c: &[&Revolution]| c.get(c.len() / 2).map_or(0.0, |r| r.speed_mm_s.abs());
    let (Some(slow), Some(fast)) = (clusters.first(), clusters.last()) else {
        return Err(DiagnosticError::NotEnoughData(
            tr!("too few revolutions recorded at a steady speed").into(),
        ));
    };
    let (u_slow, u_fast) = (median(slow), median(fast));
    if clusters.len() < 2 || u_fast < SAME_SPEED_RATIO * u_slow {
        return Err(DiagnosticError::NotApplicable(tr!(
            "the sweep runs at one speed ({u_fast:.0} mm/s), at which backlash and latency look alike: sweep at two feeds (e.g. --sweep-feed F,2F) to tell them apart"
        )));
    }
    let indices = |c: &[&Revolution]| -> Vec<usize> { c.iter().map(|r| r.index).collect() };
    let (a, b) = (indices(slow), indices(fast));
    let offset = |idx: &[usize]| -> Result<(f64, f64), DiagnosticError> {
        let sol = solve_subset(data, idx, OffsetChoice::Estimate, &opts.joint, opts)?;
        match (sol.time_offset.estimated, sol.time_offset.uncertainty_s) {
            (true, Some(sigma)) => Ok((sol.time_offset.offset_s, sigma)),
            _ => Err(DiagnosticError::NotEnoughData(
                tr!("the revolutions at one speed do not determine the offset (sweep each feed there and back)").into(),
            )),
        }
    };
    let ((t1, s1), (t2, s2)) = (offset(&a)?, offset(&b)?);
    let k = 2.0 / (1.0 / u_slow - 1.0 / u_fast);
    let backlash_mm = k * (t1 - t2);
    let backlash_sigma_mm = k * s1.hypot(s2);
    let sigmas = stats::z_score(t1 - t2, s1.hypot(s2));
    let verdict = opts.verdict(sigmas, backlash_mm.abs() >= opts.tolerances.backlash_mm);
    let reason = match verdict {
        Verdict::Ok => tr!(
            "The offset is the same at {u_slow:.0} and {u_fast:.0} mm/s ({:.1} ± {:.1} and {:.1} ± {:.1} ms): one latency, no sign of backlash.",
            1e3 * t1,
            1e3 * s1,
            1e3 * t2,
            1e3 * s2
        ),
        _ => tr!(
            "The offset differs between {u_slow:.0} and {u_fast:.0} mm/s ({:.1} ± {:.1} against {:.1} ± {:.1} ms, {sigmas:.1}σ): a latency does not depend on the speed, backlash does; it explains it as {backlash_mm:+.2} ± {backlash_sigma_mm:.2} mm (positions read long moving back). Assembled clouds are right only at the speed calibrated; a stop-and-go capture approaching every stop from one side avoids it.",
            1e3 * t1,
            1e3 * s1,
            1e3 * t2,
            1e3 * s2
        ),
    };
    Ok(OffsetBySpeed {
        speeds_mm_s: [u_slow, u_fast],
        offsets_s: [t1, t2],
        offset_sigmas_s: [s1, s2],
        revolutions: [a.len(), b.len()],
        backlash_mm,
        backlash_sigma_mm,
        sigmas,
        verdict,
        reason,
    })
}

fn split(
    data: &ContinuousData,
    revs: &[Revolution],
    full: &ContinuousSolution,
    opts: &DiagnosticOptions,
    split: Split,
) -> Result<SplitHalf, DiagnosticError> {
    let [a, b] = halves(revs, split);
    if a.len() < MIN_HALF_REVOLUTIONS || b.len() < MIN_HALF_REVOLUTIONS {
        return Err(DiagnosticError::NotEnoughData(tr!(
            "{} and {} revolutions in the two halves ({}); each needs at least {MIN_HALF_REVOLUTIONS}",
            a.len(),
            b.len(),
            split.as_str()
        )));
    }
    let held = OffsetChoice::Fixed(full.time_offset.offset_s);
    let sa = solve_subset(data, &a, held, &opts.joint, opts)?.solution;
    let sb = solve_subset(data, &b, held, &opts.joint, opts)?.solution;
    let stop_indices = |idx: &[usize]| -> Vec<usize> {
        idx.iter()
            .filter_map(|&i| data.stops.get(i).map(|s| s.stop_index))
            .collect()
    };
    Ok(compare_halves(
        split,
        (stop_indices(&a), &sa),
        (stop_indices(&b), &sb),
        &full.solution,
        opts,
    ))
}

/// The continuous solve of the revolutions `indices` (τ per `offset`).
fn solve_subset(
    data: &ContinuousData,
    indices: &[usize],
    offset: OffsetChoice,
    joint: &JointOptions,
    opts: &DiagnosticOptions,
) -> Result<ContinuousSolution, DiagnosticError> {
    if opts.cancelled() {
        return Err(DiagnosticError::Cancelled);
    }
    let stops: Vec<TimedStopPoints> = indices
        .iter()
        .filter_map(|&i| data.stops.get(i).cloned())
        .collect();
    let subset = ContinuousData {
        stops,
        track: data.track.clone(),
        rail0_mm: data.rail0_mm,
    };
    let co = ContinuousOptions {
        joint: joint.clone(),
        offset,
    };
    Ok(solve_continuous(&subset, &co, &mut |_| {})?)
}

fn radius(
    data: &ContinuousData,
    full: &ContinuousSolution,
    opts: &DiagnosticOptions,
) -> Result<super::RadiusCheck, DiagnosticError> {
    let stated = stated_radius(&full.solution, opts);
    let free = if full.solution.radius_estimated {
        full.solution.clone()
    } else {
        let joint = JointOptions {
            free_radius: true,
            ..opts.joint.clone()
        };
        let all: Vec<usize> = (0..data.stops.len()).collect();
        let held = OffsetChoice::Fixed(full.time_offset.offset_s);
        solve_subset(data, &all, held, &joint, opts)?.solution
    };
    Ok(radius_verdict(&free, stated, opts))
}
