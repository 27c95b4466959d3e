//! Whole-session properties of the simulator: determinism, exact geometry without noise,
//! and scenario sizes comparable to the reference samples.

use railcal::model::{RailToward, Session};
use railcal::sim::{ObjectId, ReturnKind, SCENARIOS, Truth, beam_dir, scenario, simulate};

/// Noise-free returns must lie on the true sphere to this (mm).
const EXACT_TOL_MM: f64 = 1e-9;

fn frame0_point(
    session: &Session,
    truth: &Truth,
    k: usize,
    angle_deg: f64,
    range_mm: f64,
) -> [f64; 3] {
    let v = truth.direction;
    let d = session.stops[k].rail_mm - session.stops[0].rail_mm;
    let u = beam_dir(angle_deg);
    [
        range_mm * u.x + d * v[0],
        range_mm * u.y + d * v[1],
        d * v[2],
    ]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn same_seed_same_session_different_seed_different() {
    for name in ["paper-like", "faults", "cluttered"] {
        let cfg = scenario(name).unwrap();
        let (a, ta) = simulate(&cfg, 7);
        let (b, tb) = simulate(&cfg, 7);
        let (c, _) = simulate(&cfg, 8);
        assert_eq!(a, b, "{name}");
        assert_eq!(
            serde_json::to_string(&a).unwrap(),
            serde_json::to_string(&b).unwrap(),
            "{name}: byte-identical JSON"
        );
        assert_eq!(ta, tb);
        assert_ne!(a, c, "{name}: another seed must change the session");
    }
}

#[test]
fn noise_free_sphere_returns_lie_on_the_true_sphere() {
    let cfg = scenario("noise-free").unwrap();
    let (session, truth) = simulate(&cfg, 11);
    let c = truth.sphere_center_mm.unwrap();
    let r = truth.sphere_radius_mm.unwrap();
    let mut n = 0;
    for (k, stop) in session.stops.iter().enumerate() {
        for (j, scan) in stop.scans.iter().enumerate() {
            for i in 0..scan.range_mm.len() {
                if truth.sphere_hits[k][j][i] {
                    let p = frame0_point(&session, &truth, k, scan.angle_deg[i], scan.range_mm[i]);
                    let e = (dist(p, c) - r).abs();
                    assert!(e < EXACT_TOL_MM, "stop {k} beam {i}: |‖p − c‖ − r| = {e}");
                    n += 1;
                }
            }
        }
    }
    assert!(n > 900, "only {n} sphere returns checked");
    // Without noise every sphere hit is a valid, clean return: nothing dropped.
    assert_eq!(truth.stats.dropouts, 0);
    assert_eq!(truth.stats.clean_sphere_returns, n);
}

#[test]
fn noise_free_h_k_is_the_signed_plane_to_centre_distance() {
    for name in ["noise-free", "minus-z", "tilted", "one-sided"] {
        let cfg = scenario(name).unwrap().noise_free();
        let (session, truth) = simulate(&cfg, 3);
        let c = truth.sphere_center_mm.unwrap();
        let r = truth.sphere_radius_mm.unwrap();
        assert_eq!(truth.stats.h_mm_per_stop.len(), session.stops.len());
        for (k, stop) in session.stops.iter().enumerate() {
            let h = truth.stats.h_mm_per_stop[k];
            // The scan plane of stop k cuts the sphere in a circle of radius √(r² − h²)
            // centred at c − d_k v − h ẑ (in stop k's own frame); every sphere return is on it.
            let d = truth.stats.d_mm_per_stop[k];
            let v = truth.direction;
            let ck = [c[0] - d * v[0], c[1] - d * v[1]];
            assert!((c[2] - d * v[2] - h).abs() < 1e-12);
            let rk = (r * r - h * h).sqrt();
            let circle = truth.stats.circle_per_stop[k].expect("plane cuts the sphere");
            assert!((circle.radius_mm - rk).abs() < 1e-12);
            assert!((circle.center_mm[0] - ck[0]).abs() < 1e-12);
            assert!((circle.center_mm[1] - ck[1]).abs() < 1e-12);
            let mut n = 0;
            for (j, scan) in stop.scans.iter().enumerate() {
                for i in 0..scan.range_mm.len() {
                    if truth.sphere_hits[k][j][i] {
                        let u = beam_dir(scan.angle_deg[i]);
                        let (x, y) = (scan.range_mm[i] * u.x, scan.range_mm[i] * u.y);
                        let e = ((x - ck[0]).hypot(y - ck[1]) - rk).abs();
                        assert!(e < 1e-7, "{name} stop {k}: circle residual {e}");
                        n += 1;
                    }
                }
            }
            assert!(n >= 5, "{name} stop {k}: {n} sphere returns");
        }
    }
}

#[test]
fn paper_like_sphere_returns_per_stop_match_the_reference_sample() {
    let (_, truth) = simulate(&scenario("paper-like").unwrap(), 1001);
    let per_stop = &truth.stats.clean_sphere_returns_per_stop;
    assert_eq!(per_stop.len(), 35);
    // The reference sample has 24..37 per stop, 1126 in all.
    for (k, &n) in per_stop.iter().enumerate() {
        assert!((21..=39).contains(&n), "stop {k}: {n}");
    }
    let total: usize = per_stop.iter().sum();
    assert!((1050..=1200).contains(&total), "{total}");
    assert_eq!(truth.stats.rays, 35 * 500);
    // The ends are thinner than the middle (the circles shrink away from the centre).
    assert!(
        per_stop[0] + 5 < per_stop[17] && per_stop[34] + 5 < per_stop[17],
        "{per_stop:?}"
    );
}

#[test]
fn session_metadata_and_truth_header() {
    let (session, truth) = simulate(&scenario("wrong-label").unwrap(), 5);
    assert_eq!(session.sphere_radius_mm, Some(114.0));
    assert_eq!(truth.sphere_radius_mm, Some(116.5));
    assert_eq!(truth.file_sphere_radius_mm, Some(114.0));
    let lidar = session.lidar.as_ref().unwrap();
    assert_eq!(lidar.model.as_deref(), Some("railcal-sim"));
    assert_eq!(lidar.range_resolution_mm, Some(0.25));
    assert_eq!(lidar.angle_step_deg, Some(0.72));
    let json: serde_json::Value = serde_json::to_value(&truth).unwrap();
    assert_eq!(json["format"], "railcal-truth");
    assert_eq!(json["version"], 1);
    assert_eq!(json["scenario"], "wrong-label");
    assert!(json.get("labels").is_none() && json.get("sphere_hits").is_none());
    assert!((json["angle_from_scan_normal_deg"].as_f64().unwrap() - 5.78).abs() < 0.01);
    // The truth round-trips (apart from the in-memory labels).
    let back: Truth = serde_json::from_value(json).unwrap();
    assert_eq!(back.config, truth.config);
    assert_eq!(back.stats, truth.stats);

    let (m, tm) = simulate(&scenario("minus-z").unwrap(), 5);
    assert_eq!(m.rail_toward, RailToward::MinusZ);
    assert!(tm.direction[2] < 0.0);
}

#[test]
fn every_scenario_simulates_and_sees_its_sphere() {
    for (name, _) in SCENARIOS {
        if *name == "big" {
            continue; // Covered by its own test (it is slow in debug builds).
        }
        let cfg = scenario(name).unwrap();
        let (session, truth) = simulate(&cfg, 42);
        assert_eq!(session.stops.len(), cfg.rail_mm.len(), "{name}");
        assert!(
            session
                .stops
                .iter()
                .all(|s| s.scans.len() == cfg.revolutions_per_stop)
        );
        for (k, &n) in truth.stats.clean_sphere_returns_per_stop.iter().enumerate() {
            if cfg.scene.sphere.is_some() {
                assert!(
                    n >= 5 * cfg.revolutions_per_stop,
                    "{name} stop {k}: {n} sphere returns"
                );
            } else {
                assert_eq!(n, 0);
            }
        }
        assert_eq!(session.sphere_radius_mm, cfg.written_sphere_radius_mm());
        // Labels agree with the ranges written.
        for (k, stop) in session.stops.iter().enumerate() {
            for (j, scan) in stop.scans.iter().enumerate() {
                for (i, l) in truth.labels[k][j].iter().enumerate() {
                    let valid = matches!(
                        l.kind,
                        ReturnKind::Clean | ReturnKind::Mixed | ReturnKind::Outlier
                    );
                    assert_eq!(scan.is_valid(i), valid, "{name} {k}/{j}/{i}: {l:?}");
                    let inten = scan.intensity.as_ref().unwrap()[i];
                    assert!((0.0..=255.0).contains(&inten));
                    assert_eq!(inten > 0.0, valid);
                }
            }
        }
    }
}

#[test]
fn distractor_pole_is_seen_in_every_stop() {
    let (_, truth) = simulate(&scenario("distractor").unwrap(), 9);
    for (k, stop) in truth.labels.iter().enumerate() {
        let n = stop[0]
            .iter()
            .filter(|l| l.kind == ReturnKind::Clean && l.object == Some(ObjectId::Cylinder(0)))
            .count();
        assert!(n >= 15, "stop {k}: pole returns {n}");
    }
}

#[test]
fn cluttered_pole_occludes_part_of_the_sphere() {
    let cfg = scenario("cluttered").unwrap();
    let (_, truth) = simulate(&cfg.noise_free(), 2);
    // Without the pole more sphere returns are seen at every stop.
    let mut open = cfg.noise_free();
    open.scene.cylinders.clear();
    let (_, t_open) = simulate(&open, 2);
    let with: usize = truth.stats.clean_sphere_returns;
    let without: usize = t_open.stats.clean_sphere_returns;
    assert!(with + 35 * 2 <= without, "{with} vs {without}");
}

#[test]
fn big_scenario_has_its_size() {
    let (session, truth) = simulate(&scenario("big").unwrap(), 1);
    assert_eq!(session.stops.len(), 300);
    assert_eq!(session.stops[0].scans[0].range_mm.len(), 2000);
    assert_eq!(truth.stats.rays, 600_000);
    let bytes = serde_json::to_vec(&session).unwrap().len();
    assert!((8_000_000..16_000_000).contains(&bytes), "{bytes} bytes");
    assert!(
        truth
            .stats
            .clean_sphere_returns_per_stop
            .iter()
            .all(|&n| n > 60)
    );
}

#[test]
fn box_validation_returns_lie_on_the_box_faces() {
    let cfg = scenario("box-validation").unwrap().noise_free();
    let (session, truth) = simulate(&cfg, 4001);
    assert!(session.sphere_radius_mm.is_none() && truth.sphere_center_mm.is_none());
    let b = &cfg.scene.boxes[1];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let unit = |a: [f64; 3]| {
        let l = dot(a, a).sqrt();
        [a[0] / l, a[1] / l, a[2] / l]
    };
    let w = unit(b.up);
    let a0 = b.axis;
    let a = unit([
        a0[0] - dot(a0, w) * w[0],
        a0[1] - dot(a0, w) * w[1],
        a0[2] - dot(a0, w) * w[2],
    ]);
    let bb = [
        w[1] * a[2] - w[2] * a[1],
        w[2] * a[0] - w[0] * a[2],
        w[0] * a[1] - w[1] * a[0],
    ];
    let mut faces_seen = std::collections::BTreeSet::new();
    let mut count = 0;
    for (k, stop) in session.stops.iter().enumerate() {
        let scan = &stop.scans[0];
        for (i, l) in truth.labels[k][0].iter().enumerate() {
            if l.object != Some(ObjectId::Box(1)) || !scan.is_valid(i) {
                continue;
            }
            let p = frame0_point(&session, &truth, k, scan.angle_deg[i], scan.range_mm[i]);
            let q = [
                p[0] - b.center_mm[0],
                p[1] - b.center_mm[1],
                p[2] - b.center_mm[2],
            ];
            let local = [dot(q, a), dot(q, bb), dot(q, w)];
            // On the surface: inside every slab, and on the boundary of one.
            let mut on_face = None;
            for j in 0..3 {
                assert!(local[j].abs() <= b.half_mm[j] + 1e-9, "stop {k}: {local:?}");
                if (local[j].abs() - b.half_mm[j]).abs() < 1e-9 {
                    on_face = Some((j, local[j] > 0.0));
                }
            }
            faces_seen.insert(on_face.expect("on a face"));
            count += 1;
        }
    }
    // The top and the two faces toward the lidar, as in the paper's Fig. 6.
    assert_eq!(faces_seen.len(), 3, "{faces_seen:?}");
    assert!(faces_seen.contains(&(2, true)), "top face seen");
    assert!(count > 10_000, "{count}");
}

/// Equal up to 1 ulp-ish in every number: serde_json's default float parser is not
/// exactly round-trip (its `float_roundtrip` feature would be).
fn assert_json_close(a: &serde_json::Value, b: &serde_json::Value, path: &str) {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().expect("f64"), y.as_f64().expect("f64"));
            assert!(
                (x - y).abs() <= 4.0 * f64::EPSILON * x.abs().max(y.abs()),
                "{path}: {x} vs {y}"
            );
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{path}");
            for (i, (x, y)) in x.iter().zip(y).enumerate() {
                assert_json_close(x, y, &format!("{path}[{i}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(
                x.keys().collect::<Vec<_>>(),
                y.keys().collect::<Vec<_>>(),
                "{path}"
            );
            for (k, x) in x {
                assert_json_close(x, &y[k], &format!("{path}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{path}"),
    }
}

#[test]
fn configs_round_trip_through_json() {
    for (name, _) in SCENARIOS {
        let cfg = scenario(name).unwrap();
        let json = serde_json::to_string(&cfg).unwrap();
        let back: railcal::sim::SimConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back.name, cfg.name);
        assert_json_close(
            &serde_json::to_value(&back).unwrap(),
            &serde_json::to_value(&cfg).unwrap(),
            name,
        );
    }
}

#[test]
fn invalid_configs_are_errors_not_panics() {
    use railcal::sim::{SimError, try_simulate};
    let good = scenario("paper-like").unwrap();
    let mut wrong_sign = good.clone();
    wrong_sign.rail_toward = RailToward::MinusZ;
    let mut no_stops = good.clone();
    no_stops.rail_mm.clear();
    let mut nan_rail = good.clone();
    nan_rail.rail_mm[3] = f64::NAN;
    let mut zero_dir = good.clone();
    zero_dir.direction = [0.0; 3];
    let mut no_revs = good.clone();
    no_revs.revolutions_per_stop = 0;
    let mut bad_label = good.clone();
    bad_label.file_sphere_radius_mm = Some(-1.0);
    let mut bad_sphere = good.clone();
    bad_sphere.scene.sphere.as_mut().unwrap().radius_mm = 0.0;
    let mut bad_lidar = good.clone();
    bad_lidar.lidar.outlier_prob = -0.1;
    for (what, cfg) in [
        ("wrong sign", wrong_sign),
        ("no stops", no_stops),
        ("nan rail", nan_rail),
        ("zero direction", zero_dir),
        ("no revolutions", no_revs),
        ("bad label", bad_label),
        ("bad sphere", bad_sphere),
        ("bad lidar", bad_lidar),
    ] {
        let e = try_simulate(&cfg, 1).expect_err(what);
        assert!(!e.to_string().is_empty());
        if what == "bad sphere" {
            assert!(matches!(e, SimError::Scene(_)), "{e}");
        }
    }
    assert!(try_simulate(&good, 1).is_ok());
}

#[test]
fn virtual_lidar_streams_the_same_revolutions_as_simulate() {
    use railcal::sim::VirtualLidar;
    let cfg = scenario("faults").unwrap();
    let (session, truth) = simulate(&cfg, 77);
    let mut lidar = VirtualLidar::new(&cfg, 77).unwrap();
    assert_eq!(lidar.direction(), truth.direction);
    for (k, stop) in session.stops.iter().enumerate() {
        for (j, scan) in stop.scans.iter().enumerate() {
            let (s, l) = lidar.revolution_labelled(stop.rail_mm - cfg.rail_mm[0]);
            assert_eq!(&s, scan, "stop {k} revolution {j}");
            assert_eq!(l, truth.labels[k][j]);
        }
    }
    // It keeps streaming, with fresh noise and start angles.
    let a = lidar.revolution(0.0);
    let b = lidar.revolution(0.0);
    assert_ne!(a, b);
    assert_eq!(a.range_mm.len(), 500);
}

#[test]
fn near_outliers_hit_the_sphere_band() {
    let (session, truth) = simulate(&scenario("near-outliers").unwrap(), 12);
    let (mut on_sphere, mut within_5mm) = (0, 0);
    for (k, stop) in session.stops.iter().enumerate() {
        for (j, scan) in stop.scans.iter().enumerate() {
            for (i, l) in truth.labels[k][j].iter().enumerate() {
                if l.kind == ReturnKind::Outlier && l.object == Some(ObjectId::Sphere) {
                    on_sphere += 1;
                    let e = scan.range_mm[i] - l.true_range_mm.unwrap();
                    assert!(e.abs() <= 25.125, "{e}");
                    if e.abs() < 5.0 {
                        within_5mm += 1;
                    }
                }
            }
        }
    }
    // ~3 % of ~1120 sphere beams, a fifth of them within 5 mm of the surface.
    assert!((15..=60).contains(&on_sphere), "{on_sphere}");
    assert!(within_5mm >= 2, "{within_5mm}");
    assert!(truth.stats.outliers > 300, "{}", truth.stats.outliers);
}
