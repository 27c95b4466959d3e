//! Diagnostics on simulated sessions: clean ones pass, each simulated fault is flagged, and
//! noise-free faults are recovered exactly.
#![allow(clippy::unwrap_used)] // test helpers may panic on bad fixtures

use nalgebra::Vector2;
use railcal::sim::{RailPath, SimConfig, scenario, simulate};
use railcal::solver::diagnostics::{self, DiagnosticOptions, Diagnostics, Verdict};
use railcal::solver::joint::{self, JointOptions};
use railcal::solver::noise::RangeNoise;
use railcal::solver::sphere_find::{FindOptions, find_sphere};
use railcal::solver::{Solution, StopPoints};

/// Noise-free data recover an injected fault to this, relative.
const EXACT_REL: f64 = 1e-6;

/// Simulate, find the sphere, solve with the CLI's defaults.
fn solve(cfg: &SimConfig, seed: u64) -> (Vec<StopPoints>, Solution, DiagnosticOptions) {
    solve_weighted(cfg, seed, Some(RangeNoise::default()))
}

/// The same with the solver's noise model `weights` (`None`: unit weights).
fn solve_weighted(
    cfg: &SimConfig,
    seed: u64,
    weights: Option<RangeNoise>,
) -> (Vec<StopPoints>, Solution, DiagnosticOptions) {
    let (session, _) = simulate(cfg, seed);
    let radius = session.sphere_radius_mm.unwrap();
    let noise = RangeNoise::default();
    let find = FindOptions {
        noise,
        ..FindOptions::default()
    };
    let det = find_sphere(&session.stops, radius, session.rail_toward, &find).unwrap();
    let stops = det.stop_points();
    let opts = JointOptions {
        noise: weights,
        rail_toward: session.rail_toward,
        ..JointOptions::with_radius(radius)
    };
    let sol = joint::solve(&stops, &opts).unwrap();
    (stops, sol, DiagnosticOptions::new(opts))
}

fn diagnose(cfg: &SimConfig, seed: u64) -> Diagnostics {
    let (stops, sol, opts) = solve(cfg, seed);
    diagnostics::run_all(&stops, &sol, &opts)
}

#[test]
fn clean_sessions_pass_every_check() {
    // False-alarm check: 20 clean paper-like sessions, 7 checks each.
    let cfg = scenario("paper-like").unwrap();
    let seeds = 100..120u64;
    let mut warns = [0usize; 7];
    for seed in seeds.clone() {
        let d = diagnose(&cfg, seed);
        for (i, s) in d.summaries().iter().enumerate() {
            let v = s
                .verdict
                .unwrap_or_else(|| panic!("seed {seed} {}: {}", s.name, s.reason));
            assert_ne!(v, Verdict::Fail, "seed {seed} {}: {}", s.name, s.reason);
            if v == Verdict::Warn {
                warns[i] += 1;
            }
        }
    }
    for (i, w) in warns.iter().enumerate() {
        assert!(*w <= 1, "check {i} warned in {w} of 20 clean sessions");
    }
    assert!(warns.iter().sum::<usize>() <= 3, "{warns:?}");
}

#[test]
fn a_one_percent_rail_scale_error_fails_the_scale_check() {
    let cfg = scenario("rail-scale").unwrap();
    for seed in [1, 2, 3] {
        let d = diagnose(&cfg, seed);
        let s = d.rail_scale.as_ref().unwrap();
        assert_eq!(s.verdict, Verdict::Fail, "seed {seed}: {}", s.reason);
        assert!(s.sigmas >= 5.0, "seed {seed}: {}", s.reason);
        assert!(
            (s.scale - 1.01).abs() < 3.0 * s.sigma,
            "seed {seed}: {} ± {}",
            s.scale,
            s.sigma
        );
        assert!(s.reason.contains("steps/mm"), "{}", s.reason);
        assert_eq!(s.per_stop.len(), 35);
    }
}

#[test]
fn a_bowed_rail_is_flagged_by_the_straightness_check() {
    let cfg = scenario("bowed-rail").unwrap();
    // The injected bow's in-plane part (the bow direction is x made ⟂ v).
    let v = cfg.unit_direction().unwrap();
    let w = Vector2::new(1.0 - v[0] * v[0], -v[0] * v[1]) / (1.0 - v[0] * v[0]).sqrt();
    let truth = w * cfg.rail_error.bow_mm;
    for seed in [1, 2, 3] {
        let d = diagnose(&cfg, seed);
        let s = d.straightness.as_ref().unwrap();
        assert_ne!(s.verdict, Verdict::Ok, "seed {seed}: {}", s.reason);
        assert!(s.bow_sigmas >= 3.0, "seed {seed}: {}", s.reason);
        let err = (s.bow_mm - truth).norm();
        assert!(
            err < 3.0 * s.bow_sigma_mm.max(0.1),
            "seed {seed}: bow {:?} vs {truth:?}",
            s.bow_mm
        );
        assert_eq!(s.per_stop.len(), 35);
    }
}

#[test]
fn a_two_mm_range_bias_fails_the_bias_check() {
    let cfg = scenario("range-bias").unwrap();
    for seed in [1, 2, 3] {
        let d = diagnose(&cfg, seed);
        let b = d.range_bias.as_ref().unwrap();
        assert_eq!(b.verdict, Verdict::Fail, "seed {seed}: {}", b.reason);
        assert!(
            (b.bias_mm - 2.0).abs() < 3.0 * b.sigma_mm,
            "seed {seed}: {} ± {}",
            b.bias_mm,
            b.sigma_mm
        );
        assert!(!b.per_stop.is_empty());
        for s in &b.per_stop {
            assert!(s.fitted_radius_mm > 0.0 && s.sigma_mm > 0.0);
        }
    }
}

#[test]
fn a_wrongly_labelled_ball_fails_the_radius_check() {
    let cfg = scenario("wrong-label").unwrap();
    for seed in [1, 2] {
        let d = diagnose(&cfg, seed);
        let r = d.radius.as_ref().unwrap();
        assert_eq!(r.verdict, Verdict::Fail, "seed {seed}: {}", r.reason);
        assert_eq!(r.stated_mm, 114.0);
        assert!(
            (r.estimated_mm - 116.5).abs() < 3.0 * r.sigma_mm,
            "seed {seed}: {} ± {}",
            r.estimated_mm,
            r.sigma_mm
        );
        assert_eq!(d.worst(), Verdict::Fail);
    }
}

#[test]
fn a_displaced_stop_is_found_by_leaving_it_out() {
    // A stop whose scans were taken 3 mm off (a slipped carriage): its points shifted.
    let cfg = scenario("paper-like").unwrap();
    let (mut stops, _, opts) = solve(&cfg, 5);
    let bad = 6;
    for p in &mut stops[bad].points_mm {
        p.x += 3.0;
    }
    let sol = joint::solve(&stops, &opts.joint).unwrap();
    let l = diagnostics::leave_one_out(&stops, &sol, &opts).unwrap();
    assert_ne!(l.verdict, Verdict::Ok, "{}", l.reason);
    assert_eq!(l.worst_stop_index, bad, "{}", l.reason);
    let flagged: Vec<usize> = l
        .stops
        .iter()
        .filter(|s| s.influential)
        .map(|s| s.stop_index)
        .collect();
    assert_eq!(flagged, vec![bad]);
}

#[test]
fn noise_free_faults_are_recovered_exactly() {
    // Unit weights: with the noise model, grazing beams' second-order residuals carry an
    // expected offset that noise-free data do not have (the bias lands at 1.86 mm).
    let solve = |cfg: &SimConfig, seed| solve_weighted(cfg, seed, None);
    let cfg = scenario("rail-scale").unwrap().noise_free();
    let (stops, sol, opts) = solve(&cfg, 1);
    let s = diagnostics::rail_scale(&stops, &sol, &opts).unwrap();
    assert!((s.scale / 1.01 - 1.0).abs() < EXACT_REL, "{}", s.scale);

    let mut cfg = scenario("noise-free").unwrap();
    cfg.lidar.range_bias_mm = 2.0;
    let (stops, sol, opts) = solve(&cfg, 1);
    let b = diagnostics::range_bias(&stops, &sol, &opts).unwrap();
    assert!((b.bias_mm / 2.0 - 1.0).abs() < EXACT_REL, "{}", b.bias_mm);

    let cfg = scenario("wrong-label").unwrap().noise_free();
    let (stops, sol, opts) = solve(&cfg, 1);
    let r = diagnostics::radius_check(&stops, &sol, &opts).unwrap();
    assert!(
        (r.estimated_mm / 116.5 - 1.0).abs() < EXACT_REL,
        "{}",
        r.estimated_mm
    );

    let cfg = scenario("bowed-rail").unwrap().noise_free();
    let v = cfg.unit_direction().unwrap();
    let path = RailPath::new(&cfg, v);
    assert!((path.lateral_mm(85.0) - 1.0).abs() < 1e-12);
    let (stops, sol, opts) = solve(&cfg, 1);
    let st = diagnostics::rail_straightness(&stops, &sol, &opts).unwrap();
    let w = Vector2::new(1.0 - v[0] * v[0], -v[0] * v[1]) / (1.0 - v[0] * v[0]).sqrt();
    let err = (st.bow_mm - w).norm();
    assert!(err < EXACT_REL, "bow {:?} vs {w:?}", st.bow_mm);
}

#[test]
fn cancelled_and_tiny_sessions_are_errors_not_panics() {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    let cfg = scenario("paper-like").unwrap();
    let (stops, sol, mut opts) = solve(&cfg, 2);
    let few: Vec<StopPoints> = stops[..3].to_vec();
    let d = diagnostics::run_all(&few, &sol, &opts);
    assert!(d.leave_one_out.is_err() && d.split_odd_even.is_err());
    assert!(d.summaries().iter().any(|s| s.verdict.is_none()));
    opts.joint.cancel = Some(Arc::new(AtomicBool::new(true)));
    let mut seen = Vec::new();
    let d = diagnostics::run_all_with_progress(&stops, &sol, &opts, &mut |name, done, total| {
        seen.push((name.to_owned(), done, total));
    });
    assert!(matches!(
        d.leave_one_out,
        Err(diagnostics::DiagnosticError::Cancelled)
    ));
    assert_eq!(seen.len(), 8);
    assert_eq!(seen.last().unwrap().1, 7);
}

/// The false-alarm rates quoted in the README:
/// `cargo test --release --test suite diagnostics:: -- --ignored --nocapture`.
#[test]
#[ignore]
fn false_alarm_rates() {
    for name in [
        "paper-like",
        "rail-scale",
        "bowed-rail",
        "range-bias",
        "wrong-label",
    ] {
        let cfg = scenario(name).unwrap();
        let n = if name == "paper-like" { 200 } else { 20 };
        let mut counts = [[0usize; 3]; 7];
        let mut names = Vec::new();
        for seed in 0..n {
            let d = diagnose(&cfg, 5000 + seed);
            names = d.summaries().iter().map(|s| s.name).collect();
            for (i, s) in d.summaries().iter().enumerate() {
                if let Some(v) = s.verdict {
                    counts[i][v as usize] += 1;
                }
            }
        }
        println!("{name} ({n} seeds): [ok, warn, fail]");
        for (c, s) in counts.iter().zip(&names) {
            println!("  {s:<26} {c:?}");
        }
    }
}

/// A continuous sweep of a named scenario, its found sphere returns and the continuous
/// solve; `edit` changes the session before it is solved.
fn sweep(
    scenario: &str,
    seed: u64,
    edit: impl FnOnce(&mut railcal::model::Session),
) -> (
    railcal::solver::continuous::ContinuousData,
    railcal::solver::continuous::ContinuousSolution,
    DiagnosticOptions,
) {
    use railcal::pipeline::{self, CalibrateOptions};
    use railcal::sim::continuous::{continuous_scenario, try_simulate_continuous};
    use railcal::solver::continuous::OffsetChoice;
    let mut cfg = continuous_scenario(scenario).unwrap();
    if scenario == "continuous-varied" {
        // Each feed there and back, as `railcal capture --sweep-feed F1,F2` sweeps.
        cfg.sweep.feeds_mm_s = vec![10.0, 10.0, 30.0, 30.0];
        cfg.sweep.passes = 4;
    }
    let (mut session, _) = try_simulate_continuous(&cfg, seed).unwrap();
    edit(&mut session);
    let radius = session.sphere_radius_mm.unwrap();
    let opts = CalibrateOptions::default();
    let det = pipeline::find(&session, radius, &opts).unwrap();
    let data = pipeline::continuous_data(&session, &det, None).unwrap();
    let sol = pipeline::solve_continuous(
        &session,
        &data,
        radius,
        &opts,
        OffsetChoice::Estimate,
        None,
        &mut |_| {},
    )
    .unwrap();
    let joint = pipeline::joint_options(&session, radius, &opts, None);
    (data, sol, DiagnosticOptions::new(joint))
}

/// Reports read `mm` long while the rail moves back (backlash).
fn backlash(s: &mut railcal::model::Session, mm: f64) {
    let track = s.rail_track.as_mut().unwrap();
    let x = track.rail_mm.clone();
    for k in 1..x.len() {
        if x[k] < x[k - 1] - 1e-6 {
            track.rail_mm[k] += mm;
        }
    }
}

#[test]
fn a_clean_sweep_passes_its_checks_and_says_which_do_not_apply() {
    let (data, sol, opts) = sweep("continuous-varied", 3, |_| {});
    let d = diagnostics::run_sweep(&data, &sol, &opts, &mut |_, _, _| {});
    for s in d.summaries() {
        eprintln!("{:<26} {:<40} {:?}", s.name, s.value, s.verdict);
    }
    assert_eq!(d.split_odd_even.as_ref().unwrap().verdict, Verdict::Ok);
    assert_eq!(d.split_lower_upper.as_ref().unwrap().verdict, Verdict::Ok);
    let o = d.offset_by_speed.as_ref().unwrap().as_ref().unwrap();
    assert_eq!(o.verdict, Verdict::Ok, "{}", o.reason);
    assert!(
        o.speeds_mm_s[1] > 2.0 * o.speeds_mm_s[0],
        "{:?}",
        o.speeds_mm_s
    );
    assert_eq!(d.radius.as_ref().unwrap().verdict, Verdict::Ok);
    // The stop-and-go checks say why they do not run.
    assert!(matches!(
        d.straightness,
        Err(diagnostics::DiagnosticError::NotApplicable(_))
    ));
    assert_eq!(d.worst(), Verdict::Ok);
    // At one speed, backlash and latency cannot be told apart, and the check says so.
    let (data, sol, opts) = sweep("continuous", 3, |_| {});
    let d = diagnostics::run_sweep(&data, &sol, &opts, &mut |_, _, _| {});
    let e = d
        .offset_by_speed
        .as_ref()
        .unwrap()
        .as_ref()
        .unwrap_err()
        .to_string();
    assert!(e.contains("one speed") && e.contains("--sweep-feed"), "{e}");
}

#[test]
fn backlash_and_a_wrong_radius_are_flagged_on_a_sweep() {
    let (data, sol, opts) = sweep("continuous-varied", 3, |s| backlash(s, 2.0));
    let d = diagnostics::run_sweep(&data, &sol, &opts, &mut |_, _, _| {});
    let o = d.offset_by_speed.as_ref().unwrap().as_ref().unwrap();
    eprintln!(
        "backlash 2 mm: {:+.3} ± {:.3} mm, {}",
        o.backlash_mm, o.backlash_sigma_mm, o.reason
    );
    assert_eq!(o.verdict, Verdict::Fail, "{}", o.reason);
    assert!(
        (o.backlash_mm - 2.0).abs() < 4.0 * o.backlash_sigma_mm,
        "{} ± {}",
        o.backlash_mm,
        o.backlash_sigma_mm
    );
    // The session states 118 mm for the 114 mm ball.
    let (data, sol, opts) = sweep("continuous", 3, |s| s.sphere_radius_mm = Some(118.0));
    let d = diagnostics::run_sweep(&data, &sol, &opts, &mut |_, _, _| {});
    let r = d.radius.as_ref().unwrap();
    assert_eq!(r.verdict, Verdict::Fail, "{}", r.reason);
}
