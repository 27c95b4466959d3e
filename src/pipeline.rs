//! The calibration as `railcal solve` and the workbench both run it: find the sphere in
//! the raw scans, then solve for v with the chosen method. No I/O.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use crate::model::{IterationRecord, Method, Motion, Session};
use crate::solver::continuous::{
    self, ContinuousData, ContinuousOptions, ContinuousSolution, OffsetChoice, TimedStopPoints,
};
use crate::solver::joint::{self, JointOptions, Loss};
use crate::solver::noise::RangeNoise;
use crate::solver::paper::{self, Exclude, PaperOptions};
use crate::solver::planes::{PlaneOptions, band_for_noise_mm};
use crate::solver::sphere_find::{FindError, FindOptions, Roi, SphereDetection, find_sphere};
use crate::solver::{Solution, SolveError, StopPoints};

/// Everything that shapes a calibration apart from the data.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateOptions {
    /// Which solver.
    pub method: Method,
    /// Estimate the sphere radius too (joint method only).
    pub free_radius: bool,
    /// Robust loss of the joint method.
    pub loss: Loss,
    /// Region of interest for the sphere; `None` chooses automatically.
    pub roi: Option<Roi>,
    /// Range noise σ₀ at normal incidence, mm.
    pub noise_mm: f64,
    /// Paper method: which stops the initial estimate (eq. 7) leaves out.
    pub exclude: Exclude,
    /// Iteration limit; `None` is the method's default.
    pub max_iterations: Option<usize>,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        Self {
            method: Method::Joint,
            free_radius: false,
            loss: Loss::None,
            roi: None,
            noise_mm: RangeNoise::default().sigma_mm,
            exclude: Exclude::PaperFraction,
            max_iterations: None,
        }
    }
}

/// The lidar's noise model: σ₀ as given, the quantisation from the session's lidar
/// metadata when it states one.
#[must_use]
pub fn noise_model(session: &Session, sigma_mm: f64) -> RangeNoise {
    let default = RangeNoise::default();
    let quantisation_mm = session
        .lidar
        .as_ref()
        .and_then(|l| l.range_resolution_mm)
        .filter(|q| q.is_finite() && *q >= 0.0)
        .unwrap_or(default.quantisation_mm);
    RangeNoise {
        sigma_mm,
        quantisation_mm,
        ..default
    }
}

/// Plane extraction for a scan of `session`'s lidar: at most `max_planes` planes, the
/// inlier band from the range noise σ₀ and the session's quantisation.
#[must_use]
pub fn plane_options(session: &Session, noise_mm: f64, max_planes: usize) -> PlaneOptions {
    let noise = noise_model(session, noise_mm);
    PlaneOptions {
        max_planes,
        distance_threshold_mm: band_for_noise_mm(noise.sigma_mm, noise.quantisation_mm),
        ..PlaneOptions::default()
    }
}

/// Finds the sphere of radius `radius_mm` in every stop.
///
/// # Errors
/// As [`find_sphere`]: no sphere, an ROI holding none.
pub fn find(
    session: &Session,
    radius_mm: f64,
    opts: &CalibrateOptions,
) -> Result<SphereDetection, FindError> {
    let find_opts = FindOptions {
        roi: opts.roi,
        noise: noise_model(session, opts.noise_mm),
        ..FindOptions::default()
    };
    find_sphere(&session.stops, radius_mm, session.rail_toward, &find_opts)
}

/// The sphere points of the stops `included` keeps (all when it is shorter than the
/// detection or `None`).
#[must_use]
pub fn included_points(detection: &SphereDetection, included: Option<&[bool]>) -> Vec<StopPoints> {
    detection
        .stop_points()
        .into_iter()
        .filter(|s| included.is_none_or(|inc| inc.get(s.stop_index).copied().unwrap_or(true)))
        .collect()
}

/// The joint solver's options for these calibration options.
#[must_use]
pub fn joint_options(
    session: &Session,
    radius_mm: f64,
    opts: &CalibrateOptions,
    cancel: Option<Arc<AtomicBool>>,
) -> JointOptions {
    let defaults = JointOptions::default();
    JointOptions {
        radius_mm,
        free_radius: opts.free_radius,
        loss: opts.loss,
        noise: Some(noise_model(session, opts.noise_mm)),
        rail_toward: session.rail_toward,
        max_iterations: opts.max_iterations.unwrap_or(defaults.max_iterations),
        cancel,
        ..defaults
    }
}

/// Solves for v from the sphere points with the chosen method; `observer` sees E_m and v_m
/// of every iteration (the paper's Fig. 4), `cancel` stops the joint solver early.
///
/// # Errors
/// As the solvers: too few stops or points, a method/option mismatch, degenerate data.
pub fn solve(
    session: &Session,
    stops: &[StopPoints],
    radius_mm: f64,
    opts: &CalibrateOptions,
    cancel: Option<Arc<AtomicBool>>,
    observer: &mut dyn FnMut(&IterationRecord),
) -> Result<Solution, SolveError> {
    match opts.method {
        Method::Joint => {
            let jo = joint_options(session, radius_mm, opts, cancel);
            joint::solve_with_observer(stops, &jo, observer)
        }
        Method::Paper => {
            let defaults = PaperOptions::default();
            let po = PaperOptions {
                exclude: opts.exclude,
                max_iterations: opts.max_iterations.unwrap_or(defaults.max_iterations),
                radius_mm,
                rail_toward: session.rail_toward,
                noise: Some(noise_model(session, opts.noise_mm)),
                ..defaults
            };
            paper::solve_with_observer(stops, &po, observer)
        }
    }
}

/// The sphere returns of a continuous session with their times, for
/// [`solve_continuous`]: each found return's `t_s` is looked up by its (scan, return) key.
/// `None` for a stop-and-go session (or one without a track or times, which reading
/// rejects for continuous sessions).
#[must_use]
pub fn continuous_data(
    session: &Session,
    detection: &SphereDetection,
    included: Option<&[bool]>,
) -> Option<ContinuousData> {
    if session.motion != Motion::Continuous {
        return None;
    }
    let track = session.rail_track.clone()?;
    let mut stops = Vec::with_capacity(detection.stops.len());
    for d in &detection.stops {
        if included.is_some_and(|inc| !inc.get(d.stop_index).copied().unwrap_or(true)) {
            continue;
        }
        let scans = &session.stops.get(d.stop_index)?.scans;
        let t_s = d
            .returns
            .iter()
            .map(|&(scan, ret)| scans.get(scan)?.t_s.as_ref()?.get(ret).copied())
            .collect::<Option<Vec<f64>>>()?;
        stops.push(TimedStopPoints {
            stop_index: d.stop_index,
            points_mm: d.points_mm.clone(),
            t_s,
        });
    }
    Some(ContinuousData {
        stops,
        track,
        rail0_mm: session.stops.first()?.rail_mm,
    })
}

/// Solves a continuous sweep: the joint method with each return at its own rail position
/// and the time offset estimated when the sweep determines it (`offset`). The paper's
/// method is refused ([`continuous::paper_method_refusal`]).
///
/// # Errors
/// The paper's method, and as [`continuous::solve_continuous`].
pub fn solve_continuous(
    session: &Session,
    data: &ContinuousData,
    radius_mm: f64,
    opts: &CalibrateOptions,
    offset: OffsetChoice,
    cancel: Option<Arc<AtomicBool>>,
    observer: &mut dyn FnMut(&IterationRecord),
) -> Result<ContinuousSolution, SolveError> {
    if opts.method == Method::Paper {
        return Err(SolveError::InvalidOption(continuous::paper_method_refusal(
            session,
        )));
    }
    let co = ContinuousOptions {
        joint: joint_options(session, radius_mm, opts, cancel),
        offset,
    };
    continuous::solve_continuous(data, &co, observer)
}

/// Every valid return of `session` in the frame of stop 0 with direction `v`, as cloud
/// points: each stop at its rail position, or each return of a sweep at its own position
/// on the rail track, shifted by the calibration's `time_offset` (eq. 8; the CLI's
/// `assemble` and the workbench's exports).
///
/// # Errors
/// A sweep whose returns cannot be placed (no track, a time outside it), in words.
pub fn assembled_cloud(
    session: &Session,
    direction: &nalgebra::Vector3<f64>,
    time_offset: Option<&crate::model::TimeOffset>,
) -> Result<Vec<crate::files::ply::PlyPoint>, crate::solver::assemble::PlacementError> {
    use crate::solver::assemble::{Placement, assemble_placed, placed_returns};
    let placement = Placement::with_calibration(session, time_offset)
        .and_then(|p| placed_returns(&session.stops, &p))?;
    Ok(crate::files::ply::ply_points(&assemble_placed(
        &placement, direction,
    )))
}
