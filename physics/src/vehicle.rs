//! One simulated vehicle as a step function: PD flight controller → actuators (ideal wrench,
//! or allocation + rotor dynamics + limits) → rigid body, for a given command and
//! disturbance. This is the whole vehicle side of the paper's closed loop; the SITL endpoint
//! and the offline `simulate` both call it, so they cannot disagree about the physics.

use nalgebra::{Matrix6, UnitQuaternion, Vector3, Vector6};

use crate::airframe::Airframe;
use crate::flight_control::{pd_wrench, PdGains};
use crate::hold::{HoldGains, HoldState};
use crate::plant::{derivative, integrate, Integrator, MassProperties, RigidBodyState, Wrench};
use crate::rotor::{Rotors, Saturation};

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
    /// Geometry, mass, rotors.
    pub airframe: Airframe,
    /// Mass properties derived from `airframe`.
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
    /// Control wrench the actuators delivered over the step.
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
        Ok(Self { airframe, mass, gains, hold_gains, actuators, integrator, allocation, allocation_inverse })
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
        VehicleState {
            body: RigidBodyState::at_rest(position_m, attitude),
            rotors: Rotors::new(self.airframe.hover_thrusts_n(crate::plant::GRAVITY_MPS2)),
            hold: HoldState::default(),
        }
    }

    /// The allocation matrix body wrench = A · thrusts.
    pub fn allocation(&self) -> &Matrix6<f64> {
        &self.allocation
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

    /// The control wrench (ground force, body torque) rotor thrusts deliver at an attitude.
    pub fn wrench_of_thrusts(&self, thrust_n: &Vector6<f64>, attitude: &UnitQuaternion<f64>) -> Wrench {
        let body = self.allocation * thrust_n;
        Wrench {
            force_n: attitude.transform_vector(&Vector3::new(body[0], body[1], body[2])),
            torque_nm: Vector3::new(body[3], body[4], body[5]),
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
        let (applied, saturation) = match self.actuators {
            ActuatorModel::Ideal => (commanded, Saturation::default()),
            ActuatorModel::Rotors => {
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
        let (applied, saturation) = match self.actuators {
            ActuatorModel::Ideal => (commanded, Saturation::default()),
            ActuatorModel::Rotors => self.rotors_step(state, command_n, dt_s),
        };
        self.integrate_body(state, commanded, applied, saturation, disturbance, dt_s)
    }

    /// The rotors' response to `command_n` over the step, and the wrench they deliver.
    fn rotors_step(&self, state: &mut VehicleState, command_n: &Vector6<f64>, dt_s: f64) -> (Wrench, Saturation) {
        let saturation = state.rotors.step(&self.airframe, command_n, dt_s);
        (self.wrench_of_thrusts(&state.rotors.thrust_n, &state.body.attitude), saturation)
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
        state.body = integrate(&state.body, dt_s, self.integrator, |s| derivative(s, &total, &self.mass));
        StepReport { commanded, applied, saturation }
    }
}
