//! The devices as the workbench holds them: not connected, connecting (on a worker
//! thread), connected (live scans and rail status), or capturing (the sequencer owns the
//! devices and gives them back when it ends). The workbench drives them
//! (`app/rig.rs`); panels see a [`CaptureStatus`].

use crate::i18n::tr;
use std::path::PathBuf;
use std::time::Instant;

use super::jobs::JobSlot;
use super::settings::{ASSUMED_REVOLUTIONS_PER_S, LidarKind, RailKind, Settings};
use crate::device::clock::Clock;
use crate::device::lidar::revolution::Mounting;
use crate::device::lidar::rplidar::ModeChoice;
use crate::device::port::Protocol;
use crate::device::rail::{Axis, GrblConfig, TravelLimits};
use crate::device::rail_driver::RailStatus;
use crate::device::rig::{LidarChoice, RailChoice, Rig, RigChoice, RigError, SimChoice};
use crate::device::sequencer::{Outcome, Progress, SequencerHandle};
use crate::device::source::LidarHealth;
use crate::model::{RailToward, Session, Stop};

/// What a connected rig carries besides its two handles.
#[derive(Debug, Clone)]
pub struct RigMeta {
    /// The devices' time base.
    pub clock: Clock,
    /// The ball the rig knows (simulated rig), mm.
    pub sphere_radius_mm: Option<f64>,
    /// What recorded a session (written to its notes).
    pub notes: String,
    /// The rail's travel.
    pub limits: TravelLimits,
    /// Whether this is the simulated rig.
    pub simulated: bool,
    /// The rail is moved by hand.
    pub manual: bool,
}

/// Where a capture is, as panels see it.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureStatus {
    /// The session file being written.
    pub out: PathBuf,
    /// Latest progress.
    pub progress: Option<Progress>,
    /// Manual rail: the position the operator is asked for.
    pub prompt_mm: Option<f64>,
    /// Whether the run is paused.
    pub paused: bool,
    /// Whether it is a continuous capture (its plan counts passes, its stops are
    /// revolutions).
    pub continuous: bool,
    /// Stops (revolutions of a sweep) in the file, as the sequencer last said.
    pub stops_in_file: usize,
    /// Rig seconds per wall second (the simulated rig may run faster): the progress's
    /// times are rig seconds.
    pub clock_speed: f64,
}

/// A capture in progress.
pub struct CaptureRun {
    /// The sequencer (owns the devices meanwhile).
    pub handle: SequencerHandle,
    /// The rig's details, to rebuild it when the capture ends.
    pub meta: RigMeta,
    /// Where it is.
    pub status: CaptureStatus,
    /// When it started.
    pub started: Instant,
    /// How it ended, once the sequencer said so (its thread may still be winding down).
    pub finished: Option<(Outcome, usize)>,
    /// The session the sequencer writes, until its first stop makes it the document.
    pub header: Option<Session>,
    /// Stops received but not yet in the document: held while a worker shares the
    /// document's session, so that a long sweep is never copied whole on a frame.
    pub pending: Vec<Stop>,
}

impl CaptureStatus {
    /// What the plan counts: "pass" for a sweep, else "stop".
    #[must_use]
    pub fn unit(&self) -> &'static str {
        if self.continuous {
            tr!("pass")
        } else {
            tr!("stop")
        }
    }

    /// [`CaptureRun::unit`] in the plural.
    #[must_use]
    pub fn units(&self) -> &'static str {
        if self.continuous {
            tr!("passes")
        } else {
            tr!("stops")
        }
    }
}

/// The devices.
#[derive(Default)]
pub enum RigState {
    /// Nothing connected.
    #[default]
    Disconnected,
    /// Opening ports on a worker thread.
    Connecting(JobSlot<Result<Rig, RigError>>),
    /// Both devices running.
    Connected(Box<Rig>, RigMeta),
    /// A capture owns the devices.
    Capturing(Box<CaptureRun>),
}

impl RigState {
    /// Whether devices are connecting, connected or capturing.
    #[must_use]
    pub fn is_active(&self) -> bool {
        !matches!(self, RigState::Disconnected)
    }

    /// One line for the menu bar.
    #[must_use]
    pub fn summary(&self) -> String {
        match self {
            RigState::Disconnected => tr!("not connected").into(),
            RigState::Connecting(_) => tr!("connecting…").into(),
            RigState::Connected(rig, _) => {
                let st = rig.rail.status();
                tr!(
                    "connected · rail {} at {}",
                    super::words::rail_state(st.state),
                    st.position_mm
                        .map_or_else(|| "?".into(), |p| format!("{p:.2} mm"))
                )
            }
            RigState::Capturing(run) => match run.status.progress {
                Some(p) => tr!(
                    "capturing {} {} of {}",
                    run.status.unit(),
                    (p.done + 1).min(p.total),
                    p.total
                ),
                None => tr!("capturing…").into(),
            },
        }
    }

    /// The rail's status when a rail is connected.
    #[must_use]
    pub fn rail_status(&self) -> Option<RailStatus> {
        match self {
            RigState::Connected(rig, _) => Some(rig.rail.status()),
            _ => None,
        }
    }

    /// The connected rig's details (also while capturing).
    #[must_use]
    pub fn meta(&self) -> Option<&RigMeta> {
        match self {
            RigState::Connected(_, meta) => Some(meta),
            RigState::Capturing(run) => Some(&run.meta),
            _ => None,
        }
    }

    /// The lidar's revolutions per rig second: measured (`health`) when connected (the
    /// health's rate is per wall second), else [`ASSUMED_REVOLUTIONS_PER_S`].
    #[must_use]
    pub fn revolutions_per_s(&self, health: Option<LidarHealth>) -> f64 {
        let Some(meta) = self.meta() else {
            return ASSUMED_REVOLUTIONS_PER_S;
        };
        let speed = meta.clock.speed();
        health
            .map(|h| h.revolutions_per_s / speed)
            .filter(|r| r.is_finite() && *r > 0.0)
            .unwrap_or(ASSUMED_REVOLUTIONS_PER_S)
    }
}

/// The rig the settings describe.
///
/// # Errors
/// A setting that cannot describe a rig (message names it).
pub fn rig_choice(s: &Settings) -> Result<RigChoice, String> {
    let limits = TravelLimits::new(s.rail_min_mm, s.rail_max_mm)
        .map_err(|e| tr!("rail travel limits: {e}"))?;
    let lidar = match s.lidar {
        LidarKind::Simulated => LidarChoice::Sim,
        kind => LidarChoice::Serial {
            protocol: match kind {
                LidarKind::Delta2 => Protocol::Delta,
                LidarKind::Ldrobot => Protocol::Ld06,
                LidarKind::Ydlidar => Protocol::Ydlidar,
                _ => Protocol::Rplidar,
            },
            port: s.lidar_port.trim().to_owned(),
            baud: (s.lidar_baud > 0).then_some(s.lidar_baud),
            mounting: Mounting {
                mirrored: s.lidar_mirrored,
                angle_offset_deg: s.lidar_angle_offset_deg,
            },
            scan_mode: match s.rplidar_mode.trim() {
                "" => ModeChoice::Best,
                name => ModeChoice::Named(name.to_owned()),
            },
        },
    };
    let rail = match s.rail {
        RailKind::Simulated => RailChoice::Sim,
        RailKind::Manual => RailChoice::Manual { limits },
        RailKind::Grbl => RailChoice::Grbl {
            port: s.rail_port.trim().to_owned(),
            baud: s.rail_baud,
            config: GrblConfig {
                axis: Axis::from_letter(s.rail_axis)
                    .ok_or_else(|| tr!("rail axis {:?}: one of X Y Z A B C", s.rail_axis))?,
                feed_mm_per_min: s.rail_feed_mm_per_min,
                limits,
                ..GrblConfig::default()
            },
        },
    };
    Ok(RigChoice {
        lidar,
        rail,
        sim: SimChoice {
            speed: s.sim_speed,
            seed: s.sim_seed,
            direction: None,
        },
        rail_toward: if s.rail_toward_minus_z {
            RailToward::MinusZ
        } else {
            RailToward::PlusZ
        },
    })
}
