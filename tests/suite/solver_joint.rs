//! The joint method on synthetic scans: exactness, statistics of its uncertainty, robustness.

use railcal::model::{Method, RailToward};
use railcal::solver::joint::{self, JointOptions, Loss};
use railcal::solver::noise::RangeNoise;
use railcal::solver::solution::{SolveWarning, Termination};
use railcal::solver::{StopPoints, initial};
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;

use railcal::sim::synth;
use synth::{Scene, angle_between};

/// Noise-free data: the solution is exact up to rounding.
const EXACT_ANGLE_RAD: f64 = 1e-9;
const EXACT_MM: f64 = 1e-7;

fn weighted(radius: f64) -> JointOptions {
    JointOptions {
        noise: Some(RangeNoise::default()),
        ..JointOptions::with_radius(radius)
    }
}

#[test]
fn noise_free_closed_form_and_joint_recover_v() {
    let mut scene = Scene::paper_like();
    scene.noise = None;
    // Stop order shuffled and travel negative too: stop 0 need not be the smallest.
    scene.travels_mm = vec![
        0.0, -40.0, 35.0, 80.0, -10.0, 120.0, 60.0, 15.0, -25.0, 100.0,
    ];
    scene.center_mm.z = 40.0;
    let stops = scene.scan(&mut ChaCha20Rng::seed_from_u64(11));
    assert!(stops.iter().all(|s| s.points_mm.len() >= 10));
    for radius in [Some(114.0), None] {
        let init = initial::closed_form(&stops, radius, RailToward::PlusZ).expect("closed form");
        let a = angle_between(&init.direction, &scene.direction);
        assert!(a < EXACT_ANGLE_RAD, "closed form {a} < {EXACT_ANGLE_RAD}?");
        assert!((init.center_mm - scene.center_mm).norm() < EXACT_MM);
    }
    for free in [false, true] {
        for noise in [None, Some(RangeNoise::default())] {
            let opts = JointOptions {
                free_radius: free,
                noise,
                ..JointOptions::with_radius(114.0)
            };
            let sol = joint::solve(&stops, &opts).expect("joint");
            let a = angle_between(&sol.direction, &scene.direction);
            assert!(
                a < EXACT_ANGLE_RAD,
                "joint free={free} {a} < {EXACT_ANGLE_RAD}?"
            );
            assert!((sol.sphere_center_mm - scene.center_mm).norm() < EXACT_MM);
            assert!((sol.sphere_radius_mm - 114.0).abs() < EXACT_MM);
            assert!(sol.termination.was_successful());
            assert_eq!(sol.method, Method::Joint);
        }
    }
}

#[test]
fn noisy_estimates_land_within_three_reported_sigma() {
    let scene = Scene::paper_like();
    let mut checked = 0;
    for seed in 0..12 {
        let stops = scene.scan(&mut ChaCha20Rng::seed_from_u64(100 + seed));
        for free in [false, true] {
            let opts = JointOptions {
                free_radius: free,
                ..weighted(114.0)
            };
            let sol = joint::solve(&stops, &opts).expect("joint");
            let err_deg = angle_between(&sol.direction, &scene.direction).to_degrees();
            let bound = 3.0 * sol.direction_sigma_deg;
            assert!(
                err_deg < bound,
                "seed {seed} free={free}: {err_deg}° < {bound}°?"
            );
            assert!(
                sol.direction_sigma_deg > 0.01,
                "σ {}° is implausibly small",
                sol.direction_sigma_deg
            );
            if free {
                let rs = sol.radius_sigma_mm.expect("radius σ");
                assert!(
                    (sol.sphere_radius_mm - 114.0).abs() < 3.0 * rs,
                    "radius {} ± {rs}",
                    sol.sphere_radius_mm
                );
            } else {
                assert!(sol.radius_sigma_mm.is_none());
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 24);
}

#[test]
fn reported_sigma_matches_the_monte_carlo_spread() {
    // 100 draws: the RMS of a 2-D error is estimated to ~5%; 20% is a 4-sigma margin.
    let scene = Scene::paper_like();
    let opts = weighted(114.0);
    let draws = 100;
    let (mut err_sq, mut sigma_sq) = (0.0, 0.0);
    for i in 0..draws {
        let stops = scene.scan(&mut ChaCha20Rng::seed_from_u64(5000 + i));
        let sol = joint::solve(&stops, &opts).expect("joint");
        err_sq += angle_between(&sol.direction, &scene.direction)
            .to_degrees()
            .powi(2);
        sigma_sq += sol.direction_sigma_deg.powi(2);
    }
    let rms = (err_sq / draws as f64).sqrt();
    let sigma = (sigma_sq / draws as f64).sqrt();
    let ratio = rms / sigma;
    assert!(
        (0.8..1.2).contains(&ratio),
        "MC RMS {rms}° vs reported {sigma}°: ratio {ratio}"
    );
}

#[test]
fn robust_loss_survives_five_percent_outliers() {
    let scene = Scene::paper_like();
    let mut plain_sq = 0.0;
    let mut robust_sq = [0.0; 2];
    let mut sigma_sq = 0.0;
    let draws = 8;
    for seed in 0..draws {
        let mut rng = ChaCha20Rng::seed_from_u64(900 + seed);
        let mut stops = scene.scan(&mut rng);
        let clean = joint::solve(&stops, &weighted(114.0)).expect("clean");
        sigma_sq += clean.direction_sigma_deg.powi(2);
        let n = synth::add_outliers(&mut stops, 0.05, &mut rng);
        assert!(n > 20, "only {n} outliers");
        let plain = joint::solve(&stops, &weighted(114.0)).expect("plain");
        plain_sq += angle_between(&plain.direction, &scene.direction)
            .to_degrees()
            .powi(2);
        for (k, loss) in [
            Loss::Huber { scale_mm: 2.0 },
            Loss::Cauchy { scale_mm: 2.0 },
        ]
        .into_iter()
        .enumerate()
        {
            let opts = JointOptions {
                loss,
                ..weighted(114.0)
            };
            let sol = joint::solve(&stops, &opts).expect("robust");
            if std::env::var("DBG").is_ok() {
                println!(
                    "seed {seed} loss {k}: {:.4}° {:?} {} its, σ {:.4}",
                    angle_between(&sol.direction, &scene.direction).to_degrees(),
                    sol.termination,
                    sol.iterations.len(),
                    sol.direction_sigma_deg
                );
            }
            robust_sq[k] += angle_between(&sol.direction, &scene.direction)
                .to_degrees()
                .powi(2);
        }
    }
    let n = draws as f64;
    let sigma = (sigma_sq / n).sqrt();
    let plain = (plain_sq / n).sqrt();
    let huber = (robust_sq[0] / n).sqrt();
    let cauchy = (robust_sq[1] / n).sqrt();
    println!("σ {sigma}°, plain {plain}°, Huber {huber}°, Cauchy {cauchy}°");
    assert!(
        plain > 3.0 * sigma,
        "plain LS should be visibly hurt: {plain}° vs σ {sigma}°"
    );
    assert!(
        cauchy < 2.0 * sigma,
        "Cauchy {cauchy}° < 2σ = {}°?",
        2.0 * sigma
    );
    assert!(
        huber < 0.5 * plain,
        "Huber {huber}° should beat plain {plain}° clearly"
    );
}

#[test]
fn free_radius_on_one_side_warns() {
    let mut scene = Scene::paper_like();
    scene.center_mm.z = -40.0; // every stop past the centre: h_k < 0 throughout
    let stops = scene.scan(&mut ChaCha20Rng::seed_from_u64(21));
    let opts = JointOptions {
        free_radius: true,
        ..weighted(114.0)
    };
    let sol = joint::solve(&stops, &opts).expect("joint");
    assert!(sol.stops.iter().all(|s| s.h_mm < 0.0));
    assert!(
        sol.warnings.contains(&SolveWarning::RadiusWeaklyDetermined),
        "{:?}",
        sol.warnings
    );
    let known = joint::solve(&stops, &weighted(114.0)).expect("joint");
    assert!(
        !known
            .warnings
            .contains(&SolveWarning::RadiusWeaklyDetermined)
    );
    // Straddling stops do not warn.
    let stops = Scene::paper_like().scan(&mut ChaCha20Rng::seed_from_u64(21));
    let sol = joint::solve(&stops, &opts).expect("joint");
    assert!(
        !sol.warnings.contains(&SolveWarning::RadiusWeaklyDetermined),
        "{:?}",
        sol.warnings
    );
}

#[test]
fn per_stop_statistics_and_calibration_fields() {
    let scene = Scene::paper_like();
    let stops: Vec<StopPoints> = scene.scan(&mut ChaCha20Rng::seed_from_u64(31));
    let sol = joint::solve(&stops, &weighted(114.0)).expect("joint");
    assert_eq!(sol.stops.len(), 35);
    assert_eq!(sol.stops_used, 35);
    assert_eq!(
        sol.points_used,
        stops.iter().map(|s| s.points_mm.len()).sum::<usize>()
    );
    for (st, s) in sol.stops.iter().zip(&stops) {
        assert_eq!(st.stop_index, s.stop_index);
        let h_true = scene.center_mm.z - s.travel_mm * scene.direction.z;
        assert!((st.h_mm - h_true).abs() < 1.0, "h {} vs {h_true}", st.h_mm);
        assert!(st.max_abs_mm >= st.rms_mm && st.rms_mm >= st.mean_abs_mm * 0.99);
        assert!((st.circle_radius_mm - (114f64.powi(2) - st.h_mm.powi(2)).sqrt()).abs() < 1e-9);
    }
    let cal = sol.to_calibration();
    assert_eq!(cal.method, Method::Joint);
    assert_eq!(cal.rail_toward, RailToward::PlusZ);
    assert!(
        (cal.angle_from_scan_normal_deg - 5.78).abs() < 0.5,
        "{}",
        cal.angle_from_scan_normal_deg
    );
    assert_eq!(cal.direction_uncertainty_deg, sol.direction_sigma_deg);
    assert_eq!(cal.iterations.first().map(|r| r.m), Some(0));
    assert!((cal.mean_abs_residual_mm - sol.mean_abs_residual_mm).abs() < 1e-15);
    // Residuals ~ the noise: E ≈ 0.8·√(2/π) ≈ 0.64 mm (grazing points add some).
    assert!(
        (0.4..1.0).contains(&sol.mean_abs_residual_mm),
        "E {}",
        sol.mean_abs_residual_mm
    );
    assert!(sol.warnings.is_empty(), "{:?}", sol.warnings);
    assert!(
        (sol.covariance.residual_variance - 1.0).abs() < 0.2,
        "σ̂² {}",
        sol.covariance.residual_variance
    );
}

#[test]
fn max_iterations_is_reported_with_the_last_iterate() {
    let stops = Scene::paper_like().scan(&mut ChaCha20Rng::seed_from_u64(41));
    let opts = JointOptions {
        max_iterations: 1,
        ..weighted(114.0)
    };
    let sol = joint::solve(&stops, &opts).expect("joint");
    assert_eq!(sol.termination, Termination::MaxIterations);
    assert_eq!(sol.iterations.len(), 2);
    assert!(
        sol.warnings
            .iter()
            .any(|w| matches!(w, SolveWarning::NotConverged(_)))
    );
    assert!(sol.direction.iter().all(|x| x.is_finite()));
}

#[test]
fn cancel_from_the_observer_stops_after_that_iteration() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let stops = Scene::paper_like().scan(&mut ChaCha20Rng::seed_from_u64(43));
    let cancel = Arc::new(AtomicBool::new(false));
    let opts = JointOptions {
        cancel: Some(cancel.clone()),
        ..weighted(114.0)
    };
    let mut seen = 0;
    let sol = joint::solve_with_observer(&stops, &opts, &mut |r| {
        seen += 1;
        if r.m == 2 {
            cancel.store(true, Ordering::Relaxed);
        }
    })
    .expect("joint");
    assert_eq!(sol.termination, Termination::Cancelled);
    assert_eq!(seen, 3);
    assert_eq!(sol.iterations.len(), 3);
    assert!(sol.direction_sigma_deg.is_finite());
}
