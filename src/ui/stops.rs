//! The Stops panel: a table of stops (rail position, sphere points, circle radius, h_k,
//! arc coverage, residual, included), the selected stop's raw scan with its sphere points
//! coloured by residual, the fitted circle and the rejected returns near the ball, and a
//! per-stop residual bar chart (click a bar to select its stop).

use crate::i18n::tr;
use egui::{Color32, Ui};
use egui_plot::{Bar, BarChart, Legend, MarkerShape, Plot, Points};

use super::document::{Analysis, Document, point_residuals, stop_returns};
use super::panel::{Action, Event, Panel, PanelCtx, PanelId};
use super::plots::{binned_points, circle_line, diverging_bins, lidar_frame, polar_label};

/// One row of the stops table.
#[derive(Debug, Clone, PartialEq)]
pub struct StopRow {
    /// Index in the session.
    pub stop: usize,
    /// Rail position, mm.
    pub rail_mm: f64,
    /// Sphere returns found.
    pub points: usize,
    /// Fitted circle radius, mm.
    pub circle_radius_mm: Option<f64>,
    /// Height of the scan plane above the sphere centre, mm (from the solution).
    pub h_mm: Option<f64>,
    /// Arc of the circle covered by returns, degrees.
    pub arc_deg: Option<f64>,
    /// RMS residual under the solution, mm.
    pub rms_mm: Option<f64>,
    /// Used in the solve.
    pub included: bool,
}

/// Where each stop's detection and solution are: built once per frame in O(stops), so
/// that a row (drawn only when visible) is found without searching.
#[derive(Debug, Default)]
pub struct StopIndex {
    detection: Vec<Option<usize>>,
    solution: Vec<Option<usize>>,
}

impl StopIndex {
    /// The index of `analysis` for a session of `stops` stops.
    #[must_use]
    pub fn new(stops: usize, analysis: &Analysis) -> Self {
        let mut detection = vec![None; stops];
        if let Some(d) = &analysis.detection {
            for (i, s) in d.stops.iter().enumerate() {
                if let Some(slot) = detection.get_mut(s.stop_index) {
                    slot.get_or_insert(i);
                }
            }
        }
        let mut solution = vec![None; stops];
        if let Some(r) = analysis.best() {
            for (i, s) in r.solution.stops.iter().enumerate() {
                if let Some(slot) = solution.get_mut(s.stop_index) {
                    slot.get_or_insert(i);
                }
            }
        }
        Self {
            detection,
            solution,
        }
    }

    /// The row of stop `k` (`None` past the session's end).
    #[must_use]
    pub fn row(&self, doc: &Document, analysis: &Analysis, k: usize) -> Option<StopRow> {
        let s = doc.session.stops.get(k)?;
        let d = self
            .detection
            .get(k)
            .copied()
            .flatten()
            .and_then(|i| analysis.detection.as_ref()?.stops.get(i));
        let r = self
            .solution
            .get(k)
            .copied()
            .flatten()
            .and_then(|i| analysis.best()?.solution.stops.get(i));
        Some(StopRow {
            stop: k,
            rail_mm: s.rail_mm,
            points: d.map_or(0, |d| d.points_mm.len()),
            circle_radius_mm: d.and_then(|d| d.circle.map(|c| c.circle.radius_mm)),
            h_mm: r.map(|r| r.h_mm),
            arc_deg: d.and_then(|d| d.circle.map(|c| c.arc_deg)),
            rms_mm: r.map(|r| r.rms_mm),
            included: doc.included.get(k).copied().unwrap_or(true),
        })
    }
}

/// The rows of the stops table of `doc`, with what `analysis` found.
#[must_use]
pub fn stop_rows(doc: Option<&Document>, analysis: &Analysis) -> Vec<StopRow> {
    let Some(doc) = doc else {
        return Vec::new();
    };
    let n = doc.session.stops.len();
    let index = StopIndex::new(n, analysis);
    (0..n).filter_map(|k| index.row(doc, analysis, k)).collect()
}

/// The Stops panel and the stop selected in it.
#[derive(Debug, Default)]
pub struct StopsPanel {
    /// The stop whose scan is shown.
    pub selected: Option<usize>,
}

impl StopsPanel {
    /// The panel's id.
    pub const ID: PanelId = PanelId("stops");
}

impl Panel for StopsPanel {
    fn id(&self) -> PanelId {
        Self::ID
    }

    fn title(&self) -> &'static str {
        tr!("Stops")
    }

    fn on_event(&mut self, event: Event) {
        if event == Event::DocumentReplaced {
            self.selected = None;
        }
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        if ctx.doc.is_none() {
            ui.label(tr!(
                "No session: open one (Files, Ctrl+O, or drop a file here) or capture one."
            ));
            return;
        }
        if let Some(e) = &ctx.analysis.find_error {
            ui.colored_label(ui.visuals().error_fg_color, tr!("sphere not found: {e}"));
        }
        let Some(doc) = ctx.doc else {
            return;
        };
        let n = doc.session.stops.len();
        let index = StopIndex::new(n, ctx.analysis);
        let mut toggled: Option<(usize, bool)> = None;
        let mut selected = self.selected;
        let avail = ui.available_height();
        let unit = if doc.session.motion == crate::model::Motion::Continuous {
            tr!("revolutions (one stop each)")
        } else {
            tr!("stops")
        };
        ui.columns(2, |cols| {
            let left = &mut cols[0];
            left.label(tr!("{n} {unit}, {} included · click a row's number to inspect it",
                doc.included_count()
            ));
            // Only the visible rows are laid out (a sweep has thousands); the header is
            // drawn above the first visible row, over the one scrolled under it.
            let row_height = left.spacing().interact_size.y;
            egui::ScrollArea::vertical()
                .id_salt("stops-table")
                .max_height(avail * 0.6)
                .show_rows(left, row_height, n + 1, |ui, visible| {
                    egui::Grid::new("stops-grid").striped(true).num_columns(8).show(ui, |ui| {
                        for (h, tip) in [
                            (tr!("stop"), tr!("Index of the stop in the session (0 defines the frame).")),
                            (tr!("rail mm"), tr!("The rail's reported position.")),
                            (tr!("points"), tr!("Returns on the sphere found at this stop.")),
                            (tr!("circle r mm"), tr!("Radius of the circle fitted to the stop's sphere returns.")),
                            (tr!("h mm"), tr!("Height of the scan plane above the sphere's centre, from the solution.")),
                            (tr!("arc °"), tr!("How much of the circle the returns cover.")),
                            (tr!("RMS mm"), tr!("RMS residual of the stop's points under the solution.")),
                            (tr!("use"), tr!("Include the stop in the solve (unticking re-solves).")),
                        ] {
                            ui.strong(h).on_hover_text(tip);
                        }
                        ui.end_row();
                        let opt = |v: Option<f64>, d: usize| v.map_or_else(|| "–".to_string(), |x| format!("{x:.d$}"));
                        let rows = visible.start..visible.end.saturating_sub(1);
                        for r in rows.filter_map(|k| index.row(doc, ctx.analysis, k)) {
                            if ui
                                .selectable_label(selected == Some(r.stop), format!("{}", r.stop))
                                .clicked()
                            {
                                selected = Some(r.stop);
                            }
                            ui.label(format!("{:.2}", r.rail_mm));
                            ui.label(format!("{}", r.points));
                            ui.label(opt(r.circle_radius_mm, 2));
                            ui.label(opt(r.h_mm, 2));
                            ui.label(opt(r.arc_deg, 0));
                            ui.label(opt(r.rms_mm, 3));
                            let mut inc = r.included;
                            if ui
                                .checkbox(&mut inc, "")
                                .on_hover_text(tr!("Use stop {} in the solve", r.stop))
                                .changed()
                            {
                                toggled = Some((r.stop, inc));
                            }
                            ui.end_row();
                        }
                    });
                });
            left.separator();
            left.label(tr!("RMS residual per stop (click a bar)"))
                .on_hover_text(tr!("Each bar is a stop's RMS residual under the solution; a tall bar is a stop to look at."));
            let solved = ctx.analysis.best().map_or(&[][..], |r| &r.solution.stops[..]);
            let bars: Vec<Bar> = solved
                .iter()
                .map(|s| {
                    let k = s.stop_index;
                    let fill = if selected == Some(k) {
                        Color32::from_rgb(255, 140, 0)
                    } else if doc.included.get(k).copied().unwrap_or(true) {
                        Color32::from_rgb(90, 140, 220)
                    } else {
                        Color32::GRAY
                    };
                    Bar::new(k as f64, s.rms_mm).width(0.8).fill(fill).name(tr!("stop {k}"))
                })
                .collect();
            let resp = Plot::new("residual-bars")
                .height(left.available_height().max(120.0))
                .allow_drag(false)
                .allow_zoom(false)
                .allow_scroll(false)
                .x_axis_label(tr!("stop"))
                .y_axis_label(tr!("RMS (mm)"))
                .show(left, |plot| {
                    plot.bar_chart(BarChart::new(tr!("RMS residual"), bars));
                    plot.pointer_coordinate()
                });
            if resp.response.clicked()
                && let Some(p) = resp.inner
            {
                let k = p.x.round();
                if k >= 0.0 && (k as usize) < n {
                    selected = Some(k as usize);
                }
            }
            self.selected = selected;
            self.stop_detail(&mut cols[1], ctx);
        });
        if let Some((k, inc)) = toggled {
            actions.push(Action::SetIncluded(k, inc));
        }
    }
}

impl StopsPanel {
    fn stop_detail(&self, ui: &mut Ui, ctx: &PanelCtx<'_>) {
        let Some(k) = self.selected else {
            ui.label(tr!(
                "Select a stop to see its scan, sphere points and fitted circle."
            ));
            return;
        };
        let Some(doc) = ctx.doc else {
            return;
        };
        let det = ctx
            .analysis
            .detection
            .as_ref()
            .and_then(|d| d.stops.iter().find(|s| s.stop_index == k));
        let run = ctx.analysis.best();
        // The returns near the ball (within 4 ball radii of its circle), so the plot opens
        // on the ball rather than on the whole room.
        let near = ctx.radius_mm() * 4.0;
        let raw: Vec<_> = stop_returns(&doc.session, k)
            .into_iter()
            .filter(|(_, p)| {
                det.and_then(|d| d.circle)
                    .is_none_or(|c| (*p - c.circle.center_mm).norm() < near)
            })
            .collect();
        let taken: std::collections::HashSet<(usize, usize)> = det
            .map(|d| d.returns.iter().copied().collect())
            .unwrap_or_default();
        let sphere: Vec<[f64; 2]> = det.map_or_else(Vec::new, |d| {
            d.points_mm.iter().map(|p| [p.x, p.y]).collect()
        });
        let residuals: Vec<f64> = match (det, run) {
            (Some(d), Some(r)) => point_residuals(&r.solution, &d.points_mm, d.travel_mm),
            _ => vec![0.0; sphere.len()],
        };
        let circle = det.and_then(|d| d.circle);
        // Returns near the ball that the search did not take: outliers, clutter.
        let rejected: Vec<[f64; 2]> = match circle {
            Some(c) => raw
                .iter()
                .filter(|(key, p)| {
                    let d = (*p - c.circle.center_mm).norm();
                    (d - c.circle.radius_mm).abs() < 0.3 * c.circle.radius_mm.max(20.0)
                        && !taken.contains(key)
                })
                .map(|(_, p)| [p.x, p.y])
                .collect(),
            None => Vec::new(),
        };
        let outlier_limit = 3.0 * ctx.settings.noise_mm;
        let outliers: Vec<[f64; 2]> = sphere
            .iter()
            .zip(&residuals)
            .filter(|(_, r)| r.abs() > outlier_limit)
            .map(|(p, _)| *p)
            .collect();
        ui.label(tr!("stop {k}: {} returns near the ball, {} on the sphere, {} rejected near it, {} beyond 3σ",
            raw.len(),
            sphere.len(),
            rejected.len(),
            outliers.len()
        ));
        if let Some(note) = det.and_then(|d| d.note.as_ref()) {
            ui.colored_label(ui.visuals().warn_fg_color, note);
        }
        let lim = outlier_limit.max(1e-3);
        Plot::new("stop-scan")
            .data_aspect(1.0)
            .legend(Legend::default())
            .label_formatter(polar_label)
            .x_axis_label(tr!("x (mm)"))
            .y_axis_label(tr!("y (mm)"))
            .show(ui, |plot| {
                lidar_frame(plot, 200.0);
                let raw_pts: Vec<[f64; 2]> = raw.iter().map(|(_, p)| [p.x, p.y]).collect();
                plot.points(
                    Points::new(tr!("returns"), raw_pts)
                        .color(Color32::GRAY)
                        .radius(1.2),
                );
                binned_points(
                    plot,
                    tr!("sphere returns (by residual)"),
                    &sphere,
                    &residuals,
                    (-lim, lim),
                    &diverging_bins(7),
                    2.5,
                );
                if let Some(c) = circle {
                    plot.line(circle_line(
                        &c.circle,
                        tr!("fitted circle"),
                        Color32::from_rgb(255, 140, 0),
                    ));
                }
                if !rejected.is_empty() {
                    plot.points(
                        Points::new(tr!("rejected near the ball"), rejected)
                            .shape(MarkerShape::Cross)
                            .color(Color32::from_rgb(220, 40, 40))
                            .radius(3.0),
                    );
                }
                if !outliers.is_empty() {
                    plot.points(
                        Points::new(tr!("beyond 3σ"), outliers)
                            .shape(MarkerShape::Circle)
                            .filled(false)
                            .color(Color32::from_rgb(220, 40, 40))
                            .radius(5.0),
                    );
                }
            });
    }
}
