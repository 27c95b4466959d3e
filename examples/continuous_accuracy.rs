//! Accuracy of the continuous-sweep calibration: Monte Carlo over fresh simulated sweeps
//! (raw scans → automatic sphere finding → the joint solve with the time offset), against
//! the Cramér-Rao bound of v and τ.
//!
//! ```sh
//! cargo run --release --example continuous_accuracy -- [--draws 200] [--scenario continuous] [--seed 1] [--precise] [--exact-track]
//! ```
//!
//! Per draw: the angle between the estimated and the true v, the error of τ, the reported
//! 1-σ of both, and the bound (√trace of the v-block and √ of the τ entry of F⁻¹, F the
//! Fisher information of the range-noise model at the true parameters over the draw's
//! selected returns moved onto the true sphere along their beams). RMS over the draws.
//! `--precise` swaps the lidar for one with 0.36° steps and 0.3 mm noise and sweeps four
//! passes (the rig of the 1 ms test); `--exact-track` moves the lidar exactly along the
//! interpolated reports (no jitter or ramp error between the track and the truth, which
//! the bound does not model). Also solved with τ held at 0, to show what ignoring
//! the offset costs.

use std::process::ExitCode;

use nalgebra::{Point2, Point3, Vector3};
use railcal::pipeline::{self, CalibrateOptions};
use railcal::sim::continuous::{ContinuousConfig, continuous_scenario, try_simulate_continuous};
use railcal::solver::continuous::{ContinuousData, OffsetChoice};
use railcal::solver::crlb;
use railcal::solver::geometry::{RailSphere, beam_hit};

/// Errors and reported sigmas of one estimator over the draws.
#[derive(Default)]
struct Tally {
    v_sq_deg: f64,
    v_reported_sq_deg: f64,
    v_within_1: usize,
    v_within_3: usize,
    t_sq_s: f64,
    t_reported_sq_s: f64,
    t_within_1: usize,
    t_within_3: usize,
    t_runs: usize,
    runs: usize,
}

impl Tally {
    fn add_v(&mut self, err_deg: f64, sigma_deg: f64) {
        self.v_sq_deg += err_deg * err_deg;
        self.v_reported_sq_deg += sigma_deg * sigma_deg;
        self.v_within_1 += usize::from(err_deg <= sigma_deg);
        self.v_within_3 += usize::from(err_deg <= 3.0 * sigma_deg);
        self.runs += 1;
    }
    fn add_t(&mut self, err_s: f64, sigma_s: f64) {
        self.t_sq_s += err_s * err_s;
        self.t_reported_sq_s += sigma_s * sigma_s;
        self.t_within_1 += usize::from(err_s.abs() <= sigma_s);
        self.t_within_3 += usize::from(err_s.abs() <= 3.0 * sigma_s);
        self.t_runs += 1;
    }
}

fn rms(sum_sq: f64, n: usize) -> f64 {
    (sum_sq / n.max(1) as f64).sqrt()
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.normalize()
        .dot(&b.normalize())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

struct Args {
    draws: usize,
    scenario: String,
    seed: u64,
    precise: bool,
    exact_track: bool,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        draws: 200,
        scenario: "continuous".into(),
        seed: 1,
        precise: false,
        exact_track: false,
    };
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let mut value = || args.next().ok_or(format!("{flag}: missing value"));
        match flag.as_str() {
            "--draws" => a.draws = value()?.parse().map_err(|e| format!("--draws: {e}"))?,
            "--scenario" => a.scenario = value()?,
            "--seed" => a.seed = value()?.parse().map_err(|e| format!("--seed: {e}"))?,
            "--precise" => a.precise = true,
            "--exact-track" => a.exact_track = true,
            // `cargo bench` passes --bench to every target; nothing to do with it.
            "--bench" => {}
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(a)
}

/// The selected returns moved onto the true sphere along their beams, with the lidar at
/// the track's position at t + τ (noise-free points for the bound).
fn on_true_sphere(data: &ContinuousData, truth: &RailSphere, tau_s: f64) -> ContinuousData {
    let mut clean = data.clone();
    for s in &mut clean.stops {
        for (p, &t) in s.points_mm.iter_mut().zip(&s.t_s) {
            let d = data.track.sample(t + tau_s).map_or(0.0, |x| x.rail_mm) - data.rail0_mm;
            let hit = beam_hit(truth, p, d);
            let range = p.coords.norm();
            if hit.hits && range > 0.0 {
                *p = Point2::from(p.coords * (hit.range_mm / range));
            }
        }
    }
    clean
}

fn config(a: &Args) -> Option<ContinuousConfig> {
    let mut cfg = continuous_scenario(&a.scenario)?;
    if a.precise {
        cfg.base.lidar.angle_step_deg = 0.36;
        cfg.base.lidar.beam_half_angle_deg = 0.3 * 0.36;
        cfg.base.lidar.noise.sigma_mm = 0.3;
        cfg.sweep.passes = 4;
    }
    cfg.sweep.exact_track |= a.exact_track;
    Some(cfg)
}

fn main() -> ExitCode {
    let a = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("continuous_accuracy: {e}");
            return ExitCode::from(2);
        }
    };
    let Some(cfg) = config(&a) else {
        eprintln!(
            "continuous_accuracy: unknown continuous scenario {}",
            a.scenario
        );
        return ExitCode::from(2);
    };
    let noise_mm = cfg.base.lidar.noise.sigma_mm;
    let opts = CalibrateOptions {
        noise_mm,
        ..CalibrateOptions::default()
    };
    let (mut estimated, mut held) = (Tally::default(), Tally::default());
    let (mut bound_v_sq, mut bound_t_sq, mut bound_v_known_sq) = (0.0, 0.0, 0.0);
    let (mut failures, mut points, mut tau_true) = (0usize, 0usize, 0.0);
    let started = std::time::Instant::now();
    for k in 0..a.draws {
        let seed = a.seed + k as u64;
        let Ok((session, truth)) = try_simulate_continuous(&cfg, seed) else {
            failures += 1;
            continue;
        };
        let tau = truth.continuous.as_ref().map_or(0.0, |c| c.time_offset_s);
        tau_true = tau;
        let v_true = Vector3::from(truth.direction);
        let radius = truth.sphere_radius_mm.unwrap_or(114.0);
        let Ok(detection) = pipeline::find(&session, radius, &opts) else {
            failures += 1;
            continue;
        };
        let Some(data) = pipeline::continuous_data(&session, &detection, None) else {
            failures += 1;
            continue;
        };
        let solve = |offset| {
            pipeline::solve_continuous(&session, &data, radius, &opts, offset, None, &mut |_| {})
        };
        let (Ok(sol), Ok(zero)) = (
            solve(OffsetChoice::Estimate),
            solve(OffsetChoice::Fixed(0.0)),
        ) else {
            failures += 1;
            continue;
        };
        points += sol.solution.points_used;
        estimated.add_v(
            angle_deg(&sol.solution.direction, &v_true),
            sol.solution.direction_sigma_deg,
        );
        if let Some(sigma) = sol.time_offset.uncertainty_s {
            estimated.add_t(sol.time_offset.offset_s - tau, sigma);
        }
        held.add_v(
            angle_deg(&zero.solution.direction, &v_true),
            zero.solution.direction_sigma_deg,
        );
        let model = RailSphere {
            center_mm: Point3::from(truth.sphere_center_mm.unwrap_or_default()),
            direction: v_true,
            radius_mm: radius,
        };
        let clean = on_true_sphere(&data, &model, tau);
        let noise = pipeline::noise_model(&session, noise_mm);
        match crlb::continuous_bound(&clean, &model, tau, &noise, false) {
            Ok(b) => {
                bound_v_sq += b.direction_deg * b.direction_deg;
                bound_t_sq += b.time_offset_s * b.time_offset_s;
                bound_v_known_sq += b.direction_known_offset_deg * b.direction_known_offset_deg;
            }
            Err(_) => failures += 1,
        }
    }
    let n = estimated.runs;
    let (bv, bt) = (rms(bound_v_sq, n), rms(bound_t_sq, n));
    let v_rms = rms(estimated.v_sq_deg, n);
    let t_rms = rms(estimated.t_sq_s, estimated.t_runs);
    println!(
        "scenario {}{}, true offset {:.1} ms, seeds {}..{}, {n} draws ({failures} failed), ~{} sphere returns per sweep, {:.1} s",
        a.scenario,
        match (a.precise, a.exact_track) {
            (true, true) => " (precise rig, exact track)",
            (true, false) => " (precise rig)",
            (false, true) => " (exact track)",
            (false, false) => "",
        },
        1e3 * tau_true,
        a.seed,
        a.seed + a.draws as u64 - 1,
        points / n.max(1),
        started.elapsed().as_secs_f64()
    );
    println!();
    println!(
        "| quantity | RMS error | Cramér-Rao bound | / bound | mean reported 1σ | within 1σ | within 3σ |"
    );
    println!("|---|---|---|---|---|---|---|");
    println!(
        "| v, offset estimated | {v_rms:.4}° | {bv:.4}° | {:.3} | {:.4}° | {}/{n} | {}/{n} |",
        v_rms / bv,
        rms(estimated.v_reported_sq_deg, n),
        estimated.v_within_1,
        estimated.v_within_3
    );
    let tn = estimated.t_runs;
    println!(
        "| τ | {:.3} ms | {:.3} ms | {:.3} | {:.3} ms | {}/{tn} | {}/{tn} |",
        1e3 * t_rms,
        1e3 * bt,
        t_rms / bt,
        1e3 * rms(estimated.t_reported_sq_s, tn),
        estimated.t_within_1,
        estimated.t_within_3
    );
    let hv = rms(held.v_sq_deg, held.runs);
    println!(
        "| v, offset held at 0 | {hv:.4}° | {:.4}° (offset known) | {:.3} | {:.4}° | {}/{n} | {}/{n} |",
        rms(bound_v_known_sq, n),
        hv / rms(bound_v_known_sq, n),
        rms(held.v_reported_sq_deg, held.runs),
        held.v_within_1,
        held.v_within_3
    );
    ExitCode::SUCCESS
}
