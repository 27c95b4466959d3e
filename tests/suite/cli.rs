//! The headless subcommands, end to end: exit codes, what they print and write.
#![allow(clippy::unwrap_used)] // test helpers may panic on bad fixtures

use crate::common::cli as common_cli;
use common_cli::*;

use std::process::Command;

use railcal::files;

fn truth_direction(name: &str) -> [f64; 3] {
    let text = std::fs::read_to_string(data(name)).unwrap();
    let t: serde_json::Value = serde_json::from_str(&text).unwrap();
    let d = t["direction"].as_array().unwrap();
    [
        d[0].as_f64().unwrap(),
        d[1].as_f64().unwrap(),
        d[2].as_f64().unwrap(),
    ]
}

fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    let na: f64 = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    (dot / (na * nb)).clamp(-1.0, 1.0).acos().to_degrees()
}

#[test]
fn solve_samples_lands_within_three_sigma_of_the_truth() {
    for (session, truth) in [
        ("paper_like.session.json", "paper_like.truth.json"),
        ("cluttered.session.json", "cluttered.truth.json"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("calib.json");
        let path = data(session);
        let (code, stdout, stderr) = railcal(&[
            "solve",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{session}: {stderr}");
        assert!(stdout.contains("direction v"), "{stdout}");
        assert!(stdout.contains("E (eq. 11)"), "{stdout}");
        let calib = files::read_calibration(&out).unwrap();
        let error = angle_deg(calib.direction, truth_direction(truth));
        let sigma = calib.direction_uncertainty_deg;
        assert!(sigma > 0.0 && sigma < 1.0, "{session}: sigma {sigma}");
        assert!(
            error < 3.0 * sigma,
            "{session}: error {error}° > 3 × {sigma}°"
        );
        assert_eq!(calib.stops_used, 35, "{session}");
    }
}

#[test]
fn solve_json_prints_exactly_the_calibration_document() {
    let path = data("paper_like.session.json");
    let (code, stdout, stderr) = railcal(&["solve", path.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0, "{stderr}");
    let calib = files::parse_calibration(stdout.as_bytes(), "stdout").unwrap();
    assert_eq!(calib.method, railcal::model::Method::Joint);
    assert!(!calib.iterations.is_empty());
    assert_eq!(calib.iterations[0].m, 0);
}

#[test]
fn bad_input_exits_2_naming_the_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.session.json");
    std::fs::write(
        &bad,
        r#"{"format":"railcal-session","version":1,"sphere_radius_mm":114,
            "stops":[{"rail_mm":0,"scans":[{"angle_deg":[0,1],"range_mm":[500,"x"]}]}]}"#,
    )
    .unwrap();
    let (code, _, stderr) = railcal(&["solve", bad.to_str().unwrap()]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("bad.session.json"), "{stderr}");
    assert!(stderr.contains("stops[0].scans[0].range_mm[1]"), "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "one line: {stderr}");

    let missing = dir.path().join("nowhere.json");
    let (code, _, stderr) = railcal(&["solve", missing.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(stderr.contains("nowhere.json"), "{stderr}");

    let (code, _, stderr) = railcal(&["solve"]);
    assert_eq!(code, 2, "usage error: {stderr}");
    let (code, _, stderr) = railcal(&["simulate", "--scenario", "nope", "--out", "x.json"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("unknown scenario"), "{stderr}");
}

#[test]
fn a_session_without_a_sphere_fails_the_solve_with_exit_1() {
    // Valid file, but the only thing in view is a flat wall.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("wall.session.json");
    let stops: Vec<String> = (0..5)
        .map(|k| {
            let angles: Vec<String> = (0..200)
                .map(|i| format!("{}", 45.0 + 0.45 * i as f64))
                .collect();
            let ranges: Vec<String> = (0..200)
                .map(|i| {
                    let t = (45.0 + 0.45 * i as f64).to_radians();
                    format!("{:.2}", 900.0 / t.sin())
                })
                .collect();
            format!(
                r#"{{"rail_mm":{},"scans":[{{"angle_deg":[{}],"range_mm":[{}]}}]}}"#,
                5 * k,
                angles.join(","),
                ranges.join(",")
            )
        })
        .collect();
    let text = format!(
        r#"{{"format":"railcal-session","version":1,"sphere_radius_mm":114,"stops":[{}]}}"#,
        stops.join(",")
    );
    std::fs::write(&path, text).unwrap();
    let (code, _, stderr) = railcal(&["solve", path.to_str().unwrap()]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("finding the sphere"), "{stderr}");
}

#[test]
fn simulate_then_solve_recovers_the_simulated_direction() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("s.json");
    let truth = dir.path().join("t.json");
    let (code, _, stderr) = railcal(&[
        "simulate",
        "--scenario",
        "tilted",
        "--seed",
        "5",
        "--out",
        session.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let calib_path = dir.path().join("c.json");
    let (code, _, stderr) = railcal(&[
        "solve",
        session.to_str().unwrap(),
        "--out",
        calib_path.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&truth).unwrap()).unwrap();
    let d = t["direction"].as_array().unwrap();
    let true_v = [
        d[0].as_f64().unwrap(),
        d[1].as_f64().unwrap(),
        d[2].as_f64().unwrap(),
    ];
    let calib = files::read_calibration(&calib_path).unwrap();
    let error = angle_deg(calib.direction, true_v);
    assert!(
        error < 3.0 * calib.direction_uncertainty_deg,
        "{error}° vs σ {}",
        calib.direction_uncertainty_deg
    );
    assert!(
        calib.angle_from_scan_normal_deg > 15.0,
        "a tilted rig: {}",
        calib.angle_from_scan_normal_deg
    );
}

#[test]
fn assemble_writes_every_valid_return_as_ply() {
    let dir = tempfile::tempdir().unwrap();
    let calib = dir.path().join("c.json");
    let session = data("paper_like.session.json");
    let (code, _, stderr) = railcal(&[
        "solve",
        session.to_str().unwrap(),
        "--out",
        calib.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let loaded = files::read_session(&session).unwrap();
    let valid: usize = loaded.session.stops.iter().map(|s| s.valid_count()).sum();
    for binary in [false, true] {
        let ply = dir.path().join(if binary { "b.ply" } else { "a.ply" });
        let mut args = vec![
            "assemble",
            session.to_str().unwrap(),
            "--calib",
            calib.to_str().unwrap(),
            "--out",
            ply.to_str().unwrap(),
        ];
        if binary {
            args.push("--binary");
        }
        let (code, stdout, stderr) = railcal(&args);
        assert_eq!(code, 0, "{stderr}");
        assert!(
            stdout.contains(&format!("wrote {valid} points")),
            "{stdout}"
        );
        let points = files::ply::read_ply(&std::fs::read(&ply).unwrap(), "cloud").unwrap();
        assert_eq!(points.len(), valid);
        assert_eq!(points.last().unwrap().stop, 34);
    }
}

#[test]
fn inspect_reports_stops_and_the_sphere_found() {
    let path = data("cluttered.session.json");
    let (code, stdout, stderr) = railcal(&["inspect", path.to_str().unwrap()]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("stops          35"), "{stdout}");
    assert!(
        stdout.contains("sphere found   in 35 of 35 stops"),
        "{stdout}"
    );
}

#[test]
fn inspect_shows_when_and_with_which_devices_a_session_was_captured() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("identified.session.json");
    let mut doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(data("paper_like.session.json")).unwrap()).unwrap();
    doc["captured_utc"] = "2026-12-18T16:20:05Z".into();
    doc["lidar"]["firmware"] = "1.29".into();
    doc["lidar"]["serial_number"] = "9ABC".into();
    doc["lidar"]["port_by_id"] = "/dev/serial/by-id/usb-lidar".into();
    doc["rail"]["firmware"] = "Grbl 1.1h".into();
    std::fs::write(&path, doc.to_string()).unwrap();
    let (code, stdout, stderr) = railcal(&["inspect", path.to_str().unwrap()]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains("captured       2026-12-18T16:20:05Z\n"),
        "{stdout}"
    );
    let lidar = stdout.lines().find(|l| l.starts_with("lidar ")).unwrap();
    assert!(
        lidar.ends_with(", firmware 1.29, serial 9ABC, port /dev/serial/by-id/usb-lidar"),
        "{lidar}"
    );
    let rail = stdout.lines().find(|l| l.starts_with("rail ")).unwrap();
    assert!(rail.ends_with(", firmware Grbl 1.1h"), "{rail}");
    // Without them, nothing is said.
    let (_, plain, _) = railcal(&["inspect", data("paper_like.session.json").to_str().unwrap()]);
    assert!(
        !plain.contains("captured") && !plain.contains("firmware"),
        "{plain}"
    );
}

#[test]
fn the_binary_exits_with_the_documented_codes() {
    let exe = env!("CARGO_BIN_EXE_railcal");
    let ok = Command::new(exe)
        .args(["inspect", data("paper_like.session.json").to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(ok.status.code(), Some(0));
    let bad = Command::new(exe)
        .args(["solve", "/nonexistent/x.json"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("/nonexistent/x.json"));
    let usage = Command::new(exe).args(["frobnicate"]).output().unwrap();
    assert_eq!(usage.status.code(), Some(2));
}

#[test]
fn solve_diagnostics_prints_every_check() {
    let path = data("paper_like.session.json");
    let (code, stdout, stderr) = railcal(&["solve", path.to_str().unwrap(), "--diagnostics"]);
    assert_eq!(code, 0, "{stderr}");
    let table = &stdout[stdout.find("\ndiagnostics (").unwrap()..];
    for check in [
        "leave-one-stop-out",
        "split half (odd/even)",
        "split half (lower/upper)",
        "rail scale",
        "rail straightness",
        "range bias",
        "sphere radius",
    ] {
        let line = table
            .lines()
            .find(|l| l.trim_start().starts_with(check))
            .unwrap_or_else(|| panic!("no {check} line in {stdout}"));
        assert!(line.ends_with("ok"), "{line}");
    }
    assert!(stdout.contains("overall                    ok"), "{stdout}");
    // With --json stdout is the document alone: the two do not combine.
    let (code, _, stderr) = railcal(&["solve", path.to_str().unwrap(), "--diagnostics", "--json"]);
    assert_eq!(code, 2, "{stderr}");
    let (code, _, stderr) = railcal(&[
        "solve",
        path.to_str().unwrap(),
        "--diagnostics",
        "--method",
        "paper",
    ]);
    assert_eq!(code, 2, "{stderr}");
}

#[test]
fn solve_diagnostics_flags_a_wrong_label() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("wrong.session.json");
    let (code, _, stderr) = railcal(&[
        "simulate",
        "--scenario",
        "wrong-label",
        "--seed",
        "3",
        "--out",
        session.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let (code, stdout, stderr) = railcal(&["solve", session.to_str().unwrap(), "--diagnostics"]);
    assert_eq!(
        code, 0,
        "a failing check is a finding, not an error: {stderr}"
    );
    let table = &stdout[stdout.find("\ndiagnostics (").unwrap()..];
    let radius = table
        .lines()
        .find(|l| l.trim_start().starts_with("sphere radius "))
        .unwrap();
    assert!(radius.ends_with("fail"), "{radius}");
    assert!(
        stdout.contains("overall                    fail"),
        "{stdout}"
    );
}

#[test]
fn plan_predicts_a_sweep_and_suggests_the_quickest() {
    let base = [
        "plan",
        "--radius",
        "114",
        "--distance",
        "500",
        "--travel",
        "0:170",
        "--sweep",
    ];
    let (code, stdout, stderr) = railcal(&base);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains("proposed sweep         2 passes over 0-170 mm at 1200 mm/min"),
        "{stdout}"
    );
    let sigma_tau = |text: &str| -> f64 {
        let line = text
            .lines()
            .find(|l| l.starts_with("predicted σ(τ)"))
            .unwrap();
        line.split_whitespace().nth(2).unwrap().parse().unwrap()
    };
    let two = sigma_tau(&stdout);
    // Four passes: twice the returns, σ(τ) about 1/√2 of two passes.
    let (_, four, _) = railcal(&[&base[..], &["--passes", "4"]].concat());
    let ratio = sigma_tau(&four) / two;
    assert!(
        (ratio - 0.5f64.sqrt()).abs() < 0.1,
        "σ(τ) 4 passes / 2 passes = {ratio}"
    );
    // One pass: said to be (nearly) blind to τ.
    let (_, one, _) = railcal(&[&base[..], &["--passes", "1"]].concat());
    assert!(one.contains("one pass at one speed"), "{one}");
    // A suggestion for σ(τ) ≤ 0.5 ms, with the capture command that runs it.
    let (code, stdout, stderr) = railcal(
        &[
            &base[..],
            &["--target-deg", "0.1", "--target-offset-ms", "0.5"],
        ]
        .concat(),
    );
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("reaches the target"), "{stdout}");
    let suggested = stdout.split("suggested sweep").nth(1).unwrap();
    assert!(sigma_tau(suggested) <= 0.5, "{stdout}");
    let cmd = stdout
        .lines()
        .find(|l| l.contains("railcal capture --continuous"))
        .unwrap();
    assert!(cmd.contains("--sweep 0:170 --sweep-feed "), "{cmd}");
    // Bad input: exit code 2, naming the flag.
    let (code, _, stderr) = railcal(&[&base[..], &["--sweep-feed", "0"]].concat());
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("--sweep-feed"), "{stderr}");
}

#[test]
fn plan_predicts_a_proposed_plan_and_suggests_one() {
    let (code, stdout, stderr) = railcal(&[
        "plan",
        "--radius",
        "114",
        "--distance",
        "600",
        "--travel",
        "0:200",
        "--target",
        "0.1",
        "--stops",
        "35",
        "--revolutions",
        "1",
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains("proposed plan          35 stops"),
        "{stdout}"
    );
    assert!(stdout.contains("suggested plan"), "{stdout}");
    assert!(stdout.contains("reaches the target"), "{stdout}");
    assert!(stdout.contains("railcal capture --plan "), "{stdout}");
    // The capture line parses as a capture plan.
    let cmd = stdout
        .lines()
        .rfind(|l| l.contains("railcal capture --plan "))
        .unwrap();
    let plan = cmd
        .split("--plan ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap();
    assert_eq!(plan.split(':').count(), 3, "{plan}");
    let (code, stdout, _) = railcal(&[
        "plan",
        "--radius",
        "114",
        "--distance",
        "600",
        "--travel",
        "0:50",
        "--target",
        "0.001",
        "--max-revolutions",
        "2",
    ]);
    assert_eq!(code, 0);
    assert!(stdout.contains("target out of reach"), "{stdout}");
    // Bad input: exit code 2.
    for bad in [
        &[
            "plan",
            "--radius",
            "114",
            "--distance",
            "600",
            "--travel",
            "0:200",
        ][..],
        &[
            "plan",
            "--radius",
            "114",
            "--distance",
            "50",
            "--travel",
            "0:200",
            "--target",
            "0.1",
        ],
        &[
            "plan",
            "--radius",
            "114",
            "--distance",
            "600",
            "--travel",
            "200:0",
            "--target",
            "0.1",
        ],
    ] {
        let (code, _, stderr) = railcal(bad);
        assert_eq!(code, 2, "{bad:?}: {stderr}");
    }
}
