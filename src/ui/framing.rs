//! What the Live scan and the 3D view frame: the ball by default (the room is metres wide,
//! the ball a few pixels of it), everything on "Fit all", and nothing of their own once the
//! user has panned or zoomed, so that the view never snaps back under the pointer.

use crate::i18n::tr;
use egui::{Response, Ui};

/// The frame around the ball reaches this many ball radii from its centre each way: the
/// ball fills half of it, and what stands right around it (its holder, clutter the sphere
/// finder has to reject) stays in sight.
pub const BALL_FRAME_RADII: f64 = 2.0;

/// What a view frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Framing {
    /// The ball, following it (everything while no ball is known).
    #[default]
    Ball,
    /// Everything drawn.
    All,
    /// Wherever the user panned or zoomed to: the view leaves the camera alone.
    Free,
}

/// An axis-aligned box in a plot, `[min, max]`, mm.
pub type Bounds2 = [[f64; 2]; 2];

/// The frame around a ball whose slice is centred at `center_mm`: [`BALL_FRAME_RADII`]
/// ball radii each way (the ball's radius, not the slice's, so that the frame keeps its
/// size as the rail moves the plane through the ball).
#[must_use]
pub fn ball_bounds(center_mm: [f64; 2], radius_mm: f64) -> Bounds2 {
    let h = BALL_FRAME_RADII * radius_mm.abs();
    [
        [center_mm[0] - h, center_mm[1] - h],
        [center_mm[0] + h, center_mm[1] + h],
    ]
}

/// Whether `b` contains the point `p`.
#[must_use]
pub fn contains(b: &Bounds2, p: [f64; 2]) -> bool {
    (0..2).all(|k| p[k] >= b[0][k] && p[k] <= b[1][k])
}

/// Whether a ball frame `framed` still suits a ball now centred at `center_mm`: the centre
/// stays within the middle half of the frame (one ball radius of where it was framed), so
/// that the frame follows a ball that moved without jittering with every circle fit.
#[must_use]
pub fn still_frames(framed: &Bounds2, center_mm: [f64; 2], radius_mm: f64) -> bool {
    let mid = [
        0.5 * (framed[0][0] + framed[1][0]),
        0.5 * (framed[0][1] + framed[1][1]),
    ];
    let expected = ball_bounds(mid, radius_mm);
    let same_size = (0..2).all(|k| {
        ((framed[1][k] - framed[0][k]) - (expected[1][k] - expected[0][k])).abs()
            <= 1e-9 * radius_mm.abs().max(1.0)
    });
    same_size && (0..2).all(|k| (center_mm[k] - mid[k]).abs() <= radius_mm.abs())
}

/// Whether the user moved the view this frame: a drag (when `drag_moves` — not while the
/// drag draws something), a scroll or a pinch over it.
#[must_use]
pub fn user_moved(ui: &Ui, response: &Response, drag_moves: bool) -> bool {
    let dragged = drag_moves && response.dragged();
    let wheel = response.hovered()
        && ui.input(|i| i.smooth_scroll_delta != egui::Vec2::ZERO || i.zoom_delta() != 1.0);
    dragged || wheel
}

/// The "Frame ball" and "Fit all" buttons: sets `framing` and returns whether one was
/// clicked (the view then frames again).
pub fn framing_buttons_ui(ui: &mut Ui, framing: &mut Framing, ball_known: bool) -> bool {
    let mut clicked = false;
    if ui
        .add_enabled(ball_known, egui::Button::new(tr!("Frame ball")))
        .on_hover_text(tr!("Frame the ball and follow it."))
        .on_disabled_hover_text(tr!("No ball found yet."))
        .clicked()
    {
        *framing = Framing::Ball;
        clicked = true;
    }
    if ui
        .button(tr!("Fit all"))
        .on_hover_text(tr!("Frame everything drawn."))
        .clicked()
    {
        *framing = Framing::All;
        clicked = true;
    }
    clicked
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ball_frame_follows_a_ball_that_moved_and_ignores_jitter() {
        let b = ball_bounds([1000.0, 200.0], 114.0);
        assert_eq!(b, [[772.0, -28.0], [1228.0, 428.0]]);
        assert!(contains(&b, [1000.0 + 114.0, 200.0]));
        assert!(!contains(&b, [0.0, 0.0]));
        assert!(still_frames(&b, [1003.0, 198.0], 114.0));
        assert!(!still_frames(&b, [1000.0 + 120.0, 200.0], 114.0));
        // A different radius asks for a different frame.
        assert!(!still_frames(&b, [1000.0, 200.0], 60.0));
    }
}
