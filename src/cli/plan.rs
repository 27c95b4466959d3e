//! `railcal plan`: the predicted 1-σ cone of v for a proposed capture plan, and the
//! cheapest plan that reaches a target ([`crate::solver::planner`]).

use std::fmt::Write as _;
use std::str::FromStr;

use clap::Args;

use super::{CliError, Output, write_report};
use crate::solver::noise::RangeNoise;
use crate::solver::planner::{
    Plan, PlanPrediction, PlanSpec, SuggestLimits, predict, suggest_plan,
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
}

/// Runs `railcal plan`.
pub fn run(args: &PlanArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let input = CliError::Input;
    if args.target_deg.is_none() && args.stops.is_none() {
        return Err(input(
            "plan: give --stops N (a plan to evaluate) and/or --target-deg DEG (a plan to suggest)"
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
