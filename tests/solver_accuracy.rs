//! Monte-Carlo accuracy of the solvers against the Cramér-Rao bound on the paper-like
//! scenario. Ignored by default (slow in debug); run with
//! `cargo test --release --test solver_accuracy -- --ignored --nocapture`.

use nalgebra::Vector3;
use railcal::model::RailToward;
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
    let opts = joint::JointOptions {
        noise: Some(noise),
        ..joint::JointOptions::with_radius(114.0)
    };
    let (mut sum_sq, mut bound_sq, mut sigma_sq) = (0.0, 0.0, 0.0);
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
        let sol = joint::solve(&stops, &opts).expect("joint");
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
        "joint RMS {:.5}°, CRLB {:.5}°, ratio {:.3}, reported σ {:.5}°",
        f.joint_rms_deg,
        f.crlb_rms_deg,
        f.joint_rms_deg / f.crlb_rms_deg,
        f.reported_sigma_rms_deg
    );
    let _ = (Vector3::<f64>::zeros(), RailToward::PlusZ);
    assert!(f.joint_rms_deg < 1.05 * f.crlb_rms_deg);
}
