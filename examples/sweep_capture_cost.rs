//! What a long continuous capture costs: saving revolution n must cost the same whether n
//! is 1 or 2000 (the journal appends; nothing is rewritten), and the solve of a 3-minute
//! sweep must be quick.
//!
//! ```sh
//! cargo run --release --example sweep_capture_cost -- [--minutes 3] [--speed 10]
//! ```
//!
//! 1. The capture: the simulated rig sweeps 0 → 300 mm and back at 1200/600 mm/min for
//!    `--minutes` of rig time (run `--speed` times faster than real time), through the
//!    same sequencer, journal and compaction as `railcal capture --continuous`. Printed:
//!    the revolutions kept and dropped, the time the capture thread spent saving each
//!    revolution (journal append + session), by deciles of the capture, and the final
//!    compaction.
//! 2. The solve of the session it wrote (joint, continuous, τ free), as `railcal solve`.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use railcal::device::clock::Clock;
use railcal::device::rail_driver::RailHandle;
use railcal::device::sequencer::{
    CaptureConfig, CapturePlan, Outcome, SequencerEvent, SequencerHandle, SweepPlan,
};
use railcal::device::sim_rig::{SimRig, SimRigConfig};
use railcal::device::source::{LidarHandle, no_waker};
use railcal::files::{self, CaptureJournal};

fn arg(name: &str, default: f64) -> f64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sweep_capture_cost: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), String> {
    let minutes = arg("--minutes", 3.0);
    let speed = arg("--speed", 10.0);
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let out = dir.path().join("long-sweep.json");

    // 1. The capture. Passes of 300 mm alternate 20 and 10 mm/s: 15 s and 30 s.
    let passes = ((minutes * 60.0) / 22.5).round().max(2.0) as usize;
    let clock = Clock::scaled(speed);
    let rig_cfg = SimRigConfig {
        limits: railcal::device::rail::TravelLimits {
            min_mm: 0.0,
            max_mm: 300.0,
        },
        ..SimRigConfig::default()
    }
    .with_clock(clock);
    let rig = SimRig::new(&rig_cfg).map_err(|e| e.to_string())?;
    let lidar = LidarHandle::spawn(rig.lidar, no_waker()).map_err(|e| e.to_string())?;
    let rail = RailHandle::spawn(rig.rail, no_waker()).map_err(|e| e.to_string())?;
    let sweep =
        SweepPlan::new(0.0, 300.0, vec![1200.0, 600.0], passes).map_err(|e| e.to_string())?;
    let cfg = CaptureConfig {
        plan: CapturePlan::continuous(sweep),
        out: out.clone(),
        sphere_radius_mm: Some(114.0),
        rail_toward: railcal::model::RailToward::PlusZ,
        notes: Some("sweep_capture_cost".into()),
        clock,
    };
    println!(
        "capture: {passes} passes of 300 mm at 1200/600 mm/min, {:.1} min of rig time at {speed}x",
        passes as f64 * 22.5 / 60.0
    );
    let started = Instant::now();
    let capture =
        SequencerHandle::spawn(lidar, rail, cfg, no_waker()).map_err(|e| e.to_string())?;
    let mut arrivals: Vec<Instant> = Vec::new();
    let mut warnings = Vec::new();
    let outcome = loop {
        match capture.recv_timeout(Duration::from_secs(30)) {
            Ok(SequencerEvent::StopCaptured { .. }) => arrivals.push(Instant::now()),
            Ok(SequencerEvent::Warning(w)) => warnings.push(w),
            Ok(SequencerEvent::Finished { outcome, .. }) => break outcome,
            Ok(_) => {}
            Err(e) => return Err(format!("the capture went silent: {e}")),
        }
    };
    let wall = started.elapsed();
    capture.shutdown();
    if outcome != Outcome::Completed {
        return Err(format!("capture: {outcome:?}"));
    }
    let revolutions = arrivals.len();
    println!(
        "  {revolutions} revolutions kept in {:.1} s wall; warnings: {}",
        wall.as_secs_f64(),
        if warnings.is_empty() {
            "none".to_owned()
        } else {
            warnings.join(" | ")
        }
    );
    let session = files::read_session(&out)
        .map_err(|e| e.to_string())?
        .session;
    let bytes = std::fs::metadata(&out).map_or(0, |m| m.len());
    println!(
        "  session: {} stops, {} track reports, {:.1} MB",
        session.stops.len(),
        session.rail_track.as_ref().map_or(0, |t| t.t_s.len()),
        bytes as f64 / 1e6
    );

    // What saving costs as the session grows: append the same revolutions to a fresh
    // journal and time each append, by deciles (the capture thread's own saving is this
    // call plus a push onto a Vec).
    let jdir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let jout = jdir.path().join("j.json");
    let empty = railcal::model::Session {
        stops: Vec::new(),
        rail_track: None,
        ..session.clone()
    };
    let mut journal = CaptureJournal::create(&jout, &empty).map_err(|e| e.to_string())?;
    let mut cost = Vec::with_capacity(session.stops.len());
    for stop in &session.stops {
        let t = Instant::now();
        journal.append_stop(stop).map_err(|e| e.to_string())?;
        cost.push(t.elapsed().as_secs_f64() * 1e6);
    }
    println!("  saving one revolution (µs, median per decile of the capture):");
    let deciles: Vec<String> = cost
        .chunks(cost.len().div_ceil(10).max(1))
        .map(|c| {
            let mut c = c.to_vec();
            c.sort_by(f64::total_cmp);
            format!("{:.0}", c[c.len() / 2])
        })
        .collect();
    println!("    {}", deciles.join("  "));
    let t = Instant::now();
    journal
        .compact(&jout, &session)
        .map_err(|e| e.to_string())?;
    println!(
        "  compaction at the end (one atomic write of the whole session): {:.0} ms",
        t.elapsed().as_secs_f64() * 1e3
    );

    // 2. The solve, exactly as `railcal solve OUT --json` (reading, finding, solving).
    let path = out.to_string_lossy().into_owned();
    let (mut stdout, mut stderr) = (Vec::new(), Vec::new());
    let t = Instant::now();
    let code = railcal::cli::run(
        ["railcal", "solve", path.as_str(), "--json"],
        &mut railcal::cli::Output {
            out: &mut stdout,
            err: &mut stderr,
            err_is_terminal: false,
        },
    );
    let solve_s = t.elapsed().as_secs_f64();
    if code != 0 {
        return Err(format!("solve: {}", String::from_utf8_lossy(&stderr)));
    }
    let cal: serde_json::Value =
        serde_json::from_slice(&stdout).map_err(|e| format!("solve output: {e}"))?;
    println!(
        "solve (railcal solve, reading and sphere finding included): {solve_s:.2} s for {} revolutions; v = {}, τ = {:.2} ± {:.2} ms (simulated 20 ms)",
        session.stops.len(),
        cal["direction"],
        cal["time_offset_s"].as_f64().unwrap_or(f64::NAN) * 1e3,
        cal["time_offset_uncertainty_s"]
            .as_f64()
            .unwrap_or(f64::NAN)
            * 1e3,
    );
    Ok(())
}
