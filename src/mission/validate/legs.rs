//! The second stage for the mission's motion: `[formation]` or `[[legs]]` into the legs the
//! shaper chains (MATH.md section 4.1), and `[limits]` into the envelope `check` certifies.
//! Every leg's error names `legs[k]` and the key.

use nalgebra::{UnitQuaternion, Vector2};

use super::super::limits::{doubled_area, self_intersects};
use super::networks::SharedIds;
use super::{number, Validator, MAX_MISSION_S, MISSION_LENGTH};
use crate::mission::schema::{RawFormation, RawGeofence, RawLeg, RawLimits, RawSlot, RawVehicle};
use crate::mission::{Geofence, Limits, MissionError};
use crate::shaper::{FormationSlot, FormationSpec, LegSpec, ShapeChange, VehicleSpec};

/// The most legs a mission may have: `check` samples every one, and a show of a thousand
/// formation changes is a different kind of file.
pub(in crate::mission) const MAX_LEGS: usize = 1000;

impl Validator<'_> {
    /// The mission's legs: its `[formation]` as one leg, or its `[[legs]]`; not both, not
    /// neither. `vehicles` carry their ids (their slots are filled in from the first leg).
    pub(in crate::mission) fn legs(
        &self,
        formation: Option<&RawFormation>,
        legs: &[RawLeg],
        raw_vehicles: &[RawVehicle],
        vehicles: (&[VehicleSpec], &SharedIds),
    ) -> Result<Vec<LegSpec>, MissionError> {
        match (formation, legs.is_empty()) {
            (Some(_), false) => Err(self.invalid(
                "legs",
                format!("{} legs", legs.len()),
                "no [[legs]] beside [formation]: a mission is one [formation] (one leg) or a list of [[legs]]",
            )),
            (None, true) => Err(MissionError::MissingSection {
                path: self.path.to_owned(),
                section: "[formation] (or [[legs]])".to_owned(),
            }),
            (Some(f), true) => {
                let formation = self.formation(f)?;
                let shape = self.own_slots(raw_vehicles, "a [formation] mission")?;
                Ok(vec![LegSpec { formation, shape, shape_change: ShapeChange::Linear, start_s: 0.0, hold_s: 0.0 }])
            }
            (None, false) => self.leg_list(legs, raw_vehicles, vehicles),
        }
    }

    fn formation(&self, f: &RawFormation) -> Result<FormationSpec, MissionError> {
        Ok(FormationSpec {
            final_position_m: self.finite3("formation.final_position_m", f.final_position_m)?,
            final_attitude: self.euler_deg("formation.final_attitude_euler123_deg", f.final_attitude_euler123_deg)?,
            t1_s: self.duration("formation.t1_s", f.t1_s, MAX_MISSION_S, MISSION_LENGTH)?,
            t2_s: self.duration("formation.t2_s", f.t2_s, MAX_MISSION_S, MISSION_LENGTH)?,
            t3_s: self.duration("formation.t3_s", f.t3_s, MAX_MISSION_S, MISSION_LENGTH)?,
        })
    }

    /// Every vehicle's `offset_m` and `attitude_euler123_deg`, which `what` needs.
    fn own_slots(&self, raw: &[RawVehicle], what: &str) -> Result<Vec<FormationSlot>, MissionError> {
        let missing = |i: usize, key: &str| {
            self.invalid(
                format!("vehicles[{i}].{key}"),
                "(missing)",
                format!("the vehicle's place in the formation: {what} needs every vehicle's offset_m and attitude_euler123_deg"),
            )
        };
        raw.iter()
            .enumerate()
            .map(|(i, v)| {
                let offset = v.offset_m.ok_or_else(|| missing(i, "offset_m"))?;
                let attitude = v.attitude_euler123_deg.ok_or_else(|| missing(i, "attitude_euler123_deg"))?;
                Ok(FormationSlot {
                    offset_m: self.finite3(&format!("vehicles[{i}].offset_m"), offset)?,
                    attitude_in_formation: self.euler_deg(&format!("vehicles[{i}].attitude_euler123_deg"), attitude)?,
                })
            })
            .collect()
    }

    fn leg_list(
        &self,
        raw: &[RawLeg],
        raw_vehicles: &[RawVehicle],
        vehicles: (&[VehicleSpec], &SharedIds),
    ) -> Result<Vec<LegSpec>, MissionError> {
        if raw.len() > MAX_LEGS {
            return Err(self.invalid("legs", format!("{} legs", raw.len()), format!("at most {MAX_LEGS} legs")));
        }
        let mut legs: Vec<LegSpec> = Vec::with_capacity(raw.len());
        for (k, leg) in raw.iter().enumerate() {
            let previous = legs.last();
            let shape = match (&leg.shape, previous) {
                (Some(slots), _) => self.shape(k, slots, vehicles, previous.map(|p| &p.shape[..]))?,
                (None, Some(p)) => p.shape.clone(),
                (None, None) => self.own_slots(raw_vehicles, "legs[0] without a shape")?,
            };
            legs.push(self.leg(k, leg, previous, shape)?);
        }
        let last = &legs[legs.len() - 1];
        let end_s = last.motion_end_s() + last.hold_s;
        if end_s > MAX_MISSION_S {
            return Err(self.invalid(
                format!("legs[{}].hold_s", legs.len() - 1),
                number(last.hold_s),
                format!("legs that end by {MAX_MISSION_S} s (these end at {} s: {MISSION_LENGTH})", number(end_s)),
            ));
        }
        Ok(legs)
    }

    /// Leg `k`: its pose and times, and when it starts (the previous leg's motion end plus its
    /// hold, or the later `start_s` it gives).
    fn leg(
        &self,
        k: usize,
        leg: &RawLeg,
        previous: Option<&LegSpec>,
        shape: Vec<FormationSlot>,
    ) -> Result<LegSpec, MissionError> {
        let key = |field: &str| format!("legs[{k}].{field}");
        let final_attitude = match leg.final_attitude_euler123_deg {
            Some(angles) => self.euler_deg(&key("final_attitude_euler123_deg"), angles)?,
            None => previous.map_or_else(UnitQuaternion::identity, |p| p.formation.final_attitude),
        };
        let formation = FormationSpec {
            final_position_m: self.finite3(&key("final_position_m"), leg.final_position_m)?,
            final_attitude,
            t1_s: self.duration(&key("t1_s"), leg.t1_s, MAX_MISSION_S, MISSION_LENGTH)?,
            t2_s: self.duration(&key("t2_s"), leg.t2_s, MAX_MISSION_S, MISSION_LENGTH)?,
            t3_s: self.duration(&key("t3_s"), leg.t3_s, MAX_MISSION_S, MISSION_LENGTH)?,
        };
        let hold_s = self.duration_or_zero(&key("hold_s"), leg.hold_s, MAX_MISSION_S, MISSION_LENGTH)?;
        let earliest_s = previous.map_or(0.0, |p| p.motion_end_s() + p.hold_s);
        let start_s = match leg.start_s {
            None => earliest_s,
            Some(s) if s.is_finite() && s >= earliest_s && s <= MAX_MISSION_S => s,
            Some(s) => {
                let after = match previous {
                    None => "0 s".to_owned(),
                    Some(_) => format!("the end of legs[{}] and its hold, {} s", k - 1, number(earliest_s)),
                };
                return Err(self.invalid(
                    key("start_s"),
                    number(s),
                    format!(
                        "a time from {after} to {MAX_MISSION_S} s: legs fly in the order written, one after the other"
                    ),
                ));
            }
        };
        let spec = LegSpec { formation, shape, shape_change: leg.shape_change, start_s, hold_s };
        if spec.motion_end_s() > MAX_MISSION_S {
            return Err(self.invalid(
                key("start_s"),
                number(start_s),
                format!(
                    "a leg that ends by {MAX_MISSION_S} s (this one ends at {} s: {MISSION_LENGTH})",
                    number(spec.motion_end_s())
                ),
            ));
        }
        Ok(spec)
    }

    /// Leg `k`'s `shape`: one slot for every vehicle of the mission, each once; an attitude
    /// left out is the vehicle's attitude in the previous leg's formation.
    fn shape(
        &self,
        k: usize,
        slots: &[RawSlot],
        (vehicles, shared): (&[VehicleSpec], &SharedIds),
        previous: Option<&[FormationSlot]>,
    ) -> Result<Vec<FormationSlot>, MissionError> {
        let ids: Vec<String> = vehicles.iter().map(|v| v.id.to_string()).collect();
        let mut out: Vec<Option<FormationSlot>> = vec![None; vehicles.len()];
        for (j, slot) in slots.iter().enumerate() {
            let key = |field: &str| format!("legs[{k}].shape[{j}].{field}");
            let Some(i) = vehicles.iter().position(|v| i64::from(v.id) == slot.id) else {
                return Err(self.invalid(
                    key("id"),
                    slot.id,
                    format!("a vehicle of the mission (ids {})", ids.join(", ")),
                ));
            };
            self.one_holder(&key("id"), vehicles[i].id, shared)?;
            if out[i].is_some() {
                return Err(self.invalid(key("id"), slot.id, "each vehicle once in a leg's shape"));
            }
            let attitude_in_formation = match (slot.attitude_euler123_deg, previous) {
                (Some(angles), _) => self.euler_deg(&key("attitude_euler123_deg"), angles)?,
                (None, Some(previous)) => previous[i].attitude_in_formation,
                (None, None) => {
                    return Err(self.invalid(
                        key("attitude_euler123_deg"),
                        "(missing)",
                        "the vehicle's attitude in the formation: the first leg's shape gives every vehicle's",
                    ))
                }
            };
            out[i] =
                Some(FormationSlot { offset_m: self.finite3(&key("offset_m"), slot.offset_m)?, attitude_in_formation });
        }
        out.into_iter()
            .zip(vehicles)
            .map(|(slot, v)| {
                slot.ok_or_else(|| {
                    self.invalid(
                        format!("legs[{k}].shape"),
                        format!("{} entries", slots.len()),
                        format!(
                            "a slot for every vehicle of the mission (ids {}): vehicle {} has none",
                            ids.join(", "),
                            v.id
                        ),
                    )
                })
            })
            .collect()
    }

    /// The last leg's shape is reached before the flight ends (`duration_s` of `key`): the
    /// shape error is measured from each leg's `t2` to its end, and a window that is empty
    /// measures nothing.
    pub(in crate::mission) fn shape_within(
        &self,
        legs: &[LegSpec],
        key: &str,
        duration_s: f64,
        single: bool,
    ) -> Result<(), MissionError> {
        let k = legs.len() - 1;
        let last = &legs[k];
        if last.shape_from_s() < duration_s {
            return Ok(());
        }
        let by_s = number(duration_s - last.start_s);
        let (t2_key, which) = if single {
            ("formation.t2_s".to_owned(), format!("the formation must reach its shape by {by_s} s"))
        } else {
            (
                format!("legs[{k}].t2_s"),
                format!("the last leg, which starts at {} s, must reach its shape by {by_s} s", number(last.start_s)),
            )
        };
        Err(self.invalid(
            t2_key,
            number(last.formation.t2_s),
            format!(
                "a shape time that ends before the flight does ({key} = {} s): {which}, or no instant of it measures \
                 the shape error",
                number(duration_s),
            ),
        ))
    }

    /// `[limits]`: each bound a finite number > 0, and the geofence a box or a prism.
    pub(in crate::mission) fn limits(&self, raw: &RawLimits) -> Result<Limits, MissionError> {
        let optional = |key: &str, x: Option<f64>| x.map(|x| self.positive(&format!("limits.{key}"), x)).transpose();
        Ok(Limits {
            max_altitude_m: raw.max_altitude_m.map(|x| self.finite("limits.max_altitude_m", x)).transpose()?,
            max_speed_mps: optional("max_speed_mps", raw.max_speed_mps)?,
            max_acceleration_mps2: optional("max_acceleration_mps2", raw.max_acceleration_mps2)?,
            max_angular_rate_degps: optional("max_angular_rate_degps", raw.max_angular_rate_degps)?,
            geofence: raw.geofence.as_ref().map(|g| self.geofence(g)).transpose()?,
        })
    }

    fn geofence(&self, g: &RawGeofence) -> Result<Geofence, MissionError> {
        const KINDS: &str = "either min_m and max_m (a box) or polygon_m with floor_m and ceiling_m (a prism)";
        match (g.min_m, g.max_m, &g.polygon_m, g.floor_m, g.ceiling_m) {
            (Some(min), Some(max), None, None, None) => {
                let (min_m, max_m) =
                    (self.finite3("limits.geofence.min_m", min)?, self.finite3("limits.geofence.max_m", max)?);
                if let Some(j) = (0..3).find(|&j| min_m[j] >= max_m[j]) {
                    return Err(self.invalid(
                        format!("limits.geofence.max_m[{j}]"),
                        number(max_m[j]),
                        format!("more than min_m[{j}] = {}", number(min_m[j])),
                    ));
                }
                Ok(Geofence::Box { min_m, max_m })
            }
            (None, None, Some(polygon), Some(floor), Some(ceiling)) => self.prism(polygon, floor, ceiling),
            _ => Err(self.invalid("limits.geofence", "these keys", KINDS)),
        }
    }

    fn prism(&self, polygon: &[[f64; 2]], floor: f64, ceiling: f64) -> Result<Geofence, MissionError> {
        let floor_m = self.finite("limits.geofence.floor_m", floor)?;
        let ceiling_m = self.finite("limits.geofence.ceiling_m", ceiling)?;
        if ceiling_m <= floor_m {
            return Err(self.invalid(
                "limits.geofence.ceiling_m",
                number(ceiling_m),
                format!("more than floor_m = {}", number(floor_m)),
            ));
        }
        if !(3..=1000).contains(&polygon.len()) {
            return Err(self.invalid(
                "limits.geofence.polygon_m",
                format!("{} vertices", polygon.len()),
                "3 to 1000 vertices",
            ));
        }
        let mut vertices_m = Vec::with_capacity(polygon.len());
        for (j, v) in polygon.iter().enumerate() {
            let key = format!("limits.geofence.polygon_m[{j}]");
            vertices_m.push(Vector2::new(self.finite(&key, v[0])?, self.finite(&key, v[1])?));
        }
        if self_intersects(&vertices_m) || doubled_area(&vertices_m).abs() < 1e-9 {
            return Err(self.invalid(
                "limits.geofence.polygon_m",
                format!("{} vertices", polygon.len()),
                "a simple polygon with an area: no two edges cross",
            ));
        }
        Ok(Geofence::Polygon { vertices_m, floor_m, ceiling_m })
    }
}

/// The slots of `legs[0]`: what each vehicle's `offset_m` and `attitude_in_formation` say.
pub(in crate::mission) fn fill_first_slots(vehicles: &mut [VehicleSpec], legs: &[LegSpec]) {
    for (vehicle, slot) in vehicles.iter_mut().zip(&legs[0].shape) {
        vehicle.offset_m = slot.offset_m;
        vehicle.attitude_in_formation = slot.attitude_in_formation;
    }
}
