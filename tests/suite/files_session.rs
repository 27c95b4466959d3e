//! The session file contract (docs/formats.md): every rejection rule, warnings, samples and
//! round trips.

// Helpers outside #[test] functions unwrap too, as tests do (clippy.toml allows it there).
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use railcal::files::{
    FileError, parse_session, read_session, session_to_json, validate_session, write_session,
};
use railcal::model::{Motion, RailToward, Scan, Session, Stop};
use serde_json::{Value, json};

const SAMPLES: [&str; 3] = [
    "paper_like.session.json",
    "cluttered.session.json",
    "box_validation.session.json",
];

/// Where the sample sessions may be: the repository's test data, then the shared folder.
const SAMPLE_DIRS: [&str; 2] = [
    concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data"),
    concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data"),
];

/// The sample `name`, if present on this machine.
fn find_sample(name: &str) -> Option<PathBuf> {
    SAMPLE_DIRS
        .iter()
        .map(|d| Path::new(d).join(name))
        .find(|p| p.exists())
}

/// The sample `name`; paper_like is committed with the repository's test data, so this one
/// must always be found.
fn sample(name: &str) -> PathBuf {
    find_sample(name).unwrap_or_else(|| panic!("sample {name} not found in {SAMPLE_DIRS:?}"))
}

/// The samples present here (paper_like at least), reporting the ones skipped.
fn present_samples() -> Vec<&'static str> {
    let found: Vec<&str> = SAMPLES
        .iter()
        .copied()
        .filter(|n| find_sample(n).is_some())
        .collect();
    for n in SAMPLES.iter().filter(|n| !found.contains(n)) {
        eprintln!("note: sample {n} not on this machine: skipped");
    }
    assert!(
        found.contains(&"paper_like.session.json"),
        "paper_like must be present"
    );
    found
}

/// A small valid session: two stops, one with intensity, one scan each.
fn base() -> Value {
    json!({
        "format": "railcal-session",
        "version": 1,
        "sphere_radius_mm": 114.0,
        "rail_toward": "+z",
        "lidar": {"model": "Delta-2A", "range_resolution_mm": 0.25, "angle_step_deg": 0.72},
        "rail": {"model": "GRBL", "axis": "Z"},
        "notes": "free text",
        "stops": [
            {"rail_mm": 0.0, "scans": [
                {"angle_deg": [0.0, 0.72, 1.44], "range_mm": [812.25, 0.0, 800.5], "intensity": [200, 0, 150]}
            ]},
            {"rail_mm": 5.0, "scans": [
                {"angle_deg": [0.0, 0.72], "range_mm": [810.0, 811.0]}
            ]}
        ]
    })
}

fn parse(v: &Value) -> Result<railcal::files::LoadedSession, FileError> {
    parse_session(v.to_string().as_bytes(), "t.json")
}

/// Parses `v`, expects an error at `path` whose message contains `needle`.
#[track_caller]
fn expect_err(v: &Value, path: &str, needle: &str) -> FileError {
    let e = parse(v).expect_err("should be rejected");
    check_err(&e, path, needle);
    e
}

#[track_caller]
fn check_err(e: &FileError, path: &str, needle: &str) {
    let shown = e.to_string();
    assert_eq!(e.json_path().unwrap_or(""), path, "path of: {shown}");
    assert!(
        shown.contains(needle),
        "{shown:?} should contain {needle:?}"
    );
    assert!(
        shown.starts_with("t.json: "),
        "{shown:?} names the file first"
    );
    assert!(!shown.contains('\n'), "{shown:?} is one line");
}

fn set(v: &mut Value, pointer: &str, new: Value) {
    *v.pointer_mut(pointer).expect("pointer exists") = new;
}

fn remove(v: &mut Value, pointer: &str) {
    let (parent, key) = pointer.rsplit_once('/').expect("has a parent");
    v.pointer_mut(parent)
        .and_then(Value::as_object_mut)
        .expect("parent is an object")
        .remove(key)
        .expect("key exists");
}

#[test]
fn files_session_base_fixture_is_valid() {
    let l = parse(&base()).unwrap();
    assert!(l.warnings.is_empty(), "{:?}", l.warnings);
    assert_eq!(l.session.stops.len(), 2);
    assert_eq!(
        l.session.stops[0].scans[0].intensity,
        Some(vec![200.0, 0.0, 150.0])
    );
    assert_eq!(l.session.sphere_radius_mm, Some(114.0));
    assert_eq!(l.require_sphere_radius().unwrap(), 114.0);
}

#[test]
fn files_error_display_names_file_and_path_exactly() {
    let mut v = base();
    set(&mut v, "/stops/1/scans/0/range_mm", json!([810.0, "abc"]));
    let e = parse_session(v.to_string().as_bytes(), "paper.json").unwrap_err();
    assert_eq!(
        e.to_string(),
        "paper.json: stops[1].scans[0].range_mm[1]: expected a number, found a string \"abc\""
    );
    assert_eq!(e.json_path(), Some("stops[1].scans[0].range_mm[1]"));
    assert_eq!(e.file(), "paper.json");
    assert!(e.line_column().is_some());
}

#[test]
fn files_session_rejects_empty_file() {
    for bytes in [&b""[..], b"   \n\t \r\n"] {
        let e = parse_session(bytes, "t.json").unwrap_err();
        assert!(matches!(e, FileError::Empty { .. }), "{e}");
        assert_eq!(e.to_string(), "t.json: the file is empty");
    }
}

#[test]
fn files_session_rejects_truncated_file() {
    let text = base().to_string();
    let mut checked = 0;
    for cut in (1..text.len()).step_by(7) {
        let e = parse_session(&text.as_bytes()[..cut], "t.json").unwrap_err();
        assert!(e.is_syntax(), "cut at {cut}: {e}");
        let shown = e.to_string();
        assert!(shown.starts_with("t.json: line 1, column "), "{shown}");
        assert!(shown.contains("truncated"), "{shown}");
        checked += 1;
    }
    assert!(checked > 20, "{checked} truncations checked");
    // The sample file cut in the middle of a number array, one stop in.
    let big = std::fs::read(sample("paper_like.session.json")).unwrap();
    let e = parse_session(&big[..big.len() / 2], "paper.json").unwrap_err();
    assert!(e.is_syntax() && e.to_string().contains("truncated"), "{e}");
    assert!(e.json_path().unwrap().starts_with("stops["), "{e}");
}

#[test]
fn files_session_rejects_not_json() {
    for (bytes, needle) in [
        (
            &b"ply\nformat ascii 1.0\n"[..],
            "not a JSON file: it starts with 'p'",
        ),
        (b"\x00\x01\x02", "not a JSON file: it starts with byte 0x00"),
        (b"<html></html>", "not a JSON file"),
    ] {
        let e = parse_session(bytes, "t.json").unwrap_err();
        assert!(e.to_string().contains(needle), "{e}");
    }
    // Starts like JSON, then is not.
    let e = parse_session(b"{\"format\": railcal}", "t.json").unwrap_err();
    assert_eq!(
        e.to_string(),
        "t.json: line 1, column 12: expected a JSON value (in format)"
    );
    let e = parse_session(b"{\"format\" \"x\"}", "t.json").unwrap_err();
    assert_eq!(e.to_string(), "t.json: line 1, column 11: expected ':'");
}

#[test]
fn files_syntax_error_gives_line_and_column() {
    let text = "{\n  \"format\": \"railcal-session\",\n  \"version\": 1,\n  \"stops\": [\n    {\"rail_mm\": 0.0 \"scans\": []}\n  ]\n}\n";
    let e = parse_session(text.as_bytes(), "paper.json").unwrap_err();
    assert_eq!(e.line_column(), Some((5, 21)));
    assert_eq!(
        e.to_string(),
        "paper.json: line 5, column 21: expected ',' or '}' (in stops[0])"
    );
    let text = "{\"format\": \"railcal-session\", \"version\": 1, \"stops\": [{} {}]}";
    let e = parse_session(text.as_bytes(), "paper.json").unwrap_err();
    assert!(e.to_string().contains("expected ',' or ']'"), "{e}");
    // Trailing garbage after the document.
    let mut text = base().to_string();
    text.push_str(" x");
    let e = parse_session(text.as_bytes(), "t.json").unwrap_err();
    assert!(e.to_string().contains("trailing characters"), "{e}");
}

#[test]
fn files_session_rejects_top_level_not_object() {
    for (text, found) in [
        ("[1, 2]", "an array"),
        ("3", "the number 3"),
        ("\"railcal-session\"", "a string \"railcal-session\""),
        ("null", "null"),
        ("true", "a boolean (true)"),
    ] {
        let e = parse_session(text.as_bytes(), "t.json").unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("t.json: the top level must be a JSON object, found {found}")
        );
        assert_eq!(e.json_path(), None);
    }
}

#[test]
fn files_session_rejects_missing_or_wrong_format() {
    let mut v = base();
    remove(&mut v, "/format");
    expect_err(&v, "format", "missing: not a railcal file");
    let mut v = base();
    set(&mut v, "/format", json!("railcal-sesion"));
    expect_err(
        &v,
        "format",
        "expected \"railcal-session\", found a string \"railcal-sesion\"",
    );
    let mut v = base();
    set(&mut v, "/format", json!(1));
    expect_err(
        &v,
        "format",
        "expected \"railcal-session\", found the number 1",
    );
}

#[test]
fn files_session_rejects_calibration_file() {
    let calib = include_str!("../data/files/calibration_example.json");
    let e = parse_session(calib.as_bytes(), "c.json").unwrap_err();
    assert_eq!(
        e.to_string(),
        "c.json: format: this is a railcal-calibration file, expected a railcal-session"
    );
}

#[test]
fn files_session_rejects_bad_version() {
    let mut v = base();
    remove(&mut v, "/version");
    expect_err(&v, "version", "version: missing");
    for (bad, needle) in [
        (
            json!(2),
            "version: 2 is not supported: this reader understands version 1 only",
        ),
        (json!(0), "version: 0 is not supported"),
        (json!(-1), "version: -1 is not supported"),
        (json!(1.5), "version: 1.5 is not supported"),
        (json!("1"), "expected the number 1, found a string \"1\""),
        (json!(null), "expected the number 1, found null"),
    ] {
        let mut v = base();
        set(&mut v, "/version", bad);
        expect_err(&v, "version", needle);
    }
    // 1.0 is the same JSON number as 1.
    let text = base()
        .to_string()
        .replace("\"version\":1", "\"version\":1.0");
    assert!(text.contains("\"version\":1.0"), "fixture has version 1.0");
    parse_session(text.as_bytes(), "t.json").unwrap();
}

#[test]
fn files_session_sphere_radius_rules() {
    for (bad, needle) in [
        (json!("114"), "expected a number, found a string \"114\""),
        (json!(null), "expected a number, found null"),
        (json!([114]), "expected a number, found an array"),
        (json!(0.0), "must be a positive number of mm, found 0"),
        (json!(-114.0), "must be a positive number of mm, found -114"),
    ] {
        let mut v = base();
        set(&mut v, "/sphere_radius_mm", bad);
        expect_err(&v, "sphere_radius_mm", needle);
    }
    // Not finite: JSON cannot spell infinity, and an overflowing literal is refused.
    let text = base()
        .to_string()
        .replace("\"sphere_radius_mm\":114.0", "\"sphere_radius_mm\":1e999");
    let e = parse_session(text.as_bytes(), "t.json").unwrap_err();
    assert!(e.to_string().contains("number out of range"), "{e}");
    assert_eq!(e.json_path(), Some("sphere_radius_mm"));
    // In memory, a NaN radius is refused before writing.
    let mut s = parse(&base()).unwrap().session;
    s.sphere_radius_mm = Some(f64::NAN);
    let e = validate_session(&s, "mem").unwrap_err();
    assert_eq!(e.json_path(), Some("sphere_radius_mm"));
    // Absent: fine to read, refused when calibrating.
    let mut v = base();
    remove(&mut v, "/sphere_radius_mm");
    let l = parse(&v).unwrap();
    assert_eq!(l.session.sphere_radius_mm, None);
    let e = l.require_sphere_radius().unwrap_err();
    assert_eq!(
        e.to_string(),
        "t.json: sphere_radius_mm: missing: needed to calibrate"
    );
}

#[test]
fn files_session_rail_toward_rules() {
    for (bad, needle) in [
        (
            json!("z"),
            "expected \"+z\" or \"-z\", found a string \"z\"",
        ),
        (json!("+Z"), "found a string \"+Z\""),
        (json!(1), "expected \"+z\" or \"-z\", found the number 1"),
        (json!(null), "found null"),
    ] {
        let mut v = base();
        set(&mut v, "/rail_toward", bad);
        expect_err(&v, "rail_toward", needle);
    }
    let mut v = base();
    set(&mut v, "/rail_toward", json!("-z"));
    assert_eq!(parse(&v).unwrap().session.rail_toward, RailToward::MinusZ);
    let mut v = base();
    remove(&mut v, "/rail_toward");
    assert_eq!(parse(&v).unwrap().session.rail_toward, RailToward::PlusZ);
}

#[test]
fn files_session_rejects_bad_stops() {
    let mut v = base();
    remove(&mut v, "/stops");
    expect_err(&v, "stops", "stops: missing");
    for (bad, needle) in [
        (json!({"rail_mm": 0}), "expected an array, found an object"),
        (json!("s"), "expected an array, found a string \"s\""),
        (json!(null), "expected an array, found null"),
        (json!([]), "empty: a session needs at least one stop"),
    ] {
        let mut v = base();
        set(&mut v, "/stops", bad);
        expect_err(&v, "stops", needle);
    }
    let mut v = base();
    set(&mut v, "/stops/1", json!([5.0, []]));
    expect_err(&v, "stops[1]", "expected an object, found an array");
}

#[test]
fn files_session_rejects_stop_without_rail_mm_or_scans() {
    let mut v = base();
    remove(&mut v, "/stops/1/rail_mm");
    let e = expect_err(&v, "stops[1].rail_mm", "missing");
    assert_eq!(e.to_string(), "t.json: stops[1].rail_mm: missing");
    let mut v = base();
    remove(&mut v, "/stops/0/scans");
    expect_err(&v, "stops[0].scans", "missing");
    let mut v = base();
    remove(&mut v, "/stops/0/scans/0/angle_deg");
    expect_err(&v, "stops[0].scans[0].angle_deg", "missing");
    let mut v = base();
    remove(&mut v, "/stops/0/scans/0/range_mm");
    expect_err(&v, "stops[0].scans[0].range_mm", "missing");
}

#[test]
fn files_session_rail_mm_rules() {
    for (bad, needle) in [
        (json!("5"), "expected a number, found a string \"5\""),
        (json!(null), "expected a number, found null"),
        (json!(true), "expected a number, found a boolean (true)"),
        (
            json!(2e7),
            "20000000 is out of range (|rail_mm| must be at most 1e7 mm)",
        ),
        (json!(-1.5e7), "-15000000 is out of range"),
    ] {
        let mut v = base();
        set(&mut v, "/stops/1/rail_mm", bad);
        expect_err(&v, "stops[1].rail_mm", needle);
    }
    let mut v = base();
    set(&mut v, "/stops/1/rail_mm", json!(1e7));
    parse(&v).unwrap();
    let text = base()
        .to_string()
        .replace("\"rail_mm\":5.0", "\"rail_mm\":-1e400");
    let e = parse_session(text.as_bytes(), "t.json").unwrap_err();
    assert_eq!(e.json_path(), Some("stops[1].rail_mm"), "{e}");
    assert!(e.to_string().contains("number out of range"), "{e}");
    let mut s = parse(&base()).unwrap().session;
    s.stops[1].rail_mm = f64::INFINITY;
    let e = validate_session(&s, "mem").unwrap_err();
    assert_eq!(e.to_string(), "mem: stops[1].rail_mm: not finite (inf)");
}

#[test]
fn files_session_rejects_empty_scans() {
    let mut v = base();
    set(&mut v, "/stops/1/scans", json!([]));
    expect_err(
        &v,
        "stops[1].scans",
        "empty: a stop needs at least one scan",
    );
    let mut v = base();
    set(&mut v, "/stops/1/scans", json!({}));
    expect_err(&v, "stops[1].scans", "expected an array, found an object");
}

#[test]
fn files_session_rejects_length_mismatch() {
    let mut v = base();
    set(&mut v, "/stops/1/scans/0/range_mm", json!([810.0]));
    expect_err(
        &v,
        "stops[1].scans[0]",
        "angle_deg has 2 values but range_mm has 1",
    );
    let mut v = base();
    set(&mut v, "/stops/0/scans/0/intensity", json!([1, 2, 3, 4]));
    expect_err(
        &v,
        "stops[0].scans[0].intensity",
        "has 4 values but angle_deg has 3",
    );
}

#[test]
fn files_session_rejects_non_numbers_in_arrays() {
    for field in ["angle_deg", "range_mm", "intensity"] {
        for (bad, found) in [
            (json!(null), "null"),
            (json!("12"), "a string \"12\""),
            (json!(false), "a boolean (false)"),
            (json!([1]), "an array"),
            (json!({"v": 1}), "an object"),
        ] {
            let mut v = base();
            set(&mut v, &format!("/stops/0/scans/0/{field}/2"), bad);
            expect_err(
                &v,
                &format!("stops[0].scans[0].{field}[2]"),
                &format!("expected a number, found {found}"),
            );
        }
        let mut v = base();
        set(&mut v, &format!("/stops/0/scans/0/{field}"), json!("1,2,3"));
        expect_err(
            &v,
            &format!("stops[0].scans[0].{field}"),
            "expected an array of numbers",
        );
    }
    // A long string is quoted shortened, still on one line.
    let mut v = base();
    set(
        &mut v,
        "/stops/0/scans/0/range_mm/0",
        json!("x".repeat(500) + "\n"),
    );
    let e = expect_err(&v, "stops[0].scans[0].range_mm[0]", "…");
    assert!(e.to_string().len() < 200, "{e}");
}

#[test]
fn files_session_rejects_non_finite_angles() {
    let text = base()
        .to_string()
        .replace("[0.0,0.72,1.44]", "[0.0,1e999,1.44]");
    let e = parse_session(text.as_bytes(), "t.json").unwrap_err();
    assert_eq!(e.json_path(), Some("stops[0].scans[0].angle_deg[1]"), "{e}");
    // A 400-digit integer is out of range too, not an infinity carried on.
    let huge = format!("1{}", "0".repeat(400));
    let text = base()
        .to_string()
        .replace("[0.0,0.72,1.44]", &format!("[0.0,{huge},1.44]"));
    let e = parse_session(text.as_bytes(), "t.json").unwrap_err();
    assert_eq!(e.json_path(), Some("stops[0].scans[0].angle_deg[1]"), "{e}");
    let mut s = parse(&base()).unwrap().session;
    s.stops[0].scans[0].angle_deg[2] = f64::NAN;
    let e = validate_session(&s, "mem").unwrap_err();
    assert_eq!(
        e.to_string(),
        "mem: stops[0].scans[0].angle_deg[2]: not finite (NaN)"
    );
    s.stops[0].scans[0].angle_deg[2] = 1.44;
    s.stops[0].scans[0].intensity.as_mut().unwrap()[1] = f64::NEG_INFINITY;
    let e = validate_session(&s, "mem").unwrap_err();
    assert_eq!(e.json_path(), Some("stops[0].scans[0].intensity[1]"));
}

#[test]
fn files_session_keeps_a_session_without_any_valid_return_with_a_warning() {
    // A covered or starting lidar records only zeros: kept, and the reader is told.
    let mut v = base();
    set(&mut v, "/stops/0/scans/0/range_mm", json!([0, 0, -3]));
    set(&mut v, "/stops/1/scans/0/range_mm", json!([0.0, 0]));
    let l = parse(&v).unwrap();
    assert!(
        l.warnings
            .iter()
            .any(|w| w.starts_with("stops: no valid return in the whole session")),
        "{:?}",
        l.warnings
    );
    assert_eq!(
        l.session
            .stops
            .iter()
            .map(|s| s.valid_count())
            .sum::<usize>(),
        0
    );
}

#[test]
fn files_session_warns_on_stop_without_valid_return() {
    let mut v = base();
    set(&mut v, "/stops/1/scans/0/range_mm", json!([0, 0]));
    let l = parse(&v).unwrap();
    assert_eq!(
        l.warnings,
        vec![
            "stops[1]: no valid return (all 2 ranges are 0 or invalid); the stop is kept but contributes nothing"
        ]
    );
    assert_eq!(l.session.stops.len(), 2, "the stop is kept");
    // A scan with no returns at all is allowed too, and counts as nothing.
    let mut v = base();
    set(
        &mut v,
        "/stops/1/scans/0",
        json!({"angle_deg": [], "range_mm": []}),
    );
    let l = parse(&v).unwrap();
    assert_eq!(l.warnings.len(), 1, "{:?}", l.warnings);
    assert!(l.warnings[0].contains("all 0 ranges"), "{:?}", l.warnings);
}

#[test]
fn files_session_zero_and_negative_ranges_are_invalid_returns() {
    let mut v = base();
    set(&mut v, "/stops/1/scans/0/range_mm", json!([-5.0, 811.0]));
    let l = parse(&v).unwrap();
    let scan = &l.session.stops[1].scans[0];
    assert_eq!(scan.range_mm, vec![-5.0, 811.0], "kept as read");
    assert!(!scan.is_valid(0) && scan.is_valid(1));
    assert!(!l.session.stops[0].scans[0].is_valid(1), "0 is invalid");
    assert_eq!(l.session.stops[0].valid_count(), 2);
    assert_eq!(
        l.warnings,
        vec![
            "stops[1].scans[0].range_mm[0]: negative range -5 treated as an invalid return (1 negative range in the session)"
        ]
    );
}

#[test]
fn files_session_ignores_unknown_fields_at_every_level() {
    let mut v = base();
    v["future_top"] = json!({"nested": [1, {"deep": null}]});
    v["stops"][0]["temperature_c"] = json!(21.5);
    v["stops"][0]["scans"][0]["timestamps_us"] = json!(["a", null]);
    v["lidar"]["serial"] = json!("SN-1");
    v["rail"]["steps_per_mm"] = json!(80);
    let l = parse(&v).unwrap();
    assert_eq!(l.session, parse(&base()).unwrap().session_with_extras());
}

trait WithExtras {
    fn session_with_extras(self) -> Session;
}

impl WithExtras for railcal::files::LoadedSession {
    /// The base session plus the metadata extras the test above adds (those are kept).
    fn session_with_extras(self) -> Session {
        let mut s = self.session;
        s.lidar
            .as_mut()
            .unwrap()
            .extra
            .insert("serial".into(), json!("SN-1"));
        s.rail
            .as_mut()
            .unwrap()
            .extra
            .insert("steps_per_mm".into(), json!(80));
        s
    }
}

#[test]
fn files_session_rejects_duplicate_fields() {
    let text = base()
        .to_string()
        .replace("\"rail_mm\":5.0", "\"rail_mm\":5.0,\"rail_mm\":6.0");
    let e = parse_session(text.as_bytes(), "t.json").unwrap_err();
    assert_eq!(
        e.to_string(),
        "t.json: stops[1]: duplicate field \"rail_mm\""
    );
    let text = base()
        .to_string()
        .replace("\"version\":1", "\"version\":1,\"version\":1");
    let e = parse_session(text.as_bytes(), "t.json").unwrap_err();
    assert!(e.to_string().contains("duplicate field \"version\""), "{e}");
}

#[test]
fn files_session_metadata_types_are_checked() {
    for (pointer, bad, path, needle) in [
        (
            "/lidar",
            json!(3),
            "lidar",
            "expected an object, found the number 3",
        ),
        (
            "/lidar/model",
            json!(2),
            "lidar.model",
            "expected a string, found the number 2",
        ),
        (
            "/lidar/angle_step_deg",
            json!("0.72"),
            "lidar.angle_step_deg",
            "expected a number",
        ),
        (
            "/rail/axis",
            json!(null),
            "rail.axis",
            "expected a string, found null",
        ),
        (
            "/notes",
            json!(["a"]),
            "notes",
            "expected a string, found an array",
        ),
    ] {
        let mut v = base();
        set(&mut v, pointer, bad);
        expect_err(&v, path, needle);
    }
}

#[test]
fn files_session_deep_nesting_is_an_error_not_a_crash() {
    let nest = |n: usize| format!("{}{}", "[".repeat(n), "]".repeat(n));
    // Unknown fields are skipped without recursion: deep nesting there is harmless.
    let mut text = base().to_string();
    text.insert_str(1, &format!("\"x\":{},", nest(100_000)));
    parse_session(text.as_bytes(), "t.json").unwrap();
    // Kept metadata is built as a value: past serde_json's depth limit it is an error.
    let text = base().to_string().replacen(
        "\"lidar\":{",
        &format!("\"lidar\":{{\"x\":{},", nest(100_000)),
        1,
    );
    let e = parse_session(text.as_bytes(), "t.json").unwrap_err();
    assert!(e.to_string().contains("recursion limit exceeded"), "{e}");
    let mut v = base();
    v["lidar"]["x"] = serde_json::from_str(&nest(100)).unwrap();
    parse(&v).unwrap();
}

#[test]
fn files_session_reads_samples() {
    for name in present_samples() {
        let l = read_session(&sample(name)).unwrap();
        assert!(!l.session.stops.is_empty(), "{name}");
        let valid: usize = l.session.stops.iter().map(Stop::valid_count).sum();
        assert!(valid > 1000, "{name}: {valid} valid returns");
        assert_eq!(l.source, sample(name).display().to_string());
        let lidar = l.session.lidar.as_ref().unwrap();
        assert_eq!(lidar.angle_step_deg, Some(0.72), "{name}");
        for stop in &l.session.stops {
            for scan in &stop.scans {
                assert!(scan.angle_deg.iter().all(|a| a.is_finite()));
                assert!(scan.range_mm.iter().all(|r| r.is_finite()));
            }
        }
    }
    let paper = read_session(&sample("paper_like.session.json")).unwrap();
    assert_eq!(paper.session.sphere_radius_mm, Some(114.0));
    assert_eq!(paper.session.stops.len(), 35);
    assert_eq!(paper.session.travel_mm()[34], 170.0);
    let Some(box_path) = find_sample("box_validation.session.json") else {
        return;
    };
    let boxv = read_session(&box_path).unwrap();
    assert_eq!(
        boxv.session.sphere_radius_mm, None,
        "no sphere in the box session"
    );
    assert_eq!(boxv.session.stops.len(), 500);
    let e = boxv.require_sphere_radius().unwrap_err();
    assert!(
        e.to_string().ends_with(
            "box_validation.session.json: sphere_radius_mm: missing: needed to calibrate"
        ),
        "{e}"
    );
}

#[test]
fn files_session_round_trip_samples() {
    let dir = tempfile::tempdir().unwrap();
    for name in present_samples() {
        let first = read_session(&sample(name)).unwrap();
        let out = dir.path().join(name);
        write_session(&out, &first.session).unwrap();
        let second = read_session(&out).unwrap();
        assert_eq!(first.session, second.session, "{name}");
        assert_eq!(first.warnings, second.warnings, "{name}");
        // The text form is stable too.
        assert_eq!(
            session_to_json(&second.session),
            std::fs::read_to_string(&out).unwrap()
        );
    }
}

#[test]
fn files_session_written_layout() {
    let mut s = parse(&base()).unwrap().session;
    s.lidar
        .as_mut()
        .unwrap()
        .extra
        .insert("serial".into(), json!("SN-1"));
    let text = session_to_json(&s);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "{");
    assert_eq!(lines[1], "  \"format\": \"railcal-session\",");
    assert_eq!(lines[2], "  \"version\": 1,");
    assert_eq!(lines[3], "  \"sphere_radius_mm\": 114.0,");
    assert_eq!(lines[4], "  \"rail_toward\": \"+z\",");
    assert_eq!(
        lines[5],
        "  \"lidar\": {\"model\":\"Delta-2A\",\"range_resolution_mm\":0.25,\"angle_step_deg\":0.72,\"serial\":\"SN-1\"},"
    );
    assert_eq!(lines[6], "  \"rail\": {\"model\":\"GRBL\",\"axis\":\"Z\"},");
    assert_eq!(lines[7], "  \"notes\": \"free text\",");
    assert_eq!(lines[8], "  \"stops\": [");
    assert!(
        lines[9].starts_with("    {\"rail_mm\":0.0,\"scans\":[{\"angle_deg\":[0.0,0.72,1.44],")
    );
    assert!(lines[9].ends_with("},"));
    assert!(lines[10].starts_with("    {\"rail_mm\":5.0,"));
    assert_eq!(&lines[11..], ["  ]", "}"]);
    // An extra key that would duplicate a known one is not written twice.
    s.lidar
        .as_mut()
        .unwrap()
        .extra
        .insert("model".into(), json!("other"));
    assert_eq!(
        session_to_json(&s).matches("\"model\"").count(),
        2,
        "lidar + rail"
    );
}

#[test]
fn files_session_capture_time_is_text_written_after_rail_toward() {
    let mut v = base();
    v["captured_utc"] = json!("2026-12-18T16:20:05Z");
    let s = parse(&v).unwrap().session;
    assert_eq!(s.captured_utc.as_deref(), Some("2026-12-18T16:20:05Z"));
    let text = session_to_json(&s);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[4], "  \"rail_toward\": \"+z\",");
    assert_eq!(lines[5], "  \"captured_utc\": \"2026-12-18T16:20:05Z\",");
    assert_eq!(parse_session(text.as_bytes(), "t.json").unwrap().session, s);
    // A file without it (older, simulated) reads as unknown.
    assert_eq!(parse(&base()).unwrap().session.captured_utc, None);
    v["captured_utc"] = json!(1_797_610_805);
    expect_err(&v, "captured_utc", "expected a string, found the number");
}

#[test]
fn files_session_write_refuses_invalid_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bad.json");
    let mut s = parse(&base()).unwrap().session;
    s.stops.clear();
    let e = write_session(&out, &s).unwrap_err();
    assert_eq!(e.json_path(), Some("stops"));
    assert!(e.to_string().starts_with(&out.display().to_string()), "{e}");
    assert!(!out.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn files_session_write_maps_non_finite_ranges_to_zero() {
    let mut s = parse(&base()).unwrap().session;
    s.stops[1].scans[0].range_mm[0] = f64::NAN;
    s.stops[1].scans[0].range_mm[1] = f64::INFINITY;
    assert!(validate_session(&s, "mem").unwrap()[0].contains("stops[1]: no valid return"));
    let back = parse_session(session_to_json(&s).as_bytes(), "t.json").unwrap();
    assert_eq!(back.session.stops[1].scans[0].range_mm, vec![0.0, 0.0]);
    let generic = serde_json::to_string(&s).unwrap();
    assert!(!generic.contains("null"), "{generic}");
}

#[test]
fn files_session_write_reports_io_errors() {
    let s = parse(&base()).unwrap().session;
    let e = write_session(Path::new("/nonexistent-dir/x/s.json"), &s).unwrap_err();
    let shown = e.to_string();
    assert!(
        shown.starts_with("/nonexistent-dir/x/s.json: cannot write: "),
        "{shown}"
    );
    assert!(shown.contains("No such file or directory"), "{shown}");
    let e = read_session(Path::new("/nonexistent-dir/s.json")).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("/nonexistent-dir/s.json: cannot read: "),
        "{e}"
    );
    assert!(matches!(e, FileError::Io { .. }));
}

#[test]
fn files_session_serde_impls_are_the_file_form() {
    let s = parse(&base()).unwrap().session;
    let text = serde_json::to_string(&s).unwrap();
    assert!(
        text.starts_with("{\"format\":\"railcal-session\",\"version\":1,"),
        "{text}"
    );
    let back: Session = serde_json::from_str(&text).unwrap();
    assert_eq!(back, s);
    let e = serde_json::from_str::<Session>(&text.replace("\"rail_mm\":5.0", "\"rail_mm\":5e8"))
        .unwrap_err();
    assert!(
        e.to_string()
            .contains("stops[1].rail_mm: 500000000 is out of range"),
        "{e}"
    );
}

#[test]
fn files_session_float_values_round_trip_exactly() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(7);
    let n = 20_000;
    let angle_deg: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..360.0)).collect();
    let range_mm: Vec<f64> = (0..n).map(|_| rng.random_range(1.0..12_000.0)).collect();
    let s = Session {
        sphere_radius_mm: Some(rng.random_range(10.0..200.0)),
        rail_toward: RailToward::MinusZ,
        lidar: None,
        rail: None,
        notes: None,
        captured_utc: None,
        motion: Motion::StopAndGo,
        rail_track: None,
        stops: vec![Stop {
            rail_mm: rng.random_range(-1e3..1e3),
            scans: vec![Scan {
                angle_deg,
                range_mm,
                intensity: None,
                t_s: None,
            }],
        }],
    };
    let back = parse_session(session_to_json(&s).as_bytes(), "t.json").unwrap();
    assert_eq!(back.session, s);
}

#[test]
fn files_error_and_session_cross_threads() {
    fn assert_send_sync<T: Send + Sync + 'static>() {}
    assert_send_sync::<FileError>();
    assert_send_sync::<railcal::files::LoadedSession>();
    // FileError is a std error with the OS error as its source.
    let e = read_session(Path::new("/nonexistent-dir/s.json")).unwrap_err();
    let source = std::error::Error::source(&e).expect("io source");
    assert!(source.to_string().contains("No such file"), "{source}");
}
