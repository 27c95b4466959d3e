//! RPLIDAR protocol: vendor/worked-example vectors, state transitions, resync after
//! corruption, split invariance, emulator round trips, the start sequence, and the
//! issue's robustness targets.
//!
//! The 10^6-input no-panic run is `#[ignore]`d; run it with
//! `cargo test --release --test suite lidar_rplidar:: -- --ignored fuzz_one_million_inputs --nocapture`.
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use railcal::device::lidar::LidarSample;
use railcal::device::lidar::rplidar::decoder::DecodeError;
use railcal::device::lidar::rplidar::driver::StartError;
use railcal::device::lidar::rplidar::{
    Action, AnswerType, Descriptor, Event, Health, HealthStatus, Measurement, MotorControl,
    NodeError, Request, RevolutionBuilder, RplidarDecoder, RplidarDriver, RplidarEmulator,
    ScanMode, ScanNode, SendMode,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

/// adamgreen/Ferdinand14 `rplidar/firmware/main.cpp` (protocols.md §3.6, §6): a scripted
/// RPLIDAR session. Info answer.
const FERDINAND_INFO: [u8; 27] = [
    0xA5, 0x5A, 0x14, 0x00, 0x00, 0x00, 0x04, 0x12, 0x34, 0x56, 0x78, 0x9a, 0xbc, 0xde, 0xf0, 0x12,
    0x34, 0x56, 0x78, 0x9a, 0xbc, 0xde, 0xf0, 0x12, 0x34, 0x56, 0x78,
];
/// Same source: health answer (status 0, error code bytes 12 34).
const FERDINAND_HEALTH: [u8; 10] = [0xA5, 0x5A, 0x03, 0x00, 0x00, 0x00, 0x06, 0x00, 0x12, 0x34];
/// Same source: the SCAN descriptor.
const SCAN_DESCRIPTOR: [u8; 7] = [0xA5, 0x5A, 0x05, 0x00, 0x00, 0x40, 0x81];
/// Same source: the 49 standard nodes that follow.
const FERDINAND_NODES: [[u8; 5]; 49] = [
    [0x3D, 0x19, 0x9C, 0x7B, 0x05],
    [0x42, 0xBB, 0x9C, 0x83, 0x05],
    [0x3A, 0x2B, 0x9D, 0x8B, 0x05],
    [0x36, 0xA1, 0x9D, 0x91, 0x05],
    [0x3E, 0x53, 0x9E, 0x99, 0x05],
    [0x36, 0x9B, 0x9E, 0xA2, 0x05],
    [0x42, 0x1B, 0x9F, 0xAE, 0x05],
    [0x3E, 0xCD, 0x9F, 0xBE, 0x05],
    [0x36, 0x49, 0xA0, 0xCA, 0x05],
    [0x3A, 0xBF, 0xA0, 0xDE, 0x05],
    [0x36, 0x19, 0xA1, 0xFA, 0x05],
    [0x3A, 0x99, 0xA1, 0x13, 0x06],
    [0x32, 0x3F, 0xA2, 0x33, 0x06],
    [0x2E, 0xB3, 0xA2, 0x6A, 0x06],
    [0x2E, 0x1B, 0xA3, 0x9A, 0x06],
    [0x26, 0x85, 0xA3, 0xFA, 0x06],
    [0x36, 0xE7, 0xA3, 0x69, 0x07],
    [0x52, 0x75, 0xA4, 0x4B, 0x07],
    [0x52, 0x17, 0xA5, 0x2A, 0x07],
    [0x52, 0xA7, 0xA5, 0x0E, 0x07],
    [0x5E, 0x13, 0xA6, 0xFA, 0x06],
    [0x66, 0xB3, 0xA6, 0xEA, 0x06],
    [0x62, 0x41, 0xA7, 0xDD, 0x06],
    [0x66, 0xA7, 0xA7, 0xD4, 0x06],
    [0x62, 0x4F, 0xA8, 0xDF, 0x06],
    [0x66, 0xB7, 0xA8, 0xD1, 0x06],
    [0x6E, 0x55, 0xA9, 0xD1, 0x06],
    [0x66, 0xBF, 0xA9, 0xD6, 0x06],
    [0x66, 0x3F, 0xAA, 0xD8, 0x06],
    [0x66, 0xB7, 0xAA, 0xE8, 0x06],
    [0x52, 0x47, 0xAB, 0xB4, 0x06],
    [0x66, 0xDF, 0xAB, 0x96, 0x06],
    [0x62, 0x67, 0xAC, 0x70, 0x06],
    [0x5E, 0xEB, 0xAC, 0x57, 0x06],
    [0x5A, 0x89, 0xAD, 0x4E, 0x06],
    [0x66, 0x07, 0xAE, 0x2F, 0x06],
    [0x66, 0x97, 0xAE, 0x1D, 0x06],
    [0x62, 0x2B, 0xAF, 0x0E, 0x06],
    [0x66, 0x97, 0xAF, 0x02, 0x06],
    [0x62, 0x2F, 0xB0, 0xF8, 0x05],
    [0x66, 0x93, 0xB0, 0xF0, 0x05],
    [0x5E, 0x3B, 0xB1, 0xE1, 0x05],
    [0x5E, 0xCB, 0xB1, 0xDD, 0x05],
    [0x62, 0x53, 0xB2, 0xD4, 0x05],
    [0x62, 0xD5, 0xB2, 0xD1, 0x05],
    [0x62, 0x71, 0xB3, 0xCC, 0x05],
    [0x56, 0xEF, 0xB3, 0xD1, 0x05],
    [0x4A, 0x4F, 0x00, 0xDA, 0x05],
    [0x41, 0x4D, 0x01, 0x5F, 0x04],
];

pub(crate) type Out = Vec<Result<Event, DecodeError>>;

fn ferdinand_session() -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(&FERDINAND_INFO);
    b.extend_from_slice(&FERDINAND_HEALTH);
    b.extend_from_slice(&SCAN_DESCRIPTOR);
    for n in &FERDINAND_NODES {
        b.extend_from_slice(n);
    }
    b
}

pub(crate) fn decode_all(bytes: &[u8]) -> (Out, RplidarDecoder) {
    let mut d = RplidarDecoder::new();
    let mut out = Vec::new();
    d.decode(bytes, &mut out);
    (out, d)
}

pub(crate) fn decode_chunks(bytes: &[u8], cuts: &[usize]) -> (Out, RplidarDecoder) {
    let mut d = RplidarDecoder::new();
    let mut out = Vec::new();
    let mut at = 0;
    for &c in cuts {
        let c = c.clamp(at, bytes.len());
        d.decode(&bytes[at..c], &mut out);
        at = c;
    }
    d.decode(&bytes[at..], &mut out);
    (out, d)
}

pub(crate) fn measurements(out: &Out) -> Vec<Measurement> {
    out.iter()
        .filter_map(|e| match e {
            Ok(Event::Measurement(m)) => Some(*m),
            _ => None,
        })
        .collect()
}

pub(crate) fn errors(out: &Out) -> Vec<DecodeError> {
    out.iter()
        .filter_map(|e| e.as_ref().err().copied())
        .collect()
}

fn node_measurement(b: [u8; 5]) -> Measurement {
    ScanNode::parse(b).unwrap().into()
}

/// A room-like revolution in our convention: `n` evenly spaced samples, ranges varying
/// with angle, some invalid (0), intensities 0..=63.
pub(crate) fn room(n: usize, phase: f64) -> Vec<LidarSample> {
    (0..n)
        .map(|i| {
            let a = 360.0 * i as f64 / n as f64;
            let r = 1500.0 + 700.0 * (3.0 * a.to_radians() + phase).sin() + 37.0 * (i % 7) as f64;
            LidarSample {
                angle_deg: a,
                range_mm: if i % 53 == 0 { 0.0 } else { r },
                intensity: (i % 64) as f64,
            }
        })
        .collect()
}

/// Bytes a scanning emulator sends for `revs` revolutions of `n` samples.
fn emulated_scan(request: Request, revs: usize, n: usize, dense_mode: Option<u8>) -> Vec<u8> {
    let mut emu = RplidarEmulator::new();
    if let Some(m) = dense_mode {
        emu = emu.with_dense_mode(m);
    }
    emu.receive(&request.to_bytes());
    for r in 0..revs {
        assert!(emu.push_revolution(&room(n, r as f64 * 0.1)));
    }
    emu.take_output()
}

// ---------------------------------------------------------------- vendor vectors

#[test]
fn ferdinand_session_decodes_to_the_documented_values() {
    let (out, d) = decode_all(&ferdinand_session());
    assert!(errors(&out).is_empty(), "{:?}", errors(&out));
    let Ok(Event::Descriptor(di)) = out[0] else {
        panic!("{:?}", out[0])
    };
    assert_eq!(
        (di.length, di.mode, di.answer),
        (20, SendMode::Single, AnswerType::DevInfo)
    );
    let Ok(Event::Info(info)) = out[1] else {
        panic!("{:?}", out[1])
    };
    assert_eq!(
        (
            info.model,
            info.firmware_minor,
            info.firmware_major,
            info.hardware
        ),
        (0x12, 0x34, 0x56, 0x78)
    );
    assert_eq!(info.serial_hex(), "9ABCDEF0123456789ABCDEF012345678");
    assert_eq!(info.firmware_text(), "86.52");
    assert_eq!(info.series(), Some("A1"));
    let Ok(Event::Health(h)) = out[3] else {
        panic!("{:?}", out[3])
    };
    assert_eq!(
        h,
        Health {
            status: HealthStatus::Good,
            error_code: 0x3412
        }
    );
    let Ok(Event::Descriptor(ds)) = out[4] else {
        panic!("{:?}", out[4])
    };
    assert_eq!(
        (ds.length, ds.mode, ds.answer),
        (5, SendMode::Multi, AnswerType::Measurement)
    );

    let m = measurements(&out);
    assert_eq!(m.len(), 49);
    // protocols.md §3.6 table.
    assert_eq!(
        m[0],
        Measurement {
            new_revolution: true,
            angle_q6: 0x4E0C,
            distance_q2: 0x057B,
            quality: 15
        }
    );
    assert_eq!(
        m[1],
        Measurement {
            new_revolution: false,
            angle_q6: 0x4E5D,
            distance_q2: 0x0583,
            quality: 16
        }
    );
    assert_eq!(
        m[47],
        Measurement {
            new_revolution: false,
            angle_q6: 0x0027,
            distance_q2: 0x05DA,
            quality: 18
        }
    );
    assert_eq!(
        m[48],
        Measurement {
            new_revolution: true,
            angle_q6: 0x00A6,
            distance_q2: 0x045F,
            quality: 16
        }
    );
    let s0 = m[0].to_sample();
    assert!((s0.angle_deg - (360.0 - 312.1875)).abs() < 1e-12);
    assert_eq!(s0.range_mm, 350.75);
    assert!((m[1].angle_q6 as f64 / 64.0 - 313.45).abs() < 0.01);
    assert!((m[47].angle_q6 as f64 / 64.0 - 0.61).abs() < 0.01);
    assert!((m[48].angle_q6 as f64 / 64.0 - 2.59).abs() < 0.01);
    assert_eq!(m[48].to_sample().range_mm, 279.75);
    let st = d.stats();
    assert_eq!(st.revolutions, 2);
    assert_eq!(st.common.frames_ok, 3 + 2 + 49);
    assert_eq!(st.common.bytes_skipped, 0);
    assert_eq!(st.common.malformed_frames, 0);
}

#[test]
fn scan_node_encode_parse_matches_vendor_bytes() {
    for b in FERDINAND_NODES {
        let n = ScanNode::parse(b).unwrap();
        assert_eq!(n.encode(), b);
    }
    assert_eq!(
        ScanNode::parse([0x3F, 0x19, 0x9C, 0, 0]),
        Err(NodeError::StartFlags)
    );
    assert_eq!(
        ScanNode::parse([0x3C, 0x19, 0x9C, 0, 0]),
        Err(NodeError::StartFlags)
    );
    assert_eq!(
        ScanNode::parse([0x3D, 0x18, 0x9C, 0, 0]),
        Err(NodeError::CheckBit)
    );
    // angle_q6 = 0x5A00 = 360°: impossible.
    assert_eq!(
        ScanNode::parse([0x3D, 0x01, 0xB4, 0, 0]),
        Err(NodeError::Angle(23040))
    );
}

#[test]
fn descriptor_fields_length_mode_and_type() {
    let d = Descriptor::parse(SCAN_DESCRIPTOR).unwrap();
    assert_eq!(d.encode(), SCAN_DESCRIPTOR);
    // Express: protocols.md §3.2 `A5 5A 54 00 00 40 82`.
    let e = Descriptor::parse([0xA5, 0x5A, 0x54, 0x00, 0x00, 0x40, 0x82]).unwrap();
    assert_eq!(
        (e.length, e.mode, e.answer),
        (84, SendMode::Multi, AnswerType::Capsuled)
    );
    // Mode bits are reported but not required (lenient): a scan descriptor with mode 0.
    let s = Descriptor::parse([0xA5, 0x5A, 0x05, 0x00, 0x00, 0x00, 0x81]).unwrap();
    assert_eq!(s.mode, SendMode::Single);
    assert_eq!(s.answer, AnswerType::Measurement);
    // Wrong unit length for a stream, unknown type, absurd single length: rejected.
    assert!(Descriptor::parse([0xA5, 0x5A, 0x06, 0x00, 0x00, 0x40, 0x81]).is_none());
    assert!(Descriptor::parse([0xA5, 0x5A, 0x05, 0x00, 0x00, 0x40, 0x99]).is_none());
    assert!(Descriptor::parse([0xA5, 0x5A, 0x00, 0x10, 0x00, 0x00, 0x04]).is_none());
    assert!(Descriptor::parse([0xA5, 0x5A, 0x13, 0x00, 0x00, 0x00, 0x04]).is_none());
    // 30-bit length with the top bits as mode.
    let big = Descriptor {
        length: 0x3FFF_FFFF,
        mode: SendMode::Reserved(3),
        answer: AnswerType::Hq,
    };
    assert_eq!(big.encode(), [0xA5, 0x5A, 0xFF, 0xFF, 0xFF, 0xFF, 0x83]);
}

// ---------------------------------------------------------------- state transitions

#[test]
fn await_descriptor_skips_text_banner_and_counts_it() {
    let mut bytes = b"RP LIDAR System.\r\nFirmware Ver 1.29\r\n".to_vec();
    let banner = bytes.len() as u64;
    bytes.extend_from_slice(&FERDINAND_HEALTH);
    let (out, d) = decode_all(&bytes);
    assert_eq!(out.len(), 2);
    assert!(matches!(out[1], Ok(Event::Health(_))));
    assert_eq!(d.stats().common.bytes_skipped, banner);
}

#[test]
fn await_descriptor_rejects_a_bad_descriptor_and_resyncs() {
    // A5 5A with an impossible length, then a good health answer.
    let mut bytes = vec![0xA5, 0x5A, 0x09, 0x00, 0x00, 0x40, 0x81];
    bytes.extend_from_slice(&FERDINAND_HEALTH);
    let (out, d) = decode_all(&bytes);
    assert!(matches!(out.last(), Some(Ok(Event::Health(_)))), "{out:?}");
    assert_eq!(d.stats().common.malformed_frames, 1);
    assert_eq!(d.stats().common.bytes_skipped, 7);
}

#[test]
fn single_answer_returns_to_await_descriptor() {
    let mut bytes = FERDINAND_HEALTH.to_vec();
    bytes.extend_from_slice(&FERDINAND_HEALTH);
    bytes.extend_from_slice(&[
        0xA5, 0x5A, 0x04, 0x00, 0x00, 0x00, 0x15, 0xFA, 0x00, 0x7D, 0x00,
    ]);
    let (out, _) = decode_all(&bytes);
    let kinds: Vec<_> = out
        .iter()
        .map(|e| std::mem::discriminant(e.as_ref().unwrap()))
        .collect();
    assert_eq!(kinds.len(), 6);
    let Ok(Event::SampleRate(s)) = out[5] else {
        panic!()
    };
    assert_eq!((s.standard_us, s.express_us), (250, 125));
}

#[test]
fn single_answer_longer_than_documented_is_accepted() {
    // Lenient: an info answer announcing 24 bytes parses the first 20, skips the rest.
    let mut bytes = vec![0xA5, 0x5A, 0x18, 0x00, 0x00, 0x00, 0x04];
    bytes.extend_from_slice(&FERDINAND_INFO[7..]);
    bytes.extend_from_slice(&[1, 2, 3, 4]);
    bytes.extend_from_slice(&FERDINAND_HEALTH);
    let (out, _) = decode_all(&bytes);
    assert_eq!(out.len(), 4, "{out:?}");
    let Ok(Event::Info(i)) = out[1] else { panic!() };
    assert_eq!(i.model, 0x12);
    assert!(matches!(out[3], Ok(Event::Health(_))));
}

#[test]
fn standard_stream_hunts_then_locks_mid_node() {
    // Start 3 bytes into a node: the decoder must find the node boundary.
    let mut d = RplidarDecoder::new();
    d.expect_standard_stream();
    let mut bytes: Vec<u8> = FERDINAND_NODES.iter().flatten().copied().collect();
    bytes.drain(..3);
    let mut out = Vec::new();
    d.decode(&bytes, &mut out);
    let m = measurements(&out);
    assert_eq!(m.len(), 48);
    assert_eq!(m[0], node_measurement(FERDINAND_NODES[1]));
    assert_eq!(d.stats().common.bytes_skipped, 2);
}

#[test]
fn locked_to_hunting_on_a_bad_node_drops_only_that_node() {
    let mut bytes = SCAN_DESCRIPTOR.to_vec();
    for (i, n) in FERDINAND_NODES.iter().enumerate() {
        let mut n = *n;
        if i == 10 {
            n[0] |= 0x03; // S == !S
        }
        if i == 20 {
            n[1] &= !0x01; // check bit clear
        }
        bytes.extend_from_slice(&n);
    }
    let (out, d) = decode_all(&bytes);
    let errs = errors(&out);
    assert_eq!(errs.len(), 2, "{errs:?}");
    assert!(matches!(
        errs[0],
        DecodeError::BadNode {
            reason: NodeError::StartFlags,
            ..
        }
    ));
    assert!(matches!(
        errs[1],
        DecodeError::BadNode {
            reason: NodeError::CheckBit,
            ..
        }
    ));
    let expected: Vec<Measurement> = FERDINAND_NODES
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != 10 && *i != 20)
        .map(|(_, n)| node_measurement(*n))
        .collect();
    assert_eq!(measurements(&out), expected);
    assert_eq!(d.stats().common.malformed_frames, 2);
    assert_eq!(d.stats().common.bytes_skipped, 10);
}

#[test]
fn hunting_skips_pure_garbage_and_locks_on_the_stream_after_it() {
    let mut rng = ChaCha20Rng::seed_from_u64(7);
    let mut bytes = SCAN_DESCRIPTOR.to_vec();
    let garbage: Vec<u8> = (0..203).map(|_| rng.random()).collect();
    bytes.extend_from_slice(&garbage);
    let stream = emulated_scan(Request::Scan, 2, 400, None);
    bytes.extend_from_slice(&stream[7..]);
    let (out, _) = decode_all(&bytes);
    let m = measurements(&out);
    let truth: Vec<Measurement> = stream[7..]
        .chunks_exact(5)
        .map(|c| node_measurement(c.try_into().unwrap()))
        .collect();
    // Everything after the garbage is decoded; at most a couple of garbage nodes slip in.
    let tail = &m[m.len() - (truth.len() - 1)..];
    assert_eq!(tail, &truth[1..]);
    assert!(m.len() <= truth.len() + 3, "{} vs {}", m.len(), truth.len());
}

#[test]
fn dropped_byte_relocks_within_a_few_nodes() {
    let stream = emulated_scan(Request::Scan, 1, 400, None);
    let truth: Vec<Measurement> = stream[7..]
        .chunks_exact(5)
        .map(|c| node_measurement(c.try_into().unwrap()))
        .collect();
    for cut in [7 + 5 * 100 + 2, 7 + 5 * 200, 7 + 5 * 300 + 4] {
        let mut bytes = stream.clone();
        bytes.remove(cut);
        let (out, _) = decode_all(&bytes);
        let m = measurements(&out);
        let good = m.iter().filter(|x| truth.contains(x)).count();
        let bad = m.len() - good;
        assert!(
            good >= truth.len() - 3,
            "cut {cut}: {good} of {}",
            truth.len()
        );
        assert!(bad <= 1, "cut {cut}: {bad} garbage nodes");
    }
}

#[test]
fn implausible_node_is_dropped_but_a_real_gap_is_kept() {
    let stream = emulated_scan(Request::Scan, 1, 720, None);
    let nodes: Vec<[u8; 5]> = stream[7..]
        .chunks_exact(5)
        .map(|c| c.try_into().unwrap())
        .collect();
    // (a) node 100's angle high byte corrupted (+128°): passes its bits, fits no neighbour.
    let mut bytes = SCAN_DESCRIPTOR.to_vec();
    for (i, n) in nodes.iter().enumerate() {
        let mut n = *n;
        if i == 100 {
            n[2] ^= 0x40;
        }
        bytes.extend_from_slice(&n);
    }
    let (out, d) = decode_all(&bytes);
    assert_eq!(
        errors(&out),
        vec![DecodeError::ImplausibleNode {
            angle_q6: ScanNode::parse({
                let mut n = nodes[100];
                n[2] ^= 0x40;
                n
            })
            .unwrap()
            .angle_q6
        }]
    );
    assert_eq!(measurements(&out).len(), nodes.len() - 1);
    assert_eq!(d.stats().implausible_nodes, 1);
    // (b) 60 nodes (30°) missing: a real gap, nothing more is dropped.
    let mut bytes = SCAN_DESCRIPTOR.to_vec();
    for (i, n) in nodes.iter().enumerate() {
        if !(300..360).contains(&i) {
            bytes.extend_from_slice(n);
        }
    }
    let (out, _) = decode_all(&bytes);
    assert!(errors(&out).is_empty());
    assert_eq!(measurements(&out).len(), nodes.len() - 60);
}

#[test]
fn corrupt_start_flags_are_cleared_and_missing_ones_set() {
    let stream = emulated_scan(Request::Scan, 4, 360, None);
    let mut nodes: Vec<[u8; 5]> = stream[7..]
        .chunks_exact(5)
        .map(|c| c.try_into().unwrap())
        .collect();
    // False starts mid-turn in revolutions 1 and 2 (byte 0 corrupted with S set).
    for i in [360 + 100, 720 + 100] {
        nodes[i][0] = (nodes[i][0] & !0x03) | 0x01;
    }
    // The true start of revolution 3 is lost (check bit cleared: node dropped).
    nodes[3 * 360][1] &= !0x01;
    let mut bytes = SCAN_DESCRIPTOR.to_vec();
    bytes.extend(nodes.iter().flatten());
    let (out, d) = decode_all(&bytes);
    let m = measurements(&out);
    let starts: Vec<usize> = m
        .iter()
        .enumerate()
        .filter(|(_, x)| x.new_revolution)
        .map(|(i, _)| i)
        .collect();
    // Revolution 1's start confirms revolution 0's; both false starts are cleared;
    // revolution 3's lost start is synthesized 5° (+ a step) late.
    assert_eq!(starts[0], 0);
    assert!(starts.contains(&360));
    assert!(starts.contains(&720));
    assert_eq!(starts.len(), 4, "{starts:?}");
    assert_eq!(d.stats().spurious_starts, 2, "{:?}", d.stats());
    assert_eq!(d.stats().synthesized_starts, 1, "{:?}", d.stats());
    let synth = *starts.last().unwrap();
    assert!((3 * 360..3 * 360 + 8).contains(&synth), "{starts:?}");
}

#[test]
fn sparse_scans_need_a_wider_step_window() {
    // 8 samples per revolution: 45° steps exceed the default 20° plausibility window.
    let stream = emulated_scan(Request::Scan, 4, 8, None);
    let mut wide = RplidarDecoder::new().with_max_angle_step_deg(50.0);
    let mut out = Vec::new();
    wide.decode(&stream, &mut out);
    assert_eq!(measurements(&out).len(), 32);
    assert!(errors(&out).is_empty());
    let (out, _) = decode_all(&stream);
    assert!(
        measurements(&out).len() < 32,
        "default window should not lock on 45° steps"
    );
}

#[test]
fn reset_returns_to_await_descriptor() {
    let mut d = RplidarDecoder::new();
    let mut out = Vec::new();
    d.decode(&emulated_scan(Request::Scan, 1, 100, None), &mut out);
    assert!(!measurements(&out).is_empty());
    d.reset();
    out.clear();
    d.decode(&FERDINAND_HEALTH, &mut out);
    assert!(matches!(out[1], Ok(Event::Health(_))), "{out:?}");
}

#[test]
fn unsupported_stream_is_reported_and_swallowed() {
    // Ultra-dense capsules (0x86) are the one stream type not decoded.
    let mut bytes = vec![0xA5, 0x5A, 0x84, 0x00, 0x00, 0x40, 0x86];
    bytes.extend_from_slice(&[0x11; 500]);
    let (out, d) = decode_all(&bytes);
    assert_eq!(out.len(), 1);
    let Ok(Event::Descriptor(desc)) = out[0] else {
        panic!()
    };
    assert_eq!(desc.answer, AnswerType::UltraDenseCapsuled);
    assert_eq!(d.stats().common.bytes_skipped, 500);
}

// ---------------------------------------------------------------- capsules

#[test]
fn express_round_trip_through_the_emulator() {
    let n = 720; // 0.5° steps: evenly spaced, so offsets are 0 and angles exact
    let revs = 4;
    let bytes = emulated_scan(
        Request::ExpressScan {
            working_mode: 0,
            flags: 0,
            param: 0,
        },
        revs,
        n,
        None,
    );
    assert_eq!(&bytes[..7], &[0xA5, 0x5A, 0x54, 0x00, 0x00, 0x40, 0x82]);
    let (out, d) = decode_all(&bytes);
    assert!(errors(&out).is_empty(), "{:?}", errors(&out));
    let m = measurements(&out);
    // One capsule of lag plus the emulator's one-capsule hold-back.
    assert_eq!(m.len(), revs * n - 2 * 32);
    let mut b = RevolutionBuilder::default();
    let full: Vec<Vec<LidarSample>> = m.iter().filter_map(|x| b.push(x)).collect();
    assert_eq!(full.len(), revs - 1);
    for (r, rev) in full.iter().enumerate() {
        let want = room(n, r as f64 * 0.1);
        assert_eq!(rev.len(), n);
        for s in rev {
            let w = nearest(&want, s);
            assert!(
                ang(w.angle_deg, s.angle_deg) <= 1.0 / 64.0,
                "{w:?} vs {s:?}"
            );
            assert!(
                (w.range_mm - s.range_mm).abs() <= 0.5 + 1e-9,
                "{w:?} vs {s:?}"
            );
        }
    }
    assert_eq!(d.stats().capsule_samples_dropped, 0);
}

#[test]
fn express_uneven_angles_use_the_offset_field() {
    // Jittered angles: the offset field (q3) carries them to within 1/8° + q6.
    let mut emu = RplidarEmulator::new();
    emu.receive(
        &Request::ExpressScan {
            working_mode: 0,
            flags: 0,
            param: 0,
        }
        .to_bytes(),
    );
    let mut rng = ChaCha20Rng::seed_from_u64(3);
    let mut all = Vec::new();
    for _ in 0..3 {
        let rev: Vec<LidarSample> = (0..400)
            .map(|i| LidarSample {
                angle_deg: (i as f64 * 0.9 + rng.random_range(0.0..0.5)) % 360.0,
                range_mm: 800.0 + i as f64,
                intensity: 0.0,
            })
            .collect();
        emu.push_revolution(&rev);
        all.extend(rev);
    }
    let (out, _) = decode_all(&emu.take_output());
    let m = measurements(&out);
    assert!(m.len() > 1000);
    for s in m.iter().map(Measurement::to_sample) {
        let best = all
            .iter()
            .map(|w| ang(w.angle_deg, s.angle_deg) + (w.range_mm - s.range_mm).abs())
            .fold(f64::MAX, f64::min);
        assert!(best <= 1.0 / 8.0 + 1.0 / 64.0 + 0.5 + 1e-9, "{s:?}: {best}");
    }
}

#[test]
fn dense_round_trip_through_the_emulator() {
    let n = 800;
    let bytes = emulated_scan(
        Request::ExpressScan {
            working_mode: 5,
            flags: 0,
            param: 0,
        },
        3,
        n,
        Some(5),
    );
    assert_eq!(&bytes[..7], &[0xA5, 0x5A, 0x54, 0x00, 0x00, 0x40, 0x85]);
    let (out, _) = decode_all(&bytes);
    assert!(errors(&out).is_empty());
    let m = measurements(&out);
    assert_eq!(m.len(), 3 * n - 2 * 40);
    let mut b = RevolutionBuilder::default();
    let full: Vec<Vec<LidarSample>> = m.iter().filter_map(|x| b.push(x)).collect();
    assert_eq!(full.len(), 2);
    let want = room(n, 0.0);
    assert_eq!(full[0].len(), n);
    for s in &full[0] {
        let w = want
            .iter()
            .find(|w| ang(w.angle_deg, s.angle_deg) <= 1.0 / 64.0)
            .unwrap();
        assert!((w.range_mm - s.range_mm).abs() <= 0.5 + 1e-9);
    }
}

#[test]
fn corrupted_capsule_costs_only_itself() {
    let bytes = emulated_scan(
        Request::ExpressScan {
            working_mode: 0,
            flags: 0,
            param: 0,
        },
        2,
        720,
        None,
    );
    let clean = measurements(&decode_all(&bytes).0);
    let mut bad = bytes.clone();
    bad[7 + 84 * 5 + 40] ^= 0x10; // inside capsule 5
    let (out, d) = decode_all(&bad);
    let m = measurements(&out);
    assert_eq!(d.stats().common.checksum_failures, 1);
    assert!(matches!(
        errors(&out)[0],
        DecodeError::CapsuleChecksum { .. }
    ));
    // Capsule 4 is decoded with the last good span; capsule 5 is lost.
    let mut want = clean[..5 * 32].to_vec();
    want.extend_from_slice(&clean[6 * 32..]);
    assert_eq!(m, want);
}

pub(crate) fn ang(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

/// The sample of `want` nearest in angle to `s`.
pub(crate) fn nearest<'a>(want: &'a [LidarSample], s: &LidarSample) -> &'a LidarSample {
    want.iter()
        .min_by(|a, b| ang(a.angle_deg, s.angle_deg).total_cmp(&ang(b.angle_deg, s.angle_deg)))
        .unwrap()
}

// ---------------------------------------------------------------- emulator round trip

#[test]
fn standard_round_trip_through_the_emulator() {
    let n = 1000;
    let bytes = emulated_scan(Request::Scan, 3, n, None);
    assert_eq!(&bytes[..7], &SCAN_DESCRIPTOR);
    let (out, _) = decode_all(&bytes);
    assert!(errors(&out).is_empty());
    let mut b = RevolutionBuilder::default();
    let full: Vec<Vec<LidarSample>> = measurements(&out)
        .iter()
        .filter_map(|x| b.push(x))
        .collect();
    assert_eq!(full.len(), 2);
    assert_eq!(b.in_progress().len(), n);
    for (r, rev) in full.iter().enumerate() {
        let mut want = room(n, r as f64 * 0.1);
        let mut got = rev.clone();
        want.sort_by(|a, b| a.angle_deg.total_cmp(&b.angle_deg));
        got.sort_by(|a, b| a.angle_deg.total_cmp(&b.angle_deg));
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            assert!(
                ang(g.angle_deg, w.angle_deg) <= 1.0 / 128.0 + 1e-12,
                "{g:?} {w:?}"
            );
            assert!(
                (g.range_mm - w.range_mm).abs() <= 1.0 / 8.0 + 1e-12,
                "{g:?} {w:?}"
            );
            assert_eq!(g.intensity, w.intensity);
        }
    }
    // Device order: vendor (clockwise) angle ascending = our angle descending.
    let first = &full[0];
    assert!(
        first
            .windows(2)
            .skip(1)
            .all(|w| w[0].angle_deg > w[1].angle_deg)
    );
}

#[test]
fn emulator_answers_requests_and_honours_stop() {
    let mut emu = RplidarEmulator::new().with_reset_banner(b"boot\r\n");
    let mut req = Vec::new();
    for r in [Request::GetInfo, Request::GetHealth, Request::GetSampleRate] {
        r.encode(&mut req);
    }
    // A request with a bad checksum in between is ignored.
    req.extend_from_slice(&[0xA5, 0xF0, 0x02, 0x94, 0x02, 0x00]);
    Request::SetMotorPwm { pwm: 660 }.encode(&mut req);
    // Split arbitrarily.
    for chunk in req.chunks(3) {
        emu.receive(chunk);
    }
    assert_eq!(emu.bad_requests(), 1);
    assert_eq!(emu.motor_pwm(), Some(660));
    let (out, _) = decode_all(&emu.take_output());
    assert!(matches!(out[1], Ok(Event::Info(_))));
    assert!(matches!(out[3], Ok(Event::Health(_))));
    assert!(matches!(out[5], Ok(Event::SampleRate(_))));
    // Scanning: status requests are ignored; STOP stops the stream; RESET prints a banner.
    emu.receive(&Request::Scan.to_bytes());
    emu.receive(&Request::GetHealth.to_bytes());
    assert_eq!(emu.ignored_requests(), 1);
    assert!(emu.push_revolution(&room(10, 0.0)));
    assert_eq!(emu.take_output().len(), 7 + 50);
    emu.receive(&Request::Stop.to_bytes());
    assert!(!emu.push_revolution(&room(10, 0.0)));
    emu.receive(&Request::Reset.to_bytes());
    assert_eq!(emu.take_output(), b"boot\r\n");
}

#[test]
fn emulator_with_error_health_refuses_to_scan() {
    let mut emu = RplidarEmulator::new().with_health(Health {
        status: HealthStatus::Error,
        error_code: 0x1234,
    });
    emu.receive(&Request::Scan.to_bytes());
    assert!(emu.take_output().is_empty());
    assert!(!emu.push_revolution(&room(10, 0.0)));
}

// ---------------------------------------------------------------- driver

/// Runs the driver against the emulator; returns the actions taken and the measurements.
/// `silent`: the device never answers.
pub(crate) fn run_driver(
    driver: &mut RplidarDriver,
    emu: &mut RplidarEmulator,
    silent: bool,
    max_steps: usize,
) -> (Vec<Action>, Vec<Measurement>) {
    let mut actions = Vec::new();
    let mut out = Vec::new();
    for _ in 0..max_steps {
        let a = driver.next_action();
        actions.push(a.clone());
        match a {
            Action::SetDtr { .. } | Action::Sleep { .. } => {}
            Action::Send(b) => emu.receive(&b),
            Action::FlushInput => {
                emu.take_output();
            }
            Action::Receive { .. } => {
                let bytes = if silent {
                    Vec::new()
                } else {
                    emu.take_output()
                };
                if bytes.is_empty() {
                    driver.on_timeout();
                } else {
                    driver.on_bytes(&bytes, &mut out);
                }
            }
            Action::Stream => {
                emu.push_revolution(&room(360, 0.0));
                driver.on_bytes(&emu.take_output(), &mut out);
                if out.len() >= 720 {
                    break;
                }
            }
            Action::Failed(_) | Action::Stopped => break,
        }
    }
    (actions, out)
}

#[test]
fn driver_start_sequence_reaches_streaming() {
    let mut emu = RplidarEmulator::new();
    // Stale stream from an earlier session: STOP + flush must get rid of it.
    emu.receive(&Request::Scan.to_bytes());
    emu.push_revolution(&room(100, 0.0));
    let mut drv = RplidarDriver::new(ScanMode::Standard, MotorControl::None);
    let (actions, out) = run_driver(&mut drv, &mut emu, false, 100);
    assert_eq!(
        &emu.received()[1..],
        &[
            Request::Stop,
            Request::GetHealth,
            Request::GetInfo,
            Request::Scan
        ]
    );
    assert_eq!(actions[0], Action::Send(vec![0xA5, 0x25]));
    assert!(matches!(actions[1], Action::Sleep { micros } if micros >= 1000));
    assert_eq!(actions[2], Action::FlushInput);
    assert!(drv.is_streaming());
    assert_eq!(drv.stream(), Some(AnswerType::Measurement));
    assert_eq!(drv.info().unwrap().model, 0x28);
    assert_eq!(drv.health().unwrap().status, HealthStatus::Good);
    assert!(out.len() >= 720);
    assert!(out.iter().all(|m| m.angle_q6 < 23040));
}

#[test]
fn driver_refuses_a_device_in_error_with_a_clear_message() {
    let mut emu = RplidarEmulator::new().with_health(Health {
        status: HealthStatus::Error,
        error_code: 0x1234,
    });
    let mut drv = RplidarDriver::new(ScanMode::Standard, MotorControl::Dtr);
    let (actions, _) = run_driver(&mut drv, &mut emu, false, 100);
    let Some(Action::Failed(e)) = actions.last() else {
        panic!("{actions:?}")
    };
    assert_eq!(*e, StartError::HealthError { error_code: 0x1234 });
    let msg = e.to_string();
    assert!(msg.contains("ERROR") && msg.contains("0x1234"), "{msg}");
    assert!(!emu.received().contains(&Request::Scan));
    assert!(
        !actions.contains(&Action::SetDtr { asserted: false }),
        "motor must stay off"
    );
}

#[test]
fn driver_accepts_a_warning_health() {
    let mut emu = RplidarEmulator::new().with_health(Health {
        status: HealthStatus::Warning,
        error_code: 7,
    });
    let mut drv = RplidarDriver::new(ScanMode::Standard, MotorControl::None);
    run_driver(&mut drv, &mut emu, false, 100);
    assert!(drv.is_streaming());
    assert_eq!(drv.health().unwrap().status, HealthStatus::Warning);
}

#[test]
fn driver_gives_up_on_a_silent_device() {
    let mut emu = RplidarEmulator::new();
    let mut drv = RplidarDriver::new(ScanMode::Standard, MotorControl::None);
    let (actions, _) = run_driver(&mut drv, &mut emu, true, 100);
    let Some(Action::Failed(e)) = actions.last() else {
        panic!("{actions:?}")
    };
    assert_eq!(
        *e,
        StartError::NoAnswer {
            request: "GET_HEALTH",
            attempts: 3
        }
    );
    assert_eq!(
        emu.received()
            .iter()
            .filter(|r| **r == Request::GetHealth)
            .count(),
        3
    );
    assert!(e.to_string().contains("baud"));
    // Each attempt waits under its own id; repeated polls of one wait keep the id.
    let ids: Vec<u32> = actions
        .iter()
        .filter_map(|a| match a {
            Action::Receive { wait_id, .. } => Some(*wait_id),
            _ => None,
        })
        .collect();
    assert_eq!(ids, vec![1, 2, 3]);
}

#[test]
fn driver_dtr_motor_on_before_scan_and_off_on_stop() {
    let mut emu = RplidarEmulator::new();
    let mut drv = RplidarDriver::new(ScanMode::Standard, MotorControl::Dtr);
    let (actions, _) = run_driver(&mut drv, &mut emu, false, 100);
    let dtr = actions
        .iter()
        .position(|a| *a == Action::SetDtr { asserted: false })
        .unwrap();
    let scan = actions
        .iter()
        .position(|a| *a == Action::Send(vec![0xA5, 0x20]))
        .unwrap();
    assert!(dtr < scan);
    drv.stop();
    assert_eq!(drv.next_action(), Action::Send(vec![0xA5, 0x25]));
    assert_eq!(drv.next_action(), Action::SetDtr { asserted: true });
    assert_eq!(drv.next_action(), Action::Stopped);
    assert_eq!(drv.next_action(), Action::Stopped);
}

#[test]
fn driver_pwm_motor_and_express_mode() {
    let mut emu = RplidarEmulator::new();
    let mut drv = RplidarDriver::new(
        ScanMode::Express { working_mode: 0 },
        MotorControl::Pwm(660),
    );
    let (_, out) = run_driver(&mut drv, &mut emu, false, 100);
    assert_eq!(emu.motor_pwm(), Some(660));
    assert_eq!(drv.stream(), Some(AnswerType::Capsuled));
    assert!(out.len() >= 720);
    drv.stop();
    for _ in 0..3 {
        if let Action::Send(b) = drv.next_action() {
            emu.receive(&b);
        }
    }
    assert_eq!(emu.motor_pwm(), Some(0));
    assert_eq!(
        emu.mode(),
        railcal::device::lidar::rplidar::EmulatorMode::Idle
    );
}

#[test]
fn driver_fails_on_an_unsupported_scan_answer() {
    // A fake device answering the scan with an ultra-dense-capsule descriptor.
    let mut drv = RplidarDriver::new(ScanMode::Standard, MotorControl::None);
    let mut out = Vec::new();
    loop {
        match drv.next_action() {
            Action::Receive { .. } => {
                let answer: &[u8] = match drv.health() {
                    None => &FERDINAND_HEALTH,
                    Some(_) if drv.info().is_none() => &FERDINAND_INFO,
                    Some(_) => &[0xA5, 0x5A, 0x84, 0x00, 0x00, 0x40, 0x86],
                };
                drv.on_bytes(answer, &mut out);
            }
            Action::Failed(e) => {
                assert_eq!(e, StartError::UnsupportedStream { code: 0x86 });
                break;
            }
            Action::Stream | Action::Stopped => panic!("should fail"),
            _ => {}
        }
    }
}

// ---------------------------------------------------------------- robustness targets

/// Replaces each byte with probability `p` by a different random value; returns the
/// corrupted stream and the set of corrupted byte indices.
pub(crate) fn corrupt(bytes: &[u8], p: f64, rng: &mut ChaCha20Rng) -> (Vec<u8>, Vec<bool>) {
    let mut out = bytes.to_vec();
    let mut hit = vec![false; bytes.len()];
    for (i, b) in out.iter_mut().enumerate() {
        if rng.random_bool(p) {
            *b ^= rng.random_range(1..=255u8);
            hit[i] = true;
        }
    }
    (out, hit)
}

#[test]
fn one_percent_corruption_keeps_at_least_99_percent_of_untouched_nodes() {
    let mut rng = ChaCha20Rng::seed_from_u64(2025);
    let n = 800;
    let revs = 100;
    let stream = emulated_scan(Request::Scan, revs, n, None);
    let body = &stream[7..];
    let truth: Vec<Measurement> = body
        .chunks_exact(5)
        .map(|c| node_measurement(c.try_into().unwrap()))
        .collect();
    let (bad, hit) = corrupt(body, 0.01, &mut rng);
    let untouched: Vec<bool> = hit.chunks_exact(5).map(|c| !c.iter().any(|&h| h)).collect();
    let mut bytes = SCAN_DESCRIPTOR.to_vec();
    bytes.extend_from_slice(&bad);
    let (out, d) = decode_all(&bytes);
    let got = measurements(&out);
    // Match decoded to true nodes in stream order (a small search window ahead).
    let mut found = vec![false; truth.len()];
    let mut at = 0;
    let mut garbage = 0;
    for m in &got {
        match (at..(at + 16).min(truth.len())).find(|&i| truth[i] == *m) {
            Some(i) => {
                found[i] = true;
                at = i + 1;
            }
            None => garbage += 1,
        }
    }
    let n_untouched = untouched.iter().filter(|&&u| u).count();
    let decoded_untouched = (0..truth.len())
        .filter(|&i| untouched[i] && found[i])
        .count();
    let ratio = decoded_untouched as f64 / n_untouched as f64;
    println!(
        "1% byte corruption: {decoded_untouched}/{n_untouched} untouched nodes decoded ({:.3}%), \
         {} touched, {garbage} corrupted values emitted, stats {:?}",
        100.0 * ratio,
        truth.len() - n_untouched,
        d.stats()
    );
    assert!(n_untouched > 70_000);
    // Corrupted start flags neither split nor merge many revolutions.
    let revs_seen = d.stats().revolutions as i64;
    assert!(
        (revs_seen - revs as i64).abs() <= 3,
        "{revs_seen} revolutions for {revs}"
    );
    assert!(ratio >= 0.99, "{ratio} >= 0.99?");
    // Emitted values that are not true nodes can only come from touched nodes.
    assert!(garbage <= truth.len() - n_untouched, "{garbage}");
}

#[test]
fn one_percent_corruption_in_express_keeps_untouched_capsules() {
    let mut rng = ChaCha20Rng::seed_from_u64(2026);
    let stream = emulated_scan(
        Request::ExpressScan {
            working_mode: 0,
            flags: 0,
            param: 0,
        },
        60,
        720,
        None,
    );
    let clean = measurements(&decode_all(&stream).0);
    let body = &stream[7..];
    let (bad, hit) = corrupt(body, 0.01, &mut rng);
    // Capsule i's samples are clean[32 i .. 32 i + 32] (decoded when i + 1 arrives).
    let untouched: Vec<bool> = hit
        .chunks_exact(84)
        .map(|c| !c.iter().any(|&h| h))
        .collect();
    let mut bytes = stream[..7].to_vec();
    bytes.extend_from_slice(&bad);
    let (out, d) = decode_all(&bytes);
    let got = measurements(&out);
    let mut found = vec![false; clean.len()];
    let mut at = 0;
    for m in &got {
        // The revolution flag may move to the first sample after a lost capsule.
        let same = |c: &Measurement| (c.angle_q6, c.distance_q2) == (m.angle_q6, m.distance_q2);
        if let Some(i) = (at..clean.len()).find(|&i| same(&clean[i])) {
            found[i] = true;
            at = i + 1;
        }
    }
    let capsules = clean.len() / 32;
    let n_untouched = (0..capsules).filter(|&c| untouched[c]).count();
    let ok = (0..capsules)
        .filter(|&c| untouched[c] && found[32 * c..32 * c + 32].iter().all(|&f| f))
        .count();
    let ratio = ok as f64 / n_untouched as f64;
    println!(
        "express, 1% byte corruption: {ok}/{n_untouched} untouched capsules fully decoded ({:.2}%), stats {:?}",
        100.0 * ratio,
        d.stats()
    );
    assert!(n_untouched > 400);
    assert!(ratio >= 0.99, "{ratio}");
    // Revolution boundaries survive lost capsules (the flag follows the angle wrap).
    assert!(
        (d.stats().revolutions as i64 - 60).abs() <= 1,
        "{:?}",
        d.stats()
    );
}

fn split_strategy() -> impl Strategy<Value = Vec<usize>> {
    prop::collection::vec(0usize..6000, 0..40).prop_map(|mut v| {
        v.sort_unstable();
        v
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn split_feeding_gives_identical_output(cuts in split_strategy(), seed in any::<u64>()) {
        // A session with every answer kind, corrupted at 1%, so that resync paths are
        // exercised too.
        let mut bytes = ferdinand_session();
        bytes.extend_from_slice(&emulated_scan(Request::Scan, 2, 300, None));
        let express = emulated_scan(Request::ExpressScan { working_mode: 0, flags: 0, param: 0 }, 1, 400, None);
        let mut rng = ChaCha20Rng::seed_from_u64(seed);
        let (noisy, _) = corrupt(&bytes, 0.01, &mut rng);
        for stream in [bytes, noisy, express] {
            let (whole, dw) = decode_all(&stream);
            let (pieces, dp) = decode_chunks(&stream, &cuts);
            let mut one = RplidarDecoder::new();
            let mut bytewise = Vec::new();
            for b in &stream {
                one.decode(std::slice::from_ref(b), &mut bytewise);
            }
            // The streaming fast path gives the same measurements and counters.
            let mut fast = RplidarDecoder::new();
            let mut fast_out = Vec::new();
            let mut at = 0;
            for &c in &cuts {
                let c = c.clamp(at, stream.len());
                fast.decode_measurements(&stream[at..c], &mut fast_out);
                at = c;
            }
            fast.decode_measurements(&stream[at..], &mut fast_out);
            prop_assert_eq!(measurements(&whole), fast_out);
            prop_assert_eq!(dw.stats(), fast.stats());
            prop_assert_eq!(&whole, &pieces);
            prop_assert_eq!(&whole, &bytewise);
            prop_assert_eq!(dw.stats(), dp.stats());
            prop_assert_eq!(dw.stats(), one.stats());
        }
    }

    #[test]
    fn scan_node_round_trips(start in any::<bool>(), quality in 0u8..64, angle_q6 in 0u16..23040, distance_q2 in any::<u16>()) {
        let n = ScanNode { start, quality, angle_q6, distance_q2 };
        prop_assert_eq!(ScanNode::parse(n.encode()), Ok(n));
    }

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2000), standard in any::<bool>()) {
        let mut d = RplidarDecoder::new();
        if standard {
            d.expect_standard_stream();
        }
        let mut out = Vec::new();
        d.decode(&bytes, &mut out);
        for m in measurements(&out) {
            prop_assert!(m.angle_q6 < 23040);
            let s = m.to_sample();
            prop_assert!((0.0..360.0).contains(&s.angle_deg));
        }
        prop_assert!(d.stats().common.bytes_skipped <= bytes.len() as u64);
        let mut emu = RplidarEmulator::new();
        emu.receive(&bytes);
        emu.push_revolution(&room(50, 0.0));
    }
}

/// 10^6 random and mutated inputs through the decoder (every start state), the emulator's
/// request parser and the driver; none may panic. Run:
/// `cargo test --release --test suite lidar_rplidar:: -- --ignored fuzz_one_million_inputs --nocapture`
#[test]
#[ignore = "10^6 inputs; run explicitly (see doc comment)"]
fn fuzz_one_million_inputs() {
    const INPUTS: usize = 1_000_000;
    let mut rng = ChaCha20Rng::seed_from_u64(0xF022);
    let mut seeds = vec![ferdinand_session()];
    seeds.push(emulated_scan(Request::Scan, 1, 200, None));
    seeds.push(emulated_scan(
        Request::ExpressScan {
            working_mode: 0,
            flags: 0,
            param: 0,
        },
        1,
        200,
        None,
    ));
    seeds.push(emulated_scan(
        Request::ExpressScan {
            working_mode: 2,
            flags: 0,
            param: 0,
        },
        1,
        200,
        Some(2),
    ));
    let mut measurements_seen = 0u64;
    let mut total_bytes = 0u64;
    for i in 0..INPUTS {
        let input: Vec<u8> = if i % 4 == 0 {
            let len = rng.random_range(0..300);
            (0..len).map(|_| rng.random()).collect()
        } else {
            let seed = &seeds[i % seeds.len()];
            let lo = rng.random_range(0..seed.len());
            let hi = rng.random_range(lo..=seed.len().min(lo + 400));
            let mut v = seed[lo..hi].to_vec();
            for _ in 0..rng.random_range(0..8) {
                if v.is_empty() {
                    break;
                }
                let at = rng.random_range(0..v.len());
                match rng.random_range(0..4) {
                    0 => v[at] ^= 1 << rng.random_range(0..8),
                    1 => v[at] = rng.random(),
                    2 => {
                        v.remove(at);
                    }
                    _ => v.insert(
                        at,
                        *[0xA5, 0x5A, 0x00, 0xFF]
                            .get(rng.random_range(0..4))
                            .unwrap(),
                    ),
                }
            }
            if i % 3 == 0 {
                let mut p = SCAN_DESCRIPTOR.to_vec();
                if i % 9 == 0 {
                    p = vec![
                        0xA5,
                        0x5A,
                        0x54,
                        0x00,
                        0x00,
                        0x40,
                        if i % 2 == 0 { 0x82 } else { 0x85 },
                    ];
                }
                p.extend_from_slice(&v);
                v = p;
            }
            v
        };
        total_bytes += input.len() as u64;
        let mut d = RplidarDecoder::new().with_max_angle_step_deg(rng.random_range(1.0..200.0));
        if i % 5 == 0 {
            d.expect_standard_stream();
        }
        let mut at = 0;
        let mut out = Vec::new();
        while at < input.len() {
            let step = rng.random_range(1..=input.len() - at);
            d.decode_measurements(&input[at..at + step], &mut out);
            at += step;
        }
        for m in &out {
            assert!(m.angle_q6 < 23040, "input {i}");
        }
        measurements_seen += out.len() as u64;
        if i % 16 == 0 {
            let mut emu = RplidarEmulator::new().with_dense_mode(2);
            emu.receive(&input);
            emu.push_revolution(&room(64, 0.0));
            let mut drv = RplidarDriver::new(ScanMode::Standard, MotorControl::Dtr);
            let mut sink = Vec::new();
            for _ in 0..12 {
                drv.next_action();
                drv.on_bytes(&input, &mut sink);
                drv.on_timeout();
            }
        }
    }
    println!(
        "fuzz: {INPUTS} inputs, {total_bytes} bytes, {measurements_seen} measurements, no panic"
    );
}
