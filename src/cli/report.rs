//! `railcal report SESSION --calib CALIB.json --out report.html`: the calibration report,
//! one self-contained HTML file ([`crate::report`]).
//!
//! The sphere is found again in the session (as `railcal solve` finds it, with the
//! calibration's radius) and every stop's residuals are computed under the calibration's
//! model (centre, direction, radius as stored); stops where no sphere is found are listed
//! as excluded. The error curve is the calibration's `iterations`. With `--compare` the
//! other method is solved from scratch on the same points and its curve overlaid. With
//! `--diagnostics` the checks need a solution: v is re-solved with the joint method,
//! warm-started from the calibration's model (same radius setting), and the checks run on
//! that re-solve; the report says how far its v lies from the calibration's. With
//! `--validation` a session of a known object is measured with the calibration's v and its
//! 1-σ cone, as `railcal measure` does, and `--nominal` values are checked PASS/FAIL.

use crate::i18n::{Language, tr, with_language};
use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;
use nalgebra::Vector3;

use super::{CliError, Output, write_report};
use crate::files;
use crate::model::{IterationRecord, Method};
use crate::pipeline::{self, CalibrateOptions};
use crate::report::{self, NominalCheck, ReportInput, ValidationInput};
use crate::solver::assemble::Placement;
use crate::solver::continuous::{OffsetChoice, paper_method_refusal, stop_residuals_at};
use crate::solver::crlb::covariance_at;
use crate::solver::diagnostics::{self, DiagnosticOptions};
use crate::solver::geometry::{self, RailSphere, ResidualModel};
use crate::solver::joint::{self, Loss};
use crate::solver::measure::{MeasureError, MeasureOptions, RailCloud, measure_cloud};
use crate::solver::noise::RangeNoise;
use crate::solver::solution::stop_residuals;
use crate::solver::sphere_find::Roi;

/// Arguments of `railcal report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The calibration session (the sphere scans the calibration was solved from).
    pub session: PathBuf,
    /// The calibration to report.
    #[arg(long)]
    pub calib: PathBuf,
    /// Where to write the HTML report (atomically).
    #[arg(long)]
    pub out: PathBuf,
    /// A session of a known object (e.g. a box) to measure with the calibration.
    #[arg(long)]
    pub validation: Option<PathBuf>,
    /// Most planes to extract from the validation session, largest first.
    #[arg(long, default_value_t = 8)]
    pub planes: usize,
    /// A nominal value of the validation object to check, A-B:angle|distance:VALUE:TOL
    /// (plane indices as in the report, degrees or mm); repeatable.
    #[arg(long, requires = "validation")]
    pub nominal: Vec<NominalCheck>,
    /// Run the diagnostics (they re-solve v with the joint method, warm-started from the
    /// calibration).
    #[arg(long)]
    pub diagnostics: bool,
    /// Also solve with the other method and overlay its error curve.
    #[arg(long)]
    pub compare: bool,
    /// Range noise σ₀ of the lidar at normal incidence, mm (sphere finding, the weights of
    /// re-solves, the validation's inlier band).
    #[arg(long, default_value_t = RangeNoise::default().sigma_mm)]
    pub noise_mm: f64,
    /// Region of interest for the sphere: A0:A1:R0:R1 (degrees, mm).
    #[arg(long)]
    pub roi: Option<Roi>,
    /// The report's language: en, or zh-Hans (简体中文).
    #[arg(long, default_value = "en")]
    pub lang: Language,
}

/// Runs `railcal report`: the report, and the notes and diagnostics in it, in `--lang`
/// (what the terminal is told stays English).
pub fn run(args: &ReportArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    with_language(args.lang, || report_in_language(args, io))
}

fn report_in_language(args: &ReportArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    if !(args.noise_mm.is_finite() && args.noise_mm > 0.0) {
        return Err(CliError::input(format!(
            "--noise-mm {}: must be a positive number",
            args.noise_mm
        )));
    }
    if args.planes == 0 {
        return Err(CliError::input("--planes 0: must be at least 1"));
    }
    let loaded = files::read_session(&args.session)?;
    for w in &loaded.warnings {
        writeln!(io.err, "railcal: warning: {w}").ok();
    }
    let calib_source = args.calib.display().to_string();
    let calibration = files::read_calibration(&args.calib)?;
    let session = &loaded.session;
    let mut notes = Vec::new();
    if calibration.rail_toward != session.rail_toward {
        let text = format!(
            "{calib_source} was solved with rail toward {} but the session says {}; the calibration is reported as it is.",
            calibration.rail_toward.as_str(),
            session.rail_toward.as_str()
        );
        writeln!(io.err, "railcal: warning: {text}").ok();
        notes.push(text);
    }
    // The finder looks for the calibrated ball; re-solves with a known radius use the
    // stated one (the calibration's when the session states none).
    let stated_mm = session
        .sphere_radius_mm
        .unwrap_or(calibration.sphere_radius_mm);
    let opts = CalibrateOptions {
        method: calibration.method,
        free_radius: calibration.radius_estimated,
        roi: args.roi,
        noise_mm: args.noise_mm,
        ..CalibrateOptions::default()
    };
    let detection = pipeline::find(session, calibration.sphere_radius_mm, &opts)
        .map_err(|e| CliError::solve_from(format!("{}: finding the sphere", loaded.source), e))?;
    let stops = detection.stop_points();
    let model = RailSphere::from_calibration(&calibration);
    let continuous = pipeline::continuous_data(session, &detection, None);
    let mut residuals = match &continuous {
        Some(data) => {
            let tau_s = calibration.time_offset.map_or(0.0, |t| t.offset_s);
            stop_residuals_at(data, &model, tau_s)
                .map_err(|e| CliError::solve_from(&loaded.source, e))?
        }
        None => stop_residuals(&stops, &model),
    };
    for r in &mut residuals {
        r.fitted_circle_radius_mm = detection
            .stops
            .iter()
            .find(|d| d.stop_index == r.stop_index)
            .and_then(|d| d.circle)
            .map(|c| c.circle.radius_mm);
    }
    let included: Vec<bool> = (0..session.stops.len())
        .map(|i| stops.iter().any(|s| s.stop_index == i))
        .collect();
    if stops.len() != calibration.stops_used {
        notes.push(tr!("The calibration says it used {} stops; the sphere is found in {} stops of this session, all listed as used.",
            calibration.stops_used,
            stops.len()
        ));
    }
    let noise = pipeline::noise_model(session, args.noise_mm);
    // A continuous calibration's radius σ would need the returns at their own travels and
    // τ in the covariance; the report leaves it out rather than show the per-stop one.
    let radius_sigma_mm = if calibration.radius_estimated && continuous.is_none() {
        let refs: Vec<_> = stops.iter().collect();
        covariance_at(
            &refs,
            &model,
            Some(&noise),
            ResidualModel::AlongBeam,
            Loss::None,
            true,
        )
        .ok()
        .map(|c| {
            c.parameters[(geometry::RADIUS, geometry::RADIUS)]
                .max(0.0)
                .sqrt()
        })
    } else {
        None
    };

    let own_label = tr!(
        "{} (calibration)",
        match calibration.method {
            Method::Joint => tr!("joint"),
            Method::Paper => tr!("paper"),
        }
    );
    let mut other: Option<(String, Vec<IterationRecord>)> = None;
    if args.compare && continuous.is_some() {
        notes.push(tr!(
            "No other method is compared: {}.",
            paper_method_refusal(session)
        ));
    } else if args.compare {
        let (method, name) = match calibration.method {
            Method::Joint => (Method::Paper, tr!("paper")),
            Method::Paper => (Method::Joint, tr!("joint")),
        };
        let other_opts = CalibrateOptions {
            method,
            free_radius: false,
            ..opts.clone()
        };
        match pipeline::solve(session, &stops, stated_mm, &other_opts, None, &mut |_| {}) {
            Ok(s) => {
                notes.push(tr!("The {name} curve is a re-solve of this session from scratch (known radius {stated_mm:.3} mm): v = [{:.6}, {:.6}, {:.6}], E = {:.4} mm.",
                    s.direction.x, s.direction.y, s.direction.z, s.mean_abs_residual_mm
                ));
                other = Some((tr!("{name} (re-solved)"), s.iterations));
            }
            Err(e) => notes.push(format!("The {name} method could not re-solve: {e}.")),
        }
    }
    let mut curves: Vec<(&str, &[IterationRecord])> =
        vec![(own_label.as_str(), calibration.iterations.as_slice())];
    if let Some((label, recs)) = &other {
        curves.push((label.as_str(), recs.as_slice()));
    }

    let diagnostics = if let (true, Some(data)) = (args.diagnostics, &continuous) {
        // A sweep: re-solved with the continuous model, then its own checks.
        let sweep = pipeline::solve_continuous(
            session,
            data,
            stated_mm,
            &CalibrateOptions {
                method: Method::Joint,
                ..opts.clone()
            },
            OffsetChoice::Estimate,
            None,
            &mut |_| {},
        )
        .map_err(|e| {
            CliError::solve(format!(
                "{}: re-solving for the diagnostics: {e}",
                loaded.source
            ))
        })?;
        notes.push(tr!("The diagnostics re-solved the sweep with the continuous model: v = [{:.6}, {:.6}, {:.6}] ± {:.4}°, τ {}.",
            sweep.solution.direction.x,
            sweep.solution.direction.y,
            sweep.solution.direction.z,
            sweep.solution.direction_sigma_deg,
            sweep.time_offset
        ));
        let joint_opts = pipeline::joint_options(session, stated_mm, &opts, None);
        Some(diagnostics::run_sweep(
            data,
            &sweep,
            &DiagnosticOptions::new(joint_opts),
            &mut |_, _, _| {},
        ))
    } else if args.diagnostics {
        let joint_opts = pipeline::joint_options(
            session,
            stated_mm,
            &CalibrateOptions {
                method: Method::Joint,
                ..opts.clone()
            },
            None,
        );
        let solution = joint::solve_from(&stops, &model, &joint_opts).map_err(|e| {
            CliError::solve(format!(
                "{}: re-solving for the diagnostics: {e}",
                loaded.source
            ))
        })?;
        let v = Vector3::from(calibration.direction);
        let apart_deg = v.angle(&solution.direction).to_degrees();
        notes.push(tr!("The diagnostics re-solved v with the joint method ({} radius), warm-started from the calibration, on the {} stops holding the sphere: v = [{:.6}, {:.6}, {:.6}] ± {:.4}°, {apart_deg:.4}° from the calibration's v.",
            if calibration.radius_estimated { tr!("free") } else { tr!("known") },
            stops.len(),
            solution.direction.x,
            solution.direction.y,
            solution.direction.z,
            solution.direction_sigma_deg
        ));
        Some(diagnostics::run_all(
            &stops,
            &solution,
            &DiagnosticOptions::new(joint_opts),
        ))
    } else {
        None
    };

    let validation_loaded = match &args.validation {
        Some(path) => {
            let box_session = files::read_session(path)?;
            for w in &box_session.warnings {
                writeln!(io.err, "railcal: warning: {w}").ok();
            }
            let mopts = MeasureOptions {
                planes: pipeline::plane_options(&box_session.session, args.noise_mm, args.planes),
                direction_sigma_deg: calibration.direction_uncertainty_deg,
            };
            let v = Vector3::from(calibration.direction);
            let placement =
                Placement::with_calibration(&box_session.session, calibration.time_offset.as_ref())
                    .and_then(|p| RailCloud::from_session(&box_session.session, &p))
                    .map_err(|e| CliError::input_from(&box_session.source, e))?;
            let m = measure_cloud(&placement, &v, &mopts).map_err(|e| match e {
                MeasureError::BadDirection(_) | MeasureError::BadSigma(_) => {
                    CliError::input_from(&calib_source, e)
                }
                _ => CliError::solve_from(&box_session.source, e),
            })?;
            Some((box_session.source, m))
        }
        None => None,
    };

    let input = ReportInput {
        session_source: &loaded.source,
        session,
        calibration_source: &calib_source,
        calibration: &calibration,
        radius_sigma_mm,
        detection: Some(&detection),
        stop_residuals: &residuals,
        included: &included,
        iterations: &curves,
        diagnostics: diagnostics.as_ref(),
        validation: validation_loaded
            .as_ref()
            .map(|(source, m)| ValidationInput {
                source,
                measurement: m,
                nominal: args.nominal.clone(),
            }),
        notes,
        software_version: env!("CARGO_PKG_VERSION"),
        generated_at: report::utc_now(),
    };
    let html = report::render_html(&input);
    report::write_report(&args.out, &html)?;
    let mut extras = String::new();
    if let Some(d) = &diagnostics {
        write!(extras, ", diagnostics {}", d.worst().as_str()).ok();
    }
    if let Some((source, m)) = &validation_loaded {
        write!(extras, ", validation {source} ({} planes)", m.planes.len()).ok();
    }
    write_report(
        io,
        &format!(
            "wrote {}: calibration report of {} ({} of {} stops used{extras})\n",
            args.out.display(),
            loaded.source,
            stops.len(),
            session.stops.len()
        ),
    )
}
