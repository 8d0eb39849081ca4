//! `formation sitl`: the mission's vehicles as MAVLink autopilots until `--duration` of
//! simulated time or Ctrl-C/SIGTERM; each vehicle's port printed first (scripts read them),
//! the run's figures at the end.

use std::process::ExitCode;

use anyhow::{Context, Result};
use formation::mission::Mission;
use formation_sitl::world::WorldConfig;

use super::{load, parse_faults, runtime, shutdown};
use crate::cli;

/// `sitl MISSION [options]`: 0 once the world has stopped.
pub fn run(args: cli::SitlArgs) -> Result<ExitCode> {
    let mut mission = load(&args.mission)?;
    if let Some(autopilot) = args.autopilot {
        mission.set_autopilot(autopilot);
    }
    let configs = world_configs(&args, &mission)?;
    formation::descriptors::ensure(0, mission.vehicles.len())?;
    // Held while the SITL runs; lockstep too, where every simulated step waits on wake-ups.
    let (_cpu_latency_request, _) = formation::cpu_latency::request(args.cpu_latency.us);
    let rt = runtime()?;
    rt.block_on(async {
        let mut worlds = Vec::with_capacity(configs.len());
        let mut groups = Vec::with_capacity(configs.len());
        for (config, group) in configs {
            worlds.push(formation_sitl::world::start(config).await.context("starting the SITL")?);
            groups.push(group);
        }
        // Caught from before the ports are printed: a script that reads them and then sends
        // Ctrl-C or SIGTERM gets the run's figures and exit status 0.
        let stop = shutdown::signal();
        for (world, group) in worlds.iter().zip(&groups) {
            for (&index, address) in group.iter().zip(&world.addresses) {
                // One line per vehicle, machine-readable: tests and scripts read the ports here.
                println!("vehicle {} listening on {address}", mission.vehicle_name(index));
            }
        }
        use std::io::Write;
        std::io::stdout().flush()?;
        tokio::select! {
            () = stop => { worlds.iter().for_each(|w| w.shutdown()); }
            () = async {
                while !worlds.iter().all(|w| w.finished()) {
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                }
            } => {}
        }
        for (world, group) in worlds.into_iter().zip(&groups) {
            print_stats(&mission, group, &world.join().await?);
        }
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
}

/// One world's figures: its simulated and wall time, then each vehicle's line, named as the
/// mission names it.
fn print_stats(mission: &Mission, group: &[usize], stats: &formation_sitl::world::WorldStats) {
    let network = mission.network_of(group[0]).map_or(String::new(), |n| format!("network {}: ", n.name));
    println!("{network}simulated {:.3} s in {:.3} s of wall time", stats.sim_time_s, stats.wall_time_s);
    for (line, &index) in formation::sitl_world::stats_lines(stats).iter().zip(group) {
        // The line names the vehicle by its system id; the mission's name replaces it.
        let id = format!("vehicle {} ", mission.vehicles[index].id);
        println!("vehicle {} {}", mission.vehicle_name(index), line.strip_prefix(&id).unwrap_or(line));
    }
}

/// The world file at `path` for `mission`'s vehicles (none: exactly the mission's model).
pub(super) fn world_for(path: Option<&std::path::Path>, mission: &Mission) -> Result<formation_physics::world::World> {
    let ids: Vec<u8> = mission.vehicles.iter().map(|v| v.id).collect();
    Ok(formation::world_file::load_for(path, &ids)?)
}

/// The worlds of `mission`, one per network, as `sitl`'s options set them up, each with the
/// mission indices of its vehicles.
fn world_configs(args: &cli::SitlArgs, mission: &Mission) -> Result<Vec<(WorldConfig, Vec<usize>)>> {
    let link_faults = args.link.faults();
    link_faults.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    let options = formation::sitl_world::SitlOptions {
        bind: args.bind,
        port_base: args.port_base,
        peer: if args.peer_port_base == 0 { None } else { Some((args.peer, args.peer_port_base)) },
        lockstep: args.lockstep,
        disturbance: args.disturbance == cli::DisturbanceArg::Mission,
        link_faults,
        script: parse_faults(&args.faults)?,
        signing_key: args.signing_key.clone(),
        firmware: formation::sitl_world::firmware_for(mission),
        px4_params: args.px4_params.clone(),
        world: world_for(args.world.as_deref(), mission)?,
    };
    let mut configs = formation::sitl_fleet::fleet_configs(mission, &options, None)?;
    for (config, _) in &mut configs {
        if let Some(rate) = args.telemetry_hz {
            config.telemetry.odometry_hz = rate;
            config.telemetry.local_position_ned_hz = rate;
            config.telemetry.attitude_quaternion_hz = rate;
        }
        // Checked with the rest of the world's settings when it starts.
        config.duration_s = args.duration.or(config.duration_s);
    }
    Ok(configs)
}
