//! The simulated rig sweeping through its handles, as a continuous capture drives it:
//! `RailCommand::SweepTo`, a rail track from `RailEvent::Position.received_s`, and
//! revolutions whose returns carry `t_s`. The format's convention must hold end to end:
//! the rail position of a return stamped t is the track interpolated at t + τ.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use railcal::device::clock::Clock;
use railcal::device::rail::RailEvent;
use railcal::device::rail_driver::{RailCommand, RailHandle, RailHandleEvent};
use railcal::device::sim_rig::{SimRig, SimRigConfig};
use railcal::device::source::{LidarEvent, LidarHandle, no_waker};
use railcal::model::{RailTrack, Scan};

/// The rail runs along v = (0.8, 0, 0.6); a plane perpendicular to it stands 1000 mm
/// ahead, so a return at angle θ with range r puts the carriage at 1000 − 0.8·r·cos θ.
const V: [f64; 3] = [0.8, 0.0, 0.6];

fn plane_rig(clock: Clock) -> SimRigConfig {
    SimRigConfig::facing_plane_across_rail(V, 1000.0).with_clock(clock)
}

/// (carriage position the plane implies, return time) of every valid return.
fn returns(scan: &Scan) -> Vec<(f64, f64)> {
    let t_s = scan.t_s.as_ref().expect("every revolution carries t_s");
    assert_eq!(t_s.len(), scan.angle_deg.len());
    (0..scan.range_mm.len())
        .filter(|&i| scan.is_valid(i))
        .map(|i| {
            let x = 1000.0 - 0.8 * scan.range_mm[i] * scan.angle_deg[i].to_radians().cos();
            (x, t_s[i])
        })
        .collect()
}

#[test]
fn a_sweep_through_the_handles_obeys_the_time_offset_convention() {
    // 10x: the 5 s sweep takes half a second of wall time.
    let clock = Clock::scaled(10.0);
    let cfg = plane_rig(clock);
    let rig = SimRig::new(&cfg).unwrap();
    let lidar = LidarHandle::spawn(rig.lidar, no_waker()).unwrap();
    let rail = RailHandle::spawn(rig.rail, no_waker()).unwrap();
    // 0 → 100 mm at 1200 mm/min = 20 mm/s.
    let v = 20.0;
    rail.send(RailCommand::SweepTo {
        target_mm: 100.0,
        feed_mm_per_min: v * 60.0,
    })
    .unwrap();
    let mut track = RailTrack::default();
    let mut revolutions = Vec::new();
    let t0 = Instant::now();
    let mut done = false;
    while !done {
        assert!(t0.elapsed() < Duration::from_secs(10), "no MoveDone");
        while let Ok(ev) = rail.try_recv() {
            match ev {
                RailHandleEvent::Rail(RailEvent::Position {
                    position_mm,
                    received_s: Some(s),
                }) => {
                    track.t_s.push(s);
                    track.rail_mm.push(position_mm);
                }
                RailHandleEvent::Rail(RailEvent::MoveDone { position_mm, .. }) => {
                    assert_eq!(position_mm, 100.0);
                    done = true;
                }
                _ => {}
            }
        }
        if let Ok(LidarEvent::Revolution(r)) = lidar.recv_timeout(Duration::from_millis(5)) {
            revolutions.push(r);
        }
    }
    assert!(track.t_s.windows(2).all(|w| w[1] > w[0]), "stamps increase");
    // Returns taken in the cruise, well inside the track.
    let (first, last) = (track.t_s[0], track.t_s[track.t_s.len() - 1]);
    let cruise: Vec<(f64, f64)> = revolutions
        .iter()
        .flat_map(|r| returns(&r.scan))
        .filter(|(_, t)| *t > first + 0.5 && *t < last - 0.5)
        .collect();
    assert!(
        cruise.len() > 1000,
        "{} returns in the cruise",
        cruise.len()
    );
    let residual = |tau: f64| -> (f64, f64) {
        let r: Vec<f64> = cruise
            .iter()
            .map(|(x, t)| x - track.sample(t + tau).unwrap().rail_mm)
            .collect();
        let mean = r.iter().sum::<f64>() / r.len() as f64;
        let worst = r.iter().fold(0.0f64, |m, e| m.max(e.abs()));
        (mean, worst)
    };
    // With the true offset every return sits where the track says, to the jitter
    // (20 mm/s × 1 ms = 0.02 mm per report, clamped at 0.4 periods).
    let (mean, worst) = residual(cfg.time_offset_s);
    assert!(mean.abs() < 0.01, "mean {mean} mm");
    assert!(worst < 0.1, "worst {worst} mm");
    // Ignoring the offset puts them v·τ = 0.4 mm off: the shear the offset explains.
    let (mean0, _) = residual(0.0);
    assert!((mean0 - v * cfg.time_offset_s).abs() < 0.02, "{mean0} mm");
}
