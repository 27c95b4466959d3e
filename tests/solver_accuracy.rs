//! Monte-Carlo accuracy of the solvers against the Cramér-Rao bound on the paper-like
//! scenario. Ignored by default (slow in debug); run with
//! `cargo test --release --test solver_accuracy -- --ignored --nocapture`.

use nalgebra::Vector3;
use railcal::solver::noise::RangeNoise;
use railcal::solver::{StopPoints, crlb, joint};
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;

#[path = "common/synth.rs"]
mod synth;
use synth::{Scene, angle_between};

struct Figures {
    joint_rms_deg: f64,
    crlb_rms_deg: f64,
    reported_sigma_rms_deg: f64,
    second_order_rms_deg: f64,
    paper_rms_deg: f64,
    nominal_deg: f64,
}

fn run(draws: usize, seed: u64) -> Figures {
    let mut scene = Scene::paper_like();
    let env = |k: &str, d: f64| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let noise = RangeNoise {
        sigma_mm: 0.8,
        grazing_floor: env("FLOOR", 0.2),
        quantisation_mm: env("QUANT", 0.25),
    };
    scene.noise = Some(noise);
    let residual = match std::env::var("RESIDUAL").as_deref() {
        Ok("first") => joint::ResidualModel::FirstOrder,
        Ok("second") => joint::ResidualModel::SecondOrder,
        _ => joint::ResidualModel::AlongBeam,
    };
    let opts = joint::JointOptions {
        noise: Some(noise),
        residual,
        ..joint::JointOptions::with_radius(114.0)
    };
    let (mut sum_sq, mut bound_sq, mut sigma_sq, mut second_sq) = (0.0, 0.0, 0.0, 0.0);
    let mut paper_sq = 0.0;
    for i in 0..draws {
        let s = seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
        let stops: Vec<StopPoints> = scene.scan(&mut ChaCha20Rng::seed_from_u64(s));
        let clean = scene.scan_noise_free(&mut ChaCha20Rng::seed_from_u64(s));
        let b = crlb::direction_bound_deg(
            &scene.center_mm,
            &scene.direction,
            scene.radius_mm,
            &clean,
            &noise,
            false,
        );
        let truth = railcal::solver::geometry::RailSphere {
            center_mm: scene.center_mm,
            direction: scene.direction,
            radius_mm: scene.radius_mm,
        };
        let b2 = crlb::direction_sigma_deg(
            &clean,
            &truth,
            &noise,
            railcal::solver::geometry::ResidualModel::SecondOrder,
            false,
        );
        second_sq += b2 * b2;
        let sol = joint::solve(&stops, &opts).expect("joint");
        let paper = railcal::solver::paper::solve(
            &stops,
            &railcal::solver::paper::PaperOptions::with_radius(114.0),
        )
        .expect("paper");
        paper_sq += angle_between(&paper.direction, &scene.direction)
            .to_degrees()
            .powi(2);
        let e = angle_between(&sol.direction, &scene.direction).to_degrees();
        sum_sq += e * e;
        bound_sq += b * b;
        sigma_sq += sol.direction_sigma_deg.powi(2);
    }
    let n = draws as f64;
    Figures {
        joint_rms_deg: (sum_sq / n).sqrt(),
        crlb_rms_deg: (bound_sq / n).sqrt(),
        reported_sigma_rms_deg: (sigma_sq / n).sqrt(),
        second_order_rms_deg: (second_sq / n).sqrt(),
        paper_rms_deg: (paper_sq / n).sqrt(),
        nominal_deg: angle_between(&Vector3::z(), &scene.direction).to_degrees(),
    }
}

#[test]
#[ignore = "Monte Carlo: run in release with --ignored"]
fn paper_like_joint_is_near_the_cramer_rao_bound() {
    let f = run(
        std::env::var("DRAWS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(1000),
        1,
    );
    println!(
        "joint RMS {:.5}°, CRLB {:.5}°, ratio {:.3}, reported σ {:.5}°, second-order bound {:.5}°",
        f.joint_rms_deg,
        f.crlb_rms_deg,
        f.joint_rms_deg / f.crlb_rms_deg,
        f.reported_sigma_rms_deg,
        f.second_order_rms_deg
    );
    println!(
        "paper RMS {:.5}° ({:.2}x CRLB); v = (0,0,1) is {:.3}° off",
        f.paper_rms_deg,
        f.paper_rms_deg / f.crlb_rms_deg,
        f.nominal_deg
    );
    assert!(f.joint_rms_deg < 1.05 * f.crlb_rms_deg);
}

#[test]
#[ignore = "timing: run in release with --ignored"]
fn paper_like_joint_solve_timing() {
    let scene = Scene::paper_like();
    let stops = scene.scan(&mut ChaCha20Rng::seed_from_u64(3));
    let points: usize = stops.iter().map(|s| s.points_mm.len()).sum();
    for (name, noise) in [
        ("noise model", Some(RangeNoise::default())),
        ("unweighted", None),
    ] {
        let opts = joint::JointOptions {
            noise,
            ..joint::JointOptions::with_radius(114.0)
        };
        let mut times = Vec::new();
        let mut iterations = 0;
        for _ in 0..200 {
            let t = std::time::Instant::now();
            let sol = joint::solve(&stops, &opts).expect("joint");
            times.push(t.elapsed().as_secs_f64());
            iterations = sol.iterations.len() - 1;
        }
        times.sort_by(f64::total_cmp);
        let median_ms = times[times.len() / 2] * 1e3;
        println!(
            "joint ({name}): {points} points, {iterations} iterations, median {median_ms:.3} ms"
        );
        assert!(median_ms < 1.0, "{median_ms} ms < 1 ms?");
    }
    let opts = railcal::solver::paper::PaperOptions::with_radius(114.0);
    let t = std::time::Instant::now();
    let sol = railcal::solver::paper::solve(&stops, &opts).expect("paper");
    println!(
        "paper: {} iterations, {:.3} ms",
        sol.iterations.len() - 1,
        t.elapsed().as_secs_f64() * 1e3
    );
}

#[test]
#[ignore = "diagnostics"]
fn paper_like_joint_trace() {
    let scene = Scene::paper_like();
    let stops = scene.scan(&mut ChaCha20Rng::seed_from_u64(3));
    let t = std::time::Instant::now();
    for _ in 0..100 {
        railcal::solver::initial::closed_form(
            &stops,
            Some(114.0),
            railcal::model::RailToward::PlusZ,
        )
        .expect("cf");
    }
    println!("closed form {:.3} ms", t.elapsed().as_secs_f64() * 10.0);
    let residual = match std::env::var("RESIDUAL").as_deref() {
        Ok("first") => joint::ResidualModel::FirstOrder,
        Ok("second") => joint::ResidualModel::SecondOrder,
        _ => joint::ResidualModel::AlongBeam,
    };
    let opts = joint::JointOptions {
        noise: Some(RangeNoise::default()),
        residual,
        ..joint::JointOptions::with_radius(114.0)
    };
    let sol = joint::solve(&stops, &opts).expect("joint");
    for r in &sol.iterations {
        println!("{} {:.9} {:?}", r.m, r.mean_abs_residual_mm, r.direction);
    }
    println!("{:?}", sol.termination);
}
