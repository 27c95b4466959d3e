//! Helpers shared by the test modules.

pub mod cli;
pub mod pty;
pub mod ui;
