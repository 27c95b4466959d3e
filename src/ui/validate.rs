//! The Validate panel (the paper's section 2.2): a scan of a known object (a box on a
//! table) assembled with a calibration, its planes found and coloured in a 3D view, every
//! pairwise angle and parallel-plane distance with its uncertainty, next to the nominal
//! values the user enters, and pass/fail against the user's tolerance. Ctrl-drag in the
//! view fits one more plane to the points picked.

use crate::i18n::tr;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use egui::{Color32, Ui};
use nalgebra::{Point3, Vector3};

use super::app::{FileDone, Level, Workbench};
use super::jobs::{JobSlot, Reporter};
use super::view3d::{CloudLayer, PolygonOverlay, Scene3d, View3d};
use super::widgets;
use crate::files;
use crate::model::{Calibration, Session};
use crate::solver::assemble::Placement;
use crate::solver::measure::{self, MeasureOptions, Measurement, PairMeasurement, RailCloud};
use crate::solver::planes::{PlaneFit, fit_plane};

/// At most this many points are drawn.
const MAX_DRAWN: usize = 200_000;

/// A measurement with the assembled cloud it was made on.
pub type MeasuredScan = (Measurement, Arc<Vec<Point3<f64>>>);

/// The calibration a validation uses.
#[derive(Debug, Clone)]
pub struct ValidationCalibration {
    /// Where it came from (a file, or "the workbench's solution").
    pub source: String,
    /// The calibration.
    pub calibration: Calibration,
}

/// The nominal value and result of one check.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Nominal {
    /// Nominal distance, mm (0 = not checked).
    pub distance_mm: f64,
    /// Nominal angle, degrees (None = not checked).
    pub angle_deg: Option<f64>,
}

/// The Validate panel's state.
#[derive(Default)]
pub struct ValidateState {
    /// The calibration to check.
    pub calibration: Option<ValidationCalibration>,
    /// The scan of the known object.
    pub session: Option<(PathBuf, Arc<Session>)>,
    /// Path fields.
    pub calib_path: String,
    /// Path fields.
    pub session_path: String,
    /// The measurement, with the cloud it was made on.
    pub result: Option<MeasuredScan>,
    /// Planes fitted to points picked in the view.
    pub picked: Vec<PlaneFit>,
    /// Nominal values per pair (a, b).
    pub nominal: BTreeMap<(usize, usize), Nominal>,
    /// Pass when |measured − nominal| is within this, mm.
    pub tolerance_mm: f64,
    /// Pass when |measured − nominal| is within this, degrees.
    pub tolerance_deg: f64,
    /// Planes to look for.
    pub max_planes: usize,
    pub(super) job: JobSlot<Result<MeasuredScan, String>>,
    /// The view.
    pub view: Option<View3d>,
    layers: Vec<CloudLayer>,
    polygons: Vec<PolygonOverlay>,
}

/// A check's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Within tolerance.
    Pass,
    /// Outside tolerance.
    Fail,
}

/// Compares a measured value with a nominal one.
#[must_use]
pub fn verdict(measured: f64, nominal: f64, tolerance: f64) -> Verdict {
    if (measured - nominal).abs() <= tolerance {
        Verdict::Pass
    } else {
        Verdict::Fail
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

impl ValidateState {
    /// Every plane: found, then picked.
    #[must_use]
    pub fn planes(&self) -> Vec<PlaneFit> {
        let mut v: Vec<PlaneFit> = self
            .result
            .as_ref()
            .map(|(m, _)| m.planes.clone())
            .unwrap_or_default();
        v.extend(self.picked.iter().cloned());
        v
    }

    /// Every pair, with the direction contribution for the found planes.
    #[must_use]
    pub fn pairs(&self) -> Vec<PairMeasurement> {
        let Some((m, _)) = &self.result else {
            return Vec::new();
        };
        let mut pairs = m.pairs.clone();
        let planes = self.planes();
        let found = m.planes.len();
        for j in found..planes.len() {
            for i in 0..j {
                pairs.push(measure::measure_pair(i, &planes[i], j, &planes[j]));
            }
        }
        pairs
    }

    fn rebuild_layers(&mut self) {
        self.layers.clear();
        self.polygons.clear();
        let Some((m, cloud)) = &self.result else {
            return;
        };
        let planes = self.planes();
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

impl Workbench {
    /// Uses the workbench's current solution as the calibration to validate.
    pub fn validate_with_current_solution(&mut self) {
        match self.analysis.best() {
            Some(run) => {
                self.validate.calibration = Some(ValidationCalibration {
                    source: tr!("the workbench's solution").into(),
                    calibration: run.calibration(),
                });
                self.say(Level::Info, tr!("validating the current solution"));
            }
            None => self.say(
                Level::Warning,
                tr!("no solution yet: solve a calibration session first"),
            ),
        }
    }

    /// Reads the calibration to validate from a file, on the file thread.
    pub fn validate_calibration_file(&mut self, path: &Path) {
        let path = path.to_path_buf();
        self.file_job(move || {
            let r = files::read_calibration(&path).map_err(|e| e.to_string());
            FileDone::ValidationCalibration(path, r)
        });
    }

    /// Takes in the calibration read for validation.
    pub(super) fn validation_calibration_read(
        &mut self,
        path: &Path,
        read: Result<crate::model::Calibration, String>,
    ) {
        match read {
            Ok(c) => {
                self.validate.calibration = Some(ValidationCalibration {
                    source: path.display().to_string(),
                    calibration: c,
                });
                self.say(
                    Level::Info,
                    tr!("calibration {} loaded for validation", path.display()),
                );
            }
            Err(e) => self.say(Level::Error, tr!("calibration not loaded: {e}")),
        }
    }

    /// Reads the scan of the known object from a file (it may omit the sphere radius), on
    /// the file thread.
    pub fn validate_session_file(&mut self, path: &Path) {
        let path = path.to_path_buf();
        self.file_job(move || {
            let r = files::read_session(&path)
                .map(|l| l.session)
                .map_err(|e| e.to_string());
            FileDone::ValidationSession(path, r)
        });
    }

    /// Takes in the scan read for validation.
    pub(super) fn validation_session_read(&mut self, path: &Path, read: Result<Session, String>) {
        match read {
            Ok(session) => {
                self.validate.session = Some((path.to_path_buf(), Arc::new(session)));
                self.validate.result = None;
                self.validate.picked.clear();
                self.say(
                    Level::Info,
                    tr!("validation scan {} loaded", path.display()),
                );
            }
            Err(e) => self.say(Level::Error, tr!("validation scan not loaded: {e}")),
        }
    }

    /// Measures the validation scan with the calibration on a worker thread.
    pub fn start_measure(&mut self) {
        let (Some(cal), Some((_, session))) = (&self.validate.calibration, &self.validate.session)
        else {
            self.say(
                Level::Warning,
                tr!("choose a calibration and a validation scan first"),
            );
            return;
        };
        let v = Vector3::from(cal.calibration.direction);
        // A swept validation scan is placed on its track with the calibration's offset.
        let time_offset = cal.calibration.time_offset;
        let opts = MeasureOptions {
            direction_sigma_deg: cal.calibration.direction_uncertainty_deg.max(0.0),
            planes: crate::pipeline::plane_options(
                session,
                self.settings.noise_mm,
                self.validate.max_planes.clamp(1, 20),
            ),
        };
        let session = Arc::clone(session);
        let job = self
            .validate
            .job
            .start(&self.jobs, "measure", move |_: &Reporter<()>, _| {
                let placement = Placement::with_calibration(&session, time_offset.as_ref())
                    .map_err(|e| e.to_string())?;
                let cloud =
                    RailCloud::from_session(&session, &placement).map_err(|e| e.to_string())?;
                let m = measure::measure_cloud(&cloud, &v, &opts).map_err(|e| e.to_string())?;
                Ok((m, Arc::new(cloud.assemble(&v))))
            });
        if let Err(e) = job {
            self.say(Level::Error, e);
        }
    }

    pub(super) fn poll_validate(&mut self) {
        let Some(result) = self.validate.job.poll() else {
            return;
        };
        match result.and_then(|r| r) {
            Ok((m, cloud)) => {
                self.say(
                    Level::Info,
                    tr!(
                        "measured: {} planes in {} returns",
                        m.planes.len(),
                        m.points
                    ),
                );
                self.validate.result = Some((m, cloud));
                self.validate.picked.clear();
                self.validate.rebuild_layers();
                if let Some(view) = self.validate.view.as_mut() {
                    let s = Scene3d {
                        layers: &self.validate.layers,
                        spheres: &[],
                        polygons: &self.validate.polygons,
                    };
                    view.reset(&s);
                }
            }
            Err(e) => self.say(Level::Error, tr!("measuring failed: {e}")),
        }
    }

    /// Fits a plane to points of the validation cloud (indices into it) and adds it.
    pub fn add_picked_plane(&mut self, indices: &[usize]) {
        let Some((_, cloud)) = &self.validate.result else {
            return;
        };
        let pts: Vec<Point3<f64>> = indices
            .iter()
            .filter_map(|&i| cloud.get(i).copied())
            .collect();
        match fit_plane(&pts) {
            Ok(p) => {
                let text = tr!(
                    "plane fitted to {} picked points: RMS {:.3} mm",
                    pts.len(),
                    p.rms_mm
                );
                self.validate.picked.push(p);
                self.validate.rebuild_layers();
                self.say(Level::Info, text);
            }
            Err(e) => self.say(Level::Warning, tr!("no plane from the picked points: {e}")),
        }
    }

    pub(super) fn validate_panel(&mut self, ui: &mut Ui) {
        if self.validate.tolerance_mm == 0.0 {
            self.validate.tolerance_mm = 0.5;
            self.validate.tolerance_deg = 0.5;
            self.validate.max_planes = 5;
        }
        ui.horizontal(|ui| {
            ui.label(tr!("calibration:"));
            match &self.validate.calibration {
                Some(c) => ui.label(format!(
                    "{} (v ± {:.4}°)",
                    c.source, c.calibration.direction_uncertainty_deg
                )),
                None => ui.label(tr!("none chosen")),
            };
            if ui
                .add_enabled(
                    self.analysis.best().is_some(),
                    egui::Button::new(tr!("Use current solution")),
                )
                .on_hover_text(tr!("Check the calibration solved in this workbench."))
                .clicked()
            {
                self.validate_with_current_solution();
            }
            widgets::text(
                ui,
                tr!("or file"),
                &mut self.validate.calib_path,
                260.0,
                tr!("A calibration JSON file."),
            );
            if ui.button(tr!("Load calibration")).clicked() {
                let p = PathBuf::from(self.validate.calib_path.trim());
                self.validate_calibration_file(&p);
            }
        });
        ui.horizontal(|ui| {
            ui.label(tr!("scan of the known object:"));
            match &self.validate.session {
                Some((p, s)) => ui.label(tr!("{} ({} stops)", p.display(), s.stops.len())),
                None => ui.label(tr!("none")),
            };
            let doc_path = self.doc.as_ref().and_then(|d| d.path.clone());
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
                self.validate_session_file(&p);
            }
            widgets::text(
                ui,
                tr!("or file"),
                &mut self.validate.session_path,
                260.0,
                tr!("A session file scanning a known object."),
            );
            if ui.button(tr!("Load scan")).clicked() {
                let p = PathBuf::from(self.validate.session_path.trim());
                self.validate_session_file(&p);
            }
        });
        ui.horizontal(|ui| {
            widgets::count(ui, tr!("planes"), &mut self.validate.max_planes, 1..=20, tr!("How many dominant planes to look for."));
            let busy = self.validate.job.is_running();
            if ui
                .add_enabled(!busy, egui::Button::new(tr!("Measure")))
                .on_hover_text(tr!("Assemble the scan with the calibration, find the planes, and measure every pair."))
                .clicked()
            {
                self.start_measure();
            }
            if busy {
                ui.spinner();
            }
            widgets::number(ui, tr!("tolerance"), &mut self.validate.tolerance_mm, " mm", 0.01, tr!("A distance passes within this of its nominal value."));
            widgets::number(ui, tr!("and"), &mut self.validate.tolerance_deg, "°", 0.01, tr!("An angle passes within this of its nominal value."));
        });
        if self.validate.result.is_none() {
            ui.label(tr!("Measure a scan of a box on a table (assets/box_validation.session.json is a sample) to see its planes, their angles and the box's height."));
            return;
        }
        ui.columns(2, |cols| {
            self.validate_tables(&mut cols[0]);
            self.validate_view(&mut cols[1]);
        });
    }

    fn validate_tables(&mut self, ui: &mut Ui) {
        let planes = self.validate.planes();
        let found = self
            .validate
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
        let pairs = self.validate.pairs();
        let (tol_mm, tol_deg) = (self.validate.tolerance_mm, self.validate.tolerance_deg);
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
                let mut nom = self.validate.nominal.get(&key).copied().unwrap_or_default();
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
                self.validate.nominal.insert(key, nom);
                ui.end_row();
            }
        });
    }

    fn validate_view(&mut self, ui: &mut Ui) {
        ui.label(tr!(
            "Ctrl-drag a box around points to fit one more plane to them."
        ));
        let view = self.validate.view.get_or_insert_with(View3d::new);
        let scene = Scene3d {
            layers: &self.validate.layers,
            spheres: &[],
            polygons: &self.validate.polygons,
        };
        let resp = view.show(ui, &scene);
        if let Some(picked) = resp.picked {
            let idx: Vec<usize> = picked
                .iter()
                .filter(|(l, _)| *l == 0)
                .map(|(_, i)| *i)
                .collect();
            // The drawn layer is thinned: map back to cloud indices.
            let n = self.validate.result.as_ref().map_or(0, |(_, c)| c.len());
            let stride = n.div_ceil(MAX_DRAWN).max(1);
            let idx: Vec<usize> = idx.into_iter().map(|i| i * stride).collect();
            if idx.len() >= 3 {
                self.add_picked_plane(&idx);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verdicts_compare_with_the_tolerance() {
        assert_eq!(verdict(219.9, 220.0, 0.2), Verdict::Pass);
        assert_eq!(verdict(219.7, 220.0, 0.2), Verdict::Fail);
    }
}
