//! `railcal ports`: the serial ports of this machine with USB VID/PID and a device guess.

use clap::Args;

use super::{CliError, Output, write_report};
use crate::device::ports;

/// Arguments of `railcal ports` (none).
#[derive(Debug, Args)]
pub struct PortsArgs {}

/// Runs `railcal ports`.
pub fn run(_args: &PortsArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let list = ports::list_ports().map_err(CliError::input)?;
    let mut text = String::new();
    if list.is_empty() {
        text.push_str(
            "no serial ports found (a pseudo-terminal path can still be given to --lidar/--rail)\n",
        );
    }
    for p in &list {
        text.push_str(&ports::format_listing(p));
        text.push('\n');
    }
    write_report(io, &text)
}
