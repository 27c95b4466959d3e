//! Speed of the numeric core: circle fit, sphere finding, the paper's and the joint solver
//! on a paper-like session (35 stops × 500 rays) and on the big case (300 stops × 2000
//! rays), and the whole `railcal solve` of the big case (read 11 MB, find, solve, write).
//!
//! `cargo bench --bench solver`

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use railcal::cli::{Output, run};
use railcal::files;
use railcal::model::Session;
use railcal::sim;
use railcal::solver::StopPoints;
use railcal::solver::circle::fit_circle;
use railcal::solver::joint::{self, JointOptions};
use railcal::solver::noise::RangeNoise;
use railcal::solver::paper::{self, PaperOptions};
use railcal::solver::sphere_find::{FindOptions, find_sphere};

fn session(scenario: &str) -> Session {
    let config = sim::scenario(scenario).expect("scenario");
    sim::simulate(&config, 7).0
}

fn sphere_points(s: &Session) -> Vec<StopPoints> {
    let r = s.sphere_radius_mm.expect("radius");
    find_sphere(&s.stops, r, s.rail_toward, &FindOptions::default())
        .expect("sphere")
        .stop_points()
}

fn benches(c: &mut Criterion) {
    let noise = RangeNoise::default();
    for scenario in ["paper-like", "big"] {
        let s = session(scenario);
        let r = s.sphere_radius_mm.expect("radius");
        let stops = sphere_points(&s);
        let middle = &stops[stops.len() / 2].points_mm;
        c.bench_function(
            &format!("{scenario}/circle fit (one stop, {} points)", middle.len()),
            |b| b.iter(|| fit_circle(black_box(middle))),
        );
        c.bench_function(&format!("{scenario}/find sphere"), |b| {
            b.iter(|| {
                find_sphere(
                    black_box(&s.stops),
                    r,
                    s.rail_toward,
                    &FindOptions::default(),
                )
            })
        });
        let joint_opts = JointOptions {
            noise: Some(noise),
            ..JointOptions::with_radius(r)
        };
        c.bench_function(&format!("{scenario}/joint solve"), |b| {
            b.iter(|| joint::solve(black_box(&stops), &joint_opts))
        });
        let paper_opts = PaperOptions {
            radius_mm: r,
            ..PaperOptions::default()
        };
        c.bench_function(&format!("{scenario}/paper solve"), |b| {
            b.iter(|| paper::solve(black_box(&stops), &paper_opts))
        });
    }

    // The whole command on the big case, as a user runs it.
    let dir = tempfile::tempdir().expect("temp dir");
    let session_path = dir.path().join("big.session.json");
    let calib_path = dir.path().join("big.calib.json");
    files::write_session(&session_path, &session("big")).expect("write");
    let size_mb = std::fs::metadata(&session_path).map_or(0.0, |m| m.len() as f64 / 1e6);
    let argv = [
        "railcal",
        "solve",
        session_path.to_str().expect("path"),
        "--out",
        calib_path.to_str().expect("path"),
        "--json",
    ];
    c.bench_function(
        &format!("big/railcal solve ({size_mb:.1} MB: read, find, solve, write)"),
        |b| {
            b.iter(|| {
                let (mut out, mut err) = (Vec::new(), Vec::new());
                let code = run(
                    argv,
                    &mut Output {
                        out: &mut out,
                        err: &mut err,
                        err_is_terminal: false,
                    },
                );
                assert_eq!(code, 0, "{}", String::from_utf8_lossy(&err));
            })
        },
    );
}

criterion_group! {
    name = solver;
    config = Criterion::default().measurement_time(Duration::from_secs(4)).sample_size(20);
    targets = benches
}
criterion_main!(solver);
