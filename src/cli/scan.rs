//! `railcal scan --lidar PROTO:PORT[@BAUD] --revolutions N --out S.json`: records N
//! complete revolutions at one position as a one-stop session (each revolution one scan;
//! the partial first revolution is dropped). PROTO is `delta`, `ld06`, `rplidar`, `ydlidar`
//! or `sim`
//! (`sim` or `sim:SCENARIO`). Works on any pseudo-terminal path as on a USB port.
//!
//! Every failure names the port and exits with 2: missing port, permission denied, busy,
//! no data, no valid frames at the baud rates tried, too few revolutions within
//! `--timeout-s`. Nothing here can hang: every read has a deadline.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;

use super::{CliError, Output, write_report};
use crate::device::lidar::revolution::{Mounting, empty_revolutions_warning};
use crate::device::lidar::rplidar::ModeChoice;
use crate::device::port::{DeviceSpec, Protocol};
use crate::device::serial_lidar::{SerialLidar, SerialLidarConfig, protocol_title};
use crate::files;
use crate::model::{LidarInfo, RailToward, Scan, Session, Stop};
use crate::sim;

/// Arguments of `railcal scan`.
#[derive(Debug, Args)]
pub struct ScanArgs {
    /// The lidar: `delta:PORT`, `ld06:PORT`, `rplidar:PORT`, `ydlidar:PORT` (each optionally
    /// `@BAUD`), or
    /// `sim` / `sim:SCENARIO`.
    #[arg(long)]
    pub lidar: String,
    /// Complete revolutions to record.
    #[arg(long, default_value_t = 10)]
    pub revolutions: usize,
    /// Where to write the session.
    #[arg(long)]
    pub out: PathBuf,
    /// Radius of the calibration sphere, written to the session.
    #[arg(long)]
    pub sphere_radius_mm: Option<f64>,
    /// Give up when the revolutions have not arrived within this many seconds.
    #[arg(long, default_value_t = 10.0)]
    pub timeout_s: f64,
    /// The unit is mounted upside down (angles mirrored).
    #[arg(long)]
    pub mirror: bool,
    /// Added to every angle (after mirroring), degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub angle_offset_deg: f64,
    /// RPLIDAR scan mode, by the device's name for it (e.g. Standard, Express, Boost,
    /// Sensitivity, DenseBoost) or its id; default: the best mode the device offers.
    #[arg(long)]
    pub mode: Option<String>,
}

/// The RPLIDAR scan mode asked for by `--mode`: the device's best without one. Only the
/// RPLIDAR has modes, so `--mode` with any other protocol is an input error.
///
/// # Errors
/// `--mode` given for a lidar other than `rplidar`, or empty.
pub(super) fn scan_mode_choice(
    mode: Option<&str>,
    protocol: Protocol,
) -> Result<ModeChoice, CliError> {
    match mode.map(str::trim) {
        None => Ok(ModeChoice::Best),
        Some("") => Err(CliError::input(
            "--mode: empty; name a scan mode (e.g. Standard, Boost) or its id",
        )),
        Some(m) if protocol == Protocol::Rplidar => Ok(ModeChoice::Named(m.to_owned())),
        Some(m) => Err(CliError::input(format!(
            "--mode {m}: scan modes are an RPLIDAR setting; the {} lidar has none",
            protocol.as_str()
        ))),
    }
}

/// Runs `railcal scan`.
pub fn run(args: &ScanArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let spec =
        DeviceSpec::parse(&args.lidar).map_err(|e| CliError::input(format!("--lidar {e}")))?;
    if args.revolutions == 0 {
        return Err(CliError::input("--revolutions: must be at least 1"));
    }
    if !(args.timeout_s.is_finite() && args.timeout_s > 0.0) {
        return Err(CliError::input(format!(
            "--timeout-s {}: must be a positive number",
            args.timeout_s
        )));
    }
    if let Some(r) = args.sphere_radius_mm
        && !(r.is_finite() && r > 0.0)
    {
        return Err(CliError::input(format!(
            "--sphere-radius-mm {r}: must be a positive number"
        )));
    }
    let mounting = Mounting {
        mirrored: args.mirror,
        angle_offset_deg: args.angle_offset_deg,
    };
    if !mounting.is_valid() {
        return Err(CliError::input(
            "--angle-offset-deg: must be a finite number",
        ));
    }
    let timeout = Duration::try_from_secs_f64(args.timeout_s)
        .map_err(|e| CliError::input_from("--timeout-s", e))?;
    let mode = scan_mode_choice(args.mode.as_deref(), spec.protocol)?;
    let captured_utc = crate::report::rfc3339_now();
    let (scans, info, summary) = match spec.protocol {
        Protocol::Sim => scan_sim(&spec, args.revolutions, mounting)?,
        Protocol::Delta | Protocol::Ld06 | Protocol::Rplidar | Protocol::Ydlidar => {
            scan_serial(&spec, args.revolutions, (mounting, mode), timeout, io)?
        }
        Protocol::Grbl => {
            return Err(CliError::input(format!(
                "--lidar {}: grbl is a rail controller, not a lidar",
                args.lidar
            )));
        }
    };
    let empty = scans.iter().filter(|s| s.valid_count() == 0).count();
    if let Some(w) = empty_revolutions_warning(empty, scans.len()) {
        writeln!(io.err, "railcal: warning: {w}").ok();
    }
    let session = Session {
        sphere_radius_mm: args.sphere_radius_mm,
        rail_toward: RailToward::default(),
        lidar: Some(info),
        rail: None,
        notes: Some(format!("railcal scan --lidar {}", args.lidar)),
        captured_utc: Some(captured_utc),
        motion: crate::model::Motion::StopAndGo,
        rail_track: None,
        stops: vec![Stop {
            rail_mm: 0.0,
            scans,
        }],
    };
    files::write_session(&args.out, &session)?;
    let points: usize = session
        .stops
        .iter()
        .flat_map(|s| &s.scans)
        .map(|s| s.range_mm.len())
        .sum();
    let valid = session.stops.iter().map(Stop::valid_count).sum::<usize>();
    let n = args.revolutions;
    write_report(
        io,
        &format!(
            "wrote {}: 1 stop, {n} revolutions, {} points per revolution on average ({} valid)\n{summary}\n",
            args.out.display(),
            points / n,
            valid / n
        ),
    )
}

/// Revolutions from the simulator (`sim` or `sim:SCENARIO`), at rail position 0.
fn scan_sim(
    spec: &DeviceSpec,
    n: usize,
    mounting: Mounting,
) -> Result<(Vec<Scan>, LidarInfo, String), CliError> {
    let name = if spec.port.is_empty() {
        "paper-like"
    } else {
        spec.port.as_str()
    };
    let cfg = sim::scenario(name).ok_or_else(|| {
        let names: Vec<&str> = sim::SCENARIOS.iter().map(|(n, _)| *n).collect();
        CliError::input(format!(
            "--lidar sim:{name}: unknown scenario; choose one of {}",
            names.join(", ")
        ))
    })?;
    let mut lidar = sim::VirtualLidar::new(&cfg, 1)
        .map_err(|e| CliError::input(format!("--lidar sim:{name}: {e}")))?;
    let scans = (0..n)
        .map(|_| {
            let mut s = lidar.revolution(0.0);
            for a in &mut s.angle_deg {
                *a = mounting.apply_deg(*a);
            }
            s
        })
        .collect();
    let mut info = LidarInfo {
        model: Some(lidar.lidar().model.clone()),
        range_resolution_mm: Some(lidar.lidar().noise.quantisation_mm),
        angle_step_deg: Some(lidar.lidar().angle_step_deg),
        extra: serde_json::Map::new(),
    };
    mounting.record(&mut info);
    info.extra
        .insert("protocol".into(), serde_json::Value::from("sim"));
    Ok((scans, info, format!("simulated lidar, scenario {name}")))
}

/// Revolutions from a serial lidar.
fn scan_serial(
    spec: &DeviceSpec,
    n: usize,
    (mounting, mode): (Mounting, ModeChoice),
    timeout: Duration,
    io: &mut Output<'_>,
) -> Result<(Vec<Scan>, LidarInfo, String), CliError> {
    let started = Instant::now();
    let mut cfg = SerialLidarConfig::new(spec.protocol, &spec.port);
    cfg.bauds = spec.bauds();
    cfg.mounting = mounting;
    cfg.rplidar_mode = mode;
    // Share the time budget between the baud rates tried, and keep silence under it.
    let per_baud = timeout / u32::try_from(cfg.bauds.len().max(1)).unwrap_or(1);
    cfg.detect_window = per_baud.min(Duration::from_secs(3));
    cfg.silence = timeout.min(Duration::from_secs(2));
    let mut lidar =
        SerialLidar::open(&cfg).map_err(|e| CliError::Input(super::Failure::from_error(e)))?;
    for w in lidar.warnings() {
        writeln!(io.err, "railcal: warning: {w}").ok();
    }
    let mut scans = Vec::with_capacity(n);
    while scans.len() < n {
        let left = timeout.saturating_sub(started.elapsed());
        if left.is_zero() {
            let s = lidar.stats();
            return Err(CliError::input(format!(
                "only {} of {n} complete revolutions within {:.1} s on {} ({} frames ok, {} bytes skipped)",
                scans.len(),
                timeout.as_secs_f64(),
                spec.port,
                s.decoder.frames_ok,
                s.decoder.bytes_skipped
            )));
        }
        match lidar.read_revolution(left.min(Duration::from_millis(200))) {
            // One stop: the per-return times only matter on a moving rail.
            Ok(Some((scan, _))) => scans.push(scan.without_times()),
            Ok(None) => {}
            Err(e) => {
                return Err(CliError::input(format!(
                    "{e} (after {} of {n} revolutions)",
                    scans.len()
                )));
            }
        }
    }
    let s = lidar.stats();
    let summary = format!(
        "{} lidar on {} at {} baud: {} frames ok, {} checksum failures, {} malformed, {} bytes skipped, {} partial-revolution samples dropped",
        protocol_title(spec.protocol),
        spec.port,
        lidar.baud(),
        s.decoder.frames_ok,
        s.decoder.checksum_failures,
        s.decoder.malformed_frames,
        s.decoder.bytes_skipped,
        s.partial_samples_dropped
    );
    Ok((scans, lidar.info(), summary))
}
