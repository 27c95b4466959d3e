use super::*;
use crate::ui::colormap::viridis;
use egui::{Event, Modifiers};
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use rand::{Rng, SeedableRng};

/// Projected positions agree to this many points.
const PX_TOL: f32 = 1e-3;
const BIG_CLOUD_POINTS: usize = 100_000;

fn rect() -> Rect {
    Rect::from_min_size(pos2(10.0, 20.0), vec2(800.0, 600.0))
}

/// A view of the origin along +y (eye on −y, so x is right and z is up on screen).
fn front_view(distance_mm: f32) -> View3d {
    View3d {
        target_mm: [0.0; 3],
        yaw_rad: -std::f32::consts::FRAC_PI_2,
        pitch_rad: 0.0,
        distance_mm,
        ..View3d::new()
    }
}

fn focal_px(view: &View3d, rect: Rect) -> f32 {
    0.5 * rect.width().min(rect.height()) / (0.5 * view.fov_rad).tan()
}

fn assert_near(a: Pos2, b: Pos2, what: &str) {
    let d = (a - b).length();
    assert!(d < PX_TOL, "{what}: {a:?} vs {b:?}, {d} < {PX_TOL}?");
}

fn empty_scene() -> Scene3d<'static> {
    Scene3d::default()
}

#[test]
fn target_projects_to_rect_centre() {
    for projection in [Projection::Perspective, Projection::Orthographic] {
        for (yaw, pitch) in [(0.0, 0.0), (0.7, -0.3), (-2.5, 1.2), (3.0, 0.5)] {
            let view = View3d {
                target_mm: [120.0, -40.0, 333.0],
                yaw_rad: yaw,
                pitch_rad: pitch,
                distance_mm: 750.0,
                projection,
                ..View3d::new()
            };
            let at = view
                .project(rect(), view.target_mm)
                .expect("target is in front");
            assert_near(
                at,
                rect().center(),
                &format!("{projection:?} yaw {yaw} pitch {pitch}"),
            );
        }
    }
}

#[test]
fn orbiting_by_90_degrees_moves_an_x_axis_point() {
    let d = 1000.0;
    let mut view = front_view(d);
    let r = rect();
    let f = focal_px(&view, r);
    let p = [100.0, 0.0, 0.0];
    // Eye on −y: +x is to the right.
    let at = view.project(r, p).expect("in front");
    assert_near(at, r.center() + vec2(100.0 * f / d, 0.0), "yaw -90°");
    // Orbit by +90°: the eye is on +x, looking down the x axis at the point.
    view.yaw_rad += std::f32::consts::FRAC_PI_2;
    let at = view.project(r, p).expect("in front");
    assert_near(at, r.center(), "yaw 0°");
    // Another +90°: the eye is on +y, and +x is to the left.
    view.yaw_rad += std::f32::consts::FRAC_PI_2;
    let at = view.project(r, p).expect("in front");
    assert_near(at, r.center() - vec2(100.0 * f / d, 0.0), "yaw 90°");
}

#[test]
fn z_is_up_and_pitch_tilts_it_away() {
    let d = 1000.0;
    let mut view = front_view(d);
    let r = rect();
    let f = focal_px(&view, r);
    let at = view.project(r, [0.0, 0.0, 100.0]).expect("in front");
    assert_near(at, r.center() - vec2(0.0, 100.0 * f / d), "pitch 0");
    // Looking straight down (nearly), a point on +z comes toward the eye: still above the
    // centre but much less.
    view.pitch_rad = PITCH_LIMIT_RAD;
    let at = view.project(r, [0.0, 0.0, 100.0]).expect("in front");
    let up_px = r.center().y - at.y;
    assert!(up_px.abs() < 0.05 * 100.0 * f / d, "{up_px}");
}

#[test]
fn zoom_scales_distances() {
    let r = rect();
    for projection in [Projection::Perspective, Projection::Orthographic] {
        let p = [100.0, 0.0, 40.0];
        let offset_at = |d: f32| {
            let view = View3d {
                projection,
                ..front_view(d)
            };
            view.project(r, p).expect("in front") - r.center()
        };
        let far = offset_at(1000.0);
        let near = offset_at(500.0);
        assert!(far.length() > 1.0, "{far:?}");
        let ratio = near.length() / far.length();
        assert!((ratio - 2.0).abs() < 1e-4, "{projection:?}: {ratio} = 2?");
        assert!((near.normalized() - far.normalized()).length() < 1e-5);
    }
}

#[test]
fn behind_the_camera_and_nan_do_not_project() {
    let view = front_view(1000.0);
    // The eye is at (0, -1000, 0); this is behind it.
    assert_eq!(view.project(rect(), [0.0, -1500.0, 0.0]), None);
    assert_eq!(view.project(rect(), [f32::NAN, 0.0, 0.0]), None);
    let ortho = View3d {
        projection: Projection::Orthographic,
        ..front_view(1000.0)
    };
    // Orthographic keeps everything finite.
    assert!(ortho.project(rect(), [0.0, -1500.0, 0.0]).is_some());
    assert_eq!(ortho.project(rect(), [0.0, f32::INFINITY, 0.0]), None);
}

fn box_corners(lo: [f32; 3], hi: [f32; 3]) -> Vec<[f32; 3]> {
    (0..8)
        .map(|k| {
            [
                if k & 1 == 0 { lo[0] } else { hi[0] },
                if k & 2 == 0 { lo[1] } else { hi[1] },
                if k & 4 == 0 { lo[2] } else { hi[2] },
            ]
        })
        .collect()
}

#[test]
fn reset_frames_the_bounding_box() {
    let lo = [-300.0, 20.0, -1000.0];
    let hi = [500.0, 90.0, 40.0];
    let corners = box_corners(lo, hi);
    // The corners plus points inside: the box is what is framed.
    let mut points = corners.clone();
    points.push([0.0, 50.0, 0.0]);
    let layers = vec![CloudLayer::uniform("box", points, Color32::WHITE)];
    let scene = Scene3d {
        layers: &layers,
        ..Scene3d::default()
    };
    let rects = [
        rect(),
        Rect::from_min_size(Pos2::ZERO, vec2(300.0, 900.0)),
        Rect::from_min_size(pos2(-50.0, 5.0), vec2(1200.0, 200.0)),
    ];
    let mut checked = 0;
    for projection in [Projection::Perspective, Projection::Orthographic] {
        for orbit in [None, Some((1.0, -0.8)), Some((-2.9, 1.4))] {
            for r in rects {
                let mut view = View3d {
                    projection,
                    target_mm: [9e3, 9e3, 9e3],
                    distance_mm: 5.0,
                    ..View3d::new()
                };
                view.reset(&scene);
                assert_eq!(view.target_mm, [100.0, 55.0, -480.0]);
                if let Some((yaw, pitch)) = orbit {
                    // The bounding sphere fits from any direction.
                    view.yaw_rad = yaw;
                    view.pitch_rad = pitch;
                }
                for &c in &corners {
                    let at = view.project(r, c).expect("corner in front of the camera");
                    assert!(
                        r.contains(at),
                        "{projection:?} {orbit:?} {r:?}: {c:?} -> {at:?}"
                    );
                    checked += 1;
                }
            }
        }
    }
    assert_eq!(checked, 2 * 3 * 3 * 8);
}

#[test]
fn reset_of_an_empty_scene_is_the_default_view() {
    let mut view = View3d {
        target_mm: [1.0, 2.0, 3.0],
        yaw_rad: 2.0,
        distance_mm: 7.0,
        ..View3d::new()
    };
    view.reset(&empty_scene());
    assert_eq!(view.target_mm, [0.0; 3]);
    assert_eq!(view.yaw_rad, DEFAULT_YAW_RAD);
    assert_eq!(view.distance_mm, DEFAULT_DISTANCE_MM);
    assert!(!view.framed);
}

#[test]
fn bounding_box_skips_hidden_layers_and_non_finite_points() {
    let mut hidden = CloudLayer::uniform("hidden", vec![[1e6, 1e6, 1e6]], Color32::RED);
    hidden.visible = false;
    let layers = vec![
        CloudLayer::uniform(
            "a",
            vec![[0.0, 0.0, 0.0], [f32::NAN, 5.0, 5.0], [1.0, 2.0, 3.0]],
            Color32::RED,
        ),
        hidden,
    ];
    let spheres = [SphereOverlay {
        center_mm: [0.0, 0.0, 10.0],
        radius_mm: 2.0,
        color: Color32::BLUE,
    }];
    let polygons = [PolygonOverlay {
        corners_mm: vec![[-4.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        color: Color32::GREEN,
    }];
    let scene = Scene3d {
        layers: &layers,
        spheres: &spheres,
        polygons: &polygons,
    };
    assert_eq!(
        scene.bounding_box_mm(),
        Some([[-4.0, -2.0, 0.0], [2.0, 2.0, 12.0]])
    );
    assert_eq!(empty_scene().bounding_box_mm(), None);
}

#[test]
fn layer_colours_repeat_the_last_and_default_when_empty() {
    let layer = CloudLayer::new("l", vec![[0.0; 3]; 3], vec![Color32::RED, Color32::BLUE]);
    assert_eq!(layer.color_at(0), Color32::RED);
    assert_eq!(layer.color_at(1), Color32::BLUE);
    assert_eq!(layer.color_at(2), Color32::BLUE);
    let bare = CloudLayer::new("l", vec![[0.0; 3]], vec![]);
    assert_eq!(bare.color_at(0), DEFAULT_POINT_COLOR);
}

fn random_cloud(n: usize, seed: u64) -> CloudLayer {
    let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(seed);
    let points: Vec<[f32; 3]> = (0..n)
        .map(|_| {
            [
                rng.random_range(-500.0..500.0),
                rng.random_range(0.0..2000.0),
                rng.random_range(-200.0..200.0),
            ]
        })
        .collect();
    let colors = points
        .iter()
        .map(|p| viridis((p[2] + 200.0) / 400.0))
        .collect();
    CloudLayer::new("scene", points, colors)
}

#[test]
fn points_are_culled_sorted_far_to_near_and_meshed() {
    let layers = vec![random_cloud(5000, 3)];
    let scene = Scene3d {
        layers: &layers,
        ..Scene3d::default()
    };
    let mut view = View3d::new();
    view.reset(&scene);
    view.distance_mm *= 0.5; // zoomed in: some points fall outside the rect
    let r = rect();
    let camera = Camera::new(&view, r);
    view.project_points(&scene, &camera, r);
    let drawn = view.projected.len();
    assert!(drawn > 100 && drawn < 5000, "{drawn}");
    for p in &view.projected {
        assert!(r.expand(2.0).contains(p.pos), "{:?}", p.pos);
    }
    view.sort_points();
    assert_eq!(view.order.len(), drawn);
    let depths: Vec<f32> = view
        .order
        .iter()
        .map(|&k| view.projected[k as usize].depth_mm)
        .collect();
    let (near, far) = depths
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &d| {
            (a.min(d), b.max(d))
        });
    let slab_mm = (far - near) / (DEPTH_BUCKETS - 1) as f32;
    for w in depths.windows(2) {
        assert!(
            w[1] <= w[0] + slab_mm,
            "far to near: {} then {}",
            w[0],
            w[1]
        );
    }
    let mut sorted = view.order.clone();
    sorted.sort_unstable();
    assert!(
        sorted.iter().enumerate().all(|(k, &i)| k == i as usize),
        "a permutation"
    );
    let mesh = view.build_mesh();
    assert_eq!(mesh.vertices.len(), 4 * drawn);
    assert_eq!(mesh.indices.len(), 6 * drawn);
    assert!(mesh.is_valid());
    drop(mesh);
    // The next frame reuses the buffers.
    let capacity = view.mesh.vertices.capacity();
    let mesh = view.build_mesh();
    assert_eq!(mesh.vertices.capacity(), capacity);
}

#[test]
fn helpers() {
    assert_eq!(nice_length(0.0), 1.0);
    assert_eq!(nice_length(1.2), 1.0);
    assert_eq!(nice_length(180.0), 200.0);
    assert_eq!(nice_length(4.0), 5.0);
    assert_eq!(nice_length(80.0), 100.0);
    let pi = std::f32::consts::PI;
    assert!((wrap_angle(3.0 * pi / 2.0) + pi / 2.0).abs() < 1e-5);
    assert!((wrap_angle(-3.0 * pi / 2.0) - pi / 2.0).abs() < 1e-5);
    assert_eq!(wrap_angle(1.0), 1.0);
}

/// The app side of the kittest tests: a view, its scene, and what `show` returned.
struct Fixture {
    view: View3d,
    layers: Vec<CloudLayer>,
    spheres: Vec<SphereOverlay>,
    polygons: Vec<PolygonOverlay>,
    rect: Rect,
    picked: Option<Vec<(usize, usize)>>,
    hovered: Option<(usize, usize)>,
}

impl Fixture {
    fn new(layers: Vec<CloudLayer>) -> Self {
        Self {
            view: View3d::new(),
            layers,
            spheres: Vec::new(),
            polygons: Vec::new(),
            rect: Rect::NOTHING,
            picked: None,
            hovered: None,
        }
    }

    fn ui(&mut self, ui: &mut Ui) {
        let scene = Scene3d {
            layers: &self.layers,
            spheres: &self.spheres,
            polygons: &self.polygons,
        };
        let out = self.view.show(ui, &scene);
        self.rect = out.response.rect;
        if out.picked.is_some() {
            self.picked = out.picked;
        }
        self.hovered = out.hovered;
    }
}

fn harness(fixture: Fixture) -> Harness<'static, Fixture> {
    let mut harness = Harness::builder()
        .with_size(vec2(900.0, 700.0))
        .with_step_dt(1.0 / 60.0)
        .build_ui_state(|ui, fixture: &mut Fixture| fixture.ui(ui), fixture);
    harness.run();
    harness
}

/// Presses the button at `from`, moves to `to` in `steps` moves and releases there.
fn drag(
    harness: &mut Harness<'_, Fixture>,
    button: PointerButton,
    modifiers: Modifiers,
    from: Pos2,
    to: Pos2,
    steps: usize,
) {
    harness.event(Event::ModifiersChanged(modifiers));
    harness.event(Event::PointerMoved(from));
    harness.event(Event::PointerButton {
        pos: from,
        button,
        pressed: true,
        modifiers,
    });
    for k in 1..=steps {
        harness.event(Event::PointerMoved(
            from + (to - from) * (k as f32 / steps as f32),
        ));
    }
    harness.event(Event::PointerButton {
        pos: to,
        button,
        pressed: false,
        modifiers,
    });
    harness.event(Event::ModifiersChanged(Modifiers::NONE));
    harness.run();
}

#[test]
fn drag_orbits_the_camera_with_100k_points() {
    let mut h = harness(Fixture::new(vec![random_cloud(BIG_CLOUD_POINTS, 1)]));
    let before = h.state().view.clone();
    assert!(before.framed, "the first frame frames the scene");
    assert!(
        h.state().view.projected.len() > BIG_CLOUD_POINTS / 2,
        "{}",
        h.state().view.projected.len()
    );
    let c = h.state().rect.center();
    h.drag_at(c);
    for k in 1..=6 {
        h.hover_at(c + vec2(20.0 * k as f32, 5.0 * k as f32));
    }
    h.drop_at(c + vec2(120.0, 30.0));
    h.run();
    let after = &h.state().view;
    let dyaw = after.yaw_rad - before.yaw_rad;
    let dpitch = after.pitch_rad - before.pitch_rad;
    // Dragging right turns the scene with the pointer (yaw down), dragging down raises
    // the eye. At most the whole drag; at least what is left after egui's drag threshold.
    assert!(
        (-120.0 * ORBIT_RAD_PER_PX - 1e-4..-0.5 * 120.0 * ORBIT_RAD_PER_PX).contains(&dyaw),
        "{dyaw}"
    );
    assert!(
        dpitch > 0.0 && dpitch < 30.0 * ORBIT_RAD_PER_PX + 1e-4,
        "{dpitch}"
    );
    assert_eq!(after.target_mm, before.target_mm);
    assert_eq!(after.distance_mm, before.distance_mm);
    assert_eq!(h.state().picked, None);
}

#[test]
fn ctrl_drag_picks_the_points_inside_the_box() {
    let mut h = harness(Fixture::new(vec![
        random_cloud(20_000, 2),
        random_cloud(3000, 5),
    ]));
    let before = h.state().view.clone();
    let r = h.state().rect;
    let from = r.center() - vec2(150.0, 60.0);
    let to = r.center() + vec2(40.0, 90.0);
    drag(&mut h, PointerButton::Primary, Modifiers::CTRL, from, to, 5);
    let state = h.state();
    assert_eq!(
        state.view.yaw_rad, before.yaw_rad,
        "a pick drag does not orbit"
    );
    assert_eq!(state.view.pitch_rad, before.pitch_rad);
    let picked = state.picked.clone().expect("a pick on release");
    let selection = Rect::from_two_pos(from, to);
    let before = &before;
    let expected: Vec<(usize, usize)> = state
        .layers
        .iter()
        .enumerate()
        .flat_map(|(l, layer)| {
            layer
                .points_mm
                .iter()
                .enumerate()
                .filter_map(move |(i, &p)| {
                    let at = before.project(r, p)?;
                    selection.contains(at).then_some((l, i))
                })
        })
        .collect();
    assert!(expected.len() > 100, "{}", expected.len());
    assert!(
        expected.iter().any(|&(l, _)| l == 1),
        "both layers in the box"
    );
    assert!(expected.len() < 23_000, "{}", expected.len());
    assert_eq!(picked, expected);
}

#[test]
fn right_drag_and_shift_drag_pan() {
    let mut h = harness(Fixture::new(vec![random_cloud(2000, 4)]));
    let before = h.state().view.clone();
    let r = h.state().rect;
    let c = r.center();
    drag(
        &mut h,
        PointerButton::Secondary,
        Modifiers::NONE,
        c,
        c + vec2(100.0, 0.0),
        4,
    );
    let after = h.state().view.clone();
    assert_eq!(after.yaw_rad, before.yaw_rad);
    assert_ne!(after.target_mm, before.target_mm);
    // The scene follows the pointer: the old target is now to the right of the centre.
    let at = after.project(r, before.target_mm).expect("in front");
    assert!(
        at.x > c.x + 50.0 && (at.y - c.y).abs() < 1.0,
        "{at:?} vs {c:?}"
    );

    drag(
        &mut h,
        PointerButton::Primary,
        Modifiers::SHIFT,
        c,
        c + vec2(0.0, -80.0),
        4,
    );
    let panned = h.state().view.clone();
    assert_eq!(panned.yaw_rad, before.yaw_rad);
    let at = panned.project(r, after.target_mm).expect("in front");
    assert!(
        at.y < c.y - 40.0 && (at.x - c.x).abs() < 1.0,
        "{at:?} vs {c:?}"
    );
}

#[test]
fn zoom_and_scroll_change_the_distance() {
    let mut h = harness(Fixture::new(vec![random_cloud(2000, 6)]));
    let d0 = h.state().view.distance_mm;
    let c = h.state().rect.center();
    h.hover_at(c);
    h.event(Event::Zoom(2.0));
    h.run();
    let d1 = h.state().view.distance_mm;
    assert!((d1 - d0 / 2.0).abs() < 1e-3 * d0, "{d1} = {d0} / 2?");
    h.event(Event::MouseWheel {
        unit: egui::MouseWheelUnit::Point,
        delta: vec2(0.0, -100.0),
        phase: egui::TouchPhase::Move,
        modifiers: Modifiers::NONE,
        source: egui::MouseWheelSource::Wheel,
    });
    // Smooth scrolling spreads the wheel over frames.
    h.run_steps(30);
    let d2 = h.state().view.distance_mm;
    assert!(d2 > d1, "scrolling down zooms out: {d2} > {d1}?");
}

#[test]
fn hover_reports_the_point_under_the_pointer() {
    let points = vec![[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [0.0, 0.0, 100.0]];
    let mut fixture = Fixture::new(vec![CloudLayer::uniform(
        "three",
        points.clone(),
        Color32::WHITE,
    )]);
    fixture.view.show_toolbar = false;
    let mut h = harness(fixture);
    let r = h.state().rect;
    let at = h.state().view.project(r, points[1]).expect("in front");
    h.hover_at(at + vec2(2.0, -1.0));
    h.run();
    assert_eq!(h.state().hovered, Some((0, 1)));
    h.hover_at(at + vec2(HOVER_RADIUS_PX + 3.0, 0.0));
    h.run();
    assert_eq!(h.state().hovered, None);
}

#[test]
fn double_click_and_the_reset_button_reset_the_view() {
    let mut h = harness(Fixture::new(vec![random_cloud(2000, 8)]));
    let framed = h.state().view.clone();
    h.state_mut().view.yaw_rad = 1.0;
    h.state_mut().view.distance_mm = 5.0;
    let c = h.state().rect.center();
    for _ in 0..2 {
        h.event(Event::PointerButton {
            pos: c,
            button: PointerButton::Primary,
            pressed: true,
            modifiers: Modifiers::NONE,
        });
        h.event(Event::PointerButton {
            pos: c,
            button: PointerButton::Primary,
            pressed: false,
            modifiers: Modifiers::NONE,
        });
    }
    h.run();
    assert_eq!(h.state().view.yaw_rad, framed.yaw_rad);
    assert_eq!(h.state().view.distance_mm, framed.distance_mm);

    h.state_mut().view.yaw_rad = 1.0;
    h.get_by_label("Reset view").click();
    h.run();
    assert_eq!(h.state().view.yaw_rad, framed.yaw_rad);
    h.get_by_label("Orthographic").click();
    h.run();
    assert_eq!(h.state().view.projection, Projection::Orthographic);
}

#[test]
fn overlays_draw_from_inside_and_outside() {
    let mut fixture = Fixture::new(vec![random_cloud(500, 9)]);
    fixture.spheres.push(SphereOverlay {
        center_mm: [0.0, 1000.0, 0.0],
        radius_mm: 114.0,
        color: Color32::YELLOW,
    });
    fixture.polygons.push(PolygonOverlay {
        corners_mm: vec![
            [-400.0, 0.0, -150.0],
            [400.0, 0.0, -150.0],
            [400.0, 2000.0, -150.0],
            [-400.0, 2000.0, -150.0],
        ],
        color: Color32::from_rgb(0, 160, 255),
    });
    let mut h = harness(fixture);
    // Put the eye inside the sphere and on the polygon's plane side: both get clipped.
    for projection in [Projection::Perspective, Projection::Orthographic] {
        let view = &mut h.state_mut().view;
        view.projection = projection;
        view.target_mm = [0.0, 1000.0, 0.0];
        view.distance_mm = 50.0;
        view.pitch_rad = -0.5;
        h.run();
        let shapes = &h.output().shapes;
        assert!(shapes.len() > 10, "{}", shapes.len());
    }
}
