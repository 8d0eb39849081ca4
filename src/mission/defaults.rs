//! The values a mission's optional keys take when the file leaves them out.

use super::schema::RawFly;
use super::{AutopilotKind, OnComplete, OnVehicleLost};
use crate::guidance::Switching;

pub(super) fn default_estimator_time_constant_s() -> f64 {
    crate::guidance::discrete::ESTIMATOR_TIME_CONSTANT_S
}
pub(super) fn default_switching() -> Switching {
    Switching::Sign
}

/// A vehicle a metre off its reference is not flying the mission (the paper's law holds
/// millimetres; a PD alone, decimetres to metres).
pub(super) fn default_max_position_error_m() -> f64 {
    1.0
}
/// Half a metre off the desired pair distances: the shape is lost.
pub(super) fn default_max_shape_error_m() -> f64 {
    0.5
}
/// Beyond the airframe's own envelope, a sample may be this far from the prediction
/// (measurement noise of an EKF or a motion-capture system; a forged 2 m jump is not).
pub(super) fn default_gate_position_m() -> f64 {
    0.25
}
pub(super) fn default_gate_velocity_mps() -> f64 {
    1.0
}
pub(super) fn default_gate_attitude_deg() -> f64 {
    10.0
}
/// Two seconds of telemetry at the guidance rate, and two or more TIMESYNC round trips.
pub(super) fn default_preflight_s() -> f64 {
    2.0
}
/// `discrete-gsmc` holds its millimetres at 5 % loss (MATH.md section 9); twice that is a
/// link in trouble.
pub(super) fn default_max_loss_fraction() -> f64 {
    0.10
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

pub(super) fn default_hold_s() -> f64 {
    2.0
}
pub(super) fn default_initial_tolerance_m() -> f64 {
    0.3
}
pub(super) fn default_telemetry_timeout_s() -> f64 {
    0.2
}
pub(super) fn default_system_id() -> i64 {
    245
}
pub(super) fn default_component_id() -> i64 {
    191
}
/// PX4 SITL boots in a few seconds; a vehicle not heard from in 10 s is not coming.
pub(super) fn default_discover_timeout_s() -> f64 {
    10.0
}
/// Covers the slowest step, the switch to Offboard confirmed by a 1 Hz heartbeat, twice.
pub(super) fn default_step_timeout_s() -> f64 {
    5.0
}
/// Well above sensor noise of a vehicle on the ground, well below any deliberate motion.
pub(super) fn default_at_rest_speed_mps() -> f64 {
    0.1
}
pub(super) fn default_at_rest_rate_radps() -> f64 {
    0.1
}
/// MAVSDK drops a system after 3 s without a heartbeat (PROTOCOL.md).
pub(super) fn default_heartbeat_timeout_s() -> f64 {
    3.0
}
