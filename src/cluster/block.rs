//! One shard's part of a mission: the mission of its block of vehicles (`ShardSpec::block`),
//! every per-vehicle list sliced to it, flown with the whole formation's frame before leg 1
//! (`shaper::plan_anchored`), so that its references are the whole mission's for the same
//! vehicles.

use std::ops::Range;

use crate::mission::network::Networks;
use crate::mission::Mission;

/// The mission of `block` (mission order indices, as [`super::ShardSpec::block`] gives):
/// its vehicles, links, autopilots, key files, networks and every leg's shape sliced to
/// the block; everything else (the legs' formation, limits, safety, the `[cluster]`) the
/// whole mission's. Its references are the whole mission's only when planned from the whole
/// formation's first vehicle's start (`shaper::plan_anchored`). `block` must lie within the
/// mission's vehicles (`ShardSpec::block` checks it).
pub fn block_mission(mission: &Mission, block: Range<usize>) -> Mission {
    let mut part = mission.clone();
    part.vehicles = mission.vehicles[block.clone()].to_vec();
    part.links = mission.links[block.clone()].to_vec();
    part.autopilots = mission.autopilots[block.clone()].to_vec();
    part.signing.key_files = mission.signing.key_files[block.clone()].to_vec();
    for (leg, whole) in part.legs.iter_mut().zip(&mission.legs) {
        leg.shape = whole.shape[block.clone()].to_vec();
    }
    if mission.has_networks() {
        part.networks =
            Networks { list: mission.networks.list.clone(), of_vehicle: mission.networks.of_vehicle[block].to_vec() };
    }
    part
}

#[cfg(test)]
mod tests {
    use nalgebra::{UnitQuaternion, Vector3};

    use super::*;
    use crate::cluster::ShardSpec;
    use crate::shaper::{plan_anchored, StartPose};

    fn paper() -> Mission {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml");
        Mission::load(std::path::Path::new(path)).unwrap()
    }

    /// Start poses off the mission's by a few cm and degrees, as measured ones are.
    fn measured(mission: &Mission) -> Vec<StartPose> {
        crate::shaper::expected_starts(&mission.vehicles)
            .into_iter()
            .enumerate()
            .map(|(i, s)| StartPose {
                position_m: s.position_m + Vector3::new(0.013 * i as f64, -0.021, 0.007 * (i + 1) as f64),
                attitude: UnitQuaternion::from_euler_angles(0.01, -0.02 * i as f64, 0.03) * s.attitude,
            })
            .collect()
    }

    #[test]
    fn a_blocks_references_are_the_whole_missions_bit_for_bit() {
        let mission = paper();
        let starts = measured(&mission);
        let whole = mission.references(&starts);
        for shard in ["1/2", "2/2", "2/3", "3/3"] {
            let block = shard.parse::<ShardSpec>().unwrap().block(mission.vehicles.len()).unwrap();
            let part = block_mission(&mission, block.clone());
            assert_eq!(part.vehicle_names(), mission.vehicle_names()[block.clone()].to_vec());
            let planned = plan_anchored(&part.legs, starts[0].position_m, &starts[block.clone()]);
            for (i, reference) in block.clone().zip(&planned) {
                for t_s in [-1.0, 0.0, 0.37, 2.5, 6.001, 11.9, 30.0] {
                    let (a, b) = (reference.at(t_s), whole[i].at(t_s));
                    assert_eq!(a, b, "shard {shard}, vehicle {i}, t = {t_s}");
                }
            }
        }
    }

    #[test]
    fn without_the_anchor_a_later_block_would_plan_another_frame() {
        let mission = paper();
        let starts = measured(&mission);
        let part = block_mission(&mission, 1..3);
        let own = part.references(&starts[1..3]);
        let whole = mission.references(&starts);
        assert_ne!(own[0].at(6.0), whole[1].at(6.0));
    }
}
