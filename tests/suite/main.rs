//! The integration tests, one binary (it links the crate and eframe once, not once per file).
//! Each module is one area; `common` holds the shared helpers.

mod cli;
mod common;
mod device_capture;
mod device_cli;
mod device_pty_capture;
mod device_pty_lidar;
mod device_pty_rail;
mod device_runtime;
mod diagnostics;
mod files_calibration;
mod files_fuzz;
mod files_ply;
mod files_session;
mod lidar_delta2;
mod lidar_ldrobot;
mod lidar_revolution;
mod lidar_rplidar;
mod measure_box;
mod measure_cli;
mod planner;
mod rail_grbl;
mod rail_protocol;
mod report;
mod sim_noise;
mod sim_props;
mod sim_scenarios;
mod solver_accuracy;
mod solver_degenerate;
mod solver_joint;
mod solver_paper;
mod solver_props;
mod sphere_find_props;
mod sphere_find_samples;
mod sphere_find_sim;
mod ui_workbench;
