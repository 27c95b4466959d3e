//! Automatic sphere finding on simulated sessions, scored against the simulator's truth
//! (which returns are clean sphere hits).

use nalgebra::Vector3;
use railcal::model::{Scan, Session};
use railcal::sim::{Truth, scenario, simulate};
use railcal::solver::joint::{self, JointOptions};
use railcal::solver::sphere_find::{FindOptions, SphereDetection, find_sphere};

/// Precision and recall of a detection against the truth's clean sphere hits.
#[derive(Debug, Clone, Copy)]
struct Score {
    selected: usize,
    true_positive: usize,
    truth: usize,
}

impl Score {
    fn precision(&self) -> f64 {
        self.true_positive as f64 / self.selected.max(1) as f64
    }
    fn recall(&self) -> f64 {
        self.true_positive as f64 / self.truth.max(1) as f64
    }
}

fn score(det: &SphereDetection, truth: &Truth) -> Score {
    let mut s = Score {
        selected: 0,
        true_positive: 0,
        truth: truth.stats.clean_sphere_returns,
    };
    for stop in &det.stops {
        for &(scan, i) in &stop.returns {
            s.selected += 1;
            if truth.sphere_hits[stop.stop_index][scan][i] {
                s.true_positive += 1;
            }
        }
    }
    s
}

fn angle_deg(a: &Vector3<f64>, b: &[f64; 3]) -> f64 {
    let b = Vector3::new(b[0], b[1], b[2]).normalize();
    a.normalize().dot(&b).clamp(-1.0, 1.0).acos().to_degrees()
}

fn run(session: &Session) -> SphereDetection {
    find_sphere(
        &session.stops,
        session.sphere_radius_mm.expect("radius"),
        session.rail_toward,
        &FindOptions::default(),
    )
    .expect("sphere found")
}

/// Finds the sphere in `name` (seed), checks precision/recall and that a joint fit on the
/// selection lands near the true v. Returns the score.
fn check_scenario(name: &str, seed: u64, min_precision: f64, min_recall: f64) -> Score {
    let cfg = scenario(name).expect("scenario");
    let (session, truth) = simulate(&cfg, seed);
    let det = run(&session);
    let s = score(&det, &truth);
    let stops = det.stop_points();
    let sol = joint::solve(
        &stops,
        &JointOptions {
            rail_toward: session.rail_toward,
            ..JointOptions::with_radius(session.sphere_radius_mm.expect("radius"))
        },
    )
    .expect("joint solve");
    let err = angle_deg(&sol.direction, &truth.direction);
    eprintln!(
        "{name} seed {seed}: selected {} truth {} tp {} precision {:.4} recall {:.4}; \
         v error {err:.3} deg (sigma {:.3}); warnings {:?}",
        s.selected,
        s.truth,
        s.true_positive,
        s.precision(),
        s.recall(),
        sol.direction_sigma_deg,
        det.warnings
    );
    assert!(s.truth > 0, "vacuous: no sphere hits in {name}");
    assert!(
        s.precision() >= min_precision,
        "{name}: precision {} < {min_precision}",
        s.precision()
    );
    assert!(
        s.recall() >= min_recall,
        "{name}: recall {} < {min_recall}",
        s.recall()
    );
    let tol = (4.0 * sol.direction_sigma_deg).max(0.05);
    assert!(err < tol, "{name}: v off by {err} deg > {tol}");
    s
}

#[test]
fn paper_like() {
    check_scenario("paper-like", 1, 0.995, 0.98);
}

#[test]
fn cluttered() {
    check_scenario("cluttered", 2, 0.995, 0.97);
}

#[test]
fn distractor_pole_is_not_taken() {
    check_scenario("distractor", 3, 0.99, 0.95);
}

#[test]
fn one_sided() {
    check_scenario("one-sided", 4, 0.995, 0.97);
}

#[test]
fn tilted() {
    check_scenario("tilted", 5, 0.99, 0.95);
}

#[test]
fn minus_z() {
    check_scenario("minus-z", 6, 0.995, 0.97);
}

#[test]
fn faults_mixed_pixels_outliers_revolutions_shuffled() {
    check_scenario("faults", 7, 0.98, 0.9);
}

#[test]
fn wrong_label() {
    check_scenario("wrong-label", 8, 0.98, 0.9);
}

#[test]
fn noise_free() {
    check_scenario("noise-free", 9, 0.999, 0.99);
}

#[test]
fn several_seeds_of_the_hard_scenarios() {
    for seed in 100..104 {
        for name in ["cluttered", "distractor", "faults", "tilted"] {
            check_scenario(name, seed, 0.98, 0.9);
        }
    }
}

#[test]
fn stop_with_all_invalid_returns_is_tolerated() {
    let cfg = scenario("paper-like").expect("scenario");
    let (mut session, _) = simulate(&cfg, 11);
    for r in &mut session.stops[5].scans[0].range_mm {
        *r = 0.0;
    }
    session.stops[9].scans.clear();
    session.stops[12].scans = vec![Scan::default()];
    let det = run(&session);
    for k in [5, 9, 12] {
        assert!(det.stops[k].points_mm.is_empty());
        assert_eq!(det.stops[k].note.as_deref(), Some("no valid returns"));
    }
    assert!(
        det.warnings.iter().any(|w| w.contains("no valid returns")),
        "{:?}",
        det.warnings
    );
    assert_eq!(det.stops.len(), session.stops.len());
    assert_eq!(det.stop_points().len(), session.stops.len() - 3);
}
