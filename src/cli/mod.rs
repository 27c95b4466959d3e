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
    #[error(transparent)]
    Input(Failure),
    /// The solve failed on valid input: exit code 1.
    #[error(transparent)]
    Solve(Failure),
    /// A device failed on valid input (rail alarm, rejected command): exit code 1.
    #[error(transparent)]
    Device(Failure),
    /// Interrupted by the user (Ctrl-C): exit code 130, as shells report SIGINT.
    #[error(transparent)]
    Interrupted(Failure),
}

/// The error a library call returned, boxed so that a [`Failure`] can keep any of them.
pub type BoxedError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// What failed: what the command was doing and, when a library call failed, that error,
/// kept as the [`source`](std::error::Error::source) so that callers of [`run`]'s pieces
/// can tell a file error from a solver error without parsing text. Shown as
/// "context: source", the way [`crate::files::FileError`] shows its I/O errors.
#[derive(Debug)]
pub struct Failure {
    context: String,
    source: Option<BoxedError>,
}

impl Failure {
    /// A failure of the command itself (a bad flag value, an unusable plan).
    pub fn new(message: impl Into<String>) -> Self {
        Failure {
            context: message.into(),
            source: None,
        }
    }

    /// `error` is the whole story (it names its file and field itself).
    pub fn from_error(error: impl Into<BoxedError>) -> Self {
        Failure {
            context: String::new(),
            source: Some(error.into()),
        }
    }

    /// `error` happened while doing `context` (a file name, "finding the sphere").
    pub fn caused_by(context: impl std::fmt::Display, error: impl Into<BoxedError>) -> Self {
        Failure {
            context: context.to_string(),
            source: Some(error.into()),
        }
    }
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.source {
            Some(e) if self.context.is_empty() => write!(f, "{e}"),
            Some(e) => write!(f, "{}: {e}", self.context),
            None => f.write_str(&self.context),
        }
    }
}

impl std::error::Error for Failure {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.source
            .as_deref()
            .map(|e| e as &(dyn std::error::Error + 'static))
    }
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

    /// Bad input or usage.
    pub fn input(message: impl Into<String>) -> Self {
        CliError::Input(Failure::new(message))
    }

    /// Bad input: `error` came from reading or parsing `context` (usually the file).
    pub fn input_from(context: impl std::fmt::Display, error: impl Into<BoxedError>) -> Self {
        CliError::Input(Failure::caused_by(context, error))
    }

    /// The solve failed.
    pub fn solve(message: impl Into<String>) -> Self {
        CliError::Solve(Failure::new(message))
    }

    /// The solve failed: `error` came from doing `context`.
    pub fn solve_from(context: impl std::fmt::Display, error: impl Into<BoxedError>) -> Self {
        CliError::Solve(Failure::caused_by(context, error))
    }

    /// A device failed.
    pub fn device(message: impl Into<String>) -> Self {
        CliError::Device(Failure::new(message))
    }

    /// The user interrupted.
    pub fn interrupted(message: impl Into<String>) -> Self {
        CliError::Interrupted(Failure::new(message))
    }
}

impl From<crate::files::FileError> for CliError {
    fn from(e: crate::files::FileError) -> Self {
        // The file error names the file and the field itself: it is the whole message.
        CliError::Input(Failure::from_error(e))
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
        Some(Command::Workbench(args)) => crate::ui::run(args.session).map_err(CliError::input),
        None => crate::ui::run(None).map_err(CliError::input),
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
        .map_err(|e| CliError::input_from("writing the report", e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::files::FileError;
    use std::error::Error as _;

    fn solve_error(argv: &[&str]) -> CliError {
        let Ok(Cli {
            command: Some(Command::Solve(args)),
        }) = Cli::try_parse_from(argv)
        else {
            panic!("{argv:?} does not parse as a solve");
        };
        let (mut out, mut err) = (Vec::new(), Vec::new());
        let mut io = Output {
            out: &mut out,
            err: &mut err,
            err_is_terminal: false,
        };
        solve::run(&args, &mut io).expect_err("the solve should fail")
    }

    #[test]
    fn a_file_error_is_kept_as_the_source_of_the_cli_error() {
        let e = solve_error(&["railcal", "solve", "/nonexistent/railcal/session.json"]);
        assert_eq!(e.exit_code(), 2);
        let source = e.source().and_then(|s| s.downcast_ref::<FileError>());
        assert!(
            matches!(source, Some(FileError::Io { .. })),
            "source: {source:?}"
        );
        // The message is the file error's own, which names the file.
        assert_eq!(e.to_string(), source.map(ToString::to_string).unwrap());
        assert!(e.to_string().contains("/nonexistent/railcal/session.json"));
    }

    #[test]
    fn a_failure_shows_its_context_then_its_cause_and_keeps_the_cause() {
        let io = std::io::Error::other("disk on fire");
        let e = CliError::input_from("writing the report", io);
        assert_eq!(e.to_string(), "writing the report: disk on fire");
        let cause = e.source().and_then(|s| s.downcast_ref::<std::io::Error>());
        assert_eq!(
            cause.map(ToString::to_string).as_deref(),
            Some("disk on fire")
        );
        let plain = CliError::solve("no stops");
        assert_eq!(plain.to_string(), "no stops");
        assert!(plain.source().is_none());
        assert_eq!(plain.exit_code(), 1);
    }
}
