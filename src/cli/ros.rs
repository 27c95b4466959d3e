//! `railcal export-ros CALIB (--session S | --travel-mm A:B) [--urdf rig.urdf]`: the
//! calibration as a URDF prismatic joint and the ROS 2 static transform of the rail frame
//! (conventions in [`crate::files::ros`]).

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;

use super::plan::Interval;
use super::{CliError, Output, write_report};
use crate::files;
use crate::files::ros::urdf::joint_value_formula;
use crate::files::ros::{JointSpec, RailFrame, static_transform_command, urdf};

/// Arguments of `railcal export-ros`.
#[derive(Debug, Args)]
pub struct ExportRosArgs {
    /// The calibration file.
    pub calib: PathBuf,
    /// The session it was solved from: gives the joint's travel (its stops' span) and the
    /// rail reading at stop 0.
    #[arg(
        long,
        required_unless_present = "travel_mm",
        conflicts_with = "travel_mm"
    )]
    pub session: Option<PathBuf>,
    /// The joint's travel A:B in mm relative to stop 0 (instead of `--session`).
    #[arg(long, allow_hyphen_values = true)]
    pub travel_mm: Option<Interval>,
    /// Write the URDF (a robot with the rail and lidar links and the prismatic joint) here.
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// The rail (parent) frame's name.
    #[arg(long, default_value = "rail")]
    pub rail_frame: String,
    /// The lidar (child) frame's name, e.g. the `frame_id` of your LaserScan messages.
    #[arg(long, default_value = "lidar")]
    pub lidar_frame: String,
}

/// Runs `railcal export-ros`.
pub fn run(args: &ExportRosArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let calib = files::read_calibration(&args.calib)?;
    let mut spec = JointSpec::with_travel(0.0, 0.0);
    if let Some(t) = args.travel_mm {
        spec.travel_mm = (t.from_mm, t.to_mm);
    }
    if let Some(path) = &args.session {
        let loaded = files::read_session(path)?;
        let from_session = JointSpec::for_session(&loaded.session);
        spec.travel_mm = from_session.travel_mm;
        spec.rail_zero_mm = from_session.rail_zero_mm;
    }
    for (flag, name) in [
        ("--rail-frame", &args.rail_frame),
        ("--lidar-frame", &args.lidar_frame),
    ] {
        if name.is_empty() || name.chars().any(|c| c.is_whitespace()) {
            return Err(CliError::input(format!(
                "{flag} {name:?}: a frame name must be non-empty and without spaces"
            )));
        }
    }
    spec.rail_frame.clone_from(&args.rail_frame);
    spec.lidar_frame.clone_from(&args.lidar_frame);
    if let Some(path) = &args.urdf {
        files::write_atomic(path, urdf(&calib, &spec).as_bytes())?;
    }
    let frame = RailFrame::new(calib.direction);
    let (roll, pitch, yaw) = frame.rpy();
    let mut t = String::new();
    writeln!(
        t,
        "rail frame {}: z along v = [{:.6}, {:.6}, {:.6}], x the lidar's x made perpendicular to v",
        spec.rail_frame, frame.direction.x, frame.direction.y, frame.direction.z
    )
    .ok();
    writeln!(
        t,
        "lidar in the rail frame: rpy = [{roll:.9}, {pitch:.9}, {yaw:.9}] rad, no translation"
    )
    .ok();
    writeln!(t, "static transform (ROS 2):").ok();
    writeln!(t, "  {}", static_transform_command(&calib, &spec)).ok();
    writeln!(
        t,
        "{}; travel {:.3}..{:.3} m",
        joint_value_formula(&spec),
        spec.travel_mm.0 / 1000.0,
        spec.travel_mm.1 / 1000.0
    )
    .ok();
    if let Some(path) = &args.urdf {
        writeln!(
            t,
            "wrote {}: prismatic joint {}_to_{}",
            path.display(),
            spec.rail_frame,
            spec.lidar_frame
        )
        .ok();
    }
    write_report(io, &t)
}
