//! The Live scan panel: the latest revolution in the lidar's x-y plane (equal aspect),
//! coloured by intensity, older revolutions fading; the ball's slice found in it and its
//! circle; drag to set the region of interest the sphere search uses. The plot frames the
//! ball once it is found ([`super::framing`]), everything on "Fit all".

use crate::i18n::tr;
use std::sync::Arc;

use egui::{Color32, Ui};
use egui_plot::{Legend, Line, Plot, PlotBounds, PlotPoints, Points};

use super::framing::{self, Bounds2, Framing};
use super::live_feed::LiveFeed;
use super::panel::{Action, Panel, PanelCtx, PanelId, RigPhase};
use super::plots::{binned_points, circle_line, lidar_frame, polar_label, viridis_bins};
use crate::device::source::Revolution;
use crate::solver::assemble::plane_returns;
use crate::solver::sphere_find::Roi;

/// The live view's state: what it frames and the region being drawn (the feed itself is
/// the workbench's, [`LiveFeed`]).
#[derive(Debug, Default)]
pub struct LiveScan {
    /// Drawing a region: the drag's start, in plot coordinates.
    pub roi_drag_start: Option<[f64; 2]>,
    /// The pointer while drawing a region.
    pub roi_drag_now: Option<[f64; 2]>,
    /// Dragging draws a region instead of panning.
    pub roi_mode: bool,
    /// What the plot frames.
    pub framing: Framing,
    /// The ball frame last set ([`Framing::Ball`]); `None` until one is set.
    pub ball_frame: Option<Bounds2>,
    /// "Fit all" asked for and not yet applied.
    pub fit_all_pending: bool,
    /// The plot's bounds as drawn in the last frame, `[min, max]` mm.
    pub shown_bounds: Option<Bounds2>,
}

impl LiveScan {
    /// The bounds to set on the plot this frame, if any (`Some(None)`: back to fitting
    /// everything), per [`Self::framing`].
    fn bounds_to_set(&mut self, feed: &LiveFeed, radius_mm: f64) -> Option<Option<Bounds2>> {
        match self.framing {
            Framing::Free => None,
            Framing::All => std::mem::take(&mut self.fit_all_pending).then_some(None),
            Framing::Ball => match feed.framed_ball() {
                Some(c) => {
                    let centre = [c.center_mm.x, c.center_mm.y];
                    let keep = self
                        .ball_frame
                        .is_some_and(|b| framing::still_frames(&b, centre, radius_mm));
                    if keep {
                        return None;
                    }
                    let b = framing::ball_bounds(centre, radius_mm);
                    self.ball_frame = Some(b);
                    Some(Some(b))
                }
                // The ball went away: fit everything, until it comes back.
                None => self.ball_frame.take().map(|_| None),
            },
        }
    }

    /// Forgets the frame set for the feed that was (a new connection frames anew).
    pub fn clear(&mut self) {
        self.ball_frame = None;
        self.shown_bounds = None;
    }
}

/// The region spanned by dragging from `a` to `b`: angles between theirs (the shorter
/// way round), ranges between theirs.
#[must_use]
pub fn roi_from_drag(a: [f64; 2], b: [f64; 2]) -> Option<Roi> {
    let ang = |p: [f64; 2]| p[1].atan2(p[0]).to_degrees().rem_euclid(360.0);
    let (ra, rb) = (a[0].hypot(a[1]), b[0].hypot(b[1]));
    let (aa, ab) = (ang(a), ang(b));
    let ccw = (ab - aa).rem_euclid(360.0);
    let (lo, hi) = if ccw <= 180.0 {
        (aa, aa + ccw)
    } else {
        (ab, ab + (360.0 - ccw))
    };
    let roi = Roi {
        angle_min_deg: lo,
        // The region wraps through 0° when it ends past 360°.
        angle_max_deg: if hi >= 360.0 { hi - 360.0 } else { hi },
        range_min_mm: ra.min(rb),
        range_max_mm: ra.max(rb),
    };
    (roi.validate().is_ok() && roi.range_max_mm - roi.range_min_mm > 1.0 && hi - lo > 0.1)
        .then_some(roi)
}

/// The outline of a region, for drawing.
#[must_use]
pub fn roi_outline(roi: &Roi) -> Vec<[f64; 2]> {
    let span = roi.angle_span_deg();
    let arc = |r: f64, rev: bool| -> Vec<[f64; 2]> {
        let mut v: Vec<[f64; 2]> = (0..=48)
            .map(|i| {
                let t = (roi.angle_min_deg + span * f64::from(i) / 48.0).to_radians();
                [r * t.cos(), r * t.sin()]
            })
            .collect();
        if rev {
            v.reverse();
        }
        v
    };
    let mut pts = arc(roi.range_min_mm, false);
    pts.extend(arc(roi.range_max_mm, true));
    if let Some(first) = pts.first().copied() {
        pts.push(first);
    }
    pts
}

impl LiveScan {
    /// The panel's id.
    pub const ID: PanelId = PanelId("live");
}

impl Panel for LiveScan {
    fn id(&self) -> PanelId {
        Self::ID
    }

    fn title(&self) -> &'static str {
        tr!("Live scan")
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        let mut settings = ctx.settings.clone();
        ui.horizontal(|ui| {
            ui.checkbox(&mut settings.live_decay, tr!("Fade older revolutions"))
                .on_hover_text(tr!("Keep the last few revolutions on screen, fading with age."));
            if settings.live_decay {
                super::widgets::count(
                    ui,
                    tr!("kept"),
                    &mut settings.live_history,
                    1..=50,
                    tr!("How many revolutions stay on screen."),
                );
            }
            ui.separator();
            ui.toggle_value(&mut self.roi_mode, tr!("Draw region"))
                .on_hover_text(tr!("Drag in the plot from one corner of the region to the other: the sphere search then looks only there."));
            if ui
                .add_enabled(ctx.live.roi.is_some(), egui::Button::new(tr!("Clear region")))
                .on_hover_text(tr!("Search the whole scan again."))
                .clicked()
            {
                actions.push(Action::SetRoi(None));
            }
            if let Some(roi) = ctx.live.roi {
                ui.label(tr!("region {roi} (deg:deg:mm:mm)"));
            }
            ui.separator();
            let ball_known = ctx.live.framed_ball().is_some();
            if framing::framing_buttons_ui(ui, &mut self.framing, ball_known) {
                self.ball_frame = None;
                self.fit_all_pending = self.framing == Framing::All;
            }
        });
        if settings != *ctx.settings {
            actions.push(Action::SetSettings(Box::new(settings.clone())));
        }
        self.live_summary(ui, ctx);
        let feed = ctx.live;
        let newest = feed.history.back().cloned();
        let roi_mode = self.roi_mode;
        let (mut drag_start, mut drag_now) = (self.roi_drag_start, self.roi_drag_now);
        let circle = feed.circle.clone();
        let roi = feed.roi;
        let history: Vec<Arc<Revolution>> = feed.history.iter().cloned().collect();
        // The radius the live ball is searched with (the settings'), not an open session's.
        let set_bounds = self.bounds_to_set(feed, ctx.settings.sphere_radius_mm);
        let response = Plot::new("live-scan")
            .data_aspect(1.0)
            .legend(Legend::default())
            .allow_drag(!roi_mode)
            .allow_boxed_zoom(!roi_mode)
            .label_formatter(polar_label)
            .x_axis_label(tr!("x (mm)"))
            .y_axis_label(tr!("y (mm)"))
            .show(ui, |plot| {
                match set_bounds {
                    Some(Some(b)) => plot.set_plot_bounds(PlotBounds::from_min_max(b[0], b[1])),
                    Some(None) => plot.set_auto_bounds(true),
                    None => {}
                }
                lidar_frame(plot, 300.0);
                let n = history.len();
                for (age, rev) in history.iter().enumerate().take(n.saturating_sub(1)) {
                    let alpha = (40 + 120 * (age + 1) / n.max(1)) as u8;
                    let pts = scan_points(rev);
                    plot.points(
                        Points::new(tr!("older revolutions"), pts)
                            .color(Color32::from_rgba_unmultiplied(150, 150, 150, alpha))
                            .radius(1.2),
                    );
                }
                if let Some(rev) = &newest {
                    let (pts, values) = scan_points_with_intensity(rev);
                    let hi = values.iter().copied().fold(0.0_f64, f64::max).max(1.0);
                    binned_points(
                        plot,
                        tr!("returns"),
                        &pts,
                        &values,
                        (0.0, hi),
                        &viridis_bins(6),
                        1.8,
                    );
                }
                if let Some(c) = &circle {
                    let pts: Vec<[f64; 2]> = c.points_mm.iter().map(|p| [p.x, p.y]).collect();
                    plot.points(
                        Points::new(tr!("sphere returns"), pts)
                            .color(Color32::from_rgb(255, 140, 0))
                            .radius(3.0),
                    );
                    plot.line(circle_line(
                        &c.circle,
                        tr!("fitted circle"),
                        Color32::from_rgb(255, 80, 0),
                    ));
                }
                if let Some(r) = &roi {
                    plot.line(
                        Line::new(tr!("region of interest"), PlotPoints::from(roi_outline(r)))
                            .color(Color32::from_rgb(80, 160, 255))
                            .width(1.5),
                    );
                }
                if roi_mode {
                    let resp = plot.response().clone();
                    let p = plot.pointer_coordinate().map(|p| [p.x, p.y]);
                    if resp.drag_started() {
                        drag_start = p;
                    }
                    if resp.dragged() {
                        drag_now = p;
                    }
                    if let (Some(a), Some(b)) = (drag_start, drag_now)
                        && let Some(r) = roi_from_drag(a, b)
                    {
                        plot.line(
                            Line::new(tr!("new region"), PlotPoints::from(roi_outline(&r)))
                                .color(Color32::from_rgb(80, 200, 255))
                                .width(1.0),
                        );
                    }
                }
            });
        let shown = response.transform.bounds();
        self.shown_bounds = Some([shown.min(), shown.max()]);
        let resp = response.response;
        if resp.double_clicked() {
            // The plot itself goes back to fitting everything.
            self.framing = Framing::All;
        } else if framing::user_moved(ui, &resp, !roi_mode) {
            self.framing = Framing::Free;
        }
        self.roi_drag_start = drag_start;
        self.roi_drag_now = drag_now;
        if roi_mode && resp.drag_stopped() {
            if let (Some(a), Some(b)) = (drag_start, drag_now) {
                match roi_from_drag(a, b) {
                    Some(r) => {
                        actions.push(Action::SetRoi(Some(r)));
                        self.roi_mode = false;
                    }
                    None => actions.push(Action::Say(
                        super::status::Level::Warning,
                        tr!("region too small: drag across the ball").into(),
                    )),
                }
            }
            self.roi_drag_start = None;
            self.roi_drag_now = None;
        }
    }
}

impl LiveScan {
    fn live_summary(&self, ui: &mut Ui, ctx: &PanelCtx<'_>) {
        ui.horizontal(|ui| match (&ctx.live.health, ctx.live.history.back()) {
            (_, None) if ctx.rig.phase == RigPhase::Disconnected => {
                ui.label(tr!("Not connected: connect a lidar in Connect (the simulated rig works without hardware)."));
            }
            (_, None) => {
                ui.spinner();
                ui.label(tr!("waiting for the first revolution…"));
            }
            (h, Some(rev)) => {
                let valid = rev.scan.valid_count();
                ui.label(tr!("revolution #{} · {valid} valid returns", rev.seq))
                    .on_hover_text(tr!("The newest complete revolution and how many of its returns have a range."));
                // All-zero revolution (covered or starting lidar): kept, and said so.
                if valid == 0 {
                    ui.separator();
                    ui.colored_label(ui.visuals().warn_fg_color, tr!("⚠ no return in this revolution"))
                        .on_hover_text(crate::device::lidar::revolution::empty_revolutions_warning(1, 1).unwrap_or_default());
                }
                if let Some(h) = h {
                    ui.separator();
                    ui.label(format!("{:.1} rev/s", h.revolutions_per_s))
                        .on_hover_text(tr!("Revolutions per second over the last second."));
                }
                ui.separator();
                match &ctx.live.circle {
                    Some(c) => ui.label(tr!("ball slice: {} returns, circle r = {:.1} mm at ({:.0}, {:.0}) mm",
                        c.points_mm.len(),
                        c.circle.radius_mm,
                        c.circle.center_mm.x,
                        c.circle.center_mm.y
                    )),
                    None => ui.label(tr!("no ball slice in this revolution")),
                }
                .on_hover_text(tr!("The best sphere-like arc in this one revolution (radius at most the ball's, convex, smooth)."));
            }
        });
    }
}

fn scan_points(rev: &Revolution) -> Vec<[f64; 2]> {
    scan_points_with_intensity(rev).0
}

fn scan_points_with_intensity(rev: &Revolution) -> (Vec<[f64; 2]>, Vec<f64>) {
    plane_returns(&rev.scan)
        .map(|(_, p, intensity)| ([p.x, p.y], intensity))
        .unzip()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_drag_spans_the_shorter_arc_and_both_ranges() {
        let roi = roi_from_drag([100.0, 10.0], [10.0, 500.0]).expect("roi");
        assert!(roi.contains(45.0, 300.0));
        assert!(!roi.contains(200.0, 300.0));
        assert!(!roi.contains(45.0, 600.0));
        // Across 0°: from 350° to 10°.
        let a = [
            100.0 * 350f64.to_radians().cos(),
            100.0 * 350f64.to_radians().sin(),
        ];
        let b = [
            400.0 * 10f64.to_radians().cos(),
            400.0 * 10f64.to_radians().sin(),
        ];
        let roi = roi_from_drag(a, b).expect("roi");
        assert!(
            roi.contains(0.0, 200.0) && roi.contains(355.0, 200.0) && !roi.contains(180.0, 200.0)
        );
        assert!(roi_from_drag([100.0, 0.0], [100.0, 0.0]).is_none());
        assert!(roi_outline(&roi).len() > 50);
    }
}
