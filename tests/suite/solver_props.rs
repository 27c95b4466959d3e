//! Property tests over random geometries: tilts up to 25°, stops on one side of the sphere
//! centre or both, shuffled rail orders (stop 0 need not be the smallest rail position),
//! negative travel, either `rail_toward`.

use nalgebra::{Point3, Vector3};
use proptest::prelude::*;
use railcal::model::RailToward;
use railcal::solver::joint::{self, JointOptions};
use railcal::solver::noise::RangeNoise;
use railcal::solver::paper::{self, PaperOptions};
use railcal::solver::{StopPoints, initial};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha20Rng;

use railcal::sim::synth;
use synth::{Scene, angle_between};

/// Noise-free recovery, known radius (conditioning varies a lot across geometries).
const EXACT_ANGLE_RAD: f64 = 1e-8;
/// Noise-free recovery with a free radius (one-sided layouts determine r weakly).
const EXACT_FREE_ANGLE_RAD: f64 = 1e-7;
/// Reordering input only reorders floating-point sums.
const REORDER_ANGLE_RAD: f64 = 1e-8;
/// ... up to the solver's convergence slack, in units of the estimate's σ.
const REORDER_SIGMA: f64 = 1e-3;

#[derive(Debug, Clone)]
struct Geometry {
    radius_mm: f64,
    tilt_deg: f64,
    azimuth_rad: f64,
    distance_mm: f64,
    bearing_rad: f64,
    stops: usize,
    spacing_mm: f64,
    both_sides: bool,
    /// Where the centre's plane lies, as a fraction of the usable span.
    centre_fraction: f64,
    toward_plus: bool,
    seed: u64,
}

fn geometry() -> impl Strategy<Value = Geometry> {
    (
        (
            50.0..150.0f64,
            0.0..25.0f64,
            0.0..std::f64::consts::TAU,
            300.0..900.0f64,
        ),
        (
            -1.2..1.2f64,
            4usize..16,
            3.0..12.0f64,
            any::<bool>(),
            0.0..1.0f64,
            any::<bool>(),
        ),
        any::<u64>(),
    )
        .prop_map(
            |((r, tilt, az, dist), (bearing, stops, spacing, both, frac, plus), seed)| Geometry {
                radius_mm: r,
                tilt_deg: tilt,
                azimuth_rad: az,
                distance_mm: dist,
                bearing_rad: std::f64::consts::FRAC_PI_2 + bearing,
                stops,
                spacing_mm: spacing,
                both_sides: both,
                centre_fraction: frac,
                toward_plus: plus,
                seed,
            },
        )
}

/// The scene: stops at rail positions k·spacing (shuffled; travel relative to the first
/// listed), the centre's plane inside the span (both sides) or beyond one end, every scan
/// plane within 0.7 r of the centre.
fn build(g: &Geometry, noise: Option<RangeNoise>) -> (Scene, Vec<StopPoints>, RailToward) {
    let mut rng = ChaCha20Rng::seed_from_u64(g.seed);
    let t = g.tilt_deg.to_radians();
    let mut v = Vector3::new(
        t.sin() * g.azimuth_rad.cos(),
        t.sin() * g.azimuth_rad.sin(),
        t.cos(),
    );
    let toward = if g.toward_plus {
        RailToward::PlusZ
    } else {
        RailToward::MinusZ
    };
    if !g.toward_plus {
        v.z = -v.z;
    }
    // Fit the rail span into |h| ≤ 0.7 r.
    let max_span = 0.7 * g.radius_mm / v.z.abs();
    let spacing = g.spacing_mm.min(
        if g.both_sides {
            2.0 * max_span
        } else {
            max_span
        } / (g.stops - 1) as f64,
    );
    let span = spacing * (g.stops - 1) as f64;
    let rail: Vec<f64> = (0..g.stops).map(|k| k as f64 * spacing).collect();
    // The rail position at which the scan plane passes through the centre.
    let centre_rail = if g.both_sides {
        span * (0.1 + 0.8 * g.centre_fraction)
    } else if g.centre_fraction < 0.5 {
        -0.05 * span - (max_span - span).max(0.0) * g.centre_fraction
    } else {
        span * 1.05 + (max_span - span).max(0.0) * (g.centre_fraction - 0.5)
    };
    let mut order: Vec<usize> = (0..g.stops).collect();
    order.shuffle(&mut rng);
    let first = rail[order[0]];
    let travels: Vec<f64> = order.iter().map(|&k| rail[k] - first).collect();
    // In frame 0 the centre's plane is at travel centre_rail − first: c_z = (that)·v_z.
    let dc = centre_rail - first;
    let c_plane = Vector3::new(g.bearing_rad.cos(), g.bearing_rad.sin(), 0.0) * g.distance_mm;
    let center = Point3::from(c_plane + v * dc);
    let scene = Scene {
        center_mm: center,
        direction: v,
        radius_mm: g.radius_mm,
        travels_mm: travels,
        angle_step_deg: 0.72,
        start_angle_deg: 0.0,
        jitter: true,
        noise,
    };
    let stops = scene.scan(&mut rng);
    (scene, stops, toward)
}

/// Whether the stops' planes spread over at least 0.4 r of the sphere.
fn paper_well_posed(scene: &Scene, stops: &[StopPoints]) -> bool {
    let h = |s: &StopPoints| scene.center_mm.z - s.travel_mm * scene.direction.z;
    let lo = stops.iter().map(h).fold(f64::INFINITY, f64::min);
    let hi = stops.iter().map(h).fold(f64::NEG_INFINITY, f64::max);
    hi - lo >= 0.4 * scene.radius_mm
}

fn enough_points(stops: &[StopPoints]) -> bool {
    stops.iter().all(|s| s.points_mm.len() >= 4)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn noise_free_solvers_recover_v(g in geometry()) {
        let (scene, stops, toward) = build(&g, None);
        prop_assume!(enough_points(&stops));
        let init = initial::closed_form(&stops, Some(g.radius_mm), toward).expect("closed form");
        let a = angle_between(&init.direction, &scene.direction);
        prop_assert!(a < EXACT_ANGLE_RAD, "closed form {}", a);
        let opts = JointOptions { rail_toward: toward, ..JointOptions::with_radius(g.radius_mm) };
        let sol = joint::solve(&stops, &opts).expect("joint");
        let a = angle_between(&sol.direction, &scene.direction);
        prop_assert!(a < EXACT_ANGLE_RAD, "joint {}", a);
        prop_assert!((sol.sphere_center_mm - scene.center_mm).norm() < 1e-5);
        let free = joint::solve(&stops, &JointOptions { free_radius: true, ..opts }).expect("free");
        let a = angle_between(&free.direction, &scene.direction);
        prop_assert!(a < EXACT_FREE_ANGLE_RAD, "free radius {}", a);
        prop_assert!((free.sphere_radius_mm - g.radius_mm).abs() < 1e-5);
        let warned = free.warnings.iter().any(|w| matches!(w, railcal::solver::solution::SolveWarning::RadiusWeaklyDetermined));
        let h: Vec<f64> = stops.iter().map(|s| scene.center_mm.z - s.travel_mm * scene.direction.z).collect();
        let margin = 0.02 * g.radius_mm;
        if !g.both_sides {
            prop_assert!(warned, "one-sided layout without the weak-radius warning");
        } else if h.iter().any(|h| *h > margin) && h.iter().any(|h| *h < -margin) {
            prop_assert!(!warned, "straddling layout warned: {:?}", h);
        }
        // The paper's h_k = √(r² − r_k²) is ill-conditioned near the centre: judge it only on
        // layouts whose planes spread over 0.4 r (the joint method needs no such condition).
        if paper_well_posed(&scene, &stops) {
            let popts = PaperOptions { rail_toward: toward, ..PaperOptions::with_radius(g.radius_mm) };
            let p = paper::solve(&stops, &popts).expect("paper");
            // Its initial estimate (eq. 4-7) is exact with the right h signs.
            let v0 = Vector3::from(p.iterations[0].direction);
            let a = angle_between(&v0, &scene.direction);
            prop_assert!(a < EXACT_FREE_ANGLE_RAD, "paper v_0 {}", a);
            // The alternating iteration keeps it where it converges; on some geometries its
            // fixed point is repelling and it walks away from the exact start (a weakness of
            // the method, reproduced on purpose), reported as MaxIterations.
            if p.termination.was_successful() {
                let a = angle_between(&p.direction, &scene.direction);
                prop_assert!(a < EXACT_FREE_ANGLE_RAD, "paper {}", a);
            }
        }
    }

    #[test]
    fn permuting_points_and_stops_changes_nothing(g in geometry()) {
        let (scene, stops, toward) = build(&g, Some(RangeNoise::default()));
        prop_assume!(enough_points(&stops));
        let opts = JointOptions {
            rail_toward: toward,
            noise: Some(RangeNoise::default()),
            ..JointOptions::with_radius(g.radius_mm)
        };
        let base = joint::solve(&stops, &opts).expect("joint");
        let mut rng = ChaCha20Rng::seed_from_u64(g.seed ^ 0x5eed);
        let mut shuffled = stops.clone();
        for s in &mut shuffled {
            s.points_mm.shuffle(&mut rng);
        }
        shuffled.shuffle(&mut rng);
        let other = joint::solve(&shuffled, &opts).expect("joint");
        // Reordering only reorders floating-point sums, but the iteration stops once a step
        // is below 1e-4 σ (`Tolerances::step_sigma`), so two orders may stop a hair apart.
        let sigma_rad = base.direction_sigma_deg.to_radians();
        let a = angle_between(&base.direction, &other.direction);
        prop_assert!(a < REORDER_ANGLE_RAD.max(REORDER_SIGMA * sigma_rad), "joint reordered: {} (σ {})", a, sigma_rad);
        let sigma_c = (0..3).map(|k| base.covariance.parameters[(k, k)]).sum::<f64>().sqrt();
        prop_assert!((base.sphere_center_mm - other.sphere_center_mm).norm() < 1e-6 + REORDER_SIGMA * sigma_c);
        prop_assert!((base.direction_sigma_deg - other.direction_sigma_deg).abs() < REORDER_SIGMA * base.direction_sigma_deg, "σ {} vs {}", base.direction_sigma_deg, other.direction_sigma_deg);
        // The paper's method too (its h signs come from rail order, not input order).
        let popts = PaperOptions { rail_toward: toward, ..PaperOptions::with_radius(g.radius_mm) };
        let (p1, p2) = (paper::solve(&stops, &popts), paper::solve(&shuffled, &popts));
        prop_assert_eq!(p1.is_ok(), p2.is_ok());
        // Where the alternating scheme does not converge (it can oscillate and diverge on
        // short one-sided spans) it amplifies rounding, so compare converged runs only.
        if let (Ok(p1), Ok(p2), true) = (p1, p2, paper_well_posed(&scene, &stops))
            && p1.termination.was_successful()
            && p2.termination.was_successful()
        {
            let a = angle_between(&p1.direction, &p2.direction);
            prop_assert!(a < 1e-7, "paper reordered: {}", a);
        }
    }

    #[test]
    fn mirror_sign_follows_rail_toward(g in geometry()) {
        let (_, stops, _) = build(&g, Some(RangeNoise::default()));
        prop_assume!(enough_points(&stops));
        let solve = |toward| {
            let opts = JointOptions {
                rail_toward: toward,
                noise: Some(RangeNoise::default()),
                ..JointOptions::with_radius(g.radius_mm)
            };
            joint::solve(&stops, &opts).expect("joint")
        };
        let plus = solve(RailToward::PlusZ);
        let minus = solve(RailToward::MinusZ);
        prop_assert!(plus.direction.z > 0.0 && minus.direction.z < 0.0);
        let mirrored = Vector3::new(minus.direction.x, minus.direction.y, -minus.direction.z);
        prop_assert!(angle_between(&plus.direction, &mirrored) < 1e-8);
        prop_assert!((plus.sphere_center_mm.z + minus.sphere_center_mm.z).abs() < 1e-5);
        prop_assert!((plus.direction_sigma_deg - minus.direction_sigma_deg).abs() < 1e-6 * plus.direction_sigma_deg.max(1e-9));
        prop_assert_eq!(plus.to_calibration().rail_toward, RailToward::PlusZ);
        prop_assert_eq!(minus.to_calibration().rail_toward, RailToward::MinusZ);
    }
}
