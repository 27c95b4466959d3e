//! Device threads: the lidar and rail handles (sim rig, GRBL emulator, manual rail),
//! replay, message types, shutdown.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use railcal::device::clock::Clock;
use railcal::device::rail::{
    EmulatorConfig, GrblConfig, GrblEmulator, GrblRail, ManualRail, RailError, RailEvent,
    RailState, TravelLimits,
};
use railcal::device::rail_driver::{
    EmulatorLink, GrblLink, RailCommand, RailHandle, RailHandleEvent,
};
use railcal::device::replay::{ReplayOptions, ReplaySource};
use railcal::device::sequencer::{SequencerCommand, SequencerEvent, SequencerHandle};
use railcal::device::sim_rig::{SimRig, SimRigConfig};
use railcal::device::source::{LidarEvent, LidarHandle, LidarHandleOptions, Waker, no_waker};
use railcal::sim::{scenario, simulate};

fn assert_send<T: Send>() {}

#[test]
fn messages_and_handles_are_send() {
    assert_send::<LidarEvent>();
    assert_send::<railcal::device::source::LidarCommand>();
    assert_send::<RailCommand>();
    assert_send::<RailHandleEvent>();
    assert_send::<SequencerCommand>();
    assert_send::<SequencerEvent>();
    assert_send::<LidarHandle>();
    assert_send::<RailHandle>();
    assert_send::<SequencerHandle>();
}

fn sim(clock: Clock) -> SimRig {
    SimRig::new(&SimRigConfig::default().with_clock(clock)).unwrap()
}

fn counting_waker() -> (Waker, Arc<AtomicUsize>) {
    let n = Arc::new(AtomicUsize::new(0));
    let m = Arc::clone(&n);
    (
        Arc::new(move || {
            m.fetch_add(1, Ordering::Relaxed);
        }),
        n,
    )
}

/// Drops `h` on another thread and checks it finished within `limit`.
fn drops_within<T: Send + 'static>(h: T, limit: Duration) {
    let (tx, rx) = mpsc::sync_channel(1);
    let t0 = Instant::now();
    std::thread::Builder::new()
        .name("dropper".into())
        .spawn(move || {
            drop(h);
            tx.send(()).ok();
        })
        .unwrap();
    rx.recv_timeout(limit)
        .unwrap_or_else(|_| panic!("drop did not join within {limit:?}"));
    assert!(t0.elapsed() < limit);
}

#[test]
fn lidar_handle_streams_at_rate_counts_drops_and_reports_unplug() {
    // 10 Hz at 20x: 200 revolutions per wall second.
    let clock = Clock::scaled(20.0);
    let rig = sim(clock);
    let control = rig.control.clone();
    let (waker, wakes) = counting_waker();
    let opts = LidarHandleOptions {
        event_capacity: 4,
        health_interval: Duration::from_millis(100),
        ..LidarHandleOptions::default()
    };
    let h = LidarHandle::spawn_with(rig.lidar, waker, opts).unwrap();
    assert!(
        h.info()
            .model
            .as_deref()
            .unwrap_or("")
            .contains("simulated")
    );
    // Do not drain for a while: the channel (4) fills, later revolutions are dropped.
    std::thread::sleep(Duration::from_millis(300));
    let mut revs = Vec::new();
    let mut health = None;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(400) {
        match h.recv_timeout(Duration::from_millis(20)) {
            Ok(LidarEvent::Revolution(r)) => revs.push(r),
            Ok(LidarEvent::Health(x)) => health = Some(x),
            Ok(LidarEvent::Disconnected(w)) => panic!("unexpected disconnect {w}"),
            Err(_) => {}
        }
    }
    let health = health.expect("health events");
    assert!(health.dropped_revolutions > 10, "{health:?}");
    assert!(
        (100.0..300.0).contains(&health.revolutions_per_s),
        "rate {} (wall) for 10 Hz at 20x",
        health.revolutions_per_s
    );
    assert_eq!(health.points_per_revolution, 500);
    assert!(health.valid_points_per_revolution > 300);
    assert!(revs.len() > 20);
    // Sequence numbers increase; the gap at the start shows the dropped ones.
    assert!(revs.windows(2).all(|w| w[1].seq > w[0].seq));
    assert!(revs.windows(2).all(|w| w[1].received >= w[0].received));
    assert!(wakes.load(Ordering::Relaxed) >= revs.len());
    // Unplug: one Disconnected, then the channel closes.
    control.unplug_lidar();
    let t0 = Instant::now();
    let reason = loop {
        assert!(t0.elapsed() < Duration::from_secs(2), "no disconnect event");
        match h.recv_timeout(Duration::from_millis(20)) {
            Ok(LidarEvent::Disconnected(why)) => break why,
            Ok(_) | Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => panic!("closed without Disconnected"),
        }
    };
    assert!(reason.contains("unplugged"), "{reason}");
    assert!(matches!(
        h.recv_timeout(Duration::from_secs(1)),
        Err(mpsc::RecvTimeoutError::Disconnected)
    ));
    // The sender is dropped just before the thread returns: give it a moment to finish.
    let t0 = Instant::now();
    while h.is_running() {
        assert!(
            t0.elapsed() < Duration::from_millis(500),
            "thread still running"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn handles_join_on_drop_within_a_timeout() {
    let rig = sim(Clock::real());
    let lidar = LidarHandle::spawn(rig.lidar, no_waker()).unwrap();
    let rail = RailHandle::spawn(rig.rail, no_waker()).unwrap();
    // Mid-move at real speed (a 300 mm move takes 6 s).
    rail.send(RailCommand::MoveTo(300.0)).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    assert!(lidar.is_running() && rail.is_running());
    drops_within(lidar, Duration::from_millis(500));
    drops_within(rail, Duration::from_millis(500));

    // A sequencer mid-capture, never drained (its event channel may be full).
    let dir = tempfile::tempdir().unwrap();
    let rig = sim(Clock::real());
    let lidar = LidarHandle::spawn(rig.lidar, no_waker()).unwrap();
    let rail = RailHandle::spawn(rig.rail, no_waker()).unwrap();
    let plan = railcal::device::sequencer::CapturePlan::from_range(0.0, 100.0, 50.0).unwrap();
    let cfg = railcal::device::sequencer::CaptureConfig {
        plan,
        out: dir.path().join("x.json"),
        sphere_radius_mm: Some(114.0),
        rail_toward: railcal::model::RailToward::PlusZ,
        notes: None,
        clock: Clock::real(),
    };
    let seq = SequencerHandle::spawn(lidar, rail, cfg, no_waker()).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    assert!(seq.is_running());
    drops_within(seq, Duration::from_millis(800));
}

#[test]
fn sim_rail_handle_moves_refuses_out_of_travel_and_holds() {
    let clock = Clock::scaled(10.0);
    let rig = sim(clock);
    let rail = RailHandle::spawn(rig.rail, no_waker()).unwrap();
    assert_eq!(rail.limits(), TravelLimits::new(0.0, 400.0).unwrap());
    // Out of travel: refused, nothing moves.
    rail.send(RailCommand::MoveTo(400.5)).unwrap();
    let refused = wait_rail(&rail, |e| matches!(e, RailHandleEvent::Refused { .. }));
    assert!(matches!(
        refused,
        RailHandleEvent::Refused {
            command: RailCommand::MoveTo(_),
            error: RailError::OutOfTravel { .. }
        }
    ));
    assert_eq!(rail.status().state, RailState::Idle);
    // 100 mm at 50 mm/s: 2 clock s = 200 ms wall.
    let t0 = Instant::now();
    rail.send(RailCommand::MoveTo(100.0)).unwrap();
    // Feed hold mid-move, check it stays put, resume.
    std::thread::sleep(Duration::from_millis(60));
    rail.send(RailCommand::StopNow).unwrap();
    wait_rail(&rail, |e| {
        matches!(e, RailHandleEvent::Rail(RailEvent::State(RailState::Hold)))
    });
    let held_at = rail.status().position_mm.unwrap();
    assert!(held_at > 5.0 && held_at < 95.0, "held at {held_at}");
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(rail.status().position_mm, Some(held_at));
    rail.send(RailCommand::Resume).unwrap();
    let done = wait_rail(&rail, |e| {
        matches!(e, RailHandleEvent::Rail(RailEvent::MoveDone { .. }))
    });
    assert_eq!(
        done,
        RailHandleEvent::Rail(RailEvent::MoveDone {
            target_mm: 100.0,
            position_mm: 100.0
        })
    );
    assert!(
        t0.elapsed() > Duration::from_millis(250),
        "finite speed and hold time"
    );
    // Resume with nothing held is refused.
    rail.send(RailCommand::Resume).unwrap();
    let r = wait_rail(&rail, |e| matches!(e, RailHandleEvent::Refused { .. }));
    assert!(matches!(
        r,
        RailHandleEvent::Refused {
            error: RailError::NotHeld { .. },
            ..
        }
    ));
    // Home: back to the lower limit.
    rail.send(RailCommand::Home).unwrap();
    wait_rail(&rail, |e| {
        matches!(e, RailHandleEvent::Rail(RailEvent::Homed))
    });
    assert_eq!(rail.status().position_mm, Some(0.0));
}

fn wait_rail(rail: &RailHandle, pred: impl Fn(&RailHandleEvent) -> bool) -> RailHandleEvent {
    let t0 = Instant::now();
    loop {
        assert!(t0.elapsed() < Duration::from_secs(5), "timed out waiting");
        if let Ok(ev) = rail.recv_timeout(Duration::from_millis(20))
            && pred(&ev)
        {
            return ev;
        }
    }
}

#[test]
fn rail_handle_drives_grbl_emulator_and_reports_unplug() {
    let clock = Clock::scaled(10.0);
    let link = EmulatorLink::new(GrblEmulator::new(EmulatorConfig::default()), clock);
    let unplug = link.unplug_flag();
    let logic = GrblRail::new(GrblConfig {
        limits: TravelLimits::new(0.0, 200.0).unwrap(),
        feed_mm_per_min: 1200.0,
        ..GrblConfig::default()
    })
    .unwrap();
    let rail = RailHandle::spawn(GrblLink::new(logic, link, clock), no_waker()).unwrap();
    assert_eq!(rail.info().model.as_deref(), Some("GRBL"));
    assert_eq!(rail.info().axis.as_deref(), Some("Z"));
    wait_rail(&rail, |e| {
        matches!(e, RailHandleEvent::Rail(RailEvent::State(RailState::Idle)))
    });
    rail.send(RailCommand::MoveTo(250.0)).unwrap();
    let r = wait_rail(&rail, |e| matches!(e, RailHandleEvent::Refused { .. }));
    assert!(
        matches!(
            r,
            RailHandleEvent::Refused {
                error: RailError::OutOfTravel { .. },
                ..
            }
        ),
        "{r:?}"
    );
    // 20 mm at 20 mm/s: 1 clock s.
    rail.send(RailCommand::MoveTo(20.0)).unwrap();
    let done = wait_rail(&rail, |e| {
        matches!(
            e,
            RailHandleEvent::Rail(RailEvent::MoveDone { .. } | RailEvent::MoveFailed { .. })
        )
    });
    match done {
        RailHandleEvent::Rail(RailEvent::MoveDone {
            target_mm,
            position_mm,
        }) => {
            assert_eq!(target_mm, 20.0);
            assert!((position_mm - 20.0).abs() <= 0.01);
        }
        other => panic!("{other:?}"),
    }
    unplug.store(true, Ordering::SeqCst);
    let d = wait_rail(&rail, |e| matches!(e, RailHandleEvent::Disconnected(_)));
    assert_eq!(
        d,
        RailHandleEvent::Disconnected("emulated GRBL unplugged".into())
    );
    drops_within(rail, Duration::from_millis(500));
}

#[test]
fn manual_rail_waits_for_the_operator() {
    let rail = RailHandle::spawn(
        ManualRail::new(TravelLimits::new(0.0, 100.0).unwrap()),
        no_waker(),
    )
    .unwrap();
    rail.send(RailCommand::MoveTo(30.0)).unwrap();
    wait_rail(&rail, |e| {
        matches!(
            e,
            RailHandleEvent::Rail(RailEvent::AwaitingOperator { target_mm }) if *target_mm == 30.0
        )
    });
    // Outside the limits: refused, still pending.
    rail.send(RailCommand::Confirm(Some(130.0))).unwrap();
    wait_rail(&rail, |e| matches!(e, RailHandleEvent::Refused { .. }));
    rail.send(RailCommand::Confirm(Some(30.2))).unwrap();
    let done = wait_rail(&rail, |e| {
        matches!(e, RailHandleEvent::Rail(RailEvent::MoveDone { .. }))
    });
    assert_eq!(
        done,
        RailHandleEvent::Rail(RailEvent::MoveDone {
            target_mm: 30.0,
            position_mm: 30.2
        })
    );
}

#[test]
fn replay_plays_every_scan_in_order_then_ends() {
    let mut cfg = scenario("paper-like").unwrap();
    cfg.rail_mm = vec![0.0, 5.0, 10.0];
    cfg.revolutions_per_stop = 2;
    let (session, _) = simulate(&cfg, 5);
    let opts = ReplayOptions {
        revolution_hz: 200.0,
        ..ReplayOptions::default()
    };
    let src = ReplaySource::new(session.clone(), "mem", opts).unwrap();
    assert_eq!(src.stop_of(3), Some((1, 5.0)));
    let h = LidarHandle::spawn(src, no_waker()).unwrap();
    assert_eq!(h.info().extra.get("replay_of"), Some(&"mem".into()));
    let mut got = Vec::new();
    let t0 = Instant::now();
    let end = loop {
        assert!(t0.elapsed() < Duration::from_secs(3));
        match h.recv_timeout(Duration::from_millis(20)) {
            Ok(LidarEvent::Revolution(r)) => got.push(r),
            Ok(LidarEvent::Disconnected(why)) => break why,
            _ => {}
        }
    };
    assert_eq!(end, "end of the recording");
    let want: Vec<_> = session.stops.iter().flat_map(|s| s.scans.clone()).collect();
    assert_eq!(got.len(), 6);
    for (g, w) in got.iter().zip(&want) {
        assert_eq!(&g.scan, w);
    }
    // Paced: 6 revolutions at 200 Hz take at least 25 ms.
    assert!(
        got.last().unwrap().received - got.first().unwrap().received >= Duration::from_millis(24)
    );
    // An empty recording is refused.
    let mut empty = session;
    for s in &mut empty.stops {
        s.scans.clear();
    }
    assert!(ReplaySource::new(empty, "e", opts).is_err());
}

/// Bytes served in chunks, then a closed port.
struct MemoryLink {
    bytes: Vec<u8>,
    at: usize,
    chunk: usize,
}

impl railcal::device::rail_driver::ByteLink for MemoryLink {
    fn read(&mut self, buf: &mut [u8], _max_wait: Duration) -> Result<usize, String> {
        if self.at >= self.bytes.len() {
            return Err("port closed".into());
        }
        let n = self.chunk.min(buf.len()).min(self.bytes.len() - self.at);
        buf[..n].copy_from_slice(&self.bytes[self.at..self.at + n]);
        self.at += n;
        Ok(n)
    }
    fn write_all(&mut self, _bytes: &[u8]) -> Result<(), String> {
        Ok(())
    }
}

#[test]
fn decoder_source_turns_ldrobot_bytes_into_revolutions() {
    use railcal::device::lidar::ldrobot::{
        LdDecoder, LdMeasurement, LdMessage, LdPoint, encode_frame,
    };
    use railcal::device::lidar::revolution::Mounting;
    use railcal::device::source::DecoderSource;
    const STEP_CDEG: u32 = 75;
    let mut bytes = Vec::new();
    let mut corrupt_at = None;
    for turn in 0..4u16 {
        for k in 0..40u32 {
            let start = (k * 12 * STEP_CDEG) % 36000;
            let m = LdMeasurement {
                speed_deg_per_s: 3600,
                start_angle_cdeg: start as u16,
                end_angle_cdeg: ((start + 11 * STEP_CDEG) % 36000) as u16,
                points: [LdPoint {
                    distance_mm: 1000 + turn,
                    intensity: 200,
                }; 12],
                ..LdMeasurement::default()
            };
            if turn == 2 && k == 10 {
                corrupt_at = Some(bytes.len() + 10);
            }
            encode_frame(&LdMessage::Measurement(m), &mut bytes);
        }
    }
    bytes[corrupt_at.unwrap()] ^= 0x55;
    let link = MemoryLink {
        bytes,
        at: 0,
        chunk: 97,
    };
    let src = DecoderSource::new(
        link,
        LdDecoder::new(),
        Mounting::default(),
        railcal::model::LidarInfo {
            model: Some("LD06".into()),
            ..Default::default()
        },
    );
    let h = LidarHandle::spawn(src, no_waker()).unwrap();
    assert!(h.info().extra.contains_key("mounting"));
    let mut revs = Vec::new();
    let t0 = Instant::now();
    let why = loop {
        assert!(t0.elapsed() < Duration::from_secs(3));
        match h.recv_timeout(Duration::from_millis(20)) {
            Ok(LidarEvent::Revolution(r)) => revs.push(r),
            Ok(LidarEvent::Disconnected(w)) => break w,
            _ => {}
        }
    };
    assert!(why.contains("port closed"), "{why}");
    // Turns 1 and 2 complete (turn 0 may be partial and dropped, turn 3 never closes).
    assert!(revs.len() >= 2, "{}", revs.len());
    let by_range = |mm: f64| revs.iter().find(|r| r.scan.range_mm.first() == Some(&mm));
    let t1 = by_range(1001.0).expect("turn 1");
    assert_eq!(t1.scan.range_mm.len(), 480);
    let t2 = by_range(1002.0).expect("turn 2");
    assert_eq!(
        t2.scan.range_mm.len(),
        468,
        "the corrupted packet is dropped"
    );
    // Clockwise device angles come out counter-clockwise in [0, 360).
    assert!(t1.scan.angle_deg.iter().all(|a| (0.0..360.0).contains(a)));
    let health = h.health();
    assert_eq!(health.counters.checksum_failures, 1, "{health:?}");
    assert_eq!(health.counters.revolutions, revs.len() as u64);
}

/// A link that accepts writes and never answers (wrong port, unpowered controller).
struct SilentLink;

impl railcal::device::rail_driver::ByteLink for SilentLink {
    fn read(&mut self, _buf: &mut [u8], max_wait: Duration) -> Result<usize, String> {
        std::thread::sleep(max_wait);
        Ok(0)
    }
    fn write_all(&mut self, _bytes: &[u8]) -> Result<(), String> {
        Ok(())
    }
}

#[test]
fn grbl_that_never_answers_ends_with_a_clear_disconnect() {
    // Banner waits of 2.5 s twice at 50x: 0.1 s of wall time.
    let clock = Clock::scaled(50.0);
    let logic = GrblRail::new(GrblConfig::default()).unwrap();
    let rail = RailHandle::spawn(GrblLink::new(logic, SilentLink, clock), no_waker()).unwrap();
    let d = wait_rail(&rail, |e| matches!(e, RailHandleEvent::Disconnected(_)));
    let RailHandleEvent::Disconnected(why) = d else {
        unreachable!()
    };
    assert!(why.contains("no answer from the controller"), "{why}");
    assert_eq!(rail.status().state, RailState::Disconnected);
}
