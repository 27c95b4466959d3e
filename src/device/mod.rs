//! Lidar and rail drivers, the simulated rig and the capture sequencer (no egui here).
//!
//! Protocol modules (`*/protocol` style: [`lidar::delta2`], [`lidar::ldrobot`],
//! [`lidar::rplidar`], [`rail::grbl`]) are sans-IO: they take bytes and give values, use
//! neither `std::io` nor `std::time`, never panic, and resynchronise after corruption. The
//! serial-port loops, threads and channels sit on top of them.

pub mod lidar;
pub mod rail;

pub mod clock;
pub mod port;
pub mod ports;
pub mod rail_driver;
pub mod replay;
pub mod rig;
pub mod sequencer;
pub mod serial_lidar;
pub mod sim_rig;
pub mod source;
pub mod worker;
