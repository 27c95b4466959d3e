//! Validation by measuring a known object (the paper's section 2.2) on simulated scenes
//! with ground truth: a box on a table scanned every 1 mm, assembled with the true v (the
//! measurement must match the box) and with v = (0, 0, 1) (the distortion must show, as
//! the shear of [`plane_seen_with_direction`] predicts).
#![allow(clippy::unwrap_used)] // test helpers may panic on bad fixtures

use nalgebra::Vector3;
use railcal::model::Session;
use railcal::sim::{self, BoxOnTable, TruePlane};
use railcal::solver::measure::{
    MeasureOptions, Measurement, RailCloud, angle_between_rad, is_near_parallel, measure_stops,
    plane_seen_with_direction,
};
use railcal::solver::planes::{PlaneOptions, fit_plane_indexed};
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;
use rand_distr::{Distribution, Normal};

const NOISE_FREE_MM: f64 = 1e-6;
const NOISE_FREE_DEG: f64 = 1e-6;
const ACCURACY_MM: f64 = 0.1;
const ACCURACY_DEG: f64 = 0.1;

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

fn session_of(b: &BoxOnTable, noise_free: bool, seed: u64) -> Session {
    let cfg = if noise_free {
        b.config().noise_free()
    } else {
        b.config()
    };
    sim::simulate(&cfg, seed).0
}

fn measure(session: &Session, v: &Vector3<f64>, sigma_deg: f64) -> Measurement {
    let opts = MeasureOptions {
        planes: PlaneOptions::default(),
        direction_sigma_deg: sigma_deg,
    };
    measure_stops(&session.stops, v, &opts).unwrap()
}

/// For every measured plane, the index of the true plane it is (normal within 1°, offset
/// within 3 mm), or `None`.
fn match_planes(m: &Measurement, truth: &[TruePlane]) -> Vec<Option<usize>> {
    m.planes
        .iter()
        .map(|p| {
            truth.iter().position(|t| {
                angle_between_rad(&p.normal, &v3(t.normal)).to_degrees() < 1.0
                    && (p.offset_mm - t.offset_mm).abs() < 3.0
            })
        })
        .collect()
}

/// Errors of every measured pair against the truth: (angle error in degrees, its reported
/// fit sigma, distance error in mm, its fit sigma), and the names of the planes.
struct PairError {
    names: String,
    angle_deg: f64,
    angle_sigma_fit_deg: f64,
    distance_mm: Option<f64>,
    distance_sigma_fit_mm: f64,
}

fn pair_errors(m: &Measurement, truth: &[TruePlane]) -> Vec<PairError> {
    let matched = match_planes(m, truth);
    let mut out = Vec::new();
    for q in &m.pairs {
        let (Some(ta), Some(tb)) = (matched[q.a], matched[q.b]) else {
            continue;
        };
        let (na, nb) = (v3(truth[ta].normal), v3(truth[tb].normal));
        let true_angle = angle_between_rad(&na, &nb).to_degrees();
        let distance = q.distance_mm.map(|d| {
            let s = na.dot(&nb).signum();
            d - (truth[ta].offset_mm - s * truth[tb].offset_mm).abs()
        });
        out.push(PairError {
            names: format!("{}|{}", truth[ta].name, truth[tb].name),
            angle_deg: q.angle_deg - true_angle,
            angle_sigma_fit_deg: q.angle_sigma_deg.fit,
            distance_mm: distance,
            distance_sigma_fit_mm: q.distance_sigma_mm.map_or(0.0, |s| s.fit),
        });
    }
    out
}

/// Checks the planes found: every one is a true plane, the table, the top and two side
/// faces among them; returns the pair errors.
fn check_box(m: &Measurement, truth: &[TruePlane], what: &str) -> Vec<PairError> {
    check_box_sides(m, truth, what, 2)
}

/// [`check_box`] with at least `min_sides` side faces found.
fn check_box_sides(
    m: &Measurement,
    truth: &[TruePlane],
    what: &str,
    min_sides: usize,
) -> Vec<PairError> {
    let matched = match_planes(m, truth);
    let names: Vec<&str> = matched
        .iter()
        .flatten()
        .map(|&i| truth[i].name.as_str())
        .collect();
    assert!(names.contains(&"table"), "{what}: {names:?}");
    assert!(names.contains(&"top"), "{what}: {names:?}");
    let sides = names.iter().filter(|n| n.starts_with(['+', '-'])).count();
    assert!(sides >= min_sides && sides <= 2, "{what}: {names:?}");
    let errors = pair_errors(m, truth);
    let planes = 2 + sides;
    assert!(
        errors.len() >= planes * (planes - 1) / 2,
        "{what}: {} pairs",
        errors.len()
    );
    assert!(
        errors
            .iter()
            .any(|e| e.names == "table|top" && e.distance_mm.is_some()),
        "{what}: the table and the top are a parallel pair"
    );
    errors
}

fn max_errors(errors: &[PairError]) -> (f64, f64) {
    let angle = errors.iter().map(|e| e.angle_deg.abs()).fold(0.0, f64::max);
    let dist = errors
        .iter()
        .filter_map(|e| e.distance_mm)
        .map(f64::abs)
        .fold(0.0, f64::max);
    (angle, dist)
}

/// A smaller box at another pose, rail direction and roll of the lidar.
fn other_cuboid() -> BoxOnTable {
    BoxOnTable {
        name: "cuboid".to_owned(),
        size_mm: [180.0, 120.0, 90.0],
        yaw_deg: 30.0,
        center_mm: [220.0, 260.0],
        table_below_mm: 350.0,
        direction: [-0.035, 0.05, 1.0],
        up_hint: [0.15, 1.0, 0.0],
        floor_below_mm: None,
        ..BoxOnTable::paper()
    }
}

/// A larger box at yet another pose (faces 35° and 55° from the scan planes).
fn big_cuboid() -> BoxOnTable {
    BoxOnTable {
        name: "big cuboid".to_owned(),
        size_mm: [260.0, 180.0, 150.0],
        yaw_deg: -35.0,
        center_mm: [260.0, 330.0],
        table_below_mm: 400.0,
        direction: [0.04, 0.03, 1.0],
        up_hint: [-0.1, 1.0, 0.0],
        ..BoxOnTable::paper()
    }
}

#[test]
fn noise_free_boxes_measure_exactly_with_the_true_direction() {
    for (what, b) in [
        ("paper box", BoxOnTable::paper()),
        ("cuboid", other_cuboid()),
        ("big cuboid", big_cuboid()),
    ] {
        let session = session_of(&b, true, 1);
        let v = v3(b.config().unit_direction().unwrap());
        let m = measure(&session, &v, 0.0);
        let errors = check_box(&m, &b.true_planes(), what);
        let (angle, dist) = max_errors(&errors);
        assert!(angle < NOISE_FREE_DEG, "{what}: angle error {angle}°");
        assert!(dist < NOISE_FREE_MM, "{what}: distance error {dist} mm");
        let height = m
            .pairs
            .iter()
            .find_map(|q| q.distance_mm.filter(|d| (d - b.size_mm[2]).abs() < 1.0))
            .unwrap();
        assert!(
            (height - b.size_mm[2]).abs() < NOISE_FREE_MM,
            "{what}: {height}"
        );
    }
}

/// Checks every pair error against `max_angle_deg`/`max_mm` and against `k` reported
/// (fit) sigmas.
fn check_noisy(what: &str, errors: &[PairError], max_angle_deg: f64, max_mm: f64, k: f64) {
    for e in errors {
        let a = e.angle_deg.abs();
        assert!(a < max_angle_deg, "{what} {}: angle error {a}°", e.names);
        assert!(
            a < k * e.angle_sigma_fit_deg,
            "{what} {}: angle error {a}° > {k} × {}°",
            e.names,
            e.angle_sigma_fit_deg
        );
        if let Some(d) = e.distance_mm {
            assert!(d.abs() < max_mm, "{what} {}: distance error {d}", e.names);
            assert!(
                d.abs() < k * e.distance_sigma_fit_mm,
                "{what} {}: distance error {d} > {k} × {}",
                e.names,
                e.distance_sigma_fit_mm
            );
        }
    }
}

#[test]
fn noisy_boxes_measure_within_a_tenth_and_three_reported_sigma() {
    // The paper's box and a large cuboid: the paper's criterion (0.1 mm, 0.1°), and the
    // errors within 3 reported sigma (with the true v only the fit contributes).
    for (what, b, seed) in [
        ("paper box", BoxOnTable::paper(), 11),
        ("paper box", BoxOnTable::paper(), 12),
        ("big cuboid", big_cuboid(), 13),
        ("big cuboid", big_cuboid(), 14),
    ] {
        let session = session_of(&b, false, seed);
        let v = v3(b.config().unit_direction().unwrap());
        let m = measure(&session, &v, 0.0);
        let errors = check_box(&m, &b.true_planes(), what);
        check_noisy(what, &errors, ACCURACY_DEG, ACCURACY_MM, 3.0);
        for p in &m.planes {
            assert!(p.rms_mm < 1.0, "{what}: rms {}", p.rms_mm);
        }
    }
}

#[test]
fn a_small_box_among_clutter_is_found_and_measured_within_its_sigma() {
    // 180 × 120 × 90 mm with a wall, a pole and a ball: the table, the top and the side
    // faces are found among the clutter, and none of the clutter is taken for a plane but
    // the wall. Known limit: a small face whose infinite plane also cuts the clutter can be
    // lost (its candidate takes in the clutter's points and fails the planarity checks),
    // so one side face is required here. Its side faces, 120 × 90 mm seen obliquely, have
    // a noise-limited sigma of ~0.12°: the check is against the reported sigma.
    for (b, seed) in [
        (
            BoxOnTable {
                clutter: true,
                ..other_cuboid()
            },
            21,
        ),
        (
            BoxOnTable {
                clutter: true,
                yaw_deg: -40.0,
                ..other_cuboid()
            },
            22,
        ),
    ] {
        let session = session_of(&b, false, seed);
        let v = v3(b.config().unit_direction().unwrap());
        let m = measure(&session, &v, 0.0);
        let what = format!("cluttered cuboid yaw {}", b.yaw_deg);
        let errors = check_box_sides(&m, &b.true_planes(), &what, 1);
        check_noisy(&what, &errors, 0.5, ACCURACY_MM, 3.5);
        // Every plane found is the box, the table or the wall.
        let [_, lateral, _] = b.axes();
        let matched = match_planes(&m, &b.true_planes());
        for (p, t) in m.planes.iter().zip(&matched) {
            let wall = angle_between_rad(&p.normal, &-lateral).to_degrees() < 1.0
                && (p.offset_mm + 1050.0).abs() < 3.0;
            assert!(t.is_some() || wall, "{what}: a spurious plane {p:?}");
        }
    }
}

#[test]
fn without_calibration_the_box_is_sheared_as_predicted() {
    let b = BoxOnTable::paper();
    let session = session_of(&b, true, 1);
    let true_v = v3(b.config().unit_direction().unwrap());
    let naive = Vector3::z();
    let m = measure(&session, &naive, 0.0);
    // The true planes as the naive assembly must show them.
    let predicted: Vec<TruePlane> = b
        .true_planes()
        .into_iter()
        .map(|t| {
            let (n, d) =
                plane_seen_with_direction(&v3(t.normal), t.offset_mm, &true_v, &naive).unwrap();
            TruePlane {
                normal: [n.x, n.y, n.z],
                offset_mm: d,
                ..t
            }
        })
        .collect();
    let errors = check_box(&m, &predicted, "naive");
    let (angle, dist) = max_errors(&errors);
    assert!(angle < NOISE_FREE_DEG, "naive vs prediction: {angle}°");
    assert!(dist < NOISE_FREE_MM, "naive vs prediction: {dist} mm");
    // And the distortion is plain against the real box: right angles off by degrees.
    let against_truth = pair_errors(&m, &b.true_planes());
    assert!(
        against_truth.is_empty(),
        "the naive planes are not the true ones"
    );
    let worst = m
        .pairs
        .iter()
        .filter(|q| !is_near_parallel(q.angle_deg))
        .map(|q| (q.angle_deg - 90.0).abs())
        .fold(0.0, f64::max);
    assert!(worst > 2.0, "naive right angles off by only {worst}°");
}

#[test]
fn direction_sigma_matches_a_monte_carlo_over_the_cone() {
    // The sigma-point contribution of v against 4000 draws of v from the cone, pushed
    // through the exact shear prediction of the true planes.
    let b = BoxOnTable::paper();
    let session = session_of(&b, true, 1);
    let v = v3(b.config().unit_direction().unwrap());
    let sigma_deg = 0.3;
    let m = measure(&session, &v, sigma_deg);
    let truth = b.true_planes();
    let matched = match_planes(&m, &truth);
    let e1 = v.cross(&Vector3::x()).normalize();
    let e2 = v.cross(&e1);
    let per_axis = Normal::new(0.0, sigma_deg.to_radians() / 2f64.sqrt()).unwrap();
    let mut rng = ChaCha20Rng::seed_from_u64(3);
    let draws: Vec<Vector3<f64>> = (0..4000)
        .map(|_| (v + e1 * per_axis.sample(&mut rng) + e2 * per_axis.sample(&mut rng)).normalize())
        .collect();
    let mut checked = 0;
    for q in &m.pairs {
        let (Some(ta), Some(tb)) = (matched[q.a], matched[q.b]) else {
            continue;
        };
        let (sum_a, sum_d) = draws.iter().fold((0.0, 0.0), |(sa, sd), w| {
            let (na, da) =
                plane_seen_with_direction(&v3(truth[ta].normal), truth[ta].offset_mm, &v, w)
                    .unwrap();
            let (nb, db) =
                plane_seen_with_direction(&v3(truth[tb].normal), truth[tb].offset_mm, &v, w)
                    .unwrap();
            let angle = angle_between_rad(&na, &nb).to_degrees();
            let true_angle =
                angle_between_rad(&v3(truth[ta].normal), &v3(truth[tb].normal)).to_degrees();
            let dist = (da - na.dot(&nb).signum() * db).abs();
            let true_dist = (truth[ta].offset_mm - truth[tb].offset_mm).abs();
            (
                sa + (angle - true_angle).powi(2),
                sd + (dist - true_dist).powi(2),
            )
        });
        let rms_angle = (sum_a / draws.len() as f64).sqrt();
        let reported = q.angle_sigma_deg.direction;
        if is_near_parallel(q.angle_deg) {
            // The angle of parallel planes stays 0 under a shear of both.
            assert!(
                reported < 1e-3 && rms_angle < 1e-3,
                "{reported} {rms_angle}"
            );
            let rms_dist = (sum_d / draws.len() as f64).sqrt();
            let reported_d = q.distance_sigma_mm.unwrap().direction;
            assert!(
                (reported_d / rms_dist - 1.0).abs() < 0.1,
                "{}|{}: distance σ_v {reported_d} vs Monte Carlo {rms_dist}",
                truth[ta].name,
                truth[tb].name
            );
        } else {
            assert!(
                (reported / rms_angle - 1.0).abs() < 0.1,
                "{}|{}: angle σ_v {reported}° vs Monte Carlo {rms_angle}°",
                truth[ta].name,
                truth[tb].name
            );
        }
        checked += 1;
    }
    assert!(checked >= 6, "{checked} pairs checked");
}

#[test]
fn a_picked_region_fits_the_same_plane() {
    // The GUI's region pick: fit_plane_indexed on a subset of the cloud.
    let b = BoxOnTable::paper();
    let session = session_of(&b, false, 5);
    let v = v3(b.config().unit_direction().unwrap());
    let m = measure(&session, &v, 0.0);
    let cloud = RailCloud::from_stops(&session.stops).assemble(&v);
    let top = &m.planes[1];
    let half: Vec<usize> = top.inliers.iter().copied().step_by(2).collect();
    let picked = fit_plane_indexed(&cloud, &half).unwrap();
    let angle = angle_between_rad(&picked.normal, &top.normal).to_degrees();
    let angle = angle.min(180.0 - angle);
    assert!(
        angle < 3.0 * top.covariance.normal_sigma_deg() * 2f64.sqrt(),
        "{angle}°"
    );
    assert_eq!(picked.inliers.len(), half.len());
}

#[test]
fn extraction_is_deterministic() {
    let b = other_cuboid();
    let session = session_of(&b, false, 2);
    let v = v3(b.config().unit_direction().unwrap());
    let m1 = measure(&session, &v, 0.1);
    let m2 = measure(&session, &v, 0.1);
    assert_eq!(m1, m2);
}

/// The paper's box swept continuously, 0-499 mm forward and back at 20 mm/s with a true
/// 20 ms offset (every face seen from both directions, one revolution per 2 mm each way).
fn swept_box(seed: u64) -> (railcal::model::Session, BoxOnTable) {
    use railcal::sim::continuous::{
        ContinuousConfig, continuous_scenario, try_simulate_continuous,
    };
    let b = BoxOnTable::paper();
    let sweep = continuous_scenario("continuous").unwrap().sweep;
    let cfg = ContinuousConfig {
        base: b.config(),
        sweep: railcal::sim::continuous::Sweep {
            start_mm: 0.0,
            end_mm: 499.0,
            ..sweep
        },
    };
    (try_simulate_continuous(&cfg, seed).unwrap().0, b)
}

fn measure_swept(session: &Session, v: &Vector3<f64>, offset_s: f64) -> Measurement {
    use railcal::solver::assemble::Placement;
    use railcal::solver::measure::measure_cloud;
    let placement = Placement::for_session(session, offset_s).unwrap();
    let cloud = RailCloud::from_session(session, &placement).unwrap();
    let opts = MeasureOptions {
        planes: PlaneOptions::default(),
        direction_sigma_deg: 0.0,
    };
    measure_cloud(&cloud, v, &opts).unwrap()
}

/// The box swept continuously measures as the stop-and-go box does with the true v and the
/// true (or a calibrated) time offset: height within 0.1 mm, right angles within 0.1°.
/// With the offset forced to 0 every return is ẋτ = 0.4 mm off along v, forward and back in
/// opposite directions, so each face not parallel to v is seen twice: the forward and the
/// backward copy of a side face at yaw 45° lie 2ẋτ|n·v| = 0.57 mm apart. (The pair figures
/// barely move: each copy is a translation of its pass at constant speed, and a plane fitted
/// to both lies between them.)
#[test]
fn a_box_swept_continuously_measures_with_the_offset_and_shears_without() {
    let (session, b) = swept_box(21);
    let v = v3(b.config().unit_direction().unwrap());
    let truth = b.true_planes();
    // 21.4 ms: the offset `railcal solve` calibrates on the "continuous" sphere sweep (seed 1,
    // README), 1.4 ms from the truth.
    for offset_s in [0.020, 0.021_444] {
        let m = measure_swept(&session, &v, offset_s);
        let what = format!("offset {offset_s} s");
        let errors = check_box(&m, &truth, &what);
        let (angle, dist) = max_errors(&errors);
        let gap = pass_gap_mm(&session, &m, &truth, &v, offset_s);
        eprintln!(
            "{what}: max angle error {angle:.4}°, max distance error {dist:.4} mm, forward/back gap of the side faces {gap:.3} mm"
        );
        assert!(angle < ACCURACY_DEG, "{what}: {angle}° < {ACCURACY_DEG}°?");
        assert!(dist < ACCURACY_MM, "{what}: {dist} mm < {ACCURACY_MM} mm?");
        // Noise alone gives ~0.07 mm; 1.4 ms of offset error adds 2ẋδτ|n·v| = 0.04 mm.
        assert!(gap < 0.15, "{what}: the passes agree: {gap} mm");
    }
    let held = measure_swept(&session, &v, 0.0);
    let (angle, dist) = max_errors(&check_box(&held, &truth, "held"));
    let gap = pass_gap_mm(&session, &held, &truth, &v, 0.0);
    eprintln!(
        "offset held at 0: max angle error {angle:.4}°, max distance error {dist:.4} mm, forward/back gap of the side faces {gap:.3} mm"
    );
    let predicted = 2.0 * 20.0 * 0.020 * 45f64.to_radians().cos();
    assert!(
        (gap - predicted).abs() < 0.1,
        "the shear shows: {gap} mm against 2ẋτ|n·v| = {predicted} mm"
    );
}

/// The largest distance between a side face fitted to the forward pass's returns and the
/// same face fitted to the backward pass's (the pass from the track's speed at the
/// revolution's first return), measured along the face's normal at the forward fit's centre.
fn pass_gap_mm(
    session: &Session,
    m: &Measurement,
    truth: &[TruePlane],
    v: &Vector3<f64>,
    offset_s: f64,
) -> f64 {
    use railcal::solver::assemble::Placement;
    let placement = Placement::for_session(session, offset_s).unwrap();
    let cloud = RailCloud::from_session(session, &placement).unwrap();
    let points = cloud.assemble(v);
    let track = session.rail_track.as_ref().unwrap();
    let forward: Vec<bool> = session
        .stops
        .iter()
        .map(|s| {
            let t0 = s.scans[0].t_s.as_ref().unwrap()[0];
            track.sample(t0 + offset_s).unwrap().speed_mm_s > 0.0
        })
        .collect();
    let matched = match_planes(m, truth);
    let mut gaps = Vec::new();
    for (p, t) in m.planes.iter().zip(&matched) {
        if !t.is_some_and(|i| truth[i].name.starts_with(['+', '-', '−'])) {
            continue;
        }
        let (fw, bw): (Vec<usize>, Vec<usize>) = p
            .inliers
            .iter()
            .partition(|&&i| forward[cloud.stop_index[i]]);
        let a = fit_plane_indexed(&points, &fw).unwrap();
        let b = fit_plane_indexed(&points, &bw).unwrap();
        let centre = fw
            .iter()
            .fold(Vector3::zeros(), |c, &i| c + points[i].coords)
            / fw.len() as f64;
        let s = a.normal.dot(&b.normal).signum();
        gaps.push(
            (a.normal.dot(&centre) - a.offset_mm - s * (b.normal.dot(&centre) - b.offset_mm)).abs(),
        );
    }
    assert!(!gaps.is_empty(), "side faces found");
    gaps.into_iter().fold(0.0, f64::max)
}
