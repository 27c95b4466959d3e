//! Colour maps for point clouds: [`viridis`] for magnitudes (0..1) and [`diverging`]
//! (blue–white–red) for signed values such as sphere residuals (-1..1).
//!
//! Both are piecewise linear in sRGB between a few stops of the published maps
//! (matplotlib's `viridis` at ninths, ColorBrewer's `RdBu` with five classes, reversed so
//! that negative is blue). That is within a couple of 8-bit steps of the real maps, which
//! is all a residual plot needs. A NaN input gives [`NAN_COLOR`], so a missing value never
//! masquerades as a small one.
//!
//! ```
//! use railcal::ui::colormap::{diverging, viridis};
//! use egui::Color32;
//! assert_eq!(viridis(0.0), Color32::from_rgb(68, 1, 84));
//! assert_eq!(diverging(0.0), Color32::from_rgb(247, 247, 247));
//! // A residual of -0.8 mm on a scale of ±2 mm:
//! let c = diverging(-0.8 / 2.0);
//! assert!(c.b() > c.r());
//! ```

use egui::Color32;

/// The colour of a NaN input: a neutral mid grey.
pub const NAN_COLOR: Color32 = Color32::from_rgb(128, 128, 128);

/// Viridis at t = 0, 1/8, ..., 1 (matplotlib).
const VIRIDIS_STOPS: [[u8; 3]; 9] = [
    [68, 1, 84],
    [71, 45, 123],
    [59, 82, 139],
    [44, 114, 142],
    [33, 145, 140],
    [40, 174, 128],
    [94, 201, 98],
    [173, 220, 48],
    [253, 231, 37],
];

/// RdBu (5 classes, reversed) at t = -1, -0.5, 0, 0.5, 1.
const DIVERGING_STOPS: [[u8; 3]; 5] = [
    [33, 102, 172],
    [146, 197, 222],
    [247, 247, 247],
    [244, 165, 130],
    [178, 24, 43],
];

/// Viridis (dark purple → blue → green → yellow) for `t` in 0..1; `t` is clamped, NaN gives
/// [`NAN_COLOR`].
pub fn viridis(t: f32) -> Color32 {
    if t.is_nan() {
        return NAN_COLOR;
    }
    piecewise(&VIRIDIS_STOPS, t.clamp(0.0, 1.0))
}

/// Blue (−1) – white (0) – red (+1) for signed values; `t` is clamped to −1..1, NaN gives
/// [`NAN_COLOR`]. Divide a residual by the half-range of the scale before calling.
pub fn diverging(t: f32) -> Color32 {
    if t.is_nan() {
        return NAN_COLOR;
    }
    piecewise(&DIVERGING_STOPS, 0.5 * (t.clamp(-1.0, 1.0) + 1.0))
}

/// Linear interpolation between equally spaced `stops` at `s` in 0..=1.
fn piecewise(stops: &[[u8; 3]], s: f32) -> Color32 {
    let last = stops.len().saturating_sub(1);
    let x = s * last as f32;
    // `x` is finite and in 0..=last, so the cast cannot wrap.
    let i = (x.floor() as usize).min(last.saturating_sub(1));
    let f = x - i as f32;
    let (Some(a), Some(b)) = (stops.get(i), stops.get(i + 1)) else {
        return stops
            .first()
            .map_or(NAN_COLOR, |&[r, g, b]| Color32::from_rgb(r, g, b));
    };
    let mix = |k: usize| {
        let v = f32::from(a[k]) + f * (f32::from(b[k]) - f32::from(a[k]));
        v.round().clamp(0.0, 255.0) as u8
    };
    Color32::from_rgb(mix(0), mix(1), mix(2))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn viridis_ends_and_middle() {
        assert_eq!(viridis(0.0), Color32::from_rgb(68, 1, 84));
        assert_eq!(viridis(1.0), Color32::from_rgb(253, 231, 37));
        assert_eq!(viridis(0.5), Color32::from_rgb(33, 145, 140));
    }

    #[test]
    fn viridis_clamps_and_handles_nan() {
        assert_eq!(viridis(-3.0), viridis(0.0));
        assert_eq!(viridis(7.0), viridis(1.0));
        assert_eq!(viridis(f32::INFINITY), viridis(1.0));
        assert_eq!(viridis(f32::NAN), NAN_COLOR);
    }

    #[test]
    fn viridis_interpolates_between_stops() {
        // Halfway between the last two stops.
        let c = viridis(1.0 - 1.0 / 16.0);
        assert_eq!(c, Color32::from_rgb(213, 226, 43));
    }

    #[test]
    fn viridis_gets_brighter() {
        let luma =
            |c: Color32| 0.3 * f32::from(c.r()) + 0.6 * f32::from(c.g()) + 0.1 * f32::from(c.b());
        let samples: Vec<f32> = (0..=20).map(|k| luma(viridis(k as f32 / 20.0))).collect();
        assert!(!samples.is_empty());
        for w in samples.windows(2) {
            assert!(w[1] > w[0], "{} > {}?", w[1], w[0]);
        }
    }

    #[test]
    fn diverging_ends_and_middle() {
        assert_eq!(diverging(-1.0), Color32::from_rgb(33, 102, 172));
        assert_eq!(diverging(0.0), Color32::from_rgb(247, 247, 247));
        assert_eq!(diverging(1.0), Color32::from_rgb(178, 24, 43));
    }

    #[test]
    fn diverging_is_blue_below_and_red_above() {
        for t in [-0.9f32, -0.5, -0.1] {
            let c = diverging(t);
            assert!(c.b() > c.r(), "{t}: {c:?}");
        }
        for t in [0.1f32, 0.5, 0.9] {
            let c = diverging(t);
            assert!(c.r() > c.b(), "{t}: {c:?}");
        }
    }

    #[test]
    fn diverging_clamps_and_handles_nan() {
        assert_eq!(diverging(-5.0), diverging(-1.0));
        assert_eq!(diverging(5.0), diverging(1.0));
        assert_eq!(diverging(f32::NEG_INFINITY), diverging(-1.0));
        assert_eq!(diverging(f32::NAN), NAN_COLOR);
    }
}
