//! `formation report`: a run directory's figures and tables, or several runs compared; the
//! files written, one path a line.

use std::process::ExitCode;

use anyhow::{Context, Result};

use crate::cli::{self, FormatArg};

/// `report DIR`, `report --compare DIR...` or `report --merge DIR... --out DIR`.
pub fn run(args: cli::ReportArgs) -> Result<ExitCode> {
    let format = match args.format {
        FormatArg::Png => formation::report::ImageFormat::Png,
        FormatArg::Svg => formation::report::ImageFormat::Svg,
    };
    let written = if !args.merge.is_empty() {
        let out = args.out.clone().context("--merge writes into --out DIR")?;
        formation::report::write_merged(&args.merge, &out, format)?
    } else if args.compare.is_empty() {
        let dir = args.dir.context("a run directory is required")?;
        formation::report::write_report(&dir, &formation::report::ReportOptions { vehicle: args.vehicle, format })?
    } else {
        let out = args.out.clone().unwrap_or_else(|| args.compare[0].clone());
        formation::report::write_comparison(&args.compare, &out, format)?
    };
    for path in &written {
        println!("{}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}
