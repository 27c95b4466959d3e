//! `railcal assemble SESSION --calib CALIB.json --out cloud.ply|cloud.pcd|cloud.mcap`: every
//! valid return mapped to the frame of stop 0 (eq. 8) as a PLY, PCD or PointCloud2 (MCAP)
//! cloud. A continuous sweep places each return at its own time on the rail track, with the
//! calibration's time offset ([`crate::solver::assemble::Placement`]).

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;
use nalgebra::Vector3;

use super::{CliError, Output, write_report};
use crate::files;
use crate::files::pcd::{LengthUnit, PcdEncoding};

/// Arguments of `railcal assemble`.
#[derive(Debug, Args)]
pub struct AssembleArgs {
    /// The session file.
    pub session: PathBuf,
    /// The calibration file whose direction v maps the stops.
    #[arg(long)]
    pub calib: PathBuf,
    /// Where to write the cloud.
    #[arg(long)]
    pub out: PathBuf,
    /// The cloud's format. Default: from the extension of `--out` (`.pcd` PCD, `.mcap` a
    /// ROS 2 PointCloud2 in MCAP, anything else PLY).
    #[arg(long, value_enum)]
    pub format: Option<CloudFormat>,
    /// Write binary (little-endian) instead of ASCII.
    #[arg(long)]
    pub binary: bool,
    /// Unit of the coordinates: PLY is always in mm, MCAP in m; PCD in mm or m (ROS and PCL
    /// expect m).
    #[arg(long, value_enum, default_value_t = UnitArg::Mm)]
    pub units: UnitArg,
    /// MCAP: the PointCloud2's frame_id (the lidar frame at stop 0).
    #[arg(long, default_value = "railcal_stop0")]
    pub frame_id: String,
    /// MCAP: the topic of the PointCloud2 message.
    #[arg(long, default_value = "/railcal/cloud")]
    pub topic: String,
}

/// A point cloud format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CloudFormat {
    /// Stanford PLY: x y z intensity stop.
    Ply,
    /// PCL's PCD v0.7: x y z intensity stop.
    Pcd,
    /// One ROS 2 sensor_msgs/msg/PointCloud2 in an MCAP file (Foxglove, ros2 bag play).
    Mcap,
}

/// `--units`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum UnitArg {
    /// Millimetres.
    Mm,
    /// Metres.
    M,
}

impl AssembleArgs {
    fn cloud_format(&self) -> CloudFormat {
        self.format.unwrap_or_else(|| {
            let ext = self
                .out
                .extension()
                .map(|e| e.to_string_lossy().to_ascii_lowercase());
            match ext.as_deref() {
                Some("pcd") => CloudFormat::Pcd,
                Some("mcap") => CloudFormat::Mcap,
                _ => CloudFormat::Ply,
            }
        })
    }
}

/// Runs `railcal assemble`.
pub fn run(args: &AssembleArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let loaded = files::read_session(&args.session)?;
    for w in &loaded.warnings {
        writeln!(io.err, "railcal: warning: {w}").ok();
    }
    let calib = files::read_calibration(&args.calib)?;
    if calib.rail_toward != loaded.session.rail_toward {
        writeln!(
            io.err,
            "railcal: warning: the calibration was solved with rail toward {} but the session says {}; using the calibration's direction as it is",
            calib.rail_toward.as_str(),
            loaded.session.rail_toward.as_str()
        )
        .ok();
    }
    let [x, y, z] = calib.direction;
    let v = Vector3::new(x, y, z);
    let session = &loaded.session;
    let points = crate::pipeline::assembled_cloud(session, &v, calib.time_offset.as_ref())
        .map_err(|e| CliError::input_from(&loaded.source, e))?;
    let encoding = if args.binary { "binary" } else { "ASCII" };
    let kind = match args.cloud_format() {
        CloudFormat::Ply => {
            if args.units != UnitArg::Mm {
                return Err(CliError::input(
                    "--units m: PLY clouds are written in mm; use --format pcd for metres",
                ));
            }
            files::ply::write_ply(&args.out, &points, args.binary)?;
            format!("{encoding} PLY, mm")
        }
        CloudFormat::Pcd => {
            let unit = match args.units {
                UnitArg::Mm => LengthUnit::Millimetres,
                UnitArg::M => LengthUnit::Metres,
            };
            let data = if args.binary {
                PcdEncoding::Binary
            } else {
                PcdEncoding::Ascii
            };
            files::pcd::write_pcd(&args.out, &points, data, unit)?;
            format!("{encoding} PCD, {}", unit.symbol())
        }
        CloudFormat::Mcap => {
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(0));
            files::ros::pointcloud::write_point_cloud_mcap(
                &args.out,
                &points,
                &args.topic,
                &args.frame_id,
                files::ros::msgs::Time::from_nanos(now),
            )?;
            format!(
                "PointCloud2 on {} in MCAP, m, frame {}",
                args.topic, args.frame_id
            )
        }
    };
    let mut t = String::new();
    writeln!(
        t,
        "wrote {} points from {} stops to {} ({kind}), v = [{x:.6}, {y:.6}, {z:.6}]",
        points.len(),
        loaded.session.stops.len(),
        args.out.display(),
    )
    .ok();
    if let Some(line) = offset_line(session, calib.time_offset.as_ref()) {
        writeln!(t, "{line}").ok();
    }
    write_report(io, &t)
}

/// For a continuous session, how its returns were placed: "placed on the rail track at
/// t + τ, τ = ..." (τ from the calibration, or 0 when it has none). `None` for stop-and-go.
pub fn offset_line(
    session: &crate::model::Session,
    offset: Option<&crate::model::TimeOffset>,
) -> Option<String> {
    (session.motion == crate::model::Motion::Continuous).then(|| match offset {
        Some(o) => format!(
            "each return placed on the rail track at t + τ, τ = {}",
            super::solve::time_offset_text(o)
        ),
        None => "each return placed on the rail track at t + τ, τ = 0 (the calibration has no time offset)".to_owned(),
    })
}
