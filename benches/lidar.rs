//! Decoder throughput on long valid streams (the target: >= 100 MB/s per
//! protocol): a Delta-2A stream of 47-point frames and an LD06 stream of 12-point packets,
//! each about 8 MB, fed in 4 KiB chunks as a serial port loop would. Also the revolution
//! assembler on the decoded LD06 samples.
//!
//! Run: `cargo bench --bench lidar`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use railcal::device::lidar::Decoder;
use railcal::device::lidar::delta2::{
    CheckKind, Delta2Decoder, Delta2Measurement, Delta2Message, Delta2Point,
};
use railcal::device::lidar::ldrobot::{self, LdDecoder, LdMeasurement, LdMessage, LdPoint};
use railcal::device::lidar::revolution::{Mounting, RevolutionAssembler};
use rand::{Rng, SeedableRng};

/// Bytes per stream.
const STREAM_BYTES: usize = 8 << 20;
/// Bytes per `feed` call.
const CHUNK: usize = 4096;

fn delta2_stream() -> Vec<u8> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut out = Vec::with_capacity(STREAM_BYTES + 256);
    let mut k = 0u16;
    while out.len() < STREAM_BYTES {
        let m = Delta2Measurement {
            speed_x20_rps: 130,
            zero_offset_cdeg: 135,
            start_angle_cdeg: (k % 16) * 2250,
            end_angle_cdeg: None,
            points: (0..47)
                .map(|_| Delta2Point {
                    signal: rng.random(),
                    distance_q2: rng.random_range(0..32000),
                })
                .collect(),
        };
        railcal::device::lidar::delta2::encode_frame(
            1,
            &Delta2Message::Measurement(m),
            CheckKind::Sum16,
            &mut out,
        )
        .expect("a 47-point frame fits");
        k = k.wrapping_add(1);
    }
    out
}

fn ld_stream() -> Vec<u8> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let mut out = Vec::with_capacity(STREAM_BYTES + 64);
    let mut start = 0u32;
    let mut t = 0u16;
    while out.len() < STREAM_BYTES {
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
            timestamp_ms: t,
        };
        ldrobot::encode_frame(&LdMessage::Measurement(m), &mut out);
        start = (start + 960) % 36000;
        t = (t + 1) % ldrobot::TIMESTAMP_WRAP_MS;
    }
    out
}

/// Feeds `stream` in chunks, dropping frames after each chunk; returns the frame count.
fn run<D: Decoder>(mut decoder: D, stream: &[u8]) -> usize {
    let mut frames = Vec::new();
    let mut n = 0;
    for chunk in stream.chunks(CHUNK) {
        decoder.feed(chunk, &mut frames);
        n += frames.len();
        frames.clear();
    }
    n
}

fn decoders(c: &mut Criterion) {
    let delta = delta2_stream();
    let ld = ld_stream();
    let mut g = c.benchmark_group("lidar_decode");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    g.throughput(Throughput::Bytes(delta.len() as u64));
    g.bench_function("delta2_8MB", |b| {
        b.iter(|| black_box(run(Delta2Decoder::new(), black_box(&delta))))
    });
    g.throughput(Throughput::Bytes(ld.len() as u64));
    g.bench_function("ldrobot_8MB", |b| {
        b.iter(|| black_box(run(LdDecoder::new(), black_box(&ld))))
    });
    g.finish();

    let mut frames = Vec::new();
    LdDecoder::new().feed(&ld, &mut frames);
    let samples: usize = frames.iter().map(|f| f.samples.len()).sum();
    let mut g = c.benchmark_group("lidar_assemble");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    g.throughput(Throughput::Elements(samples as u64));
    g.bench_function("ldrobot_samples", |b| {
        b.iter(|| {
            let mut a = RevolutionAssembler::new(Mounting::default());
            let mut scans = Vec::new();
            for f in &frames {
                a.push_frame(f, &mut scans);
            }
            black_box(scans.len())
        })
    });
    g.finish();
}

criterion_group!(benches, decoders);
criterion_main!(benches);
