//! A scan as the sphere finder reads it: its valid returns (inside the region of interest)
//! in angle order, read in place from the session's arrays.
//!
//! Nothing per return is copied: a prepared scan holds the position of each valid return
//! in the scan's arrays (4 bytes a return), and reads the angle and range from the
//! session. The angle θ is the scan's `angle_deg` in radians, taken into [0, 2π). The
//! trigonometry (cos θ, sin θ) is computed once per block of [`TRIG_BLOCK`] returns, when
//! something first looks at a return of the block: the candidates' arcs, the windows the
//! hypotheses and the re-selection look into. Walls and the floor, most of a scan, are
//! only segmented, which needs neither.

use std::cell::OnceCell;
use std::f64::consts::{PI, TAU};
use std::ops::{ControlFlow, Range};

use nalgebra::Point2;

use crate::model::Scan;

use super::roi::Roi;

/// Returns per block of trigonometry computed together.
const TRIG_BLOCK: usize = 16;

/// (cos θ, sin θ) of a block's returns, computed on first use.
type TrigBlock = OnceCell<Box<[(f64, f64)]>>;

/// Most returns a scan may have: positions are kept as `u32`. A scan with more (over 4·10⁹
/// returns, 64 GB of angles and ranges) has the rest counted invalid.
const MAX_RETURNS: usize = u32::MAX as usize;

/// One scan's valid returns inside the region of interest, ordered by angle.
#[derive(Debug, Clone)]
pub(crate) struct PreparedScan<'a> {
    /// Index of the scan in its stop.
    pub scan_index: usize,
    /// Angular step between neighbouring returns (median), radians; 0 if unknown.
    pub step_rad: f64,
    /// The scan's angles, degrees (all of them; `order` says which are read).
    angle_deg: &'a [f64],
    /// The scan's ranges, mm.
    range_mm: &'a [f64],
    /// Index in the scan's arrays of each valid return, in angle order (non-decreasing
    /// θ, ties in the scan's order).
    order: Vec<u32>,
    /// (cos θ, sin θ) of the returns of each block, once computed.
    trig: Box<[TrigBlock]>,
}

/// θ in [0, 2π) for an angle in degrees (finite).
fn angle_rad_of(angle_deg: f64) -> f64 {
    let t = angle_deg.to_radians();
    if (0.0..TAU).contains(&t) {
        return t;
    }
    let t = t.rem_euclid(TAU);
    // rem_euclid may round up to TAU itself for tiny negative angles.
    if t >= TAU { 0.0 } else { t }
}

impl<'a> PreparedScan<'a> {
    /// A prepared scan over `angle_deg` and `range_mm` of the returns at `order` (indices
    /// into both, already in angle order), with its angular step.
    fn new(
        scan_index: usize,
        angle_deg: &'a [f64],
        range_mm: &'a [f64],
        order: Vec<u32>,
        step_rad: f64,
    ) -> PreparedScan<'a> {
        let blocks = order.len().div_ceil(TRIG_BLOCK);
        PreparedScan {
            scan_index,
            step_rad,
            angle_deg,
            range_mm,
            order,
            trig: (0..blocks).map(|_| OnceCell::new()).collect(),
        }
    }

    /// Number of returns.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// Index of the return at position `pos` in the scan's arrays.
    pub fn index(&self, pos: usize) -> usize {
        self.order[pos] as usize
    }

    /// Range of the return at `pos`, mm (finite, > 0).
    pub fn range_mm(&self, pos: usize) -> f64 {
        self.range_mm[self.index(pos)]
    }

    /// Beam angle of the return at `pos`, radians in [0, 2π), non-decreasing in `pos`.
    pub fn angle_rad(&self, pos: usize) -> f64 {
        angle_rad_of(self.angle_deg[self.index(pos)])
    }

    /// The (cos θ, sin θ) of block `b`, computed on first use.
    fn trig_block(&self, b: usize) -> &[(f64, f64)] {
        self.trig[b].get_or_init(|| {
            let end = self.len().min((b + 1) * TRIG_BLOCK);
            (b * TRIG_BLOCK..end)
                .map(|pos| {
                    let (s, c) = self.angle_rad(pos).sin_cos();
                    (c, s)
                })
                .collect()
        })
    }

    /// (cos θ, sin θ) of the return at `pos`.
    pub fn cos_sin(&self, pos: usize) -> (f64, f64) {
        self.trig_block(pos / TRIG_BLOCK)[pos % TRIG_BLOCK]
    }

    /// Calls `f(pos, cos θ, sin θ)` for every position of `range` in order (clamped to
    /// the scan), looking each block's trigonometry up once.
    pub fn for_each_trig(&self, range: Range<usize>, mut f: impl FnMut(usize, f64, f64)) {
        let flow: ControlFlow<()> = self.try_for_each_trig(range, |pos, c, s| {
            f(pos, c, s);
            ControlFlow::Continue(())
        });
        debug_assert!(flow.is_continue());
    }

    /// [`for_each_trig`](Self::for_each_trig) until `f` breaks, with what it broke with.
    pub fn try_for_each_trig<B>(
        &self,
        range: Range<usize>,
        mut f: impl FnMut(usize, f64, f64) -> ControlFlow<B>,
    ) -> ControlFlow<B> {
        let end = range.end.min(self.len());
        let mut pos = range.start;
        while pos < end {
            let b = pos / TRIG_BLOCK;
            let base = b * TRIG_BLOCK;
            let block = self.trig_block(b);
            let stop = end.min(base + block.len());
            for (p, &(c, s)) in (pos..stop).zip(&block[pos - base..stop - base]) {
                f(p, c, s)?;
            }
            pos = stop;
        }
        ControlFlow::Continue(())
    }

    /// The return at position `pos` in the lidar plane: (ρ cos θ, ρ sin θ).
    pub fn point(&self, pos: usize) -> Point2<f64> {
        let r = self.range_mm(pos);
        let (c, s) = self.cos_sin(pos);
        Point2::new(r * c, r * s)
    }

    /// [`point`](Self::point) with its own trigonometry, for a look at one return that
    /// should not make its block's computed (a segment's ends, to tell its width).
    pub fn point_uncached(&self, pos: usize) -> Point2<f64> {
        let r = self.range_mm(pos);
        let (s, c) = self.angle_rad(pos).sin_cos();
        Point2::new(r * c, r * s)
    }

    /// The first position whose angle is not below `angle` (`len()` when none).
    fn first_at_or_above(&self, angle: f64) -> usize {
        self.partition_point(angle, |a| a < angle)
    }

    /// The first position whose angle is above `angle`.
    fn first_above(&self, angle: f64) -> usize {
        self.partition_point(angle, |a| a <= angle)
    }

    /// The first position whose angle fails `below` (which holds for a prefix of the
    /// sorted angles), near `angle`. A revolution's returns are about one step apart, so
    /// the search starts where `angle` would be at that step and gallops from there:
    /// O(log e) probes for a guess e returns off (dropouts, a region of interest), instead
    /// of a binary search's O(log n) over the whole scan. The result is the same.
    fn partition_point(&self, angle: f64, below: impl Fn(f64) -> bool) -> usize {
        let n = self.len();
        let test = |i: usize| below(self.angle_rad(i));
        let guess = if n > 0 && self.step_rad > 0.0 {
            let g = ((angle - self.angle_rad(0)) / self.step_rad).round();
            if g.is_nan() {
                0
            } else {
                g.clamp(0.0, n as f64) as usize
            }
        } else {
            n / 2
        };
        // Bracket the answer p in [lo, hi]: test holds below lo, fails at hi (or hi = n).
        let (mut lo, mut hi);
        let mut step = 1;
        if guess < n && test(guess) {
            lo = guess + 1;
            hi = lo;
            while hi < n && test(hi) {
                lo = hi + 1;
                hi = (lo + step).min(n);
                step *= 2;
            }
        } else {
            hi = guess;
            lo = 0;
            while hi > 0 {
                let probe = hi.saturating_sub(step);
                if test(probe) {
                    lo = probe + 1;
                    break;
                }
                hi = probe;
                step *= 2;
            }
        }
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if test(mid) {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        lo
    }

    /// Position ranges of the returns whose angle lies within `half` of `centre`: one
    /// range, or two when the window wraps through the seam (the second is empty
    /// otherwise).
    pub fn angle_window(&self, centre: f64, half: f64) -> [Range<usize>; 2] {
        let n = self.len();
        if half >= PI {
            return [0..n, 0..0];
        }
        let lo = (centre - half).rem_euclid(TAU);
        let hi = lo + 2.0 * half;
        if hi < TAU {
            [self.first_at_or_above(lo)..self.first_above(hi), 0..0]
        } else {
            [self.first_at_or_above(lo)..n, 0..self.first_above(hi - TAU)]
        }
    }
}

/// Counts of returns a scan's preparation set aside.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct PrepareCounts {
    /// Returns with a zero, negative or non-finite range or a non-finite angle.
    pub invalid: usize,
    /// Valid returns outside the region of interest.
    pub outside_roi: usize,
}

/// The scan's valid returns (inside `roi` when given), ordered by angle, and the angular
/// step: the median of the positive differences between neighbours in angle order.
/// `scratch` is a buffer reused between scans.
///
/// One pass over the scan: a revolution is recorded in angle order from some start angle,
/// so its returns in angle order are the scan's rotated at its one descent, and the
/// differences between neighbours are the scan's own plus the one across the seam. Only
/// a scan out of order in other ways is sorted, and its differences taken again.
pub(crate) fn prepare_scan<'a>(
    scan: &'a Scan,
    scan_index: usize,
    roi: Option<&Roi>,
    scratch: &mut Vec<f64>,
) -> (PreparedScan<'a>, PrepareCounts) {
    let total = scan.angle_deg.len().max(scan.range_mm.len());
    let n = scan
        .angle_deg
        .len()
        .min(scan.range_mm.len())
        .min(MAX_RETURNS);
    let mut counts = PrepareCounts {
        invalid: total - n,
        outside_roi: 0,
    };
    let (angle_deg, range_mm) = (&scan.angle_deg[..n], &scan.range_mm[..n]);
    let mut order: Vec<u32> = Vec::with_capacity(n);
    scratch.clear();
    // Positions (in `order`) where the angle falls: the first, and whether more.
    let (mut descent, mut descents) = (0, 0usize);
    let (mut first, mut last) = (0.0, f64::NAN);
    for (i, (&a, &r)) in angle_deg.iter().zip(range_mm).enumerate() {
        if !(r.is_finite() && r > 0.0 && a.is_finite()) {
            counts.invalid += 1;
            continue;
        }
        if roi.is_some_and(|roi| !roi.contains(a, r)) {
            counts.outside_roi += 1;
            continue;
        }
        let t = angle_rad_of(a);
        if order.is_empty() {
            first = t;
        } else {
            let d = t - last;
            if d < 0.0 {
                if descents == 0 {
                    descent = order.len();
                }
                descents += 1;
            }
            if d > 1e-9 {
                scratch.push(d);
            }
        }
        last = t;
        // Lossless: i < n ≤ MAX_RETURNS = u32::MAX.
        order.push(i as u32);
    }
    match descents {
        0 => {}
        1 if last <= first => {
            order.rotate_left(descent);
            if first - last > 1e-9 {
                scratch.push(first - last);
            }
        }
        _ => {
            let angle = |i: u32| angle_rad_of(angle_deg[i as usize]);
            order.sort_by(|&a, &b| angle(a).total_cmp(&angle(b)).then(a.cmp(&b)));
            scratch.clear();
            scratch.extend(
                order
                    .windows(2)
                    .map(|w| angle(w[1]) - angle(w[0]))
                    .filter(|d| *d > 1e-9),
            );
        }
    }
    let step_rad = if scratch.is_empty() {
        0.0
    } else {
        let mid = scratch.len() / 2;
        *scratch.select_nth_unstable_by(mid, f64::total_cmp).1
    };
    let prepared = PreparedScan::new(scan_index, angle_deg, range_mm, order, step_rad);
    (prepared, counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    const STEP_DEG: f64 = 0.72;

    /// A full revolution of 500 returns at 1000 mm starting at `start_deg`.
    fn revolution(start_deg: f64) -> Scan {
        let angle_deg: Vec<f64> = (0..500)
            .map(|i| (start_deg + i as f64 * STEP_DEG).rem_euclid(360.0))
            .collect();
        Scan {
            range_mm: vec![1000.0; angle_deg.len()],
            angle_deg,
            intensity: None,
            t_s: None,
        }
    }

    #[test]
    fn rotated_revolution_is_ordered_and_step_estimated() {
        let scan = revolution(123.4);
        let (prep, counts) = prepare_scan(&scan, 0, None, &mut Vec::new());
        assert_eq!(counts, PrepareCounts::default());
        assert_eq!(prep.len(), 500);
        assert!((1..500).all(|i| prep.angle_rad(i - 1) <= prep.angle_rad(i)));
        assert!((prep.step_rad.to_degrees() - STEP_DEG).abs() < 1e-9);
        // Original indices follow the rotation.
        assert_eq!(
            prep.index(0),
            scan.angle_deg.iter().position(|&a| a < 0.5).expect("0")
        );
    }

    #[test]
    fn shuffled_returns_are_sorted_with_ties_in_scan_order() {
        let scan = Scan {
            angle_deg: vec![30.0, 10.0, 350.0, 5.0, 720.0, 10.0],
            range_mm: vec![1.0, 2.0, 3.0, 0.0, 5.0, 6.0],
            intensity: None,
            t_s: None,
        };
        let (prep, counts) = prepare_scan(&scan, 0, None, &mut Vec::new());
        assert_eq!(counts.invalid, 1);
        // 720° is 0°; the two 10° returns keep the scan's order.
        let order: Vec<usize> = (0..prep.len()).map(|p| prep.index(p)).collect();
        assert_eq!(order, vec![4, 1, 5, 0, 2]);
        assert_eq!(prep.angle_rad(0), 0.0);
        assert_eq!(prep.range_mm(4), 3.0);
    }

    #[test]
    fn trigonometry_and_points_match_the_angles() {
        let scan = revolution(200.0);
        let (prep, _) = prepare_scan(&scan, 3, None, &mut Vec::new());
        assert_eq!(prep.scan_index, 3);
        let mut seen = 0;
        prep.for_each_trig(60..200, |pos, c, s| {
            let (sin, cos) = prep.angle_rad(pos).sin_cos();
            assert_eq!((c, s), (cos, sin), "at {pos}");
            assert_eq!(prep.cos_sin(pos), (cos, sin));
            let p = prep.point(pos);
            assert_eq!((p.x, p.y), (1000.0 * cos, 1000.0 * sin));
            assert_eq!(pos, 60 + seen);
            seen += 1;
        });
        assert_eq!(seen, 140);
        // A range past the end is clamped.
        let mut tail = 0;
        prep.for_each_trig(490..600, |_, _, _| tail += 1);
        assert_eq!(tail, 10);
    }

    #[test]
    fn angle_windows_wrap_through_the_seam() {
        let scan = Scan {
            angle_deg: (0..360).map(f64::from).collect(),
            range_mm: vec![1.0; 360],
            intensity: None,
            t_s: None,
        };
        let (prep, _) = prepare_scan(&scan, 0, None, &mut Vec::new());
        let w = prep.angle_window(0.0, 5.5f64.to_radians());
        let mut got: Vec<usize> = w.into_iter().flatten().collect();
        got.sort_unstable();
        let mut want: Vec<usize> = (0..=5).chain(355..360).collect();
        want.sort_unstable();
        assert_eq!(got, want);
        let w = prep.angle_window(90f64.to_radians(), 2.5f64.to_radians());
        assert_eq!(w, [88..93, 0..0]);
        assert_eq!(prep.angle_window(1.0, PI), [0..360, 0..0]);
    }

    #[test]
    fn the_galloping_search_agrees_with_a_binary_search() {
        // Uneven steps, a gap, repeated angles and a seam: guesses are off by a lot.
        let mut angle_deg: Vec<f64> = (0..400).map(|i| f64::from(i) * 0.7).collect();
        angle_deg.extend((0..50).map(|i| 300.0 + f64::from(i) * 0.05));
        angle_deg.extend([10.0, 10.0, 10.0, 359.999]);
        let scan = Scan {
            range_mm: vec![1.0; angle_deg.len()],
            angle_deg,
            intensity: None,
            t_s: None,
        };
        let mut one = scan.clone();
        one.angle_deg.truncate(1);
        one.range_mm.truncate(1);
        for scan in [&scan, &one, &Scan::default()] {
            let (prep, _) = prepare_scan(scan, 0, None, &mut Vec::new());
            let angles: Vec<f64> = (0..prep.len()).map(|p| prep.angle_rad(p)).collect();
            for k in -20..800 {
                let x = (f64::from(k) * 0.5).to_radians();
                assert_eq!(
                    prep.first_at_or_above(x),
                    angles.partition_point(|&a| a < x),
                    "{x}"
                );
                assert_eq!(prep.first_above(x), angles.partition_point(|&a| a <= x));
            }
        }
    }

    #[test]
    fn region_of_interest_and_odd_inputs() {
        let mut scan = revolution(0.0);
        for (a, r) in scan.angle_deg.iter().zip(scan.range_mm.iter_mut()) {
            if (40.0..50.0).contains(a) {
                *r = 300.0;
            }
        }
        let roi: Roi = "30:60:0:500".parse().expect("roi");
        let (prep, counts) = prepare_scan(&scan, 0, Some(&roi), &mut Vec::new());
        assert!((0..prep.len()).all(|p| prep.range_mm(p) == 300.0));
        assert_eq!(counts.outside_roi + prep.len(), 500);
        let empty = Scan::default();
        let (prep, _) = prepare_scan(&empty, 0, None, &mut Vec::new());
        assert_eq!((prep.len(), prep.step_rad), (0, 0.0));
        let mismatched = Scan {
            angle_deg: vec![1.0, 2.0, 3.0],
            range_mm: vec![10.0],
            intensity: None,
            t_s: None,
        };
        let (prep, counts) = prepare_scan(&mismatched, 0, None, &mut Vec::new());
        assert_eq!((prep.len(), counts.invalid), (1, 2));
    }
}
