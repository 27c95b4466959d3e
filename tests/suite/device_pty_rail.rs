//! `railcal rail` over a pseudo-terminal against the GRBL emulator thread: status, moves,
//! jogs, an alarm mid-move, unplugging mid-move, refusals.
#![allow(clippy::unwrap_used)]

use crate::common::pty;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use railcal::device::rail::grbl_emulator::EmuState;
use railcal::device::rail::{EmulatorConfig, GrblEmulator};

use crate::common::cli::railcal;

fn rail(path: &str, tail: &[&str]) -> (i32, String, String) {
    let spec = format!("grbl:{path}");
    let mut args = vec!["rail", "--rail", spec.as_str(), "--feed", "3000"];
    args.extend_from_slice(tail);
    railcal(&args)
}

#[test]
fn status_move_and_jog_over_a_pty() {
    let emu = pty::grbl(
        "emu-grbl",
        GrblEmulator::new(EmulatorConfig::default()),
        |_| true,
    );
    let (code, out, err) = rail(&emu.path, &["status"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("idle"), "{out}");
    assert!(out.contains("Z at 0.000 mm"), "{out}");
    let t = Instant::now();
    let (code, out, err) = rail(&emu.path, &["move", "5"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("moved, Z at 5.000 mm"), "{out}");
    // 5 mm at 3000 mm/min takes 0.1 s: the command waited for the motion.
    assert!(t.elapsed() >= Duration::from_millis(100));
    let (code, out, err) = rail(&emu.path, &["jog", "-2"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("Z at 3.000 mm"), "{out}");
    let (code, out, _) = rail(&emu.path, &["status"]);
    assert_eq!(code, 0);
    assert!(out.contains("Z at 3.000 mm"), "{out}");
}

#[test]
fn an_alarm_mid_move_is_a_clear_error_exit_1() {
    let tripped = Arc::new(AtomicBool::new(false));
    let t2 = Arc::clone(&tripped);
    let emu = pty::grbl(
        "emu-grbl-alarm",
        GrblEmulator::new(EmulatorConfig::default()),
        move |e| {
            // The limit switch trips 2 mm into the move.
            if !t2.load(Ordering::SeqCst)
                && matches!(e.state(), EmuState::Jog | EmuState::Run)
                && e.mpos_mm()[2] > 2.0
            {
                e.trigger_hard_limit();
                t2.store(true, Ordering::SeqCst);
            }
            true
        },
    );
    let (code, out, err) = rail(&emu.path, &["move", "20"]);
    assert!(tripped.load(Ordering::SeqCst));
    assert_eq!(code, 1, "{out}{err}");
    assert!(err.contains("ALARM:1"), "{err}");
    assert!(err.contains("hard limit"), "{err}");
    assert!(err.contains(&emu.path), "{err}");
}

#[test]
fn unplugging_mid_move_is_a_disconnect_exit_2() {
    let emu = pty::grbl(
        "emu-grbl-unplug",
        GrblEmulator::new(EmulatorConfig::default()),
        // Pull the cable 3 mm into the move.
        |e| !(matches!(e.state(), EmuState::Jog | EmuState::Run) && e.mpos_mm()[2] > 3.0),
    );
    let t = Instant::now();
    let (code, _, err) = rail(&emu.path, &["move", "50"]);
    assert_eq!(code, 2, "{err}");
    assert!(t.elapsed() < Duration::from_secs(8));
    assert!(err.contains("disconnected"), "{err}");
    assert!(err.contains(&emu.path), "{err}");
}

#[test]
fn refusals_happen_before_anything_is_sent() {
    // Out of travel: refused before the port is opened (this one does not exist).
    let (code, _, err) = railcal(&[
        "rail",
        "--rail",
        "grbl:/dev/railcal-none",
        "--max-mm",
        "100",
        "move",
        "150",
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("outside the travel limits"), "{err}");
    // A jog that would leave the travel: refused after reading the position, nothing moves.
    let emu = pty::grbl(
        "emu-grbl-jog",
        GrblEmulator::new(EmulatorConfig::default()),
        |_| true,
    );
    let (code, _, err) = rail(&emu.path, &["--min-mm", "0", "jog", "-5"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("outside the travel limits"), "{err}");
    let (_, out, _) = rail(&emu.path, &["status"]);
    assert!(out.contains("Z at 0.000 mm"), "{out}");
    // Missing port.
    let (code, _, err) = railcal(&["rail", "--rail", "grbl:/dev/railcal-none", "status"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("no such serial port: /dev/railcal-none"),
        "{err}"
    );
}

#[test]
fn a_locked_controller_reports_alarm_state_and_refuses_moves() {
    let cfg = EmulatorConfig {
        homing_enabled: true,
        ..EmulatorConfig::default()
    };
    let emu = pty::grbl("emu-grbl-locked", GrblEmulator::new(cfg), |_| true);
    let (code, out, err) = rail(&emu.path, &["status"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("alarm"), "{out}");
    let (code, _, err) = rail(&emu.path, &["move", "5"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("alarm") || err.contains("unlock"), "{err}");
}

#[test]
fn work_coordinates_wait_for_the_offset() {
    let cfg = EmulatorConfig {
        wco_mm: vec![0.0, 0.0, -10.0],
        ..EmulatorConfig::default()
    };
    let emu = pty::grbl("emu-grbl-wco", GrblEmulator::new(cfg), |_| true);
    // Machine 0 is work 10 with WCO −10 (WPos = MPos − WCO).
    let (code, out, err) = rail(&emu.path, &["--coordinates", "work", "status"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("Z at 10.000 mm (machine 0.000 mm)"), "{out}");
    let (code, out, err) = rail(&emu.path, &["--coordinates", "work", "move", "12"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("Z at 12.000 mm"), "{out}");
    let (_, out, _) = rail(&emu.path, &["status"]);
    assert!(out.contains("Z at 2.000 mm"), "{out}");
}

#[test]
fn rail_handle_over_a_pty_moves_through_grbl_link() {
    use railcal::device::clock::Clock;
    use railcal::device::port::SerialLink;
    use railcal::device::rail::{GrblConfig, GrblRail, RailEvent, TravelLimits};
    use railcal::device::rail_driver::{GrblLink, RailCommand, RailHandle, RailHandleEvent};
    use railcal::device::source::no_waker;
    let emu = pty::grbl(
        "emu-grbl-handle",
        GrblEmulator::new(EmulatorConfig::default()),
        |_| true,
    );
    let link = SerialLink::open(&emu.path, 115_200).unwrap();
    let cfg = GrblConfig {
        feed_mm_per_min: 3000.0,
        limits: TravelLimits::new(0.0, 100.0).unwrap(),
        coordinates: railcal::device::rail::Coordinates::Machine,
        ..GrblConfig::default()
    };
    let device = GrblLink::new(GrblRail::new(cfg).unwrap(), link, Clock::real());
    let handle = RailHandle::spawn(device, no_waker()).unwrap();
    let t = Instant::now();
    let mut sent = false;
    loop {
        assert!(t.elapsed() < Duration::from_secs(10), "no MoveDone");
        if !sent && handle.status().state == railcal::device::rail::RailState::Idle {
            handle.send(RailCommand::MoveTo(4.0)).unwrap();
            sent = true;
        }
        match handle.recv_timeout(Duration::from_millis(50)) {
            Ok(RailHandleEvent::Rail(RailEvent::MoveDone { position_mm, .. })) => {
                assert!((position_mm - 4.0).abs() < 0.01, "{position_mm}");
                break;
            }
            Ok(RailHandleEvent::Disconnected(why)) => panic!("{why}"),
            Ok(RailHandleEvent::Refused { error, .. }) => panic!("{error}"),
            _ => {}
        }
    }
}

#[test]
fn homing_a_locked_controller_over_a_pty() {
    let cfg = EmulatorConfig {
        homing_enabled: true,
        homing_time_s: 0.2,
        ..EmulatorConfig::default()
    };
    let emu = pty::grbl("emu-grbl-home", GrblEmulator::new(cfg), |_| true);
    let (code, out, err) = rail(&emu.path, &["--min-mm", "-100", "home"]);
    assert_eq!(code, 0, "{err}");
    // Homing toward + leaves the axis at −pull-off in machine coordinates.
    assert!(out.contains("homed, Z at -1.000 mm"), "{out}");
    let (code, out, err) = rail(&emu.path, &["--min-mm", "-100", "move", "-10"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("Z at -10.000 mm"), "{out}");
}

#[test]
fn a_grbl_sweep_over_a_pty_reports_the_moving_position() {
    use railcal::device::clock::Clock;
    use railcal::device::port::SerialLink;
    use railcal::device::rail::{GrblConfig, GrblRail, RailEvent, RailLogic, RailState};
    use railcal::device::rail_driver::{GrblLink, RailDevice};

    let emu = pty::grbl(
        "emu-grbl-sweep",
        GrblEmulator::new(EmulatorConfig {
            accel_mm_per_s2: Some(500.0),
            ..EmulatorConfig::default()
        }),
        |_| true,
    );
    let clock = Clock::real();
    let link = SerialLink::open(&emu.path, 115_200).unwrap();
    let mut rail = GrblLink::new(GrblRail::new(GrblConfig::default()).unwrap(), link, clock);
    let pump_until =
        |rail: &mut GrblLink<SerialLink>, secs: f64, done: &dyn Fn(&RailEvent) -> bool| {
            let t = Instant::now();
            let mut seen = Vec::new();
            while t.elapsed().as_secs_f64() < secs {
                rail.pump(Duration::from_millis(5)).unwrap();
                while let Some(ev) = rail.next_event() {
                    let stop = done(&ev);
                    seen.push(ev);
                    if stop {
                        return (true, seen);
                    }
                }
            }
            (false, seen)
        };
    let (idle, _) = pump_until(&mut rail, 5.0, &|e| {
        matches!(e, RailEvent::State(RailState::Idle))
    });
    assert!(idle, "the emulator did not connect");
    // 15 mm at 600 mm/min = 10 mm/s: 1.5 s and two 0.02 s ramps.
    let t0 = clock.now_s();
    rail.sweep_to(15.0, 600.0).unwrap();
    let (done, seen) = pump_until(&mut rail, 5.0, &|e| matches!(e, RailEvent::MoveDone { .. }));
    assert!(done, "no MoveDone: {seen:?}");
    let track: Vec<(f64, f64)> = seen
        .iter()
        .filter_map(RailEvent::stamped_position)
        .collect();
    let moving: Vec<&(f64, f64)> = track
        .iter()
        .filter(|(_, x)| *x > 0.0 && *x < 15.0)
        .collect();
    // Stamped on receipt, at the sweep's poll rate (20 Hz; at least 10 Hz).
    let span = track.last().unwrap().0 - t0;
    let rate = track.len() as f64 / span;
    assert!(rate >= 10.0, "{rate} reports/s over {span} s");
    assert!(moving.len() >= 10, "{} reports while moving", moving.len());
    // Stamps strictly increase; positions never go back (two queries answered before the
    // emulator's thread advanced its clock, on a loaded machine, read the same position).
    assert!(
        moving
            .windows(2)
            .all(|w| w[1].1 >= w[0].1 && w[1].0 > w[0].0),
        "{moving:?}"
    );
    let (a, b) = (moving[0], moving[moving.len() - 1]);
    let speed = (b.1 - a.1) / (b.0 - a.0);
    assert!((speed - 10.0).abs() < 1.5, "{speed} mm/s");
}
