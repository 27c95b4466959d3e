//! Corruption figures for both lidar decoders: a long valid stream, a fraction of its bytes
//! replaced by random different values, then the share of the frames left untouched that
//! still decode (the target: >= 99% at 1%), and how many corrupted frames slipped
//! through their check (a 16-bit sum or an 8-bit CRC cannot catch everything).
//!
//! Run: `cargo run --release --example lidar_corruption`.

use std::collections::HashSet;

use railcal::device::lidar::Decoder;
use railcal::device::lidar::delta2::{
    CheckKind, Delta2Decoder, Delta2Measurement, Delta2Message, Delta2Point,
};
use railcal::device::lidar::ldrobot::{self, LdDecoder, LdMeasurement, LdMessage, LdPoint};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Frames per stream.
const FRAMES: usize = 50_000;
/// Byte corruption rates tried.
const RATES: [f64; 4] = [0.001, 0.01, 0.03, 0.1];

/// Each frame's bytes, every frame distinct.
fn delta2_frames(rng: &mut ChaCha8Rng) -> Vec<Vec<u8>> {
    (0..FRAMES)
        .map(|k| {
            let m = Delta2Measurement {
                speed_x20_rps: 130,
                zero_offset_cdeg: 135,
                start_angle_cdeg: (k % 16) as u16 * 2250,
                end_angle_cdeg: None,
                points: (0..47)
                    .map(|_| Delta2Point {
                        signal: rng.random(),
                        distance_q2: rng.random_range(0..32000),
                    })
                    .collect(),
            };
            let mut b = Vec::new();
            railcal::device::lidar::delta2::encode_frame(
                1,
                &Delta2Message::Measurement(m),
                CheckKind::Sum16,
                &mut b,
            )
            .expect("a 47-point frame fits");
            b
        })
        .collect()
}

fn ld_frames(rng: &mut ChaCha8Rng) -> Vec<Vec<u8>> {
    (0..FRAMES)
        .map(|k| {
            let start = (k as u32 * 960) % 36000;
            let mut points = [LdPoint::default(); ldrobot::POINTS];
            for p in &mut points {
                *p = LdPoint {
                    distance_mm: rng.random_range(0..12000),
                    intensity: rng.random(),
                };
            }
            let m = LdMeasurement {
                ver_len: ldrobot::VER_LEN,
                speed_deg_per_s: 3600,
                start_angle_cdeg: start as u16,
                end_angle_cdeg: ((start + 880) % 36000) as u16,
                points,
                timestamp_ms: (k % 30000) as u16,
            };
            let mut b = Vec::new();
            ldrobot::encode_frame(&LdMessage::Measurement(m), &mut b);
            b
        })
        .collect()
}

/// Corrupts the concatenated frames at `rate`, decodes them with `decode` (which returns
/// each accepted frame re-encoded) and prints the figures.
fn report(name: &str, frames: &[Vec<u8>], rate: f64, decode: impl Fn(&[u8]) -> Vec<Vec<u8>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut stream = frames.concat();
    let mut hit = HashSet::new();
    for (i, b) in stream.iter_mut().enumerate() {
        if rng.random_bool(rate) {
            *b ^= rng.random_range(1..=255u8);
            hit.insert(i);
        }
    }
    let decoded: HashSet<Vec<u8>> = decode(&stream).into_iter().collect();
    let originals: HashSet<&Vec<u8>> = frames.iter().collect();
    let (mut untouched, mut recovered, mut offset) = (0usize, 0usize, 0usize);
    for f in frames {
        if !(offset..offset + f.len()).any(|i| hit.contains(&i)) {
            untouched += 1;
            recovered += usize::from(decoded.contains(f));
        }
        offset += f.len();
    }
    let false_accepts = decoded.iter().filter(|d| !originals.contains(d)).count();
    let share = if untouched == 0 {
        "n/a".to_owned()
    } else {
        format!("{:.3}%", 100.0 * recovered as f64 / untouched as f64)
    };
    println!(
        "{name:8} {:5.1}% bytes corrupted: {recovered}/{untouched} untouched frames decoded ({share}); {false_accepts} corrupted frames passed their check",
        100.0 * rate,
    );
}

fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let delta = delta2_frames(&mut rng);
    let ld = ld_frames(&mut rng);
    for rate in RATES {
        report("Delta-2", &delta, rate, |bytes| {
            let mut d = Delta2Decoder::new();
            let mut out = Vec::new();
            d.feed(bytes, &mut out);
            out.iter()
                .filter_map(|f| {
                    let mut b = Vec::new();
                    railcal::device::lidar::delta2::encode_frame(
                        f.version, &f.message, f.check, &mut b,
                    )
                    .ok()
                    .map(|()| b)
                })
                .collect()
        });
        report("LDROBOT", &ld, rate, |bytes| {
            let mut d = LdDecoder::new();
            let mut out = Vec::new();
            d.feed(bytes, &mut out);
            out.iter()
                .map(|f| {
                    let mut b = Vec::new();
                    ldrobot::encode_frame(&f.message, &mut b);
                    b
                })
                .collect()
        });
    }
}
