//! Fault injection: scripted faults (a vehicle's link down over an interval, a rotor failing,
//! forged telemetry, an estimator reset, at given simulated times), and the seeded per-link impairments (loss,
//! latency, jitter, duplication, reordering) of `formation_physics::link_model`, re-exported
//! here under their old paths. The impairments live in the physics crate because the
//! companion's offline `simulate` models its link with them too.

pub use formation_physics::link_model::{FaultError, FaultyLink, LinkDirection, LinkFaults, LinkStats, Traffic};

/// Longest estimate position jump an [`ScriptedFault::EstimatorReset`] may script, m.
pub const MAX_RESET_JUMP_M: f64 = 10.0;

/// A fault that happens at a given simulated time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ScriptedFault {
    /// Every datagram to and from vehicle `system_id` is lost for `from_s ≤ t < to_s`.
    LinkDown {
        /// The vehicle.
        system_id: u8,
        /// Start of the outage.
        from_s: f64,
        /// End of the outage.
        to_s: f64,
    },
    /// Rotor `rotor` (0-based, 0..6) of vehicle `system_id` stops producing thrust at `at_s`.
    RotorFailure {
        /// The vehicle.
        system_id: u8,
        /// The rotor.
        rotor: usize,
        /// When.
        at_s: f64,
    },
    /// For `from_s ≤ t < to_s`, beside each ODOMETRY of vehicle `system_id` a forged one goes out
    /// from the vehicle's own socket (the source address an attacker forges): the true state
    /// moved by `offset_m` (ground ENU), stamped 0.5 ms later so that it would replace the true
    /// sample, unsigned (an attacker has no key).
    ForgedTelemetry {
        /// The vehicle.
        system_id: u8,
        /// Start, simulated time.
        from_s: f64,
        /// End, simulated time.
        to_s: f64,
        /// Displacement of the forged position, ground ENU, m.
        offset_m: [f64; 3],
    },
    /// At `at_s` vehicle `system_id`'s estimator resets, as an EKF position and heading reset
    /// does: from then on the state it estimates (reports, and flies its own loops on) is the
    /// true state moved by `position_m` and turned by `yaw_deg` about the vertical, and its
    /// ODOMETRY's `reset_counter` counts one more. The vehicle does not move at that instant.
    EstimatorReset {
        /// The vehicle.
        system_id: u8,
        /// When, simulated time.
        at_s: f64,
        /// The estimate's position jump, ground ENU, m.
        position_m: [f64; 3],
        /// The estimate's heading jump about ENU up (counter-clockwise from above), degrees.
        yaw_deg: f64,
    },
}

impl ScriptedFault {
    /// The vehicle the fault concerns.
    pub fn system_id(&self) -> u8 {
        match self {
            ScriptedFault::LinkDown { system_id, .. }
            | ScriptedFault::RotorFailure { system_id, .. }
            | ScriptedFault::ForgedTelemetry { system_id, .. }
            | ScriptedFault::EstimatorReset { system_id, .. } => *system_id,
        }
    }
}
