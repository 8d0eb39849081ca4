//! `formation sitl --autopilot px4`: the vehicle flown as a stock PX4 flies it in Offboard,
//! read from PX4's source, instead of with this project's wire contract and the paper's PD.
//!
//! - The latest setpoint message selects the controller (`mavlink_receiver.cpp` publishes
//!   `offboard_control_mode` with only position, or only attitude, per message): a position
//!   target is flown by PX4's multicopter position control, the multicopter way (level, tilted
//!   for a lateral force, the yaw of the message); an attitude target by PX4's attitude and rate
//!   controllers, with the message's `thrust_body` (type_mask bit 32) or, without it, the
//!   collective `thrust` along body -z (PX4's `fill_thrust`), or none when the throttle is
//!   ignored. HOLD and LAND fly the position control along the hold controller's reference
//!   ([`crate::hold::HoldReference`]), the multicopter way too.
//! - Torque and thrust are PX4's normalised ones, allocated to the six rotors by PX4's
//!   pseudo-inverse allocation of this airframe ([`allocation`]), so PX4's default gains act
//!   on it scaled as PX4 scales them: one normalised unit is what the allocation makes of it.
//! - Its parameters are PX4's ([`params`]): no `FMT_*`.
//!
//! Modes, arming and the Offboard stream rules are the autopilot's ([`crate::autopilot`]), the
//! same as the default firmware's.

pub mod allocation;
pub mod control;
pub mod ekf;
pub mod params;
pub mod setpoint;

use nalgebra::{UnitQuaternion, Vector3};

use crate::attitude::quaternion_from_mrp;
use crate::frames::swap_vector;
use crate::hold::{HoldReference, ReferencePoint};
use crate::plant::{yaw_of, Wrench};
use crate::vehicle::{StepReport, VehicleModel, VehicleState};
use allocation::Px4Allocation;
use control::{attitude_torque, position_thrust, ControllerState, Px4Gains};

/// Which autopilot firmware the SITL's vehicles run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Firmware {
    /// This project's: the position + attitude setpoint pair flown by the paper's PD, its
    /// `FMT_*` parameters (PROTOCOL.md).
    #[default]
    Formation,
    /// Stock PX4's Offboard behaviour (this module).
    Px4,
}
crate::named_enum!(Firmware { Formation => "formation", Px4 => "px4" });

/// What a PX4 vehicle flies this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Px4Control {
    /// Disarmed: rotors commanded to zero.
    Idle,
    /// The latest setpoint is a position: multicopter position control at it, ENU yaw.
    Position {
        /// Target, ENU.
        position_m: Vector3<f64>,
        /// ENU yaw, rad.
        yaw_rad: f64,
    },
    /// The latest setpoint is an attitude: attitude control at it, with this thrust.
    Attitude {
        /// Target attitude, body RFU → ENU.
        attitude: UnitQuaternion<f64>,
        /// Normalised thrust, body FRD, as received (PX4 does not clamp it: the allocation
        /// clips the rotor commands it makes).
        thrust_frd: Vector3<f64>,
    },
    /// HOLD, LAND, a stale stream: position control along the reference.
    Hold(HoldReference),
}

/// Which controller ran last, so a change starts the integrators over (as PX4's controllers
/// reset when they are (re)enabled).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
enum Segment {
    #[default]
    Idle,
    Position,
    Attitude,
    Hold(u64),
}

/// A PX4 vehicle's fixed setup and controller memory.
#[derive(Debug, Clone)]
pub struct Px4Vehicle {
    /// PX4's default gains.
    pub gains: Px4Gains,
    /// PX4's allocation of the airframe.
    pub allocation: Px4Allocation,
    state: ControllerState,
    segment: Segment,
}

impl Px4Vehicle {
    /// The PX4 vehicle of `model`; `None` when its airframe is not fully actuated.
    pub fn new(model: &VehicleModel) -> Option<Px4Vehicle> {
        Some(Px4Vehicle {
            gains: Px4Gains::default(),
            allocation: Px4Allocation::of(&model.airframe)?,
            state: ControllerState::default(),
            segment: Segment::Idle,
        })
    }

    fn begin(&mut self, segment: Segment) {
        if self.segment != segment {
            self.segment = segment;
            self.state = ControllerState::default();
        }
    }

    /// Steps `state` by `dt_s` from `now_us` under `control`, with `disturbance` held over
    /// the step.
    pub fn fly(
        &mut self,
        model: &VehicleModel,
        state: &mut VehicleState,
        control: &Px4Control,
        now_us: u64,
        disturbance: &Wrench,
        dt_s: f64,
    ) -> StepReport {
        let (attitude, thrust_frd) = match *control {
            Px4Control::Idle => {
                self.begin(Segment::Idle);
                return model.apply_wrench(state, Wrench::default(), disturbance, dt_s);
            }
            Px4Control::Attitude { attitude, thrust_frd } => {
                self.begin(Segment::Attitude);
                (attitude, thrust_frd)
            }
            Px4Control::Position { position_m, yaw_rad } => {
                self.begin(Segment::Position);
                let point =
                    ReferencePoint { position_m, velocity_mps: Vector3::zeros(), acceleration_mps2: Vector3::zeros() };
                self.multicopter(model, state, &point, yaw_rad, dt_s)
            }
            Px4Control::Hold(reference) => {
                self.begin(Segment::Hold(reference.since_us));
                let yaw_rad = yaw_of(&quaternion_from_mrp(&reference.mrp));
                self.multicopter(model, state, &reference.at(now_us), yaw_rad, dt_s)
            }
        };
        let torque = attitude_torque(&self.gains, &mut self.state, &state.body, &attitude, dt_s);
        let actuators = self.allocation.actuators(&torque, &thrust_frd);
        model.apply_thrust_commands(state, &self.allocation.rotor_thrusts_n(&actuators), disturbance, dt_s)
    }

    /// The position control's attitude and normalised FRD thrust (along body -z).
    fn multicopter(
        &mut self,
        model: &VehicleModel,
        state: &VehicleState,
        point: &ReferencePoint,
        yaw_rad: f64,
        dt_s: f64,
    ) -> (UnitQuaternion<f64>, Vector3<f64>) {
        let mass_kg = model.mass.mass_kg;
        let sp = position_thrust(&self.gains, &mut self.state, &state.body, point, yaw_rad, mass_kg, dt_s);
        let thrust = swap_vector(&Vector3::new(0.0, 0.0, sp.thrust_n)).component_div(&self.allocation.thrust_unit_n());
        (sp.attitude, thrust.map(|t| t.clamp(-1.0, 1.0)))
    }
}
