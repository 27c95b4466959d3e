//! Diagnostics on simulated sessions: clean ones pass, each simulated fault is flagged.
#![allow(clippy::unwrap_used)] // test helpers may panic on bad fixtures

use railcal::sim::{scenario, simulate};
use railcal::solver::diagnostics::{self, DiagnosticOptions, Diagnostics, Verdict};
use railcal::solver::joint::{self, JointOptions};
use railcal::solver::noise::RangeNoise;
use railcal::solver::sphere_find::{FindOptions, find_sphere};
use railcal::solver::{Solution, StopPoints};

/// Simulate, find, solve (the CLI's defaults), diagnose.
fn diagnose(cfg: &railcal::sim::SimConfig, seed: u64) -> (Vec<StopPoints>, Solution, Diagnostics) {
    let (session, _) = simulate(cfg, seed);
    let radius = session.sphere_radius_mm.unwrap();
    let noise = RangeNoise::default();
    let find = FindOptions {
        noise,
        ..FindOptions::default()
    };
    let det = find_sphere(&session.stops, radius, session.rail_toward, &find).unwrap();
    let stops = det.stop_points();
    let opts = JointOptions {
        noise: Some(noise),
        rail_toward: session.rail_toward,
        ..JointOptions::with_radius(radius)
    };
    let sol = joint::solve(&stops, &opts).unwrap();
    let d = diagnostics::run_all(&stops, &sol, &DiagnosticOptions::new(opts));
    (stops, sol, d)
}

fn print(name: &str, d: &Diagnostics) {
    for s in d.summaries() {
        println!(
            "{name:>12} {:<26} {:<28} {:>6.2} {:<5} {}",
            s.name,
            s.value,
            s.sigmas.unwrap_or(f64::NAN),
            s.verdict.map_or("-", |v| v.as_str()),
            s.reason
        );
    }
}

#[test]
#[ignore]
fn explore() {
    for name in [
        "paper-like",
        "rail-scale",
        "bowed-rail",
        "range-bias",
        "wrong-label",
        "faults",
        "cluttered",
        "one-sided",
    ] {
        let cfg = scenario(name).unwrap();
        let t = std::time::Instant::now();
        let (_, _, d) = diagnose(&cfg, 1);
        println!("{name}: {:?}", t.elapsed());
        print(name, &d);
    }
}

#[test]
#[ignore]
fn explore_loo() {
    let cfg = scenario("paper-like").unwrap();
    let seed: u64 = std::env::var("SEED")
        .map(|s| s.parse().unwrap())
        .unwrap_or(1);
    let (stops, sol, d) = diagnose(&cfg, seed);
    for s in &stops {
        println!("stop {} n {}", s.stop_index, s.points_mm.len());
    }
    println!("sigma {}", sol.direction_sigma_deg);
    for s in &d.leave_one_out.as_ref().unwrap().stops {
        println!(
            "{:3} {:8.4} {:8.4} {:10.2} {:6.2}",
            s.stop_index, s.angle_deg, s.expected_deg, s.chi2, s.sigmas
        );
    }
}

#[test]
#[ignore]
fn explore_seeds() {
    let name = std::env::var("SCEN").unwrap_or("paper-like".into());
    let cfg = scenario(&name).unwrap();
    let n: u64 = std::env::var("N").map(|s| s.parse().unwrap()).unwrap_or(20);
    let mut bias = Vec::new();
    let mut counts = [[0usize; 3]; 7];
    for seed in 0..n {
        let (_, _, d) = diagnose(&cfg, 100 + seed);
        let s = d.summaries();
        let zs: Vec<String> = s
            .iter()
            .map(|c| format!("{:5.2}", c.sigmas.unwrap_or(f64::NAN)))
            .collect();
        for (i, c) in s.iter().enumerate() {
            if let Some(v) = c.verdict {
                counts[i][v as usize] += 1;
            }
        }
        let l = d.leave_one_out.as_ref().unwrap();
        if l.sigmas > 3.0 {
            let w = l
                .stops
                .iter()
                .find(|s| s.stop_index == l.worst_stop_index)
                .unwrap();
            println!("LOO seed {seed}: {w:?}");
        }
        let b = d.range_bias.as_ref().unwrap();
        bias.push(b.bias_mm);
        let sc = d.rail_scale.as_ref().unwrap();
        let st = d.straightness.as_ref().unwrap();
        println!(
            "{seed:3} {} bias {:+.3}±{:.3} both {:?} scale {:.5} bow {:.3} scat {:.2}",
            zs.join(" "),
            b.bias_mm,
            b.sigma_mm,
            b.with_free_radius.map(|x| (
                format!("{:.2}±{:.2}", x.bias_mm, x.bias_sigma_mm),
                format!("{:.2}±{:.2}", x.radius_mm, x.radius_sigma_mm)
            )),
            sc.scale,
            st.bow_magnitude_mm,
            st.scatter_sigmas
        );
    }
    let m = bias.iter().sum::<f64>() / bias.len() as f64;
    let sd = (bias.iter().map(|b| (b - m).powi(2)).sum::<f64>() / (bias.len() - 1) as f64).sqrt();
    println!("bias mean {m:.3} sd {sd:.3}");
    println!("verdict counts [ok, warn, fail] per check: {counts:?}");
}
