//! Statistics of the simulated lidar's errors against the configured model: range noise
//! σ_ρ = σ₀/max(cos ι, f) (checked against analytic incidence, not the simulator's own),
//! quantisation, bias, and dropout / outlier / mixed-pixel rates.

use nalgebra::Point3;
use railcal::sim::{
    CylinderShape, LidarModel, PlaneShape, PreparedScene, ReturnKind, ReturnLabel, Scene,
    SphereShape, scan_revolution_labelled,
};
use railcal::solver::noise::RangeNoise;
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;

/// Relative tolerance on a sample σ from ≥ 20 000 draws (its own relative s.e. is ≤ 0.5 %).
const SIGMA_REL_TOL: f64 = 0.025;

fn lidar(sigma_mm: f64, quantisation_mm: f64) -> LidarModel {
    LidarModel {
        noise: RangeNoise {
            sigma_mm,
            grazing_floor: 0.2,
            quantisation_mm,
        },
        ..LidarModel::default()
    }
}

/// A pipe of radius `r` around the lidar: every beam meets it at normal incidence.
fn pipe(r: f64) -> PreparedScene {
    Scene {
        cylinders: vec![CylinderShape {
            name: "pipe".into(),
            base_mm: [0.0, 0.0, -1000.0],
            axis: [0.0, 0.0, 1.0],
            radius_mm: r,
            height_mm: None,
            reflectivity: 0.6,
        }],
        ..Scene::default()
    }
    .prepare()
    .expect("valid scene")
}

/// The wall y = `y_mm`: beam θ meets it at cos ι = |sin θ|, range y/|sin θ|.
fn wall(y_mm: f64) -> PreparedScene {
    Scene {
        planes: vec![PlaneShape {
            name: "wall".into(),
            normal: [0.0, -1.0, 0.0],
            offset_mm: -y_mm,
            bounds: None,
            reflectivity: 0.6,
        }],
        ..Scene::default()
    }
    .prepare()
    .expect("valid scene")
}

fn revolutions(
    scene: &PreparedScene,
    lidar: &LidarModel,
    n: usize,
    seed: u64,
) -> Vec<(f64, f64, ReturnLabel)> {
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    for rev in 0..n {
        // Spread the start angles over the step so every incidence is sampled.
        let start = (rev as f64 * 0.618_034 * lidar.angle_step_deg) % 360.0;
        let (scan, labels) =
            scan_revolution_labelled(scene, lidar, Point3::origin(), start, &mut rng);
        for ((a, r), l) in scan.angle_deg.iter().zip(&scan.range_mm).zip(labels) {
            out.push((*a, *r, l));
        }
    }
    out
}

fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let v = x.iter().map(|a| (a - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, v.sqrt())
}

#[test]
fn range_sigma_at_normal_incidence_is_sigma0() {
    let l = lidar(0.8, 0.0);
    let res: Vec<f64> = revolutions(&pipe(1000.0), &l, 50, 1)
        .iter()
        .filter(|(_, r, _)| *r > 0.0)
        .map(|(_, r, _)| r - 1000.0)
        .collect();
    assert!(res.len() >= 24_000, "{}", res.len());
    let (m, s) = mean_std(&res);
    assert!((s / 0.8 - 1.0).abs() < SIGMA_REL_TOL, "σ = {s}, want 0.8");
    assert!(m.abs() < 4.0 * 0.8 / (res.len() as f64).sqrt(), "mean {m}");
}

#[test]
fn range_sigma_at_60_degrees_incidence_is_sigma0_over_cos60() {
    let l = lidar(0.8, 0.0);
    let y = 1000.0;
    let mut raw = Vec::new();
    let mut normalised = Vec::new();
    for (a, r, _) in revolutions(&wall(y), &l, 8000, 2) {
        let c = a.to_radians().sin().abs();
        if r > 0.0 && (c - 0.5).abs() < 0.02 {
            let truth = y / c;
            normalised.push((r - truth) / (0.8 / c));
            if (c - 0.5).abs() < 0.005 {
                raw.push(r - truth);
            }
        }
    }
    assert!(
        normalised.len() >= 20_000 && raw.len() >= 5_000,
        "{} {}",
        normalised.len(),
        raw.len()
    );
    let (_, sn) = mean_std(&normalised);
    assert!((sn - 1.0).abs() < SIGMA_REL_TOL, "normalised σ {sn}");
    let (_, s) = mean_std(&raw);
    // cos ι within ±1 % of 0.5 here, so σ within ±1 % of 1.6 mm.
    assert!((s / 1.6 - 1.0).abs() < 0.04, "σ = {s} at ι ≈ 60°, want 1.6");
}

#[test]
fn grazing_growth_stops_at_the_floor() {
    // f = 0.2: at cos ι ≈ 0.1 the σ is σ₀/0.2 = 5σ₀, not 10σ₀.
    let l = lidar(0.5, 0.0);
    let y = 300.0;
    let mut z = Vec::new();
    for (a, r, _) in revolutions(&wall(y), &l, 8000, 3) {
        let c = a.to_radians().sin().abs();
        if r > 0.0 && (c - 0.1).abs() < 0.01 {
            z.push(r - y / c);
        }
    }
    assert!(z.len() > 10_000, "{}", z.len());
    let (_, s) = mean_std(&z);
    assert!((s / 2.5 - 1.0).abs() < 0.03, "σ = {s}, want 2.5");
}

#[test]
fn quantised_ranges_are_multiples_of_q_and_add_q2_over_12() {
    let q = 0.25;
    let l = lidar(0.1, q);
    // True ranges spread evenly over one quantisation cell, so the rounding error is
    // uniform on ±q/2 and independent of the Gaussian part (subtractive dither).
    let mut valid = Vec::new();
    let mut res = Vec::new();
    for j in 0..20 {
        let r0 = 777.0 + q * (j as f64 + 0.5) / 20.0;
        for (_, r, _) in revolutions(&pipe(r0), &l, 5, 4 + j) {
            if r > 0.0 {
                valid.push(r);
                res.push(r - r0);
            }
        }
    }
    assert!(valid.len() > 45_000);
    for r in &valid {
        assert_eq!((r / q).round() * q, *r, "{r} is not a multiple of {q}");
    }
    let (m, s) = mean_std(&res);
    let want = l.noise.range_sigma_mm(1.0);
    assert!((s / want - 1.0).abs() < 0.015, "σ = {s}, model {want}");
    assert!(m.abs() < 4.0 * want / (res.len() as f64).sqrt(), "mean {m}");
}

#[test]
fn range_bias_shifts_the_mean() {
    let l = LidarModel {
        range_bias_mm: 1.5,
        ..lidar(0.8, 0.0)
    };
    let res: Vec<f64> = revolutions(&pipe(600.0), &l, 50, 5)
        .iter()
        .filter(|(_, r, _)| *r > 0.0)
        .map(|(_, r, _)| r - 600.0)
        .collect();
    let (m, _) = mean_std(&res);
    assert!(
        (m - 1.5).abs() < 4.0 * 0.8 / (res.len() as f64).sqrt(),
        "mean {m}"
    );
}

/// |count − n p| within 5 binomial standard deviations.
fn assert_binomial(count: usize, n: usize, p: f64, what: &str) {
    let mean = n as f64 * p;
    let sd = (n as f64 * p * (1.0 - p)).sqrt();
    assert!(
        (count as f64 - mean).abs() < 5.0 * sd,
        "{what}: {count} of {n}, expected {mean} ± {sd}"
    );
}

#[test]
fn dropout_and_outlier_rates_are_as_configured() {
    let l = LidarModel {
        dropout_prob: 0.04,
        outlier_prob: 0.02,
        ..lidar(0.8, 0.25)
    };
    let data = revolutions(&pipe(1500.0), &l, 100, 6);
    let n = data.len();
    let dropped = data
        .iter()
        .filter(|(_, _, x)| x.kind == ReturnKind::Dropout)
        .count();
    assert_binomial(dropped, n, 0.04, "dropouts");
    let outliers: Vec<f64> = data
        .iter()
        .filter(|(_, _, x)| x.kind == ReturnKind::Outlier)
        .map(|(_, r, _)| *r)
        .collect();
    assert_binomial(outliers.len(), n - dropped, 0.02, "outliers");
    // Outliers are valid returns, uniform over [70, 8000]: mean 4035, sd 2289.
    assert!(outliers.iter().all(|r| (70.0..=8000.0).contains(r)));
    let (m, s) = mean_std(&outliers);
    assert!(
        (m - 4035.0).abs() < 5.0 * 2289.0 / (outliers.len() as f64).sqrt(),
        "mean {m}"
    );
    assert!((s / 2289.0 - 1.0).abs() < 0.1, "sd {s}");
    // Dropped beams read 0.
    assert!(
        data.iter()
            .all(|(_, r, x)| x.kind != ReturnKind::Dropout || *r == 0.0)
    );
}

#[test]
fn outlier_spread_keeps_outliers_near_the_true_range() {
    let l = LidarModel {
        outlier_prob: 0.5,
        outlier_spread_mm: Some(50.0),
        ..lidar(0.8, 0.0)
    };
    let data = revolutions(&pipe(1500.0), &l, 10, 7);
    let out: Vec<f64> = data
        .iter()
        .filter(|(_, _, x)| x.kind == ReturnKind::Outlier)
        .map(|(_, r, _)| *r)
        .collect();
    assert!(out.len() > 2000);
    assert!(out.iter().all(|r| (r - 1500.0).abs() <= 50.0));
    let (_, s) = mean_std(&out);
    // Uniform on ±50: sd 28.9.
    assert!((s / 28.87 - 1.0).abs() < 0.05, "sd {s}");
}

#[test]
fn mixed_pixel_rate_among_silhouette_beams() {
    let scene = Scene {
        sphere: Some(SphereShape {
            center_mm: [0.0, 500.0, 0.0],
            radius_mm: 114.0,
            reflectivity: 0.5,
        }),
        planes: vec![PlaneShape {
            name: "wall".into(),
            normal: [0.0, -1.0, 0.0],
            offset_mm: -1500.0,
            bounds: None,
            reflectivity: 0.6,
        }],
        ..Scene::default()
    }
    .prepare()
    .unwrap();
    let l = LidarModel {
        mixed_pixel_prob: 0.3,
        ..lidar(0.0, 0.0)
    };
    let data = revolutions(&scene, &l, 3000, 8);
    let silhouettes: Vec<_> = data.iter().filter(|(_, _, x)| x.silhouette).collect();
    let mixed: Vec<_> = silhouettes
        .iter()
        .filter(|(_, _, x)| x.kind == ReturnKind::Mixed)
        .collect();
    // 2 edges per revolution, each in 0.6 of a beam's footprint on average.
    assert_binomial(silhouettes.len(), 2 * 3000, 0.6, "silhouette beams");
    assert_binomial(mixed.len(), silhouettes.len(), 0.3, "mixed pixels");
    assert_eq!(
        data.iter()
            .filter(|(_, _, x)| x.kind == ReturnKind::Mixed && !x.silhouette)
            .count(),
        0
    );
    // Mixed ranges fall between the sphere near its silhouette (≥ ~467 within 0.22° of
    // the tangent at 486.8) and the wall behind, most of them well inside the gap.
    let mut inside = 0;
    for (a, r, _) in &mixed {
        let wall = 1500.0 / a.to_radians().sin();
        assert!(*r > 465.0 && *r < wall, "mixed {r} at {a}°");
        if *r > 600.0 && *r < wall - 100.0 {
            inside += 1;
        }
    }
    assert!(
        inside * 2 > mixed.len(),
        "{inside} of {} well between the surfaces",
        mixed.len()
    );
    // Non-mixed silhouette beams return one of the two surfaces exactly (no noise here).
    for (_, r, x) in silhouettes
        .iter()
        .filter(|(_, _, x)| x.kind == ReturnKind::Clean)
    {
        assert_eq!(Some(*r), x.true_range_mm);
    }
}
