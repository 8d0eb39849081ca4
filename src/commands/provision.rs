//! `formation provision`: each vehicle of a mission given its signing key by SETUP_SIGNING,
//! one line per vehicle; exit status 1 when any vehicle was not provisioned.

use std::process::ExitCode;

use anyhow::{bail, Result};

use super::endpoints::{vehicle_endpoints, LocalPorts};
use super::{load, runtime};
use crate::cli;

/// `provision MISSION [--timeout S] [--listen ADDR] [--port-base P]`.
pub fn run(args: cli::ProvisionArgs) -> Result<ExitCode> {
    let mission = load(&args.mission)?;
    if !(args.timeout.is_finite() && (0.1..=3600.0).contains(&args.timeout)) {
        bail!("--timeout {}: expected a number of seconds from 0.1 to 3600", args.timeout);
    }
    let local = LocalPorts::from_args(&args.listen)?;
    let (endpoints, _serial_bridges) = vehicle_endpoints(&mission, &local)?;
    let timeout = std::time::Duration::from_secs_f64(args.timeout);
    let results = runtime()?.block_on(formation::provision::run(&mission, endpoints, timeout));
    let mut failed = false;
    for (vehicle, result) in results {
        match result {
            Ok(formation::provision::Provisioned::KeySet) => {
                println!("vehicle {vehicle}: key set, its frames are signed")
            }
            Ok(formation::provision::Provisioned::AlreadySigning) => {
                println!("vehicle {vehicle}: already signs with this key")
            }
            Err(error) => {
                failed = true;
                eprintln!("error: {:#}", anyhow::Error::from(error));
            }
        }
    }
    Ok(if failed { ExitCode::FAILURE } else { ExitCode::SUCCESS })
}
