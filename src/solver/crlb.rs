//! Fisher information, covariance and the Cramér-Rao bound of the rail direction, from the
//! one residual model of [`super::geometry`].
//!
//! With Gaussian residuals of σ_g,i (from [`RangeNoise`] at the true incidence angle), the
//! Fisher information of θ = (c, a, b[, r]) is F = Σ ∇e_i ∇e_iᵀ / σ_g,i². Any unbiased
//! estimator of v then has E[a² + b²] ≥ trace((F⁻¹)_vv), so the RMS angle error is at least
//! √trace((F⁻¹)_vv) ([`direction_bound_deg`]). (To first order, the range model
//! ρ_i = ρ(θ_i; θ) + noise gives the same F: ∂ρ/∂θ = −∇e / cos ι and σ_g = σ_ρ cos ι.)

use nalgebra::{DMatrix, Matrix2, Matrix6, Point3, Vector3};

use super::StopPoints;
use super::geometry::{self, Loss, RailSphere, ResidualModel, TangentBasis};
use super::noise::RangeNoise;
use super::solution::{Covariance, SolveError};

/// Smallest reciprocal condition number (of the Jacobi-scaled matrix) we invert.
const MIN_RCOND: f64 = 1e-13;

/// Number of parameters: 5, or 6 with a free radius.
pub fn parameter_count(free_radius: bool) -> usize {
    if free_radius { 6 } else { 5 }
}

/// Inverse of a symmetric positive-definite p×p matrix, Jacobi-scaled for conditioning.
///
/// # Errors
/// [`SolveError::Degenerate`] when the matrix is singular or nearly so.
pub fn inverse_spd(m: &DMatrix<f64>) -> Result<DMatrix<f64>, SolveError> {
    let p = m.nrows();
    let mut scale = nalgebra::DVector::<f64>::zeros(p);
    for i in 0..p {
        let d = m[(i, i)];
        if !(d.is_finite() && d > 0.0) {
            return Err(SolveError::Degenerate(format!(
                "normal matrix diagonal entry {i} is {d}: a parameter is not determined"
            )));
        }
        scale[i] = 1.0 / d.sqrt();
    }
    let scaled = DMatrix::from_fn(p, p, |r, c| m[(r, c)] * scale[r] * scale[c]);
    let eig = scaled.clone().symmetric_eigen();
    let (lo, hi) = eig
        .eigenvalues
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        });
    if lo.is_nan() || lo <= MIN_RCOND * hi {
        return Err(SolveError::Degenerate(format!(
            "singular normal equations (reciprocal condition {:.2e})",
            lo / hi
        )));
    }
    let inv = scaled
        .cholesky()
        .ok_or_else(|| SolveError::Degenerate("normal matrix is not positive definite".into()))?
        .inverse();
    Ok(DMatrix::from_fn(p, p, |r, c| {
        inv[(r, c)] * scale[r] * scale[c]
    }))
}

/// Huber's robust residual variance (see [`covariance_at`]).
pub(crate) fn robust_residual_variance(
    stops: &[&StopPoints],
    model: &RailSphere,
    basis: &TangentBasis,
    terms: &[geometry::PointNoise],
    loss: Loss,
    dof: usize,
) -> f64 {
    let (mut sum_psi2, mut sum_dpsi, mut n) = (0.0, 0.0, 0usize);
    let mut i = 0usize;
    for s in stops {
        for p in &s.points_mm {
            let pn = terms.get(i).copied().unwrap_or(geometry::PointNoise::UNIT);
            i += 1;
            let (e, _) = geometry::term_with(model, basis, p, s.travel_mm, &pn);
            let x = pn.loss_scale * e;
            let r = pn.weight.sqrt() * e;
            sum_psi2 += (loss.irls_weight(x) * r).powi(2);
            sum_dpsi += loss.psi_prime(x);
            n += 1;
        }
    }
    // Guard against a loss that rejects nearly everything.
    let mean_dpsi = (sum_dpsi / n.max(1) as f64).max(0.05);
    sum_psi2 / dof.max(1) as f64 / (mean_dpsi * mean_dpsi)
}

fn top_left(m: &Matrix6<f64>, p: usize) -> DMatrix<f64> {
    DMatrix::from_fn(p, p, |r, c| m[(r, c)])
}

/// Fisher information F = Σ ∇e ∇eᵀ / σ_g² at `model` (p×p, p = [`parameter_count`]), with
/// σ_g from `noise` at each point's incidence under `model`. Also returns the tangent basis
/// its v-parameters refer to.
pub fn fisher_information(
    stops: &[StopPoints],
    model: &RailSphere,
    noise: &RangeNoise,
    order: ResidualModel,
    free_radius: bool,
) -> (DMatrix<f64>, TangentBasis) {
    let refs: Vec<&StopPoints> = stops.iter().collect();
    let mut weights = Vec::new();
    geometry::noise_terms_into(&refs, model, Some(noise), order, &mut weights);
    let basis = TangentBasis::at(&model.direction);
    let ne = geometry::normal_equations(
        &refs,
        model,
        &basis,
        Some(&weights),
        Loss::None,
        free_radius,
    );
    (top_left(&ne.jtwj, parameter_count(free_radius)), basis)
}

/// The Cramér-Rao bound on the RMS angle error of v, degrees: √trace((F⁻¹)_vv) with F the
/// Fisher information at the true parameters (first-order noise model). `stops` should hold
/// noise-free points (the Jacobian is evaluated at them); the bound is infinite when F is
/// singular.
pub fn direction_bound_deg(
    true_center: &Point3<f64>,
    true_direction: &Vector3<f64>,
    radius_mm: f64,
    stops: &[StopPoints],
    noise: &RangeNoise,
    free_radius: bool,
) -> f64 {
    let model = RailSphere {
        center_mm: *true_center,
        direction: true_direction.normalize(),
        radius_mm,
    };
    direction_sigma_deg(stops, &model, noise, ResidualModel::FirstOrder, free_radius)
}

/// √trace((F⁻¹)_vv) in degrees for the Fisher information of [`fisher_information`] with
/// the given noise order (infinite when F is singular). With [`ResidualModel::FirstOrder`] at the
/// truth this is the Cramér-Rao bound; with [`ResidualModel::AlongBeam`] it is the asymptotic RMS
/// error of the joint solver's weighted geometric fit.
pub fn direction_sigma_deg(
    stops: &[StopPoints],
    model: &RailSphere,
    noise: &RangeNoise,
    order: ResidualModel,
    free_radius: bool,
) -> f64 {
    let (f, _) = fisher_information(stops, model, noise, order, free_radius);
    match inverse_spd(&f) {
        Ok(inv) => {
            let t = inv[(geometry::DIRECTION, geometry::DIRECTION)]
                + inv[(geometry::DIRECTION + 1, geometry::DIRECTION + 1)];
            t.max(0.0).sqrt().to_degrees()
        }
        Err(_) => f64::INFINITY,
    }
}

/// The estimate's covariance σ̂² (JᵀWJ)⁻¹ at `model`, W the noise weights. For least squares
/// σ̂² = Σ w e² / (N − p); for a robust loss it is Huber's M-estimator scale (Huber 1981,
/// §7.6): σ̂² = [Σ ψ(r)² / (N − p)] / [mean ψ'(r)]² over the whitened residuals r = √w e
/// (the loss seen in the units of [`Loss`]'s documentation), which discounts the points the
/// loss discounts instead of letting outliers inflate σ̂².
///
/// # Errors
/// [`SolveError::Degenerate`] when JᵀWJ is singular or N ≤ p.
pub fn covariance_at(
    stops: &[&StopPoints],
    model: &RailSphere,
    noise: Option<&RangeNoise>,
    order: ResidualModel,
    loss: Loss,
    free_radius: bool,
) -> Result<Covariance, SolveError> {
    let p = parameter_count(free_radius);
    let mut terms = Vec::new();
    geometry::noise_terms_into(stops, model, noise, order, &mut terms);
    let basis = TangentBasis::at(&model.direction);
    let ne =
        geometry::normal_equations(stops, model, &basis, Some(&terms), Loss::None, free_radius);
    if ne.points <= p {
        return Err(SolveError::Degenerate(format!(
            "{} points cannot determine {p} parameters with a residual variance",
            ne.points
        )));
    }
    let dof = ne.points - p;
    let sigma2 = match loss {
        Loss::None => ne.weighted_sq / dof as f64,
        _ => robust_residual_variance(stops, model, &basis, &terms, loss, dof),
    };
    let inv = inverse_spd(&top_left(&ne.jtwj, p))?;
    Ok(covariance_of(inv * sigma2, &basis, sigma2, dof))
}

/// The [`Covariance`] of `parameters` (θ's covariance, v's tangent parameters at
/// [`geometry::DIRECTION`]) in the tangent `basis`.
pub(crate) fn covariance_of(
    parameters: DMatrix<f64>,
    basis: &TangentBasis,
    residual_variance: f64,
    degrees_of_freedom: usize,
) -> Covariance {
    let d = geometry::DIRECTION;
    let direction_tangent = Matrix2::new(
        parameters[(d, d)],
        parameters[(d, d + 1)],
        parameters[(d + 1, d)],
        parameters[(d + 1, d + 1)],
    );
    Covariance {
        parameters,
        direction_tangent,
        tangent_basis: [basis.e1, basis.e2],
        residual_variance,
        degrees_of_freedom,
    }
}

/// The Cramér-Rao bound of a continuous sweep: the RMS errors no unbiased estimator of
/// (c, v[, r], τ) can beat.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuousBound {
    /// √trace((F⁻¹)_vv), degrees (τ a free parameter).
    pub direction_deg: f64,
    /// √(F⁻¹)_ττ, seconds.
    pub time_offset_s: f64,
    /// The direction's bound with τ known, degrees.
    pub direction_known_offset_deg: f64,
}

/// The Cramér-Rao bound of v and τ for a continuous sweep (each return at its own travel
/// x(t + τ) − x_ref, [`super::continuous`]) at the true parameters `model` and `tau_s`,
/// with F = Σ ∇e ∇eᵀ/σ_g² over θ = (c, a, b[, r], τ) and ∂e/∂τ from
/// [`geometry::offset_derivative`]. `data` should hold noise-free returns (the Jacobian is
/// evaluated at them). Infinite bounds when F is singular (e.g. τ at one constant speed).
///
/// # Errors
/// A track of fewer than two reports, times not parallel to the points.
pub fn continuous_bound(
    data: &super::continuous::ContinuousData,
    model: &RailSphere,
    tau_s: f64,
    noise: &RangeNoise,
    free_radius: bool,
) -> Result<ContinuousBound, SolveError> {
    let returns = super::continuous::Returns::at(data, tau_s, 0.0)?;
    let (ne, _) = returns.information(model, Some(noise), ResidualModel::FirstOrder);
    let bound = |with_offset: bool| {
        let mut free: Vec<usize> = (0..parameter_count(free_radius)).collect();
        if with_offset {
            free.push(geometry::TIME_OFFSET);
        }
        let p = free.len();
        let f = DMatrix::from_fn(p, p, |r, c| ne.jtwj[(free[r], free[c])]);
        match inverse_spd(&f) {
            Ok(inv) => {
                let d = geometry::DIRECTION;
                let v = (inv[(d, d)] + inv[(d + 1, d + 1)])
                    .max(0.0)
                    .sqrt()
                    .to_degrees();
                let t = if with_offset {
                    inv[(p - 1, p - 1)].max(0.0).sqrt()
                } else {
                    0.0
                };
                (v, t)
            }
            Err(_) => (f64::INFINITY, f64::INFINITY),
        }
    };
    let (direction_deg, time_offset_s) = bound(true);
    let (direction_known_offset_deg, _) = bound(false);
    Ok(ContinuousBound {
        direction_deg,
        time_offset_s,
        direction_known_offset_deg,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::synth::Scene;
    use rand::SeedableRng;
    use rand_chacha::ChaCha20Rng;

    fn clean_paper_like() -> (Scene, Vec<StopPoints>) {
        let mut scene = Scene::paper_like();
        scene.noise = None;
        let stops = scene.scan(&mut ChaCha20Rng::seed_from_u64(4));
        (scene, stops)
    }

    #[test]
    fn bound_scales_with_sigma_and_grows_with_a_free_radius() {
        let (scene, stops) = clean_paper_like();
        let bound = |noise: &RangeNoise, free| {
            direction_bound_deg(
                &scene.center_mm,
                &scene.direction,
                114.0,
                &stops,
                noise,
                free,
            )
        };
        // No grazing floor, no quantisation: σ_g = σ₀ cos ι, so F ∝ 1/σ₀².
        let n1 = RangeNoise {
            sigma_mm: 0.8,
            grazing_floor: 1.0,
            quantisation_mm: 0.0,
        };
        let n2 = RangeNoise {
            sigma_mm: 1.6,
            ..n1
        };
        let (b1, b2) = (bound(&n1, false), bound(&n2, false));
        assert!(b1.is_finite() && b1 > 0.0);
        assert!((b2 / b1 - 2.0).abs() < 1e-9, "{b2} / {b1}");
        let d = RangeNoise::default();
        assert!(bound(&d, true) >= bound(&d, false));
        // Fewer stops, less information.
        let half: Vec<StopPoints> = stops.iter().step_by(2).cloned().collect();
        let b_half =
            direction_bound_deg(&scene.center_mm, &scene.direction, 114.0, &half, &d, false);
        assert!(b_half > bound(&d, false));
    }

    #[test]
    fn singular_information_gives_an_infinite_bound() {
        let (scene, stops) = clean_paper_like();
        // One stop only: the direction is not observable.
        let one = vec![stops[10].clone()];
        let b = direction_bound_deg(
            &scene.center_mm,
            &scene.direction,
            114.0,
            &one,
            &RangeNoise::default(),
            false,
        );
        assert!(b.is_infinite());
    }

    #[test]
    fn covariance_at_truth_matches_the_inverse_information() {
        // With residuals of exactly unit weighted variance the covariance is F⁻¹: use the
        // noisy scan, and compare the direction block with the bound within 15%.
        let scene = Scene::paper_like();
        let noisy = scene.scan(&mut ChaCha20Rng::seed_from_u64(4));
        let clean = scene.scan_noise_free(&mut ChaCha20Rng::seed_from_u64(4));
        let noise = RangeNoise::default();
        let model = RailSphere {
            center_mm: scene.center_mm,
            direction: scene.direction,
            radius_mm: 114.0,
        };
        let refs: Vec<&StopPoints> = noisy.iter().collect();
        let cov = covariance_at(
            &refs,
            &model,
            Some(&noise),
            ResidualModel::FirstOrder,
            Loss::None,
            false,
        )
        .expect("covariance");
        let sigma = cov.direction_tangent.trace().sqrt().to_degrees();
        let bound = direction_bound_deg(
            &scene.center_mm,
            &scene.direction,
            114.0,
            &clean,
            &noise,
            false,
        );
        assert!(
            (sigma / bound - 1.0).abs() < 0.15,
            "σ {sigma}° vs bound {bound}°"
        );
        assert_eq!(cov.parameters.nrows(), 5);
        assert_eq!(
            cov.degrees_of_freedom,
            refs.iter().map(|s| s.points_mm.len()).sum::<usize>() - 5
        );
    }
}
