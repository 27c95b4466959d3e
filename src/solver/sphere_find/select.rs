//! Re-selection of every return close to a sphere hypothesis, with residual and
//! silhouette gates.
//!
//! For stop k the sphere centre in the lidar frame is c_k = c − d_k v, at height h_k above
//! the scan plane. A return p (in the plane, beam direction u) has the sphere residual
//! e = ‖p − c_k‖ − r_B. The beam's closest approach to c_k is b = √(‖c_k‖² − (c_k·u)²); it
//! hits the ball when b < r_B, at incidence cos ι = √(r_B² − b²)/r_B. The noise model gives
//! the residual's σ at that incidence (σ_g = σ_ρ(ι)·cos ι, smallest at the silhouette,
//! where a range error hardly moves a point off the surface, so mixed pixels there stand out
//! in range). σ is scaled by a robust (MAD) estimate from the data, never below the
//! model. A return is selected when it is on the visible side (before the beam's closest
//! approach) and |e − median e| ≤ κ σ.

use std::ops::{ControlFlow, Range};

use nalgebra::Point2;

use crate::solver::noise::RangeNoise;

use super::candidates::Hypothesis;
use super::prepared::PreparedScan;

/// Settings of the re-selection.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SelectParams {
    /// Known sphere radius, mm.
    pub radius_mm: f64,
    /// The lidar's noise model.
    pub noise: RangeNoise,
    /// κ: the residual gate in σ.
    pub gate_sigmas: f64,
    /// Beams with cos ι below this (or just missing the ball) are at the silhouette.
    pub silhouette_cos: f64,
    /// λ of the breakpoint detector, radians: a mixed pixel is separated by a range jump
    /// from the background beside it.
    pub lambda_rad: f64,
}

/// What the re-selection decided for one stop.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct StopSelection {
    /// Selected returns: (prepared-scan position in the stop, position in the scan).
    pub chosen: Vec<(usize, usize)>,
    /// Near the slice, residual too large.
    pub residual_gate: usize,
    /// At the ball's edge and not on its surface (mixed pixels, grazing returns).
    pub silhouette: usize,
    /// Everything else the stop saw (inside the ROI).
    pub background: usize,
}

/// Result of a re-selection over all stops.
#[derive(Debug, Clone, Default)]
pub(crate) struct Selection {
    /// Per stop.
    pub stops: Vec<StopSelection>,
    /// Robust scale of the residuals against the noise model (≥ 1).
    pub scale: f64,
}

/// A return examined near the ball (positions as `u32`, as the prepared scans keep them:
/// the re-selection holds one for each return in every stop's window).
struct Eval {
    stop: u32,
    scan: u32,
    pos: u32,
    /// Residual over its model σ.
    z: f64,
    residual_mm: f64,
    visible: bool,
    edge: bool,
    /// In front of the neighbouring return farther from the ball's centre direction by
    /// more than a breakpoint: between the ball and the background.
    before_background: bool,
}

fn wrap_pi(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m)
}

/// Re-selects the sphere's returns in every stop given a hypothesis.
pub(crate) fn reselect(
    scans: &[Vec<PreparedScan<'_>>],
    travel_mm: &[f64],
    h: &Hypothesis,
    p: &SelectParams,
) -> Selection {
    let r = p.radius_mm;
    let sigma0 = p.noise.range_sigma_mm(1.0).max(1e-6);
    let floor_sigma = 0.3 * sigma0;
    let near_mm = 0.1 * r + 10.0 * sigma0;
    let mut evals: Vec<Eval> = Vec::new();
    for (k, stop_scans) in scans.iter().enumerate() {
        let Some(&d) = travel_mm.get(k) else { continue };
        let c = h.center_at(d);
        let dist_xy = c.x.hypot(c.y);
        let margin = near_mm;
        if c.z.abs() >= r + margin {
            continue;
        }
        let phi_c = c.y.atan2(c.x);
        let full_window = dist_xy <= r + margin;
        let half = if full_window {
            std::f64::consts::PI
        } else {
            ((r + margin) / dist_xy).asin()
        };
        let c_norm2 = c.coords.norm_squared();
        for (s, scan) in stop_scans.iter().enumerate() {
            let n = scan.len();
            // Beyond the edge by up to 1.5 angular steps counts as the silhouette.
            let step = scan.step_rad.max(1e-4);
            let window = if full_window {
                [0..n, 0..0]
            } else {
                scan.angle_window(phi_c, half + 2.0 * step)
            };
            for range in window {
                scan.for_each_trig(range, |pos, cos_t, sin_t| {
                    let rho = scan.range_mm(pos);
                    let t = c.x * cos_t + c.y * sin_t;
                    let b2 = (c_norm2 - t * t).max(0.0);
                    let hits = t > 0.0 && b2 < r * r;
                    let cos_i = if hits {
                        ((r * r - b2).sqrt() / r).min(1.0)
                    } else {
                        0.0
                    };
                    let px = rho * cos_t - c.x;
                    let py = rho * sin_t - c.y;
                    let e = (px * px + py * py + c.z * c.z).sqrt() - r;
                    let g = p.noise.geometric_sigma_mm(cos_i);
                    let sigma = (g * g + floor_sigma * floor_sigma).sqrt();
                    let beyond_mm = b2.sqrt() - r;
                    let edge = t > 0.0
                        && (cos_i < p.silhouette_cos)
                        && beyond_mm <= 1.5 * step * t + 3.0 * sigma0;
                    let before_background = edge && n >= 2 && {
                        let prev = (pos + n - 1) % n;
                        let next = (pos + 1) % n;
                        let angle = |i| scan.angle_rad(i);
                        let off_prev = wrap_pi(angle(prev) - phi_c).abs();
                        let off_next = wrap_pi(angle(next) - phi_c).abs();
                        let out = if off_prev > off_next { prev } else { next };
                        let dphi = wrap_pi(angle(out) - angle(pos)).abs();
                        let jump = if dphi < p.lambda_rad {
                            rho * dphi.sin() / (p.lambda_rad - dphi).sin() + 3.0 * sigma0
                        } else {
                            f64::INFINITY
                        };
                        scan.range_mm(out) > rho + jump
                    };
                    // Lossless: positions fit u32 (the prepared scan keeps them so), and
                    // 2³² stops or scans in a stop would not fit in memory (≥ 96 B each).
                    evals.push(Eval {
                        stop: k as u32,
                        scan: s as u32,
                        pos: pos as u32,
                        z: e / sigma,
                        residual_mm: e,
                        visible: t > 0.0 && rho <= t + 3.0 * sigma0,
                        edge,
                        before_background,
                    });
                });
            }
        }
    }
    // Robust scale and centre of the normalised residuals near the surface, floored by the
    // noise model (scale ≥ 1); two rounds so a noisier lidar widens its own window.
    let (mut scale, mut offset) = (1.0, 0.0);
    for _ in 0..2 {
        let window = 10.0 * scale;
        let mut zs: Vec<f64> = evals
            .iter()
            .filter(|e| e.visible && (e.z - offset).abs() <= window)
            .map(|e| e.z)
            .collect();
        if zs.len() < 10 {
            break;
        }
        let med = median(&mut zs).unwrap_or(0.0);
        let mut dev: Vec<f64> = zs.iter().map(|z| (z - med).abs()).collect();
        let mad = median(&mut dev).unwrap_or(0.0);
        scale = (1.4826 * mad).max(1.0);
        offset = med.clamp(-2.0, 2.0);
    }
    let gate = p.gate_sigmas * scale;
    let mut stops: Vec<StopSelection> = vec![StopSelection::default(); scans.len()];
    for e in &evals {
        let sel = &mut stops[e.stop as usize];
        if e.visible && (e.z - offset).abs() <= gate {
            sel.chosen.push((e.scan as usize, e.pos as usize));
        } else if e.edge
            && (e.residual_mm.abs() <= near_mm || (e.residual_mm > 0.0 && e.before_background))
        {
            sel.silhouette += 1;
        } else if e.residual_mm.abs() <= near_mm {
            sel.residual_gate += 1;
        }
    }
    for (k, sel) in stops.iter_mut().enumerate() {
        let total: usize = scans
            .get(k)
            .map_or(0, |v| v.iter().map(PreparedScan::len).sum());
        sel.background = total - sel.chosen.len() - sel.residual_gate - sel.silhouette;
        sel.chosen.sort_unstable();
    }
    Selection { stops, scale }
}

/// The selected points of one stop in its lidar plane.
pub(crate) fn chosen_points(
    scans: &[PreparedScan<'_>],
    chosen: &[(usize, usize)],
) -> Vec<Point2<f64>> {
    chosen.iter().map(|&(s, pos)| scans[s].point(pos)).collect()
}

/// Free-space check of a hypothesis at one stop (travel `travel_mm`): beams that would
/// meet the hypothetical ball well inside its silhouette (cos ι ≥ ½) must return at its
/// surface (within `margin_mm`) or in front of it (an occluder); a return from behind it
/// means there is no ball there. The stop contradicts the hypothesis when most such beams
/// see through (at least 3), or when the lidar is inside the ball. This is what tells a
/// pole of another radius, which matches the known-radius slice profile at a few stops,
/// from the sphere, which matches at all of them. Only the beams in the ball core's
/// angular window are looked at (found by [`PreparedScan::angle_window`]), with the scan's
/// cached trigonometry, and only until the beams left could not change the verdict.
/// `windows` is a buffer reused between stops.
fn sees_through(
    stop_scans: &[PreparedScan<'_>],
    h: &Hypothesis,
    travel_mm: f64,
    radius_mm: f64,
    margin_mm: f64,
    windows: &mut Vec<(usize, Range<usize>)>,
) -> bool {
    let r = radius_mm;
    let core2 = 0.75 * r * r; // b ≤ r·sin 60°, i.e. cos ι ≥ ½
    let c = h.center_at(travel_mm);
    let c_norm2 = c.coords.norm_squared();
    if c_norm2 <= r * r {
        return true;
    }
    let in_plane2 = core2 - c.z * c.z;
    if in_plane2 <= 0.0 {
        return false;
    }
    let dist_xy = c.x.hypot(c.y);
    let phi_c = c.y.atan2(c.x);
    let half = (in_plane2.sqrt() / dist_xy).min(1.0).asin();
    windows.clear();
    for (s, scan) in stop_scans.iter().enumerate() {
        windows.extend(scan.angle_window(phi_c, half).map(|w| (s, w)));
    }
    // The verdict is decided once the beams left cannot change it: `through` of the
    // beams looked at returned from behind the ball, `held` at or before its surface, and
    // at most `left` more can do either.
    let mut left: usize = windows.iter().map(|(_, w)| w.len()).sum();
    let (mut through, mut held) = (0usize, 0usize);
    for (s, w) in windows.iter() {
        let scan = &stop_scans[*s];
        let verdict = scan.try_for_each_trig(w.clone(), |pos, cos_t, sin_t| {
            left -= 1;
            let t = c.x * cos_t + c.y * sin_t;
            let b2 = c_norm2 - t * t;
            if t <= 0.0 || b2 > core2 {
                return ControlFlow::Continue(());
            }
            let predicted = t - (r * r - b2).sqrt();
            if scan.range_mm(pos) > predicted + margin_mm {
                through += 1;
            } else {
                held += 1;
            }
            if through + left <= held {
                ControlFlow::Break(false)
            } else if through >= 3 && through > held + left {
                ControlFlow::Break(true)
            } else {
                ControlFlow::Continue(())
            }
        });
        if let ControlFlow::Break(seen_through) = verdict {
            return seen_through;
        }
    }
    through >= 3 && through > held
}

/// Stops that contradict a hypothesis by the free-space check ([`sees_through`]).
pub(crate) fn contradicted_stops(
    scans: &[Vec<PreparedScan<'_>>],
    travel_mm: &[f64],
    h: &Hypothesis,
    radius_mm: f64,
    margin_mm: f64,
) -> usize {
    contradicted_stops_up_to(
        scans,
        travel_mm,
        h,
        radius_mm,
        margin_mm,
        usize::MAX,
        |_| false,
    )
}

/// Stride of the first pass of [`contradicted_stops_up_to`].
const COARSE_STRIDE: usize = 8;

/// [`contradicted_stops`], counted only up to `limit`: the result is exact when below
/// `limit`, and `limit` otherwise, whatever the order the stops are visited in. They are
/// visited in the order likeliest to reach `limit` soon, so that a hypothesis that
/// cannot win is dropped after a few: first the stops where it was not `seen` (no
/// candidate circle there agrees with it: where a ball that is not there is seen
/// through), then those where it was (where its ball is seen, and seldom contradicted);
/// each group coarse to fine (every 8th stop, then the rest), as contradictions cluster
/// along the rail.
pub(crate) fn contradicted_stops_up_to(
    scans: &[Vec<PreparedScan<'_>>],
    travel_mm: &[f64],
    h: &Hypothesis,
    radius_mm: f64,
    margin_mm: f64,
    limit: usize,
    seen: impl Fn(usize) -> bool,
) -> usize {
    let n = scans.len().min(travel_mm.len());
    let coarse_to_fine = |group: bool| {
        let seen = &seen;
        let coarse = (0..n).step_by(COARSE_STRIDE);
        let fine = (0..n).filter(|k| k % COARSE_STRIDE != 0);
        coarse.chain(fine).filter(move |&k| seen(k) == group)
    };
    let mut count = 0;
    let mut windows = Vec::new();
    for k in coarse_to_fine(false).chain(coarse_to_fine(true)) {
        if count >= limit {
            break;
        }
        if sees_through(
            &scans[k],
            h,
            travel_mm[k],
            radius_mm,
            margin_mm,
            &mut windows,
        ) {
            count += 1;
        }
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Scan;
    use crate::solver::sphere_find::prepared::prepare_scan;
    use nalgebra::{Point3, Vector3};

    const R: f64 = 100.0;
    const STEP_DEG: f64 = 0.5;

    fn params() -> SelectParams {
        SelectParams {
            radius_mm: R,
            noise: RangeNoise::default(),
            gate_sigmas: 4.0,
            silhouette_cos: 0.3,
            lambda_rad: 10f64.to_radians(),
        }
    }

    /// A ball of radius R centred at (0, 600, h) in front of a wall at y = 1500, one exact
    /// revolution; the true ball returns' positions are returned too.
    fn scene(h: f64) -> (Scan, Vec<usize>) {
        let n = (360.0 / STEP_DEG) as usize;
        let c = Vector3::new(0.0, 600.0, h);
        let (mut angle_deg, mut range_mm, mut ball) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n {
            let a_deg = i as f64 * STEP_DEG;
            let (s, co) = a_deg.to_radians().sin_cos();
            let t = c.x * co + c.y * s;
            let b2 = c.norm_squared() - t * t;
            let wall = if s > 0.05 { 1500.0 / s } else { 0.0 };
            let r = if t > 0.0 && b2 < R * R {
                ball.push(angle_deg.len());
                t - (R * R - b2).sqrt()
            } else {
                wall
            };
            if r > 0.0 {
                angle_deg.push(a_deg);
                range_mm.push(r);
            }
        }
        let scan = Scan {
            angle_deg,
            range_mm,
            intensity: None,
            t_s: None,
        };
        (scan, ball)
    }

    /// The scan prepared: its returns are in angle order already, so positions are the
    /// scan's indices.
    fn prepared(scan: &Scan) -> PreparedScan<'_> {
        let (prep, counts) = prepare_scan(scan, 0, None, &mut Vec::new());
        assert_eq!((prep.len(), counts.invalid), (scan.range_mm.len(), 0));
        assert!((prep.step_rad - STEP_DEG.to_radians()).abs() < 1e-12);
        prep
    }

    fn truth(h: f64) -> Hypothesis {
        Hypothesis {
            center: Point3::new(0.0, 600.0, h),
            direction: Vector3::z(),
        }
    }

    #[test]
    fn exact_ball_is_selected_and_the_rest_is_background() {
        let (scan, ball) = scene(30.0);
        let scan = prepared(&scan);
        let total = scan.len();
        let sel = reselect(&[vec![scan]], &[0.0], &truth(30.0), &params());
        let s = &sel.stops[0];
        let chosen: Vec<usize> = s.chosen.iter().map(|c| c.1).collect();
        assert_eq!(chosen, ball);
        assert_eq!((s.residual_gate, s.silhouette), (0, 0));
        assert_eq!(s.background + chosen.len(), total);
        assert!(
            (sel.scale - 1.0).abs() < 1e-12,
            "noise-free data: the model floor holds"
        );
    }

    #[test]
    fn mixed_pixel_at_the_edge_and_an_outlier_are_rejected_by_reason() {
        let (mut scan, ball) = scene(0.0);
        // Mixed pixel: the last ball return blended half-way with the wall behind it.
        let edge = *ball.last().expect("ball");
        let wall_next = scan.range_mm[edge + 1];
        scan.range_mm[edge] = 0.5 * (scan.range_mm[edge] + wall_next);
        // Outlier: a return in the middle of the ball 12 mm behind the surface.
        let mid = ball[ball.len() / 2];
        scan.range_mm[mid] += 12.0;
        let scan = prepared(&scan);
        let total = scan.len();
        let sel = reselect(&[vec![scan]], &[0.0], &truth(0.0), &params());
        let s = &sel.stops[0];
        let chosen: Vec<usize> = s.chosen.iter().map(|c| c.1).collect();
        assert!(!chosen.contains(&edge) && !chosen.contains(&mid));
        assert_eq!(chosen.len(), ball.len() - 2);
        assert_eq!(s.silhouette, 1, "{s:?}");
        assert_eq!(s.residual_gate, 1, "{s:?}");
        assert_eq!(
            s.background + s.silhouette + s.residual_gate + chosen.len(),
            total
        );
    }

    #[test]
    fn free_space_contradicts_a_ball_where_the_scan_sees_through() {
        let (scan, _) = scene(0.0);
        let scans = vec![vec![prepared(&scan)]];
        let margin = 10.0;
        assert_eq!(
            contradicted_stops(&scans, &[0.0], &truth(0.0), R, margin),
            0
        );
        // A ball 200 mm to the side: the wall is seen right through it.
        let beside = Hypothesis {
            center: Point3::new(250.0, 600.0, 0.0),
            direction: Vector3::z(),
        };
        assert_eq!(contradicted_stops(&scans, &[0.0], &beside, R, margin), 1);
        // A ball in front of the real one: its returns are behind it, also a contradiction.
        let front = Hypothesis {
            center: Point3::new(0.0, 450.0, 0.0),
            direction: Vector3::z(),
        };
        assert_eq!(contradicted_stops(&scans, &[0.0], &front, R, margin), 1);
        // A ball behind the real one is merely occluded.
        let behind = Hypothesis {
            center: Point3::new(0.0, 900.0, 0.0),
            direction: Vector3::z(),
        };
        assert_eq!(contradicted_stops(&scans, &[0.0], &behind, R, margin), 0);
        // The lidar inside the ball.
        let around = Hypothesis {
            center: Point3::new(10.0, 0.0, 0.0),
            direction: Vector3::z(),
        };
        assert_eq!(contradicted_stops(&scans, &[0.0], &around, R, margin), 1);
    }

    /// The free-space verdict counted over every core beam, as the module defines it.
    fn sees_through_naive(scan: &PreparedScan<'_>, h: &Hypothesis, margin: f64) -> bool {
        let c = h.center;
        if c.coords.norm_squared() <= R * R {
            return true;
        }
        let (mut through, mut total) = (0, 0);
        for pos in 0..scan.len() {
            let (cos_t, sin_t) = scan.cos_sin(pos);
            let t = c.x * cos_t + c.y * sin_t;
            let b2 = c.coords.norm_squared() - t * t;
            if t > 0.0 && b2 <= 0.75 * R * R {
                total += 1;
                if scan.range_mm(pos) > t - (R * R - b2).sqrt() + margin {
                    through += 1;
                }
            }
        }
        through >= 3 && 2 * through > total
    }

    #[test]
    fn free_space_verdicts_decided_early_are_those_of_every_beam() {
        let (mut scan, ball) = scene(20.0);
        // Make the ball's middle see through, so that some verdicts are close.
        for &i in &ball[ball.len() / 3..ball.len() / 2] {
            scan.range_mm[i] += 200.0;
        }
        let prep = prepared(&scan);
        let scans = vec![vec![prep.clone()]];
        let (mut contradicted, mut held) = (0, 0);
        for dx in -12..=12 {
            for dy in -12..=12 {
                for z in [-90.0, 0.0, 40.0] {
                    let h = Hypothesis {
                        center: Point3::new(f64::from(dx) * 15.0, 600.0 + f64::from(dy) * 15.0, z),
                        direction: Vector3::z(),
                    };
                    let naive = sees_through_naive(&prep, &h, 10.0);
                    let fast = contradicted_stops(&scans, &[0.0], &h, R, 10.0) == 1;
                    assert_eq!(fast, naive, "{h:?}");
                    if naive { contradicted += 1 } else { held += 1 }
                }
            }
        }
        assert!(
            contradicted > 100 && held > 100,
            "vacuous: {contradicted} / {held}"
        );
    }
}
