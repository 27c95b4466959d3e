//! A calibration checked on a known object (the paper's section 2.2), as plain data: the
//! calibration, the scan of the object (a box on a table), the planes measured in it and
//! picked by hand, and the nominal values and tolerances every pair is held to. The
//! Validate panel shows and edits it through actions; the report reads it.

use crate::i18n::tr;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use nalgebra::{Point3, Vector3};

use crate::model::{Calibration, Session};
use crate::report::{NominalCheck, NominalKind};
use crate::solver::assemble::Placement;
use crate::solver::measure::{self, MeasureOptions, Measurement, PairMeasurement, RailCloud};
use crate::solver::planes::{PlaneFit, fit_plane};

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

/// The validation.
#[derive(Debug, Clone)]
pub struct Validation {
    /// The calibration to check.
    pub calibration: Option<ValidationCalibration>,
    /// The scan of the known object.
    pub session: Option<(PathBuf, Arc<Session>)>,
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
    /// Counts the changes of the planes (a measurement, a picked plane, a new scan):
    /// whoever draws them redraws when it moves.
    pub revision: u64,
    /// Counts the measurements.
    pub measurements: u64,
}

impl Default for Validation {
    fn default() -> Self {
        Self {
            calibration: None,
            session: None,
            result: None,
            picked: Vec::new(),
            nominal: BTreeMap::new(),
            tolerance_mm: 0.5,
            tolerance_deg: 0.5,
            revision: 0,
            measurements: 0,
        }
    }
}

impl Validation {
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

    /// Makes `session` (read from `path`) the scan, forgetting the last measurement.
    pub fn set_scan(&mut self, path: PathBuf, session: Session) {
        self.session = Some((path, Arc::new(session)));
        self.result = None;
        self.picked.clear();
        self.revision += 1;
    }

    /// Takes in a measurement.
    pub fn set_result(&mut self, measured: MeasuredScan) {
        self.result = Some(measured);
        self.picked.clear();
        self.revision += 1;
        self.measurements += 1;
    }

    /// Fits a plane to points of the measured cloud (indices into it) and adds it: what
    /// to say, `Ok` when it fitted, `Err` when no plane fits those points (too few,
    /// collinear); `None` before a measurement.
    pub fn pick_plane(&mut self, indices: &[usize]) -> Option<Result<String, String>> {
        let (_, cloud) = self.result.as_ref()?;
        let pts: Vec<Point3<f64>> = indices
            .iter()
            .filter_map(|&i| cloud.get(i).copied())
            .collect();
        Some(match fit_plane(&pts) {
            Ok(p) => {
                let text = tr!(
                    "plane fitted to {} picked points: RMS {:.3} mm",
                    pts.len(),
                    p.rms_mm
                );
                self.picked.push(p);
                self.revision += 1;
                Ok(text)
            }
            Err(e) => Err(tr!("no plane from the picked points: {e}")),
        })
    }

    /// The work of measuring the scan with the calibration (for a worker thread): the
    /// planes (at most `max_planes`, 1 to 20) and every pair, with the cloud; `None` until
    /// both are chosen.
    #[must_use]
    pub fn measure_work(
        &self,
        noise_mm: f64,
        max_planes: usize,
    ) -> Option<impl FnOnce() -> Result<MeasuredScan, String> + Send + 'static> {
        let (Some(cal), Some((_, session))) = (&self.calibration, &self.session) else {
            return None;
        };
        let v = Vector3::from(cal.calibration.direction);
        // A swept validation scan is placed on its track with the calibration's offset.
        let time_offset = cal.calibration.time_offset;
        let opts = MeasureOptions {
            direction_sigma_deg: cal.calibration.direction_uncertainty_deg.max(0.0),
            planes: crate::pipeline::plane_options(session, noise_mm, max_planes.clamp(1, 20)),
        };
        let session = Arc::clone(session);
        Some(move || {
            let placement = Placement::with_calibration(&session, time_offset.as_ref())
                .map_err(|e| e.to_string())?;
            let cloud = RailCloud::from_session(&session, &placement).map_err(|e| e.to_string())?;
            let m = measure::measure_cloud(&cloud, &v, &opts).map_err(|e| e.to_string())?;
            Ok((m, Arc::new(cloud.assemble(&v))))
        })
    }

    /// The nominal values entered, as the report's checks.
    #[must_use]
    pub fn checks(&self) -> Vec<NominalCheck> {
        let mut checks = Vec::new();
        for (&(a, b), n) in &self.nominal {
            if let Some(deg) = n.angle_deg {
                checks.push(NominalCheck {
                    a,
                    b,
                    kind: NominalKind::AngleDeg,
                    nominal: deg,
                    tolerance: self.tolerance_deg,
                });
            }
            if n.distance_mm > 0.0 {
                checks.push(NominalCheck {
                    a,
                    b,
                    kind: NominalKind::DistanceMm,
                    nominal: n.distance_mm,
                    tolerance: self.tolerance_mm,
                });
            }
        }
        checks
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
