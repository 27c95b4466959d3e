//! Both parsers on random bytes and on random mutations of valid files: always Ok or Err,
//! never a panic, and what is accepted holds no NaN and passes the contract's checks.

// Helpers outside #[test] functions unwrap too, as tests do (clippy.toml allows it there).
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use railcal::files::{
    parse_calibration, parse_session, session_to_json, validate_calibration, validate_session,
};

const CALIBRATION: &str = include_str!("../data/files/calibration_example.json");

/// A small valid session in the written layout.
fn session_text() -> String {
    let text = r#"{"format":"railcal-session","version":1,"sphere_radius_mm":114.0,"rail_toward":"-z",
"lidar":{"model":"Delta-2A","range_resolution_mm":0.25,"x":[1,{"y":null}]},"notes":"n\u00e9",
"stops":[{"rail_mm":0.0,"scans":[{"angle_deg":[0.0,0.72,1.44],"range_mm":[812.25,0,800.5],"intensity":[200,0,150]}]},
{"rail_mm":-5e0,"scans":[{"angle_deg":[10,20],"range_mm":[0,811.0]},{"angle_deg":[],"range_mm":[]}]}]}"#;
    let loaded = parse_session(text.as_bytes(), "seed").expect("the seed is valid");
    session_to_json(&loaded.session)
}

/// One random edit: replace, insert or delete a byte, or splice in a JSON-ish token.
#[derive(Debug, Clone)]
enum Edit {
    Replace(usize, u8),
    Insert(usize, u8),
    Delete(usize),
    Token(usize, &'static str),
    Truncate(usize),
}

const TOKENS: [&str; 14] = [
    "null",
    "\"\"",
    "-",
    "1e999",
    "-0",
    "[]",
    "{}",
    ",",
    ":",
    "\"a\":1,",
    "1.5",
    "\\u0000",
    "]",
    "9007199254740993",
];

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Replace(i, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Insert(i, b)),
        any::<usize>().prop_map(Edit::Delete),
        (any::<usize>(), 0..TOKENS.len()).prop_map(|(i, t)| Edit::Token(i, TOKENS[t])),
        any::<usize>().prop_map(Edit::Truncate),
    ]
}

fn apply(bytes: &mut Vec<u8>, edits: &[Edit]) {
    for e in edits {
        let n = bytes.len().max(1);
        match e {
            Edit::Replace(i, b) if !bytes.is_empty() => bytes[i % n] = *b,
            Edit::Insert(i, b) => bytes.insert(i % (bytes.len() + 1), *b),
            Edit::Delete(i) if !bytes.is_empty() => {
                bytes.remove(i % n);
            }
            Edit::Token(i, t) => {
                let at = i % (bytes.len() + 1);
                bytes.splice(at..at, t.bytes());
            }
            Edit::Truncate(i) => bytes.truncate(i % (bytes.len() + 1)),
            _ => {}
        }
    }
}

fn check_both(bytes: &[u8]) {
    if let Ok(l) = parse_session(bytes, "fuzz") {
        validate_session(&l.session, "fuzz").expect("accepted sessions pass the checks");
        for stop in &l.session.stops {
            assert!(stop.rail_mm.is_finite());
            for scan in &stop.scans {
                assert!(scan.angle_deg.iter().all(|a| a.is_finite()));
                assert!(scan.range_mm.iter().all(|r| !r.is_nan()));
                assert_eq!(scan.angle_deg.len(), scan.range_mm.len());
            }
        }
        // What was accepted writes and reads back the same.
        let again =
            parse_session(session_to_json(&l.session).as_bytes(), "again").expect("re-read");
        assert_eq!(again.session, l.session);
    }
    if let Ok(c) = parse_calibration(bytes, "fuzz") {
        validate_calibration(&c, "fuzz").expect("accepted calibrations pass the checks");
        assert!(
            c.direction
                .iter()
                .chain(&c.sphere_center_mm)
                .all(|x| x.is_finite())
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn files_fuzz_random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        check_both(&bytes);
    }

    #[test]
    fn files_fuzz_random_json_prefix_never_panics(tail in proptest::collection::vec(any::<u8>(), 0..100)) {
        let mut bytes = b"{\"format\":\"railcal-session\",\"version\":1,\"stops\":[".to_vec();
        bytes.extend(tail);
        check_both(&bytes);
    }

    #[test]
    fn files_fuzz_mutated_session_never_panics(edits in proptest::collection::vec(edit(), 1..6)) {
        let mut bytes = session_text().into_bytes();
        apply(&mut bytes, &edits);
        check_both(&bytes);
    }

    #[test]
    fn files_fuzz_mutated_calibration_never_panics(edits in proptest::collection::vec(edit(), 1..6)) {
        let mut bytes = CALIBRATION.as_bytes().to_vec();
        apply(&mut bytes, &edits);
        check_both(&bytes);
    }
}

/// Guards against a vacuous fuzz: the mutations must produce both accepted and rejected
/// files, for both formats.
#[test]
fn files_fuzz_mutations_reach_both_outcomes() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;
    let mut runner = TestRunner::deterministic();
    let strategy = proptest::collection::vec(edit(), 1..3);
    let (mut s_ok, mut s_err, mut c_ok, mut c_err) = (0, 0, 0, 0);
    for _ in 0..3000 {
        let edits = strategy.new_tree(&mut runner).unwrap().current();
        let mut s = session_text().into_bytes();
        apply(&mut s, &edits);
        match parse_session(&s, "f") {
            Ok(_) => s_ok += 1,
            Err(_) => s_err += 1,
        }
        let mut c = CALIBRATION.as_bytes().to_vec();
        apply(&mut c, &edits);
        match parse_calibration(&c, "f") {
            Ok(_) => c_ok += 1,
            Err(_) => c_err += 1,
        }
    }
    assert!(s_ok > 50 && s_err > 50, "session ok {s_ok}, err {s_err}");
    assert!(
        c_ok > 50 && c_err > 50,
        "calibration ok {c_ok}, err {c_err}"
    );
}
