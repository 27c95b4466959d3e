//! Delta-2 decoder and encoder against the vendor documents' frames (`docs/protocols.md`
//! §1.7), split-independence, resync after corruption, the 1% corruption figure and a
//! no-panic fuzz loop.
//!
//! The fuzz run (10^6 random and mutated inputs, about 1.5 s) runs with the other tests;
//! alone: `cargo test --test suite lidar_delta2::fuzz_million`.

// Helpers outside #[test] functions unwrap too, as tests do (clippy.toml allows it there).
#![allow(clippy::unwrap_used)]

use std::collections::HashSet;

use proptest::prelude::*;
use railcal::device::lidar::delta2::{
    CheckKind, Delta2Config, Delta2Decoder, Delta2Frame, Delta2Measurement, Delta2Message,
    Delta2Point, FrameSpan, encode_frame,
};
use railcal::device::lidar::{Decoder, DecoderStats, ScanFrame, plausibility};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

// Vendor-document frames, byte for byte (docs/protocols.md §1.7).

/// (a) Delta-2A measurement, version 1, 3N+5 layout, 47 points, start 270.00°.
const DELTA_2A_MEASUREMENT: [u8; 156] = [
    0xAA, 0x00, 0x9A, 0x01, 0x61, 0xAD, 0x00, 0x92, 0x82, 0x00, 0x87, 0x69, 0x78, 0x00, 0x00, 0x00,
    0x46, 0x21, 0x3A, 0x54, 0x23, 0x78, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x91, 0x33, 0x60, 0x82,
    0x32, 0xF7, 0x93, 0x32, 0xEB, 0x6D, 0x32, 0xE0, 0x51, 0x21, 0x88, 0x00, 0x00, 0x00, 0x5D, 0x21,
    0x88, 0x66, 0x21, 0x8D, 0x68, 0x21, 0xBF, 0x41, 0x32, 0xD4, 0x86, 0x33, 0x02, 0x4D, 0x32, 0xE0,
    0x89, 0x51, 0x48, 0x8E, 0x51, 0x48, 0x92, 0x51, 0x48, 0x8C, 0x51, 0x48, 0x63, 0x50, 0x19, 0x6D,
    0x51, 0x48, 0x7C, 0x51, 0x64, 0x92, 0x51, 0x64, 0x89, 0x51, 0x48, 0x90, 0x51, 0x64, 0x89, 0x51,
    0x48, 0x93, 0x51, 0x64, 0x4B, 0x53, 0x2D, 0x57, 0x59, 0xBA, 0x43, 0x2F, 0x78, 0x41, 0x2E, 0xE4,
    0x00, 0x00, 0x00, 0x54, 0x2E, 0xDE, 0x6B, 0x2E, 0xE4, 0x6B, 0x2F, 0x50, 0x58, 0x2E, 0xE4, 0x7E,
    0x2F, 0x64, 0x5D, 0x2F, 0x78, 0x3F, 0x5A, 0x0B, 0x5A, 0x5B, 0xFD, 0x57, 0x5B, 0xD3, 0x5B, 0x5C,
    0x28, 0x59, 0x5C, 0x28, 0x59, 0x5B, 0xFD, 0x5E, 0x5E, 0x32, 0x35, 0xBC,
];

/// (b) Delta-2A speed fault, version 0, speed 0x69 = 5.25 r/s.
const DELTA_2A_SPEED_FAULT: [u8; 11] = [
    0xAA, 0x00, 0x09, 0x00, 0x61, 0xAE, 0x00, 0x01, 0x69, 0x02, 0x2C,
];

/// (c) Delta-2D measurement, version 0x10, 3N+7 layout, 30 points, 67.80° to 89.84°.
const DELTA_2D_MEASUREMENT: [u8; 107] = [
    0xAA, 0x00, 0x69, 0x10, 0x61, 0xAD, 0x00, 0x61, 0x78, 0x00, 0x51, 0x1A, 0x7C, 0x23, 0x18, 0x9C,
    0x08, 0x55, 0x9D, 0x08, 0x3A, 0x9D, 0x08, 0x38, 0x9E, 0x08, 0x85, 0x9F, 0x08, 0x92, 0x9F, 0x08,
    0x97, 0x9F, 0x08, 0xA5, 0x9D, 0x08, 0xC4, 0x9E, 0x09, 0x58, 0x9C, 0x09, 0x6F, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x9C,
    0x1E, 0x36, 0x9D, 0x1E, 0x00, 0x9E, 0x1D, 0xDF, 0x9E, 0x1D, 0xB5, 0x9E, 0x1D, 0x7B, 0x9D, 0x1D,
    0x4C, 0x9D, 0x1D, 0x28, 0x9C, 0x1D, 0x04, 0x9D, 0x1C, 0xE6, 0x9D, 0x1C, 0xBE, 0x8F, 0x1C, 0xF0,
    0x9D, 0x1C, 0xE6, 0x9D, 0x1C, 0xC3, 0x9D, 0x1C, 0x87, 0x20, 0xE7,
];

/// (c) Delta-2D speed fault as corrected by the sheet (version 0x10, speed 0x9E).
const DELTA_2D_SPEED_FAULT: [u8; 11] = [
    0xAA, 0x00, 0x09, 0x10, 0x61, 0xAE, 0x00, 0x01, 0x9E, 0x02, 0x71,
];

/// (c) The same frame as the 2D document prints it: its check does not match.
const DELTA_2D_SPEED_FAULT_AS_PRINTED: [u8; 11] = [
    0xAA, 0x00, 0x09, 0x00, 0x61, 0xAE, 0x00, 0x01, 0x69, 0x02, 0x71,
];

/// (d) Delta-1A measurement, version 0 yet summed (contradicts the SDK rule), 22 points.
const DELTA_1A_MEASUREMENT: [u8; 81] = [
    0xAA, 0x00, 0x4F, 0x00, 0x61, 0xAD, 0x00, 0x47, 0x79, 0x00, 0x40, 0x72, 0x42, 0x3C, 0x05, 0x6D,
    0x37, 0x05, 0x8A, 0x3A, 0x05, 0x93, 0x34, 0x05, 0x9C, 0x35, 0x05, 0xAD, 0x35, 0x05, 0xB8, 0x35,
    0x05, 0xC6, 0x35, 0x05, 0xD5, 0x34, 0x05, 0xE5, 0x36, 0x05, 0xF2, 0x31, 0x06, 0x07, 0x2D, 0x06,
    0x16, 0x2E, 0x06, 0x2B, 0x2E, 0x06, 0x40, 0x36, 0x06, 0x52, 0x35, 0x06, 0x67, 0x32, 0x06, 0x61,
    0x2D, 0x06, 0x45, 0x2B, 0x06, 0x22, 0x2B, 0x06, 0x03, 0x31, 0x05, 0xDF, 0x30, 0x05, 0xC6, 0x13,
    0x3B,
];

const ALL_DOC_FRAMES: [&[u8]; 5] = [
    &DELTA_2A_MEASUREMENT,
    &DELTA_2A_SPEED_FAULT,
    &DELTA_2D_MEASUREMENT,
    &DELTA_2D_SPEED_FAULT,
    &DELTA_1A_MEASUREMENT,
];

/// Angle tolerance, degrees (interpolation in f64).
const ANGLE_TOL: f64 = 1e-9;

/// Decodes `bytes` in one call with a fresh default decoder.
fn decode_all(bytes: &[u8]) -> (Vec<Delta2Frame>, DecoderStats, usize) {
    let mut d = Delta2Decoder::new();
    let mut out = Vec::new();
    d.feed(bytes, &mut out);
    (out, d.stats(), d.buffered_len())
}

/// Decodes exactly one frame from `bytes`, which must be exactly one valid frame.
fn decode_one(bytes: &[u8]) -> Delta2Frame {
    let (mut frames, stats, buffered) = decode_all(bytes);
    assert_eq!(frames.len(), 1, "{stats:?}");
    assert_eq!(stats.bytes_skipped, 0);
    assert_eq!(buffered, 0);
    frames.pop().unwrap()
}

fn measurement(frame: &Delta2Frame) -> &Delta2Measurement {
    match &frame.message {
        Delta2Message::Measurement(m) => m,
        other => panic!("not a measurement: {other:?}"),
    }
}

fn assert_close(a: f64, b: f64) {
    assert!((a - b).abs() < ANGLE_TOL, "{a} vs {b}");
}

#[test]
fn doc_2a_measurement_decodes() {
    let f = decode_one(&DELTA_2A_MEASUREMENT);
    assert_eq!(f.version, 0x01);
    assert_eq!(f.check, CheckKind::Sum16);
    assert_close(f.speed_rps().unwrap(), 6.5);
    let m = measurement(&f);
    assert_eq!(m.speed_x20_rps, 130);
    assert_eq!(m.zero_offset_cdeg, 135);
    assert_eq!(m.start_angle_cdeg, 27000);
    assert_eq!(m.end_angle_cdeg, None);
    assert_eq!(m.points.len(), 47);
    assert_eq!(f.span_cdeg, 2250);
    assert_eq!(f.samples.len(), 47);
    // Point 1: no return at 270.00° clockwise = 90° counter-clockwise.
    assert_eq!(f.samples[0].range_mm, 0.0);
    assert_close(f.samples[0].angle_deg, 90.0);
    // Point 2: signal 70, 8506 × 0.25 mm, at 270° + 22.5°/47 clockwise.
    assert_eq!(f.samples[1].intensity, 70.0);
    assert_eq!(f.samples[1].range_mm, 2126.5);
    assert_close(f.samples[1].angle_deg, 90.0 - 22.5 / 47.0);
    // Point 47: signal 94, 24114 × 0.25 mm.
    assert_eq!(f.samples[46].intensity, 94.0);
    assert_eq!(f.samples[46].range_mm, 6028.5);
    assert_close(f.samples[46].angle_deg, 90.0 - 22.5 * 46.0 / 47.0);
    assert!(!f.starts_revolution());
}

#[test]
fn doc_2a_speed_fault_decodes() {
    let f = decode_one(&DELTA_2A_SPEED_FAULT);
    assert_eq!(f.version, 0x00);
    assert_eq!(f.check, CheckKind::Sum16);
    assert_eq!(
        f.message,
        Delta2Message::SpeedFault {
            speed_x20_rps: 0x69
        }
    );
    assert_close(f.speed_rps().unwrap(), 5.25);
    assert!(f.samples.is_empty());
    assert!(!f.starts_revolution());
}

#[test]
fn doc_2d_measurement_decodes_3n7_layout() {
    let f = decode_one(&DELTA_2D_MEASUREMENT);
    assert_eq!(f.version, 0x10);
    assert_eq!(f.check, CheckKind::Sum16);
    let m = measurement(&f);
    assert_eq!(m.speed_x20_rps, 0x78);
    assert_close(f.speed_rps().unwrap(), 6.0);
    assert_eq!(m.zero_offset_cdeg, 81);
    assert_eq!(m.start_angle_cdeg, 6780);
    assert_eq!(m.end_angle_cdeg, Some(8984));
    assert_eq!(m.points.len(), 30);
    assert_eq!(
        m.points[0],
        Delta2Point {
            signal: 0x9C,
            distance_q2: 0x0855
        }
    );
    assert_eq!(f.samples[0].range_mm, 533.25);
    // Start and end angle are the first and last points' (clockwise → ours).
    assert_close(f.samples[0].angle_deg, 360.0 - 67.80);
    assert_close(f.samples[29].angle_deg, 360.0 - 89.84);
    assert_eq!(f.span_cdeg, 8984 - 6780);
}

#[test]
fn doc_2d_speed_fault_corrected_passes_printed_fails() {
    let f = decode_one(&DELTA_2D_SPEED_FAULT);
    assert_eq!(f.version, 0x10);
    assert_eq!(
        f.message,
        Delta2Message::SpeedFault {
            speed_x20_rps: 0x9E
        }
    );
    assert_close(f.speed_rps().unwrap(), 7.9);
    let (frames, stats, buffered) = decode_all(&DELTA_2D_SPEED_FAULT_AS_PRINTED);
    assert!(frames.is_empty());
    assert_eq!(stats.checksum_failures, 1);
    assert_eq!(
        stats.bytes_skipped + buffered as u64,
        DELTA_2D_SPEED_FAULT_AS_PRINTED.len() as u64
    );
}

#[test]
fn doc_1a_version_0_frame_uses_the_sum() {
    let f = decode_one(&DELTA_1A_MEASUREMENT);
    assert_eq!(f.version, 0x00);
    assert_eq!(f.check, CheckKind::Sum16);
    let m = measurement(&f);
    assert_eq!(m.points.len(), 22);
    assert_close(f.speed_rps().unwrap(), 6.05);
    assert_eq!(m.zero_offset_cdeg, 64);
    assert_eq!(m.start_angle_cdeg, 29250);
    assert_eq!(
        (f.samples[0].range_mm, f.samples[0].intensity),
        (347.25, 60.0)
    );
    assert_eq!(f.samples[1].range_mm, 354.5);
    assert_eq!(f.samples[21].range_mm, 369.5);
}

#[test]
fn encoder_reproduces_every_doc_frame() {
    for bytes in ALL_DOC_FRAMES {
        let f = decode_one(bytes);
        let mut out = vec![0x55]; // Appends after what is there.
        encode_frame(f.version, &f.message, f.check, &mut out).unwrap();
        assert_eq!(&out[1..], bytes);
    }
}

#[test]
fn crc16_frames_are_accepted_and_recorded() {
    let doc = decode_one(&DELTA_2A_MEASUREMENT);
    let mut bytes = Vec::new();
    encode_frame(0, &doc.message, CheckKind::Crc16Modbus, &mut bytes).unwrap();
    // The check differs from the sum, so this really exercises the CRC path.
    assert_ne!(bytes[bytes.len() - 2..], DELTA_2A_MEASUREMENT[154..]);
    let f = decode_one(&bytes);
    assert_eq!(f.check, CheckKind::Crc16Modbus);
    assert_eq!(f.message, doc.message);
    assert_eq!(f.samples, doc.samples);

    let mut strict = Delta2Decoder::with_config(Delta2Config {
        accept_crc16: false,
        ..Delta2Config::default()
    });
    let mut out = Vec::new();
    strict.feed(&bytes, &mut out);
    assert!(out.is_empty());
    assert_eq!(strict.stats().checksum_failures, 1);
}

#[test]
fn the_doc_2a_fault_frame_crc_is_not_its_check() {
    // The sheet: the CRC-16/MODBUS of the 2A fault frame would be 0xC949, not the 0x022C it
    // carries; the decoder accepts it as a sum.
    assert_eq!(
        railcal::device::lidar::delta2::crc16_modbus(&DELTA_2A_SPEED_FAULT[..9]),
        0xC949
    );
}

#[test]
fn bad_checksum_is_counted_then_resynced() {
    let mut bad = DELTA_2A_MEASUREMENT;
    bad[20] ^= 0x01;
    let stream = [&DELTA_2A_SPEED_FAULT[..], &bad, &DELTA_2A_MEASUREMENT].concat();
    let (frames, stats, buffered) = decode_all(&stream);
    assert_eq!(frames.len(), 2);
    assert!(matches!(
        frames[0].message,
        Delta2Message::SpeedFault { .. }
    ));
    assert_eq!(frames[1], decode_one(&DELTA_2A_MEASUREMENT));
    assert_eq!(stats.checksum_failures, 1);
    assert_eq!(stats.frames_ok, 2);
    assert_eq!(stats.bytes_skipped, bad.len() as u64);
    assert_eq!(buffered, 0);
}

#[test]
fn bad_length_is_counted_then_resynced() {
    let mut bad = DELTA_2A_MEASUREMENT;
    bad[2] = 0x9B; // Frame length no longer parameter length + 8.
    let stream = [&bad[..], &DELTA_2D_MEASUREMENT].concat();
    let (frames, stats, _) = decode_all(&stream);
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0], decode_one(&DELTA_2D_MEASUREMENT));
    assert_eq!(stats.malformed_frames, 1);
    assert_eq!(stats.bytes_skipped, bad.len() as u64);
}

#[test]
fn impossible_measurement_layout_is_malformed() {
    // 6 parameter bytes: N_p ≡ 0 (mod 3) fits neither layout, even with a good check.
    let msg = Delta2Message::Other {
        command: 0xAD,
        params: vec![0x82, 0, 0, 0, 0, 0],
    };
    let mut bytes = Vec::new();
    encode_frame(1, &msg, CheckKind::Sum16, &mut bytes).unwrap();
    let (frames, stats, _) = decode_all(&bytes);
    assert!(frames.is_empty());
    assert_eq!(stats.malformed_frames, 1);
    assert_eq!(stats.checksum_failures, 0);
}

#[test]
fn frame_that_starts_inside_a_truncated_one_is_found() {
    // A frame cut short: its claimed length swallows the start of the next one.
    let stream = [
        &DELTA_2A_MEASUREMENT[..60],
        &DELTA_1A_MEASUREMENT,
        &[0; 100],
    ]
    .concat();
    let (frames, stats, _) = decode_all(&stream);
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0], decode_one(&DELTA_1A_MEASUREMENT));
    assert_eq!(stats.checksum_failures, 1);
}

#[test]
fn garbage_is_skipped_and_counted() {
    let garbage: Vec<u8> = (0..200u8).filter(|&b| b != 0xAA).collect();
    let stream = [&garbage[..], &DELTA_2A_MEASUREMENT, &garbage].concat();
    let (frames, stats, buffered) = decode_all(&stream);
    assert_eq!(frames.len(), 1);
    assert_eq!(stats.bytes_skipped, 2 * garbage.len() as u64);
    assert_eq!(buffered, 0);
}

#[test]
fn incomplete_frame_waits_in_the_buffer() {
    let mut d = Delta2Decoder::new();
    let mut out = Vec::new();
    d.feed(&DELTA_2A_MEASUREMENT[..100], &mut out);
    assert!(out.is_empty());
    assert_eq!(d.buffered_len(), 100);
    assert_eq!(d.stats(), DecoderStats::default());
    d.feed(&DELTA_2A_MEASUREMENT[100..], &mut out);
    assert_eq!(out.len(), 1);
    assert_eq!(d.buffered_len(), 0);
}

#[test]
fn other_commands_are_kept() {
    let msg = Delta2Message::Other {
        command: 0xA9,
        params: vec![1, 2, 3],
    };
    let mut bytes = Vec::new();
    encode_frame(1, &msg, CheckKind::Sum16, &mut bytes).unwrap();
    let f = decode_one(&bytes);
    assert_eq!(f.message, msg);
    let health = Delta2Message::Health { error_code: 2 };
    bytes.clear();
    encode_frame(1, &health, CheckKind::Sum16, &mut bytes).unwrap();
    assert_eq!(decode_one(&bytes).message, health);
}

#[test]
fn encoder_refuses_oversized_frames() {
    let m = Delta2Measurement {
        points: vec![Delta2Point::default(); 400],
        ..Delta2Measurement::default()
    };
    let mut out = vec![7];
    assert!(
        encode_frame(
            1,
            &Delta2Message::Measurement(m),
            CheckKind::Sum16,
            &mut out
        )
        .is_err()
    );
    assert_eq!(out, [7]);
}

#[test]
fn start_angle_zero_marks_a_new_revolution() {
    let m = Delta2Measurement {
        speed_x20_rps: 120,
        start_angle_cdeg: 0,
        points: vec![Delta2Point::default(); 5],
        ..Delta2Measurement::default()
    };
    let mut bytes = Vec::new();
    encode_frame(
        1,
        &Delta2Message::Measurement(m),
        CheckKind::Sum16,
        &mut bytes,
    )
    .unwrap();
    assert!(decode_one(&bytes).starts_revolution());
    assert!(!decode_one(&DELTA_1A_MEASUREMENT).starts_revolution());
}

/// A 3N+5 frame with `n` points of range 1000 mm at this start angle.
fn frame_at(start_angle_cdeg: u16, n: usize) -> Vec<u8> {
    let m = Delta2Measurement {
        speed_x20_rps: 120,
        zero_offset_cdeg: -12,
        start_angle_cdeg,
        end_angle_cdeg: None,
        points: vec![
            Delta2Point {
                signal: 50,
                distance_q2: 4000
            };
            n
        ],
    };
    let mut bytes = Vec::new();
    encode_frame(
        1,
        &Delta2Message::Measurement(m),
        CheckKind::Sum16,
        &mut bytes,
    )
    .unwrap();
    bytes
}

#[test]
fn delta_2g_span_of_24_degrees_is_inferred() {
    // 2G: 15 frames of 24°. 48° is a multiple of 24° but not of 22.5°.
    let (frames, _, _) = decode_all(&[frame_at(0, 20), frame_at(4800, 20)].concat());
    assert_eq!(frames[1].span_cdeg, 2400);
    let s = &frames[1].samples;
    assert_close(s[0].angle_deg - s[1].angle_deg, 24.0 / 20.0);
    // 2A: 45° is a multiple of 22.5° only.
    let (frames, _, _) = decode_all(&frame_at(4500, 20));
    assert_eq!(frames[0].span_cdeg, 2250);
    // Fixed span overrides the inference.
    let mut d = Delta2Decoder::with_config(Delta2Config {
        span: FrameSpan::Fixed(2400),
        ..Delta2Config::default()
    });
    let mut out = Vec::new();
    d.feed(&frame_at(4500, 20), &mut out);
    assert_eq!(out[0].span_cdeg, 2400);
}

/// A revolution-ordered stream of `frames` measurement frames with random ranges, plus each
/// frame's bytes.
fn random_stream(frames: usize, points: usize, seed: u64) -> (Vec<u8>, Vec<Vec<u8>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut all = Vec::new();
    let mut each = Vec::new();
    for k in 0..frames {
        let m = Delta2Measurement {
            speed_x20_rps: rng.random_range(100..140),
            zero_offset_cdeg: rng.random_range(-200..200),
            start_angle_cdeg: (k % 16) as u16 * 2250,
            end_angle_cdeg: None,
            points: (0..points)
                .map(|_| Delta2Point {
                    signal: rng.random(),
                    distance_q2: rng.random_range(0..32000),
                })
                .collect(),
        };
        let mut bytes = Vec::new();
        encode_frame(
            1,
            &Delta2Message::Measurement(m),
            CheckKind::Sum16,
            &mut bytes,
        )
        .unwrap();
        all.extend_from_slice(&bytes);
        each.push(bytes);
    }
    (all, each)
}

#[test]
fn plausibility_tells_a_clean_stream_from_noise() {
    let (clean, _) = random_stream(64, 40, 3);
    let good = plausibility(Delta2Decoder::new(), &clean);
    assert!(good > 0.99, "{good}");
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let noise: Vec<u8> = (0..clean.len()).map(|_| rng.random()).collect();
    let bad = plausibility(Delta2Decoder::new(), &noise);
    assert!(bad < 0.05, "{bad}");
    assert_eq!(plausibility(Delta2Decoder::new(), &[]), 0.0);
}

/// Feeds `bytes` split at `cuts` (sorted offsets) into a default decoder.
fn decode_split(bytes: &[u8], cuts: &[usize]) -> (Vec<Delta2Frame>, DecoderStats, usize) {
    decode_split_with(Delta2Decoder::new(), bytes, cuts)
}

/// Feeds `bytes` split at `cuts` (sorted offsets) into `d`.
fn decode_split_with(
    mut d: Delta2Decoder,
    bytes: &[u8],
    cuts: &[usize],
) -> (Vec<Delta2Frame>, DecoderStats, usize) {
    let mut out = Vec::new();
    let mut at = 0;
    for &c in cuts.iter().chain(std::iter::once(&bytes.len())) {
        let c = c.clamp(at, bytes.len());
        d.feed(&bytes[at..c], &mut out);
        at = c;
    }
    (out, d.stats(), d.buffered_len())
}

/// A stream with everything the decoder meets: doc frames, CRC frames, corruption, noise.
fn mixed_stream(seed: u64) -> Vec<u8> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut s = Vec::new();
    for &f in &ALL_DOC_FRAMES {
        s.extend_from_slice(f);
        let noise: Vec<u8> = (0..rng.random_range(0..30))
            .map(|_| {
                if rng.random_bool(0.3) {
                    0xAA
                } else {
                    rng.random()
                }
            })
            .collect();
        s.extend_from_slice(&noise);
    }
    let mut bad = DELTA_2A_MEASUREMENT;
    bad[rng.random_range(0..bad.len())] ^= 0x10;
    s.extend_from_slice(&bad);
    let doc = decode_one(&DELTA_1A_MEASUREMENT);
    encode_frame(0, &doc.message, CheckKind::Crc16Modbus, &mut s).unwrap();
    s.extend_from_slice(&DELTA_2D_MEASUREMENT[..50]);
    s
}

#[test]
fn whole_byte_by_byte_and_split_agree() {
    let stream = mixed_stream(9);
    let whole = decode_split(&stream, &[]);
    assert!(whole.0.len() >= 6, "{}", whole.0.len());
    assert!(whole.1.checksum_failures >= 1);
    let bytewise = decode_split(&stream, &(1..stream.len()).collect::<Vec<_>>());
    assert_eq!(whole, bytewise);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn random_splits_give_the_same_frames(seed in any::<u64>(), cuts in prop::collection::vec(0usize..2000, 0..40)) {
        let stream = mixed_stream(seed);
        let mut cuts = cuts;
        cuts.sort_unstable();
        let whole = decode_split(&stream, &[]);
        prop_assert_eq!(decode_split(&stream, &cuts), whole);
    }

    #[test]
    fn random_bytes_are_accounted_for(bytes in prop::collection::vec(any::<u8>(), 0..3000)) {
        let (frames, stats, buffered) = decode_split(&bytes, &[]);
        check_invariants(&bytes, &frames, stats, buffered);
    }
}

/// What must hold for any input: every byte is in a frame, skipped or buffered, and every
/// sample is in our convention.
fn check_invariants(input: &[u8], frames: &[Delta2Frame], stats: DecoderStats, buffered: usize) {
    let mut in_frames = 0u64;
    for f in frames {
        let mut bytes = Vec::new();
        encode_frame(f.version, &f.message, f.check, &mut bytes).unwrap();
        in_frames += bytes.len() as u64;
        for s in &f.samples {
            assert!((0.0..360.0).contains(&s.angle_deg), "{s:?}");
            assert!(s.range_mm >= 0.0 && s.range_mm.is_finite(), "{s:?}");
        }
    }
    assert_eq!(stats.frames_ok, frames.len() as u64);
    assert_eq!(
        in_frames + stats.bytes_skipped + buffered as u64,
        input.len() as u64,
        "{stats:?}"
    );
}

/// Corrupts each byte with probability `p` (to a different value); returns the positions.
fn corrupt(stream: &mut [u8], p: f64, rng: &mut ChaCha8Rng) -> Vec<usize> {
    let mut hit = Vec::new();
    for (i, b) in stream.iter_mut().enumerate() {
        if rng.random_bool(p) {
            *b ^= rng.random_range(1..=255u8);
            hit.push(i);
        }
    }
    hit
}

/// The robustness target: with 1% of bytes corrupted, at least 99% of the frames
/// left untouched still decode. Prints the figure (`--nocapture`).
#[test]
fn one_percent_corruption_keeps_untouched_frames() {
    let (mut stream, each) = random_stream(20_000, 47, 11);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let hit = corrupt(&mut stream, 0.01, &mut rng);
    let hit: HashSet<usize> = hit.into_iter().collect();
    let (frames, stats, _) = decode_split(&stream, &[]);
    let decoded: HashSet<Vec<u8>> = frames
        .iter()
        .map(|f| {
            let mut b = Vec::new();
            encode_frame(f.version, &f.message, f.check, &mut b).unwrap();
            b
        })
        .collect();
    let mut offset = 0;
    let (mut untouched, mut recovered) = (0usize, 0usize);
    for bytes in &each {
        if !(offset..offset + bytes.len()).any(|i| hit.contains(&i)) {
            untouched += 1;
            if decoded.contains(bytes) {
                recovered += 1;
            }
        }
        offset += bytes.len();
    }
    let ratio = recovered as f64 / untouched as f64;
    println!(
        "Delta-2: {recovered}/{untouched} untouched frames decoded ({:.3}%), {} frames in all, {stats:?}",
        100.0 * ratio,
        each.len()
    );
    assert!(untouched > 2000, "{untouched}");
    assert!(ratio >= 0.99, "{ratio} >= 0.99?");
}

/// One random input: pure noise, or a valid stream mutated by a few random edits.
fn fuzz_input(rng: &mut ChaCha8Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    if rng.random_bool(0.2) {
        let n = rng.random_range(0..600);
        return (0..n)
            .map(|_| {
                if rng.random_bool(0.1) {
                    0xAA
                } else {
                    rng.random()
                }
            })
            .collect();
    }
    let mut s = seeds[rng.random_range(0..seeds.len())].clone();
    for _ in 0..rng.random_range(1..6) {
        let len = s.len().max(1);
        match rng.random_range(0..6) {
            0 => {
                let i = rng.random_range(0..len);
                if let Some(b) = s.get_mut(i) {
                    *b ^= 1 << rng.random_range(0..8);
                }
            }
            1 => {
                let i = rng.random_range(0..len);
                if let Some(b) = s.get_mut(i) {
                    *b = rng.random();
                }
            }
            2 => s.insert(rng.random_range(0..=s.len()), rng.random()),
            3 => {
                if !s.is_empty() {
                    s.remove(rng.random_range(0..s.len()));
                }
            }
            4 => s.truncate(rng.random_range(0..=s.len())),
            _ => {
                // Overwrite a length field with something wild.
                if s.len() > 8 {
                    let i = rng.random_range(0..s.len() - 1);
                    s[i] = 0;
                    s[i + 1] = rng.random();
                }
            }
        }
    }
    s
}

/// Runs `n` random and mutated inputs through the decoder, each split at random points,
/// checking the invariants (a panic fails the test).
fn fuzz(n: usize, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut seeds: Vec<Vec<u8>> = ALL_DOC_FRAMES.iter().map(|f| f.to_vec()).collect();
    seeds.push(mixed_stream(1));
    seeds.push(random_stream(3, 20, 2).0);
    let mut accepted = 0usize;
    for _ in 0..n {
        let input = fuzz_input(&mut rng, &seeds);
        let mut cuts: Vec<usize> = (0..rng.random_range(0..4))
            .map(|_| rng.random_range(0..=input.len()))
            .collect();
        cuts.sort_unstable();
        let config = Delta2Config {
            span: if rng.random_bool(0.5) {
                FrameSpan::Auto
            } else {
                FrameSpan::Fixed(rng.random())
            },
            accept_crc16: rng.random_bool(0.8),
        };
        let (frames, stats, buffered) =
            decode_split_with(Delta2Decoder::with_config(config), &input, &cuts);
        accepted += frames.len();
        check_invariants(&input, &frames, stats, buffered);
    }
    // Not vacuous: mutated streams still hold many good frames.
    assert!(accepted > n / 5, "{accepted} frames from {n} inputs");
}

/// The 10^6-input no-panic target (about 1.5 s). Alone:
/// `cargo test --test suite lidar_delta2::fuzz_million`.
#[test]
fn fuzz_million() {
    fuzz(1_000_000, 22);
}
