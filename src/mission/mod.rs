//! Missions as TOML files: a raw serde schema that rejects unknown keys, validated into a
//! typed [`Mission`]. Errors name the file, the key path, the bad value and what is allowed.
//!
//! Two stages on purpose: settings are never looked up by string after loading, so a
//! misspelt key cannot silently fall back to a default. Enumerated settings (`integrator`,
//! `actuators`, `switching`, `on_vehicle_lost`, `on_complete`, `on_spoofing`, `on_low_battery`,
//! `on_geofence`) are read by their enum's `FromStr` in the first stage, so a wrong name is
//! refused with its line and column; the second stage (`Validator`) checks ranges and
//! consistency, one section at a time.
//!
//! The first stage is `schema.rs` (with `defaults.rs`, the optional keys' values), the second
//! `validate.rs`; [`endpoint`] parses the addresses, which nothing here resolves.

use std::path::{Path, PathBuf};

use formation_physics::airframe::Airframe;
use formation_physics::disturbance::Disturbance;
use formation_physics::flight_control::PdGains;
use formation_physics::geodesy::GeodeticOrigin;
use formation_physics::plant::Integrator;
use formation_physics::vehicle::ActuatorModel;
use nalgebra::{Vector3, Vector6};

use crate::guidance::{GuidanceGains, GuidanceMode};
use crate::shaper::{plan_references, LegSpec, StartPose, VehicleReference, VehicleSpec};

pub mod cluster_spec;
mod defaults;
pub mod endpoint;
pub mod limits;
pub mod network;
mod schema;
pub(crate) use schema::by_name;
mod validate;

pub use cluster_spec::{ClusterSpec, OnShardLost};
pub use endpoint::{Endpoint, SerialDevice, UdpAddress};
pub use limits::{Geofence, Limits};
pub use network::{NetworkSpec, Networks, VehicleName};

use schema::RawMission;
use validate::Validator;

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
    #[error("mission {path}: no {section} section (every mission has [formation] or [[legs]], [[vehicles]], [airframe], [flight_control], [guidance], [disturbance], [simulation] and [safety]; see config/paper.toml)")]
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
    /// Vehicles in mission order; ids are 1..=255, unique within each network (the whole
    /// mission without `[[networks]]`).
    pub vehicles: Vec<VehicleSpec>,
    /// How the companion reaches each vehicle, in mission order: its `address` and `listen`,
    /// parsed but not resolved (the link layer resolves host names when `fly` binds).
    pub links: Vec<VehicleLink>,
    /// The legs in order (at least one): a mission without `[[legs]]` is the one leg of its
    /// `[formation]` with the vehicles' own slots (the paper's case).
    pub legs: Vec<LegSpec>,
    /// The envelope the references must stay in (`[limits]`), certified by `check`.
    pub limits: Limits,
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
    /// The MAVLink networks (`[[networks]]`) and each vehicle's; none: one network, every
    /// vehicle named by its id.
    pub networks: Networks,
    /// The shards of `fly --shard K/N` (`[cluster]`); `None`: the mission names none, and
    /// flies in one process.
    pub cluster: Option<ClusterSpec>,
}

/// How the companion reaches one vehicle (`vehicles[i].address` and `vehicles[i].listen`), as
/// written.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct VehicleLink {
    /// Where the companion sends to this vehicle (`fly` without `--sitl`): a UDP peer, or a
    /// serial device bridged to the vehicle's link in the companion; `None`: to the address
    /// its first datagram came from.
    pub address: Option<Endpoint>,
    /// Where the companion listens for this vehicle; `None`: `--port-base + i` on `--listen`
    /// (port `14540 + i` on every interface by default). A serial vehicle's link listens on
    /// loopback, for its bridge, whatever this says.
    pub listen: Option<UdpAddress>,
}

/// What the PX4 route's handshake accepts (`[px4]`, docs/PX4.md "The handshake").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4Spec {
    /// Fly a vehicle whose offboard-loss action (`COM_OBL_RC_ACT` 0 to 3) ends in Return mode
    /// (directly, or through a manual mode when RC is lost): each vehicle then climbs and flies
    /// home on its own when the stream pauses beyond `COM_OF_LOSS_T`, across the others' paths. Default false: such a vehicle is
    /// refused before arming.
    pub allow_rtl_on_offboard_loss: bool,
    /// How far a vehicle may travel while PX4 flies the last setpoint open loop after the stream
    /// stops, before its failsafe, m (`px4.max_open_loop_drift_m`, default
    /// [`DEFAULT_MAX_OPEN_LOOP_DRIFT_M`]): the handshake refuses a `COM_OF_LOSS_T` longer than the
    /// mission's worst instant allows (src/open_loop.rs).
    pub max_open_loop_drift_m: f64,
}

/// `px4.max_open_loop_drift_m` unless the mission says otherwise, m.
pub const DEFAULT_MAX_OPEN_LOOP_DRIFT_M: f64 = 0.3;

impl Default for Px4Spec {
    fn default() -> Px4Spec {
        Px4Spec { allow_rtl_on_offboard_loss: false, max_open_loop_drift_m: DEFAULT_MAX_OPEN_LOOP_DRIFT_M }
    }
}

/// MAVLink 2 signing: which key signs each vehicle's link, and whether unsigned traffic is
/// refused. The mission names key files (`formation keygen` makes them), never keys.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SigningSpec {
    /// Each vehicle's key file, in mission order: its own `signing_key_file`, else the
    /// formation's `signing.key_file`, relative paths taken from the mission file's
    /// directory; `None`: that vehicle's link is neither signed nor verified.
    pub key_files: Vec<Option<PathBuf>>,
    /// The formation's `signing.key_file` itself (resolved as above): the key the ground
    /// stations of `fly --gcs` sign their commands with; `None`: the mission names none.
    pub key_file: Option<PathBuf>,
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
    /// At `at_s` the vehicle's estimator resets (as an EKF position and heading reset): from
    /// then on the state it estimates, reports and flies its own loops on is the true state
    /// moved by `position_m` and turned by `yaw_deg` about the vertical, and its ODOMETRY's
    /// `reset_counter` counts one more. The vehicle itself does not move at that instant.
    EstimatorReset {
        /// Vehicle id.
        vehicle: u8,
        /// When, s of simulated time (the SITL's clock, as the other kinds' times).
        at_s: f64,
        /// The estimate's position jump, mission frame ENU, m; at most
        /// [`MAX_ESTIMATOR_RESET_M`] long.
        position_m: [f64; 3],
        /// The estimate's heading jump about the vertical (ENU, counter-clockwise seen from
        /// above), degrees, in [-180, 180].
        yaw_deg: f64,
    },
}

/// Longest position jump an `estimator-reset` fault may script, m (the SITL's own bound,
/// `formation_sitl::faults::MAX_RESET_JUMP_M`, is the same; `sitl_world`'s tests hold them
/// equal): a reset of an estimator that flies a formation metres apart is a re-alignment, not
/// a relocation.
pub const MAX_ESTIMATOR_RESET_M: f64 = 10.0;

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
    /// How `discrete-gsmc` carries its prediction (`guidance.predictor`, default `linear`).
    pub predictor: crate::guidance::PredictorKind,
    /// What the mission does not know about its vehicles (`[uncertainty]`).
    pub uncertainty: crate::guidance::uncertainty::Uncertainty,
    /// The part of the lumped disturbance the uncertainty adds, ground linear (m/s²) and body
    /// angular (rad/s²) acceleration (MATH.md section 9.7); zero without `[uncertainty]`.
    pub model_error_bound: Vector6<f64>,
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
            velocity_noise_mps: self.uncertainty.velocity_noise_mps,
            linear: self.predictor == crate::guidance::PredictorKind::Linear,
            ..Default::default()
        };
        crate::guidance::discrete::DiscreteGsmc::new(model, gains, dt_s, period_s, &bound, settings)
            .with_model_error(&self.model_error_bound)
            .with_sample_age(self.uncertainty.estimator_delay_ms * 1e-3)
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
    /// In flight from a leg's t2 to the next leg's start, a pair distance farther than this
    /// from the one of that leg's shape likewise.
    pub max_shape_error_m: f64,
    /// The innovation gate's tolerances beyond the airframe's envelope: position (m), velocity
    /// (m/s), attitude (rad), as the link's innovation gate applies them.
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
    /// In flight, a vehicle's battery whose remaining charge (SYS_STATUS or BATTERY_STATUS
    /// `battery_remaining`) stays below this for a second is a low battery: `fly.on_low_battery`'s
    /// action is taken. Percent, in (0, 100]; `None`: not watched.
    pub min_battery_percent: Option<f64>,
    /// Likewise for the voltage of one cell under load, V, from 2.5 to 4.35: BATTERY_STATUS's
    /// lowest cell when the vehicle reports its cells, else SYS_STATUS's pack voltage over
    /// [`SafetySpec::battery_cells`]; `None`: not watched.
    pub min_battery_v_per_cell: Option<f64>,
    /// Cells in series of every vehicle's pack, 1 to 14 (`safety.battery_cells`): needed by
    /// `min_battery_v_per_cell`, since a vehicle may report its pack's voltage alone.
    pub battery_cells: Option<u8>,
}

/// What `fly` does when a failsafe of the flight triggers (`fly.on_low_battery`,
/// `fly.on_geofence`): one of the operator's commands, asked by the failsafe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailsafeAction {
    /// Stop the formation, fly it back to its start poses, then land.
    Return,
    /// Stop the formation and land every vehicle where it is.
    Land,
    /// Every vehicle to its autopilot's HOLD, the mission ended.
    HoldAll,
}
formation_physics::named_enum!(FailsafeAction { Return => "return", Land => "land", HoldAll => "hold-all" });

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
    /// Ground stations the flight is shown to (`udpout:HOST:PORT` each; a host name is
    /// resolved when the flight starts).
    pub gcs: Vec<UdpAddress>,
    /// Reaction to a low battery (`safety.min_battery_percent`, `safety.min_battery_v_per_cell`);
    /// default `land`.
    pub on_low_battery: FailsafeAction,
    /// Reaction to a measured position outside `[limits] geofence`; default `hold-all`.
    pub on_geofence: FailsafeAction,
    /// Rate the vehicles are asked to send LOCAL_POSITION_NED and ATTITUDE_QUATERNION at, Hz:
    /// the fallback state when ODOMETRY is stale (0: off; `None`: the autopilot's own rates,
    /// PX4's 30 and 50 Hz). A large fleet turns it down: at 1000 vehicles the two streams are
    /// 80 000 datagrams a second the companion reads and drops.
    pub fallback_telemetry_hz: Option<f64>,
    /// Highest rate the vehicles are asked to report the setpoint in effect at
    /// (POSITION_TARGET_LOCAL_NED), Hz, for the loop delay; 0: none (the delay from TIMESYNC).
    pub echo_rate_hz: f64,
}

/// The sections every mission has (the others have defaults).
const REQUIRED_SECTIONS: [&str; 8] =
    ["formation", "vehicles", "airframe", "flight_control", "guidance", "disturbance", "simulation", "safety"];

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
        let lacks = |s: &str| !(table.contains_key(s) || s == "formation" && table.contains_key("legs"));
        let section = REQUIRED_SECTIONS.iter().find(|s| lacks(s))?;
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

    /// Mission time at which the last leg's motion ends, s: the reference is at rest after it.
    pub fn reference_end_s(&self) -> f64 {
        self.legs.last().map_or(0.0, LegSpec::motion_end_s)
    }

    /// Every vehicle's reference over the legs, from `starts` (mission order).
    pub fn references(&self, starts: &[StartPose]) -> Vec<VehicleReference> {
        plan_references(&self.legs, starts)
    }

    /// Mission time at which leg `index` ends, s: where the next one starts, or `duration_s`
    /// (the flight's length) for the last.
    pub fn leg_end_s(&self, index: usize, duration_s: f64) -> f64 {
        self.legs.get(index + 1).map_or(duration_s, |next| next.start_s)
    }
}
