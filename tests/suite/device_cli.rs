//! `railcal capture` on the simulated rig, and its usage errors.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

use crate::common::cli::railcal as run;

#[test]
fn capture_sim_then_solve() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c.json");
    let out_s = out.to_str().unwrap();
    let (code, stdout, stderr) = run(&[
        "capture",
        "--plan",
        "0:160:20",
        "--revolutions",
        "2",
        "--out",
        out_s,
        "--sim-speed",
        "50",
        "--solve",
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stderr.contains("stop 9 of 9"), "{stderr}");
    assert!(stderr.contains("ETA"), "{stderr}");
    assert!(stderr.contains("captured 9 stops"), "{stderr}");
    assert!(stdout.contains("direction v"), "{stdout}");
    assert!(stdout.contains("9 stops"), "{stdout}");
    let s = railcal::files::read_session(&out).unwrap().session;
    assert_eq!(s.stops.len(), 9);
    assert!(s.stops.iter().all(|st| st.scans.len() == 2));
    assert_eq!(s.sphere_radius_mm, Some(114.0));
    assert_eq!(
        s.rail.as_ref().and_then(|r| r.model.as_deref()),
        Some("railcal-sim")
    );
    // Running it again continues (here: finds everything done) and leaves the file alone.
    let before = std::fs::read(&out).unwrap();
    let (code, _, stderr) = run(&[
        "capture",
        "--plan",
        "0:160:20",
        "--out",
        out_s,
        "--sim-speed",
        "50",
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stderr.contains("9 of 9 stops already captured"), "{stderr}");
    assert_eq!(std::fs::read(&out).unwrap(), before);
}

#[test]
fn capture_usage_errors_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("e.json");
    let out_s = out.to_str().unwrap();
    for (args, want) in [
        (
            vec!["--lidar", "delta:/dev/ttyUSB0", "--plan", "0:10:5"],
            "moves only the simulated lidar",
        ),
        (
            vec!["--rail", "grbl:/dev/ttyACM0@115200", "--plan", "0:10:5"],
            "needs --rail sim",
        ),
        (
            vec!["--rail", "manual", "--plan", "0:10:5"],
            "needs --rail sim",
        ),
        (
            vec!["--lidar", "foo:/dev/x", "--plan", "0:10:5"],
            "unknown lidar protocol",
        ),
        (
            vec!["--rail", "grbl:/dev/x@fast", "--plan", "0:10:5"],
            "baud",
        ),
        (vec!["--plan", "0:10:0"], "step must be > 0"),
        (vec!["--plan", "0:10"], "START:END:STEP"),
        (vec!["--plan", "0:1000:100"], "outside the rail's travel"),
        (
            vec!["--plan", "0:10:5", "--revolutions", "0"],
            "--revolutions",
        ),
        (vec!["--stops", "0,x"], "invalid"),
        (vec!["--stops", "0,500"], "outside the rail's travel"),
        (
            vec!["--stops", "0,5", "--plan", "0:10:5"],
            "cannot be used with",
        ),
        (vec![], "--plan"),
    ] {
        let mut full = vec!["capture", "--out", out_s];
        full.extend(args.iter().copied());
        let (code, _, stderr) = run(&full);
        assert_eq!(code, 2, "{args:?}: {stderr}");
        assert!(stderr.contains(want), "{args:?}: {stderr}");
    }
    assert!(!out.exists());
}

#[test]
fn capture_an_explicit_list_of_stops() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("l.json");
    let out_s = out.to_str().unwrap();
    let (code, _, stderr) = run(&[
        "capture",
        "--stops",
        "30,-0,10.5",
        "--out",
        out_s,
        "--sim-speed",
        "50",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let s = railcal::files::read_session(&out).unwrap().session;
    let rails: Vec<f64> = s.stops.iter().map(|s| s.rail_mm).collect();
    assert_eq!(rails, vec![30.0, 0.0, 10.5]);
}

#[test]
fn capture_recovers_a_configured_true_direction() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("v.json");
    let out_s = out.to_str().unwrap();
    let v = [0.08_f64, -0.06, 1.0];
    let (code, _, stderr) = run(&[
        "capture",
        "--plan",
        "0:170:10",
        "--out",
        out_s,
        "--sim-speed",
        "50",
        "--sim-direction",
        "0.08,-0.06,1",
        "--sim-seed",
        "21",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let (code, json, stderr) = run(&["solve", out_s, "--json"]);
    assert_eq!(code, 0, "{stderr}");
    let cal = railcal::files::parse_calibration(json.as_bytes(), "solve").unwrap();
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let dot: f64 = cal.direction.iter().zip(v).map(|(a, b)| a * b / n).sum();
    let err_deg = dot.clamp(-1.0, 1.0).acos().to_degrees();
    let sigma = cal.direction_uncertainty_deg;
    assert!(
        err_deg < 3.0 * sigma,
        "error {err_deg}° < 3σ = {}°?",
        3.0 * sigma
    );
    // The default direction is measurably different: this is not the default rig.
    let default = railcal::device::sim_rig::SimRigConfig::default()
        .true_direction()
        .unwrap();
    let dot: f64 = cal.direction.iter().zip(default).map(|(a, b)| a * b).sum();
    assert!(dot.clamp(-1.0, 1.0).acos().to_degrees() > 10.0 * sigma);
}
