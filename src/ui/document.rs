//! The session open in the workbench and what has been worked out from it: the sphere
//! found in each stop, which stops are included, the solutions. Plain data, no egui, so
//! the file actions and figures are testable without a window.

use crate::i18n::tr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::{Point2, Vector3};

use crate::files::ply::write_ply;
use crate::files::{self, FileError};
use crate::model::{Calibration, IterationRecord, Session};
use crate::solver::Solution;
use crate::solver::assemble::plane_returns;
use crate::solver::diagnostics::Diagnostics;
use crate::solver::sphere_find::SphereDetection;

/// The session being worked on.
#[derive(Debug, Clone)]
pub struct Document {
    /// The session (shared with worker threads without copying).
    pub session: Arc<Session>,
    /// The file it came from or was last saved to.
    pub path: Option<PathBuf>,
    /// Non-fatal notes from reading it.
    pub warnings: Vec<String>,
    /// Changed since it was opened or saved (e.g. captured here and not yet saved).
    pub dirty: bool,
    /// Per stop: used in the solve (the Stops panel's checkboxes).
    pub included: Vec<bool>,
}

impl Document {
    /// A document for a session just read or captured.
    #[must_use]
    pub fn new(session: Session, path: Option<PathBuf>, warnings: Vec<String>) -> Self {
        let included = vec![true; session.stops.len()];
        Self {
            session: Arc::new(session),
            path,
            warnings,
            dirty: false,
            included,
        }
    }

    /// Reads a session file.
    ///
    /// # Errors
    /// As [`files::read_session`]: the message names the file and the JSON path.
    pub fn open(path: &Path) -> Result<Self, FileError> {
        let loaded = files::read_session(path)?;
        Ok(Self::new(
            loaded.session,
            Some(path.to_path_buf()),
            loaded.warnings,
        ))
    }

    /// Writes the session to `path` (atomically) and makes it the document's file.
    ///
    /// # Errors
    /// As [`files::write_session`].
    pub fn save_to(&mut self, path: &Path) -> Result<(), FileError> {
        files::write_session(path, &self.session)?;
        self.path = Some(path.to_path_buf());
        self.dirty = false;
        Ok(())
    }

    /// The name shown in the title bar and status line.
    #[must_use]
    pub fn title(&self) -> String {
        self.path.as_ref().map_or_else(
            || tr!("unsaved session").to_owned(),
            |p| p.display().to_string(),
        )
    }

    /// Keeps `included` as long as the stops (new stops are included).
    pub fn sync_included(&mut self) {
        self.included.resize(self.session.stops.len(), true);
    }

    /// How many stops are included.
    #[must_use]
    pub fn included_count(&self) -> usize {
        self.included.iter().filter(|i| **i).count()
    }
}

/// One solver's run: the solution and the error curve seen while it ran.
#[derive(Debug, Clone)]
pub struct SolveRun {
    /// The solution.
    pub solution: Solution,
    /// E_m and v_m of every iteration (the paper's Fig. 4).
    pub curve: Vec<IterationRecord>,
    /// Wall time of the solve, s.
    pub elapsed_s: f64,
    /// The stops it used (indices into the session).
    pub stops_used: Vec<usize>,
    /// The lidar-rail time offset of a continuous session's solve; `None` for stop-and-go.
    pub time_offset: Option<crate::model::TimeOffset>,
}

impl SolveRun {
    /// The calibration document of this run.
    #[must_use]
    pub fn calibration(&self) -> Calibration {
        Calibration {
            time_offset: self.time_offset,
            ..self.solution.to_calibration()
        }
    }
}

/// What the workbench has worked out from the document.
#[derive(Debug, Clone, Default)]
pub struct Analysis {
    /// The sphere in every stop.
    pub detection: Option<SphereDetection>,
    /// The sphere radius the detection used, mm.
    pub radius_mm: Option<f64>,
    /// Why the sphere could not be found, if it could not.
    pub find_error: Option<String>,
    /// The joint method's run.
    pub joint: Option<SolveRun>,
    /// The paper method's run.
    pub paper: Option<SolveRun>,
    /// Why the last solve failed, if it did.
    pub solve_error: Option<String>,
    /// The diagnostics of the joint solution (the Solve panel and the report show them).
    pub diagnostics: Option<Diagnostics>,
    /// Why the diagnostics' thread died, if it did.
    pub diagnostics_error: Option<String>,
}

impl Analysis {
    /// The run whose calibration is exported and drawn: the joint one when there is one.
    #[must_use]
    pub fn best(&self) -> Option<&SolveRun> {
        self.joint.as_ref().or(self.paper.as_ref())
    }

    /// Forgets the solutions (the data or the included stops changed).
    pub fn clear_solutions(&mut self) {
        self.joint = None;
        self.paper = None;
        self.solve_error = None;
        // The diagnostics judged the solution being dropped: never show them beside another.
        self.diagnostics = None;
        self.diagnostics_error = None;
    }

    /// The sphere search failed with `error`: nothing is found, and the solutions (of
    /// points this search no longer finds) go with it.
    pub fn find_failed(&mut self, error: String) {
        self.detection = None;
        self.clear_solutions();
        self.find_error = Some(error);
    }
}

/// A stop's raw returns in its lidar plane, mm (every valid return of every revolution),
/// each with its (scan index, return index), the key of [`SphereDetection`]'s `returns`.
#[must_use]
pub fn stop_returns(session: &Session, stop: usize) -> Vec<((usize, usize), Point2<f64>)> {
    let Some(s) = session.stops.get(stop) else {
        return Vec::new();
    };
    s.scans
        .iter()
        .enumerate()
        .flat_map(|(j, scan)| plane_returns(scan).map(move |(i, p, _)| ((j, i), p)))
        .collect()
}

/// Per-point residuals (mm, signed: + outside the sphere) of a stop's sphere points under
/// the solution.
#[must_use]
pub fn point_residuals(solution: &Solution, points: &[Point2<f64>], travel_mm: f64) -> Vec<f64> {
    let model = solution.model();
    points
        .iter()
        .map(|p| model.residual_mm(p, travel_mm))
        .collect()
}

/// Writes the whole session assembled with `direction` as a PLY cloud.
///
/// # Errors
/// As [`files::write_ply`].
/// A cloud file the workbench writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CloudFile {
    /// Binary PLY, mm, with intensity.
    Ply,
    /// Binary PCD, mm, with intensity (PCL, Open3D).
    Pcd,
    /// One ROS 2 sensor_msgs/msg/PointCloud2 in an MCAP file, metres, frame `railcal_stop0`, on
    /// `/railcal/cloud` (RViz, Foxglove), as `railcal assemble --format mcap`.
    Mcap,
}

/// Writes every return, assembled with `direction` (and a sweep's `time_offset`), as a
/// cloud; the number of points.
///
/// # Errors
/// A sweep whose returns cannot be placed, or the file could not be written.
pub fn export_cloud(
    path: &Path,
    session: &Session,
    direction: &Vector3<f64>,
    time_offset: Option<&crate::model::TimeOffset>,
    format: CloudFile,
) -> Result<usize, String> {
    let points = crate::pipeline::assembled_cloud(session, direction, time_offset)
        .map_err(|e| e.to_string())?;
    let written = match format {
        CloudFile::Ply => write_ply(path, &points, true),
        CloudFile::Pcd => crate::files::pcd::write_pcd(
            path,
            &points,
            crate::files::pcd::PcdEncoding::Binary,
            crate::files::pcd::LengthUnit::Millimetres,
        ),
        CloudFile::Mcap => crate::files::ros::pointcloud::write_point_cloud_mcap(
            path,
            &points,
            "/railcal/cloud",
            "railcal_stop0",
            crate::files::ros::msgs::Time::from_nanos(
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(0)),
            ),
        ),
    };
    written.map_err(|e| e.to_string())?;
    Ok(points.len())
}

/// Plain-language warnings when the data cannot support the result.
#[must_use]
pub fn support_warnings(
    run: &SolveRun,
    detection: Option<&SphereDetection>,
    noise_mm: f64,
) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let s = &run.solution;
    if s.stops_used < 5 {
        out.push(tr!("only {} stops carry the sphere: at least 5, spread across the ball, are needed for a trustworthy v",
            s.stops_used
        ));
    }
    if s.rms_residual_mm > 3.0 * noise_mm {
        out.push(tr!("large residuals: RMS {:.2} mm is more than 3× the lidar noise ({noise_mm:.2} mm); check for clutter on the ball, a wrong radius or a moving rail",
            s.rms_residual_mm
        ));
    }
    let h: Vec<f64> = s.stops.iter().map(|st| st.h_mm).collect();
    let one_sided = !h.is_empty() && (h.iter().all(|x| *x > 0.0) || h.iter().all(|x| *x < 0.0));
    if one_sided && s.radius_estimated {
        out.push(
            tr!("all stops lie on one side of the sphere's centre: with a free radius the radius and the centre trade off, so v is weakly determined; fix the radius or add stops past the equator")
                .into(),
        );
    }
    for w in &s.warnings {
        out.push(w.to_string());
    }
    if let Some(d) = detection {
        out.extend(d.warnings.iter().cloned());
    }
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_file_is_an_error_naming_it() {
        let err = Document::open(Path::new("/nonexistent/x.session.json")).expect_err("missing");
        assert!(
            err.to_string().contains("/nonexistent/x.session.json"),
            "{err}"
        );
    }

    #[test]
    fn included_flags_follow_the_stops() {
        let cfg = crate::sim::scenario("paper-like").expect("scenario");
        let (session, _) = crate::sim::simulate(&cfg, 1);
        let n = session.stops.len();
        let mut doc = Document::new(session, None, Vec::new());
        doc.included[3] = false;
        assert_eq!(doc.included_count(), n - 1);
        let first = doc.session.stops[0].clone();
        Arc::make_mut(&mut doc.session).stops.push(first);
        doc.sync_included();
        assert_eq!(doc.included.len(), n + 1);
        assert!(doc.included[n]);
    }
}
