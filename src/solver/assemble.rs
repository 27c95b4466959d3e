//! Stacking scans into one 3D cloud in the frame of stop 0 (paper eq. 8):
//! P(0) = P(k) + d_k v, with P(k) = (ρ cos θ, ρ sin θ, 0) and d_k = `rail_mm[k] − rail_mm[0]`.

use nalgebra::{Point2, Point3, Vector3};

use crate::model::{Scan, Stop};

/// One return mapped to the frame of stop 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AssembledPoint {
    /// Position in the frame of stop 0, mm.
    pub position_mm: Point3<f64>,
    /// Return intensity (0 when the scan has none).
    pub intensity: f64,
    /// Index of the stop the return came from.
    pub stop_index: usize,
}

/// A return (θ in degrees, ρ in mm) as a point in its own lidar plane (eq. 1).
pub fn polar_to_plane(angle_deg: f64, range_mm: f64) -> Point2<f64> {
    let (s, c) = angle_deg.to_radians().sin_cos();
    Point2::new(range_mm * c, range_mm * s)
}

/// A point of stop k's plane mapped to the frame of stop 0 (eq. 8).
pub fn to_frame0(point_mm: &Point2<f64>, travel_mm: f64, direction: &Vector3<f64>) -> Point3<f64> {
    Point3::new(point_mm.x, point_mm.y, 0.0) + direction * travel_mm
}

/// The valid returns of one scan (finite angle, positive range) in its own lidar plane, in
/// scan order: (index of the return, point, intensity or 0).
pub fn plane_returns(scan: &Scan) -> impl Iterator<Item = (usize, Point2<f64>, f64)> + '_ {
    scan.angle_deg
        .iter()
        .zip(&scan.range_mm)
        .enumerate()
        .filter(|&(i, (angle_deg, _))| scan.is_valid(i) && angle_deg.is_finite())
        .map(|(i, (&angle_deg, &range_mm))| {
            let intensity = scan
                .intensity
                .as_ref()
                .and_then(|v| v.get(i).copied())
                .unwrap_or(0.0);
            (i, polar_to_plane(angle_deg, range_mm), intensity)
        })
}

/// Every valid return of every stop, mapped to the frame of stop 0 with direction `v`.
pub fn assemble(stops: &[Stop], direction: &Vector3<f64>) -> Vec<AssembledPoint> {
    let base_mm = stops.first().map_or(0.0, |s| s.rail_mm);
    let mut out = Vec::with_capacity(stops.iter().map(Stop::valid_count).sum());
    for (stop_index, stop) in stops.iter().enumerate() {
        let travel_mm = stop.rail_mm - base_mm;
        for scan in &stop.scans {
            for (_, p, intensity) in plane_returns(scan) {
                out.push(AssembledPoint {
                    position_mm: to_frame0(&p, travel_mm, direction),
                    intensity,
                    stop_index,
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Scan;

    #[test]
    fn a_fixed_world_point_maps_to_one_place_from_every_stop() {
        // A world point W in frame 0; from stop k (origin at d_k v) it is seen in-plane only
        // when W − d_k v has z = 0, so build each stop's return from that condition.
        let v = Vector3::new(0.1, -0.05, 1.0).normalize();
        let stops: Vec<Stop> = [0.0_f64, 7.5, 20.0]
            .iter()
            .map(|&d| {
                let w = Point3::new(120.0, 340.0, d * v.z);
                let local = w - v * d;
                assert!(local.z.abs() < 1e-12);
                let range = (local.x * local.x + local.y * local.y).sqrt();
                let angle = local.y.atan2(local.x).to_degrees();
                Stop {
                    rail_mm: 100.0 + d,
                    scans: vec![Scan {
                        angle_deg: vec![angle, 10.0],
                        range_mm: vec![range, 0.0],
                        intensity: None,
                        t_s: None,
                    }],
                }
            })
            .collect();
        let cloud = assemble(&stops, &v);
        assert_eq!(cloud.len(), 3, "the invalid returns are skipped");
        for (k, p) in cloud.iter().enumerate() {
            let d = stops[k].rail_mm - 100.0;
            let expected = Point3::new(120.0, 340.0, d * v.z);
            assert!((p.position_mm - expected).norm() < 1e-9, "{k}: {p:?}");
            assert_eq!(p.stop_index, k);
        }
    }
}
