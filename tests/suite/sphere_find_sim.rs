//! Automatic sphere finding on simulated sessions, scored against the simulator's truth
//! (which returns are clean sphere hits).

use nalgebra::Vector3;
use railcal::model::{Scan, Session};
use railcal::sim::{CylinderShape, ObjectId, ReturnKind, Truth, scenario, simulate};
use railcal::solver::joint::{self, JointOptions};
use railcal::solver::sphere_find::{FindError, FindOptions, Roi, SphereDetection, find_sphere};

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
    check_scenario("wrong-label", 8, 0.995, 0.98);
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

/// Finds with `opts` and returns the detection with its score.
fn find_and_score(
    session: &Session,
    truth: &Truth,
    opts: &FindOptions,
) -> (SphereDetection, Score) {
    let det = find_sphere(
        &session.stops,
        session.sphere_radius_mm.expect("radius"),
        session.rail_toward,
        opts,
    )
    .expect("sphere found");
    let s = score(&det, truth);
    (det, s)
}

/// Number of stops whose selected returns (of scan 0) form more than one run of
/// neighbouring beams, i.e. arcs split by something in front of the ball.
fn split_stops(det: &SphereDetection, session: &Session) -> usize {
    det.stops
        .iter()
        .filter(|s| {
            let n = session.stops[s.stop_index].scans[0].range_mm.len();
            let mut idx: Vec<usize> = s.returns.iter().filter(|r| r.0 == 0).map(|r| r.1).collect();
            idx.sort_unstable();
            // Gaps between consecutive selected beams, circularly; one gap is the rest of
            // the revolution, more than one (beyond dropouts) is a split arc.
            let gaps = idx
                .windows(2)
                .map(|w| w[1] - w[0])
                .chain(idx.first().zip(idx.last()).map(|(f, l)| f + n - l))
                .filter(|&g| g > 4)
                .count();
            gaps > 1
        })
        .count()
}

#[test]
fn an_occluder_splitting_every_arc_is_recovered_by_reselection() {
    let mut cfg = scenario("paper-like").expect("scenario");
    let v = cfg.direction;
    let c = cfg.scene.sphere.as_ref().expect("sphere").center_mm;
    // A 12 mm pole halfway between the lidar and the ball, in front of its centre: every
    // stop sees the ball as two arcs.
    cfg.scene.cylinders.push(CylinderShape {
        name: "occluder".into(),
        // Through (c_x/2, c_y/2, 0), along v (the scene's "up").
        base_mm: [
            0.5 * c[0] - 1000.0 * v[0],
            0.5 * c[1] - 1000.0 * v[1],
            -1000.0 * v[2],
        ],
        axis: v,
        radius_mm: 12.0,
        height_mm: None,
        reflectivity: 0.6,
    });
    let (session, truth) = simulate(&cfg, 21);
    let (det, s) = find_and_score(&session, &truth, &FindOptions::default());
    let split = split_stops(&det, &session);
    eprintln!(
        "occluded: precision {:.4} recall {:.4}, {split} split stops",
        s.precision(),
        s.recall()
    );
    assert!(
        split >= session.stops.len() - 2,
        "only {split} stops split: the test is vacuous"
    );
    assert!(s.precision() >= 0.995, "precision {}", s.precision());
    assert!(s.recall() >= 0.98, "recall {}", s.recall());
    // The occluder's returns are background, not sphere.
    for stop in &det.stops {
        assert!(stop.rejected.background > 0);
    }
}

#[test]
fn cluttered_pole_partly_occluding_is_handled() {
    let cfg = scenario("cluttered").expect("scenario");
    let (session, truth) = simulate(&cfg, 22);
    let (_, s) = find_and_score(&session, &truth, &FindOptions::default());
    assert!(s.precision() >= 0.995 && s.recall() >= 0.98, "{s:?}");
}

#[test]
fn a_noisier_lidar_than_configured_is_still_found() {
    let mut cfg = scenario("cluttered").expect("scenario");
    cfg.lidar.noise.sigma_mm = 2.5;
    let (session, truth) = simulate(&cfg, 23);
    // The finder is told the default (0.8 mm) noise: it must notice and widen.
    let (det, s) = find_and_score(&session, &truth, &FindOptions::default());
    eprintln!(
        "noisy: sigma used {:.2} mm, scale {:.2}, precision {:.4} recall {:.4}",
        det.range_sigma_mm,
        det.residual_scale,
        s.precision(),
        s.recall()
    );
    assert!(
        det.range_sigma_mm > 1.8,
        "noise not noticed: {}",
        det.range_sigma_mm
    );
    assert!(s.precision() >= 0.98 && s.recall() >= 0.95, "{s:?}");
    assert!(
        det.warnings.iter().any(|w| w.contains("range noise")),
        "{:?}",
        det.warnings
    );
}

#[test]
fn mixed_pixels_and_near_outliers_are_rejected() {
    let mut cfg = scenario("paper-like").expect("scenario");
    cfg.lidar.mixed_pixel_prob = 1.0;
    cfg.lidar.outlier_prob = 0.05;
    // Outliers within ±40 mm of the true range: many land near the ball.
    cfg.lidar.outlier_spread_mm = Some(40.0);
    let (session, truth) = simulate(&cfg, 24);
    assert!(
        truth.stats.mixed_pixels > 30,
        "vacuous: {} mixed pixels",
        truth.stats.mixed_pixels
    );
    let (det, s) = find_and_score(&session, &truth, &FindOptions::default());
    let silhouette: usize = det.stops.iter().map(|s| s.rejected.silhouette).sum();
    let gated: usize = det.stops.iter().map(|s| s.rejected.residual_gate).sum();
    eprintln!(
        "mixed/outliers: {} mixed, {} outliers; precision {:.4} recall {:.4}; rejected \
         silhouette {silhouette}, residual {gated}",
        truth.stats.mixed_pixels,
        truth.stats.outliers,
        s.precision(),
        s.recall()
    );
    assert!(s.precision() >= 0.98, "precision {}", s.precision());
    assert!(s.recall() >= 0.95, "recall {}", s.recall());
    assert!(
        silhouette > 0 && gated > 0,
        "rejections not reported: {silhouette} {gated}"
    );
}

#[test]
fn roi_override_restricts_the_search() {
    let cfg = scenario("distractor").expect("scenario");
    let (session, truth) = simulate(&cfg, 25);
    let c = cfg.scene.sphere.as_ref().expect("sphere").center_mm;
    let dir_deg = c[1].atan2(c[0]).to_degrees();
    let dist = c[0].hypot(c[1]);
    let roi: Roi = format!(
        "{}:{}:{}:{}",
        dir_deg - 20.0,
        dir_deg + 20.0,
        dist - 250.0,
        dist + 150.0
    )
    .parse()
    .expect("roi");
    let opts = FindOptions {
        roi: Some(roi),
        ..FindOptions::default()
    };
    let (det, s) = find_and_score(&session, &truth, &opts);
    assert!(s.precision() >= 0.995 && s.recall() >= 0.98, "{s:?}");
    for stop in &det.stops {
        assert!(stop.rejected.outside_roi > 0);
        for p in &stop.points_mm {
            let a = p.y.atan2(p.x).to_degrees();
            assert!(
                (a - dir_deg).abs() <= 20.0 + 1e-9,
                "point at {a} deg outside the ROI"
            );
        }
    }
    // An ROI that holds only the distractor pole: no sphere there, and a clear error.
    let pole = &cfg.scene.cylinders[0];
    let pole_deg = pole.base_mm[1].atan2(pole.base_mm[0]).to_degrees();
    let pole_roi: Roi = format!("{}:{}:0:8000", pole_deg - 6.0, pole_deg + 6.0)
        .parse()
        .expect("roi");
    let err = find_sphere(
        &session.stops,
        114.0,
        session.rail_toward,
        &FindOptions {
            roi: Some(pole_roi),
            ..FindOptions::default()
        },
    )
    .expect_err("the pole is not the sphere");
    eprintln!("pole-only ROI: {err}");
    assert!(
        matches!(err, FindError::NoSphere(_) | FindError::TooFewStops { .. }),
        "{err}"
    );
}

#[test]
fn no_sphere_at_all_is_a_clear_error() {
    let mut cfg = scenario("distractor").expect("scenario");
    cfg.scene.sphere = None;
    cfg.file_sphere_radius_mm = Some(114.0);
    let (session, _) = simulate(&cfg, 26);
    let err = find_sphere(
        &session.stops,
        114.0,
        session.rail_toward,
        &FindOptions::default(),
    )
    .expect_err("no sphere in the scene");
    let msg = err.to_string();
    eprintln!("no sphere: {msg}");
    assert!(
        matches!(err, FindError::NoSphere(_) | FindError::TooFewStops { .. }),
        "{msg}"
    );
    assert!(msg.contains("114"), "the message names the radius: {msg}");
}

#[test]
fn bad_arguments_are_errors() {
    let cfg = scenario("paper-like").expect("scenario");
    let (mut session, _) = simulate(&cfg, 27);
    let o = FindOptions::default();
    let t = session.rail_toward;
    for r in [0.0, -5.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            find_sphere(&session.stops, r, t, &o),
            Err(FindError::InvalidRadius(_))
        ));
    }
    assert_eq!(find_sphere(&[], 114.0, t, &o), Err(FindError::NoStops));
    let bad_roi = Roi {
        angle_min_deg: 10.0,
        angle_max_deg: 10.0,
        range_min_mm: 0.0,
        range_max_mm: 1.0,
    };
    assert!(matches!(
        find_sphere(
            &session.stops,
            114.0,
            t,
            &FindOptions {
                roi: Some(bad_roi),
                ..o.clone()
            }
        ),
        Err(FindError::InvalidRoi(_))
    ));
    session.stops[3].rail_mm = f64::NAN;
    assert!(matches!(
        find_sphere(&session.stops, 114.0, t, &o),
        Err(FindError::InvalidRail { stop: 3, .. })
    ));
    // All stops at one rail position: the track cannot be told from a pole.
    for s in &mut session.stops {
        s.rail_mm = 7.0;
    }
    let err = find_sphere(&session.stops, 114.0, t, &o).expect_err("one position");
    eprintln!("one position: {err}");
}

/// Correctness on the big scenario; its speed is `examples/find_scaling`'s to show (a timed
/// test on a shared machine proves nothing).
#[test]
fn big_session_is_found() {
    let cfg = scenario("big").expect("scenario");
    let (session, truth) = simulate(&cfg, 28);
    let opts = FindOptions::default();
    let det = find_sphere(&session.stops, 114.0, session.rail_toward, &opts).expect("found");
    let s = score(&det, &truth);
    eprintln!(
        "big: {} stops, precision {:.4} recall {:.4}",
        session.stops.len(),
        s.precision(),
        s.recall()
    );
    assert!(s.precision() >= 0.995 && s.recall() >= 0.99, "{s:?}");
}

/// Moves the scenario's sphere to `xy` (the scan plane `2` mm below its centre at the
/// middle stop).
fn move_sphere(cfg: &mut railcal::sim::SimConfig, xy: [f64; 2]) {
    let v = Vector3::from(cfg.direction).normalize();
    let (first, last) = (cfg.rail_mm[0], cfg.rail_mm[cfg.rail_mm.len() - 1]);
    let c = Vector3::new(xy[0], xy[1], 2.0) + v * ((first + last) / 2.0 - first);
    cfg.scene.sphere.as_mut().expect("sphere").center_mm = [c.x, c.y, c.z];
}

/// A pole of radius `r` through (x, y, 0), parallel to the rail.
fn pole(cfg: &railcal::sim::SimConfig, xy: [f64; 2], r: f64) -> CylinderShape {
    let v = Vector3::from(cfg.direction).normalize();
    let b = Vector3::new(xy[0], xy[1], 0.0) - v * 1000.0;
    CylinderShape {
        name: format!("pole r={r}"),
        base_mm: [b.x, b.y, b.z],
        axis: cfg.direction,
        radius_mm: r,
        height_mm: None,
        reflectivity: 0.6,
    }
}

fn check_config(cfg: &railcal::sim::SimConfig, seed: u64, what: &str) -> (SphereDetection, Score) {
    let (session, truth) = simulate(cfg, seed);
    let (det, s) = find_and_score(&session, &truth, &FindOptions::default());
    eprintln!(
        "{what}: precision {:.4} recall {:.4}",
        s.precision(),
        s.recall()
    );
    assert!(s.truth > 0, "vacuous");
    assert!(
        s.precision() >= 0.995 && s.recall() >= 0.98,
        "{what}: {s:?}"
    );
    // Every return is accounted for exactly once.
    for stop in &det.stops {
        let total: usize = session.stops[stop.stop_index]
            .scans
            .iter()
            .map(|s| s.range_mm.len())
            .sum();
        assert_eq!(
            stop.rejected.total() + stop.points_mm.len(),
            total,
            "{what}: stop {}",
            stop.stop_index
        );
    }
    (det, s)
}

#[test]
fn ball_across_the_0_360_seam() {
    let mut cfg = scenario("paper-like").expect("scenario");
    move_sphere(&mut cfg, [600.0, 5.0]);
    let (session, _) = simulate(&cfg, 31);
    // The ball's returns straddle 0°.
    let a = &session.stops[0].scans[0].angle_deg;
    let r = &session.stops[0].scans[0].range_mm;
    assert!(
        a.iter()
            .zip(r)
            .any(|(a, r)| *a > 350.0 && *r > 0.0 && *r < 700.0)
    );
    assert!(
        a.iter()
            .zip(r)
            .any(|(a, r)| *a < 10.0 && *r > 0.0 && *r < 700.0)
    );
    for seed in 31..35 {
        check_config(&cfg, seed, "seam");
    }
}

#[test]
fn five_stops_are_enough() {
    let mut cfg = scenario("paper-like").expect("scenario");
    cfg.rail_mm = (0..5).map(|k| 25.0 + 30.0 * k as f64).collect();
    move_sphere(&mut cfg, [40.0, 498.0]);
    let (det, _) = check_config(&cfg, 32, "five stops");
    assert_eq!(det.stops_found(), 5);
}

#[test]
fn a_pole_nearly_as_big_as_the_ball_and_legs_are_not_taken() {
    let mut cfg = scenario("paper-like").expect("scenario");
    let big = pole(&cfg, [-320.0, 600.0], 110.0);
    let leg1 = pole(&cfg, [-150.0, 760.0], 55.0);
    let leg2 = pole(&cfg, [250.0, 380.0], 50.0);
    cfg.scene.cylinders.extend([big, leg1, leg2]);
    for seed in 33..36 {
        check_config(&cfg, seed, "poles and legs");
    }
}

#[test]
fn a_second_ball_is_reported_and_only_one_is_taken() {
    let mut a = scenario("paper-like").expect("scenario");
    a.lidar.random_start = false;
    a.lidar.dropout_prob = 0.0;
    let mut b = a.clone();
    move_sphere(&mut b, [-420.0, 720.0]);
    let (mut session, truth_a) = simulate(&a, 41);
    let (session_b, truth_b) = simulate(&b, 42);
    // Both balls in one scene: per beam, the nearer return wins.
    for (sa, sb) in session.stops.iter_mut().zip(&session_b.stops) {
        for (xa, xb) in sa.scans.iter_mut().zip(&sb.scans) {
            assert_eq!(xa.angle_deg, xb.angle_deg);
            for (ra, rb) in xa.range_mm.iter_mut().zip(&xb.range_mm) {
                if *rb > 0.0 && (*ra <= 0.0 || rb < ra) {
                    *ra = *rb;
                }
            }
        }
    }
    let det = run(&session);
    eprintln!("two balls: {:?}", det.warnings);
    assert!(
        det.warnings
            .iter()
            .any(|w| w.contains("second sphere-like object")),
        "{:?}",
        det.warnings
    );
    let on = |truth: &Truth| {
        det.stops
            .iter()
            .flat_map(|s| {
                s.returns
                    .iter()
                    .map(move |&(sc, i)| truth.sphere_hits[s.stop_index][sc][i])
            })
            .filter(|&b| b)
            .count()
    };
    let (na, nb) = (on(&truth_a), on(&truth_b));
    let selected: usize = det.stops.iter().map(|s| s.returns.len()).sum();
    assert!(
        na.max(nb) as f64 >= 0.99 * selected as f64,
        "mixed: {na} + {nb} of {selected}"
    );
    assert!(na.min(nb) == 0, "points from both balls: {na}, {nb}");
}

/// Paper-like scene with `n` poles of radius 20-110 mm scattered around (none touching the
/// ball or the lidar).
fn forest(seed: u64, n: usize) -> railcal::sim::SimConfig {
    use rand::{Rng, SeedableRng};
    let mut cfg = scenario("paper-like").expect("scenario");
    let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(seed);
    let c = cfg.scene.sphere.as_ref().expect("sphere").center_mm;
    while cfg.scene.cylinders.len() < n {
        let x: f64 = rng.random_range(-1100.0..1100.0);
        let y: f64 = rng.random_range(-1100.0..1500.0);
        let r: f64 = rng.random_range(20.0..110.0);
        if (x - c[0]).hypot(y - c[1]) > r + 140.0 && x.hypot(y) > r + 100.0 {
            let p = pole(&cfg, [x, y], r);
            cfg.scene.cylinders.push(p);
        }
    }
    cfg
}

#[test]
fn a_forest_of_poles_does_not_fool_the_finder() {
    let mut found = 0;
    for seed in 0..6 {
        let cfg = forest(seed, 25);
        let (session, truth) = simulate(&cfg, 600 + seed);
        if truth.stats.clean_sphere_returns < 100 {
            continue; // The forest hides the ball: another test covers that.
        }
        let (_, s) = find_and_score(&session, &truth, &FindOptions::default());
        assert!(
            s.precision() >= 0.995 && s.recall() >= 0.98,
            "forest seed {seed}: {s:?}"
        );
        found += 1;
    }
    assert!(
        found >= 4,
        "vacuous: the ball was visible in only {found} forests"
    );
}

#[test]
fn a_ball_hidden_in_a_forest_is_not_invented() {
    // Forest 40 of seed 6 hides the ball completely behind poles.
    let cfg = forest(6, 40);
    let (session, truth) = simulate(&cfg, 706);
    if truth.stats.clean_sphere_returns > 0 {
        // The placement differs from the one this test was written for: hide it outright.
        let mut cfg = cfg;
        let c = cfg.scene.sphere.as_ref().expect("sphere").center_mm;
        let p = pole(&cfg, [0.6 * c[0], 0.6 * c[1]], 140.0);
        cfg.scene.cylinders.push(p);
        let (session, truth) = simulate(&cfg, 706);
        assert_eq!(truth.stats.clean_sphere_returns, 0);
        let err = run_err(&session);
        eprintln!("hidden: {err}");
        return;
    }
    let err = run_err(&session);
    eprintln!("hidden: {err}");
}

fn run_err(session: &Session) -> FindError {
    let err = find_sphere(
        &session.stops,
        114.0,
        session.rail_toward,
        &FindOptions::default(),
    )
    .expect_err("no ball is visible");
    assert!(
        matches!(err, FindError::NoSphere(_) | FindError::TooFewStops { .. }),
        "{err}"
    );
    err
}

/// Clean returns of `object` at each stop of `truth`.
fn clean_hits_per_stop(truth: &Truth, object: ObjectId) -> Vec<usize> {
    truth
        .labels
        .iter()
        .map(|stop| {
            stop.iter()
                .flatten()
                .filter(|l| l.kind == ReturnKind::Clean && l.object == Some(object))
                .count()
        })
        .collect()
}

/// The found sphere's centre and radius against the truth: a joint fit with the radius
/// free on the selection lands on the true ball.
fn assert_found_ball_is_the_true_one(name: &str, det: &SphereDetection, truth: &Truth) {
    let sol = joint::solve(
        &det.stop_points(),
        &JointOptions {
            rail_toward: truth.rail_toward,
            free_radius: true,
            ..JointOptions::with_radius(truth.sphere_radius_mm.expect("radius"))
        },
    )
    .expect("joint solve");
    let c = truth.sphere_center_mm.expect("centre");
    let off = (sol.sphere_center_mm - nalgebra::Point3::new(c[0], c[1], c[2])).norm();
    let dr = (sol.sphere_radius_mm - truth.sphere_radius_mm.expect("radius")).abs();
    assert!(off < 2.0, "{name}: centre {off:.2} mm from the true ball");
    assert!(dr < 1.0, "{name}: radius {dr:.2} mm off");
}

/// A stress scenario: the object that makes it hard is really seen at `min_stops`
/// stops with ≥ `min_hits` clean returns each, and the finder still takes the right
/// ball, over several seeds.
fn check_stress(name: &str, stressor: ObjectId, min_hits: usize, min_stops: usize) {
    let cfg = scenario(name).expect("scenario");
    for seed in [1, 2, 3] {
        let (session, truth) = simulate(&cfg, 900 + seed);
        let seen = clean_hits_per_stop(&truth, stressor)
            .into_iter()
            .filter(|&n| n >= min_hits)
            .count();
        assert!(
            seen >= min_stops,
            "vacuous: {name} shows {stressor:?} at only {seen} stops"
        );
        check_scenario(name, 900 + seed, 0.995, 0.97);
        let det = run(&session);
        assert_found_ball_is_the_true_one(name, &det, &truth);
    }
}

#[test]
fn room_with_a_thin_pole() {
    // The 25 mm pole 2.3 m off: a return or two per stop at 500 rays (8 at 2000).
    check_stress("room-pole", ObjectId::Cylinder(0), 1, 20);
    for wall in 1..5 {
        check_stress("room-pole", ObjectId::Plane(wall), 20, 35);
    }
}

#[test]
fn room_with_poles_and_table_legs() {
    for leg in 0..8 {
        check_stress("poles-legs", ObjectId::Cylinder(leg), 1, 25);
    }
}

#[test]
fn second_ball_of_another_radius_is_not_taken() {
    // About 10° wide: up to 14 returns at 500 rays.
    check_stress("second-ball", ObjectId::OtherSphere(0), 6, 25);
    let (session, truth) = simulate(&scenario("second-ball").expect("scenario"), 905);
    let det = run(&session);
    let taken_from_other: usize = det
        .stops
        .iter()
        .flat_map(|s| {
            let labels = &truth.labels[s.stop_index];
            s.returns.iter().map(move |&(sc, i)| labels[sc][i].object)
        })
        .filter(|&o| o == Some(ObjectId::OtherSphere(0)))
        .count();
    assert_eq!(taken_from_other, 0);
}

#[test]
fn walking_legs_between_stops() {
    // About 6° wide at 1.2 m: up to 8 returns at 500 rays.
    check_stress("walking-legs", ObjectId::Moving(0), 4, 25);
    check_stress("walking-legs", ObjectId::Moving(1), 4, 25);
    // The legs really move: the mean beam angle of their returns changes from the first
    // to the last stop by much more than the rail's own motion explains.
    let (session, truth) = simulate(&scenario("walking-legs").expect("scenario"), 907);
    let mean_angle = |k: usize| {
        let (mut sum, mut n) = (0.0, 0.0);
        for (scan, labels) in session.stops[k].scans.iter().zip(&truth.labels[k]) {
            for (i, l) in labels.iter().enumerate() {
                if l.object == Some(ObjectId::Moving(0)) && l.kind == ReturnKind::Clean {
                    sum += scan.angle_deg[i];
                    n += 1.0;
                }
            }
        }
        sum / n
    };
    let last = session.stops.len() - 1;
    assert!(
        (mean_angle(0) - mean_angle(last)).abs() > 30.0,
        "{} -> {}",
        mean_angle(0),
        mean_angle(last)
    );
}

#[test]
fn wall_close_behind_the_ball() {
    check_stress("wall-behind", ObjectId::Plane(2), 50, 35);
}
