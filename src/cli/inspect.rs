//! `railcal inspect SESSION`: what a session file holds, and where the sphere was found.

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;

use super::{CliError, Output, write_report};
use crate::files;
use crate::solver::sphere_find::{FindOptions, Roi, find_sphere};

/// Arguments of `railcal inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The session file.
    pub session: PathBuf,
    /// Region of interest for the sphere: A0:A1:R0:R1 (degrees, mm).
    #[arg(long)]
    pub roi: Option<Roi>,
}

/// The device identity recorded in a `lidar` or `rail` object (docs/formats.md, "Device
/// metadata"), as ", firmware 1.29, serial …, port /dev/serial/by-id/…"; empty without any.
fn identity(extra: &serde_json::Map<String, serde_json::Value>) -> String {
    [
        ("firmware", "firmware"),
        ("serial_number", "serial"),
        ("port_by_id", "port"),
    ]
    .iter()
    .filter_map(|(key, label)| {
        let v = extra.get(*key)?;
        Some(match v.as_str() {
            Some(text) => format!(", {label} {text}"),
            None => format!(", {label} {v}"),
        })
    })
    .collect()
}

/// Runs `railcal inspect`.
pub fn run(args: &InspectArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let loaded = files::read_session(&args.session)?;
    for w in &loaded.warnings {
        writeln!(io.err, "railcal: warning: {w}").ok();
    }
    let s = &loaded.session;
    let mut t = String::new();
    let name = args.session.display();
    writeln!(t, "file           {name}").ok();
    if let Some(notes) = &s.notes {
        writeln!(t, "notes          {notes}").ok();
    }
    if let Some(when) = &s.captured_utc {
        writeln!(t, "captured       {when}").ok();
    }
    if let Some(l) = &s.lidar {
        let model = l.model.as_deref().unwrap_or("unknown model");
        let res = l
            .range_resolution_mm
            .map_or(String::new(), |r| format!(", range step {r} mm"));
        let step = l
            .angle_step_deg
            .map_or(String::new(), |a| format!(", angle step {a}°"));
        let id = identity(&l.extra);
        writeln!(t, "lidar          {model}{res}{step}{id}").ok();
    }
    if let Some(r) = &s.rail {
        let model = r.model.as_deref().unwrap_or("unknown model");
        let axis = r
            .axis
            .as_deref()
            .map_or(String::new(), |a| format!(", axis {a}"));
        let id = identity(&r.extra);
        writeln!(t, "rail           {model}{axis}{id}").ok();
    }
    match s.sphere_radius_mm {
        Some(r) => writeln!(
            t,
            "sphere         radius {r:.3} mm, rail toward {}",
            s.rail_toward.as_str()
        ),
        None => writeln!(
            t,
            "sphere         none stated (a session of another object), rail toward {}",
            s.rail_toward.as_str()
        ),
    }
    .ok();
    let rails: Vec<f64> = s.stops.iter().map(|st| st.rail_mm).collect();
    let (lo, hi) = rails
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let scans: usize = s.stops.iter().map(|st| st.scans.len()).sum();
    let returns: usize = s
        .stops
        .iter()
        .flat_map(|st| &st.scans)
        .map(|sc| sc.range_mm.len())
        .sum();
    let valid: usize = s.stops.iter().map(|st| st.valid_count()).sum();
    writeln!(
        t,
        "stops          {} (rail {lo:.3} .. {hi:.3} mm, span {:.3} mm)",
        s.stops.len(),
        hi - lo
    )
    .ok();
    writeln!(
        t,
        "scans          {scans} ({:.1} per stop)",
        scans as f64 / s.stops.len().max(1) as f64
    )
    .ok();
    writeln!(t, "returns        {returns} ({valid} valid)").ok();
    writeln!(t, "motion         {}", motion_text(s)).ok();

    let detection = s.sphere_radius_mm.map(|r| {
        let opts = FindOptions {
            roi: args.roi,
            ..FindOptions::default()
        };
        find_sphere(&s.stops, r, s.rail_toward, &opts)
    });
    match &detection {
        None => {}
        Some(Err(e)) => {
            writeln!(t, "sphere found   no: {e}").ok();
        }
        Some(Ok(d)) => {
            let found = d.stops.iter().filter(|st| st.points_mm.len() >= 3).count();
            let points: usize = d.stops.iter().map(|st| st.points_mm.len()).sum();
            writeln!(
                t,
                "sphere found   in {found} of {} stops, {points} points",
                s.stops.len()
            )
            .ok();
            for w in &d.warnings {
                writeln!(t, "               note: {w}").ok();
            }
        }
    }
    writeln!(t).ok();
    writeln!(
        t,
        " stop    rail_mm  scans  returns  valid  sphere_pts  circle_r_mm  arc_deg"
    )
    .ok();
    for (k, st) in s.stops.iter().enumerate() {
        let returns: usize = st.scans.iter().map(|sc| sc.range_mm.len()).sum();
        let sphere = match &detection {
            Some(Ok(d)) => d.stops.get(k).map(|sd| {
                let (r, arc) = sd.circle.map_or(("-".to_string(), "-".to_string()), |c| {
                    (
                        format!("{:.3}", c.circle.radius_mm),
                        format!("{:.1}", c.arc_deg),
                    )
                });
                format!("{:>10}  {r:>11}  {arc:>7}", sd.points_mm.len())
            }),
            _ => None,
        }
        .unwrap_or_else(|| format!("{:>10}  {:>11}  {:>7}", "-", "-", "-"));
        writeln!(
            t,
            "{k:>5}  {:>9.3}  {:>5}  {returns:>7}  {:>5}  {sphere}",
            st.rail_mm,
            st.scans.len(),
            st.valid_count()
        )
        .ok();
    }
    write_report(io, &t)
}

/// The session's motion in words: "stop-and-go", or for a continuous sweep its duration,
/// the rail reports and their rate, the speeds and the travel within one revolution.
fn motion_text(s: &crate::model::Session) -> String {
    use crate::model::Motion;
    let Some(track) = s
        .rail_track
        .as_ref()
        .filter(|_| s.motion == Motion::Continuous)
    else {
        return s.motion.as_str().to_owned();
    };
    let times = s
        .stops
        .iter()
        .flat_map(|st| &st.scans)
        .filter_map(|sc| sc.t_s.as_ref())
        .flat_map(|t| t.first().into_iter().chain(t.last()));
    let (t0, t1) = times.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
        (a.min(x), b.max(x))
    });
    let n = track.t_s.len();
    let track_s = track.t_s[n - 1] - track.t_s[0];
    // The median speed of the intervals in which the rail moves (one interval's slope
    // carries the report jitter).
    let mut speeds: Vec<f64> = track
        .t_s
        .windows(2)
        .zip(track.rail_mm.windows(2))
        .map(|(t, x)| ((x[1] - x[0]) / (t[1] - t[0])).abs())
        .filter(|v| *v > 0.1)
        .collect();
    speeds.sort_by(f64::total_cmp);
    let median_speed = speeds.get(speeds.len() / 2).copied().unwrap_or(0.0);
    let reversals = track
        .rail_mm
        .windows(3)
        .filter(|x| (x[1] - x[0]) * (x[2] - x[1]) < 0.0)
        .count();
    format!(
        "continuous: {:.2} s of returns, rail track of {n} reports over {track_s:.2} s ({:.1} Hz), median speed {median_speed:.1} mm/s while moving, {reversals} reversal(s), up to {:.3} mm of travel within a revolution",
        t1 - t0,
        (n - 1) as f64 / track_s.max(f64::MIN_POSITIVE),
        crate::solver::continuous::revolution_span_mm(s)
    )
}
