//! Continuous sweeps end to end: the format's new fields (read, written, rejected), the
//! simulator, the joint solve with the time offset, and the CLI.
#![allow(clippy::unwrap_used)] // test helpers may panic on bad fixtures

use crate::common::cli::railcal;

use nalgebra::Vector3;
use serde_json::{Value, json};

use railcal::files::{self, FileError, parse_calibration, parse_session, session_to_json};
use railcal::model::{Motion, Session};
use railcal::pipeline::{self, CalibrateOptions};
use railcal::sim::Truth;
use railcal::sim::continuous::{ContinuousConfig, continuous_scenario, try_simulate_continuous};
use railcal::solver::continuous::{
    ContinuousOptions, ContinuousSolution, OffsetChoice, solve_continuous,
};
use railcal::solver::joint::JointOptions;

/// Noise-free recovery: angle of v (rad) and τ (s).
const EXACT_ANGLE_RAD: f64 = 1e-9;
const EXACT_OFFSET_S: f64 = 1e-9;

fn simulate(name: &str, seed: u64) -> (Session, Truth) {
    try_simulate_continuous(&continuous_scenario(name).unwrap(), seed).unwrap()
}

fn angle_rad(a: &Vector3<f64>, b: [f64; 3]) -> f64 {
    let b = Vector3::from(b);
    (a.dot(&b) / (a.norm() * b.norm())).clamp(-1.0, 1.0).acos()
}

/// The sphere found, then the continuous solve with `joint` options (radius 114 mm).
fn solve_with(session: &Session, joint: JointOptions) -> ContinuousSolution {
    let opts = CalibrateOptions::default();
    let detection = pipeline::find(session, 114.0, &opts).unwrap();
    let data = pipeline::continuous_data(session, &detection, None).unwrap();
    let co = ContinuousOptions {
        joint,
        offset: OffsetChoice::Estimate,
    };
    solve_continuous(&data, &co, &mut |_| {}).unwrap()
}

/// As `railcal solve` does it, with the session's noise model and `opts`.
fn solve_as_cli(session: &Session, opts: &CalibrateOptions) -> ContinuousSolution {
    let detection = pipeline::find(session, 114.0, opts).unwrap();
    let data = pipeline::continuous_data(session, &detection, None).unwrap();
    pipeline::solve_continuous(
        session,
        &data,
        114.0,
        opts,
        OffsetChoice::Estimate,
        None,
        &mut |_| {},
    )
    .unwrap()
}

fn solve_default(session: &Session) -> ContinuousSolution {
    solve_as_cli(session, &CalibrateOptions::default())
}

fn true_offset(truth: &Truth) -> f64 {
    truth.continuous.as_ref().unwrap().time_offset_s
}

#[test]
fn continuous_noise_free_sweep_recovers_v_and_the_offset_exactly() {
    let (session, truth) = simulate("continuous-noise-free", 3);
    for free_radius in [false, true] {
        let joint = JointOptions {
            free_radius,
            rail_toward: session.rail_toward,
            ..JointOptions::with_radius(114.0)
        };
        let sol = solve_with(&session, joint);
        let angle = angle_rad(&sol.solution.direction, truth.direction);
        let offset_err = (sol.time_offset.offset_s - true_offset(&truth)).abs();
        assert!(sol.time_offset.estimated);
        assert!(angle < EXACT_ANGLE_RAD, "{angle} < {EXACT_ANGLE_RAD}?");
        assert!(
            offset_err < EXACT_OFFSET_S,
            "{offset_err} < {EXACT_OFFSET_S}?"
        );
        let c = Vector3::from(truth.sphere_center_mm.unwrap());
        assert!((sol.solution.sphere_center_mm.coords - c).norm() < 1e-7);
        assert!((sol.solution.sphere_radius_mm - 114.0).abs() < 1e-7);
        assert!(sol.solution.rms_residual_mm < 1e-8);
    }
}

#[test]
fn continuous_noisy_sweeps_land_within_three_sigma() {
    let mut checked = 0;
    for name in ["continuous", "continuous-varied"] {
        for seed in 1..=4 {
            let (session, truth) = simulate(name, seed);
            let sol = solve_default(&session);
            let angle = angle_rad(&sol.solution.direction, truth.direction).to_degrees();
            let sigma = sol.solution.direction_sigma_deg;
            assert!(
                angle < 3.0 * sigma,
                "{name} {seed}: {angle}° < 3 × {sigma}°?"
            );
            let t = sol.time_offset;
            let sigma_t = t.uncertainty_s.unwrap();
            let err = (t.offset_s - true_offset(&truth)).abs();
            assert!(
                t.estimated && err < 3.0 * sigma_t,
                "{name} {seed}: {err} s < 3 × {sigma_t} s?"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 8);
}

#[test]
fn continuous_robust_loss_and_free_radius_hold_with_outliers() {
    // 2 % of the returns are outliers within ±25 mm of the true range (they reach the
    // sphere's band); Huber with the free radius still lands within 3σ.
    let mut cfg = continuous_scenario("continuous").unwrap();
    cfg.base.lidar.outlier_prob = 0.02;
    cfg.base.lidar.outlier_spread_mm = Some(25.0);
    let (session, truth) = try_simulate_continuous(&cfg, 21).unwrap();
    let opts = CalibrateOptions {
        loss: railcal::solver::joint::Loss::Huber { scale_mm: 2.0 },
        free_radius: true,
        ..CalibrateOptions::default()
    };
    let sol = solve_as_cli(&session, &opts);
    let angle = angle_rad(&sol.solution.direction, truth.direction).to_degrees();
    assert!(angle < 3.0 * sol.solution.direction_sigma_deg, "{angle}°");
    let t = sol.time_offset;
    let err = (t.offset_s - true_offset(&truth)).abs();
    assert!(err < 3.0 * t.uncertainty_s.unwrap(), "{err} s");
    let r_sigma = sol.solution.radius_sigma_mm.unwrap();
    assert!((sol.solution.sphere_radius_mm - 114.0).abs() < 3.0 * r_sigma);
}

/// A rig that can tell a 1 ms offset at 20 mm/s: a lidar with 0.36° steps and 0.3 mm
/// range noise, four passes.
fn precise_rig() -> ContinuousConfig {
    let mut cfg = continuous_scenario("continuous").unwrap();
    cfg.base.lidar.angle_step_deg = 0.36;
    cfg.base.lidar.beam_half_angle_deg = 0.3 * 0.36;
    cfg.base.lidar.noise.sigma_mm = 0.3;
    cfg.sweep.passes = 4;
    cfg
}

#[test]
fn continuous_20_ms_at_20_mm_s_is_recovered_to_better_than_1_ms() {
    let cfg = precise_rig();
    assert_eq!(
        (cfg.sweep.time_offset_s, cfg.sweep.feeds_mm_s[0]),
        (0.020, 20.0)
    );
    let (session, truth) = try_simulate_continuous(&cfg, 11).unwrap();
    let opts = CalibrateOptions {
        noise_mm: 0.3,
        ..CalibrateOptions::default()
    };
    let sol = solve_as_cli(&session, &opts);
    let t = sol.time_offset;
    let sigma = t.uncertainty_s.unwrap();
    let err = (t.offset_s - true_offset(&truth)).abs();
    assert!(err < 3.0 * sigma, "{err} s < 3 × {sigma} s?");
    assert!(err < 1e-3, "{err} s < 1 ms?");
    assert!(sigma < 1e-3, "σ {sigma} s < 1 ms?");
}

#[test]
fn continuous_one_pass_at_one_speed_holds_the_offset_at_zero_and_warns() {
    let (session, truth) = simulate("continuous-one-pass", 2);
    let sol = solve_default(&session);
    assert!(!sol.time_offset.estimated);
    assert_eq!(sol.time_offset.offset_s, 0.0);
    assert_eq!(sol.time_offset.uncertainty_s, None);
    let warned = sol
        .solution
        .warnings
        .iter()
        .any(|w| w.to_string().contains("time offset is not determined"));
    assert!(warned, "{:?}", sol.solution.warnings);
    // v is still calibrated (the offset only moves the centre along v).
    let angle = angle_rad(&sol.solution.direction, truth.direction).to_degrees();
    assert!(angle < 3.0 * sol.solution.direction_sigma_deg, "{angle}°");
    let calib = sol.to_calibration();
    let text = files::calibration_to_json(&calib);
    assert!(text.contains("\"time_offset_estimated\": false"), "{text}");
    assert!(!text.contains("time_offset_uncertainty_s"), "{text}");
}

#[test]
fn continuous_session_and_calibration_round_trip() {
    let (session, _) = simulate("continuous", 1);
    let text = session_to_json(&session);
    assert!(text.contains("\"motion\": \"continuous\""));
    let back = parse_session(text.as_bytes(), "c.json").unwrap();
    assert_eq!(back.session, session);
    assert_eq!(session_to_json(&back.session), text);
    // Stop-and-go sessions carry none of the new fields.
    let (plain, _) = railcal::sim::simulate(&railcal::sim::scenario("paper-like").unwrap(), 1);
    let plain_text = session_to_json(&plain);
    for field in ["motion", "rail_track", "t_s"] {
        assert!(!plain_text.contains(field), "{field}");
    }
    assert_eq!(plain.motion, Motion::StopAndGo);
    // A calibration with an estimated offset.
    let sol = solve_default(&session);
    let calib = sol.to_calibration();
    let json = files::calibration_to_json(&calib);
    let read = parse_calibration(json.as_bytes(), "k.json").unwrap();
    assert_eq!(read.time_offset, calib.time_offset);
    assert!(read.time_offset.unwrap().estimated);
}

/// A small valid continuous session: one stop, three returns, a track of three reports.
fn base() -> Value {
    json!({
        "format": "railcal-session",
        "version": 1,
        "sphere_radius_mm": 114.0,
        "motion": "continuous",
        "rail_track": {"t_s": [0.0, 0.05, 0.1], "rail_mm": [0.0, 1.0, 2.0]},
        "stops": [{
            "rail_mm": 0.0,
            "scans": [{"angle_deg": [0.0, 0.72, 1.44], "range_mm": [800.0, 801.0, 0.0],
                       "t_s": [0.001, 0.0012, 0.0014]}]
        }]
    })
}

fn parse(v: &Value) -> Result<railcal::files::LoadedSession, FileError> {
    parse_session(v.to_string().as_bytes(), "sweep.json")
}

fn rejected(v: &Value, path: &str, needle: &str) {
    let e = parse(v).unwrap_err();
    assert_eq!(e.json_path(), Some(path), "{e}");
    assert!(
        e.to_string().starts_with(&format!("sweep.json: {path}: ")),
        "{e}"
    );
    assert!(e.to_string().contains(needle), "{e} should say {needle:?}");
}

#[test]
fn continuous_bad_times_and_tracks_are_rejected_naming_the_field() {
    assert_eq!(parse(&base()).unwrap().session.motion, Motion::Continuous);
    let cases: Vec<(&str, Value, &str, &str)> = vec![
        (
            "/stops/0/scans/0/t_s",
            json!([0.001, 0.002]),
            "stops[0].scans[0].t_s",
            "has 2 values but angle_deg has 3",
        ),
        (
            "/stops/0/scans/0/t_s",
            json!([0.003, 0.002, 0.004]),
            "stops[0].scans[0].t_s[1]",
            "must not decrease",
        ),
        (
            "/stops/0/scans/0/t_s",
            json!([0.001, "x", 0.004]),
            "stops[0].scans[0].t_s[1]",
            "expected a number",
        ),
        (
            "/rail_track/t_s",
            json!([0.0, 0.0, 0.1]),
            "rail_track.t_s[1]",
            "strictly increasing",
        ),
        (
            "/rail_track/t_s",
            json!([0.0, 0.06, 0.05]),
            "rail_track.t_s[2]",
            "strictly increasing",
        ),
        (
            "/rail_track",
            json!({"t_s": [0.0], "rail_mm": [0.0]}),
            "rail_track.t_s",
            "at least two",
        ),
        (
            "/rail_track",
            json!({"t_s": [0.0, 0.1], "rail_mm": [0.0]}),
            "rail_track",
            "must be parallel",
        ),
        (
            "/rail_track",
            json!({"t_s": [5.0, 6.0], "rail_mm": [0.0, 1.0]}),
            "rail_track.t_s",
            "covers 5 s to 6 s",
        ),
        (
            "/rail_track",
            json!({"rail_mm": [0.0, 1.0]}),
            "rail_track.t_s",
            "missing",
        ),
        (
            "/rail_track",
            json!([0.0, 1.0]),
            "rail_track",
            "expected an object",
        ),
        (
            "/motion",
            json!("sweeping"),
            "motion",
            "expected \"stop-and-go\" or \"continuous\"",
        ),
    ];
    for (pointer, value, path, needle) in cases {
        let mut v = base();
        *v.pointer_mut(pointer).unwrap() = value;
        rejected(&v, path, needle);
    }
    let mut v = base();
    v.as_object_mut().unwrap().remove("rail_track");
    rejected(&v, "rail_track", "missing: a continuous session needs");
    let mut v = base();
    v.pointer_mut("/stops/0/scans/0")
        .unwrap()
        .as_object_mut()
        .unwrap()
        .remove("t_s");
    rejected(
        &v,
        "stops[0].scans[0].t_s",
        "missing: every scan of a continuous session",
    );
    // Stop-and-go with neither field is fine; with times it keeps them.
    let mut v = base();
    v.as_object_mut().unwrap().remove("motion");
    v.as_object_mut().unwrap().remove("rail_track");
    let s = parse(&v).unwrap().session;
    assert_eq!(s.motion, Motion::StopAndGo);
    assert!(s.stops[0].scans[0].t_s.is_some());
}

#[test]
fn continuous_bad_calibration_offsets_are_rejected_naming_the_field() {
    let (session, _) = simulate("continuous", 1);
    let text = files::calibration_to_json(&solve_default(&session).to_calibration());
    let good: Value = serde_json::from_str(&text).unwrap();
    let mut v = good.clone();
    v.as_object_mut()
        .unwrap()
        .remove("time_offset_uncertainty_s");
    let e = parse_calibration(v.to_string().as_bytes(), "k.json").unwrap_err();
    assert_eq!(e.json_path(), Some("time_offset_uncertainty_s"), "{e}");
    let mut v = good.clone();
    v["time_offset_s"] = json!("late");
    let e = parse_calibration(v.to_string().as_bytes(), "k.json").unwrap_err();
    assert_eq!(e.json_path(), Some("time_offset_s"), "{e}");
    let mut v = good;
    v.as_object_mut().unwrap().remove("time_offset_estimated");
    let e = parse_calibration(v.to_string().as_bytes(), "k.json").unwrap_err();
    assert_eq!(e.json_path(), Some("time_offset_estimated"), "{e}");
}

#[test]
fn continuous_cli_simulate_solve_and_inspect() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("sweep.json");
    let truth = dir.path().join("truth.json");
    let calib = dir.path().join("calib.json");
    let (s, t) = (session.to_str().unwrap(), truth.to_str().unwrap());
    let (code, out, err) = railcal(&[
        "simulate",
        "--scenario",
        "continuous",
        "--seed",
        "5",
        "--out",
        s,
        "--truth",
        t,
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("172 stops"), "{out}");
    let truth_json: Value =
        serde_json::from_str(&std::fs::read_to_string(&truth).unwrap()).unwrap();
    assert_eq!(truth_json["continuous"]["time_offset_s"], json!(0.02));
    let (code, out, err) = railcal(&["solve", s, "--out", calib.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("time offset τ          +"), "{out}");
    assert!(out.contains("ms (estimated"), "{out}");
    let written = files::read_calibration(&calib).unwrap();
    let offset = written.time_offset.unwrap();
    assert!(
        offset.estimated && (offset.offset_s - 0.02).abs() < 3.0 * offset.uncertainty_s.unwrap()
    );
    let (code, out, _) = railcal(&["inspect", s]);
    assert_eq!(code, 0);
    assert!(out.contains("motion         continuous: "), "{out}");
    let (code, _, err) = railcal(&["solve", s, "--method", "paper"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("the paper's method fits one circle per stop"),
        "{err}"
    );
    // A bad track: exit 2, the file and the field named.
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&session).unwrap()).unwrap();
    v["rail_track"]["t_s"][3] = json!(-1.0);
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, v.to_string()).unwrap();
    let (code, _, err) = railcal(&["solve", bad.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("bad.json: rail_track.t_s[3]: "), "{err}");
}

/// The sweep planner's prediction against a Monte Carlo of the continuous solver (fresh
/// sweeps through sphere finding and `solve_continuous`, the lidar following the reports
/// exactly, which the bound assumes; 200 draws; about a minute):
/// `cargo test --test suite continuous::the_sweep_planner_predicts -- --ignored --nocapture`
#[test]
#[ignore]
fn the_sweep_planner_predicts_the_continuous_solvers_spread() {
    use railcal::solver::sweep_planner::predict_sweep;
    let mut cfg = continuous_scenario("continuous").unwrap();
    cfg.sweep.exact_track = true;
    let p = predict_sweep(&cfg).unwrap();
    let sigma_t = p.time_offset_sigma_s.unwrap();
    let (mut v2, mut t2, draws) = (0.0, 0.0, 200);
    for seed in 1..=draws {
        let (session, truth) = try_simulate_continuous(&cfg, seed).unwrap();
        let sol = solve_default(&session);
        v2 += angle_rad(&sol.solution.direction, truth.direction)
            .to_degrees()
            .powi(2);
        t2 += (sol.time_offset.offset_s - true_offset(&truth)).powi(2);
    }
    let (v, t) = ((v2 / draws as f64).sqrt(), (t2 / draws as f64).sqrt());
    eprintln!(
        "predicted σ(v) {:.4}°, σ(τ) {:.3} ms; Monte Carlo RMS {v:.4}° ({:.3}×), {:.3} ms ({:.3}×)",
        p.direction_sigma_deg,
        1e3 * sigma_t,
        v / p.direction_sigma_deg,
        1e3 * t,
        t / sigma_t
    );
    // 200 draws estimate an RMS to about 5 %; the solver reaches the bound within ~1.1×.
    let rv = v / p.direction_sigma_deg;
    let rt = t / sigma_t;
    assert!((0.85..1.25).contains(&rv), "v: {rv}× the prediction");
    assert!((0.85..1.3).contains(&rt), "τ: {rt}× the prediction");
}
