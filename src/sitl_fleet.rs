//! The built-in SITL for every network of a mission: one `formation-sitl` world per network
//! (a world's system ids are unique, a mission's only within each network), each vehicle
//! with its network's id, all in this process. Without `[[networks]]` the fleet is the one
//! world [`crate::sitl_world::world_config`] builds, exactly as before networks existed.
//! Used by `formation sitl`, `formation fly --sitl`, the flight tests and the benchmarks.

use std::net::SocketAddr;

use formation_sitl::world::{SitlError, WorldConfig, WorldHandle, WorldStats, WorldTruth};

use crate::daemon::VehicleEndpoint;
use crate::mission::Mission;
use crate::record::TruthSource;
use crate::sitl_world::{world_config_of, SitlConfigError, SitlOptions, StartWorldError};

/// The running worlds of a mission's networks.
pub struct SitlFleet {
    /// One world per network with vehicles, networks in file order.
    pub worlds: Vec<WorldHandle>,
    /// Each mission vehicle's `(world, index in that world)`, in mission order.
    places: Vec<(usize, usize)>,
}

/// The configuration of each network's world (networks without vehicles have none), in file
/// order, with the mission indices of its vehicles. `peers`, when given, is where each
/// mission vehicle sends (mission order).
pub fn fleet_configs(
    mission: &Mission,
    options: &SitlOptions,
    peers: Option<&[SocketAddr]>,
) -> Result<Vec<(WorldConfig, Vec<usize>)>, SitlConfigError> {
    mission
        .network_groups()
        .into_iter()
        .filter(|group| !group.is_empty())
        .map(|group| {
            let own: Option<Vec<SocketAddr>> = peers.map(|p| group.iter().map(|&i| p[i]).collect());
            world_config_of(mission, options, own.as_deref(), &group).map(|config| (config, group))
        })
        .collect()
}

/// Starts the built-in SITL for every network of `mission`, paired with the companion: one
/// companion socket per vehicle on 127.0.0.1:0 (the vehicles' peers), one world per network
/// built by [`fleet_configs`], each adjusted by `configure` (with its network's index among
/// the worlds) and started. Returns the fleet and, in mission order, each companion socket
/// with its vehicle's address, ready for [`crate::daemon::run`]. Raises the soft descriptor
/// limit first if the fleet needs it ([`crate::descriptors::ensure`]).
pub fn start_fleet_for(
    mission: &Mission,
    options: &SitlOptions,
    mut configure: impl FnMut(usize, &mut WorldConfig),
) -> Result<(SitlFleet, Vec<VehicleEndpoint>), StartWorldError> {
    let n = mission.vehicles.len();
    crate::descriptors::ensure(n, n).map_err(|e| StartWorldError::CompanionSocket(std::io::Error::other(e)))?;
    let sockets = (0..n)
        .map(|_| std::net::UdpSocket::bind((std::net::Ipv4Addr::LOCALHOST, 0)))
        .collect::<std::io::Result<Vec<_>>>()
        .map_err(StartWorldError::CompanionSocket)?;
    let peers: Vec<SocketAddr> = sockets
        .iter()
        .map(std::net::UdpSocket::local_addr)
        .collect::<std::io::Result<_>>()
        .map_err(StartWorldError::CompanionSocket)?;
    let mut worlds = Vec::new();
    let mut places = vec![(0, 0); n];
    for (w, (mut config, group)) in fleet_configs(mission, options, Some(&peers))?.into_iter().enumerate() {
        configure(w, &mut config);
        for (j, &index) in group.iter().enumerate() {
            places[index] = (w, j);
        }
        worlds.push(formation_sitl::world::start_blocking(config)?);
    }
    let fleet = SitlFleet { worlds, places };
    let endpoints = sockets
        .into_iter()
        .zip(fleet.addresses())
        .map(|(socket, address)| VehicleEndpoint { socket, peer: Some(address) })
        .collect();
    Ok((fleet, endpoints))
}

impl SitlFleet {
    /// Every vehicle's address, in mission order.
    pub fn addresses(&self) -> Vec<SocketAddr> {
        self.places.iter().map(|&(w, j)| self.worlds[w].addresses[j]).collect()
    }

    /// Asks every world to stop.
    pub fn shutdown(&self) {
        self.worlds.iter().for_each(WorldHandle::shutdown);
    }

    /// Whether every world has stopped.
    pub fn finished(&self) -> bool {
        self.worlds.iter().all(WorldHandle::finished)
    }

    /// The true poses, when the worlds simulate a world that is not exact (as
    /// [`WorldHandle::truth`]): mission vehicle `i` answered by its network's world.
    pub fn truth(&self) -> Option<FleetTruth> {
        let worlds = self.worlds.iter().map(WorldHandle::truth).collect::<Option<Vec<_>>>()?;
        Some(FleetTruth { worlds, places: self.places.clone() })
    }

    /// Waits for every world to stop; each one's figures, in network order.
    pub async fn join(self) -> Result<Vec<WorldStats>, SitlError> {
        let mut stats = Vec::with_capacity(self.worlds.len());
        for world in self.worlds {
            stats.push(world.join().await?);
        }
        Ok(stats)
    }
}

/// The true poses of a fleet's worlds, by mission index.
pub struct FleetTruth {
    worlds: Vec<WorldTruth>,
    places: Vec<(usize, usize)>,
}

impl TruthSource for FleetTruth {
    fn true_position(&self, vehicle_index: usize, time_us: u64) -> Option<nalgebra::Vector3<f64>> {
        let &(w, j) = self.places.get(vehicle_index)?;
        self.worlds[w].true_position(j, time_us)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn networks() -> Mission {
        Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/networks.toml"))).unwrap()
    }

    #[test]
    fn each_network_is_a_world_sending_where_its_network_listens() {
        let configs = fleet_configs(&networks(), &SitlOptions::new(), None).unwrap();
        assert_eq!(configs.len(), 2);
        let ids = |c: &WorldConfig| c.vehicles.iter().map(|v| v.system_id).collect::<Vec<_>>();
        let binds = |c: &WorldConfig| c.vehicles.iter().map(|v| v.bind.port()).collect::<Vec<_>>();
        let peers = |c: &WorldConfig| c.vehicles.iter().map(|v| v.peer.unwrap().port()).collect::<Vec<_>>();
        assert_eq!((ids(&configs[0].0), ids(&configs[1].0)), (vec![1, 2], vec![1, 2]));
        assert_eq!((configs[0].1.clone(), configs[1].1.clone()), (vec![0, 1], vec![2, 3]));
        // Bound by mission index, apart; sending to each network's port_base + k.
        assert_eq!((binds(&configs[0].0), binds(&configs[1].0)), (vec![14580, 14581], vec![14582, 14583]));
        assert_eq!((peers(&configs[0].0), peers(&configs[1].0)), (vec![14540, 14541], vec![14640, 14641]));
    }

    #[test]
    fn a_fleet_of_two_networks_talks_to_the_companion_sockets_in_mission_order() {
        let options = SitlOptions { disturbance: false, ..SitlOptions::ephemeral() };
        let (fleet, endpoints) = start_fleet_for(&networks(), &options, |_, c| c.duration_s = Some(0.3)).unwrap();
        assert_eq!((fleet.worlds.len(), endpoints.len()), (2, 4));
        let addresses = fleet.addresses();
        for (endpoint, address) in endpoints.iter().zip(&addresses) {
            assert_eq!(endpoint.peer, Some(*address));
        }
        // The third endpoint is b/1's: its world's first vehicle.
        assert_eq!(addresses[2], fleet.worlds[1].addresses[0]);
        let socket = &endpoints[2].socket;
        socket.set_read_timeout(Some(std::time::Duration::from_secs(5))).unwrap();
        let mut buffer = [0u8; 300];
        let (_, from) = socket.recv_from(&mut buffer).unwrap();
        assert_eq!(from, addresses[2], "b/1 sends to its own companion socket");
        let stats = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap().block_on(fleet.join());
        assert_eq!(stats.unwrap().len(), 2);
    }
}
