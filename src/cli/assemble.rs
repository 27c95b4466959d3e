//! `railcal assemble SESSION --calib CALIB.json --out cloud.ply`: every valid return mapped
//! to the frame of stop 0 (eq. 8) as a PLY point cloud. A continuous sweep places each
//! return at its own time on the rail track, with the calibration's time offset
//! ([`crate::solver::assemble::Placement`]).

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;
use nalgebra::Vector3;

use super::{CliError, Output, write_report};
use crate::files;
use crate::solver::assemble::{Placement, assemble_placed, placed_returns};

/// Arguments of `railcal assemble`.
#[derive(Debug, Args)]
pub struct AssembleArgs {
    /// The session file.
    pub session: PathBuf,
    /// The calibration file whose direction v maps the stops.
    #[arg(long)]
    pub calib: PathBuf,
    /// Where to write the PLY cloud.
    #[arg(long)]
    pub out: PathBuf,
    /// Write binary little-endian PLY instead of ASCII.
    #[arg(long)]
    pub binary: bool,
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
    let placement = Placement::with_calibration(session, calib.time_offset.as_ref())
        .and_then(|p| placed_returns(&session.stops, &p))
        .map_err(|e| CliError::Input(format!("{}: {e}", loaded.source)))?;
    let cloud = assemble_placed(&placement, &v);
    let points = files::ply::ply_points(&cloud);
    files::ply::write_ply(&args.out, &points, args.binary)?;
    let mut t = String::new();
    writeln!(
        t,
        "wrote {} points from {} stops to {} ({}), v = [{:.6}, {:.6}, {:.6}]",
        points.len(),
        loaded.session.stops.len(),
        args.out.display(),
        if args.binary {
            "binary PLY"
        } else {
            "ASCII PLY"
        },
        x,
        y,
        z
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
