//! Helpers shared by the test modules.

pub mod cli;
pub mod pty;
pub mod synth;

// `synth` names these through its parent (it is also included by the library's unit tests).
use railcal::solver::StopPoints;
use railcal::solver::noise::RangeNoise;
