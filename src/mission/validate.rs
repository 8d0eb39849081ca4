//! The second stage of loading a mission: the schema as read turned into a [`Mission`], one
//! section at a time; every error names the mission file, the key path, the bad value and
//! what is allowed.

use std::path::{Path, PathBuf};

use formation_physics::airframe::Airframe;
use formation_physics::attitude::quaternion_from_euler123;
use formation_physics::disturbance::Disturbance;
use formation_physics::flight_control::PdGains;
use formation_physics::geodesy::GeodeticOrigin;
use nalgebra::{Matrix3, UnitQuaternion, Vector3, Vector6};

use super::schema::*;
use super::*;
use crate::guidance::uncertainty::{
    external_acceleration_bound, minimum_gain_for, model_error_bound, MotionPeaks, Uncertainty,
};
use crate::guidance::GuidanceGains;
use crate::shaper::{LegSpec, VehicleSpec};
use networks::SharedIds;

mod cluster;
mod legs;
mod networks;

/// A number as a message shows it: as written for everyday magnitudes, in exponent form
/// beyond (`1e308`, not three hundred digits).
fn number(x: f64) -> String {
    if x.is_finite() && x != 0.0 && !(1e-6..1e15).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        x.to_string()
    }
}

/// The longest mission, trajectory phase, hold or fault time, s: an hour is longer than any
/// multirotor flies on one battery.
const MAX_MISSION_S: f64 = 3600.0;
const MISSION_LENGTH: &str = "no multirotor flies an hour on one battery";
/// The slowest motor and propeller this airframe model accepts, s.
const MAX_ROTOR_TIME_CONSTANT_S: f64 = 0.5;
const LINK_WAIT: &str = "a link silent longer is lost";
const PREFLIGHT_LENGTH: &str = "a minute of telemetry measures any link";
const LIFECYCLE_WAIT: &str = "a lifecycle step waits at most ten minutes";
/// The largest `px4.max_open_loop_drift_m` accepted, m: beyond it the bound says nothing a
/// formation could use.
const MAX_OPEN_LOOP_DRIFT_M: f64 = 100.0;
/// The cell voltages `safety.min_battery_v_per_cell` may bound, V: from below any LiPo's
/// discharge cut-off to a LiHV cell's full charge.
const CELL_VOLTAGE_V: (f64, f64) = (2.5, 4.35);
/// The most cells in series of a pack `safety.battery_cells` names (as a world file's
/// `[battery] cells`, and BATTERY_STATUS's ten cells and four extension cells).
const MAX_BATTERY_CELLS: u8 = 14;

/// `safety.min_battery_percent`, `safety.min_battery_v_per_cell` and `safety.battery_cells`,
/// checked.
type BatteryBounds = (Option<f64>, Option<f64>, Option<u8>);

/// The second stage: turns the raw schema into a [`Mission`], one section at a time. Every
/// error names the mission file (`path`) and the key path of the bad value.
pub(super) struct Validator<'a> {
    pub(super) path: &'a Path,
}

/// Checks of single values, shared by the sections.
impl Validator<'_> {
    fn invalid(
        &self,
        key: impl Into<String>,
        value: impl std::fmt::Display,
        allowed: impl Into<String>,
    ) -> MissionError {
        MissionError::Invalid {
            path: self.path.to_owned(),
            key: key.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }

    fn finite(&self, key: &str, x: f64) -> Result<f64, MissionError> {
        if x.is_finite() {
            Ok(x)
        } else {
            Err(self.invalid(key, x, "a finite number"))
        }
    }

    fn positive(&self, key: &str, x: f64) -> Result<f64, MissionError> {
        if x.is_finite() && x > 0.0 {
            Ok(x)
        } else {
            Err(self.invalid(key, number(x), "a finite number > 0"))
        }
    }

    /// A time in `(0, max_s]`: every time and duration of a mission has a physical upper bound,
    /// so `check`, `simulate` and `fly` finish in bounded time on any file.
    fn duration(&self, key: &str, x: f64, max_s: f64, what: &str) -> Result<f64, MissionError> {
        if x.is_finite() && x > 0.0 && x <= max_s {
            Ok(x)
        } else {
            Err(self.invalid(key, number(x), format!("a time from 0 (excluded) to {max_s} s ({what})")))
        }
    }

    /// A time in `[0, max_s]`.
    fn duration_or_zero(&self, key: &str, x: f64, max_s: f64, what: &str) -> Result<f64, MissionError> {
        if x.is_finite() && (0.0..=max_s).contains(&x) {
            Ok(x.max(0.0))
        } else {
            Err(self.invalid(key, number(x), format!("a time from 0 to {max_s} s ({what})")))
        }
    }

    fn fraction(&self, key: &str, x: f64) -> Result<f64, MissionError> {
        if (0.0..=1.0).contains(&x) {
            Ok(x)
        } else {
            Err(self.invalid(key, number(x), "a fraction from 0 to 1"))
        }
    }

    /// A telemetry rate a vehicle is asked for, Hz: 0 (off) to 1000 (one sample a millisecond,
    /// the fastest a MAVLink interval in µs of a PX4 stream is served at).
    fn rate_or_off(&self, key: &str, x: f64) -> Result<f64, MissionError> {
        if x.is_finite() && (0.0..=1000.0).contains(&x) {
            Ok(x.max(0.0))
        } else {
            Err(self.invalid(key, number(x), "a rate from 0 (off) to 1000 Hz"))
        }
    }

    fn non_negative(&self, key: &str, x: f64) -> Result<f64, MissionError> {
        if x.is_finite() && x >= 0.0 {
            Ok(x)
        } else {
            Err(self.invalid(key, number(x), "a finite number ≥ 0"))
        }
    }

    /// `check` applied to every component; the error's key is `key[j]`.
    fn each<const N: usize>(
        &self,
        key: &str,
        v: [f64; N],
        check: fn(&Self, &str, f64) -> Result<f64, MissionError>,
    ) -> Result<[f64; N], MissionError> {
        for (j, x) in v.iter().enumerate() {
            check(self, &format!("{key}[{j}]"), *x)?;
        }
        Ok(v)
    }

    fn finite3(&self, key: &str, v: [f64; 3]) -> Result<Vector3<f64>, MissionError> {
        self.each(key, v, Self::finite).map(Vector3::from)
    }

    fn positive3(&self, key: &str, v: [f64; 3]) -> Result<Vector3<f64>, MissionError> {
        self.each(key, v, Self::positive).map(Vector3::from)
    }

    fn non_negative3(&self, key: &str, v: [f64; 3]) -> Result<Vector3<f64>, MissionError> {
        self.each(key, v, Self::non_negative).map(Vector3::from)
    }

    /// Euler 1-2-3 angles in degrees, each within ±360°, as a quaternion.
    fn euler_deg(&self, key: &str, v: [f64; 3]) -> Result<UnitQuaternion<f64>, MissionError> {
        let v = self.finite3(key, v)?;
        for j in 0..3 {
            if v[j].abs() > 360.0 {
                return Err(self.invalid(format!("{key}[{j}]"), v[j], "an angle in degrees within [-360, 360]"));
            }
        }
        Ok(quaternion_from_euler123(v.x.to_radians(), v.y.to_radians(), v.z.to_radians()))
    }

    /// An optional `HOST:PORT`, parsed; the link resolves a host name when it binds.
    fn udp(&self, key: &str, text: &Option<String>) -> Result<Option<UdpAddress>, MissionError> {
        match text {
            None => Ok(None),
            Some(text) => {
                endpoint::parse_udp(text).map(Some).map_err(|e| self.invalid(key, format!("{text:?}"), e.reason()))
            }
        }
    }

    /// A MAVLink system or component id, 1..=255.
    fn mavlink_id(&self, key: &str, id: i64, what: &str) -> Result<u8, MissionError> {
        u8::try_from(id)
            .ok()
            .filter(|id| *id >= 1)
            .ok_or_else(|| self.invalid(key, id, format!("a MAVLink {what} id from 1 to 255")))
    }
}

/// The sections, in file order; a section that depends on another is checked after it, so
/// the first error reported is the first in that order.
impl Validator<'_> {
    pub(super) fn mission(&self, raw: RawMission) -> Result<Mission, MissionError> {
        if raw.name.trim().is_empty() {
            return Err(self.invalid("name", "\"\"", "a non-empty name"));
        }
        let networks = self.networks(&raw.networks, &raw.vehicles, raw.fly.system_id)?;
        let (mut vehicles, links) = self.vehicles(&raw.vehicles, &networks, raw.fly.system_id)?;
        let shared = networks::shared_ids(&vehicles, &networks);
        let legs = self.legs(raw.formation.as_ref(), &raw.legs, &raw.vehicles, (&vehicles, &shared))?;
        legs::fill_first_slots(&mut vehicles, &legs);
        let airframe = self.airframe(&raw.airframe)?;
        let pd_gains = self.flight_control(&raw.flight_control)?;
        let disturbance = self.disturbance(&raw.disturbance)?;
        let uncertainty = self.uncertainty(&raw.uncertainty)?;
        let stated = (uncertainty, motion_peaks(&uncertainty, &legs, &vehicles, &airframe));
        let guidance = self.guidance(&raw.guidance, &disturbance, &airframe, pd_gains, stated)?;
        let simulation = self.simulation(&raw.simulation)?;
        let safety = self.safety(&raw.safety)?;
        let fly = self.fly(&raw.fly, simulation.duration_s)?;
        let single = raw.legs.is_empty();
        self.shape_within(&legs, "simulation.duration_s", simulation.duration_s, single)?;
        self.shape_within(&legs, "fly.duration_s", fly.duration_s, single)?;
        let limits = self.limits(&raw.limits)?;
        let faults = self.faults(&raw.faults, (&vehicles, &shared))?;
        self.rotors_follow(&airframe, &legs, &simulation)?;
        let origin = self.origin(raw.origin)?;
        let signing = self.signing(raw.signing.as_ref(), &raw.vehicles)?;
        let vehicle_count = raw.vehicles.len();
        let autopilots = raw.vehicles.iter().map(|v| v.autopilot.unwrap_or(fly.autopilot)).collect();
        Ok(Mission {
            autopilots,
            name: raw.name,
            vehicles,
            links,
            legs,
            limits,
            airframe,
            pd_gains,
            guidance,
            disturbance,
            simulation,
            safety,
            fly,
            faults,
            origin,
            signing,
            px4: self.px4(&raw.px4)?,
            networks,
            cluster: self.cluster(raw.cluster.as_ref(), vehicle_count)?,
        })
    }

    /// The rotors must follow the trajectory: their time constant a tenth of its shortest phase
    /// at most (an S-curve of `T` changes its acceleration every `T/3`), and resolved by the
    /// physics step.
    fn rotors_follow(
        &self,
        airframe: &Airframe,
        legs: &[LegSpec],
        simulation: &SimulationSpec,
    ) -> Result<(), MissionError> {
        let tau = airframe.rotor_time_constant_s;
        let shortest = |leg: &LegSpec| leg.formation.t1_s.min(leg.formation.t2_s).min(leg.formation.t3_s);
        let (k, leg) = legs
            .iter()
            .enumerate()
            .min_by(|a, b| shortest(a.1).total_cmp(&shortest(b.1)))
            .expect("a mission has a leg");
        let (formation, shortest_s) = (&leg.formation, shortest(leg));
        let which = if legs.len() == 1 { "formation".to_owned() } else { format!("legs[{k}]") };
        if tau > shortest_s / 30.0 {
            return Err(self.invalid(
                "airframe.rotor_time_constant_s",
                tau,
                format!(
                    "at most {:.4} s: a tenth of the shortest trajectory phase ({which} t1/t2/t3 = {}/{}/{} s, \
                     phases of a third of that), or the rotors cannot follow it",
                    shortest_s / 30.0,
                    formation.t1_s,
                    formation.t2_s,
                    formation.t3_s
                ),
            ));
        }
        if tau > 0.0 && simulation.dt_s > 2.0 * tau {
            return Err(self.invalid(
                "simulation.dt_s",
                simulation.dt_s,
                format!("at most twice airframe.rotor_time_constant_s = {tau} s, so the step resolves the rotor lag"),
            ));
        }
        Ok(())
    }

    /// At least one vehicle; ids unique within their network and not the companion's own
    /// there (`networks[n].system_id`, else `fly.system_id`, given raw: the `[fly]` section is
    /// checked later). Each vehicle's addresses are parsed beside it, into `links`.
    fn vehicles(
        &self,
        raw: &[RawVehicle],
        networks: &Networks,
        fly_system_id: i64,
    ) -> Result<(Vec<VehicleSpec>, Vec<VehicleLink>), MissionError> {
        if raw.is_empty() {
            return Err(self.invalid("vehicles", "[]", "at least one [[vehicles]] entry"));
        }
        let mut vehicles: Vec<VehicleSpec> = Vec::with_capacity(raw.len());
        let mut links = Vec::with_capacity(raw.len());
        // Per network (one without [[networks]]): the mission index holding each id.
        let mut holders = vec![[None::<usize>; 256]; networks.list.len().max(1)];
        for (index, v) in raw.iter().enumerate() {
            let network = networks.of_vehicle.get(index).copied();
            let companion = network.map_or(fly_system_id, |n| i64::from(networks.list[n].system_id));
            let id = self.vehicle_id(index, v.id, &mut holders[network.unwrap_or(0)], companion, networks, network)?;
            let (vehicle, link) = self.vehicle(index, id, v)?;
            vehicles.push(vehicle);
            links.push(link);
        }
        Ok((vehicles, links))
    }

    /// `vehicles[index].id`: a MAVLink system id no earlier vehicle of its network has
    /// (`holders`, updated), other than the companion's there.
    fn vehicle_id(
        &self,
        index: usize,
        id: i64,
        holders: &mut [Option<usize>; 256],
        companion_id: i64,
        networks: &Networks,
        network: Option<usize>,
    ) -> Result<u8, MissionError> {
        let key = format!("vehicles[{index}].id");
        let checked = self.mavlink_id(&key, id, "system")?;
        let name = network.map(|n| networks.list[n].name.as_str());
        if let Some(other) = holders[usize::from(checked)] {
            let allowed = match name {
                Some(name) => format!("an id unique in network {name:?} (vehicles[{other}] has it already)"),
                None => format!("a unique id (vehicles[{other}] has it already)"),
            };
            return Err(self.invalid(key, id, allowed));
        }
        if id == companion_id {
            let allowed = match network {
                Some(n) => format!(
                    "an id other than the companion's on network {:?}, networks[{n}].system_id (else fly.system_id) = {companion_id}",
                    networks.list[n].name
                ),
                None => format!("an id other than the companion's fly.system_id = {companion_id}"),
            };
            return Err(self.invalid(key, id, allowed));
        }
        holders[usize::from(checked)] = Some(index);
        Ok(checked)
    }

    /// One `[[vehicles]]` entry but its id: the poses and its link. A serial address is
    /// checked first (before the poses, as it always was), a UDP one after them.
    fn vehicle(&self, index: usize, id: u8, v: &RawVehicle) -> Result<(VehicleSpec, VehicleLink), MissionError> {
        let key = |field: &str| format!("vehicles[{index}].{field}");
        let serial = match v.address.as_deref().and_then(endpoint::parse_serial) {
            Some(parsed) => Some(parsed.map_err(|e| {
                self.invalid(key("address"), format!("{:?}", v.address.as_deref().unwrap_or_default()), e)
            })?),
            None => None,
        };
        let vehicle = VehicleSpec {
            id,
            initial_position_m: self.finite3(&key("initial_position_m"), v.initial_position_m)?,
            initial_attitude: self.euler_deg(&key("initial_attitude_euler123_deg"), v.initial_attitude_euler123_deg)?,
            // The first leg's slot, filled in once the legs are read.
            offset_m: Vector3::zeros(),
            attitude_in_formation: UnitQuaternion::identity(),
        };
        Ok((vehicle, self.link(index, v, serial)?))
    }

    /// `vehicles[index].address` (the serial device already parsed, if it is one) and
    /// `.listen`, parsed: the link layer resolves a host name when `fly` binds.
    fn link(&self, index: usize, v: &RawVehicle, serial: Option<SerialDevice>) -> Result<VehicleLink, MissionError> {
        let key = |field: &str| format!("vehicles[{index}].{field}");
        let address = match serial {
            Some(device) => Some(Endpoint::Serial(device)),
            None => self.udp(&key("address"), &v.address)?.map(Endpoint::Udp),
        };
        Ok(VehicleLink { address, listen: self.udp(&key("listen"), &v.listen)? })
    }

    /// A fully actuated airframe (tilted rotors) whose rotors can lift it.
    fn airframe(&self, a: &RawAirframe) -> Result<Airframe, MissionError> {
        let tilt_deg = a.tilt_deg;
        if !(tilt_deg.is_finite() && tilt_deg.abs() >= 1.0 && tilt_deg.abs() <= 60.0) {
            return Err(self.invalid(
                "airframe.tilt_deg",
                tilt_deg,
                "a tilt from 1 to 60 degrees (0 is not fully actuated)",
            ));
        }
        let airframe = Airframe {
            mass_kg: self.positive("airframe.mass_kg", a.mass_kg)?,
            inertia_kgm2: Matrix3::from_diagonal(&self.positive3("airframe.inertia_diag_kgm2", a.inertia_diag_kgm2)?),
            arm_length_m: self.positive("airframe.arm_length_m", a.arm_length_m)?,
            tilt_rad: tilt_deg.to_radians(),
            drag_torque_per_thrust_m: self
                .non_negative("airframe.drag_torque_per_thrust_m", a.drag_torque_per_thrust_m)?,
            rotor_time_constant_s: self.duration_or_zero(
                "airframe.rotor_time_constant_s",
                a.rotor_time_constant_s,
                MAX_ROTOR_TIME_CONSTANT_S,
                "a motor and propeller reach their thrust in tens of milliseconds",
            )?,
            rotor_max_thrust_n: self.positive("airframe.rotor_max_thrust_n", a.rotor_max_thrust_n)?,
            rotor_min_thrust_n: self.non_negative("airframe.rotor_min_thrust_n", a.rotor_min_thrust_n)?,
        };
        if airframe.rotor_min_thrust_n >= airframe.rotor_max_thrust_n {
            return Err(self.invalid(
                "airframe.rotor_min_thrust_n",
                airframe.rotor_min_thrust_n,
                format!("less than airframe.rotor_max_thrust_n = {}", airframe.rotor_max_thrust_n),
            ));
        }
        self.rotors_lift(&airframe, tilt_deg)?;
        Ok(airframe)
    }

    /// Six rotors at `tilt_deg` (as written) lift the airframe: each hover thrust below the
    /// rotor's maximum.
    fn rotors_lift(&self, airframe: &Airframe, tilt_deg: f64) -> Result<(), MissionError> {
        let hover = airframe.hover_thrusts_n(formation_physics::plant::GRAVITY_MPS2)[0];
        if hover >= airframe.rotor_max_thrust_n {
            // Which figure is wrong: a mass more than twice what the rotors lift is the mass
            // (a slip of a digit); one just beyond it is rotors too weak for the vehicle.
            let liftable_kg = airframe.mass_kg * airframe.rotor_max_thrust_n / hover;
            return Err(if airframe.mass_kg > 2.0 * liftable_kg {
                self.invalid(
                    "airframe.mass_kg",
                    airframe.mass_kg,
                    format!(
                        "less than the {liftable_kg:.3} kg six rotors of airframe.rotor_max_thrust_n = {} N at \
                         {tilt_deg}° tilt can hover (this mass needs {hover:.3} N per rotor)",
                        airframe.rotor_max_thrust_n
                    ),
                )
            } else {
                self.invalid(
                    "airframe.rotor_max_thrust_n",
                    airframe.rotor_max_thrust_n,
                    format!(
                        "more than the hover thrust per rotor, {hover:.3} N, for airframe.mass_kg = {} at {tilt_deg}° tilt",
                        airframe.mass_kg
                    ),
                )
            });
        }
        Ok(())
    }

    fn flight_control(&self, fc: &RawFlightControl) -> Result<PdGains, MissionError> {
        Ok(PdGains {
            k1: self.positive3("flight_control.k1", fc.k1)?,
            k2: self.positive3("flight_control.k2", fc.k2)?,
            k3: self.positive3("flight_control.k3", fc.k3)?,
            k4: self.positive3("flight_control.k4", fc.k4)?,
        })
    }

    fn disturbance(&self, d: &RawDisturbance) -> Result<Disturbance, MissionError> {
        Ok(match *d {
            RawDisturbance::None => Disturbance::None,
            RawDisturbance::Cosine { amplitude, angular_frequency_radps, phase_step_deg } => {
                let amplitude = Vector6::from(self.each("disturbance.amplitude", amplitude, Self::finite)?);
                let angular_frequency_radps =
                    self.non_negative("disturbance.angular_frequency_radps", angular_frequency_radps)?;
                if !phase_step_deg.is_finite() {
                    return Err(self.invalid(
                        "disturbance.phase_step_deg",
                        phase_step_deg,
                        "a finite angle in degrees",
                    ));
                }
                Disturbance::Cosine { amplitude, angular_frequency_radps, phase_step_rad: phase_step_deg.to_radians() }
            }
            RawDisturbance::Constant { value } => {
                Disturbance::Constant(Vector6::from(self.each("disturbance.value", value, Self::finite)?))
            }
            RawDisturbance::BoundedRandom { bound, max_frequency_hz, seed } => Disturbance::BoundedRandom {
                bound: Vector6::from(self.each("disturbance.bound", bound, Self::non_negative)?),
                max_frequency_hz: self.positive("disturbance.max_frequency_hz", max_frequency_hz)?,
                seed,
            },
        })
    }

    /// The bounds default to the disturbance model's own; `K` is given or computed from them.
    /// `[uncertainty]`: fractions in [0, 0.9], a rotor lag uncertainty from 0 to 1 s, a wind
    /// and a drag area ≥ 0.
    fn uncertainty(&self, u: &RawUncertainty) -> Result<Uncertainty, MissionError> {
        let fraction = |key: &str, x: f64| {
            if (0.0..=0.9).contains(&x) {
                Ok(x)
            } else {
                Err(self.invalid(key, x, "a fraction from 0 to 0.9 (0.2: within ±20 % of the airframe's)"))
            }
        };
        let rotor_time_constant_s = self.non_negative("uncertainty.rotor_time_constant_s", u.rotor_time_constant_s)?;
        if rotor_time_constant_s > 1.0 {
            return Err(self.invalid(
                "uncertainty.rotor_time_constant_s",
                rotor_time_constant_s,
                "a time from 0 to 1 s",
            ));
        }
        Ok(Uncertainty {
            mass_fraction: fraction("uncertainty.mass_fraction", u.mass_fraction)?,
            inertia_fraction: fraction("uncertainty.inertia_fraction", u.inertia_fraction)?,
            rotor_time_constant_s,
            wind_mps: self.non_negative("uncertainty.wind_mps", u.wind_mps)?,
            drag_area_m2: self.non_negative("uncertainty.drag_area_m2", u.drag_area_m2)?,
            velocity_noise_mps: self.non_negative("uncertainty.velocity_noise_mps", u.velocity_noise_mps)?,
            estimator_delay_ms: self.estimator_delay_ms(u.estimator_delay_ms)?,
        })
    }

    /// `uncertainty.estimator_delay_ms`: 0 to 1000 ms.
    fn estimator_delay_ms(&self, x: f64) -> Result<f64, MissionError> {
        let delay = self.non_negative("uncertainty.estimator_delay_ms", x)?;
        if delay > 1000.0 {
            return Err(self.invalid("uncertainty.estimator_delay_ms", delay, "a delay from 0 to 1000 ms"));
        }
        Ok(delay)
    }

    fn guidance(
        &self,
        g: &RawGuidance,
        disturbance: &Disturbance,
        airframe: &Airframe,
        pd: PdGains,
        (uncertainty, peaks): (Uncertainty, MotionPeaks),
    ) -> Result<GuidanceSpec, MissionError> {
        let model_bound = disturbance.bound();
        let force_bound_n = match g.force_bound_n {
            Some(v) => self.non_negative3("guidance.force_bound_n", v)?,
            None => Vector3::new(model_bound[0], model_bound[1], model_bound[2]),
        };
        let torque_bound_nm = match g.torque_bound_nm {
            Some(v) => self.non_negative3("guidance.torque_bound_nm", v)?,
            None => Vector3::new(model_bound[3], model_bound[4], model_bound[5]),
        };
        let external = external_acceleration_bound(&force_bound_n, &torque_bound_nm, airframe);
        let model_error_bound = model_error_bound(&uncertainty, airframe, &external, &peaks);
        let (mut sliding, gain_source) = self.sliding_gain(g, &force_bound_n, &torque_bound_nm, airframe)?;
        if matches!(gain_source, GainSource::Computed { .. }) {
            sliding += minimum_gain_for(&model_error_bound);
        }
        let rate_hz = self.positive("guidance.rate_hz", g.rate_hz)?;
        if rate_hz > 10_000.0 {
            return Err(self.invalid("guidance.rate_hz", rate_hz, "a rate from 1 to 10000 Hz"));
        }
        let estimator_time_constant_s =
            self.non_negative("guidance.estimator_time_constant_s", g.estimator_time_constant_s)?;
        if estimator_time_constant_s > 10.0 {
            return Err(self.invalid(
                "guidance.estimator_time_constant_s",
                estimator_time_constant_s,
                "a time constant from 0 to 10 s (0: the whole innovation at each sample)",
            ));
        }
        Ok(GuidanceSpec {
            gains: GuidanceGains { pd, sliding, switching: g.switching },
            gain_source,
            force_bound_n,
            torque_bound_nm,
            rate_hz,
            law: g.law,
            estimator_time_constant_s,
            predictor: g.predictor,
            uncertainty,
            model_error_bound,
        })
    }

    /// Exactly one of `gain` (`K` as written) and `margin` (`K` = the eq. 35 minimum + `δ`).
    fn sliding_gain(
        &self,
        g: &RawGuidance,
        force_bound_n: &Vector3<f64>,
        torque_bound_nm: &Vector3<f64>,
        airframe: &Airframe,
    ) -> Result<(Vector6<f64>, GainSource), MissionError> {
        match (g.gain, g.margin) {
            (Some(gain), None) => {
                Ok((Vector6::from(self.each("guidance.gain", gain, Self::positive)?), GainSource::Given))
            }
            (None, Some(margin)) => {
                let margin = Vector6::from(self.each("guidance.margin", margin, Self::positive)?);
                let minimum = crate::guidance::minimum_gain(
                    force_bound_n,
                    torque_bound_nm,
                    airframe.mass_kg,
                    &airframe.inertia_kgm2,
                );
                Ok((minimum + margin, GainSource::Computed { margin }))
            }
            (Some(_), Some(_)) => Err(self.invalid(
                "guidance.margin",
                "given together with guidance.gain",
                "either `gain` (K given) or `margin` (K computed by eq. 35), not both",
            )),
            (None, None) => Err(self.invalid(
                "guidance",
                "neither `gain` nor `margin`",
                "`gain = [6 numbers]` (K) or `margin = [6 numbers]` (δ of eq. 35)",
            )),
        }
    }

    fn simulation(&self, s: &RawSimulation) -> Result<SimulationSpec, MissionError> {
        let dt_s = self.positive("simulation.dt_s", s.dt_s)?;
        if dt_s > 0.01 {
            return Err(self.invalid(
                "simulation.dt_s",
                dt_s,
                "a step of at most 0.01 s (the plant's fastest mode is the rotor lag)",
            ));
        }
        let duration_s = self.duration("simulation.duration_s", s.duration_s, MAX_MISSION_S, MISSION_LENGTH)?;
        if duration_s / dt_s > 1e8 {
            return Err(self.invalid("simulation.duration_s", duration_s, "at most 1e8 steps of dt_s"));
        }
        Ok(SimulationSpec { dt_s, duration_s, integrator: s.integrator, actuators: s.actuators })
    }

    fn safety(&self, s: &RawSafety) -> Result<SafetySpec, MissionError> {
        let attitude_deg = self.positive("safety.gate_attitude_deg", s.gate_attitude_deg)?;
        if attitude_deg > 180.0 {
            return Err(self.invalid("safety.gate_attitude_deg", attitude_deg, "an angle from 0 to 180 degrees"));
        }
        let (min_battery_percent, min_battery_v_per_cell, battery_cells) = self.battery_bounds(s)?;
        Ok(SafetySpec {
            min_separation_m: self.non_negative("safety.min_separation_m", s.min_separation_m)?,
            max_position_error_m: self.positive("safety.max_position_error_m", s.max_position_error_m)?,
            max_shape_error_m: self.positive("safety.max_shape_error_m", s.max_shape_error_m)?,
            gate_tolerances: (
                self.positive("safety.gate_position_m", s.gate_position_m)?,
                self.positive("safety.gate_velocity_mps", s.gate_velocity_mps)?,
                attitude_deg.to_radians(),
            ),
            preflight_s: self.duration_or_zero("safety.preflight_s", s.preflight_s, 60.0, PREFLIGHT_LENGTH)?,
            max_round_trip_ms: s
                .max_round_trip_ms
                .map(|ms| self.duration("safety.max_round_trip_ms", ms, 10_000.0, LINK_WAIT))
                .transpose()?,
            max_loss_fraction: self.fraction("safety.max_loss_fraction", s.max_loss_fraction)?,
            on_spoofing: s.on_spoofing,
            min_battery_percent,
            min_battery_v_per_cell,
            battery_cells,
        })
    }

    /// `safety.min_battery_percent` in (0, 100]; `safety.min_battery_v_per_cell` a LiPo or
    /// LiHV cell's voltage, which needs `safety.battery_cells` (1 to [`MAX_BATTERY_CELLS`]):
    /// a vehicle that reports its pack's voltage alone is read per cell by that count.
    fn battery_bounds(&self, s: &RawSafety) -> Result<BatteryBounds, MissionError> {
        let percent = match s.min_battery_percent {
            Some(x) if !(x.is_finite() && x > 0.0 && x <= 100.0) => {
                return Err(self.invalid(
                    "safety.min_battery_percent",
                    number(x),
                    "a percentage from 0 (excluded) to 100",
                ))
            }
            other => other,
        };
        let (low_v, high_v) = CELL_VOLTAGE_V;
        let per_cell = match s.min_battery_v_per_cell {
            Some(x) if !(x.is_finite() && (low_v..=high_v).contains(&x)) => {
                return Err(self.invalid(
                    "safety.min_battery_v_per_cell",
                    number(x),
                    format!("a cell voltage from {low_v} to {high_v} V (a LiPo cell: 4.2 full, 3.0 empty)"),
                ))
            }
            other => other,
        };
        let cells = match s.battery_cells {
            Some(n) => Some(u8::try_from(n).ok().filter(|n| (1..=MAX_BATTERY_CELLS).contains(n)).ok_or_else(|| {
                self.invalid("safety.battery_cells", n, format!("1 to {MAX_BATTERY_CELLS} cells in series"))
            })?),
            None => None,
        };
        if let (Some(v), None) = (per_cell, cells) {
            return Err(self.invalid(
                "safety.min_battery_v_per_cell",
                v,
                "given with safety.battery_cells, the cells in series of each pack (SYS_STATUS reports the pack's voltage alone)",
            ));
        }
        Ok((percent, per_cell, cells))
    }

    /// `fly.duration_s` defaults to the simulation's.
    fn fly(&self, f: &RawFly, simulation_duration_s: f64) -> Result<FlySpec, MissionError> {
        let fly = FlySpec {
            duration_s: match f.duration_s {
                Some(d) => self.duration("fly.duration_s", d, MAX_MISSION_S, MISSION_LENGTH)?,
                None => simulation_duration_s,
            },
            hold_s: self.duration_or_zero("fly.hold_s", f.hold_s, MAX_MISSION_S, MISSION_LENGTH)?,
            initial_tolerance_m: self.positive("fly.initial_tolerance_m", f.initial_tolerance_m)?,
            telemetry_timeout_s: self.duration("fly.telemetry_timeout_s", f.telemetry_timeout_s, 10.0, LINK_WAIT)?,
            on_vehicle_lost: f.on_vehicle_lost,
            on_complete: f.on_complete,
            system_id: self.mavlink_id("fly.system_id", f.system_id, "system")?,
            component_id: self.mavlink_id("fly.component_id", f.component_id, "component")?,
            discover_timeout_s: self.duration("fly.discover_timeout_s", f.discover_timeout_s, 600.0, LIFECYCLE_WAIT)?,
            step_timeout_s: self.duration("fly.step_timeout_s", f.step_timeout_s, 600.0, LIFECYCLE_WAIT)?,
            at_rest_speed_mps: self.positive("fly.at_rest_speed_mps", f.at_rest_speed_mps)?,
            at_rest_rate_radps: self.positive("fly.at_rest_rate_radps", f.at_rest_rate_radps)?,
            heartbeat_timeout_s: self.duration("fly.heartbeat_timeout_s", f.heartbeat_timeout_s, 60.0, LINK_WAIT)?,
            autopilot: f.autopilot,
            on_low_battery: f.on_low_battery,
            on_geofence: f.on_geofence,
            fallback_telemetry_hz: f
                .fallback_telemetry_hz
                .map(|hz| self.rate_or_off("fly.fallback_telemetry_hz", hz))
                .transpose()?,
            echo_rate_hz: self.rate_or_off("fly.echo_rate_hz", f.echo_rate_hz)?,
            gcs: f
                .gcs
                .iter()
                .enumerate()
                .map(|(i, text)| {
                    endpoint::parse_gcs(text)
                        .map_err(|e| self.invalid(format!("fly.gcs[{i}]"), format!("{text:?}"), e.reason()))
                })
                .collect::<Result<_, _>>()?,
        };
        if fly.component_id == 1 {
            return Err(self.invalid(
                "fly.component_id",
                1,
                "a component id other than 1, which every vehicle's autopilot uses (PROTOCOL.md: 191)",
            ));
        }
        Ok(fly)
    }

    fn faults(&self, raw: &[RawFault], vehicles: (&[VehicleSpec], &SharedIds)) -> Result<Vec<FaultSpec>, MissionError> {
        raw.iter().enumerate().map(|(index, fault)| self.fault(index, fault, vehicles)).collect()
    }

    /// One `[[faults]]` entry: a vehicle of the mission, a time window that is not empty, a
    /// rotor that exists, an estimator reset's jump within its bounds.
    fn fault(
        &self,
        index: usize,
        fault: &RawFault,
        (vehicles, shared): (&[VehicleSpec], &SharedIds),
    ) -> Result<FaultSpec, MissionError> {
        let key = |field: &str| format!("faults[{index}].{field}");
        let vehicle_id = |id: i64| {
            let found = vehicles
                .iter()
                .find(|v| i64::from(v.id) == id)
                .map(|v| v.id)
                .ok_or_else(|| self.invalid(key("vehicle"), id, "the id of one of the mission's [[vehicles]]"))?;
            self.one_holder(&key("vehicle"), found, shared)?;
            Ok(found)
        };
        let window = |from_s: f64, to_s: f64| {
            let from_s = self.duration_or_zero(&key("from_s"), from_s, MAX_MISSION_S, MISSION_LENGTH)?;
            if !(to_s.is_finite() && to_s > from_s && to_s <= MAX_MISSION_S) {
                return Err(self.invalid(
                    key("to_s"),
                    to_s,
                    format!("a time after from_s = {from_s} and at most {MAX_MISSION_S} s"),
                ));
            }
            Ok((from_s, to_s))
        };
        Ok(match *fault {
            RawFault::LinkDown { vehicle, from_s, to_s } => {
                let vehicle = vehicle_id(vehicle)?;
                let (from_s, to_s) = window(from_s, to_s)?;
                FaultSpec::LinkDown { vehicle, from_s, to_s }
            }
            RawFault::ForgedTelemetry { vehicle, from_s, to_s, offset_m } => {
                let vehicle = vehicle_id(vehicle)?;
                let (from_s, to_s) = window(from_s, to_s)?;
                let offset_m = self.finite3(&key("offset_m"), offset_m)?.into();
                FaultSpec::ForgedTelemetry { vehicle, from_s, to_s, offset_m }
            }
            RawFault::RotorFailure { vehicle, rotor, at_s } => {
                let vehicle = vehicle_id(vehicle)?;
                if !(1..=6).contains(&rotor) {
                    return Err(self.invalid(key("rotor"), rotor, "a rotor number from 1 to 6"));
                }
                let at_s = self.duration_or_zero(&key("at_s"), at_s, MAX_MISSION_S, MISSION_LENGTH)?;
                FaultSpec::RotorFailure { vehicle, rotor: rotor as u8, at_s }
            }
            RawFault::EstimatorReset { vehicle, at_s, position_m, yaw_deg } => {
                let vehicle = vehicle_id(vehicle)?;
                let at_s = self.duration_or_zero(&key("at_s"), at_s, MAX_MISSION_S, MISSION_LENGTH)?;
                self.estimator_reset(&key, position_m, yaw_deg)
                    .map(|(position_m, yaw_deg)| FaultSpec::EstimatorReset { vehicle, at_s, position_m, yaw_deg })?
            }
        })
    }

    /// An `estimator-reset`'s position jump (finite, at most [`MAX_ESTIMATOR_RESET_M`] long)
    /// and yaw jump (finite, within ±180°).
    fn estimator_reset(
        &self,
        key: &dyn Fn(&str) -> String,
        position_m: [f64; 3],
        yaw_deg: f64,
    ) -> Result<([f64; 3], f64), MissionError> {
        let jump = self.finite3(&key("position_m"), position_m)?;
        if jump.norm() > MAX_ESTIMATOR_RESET_M {
            return Err(self.invalid(
                key("position_m"),
                format!("{position_m:?}"),
                format!("a jump at most {MAX_ESTIMATOR_RESET_M} m long (this one is {:.3} m)", jump.norm()),
            ));
        }
        if !(yaw_deg.is_finite() && (-180.0..=180.0).contains(&yaw_deg)) {
            return Err(self.invalid(key("yaw_deg"), number(yaw_deg), "a heading jump from -180 to 180 degrees"));
        }
        Ok((position_m, yaw_deg))
    }

    /// `[signing]` and the vehicles' `signing_key_file`: each vehicle's key file (its own,
    /// else the formation's) resolved against the mission's directory; `require` needs a key
    /// for every vehicle.
    fn signing(&self, raw: Option<&RawSigning>, vehicles: &[RawVehicle]) -> Result<SigningSpec, MissionError> {
        let formation = match raw.and_then(|s| s.key_file.as_deref()) {
            Some(text) => Some(self.key_file("signing.key_file", text)?),
            None => None,
        };
        let mut key_files = Vec::with_capacity(vehicles.len());
        for (index, v) in vehicles.iter().enumerate() {
            let own = match v.signing_key_file.as_deref() {
                Some(text) => Some(self.key_file(&format!("vehicles[{index}].signing_key_file"), text)?),
                None => None,
            };
            key_files.push(own.or_else(|| formation.clone()));
        }
        let require = raw.is_some_and(|s| s.require);
        if require {
            if let Some(index) = key_files.iter().position(Option::is_none) {
                return Err(self.invalid(
                    "signing.require",
                    true,
                    format!(
                        "a key for every vehicle: vehicles[{index}] has none (set signing.key_file, or vehicles[{index}].signing_key_file)"
                    ),
                ));
            }
        }
        Ok(SigningSpec { key_files, require, key_file: formation })
    }

    /// A key file's path, relative ones taken from the mission file's directory.
    fn key_file(&self, key: &str, text: &str) -> Result<PathBuf, MissionError> {
        if text.trim().is_empty() {
            return Err(self.invalid(key, "\"\"", "the path of a key file (formation keygen FILE makes one)"));
        }
        let path = Path::new(text);
        Ok(match self.path.parent() {
            Some(dir) if path.is_relative() => dir.join(path),
            _ => path.to_owned(),
        })
    }

    /// `[px4]`: what the PX4 route's handshake accepts; the open-loop bound a distance in
    /// `(0, MAX_OPEN_LOOP_DRIFT_M]`.
    fn px4(&self, raw: &RawPx4) -> Result<Px4Spec, MissionError> {
        let max_open_loop_drift_m = match raw.max_open_loop_drift_m {
            None => DEFAULT_MAX_OPEN_LOOP_DRIFT_M,
            Some(x) if x.is_finite() && x > 0.0 && x <= MAX_OPEN_LOOP_DRIFT_M => x,
            Some(x) => {
                let allowed = format!("a distance from 0 (excluded) to {MAX_OPEN_LOOP_DRIFT_M} m");
                return Err(self.invalid("px4.max_open_loop_drift_m", number(x), allowed));
            }
        };
        Ok(Px4Spec { allow_rtl_on_offboard_loss: raw.allow_rtl_on_offboard_loss, max_open_loop_drift_m })
    }

    /// `[origin]`: the default when absent, else a place the SITL's flat-earth map can use.
    fn origin(&self, raw: Option<RawOrigin>) -> Result<GeodeticOrigin, MissionError> {
        let Some(raw) = raw else {
            return Ok(GeodeticOrigin::default());
        };
        let origin = GeodeticOrigin { lat_deg: raw.lat_deg, lon_deg: raw.lon_deg, alt_m: raw.alt_m };
        origin.validate().map_err(|e| self.invalid(format!("origin.{}", e.field), e.value, e.allowed))?;
        Ok(origin)
    }
}

/// The reference's peaks the model-error bound needs, from the expected start poses; none
/// (and no sampling) when nothing is uncertain.
fn motion_peaks(
    uncertainty: &Uncertainty,
    legs: &[LegSpec],
    vehicles: &[VehicleSpec],
    airframe: &Airframe,
) -> MotionPeaks {
    if uncertainty.is_none() {
        return MotionPeaks::default();
    }
    let references = crate::shaper::plan_references(legs, &crate::shaper::expected_starts(vehicles));
    let end_s = legs.last().map_or(0.0, LegSpec::motion_end_s);
    MotionPeaks::of(&references, end_s, airframe.rotor_time_constant_s)
}
