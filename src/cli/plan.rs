//! `railcal plan`: the predicted 1-σ cone of v for a proposed capture plan, and the
//! cheapest plan that reaches a target ([`crate::solver::planner`]).

use std::fmt::Write as _;
use std::str::FromStr;

use clap::Args;

use super::{CliError, Output, write_report};
use crate::device::sequencer::SweepPlan;
use crate::sim::continuous::Sweep;
use crate::solver::noise::RangeNoise;
use crate::solver::planner::{
    Plan, PlanPrediction, PlanSpec, SuggestLimits, predict, suggest_plan,
};
use crate::solver::sweep_planner::{
    ONE_SPEED_REASON, SweepPrediction, predict_sweep, suggest_sweep, sweep_config,
};

/// An interval `A:B` in mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    /// Start, mm.
    pub from_mm: f64,
    /// End, mm.
    pub to_mm: f64,
}

impl FromStr for Interval {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let parts: Vec<&str> = s.split(':').map(str::trim).collect();
        let [a, b] = parts.as_slice() else {
            return Err(format!("{s:?}: expected A:B in mm, e.g. 0:200"));
        };
        let num = |t: &str| {
            t.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("{s:?}: {t:?} is not a number"))
        };
        let (from_mm, to_mm) = (num(a)?, num(b)?);
        if to_mm <= from_mm {
            return Err(format!("{s:?}: B must be larger than A"));
        }
        Ok(Interval { from_mm, to_mm })
    }
}

/// Arguments of `railcal plan`.
#[derive(Debug, Args)]
pub struct PlanArgs {
    /// Ball radius, mm.
    #[arg(long, visible_alias = "radius")]
    pub radius_mm: f64,
    /// Approximate in-plane distance from the lidar to the ball centre, mm.
    #[arg(long, visible_alias = "distance")]
    pub distance_mm: f64,
    /// The rail's travel limits A:B, mm.
    #[arg(long)]
    pub travel: Interval,
    /// Rail position where the scan plane passes through the ball centre, mm (default: the
    /// middle of the travel).
    #[arg(long)]
    pub equator_mm: Option<f64>,
    /// Target 1-σ cone of v, degrees: suggest the cheapest plan reaching it.
    #[arg(long, visible_alias = "target")]
    pub target_deg: Option<f64>,
    /// A proposed plan to evaluate: number of stops.
    #[arg(long)]
    pub stops: Option<usize>,
    /// Revolutions per stop of the proposed plan.
    #[arg(long, default_value_t = 1)]
    pub revolutions: usize,
    /// Rail span A:B of the proposed plan, mm (default: the whole travel).
    #[arg(long)]
    pub span: Option<Interval>,
    /// Range noise σ₀ at normal incidence, mm.
    #[arg(long, default_value_t = RangeNoise::default().sigma_mm)]
    pub noise_mm: f64,
    /// Range quantisation, mm.
    #[arg(long, default_value_t = RangeNoise::default().quantisation_mm)]
    pub quantisation_mm: f64,
    /// The lidar's angular step, degrees.
    #[arg(long, default_value_t = 0.72)]
    pub angle_step_deg: f64,
    /// Expected angle between the rail and the scan-plane normal, degrees.
    #[arg(long, default_value_t = 0.0)]
    pub tilt_deg: f64,
    /// The radius will be estimated too.
    #[arg(long)]
    pub free_radius: bool,
    /// Fewest stops a suggestion may have.
    #[arg(long, default_value_t = SuggestLimits::default().min_stops)]
    pub min_stops: usize,
    /// Most stops a suggestion may have.
    #[arg(long, default_value_t = SuggestLimits::default().max_stops)]
    pub max_stops: usize,
    /// Most revolutions per stop a suggestion may have.
    #[arg(long, default_value_t = SuggestLimits::default().max_revolutions)]
    pub max_revolutions: usize,
    /// Seconds to move to a stop and settle (the suggestion's cost).
    #[arg(long, default_value_t = SuggestLimits::default().seconds_per_stop)]
    pub seconds_per_stop: f64,
    /// Lidar revolutions per second (the suggestion's cost).
    #[arg(long, default_value_t = SuggestLimits::default().revolutions_per_second)]
    pub revolutions_per_second: f64,
    /// Plan a continuous sweep instead of stops: σ(v) and σ(τ) of sweeping --span (default:
    /// the travel) at --sweep-feed for --passes; with --target-deg, the quickest sweep.
    #[arg(long, conflicts_with_all = ["stops", "revolutions"])]
    pub sweep: bool,
    /// Sweep: the feed, mm/min; a list F1,F2… sweeps there and back at each in turn, as
    /// `railcal capture --continuous` does.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "1200",
        requires = "sweep"
    )]
    pub sweep_feed: Vec<f64>,
    /// Sweep: traversals (2 = there and back).
    #[arg(long, default_value_t = 2, requires = "sweep")]
    pub passes: usize,
    /// Sweep: the rail's acceleration at the ends, mm/s².
    #[arg(long, default_value_t = 500.0, requires = "sweep")]
    pub accel_mm_s2: f64,
    /// Sweep: rail position reports per second.
    #[arg(long, default_value_t = 20.0, requires = "sweep")]
    pub report_hz: f64,
    /// Sweep: target 1-σ of the time offset, ms, for the suggestion (with --target-deg).
    #[arg(long, requires = "sweep")]
    pub target_offset_ms: Option<f64>,
}

/// Runs `railcal plan`.
pub fn run(args: &PlanArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let input = CliError::input;
    if args.target_deg.is_none() && args.stops.is_none() && !args.sweep {
        return Err(input(
            "plan: give --stops N (a plan to evaluate), --sweep (a sweep to evaluate) and/or --target-deg DEG (a plan to suggest)"
                .into(),
        ));
    }
    if !(args.quantisation_mm.is_finite() && args.quantisation_mm >= 0.0) {
        return Err(input(format!(
            "--quantisation-mm {}: must be a number >= 0",
            args.quantisation_mm
        )));
    }
    if !(args.seconds_per_stop.is_finite()
        && args.seconds_per_stop >= 0.0
        && args.revolutions_per_second.is_finite()
        && args.revolutions_per_second > 0.0)
    {
        return Err(input(
            "--seconds-per-stop must be >= 0 and --revolutions-per-second > 0".into(),
        ));
    }
    let spec = PlanSpec {
        radius_mm: args.radius_mm,
        distance_mm: args.distance_mm,
        equator_rail_mm: args.equator_mm,
        travel_min_mm: args.travel.from_mm,
        travel_max_mm: args.travel.to_mm,
        noise: RangeNoise {
            sigma_mm: args.noise_mm,
            quantisation_mm: args.quantisation_mm,
            ..RangeNoise::default()
        },
        angle_step_deg: args.angle_step_deg,
        tilt_deg: args.tilt_deg,
        free_radius: args.free_radius,
    };
    spec.validate().map_err(|e| input(e.to_string()))?;
    let limits = SuggestLimits {
        min_stops: args.min_stops,
        max_stops: args.max_stops,
        max_revolutions: args.max_revolutions.max(1),
        seconds_per_stop: args.seconds_per_stop,
        revolutions_per_second: args.revolutions_per_second,
        ..SuggestLimits::default()
    };
    let mut t = String::new();
    writeln!(
        t,
        "ball r = {:.3} mm at {:.1} mm, travel {}:{} mm (equator at {:.3} mm), σ₀ {} mm, step {}°, {} radius",
        spec.radius_mm,
        spec.distance_mm,
        spec.travel_min_mm,
        spec.travel_max_mm,
        spec.equator_mm(),
        spec.noise.sigma_mm,
        spec.angle_step_deg,
        if spec.free_radius { "free" } else { "known" }
    )
    .ok();
    if args.sweep {
        write_sweep_plans(&mut t, args, &spec)?;
        return write_report(io, &t);
    }
    if let Some(stops) = args.stops {
        let span = args.span.unwrap_or(args.travel);
        let plan = Plan {
            first_rail_mm: span.from_mm,
            last_rail_mm: span.to_mm,
            stops,
            revolutions_per_stop: args.revolutions,
        };
        let p = predict(&spec, &plan).map_err(|e| input(e.to_string()))?;
        writeln!(t).ok();
        write_prediction(&mut t, "proposed plan", &p, &limits);
    }
    if let Some(target) = args.target_deg {
        let s = suggest_plan(&spec, target, &limits).map_err(|e| input(e.to_string()))?;
        writeln!(t).ok();
        write_prediction(&mut t, "suggested plan", &s.prediction, &limits);
        writeln!(
            t,
            "{:<22} {}",
            if s.reached {
                "reaches the target"
            } else {
                "target out of reach"
            },
            s.message
        )
        .ok();
    }
    write_report(io, &t)
}

/// `railcal plan --sweep`: the proposed sweep's bound and, with a target, the quickest
/// sweep reaching it.
fn write_sweep_plans(t: &mut String, args: &PlanArgs, spec: &PlanSpec) -> Result<(), CliError> {
    let input = CliError::input;
    if let Some(f) = args
        .sweep_feed
        .iter()
        .find(|f| !(f.is_finite() && **f > 0.0))
    {
        return Err(input(format!(
            "--sweep-feed {f}: must be a positive number of mm/min"
        )));
    }
    let span = args.span.unwrap_or(args.travel);
    // Pass by pass as the capture will sweep them.
    let plan = SweepPlan::new(
        span.from_mm,
        span.to_mm,
        args.sweep_feed.clone(),
        args.passes,
    )
    .map_err(|e| input(format!("--sweep: {e}")))?;
    let sweep = Sweep {
        start_mm: span.from_mm,
        end_mm: span.to_mm,
        passes: args.passes,
        feeds_mm_s: (0..args.passes).map(|k| plan.feed(k) / 60.0).collect(),
        accel_mm_s2: args.accel_mm_s2,
        run_up: false,
        revolutions_per_s: args.revolutions_per_second,
        report_hz: args.report_hz,
        report_jitter_s: 0.0,
        report_drop_prob: 0.0,
        time_offset_s: 0.0,
        exact_track: false,
        clock_origin_s: 0.0,
    };
    sweep.check().map_err(|e| input(e.to_string()))?;
    let cfg = sweep_config(spec, sweep);
    let p = predict_sweep(&cfg).map_err(|e| input(e.to_string()))?;
    writeln!(t).ok();
    write_sweep_prediction(t, "proposed sweep", &p);
    if args.passes == 1 {
        writeln!(
            t,
            "note                   one pass at one speed: only the ramps at its ends say anything about τ, and the solve holds τ at 0 when they say too little ({ONE_SPEED_REASON})"
        )
        .ok();
    }
    if let Some(target) = args.target_deg {
        let target_offset_s = args.target_offset_ms.map(|ms| ms / 1e3);
        let s = suggest_sweep(&cfg, target, target_offset_s).map_err(|e| input(e.to_string()))?;
        writeln!(t).ok();
        write_sweep_prediction(t, "suggested sweep", &s.prediction);
        let verdict = if s.reached {
            "reaches the target"
        } else {
            "target out of reach"
        };
        writeln!(t, "{verdict:<22} {}", s.message).ok();
        let w = &s.prediction.sweep;
        let feeds = feeds_mm_per_min(w);
        writeln!(
            t,
            "capture with           railcal capture --continuous --sweep {}:{} --sweep-feed {} --passes {} --out SESSION.json",
            w.start_mm,
            w.end_mm,
            feeds.join(","),
            w.passes
        )
        .ok();
    }
    Ok(())
}

/// A sweep's feeds in mm/min as `--sweep-feed` takes them: the sweep holds one per pass,
/// each feed there and back, so each run of equal feeds is one entry.
fn feeds_mm_per_min(sweep: &Sweep) -> Vec<String> {
    let mut feeds: Vec<String> = sweep
        .feeds_mm_s
        .iter()
        .map(|f| format!("{:.0}", f * 60.0))
        .collect();
    feeds.dedup();
    feeds
}

fn write_sweep_prediction(t: &mut String, title: &str, p: &SweepPrediction) {
    let s = &p.sweep;
    let feeds = feeds_mm_per_min(s);
    writeln!(
        t,
        "{title:<22} {} pass{} over {}-{} mm at {} mm/min, {} rev/s: {:.1} s of motion",
        s.passes,
        if s.passes == 1 { "" } else { "es" },
        s.start_mm,
        s.end_mm,
        feeds.join("/"),
        s.revolutions_per_s,
        p.seconds
    )
    .ok();
    match p.time_offset_sigma_s {
        Some(sigma) => {
            writeln!(
                t,
                "predicted 1σ cone      {:.4}° with τ estimated ({:.4}° were τ known)",
                p.direction_sigma_deg, p.direction_known_offset_deg
            )
            .ok();
            writeln!(t, "predicted σ(τ)         {:.3} ms", 1e3 * sigma).ok();
        }
        None => {
            writeln!(
                t,
                "predicted 1σ cone      {:.4}° with τ held at 0 (a τ ≠ 0 then biases v)",
                p.direction_known_offset_deg
            )
            .ok();
            writeln!(
                t,
                "predicted σ(τ)         not determined: {ONE_SPEED_REASON}"
            )
            .ok();
        }
    }
    writeln!(t, "sphere returns         {}", p.sphere_returns).ok();
}

fn write_prediction(t: &mut String, title: &str, p: &PlanPrediction, limits: &SuggestLimits) {
    let plan = &p.plan;
    writeln!(
        t,
        "{title:<22} {} stops from {:.3} to {:.3} mm ({:.4} mm apart), {} revolution{} each",
        plan.stops,
        plan.first_rail_mm,
        plan.last_rail_mm,
        plan.step_mm(),
        plan.revolutions_per_stop,
        if plan.revolutions_per_stop == 1 {
            ""
        } else {
            "s"
        }
    )
    .ok();
    writeln!(
        t,
        "predicted 1σ cone      {:.4}° (known radius {:.4}°, free radius {:.4}°; radius ± {:.3} mm)",
        p.direction_sigma_deg,
        p.known_radius_sigma_deg,
        p.free_radius_sigma_deg,
        p.radius_sigma_mm
    )
    .ok();
    let h_max = p.stops.iter().map(|s| s.h_mm.abs()).fold(0.0, f64::max);
    writeln!(
        t,
        "coverage               {} of {} stops see the ball, |h| up to {h_max:.1} mm, ~{:.0} sphere returns",
        p.stops_seeing_ball,
        p.stops.len(),
        p.expected_points
    )
    .ok();
    writeln!(
        t,
        "capture                ~{:.0} s: railcal capture --plan {}:{}:{} --revolutions {}",
        limits.seconds(plan),
        trim(plan.first_rail_mm),
        trim(plan.last_rail_mm),
        trim(plan.step_mm()),
        plan.revolutions_per_stop
    )
    .ok();
}

/// A number with at most 4 decimals, trailing zeros dropped.
fn trim(x: f64) -> String {
    let s = format!("{x:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}
