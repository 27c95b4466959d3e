//! `railcal completions SHELL` and `railcal man`: shell completions and the manual page,
//! generated from the same clap definition as the parser, so they never drift from it.

use clap::CommandFactory as _;

use super::{Cli, CliError, Output};

/// Arguments of `railcal completions`.
#[derive(Debug, clap::Args)]
pub struct CompletionsArgs {
    /// The shell to complete for.
    #[arg(value_enum)]
    pub shell: clap_complete::Shell,
}

/// Arguments of `railcal man`.
#[derive(Debug, clap::Args)]
pub struct ManArgs {
    /// Write one page per command into this folder (railcal.1, railcal-solve.1, ...)
    /// instead of printing the main page.
    #[arg(long, value_name = "DIR")]
    pub out_dir: Option<std::path::PathBuf>,
}

/// Writes the completion script of `args.shell` to stdout, e.g.
/// `railcal completions bash > ~/.local/share/bash-completion/completions/railcal`.
///
/// # Errors
/// Writing failed (a closed pipe).
pub fn completions(args: &CompletionsArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let mut cmd = Cli::command();
    let mut script = Vec::new();
    clap_complete::generate(args.shell, &mut cmd, "railcal", &mut script);
    write_all(io, &script)
}

/// Writes the manual page (roff, section 1) of `railcal` to stdout, e.g.
/// `railcal man > ~/.local/share/man/man1/railcal.1`; with `--out-dir`, one page per command.
///
/// # Errors
/// The folder cannot be written, or writing to stdout failed (a closed pipe).
pub fn man(args: &ManArgs, io: &mut Output<'_>) -> Result<(), CliError> {
    let cmd = Cli::command();
    match &args.out_dir {
        Some(dir) => {
            std::fs::create_dir_all(dir)
                .and_then(|()| clap_mangen::generate_to(cmd, dir))
                .map_err(|e| {
                    CliError::input(format!(
                        "writing the manual pages into {}: {e}",
                        dir.display()
                    ))
                })?;
            let pages = page_count(&Cli::command());
            writeln!(
                io.err,
                "railcal: wrote {pages} manual pages into {}",
                dir.display()
            )
            .ok();
            Ok(())
        }
        None => {
            let mut page = Vec::new();
            clap_mangen::Man::new(cmd)
                .render(&mut page)
                .map_err(|e| CliError::input_from("writing the manual", e))?;
            write_all(io, &page)
        }
    }
}

/// Pages `clap_mangen::generate_to` writes: one per visible command, nested ones included.
fn page_count(cmd: &clap::Command) -> usize {
    1 + cmd
        .get_subcommands()
        .filter(|s| !s.is_hide_set() && s.get_name() != "help")
        .map(page_count)
        .sum::<usize>()
}

fn write_all(io: &mut Output<'_>, bytes: &[u8]) -> Result<(), CliError> {
    io.out
        .write_all(bytes)
        .map_err(|e| CliError::input_from("writing to stdout", e))
}
