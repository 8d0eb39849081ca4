//! `formation keygen`: a new MAVLink 2 signing key file, readable by its owner only.

use std::process::ExitCode;

use anyhow::Result;

use crate::cli;

/// `keygen FILE [--force]`.
pub fn run(args: cli::KeygenArgs) -> Result<ExitCode> {
    formation::keyfile::generate(&args.file, args.force)?;
    println!("wrote a new signing key to {} (mode 0600)", args.file.display());
    Ok(ExitCode::SUCCESS)
}
