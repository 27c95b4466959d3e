//! `railcal import-bag BAG --out SESSION.json`: a rosbag2 recording (MCAP or sqlite3
//! storage, [`crate::files::ros::bag`]) of a rig's LaserScan and rail topics as a session,
//! stop-and-go or continuous ([`crate::files::ros::import`]).

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;

use super::capture::parse_toward;
use super::{CliError, Output, write_report};
use crate::files;
use crate::files::ros::bag::read_bag;
use crate::files::ros::import::{ImportOptions, MotionChoice, import};
use crate::model::RailToward;

/// Arguments of `railcal import-bag`.
#[derive(Debug, Args)]
pub struct ImportBagArgs {
    /// The bag: a rosbag2 folder (with its .mcap or .db3 files) or one .mcap or .db3 file.
    pub bag: PathBuf,
    /// Where to write the session.
    #[arg(long)]
    pub out: PathBuf,
    /// The sensor_msgs/msg/LaserScan topic.
    #[arg(long, default_value = "/scan")]
    pub scan_topic: String,
    /// The rail's topic: sensor_msgs/msg/JointState, std_msgs/msg/Float64 or Float32.
    #[arg(long, default_value = "/joint_states")]
    pub rail_topic: String,
    /// The rail's joint in a JointState topic (may be left out when it has one joint).
    #[arg(long)]
    pub joint: Option<String>,
    /// The unit of the rail's samples.
    #[arg(long, value_enum, default_value_t = RailUnit::M)]
    pub rail_unit: RailUnit,
    /// Stop-and-go (scans grouped where the rail stands still) or continuous (every scan
    /// with per-return times and the rail's track); auto decides by the share of still scans.
    #[arg(long, value_enum, default_value_t = MotionArg::Auto)]
    pub motion: MotionArg,
    /// The most the rail may move during a scan for it to count as still, mm.
    #[arg(long, default_value_t = 0.05)]
    pub standstill_mm: f64,
    /// The calibration ball's radius, written into the session.
    #[arg(long)]
    pub sphere_radius_mm: Option<f64>,
    /// The session's rail_toward: +z or -z.
    #[arg(long, default_value = "+z", value_parser = parse_toward, allow_hyphen_values = true)]
    pub rail_toward: RailToward,
}

/// `--rail-unit`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RailUnit {
    /// Metres (ROS's unit for prismatic joints).
    M,
    /// Millimetres.
    Mm,
}

/// `--motion`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MotionArg {
    /// Decide from the recording.
    Auto,
    /// The rail stands still at each stop.
    StopAndGo,
    /// The rail sweeps while the lidar spins.
    Continuous,
}

/// Runs `railcal import-bag`.
pub fn run(args: &ImportBagArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    if !(args.standstill_mm.is_finite() && args.standstill_mm >= 0.0) {
        return Err(CliError::input(format!(
            "--standstill-mm {}: must be a number >= 0",
            args.standstill_mm
        )));
    }
    let bag = read_bag(&args.bag, &[&args.scan_topic, &args.rail_topic])
        .map_err(|e| CliError::Input(super::Failure::from_error(e)))?;
    let mut opts = ImportOptions::new(&args.scan_topic, &args.rail_topic);
    opts.joint.clone_from(&args.joint);
    opts.rail_mm_per_unit = match args.rail_unit {
        RailUnit::M => 1000.0,
        RailUnit::Mm => 1.0,
    };
    opts.motion = match args.motion {
        MotionArg::Auto => MotionChoice::Auto,
        MotionArg::StopAndGo => MotionChoice::StopAndGo,
        MotionArg::Continuous => MotionChoice::Continuous,
    };
    opts.standstill_mm = args.standstill_mm;
    opts.sphere_radius_mm = args.sphere_radius_mm;
    opts.rail_toward = args.rail_toward;
    let (session, summary) =
        import(&bag, &opts).map_err(|e| CliError::input_from(args.bag.display(), e))?;
    files::write_session(&args.out, &session)?;
    let mut t = String::new();
    writeln!(t, "{}: {summary}", args.bag.display()).ok();
    writeln!(t, "wrote {}", args.out.display()).ok();
    if session.sphere_radius_mm.is_none() {
        writeln!(
            t,
            "no --sphere-radius-mm: give the ball's radius to calibrate (railcal solve --sphere-radius-mm R)"
        )
        .ok();
    }
    write_report(io, &t)
}
