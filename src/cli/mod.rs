//! The headless subcommands of the `railcal` binary.

/// Runs the command line and returns the process exit code.
pub fn main() -> i32 {
    0
}
