//! The guided calibration's checklist before a capture: what the workbench knows about the
//! rig ([`RigFacts`]) turned into an ordered list of [`Item`]s, each done, waiting or a
//! problem, with its figures and, when not done, what to do in plain words. Pure logic
//! (recomputed every frame from the live state), plus [`checklist_ui`] to draw a list.
//!
//! # Where the equator is, from the live ball
//! A scan plane at distance h from the centre of a ball of radius R cuts it in a circle of
//! radius ρ = √(R² − h²). The plane moves along the rail: at rail position r it is
//! h = (e − r)·v_z from the centre, e the rail position of the equator (the plane through
//! the centre) and v_z the rail direction's component along the plane's normal. The
//! planner assumes v_z = 1 (no tilt, [`crate::solver::planner::PlanSpec::tilt_deg`] = 0) and
//! so does this module: a tilt t scales every offset by cos t (0.4 % at 5°).
//!
//! - One slice (rail r, circle ρ) gives |e − r| = d = √(R² − ρ²): the equator is at r − d
//!   or r + d, and one slice cannot tell which ([`Equator::EitherSide`]).
//! - Slices at several rail positions settle it. Expanding R² − ρ_k² = (e − r_k)² gives
//!   ρ_k² + r_k² = 2e·r_k + (R² − e²), a straight line in r_k whose slope is 2e: the least
//!   squares line through the points (r_k, ρ_k² + r_k²) gives e in closed form, and its
//!   residuals give e's standard error σ_e. That needs three rail positions (two leave no
//!   residual to judge the fit by). The side is settled when the two candidates of the
//!   newest slice, 2d apart, are more than 2σ_e from the other
//!   ([`Equator::Found`]); otherwise the answer stays "either side". This is the "slice
//!   grows or shrinks as the rail moves" argument made quantitative: ρ grows toward the
//!   equator.
//!
//! The planner's ball distance is the in-plane range to the circle's centre (the ball
//! centre's projection on the plane, at v_z = 1): [`planner_inputs`].
//!
//! # Thresholds
//! - A ball slice is whatever [`live_circles`](crate::solver::sphere_find::live_circles)
//!   accepts with the default [`FindOptions`]: at least `min_segment_points` returns, a
//!   radius at most the ball's (plus `radius_tolerance`), residuals within 3σ of the noise,
//!   convex toward the lidar. The sphere finder has no minimum arc, so neither has this
//!   list: the arc is shown, not judged.
//! - The plan must give the finder at least [`FindOptions::min_stops`] stops whose plane
//!   cuts the ball, with stops on both sides of the equator (the planner's advice: from
//!   near one pole through the equator to the other).
//! - Checksum failures: [`MAX_CHECKSUM_FAILURE_FRACTION`].

use crate::i18n::tr;
use egui::{Color32, RichText, Ui};

use crate::device::rail::{RailState, TravelLimits};
use crate::device::sequencer::CapturePlan;
use crate::device::source::LidarHealth;
use crate::solver::circle::{Circle, arc_coverage_deg};
use crate::solver::planner::PlanPrediction;
use crate::solver::sphere_find::{FindOptions, LiveCircle};

/// The largest fraction of the lidar's frames that may fail their checksum for the link to
/// count as healthy: 1 %. A lost frame drops a run of returns longer than the sphere
/// finder tolerates inside an arc ([`FindOptions::max_dropouts`]), so a frame lost while
/// the beam crosses the ball splits that revolution's slice. The ball spans one or two of
/// a revolution's frames at calibration distances, so a fraction p of lost frames spoils
/// about 2p of the revolutions; at 1 % the paper's 35-stop capture expects fewer than one
/// spoiled stop (35 × 2 × 0.01 = 0.7).
pub const MAX_CHECKSUM_FAILURE_FRACTION: f64 = 0.01;
/// Checksum failures forgiven whatever the fraction: a decoder that starts listening in
/// the middle of a frame fails that one frame once.
pub const FORGIVEN_CHECKSUM_FAILURES: u64 = 1;
/// Rail positions closer than this are one position, mm: a standing rail's reports move by
/// the controller's resolution (GRBL reports 0.001 mm).
pub const SAME_POSITION_MM: f64 = 0.05;
/// An equator pinned within this (2σ of the fit) is found even when the newest slice is too
/// near it to tell its two sides apart, mm: the planner's cone barely moves over a few mm of
/// equator, and the Guide predicts again only when the equator moves further (5 mm).
pub const SIDE_IRRELEVANT_MM: f64 = 5.0;
/// Slices kept by a [`BallTrack`] (the newest; one per rail position).
pub const MAX_SLICES: usize = 64;

/// The ball's slice seen at one rail position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BallSlice {
    /// Where the rail stood, mm.
    pub rail_mm: f64,
    /// The slice's circle in the lidar plane.
    pub circle: Circle,
    /// Returns on it.
    pub points: usize,
    /// Its arc seen from the circle's centre, degrees.
    pub arc_deg: f64,
}

impl BallSlice {
    /// The slice of a live circle seen with the rail at `rail_mm`.
    #[must_use]
    pub fn from_live(rail_mm: f64, live: &LiveCircle) -> Self {
        Self {
            rail_mm,
            circle: live.circle,
            points: live.points_mm.len(),
            arc_deg: arc_coverage_deg(&live.points_mm, &live.circle.center_mm),
        }
    }

    /// The in-plane range from the lidar to the circle's centre, mm.
    #[must_use]
    pub fn distance_mm(&self) -> f64 {
        self.circle.center_mm.coords.norm()
    }

    /// |e − r|: how far the equator is from this slice's rail position, mm (0 when the
    /// slice is as large as the ball or larger, as noise or a loose label can make it).
    #[must_use]
    pub fn equator_offset_mm(&self, radius_mm: f64) -> f64 {
        let rho = self.circle.radius_mm;
        (radius_mm * radius_mm - rho * rho).max(0.0).sqrt()
    }
}

/// The ball's slices at the rail positions seen so far, the newest per position. Push only
/// slices seen with the rail standing still: a moving rail's reported position and the
/// revolution's returns are not at one place.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BallTrack {
    slices: Vec<BallSlice>,
}

impl BallTrack {
    /// Takes a slice: it replaces one at the same position ([`SAME_POSITION_MM`]); beyond
    /// [`MAX_SLICES`] positions the oldest is forgotten. Non-finite slices are ignored.
    pub fn push(&mut self, slice: BallSlice) {
        if !(slice.rail_mm.is_finite()
            && slice.circle.radius_mm.is_finite()
            && slice.circle.center_mm.iter().all(|v| v.is_finite()))
        {
            return;
        }
        self.slices
            .retain(|s| (s.rail_mm - slice.rail_mm).abs() >= SAME_POSITION_MM);
        self.slices.push(slice);
        if self.slices.len() > MAX_SLICES {
            self.slices.remove(0);
        }
    }

    /// The slices, oldest first.
    #[must_use]
    pub fn slices(&self) -> &[BallSlice] {
        &self.slices
    }

    /// The newest slice.
    #[must_use]
    pub fn newest(&self) -> Option<&BallSlice> {
        self.slices.last()
    }

    /// Forgets every slice (the ball or the lidar moved, the radius changed).
    pub fn clear(&mut self) {
        self.slices.clear();
    }

    /// Where the equator is, from the slices (module docs).
    #[must_use]
    pub fn equator(&self, radius_mm: f64) -> Equator {
        equator_from_slices(&self.slices, radius_mm)
    }
}

/// The rail position of the ball's equator, as far as the slices tell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Equator {
    /// No slice of the ball yet.
    Unknown,
    /// At `rail_mm − offset_mm` or `rail_mm + offset_mm`: one side or the other of the
    /// newest slice, not yet known which.
    EitherSide {
        /// The newest slice's rail position, mm.
        rail_mm: f64,
        /// |e − r|, mm.
        offset_mm: f64,
    },
    /// Settled by slices at several rail positions.
    Found {
        /// The equator's rail position, mm.
        rail_mm: f64,
        /// Its standard error from the fit's residuals, mm.
        sigma_mm: f64,
        /// Rail positions the fit used.
        positions: usize,
    },
}

impl Equator {
    /// The rail positions the equator may be at: none, two, or one.
    #[must_use]
    pub fn candidates_mm(&self) -> Vec<f64> {
        match *self {
            Equator::Unknown => Vec::new(),
            Equator::EitherSide { rail_mm, offset_mm } => {
                vec![rail_mm - offset_mm, rail_mm + offset_mm]
            }
            Equator::Found { rail_mm, .. } => vec![rail_mm],
        }
    }
}

/// The least-squares equator of slices at distinct rail positions (module docs): `(e, σ_e)`,
/// `None` for fewer than three positions or a degenerate fit.
#[must_use]
pub fn fit_equator_mm(slices: &[BallSlice]) -> Option<(f64, f64)> {
    let n = slices.len();
    if n < 3 {
        return None;
    }
    let nf = n as f64;
    let y = |s: &BallSlice| s.circle.radius_mm.powi(2) + s.rail_mm.powi(2);
    let r_mean = slices.iter().map(|s| s.rail_mm).sum::<f64>() / nf;
    let y_mean = slices.iter().map(y).sum::<f64>() / nf;
    let sxx: f64 = slices.iter().map(|s| (s.rail_mm - r_mean).powi(2)).sum();
    if sxx.is_nan() || sxx <= 0.0 {
        return None;
    }
    let sxy: f64 = slices
        .iter()
        .map(|s| (s.rail_mm - r_mean) * (y(s) - y_mean))
        .sum();
    let slope = sxy / sxx;
    let intercept = y_mean - slope * r_mean;
    let rss: f64 = slices
        .iter()
        .map(|s| (y(s) - intercept - slope * s.rail_mm).powi(2))
        .sum();
    let slope_sigma = (rss / (nf - 2.0) / sxx).sqrt();
    let e = 0.5 * slope;
    (e.is_finite() && slope_sigma.is_finite()).then_some((e, 0.5 * slope_sigma))
}

/// Where the equator is from `slices` (at distinct rail positions, the newest last) of a
/// ball of radius `radius_mm` (module docs).
#[must_use]
pub fn equator_from_slices(slices: &[BallSlice], radius_mm: f64) -> Equator {
    let Some(newest) = slices.last() else {
        return Equator::Unknown;
    };
    let offset_mm = newest.equator_offset_mm(radius_mm);
    let either = Equator::EitherSide {
        rail_mm: newest.rail_mm,
        offset_mm,
    };
    match fit_equator_mm(slices) {
        // The candidates are 2d apart: the fit picks one when it is within 2σ of one and
        // further than that from the other. With the newest slice at the equator (d near
        // 0) the two candidates are one place, and a fit pinned within
        // [`SIDE_IRRELEVANT_MM`] is found whatever side it is on.
        Some((e, sigma)) if 2.0 * sigma < offset_mm.max(SIDE_IRRELEVANT_MM) => Equator::Found {
            rail_mm: e,
            sigma_mm: sigma,
            positions: slices.len(),
        },
        _ => either,
    }
}

/// The planner's inputs read off the live ball.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerInputs {
    /// In-plane range from the lidar to the ball's centre, mm
    /// ([`crate::solver::planner::PlanSpec::distance_mm`]).
    pub distance_mm: f64,
    /// The equator ([`crate::solver::planner::PlanSpec::equator_rail_mm`]): the planner
    /// takes one position, so for [`Equator::EitherSide`] predict for both candidates (or
    /// wait until the rail has moved).
    pub equator: Equator,
}

/// The planner's inputs from the slices seen so far; `None` before the ball is seen.
#[must_use]
pub fn planner_inputs(track: &BallTrack, radius_mm: f64) -> Option<PlannerInputs> {
    let newest = track.newest()?;
    Some(PlannerInputs {
        distance_mm: newest.distance_mm(),
        equator: track.equator(radius_mm),
    })
}

/// Where an item stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ItemState {
    /// Checked and fine.
    Done,
    /// Not known yet, or under way (connecting, moving, predicting).
    Waiting,
    /// Needs the operator.
    Problem,
}

/// Which check an item is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ItemKind {
    /// The lidar's link and rate.
    Lidar,
    /// The rail's state and travel.
    Rail,
    /// The ball in the live scan.
    Ball,
    /// The planned stops against the ball's equator.
    Equator,
    /// The planner's predicted cone for the plan.
    Prediction,
}

/// One line of the checklist.
#[derive(Debug, Clone, PartialEq)]
pub struct Item {
    /// Which check.
    pub kind: ItemKind,
    /// Where it stands.
    pub state: ItemState,
    /// A short title.
    pub title: String,
    /// The figures behind the state ("11.8 rev/s, 0 checksum failures").
    pub figures: String,
    /// What to do, in plain words, when not done.
    pub todo: Option<String>,
}

/// What the workbench knows about the rig, read every frame.
#[derive(Debug, Clone, Copy)]
pub struct RigFacts<'a> {
    /// The lidar's latest health figures (`None`: not connected).
    pub lidar: Option<&'a LidarHealth>,
    /// The rail's state and position (`None`: not connected).
    pub rail: Option<(RailState, Option<f64>)>,
    /// The rail's travel limits, when known.
    pub limits: Option<TravelLimits>,
    /// The ball's slices seen so far (the newest is the live one).
    pub track: &'a BallTrack,
    /// Whether the newest revolution shows the ball (the track keeps older slices).
    pub ball_in_view: bool,
    /// The ball's radius, mm.
    pub radius_mm: f64,
    /// The capture plan, or why the settings give none.
    pub plan: Result<&'a CapturePlan, &'a str>,
    /// The planner's prediction for the plan (`None`: not predicted yet).
    pub prediction: Option<Result<&'a PlanPrediction, &'a str>>,
    /// The cone the operator wants, degrees, if one is set.
    pub target_deg: Option<f64>,
}

/// The checklist, in the order to work through it.
#[must_use]
pub fn checklist(f: &RigFacts<'_>) -> Vec<Item> {
    vec![
        lidar_item(f.lidar),
        rail_item(f),
        ball_item(f),
        equator_item(f),
        prediction_item(f),
    ]
}

/// Whether every item is done.
#[must_use]
pub fn all_done(items: &[Item]) -> bool {
    items.iter().all(|i| i.state == ItemState::Done)
}

fn item(kind: ItemKind, state: ItemState, title: &str, figures: String) -> Item {
    Item {
        kind,
        state,
        title: title.to_owned(),
        figures,
        todo: None,
    }
}

fn with_todo(mut i: Item, todo: impl Into<String>) -> Item {
    i.todo = Some(todo.into());
    i
}

fn not_connected(kind: ItemKind, title: &str, todo: &str) -> Item {
    with_todo(
        item(kind, ItemState::Problem, title, tr!("not connected").into()),
        todo,
    )
}

/// Whether `h`'s checksum failures are within [`MAX_CHECKSUM_FAILURE_FRACTION`].
#[must_use]
pub fn checksums_healthy(h: &LidarHealth) -> bool {
    let failed = h.counters.checksum_failures;
    let frames = h.counters.frames_ok + failed;
    failed <= FORGIVEN_CHECKSUM_FAILURES
        || (failed as f64) <= MAX_CHECKSUM_FAILURE_FRACTION * frames as f64
}

fn lidar_item(h: Option<&LidarHealth>) -> Item {
    let title = tr!("Lidar healthy");
    let Some(h) = h else {
        return not_connected(
            ItemKind::Lidar,
            title,
            tr!("Connect the lidar in Connect (the simulated rig works without hardware)."),
        );
    };
    let figures = tr!(
        "{:.1} rev/s, {} of {} returns valid, {} checksum failures in {} frames, {} revolutions dropped",
        h.revolutions_per_s,
        h.valid_points_per_revolution,
        h.points_per_revolution,
        h.counters.checksum_failures,
        h.counters.frames_ok + h.counters.checksum_failures,
        h.dropped_revolutions
    );
    if h.revolutions_per_s.is_nan() || h.revolutions_per_s <= 0.0 {
        return with_todo(
            item(ItemKind::Lidar, ItemState::Waiting, title, figures),
            tr!("Waiting for revolutions: the lidar may still be spinning up."),
        );
    }
    if h.valid_points_per_revolution == 0 {
        return with_todo(
            item(ItemKind::Lidar, ItemState::Problem, title, figures),
            tr!("No return has a range: uncover the lidar and check that something is in range."),
        );
    }
    if !checksums_healthy(h) {
        return with_todo(
            item(ItemKind::Lidar, ItemState::Problem, title, figures),
            tr!(
                "More than 1 % of the frames fail their checksum: check the cable, the baud rate and the lidar model chosen in Connect."
            ),
        );
    }
    item(ItemKind::Lidar, ItemState::Done, title, figures)
}

fn rail_item(f: &RigFacts<'_>) -> Item {
    let title = tr!("Rail ready and within its travel");
    let limits_text = f.limits.map_or(String::new(), |l| {
        tr!(", travel {:.1} to {:.1} mm", l.min_mm, l.max_mm)
    });
    let Some((state, position)) = f.rail else {
        return not_connected(ItemKind::Rail, title, tr!("Connect the rail in Connect."));
    };
    let at = position.map_or(String::new(), |p| tr!(" at {p:.2} mm"));
    let figures = format!("{}{at}{limits_text}", super::words::rail_state(state));
    let waiting = |todo: &str| {
        with_todo(
            item(ItemKind::Rail, ItemState::Waiting, title, figures.clone()),
            todo,
        )
    };
    let problem = |todo: String| {
        with_todo(
            item(ItemKind::Rail, ItemState::Problem, title, figures.clone()),
            todo,
        )
    };
    match state {
        RailState::Connecting => return waiting(tr!("Waiting for the rail controller to answer.")),
        RailState::Homing => return waiting(tr!("Waiting for the homing cycle to finish.")),
        RailState::Moving => return waiting(tr!("Waiting for the rail to stop.")),
        RailState::Disconnected => {
            return problem(tr!("The rail is not connected: check its cable and port, then connect again in Connect.").into());
        }
        RailState::Hold => {
            return problem(
                tr!("The rail is in feed hold: resume or stop the move in Capture.").into(),
            );
        }
        RailState::Alarm => {
            return problem(tr!("The rail controller is in alarm: unlock or home it in Capture, after checking that nothing blocks the carriage.").into());
        }
        RailState::Idle => {}
    }
    if let (Some(l), Some(p)) = (f.limits, position)
        && !l.contains(p)
    {
        return problem(tr!("The rail stands outside its travel limits: move it back inside, or correct the limits in Connect.").into());
    }
    if let (Some(l), Ok(plan)) = (f.limits, f.plan)
        && let Some(t) = plan.first_outside(l)
    {
        return problem(tr!(
            "The plan goes to {t:.1} mm, outside the rail's travel: change the plan in Capture."
        ));
    }
    item(ItemKind::Rail, ItemState::Done, title, figures)
}

fn ball_item(f: &RigFacts<'_>) -> Item {
    let title = tr!("Ball found in the live scan");
    match (f.track.newest(), f.ball_in_view) {
        (Some(s), true) => item(
            ItemKind::Ball,
            ItemState::Done,
            title,
            tr!(
                "ball at {:.0} mm, {} points over {:.0}°, slice radius {:.1} of {:.1} mm",
                s.distance_mm(),
                s.points,
                s.arc_deg,
                s.circle.radius_mm,
                f.radius_mm
            ),
        ),
        (None, true) => with_todo(
            item(
                ItemKind::Ball,
                ItemState::Waiting,
                title,
                tr!("the ball is in view; its slice is kept once the rail stands still at a known position").into(),
            ),
            tr!("Let the rail stand still. A manual rail reports no position until its first stop is confirmed: start the capture anyway."),
        ),
        _ => {
            let state = if f.lidar.is_some_and(|h| h.revolutions_per_s > 0.0) {
                ItemState::Problem
            } else {
                ItemState::Waiting
            };
            with_todo(
                item(
                    ItemKind::Ball,
                    state,
                    title,
                    tr!("no ball slice in the newest revolution").into(),
                ),
                tr!(
                    "Put the ball in the scan plane, in range and clear of other objects; check the sphere radius ({:.1} mm) and the region of interest in Live scan.",
                    f.radius_mm
                ),
            )
        }
    }
}

/// The plan's rail positions: its stops, or a sweep's two ends.
pub fn plan_positions(plan: &CapturePlan) -> Vec<f64> {
    match &plan.sweep {
        Some(s) => vec![s.from_mm, s.to_mm],
        None => plan.stops_mm.clone(),
    }
}

/// Whether the plan has positions on both sides of `e` (a sweep: runs across it), and how
/// many of its stops cut the ball (a sweep: `None`).
fn crossing(plan: &CapturePlan, e: f64, radius_mm: f64) -> (bool, Option<usize>) {
    let pos = plan_positions(plan);
    let below = pos.iter().any(|r| *r < e);
    let above = pos.iter().any(|r| *r > e);
    let cutting = plan
        .sweep
        .is_none()
        .then(|| pos.iter().filter(|r| (*r - e).abs() < radius_mm).count());
    (below && above, cutting)
}

fn equator_item(f: &RigFacts<'_>) -> Item {
    let title = tr!("Planned stops cross the ball's equator");
    let plan = match f.plan {
        Ok(p) => p,
        Err(e) => {
            return with_todo(
                item(ItemKind::Equator, ItemState::Problem, title, e.to_owned()),
                tr!("Correct the plan in Capture."),
            );
        }
    };
    let min_stops = FindOptions::default().min_stops;
    let equator = f.track.equator(f.radius_mm);
    let r = f.radius_mm;
    let advice = |e: f64| {
        tr!(
            "Plan stops on both sides of {e:.0} mm: the ball spans rail positions {:.0} to {:.0} mm, and at least {min_stops} stops must cut it.",
            e - r,
            e + r
        )
    };
    let judged = |e: f64| {
        let (crosses, cutting) = crossing(plan, e, r);
        let enough = cutting.is_none_or(|c| c >= min_stops);
        (crosses && enough, cutting)
    };
    let cut_text = |cutting: Option<usize>| match cutting {
        Some(c) => tr!("; {c} of {} stops cut the ball", plan.stops_mm.len()),
        None => String::new(),
    };
    match equator {
        Equator::Unknown => with_todo(
            item(
                ItemKind::Equator,
                ItemState::Waiting,
                title,
                tr!("the equator is found from the live ball").into(),
            ),
            tr!("Find the ball first."),
        ),
        Equator::Found {
            rail_mm,
            sigma_mm,
            positions,
        } => {
            let (ok, cutting) = judged(rail_mm);
            let figures = tr!(
                "equator at {rail_mm:.1} ± {sigma_mm:.1} mm (from {positions} rail positions){}",
                cut_text(cutting)
            );
            if ok {
                item(ItemKind::Equator, ItemState::Done, title, figures)
            } else {
                with_todo(
                    item(ItemKind::Equator, ItemState::Problem, title, figures),
                    advice(rail_mm),
                )
            }
        }
        Equator::EitherSide { rail_mm, offset_mm } => {
            let (lo, hi) = (rail_mm - offset_mm, rail_mm + offset_mm);
            let (ok_lo, cut_lo) = judged(lo);
            let (ok_hi, cut_hi) = judged(hi);
            let figures = tr!(
                "equator at {lo:.1} or {hi:.1} mm (which one is not known from this rail position){}",
                cut_text(cut_lo.min(cut_hi))
            );
            match (ok_lo, ok_hi) {
                (true, true) => item(ItemKind::Equator, ItemState::Done, title, figures),
                (false, false) => with_todo(
                    item(ItemKind::Equator, ItemState::Problem, title, figures),
                    advice(
                        if (lo - plan_mid(plan)).abs() < (hi - plan_mid(plan)).abs() {
                            lo
                        } else {
                            hi
                        },
                    ),
                ),
                _ => with_todo(
                    item(ItemKind::Equator, ItemState::Waiting, title, figures),
                    tr!(
                        "The plan crosses only one of the two: jog the rail a few mm (toward the equator if you know where it is) and the slice growing or shrinking tells which."
                    ),
                ),
            }
        }
    }
}

fn plan_mid(plan: &CapturePlan) -> f64 {
    let pos = plan_positions(plan);
    let (lo, hi) = pos
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), r| {
            (a.min(*r), b.max(*r))
        });
    0.5 * (lo + hi)
}

fn prediction_item(f: &RigFacts<'_>) -> Item {
    let title = tr!("Predicted cone of v for the plan");
    let min_stops = FindOptions::default().min_stops;
    match f.prediction {
        None => with_todo(
            item(
                ItemKind::Prediction,
                ItemState::Waiting,
                title,
                tr!("not predicted yet").into(),
            ),
            tr!("The prediction follows once the ball and its equator are known."),
        ),
        Some(Err(e)) => with_todo(
            item(
                ItemKind::Prediction,
                ItemState::Problem,
                title,
                e.to_owned(),
            ),
            tr!("Check the plan and the ball's distance."),
        ),
        Some(Ok(p)) => {
            let figures = tr!(
                "σ(v) {:.3}° predicted; {} of {} stops see the ball, about {:.0} sphere points",
                p.direction_sigma_deg,
                p.stops_seeing_ball,
                p.plan.stops,
                p.expected_points
            );
            if p.stops_seeing_ball < min_stops {
                return with_todo(
                    item(ItemKind::Prediction, ItemState::Problem, title, figures),
                    tr!("Fewer than {min_stops} stops see the ball: move the stops onto the ball."),
                );
            }
            match f.target_deg {
                Some(t) if t > 0.0 && p.direction_sigma_deg > t => with_todo(
                    item(ItemKind::Prediction, ItemState::Problem, title, figures),
                    tr!(
                        "Above the target of {t:.3}°: add stops across the ball or revolutions per stop (Suggest a plan does it), or move the ball closer."
                    ),
                ),
                _ => item(ItemKind::Prediction, ItemState::Done, title, figures),
            }
        }
    }
}

/// The mark and colour of a state.
fn mark(state: ItemState, ui: &Ui) -> (&'static str, Color32) {
    match state {
        ItemState::Done => ("✓", Color32::from_rgb(60, 170, 80)),
        ItemState::Waiting => ("…", ui.visuals().weak_text_color()),
        ItemState::Problem => ("×", ui.visuals().error_fg_color),
    }
}

/// Draws a list of items: a mark, the title and figures, what to do below them, and under
/// that whatever `fix` draws for the item (the buttons that do it).
pub fn checklist_ui(ui: &mut Ui, items: &[Item], mut fix: impl FnMut(&mut Ui, &Item)) {
    for i in items {
        let (m, color) = mark(i.state, ui);
        ui.horizontal_wrapped(|ui| {
            ui.label(RichText::new(m).color(color).strong());
            ui.label(RichText::new(&i.title).strong());
            ui.label(&i.figures);
        });
        ui.indent(("checklist-todo", i.kind as u8), |ui| {
            if let Some(t) = &i.todo {
                ui.label(RichText::new(t).color(color));
            }
            fix(ui, i);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::source::SourceCounters;
    use nalgebra::Point2;

    const R: f64 = 114.0;

    /// The slice a ball of radius R, centre (x, y) in the plane, equator at rail `e`, shows
    /// with the rail at `r` (no tilt).
    fn slice(e: f64, r: f64) -> BallSlice {
        let rho = (R * R - (e - r).powi(2)).sqrt();
        BallSlice {
            rail_mm: r,
            circle: Circle {
                center_mm: Point2::new(300.0, 1200.0),
                radius_mm: rho,
            },
            points: 40,
            arc_deg: 60.0,
        }
    }

    fn track(e: f64, rails: &[f64]) -> BallTrack {
        let mut t = BallTrack::default();
        for r in rails {
            t.push(slice(e, *r));
        }
        t
    }

    #[test]
    fn one_slice_leaves_the_equator_on_either_side_at_the_true_offset() {
        let t = track(150.0, &[100.0]);
        let Equator::EitherSide { rail_mm, offset_mm } = t.equator(R) else {
            panic!("{:?}", t.equator(R));
        };
        assert_eq!(rail_mm, 100.0);
        assert!((offset_mm - 50.0).abs() < 1e-9, "{offset_mm}");
        let c = t.equator(R).candidates_mm();
        assert!(
            (c[0] - 50.0).abs() < 1e-9 && (c[1] - 150.0).abs() < 1e-9,
            "{c:?}"
        );
    }

    #[test]
    fn slices_at_three_rail_positions_find_the_equator_exactly_without_noise() {
        for (e, rails) in [
            (150.0, [100.0, 110.0, 120.0]),
            (37.5, [60.0, 80.0, 100.0]),
            (0.0, [-50.0, 10.0, 60.0]),
        ] {
            let t = track(e, &rails);
            let Equator::Found {
                rail_mm,
                sigma_mm,
                positions,
            } = t.equator(R)
            else {
                panic!("{e}: {:?}", t.equator(R));
            };
            assert!((rail_mm - e).abs() < 1e-9, "{rail_mm} against {e}");
            assert!(sigma_mm < 1e-6, "{sigma_mm}");
            assert_eq!(positions, 3);
        }
        // Two positions never settle it: nothing is left to judge the fit by.
        assert!(matches!(
            track(150.0, &[100.0, 120.0]).equator(R),
            Equator::EitherSide { .. }
        ));
    }

    /// Three slices of a ball with its equator at `e`, `step` mm apart from `first`, their
    /// radii off by ±`noise` mm.
    fn noisy_track(e: f64, first: f64, step: f64, noise: f64) -> BallTrack {
        let mut t = BallTrack::default();
        for (k, sign) in [1.0, -1.0, 1.0].iter().enumerate() {
            let mut s = slice(e, first + step * k as f64);
            s.circle.radius_mm += sign * noise;
            t.push(s);
        }
        t
    }

    fn assert_open(t: &BallTrack) {
        assert!(
            matches!(t.equator(R), Equator::EitherSide { .. }),
            "{:?}",
            t.equator(R)
        );
    }

    #[test]
    fn the_equator_is_found_when_the_newest_slice_is_on_it() {
        // The newest slice at the equator: its two candidates coincide, and the fit of the
        // three positions pins the equator exactly.
        let t = track(100.0, &[60.0, 80.0, 100.0]);
        let Equator::Found { rail_mm, .. } = t.equator(R) else {
            panic!("{:?}", t.equator(R));
        };
        assert!((rail_mm - 100.0).abs() < 1e-9, "{rail_mm}");
        // A fit that does not pin it within SIDE_IRRELEVANT_MM stays open.
        assert_open(&noisy_track(100.0, 99.0, 0.5, 3.0));
    }

    #[test]
    fn a_standing_rail_is_one_position_and_noisy_close_slices_stay_ambiguous() {
        let mut t = track(150.0, &[100.0]);
        t.push(slice(150.0, 100.0 + 0.5 * SAME_POSITION_MM));
        assert_eq!(t.slices().len(), 1);
        // Three positions 0.2 mm apart, the slice radii off by ±0.5 mm: the fit cannot
        // tell the two candidates (100 mm apart) apart.
        assert_open(&noisy_track(150.0, 100.0, 0.2, 0.5));
    }

    #[test]
    fn a_tilted_rail_moves_the_equator_by_no_more_than_the_cosine_says() {
        // The plane moves (e − r) cos t from the centre; the module assumes cos t = 1.
        let tilt = 3f64.to_radians();
        let e = 150.0;
        let mut t = BallTrack::default();
        for r in [80.0, 120.0, 200.0, 240.0] {
            let h = (e - r) * tilt.cos();
            let mut s = slice(e, r);
            s.circle.radius_mm = (R * R - h * h).sqrt();
            t.push(s);
        }
        let Equator::Found { rail_mm, .. } = t.equator(R) else {
            panic!("{:?}", t.equator(R));
        };
        // The slope absorbs (1 − cos² t) r² over the positions: at most that times the
        // spread of r about e.
        let bound = (1.0 - tilt.cos().powi(2)) * 90.0;
        assert!((rail_mm - e).abs() < bound, "{rail_mm} ({bound})");
        assert!((rail_mm - e).abs() > 1e-6, "the tilt is seen");
    }

    #[test]
    fn the_planner_inputs_come_from_the_newest_slice() {
        assert!(planner_inputs(&BallTrack::default(), R).is_none());
        let t = track(150.0, &[100.0, 110.0, 120.0]);
        let p = planner_inputs(&t, R).expect("inputs");
        assert!((p.distance_mm - 300f64.hypot(1200.0)).abs() < 1e-9);
        assert_eq!(p.equator.candidates_mm().len(), 1);
    }

    #[test]
    fn a_live_circle_becomes_a_slice_with_its_arc() {
        let pts: Vec<Point2<f64>> = (0..=30)
            .map(|i| {
                let a = (-120.0 + 2.0 * f64::from(i)).to_radians();
                Point2::new(1000.0 + 100.0 * a.cos(), 100.0 * a.sin())
            })
            .collect();
        let live = LiveCircle {
            points_mm: pts,
            circle: Circle {
                center_mm: Point2::new(1000.0, 0.0),
                radius_mm: 100.0,
            },
        };
        let s = BallSlice::from_live(5.0, &live);
        assert_eq!(s.points, 31);
        assert!((s.arc_deg - 60.0).abs() < 1e-9, "{}", s.arc_deg);
        assert!((s.distance_mm() - 1000.0).abs() < 1e-12);
    }

    fn healthy() -> LidarHealth {
        LidarHealth {
            counters: SourceCounters {
                frames_ok: 1000,
                checksum_failures: 3,
                ..SourceCounters::default()
            },
            revolutions_per_s: 10.0,
            points_per_revolution: 500,
            valid_points_per_revolution: 480,
            dropped_revolutions: 0,
        }
    }

    fn stops(from: f64, to: f64, step: f64) -> CapturePlan {
        CapturePlan::from_range(from, to, step).expect("plan")
    }

    fn facts<'a>(
        h: &'a LidarHealth,
        t: &'a BallTrack,
        plan: &'a CapturePlan,
        p: Option<&'a PlanPrediction>,
    ) -> RigFacts<'a> {
        RigFacts {
            lidar: Some(h),
            rail: Some((RailState::Idle, Some(100.0))),
            limits: Some(TravelLimits::new(0.0, 300.0).expect("limits")),
            track: t,
            ball_in_view: !t.slices().is_empty(),
            radius_mm: R,
            plan: Ok(plan),
            prediction: p.map(Ok),
            target_deg: Some(0.1),
        }
    }

    fn state(items: &[Item], kind: ItemKind) -> ItemState {
        items
            .iter()
            .find(|i| i.kind == kind)
            .map(|i| i.state)
            .expect("item")
    }

    fn prediction(sigma: f64, seeing: usize) -> PlanPrediction {
        let spec = crate::solver::planner::PlanSpec::new(R, 1200.0, 0.0, 300.0);
        let plan = crate::solver::planner::Plan {
            first_rail_mm: 50.0,
            last_rail_mm: 250.0,
            stops: 11,
            revolutions_per_stop: 1,
        };
        PlanPrediction {
            direction_sigma_deg: sigma,
            stops_seeing_ball: seeing,
            ..crate::solver::planner::predict(&spec, &plan).expect("prediction")
        }
    }

    #[test]
    fn a_ready_rig_checks_every_item() {
        let h = healthy();
        let t = track(150.0, &[100.0, 110.0, 120.0]);
        let plan = stops(50.0, 250.0, 20.0);
        let p = prediction(0.05, 9);
        let items = checklist(&facts(&h, &t, &plan, Some(&p)));
        assert_eq!(items.len(), 5);
        assert!(all_done(&items), "{items:#?}");
        assert!(
            items
                .iter()
                .all(|i| i.todo.is_none() && !i.figures.is_empty())
        );
        assert!(
            items[0].figures.contains("10.0 rev/s"),
            "{}",
            items[0].figures
        );
        assert!(
            items[2]
                .figures
                .contains("ball at 1237 mm, 40 points over 60°")
        );
        assert!(
            items[3].figures.contains("equator at 150.0"),
            "{}",
            items[3].figures
        );
    }

    #[test]
    fn each_fault_turns_its_item_into_a_problem_with_something_to_do() {
        let h = healthy();
        let t = track(150.0, &[100.0, 110.0, 120.0]);
        let good = stops(50.0, 250.0, 20.0);
        let p = prediction(0.05, 9);
        let problem = |f: RigFacts<'_>, kind: ItemKind| {
            let items = checklist(&f);
            let i = items.iter().find(|i| i.kind == kind).expect("item");
            assert_eq!(i.state, ItemState::Problem, "{i:#?}");
            assert!(i.todo.as_ref().is_some_and(|t| !t.is_empty()));
        };
        let bad_link = LidarHealth {
            counters: SourceCounters {
                frames_ok: 1000,
                checksum_failures: 20,
                ..SourceCounters::default()
            },
            ..healthy()
        };
        problem(facts(&bad_link, &t, &good, Some(&p)), ItemKind::Lidar);
        problem(
            RigFacts {
                rail: Some((RailState::Alarm, Some(100.0))),
                ..facts(&h, &t, &good, Some(&p))
            },
            ItemKind::Rail,
        );
        let too_far = stops(50.0, 350.0, 20.0);
        problem(facts(&h, &t, &too_far, Some(&p)), ItemKind::Rail);
        let empty = BallTrack::default();
        problem(facts(&h, &empty, &good, Some(&p)), ItemKind::Ball);
        // All stops below the equator.
        let below = stops(0.0, 140.0, 10.0);
        problem(facts(&h, &t, &below, Some(&p)), ItemKind::Equator);
        // Stops on both sides, but only two of them cut the ball.
        let sparse = stops(0.0, 300.0, 100.0);
        problem(facts(&h, &t, &sparse, Some(&p)), ItemKind::Equator);
        let wide = prediction(0.5, 9);
        problem(facts(&h, &t, &good, Some(&wide)), ItemKind::Prediction);
        let blind = prediction(0.05, 2);
        problem(facts(&h, &t, &good, Some(&blind)), ItemKind::Prediction);
    }

    #[test]
    fn unknowns_wait_and_one_rail_position_waits_unless_the_plan_crosses_both() {
        let h = healthy();
        let plan = stops(50.0, 250.0, 20.0);
        let starting = LidarHealth {
            revolutions_per_s: 0.0,
            ..healthy()
        };
        let empty = BallTrack::default();
        let items = checklist(&facts(&starting, &empty, &plan, None));
        assert_eq!(state(&items, ItemKind::Lidar), ItemState::Waiting);
        assert_eq!(state(&items, ItemKind::Ball), ItemState::Waiting);
        assert_eq!(state(&items, ItemKind::Equator), ItemState::Waiting);
        assert_eq!(state(&items, ItemKind::Prediction), ItemState::Waiting);
        // One slice at 100 mm, equator 50 mm away: 50 or 150, both inside 50..250 only
        // when the plan reaches below 50.
        let one = track(150.0, &[100.0]);
        let items = checklist(&facts(&h, &one, &plan, None));
        assert_eq!(state(&items, ItemKind::Equator), ItemState::Waiting);
        let wider = stops(-100.0, 250.0, 10.0);
        let f = RigFacts {
            limits: None,
            ..facts(&h, &one, &wider, None)
        };
        assert_eq!(state(&checklist(&f), ItemKind::Equator), ItemState::Done);
        let moving = RigFacts {
            rail: Some((RailState::Moving, None)),
            ..facts(&h, &one, &plan, None)
        };
        assert_eq!(
            state(&checklist(&moving), ItemKind::Rail),
            ItemState::Waiting
        );
    }

    #[test]
    fn a_start_up_checksum_failure_is_forgiven_and_one_percent_is_the_line() {
        let mut h = healthy();
        h.counters.frames_ok = 10;
        h.counters.checksum_failures = FORGIVEN_CHECKSUM_FAILURES;
        assert!(checksums_healthy(&h));
        h.counters.frames_ok = 990;
        h.counters.checksum_failures = 10;
        assert!(checksums_healthy(&h));
        h.counters.checksum_failures = 11;
        assert!(!checksums_healthy(&h));
    }
}
