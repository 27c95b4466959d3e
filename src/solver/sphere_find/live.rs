//! The ball in one revolution, for the live view: the sphere-like circle candidates of a
//! single scan (no consistency across stops, which needs several rail positions).

use nalgebra::Point2;

use super::candidates::{CandidateStats, candidate_from_segment};
use super::prepared::prepare_scan;
use super::segment;
use super::{FindOptions, search_params};
use crate::model::Scan;
use crate::solver::circle::Circle;

/// A circle in one scan that could be a slice of the ball.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveCircle {
    /// The returns on it, in the lidar plane, mm.
    pub points_mm: Vec<Point2<f64>>,
    /// The fitted circle.
    pub circle: Circle,
}

/// The sphere-like circles of `scan` (radius at most about `radius_mm`, convex toward the
/// lidar, smooth), the one with the most returns first. Honours `opts.roi`.
#[must_use]
pub fn live_circles(scan: &Scan, radius_mm: f64, opts: &FindOptions) -> Vec<LiveCircle> {
    if !(radius_mm.is_finite() && radius_mm > 0.0) {
        return Vec::new();
    }
    let (prep, _) = prepare_scan(scan, 0, opts.roi.as_ref(), &mut Vec::new());
    let model_sigma = opts.noise.range_sigma_mm(1.0).max(1e-6);
    let sigma = segment::estimate_range_sigma_mm(&[&prep], 0.1 * radius_mm)
        .filter(|s| s.is_finite())
        .map_or(model_sigma, |s| s.max(model_sigma));
    let (seg_params, limits) = search_params(radius_mm, sigma, opts);
    let mut stats = CandidateStats::default();
    let mut out: Vec<LiveCircle> = segment::segment(&prep, &seg_params)
        .iter()
        .filter_map(|seg| candidate_from_segment(&prep, seg, 0, 0.0, &limits, &mut stats))
        .map(|c| LiveCircle {
            points_mm: c.points,
            circle: c.circle,
        })
        .collect();
    out.sort_by_key(|c| std::cmp::Reverse(c.points_mm.len()));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim;

    #[test]
    fn finds_the_ball_slice_in_one_paper_like_revolution() {
        let cfg = sim::scenario("paper-like").expect("scenario");
        let (session, truth) = sim::simulate(&cfg.noise_free(), 3);
        let k = session.stops.len() / 2;
        let scan = &session.stops[k].scans[0];
        let found = live_circles(scan, 114.0, &FindOptions::default());
        let best = found.first().expect("a circle");
        // The true slice: r_k² = R² − h_k², h_k = c_z − d_k v_z (eq. 1–2).
        let c = truth.sphere_center_mm.expect("centre");
        let d_k = session.stops[k].rail_mm - session.stops[0].rail_mm;
        let h = c[2] - d_k * truth.direction[2];
        let r_k = (114.0_f64.powi(2) - h * h).sqrt();
        assert!(
            (best.circle.radius_mm - r_k).abs() < 1e-3,
            "{best:?} vs {r_k}"
        );
        let hits = truth.sphere_hits[k][0].iter().filter(|h| **h).count();
        assert!(
            best.points_mm.len() + 2 >= hits,
            "{} of {hits}",
            best.points_mm.len()
        );
    }

    #[test]
    fn an_empty_scan_has_none() {
        let scan = Scan {
            angle_deg: vec![],
            range_mm: vec![],
            intensity: None,
            t_s: None,
        };
        assert!(live_circles(&scan, 114.0, &FindOptions::default()).is_empty());
    }
}
