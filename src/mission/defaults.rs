//! The values a mission's optional keys take when the file leaves them out. A section whose
//! keys are all optional (`[fly]`, and `[px4]` and `[signing]`, whose defaults are `false` and
//! none) is read with `#[serde(default)]` from its `Default`; `[safety]` and `[guidance]` each
//! have a key every mission states (`min_separation_m`, `rate_hz`), which a section-wide
//! default would fill in silently, so their optional keys name their default one by one, an
//! associated function of the section's struct.

use super::schema::{RawFly, RawGuidance, RawSafety};
use super::{AutopilotKind, OnComplete, OnVehicleLost};
use crate::guidance::Switching;

/// `[guidance]`'s optional keys (`rate_hz` has no default).
impl RawGuidance {
    pub(super) fn default_estimator_time_constant_s() -> f64 {
        crate::guidance::discrete::ESTIMATOR_TIME_CONSTANT_S
    }

    pub(super) fn default_switching() -> Switching {
        Switching::Sign
    }
}

/// `[safety]`'s optional keys (`min_separation_m` has no default).
impl RawSafety {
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
}

/// `[fly]`'s keys, each at its default (a mission without `[fly]` flies with all of them).
impl Default for RawFly {
    fn default() -> Self {
        Self {
            duration_s: None,
            hold_s: 2.0,
            initial_tolerance_m: 0.3,
            telemetry_timeout_s: 0.2,
            on_vehicle_lost: OnVehicleLost::default(),
            on_complete: OnComplete::default(),
            // PROTOCOL.md: the companion is system 245, component 191.
            system_id: 245,
            component_id: 191,
            // PX4 SITL boots in a few seconds; a vehicle not heard from in 10 s is not coming.
            discover_timeout_s: 10.0,
            // Covers the slowest step, the switch to Offboard confirmed by a 1 Hz heartbeat, twice.
            step_timeout_s: 5.0,
            // Well above sensor noise of a vehicle on the ground, well below any deliberate motion.
            at_rest_speed_mps: 0.1,
            at_rest_rate_radps: 0.1,
            // MAVSDK drops a system after 3 s without a heartbeat (PROTOCOL.md).
            heartbeat_timeout_s: 3.0,
            autopilot: AutopilotKind::default(),
            gcs: Vec::new(),
        }
    }
}
