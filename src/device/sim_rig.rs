//! The simulated rig: a virtual lidar riding a virtual rail through a simulated scene,
//! behind the same traits as real devices ([`LidarSource`], [`RailDevice`]).
//!
//! - [`SimRail`]: a rail with finite speed (constant-velocity moves), feed hold and resume,
//!   homing to the lower limit, travel limits checked before a move starts. It reports
//!   [`RailEvent::MoveDone`] when the *commanded* motion ends, like a stepper controller;
//!   the carriage then keeps vibrating for [`SimRigConfig::vibration_s`] (a decaying sway
//!   of the lidar origin across and along the rail), which is what the capture
//!   sequencer's settle guard exists for.
//! - [`SimLidar`]: streams revolutions in (clock) real time at
//!   [`SimRigConfig::revolution_hz`], each ray-cast from where the vibrating carriage is at
//!   the middle of the revolution: origin = (rail_mm − `reference_mm`)·v + sway.
//! - [`SimRig::new`] builds both over one shared motion state; [`SimRigControl`] unplugs
//!   either device (for tests of disconnects).
//!
//! The scene defaults to [`default_config`]: the simulator's "cluttered" scenario (floor,
//! two walls, a box, a pole beside the 114 mm ball) plus a stand under the ball. The true
//! direction v is configurable ([`SimRigConfig::with_direction`]). Time is a [`Clock`]: a
//! scaled clock runs the whole rig (and the sequencer) faster than real time.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

use super::clock::Clock;
use super::rail::{RailError, RailEvent, RailLogic, RailState, TravelLimits};
use super::rail_driver::RailDevice;
use super::source::{LidarSource, Revolution, SourceCounters, SourceError};
use crate::model::{LidarInfo, RailInfo};
use crate::sim::{
    CylinderShape, LidarModel, PreparedScene, SimConfig, SimError, scan_revolution, scenario,
};

/// Everything that defines a simulated rig.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRigConfig {
    /// Scene, lidar model and true direction v (its `rail_mm` and
    /// `revolutions_per_stop` are not used). Default: [`default_config`].
    pub sim: SimConfig,
    /// Seed of the lidar's noise. Default: 1.
    pub seed: u64,
    /// Revolutions per clock second. Default: 10.
    pub revolution_hz: f64,
    /// Rail speed, mm per clock second. Default: 50.
    pub rail_speed_mm_per_s: f64,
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
    /// Interval between position reports, clock s. Default: 0.2.
    pub position_interval_s: f64,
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
            limits: TravelLimits {
                min_mm: 0.0,
                max_mm: 400.0,
            },
            start_mm: 0.0,
            reference_mm: 0.0,
            vibration_mm: 6.0,
            vibration_s: 0.4,
            position_interval_s: 0.2,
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

    /// The true unit direction v.
    ///
    /// # Errors
    /// As [`SimConfig::unit_direction`].
    pub fn true_direction(&self) -> Result<[f64; 3], SimError> {
        self.sim.unit_direction()
    }
}

/// Commanded motion of the carriage (shared by the rail and the lidar).
#[derive(Debug, Clone, Copy)]
struct Motion {
    /// Position at `t0_s`, mm.
    from_mm: f64,
    /// Where it is going (equal to `from_mm` when still), mm.
    to_mm: f64,
    /// Clock time the segment started, s.
    t0_s: f64,
    /// Whether motion is held (feed hold): then `from_mm` is where it stopped.
    held: bool,
    /// Clock time the last motion ended (sway starts), s.
    stopped_at_s: Option<f64>,
}

#[derive(Debug)]
struct Shared {
    motion: Mutex<Motion>,
    speed_mm_per_s: f64,
    lidar_unplugged: AtomicBool,
    rail_unplugged: AtomicBool,
}

impl Shared {
    fn motion(&self) -> Motion {
        self.motion.lock().map(|m| *m).unwrap_or(Motion {
            from_mm: 0.0,
            to_mm: 0.0,
            t0_s: 0.0,
            held: true,
            stopped_at_s: None,
        })
    }

    fn set_motion(&self, m: Motion) {
        if let Ok(mut g) = self.motion.lock() {
            *g = m;
        }
    }

    /// Commanded position at `t_s` and whether the motion has ended.
    fn commanded(&self, t_s: f64) -> (f64, bool) {
        let m = self.motion();
        if m.held || m.to_mm == m.from_mm {
            return (m.from_mm, true);
        }
        let dist = m.to_mm - m.from_mm;
        let travelled = (t_s - m.t0_s).max(0.0) * self.speed_mm_per_s;
        if travelled >= dist.abs() {
            (m.to_mm, true)
        } else {
            (m.from_mm + travelled * dist.signum(), false)
        }
    }

    /// When the current segment ends, clock s.
    fn arrival_s(&self) -> f64 {
        let m = self.motion();
        m.t0_s + (m.to_mm - m.from_mm).abs() / self.speed_mm_per_s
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

    /// Where the carriage is now (commanded motion, without the sway), mm, at clock time
    /// `now_s` of the rig's clock. Keeps answering after the rail itself was dropped.
    #[must_use]
    pub fn carriage_mm(&self, now_s: f64) -> f64 {
        self.shared.commanded(now_s).0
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
    /// The scene or lidar is invalid, or a rate, speed, time or start position is not
    /// usable.
    pub fn new(cfg: &SimRigConfig) -> Result<Self, SimError> {
        cfg.sim.validate()?;
        let bad = |what: &str| SimError::Config(format!("sim rig: {what}"));
        if !(cfg.revolution_hz.is_finite() && cfg.revolution_hz > 0.0 && cfg.revolution_hz <= 1e4) {
            return Err(bad("revolution_hz must be in (0, 10000]"));
        }
        if !(cfg.rail_speed_mm_per_s.is_finite() && cfg.rail_speed_mm_per_s > 0.0) {
            return Err(bad("rail_speed_mm_per_s must be positive"));
        }
        let non_negative = |x: f64| x.is_finite() && x >= 0.0;
        if !(non_negative(cfg.vibration_mm) && non_negative(cfg.vibration_s)) {
            return Err(bad("vibration_mm and vibration_s must be >= 0"));
        }
        if !(cfg.position_interval_s.is_finite() && cfg.position_interval_s > 0.0) {
            return Err(bad("position_interval_s must be positive"));
        }
        if !cfg.limits.contains(cfg.start_mm) || !cfg.reference_mm.is_finite() {
            return Err(bad(
                "start_mm must be inside the limits, reference_mm finite",
            ));
        }
        let shared = Arc::new(Shared {
            motion: Mutex::new(Motion {
                from_mm: cfg.start_mm,
                to_mm: cfg.start_mm,
                t0_s: 0.0,
                held: false,
                stopped_at_s: None,
            }),
            speed_mm_per_s: cfg.rail_speed_mm_per_s,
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
            direction: v,
            sway_dir: (across * 0.95 + v * 0.3).normalize(),
            rng: ChaCha20Rng::seed_from_u64(cfg.seed),
            period_s: 1.0 / cfg.revolution_hz,
            next_due_s: None,
            reference_mm: cfg.reference_mm,
            vibration_mm: cfg.vibration_mm,
            vibration_s: cfg.vibration_s,
            clock: cfg.clock,
            counters: SourceCounters::default(),
            rail_toward: cfg.sim.rail_toward,
        };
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
                    received_s: Some(cfg.clock.now_s()),
                },
            ]
            .into(),
            position_interval_s: cfg.position_interval_s,
            next_position_s: 0.0,
        };
        Ok(Self {
            lidar,
            rail,
            control: SimRigControl { shared },
        })
    }
}

/// The virtual lidar of a [`SimRig`].
#[derive(Debug)]
pub struct SimLidar {
    shared: Arc<Shared>,
    scene: PreparedScene,
    model: LidarModel,
    direction: Vector3<f64>,
    sway_dir: Vector3<f64>,
    rng: ChaCha20Rng,
    period_s: f64,
    next_due_s: Option<f64>,
    reference_mm: f64,
    vibration_mm: f64,
    vibration_s: f64,
    clock: Clock,
    counters: SourceCounters,
    rail_toward: crate::model::RailToward,
}

impl SimLidar {
    /// Where the lidar origin is at clock time `t_s`, in the simulator's frame 0.
    fn origin_at(&self, t_s: f64) -> Point3<f64> {
        let (rail_mm, _) = self.shared.commanded(t_s);
        let m = self.shared.motion();
        let sway = match m.stopped_at_s {
            Some(t_stop) if self.vibration_s > 0.0 && t_s >= t_stop => {
                let dt = t_s - t_stop;
                if dt < self.vibration_s {
                    let decay = 1.0 - dt / self.vibration_s;
                    // 3.3 Hz, not a divisor of usual revolution rates.
                    self.vibration_mm
                        * decay
                        * decay
                        * (2.0 * std::f64::consts::PI * 3.3 * dt).cos()
                } else {
                    0.0
                }
            }
            _ => 0.0,
        };
        Point3::from(self.direction * (rail_mm - self.reference_mm) + self.sway_dir * sway)
    }
}

impl LidarSource for SimLidar {
    fn info(&self) -> LidarInfo {
        let q = self.model.noise.quantisation_mm;
        let mut extra = serde_json::Map::new();
        extra.insert(
            "simulated".to_owned(),
            serde_json::Value::String(format!(
                "true v = [{:.6}, {:.6}, {:.6}], rail toward {}",
                self.direction.x,
                self.direction.y,
                self.direction.z,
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
        let origin = self.origin_at(end_s - 0.5 * self.period_s);
        let start = if self.model.random_start {
            self.rng.random_range(0.0..360.0)
        } else {
            0.0
        };
        let scan = scan_revolution(&self.scene, &self.model, origin, start, &mut self.rng);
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
    Move { target_mm: f64 },
    Home,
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
    position_interval_s: f64,
    next_position_s: f64,
}

impl SimRail {
    fn set_state(&mut self, s: RailState) {
        if self.state != s {
            self.state = s;
            self.events.push_back(RailEvent::State(s));
        }
    }

    fn start_segment(&mut self, to_mm: f64) {
        let now = self.clock.now_s();
        let (from, _) = self.shared.commanded(now);
        let stopped_at_s = self.shared.motion().stopped_at_s;
        self.shared.set_motion(Motion {
            from_mm: from,
            to_mm,
            t0_s: now,
            held: false,
            stopped_at_s,
        });
    }

    fn check_ready(&self) -> Result<(), RailError> {
        match self.state {
            RailState::Idle => Ok(()),
            s => Err(RailError::Busy {
                state: s,
                doing: match self.op {
                    RailOp::Move { target_mm } => {
                        format!("a move to {target_mm} mm is in progress")
                    }
                    RailOp::Home => "homing".to_owned(),
                    RailOp::None => "held".to_owned(),
                },
            }),
        }
    }

    /// Advances the simulation to now: ends moves, emits position reports.
    fn step(&mut self) {
        let now = self.clock.now_s();
        let (pos, ended) = self.shared.commanded(now);
        if now >= self.next_position_s {
            self.next_position_s = now + self.position_interval_s;
            self.events.push_back(RailEvent::Position {
                position_mm: pos,
                received_s: Some(now),
            });
        }
        if ended && matches!(self.state, RailState::Moving | RailState::Homing) {
            let arrival = self.shared.arrival_s();
            let mut m = self.shared.motion();
            m.from_mm = pos;
            m.to_mm = pos;
            m.t0_s = arrival;
            m.stopped_at_s = Some(arrival);
            self.shared.set_motion(m);
            self.events.push_back(RailEvent::Position {
                position_mm: pos,
                received_s: Some(now),
            });
            let op = std::mem::replace(&mut self.op, RailOp::None);
            self.set_state(RailState::Idle);
            match op {
                RailOp::Move { target_mm } => self.events.push_back(RailEvent::MoveDone {
                    target_mm,
                    position_mm: pos,
                }),
                RailOp::Home => self.events.push_back(RailEvent::Homed),
                RailOp::None => {}
            }
        }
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
        Some(self.shared.commanded(self.clock.now_s()).0)
    }

    fn move_to(&mut self, target_mm: f64) -> Result<(), RailError> {
        self.limits.check(target_mm)?;
        self.check_ready()?;
        self.op = RailOp::Move { target_mm };
        self.start_segment(target_mm);
        self.events.push_back(RailEvent::MoveAccepted { target_mm });
        self.set_state(RailState::Moving);
        Ok(())
    }

    fn stop_now(&mut self) {
        if matches!(self.state, RailState::Moving | RailState::Homing) {
            let now = self.clock.now_s();
            let (pos, _) = self.shared.commanded(now);
            let mut m = self.shared.motion();
            m.from_mm = pos;
            m.t0_s = now;
            m.held = true;
            m.stopped_at_s = Some(now);
            self.shared.set_motion(m);
            self.set_state(RailState::Hold);
        }
    }

    fn resume(&mut self) -> Result<(), RailError> {
        if self.state != RailState::Hold {
            return Err(RailError::NotHeld { state: self.state });
        }
        let to = match self.op {
            RailOp::Move { target_mm } => target_mm,
            RailOp::Home => self.limits.min_mm,
            RailOp::None => self.shared.motion().from_mm,
        };
        self.start_segment(to);
        self.set_state(match self.op {
            RailOp::Home => RailState::Homing,
            _ => RailState::Moving,
        });
        Ok(())
    }

    fn home(&mut self) -> Result<(), RailError> {
        self.check_ready()?;
        self.op = RailOp::Home;
        self.start_segment(self.limits.min_mm);
        self.set_state(RailState::Homing);
        Ok(())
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
            if let RailOp::Move { target_mm } = std::mem::replace(&mut self.op, RailOp::None) {
                self.events.push_back(RailEvent::MoveFailed {
                    target_mm,
                    error: RailError::Disconnected,
                });
            }
            self.set_state(RailState::Disconnected);
            return Err("simulated rail unplugged".to_owned());
        }
        self.step();
        // Sleep until the move ends or the wait is over, whichever comes first.
        let wait = if self.state == RailState::Moving || self.state == RailState::Homing {
            let left = self.shared.arrival_s() - self.clock.now_s();
            self.clock.wall(left).min(max_wait)
        } else {
            max_wait
        };
        std::thread::sleep(wait.max(Duration::from_micros(200)));
        self.step();
        Ok(())
    }
}
