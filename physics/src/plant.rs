//! The 6-DoF rigid body of MATH.md section 2 (eqs. 2, 4, 8) as pure functions: the state
//! derivative for a given wrench, and one integration step (explicit Euler, the paper's, or
//! classic RK4). Time is passed in; nothing here reads a clock.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Standard gravity used throughout (the paper does not give `g`).
pub const GRAVITY_MPS2: f64 = 9.81;

/// Kinematic state of one rigid body: ground frame ENU (z up), body frame RFU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBodyState {
    /// Position of the centre of mass in the ground frame.
    pub position_m: Vector3<f64>,
    /// Velocity in the ground frame.
    pub velocity_mps: Vector3<f64>,
    /// Attitude, rotating body vectors into the ground frame.
    pub attitude: UnitQuaternion<f64>,
    /// Angular velocity in body axes.
    pub angular_velocity_radps: Vector3<f64>,
}

impl RigidBodyState {
    /// At rest at `position_m` with attitude `attitude`.
    pub fn at_rest(position_m: Vector3<f64>, attitude: UnitQuaternion<f64>) -> Self {
        Self { position_m, velocity_mps: Vector3::zeros(), attitude, angular_velocity_radps: Vector3::zeros() }
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.position_m.iter().all(|x| x.is_finite())
            && self.velocity_mps.iter().all(|x| x.is_finite())
            && self.attitude.coords.iter().all(|x| x.is_finite())
            && self.angular_velocity_radps.iter().all(|x| x.is_finite())
    }
}

/// A force in the ground frame and a torque in body axes, the form the paper's laws use
/// for both the control and the disturbance wrench.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    /// Force in the ground frame.
    pub force_n: Vector3<f64>,
    /// Torque in body axes.
    pub torque_nm: Vector3<f64>,
}

impl std::ops::Add for Wrench {
    type Output = Wrench;
    fn add(self, other: Wrench) -> Wrench {
        Wrench { force_n: self.force_n + other.force_n, torque_nm: self.torque_nm + other.torque_nm }
    }
}

/// Mass properties the dynamics need.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassProperties {
    /// Mass.
    pub mass_kg: f64,
    /// Inertia in body axes.
    pub inertia_kgm2: Matrix3<f64>,
    /// Inverse of the inertia, computed once.
    pub inertia_inverse: Matrix3<f64>,
}

impl MassProperties {
    /// `None` when the inertia is singular or the mass not positive.
    pub fn new(mass_kg: f64, inertia_kgm2: Matrix3<f64>) -> Option<Self> {
        if mass_kg.is_nan() || mass_kg <= 0.0 {
            return None;
        }
        let inertia_inverse = inertia_kgm2.try_inverse()?;
        Some(Self { mass_kg, inertia_kgm2, inertia_inverse })
    }
}

/// Time derivative of a [`RigidBodyState`]; the quaternion part is `q̇` as a raw quaternion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateDerivative {
    /// `ṙ`.
    pub velocity_mps: Vector3<f64>,
    /// `r̈`.
    pub acceleration_mps2: Vector3<f64>,
    /// `q̇ = ½ q ⊗ (0, ω)`.
    pub attitude_rate: Quaternion<f64>,
    /// `ω̇`.
    pub angular_acceleration_radps2: Vector3<f64>,
}

/// Eqs. (2), (4), (8): `r̈ = -g e3 + f/m`, `q̇ = ½ q ⊗ (0, ω)`, `ω̇ = J⁻¹(-ω × Jω + τ)`,
/// for the total wrench (control plus disturbance) `wrench`.
pub fn derivative(state: &RigidBodyState, wrench: &Wrench, mass: &MassProperties) -> StateDerivative {
    let omega = state.angular_velocity_radps;
    let momentum = mass.inertia_kgm2 * omega;
    StateDerivative {
        velocity_mps: state.velocity_mps,
        acceleration_mps2: wrench.force_n / mass.mass_kg - Vector3::new(0.0, 0.0, GRAVITY_MPS2),
        attitude_rate: state.attitude.quaternion() * Quaternion::from_imag(omega) * 0.5,
        angular_acceleration_radps2: mass.inertia_inverse * (wrench.torque_nm - omega.cross(&momentum)),
    }
}

/// Integration method of the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Integrator {
    /// Explicit Euler, as the paper's MATLAB simulation.
    #[default]
    Euler,
    /// Classic fourth-order Runge-Kutta.
    Rk4,
}
crate::named_enum!(Integrator { Euler => "euler", Rk4 => "rk4" });

fn advance(state: &RigidBodyState, rate: &StateDerivative, dt_s: f64) -> RigidBodyState {
    RigidBodyState {
        position_m: state.position_m + rate.velocity_mps * dt_s,
        velocity_mps: state.velocity_mps + rate.acceleration_mps2 * dt_s,
        // Renormalise: both methods drift off the unit sphere by O(dt²) a step otherwise.
        attitude: UnitQuaternion::new_normalize(state.attitude.quaternion() + rate.attitude_rate * dt_s),
        angular_velocity_radps: state.angular_velocity_radps + rate.angular_acceleration_radps2 * dt_s,
    }
}

/// One step of `dt_s` of the ODE `ẋ = rate(x)`; `rate` may close a loop around the plant
/// (e.g. the PD controller re-evaluated at every RK4 stage).
pub fn integrate(
    state: &RigidBodyState,
    dt_s: f64,
    method: Integrator,
    rate: impl Fn(&RigidBodyState) -> StateDerivative,
) -> RigidBodyState {
    match method {
        Integrator::Euler => advance(state, &rate(state), dt_s),
        Integrator::Rk4 => {
            let k1 = rate(state);
            let k2 = rate(&advance_raw(state, &k1, dt_s * 0.5));
            let k3 = rate(&advance_raw(state, &k2, dt_s * 0.5));
            let k4 = rate(&advance_raw(state, &k3, dt_s));
            let sixth = dt_s / 6.0;
            let q = state.attitude.quaternion()
                + (k1.attitude_rate + k2.attitude_rate * 2.0 + k3.attitude_rate * 2.0 + k4.attitude_rate) * sixth;
            RigidBodyState {
                position_m: state.position_m
                    + (k1.velocity_mps + k2.velocity_mps * 2.0 + k3.velocity_mps * 2.0 + k4.velocity_mps) * sixth,
                velocity_mps: state.velocity_mps
                    + (k1.acceleration_mps2
                        + k2.acceleration_mps2 * 2.0
                        + k3.acceleration_mps2 * 2.0
                        + k4.acceleration_mps2)
                        * sixth,
                attitude: UnitQuaternion::new_normalize(q),
                angular_velocity_radps: state.angular_velocity_radps
                    + (k1.angular_acceleration_radps2
                        + k2.angular_acceleration_radps2 * 2.0
                        + k3.angular_acceleration_radps2 * 2.0
                        + k4.angular_acceleration_radps2)
                        * sixth,
            }
        }
    }
}

/// An RK4 stage point: like [`advance`] but without renormalising the quaternion, so the
/// stages see the exact linear combination the method prescribes (the final state is
/// renormalised once).
fn advance_raw(state: &RigidBodyState, rate: &StateDerivative, dt_s: f64) -> RigidBodyState {
    RigidBodyState {
        position_m: state.position_m + rate.velocity_mps * dt_s,
        velocity_mps: state.velocity_mps + rate.acceleration_mps2 * dt_s,
        attitude: UnitQuaternion::new_unchecked(state.attitude.quaternion() + rate.attitude_rate * dt_s),
        angular_velocity_radps: state.angular_velocity_radps + rate.angular_acceleration_radps2 * dt_s,
    }
}

/// Ground contact at `z = 0`: a vehicle cannot sink below the ground; on touching it, the
/// downward velocity is removed, and a vehicle resting on it (no net lift) is held still,
/// level in roll and pitch, keeping its yaw. Returns true while in contact.
pub fn apply_ground_contact(state: &mut RigidBodyState, net_upward_force_n: f64) -> bool {
    if state.position_m.z > 0.0 {
        return false;
    }
    state.position_m.z = 0.0;
    if state.velocity_mps.z < 0.0 {
        state.velocity_mps.z = 0.0;
    }
    if net_upward_force_n <= 0.0 {
        // Resting: friction holds it; the legs level it.
        state.velocity_mps = Vector3::zeros();
        state.angular_velocity_radps = Vector3::zeros();
        let yaw = yaw_of(&state.attitude);
        state.attitude = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
    }
    true
}

/// Heading of an attitude: the rotation about ground z that takes ground y (north) onto the
/// horizontal projection of body y (forward); 0 for the identity, counter-clockwise positive.
pub fn yaw_of(attitude: &UnitQuaternion<f64>) -> f64 {
    let forward = attitude * Vector3::y();
    (-forward.x).atan2(forward.y)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mass() -> MassProperties {
        MassProperties::new(1.3, Matrix3::from_diagonal(&Vector3::new(0.015, 0.02, 0.03))).unwrap()
    }

    #[test]
    fn torque_free_rotation_conserves_energy_and_momentum() {
        let mass = mass();
        let mut state = RigidBodyState::at_rest(Vector3::zeros(), UnitQuaternion::identity());
        state.angular_velocity_radps = Vector3::new(1.0, 0.2, -0.5);
        let momentum_ground = |s: &RigidBodyState| s.attitude * (mass.inertia_kgm2 * s.angular_velocity_radps);
        let energy =
            |s: &RigidBodyState| 0.5 * s.angular_velocity_radps.dot(&(mass.inertia_kgm2 * s.angular_velocity_radps));
        let h0 = momentum_ground(&state);
        let e0 = energy(&state);
        let gravity_compensation =
            Wrench { force_n: Vector3::new(0.0, 0.0, mass.mass_kg * GRAVITY_MPS2), torque_nm: Vector3::zeros() };
        for _ in 0..10_000 {
            state = integrate(&state, 1e-3, Integrator::Rk4, |s| derivative(s, &gravity_compensation, &mass));
        }
        assert!((momentum_ground(&state) - h0).norm() < 1e-9 * h0.norm().max(1.0));
        assert!((energy(&state) - e0).abs() < 1e-9);
    }

    #[test]
    fn yaw_of_rotation_about_z() {
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7);
        assert!((yaw_of(&q) - 0.7).abs() < 1e-12);
    }
}
