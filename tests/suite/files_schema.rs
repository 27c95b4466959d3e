//! The JSON Schemas of docs/schema validate every sample and every file railcal writes, and
//! reject what the contract forbids (so the schemas are not vacuous).
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::common::cli::{asset, data, railcal};

fn schema(name: &str) -> jsonschema::Validator {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("docs/schema")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap();
    let doc: Value = serde_json::from_str(&text).unwrap();
    jsonschema::draft202012::new(&doc).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn session_schema() -> jsonschema::Validator {
    schema("railcal-session.schema.json")
}

fn calibration_schema() -> jsonschema::Validator {
    schema("railcal-calibration.schema.json")
}

fn read_json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// Panics with every schema error of `path`.
fn assert_valid(validator: &jsonschema::Validator, path: &Path) {
    let doc = read_json(path);
    let errors: Vec<String> = validator
        .iter_errors(&doc)
        .map(|e| format!("{}: {e}", e.instance_path()))
        .collect();
    assert!(errors.is_empty(), "{}: {errors:?}", path.display());
}

#[test]
fn every_sample_validates() {
    let sessions: [PathBuf; 3] = [
        data("paper_like.session.json"),
        data("cluttered.session.json"),
        asset("box_validation.session.json"),
    ];
    let v = session_schema();
    for path in &sessions {
        assert_valid(&v, path);
    }
    let c = calibration_schema();
    for path in [
        data("files/calibration_example.json"),
        asset("box_validation.calib.json"),
    ] {
        assert_valid(&c, &path);
    }
}

#[test]
fn written_sessions_and_calibrations_validate() {
    let dir = tempfile::tempdir().unwrap();
    let sessions = session_schema();
    let calibrations = calibration_schema();
    let mut checked = 0;
    for scenario in ["paper-like", "faults", "minus-z", "box-validation"] {
        let session = dir.path().join(format!("{scenario}.session.json"));
        let (code, _, stderr) = railcal(&[
            "simulate",
            "--scenario",
            scenario,
            "--seed",
            "7",
            "--out",
            session.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{scenario}: {stderr}");
        assert_valid(&sessions, &session);
        if scenario == "box-validation" {
            continue; // a box, not a ball: nothing to calibrate
        }
        for method in ["joint", "paper"] {
            let calib = dir.path().join(format!("{scenario}.{method}.calib.json"));
            let (code, _, stderr) = railcal(&[
                "solve",
                session.to_str().unwrap(),
                "--method",
                method,
                "--out",
                calib.to_str().unwrap(),
            ]);
            assert_eq!(code, 0, "{scenario} {method}: {stderr}");
            assert_valid(&calibrations, &calib);
            checked += 1;
        }
    }
    assert_eq!(checked, 6);
    // A capture (the simulated rig): the capture metadata validates too.
    let captured = dir.path().join("captured.session.json");
    let (code, _, stderr) = railcal(&[
        "capture",
        "--plan",
        "0:20:10",
        "--out",
        captured.to_str().unwrap(),
        "--sim-speed",
        "50",
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(read_json(&captured)["captured_utc"].is_string());
    assert_valid(&sessions, &captured);
}

/// A session with every capture metadata field of docs/formats.md filled in.
fn session_with_identity() -> Value {
    let mut doc = read_json(&data("paper_like.session.json"));
    doc["captured_utc"] = json!("2026-12-18T16:20:05Z");
    doc["lidar"] = json!({
        "model": "RPLIDAR A2", "range_resolution_mm": 0.25, "protocol": "rplidar",
        "port": "/dev/ttyUSB0", "port_by_id": "/dev/serial/by-id/usb-Silicon_Labs_CP2102-if00-port0",
        "baud": 115_200, "model_code": 40, "firmware": "1.29", "hardware": 7,
        "serial_number": "9ABCDEF0123456789ABCDEF012345678", "scan_mode": "Sensitivity",
        "mounting": {"mirrored": false, "angle_offset_deg": 0.0}
    });
    doc["rail"] = json!({
        "model": "GRBL", "axis": "Z", "port": "/dev/ttyACM0", "port_by_id": "/dev/serial/by-id/usb-Arduino-if00",
        "baud": 115_200, "firmware": "Grbl 1.1h ['$' for help]", "feed_mm_per_min": 600.0,
        "min_mm": 0.0, "max_mm": 500.0
    });
    doc
}

#[test]
fn the_schemas_reject_what_the_contract_forbids() {
    let sessions = session_schema();
    let good = read_json(&data("paper_like.session.json"));
    assert!(sessions.is_valid(&good));
    let broken = |edit: &dyn Fn(&mut Value)| {
        let mut doc = good.clone();
        edit(&mut doc);
        doc
    };
    let bad_sessions = [
        broken(&|d| d["format"] = json!("railcal-calibration")),
        broken(&|d| d["version"] = json!(2)),
        broken(&|d| d["stops"] = json!([])),
        broken(&|d| d["sphere_radius_mm"] = json!(-1.0)),
        broken(&|d| d["rail_toward"] = json!("up")),
        broken(&|d| d["stops"][0]["scans"][0]["range_mm"] = json!("far")),
        broken(&|d| d["stops"][0]["rail_mm"] = json!(2e7)),
        broken(&|d| {
            d.as_object_mut()
                .unwrap()
                .remove("stops")
                .map(drop)
                .unwrap()
        }),
        // A continuous session needs a rail track and per-return times.
        broken(&|d| d["motion"] = json!("continuous")),
        broken(&|d| {
            d["motion"] = json!("continuous");
            d["rail_track"] = json!({"t_s": [0.0, 1.0], "rail_mm": [0.0, 1.0]});
        }),
    ];
    for (i, doc) in bad_sessions.iter().enumerate() {
        assert!(!sessions.is_valid(doc), "bad session {i} passed the schema");
    }
    // The capture metadata: each field filled in is valid, of another type it is not.
    let identified = session_with_identity();
    assert!(sessions.is_valid(&identified));
    for (pointer, bad) in [
        ("/captured_utc", json!(1_797_610_805)),
        ("/lidar/hardware", json!("7")),
        ("/lidar/model_code", json!(300)),
        ("/lidar/firmware", json!(1.29)),
        ("/lidar/baud", json!(0)),
        (
            "/lidar/mounting",
            json!({"mirrored": "no", "angle_offset_deg": 0.0}),
        ),
        ("/rail/port_by_id", json!(false)),
        ("/rail/feed_mm_per_min", json!("fast")),
    ] {
        let mut doc = identified.clone();
        *doc.pointer_mut(pointer).unwrap() = bad;
        assert!(!sessions.is_valid(&doc), "{pointer} passed the schema");
    }

    let calibrations = calibration_schema();
    let good = read_json(&data("files/calibration_example.json"));
    assert!(calibrations.is_valid(&good));
    let broken = |edit: &dyn Fn(&mut Value)| {
        let mut doc = good.clone();
        edit(&mut doc);
        doc
    };
    let bad_calibrations = [
        broken(&|d| d["direction"] = json!([0.0, 1.0])),
        broken(&|d| d["method"] = json!("magic")),
        broken(&|d| d["stops_used"] = json!(3.5)),
        broken(&|d| d["direction_uncertainty_deg"] = json!(-0.1)),
        broken(&|d| d["time_offset_estimated"] = json!("yes")),
        broken(&|d| {
            d.as_object_mut()
                .unwrap()
                .remove("iterations")
                .map(drop)
                .unwrap()
        }),
    ];
    for (i, doc) in bad_calibrations.iter().enumerate() {
        assert!(
            !calibrations.is_valid(doc),
            "bad calibration {i} passed the schema"
        );
    }
}
