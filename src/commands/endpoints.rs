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
    let mut endpoints = Vec::with_capacity(mission.vehicles.len());
    let mut bridges = Vec::new();
    for (index, (spec, link)) in mission.vehicles.iter().zip(&mission.links).enumerate() {
        if let Some(Endpoint::Serial(device)) = &link.address {
            // The link's socket on loopback, the bridge its vehicle.
            let socket = std::net::UdpSocket::bind((std::net::Ipv4Addr::LOCALHOST, 0))
                .with_context(|| format!("vehicle {}: binding a loopback socket for its serial link", spec.id))?;
            let bridge = formation::link::serial::SerialBridge::start(device, socket.local_addr()?)
                .with_context(|| format!("vehicle {}: the serial link (vehicles[{index}].address)", spec.id))?;
            endpoints.push(formation::daemon::VehicleEndpoint { socket, peer: Some(bridge.address()) });
            bridges.push(bridge);
            continue;
        }
        let resolve = |field: &str, address: &UdpAddress| {
            formation::link::address::resolve_udp(address).map_err(|e| {
                anyhow!("vehicle {}: vehicles[{index}].{field} = {:?}: {}", spec.id, address.to_string(), e.reason())
            })
        };
        let peer = match &link.address {
            Some(Endpoint::Udp(address)) => Some(resolve("address", address)?),
            _ => None,
        };
        let (listen, source) = match &link.listen {
            Some(listen) => (resolve("listen", listen)?, format!("vehicles[{index}].listen")),
            None => (
                formation::link::address::with_port_base(local.ip, local.port_base, index)
                    .with_context(|| format!("vehicle {}: {} is past port 65535", spec.id, local.source(index)))?,
                local.source(index),
            ),
        };
        let socket = std::net::UdpSocket::bind(listen)
            .with_context(|| format!("vehicle {}: binding {listen} ({source})", spec.id))?;
        endpoints.push(formation::daemon::VehicleEndpoint { socket, peer });
    }
    Ok((endpoints, bridges))
}
