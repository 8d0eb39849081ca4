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
