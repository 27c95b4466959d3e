//! Automatic finding of the calibration sphere's returns in raw full-revolution scans.
//!
//! Nothing here is tuned to a scene: every threshold is a multiple of the range noise σ
//! (the noise model's σ_ρ, or the one measured in the scans when larger), of the ball
//! radius r_B, or of the lidar's angular step.
//!
//! 0. **Noise**: σ_ρ is estimated from the scans (median |second difference| of range along
//!    smooth surfaces, over 0.6745·√6) and floored by `FindOptions::noise`, so a lidar
//!    noisier than configured widens every gate instead of losing the ball.
//! 1. **Segment** each scan: valid returns ordered by angle, cut at range jumps by Borges
//!    & Aldon's adaptive breakpoint detector, |Δρ| > ρ sin Δφ / sin(λ − Δφ) + 3 σ_ρ with
//!    λ = 10° (surfaces seen at up to 80° incidence stay whole, so a ball's arc survives
//!    to its grazing ends), and at gaps of more than `max_dropouts` (2) missing returns;
//!    the last and first segments are joined across the 0/360° seam when continuous there.
//!    Several revolutions at one stop are segmented separately and pooled.
//! 2. **Candidates**: segments of ≥ `min_segment_points` (5) returns whose Taubin circle
//!    has radius ≤ r_B (1 + 5 %) + 3 σ (a label is rarely exact), RMS ≤ 3 σ (one trimming
//!    pass at 7.5 σ forgives a mixed pixel at an end), a chord ≤ twice that radius, the
//!    lidar outside the circle and the arc facing it (mean cos between outward normals and
//!    the view > 0.2). Walls, floor, box faces and corners fail; poles and legs may pass.
//! 3. **Consistency across stops**: a sphere's slices have centres m_k = (c − d_k v)_xy on a
//!    straight track linear in d_k and radii with ρ_k² + (c_z − d_k v_z)² = r_B².
//!    Hypotheses (c, v) come from pairs of candidates at rail positions ≥ max(0.02 r_B,
//!    4 σ) apart: all pairs when there are at most 200, else seeded random
//!    pairs (the second from a random other stop, among candidates within
//!    |Δd| sin(tilt) plus 2T of the first: same track) with Fischler & Bolles' adaptive count. Each is
//!    scored MSAC-style (Σ over stops of 1 − e²/T², T = max(6 σ, 0.04 r_B), e the circle's
//!    sphere residual |√(ρ² + h²) − r_B| + (ρ/r_B)|m − m̂|), locally re-estimated on its
//!    inliers, and charged one stop per free-space violation (a stop whose beams into the
//!    ball's core return from behind it). A hypothesis whose circles keep a constant
//!    radius as well as they follow the sphere's profile (RSS_const ≤ 4 RSS_sphere +
//!    n (σ/2)²) is a pole and never taken. The best must reach `min_stops` (3) stops at
//!    ≥ 2 rail positions and beat by 2 stops what chance alignments of unrelated clutter
//!    reach (95th percentile of the support of minimal hypotheses drawn from candidates
//!    unrelated to it or to a second sphere-like object, which is reported as a warning
//!    when seen at half the ball's stops; when the ball beats every alignment of the rest
//!    by 2 stops, the search for it stops once such a one would have been drawn).
//! 4. **Preliminary fit and re-selection**: the joint solver (known radius, Huber at 2 σ;
//!    then with the radius free, used if within 5 % of the label) fits the consistent
//!    candidates' points; every return of every stop is then re-examined near the
//!    predicted slice: selected when on the visible side and its sphere residual is within
//!    κ = 4 σ_g of the median, σ_g being the noise model's residual σ at the beam's
//!    incidence (with a floor of 0.3 σ for the fit's own error), scaled by the robust (MAD)
//!    scale of the data when that exceeds 1. An occluder that splits an arc no longer
//!    matters. Returns at the silhouette (cos ι < 0.3, or just beyond the edge) that fail
//!    the gate, including mixed pixels between the ball and the background, are counted
//!    as `silhouette`; other failures within 0.1 r_B + 10 σ as `residual_gate`. Fit and
//!    re-selection are iterated `refinements` (2) times.
//! 5. **Report** per stop: the points and the returns they came from, a circle fit
//!    ([`fit_circle`]) with its arc coverage, the rejected returns by reason (every return
//!    of the stop is counted once: selected, invalid, outside the ROI, background,
//!    residual gate or silhouette), and a note when a stop has no sphere.
//!
//! With a region of interest only the returns inside it are considered; the consistency,
//! pole and residual checks still run.
//!
//! Cost: a prepared scan reads the session's angles and ranges in place (it keeps 4
//! bytes a return, the positions of its valid returns in angle order), found in one pass
//! (plus O(n log n) only for scans that are not one rotated revolution); cos θ and sin θ
//! are computed once per block of 16 returns when something first looks into the block
//! (candidate arcs, and the windows of the free-space checks and the re-selection), so
//! walls and floor, which are only segmented, need none. The consistency search costs
//! O(H (K + C)) for H hypotheses (all pairs when at most 200, else at most
//! `max_hypotheses` random pairs, fewer by the adaptive count; a pair drawn again is not
//! re-evaluated), K stops and C candidates: the score passes over a candidate whose
//! centre is far off the predicted one with a comparison, and stops once the hypothesis
//! cannot beat the best (what such a draw says about chance alignments is scored later,
//! and only when both its candidates are unrelated to the ball); pole-like hypotheses are
//! refined only when they beat the best pole-like one; a hypothesis is charged for free
//! space only as far as decides whether it can win (never more stops than its score plus
//! one, the bar being zero before anything is taken), visiting first the stops where no
//! candidate agrees with it; each stop's check looks only at the beams of the ball core's
//! window and stops once the beams left cannot change its verdict. The preliminary fits
//! are solved once per set of points (a round that selects the same returns again reuses
//! them), each started from the fit before it and stopped at 1 % of a standard deviation,
//! and the re-selection looks only at beams in each stop's predicted window.
//! `examples/find_scaling` (release, one core) measures it: about 53–119 ns per valid
//! return from 35 × 500 to 1200 × 2000 over six cluttered scenes, the dearest being the
//! smallest sessions with a second round object, whose searches cost per stop rather than
//! per return (README).

mod candidates;
mod live;
mod prepared;
mod roi;
mod segment;
mod select;

use std::fmt::Write as _;

use nalgebra::{Point2, Point3, Vector3};

use crate::model::{RailToward, Stop};
use crate::solver::StopPoints;
use crate::solver::circle::{CircleFit, fit_circle};
use crate::solver::geometry::{Loss, RailSphere};
use crate::solver::joint::{self, JointOptions};
use crate::solver::noise::RangeNoise;

pub use live::{LiveCircle, live_circles};
pub use roi::{Roi, RoiParseError};

use candidates::{
    Candidate, CandidateLimits, CandidateStats, CircleObs, ConsensusParams, Hypothesis,
    candidate_from_segment, consensus, fit_hypothesis,
};
use prepared::{PreparedScan, prepare_scan};
use segment::SegmentParams;
use select::{SelectParams, Selection, chosen_points, reselect};

/// Seed of the consistency search's sampling: the result is deterministic for an input.
const CONSENSUS_SEED: u64 = 0x5EED_5F1E;
/// Largest change of the rail direction a preliminary fit may make from the consistency
/// step's estimate (10°).
const MAX_PRELIMINARY_SWING_RAD: f64 = 10.0 * std::f64::consts::PI / 180.0;
/// About how many points the preliminary sphere fit uses (dense sessions are thinned).
const PRELIMINARY_POINTS: usize = 4000;
/// The preliminary fits stop once a step is within this many standard deviations of their
/// estimate (the solver's default is 10⁻⁴): the sphere they give places a gate 4 σ wide,
/// and 1 % of the estimate's own uncertainty moves it by far less than a point's noise.
const PRELIMINARY_STEP_SIGMA: f64 = 1e-2;

/// Settings of the sphere finder. `Default` suits a Delta-2-class lidar and a ball of
/// any size; only `roi` and `noise` normally need setting.
#[derive(Debug, Clone, PartialEq)]
pub struct FindOptions {
    /// Region of interest: when set, only returns inside it are considered.
    /// Default: none (automatic).
    pub roi: Option<Roi>,
    /// The lidar's range noise. Default: [`RangeNoise::default`].
    pub noise: RangeNoise,
    /// Fewest returns in a segment for it to become a circle candidate. Default: 5.
    pub min_segment_points: usize,
    /// λ of the adaptive breakpoint detector, degrees: surfaces seen at more than
    /// 90° − λ incidence are cut. Default: 10.
    pub breakpoint_lambda_deg: f64,
    /// Consecutive missing returns tolerated inside a segment. Default: 2.
    pub max_dropouts: usize,
    /// Relative tolerance on the ball radius for candidate circles (a label is rarely
    /// exact). Default: 0.05.
    pub radius_tolerance: f64,
    /// Largest angle between the rail direction and the scan-plane normal, degrees.
    /// Default: 45.
    pub max_tilt_deg: f64,
    /// κ: returns are selected within κ σ of the preliminary sphere. Default: 4.
    pub gate_sigmas: f64,
    /// Beams meeting the ball with cos(incidence) below this are at the silhouette.
    /// Default: 0.3.
    pub silhouette_cos: f64,
    /// Fit / re-select rounds after the first selection. Default: 2.
    pub refinements: usize,
    /// Most hypotheses drawn by the consistency search. Default: 1500.
    pub max_hypotheses: usize,
    /// Fewest stops in which the sphere must be found. Default: 3.
    pub min_stops: usize,
}

impl Default for FindOptions {
    fn default() -> Self {
        FindOptions {
            roi: None,
            noise: RangeNoise::default(),
            min_segment_points: 5,
            breakpoint_lambda_deg: 10.0,
            max_dropouts: 2,
            radius_tolerance: 0.05,
            max_tilt_deg: 45.0,
            gate_sigmas: 4.0,
            silhouette_cos: 0.3,
            refinements: 2,
            max_hypotheses: 1500,
            min_stops: 3,
        }
    }
}

/// Returns of one stop that were not taken, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rejections {
    /// Zero, negative or non-finite range (or angle).
    pub invalid: usize,
    /// Valid, but outside the region of interest.
    pub outside_roi: usize,
    /// Not near the sphere: the rest of the scene (walls, floor, occluders in front).
    pub background: usize,
    /// Near the sphere's slice, but the residual exceeds the gate (outliers, noise tails).
    pub residual_gate: usize,
    /// At the ball's edge and off its surface: mixed pixels blended with the background,
    /// grazing returns.
    pub silhouette: usize,
}

impl Rejections {
    /// All rejected returns.
    pub fn total(&self) -> usize {
        self.invalid + self.outside_roi + self.background + self.residual_gate + self.silhouette
    }
}

/// The sphere's returns found at one stop.
#[derive(Debug, Clone, PartialEq)]
pub struct StopDetection {
    /// Index of the stop in the session.
    pub stop_index: usize,
    /// d_k = `rail_mm[k] − rail_mm[0]`.
    pub travel_mm: f64,
    /// The selected returns in the lidar plane: (ρ cos θ, ρ sin θ).
    pub points_mm: Vec<Point2<f64>>,
    /// (scan index in the stop, return index in the scan) of each point, parallel to
    /// `points_mm`.
    pub returns: Vec<(usize, usize)>,
    /// Circle fit of the selected points (at least 3), with arc coverage.
    pub circle: Option<CircleFit>,
    /// What was not taken, and why.
    pub rejected: Rejections,
    /// Why the stop has few or no points, when it does.
    pub note: Option<String>,
}

/// The sphere found in a session.
#[derive(Debug, Clone, PartialEq)]
pub struct SphereDetection {
    /// Every stop of the session, in order (stops without the sphere are empty).
    pub stops: Vec<StopDetection>,
    /// Things the user should know (all-invalid stops, weak detections...).
    pub warnings: Vec<String>,
    /// The preliminary sphere used for re-selection: (unit rail direction v, sphere
    /// centre in the frame of stop 0). A starting point for the solvers, not a result.
    pub preliminary: Option<(Vector3<f64>, Point3<f64>)>,
    /// Robust residual scale found in the data, in units of the noise model's σ (≥ 1;
    /// well above 1 means the lidar is noisier than `FindOptions::noise` says).
    pub residual_scale: f64,
    /// Range noise σ_ρ (normal incidence) the finder worked with: the noise model's, or
    /// the one estimated from the scans when that is larger.
    pub range_sigma_mm: f64,
}

impl SphereDetection {
    /// The solvers' input: the stops with at least 3 sphere points (enough for a circle;
    /// fewer are grazing slices near the ball's poles), with `stop_index` and `travel_mm`.
    pub fn stop_points(&self) -> Vec<StopPoints> {
        self.stops
            .iter()
            .filter(|s| s.points_mm.len() >= 3)
            .map(|s| StopPoints {
                stop_index: s.stop_index,
                travel_mm: s.travel_mm,
                points_mm: s.points_mm.clone(),
            })
            .collect()
    }

    /// Number of stops with at least 3 sphere points.
    pub fn stops_found(&self) -> usize {
        self.stops.iter().filter(|s| s.points_mm.len() >= 3).count()
    }
}

/// Why the sphere could not be found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FindError {
    /// The sphere radius is not a positive finite number.
    #[error("sphere radius must be a positive number of mm, got {0}")]
    InvalidRadius(f64),
    /// The session has no stops.
    #[error("the session has no stops")]
    NoStops,
    /// A stop's rail position is not finite.
    #[error("stop {stop}: rail position {rail_mm} is not a finite number")]
    InvalidRail {
        /// Index of the stop.
        stop: usize,
        /// The offending value.
        rail_mm: f64,
    },
    /// The region of interest is invalid.
    #[error("invalid region of interest: {0}")]
    InvalidRoi(#[source] RoiParseError),
    /// No object consistent with one sphere was seen.
    #[error("no sphere found: {0}")]
    NoSphere(String),
    /// The sphere was found at too few stops.
    #[error("the sphere was found at only {found} stop(s), at least {needed} are needed: {detail}")]
    TooFewStops {
        /// Stops where it was found.
        found: usize,
        /// Stops needed.
        needed: usize,
        /// What was seen.
        detail: String,
    },
}

/// How scans are split into segments and which segments' circles may be the ball, for a
/// range noise `sigma` (mm).
pub(crate) fn search_params(
    radius_mm: f64,
    sigma: f64,
    opts: &FindOptions,
) -> (SegmentParams, CandidateLimits) {
    let seg_params = SegmentParams {
        lambda_rad: opts.breakpoint_lambda_deg.clamp(1.0, 45.0).to_radians(),
        sigma_range_mm: sigma,
        max_dropouts: opts.max_dropouts,
    };
    let limits = CandidateLimits {
        min_points: opts.min_segment_points.max(3),
        max_radius_mm: radius_mm * (1.0 + opts.radius_tolerance.max(0.0)) + 3.0 * sigma,
        max_rms_mm: 3.0 * sigma,
    };
    (seg_params, limits)
}

/// Finds the sphere's returns at every stop (see the module docs).
///
/// `stops` are the session's stops in order; d_k = `rail_mm[k] − rail_mm[0]`.
///
/// # Errors
/// Invalid radius, ROI or rail positions; no sphere-like object consistent across
/// `min_stops` stops; the sphere found at fewer than `min_stops` stops after re-selection.
pub fn find_sphere(
    stops: &[Stop],
    radius_mm: f64,
    rail_toward: RailToward,
    opts: &FindOptions,
) -> Result<SphereDetection, FindError> {
    if !(radius_mm.is_finite() && radius_mm > 0.0) {
        return Err(FindError::InvalidRadius(radius_mm));
    }
    let Some(first) = stops.first() else {
        return Err(FindError::NoStops);
    };
    if let Some(roi) = &opts.roi {
        roi.validate().map_err(FindError::InvalidRoi)?;
    }
    for (k, s) in stops.iter().enumerate() {
        if !s.rail_mm.is_finite() {
            return Err(FindError::InvalidRail {
                stop: k,
                rail_mm: s.rail_mm,
            });
        }
    }
    let travel: Vec<f64> = stops.iter().map(|s| s.rail_mm - first.rail_mm).collect();
    let model_sigma = opts.noise.range_sigma_mm(1.0).max(1e-6);
    let min_stops = opts.min_stops.max(3);

    // 1. Prepare every scan; estimate the range noise from the data (floored by the
    // model) so a lidar noisier than configured is not mistaken for clutter.
    let mut prepared: Vec<Vec<PreparedScan>> = Vec::with_capacity(stops.len());
    let mut rejections: Vec<Rejections> = vec![Rejections::default(); stops.len()];
    let mut scratch = Vec::new();
    for (k, stop) in stops.iter().enumerate() {
        let mut list = Vec::with_capacity(stop.scans.len());
        for (s, scan) in stop.scans.iter().enumerate() {
            let (prep, counts) = prepare_scan(scan, s, opts.roi.as_ref(), &mut scratch);
            rejections[k].invalid += counts.invalid;
            rejections[k].outside_roi += counts.outside_roi;
            list.push(prep);
        }
        prepared.push(list);
    }
    let all_scans: Vec<&PreparedScan> = prepared.iter().flatten().collect();
    let data_sigma =
        segment::estimate_range_sigma_mm(&all_scans, 0.1 * radius_mm).filter(|s| s.is_finite());
    let sigma = data_sigma.map_or(model_sigma, |s| s.max(model_sigma));
    let noise = if sigma > model_sigma {
        RangeNoise {
            sigma_mm: (sigma * sigma - opts.noise.quantisation_mm.powi(2) / 12.0)
                .max(0.0)
                .sqrt(),
            ..opts.noise
        }
    } else {
        opts.noise
    };

    // Segment every scan and keep the sphere-like circles.
    let (seg_params, limits) = search_params(radius_mm, sigma, opts);
    let mut cands: Vec<Candidate> = Vec::new();
    let mut stats = CandidateStats::default();
    for (k, list) in prepared.iter().enumerate() {
        for prep in list {
            for seg in segment::segment(prep, &seg_params) {
                if let Some(c) =
                    candidate_from_segment(prep, &seg, k, travel[k], &limits, &mut stats)
                {
                    cands.push(c);
                }
            }
        }
    }
    let mut warnings = Vec::new();
    let empty: Vec<usize> = (0..stops.len())
        .filter(|&k| prepared[k].iter().all(|p| p.len() == 0))
        .collect();
    if !empty.is_empty() {
        warnings.push(format!(
            "{} stop(s) have no valid returns{}: {}",
            empty.len(),
            if opts.roi.is_some() {
                " inside the region of interest"
            } else {
                ""
            },
            list_indices(&empty)
        ));
    }

    // 2-3. Consistency across stops.
    let described = describe_candidates(&cands, &stats, stops.len(), limits.max_radius_mm);
    if cands.is_empty() {
        return Err(FindError::NoSphere(described));
    }
    let consensus_params = ConsensusParams {
        radius_mm,
        vz_sign: rail_toward.sign(),
        max_vxy: opts.max_tilt_deg.clamp(0.0, 89.0).to_radians().sin(),
        tolerance_mm: (6.0 * sigma).max(0.04 * radius_mm),
        min_pair_travel_mm: (0.02 * radius_mm).max(4.0 * sigma).max(1e-3),
        sigma_radius_mm: 0.5 * sigma,
        max_hypotheses: opts.max_hypotheses.max(50),
        seed: CONSENSUS_SEED,
    };
    let obs: Vec<CircleObs> = cands
        .iter()
        .map(|c| CircleObs {
            travel_mm: c.travel_mm,
            center: c.circle.center_mm,
            radius_mm: c.circle.radius_mm,
        })
        .collect();
    let cand_stop: Vec<usize> = cands.iter().map(|c| c.stop).collect();
    let free_space_margin_mm = 2.0 * consensus_params.tolerance_mm;
    let contradicted = |h: &Hypothesis, limit: usize, inliers: &[Option<usize>]| {
        select::contradicted_stops_up_to(
            &prepared,
            &travel,
            h,
            radius_mm,
            free_space_margin_mm,
            limit,
            |k| inliers.get(k).is_some_and(Option::is_some),
        )
    };
    let Some(mut cons) = consensus(
        &obs,
        &cand_stop,
        stops.len(),
        &consensus_params,
        0,
        &contradicted,
    ) else {
        return Err(FindError::NoSphere(format!(
            "{described}; no two of them at different rail positions fit one sphere of radius \
             {radius_mm} mm"
        )));
    };
    // A second object consistent with a sphere of the same radius (another ball?): the
    // one with more support is taken, with a warning. Found before the acceptance test,
    // so that it is not mistaken for chance alignments of clutter.
    let related_to = |h: &Hypothesis, o: &CircleObs| {
        candidates::circle_error_mm(h, o, radius_mm) <= 2.0 * consensus_params.tolerance_mm
    };
    let taken: Vec<bool> = obs
        .iter()
        .map(|o| related_to(&cons.hypothesis, o))
        .collect();
    // The chance statistics look only at draws unrelated to the ball (and to a rival,
    // which is unrelated to the ball as well).
    candidates::resolve_chance(
        &mut cons.draws,
        &obs,
        &cand_stop,
        stops.len(),
        &consensus_params,
        &taken,
    );
    let rest: Vec<usize> = (0..cands.len()).filter(|&i| !taken[i]).collect();
    let rest_obs: Vec<CircleObs> = rest.iter().map(|&i| obs[i]).collect();
    let rest_stop: Vec<usize> = rest.iter().map(|&i| cand_stop[i]).collect();
    // The rival matters to the acceptance test below only through the chance alignments
    // it removes, which cannot matter when the ball beats every alignment of the rest by 2
    // stops; then it matters only when seen at half the ball's stops (the warning), and
    // the search need only be sure to have drawn such a one.
    let interest = if cons.stops >= candidates::chance_ceiling(&cons.draws, &taken) + 2 {
        cons.stops.div_ceil(2)
    } else {
        0
    };
    let rival = consensus(
        &rest_obs,
        &rest_stop,
        stops.len(),
        &consensus_params,
        interest,
        &contradicted,
    )
    .filter(|r| {
        !r.flat
            && r.stops >= min_stops
            && r.distinct_travel >= 2
            && r.contradicted < r.stops
            && (r.hypothesis.center - cons.hypothesis.center).norm() > radius_mm
    });
    let related: Vec<bool> = obs
        .iter()
        .zip(&taken)
        .map(|(o, &t)| t || rival.as_ref().is_some_and(|r| related_to(&r.hypothesis, o)))
        .collect();
    // In dense clutter, minimal hypotheses from unrelated candidates line up at a few stops
    // by chance; the sphere must clearly beat that (by 2 stops) as well as `min_stops`.
    let chance = candidates::chance_support(&cons.draws, &related).unwrap_or(0);
    let rival_warning = rival
        .filter(|r| r.stops >= chance + 2 && 2 * r.stops >= cons.stops)
        .map(|r| {
            let c = r.hypothesis.center;
            format!(
                "a second sphere-like object of radius about {radius_mm} mm is consistent across \
             {} stop(s) near ({:.0}, {:.0}, {:.0}) mm; the one seen at {} stop(s) was taken \
             (set a region of interest to choose)",
                r.stops, c.x, c.y, c.z, cons.stops
            )
        });
    if cons.stops < min_stops
        || cons.stops < chance + 2
        || cons.distinct_travel < 2
        || cons.contradicted >= cons.stops
    {
        let mut radii: Vec<f64> = cons
            .inlier_of_stop
            .iter()
            .flatten()
            .map(|&i| cands[i].circle.radius_mm)
            .collect();
        radii.sort_by(f64::total_cmp);
        let median = radii.get(radii.len() / 2).copied().unwrap_or(f64::NAN);
        let mut best = format!(
            "circles of median radius {median:.1} mm at {} stop(s) ({} rail position(s))",
            cons.stops, cons.distinct_travel
        );
        if cons.stops < chance + 2 {
            write!(
                best,
                ", no better than chance alignments of the clutter ({chance} stop(s))"
            )
            .ok(); // Writing to a String cannot fail.
        }
        if cons.contradicted > 0 {
            write!(
                best,
                ", but at {} stop(s) the scans see through where that sphere would be",
                cons.contradicted
            )
            .ok(); // Writing to a String cannot fail.
        }
        return Err(FindError::NoSphere(format!(
            "nothing consistent with one sphere of radius {radius_mm} mm across >= {min_stops} \
             stops; best: {best}; {described}"
        )));
    }

    // A pole of another radius can match the known-radius profile at a few stops; the
    // sphere's slices must show the profile's variation, not a constant radius.
    let inlier_obs: Vec<CircleObs> = cons
        .inlier_of_stop
        .iter()
        .flatten()
        .map(|&i| obs[i])
        .collect();
    let (_, rss_sphere, rss_const) = candidates::profile_is_flat(
        &cons.hypothesis,
        inlier_obs.iter(),
        radius_mm,
        consensus_params.sigma_radius_mm,
    );
    if cons.flat {
        let n = inlier_obs.len().max(1) as f64;
        let mean = inlier_obs.iter().map(|o| o.radius_mm).sum::<f64>() / n;
        return Err(FindError::NoSphere(format!(
            "the best candidate, circles at {} stop(s) of mean radius {mean:.1} mm, keeps a \
             nearly constant radius (rms spread {:.2} mm against {:.2} mm about a sphere's \
             profile of radius {radius_mm} mm): a pole or cylinder, not the sphere (more rail \
             travel or a region of interest would tell); {described}",
            inlier_obs.len(),
            (rss_const / n).sqrt(),
            (rss_sphere / n).sqrt(),
        )));
    }

    // 4. Preliminary fit on the consistent candidates, then re-select and refit.
    let mut select_params = SelectParams {
        radius_mm,
        noise,
        gate_sigmas: opts.gate_sigmas.max(1.0),
        silhouette_cos: opts.silhouette_cos.clamp(0.0, 1.0),
        lambda_rad: seg_params.lambda_rad,
    };
    let mut hyp = cons.hypothesis;
    let seed_points: Vec<StopPoints> = cons
        .inlier_of_stop
        .iter()
        .enumerate()
        .filter_map(|(k, i)| {
            i.map(|i| StopPoints {
                stop_index: k,
                travel_mm: travel[k],
                points_mm: cands[i].points.clone(),
            })
        })
        .collect();
    let surface_tolerance = opts.radius_tolerance.max(0.0);
    let mut fits = None;
    if let Some((h, r)) = preliminary_fit(
        &seed_points,
        hyp,
        &consensus_params,
        &noise,
        rail_toward,
        surface_tolerance,
        &mut fits,
    ) {
        hyp = h;
        select_params.radius_mm = r;
    }
    let mut selection: Selection = reselect(&prepared, &travel, &hyp, &select_params);
    for _ in 0..opts.refinements {
        let pts = selection_points(&prepared, &travel, &selection);
        match preliminary_fit(
            &pts,
            hyp,
            &consensus_params,
            &noise,
            rail_toward,
            surface_tolerance,
            &mut fits,
        ) {
            // The same sphere again (the same returns were selected): re-selecting would
            // select them again, and so would every later round.
            Some((h, r)) if h == hyp && r == select_params.radius_mm => break,
            Some((h, r)) => {
                hyp = h;
                select_params.radius_mm = r;
            }
            None => break,
        }
        selection = reselect(&prepared, &travel, &hyp, &select_params);
    }
    let surface_radius_mm = select_params.radius_mm;

    // 5. Report.
    let mut out = Vec::with_capacity(stops.len());
    for (k, sel) in selection.stops.iter().enumerate() {
        let points_mm = chosen_points(&prepared[k], &sel.chosen);
        let returns: Vec<(usize, usize)> = sel
            .chosen
            .iter()
            .map(|&(s, pos)| (prepared[k][s].scan_index, prepared[k][s].index(pos)))
            .collect();
        let circle = if points_mm.len() >= 3 {
            fit_circle(&points_mm).ok()
        } else {
            None
        };
        let mut rejected = rejections[k];
        rejected.background = sel.background;
        rejected.residual_gate = sel.residual_gate;
        rejected.silhouette = sel.silhouette;
        let h_k = hyp.center_at(travel[k]).z;
        let note = if prepared[k].iter().all(|p| p.len() == 0) {
            Some("no valid returns".to_string())
        } else if h_k.abs() >= surface_radius_mm {
            Some(format!(
                "the scan plane misses the sphere here (|h| = {:.1} mm >= r = {:.1} mm)",
                h_k.abs(),
                surface_radius_mm
            ))
        } else if points_mm.len() < 3 {
            Some(format!(
                "only {} sphere return(s) (predicted slice radius {:.1} mm)",
                points_mm.len(),
                (surface_radius_mm * surface_radius_mm - h_k * h_k)
                    .max(0.0)
                    .sqrt()
            ))
        } else if circle.is_none() {
            Some("the selected points are degenerate for a circle fit".to_string())
        } else {
            None
        };
        out.push(StopDetection {
            stop_index: k,
            travel_mm: travel[k],
            points_mm,
            returns,
            circle,
            rejected,
            note,
        });
    }
    let detection = SphereDetection {
        stops: out,
        warnings,
        preliminary: Some((hyp.direction, hyp.center)),
        residual_scale: selection.scale,
        range_sigma_mm: sigma,
    };
    let found = detection.stops_found();
    if found < min_stops {
        return Err(FindError::TooFewStops {
            found,
            needed: min_stops,
            detail: format!(
                "the consistent object was seen at {} stop(s) before re-selection",
                cons.stops
            ),
        });
    }
    let mut detection = detection;
    detection.warnings.extend(rival_warning);
    let contradicting = select::contradicted_stops(
        &prepared,
        &travel,
        &hyp,
        surface_radius_mm,
        free_space_margin_mm,
    );
    if contradicting > 0 {
        detection.warnings.push(format!(
            "at {contradicting} stop(s) the scans see through where the fitted sphere would be: \
             check the detection"
        ));
    }
    if sigma > 1.5 * model_sigma {
        detection.warnings.push(format!(
            "the scans' range noise (about {sigma:.2} mm) is above the noise model's \
             ({model_sigma:.2} mm); the finder used the larger"
        ));
    }
    if selection.scale > 2.0 {
        detection.warnings.push(format!(
            "the sphere's residuals are {:.1}x the noise model's sigma: is the noise \
             setting right?",
            selection.scale
        ));
    }
    let missing: Vec<usize> = detection
        .stops
        .iter()
        .filter(|s| s.points_mm.len() < 3 && s.note.as_deref() != Some("no valid returns"))
        .map(|s| s.stop_index)
        .collect();
    if !missing.is_empty() {
        detection.warnings.push(format!(
            "no sphere (fewer than 3 returns) at {} stop(s): {}",
            missing.len(),
            list_indices(&missing)
        ));
    }
    Ok(detection)
}

/// Every selected point, grouped per stop, as the solvers take them.
fn selection_points(
    prepared: &[Vec<PreparedScan<'_>>],
    travel: &[f64],
    sel: &Selection,
) -> Vec<StopPoints> {
    sel.stops
        .iter()
        .enumerate()
        .filter(|(_, s)| !s.chosen.is_empty())
        .map(|(k, s)| StopPoints {
            stop_index: k,
            travel_mm: travel[k],
            points_mm: chosen_points(&prepared[k], &s.chosen),
        })
        .collect()
}

/// The joint fits of one set of preliminary points, kept so that a round of re-selection
/// that selects the same returns again (most rounds, once the selection has settled) does
/// not solve them again: only the choice between them, which depends on the current
/// hypothesis, is made again.
struct PreliminaryFits {
    /// The (thinned) points they were fitted to.
    points: Vec<StopPoints>,
    /// The fit with the known radius; `None` when it failed.
    fixed: Option<RailSphere>,
    /// The fit with the radius free, once asked for; `None` inside when it failed.
    free: Option<Option<RailSphere>>,
    /// The free fit of the points before, to start this one's from.
    last_free: Option<RailSphere>,
}

/// Preliminary sphere from stops' points, and the radius of the surface to select on:
/// the joint solver (closed-form start, Levenberg-Marquardt, Huber loss at 2 σ so a stray
/// return cannot drag it) with the known radius, then with the radius free; the free
/// surface is used when its radius is within `radius_tolerance` of the known one (a
/// ball's label is rarely exact, and a wrong radius pushes its silhouette returns out of
/// the gate). If the solver fails, the per-stop circles' least-squares track and radius
/// profile of the consistency step. Fits that swing the direction by more than 10° from
/// `current` are refused. `fits` keeps the solver's fits of the last points given.
fn preliminary_fit(
    stops: &[StopPoints],
    current: Hypothesis,
    params: &ConsensusParams,
    noise: &RangeNoise,
    rail_toward: RailToward,
    radius_tolerance: f64,
    fits: &mut Option<PreliminaryFits>,
) -> Option<(Hypothesis, f64)> {
    let sigma = noise.range_sigma_mm(1.0).max(1e-6);
    // The preliminary sphere only has to be good to a fraction of the gate: thin dense
    // sessions to about PRELIMINARY_POINTS points (every n-th return of each stop).
    let total: usize = stops.iter().map(|s| s.points_mm.len()).sum();
    let stride = total.div_ceil(PRELIMINARY_POINTS).max(1);
    let usable: Vec<StopPoints> = stops
        .iter()
        .filter(|s| s.points_mm.len() >= 3)
        .map(|s| {
            let k = stride.min(s.points_mm.len() / 3).max(1);
            StopPoints {
                stop_index: s.stop_index,
                travel_mm: s.travel_mm,
                points_mm: s.points_mm.iter().step_by(k).copied().collect(),
            }
        })
        .collect();
    let known = params.radius_mm;
    let accept = |sol: &RailSphere| -> Option<(Hypothesis, f64)> {
        let h = Hypothesis {
            center: sol.center_mm,
            direction: sol.direction,
        };
        let finite = h
            .center
            .coords
            .iter()
            .chain(h.direction.iter())
            .chain(std::iter::once(&sol.radius_mm))
            .all(|x| x.is_finite());
        // A fit that swings the rail direction far from the consistency step's has locked
        // onto something else (a few grazing slices admit odd spheres).
        let swing = h.direction.angle(&current.direction);
        (finite && h.direction.xy().norm() <= params.max_vxy && swing <= MAX_PRELIMINARY_SWING_RAD)
            .then_some((h, sol.radius_mm))
    };
    let joint_opts = JointOptions {
        loss: Loss::Huber {
            scale_mm: 2.0 * sigma,
        },
        rail_toward,
        max_iterations: 30,
        tolerances: joint::Tolerances {
            step_sigma: PRELIMINARY_STEP_SIGMA,
            ..joint::Tolerances::default()
        },
        ..JointOptions::with_radius(known)
    };
    let fits = match fits {
        Some(f) if f.points == usable => f,
        _ => {
            // The last points' fits start these: the points differ in a few returns.
            let last = fits.take();
            let warm = last.as_ref().and_then(|f| f.fixed.as_ref());
            let fixed = joint::fit(&usable, warm, &joint_opts).ok();
            fits.insert(PreliminaryFits {
                fixed,
                free: None,
                last_free: last.and_then(|f| f.free.flatten()),
                points: usable,
            })
        }
    };
    let fixed = fits.fixed.as_ref().and_then(accept);
    if let Some((h_fixed, _)) = fixed {
        let free_opts = JointOptions {
            free_radius: true,
            ..joint_opts
        };
        let points = &fits.points;
        // Started from the last points' free fit, else from this fixed one.
        let warm = fits.last_free.as_ref().or(fits.fixed.as_ref());
        let free = fits
            .free
            .get_or_insert_with(|| joint::fit(points, warm, &free_opts).ok())
            .as_ref()
            .and_then(accept);
        if let Some((h, r)) = free
            && (r - known).abs() <= radius_tolerance * known
            && h.direction.angle(&h_fixed.direction) <= MAX_PRELIMINARY_SWING_RAD
        {
            return Some((h, r));
        }
        return fixed;
    }
    let obs: Vec<CircleObs> = fits
        .points
        .iter()
        .filter(|s| s.points_mm.len() >= 5)
        .filter_map(|s| {
            let fit = fit_circle(&s.points_mm).ok()?;
            Some(CircleObs {
                travel_mm: s.travel_mm,
                center: fit.circle.center_mm,
                radius_mm: fit.circle.radius_mm,
            })
        })
        .collect();
    if obs.len() < 3 {
        return None;
    }
    fit_hypothesis(&obs, params, Some(current.center.z)).map(|h| (h, known))
}

fn list_indices(v: &[usize]) -> String {
    let mut s = String::new();
    for (i, k) in v.iter().take(12).enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        write!(s, "{k}").ok(); // Writing to a String cannot fail.
    }
    if v.len() > 12 {
        write!(s, ", ... ({} more)", v.len() - 12).ok(); // Writing to a String cannot fail.
    }
    s
}

/// A one-line account of the candidates seen, for error messages.
fn describe_candidates(
    cands: &[Candidate],
    stats: &CandidateStats,
    stop_count: usize,
    max_radius_mm: f64,
) -> String {
    let mut s = format!(
        "{} circle candidate(s) of radius <= {max_radius_mm:.0} mm in {} of {stop_count} stops \
         ({} segments examined: {} wider than the ball, {} too large a radius",
        cands.len(),
        {
            let mut st: Vec<usize> = cands.iter().map(|c| c.stop).collect();
            st.dedup();
            st.len()
        },
        stats.segments,
        stats.too_wide,
        stats.too_large,
    );
    if let Some(r) = stats.smallest_rejected_radius_mm {
        write!(s, " (smallest {r:.0} mm)").ok(); // Writing to a String cannot fail.
    }
    write!(s, ", {} concave, {} not round)", stats.concave, stats.rough).ok(); // Writing to a String cannot fail.
    if !cands.is_empty() {
        let mut radii: Vec<f64> = cands.iter().map(|c| c.circle.radius_mm).collect();
        radii.sort_by(f64::total_cmp);
        write!(
            s,
            "; median candidate radius {:.1} mm",
            radii[radii.len() / 2]
        )
        .ok(); // Writing to a String cannot fail.
    }
    s
}
