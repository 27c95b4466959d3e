//! GRBL protocol properties: line splitting does not depend on how bytes are chunked, the
//! parser, controller and emulator never panic on arbitrary input, and the controller
//! reaches the same events whether fed whole or byte by byte.

#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use railcal::device::rail::grbl::{self, GrblCommand, GrblLine, LineSplitter};
use railcal::device::rail::{
    Axis, Coordinates, EmulatorConfig, GrblConfig, GrblEmulator, GrblRail, RailEvent, RailLogic,
    RailState,
};

/// What GRBL 1.1h prints in a session: power-up in alarm, unlock, a jog, reports, an error,
/// settings, a soft-limit alarm and the reset after it.
const TRANSCRIPT: &[u8] = b"Grbl 1.1h ['$' for help]\r\n\
[MSG:'$H'|'$X' to unlock]\r\n\
<Alarm|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,-50.000>\r\n\
[MSG:Caution: Unlocked]\r\nok\r\n\
<Idle|MPos:0.000,0.000,0.000|FS:0,0|Ov:100,100,100>\r\n\
ok\r\n<Jog|MPos:0.000,0.000,-10.000|FS:600,0>\r\n\
<Idle|MPos:0.000,0.000,-20.000|FS:0,0|Pn:Z>\r\n\
error:15\r\n$130=200.000\r\n$10=1\r\nok\r\n\
[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]\r\n\
ALARM:2\r\n[MSG:Reset to continue]\r\nok\r\nGrbl 1.1h ['$' for help]\r\n";

fn split_all(chunks: &[&[u8]]) -> (Vec<String>, u64) {
    let mut s = LineSplitter::new();
    let mut lines = Vec::new();
    for c in chunks {
        s.push(c, &mut lines);
    }
    (lines, s.bytes_dropped)
}

#[test]
fn transcript_parses_to_the_expected_kinds() {
    let (lines, dropped) = split_all(&[TRANSCRIPT]);
    assert_eq!(dropped, 0);
    let kinds: Vec<&str> = lines
        .iter()
        .map(|l| match grbl::parse_line(l) {
            GrblLine::Ok => "ok",
            GrblLine::Error(_) => "error",
            GrblLine::Alarm(_) => "alarm",
            GrblLine::Banner(_) => "banner",
            GrblLine::Status(_) => "status",
            GrblLine::Message(_) => "msg",
            GrblLine::Feedback { .. } => "feedback",
            GrblLine::Setting { .. } => "setting",
            GrblLine::StartupLine(_) => "startup",
            GrblLine::Unrecognized(_) => "?",
        })
        .collect();
    assert_eq!(
        kinds,
        [
            "banner", "msg", "status", "msg", "ok", "status", "ok", "status", "status", "error",
            "setting", "setting", "ok", "feedback", "alarm", "msg", "ok", "banner"
        ]
    );
}

#[test]
fn encoder_literal_bytes() {
    let mut out = Vec::new();
    for cmd in [
        GrblCommand::SoftReset,
        GrblCommand::Unlock,
        GrblCommand::StatusQuery,
        GrblCommand::JogTo {
            axis: Axis::Z,
            target_mm: 150.25,
            feed_mm_per_min: 800.0,
            coordinates: Coordinates::Work,
        },
        GrblCommand::FeedHold,
        GrblCommand::CycleStart,
        GrblCommand::JogCancel,
    ] {
        grbl::encode(&cmd, &mut out);
    }
    assert_eq!(out, b"\x18$X\n?$J=G90 G21 Z150.250 F800.000\n!~\x85");
    let longest = grbl::line_text(&GrblCommand::MoveTo {
        axis: Axis::A,
        target_mm: -999_999.999,
        feed_mm_per_min: 999_999.999,
        coordinates: Coordinates::Machine,
    })
    .unwrap();
    assert!(longest.len() <= grbl::MAX_SENT_LINE, "{longest}");
}

proptest! {
    #[test]
    fn chunking_does_not_change_the_lines(cuts in proptest::collection::vec(0..TRANSCRIPT.len(), 0..20)) {
        let mut cuts = cuts;
        cuts.sort_unstable();
        cuts.dedup();
        let mut chunks = Vec::new();
        let mut last = 0;
        for c in cuts {
            chunks.push(&TRANSCRIPT[last..c]);
            last = c;
        }
        chunks.push(&TRANSCRIPT[last..]);
        let whole = split_all(&[TRANSCRIPT]);
        prop_assert_eq!(split_all(&chunks), whole.clone());
        let bytewise: Vec<&[u8]> = TRANSCRIPT.chunks(1).collect();
        prop_assert_eq!(split_all(&bytewise), whole);
    }

    #[test]
    fn parse_line_never_panics(s in "\\PC{0,120}", t in "[<>|:,.0-9A-Za-z\\[\\]$=-]{0,60}") {
        let _ = grbl::parse_line(&s);
        let _ = grbl::parse_line(&t);
        let _ = grbl::parse_line(&format!("<{t}>"));
        let _ = grbl::parse_line(&format!("<Idle|MPos:{t}>"));
    }

    #[test]
    fn controller_survives_arbitrary_bytes(
        noise in proptest::collection::vec(any::<u8>(), 0..400),
        times in proptest::collection::vec(0.0f64..0.5, 1..8),
    ) {
        let mut rail = GrblRail::new(GrblConfig::default()).unwrap();
        rail.connect();
        let mut now = 0.0;
        rail.poll(now);
        rail.on_bytes(b"Grbl 1.1h ['$' for help]\r\n<Idle|MPos:0,0,0|WCO:0,0,0>\r\n", now);
        let chunk = noise.len() / times.len() + 1;
        for (bytes, dt) in noise.chunks(chunk).zip(&times) {
            now += dt;
            rail.on_bytes(bytes, now);
            rail.poll(now);
            rail.move_to(10.0).ok(); // refused or accepted, never a panic
            while let Some(ev) = rail.next_event() {
                if let RailEvent::Position { position_mm, .. } = ev {
                    prop_assert!(position_mm.is_finite());
                }
            }
        }
    }

    #[test]
    fn emulator_survives_arbitrary_host_bytes(
        noise in proptest::collection::vec(any::<u8>(), 0..400),
    ) {
        let mut emu = GrblEmulator::new(EmulatorConfig { soft_limits: true, ..EmulatorConfig::default() });
        emu.advance(0.2);
        emu.receive(&noise);
        emu.advance(1.0);
        emu.receive(b"\n$J=G91Z-5F600\nG1Z-1F100\n?");
        emu.advance(1.0);
        let out = emu.take_output();
        prop_assert!(!out.is_empty());
        prop_assert!(emu.mpos_mm().iter().all(|p| p.is_finite()));
    }
}

/// Runs a connect + move against the emulator, feeding the controller through `feed`.
fn scripted_events(bytewise: bool) -> Vec<RailEvent> {
    let mut rail = GrblRail::new(GrblConfig::default()).unwrap();
    let mut emu = GrblEmulator::new(EmulatorConfig::default());
    rail.connect();
    let mut events = Vec::new();
    let mut now = 0.0;
    let mut asked = false;
    for _ in 0..3000 {
        now += 0.01;
        emu.advance(0.01);
        let out = emu.take_output();
        if bytewise {
            for b in &out {
                rail.on_bytes(std::slice::from_ref(b), now);
            }
        } else {
            rail.on_bytes(&out, now);
        }
        emu.receive(&rail.poll(now));
        while let Some(ev) = rail.next_event() {
            events.push(ev);
        }
        if !asked && rail.state() == RailState::Idle {
            rail.move_to(30.0).unwrap();
            asked = true;
        }
    }
    events
}

#[test]
fn whole_and_bytewise_feeding_give_the_same_events() {
    let whole = scripted_events(false);
    assert!(
        whole
            .iter()
            .any(|e| matches!(e, RailEvent::MoveDone { target_mm, .. } if *target_mm == 30.0)),
        "{whole:?}"
    );
    assert_eq!(scripted_events(true), whole);
}
