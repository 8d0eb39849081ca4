//! A mission's MAVLink networks (`[[networks]]`): each an 8-bit system id namespace with its
//! own addressing, so that a fleet larger than one network's 254 vehicles flies from one
//! companion. Without `[[networks]]` the mission is one network, and every vehicle is named by
//! its system id alone, exactly as before networks existed.

use super::Mission;

/// One `[[networks]]` entry, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NetworkSpec {
    /// Unique in the mission, `[A-Za-z0-9_-]+`: a vehicle is named `NAME/ID`.
    pub name: String,
    /// Where the companion binds this network's sockets: a host name or an IP address, as
    /// written (resolved when `fly` binds); `None`: `fly --listen` (every interface by
    /// default).
    pub listen: Option<String>,
    /// The companion listens for this network's vehicle `k` (`k` its index among this
    /// network's vehicles, in mission order, from 0) on `port_base + k`; the whole range is
    /// within 1..=65535.
    pub port_base: u16,
    /// The companion's own system id on this network (`fly.system_id` unless given): no
    /// vehicle of this network has it.
    pub system_id: u8,
}

/// The networks of a mission and which one each vehicle is on.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Networks {
    /// The `[[networks]]` entries in file order; empty: the mission is one network, named by
    /// ids alone.
    pub list: Vec<NetworkSpec>,
    /// Each vehicle's network, an index into `list`, in mission order; empty when `list` is.
    pub of_vehicle: Vec<usize>,
}

impl Mission {
    /// Whether the mission declares `[[networks]]`: its vehicles are then named `NAME/ID`.
    pub fn has_networks(&self) -> bool {
        !self.networks.list.is_empty()
    }

    /// Vehicle `index`'s network (mission order), `None` without `[[networks]]`.
    pub fn network_of(&self, index: usize) -> Option<&NetworkSpec> {
        self.networks.of_vehicle.get(index).map(|&n| &self.networks.list[n])
    }

    /// Vehicle `index`'s name in every message, summary and record: `NAME/ID` (`north/17`)
    /// in a mission with networks, else its system id (`17`).
    pub fn vehicle_name(&self, index: usize) -> String {
        let id = self.vehicles[index].id;
        match self.network_of(index) {
            Some(network) => format!("{}/{id}", network.name),
            None => id.to_string(),
        }
    }

    /// Every vehicle's [`Mission::vehicle_name`], in mission order.
    pub fn vehicle_names(&self) -> Vec<String> {
        (0..self.vehicles.len()).map(|i| self.vehicle_name(i)).collect()
    }

    /// The companion's system id on vehicle `index`'s link: its network's `system_id`, else
    /// `fly.system_id`.
    pub fn companion_system_id(&self, index: usize) -> u8 {
        self.network_of(index).map_or(self.fly.system_id, |n| n.system_id)
    }

    /// The vehicles of each network (mission indices, in mission order), networks in file
    /// order; one group of every vehicle without `[[networks]]`. A network without vehicles
    /// has an empty group.
    pub fn network_groups(&self) -> Vec<Vec<usize>> {
        if !self.has_networks() {
            return vec![(0..self.vehicles.len()).collect()];
        }
        let mut groups = vec![Vec::new(); self.networks.list.len()];
        for (index, &network) in self.networks.of_vehicle.iter().enumerate() {
            groups[network].push(index);
        }
        groups
    }

    /// Vehicle `index`'s place among its network's vehicles, from 0 (its mission index
    /// without `[[networks]]`): its port is the network's `port_base` plus this.
    pub fn index_in_network(&self, index: usize) -> usize {
        match self.networks.of_vehicle.get(index) {
            Some(&network) => self.networks.of_vehicle[..index].iter().filter(|&&n| n == network).count(),
            None => index,
        }
    }
}

/// How a vehicle is named in messages and records: its system id (`17`), or on a mission's
/// network `NAME/ID` (`north/17`). In JSON a number for the first (as every record wrote
/// before networks existed), a string for the second.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum VehicleName {
    /// A mission without `[[networks]]`: the id alone.
    Id(u8),
    /// A vehicle of network `network`.
    Named {
        /// The network's `name`.
        network: std::sync::Arc<str>,
        /// The vehicle's system id on it.
        id: u8,
    },
}

impl VehicleName {
    /// The vehicle's MAVLink system id.
    pub fn id(&self) -> u8 {
        match self {
            VehicleName::Id(id) | VehicleName::Named { id, .. } => *id,
        }
    }
}

/// Id 0, which no vehicle has: the name of a record not yet filled in.
impl Default for VehicleName {
    fn default() -> VehicleName {
        VehicleName::Id(0)
    }
}

impl From<u8> for VehicleName {
    fn from(id: u8) -> VehicleName {
        VehicleName::Id(id)
    }
}

impl PartialEq<u8> for VehicleName {
    fn eq(&self, other: &u8) -> bool {
        matches!(self, VehicleName::Id(id) if id == other)
    }
}

/// Honours width and alignment (`{:>7}` right-aligns a name in a table, as it did an id).
impl std::fmt::Display for VehicleName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            VehicleName::Id(id) => f.pad(&id.to_string()),
            VehicleName::Named { network, id } => f.pad(&format!("{network}/{id}")),
        }
    }
}

impl std::str::FromStr for VehicleName {
    type Err = String;

    /// `17` or `north/17`.
    fn from_str(text: &str) -> Result<VehicleName, String> {
        let id = |s: &str| s.parse::<u8>().ok().filter(|id| *id >= 1);
        let bad = || format!("{text:?}: a vehicle's name is its system id (1 to 255) or NETWORK/ID, e.g. north/17");
        match text.split_once('/') {
            None => id(text).map(VehicleName::Id).ok_or_else(bad),
            Some((network, rest)) if !network.is_empty() => {
                id(rest).map(|id| VehicleName::Named { network: network.into(), id }).ok_or_else(bad)
            }
            Some(_) => Err(bad()),
        }
    }
}

impl serde::Serialize for VehicleName {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            VehicleName::Id(id) => serializer.serialize_u8(*id),
            named => serializer.collect_str(named),
        }
    }
}

impl<'de> serde::Deserialize<'de> for VehicleName {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<VehicleName, D::Error> {
        #[derive(serde::Deserialize)]
        #[serde(untagged)]
        enum Either {
            Id(u8),
            Text(String),
        }
        match Either::deserialize(deserializer)? {
            Either::Id(id) => Ok(VehicleName::Id(id)),
            Either::Text(text) => text.parse().map_err(serde::de::Error::custom),
        }
    }
}

impl Mission {
    /// Vehicle `index`'s [`VehicleName`] (mission order).
    pub fn vehicle_label(&self, index: usize) -> VehicleName {
        let id = self.vehicles[index].id;
        match self.network_of(index) {
            Some(network) => VehicleName::Named { network: network.name.as_str().into(), id },
            None => VehicleName::Id(id),
        }
    }

    /// Every vehicle's [`VehicleName`], in mission order.
    pub fn vehicle_labels(&self) -> Vec<VehicleName> {
        (0..self.vehicles.len()).map(|i| self.vehicle_label(i)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_name_is_a_number_in_json_alone_and_a_string_on_a_network() {
        let plain = VehicleName::Id(17);
        let named = VehicleName::Named { network: "north".into(), id: 17 };
        assert_eq!(serde_json::to_string(&plain).unwrap(), "17");
        assert_eq!(serde_json::to_string(&named).unwrap(), "\"north/17\"");
        assert_eq!(serde_json::from_str::<VehicleName>("17").unwrap(), plain);
        assert_eq!(serde_json::from_str::<VehicleName>("\"north/17\"").unwrap(), named);
        assert_eq!((plain.to_string(), named.to_string(), named.id()), ("17".into(), "north/17".into(), 17));
        assert_eq!((format!("{plain:>4}"), format!("{named:>9}")), ("  17".into(), " north/17".into()));
        for bad in ["\"north/0\"", "\"/3\"", "\"north/256\"", "\"x\""] {
            let error = serde_json::from_str::<VehicleName>(bad).unwrap_err().to_string();
            assert!(error.contains("NETWORK/ID"), "{bad}: {error}");
        }
    }
}
