//! `railcal simulate --scenario NAME --seed N --out S.json [--truth T.json]`: a simulated
//! session with known truth (seeded and deterministic).

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;

use super::{CliError, Output, write_report};
use crate::files;
use crate::sim;
use crate::sim::continuous::{CONTINUOUS_SCENARIOS, continuous_scenario, try_simulate_continuous};

/// Arguments of `railcal simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// The scene and capture to simulate (`--list` shows them).
    #[arg(long, default_value = "paper-like")]
    pub scenario: String,
    /// Seed of the noise and the random start angles.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Where to write the session.
    #[arg(long, required_unless_present = "list")]
    pub out: Option<PathBuf>,
    /// Where to write the truth; without it the truth is printed on stdout.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// List the scenarios and exit.
    #[arg(long)]
    pub list: bool,
}

/// Runs `railcal simulate`.
pub fn run(args: &SimulateArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    if args.list {
        let mut t = String::new();
        for (name, about) in sim::SCENARIOS.iter().chain(CONTINUOUS_SCENARIOS) {
            writeln!(t, "{name:<12} {about}").ok();
        }
        return write_report(io, &t);
    }
    let simulated = if let Some(config) = continuous_scenario(&args.scenario) {
        try_simulate_continuous(&config, args.seed)
            .map_err(|e| CliError::input(format!("--scenario {}: {e}", args.scenario)))?
    } else if let Some(config) = sim::scenario(&args.scenario) {
        sim::simulate(&config, args.seed)
    } else {
        let names: Vec<&str> = sim::SCENARIOS
            .iter()
            .chain(CONTINUOUS_SCENARIOS)
            .map(|(n, _)| *n)
            .collect();
        return Err(CliError::input(format!(
            "--scenario {}: unknown scenario; choose one of {}",
            args.scenario,
            names.join(", ")
        )));
    };
    let Some(out) = &args.out else {
        return Err(CliError::input("--out: required"));
    };
    let (session, truth) = simulated;
    files::write_session(out, &session)?;
    let truth_json = serde_json::to_string_pretty(&truth)
        .map_err(|e| CliError::input_from("encoding the truth", e))?;
    match &args.truth {
        Some(path) => {
            files::write_atomic(path, format!("{truth_json}\n").as_bytes())?;
            let returns: usize = session.stops.iter().map(|s| s.valid_count()).sum();
            let t = format!(
                "wrote {} ({} stops, {returns} valid returns) and its truth to {}\n",
                out.display(),
                session.stops.len(),
                path.display()
            );
            write_report(io, &t)
        }
        None => write_report(io, &format!("{truth_json}\n")),
    }
}
