//! Stop-placement planner: the Cramér-Rao bound of v for a proposed capture plan, before
//! anything is captured, and the cheapest plan that reaches a target.
//!
//! # Geometry
//! The lidar frame of the first stop is frame 0. The rail direction is
//! v = (sin τ, 0, cos τ) (τ = [`PlanSpec::tilt_deg`], the expected mounting error; the
//! bound depends on it only weakly), the ball centre is c = (0, D, (e − r₀) v_z) with D =
//! [`PlanSpec::distance_mm`] the in-plane range to the ball centre, e
//! ([`PlanSpec::equator_rail_mm`]) the rail position at which the scan plane passes through
//! the centre and r₀ the first stop's rail position. At a stop at rail position r the scan
//! plane is h = c_z − (r − r₀) v_z = (e − r) v_z from the centre and cuts a circle of radius
//! √(R² − h²); stops should span the sphere from near one pole through the equator to the
//! other (or, when the rail cannot reach past the equator, one side of it).
//!
//! # Bound
//! Each stop is ray-cast noise-free ([`crate::solver::crlb::direction_bound_deg`] needs the
//! Jacobian at the true points) with the lidar's angular step. A revolution starts at a
//! random angle, which the solver knows afterwards, so the bound of a capture is the mean
//! over those start angles of the conditional bound, E[trace (F⁻¹)_vv], not the bound of
//! the mean information, trace (E[F]⁻¹)_vv: which beams happen to graze the ball (and carry
//! much of the information) changes from revolution to revolution, and by Jensen's
//! inequality the first is larger (1.36× on a 9-stop plan, matching the joint solver's
//! Monte Carlo spread, where the second is 25 % optimistic). [`predict`] averages it over
//! seeded random draws of every revolution's start angle. The search in [`suggest_plan`]
//! models K revolutions as E[trace F_K⁻¹] ≈ (A + B/K)/K, with A from the mean information
//! of one revolution ([`OFFSETS_PER_REVOLUTION`] evenly spaced offsets) and A + B the
//! random-start bound of one revolution (exact at K = 1 and as K → ∞), and checks its
//! answer with [`predict`]. The bound is for an unbiased estimator; the joint solver
//! reaches it within a few % (README, Accuracy).

use nalgebra::{Point2, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

use super::StopPoints;
use super::crlb::{self, inverse_spd};
use super::geometry::{self, RailSphere, ResidualModel};
use super::noise::RangeNoise;

/// Evenly spaced start offsets per revolution for the mean information of one revolution.
pub const OFFSETS_PER_REVOLUTION: usize = 8;
/// Seed of the random start angles [`predict`] averages over (the result is deterministic).
const DRAW_SEED: u64 = 0x91A7_5EED;
/// Draws of the start angles for one revolution per stop; K revolutions per stop use
/// max(DRAWS/K, [`MIN_DRAWS`]), since their bound varies less from draw to draw (about
/// 1/√(K × draws) relative: ~2 % in σ on a 10-stop plan).
const DRAWS: usize = 256;
/// Fewest draws of the start angles.
const MIN_DRAWS: usize = 16;
/// Draws used while searching (the answer is then checked with [`DRAWS`]).
const SEARCH_DRAWS: usize = 8;

/// What the planner knows about the rig before capture.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanSpec {
    /// Ball radius, mm.
    pub radius_mm: f64,
    /// Approximate in-plane range from the lidar to the ball centre, mm.
    pub distance_mm: f64,
    /// Rail position at which the scan plane passes through the ball centre, mm; `None`:
    /// the middle of the travel.
    pub equator_rail_mm: Option<f64>,
    /// Smallest rail position the rail can reach, mm.
    pub travel_min_mm: f64,
    /// Largest rail position the rail can reach, mm.
    pub travel_max_mm: f64,
    /// The lidar's range noise.
    pub noise: RangeNoise,
    /// The lidar's angular step, degrees.
    pub angle_step_deg: f64,
    /// Expected angle between the rail and the scan-plane normal, degrees. Default: 0.
    pub tilt_deg: f64,
    /// Whether the radius will be estimated too (a larger bound). Default: false.
    pub free_radius: bool,
}

impl PlanSpec {
    /// A spec with the Delta-2's noise and step, no tilt, known radius.
    pub fn new(radius_mm: f64, distance_mm: f64, travel_min_mm: f64, travel_max_mm: f64) -> Self {
        PlanSpec {
            radius_mm,
            distance_mm,
            equator_rail_mm: None,
            travel_min_mm,
            travel_max_mm,
            noise: RangeNoise::default(),
            angle_step_deg: 0.72,
            tilt_deg: 0.0,
            free_radius: false,
        }
    }

    /// The equator's rail position.
    pub fn equator_mm(&self) -> f64 {
        self.equator_rail_mm
            .unwrap_or(0.5 * (self.travel_min_mm + self.travel_max_mm))
    }

    /// The unit rail direction assumed.
    pub fn direction(&self) -> Vector3<f64> {
        let t = self.tilt_deg.to_radians();
        Vector3::new(t.sin(), 0.0, t.cos())
    }

    /// The ball centre in frame 0 (the lidar frame at `first_rail_mm`).
    pub fn center_mm(&self, first_rail_mm: f64) -> Point3<f64> {
        Point3::new(
            0.0,
            self.distance_mm,
            (self.equator_mm() - first_rail_mm) * self.direction().z,
        )
    }

    /// Checks the numbers.
    ///
    /// # Errors
    /// A non-positive radius or step, a ball the lidar is inside of, an empty travel.
    pub fn validate(&self) -> Result<(), PlanError> {
        let bad = |what: String| Err(PlanError::Invalid(what));
        if !(self.radius_mm.is_finite() && self.radius_mm > 0.0) {
            return bad(format!("radius {} mm: must be > 0", self.radius_mm));
        }
        if !(self.distance_mm.is_finite() && self.distance_mm > self.radius_mm) {
            return bad(format!(
                "distance {} mm: must exceed the radius {} mm (the lidar is outside the ball)",
                self.distance_mm, self.radius_mm
            ));
        }
        if !(self.travel_min_mm.is_finite()
            && self.travel_max_mm.is_finite()
            && self.travel_max_mm > self.travel_min_mm)
        {
            return bad(format!(
                "travel {}:{} mm: must be an interval",
                self.travel_min_mm, self.travel_max_mm
            ));
        }
        if !(self.angle_step_deg > 0.0 && self.angle_step_deg <= 10.0) {
            return bad(format!(
                "angle step {}°: must be in (0, 10]",
                self.angle_step_deg
            ));
        }
        if !(self.noise.sigma_mm.is_finite() && self.noise.sigma_mm > 0.0) {
            return bad(format!("noise σ₀ {} mm: must be > 0", self.noise.sigma_mm));
        }
        if !(self.tilt_deg.is_finite() && self.tilt_deg.abs() < 60.0) {
            return bad(format!("tilt {}°: must be below 60°", self.tilt_deg));
        }
        if let Some(e) = self.equator_rail_mm
            && !e.is_finite()
        {
            return bad(format!("equator position {e} mm: not finite"));
        }
        Ok(())
    }
}

/// A capture plan: evenly spaced stops from `first_rail_mm` to `last_rail_mm`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    /// Rail position of the first stop, mm.
    pub first_rail_mm: f64,
    /// Rail position of the last stop, mm.
    pub last_rail_mm: f64,
    /// Number of stops (≥ 3).
    pub stops: usize,
    /// Revolutions recorded at every stop (≥ 1).
    pub revolutions_per_stop: usize,
}

impl Plan {
    /// The rail positions.
    pub fn rail_mm(&self) -> Vec<f64> {
        let n = self.stops.max(1);
        (0..n)
            .map(|k| {
                if n == 1 {
                    self.first_rail_mm
                } else {
                    self.first_rail_mm
                        + (self.last_rail_mm - self.first_rail_mm) * k as f64 / (n - 1) as f64
                }
            })
            .collect()
    }

    /// The spacing between stops, mm.
    pub fn step_mm(&self) -> f64 {
        (self.last_rail_mm - self.first_rail_mm) / (self.stops.max(2) - 1) as f64
    }
}

/// One planned stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedStop {
    /// Rail position, mm.
    pub rail_mm: f64,
    /// Signed distance from the scan plane to the ball centre, mm.
    pub h_mm: f64,
    /// Radius of the circle the plane cuts from the ball (0 if it misses), mm.
    pub circle_radius_mm: f64,
    /// Expected sphere returns per revolution.
    pub points_per_revolution: f64,
}

/// What a plan is predicted to give.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanPrediction {
    /// The plan.
    pub plan: Plan,
    /// Predicted 1-σ cone of v (Cramér-Rao bound), degrees, with the radius known or free
    /// as the spec says.
    pub direction_sigma_deg: f64,
    /// The bound with a known radius, degrees.
    pub known_radius_sigma_deg: f64,
    /// The bound with a free radius, degrees.
    pub free_radius_sigma_deg: f64,
    /// Predicted 1-σ of a free radius, mm.
    pub radius_sigma_mm: f64,
    /// Per stop.
    pub stops: Vec<PlannedStop>,
    /// Stops whose plane cuts the ball.
    pub stops_seeing_ball: usize,
    /// Expected sphere returns over the whole capture.
    pub expected_points: f64,
}

/// Why a plan cannot be evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// A number of the spec or plan is out of range.
    #[error("invalid plan: {0}")]
    Invalid(String),
}

/// Noise-free stops of a plan; `offsets(k)` gives the start offsets (degrees, in
/// [0, Δθ)) of the revolutions of stop k, one `StopPoints` each.
fn synthetic_stops(
    spec: &PlanSpec,
    plan: &Plan,
    offsets: &mut dyn FnMut(usize) -> Vec<f64>,
) -> (Vec<StopPoints>, Vec<PlannedStop>) {
    let v = spec.direction();
    let rails = plan.rail_mm();
    let r0 = rails.first().copied().unwrap_or(0.0);
    let c = spec.center_mm(r0);
    let r = spec.radius_mm;
    let beams = (360.0 / spec.angle_step_deg).round().max(1.0) as usize;
    let mut stops = Vec::new();
    let mut planned = Vec::with_capacity(rails.len());
    for (k, &rail) in rails.iter().enumerate() {
        let d = rail - r0;
        let o = Point3::from(v * d);
        let h = c.z - o.z;
        let mut total = 0usize;
        let offs = offsets(k);
        for offset in &offs {
            let mut points = Vec::new();
            for i in 0..beams {
                let theta = (offset + i as f64 * spec.angle_step_deg).to_radians();
                let u = Vector3::new(theta.cos(), theta.sin(), 0.0);
                let oc = o - c;
                let b = u.dot(&oc);
                let disc = b * b - (oc.norm_squared() - r * r);
                if disc <= 0.0 {
                    continue;
                }
                let t = -b - disc.sqrt();
                if t > 0.0 {
                    points.push(Point2::new(t * theta.cos(), t * theta.sin()));
                }
            }
            total += points.len();
            stops.push(StopPoints {
                stop_index: k,
                travel_mm: d,
                points_mm: points,
            });
        }
        planned.push(PlannedStop {
            rail_mm: rail,
            h_mm: h,
            circle_radius_mm: (r * r - h * h).max(0.0).sqrt(),
            points_per_revolution: total as f64 / offs.len().max(1) as f64,
        });
    }
    (stops, planned)
}

/// Evenly spaced offsets: the mean information of one revolution.
fn even_offsets(spec: &PlanSpec) -> Vec<f64> {
    (0..OFFSETS_PER_REVOLUTION)
        .map(|j| (j as f64 + 0.5) / OFFSETS_PER_REVOLUTION as f64 * spec.angle_step_deg)
        .collect()
}

/// Bounds of one set of stops: (known-radius σ_v², free-radius σ_v², σ_r²), degrees², mm².
fn bounds_sq(spec: &PlanSpec, plan: &Plan, stops: &[StopPoints], noise: &RangeNoise) -> [f64; 3] {
    let model = RailSphere {
        center_mm: spec.center_mm(plan.first_rail_mm),
        direction: spec.direction(),
        radius_mm: spec.radius_mm,
    };
    // One information matrix: the known-radius one is its top-left 5×5 block.
    let (f, _) = crlb::fisher_information(stops, &model, noise, ResidualModel::FirstOrder, true);
    let d = geometry::DIRECTION;
    let cone = |inv: &nalgebra::DMatrix<f64>| {
        (inv[(d, d)] + inv[(d + 1, d + 1)])
            .max(0.0)
            .sqrt()
            .to_degrees()
    };
    let known = inverse_spd(&f.view((0, 0), (5, 5)).into_owned())
        .map(|inv| cone(&inv))
        .unwrap_or(f64::INFINITY);
    let (free, radius) = match inverse_spd(&f) {
        Ok(inv) => (
            cone(&inv),
            inv[(geometry::RADIUS, geometry::RADIUS)].max(0.0).sqrt(),
        ),
        Err(_) => (f64::INFINITY, f64::INFINITY),
    };
    [known * known, free * free, radius * radius]
}

/// RMS of the bounds over `draws` seeded draws of every revolution's start angle.
fn random_start_bounds(spec: &PlanSpec, plan: &Plan, draws: usize) -> ([f64; 3], Vec<PlannedStop>) {
    let mut rng = ChaCha20Rng::seed_from_u64(DRAW_SEED);
    let step = spec.angle_step_deg;
    let mut sum = [0.0; 3];
    let mut planned = Vec::new();
    for _ in 0..draws.max(1) {
        let (stops, p) = synthetic_stops(spec, plan, &mut |_| {
            (0..plan.revolutions_per_stop)
                .map(|_| rng.random::<f64>() * step)
                .collect()
        });
        let b = bounds_sq(spec, plan, &stops, &spec.noise);
        for k in 0..3 {
            sum[k] += b[k];
        }
        planned = p;
    }
    let n = draws.max(1) as f64;
    (
        [
            (sum[0] / n).sqrt(),
            (sum[1] / n).sqrt(),
            (sum[2] / n).sqrt(),
        ],
        planned,
    )
}

/// Predicts the 1-σ cone of v (and of a free radius) for `plan`.
///
/// # Errors
/// An invalid spec or plan (fewer than 3 stops, no revolutions, a stop outside the
/// travel).
pub fn predict(spec: &PlanSpec, plan: &Plan) -> Result<PlanPrediction, PlanError> {
    spec.validate()?;
    if plan.stops < 3 || plan.revolutions_per_stop == 0 {
        return Err(PlanError::Invalid(format!(
            "{} stops x {} revolutions: need at least 3 stops and 1 revolution",
            plan.stops, plan.revolutions_per_stop
        )));
    }
    let tol = 1e-9 * (1.0 + spec.travel_max_mm.abs().max(spec.travel_min_mm.abs()));
    for r in [plan.first_rail_mm, plan.last_rail_mm] {
        if !(r.is_finite() && r >= spec.travel_min_mm - tol && r <= spec.travel_max_mm + tol) {
            return Err(PlanError::Invalid(format!(
                "stop at {r} mm: outside the travel {}:{} mm",
                spec.travel_min_mm, spec.travel_max_mm
            )));
        }
    }
    if plan.last_rail_mm == plan.first_rail_mm {
        return Err(PlanError::Invalid(
            "all stops at one rail position: v is undetermined".into(),
        ));
    }
    let draws = draws_for(plan.revolutions_per_stop);
    Ok(predict_with(spec, plan, draws))
}

/// Draws of the start angles for `revolutions` per stop.
fn draws_for(revolutions: usize) -> usize {
    (DRAWS / revolutions.max(1)).max(MIN_DRAWS)
}

/// [`predict`] after the checks, with `draws` draws of the start angles.
fn predict_with(spec: &PlanSpec, plan: &Plan, draws: usize) -> PlanPrediction {
    let ([known, free, radius_sigma_mm], _) = random_start_bounds(spec, plan, draws);
    let (_, planned) = synthetic_stops(spec, plan, &mut |_| even_offsets(spec));
    let stops_seeing_ball = planned
        .iter()
        .filter(|s| s.points_per_revolution > 0.0)
        .count();
    let expected_points = planned.iter().map(|s| s.points_per_revolution).sum::<f64>()
        * plan.revolutions_per_stop as f64;
    PlanPrediction {
        plan: *plan,
        direction_sigma_deg: if spec.free_radius { free } else { known },
        known_radius_sigma_deg: known,
        free_radius_sigma_deg: free,
        radius_sigma_mm,
        stops: planned,
        stops_seeing_ball,
        expected_points,
    }
}

/// The bound of the mean information of one revolution per stop, squared (A of the
/// module docs), for the spec's radius setting.
fn mean_information_bound_sq(spec: &PlanSpec, plan: &Plan) -> f64 {
    let one = Plan {
        revolutions_per_stop: 1,
        ..*plan
    };
    let (stops, _) = synthetic_stops(spec, &one, &mut |_| even_offsets(spec));
    let k = (OFFSETS_PER_REVOLUTION as f64).sqrt();
    let noise = RangeNoise {
        sigma_mm: spec.noise.sigma_mm * k,
        quantisation_mm: spec.noise.quantisation_mm * k,
        ..spec.noise
    };
    let b = bounds_sq(spec, &one, &stops, &noise);
    if spec.free_radius { b[1] } else { b[0] }
}

/// Limits and costs of the plan search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SuggestLimits {
    /// Fewest stops (the diagnostics need a few: split halves of 5). Default: 10.
    pub min_stops: usize,
    /// Most stops. Default: 60.
    pub max_stops: usize,
    /// Most revolutions per stop. Default: 50.
    pub max_revolutions: usize,
    /// Smallest spacing between stops, mm. Default: 1.
    pub min_step_mm: f64,
    /// Time to move to a stop and let it settle, seconds. Default: 1.5.
    pub seconds_per_stop: f64,
    /// Revolutions per second of the lidar. Default: 6 (a Delta-2A).
    pub revolutions_per_second: f64,
}

impl Default for SuggestLimits {
    fn default() -> Self {
        SuggestLimits {
            min_stops: 10,
            max_stops: 60,
            max_revolutions: 50,
            min_step_mm: 1.0,
            seconds_per_stop: 1.5,
            revolutions_per_second: 6.0,
        }
    }
}

impl SuggestLimits {
    /// Capture time of a plan, seconds: stops × (move and settle + revolutions / rate).
    pub fn seconds(&self, plan: &Plan) -> f64 {
        plan.stops as f64
            * (self.seconds_per_stop
                + plan.revolutions_per_stop as f64 / self.revolutions_per_second.max(1e-9))
    }
}

/// The planner's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Suggestion {
    /// The suggested plan and its prediction.
    pub prediction: PlanPrediction,
    /// Whether it reaches the target.
    pub reached: bool,
    /// Its capture time, seconds ([`SuggestLimits::seconds`]).
    pub seconds: f64,
    /// One sentence for the user.
    pub message: String,
}

/// Stop counts the search tries.
const STOP_COUNTS: &[usize] = &[
    3, 4, 5, 6, 8, 10, 12, 15, 18, 22, 26, 30, 35, 40, 50, 60, 80, 100,
];
/// Spans the search tries: the stops reach |h| ≤ this fraction of the radius.
const SPAN_FRACTIONS: &[f64] = &[0.6, 0.7, 0.8, 0.9, 0.95];

/// The cheapest plan (capture time) whose bound reaches `target_sigma_deg`, searching stop
/// counts, spans (symmetric about the equator, clipped to the travel) and revolutions (the
/// (A + B/K)/K model of the module docs, then checked with the full prediction). When no plan within the limits reaches it, the plan with the
/// smallest bound, with `reached` false and a message saying what would help.
///
/// # Errors
/// An invalid spec or target.
pub fn suggest_plan(
    spec: &PlanSpec,
    target_sigma_deg: f64,
    limits: &SuggestLimits,
) -> Result<Suggestion, PlanError> {
    spec.validate()?;
    if !(target_sigma_deg.is_finite() && target_sigma_deg > 0.0) {
        return Err(PlanError::Invalid(format!(
            "target {target_sigma_deg}°: must be > 0"
        )));
    }
    let vz = spec.direction().z.abs().max(1e-6);
    let e = spec.equator_mm();
    let mut best_reaching: Option<(f64, PlanPrediction)> = None;
    let mut best_bound: Option<PlanPrediction> = None;
    for &f in SPAN_FRACTIONS {
        let half = f * spec.radius_mm / vz;
        let first = (e - half).max(spec.travel_min_mm);
        let last = (e + half).min(spec.travel_max_mm);
        if last - first < 2.0 * limits.min_step_mm {
            continue;
        }
        for &n in STOP_COUNTS {
            if n < limits.min_stops.max(3) || n > limits.max_stops {
                continue;
            }
            if (last - first) / (n - 1) as f64 + 1e-9 < limits.min_step_mm {
                break;
            }
            let one = Plan {
                first_rail_mm: first,
                last_rail_mm: last,
                stops: n,
                revolutions_per_stop: 1,
            };
            let p1 = predict_with(spec, &one, SEARCH_DRAWS);
            let s1 = p1.direction_sigma_deg;
            if !s1.is_finite() {
                continue;
            }
            // E[trace F_K⁻¹] ≈ (A + B/K)/K (module docs): the smallest K reaching t².
            let a = mean_information_bound_sq(spec, &one).min(s1 * s1);
            let b = (s1 * s1 - a).max(0.0);
            let t2 = target_sigma_deg * target_sigma_deg;
            let needed = ((a + (a * a + 4.0 * t2 * b).sqrt()) / (2.0 * t2))
                .ceil()
                .max(1.0);
            let revs = if needed <= limits.max_revolutions as f64 {
                needed as usize
            } else {
                limits.max_revolutions
            };
            let plan = Plan {
                revolutions_per_stop: revs,
                ..one
            };
            let kf = revs as f64;
            let model_sigma = ((a + b / kf) / kf).sqrt();
            let scale = model_sigma / s1;
            let prediction = PlanPrediction {
                plan,
                direction_sigma_deg: model_sigma,
                known_radius_sigma_deg: p1.known_radius_sigma_deg * scale,
                free_radius_sigma_deg: p1.free_radius_sigma_deg * scale,
                radius_sigma_mm: p1.radius_sigma_mm * scale,
                expected_points: p1.expected_points * kf,
                ..p1
            };
            if prediction.direction_sigma_deg <= target_sigma_deg * (1.0 + 1e-9) {
                let t = limits.seconds(&plan);
                let better = best_reaching.as_ref().is_none_or(|(bt, bp)| {
                    t < bt - 1e-9
                        || (t <= bt + 1e-9
                            && prediction.direction_sigma_deg < bp.direction_sigma_deg)
                });
                if better {
                    best_reaching = Some((t, prediction.clone()));
                }
            }
            if best_bound
                .as_ref()
                .is_none_or(|b| prediction.direction_sigma_deg < b.direction_sigma_deg)
            {
                best_bound = Some(prediction);
            }
        }
    }
    if let Some((_, estimate)) = best_reaching {
        // Check the search's model with the full prediction; add revolutions if needed.
        let mut plan = estimate.plan;
        let mut prediction = predict_with(spec, &plan, draws_for(plan.revolutions_per_stop));
        while prediction.direction_sigma_deg > target_sigma_deg
            && plan.revolutions_per_stop < limits.max_revolutions
        {
            plan.revolutions_per_stop += 1;
            prediction = predict_with(spec, &plan, draws_for(plan.revolutions_per_stop));
        }
        // And take revolutions away while the target is still met (the model is rough).
        while plan.revolutions_per_stop > 1 {
            let fewer = Plan {
                revolutions_per_stop: plan.revolutions_per_stop - 1,
                ..plan
            };
            let p = predict_with(spec, &fewer, draws_for(fewer.revolutions_per_stop));
            if p.direction_sigma_deg > target_sigma_deg {
                break;
            }
            plan = fewer;
            prediction = p;
        }
        let reached = prediction.direction_sigma_deg <= target_sigma_deg;
        let seconds = limits.seconds(&plan);
        let p = &prediction.plan;
        let message = format!(
            "{} stops from {:.1} to {:.1} mm ({:.2} mm apart), {} revolution{} each: σ ≈ {:.3}° (target {target_sigma_deg}°), about {:.0} s of capture.",
            p.stops,
            p.first_rail_mm,
            p.last_rail_mm,
            p.step_mm(),
            p.revolutions_per_stop,
            if p.revolutions_per_stop == 1 { "" } else { "s" },
            prediction.direction_sigma_deg,
            seconds
        );
        return Ok(Suggestion {
            prediction,
            reached,
            seconds,
            message,
        });
    }
    let best = best_bound.ok_or_else(|| {
        PlanError::Invalid(format!(
            "the travel {}:{} mm cannot hold {} stops {} mm apart near the ball",
            spec.travel_min_mm, spec.travel_max_mm, limits.min_stops, limits.min_step_mm
        ))
    })?;
    let prediction = predict_with(spec, &best.plan, draws_for(best.plan.revolutions_per_stop));
    let seconds = limits.seconds(&prediction.plan);
    let message = format!(
        "The target {target_sigma_deg}° is out of reach within {} stops x {} revolutions: the best is {:.3}°; move the ball closer, use a bigger ball or a less noisy lidar, or allow more revolutions.",
        limits.max_stops, limits.max_revolutions, prediction.direction_sigma_deg
    );
    Ok(Suggestion {
        prediction,
        reached: false,
        seconds,
        message,
    })
}
