//! `railcal capture` with real serial devices: a Delta-2 emulator on one pseudo-terminal
//! and the GRBL emulator on another, through the CLI in-process.
#![allow(clippy::unwrap_used)]

use crate::common::pty;

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use railcal::device::rail::{EmulatorConfig, GrblEmulator};

use crate::common::cli::railcal;

fn grbl() -> pty::Pty {
    pty::grbl(
        "emu-grbl",
        GrblEmulator::new(EmulatorConfig::default()),
        |_| true,
    )
}

/// A Delta-2 streaming two revolutions of the test scene in turn.
fn delta_stream(name: &str) -> pty::Pty {
    let scene = Arc::new(pty::scene_revolutions(2));
    pty::streaming(
        name,
        move |i| pty::delta_revolution(&scene[i % scene.len()]),
        None,
    )
}

fn capture(lidar: &str, rail: &str, out: &Path) -> (i32, String, String) {
    let lidar = format!("delta:{lidar}");
    let rail = format!("grbl:{rail}");
    railcal(&[
        "capture",
        "--lidar",
        lidar.as_str(),
        "--rail",
        rail.as_str(),
        "--plan",
        "0:10:5",
        "--revolutions",
        "1",
        "--feed",
        "3000",
        "--max-mm",
        "100",
        "--out",
        out.to_str().unwrap(),
    ])
}

fn session(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn rail_mm(s: &serde_json::Value) -> Vec<f64> {
    s["stops"]
        .as_array()
        .unwrap()
        .iter()
        .map(|st| st["rail_mm"].as_f64().unwrap())
        .collect()
}

#[test]
fn capture_with_a_delta2_and_a_grbl_rail_over_ptys() {
    let lidar = delta_stream("emu-delta");
    let rail = grbl();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.json");
    let (code, _, err) = capture(&lidar.path, &rail.path, &out);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("captured 3 stops"), "{err}");
    let s = session(&out);
    let mm = rail_mm(&s);
    assert_eq!(mm.len(), 3, "{mm:?}");
    for (got, want) in mm.iter().zip([0.0, 5.0, 10.0]) {
        assert!((got - want).abs() < 0.05, "{mm:?}");
    }
    for st in s["stops"].as_array().unwrap() {
        let scans = st["scans"].as_array().unwrap();
        assert_eq!(scans.len(), 1);
        assert!(scans[0]["range_mm"].as_array().unwrap().len() > 100);
    }
    // Lidar and rail metadata.
    assert_eq!(s["lidar"]["model"], "Delta-2", "{}", s["lidar"]);
    assert_eq!(s["lidar"]["port"], lidar.path.as_str(), "{}", s["lidar"]);
    assert_eq!(s["rail"]["model"], "GRBL", "{}", s["rail"]);
    assert_eq!(s["rail"]["axis"], "Z", "{}", s["rail"]);
    assert_eq!(s["rail"]["port"], rail.path.as_str(), "{}", s["rail"]);
}

#[test]
fn the_lidar_unplugged_mid_run_keeps_the_captured_stops_and_names_the_port() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.json");
    let scene = pty::scene_revolutions(1);
    let watched = out.clone();
    // Streams until the first stop is on disk, then pulls the cable.
    let lidar = pty::Pty::spawn("emu-delta-unplug", move |mut master, stop| {
        let bytes = pty::delta_revolution(&scene[0]);
        while !stop.load(Ordering::SeqCst) && railcal::files::journal_stop_count(&watched) == 0 {
            if !pty::write_all(&mut master, &bytes, stop) {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    });
    let rail = grbl();
    let (code, _, err) = capture(&lidar.path, &rail.path, &out);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains(lidar.path.as_str()), "{err}");
    let mm = rail_mm(&session(&out));
    assert!(!mm.is_empty() && mm.len() < 3, "{mm:?}");
    assert!(mm[0].abs() < 0.05, "{mm:?}");
}

#[test]
fn a_missing_rail_port_is_named_exit_2_and_nothing_is_written() {
    let scene = pty::scene_revolutions(1);
    let lidar = pty::streaming(
        "emu-delta-norail",
        move |_| pty::delta_revolution(&scene[0]),
        None,
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.json");
    let (code, _, err) = capture(&lidar.path, "/dev/railcal-no-such-port", &out);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("/dev/railcal-no-such-port"), "{err}");
    assert!(!out.exists());
}

#[test]
fn a_plan_beyond_the_rail_travel_is_refused_before_opening_ports() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.json");
    let (code, _, err) = railcal(&[
        "capture",
        "--lidar",
        "delta:/dev/railcal-no-lidar",
        "--rail",
        "grbl:/dev/railcal-no-rail",
        "--plan",
        "0:200:50",
        "--max-mm",
        "100",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("outside the rail's travel"), "{err}");
    assert!(!out.exists());
}

#[test]
fn a_manual_rail_prompts_on_stderr_and_reads_positions_from_stdin() {
    use std::io::{BufRead, BufReader, Write};
    use std::process::{Command, Stdio};

    let scene = pty::scene_revolutions(1);
    let lidar = pty::streaming(
        "emu-delta-manual",
        move |_| pty::delta_revolution(&scene[0]),
        None,
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.json");
    let spec = format!("delta:{}", lidar.path);
    let mut child = Command::new(env!("CARGO_BIN_EXE_railcal"))
        .args([
            "capture",
            "--lidar",
            spec.as_str(),
            "--rail",
            "manual",
            "--stops",
            "0,20",
            "--max-mm",
            "100",
            "--out",
            out.to_str().unwrap(),
        ])
        .stdin(Stdio::piped())
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let stderr = child.stderr.take().unwrap();
    // Answers each prompt as it appears: Enter at 0 mm, then an out-of-travel position
    // (refused, prompted again), then 20.1 mm typed.
    let reader = std::thread::Builder::new()
        .name("operator".into())
        .spawn(move || {
            let mut text = String::new();
            let mut prompts = 0;
            let mut r = BufReader::new(stderr);
            let mut chunk = Vec::new();
            // Prompts end with ": " and no newline: read up to the trailing space.
            while r.read_until(b' ', &mut chunk).unwrap() > 0 {
                let piece = String::from_utf8_lossy(&chunk).into_owned();
                chunk.clear();
                text.push_str(&piece);
                if text.matches("(or type where it is, mm): ").count() > prompts {
                    prompts += 1;
                    let answer: &[u8] = match prompts {
                        1 => b"\n",
                        2 => b"500\n",
                        _ => b"20.1\n",
                    };
                    stdin.write_all(answer).unwrap();
                    stdin.flush().unwrap();
                }
            }
            (text, prompts)
        })
        .unwrap();
    // Generous, but never hangs: a stuck capture is killed.
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if std::time::Instant::now() > deadline {
            child.kill().ok();
            break child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let (text, prompts) = reader.join().unwrap();
    assert!(status.success(), "{text}");
    assert_eq!(prompts, 3, "{text}");
    assert!(text.contains("move the rail to 0 mm"), "{text}");
    assert!(text.contains("move the rail to 20 mm"), "{text}");
    assert!(text.contains("not accepted"), "{text}");
    let s = session(&out);
    let mm = rail_mm(&s);
    assert_eq!(mm.len(), 2, "{mm:?}");
    assert!(mm[0].abs() < 1e-9 && (mm[1] - 20.1).abs() < 1e-9, "{mm:?}");
    assert_eq!(s["rail"]["model"], "manual", "{}", s["rail"]);
}

/// A continuous capture through the two pseudo-terminals: GRBL is polled during the sweep
/// (at least 10 reports per second while the carriage moves, each stamped on receipt), the
/// track goes there and back, and every revolution is a stop with per-return times that
/// the track covers.
#[test]
fn a_sweep_over_ptys_polls_grbl_during_the_motion_and_keeps_every_revolution() {
    let lidar = delta_stream("emu-delta-sweep");
    let rail = grbl();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sweep.json");
    let lidar_spec = format!("delta:{}", lidar.path);
    let rail_spec = format!("grbl:{}", rail.path);
    let (code, _, err) = railcal(&[
        "capture",
        "--lidar",
        lidar_spec.as_str(),
        "--rail",
        rail_spec.as_str(),
        "--continuous",
        "--sweep",
        "0:20",
        "--sweep-feed",
        "600",
        "--passes",
        "2",
        "--dwell-s",
        "0.3",
        "--feed",
        "3000",
        "--max-mm",
        "100",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("revolutions into"), "{err}");
    assert!(!railcal::files::journal_path(&out).exists(), "journal left");
    let loaded = railcal::files::read_session(&out).unwrap();
    let s = loaded.session;
    assert_eq!(s.motion, railcal::model::Motion::Continuous);
    let track = s.rail_track.as_ref().unwrap();
    // There (to 20 mm) and back (to 0 mm).
    let peak = track.rail_mm.iter().copied().fold(f64::MIN, f64::max);
    assert!((peak - 20.0).abs() < 0.05, "peak {peak}");
    assert!(
        track.rail_mm.last().unwrap().abs() < 0.05,
        "{:?}",
        track.rail_mm.last()
    );
    assert_eq!(
        railcal::device::sequencer::completed_passes(
            track,
            &railcal::device::sequencer::SweepPlan::new(0.0, 20.0, vec![600.0], 2).unwrap()
        ),
        2
    );
    // Reports while moving: at 10 mm/s the carriage spends about 1.9 s of each pass
    // between 0.5 and 19.5 mm.
    let moving: Vec<f64> = track
        .t_s
        .iter()
        .zip(&track.rail_mm)
        .filter(|(_, x)| (0.5..19.5).contains(*x))
        .map(|(t, _)| *t)
        .collect();
    let rate = moving.len() as f64 / (2.0 * 1.9);
    eprintln!(
        "sweep over ptys: {} revolutions, {} reports, {rate:.1} reports/s while moving",
        s.stops.len(),
        track.t_s.len()
    );
    assert!(
        rate >= 10.0,
        "{} reports while moving: {rate:.1} Hz",
        moving.len()
    );
    // Every revolution is a stop with times the track covers; rail_mm is the track at
    // its first return.
    assert!(s.stops.len() > 50, "{} revolutions", s.stops.len());
    let (t0, t1) = (track.t_s[0], *track.t_s.last().unwrap());
    for st in &s.stops {
        let t = st.scans[0].t_s.as_ref().unwrap();
        assert_eq!(t.len(), st.scans[0].angle_deg.len());
        assert!(t[0] >= t0 && *t.last().unwrap() <= t1);
        let x = track.sample(t[0]).unwrap().rail_mm;
        assert!((x - st.rail_mm).abs() < 1e-9);
    }
}
