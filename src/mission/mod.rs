//! Missions as TOML files: a raw serde schema that rejects unknown keys, validated into a
//! typed [`Mission`]. Errors name the file, the key path, the bad value and what is allowed.
//!
//! Two stages on purpose: settings are never looked up by string after loading, so a
//! misspelt key cannot silently fall back to a default. Enumerated settings (`integrator`,
//! `actuators`, `switching`, `on_vehicle_lost`, `on_complete`, `on_spoofing`) are read by their enum's
//! `FromStr` in the first stage, so a wrong name is refused with its line and column; the
//! second stage (`Validator`) checks ranges and consistency, one section at a time.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use formation_physics::airframe::Airframe;
use formation_physics::attitude::quaternion_from_euler123;
use formation_physics::disturbance::Disturbance;
use formation_physics::flight_control::PdGains;
use formation_physics::geodesy::GeodeticOrigin;
use formation_physics::plant::Integrator;
use formation_physics::vehicle::ActuatorModel;
use nalgebra::{Matrix3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Deserializer};

use crate::guidance::{GuidanceGains, GuidanceMode, Switching};
use crate::shaper::{FormationSpec, VehicleSpec};

/// A mission that failed to load.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    /// The file could not be read.
    #[error("cannot read mission {path}")]
    Read {
        /// The mission file, as given.
        path: PathBuf,
        /// What the OS said: the error's `source()`, not in its message, so that a report
        /// of the whole chain prints it once.
        source: std::io::Error,
    },
    /// The file is not valid TOML for the schema (unknown key, wrong type, missing key).
    #[error("mission {path}: {message}")]
    Parse {
        /// The mission file, as given.
        path: PathBuf,
        /// The TOML parser's message: the line, the column and the text of the offending
        /// line (or, where it has no position, the key path), then what is wrong.
        message: String,
    },
    /// A section every mission has is not in the file.
    #[error("mission {path}: no {section} section (every mission has [formation], [[vehicles]], [airframe], [flight_control], [guidance], [disturbance], [simulation] and [safety]; see config/paper.toml)")]
    MissingSection {
        /// The mission file, as given.
        path: PathBuf,
        /// The section, as written in a mission (`[airframe]`).
        section: String,
    },
    /// A value is out of its allowed range or inconsistent with another.
    #[error("mission {path}: `{key}` = {value}: {allowed}")]
    Invalid {
        /// The mission file, as given.
        path: PathBuf,
        /// Key path, e.g. `vehicles[2].id`.
        key: String,
        /// The offending value as written.
        value: String,
        /// What is allowed instead.
        allowed: String,
    },
}

/// A validated mission: everything the shaper, the guidance and the simulated vehicles need.
#[derive(Debug, Clone)]
pub struct Mission {
    /// Short name (used in reports).
    pub name: String,
    /// Vehicles in mission order; ids are unique, 1..=255.
    pub vehicles: Vec<VehicleSpec>,
    /// Desired formation pose and the trajectory times.
    pub formation: FormationSpec,
    /// Airframe shared by all vehicles.
    pub airframe: Airframe,
    /// The vehicles' PD inner loop gains.
    pub pd_gains: PdGains,
    /// The law's gains, where `K` came from, the disturbance bounds it was sized for, and
    /// `fly`'s rate.
    pub guidance: GuidanceSpec,
    /// Disturbance acting on the vehicles (simulation and SITL).
    pub disturbance: Disturbance,
    /// Step, length, integrator and actuators of `formation simulate`.
    pub simulation: SimulationSpec,
    /// The minimum separation the references are checked against.
    pub safety: SafetySpec,
    /// Settings of real-time flights (`formation fly`).
    pub fly: FlySpec,
    /// Faults the built-in SITL injects (`formation sitl`, `fly --sitl`); real vehicles
    /// ignore them.
    pub faults: Vec<FaultSpec>,
    /// Where the local frame's origin (ENU `(0, 0, 0)`) is on Earth: the built-in SITL reports
    /// latitude, longitude and altitude from it. Optional key `[origin]`; without it, PX4's SITL
    /// home in Zürich, an arbitrary place.
    pub origin: GeodeticOrigin,
    /// What each vehicle's autopilot runs, in mission order: its `vehicles[i].autopilot`, else
    /// `fly.autopilot`.
    pub autopilots: Vec<AutopilotKind>,
    /// MAVLink 2 signing of the vehicles' links (`[signing]` and each vehicle's
    /// `signing_key_file`); without either, nothing is signed.
    pub signing: SigningSpec,
    /// What the PX4 route's handshake accepts of a vehicle (`[px4]`).
    pub px4: Px4Spec,
}

/// What the PX4 route's handshake accepts (`[px4]`, docs/PX4.md "The handshake").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Px4Spec {
    /// Fly a vehicle whose offboard-loss action (`COM_OBL_RC_ACT` 0 to 3) ends in Return mode
    /// (directly, or through a manual mode when RC is lost): each vehicle then climbs and flies
    /// home on its own when the stream pauses beyond `COM_OF_LOSS_T`, across the others' paths. Default false: such a vehicle is
    /// refused before arming.
    pub allow_rtl_on_offboard_loss: bool,
}

/// MAVLink 2 signing: which key signs each vehicle's link, and whether unsigned traffic is
/// refused. The mission names key files (`formation keygen` makes them), never keys.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SigningSpec {
    /// Each vehicle's key file, in mission order: its own `signing_key_file`, else the
    /// formation's `signing.key_file`, relative paths taken from the mission file's
    /// directory; `None`: that vehicle's link is neither signed nor verified.
    pub key_files: Vec<Option<PathBuf>>,
    /// `signing.require`: drop every frame that is not correctly signed with the link's key
    /// (unsigned, MAVLink 1, badly signed, replayed, outside the 60 s window). Without it a
    /// signed frame is still checked, and an unsigned one accepted and counted.
    pub require: bool,
}

impl SigningSpec {
    /// True when some vehicle's link is signed.
    pub fn enabled(&self) -> bool {
        self.key_files.iter().any(Option::is_some)
    }
}

/// A scripted fault of the built-in SITL.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultSpec {
    /// The vehicle's link drops every datagram, both ways, from `from_s` to `to_s`.
    LinkDown {
        /// Vehicle id.
        vehicle: u8,
        /// Start, s of simulated mission time.
        from_s: f64,
        /// End, s of simulated mission time; after `from_s`.
        to_s: f64,
    },
    /// Rotor `rotor` (numbered from 1, as arm `k·60°` is rotor `k + 1`) stops at `at_s`.
    RotorFailure {
        /// Vehicle id.
        vehicle: u8,
        /// Rotor number, 1..=6.
        rotor: u8,
        /// When, s of simulated mission time.
        at_s: f64,
    },
    /// From `from_s` to `to_s`, false telemetry from the vehicle's own address beside the true:
    /// the true state moved by `offset_m` (ground ENU), as an attacker who forges the source
    /// address would send it.
    ForgedTelemetry {
        /// Vehicle id.
        vehicle: u8,
        /// Start, s of simulated mission time.
        from_s: f64,
        /// End, s of simulated mission time; after `from_s`.
        to_s: f64,
        /// How far the forged position is from the true one, ground ENU, m.
        offset_m: [f64; 3],
    },
}

/// Guidance settings of the mission.
#[derive(Debug, Clone, PartialEq)]
pub struct GuidanceSpec {
    /// The gains the law uses (given, or computed by eq. 35).
    pub gains: GuidanceGains,
    /// How `K` was obtained.
    pub gain_source: GainSource,
    /// Componentwise bound on the disturbance force, ground frame (eq. 3).
    pub force_bound_n: Vector3<f64>,
    /// Componentwise bound on the disturbance torque, body axes (eq. 6).
    pub torque_bound_nm: Vector3<f64>,
    /// Rate of `fly`'s control loop, Hz, at most 10 000 (`simulate` steps at
    /// `simulation.dt_s` instead).
    pub rate_hz: f64,
    /// The law the mission asks for (`guidance.law`); `None`: each command's default
    /// (`simulate` the paper's `gsmc`, `fly` the `discrete-gsmc` real links need).
    pub law: Option<GuidanceMode>,
    /// Time constant of `discrete-gsmc`'s disturbance estimate, s (MATH.md section 9.3).
    pub estimator_time_constant_s: f64,
}

impl GuidanceSpec {
    /// The mission's `discrete-gsmc` for a vehicle flown as `model` with `gains`, stepped at
    /// the vehicle's `dt_s` and commanded every `period_s`: the force and torque bounds and the
    /// estimator's time constant from this section.
    pub fn discrete_gsmc(
        &self,
        model: formation_physics::vehicle::VehicleModel,
        gains: GuidanceGains,
        dt_s: f64,
        period_s: f64,
    ) -> crate::guidance::discrete::DiscreteGsmc {
        let (f, t) = (self.force_bound_n, self.torque_bound_nm);
        let bound = nalgebra::Vector6::new(f.x, f.y, f.z, t.x, t.y, t.z);
        let settings = crate::guidance::discrete::DiscreteSettings {
            estimator_time_constant_s: self.estimator_time_constant_s,
            ..Default::default()
        };
        crate::guidance::discrete::DiscreteGsmc::new(model, gains, dt_s, period_s, &bound, settings)
    }
}

/// Where the sliding gain came from.
#[derive(Debug, Clone, PartialEq)]
pub enum GainSource {
    /// Written in the mission (the paper's Table-1 style).
    Given,
    /// Computed from the disturbance bounds with the margin `δ` (eq. 35).
    Computed {
        /// The margin `δ`.
        margin: Vector6<f64>,
    },
}

/// Settings of the offline closed loop (`formation simulate`).
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationSpec {
    /// Physics and guidance step, s; at most 0.01 (the rotor lag is the plant's fastest mode).
    pub dt_s: f64,
    /// Length of the run, s; at most 1e8 steps.
    pub duration_s: f64,
    /// Plant integrator; `euler` is the paper's.
    pub integrator: Integrator,
    /// `ideal` (the commanded wrench, exactly) or `rotors` (allocation, lag and limits).
    pub actuators: ActuatorModel,
}

/// Limits the mission's references are checked against before anything flies.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetySpec {
    /// Smallest allowed distance between any two reference positions (Assumption 2, corrected).
    pub min_separation_m: f64,
    /// In flight, a vehicle farther than this from its reference is a safety failure:
    /// `fly.on_vehicle_lost`'s action is taken and the flight does not end "completed".
    pub max_position_error_m: f64,
    /// In flight after t2, a pair distance farther than this from the desired one likewise.
    pub max_shape_error_m: f64,
    /// The innovation gate's tolerances beyond the airframe's envelope: position (m), velocity
    /// (m/s), attitude (rad); `crate::link::gate`.
    pub gate_tolerances: (f64, f64, f64),
    /// How long `fly` measures every link before arming, s (real time only; 0: no check).
    pub preflight_s: f64,
    /// Largest TIMESYNC round trip a link may have at the preflight, ms (`None`: what the
    /// flown law tolerates, `crate::daemon::preflight::default_max_round_trip_ms`).
    pub max_round_trip_ms: Option<f64>,
    /// Largest fraction of the vehicle's frames a link may lose at the preflight, 0..1.
    pub max_loss_fraction: f64,
    /// What `fly` does when a second MAVLink sequence stream appears on a vehicle's link
    /// (someone else sends as its autopilot; docs/PROTOCOL.md "Link integrity").
    pub on_spoofing: OnSpoofing,
}

/// What `fly` does when a link shows a second sequence stream (`safety.on_spoofing`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OnSpoofing {
    /// Every vehicle to HOLD, the mission stops, exit 3 (the default).
    #[default]
    HoldAll,
    /// Log it, tell the ground stations and record it, and fly on: the link's forged
    /// samples still meet the innovation gate and the future-stamp check.
    Warn,
}
formation_physics::named_enum!(OnSpoofing { HoldAll => "hold-all", Warn => "warn" });

/// What `fly` does when it loses a vehicle (`fly.on_vehicle_lost`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OnVehicleLost {
    /// Every vehicle to HOLD, the mission stops, exit non-zero (the default).
    #[default]
    HoldAll,
    /// Keep flying the others.
    Continue,
}
formation_physics::named_enum!(OnVehicleLost { HoldAll => "hold-all", Continue => "continue" });

/// What `fly` does when the mission ends (`fly.on_complete`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OnComplete {
    /// Stay in HOLD at the final pose (the default).
    #[default]
    Hold,
    /// Land where the mission ended, and wait for every vehicle to touch down.
    Land,
}
formation_physics::named_enum!(OnComplete { Hold => "hold", Land => "land" });

/// What a vehicle's autopilot runs, which decides how `fly` commands it (`fly.autopilot`,
/// `vehicles[i].autopilot`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AutopilotKind {
    /// This project's firmware: the position + attitude setpoint pair, the paper's PD, the
    /// `FMT_*` parameters checked before arming (PROTOCOL.md).
    #[default]
    Formation,
    /// A stock PX4 with a fully actuated airframe: one SET_ATTITUDE_TARGET with `thrust_body`
    /// per tick, the position PD closed on the ground (docs/PX4.md).
    Px4,
}
formation_physics::named_enum!(AutopilotKind { Formation => "formation", Px4 => "px4" });

/// Settings of a real-time flight.
#[derive(Debug, Clone, PartialEq)]
pub struct FlySpec {
    /// Length of the mission after t = 0, s; defaults to `simulation.duration_s`.
    pub duration_s: f64,
    /// How long the final setpoints are streamed after the mission, s.
    pub hold_s: f64,
    /// Largest allowed distance between a vehicle's measured and its expected initial position.
    pub initial_tolerance_m: f64,
    /// Telemetry older than this is a lost vehicle.
    pub telemetry_timeout_s: f64,
    /// Reaction to a lost vehicle.
    pub on_vehicle_lost: OnVehicleLost,
    /// Reaction to the end of the mission.
    pub on_complete: OnComplete,
    /// Companion's own MAVLink system id (PROTOCOL.md: 245).
    pub system_id: u8,
    /// Companion's component id (PROTOCOL.md: 191).
    pub component_id: u8,
    /// Longest wait for every vehicle's first heartbeat.
    pub discover_timeout_s: f64,
    /// Longest wait for any other lifecycle step (telemetry, stream warm-up, mode change).
    pub step_timeout_s: f64,
    /// A vehicle is at rest when its speed is below this.
    pub at_rest_speed_mps: f64,
    /// ... and its body rate below this.
    pub at_rest_rate_radps: f64,
    /// A vehicle without a heartbeat for this long is lost (MAVSDK drops a system after 3 s).
    pub heartbeat_timeout_s: f64,
    /// What every vehicle's autopilot runs, unless its `[[vehicles]]` entry says otherwise.
    pub autopilot: AutopilotKind,
    /// Ground stations the flight is shown to (`udpout:HOST:PORT` each, resolved at load).
    pub gcs: Vec<SocketAddr>,
}

// ---------------------------------------------------------------------------------------
// Raw schema

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMission {
    name: String,
    /// Free text for the reader of the file: accepted, never used.
    #[serde(default)]
    #[allow(dead_code)]
    description: Option<String>,
    formation: RawFormation,
    vehicles: Vec<RawVehicle>,
    airframe: RawAirframe,
    flight_control: RawFlightControl,
    guidance: RawGuidance,
    disturbance: RawDisturbance,
    simulation: RawSimulation,
    safety: RawSafety,
    #[serde(default)]
    fly: RawFly,
    #[serde(default)]
    faults: Vec<RawFault>,
    #[serde(default)]
    origin: Option<RawOrigin>,
    #[serde(default)]
    signing: Option<RawSigning>,
    #[serde(default)]
    px4: RawPx4,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPx4 {
    #[serde(default)]
    allow_rtl_on_offboard_loss: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSigning {
    #[serde(default)]
    key_file: Option<String>,
    #[serde(default)]
    require: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOrigin {
    lat_deg: f64,
    lon_deg: f64,
    #[serde(default)]
    alt_m: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "kebab-case")]
enum RawFault {
    LinkDown { vehicle: i64, from_s: f64, to_s: f64 },
    RotorFailure { vehicle: i64, rotor: i64, at_s: f64 },
    ForgedTelemetry { vehicle: i64, from_s: f64, to_s: f64, offset_m: [f64; 3] },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFormation {
    final_position_m: [f64; 3],
    #[serde(default)]
    final_attitude_euler123_deg: [f64; 3],
    t1_s: f64,
    t2_s: f64,
    t3_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVehicle {
    id: i64,
    initial_position_m: [f64; 3],
    #[serde(default)]
    initial_attitude_euler123_deg: [f64; 3],
    offset_m: [f64; 3],
    attitude_euler123_deg: [f64; 3],
    #[serde(default)]
    address: Option<String>,
    #[serde(default)]
    listen: Option<String>,
    #[serde(default)]
    signing_key_file: Option<String>,
    #[serde(default, deserialize_with = "by_name_option")]
    autopilot: Option<AutopilotKind>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAirframe {
    mass_kg: f64,
    inertia_diag_kgm2: [f64; 3],
    arm_length_m: f64,
    tilt_deg: f64,
    drag_torque_per_thrust_m: f64,
    rotor_time_constant_s: f64,
    rotor_max_thrust_n: f64,
    rotor_min_thrust_n: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFlightControl {
    k1: [f64; 3],
    k2: [f64; 3],
    k3: [f64; 3],
    k4: [f64; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGuidance {
    #[serde(default)]
    gain: Option<[f64; 6]>,
    #[serde(default)]
    margin: Option<[f64; 6]>,
    #[serde(default)]
    force_bound_n: Option<[f64; 3]>,
    #[serde(default)]
    torque_bound_nm: Option<[f64; 3]>,
    #[serde(default = "default_switching", deserialize_with = "by_name")]
    switching: Switching,
    rate_hz: f64,
    #[serde(default, deserialize_with = "by_name_option")]
    law: Option<GuidanceMode>,
    #[serde(default = "default_estimator_time_constant_s")]
    estimator_time_constant_s: f64,
}

fn default_estimator_time_constant_s() -> f64 {
    crate::guidance::discrete::ESTIMATOR_TIME_CONSTANT_S
}

fn default_switching() -> Switching {
    Switching::Sign
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, tag = "model", rename_all = "kebab-case")]
enum RawDisturbance {
    None,
    Cosine { amplitude: [f64; 6], angular_frequency_radps: f64, phase_step_deg: f64 },
    Constant { value: [f64; 6] },
    BoundedRandom { bound: [f64; 6], max_frequency_hz: f64, seed: u64 },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSimulation {
    dt_s: f64,
    duration_s: f64,
    #[serde(deserialize_with = "by_name")]
    integrator: Integrator,
    #[serde(deserialize_with = "by_name")]
    actuators: ActuatorModel,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSafety {
    min_separation_m: f64,
    #[serde(default = "default_max_position_error_m")]
    max_position_error_m: f64,
    #[serde(default = "default_max_shape_error_m")]
    max_shape_error_m: f64,
    #[serde(default = "default_gate_position_m")]
    gate_position_m: f64,
    #[serde(default = "default_gate_velocity_mps")]
    gate_velocity_mps: f64,
    #[serde(default = "default_gate_attitude_deg")]
    gate_attitude_deg: f64,
    #[serde(default = "default_preflight_s")]
    preflight_s: f64,
    #[serde(default)]
    max_round_trip_ms: Option<f64>,
    #[serde(default = "default_max_loss_fraction")]
    max_loss_fraction: f64,
    #[serde(default, deserialize_with = "by_name")]
    on_spoofing: OnSpoofing,
}

/// A vehicle a metre off its reference is not flying the mission (the paper's law holds
/// millimetres; a PD alone, decimetres to metres).
fn default_max_position_error_m() -> f64 {
    1.0
}
/// Half a metre off the desired pair distances: the shape is lost.
fn default_max_shape_error_m() -> f64 {
    0.5
}
/// Beyond the airframe's own envelope, a sample may be this far from the prediction
/// (measurement noise of an EKF or a motion-capture system; a forged 2 m jump is not).
fn default_gate_position_m() -> f64 {
    0.25
}
fn default_gate_velocity_mps() -> f64 {
    1.0
}
fn default_gate_attitude_deg() -> f64 {
    10.0
}
/// Two seconds of telemetry at the guidance rate, and two or more TIMESYNC round trips.
fn default_preflight_s() -> f64 {
    2.0
}
/// `discrete-gsmc` holds its millimetres at 5 % loss (MATH.md section 9); twice that is a
/// link in trouble.
fn default_max_loss_fraction() -> f64 {
    0.10
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFly {
    #[serde(default)]
    duration_s: Option<f64>,
    #[serde(default = "default_hold_s")]
    hold_s: f64,
    #[serde(default = "default_initial_tolerance_m")]
    initial_tolerance_m: f64,
    #[serde(default = "default_telemetry_timeout_s")]
    telemetry_timeout_s: f64,
    #[serde(default, deserialize_with = "by_name")]
    on_vehicle_lost: OnVehicleLost,
    #[serde(default, deserialize_with = "by_name")]
    on_complete: OnComplete,
    #[serde(default = "default_system_id")]
    system_id: i64,
    #[serde(default = "default_component_id")]
    component_id: i64,
    #[serde(default = "default_discover_timeout_s")]
    discover_timeout_s: f64,
    #[serde(default = "default_step_timeout_s")]
    step_timeout_s: f64,
    #[serde(default = "default_at_rest_speed_mps")]
    at_rest_speed_mps: f64,
    #[serde(default = "default_at_rest_rate_radps")]
    at_rest_rate_radps: f64,
    #[serde(default = "default_heartbeat_timeout_s")]
    heartbeat_timeout_s: f64,
    #[serde(default, deserialize_with = "by_name")]
    autopilot: AutopilotKind,
    #[serde(default)]
    gcs: Vec<String>,
}

impl Default for RawFly {
    fn default() -> Self {
        Self {
            duration_s: None,
            hold_s: default_hold_s(),
            initial_tolerance_m: default_initial_tolerance_m(),
            telemetry_timeout_s: default_telemetry_timeout_s(),
            on_vehicle_lost: OnVehicleLost::default(),
            on_complete: OnComplete::default(),
            system_id: default_system_id(),
            component_id: default_component_id(),
            discover_timeout_s: default_discover_timeout_s(),
            step_timeout_s: default_step_timeout_s(),
            at_rest_speed_mps: default_at_rest_speed_mps(),
            at_rest_rate_radps: default_at_rest_rate_radps(),
            heartbeat_timeout_s: default_heartbeat_timeout_s(),
            autopilot: AutopilotKind::default(),
            gcs: Vec::new(),
        }
    }
}

fn default_hold_s() -> f64 {
    2.0
}
fn default_initial_tolerance_m() -> f64 {
    0.3
}
fn default_telemetry_timeout_s() -> f64 {
    0.2
}
fn default_system_id() -> i64 {
    245
}
fn default_component_id() -> i64 {
    191
}
/// PX4 SITL boots in a few seconds; a vehicle not heard from in 10 s is not coming.
fn default_discover_timeout_s() -> f64 {
    10.0
}
/// Covers the slowest step, the switch to Offboard confirmed by a 1 Hz heartbeat, twice.
fn default_step_timeout_s() -> f64 {
    5.0
}
/// Well above sensor noise of a vehicle on the ground, well below any deliberate motion.
fn default_at_rest_speed_mps() -> f64 {
    0.1
}
fn default_at_rest_rate_radps() -> f64 {
    0.1
}
/// MAVSDK drops a system after 3 s without a heartbeat (PROTOCOL.md).
fn default_heartbeat_timeout_s() -> f64 {
    3.0
}

/// Reads an enumerated setting through its `FromStr`, the one table of names the command
/// line and the summaries use too; the TOML parser puts the line, the column and the text of
/// the offending line before the message, which names the value and what is allowed.
fn by_name<'de, D, T>(deserializer: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: FromStr,
    T::Err: std::fmt::Display,
{
    let text = String::deserialize(deserializer)?;
    text.parse().map_err(serde::de::Error::custom)
}

/// [`by_name`] for an optional key (absent: `None`, with `#[serde(default)]`).
fn by_name_option<'de, D, T>(deserializer: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: FromStr,
    T::Err: std::fmt::Display,
{
    by_name(deserializer).map(Some)
}

// ---------------------------------------------------------------------------------------
// Loading and validation

/// A number as a message shows it: as written for everyday magnitudes, in exponent form
/// beyond (`1e308`, not three hundred digits).
fn number(x: f64) -> String {
    if x.is_finite() && x != 0.0 && !(1e-6..1e15).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        x.to_string()
    }
}

/// The sections every mission has (the others have defaults).
const REQUIRED_SECTIONS: [&str; 8] =
    ["formation", "vehicles", "airframe", "flight_control", "guidance", "disturbance", "simulation", "safety"];

/// The longest mission, trajectory phase, hold or fault time, s: an hour is longer than any
/// multirotor flies on one battery.
const MAX_MISSION_S: f64 = 3600.0;
const MISSION_LENGTH: &str = "no multirotor flies an hour on one battery";
/// The slowest motor and propeller this airframe model accepts, s.
const MAX_ROTOR_TIME_CONSTANT_S: f64 = 0.5;
const LINK_WAIT: &str = "a link silent longer is lost";
const PREFLIGHT_LENGTH: &str = "a minute of telemetry measures any link";
const LIFECYCLE_WAIT: &str = "a lifecycle step waits at most ten minutes";

impl Mission {
    /// Reads and validates a mission file.
    pub fn load(path: &Path) -> Result<Mission, MissionError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| MissionError::Read { path: path.to_owned(), source })?;
        Mission::parse(&text, path)
    }

    /// Validates mission text; `path` is only used in error messages.
    pub fn parse(text: &str, path: &Path) -> Result<Mission, MissionError> {
        let parse_error = |e: toml::de::Error| MissionError::Parse {
            path: path.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        };
        let raw: RawMission = match toml::from_str(text) {
            Ok(raw) => raw,
            Err(error) => return Err(Mission::missing_section(text, path).unwrap_or_else(|| parse_error(error))),
        };
        Validator { path }.mission(raw)
    }

    /// The first required section `text` lacks, by name: serde would point a missing section
    /// at line 1, column 1, which has no line of its own. `None` when none is missing or the
    /// text is no TOML table.
    fn missing_section(text: &str, path: &Path) -> Option<MissionError> {
        let table: toml::Table = toml::from_str(text).ok()?;
        let section = REQUIRED_SECTIONS.iter().find(|s| !table.contains_key(**s))?;
        Some(MissionError::MissingSection {
            path: path.to_owned(),
            section: if *section == "vehicles" { "[[vehicles]]".to_owned() } else { format!("[{section}]") },
        })
    }

    /// What vehicle `index` (mission order) runs: its `vehicles[index].autopilot`, else
    /// `fly.autopilot`.
    pub fn autopilot(&self, index: usize) -> AutopilotKind {
        self.autopilots.get(index).copied().unwrap_or(self.fly.autopilot)
    }

    /// Every vehicle runs `autopilot` (the command line's `--autopilot`).
    pub fn set_autopilot(&mut self, autopilot: AutopilotKind) {
        self.fly.autopilot = autopilot;
        self.autopilots = vec![autopilot; self.vehicles.len()];
    }

    /// The longest of the three trajectory times: the reference is at rest after it.
    pub fn reference_end_s(&self) -> f64 {
        self.formation.t1_s.max(self.formation.t2_s).max(self.formation.t3_s)
    }
}

/// The second stage: turns the raw schema into a [`Mission`], one section at a time. Every
/// error names the mission file (`path`) and the key path of the bad value.
struct Validator<'a> {
    path: &'a Path,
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

    /// [`Validator::duration`] that may be 0.
    fn duration_or_zero(&self, key: &str, x: f64, max_s: f64, what: &str) -> Result<f64, MissionError> {
        if x == 0.0 {
            Ok(0.0)
        } else {
            self.duration(key, x, max_s, what)
        }
    }

    fn fraction(&self, key: &str, x: f64) -> Result<f64, MissionError> {
        if (0.0..=1.0).contains(&x) {
            Ok(x)
        } else {
            Err(self.invalid(key, number(x), "a fraction from 0 to 1"))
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

    fn address(&self, key: &str, text: &Option<String>) -> Result<Option<SocketAddr>, MissionError> {
        match text {
            None => Ok(None),
            Some(text) => crate::link::address::resolve(text)
                .map(Some)
                .map_err(|e| self.invalid(key, format!("{text:?}"), e.reason())),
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
    fn mission(&self, raw: RawMission) -> Result<Mission, MissionError> {
        if raw.name.trim().is_empty() {
            return Err(self.invalid("name", "\"\"", "a non-empty name"));
        }
        let formation = self.formation(&raw.formation)?;
        let vehicles = self.vehicles(&raw.vehicles, raw.fly.system_id)?;
        let airframe = self.airframe(&raw.airframe)?;
        let pd_gains = self.flight_control(&raw.flight_control)?;
        let disturbance = self.disturbance(&raw.disturbance)?;
        let guidance = self.guidance(&raw.guidance, &disturbance, &airframe, pd_gains)?;
        let simulation = self.simulation(&raw.simulation)?;
        let safety = self.safety(&raw.safety)?;
        let fly = self.fly(&raw.fly, simulation.duration_s)?;
        let faults = self.faults(&raw.faults, &vehicles)?;
        self.rotors_follow(&airframe, &formation, &simulation)?;
        let origin = self.origin(raw.origin)?;
        let signing = self.signing(raw.signing.as_ref(), &raw.vehicles)?;
        let autopilots = raw.vehicles.iter().map(|v| v.autopilot.unwrap_or(fly.autopilot)).collect();
        Ok(Mission {
            autopilots,
            name: raw.name,
            vehicles,
            formation,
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
            px4: Px4Spec { allow_rtl_on_offboard_loss: raw.px4.allow_rtl_on_offboard_loss },
        })
    }

    /// The rotors must follow the trajectory: their time constant a tenth of its shortest phase
    /// at most (an S-curve of `T` changes its acceleration every `T/3`), and resolved by the
    /// physics step.
    fn rotors_follow(
        &self,
        airframe: &Airframe,
        formation: &FormationSpec,
        simulation: &SimulationSpec,
    ) -> Result<(), MissionError> {
        let tau = airframe.rotor_time_constant_s;
        let shortest_s = formation.t1_s.min(formation.t2_s).min(formation.t3_s);
        if tau > shortest_s / 30.0 {
            return Err(self.invalid(
                "airframe.rotor_time_constant_s",
                tau,
                format!(
                    "at most {:.4} s: a tenth of the shortest trajectory phase (formation t1/t2/t3 = {}/{}/{} s, \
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

    fn formation(&self, f: &RawFormation) -> Result<FormationSpec, MissionError> {
        Ok(FormationSpec {
            final_position_m: self.finite3("formation.final_position_m", f.final_position_m)?,
            final_attitude: self.euler_deg("formation.final_attitude_euler123_deg", f.final_attitude_euler123_deg)?,
            t1_s: self.duration("formation.t1_s", f.t1_s, MAX_MISSION_S, MISSION_LENGTH)?,
            t2_s: self.duration("formation.t2_s", f.t2_s, MAX_MISSION_S, MISSION_LENGTH)?,
            t3_s: self.duration("formation.t3_s", f.t3_s, MAX_MISSION_S, MISSION_LENGTH)?,
        })
    }

    /// At least one vehicle; ids unique and not the companion's own (`fly.system_id`, given
    /// raw: the `[fly]` section is checked later).
    fn vehicles(&self, raw: &[RawVehicle], fly_system_id: i64) -> Result<Vec<VehicleSpec>, MissionError> {
        if raw.is_empty() {
            return Err(self.invalid("vehicles", "[]", "at least one [[vehicles]] entry"));
        }
        let mut vehicles: Vec<VehicleSpec> = Vec::with_capacity(raw.len());
        for (index, v) in raw.iter().enumerate() {
            let key = |field: &str| format!("vehicles[{index}].{field}");
            let id = self.mavlink_id(&key("id"), v.id, "system")?;
            if let Some(other) = vehicles.iter().position(|w| w.id == id) {
                return Err(self.invalid(key("id"), v.id, format!("a unique id (vehicles[{other}] has it already)")));
            }
            if i64::from(id) == fly_system_id {
                return Err(self.invalid(
                    key("id"),
                    v.id,
                    format!("an id other than the companion's fly.system_id = {fly_system_id}"),
                ));
            }
            let serial = match v.address.as_deref().and_then(crate::link::serial::parse) {
                Some(parsed) => Some(parsed.map_err(|e| {
                    self.invalid(key("address"), format!("{:?}", v.address.as_deref().unwrap_or_default()), e)
                })?),
                None => None,
            };
            vehicles.push(VehicleSpec {
                id,
                initial_position_m: self.finite3(&key("initial_position_m"), v.initial_position_m)?,
                initial_attitude: self
                    .euler_deg(&key("initial_attitude_euler123_deg"), v.initial_attitude_euler123_deg)?,
                offset_m: self.finite3(&key("offset_m"), v.offset_m)?,
                attitude_in_formation: self.euler_deg(&key("attitude_euler123_deg"), v.attitude_euler123_deg)?,
                address: match serial {
                    Some(_) => None,
                    None => self.address(&key("address"), &v.address)?,
                },
                listen: self.address(&key("listen"), &v.listen)?,
                serial,
            });
        }
        Ok(vehicles)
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
        Ok(airframe)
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
    fn guidance(
        &self,
        g: &RawGuidance,
        disturbance: &Disturbance,
        airframe: &Airframe,
        pd: PdGains,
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
        let (sliding, gain_source) = self.sliding_gain(g, &force_bound_n, &torque_bound_nm, airframe)?;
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
        })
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
            gcs: f
                .gcs
                .iter()
                .enumerate()
                .map(|(i, text)| {
                    crate::link::address::gcs(text)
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

    fn faults(&self, raw: &[RawFault], vehicles: &[VehicleSpec]) -> Result<Vec<FaultSpec>, MissionError> {
        raw.iter().enumerate().map(|(index, fault)| self.fault(index, fault, vehicles)).collect()
    }

    /// One `[[faults]]` entry: a vehicle of the mission, a time window that is not empty, a
    /// rotor that exists.
    fn fault(&self, index: usize, fault: &RawFault, vehicles: &[VehicleSpec]) -> Result<FaultSpec, MissionError> {
        let key = |field: &str| format!("faults[{index}].{field}");
        let vehicle_id = |id: i64| {
            vehicles
                .iter()
                .find(|v| i64::from(v.id) == id)
                .map(|v| v.id)
                .ok_or_else(|| self.invalid(key("vehicle"), id, "the id of one of the mission's [[vehicles]]"))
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
        })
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
        Ok(SigningSpec { key_files, require })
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
