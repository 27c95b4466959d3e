//! The stop-placement planner: its bound against the Monte Carlo spread of the joint solve,
//! and how it scales.

use railcal::solver::StopPoints;
use railcal::solver::joint::{self, JointOptions};
use railcal::solver::noise::RangeNoise;
use railcal::solver::planner::{Plan, PlanSpec, SuggestLimits, predict, suggest_plan};
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;

use railcal::sim::synth;
use synth::{Scene, angle_between};

fn spec() -> PlanSpec {
    PlanSpec {
        tilt_deg: 5.0,
        ..PlanSpec::new(114.0, 600.0, 0.0, 200.0)
    }
}

#[test]
fn predicted_sigma_matches_the_monte_carlo_spread_of_the_joint_solve() {
    let spec = spec();
    let plan = Plan {
        first_rail_mm: 20.0,
        last_rail_mm: 180.0,
        stops: 9,
        revolutions_per_stop: 1,
    };
    let predicted = predict(&spec, &plan).expect("plan").direction_sigma_deg;
    let scene = Scene {
        center_mm: spec.center_mm(plan.first_rail_mm),
        direction: spec.direction(),
        radius_mm: spec.radius_mm,
        travels_mm: plan
            .rail_mm()
            .iter()
            .map(|r| r - plan.first_rail_mm)
            .collect(),
        angle_step_deg: spec.angle_step_deg,
        start_angle_deg: 0.0,
        jitter: true,
        noise: Some(RangeNoise::default()),
    };
    let opts = JointOptions {
        noise: Some(RangeNoise::default()),
        ..JointOptions::with_radius(spec.radius_mm)
    };
    const DRAWS: u64 = 200;
    let mut sum_sq = 0.0;
    let mut cond = 0.0;
    for seed in 0..DRAWS {
        let clean = scene.scan_noise_free(&mut ChaCha20Rng::seed_from_u64(9000 + seed));
        cond += railcal::solver::crlb::direction_bound_deg(
            &scene.center_mm,
            &scene.direction,
            114.0,
            &clean,
            &RangeNoise::default(),
            false,
        )
        .powi(2);
        let stops: Vec<StopPoints> = scene.scan(&mut ChaCha20Rng::seed_from_u64(9000 + seed));
        let sol = joint::solve(&stops, &opts).expect("solve");
        sum_sq += angle_between(&sol.direction, &scene.direction)
            .to_degrees()
            .powi(2);
    }
    let rms = (sum_sq / DRAWS as f64).sqrt();
    // The prediction is the mean conditional bound over random start angles.
    let conditional = (cond / DRAWS as f64).sqrt();
    assert!(
        (conditional / predicted - 1.0).abs() < 0.08,
        "conditional bound {conditional:.4}° vs predicted {predicted:.4}°"
    );
    let ratio = rms / predicted;
    // 200 draws of a 2-D error: the RMS has a standard error of ~3.5 %.
    assert!(
        (ratio - 1.0).abs() < 0.15,
        "Monte Carlo RMS {rms:.4}° vs predicted {predicted:.4}°: ratio {ratio:.3}"
    );
    println!("Monte Carlo RMS {rms:.4}° vs predicted {predicted:.4}°: ratio {ratio:.3}");
}

#[test]
fn bound_falls_with_more_stops_and_as_one_over_root_revolutions() {
    let spec = spec();
    let plan = |stops, revolutions_per_stop| Plan {
        first_rail_mm: 10.0,
        last_rail_mm: 190.0,
        stops,
        revolutions_per_stop,
    };
    let sigma = |p: Plan| predict(&spec, &p).expect("plan").direction_sigma_deg;
    let (s9, s18, s36) = (sigma(plan(9, 1)), sigma(plan(18, 1)), sigma(plan(36, 1)));
    assert!(s9 > s18 && s18 > s36, "{s9} {s18} {s36}");
    // Four revolutions: at least the 1/√4 of four times the points, and a little more (the
    // start angles average out which beams graze the ball).
    let s9x4 = sigma(plan(9, 4));
    assert!(s9 / s9x4 > 1.95 && s9 / s9x4 < 2.6, "{s9} / {s9x4}");
    let p = predict(&spec, &plan(9, 1)).expect("plan");
    assert_eq!(p.stops.len(), 9);
    assert!(p.free_radius_sigma_deg >= p.known_radius_sigma_deg);
    assert!(p.radius_sigma_mm.is_finite() && p.radius_sigma_mm > 0.0);
    // The middle stop passes through the equator (equator at mid travel, 100 mm).
    assert!(p.stops[4].h_mm.abs() < 1e-9);
    assert!((p.stops[4].circle_radius_mm - 114.0).abs() < 1e-9);
    // A ball twice as far gives fewer points and a larger bound.
    let far = PlanSpec {
        distance_mm: 1200.0,
        ..spec.clone()
    };
    assert!(
        predict(&far, &plan(9, 1))
            .expect("plan")
            .direction_sigma_deg
            > s9
    );
}

#[test]
fn suggestion_reaches_the_target_cheaply_or_says_it_cannot() {
    let spec = spec();
    let limits = SuggestLimits::default();
    let s = suggest_plan(&spec, 0.1, &limits).expect("suggest");
    assert!(s.reached, "{}", s.message);
    assert!(s.prediction.direction_sigma_deg <= 0.1);
    let p = s.prediction.plan;
    assert!(p.stops >= limits.min_stops && p.stops <= limits.max_stops);
    assert!(p.first_rail_mm >= 0.0 && p.last_rail_mm <= 200.0);
    // The prediction of the suggested plan is what predict says.
    let again = predict(&spec, &p).expect("plan");
    assert_eq!(again, s.prediction);
    // A tighter target never costs less.
    let tight = suggest_plan(&spec, 0.05, &limits).expect("suggest");
    assert!(tight.reached && tight.seconds >= s.seconds);
    // An impossible target: the best plan and a plain message.
    let tiny = SuggestLimits {
        max_stops: 12,
        max_revolutions: 2,
        ..limits
    };
    let no = suggest_plan(&spec, 0.001, &tiny).expect("suggest");
    assert!(!no.reached);
    assert!(no.message.contains("out of reach"), "{}", no.message);
    assert!(no.prediction.direction_sigma_deg > 0.001);
    // Bad input is an error, not a panic.
    assert!(suggest_plan(&spec, -1.0, &limits).is_err());
    let inside = PlanSpec {
        distance_mm: 50.0,
        ..spec
    };
    assert!(predict(&inside, &p).is_err());
}

#[test]
fn one_sided_rail_still_plans() {
    // The rail cannot reach past the equator: the paper's one-side scheme.
    let spec = PlanSpec {
        equator_rail_mm: Some(210.0),
        ..spec()
    };
    let s = suggest_plan(&spec, 0.2, &SuggestLimits::default()).expect("suggest");
    assert!(s.prediction.stops.iter().all(|st| st.h_mm > -1e-9));
    assert!(s.prediction.direction_sigma_deg.is_finite());
}
