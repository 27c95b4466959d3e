//! The 3D view panel: the session assembled into one cloud with the calibrated v (or the
//! naive v = (0,0,1), to see the difference), the sphere points coloured by residual, and
//! the fitted sphere. Orbit, pan, zoom and reset are the [`View3d`] widget's; the view
//! frames the fitted sphere by default ([`super::framing`]), everything on "Fit all".

use crate::i18n::tr;
use egui::{Color32, Ui};
use nalgebra::Vector3;

use super::colormap;
use super::document::point_residuals;
use super::framing::{self, BALL_FRAME_RADII, Framing};
use super::panel::{Action, Event, Panel, PanelCtx, PanelId};
use super::view3d::{CloudLayer, Scene3d, SphereOverlay, View3d};
use crate::solver::assemble::{
    Placement, assemble, assemble_placed, placed_returns, to_frame0, travel_on_track,
};

/// At most this many scene points are drawn (evenly thinned beyond it).
pub const MAX_SCENE_POINTS: usize = 200_000;

/// The 3D panel's state: the camera and the cloud built for the current data.
pub struct SceneView {
    /// The camera.
    pub view: View3d,
    /// The layers drawn.
    pub layers: Vec<CloudLayer>,
    /// The fitted sphere.
    pub spheres: Vec<SphereOverlay>,
    /// Whether `layers` is up to date.
    pub built: bool,
    /// Assemble with v = (0,0,1) instead of the solution's v.
    pub naive: bool,
    /// What the camera frames.
    pub framing: Framing,
    /// The fitted sphere's centre and radius, mm, when there is a solution.
    pub ball_mm: Option<([f32; 3], f32)>,
    /// The camera frames again at the next draw (the scene was rebuilt, or a framing
    /// button was clicked).
    pub reframe: bool,
}

impl Default for SceneView {
    fn default() -> Self {
        Self::new()
    }
}

impl SceneView {
    /// The panel's id.
    pub const ID: PanelId = PanelId("view3d");

    /// An empty view.
    #[must_use]
    pub fn new() -> Self {
        Self {
            view: View3d::new(),
            layers: Vec::new(),
            spheres: Vec::new(),
            built: false,
            naive: false,
            framing: Framing::Ball,
            ball_mm: None,
            reframe: true,
        }
    }

    /// The data changed: rebuild the cloud when next shown.
    pub fn invalidate(&mut self) {
        self.built = false;
    }

    /// Points drawn in all layers.
    #[must_use]
    pub fn point_count(&self) -> usize {
        self.layers.iter().map(|l| l.points_mm.len()).sum()
    }
}

/// The session assembled with `v`. A continuous session places each return on its track
/// at t + τ (`offset_s`: the solve's offset, 0 before one); with more than
/// [`MAX_SCENE_POINTS`] returns it keeps every k-th revolution only (neighbouring
/// revolutions of a sweep overlap), so that a long sweep is assembled in the time of the
/// points drawn rather than of all its returns.
fn assemble_thinned(
    session: &crate::model::Session,
    v: &Vector3<f64>,
    offset_s: f64,
) -> Vec<crate::solver::assemble::AssembledPoint> {
    let stops = &session.stops;
    let Ok(placement @ Placement::Track { .. }) = Placement::for_session(session, offset_s) else {
        return assemble(stops, v);
    };
    let returns: usize = stops
        .iter()
        .flat_map(|s| &s.scans)
        .map(|scan| scan.range_mm.len())
        .sum();
    let every = returns.div_ceil(MAX_SCENE_POINTS).max(1);
    // Stop 0 is always kept: it defines rail_mm[0].
    let kept: Vec<crate::model::Stop> = stops.iter().step_by(every).cloned().collect();
    // Reading checked the track and the times; a session built in memory that breaks
    // them is drawn at its stops rather than not at all.
    match placed_returns(&kept, &placement) {
        Ok(placed) => assemble_placed(&placed, v),
        Err(_) => assemble(&kept, v),
    }
}

/// Each found sphere return's travel: its stop's for stop-and-go, on the track at its own
/// time + τ for a sweep.
fn sphere_travels(
    session: &crate::model::Session,
    d: &crate::solver::sphere_find::StopDetection,
    offset_s: f64,
) -> Vec<f64> {
    let track = match Placement::for_session(session, offset_s) {
        Ok(Placement::Track { track, .. }) => track,
        _ => return vec![d.travel_mm; d.points_mm.len()],
    };
    let base = session.stops.first().map_or(0.0, |s| s.rail_mm);
    let scans = session.stops.get(d.stop_index).map(|s| s.scans.as_slice());
    d.returns
        .iter()
        .map(|&(scan, ret)| {
            scans
                .and_then(|sc| sc.get(scan))
                .and_then(|sc| sc.t_s.as_ref()?.get(ret).copied())
                .and_then(|t| travel_on_track(track, t, offset_s, base))
                .map_or(d.travel_mm, |x| x.travel_mm)
        })
        .collect()
}

impl SceneView {
    /// Builds the 3D layers from the document and the best solution.
    pub fn build_scene(&mut self, ctx: &PanelCtx<'_>) {
        let scene = self;
        scene.layers.clear();
        scene.spheres.clear();
        scene.built = true;
        scene.ball_mm = None;
        // A new scene is framed anew, unless the user has moved the camera.
        scene.reframe |= scene.framing != Framing::Free;
        let Some(doc) = ctx.doc else {
            return;
        };
        let run = ctx.analysis.best();
        let v = match (scene.naive, run) {
            (false, Some(r)) => r.solution.direction,
            _ => Vector3::new(0.0, 0.0, 1.0),
        };
        let offset_s = run.and_then(|r| r.time_offset).map_or(0.0, |t| t.offset_s);
        let all = assemble_thinned(&doc.session, &v, offset_s);
        let stride = all.len().div_ceil(MAX_SCENE_POINTS).max(1);
        let (ymin, ymax) = all
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p.position_mm.y), b.max(p.position_mm.y))
            });
        let span = (ymax - ymin).max(1.0);
        let mut pts = Vec::with_capacity(all.len() / stride + 1);
        let mut colors = Vec::with_capacity(all.len() / stride + 1);
        for p in all.iter().step_by(stride) {
            let q = p.position_mm;
            pts.push([q.x as f32, q.y as f32, q.z as f32]);
            let t = ((q.y - ymin) / span) as f32;
            colors.push(colormap::viridis(0.15 + 0.7 * t).gamma_multiply(0.8));
        }
        scene.layers.push(CloudLayer {
            name: tr!("scene ({} of {} returns)", pts.len(), all.len()),
            points_mm: pts,
            colors,
            point_size: 1.5,
            visible: true,
        });
        if let (Some(det), Some(r)) = (ctx.analysis.detection.as_ref(), run) {
            let lim = (3.0 * ctx.settings.noise_mm).max(1e-3);
            let mut sp = Vec::new();
            let mut sc = Vec::new();
            for d in &det.stops {
                let travels = sphere_travels(&doc.session, d, offset_s);
                for (p, travel) in d.points_mm.iter().zip(travels) {
                    let e = point_residuals(&r.solution, std::slice::from_ref(p), travel)
                        .first()
                        .copied()
                        .unwrap_or(0.0);
                    let q = to_frame0(p, travel, &v);
                    sp.push([q.x as f32, q.y as f32, q.z as f32]);
                    sc.push(colormap::diverging((e / lim) as f32));
                }
            }
            scene.layers.push(CloudLayer {
                name: tr!("sphere points by residual (±{lim:.1} mm)"),
                points_mm: sp,
                colors: sc,
                point_size: 3.0,
                visible: true,
            });
            let c = r.solution.sphere_center_mm;
            // The fitted centre is where the ball is in the cloud assembled with the fitted
            // v; the naive cloud puts it elsewhere, so that one is framed whole.
            if !scene.naive {
                scene.ball_mm = Some((
                    [c.x as f32, c.y as f32, c.z as f32],
                    r.solution.sphere_radius_mm as f32,
                ));
                scene.spheres.push(SphereOverlay {
                    center_mm: [c.x as f32, c.y as f32, c.z as f32],
                    radius_mm: r.solution.sphere_radius_mm as f32,
                    color: Color32::from_rgb(255, 160, 40),
                });
            }
        }
    }
}

impl Panel for SceneView {
    fn id(&self) -> PanelId {
        Self::ID
    }

    fn title(&self) -> &'static str {
        tr!("3D view")
    }

    /// Whatever happened, the cloud is rebuilt when next shown.
    fn on_event(&mut self, _event: Event) {
        self.invalidate();
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, _actions: &mut Vec<Action>) {
        if ctx.doc.is_none() {
            ui.label(tr!("No session: open or capture one first."));
            return;
        }
        if !self.built {
            self.build_scene(ctx);
        }
        let mut rebuild = false;
        ui.horizontal(|ui| {
            let has_solution = ctx.analysis.best().is_some();
            let mut naive = self.naive;
            ui.add_enabled_ui(has_solution, |ui| {
                ui.radio_value(&mut naive, false, tr!("calibrated v"))
                    .on_hover_text(tr!("Stack the scans along the solved rail direction."));
                ui.radio_value(&mut naive, true, tr!("naive v = (0, 0, 1)"))
                    .on_hover_text(tr!("Stack them as if the rail were perpendicular to the scan plane: the distortion the calibration removes."));
            });
            if naive != self.naive {
                self.naive = naive;
                rebuild = true;
            }
            for l in &mut self.layers {
                ui.checkbox(&mut l.visible, l.name.clone());
            }
            ui.separator();
            if framing::framing_buttons_ui(ui, &mut self.framing, self.ball_mm.is_some()) {
                self.reframe = true;
            }
        });
        ui.label(tr!("Drag to orbit, right-drag or shift-drag to pan, scroll to zoom."))
            .on_hover_text(tr!("Colours: the scene by height; the sphere points blue (inside) to red (outside) by residual."));
        if rebuild {
            self.build_scene(ctx);
        }
        let scene = self;
        let s3 = Scene3d {
            layers: &scene.layers,
            spheres: &scene.spheres,
            polygons: &[],
        };
        if std::mem::take(&mut scene.reframe) {
            match (scene.framing, scene.ball_mm) {
                (Framing::Ball, Some((centre, radius))) => {
                    scene.view.reset(&s3);
                    scene
                        .view
                        .frame_sphere(centre, BALL_FRAME_RADII as f32 * radius);
                }
                (Framing::Free, _) => {}
                _ => scene.view.reset(&s3),
            }
        }
        let shown = scene.view.show(ui, &s3).response;
        if shown.double_clicked() {
            // The widget itself frames everything.
            scene.framing = Framing::All;
        } else if framing::user_moved(ui, &shown, true) {
            scene.framing = Framing::Free;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::continuous::{continuous_scenario, try_simulate_continuous};

    #[test]
    fn a_sweep_is_drawn_with_every_return_on_its_track_at_t_plus_tau() {
        let cfg = continuous_scenario("continuous").expect("scenario");
        let (session, _) = try_simulate_continuous(&cfg, 1).expect("simulated");
        let v = Vector3::from(cfg.base.direction).normalize();
        let tau = 0.02;
        let drawn = assemble_thinned(&session, &v, tau);
        let placement = Placement::for_session(&session, tau).expect("a track");
        let all = placed_returns(&session.stops, &placement).expect("placed");
        let every = all.len().div_ceil(MAX_SCENE_POINTS).max(1);
        assert_eq!(every, 1, "the sample fits without thinning");
        let want = assemble_placed(&all, &v);
        assert_eq!(drawn.len(), want.len());
        assert!(drawn.iter().zip(&want).all(|(a, b)| a == b));
        // Not where the stops alone would put them (each revolution at its first return).
        let at_stops = assemble(&session.stops, &v);
        let moved = drawn
            .iter()
            .zip(&at_stops)
            .map(|(a, b)| (a.position_mm - b.position_mm).norm())
            .fold(0.0, f64::max);
        assert!(moved > 0.5, "{moved} mm");
    }
}
