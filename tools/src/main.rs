//! `trajguide`: the command-line tool. Parses the command line, runs the command
//! (`trajguide_tools::commands`), prints its text, and turns errors into one line and an exit
//! code (`docs/cli.md`).

use std::process::ExitCode;

use clap::Parser;
use trajguide_tools::commands::{self, Command};
use trajguide_tools::output;

#[derive(Parser)]
#[command(
    name = "trajguide",
    version,
    about = "Camera-only line following: tools"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return usage_error(e),
    };
    // One process, one command: an output may never be one of its inputs.
    trajguide_tools::paths::track_inputs();
    if cli.command.trains() {
        // SAFETY: no thread has started yet.
        unsafe { trajguide_tools::train::prepare_process() };
    }
    match commands::run(&cli.command).and_then(|text| output::stdout(&text)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if output::is_stdout_closed(&e) => ExitCode::from(141),
        Err(e) => {
            output::stderr(&format!("error: {}\n", one_line(&format!("{e:#}"))));
            ExitCode::FAILURE
        }
    }
}

/// Help and version as clap prints them; a usage error as one line naming the option, exit 2.
fn usage_error(e: clap::Error) -> ExitCode {
    use clap::error::ErrorKind;
    if e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
        output::stderr(&e.render().to_string());
        return ExitCode::from(2);
    }
    if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
        return match output::stdout(&e.render().to_string()) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) if output::is_stdout_closed(&e) => ExitCode::from(141),
            Err(_) => ExitCode::FAILURE,
        };
    }
    let text = e.render().to_string();
    // Clap's message, without its usage and "For more information" lines.
    let message: Vec<&str> = text
        .lines()
        .map(str::trim)
        .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .filter(|l| !l.is_empty())
        .collect();
    let message = message.join(" ");
    let message = message.strip_prefix("error: ").unwrap_or(&message);
    output::stderr(&format!("error: {message}\n"));
    ExitCode::from(2)
}

/// An error message on one line: the causes of a chain may hold line breaks of their own.
fn one_line(text: &str) -> String {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}
