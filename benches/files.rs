//! Reading and writing session files: the 3.9 MB box_validation sample and a synthetic
//! 300 stops x 2000 rays session (about 11 MB, the big case).

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use railcal::files::{parse_session, session_to_json};
use railcal::model::{LidarInfo, Motion, RailToward, Scan, Session, Stop};
use rand::{Rng, SeedableRng};

const BOX_SAMPLE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/data/box_validation.session.json"
);
const BIG_STOPS: usize = 300;
const BIG_RAYS: usize = 2000;

/// A session shaped like a recording: 4-decimal angles, 0.25 mm ranges, integer
/// intensities, 5% dropouts.
fn big_session() -> Session {
    let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(1);
    let stops = (0..BIG_STOPS)
        .map(|k| {
            let start: f64 = rng.random_range(0.0..0.72);
            let angle_deg = (0..BIG_RAYS)
                .map(|i| ((start + 0.18 * i as f64) * 1e4).round() / 1e4)
                .collect();
            let range_mm = (0..BIG_RAYS)
                .map(|_| {
                    if rng.random_bool(0.05) {
                        0.0
                    } else {
                        (rng.random_range(200.0..8000.0f64) * 4.0).round() / 4.0
                    }
                })
                .collect();
            let intensity = (0..BIG_RAYS)
                .map(|_| f64::from(rng.random_range(0u8..255)))
                .collect();
            Stop {
                rail_mm: k as f64 * 0.5,
                scans: vec![Scan {
                    angle_deg,
                    range_mm,
                    intensity: Some(intensity),
                    t_s: None,
                }],
            }
        })
        .collect();
    Session {
        sphere_radius_mm: Some(114.0),
        rail_toward: RailToward::PlusZ,
        lidar: Some(LidarInfo {
            model: Some("bench".into()),
            ..LidarInfo::default()
        }),
        rail: None,
        notes: None,
        captured_utc: None,
        motion: Motion::StopAndGo,
        rail_track: None,
        stops,
    }
}

fn bench_files(c: &mut Criterion) {
    let mut g = c.benchmark_group("files");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    if let Ok(bytes) = std::fs::read(BOX_SAMPLE) {
        g.bench_function("parse_box_validation_3.9MB", |b| {
            b.iter(|| parse_session(black_box(&bytes), "box").expect("valid sample"))
        });
    }
    let big = session_to_json(&big_session());
    eprintln!("big session: {:.1} MB", big.len() as f64 / 1e6);
    g.bench_function("parse_big_300x2000", |b| {
        b.iter(|| parse_session(black_box(big.as_bytes()), "big").expect("valid"))
    });
    let loaded = parse_session(big.as_bytes(), "big").expect("valid");
    g.bench_function("write_big_300x2000", |b| {
        b.iter(|| session_to_json(black_box(&loaded.session)))
    });
    g.finish();
}

criterion_group!(benches, bench_files);
criterion_main!(benches);
