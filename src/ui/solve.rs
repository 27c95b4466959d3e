//! The Solve panel: method, radius and loss; the iteration-error chart (the paper's
//! Fig. 4: E_m against iteration m, both methods overlaid); the results table (the paper's
//! Table 1 plus the angle from the scan normal, centre, radius and 1σ cone); warnings when
//! the data cannot support the result; the diagnostics of the joint solution.

use crate::i18n::tr;
use egui::{Color32, Ui};
use egui_plot::{Legend, Line, MarkerShape, Plot, PlotPoints, Points};

use super::document::{SolveRun, support_warnings};
use super::panel::{Action, Panel, PanelCtx, PanelId};
use super::settings::{LossSetting, MethodSetting};
use super::widgets::{self, vec3};
use crate::model::Method;
use crate::solver::diagnostics::Verdict;

const JOINT_COLOR: Color32 = Color32::from_rgb(40, 120, 220);
const PAPER_COLOR: Color32 = Color32::from_rgb(220, 110, 30);

/// One row of the results table: a label, its tooltip, and the joint and paper cells.
pub type ResultRow = (&'static str, &'static str, Option<String>, Option<String>);

/// The results table's rows (also what the UI tests read).
#[must_use]
pub fn result_rows(joint: Option<&SolveRun>, paper: Option<&SolveRun>) -> Vec<ResultRow> {
    type Cell = fn(&SolveRun) -> String;
    let rows: [(&'static str, &'static str, Cell); 10] = [
        (
            tr!("initial v"),
            tr!("v_0, the closed-form first estimate the iterations start from."),
            |r| {
                r.curve
                    .first()
                    .map_or_else(|| "–".into(), |c| vec3(&c.direction, 6))
            },
        ),
        (
            tr!("final v"),
            tr!("The solved direction of rail travel in the lidar frame (unit vector)."),
            |r| {
                let v = r.solution.direction;
                vec3(&[v.x, v.y, v.z], 6)
            },
        ),
        (
            tr!("1σ cone of v"),
            tr!(
                "The angle within which v lies with 68% confidence (joint method: from the Fisher information; paper method: local fit only)."
            ),
            |r| format!("{:.4}°", r.solution.direction_sigma_deg),
        ),
        (
            tr!("E (eq. 11)"),
            tr!("Mean absolute distance of the sphere points from the fitted sphere."),
            |r| format!("{:.4} mm", r.solution.mean_abs_residual_mm),
        ),
        (
            tr!("RMS residual"),
            tr!("Root-mean-square of the same distances."),
            |r| format!("{:.4} mm", r.solution.rms_residual_mm),
        ),
        (
            tr!("angle from scan normal"),
            tr!("How far the rail is from perpendicular to the scan plane."),
            |r| format!("{:.4}°", r.solution.angle_from_scan_normal_deg()),
        ),
        (
            tr!("sphere centre"),
            tr!("The ball's centre in the frame of stop 0, mm."),
            |r| {
                let c = r.solution.sphere_center_mm;
                vec3(&[c.x, c.y, c.z], 3)
            },
        ),
        (
            tr!("sphere radius"),
            tr!("Known, or estimated with its 1σ when the radius is free."),
            |r| match r.solution.radius_sigma_mm {
                Some(s) if r.solution.radius_estimated => {
                    tr!("{:.3} ± {s:.3} mm (estimated)", r.solution.sphere_radius_mm)
                }
                _ => tr!("{:.3} mm (known)", r.solution.sphere_radius_mm),
            },
        ),
        (
            tr!("time offset τ"),
            tr!(
                "Continuous sweeps: how much later the rail's reports are stamped than the lidar's returns, with its 1σ (– for stop-and-go)."
            ),
            |r| r.time_offset.map_or_else(|| "–".into(), |t| t.to_string()),
        ),
        (
            tr!("iterations / stops / points"),
            tr!("Iterations to convergence, stops and points used."),
            |r| {
                format!(
                    "{} / {} / {}",
                    r.solution.iterations.len().saturating_sub(1),
                    r.solution.stops_used,
                    r.solution.points_used
                )
            },
        ),
    ];
    rows.iter()
        .map(|(label, tip, f)| (*label, *tip, joint.map(f), paper.map(f)))
        .collect()
}

/// The Solve panel: everything it shows is the analysis' and the settings'.
#[derive(Debug, Default)]
pub struct SolvePanel;

impl SolvePanel {
    /// The panel's id.
    pub const ID: PanelId = PanelId("solve");
}

impl Panel for SolvePanel {
    fn id(&self) -> PanelId {
        Self::ID
    }

    fn title(&self) -> &'static str {
        tr!("Solve")
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        solve_options(ui, ctx, actions);
        ui.separator();
        if ctx.doc.is_none() {
            ui.label(tr!("No session: open or capture one first."));
            return;
        }
        let analysis = ctx.analysis;
        if let Some(e) = &analysis.find_error {
            ui.colored_label(ui.visuals().error_fg_color, tr!("sphere not found: {e}"));
        }
        if let Some(e) = &analysis.solve_error {
            ui.colored_label(ui.visuals().error_fg_color, e);
        }
        let warnings = analysis
            .best()
            .map(|r| support_warnings(r, analysis.detection.as_ref(), ctx.settings.noise_mm))
            .unwrap_or_default();
        for w in &warnings {
            ui.colored_label(ui.visuals().warn_fg_color, format!("⚠ {w}"));
        }
        ui.columns(2, |cols| {
            error_chart(&mut cols[0], ctx);
            results_table(&mut cols[1], ctx);
        });
    }
}

/// The method, radius and loss (settings: changing one solves again), and Solve.
fn solve_options(ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
    let mut changed = false;
    let mut s = ctx.settings.clone();
    ui.horizontal(|ui| {
            let s = &mut s;
            changed |= widgets::choice(
                ui,
                tr!("method"),
                &mut s.method,
                &[
                    (MethodSetting::Joint, tr!("joint (maximum likelihood)")),
                    (MethodSetting::Paper, tr!("paper (Liu et al. 2025)")),
                    (MethodSetting::Both, tr!("both, overlaid")),
                ],
                tr!("The joint method fits centre and direction together; the paper's alternates between them."),
            );
            changed |= ui
                .checkbox(&mut s.free_radius, tr!("free radius"))
                .on_hover_text(tr!("Estimate the ball's radius too (joint method), e.g. to check its label."))
                .changed();
            changed |= widgets::choice(
                ui,
                tr!("loss"),
                &mut s.loss,
                &[
                    (LossSetting::None, tr!("least squares")),
                    (LossSetting::Huber, tr!("Huber")),
                    (LossSetting::Cauchy, tr!("Cauchy")),
                ],
                tr!("A robust loss down-weights points far from the sphere (joint method)."),
            );
            if s.loss != LossSetting::None {
                changed |= widgets::number(ui, tr!("scale"), &mut s.loss_scale_mm, " mm", 0.1, tr!("Residual beyond which the robust loss down-weights.")).drag_stopped();
            }
            changed |= widgets::number(ui, tr!("noise σ"), &mut s.noise_mm, " mm", 0.01, tr!("The lidar's range noise at normal incidence (weights the fit and sets the uncertainty).")).drag_stopped();
        });
    if s != *ctx.settings {
        actions.push(Action::SetSettings(Box::new(s)));
    }
    ui.horizontal(|ui| {
        if ctx.work.solving {
            ui.spinner();
            ui.label(tr!("solving…"));
            if ui.button(tr!("Cancel solve")).clicked() {
                actions.push(Action::CancelSolve);
            }
        } else if ui
            .add_enabled(
                ctx.analysis.detection.is_some(),
                egui::Button::new(tr!("Solve")),
            )
            .on_hover_text(tr!(
                "Solve for v with these options on the solver thread. (Ctrl+R)"
            ))
            .clicked()
        {
            actions.push(Action::Solve);
        }
        if ctx.work.finding {
            ui.spinner();
            ui.label(tr!("finding the sphere…"));
        }
    });
    if changed && ctx.analysis.detection.is_some() {
        actions.push(Action::Solve);
    }
}

/// The iteration-error chart: the solve in progress's curves, else the solutions'.
fn error_chart(ui: &mut Ui, ctx: &PanelCtx<'_>) {
    ui.label(tr!("Iteration error (Fig. 4)"))
            .on_hover_text(tr!("E_m, the mean distance of the sphere points from the sphere, after each iteration m (0 = the initial estimate)."));
    let curves: Vec<(Method, Vec<[f64; 2]>)> = if ctx.work.solving {
        [Method::Joint, Method::Paper]
            .into_iter()
            .map(|m| {
                let pts = ctx
                    .live_curve
                    .iter()
                    .filter(|(mm, _)| *mm == m)
                    .map(|(_, r)| [r.m as f64, r.mean_abs_residual_mm])
                    .collect();
                (m, pts)
            })
            .collect()
    } else {
        [
            (Method::Joint, ctx.analysis.joint.as_ref()),
            (Method::Paper, ctx.analysis.paper.as_ref()),
        ]
        .into_iter()
        .filter_map(|(m, r)| {
            r.map(|r| {
                (
                    m,
                    r.curve
                        .iter()
                        .map(|c| [c.m as f64, c.mean_abs_residual_mm])
                        .collect(),
                )
            })
        })
        .collect()
    };
    Plot::new("error-curve")
        .legend(Legend::default())
        .x_axis_label(tr!("iteration m"))
        .y_axis_label(tr!("E_m (mm)"))
        .height(ui.available_height().max(200.0))
        .show(ui, |plot| {
            for (m, pts) in curves {
                if pts.is_empty() {
                    continue;
                }
                let (name, color) = match m {
                    Method::Joint => (tr!("joint"), JOINT_COLOR),
                    Method::Paper => (tr!("paper"), PAPER_COLOR),
                };
                plot.line(
                    Line::new(name, PlotPoints::from(pts.clone()))
                        .color(color)
                        .width(2.0),
                );
                plot.points(
                    Points::new(name, pts)
                        .color(color)
                        .shape(MarkerShape::Circle)
                        .radius(3.0),
                );
            }
        });
}

/// The results table (Table 1), how the solve stopped, and the diagnostics.
fn results_table(ui: &mut Ui, ctx: &PanelCtx<'_>) {
    ui.label(tr!("Results (Table 1)"))
            .on_hover_text(tr!("The paper's Table 1 with what railcal adds: angle from the scan normal, centre, radius and the 1σ cone of v."));
    let joint = ctx.analysis.joint.as_ref();
    let paper = ctx.analysis.paper.as_ref();
    if joint.is_none() && paper.is_none() {
        ui.label(if ctx.work.busy() {
            tr!("working…")
        } else {
            tr!("no solution yet")
        });
        return;
    }
    egui::Grid::new("results")
        .striped(true)
        .num_columns(3)
        .show(ui, |ui| {
            ui.strong("");
            if joint.is_some() {
                ui.strong(tr!("joint"));
            }
            if paper.is_some() {
                ui.strong(tr!("paper"));
            }
            ui.end_row();
            for (label, tip, j, p) in result_rows(joint, paper) {
                ui.label(label).on_hover_text(tip);
                if let Some(j) = j {
                    ui.monospace(j);
                }
                if let Some(p) = p {
                    ui.monospace(p);
                }
                ui.end_row();
            }
        });
    if let Some(r) = joint.or(paper) {
        ui.add_space(6.0);
        ui.label(tr!(
            "stopped: {}",
            super::words::termination(&r.solution.termination)
        ));
    }
    ui.add_space(10.0);
    diagnostics_section(ui, ctx);
}

/// The diagnostics of the joint solution: one row per check, with its verdict.
fn diagnostics_section(ui: &mut Ui, ctx: &PanelCtx<'_>) {
    ui.label(tr!("Diagnostics")).on_hover_text(tr!("Checks of the calibration data itself: do subsets agree, is the rail's scale right, is it straight, do the ranges read true, is the ball the stated size?"));
    let Some(d) = &ctx.analysis.diagnostics else {
        if ctx.work.diagnosing {
            ui.horizontal(|ui| {
                ui.spinner();
                ui.label(tr!("running the diagnostics…"));
            });
        } else if let Some(e) = &ctx.analysis.diagnostics_error {
            ui.colored_label(ui.visuals().error_fg_color, e);
        } else {
            ui.label(tr!("solve with the joint method to run them"));
        }
        return;
    };
    egui::Grid::new("diagnostics")
        .striped(true)
        .num_columns(4)
        .show(ui, |ui| {
            for h in [tr!("check"), tr!("value"), tr!("evidence"), tr!("verdict")] {
                ui.strong(h);
            }
            ui.end_row();
            for s in d.summaries() {
                ui.label(s.name).on_hover_text(&s.reason);
                ui.monospace(&s.value).on_hover_text(&s.reason);
                ui.label(s.sigmas.map_or_else(|| "–".into(), |z| format!("{z:.1}σ")));
                let (text, color) = match s.verdict {
                    Some(Verdict::Ok) => (tr!("ok"), egui::Color32::from_rgb(80, 200, 80)),
                    Some(Verdict::Warn) => (tr!("warn"), ui.visuals().warn_fg_color),
                    Some(Verdict::Fail) => (tr!("FAIL"), ui.visuals().error_fg_color),
                    None => (tr!("n/a"), ui.visuals().weak_text_color()),
                };
                ui.colored_label(color, text).on_hover_text(&s.reason);
                ui.end_row();
            }
        });
    ui.label(tr!(
        "overall: {} (hover a row for its reason)",
        d.worst().label()
    ));
}
