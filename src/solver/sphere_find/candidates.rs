//! Circle candidates from segments, and the robust consistency search across stops.
//!
//! A candidate is a segment whose circle fit could be a slice of the ball seen from
//! outside: radius at most r_B (plus a tolerance), a small RMS against the range noise,
//! the centre beyond the arc (convex toward the lidar), a chord of at most 2 r_B.
//!
//! Consistency: a sphere of centre c (frame of stop 0) seen from stop k (travel d_k) cuts
//! the lidar plane in a circle of centre m_k = (c − d_k v)_xy and radius ρ_k with
//! ρ_k² + h_k² = r_B², h_k = c_z − d_k v_z. Hypotheses (c, v) come from pairs of candidates
//! at different rail positions (the centre track through both, v_z from |v| = 1, c_z from
//! the known-radius profile) and are scored MSAC-style by how many stops have a
//! candidate consistent with them; the best is re-estimated on its inliers (LO-RANSAC).
//! A pole of another radius has constant slice radii and fails the known-radius profile.

use std::collections::HashMap;

use nalgebra::{Point2, Point3, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

use crate::solver::circle::{Circle, fit_taubin};

use super::prepared::PreparedScan;
use super::segment::Segment;

/// Limits a segment's circle must meet to be a candidate.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CandidateLimits {
    /// Fewest returns in a segment.
    pub min_points: usize,
    /// Largest accepted circle radius, mm.
    pub max_radius_mm: f64,
    /// Largest accepted RMS of the geometric residuals, mm.
    pub max_rms_mm: f64,
}

/// A segment whose circle could be a slice of the ball.
#[derive(Debug, Clone)]
pub(crate) struct Candidate {
    /// Position of the stop in the session.
    pub stop: usize,
    /// d_k of the stop, mm.
    pub travel_mm: f64,
    /// The returns in the lidar plane.
    pub points: Vec<Point2<f64>>,
    /// The fitted circle.
    pub circle: Circle,
}

/// Why a segment was not a candidate (for the "what was seen" part of errors).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct CandidateStats {
    /// Segments examined (with enough returns).
    pub segments: usize,
    /// Rejected: chord longer than 2 r_B.
    pub too_wide: usize,
    /// Rejected: radius too large (walls, floor, big objects).
    pub too_large: usize,
    /// Rejected: concave toward the lidar, or lidar inside the circle.
    pub concave: usize,
    /// Rejected: residuals too large for a circle (corners, clutter).
    pub rough: usize,
    /// The smallest radius among the circles rejected only for their size.
    pub smallest_rejected_radius_mm: Option<f64>,
}

/// Tests one segment; returns its (possibly trimmed) candidate.
pub(crate) fn candidate_from_segment(
    scan: &PreparedScan<'_>,
    seg: &Segment,
    stop: usize,
    travel_mm: f64,
    limits: &CandidateLimits,
    stats: &mut CandidateStats,
) -> Option<Candidate> {
    let n = scan.len();
    if seg.len < limits.min_points.max(3) || seg.len > n {
        return None;
    }
    stats.segments += 1;
    // Most segments (walls, floor) are wider than the ball: their ends tell, without
    // computing the trigonometry of the blocks they lie in.
    let first = scan.point_uncached(seg.start);
    let last = scan.point_uncached((seg.start + seg.len - 1) % n);
    if (last - first).norm() > 2.0 * limits.max_radius_mm {
        stats.too_wide += 1;
        return None;
    }
    let mut points: Vec<Point2<f64>> = Vec::with_capacity(seg.len);
    for range in seg.ranges(n) {
        scan.for_each_trig(range, |pos, c, s| {
            let r = scan.range_mm(pos);
            points.push(Point2::new(r * c, r * s));
        });
    }
    let Ok(taubin) = fit_taubin(&points) else {
        stats.too_large += 1;
        return None;
    };
    // Screen on the cheap algebraic fit before refining.
    if taubin.radius_mm.is_nan() || taubin.radius_mm > 1.5 * limits.max_radius_mm {
        stats.too_large += 1;
        note_radius(stats, taubin.radius_mm);
        return None;
    }
    // Taubin's fit is nearly unbiased on these arcs and plenty for screening and for the
    // consistency step; the geometric refinement is kept for the reported circles.
    let mut circle = taubin;
    let mut rms = rms_of(&points, &circle);
    if rms > limits.max_rms_mm && points.len() > limits.min_points {
        // One trimming pass: a mixed pixel or a stray return at an end of the segment
        // must not hide a good arc.
        let cut = 2.5 * limits.max_rms_mm;
        let keep: Vec<usize> = (0..points.len())
            .filter(|&j| circle.residual_mm(&points[j]).abs() <= cut)
            .collect();
        if keep.len() >= limits.min_points && keep.len() * 10 >= points.len() * 7 {
            points = keep.iter().map(|&j| points[j]).collect();
            if let Ok(t) = fit_taubin(&points) {
                circle = t;
                rms = rms_of(&points, &circle);
            }
        }
    }
    if !(circle.radius_mm <= limits.max_radius_mm && circle.radius_mm > 0.0) {
        stats.too_large += 1;
        note_radius(stats, circle.radius_mm);
        return None;
    }
    if !convex_toward_lidar(&points, &circle) {
        stats.concave += 1;
        return None;
    }
    if rms.is_nan() || rms > limits.max_rms_mm {
        stats.rough += 1;
        return None;
    }
    Some(Candidate {
        stop,
        travel_mm,
        points,
        circle,
    })
}

fn note_radius(stats: &mut CandidateStats, r: f64) {
    if r.is_finite() {
        stats.smallest_rejected_radius_mm =
            Some(stats.smallest_rejected_radius_mm.map_or(r, |s| s.min(r)));
    }
}

fn rms_of(points: &[Point2<f64>], c: &Circle) -> f64 {
    let n = points.len().max(1) as f64;
    (points.iter().map(|p| c.residual_mm(p).powi(2)).sum::<f64>() / n).sqrt()
}

/// The lidar (origin) is outside the circle and the arc faces it: the mean cosine between
/// the outward normals and the directions to the lidar is clearly positive.
fn convex_toward_lidar(points: &[Point2<f64>], c: &Circle) -> bool {
    let centre = c.center_mm.coords;
    if centre.norm() <= c.radius_mm {
        return false;
    }
    let mut sum = 0.0;
    for p in points {
        let normal = (p.coords - centre).normalize();
        let to_lidar = -p.coords.normalize();
        sum += normal.dot(&to_lidar);
    }
    let mean = sum / points.len().max(1) as f64;
    mean.is_finite() && mean > 0.2
}

/// A sphere hypothesis: centre in the frame of stop 0 and the rail direction v.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Hypothesis {
    /// Sphere centre c, frame of stop 0, mm.
    pub center: Point3<f64>,
    /// Unit rail direction v in the lidar frame.
    pub direction: Vector3<f64>,
}

impl Hypothesis {
    /// The sphere centre in the frame of a stop with travel `d`: c − d v.
    pub fn center_at(&self, travel_mm: f64) -> Point3<f64> {
        self.center - travel_mm * self.direction
    }
}

/// Settings of the consistency search.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ConsensusParams {
    /// Known sphere radius, mm.
    pub radius_mm: f64,
    /// Sign of v_z (rail_toward).
    pub vz_sign: f64,
    /// Largest |v_xy| accepted (sine of the largest tilt of the rail from the scan normal).
    pub max_vxy: f64,
    /// Inlier tolerance of a candidate circle against a hypothesis, mm.
    pub tolerance_mm: f64,
    /// Smallest rail separation of a minimal pair, mm.
    pub min_pair_travel_mm: f64,
    /// σ of a candidate circle's radius, for the constant-radius (pole) test, mm.
    pub sigma_radius_mm: f64,
    /// Most hypotheses drawn.
    pub max_hypotheses: usize,
    /// RNG seed (the search is deterministic for a given input).
    pub seed: u64,
}

/// One circle observation as the consistency step sees it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CircleObs {
    /// d_k, mm.
    pub travel_mm: f64,
    /// Circle centre in the lidar plane of stop k.
    pub center: Point2<f64>,
    /// Circle radius.
    pub radius_mm: f64,
}

/// How far a circle is from the slice a hypothesis predicts, in mm of sphere residual:
/// |√(ρ² + h²) − r_B| (the residual of the circle's points if the centres agreed) plus
/// (ρ/r_B)·|m − m̂| (what a centre offset adds at most).
pub(crate) fn circle_error_mm(h: &Hypothesis, obs: &CircleObs, radius_mm: f64) -> f64 {
    circle_error_at(&h.center_at(obs.travel_mm), obs, radius_mm)
}

/// [`circle_error_mm`] with the hypothesis's centre at the circle's stop, c − d_k v,
/// given.
fn circle_error_at(c: &Point3<f64>, obs: &CircleObs, radius_mm: f64) -> f64 {
    let offset = (obs.center - Point2::new(c.x, c.y)).norm();
    let rho = obs.radius_mm;
    ((rho * rho + c.z * c.z).sqrt() - radius_mm).abs() + rho / radius_mm * offset
}

/// Sphere profile against constant radius: the residual sums of squares of the circles'
/// radii about the sphere's slice profile ρ̂_k = √(r_B² − h_k²) and about their mean (a
/// pole or cylinder along the same track). The profile is "flat", i.e. it does not tell a
/// sphere from a pole, unless the constant radius fits clearly worse:
/// RSS_const > 4 RSS_sphere + n σ_ρ². `obs` is gone through twice (the mean first), so
/// that the consistency search can pass its inliers without collecting them.
pub(crate) fn profile_is_flat<'a>(
    h: &Hypothesis,
    obs: impl Iterator<Item = &'a CircleObs> + Clone,
    radius_mm: f64,
    sigma_radius_mm: f64,
) -> (bool, f64, f64) {
    let n = obs.clone().count().max(1) as f64;
    let mean = obs.clone().map(|o| o.radius_mm).sum::<f64>() / n;
    let (mut rss_sphere, mut rss_const) = (0.0, 0.0);
    for o in obs {
        let hz = h.center_at(o.travel_mm).z;
        let predicted = (radius_mm * radius_mm - hz * hz).max(0.0).sqrt();
        rss_sphere += (o.radius_mm - predicted).powi(2);
        rss_const += (o.radius_mm - mean).powi(2);
    }
    let flat = rss_const <= 4.0 * rss_sphere + n * sigma_radius_mm * sigma_radius_mm;
    (flat, rss_sphere, rss_const)
}

/// Least-squares hypothesis from circle observations at ≥ 2 rail positions: the centre
/// track m_k = c_xy − d_k v_xy by linear least squares, v_z = ±√(1 − |v_xy|²), then c_z
/// minimising Σ (√(ρ_k² + (c_z − d_k v_z)²) − r_B)² (global scan over the sign choices,
/// then Gauss-Newton). `None` when degenerate or |v_xy| too large.
pub(crate) fn fit_hypothesis(
    obs: &[CircleObs],
    p: &ConsensusParams,
    cz_hint: Option<f64>,
) -> Option<Hypothesis> {
    let n = obs.len();
    if n < 2 {
        return None;
    }
    let nf = n as f64;
    let mean_d = obs.iter().map(|o| o.travel_mm).sum::<f64>() / nf;
    let mean_m = obs
        .iter()
        .fold(Vector2::zeros(), |a, o| a + o.center.coords)
        / nf;
    let (mut sdd, mut sdm) = (0.0, Vector2::zeros());
    for o in obs {
        let dd = o.travel_mm - mean_d;
        sdd += dd * dd;
        sdm += dd * (o.center.coords - mean_m);
    }
    if sdd.is_nan() || sdd <= 1e-9 * (1.0 + mean_d * mean_d) {
        return None;
    }
    // m = a − d b  ⇒  slope of m against d is −b.
    let vxy = -sdm / sdd;
    let cxy = mean_m + mean_d * vxy;
    let s2 = vxy.norm_squared();
    if s2.is_nan() || s2.sqrt() > p.max_vxy {
        return None;
    }
    let vz = p.vz_sign * (1.0 - s2).max(0.0).sqrt();
    let r = p.radius_mm;
    // The cost at cz, or a partial sum at or above `bound` once it is clear that the cost
    // is not below it: the terms are non-negative and rounding is monotone, so a partial
    // sum never exceeds the whole, and `cost < bound` is decided exactly as in full.
    let cost = |cz: f64, bound: f64| -> f64 {
        let mut sum = 0.0;
        for o in obs {
            let h = cz - o.travel_mm * vz;
            sum += ((o.radius_mm * o.radius_mm + h * h).sqrt() - r).powi(2);
            if sum >= bound {
                break;
            }
        }
        sum
    };
    // Global scan: every sign choice of every observation's h_k (subsampled when many).
    let stride = (n / 32).max(1);
    let mut best = (f64::INFINITY, 0.0);
    let mut consider = |cz: f64| {
        let c = cost(cz, best.0);
        if c < best.0 {
            best = (c, cz);
        }
    };
    if let Some(hint) = cz_hint {
        consider(hint);
    }
    for o in obs.iter().step_by(stride) {
        let q = (r * r - o.radius_mm * o.radius_mm).max(0.0).sqrt();
        consider(o.travel_mm * vz + q);
        consider(o.travel_mm * vz - q);
    }
    let (mut cur_cost, mut cz) = best;
    for _ in 0..20 {
        let (mut jtj, mut jtr) = (0.0, 0.0);
        for o in obs {
            let h = cz - o.travel_mm * vz;
            let rr = (o.radius_mm * o.radius_mm + h * h).sqrt();
            if rr <= 0.0 {
                continue;
            }
            let j = h / rr;
            jtj += j * j;
            jtr += j * (rr - r);
        }
        if jtj <= 1e-12 {
            break;
        }
        let mut step = -jtr / jtj;
        let mut improved = false;
        for _ in 0..8 {
            let trial = cz + step;
            let c = cost(trial, cur_cost);
            if c < cur_cost {
                cz = trial;
                cur_cost = c;
                improved = true;
                break;
            }
            step *= 0.5;
        }
        if !improved || step.abs() < 1e-9 {
            break;
        }
    }
    let center = Point3::new(cxy.x, cxy.y, cz);
    let direction = Vector3::new(vxy.x, vxy.y, vz);
    (center.coords.iter().all(|x| x.is_finite()) && direction.iter().all(|x| x.is_finite()))
        .then_some(Hypothesis { center, direction })
}

/// Result of the consistency search.
#[derive(Debug, Clone)]
pub(crate) struct Consensus {
    /// The best hypothesis (re-estimated on its inliers).
    pub hypothesis: Hypothesis,
    /// Per stop position: the index of its consistent candidate, if any.
    pub inlier_of_stop: Vec<Option<usize>>,
    /// Number of stops with a consistent candidate.
    pub stops: usize,
    /// Number of stops whose scans see through where the ball would be.
    pub contradicted: usize,
    /// The hypothesis has a constant-radius profile (a pole): no sphere-like one was found.
    pub flat: bool,
    /// Every minimal hypothesis drawn, to measure what chance alignments reach (see
    /// [`resolve_chance`]).
    pub draws: Vec<Draw>,
    /// Number of distinct rail positions among them.
    pub distinct_travel: usize,
}

/// A minimal hypothesis drawn by the consistency search: the pair of candidates it came
/// from and what it says about chance alignments.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Draw {
    /// The two candidates.
    pub pair: (usize, usize),
    /// Its support, when known.
    pub chance: Chance,
}

/// What a minimal hypothesis tells about chance alignments of clutter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Chance {
    /// A chance-like alignment (not pole-like, or fewer than 3 stops) of this many stops.
    Support(usize),
    /// A pole-like alignment: systematic, not chance; or no hypothesis after all.
    Systematic,
    /// Not scored in full: it was seen early that it could not beat the best, which is all
    /// the search needs. [`resolve_chance`] scores it when the chance statistics need it.
    Unscored,
}

/// Relative margin on a score's upper bound: a sum of n terms of at most 1 each, added in
/// floating point, exceeds its exact value by at most n ε of it, far below 10⁻⁹ for any
/// session that fits in memory.
const BOUND_MARGIN: f64 = 1e-9;

/// MSAC score and per-stop best inliers of a hypothesis.
///
/// The error e ≥ (ρ/r_B)·|m − m̂| ≥ (ρ/r_B)·max(|Δx|, |Δy|): a candidate whose centre is
/// that far off the predicted one is no inlier and is passed over before any square root
/// (with a relative margin of 10⁻⁹ for rounding, so the verdicts are those of the full
/// error). The predicted centre is computed once per stop.
fn score(
    h: &Hypothesis,
    cands: &[CircleObs],
    by_stop: &[Vec<usize>],
    p: &ConsensusParams,
    inliers: &mut Vec<Option<usize>>,
) -> f64 {
    score_above(h, cands, by_stop, p, inliers, f64::NEG_INFINITY, 0).unwrap_or(0.0)
}

/// [`score`], or `None` as soon as the score cannot exceed `bar` (each stop adds at most
/// one) or fewer than `min_support` stops can have an inlier: a hypothesis that cannot
/// beat the best, or that the caller does not need, is left after the stops that tell,
/// usually a few (`inliers` is then incomplete).
fn score_above(
    h: &Hypothesis,
    cands: &[CircleObs],
    by_stop: &[Vec<usize>],
    p: &ConsensusParams,
    inliers: &mut Vec<Option<usize>>,
    bar: f64,
    min_support: usize,
) -> Option<f64> {
    let t2 = p.tolerance_mm * p.tolerance_mm;
    let reach = p.tolerance_mm * (1.0 + 1e-9);
    let mut total = 0.0;
    let mut support = 0;
    inliers.clear();
    let mut at: Option<(f64, Point3<f64>)> = None;
    for (k, list) in by_stop.iter().enumerate() {
        let left = by_stop.len() - k;
        if (total + left as f64) * (1.0 + BOUND_MARGIN) <= bar || support + left < min_support {
            return None;
        }
        let mut best: Option<(f64, usize)> = None;
        for &i in list {
            let o = &cands[i];
            let c = match at {
                Some((d, c)) if d == o.travel_mm => c,
                _ => {
                    let c = h.center_at(o.travel_mm);
                    at = Some((o.travel_mm, c));
                    c
                }
            };
            let off = (o.center.x - c.x).abs().max((o.center.y - c.y).abs());
            if o.radius_mm / p.radius_mm * off > reach {
                continue;
            }
            let e = circle_error_at(&c, o, p.radius_mm);
            let e2 = e * e;
            if e2 < t2 && best.is_none_or(|b| e2 < b.0) {
                best = Some((e2, i));
            }
        }
        if let Some((e2, _)) = best {
            total += 1.0 - e2 / t2;
            support += 1;
        }
        inliers.push(best.map(|b| b.1));
    }
    (support >= min_support).then_some(total)
}

/// The candidates that a hypothesis's per-stop inliers name, in stop order.
fn inlier_obs<'a>(
    cands: &'a [CircleObs],
    inliers: &'a [Option<usize>],
) -> impl Iterator<Item = &'a CircleObs> + Clone + 'a {
    inliers.iter().flatten().map(move |&k| &cands[k])
}

fn distinct_travel(obs: &[CircleObs], tol: f64) -> usize {
    let mut d: Vec<f64> = obs.iter().map(|o| o.travel_mm).collect();
    d.sort_by(f64::total_cmp);
    let mut count = 0;
    let mut last = f64::NEG_INFINITY;
    for x in d {
        if x - last > tol {
            count += 1;
            last = x;
        }
    }
    count
}

/// The free-space count [`consensus`] charges hypotheses with: `(h, limit, inliers)` →
/// the stops contradicting `h`, exact below `limit` (see there).
pub(crate) type Contradicted<'a> = dyn Fn(&Hypothesis, usize, &[Option<usize>]) -> usize + 'a;

/// The score a hypothesis must beat to be taken: the best's, or zero before there is one
/// (a penalised score at or below zero means the scans contradict the ball at least as
/// often as candidates support it, whatever else is found).
fn bar_of(best: &Option<(f64, Hypothesis)>) -> f64 {
    best.as_ref().map_or(0.0, |b| b.0)
}

/// The best-scoring hypothesis that the free-space check refuted: reported only when no
/// other was found, so that the error can say what the scans contradict.
#[derive(Default)]
struct Refuted(Option<(f64, Hypothesis)>);

impl Refuted {
    fn consider(&mut self, score: f64, h: Hypothesis) {
        if self.0.as_ref().is_none_or(|b| score > b.0) {
            self.0 = Some((score, h));
        }
    }
}

/// Robust search for the hypothesis most stops agree on. `stop_count` is the number of
/// stops; candidates carry their stop position. `contradicted(h, limit, inliers)` counts
/// the stops whose scans see through where `h`'s ball would be, exactly when fewer than
/// `limit` and `limit` otherwise (a hypothesis is only charged as much as decides whether
/// it wins); `inliers` are `h`'s consistent candidates per stop, for it to look where a
/// contradiction is likeliest first.
/// The result is the best sphere-like hypothesis, else the best pole-like one, each with a
/// penalised score above zero; when there is neither (the free-space check refutes every
/// hypothesis, as in a scene whose only round object is a ball of another radius), the
/// refuted one that scored best, so that the caller can say what the scans contradict.
/// `None` when no pair of candidates at two rail positions gives a valid hypothesis.
///
/// Score zero is the bar before anything is found: a hypothesis is never charged for more
/// stops than its score plus one, so one that the scans contradict at many stops costs a
/// few stops' worth of free-space checks, not the whole session's.
///
/// A pair drawn again (random draws) gives the same hypothesis, score and support: it is
/// counted among the draws again but not re-evaluated (it cannot beat the best, which
/// only grows).
///
/// Random draws stop once a pair from the best hypothesis's inliers has been drawn with
/// probability 1 − 10⁻⁴ (Fischler & Bolles' adaptive count), or from the inliers of any
/// object seen at `interest` stops when the caller needs no smaller one (0: it needs any):
/// with nothing found, the search for a second ball that only matters when seen at half the
/// ball's stops need not draw `max_hypotheses` pairs to be sure there is none. Such a
/// caller is given only hypotheses seen at `interest` stops or more: one seen at fewer is
/// neither refined nor charged for free space (which in clutter, or for a ball of another
/// radius that free space refutes at every draw, is most of the search's cost).
pub(crate) fn consensus(
    cands: &[CircleObs],
    cand_stop: &[usize],
    stop_count: usize,
    p: &ConsensusParams,
    interest: usize,
    contradicted: &Contradicted<'_>,
) -> Option<Consensus> {
    let by_stop = stop_lists(cand_stop, stop_count);
    let n = cands.len();
    if n < 2 {
        return None;
    }
    let mut rng = ChaCha20Rng::seed_from_u64(p.seed);
    let mut best: Option<(f64, Hypothesis)> = None;
    let mut inliers = Vec::with_capacity(stop_count);
    // Exhaustive over pairs when there are no more than the fewest random draws, otherwise
    // random pairs with the adaptive count: enumerating all C² pairs, each scored over K
    // stops, would make a small session (35 stops, 595 pairs) dearer per return than a
    // large one, which draws a few hundred.
    let pairs_total = n * (n - 1) / 2;
    let exhaustive = pairs_total <= MIN_ADAPTIVE_DRAWS;
    let draws = if exhaustive {
        pairs_total
    } else {
        p.max_hypotheses
    };
    let mut pair_iter = (0..n).flat_map(|i| (i + 1..n).map(move |j| (i, j)));
    let occupied: Vec<usize> = (0..by_stop.len())
        .filter(|&k| !by_stop[k].is_empty())
        .collect();
    let mut compatible: Vec<usize> = Vec::new();
    let mut best_flat: Option<(f64, Hypothesis)> = None;
    let mut refuted = Refuted::default();
    // Every minimal hypothesis, to measure chance alignments.
    let mut drawn: Vec<Draw> = Vec::new();
    // Random draws evaluated so far, and what each says about chance.
    let mut seen: HashMap<(usize, usize), Chance> = HashMap::new();
    // Random draws stop early once the best hypothesis's support (or the support of
    // interest) makes an all-inlier pair certain enough to have been drawn.
    // P(good pair) ≈ P(first is an inlier) · P(the drawn stop has one); the track filter
    // makes the second pick nearly sure.
    let needed_for = |support: usize| {
        let support = support.max(interest) as f64;
        adaptive_draws((support / n as f64) * (support / occupied.len().max(1) as f64))
    };
    let mut needed = if interest > 0 && !exhaustive {
        needed_for(0)
    } else {
        draws
    };
    let mut made = 0usize;
    while made < draws.min(needed) {
        made += 1;
        let (i, j) = if exhaustive {
            match pair_iter.next() {
                Some(ij) => ij,
                None => break,
            }
        } else {
            // Guided draw: a random candidate, a random other stop, and there a random
            // candidate whose centre could be on the same track (within |Δd| sin(tilt)
            // plus the tolerance): in a forest of poles this keeps pairs on one object.
            let i = rng.random_range(0..n);
            let k = occupied[rng.random_range(0..occupied.len())];
            let reach = |j: usize| {
                let dd = (cands[i].travel_mm - cands[j].travel_mm).abs();
                (cands[i].center - cands[j].center).norm() <= dd * p.max_vxy + 2.0 * p.tolerance_mm
            };
            compatible.clear();
            compatible.extend(by_stop[k].iter().copied().filter(|&j| reach(j)));
            if compatible.is_empty() {
                continue;
            }
            (i, compatible[rng.random_range(0..compatible.len())])
        };
        if cand_stop[i] == cand_stop[j]
            || (cands[i].travel_mm - cands[j].travel_mm).abs() < p.min_pair_travel_mm
        {
            continue;
        }
        if !exhaustive && let Some(&chance) = seen.get(&(i, j)) {
            drawn.push(Draw {
                pair: (i, j),
                chance,
            });
            continue;
        }
        let Some(h) = fit_hypothesis(&[cands[i], cands[j]], p, None) else {
            if !exhaustive {
                seen.insert((i, j), Chance::Systematic);
            }
            continue;
        };
        // Only a hypothesis that scores above the best, and is seen at `interest` stops, is
        // taken further: one that is not is left once that is clear, and what it says
        // about chance is found later, and only if the statistics need it.
        let Some(s) = score_above(
            &h,
            cands,
            &by_stop,
            p,
            &mut inliers,
            bar_of(&best),
            interest,
        ) else {
            drawn.push(Draw {
                pair: (i, j),
                chance: Chance::Unscored,
            });
            if !exhaustive {
                seen.insert((i, j), Chance::Unscored);
            }
            continue;
        };
        let chance = chance_of(&h, cands, &inliers, p);
        let chance_like = chance != Chance::Systematic;
        drawn.push(Draw {
            pair: (i, j),
            chance,
        });
        if !exhaustive {
            seen.insert((i, j), chance);
        }
        // A pole-like minimal hypothesis is refined only when it beats the best pole-like
        // one as well: in a room of poles and legs, refining every one of them (while no
        // sphere-like one is known) would dominate the cost.
        let worth = s > bar_of(&best) && (chance_like || s > bar_of(&best_flat));
        if worth {
            // Judged on free space first: a minimal hypothesis that the scans contradict at
            // more stops than it could gain over the best (or, before there is one, than
            // it scores) is not refined (another ball, of another radius, gives many such).
            let limit = (s - bar_of(&best)).ceil() as usize + 1;
            if contradicted(&h, limit, &inliers) >= limit {
                refuted.consider(s, h);
                continue;
            }
            // Local optimisation: re-estimate on the inliers with a looser tolerance,
            // then with the nominal one, keeping whatever scores best.
            let (s_lo, h_lo) = local_optimise(h, s, cands, &by_stop, p);
            // A hypothesis whose circles keep a constant radius is a pole mimicking the
            // known-radius profile over a band of stops: kept aside, never taken.
            score(&h_lo, cands, &by_stop, p, &mut inliers);
            if inliers.iter().flatten().count() < interest {
                continue;
            }
            let flat = profile_is_flat(
                &h_lo,
                inlier_obs(cands, &inliers),
                p.radius_mm,
                p.sigma_radius_mm,
            )
            .0;
            // Each stop that contradicts it (free space) costs as much as a perfect
            // supporting stop earns; counted only as far as it can still win.
            let bar = bar_of(if flat { &best_flat } else { &best });
            if s_lo <= bar {
                continue;
            }
            let limit = (s_lo - bar).ceil() as usize + 1;
            let charged = contradicted(&h_lo, limit, &inliers);
            let penalised = s_lo - charged as f64;
            if charged >= limit || penalised <= bar {
                // At least s_lo − bar stops contradict it: it cannot win.
                refuted.consider(s_lo, h_lo);
                continue;
            }
            if flat {
                best_flat = Some((penalised, h_lo));
                continue;
            }
            best = Some((penalised, h_lo));
            if !exhaustive {
                needed = needed_for(inliers.iter().flatten().count());
            }
        }
    }
    let (h, flat) = match (best, best_flat, refuted.0) {
        (Some((_, h)), _, _) => (h, false),
        (None, Some((_, h)), _) => (h, true),
        (None, None, Some((_, h))) => {
            score(&h, cands, &by_stop, p, &mut inliers);
            let obs = inlier_obs(cands, &inliers);
            (
                h,
                profile_is_flat(&h, obs, p.radius_mm, p.sigma_radius_mm).0,
            )
        }
        (None, None, None) => return None,
    };
    score(&h, cands, &by_stop, p, &mut inliers);
    let used: Vec<CircleObs> = inliers.iter().flatten().map(|&i| cands[i]).collect();
    Some(Consensus {
        draws: drawn,
        flat,
        hypothesis: h,
        contradicted: contradicted(&h, usize::MAX, &inliers),
        stops: used.len(),
        distinct_travel: distinct_travel(&used, p.min_pair_travel_mm.clamp(1e-6, 1e-3)),
        inlier_of_stop: inliers,
    })
}

/// What a minimal hypothesis with these per-stop inliers says about chance: pole-like
/// (constant radius) alignments are systematic, not chance, and are not counted.
fn chance_of(
    h: &Hypothesis,
    cands: &[CircleObs],
    inliers: &[Option<usize>],
    p: &ConsensusParams,
) -> Chance {
    let support = inliers.iter().flatten().count();
    let flat = || {
        profile_is_flat(
            h,
            inlier_obs(cands, inliers),
            p.radius_mm,
            p.sigma_radius_mm,
        )
        .0
    };
    if support < 3 || !flat() {
        Chance::Support(support)
    } else {
        Chance::Systematic
    }
}

/// Scores the draws left [`Chance::Unscored`] by [`consensus`] whose two candidates are
/// both unrelated to the objects found (`related`, by candidate): the only draws the
/// chance statistics look at. A clean scene, where every pair is on the ball, scores none.
/// `cands`, `cand_stop`, `stop_count` and `p` are those the search was given.
pub(crate) fn resolve_chance(
    draws: &mut [Draw],
    cands: &[CircleObs],
    cand_stop: &[usize],
    stop_count: usize,
    p: &ConsensusParams,
    related: &[bool],
) {
    let wanted = |d: &Draw| d.chance == Chance::Unscored && unrelated(d, related);
    if !draws.iter().any(wanted) {
        return;
    }
    let by_stop = stop_lists(cand_stop, stop_count);
    let mut inliers = Vec::with_capacity(stop_count);
    let mut known: HashMap<(usize, usize), Chance> = HashMap::new();
    for d in draws.iter_mut().filter(|d| wanted(d)) {
        d.chance = *known.entry(d.pair).or_insert_with(|| {
            let (i, j) = d.pair;
            match fit_hypothesis(&[cands[i], cands[j]], p, None) {
                Some(h) => {
                    score(&h, cands, &by_stop, p, &mut inliers);
                    chance_of(&h, cands, &inliers, p)
                }
                None => Chance::Systematic,
            }
        });
    }
}

/// Whether neither candidate of a draw is related to an object found (`related`, by
/// candidate; one beyond it counts as related).
fn unrelated(d: &Draw, related: &[bool]) -> bool {
    let free = |i: usize| !related.get(i).copied().unwrap_or(true);
    free(d.pair.0) && free(d.pair.1)
}

/// The candidates of each stop, by index.
fn stop_lists(cand_stop: &[usize], stop_count: usize) -> Vec<Vec<usize>> {
    let mut by_stop: Vec<Vec<usize>> = vec![Vec::new(); stop_count];
    for (i, &s) in cand_stop.iter().enumerate() {
        if let Some(list) = by_stop.get_mut(s) {
            list.push(i);
        }
    }
    by_stop
}

/// The supports of the chance-like draws from candidates unrelated to any object found
/// (`related`), as scored ([`resolve_chance`] first, with `related` or fewer objects).
fn unrelated_support<'a>(
    draws: &'a [Draw],
    related: &'a [bool],
) -> impl Iterator<Item = usize> + 'a {
    draws.iter().filter_map(move |d| match d.chance {
        Chance::Support(s) if unrelated(d, related) => Some(s),
        _ => None,
    })
}

/// The most stops any minimal hypothesis drawn from candidates unrelated to an object
/// (`related`) reached: what [`chance_support`] cannot exceed, whatever else is found
/// related too (0 without such draws).
pub(crate) fn chance_ceiling(draws: &[Draw], related: &[bool]) -> usize {
    unrelated_support(draws, related).max().unwrap_or(0)
}

/// Stops that chance alignments of clutter reach: the 95th percentile of the support of
/// minimal hypotheses drawn from candidates unrelated to any object found (`related`);
/// `None` when fewer than 20 such draws were made (a clean scene).
pub(crate) fn chance_support(draws: &[Draw], related: &[bool]) -> Option<usize> {
    let mut junk: Vec<usize> = unrelated_support(draws, related).collect();
    if junk.len() < 20 {
        return None;
    }
    junk.sort_unstable();
    Some(junk[(junk.len() * 95 / 100).min(junk.len() - 1)])
}

/// Fewest random draws a search makes.
const MIN_ADAPTIVE_DRAWS: usize = 200;

/// Random pairs needed to draw one all-inlier pair with probability 1 − 10⁻⁴ when a draw
/// is all-inlier with probability `good` (never fewer than 200).
fn adaptive_draws(good: f64) -> usize {
    let w2 = good.clamp(1e-6, 1.0 - 1e-12);
    let n = (1e-4f64).ln() / (1.0 - w2).ln();
    if n.is_finite() {
        (n.ceil() as usize).max(MIN_ADAPTIVE_DRAWS)
    } else {
        usize::MAX
    }
}

fn local_optimise(
    h0: Hypothesis,
    s0: f64,
    cands: &[CircleObs],
    by_stop: &[Vec<usize>],
    p: &ConsensusParams,
) -> (f64, Hypothesis) {
    let mut best = (s0, h0);
    let mut h = h0;
    let mut inliers = Vec::new();
    for widen in [2.0, 1.5, 1.0, 1.0] {
        let loose = ConsensusParams {
            tolerance_mm: p.tolerance_mm * widen,
            ..*p
        };
        score(&h, cands, by_stop, &loose, &mut inliers);
        let obs: Vec<CircleObs> = inliers.iter().flatten().map(|&i| cands[i]).collect();
        let Some(refit) = fit_hypothesis(&obs, p, Some(h.center.z)) else {
            break;
        };
        let s = score(&refit, cands, by_stop, p, &mut inliers);
        h = refit;
        if s > best.0 {
            best = (s, refit);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> ConsensusParams {
        ConsensusParams {
            radius_mm: 114.0,
            vz_sign: 1.0,
            max_vxy: 0.9,
            tolerance_mm: 5.0,
            min_pair_travel_mm: 2.0,
            sigma_radius_mm: 0.4,
            max_hypotheses: 2000,
            seed: 1,
        }
    }

    fn truth() -> Hypothesis {
        Hypothesis {
            center: Point3::new(40.0, 498.0, 86.5),
            direction: Vector3::new(0.064, -0.0778, 0.0).map(|x| x)
                + Vector3::new(0.0, 0.0, (1.0f64 - 0.064 * 0.064 - 0.0778 * 0.0778).sqrt()),
        }
    }

    fn slice(h: &Hypothesis, d: f64) -> Option<CircleObs> {
        let c = h.center_at(d);
        let rho2 = 114.0f64.powi(2) - c.z * c.z;
        (rho2 > 0.0).then(|| CircleObs {
            travel_mm: d,
            center: Point2::new(c.x, c.y),
            radius_mm: rho2.sqrt(),
        })
    }

    #[test]
    fn exact_slices_give_the_hypothesis_back() {
        let t = truth();
        let obs: Vec<_> = (0..35).filter_map(|k| slice(&t, 5.0 * k as f64)).collect();
        let h = fit_hypothesis(&obs, &params(), None).expect("fit");
        assert!((h.center - t.center).norm() < 1e-6, "{:?}", h.center);
        assert!((h.direction - t.direction).norm() < 1e-9);
        // A pair far apart is enough.
        let h2 = fit_hypothesis(&[obs[2], obs[30]], &params(), None).expect("pair");
        assert!((h2.center - t.center).norm() < 1e-6, "{:?}", h2.center);
    }

    /// The ball's slices at 35 stops 5 mm apart, and their stops.
    fn ball_slices(t: &Hypothesis) -> (Vec<CircleObs>, Vec<usize>) {
        let mut obs = Vec::new();
        let mut stop = Vec::new();
        for k in 0..35 {
            if let Some(o) = slice(t, 5.0 * k as f64) {
                obs.push(o);
                stop.push(k);
            }
        }
        (obs, stop)
    }

    /// The ball's slices ([`ball_slices`]) and a pole's circles at every stop, centred at
    /// (−300, 700) + d·`slope`, of radius `radius(k)` at stop k.
    fn ball_and_pole(
        t: &Hypothesis,
        slope: (f64, f64),
        radius: impl Fn(usize) -> f64,
    ) -> (Vec<CircleObs>, Vec<usize>) {
        let (mut obs, mut stop) = ball_slices(t);
        for k in 0..35 {
            let d = 5.0 * k as f64;
            obs.push(CircleObs {
                travel_mm: d,
                center: Point2::new(-300.0 + slope.0 * d, 700.0 + slope.1 * d),
                radius_mm: radius(k),
            });
            stop.push(k);
        }
        (obs, stop)
    }

    #[test]
    fn a_pole_of_constant_radius_loses_to_the_sphere() {
        let t = truth();
        // A 60 mm pole elsewhere, seen at every stop, on the same kind of track.
        let (obs, stop) = ball_and_pole(&t, (-0.064, 0.0778), |_| 60.0);
        let c = consensus(&obs, &stop, 35, &params(), 0, &|_, _, _| 0).expect("consensus");
        assert_eq!(c.stops, 35);
        assert!((c.hypothesis.center - t.center).norm() < 1e-3);
        for (k, i) in c.inlier_of_stop.iter().enumerate() {
            let i = i.expect("inlier");
            assert!(obs[i].radius_mm != 60.0, "stop {k} took the pole");
        }
    }

    #[test]
    fn hypotheses_the_scans_contradict_everywhere_are_charged_only_what_decides() {
        let t = truth();
        let (obs, stop) = ball_slices(&t);
        assert_eq!(obs.len(), 35, "every stop sees the ball");
        // Free space refutes every hypothesis at every stop (a ball that is not there).
        let limits = std::cell::RefCell::new(Vec::new());
        let everywhere = |_: &Hypothesis, limit: usize, _: &[Option<usize>]| {
            limits.borrow_mut().push(limit);
            limit.min(35)
        };
        let c = consensus(&obs, &stop, 35, &params(), 0, &everywhere).expect("consensus");
        // The refuted hypothesis is still reported, with its full count, for the error.
        assert_eq!((c.stops, c.contradicted, c.flat), (35, 35, false));
        assert!((c.hypothesis.center - t.center).norm() < 1e-3);
        let limits = limits.into_inner();
        let (last, during) = limits.split_last().expect("free space was checked");
        assert_eq!(*last, usize::MAX, "the reported count is complete");
        assert!(during.len() >= 100, "vacuous: {} checks", during.len());
        // No hypothesis scores more than 35, so none is charged more than 37 stops.
        assert!(during.iter().all(|&l| l <= 37), "{during:?}");
    }

    #[test]
    fn draws_left_unscored_are_scored_as_in_full_when_the_chance_statistics_need_them() {
        let t = truth();
        // Clutter: a pole of another radius, its circles' radii scattered, so that some
        // pairs are chance alignments.
        let (obs, stop) = ball_and_pole(&t, (-0.05, 0.03), |k| 45.0 + (k % 7) as f64);
        let p = params();
        let c = consensus(&obs, &stop, 35, &p, 0, &|_, _, _| 0).expect("consensus");
        let unscored = c
            .draws
            .iter()
            .filter(|d| d.chance == Chance::Unscored)
            .count();
        assert!(
            unscored * 2 > c.draws.len(),
            "{unscored} of {} unscored",
            c.draws.len()
        );
        let mut draws = c.draws.clone();
        resolve_chance(&mut draws, &obs, &stop, 35, &p, &vec![false; obs.len()]);
        let by_stop = stop_lists(&stop, 35);
        let mut inliers = Vec::new();
        for (before, after) in c.draws.iter().zip(&draws) {
            let (i, j) = after.pair;
            let h = fit_hypothesis(&[obs[i], obs[j]], &p, None).expect("drawn pairs fit");
            score(&h, &obs, &by_stop, &p, &mut inliers);
            let full = chance_of(&h, &obs, &inliers, &p);
            assert_eq!(after.chance, full, "pair {:?}", after.pair);
            if before.chance != Chance::Unscored {
                assert_eq!(
                    before.chance, full,
                    "pair {:?} scored in the search",
                    after.pair
                );
            }
        }
        // Related draws are left as they are: nothing is scored that is not needed.
        let mut draws = c.draws.clone();
        resolve_chance(&mut draws, &obs, &stop, 35, &p, &vec![true; obs.len()]);
        assert_eq!(draws, c.draws);
    }

    #[test]
    fn a_search_for_objects_seen_at_many_stops_takes_none_seen_at_fewer() {
        let t = truth();
        let (obs, stop) = ball_slices(&t);
        // The ball seen at 10 of the 35 stops only.
        let (obs, stop): (Vec<CircleObs>, Vec<usize>) =
            obs.into_iter().zip(stop).filter(|(_, k)| *k < 10).unzip();
        let charged = std::cell::Cell::new(0);
        let nothing = |_: &Hypothesis, _: usize, _: &[Option<usize>]| {
            charged.set(charged.get() + 1);
            0
        };
        let any = consensus(&obs, &stop, 35, &params(), 0, &nothing).expect("found");
        assert_eq!(any.stops, 10);
        assert!(charged.get() > 0);
        charged.set(0);
        // A caller that needs an object at 18 stops gets none, and nothing was charged for
        // free space.
        assert!(consensus(&obs, &stop, 35, &params(), 18, &nothing).is_none());
        assert_eq!(charged.get(), 0);
        // At 10 stops it is found as before.
        let ten = consensus(&obs, &stop, 35, &params(), 10, &nothing).expect("found");
        assert_eq!(ten.stops, 10);
    }

    #[test]
    fn a_search_for_objects_seen_at_many_stops_draws_only_what_finding_one_needs() {
        use rand::{Rng, SeedableRng};
        let mut rng = ChaCha20Rng::seed_from_u64(9);
        let t = truth();
        // Four clutter objects seen at each of 35 stops as circles of random radii (140
        // candidates: random draws, each pair on an object giving a hypothesis that a few
        // stops agree with by chance).
        let places: Vec<Point2<f64>> = (0..4)
            .map(|_| {
                Point2::new(
                    rng.random_range(-900.0..900.0),
                    rng.random_range(200.0..1500.0),
                )
            })
            .collect();
        let mut junk = Vec::new();
        let mut junk_stop = Vec::new();
        for k in 0..35 {
            for &center in &places {
                junk.push(CircleObs {
                    travel_mm: 5.0 * k as f64,
                    center,
                    radius_mm: rng.random_range(20.0..110.0),
                });
                junk_stop.push(k);
            }
        }
        let nothing = |_: &Hypothesis, _: usize, _: &[Option<usize>]| 0;
        let drawn = |interest: usize| {
            consensus(&junk, &junk_stop, 35, &params(), interest, &nothing)
                .map_or(0, |c| c.draws.len())
        };
        let (all, some) = (drawn(0), drawn(18));
        // An object at 18 of the 35 stops would have been drawn within the fewest draws
        // (200); without that bound, the search keeps drawing for the clutter's best.
        assert!(some <= 200, "{some} draws");
        assert!(all >= 3 * some, "{all} against {some} draws");
        // With the ball among the clutter, a search for 18 stops still finds it whole.
        let (mut obs, mut stop) = ball_slices(&t);
        obs.extend(&junk);
        stop.extend(&junk_stop);
        let c = consensus(&obs, &stop, 35, &params(), 18, &nothing).expect("consensus");
        assert_eq!(c.stops, 35);
        assert!((c.hypothesis.center - t.center).norm() < 1e-3);
    }
}
