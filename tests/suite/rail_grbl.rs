//! The GRBL rail controller against the GRBL 1.1 emulator, in-process with simulated time:
//! connect variants, moves, travel limits, alarms, feed hold, WCO, garbage, homing and
//! disconnects.

#![allow(clippy::unwrap_used)]

use railcal::device::rail::grbl::HomingCycle;
use railcal::device::rail::grbl_emulator::EmuState;
use railcal::device::rail::{
    Axis, Coordinates, EmulatorConfig, GrblConfig, GrblEmulator, GrblRail, MoveCommand, RailError,
    RailEvent, RailLogic, RailState, StopMode, TravelLimits,
};

/// Simulation step, s (the controller polls status every 0.2 s).
const DT_S: f64 = 0.01;
/// Position agreement between the controller's view and the emulator, mm (3 decimals).
const POS_TOL_MM: f64 = 1e-3;
/// The same for 4-decimal inch reports (0.00005 in = 0.00127 mm).
const INCH_REPORT_TOL_MM: f64 = 1.3e-3;

/// A controller wired to an emulator; every byte in both directions is kept.
struct Rig {
    rail: GrblRail,
    emu: GrblEmulator,
    now_s: f64,
    events: Vec<(f64, RailEvent)>,
    sent: Vec<u8>,
    /// Whether the emulator's output reaches the controller.
    wire_up: bool,
}

impl Rig {
    fn new(cfg: GrblConfig, emu_cfg: EmulatorConfig) -> Self {
        Self {
            rail: GrblRail::new(cfg).unwrap(),
            emu: GrblEmulator::new(emu_cfg),
            now_s: 0.0,
            events: Vec::new(),
            sent: Vec::new(),
            wire_up: true,
        }
    }

    fn step(&mut self) {
        self.emu.advance(DT_S);
        self.now_s += DT_S;
        let out = self.emu.take_output();
        if self.wire_up {
            self.rail.on_bytes(&out, self.now_s);
        }
        let tx = self.rail.poll(self.now_s);
        self.sent.extend_from_slice(&tx);
        self.emu.receive(&tx);
        while let Some(ev) = self.rail.next_event() {
            if let RailEvent::MoveDone {
                target_mm,
                position_mm,
            } = ev
            {
                // "Really stopped": the emulator itself is idle at the target.
                assert_eq!(self.emu.state(), EmuState::Idle, "MoveDone while moving");
                assert!((position_mm - target_mm).abs() <= 0.01);
            }
            self.events.push((self.now_s, ev));
        }
    }

    fn run(&mut self, secs: f64) {
        let end = self.now_s + secs;
        while self.now_s < end {
            self.step();
        }
    }

    /// Steps until an event matches (returns its time) or `max_s` passes (None).
    fn run_until(&mut self, max_s: f64, pred: impl Fn(&RailEvent) -> bool) -> Option<f64> {
        let start = self.events.len();
        let end = self.now_s + max_s;
        while self.now_s < end {
            self.step();
            if let Some((t, _)) = self.events[start..].iter().find(|(_, e)| pred(e)) {
                return Some(*t);
            }
        }
        None
    }

    fn connect(&mut self) {
        self.rail.connect();
        let t = self.run_until(6.0, |e| {
            matches!(
                e,
                RailEvent::State(RailState::Idle | RailState::Alarm | RailState::Disconnected)
            )
        });
        assert!(t.is_some(), "no connect outcome: {:?}", self.events);
    }

    fn has(&self, pred: impl Fn(&RailEvent) -> bool) -> bool {
        self.events.iter().any(|(_, e)| pred(e))
    }

    fn errors(&self) -> Vec<RailError> {
        self.events
            .iter()
            .filter_map(|(_, e)| match e {
                RailEvent::Error(err) => Some(err.clone()),
                _ => None,
            })
            .collect()
    }

    fn sent_text(&self) -> String {
        String::from_utf8_lossy(&self.sent).into_owned()
    }
}

fn rail_cfg() -> GrblConfig {
    GrblConfig {
        limits: TravelLimits::new(0.0, 400.0).unwrap(),
        ..GrblConfig::default()
    }
}

/// A rail whose machine travel is Z in [-500, 0] with the work zero at MPos -500.
fn emu_cfg() -> EmulatorConfig {
    EmulatorConfig {
        initial_mpos_mm: vec![0.0, 0.0, -500.0],
        wco_mm: vec![0.0, 0.0, -500.0],
        soft_limits: true,
        homing_enabled: false,
        ..EmulatorConfig::default()
    }
}

fn move_done(target: f64) -> impl Fn(&RailEvent) -> bool {
    move |e| matches!(e, RailEvent::MoveDone { target_mm, .. } if *target_mm == target)
}

fn move_failed(e: &RailEvent) -> bool {
    matches!(e, RailEvent::MoveFailed { .. })
}

fn failure(rig: &Rig) -> RailError {
    rig.events
        .iter()
        .find_map(|(_, e)| match e {
            RailEvent::MoveFailed { error, .. } => Some(error.clone()),
            _ => None,
        })
        .expect("a MoveFailed event")
}

#[test]
fn connects_on_power_up_banner() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    assert_eq!(rig.rail.state(), RailState::Idle);
    assert!(rig.has(
        |e| matches!(e, RailEvent::Connected { firmware } if firmware.starts_with("Grbl 1.1h"))
    ));
    assert_eq!(rig.rail.position_mm(), Some(0.0));
    assert_eq!(rig.rail.machine_position_mm(), Some(-500.0));
    assert!(rig.errors().is_empty(), "{:?}", rig.errors());
}

#[test]
fn detects_an_already_running_controller_without_reset() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    // The emulator booted long ago; its banner went nowhere.
    rig.emu.advance(1.0);
    rig.emu.take_output();
    rig.connect();
    assert_eq!(rig.rail.state(), RailState::Idle);
    assert!(rig.has(
        |e| matches!(e, RailEvent::Connected { firmware } if firmware.contains("already running"))
    ));
    assert!(!rig.sent.contains(&0x18), "no soft reset needed");
    // The first report after a reset carried WCO; this one may not have: position is then
    // only known in machine coordinates until WCO arrives (within 10 reports).
    rig.run(3.0);
    assert_eq!(rig.rail.position_mm(), Some(0.0));
}

#[test]
fn reset_on_connect_waits_for_the_banner() {
    let cfg = GrblConfig {
        reset_on_connect: true,
        ..rail_cfg()
    };
    let mut rig = Rig::new(cfg, emu_cfg());
    rig.emu.advance(1.0);
    rig.emu.take_output();
    rig.connect();
    assert_eq!(rig.sent.first(), Some(&0x18));
    assert!(
        rig.has(
            |e| matches!(e, RailEvent::Connected { firmware } if firmware.starts_with("Grbl "))
        )
    );
    assert_eq!(rig.rail.state(), RailState::Idle);
}

#[test]
fn silent_port_gives_no_banner_error_after_a_soft_reset_try() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.emu.unplug();
    rig.rail.connect();
    let t = rig.run_until(10.0, |e| {
        matches!(e, RailEvent::Error(RailError::NoBanner { .. }))
    });
    let t = t.expect("NoBanner");
    assert!((5.0..5.5).contains(&t), "two 2.5 s waits, got {t}");
    assert!(rig.sent.contains(&0x18), "tried a soft reset");
    assert_eq!(rig.rail.state(), RailState::Disconnected);
    let msg = rig.errors()[0].to_string();
    assert!(msg.contains("right port and baud rate"), "{msg}");
}

#[test]
fn firmware_variant_banners_connect() {
    for banner in [
        "GrblHAL 1.1f ['$' or '$HELP' for help]",
        "Grbl 3.7 [FluidNC v3.7.8 (wifi) '$' for help]",
    ] {
        let emu = EmulatorConfig {
            banner: banner.to_owned(),
            ..emu_cfg()
        };
        let mut rig = Rig::new(rail_cfg(), emu);
        rig.connect();
        assert_eq!(rig.rail.state(), RailState::Idle, "{banner}");
        assert!(rig.has(|e| matches!(e, RailEvent::Connected { firmware } if firmware == banner)));
    }
}

#[test]
fn jog_move_completes_at_target_and_takes_its_time() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    let t0 = rig.now_s;
    rig.rail.move_to(100.0).unwrap();
    assert_eq!(rig.rail.state(), RailState::Moving);
    assert!(matches!(
        rig.rail.move_to(50.0),
        Err(RailError::Busy { .. })
    ));
    let t = rig.run_until(30.0, move_done(100.0)).expect("MoveDone");
    // 100 mm at 600 mm/min = 10 s; done within one poll interval of that.
    let took = t - t0;
    assert!((10.0..10.5).contains(&took), "took {took} s");
    assert!(rig.has(|e| matches!(e, RailEvent::MoveAccepted { target_mm } if *target_mm == 100.0)));
    assert!(
        rig.emu
            .lines_received
            .contains(&"$J=G90G21Z100.000F600.000".to_owned())
    );
    assert!((rig.emu.wpos_mm(2).unwrap() - 100.0).abs() < POS_TOL_MM);
    assert_eq!(rig.rail.position_mm(), Some(100.0));
    assert_eq!(rig.rail.state(), RailState::Idle);
    assert_eq!(rig.rail.outstanding_lines(), 0);
    // Moving was reported in between.
    assert!(rig.has(|e| *e == RailEvent::State(RailState::Moving)));
    // A second move back.
    rig.rail.move_to(25.5).unwrap();
    rig.run_until(30.0, move_done(25.5))
        .expect("second MoveDone");
}

#[test]
fn feed_move_uses_g1_and_completes() {
    let cfg = GrblConfig {
        move_command: MoveCommand::Feed,
        feed_mm_per_min: 1200.0,
        ..rail_cfg()
    };
    let mut rig = Rig::new(cfg, emu_cfg());
    rig.connect();
    rig.rail.move_to(40.0).unwrap();
    let t = rig.run_until(30.0, move_done(40.0)).expect("MoveDone");
    assert!(t > 2.0, "40 mm at 1200 mm/min takes 2 s");
    assert!(
        rig.emu
            .lines_received
            .contains(&"G90G21G1Z40.000F1200.000".to_owned())
    );
}

#[test]
fn accelerated_motion_still_ends_at_target() {
    let emu = EmulatorConfig {
        accel_mm_per_s2: Some(20.0),
        ..emu_cfg()
    };
    let mut rig = Rig::new(rail_cfg(), emu);
    rig.connect();
    let t0 = rig.now_s;
    rig.rail.move_to(10.0).unwrap();
    let t = rig.run_until(30.0, move_done(10.0)).expect("MoveDone") - t0;
    // 10 mm at 10 mm/s with 20 mm/s² ramps: 1 s + 0.5 s of ramps.
    assert!(t > 1.4, "took {t}");
}

#[test]
fn targets_outside_the_travel_limits_are_refused_before_sending() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    let lines_before = rig.emu.lines_received.len();
    let sent_before = rig.sent.len();
    for bad in [-0.001, 400.001, 1e9, f64::NAN, f64::INFINITY] {
        let err = rig.rail.move_to(bad).unwrap_err();
        assert!(
            matches!(
                err,
                RailError::OutOfTravel { .. } | RailError::InvalidTarget { .. }
            ),
            "{err:?}"
        );
        assert!(err.to_string().contains("nothing was sent"), "{err}");
    }
    // The limits themselves are allowed.
    assert_eq!(rig.rail.state(), RailState::Idle);
    rig.run(1.0);
    assert_eq!(rig.emu.lines_received.len(), lines_before);
    assert!(
        rig.sent[sent_before..].iter().all(|&b| b == b'?'),
        "only status polls"
    );
    rig.rail.move_to(400.0).unwrap();
    rig.run_until(60.0, move_done(400.0))
        .expect("the limit itself is allowed");
}

#[test]
fn refused_even_when_disconnected_with_the_travel_error() {
    let mut rail = GrblRail::new(rail_cfg()).unwrap();
    let err = rail.move_to(-5.0).unwrap_err();
    assert!(matches!(err, RailError::OutOfTravel { .. }));
    assert_eq!(rail.move_to(5.0).unwrap_err(), RailError::NotConnected);
    assert!(rail.poll(0.0).is_empty());
}

#[test]
fn hard_limit_mid_move_is_a_clear_alarm_then_reset_and_unlock_recover() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    rig.rail.move_to(200.0).unwrap();
    rig.run(3.0);
    rig.emu.trigger_hard_limit();
    rig.run_until(1.0, move_failed).expect("MoveFailed");
    match failure(&rig) {
        RailError::Alarm { code, message } => {
            assert_eq!(code, 1);
            assert!(message.contains("hard limit"), "{message}");
        }
        other => panic!("{other:?}"),
    }
    assert!(rig.has(|e| matches!(e, RailEvent::Alarm { code: 1, .. })));
    assert_eq!(rig.rail.state(), RailState::Alarm);
    // GRBL ignores `?` in a critical alarm: that silence is not a disconnect.
    rig.run(5.0);
    assert_eq!(rig.rail.state(), RailState::Alarm);
    assert!(rig.errors().is_empty(), "{:?}", rig.errors());
    assert!(matches!(
        rig.rail.move_to(10.0),
        Err(RailError::Alarm { code: 1, .. })
    ));
    assert!(matches!(rig.rail.unlock(), Err(RailError::Alarm { .. })));
    // Recover: reset, then unlock.
    rig.rail.reset().unwrap();
    rig.run_until(2.0, |e| matches!(e, RailEvent::Connected { .. }))
        .expect("banner");
    rig.run(0.5);
    assert_eq!(rig.rail.state(), RailState::Alarm);
    assert!(rig.has(|e| matches!(e, RailEvent::Message(m) if m.contains("to unlock"))));
    rig.rail.unlock().unwrap();
    rig.run_until(2.0, |e| *e == RailEvent::State(RailState::Idle))
        .expect("unlocked");
    let pos = rig.rail.position_mm().unwrap();
    assert!(pos > 20.0 && pos < 200.0, "stopped where it was: {pos}");
    rig.rail.move_to(0.0).unwrap();
    rig.run_until(60.0, move_done(0.0)).expect("moves again");
}

#[test]
fn g1_beyond_soft_limits_raises_alarm_2_and_the_stray_ok_is_ignored() {
    // The rail's own limits are wider than the machine's: GRBL catches it.
    let cfg = GrblConfig {
        move_command: MoveCommand::Feed,
        limits: TravelLimits::new(0.0, 900.0).unwrap(),
        ..rail_cfg()
    };
    let mut rig = Rig::new(cfg, emu_cfg());
    rig.connect();
    rig.rail.move_to(600.0).unwrap();
    rig.run_until(1.0, move_failed).expect("MoveFailed");
    assert!(
        matches!(failure(&rig), RailError::Alarm { code: 2, ref message } if message.contains("exceeds the machine travel"))
    );
    assert!(rig.emu.in_critical_alarm());
    rig.rail.reset().unwrap();
    rig.run(1.0);
    assert!(
        rig.rail.stray_responses >= 1,
        "the late ok was seen and ignored"
    );
    assert_eq!(rig.rail.state(), RailState::Alarm);
    rig.rail.unlock().unwrap();
    rig.run(0.5);
    assert_eq!(rig.rail.state(), RailState::Idle);
    rig.rail.move_to(5.0).unwrap();
    rig.run_until(10.0, move_done(5.0))
        .expect("moves after recovery");
}

#[test]
fn jog_beyond_soft_limits_is_rejected_with_error_15_and_the_next_move_works() {
    let cfg = GrblConfig {
        limits: TravelLimits::new(0.0, 900.0).unwrap(),
        ..rail_cfg()
    };
    let mut rig = Rig::new(cfg, emu_cfg());
    rig.connect();
    rig.rail.move_to(600.0).unwrap();
    rig.run_until(1.0, move_failed).expect("MoveFailed");
    let err = failure(&rig);
    assert!(
        matches!(err, RailError::Rejected { code: 15, .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("exceeds machine travel"), "{err}");
    assert_eq!(rig.rail.state(), RailState::Idle);
    // The empty line that clears grblHAL's latched error was sent and answered.
    assert!(rig.emu.lines_received.iter().any(String::is_empty));
    rig.rail.move_to(3.0).unwrap();
    rig.run_until(10.0, move_done(3.0)).expect("next move");
}

#[test]
fn feed_hold_stops_motion_and_resume_finishes_the_move() {
    let cfg = GrblConfig {
        move_command: MoveCommand::Feed,
        ..rail_cfg()
    };
    let mut rig = Rig::new(cfg, emu_cfg());
    rig.connect();
    rig.rail.move_to(100.0).unwrap();
    rig.run(3.0);
    rig.rail.stop_now();
    rig.run_until(1.0, |e| *e == RailEvent::State(RailState::Hold))
        .expect("Hold");
    let held_at = rig.emu.mpos_mm()[2];
    rig.run(2.0);
    assert_eq!(rig.emu.mpos_mm()[2], held_at, "no motion in hold");
    assert_eq!(rig.rail.state(), RailState::Hold);
    assert!(!rig.has(move_failed), "a held move is not failed");
    rig.rail.resume().unwrap();
    rig.run_until(20.0, move_done(100.0))
        .expect("MoveDone after resume");
    assert!(matches!(rig.rail.resume(), Err(RailError::NotHeld { .. })));
}

#[test]
fn feed_hold_with_acceleration_decelerates_through_hold_1() {
    let cfg = GrblConfig {
        move_command: MoveCommand::Feed,
        ..rail_cfg()
    };
    let emu = EmulatorConfig {
        accel_mm_per_s2: Some(5.0),
        ..emu_cfg()
    };
    let mut rig = Rig::new(cfg, emu);
    rig.connect();
    rig.rail.move_to(100.0).unwrap();
    rig.run(4.0);
    let before = rig.emu.mpos_mm()[2];
    rig.rail.stop_now();
    // 10 mm/s at 5 mm/s²: 2 s and 10 mm to stop.
    rig.run(0.5);
    assert_eq!(rig.emu.state(), EmuState::Hold { stopped: false });
    assert_eq!(rig.rail.state(), RailState::Hold);
    rig.run(2.0);
    assert_eq!(rig.emu.state(), EmuState::Hold { stopped: true });
    let travelled = rig.emu.mpos_mm()[2] - before;
    assert!((9.0..11.0).contains(&travelled), "{travelled}");
    assert_eq!(rig.rail.state(), RailState::Hold);
}

#[test]
fn stop_now_during_a_jog_cancels_it() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    rig.rail.move_to(100.0).unwrap();
    rig.run(2.0);
    rig.rail.stop_now();
    rig.run_until(1.0, move_failed).expect("MoveFailed");
    assert_eq!(failure(&rig), RailError::Cancelled);
    assert!(rig.emu.realtime_received.contains(&0x85));
    assert_eq!(rig.emu.state(), EmuState::Idle);
    let stopped = rig.emu.mpos_mm()[2];
    rig.run(1.0);
    assert_eq!(rig.emu.mpos_mm()[2], stopped);
    assert_eq!(rig.rail.state(), RailState::Idle);
}

#[test]
fn hold_then_reset_flushes_and_leaves_alarm_3() {
    let cfg = GrblConfig {
        move_command: MoveCommand::Feed,
        stop_mode: StopMode::HoldThenReset,
        ..rail_cfg()
    };
    let mut rig = Rig::new(cfg, emu_cfg());
    rig.connect();
    rig.rail.move_to(100.0).unwrap();
    rig.run(2.0);
    rig.rail.stop_now();
    rig.run(2.0);
    assert_eq!(failure(&rig), RailError::Cancelled);
    assert!(rig.sent.contains(&b'!') && rig.sent.contains(&0x18));
    assert!(rig.has(|e| matches!(e, RailEvent::Alarm { code: 3, .. })));
    assert_eq!(rig.rail.state(), RailState::Alarm);
    assert_eq!(rig.emu.state(), EmuState::Alarm);
}

#[test]
fn someone_else_cancelling_the_jog_is_stopped_short() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    rig.rail.move_to(100.0).unwrap();
    rig.run(2.0);
    rig.emu.receive(&[0x85]);
    rig.run_until(1.0, move_failed).expect("MoveFailed");
    assert!(
        matches!(failure(&rig), RailError::StoppedShort { target_mm, position_mm } if target_mm == 100.0 && position_mm < 100.0)
    );
}

#[test]
fn work_coordinates_use_the_cached_wco() {
    // MPos reports; WCO only every few reports: every position event must be MPos − WCO.
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    rig.rail.move_to(50.0).unwrap();
    rig.run_until(20.0, move_done(50.0)).expect("MoveDone");
    assert_eq!(rig.rail.wco_mm(), Some(-500.0));
    assert_eq!(rig.rail.machine_position_mm(), Some(-450.0));
    let positions: Vec<f64> = rig
        .events
        .iter()
        .filter_map(|(_, e)| match e {
            RailEvent::Position { position_mm, .. } => Some(*position_mm),
            _ => None,
        })
        .collect();
    assert!(positions.len() > 20, "{}", positions.len());
    assert!(
        positions.iter().all(|p| (0.0..=50.0).contains(p)),
        "{positions:?}"
    );
    // The offset changes (G10 L2 equivalent): the next report carries it.
    rig.emu.set_wco(&[0.0, 0.0, -400.0]);
    rig.run(0.5);
    assert_eq!(rig.rail.position_mm(), Some(-50.0));
}

#[test]
fn machine_coordinates_from_wpos_reports() {
    // $10=0: WPos reports; the rail works in machine coordinates, MPos = WPos + WCO.
    let cfg = GrblConfig {
        coordinates: Coordinates::Machine,
        limits: TravelLimits::new(-500.0, 0.0).unwrap(),
        ..rail_cfg()
    };
    let emu = EmulatorConfig {
        report_mpos: false,
        ..emu_cfg()
    };
    let mut rig = Rig::new(cfg, emu);
    rig.connect();
    assert_eq!(rig.rail.position_mm(), Some(-500.0));
    rig.rail.move_to(-480.0).unwrap();
    rig.run_until(10.0, move_done(-480.0)).expect("MoveDone");
    assert!(
        rig.emu
            .lines_received
            .contains(&"$J=G53G90G21Z-480.000F600.000".to_owned())
    );
    assert!((rig.emu.mpos_mm()[2] + 480.0).abs() < POS_TOL_MM);
}

#[test]
fn garbage_on_the_line_is_tolerated() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    rig.rail.move_to(20.0).unwrap();
    rig.run(0.5);
    rig.emu.inject_output(
        b"\xff\xfe\x00garbage\r\n<Idle|MPos:zz>\r\n[MSG:hello]\r\nGrbl!\r\n<Run|MPo",
    );
    rig.run(0.05);
    rig.emu.inject_output(b"\r\n\x1b[2J");
    rig.run_until(20.0, move_done(20.0))
        .expect("MoveDone despite garbage");
    assert!(
        rig.rail.unrecognized_lines >= 3,
        "{}",
        rig.rail.unrecognized_lines
    );
    assert!(rig.has(|e| *e == RailEvent::Message("hello".into())));
    assert!(rig.errors().is_empty(), "{:?}", rig.errors());
}

#[test]
fn unplugged_mid_move_is_detected_as_a_disconnect() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    rig.rail.move_to(100.0).unwrap();
    rig.run(2.0);
    let t0 = rig.now_s;
    rig.emu.unplug();
    let t = rig
        .run_until(5.0, |e| {
            matches!(e, RailEvent::Error(RailError::NoStatus { .. }))
        })
        .expect("NoStatus");
    assert!(t - t0 < 2.5, "detected after {} s", t - t0);
    assert_eq!(failure(&rig), RailError::Disconnected);
    assert_eq!(rig.rail.state(), RailState::Disconnected);
    assert_eq!(rig.rail.move_to(5.0).unwrap_err(), RailError::NotConnected);
}

#[test]
fn port_closed_by_the_caller() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    rig.rail.move_to(100.0).unwrap();
    rig.run(1.0);
    rig.rail.disconnect();
    rig.step();
    assert_eq!(failure(&rig), RailError::Disconnected);
    assert_eq!(rig.rail.state(), RailState::Disconnected);
}

#[test]
fn homing_enabled_starts_locked_and_single_axis_homing_unlocks() {
    let cfg = GrblConfig {
        homing: HomingCycle::Axis(Axis::Z),
        ..rail_cfg()
    };
    let emu = EmulatorConfig {
        homing_enabled: true,
        // Longer than the silence timeout: `?` goes unanswered while homing.
        homing_time_s: 4.0,
        ..emu_cfg()
    };
    let mut rig = Rig::new(cfg, emu);
    rig.connect();
    assert_eq!(rig.rail.state(), RailState::Alarm);
    assert_eq!(rig.rail.move_to(10.0).unwrap_err(), RailError::Locked);
    assert!(
        rig.rail
            .move_to(10.0)
            .unwrap_err()
            .to_string()
            .contains("home ($H)")
    );
    rig.rail.home().unwrap();
    rig.run(0.5);
    assert_eq!(rig.rail.state(), RailState::Homing);
    rig.run_until(6.0, |e| *e == RailEvent::Homed)
        .expect("Homed");
    rig.run(0.5);
    assert_eq!(rig.rail.state(), RailState::Idle);
    assert!(rig.emu.lines_received.contains(&"$HZ".to_owned()));
    assert_eq!(rig.rail.machine_position_mm(), Some(-1.0));
    assert!(rig.errors().is_empty(), "{:?}", rig.errors());
    // Work zero is at MPos -500: the rail is now at 499 mm, beyond its own 400 mm limit.
    assert_eq!(rig.rail.position_mm(), Some(499.0));
    rig.rail.move_to(400.0).unwrap();
    rig.run_until(20.0, move_done(400.0)).expect("MoveDone");
}

#[test]
fn homing_failure_is_alarm_9_and_state_alarm() {
    let emu = EmulatorConfig {
        homing_enabled: true,
        homing_time_s: 1.0,
        ..emu_cfg()
    };
    let mut rig = Rig::new(rail_cfg(), emu);
    rig.connect();
    rig.emu.inject_homing_failure(9);
    rig.rail.home().unwrap();
    rig.run(3.0);
    assert!(rig.has(
        |e| matches!(e, RailEvent::Alarm { code: 9, message } if message.starts_with("homing fail"))
    ));
    assert!(!rig.has(|e| *e == RailEvent::Homed));
    assert_eq!(rig.rail.state(), RailState::Alarm);
    assert!(
        rig.errors().is_empty(),
        "the self-reset after ALARM:9 is expected: {:?}",
        rig.errors()
    );
}

#[test]
fn homing_disabled_is_rejected_with_error_5() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    rig.rail.home().unwrap();
    rig.run(0.5);
    let errs = rig.errors();
    assert!(
        matches!(&errs[..], [RailError::Rejected { code: 5, .. }]),
        "{errs:?}"
    );
    assert_eq!(rig.rail.state(), RailState::Idle);
}

#[test]
fn gcode_locked_error_9_has_the_unlock_hint() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    rig.emu.inject_error_next_line(9);
    rig.rail.move_to(10.0).unwrap();
    rig.run(0.5);
    let err = failure(&rig);
    assert!(
        err.to_string().contains("unlock ($X) or home ($H)"),
        "{err}"
    );
}

#[test]
fn a_stalled_move_times_out() {
    // GRBL caps the feed at its max rate: the move takes 10x longer than planned.
    let cfg = GrblConfig {
        move_command: MoveCommand::Feed,
        move_timeout_margin_s: 2.0,
        ..rail_cfg()
    };
    let emu = EmulatorConfig {
        max_rate_mm_per_min: 60.0,
        ..emu_cfg()
    };
    let mut rig = Rig::new(cfg, emu);
    rig.connect();
    let t0 = rig.now_s;
    rig.rail.move_to(20.0).unwrap();
    let t = rig.run_until(30.0, move_failed).expect("MoveFailed") - t0;
    assert!(matches!(failure(&rig), RailError::MoveTimeout { .. }));
    // 20 mm at 600 mm/min = 2 s, × 1.5 + 2 s margin = 5 s.
    assert!((5.0..5.5).contains(&t), "{t}");
}

#[test]
fn reset_while_moving_reports_alarm_3_not_an_unexpected_reset() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    rig.rail.move_to(100.0).unwrap();
    rig.run(1.0);
    // Someone else's Ctrl-X.
    rig.emu.receive(&[0x18]);
    rig.run(1.5);
    assert!(matches!(failure(&rig), RailError::Alarm { code: 3, .. }));
    assert_eq!(rig.rail.state(), RailState::Alarm);
    assert!(rig.errors().is_empty(), "{:?}", rig.errors());
}

#[test]
fn an_unasked_reset_when_idle_is_reported() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    rig.emu.receive(&[0x18]);
    rig.run(0.5);
    assert_eq!(rig.errors(), [RailError::UnexpectedReset]);
    assert_eq!(rig.rail.state(), RailState::Idle);
}

#[test]
fn status_polling_rate_follows_the_config() {
    let cfg = GrblConfig {
        status_interval_s: 0.1,
        ..rail_cfg()
    };
    let mut rig = Rig::new(cfg, emu_cfg());
    rig.connect();
    let before = rig.sent.iter().filter(|&&b| b == b'?').count();
    rig.run(2.0);
    let polls = rig.sent.iter().filter(|&&b| b == b'?').count() - before;
    assert!((19..=21).contains(&polls), "{polls} polls in 2 s at 10 Hz");
    assert!(!rig.sent_text().contains("\r\n"), "lines end in \\n only");
}

#[test]
fn state_events_are_emitted_once_per_change() {
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.connect();
    rig.rail.move_to(10.0).unwrap();
    rig.run_until(10.0, move_done(10.0)).expect("MoveDone");
    rig.run(0.5);
    let states: Vec<RailState> = rig
        .events
        .iter()
        .filter_map(|(_, e)| match e {
            RailEvent::State(s) => Some(*s),
            _ => None,
        })
        .collect();
    assert_eq!(
        states,
        [
            RailState::Connecting,
            RailState::Idle,
            RailState::Moving,
            RailState::Idle
        ]
    );
}

#[test]
fn invalid_configs_are_refused() {
    let bad = GrblConfig {
        feed_mm_per_min: 0.0,
        ..GrblConfig::default()
    };
    assert!(
        matches!(GrblRail::new(bad), Err(RailError::InvalidConfig(m)) if m.contains("feed_mm_per_min"))
    );
    let bad = GrblConfig {
        limits: TravelLimits {
            min_mm: 5.0,
            max_mm: 1.0,
        },
        ..GrblConfig::default()
    };
    assert!(matches!(
        GrblRail::new(bad),
        Err(RailError::InvalidLimits { .. })
    ));
    assert!(TravelLimits::new(0.0, f64::NAN).is_err());
}

#[test]
fn rail_logic_is_object_safe_for_both_rails() {
    let grbl: Box<dyn RailLogic> = Box::new(GrblRail::new(rail_cfg()).unwrap());
    let manual: Box<dyn RailLogic> = Box::new(railcal::device::rail::ManualRail::new(
        TravelLimits::new(0.0, 10.0).unwrap(),
    ));
    assert_eq!(grbl.state(), RailState::Disconnected);
    assert_eq!(manual.state(), RailState::Idle);
    fn assert_send<T: Send>() {}
    assert_send::<GrblRail>();
    assert_send::<GrblEmulator>();
    assert_send::<RailEvent>();
}

#[test]
fn settings_are_read_at_connect_and_inch_reports_are_converted() {
    let emu = EmulatorConfig {
        report_inches: true,
        ..emu_cfg()
    };
    let mut rig = Rig::new(rail_cfg(), emu);
    rig.connect();
    assert!(rig.emu.lines_received.contains(&"$$".to_owned()));
    assert!(rig.rail.reports_inches());
    assert_eq!(rig.rail.settings().get("20").map(String::as_str), Some("1"));
    assert_eq!(
        rig.rail.settings().get("132").map(String::as_str),
        Some("500.000")
    );
    let wco = rig.rail.wco_mm().unwrap();
    // 4-decimal inch reports resolve 0.00005 in = 0.00127 mm.
    assert!((wco + 500.0).abs() < INCH_REPORT_TOL_MM, "{wco}");
    rig.rail.move_to(123.4).unwrap();
    rig.run_until(20.0, move_done(123.4))
        .expect("MoveDone with inch reports");
    let p = rig.rail.position_mm().unwrap();
    // WPos = MPos − WCO: two roundings.
    assert!((p - 123.4).abs() < 2.0 * INCH_REPORT_TOL_MM, "{p}");
}

#[test]
fn a_rejected_settings_dump_is_not_an_error() {
    // FluidNC has few numeric settings: `$$` may be refused.
    let mut rig = Rig::new(rail_cfg(), emu_cfg());
    rig.emu.advance(0.5);
    rig.emu.take_output();
    rig.emu.inject_error_next_line(3);
    rig.connect();
    assert_eq!(rig.rail.state(), RailState::Idle);
    assert!(rig.rail.settings().is_empty());
    assert!(rig.errors().is_empty(), "{:?}", rig.errors());
    let cfg = GrblConfig {
        read_settings: false,
        ..rail_cfg()
    };
    let mut rig = Rig::new(cfg, emu_cfg());
    rig.connect();
    assert_eq!(rig.rail.state(), RailState::Idle);
    assert!(
        rig.emu.lines_received.is_empty(),
        "{:?}",
        rig.emu.lines_received
    );
}

#[test]
fn stop_now_during_homing_soft_resets() {
    let emu = EmulatorConfig {
        homing_enabled: true,
        homing_time_s: 5.0,
        ..emu_cfg()
    };
    let mut rig = Rig::new(rail_cfg(), emu);
    rig.connect();
    rig.rail.home().unwrap();
    rig.run(1.0);
    rig.rail.stop_now();
    rig.run(1.5);
    assert!(rig.sent.contains(&0x18));
    assert!(rig.has(|e| matches!(e, RailEvent::Alarm { code: 6, .. })));
    assert!(!rig.has(|e| *e == RailEvent::Homed));
    assert_eq!(rig.rail.state(), RailState::Alarm);
    assert_eq!(rig.emu.state(), EmuState::Alarm);
}

/// The emulator's `Z` machine position in a status report line, mm.
fn status_z_mm(line: &str) -> Option<f64> {
    let pos = line.split('|').find_map(|f| f.strip_prefix("MPos:"))?;
    pos.split(',').nth(2)?.parse().ok()
}

#[test]
fn a_jog_moves_at_its_feed_with_the_set_acceleration() {
    let mut emu = GrblEmulator::new(EmulatorConfig::default());
    emu.advance(0.2);
    emu.take_output();
    // $120 = 200 mm/s², then a 30 mm jog at 1200 mm/min = 20 mm/s.
    emu.receive(b"$120=200\n$$\n");
    let settings = String::from_utf8(emu.take_output()).unwrap();
    assert!(settings.contains("$122=200.000"), "{settings}");
    assert!(settings.contains("$112=3000.000"), "{settings}");
    emu.receive(b"$J=G90G21Z30F1200\n");
    emu.take_output();
    // Poll `?` every 10 ms: the reports show the moving position.
    let mut track = Vec::new();
    for k in 1..=200 {
        emu.advance(0.01);
        emu.receive(b"?");
        let out = String::from_utf8(emu.take_output()).unwrap();
        if let Some(z) = out.lines().find_map(status_z_mm) {
            track.push((f64::from(k) * 0.01, z));
        }
    }
    assert_eq!(track.len(), 200);
    let at = |t: f64| track.iter().find(|(s, _)| (s - t).abs() < 1e-9).unwrap().1;
    // Ramp: ½·a·t² = 0.25 mm after 0.05 s; cruise at 20 mm/s; arrival at
    // D/v + v/a = 1.6 s (to the 1 ms integration step and 10 ms polls).
    assert!((at(0.05) - 0.25).abs() < 0.01, "{}", at(0.05));
    let cruise = (at(1.2) - at(0.4)) / 0.8;
    assert!((cruise - 20.0).abs() < 0.01, "{cruise} mm/s");
    assert!(
        at(1.58) < 30.0 && at(1.62) == 30.0,
        "{} {}",
        at(1.58),
        at(1.62)
    );
    assert!(track.windows(2).all(|w| w[1].1 >= w[0].1));
    // A zero or negative acceleration is refused.
    emu.receive(b"$120=0\n");
    assert_eq!(String::from_utf8(emu.take_output()).unwrap(), "error:4\r\n");
}

#[test]
fn a_sweep_reports_the_moving_position_at_least_ten_times_a_second() {
    let emu = EmulatorConfig {
        accel_mm_per_s2: Some(200.0),
        ..emu_cfg()
    };
    let mut rig = Rig::new(rail_cfg(), emu);
    rig.connect();
    let t0 = rig.now_s;
    let start = rig.events.len();
    // 100 mm at 1200 mm/min = 20 mm/s: 5 s + 0.1 s of ramps.
    rig.rail.sweep_to(100.0, 1200.0).unwrap();
    let done = rig.run_until(10.0, move_done(100.0)).expect("MoveDone");
    assert!((done - t0 - 5.1).abs() < 0.15, "took {}", done - t0);
    let track: Vec<(f64, f64)> = rig.events[start..]
        .iter()
        .filter_map(|(_, e)| e.stamped_position())
        .collect();
    let rate = track.len() as f64 / (done - t0);
    assert!(rate >= 15.0, "{rate} reports/s");
    assert!(
        track
            .windows(2)
            .all(|w| w[1].0 > w[0].0 && w[1].1 >= w[0].1)
    );
    // In the cruise the reports advance at the feed.
    let cruise: Vec<&(f64, f64)> = track
        .iter()
        .filter(|(s, _)| *s > t0 + 1.0 && *s < t0 + 4.0)
        .collect();
    let (first, last) = (cruise[0], cruise[cruise.len() - 1]);
    let speed = (last.1 - first.1) / (last.0 - first.0);
    assert!((speed - 20.0).abs() < 0.2, "{speed} mm/s");
    assert!(cruise.windows(2).all(|w| w[1].1 > w[0].1));
}
