//! Automatic sphere finding on the two sample sessions (copies of ../shared/data in tests/data), scored against
//! their truth files (per-stop clean sphere return counts).

use nalgebra::Vector3;
use railcal::model::Session;
use railcal::solver::joint::{self, JointOptions};
use railcal::solver::sphere_find::{FindOptions, find_sphere};

const DATA_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data");

fn load(name: &str) -> Option<(Session, serde_json::Value)> {
    let session = std::fs::read(format!("{DATA_DIR}/{name}.session.json")).ok()?;
    let truth = std::fs::read(format!("{DATA_DIR}/{name}.truth.json")).ok()?;
    Some((
        serde_json::from_slice(&session).expect("session parses"),
        serde_json::from_slice(&truth).expect("truth parses"),
    ))
}

fn check_counts(name: &str) {
    let Some((session, truth)) = load(name) else {
        panic!("sample data {name} missing from {DATA_DIR}");
    };
    let clean: Vec<usize> = truth["stats"]["clean_sphere_returns_per_stop"]
        .as_array()
        .expect("counts")
        .iter()
        .map(|v| v.as_u64().expect("count") as usize)
        .collect();
    let det = find_sphere(
        &session.stops,
        session.sphere_radius_mm.expect("radius"),
        session.rail_toward,
        &FindOptions::default(),
    )
    .expect("sphere found");
    assert_eq!(det.stops.len(), clean.len());
    let mut worst = 0i64;
    for (s, &c) in det.stops.iter().zip(&clean) {
        let diff = s.points_mm.len() as i64 - c as i64;
        eprintln!(
            "{name} stop {:2}: found {:3} truth {:3} rej {:?} circle r {:?}",
            s.stop_index,
            s.points_mm.len(),
            c,
            s.rejected,
            s.circle.map(|c| c.circle.radius_mm)
        );
        worst = worst.max(diff.abs());
    }
    assert!(
        worst <= 3,
        "{name}: worst per-stop count difference {worst} > 3"
    );
    assert!(det.warnings.is_empty(), "{name}: {:?}", det.warnings);

    // A joint fit on the selection lands within 3 sigma of the true v.
    let sol = joint::solve(
        &det.stop_points(),
        &JointOptions {
            rail_toward: session.rail_toward,
            ..JointOptions::with_radius(session.sphere_radius_mm.expect("radius"))
        },
    )
    .expect("joint solve");
    let t: Vec<f64> = truth["direction"]
        .as_array()
        .expect("direction")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect();
    let truth_v = Vector3::new(t[0], t[1], t[2]).normalize();
    let err_deg = sol.direction.angle(&truth_v).to_degrees();
    eprintln!(
        "{name}: v error {err_deg:.3} deg, sigma {:.3} deg",
        sol.direction_sigma_deg
    );
    assert!(
        err_deg < 3.0 * sol.direction_sigma_deg,
        "{name}: v off by {err_deg} deg > 3 x {}",
        sol.direction_sigma_deg
    );
    // The preliminary sphere is a starting point, but a good one.
    let (v0, _) = det.preliminary.expect("preliminary");
    assert!(v0.angle(&truth_v).to_degrees() < 1.0);
}

#[test]
fn paper_like_counts_match_truth() {
    check_counts("paper_like");
}

#[test]
fn cluttered_counts_match_truth() {
    check_counts("cluttered");
}
