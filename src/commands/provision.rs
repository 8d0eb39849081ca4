//! `formation provision`: each vehicle of a mission given its signing key by SETUP_SIGNING,
//! one line per vehicle; exit status 1 when any vehicle was not provisioned.

use std::process::ExitCode;

use anyhow::Result;

use super::endpoints::{vehicle_endpoints, LocalPorts};
use super::{load, runtime};
use crate::cli;

/// `provision MISSION [--timeout S] [--listen ADDR] [--port-base P]`.
pub fn run(args: cli::ProvisionArgs) -> Result<ExitCode> {
    let mission = load(&args.mission)?;
    let timeout = formation::provision::timeout(args.timeout)?;
    let local = LocalPorts::from_args(&args.listen)?;
    let (endpoints, _serial_bridges) = vehicle_endpoints(&mission, &local)?;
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
