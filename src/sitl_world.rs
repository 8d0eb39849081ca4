//! A mission as a `formation-sitl` world: its vehicles (model from the mission's airframe,
//! PD gains, actuators and integrator; spawned at the mission's initial poses), its `dt`,
//! its disturbance, with the ports of PROTOCOL.md or ephemeral ones; and
//! [`start_world_for`], which starts that world paired with the companion's sockets. Used by
//! `formation sitl`, `formation fly --sitl`, the flight tests and the benchmarks. Only the
//! world's public API is used: the companion never shares the vehicle's protocol code.

use std::collections::BTreeMap;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};

use formation_physics::world::World;
use formation_sitl::disturbance::Disturbance;
use formation_sitl::faults::{LinkFaults, ScriptedFault, MAX_RESET_JUMP_M};
use formation_sitl::px4::Firmware;
use formation_sitl::vehicle::{ModelError, VehicleModel};
use formation_sitl::world::{
    LockstepConfig, SimPacing, SitlError, VehicleConfig, WorldConfig, WorldHandle, WorldStats,
};

use formation_sitl::world::WorldTruth;

use crate::daemon::VehicleEndpoint;
use crate::keyfile::{self, KeyFileError};
use crate::mission::{FaultSpec, Mission};
use crate::record::TruthSource;

/// The SITL firmware that plays `mission`'s vehicles for `fly --sitl`: PX4 when every vehicle
/// runs `autopilot = "px4"`, else this project's (one firmware per world).
pub fn firmware_for(mission: &Mission) -> Firmware {
    let all_px4 = (0..mission.vehicles.len()).all(|i| mission.autopilot(i) == crate::mission::AutopilotKind::Px4);
    if all_px4 {
        Firmware::Px4
    } else {
        Firmware::Formation
    }
}

/// PROTOCOL.md: vehicle `i` binds `14580 + i - 1` ...
pub const DEFAULT_PORT_BASE: u16 = 14580;
/// ... and sends to `14540 + i - 1` (MAVSDK's default for vehicle 1).
pub const DEFAULT_PEER_PORT_BASE: u16 = 14540;

/// How to host a mission's vehicles.
#[derive(Debug, Clone, PartialEq)]
pub struct SitlOptions {
    /// Address every vehicle binds.
    pub bind: IpAddr,
    /// Port of vehicle 1 (0: every vehicle on an ephemeral port).
    pub port_base: u16,
    /// Where vehicle 1 sends (the next vehicles on the next ports); `None`: to whoever talks
    /// to it first.
    pub peer: Option<(IpAddr, u16)>,
    /// Lockstep instead of real time.
    pub lockstep: bool,
    /// Apply the mission's disturbance (false: none, for plain clients).
    pub disturbance: bool,
    /// Impairments of every link.
    pub link_faults: LinkFaults,
    /// Scripted faults, after the mission's own `[[faults]]`.
    pub script: Vec<ScriptedFault>,
    /// A signing key file for every vehicle, instead of the mission's key files (`None`: the
    /// mission's, if it names any). A vehicle with a key signs all it sends and drops all
    /// that is not signed with it.
    pub signing_key: Option<PathBuf>,
    /// The vehicles' firmware: this project's, or stock PX4's Offboard behaviour.
    pub firmware: Firmware,
    /// PX4 parameters every vehicle boots with, each `NAME=VALUE` (`COM_OBL_RC_ACT=5`), as
    /// PX4's `param set`; only with [`Firmware::Px4`]. The operator's, never the companion's:
    /// a safety parameter is not changed behind the operator's back.
    pub px4_params: Vec<String>,
    /// What the vehicles really are and fly in (`--world`); [`World::exact`]: the mission's
    /// model exactly, perfect estimates, still air.
    pub world: World,
}

impl SitlOptions {
    /// PROTOCOL.md's ports on 127.0.0.1, real time, the mission's disturbance.
    pub fn new() -> SitlOptions {
        SitlOptions {
            bind: IpAddr::from([127, 0, 0, 1]),
            port_base: DEFAULT_PORT_BASE,
            peer: Some((IpAddr::from([127, 0, 0, 1]), DEFAULT_PEER_PORT_BASE)),
            lockstep: false,
            disturbance: true,
            link_faults: LinkFaults::default(),
            script: Vec::new(),
            signing_key: None,
            firmware: Firmware::Formation,
            px4_params: Vec::new(),
            world: World::exact(),
        }
    }

    /// Every vehicle on an ephemeral loopback port, talking to whoever talks first.
    pub fn ephemeral() -> SitlOptions {
        SitlOptions { port_base: 0, peer: None, ..SitlOptions::new() }
    }
}

impl Default for SitlOptions {
    fn default() -> Self {
        Self::new()
    }
}

/// A port of vehicle index `index` from a base (0 stays 0: ephemeral).
fn port(base: u16, index: usize) -> Option<u16> {
    if base == 0 {
        return Some(0);
    }
    u16::try_from(usize::from(base) + index).ok()
}

/// Why a mission cannot be hosted.
#[derive(Debug, thiserror::Error)]
pub enum SitlConfigError {
    /// The vehicle model is invalid.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A signing key file could not be used.
    #[error(transparent)]
    Signing(#[from] KeyFileError),
    /// A PX4 parameter setting without `=`.
    #[error("--px4-param {0:?}: expected NAME=VALUE, e.g. COM_OBL_RC_ACT=5")]
    Px4Param(String),
    /// Ports beyond 65535.
    #[error("port base {base} + {vehicles} vehicles exceeds port 65535")]
    Ports {
        /// The port of vehicle 1 (bind or peer).
        base: u16,
        /// How many vehicles the mission has.
        vehicles: usize,
    },
}

/// The world of a mission. `peers`, when given, overrides where each vehicle sends (e.g. the
/// companion's own sockets in `fly --sitl`). A mission whose networks share system ids is no
/// one world: [`world_config_of`] each network's vehicles (`crate::sitl_fleet`).
pub fn world_config(
    mission: &Mission,
    options: &SitlOptions,
    peers: Option<&[SocketAddr]>,
) -> Result<WorldConfig, SitlConfigError> {
    let all: Vec<usize> = (0..mission.vehicles.len()).collect();
    world_config_of(mission, options, peers, &all)
}

/// The world of the mission's vehicles `indices` (mission order; one network's, or all),
/// vehicle `j` of the world being vehicle `indices[j]` of the mission. Vehicle `i` binds
/// `options.port_base + i` (its mission index, so that the networks of one process bind
/// apart); `peers[j]`, when given, is where world vehicle `j` sends, else `options.peer`'s
/// address with its port base plus `i`, or, on a mission's network, that network's
/// `port_base` plus the vehicle's index in the network (where the companion listens). The
/// faults of the mission and of `options.script` that name a vehicle of the world are its own.
pub fn world_config_of(
    mission: &Mission,
    options: &SitlOptions,
    peers: Option<&[SocketAddr]>,
    indices: &[usize],
) -> Result<WorldConfig, SitlConfigError> {
    let model = VehicleModel::new(
        mission.airframe.clone(),
        mission.pd_gains,
        mission.simulation.actuators,
        mission.simulation.integrator,
    )?;
    let mut vehicles = Vec::with_capacity(indices.len());
    for (j, &index) in indices.iter().enumerate() {
        let spec = &mission.vehicles[index];
        let bind_port = port(options.port_base, index)
            .ok_or(SitlConfigError::Ports { base: options.port_base, vehicles: mission.vehicles.len() })?;
        let peer = match peers {
            Some(peers) => peers.get(j).copied(),
            None => peer_of(mission, options, index)?,
        };
        vehicles.push(VehicleConfig {
            system_id: spec.id,
            model: model.clone(),
            initial_position_m: spec.initial_position_m,
            initial_attitude: spec.initial_attitude,
            bind: SocketAddr::new(options.bind, bind_port),
            peer,
        });
    }
    let ids: Vec<u8> = vehicles.iter().map(|v| v.system_id).collect();
    let mut config = WorldConfig::new(vehicles);
    config.dt_s = mission.simulation.dt_s;
    config.pacing = if options.lockstep { SimPacing::Lockstep(LockstepConfig::default()) } else { SimPacing::Realtime };
    config.disturbance = if options.disturbance { mission.disturbance.clone() } else { Disturbance::None };
    config.link_faults = options.link_faults;
    config.origin = mission.origin;
    config.firmware = options.firmware;
    config.px4_params = options
        .px4_params
        .iter()
        .map(|setting| match setting.split_once('=') {
            Some((id, value)) => Ok((id.trim().to_owned(), value.trim().to_owned())),
            None => Err(SitlConfigError::Px4Param(setting.clone())),
        })
        .collect::<Result<_, _>>()?;
    // The mission's fault script first, then the command line's; a world of every vehicle
    // keeps them all (the world refuses one naming no vehicle of its own).
    let whole = indices.len() == mission.vehicles.len();
    let ours = |fault: &ScriptedFault| whole || ids.contains(&fault.system_id());
    config.script =
        mission.faults.iter().map(scripted_fault).chain(options.script.iter().cloned()).filter(ours).collect();
    config.signing_keys = signing_keys(mission, options, indices)?;
    config.physics = options.world.clone();
    Ok(config)
}

/// Where mission vehicle `index` sends without a given peer (see [`world_config_of`]).
fn peer_of(mission: &Mission, options: &SitlOptions, index: usize) -> Result<Option<SocketAddr>, SitlConfigError> {
    let Some((ip, base)) = options.peer else { return Ok(None) };
    let (base, k) = match mission.network_of(index) {
        Some(network) => (network.port_base, mission.index_in_network(index)),
        None => (base, index),
    };
    let port = port(base, k).ok_or(SitlConfigError::Ports { base, vehicles: mission.vehicles.len() })?;
    Ok(Some(SocketAddr::new(ip, port)))
}

/// Each of the vehicles `indices`' signing key, by system id: `options.signing_key` for all, else each
/// vehicle's key file in the mission; a file named twice is read once.
fn signing_keys(
    mission: &Mission,
    options: &SitlOptions,
    indices: &[usize],
) -> Result<BTreeMap<u8, [u8; 32]>, KeyFileError> {
    let mut read: Vec<(&Path, [u8; 32])> = Vec::new();
    let mut keys = BTreeMap::new();
    for &index in indices {
        let spec = &mission.vehicles[index];
        let file = mission.signing.key_files.get(index).and_then(|f| f.as_deref());
        let Some(path) = options.signing_key.as_deref().or(file) else {
            continue;
        };
        let key = match read.iter().find(|(p, _)| *p == path) {
            Some((_, key)) => *key,
            None => {
                let key = *keyfile::load(path)?.bytes();
                read.push((path, key));
                key
            }
        };
        keys.insert(spec.id, key);
    }
    Ok(keys)
}

/// Why a world could not be started for a mission.
#[derive(Debug, thiserror::Error)]
pub enum StartWorldError {
    /// The mission cannot be hosted.
    #[error(transparent)]
    Config(#[from] SitlConfigError),
    /// A companion socket could not be bound.
    #[error("cannot bind a companion socket on 127.0.0.1:0: {0}")]
    CompanionSocket(std::io::Error),
    /// The world refused its configuration or could not bind its own sockets.
    #[error(transparent)]
    World(#[from] SitlError),
}

/// Starts the built-in SITL for `mission`, paired with the companion: binds one companion
/// socket per vehicle on 127.0.0.1:0, builds [`world_config`] with those sockets as the
/// vehicles' peers (the vehicles bind as `options` says: ephemeral loopback ports with
/// [`SitlOptions::ephemeral`]), lets `configure` adjust it, and starts it. Returns the running
/// world and, in the mission's vehicle order, each companion socket with its vehicle's
/// address, ready for [`crate::daemon::run`]. Needs no runtime and returns at once: the world
/// runs on its own thread.
pub fn start_world_for(
    mission: &Mission,
    options: &SitlOptions,
    configure: impl FnOnce(&mut WorldConfig),
) -> Result<(WorldHandle, Vec<VehicleEndpoint>), StartWorldError> {
    let (sockets, peers) = companion_sockets(mission.vehicles.len()).map_err(StartWorldError::CompanionSocket)?;
    let mut config = world_config(mission, options, Some(&peers))?;
    configure(&mut config);
    let world = formation_sitl::world::start_blocking(config)?;
    let endpoints = sockets
        .into_iter()
        .zip(&world.addresses)
        .map(|(socket, address)| VehicleEndpoint { socket, peer: Some(*address) })
        .collect();
    Ok((world, endpoints))
}

/// `n` sockets on 127.0.0.1, ephemeral ports, with their addresses.
fn companion_sockets(n: usize) -> std::io::Result<(Vec<std::net::UdpSocket>, Vec<SocketAddr>)> {
    let sockets =
        (0..n).map(|_| std::net::UdpSocket::bind((Ipv4Addr::LOCALHOST, 0))).collect::<std::io::Result<Vec<_>>>()?;
    let addresses = sockets.iter().map(std::net::UdpSocket::local_addr).collect::<std::io::Result<_>>()?;
    Ok((sockets, addresses))
}

/// The SITL's true poses answer the flight recorder: vehicle `i` of the mission is vehicle
/// `i` of the world ([`world_config`] keeps the mission's order), and an ODOMETRY's
/// `time_usec` is the simulated time of the physics step it was built at.
impl TruthSource for WorldTruth {
    fn true_position(&self, vehicle_index: usize, time_us: u64) -> Option<nalgebra::Vector3<f64>> {
        self.true_pose(vehicle_index, time_us).map(|pose| pose.position_m)
    }
}

/// One line per vehicle of a finished run, for `formation sitl`'s output: the true totals
/// of its received and dropped traffic by reason (SYS_STATUS sends them modulo 2^16), what
/// it sent, the commands it answered, the lockstep barriers it gave up on, and how often a
/// rotor was at a thrust limit while it was armed.
pub fn stats_lines(stats: &WorldStats) -> Vec<String> {
    stats
        .vehicles
        .iter()
        .map(|v| {
            format!(
                "vehicle {} {}; sent {} datagrams ({} refused by the OS); answered {} commands; {} lockstep stalls; a rotor at a limit {:.2} % of {:.1} s armed",
                v.system_id,
                v.counters,
                v.datagrams_sent,
                v.send_errors,
                v.commands,
                v.lockstep_stalls,
                v.saturation_fraction() * 100.0,
                v.armed_steps as f64 * stats.sim_time_s / stats.ticks.max(1) as f64
            )
        })
        .collect()
}

/// The SITL's form of a mission fault (rotors 0-based there, 1-based in missions).
pub fn scripted_fault(fault: &FaultSpec) -> ScriptedFault {
    match *fault {
        FaultSpec::LinkDown { vehicle, from_s, to_s } => ScriptedFault::LinkDown { system_id: vehicle, from_s, to_s },
        FaultSpec::RotorFailure { vehicle, rotor, at_s } => {
            ScriptedFault::RotorFailure { system_id: vehicle, rotor: usize::from(rotor.saturating_sub(1)), at_s }
        }
        FaultSpec::ForgedTelemetry { vehicle, from_s, to_s, offset_m } => {
            ScriptedFault::ForgedTelemetry { system_id: vehicle, from_s, to_s, offset_m }
        }
        FaultSpec::EstimatorReset { vehicle, at_s, position_m, yaw_deg } => {
            ScriptedFault::EstimatorReset { system_id: vehicle, at_s, position_m, yaw_deg }
        }
    }
}

/// Parses a scripted fault: `link-down:ID:FROM_S:TO_S`, `rotor-failure:ID:ROTOR:AT_S`
/// (rotors numbered 1 to 6), `forged-telemetry:ID:FROM_S:TO_S:DX:DY:DZ` (metres, ENU) or
/// `estimator-reset:ID:AT_S:DX:DY:DZ:YAW_DEG` (the estimate's jump: metres ENU, at most
/// [`MAX_RESET_JUMP_M`] long, and degrees within ±180). The error says what is allowed.
pub fn parse_fault(text: &str) -> Result<ScriptedFault, String> {
    let allowed = "expected link-down:ID:FROM_S:TO_S, rotor-failure:ID:ROTOR:AT_S, \
                   forged-telemetry:ID:FROM_S:TO_S:DX:DY:DZ or estimator-reset:ID:AT_S:DX:DY:DZ:YAW_DEG, \
                   e.g. link-down:2:5:6";
    let parts: Vec<&str> = text.split(':').collect();
    let number = |s: &str| s.trim().parse::<f64>().ok().filter(|x| x.is_finite());
    let id = |s: &str| s.trim().parse::<u8>().ok().filter(|id| *id >= 1);
    match parts.as_slice() {
        ["link-down", v, from, to] => match (id(v), number(from), number(to)) {
            (Some(system_id), Some(from_s), Some(to_s)) if 0.0 <= from_s && from_s < to_s => {
                Ok(ScriptedFault::LinkDown { system_id, from_s, to_s })
            }
            _ => Err(format!("{text:?}: {allowed} (ID 1..255, 0 ≤ FROM_S < TO_S)")),
        },
        ["forged-telemetry", v, from, to, dx, dy, dz] => {
            match (id(v), number(from), number(to), number(dx), number(dy), number(dz)) {
                (Some(system_id), Some(from_s), Some(to_s), Some(x), Some(y), Some(z))
                    if 0.0 <= from_s && from_s < to_s =>
                {
                    Ok(ScriptedFault::ForgedTelemetry { system_id, from_s, to_s, offset_m: [x, y, z] })
                }
                _ => Err(format!("{text:?}: {allowed} (ID 1..255, 0 ≤ FROM_S < TO_S, offsets in m)")),
            }
        }
        ["rotor-failure", v, rotor, at] => match (id(v), rotor.trim().parse::<usize>().ok(), number(at)) {
            (Some(system_id), Some(rotor), Some(at_s)) if (1..=6).contains(&rotor) && at_s >= 0.0 => {
                Ok(ScriptedFault::RotorFailure { system_id, rotor: rotor - 1, at_s })
            }
            _ => Err(format!("{text:?}: {allowed} (ROTOR 1..6, AT_S ≥ 0)")),
        },
        ["estimator-reset", v, at, dx, dy, dz, yaw] => {
            match (id(v), number(at), number(dx), number(dy), number(dz), number(yaw)) {
                (Some(system_id), Some(at_s), Some(x), Some(y), Some(z), Some(yaw_deg))
                    if at_s >= 0.0
                        && (x * x + y * y + z * z).sqrt() <= MAX_RESET_JUMP_M
                        && (-180.0..=180.0).contains(&yaw_deg) =>
                {
                    Ok(ScriptedFault::EstimatorReset { system_id, at_s, position_m: [x, y, z], yaw_deg })
                }
                _ => Err(format!(
                    "{text:?}: {allowed} (AT_S ≥ 0, a jump of at most {MAX_RESET_JUMP_M} m, YAW_DEG within ±180)"
                )),
            }
        }
        _ => Err(format!("{text:?}: {allowed}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Mission {
        Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap()
    }

    #[test]
    fn protocol_ports_by_default() {
        let config = world_config(&paper(), &SitlOptions::new(), None).unwrap();
        let binds: Vec<u16> = config.vehicles.iter().map(|v| v.bind.port()).collect();
        let peers: Vec<u16> = config.vehicles.iter().map(|v| v.peer.unwrap().port()).collect();
        assert_eq!(binds, vec![14580, 14581, 14582]);
        assert_eq!(peers, vec![14540, 14541, 14542]);
        assert_eq!(config.dt_s, 0.001);
        assert_ne!(config.disturbance, Disturbance::None);
        assert_eq!(config.origin, formation_sitl::geodesy::GeodeticOrigin::default());
    }

    #[test]
    fn the_missions_origin_reaches_the_vehicles() {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml")).unwrap()
            + "\n[origin]\nlat_deg = -33.8568\nlon_deg = 151.2153\nalt_m = 12.5\n";
        let mission = Mission::parse(&text, std::path::Path::new("origin.toml")).unwrap();
        let config = world_config(&mission, &SitlOptions::ephemeral(), None).unwrap();
        assert_eq!((config.origin.lat_deg, config.origin.lon_deg, config.origin.alt_m), (-33.8568, 151.2153, 12.5));
        let polar = text.replace("lat_deg = -33.8568", "lat_deg = 88.0");
        let error = Mission::parse(&polar, std::path::Path::new("origin.toml")).unwrap_err().to_string();
        assert!(error.contains("origin.lat_deg") && error.contains("88"), "{error}");
    }

    #[test]
    fn ephemeral_ports_and_given_peers() {
        let peers: Vec<SocketAddr> = (0..3).map(|i| SocketAddr::from(([127, 0, 0, 1], 5000 + i))).collect();
        let config =
            world_config(&paper(), &SitlOptions { disturbance: false, ..SitlOptions::ephemeral() }, Some(&peers))
                .unwrap();
        assert!(config.vehicles.iter().all(|v| v.bind.port() == 0));
        assert_eq!(config.vehicles[2].peer, Some(peers[2]));
        assert_eq!(config.disturbance, Disturbance::None);
    }

    #[test]
    fn a_world_started_for_a_mission_talks_to_the_companion_sockets() {
        let options = SitlOptions { disturbance: false, ..SitlOptions::ephemeral() };
        let (world, endpoints) = start_world_for(&paper(), &options, |config| config.duration_s = Some(0.5)).unwrap();
        let addresses = world.addresses.clone();
        let stats = world.join_blocking().unwrap();
        assert_eq!(stats.sim_time_s, 0.5, "the adjusted world ran");
        assert_eq!(endpoints.len(), 3);
        for (endpoint, address) in endpoints.iter().zip(&addresses) {
            assert_eq!(endpoint.peer, Some(*address));
            assert_eq!(endpoint.socket.local_addr().unwrap().ip(), IpAddr::from([127, 0, 0, 1]));
            // The vehicle sent its telemetry to this socket unasked: it is its configured peer.
            endpoint.socket.set_read_timeout(Some(std::time::Duration::from_secs(5))).unwrap();
            let mut buffer = [0u8; 2048];
            let (_, from) = endpoint.socket.recv_from(&mut buffer).expect("telemetry on the companion socket");
            assert_eq!(from, *address);
        }
    }

    #[test]
    fn mission_faults_come_before_command_line_faults() {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml")).unwrap()
            + "\n[[faults]]\nkind = \"link-down\"\nvehicle = 2\nfrom_s = 5.0\nto_s = 7.0\n\n[[faults]]\nkind = \"rotor-failure\"\nvehicle = 3\nrotor = 4\nat_s = 6.0\n";
        let mission = Mission::parse(&text, std::path::Path::new("faults.toml")).unwrap();
        let options = SitlOptions { script: vec![parse_fault("link-down:1:1:2").unwrap()], ..SitlOptions::ephemeral() };
        let config = world_config(&mission, &options, None).unwrap();
        assert_eq!(
            config.script,
            vec![
                ScriptedFault::LinkDown { system_id: 2, from_s: 5.0, to_s: 7.0 },
                ScriptedFault::RotorFailure { system_id: 3, rotor: 3, at_s: 6.0 },
                ScriptedFault::LinkDown { system_id: 1, from_s: 1.0, to_s: 2.0 },
            ]
        );
    }

    #[test]
    fn stats_lines_carry_the_true_totals() {
        use formation_sitl::codec::DropReason;
        use formation_sitl::endpoint::DropCounters;
        use formation_sitl::world::VehicleStats;
        let mut counters = DropCounters { datagrams: 1_000_000, frames: 15, by_reason: [0; DropReason::COUNT] };
        counters.by_reason[DropReason::Garbage.index()] = 999_988;
        counters.by_reason[DropReason::Unsigned.index()] = 3;
        let vehicle = VehicleStats {
            system_id: 2,
            address: "127.0.0.1:14581".parse().unwrap(),
            counters,
            datagrams_sent: 345,
            send_errors: 0,
            commands: 3,
            inbound: Default::default(),
            outbound: Default::default(),
            lockstep_stalls: 0,
            armed_steps: 800,
            saturated_steps: 4,
            forged_frames: 0,
        };
        let stats = WorldStats {
            sim_time_s: 1.0,
            wall_time_s: 1.0,
            ticks: 1000,
            max_lag_s: 0.0,
            lockstep_wait_s: 0.0,
            vehicles: vec![vehicle],
        };
        assert_eq!(
            stats_lines(&stats),
            vec![
                "vehicle 2 received 1000000 datagrams (15 valid frames), dropped 999991 (garbage 999988, truncated 0, \
                 bad-crc 0, unsupported-flags 0, unknown-message 0, invalid-payload 0, wrong-target 0, \
                 invalid-setpoint 0, unsigned 3, mavlink1 0, bad-signature 0, replayed 0, outside-window 0); \
                 sent 345 datagrams (0 refused by the OS); answered 3 commands; 0 lockstep stalls; \
                 a rotor at a limit 0.50 % of 0.8 s armed"
            ]
        );
    }

    #[test]
    fn signing_keys_come_from_the_mission_or_the_command_line() {
        let dir = std::env::temp_dir().join(format!("formation-sitl-keys-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (fleet, own) = (dir.join("fleet.key"), dir.join("v3.key"));
        for (path, byte) in [(&fleet, "11"), (&own, "33")] {
            let _ = std::fs::remove_file(path);
            std::fs::write(path, byte.repeat(32)).unwrap();
            std::fs::set_permissions(path, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
        }
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml")).unwrap()
            + "\n[signing]\nkey_file = \"fleet.key\"\n";
        let text = text.replacen("id = 3\n", "id = 3\nsigning_key_file = \"v3.key\"\n", 1);
        let mission = Mission::parse(&text, &dir.join("signed.toml")).unwrap();
        let keys = world_config(&mission, &SitlOptions::ephemeral(), None).unwrap().signing_keys;
        assert_eq!(keys.into_iter().collect::<Vec<_>>(), vec![(1, [0x11; 32]), (2, [0x11; 32]), (3, [0x33; 32])]);
        let options = SitlOptions { signing_key: Some(own.clone()), ..SitlOptions::ephemeral() };
        let keys = world_config(&paper(), &options, None).unwrap().signing_keys;
        assert_eq!(keys.values().collect::<Vec<_>>(), vec![&[0x33; 32]; 3]);
        assert!(world_config(&paper(), &SitlOptions::ephemeral(), None).unwrap().signing_keys.is_empty());
        std::fs::set_permissions(&own, std::os::unix::fs::PermissionsExt::from_mode(0o644)).unwrap();
        let error = world_config(&paper(), &options, None).unwrap_err().to_string();
        assert!(error.contains("chmod 600") && error.contains("v3.key"), "{error}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn faults_parse_or_say_what_is_allowed() {
        assert_eq!(
            parse_fault("link-down:2:5:6"),
            Ok(ScriptedFault::LinkDown { system_id: 2, from_s: 5.0, to_s: 6.0 })
        );
        assert_eq!(
            parse_fault("rotor-failure:3:4:6.5"),
            Ok(ScriptedFault::RotorFailure { system_id: 3, rotor: 3, at_s: 6.5 })
        );
        assert!(parse_fault("rotor-failure:3:0:6.5").unwrap_err().contains("ROTOR 1..6"));
        assert!(parse_fault("link-down:2:6:5").unwrap_err().contains("FROM_S < TO_S"));
        assert!(parse_fault("smoke").unwrap_err().contains("link-down"));
        assert_eq!(
            parse_fault("estimator-reset:1:6:0.5:0:0:10"),
            Ok(ScriptedFault::EstimatorReset { system_id: 1, at_s: 6.0, position_m: [0.5, 0.0, 0.0], yaw_deg: 10.0 })
        );
        for bad in ["estimator-reset:1:6:8:8:0:10", "estimator-reset:1:6:0:0:0:181", "estimator-reset:1:6:0:0:0"] {
            assert!(parse_fault(bad).unwrap_err().contains("estimator-reset:ID:AT_S"), "{bad}");
        }
        assert!(parse_fault("estimator-reset:1:6:8:8:0:10").unwrap_err().contains("at most 10 m"));
        // A mission's bound is the SITL's: every reset a mission may script, the SITL takes.
        assert_eq!(crate::mission::MAX_ESTIMATOR_RESET_M, MAX_RESET_JUMP_M);
    }
}
