//! The guided calibration's review after a capture: the result, each diagnostic in plain
//! words, and what to redo for each one that failed or is doubtful. Pure logic over what
//! the workbench has worked out ([`Analysis`], [`Diagnostics`]), plus [`review_ui`] to draw
//! it with the export buttons.
//!
//! The words about the data come from where they are made: the solver's and the sphere
//! finder's warnings through [`support_warnings`], each check's figure and one-sentence
//! reason from [`Diagnostics::summaries`], the verdicts' and the solver's stop reasons
//! from their own labels ([`Verdict::label`], [`super::words::termination`]). What this
//! module adds is the advice: for each check that does not pass, what to do about it at
//! the rig.

use crate::i18n::tr;
use egui::{RichText, Ui};

use super::document::{Analysis, SolveRun, support_warnings};
use super::panel::Action;
use crate::solver::diagnostics::{Check, Diagnostics, Verdict};

/// The review of one solve.
#[derive(Debug, Clone, PartialEq)]
pub struct Review {
    /// The overall verdict: the worst check's, `Fail` when there is no result, `None` when
    /// there is a result but no diagnostics of it (a paper-method solution, or they failed
    /// or have not run): a result nothing has checked is not "ok".
    pub verdict: Option<Verdict>,
    /// The result in a few lines (v and its cone, E, stops used, the solver's stop), or why
    /// there is none.
    pub result: Vec<String>,
    /// What the solver and the sphere finder warn about.
    pub warnings: Vec<String>,
    /// One line per diagnostic check (empty before the diagnostics have run).
    pub checks: Vec<CheckLine>,
    /// What to redo, most important first, without repeats.
    pub redo: Vec<String>,
}

/// One diagnostic in plain words.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckLine {
    /// Which check.
    pub kind: Check,
    /// Its name.
    pub name: String,
    /// Its verdict (`None`: it could not be computed).
    pub verdict: Option<Verdict>,
    /// The figure and the check's own sentence.
    pub text: String,
    /// What to do when it failed or is doubtful.
    pub redo: Option<String>,
}

/// What to do at the rig when `check` warns or fails. `worst_stop` is the stop the
/// leave-one-stop-out check points at.
#[must_use]
pub fn redo_for(check: Check, worst_stop: Option<usize>) -> String {
    match check {
        Check::LeaveOneOut => match worst_stop {
            Some(k) => tr!("Look at stop {k} in Stops: exclude it if its points are not all on the ball (clutter, an edge of the ball's holder), or capture it again."),
            None => tr!("Look for a stop whose points are not all on the ball in Stops, and exclude it.").into(),
        },
        Check::SplitOddEven => tr!("Set the lidar's noise σ₀ in Solve to what it really is, and look for stops with clutter on the ball; capture again if several stops are bad.").into(),
        Check::SplitLowerUpper => tr!("Make sure the ball cannot move during the capture, measure its radius, and check that the rail is straight; then capture again.").into(),
        Check::OffsetBySpeed => tr!("The lidar–rail time offset differs between the speeds: check the rail for backlash, then sweep again at both feeds.").into(),
        Check::RailScale => tr!("Check the rail controller's steps per mm (GRBL $100–$102) against a ruler, and measure the ball: a wrong radius pulls on the scale too.").into(),
        Check::Straightness => tr!("The rail bends or wobbles: support or straighten it, or capture over the straight part of the travel only.").into(),
        Check::RangeBias => tr!("Measure the ball's diameter and enter its radius (or solve with the radius free); if the ball is right, the lidar's ranges need an offset correction.").into(),
        Check::Radius => tr!("Measure the ball (its circumference ÷ 2π at the equator) and enter that radius, or solve with the radius free.").into(),
    }
}

/// The result of `run` in a few lines.
#[must_use]
pub fn result_lines(run: &SolveRun, included: usize, total: usize) -> Vec<String> {
    let s = &run.solution;
    let v = s.direction;
    let mut out = vec![
        tr!(
            "v = ({:.6}, {:.6}, {:.6}), within {:.4}° (1σ), {:.3}° from the scan plane's normal",
            v.x,
            v.y,
            v.z,
            s.direction_sigma_deg,
            s.angle_from_scan_normal_deg()
        ),
        tr!(
            "E = {:.3} mm (RMS {:.3} mm) over {} sphere points",
            s.mean_abs_residual_mm,
            s.rms_residual_mm,
            s.points_used
        ),
        tr!(
            "{} stops carry the ball ({included} of {total} included); the solver {}",
            s.stops_used,
            super::words::termination(&s.termination)
        ),
    ];
    if let Some(t) = run.time_offset.filter(|t| t.estimated) {
        out.push(match t.uncertainty_s {
            Some(u) => tr!(
                "lidar–rail time offset τ = {:.2} ± {:.2} ms",
                1e3 * t.offset_s,
                1e3 * u
            ),
            None => tr!("lidar–rail time offset τ = {:.2} ms", 1e3 * t.offset_s),
        });
    }
    out
}

/// The diagnostics in plain words, each with what to redo when it is not ok.
#[must_use]
pub fn check_lines(d: &Diagnostics) -> Vec<CheckLine> {
    let worst_stop = d.leave_one_out.as_ref().ok().map(|l| l.worst_stop_index);
    d.summaries()
        .into_iter()
        .map(|s| {
            let doubtful = s.verdict.is_some_and(|v| v != Verdict::Ok);
            let head = match s.verdict {
                Some(_) => format!("{}: ", s.value),
                None => String::new(),
            };
            CheckLine {
                kind: s.kind,
                name: s.name.to_owned(),
                verdict: s.verdict,
                text: format!("{head}{}", s.reason),
                redo: doubtful.then(|| redo_for(s.kind, worst_stop)),
            }
        })
        .collect()
}

/// Reviews what the workbench worked out: `included` of `total` stops were used, the
/// lidar's noise is `noise_mm` (the support warnings judge residuals by it), `diagnostics`
/// once they have run for the current solution.
#[must_use]
pub fn review(
    analysis: &Analysis,
    diagnostics: Option<&Diagnostics>,
    (included, total): (usize, usize),
    noise_mm: f64,
) -> Review {
    let Some(run) = analysis.best() else {
        let (why, redo) = match (&analysis.find_error, &analysis.solve_error) {
            (Some(e), _) => (
                tr!("The ball was not found: {e}"),
                tr!("Check the sphere radius and the region of interest, then solve again; or capture again with the ball in the scan plane at more stops.").to_owned(),
            ),
            (None, Some(e)) => (
                tr!("The solve failed: {e}"),
                tr!("Capture again with more stops across the ball's equator.").to_owned(),
            ),
            (None, None) => (
                tr!("No result yet.").to_owned(),
                tr!("Solve the session.").to_owned(),
            ),
        };
        return Review {
            verdict: Some(Verdict::Fail),
            result: vec![why],
            warnings: Vec::new(),
            checks: Vec::new(),
            redo: vec![redo],
        };
    };
    let checks = diagnostics.map(check_lines).unwrap_or_default();
    let mut ranked: Vec<&CheckLine> = checks.iter().filter(|c| c.redo.is_some()).collect();
    // Failures first, then warnings, each in the checks' order.
    ranked.sort_by_key(|c| std::cmp::Reverse(c.verdict));
    let mut redo: Vec<String> = Vec::new();
    for r in ranked.iter().filter_map(|c| c.redo.clone()) {
        if !redo.contains(&r) {
            redo.push(r);
        }
    }
    Review {
        verdict: diagnostics.map(Diagnostics::worst),
        result: result_lines(run, included, total),
        warnings: support_warnings(run, analysis.detection.as_ref(), noise_mm),
        checks,
        redo,
    }
}

/// Draws a review: the overall verdict, the result, the warnings, the checks with their
/// advice, what to redo, and the export buttons (which push their file actions).
pub fn review_ui(ui: &mut Ui, r: &Review, actions: &mut Vec<Action>) {
    let color = |v: Option<Verdict>, ui: &Ui| match v {
        Some(Verdict::Ok) => egui::Color32::from_rgb(60, 170, 80),
        Some(Verdict::Warn) => ui.visuals().warn_fg_color,
        Some(Verdict::Fail) => ui.visuals().error_fg_color,
        None => ui.visuals().weak_text_color(),
    };
    let overall = match r.verdict {
        Some(v) => tr!("Overall: {}", v.label()),
        None => tr!("Overall: not checked (no diagnostics of this result)").to_owned(),
    };
    ui.label(RichText::new(overall).strong().color(color(r.verdict, ui)));
    for l in &r.result {
        ui.label(l);
    }
    for w in &r.warnings {
        ui.colored_label(ui.visuals().warn_fg_color, format!("⚠ {w}"));
    }
    if !r.checks.is_empty() {
        ui.separator();
        ui.strong(tr!("Diagnostics"));
        for c in &r.checks {
            ui.horizontal_wrapped(|ui| {
                let verdict = c.verdict.map_or(tr!("n/a"), |v| v.label());
                ui.label(RichText::new(verdict).color(color(c.verdict, ui)).strong());
                ui.label(RichText::new(&c.name).strong());
                ui.label(&c.text);
            });
        }
    }
    if !r.redo.is_empty() {
        ui.separator();
        ui.strong(tr!("What to redo"));
        for (k, t) in r.redo.iter().enumerate() {
            ui.label(format!("{}. {t}", k + 1));
        }
    }
    ui.separator();
    ui.horizontal_wrapped(|ui| {
        for (label, tip, action) in super::files_panel::dialog_buttons() {
            if action.writes() && ui.button(label).on_hover_text(tip).clicked() {
                actions.push(Action::AskPath(action));
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::{self, CalibrateOptions};
    use crate::solver::diagnostics::{self, DiagnosticOptions};

    /// A session simulated from `scenario`, found, solved and diagnosed as the workbench
    /// does.
    fn analysed(scenario: &str) -> (Analysis, Diagnostics) {
        let cfg = crate::sim::scenario(scenario).expect("scenario");
        let (session, _) = crate::sim::simulate(&cfg, 7);
        let opts = CalibrateOptions::default();
        let det = pipeline::find(&session, 114.0, &opts).expect("found");
        let pts = pipeline::included_points(&det, None);
        let sol = pipeline::solve(&session, &pts, 114.0, &opts, None, &mut |_| {}).expect("solved");
        let stops = pts.len();
        let diag_opts =
            DiagnosticOptions::new(pipeline::joint_options(&session, 114.0, &opts, None));
        let d = diagnostics::run_all(&pts, &sol, &diag_opts);
        let run = SolveRun {
            solution: sol,
            curve: Vec::new(),
            elapsed_s: 0.0,
            stops_used: (0..stops).collect(),
            time_offset: None,
        };
        let a = Analysis {
            detection: Some(det),
            radius_mm: Some(114.0),
            joint: Some(run),
            ..Analysis::default()
        };
        (a, d)
    }

    #[test]
    fn a_clean_session_reads_as_a_result_with_nothing_to_redo() {
        let (a, d) = analysed("paper-like");
        let r = review(&a, Some(&d), (35, 35), 0.8);
        assert_eq!(r.verdict, Some(d.worst()));
        assert!(r.result[0].starts_with("v = ("), "{}", r.result[0]);
        assert!(r.result[1].starts_with("E = "), "{}", r.result[1]);
        assert_eq!(r.checks.len(), d.summaries().len());
        for c in &r.checks {
            assert_eq!(
                c.redo.is_some(),
                c.verdict.is_some_and(|v| v != Verdict::Ok)
            );
            assert!(!c.text.is_empty());
        }
        let doubtful = r.checks.iter().filter(|c| c.redo.is_some()).count();
        assert_eq!(r.redo.is_empty(), doubtful == 0, "{:?}", r.redo);
        assert!(r.redo.len() <= doubtful);
        assert_ne!(r.verdict, Some(Verdict::Fail), "{:?}", r.checks);
    }

    #[test]
    fn a_result_without_diagnostics_is_not_checked_rather_than_ok() {
        let (a, _) = analysed("paper-like");
        let r = review(&a, None, (35, 35), 0.8);
        assert_eq!(r.verdict, None);
        assert!(r.checks.is_empty() && r.redo.is_empty());
        assert!(r.result[0].starts_with("v = ("), "{}", r.result[0]);
    }

    #[test]
    fn a_rail_scale_error_says_to_check_the_steps_per_mm() {
        let (a, d) = analysed("rail-scale");
        assert_eq!(
            d.rail_scale.as_ref().map(|s| s.verdict).ok(),
            Some(Verdict::Fail)
        );
        let r = review(&a, Some(&d), (35, 35), 0.8);
        assert_eq!(r.verdict, Some(Verdict::Fail));
        let line = r
            .checks
            .iter()
            .find(|c| c.kind == Check::RailScale)
            .expect("a rail scale line");
        assert_eq!(
            line.redo.as_deref(),
            Some(redo_for(Check::RailScale, None).as_str())
        );
        assert!(r.redo.iter().any(|t| t.contains("steps per mm")));
    }

    #[test]
    fn without_a_result_the_review_says_why_and_what_to_redo() {
        let a = Analysis {
            find_error: Some("the sphere was found in 2 stops, fewer than 3".into()),
            ..Analysis::default()
        };
        let r = review(&a, None, (0, 10), 0.8);
        assert_eq!(r.verdict, Some(Verdict::Fail));
        assert!(r.result[0].contains("fewer than 3"));
        assert_eq!(r.redo.len(), 1);
        let none = review(&Analysis::default(), None, (0, 0), 0.8);
        assert_eq!(none.redo, vec!["Solve the session.".to_owned()]);
    }

    #[test]
    fn the_worst_stop_is_named_in_the_leave_one_out_advice() {
        assert!(redo_for(Check::LeaveOneOut, Some(12)).contains("stop 12"));
        for c in [
            Check::SplitOddEven,
            Check::SplitLowerUpper,
            Check::OffsetBySpeed,
            Check::RailScale,
            Check::Straightness,
            Check::RangeBias,
            Check::Radius,
        ] {
            assert!(!redo_for(c, None).is_empty());
        }
    }
}
