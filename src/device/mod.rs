//! Lidar and rail drivers, the simulated rig and the capture sequencer (no egui here).
//! Protocol parsers take bytes and give values; the serial port loops stay apart.
