//! Pure maths, no I/O: circle fits, sphere finding, the paper's solver and the joint solver,
//! assembly, and plane fitting and measurement in assembled clouds.

pub mod assemble;
pub mod circle;
pub mod continuous;
pub mod crlb;
pub mod diagnostics;
pub mod geometry;
pub mod initial;
pub mod joint;
pub mod measure;
pub mod noise;
pub mod paper;
pub mod planes;
pub mod planner;
pub mod solution;
pub mod sphere_find;
pub mod sweep_planner;

pub use solution::{Solution, SolveError};

use nalgebra::Point2;

/// One stop's sphere points, as the solvers take them.
#[derive(Debug, Clone, PartialEq)]
pub struct StopPoints {
    /// Index of the stop in the session (stop 0 defines the reference frame).
    pub stop_index: usize,
    /// d_k = `rail_mm[k] − rail_mm[0]` (paper eq. 2).
    pub travel_mm: f64,
    /// The sphere's returns in the lidar plane of this stop: (ρ cos θ, ρ sin θ).
    pub points_mm: Vec<Point2<f64>>,
}
