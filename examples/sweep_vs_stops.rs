//! The first target of issue 9: on the simulated paper-like rig at the same lidar rate, the
//! real-time capture duration of the 35-stop stop-and-go plan against the continuous sweep
//! the planner suggests for the same σ(v).
//!
//! ```sh
//! cargo run --release --example sweep_vs_stops -- [--move-feed 20] [--accel 200]
//! ```
//!
//! Stop-and-go, as the sequencer (`device::sequencer`) takes a stop: the move of one step
//! (a trapezoid at `--move-feed` and `--accel`, the sweep's own), the wait for GRBL's next
//! status report to say Idle (half a 10 Hz poll period on average), `settle_s` (0.2 s),
//! then the settle guard: the revolution in progress is skipped (half a revolution on
//! average), one more is the guard's reference, and the next steady one is the first kept;
//! so U/f + (R + 1)/f after the settle time for R revolutions per stop at f rev/s. σ(v) of
//! the plan from `planner::predict` (the random-start bound, which the joint solver's
//! Monte Carlo matches). The sweep: `sweep_planner::suggest_sweep` for that σ(v) on the
//! `continuous` scenario's rig (span, ramps, 10 rev/s) and its motion time, ramps included.

use std::process::ExitCode;

use railcal::device::sequencer::CapturePlan;
use railcal::sim::continuous::continuous_scenario;
use railcal::solver::planner::{Plan, PlanSpec, predict};
use railcal::solver::sweep_planner::{ONE_SPEED_REASON, suggest_sweep};

/// GRBL status poll period of the capture, s (the issue's 10 Hz).
const STATUS_PERIOD_S: f64 = 0.1;

fn move_s(length_mm: f64, feed_mm_s: f64, accel_mm_s2: f64) -> f64 {
    let peak = feed_mm_s.min((accel_mm_s2 * length_mm).sqrt());
    let ramp_s = peak / accel_mm_s2;
    2.0 * ramp_s + ((length_mm - peak * ramp_s) / peak).max(0.0)
}

fn arg(args: &[String], name: &str, default: f64) -> Result<f64, String> {
    match args.iter().position(|a| a == name) {
        None => Ok(default),
        Some(i) => args
            .get(i + 1)
            .and_then(|v| v.parse().ok())
            .filter(|v: &f64| v.is_finite() && *v > 0.0)
            .ok_or(format!("{name}: needs a positive number")),
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (feed, accel) = match (
        arg(&args, "--move-feed", 20.0),
        arg(&args, "--accel", 200.0),
    ) {
        (Ok(f), Ok(a)) => (f, a),
        (Err(e), _) | (_, Err(e)) => {
            eprintln!("sweep_vs_stops: {e}");
            return ExitCode::from(2);
        }
    };
    let Some(cfg) = continuous_scenario("continuous") else {
        eprintln!("sweep_vs_stops: no continuous scenario");
        return ExitCode::FAILURE;
    };
    let rev_s = cfg.sweep.revolutions_per_s;
    let base = &cfg.base;
    let Some(sphere) = base.scene.sphere.clone() else {
        eprintln!("sweep_vs_stops: the scenario has no ball");
        return ExitCode::FAILURE;
    };
    let [cx, cy, _] = sphere.center_mm;
    let rails = &base.rail_mm;
    let (first, last) = (rails[0], rails[rails.len() - 1]);
    let v = base.unit_direction().unwrap_or([0.0, 0.0, 1.0]);
    let mut spec = PlanSpec::new(sphere.radius_mm, (cx * cx + cy * cy).sqrt(), first, last);
    spec.equator_rail_mm = Some(0.5 * (first + last));
    spec.noise = base.lidar.noise;
    spec.angle_step_deg = 360.0 / base.lidar.rays_per_revolution() as f64;
    spec.tilt_deg = v[2].clamp(-1.0, 1.0).acos().to_degrees();
    let plan = Plan {
        first_rail_mm: first,
        last_rail_mm: last,
        stops: rails.len(),
        revolutions_per_stop: 1,
    };
    let prediction = match predict(&spec, &plan) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("sweep_vs_stops: {e}");
            return ExitCode::FAILURE;
        }
    };
    let settle_s = CapturePlan::default().settle_s;
    let step_mm = plan.step_mm();
    let per_stop_s = move_s(step_mm, feed, accel)
        + 0.5 * STATUS_PERIOD_S
        + settle_s
        + (0.5 + plan.revolutions_per_stop as f64 + 1.0) / rev_s;
    let stops_s = plan.stops as f64 * per_stop_s;
    let target = prediction.direction_sigma_deg;
    let suggestion = match suggest_sweep(&cfg, target, None) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("sweep_vs_stops: {e}");
            return ExitCode::FAILURE;
        }
    };
    let sweep = &suggestion.prediction;
    println!(
        "paper-like rig, {rev_s} rev/s, moves at {feed} mm/s with {accel} mm/s² ramps, GRBL polled at {} Hz",
        1.0 / STATUS_PERIOD_S
    );
    println!(
        "stop-and-go     {} stops {first}-{last} mm ({step_mm:.3} mm apart), {} revolution each: σ(v) = {target:.4}°, {stops_s:.1} s ({per_stop_s:.3} s per stop: move {:.3} s, status {:.3} s, settle {settle_s} s, guard and capture {:.3} s)",
        plan.stops,
        plan.revolutions_per_stop,
        move_s(step_mm, feed, accel),
        0.5 * STATUS_PERIOD_S,
        (0.5 + plan.revolutions_per_stop as f64 + 1.0) / rev_s
    );
    println!("continuous      {}", suggestion.message);
    println!(
        "ratio           {:.3} of the stop-and-go time (target: at most 0.2){}",
        sweep.seconds / stops_s,
        if suggestion.reached {
            ""
        } else {
            "; the sweep does not reach the target"
        }
    );
    println!("one pass        {ONE_SPEED_REASON}");
    ExitCode::SUCCESS
}
