//! The onboard hold controller: what flies the vehicle when no live Offboard stream does (HOLD,
//! LAND, the hold of a stale stream), so that a vehicle whose companion died keeps its place
//! under the disturbance. The paper's soft PD (eqs. 14-15) stays the Offboard inner loop; it
//! has no integral action and cannot hold the paper's torques (MATH.md section 5).
//!
//! The structure of PX4's multicopter controllers (`mc_pos_control`, `mc_att_control`,
//! `mc_rate_control`), with PX4's default gains:
//! - position P → velocity setpoint (`MPC_Z_P` 1.0 1/s), plus the reference's velocity;
//! - velocity PID → acceleration (`MPC_Z_VEL_P_ACC` 4.0 1/s, `MPC_Z_VEL_I_ACC` 2.0 1/s²,
//!   `MPC_Z_VEL_D_ACC` 0; D on the measured acceleration, the integrator limited to g as PX4
//!   limits its vertical one), plus the reference's acceleration; the force is `m (a + g e3)`
//!   in the ground frame. PX4's vertical gains act on all three axes: a fully actuated vehicle
//!   makes a horizontal force the way a multicopter makes a vertical one, with its rotors and
//!   no tilt. PX4's lower horizontal defaults (`MPC_XY_P` 0.95, `MPC_XY_VEL_P_ACC` 1.8,
//!   `MPC_XY_VEL_I_ACC` 0.4, `MPC_XY_VEL_D_ACC` 0.2) leave room for the attitude loop that
//!   tilts a multicopter to push sideways; here they held the paper's disturbance to 0.47-0.50 m
//!   from rest and 0.51 m from 2 m/s (`tests/hold.rs`, 30 s), the vertical ones to 0.18 m;
//! - attitude P on the shortest-path quaternion error → body-rate setpoint (`MC_ROLL_P` =
//!   `MC_PITCH_P` 6.5, `MC_YAW_P` 2.8 1/s; rates limited to `MC_ROLLRATE_MAX` 220°/s and
//!   `MC_YAWRATE_MAX` 200°/s);
//! - rate PID → torque (`MC_ROLLRATE_P` 0.15, `_I` 0.2, `_D` 0.003, `MC_YAWRATE_P` 0.2, `_I`
//!   0.1, `_D` 0, integrator limit `MC_RR_INT_LIM` 0.3; D on the measured angular
//!   acceleration). PX4's rate gains are in units of its normalised torque, which its control
//!   allocation turns into the airframe's full torque; here the unit is this airframe's torque
//!   authority per axis (the torque the rotors add about that axis alone from hover before one
//!   reaches a limit), and the torque is `J α + ω × Jω` with `α` the gains' output scaled by
//!   authority / inertia.
//!
//! The reference starts where the vehicle is, moving as it moves, and brakes at constant
//! deceleration (`MPC_ACC_HOR`, 3 m/s²) to the stopping point, as PX4's Loiter brakes to the
//! point where it can stop rather than overshoot and come back (PX4 brakes the horizontal
//! velocity with a jerk limit as well; here the whole velocity, at constant deceleration). LAND
//! adds a descent at the landing speed. Pure functions and a small state; no allocation.

use nalgebra::{UnitQuaternion, Vector3};

use crate::attitude::quaternion_from_mrp;
use crate::plant::{MassProperties, RigidBodyState, Wrench, GRAVITY_MPS2};

/// PX4's `MPC_ACC_HOR`, m/s²: the deceleration of the braking reference.
pub const BRAKING_MPS2: f64 = 3.0;
/// Where a landing reference stops descending, m (below the ground, so the vehicle touches
/// down with less than its weight in lift and the touchdown is detected).
pub const LANDING_FLOOR_M: f64 = -1.0;

/// The gains of the hold controller, per axis: ground ENU for the translation, body RFU for
/// the rotation (RFU x and y are FRD's pitch and roll axes, whose PX4 gains are equal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoldGains {
    /// Position error → velocity, 1/s.
    pub position_p: Vector3<f64>,
    /// Velocity error → acceleration, 1/s.
    pub velocity_p: Vector3<f64>,
    /// Integral of the velocity error → acceleration, 1/s².
    pub velocity_i: Vector3<f64>,
    /// Measured acceleration → acceleration (subtracted), dimensionless.
    pub velocity_d: Vector3<f64>,
    /// Bound of each component of the velocity integrator, m/s².
    pub velocity_integral_limit_mps2: f64,
    /// Attitude error (rad) → body-rate setpoint, 1/s.
    pub attitude_p: Vector3<f64>,
    /// Largest body-rate setpoint per axis, rad/s.
    pub rate_limit_radps: Vector3<f64>,
    /// Rate error → angular acceleration, 1/s.
    pub rate_p: Vector3<f64>,
    /// Integral of the rate error → angular acceleration, 1/s².
    pub rate_i: Vector3<f64>,
    /// Measured angular acceleration → angular acceleration (subtracted), dimensionless.
    pub rate_d: Vector3<f64>,
    /// Bound of each component of the rate integrator, rad/s².
    pub rate_integral_limit_radps2: Vector3<f64>,
}

impl HoldGains {
    /// PX4's defaults (module documentation) for a vehicle of this mass and inertia whose rotors
    /// can add `torque_authority_nm` about each body axis from hover.
    pub fn px4(mass: &MassProperties, torque_authority_nm: &Vector3<f64>) -> HoldGains {
        let xy_z = |xy: f64, z: f64| Vector3::new(xy, xy, z);
        // PX4's normalised torque per unit → angular acceleration, per axis.
        let inertia = Vector3::new(mass.inertia_kgm2[(0, 0)], mass.inertia_kgm2[(1, 1)], mass.inertia_kgm2[(2, 2)]);
        let scale = torque_authority_nm.component_div(&inertia);
        HoldGains {
            position_p: Vector3::repeat(1.0),
            velocity_p: Vector3::repeat(4.0),
            velocity_i: Vector3::repeat(2.0),
            velocity_d: Vector3::repeat(0.0),
            velocity_integral_limit_mps2: GRAVITY_MPS2,
            attitude_p: xy_z(6.5, 2.8),
            rate_limit_radps: xy_z(220f64.to_radians(), 200f64.to_radians()),
            rate_p: xy_z(0.15, 0.2).component_mul(&scale),
            rate_i: xy_z(0.2, 0.1).component_mul(&scale),
            rate_d: xy_z(0.003, 0.0).component_mul(&scale),
            rate_integral_limit_radps2: Vector3::repeat(0.3).component_mul(&scale),
        }
    }
}

/// What the hold controller follows: a reference that starts at the vehicle's position and
/// velocity when the hold began, brakes to a stop, and (landing) descends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoldReference {
    /// The vehicle time the hold began, µs; a new value restarts the controller's integrators.
    pub since_us: u64,
    /// Position at the start, ENU.
    pub start_position_m: Vector3<f64>,
    /// Velocity at the start, ENU; braked to zero.
    pub start_velocity_mps: Vector3<f64>,
    /// Attitude to hold, as an MRP (body RFU → ENU).
    pub mrp: Vector3<f64>,
    /// Landing: descent speed, m/s, from the start height down to [`LANDING_FLOOR_M`].
    pub descent_mps: Option<f64>,
    /// Deceleration of the braking, m/s².
    pub braking_mps2: f64,
    /// Return to launch: after the braking, the path home (the descent at `descent_mps`
    /// begins above home instead of at once).
    pub return_path: Option<ReturnPath>,
}

/// PX4's RTL without its cone (`RTL::findRtlDestination`, `RTL_CONE_ANG` 0): climb straight up
/// to the return altitude, fly level to above home, descend there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReturnPath {
    /// Home, ENU, m.
    pub home_m: Vector3<f64>,
    /// ENU height of the leg home: the higher of the braking's end and home + `RTL_RETURN_ALT`.
    pub altitude_m: f64,
    /// Climb speed, m/s (PX4's `MPC_Z_V_AUTO_UP`).
    pub climb_mps: f64,
    /// Horizontal speed home, m/s (PX4's `MPC_XY_CRUISE`).
    pub cruise_mps: f64,
}

/// PX4's `RTL_RETURN_ALT` default, m above home.
pub const RTL_RETURN_ALT_M: f64 = 60.0;
/// PX4's `MPC_Z_V_AUTO_UP` default, m/s.
pub const AUTO_CLIMB_MPS: f64 = 3.0;
/// PX4's `MPC_XY_CRUISE` default, m/s.
pub const CRUISE_MPS: f64 = 5.0;

/// A point of the reference: position, velocity, acceleration (ENU).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferencePoint {
    /// Position, m.
    pub position_m: Vector3<f64>,
    /// Velocity, m/s.
    pub velocity_mps: Vector3<f64>,
    /// Acceleration, m/s².
    pub acceleration_mps2: Vector3<f64>,
}

impl HoldReference {
    /// A hold of `body` from `now_us`: braking from its velocity, then still, at `mrp`.
    pub fn hold(now_us: u64, body: &RigidBodyState, mrp: Vector3<f64>, braking_mps2: f64) -> Self {
        HoldReference {
            since_us: now_us,
            start_position_m: body.position_m,
            start_velocity_mps: body.velocity_mps,
            mrp,
            descent_mps: None,
            braking_mps2,
            return_path: None,
        }
    }

    /// A return to `home_m` of `body` from `now_us`: braking, the climb to the return altitude,
    /// the leg home, the descent at `descent_mps` (level, at `mrp`).
    pub fn returning(
        now_us: u64,
        body: &RigidBodyState,
        mrp: Vector3<f64>,
        braking_mps2: f64,
        descent_mps: f64,
        home_m: Vector3<f64>,
    ) -> Self {
        let mut reference = HoldReference::hold(now_us, body, mrp, braking_mps2);
        let altitude_m = reference.stop_position_m().z.max(home_m.z + RTL_RETURN_ALT_M);
        reference.descent_mps = Some(descent_mps);
        reference.return_path =
            Some(ReturnPath { home_m, altitude_m, climb_mps: AUTO_CLIMB_MPS, cruise_mps: CRUISE_MPS });
        reference
    }

    /// A landing of `body` from `now_us`: its horizontal velocity braked, descending at
    /// `descent_mps`, at `mrp`.
    pub fn landing(now_us: u64, body: &RigidBodyState, mrp: Vector3<f64>, braking_mps2: f64, descent_mps: f64) -> Self {
        let horizontal = Vector3::new(body.velocity_mps.x, body.velocity_mps.y, 0.0);
        HoldReference {
            start_velocity_mps: horizontal,
            descent_mps: Some(descent_mps),
            ..HoldReference::hold(now_us, body, mrp, braking_mps2)
        }
    }

    /// Where the braking ends (before a landing's descent).
    pub fn stop_position_m(&self) -> Vector3<f64> {
        let speed = self.start_velocity_mps.norm();
        if speed == 0.0 || self.braking_mps2 <= 0.0 {
            return self.start_position_m;
        }
        self.start_position_m + self.start_velocity_mps * (speed / (2.0 * self.braking_mps2))
    }

    /// The reference at `now_us`.
    pub fn at(&self, now_us: u64) -> ReferencePoint {
        let t = now_us.saturating_sub(self.since_us) as f64 * 1e-6;
        let v0 = self.start_velocity_mps;
        let speed = v0.norm();
        let braking_s = if self.braking_mps2 > 0.0 { speed / self.braking_mps2 } else { 0.0 };
        let mut point = if t < braking_s {
            let direction = v0 / speed;
            ReferencePoint {
                position_m: self.start_position_m + v0 * t - direction * (0.5 * self.braking_mps2 * t * t),
                velocity_mps: v0 - direction * (self.braking_mps2 * t),
                acceleration_mps2: -direction * self.braking_mps2,
            }
        } else {
            ReferencePoint {
                position_m: self.stop_position_m(),
                velocity_mps: Vector3::zeros(),
                acceleration_mps2: Vector3::zeros(),
            }
        };
        if let Some(path) = self.return_path {
            return if t < braking_s {
                point
            } else {
                path.at(self.stop_position_m(), t - braking_s, self.descent_mps)
            };
        }
        if let Some(descent) = self.descent_mps {
            let z = self.start_position_m.z - descent * t;
            point.position_m.z = z.max(LANDING_FLOOR_M);
            point.velocity_mps.z = if z > LANDING_FLOOR_M { -descent } else { 0.0 };
            point.acceleration_mps2.z = 0.0;
        }
        point
    }
}

impl ReturnPath {
    /// The path `t` s after the braking ended at `stop_m`, descending at `descent_mps`.
    fn at(&self, stop_m: Vector3<f64>, t: f64, descent_mps: Option<f64>) -> ReferencePoint {
        let still = |position_m: Vector3<f64>, velocity_mps: Vector3<f64>| ReferencePoint {
            position_m,
            velocity_mps,
            acceleration_mps2: Vector3::zeros(),
        };
        let climb_s = (self.altitude_m - stop_m.z).max(0.0) / self.climb_mps;
        if t < climb_s {
            return still(stop_m + Vector3::z() * (self.climb_mps * t), Vector3::z() * self.climb_mps);
        }
        let top = Vector3::new(stop_m.x, stop_m.y, self.altitude_m);
        let leg = Vector3::new(self.home_m.x - top.x, self.home_m.y - top.y, 0.0);
        let cruise_s = leg.norm() / self.cruise_mps;
        let t = t - climb_s;
        if t < cruise_s {
            let direction = leg / leg.norm();
            return still(top + direction * (self.cruise_mps * t), direction * self.cruise_mps);
        }
        let above_home = Vector3::new(self.home_m.x, self.home_m.y, self.altitude_m);
        let descent = descent_mps.unwrap_or(0.0);
        let z = self.altitude_m - descent * (t - cruise_s);
        let floor = self.home_m.z + LANDING_FLOOR_M;
        let velocity = if z > floor { -descent } else { 0.0 };
        still(Vector3::new(above_home.x, above_home.y, z.max(floor)), Vector3::z() * velocity)
    }
}

/// The controller's memory: integrators, and the last measurements for the D terms.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HoldState {
    /// The hold being flown (its `since_us`); `None` before the first.
    segment_us: Option<u64>,
    velocity_integral_mps2: Vector3<f64>,
    rate_integral_radps2: Vector3<f64>,
    previous_velocity_mps: Vector3<f64>,
    previous_rates_radps: Vector3<f64>,
}

impl HoldState {
    /// Starts over for a new hold: integrators at zero, no derivative on the first step.
    fn begin(&mut self, since_us: u64, body: &RigidBodyState) {
        if self.segment_us != Some(since_us) {
            *self = HoldState {
                segment_us: Some(since_us),
                previous_velocity_mps: body.velocity_mps,
                previous_rates_radps: body.angular_velocity_radps,
                ..HoldState::default()
            };
        }
    }

    /// The velocity integrator, m/s² (for tests and traces).
    pub fn velocity_integral_mps2(&self) -> Vector3<f64> {
        self.velocity_integral_mps2
    }
}

fn clamp3(v: Vector3<f64>, limit: &Vector3<f64>) -> Vector3<f64> {
    v.zip_map(limit, |x, l| x.clamp(-l, l))
}

/// Position and velocity loops: the ground-frame force, N.
fn force_n(
    gains: &HoldGains,
    mass_kg: f64,
    state: &mut HoldState,
    body: &RigidBodyState,
    reference: &ReferencePoint,
    dt_s: f64,
) -> Vector3<f64> {
    let velocity_setpoint =
        reference.velocity_mps + gains.position_p.component_mul(&(reference.position_m - body.position_m));
    let velocity_error = velocity_setpoint - body.velocity_mps;
    let acceleration = (body.velocity_mps - state.previous_velocity_mps) / dt_s;
    let limit = Vector3::repeat(gains.velocity_integral_limit_mps2);
    let integral =
        clamp3(state.velocity_integral_mps2 + gains.velocity_i.component_mul(&velocity_error) * dt_s, &limit);
    state.velocity_integral_mps2 = integral;
    state.previous_velocity_mps = body.velocity_mps;
    let command = reference.acceleration_mps2 + gains.velocity_p.component_mul(&velocity_error) + integral
        - gains.velocity_d.component_mul(&acceleration);
    (command + Vector3::new(0.0, 0.0, GRAVITY_MPS2)) * mass_kg
}

/// Attitude and rate loops: the body torque, N·m.
fn torque_nm(
    gains: &HoldGains,
    mass: &MassProperties,
    state: &mut HoldState,
    body: &RigidBodyState,
    target: &UnitQuaternion<f64>,
    dt_s: f64,
) -> Vector3<f64> {
    // Shortest path: the error quaternion with w ≥ 0, in body axes.
    let error = body.attitude.inverse() * target;
    let sign = if error.w < 0.0 { -1.0 } else { 1.0 };
    let attitude_error = error.imag() * (2.0 * sign);
    let rate_setpoint = clamp3(gains.attitude_p.component_mul(&attitude_error), &gains.rate_limit_radps);
    let omega = body.angular_velocity_radps;
    let rate_error = rate_setpoint - omega;
    let angular_acceleration = (omega - state.previous_rates_radps) / dt_s;
    let integral = clamp3(
        state.rate_integral_radps2 + gains.rate_i.component_mul(&rate_error) * dt_s,
        &gains.rate_integral_limit_radps2,
    );
    state.rate_integral_radps2 = integral;
    state.previous_rates_radps = omega;
    let alpha = gains.rate_p.component_mul(&rate_error) + integral - gains.rate_d.component_mul(&angular_acceleration);
    omega.cross(&(mass.inertia_kgm2 * omega)) + mass.inertia_kgm2 * alpha
}

/// One step of the hold controller at `now_us`: the control wrench (ground force, body
/// torque) that follows `reference`, held over the step of `dt_s`.
pub fn hold_wrench(
    gains: &HoldGains,
    mass: &MassProperties,
    state: &mut HoldState,
    body: &RigidBodyState,
    reference: &HoldReference,
    now_us: u64,
    dt_s: f64,
) -> Wrench {
    state.begin(reference.since_us, body);
    let point = reference.at(now_us);
    let target = quaternion_from_mrp(&reference.mrp);
    Wrench {
        force_n: force_n(gains, mass.mass_kg, state, body, &point, dt_s),
        torque_nm: torque_nm(gains, mass, state, body, &target, dt_s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moving(velocity: Vector3<f64>) -> RigidBodyState {
        RigidBodyState {
            velocity_mps: velocity,
            ..RigidBodyState::at_rest(Vector3::new(1.0, 2.0, 10.0), UnitQuaternion::identity())
        }
    }

    #[test]
    fn the_reference_brakes_to_the_stopping_point_and_stays() {
        let body = moving(Vector3::new(2.0, 0.0, 0.0));
        let reference = HoldReference::hold(1_000_000, &body, Vector3::zeros(), BRAKING_MPS2);
        let start = reference.at(1_000_000);
        assert_eq!((start.position_m, start.velocity_mps), (body.position_m, body.velocity_mps), "starts where it is");
        // 2 m/s at 3 m/s²: 2/3 s and 2²/(2·3) = 2/3 m.
        let stop = reference.at(1_000_000 + 666_667);
        assert!((stop.position_m.x - (1.0 + 2.0 / 3.0)).abs() < 1e-9 && stop.velocity_mps.norm() < 1e-9);
        assert_eq!(reference.at(9_000_000).position_m, reference.stop_position_m());
        let half = reference.at(1_333_333);
        assert!((half.velocity_mps.x - 1.0).abs() < 1e-5 && half.acceleration_mps2.x == -3.0);
        let still = HoldReference::hold(0, &moving(Vector3::zeros()), Vector3::zeros(), BRAKING_MPS2);
        assert_eq!(still.at(5_000_000).position_m, Vector3::new(1.0, 2.0, 10.0));
    }

    #[test]
    fn a_return_climbs_flies_home_and_descends() {
        // At 10 m, 30 m east of home at 0: braking from 3 m/s north takes 1 s, ends 1.5 m on.
        let body = RigidBodyState { velocity_mps: Vector3::new(0.0, 3.0, 0.0), ..moving(Vector3::zeros()) };
        let body = RigidBodyState { position_m: Vector3::new(30.0, 0.0, 10.0), ..body };
        let r = HoldReference::returning(0, &body, Vector3::zeros(), 3.0, 0.5, Vector3::zeros());
        assert_eq!(r.return_path.map(|p| p.altitude_m), Some(60.0));
        assert!((r.at(1_000_000).position_m - Vector3::new(30.0, 1.5, 10.0)).norm() < 1e-12);
        // 50 m of climb at 3 m/s: at 60 m after 1 + 16.67 s, then 30.04 m home at 5 m/s.
        let climbing = r.at(11_000_000);
        assert!((climbing.position_m - Vector3::new(30.0, 1.5, 40.0)).norm() < 1e-9);
        assert_eq!(climbing.velocity_mps, Vector3::new(0.0, 0.0, 3.0));
        let leg_s = 1.0 + 50.0 / 3.0;
        let cruising = r.at(((leg_s + 2.0) * 1e6) as u64);
        assert!((cruising.velocity_mps.norm() - 5.0).abs() < 1e-9 && cruising.position_m.z == 60.0);
        let home_s = leg_s + (30.0f64.powi(2) + 1.5f64.powi(2)).sqrt() / 5.0;
        let descending = r.at(((home_s + 10.0) * 1e6) as u64);
        assert!((descending.position_m - Vector3::new(0.0, 0.0, 55.0)).norm() < 1e-5);
        assert_eq!(descending.velocity_mps, Vector3::new(0.0, 0.0, -0.5));
        assert_eq!(r.at(((home_s + 200.0) * 1e6) as u64).position_m.z, LANDING_FLOOR_M);
        // Above the return altitude it stays at its height.
        let high = RigidBodyState { position_m: Vector3::new(0.0, 0.0, 80.0), ..moving(Vector3::zeros()) };
        let r = HoldReference::returning(0, &high, Vector3::zeros(), 3.0, 0.5, Vector3::zeros());
        assert_eq!(r.return_path.map(|p| p.altitude_m), Some(80.0));
    }

    #[test]
    fn a_landing_descends_at_its_speed_to_below_the_ground() {
        let body = moving(Vector3::new(0.0, 1.0, 0.5));
        let reference = HoldReference::landing(0, &body, Vector3::zeros(), BRAKING_MPS2, 0.5);
        assert_eq!(reference.start_velocity_mps, Vector3::new(0.0, 1.0, 0.0), "only the horizontal speed is braked");
        let later = reference.at(4_000_000);
        assert_eq!((later.position_m.z, later.velocity_mps.z), (8.0, -0.5));
        assert!((later.position_m.y - (2.0 + 1.0 / 6.0)).abs() < 1e-9);
        assert_eq!(reference.at(30_000_000).position_m.z, LANDING_FLOOR_M);
        assert_eq!(reference.at(30_000_000).velocity_mps.z, 0.0);
    }

    #[test]
    fn at_rest_on_target_it_asks_for_the_weight_and_no_torque_and_integrates_an_offset() {
        let mass = MassProperties::new(1.3, nalgebra::Matrix3::identity() * 0.02).unwrap();
        let gains = HoldGains::px4(&mass, &Vector3::repeat(2.0));
        let body = moving(Vector3::zeros());
        let reference = HoldReference::hold(0, &body, Vector3::zeros(), BRAKING_MPS2);
        let mut state = HoldState::default();
        let wrench = hold_wrench(&gains, &mass, &mut state, &body, &reference, 0, 0.001);
        assert!((wrench.force_n - Vector3::new(0.0, 0.0, 1.3 * GRAVITY_MPS2)).norm() < 1e-12);
        assert!(wrench.torque_nm.norm() < 1e-12);
        // 0.1 m below the target for 1 s: the integrator grows by I · P · 0.1 · 1 s.
        let low = RigidBodyState { position_m: body.position_m - Vector3::new(0.0, 0.0, 0.1), ..body };
        for k in 1..=1000 {
            hold_wrench(&gains, &mass, &mut state, &low, &reference, k * 1000, 0.001);
        }
        assert!((state.velocity_integral_mps2().z - 2.0 * 1.0 * 0.1).abs() < 1e-9);
        // A new hold starts the integrators over.
        let next = HoldReference { since_us: 2_000_000, ..reference };
        hold_wrench(&gains, &mass, &mut state, &low, &next, 2_000_000, 0.001);
        assert!(state.velocity_integral_mps2().z < 0.001);
    }

    #[test]
    fn rate_gains_are_px4s_scaled_by_authority_over_inertia() {
        let mass = MassProperties::new(1.0, nalgebra::Matrix3::identity() * 0.015).unwrap();
        let gains = HoldGains::px4(&mass, &Vector3::new(3.0, 3.0, 6.0));
        assert!((gains.rate_p - Vector3::new(0.15 * 200.0, 0.15 * 200.0, 0.2 * 400.0)).norm() < 1e-9);
        assert!((gains.rate_integral_limit_radps2.z - 0.3 * 400.0).abs() < 1e-9);
        assert_eq!((gains.position_p, gains.velocity_i), (Vector3::repeat(1.0), Vector3::repeat(2.0)));
    }
}
