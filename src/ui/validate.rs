//! The Validate panel (the paper's section 2.2): a scan of a known object (a box on a
//! table) assembled with a calibration, its planes found and coloured in a 3D view, every
//! pairwise angle and parallel-plane distance with its uncertainty, next to the nominal
//! values the user enters, and pass/fail against the user's tolerance. Ctrl-drag in the
//! view fits one more plane to the points picked. The validation itself is
//! [`Validation`], shared with the report; this panel draws it and asks for its changes.

use crate::i18n::tr;
use std::path::PathBuf;

use egui::{Color32, Ui};
use nalgebra::Vector3;

use super::panel::{Action, Panel, PanelCtx, PanelId};
use super::validation::{Validation, Verdict, verdict};
use super::view3d::{CloudLayer, PolygonOverlay, Scene3d, View3d};
use super::widgets;
use crate::solver::planes::PlaneFit;

/// At most this many points are drawn.
const MAX_DRAWN: usize = 200_000;

/// The Validate panel: the paths typed, the planes to look for, and the view.
pub struct ValidatePanel {
    /// Path fields.
    pub calib_path: String,
    /// Path fields.
    pub session_path: String,
    /// Planes to look for.
    pub max_planes: usize,
    /// The view.
    pub view: Option<View3d>,
    layers: Vec<CloudLayer>,
    polygons: Vec<PolygonOverlay>,
    /// The validation's revision the layers were drawn from.
    drawn: u64,
    /// The measurements the view has been framed on.
    framed: u64,
}

impl Default for ValidatePanel {
    fn default() -> Self {
        Self {
            calib_path: String::new(),
            session_path: String::new(),
            max_planes: 5,
            view: None,
            layers: Vec::new(),
            polygons: Vec::new(),
            drawn: 0,
            framed: 0,
        }
    }
}

/// Distinct colours for planes.
fn plane_color(i: usize) -> Color32 {
    const C: [Color32; 8] = [
        Color32::from_rgb(230, 80, 60),
        Color32::from_rgb(60, 160, 230),
        Color32::from_rgb(90, 200, 90),
        Color32::from_rgb(240, 190, 40),
        Color32::from_rgb(190, 90, 220),
        Color32::from_rgb(40, 200, 190),
        Color32::from_rgb(240, 130, 190),
        Color32::from_rgb(160, 120, 60),
    ];
    C[i % C.len()]
}

/// A rectangle on the plane spanning ±2 spreads of its inliers, for drawing.
fn plane_patch(p: &PlaneFit) -> Vec<[f32; 3]> {
    let [e1, e2] = p.covariance.tangent_basis;
    let (s1, s2) = (2.0 * p.spread_mm[0], 2.0 * p.spread_mm[1]);
    let c = p.centroid_mm.coords;
    [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        .iter()
        .map(|(a, b)| {
            let q: Vector3<f64> = c + e1 * (a * s1) + e2 * (b * s2);
            [q.x as f32, q.y as f32, q.z as f32]
        })
        .collect()
}

impl ValidatePanel {
    /// The panel's id.
    pub const ID: PanelId = PanelId("validate");

    fn rebuild_layers(&mut self, validation: &Validation) {
        self.layers.clear();
        self.polygons.clear();
        let Some((m, cloud)) = &validation.result else {
            return;
        };
        let planes = validation.planes();
        let mut owner = vec![usize::MAX; cloud.len()];
        for (i, p) in m.planes.iter().enumerate() {
            for &k in &p.inliers {
                if let Some(o) = owner.get_mut(k) {
                    *o = i;
                }
            }
        }
        let stride = cloud.len().div_ceil(MAX_DRAWN).max(1);
        let mut pts = Vec::new();
        let mut cols = Vec::new();
        for (k, q) in cloud.iter().enumerate().step_by(stride) {
            pts.push([q.x as f32, q.y as f32, q.z as f32]);
            cols.push(match owner[k] {
                usize::MAX => Color32::from_gray(110),
                i => plane_color(i),
            });
        }
        self.layers.push(CloudLayer::new(
            tr!("validation scan ({} returns; planes coloured)", cloud.len()),
            pts,
            cols,
        ));
        for (i, p) in planes.iter().enumerate() {
            self.polygons.push(PolygonOverlay {
                corners_mm: plane_patch(p),
                color: plane_color(i).gamma_multiply(0.35),
            });
        }
    }
}

impl Panel for ValidatePanel {
    fn id(&self) -> PanelId {
        Self::ID
    }

    fn title(&self) -> &'static str {
        tr!("Validate")
    }

    /// Redraws the planes when they changed, and frames a new measurement.
    fn poll(&mut self, ctx: &PanelCtx<'_>, _actions: &mut Vec<Action>) {
        let validation = ctx.validation;
        if validation.revision == self.drawn {
            return;
        }
        self.drawn = validation.revision;
        self.rebuild_layers(validation);
        if validation.measurements != self.framed {
            self.framed = validation.measurements;
            if let Some(view) = self.view.as_mut() {
                let s = Scene3d {
                    layers: &self.layers,
                    spheres: &[],
                    polygons: &self.polygons,
                };
                view.reset(&s);
            }
        }
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        let validation = ctx.validation;
        ui.horizontal(|ui| {
            ui.label(tr!("calibration:"));
            match &validation.calibration {
                Some(c) => ui.label(format!(
                    "{} (v ± {:.4}°)",
                    c.source, c.calibration.direction_uncertainty_deg
                )),
                None => ui.label(tr!("none chosen")),
            };
            if ui
                .add_enabled(
                    ctx.analysis.best().is_some(),
                    egui::Button::new(tr!("Use current solution")),
                )
                .on_hover_text(tr!("Check the calibration solved in this workbench."))
                .clicked()
            {
                actions.push(Action::ValidateSolution);
            }
            widgets::text(
                ui,
                tr!("or file"),
                &mut self.calib_path,
                260.0,
                tr!("A calibration JSON file."),
            );
            if ui.button(tr!("Load calibration")).clicked() {
                let p = PathBuf::from(self.calib_path.trim());
                actions.push(Action::ReadValidationCalibration(p));
            }
        });
        ui.horizontal(|ui| {
            ui.label(tr!("scan of the known object:"));
            match &validation.session {
                Some((p, s)) => ui.label(tr!("{} ({} stops)", p.display(), s.stops.len())),
                None => ui.label(tr!("none")),
            };
            let doc_path = ctx.doc.and_then(|d| d.path.clone());
            if ui
                .add_enabled(
                    doc_path.is_some(),
                    egui::Button::new(tr!("Use the open session")),
                )
                .on_hover_text(tr!(
                    "Validate on the session open in the workbench (e.g. a box just captured)."
                ))
                .clicked()
                && let Some(p) = doc_path
            {
                actions.push(Action::ReadValidationScan(p));
            }
            widgets::text(
                ui,
                tr!("or file"),
                &mut self.session_path,
                260.0,
                tr!("A session file scanning a known object."),
            );
            if ui.button(tr!("Load scan")).clicked() {
                let p = PathBuf::from(self.session_path.trim());
                actions.push(Action::ReadValidationScan(p));
            }
        });
        ui.horizontal(|ui| {
            widgets::count(ui, tr!("planes"), &mut self.max_planes, 1..=20, tr!("How many dominant planes to look for."));
            let busy = ctx.work.measuring;
            if ui
                .add_enabled(!busy, egui::Button::new(tr!("Measure")))
                .on_hover_text(tr!("Assemble the scan with the calibration, find the planes, and measure every pair."))
                .clicked()
            {
                actions.push(Action::Measure { max_planes: self.max_planes });
            }
            if busy {
                ui.spinner();
            }
            let (mut mm, mut deg) = (validation.tolerance_mm, validation.tolerance_deg);
            widgets::number(ui, tr!("tolerance"), &mut mm, " mm", 0.01, tr!("A distance passes within this of its nominal value."));
            widgets::number(ui, tr!("and"), &mut deg, "°", 0.01, tr!("An angle passes within this of its nominal value."));
            if (mm, deg) != (validation.tolerance_mm, validation.tolerance_deg) {
                actions.push(Action::SetTolerances { mm, deg });
            }
        });
        if validation.result.is_none() {
            ui.label(tr!("Measure a scan of a box on a table (assets/box_validation.session.json is a sample) to see its planes, their angles and the box's height."));
            return;
        }
        ui.columns(2, |cols| {
            validate_tables(&mut cols[0], validation, actions);
            self.validate_view(&mut cols[1], validation, actions);
        });
    }
}

/// The planes and the pairs, with the nominal values to enter and the verdicts.
fn validate_tables(ui: &mut Ui, validation: &Validation, actions: &mut Vec<Action>) {
    let planes = validation.planes();
    let found = validation
        .result
        .as_ref()
        .map_or(0, |(m, _)| m.planes.len());
    ui.strong(tr!("Planes")).on_hover_text(tr!(
        "n·p = d in the frame of stop 0; normals point out of the side the lidar saw."
    ));
    egui::Grid::new("planes").striped(true).show(ui, |ui| {
        for h in [
            "#",
            tr!("normal"),
            tr!("d mm"),
            tr!("inliers"),
            tr!("RMS mm"),
            tr!("σ normal °"),
        ] {
            ui.strong(h);
        }
        ui.end_row();
        for (i, p) in planes.iter().enumerate() {
            let tag = if i >= found { tr!(" (picked)") } else { "" };
            ui.colored_label(plane_color(i), format!("{i}{tag}"));
            ui.monospace(widgets::vec3(&[p.normal.x, p.normal.y, p.normal.z], 4));
            ui.monospace(format!("{:.2}", p.offset_mm));
            ui.monospace(format!("{}", p.inliers.len()));
            ui.monospace(format!("{:.3}", p.rms_mm));
            ui.monospace(format!("{:.4}", p.covariance.normal_sigma_deg()));
            ui.end_row();
        }
    });
    ui.add_space(6.0);
    ui.strong(tr!("Pairs")).on_hover_text(tr!("Angle between the normals (90° for adjacent box faces, 0° for table and top); distance for near-parallel planes; ± the 1σ from the plane fits and from v's cone combined. Enter nominal values to check them."));
    let pairs = validation.pairs();
    let (tol_mm, tol_deg) = (validation.tolerance_mm, validation.tolerance_deg);
    egui::Grid::new("pairs").striped(true).show(ui, |ui| {
        for h in [
            tr!("pair"),
            tr!("angle °"),
            tr!("nominal °"),
            tr!("distance mm"),
            tr!("nominal mm"),
            tr!("verdict"),
        ] {
            ui.strong(h);
        }
        ui.end_row();
        for p in &pairs {
            let key = (p.a, p.b);
            let was = validation.nominal.get(&key).copied().unwrap_or_default();
            let mut nom = was;
            ui.label(format!("{}–{}", p.a, p.b));
            ui.monospace(format!(
                "{:.3} ± {:.3}",
                p.angle_deg,
                p.angle_sigma_deg.total()
            ));
            let mut ang = nom.angle_deg.unwrap_or(f64::NAN);
            let mut ang_text = if ang.is_finite() {
                format!("{ang}")
            } else {
                String::new()
            };
            if ui
                .add(egui::TextEdit::singleline(&mut ang_text).desired_width(50.0))
                .on_hover_text(tr!("nominal angle of pair {}–{}", p.a, p.b))
                .changed()
            {
                ang = ang_text.trim().parse().unwrap_or(f64::NAN);
                nom.angle_deg = ang.is_finite().then_some(ang);
            }
            match (p.distance_mm, p.distance_sigma_mm) {
                (Some(d), Some(s)) => ui.monospace(format!("{d:.3} ± {:.3}", s.total())),
                _ => ui.monospace("–"),
            };
            let mut dist_text = if nom.distance_mm > 0.0 {
                format!("{}", nom.distance_mm)
            } else {
                String::new()
            };
            if ui
                .add_enabled(
                    p.distance_mm.is_some(),
                    egui::TextEdit::singleline(&mut dist_text).desired_width(60.0),
                )
                .on_hover_text(tr!("nominal distance of pair {}–{}", p.a, p.b))
                .changed()
            {
                nom.distance_mm = dist_text.trim().parse().unwrap_or(0.0);
            }
            let mut verdicts = Vec::new();
            if let Some(a) = nom.angle_deg {
                verdicts.push(verdict(p.angle_deg, a, tol_deg));
            }
            if let (Some(d), true) = (p.distance_mm, nom.distance_mm > 0.0) {
                verdicts.push(verdict(d, nom.distance_mm, tol_mm));
            }
            if verdicts.is_empty() {
                ui.label("");
            } else if verdicts.iter().all(|v| *v == Verdict::Pass) {
                ui.colored_label(Color32::from_rgb(80, 200, 80), tr!("PASS"));
            } else {
                ui.colored_label(ui.visuals().error_fg_color, tr!("FAIL"));
            }
            if nom != was {
                actions.push(Action::SetNominal(key, nom));
            }
            ui.end_row();
        }
    });
}

impl ValidatePanel {
    fn validate_view(&mut self, ui: &mut Ui, validation: &Validation, actions: &mut Vec<Action>) {
        ui.label(tr!(
            "Ctrl-drag a box around points to fit one more plane to them."
        ));
        let view = self.view.get_or_insert_with(View3d::new);
        let scene = Scene3d {
            layers: &self.layers,
            spheres: &[],
            polygons: &self.polygons,
        };
        let resp = view.show(ui, &scene);
        if let Some(picked) = resp.picked {
            let idx: Vec<usize> = picked
                .iter()
                .filter(|(l, _)| *l == 0)
                .map(|(_, i)| *i)
                .collect();
            // The drawn layer is thinned: map back to cloud indices.
            let n = validation.result.as_ref().map_or(0, |(_, c)| c.len());
            let stride = n.div_ceil(MAX_DRAWN).max(1);
            let idx: Vec<usize> = idx.into_iter().map(|i| i * stride).collect();
            if idx.len() >= 3 {
                actions.push(Action::PickPlane(idx));
            }
        }
    }
}
