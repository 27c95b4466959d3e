//! The simulated rig: a virtual lidar riding a virtual rail through a simulated scene,
//! behind the same traits as real devices ([`LidarSource`], [`RailDevice`]).
//!
//! - [`SimRail`]: a rail whose moves are rest-to-rest trapezoids in speed (ramps of
//!   [`SimRigConfig::rail_accel_mm_per_s2`] at both ends, a triangle when a move is too
//!   short to reach its speed): [`move_to`](RailLogic::move_to) and homing at
//!   [`SimRigConfig::rail_speed_mm_per_s`], [`sweep_to`](RailLogic::sweep_to) at the feed
//!   it is given. Feed hold stops the carriage at once and resume continues the move;
//!   homing goes to the lower limit; travel limits are checked before a move starts.
//!   The rail reports its position every [`SimRigConfig::position_interval_s`], and every
//!   1/[`SimRigConfig::sweep_report_hz`] during a sweep; each report is the true position
//!   at the instant it was measured, stamped on receipt late by
//!   [`SimRigConfig::time_offset_s`] with jitter, and a few are lost (see
//!   [`reports`]). A move ends ([`RailEvent::MoveDone`]) with the report that shows it
//!   stopped, like a stepper controller's Idle; the carriage then keeps vibrating for
//!   [`SimRigConfig::vibration_s`] (a decaying sway of the lidar origin across and along
//!   the rail), which is what the capture sequencer's settle guard exists for.
//! - [`SimLidar`]: streams revolutions in (clock) real time at
//!   [`SimRigConfig::revolution_hz`]. Return i of a revolution starting at t₀ is taken at
//!   t₀ + i/(n·f) (n returns, f revolutions per second; its `t_s`) and ray-cast from where
//!   the (vibrating) carriage is at that instant: origin = (rail_mm(t) − `reference_mm`)·v
//!   + sway(t). A sweep at speed u thus spreads one revolution over u/f of rail.
//! - [`SimRig::new`] builds both over one shared motion history (module `carriage`);
//!   [`SimRigControl`] unplugs either device (for tests of disconnects).
//!
//! The scene defaults to [`default_config`]: the simulator's "cluttered" scenario (floor,
//! two walls, a box, a pole beside the 114 mm ball) plus a stand under the ball. The true
//! direction v is configurable ([`SimRigConfig::with_direction`]). Time is a [`Clock`]: a
//! scaled clock runs the whole rig (and the sequencer) faster than real time. Given the
//! seed and the instants at which commands arrive, everything the rig produces is
//! reproducible: the lidar's noise and the reports' jitter and losses come from two
//! seeded streams.

mod carriage;
pub mod reports;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

use self::carriage::Carriage;
use self::reports::{Latency, Outbox};
use super::clock::Clock;
use super::rail::{RailError, RailEvent, RailLogic, RailState, TravelLimits};
use super::rail_driver::RailDevice;
use super::source::{LidarSource, Revolution, SourceCounters, SourceError};
use crate::model::{LidarInfo, RailInfo, Scan};
use crate::sim::{
    CylinderShape, LidarModel, PreparedScene, SimConfig, SimError, scan_revolution_moving, scenario,
};

/// Highest sweep feed accepted, mm/min (as the GRBL rail's limit).
const MAX_FEED_MM_PER_MIN: f64 = 1.0e6;
/// Largest |time offset| accepted, s.
const MAX_TIME_OFFSET_S: f64 = 1.0;
/// Mixed into the seed for the rail's report stream (independent of the lidar's noise).
const RAIL_SEED_SALT: u64 = 0x5241_494C_5245_5054;

/// Everything that defines a simulated rig.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRigConfig {
    /// Scene, lidar model and true direction v (its `rail_mm` and
    /// `revolutions_per_stop` are not used). Default: [`default_config`].
    pub sim: SimConfig,
    /// Seed of the lidar's noise and of the rail reports' jitter and losses. Default: 1.
    pub seed: u64,
    /// Revolutions per clock second. Default: 10.
    pub revolution_hz: f64,
    /// Speed of moves and homing, mm per clock second. Default: 50.
    pub rail_speed_mm_per_s: f64,
    /// Acceleration of the ramps at both ends of every move and sweep, mm/s². Default:
    /// 500 (a belt rail's GRBL `$120` is typically 100 to 1000): 0.1 s and 2.5 mm of ramp
    /// at 50 mm/s, 0.04 s and 0.4 mm at 20 mm/s.
    pub rail_accel_mm_per_s2: f64,
    /// Travel limits. Default: [0, 400] mm.
    pub limits: TravelLimits,
    /// Rail position at start, mm. Default: 0.
    pub start_mm: f64,
    /// Rail position of the simulator's frame 0 (travel = rail_mm − reference), mm.
    /// Default: 0.
    pub reference_mm: f64,
    /// Peak sway of the carriage just after a move, mm. Default: 6.
    pub vibration_mm: f64,
    /// How long the sway lasts after a move (it decays to 0), clock s. Default: 0.4.
    pub vibration_s: f64,
    /// Interval between position reports outside sweeps, clock s. Default: 0.2.
    pub position_interval_s: f64,
    /// Position reports per clock second during a sweep, at least 10 (what a continuous
    /// capture needs). Default: 20 (the rate at which the GRBL rail polls its status
    /// during a sweep).
    pub sweep_report_hz: f64,
    /// True lidar–rail time offset τ: every position report is stamped on receipt this
    /// long after the instant it describes, on average, s (the format's `time_offset_s`:
    /// positive = the rail's reports arrive late). Default: 0.02 (USB serial, a 115200
    /// baud status line and the host's scheduling add up to tens of ms).
    pub time_offset_s: f64,
    /// σ of the zero-mean Gaussian jitter of the receipt stamps (clamped to ±0.4 report
    /// periods), s. Default: 0.001 (the OS's scheduling of the reading thread).
    pub report_jitter_s: f64,
    /// Probability that a position report is lost (never the one that ends a move).
    /// Default: 0.02.
    pub report_drop_prob: f64,
    /// The time base. Default: the real clock.
    pub clock: Clock,
}

/// The default scene: the "cluttered" scenario (floor, walls, a box, a pole) with a stand
/// under the ball.
#[must_use]
pub fn default_config() -> SimConfig {
    let mut cfg = scenario("cluttered").unwrap_or_else(fallback_config);
    if let Some(s) = cfg.scene.sphere.clone() {
        let up = Vector3::from(cfg.direction).normalize();
        let c = Vector3::from(s.center_mm);
        // The floor of "cluttered" is 250 mm below frame 0's origin.
        let height = up.dot(&c) + 250.0;
        let base = c - up * height;
        cfg.scene.cylinders.push(CylinderShape {
            name: "stand".to_owned(),
            base_mm: [base.x, base.y, base.z],
            axis: [up.x, up.y, up.z],
            radius_mm: 15.0,
            // Up into the ball, so the stand meets it.
            height_mm: Some((height - 0.8 * s.radius_mm).max(1.0)),
            reflectivity: 0.6,
        });
    }
    cfg.name = "sim-rig".to_owned();
    cfg.notes = "simulated rig: ball on a stand, floor, two walls, a box, a pole".to_owned();
    cfg
}

fn fallback_config() -> SimConfig {
    // "cluttered" is one of the built-in names; keep a valid fallback all the same.
    crate::sim::scenario("paper-like").unwrap_or_else(|| SimConfig {
        name: String::new(),
        notes: String::new(),
        scene: crate::sim::Scene::default(),
        file_sphere_radius_mm: None,
        direction: [0.0, 0.0, 1.0],
        rail_toward: crate::model::RailToward::PlusZ,
        rail_mm: vec![0.0],
        revolutions_per_stop: 1,
        lidar: LidarModel::default(),
        rail_error: crate::sim::RailError::default(),
    })
}

impl Default for SimRigConfig {
    fn default() -> Self {
        Self {
            sim: default_config(),
            seed: 1,
            revolution_hz: 10.0,
            rail_speed_mm_per_s: 50.0,
            rail_accel_mm_per_s2: 500.0,
            limits: TravelLimits {
                min_mm: 0.0,
                max_mm: 400.0,
            },
            start_mm: 0.0,
            reference_mm: 0.0,
            vibration_mm: 6.0,
            vibration_s: 0.4,
            position_interval_s: 0.2,
            sweep_report_hz: 20.0,
            time_offset_s: 0.02,
            report_jitter_s: 0.001,
            report_drop_prob: 0.02,
            clock: Clock::real(),
        }
    }
}

impl SimRigConfig {
    /// The same rig with true direction `v` (normalised; v_z must have the sign of the
    /// scene's `rail_toward`).
    #[must_use]
    pub fn with_direction(mut self, v: [f64; 3]) -> Self {
        self.sim.direction = v;
        self
    }

    /// The same rig on `clock`.
    #[must_use]
    pub fn with_clock(mut self, clock: Clock) -> Self {
        self.clock = clock;
        self
    }

    /// A rig for checking motion: the rail along `v` (as [`with_direction`](Self::with_direction)),
    /// a plane perpendicular to it `distance_mm` ahead of frame 0 and nothing else, a
    /// noise-free lidar and no sway. A return at angle θ with range r was then taken with
    /// the carriage at `reference_mm + distance_mm − r·(v̂·u)`, u = (cos θ, sin θ, 0): its
    /// range tells where the carriage was at that return's time.
    #[must_use]
    pub fn facing_plane_across_rail(v: [f64; 3], distance_mm: f64) -> Self {
        let mut cfg = Self {
            vibration_mm: 0.0,
            ..Self::default()
        }
        .with_direction(v);
        cfg.sim.scene = crate::sim::Scene {
            planes: vec![crate::sim::PlaneShape {
                name: "across the rail".into(),
                normal: v,
                offset_mm: distance_mm,
                bounds: None,
                reflectivity: 0.6,
            }],
            ..crate::sim::Scene::default()
        };
        cfg.sim.lidar = cfg.sim.lidar.noise_free();
        cfg
    }

    /// The true unit direction v.
    ///
    /// # Errors
    /// As [`SimConfig::unit_direction`].
    pub fn true_direction(&self) -> Result<[f64; 3], SimError> {
        self.sim.unit_direction()
    }
}

#[derive(Debug)]
struct Shared {
    carriage: Mutex<Carriage>,
    lidar_unplugged: AtomicBool,
    rail_unplugged: AtomicBool,
}

impl Shared {
    /// A copy of the motion history (the lidar casts a whole revolution from one copy).
    fn carriage(&self) -> Option<Carriage> {
        self.carriage.lock().ok().map(|c| c.clone())
    }

    /// True carriage position at `t_s`, mm (0 if the lock was poisoned, which no code
    /// path here can do: nothing panics while holding it).
    fn position_mm(&self, t_s: f64) -> f64 {
        self.carriage.lock().map_or(0.0, |c| c.position_mm(t_s))
    }

    fn change<R>(&self, f: impl FnOnce(&mut Carriage) -> R) -> Option<R> {
        self.carriage.lock().ok().map(|mut c| f(&mut c))
    }
}

/// Unplugs the simulated devices (tests of disconnects). Cheap to clone.
#[derive(Debug, Clone)]
pub struct SimRigControl {
    shared: Arc<Shared>,
}

impl SimRigControl {
    /// The lidar's next `next_revolution` fails with [`SourceError::Disconnected`].
    pub fn unplug_lidar(&self) {
        self.shared.lidar_unplugged.store(true, Ordering::SeqCst);
    }

    /// The rail's next `pump` fails (the link is gone).
    pub fn unplug_rail(&self) {
        self.shared.rail_unplugged.store(true, Ordering::SeqCst);
    }

    /// Where the carriage is (true motion, without the sway), mm, at clock time `now_s`
    /// of the rig's clock (now or a recent past instant). Keeps answering after the rail
    /// itself was dropped.
    #[must_use]
    pub fn carriage_mm(&self, now_s: f64) -> f64 {
        self.shared.position_mm(now_s)
    }

    /// The carriage's true velocity at clock time `now_s` (as [`carriage_mm`](Self::carriage_mm)),
    /// mm/s, signed along the rail.
    #[must_use]
    pub fn carriage_velocity_mm_per_s(&self, now_s: f64) -> f64 {
        self.shared
            .carriage
            .lock()
            .map_or(0.0, |c| c.velocity_mm_per_s(now_s))
    }
}

/// A simulated rig: its lidar, its rail and the control to unplug them.
#[derive(Debug)]
pub struct SimRig {
    /// The virtual lidar.
    pub lidar: SimLidar,
    /// The virtual rail.
    pub rail: SimRail,
    /// Unplugs either.
    pub control: SimRigControl,
}

impl SimRig {
    /// Builds a rig.
    ///
    /// # Errors
    /// The scene or lidar is invalid, or a rate, speed, acceleration, time, probability or
    /// start position is not usable.
    pub fn new(cfg: &SimRigConfig) -> Result<Self, SimError> {
        cfg.sim.validate()?;
        check_rig(cfg)?;
        let shared = Arc::new(Shared {
            carriage: Mutex::new(Carriage::at_rest(cfg.start_mm, cfg.rail_accel_mm_per_s2)),
            lidar_unplugged: AtomicBool::new(false),
            rail_unplugged: AtomicBool::new(false),
        });
        let v = cfg.sim.unit_direction()?;
        let v = Vector3::new(v[0], v[1], v[2]);
        // Sway: mostly across the rail (in the scan plane, diagonal), a little along it.
        let across = v.cross(&Vector3::new(0.3, -0.2, 1.0)).try_normalize(1e-9);
        let across = across.unwrap_or_else(Vector3::x);
        let lidar = SimLidar {
            shared: Arc::clone(&shared),
            scene: cfg.sim.scene.prepare()?,
            model: cfg.sim.lidar.clone(),
            mount: Mount {
                direction: v,
                sway_dir: (across * 0.95 + v * 0.3).normalize(),
                reference_mm: cfg.reference_mm,
                vibration_mm: cfg.vibration_mm,
                vibration_s: cfg.vibration_s,
            },
            rng: ChaCha20Rng::seed_from_u64(cfg.seed),
            period_s: 1.0 / cfg.revolution_hz,
            next_due_s: None,
            clock: cfg.clock,
            counters: SourceCounters::default(),
            rail_toward: cfg.sim.rail_toward,
        };
        let now = cfg.clock.now_s();
        let rail = SimRail {
            shared: Arc::clone(&shared),
            limits: cfg.limits,
            clock: cfg.clock,
            state: RailState::Idle,
            op: RailOp::None,
            events: vec![
                RailEvent::Connected {
                    firmware: "railcal simulated rail".to_owned(),
                },
                RailEvent::State(RailState::Idle),
                RailEvent::Position {
                    position_mm: cfg.start_mm,
                    received_s: Some(now),
                },
            ]
            .into(),
            speed_mm_per_s: cfg.rail_speed_mm_per_s,
            position_interval_s: cfg.position_interval_s,
            sweep_interval_s: 1.0 / cfg.sweep_report_hz,
            // On the clock's grid of report intervals, whenever the rig was made.
            next_report_s: ((now / cfg.position_interval_s).floor() + 1.0)
                * cfg.position_interval_s,
            arrival_pending: false,
            latency: Latency::new(
                cfg.time_offset_s,
                cfg.report_jitter_s,
                cfg.report_drop_prob,
                cfg.seed ^ RAIL_SEED_SALT,
            ),
            outbox: Outbox::default(),
        };
        Ok(Self {
            lidar,
            rail,
            control: SimRigControl { shared },
        })
    }
}

/// Checks the rig's own parameters (not the scene's).
fn check_rig(cfg: &SimRigConfig) -> Result<(), SimError> {
    let bad = |what: &str| Err(SimError::Config(format!("sim rig: {what}")));
    let positive = |x: f64| x.is_finite() && x > 0.0;
    let non_negative = |x: f64| x.is_finite() && x >= 0.0;
    if !(positive(cfg.revolution_hz) && cfg.revolution_hz <= 1e4) {
        return bad("revolution_hz must be in (0, 10000]");
    }
    if !(positive(cfg.rail_speed_mm_per_s) && positive(cfg.rail_accel_mm_per_s2)) {
        return bad("rail_speed_mm_per_s and rail_accel_mm_per_s2 must be positive");
    }
    if !(non_negative(cfg.vibration_mm) && non_negative(cfg.vibration_s)) {
        return bad("vibration_mm and vibration_s must be >= 0");
    }
    if !positive(cfg.position_interval_s) {
        return bad("position_interval_s must be positive");
    }
    // What `RailLogic::sweep_to` promises a continuous capture.
    if !(cfg.sweep_report_hz.is_finite() && (10.0..=1e4).contains(&cfg.sweep_report_hz)) {
        return bad("sweep_report_hz must be in [10, 10000]");
    }
    if !(cfg.time_offset_s.is_finite() && cfg.time_offset_s.abs() <= MAX_TIME_OFFSET_S) {
        return bad("time_offset_s must be finite, at most 1 s either way");
    }
    if !(non_negative(cfg.report_jitter_s) && (0.0..1.0).contains(&cfg.report_drop_prob)) {
        return bad("report_jitter_s must be >= 0 and report_drop_prob in [0, 1)");
    }
    if !cfg.limits.contains(cfg.start_mm) || !cfg.reference_mm.is_finite() {
        return bad("start_mm must be inside the limits, reference_mm finite");
    }
    Ok(())
}

/// Where the lidar sits on the carriage and how the carriage sways.
#[derive(Debug, Clone, Copy)]
struct Mount {
    direction: Vector3<f64>,
    sway_dir: Vector3<f64>,
    reference_mm: f64,
    vibration_mm: f64,
    vibration_s: f64,
}

impl Mount {
    /// Where the lidar origin is at clock time `t_s`, in the simulator's frame 0.
    fn origin_at(&self, carriage: &Carriage, t_s: f64) -> Point3<f64> {
        let rail_mm = carriage.position_mm(t_s);
        let sway = match carriage.last_stop_s(t_s) {
            Some(t_stop) if self.vibration_s > 0.0 && t_s - t_stop < self.vibration_s => {
                let dt = t_s - t_stop;
                let decay = 1.0 - dt / self.vibration_s;
                // 3.3 Hz, not a divisor of usual revolution rates.
                self.vibration_mm * decay * decay * (2.0 * std::f64::consts::PI * 3.3 * dt).cos()
            }
            _ => 0.0,
        };
        Point3::from(self.direction * (rail_mm - self.reference_mm) + self.sway_dir * sway)
    }
}

/// The virtual lidar of a [`SimRig`].
#[derive(Debug)]
pub struct SimLidar {
    shared: Arc<Shared>,
    scene: PreparedScene,
    model: LidarModel,
    mount: Mount,
    rng: ChaCha20Rng,
    period_s: f64,
    next_due_s: Option<f64>,
    clock: Clock,
    counters: SourceCounters,
    rail_toward: crate::model::RailToward,
}

impl SimLidar {
    /// The revolution that ends at clock time `end_s`: return i at
    /// `end_s − period + i·period/n`, each cast from the carriage's position at its time.
    fn revolution_ending_at(&mut self, end_s: f64) -> Scan {
        let start_s = end_s - self.period_s;
        let n = self.model.rays_per_revolution();
        let beam_s = self.period_s / n as f64;
        let t_s: Vec<f64> = (0..n).map(|i| start_s + i as f64 * beam_s).collect();
        let carriage = self
            .shared
            .carriage()
            .unwrap_or_else(|| Carriage::at_rest(self.mount.reference_mm, 1.0));
        let start_deg = if self.model.random_start {
            self.rng.random_range(0.0..360.0)
        } else {
            0.0
        };
        let mount = self.mount;
        let origin = |i: usize| mount.origin_at(&carriage, start_s + i as f64 * beam_s);
        let (mut scan, _) =
            scan_revolution_moving(&self.scene, &self.model, origin, start_deg, &mut self.rng);
        scan.t_s = Some(t_s);
        scan
    }
}

impl LidarSource for SimLidar {
    fn info(&self) -> LidarInfo {
        let q = self.model.noise.quantisation_mm;
        let v = self.mount.direction;
        let mut extra = serde_json::Map::new();
        extra.insert(
            "simulated".to_owned(),
            serde_json::Value::String(format!(
                "true v = [{:.6}, {:.6}, {:.6}], rail toward {}",
                v.x,
                v.y,
                v.z,
                self.rail_toward.as_str()
            )),
        );
        LidarInfo {
            model: Some(format!("{} (simulated)", self.model.model)),
            range_resolution_mm: (q > 0.0).then_some(q),
            angle_step_deg: Some(self.model.angle_step_deg),
            extra,
        }
    }

    fn next_revolution(&mut self, max_wait: Duration) -> Result<Option<Revolution>, SourceError> {
        if self.shared.lidar_unplugged.load(Ordering::SeqCst) {
            return Err(SourceError::Disconnected(
                "simulated lidar unplugged".to_owned(),
            ));
        }
        let now = self.clock.now_s();
        let due = *self.next_due_s.get_or_insert(now + self.period_s);
        if now < due {
            let wait = self.clock.wall(due - now).min(max_wait);
            std::thread::sleep(wait);
            if self.clock.now_s() < due {
                return Ok(None);
            }
        }
        let now = self.clock.now_s();
        // A real lidar does not queue revolutions: when we fell behind, skip ahead.
        let end_s = if now - due > self.period_s { now } else { due };
        self.next_due_s = Some(end_s + self.period_s);
        let scan = self.revolution_ending_at(end_s);
        let seq = self.counters.revolutions;
        self.counters.revolutions += 1;
        self.counters.frames_ok += 1;
        Ok(Some(Revolution {
            scan,
            received: Instant::now(),
            seq,
        }))
    }

    fn counters(&self) -> SourceCounters {
        self.counters
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum RailOp {
    None,
    Move {
        target_mm: f64,
        speed_mm_per_s: f64,
        /// A sweep: reports at the sweep rate while it lasts.
        sweep: bool,
    },
    Home,
}

/// What the rail delivers once its receipt time has come.
#[derive(Debug, Clone, PartialEq)]
enum Outgoing {
    /// A position report.
    Report(RailEvent),
    /// The report that showed the move ended has arrived: the move is done.
    Arrived,
}

/// The virtual rail of a [`SimRig`].
#[derive(Debug)]
pub struct SimRail {
    shared: Arc<Shared>,
    limits: TravelLimits,
    clock: Clock,
    state: RailState,
    op: RailOp,
    events: std::collections::VecDeque<RailEvent>,
    speed_mm_per_s: f64,
    position_interval_s: f64,
    sweep_interval_s: f64,
    /// True time of the next periodic report, clock s.
    next_report_s: f64,
    /// The current move's end has not been measured yet.
    arrival_pending: bool,
    latency: Latency,
    outbox: Outbox<Outgoing>,
}

impl SimRail {
    fn set_state(&mut self, s: RailState) {
        if self.state != s {
            self.state = s;
            self.events.push_back(RailEvent::State(s));
        }
    }

    /// Position reports lost so far (by [`SimRigConfig::report_drop_prob`]).
    #[must_use]
    pub fn dropped_reports(&self) -> u64 {
        self.latency.dropped()
    }

    fn check_ready(&self) -> Result<(), RailError> {
        match self.state {
            RailState::Idle => Ok(()),
            s => Err(RailError::Busy {
                state: s,
                doing: match self.op {
                    RailOp::Move { target_mm, .. } => {
                        format!("a move to {target_mm} mm is in progress")
                    }
                    RailOp::Home => "homing".to_owned(),
                    RailOp::None => "held".to_owned(),
                },
            }),
        }
    }

    /// The interval between periodic reports now.
    fn report_interval_s(&self) -> f64 {
        let sweeping = matches!(self.op, RailOp::Move { sweep: true, .. })
            && (self.arrival_pending || self.state == RailState::Hold);
        if sweeping {
            self.sweep_interval_s
        } else {
            self.position_interval_s
        }
    }

    /// The next measurement: its true time and whether it is the one that ends the move.
    fn next_measurement(&self, arrival_s: f64) -> (f64, bool) {
        if self.arrival_pending && arrival_s <= self.next_report_s {
            (arrival_s, true)
        } else {
            (self.next_report_s, false)
        }
    }

    /// Advances the simulation to `now_s`: measures every report due by then (in time
    /// order, from the motion history), then delivers what has been received by then.
    fn step_at(&mut self, now_s: f64) {
        if let Some(carriage) = self.shared.carriage() {
            let arrival_s = carriage.current().arrival_s();
            loop {
                let (t, arrival) = self.next_measurement(arrival_s);
                if t > now_s {
                    break;
                }
                let period = self.report_interval_s();
                if let Some(received_s) = self.latency.stamp(t, period, !arrival) {
                    let report = RailEvent::Position {
                        position_mm: carriage.position_mm(t),
                        received_s: Some(received_s),
                    };
                    self.outbox.push(received_s, Outgoing::Report(report));
                    if arrival {
                        self.outbox.push(received_s, Outgoing::Arrived);
                    }
                }
                if arrival {
                    self.arrival_pending = false;
                    self.next_report_s = t + self.position_interval_s;
                } else {
                    self.next_report_s = t + period;
                }
            }
        }
        while let Some(out) = self.outbox.pop_due(now_s) {
            match out {
                Outgoing::Report(ev) => self.events.push_back(ev),
                Outgoing::Arrived => self.finish_op(),
            }
        }
    }

    /// The controller saw the move (or homing) end.
    fn finish_op(&mut self) {
        let op = std::mem::replace(&mut self.op, RailOp::None);
        let at_mm = self.shared.carriage().map_or(0.0, |c| c.current().to_mm);
        self.set_state(RailState::Idle);
        match op {
            RailOp::Move { target_mm, .. } => self.events.push_back(RailEvent::MoveDone {
                target_mm,
                position_mm: at_mm,
            }),
            RailOp::Home => self.events.push_back(RailEvent::Homed),
            RailOp::None => {}
        }
    }

    /// Starts the carriage towards `to_mm` at `speed_mm_per_s` at `now_s` for `op`.
    fn start(
        &mut self,
        now_s: f64,
        op: RailOp,
        to_mm: f64,
        speed_mm_per_s: f64,
    ) -> Result<(), RailError> {
        let started = self
            .shared
            .change(|c| c.start_move(now_s, to_mm, speed_mm_per_s).is_ok());
        if started != Some(true) {
            return Err(RailError::InvalidConfig(format!(
                "cannot plan a move to {to_mm} mm at {speed_mm_per_s} mm/s"
            )));
        }
        self.op = op;
        self.arrival_pending = true;
        Ok(())
    }

    fn move_at(
        &mut self,
        now_s: f64,
        target_mm: f64,
        speed_mm_per_s: f64,
        sweep: bool,
    ) -> Result<(), RailError> {
        self.limits.check(target_mm)?;
        self.step_at(now_s);
        self.check_ready()?;
        let op = RailOp::Move {
            target_mm,
            speed_mm_per_s,
            sweep,
        };
        self.start(now_s, op, target_mm, speed_mm_per_s)?;
        if sweep {
            // The track starts where the sweep does.
            self.next_report_s = now_s;
        }
        self.events.push_back(RailEvent::MoveAccepted { target_mm });
        self.set_state(RailState::Moving);
        Ok(())
    }

    fn sweep_at(
        &mut self,
        now_s: f64,
        target_mm: f64,
        feed_mm_per_min: f64,
    ) -> Result<(), RailError> {
        if !(feed_mm_per_min.is_finite()
            && feed_mm_per_min > 0.0
            && feed_mm_per_min <= MAX_FEED_MM_PER_MIN)
        {
            return Err(RailError::InvalidConfig(format!(
                "sweep feed {feed_mm_per_min} mm/min: must be in (0, {MAX_FEED_MM_PER_MIN}]"
            )));
        }
        self.move_at(now_s, target_mm, feed_mm_per_min / 60.0, true)
    }

    fn stop_at(&mut self, now_s: f64) {
        self.step_at(now_s);
        // Once the end of the move has been measured the carriage is at rest already: the
        // move completes as reported.
        if matches!(self.state, RailState::Moving | RailState::Homing) && self.arrival_pending {
            self.shared.change(|c| c.hold(now_s));
            self.arrival_pending = false;
            self.set_state(RailState::Hold);
        }
    }

    fn resume_at(&mut self, now_s: f64) -> Result<(), RailError> {
        self.step_at(now_s);
        if self.state != RailState::Hold {
            return Err(RailError::NotHeld { state: self.state });
        }
        let here = self.shared.position_mm(now_s);
        let (to, speed) = match self.op {
            RailOp::Move {
                target_mm,
                speed_mm_per_s,
                ..
            } => (target_mm, speed_mm_per_s),
            RailOp::Home => (self.limits.min_mm, self.speed_mm_per_s),
            RailOp::None => (here, self.speed_mm_per_s),
        };
        self.start(now_s, self.op, to, speed)?;
        self.set_state(match self.op {
            RailOp::Home => RailState::Homing,
            _ => RailState::Moving,
        });
        Ok(())
    }

    fn home_at(&mut self, now_s: f64) -> Result<(), RailError> {
        self.step_at(now_s);
        self.check_ready()?;
        self.start(now_s, RailOp::Home, self.limits.min_mm, self.speed_mm_per_s)?;
        self.set_state(RailState::Homing);
        Ok(())
    }

    /// When the simulation next has something to do: a measurement or a delivery, clock s.
    fn next_wake_s(&self) -> f64 {
        let arrival_s = self
            .shared
            .carriage()
            .map_or(f64::INFINITY, |c| c.current().arrival_s());
        let (measure_s, _) = self.next_measurement(arrival_s);
        self.outbox
            .next_due_s()
            .map_or(measure_s, |d| d.min(measure_s))
    }
}

impl RailLogic for SimRail {
    fn limits(&self) -> TravelLimits {
        self.limits
    }

    fn state(&self) -> RailState {
        self.state
    }

    fn position_mm(&self) -> Option<f64> {
        Some(self.shared.position_mm(self.clock.now_s()))
    }

    fn move_to(&mut self, target_mm: f64) -> Result<(), RailError> {
        let speed = self.speed_mm_per_s;
        self.move_at(self.clock.now_s(), target_mm, speed, false)
    }

    /// A move at `feed_mm_per_min` with the configured ramps, reporting at
    /// [`SimRigConfig::sweep_report_hz`] from its start until it ends.
    fn sweep_to(&mut self, target_mm: f64, feed_mm_per_min: f64) -> Result<(), RailError> {
        self.sweep_at(self.clock.now_s(), target_mm, feed_mm_per_min)
    }

    fn stop_now(&mut self) {
        self.stop_at(self.clock.now_s());
    }

    fn resume(&mut self) -> Result<(), RailError> {
        self.resume_at(self.clock.now_s())
    }

    fn home(&mut self) -> Result<(), RailError> {
        self.home_at(self.clock.now_s())
    }

    fn next_event(&mut self) -> Option<RailEvent> {
        self.events.pop_front()
    }
}

impl RailDevice for SimRail {
    fn info(&self) -> RailInfo {
        RailInfo {
            model: Some("railcal-sim".to_owned()),
            axis: Some("Z".to_owned()),
            ..RailInfo::default()
        }
    }

    fn pump(&mut self, max_wait: Duration) -> Result<(), String> {
        if self.shared.rail_unplugged.load(Ordering::SeqCst) {
            self.outbox.clear();
            self.arrival_pending = false;
            if let RailOp::Move { target_mm, .. } = std::mem::replace(&mut self.op, RailOp::None) {
                self.events.push_back(RailEvent::MoveFailed {
                    target_mm,
                    error: RailError::Disconnected,
                });
            }
            self.set_state(RailState::Disconnected);
            return Err("simulated rail unplugged".to_owned());
        }
        self.step_at(self.clock.now_s());
        // Sleep until the next report or delivery is due, or the wait is over.
        let left = self.next_wake_s() - self.clock.now_s();
        let wait = self.clock.wall(left).min(max_wait);
        std::thread::sleep(wait.max(Duration::from_micros(200)));
        self.step_at(self.clock.now_s());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scan_revolution;

    /// Steps `rail` from `from_s` to `to_s` every `dt_s`, returning each event with the
    /// clock time it was delivered.
    fn run(rail: &mut SimRail, from_s: f64, to_s: f64, dt_s: f64) -> Vec<(f64, RailEvent)> {
        let mut out = Vec::new();
        let steps = ((to_s - from_s) / dt_s).ceil() as usize;
        for k in 0..=steps {
            let t = (from_s + k as f64 * dt_s).min(to_s);
            rail.step_at(t);
            while let Some(ev) = rail.next_event() {
                out.push((t, ev));
            }
        }
        out
    }

    /// (received_s, position_mm) of every position report.
    fn reports(events: &[(f64, RailEvent)]) -> Vec<(f64, f64)> {
        events
            .iter()
            .filter_map(|(_, e)| e.stamped_position())
            .collect()
    }

    fn move_done_at(events: &[(f64, RailEvent)]) -> Option<(f64, f64)> {
        events.iter().find_map(|(t, e)| match e {
            RailEvent::MoveDone { position_mm, .. } => Some((*t, *position_mm)),
            _ => None,
        })
    }

    #[test]
    fn a_sweep_is_a_trapezoid_that_arrives_at_the_predicted_time() {
        let cfg = SimRigConfig::default();
        let rig = SimRig::new(&cfg).unwrap();
        let (mut rail, control) = (rig.rail, rig.control);
        run(&mut rail, 0.0, 1.0, 0.01);
        // 10 → 110 mm at 1200 mm/min = 20 mm/s, 500 mm/s²: T = D/v + v/a = 5.04 s.
        rail.move_at(1.0, 10.0, 50.0, false).unwrap();
        let events = run(&mut rail, 1.0, 3.0, 0.01);
        assert!(move_done_at(&events).is_some());
        let (t0, d, v, a) = (3.0, 100.0, 20.0, cfg.rail_accel_mm_per_s2);
        rail.sweep_at(t0, 110.0, v * 60.0).unwrap();
        let arrival = t0 + d / v + v / a;
        let dt = 1e-3;
        let mut last = (control.carriage_mm(t0), 0.0);
        let mut t = t0;
        while t < arrival + 0.5 {
            t += dt;
            let (x, u) = (
                control.carriage_mm(t),
                control.carriage_velocity_mm_per_s(t),
            );
            // Position and velocity continuous, acceleration bounded by a.
            assert!((x - last.0).abs() <= v * dt + 1e-9, "t {t}: x jumps");
            assert!(
                (u - last.1).abs() <= a * dt + 1e-9,
                "t {t}: v jumps {} -> {u}",
                last.1
            );
            assert!(u >= 0.0 && u <= v + 1e-12);
            last = (x, u);
        }
        // Ramps at both ends, cruise at the feed in between.
        assert!((control.carriage_velocity_mm_per_s(t0 + 0.5 * v / a) - 0.5 * v).abs() < 1e-9);
        assert!((control.carriage_velocity_mm_per_s(t0 + 2.0) - v).abs() < 1e-12);
        // In the cruise x lags the instant-speed position by half a ramp, v²/(2a).
        let lag = control.carriage_mm(t0 + 2.0) - (10.0 + v * 2.0);
        assert!((lag + v * v / (2.0 * a)).abs() < 1e-9, "{lag}");
        assert!(control.carriage_mm(arrival - 1e-6) < 110.0);
        assert_eq!(control.carriage_mm(arrival), 110.0);
        // MoveDone comes with the report that shows the stop, τ (± jitter) later.
        let events = run(&mut rail, t0, arrival + 1.0, 0.001);
        let (done_s, at) = move_done_at(&events).unwrap();
        assert_eq!(at, 110.0);
        let late = done_s - arrival - cfg.time_offset_s;
        assert!(late.abs() < 5.0 * cfg.report_jitter_s + 0.001, "{late}");
        assert_eq!(rail.state(), RailState::Idle);
    }

    #[test]
    fn a_short_sweep_is_a_triangle() {
        let cfg = SimRigConfig::default();
        let rig = SimRig::new(&cfg).unwrap();
        let (mut rail, control) = (rig.rail, rig.control);
        // 1 mm at 3000 mm/min never reaches 50 mm/s: peak √(a·D) ≈ 22.4 mm/s at half way.
        rail.sweep_at(1.0, 1.0, 3000.0).unwrap();
        let a = cfg.rail_accel_mm_per_s2;
        let half = (1.0 / a).sqrt();
        assert!(
            (control.carriage_velocity_mm_per_s(1.0 + half) - (a * 1.0f64).sqrt()).abs() < 1e-9
        );
        assert!((control.carriage_mm(1.0 + half) - 0.5).abs() < 1e-12);
        assert_eq!(control.carriage_mm(1.0 + 2.0 * half), 1.0);
        let events = run(&mut rail, 1.0, 2.0, 0.002);
        assert!(move_done_at(&events).is_some());
    }

    #[test]
    fn sweep_reports_come_at_the_sweep_rate_and_carry_the_offset() {
        let cfg = SimRigConfig::default();
        let rig = SimRig::new(&cfg).unwrap();
        let (mut rail, control) = (rig.rail, rig.control);
        run(&mut rail, 0.0, 1.0, 0.01);
        let (t0, v) = (1.0, 20.0);
        rail.sweep_at(t0, 200.0, v * 60.0).unwrap();
        let arrival = t0 + 200.0 / v + v / cfg.rail_accel_mm_per_s2;
        let events = run(&mut rail, t0, arrival + 0.5, 0.003);
        let track: Vec<(f64, f64)> = reports(&events)
            .into_iter()
            .filter(|(s, _)| *s >= t0 && *s <= arrival + 0.1)
            .collect();
        // 20 Hz less 2 % lost: at least 10 per second, positions increasing.
        let rate = track.len() as f64 / (arrival - t0);
        assert!(rate > 18.0 && rate < 20.5, "{rate} reports/s");
        assert!(
            track
                .windows(2)
                .all(|w| w[1].0 > w[0].0 && w[1].1 >= w[0].1)
        );
        // Each report is the true position τ + jitter before its stamp: the track at
        // t + τ is the carriage at t. Fit τ by golden-section search on the cruise.
        let model = crate::model::RailTrack {
            t_s: track.iter().map(|r| r.0).collect(),
            rail_mm: track.iter().map(|r| r.1).collect(),
        };
        let cost = |tau: f64| -> f64 {
            (0..2000)
                .map(|k| {
                    let t = t0 + 0.5 + 9.0 * f64::from(k) / 2000.0;
                    let x = model.sample(t + tau).map_or(f64::INFINITY, |s| s.rail_mm);
                    (x - control.carriage_mm(t)).powi(2)
                })
                .sum()
        };
        let tau = golden_min(cost, -0.1, 0.1);
        let err = tau - cfg.time_offset_s;
        assert!(
            err.abs() < 0.5 * cfg.report_jitter_s,
            "recovered offset {tau} vs true {}",
            cfg.time_offset_s
        );
        // Assuming no offset misplaces the rail by v·τ = 0.4 mm.
        assert!(
            cost(0.0) > 100.0 * cost(tau),
            "{} vs {}",
            cost(0.0),
            cost(tau)
        );
    }

    /// The minimum of a unimodal `f` on [lo, hi] (golden-section search, to 1e-9).
    fn golden_min(f: impl Fn(f64) -> f64, mut lo: f64, mut hi: f64) -> f64 {
        let g = 0.5 * (5f64.sqrt() - 1.0);
        while hi - lo > 1e-9 {
            let (a, b) = (hi - g * (hi - lo), lo + g * (hi - lo));
            if f(a) < f(b) {
                hi = b;
            } else {
                lo = a;
            }
        }
        0.5 * (lo + hi)
    }

    #[test]
    fn reports_are_lost_at_about_the_configured_rate() {
        let cfg = SimRigConfig {
            report_drop_prob: 0.05,
            ..SimRigConfig::default()
        };
        let mut rail = SimRig::new(&cfg).unwrap().rail;
        let mut t = 0.0;
        let mut delivered = 0;
        // Ten sweeps end to end at 6000 mm/min (4.2 s each): about 840 reports.
        for pass in 0..10 {
            let target = if pass % 2 == 0 { 400.0 } else { 0.0 };
            rail.sweep_at(t, target, 6000.0).unwrap();
            let events = run(&mut rail, t, t + 5.0, 0.01);
            assert!(move_done_at(&events).is_some());
            delivered += reports(&events).len();
            t += 5.0;
        }
        let lost = rail.dropped_reports() as f64;
        let n = delivered as f64 + lost;
        assert!(n > 800.0, "{n}");
        // Binomial: within 4 standard deviations of 5 %.
        let sd = (n * 0.05 * 0.95).sqrt();
        assert!((lost - 0.05 * n).abs() < 4.0 * sd, "{lost} of {n} lost");
        // And none without losses configured.
        let mut none = SimRig::new(&SimRigConfig {
            report_drop_prob: 0.0,
            ..SimRigConfig::default()
        })
        .unwrap()
        .rail;
        none.sweep_at(0.0, 400.0, 6000.0).unwrap();
        run(&mut none, 0.0, 5.0, 0.01);
        assert_eq!(none.dropped_reports(), 0);
    }

    #[test]
    fn the_rail_is_reproducible_from_the_seed_however_it_is_stepped() {
        let trace = |seed: u64, dt: f64| {
            let mut rail = SimRig::new(&SimRigConfig {
                seed,
                ..SimRigConfig::default()
            })
            .unwrap()
            .rail;
            rail.step_at(0.5);
            rail.sweep_at(0.5, 50.0, 1200.0).unwrap();
            let mut events = run(&mut rail, 0.5, 4.0, dt);
            rail.move_at(4.0, 0.0, 50.0, false).unwrap();
            events.extend(run(&mut rail, 4.0, 6.0, dt));
            // Past the report made at construction (stamped with the wall clock's now).
            events
                .into_iter()
                .skip(3)
                .map(|(_, e)| e)
                .collect::<Vec<_>>()
        };
        let fine = trace(7, 0.001);
        assert!(fine.len() > 70);
        assert_eq!(fine, trace(7, 0.037), "stepping changed the reports");
        assert_ne!(fine, trace(8, 0.001), "another seed, other jitter");
    }

    #[test]
    fn hold_stops_at_once_and_resume_finishes_the_sweep_at_its_feed() {
        let cfg = SimRigConfig::default();
        let rig = SimRig::new(&cfg).unwrap();
        let (mut rail, control) = (rig.rail, rig.control);
        rail.sweep_at(0.0, 100.0, 1200.0).unwrap();
        run(&mut rail, 0.0, 2.0, 0.01);
        rail.stop_at(2.0);
        assert_eq!(rail.state(), RailState::Hold);
        let held = control.carriage_mm(2.0);
        assert_eq!(control.carriage_mm(3.0), held);
        // Still reporting at the sweep rate while held.
        let events = run(&mut rail, 2.0, 3.0, 0.01);
        assert!(reports(&events).len() >= 18, "{}", reports(&events).len());
        rail.resume_at(3.0).unwrap();
        assert!((control.carriage_velocity_mm_per_s(4.0) - 20.0).abs() < 1e-12);
        let arrival = 3.0 + (100.0 - held) / 20.0 + 20.0 / cfg.rail_accel_mm_per_s2;
        let events = run(&mut rail, 3.0, arrival + 0.5, 0.005);
        assert_eq!(move_done_at(&events).map(|d| d.1), Some(100.0));
    }

    #[test]
    fn bad_sweeps_are_refused_before_anything_moves() {
        let mut rail = SimRig::new(&SimRigConfig::default()).unwrap().rail;
        for feed in [0.0, -1.0, f64::NAN, 2.0e6] {
            assert!(matches!(
                rail.sweep_at(0.0, 10.0, feed),
                Err(RailError::InvalidConfig(_))
            ));
        }
        assert!(matches!(
            rail.sweep_at(0.0, 500.0, 600.0),
            Err(RailError::OutOfTravel { .. })
        ));
        rail.sweep_at(0.0, 10.0, 600.0).unwrap();
        assert!(matches!(
            rail.sweep_at(0.1, 20.0, 600.0),
            Err(RailError::Busy { .. })
        ));
        assert!(
            SimRig::new(&SimRigConfig {
                report_drop_prob: 1.0,
                ..SimRigConfig::default()
            })
            .is_err()
        );
        assert!(
            SimRig::new(&SimRigConfig {
                rail_accel_mm_per_s2: 0.0,
                ..SimRigConfig::default()
            })
            .is_err()
        );
        assert!(
            SimRig::new(&SimRigConfig {
                sweep_report_hz: 5.0,
                ..SimRigConfig::default()
            })
            .is_err()
        );
    }

    /// A rail along v = (0.8, 0, 0.6) facing a plane perpendicular to it, 1000 mm ahead:
    /// the return at angle θ from origin o has range (1000 − v·o)/(0.8 cos θ).
    fn plane_rig() -> SimRigConfig {
        SimRigConfig::facing_plane_across_rail([0.8, 0.0, 0.6], 1000.0)
    }

    /// The carriage position a return implies on the plane of [`plane_rig`].
    fn rail_of_return(angle_deg: f64, range_mm: f64) -> f64 {
        1000.0 - range_mm * 0.8 * angle_deg.to_radians().cos()
    }

    #[test]
    fn each_return_is_cast_from_the_carriage_at_its_own_time() {
        let cfg = plane_rig();
        let rig = SimRig::new(&cfg).unwrap();
        let (mut rail, mut lidar, control) = (rig.rail, rig.lidar, rig.control);
        rail.sweep_at(0.0, 300.0, 3000.0).unwrap();
        // Mid-cruise at 50 mm/s: a revolution spans 5 mm of rail.
        let end_s = 3.0;
        let scan = lidar.revolution_ending_at(end_s);
        let t_s = scan.t_s.clone().unwrap();
        assert_eq!(t_s.len(), scan.angle_deg.len());
        assert!(t_s.windows(2).all(|w| w[1] > w[0]));
        assert!((t_s[0] - (end_s - 0.1)).abs() < 1e-12);
        assert!(*t_s.last().unwrap() < end_s);
        let mut checked = 0;
        for i in (0..scan.range_mm.len()).filter(|&i| scan.is_valid(i)) {
            let x = rail_of_return(scan.angle_deg[i], scan.range_mm[i]);
            let truth = control.carriage_mm(t_s[i]);
            assert!((x - truth).abs() < 1e-9, "return {i}: {x} vs {truth}");
            checked += 1;
        }
        // The plane fills the forward half of the revolution.
        assert!(checked > 150, "{checked}");
        // Within one revolution the range changes by the 5 mm the carriage travels.
        let valid: Vec<usize> = (0..scan.range_mm.len())
            .filter(|&i| scan.is_valid(i))
            .collect();
        let (first, last) = (valid[0], valid[valid.len() - 1]);
        let spread = rail_of_return(scan.angle_deg[last], scan.range_mm[last])
            - rail_of_return(scan.angle_deg[first], scan.range_mm[first]);
        let expected = 50.0 * (t_s[last] - t_s[first]);
        assert!((spread - expected).abs() < 1e-9, "{spread} vs {expected}");
    }

    #[test]
    fn a_still_carriage_gives_the_fixed_origin_revolution() {
        let cfg = SimRigConfig {
            start_mm: 40.0,
            reference_mm: 10.0,
            ..SimRigConfig::default()
        };
        let mut lidar = SimRig::new(&cfg).unwrap().lidar;
        let scan = lidar.revolution_ending_at(5.0);
        let mut rng = ChaCha20Rng::seed_from_u64(cfg.seed);
        let start = rng.random_range(0.0..360.0);
        let v = Vector3::from(cfg.true_direction().unwrap());
        let scene = cfg.sim.scene.prepare().unwrap();
        let fixed = scan_revolution(
            &scene,
            &cfg.sim.lidar,
            Point3::from(v * 30.0),
            start,
            &mut rng,
        );
        assert_eq!(scan.angle_deg, fixed.angle_deg);
        assert_eq!(scan.range_mm, fixed.range_mm);
        assert_eq!(scan.intensity, fixed.intensity);
    }

    #[test]
    fn the_carriage_sways_after_a_move_and_settles() {
        let cfg = SimRigConfig::default();
        let rig = SimRig::new(&cfg).unwrap();
        let (mut rail, lidar) = (rig.rail, rig.lidar);
        rail.move_at(0.0, 50.0, 50.0, false).unwrap();
        let arrival = 50.0 / 50.0 + 50.0 / cfg.rail_accel_mm_per_s2;
        run(&mut rail, 0.0, arrival + 1.0, 0.01);
        let carriage = rig_carriage(&lidar);
        let on_rail = lidar.mount.direction * 50.0;
        let off = |t: f64| (lidar.mount.origin_at(&carriage, t).coords - on_rail).norm();
        assert!((off(arrival) - cfg.vibration_mm).abs() < 1e-9);
        assert!(off(arrival + 0.1) > 0.1);
        assert!(off(arrival + cfg.vibration_s) < 1e-12);
        // No sway before the first move, nor during the cruise.
        assert!(lidar.mount.origin_at(&carriage, -1.0).coords.norm() < 1e-12);
        let mid = lidar.mount.origin_at(&carriage, 0.5);
        assert!((mid.coords - lidar.mount.direction * carriage.position_mm(0.5)).norm() < 1e-12);
    }

    fn rig_carriage(lidar: &SimLidar) -> Carriage {
        lidar.shared.carriage().unwrap()
    }
}
