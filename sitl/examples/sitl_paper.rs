//! The paper's three vehicles (Table 1 airframe and gains, spawned on the ground at the
//! paper's initial positions) as MAVLink autopilots on PROTOCOL.md's ports, in real time,
//! without disturbance: vehicle i binds 127.0.0.1:14580+i-1 and sends to 14540+i-1, so
//! MAVSDK's `udpin://0.0.0.0:14540` and pymavlink's `udpin:0.0.0.0:14540` reach vehicle 1.
//!
//! `cargo run --release -p formation-sitl --example sitl_paper [-- DURATION_S]` runs until
//! Ctrl-C, or for DURATION_S of simulated time, then prints how far the wall clock drifted
//! from simulated time and what each link saw. It duplicates `config/paper.toml` on purpose:
//! the SITL crate must not depend on the companion's mission loader.

use std::net::SocketAddr;
use std::process::ExitCode;

use formation_sitl::vehicle::{ActuatorModel, VehicleModel};
use formation_sitl::world::{start, VehicleConfig, WorldConfig};
use nalgebra::{UnitQuaternion, Vector3};

/// PROTOCOL.md: vehicle i binds 14580 + i - 1.
const PORT_BASE: u16 = 14580;
/// PROTOCOL.md: vehicle i sends to 14540 + i - 1.
const PEER_PORT_BASE: u16 = 14540;

fn paper_model() -> VehicleModel {
    VehicleModel::reference(ActuatorModel::Rotors)
}

/// SIGTERM (what `kill` and CI runners send); never on other platforms.
async fn terminated() {
    #[cfg(unix)]
    if let Ok(mut signal) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
        signal.recv().await;
        return;
    }
    std::future::pending::<()>().await
}

#[tokio::main]
async fn main() -> ExitCode {
    let duration_s = match std::env::args().nth(1).map(|a| a.parse::<f64>()) {
        None => None,
        Some(Ok(d)) if d.is_finite() && d > 0.0 => Some(d),
        Some(_) => {
            eprintln!("usage: sitl_paper [DURATION_S]  (a positive number of seconds)");
            return ExitCode::from(2);
        }
    };
    let initial_positions_m =
        [Vector3::new(0.0, 0.0, 0.0), Vector3::new(-1.0, -1.0, 0.0), Vector3::new(-2.0, -2.0, 0.0)];
    let vehicles = initial_positions_m
        .iter()
        .enumerate()
        .map(|(k, position)| VehicleConfig {
            system_id: k as u8 + 1,
            model: paper_model(),
            initial_position_m: *position,
            initial_attitude: UnitQuaternion::identity(),
            bind: SocketAddr::from(([127, 0, 0, 1], PORT_BASE + k as u16)),
            peer: Some(SocketAddr::from(([127, 0, 0, 1], PEER_PORT_BASE + k as u16))),
        })
        .collect();
    let mut config = WorldConfig::new(vehicles);
    config.duration_s = duration_s;
    let world = match start(config).await {
        Ok(world) => world,
        Err(error) => {
            eprintln!("error: {error}");
            return ExitCode::FAILURE;
        }
    };
    for (k, address) in world.addresses.iter().enumerate() {
        println!("vehicle {} on {address}, peer 127.0.0.1:{}", k + 1, PEER_PORT_BASE + k as u16);
    }
    let started = std::time::Instant::now();
    tokio::select! {
        _ = tokio::signal::ctrl_c() => world.shutdown(),
        _ = terminated() => world.shutdown(),
        _ = async {
            while duration_s.is_none_or(|d| world.sim_time_s() < d) {
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
            }
        } => {}
    }
    let stats = match world.join().await {
        Ok(stats) => stats,
        Err(error) => {
            eprintln!("error: {error}");
            return ExitCode::FAILURE;
        }
    };
    println!(
        "simulated {:.3} s in {:.3} s of wall time (world), {:.3} s (process): drift {:+.2} ms, largest lag {:.2} ms",
        stats.sim_time_s,
        stats.wall_time_s,
        started.elapsed().as_secs_f64(),
        (stats.wall_time_s - stats.sim_time_s) * 1e3,
        stats.max_lag_s * 1e3,
    );
    for v in &stats.vehicles {
        println!(
            "vehicle {}: {} datagrams in, {} frames, {} dropped, {} commands, {} sent, {} send errors",
            v.system_id,
            v.counters.datagrams,
            v.counters.frames,
            v.counters.total(),
            v.commands,
            v.datagrams_sent,
            v.send_errors
        );
    }
    ExitCode::SUCCESS
}
