//! Connecting a lidar and a rail as one rig: the simulated rig, or a serial lidar with a
//! GRBL or manual rail. Shared by `railcal capture` and the workbench's Connect panel.
//!
//! [`connect`] opens the ports, starts one thread per device and, for GRBL, waits until the
//! controller reports ready with a known position (up to [`GRBL_CONNECT_TIMEOUT`]): it
//! blocks, so the workbench calls it on a worker thread. Everything that can be checked
//! without the devices ([`RigChoice::check`]) is checked before a port is opened.

use std::time::{Duration, Instant};

use super::clock::Clock;
use super::lidar::revolution::Mounting;
use super::lidar::rplidar::ModeChoice;
use super::port::{Protocol, SerialLink};
use super::rail::{
    GrblConfig, GrblRail, ManualRail, RailError, RailEvent, RailLogicVia, RailState, TravelLimits,
};
use super::rail_driver::{GrblLink, RailDevice, RailHandle};
use super::serial_lidar::{SerialLidar, SerialLidarConfig};
use super::sim_rig::{SimRig, SimRigConfig};
use super::source::{LidarHandle, Waker};
use crate::model::{RailInfo, RailToward};

/// Longest wait for a GRBL controller to report ready with a position.
pub const GRBL_CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

/// Which lidar.
#[derive(Debug, Clone, PartialEq)]
pub enum LidarChoice {
    /// The simulated rig's lidar (needs [`RailChoice::Sim`]).
    Sim,
    /// A lidar on a serial port.
    Serial {
        /// Its protocol.
        protocol: Protocol,
        /// The port path, e.g. `/dev/ttyUSB0`.
        port: String,
        /// The baud rate; `None` tries the protocol's usual rates.
        baud: Option<u32>,
        /// How the unit is mounted (mirrored, angle offset).
        mounting: Mounting,
        /// RPLIDAR: which scan mode to start (other protocols ignore it).
        scan_mode: ModeChoice,
    },
}

/// Which rail.
#[derive(Debug, Clone, PartialEq)]
pub enum RailChoice {
    /// The simulated rig's rail.
    Sim,
    /// Moved by hand; the operator confirms each position.
    Manual {
        /// The travel the operator may use.
        limits: TravelLimits,
    },
    /// A GRBL 1.1 controller.
    Grbl {
        /// The port path.
        port: String,
        /// The baud rate (GRBL's default is 115200).
        baud: u32,
        /// Axis, feed, limits, coordinates.
        config: GrblConfig,
    },
}

/// The simulated rig's settings (used only with [`LidarChoice::Sim`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SimChoice {
    /// Simulated time runs this many times faster than real time, in (0, 1000].
    pub speed: f64,
    /// Seed of the rig's noise.
    pub seed: u64,
    /// The true rail direction; `None` keeps the rig's default.
    pub direction: Option<[f64; 3]>,
}

impl Default for SimChoice {
    fn default() -> Self {
        Self {
            speed: 1.0,
            seed: 1,
            direction: None,
        }
    }
}

/// A lidar, a rail and the sign convention of the session they will record.
#[derive(Debug, Clone, PartialEq)]
pub struct RigChoice {
    /// The lidar.
    pub lidar: LidarChoice,
    /// The rail.
    pub rail: RailChoice,
    /// The simulated rig's settings.
    pub sim: SimChoice,
    /// Sign convention: does the rail move the lidar toward +z or −z of its frame?
    pub rail_toward: RailToward,
}

impl Default for RigChoice {
    fn default() -> Self {
        Self {
            lidar: LidarChoice::Sim,
            rail: RailChoice::Sim,
            sim: SimChoice::default(),
            rail_toward: RailToward::PlusZ,
        }
    }
}

/// Why a rig could not be connected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigError {
    /// Bad settings or an unusable port (missing, denied, busy, silent, no GRBL answer);
    /// the message names the port.
    #[error("{0}")]
    Input(String),
    /// The device answered but cannot be used as it is (e.g. GRBL in alarm).
    #[error("{0}")]
    Device(String),
}

/// A connected rig: both device threads running.
#[derive(Debug)]
pub struct Rig {
    /// The lidar's thread.
    pub lidar: LidarHandle,
    /// The rail's thread.
    pub rail: RailHandle,
    /// The devices' time base (scaled for the simulated rig).
    pub clock: Clock,
    /// The sphere radius the rig knows (the simulated rig's ball), mm.
    pub sphere_radius_mm: Option<f64>,
    /// A line for the session's `notes` saying what recorded it.
    pub notes: String,
    /// Things worth telling the user (e.g. the lidar's baud rate was detected).
    pub warnings: Vec<String>,
}

impl RigChoice {
    /// Checks everything that needs no device: the pairing of lidar and rail, the
    /// simulated speed, the mounting, GRBL and manual limits.
    ///
    /// # Errors
    /// [`RigError::Input`] saying which setting is wrong.
    pub fn check(&self) -> Result<(), RigError> {
        let input = |s: String| Err(RigError::Input(s));
        match (&self.lidar, &self.rail) {
            (LidarChoice::Sim, RailChoice::Sim) => {
                let s = self.sim.speed;
                if !(s.is_finite() && s > 0.0 && s <= 1000.0) {
                    return input(format!("simulated speed {s}: must be in (0, 1000]"));
                }
            }
            (LidarChoice::Sim, _) => {
                return input(
                    "the simulated lidar sees the simulated rig's scene: it needs the simulated rail"
                        .into(),
                );
            }
            (LidarChoice::Serial { port, .. }, RailChoice::Sim) => {
                return input(format!(
                    "the simulated rail moves only the simulated lidar, not the lidar on {port}: choose a GRBL or manual rail"
                ));
            }
            (LidarChoice::Serial { port, mounting, .. }, _) => {
                if port.trim().is_empty() {
                    return input("lidar port: choose a serial port".into());
                }
                if !mounting.is_valid() {
                    return input("lidar angle offset: must be a finite number".into());
                }
            }
        }
        if let RailChoice::Grbl { port, config, .. } = &self.rail {
            if port.trim().is_empty() {
                return input("rail port: choose a serial port".into());
            }
            if !(config.feed_mm_per_min.is_finite() && config.feed_mm_per_min > 0.0) {
                return input(format!(
                    "rail feed {}: must be a positive number of mm/min",
                    config.feed_mm_per_min
                ));
            }
        }
        Ok(())
    }

    /// The travel limits known before connecting (`None` for the simulated rail, whose
    /// limits come from the rig).
    #[must_use]
    pub fn configured_limits(&self) -> Option<TravelLimits> {
        match &self.rail {
            RailChoice::Sim => None,
            RailChoice::Manual { limits } => Some(*limits),
            RailChoice::Grbl { config, .. } => Some(config.limits),
        }
    }
}

/// Opens and starts the rig; `waker` is called after every device event (e.g. to repaint
/// a UI). Blocks while ports open and a GRBL controller connects.
///
/// # Errors
/// As [`RigChoice::check`]; a port that cannot be opened or gives no valid data
/// ([`RigError::Input`], naming the port); a GRBL controller in alarm
/// ([`RigError::Device`]).
pub fn connect(choice: &RigChoice, waker: Waker) -> Result<Rig, RigError> {
    choice.check()?;
    match &choice.lidar {
        LidarChoice::Sim => connect_sim(choice, waker),
        LidarChoice::Serial {
            protocol,
            port,
            baud,
            mounting,
            scan_mode,
        } => connect_serial(
            choice,
            (*protocol, port, *baud, *mounting, scan_mode.clone()),
            waker,
        ),
    }
}

fn connect_sim(choice: &RigChoice, waker: Waker) -> Result<Rig, RigError> {
    let input = |s: String| RigError::Input(s);
    let clock = Clock::scaled(choice.sim.speed);
    let mut cfg = SimRigConfig::default().with_clock(clock);
    cfg.seed = choice.sim.seed;
    cfg.sim.rail_toward = choice.rail_toward;
    if let Some(v) = choice.sim.direction {
        cfg = cfg.with_direction(v);
    } else if choice.rail_toward == RailToward::MinusZ {
        let v = cfg.sim.direction;
        cfg = cfg.with_direction([v[0], v[1], -v[2]]);
    }
    let rig = SimRig::new(&cfg).map_err(|e| input(format!("simulated rig: {e}")))?;
    let lidar = LidarHandle::spawn(rig.lidar, waker.clone())
        .map_err(|e| input(format!("starting the lidar thread: {e}")))?;
    let rail = RailHandle::spawn(rig.rail, waker)
        .map_err(|e| input(format!("starting the rail thread: {e}")))?;
    Ok(Rig {
        lidar,
        rail,
        clock,
        sphere_radius_mm: cfg.sim.written_sphere_radius_mm(),
        notes: format!(
            "simulated rig (seed {}, true v {:?})",
            choice.sim.seed,
            cfg.true_direction().unwrap_or(cfg.sim.direction)
        ),
        warnings: Vec::new(),
    })
}

fn connect_serial(
    choice: &RigChoice,
    (protocol, port, baud, mounting, scan_mode): (
        Protocol,
        &str,
        Option<u32>,
        Mounting,
        ModeChoice,
    ),
    waker: Waker,
) -> Result<Rig, RigError> {
    let input = |s: String| RigError::Input(s);
    // One clock for both devices: the lidar's returns and the rail's reports are timed on it.
    let clock = Clock::real();
    let mut lidar_cfg = SerialLidarConfig::new(protocol, port);
    lidar_cfg.clock = clock;
    if let Some(b) = baud {
        lidar_cfg.bauds = vec![b];
    }
    lidar_cfg.mounting = mounting;
    lidar_cfg.rplidar_mode = scan_mode;
    let lidar = SerialLidar::open(&lidar_cfg).map_err(|e| input(e.to_string()))?;
    let warnings = lidar.warnings().to_vec();
    // Read the lidar from now on (a GRBL controller may take seconds to answer).
    let lidar = LidarHandle::spawn(lidar, waker.clone())
        .map_err(|e| input(format!("starting the lidar thread: {e}")))?;
    let (rail, rail_text) = match &choice.rail {
        RailChoice::Grbl {
            port: rail_port,
            baud,
            config,
        } => {
            let limits = config.limits;
            let feed = config.feed_mm_per_min;
            let grbl = GrblRail::new(config.clone()).map_err(|e| input(e.to_string()))?;
            let link = SerialLink::open(rail_port, *baud).map_err(|e| input(e.to_string()))?;
            let mut device = GrblLink::new(grbl, link, clock);
            let firmware = connect_grbl(&mut device, rail_port)?;
            let mut extra = limits_extra(limits);
            extra.insert("port".into(), rail_port.clone().into());
            if let Some(by_id) = super::ports::stable_name(rail_port) {
                extra.insert("port_by_id".into(), by_id.into());
            }
            extra.insert("baud".into(), (*baud).into());
            extra.insert("feed_mm_per_min".into(), feed.into());
            if let Some(f) = firmware {
                extra.insert("firmware".into(), f.into());
            }
            let rail = RailHandle::spawn(Recorded { device, extra }, waker);
            (rail, format!("grbl:{rail_port}"))
        }
        RailChoice::Manual { limits } => {
            let device = ManualRail::new(*limits);
            let extra = limits_extra(*limits);
            let rail = RailHandle::spawn(Recorded { device, extra }, waker);
            (rail, "manual".to_owned())
        }
        RailChoice::Sim => {
            return Err(input("the simulated rail needs the simulated lidar".into()));
        }
    };
    let rail = rail.map_err(|e| input(format!("starting the rail thread: {e}")))?;
    Ok(Rig {
        lidar,
        rail,
        clock,
        sphere_radius_mm: None,
        notes: format!("lidar {}:{port}, rail {rail_text}", protocol.as_str()),
        warnings,
    })
}

fn limits_extra(limits: TravelLimits) -> serde_json::Map<String, serde_json::Value> {
    let mut extra = serde_json::Map::new();
    extra.insert("min_mm".into(), limits.min_mm.into());
    extra.insert("max_mm".into(), limits.max_mm.into());
    extra
}

/// Pumps a GRBL rail until it is ready with a known position (the first move would be
/// refused while it is still connecting); the firmware banner, if any.
fn connect_grbl<D: RailDevice>(device: &mut D, port: &str) -> Result<Option<String>, RigError> {
    let started = Instant::now();
    let mut firmware = None;
    loop {
        device
            .pump(Duration::from_millis(20))
            .map_err(|e| RigError::Input(format!("{e} ({port})")))?;
        while let Some(ev) = device.next_event() {
            match ev {
                RailEvent::Connected { firmware: f } => firmware = Some(f),
                RailEvent::Error(
                    e @ (RailError::NoBanner { .. }
                    | RailError::NoStatus { .. }
                    | RailError::Disconnected),
                ) => return Err(RigError::Input(format!("{e} ({port})"))),
                _ => {}
            }
        }
        let state = device.state();
        match state {
            RailState::Alarm => {
                return Err(RigError::Device(format!(
                    "the controller on {port} is in alarm: unlock ($X) or home it before capturing"
                )));
            }
            RailState::Disconnected => {
                return Err(RigError::Input(format!(
                    "no usable GRBL controller on {port} (disconnected while connecting)"
                )));
            }
            RailState::Connecting => {}
            _ if device.position_mm().is_some() => return Ok(firmware),
            _ => {}
        }
        if started.elapsed() > GRBL_CONNECT_TIMEOUT {
            return Err(RigError::Input(format!(
                "the GRBL controller on {port} did not report ready with a position within {} s (rail {state})",
                GRBL_CONNECT_TIMEOUT.as_secs()
            )));
        }
    }
}

/// A rail device whose session metadata carries extra fields (port, baud, limits…).
struct Recorded<D> {
    device: D,
    extra: serde_json::Map<String, serde_json::Value>,
}

impl<D: RailDevice> RailLogicVia for Recorded<D> {
    type Logic = D;
    fn logic(&self) -> &D {
        &self.device
    }
    fn logic_mut(&mut self) -> &mut D {
        &mut self.device
    }
}

impl<D: RailDevice> RailDevice for Recorded<D> {
    fn info(&self) -> RailInfo {
        let mut info = self.device.info();
        for (k, v) in &self.extra {
            info.extra.insert(k.clone(), v.clone());
        }
        info
    }
    fn pump(&mut self, max_wait: Duration) -> Result<(), String> {
        self.device.pump(max_wait)
    }
    fn confirm(&mut self, position_mm: Option<f64>) -> Result<(), RailError> {
        self.device.confirm(position_mm)
    }
}
