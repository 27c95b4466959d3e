//! `railcal measure SESSION --calib CALIB.json [--planes N] [--json]`: assemble a session
//! of a known object with a calibration, find its planes and print every pairwise angle and
//! the separation of near-parallel planes, with uncertainties from the plane fits and from
//! the calibration's 1-sigma cone of v (the paper's validation, section 2.2).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::str::FromStr;

use clap::Args;
use nalgebra::Vector3;
use serde::Serialize;

use super::{CliError, Output, write_report};
use crate::files;
use crate::model::TimeOffset;
use crate::solver::assemble::Placement;
use crate::solver::measure::{
    MeasureError, MeasureOptions, Measurement, PARALLEL_TOLERANCE_DEG, RailCloud, Sigma,
    measure_cloud,
};
use crate::solver::planes::PlaneOptions;

/// A direction typed on the command line: `X,Y,Z` (normalised when used).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DirectionArg(pub [f64; 3]);

impl FromStr for DirectionArg {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        let [x, y, z] = parts.as_slice() else {
            return Err(format!("expected X,Y,Z (three numbers), got {s:?}"));
        };
        let mut v = [0.0; 3];
        for (slot, text) in v.iter_mut().zip([x, y, z]) {
            *slot = text
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("{text:?} is not a finite number"))?;
        }
        if v.iter().all(|x| *x == 0.0) {
            return Err("the direction is zero".to_owned());
        }
        Ok(DirectionArg(v))
    }
}

/// Arguments of `railcal measure`.
#[derive(Debug, Args)]
pub struct MeasureArgs {
    /// The session file (the sphere radius may be absent).
    pub session: PathBuf,
    /// The calibration whose direction v assembles the stops and whose
    /// `direction_uncertainty_deg` enters the uncertainties.
    #[arg(long, required_unless_present_any = ["naive", "direction"])]
    pub calib: Option<PathBuf>,
    /// Most planes to extract, largest first.
    #[arg(long, default_value_t = 8)]
    pub planes: usize,
    /// Print one JSON document on stdout instead of the tables.
    #[arg(long)]
    pub json: bool,
    /// Continuous sessions: place the returns with this lidar-rail time offset τ, ms,
    /// instead of the calibration's (0 shows what ignoring the offset costs).
    #[arg(long, allow_hyphen_values = true)]
    pub time_offset_ms: Option<f64>,
    /// Assemble with v = (0, 0, ±1) (no calibration, sign from the session's
    /// `rail_toward`) to see the distortion; the direction contributes no uncertainty.
    #[arg(long, conflicts_with = "direction")]
    pub naive: bool,
    /// Assemble with this direction X,Y,Z instead of the calibration's (the calibration's
    /// uncertainty, if given, still applies).
    #[arg(long, allow_hyphen_values = true)]
    pub direction: Option<DirectionArg>,
    /// Range noise σ₀ of the lidar, mm: the inlier band is 3σ₀ plus the session's range
    /// resolution.
    #[arg(long, default_value_t = 0.8)]
    pub noise_mm: f64,
    /// Smallest plane, points (default: 100, or 0.1 % of the cloud if more).
    #[arg(long)]
    pub min_inliers: Option<usize>,
    /// Seed of the plane search (results are deterministic for a seed).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// One plane of the JSON document.
#[derive(Debug, Serialize)]
struct JsonPlane {
    normal: [f64; 3],
    offset_mm: f64,
    inliers: usize,
    rms_mm: f64,
    normal_sigma_deg: f64,
    offset_sigma_mm: f64,
}

/// One pair of the JSON document.
#[derive(Debug, Serialize)]
struct JsonPair {
    a: usize,
    b: usize,
    angle_deg: f64,
    distance_mm: Option<f64>,
    angle_sigma_deg: f64,
    distance_sigma_mm: Option<f64>,
}

/// The JSON document of `--json`.
#[derive(Debug, Serialize)]
struct JsonDoc {
    planes: Vec<JsonPlane>,
    pairs: Vec<JsonPair>,
}

fn json_doc(m: &Measurement) -> JsonDoc {
    JsonDoc {
        planes: m
            .planes
            .iter()
            .map(|p| JsonPlane {
                normal: [p.normal.x, p.normal.y, p.normal.z],
                offset_mm: p.offset_mm,
                inliers: p.inliers.len(),
                rms_mm: p.rms_mm,
                normal_sigma_deg: p.covariance.normal_sigma_deg(),
                offset_sigma_mm: p.offset_sigma_mm(),
            })
            .collect(),
        pairs: m
            .pairs
            .iter()
            .map(|q| JsonPair {
                a: q.a,
                b: q.b,
                angle_deg: q.angle_deg,
                distance_mm: q.distance_mm,
                angle_sigma_deg: q.angle_sigma_deg.total(),
                distance_sigma_mm: q.distance_sigma_mm.map(|s| s.total()),
            })
            .collect(),
    }
}

/// Runs `railcal measure`.
pub fn run(args: &MeasureArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    if args.planes == 0 {
        return Err(CliError::input("--planes 0: must be at least 1"));
    }
    if !(args.noise_mm.is_finite() && args.noise_mm > 0.0) {
        return Err(CliError::input(format!(
            "--noise-mm {}: must be a positive number",
            args.noise_mm
        )));
    }
    let loaded = files::read_session(&args.session)?;
    for w in &loaded.warnings {
        writeln!(io.err, "railcal: warning: {w}").ok();
    }
    let session = &loaded.session;
    let calib = match &args.calib {
        Some(path) => Some((path, files::read_calibration(path)?)),
        None => None,
    };
    let (direction, source) = if args.naive {
        (
            [0.0, 0.0, session.rail_toward.sign()],
            "v = (0, 0, ±1), no calibration".to_owned(),
        )
    } else if let Some(DirectionArg(d)) = args.direction {
        (d, "--direction".to_owned())
    } else if let Some((path, c)) = &calib {
        (c.direction, path.display().to_string())
    } else {
        return Err(CliError::input(
            "--calib: required (or --naive, or --direction X,Y,Z)",
        ));
    };
    let sigma_deg = match (&calib, args.naive) {
        (Some((_, c)), false) => c.direction_uncertainty_deg,
        _ => 0.0,
    };
    if let Some((path, c)) = &calib
        && c.rail_toward != session.rail_toward
    {
        writeln!(
            io.err,
            "railcal: warning: {} was solved with rail toward {} but the session says {}; using the calibration's direction as it is",
            path.display(),
            c.rail_toward.as_str(),
            session.rail_toward.as_str()
        )
        .ok();
    }
    let opts = MeasureOptions {
        planes: PlaneOptions {
            min_inliers: args
                .min_inliers
                .unwrap_or(PlaneOptions::default().min_inliers),
            seed: args.seed,
            ..crate::pipeline::plane_options(session, args.noise_mm, args.planes)
        },
        direction_sigma_deg: sigma_deg,
    };
    let offset = match args.time_offset_ms {
        Some(ms) if !ms.is_finite() => {
            return Err(CliError::input(format!(
                "--time-offset-ms {ms}: must be a finite number"
            )));
        }
        Some(ms) => Some(TimeOffset {
            offset_s: ms * 1e-3,
            uncertainty_s: None,
            estimated: false,
        }),
        None => calib.as_ref().and_then(|(_, c)| c.time_offset),
    };
    let cloud = Placement::with_calibration(session, offset.as_ref())
        .and_then(|p| RailCloud::from_session(session, &p))
        .map_err(|e| CliError::input_from(&loaded.source, e))?;
    let v = Vector3::from(direction);
    let m = measure_cloud(&cloud, &v, &opts).map_err(|e| match e {
        MeasureError::BadDirection(_) | MeasureError::BadSigma(_) => {
            CliError::input_from(&source, e)
        }
        _ => CliError::solve_from(&loaded.source, e),
    })?;
    if args.json {
        let text = serde_json::to_string_pretty(&json_doc(&m))
            .map_err(|e| CliError::input_from("encoding the report", e))?;
        return write_report(io, &format!("{text}\n"));
    }
    let mut text = human(&m, &loaded.source, session.stops.len(), &source);
    if let Some(line) = super::assemble::offset_line(session, offset.as_ref()) {
        text.insert_str(
            text.find('\n').map_or(0, |i| i + 1),
            &format!("placement              {line}\n"),
        );
    }
    write_report(io, &text)
}

fn pm(value: f64, s: &Sigma, digits: usize, with_v: bool) -> String {
    if with_v {
        format!(
            "{value:.digits$} ± {:.digits$} (fit {:.digits$}, v {:.digits$})",
            s.total(),
            s.fit,
            s.direction
        )
    } else {
        format!("{value:.digits$} ± {:.digits$}", s.fit)
    }
}

fn human(m: &Measurement, file: &str, stops: usize, source: &str) -> String {
    let mut t = String::new();
    let v = m.direction;
    let with_v = m.direction_sigma_deg > 0.0;
    writeln!(t, "{file}: {stops} stops, {} valid returns", m.points).ok();
    write!(
        t,
        "direction v            [{:.6}, {:.6}, {:.6}]",
        v.x, v.y, v.z
    )
    .ok();
    if with_v {
        writeln!(t, " ± {:.4}° (1σ cone, {source})", m.direction_sigma_deg).ok();
    } else {
        writeln!(t, " ({source}; its uncertainty is not included)").ok();
    }
    writeln!(
        t,
        "planes                 {} (n·p = d in the frame of stop 0, n out of the scanned side)",
        m.planes.len()
    )
    .ok();
    writeln!(t).ok();
    writeln!(
        t,
        " plane  normal                          offset_mm  inliers  rms_mm  σ_normal_deg  σ_offset_mm"
    )
    .ok();
    for (i, p) in m.planes.iter().enumerate() {
        writeln!(
            t,
            "{i:>6}  [{:>8.5}, {:>8.5}, {:>8.5}]  {:>9.3}  {:>7}  {:>6.3}  {:>12.4}  {:>11.4}",
            p.normal.x,
            p.normal.y,
            p.normal.z,
            p.offset_mm,
            p.inliers.len(),
            p.rms_mm,
            p.covariance.normal_sigma_deg(),
            p.offset_sigma_mm()
        )
        .ok();
    }
    if m.pairs.is_empty() {
        return t;
    }
    writeln!(t).ok();
    writeln!(
        t,
        "  pair  angle between normals, deg                    distance, mm (planes within {PARALLEL_TOLERANCE_DEG}° of parallel)"
    )
    .ok();
    for q in &m.pairs {
        let angle = pm(q.angle_deg, &q.angle_sigma_deg, 4, with_v);
        let dist = match (q.distance_mm, q.distance_sigma_mm) {
            (Some(d), Some(s)) => pm(d, &s, 4, with_v),
            _ => "-".to_owned(),
        };
        writeln!(t, "{:>6}  {angle:<46}  {dist}", format!("{}-{}", q.a, q.b)).ok();
    }
    t
}
