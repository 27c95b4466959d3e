//! Monte-Carlo accuracy on the paper-like scenario (r = 114 mm, 35 stops 5 mm apart
//! straddling the centre ~500 mm away, v ≈ 5.8° from the scan normal, σ₀ = 0.8 mm with the
//! grazing floor 0.2, 0.25 mm quantisation, 0.72° step): RMS angle error of v for the joint
//! method (known and free radius), the paper's method and v = (0, 0, 1), against the
//! Cramér-Rao bound. Ignored by default; run with
//! `cargo test --release --test suite solver_accuracy:: -- --ignored --nocapture`
//! (`DRAWS=n` sets the number of noise draws, default 1000; `RESIDUAL=first|second|along`
//! picks the joint method's residual model).

use nalgebra::Vector3;
use railcal::solver::geometry::{RailSphere, ResidualModel};
use railcal::solver::noise::RangeNoise;
use railcal::solver::paper::{self, PaperOptions};
use railcal::solver::{crlb, joint};
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;

use railcal::sim::synth;
use railcal::solver::StopPoints;
use synth::{Scene, angle_between};

#[derive(Default)]
struct Rms {
    sum_sq: f64,
    n: usize,
}

impl Rms {
    fn add(&mut self, x: f64) {
        self.sum_sq += x * x;
        self.n += 1;
    }
    fn get(&self) -> f64 {
        (self.sum_sq / self.n.max(1) as f64).sqrt()
    }
}

fn env_usize(key: &str, default: usize) -> usize {
    std::env::var(key)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
#[ignore = "Monte Carlo: run in release with --ignored"]
fn paper_like_joint_is_near_the_cramer_rao_bound() {
    let scene = Scene::paper_like();
    let noise = RangeNoise::default();
    let truth = RailSphere {
        center_mm: scene.center_mm,
        direction: scene.direction,
        radius_mm: scene.radius_mm,
    };
    let residual = match std::env::var("RESIDUAL").as_deref() {
        Ok("first") => ResidualModel::FirstOrder,
        Ok("second") => ResidualModel::SecondOrder,
        _ => ResidualModel::AlongBeam,
    };
    let known = joint::JointOptions {
        noise: Some(noise),
        residual,
        ..joint::JointOptions::with_radius(114.0)
    };
    let free = joint::JointOptions {
        free_radius: true,
        ..known.clone()
    };
    let draws = env_usize("DRAWS", 1000);
    let (mut j, mut jf, mut p, mut bound, mut bound_free, mut sigma) = (
        Rms::default(),
        Rms::default(),
        Rms::default(),
        Rms::default(),
        Rms::default(),
        Rms::default(),
    );
    let mut second_order = Rms::default();
    let (mut worst, mut beyond_3_sigma) = (0.0f64, 0usize);
    for i in 0..draws {
        let seed = 0x5eed_0000 + i as u64;
        let stops: Vec<StopPoints> = scene.scan(&mut ChaCha20Rng::seed_from_u64(seed));
        // The same beams without noise: the Fisher information at the truth.
        let clean = scene.scan_noise_free(&mut ChaCha20Rng::seed_from_u64(seed));
        let b = |free_radius| {
            crlb::direction_bound_deg(
                &scene.center_mm,
                &scene.direction,
                114.0,
                &clean,
                &noise,
                free_radius,
            )
        };
        bound.add(b(false));
        bound_free.add(b(true));
        second_order.add(crlb::direction_sigma_deg(
            &clean,
            &truth,
            &noise,
            ResidualModel::SecondOrder,
            false,
        ));
        let sol = joint::solve(&stops, &known).expect("joint");
        let err = angle_between(&sol.direction, &scene.direction).to_degrees();
        j.add(err);
        sigma.add(sol.direction_sigma_deg);
        let z = err / sol.direction_sigma_deg;
        worst = worst.max(z);
        if z > 3.0 {
            beyond_3_sigma += 1;
            if std::env::var("VERBOSE").is_ok() {
                println!(
                    "draw {i}: error {err:.4}° = {z:.2} σ, {:?}, {} iterations",
                    sol.termination,
                    sol.iterations.len()
                );
            }
        }
        let sol = joint::solve(&stops, &free).expect("joint, free radius");
        jf.add(angle_between(&sol.direction, &scene.direction).to_degrees());
        let sol = paper::solve(&stops, &PaperOptions::with_radius(114.0)).expect("paper");
        p.add(angle_between(&sol.direction, &scene.direction).to_degrees());
    }
    let nominal = angle_between(&Vector3::z(), &scene.direction).to_degrees();
    let crlb = bound.get();
    println!("paper-like scenario, {draws} noise draws, RMS angle error of v:");
    println!("| method                  | RMS error (deg) | / CRLB |");
    println!("|-------------------------|-----------------|--------|");
    println!("| Cramér-Rao bound        | {crlb:.4}          | 1.000  |");
    println!(
        "| joint (known radius)    | {:.4}          | {:.3}  |",
        j.get(),
        j.get() / crlb
    );
    println!(
        "| joint (free radius)     | {:.4}          | {:.3}  | (free-radius bound {:.4})",
        jf.get(),
        jf.get() / bound_free.get(),
        bound_free.get()
    );
    println!(
        "| paper (eq. 3-11)        | {:.4}          | {:.3}  |",
        p.get(),
        p.get() / crlb
    );
    println!(
        "| v = (0, 0, 1)           | {nominal:.4}          | {:.1}  |",
        nominal / crlb
    );
    println!(
        "joint's reported σ (RMS over draws) {:.4}°; second-order geometric bound {:.4}°",
        sigma.get(),
        second_order.get()
    );
    println!(
        "joint (known radius): largest error {worst:.2} σ (its reported σ); {beyond_3_sigma} of \
         {draws} draws beyond 3 σ (a 1-D Gaussian: {:.1}, isotropic 2-D: {:.1})",
        draws as f64 * 0.0027,
        draws as f64 * (-9f64).exp()
    );
    assert!(
        j.get() < 1.05 * crlb,
        "joint {} vs 1.05 × CRLB {}",
        j.get(),
        1.05 * crlb
    );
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
    let opts = PaperOptions::with_radius(114.0);
    let mut times = Vec::new();
    for _ in 0..50 {
        let t = std::time::Instant::now();
        paper::solve(&stops, &opts).expect("paper");
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    println!("paper: median {:.3} ms", times[times.len() / 2] * 1e3);
}
