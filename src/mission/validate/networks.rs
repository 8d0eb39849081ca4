//! The second stage for `[[networks]]` and each vehicle's `network`: names unique and of the
//! allowed form, port ranges within 65535 and apart from each other, the companion's system id
//! per network, and every vehicle on a network that exists (required once there are two).

use std::collections::BTreeMap;

use super::Validator;
use crate::mission::network::{NetworkSpec, Networks};
use crate::mission::schema::{RawNetwork, RawVehicle};
use crate::mission::MissionError;
use crate::shaper::VehicleSpec;

/// The most `[[networks]]` a mission may have: the trace numbers them in a byte, and 255
/// networks of 254 vehicles are 64 770 vehicles, past what one companion flies.
pub(in crate::mission) const MAX_NETWORKS: usize = 255;

/// The form of a network's name, for messages.
const NAME_FORM: &str = "a name of letters, digits, '_' and '-' (a vehicle is named NAME/ID)";

/// The system ids that more than one network's vehicles have, each with the names of its
/// holders (`a/1, b/1`): a leg's `shape` or a fault that names such an id by itself is
/// ambiguous. Empty without `[[networks]]`.
pub(in crate::mission) type SharedIds = BTreeMap<u8, Vec<String>>;

/// Every id held in two networks or more, with its holders' names.
pub(in crate::mission) fn shared_ids(vehicles: &[VehicleSpec], networks: &Networks) -> SharedIds {
    let mut holders: SharedIds = BTreeMap::new();
    for (vehicle, &network) in vehicles.iter().zip(&networks.of_vehicle) {
        holders.entry(vehicle.id).or_default().push(format!("{}/{}", networks.list[network].name, vehicle.id));
    }
    holders.retain(|_, names| names.len() > 1);
    holders
}

impl Validator<'_> {
    /// The `[[networks]]` entries and which one each vehicle is on.
    pub(in crate::mission) fn networks(
        &self,
        raw: &[RawNetwork],
        vehicles: &[RawVehicle],
        fly_system_id: i64,
    ) -> Result<Networks, MissionError> {
        if raw.len() > MAX_NETWORKS {
            let count = format!("{} networks", raw.len());
            return Err(self.invalid("networks", count, format!("at most {MAX_NETWORKS} [[networks]] entries")));
        }
        let mut list: Vec<NetworkSpec> = Vec::with_capacity(raw.len());
        for (n, network) in raw.iter().enumerate() {
            list.push(self.network(n, network, &list, fly_system_id)?);
        }
        let of_vehicle = self.vehicle_networks(vehicles, &list)?;
        self.port_ranges(&list, &of_vehicle)?;
        Ok(Networks { list, of_vehicle })
    }

    /// `networks[n]`: a new name of the allowed form, a listen host, a port base, the
    /// companion's id on it (`fly.system_id` unless given).
    fn network(
        &self,
        n: usize,
        raw: &RawNetwork,
        earlier: &[NetworkSpec],
        fly_system_id: i64,
    ) -> Result<NetworkSpec, MissionError> {
        let key = |field: &str| format!("networks[{n}].{field}");
        let name = raw.name.trim();
        if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
            return Err(self.invalid(key("name"), format!("{:?}", raw.name), NAME_FORM));
        }
        if let Some(other) = earlier.iter().position(|e| e.name == name) {
            return Err(self.invalid(
                key("name"),
                format!("{name:?}"),
                format!("a name no other network has (networks[{other}] has it already)"),
            ));
        }
        let listen = match &raw.listen {
            Some(host) => Some(self.listen_host(&key("listen"), host)?),
            None => None,
        };
        let port_base = u16::try_from(raw.port_base)
            .ok()
            .filter(|p| *p >= 1)
            .ok_or_else(|| self.invalid(key("port_base"), raw.port_base, "a UDP port from 1 to 65535"))?;
        let system_id = match raw.system_id {
            Some(id) => self.mavlink_id(&key("system_id"), id, "system")?,
            // An invalid fly.system_id is refused with its own key when [fly] is checked.
            None => u8::try_from(fly_system_id).unwrap_or(0),
        };
        Ok(NetworkSpec { name: name.to_owned(), listen, port_base, system_id })
    }

    /// A host name or an IP address without a port, as written.
    fn listen_host(&self, key: &str, host: &str) -> Result<String, MissionError> {
        let text = host.trim();
        let literal = text.trim_start_matches('[').trim_end_matches(']').parse::<std::net::IpAddr>().is_ok();
        let name = !text.is_empty() && text.chars().all(|c| c.is_ascii_alphanumeric() || c == '.' || c == '-');
        if !(literal || name) {
            return Err(self.invalid(key, format!("{host:?}"), crate::link::address::HOST_FORM));
        }
        Ok(text.to_owned())
    }

    /// Each vehicle's network: its `network`, which names an entry; absent, the only one
    /// (none without `[[networks]]`); required once the mission has two.
    fn vehicle_networks(&self, vehicles: &[RawVehicle], list: &[NetworkSpec]) -> Result<Vec<usize>, MissionError> {
        let names = || list.iter().map(|n| format!("{:?}", n.name)).collect::<Vec<_>>().join(", ");
        let mut of_vehicle = Vec::with_capacity(if list.is_empty() { 0 } else { vehicles.len() });
        for (index, vehicle) in vehicles.iter().enumerate() {
            let key = format!("vehicles[{index}].network");
            match (&vehicle.network, list.len()) {
                (None, 0) => {}
                (None, 1) => of_vehicle.push(0),
                (None, _) => {
                    return Err(self.invalid(
                        key,
                        "(missing)",
                        format!("the name of this vehicle's network, one of {}: the mission has several", names()),
                    ))
                }
                (Some(name), 0) => {
                    return Err(self.invalid(
                        key,
                        format!("{name:?}"),
                        "no network: the mission has no [[networks]] entry to name",
                    ))
                }
                (Some(name), _) => match list.iter().position(|n| n.name == name.trim()) {
                    Some(n) => of_vehicle.push(n),
                    None => return Err(self.invalid(key, format!("{name:?}"), format!("one of {}", names()))),
                },
            }
        }
        Ok(of_vehicle)
    }

    /// Every network's ports, `port_base + k` for each of its vehicles, within 65535 and
    /// apart from every other network's that binds the same `listen`.
    fn port_ranges(&self, list: &[NetworkSpec], of_vehicle: &[usize]) -> Result<(), MissionError> {
        let count = |n: usize| of_vehicle.iter().filter(|&&v| v == n).count();
        let ranges: Vec<(u32, u32)> = list
            .iter()
            .enumerate()
            .map(|(n, net)| (u32::from(net.port_base), u32::from(net.port_base) + count(n) as u32))
            .collect();
        for (n, network) in list.iter().enumerate() {
            let (start, end) = ranges[n];
            if end > 65536 {
                return Err(self.invalid(
                    format!("networks[{n}].port_base"),
                    network.port_base,
                    format!(
                        "at most {}: its {} vehicles listen on port_base + 0 to + {}",
                        65536 - (end - start),
                        end - start,
                        end - start - 1
                    ),
                ));
            }
            let overlapping = |(m, other): &(usize, &NetworkSpec)| {
                let (s, e) = ranges[*m];
                other.listen == network.listen && start < e && s < end && start != end && s != e
            };
            if let Some((m, other)) = list.iter().enumerate().take(n).find(overlapping) {
                return Err(self.invalid(
                    format!("networks[{n}].port_base"),
                    network.port_base,
                    format!(
                        "a port range apart from network {:?}'s, ports {} to {} on the same listen (this one's vehicles need {} to {})",
                        other.name,
                        ranges[m].0,
                        ranges[m].1 - 1,
                        start,
                        end - 1
                    ),
                ));
            }
        }
        Ok(())
    }

    /// `id` named by itself at `key` (a leg's slot, a fault): one vehicle's, not an id two
    /// networks share.
    pub(in crate::mission) fn one_holder(&self, key: &str, id: u8, shared: &SharedIds) -> Result<(), MissionError> {
        match shared.get(&id) {
            Some(names) => Err(self.invalid(
                key,
                id,
                format!(
                    "the id of one vehicle: {} have it (give the vehicle an id no other network has)",
                    names.join(" and ")
                ),
            )),
            None => Ok(()),
        }
    }
}
