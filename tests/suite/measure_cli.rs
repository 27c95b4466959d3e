//! `railcal measure` end to end: the box validation sample of `assets/` (the shared
//! sample, with its truth), the JSON contract, the naive direction, and bad input.
#![allow(clippy::unwrap_used)] // test helpers may panic on bad fixtures

use crate::common::cli as common_cli;
use common_cli::*;

use railcal::files;
use railcal::sim;

fn vec3(v: &serde_json::Value) -> [f64; 3] {
    let a = v.as_array().unwrap();
    [
        a[0].as_f64().unwrap(),
        a[1].as_f64().unwrap(),
        a[2].as_f64().unwrap(),
    ]
}

fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    dot.clamp(-1.0, 1.0).acos().to_degrees()
}

/// The sample's visible true planes: (name, normal, offset).
fn true_planes() -> Vec<(String, [f64; 3], f64)> {
    let text = std::fs::read_to_string(asset("box_validation.truth.json")).unwrap();
    let t: serde_json::Value = serde_json::from_str(&text).unwrap();
    t["planes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["visible"].as_bool().unwrap())
        .map(|p| {
            (
                p["name"].as_str().unwrap().to_owned(),
                vec3(&p["normal"]),
                p["offset_mm"].as_f64().unwrap(),
            )
        })
        .collect()
}

fn measure_json(extra: &[&str]) -> serde_json::Value {
    let session = asset("box_validation.session.json");
    let calib = asset("box_validation.calib.json");
    let mut args = vec![
        "measure",
        session.to_str().unwrap(),
        "--calib",
        calib.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    let (code, out, err) = railcal(&args);
    assert_eq!(code, 0, "{err}");
    // Exactly one JSON document: from_str rejects trailing content.
    serde_json::from_str(&out).unwrap()
}

#[test]
fn the_box_sample_measures_220_mm_and_right_angles() {
    let doc = measure_json(&["--planes", "5"]);
    let planes = doc["planes"].as_array().unwrap();
    let truth = true_planes();
    // The table, the top and the two scanned faces: four visible planes, no fifth.
    assert_eq!(truth.len(), 4);
    assert_eq!(planes.len(), 4, "{doc}");
    let mut names = Vec::new();
    for p in planes {
        let keys: Vec<&str> = p.as_object().unwrap().keys().map(String::as_str).collect();
        for k in ["normal", "offset_mm", "inliers", "rms_mm"] {
            assert!(keys.contains(&k), "{keys:?}");
        }
        let n = vec3(&p["normal"]);
        let norm: f64 = n.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-12);
        let d = p["offset_mm"].as_f64().unwrap();
        let (name, _, _) = truth
            .iter()
            .find(|(_, tn, td)| angle_deg(n, *tn) < 0.2 && (d - td).abs() < 0.5)
            .unwrap_or_else(|| panic!("plane {p} matches no true plane"));
        names.push(name.clone());
        assert!(p["inliers"].as_u64().unwrap() > 3000);
        assert!(p["rms_mm"].as_f64().unwrap() < 1.0);
    }
    names.sort();
    assert_eq!(names, ["side_long_near", "side_short_near", "table", "top"]);
    let pairs = doc["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 6);
    let mut heights = 0;
    for q in pairs {
        let angle = q["angle_deg"].as_f64().unwrap();
        assert!((0.0..=180.0).contains(&angle));
        match q["distance_mm"].as_f64() {
            Some(d) => {
                // The table and the top (normals both up).
                assert!(angle < 0.1, "{q}");
                assert!((d - 220.0).abs() < 0.1, "height {d}");
                let sigma = q["distance_sigma_mm"].as_f64().unwrap();
                assert!((d - 220.0).abs() < 3.0 * sigma, "{d} ± {sigma}");
                heights += 1;
            }
            None => {
                assert!(q["distance_mm"].is_null());
                assert!((angle - 90.0).abs() < 0.1, "{q}");
            }
        }
    }
    assert_eq!(heights, 1);
}

#[test]
fn the_human_report_has_both_tables() {
    let session = asset("box_validation.session.json");
    let calib = asset("box_validation.calib.json");
    let (code, out, err) = railcal(&[
        "measure",
        session.to_str().unwrap(),
        "--calib",
        calib.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("offset_mm  inliers  rms_mm"), "{out}");
    assert!(out.contains("angle between normals"), "{out}");
    assert!(out.contains("(fit "), "{out}");
    assert!(out.contains("500 stops, 69424 valid returns"), "{out}");
}

#[test]
fn without_calibration_the_box_is_distorted() {
    let session = asset("box_validation.session.json");
    let (code, out, err) = railcal(&["measure", session.to_str().unwrap(), "--naive", "--json"]);
    assert_eq!(code, 0, "{err}");
    let doc: serde_json::Value = serde_json::from_str(&out).unwrap();
    let worst = doc["pairs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|q| q["distance_mm"].is_null())
        .map(|q| (q["angle_deg"].as_f64().unwrap() - 90.0).abs())
        .fold(0.0, f64::max);
    assert!(worst > 2.0, "naive angles off by only {worst}°");
}

#[test]
fn bad_input_exits_2_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let session = asset("box_validation.session.json");
    let s = session.to_str().unwrap();
    let missing = dir.path().join("missing.json");
    let (code, _, err) = railcal(&["measure", missing.to_str().unwrap(), "--naive"]);
    assert_eq!(code, 2);
    assert!(err.contains("missing.json"), "{err}");
    let bad_calib = dir.path().join("bad.calib.json");
    std::fs::write(
        &bad_calib,
        r#"{"format": "railcal-calibration", "version": 1, "direction": [0, 0, "x"]}"#,
    )
    .unwrap();
    let (code, _, err) = railcal(&["measure", s, "--calib", bad_calib.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(
        err.contains("bad.calib.json") && err.contains("direction"),
        "{err}"
    );
    let (code, _, err) = railcal(&["measure", s]);
    assert_eq!(code, 2, "no direction at all: {err}");
    let (code, _, _) = railcal(&["measure", s, "--naive", "--planes", "0"]);
    assert_eq!(code, 2);
    let (code, _, err) = railcal(&["measure", s, "--direction", "1,2"]);
    assert_eq!(code, 2, "{err}");
    let (code, _, _) = railcal(&["measure", s, "--direction", "0,0,0"]);
    assert_eq!(code, 2);
    let (code, _, _) = railcal(&["measure", s, "--naive", "--noise-mm", "-1"]);
    assert_eq!(code, 2);
}

#[test]
fn a_session_without_planes_exits_1() {
    // A ball alone: no plane to measure.
    let mut cfg = sim::scenario("paper-like").unwrap();
    cfg.scene.planes.clear();
    let (session, _) = sim::simulate(&cfg, 3);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ball.session.json");
    files::write_session(&path, &session).unwrap();
    let (code, out, err) = railcal(&["measure", path.to_str().unwrap(), "--naive", "--json"]);
    assert_eq!(code, 1, "{out}");
    assert!(out.is_empty());
    assert!(
        err.contains("no plane found") && err.contains("ball.session.json"),
        "{err}"
    );
}
