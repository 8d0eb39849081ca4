//! The lifecycle decisions of a flight, pure and unit-tested: is discovery complete or has it
//! failed, may the mission start from the measured poses (Assumption 1), is a vehicle lost.
//! The shell in [`super`] gathers the facts (heartbeats, telemetry, clocks) and acts.

use std::fmt;

use formation_physics::plant::RigidBodyState;
use nalgebra::Vector3;

use crate::link::IdentityProblem;
use crate::mission::{Mission, VehicleName};
use crate::shaper::StartPose;

/// What discovery has found so far.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Discovery {
    /// Every vehicle's autopilot has sent a heartbeat.
    Complete,
    /// Still waiting for these vehicles (names, in mission order).
    Waiting(Vec<VehicleName>),
    /// A wrong or duplicate identity: an error, whatever else is found.
    Failed {
        /// The vehicle whose link heard it.
        vehicle: VehicleName,
        /// The first identity problem that link recorded.
        problem: IdentityProblem,
    },
}

/// Discovery from each link's facts: `(vehicle, heartbeat seen, identity problem)`.
pub(crate) fn discovery(links: &[(VehicleName, bool, Option<IdentityProblem>)]) -> Discovery {
    if let Some((vehicle, _, Some(problem))) = links.iter().find(|(_, _, p)| p.is_some()) {
        return Discovery::Failed { vehicle: vehicle.clone(), problem: *problem };
    }
    let missing: Vec<VehicleName> = links.iter().filter(|(_, seen, _)| !seen).map(|(id, ..)| id.clone()).collect();
    if missing.is_empty() {
        Discovery::Complete
    } else {
        Discovery::Waiting(missing)
    }
}

/// Why a vehicle may not start the mission.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum StartProblem {
    /// Farther from the mission's initial position than `fly.initial_tolerance_m`.
    NotAtStart {
        vehicle: VehicleName,
        /// Where it is, ground ENU, m.
        measured_m: Vector3<f64>,
        /// Where the mission expects it, ground ENU, m.
        expected_m: Vector3<f64>,
        /// Between the two, m (NaN for a NaN position).
        distance_m: f64,
        /// `fly.initial_tolerance_m`.
        tolerance_m: f64,
    },
    /// Moving or turning faster than `fly.at_rest_speed_mps` / `fly.at_rest_rate_radps`.
    NotAtRest {
        vehicle: VehicleName,
        /// Its speed, m/s.
        speed_mps: f64,
        /// The norm of its body rates, rad/s.
        rate_radps: f64,
        /// `fly.at_rest_speed_mps`.
        speed_limit_mps: f64,
        /// `fly.at_rest_rate_radps`.
        rate_limit_radps: f64,
    },
    /// No telemetry within `fly.step_timeout_s`.
    NoTelemetry { vehicle: VehicleName },
}

impl fmt::Display for StartProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StartProblem::NotAtStart { vehicle, measured_m: m, expected_m: e, distance_m, tolerance_m } => write!(
                f,
                "vehicle {vehicle} is at ({:.3}, {:.3}, {:.3}) m, {distance_m:.3} m from its mission start ({:.3}, {:.3}, {:.3}) m; at most fly.initial_tolerance_m = {tolerance_m} m is allowed",
                m.x, m.y, m.z, e.x, e.y, e.z
            ),
            StartProblem::NotAtRest { vehicle, speed_mps, rate_radps, speed_limit_mps, rate_limit_radps } => write!(
                f,
                "vehicle {vehicle} is not at rest: speed {speed_mps:.3} m/s (at most {speed_limit_mps}), body rate {rate_radps:.3} rad/s (at most {rate_limit_radps})"
            ),
            StartProblem::NoTelemetry { vehicle } => write!(f, "vehicle {vehicle} sends no usable position and attitude"),
        }
    }
}

/// Checks every vehicle against the mission's start (position within
/// `fly.initial_tolerance_m`, at rest) and returns the measured start poses the references
/// start from, or every problem found (all vehicles are checked, so one refusal names all).
pub(crate) fn check_start(
    mission: &Mission,
    measured: &[Option<RigidBodyState>],
) -> Result<Vec<StartPose>, Vec<StartProblem>> {
    let fly = &mission.fly;
    let mut problems = Vec::new();
    let mut starts = Vec::with_capacity(measured.len());
    for (index, (spec, state)) in mission.vehicles.iter().zip(measured).enumerate() {
        let Some(state) = state else {
            problems.push(StartProblem::NoTelemetry { vehicle: mission.vehicle_label(index) });
            continue;
        };
        let distance_m = (state.position_m - spec.initial_position_m).norm();
        if distance_m.is_nan() || distance_m > fly.initial_tolerance_m {
            problems.push(StartProblem::NotAtStart {
                vehicle: mission.vehicle_label(index),
                measured_m: state.position_m,
                expected_m: spec.initial_position_m,
                distance_m,
                tolerance_m: fly.initial_tolerance_m,
            });
        }
        let speed_mps = state.velocity_mps.norm();
        let rate_radps = state.angular_velocity_radps.norm();
        if speed_mps.is_nan()
            || rate_radps.is_nan()
            || speed_mps > fly.at_rest_speed_mps
            || rate_radps > fly.at_rest_rate_radps
        {
            problems.push(StartProblem::NotAtRest {
                vehicle: mission.vehicle_label(index),
                speed_mps,
                rate_radps,
                speed_limit_mps: fly.at_rest_speed_mps,
                rate_limit_radps: fly.at_rest_rate_radps,
            });
        }
        starts.push(StartPose { position_m: state.position_m, attitude: state.attitude });
    }
    if problems.is_empty() && starts.len() == mission.vehicles.len() {
        Ok(starts)
    } else {
        Err(problems)
    }
}

/// Why a vehicle counts as lost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum LossReason {
    /// Its newest telemetry is older than `fly.telemetry_timeout_s`.
    TelemetryTimeout {
        /// Age of the newest telemetry, s (infinite: never received).
        age_s: f64,
        /// `fly.telemetry_timeout_s`.
        timeout_s: f64,
    },
    /// Its last heartbeat is older than `fly.heartbeat_timeout_s`.
    HeartbeatTimeout {
        /// Age of the last heartbeat, s (infinite: never received).
        age_s: f64,
        /// `fly.heartbeat_timeout_s`.
        timeout_s: f64,
    },
}

impl fmt::Display for LossReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LossReason::TelemetryTimeout { age_s, timeout_s } => {
                write!(f, "its newest telemetry is {age_s:.3} s old (fly.telemetry_timeout_s = {timeout_s} s)")
            }
            LossReason::HeartbeatTimeout { age_s, timeout_s } => {
                write!(f, "no heartbeat for {age_s:.3} s (fly.heartbeat_timeout_s = {timeout_s} s)")
            }
        }
    }
}

/// Is a vehicle lost, from the ages of its newest telemetry and heartbeat (`None`: never
/// received, infinitely old)?
pub(crate) fn loss(
    telemetry_age_s: Option<f64>,
    heartbeat_age_s: Option<f64>,
    telemetry_timeout_s: f64,
    heartbeat_timeout_s: f64,
) -> Option<LossReason> {
    let telemetry_age_s = telemetry_age_s.unwrap_or(f64::INFINITY);
    if telemetry_age_s.is_nan() || telemetry_age_s > telemetry_timeout_s {
        return Some(LossReason::TelemetryTimeout { age_s: telemetry_age_s, timeout_s: telemetry_timeout_s });
    }
    let heartbeat_age_s = heartbeat_age_s.unwrap_or(f64::INFINITY);
    if heartbeat_age_s.is_nan() || heartbeat_age_s > heartbeat_timeout_s {
        return Some(LossReason::HeartbeatTimeout { age_s: heartbeat_age_s, timeout_s: heartbeat_timeout_s });
    }
    None
}

#[cfg(test)]
mod tests {
    use std::net::SocketAddr;

    use nalgebra::UnitQuaternion;

    use super::*;

    fn mission() -> Mission {
        Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap()
    }

    fn at(p: [f64; 3]) -> Option<RigidBodyState> {
        Some(RigidBodyState::at_rest(Vector3::from(p), UnitQuaternion::identity()))
    }

    #[test]
    fn discovery_waits_then_completes() {
        assert_eq!(discovery(&[(1.into(), true, None), (2.into(), false, None)]), Discovery::Waiting(vec![2.into()]));
        assert_eq!(discovery(&[(1.into(), true, None), (2.into(), true, None)]), Discovery::Complete);
    }

    #[test]
    fn a_wrong_identity_fails_discovery_even_when_all_were_seen() {
        let from: SocketAddr = "127.0.0.1:9".parse().unwrap();
        let problem = IdentityProblem::UnexpectedSystem { system_id: 7, from };
        assert_eq!(
            discovery(&[(1.into(), true, None), (2.into(), true, Some(problem))]),
            Discovery::Failed { vehicle: 2.into(), problem }
        );
    }

    #[test]
    fn start_poses_are_the_measured_ones() {
        let m = mission();
        let starts = check_start(&m, &[at([0.01, 0.0, 0.0]), at([-1.0, -1.0, 0.0]), at([-2.0, -2.0, 0.0])]).unwrap();
        assert_eq!(starts[0].position_m, Vector3::new(0.01, 0.0, 0.0));
    }

    #[test]
    fn every_vehicle_away_from_its_start_is_named() {
        let m = mission();
        let problems = check_start(&m, &[at([0.0, 0.0, 0.0]), at([1.0, -1.0, 0.0]), None]).unwrap_err();
        assert_eq!(problems.len(), 2);
        assert!(matches!(&problems[0], StartProblem::NotAtStart { vehicle, .. } if *vehicle == 2));
        assert!(problems[0].to_string().contains("initial_tolerance_m"));
        assert_eq!(problems[1], StartProblem::NoTelemetry { vehicle: 3.into() });
    }

    #[test]
    fn a_moving_vehicle_is_refused() {
        let m = mission();
        let mut moving = at([0.0, 0.0, 0.0]).unwrap();
        moving.velocity_mps = Vector3::new(0.5, 0.0, 0.0);
        let problems = check_start(&m, &[Some(moving), at([-1.0, -1.0, 0.0]), at([-2.0, -2.0, 0.0])]).unwrap_err();
        assert!(matches!(&problems[0], StartProblem::NotAtRest { vehicle, .. } if *vehicle == 1));
    }

    #[test]
    fn loss_by_telemetry_then_by_heartbeat() {
        assert_eq!(loss(Some(0.1), Some(0.5), 0.2, 3.0), None);
        assert_eq!(
            loss(Some(0.25), Some(0.5), 0.2, 3.0),
            Some(LossReason::TelemetryTimeout { age_s: 0.25, timeout_s: 0.2 })
        );
        assert_eq!(
            loss(Some(0.1), Some(3.5), 0.2, 3.0),
            Some(LossReason::HeartbeatTimeout { age_s: 3.5, timeout_s: 3.0 })
        );
        assert!(matches!(loss(None, None, 0.2, 3.0), Some(LossReason::TelemetryTimeout { .. })));
        assert!(matches!(loss(Some(f64::NAN), Some(0.0), 0.2, 3.0), Some(LossReason::TelemetryTimeout { .. })));
    }
}
