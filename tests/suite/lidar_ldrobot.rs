//! LDROBOT decoder and encoder against the development manual's packet and the SDK's CRC
//! table (`docs/protocols.md` §2), split-independence, resync after corruption, the 1%
//! corruption figure and a no-panic fuzz loop.
//!
//! The fuzz run (10^6 random and mutated inputs, a few seconds) runs with the other tests;
//! alone: `cargo test --test suite lidar_ldrobot::fuzz_million`.

// Helpers outside #[test] functions unwrap too, as tests do (clippy.toml allows it there).
#![allow(clippy::unwrap_used)]

use std::collections::HashSet;

use proptest::prelude::*;
use railcal::device::lidar::ldrobot::{
    CRC8_TABLE, LdConfig, LdDecoder, LdFrame, LdInfo, LdMeasurement, LdMessage, LdPoint, POINTS,
    crc8, encode_frame,
};
use railcal::device::lidar::{Decoder, DecoderStats, ScanFrame, plausibility};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// LD06/LD19 development manual example (docs/protocols.md §2.4): 12 points, 324.27° to
/// 334.70°, timestamp 6714 ms, CRC 0x50.
const LD06_MANUAL_EXAMPLE: [u8; 47] = [
    0x54, 0x2C, 0x68, 0x08, 0xAB, 0x7E, 0xE0, 0x00, 0xE4, 0xDC, 0x00, 0xE2, 0xD9, 0x00, 0xE5, 0xD5,
    0x00, 0xE3, 0xD3, 0x00, 0xE4, 0xD0, 0x00, 0xE9, 0xCD, 0x00, 0xE4, 0xCA, 0x00, 0xE2, 0xC7, 0x00,
    0xE9, 0xC5, 0x00, 0xE5, 0xC2, 0x00, 0xE5, 0xC0, 0x00, 0xE5, 0xBE, 0x82, 0x3A, 0x1A, 0x50,
];

/// The start command as KAI writes it (host to device; only its CRC is checked here).
const LD_CMD_START: [u8; 8] = [0x54, 0xA0, 0x04, 0x00, 0x00, 0x00, 0x00, 0x5E];
/// The LDROBOT SDK's `CrcTable`, as printed in docs/protocols.md §2.2.
const DOC_CRC_TABLE: [u8; 256] = [
    0x00, 0x4d, 0x9a, 0xd7, 0x79, 0x34, 0xe3, 0xae, 0xf2, 0xbf, 0x68, 0x25, 0x8b, 0xc6, 0x11, 0x5c,
    0xa9, 0xe4, 0x33, 0x7e, 0xd0, 0x9d, 0x4a, 0x07, 0x5b, 0x16, 0xc1, 0x8c, 0x22, 0x6f, 0xb8, 0xf5,
    0x1f, 0x52, 0x85, 0xc8, 0x66, 0x2b, 0xfc, 0xb1, 0xed, 0xa0, 0x77, 0x3a, 0x94, 0xd9, 0x0e, 0x43,
    0xb6, 0xfb, 0x2c, 0x61, 0xcf, 0x82, 0x55, 0x18, 0x44, 0x09, 0xde, 0x93, 0x3d, 0x70, 0xa7, 0xea,
    0x3e, 0x73, 0xa4, 0xe9, 0x47, 0x0a, 0xdd, 0x90, 0xcc, 0x81, 0x56, 0x1b, 0xb5, 0xf8, 0x2f, 0x62,
    0x97, 0xda, 0x0d, 0x40, 0xee, 0xa3, 0x74, 0x39, 0x65, 0x28, 0xff, 0xb2, 0x1c, 0x51, 0x86, 0xcb,
    0x21, 0x6c, 0xbb, 0xf6, 0x58, 0x15, 0xc2, 0x8f, 0xd3, 0x9e, 0x49, 0x04, 0xaa, 0xe7, 0x30, 0x7d,
    0x88, 0xc5, 0x12, 0x5f, 0xf1, 0xbc, 0x6b, 0x26, 0x7a, 0x37, 0xe0, 0xad, 0x03, 0x4e, 0x99, 0xd4,
    0x7c, 0x31, 0xe6, 0xab, 0x05, 0x48, 0x9f, 0xd2, 0x8e, 0xc3, 0x14, 0x59, 0xf7, 0xba, 0x6d, 0x20,
    0xd5, 0x98, 0x4f, 0x02, 0xac, 0xe1, 0x36, 0x7b, 0x27, 0x6a, 0xbd, 0xf0, 0x5e, 0x13, 0xc4, 0x89,
    0x63, 0x2e, 0xf9, 0xb4, 0x1a, 0x57, 0x80, 0xcd, 0x91, 0xdc, 0x0b, 0x46, 0xe8, 0xa5, 0x72, 0x3f,
    0xca, 0x87, 0x50, 0x1d, 0xb3, 0xfe, 0x29, 0x64, 0x38, 0x75, 0xa2, 0xef, 0x41, 0x0c, 0xdb, 0x96,
    0x42, 0x0f, 0xd8, 0x95, 0x3b, 0x76, 0xa1, 0xec, 0xb0, 0xfd, 0x2a, 0x67, 0xc9, 0x84, 0x53, 0x1e,
    0xeb, 0xa6, 0x71, 0x3c, 0x92, 0xdf, 0x08, 0x45, 0x19, 0x54, 0x83, 0xce, 0x60, 0x2d, 0xfa, 0xb7,
    0x5d, 0x10, 0xc7, 0x8a, 0x24, 0x69, 0xbe, 0xf3, 0xaf, 0xe2, 0x35, 0x78, 0xd6, 0x9b, 0x4c, 0x01,
    0xf4, 0xb9, 0x6e, 0x23, 0x8d, 0xc0, 0x17, 0x5a, 0x06, 0x4b, 0x9c, 0xd1, 0x7f, 0x32, 0xe5, 0xa8,
];

/// Angle tolerance, degrees (interpolation in f64).
const ANGLE_TOL: f64 = 1e-9;

fn assert_close(a: f64, b: f64) {
    assert!((a - b).abs() < ANGLE_TOL, "{a} vs {b}");
}

/// Feeds `bytes` split at `cuts` (sorted offsets) into `decoder`.
fn decode_split_with(
    mut d: LdDecoder,
    bytes: &[u8],
    cuts: &[usize],
) -> (Vec<LdFrame>, DecoderStats, usize) {
    let mut out = Vec::new();
    let mut at = 0;
    for &c in cuts.iter().chain(std::iter::once(&bytes.len())) {
        let c = c.clamp(at, bytes.len());
        d.feed(&bytes[at..c], &mut out);
        at = c;
    }
    (out, d.stats(), d.buffered_len())
}

fn decode_split(bytes: &[u8], cuts: &[usize]) -> (Vec<LdFrame>, DecoderStats, usize) {
    decode_split_with(LdDecoder::new(), bytes, cuts)
}

fn decode_all(bytes: &[u8]) -> (Vec<LdFrame>, DecoderStats, usize) {
    decode_split(bytes, &[])
}

fn decode_one(bytes: &[u8]) -> LdFrame {
    let (mut frames, stats, buffered) = decode_all(bytes);
    assert_eq!(frames.len(), 1, "{stats:?}");
    assert_eq!((stats.bytes_skipped, buffered), (0, 0));
    frames.pop().unwrap()
}

fn measurement(f: &LdFrame) -> LdMeasurement {
    match f.message {
        LdMessage::Measurement(m) => m,
        other => panic!("not a measurement: {other:?}"),
    }
}

fn encode(message: &LdMessage) -> Vec<u8> {
    let mut out = Vec::new();
    encode_frame(message, &mut out);
    out
}

#[test]
fn crc_table_matches_the_sdk() {
    assert_eq!(CRC8_TABLE, DOC_CRC_TABLE);
    assert_eq!(crc8(&LD06_MANUAL_EXAMPLE[..46]), 0x50);
    // The command frames' CRCs from KAI (start, stop, set speed).
    assert_eq!(crc8(&LD_CMD_START[..7]), LD_CMD_START[7]);
    assert_eq!(crc8(&[0x54, 0xA1, 0x04, 0, 0, 0, 0]), 0x4A);
    assert_eq!(crc8(&[0x54, 0xA2, 0x04, 0x70, 0x08, 0, 0]), 0xA1);
}

#[test]
fn manual_example_decodes() {
    let f = decode_one(&LD06_MANUAL_EXAMPLE);
    let m = measurement(&f);
    assert_eq!(m.ver_len, 0x2C);
    assert_eq!(m.speed_deg_per_s, 2152);
    assert_close(f.speed_hz().unwrap(), 2152.0 / 360.0);
    assert_eq!(m.start_angle_cdeg, 32427);
    assert_eq!(m.end_angle_cdeg, 33470);
    assert_eq!(m.timestamp_ms, 6714);
    assert_eq!(f.timestamp_ms(), Some(6714));
    assert_eq!(
        m.points[0],
        LdPoint {
            distance_mm: 224,
            intensity: 228
        }
    );
    assert_eq!(
        m.points[11],
        LdPoint {
            distance_mm: 192,
            intensity: 229
        }
    );
    assert_eq!(f.samples.len(), POINTS);
    // Clockwise 324.27° → 35.73° ours; step (334.70 − 324.27)/11 ≈ 0.948°.
    assert_close(f.samples[0].angle_deg, 360.0 - 324.27);
    assert_close(f.samples[11].angle_deg, 360.0 - 334.70);
    assert_close(
        f.samples[0].angle_deg - f.samples[1].angle_deg,
        (334.70 - 324.27) / 11.0,
    );
    assert_eq!(
        (f.samples[0].range_mm, f.samples[0].intensity),
        (224.0, 228.0)
    );
    assert_eq!(f.samples[11].range_mm, 192.0);
    assert!(!f.starts_revolution());
}

#[test]
fn encoder_reproduces_the_manual_example() {
    let f = decode_one(&LD06_MANUAL_EXAMPLE);
    let mut out = vec![0x99];
    encode_frame(&f.message, &mut out);
    assert_eq!(&out[1..], LD06_MANUAL_EXAMPLE);
}

#[test]
fn angles_wrap_through_360_inside_a_packet() {
    let m = LdMeasurement {
        speed_deg_per_s: 3600,
        start_angle_cdeg: 35500,
        end_angle_cdeg: 500,
        points: [LdPoint {
            distance_mm: 1000,
            intensity: 200,
        }; POINTS],
        ..LdMeasurement::default()
    };
    let f = decode_one(&encode(&LdMessage::Measurement(m)));
    // Clockwise 355° .. 5° → ours 5° down through 0 to 355°, steps of 10/11°.
    assert_close(f.samples[0].angle_deg, 5.0);
    assert_close(f.samples[11].angle_deg, 355.0);
    for pair in f.samples.windows(2) {
        let step = (pair[0].angle_deg - pair[1].angle_deg).rem_euclid(360.0);
        assert_close(step, 10.0 / 11.0);
    }
    assert!(
        f.samples
            .iter()
            .all(|s| (0.0..360.0).contains(&s.angle_deg))
    );
}

#[test]
fn health_and_info_packets_round_trip() {
    for message in [
        LdMessage::Health { error_code: 0x02 },
        LdMessage::Info(LdInfo {
            speed_deg_per_s: 3600,
            product_version: 0x0102,
            serial_high: 0xDEAD_BEEF,
            serial_low: 7,
            hardware_version: 3,
            firmware_version: 0x0001_0203,
        }),
    ] {
        let bytes = encode(&message);
        let f = decode_one(&bytes);
        assert_eq!(f.message, message);
        assert!(f.samples.is_empty());
    }
    assert_eq!(encode(&LdMessage::Health { error_code: 1 }).len(), 4);
    assert_eq!(
        encode(&LdMessage::Info(LdInfo::default())).len(),
        railcal::device::lidar::ldrobot::INFO_LEN
    );
}

#[test]
fn ardupilot_style_ver_len_needs_the_lenient_option() {
    // ArduPilot's simulator sets only the point count (12) in VerLen.
    let m = LdMeasurement {
        ver_len: 0x0C,
        ..measurement(&decode_one(&LD06_MANUAL_EXAMPLE))
    };
    let bytes = encode(&LdMessage::Measurement(m));
    let (frames, stats, _) = decode_all(&bytes);
    assert!(frames.is_empty());
    // Not a packet start for the strict decoder: skipped, not counted as a failure.
    assert_eq!(stats.checksum_failures, 0);
    assert_eq!(stats.bytes_skipped, bytes.len() as u64);
    let lenient = LdDecoder::with_config(LdConfig {
        any_packet_type: true,
    });
    let (frames, _, _) = decode_split_with(lenient, &bytes, &[]);
    assert_eq!(frames.len(), 1);
    assert_eq!(measurement(&frames[0]), m);
    // And the lenient decoder still takes the real 0x2C.
    let lenient = LdDecoder::with_config(LdConfig {
        any_packet_type: true,
    });
    assert_eq!(
        decode_split_with(lenient, &LD06_MANUAL_EXAMPLE, &[])
            .0
            .len(),
        1
    );
}

#[test]
fn bad_crc_is_counted_then_resynced() {
    let mut bad = LD06_MANUAL_EXAMPLE;
    bad[10] ^= 0x40;
    let stream = [&bad[..], &LD06_MANUAL_EXAMPLE].concat();
    let (frames, stats, buffered) = decode_all(&stream);
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0], decode_one(&LD06_MANUAL_EXAMPLE));
    assert_eq!(stats.checksum_failures, 1);
    assert_eq!(stats.bytes_skipped, bad.len() as u64);
    assert_eq!(buffered, 0);
}

#[test]
fn packet_starting_inside_a_truncated_one_is_found() {
    let stream = [&LD06_MANUAL_EXAMPLE[..20], &LD06_MANUAL_EXAMPLE, &[0u8; 60]].concat();
    let (frames, stats, _) = decode_all(&stream);
    assert_eq!(frames.len(), 1);
    assert_eq!(stats.checksum_failures, 1);
    assert_eq!(stats.bytes_skipped, 20 + 60);
}

#[test]
fn header_byte_without_kind_is_skipped() {
    let stream = [&[0x54, 0x00, 0x54, 0x54][..], &LD06_MANUAL_EXAMPLE].concat();
    let (frames, stats, _) = decode_all(&stream);
    assert_eq!(frames.len(), 1);
    assert_eq!(stats.bytes_skipped, 4);
    assert_eq!(stats.checksum_failures, 0);
}

#[test]
fn incomplete_packet_waits_in_the_buffer() {
    let mut d = LdDecoder::new();
    let mut out = Vec::new();
    d.feed(&LD06_MANUAL_EXAMPLE[..1], &mut out);
    assert_eq!(d.buffered_len(), 1);
    d.feed(&LD06_MANUAL_EXAMPLE[1..30], &mut out);
    assert_eq!(d.buffered_len(), 30);
    assert!(out.is_empty());
    d.feed(&LD06_MANUAL_EXAMPLE[30..], &mut out);
    assert_eq!(out.len(), 1);
    assert_eq!(d.buffered_len(), 0);
}

/// `packets` measurement packets sweeping clockwise at 10 Hz with random ranges and unique
/// timestamps, plus each packet's bytes.
fn random_stream(packets: usize, seed: u64) -> (Vec<u8>, Vec<Vec<u8>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut all = Vec::new();
    let mut each = Vec::new();
    let span = 1200u32; // 12° per packet.
    for k in 0..packets {
        let start = (k as u32 * (span + 100)) % 36000;
        let mut points = [LdPoint::default(); POINTS];
        for p in &mut points {
            *p = LdPoint {
                distance_mm: rng.random_range(0..12000),
                intensity: rng.random(),
            };
        }
        let m = LdMeasurement {
            ver_len: 0x2C,
            speed_deg_per_s: rng.random_range(3500..3700),
            start_angle_cdeg: start as u16,
            end_angle_cdeg: ((start + span) % 36000) as u16,
            points,
            timestamp_ms: (k % 30000) as u16,
        };
        let bytes = encode(&LdMessage::Measurement(m));
        all.extend_from_slice(&bytes);
        each.push(bytes);
    }
    (all, each)
}

#[test]
fn plausibility_tells_a_clean_stream_from_noise() {
    let (clean, _) = random_stream(100, 3);
    let good = plausibility(LdDecoder::new(), &clean);
    assert!(good > 0.99, "{good}");
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let noise: Vec<u8> = (0..clean.len()).map(|_| rng.random()).collect();
    let bad = plausibility(LdDecoder::new(), &noise);
    assert!(bad < 0.05, "{bad}");
}

/// A stream with everything the decoder meets: good packets, status packets, corruption,
/// noise with many header bytes, and a truncated tail.
fn mixed_stream(seed: u64) -> Vec<u8> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (good, each) = random_stream(6, seed);
    let mut s = Vec::new();
    for p in &each {
        s.extend_from_slice(p);
        let noise: Vec<u8> = (0..rng.random_range(0..20))
            .map(|_| match rng.random_range(0..4) {
                0 => 0x54,
                1 => 0x2C,
                _ => rng.random(),
            })
            .collect();
        s.extend_from_slice(&noise);
    }
    s.extend_from_slice(&LD06_MANUAL_EXAMPLE);
    encode_frame(&LdMessage::Health { error_code: 1 }, &mut s);
    encode_frame(&LdMessage::Info(LdInfo::default()), &mut s);
    let mut bad = LD06_MANUAL_EXAMPLE;
    bad[rng.random_range(0..bad.len())] ^= 0x08;
    s.extend_from_slice(&bad);
    s.extend_from_slice(&good[..30]);
    s
}

#[test]
fn whole_byte_by_byte_and_split_agree() {
    let stream = mixed_stream(5);
    let whole = decode_split(&stream, &[]);
    assert!(whole.0.len() >= 9, "{}", whole.0.len());
    let bytewise = decode_split(&stream, &(1..stream.len()).collect::<Vec<_>>());
    assert_eq!(whole, bytewise);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn random_splits_give_the_same_frames(seed in any::<u64>(), cuts in prop::collection::vec(0usize..1000, 0..40)) {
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
fn check_invariants(input: &[u8], frames: &[LdFrame], stats: DecoderStats, buffered: usize) {
    let mut in_frames = 0u64;
    for f in frames {
        in_frames += encode(&f.message).len() as u64;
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
pub(crate) fn corrupt(stream: &mut [u8], p: f64, rng: &mut ChaCha8Rng) -> HashSet<usize> {
    let mut hit = HashSet::new();
    for (i, b) in stream.iter_mut().enumerate() {
        if rng.random_bool(p) {
            *b ^= rng.random_range(1..=255u8);
            hit.insert(i);
        }
    }
    hit
}

/// The robustness target: with 1% of bytes corrupted, at least 99% of the packets
/// left untouched still decode. Prints the figure (`--nocapture`).
#[test]
fn one_percent_corruption_keeps_untouched_frames() {
    let (mut stream, each) = random_stream(30_000, 11);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let hit = corrupt(&mut stream, 0.01, &mut rng);
    let (frames, stats, _) = decode_split(&stream, &[]);
    let decoded: HashSet<Vec<u8>> = frames.iter().map(|f| encode(&f.message)).collect();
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
        "LDROBOT: {recovered}/{untouched} untouched packets decoded ({:.3}%), {} packets in all, {stats:?}",
        100.0 * ratio,
        each.len()
    );
    assert!(untouched > 10_000, "{untouched}");
    assert!(ratio >= 0.99, "{ratio} >= 0.99?");
}

/// One random input: pure noise, or a valid stream mutated by a few random edits.
fn fuzz_input(rng: &mut ChaCha8Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    if rng.random_bool(0.2) {
        let n = rng.random_range(0..300);
        return (0..n)
            .map(|_| match rng.random_range(0..10) {
                0 => 0x54,
                1 => 0x2C,
                _ => rng.random(),
            })
            .collect();
    }
    let mut s = seeds[rng.random_range(0..seeds.len())].clone();
    for _ in 0..rng.random_range(1..6) {
        let len = s.len().max(1);
        match rng.random_range(0..5) {
            0 => {
                if let Some(b) = s.get_mut(rng.random_range(0..len)) {
                    *b ^= 1 << rng.random_range(0..8);
                }
            }
            1 => {
                if let Some(b) = s.get_mut(rng.random_range(0..len)) {
                    *b = rng.random();
                }
            }
            2 => s.insert(rng.random_range(0..=s.len()), rng.random()),
            3 => {
                if !s.is_empty() {
                    s.remove(rng.random_range(0..s.len()));
                }
            }
            _ => s.truncate(rng.random_range(0..=s.len())),
        }
    }
    s
}

/// Runs `n` random and mutated inputs through the decoder, each split at random points,
/// checking the invariants (a panic fails the test).
fn fuzz(n: usize, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let seeds = vec![
        LD06_MANUAL_EXAMPLE.to_vec(),
        mixed_stream(1),
        random_stream(4, 2).0,
        encode(&LdMessage::Info(LdInfo::default())),
    ];
    let mut accepted = 0usize;
    for _ in 0..n {
        let input = fuzz_input(&mut rng, &seeds);
        let mut cuts: Vec<usize> = (0..rng.random_range(0..4))
            .map(|_| rng.random_range(0..=input.len()))
            .collect();
        cuts.sort_unstable();
        let decoder = LdDecoder::with_config(LdConfig {
            any_packet_type: rng.random_bool(0.5),
        });
        let (frames, stats, buffered) = decode_split_with(decoder, &input, &cuts);
        accepted += frames.len();
        check_invariants(&input, &frames, stats, buffered);
    }
    // Not vacuous: mutated streams still hold many good packets.
    assert!(accepted > n / 2, "{accepted} frames from {n} inputs");
}

/// The 10^6-input no-panic target (a few seconds). Alone:
/// `cargo test --test suite lidar_ldrobot::fuzz_million`.
#[test]
fn fuzz_million() {
    fuzz(1_000_000, 22);
}
