//! The `formation` binary: parses the command line, sets up logging, and hands each
//! subcommand to its glue in `commands`. Errors are reported with their whole chain (`{:#}`).

mod cli;
mod commands;
mod out_dir;

use std::process::ExitCode;

use clap::Parser;

use cli::{Cli, Command};

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(|| formation::daemon::live::LogWriter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let result = match cli.command {
        Command::Simulate(args) => commands::simulate::run(args),
        Command::Check(args) => commands::check::run(args),
        Command::Report(args) => commands::report::run(args),
        Command::Fly(args) => commands::fly::run(args),
        Command::Sitl(args) => commands::sitl::run(args),
        Command::Study(args) => commands::study::run(args),
        Command::Keygen(args) => commands::keygen::run(args),
        Command::Provision(args) => commands::provision::run(args),
        Command::Ctl(args) => commands::ctl::run(args),
        Command::Status(args) => commands::status::run(args),
    };
    match result {
        Ok(code) => code,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}
