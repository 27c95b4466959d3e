//! Circle fit of one stop's sphere points in the lidar plane (paper eq. 3).
//!
//! A lidar sees only the near side of the ball, so each stop is a short arc, where the
//! simple Kåsa fit is biased toward small radii (and a small r_k biases h_k, eq. 4).
//! We start from Taubin's algebraic fit (Taubin 1991; Chernov's Newton form of its
//! characteristic polynomial), which is nearly unbiased and stable on short arcs, then
//! refine the geometric residual e_i = ‖p_i − c‖ − r by Levenberg-Marquardt in (c_x, c_y, r).

use nalgebra::{Matrix3, Point2, Vector2, Vector3};

/// A circle in the lidar plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    /// Centre, mm.
    pub center_mm: Point2<f64>,
    /// Radius, mm.
    pub radius_mm: f64,
}

impl Circle {
    /// Signed geometric residual of a point: distance to the centre minus the radius.
    pub fn residual_mm(&self, p: &Point2<f64>) -> f64 {
        (p - self.center_mm).norm() - self.radius_mm
    }
}

/// A fitted circle with the statistics we report per stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircleFit {
    /// The circle.
    pub circle: Circle,
    /// RMS of the geometric residuals.
    pub rms_mm: f64,
    /// Angular extent of the points seen from the centre (360° minus the largest gap).
    pub arc_deg: f64,
    /// Number of points fitted.
    pub points: usize,
}

/// Why a circle could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CircleError {
    /// Fewer than three points.
    #[error("a circle needs at least 3 points, got {0}")]
    TooFewPoints(usize),
    /// A coordinate is NaN or infinite.
    #[error("a point coordinate is not finite")]
    NonFinite,
    /// The points are (nearly) collinear or coincident.
    #[error("the points are collinear or coincident: no circle through them")]
    Degenerate,
}

/// Fits a circle: Taubin's algebraic fit refined geometrically.
///
/// # Errors
/// Fewer than 3 points, non-finite coordinates, or collinear points.
pub fn fit_circle(points: &[Point2<f64>]) -> Result<CircleFit, CircleError> {
    let initial = fit_taubin(points)?;
    let circle = refine_geometric(points, initial);
    Ok(circle_fit_stats(points, circle))
}

/// RMS residual and arc coverage of `points` about `circle`.
pub fn circle_fit_stats(points: &[Point2<f64>], circle: Circle) -> CircleFit {
    let n = points.len();
    let sum_sq: f64 = points.iter().map(|p| circle.residual_mm(p).powi(2)).sum();
    CircleFit {
        circle,
        rms_mm: if n > 0 {
            (sum_sq / n as f64).sqrt()
        } else {
            0.0
        },
        arc_deg: arc_coverage_deg(points, &circle.center_mm),
        points: n,
    }
}

/// Taubin's algebraic circle fit (Chernov's formulation: Newton's method on the
/// characteristic polynomial of the Taubin-constrained moment matrix).
///
/// # Errors
/// Fewer than 3 points, non-finite coordinates, or collinear points.
pub fn fit_taubin(points: &[Point2<f64>]) -> Result<Circle, CircleError> {
    let n = points.len();
    if n < 3 {
        return Err(CircleError::TooFewPoints(n));
    }
    if points.iter().any(|p| !p.x.is_finite() || !p.y.is_finite()) {
        return Err(CircleError::NonFinite);
    }
    let nf = n as f64;
    let mean = points
        .iter()
        .fold(Vector2::zeros(), |acc, p| acc + p.coords)
        / nf;
    let (mut mxx, mut myy, mut mxy, mut mxz, mut myz, mut mzz) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for p in points {
        let x = p.x - mean.x;
        let y = p.y - mean.y;
        let z = x * x + y * y;
        mxx += x * x;
        myy += y * y;
        mxy += x * y;
        mxz += x * z;
        myz += y * z;
        mzz += z * z;
    }
    let (mxx, myy, mxy, mxz, myz, mzz) =
        (mxx / nf, myy / nf, mxy / nf, mxz / nf, myz / nf, mzz / nf);
    let mz = mxx + myy;
    // Scale-free collinearity test: the smaller principal second moment against the larger.
    let cov_xy = mxx * myy - mxy * mxy;
    let spread = mz * mz;
    if spread <= 0.0 || cov_xy <= 1e-14 * spread {
        return Err(CircleError::Degenerate);
    }
    let var_z = mzz - mz * mz;
    let a3 = 4.0 * mz;
    let a2 = -3.0 * mz * mz - mzz;
    let a1 = var_z * mz + 4.0 * cov_xy * mz - mxz * mxz - myz * myz;
    let a0 = mxz * (mxz * myy - myz * mxy) + myz * (myz * mxx - mxz * mxy) - var_z * cov_xy;
    let (a22, a33) = (2.0 * a2, 3.0 * a3);
    let mut x = 0.0;
    let mut y = a0;
    for _ in 0..100 {
        let dy = a1 + x * (a22 + a33 * x);
        let x_new = x - y / dy;
        if !x_new.is_finite() || x_new == x {
            break;
        }
        let y_new = a0 + x_new * (a1 + x_new * (a2 + x_new * a3));
        if y_new.abs() >= y.abs() {
            break;
        }
        x = x_new;
        y = y_new;
    }
    let det = x * x - x * mz + cov_xy;
    if det.abs() <= f64::EPSILON * spread {
        return Err(CircleError::Degenerate);
    }
    let xc = (mxz * (myy - x) - myz * mxy) / det / 2.0;
    let yc = (myz * (mxx - x) - mxz * mxy) / det / 2.0;
    let radius = (xc * xc + yc * yc + mz).sqrt();
    let circle = Circle {
        center_mm: Point2::new(xc + mean.x, yc + mean.y),
        radius_mm: radius,
    };
    if circle.center_mm.x.is_finite() && circle.center_mm.y.is_finite() && radius.is_finite() {
        Ok(circle)
    } else {
        Err(CircleError::Degenerate)
    }
}

/// Geometric (orthogonal-distance) refinement by Levenberg-Marquardt in (c_x, c_y, r).
/// Returns `initial` unchanged when no step lowers the cost. Each trial's cost and normal
/// equations come from one pass over the points, so that an accepted step (most of them)
/// starts the next iteration without another.
pub fn refine_geometric(points: &[Point2<f64>], initial: Circle) -> Circle {
    let mut current = initial;
    let mut at_current = geometric_normal_equations(points, &current);
    let mut lambda = 1e-3;
    for _ in 0..100 {
        let (jtj, jte) = (at_current.jtj, at_current.jte);
        let mut improved = false;
        for _ in 0..10 {
            let mut damped = jtj;
            for i in 0..3 {
                damped[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
            }
            let Some(step) = damped.lu().solve(&(-jte)) else {
                lambda *= 10.0;
                continue;
            };
            let trial = Circle {
                center_mm: current.center_mm + Vector2::new(step.x, step.y),
                radius_mm: current.radius_mm + step.z,
            };
            let at_trial = geometric_normal_equations(points, &trial);
            if at_trial.cost.is_finite() && at_trial.cost <= at_current.cost {
                let relative_step = step.norm() / (1.0 + current.radius_mm.abs());
                current = trial;
                at_current = at_trial;
                lambda = (lambda * 0.3).max(1e-12);
                improved = relative_step > 1e-13;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    current
}

/// The sum of squared geometric residuals of a circle and its Gauss-Newton normal
/// equations in (c_x, c_y, r).
struct GeometricNormal {
    cost: f64,
    jtj: Matrix3<f64>,
    jte: Vector3<f64>,
}

fn geometric_normal_equations(points: &[Point2<f64>], c: &Circle) -> GeometricNormal {
    let mut cost = 0.0;
    let mut jtj = Matrix3::<f64>::zeros();
    let mut jte = Vector3::<f64>::zeros();
    for p in points {
        let d = p - c.center_mm;
        let dist = d.norm();
        let e = dist - c.radius_mm;
        cost += e * e;
        if dist <= 0.0 {
            continue;
        }
        // ∂e/∂(c_x, c_y, r) = (−d_x/‖d‖, −d_y/‖d‖, −1).
        let row = Vector3::new(-d.x / dist, -d.y / dist, -1.0);
        jtj += row * row.transpose();
        jte += row * e;
    }
    GeometricNormal { cost, jtj, jte }
}

/// Angular coverage of points around a centre: 360° minus the largest angular gap.
pub fn arc_coverage_deg(points: &[Point2<f64>], center: &Point2<f64>) -> f64 {
    if points.len() < 2 {
        return 0.0;
    }
    let mut angles: Vec<f64> = points
        .iter()
        .map(|p| (p.y - center.y).atan2(p.x - center.x))
        .collect();
    angles.sort_by(f64::total_cmp);
    let wrap_gap = angles[0] + std::f64::consts::TAU - angles[angles.len() - 1];
    let largest_gap = angles
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(wrap_gap, f64::max);
    (std::f64::consts::TAU - largest_gap).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha20Rng;
    use rand_distr::{Distribution, Normal};

    const EXACT_TOL_MM: f64 = 1e-9;

    fn arc(center: Point2<f64>, r: f64, from_deg: f64, to_deg: f64, n: usize) -> Vec<Point2<f64>> {
        (0..n)
            .map(|i| {
                let t = (from_deg + (to_deg - from_deg) * i as f64 / (n - 1) as f64).to_radians();
                center + Vector2::new(r * t.cos(), r * t.sin())
            })
            .collect()
    }

    #[test]
    fn noise_free_short_arc_is_exact() {
        let c = Point2::new(40.0, 498.0);
        let pts = arc(c, 87.3, 200.0, 260.0, 30);
        let fit = fit_circle(&pts).expect("fit");
        assert!((fit.circle.center_mm - c).norm() < EXACT_TOL_MM);
        assert!((fit.circle.radius_mm - 87.3).abs() < EXACT_TOL_MM);
        assert!((fit.arc_deg - 60.0).abs() < 1e-9, "{}", fit.arc_deg);
        assert!(fit.rms_mm < EXACT_TOL_MM);
    }

    #[test]
    fn noisy_short_arcs_have_small_radius_bias() {
        // Kåsa is biased low on 60° arcs at this noise; Taubin + geometric must not be.
        let mut rng = ChaCha20Rng::seed_from_u64(7);
        let noise = Normal::new(0.0, 0.8).expect("normal");
        let c = Point2::new(0.0, 500.0);
        let r = 100.0;
        let trials = 400;
        let mut bias = 0.0;
        for _ in 0..trials {
            let start: f64 = rng.random_range(0.0..360.0);
            let pts: Vec<_> = arc(c, r, start, start + 60.0, 30)
                .into_iter()
                .map(|p| {
                    let u = (p - c).normalize();
                    p + u * noise.sample(&mut rng)
                })
                .collect();
            bias += fit_circle(&pts).expect("fit").circle.radius_mm - r;
        }
        bias /= trials as f64;
        assert!(bias.abs() < 0.6, "mean radius bias {bias} mm");
    }

    #[test]
    fn collinear_and_tiny_inputs_are_errors() {
        let line: Vec<_> = (0..10)
            .map(|i| Point2::new(i as f64, 2.0 * i as f64))
            .collect();
        assert_eq!(fit_circle(&line), Err(CircleError::Degenerate));
        assert_eq!(fit_circle(&line[..2]), Err(CircleError::TooFewPoints(2)));
        let same = vec![Point2::new(1.0, 1.0); 5];
        assert_eq!(fit_circle(&same), Err(CircleError::Degenerate));
        let mut bad = arc(Point2::origin(), 10.0, 0.0, 90.0, 5);
        bad[2].x = f64::NAN;
        assert_eq!(fit_circle(&bad), Err(CircleError::NonFinite));
    }

    #[test]
    fn translation_moves_the_centre_and_keeps_the_radius() {
        let mut rng = ChaCha20Rng::seed_from_u64(11);
        let noise = Normal::new(0.0, 0.5).expect("normal");
        let pts: Vec<_> = arc(Point2::new(3.0, 4.0), 50.0, 10.0, 130.0, 40)
            .into_iter()
            .map(|p| p + Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng)))
            .collect();
        let shift = Vector2::new(-700.0, 250.0);
        let moved: Vec<_> = pts.iter().map(|p| p + shift).collect();
        let a = fit_circle(&pts).expect("fit");
        let b = fit_circle(&moved).expect("fit");
        assert!((b.circle.center_mm - (a.circle.center_mm + shift)).norm() < 1e-7);
        assert!((a.circle.radius_mm - b.circle.radius_mm).abs() < 1e-7);
        let mut reversed = pts.clone();
        reversed.reverse();
        let c = fit_circle(&reversed).expect("fit");
        assert!((c.circle.center_mm - a.circle.center_mm).norm() < 1e-9);
    }

    #[test]
    fn arc_coverage_wraps_through_the_seam() {
        let pts = arc(Point2::origin(), 1.0, 170.0, 190.0, 11);
        assert!((arc_coverage_deg(&pts, &Point2::origin()) - 20.0).abs() < 1e-9);
    }
}
