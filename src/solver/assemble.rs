//! Stacking scans into one 3D cloud in the frame of stop 0 (paper eq. 8):
//! P(0) = P(i) + d_i v, with P(i) = (ρ cos θ, ρ sin θ, 0) the return in its own lidar plane
//! and d_i its travel along the rail.
//!
//! Where a return sits on the rail ([`Placement`]): in a stop-and-go session every return
//! of stop k is at d_k = `rail_mm[k] − rail_mm[0]` (eq. 2); in a continuous sweep return i,
//! stamped t_i, is at d_i = x(t_i + τ) − `rail_mm[0]`, x the rail track interpolated
//! linearly and τ the calibration's time offset (docs/formats.md "Continuous motion").
//! Both go through [`placed_returns`], which `assemble`, `measure` and the report use.

use std::convert::Infallible;

use nalgebra::{Point2, Point3, Vector3};

use crate::model::{Motion, RailTrack, Scan, Session, Stop, TimeOffset};

/// Where the returns of a session sit on the rail.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Placement<'a> {
    /// Stop-and-go: every return of stop k at d_k = `rail_mm[k] − rail_mm[0]` (eq. 2).
    Stops,
    /// A continuous sweep: return i stamped t_i at x(t_i + τ) − `rail_mm[0]`.
    Track {
        /// The rail's reported track.
        track: &'a RailTrack,
        /// τ, seconds: the rail's reports are stamped τ later than the returns.
        offset_s: f64,
    },
}

impl<'a> Placement<'a> {
    /// The placement of `session`: its track with the offset `offset_s` for a continuous
    /// session, the stops' positions otherwise.
    ///
    /// # Errors
    /// A continuous session without a track ([`PlacementError::NoTrack`]).
    pub fn for_session(
        session: &'a Session,
        offset_s: f64,
    ) -> Result<Placement<'a>, PlacementError> {
        match session.motion {
            Motion::StopAndGo => Ok(Placement::Stops),
            Motion::Continuous => session
                .rail_track
                .as_ref()
                .map(|track| Placement::Track { track, offset_s })
                .ok_or(PlacementError::NoTrack),
        }
    }

    /// [`Placement::for_session`] with a calibration's time offset (0 when it has none, as
    /// a stop-and-go calibration).
    ///
    /// # Errors
    /// As [`Placement::for_session`].
    pub fn with_calibration(
        session: &'a Session,
        time_offset: Option<&TimeOffset>,
    ) -> Result<Placement<'a>, PlacementError> {
        Placement::for_session(session, time_offset.map_or(0.0, |t| t.offset_s))
    }
}

/// Why the returns of a continuous session could not be placed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlacementError {
    /// The session is continuous but has no rail track.
    #[error("rail_track: missing: a continuous session needs the rail's reported positions")]
    NoTrack,
    /// The track has fewer than two reports or times that do not increase.
    #[error("rail_track: fewer than two increasing reports, so no position can be interpolated")]
    BadTrack,
    /// A scan of a continuous session has no time for a return.
    #[error(
        "stops[{stop}].scans[{scan}].t_s[{index}]: missing: a continuous session needs the time of every return"
    )]
    MissingTime {
        /// Stop index.
        stop: usize,
        /// Scan index within the stop.
        scan: usize,
        /// Return index within the scan.
        index: usize,
    },
}

/// A return's travel on a rail track and the track's speed there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackTravel {
    /// d = x(t + τ) − `rail_mm[0]`, mm.
    pub travel_mm: f64,
    /// ẋ(t + τ), the slope of the report interval, mm/s.
    pub speed_mm_s: f64,
}

/// The travel x(t + τ) − `base_mm` on `track` of a return stamped `t_s`, with τ =
/// `offset_s`; `None` when the track cannot be interpolated ([`RailTrack::sample`]).
pub fn travel_on_track(
    track: &RailTrack,
    t_s: f64,
    offset_s: f64,
    base_mm: f64,
) -> Option<TrackTravel> {
    track.sample(t_s + offset_s).map(|s| TrackTravel {
        travel_mm: s.rail_mm - base_mm,
        speed_mm_s: s.speed_mm_s,
    })
}

/// One valid return in its own lidar plane with its travel along the rail.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlacedReturn {
    /// (ρ cos θ, ρ sin θ) in the return's own lidar plane, mm.
    pub plane_mm: Point2<f64>,
    /// d_i, mm (module docs).
    pub travel_mm: f64,
    /// Return intensity (0 when the scan has none).
    pub intensity: f64,
    /// Index of the stop the return came from.
    pub stop_index: usize,
}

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

/// Every valid return of `stops` with its travel under `placement`, in stop, scan and
/// return order (module docs). `stops` are the session's, so stop 0 gives `rail_mm[0]`.
///
/// # Errors
/// Under [`Placement::Track`]: a track that cannot be interpolated, or a return without
/// its time.
pub fn placed_returns(
    stops: &[Stop],
    placement: &Placement<'_>,
) -> Result<Vec<PlacedReturn>, PlacementError> {
    let base_mm = stops.first().map_or(0.0, |s| s.rail_mm);
    match *placement {
        Placement::Stops => Ok(placed_at_stops(stops)),
        Placement::Track { track, offset_s } => {
            place(stops, |_, (k, j), scan, i| {
                let t_s = scan.t_s.as_ref().and_then(|t| t.get(i)).ok_or(
                    PlacementError::MissingTime {
                        stop: k,
                        scan: j,
                        index: i,
                    },
                )?;
                travel_on_track(track, *t_s, offset_s, base_mm)
                    .map(|x| x.travel_mm)
                    .ok_or(PlacementError::BadTrack)
            })
        }
    }
}

/// The valid returns of `stops`, each with the travel `travel(stop, (k, j), scan, i)` gives
/// return i of scan j of stop k.
fn place<E>(
    stops: &[Stop],
    mut travel: impl FnMut(&Stop, (usize, usize), &Scan, usize) -> Result<f64, E>,
) -> Result<Vec<PlacedReturn>, E> {
    let mut out = Vec::with_capacity(stops.iter().map(Stop::valid_count).sum());
    for (stop_index, stop) in stops.iter().enumerate() {
        for (j, scan) in stop.scans.iter().enumerate() {
            for (i, plane_mm, intensity) in plane_returns(scan) {
                out.push(PlacedReturn {
                    plane_mm,
                    travel_mm: travel(stop, (stop_index, j), scan, i)?,
                    intensity,
                    stop_index,
                });
            }
        }
    }
    Ok(out)
}

/// Placed returns mapped to the frame of stop 0 with direction `v` (eq. 8).
pub fn assemble_placed(returns: &[PlacedReturn], direction: &Vector3<f64>) -> Vec<AssembledPoint> {
    returns
        .iter()
        .map(|r| AssembledPoint {
            position_mm: to_frame0(&r.plane_mm, r.travel_mm, direction),
            intensity: r.intensity,
            stop_index: r.stop_index,
        })
        .collect()
}

/// Every valid return of every stop of a stop-and-go session, mapped to the frame of stop 0
/// with direction `v` ([`Placement::Stops`]).
pub fn assemble(stops: &[Stop], direction: &Vector3<f64>) -> Vec<AssembledPoint> {
    assemble_placed(&placed_at_stops(stops), direction)
}

/// The valid returns of `stops` placed by [`Placement::Stops`], which cannot fail.
pub fn placed_at_stops(stops: &[Stop]) -> Vec<PlacedReturn> {
    let base_mm = stops.first().map_or(0.0, |s| s.rail_mm);
    let Ok(out) = place(stops, |stop, _, _, _| {
        Ok::<_, Infallible>(stop.rail_mm - base_mm)
    });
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
