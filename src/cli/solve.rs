//! `railcal solve SESSION`: find the sphere in every stop, solve for the rail direction v,
//! print a summary (or the calibration document with `--json`), write it with `--out`.

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::{Args, ValueEnum};

use super::{CliError, Output, write_report};
use crate::files;
use crate::model::{Calibration, Method, Motion, Session, TimeOffset};
use crate::pipeline::{self, CalibrateOptions};
use crate::solver::Solution;
use crate::solver::continuous::{OffsetChoice, paper_method_refusal};
use crate::solver::diagnostics::{self, DiagnosticOptions, Diagnostics};
use crate::solver::joint::Loss;
use crate::solver::noise::RangeNoise;
use crate::solver::paper::Exclude;
use crate::solver::sphere_find::{Roi, SphereDetection};

/// The solver is chosen on the command line by its file name (`--method joint|paper`).
impl ValueEnum for Method {
    fn value_variants<'a>() -> &'a [Self] {
        &[Method::Joint, Method::Paper]
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        let help = match self {
            Method::Joint => "Joint maximum-likelihood fit of centre and direction (default)",
            Method::Paper => "The paper's alternating method (Liu et al. 2025), the baseline",
        };
        Some(clap::builder::PossibleValue::new(self.as_str()).help(help))
    }
}

/// Robust loss choice on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LossArg {
    /// Plain least squares.
    None,
    /// Huber: quadratic within the scale, linear beyond.
    Huber,
    /// Cauchy: down-weights large residuals strongly.
    Cauchy,
}

/// Arguments of `railcal solve`.
#[derive(Debug, Args)]
pub struct SolveArgs {
    /// The session file.
    pub session: PathBuf,
    /// Which solver.
    #[arg(long, value_enum, default_value_t = Method::Joint)]
    pub method: Method,
    /// Estimate the sphere radius too (joint method).
    #[arg(long)]
    pub free_radius: bool,
    /// Robust loss of the joint method.
    #[arg(long, value_enum, default_value_t = LossArg::None)]
    pub loss: LossArg,
    /// Scale of the robust loss, mm.
    #[arg(long, default_value_t = 2.0)]
    pub loss_scale_mm: f64,
    /// Region of interest for the sphere: A0:A1:R0:R1 (degrees, mm); overrides the
    /// automatic choice.
    #[arg(long)]
    pub roi: Option<Roi>,
    /// Use this sphere radius instead of the session's, mm.
    #[arg(long)]
    pub sphere_radius_mm: Option<f64>,
    /// Range noise σ₀ of the lidar at normal incidence, mm (weights the joint fit).
    #[arg(long, default_value_t = RangeNoise::default().sigma_mm)]
    pub noise_mm: f64,
    /// Paper method: leave out the N stops nearest the sphere centre from the initial
    /// estimate (eq. 7). Default: the paper's 18 of 35, in proportion.
    #[arg(long, conflicts_with = "exclude_h_below_mm")]
    pub exclude_nearest: Option<usize>,
    /// Paper method: leave out the stops with |h_k| below this from the initial estimate, mm.
    #[arg(long)]
    pub exclude_h_below_mm: Option<f64>,
    /// Iteration limit (default: 20 for the paper method, 100 for the joint method).
    #[arg(long)]
    pub max_iterations: Option<usize>,
    /// Write the calibration document here (atomically).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the calibration document on stdout instead of the summary.
    #[arg(long)]
    pub json: bool,
    /// Check the session against the model (leave-one-stop-out, split halves, rail scale
    /// and straightness, range bias, radius) and print the checks (joint method).
    #[arg(long, conflicts_with = "json")]
    pub diagnostics: bool,
}

/// The options of a solve as the calibration's provenance records them.
fn options_record(args: &SolveArgs, radius_mm: f64) -> serde_json::Map<String, serde_json::Value> {
    use serde_json::Value;
    let mut m = serde_json::Map::new();
    let method = args.method.as_str();
    let loss = match args.loss {
        LossArg::None => "none",
        LossArg::Huber => "huber",
        LossArg::Cauchy => "cauchy",
    };
    m.insert("method".into(), Value::from(method));
    m.insert("sphere_radius_mm".into(), Value::from(radius_mm));
    m.insert("free_radius".into(), Value::from(args.free_radius));
    m.insert("loss".into(), Value::from(loss));
    if args.loss != LossArg::None {
        m.insert("loss_scale_mm".into(), Value::from(args.loss_scale_mm));
    }
    m.insert("noise_mm".into(), Value::from(args.noise_mm));
    if let Some(roi) = &args.roi {
        m.insert("roi".into(), Value::from(roi.to_string()));
    }
    if let Some(n) = args.exclude_nearest {
        m.insert("exclude_nearest".into(), Value::from(n));
    }
    if let Some(h) = args.exclude_h_below_mm {
        m.insert("exclude_h_below_mm".into(), Value::from(h));
    }
    if let Some(n) = args.max_iterations {
        m.insert("max_iterations".into(), Value::from(n));
    }
    m
}

/// Runs `railcal solve`.
pub fn run(args: &SolveArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let loaded = files::read_session(&args.session)?;
    for w in &loaded.warnings {
        writeln!(io.err, "railcal: warning: {w}").ok();
    }
    let radius_mm = match args.sphere_radius_mm {
        Some(r) if r.is_finite() && r > 0.0 => r,
        Some(r) => {
            return Err(CliError::input(format!(
                "--sphere-radius-mm {r}: must be a positive number"
            )));
        }
        None => loaded.require_sphere_radius()?,
    };
    if !(args.loss_scale_mm.is_finite() && args.loss_scale_mm > 0.0) {
        return Err(CliError::input(format!(
            "--loss-scale-mm {}: must be a positive number",
            args.loss_scale_mm
        )));
    }
    if !(args.noise_mm.is_finite() && args.noise_mm > 0.0) {
        return Err(CliError::input(format!(
            "--noise-mm {}: must be a positive number",
            args.noise_mm
        )));
    }
    let session = &loaded.session;
    let loss = match args.loss {
        LossArg::None => Loss::None,
        LossArg::Huber => Loss::Huber {
            scale_mm: args.loss_scale_mm,
        },
        LossArg::Cauchy => Loss::Cauchy {
            scale_mm: args.loss_scale_mm,
        },
    };
    let exclude = match (args.exclude_nearest, args.exclude_h_below_mm) {
        (Some(n), _) => Exclude::NearestCount(n),
        (None, Some(h)) if h.is_finite() && h >= 0.0 => Exclude::AbsHBelowMm(h),
        (None, Some(h)) => {
            return Err(CliError::input(format!(
                "--exclude-h-below-mm {h}: must be a number >= 0"
            )));
        }
        (None, None) => Exclude::PaperFraction,
    };
    let method = args.method;
    if method == Method::Paper && (args.free_radius || args.loss != LossArg::None) {
        return Err(CliError::input(
            "--method paper: the paper's method has a known radius and no robust loss; drop --free-radius and --loss",
        ));
    }
    let opts = CalibrateOptions {
        method,
        free_radius: args.free_radius,
        loss,
        roi: args.roi,
        noise_mm: args.noise_mm,
        exclude,
        max_iterations: args.max_iterations,
    };
    if args.diagnostics && args.method != Method::Joint {
        return Err(CliError::input(
            "--diagnostics: the checks re-solve with the joint method; drop --method paper",
        ));
    }
    let continuous = session.motion == Motion::Continuous;
    if continuous && args.method == Method::Paper {
        return Err(CliError::input(format!(
            "--method paper: {}",
            paper_method_refusal(session)
        )));
    }
    let detection = pipeline::find(session, radius_mm, &opts)
        .map_err(|e| CliError::solve_from(format!("{}: finding the sphere", loaded.source), e))?;
    let stops = detection.stop_points();
    let solve_error = |e| CliError::solve_from(format!("{}: solving", loaded.source), e);
    // A sweep's data and solution, kept for its diagnostics.
    let mut sweep_run = None;
    let (solution, calibration) = if continuous {
        let data = pipeline::continuous_data(session, &detection, None).ok_or_else(|| {
            CliError::solve(format!(
                "{}: a found sphere return has no time in the continuous session",
                loaded.source
            ))
        })?;
        let sweep = pipeline::solve_continuous(
            session,
            &data,
            radius_mm,
            &opts,
            OffsetChoice::Estimate,
            None,
            &mut |_| {},
        )
        .map_err(solve_error)?;
        let calibration = sweep.to_calibration();
        let solution = sweep.solution.clone();
        sweep_run = Some((data, sweep));
        (solution, calibration)
    } else {
        let solution = pipeline::solve(session, &stops, radius_mm, &opts, None, &mut |_| {})
            .map_err(solve_error)?;
        let calibration = solution.to_calibration();
        (solution, calibration)
    };
    if args.json {
        // The summary carries the warnings; with --json stdout is the document alone.
        for w in detection
            .warnings
            .iter()
            .map(|w| w.to_string())
            .chain(solution.warnings.iter().map(|w| w.to_string()))
        {
            writeln!(io.err, "railcal: warning: {w}").ok();
        }
    }
    let mut calibration = calibration;
    calibration.provenance = Some(files::provenance::provenance_of(
        &args.session,
        options_record(args, radius_mm),
    )?);
    if let Some(out) = &args.out {
        files::write_calibration(out, &calibration)?;
    }
    if args.json {
        write_report(io, &files::calibration_to_json(&calibration))
    } else {
        let mut text = summary(
            &loaded.source,
            session,
            radius_mm,
            &detection,
            &solution,
            &calibration,
            args,
        );
        if args.diagnostics {
            let joint_opts = pipeline::joint_options(session, radius_mm, &opts, None);
            let dopts = DiagnosticOptions::new(joint_opts);
            let d = match &sweep_run {
                Some((data, sweep)) => {
                    diagnostics::run_sweep(data, sweep, &dopts, &mut |_, _, _| {})
                }
                None => diagnostics::run_all(&stops, &solution, &dopts),
            };
            diagnostics_table(&mut text, &d);
        }
        write_report(io, &text)
    }
}

/// The diagnostics as a table: one line per check, its reason indented below.
fn diagnostics_table(t: &mut String, d: &Diagnostics) {
    writeln!(t).ok();
    writeln!(
        t,
        "diagnostics (ok below 3σ; fail from 5σ with an effect large enough to matter; warn between)"
    )
    .ok();
    writeln!(
        t,
        " check                      value                              evidence  verdict"
    )
    .ok();
    for s in d.summaries() {
        let evidence = s.sigmas.map_or("-".to_string(), |z| format!("{z:.1}σ"));
        let verdict = s.verdict.map_or("n/a", |v| v.as_str());
        writeln!(
            t,
            " {:<26} {:<34} {evidence:>8}  {verdict}",
            s.name, s.value
        )
        .ok();
        writeln!(t, "     {}", s.reason).ok();
    }
    writeln!(t, "overall                    {}", d.worst().as_str()).ok();
}

/// The time offset in words: "+19.84 ± 0.41 ms (estimated; > 0: the rail's reports
/// arrive late)" or that it was held.
pub fn time_offset_text(offset: &TimeOffset) -> String {
    offset.to_string()
}

/// The human summary of a solve.
fn summary(
    source: &str,
    session: &Session,
    radius_mm: f64,
    detection: &SphereDetection,
    solution: &Solution,
    calibration: &Calibration,
    args: &SolveArgs,
) -> String {
    let mut t = String::new();
    let valid: usize = session.stops.iter().map(|s| s.valid_count()).sum();
    let v = solution.direction;
    let c = solution.sphere_center_mm;
    writeln!(
        t,
        "{source}: {} stops, {valid} valid returns, sphere radius {radius_mm:.3} mm, rail toward {}",
        session.stops.len(),
        session.rail_toward.as_str()
    )
    .ok();
    if let Some(track) = &session.rail_track
        && session.motion == Motion::Continuous
    {
        writeln!(
            t,
            "motion                 continuous: one stop per revolution, rail track of {} reports",
            track.t_s.len()
        )
        .ok();
    }
    let loss = match args.loss {
        LossArg::None => "least squares".to_string(),
        LossArg::Huber => format!("Huber loss, scale {} mm", args.loss_scale_mm),
        LossArg::Cauchy => format!("Cauchy loss, scale {} mm", args.loss_scale_mm),
    };
    let method = match args.method {
        Method::Joint => format!(
            "joint ({}, {loss})",
            if args.free_radius {
                "free radius"
            } else {
                "known radius"
            }
        ),
        Method::Paper => "paper (Liu et al. 2025, eq. 3-11)".to_string(),
    };
    writeln!(t, "method                 {method}").ok();
    writeln!(
        t,
        "direction v            [{:.6}, {:.6}, {:.6}]",
        v.x, v.y, v.z
    )
    .ok();
    let caveat = match args.method {
        Method::Joint => "",
        // The covariance describes the local fit at the paper's estimate, not its bias.
        Method::Paper => " (local fit only: excludes the paper method's bias)",
    };
    writeln!(
        t,
        "uncertainty (1σ cone)  {:.4}°{caveat}",
        solution.direction_sigma_deg
    )
    .ok();
    if let Some(offset) = &calibration.time_offset {
        writeln!(t, "time offset τ          {}", time_offset_text(offset)).ok();
    }
    writeln!(
        t,
        "angle from scan normal {:.4}°",
        calibration.angle_from_scan_normal_deg
    )
    .ok();
    writeln!(
        t,
        "sphere centre          [{:.3}, {:.3}, {:.3}] mm (frame of stop 0)",
        c.x, c.y, c.z
    )
    .ok();
    match solution.radius_sigma_mm {
        Some(s) if solution.radius_estimated => {
            writeln!(
                t,
                "sphere radius          {:.3} ± {s:.3} mm (estimated; stated {radius_mm:.3})",
                solution.sphere_radius_mm
            )
        }
        _ => writeln!(
            t,
            "sphere radius          {:.3} mm (known)",
            solution.sphere_radius_mm
        ),
    }
    .ok();
    writeln!(
        t,
        "E (eq. 11)             {:.4} mm    RMS residual {:.4} mm",
        solution.mean_abs_residual_mm, solution.rms_residual_mm
    )
    .ok();
    writeln!(
        t,
        "used                   {} points in {} of {} stops",
        solution.points_used,
        solution.stops_used,
        session.stops.len()
    )
    .ok();
    let iterations = solution.iterations.len().saturating_sub(1);
    writeln!(
        t,
        "iterations             {iterations} ({})",
        solution.termination
    )
    .ok();
    if let (Some(first), Some(last)) = (solution.iterations.first(), solution.iterations.last()) {
        writeln!(
            t,
            "error curve            E_0 = {:.4} mm -> E_{} = {:.4} mm",
            first.mean_abs_residual_mm, last.m, last.mean_abs_residual_mm
        )
        .ok();
    }
    for w in &detection.warnings {
        writeln!(t, "note                   {w}").ok();
    }
    for w in &solution.warnings {
        writeln!(t, "warning                {w}").ok();
    }
    writeln!(t).ok();
    writeln!(
        t,
        " stop    rail_mm  points  rejected (background/gate/edge/invalid)  circle_r_mm  arc_deg     h_mm  rms_mm  max_mm"
    )
    .ok();
    for d in &detection.stops {
        let r = &d.rejected;
        let other = r.invalid + r.outside_roi;
        let rejected = format!(
            "{} ({}/{}/{}/{})",
            r.total(),
            r.background,
            r.residual_gate,
            r.silhouette,
            other
        );
        let (circle_r, arc) = d.circle.map_or(("-".to_string(), "-".to_string()), |f| {
            (
                format!("{:.3}", f.circle.radius_mm),
                format!("{:.1}", f.arc_deg),
            )
        });
        let residual = solution.stops.iter().find(|s| s.stop_index == d.stop_index);
        let (h, rms, max) =
            residual.map_or(("-".to_string(), "-".to_string(), "-".to_string()), |s| {
                (
                    format!("{:.3}", s.h_mm),
                    format!("{:.3}", s.rms_mm),
                    format!("{:.3}", s.max_abs_mm),
                )
            });
        let rail_mm = session
            .stops
            .get(d.stop_index)
            .map_or(f64::NAN, |s| s.rail_mm);
        writeln!(
            t,
            "{:>5}  {rail_mm:>9.3}  {:>6}  {rejected:>38}  {circle_r:>11}  {arc:>7}  {h:>7}  {rms:>6}  {max:>6}",
            d.stop_index,
            d.points_mm.len(),
        )
        .ok();
        if let Some(note) = &d.note {
            writeln!(t, "       note: {note}").ok();
        }
    }
    t
}
