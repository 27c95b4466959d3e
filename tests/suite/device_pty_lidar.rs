//! The real serial path end to end: lidar emulators behind pseudo-terminals, read by the
//! serial lidar loop and by `railcal scan`.
#![allow(clippy::unwrap_used)]

use crate::common::pty;

use std::time::{Duration, Instant};

use pty::BEAMS;
use railcal::device::lidar::revolution::Mounting;
use railcal::device::lidar::rplidar::{AnswerType, EmulatedScanMode, RplidarEmulator};
use railcal::device::lidar::ydlidar::YdModel;
use railcal::device::port::{PortError, Protocol};
use railcal::device::serial_lidar::{SerialLidar, SerialLidarConfig};
use railcal::model::Scan;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

/// Generous for a loaded 2-core machine; a passing test takes a fraction of it.
const PATIENCE: Duration = Duration::from_secs(10);

fn config(protocol: Protocol, path: &str) -> SerialLidarConfig {
    let mut cfg = SerialLidarConfig::new(protocol, path);
    cfg.detect_window = Duration::from_secs(3);
    cfg.silence = Duration::from_secs(3);
    cfg
}

fn revolutions(lidar: &mut SerialLidar, n: usize) -> Vec<Scan> {
    let t = Instant::now();
    let mut out = Vec::new();
    while out.len() < n {
        assert!(t.elapsed() < PATIENCE, "only {} revolutions", out.len());
        if let Some((scan, _)) = lidar.read_revolution(Duration::from_millis(100)).unwrap() {
            out.push(scan);
        }
    }
    out
}

/// Every decoded return sits at a beam of the scene with the scene's range, and has its
/// time (non-decreasing).
fn assert_matches_scene(scan: &Scan, truth: &Scan, tol_mm: f64, mounting: Mounting) {
    let t = scan
        .t_s
        .as_ref()
        .expect("a serial lidar times every return");
    assert_eq!(t.len(), BEAMS);
    assert!(t.windows(2).all(|w| w[1] >= w[0]), "non-decreasing times");
    assert_ranges_match_scene(scan, truth, tol_mm, mounting);
}

/// Every decoded return sits at a beam of the scene with the scene's range.
fn assert_ranges_match_scene(scan: &Scan, truth: &Scan, tol_mm: f64, mounting: Mounting) {
    assert_eq!(scan.range_mm.len(), BEAMS, "one full revolution");
    let mut compared = 0;
    for (a, r) in scan.angle_deg.iter().zip(&scan.range_mm) {
        // Undo the mounting to find the device angle.
        let device = if mounting.mirrored {
            (360.0 - (a - mounting.angle_offset_deg)).rem_euclid(360.0)
        } else {
            (a - mounting.angle_offset_deg).rem_euclid(360.0)
        };
        let want = pty::truth_range(truth, device);
        assert!((r - want).abs() <= tol_mm, "at {a}°: {r} vs {want}");
        if want > 0.0 {
            compared += 1;
        }
    }
    assert!(compared > 100, "{compared} valid returns compared");
}

#[test]
fn delta_stream_over_pty_decodes_the_scene_at_230400() {
    let truth = pty::scene_revolutions(1).remove(0);
    let t2 = truth.clone();
    let emu = pty::streaming("emu-delta", move |_| pty::delta_revolution(&t2), None);
    let mut lidar = SerialLidar::open(&config(Protocol::Delta, &emu.path)).unwrap();
    assert_eq!(lidar.baud(), 230_400);
    for scan in revolutions(&mut lidar, 3) {
        assert_matches_scene(&scan, &truth, 0.125, Mounting::default());
    }
    let s = lidar.stats();
    assert!(s.decoder.frames_ok >= 48, "{s:?}");
    assert_eq!(s.decoder.checksum_failures, 0);
    assert_eq!(lidar.info().model.as_deref(), Some("Delta-2"));
}

#[test]
fn ld06_stream_over_pty_decodes_the_scene_with_mounting() {
    let truth = pty::scene_revolutions(1).remove(0);
    let t2 = truth.clone();
    let emu = pty::streaming("emu-ld06", move |_| pty::ld_revolution(&t2), None);
    let mounting = Mounting {
        mirrored: true,
        angle_offset_deg: 90.0,
    };
    let mut cfg = config(Protocol::Ld06, &emu.path);
    cfg.mounting = mounting;
    let mut lidar = SerialLidar::open(&cfg).unwrap();
    assert_eq!(lidar.baud(), 230_400);
    for scan in revolutions(&mut lidar, 2) {
        assert_matches_scene(&scan, &truth, 0.5, mounting);
    }
    assert_eq!(Mounting::from_info(&lidar.info()), Some(mounting));
}

#[test]
fn rplidar_start_sequence_over_pty_tolerates_dtr_and_decodes() {
    let truth = pty::scene_revolutions(1).remove(0);
    let s = pty::samples(&truth);
    let emu = pty::rplidar("emu-rplidar", move |_| s.clone());
    let mut lidar = SerialLidar::open(&config(Protocol::Rplidar, &emu.path)).unwrap();
    // DTR (A1 motor control) is refused by a pseudo-terminal: a warning, not a failure.
    let dtr_refused = lidar
        .warnings()
        .iter()
        .any(|w| w.contains("DTR") && w.contains(&emu.path));
    assert!(dtr_refused, "{:?}", lidar.warnings());
    for scan in revolutions(&mut lidar, 2) {
        assert_matches_scene(&scan, &truth, 0.125, Mounting::default());
    }
    let info = lidar.info();
    assert!(info.model.as_deref().unwrap().starts_with("RPLIDAR"));
    // The emulated A2's GET_INFO answer: model 0x28, firmware 1.29, hardware 7.
    assert_identity(&info, 0x28, "1.29", 7);
    assert_eq!(info.extra["serial_number"].as_str().map(str::len), Some(32));
}

/// The device identity a lidar's session metadata records.
fn assert_identity(info: &railcal::model::LidarInfo, model_code: u8, firmware: &str, hardware: u8) {
    let got = |key: &str| info.extra.get(key).cloned();
    assert_eq!(got("model_code"), Some(model_code.into()), "{info:?}");
    assert_eq!(got("firmware"), Some(firmware.into()), "{info:?}");
    assert_eq!(got("hardware"), Some(hardware.into()), "{info:?}");
}

#[test]
fn garbage_on_the_line_is_skipped_and_counted() {
    let truth = pty::scene_revolutions(1).remove(0);
    let t2 = truth.clone();
    let mut rng = ChaCha20Rng::seed_from_u64(3);
    let emu = pty::streaming(
        "emu-garbage",
        move |_| {
            // Garbage (no header byte, so it cannot hide a frame) between revolutions.
            let mut bytes: Vec<u8> = (0..200).map(|_| rng.random_range(0..0xA0u8)).collect();
            bytes.extend(pty::delta_revolution(&t2));
            bytes
        },
        None,
    );
    let mut lidar = SerialLidar::open(&config(Protocol::Delta, &emu.path)).unwrap();
    for scan in revolutions(&mut lidar, 3) {
        assert_matches_scene(&scan, &truth, 0.125, Mounting::default());
    }
    let s = lidar.stats();
    assert!(s.decoder.bytes_skipped >= 600, "{s:?}");
}

#[test]
fn unplugging_mid_stream_is_a_disconnect_naming_the_port() {
    let truth = pty::scene_revolutions(1).remove(0);
    let mut emu = pty::streaming(
        "emu-unplug",
        move |_| pty::delta_revolution(&truth),
        Some(6),
    );
    let path = emu.path.clone();
    let mut lidar = SerialLidar::open(&config(Protocol::Delta, &path)).unwrap();
    let t = Instant::now();
    let mut got = 0;
    let err = loop {
        assert!(t.elapsed() < PATIENCE, "no disconnect reported");
        match lidar.read_revolution(Duration::from_millis(100)) {
            Ok(Some(_)) => got += 1,
            Ok(None) => {}
            Err(e) => break e,
        }
    };
    assert!(emu.wait_finished(PATIENCE));
    assert!(got <= 5, "{got} revolutions from 6 sent (first partial)");
    assert!(
        matches!(&err, PortError::Disconnected { port, .. } if *port == path),
        "{err:?}"
    );
    assert!(err.to_string().contains(&path));
}

#[test]
fn another_protocol_is_no_valid_frames_at_both_bauds() {
    let truth = pty::scene_revolutions(1).remove(0);
    // An LDROBOT lidar where a Delta-2 was expected (as a wrong baud looks: bytes, no frames).
    let emu = pty::streaming("emu-wrong", move |_| pty::ld_revolution(&truth), None);
    let mut cfg = config(Protocol::Delta, &emu.path);
    cfg.detect_window = Duration::from_millis(400);
    let err = SerialLidar::open(&cfg).unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains(&format!(
            "no valid Delta-2 frames at 230400/115200 baud on {}",
            emu.path
        )),
        "{text}"
    );
}

#[test]
fn random_bytes_are_no_valid_frames() {
    let mut rng = ChaCha20Rng::seed_from_u64(9);
    let emu = pty::streaming(
        "emu-noise",
        move |_| (0..2000).map(|_| rng.random::<u8>()).collect(),
        None,
    );
    let mut cfg = config(Protocol::Ld06, &emu.path);
    cfg.detect_window = Duration::from_millis(400);
    let err = SerialLidar::open(&cfg).unwrap_err();
    assert!(
        matches!(err, PortError::NoValidFrames { bytes, .. } if bytes > 0),
        "{err:?}"
    );
    // LDROBOT tries 230400 (LD06/LD19) and 921600 (STL-27L).
    assert!(
        err.to_string().contains(&format!(
            "no valid LDROBOT frames at 230400/921600 baud on {}",
            emu.path
        )),
        "{err}"
    );
}

#[test]
fn a_port_held_by_another_program_is_busy() {
    let truth = pty::scene_revolutions(1).remove(0);
    let emu = pty::streaming("emu-busy", move |_| pty::delta_revolution(&truth), None);
    let first = SerialLidar::open(&config(Protocol::Delta, &emu.path)).unwrap();
    let err = SerialLidar::open(&config(Protocol::Delta, &emu.path)).unwrap_err();
    assert_eq!(
        err,
        PortError::Busy {
            port: emu.path.clone()
        }
    );
    drop(first);
    // Free again once the first user closed it.
    SerialLidar::open(&config(Protocol::Delta, &emu.path)).unwrap();
}

#[test]
fn a_silent_port_is_no_data_naming_the_port() {
    let emu = pty::Pty::spawn("emu-silent", |_master, stop| {
        while !stop.load(std::sync::atomic::Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(5));
        }
    });
    let mut cfg = config(Protocol::Delta, &emu.path);
    cfg.detect_window = Duration::from_millis(200);
    let t = Instant::now();
    let err = SerialLidar::open(&cfg).unwrap_err();
    assert!(t.elapsed() < Duration::from_secs(3));
    assert!(matches!(err, PortError::NoData { .. }), "{err:?}");
    assert!(err.to_string().contains(&emu.path), "{err}");
}

use crate::common::cli::railcal;

#[test]
fn scan_command_on_a_pty_writes_a_one_stop_session() {
    let truth = pty::scene_revolutions(1).remove(0);
    let t2 = truth.clone();
    let emu = pty::streaming("emu-scan", move |_| pty::delta_revolution(&t2), None);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.json");
    let lidar = format!("delta:{}", emu.path);
    let (code, stdout, stderr) = railcal(&[
        "scan",
        "--lidar",
        &lidar,
        "--revolutions",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--sphere-radius-mm",
        "114",
        "--mirror",
        "--angle-offset-deg",
        "-10",
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("3 revolutions"), "{stdout}");
    assert!(stdout.contains("230400 baud"), "{stdout}");
    let loaded = railcal::files::read_session(&out).unwrap();
    let s = &loaded.session;
    assert_eq!(s.stops.len(), 1);
    assert_eq!(s.stops[0].scans.len(), 3);
    assert_eq!(s.sphere_radius_mm, Some(114.0));
    let lidar_info = s.lidar.as_ref().unwrap();
    assert_eq!(lidar_info.model.as_deref(), Some("Delta-2"));
    let mounting = Mounting::from_info(lidar_info).unwrap();
    assert_eq!(
        mounting,
        Mounting {
            mirrored: true,
            angle_offset_deg: -10.0
        }
    );
    for scan in &s.stops[0].scans {
        // One stop: the file keeps no per-return times.
        assert!(scan.t_s.is_none());
        assert_ranges_match_scene(scan, &truth, 0.125, mounting);
    }
}

#[test]
fn ydlidar_x4_over_pty_needs_the_scan_command_and_decodes() {
    let truth = pty::scene_revolutions(1).remove(0);
    let s = pty::samples(&truth);
    let emu = pty::ydlidar("emu-x4", YdModel::X4, move |_| s.clone());
    let mut lidar = SerialLidar::open(&config(Protocol::Ydlidar, &emu.path)).unwrap();
    // The first rate tried (a pseudo-terminal takes any).
    assert_eq!(lidar.baud(), 128_000);
    for scan in revolutions(&mut lidar, 2) {
        // Triangulation angles: the emulator's raw angles are evenly spaced per packet
        // while the correction varies with range, so where the range changes fast a
        // decoded angle lands next to its beam; most returns match their beam exactly.
        // (The correction itself is checked exactly in lidar_ydlidar.)
        assert_eq!(scan.range_mm.len(), BEAMS);
        let close = scan
            .angle_deg
            .iter()
            .zip(&scan.range_mm)
            .filter(|(a, r)| (pty::truth_range(&truth, **a) - **r).abs() <= 0.125)
            .count();
        assert!(close > BEAMS * 7 / 10, "{close} of {BEAMS}");
    }
    assert_eq!(lidar.info().model.as_deref(), Some("YDLIDAR X2/X4"));
    assert!(lidar.stats().decoder.checksum_failures == 0);
    // It answered A5 90 while idle (the emulator: model 6, firmware 1.2, hardware 1,
    // serial bytes 0x20).
    let info = lidar.info();
    assert_identity(&info, 6, "1.2", 1);
    assert_eq!(info.extra["serial_number"], "20".repeat(16).as_str());
}

#[test]
fn ydlidar_tmini_and_x2_over_pty_decode_the_scene() {
    let truth = pty::scene_revolutions(1).remove(0);
    let s = pty::samples(&truth);
    let emu = pty::ydlidar("emu-tmini", YdModel::TMini, move |_| s.clone());
    let mut lidar = SerialLidar::open(&config(Protocol::Ydlidar, &emu.path)).unwrap();
    for scan in revolutions(&mut lidar, 2) {
        // 1 mm ranges, exact angles (no correction on the T-mini).
        assert_matches_scene(&scan, &truth, 0.5, Mounting::default());
    }
    assert_eq!(lidar.info().model.as_deref(), Some("YDLIDAR T-mini"));
    assert_identity(&lidar.info(), 151, "1.2", 1);
    drop(lidar);
    let s = pty::samples(&truth);
    let emu = pty::ydlidar("emu-x2", YdModel::X2, move |_| s.clone());
    let mut lidar = SerialLidar::open(&config(Protocol::Ydlidar, &emu.path)).unwrap();
    assert_eq!(revolutions(&mut lidar, 2).len(), 2);
}

#[test]
fn rplidar_best_mode_over_pty_streams_ultra_capsules() {
    let truth = pty::scene_revolutions(1).remove(0);
    let s = pty::samples(&truth);
    let emu = RplidarEmulator::new().with_scan_modes(
        vec![
            EmulatedScanMode::new("Standard", AnswerType::Measurement, 500),
            EmulatedScanMode::new("Express", AnswerType::Capsuled, 250),
            EmulatedScanMode::new("Boost", AnswerType::UltraCapsuled, 125),
        ],
        2,
    );
    let emu = pty::rplidar_with("emu-rp-boost", emu, move |_| s.clone());
    let mut lidar = SerialLidar::open(&config(Protocol::Rplidar, &emu.path)).unwrap();
    for scan in revolutions(&mut lidar, 2) {
        let close = scan
            .angle_deg
            .iter()
            .zip(&scan.range_mm)
            .filter(|(a, r)| (pty::truth_range(&truth, **a) - **r).abs() <= 16.0)
            .count();
        assert!(close > BEAMS * 8 / 10, "{close} of {}", scan.range_mm.len());
    }
    assert_eq!(
        lidar.info().extra.get("scan_mode").and_then(|v| v.as_str()),
        Some("Boost")
    );
}

#[test]
fn scan_binary_on_a_pty_ydlidar_and_rplidar_mode_override() {
    let truth = pty::scene_revolutions(1).remove(0);
    let s = pty::samples(&truth);
    let emu = pty::ydlidar("emu-scan-yd", YdModel::X4, move |_| s.clone());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("yd.json");
    let (code, _, err) = railcal(&[
        "scan",
        "--lidar",
        &format!("ydlidar:{}", emu.path),
        "--revolutions",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let loaded = railcal::files::read_session(&out).unwrap();
    assert_eq!(loaded.session.stops[0].scans.len(), 2);
    // --mode picks an RPLIDAR mode by name; an unknown one lists the offered modes.
    let s = pty::samples(&truth);
    let emu = pty::rplidar("emu-scan-rp-mode", move |_| s.clone());
    let out = dir.path().join("rp.json");
    let lidar = format!("rplidar:{}", emu.path);
    let args = ["scan", "--lidar", &lidar, "--revolutions", "1"];
    let (code, _, err) = railcal(
        &[
            &args[..],
            &["--mode", "express", "--out", out.to_str().unwrap()],
        ]
        .concat(),
    );
    assert_eq!(code, 0, "{err}");
    let loaded = railcal::files::read_session(&out).unwrap();
    let mode = loaded.session.lidar.unwrap().extra["scan_mode"].clone();
    assert_eq!(mode, "Express");
    let (code, _, err) = railcal(
        &[
            &args[..],
            &["--mode", "turbo", "--out", out.to_str().unwrap()],
        ]
        .concat(),
    );
    assert_eq!(code, 2);
    assert!(
        err.contains("turbo") && err.contains("1 Express (0x82)"),
        "{err}"
    );
    // --mode is an RPLIDAR setting.
    let (code, _, err) = railcal(&[
        "scan",
        "--lidar",
        "ydlidar:/dev/null",
        "--mode",
        "boost",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("RPLIDAR setting"), "{err}");
}

#[test]
fn scan_keeps_all_zero_revolutions_and_warns() {
    // A covered lidar: every range 0.
    let truth = pty::scene_revolutions(1).remove(0);
    let covered: Vec<_> = pty::samples(&truth)
        .into_iter()
        .map(|mut s| {
            s.range_mm = 0.0;
            s
        })
        .collect();
    let emu = pty::rplidar("emu-scan-covered", move |_| covered.clone());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("covered.json");
    let (code, _, err) = railcal(&[
        "scan",
        "--lidar",
        &format!("rplidar:{}", emu.path),
        "--revolutions",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("warning: 2 of 2 revolutions have no return"),
        "{err}"
    );
    let loaded = railcal::files::read_session(&out).unwrap();
    assert_eq!(loaded.session.stops[0].scans.len(), 2);
    assert_eq!(loaded.session.stops[0].valid_count(), 0);
    assert!(!loaded.warnings.is_empty());
}

#[test]
fn scan_binary_on_a_pty_rplidar() {
    let truth = pty::scene_revolutions(1).remove(0);
    let s = pty::samples(&truth);
    let emu = pty::rplidar("emu-scan-rp", move |_| s.clone());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rp.json");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_railcal"))
        .args(["scan", "--lidar", &format!("rplidar:{}", emu.path)])
        .args(["--revolutions", "2", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{stderr}");
    let loaded = railcal::files::read_session(&out).unwrap();
    assert_eq!(loaded.session.stops[0].scans.len(), 2);
    assert!(
        loaded
            .session
            .lidar
            .unwrap()
            .model
            .unwrap()
            .starts_with("RPLIDAR")
    );
}

#[test]
fn scan_command_errors_name_the_port_and_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.json");
    let out = out.to_str().unwrap();
    // Missing port.
    let (code, _, err) = railcal(&[
        "scan",
        "--lidar",
        "ld06:/dev/railcal-missing",
        "--revolutions",
        "1",
        "--out",
        out,
    ]);
    assert_eq!(code, 2);
    assert!(
        err.contains("no such serial port: /dev/railcal-missing"),
        "{err}"
    );
    // Wrong baud / protocol: random bytes.
    let mut rng = ChaCha20Rng::seed_from_u64(5);
    let emu = pty::streaming(
        "emu-scan-noise",
        move |_| (0..1000).map(|_| rng.random::<u8>()).collect(),
        None,
    );
    let lidar = format!("delta:{}", emu.path);
    let t = Instant::now();
    let (code, _, err) = railcal(&[
        "scan",
        "--lidar",
        &lidar,
        "--revolutions",
        "1",
        "--out",
        out,
        "--timeout-s",
        "1",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(t.elapsed() < Duration::from_secs(5));
    assert!(
        err.contains(&format!(
            "no valid Delta-2 frames at 230400/115200 baud on {}",
            emu.path
        )),
        "{err}"
    );
    assert!(!std::path::Path::new(out).exists());
}

#[test]
fn lidar_handle_over_a_pty_reports_revolutions_health_then_disconnected() {
    use railcal::device::source::{LidarEvent, LidarHandle, no_waker};
    let truth = pty::scene_revolutions(1).remove(0);
    let t2 = truth.clone();
    let mut emu = pty::streaming("emu-handle", move |_| pty::ld_revolution(&t2), Some(12));
    let path = emu.path.clone();
    let lidar = SerialLidar::open(&config(Protocol::Ld06, &path)).unwrap();
    let handle = LidarHandle::spawn(lidar, no_waker()).unwrap();
    let t = Instant::now();
    let mut revs = Vec::new();
    let reason = loop {
        assert!(t.elapsed() < PATIENCE, "no disconnect event");
        match handle.recv_timeout(Duration::from_millis(200)) {
            Ok(LidarEvent::Revolution(r)) => revs.push(r),
            Ok(LidarEvent::Health(_)) => {}
            Ok(LidarEvent::Disconnected(why)) => break why,
            Err(_) => {}
        }
    };
    assert!(emu.wait_finished(PATIENCE));
    assert!(
        !revs.is_empty() && revs.len() <= 11,
        "{} revolutions",
        revs.len()
    );
    for (i, r) in revs.iter().enumerate() {
        assert_eq!(r.seq, i as u64);
        assert_matches_scene(&r.scan, &truth, 0.5, Mounting::default());
    }
    assert!(reason.contains(&path), "{reason}");
    assert!(reason.contains("disconnected"), "{reason}");
    let h = handle.health();
    assert_eq!(h.counters.revolutions, revs.len() as u64);
    assert!(h.counters.frames_ok > 0);
    drop(handle);
}

#[test]
fn scan_command_unplugged_mid_stream_names_the_port_and_exits_2() {
    let truth = pty::scene_revolutions(1).remove(0);
    let mut emu = pty::streaming(
        "emu-scan-unplug",
        move |_| pty::ld_revolution(&truth),
        Some(4),
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("u.json");
    let lidar = format!("ld06:{}", emu.path);
    let (code, _, err) = railcal(&[
        "scan",
        "--lidar",
        &lidar,
        "--revolutions",
        "50",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(emu.wait_finished(PATIENCE));
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(&format!("serial port {} disconnected", emu.path)),
        "{err}"
    );
    assert!(err.contains("of 50 revolutions"), "{err}");
    assert!(!out.exists(), "no partial session is written");
}
