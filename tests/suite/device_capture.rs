//! End-to-end capture on the simulated rig (fast clock): sequencer, handles, files, solve.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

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
/// The clock of the test whose accuracy depends on the settle guard seeing the sway as it
/// was: at 50x a 20 ms pause of a loaded machine's scheduler is a second of rig time, and a
/// sway can pass unseen between two revolutions (it failed at 3.5σ with other builds
/// running); at 10x the same pause is 0.2 s.
const SETTLE_SPEED: f64 = 10.0;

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
    let (code, out, err) =
        crate::common::cli::railcal(&["solve", path.to_str().expect("utf-8 path"), "--json"]);
    assert_eq!(code, 0, "solve failed: {err}");
    files::parse_calibration(out.as_bytes(), "solve output").expect("calibration JSON")
}

#[test]
fn sim_capture_end_to_end_recovers_true_direction() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.json");
    let clock = Clock::scaled(SETTLE_SPEED);
    let (lidar, rail, _control, rig_cfg) = rig(clock, 7);
    let mut plan = CapturePlan::from_range(0.0, 170.0, 10.0).unwrap();
    plan.revolutions_per_stop = 2;
    // No fixed settle wait: the settle guard alone must keep the sway out of the data. Its
    // tolerance is tightened to 1.5 mm (about twice the median |Δ| of two steady
    // revolutions, 0.76 mm at σ = 0.8): at the default 2.4 mm a decaying sway that happens
    // to agree between two revolutions was let through on a slow CI run (error 4σ).
    plan.settle_s = 0.0;
    plan.steady_tolerance_mm = 1.5;
    let n = plan.stops_mm.len();
    let before_utc = railcal::report::rfc3339_now();
    let h =
        SequencerHandle::spawn(lidar, rail, capture_cfg(plan, &out, clock), no_waker()).unwrap();
    let t0 = Instant::now();
    let (outcome, stops, events) = run_to_end(&h, Duration::from_secs(20), |_| {});
    let after_utc = railcal::report::rfc3339_now();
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
    // When it was captured (RFC 3339 of one width: text order is time order).
    let captured = loaded.session.captured_utc.clone().unwrap();
    assert!(
        before_utc <= captured && captured <= after_utc,
        "{before_utc} <= {captured} <= {after_utc}?"
    );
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
            // A capture in progress keeps its stops in the journal beside the file.
            let on_disk = files::journal_stop_count(&out);
            assert_eq!(on_disk, captured, "stops captured while paused");
            // Pause takes effect before the next move: after stop 1, or 2 when the
            // command arrived just as stop 2 began.
            assert!((1..=2).contains(&on_disk), "{on_disk}");
            paused_since = None;
            h.send(SequencerCommand::Resume).unwrap();
        }
        match h.recv_timeout(Duration::from_millis(10)) {
            Ok(SequencerEvent::StopCaptured { .. }) => {
                captured += 1;
                assert!(paused_since.is_none(), "a stop was captured while paused");
                if captured == 1 {
                    h.send(SequencerCommand::Pause).unwrap();
                }
                if captured == 4 {
                    h.send(SequencerCommand::Cancel).unwrap();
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

/// Unplugs a device after `after` stops; returns the message, the stops in the file.
fn run_and_unplug(
    out: &Path,
    plan: &CapturePlan,
    after: usize,
    lidar_side: bool,
) -> (String, usize) {
    let clock = Clock::scaled(SPEED);
    let (lidar, rail, control, _) = rig(clock, 11);
    let h = SequencerHandle::spawn(
        lidar,
        rail,
        capture_cfg(plan.clone(), out, clock),
        no_waker(),
    )
    .unwrap();
    let mut n = 0;
    let (outcome, stops, _) = run_to_end(&h, Duration::from_secs(20), |ev| {
        if let SequencerEvent::StopCaptured { stops_in_file, .. } = ev {
            n += 1;
            assert_eq!(*stops_in_file, n);
            if n == after {
                if lidar_side {
                    control.unplug_lidar();
                } else {
                    control.unplug_rail();
                }
            }
        }
    });
    let Outcome::Failed(msg) = outcome else {
        panic!("expected a failure, got {outcome:?}");
    };
    (msg, stops)
}

#[test]
fn lidar_unplug_keeps_captured_stops_and_a_rerun_completes_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("u.json");
    let plan = CapturePlan::from_range(0.0, 90.0, 10.0).unwrap();
    let (msg, stops) = run_and_unplug(&out, &plan, 3, true);
    assert!(msg.contains("lidar was disconnected"), "{msg}");
    assert!(msg.contains("simulated lidar unplugged"), "{msg}");
    // The unplug lands during stop 4 at the latest: stops 1-3 (maybe 4) are on disk.
    assert!((3..=4).contains(&stops), "{stops}");
    let on_disk = files::read_session(&out).unwrap().session;
    assert_eq!(on_disk.stops.len(), stops);
    let first_run: Vec<f64> = on_disk.stops.iter().map(|s| s.rail_mm).collect();

    // Plug back in (a new rig) and run the same capture: it continues the file.
    let clock = Clock::scaled(SPEED);
    let (lidar, rail, _c, _) = rig(clock, 12);
    let h = SequencerHandle::spawn(
        lidar,
        rail,
        capture_cfg(plan.clone(), &out, clock),
        no_waker(),
    )
    .unwrap();
    let (outcome, total, events) = run_to_end(&h, Duration::from_secs(20), |_| {});
    assert_eq!(outcome, Outcome::Completed);
    assert_eq!(total, plan.stops_mm.len());
    assert!(events.contains(&SequencerEvent::Started {
        total: plan.stops_mm.len(),
        already_captured: stops,
    }));
    let captured_now = events
        .iter()
        .filter(|e| matches!(e, SequencerEvent::StopCaptured { .. }))
        .count();
    assert_eq!(captured_now, plan.stops_mm.len() - stops);
    let session = files::read_session(&out).unwrap().session;
    let rails: Vec<f64> = session.stops.iter().map(|s| s.rail_mm).collect();
    // The first run's stops are kept as they were, the rest appended, none twice; the
    // capture time stays the first run's.
    assert_eq!(rails[..stops], first_run[..]);
    assert!(on_disk.captured_utc.is_some());
    assert_eq!(session.captured_utc, on_disk.captured_utc);
    assert_eq!(session.stops[..stops], on_disk.stops[..]);
    let mut sorted = rails.clone();
    sorted.sort_by(f64::total_cmp);
    assert_eq!(sorted, plan.stops_mm);
    // A third run finds nothing to do.
    let (lidar, rail, _c, _) = rig(clock, 13);
    let h = SequencerHandle::spawn(
        lidar,
        rail,
        capture_cfg(plan.clone(), &out, clock),
        no_waker(),
    )
    .unwrap();
    let (outcome, total, events) = run_to_end(&h, Duration::from_secs(5), |_| {});
    assert_eq!(outcome, Outcome::Completed);
    assert_eq!(total, plan.stops_mm.len());
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, SequencerEvent::StopCaptured { .. }))
    );
}

#[test]
fn rail_unplug_stops_the_run_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r.json");
    let plan = CapturePlan::from_range(0.0, 90.0, 10.0).unwrap();
    let (msg, stops) = run_and_unplug(&out, &plan, 2, false);
    assert!(msg.contains("rail"), "{msg}");
    assert!(
        msg.contains("disconnected") || msg.contains("failed"),
        "{msg}"
    );
    assert!((2..=3).contains(&stops), "{stops}");
    assert_eq!(
        files::read_session(&out).unwrap().session.stops.len(),
        stops
    );
}

#[test]
fn a_session_of_another_sphere_is_not_continued() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.json");
    let (mut s, _) = railcal::sim::simulate(&railcal::sim::scenario("paper-like").unwrap(), 1);
    s.sphere_radius_mm = Some(50.0);
    files::write_session(&out, &s).unwrap();
    let before = std::fs::read(&out).unwrap();
    let clock = Clock::scaled(SPEED);
    let (lidar, rail, _c, _) = rig(clock, 1);
    let plan = CapturePlan::from_range(0.0, 20.0, 10.0).unwrap();
    let h =
        SequencerHandle::spawn(lidar, rail, capture_cfg(plan, &out, clock), no_waker()).unwrap();
    let (outcome, _, _) = run_to_end(&h, Duration::from_secs(5), |_| {});
    let Outcome::Failed(msg) = outcome else {
        panic!("{outcome:?}")
    };
    assert!(msg.contains("sphere radius 50"), "{msg}");
    assert_eq!(std::fs::read(&out).unwrap(), before, "the file was touched");
}

#[test]
fn settle_guard_compares_scans() {
    use railcal::device::sequencer::scan_difference_mm;
    let cfg = railcal::sim::scenario("paper-like").unwrap();
    let mut lidar = railcal::sim::VirtualLidar::new(&cfg, 9).unwrap();
    let a = lidar.revolution(50.0);
    let b = lidar.revolution(50.0);
    let d_same = scan_difference_mm(&a, &b).unwrap();
    // Pure noise (σ 0.8 mm): the median |Δ| is about 1.35σ.
    assert!(d_same < 1.6, "{d_same}");
    // Shift the lidar 5 mm sideways: the walls move, the median |Δ| grows past the guard.
    let mut moved = cfg.clone();
    for p in &mut moved.scene.planes {
        p.offset_mm += 5.0;
    }
    let mut lidar2 = railcal::sim::VirtualLidar::new(&moved, 10).unwrap();
    let c = lidar2.revolution(50.0);
    let d_moved = scan_difference_mm(&a, &c).unwrap();
    assert!(d_moved > 3.0, "{d_moved}");
    assert!(scan_difference_mm(&a, &railcal::model::Scan::default()).is_none());
}

#[test]
fn stop_now_mid_move_keeps_only_finished_stops() {
    use railcal::device::sequencer::Phase;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("n.json");
    let clock = Clock::scaled(SPEED);
    let (lidar, rail, control, _) = rig(clock, 4);
    // Long moves (100 mm = 2 clock s = 40 ms wall) so stop-now lands mid-move.
    let plan = CapturePlan::from_range(0.0, 300.0, 100.0).unwrap();
    let h =
        SequencerHandle::spawn(lidar, rail, capture_cfg(plan, &out, clock), no_waker()).unwrap();
    let mut captured = 0;
    let mut sent = false;
    let (outcome, stops, _) = run_to_end(&h, Duration::from_secs(10), |ev| match ev {
        SequencerEvent::StopCaptured { .. } => captured += 1,
        SequencerEvent::Progress(p)
            if captured == 2 && p.phase == Phase::Moving && p.current == Some(2) && !sent =>
        {
            // Let it get going (15 ms wall = 0.75 clock s = ~37 mm).
            std::thread::sleep(Duration::from_millis(15));
            sent = h.send(SequencerCommand::StopNow).is_ok();
        }
        _ => {}
    });
    assert!(sent);
    assert_eq!(outcome, Outcome::Cancelled);
    assert_eq!(stops, 2);
    let s = files::read_session(&out).unwrap().session;
    let rails: Vec<f64> = s.stops.iter().map(|s| s.rail_mm).collect();
    assert_eq!(rails, vec![0.0, 100.0]);
    // The rail was feed-held short of 200 mm and stays there.
    // Shutting the handle down waits for the capture thread and the rail's (a drop would
    // not wait).
    h.shutdown();
    let held = control.carriage_mm(clock.now_s());
    assert!(held > 100.0 && held < 200.0, "held at {held}");
    std::thread::sleep(Duration::from_millis(60));
    assert_eq!(control.carriage_mm(clock.now_s()), held);
}

#[test]
fn manual_rail_prompts_the_operator_and_records_the_confirmed_position() {
    use railcal::device::rail::{ManualRail, TravelLimits};
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.json");
    let clock = Clock::scaled(SPEED);
    // The simulated lidar stands still (its own rail never moves): the flow is under test.
    let rig = SimRig::new(&SimRigConfig::default().with_clock(clock)).unwrap();
    let lidar = LidarHandle::spawn(rig.lidar, no_waker()).unwrap();
    let rail = RailHandle::spawn(
        ManualRail::new(TravelLimits::new(0.0, 100.0).unwrap()),
        no_waker(),
    )
    .unwrap();
    let mut plan = CapturePlan::from_range(10.0, 20.0, 10.0).unwrap();
    plan.settle_s = 0.0;
    let h =
        SequencerHandle::spawn(lidar, rail, capture_cfg(plan, &out, clock), no_waker()).unwrap();
    let mut prompts = Vec::new();
    let mut warnings = 0;
    let (outcome, stops, _) = run_to_end(&h, Duration::from_secs(10), |ev| match ev {
        SequencerEvent::OperatorPrompt { target_mm } => {
            prompts.push(*target_mm);
            if prompts.len() == 1 {
                // A typo outside the limits first: refused, the prompt stays open.
                h.send(SequencerCommand::ConfirmRail(Some(999.0))).unwrap();
            }
            h.send(SequencerCommand::ConfirmRail(Some(target_mm + 0.02)))
                .unwrap();
        }
        SequencerEvent::Warning(w) => {
            assert!(w.contains("999"), "{w}");
            warnings += 1;
        }
        _ => {}
    });
    assert_eq!(outcome, Outcome::Completed);
    assert_eq!(stops, 2);
    assert_eq!(prompts, vec![10.0, 20.0]);
    assert_eq!(warnings, 1);
    let s = files::read_session(&out).unwrap().session;
    let rails: Vec<f64> = s.stops.iter().map(|s| s.rail_mm).collect();
    assert_eq!(rails, vec![10.02, 20.02]);
    assert_eq!(
        s.rail.as_ref().and_then(|r| r.model.as_deref()),
        Some("manual")
    );
}

/// The simulated lidar with its lens covered: every range 0.
struct Covered<S>(S);

impl<S: railcal::device::source::LidarSource> railcal::device::source::LidarSource for Covered<S> {
    fn info(&self) -> railcal::model::LidarInfo {
        self.0.info()
    }
    fn next_revolution(
        &mut self,
        max_wait: Duration,
    ) -> Result<Option<railcal::device::source::Revolution>, railcal::device::source::SourceError>
    {
        Ok(self.0.next_revolution(max_wait)?.map(|mut r| {
            r.scan.range_mm.iter_mut().for_each(|x| *x = 0.0);
            r
        }))
    }
    fn counters(&self) -> railcal::device::source::SourceCounters {
        self.0.counters()
    }
}

#[test]
fn covered_lidar_capture_keeps_all_zero_stops_and_warns() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("covered.json");
    let clock = Clock::scaled(SPEED);
    let cfg = SimRigConfig {
        seed: 3,
        ..SimRigConfig::default()
    }
    .with_clock(clock);
    let rig = SimRig::new(&cfg).unwrap();
    let lidar = LidarHandle::spawn(Covered(rig.lidar), no_waker()).unwrap();
    let rail = RailHandle::spawn(rig.rail, no_waker()).unwrap();
    let mut plan = CapturePlan::from_range(0.0, 20.0, 10.0).unwrap();
    plan.revolutions_per_stop = 2;
    let h =
        SequencerHandle::spawn(lidar, rail, capture_cfg(plan, &out, clock), no_waker()).unwrap();
    let (outcome, stops, events) = run_to_end(&h, Duration::from_secs(20), |_| {});
    // Empty revolutions agree with each other: every stop settles and is kept.
    assert_eq!(outcome, Outcome::Completed, "{events:?}");
    assert_eq!(stops, 3);
    let warnings: Vec<&String> = events
        .iter()
        .filter_map(|e| match e {
            SequencerEvent::Warning(w) => Some(w),
            _ => None,
        })
        .collect();
    assert_eq!(warnings.len(), 3, "{warnings:?}");
    assert!(
        warnings[0].contains("2 of 2 revolutions have no return"),
        "{warnings:?}"
    );
    let loaded = files::read_session(&out).unwrap();
    assert_eq!(loaded.session.stops.len(), 3);
    assert!(loaded.session.stops.iter().all(|s| s.valid_count() == 0));
}
