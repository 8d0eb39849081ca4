//! One simulated vehicle as a step function: PD flight controller → actuators (ideal wrench,
//! or allocation + rotor dynamics + limits) → rigid body, for a given command and
//! disturbance. This is the whole vehicle side of the paper's closed loop; the SITL endpoint
//! and the offline `simulate` both call it, so they cannot disagree about the physics.
//!
//! A model has two sides: what the vehicle's own controller believes (the PD's mass and
//! inertia, the allocation inverse, the hold gains: the declared airframe) and the physics
//! (rotor lag and limits, the wrench the rotors deliver, the rigid body's mass properties).
//! They are the same unless a world file's [`VehicleTruth`] makes the vehicle differ from its
//! model ([`VehicleModel::with_truth`]).

use nalgebra::{Cholesky, Matrix3, Matrix6, UnitQuaternion, Vector3, Vector6};

use crate::airframe::{Airframe, ROTOR_COUNT};
use crate::flight_control::{pd_wrench, PdGains};
use crate::hold::{HoldGains, HoldState};
use crate::plant::{derivative, integrate, Integrator, MassProperties, RigidBodyState, Wrench};
use crate::rotor::{Rotors, Saturation};
use crate::world::VehicleTruth;

/// How the commanded wrench becomes the applied one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ActuatorModel {
    /// The commanded wrench is applied exactly: no lag, no limits. For checking the
    /// mathematics against a pure model.
    Ideal,
    /// Allocation to six tilted rotors, first-order rotor lag, thrust limits.
    #[default]
    Rotors,
}
crate::named_enum!(ActuatorModel { Ideal => "ideal", Rotors => "rotors" });

/// Everything fixed about one vehicle's simulation.
#[derive(Debug, Clone)]
pub struct VehicleModel {
    /// Geometry, mass, rotors, as declared (what the vehicle's parameters report).
    pub airframe: Airframe,
    /// Mass properties derived from `airframe`: what the PD and the hold controller use. The
    /// rigid body uses [`VehicleModel::true_mass`].
    pub mass: MassProperties,
    /// The PD gains of the inner loop.
    pub gains: PdGains,
    /// The onboard hold controller's gains (PX4's, scaled to this airframe).
    pub hold_gains: HoldGains,
    /// Ideal or rotor actuators.
    pub actuators: ActuatorModel,
    /// Plant integrator.
    pub integrator: Integrator,
    allocation: Matrix6<f64>,
    allocation_inverse: Matrix6<f64>,
    /// The physics where it is not the declared model; `None` runs the model's own numbers.
    truth: Option<Box<TruePlant>>,
}

/// The physics of a vehicle that is not its model (see [`VehicleModel::with_truth`]).
#[derive(Debug, Clone)]
struct TruePlant {
    /// The declared airframe with the true mass, inertia (about the true centre of mass),
    /// rotor time constant and largest thrust: what [`Rotors::step`] limits and lags by.
    airframe: Airframe,
    /// Mass properties of the rigid body.
    mass: MassProperties,
    /// Body wrench about the true centre of mass `c` = this · the motors' thrusts: column `k`
    /// is `η_k (u_k, (r_k - c) × u_k - spin_k c_τ u_k)`.
    allocation: Matrix6<f64>,
}

/// Why a [`VehicleModel`] cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// Mass not positive or inertia singular.
    #[error("mass {mass_kg} kg / inertia not invertible: mass must be > 0 and the inertia positive definite")]
    MassProperties {
        /// The mass given.
        mass_kg: f64,
    },
    /// The allocation matrix is singular (e.g. tilt 0).
    #[error(
        "allocation matrix is singular for tilt {tilt_deg}°: the rotors must be tilted (tilt ≠ 0) to be fully actuated"
    )]
    SingularAllocation {
        /// The tilt given.
        tilt_deg: f64,
    },
    /// A true mass factor that is not a positive finite number.
    #[error("true mass factor {factor}: must be finite and > 0")]
    MassFactor {
        /// The factor given.
        factor: f64,
    },
    /// A true inertia factor that is not positive finite, or a scaled inertia that is not
    /// positive definite.
    #[error("true inertia factor {factor:?}: each must be finite and > 0 (the scaled inertia positive definite)")]
    InertiaFactor {
        /// The factors given, body x, y, z.
        factor: [f64; 3],
    },
    /// A centre of mass offset that is not finite.
    #[error("centre of mass offset {offset_m:?} m: each component must be finite")]
    CenterOfMassOffset {
        /// The offset given, body RFU, m.
        offset_m: [f64; 3],
    },
    /// A rotor efficiency outside (0, 1.5].
    #[error("rotor {rotor} efficiency {efficiency}: must be in (0, 1.5]")]
    RotorEfficiency {
        /// The rotor, 0-based.
        rotor: usize,
        /// The efficiency given.
        efficiency: f64,
    },
    /// A true rotor time constant that is negative or not finite.
    #[error("true rotor time constant {time_constant_s} s: must be finite and ≥ 0")]
    RotorTimeConstant {
        /// The time constant given, s.
        time_constant_s: f64,
    },
    /// A true largest rotor thrust not above the smallest.
    #[error("true rotor max thrust {max_thrust_n} N: must be finite and > the min thrust {min_thrust_n} N")]
    RotorMaxThrust {
        /// The largest thrust given, N.
        max_thrust_n: f64,
        /// The airframe's smallest thrust, N.
        min_thrust_n: f64,
    },
}

/// The state of one vehicle that changes over time.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleState {
    /// Rigid-body state.
    pub body: RigidBodyState,
    /// Rotor thrusts (also kept with ideal actuators, where they are unused).
    pub rotors: Rotors,
    /// The hold controller's integrators.
    pub hold: HoldState,
}

/// The torque the rotors add about each body axis alone, starting from hover, before one of
/// them reaches a thrust limit, N·m. With no margin at hover (a rotor limit at the hover
/// thrust) a tenth of the hover thrust is taken, so the hold controller keeps some gain.
pub fn torque_authority_nm(airframe: &Airframe, allocation_inverse: &Matrix6<f64>) -> Vector3<f64> {
    let hover = airframe.hover_thrusts_n(crate::plant::GRAVITY_MPS2)[0];
    let margin = (airframe.rotor_max_thrust_n - hover).min(hover - airframe.rotor_min_thrust_n).max(0.1 * hover);
    Vector3::from_fn(|axis, _| {
        let largest =
            (0..crate::airframe::ROTOR_COUNT).map(|k| allocation_inverse[(k, 3 + axis)].abs()).fold(0.0, f64::max);
        margin / largest
    })
}

/// What a step applied, for traces and metrics.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    /// Control wrench the PD asked for (ground-frame force, body torque).
    pub commanded: Wrench,
    /// Control wrench the actuators delivered over the step (the torque about the true centre
    /// of mass).
    pub applied: Wrench,
    /// Rotor limits hit this step.
    pub saturation: Saturation,
}

impl VehicleModel {
    /// Builds the model, computing the mass properties and the allocation once.
    pub fn new(
        airframe: Airframe,
        gains: PdGains,
        actuators: ActuatorModel,
        integrator: Integrator,
    ) -> Result<Self, ModelError> {
        let mass = MassProperties::new(airframe.mass_kg, airframe.inertia_kgm2)
            .ok_or(ModelError::MassProperties { mass_kg: airframe.mass_kg })?;
        let allocation = airframe.allocation();
        let allocation_inverse = airframe
            .allocation_inverse()
            .ok_or(ModelError::SingularAllocation { tilt_deg: airframe.tilt_rad.to_degrees() })?;
        let hold_gains = HoldGains::px4(&mass, &torque_authority_nm(&airframe, &allocation_inverse));
        Ok(Self {
            airframe,
            mass,
            gains,
            hold_gains,
            actuators,
            integrator,
            allocation,
            allocation_inverse,
            truth: None,
        })
    }

    /// This model's vehicle as it really is: the controller side (gains, `mass`, the
    /// allocation inverse, `airframe` as declared) unchanged, the physics `truth`'s. A truth
    /// is always taken against the declared model (it replaces any earlier one); an exact
    /// truth gives the model itself, running its own numbers.
    pub fn with_truth(&self, truth: &VehicleTruth) -> Result<VehicleModel, ModelError> {
        let truth = if truth.is_exact() { None } else { Some(Box::new(TruePlant::new(&self.airframe, truth)?)) };
        Ok(VehicleModel { truth, ..self.clone() })
    }

    /// Whether the physics is the declared model's.
    pub fn is_exact(&self) -> bool {
        self.truth.is_none()
    }

    /// Mass properties of the rigid body (ground contact weighs the vehicle with these).
    pub fn true_mass(&self) -> &MassProperties {
        self.truth.as_ref().map_or(&self.mass, |plant| &plant.mass)
    }

    /// The airframe as it really is: the true mass, inertia, rotor time constant and largest
    /// thrust (geometry, drag torque and smallest thrust as declared; the centre of mass
    /// offset and rotor efficiencies are not airframe fields).
    pub fn true_airframe(&self) -> &Airframe {
        self.truth.as_ref().map_or(&self.airframe, |plant| &plant.airframe)
    }

    /// [`Airframe::reference`] with the paper's PD gains and explicit Euler: the vehicle of
    /// `config/paper.toml`, for tests, benches and examples.
    pub fn reference(actuators: ActuatorModel) -> VehicleModel {
        match VehicleModel::new(Airframe::reference(), PdGains::paper(), actuators, Integrator::Euler) {
            Ok(model) => model,
            Err(error) => unreachable!("the reference airframe is valid: {error}"),
        }
    }

    /// A vehicle at rest at `position_m`, rotors already at hover thrust (the paper starts its
    /// simulation in hover equilibrium: `f_c = m g e3` at `t = 0`).
    pub fn initial_state(&self, position_m: Vector3<f64>, attitude: UnitQuaternion<f64>) -> VehicleState {
        let mut hover_n = self.airframe.hover_thrusts_n(crate::plant::GRAVITY_MPS2);
        if let Some(plant) = &self.truth {
            // The controller's hover, as far as the true rotors reach it.
            hover_n = hover_n.map(|f| f.min(plant.airframe.rotor_max_thrust_n));
        }
        VehicleState {
            body: RigidBodyState::at_rest(position_m, attitude),
            rotors: Rotors::new(hover_n),
            hold: HoldState::default(),
        }
    }

    /// The allocation matrix body wrench = A · thrusts.
    pub fn allocation(&self) -> &Matrix6<f64> {
        &self.allocation
    }

    /// The allocation's inverse, thrusts = A⁻¹ · body wrench.
    pub fn allocation_inverse(&self) -> &Matrix6<f64> {
        &self.allocation_inverse
    }

    /// Rotor thrust commands for a control wrench at the given attitude.
    pub fn rotor_commands_n(&self, wrench: &Wrench, attitude: &UnitQuaternion<f64>) -> Vector6<f64> {
        let force_body = attitude.inverse_transform_vector(&wrench.force_n);
        let body_wrench = Vector6::new(
            force_body.x,
            force_body.y,
            force_body.z,
            wrench.torque_nm.x,
            wrench.torque_nm.y,
            wrench.torque_nm.z,
        );
        self.allocation_inverse * body_wrench
    }

    /// The control wrench (ground force, body torque) rotor thrusts deliver at an attitude,
    /// as the model declares it.
    pub fn wrench_of_thrusts(&self, thrust_n: &Vector6<f64>, attitude: &UnitQuaternion<f64>) -> Wrench {
        wrench_at(&(self.allocation * thrust_n), attitude)
    }

    /// The control wrench the motors' thrusts really deliver: the true allocation's, or the
    /// declared one for an exact vehicle.
    fn delivered_wrench(&self, thrust_n: &Vector6<f64>, attitude: &UnitQuaternion<f64>) -> Wrench {
        match &self.truth {
            None => self.wrench_of_thrusts(thrust_n, attitude),
            Some(plant) => wrench_at(&(plant.allocation * thrust_n), attitude),
        }
    }

    /// One step of `dt_s`: the PD is evaluated once at the start (a digital controller holds
    /// its output over the step), the actuators respond, and the body is integrated with the
    /// applied wrench plus `disturbance` held over the step.
    pub fn step(
        &self,
        state: &mut VehicleState,
        commanded_position_m: &Vector3<f64>,
        commanded_mrp: &Vector3<f64>,
        disturbance: &Wrench,
        dt_s: f64,
    ) -> StepReport {
        self.step_with_gains(state, &self.gains, commanded_position_m, commanded_mrp, disturbance, dt_s)
    }

    /// [`VehicleModel::step`] with other PD gains than the model's (a vehicle whose gains
    /// were set as parameters).
    pub fn step_with_gains(
        &self,
        state: &mut VehicleState,
        gains: &PdGains,
        commanded_position_m: &Vector3<f64>,
        commanded_mrp: &Vector3<f64>,
        disturbance: &Wrench,
        dt_s: f64,
    ) -> StepReport {
        let commanded = pd_wrench(
            &state.body,
            commanded_position_m,
            commanded_mrp,
            gains,
            self.mass.mass_kg,
            &self.mass.inertia_kgm2,
        );
        self.apply_wrench(state, commanded, disturbance, dt_s)
    }

    /// Like [`VehicleModel::step`] for a control wrench computed elsewhere (e.g. a hold or
    /// a landing controller).
    pub fn apply_wrench(
        &self,
        state: &mut VehicleState,
        commanded: Wrench,
        disturbance: &Wrench,
        dt_s: f64,
    ) -> StepReport {
        let (applied, saturation) = match (self.actuators, &self.truth) {
            (ActuatorModel::Ideal, None) => (commanded, Saturation::default()),
            (ActuatorModel::Ideal, Some(_)) => {
                // Ideal rotors (no lag, no limits) on the true vehicle.
                let command_n = self.rotor_commands_n(&commanded, &state.body.attitude);
                (self.delivered_wrench(&command_n, &state.body.attitude), Saturation::default())
            }
            (ActuatorModel::Rotors, _) => {
                let command_n = self.rotor_commands_n(&commanded, &state.body.attitude);
                self.rotors_step(state, &command_n, dt_s)
            }
        };
        self.integrate_body(state, commanded, applied, saturation, disturbance, dt_s)
    }

    /// Like [`VehicleModel::apply_wrench`] for rotor thrust commands allocated elsewhere (a
    /// PX4 vehicle's allocation, the SITL's `px4::allocation`), N; ideal actuators apply their
    /// wrench exactly.
    pub fn apply_thrust_commands(
        &self,
        state: &mut VehicleState,
        command_n: &Vector6<f64>,
        disturbance: &Wrench,
        dt_s: f64,
    ) -> StepReport {
        let commanded = self.wrench_of_thrusts(command_n, &state.body.attitude);
        let (applied, saturation) = match (self.actuators, &self.truth) {
            (ActuatorModel::Ideal, None) => (commanded, Saturation::default()),
            (ActuatorModel::Ideal, Some(_)) => {
                (self.delivered_wrench(command_n, &state.body.attitude), Saturation::default())
            }
            (ActuatorModel::Rotors, _) => self.rotors_step(state, command_n, dt_s),
        };
        self.integrate_body(state, commanded, applied, saturation, disturbance, dt_s)
    }

    /// The rotors' response to `command_n` over the step, and the wrench they deliver.
    fn rotors_step(&self, state: &mut VehicleState, command_n: &Vector6<f64>, dt_s: f64) -> (Wrench, Saturation) {
        let saturation = state.rotors.step(self.true_airframe(), command_n, dt_s);
        (self.delivered_wrench(&state.rotors.thrust_n, &state.body.attitude), saturation)
    }

    /// The rigid body over the step with the applied wrench plus `disturbance`.
    fn integrate_body(
        &self,
        state: &mut VehicleState,
        commanded: Wrench,
        applied: Wrench,
        saturation: Saturation,
        disturbance: &Wrench,
        dt_s: f64,
    ) -> StepReport {
        let total = applied + *disturbance;
        // Ground-frame force is held over the step (the rotors turn with the body, but within
        // 1 ms the attitude change is negligible next to the lag).
        let mass = self.true_mass();
        state.body = integrate(&state.body, dt_s, self.integrator, |s| derivative(s, &total, mass));
        StepReport { commanded, applied, saturation }
    }
}

/// A body wrench `(force, torque)` as a control wrench: the force in the ground frame.
fn wrench_at(body: &Vector6<f64>, attitude: &UnitQuaternion<f64>) -> Wrench {
    Wrench {
        force_n: attitude.transform_vector(&Vector3::new(body[0], body[1], body[2])),
        torque_nm: Vector3::new(body[3], body[4], body[5]),
    }
}

impl TruePlant {
    /// The physics of `declared` changed by `truth`, refused when `truth` is out of range.
    fn new(declared: &Airframe, truth: &VehicleTruth) -> Result<TruePlant, ModelError> {
        check_rotors(declared, truth)?;
        let offset = truth.center_of_mass_offset_m;
        if !offset.iter().all(|x| x.is_finite()) {
            return Err(ModelError::CenterOfMassOffset { offset_m: offset.into() });
        }
        let mass = true_mass_properties(declared, truth)?;
        let airframe = Airframe {
            mass_kg: mass.mass_kg,
            inertia_kgm2: mass.inertia_kgm2,
            rotor_time_constant_s: truth.rotor_time_constant_s.unwrap_or(declared.rotor_time_constant_s),
            rotor_max_thrust_n: truth.rotor_max_thrust_n.unwrap_or(declared.rotor_max_thrust_n),
            ..declared.clone()
        };
        let mut allocation = Matrix6::zeros();
        for k in 0..ROTOR_COUNT {
            let axis = declared.rotor_axis(k);
            let arm = declared.rotor_position_m(k) - offset;
            let torque = arm.cross(&axis) - axis * (declared.rotor_spin(k) * declared.drag_torque_per_thrust_m);
            let efficiency = truth.rotor_efficiency[k];
            allocation.fixed_view_mut::<3, 1>(0, k).copy_from(&(axis * efficiency));
            allocation.fixed_view_mut::<3, 1>(3, k).copy_from(&(torque * efficiency));
        }
        Ok(TruePlant { airframe, mass, allocation })
    }
}

/// The true rotor efficiencies, time constant and largest thrust, checked.
fn check_rotors(declared: &Airframe, truth: &VehicleTruth) -> Result<(), ModelError> {
    if let Some((rotor, &efficiency)) = truth.rotor_efficiency.iter().enumerate().find(|(_, &e)| !(e > 0.0 && e <= 1.5))
    {
        return Err(ModelError::RotorEfficiency { rotor, efficiency });
    }
    if let Some(time_constant_s) = truth.rotor_time_constant_s {
        if !(time_constant_s.is_finite() && time_constant_s >= 0.0) {
            return Err(ModelError::RotorTimeConstant { time_constant_s });
        }
    }
    if let Some(max_thrust_n) = truth.rotor_max_thrust_n {
        let min_thrust_n = declared.rotor_min_thrust_n;
        if !(max_thrust_n.is_finite() && max_thrust_n > min_thrust_n) {
            return Err(ModelError::RotorMaxThrust { max_thrust_n, min_thrust_n });
        }
    }
    Ok(())
}

/// The true mass (`m × mass_factor`) and inertia (`S J S`, `S = diag(√f)`, so the diagonal
/// is scaled by `f` and the products of inertia by the geometric means), checked.
fn true_mass_properties(declared: &Airframe, truth: &VehicleTruth) -> Result<MassProperties, ModelError> {
    let factor = truth.mass_factor;
    let mass_kg = declared.mass_kg * factor;
    if !(factor.is_finite() && factor > 0.0 && mass_kg.is_finite()) {
        return Err(ModelError::MassFactor { factor });
    }
    let inertia_factor = truth.inertia_factor;
    let refused = ModelError::InertiaFactor { factor: inertia_factor.into() };
    if !inertia_factor.iter().all(|f| f.is_finite() && *f > 0.0) {
        return Err(refused);
    }
    let scale = Matrix3::from_diagonal(&inertia_factor.map(f64::sqrt));
    let inertia_kgm2 = scale * declared.inertia_kgm2 * scale;
    if !inertia_kgm2.iter().all(|x| x.is_finite()) || Cholesky::new(inertia_kgm2).is_none() {
        return Err(refused);
    }
    MassProperties::new(mass_kg, inertia_kgm2).ok_or(refused)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::GRAVITY_MPS2;

    const DT_S: f64 = 1e-3;

    fn level() -> UnitQuaternion<f64> {
        UnitQuaternion::identity()
    }

    #[test]
    fn a_heavier_vehicle_settles_where_the_declared_mass_pd_balances_the_true_weight() {
        let declared = VehicleModel::reference(ActuatorModel::Rotors);
        let model = declared.with_truth(&VehicleTruth { mass_factor: 1.2, ..Default::default() }).unwrap();
        assert_eq!((model.mass.mass_kg, model.true_mass().mass_kg), (1.0, 1.2));
        let setpoint = Vector3::new(1.0, 2.0, 5.0);
        let mut state = model.initial_state(setpoint, level());
        let mut report = StepReport::default();
        for _ in 0..40_000 {
            report = model.step(&mut state, &setpoint, &Vector3::zeros(), &Wrench::default(), DT_S);
        }
        // m_d (K1 e + g) = m_t g with K1 = 1: e = g (1.2 - 1) = 1.962 m below the setpoint.
        let sag_m = GRAVITY_MPS2 * (1.2 / 1.0 - 1.0) / 1.0;
        let error = setpoint - state.body.position_m;
        assert!((error.z - sag_m).abs() < 1e-6, "sag {} m, expected {sag_m} m", error.z);
        assert!(error.xy().norm() < 1e-9 && state.body.velocity_mps.norm() < 1e-9);
        let weight_n = 1.2 * GRAVITY_MPS2;
        assert!((report.applied.force_n.z - weight_n).abs() < 1e-6, "{}", report.applied.force_n.z);
        let lift_n = state.rotors.thrust_n.sum() * model.airframe.tilt_rad.cos();
        assert!((lift_n - weight_n).abs() < 1e-6, "{lift_n}");
    }

    #[test]
    fn a_centre_of_mass_offset_adds_the_moment_of_the_thrust_about_it() {
        let c = Vector3::new(0.02, -0.01, 0.03);
        let truth = VehicleTruth { center_of_mass_offset_m: c, ..Default::default() };
        let model = VehicleModel::reference(ActuatorModel::Ideal).with_truth(&truth).unwrap();
        let mut state = model.initial_state(Vector3::new(0.0, 0.0, 5.0), level());
        let report = model.apply_thrust_commands(&mut state, &Vector6::repeat(2.0), &Wrench::default(), DT_S);
        // Six equal thrusts at 45°: F_body = (0, 0, 12 cos 45°) = (0, 0, 6√2) N and no torque
        // about the geometric centre; about c, -(c × F) = (-c_y F, c_x F, 0).
        let lift_n = 6.0 * 2f64.sqrt();
        let expected = Vector3::new(0.01 * lift_n, 0.02 * lift_n, 0.0);
        assert!(report.commanded.torque_nm.norm() < 1e-12);
        assert!((report.applied.torque_nm - expected).norm() < 1e-12, "{:?}", report.applied.torque_nm);
        assert!((report.applied.force_n - Vector3::new(0.0, 0.0, lift_n)).norm() < 1e-12);
        // One Euler step from rest: ω = J⁻¹ τ dt with J = 0.015 I.
        let omega = expected / 0.015 * DT_S;
        assert!((state.body.angular_velocity_radps - omega).norm() < 1e-15, "{:?}", state.body.angular_velocity_radps);
    }

    #[test]
    fn a_weak_rotor_delivers_its_efficiency_times_its_thrust() {
        let efficiency = [1.0, 1.0, 0.9, 1.0, 1.0, 1.0];
        let truth = VehicleTruth { rotor_efficiency: efficiency, ..Default::default() };
        let command = Vector6::new(1.0, 2.0, 3.0, 2.5, 1.5, 0.5);
        for actuators in [ActuatorModel::Rotors, ActuatorModel::Ideal] {
            let declared = VehicleModel::reference(actuators);
            let model = declared.with_truth(&truth).unwrap();
            let mut state = model.initial_state(Vector3::new(0.0, 0.0, 5.0), level());
            let mut declared_state = state.clone();
            let report = model.apply_thrust_commands(&mut state, &command, &Wrench::default(), DT_S);
            declared.apply_thrust_commands(&mut declared_state, &command, &Wrench::default(), DT_S);
            // The motors lag as declared; the force of rotor 2 is 0.9 of its thrust.
            assert_eq!(state.rotors.thrust_n, declared_state.rotors.thrust_n);
            let motor_n = if actuators == ActuatorModel::Rotors { state.rotors.thrust_n } else { command };
            let expected = declared.wrench_of_thrusts(&motor_n.component_mul(&Vector6::from(efficiency)), &level());
            assert!((report.applied.force_n - expected.force_n).norm() < 1e-12, "{actuators}");
            assert!((report.applied.torque_nm - expected.torque_nm).norm() < 1e-12, "{actuators}");
            let full = declared.wrench_of_thrusts(&motor_n, &level());
            assert!((full.force_n - report.applied.force_n).norm() > 0.01, "{actuators}: rotor 2 must be weaker");
        }
    }

    #[test]
    fn the_true_rotors_lag_and_saturate_by_the_truth() {
        let truth =
            VehicleTruth { rotor_time_constant_s: Some(0.03), rotor_max_thrust_n: Some(3.0), ..Default::default() };
        let model = VehicleModel::reference(ActuatorModel::Rotors).with_truth(&truth).unwrap();
        assert_eq!((model.airframe.rotor_max_thrust_n, model.true_airframe().rotor_max_thrust_n), (6.0, 3.0));
        let mut state = model.initial_state(Vector3::new(0.0, 0.0, 5.0), level());
        let hover_n = GRAVITY_MPS2 / (6.0 * 45f64.to_radians().cos());
        let command = Vector6::repeat(10.0);
        model.apply_thrust_commands(&mut state, &command, &Wrench::default(), DT_S);
        let expected_n = hover_n + (1.0 - (-DT_S / 0.03).exp()) * (10.0 - hover_n);
        assert!((state.rotors.thrust_n[0] - expected_n).abs() < 1e-12, "{}", state.rotors.thrust_n[0]);
        let mut report = StepReport::default();
        for _ in 0..200 {
            report = model.apply_thrust_commands(&mut state, &command, &Wrench::default(), DT_S);
        }
        assert_eq!((state.rotors.thrust_n, report.saturation.rotors_at_limit), (Vector6::repeat(3.0), 6));
    }

    #[test]
    fn an_exact_truth_steps_bit_for_bit_as_the_model() {
        for (actuators, integrator) in [
            (ActuatorModel::Rotors, Integrator::Euler),
            (ActuatorModel::Rotors, Integrator::Rk4),
            (ActuatorModel::Ideal, Integrator::Euler),
        ] {
            let mut declared = VehicleModel::reference(actuators);
            declared.integrator = integrator;
            let exact = declared.with_truth(&VehicleTruth::default()).unwrap();
            // The general path with the model's own values: every scaling is by exactly 1 and
            // every offset exactly 0, so with rotors it must reproduce the model too (ideal
            // actuators on a true vehicle go through A·A⁻¹, which is the identity to 1e-15 only).
            let tau_s = Some(declared.airframe.rotor_time_constant_s);
            let same =
                declared.with_truth(&VehicleTruth { rotor_time_constant_s: tau_s, ..Default::default() }).unwrap();
            assert!(declared.is_exact() && exact.is_exact() && !same.is_exact());
            let start = declared.initial_state(Vector3::new(0.0, 0.0, 5.0), level());
            let mut states = [start.clone(), start.clone(), start];
            for k in 0..1000 {
                let t = k as f64 * DT_S;
                let setpoint = Vector3::new(t.sin(), 0.5 * t, 5.0 + 0.2 * t.cos());
                let mrp = Vector3::new(0.05 * t.sin(), 0.0, 0.1 * t);
                let disturbance = Wrench {
                    force_n: Vector3::new(-0.6 * t.cos(), 0.5, -0.4),
                    torque_nm: Vector3::new(-0.01, 0.008 * t.cos(), -0.005),
                };
                let [a, b, c] = &mut states;
                let ra = declared.step(a, &setpoint, &mrp, &disturbance, DT_S);
                let rb = exact.step(b, &setpoint, &mrp, &disturbance, DT_S);
                let rc = same.step(c, &setpoint, &mrp, &disturbance, DT_S);
                assert_eq!(ra, rb, "{actuators} {integrator} step {k}");
                if actuators == ActuatorModel::Rotors {
                    assert_eq!(ra, rc, "{actuators} {integrator} step {k}");
                } else {
                    assert!((ra.applied.force_n - rc.applied.force_n).norm() < 1e-12, "step {k}");
                }
            }
            // Whole states (a fresh `Rotors` holds NaN in its lag cache, which no `==` matches).
            let [a, b, c] = &states;
            assert_eq!((a.body, &a.rotors.thrust_n), (b.body, &b.rotors.thrust_n));
            if actuators == ActuatorModel::Rotors {
                assert_eq!((a.body, &a.rotors.thrust_n), (c.body, &c.rotors.thrust_n));
            }
        }
    }

    #[test]
    fn invalid_truths_are_refused_naming_the_value() {
        let model = VehicleModel::reference(ActuatorModel::Rotors);
        let refused = |change: fn(&mut VehicleTruth)| {
            let mut truth = VehicleTruth::default();
            change(&mut truth);
            model.with_truth(&truth).unwrap_err()
        };
        assert_eq!(refused(|t| t.mass_factor = 0.0), ModelError::MassFactor { factor: 0.0 });
        assert!(matches!(refused(|t| t.mass_factor = f64::NAN), ModelError::MassFactor { factor } if factor.is_nan()));
        assert_eq!(refused(|t| t.inertia_factor.y = -1.0), ModelError::InertiaFactor { factor: [1.0, -1.0, 1.0] });
        assert_eq!(
            refused(|t| t.inertia_factor.z = f64::INFINITY),
            ModelError::InertiaFactor { factor: [1.0, 1.0, f64::INFINITY] }
        );
        assert!(matches!(refused(|t| t.center_of_mass_offset_m.x = f64::NAN), ModelError::CenterOfMassOffset { .. }));
        let weak = refused(|t| t.rotor_efficiency[3] = 1.6);
        assert_eq!(weak, ModelError::RotorEfficiency { rotor: 3, efficiency: 1.6 });
        assert!(weak.to_string().contains("1.6") && weak.to_string().contains("(0, 1.5]"), "{weak}");
        assert_eq!(refused(|t| t.rotor_efficiency[0] = 0.0), ModelError::RotorEfficiency { rotor: 0, efficiency: 0.0 });
        assert_eq!(
            refused(|t| t.rotor_time_constant_s = Some(-0.01)),
            ModelError::RotorTimeConstant { time_constant_s: -0.01 }
        );
        assert_eq!(
            refused(|t| t.rotor_max_thrust_n = Some(0.0)),
            ModelError::RotorMaxThrust { max_thrust_n: 0.0, min_thrust_n: 0.0 }
        );
    }
}
