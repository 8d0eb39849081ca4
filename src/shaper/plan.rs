//! A mission's legs and the reference they make (MATH.md section 4.1): leg 1 starts from the
//! start poses (Assumption 1), each later leg from the previous leg's final reference, after
//! its hold. [`VehicleReference`] chains one vehicle's legs into one function of mission time.

use std::sync::Arc;

use nalgebra::{UnitQuaternion, Vector3};

use super::leg::{LegMotion, LegReference, RigidLeg};
use super::{rotation_vector, FormationSpec, Reference, StartPose, VehicleSpec};

/// How a leg moves the offsets (`legs[k].shape_change`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ShapeChange {
    /// Each offset changes along a straight line in ground axes (the paper's eq. 37): a
    /// formation that turns drives its vehicles through its middle.
    #[default]
    Linear,
    /// The offsets are turned with the formation's attitude S-curve (over `t3`), so every pair
    /// distance is held while the formation turns; a new shape is reached along straight lines
    /// in formation axes.
    Rigid,
}
formation_physics::named_enum!(ShapeChange { Linear => "linear", Rigid => "rigid" });

/// One vehicle's place in a leg's shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FormationSlot {
    /// Desired position in the formation frame `ř_i/f`, m.
    pub offset_m: Vector3<f64>,
    /// Desired attitude relative to the formation frame (`Ď_i/f`), body → formation.
    pub attitude_in_formation: UnitQuaternion<f64>,
}

impl FormationSlot {
    /// The slot `vehicle` names (`offset_m`, `attitude_euler123_deg` of its `[[vehicles]]`).
    pub fn of(vehicle: &VehicleSpec) -> FormationSlot {
        FormationSlot { offset_m: vehicle.offset_m, attitude_in_formation: vehicle.attitude_in_formation }
    }
}

/// One leg of a mission: where the formation goes, in which shape, how, and how long it holds.
#[derive(Debug, Clone, PartialEq)]
pub struct LegSpec {
    /// The formation's final pose and the leg's S-curve times (leg time, s).
    pub formation: FormationSpec,
    /// Every vehicle's slot at the end of the leg, in mission order.
    pub shape: Vec<FormationSlot>,
    /// How the offsets move.
    pub shape_change: ShapeChange,
    /// When the leg starts, s of mission time: the previous leg's motion end plus its hold (0
    /// for the first), or later where `legs[k].start_s` says so.
    pub start_s: f64,
    /// How long the formation holds the leg's final pose after its motion, s (`hold_s`); the
    /// last leg holds to the end of the flight.
    pub hold_s: f64,
}

impl LegSpec {
    /// The one leg of a mission without `[[legs]]`: `formation`, each vehicle's own slot,
    /// `linear`, from t = 0.
    pub fn single(formation: &FormationSpec, vehicles: &[VehicleSpec]) -> LegSpec {
        LegSpec {
            formation: formation.clone(),
            shape: vehicles.iter().map(FormationSlot::of).collect(),
            shape_change: ShapeChange::Linear,
            start_s: 0.0,
            hold_s: 0.0,
        }
    }

    /// A leg that holds every vehicle where `starts` puts it (in the ground-aligned frame of
    /// the first vehicle's start, as before leg 1).
    fn at_rest(anchor_m: Vector3<f64>, starts: &[StartPose]) -> LegSpec {
        let state = FormationState::before_first_leg(anchor_m, starts);
        LegSpec {
            formation: FormationSpec {
                final_position_m: state.reference_point_m,
                final_attitude: state.attitude,
                t1_s: 1.0,
                t2_s: 1.0,
                t3_s: 1.0,
            },
            shape: state.slots,
            shape_change: ShapeChange::Rigid,
            start_s: 0.0,
            hold_s: 0.0,
        }
    }

    /// The longest of the leg's three times, s: the leg's reference is at rest after it.
    pub fn motion_s(&self) -> f64 {
        self.formation.t1_s.max(self.formation.t2_s).max(self.formation.t3_s)
    }

    /// Mission time at which the leg's motion ends, s.
    pub fn motion_end_s(&self) -> f64 {
        self.start_s + self.motion_s()
    }

    /// Mission time from which the leg's shape is the desired one, s (the leg's `t2`).
    pub fn shape_from_s(&self) -> f64 {
        self.start_s + self.formation.t2_s
    }
}

/// The formation's terms where a leg starts (MATH.md section 4.1): its reference point and
/// attitude, and every vehicle's slot. Before leg 1 the formation frame is the ground frame at
/// the first vehicle's start and every vehicle's slot is where it starts.
#[derive(Debug, Clone)]
struct FormationState {
    reference_point_m: Vector3<f64>,
    attitude: UnitQuaternion<f64>,
    slots: Vec<FormationSlot>,
}

impl FormationState {
    /// The ground frame at `anchor_m`: the first vehicle's start, which for a shard's block
    /// is another shard's vehicle.
    fn before_first_leg(reference_point_m: Vector3<f64>, starts: &[StartPose]) -> FormationState {
        let slots = starts
            .iter()
            .map(|s| FormationSlot { offset_m: s.position_m - reference_point_m, attitude_in_formation: s.attitude })
            .collect();
        FormationState { reference_point_m, attitude: UnitQuaternion::identity(), slots }
    }

    /// The formation stopped at `stops`, in the frame `leg` ends in.
    fn stopped_in(leg: &LegSpec, stops: &[StartPose]) -> FormationState {
        let (point_m, attitude) = (leg.formation.final_position_m, leg.formation.final_attitude);
        let slots = stops
            .iter()
            .map(|s| FormationSlot {
                offset_m: attitude.inverse() * (s.position_m - point_m),
                attitude_in_formation: attitude.inverse() * s.attitude,
            })
            .collect();
        FormationState { reference_point_m: point_m, attitude, slots }
    }

    fn after(leg: &LegSpec) -> FormationState {
        FormationState {
            reference_point_m: leg.formation.final_position_m,
            attitude: leg.formation.final_attitude,
            slots: leg.shape.clone(),
        }
    }
}

/// One vehicle's reference over a whole mission: its legs, each from the previous one's end.
/// Cloning shares the legs (one reference count), so a tick's copy costs no allocation.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleReference {
    legs: Arc<[LegReference]>,
}

impl VehicleReference {
    /// The reference at mission time `t_s`: the start pose at rest before 0; within leg `k`
    /// (from its start to the next leg's) that leg's reference; at rest at the last leg's end
    /// after its motion.
    pub fn at(&self, t_s: f64) -> Reference {
        let leg = &self.legs[self.leg_index(t_s)];
        leg.at(t_s - leg.start_s)
    }

    /// Which leg (from 0) holds mission time `t_s`: the last whose start is not after it.
    pub fn leg_index(&self, t_s: f64) -> usize {
        self.legs.partition_point(|leg| leg.start_s <= t_s).saturating_sub(1)
    }

    /// Where the reference ends: the last leg's `ř_f + Ďᵀ_fg ř_i/f`.
    pub fn final_position_m(&self) -> Vector3<f64> {
        self.legs[self.legs.len() - 1].final_position_m
    }

    /// The last leg's desired attitude `q̌_i = q_f ⊗ q_i/f`.
    pub fn final_attitude(&self) -> UnitQuaternion<f64> {
        self.legs[self.legs.len() - 1].final_attitude
    }

    /// The pose the reference starts from at t = 0.
    pub fn start(&self) -> StartPose {
        self.legs[0].start
    }

    /// Mission time at which the last leg's motion ends, s: at rest after it.
    pub fn end_s(&self) -> f64 {
        let last = &self.legs[self.legs.len() - 1];
        last.start_s + last.motion_end_s()
    }
}

/// The references of every vehicle over `legs`, from their start poses (`starts`, mission
/// order, one per vehicle of the legs' shapes). Without legs, each vehicle rests where it starts.
pub fn plan_references(legs: &[LegSpec], starts: &[StartPose]) -> Vec<VehicleReference> {
    plan_anchored(legs, first_start(starts), starts)
}

/// As [`plan_references`], the formation frame before leg 1 at `anchor_m` (ENU, m) instead of
/// the first of `starts`: a block of a mission's vehicles (one shard's, `legs` shapes sliced
/// to them) planned as the whole mission plans them, `anchor_m` its first vehicle's start.
pub fn plan_anchored(legs: &[LegSpec], anchor_m: Vector3<f64>, starts: &[StartPose]) -> Vec<VehicleReference> {
    if legs.is_empty() {
        return plan_anchored(&[LegSpec::at_rest(anchor_m, starts)], anchor_m, starts);
    }
    plan_from(legs, FormationState::before_first_leg(anchor_m, starts), starts)
}

fn first_start(starts: &[StartPose]) -> Vector3<f64> {
    starts.first().map(|s| s.position_m).unwrap_or_else(Vector3::zeros)
}

/// The references of every vehicle over `legs` (a mission's legs from some leg on, each at its
/// own `start_s`) from where the formation stopped (`stops`: each vehicle's reference pose
/// then): the operator's skip to a leg. The stopped formation is taken in the frame the leg
/// before them (`before`) ends in (its final point and attitude), every vehicle's slot its stop
/// in that frame, so a rigid leg turns from that attitude and a linear one moves every offset
/// from where it stopped; without `before`, as [`plan_references`] from the start poses.
pub fn replan_references(legs: &[LegSpec], before: Option<&LegSpec>, stops: &[StartPose]) -> Vec<VehicleReference> {
    let formation = match before {
        Some(leg) => FormationState::stopped_in(leg, stops),
        None => FormationState::before_first_leg(first_start(stops), stops),
    };
    if legs.is_empty() {
        return plan_references(&[], stops);
    }
    plan_from(legs, formation, stops)
}

/// The references over `legs` from `formation`'s state and every vehicle's pose (`starts`).
fn plan_from(legs: &[LegSpec], mut formation: FormationState, starts: &[StartPose]) -> Vec<VehicleReference> {
    let mut per_vehicle: Vec<Vec<LegReference>> = vec![Vec::with_capacity(legs.len()); starts.len()];
    let mut poses = starts.to_vec();
    for leg in legs {
        for (i, (pose, out)) in poses.iter_mut().zip(&mut per_vehicle).enumerate() {
            let reference = leg_reference(leg, &formation, i, *pose);
            let end = reference.at(reference.motion_end_s());
            *pose = end.pose();
            out.push(reference);
        }
        formation = FormationState::after(leg);
    }
    per_vehicle.into_iter().map(|legs| VehicleReference { legs: legs.into() }).collect()
}

/// Vehicle `i`'s reference over `leg`, from the formation's state and its own pose where the
/// leg starts.
fn leg_reference(leg: &LegSpec, from: &FormationState, i: usize, start: StartPose) -> LegReference {
    let f = &leg.formation;
    // A shape that lacks the vehicle (the parser refuses one) keeps its slot.
    let slot = leg.shape.get(i).copied().unwrap_or(from.slots[i]);
    let offset_ground_m = f.final_attitude * slot.offset_m;
    let final_attitude = f.final_attitude * slot.attitude_in_formation;
    let motion = match leg.shape_change {
        ShapeChange::Linear => LegMotion::Linear {
            shape_change_m: offset_ground_m - (start.position_m - from.reference_point_m),
            rotation_vector_rad: rotation_vector(&(start.attitude.inverse() * final_attitude)),
        },
        ShapeChange::Rigid => {
            let before = from.slots[i];
            LegMotion::Rigid(RigidLeg {
                reference_point_start_m: from.reference_point_m,
                formation_start: from.attitude,
                formation_rotation_rad: rotation_vector(&(from.attitude.inverse() * f.final_attitude)),
                offset_start_m: before.offset_m,
                offset_change_m: slot.offset_m - before.offset_m,
                attitude_in_formation_start: before.attitude_in_formation,
                rotation_in_formation_rad: rotation_vector(
                    &(before.attitude_in_formation.inverse() * slot.attitude_in_formation),
                ),
            })
        }
    };
    LegReference {
        start_s: leg.start_s,
        start,
        formation_travel_m: f.final_position_m - from.reference_point_m,
        t1_s: f.t1_s,
        t2_s: f.t2_s,
        t3_s: f.t3_s,
        motion,
        final_position_m: f.final_position_m + offset_ground_m,
        final_attitude,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn starts() -> Vec<StartPose> {
        let turned = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3);
        vec![
            StartPose { position_m: Vector3::new(1.0, 2.0, 0.0), attitude: UnitQuaternion::identity() },
            StartPose { position_m: Vector3::new(-1.0, 0.5, 0.2), attitude: turned },
        ]
    }

    #[test]
    fn without_legs_every_vehicle_rests_where_it_starts() {
        for (reference, start) in plan_references(&[], &starts()).iter().zip(starts()) {
            for t_s in [-1.0, 0.0, 0.5, 3.0] {
                let r = reference.at(t_s);
                assert!((r.position_m - start.position_m).norm() < 1e-15, "{t_s}");
                assert!(r.attitude.angle_to(&start.attitude) < 1e-12);
                assert!(r.velocity_mps.norm() == 0.0 && r.angular_velocity_radps.norm() < 1e-15);
            }
        }
    }

    #[test]
    fn a_shape_short_of_a_vehicle_keeps_that_vehicles_slot() {
        let mut leg = LegSpec::at_rest(first_start(&starts()), &starts());
        leg.formation.final_position_m += Vector3::new(0.0, 0.0, 5.0);
        leg.shape.truncate(1);
        let references = plan_references(&[leg], &starts());
        let end = references[1].at(10.0);
        assert!((end.position_m - (starts()[1].position_m + Vector3::new(0.0, 0.0, 5.0))).norm() < 1e-12);
    }

    #[test]
    fn a_skip_flies_the_later_legs_from_where_the_formation_stopped_to_the_same_ends() {
        let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/tour.toml"));
        let tour = crate::mission::Mission::load(path).unwrap();
        let starts = crate::shaper::expected_starts(&tour.vehicles);
        let planned = plan_references(&tour.legs, &starts);
        // Stopped 5 s into the rigid turn (leg 1), then leg 2 at once.
        let stopped_s = 12.0;
        let stops = crate::shaper::poses_at(&planned, stopped_s);
        let skipped = replan_references(&tour.legs[2..], Some(&tour.legs[1]), &stops);
        let leg2 = &tour.legs[2];
        for ((original, replanned), stop) in planned.iter().zip(&skipped).zip(&stops) {
            let first = replanned.at(leg2.start_s);
            assert!((first.position_m - stop.position_m).norm() < 1e-12, "leg 2 starts where it stopped");
            assert!(first.attitude.angle_to(&stop.attitude) < 1e-12 && first.velocity_mps.norm() < 1e-12);
            assert!((replanned.at(leg2.start_s - 1.0).position_m - stop.position_m).norm() < 1e-12, "at rest before");
            let end_s = leg2.motion_end_s() + leg2.start_s;
            let (a, b) = (original.at(end_s), replanned.at(end_s));
            assert!((a.position_m - b.position_m).norm() < 1e-9, "the square reached as planned");
            assert!(a.attitude.angle_to(&b.attitude) < 1e-9);
        }
    }
}
