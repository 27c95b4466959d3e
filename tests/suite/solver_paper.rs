//! The paper's method (eq. 3-11) on synthetic scans.

use nalgebra::Vector3;
use railcal::model::{Method, RailToward};
use railcal::solver::StopPoints;
use railcal::solver::circle::fit_circle;
use railcal::solver::joint::{self, JointOptions};
use railcal::solver::noise::RangeNoise;
use railcal::solver::paper::{self, Exclude, PaperOptions};
use railcal::solver::solution::{Convergence, Termination};
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;

use railcal::sim::synth;
use synth::{Scene, angle_between};

/// Noise-free data with correct h signs: every step of the method is exact.
const EXACT_ANGLE_RAD: f64 = 1e-9;

fn noise_free(travels: Vec<f64>, center_z: f64) -> (Scene, Vec<StopPoints>) {
    let mut scene = Scene::paper_like();
    scene.noise = None;
    scene.travels_mm = travels;
    scene.center_mm.z = center_z;
    let stops = scene.scan(&mut ChaCha20Rng::seed_from_u64(17));
    (scene, stops)
}

#[test]
fn noise_free_is_exact_for_straddling_one_sided_and_shuffled_stops() {
    let cases: Vec<(Vec<f64>, f64)> = vec![
        ((0..35).map(|k| 5.0 * k as f64).collect(), 85.0), // the paper's layout
        ((0..7).map(|k| 10.0 * k as f64).collect(), -10.0), // centre before the first stop
        ((0..7).map(|k| 10.0 * k as f64).collect(), 80.0), // centre past the last stop
        (
            vec![0.0, -50.0, 40.0, -20.0, 70.0, 10.0, -35.0, 55.0, 25.0],
            12.0,
        ), // shuffled, negative
    ];
    for (travels, cz) in cases {
        for toward in [RailToward::PlusZ, RailToward::MinusZ] {
            let (mut scene, _) = noise_free(travels.clone(), cz);
            if toward == RailToward::MinusZ {
                scene.direction.z = -scene.direction.z;
                scene.center_mm.z = -scene.center_mm.z;
            }
            let stops = scene.scan(&mut ChaCha20Rng::seed_from_u64(17));
            let opts = PaperOptions {
                rail_toward: toward,
                ..PaperOptions::with_radius(114.0)
            };
            let counts: Vec<usize> = stops.iter().map(|s| s.points_mm.len()).collect();
            let sol = paper::solve(&stops, &opts)
                .unwrap_or_else(|e| panic!("{travels:?} {cz} {toward:?} {counts:?}: {e}"));
            let a = angle_between(&sol.direction, &scene.direction);
            assert!(
                a < EXACT_ANGLE_RAD,
                "travels {travels:?}, c_z {cz}, {toward:?}: {a}"
            );
            assert!((sol.sphere_center_mm - scene.center_mm).norm() < 1e-6);
            assert_eq!(sol.method, Method::Paper);
            assert!(sol.direction.z * toward.sign() > 0.0);
        }
    }
}

#[test]
fn error_curve_pairs_v_m_with_the_centre_it_came_from() {
    let scene = Scene::paper_like();
    let stops = scene.scan(&mut ChaCha20Rng::seed_from_u64(23));
    let opts = PaperOptions {
        tolerance: 0.0,
        ..PaperOptions::with_radius(114.0)
    };
    let mut seen = Vec::new();
    let sol =
        paper::solve_with_observer(&stops, &opts, &mut |r| seen.push(r.clone())).expect("paper");
    assert_eq!(sol.termination, Termination::MaxIterations);
    assert_eq!(sol.iterations.len(), 21);
    assert_eq!(seen, sol.iterations);
    assert!(sol.iterations.iter().enumerate().all(|(m, r)| r.m == m));
    // E_0 uses O_B(0) = (x_0, y_0, h_0) of stop 0's circle: recompute it by hand.
    let fit = fit_circle(&stops[0].points_mm).expect("circle");
    let h0 = (114f64.powi(2) - fit.circle.radius_mm.powi(2))
        .max(0.0)
        .sqrt(); // stop 0: c_z > 0
    let o0 = nalgebra::Point3::new(fit.circle.center_mm.x, fit.circle.center_mm.y, h0);
    let v0 = Vector3::from(sol.iterations[0].direction);
    let (mut sum, mut n) = (0.0, 0);
    for s in &stops[1..] {
        for p in &s.points_mm {
            let q = nalgebra::Point3::new(p.x, p.y, 0.0) + v0 * s.travel_mm;
            sum += ((q - o0).norm() - 114.0).abs();
            n += 1;
        }
    }
    let e0 = sum / n as f64;
    assert!(
        (sol.iterations[0].mean_abs_residual_mm - e0).abs() < 1e-9,
        "{} vs {e0}",
        sol.iterations[0].mean_abs_residual_mm
    );
    // The iteration improves on the initial estimate (the paper's Fig. 4).
    let last = sol.iterations.last().expect("last").mean_abs_residual_mm;
    assert!(
        last < sol.iterations[0].mean_abs_residual_mm,
        "E_20 {last} vs E_0 {}",
        sol.iterations[0].mean_abs_residual_mm
    );
    // The final v is the last recorded v_m.
    assert_eq!(Vector3::from(sol.iterations[20].direction), sol.direction);
    // The tolerance stops it early.
    let opts = PaperOptions {
        tolerance: 1e-3,
        ..PaperOptions::with_radius(114.0)
    };
    let early = paper::solve(&stops, &opts).expect("paper");
    assert_eq!(
        early.termination,
        Termination::Converged {
            criterion: Convergence::StepSize
        }
    );
    assert!(early.iterations.len() < 21);
}

#[test]
fn exclusion_options_change_the_initial_estimate_only() {
    let stops = Scene::paper_like().scan(&mut ChaCha20Rng::seed_from_u64(29));
    let v0 = |exclude| {
        let opts = PaperOptions {
            exclude,
            max_iterations: 0,
            ..PaperOptions::with_radius(114.0)
        };
        let sol = paper::solve(&stops, &opts).expect("paper");
        assert_eq!(sol.iterations.len(), 1);
        Vector3::from(sol.iterations[0].direction)
    };
    let paper_default = v0(Exclude::PaperFraction);
    assert_eq!(paper_default, v0(Exclude::NearestCount(18)));
    assert_ne!(paper_default, v0(Exclude::NearestCount(0)));
    assert_ne!(paper_default, v0(Exclude::AbsHBelowMm(30.0)));
    // Excluding everything still keeps two stops (with a warning).
    let opts = PaperOptions {
        exclude: Exclude::NearestCount(1000),
        ..PaperOptions::with_radius(114.0)
    };
    let sol = paper::solve(&stops, &opts).expect("paper");
    assert!(
        sol.warnings
            .iter()
            .any(|w| w.to_string().contains("fewer than 2")),
        "{:?}",
        sol.warnings
    );
}

#[test]
fn paper_reports_circles_and_the_same_statistics_as_joint() {
    let stops = Scene::paper_like().scan(&mut ChaCha20Rng::seed_from_u64(31));
    let opts = PaperOptions {
        noise: Some(RangeNoise::default()),
        ..PaperOptions::with_radius(114.0)
    };
    let sol = paper::solve(&stops, &opts).expect("paper");
    assert_eq!(sol.stops.len(), 35);
    for st in &sol.stops {
        let fitted = st.fitted_circle_radius_mm.expect("fitted circle");
        assert!(
            (fitted - st.circle_radius_mm).abs() < 3.0,
            "{fitted} vs {}",
            st.circle_radius_mm
        );
    }
    assert!(
        sol.direction_sigma_deg > 0.05 && sol.direction_sigma_deg < 0.5,
        "{}",
        sol.direction_sigma_deg
    );
    assert!(!sol.radius_estimated && sol.radius_sigma_mm.is_none());
}

#[test]
fn the_joint_method_beats_the_paper_on_noisy_data() {
    let scene = Scene::paper_like();
    let (mut joint_sq, mut paper_sq) = (0.0, 0.0);
    let draws = 30;
    for i in 0..draws {
        let stops = scene.scan(&mut ChaCha20Rng::seed_from_u64(700 + i));
        let j = joint::solve(
            &stops,
            &JointOptions {
                noise: Some(RangeNoise::default()),
                ..JointOptions::with_radius(114.0)
            },
        )
        .expect("joint");
        let p = paper::solve(&stops, &PaperOptions::with_radius(114.0)).expect("paper");
        joint_sq += angle_between(&j.direction, &scene.direction).powi(2);
        paper_sq += angle_between(&p.direction, &scene.direction).powi(2);
    }
    let ratio = (paper_sq / joint_sq).sqrt();
    assert!(ratio > 1.5, "paper / joint RMS error = {ratio}");
}
