//! The companion's socket for each vehicle of a real (or external SITL) fleet, shared by
//! `fly` and `provision`: bound where `--listen`, `--port-base` and the mission say, or on
//! loopback beside a serial bridge for a vehicle on a serial port.

use anyhow::{anyhow, Context, Result};
use formation::mission::{Endpoint, Mission, UdpAddress};

use crate::cli;

/// Where the vehicles' sockets bind without a `listen` of their own: `--listen` (every
/// interface by default) and `--port-base` (PROTOCOL-vehicle.md's 14540 by default).
pub struct LocalPorts {
    ip: std::net::IpAddr,
    port_base: u16,
    /// Whether `--port-base` was given: a bind error then names it, else the default.
    port_base_given: bool,
}

impl Default for LocalPorts {
    fn default() -> LocalPorts {
        LocalPorts {
            ip: std::net::IpAddr::from([0, 0, 0, 0]),
            port_base: formation::sitl_world::DEFAULT_PEER_PORT_BASE,
            port_base_given: false,
        }
    }
}

impl LocalPorts {
    /// `--listen` and `--port-base` as `fly` and `provision` take them.
    pub fn from_args(args: &cli::ListenArgs) -> Result<LocalPorts> {
        let default = LocalPorts::default();
        let ip = match &args.listen {
            Some(text) => formation::link::address::resolve_host(text).with_context(|| format!("--listen {text}"))?,
            None => default.ip,
        };
        Ok(LocalPorts {
            ip,
            port_base: args.port_base.unwrap_or(default.port_base),
            port_base_given: args.port_base.is_some(),
        })
    }

    /// Where vehicle `index` listens without a `listen` of its own, and where that came from:
    /// its network's `listen` (else `--listen`) and `port_base` + its index in the network;
    /// without `[[networks]]`, `--listen` and `--port-base` + its index in the mission.
    fn default_listen(&self, mission: &Mission, index: usize) -> Result<(std::net::SocketAddr, String)> {
        let Some(network) = mission.network_of(index) else {
            let address = formation::link::address::with_port_base(self.ip, self.port_base, index)
                .ok_or_else(|| anyhow!("{} is past port 65535", self.source(index)))?;
            return Ok((address, self.source(index)));
        };
        let n = mission.networks.list.iter().position(|m| m == network).unwrap_or_default();
        let ip = match &network.listen {
            Some(host) => formation::link::address::resolve_host(host)
                .map_err(|e| anyhow!("networks[{n}].listen = {host:?}: {}", e.reason()))?,
            None => self.ip,
        };
        let k = mission.index_in_network(index);
        // The mission checked the range against 65535.
        let address = formation::link::address::with_port_base(ip, network.port_base, k)
            .ok_or_else(|| anyhow!("networks[{n}].port_base {} + {k} is past port 65535", network.port_base))?;
        Ok((address, format!("networks[{n}].port_base {} + {k}", network.port_base)))
    }

    /// Where the `index`-th vehicle's port came from, for an error binding it.
    fn source(&self, index: usize) -> String {
        if self.port_base_given {
            format!("--port-base {} + {index}", self.port_base)
        } else {
            format!("the default port base {} + {index}; --port-base P moves it", self.port_base)
        }
    }
}

/// One companion socket per vehicle of a real (or external SITL) fleet, bound where the
/// mission says (`vehicles[i].listen`), else on `local` (PROTOCOL-vehicle.md: the i-th vehicle
/// sends to port base + i - 1), sending to `vehicles[i].address` (`None`: learnt from the
/// first frame); host names are resolved here, once.
pub fn vehicle_endpoints(
    mission: &Mission,
    local: &LocalPorts,
) -> Result<(Vec<formation::daemon::VehicleEndpoint>, Vec<formation::link::serial::SerialBridge>)> {
    if mission.has_networks() && local.port_base_given {
        anyhow::bail!(
            "--port-base {}: the mission's [[networks]] give each network its port_base (move a network's ports there)",
            local.port_base
        );
    }
    formation::descriptors::ensure(mission.vehicles.len(), 0)?;
    let mut endpoints = Vec::with_capacity(mission.vehicles.len());
    let mut bridges = Vec::new();
    for (index, link) in mission.links.iter().enumerate() {
        let name = mission.vehicle_name(index);
        if let Some(Endpoint::Serial(device)) = &link.address {
            // The link's socket on loopback, the bridge its vehicle.
            let socket = std::net::UdpSocket::bind((std::net::Ipv4Addr::LOCALHOST, 0))
                .with_context(|| format!("vehicle {name}: binding a loopback socket for its serial link"))?;
            let bridge = formation::link::serial::SerialBridge::start(device, socket.local_addr()?)
                .with_context(|| format!("vehicle {name}: the serial link (vehicles[{index}].address)"))?;
            endpoints.push(formation::daemon::VehicleEndpoint { socket, peer: Some(bridge.address()) });
            bridges.push(bridge);
            continue;
        }
        let resolve = |field: &str, address: &UdpAddress| {
            formation::link::address::resolve_udp(address).map_err(|e| {
                anyhow!("vehicle {name}: vehicles[{index}].{field} = {:?}: {}", address.to_string(), e.reason())
            })
        };
        let peer = match &link.address {
            Some(Endpoint::Udp(address)) => Some(resolve("address", address)?),
            _ => None,
        };
        let (listen, source) = match &link.listen {
            Some(listen) => (resolve("listen", listen)?, format!("vehicles[{index}].listen")),
            None => local.default_listen(mission, index).with_context(|| format!("vehicle {name}"))?,
        };
        let socket = std::net::UdpSocket::bind(listen)
            .with_context(|| format!("vehicle {name}: binding {listen} ({source})"))?;
        endpoints.push(formation::daemon::VehicleEndpoint { socket, peer });
    }
    Ok((endpoints, bridges))
}
