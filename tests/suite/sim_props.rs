//! Property tests over random geometries: tilts up to 25°, either rail sign, random
//! sphere positions and rail orders. Without noise every sphere return, mapped to frame 0
//! by P(0) = P(k) + d_k v, lies on the true sphere, and the per-beam truth agrees with an
//! independent ray-sphere computation.

use proptest::prelude::*;
use railcal::model::RailToward;
use railcal::sim::{
    LidarModel, ObjectId, PlaneShape, ReturnKind, Scene, SimConfig, SphereShape, beam_dir, simulate,
};

const EXACT_TOL_MM: f64 = 1e-9;

#[allow(clippy::too_many_arguments)]
fn config(
    tilt_deg: f64,
    azimuth_deg: f64,
    minus_z: bool,
    center: [f64; 3],
    radius: f64,
    rail_mm: Vec<f64>,
    step_deg: f64,
) -> SimConfig {
    let (t, a) = (tilt_deg.to_radians(), azimuth_deg.to_radians());
    let s = if minus_z { -1.0 } else { 1.0 };
    let v = [t.sin() * a.cos(), t.sin() * a.sin(), s * t.cos()];
    SimConfig {
        name: "prop".into(),
        notes: String::new(),
        scene: Scene {
            sphere: Some(SphereShape {
                center_mm: center,
                radius_mm: radius,
                reflectivity: 0.5,
            }),
            planes: vec![PlaneShape {
                name: "wall".into(),
                normal: [0.0, -1.0, 0.0],
                offset_mm: -3000.0,
                bounds: None,
                reflectivity: 0.5,
            }],
            ..Scene::default()
        },
        file_sphere_radius_mm: None,
        direction: v,
        rail_toward: if minus_z {
            RailToward::MinusZ
        } else {
            RailToward::PlusZ
        },
        rail_mm,
        revolutions_per_stop: 1,
        lidar: LidarModel {
            angle_step_deg: step_deg,
            beam_half_angle_deg: 0.3 * step_deg,
            ..LidarModel::default().noise_free()
        },
        rail_error: railcal::sim::RailError::default(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn noise_free_sphere_returns_are_on_the_sphere(
        tilt in 0.0f64..25.0,
        azimuth in 0.0f64..360.0,
        minus_z in any::<bool>(),
        cx in -300.0f64..300.0,
        cy in 300.0f64..900.0,
        cz in -60.0f64..60.0,
        radius in 50.0f64..150.0,
        rail in prop::collection::vec(-60.0f64..60.0, 3..12),
        step in prop::sample::select(vec![0.36, 0.72, 1.0]),
        seed in any::<u64>(),
    ) {
        let cfg = config(tilt, azimuth, minus_z, [cx, cy, cz], radius, rail, step);
        let (session, truth) = simulate(&cfg, seed);
        let v = truth.direction;
        let c = [cx, cy, cz];
        prop_assert!(v[2] * cfg.rail_toward.sign() > 0.0);
        let mut checked = 0usize;
        for (k, stop) in session.stops.iter().enumerate() {
            let d = stop.rail_mm - session.stops[0].rail_mm;
            prop_assert!((truth.stats.d_mm_per_stop[k] - d).abs() < 1e-12);
            prop_assert!((truth.stats.h_mm_per_stop[k] - (cz - d * v[2])).abs() < 1e-12);
            let scan = &stop.scans[0];
            let o = [d * v[0], d * v[1], d * v[2]];
            for (i, label) in truth.labels[k][0].iter().enumerate() {
                let u = beam_dir(scan.angle_deg[i]);
                // Independent ray-sphere test from the origin o_k = d_k v.
                let w = [o[0] - c[0], o[1] - c[1], o[2] - c[2]];
                let b = u.x * w[0] + u.y * w[1];
                let g = w[0] * w[0] + w[1] * w[1] + w[2] * w[2] - radius * radius;
                let disc = b * b - g;
                let t_near = -b - disc.max(0.0).sqrt();
                let clearly_hit = disc > 1e-6 && t_near > 70.0 && g > 0.0;
                let clearly_missed = disc < -1e-6 || (disc >= 0.0 && -b + disc.sqrt() < 0.0);
                if label.is_clean_sphere() {
                    prop_assert!(!clearly_missed, "stop {} beam {}: labelled sphere but missed", k, i);
                    let r = scan.range_mm[i];
                    let p = [r * u.x + o[0], r * u.y + o[1], o[2]];
                    let e = ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2))
                        .sqrt() - radius;
                    prop_assert!(e.abs() < EXACT_TOL_MM, "stop {} beam {}: {}", k, i, e);
                    prop_assert!((r - t_near).abs() < 1e-6, "range {} vs {}", r, t_near);
                    checked += 1;
                } else if clearly_hit {
                    // The sphere is the nearest thing there (the wall is behind it).
                    prop_assert_eq!(label.object, Some(ObjectId::Sphere));
                    prop_assert!(label.kind == ReturnKind::Clean, "{:?}", label);
                }
            }
        }
        // The sphere is seen whenever some plane cuts it.
        let cut = truth.stats.h_mm_per_stop.iter().any(|h| h.abs() < radius * 0.9);
        prop_assert!(!cut || checked > 0);
    }
}
