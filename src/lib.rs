//! railcal: calibrate a 2D lidar riding on a linear rail with a sphere of known radius
//! (Liu et al. 2025, plus a joint maximum-likelihood solver), and stack its scans into 3D
//! point clouds.
//!
//! - [`model`]: sessions and calibrations as plain data.
//! - [`files`]: the version-1 JSON contract (strict reading, atomic writing) and PLY export.
//! - [`solver`]: pure maths: circle fits, sphere finding, the paper's and the joint solver.
//! - [`sim`]: a seeded scene simulator that writes sessions with known truth.
//! - [`device`]: lidar and rail drivers and the capture sequencer.
//! - [`report`]: the self-contained HTML calibration report.
//! - [`cli`]: the headless subcommands of the `railcal` binary.

// `tr!` expands to paths through `::railcal`, which must resolve inside the crate too.
extern crate self as railcal;

pub mod cli;
pub mod device;
pub mod files;
pub mod i18n;
pub mod model;
pub mod pipeline;
pub mod report;
pub mod sim;
pub mod solver;
pub mod ui;
