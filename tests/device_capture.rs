//! End-to-end capture on the simulated rig (fast clock): sequencer, handles, files, solve.

use std::path::Path;
use std::time::{Duration, Instant};

use railcal::device::clock::Clock;
use railcal::device::rail_driver::RailHandle;
use railcal::device::sequencer::{
    CaptureConfig, CapturePlan, Outcome, SequencerCommand, SequencerEvent, SequencerHandle,
};
use railcal::device::sim_rig::{SimRig, SimRigConfig, SimRigControl};
use railcal::device::source::{LidarHandle, no_waker};
use railcal::files;
use railcal::model::RailToward;

const SPEED: f64 = 50.0;

fn rig(clock: Clock, seed: u64) -> (LidarHandle, RailHandle, SimRigControl, SimRigConfig) {
    let cfg = SimRigConfig {
        seed,
        ..SimRigConfig::default()
    }
    .with_clock(clock);
    let rig = SimRig::new(&cfg).expect("valid rig");
    let lidar = LidarHandle::spawn(rig.lidar, no_waker()).expect("lidar thread");
    let rail = RailHandle::spawn(rig.rail, no_waker()).expect("rail thread");
    (lidar, rail, rig.control, cfg)
}

fn capture_cfg(plan: CapturePlan, out: &Path, clock: Clock) -> CaptureConfig {
    CaptureConfig {
        plan,
        out: out.to_path_buf(),
        sphere_radius_mm: Some(114.0),
        rail_toward: RailToward::PlusZ,
        notes: Some("device_capture test".into()),
        clock,
    }
}

/// Collects events until Finished (or panics after `timeout`).
fn run_to_end(
    h: &SequencerHandle,
    timeout: Duration,
    mut on_event: impl FnMut(&SequencerEvent),
) -> (Outcome, usize, Vec<SequencerEvent>) {
    let t0 = Instant::now();
    let mut seen = Vec::new();
    loop {
        assert!(
            t0.elapsed() < timeout,
            "capture did not finish in {timeout:?}"
        );
        match h.recv_timeout(Duration::from_millis(50)) {
            Ok(SequencerEvent::Finished {
                outcome,
                stops_in_file,
            }) => return (outcome, stops_in_file, seen),
            Ok(SequencerEvent::Revolution(_)) => {}
            Ok(ev) => {
                on_event(&ev);
                seen.push(ev);
            }
            Err(_) => {}
        }
    }
}

fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    let nb = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    (dot / (na * nb)).clamp(-1.0, 1.0).acos().to_degrees()
}

fn solve(path: &Path) -> railcal::model::Calibration {
    let mut out = Vec::new();
    let mut err = Vec::new();
    let code = railcal::cli::run(
        [
            "railcal",
            "solve",
            path.to_str().expect("utf-8 path"),
            "--json",
        ],
        &mut railcal::cli::Output {
            out: &mut out,
            err: &mut err,
        },
    );
    assert_eq!(code, 0, "solve failed: {}", String::from_utf8_lossy(&err));
    files::parse_calibration(&out, "solve output").expect("calibration JSON")
}

#[test]
fn sim_capture_end_to_end_recovers_true_direction() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.json");
    let clock = Clock::scaled(SPEED);
    let (lidar, rail, _control, rig_cfg) = rig(clock, 7);
    let mut plan = CapturePlan::from_range(0.0, 170.0, 10.0).unwrap();
    plan.revolutions_per_stop = 2;
    // No fixed settle wait: the settle guard alone must keep the sway out of the data.
    plan.settle_s = 0.0;
    let n = plan.stops_mm.len();
    let h =
        SequencerHandle::spawn(lidar, rail, capture_cfg(plan, &out, clock), no_waker()).unwrap();
    let t0 = Instant::now();
    let (outcome, stops, events) = run_to_end(&h, Duration::from_secs(20), |_| {});
    assert_eq!(outcome, Outcome::Completed, "{events:?}");
    assert_eq!(stops, n);
    eprintln!("capture of {n} stops took {:?}", t0.elapsed());
    let unsteady: usize = events
        .iter()
        .filter_map(|e| match e {
            SequencerEvent::StopCaptured {
                unsteady_revolutions,
                ..
            } => Some(*unsteady_revolutions),
            _ => None,
        })
        .sum();
    // The rig sways after every move: the guard must have rejected some revolutions.
    assert!(unsteady > 0, "settle guard never held a revolution back");
    let progress: Vec<_> = events
        .iter()
        .filter_map(|e| match e {
            SequencerEvent::Progress(p) => Some(*p),
            _ => None,
        })
        .collect();
    assert!(progress.iter().any(|p| p.eta_s.is_some_and(|e| e > 0.0)));
    assert_eq!(progress.last().map(|p| p.done), Some(n));

    let loaded = files::read_session(&out).unwrap();
    assert_eq!(loaded.session.stops.len(), n);
    for (st, want) in loaded.session.stops.iter().zip(0..) {
        assert!((st.rail_mm - f64::from(want) * 10.0).abs() < 1e-6);
        assert_eq!(st.scans.len(), 2);
    }
    let cal = solve(&out);
    let truth = rig_cfg.true_direction().unwrap();
    let err = angle_deg(cal.direction, truth);
    let sigma = cal.direction_uncertainty_deg;
    assert!(sigma > 0.0 && sigma < 1.0, "sigma {sigma}");
    assert!(err < 3.0 * sigma, "error {err}° < 3σ = {}°?", 3.0 * sigma);
}

#[test]
fn pause_resume_and_cancel() {
    use railcal::device::sequencer::Phase;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("p.json");
    let clock = Clock::scaled(SPEED);
    let (lidar, rail, _c, _) = rig(clock, 3);
    let plan = CapturePlan::from_range(0.0, 100.0, 10.0).unwrap();
    let h =
        SequencerHandle::spawn(lidar, rail, capture_cfg(plan, &out, clock), no_waker()).unwrap();
    let t0 = Instant::now();
    let mut captured = 0usize;
    let mut paused_since: Option<Instant> = None;
    let mut was_paused = false;
    // Pause after the first stop; while paused nothing is captured; resume after 300 ms
    // (6 clock seconds: a whole stop's worth); cancel after the fourth stop.
    let (outcome, stops) = loop {
        assert!(t0.elapsed() < Duration::from_secs(20), "no end");
        if let Some(t) = paused_since
            && t.elapsed() > Duration::from_millis(300)
        {
            let on_disk = files::read_session(&out).unwrap().session.stops.len();
            assert_eq!(on_disk, 1, "stops captured while paused");
            paused_since = None;
            assert!(h.send(SequencerCommand::Resume));
        }
        match h.recv_timeout(Duration::from_millis(10)) {
            Ok(SequencerEvent::StopCaptured { .. }) => {
                captured += 1;
                assert!(paused_since.is_none(), "a stop was captured while paused");
                if captured == 1 {
                    assert!(h.send(SequencerCommand::Pause));
                }
                if captured == 4 {
                    assert!(h.send(SequencerCommand::Cancel));
                }
            }
            Ok(SequencerEvent::Progress(p)) if p.phase == Phase::Paused => {
                was_paused = true;
                paused_since = Some(Instant::now());
            }
            Ok(SequencerEvent::Finished {
                outcome,
                stops_in_file,
            }) => break (outcome, stops_in_file),
            _ => {}
        }
    };
    assert!(was_paused, "never paused");
    assert_eq!(outcome, Outcome::Cancelled);
    assert_eq!(stops, 4);
    assert_eq!(files::read_session(&out).unwrap().session.stops.len(), 4);
}
