//! The values a mission's optional keys take when the file leaves them out. A section whose
//! keys are all optional (`[fly]`, and `[px4]` and `[signing]`, whose defaults are `false` and
//! none) is read with `#[serde(default)]` from its `Default`; `[safety]` and `[guidance]` each
//! have a key every mission states (`min_separation_m`, `rate_hz`), which a section-wide
//! default would fill in silently, so their optional keys name their default one by one, an
//! associated function of the section's struct.

use super::schema::{RawFly, RawGuidance, RawSafety, RawUncertainty};
use super::{AutopilotKind, FailsafeAction, OnComplete, OnVehicleLost};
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
impl Default for RawUncertainty {
    /// Nothing uncertain; the drag area of a 1 kg hexacopter seen from the side (0.05 m²,
    /// with `C_d = 1`), used only once `wind_mps` is given.
    fn default() -> Self {
        Self {
            mass_fraction: 0.0,
            inertia_fraction: 0.0,
            rotor_time_constant_s: 0.0,
            wind_mps: 0.0,
            drag_area_m2: 0.05,
            velocity_noise_mps: 0.0,
            estimator_delay_ms: 0.0,
        }
    }
}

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
            // A pack below its bound cannot hold the formation up for long: land it now.
            on_low_battery: FailsafeAction::Land,
            // A breach is something the mission did not plan (wind, a fault): stop where the
            // formation is, a few centimetres out, rather than fly an uncertified path.
            on_geofence: FailsafeAction::HoldAll,
            // The autopilot's own rates: the fallback costs a small fleet nothing.
            fallback_telemetry_hz: None,
            // Each report is one measurement of the loop delay (the median of the last 15).
            echo_rate_hz: 50.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use crate::guidance::Switching;
    use crate::mission::{AutopilotKind, FailsafeAction, Mission, OnComplete, OnSpoofing, OnVehicleLost};

    /// The paper's mission up to its `[fly]` section, without the optional `switching`.
    fn without_optional_sections() -> String {
        let paper = include_str!("../../config/paper.toml");
        let text = &paper[..paper.find("\n[fly]\n").expect("paper.toml has [fly]")];
        let lines: Vec<&str> = text.lines().filter(|line| !line.starts_with("switching =")).collect();
        assert_eq!(lines.len() + 1, text.lines().count(), "paper.toml states guidance.switching");
        lines.join("\n")
    }

    #[test]
    fn a_mission_that_leaves_out_every_optional_key_gets_the_documented_values() {
        let mission = Mission::parse(&without_optional_sections(), Path::new("m.toml")).unwrap();
        let fly = &mission.fly;
        assert_eq!(
            (fly.duration_s, fly.hold_s, fly.initial_tolerance_m, fly.telemetry_timeout_s),
            (12.0, 2.0, 0.3, 0.2)
        );
        assert_eq!((fly.on_vehicle_lost, fly.on_complete), (OnVehicleLost::HoldAll, OnComplete::Hold));
        assert_eq!((fly.system_id, fly.component_id), (245, 191));
        assert_eq!((fly.discover_timeout_s, fly.step_timeout_s, fly.heartbeat_timeout_s), (10.0, 5.0, 3.0));
        assert_eq!((fly.at_rest_speed_mps, fly.at_rest_rate_radps), (0.1, 0.1));
        assert_eq!((fly.autopilot, fly.gcs.len()), (AutopilotKind::Formation, 0));
        let safety = &mission.safety;
        assert_eq!((safety.max_position_error_m, safety.max_shape_error_m), (1.0, 0.5));
        assert_eq!(safety.gate_tolerances, (0.25, 1.0, 10f64.to_radians()));
        assert_eq!((safety.preflight_s, safety.max_round_trip_ms, safety.max_loss_fraction), (2.0, None, 0.10));
        assert_eq!(safety.on_spoofing, OnSpoofing::HoldAll);
        assert_eq!(
            (safety.min_battery_percent, safety.min_battery_v_per_cell, safety.battery_cells),
            (None, None, None)
        );
        assert_eq!((fly.on_low_battery, fly.on_geofence), (FailsafeAction::Land, FailsafeAction::HoldAll));
        assert_eq!(mission.guidance.gains.switching, Switching::Sign);
        assert_eq!(mission.guidance.estimator_time_constant_s, 0.02);
        assert!(!mission.px4.allow_rtl_on_offboard_loss);
        assert_eq!((mission.signing.key_files, mission.signing.require), (vec![None, None, None], false));
    }

    #[test]
    fn a_partial_fly_section_keeps_the_other_keys_defaults() {
        let text = without_optional_sections() + "\n[fly]\nhold_s = 5.0\nsystem_id = 200\n";
        let fly = Mission::parse(&text, Path::new("m.toml")).unwrap().fly;
        assert_eq!((fly.hold_s, fly.system_id), (5.0, 200));
        assert_eq!((fly.initial_tolerance_m, fly.component_id, fly.heartbeat_timeout_s), (0.3, 191, 3.0));
    }
}
