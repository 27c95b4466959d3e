//! Degenerate and invalid input: clear errors from every solver, never NaN.

use nalgebra::Point2;
use railcal::model::RailToward;
use railcal::solver::joint::{self, JointOptions, Loss};
use railcal::solver::noise::RangeNoise;
use railcal::solver::paper::{self, PaperOptions};
use railcal::solver::{SolveError, StopPoints, initial};
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;

use railcal::sim::synth;
use synth::Scene;

/// Runs all three solvers; returns their errors (panics if any returns a non-finite result).
fn all_errors(stops: &[StopPoints]) -> Vec<SolveError> {
    let mut errors = Vec::new();
    match initial::closed_form(stops, Some(114.0), RailToward::PlusZ) {
        Ok(e) => assert!(
            e.direction
                .iter()
                .chain(e.center_mm.iter())
                .all(|x| x.is_finite())
        ),
        Err(e) => errors.push(e),
    }
    let opts = JointOptions {
        noise: Some(RangeNoise::default()),
        ..JointOptions::with_radius(114.0)
    };
    match joint::solve(stops, &opts) {
        Ok(s) => {
            assert!(s.direction.iter().all(|x| x.is_finite()) && s.direction_sigma_deg.is_finite())
        }
        Err(e) => errors.push(e),
    }
    match paper::solve(stops, &PaperOptions::with_radius(114.0)) {
        Ok(s) => {
            assert!(s.direction.iter().all(|x| x.is_finite()) && s.direction_sigma_deg.is_finite())
        }
        Err(e) => errors.push(e),
    }
    errors
}

fn paper_like() -> Vec<StopPoints> {
    Scene::paper_like().scan(&mut ChaCha20Rng::seed_from_u64(1))
}

#[test]
fn fewer_than_three_stops() {
    let stops: Vec<StopPoints> = paper_like().into_iter().take(2).collect();
    let errors = all_errors(&stops);
    assert_eq!(errors.len(), 3);
    for e in &errors {
        assert!(
            matches!(
                e,
                SolveError::TooFewStops {
                    usable: 2,
                    total: 2,
                    required: 3
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("2 of 2"), "{e}");
    }
    assert!(
        all_errors(&[])
            .iter()
            .all(|e| matches!(e, SolveError::TooFewPoints { .. }))
    );
}

#[test]
fn empty_and_tiny_stops_are_skipped_then_counted() {
    let mut stops = paper_like();
    for s in stops.iter_mut().skip(2) {
        s.points_mm.truncate(2);
    }
    let errors = all_errors(&stops);
    assert_eq!(errors.len(), 3);
    assert!(errors.iter().all(|e| matches!(
        e,
        SolveError::TooFewStops {
            usable: 2,
            total: 35,
            ..
        }
    )));
    // Empty stops among good ones: skipped with a warning.
    let mut stops = paper_like();
    stops[5].points_mm.clear();
    stops[9].points_mm.truncate(1);
    let sol = joint::solve(&stops, &JointOptions::with_radius(114.0)).expect("joint");
    assert_eq!(sol.stops_used, 33);
    assert_eq!(sol.warnings.len(), 2, "{:?}", sol.warnings);
    assert!(
        sol.warnings[0].to_string().contains("stop 5 skipped"),
        "{}",
        sol.warnings[0]
    );
}

#[test]
fn all_stops_at_one_rail_position() {
    let mut stops = paper_like();
    for s in &mut stops {
        s.travel_mm = 0.0;
    }
    let errors = all_errors(&stops);
    assert_eq!(errors.len(), 3);
    for e in &errors {
        assert!(
            matches!(e, SolveError::OnePosition { stops: 35, .. }),
            "{e}"
        );
        assert!(e.to_string().contains("one rail position"));
    }
}

#[test]
fn too_few_points() {
    let stops: Vec<StopPoints> = (0..4)
        .map(|k| StopPoints {
            stop_index: k,
            travel_mm: 5.0 * k as f64,
            points_mm: vec![Point2::new(1.0, 500.0), Point2::new(-1.0, 500.0)],
        })
        .collect();
    for e in all_errors(&stops) {
        assert!(
            matches!(
                e,
                SolveError::TooFewPoints {
                    points: 8,
                    required: 9
                }
            ),
            "{e}"
        );
    }
}

#[test]
fn non_finite_input() {
    let mut stops = paper_like();
    stops[3].points_mm[4].y = f64::NAN;
    for e in all_errors(&stops) {
        assert!(
            matches!(e, SolveError::NonFinite { stop_index: 3, .. }),
            "{e}"
        );
        assert!(e.to_string().contains("point 4"), "{e}");
    }
    let mut stops = paper_like();
    stops[7].travel_mm = f64::INFINITY;
    for e in all_errors(&stops) {
        assert!(
            matches!(e, SolveError::NonFinite { stop_index: 7, .. }),
            "{e}"
        );
    }
}

#[test]
fn collinear_stops_are_degenerate() {
    // Every stop sees the same straight wall: no sphere.
    let stops: Vec<StopPoints> = (0..6)
        .map(|k| StopPoints {
            stop_index: k,
            travel_mm: 10.0 * k as f64,
            points_mm: (0..20)
                .map(|i| Point2::new(-50.0 + 5.0 * i as f64, 600.0))
                .collect(),
        })
        .collect();
    let errors = all_errors(&stops);
    assert_eq!(errors.len(), 3, "{errors:?}");
    for e in &errors {
        assert!(
            matches!(
                e,
                SolveError::Degenerate(_) | SolveError::TooFewStops { .. }
            ),
            "{e}"
        );
    }
    // The paper's circles fail on the collinear stops: they are skipped and counted.
    assert!(
        matches!(errors[2], SolveError::TooFewStops { usable: 0, .. }),
        "{}",
        errors[2]
    );
}

#[test]
fn coincident_points_are_degenerate() {
    let stops: Vec<StopPoints> = (0..5)
        .map(|k| StopPoints {
            stop_index: k,
            travel_mm: 10.0 * k as f64,
            points_mm: vec![Point2::new(3.0, 400.0); 10],
        })
        .collect();
    let errors = all_errors(&stops);
    assert_eq!(errors.len(), 3, "{errors:?}");
}

#[test]
fn missing_radius_and_bad_options() {
    let stops = paper_like();
    for r in [f64::NAN, 0.0, -114.0] {
        let e = joint::solve(&stops, &JointOptions::with_radius(r)).expect_err("radius");
        assert!(matches!(e, SolveError::MissingRadius { .. }), "{e}");
        let e = paper::solve(&stops, &PaperOptions::with_radius(r)).expect_err("radius");
        assert!(matches!(e, SolveError::MissingRadius { .. }), "{e}");
    }
    // A free radius needs none.
    let opts = JointOptions {
        free_radius: true,
        ..JointOptions::default()
    };
    assert!(joint::solve(&stops, &opts).is_ok());
    let opts = JointOptions {
        loss: Loss::Huber { scale_mm: 0.0 },
        ..JointOptions::with_radius(114.0)
    };
    assert!(matches!(
        joint::solve(&stops, &opts),
        Err(SolveError::InvalidOption(_))
    ));
    let opts = PaperOptions {
        tolerance: f64::NAN,
        ..PaperOptions::with_radius(114.0)
    };
    assert!(matches!(
        paper::solve(&stops, &opts),
        Err(SolveError::InvalidOption(_))
    ));
}

#[test]
fn two_rail_positions_are_enough_for_the_closed_form() {
    // Three stops, two positions (a revisit of stop 0): determined; the paper's eq. 7 is not.
    let mut scene = Scene::paper_like();
    scene.noise = None;
    scene.travels_mm = vec![0.0, 60.0, 0.0];
    let stops = scene.scan(&mut ChaCha20Rng::seed_from_u64(3));
    let est = initial::closed_form(&stops, Some(114.0), RailToward::PlusZ).expect("closed form");
    assert!((est.direction - scene.direction).norm() < 1e-8);
    let sol = joint::solve(&stops, &JointOptions::with_radius(114.0)).expect("joint");
    assert!((sol.direction - scene.direction).norm() < 1e-8);
    let e = paper::solve(&stops, &PaperOptions::with_radius(114.0)).expect_err("paper");
    assert!(matches!(e, SolveError::Degenerate(_)), "{e}");
}
