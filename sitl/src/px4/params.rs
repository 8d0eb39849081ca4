//! The parameters of a PX4 vehicle, as PX4 names them: the offboard-loss failsafe
//! (`COM_OF_LOSS_T`, `COM_OBL_RC_ACT`), the filter's period (`EKF2_PREDICT_US`, which sets the
//! ODOMETRY rate, [`super::ekf`]), the multicopter gains this vehicle flies with
//! ([`super::control::Px4Gains`]), and the control allocation's geometry (`CA_AIRFRAME`,
//! `CA_ROTOR_COUNT`, `CA_ROTORn_PX` … `CA_ROTORn_KM`, [`super::allocation::px4_rotors`]), from
//! which a companion normalises its `thrust_body`. No `FMT_*`: a stock PX4 has none. Only
//! `COM_OF_LOSS_T`, `COM_OBL_RC_ACT` and `EKF2_PREDICT_US` may be set (at any time, as PX4
//! allows; the last acts only when set at boot); the others are fixed in this simulated PX4. Pure.

use super::allocation::px4_rotors;
use super::control::Px4Gains;
use crate::airframe::ROTOR_COUNT;
use crate::parameters::{id_bytes, offboard_loss_timeout_s, Effect, Refusal, Value, PARAM_ID_LEN};
use crate::vehicle::VehicleModel;

/// `COM_OBL_RC_ACT`'s default in PX4 (`commander_params.c`): 0, Position mode, which without
/// RC falls back to Return ([`crate::autopilot::OffboardLossAction::from_px4`]). PX4's values:
/// 0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm.
pub const OFFBOARD_LOSS_ACTION_DEFAULT: i32 = 0;
/// `CA_AIRFRAME` 0: multirotor (rotors only, geometry from `CA_ROTORn_*`).
pub const AIRFRAME_MULTIROTOR: i32 = 0;

/// `EKF2_PREDICT_US`'s index.
const EKF2_PREDICT_US_INDEX: usize = 31;

/// The parameters that are not per rotor, in `param_index` order.
const SCALARS: [&str; 32] = [
    "COM_OF_LOSS_T",
    "COM_OBL_RC_ACT",
    "MC_ROLL_P",
    "MC_PITCH_P",
    "MC_YAW_P",
    "MC_ROLLRATE_MAX",
    "MC_PITCHRATE_MAX",
    "MC_YAWRATE_MAX",
    "MC_ROLLRATE_P",
    "MC_PITCHRATE_P",
    "MC_YAWRATE_P",
    "MC_ROLLRATE_I",
    "MC_PITCHRATE_I",
    "MC_YAWRATE_I",
    "MC_ROLLRATE_D",
    "MC_PITCHRATE_D",
    "MC_YAWRATE_D",
    "MC_RR_INT_LIM",
    "MC_PR_INT_LIM",
    "MC_YR_INT_LIM",
    "MPC_XY_P",
    "MPC_Z_P",
    "MPC_XY_VEL_P_ACC",
    "MPC_Z_VEL_P_ACC",
    "MPC_XY_VEL_I_ACC",
    "MPC_Z_VEL_I_ACC",
    "MPC_XY_VEL_D_ACC",
    "MPC_Z_VEL_D_ACC",
    "MPC_TILTMAX_AIR",
    "CA_AIRFRAME",
    "CA_ROTOR_COUNT",
    "EKF2_PREDICT_US",
];

macro_rules! rotor_ids {
    ($k:literal) => {
        [
            concat!("CA_ROTOR", $k, "_PX"),
            concat!("CA_ROTOR", $k, "_PY"),
            concat!("CA_ROTOR", $k, "_PZ"),
            concat!("CA_ROTOR", $k, "_AX"),
            concat!("CA_ROTOR", $k, "_AY"),
            concat!("CA_ROTOR", $k, "_AZ"),
            concat!("CA_ROTOR", $k, "_CT"),
            concat!("CA_ROTOR", $k, "_KM"),
        ]
    };
}

/// `CA_ROTORn_*` per rotor: position (FRD, m), axis (FRD), thrust coefficient (N), moment
/// ratio (m).
const ROTORS: [[&str; 8]; ROTOR_COUNT] =
    [rotor_ids!(0), rotor_ids!(1), rotor_ids!(2), rotor_ids!(3), rotor_ids!(4), rotor_ids!(5)];

/// Number of parameters (PARAM_VALUE's `param_count`).
pub const COUNT: usize = SCALARS.len() + 8 * ROTOR_COUNT;

/// The id of parameter `index`.
pub fn id(index: usize) -> Option<&'static str> {
    match index.checked_sub(SCALARS.len()) {
        None => Some(SCALARS[index]),
        Some(rotor) => ROTORS.get(rotor / 8).map(|ids| ids[rotor % 8]),
    }
}

/// The index of the parameter a received id names.
pub fn index_of(raw: &[u8; PARAM_ID_LEN]) -> Option<usize> {
    let wanted = id_bytes(raw);
    (0..COUNT).find(|&i| id(i).is_some_and(|id| id.as_bytes() == wanted))
}

/// The values of one PX4 vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct Px4Parameters {
    /// Every value but `COM_OF_LOSS_T` and `COM_OBL_RC_ACT`, in index order.
    fixed: Vec<Value>,
    offboard_loss_timeout_s: f64,
    offboard_loss_action: i32,
}

impl Px4Parameters {
    /// The values of a vehicle flying `model` with PX4's `gains` and this offboard-loss timeout.
    pub fn new(model: &VehicleModel, gains: &Px4Gains, offboard_loss_timeout_s: f64) -> Px4Parameters {
        let real = |x: f64| Value::Real32(x as f32);
        let deg = |x: f64| real(x.to_degrees());
        let g = gains;
        let mut fixed = vec![
            Value::Real32(0.0),
            Value::Int32(0),
            real(g.attitude_p.x),
            real(g.attitude_p.y),
            real(g.attitude_p.z),
            deg(g.rate_max_radps.x),
            deg(g.rate_max_radps.y),
            deg(g.rate_max_radps.z),
        ];
        for gain in [g.rate_p, g.rate_i, g.rate_d, g.rate_integral_limit] {
            fixed.extend([real(gain.x), real(gain.y), real(gain.z)]);
        }
        for gain in [g.position_p, g.velocity_p, g.velocity_i, g.velocity_d] {
            fixed.extend([real(gain.x), real(gain.z)]);
        }
        fixed.extend([deg(g.tilt_max_rad), Value::Int32(AIRFRAME_MULTIROTOR), Value::Int32(ROTOR_COUNT as i32)]);
        fixed.push(Value::Int32(super::ekf::EKF2_PREDICT_US as i32));
        for rotor in px4_rotors(&model.airframe) {
            let (p, a) = (rotor.position_m, rotor.axis);
            fixed.extend([p.x, p.y, p.z, a.x, a.y, a.z, rotor.thrust_coefficient_n, rotor.moment_ratio_m].map(real));
        }
        Px4Parameters { fixed, offboard_loss_timeout_s, offboard_loss_action: OFFBOARD_LOSS_ACTION_DEFAULT }
    }

    /// The value of parameter `index`.
    pub fn value(&self, index: usize) -> Option<Value> {
        match index {
            0 => Some(Value::Real32(self.offboard_loss_timeout_s as f32)),
            1 => Some(Value::Int32(self.offboard_loss_action)),
            _ => self.fixed.get(index).copied(),
        }
    }

    /// PARAM_SET of parameter `index` to `value`: `COM_OF_LOSS_T`, `0 < T ≤ 60` s,
    /// `COM_OBL_RC_ACT`, any INT32: PX4's parameter protocol stores what it is sent without its
    /// `@min`/`@max`, and an unknown value acts as 0 does; `EKF2_PREDICT_US`, any INT32: set at
    /// boot ([`crate::world::WorldConfig::px4_params`]) it sets the filter's period; set later it
    /// is stored, the filter keeping the period it started with (a simplification).
    pub fn set(&mut self, index: usize, value: Value) -> Result<Effect, Refusal> {
        let id = id(index).ok_or_else(|| Refusal::Unknown { id: format!("#{index}") })?;
        match (index, value) {
            (0, Value::Real32(x)) => {
                self.offboard_loss_timeout_s = offboard_loss_timeout_s(id, x)?;
                Ok(Effect::OffboardLossTimeout(self.offboard_loss_timeout_s))
            }
            (0, Value::Int32(_)) => Err(Refusal::TypeMismatch { id, sent: "INT32".into(), expected: "REAL32" }),
            (1, Value::Int32(action)) => {
                self.offboard_loss_action = action;
                Ok(Effect::OffboardLossAction(action))
            }
            (1, Value::Real32(_)) => Err(Refusal::TypeMismatch { id, sent: "REAL32".into(), expected: "INT32" }),
            (EKF2_PREDICT_US_INDEX, Value::Int32(period_us)) => {
                self.fixed[index] = value;
                Ok(Effect::FilterPeriod(period_us))
            }
            (EKF2_PREDICT_US_INDEX, Value::Real32(_)) => {
                Err(Refusal::TypeMismatch { id, sent: "REAL32".into(), expected: "INT32" })
            }
            _ => Err(Refusal::ReadOnly { id, reason: "fixed in this simulated PX4" }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parameters::encode_id;
    use crate::vehicle::ActuatorModel;

    #[test]
    fn pxs_names_and_the_airframes_geometry() {
        let model = VehicleModel::reference(ActuatorModel::Rotors);
        let p = Px4Parameters::new(&model, &Px4Gains::default(), 1.0);
        let named = |name: &str| p.value(index_of(&encode_id(name)).expect(name)).expect(name);
        assert_eq!(COUNT, 80);
        assert_eq!(named("EKF2_PREDICT_US"), Value::Int32(10_000));
        assert_eq!(named("COM_OF_LOSS_T"), Value::Real32(1.0));
        assert_eq!(named("COM_OBL_RC_ACT"), Value::Int32(0), "PX4's default");
        assert_eq!(named("MC_ROLL_P"), Value::Real32(6.5));
        assert_eq!(named("MC_YAWRATE_MAX"), Value::Real32(200.0));
        assert_eq!(named("MPC_Z_VEL_I_ACC"), Value::Real32(2.0));
        assert_eq!(named("MPC_TILTMAX_AIR"), Value::Real32(45.0));
        assert_eq!(named("CA_ROTOR_COUNT"), Value::Int32(6));
        assert_eq!(named("CA_ROTOR5_CT"), Value::Real32(6.0));
        // Rotor 0 on body x (right, RFU) is on FRD y; tilted about its arm, its axis has a
        // forward part and points up (FRD -z).
        assert_eq!(named("CA_ROTOR0_PY"), Value::Real32(0.5));
        let Value::Real32(az) = named("CA_ROTOR0_AZ") else { panic!("REAL32") };
        assert!((f64::from(az) + 45f64.to_radians().cos()).abs() < 1e-6);
        assert_eq!(named("CA_ROTOR1_KM"), Value::Real32(-0.016));
        for index in 0..COUNT {
            let name = id(index).unwrap();
            assert!(name.len() <= PARAM_ID_LEN, "{name}");
            assert_eq!(index_of(&encode_id(name)), Some(index));
            assert!(p.value(index).is_some());
        }
        assert_eq!(index_of(&encode_id("FMT_PROTO")), None, "a stock PX4 has no FMT_ parameters");
    }

    #[test]
    fn only_the_offboard_loss_timeout_and_action_may_be_set() {
        let model = VehicleModel::reference(ActuatorModel::Rotors);
        let mut p = Px4Parameters::new(&model, &Px4Gains::default(), 1.0);
        assert_eq!(p.set(0, Value::Real32(2.0)), Ok(Effect::OffboardLossTimeout(2.0)));
        assert_eq!(p.value(0), Some(Value::Real32(2.0)));
        assert!(matches!(p.set(2, Value::Real32(7.0)), Err(Refusal::ReadOnly { id: "MC_ROLL_P", .. })));
        assert!(p.set(0, Value::Real32(0.0)).is_err());
        assert_eq!(p.set(1, Value::Int32(5)), Ok(Effect::OffboardLossAction(5)));
        assert_eq!(p.value(1), Some(Value::Int32(5)));
        // Beyond PX4's 0..=7 it is stored as PX4 stores it.
        assert_eq!(p.set(1, Value::Int32(9)), Ok(Effect::OffboardLossAction(9)));
        assert!(matches!(p.set(1, Value::Real32(5.0)), Err(Refusal::TypeMismatch { id: "COM_OBL_RC_ACT", .. })));
        let ekf = index_of(&encode_id("EKF2_PREDICT_US")).unwrap();
        assert_eq!(ekf, EKF2_PREDICT_US_INDEX);
        assert_eq!(p.set(ekf, Value::Int32(4000)), Ok(Effect::FilterPeriod(4000)));
        assert_eq!(p.value(ekf), Some(Value::Int32(4000)));
    }
}
