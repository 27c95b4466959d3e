//! Accuracy of measuring a known box (the paper's section 2.2): the simulated 300 × 200 ×
//! 220 mm box on a table, scanned every 1 mm (500 stops), over seeded noise draws,
//! measured with the true rail direction and with v = (0, 0, 1).
//!
//! ```sh
//! cargo run --release --example box_accuracy -- [--draws 50] [--seed 1]
//! ```
//!
//! Reported per estimator: the height (table to top) error and the right-angle errors
//! (the 5 pairs among table, top and the two scanned faces that should be 90°), as mean
//! and RMS, and how often the error lies within 3 reported (fit) sigma.

use std::process::ExitCode;

use nalgebra::Vector3;
use railcal::sim::{self, BoxOnTable};
use railcal::solver::measure::{MeasureOptions, angle_between_rad, measure_stops};

#[derive(Default)]
struct Stats {
    n: usize,
    sum: f64,
    sum_sq: f64,
    within_3_sigma: usize,
    max_abs: f64,
}

impl Stats {
    fn add(&mut self, error: f64, sigma: f64) {
        self.n += 1;
        self.sum += error;
        self.sum_sq += error * error;
        self.within_3_sigma += usize::from(error.abs() <= 3.0 * sigma);
        self.max_abs = self.max_abs.max(error.abs());
    }
    fn line(&self, what: &str, unit: &str) -> String {
        let n = self.n.max(1) as f64;
        format!(
            "| {what} | {:+.4} {unit} | {:.4} {unit} | {:.4} {unit} | {}/{} |",
            self.sum / n,
            (self.sum_sq / n).sqrt(),
            self.max_abs,
            self.within_3_sigma,
            self.n
        )
    }
}

fn parse_args() -> Result<(usize, u64), String> {
    let (mut draws, mut seed) = (50usize, 1u64);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let value = args.next().ok_or_else(|| format!("{a}: missing value"))?;
        match a.as_str() {
            "--draws" => draws = value.parse().map_err(|e| format!("--draws: {e}"))?,
            "--seed" => seed = value.parse().map_err(|e| format!("--seed: {e}"))?,
            _ => return Err(format!("unknown argument {a}")),
        }
    }
    Ok((draws, seed))
}

fn main() -> ExitCode {
    let (draws, seed0) = match parse_args() {
        Ok(x) => x,
        Err(e) => {
            eprintln!("box_accuracy: {e}");
            return ExitCode::from(2);
        }
    };
    let b = BoxOnTable::paper();
    let cfg = b.config();
    let truth = b.true_planes();
    let Ok(v) = cfg.unit_direction() else {
        eprintln!("box_accuracy: bad scenario direction");
        return ExitCode::from(2);
    };
    let true_v = Vector3::from(v);
    // The sample calibration's cone (assets/box_validation.calib.json), so that the timing
    // includes the four sigma-point refits; the errors are compared with the fit sigma.
    let opts = MeasureOptions {
        direction_sigma_deg: 0.143,
        ..MeasureOptions::default()
    };
    let mut rows = Vec::new();
    let mut timing = Vec::new();
    for (label, direction) in [("true v", true_v), ("v = (0, 0, 1)", Vector3::z())] {
        let (mut height, mut angle) = (Stats::default(), Stats::default());
        let mut failures = 0;
        let mut busy = std::time::Duration::ZERO;
        for k in 0..draws {
            let (session, _) = sim::simulate(&cfg, seed0 + k as u64);
            let start = std::time::Instant::now();
            let measured = measure_stops(&session.stops, &direction, &opts);
            busy += start.elapsed();
            let Ok(m) = measured else {
                failures += 1;
                continue;
            };
            // Which true plane each measured one is (normal and offset close; the floor
            // 1200 mm below is none of them). For the naive direction the planes are
            // distorted: match by normal within 10° and offset within 15 mm.
            let (tol_deg, tol_mm) = if direction == true_v {
                (1.0, 3.0)
            } else {
                (10.0, 15.0)
            };
            let which: Vec<Option<&str>> = m
                .planes
                .iter()
                .map(|p| {
                    truth
                        .iter()
                        .filter(|t| t.facing_lidar)
                        .filter(|t| {
                            angle_between_rad(&p.normal, &Vector3::from(t.normal)).to_degrees()
                                < tol_deg
                                && (p.offset_mm - t.offset_mm).abs() < tol_mm
                        })
                        .min_by(|a, c| {
                            (p.offset_mm - a.offset_mm)
                                .abs()
                                .total_cmp(&(p.offset_mm - c.offset_mm).abs())
                        })
                        .map(|t| t.name.as_str())
                })
                .collect();
            for q in &m.pairs {
                let (Some(a), Some(c)) = (which[q.a], which[q.b]) else {
                    continue;
                };
                let mut names = [a, c];
                names.sort_unstable();
                if names == ["table", "top"] {
                    if let (Some(d), Some(s)) = (q.distance_mm, q.distance_sigma_mm) {
                        height.add(d - b.size_mm[2], s.fit);
                    }
                } else if a != c {
                    angle.add(q.angle_deg - 90.0, q.angle_sigma_deg.fit);
                }
            }
        }
        rows.push(height.line(&format!("height, {label}"), "mm"));
        rows.push(angle.line(&format!("right angles, {label}"), "°"));
        if failures > 0 {
            rows.push(format!("| {label}: {failures} draws failed | | | | |"));
        }
        timing.push(format!(
            "{label}: {:.1} ms per measurement (assemble, extract, 4 sigma-point refits)",
            busy.as_secs_f64() * 1e3 / draws.max(1) as f64
        ));
    }
    println!(
        "box validation (300 x 200 x 220 mm, 500 stops x 1 mm, sigma 0.8 mm), seeds {seed0}..{}",
        seed0 + draws as u64 - 1
    );
    println!();
    println!("| quantity | mean error | RMS error | max abs error | within 3 reported sigma |");
    println!("|---|---|---|---|---|");
    for r in rows {
        println!("{r}");
    }
    println!();
    for t in timing {
        println!("{t}");
    }
    ExitCode::SUCCESS
}
