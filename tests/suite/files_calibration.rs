//! The calibration file contract: reading, checks, writing and round trips.

// Helpers outside #[test] functions unwrap too, as tests do (clippy.toml allows it there).
#![allow(clippy::unwrap_used)]

use railcal::files::{
    FileError, UNIT_NORM_TOLERANCE, calibration_to_json, parse_calibration, parse_session,
    read_calibration, validate_calibration, write_calibration,
};
use railcal::model::{Calibration, IterationRecord, Method, RailToward};
use serde_json::{Value, json};

const EXAMPLE: &str = include_str!("../data/files/calibration_example.json");

fn base() -> Value {
    serde_json::from_str(EXAMPLE).unwrap()
}

fn parse(v: &Value) -> Result<Calibration, FileError> {
    parse_calibration(v.to_string().as_bytes(), "c.json")
}

#[track_caller]
fn expect_err(v: &Value, path: &str, needle: &str) -> FileError {
    let e = parse(v).expect_err("should be rejected");
    let shown = e.to_string();
    assert_eq!(e.json_path().unwrap_or(""), path, "path of: {shown}");
    assert!(
        shown.contains(needle),
        "{shown:?} should contain {needle:?}"
    );
    assert!(shown.starts_with("c.json: "), "{shown}");
    assert!(!shown.contains('\n'), "{shown}");
    e
}

fn set(v: &mut Value, pointer: &str, new: Value) {
    *v.pointer_mut(pointer).expect("pointer exists") = new;
}

/// A calibration as a solver would produce it: unit direction to rounding, 17-digit floats.
fn solved() -> Calibration {
    let d = [0.064_012_345_678_901_23_f64, -0.077_8, 0.994_9];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let direction = d.map(|x| x / n);
    let mut extra = serde_json::Map::new();
    extra.insert("solver_version".into(), json!("0.1.0"));
    extra.insert("per_stop".into(), json!([{"k": 0, "rms": 0.8}]));
    Calibration {
        direction,
        rail_toward: RailToward::PlusZ,
        angle_from_scan_normal_deg: direction[2].acos().to_degrees(),
        sphere_center_mm: [10.123_456_789, 600.0, -40.5],
        sphere_radius_mm: 114.0,
        radius_estimated: true,
        method: Method::Paper,
        mean_abs_residual_mm: 0.751_234,
        rms_residual_mm: 0.94,
        direction_uncertainty_deg: 0.05,
        stops_used: 35,
        points_used: 1800,
        iterations: (0..3)
            .map(|m| IterationRecord {
                m,
                mean_abs_residual_mm: 4.64 / (m as f64 + 1.0),
                direction,
            })
            .collect(),
        time_offset: None,
        provenance: None,
        extra,
    }
}

#[test]
fn files_calibration_reads_formats_md_example() {
    let c = parse_calibration(EXAMPLE.as_bytes(), "c.json").unwrap();
    assert_eq!(c.method, Method::Joint);
    assert_eq!(c.sphere_center_mm, [10.0, 600.0, 40.0]);
    assert_eq!((c.stops_used, c.points_used), (35, 1800));
    assert!(!c.radius_estimated);
    assert_eq!(c.iterations.len(), 1);
    assert_eq!(c.iterations[0].m, 0);
    assert!(
        c.extra.is_empty(),
        "format/version are not extras: {:?}",
        c.extra
    );
    // The 4-decimal direction is normalised.
    let n = c.direction.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!((n - 1.0).abs() < 1e-15, "{n}");
    assert!((c.direction[2] - 0.9949).abs() < 1e-4);
}

#[test]
fn files_calibration_round_trip_is_exact() {
    let c = solved();
    let text = calibration_to_json(&c);
    let back = parse_calibration(text.as_bytes(), "c.json").unwrap();
    assert_eq!(back, c);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("calib.json");
    write_calibration(&path, &c).unwrap();
    assert_eq!(read_calibration(&path).unwrap(), c);
    assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
    // Through the serde impls too.
    let generic: Calibration = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
    assert_eq!(generic, c);
}

#[test]
fn files_calibration_json_layout() {
    let c = solved();
    let text = calibration_to_json(&c);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "{");
    assert_eq!(lines[1], "  \"format\": \"railcal-calibration\",");
    assert_eq!(lines[2], "  \"version\": 1,");
    let keys: Vec<String> = lines
        .iter()
        .filter(|l| l.starts_with("  \""))
        .map(|l| l[3..].split('"').next().unwrap().to_owned())
        .collect();
    assert_eq!(
        keys,
        [
            "format",
            "version",
            "direction",
            "rail_toward",
            "angle_from_scan_normal_deg",
            "sphere_center_mm",
            "sphere_radius_mm",
            "radius_estimated",
            "method",
            "mean_abs_residual_mm",
            "rms_residual_mm",
            "direction_uncertainty_deg",
            "stops_used",
            "points_used",
            "iterations",
            "per_stop",
            "solver_version",
        ]
    );
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("    {\"m\":1,\"mean_abs_residual_mm\":2.32,"))
    );
    assert!(text.ends_with("}\n"));
    let v: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["method"], "paper");
}

#[test]
fn files_calibration_extra_never_holds_format_or_version() {
    let mut c = solved();
    c.extra.insert("format".into(), json!("bogus"));
    c.extra.insert("version".into(), json!(7));
    c.extra.insert("direction".into(), json!([0, 0, 1]));
    let text = calibration_to_json(&c);
    assert_eq!(text.matches("\"format\"").count(), 1, "{text}");
    assert_eq!(text.matches("\"version\"").count(), 1, "{text}");
    assert_eq!(
        text.matches("\"direction\"").count(),
        1 + c.iterations.len(),
        "{text}"
    );
    let generic = serde_json::to_string(&c).unwrap();
    assert_eq!(generic.matches("\"format\"").count(), 1, "{generic}");
    let back = parse_calibration(text.as_bytes(), "c.json").unwrap();
    assert_eq!(
        back.extra.keys().collect::<Vec<_>>(),
        ["per_stop", "solver_version"]
    );
    // Unknown fields read from a file are kept, in any position.
    let mut v = base();
    v["future"] = json!({"a": [1, 2]});
    let c = parse(&v).unwrap();
    assert_eq!(c.extra.get("future"), Some(&json!({"a": [1, 2]})));
    assert_eq!(c.extra.len(), 1);
}

/// A valid session file (in the written layout).
fn parse_session_text() -> Vec<u8> {
    let text = r#"{"format":"railcal-session","version":1,"sphere_radius_mm":114.0,
        "stops":[{"rail_mm":0.0,"scans":[{"angle_deg":[0.0],"range_mm":[812.25]}]}]}"#;
    let loaded = parse_session(text.as_bytes(), "s.json").unwrap();
    railcal::files::session_to_json(&loaded.session).into_bytes()
}

#[test]
fn files_calibration_rejects_session_file() {
    let s = parse_session_text();
    let e = parse_calibration(&s, "s.json").unwrap_err();
    assert_eq!(
        e.to_string(),
        "s.json: format: this is a railcal-session file, expected a railcal-calibration"
    );
    // And the reverse direction is tested in files_session.
    assert!(parse_session(EXAMPLE.as_bytes(), "c.json").is_err());
}

#[test]
fn files_calibration_rejects_empty_truncated_and_non_objects() {
    let e = parse_calibration(b"", "c.json").unwrap_err();
    assert_eq!(e.to_string(), "c.json: the file is empty");
    let e = parse_calibration(&EXAMPLE.as_bytes()[..200], "c.json").unwrap_err();
    assert!(e.is_syntax() && e.to_string().contains("truncated"), "{e}");
    assert!(e.to_string().starts_with("c.json: line "), "{e}");
    let e = parse_calibration(b"[]", "c.json").unwrap_err();
    assert_eq!(
        e.to_string(),
        "c.json: the top level must be a JSON object, found an array"
    );
}

#[test]
fn files_calibration_rejects_bad_format_and_version() {
    let mut v = base();
    v.as_object_mut().unwrap().remove("format");
    expect_err(&v, "format", "missing: not a railcal file");
    let mut v = base();
    v.as_object_mut().unwrap().remove("version");
    expect_err(&v, "version", "missing");
    let mut v = base();
    set(&mut v, "/version", json!(2));
    expect_err(&v, "version", "version: 2 is not supported");
}

#[test]
fn files_calibration_rejects_missing_fields() {
    let fields = [
        "direction",
        "rail_toward",
        "angle_from_scan_normal_deg",
        "sphere_center_mm",
        "sphere_radius_mm",
        "radius_estimated",
        "method",
        "mean_abs_residual_mm",
        "rms_residual_mm",
        "direction_uncertainty_deg",
        "stops_used",
        "points_used",
        "iterations",
    ];
    for f in fields {
        let mut v = base();
        v.as_object_mut().unwrap().remove(f).unwrap();
        let e = expect_err(&v, f, "missing");
        assert_eq!(e.to_string(), format!("c.json: {f}: missing"));
    }
    for f in ["m", "mean_abs_residual_mm", "direction"] {
        let mut v = base();
        v["iterations"][0]
            .as_object_mut()
            .unwrap()
            .remove(f)
            .unwrap();
        expect_err(&v, &format!("iterations[0].{f}"), "missing");
    }
}

#[test]
fn files_calibration_direction_rules() {
    for (bad, path, needle) in [
        (
            json!([0.0, 1.0]),
            "direction",
            "expected an array of 3 numbers, found an array of 2",
        ),
        (
            json!([0.0, 0.0, 1.0, 0.0]),
            "direction",
            "expected an array of 3 numbers, found an array of 4",
        ),
        (
            json!([0.0, "0", 1.0]),
            "direction[1]",
            "expected a number, found a string \"0\"",
        ),
        (
            json!(null),
            "direction",
            "expected an array of 3 numbers, found null",
        ),
        (
            json!([0.0, 0.0, 1.01]),
            "direction",
            "not a unit vector: its norm is 1.01",
        ),
        (json!([0.0, 0.0, 0.0]), "direction", "not a unit vector"),
        (
            json!([0.0, 0.0, -1.0]),
            "direction",
            "v_z = -1 contradicts rail_toward \"+z\"",
        ),
    ] {
        let mut v = base();
        set(&mut v, "/direction", bad);
        expect_err(&v, path, needle);
    }
    // Within the tolerance: accepted and normalised.
    let mut v = base();
    set(
        &mut v,
        "/direction",
        json!([0.0, 0.0, 1.0 + 0.9 * UNIT_NORM_TOLERANCE]),
    );
    assert_eq!(parse(&v).unwrap().direction, [0.0, 0.0, 1.0]);
    // "-z" wants v_z <= 0.
    let mut v = base();
    set(&mut v, "/rail_toward", json!("-z"));
    expect_err(
        &v,
        "direction",
        "contradicts rail_toward \"-z\" (v_z must be <= 0)",
    );
    set(&mut v, "/direction", json!([0.0640, -0.0778, -0.9949]));
    set(
        &mut v,
        "/iterations/0/direction",
        json!([0.0063, -0.0257, -0.9997]),
    );
    assert_eq!(parse(&v).unwrap().rail_toward, RailToward::MinusZ);
    let mut v = base();
    set(&mut v, "/rail_toward", json!("up"));
    expect_err(
        &v,
        "rail_toward",
        "expected \"+z\" or \"-z\", found a string \"up\"",
    );
    // In memory: NaN refused before writing, and nothing written.
    let mut c = solved();
    c.direction[0] = f64::NAN;
    let e = validate_calibration(&c, "mem").unwrap_err();
    assert_eq!(e.to_string(), "mem: direction[0]: not finite (NaN)");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("c.json");
    assert!(write_calibration(&path, &c).is_err());
    assert!(!path.exists());
}

#[test]
fn files_calibration_value_rules() {
    for (pointer, bad, path, needle) in [
        (
            "/sphere_center_mm",
            json!([1, 2]),
            "sphere_center_mm",
            "expected an array of 3 numbers",
        ),
        (
            "/sphere_center_mm/2",
            json!(null),
            "sphere_center_mm[2]",
            "expected a number, found null",
        ),
        (
            "/sphere_radius_mm",
            json!(0),
            "sphere_radius_mm",
            "must be a positive number of mm, found 0",
        ),
        (
            "/sphere_radius_mm",
            json!("114"),
            "sphere_radius_mm",
            "expected a number",
        ),
        (
            "/method",
            json!("lm"),
            "method",
            "expected \"joint\" or \"paper\", found a string \"lm\"",
        ),
        (
            "/method",
            json!(1),
            "method",
            "expected \"joint\" or \"paper\", found the number 1",
        ),
        (
            "/radius_estimated",
            json!("no"),
            "radius_estimated",
            "expected true or false, found a string \"no\"",
        ),
        (
            "/angle_from_scan_normal_deg",
            json!(-1),
            "angle_from_scan_normal_deg",
            "between 0 and 180",
        ),
        (
            "/mean_abs_residual_mm",
            json!(-0.1),
            "mean_abs_residual_mm",
            "must be a finite number >= 0",
        ),
        (
            "/rms_residual_mm",
            json!([]),
            "rms_residual_mm",
            "expected a number, found an array",
        ),
        (
            "/direction_uncertainty_deg",
            json!(-1),
            "direction_uncertainty_deg",
            ">= 0",
        ),
        (
            "/stops_used",
            json!(35.5),
            "stops_used",
            "expected a non-negative integer, found the number 35.5",
        ),
        (
            "/stops_used",
            json!(-3),
            "stops_used",
            "expected a non-negative integer, found the number -3",
        ),
        (
            "/points_used",
            json!("1800"),
            "points_used",
            "expected a non-negative integer",
        ),
        (
            "/iterations",
            json!({}),
            "iterations",
            "expected an array, found an object",
        ),
        (
            "/iterations/0",
            json!([0, 4.64]),
            "iterations[0]",
            "expected an object, found an array",
        ),
        (
            "/iterations/0/m",
            json!(-1),
            "iterations[0].m",
            "expected a non-negative integer",
        ),
        (
            "/iterations/0/mean_abs_residual_mm",
            json!(null),
            "iterations[0].mean_abs_residual_mm",
            "found null",
        ),
        (
            "/iterations/0/direction",
            json!([0, 0, 2]),
            "iterations[0].direction",
            "not a unit vector",
        ),
    ] {
        let mut v = base();
        set(&mut v, pointer, bad);
        expect_err(&v, path, needle);
    }
    // Whole-number floats are accepted as counts; an empty error curve is allowed.
    let mut v = base();
    set(&mut v, "/stops_used", json!(35.0));
    set(&mut v, "/iterations", json!([]));
    let c = parse(&v).unwrap();
    assert_eq!(c.stops_used, 35);
    assert!(c.iterations.is_empty());
}

#[test]
fn a_solved_calibration_records_its_provenance_and_keeps_it_through_a_rewrite() {
    let dir = tempfile::tempdir().unwrap();
    let session = crate::common::cli::data("paper_like.session.json");
    let out = dir.path().join("calib.json");
    let (code, _, stderr) = crate::common::cli::railcal(&[
        "solve",
        session.to_str().unwrap(),
        "--loss",
        "huber",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let c = read_calibration(&out).unwrap();
    let p = c.provenance.clone().expect("provenance");
    assert_eq!(p.session_file.as_deref(), Some("paper_like.session.json"));
    let bytes = std::fs::read(&session).unwrap();
    assert_eq!(
        p.session_sha256.as_deref(),
        Some(railcal::files::provenance::sha256_hex(&bytes).as_str())
    );
    assert_eq!(p.software, format!("railcal {}", env!("CARGO_PKG_VERSION")));
    let t = p.created_utc.as_bytes();
    assert_eq!(
        (t.len(), t[4], t[10], t[19]),
        (20, b'-', b'T', b'Z'),
        "{}",
        p.created_utc
    );
    assert_eq!(p.options["method"], "joint");
    assert_eq!(p.options["loss"], "huber");
    assert_eq!(p.options["loss_scale_mm"], 2.0);
    assert_eq!(p.options["sphere_radius_mm"], 114.0);
    // Written again, read again: the same.
    let again = dir.path().join("again.json");
    write_calibration(&again, &c).unwrap();
    assert_eq!(read_calibration(&again).unwrap(), c);
    // A provenance of the wrong shape is an error naming it.
    let text = std::fs::read_to_string(&out)
        .unwrap()
        .replace("\"software\":", "\"software\": 7, \"x\":");
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, text).unwrap();
    let err = read_calibration(&bad).unwrap_err().to_string();
    assert!(err.contains("provenance"), "{err}");
}
