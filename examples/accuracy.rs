//! Accuracy benchmark: Monte Carlo over seeded noise draws of a simulated scenario, through
//! the whole pipeline (simulated raw scans → automatic sphere finding → solver), against the
//! Cramér-Rao bound of the same noise model.
//!
//! ```sh
//! cargo run --release --example accuracy -- [--draws 200] [--scenario paper-like] [--seed 1]
//! ```
//!
//! Angle error = angle between the estimated and the true v. The bound is √trace of the
//! v-block of F⁻¹ (F: Fisher information of the range noise model at the true parameters,
//! over the sphere's clean returns of each draw, noise-free), RMS over the draws.

use std::process::ExitCode;

use nalgebra::{Point2, Point3, Vector3};
use railcal::sim;
use railcal::solver::StopPoints;
use railcal::solver::assemble::polar_to_plane;
use railcal::solver::crlb;
use railcal::solver::joint::{self, JointOptions};
use railcal::solver::paper::{self, PaperOptions};
use railcal::solver::sphere_find::{FindOptions, find_sphere};

/// Squared angle errors of one estimator, and how often it failed.
#[derive(Default)]
struct Tally {
    sum_sq_deg: f64,
    sum_reported_sq_deg: f64,
    within_3_sigma: usize,
    runs: usize,
    failures: usize,
}

impl Tally {
    fn add(&mut self, error_deg: f64, reported_sigma_deg: f64) {
        self.sum_sq_deg += error_deg * error_deg;
        self.sum_reported_sq_deg += reported_sigma_deg * reported_sigma_deg;
        self.within_3_sigma += usize::from(error_deg <= 3.0 * reported_sigma_deg);
        self.runs += 1;
    }
    fn rms_deg(&self) -> f64 {
        (self.sum_sq_deg / self.runs.max(1) as f64).sqrt()
    }
    fn reported_rms_deg(&self) -> f64 {
        (self.sum_reported_sq_deg / self.runs.max(1) as f64).sqrt()
    }
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.normalize()
        .dot(&b.normalize())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

fn parse_args() -> Result<(usize, String, u64), String> {
    let mut draws = 200;
    let mut scenario = "paper-like".to_string();
    let mut seed = 1;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a}: missing value"));
        match a.as_str() {
            "--draws" => draws = value()?.parse().map_err(|e| format!("--draws: {e}"))?,
            "--scenario" => scenario = value()?,
            "--seed" => seed = value()?.parse().map_err(|e| format!("--seed: {e}"))?,
            // `cargo bench` passes --bench to every target; nothing to do with it.
            "--bench" => {}
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok((draws, scenario, seed))
}

fn main() -> ExitCode {
    let (draws, scenario, seed0) = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("accuracy: {e}");
            return ExitCode::from(2);
        }
    };
    let Some(config) = sim::scenario(&scenario) else {
        eprintln!("accuracy: unknown scenario {scenario}");
        return ExitCode::from(2);
    };
    let noise = config.lidar.noise;
    let mut bound_known_sq = 0.0;
    let mut bound_free_sq = 0.0;
    let (mut joint_known, mut joint_free, mut paper_tally, mut naive) = (
        Tally::default(),
        Tally::default(),
        Tally::default(),
        Tally::default(),
    );
    let mut oracle_tally = Tally::default();
    let mut found = 0usize;
    let mut clean = 0usize;
    let start = std::time::Instant::now();
    for draw in 0..draws {
        let seed = seed0 + draw as u64;
        let (session, truth) = sim::simulate(&config, seed);
        let (Some(c), Some(radius)) = (truth.sphere_center_mm, truth.sphere_radius_mm) else {
            eprintln!("accuracy: scenario {scenario} has no sphere");
            return ExitCode::from(2);
        };
        let true_center = Point3::new(c[0], c[1], c[2]);
        let true_v = Vector3::new(truth.direction[0], truth.direction[1], truth.direction[2]);
        let file_radius = session.sphere_radius_mm.unwrap_or(radius);

        // The bound: noise-free clean sphere returns of this draw.
        let base = session.stops.first().map_or(0.0, |s| s.rail_mm);
        let mut oracle: Vec<StopPoints> = Vec::new();
        let exact: Vec<StopPoints> = session
            .stops
            .iter()
            .enumerate()
            .map(|(k, stop)| {
                let mut points_mm: Vec<Point2<f64>> = Vec::new();
                let mut measured_mm: Vec<Point2<f64>> = Vec::new();
                for (s, scan) in stop.scans.iter().enumerate() {
                    for (i, &angle) in scan.angle_deg.iter().enumerate() {
                        let label = &truth.labels[k][s][i];
                        if truth.sphere_hits[k][s][i]
                            && let Some(range) = label.true_range_mm
                        {
                            points_mm.push(polar_to_plane(angle, range));
                            measured_mm.push(polar_to_plane(angle, scan.range_mm[i]));
                        }
                    }
                }
                oracle.push(StopPoints {
                    stop_index: k,
                    travel_mm: stop.rail_mm - base,
                    points_mm: measured_mm,
                });
                clean += points_mm.len();
                StopPoints {
                    stop_index: k,
                    travel_mm: stop.rail_mm - base,
                    points_mm,
                }
            })
            .collect();
        let b = crlb::direction_bound_deg(&true_center, &true_v, radius, &exact, &noise, false);
        let bf = crlb::direction_bound_deg(&true_center, &true_v, radius, &exact, &noise, true);
        bound_known_sq += b * b;
        bound_free_sq += bf * bf;

        let find_opts = FindOptions {
            noise,
            ..FindOptions::default()
        };
        let detection =
            match find_sphere(&session.stops, file_radius, session.rail_toward, &find_opts) {
                Ok(d) => d,
                Err(e) => {
                    eprintln!("draw {draw} (seed {seed}): sphere not found: {e}");
                    for t in [&mut joint_known, &mut joint_free, &mut paper_tally] {
                        t.failures += 1;
                    }
                    continue;
                }
            };
        let stops = detection.stop_points();
        found += stops.iter().map(|s| s.points_mm.len()).sum::<usize>();
        let known = JointOptions {
            noise: Some(noise),
            rail_toward: session.rail_toward,
            ..JointOptions::with_radius(file_radius)
        };
        let free = JointOptions {
            free_radius: true,
            ..known.clone()
        };
        let paper_opts = PaperOptions {
            radius_mm: file_radius,
            rail_toward: session.rail_toward,
            ..PaperOptions::default()
        };
        for (tally, result) in [
            (&mut joint_known, joint::solve(&stops, &known)),
            (&mut joint_free, joint::solve(&stops, &free)),
            (&mut paper_tally, paper::solve(&stops, &paper_opts)),
            (&mut oracle_tally, joint::solve(&oracle, &known)),
        ] {
            match result {
                Ok(sol) => tally.add(angle_deg(&sol.direction, &true_v), sol.direction_sigma_deg),
                Err(e) => {
                    eprintln!("draw {draw} (seed {seed}): {e}");
                    tally.failures += 1;
                }
            }
        }
        naive.add(angle_deg(&Vector3::z(), &true_v), 0.0);
    }
    let elapsed = start.elapsed();
    let bound_known = (bound_known_sq / draws as f64).sqrt();
    let bound_free = (bound_free_sq / draws as f64).sqrt();

    println!(
        "scenario {scenario}: {draws} noise draws (seeds {seed0}..{}), sigma0 {} mm, grazing floor {}, quantisation {} mm",
        seed0 + draws as u64 - 1,
        noise.sigma_mm,
        noise.grazing_floor,
        noise.quantisation_mm
    );
    println!(
        "sphere finding kept {:.1} points per draw ({:.1} clean sphere returns simulated)",
        found as f64 / draws as f64,
        clean as f64 / draws as f64
    );
    println!();
    println!(
        "| estimator | RMS angle error of v (deg) | / Cramer-Rao bound | mean reported 1-sigma (deg) | within 3 reported sigma | failures |"
    );
    println!("|---|---|---|---|---|---|");
    println!("| Cramer-Rao bound, known radius | {bound_known:.4} | 1.000 | | | |");
    println!("| Cramer-Rao bound, free radius | {bound_free:.4} | 1.000 | | | |");
    let row = |name: &str, t: &Tally, bound: f64| {
        println!(
            "| {name} | {:.4} | {:.3} | {:.4} | {}/{} | {} |",
            t.rms_deg(),
            t.rms_deg() / bound,
            t.reported_rms_deg(),
            t.within_3_sigma,
            t.runs,
            t.failures
        );
    };
    row(
        "joint, known radius (railcal default)",
        &joint_known,
        bound_known,
    );
    row("joint, free radius", &joint_free, bound_free);
    row("paper (Liu et al. 2025)", &paper_tally, bound_known);
    row(
        "joint on the true sphere returns (no finder)",
        &oracle_tally,
        bound_known,
    );
    println!(
        "| v = (0,0,1), no calibration | {:.4} | {:.1} | | | |",
        naive.rms_deg(),
        naive.rms_deg() / bound_known
    );
    println!();
    println!(
        "{:.2} s for {draws} draws (simulate, find, 3 solves each)",
        elapsed.as_secs_f64()
    );
    ExitCode::SUCCESS
}
