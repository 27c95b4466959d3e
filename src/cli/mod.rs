//! The headless subcommands of the `railcal` binary.
//!
//! Exit codes: 0 success, 1 a solve failed (no sphere found, no plane found, degenerate
//! data) or a device failed (rail alarm, rejected command), 2 bad input or usage (including
//! a port that is missing, denied, busy or silent). Errors go to stderr, one line where
//! possible.

mod assemble;
mod capture;
mod import_bag;
mod inspect;
mod interrupt;
mod measure;
mod plan;
mod ports;
mod rail;
mod report;
mod ros;
mod scan;
mod shell;
mod simulate;
mod solve;

use std::ffi::OsString;
use std::io::Write;

use clap::{Parser, Subcommand};

/// railcal: calibrate a 2D lidar on a linear rail with a sphere of known radius.
#[derive(Debug, Parser)]
#[command(name = "railcal", version, about, long_about = None)]
pub struct Cli {
    /// The subcommand; none opens the workbench.
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// The headless subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Find the sphere in a session and solve for the rail direction v.
    Solve(solve::SolveArgs),
    /// Write a simulated session with known truth.
    Simulate(simulate::SimulateArgs),
    /// Map every return to the frame of stop 0 with a calibration and write a PLY or PCD cloud.
    Assemble(assemble::AssembleArgs),
    /// Write the calibration as a URDF prismatic joint and print its ROS 2 static transform.
    ExportRos(ros::ExportRosArgs),
    /// Turn a rosbag2 recording (MCAP or sqlite3) of LaserScan and rail topics into a session.
    ImportBag(import_bag::ImportBagArgs),
    /// Find the planes of a scanned object and measure their angles and distances.
    Measure(measure::MeasureArgs),
    /// Write the calibration report: one self-contained HTML file with the setup, the
    /// error curve, the per-stop residuals, the results, diagnostics and validation.
    Report(report::ReportArgs),
    /// Say what a session file holds.
    Inspect(inspect::InspectArgs),
    /// Predict the 1-σ cone of v for a capture plan and suggest one that reaches a target.
    Plan(plan::PlanArgs),
    /// List serial ports with USB VID/PID and a guess of the device.
    Ports(ports::PortsArgs),
    /// Record N revolutions of a lidar at one position as a one-stop session.
    Scan(scan::ScanArgs),
    /// Drive a GRBL rail: status, home, move, jog.
    Rail(rail::RailArgs),
    /// Automated capture: move, settle, capture and save every stop of a plan.
    Capture(Box<capture::CaptureArgs>),
    /// Open the workbench window (the default with no subcommand), optionally on a session.
    Workbench(WorkbenchArgs),
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell).
    Completions(shell::CompletionsArgs),
    /// Print the manual page (roff), every subcommand included.
    Man(shell::ManArgs),
}

/// Arguments of `railcal workbench`.
#[derive(Debug, clap::Args)]
pub struct WorkbenchArgs {
    /// A session file to open.
    pub session: Option<std::path::PathBuf>,
}

/// How a subcommand failed; decides the exit code.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// Bad input or usage: exit code 2.
    #[error("{0}")]
    Input(String),
    /// The solve failed on valid input: exit code 1.
    #[error("{0}")]
    Solve(String),
    /// A device failed on valid input (rail alarm, rejected command): exit code 1.
    #[error("{0}")]
    Device(String),
    /// Interrupted by the user (Ctrl-C): exit code 130, as shells report SIGINT.
    #[error("{0}")]
    Interrupted(String),
}

impl CliError {
    /// The process exit code for this failure.
    pub fn exit_code(&self) -> i32 {
        match self {
            CliError::Input(_) => 2,
            CliError::Solve(_) | CliError::Device(_) => 1,
            CliError::Interrupted(_) => 130,
        }
    }
}

impl From<crate::files::FileError> for CliError {
    fn from(e: crate::files::FileError) -> Self {
        CliError::Input(e.to_string())
    }
}

/// Where a subcommand writes: the report (stdout) and diagnostics (stderr).
pub struct Output<'a> {
    /// The report: a human summary, or one JSON document.
    pub out: &'a mut dyn Write,
    /// Warnings and errors.
    pub err: &'a mut dyn Write,
    /// `err` is a terminal: progress may redraw one line with carriage returns. Otherwise
    /// (a log file, a pipe) progress is written as plain lines.
    pub err_is_terminal: bool,
}

/// Runs the command line of the process and returns its exit code: the logger
/// ([`init_logging`]), Ctrl-C ([`interrupt::install`]), then [`run`].
pub fn main() -> std::process::ExitCode {
    use std::io::IsTerminal as _;
    init_logging();
    interrupt::install();
    let stdout = std::io::stdout();
    let stderr = std::io::stderr();
    let err_is_terminal = stderr.is_terminal();
    let mut out = stdout.lock();
    let mut err = stderr.lock();
    let code = run(
        std::env::args_os(),
        &mut Output {
            out: &mut out,
            err: &mut err,
            err_is_terminal,
        },
    );
    std::process::ExitCode::from(u8::try_from(code).unwrap_or(1))
}

/// The environment variable that sets what is logged to stderr, in `env_logger`'s syntax
/// (`RAILCAL_LOG=debug`, `RAILCAL_LOG=railcal::device=debug`). Default: warnings and errors.
/// Device traffic (commands sent, ports opened) is logged at debug level.
pub const LOG_ENV: &str = "RAILCAL_LOG";

/// Starts the logger of the process (`log` records from railcal, eframe and the devices
/// go to stderr, filtered by [`LOG_ENV`]).
fn init_logging() {
    let env = env_logger::Env::new().filter_or(LOG_ENV, "warn");
    // A second logger (a host program that set its own) is not an error.
    env_logger::Builder::from_env(env)
        .format_timestamp_millis()
        .try_init()
        .ok();
}

/// Runs one command line (`argv[0]` first) and returns the exit code.
pub fn run<I, T>(args: I, io: &mut Output<'_>) -> i32
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(e) => {
            // Help and version go to stdout with code 0; usage errors to stderr with 2.
            let code = if e.use_stderr() { 2 } else { 0 };
            let text = e.render().to_string();
            let sink: &mut dyn Write = if e.use_stderr() {
                &mut *io.err
            } else {
                &mut *io.out
            };
            // A closed pipe is not worth a second error.
            sink.write_all(text.as_bytes()).ok();
            return code;
        }
    };
    let result = match cli.command {
        Some(Command::Solve(args)) => solve::run(&args, io),
        Some(Command::Simulate(args)) => simulate::run(&args, io),
        Some(Command::Assemble(args)) => assemble::run(&args, io),
        Some(Command::ExportRos(args)) => ros::run(&args, io),
        Some(Command::ImportBag(args)) => import_bag::run(&args, io),
        Some(Command::Measure(args)) => measure::run(&args, io),
        Some(Command::Report(args)) => report::run(&args, io),
        Some(Command::Inspect(args)) => inspect::run(&args, io),
        Some(Command::Plan(args)) => plan::run(&args, io),
        Some(Command::Ports(args)) => ports::run(&args, io),
        Some(Command::Scan(args)) => scan::run(&args, io),
        Some(Command::Rail(args)) => rail::run(&args, io),
        Some(Command::Capture(args)) => capture::run(&args, io),
        Some(Command::Completions(args)) => shell::completions(&args, io),
        Some(Command::Man(args)) => shell::man(&args, io),
        Some(Command::Workbench(args)) => crate::ui::run(args.session).map_err(CliError::Input),
        None => crate::ui::run(None).map_err(CliError::Input),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            writeln!(io.err, "railcal: error: {e}").ok();
            e.exit_code()
        }
    }
}

/// Writes a line of the report; a broken pipe is reported as bad output, not a panic.
fn write_report(io: &mut Output<'_>, text: &str) -> Result<(), CliError> {
    io.out
        .write_all(text.as_bytes())
        .map_err(|e| CliError::Input(format!("writing the report: {e}")))
}
