//! The declared vehicle's closed loop advanced many physics steps at once: the form a
//! predictor steps (`discrete-gsmc` predicts every vehicle over each guidance period), where
//! [`VehicleModel::step`] costs one evaluation of the PD, the allocation, the rotors and the
//! rigid body per physics step.
//!
//! Each axis of the loop, stepped as [`VehicleModel::step`] steps it (explicit Euler, the PD
//! held over the step, the rotors' exact first-order lag), is linear in three states: position
//! (or the rotation angle since the segment's start), velocity (or body rate) and the delivered
//! force per unit mass (or the delivered torque through `J⁻¹`). Its `n`-step map `x ↦ Aⁿ x +
//! Σ Aⁱ B u` is tabulated once per gain pair, so a segment of `n` steps with a constant setpoint
//! costs one table look-up per axis. What couples the axes is slow next to a segment and held at
//! its start value over it (docs/MATH.md section 9.9): the attitude that turns the body-frame
//! rotor force into the ground frame (its first-order drift is an input), the MRP kinematics
//! `G(p) ≈ I/4` about the segment's start attitude, and the gyroscopic term. Segments are at
//! most [`MAX_CHUNK_STEPS`] long so the held quantities are re-evaluated often.
//!
//! The rotors' limits are not linear: a segment is advanced here only while every rotor's
//! command and thrust stay inside its limits with a margin, at both ends; otherwise
//! [`LinearLoop::advance`] refuses and the caller steps the model itself.

use std::sync::{Arc, Mutex, OnceLock};

use nalgebra::{Matrix3, Matrix3x4, Quaternion, UnitQuaternion, Vector3, Vector4, Vector6};

use crate::attitude::mrp_principal;
use crate::plant::{Integrator, RigidBodyState, Wrench, GRAVITY_MPS2};
use crate::vehicle::{ActuatorModel, VehicleModel, VehicleState};

/// Longest segment advanced in one piece, physics steps: the held attitude, MRP kinematics and
/// gyroscopic term are re-evaluated at least this often (32 ms at 1 kHz).
pub const MAX_CHUNK_STEPS: usize = 32;
/// Fraction of a rotor's thrust range kept clear of each limit for a segment to be advanced
/// here: the checks are at the segment's ends, the margin covers what happens between.
const LIMIT_MARGIN: f64 = 0.02;
/// Largest `|p|` of the start attitude: near the principal MRP's switching surface (`|p| = 1`,
/// a 180° rotation) `p ≈ p₀ + θ/4` does not hold.
const MRP_LIMIT: f64 = 0.9;

/// The `n`-step maps of one axis, `n = 0..=MAX_CHUNK_STEPS`: the state `(q, q̇, a)` after `n`
/// steps is `powers[n] · x₀ + inputs[n] · u`, `u = (s, h, d, c)` (see [`axis_step`]).
#[derive(Debug)]
struct AxisTable {
    powers: Vec<Matrix3<f64>>,
    inputs: Vec<Matrix3x4<f64>>,
}

/// One Euler step of an axis with gains `(k_a, k_b)` (position and velocity, or `K3/4` and
/// `K4`) and lag blend `β = 1 - e^{-dt/τ}`, as [`VehicleModel::step`] takes it:
/// `a⁺ = (1-β) a + β (s + h - k_a q - k_b q̇)` (the delivered acceleration after the rotor
/// step, `s = k_a × setpoint`, `h` the bias the PD compensates: gravity or the gyroscopic
/// term), `q⁺ = q + q̇ dt`, `q̇⁺ = q̇ + (a⁺ - h + d) dt` (`d` the disturbance), and the next
/// step's delivered acceleration `a⁺ + c dt` (`c`: the ground-frame drift of a body-frame
/// force as the body turns). Returns `(A, B)` with `x⁺ = A x + B u`, `x = (q, q̇, a)`.
fn axis_step(k_a: f64, k_b: f64, blend: f64, dt_s: f64) -> (Matrix3<f64>, Matrix3x4<f64>) {
    let b = blend;
    // The lagged acceleration a⁺ as a row over (q, q̇, a) and over (s, h, d, c).
    let lag_state = [-b * k_a, -b * k_b, 1.0 - b];
    let lag_input = [b, b, 0.0, 0.0];
    #[rustfmt::skip]
    let a = Matrix3::new(
        1.0, dt_s, 0.0,
        lag_state[0] * dt_s, 1.0 + lag_state[1] * dt_s, lag_state[2] * dt_s,
        lag_state[0], lag_state[1], lag_state[2],
    );
    #[rustfmt::skip]
    let input = Matrix3x4::new(
        0.0, 0.0, 0.0, 0.0,
        lag_input[0] * dt_s, (lag_input[1] - 1.0) * dt_s, dt_s, 0.0,
        lag_input[0], lag_input[1], 0.0, dt_s,
    );
    (a, input)
}

impl AxisTable {
    fn new(k_a: f64, k_b: f64, blend: f64, dt_s: f64) -> AxisTable {
        let (a, b) = axis_step(k_a, k_b, blend, dt_s);
        let mut powers = vec![Matrix3::identity()];
        let mut inputs = vec![Matrix3x4::zeros()];
        for n in 1..=MAX_CHUNK_STEPS {
            // x_n = A x_{n-1} + B u: A^n and A · Σ_{i<n-1} A^i B + B.
            powers.push(a * powers[n - 1]);
            inputs.push(a * inputs[n - 1] + b);
        }
        AxisTable { powers, inputs }
    }

    /// The axis state `x` after `n` steps with the inputs `u` held.
    fn advance(&self, n: usize, x: Vector3<f64>, u: Vector4<f64>) -> Vector3<f64> {
        self.powers[n] * x + self.inputs[n] * u
    }

    /// The second state (velocity or body rate) alone after `n` steps.
    fn rate_after(&self, n: usize, x: &Vector3<f64>, u: &Vector4<f64>) -> f64 {
        self.powers[n].row(1).transpose().dot(x) + self.inputs[n].row(1).transpose().dot(u)
    }
}

/// The tables of one `(k_a, k_b, β, dt)`, shared by every vehicle with the same gains: a
/// thousand vehicles of one mission read one table instead of a thousand copies.
fn shared_table(k_a: f64, k_b: f64, blend: f64, dt_s: f64) -> Arc<AxisTable> {
    type Cache = Mutex<Vec<([u64; 4], Arc<AxisTable>)>>;
    static CACHE: OnceLock<Cache> = OnceLock::new();
    let key = [k_a.to_bits(), k_b.to_bits(), blend.to_bits(), dt_s.to_bits()];
    let mut cache = CACHE.get_or_init(Cache::default).lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some((_, table)) = cache.iter().find(|(k, _)| *k == key) {
        return Arc::clone(table);
    }
    let table = Arc::new(AxisTable::new(k_a, k_b, blend, dt_s));
    cache.push((key, Arc::clone(&table)));
    table
}

/// The closed loop of one declared vehicle model at a physics step, advanced segment by
/// segment (see the module documentation).
#[derive(Debug, Clone)]
pub struct LinearLoop {
    dt_s: f64,
    /// Translational axes x, y, z (ground) then rotational axes x, y, z (body).
    axes: [Arc<AxisTable>; 6],
    /// Thrust limits each rotor's command and thrust must stay within for a segment, N
    /// (`None`: ideal actuators, no limits).
    limits_n: Option<(f64, f64)>,
}

/// Why a segment was not advanced here: the caller steps the model over it instead.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotLinear {
    /// A rotor's command or thrust is within the margin of a limit, or not finite.
    RotorLimit,
    /// The attitude is near the principal MRP's switching surface.
    Attitude,
    /// Longer than [`MAX_CHUNK_STEPS`].
    TooLong,
}

impl LinearLoop {
    /// The loop of `model` at physics step `dt_s`; `None` where the form does not apply: a
    /// model whose physics is not its declared airframe (a world's truth), or RK4.
    pub fn new(model: &VehicleModel, dt_s: f64) -> Option<LinearLoop> {
        if !model.is_exact() || model.integrator != Integrator::Euler || !(dt_s > 0.0 && dt_s.is_finite()) {
            return None;
        }
        let airframe = &model.airframe;
        let (blend, limits_n) = match model.actuators {
            ActuatorModel::Ideal => (1.0, None),
            ActuatorModel::Rotors => {
                let tau_s = airframe.rotor_time_constant_s;
                let blend = if tau_s > 0.0 { 1.0 - (-dt_s / tau_s).exp() } else { 1.0 };
                let (low, high) = (airframe.rotor_min_thrust_n, airframe.rotor_max_thrust_n);
                let margin = LIMIT_MARGIN * (high - low);
                (blend, Some((low + margin, high - margin)))
            }
        };
        let g = &model.gains;
        let axes = [0, 1, 2, 3, 4, 5].map(|j| match j {
            0..=2 => shared_table(g.k1[j], g.k2[j], blend, dt_s),
            _ => shared_table(g.k3[j - 3] / 4.0, g.k4[j - 3], blend, dt_s),
        });
        Some(LinearLoop { dt_s, axes, limits_n })
    }

    /// The physics step, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Advances `state` by `steps` physics steps of `model` (the one this loop was built
    /// for: it holds only its gains' tables and limits) towards the PD setpoint `(position_m,
    /// mrp)` with `disturbance` held, as that many [`VehicleModel::step`]s would to within
    /// the held quantities' drift (docs/MATH.md section 9.9); `state` is left as it was when
    /// the segment is refused.
    pub fn advance(
        &self,
        model: &VehicleModel,
        state: &mut VehicleState,
        position_m: &Vector3<f64>,
        mrp: &Vector3<f64>,
        disturbance: &Wrench,
        steps: usize,
    ) -> Result<(), NotLinear> {
        if steps > MAX_CHUNK_STEPS {
            return Err(NotLinear::TooLong);
        }
        if steps == 0 {
            return Ok(());
        }
        self.check_limits(&state.rotors.thrust_n)?;
        let mut start = Held::at(self, model, state, position_m, mrp, disturbance)?;
        self.check_limits(&start.commanded_thrusts_n)?;
        // The force's drift as the body turns, at the body rate of the segment's middle step
        // (the mean of the steps' rates to second order).
        let middle = (steps - 1) / 2;
        let rate = |j: usize| self.axes[3 + j].rate_after(middle, &start.axis_state[3 + j], &start.axis_input[3 + j]);
        let omega = Vector3::new(rate(0), rate(1), rate(2));
        let drift = state.body.attitude.transform_vector(&omega).cross(&start.delivered);
        for j in 0..3 {
            start.axis_input[j][3] = drift[j];
        }
        let mut axes = [Vector3::zeros(); 6];
        for (j, axis) in axes.iter_mut().enumerate() {
            *axis = self.axes[j].advance(steps, start.axis_state[j], start.axis_input[j]);
        }
        let (body, thrusts_n) = self.end_of(model, &state.body.attitude, &axes);
        self.check_limits(&thrusts_n)?;
        if self.limits_n.is_some() {
            let attitude_mrp = mrp_principal(&body.attitude);
            let gyroscopic = gyroscopic_torque(model, &body.angular_velocity_radps);
            let commanded = commanded_wrench(model, &body, &attitude_mrp, &gyroscopic, position_m, mrp);
            self.check_limits(&thrusts_of(model, &commanded, &body.attitude))?;
        }
        state.body = body;
        if self.limits_n.is_some() {
            state.rotors.thrust_n = thrusts_n;
        }
        Ok(())
    }

    /// The rigid body the advanced axes describe (position, velocity and body rate as they
    /// are, the start attitude turned by the axes' angles) and the rotors' thrusts of the
    /// delivered force (through the end attitude) and torque (unchanged for ideal actuators,
    /// which keep no rotor state).
    fn end_of(
        &self,
        model: &VehicleModel,
        attitude: &UnitQuaternion<f64>,
        axes: &[Vector3<f64>; 6],
    ) -> (RigidBodyState, Vector6<f64>) {
        let mass = &model.mass;
        let angle = Vector3::new(axes[3][0], axes[4][0], axes[5][0]);
        let turn = Quaternion::from_parts(1.0, angle * 0.5);
        let attitude = UnitQuaternion::new_normalize(attitude.quaternion() * turn);
        let body = RigidBodyState {
            position_m: Vector3::new(axes[0][0], axes[1][0], axes[2][0]),
            velocity_mps: Vector3::new(axes[0][1], axes[1][1], axes[2][1]),
            attitude,
            angular_velocity_radps: Vector3::new(axes[3][1], axes[4][1], axes[5][1]),
        };
        let wrench = Wrench {
            force_n: Vector3::new(axes[0][2], axes[1][2], axes[2][2]) * mass.mass_kg,
            torque_nm: mass.inertia_kgm2 * Vector3::new(axes[3][2], axes[4][2], axes[5][2]),
        };
        let thrusts_n = match self.limits_n {
            Some(_) => thrusts_of(model, &wrench, &attitude),
            None => Vector6::zeros(),
        };
        (body, thrusts_n)
    }

    /// Every thrust inside the limits less their margin (ideal actuators: always).
    fn check_limits(&self, thrusts_n: &Vector6<f64>) -> Result<(), NotLinear> {
        match self.limits_n {
            Some((low, high)) if !thrusts_n.iter().all(|t| (low..=high).contains(t)) => Err(NotLinear::RotorLimit),
            _ => Ok(()),
        }
    }
}

/// The rotor thrusts of a control wrench (ground force, body torque) at `attitude`, N.
fn thrusts_of(model: &VehicleModel, wrench: &Wrench, attitude: &UnitQuaternion<f64>) -> Vector6<f64> {
    let f = attitude.inverse_transform_vector(&wrench.force_n);
    let t = wrench.torque_nm;
    model.allocation_inverse() * Vector6::new(f.x, f.y, f.z, t.x, t.y, t.z)
}

/// `ω × Jω`, N·m: the torque the PD adds to cancel the body's gyroscopic term.
fn gyroscopic_torque(model: &VehicleModel, omega: &Vector3<f64>) -> Vector3<f64> {
    omega.cross(&(model.mass.inertia_kgm2 * omega))
}

/// The PD's wrench (eqs. 14–15: ground force, body torque) at `body`, whose principal MRP is
/// `attitude_mrp` and gyroscopic torque `gyroscopic`, for the setpoint `(position_m, mrp)`:
/// [`crate::flight_control::pd_wrench`] with those already at hand.
fn commanded_wrench(
    model: &VehicleModel,
    body: &RigidBodyState,
    attitude_mrp: &Vector3<f64>,
    gyroscopic: &Vector3<f64>,
    position_m: &Vector3<f64>,
    mrp: &Vector3<f64>,
) -> Wrench {
    let (mass, gains) = (&model.mass, &model.gains);
    let omega = body.angular_velocity_radps;
    let force_n = (Vector3::new(0.0, 0.0, GRAVITY_MPS2) + gains.k1.component_mul(&(position_m - body.position_m))
        - gains.k2.component_mul(&body.velocity_mps))
        * mass.mass_kg;
    let angular = gains.k3.component_mul(&(mrp - attitude_mrp)) - gains.k4.component_mul(&omega);
    Wrench { force_n, torque_nm: gyroscopic + mass.inertia_kgm2 * angular }
}

/// What a segment holds from its start: each axis's state and inputs, and the rotors'
/// commands there (to check the limits).
struct Held {
    /// The delivered force per unit mass, ground frame, m/s².
    delivered: Vector3<f64>,
    axis_state: [Vector3<f64>; 6],
    axis_input: [Vector4<f64>; 6],
    commanded_thrusts_n: Vector6<f64>,
}

impl Held {
    fn at(
        closed: &LinearLoop,
        model: &VehicleModel,
        state: &VehicleState,
        position_m: &Vector3<f64>,
        mrp: &Vector3<f64>,
        disturbance: &Wrench,
    ) -> Result<Held, NotLinear> {
        let (mass, gains, body) = (&model.mass, &model.gains, &state.body);
        let attitude_mrp = mrp_principal(&body.attitude);
        if attitude_mrp.norm_squared() > MRP_LIMIT * MRP_LIMIT {
            return Err(NotLinear::Attitude);
        }
        let omega = body.angular_velocity_radps;
        let lagged = closed.limits_n.is_some();
        // Delivered force per unit mass (ground) and torque through J⁻¹ (body), now; ideal
        // actuators deliver each step's command and carry none.
        let (delivered, torque_rate) = if lagged {
            let wrench = model.allocation() * state.rotors.thrust_n;
            let force_body = Vector3::new(wrench[0], wrench[1], wrench[2]);
            let torque = Vector3::new(wrench[3], wrench[4], wrench[5]);
            (body.attitude.transform_vector(&force_body) / mass.mass_kg, mass.inertia_inverse * torque)
        } else {
            (Vector3::zeros(), Vector3::zeros())
        };
        let gyroscopic_nm = gyroscopic_torque(model, &omega);
        let gyroscopic = mass.inertia_inverse * gyroscopic_nm;
        let force_disturbance = disturbance.force_n / mass.mass_kg;
        let torque_disturbance = mass.inertia_inverse * disturbance.torque_nm;
        let gravity = Vector3::new(0.0, 0.0, GRAVITY_MPS2);
        let mut axis_state = [Vector3::zeros(); 6];
        let mut axis_input = [Vector4::zeros(); 6];
        for j in 0..3 {
            axis_state[j] = Vector3::new(body.position_m[j], body.velocity_mps[j], delivered[j]);
            // The fourth input, the force's drift as the body turns, is the caller's.
            axis_input[j] = Vector4::new(gains.k1[j] * position_m[j], gravity[j], force_disturbance[j], 0.0);
            axis_state[3 + j] = Vector3::new(0.0, omega[j], torque_rate[j]);
            let s = gains.k3[j] * (mrp[j] - attitude_mrp[j]);
            axis_input[3 + j] = Vector4::new(s, gyroscopic[j], torque_disturbance[j], 0.0);
        }
        let commanded_thrusts_n = if lagged {
            let commanded = commanded_wrench(model, body, &attitude_mrp, &gyroscopic_nm, position_m, mrp);
            thrusts_of(model, &commanded, &body.attitude)
        } else {
            Vector6::zeros()
        };
        Ok(Held { delivered, axis_state, axis_input, commanded_thrusts_n })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::attitude::quaternion_from_euler123;

    const DT_S: f64 = 1e-3;

    /// A vehicle flying: moving, turning, its rotors a few steps into a new command.
    fn flying(model: &VehicleModel) -> VehicleState {
        let attitude = quaternion_from_euler123(8f64.to_radians(), 3f64.to_radians(), 10f64.to_radians());
        let mut state = model.initial_state(Vector3::new(1.0, 2.0, 5.0), attitude);
        state.body.velocity_mps = Vector3::new(0.3, -0.2, 0.1);
        state.body.angular_velocity_radps = Vector3::new(0.2, -0.1, 0.3);
        let mrp = mrp_principal(&attitude) + Vector3::new(0.02, 0.03, -0.02);
        let position = Vector3::new(1.2, 1.9, 5.1);
        for _ in 0..7 {
            model.step(&mut state, &position, &mrp, &Wrench::default(), DT_S);
        }
        state
    }

    /// The largest difference of position (m), velocity (m/s), attitude (rad), body rate
    /// (rad/s) and thrust (N) between two states.
    fn difference(a: &VehicleState, b: &VehicleState) -> [f64; 5] {
        [
            (a.body.position_m - b.body.position_m).amax(),
            (a.body.velocity_mps - b.body.velocity_mps).amax(),
            a.body.attitude.angle_to(&b.body.attitude),
            (a.body.angular_velocity_radps - b.body.angular_velocity_radps).amax(),
            (a.rotors.thrust_n - b.rotors.thrust_n).amax(),
        ]
    }

    fn against_steps(actuators: ActuatorModel, steps: usize) -> [f64; 5] {
        let model = VehicleModel::reference(actuators);
        let closed = LinearLoop::new(&model, DT_S).unwrap();
        let start = flying(&model);
        let mrp = mrp_principal(&start.body.attitude) + Vector3::new(-0.01, 0.02, 0.01);
        let position = Vector3::new(1.1, 2.1, 5.05);
        let disturbance = Wrench { force_n: Vector3::new(0.3, -0.2, 0.1), torque_nm: Vector3::new(0.02, 0.01, -0.03) };
        let mut stepped = start.clone();
        for _ in 0..steps {
            model.step(&mut stepped, &position, &mrp, &disturbance, DT_S);
        }
        let mut advanced = start;
        closed.advance(&model, &mut advanced, &position, &mrp, &disturbance, steps).unwrap();
        difference(&stepped, &advanced)
    }

    /// Measured: after 10 steps (a 100 Hz period at 1 kHz physics) 4e-9 m, 2.1e-6 m/s, 7e-8
    /// rad, 1.1e-7 rad/s (ideal actuators 5e-7) and 3.9e-4 N from the stepped model; without the held force's drift
    /// as the body turns the velocity would be 7.9e-5 m/s off, so the bounds catch its loss.
    #[test]
    fn a_segment_is_the_stepped_models_to_within_the_held_quantities_drift() {
        let bounds = |steps: usize| {
            let scale = (steps as f64 / 10.0).powi(3).max(0.2);
            [2e-8, 5e-6, 2e-7, 1e-6, 1e-3].map(|b| b * scale)
        };
        for steps in [1, 5, 10, 20, 32] {
            for actuators in [ActuatorModel::Rotors, ActuatorModel::Ideal] {
                let error = against_steps(actuators, steps);
                let bound = bounds(steps);
                for (k, name) in
                    ["position m", "velocity m/s", "attitude rad", "rate rad/s", "thrust N"].iter().enumerate()
                {
                    assert!(
                        error[k] <= bound[k],
                        "{actuators} {steps} steps: {name} off by {:e} > {:e}",
                        error[k],
                        bound[k]
                    );
                }
            }
        }
    }

    #[test]
    fn a_vehicle_at_rest_at_its_setpoint_stays_there() {
        let model = VehicleModel::reference(ActuatorModel::Rotors);
        let closed = LinearLoop::new(&model, DT_S).unwrap();
        let mut state = model.initial_state(Vector3::new(3.0, -2.0, 10.0), UnitQuaternion::identity());
        let start = state.clone();
        closed.advance(&model, &mut state, &start.body.position_m, &Vector3::zeros(), &Wrench::default(), 32).unwrap();
        let error = difference(&state, &start);
        assert!(error.iter().all(|e| *e < 1e-12), "{error:?}");
    }

    #[test]
    fn a_segment_that_reaches_a_rotor_limit_is_refused_and_the_state_left_alone() {
        let model = VehicleModel::reference(ActuatorModel::Rotors);
        let closed = LinearLoop::new(&model, DT_S).unwrap();
        let state = flying(&model);
        // 2 m below the setpoint: the PD asks 2 g more lift than the rotors have.
        let mut advanced = state.clone();
        let setpoint = state.body.position_m + Vector3::new(0.0, 0.0, 20.0);
        let mrp = mrp_principal(&state.body.attitude);
        assert_eq!(
            closed.advance(&model, &mut advanced, &setpoint, &mrp, &Wrench::default(), 10),
            Err(NotLinear::RotorLimit)
        );
        assert_eq!(advanced, state);
        assert_eq!(
            closed.advance(&model, &mut advanced, &setpoint, &mrp, &Wrench::default(), 33),
            Err(NotLinear::TooLong)
        );
    }

    #[test]
    fn a_world_truth_or_rk4_has_no_linear_loop() {
        let model = VehicleModel::reference(ActuatorModel::Rotors);
        let heavier = model.with_truth(&crate::world::VehicleTruth { mass_factor: 1.2, ..Default::default() }).unwrap();
        assert!(LinearLoop::new(&heavier, DT_S).is_none());
        let mut rk4 = model;
        rk4.integrator = Integrator::Rk4;
        assert!(LinearLoop::new(&rk4, DT_S).is_none());
    }
}
