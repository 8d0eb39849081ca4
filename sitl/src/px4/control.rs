//! PX4's multicopter controllers, as `mc_pos_control` (`PositionControl`), `mc_att_control`
//! and `mc_rate_control` structure them, with PX4's default gains: what a stock PX4 flies when
//! its latest Offboard setpoint is a position (or it holds), and when it is an attitude with a
//! body thrust. Pure functions and a small state; every torque and thrust is in PX4's
//! normalised units, body FRD, for [`super::allocation`].
//!
//! - Position (the multicopter way): position P → velocity setpoint (plus the reference's),
//!   velocity PID → acceleration (plus the reference's; D on the measured acceleration),
//!   horizontal and vertical acceleration decoupled (`MPC_ACC_DECOUPLE`): the body's up axis
//!   along `(a_x, a_y, g)`, tilted at most `MPC_TILTMAX_AIR`, the collective thrust
//!   `m (g + a_z) / cos(tilt)` along it, the yaw from the setpoint.
//! - Attitude: P on the shortest-path quaternion error, `2 sign(w) imag(q⁻¹ q_sp)`, → body-rate
//!   setpoint within `MC_*RATE_MAX`; rate PID (D on the measured angular acceleration, the
//!   integrator limited to `MC_*R_INT_LIM` and faded for large errors as PX4's
//!   `RateControl` does) → normalised torque.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::frames::{swap_unit_quaternion, swap_vector};
use crate::hold::ReferencePoint;
use crate::plant::{RigidBodyState, GRAVITY_MPS2};

/// PX4's default gains (parameter names in the field docs; `mc_att_control_params.c`,
/// `mc_rate_control_params.c`, `mc_pos_control_params.c`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4Gains {
    /// `MC_ROLL_P`, `MC_PITCH_P`, `MC_YAW_P`: attitude error → rate, 1/s (FRD roll, pitch, yaw).
    pub attitude_p: Vector3<f64>,
    /// `MC_ROLLRATE_MAX`, `MC_PITCHRATE_MAX`, `MC_YAWRATE_MAX`, rad/s.
    pub rate_max_radps: Vector3<f64>,
    /// `MC_ROLLRATE_P`, `MC_PITCHRATE_P`, `MC_YAWRATE_P`: normalised torque per rad/s.
    pub rate_p: Vector3<f64>,
    /// `MC_*RATE_I`: normalised torque per rad.
    pub rate_i: Vector3<f64>,
    /// `MC_*RATE_D`: normalised torque per rad/s².
    pub rate_d: Vector3<f64>,
    /// `MC_RR_INT_LIM`, `MC_PR_INT_LIM`, `MC_YR_INT_LIM`: normalised torque.
    pub rate_integral_limit: Vector3<f64>,
    /// `MPC_XY_P`, `MPC_XY_P`, `MPC_Z_P`: position error → velocity, 1/s (ENU x, y, z).
    pub position_p: Vector3<f64>,
    /// `MPC_XY_VEL_P_ACC`, `MPC_Z_VEL_P_ACC`: velocity error → acceleration, 1/s.
    pub velocity_p: Vector3<f64>,
    /// `MPC_XY_VEL_I_ACC`, `MPC_Z_VEL_I_ACC`, 1/s².
    pub velocity_i: Vector3<f64>,
    /// `MPC_XY_VEL_D_ACC`, `MPC_Z_VEL_D_ACC`, dimensionless.
    pub velocity_d: Vector3<f64>,
    /// `MPC_TILTMAX_AIR`, rad.
    pub tilt_max_rad: f64,
}

impl Default for Px4Gains {
    fn default() -> Self {
        let xy_z = |xy: f64, z: f64| Vector3::new(xy, xy, z);
        Px4Gains {
            attitude_p: xy_z(6.5, 2.8),
            rate_max_radps: xy_z(220f64.to_radians(), 200f64.to_radians()),
            rate_p: xy_z(0.15, 0.2),
            rate_i: xy_z(0.2, 0.1),
            rate_d: xy_z(0.003, 0.0),
            rate_integral_limit: Vector3::repeat(0.3),
            position_p: xy_z(0.95, 1.0),
            velocity_p: xy_z(1.8, 4.0),
            velocity_i: xy_z(0.4, 2.0),
            velocity_d: xy_z(0.2, 0.0),
            tilt_max_rad: 45f64.to_radians(),
        }
    }
}

/// PX4's rate controller fades its integrator out for errors approaching this, rad/s
/// (`RateControl::updateIntegral`: 400°/s).
const INTEGRATOR_FADE_RADPS: f64 = 400.0 * std::f64::consts::PI / 180.0;

/// The controllers' memory: integrators and the last measurements for the D terms.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControllerState {
    velocity_integral_mps2: Vector3<f64>,
    previous_velocity_mps: Option<Vector3<f64>>,
    rate_integral: Vector3<f64>,
    previous_rates_radps: Option<Vector3<f64>>,
}

fn clamp3(v: Vector3<f64>, limit: &Vector3<f64>) -> Vector3<f64> {
    v.zip_map(limit, |x, l| x.clamp(-l, l))
}

/// Attitude P and rate PID: the normalised torque (FRD) that turns `body` towards `target`
/// (both body RFU → ENU).
pub fn attitude_torque(
    gains: &Px4Gains,
    state: &mut ControllerState,
    body: &RigidBodyState,
    target: &UnitQuaternion<f64>,
    dt_s: f64,
) -> Vector3<f64> {
    let attitude = swap_unit_quaternion(&body.attitude);
    let error = attitude.inverse() * swap_unit_quaternion(target);
    let sign = if error.w < 0.0 { -1.0 } else { 1.0 };
    let rate_setpoint = clamp3(gains.attitude_p.component_mul(&(error.imag() * (2.0 * sign))), &gains.rate_max_radps);
    let rates = swap_vector(&body.angular_velocity_radps);
    let rate_error = rate_setpoint - rates;
    let angular_acceleration = state.previous_rates_radps.map_or(Vector3::zeros(), |p| (rates - p) / dt_s);
    state.previous_rates_radps = Some(rates);
    let fade = rate_error.map(|e| (1.0 - (e / INTEGRATOR_FADE_RADPS).powi(2)).max(0.0));
    let integral = state.rate_integral + gains.rate_i.component_mul(&rate_error).component_mul(&fade) * dt_s;
    state.rate_integral = clamp3(integral, &gains.rate_integral_limit);
    gains.rate_p.component_mul(&rate_error) + state.rate_integral - gains.rate_d.component_mul(&angular_acceleration)
}

/// What the position controller asks of the attitude controller: an attitude (body RFU →
/// ENU) and a collective thrust along the body's up axis, N.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrustAttitude {
    /// Attitude setpoint.
    pub attitude: UnitQuaternion<f64>,
    /// Collective thrust, N (≥ 0).
    pub thrust_n: f64,
}

/// The position and velocity loops towards `reference` with ENU yaw `yaw_rad`, the multicopter
/// way, for a vehicle of `mass_kg`.
pub fn position_thrust(
    gains: &Px4Gains,
    state: &mut ControllerState,
    body: &RigidBodyState,
    reference: &ReferencePoint,
    yaw_rad: f64,
    mass_kg: f64,
    dt_s: f64,
) -> ThrustAttitude {
    let velocity_setpoint =
        reference.velocity_mps + gains.position_p.component_mul(&(reference.position_m - body.position_m));
    let velocity_error = velocity_setpoint - body.velocity_mps;
    let acceleration = state.previous_velocity_mps.map_or(Vector3::zeros(), |p| (body.velocity_mps - p) / dt_s);
    state.previous_velocity_mps = Some(body.velocity_mps);
    let integral = state.velocity_integral_mps2 + gains.velocity_i.component_mul(&velocity_error) * dt_s;
    state.velocity_integral_mps2 = clamp3(integral, &Vector3::repeat(GRAVITY_MPS2));
    let command =
        reference.acceleration_mps2 + gains.velocity_p.component_mul(&velocity_error) + state.velocity_integral_mps2
            - gains.velocity_d.component_mul(&acceleration);
    let up = limit_tilt(Vector3::new(command.x, command.y, GRAVITY_MPS2).normalize(), gains.tilt_max_rad);
    let thrust_n = (mass_kg * (GRAVITY_MPS2 + command.z) / up.z).max(0.0);
    ThrustAttitude { attitude: attitude_of(&up, yaw_rad), thrust_n }
}

/// `up` tilted at most `tilt_max_rad` from the vertical, its horizontal direction kept.
fn limit_tilt(up: Vector3<f64>, tilt_max_rad: f64) -> Vector3<f64> {
    let horizontal = (up.x * up.x + up.y * up.y).sqrt();
    if up.z.atan2(horizontal) >= std::f64::consts::FRAC_PI_2 - tilt_max_rad || horizontal == 0.0 {
        return up;
    }
    let (sin, cos) = tilt_max_rad.sin_cos();
    Vector3::new(up.x / horizontal * sin, up.y / horizontal * sin, cos)
}

/// The attitude whose body up axis is `up` and whose forward axis points at ENU yaw `yaw_rad`
/// as closely as that allows (PX4's `bodyzToAttitude`).
fn attitude_of(up: &Vector3<f64>, yaw_rad: f64) -> UnitQuaternion<f64> {
    let forward_heading = Vector3::new(-yaw_rad.sin(), yaw_rad.cos(), 0.0);
    let right = forward_heading.cross(up).normalize();
    let forward = up.cross(&right);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, forward, *up]));
    UnitQuaternion::from_rotation_matrix(&rotation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::yaw_of;

    #[test]
    fn a_lateral_acceleration_tilts_the_body_and_hover_is_level() {
        let gains = Px4Gains::default();
        let body = RigidBodyState::at_rest(Vector3::new(0.0, 0.0, 5.0), UnitQuaternion::identity());
        let at = |position_m| ReferencePoint {
            position_m,
            velocity_mps: Vector3::zeros(),
            acceleration_mps2: Vector3::zeros(),
        };
        let mut state = ControllerState::default();
        let hover = position_thrust(&gains, &mut state, &body, &at(body.position_m), 0.3, 2.0, 0.001);
        assert!((hover.thrust_n - 2.0 * GRAVITY_MPS2).abs() < 1e-9);
        assert!((hover.attitude * Vector3::z() - Vector3::z()).norm() < 1e-12, "level");
        assert!((yaw_of(&hover.attitude) - 0.3).abs() < 1e-12);
        // 1 m east of the target: the body tilts to push west, the yaw kept.
        let mut state = ControllerState::default();
        let east = position_thrust(&gains, &mut state, &body, &at(body.position_m - Vector3::x()), 0.0, 2.0, 0.001);
        let up = east.attitude * Vector3::z();
        assert!(up.x < -0.1 && up.y.abs() < 1e-12, "{up}");
        assert!((east.thrust_n * up.z - 2.0 * GRAVITY_MPS2).abs() < 1e-9, "the weight is carried");
        // Far away, the tilt stops at 45°.
        let mut state = ControllerState::default();
        let far =
            position_thrust(&gains, &mut state, &body, &at(body.position_m - 100.0 * Vector3::x()), 0.0, 2.0, 1e-3);
        assert!(((far.attitude * Vector3::z()).z.acos().to_degrees() - 45.0).abs() < 1e-9);
    }

    #[test]
    fn the_attitude_loop_turns_the_short_way_and_integrates() {
        let gains = Px4Gains::default();
        let body = RigidBodyState::at_rest(Vector3::zeros(), UnitQuaternion::identity());
        // A yaw of 10° to the left (ENU, about up) is a negative FRD yaw.
        let target = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 10f64.to_radians());
        let mut state = ControllerState::default();
        let torque = attitude_torque(&gains, &mut state, &body, &target, 0.001);
        assert!(torque.z < 0.0 && torque.x.abs() < 1e-12 && torque.y.abs() < 1e-12, "{torque}");
        // The same target as -q: the same torque.
        let mut again = ControllerState::default();
        let flipped = UnitQuaternion::new_unchecked(-target.into_inner());
        assert!((attitude_torque(&gains, &mut again, &body, &flipped, 0.001) - torque).norm() < 1e-12);
        assert!(state.rate_integral.z < 0.0);
    }
}
