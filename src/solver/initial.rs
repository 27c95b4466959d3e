//! Closed-form estimate of (v, c[, r]) from all points at once; needs no circle fits and no
//! h_k signs.
//!
//! Expanding ‖p + d v − c‖² = r² with p = (x, y, 0) and ‖v‖ = 1:
//!
//! |p|² + d² = 2x c_x + 2y c_y − 2d (x v_x + y v_y) + 2d B − A,
//!
//! linear in θ = (c_x, c_y, v_x, v_y, A = ‖c‖² − r², B = v·c). We solve it by least squares
//! (normal equations, Jacobi-scaled, symmetric eigendecomposition) after centring the data (p̄ = mean point, d̄ = mean travel; the problem is the same
//! with p' = p − p̄, d' = d − d̄, c' = c − p̄ − d̄ v) and scaling every length by its RMS
//! spread s, so the six columns are O(1). Then v_z = ±√(1 − v_x² − v_y²), the sign by
//! `rail_toward` (clamped at 0 when noise makes the radicand negative; a v_z that small means
//! a rail in the scan plane and is reported as degenerate geometry).
//!
//! # Which c_z
//! Two formulas give c_z: (a) c_z = (B − v_x c_x − v_y c_y)/v_z and, with the radius known,
//! (b) c_z² = A + r² − c_x² − c_y². We use (a): its error is δB/v_z with v_z ≥ cos 25° ≈ 0.9
//! for any plausible mounting; it has no sign ambiguity (the mirror flips v_z and c_z
//! together); and it works with a free radius. (b) needs a sign from elsewhere and its error
//! δA/(2 c_z) blows up when stop 0's plane passes near the sphere centre (c_z ≈ 0, which
//! the paper-like scenario allows). Both are exact on noise-free data; LM refines either.
//! With a free radius, r = √(‖c‖² − A); with a known radius the given r is returned.

use nalgebra::{Matrix6, Point3, Vector3, Vector6};

use super::StopPoints;
use super::solution::{SolveError, usable_stops};
use crate::model::RailToward;

/// Smallest λ_min/λ_max of the Jacobi-scaled normal matrix we accept (σ_min/σ_max of the
/// scaled design matrix ≥ 1e-7).
const MIN_EIGEN_RATIO: f64 = 1e-14;
/// Smallest |v_z| we accept (the rail within ~0.06° of the scan plane is degenerate).
const MIN_ABS_VZ: f64 = 1e-3;

/// The closed-form estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitialEstimate {
    /// Unit rail direction, v_z's sign by `rail_toward`.
    pub direction: Vector3<f64>,
    /// Sphere centre in the frame of stop 0.
    pub center_mm: Point3<f64>,
    /// The given radius, or the estimated one when none was given.
    pub radius_mm: f64,
}

/// Closed-form estimate from every point of every usable stop (at least 3 points each).
///
/// # Errors
/// Invalid input (see [`SolveError`]): non-finite points, too few points or stops, one rail
/// position, a singular linear system, a non-positive radius (given or estimated).
pub fn closed_form(
    stops: &[StopPoints],
    radius_mm: Option<f64>,
    rail_toward: RailToward,
) -> Result<InitialEstimate, SolveError> {
    if let Some(r) = radius_mm
        && !(r.is_finite() && r > 0.0)
    {
        return Err(SolveError::MissingRadius { radius_mm: r });
    }
    let usable = usable_stops(stops)?;
    closed_form_on(&usable.stops, usable.points, radius_mm, rail_toward)
}

pub(crate) fn closed_form_on(
    stops: &[&StopPoints],
    points: usize,
    radius_mm: Option<f64>,
    rail_toward: RailToward,
) -> Result<InitialEstimate, SolveError> {
    let n = points as f64;
    let (mut sx, mut sy, mut sd) = (0.0, 0.0, 0.0);
    for s in stops {
        for p in &s.points_mm {
            sx += p.x;
            sy += p.y;
            sd += s.travel_mm;
        }
    }
    let (mx, my, md) = (sx / n, sy / n, sd / n);
    let mut spread = 0.0;
    for s in stops {
        for p in &s.points_mm {
            spread += (p.x - mx).powi(2) + (p.y - my).powi(2) + (s.travel_mm - md).powi(2);
        }
    }
    let scale = (spread / n).sqrt();
    if !(scale.is_finite() && scale > 0.0) {
        return Err(SolveError::Degenerate(format!(
            "the points have no spread ({scale} mm)"
        )));
    }
    // Normal equations of the centred, scaled system, accumulated without a dense matrix;
    // Jacobi-scaled and solved by a symmetric eigendecomposition, which also gives the rank.
    let mut ata = Matrix6::<f64>::zeros();
    let mut atb = Vector6::<f64>::zeros();
    for s in stops {
        let d = (s.travel_mm - md) / scale;
        for p in &s.points_mm {
            let x = (p.x - mx) / scale;
            let y = (p.y - my) / scale;
            let row = Vector6::new(2.0 * x, 2.0 * y, -2.0 * d * x, -2.0 * d * y, -1.0, 2.0 * d);
            let rhs = x * x + y * y + d * d;
            for c in 0..6 {
                for r in c..6 {
                    ata[(r, c)] += row[r] * row[c];
                }
            }
            atb += row * rhs;
        }
    }
    for c in 0..6 {
        for r in (c + 1)..6 {
            ata[(c, r)] = ata[(r, c)];
        }
    }
    let mut jacobi = Vector6::<f64>::zeros();
    for i in 0..6 {
        let dii = ata[(i, i)];
        if dii.is_nan() || dii <= 0.0 {
            return Err(SolveError::Degenerate(format!(
                "the closed-form system has an empty column {i}: the points do not determine a \
                 sphere and a rail direction"
            )));
        }
        jacobi[i] = 1.0 / dii.sqrt();
    }
    let scaled = Matrix6::from_fn(|r, c| ata[(r, c)] * jacobi[r] * jacobi[c]);
    let eig = scaled.symmetric_eigen();
    let (lo, hi) = eig
        .eigenvalues
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        });
    if lo.is_nan() || lo <= MIN_EIGEN_RATIO * hi {
        return Err(SolveError::Degenerate(format!(
            "the closed-form system is singular (eigenvalue ratio {:.2e}): the points do not \
             determine a sphere and a rail direction",
            lo / hi
        )));
    }
    let rhs_scaled = atb.component_mul(&jacobi);
    let mut y = Vector6::<f64>::zeros();
    for (k, lambda) in eig.eigenvalues.iter().enumerate() {
        let q = eig.eigenvectors.column(k);
        y += q * (q.dot(&rhs_scaled) / lambda);
    }
    let theta = y.component_mul(&jacobi);
    let (cx, cy, vx, vy, big_a, big_b) =
        (theta[0], theta[1], theta[2], theta[3], theta[4], theta[5]);
    let vz2 = 1.0 - vx * vx - vy * vy;
    let vz = rail_toward.sign() * vz2.max(0.0).sqrt();
    if vz.is_nan() || vz.abs() < MIN_ABS_VZ {
        return Err(SolveError::Degenerate(format!(
            "the closed form puts the rail in the scan plane (|v_xy|² = {:.6}): inconsistent \
             data or a rail parallel to the scan plane",
            vx * vx + vy * vy
        )));
    }
    let direction = Vector3::new(vx, vy, vz).normalize();
    let cz = (big_b - vx * cx - vy * cy) / vz;
    let center_scaled = Vector3::new(cx, cy, cz);
    let radius = match radius_mm {
        Some(r) => r,
        None => {
            let r2 = center_scaled.norm_squared() - big_a;
            if r2.is_nan() || r2 <= 0.0 {
                return Err(SolveError::Degenerate(format!(
                    "the closed form gives a non-positive squared radius ({:.3e} mm²)",
                    r2 * scale * scale
                )));
            }
            scale * r2.sqrt()
        }
    };
    let center = Point3::new(mx, my, 0.0) + center_scaled * scale + direction * md;
    let estimate = InitialEstimate {
        direction,
        center_mm: center,
        radius_mm: radius,
    };
    let finite = direction.iter().all(|x| x.is_finite())
        && center.iter().all(|x| x.is_finite())
        && radius.is_finite();
    if !finite {
        return Err(SolveError::NonFiniteResult(format!(
            "closed form: {estimate:?}"
        )));
    }
    Ok(estimate)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::synth::{Scene, angle_between};
    use rand::SeedableRng;
    use rand_chacha::ChaCha20Rng;

    /// Noise-free data: the closed form is exact up to rounding.
    const EXACT_ANGLE_RAD: f64 = 1e-9;
    const EXACT_MM: f64 = 1e-7;

    #[test]
    fn noise_free_closed_form_is_exact_with_known_and_free_radius() {
        let mut rng = ChaCha20Rng::seed_from_u64(1);
        let mut scene = Scene::paper_like();
        scene.noise = None;
        let stops = scene.scan(&mut rng);
        assert!(stops.iter().all(|s| s.points_mm.len() > 10));
        for radius in [Some(114.0), None] {
            let est = closed_form(&stops, radius, RailToward::PlusZ).expect("closed form");
            let angle = angle_between(&est.direction, &scene.direction);
            assert!(angle < EXACT_ANGLE_RAD, "{angle} < {EXACT_ANGLE_RAD}?");
            assert!(
                (est.center_mm - scene.center_mm).norm() < EXACT_MM,
                "{:?}",
                est.center_mm
            );
            assert!(
                (est.radius_mm - 114.0).abs() < EXACT_MM,
                "{}",
                est.radius_mm
            );
        }
    }

    #[test]
    fn rail_toward_picks_the_mirror() {
        let mut rng = ChaCha20Rng::seed_from_u64(2);
        let mut scene = Scene::paper_like();
        scene.noise = None;
        let stops = scene.scan(&mut rng);
        let plus = closed_form(&stops, Some(114.0), RailToward::PlusZ).expect("plus");
        let minus = closed_form(&stops, Some(114.0), RailToward::MinusZ).expect("minus");
        assert!(plus.direction.z > 0.0 && minus.direction.z < 0.0);
        assert!((plus.direction.x - minus.direction.x).abs() < 1e-12);
        assert!((plus.center_mm.z + minus.center_mm.z).abs() < 1e-7);
        assert!((plus.center_mm.y - minus.center_mm.y).abs() < 1e-7);
    }

    #[test]
    fn bad_radius_is_rejected() {
        let mut rng = ChaCha20Rng::seed_from_u64(2);
        let stops = Scene::paper_like().scan(&mut rng);
        for r in [0.0, -3.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                closed_form(&stops, Some(r), RailToward::PlusZ),
                Err(SolveError::MissingRadius { .. })
            ));
        }
    }
}
