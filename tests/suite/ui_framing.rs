//! What the Live scan and the 3D view frame: the ball by default, everything on "Fit all",
//! the ball again on "Frame ball", and the user's own zoom left alone (checked through the
//! state the panels expose, not pixels).
#![allow(clippy::unwrap_used)]

use std::path::Path;

use egui::Event;
use egui::accesskit::Role;
use egui_kittest::kittest::Queryable;

use railcal::solver::assemble::plane_returns;
use railcal::ui::Workbench;
use railcal::ui::framing::{Bounds2, Framing};
use railcal::ui::live::LiveScan;
use railcal::ui::rig_state::RigState;
use railcal::ui::scene::SceneView;
use railcal::ui::settings::Settings;

use crate::common::ui::{click_tab, harness, step_until};

fn live(a: &Workbench) -> &LiveScan {
    a.panel::<LiveScan>().unwrap()
}

fn scene(a: &Workbench) -> &SceneView {
    a.panel::<SceneView>().unwrap()
}

/// The box of the newest revolution's returns, mm.
fn newest_scan_box(a: &Workbench) -> Bounds2 {
    let rev = a.live.history.back().unwrap();
    plane_returns(&rev.scan).fold(
        [[f64::INFINITY; 2], [f64::NEG_INFINITY; 2]],
        |[lo, hi], (_, p, _)| {
            [
                [lo[0].min(p.x), lo[1].min(p.y)],
                [hi[0].max(p.x), hi[1].max(p.y)],
            ]
        },
    )
}

fn contains_box(outer: &Bounds2, inner: &Bounds2) -> bool {
    (0..2).all(|k| outer[0][k] <= inner[0][k] && outer[1][k] >= inner[1][k])
}

fn size(b: &Bounds2) -> f64 {
    (b[1][0] - b[0][0]).max(b[1][1] - b[0][1])
}

/// The shown bounds hold the ball's slice and are much smaller than the room.
fn frames_the_ball(a: &Workbench) -> bool {
    let (Some(shown), Some(c)) = (live(a).shown_bounds, a.live.framed_ball()) else {
        return false;
    };
    let (x, y, r) = (c.center_mm.x, c.center_mm.y, c.radius_mm);
    let slice = [[x - r, y - r], [x + r, y + r]];
    live(a).framing == Framing::Ball
        && contains_box(&shown, &slice)
        && size(&shown) < 0.5 * size(&newest_scan_box(a))
}

#[test]
fn the_live_scan_frames_the_ball_and_fit_all_shows_the_whole_scan() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(Settings {
        sim_speed: 20.0,
        capture_dir: dir.path().to_path_buf(),
        ..Settings::default()
    });
    h.get_by_label("Connect devices").click();
    step_until(&mut h, "the rig to connect", |a| {
        matches!(a.rig, RigState::Connected(..))
    });
    click_tab(&mut h, LiveScan::ID);
    // Before the ball is seen the plot fits everything, as it always did.
    step_until(&mut h, "the ball framed", frames_the_ball);
    let ball = live(h.state()).shown_bounds.unwrap();

    h.get_by_label("Fit all").click();
    h.run_steps(3);
    let a = h.state();
    assert_eq!(live(a).framing, Framing::All);
    let shown = live(a).shown_bounds.unwrap();
    let scan = newest_scan_box(a);
    assert!(contains_box(&shown, &scan), "{shown:?} holds {scan:?}?");
    assert!(
        size(&shown) > 2.0 * size(&ball),
        "{shown:?} against {ball:?}"
    );

    h.get_by_label("Frame ball").click();
    step_until(&mut h, "the ball framed again", frames_the_ball);
}

#[test]
fn the_3d_view_frames_the_fitted_sphere_and_keeps_the_users_zoom() {
    let mut h = harness(Settings::default());
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/paper_like.session.json");
    h.state_mut().open_path(&path);
    step_until(&mut h, "the solve", |a| {
        !a.is_busy() && a.analysis.joint.is_some()
    });
    click_tab(&mut h, SceneView::ID);
    h.run_steps(3);
    let sphere = h.state().analysis.joint.as_ref().unwrap().solution.clone();
    let a = h.state();
    assert_eq!(scene(a).framing, Framing::Ball);
    let c = sphere.sphere_center_mm;
    let t = scene(a).view.target_mm;
    let off = ((f64::from(t[0]) - c.x).powi(2)
        + (f64::from(t[1]) - c.y).powi(2)
        + (f64::from(t[2]) - c.z).powi(2))
    .sqrt();
    assert!(
        off < 1e-2,
        "the camera looks at the sphere centre: {off} mm off"
    );
    let ball_distance = scene(a).view.distance_mm;
    // The ball, plus its margin, fills the view: a few ball radii away.
    assert!(
        f64::from(ball_distance) < 10.0 * sphere.sphere_radius_mm,
        "{ball_distance} mm"
    );

    h.get_by_label("Fit all").click();
    h.run_steps(2);
    let all_distance = scene(h.state()).view.distance_mm;
    assert_eq!(scene(h.state()).framing, Framing::All);
    assert!(
        all_distance > 2.0 * ball_distance,
        "{all_distance} against {ball_distance}"
    );

    h.get_by_label("Frame ball").click();
    h.run_steps(2);
    assert!((scene(h.state()).view.distance_mm - ball_distance).abs() < 1e-3);

    // The user zooms: the view is theirs, and a rebuilt scene does not snap back.
    h.get_by_role_and_label(Role::Canvas, "3D view").hover();
    h.run_steps(1);
    h.event(Event::Zoom(2.0));
    h.run_steps(2);
    let zoomed = scene(h.state()).view.distance_mm;
    assert_eq!(scene(h.state()).framing, Framing::Free);
    assert!(
        (zoomed - ball_distance / 2.0).abs() < 1e-2 * ball_distance,
        "{zoomed}"
    );
    h.get_by_label("naive v = (0, 0, 1)").click();
    h.run_steps(2);
    assert!(scene(h.state()).naive);
    assert_eq!(scene(h.state()).view.distance_mm, zoomed);
}
