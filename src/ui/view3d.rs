//! A self-contained 3D point-cloud viewer widget: coloured point layers, wireframe spheres
//! and translucent plane patches, with an orbit camera, hover readout and box picking.
//!
//! # Frames and units
//!
//! Everything is in millimetres in one world frame, the frame of stop 0 (see the README's
//! conventions); the axes drawn at the world origin are that frame's x (red), y (green)
//! and z (blue). z is "up" on screen: the camera orbits about [`View3d::target_mm`] by a
//! yaw about +z and a pitch above the xy plane, at [`View3d::distance_mm`].
//!
//! # Camera model
//!
//! With yaw ψ = `yaw_rad`, pitch φ = `pitch_rad`, target t = `target_mm`, distance d =
//! `distance_mm`, the eye sits at e = t + d·(cos φ cos ψ, cos φ sin ψ, sin φ). The camera
//! basis is forward f = (t − e)/d, right r = f × ẑ / ‖f × ẑ‖, up u = r × f, and a world
//! point p has camera coordinates c = (r·(p − e), u·(p − e), f·(p − e)) (`Camera::camera_from_world`).
//! With h = half the shorter side of the widget in points and θ = `fov_rad`, the focal
//! length is F = h / tan(θ/2). Perspective maps c to the rect centre plus
//! F·(c_x, −c_y)/c_z and drops points with c_z below a near plane at d/1000;
//! orthographic maps it to the centre plus (F/d)·(c_x, −c_y) and drops nothing, so both
//! show the plane through the target at the same scale.
//!
//! # Drawing
//!
//! All the points of all visible layers go into one [`egui::Mesh`] of screen-space squares
//! (4 vertices, 2 triangles per point; u32 indices, so at most `u32::MAX / 4` points are
//! drawn). Points behind the camera or outside the widget are culled. There is no z-buffer:
//! with [`View3d::depth_sort`] on (the default) the squares are painted far to near after
//! an O(n) bucket sort on depth into 1024 slabs, which gets occlusion right except
//! between points less than a slab apart; with it off they are painted layer by layer in
//! input order. The mesh, the projected points and the sort buffers live in [`View3d`] and
//! are reused from frame to frame. Hover looks for the nearest projected point within
//! 6 points of the pointer by a linear scan of this frame's projections (about 0.1 ms for
//! 100k points).
//!
//! ```
//! use railcal::ui::view3d::{CloudLayer, Scene3d, View3d};
//! let layers = vec![CloudLayer::uniform("scene", vec![[0.0, 0.0, 0.0], [100.0, 50.0, 20.0]], egui::Color32::WHITE)];
//! let scene = Scene3d { layers: &layers, spheres: &[], polygons: &[] };
//! let mut view = View3d::new();
//! view.reset(&scene);
//! let rect = egui::Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(400.0, 300.0));
//! // Reset looks at the centre of the bounding box.
//! let centre = view.project(rect, [50.0, 25.0, 10.0]).expect("in front of the camera");
//! assert!((centre - rect.center()).length() < 1e-3);
//! ```

use crate::i18n::tr;
use std::fmt;
use std::sync::Arc;

use egui::epaint::Vertex;
use egui::{
    Align, Align2, Color32, FontId, Layout, Mesh, PointerButton, Pos2, Rect, Response, Sense,
    Shape, Stroke, StrokeKind, Ui, UiBuilder, Vec2, pos2, vec2,
};

/// Point size (points, i.e. logical pixels) of a new [`CloudLayer`].
pub const DEFAULT_POINT_SIZE: f32 = 3.0;
/// Colour of points whose layer has no colours.
pub const DEFAULT_POINT_COLOR: Color32 = Color32::from_rgb(200, 200, 200);
/// Field of view of a new [`View3d`] across the shorter side of the widget: 45°.
pub const DEFAULT_FOV_RAD: f32 = std::f32::consts::FRAC_PI_4;
/// Yaw of a new or reset view: −60°, looking from the +x/−y side.
pub const DEFAULT_YAW_RAD: f32 = -std::f32::consts::FRAC_PI_3;
/// Pitch of a new or reset view: 25° above the xy plane.
pub const DEFAULT_PITCH_RAD: f32 = 25.0 * std::f32::consts::PI / 180.0;
/// Distance of a new view, or of a reset view of an empty scene.
pub const DEFAULT_DISTANCE_MM: f32 = 1000.0;
/// The pitch stays within ±this, just short of the poles where "right" is undefined.
pub const PITCH_LIMIT_RAD: f32 = 89.0 * std::f32::consts::PI / 180.0;
/// Smallest camera distance.
pub const MIN_DISTANCE_MM: f32 = 1e-2;
/// Largest camera distance.
pub const MAX_DISTANCE_MM: f32 = 1e8;
/// How far from the pointer (points) a point can be and still be hovered.
pub const HOVER_RADIUS_PX: f32 = 6.0;

/// Orbit speed of a left drag.
const ORBIT_RAD_PER_PX: f32 = 0.008;
/// Scroll zoom: the distance is multiplied by exp(−scroll × this).
const ZOOM_PER_SCROLL_PX: f32 = 0.002;
/// Reset leaves this much room around the bounding sphere.
const FRAME_MARGIN: f32 = 1.1;
/// Smallest bounding-sphere radius reset frames (a single point still gets a view).
const MIN_FRAME_RADIUS_MM: f32 = 1.0;
/// The near plane of the perspective camera, as a fraction of the distance.
const NEAR_FRACTION: f32 = 1e-3;
/// Depth slabs of the painter's sort.
const DEPTH_BUCKETS: usize = 1024;
/// Line segments per circle of a wireframe sphere.
const SPHERE_SEGMENTS: usize = 48;
/// Latitudes of the wireframe sphere's parallels (degrees).
const SPHERE_PARALLELS_DEG: [f32; 5] = [-60.0, -30.0, 0.0, 30.0, 60.0];
/// Great circles through the poles of the wireframe sphere (each gives two meridians).
const SPHERE_GREAT_CIRCLES: usize = 6;
/// Fill opacity of a polygon overlay, times its colour's own.
const POLYGON_FILL_OPACITY: f32 = 0.35;
/// Smallest widget size; also the fallback for an unbounded parent.
const MIN_SIZE: Vec2 = vec2(64.0, 64.0);
const FALLBACK_SIZE: Vec2 = vec2(400.0, 300.0);
/// The axes are a round length near this fraction of the camera distance.
const AXIS_FRACTION: f32 = 0.2;
const AXIS_COLORS: [Color32; 3] = [
    Color32::from_rgb(230, 60, 60),
    Color32::from_rgb(60, 190, 60),
    Color32::from_rgb(70, 110, 240),
];

/// One set of points, with one colour each.
#[derive(Clone, Debug, PartialEq)]
pub struct CloudLayer {
    /// Shown in the legend and in the hover readout.
    pub name: String,
    /// Positions, mm, world frame. Non-finite points are skipped.
    pub points_mm: Vec<[f32; 3]>,
    /// One colour per point. A shorter list repeats its last colour for the rest (so one
    /// colour colours the whole layer); an empty list gives [`DEFAULT_POINT_COLOR`].
    pub colors: Vec<Color32>,
    /// Side of the square drawn per point, in points (logical pixels); at least 1.
    pub point_size: f32,
    /// Hidden layers are neither drawn, hovered, picked nor framed by reset.
    pub visible: bool,
}

impl CloudLayer {
    /// A visible layer with a colour per point. Default: [`DEFAULT_POINT_SIZE`].
    pub fn new(name: impl Into<String>, points_mm: Vec<[f32; 3]>, colors: Vec<Color32>) -> Self {
        Self {
            name: name.into(),
            points_mm,
            colors,
            point_size: DEFAULT_POINT_SIZE,
            visible: true,
        }
    }

    /// A visible layer of one colour. Default: [`DEFAULT_POINT_SIZE`].
    pub fn uniform(name: impl Into<String>, points_mm: Vec<[f32; 3]>, color: Color32) -> Self {
        Self::new(name, points_mm, vec![color])
    }

    /// The colour point `index` is drawn with.
    pub fn color_at(&self, index: usize) -> Color32 {
        self.colors
            .get(index)
            .or(self.colors.last())
            .copied()
            .unwrap_or(DEFAULT_POINT_COLOR)
    }

    fn half_size_px(&self) -> f32 {
        0.5 * self.point_size.max(1.0)
    }
}

/// A wireframe sphere overlay (e.g. the fitted calibration sphere).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SphereOverlay {
    /// Centre, mm, world frame.
    pub center_mm: [f32; 3],
    /// Radius, mm.
    pub radius_mm: f32,
    /// Colour of the wireframe lines.
    pub color: Color32,
}

/// A plane patch overlay: a convex polygon (e.g. the hull of a fitted plane's inliers),
/// filled with its colour at 35 % of the colour's opacity and outlined with the colour.
#[derive(Clone, Debug, PartialEq)]
pub struct PolygonOverlay {
    /// Corners in order around the polygon, mm, world frame. Fewer than 3: not drawn.
    pub corners_mm: Vec<[f32; 3]>,
    /// Outline colour; the fill is this, more transparent.
    pub color: Color32,
}

/// What [`View3d::show`] draws. Borrowed, so the app keeps ownership of its clouds.
#[derive(Clone, Copy, Debug, Default)]
pub struct Scene3d<'a> {
    /// Point layers, painted together (see the module docs on depth order).
    pub layers: &'a [CloudLayer],
    /// Wireframe spheres, painted over the points.
    pub spheres: &'a [SphereOverlay],
    /// Translucent polygons, painted under the points.
    pub polygons: &'a [PolygonOverlay],
}

impl Scene3d<'_> {
    /// The axis-aligned box `[min, max]` (mm) of the visible layers' finite points, the
    /// spheres and the polygons; `None` when there is nothing.
    pub fn bounding_box_mm(&self) -> Option<[[f32; 3]; 2]> {
        let mut bounds: Option<[[f32; 3]; 2]> = None;
        let mut add = |p: [f32; 3]| {
            if !p.iter().all(|v| v.is_finite()) {
                return;
            }
            let [lo, hi] = bounds.get_or_insert([p, p]);
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        };
        for layer in self.layers.iter().filter(|layer| layer.visible) {
            layer.points_mm.iter().copied().for_each(&mut add);
        }
        for sphere in self.spheres {
            let r = sphere.radius_mm.abs();
            let c = sphere.center_mm;
            add([c[0] - r, c[1] - r, c[2] - r]);
            add([c[0] + r, c[1] + r, c[2] + r]);
        }
        for polygon in self.polygons {
            polygon.corners_mm.iter().copied().for_each(&mut add);
        }
        bounds
    }
}

/// Perspective or orthographic projection.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Projection {
    /// Pinhole camera at the eye; distant things look smaller.
    #[default]
    Perspective,
    /// Parallel projection; the distance only sets the scale.
    Orthographic,
}

/// What [`View3d::show`] returns.
#[derive(Debug)]
pub struct View3dResponse {
    /// The widget's response (hover, clicks, drags).
    pub response: Response,
    /// On the frame a ctrl+left-drag box is released: the `(layer, point)` indices of all
    /// drawn points inside the box, whatever their depth, sorted by layer then point.
    pub picked: Option<Vec<(usize, usize)>>,
    /// The `(layer, point)` nearest the pointer within [`HOVER_RADIUS_PX`], if any.
    pub hovered: Option<(usize, usize)>,
}

/// What a drag does, decided when it starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum DragMode {
    Orbit,
    Pan,
    Select,
}

/// A point as drawn this frame.
#[derive(Clone, Copy, Debug)]
struct Projected {
    pos: Pos2,
    depth_mm: f32,
    color: Color32,
    layer: u32,
    index: u32,
}

/// Camera state and the reusable drawing buffers of a 3D view. Keep one per view in the
/// app's runtime state and call [`View3d::show`] every frame.
#[derive(Clone)]
pub struct View3d {
    /// The point the camera orbits about and looks at, mm.
    pub target_mm: [f32; 3],
    /// Rotation of the eye about +z, from +x toward +y.
    pub yaw_rad: f32,
    /// Elevation of the eye above the xy plane, within ±[`PITCH_LIMIT_RAD`].
    pub pitch_rad: f32,
    /// Eye to target, within [`MIN_DISTANCE_MM`]..[`MAX_DISTANCE_MM`].
    pub distance_mm: f32,
    /// Field of view across the shorter side of the widget (perspective; orthographic
    /// uses it to match the scale at the target). Default: [`DEFAULT_FOV_RAD`].
    pub fov_rad: f32,
    /// Default: [`Projection::Perspective`].
    pub projection: Projection,
    /// Paint points far to near (see the module docs). Default: true.
    pub depth_sort: bool,
    /// Draw the x/y/z axes at the origin. Default: true.
    pub show_axes: bool,
    /// Draw the layer legend and the controls hint. Default: true.
    pub show_legend: bool,
    /// Show the "Reset view" and "Orthographic" buttons. Default: true.
    pub show_toolbar: bool,
    /// Whether a non-empty scene has been framed; until then `show` frames it.
    framed: bool,
    drag_mode: Option<DragMode>,
    select_from: Option<Pos2>,
    select_to: Option<Pos2>,
    projected: Vec<Projected>,
    order: Vec<u32>,
    bucket_starts: Vec<u32>,
    half_sizes_px: Vec<f32>,
    mesh: Arc<Mesh>,
}

impl Default for View3d {
    fn default() -> Self {
        Self::new()
    }
}

impl fmt::Debug for View3d {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("View3d")
            .field("target_mm", &self.target_mm)
            .field("yaw_rad", &self.yaw_rad)
            .field("pitch_rad", &self.pitch_rad)
            .field("distance_mm", &self.distance_mm)
            .field("fov_rad", &self.fov_rad)
            .field("projection", &self.projection)
            .field("depth_sort", &self.depth_sort)
            .field("drawn_points", &self.projected.len())
            .finish_non_exhaustive()
    }
}

impl View3d {
    /// A view of the origin from [`DEFAULT_DISTANCE_MM`]; the first non-empty scene shown
    /// is framed automatically.
    pub fn new() -> Self {
        Self {
            target_mm: [0.0; 3],
            yaw_rad: DEFAULT_YAW_RAD,
            pitch_rad: DEFAULT_PITCH_RAD,
            distance_mm: DEFAULT_DISTANCE_MM,
            fov_rad: DEFAULT_FOV_RAD,
            projection: Projection::Perspective,
            depth_sort: true,
            show_axes: true,
            show_legend: true,
            show_toolbar: true,
            framed: false,
            drag_mode: None,
            select_from: None,
            select_to: None,
            projected: Vec::new(),
            order: Vec::new(),
            bucket_starts: Vec::new(),
            half_sizes_px: Vec::new(),
            mesh: Arc::new(Mesh::default()),
        }
    }

    /// Frames the scene's bounding box from the default direction (what "Reset view" and
    /// a double-click do): the target goes to the box centre and the distance is set so the
    /// box's bounding sphere, plus a 10 % margin, fits the shorter side of the widget in
    /// either projection. An empty scene gives the view of [`View3d::new`].
    pub fn reset(&mut self, scene: &Scene3d<'_>) {
        self.yaw_rad = DEFAULT_YAW_RAD;
        self.pitch_rad = DEFAULT_PITCH_RAD;
        match scene.bounding_box_mm() {
            Some([lo, hi]) => {
                let half = [
                    0.5 * (hi[0] - lo[0]),
                    0.5 * (hi[1] - lo[1]),
                    0.5 * (hi[2] - lo[2]),
                ];
                let centre = [lo[0] + half[0], lo[1] + half[1], lo[2] + half[2]];
                self.frame_sphere(centre, norm(half));
            }
            None => {
                self.target_mm = [0.0; 3];
                self.distance_mm = DEFAULT_DISTANCE_MM;
            }
        }
    }

    /// Looks at the sphere of `radius_mm` about `center_mm` from the current direction: the
    /// target goes to the centre and the distance is set so the sphere, plus a 10 % margin,
    /// fits the shorter side of the widget in either projection (radii below 1 mm count
    /// as 1 mm). A non-finite centre or radius changes nothing.
    pub fn frame_sphere(&mut self, center_mm: [f32; 3], radius_mm: f32) {
        if !(center_mm.iter().all(|v| v.is_finite()) && radius_mm.is_finite()) {
            return;
        }
        self.target_mm = center_mm;
        let radius_mm = radius_mm.abs().max(MIN_FRAME_RADIUS_MM);
        let half_fov = 0.5 * self.clamped_fov_rad();
        self.distance_mm =
            (FRAME_MARGIN * radius_mm / half_fov.sin()).clamp(MIN_DISTANCE_MM, MAX_DISTANCE_MM);
        self.framed = true;
    }

    /// Projects a world point (mm) to the screen for a widget occupying `rect`; `None`
    /// behind the perspective camera's near plane or for a non-finite point. The result
    /// may lie outside `rect`.
    pub fn project(&self, rect: Rect, p_mm: [f32; 3]) -> Option<Pos2> {
        Camera::new(self, rect).project(p_mm)
    }

    /// Draws the scene into the available rect and handles input: left-drag orbits,
    /// right/middle-drag or shift+left-drag pans, scroll or pinch zooms, double-click
    /// resets, ctrl+left-drag draws a selection box whose points come back in
    /// [`View3dResponse::picked`] when it is released.
    pub fn show(&mut self, ui: &mut Ui, scene: &Scene3d<'_>) -> View3dResponse {
        let available = ui.available_size();
        let size = vec2(
            finite_or(available.x, FALLBACK_SIZE.x),
            finite_or(available.y, FALLBACK_SIZE.y),
        )
        .max(MIN_SIZE);
        let (rect, response) = ui.allocate_exact_size(size, Sense::click_and_drag());
        let enabled = ui.is_enabled();
        response
            .widget_info(|| egui::WidgetInfo::labeled(egui::Role::Canvas, enabled, tr!("3D view")));

        if !self.framed {
            self.reset(scene);
        }
        let selection = self.handle_input(ui, &response, rect, scene);

        let camera = Camera::new(self, rect);
        self.project_points(scene, &camera, rect);
        self.sort_points();

        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, 0.0, ui.visuals().extreme_bg_color);
        for polygon in scene.polygons {
            paint_polygon(&painter, &camera, polygon);
        }
        painter.add(Shape::Mesh(self.build_mesh()));
        for sphere in scene.spheres {
            paint_sphere(&painter, &camera, sphere);
        }
        let axis_mm = nice_length(AXIS_FRACTION * self.distance_mm);
        if self.show_axes {
            paint_axes(&painter, &camera, axis_mm);
        }

        let mut picked = None;
        if let Some(selection) = selection {
            let inside = |p: &&Projected| selection.box_rect.contains(p.pos);
            if selection.finished {
                let rows = self.projected.iter().filter(inside);
                picked = Some(rows.map(|p| (p.layer as usize, p.index as usize)).collect());
            } else {
                let visuals = ui.visuals();
                let count = self.projected.iter().filter(inside).count();
                let stroke = Stroke::new(1.0, visuals.strong_text_color());
                let fill = visuals.selection.bg_fill.gamma_multiply(0.3);
                painter.rect_filled(selection.box_rect, 0.0, fill);
                painter.rect_stroke(selection.box_rect, 0.0, stroke, StrokeKind::Inside);
                painter.text(
                    selection.box_rect.left_top() + vec2(3.0, 2.0),
                    Align2::LEFT_TOP,
                    tr!("{count} points"),
                    FontId::proportional(12.0),
                    visuals.strong_text_color(),
                );
            }
        }

        let hovered = match response.hover_pos() {
            Some(pointer) if self.drag_mode.is_none() => self.nearest_point(pointer),
            _ => None,
        };
        if let (Some(pointer), Some(p)) = (response.hover_pos(), hovered) {
            paint_hover(ui, &painter, rect, pointer, scene, p);
        }
        if self.show_legend {
            paint_legend(ui, &painter, rect, scene, axis_mm);
        }
        if self.show_toolbar {
            self.toolbar_ui(ui, rect, scene);
        }

        View3dResponse {
            response,
            picked,
            hovered: hovered.map(|p| (p.layer as usize, p.index as usize)),
        }
    }

    fn clamped_fov_rad(&self) -> f32 {
        let (lo, hi) = (1f32.to_radians(), 170f32.to_radians());
        if self.fov_rad.is_finite() {
            self.fov_rad.clamp(lo, hi)
        } else {
            DEFAULT_FOV_RAD
        }
    }

    /// Applies this frame's drags, scrolls and double-clicks to the camera. Returns the
    /// selection box while a ctrl-drag is in progress or has just been released.
    fn handle_input(
        &mut self,
        ui: &Ui,
        response: &Response,
        rect: Rect,
        scene: &Scene3d<'_>,
    ) -> Option<Selection> {
        if response.double_clicked() {
            self.reset(scene);
        }
        if response.drag_started() {
            let (modifiers, origin) = ui.input(|i| (i.modifiers, i.pointer.press_origin()));
            self.drag_mode = if response.dragged_by(PointerButton::Primary) {
                Some(if modifiers.ctrl || modifiers.command {
                    DragMode::Select
                } else if modifiers.shift {
                    DragMode::Pan
                } else {
                    DragMode::Orbit
                })
            } else if response.dragged_by(PointerButton::Secondary)
                || response.dragged_by(PointerButton::Middle)
            {
                Some(DragMode::Pan)
            } else {
                None
            };
            self.select_from = origin.or(response.interact_pointer_pos());
        }

        let delta = response.drag_delta();
        match self.drag_mode {
            Some(DragMode::Orbit) => {
                self.yaw_rad = wrap_angle(self.yaw_rad - delta.x * ORBIT_RAD_PER_PX);
                self.pitch_rad = (self.pitch_rad + delta.y * ORBIT_RAD_PER_PX)
                    .clamp(-PITCH_LIMIT_RAD, PITCH_LIMIT_RAD);
            }
            Some(DragMode::Pan) => {
                let camera = Camera::new(self, rect);
                let mm_per_px = self.distance_mm / camera.focal_px;
                for k in 0..3 {
                    self.target_mm[k] +=
                        mm_per_px * (-delta.x * camera.right[k] + delta.y * camera.up[k]);
                }
            }
            Some(DragMode::Select) => {
                if let Some(pos) = ui.input(|i| i.pointer.latest_pos()) {
                    self.select_to = Some(pos);
                }
            }
            None => {}
        }

        let selection = match (self.drag_mode, self.select_from, self.select_to) {
            (Some(DragMode::Select), Some(from), Some(to)) => Some(Selection {
                box_rect: Rect::from_two_pos(from, to).intersect(rect),
                finished: response.drag_stopped(),
            }),
            _ => None,
        };
        if response.drag_stopped() || !response.dragged() {
            self.drag_mode = None;
            self.select_from = None;
            self.select_to = None;
        }

        if response.hovered() {
            let (scroll, zoom) = ui.input(|i| (i.smooth_scroll_delta, i.zoom_delta()));
            let mut factor = (-scroll.y * ZOOM_PER_SCROLL_PX).exp();
            if zoom.is_finite() && zoom > 0.0 {
                factor /= zoom;
            }
            if factor.is_finite() && factor != 1.0 {
                self.distance_mm =
                    (self.distance_mm * factor).clamp(MIN_DISTANCE_MM, MAX_DISTANCE_MM);
            }
            if scroll.y != 0.0 {
                // Used for zooming: keep a surrounding scroll area still.
                ui.ctx().input_mut(|i| i.smooth_scroll_delta.y = 0.0);
            }
        }
        selection
    }

    /// Projects and culls the visible layers' points into `self.projected`.
    fn project_points(&mut self, scene: &Scene3d<'_>, camera: &Camera, rect: Rect) {
        self.projected.clear();
        self.half_sizes_px.clear();
        for (layer_index, layer) in scene.layers.iter().enumerate().take(u32::MAX as usize) {
            let half = layer.half_size_px();
            self.half_sizes_px.push(half);
            if !layer.visible {
                continue;
            }
            let cull = rect.expand(half);
            let last_color = layer.colors.last().copied().unwrap_or(DEFAULT_POINT_COLOR);
            let projected = &mut self.projected;
            for (index, &p) in layer.points_mm.iter().enumerate().take(u32::MAX as usize) {
                let c = camera.camera_from_world(p);
                let Some(pos) = camera.project_camera(c) else {
                    continue;
                };
                // Written so that NaN fails.
                if !(pos.x >= cull.min.x
                    && pos.x <= cull.max.x
                    && pos.y >= cull.min.y
                    && pos.y <= cull.max.y)
                {
                    continue;
                }
                projected.push(Projected {
                    pos,
                    depth_mm: c[2],
                    color: layer.colors.get(index).copied().unwrap_or(last_color),
                    layer: layer_index as u32,
                    index: index as u32,
                });
            }
        }
    }

    /// Fills `self.order` with the indices of `self.projected`, far to near when
    /// `depth_sort` is on (a counting sort on depth slabs), else in input order.
    fn sort_points(&mut self) {
        let n = self.projected.len().min(u32::MAX as usize);
        self.order.clear();
        if !self.depth_sort || n == 0 {
            self.order.extend(0..n as u32);
            return;
        }
        let (near, far) = self
            .projected
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.depth_mm), hi.max(p.depth_mm))
            });
        let scale = if far > near {
            (DEPTH_BUCKETS - 1) as f32 / (far - near)
        } else {
            0.0
        };
        // Far is slab 0; the float-to-int cast saturates, so rounding cannot overflow.
        let slab = |p: &Projected| (((far - p.depth_mm) * scale) as usize).min(DEPTH_BUCKETS - 1);
        self.bucket_starts.clear();
        self.bucket_starts.resize(DEPTH_BUCKETS + 1, 0);
        for p in &self.projected[..n] {
            self.bucket_starts[slab(p) + 1] += 1;
        }
        for b in 1..=DEPTH_BUCKETS {
            self.bucket_starts[b] += self.bucket_starts[b - 1];
        }
        self.order.resize(n, 0);
        for (k, p) in self.projected[..n].iter().enumerate() {
            let start = &mut self.bucket_starts[slab(p)];
            self.order[*start as usize] = k as u32;
            *start += 1;
        }
    }

    /// The point mesh for this frame, reusing last frame's buffers when the renderer has
    /// let go of them.
    fn build_mesh(&mut self) -> Arc<Mesh> {
        if Arc::get_mut(&mut self.mesh).is_none() {
            let capacity = self.mesh.vertices.len();
            let mut fresh = Mesh::default();
            fresh.vertices.reserve(capacity);
            fresh.indices.reserve(capacity / 4 * 6);
            self.mesh = Arc::new(fresh);
        }
        if let Some(mesh) = Arc::get_mut(&mut self.mesh) {
            mesh.vertices.clear();
            mesh.indices.clear();
            let n = self.order.len().min(u32::MAX as usize / 4);
            mesh.vertices.reserve(4 * n);
            mesh.indices.reserve(6 * n);
            for &k in &self.order[..n] {
                let Some(p) = self.projected.get(k as usize) else {
                    continue;
                };
                let h = self
                    .half_sizes_px
                    .get(p.layer as usize)
                    .copied()
                    .unwrap_or(1.0);
                let base = mesh.vertices.len() as u32;
                let (x, y, c) = (p.pos.x, p.pos.y, p.color);
                mesh.vertices.extend_from_slice(&[
                    Vertex::untextured(pos2(x - h, y - h), c),
                    Vertex::untextured(pos2(x + h, y - h), c),
                    Vertex::untextured(pos2(x + h, y + h), c),
                    Vertex::untextured(pos2(x - h, y + h), c),
                ]);
                mesh.indices.extend_from_slice(&[
                    base,
                    base + 1,
                    base + 2,
                    base,
                    base + 2,
                    base + 3,
                ]);
            }
        }
        Arc::clone(&self.mesh)
    }

    /// The drawn point nearest `pointer` within [`HOVER_RADIUS_PX`]; on a tie, the nearer
    /// to the camera.
    fn nearest_point(&self, pointer: Pos2) -> Option<Projected> {
        let mut best: Option<(f32, f32, Projected)> = None;
        let max_d2 = HOVER_RADIUS_PX * HOVER_RADIUS_PX;
        for p in &self.projected {
            let d2 = (p.pos - pointer).length_sq();
            if d2 > max_d2 {
                continue;
            }
            let better = match best {
                None => true,
                Some((bd2, bdepth, _)) => d2 < bd2 || (d2 == bd2 && p.depth_mm < bdepth),
            };
            if better {
                best = Some((d2, p.depth_mm, *p));
            }
        }
        best.map(|(_, _, p)| p)
    }

    fn toolbar_ui(&mut self, ui: &mut Ui, rect: Rect, scene: &Scene3d<'_>) {
        let bar = Rect::from_min_max(rect.min + vec2(4.0, 4.0), rect.max - vec2(4.0, 4.0));
        let mut bar_ui = ui.new_child(
            UiBuilder::new()
                .max_rect(bar)
                .layout(Layout::right_to_left(Align::Min)),
        );
        if bar_ui.button(tr!("Reset view")).clicked() {
            self.reset(scene);
        }
        let mut orthographic = self.projection == Projection::Orthographic;
        if bar_ui
            .toggle_value(&mut orthographic, tr!("Orthographic"))
            .changed()
        {
            self.projection = if orthographic {
                Projection::Orthographic
            } else {
                Projection::Perspective
            };
        }
    }
}

/// A selection box in screen space.
#[derive(Clone, Copy, Debug)]
struct Selection {
    box_rect: Rect,
    /// The drag was released this frame.
    finished: bool,
}

/// The view's camera for one rect: see the module docs for the model.
#[derive(Clone, Copy, Debug)]
struct Camera {
    right: [f32; 3],
    up: [f32; 3],
    forward: [f32; 3],
    /// camera_from_world translation: −(r·e, u·e, f·e).
    offset: [f32; 3],
    center: Pos2,
    focal_px: f32,
    /// Some(px per mm) for orthographic.
    ortho_px_per_mm: Option<f32>,
    near_mm: f32,
}

impl Camera {
    fn new(view: &View3d, rect: Rect) -> Self {
        let (sy, cy) = view.yaw_rad.sin_cos();
        let (sp, cp) = view
            .pitch_rad
            .clamp(-PITCH_LIMIT_RAD, PITCH_LIMIT_RAD)
            .sin_cos();
        let distance_mm = view.distance_mm.clamp(MIN_DISTANCE_MM, MAX_DISTANCE_MM);
        let t = view.target_mm;
        let eye = [
            t[0] + distance_mm * cp * cy,
            t[1] + distance_mm * cp * sy,
            t[2] + distance_mm * sp,
        ];
        let forward = [-cp * cy, -cp * sy, -sp];
        let right = [-sy, cy, 0.0];
        let up = [-sp * cy, -sp * sy, cp];
        let focal_px =
            0.5 * rect.width().min(rect.height()).max(1.0) / (0.5 * view.clamped_fov_rad()).tan();
        Self {
            right,
            up,
            forward,
            offset: [-dot(right, eye), -dot(up, eye), -dot(forward, eye)],
            center: rect.center(),
            focal_px,
            ortho_px_per_mm: match view.projection {
                Projection::Perspective => None,
                Projection::Orthographic => Some(focal_px / distance_mm),
            },
            near_mm: NEAR_FRACTION * distance_mm,
        }
    }

    /// World (mm) to camera coordinates (right, up, depth; mm).
    #[inline]
    fn camera_from_world(&self, p: [f32; 3]) -> [f32; 3] {
        [
            dot(self.right, p) + self.offset[0],
            dot(self.up, p) + self.offset[1],
            dot(self.forward, p) + self.offset[2],
        ]
    }

    /// Camera coordinates to screen; `None` behind the near plane (perspective) or NaN.
    #[inline]
    fn project_camera(&self, c: [f32; 3]) -> Option<Pos2> {
        let s = match self.ortho_px_per_mm {
            Some(s) => s,
            // Written so that NaN fails.
            None if c[2] >= self.near_mm => self.focal_px / c[2],
            None => return None,
        };
        let pos = pos2(self.center.x + c[0] * s, self.center.y - c[1] * s);
        (pos.x.is_finite() && pos.y.is_finite()).then_some(pos)
    }

    fn project(&self, p: [f32; 3]) -> Option<Pos2> {
        self.project_camera(self.camera_from_world(p))
    }

    /// Clips the camera-space segment a–b to the near plane.
    fn clip_segment(&self, a: [f32; 3], b: [f32; 3]) -> Option<[[f32; 3]; 2]> {
        if self.ortho_px_per_mm.is_some() {
            return Some([a, b]);
        }
        let near = self.near_mm;
        match (a[2] >= near, b[2] >= near) {
            (true, true) => Some([a, b]),
            (false, false) => None,
            (a_in, _) => {
                let t = (near - a[2]) / (b[2] - a[2]);
                let cut = lerp3(a, b, t);
                Some(if a_in { [a, cut] } else { [cut, b] })
            }
        }
    }
}

/// Paints a polyline through world points, clipped to the near plane.
fn paint_polyline(painter: &egui::Painter, camera: &Camera, world_mm: &[[f32; 3]], stroke: Stroke) {
    let mut run: Vec<Pos2> = Vec::new();
    let flush = |run: &mut Vec<Pos2>| {
        if run.len() >= 2 {
            painter.add(Shape::line(std::mem::take(run), stroke));
        }
        run.clear();
    };
    for pair in world_mm.windows(2) {
        let (a, b) = (
            camera.camera_from_world(pair[0]),
            camera.camera_from_world(pair[1]),
        );
        let segment = camera.clip_segment(a, b).and_then(|[a2, b2]| {
            Some((
                camera.project_camera(a2)?,
                camera.project_camera(b2)?,
                a2 == a,
            ))
        });
        match segment {
            Some((s0, s1, starts_unclipped)) => {
                if !(starts_unclipped && run.last() == Some(&s0)) {
                    flush(&mut run);
                    run.push(s0);
                }
                run.push(s1);
            }
            None => flush(&mut run),
        }
    }
    flush(&mut run);
}

fn paint_sphere(painter: &egui::Painter, camera: &Camera, sphere: &SphereOverlay) {
    let r = sphere.radius_mm.abs();
    let c = sphere.center_mm;
    if !(r.is_finite() && r > 0.0 && c.iter().all(|v| v.is_finite())) {
        return;
    }
    let stroke = Stroke::new(1.0, sphere.color);
    let steps = |f: &dyn Fn(f32) -> [f32; 3]| -> Vec<[f32; 3]> {
        (0..=SPHERE_SEGMENTS)
            .map(|k| f(std::f32::consts::TAU * k as f32 / SPHERE_SEGMENTS as f32))
            .collect()
    };
    for lat_deg in SPHERE_PARALLELS_DEG {
        let (sl, cl) = lat_deg.to_radians().sin_cos();
        let circle = steps(&|lon: f32| {
            let (so, co) = lon.sin_cos();
            [c[0] + r * cl * co, c[1] + r * cl * so, c[2] + r * sl]
        });
        paint_polyline(painter, camera, &circle, stroke);
    }
    for k in 0..SPHERE_GREAT_CIRCLES {
        let (so, co) = (std::f32::consts::PI * k as f32 / SPHERE_GREAT_CIRCLES as f32).sin_cos();
        let circle = steps(&|t: f32| {
            let (st, ct) = t.sin_cos();
            [c[0] + r * ct * co, c[1] + r * ct * so, c[2] + r * st]
        });
        paint_polyline(painter, camera, &circle, stroke);
    }
}

fn paint_polygon(painter: &egui::Painter, camera: &Camera, polygon: &PolygonOverlay) {
    if polygon.corners_mm.len() < 3 {
        return;
    }
    let corners: Vec<[f32; 3]> = polygon
        .corners_mm
        .iter()
        .map(|&p| camera.camera_from_world(p))
        .collect();
    // Sutherland–Hodgman against the near plane (a no-op for orthographic).
    let mut clipped: Vec<[f32; 3]> = Vec::with_capacity(corners.len() + 1);
    for (k, &a) in corners.iter().enumerate() {
        let b = corners[(k + 1) % corners.len()];
        if let Some([s, e]) = camera.clip_segment(a, b) {
            if clipped.last() != Some(&s) {
                clipped.push(s);
            }
            clipped.push(e);
        }
    }
    if clipped.len() > 1 && clipped.first() == clipped.last() {
        clipped.pop();
    }
    let screen: Option<Vec<Pos2>> = clipped.iter().map(|&c| camera.project_camera(c)).collect();
    let Some(screen) = screen.filter(|s| s.len() >= 3) else {
        return;
    };
    let fill = polygon.color.gamma_multiply(POLYGON_FILL_OPACITY);
    let mut mesh = Mesh::default();
    for &p in &screen {
        mesh.colored_vertex(p, fill);
    }
    for k in 1..screen.len() as u32 - 1 {
        mesh.add_triangle(0, k, k + 1);
    }
    painter.add(Shape::mesh(mesh));
    painter.add(Shape::closed_line(screen, Stroke::new(1.0, polygon.color)));
}

fn paint_axes(painter: &egui::Painter, camera: &Camera, axis_mm: f32) {
    let font = FontId::proportional(12.0);
    for (k, (label, color)) in ["x", "y", "z"].into_iter().zip(AXIS_COLORS).enumerate() {
        let mut tip = [0.0; 3];
        tip[k] = axis_mm;
        paint_polyline(painter, camera, &[[0.0; 3], tip], Stroke::new(2.0, color));
        if let Some(at) = camera.project(tip) {
            painter.text(
                at + vec2(3.0, -3.0),
                Align2::LEFT_BOTTOM,
                label,
                font.clone(),
                color,
            );
        }
    }
}

fn paint_hover(
    ui: &Ui,
    painter: &egui::Painter,
    rect: Rect,
    pointer: Pos2,
    scene: &Scene3d<'_>,
    p: Projected,
) {
    let Some(layer) = scene.layers.get(p.layer as usize) else {
        return;
    };
    let Some(xyz) = layer.points_mm.get(p.index as usize) else {
        return;
    };
    let visuals = ui.visuals();
    painter.circle_stroke(
        p.pos,
        layer.half_size_px() + 3.0,
        Stroke::new(1.5, visuals.strong_text_color()),
    );
    let text = tr!(
        "{} #{}\nx {:.2} mm\ny {:.2} mm\nz {:.2} mm",
        layer.name,
        p.index,
        xyz[0],
        xyz[1],
        xyz[2]
    );
    let galley = painter.layout_no_wrap(text, FontId::monospace(12.0), visuals.strong_text_color());
    let pad = vec2(4.0, 3.0);
    let size = galley.size() + 2.0 * pad;
    // Right of and below the pointer, flipped to stay inside the widget.
    let mut min = pointer + vec2(14.0, 14.0);
    if min.x + size.x > rect.max.x {
        min.x = pointer.x - 14.0 - size.x;
    }
    if min.y + size.y > rect.max.y {
        min.y = pointer.y - 14.0 - size.y;
    }
    let frame = Rect::from_min_size(min, size);
    painter.rect_filled(frame, 3.0, visuals.window_fill.gamma_multiply(0.92));
    painter.rect_stroke(frame, 3.0, visuals.window_stroke, StrokeKind::Inside);
    painter.galley(min + pad, galley, visuals.strong_text_color());
}

fn paint_legend(ui: &Ui, painter: &egui::Painter, rect: Rect, scene: &Scene3d<'_>, axis_mm: f32) {
    let visuals = ui.visuals();
    let font = FontId::proportional(12.0);
    let background = painter.add(Shape::Noop);
    let swatch = 10.0;
    let mut y = rect.min.y + 8.0;
    let x = rect.min.x + 8.0;
    let mut used = Rect::NOTHING;
    for layer in scene.layers {
        let (text_color, tag) = if layer.visible {
            (visuals.text_color(), "")
        } else {
            (visuals.weak_text_color(), tr!(", hidden"))
        };
        let n = layer.points_mm.len();
        let samples = [0, n / 2, n.saturating_sub(1)];
        for (k, &i) in samples.iter().enumerate() {
            let r = Rect::from_min_size(pos2(x + k as f32 * swatch, y + 2.0), Vec2::splat(swatch));
            let c = layer.color_at(i);
            painter.rect_filled(
                r,
                0.0,
                if layer.visible {
                    c
                } else {
                    c.gamma_multiply(0.3)
                },
            );
            used |= r;
        }
        let text = tr!("{} ({n} points{tag})", layer.name);
        let at = pos2(x + 3.0 * swatch + 6.0, y);
        used |= painter.text(at, Align2::LEFT_TOP, text, font.clone(), text_color);
        y = used.max.y + 3.0;
    }
    let axes = tr!("axes: {axis_mm} mm");
    used |= painter.text(
        pos2(x, y),
        Align2::LEFT_TOP,
        axes,
        font.clone(),
        visuals.weak_text_color(),
    );
    if used.is_positive() {
        painter.set(
            background,
            Shape::rect_filled(
                used.expand(4.0),
                3.0,
                visuals.extreme_bg_color.gamma_multiply(0.8),
            ),
        );
    }
    let hint = tr!(
        "drag: orbit | right/shift-drag: pan | scroll: zoom | ctrl-drag: pick | double-click: reset"
    );
    painter.text(
        rect.left_bottom() + vec2(8.0, -6.0),
        Align2::LEFT_BOTTOM,
        hint,
        font,
        visuals.weak_text_color(),
    );
}

/// 1, 2 or 5 times a power of ten, near `x` (for x > 0; else 1).
fn nice_length(x: f32) -> f32 {
    if !(x.is_finite() && x > 0.0) {
        return 1.0;
    }
    let p = 10f32.powf(x.log10().floor());
    let m = x / p;
    let step = if m < 1.5 {
        1.0
    } else if m < 3.5 {
        2.0
    } else if m < 7.5 {
        5.0
    } else {
        10.0
    };
    step * p
}

fn finite_or(x: f32, fallback: f32) -> f32 {
    if x.is_finite() { x } else { fallback }
}

/// Wraps an angle into −π..π.
fn wrap_angle(a: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    if (-PI..=PI).contains(&a) {
        a
    } else {
        (a + PI).rem_euclid(TAU) - PI
    }
}

#[inline]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn norm(a: [f32; 3]) -> f32 {
    dot(a, a).sqrt()
}

fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + t * (b[0] - a[0]),
        a[1] + t * (b[1] - a[1]),
        a[2] + t * (b[2] - a[2]),
    ]
}

#[cfg(test)]
mod tests;
