//! Segmentation of prepared scans, and the range noise estimated from them.
//!
//! A scan's valid returns, in angle order, are cut into segments where the range jumps
//! (Borges & Aldon's adaptive breakpoint detector, 2004) or where more returns are
//! missing than a dropout or two explains. The last and the first segment are joined
//! across the 0/360° seam when they are continuous there.
//!
//! Adaptive breakpoint: consecutive returns at ranges ρ₁, ρ₂ and angular step Δφ belong to
//! one surface when |ρ₂ − ρ₁| ≤ ρ·sin Δφ / sin(λ − Δφ) + 3σ_ρ, with ρ = min(ρ₁, ρ₂),
//! λ the shallowest surface angle to the beam still taken as continuous (λ = 10° means
//! incidence up to 80°) and σ_ρ the range noise. The threshold grows with range and step.

use std::f64::consts::TAU;

use super::prepared::PreparedScan;

/// Parameters of the segmenter.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SegmentParams {
    /// λ of the adaptive breakpoint detector, radians.
    pub lambda_rad: f64,
    /// Range noise σ_ρ, mm.
    pub sigma_range_mm: f64,
    /// Consecutive missing returns tolerated inside a segment.
    pub max_dropouts: usize,
}

/// A run of consecutive returns of a prepared scan: positions `start, start+1, ...`
/// modulo the scan's length (a segment joined across the seam wraps).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Segment {
    /// First position.
    pub start: usize,
    /// Number of returns.
    pub len: usize,
}

impl Segment {
    /// The segment's positions in a scan of `n` returns (`len` ≤ `n`) as ranges, in
    /// order: one, or two when it wraps through the seam.
    pub fn ranges(&self, n: usize) -> [std::ops::Range<usize>; 2] {
        let end = self.start + self.len;
        if end <= n {
            [self.start..end, 0..0]
        } else {
            [self.start..n, 0..end - n]
        }
    }
}

/// sin Δφ / sin(λ − Δφ) of the adaptive breakpoint threshold, or `None` when Δφ ≥ λ.
fn breakpoint_ratio(dphi_rad: f64, lambda_rad: f64) -> Option<f64> {
    (dphi_rad < lambda_rad).then(|| dphi_rad.sin() / (lambda_rad - dphi_rad).sin())
}

/// The breakpoint test of one scan, with the ratio cached for whole multiples of the
/// scan's angular step (the common case: neighbours, or a dropout or two between).
struct Breakpoints<'a> {
    params: &'a SegmentParams,
    step_rad: f64,
    /// ratio[m] for Δφ = (m + 1) step.
    ratio: Vec<Option<f64>>,
}

impl<'a> Breakpoints<'a> {
    fn new(params: &'a SegmentParams, step_rad: f64) -> Self {
        let ratio = if step_rad > 0.0 {
            (1..=params.max_dropouts + 1)
                .map(|m| breakpoint_ratio(m as f64 * step_rad, params.lambda_rad))
                .collect()
        } else {
            Vec::new()
        };
        Breakpoints {
            params,
            step_rad,
            ratio,
        }
    }

    /// Whether two neighbouring returns (angular separation `dphi_rad`) lie on one surface.
    fn continuous(&self, r1: f64, r2: f64, dphi_rad: f64) -> bool {
        let p = self.params;
        if dphi_rad.is_nan() || dphi_rad < 0.0 {
            return false;
        }
        let step = self.step_rad;
        if step > 0.0 && dphi_rad > (p.max_dropouts as f64 + 1.5) * step {
            return false;
        }
        let mut cached = None;
        if step > 0.0 {
            if (dphi_rad - step).abs() <= 1e-6 * step {
                // Neighbours one step apart, nearly every pair: no division or rounding.
                cached = self.ratio.first().copied();
            } else {
                let m = (dphi_rad / step).round();
                if m >= 1.0 && (dphi_rad - m * step).abs() <= 1e-6 * step {
                    cached = self.ratio.get(m as usize - 1).copied();
                }
            }
        }
        let ratio = match cached {
            Some(r) => r,
            None => breakpoint_ratio(dphi_rad, p.lambda_rad),
        };
        let Some(ratio) = ratio else {
            return false;
        };
        (r2 - r1).abs() <= r1.min(r2) * ratio + 3.0 * p.sigma_range_mm
    }
}

/// Whether two neighbouring returns (angular separation `dphi_rad`) lie on one surface.
#[cfg(test)]
fn continuous(r1: f64, r2: f64, dphi_rad: f64, step_rad: f64, p: &SegmentParams) -> bool {
    Breakpoints::new(p, step_rad).continuous(r1, r2, dphi_rad)
}

/// Cuts a prepared scan into segments (see the module docs), joining across the seam.
pub(crate) fn segment(scan: &PreparedScan<'_>, p: &SegmentParams) -> Vec<Segment> {
    let n = scan.len();
    if n == 0 {
        return Vec::new();
    }
    let test = Breakpoints::new(p, scan.step_rad);
    let mut segments = Vec::new();
    let mut start = 0;
    let (mut a_prev, mut r_prev) = (scan.angle_rad(0), scan.range_mm(0));
    for i in 1..n {
        let (a, r) = (scan.angle_rad(i), scan.range_mm(i));
        if !test.continuous(r_prev, r, a - a_prev) {
            segments.push(Segment {
                start,
                len: i - start,
            });
            start = i;
        }
        (a_prev, r_prev) = (a, r);
    }
    segments.push(Segment {
        start,
        len: n - start,
    });
    if segments.len() > 1 {
        let seam_gap = scan.angle_rad(0) + TAU - scan.angle_rad(n - 1);
        if test.continuous(scan.range_mm(n - 1), scan.range_mm(0), seam_gap) {
            let first = segments.remove(0);
            if let Some(last) = segments.last_mut() {
                last.len += first.len;
            }
        }
    }
    segments
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Scan;
    use crate::solver::sphere_find::prepared::prepare_scan;

    const STEP_DEG: f64 = 0.72;

    fn params() -> SegmentParams {
        SegmentParams {
            lambda_rad: 10f64.to_radians(),
            sigma_range_mm: 0.8,
            max_dropouts: 2,
        }
    }

    /// A full revolution starting at `start_deg` with ranges from `range(angle_deg)`.
    fn revolution(start_deg: f64, range: impl Fn(f64) -> f64) -> Scan {
        let n = (360.0 / STEP_DEG).round() as usize;
        let angle_deg: Vec<f64> = (0..n)
            .map(|i| (start_deg + i as f64 * STEP_DEG).rem_euclid(360.0))
            .collect();
        let range_mm = angle_deg.iter().map(|&a| range(a)).collect();
        Scan {
            angle_deg,
            range_mm,
            intensity: None,
            t_s: None,
        }
    }

    fn segment_angles(scan: &PreparedScan<'_>, s: &Segment) -> Vec<f64> {
        s.ranges(scan.len())
            .into_iter()
            .flatten()
            .map(|i| scan.angle_rad(i).to_degrees())
            .collect()
    }

    #[test]
    fn constant_range_ring_is_one_segment() {
        let scan = revolution(17.0, |_| 800.0);
        let (prep, _) = prepare_scan(&scan, 0, None, &mut Vec::new());
        let segs = segment(&prep, &params());
        assert_eq!(segs, vec![Segment { start: 0, len: 500 }]);
    }

    #[test]
    fn a_jump_splits_and_the_seam_is_joined() {
        // An object at 500 mm spanning 350..10 deg (through the seam) in front of a
        // 2000 mm background.
        let scan = revolution(200.0, |a| {
            if !(10.0..350.0).contains(&a) {
                500.0
            } else {
                2000.0
            }
        });
        let (prep, _) = prepare_scan(&scan, 0, None, &mut Vec::new());
        let segs = segment(&prep, &params());
        assert_eq!(segs.len(), 2, "{segs:?}");
        let total: usize = segs.iter().map(|s| s.len).sum();
        assert_eq!(total, prep.len());
        let near = segs
            .iter()
            .find(|s| prep.range_mm(s.start) == 500.0)
            .expect("near segment");
        let angles = segment_angles(&prep, near);
        assert!(angles.len() >= 27 && angles.len() <= 29, "{}", angles.len());
        assert!(
            angles[0] > 349.0 && angles[angles.len() - 1] < 10.0,
            "{angles:?}"
        );
    }

    #[test]
    fn dropouts_are_tolerated_but_gaps_split() {
        let mut scan = revolution(0.0, |_| 1000.0);
        // Two consecutive dropouts at 100 deg: tolerated.
        for i in [139, 140] {
            scan.range_mm[i] = 0.0;
        }
        // Five consecutive dropouts at 200 deg and a NaN: a gap.
        for i in 278..283 {
            scan.range_mm[i] = if i == 280 { f64::NAN } else { 0.0 };
        }
        let (prep, counts) = prepare_scan(&scan, 0, None, &mut Vec::new());
        assert_eq!(counts.invalid, 7);
        let segs = segment(&prep, &params());
        assert_eq!(
            segs.len(),
            1,
            "the gap splits the ring into one arc: {segs:?}"
        );
        let angles = segment_angles(&prep, &segs[0]);
        // The arc starts right after the gap and wraps through the seam.
        assert!((angles[0] - 283.0 * STEP_DEG).abs() < 1e-6, "{}", angles[0]);
        assert!((angles[angles.len() - 1] - 277.0 * STEP_DEG).abs() < 1e-6);
    }

    #[test]
    fn adaptive_threshold_grows_with_range() {
        // A 30 mm step between neighbours: a break at 300 mm, not at 5000 mm.
        let p = params();
        let step = STEP_DEG.to_radians();
        assert!(!continuous(300.0, 330.0, step, step, &p));
        assert!(continuous(5000.0, 5030.0, step, step, &p));
        // Noise-sized steps never break.
        assert!(continuous(300.0, 302.0, step, step, &p));
        // A surface seen at 60 degrees incidence is continuous (dρ ≈ ρ tan ι Δφ).
        let r = 1000.0;
        assert!(continuous(
            r,
            r + r * 60f64.to_radians().tan() * step,
            step,
            step,
            &p
        ));
    }

    #[test]
    fn empty_and_single_return_scans() {
        let empty = Scan::default();
        let (prep, _) = prepare_scan(&empty, 0, None, &mut Vec::new());
        assert!(segment(&prep, &params()).is_empty());
        let one = Scan {
            angle_deg: vec![5.0],
            range_mm: vec![10.0],
            intensity: None,
            t_s: None,
        };
        let (prep, _) = prepare_scan(&one, 0, None, &mut Vec::new());
        assert_eq!(
            segment(&prep, &params()),
            vec![Segment { start: 0, len: 1 }]
        );
    }
}

/// Robust estimate of the range noise σ_ρ from the scans themselves: the median of
/// |ρ_{i−1} − 2ρ_i + ρ_{i+1}| over triples of neighbours one step apart on smooth
/// surfaces (each change below `max_jump_mm` and 5 % of the range), over 1.652
/// (= 0.6745·√6, the median of |N(0, 6σ²)| in σ). Surface curvature and quantisation
/// inflate it slightly; the caller floors it by the noise model. `None` with too few
/// triples.
pub(crate) fn estimate_range_sigma_mm(
    scans: &[&PreparedScan<'_>],
    max_jump_mm: f64,
) -> Option<f64> {
    // Subsample big sessions: about 200k triples are plenty for a median.
    let total: usize = scans.iter().map(|s| s.len()).sum();
    let stride = (total / 200_000).max(1);
    let mut second: Vec<f64> = Vec::with_capacity(total / stride + 1);
    for scan in scans {
        let step = scan.step_rad;
        if step <= 0.0 {
            continue;
        }
        let one_step = |d: f64| (d - step).abs() <= 0.25 * step;
        let (a, r) = (|i| scan.angle_rad(i), |i| scan.range_mm(i));
        let mut i = 1;
        while i + 1 < scan.len() {
            let (r0, r1, r2) = (r(i - 1), r(i), r(i + 1));
            let (d1, d2) = (r1 - r0, r2 - r1);
            let limit = max_jump_mm.min(0.05 * r1);
            if d1.abs() <= limit
                && d2.abs() <= limit
                && one_step(a(i) - a(i - 1))
                && one_step(a(i + 1) - a(i))
            {
                second.push((d2 - d1).abs());
            }
            i += stride;
        }
    }
    if second.len() < 50 {
        return None;
    }
    let mid = second.len() / 2;
    let (_, m, _) = second.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m / 1.652)
}

#[cfg(test)]
mod noise_tests {
    use super::*;
    use crate::model::Scan;
    use crate::solver::sphere_find::prepared::prepare_scan;
    use rand::SeedableRng;
    use rand_chacha::ChaCha20Rng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn range_noise_is_estimated_from_a_noisy_wall() {
        for sigma in [0.5, 3.0] {
            let mut rng = ChaCha20Rng::seed_from_u64(3);
            let noise = Normal::new(0.0, sigma).expect("normal");
            let n = 500;
            let step = 0.72f64.to_radians();
            // A wall 1500 mm away (ρ = D / cos θ) seen over ±60°.
            let angle_rad: Vec<f64> = (0..n).map(|i| -1.0 + i as f64 * step * 0.5).collect();
            let range_mm: Vec<f64> = angle_rad
                .iter()
                .map(|a| 1500.0 / a.cos() + noise.sample(&mut rng))
                .collect();
            let scan = Scan {
                angle_deg: angle_rad.iter().map(|a| a.to_degrees()).collect(),
                range_mm,
                intensity: None,
                t_s: None,
            };
            let (prep, _) = prepare_scan(&scan, 0, None, &mut Vec::new());
            assert!((prep.step_rad - 0.5 * step).abs() < 1e-9);
            let est = estimate_range_sigma_mm(&[&prep], 50.0).expect("estimate");
            assert!(
                (est / sigma - 1.0).abs() < 0.15,
                "sigma {sigma}: estimated {est}"
            );
        }
    }
}
