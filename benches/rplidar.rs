//! RPLIDAR decode throughput (issue target: >= 100 MB/s): a long standard-node stream
//! (about 4 MB, 400 revolutions x 2000 nodes from the emulator), decoded in 4 KiB reads
//! to measurements and converted to samples; the same stream with 1% of bytes corrupted;
//! an express-capsule stream; and the standard stream through the general event API.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use railcal::device::lidar::LidarSample;
use railcal::device::lidar::rplidar::{Request, RplidarDecoder, RplidarEmulator};
use rand::{Rng, SeedableRng};

const REVS: usize = 400;
const NODES: usize = 2000;
const READ: usize = 4096;

fn stream(request: Request) -> Vec<u8> {
    let mut emu = RplidarEmulator::new();
    emu.receive(&request.to_bytes());
    for r in 0..REVS {
        let rev: Vec<LidarSample> = (0..NODES)
            .map(|i| {
                let a = 360.0 * i as f64 / NODES as f64;
                LidarSample {
                    angle_deg: a,
                    range_mm: 2000.0 + 900.0 * (a.to_radians() * 3.0 + r as f64).sin(),
                    intensity: (i % 64) as f64,
                }
            })
            .collect();
        emu.push_revolution(&rev);
    }
    emu.take_output()
}

fn decode(bytes: &[u8]) -> f64 {
    let mut d = RplidarDecoder::new();
    let mut out = Vec::with_capacity(2 * READ);
    let mut sum = 0.0;
    for chunk in bytes.chunks(READ) {
        out.clear();
        d.decode_measurements(chunk, &mut out);
        for m in &out {
            sum += m.to_sample().range_mm;
        }
    }
    sum
}

/// The general event API (every event and error wrapped), for comparison.
fn decode_events(bytes: &[u8]) -> usize {
    let mut d = RplidarDecoder::new();
    let mut out = Vec::with_capacity(2 * READ);
    let mut n = 0;
    for chunk in bytes.chunks(READ) {
        out.clear();
        d.decode(chunk, &mut out);
        n += out.len();
    }
    n
}

fn bench(c: &mut Criterion) {
    let standard = stream(Request::Scan);
    let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(1);
    let mut noisy = standard.clone();
    for b in noisy.iter_mut().skip(7) {
        if rng.random_bool(0.01) {
            *b ^= rng.random_range(1..=255u8);
        }
    }
    let express = stream(Request::ExpressScan {
        working_mode: 0,
        flags: 0,
        param: 0,
    });
    let mut g = c.benchmark_group("rplidar_decode");
    for (name, bytes) in [
        ("standard", &standard),
        ("standard_1pct_corrupt", &noisy),
        ("express", &express),
    ] {
        g.throughput(Throughput::Bytes(bytes.len() as u64));
        g.bench_function(name, |b| b.iter(|| decode(black_box(bytes))));
    }
    g.throughput(Throughput::Bytes(standard.len() as u64));
    g.bench_function("standard_event_api", |b| {
        b.iter(|| decode_events(black_box(&standard)))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
