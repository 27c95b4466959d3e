//! Pieces shared by the plots of the lidar plane (Live scan, Stops): the lidar origin and
//! its 0° axis, circles, a hover label in range and angle, colour bins.

use crate::i18n::tr;
use egui::Color32;
use egui_plot::{HoverPosition, Line, MarkerShape, PlotPoints, PlotUi, Points, Text};

use crate::solver::circle::Circle;

/// Draws the lidar's origin and its 0° axis (length `len_mm`).
pub fn lidar_frame(plot: &mut PlotUi<'_>, len_mm: f64) {
    plot.line(
        Line::new(tr!("0° axis"), vec![[0.0, 0.0], [len_mm, 0.0]])
            .color(Color32::from_rgb(200, 80, 80))
            .width(1.5),
    );
    plot.points(
        Points::new(tr!("lidar"), vec![[0.0, 0.0]])
            .shape(MarkerShape::Diamond)
            .radius(5.0)
            .color(Color32::from_rgb(200, 80, 80)),
    );
    plot.text(Text::new(
        "",
        [len_mm, 0.0].into(),
        egui::RichText::new("0°").color(Color32::from_rgb(200, 80, 80)),
    ));
}

/// A circle as a closed line.
#[must_use]
pub fn circle_line(c: &Circle, name: &str, color: Color32) -> Line<'static> {
    let (cx, cy, r) = (c.center_mm.x, c.center_mm.y, c.radius_mm);
    let pts: Vec<[f64; 2]> = (0..=120)
        .map(|i| {
            let t = f64::from(i) / 120.0 * std::f64::consts::TAU;
            [cx + r * t.cos(), cy + r * t.sin()]
        })
        .collect();
    Line::new(name.to_owned(), PlotPoints::from(pts))
        .color(color)
        .width(2.0)
}

/// The hover label of a lidar-plane plot: x, y and the range and angle they mean.
#[must_use]
pub fn polar_label(h: &HoverPosition<'_>) -> Option<String> {
    let (name, p) = match h {
        HoverPosition::NearDataPoint {
            plot_name,
            position,
            ..
        } => (*plot_name, *position),
        HoverPosition::Elsewhere { position } => ("", *position),
    };
    let range = p.x.hypot(p.y);
    let angle = p.y.atan2(p.x).to_degrees().rem_euclid(360.0);
    let head = if name.is_empty() {
        String::new()
    } else {
        tr!("{name}\n")
    };
    Some(tr!(
        "{head}x {:.1} mm, y {:.1} mm\nrange {range:.1} mm, angle {angle:.2}°",
        p.x,
        p.y
    ))
}

/// Splits points into `colors.len()` bins by `value` in `[lo, hi]` (clamped) and adds one
/// point series per non-empty bin (egui_plot colours a series, not a point).
pub fn binned_points(
    plot: &mut PlotUi<'_>,
    name: &str,
    points: &[[f64; 2]],
    values: &[f64],
    (lo, hi): (f64, f64),
    colors: &[Color32],
    radius: f32,
) {
    if colors.is_empty() {
        return;
    }
    let n = colors.len();
    let mut bins: Vec<Vec<[f64; 2]>> = vec![Vec::new(); n];
    let span = (hi - lo).max(1e-12);
    for (p, v) in points.iter().zip(values) {
        let t = ((v - lo) / span).clamp(0.0, 1.0);
        let b = ((t * n as f64) as usize).min(n - 1);
        bins[b].push(*p);
    }
    for (b, pts) in bins.into_iter().enumerate() {
        if !pts.is_empty() {
            plot.points(
                Points::new(name.to_owned(), pts)
                    .color(colors[b])
                    .radius(radius),
            );
        }
    }
}

/// `n` colours from the viridis map (dark blue to yellow).
#[must_use]
pub fn viridis_bins(n: usize) -> Vec<Color32> {
    (0..n)
        .map(|i| super::colormap::viridis((i as f32 + 0.5) / n.max(1) as f32))
        .collect()
}

/// `n` colours of the diverging map (blue, white, red) for signed values.
#[must_use]
pub fn diverging_bins(n: usize) -> Vec<Color32> {
    (0..n)
        .map(|i| super::colormap::diverging(2.0 * (i as f32 + 0.5) / n.max(1) as f32 - 1.0))
        .collect()
}
