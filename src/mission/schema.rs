//! The first stage of loading a mission: the TOML file as read, one serde struct per section,
//! each refusing keys it does not know. Enumerated settings are read by their `FromStr` here,
//! so a wrong name is refused with its line and column; ranges are [`super::validate`]'s.

use std::str::FromStr;

use formation_physics::plant::Integrator;
use formation_physics::vehicle::ActuatorModel;
use serde::{Deserialize, Deserializer};

use super::{AutopilotKind, FailsafeAction, OnComplete, OnSpoofing, OnVehicleLost};
use crate::guidance::{GuidanceMode, Switching};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawMission {
    pub(super) name: String,
    /// Free text for the reader of the file: accepted, never used.
    #[serde(default)]
    #[allow(dead_code)]
    pub(super) description: Option<String>,
    /// The one leg of a mission without `[[legs]]` (the paper's); refused beside `[[legs]]`.
    #[serde(default)]
    pub(super) formation: Option<RawFormation>,
    #[serde(default)]
    pub(super) legs: Vec<RawLeg>,
    pub(super) vehicles: Vec<RawVehicle>,
    pub(super) airframe: RawAirframe,
    pub(super) flight_control: RawFlightControl,
    pub(super) guidance: RawGuidance,
    pub(super) disturbance: RawDisturbance,
    pub(super) simulation: RawSimulation,
    pub(super) safety: RawSafety,
    #[serde(default)]
    pub(super) fly: RawFly,
    #[serde(default)]
    pub(super) faults: Vec<RawFault>,
    #[serde(default)]
    pub(super) origin: Option<RawOrigin>,
    #[serde(default)]
    pub(super) signing: Option<RawSigning>,
    #[serde(default)]
    pub(super) px4: RawPx4,
    #[serde(default)]
    pub(super) uncertainty: RawUncertainty,
    #[serde(default)]
    pub(super) limits: RawLimits,
    #[serde(default)]
    pub(super) networks: Vec<RawNetwork>,
    /// `[cluster]`: read in every build; only `fly --shard` in a build with the `cluster`
    /// feature uses it.
    #[serde(default)]
    pub(super) cluster: Option<RawCluster>,
}

/// `[[networks]]`: one MAVLink network of the mission, an id namespace with its addressing.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawNetwork {
    pub(super) name: String,
    /// Absent: `fly --listen` (every interface by default).
    #[serde(default)]
    pub(super) listen: Option<String>,
    pub(super) port_base: i64,
    /// Absent: `fly.system_id`.
    #[serde(default)]
    pub(super) system_id: Option<i64>,
}

/// `[cluster]`: the shards of `fly --shard K/N` (docs/CLUSTER.md).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCluster {
    pub(super) endpoints: Vec<String>,
    #[serde(default)]
    pub(super) max_clock_offset_ms: Option<f64>,
    #[serde(default, deserialize_with = "by_name")]
    pub(super) on_shard_lost: super::OnShardLost,
    #[serde(default)]
    pub(super) ready_timeout_s: Option<f64>,
}

/// `[[legs]]`: one leg of a mission (MATH.md section 4.1).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawLeg {
    pub(super) final_position_m: [f64; 3],
    /// Absent: the previous leg's (level for the first).
    #[serde(default)]
    pub(super) final_attitude_euler123_deg: Option<[f64; 3]>,
    pub(super) t1_s: f64,
    pub(super) t2_s: f64,
    pub(super) t3_s: f64,
    #[serde(default)]
    pub(super) hold_s: f64,
    #[serde(default)]
    pub(super) start_s: Option<f64>,
    #[serde(default, deserialize_with = "by_name")]
    pub(super) shape_change: crate::shaper::ShapeChange,
    /// Absent: the previous leg's shape (the vehicles' own `offset_m` for the first).
    #[serde(default)]
    pub(super) shape: Option<Vec<RawSlot>>,
}

/// One vehicle's slot in a leg's `shape`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSlot {
    pub(super) id: i64,
    pub(super) offset_m: [f64; 3],
    /// Absent: the vehicle's attitude in the formation of the previous leg.
    #[serde(default)]
    pub(super) attitude_euler123_deg: Option<[f64; 3]>,
}

/// `[limits]`: every key optional.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawLimits {
    pub(super) max_altitude_m: Option<f64>,
    pub(super) max_speed_mps: Option<f64>,
    pub(super) max_acceleration_mps2: Option<f64>,
    pub(super) max_angular_rate_degps: Option<f64>,
    pub(super) geofence: Option<RawGeofence>,
}

/// `[limits.geofence]`: `min_m` and `max_m` (a box), or `polygon_m`, `floor_m` and `ceiling_m`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawGeofence {
    pub(super) min_m: Option<[f64; 3]>,
    pub(super) max_m: Option<[f64; 3]>,
    pub(super) polygon_m: Option<Vec<[f64; 2]>>,
    pub(super) floor_m: Option<f64>,
    pub(super) ceiling_m: Option<f64>,
}

/// `[uncertainty]`: what the mission does not know about its vehicles (MATH.md section 9.7).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawUncertainty {
    pub(super) mass_fraction: f64,
    pub(super) inertia_fraction: f64,
    pub(super) rotor_time_constant_s: f64,
    pub(super) wind_mps: f64,
    pub(super) drag_area_m2: f64,
    pub(super) velocity_noise_mps: f64,
    pub(super) estimator_delay_ms: f64,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawPx4 {
    pub(super) allow_rtl_on_offboard_loss: bool,
    pub(super) max_open_loop_drift_m: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawSigning {
    pub(super) key_file: Option<String>,
    pub(super) require: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawOrigin {
    pub(super) lat_deg: f64,
    pub(super) lon_deg: f64,
    #[serde(default)]
    pub(super) alt_m: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "kebab-case")]
pub(super) enum RawFault {
    LinkDown { vehicle: i64, from_s: f64, to_s: f64 },
    RotorFailure { vehicle: i64, rotor: i64, at_s: f64 },
    ForgedTelemetry { vehicle: i64, from_s: f64, to_s: f64, offset_m: [f64; 3] },
    EstimatorReset { vehicle: i64, at_s: f64, position_m: [f64; 3], yaw_deg: f64 },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawFormation {
    pub(super) final_position_m: [f64; 3],
    #[serde(default)]
    pub(super) final_attitude_euler123_deg: [f64; 3],
    pub(super) t1_s: f64,
    pub(super) t2_s: f64,
    pub(super) t3_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawVehicle {
    pub(super) id: i64,
    pub(super) initial_position_m: [f64; 3],
    #[serde(default)]
    pub(super) initial_attitude_euler123_deg: [f64; 3],
    /// The vehicle's slot in the first leg's shape, unless that leg gives a `shape`.
    #[serde(default)]
    pub(super) offset_m: Option<[f64; 3]>,
    #[serde(default)]
    pub(super) attitude_euler123_deg: Option<[f64; 3]>,
    #[serde(default)]
    pub(super) address: Option<String>,
    #[serde(default)]
    pub(super) listen: Option<String>,
    #[serde(default)]
    pub(super) signing_key_file: Option<String>,
    #[serde(default, deserialize_with = "by_name_option")]
    pub(super) autopilot: Option<AutopilotKind>,
    /// The `[[networks]]` entry's name; optional while the mission has at most one.
    #[serde(default)]
    pub(super) network: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawAirframe {
    pub(super) mass_kg: f64,
    pub(super) inertia_diag_kgm2: [f64; 3],
    pub(super) arm_length_m: f64,
    pub(super) tilt_deg: f64,
    pub(super) drag_torque_per_thrust_m: f64,
    pub(super) rotor_time_constant_s: f64,
    pub(super) rotor_max_thrust_n: f64,
    pub(super) rotor_min_thrust_n: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawFlightControl {
    pub(super) k1: [f64; 3],
    pub(super) k2: [f64; 3],
    pub(super) k3: [f64; 3],
    pub(super) k4: [f64; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawGuidance {
    #[serde(default)]
    pub(super) gain: Option<[f64; 6]>,
    #[serde(default)]
    pub(super) margin: Option<[f64; 6]>,
    #[serde(default)]
    pub(super) force_bound_n: Option<[f64; 3]>,
    #[serde(default)]
    pub(super) torque_bound_nm: Option<[f64; 3]>,
    #[serde(default = "RawGuidance::default_switching", deserialize_with = "by_name")]
    pub(super) switching: Switching,
    pub(super) rate_hz: f64,
    #[serde(default, deserialize_with = "by_name_option")]
    pub(super) law: Option<GuidanceMode>,
    #[serde(default = "RawGuidance::default_estimator_time_constant_s")]
    pub(super) estimator_time_constant_s: f64,
    #[serde(default, deserialize_with = "by_name")]
    pub(super) predictor: crate::guidance::PredictorKind,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, tag = "model", rename_all = "kebab-case")]
pub(super) enum RawDisturbance {
    None,
    Cosine { amplitude: [f64; 6], angular_frequency_radps: f64, phase_step_deg: f64 },
    Constant { value: [f64; 6] },
    BoundedRandom { bound: [f64; 6], max_frequency_hz: f64, seed: u64 },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSimulation {
    pub(super) dt_s: f64,
    pub(super) duration_s: f64,
    #[serde(deserialize_with = "by_name")]
    pub(super) integrator: Integrator,
    #[serde(deserialize_with = "by_name")]
    pub(super) actuators: ActuatorModel,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSafety {
    pub(super) min_separation_m: f64,
    #[serde(default = "RawSafety::default_max_position_error_m")]
    pub(super) max_position_error_m: f64,
    #[serde(default = "RawSafety::default_max_shape_error_m")]
    pub(super) max_shape_error_m: f64,
    #[serde(default = "RawSafety::default_gate_position_m")]
    pub(super) gate_position_m: f64,
    #[serde(default = "RawSafety::default_gate_velocity_mps")]
    pub(super) gate_velocity_mps: f64,
    #[serde(default = "RawSafety::default_gate_attitude_deg")]
    pub(super) gate_attitude_deg: f64,
    #[serde(default = "RawSafety::default_preflight_s")]
    pub(super) preflight_s: f64,
    #[serde(default)]
    pub(super) max_round_trip_ms: Option<f64>,
    #[serde(default = "RawSafety::default_max_loss_fraction")]
    pub(super) max_loss_fraction: f64,
    #[serde(default, deserialize_with = "by_name")]
    pub(super) on_spoofing: OnSpoofing,
    #[serde(default)]
    pub(super) min_battery_percent: Option<f64>,
    #[serde(default)]
    pub(super) min_battery_v_per_cell: Option<f64>,
    #[serde(default)]
    pub(super) battery_cells: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawFly {
    pub(super) duration_s: Option<f64>,
    pub(super) hold_s: f64,
    pub(super) initial_tolerance_m: f64,
    pub(super) telemetry_timeout_s: f64,
    #[serde(deserialize_with = "by_name")]
    pub(super) on_vehicle_lost: OnVehicleLost,
    #[serde(deserialize_with = "by_name")]
    pub(super) on_complete: OnComplete,
    pub(super) system_id: i64,
    pub(super) component_id: i64,
    pub(super) discover_timeout_s: f64,
    pub(super) step_timeout_s: f64,
    pub(super) at_rest_speed_mps: f64,
    pub(super) at_rest_rate_radps: f64,
    pub(super) heartbeat_timeout_s: f64,
    #[serde(deserialize_with = "by_name")]
    pub(super) autopilot: AutopilotKind,
    pub(super) gcs: Vec<String>,
    #[serde(deserialize_with = "by_name")]
    pub(super) on_low_battery: FailsafeAction,
    #[serde(deserialize_with = "by_name")]
    pub(super) on_geofence: FailsafeAction,
    pub(super) fallback_telemetry_hz: Option<f64>,
    pub(super) echo_rate_hz: f64,
}

/// Reads an enumerated setting through its `FromStr`, the one table of names the command
/// line and the summaries use too; the TOML parser puts the line, the column and the text of
/// the offending line before the message, which names the value and what is allowed.
pub(crate) fn by_name<'de, D, T>(deserializer: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: FromStr,
    T::Err: std::fmt::Display,
{
    let text = String::deserialize(deserializer)?;
    text.parse().map_err(serde::de::Error::custom)
}

/// [`by_name`] for an optional key (absent: `None`, with `#[serde(default)]`).
pub(super) fn by_name_option<'de, D, T>(deserializer: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: FromStr,
    T::Err: std::fmt::Display,
{
    by_name(deserializer).map(Some)
}
