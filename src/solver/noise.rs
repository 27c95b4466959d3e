//! The lidar's range-noise model, shared by the simulator (to draw noise), the solvers (to
//! weight residuals) and the Cramér-Rao bound (to compute the Fisher information).
//!
//! A return's range error is Gaussian along the beam with σ_ρ = σ₀ / max(cos ι, f), where ι
//! is the angle of incidence on the surface (the spot spreads in depth at grazing
//! incidence) and f the grazing floor that caps the growth, plus uniform quantisation of
//! step q (variance q²/12). Projected on the surface normal, a range error δρ moves a point
//! by δρ·cos ι, so the geometric residual ‖p − c‖ − r has σ_g = σ_ρ·cos ι.

/// Range-noise model of a lidar.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeNoise {
    /// σ₀: Gaussian range noise at normal incidence.
    pub sigma_mm: f64,
    /// f: the smallest cos ι the 1/cos ι growth is applied with (in (0, 1]).
    pub grazing_floor: f64,
    /// q: range quantisation step (0 for none).
    pub quantisation_mm: f64,
}

impl Default for RangeNoise {
    /// The paper's Delta-2 lidar: σ₀ = 0.8 mm, f = 0.2, q = 0.25 mm.
    fn default() -> Self {
        RangeNoise {
            sigma_mm: 0.8,
            grazing_floor: 0.2,
            quantisation_mm: 0.25,
        }
    }
}

impl RangeNoise {
    /// σ of the Gaussian part of the range error at incidence cosine `cos_incidence`.
    pub fn gaussian_sigma_mm(&self, cos_incidence: f64) -> f64 {
        let floor = self.grazing_floor.clamp(1e-6, 1.0);
        self.sigma_mm / cos_incidence.abs().clamp(floor, 1.0)
    }

    /// Total σ of the range error (Gaussian and quantisation) at `cos_incidence`.
    pub fn range_sigma_mm(&self, cos_incidence: f64) -> f64 {
        let g = self.gaussian_sigma_mm(cos_incidence);
        (g * g + self.quantisation_mm * self.quantisation_mm / 12.0).sqrt()
    }

    /// σ of the geometric (surface-normal) residual at `cos_incidence`: σ_ρ·|cos ι|,
    /// kept above a small fraction of σ₀ so silhouette points never get unbounded weight.
    pub fn geometric_sigma_mm(&self, cos_incidence: f64) -> f64 {
        let c = cos_incidence.abs().clamp(0.0, 1.0);
        (self.range_sigma_mm(c) * c).max(1e-3 * self.sigma_mm.max(1e-9))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_grows_at_grazing_incidence_up_to_the_floor() {
        let n = RangeNoise {
            sigma_mm: 1.0,
            grazing_floor: 0.25,
            quantisation_mm: 0.0,
        };
        assert!((n.gaussian_sigma_mm(1.0) - 1.0).abs() < 1e-12);
        assert!((n.gaussian_sigma_mm(0.5) - 2.0).abs() < 1e-12);
        assert!((n.gaussian_sigma_mm(0.1) - 4.0).abs() < 1e-12);
        // Above the floor the normal-direction noise is σ₀ whatever the incidence.
        assert!((n.geometric_sigma_mm(0.5) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn quantisation_adds_its_variance() {
        let n = RangeNoise {
            sigma_mm: 0.0,
            grazing_floor: 0.2,
            quantisation_mm: 0.25,
        };
        assert!((n.range_sigma_mm(1.0) - 0.25 / 12f64.sqrt()).abs() < 1e-12);
    }
}
