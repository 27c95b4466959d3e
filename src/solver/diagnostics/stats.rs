//! Tail probabilities, expressed as "σ-equivalents": the |z| of a normal variable whose
//! two-sided tail has the same probability. Every check reports its evidence in these
//! units, so one pair of thresholds (3 and 5 by default) serves every statistic.

use std::f64::consts::SQRT_2;

/// ln erfc(x), accurate to ~1.2e-7 relative for every x (Numerical Recipes' `erfcc`
/// Chebyshev fit, used in its logarithmic form so deep tails do not underflow).
pub fn ln_erfc(x: f64) -> f64 {
    if x < 0.0 {
        // erfc(x) = 2 − erfc(−x), in (1, 2]: no underflow here.
        return (2.0 - ln_erfc(-x).exp()).ln();
    }
    let t = 1.0 / (1.0 + 0.5 * x);
    let poly = -1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    t.ln() - x * x + poly
}

/// ln of the two-sided normal tail probability P(|Z| ≥ z).
pub fn ln_two_sided_p(z: f64) -> f64 {
    ln_erfc(z.abs() / SQRT_2)
}

/// The σ-equivalent of a tail probability given by its logarithm: the z ≥ 0 with
/// P(|Z| ≥ z) = p. 0 for p ≥ 1; capped at 100.
pub fn sigmas_from_ln_p(ln_p: f64) -> f64 {
    if ln_p.is_nan() {
        return f64::NAN;
    }
    if ln_p >= 0.0 {
        return 0.0;
    }
    let (mut lo, mut hi) = (0.0f64, 100.0f64);
    if ln_two_sided_p(hi) > ln_p {
        return hi;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if ln_two_sided_p(mid) > ln_p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-12 {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// ln P(χ²₂ ≥ x) = −x/2 (exact for 2 degrees of freedom).
pub fn ln_chi2_2_upper(x: f64) -> f64 {
    -0.5 * x.max(0.0)
}

/// ln P(χ²_k ≥ x) by the Wilson-Hilferty cube-root normal approximation (good to a few %
/// in p for k ≥ 3, exact enough for a verdict).
pub fn ln_chi2_upper(x: f64, dof: usize) -> f64 {
    if dof == 2 {
        return ln_chi2_2_upper(x);
    }
    let k = dof.max(1) as f64;
    let a = 2.0 / (9.0 * k);
    let z = ((x.max(0.0) / k).cbrt() - (1.0 - a)) / a.sqrt();
    // Upper tail of N(0,1): erfc(z/√2)/2.
    ln_erfc(z / SQRT_2) - std::f64::consts::LN_2
}

/// σ-equivalent of |deviation| / σ, handling σ = 0 (noise-free data): 0 when the deviation
/// is 0 too, infinite otherwise.
pub fn z_score(deviation: f64, sigma: f64) -> f64 {
    if sigma > 0.0 {
        deviation.abs() / sigma
    } else if deviation == 0.0 {
        0.0
    } else {
        f64::INFINITY
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigma_equivalents_match_the_normal_table() {
        // P(|Z| ≥ 1.96) = 0.05, P(|Z| ≥ 3) = 0.0026998, P(|Z| ≥ 5) = 5.733e-7.
        for (z, p) in [(1.959964, 0.05), (3.0, 0.002_699_796), (5.0, 5.733_031e-7)] {
            let got = ln_two_sided_p(z).exp();
            assert!((got / p - 1.0).abs() < 1e-5, "z {z}: {got} vs {p}");
            assert!((sigmas_from_ln_p(p.ln()) - z).abs() < 1e-5);
        }
        assert_eq!(sigmas_from_ln_p(0.0), 0.0);
        // Deep tails do not underflow.
        let z = sigmas_from_ln_p(-2000.0);
        assert!(z > 60.0 && z < 100.0, "{z}");
        assert!((ln_erfc(-1.0).exp() - 1.842_700_79).abs() < 1e-6);
    }

    #[test]
    fn chi2_tails() {
        // χ²₂ ≥ 11.829 has p = 0.0027 (3σ); Wilson-Hilferty for k = 30: P(χ² ≥ 50.892) = 0.01.
        assert!((sigmas_from_ln_p(ln_chi2_2_upper(11.829)) - 3.0).abs() < 1e-3);
        let p = ln_chi2_upper(50.892, 30).exp();
        assert!((p / 0.01 - 1.0).abs() < 0.05, "{p}");
    }
}
