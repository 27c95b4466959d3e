//! Continuous sweeps: the rail moves while the lidar spins (docs/formats.md "Continuous
//! motion").
//!
//! # Motion
//! The rail sweeps the span [start, end] forward and back for `passes` passes (pass p at
//! feed `feeds_mm_s[p mod len]`), each a trapezoid in speed: it accelerates at `accel_mm_s2`
//! from rest, cruises and decelerates to rest at the far end (a triangle when the span is
//! too short to reach the feed). With `run_up` every pass starts and ends one ramp length
//! outside the span, so the rail crosses the span at constant speed, and the lidar records
//! only from the end of the first ramp to the start of the last one: one pass with run-up
//! is a sweep at one constant speed, where the time offset cannot be observed.
//!
//! # Clocks and the offset
//! The lidar stamps its returns on the true time t (beam i of revolution m at
//! t₀ + m/f_rev + i/(n f_rev)). The rail controller reports its position x(s) at instants
//! s every 1/`report_hz`, and each report is stamped on receipt at s + τ + j, τ =
//! `time_offset_s` (the reports arrive late by τ), j a Gaussian jitter of σ
//! `report_jitter_s` (clamped to ±0.4 report periods, so the stamps stay increasing);
//! reports are dropped with probability `report_drop_prob` (never the first or last two).
//! Positions are reported to 0.001 mm, as GRBL does. Interpolating the reports at t + τ
//! then gives the rail position at t, up to the jitter and the a·δt²/8 of a ramp.
//!
//! With `exact_track` the lidar moves along the interpolated reports instead, x(t) =
//! track(t + τ): the model the solver fits holds exactly, for noise-free tests.
//!
//! # Session
//! Each revolution is its own stop whose `rail_mm` is the track at its first return
//! (without the offset, which a capture does not know); frame 0 is the lidar frame at
//! stop 0's `rail_mm`, so the scene's objects are given in the frame of that rail position.
//! Rail errors ([`crate::sim::RailError`]) are not simulated here: the lidar moves along
//! d·v.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::model::{Motion, RailTrack, Session, Stop};
use crate::sim::lidar::scan_revolution_moving;
use crate::sim::{SimConfig, SimError, Truth, lidar_origin_mm};

/// The named continuous scenarios: (name, one-line description).
pub const CONTINUOUS_SCENARIOS: &[(&str, &str)] = &[
    (
        "continuous",
        "the paper-like scene swept continuously: 0-170 mm forward and back at 20 mm/s, 10 rev/s, rail reports at 25 Hz (2 ms jitter, 5 % dropped), a true 20 ms offset",
    ),
    (
        "continuous-one-pass",
        "one pass at a constant 20 mm/s (run-up outside the span): the time offset is not observable",
    ),
    (
        "continuous-varied",
        "forward at 10 mm/s, back at 30 mm/s, ramps of 100 mm/s^2, a true -35 ms offset",
    ),
    (
        "continuous-noise-free",
        "the continuous sweep with a perfect lidar and a rail that moves exactly as its interpolated reports",
    ),
];

/// The rail's motion and the two clocks of a continuous capture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sweep {
    /// Rail position where the first pass starts, mm.
    pub start_mm: f64,
    /// Rail position where the first pass ends, mm.
    pub end_mm: f64,
    /// Passes (≥ 1), alternating direction.
    pub passes: usize,
    /// Feed of each pass, mm/s (cycled when shorter than `passes`).
    pub feeds_mm_s: Vec<f64>,
    /// Acceleration of the ramps, mm/s².
    pub accel_mm_s2: f64,
    /// Ramps outside the span; the lidar records at constant speed only.
    pub run_up: bool,
    /// Lidar revolutions per second.
    pub revolutions_per_s: f64,
    /// Rail status reports per second.
    pub report_hz: f64,
    /// σ of the receipt-time jitter of the reports, s.
    pub report_jitter_s: f64,
    /// Probability that a report is lost.
    pub report_drop_prob: f64,
    /// True τ: the rail's reports are stamped this much later than the instant they
    /// describe, s.
    pub time_offset_s: f64,
    /// The lidar moves exactly along the interpolated reports (see the module docs).
    pub exact_track: bool,
    /// Time of the first return on the session clock, s (any origin).
    pub clock_origin_s: f64,
}

impl Sweep {
    /// Checks the parameters.
    ///
    /// # Errors
    /// The first one out of range.
    pub fn check(&self) -> Result<(), SimError> {
        let bad = |what: String| Err(SimError::Config(format!("sweep: {what}")));
        let finite = [
            self.start_mm,
            self.end_mm,
            self.accel_mm_s2,
            self.revolutions_per_s,
            self.report_hz,
            self.report_jitter_s,
            self.report_drop_prob,
            self.time_offset_s,
            self.clock_origin_s,
        ];
        if finite.iter().any(|x| !x.is_finite()) {
            return bad(format!("a parameter is not finite: {self:?}"));
        }
        if self.start_mm == self.end_mm {
            return bad("the span is empty (start_mm = end_mm)".into());
        }
        if self.passes == 0 || self.feeds_mm_s.is_empty() {
            return bad("needs at least one pass and one feed".into());
        }
        if self.feeds_mm_s.iter().any(|f| !(f.is_finite() && *f > 0.0)) {
            return bad(format!("feeds must be > 0: {:?}", self.feeds_mm_s));
        }
        if !(self.accel_mm_s2 > 0.0 && self.revolutions_per_s > 0.0 && self.report_hz > 0.0) {
            return bad("acceleration, revolution rate and report rate must be > 0".into());
        }
        if !(0.0..1.0).contains(&self.report_drop_prob) || self.report_jitter_s < 0.0 {
            return bad("report_drop_prob must be in [0, 1) and the jitter >= 0".into());
        }
        if self.time_offset_s.abs() >= TRACK_MARGIN_S {
            return bad(format!(
                "|time_offset_s| must be below {TRACK_MARGIN_S} s, found {}",
                self.time_offset_s
            ));
        }
        Ok(())
    }

    /// The rail's true motion.
    /// The rail's motion time of the whole sweep, s: every pass's ramps, cruise and run-up
    /// included (the real-time capture duration of a continuous capture).
    pub fn duration_s(&self) -> f64 {
        self.motion()
            .segments
            .last()
            .map_or(0.0, |s| s.t0 + s.duration_s)
    }

    fn motion(&self) -> RailMotion {
        let mut segments = Vec::new();
        let mut t = 0.0;
        let span = self.end_mm - self.start_mm;
        for p in 0..self.passes {
            let feed = self.feeds_mm_s[p % self.feeds_mm_s.len()];
            let sign = if p % 2 == 0 { 1.0 } else { -1.0 };
            let run_up = if self.run_up {
                feed * feed / (2.0 * self.accel_mm_s2)
            } else {
                0.0
            };
            let (from, to) = if p % 2 == 0 {
                (self.start_mm - run_up, self.end_mm + run_up)
            } else {
                (self.end_mm + run_up, self.start_mm - run_up)
            };
            let length = (to - from).abs();
            let sign = sign * span.signum();
            // Trapezoid, or a triangle when the leg is too short to reach the feed.
            let peak = feed.min((self.accel_mm_s2 * length).sqrt());
            let ramp_s = peak / self.accel_mm_s2;
            let ramp_mm = 0.5 * peak * ramp_s;
            let cruise_s = ((length - 2.0 * ramp_mm) / peak).max(0.0);
            let a = sign * self.accel_mm_s2;
            let v = sign * peak;
            segments.push(Segment::new(t, from, 0.0, a, ramp_s));
            t += ramp_s;
            let x1 = from + sign * ramp_mm;
            segments.push(Segment::new(t, x1, v, 0.0, cruise_s));
            t += cruise_s;
            segments.push(Segment::new(t, x1 + v * cruise_s, v, -a, ramp_s));
            t += ramp_s;
        }
        let record = if self.run_up {
            let first = segments.first().map_or(0.0, |s| s.t0 + s.duration_s);
            let last = segments.last().map_or(t, |s| s.t0);
            (first, last)
        } else {
            (0.0, t)
        };
        RailMotion { segments, record }
    }
}

/// Reports are kept from this long before the first return to this long after the last,
/// so the track covers every return at any simulated offset below it, s.
const TRACK_MARGIN_S: f64 = 0.25;

/// A piece of the motion at constant acceleration.
#[derive(Debug, Clone, Copy)]
struct Segment {
    t0: f64,
    x0: f64,
    v0: f64,
    a: f64,
    duration_s: f64,
}

impl Segment {
    fn new(t0: f64, x0: f64, v0: f64, a: f64, duration_s: f64) -> Segment {
        Segment {
            t0,
            x0,
            v0,
            a,
            duration_s,
        }
    }

    fn at(&self, t: f64) -> f64 {
        let dt = (t - self.t0).clamp(0.0, self.duration_s);
        self.x0 + self.v0 * dt + 0.5 * self.a * dt * dt
    }
}

/// The rail's true position over time (t = 0 at the start of the motion) and the window
/// the lidar records.
struct RailMotion {
    segments: Vec<Segment>,
    record: (f64, f64),
}

impl RailMotion {
    /// x(t); at rest at the ends before and after the motion.
    fn position_mm(&self, t: f64) -> f64 {
        let i = self.segments.partition_point(|s| s.t0 <= t).max(1) - 1;
        self.segments.get(i).map_or(0.0, |s| s.at(t))
    }
}

/// A continuous capture to simulate: the scene, lidar and direction of `base` (its
/// `rail_mm` and `revolutions_per_stop` are not used) and the sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContinuousConfig {
    /// Scene, lidar, direction, radius label.
    pub base: SimConfig,
    /// The rail's motion and clocks.
    pub sweep: Sweep,
}

impl ContinuousConfig {
    /// The same capture with a perfect lidar ([`SimConfig::noise_free`]) on a rail that
    /// moves exactly as its interpolated reports (`exact_track`): the solver's model holds
    /// exactly.
    pub fn noise_free(&self) -> ContinuousConfig {
        ContinuousConfig {
            base: self.base.noise_free(),
            sweep: Sweep {
                exact_track: true,
                ..self.sweep.clone()
            },
        }
    }
}

/// What the truth file adds for a continuous session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepTruth {
    /// The true lidar-rail time offset τ, s.
    pub time_offset_s: f64,
    /// The sweep simulated.
    pub sweep: Sweep,
    /// Rail reports written to the track.
    pub reports: usize,
    /// Rail reports dropped.
    pub dropped_reports: usize,
    /// Recording time, s.
    pub duration_s: f64,
}

/// The configuration of a named continuous scenario (see [`CONTINUOUS_SCENARIOS`]).
pub fn continuous_scenario(name: &str) -> Option<ContinuousConfig> {
    let base = crate::sim::scenario("paper-like")?;
    let sweep = Sweep {
        start_mm: 0.0,
        end_mm: 170.0,
        passes: 2,
        feeds_mm_s: vec![20.0],
        accel_mm_s2: 200.0,
        run_up: false,
        revolutions_per_s: 10.0,
        report_hz: 25.0,
        report_jitter_s: 0.002,
        report_drop_prob: 0.05,
        time_offset_s: 0.020,
        exact_track: false,
        clock_origin_s: 100.0,
    };
    let cfg = match name {
        "continuous" => ContinuousConfig { base, sweep },
        "continuous-one-pass" => ContinuousConfig {
            base,
            sweep: Sweep {
                passes: 1,
                run_up: true,
                ..sweep
            },
        },
        "continuous-varied" => ContinuousConfig {
            base,
            sweep: Sweep {
                feeds_mm_s: vec![10.0, 30.0],
                accel_mm_s2: 100.0,
                time_offset_s: -0.035,
                ..sweep
            },
        },
        "continuous-noise-free" => ContinuousConfig { base, sweep }.noise_free(),
        _ => return None,
    };
    let mut cfg = cfg;
    cfg.base.name = name.to_owned();
    cfg.base.notes = CONTINUOUS_SCENARIOS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, about)| (*about).to_owned())
        .unwrap_or_default();
    Some(cfg)
}

/// The rail track: reports from [`TRACK_MARGIN_S`] before `record.0` to as long after
/// `record.1`, stamped late by τ with jitter, some dropped. Returns the track and the
/// number dropped.
fn report_track(
    sweep: &Sweep,
    motion: &RailMotion,
    clock: f64,
    rng: &mut ChaCha20Rng,
) -> (RailTrack, usize) {
    let period = 1.0 / sweep.report_hz;
    let (t0, t1) = motion.record;
    let count = (((t1 - t0) + 2.0 * TRACK_MARGIN_S) / period).ceil() as usize + 1;
    let mut track = RailTrack {
        t_s: Vec::with_capacity(count),
        rail_mm: Vec::with_capacity(count),
    };
    let mut dropped = 0;
    let max_jitter = 0.4 * period;
    for k in 0..count {
        let s = t0 - TRACK_MARGIN_S + k as f64 * period;
        let z: f64 = rng.sample(StandardNormal);
        let u: f64 = rng.random();
        let kept_always = k < 2 || k + 2 >= count;
        if !kept_always && u < sweep.report_drop_prob {
            dropped += 1;
            continue;
        }
        let jitter = (z * sweep.report_jitter_s).clamp(-max_jitter, max_jitter);
        track
            .t_s
            .push(clock + (s - t0) + sweep.time_offset_s + jitter);
        track
            .rail_mm
            .push((motion.position_mm(s) * 1000.0).round() / 1000.0);
    }
    (track, dropped)
}

/// Simulates a continuous session and its truth.
///
/// ```
/// use railcal::sim::continuous::{continuous_scenario, try_simulate_continuous};
///
/// let cfg = continuous_scenario("continuous").expect("a named scenario");
/// let (session, truth) = try_simulate_continuous(&cfg, 1).expect("valid");
/// assert_eq!(session.motion, railcal::model::Motion::Continuous);
/// assert!(session.stops.len() > 150, "one stop per revolution");
/// assert_eq!(truth.continuous.expect("sweep truth").time_offset_s, 0.020);
/// ```
///
/// # Errors
/// The configuration is invalid.
pub fn try_simulate_continuous(
    cfg: &ContinuousConfig,
    seed: u64,
) -> Result<(Session, Truth), SimError> {
    let base = &cfg.base;
    let sweep = &cfg.sweep;
    base.validate()?;
    sweep.check()?;
    let direction = base.unit_direction()?;
    let scene = base.scene.prepare()?;
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    let motion = sweep.motion();
    let clock = sweep.clock_origin_s;
    let (t_rec0, t_rec1) = motion.record;
    let (track, dropped) = report_track(sweep, &motion, clock, &mut rng);
    let revolutions = ((t_rec1 - t_rec0) * sweep.revolutions_per_s).floor() as usize;
    let rays = base.lidar.rays_per_revolution();
    let beam_dt = 1.0 / (rays as f64 * sweep.revolutions_per_s);
    // The session clock of beam i of revolution m.
    let beam_time =
        |m: usize, i: usize| clock + m as f64 / sweep.revolutions_per_s + i as f64 * beam_dt;
    let lidar_rail_mm = |t: f64| {
        if sweep.exact_track {
            track
                .sample(t + sweep.time_offset_s)
                .map_or(0.0, |s| s.rail_mm)
        } else {
            motion.position_mm(t - clock + t_rec0)
        }
    };
    let reported = |t: f64| track.sample(t).map_or(0.0, |s| s.rail_mm);
    let rail0 = reported(beam_time(0, 0));
    let mut stops = Vec::with_capacity(revolutions);
    let mut labels = Vec::with_capacity(revolutions);
    for m in 0..revolutions {
        let start = if base.lidar.random_start {
            rng.random_range(0.0..360.0)
        } else {
            0.0
        };
        let origin = |i: usize| lidar_origin_mm(direction, lidar_rail_mm(beam_time(m, i)) - rail0);
        let (mut scan, l) = scan_revolution_moving(&scene, &base.lidar, origin, start, &mut rng);
        scan.t_s = Some((0..scan.angle_deg.len()).map(|i| beam_time(m, i)).collect());
        stops.push(Stop {
            rail_mm: reported(beam_time(m, 0)),
            scans: vec![scan],
        });
        labels.push(vec![l]);
    }
    if stops.is_empty() {
        return Err(SimError::Config(
            "sweep: shorter than one lidar revolution".into(),
        ));
    }
    let per_stop = SimConfig {
        rail_mm: stops.iter().map(|s: &Stop| s.rail_mm).collect(),
        revolutions_per_stop: 1,
        ..base.clone()
    };
    let mut session = crate::sim::session_of(base, seed, stops);
    session.motion = Motion::Continuous;
    session.rail_track = Some(track);
    let mut truth = Truth::new(&per_stop, seed, direction, labels);
    truth.continuous = Some(SweepTruth {
        time_offset_s: sweep.time_offset_s,
        sweep: sweep.clone(),
        reports: session.rail_track.as_ref().map_or(0, |t| t.t_s.len()),
        dropped_reports: dropped,
        duration_s: revolutions as f64 / sweep.revolutions_per_s,
    });
    Ok((session, truth))
}
