//! SET_ATTITUDE_TARGET as stock PX4's `handle_message_set_attitude_target` reads it: the
//! quaternion is used unless type_mask bit 128 (attitude ignored) is set; the body thrust is
//! `thrust_body` when bit 32 is set, else the collective `thrust` along body -z unless bit 64
//! (throttle ignored) is set, else zero. The body-rate bits do not matter once an attitude is
//! given. PX4 publishes nothing for an ignored attitude without rates; this vehicle has no rate
//! control mode, so it refuses those (counted as invalid setpoints). Pure.

use mavlink::dialects::common::SET_ATTITUDE_TARGET_DATA;
use nalgebra::{UnitQuaternion, Vector3};

use crate::attitude::mrp_principal;
use crate::autopilot::AttitudeSetpoint;
use crate::codec::{finite, received_quaternion, SetpointError};
use crate::frames::swap_quaternion;

/// type_mask bit: use `thrust_body` (ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET).
pub const THRUST_BODY_SET: u8 = 32;
/// type_mask bit: ignore `thrust`.
pub const THROTTLE_IGNORE: u8 = 64;
/// type_mask bit: ignore `q`.
pub const ATTITUDE_IGNORE: u8 = 128;

/// An attitude setpoint as PX4 takes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4AttitudeSetpoint {
    /// For the autopilot's stream rules and reports: the attitude as a principal MRP (PX4's
    /// attitude controller turns the shortest way whatever the sign of `w`).
    pub setpoint: AttitudeSetpoint,
    /// The attitude, body RFU → ENU.
    pub attitude: UnitQuaternion<f64>,
    /// Normalised thrust, body FRD, as sent: PX4 copies `thrust_body` into the attitude
    /// setpoint unclamped, and its allocation clips the rotor commands it makes to `[0, 1]`.
    pub thrust_frd: Vector3<f64>,
}

/// SET_ATTITUDE_TARGET → what a PX4 vehicle flies.
pub fn px4_attitude_setpoint(data: &SET_ATTITUDE_TARGET_DATA) -> Result<Px4AttitudeSetpoint, SetpointError> {
    let type_mask = data.type_mask.bits();
    if type_mask & ATTITUDE_IGNORE != 0 {
        return Err(SetpointError::UnsupportedTypeMask {
            message: "SET_ATTITUDE_TARGET",
            type_mask: u16::from(type_mask),
            allowed: "a mask without bit 128 (attitude ignored): this vehicle has no body-rate control",
        });
    }
    let attitude = UnitQuaternion::new_unchecked(swap_quaternion(&received_quaternion(&data.q)?));
    let thrust_frd = if type_mask & THRUST_BODY_SET != 0 {
        let t = &data.thrust_body;
        Vector3::new(finite("thrust_body[0]", t[0])?, finite("thrust_body[1]", t[1])?, finite("thrust_body[2]", t[2])?)
    } else if type_mask & THROTTLE_IGNORE == 0 {
        Vector3::new(0.0, 0.0, -finite("thrust", data.thrust)?)
    } else {
        Vector3::zeros()
    };
    Ok(Px4AttitudeSetpoint {
        setpoint: AttitudeSetpoint { mrp: mrp_principal(&attitude), time_boot_ms: data.time_boot_ms },
        attitude,
        thrust_frd,
    })
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::common::AttitudeTargetTypemask;

    use super::*;

    fn target(type_mask: u8, thrust: f32, thrust_body: [f32; 3]) -> SET_ATTITUDE_TARGET_DATA {
        SET_ATTITUDE_TARGET_DATA {
            q: [0.0, 0.0, 0.0, -1.0],
            thrust,
            thrust_body,
            type_mask: AttitudeTargetTypemask::from_bits_retain(type_mask),
            ..Default::default()
        }
    }

    #[test]
    fn the_thrust_comes_from_thrust_body_the_throttle_or_nowhere() {
        let body = px4_attitude_setpoint(&target(39, 0.9, [0.1, -0.2, -0.5])).unwrap();
        assert_eq!(body.thrust_frd, Vector3::new(0.1f32 as f64, -0.2f32 as f64, -0.5));
        // w = 0, z = -1 in NED: a half turn; its principal MRP has norm 1.
        assert!((body.setpoint.mrp.norm() - 1.0).abs() < 1e-12);
        assert_eq!(px4_attitude_setpoint(&target(7, 0.5, [0.3; 3])).unwrap().thrust_frd, Vector3::new(0.0, 0.0, -0.5));
        assert_eq!(px4_attitude_setpoint(&target(71, 0.5, [0.3; 3])).unwrap().thrust_frd, Vector3::zeros());
        // Beyond ±1 it passes as sent, as PX4's receiver copies it.
        assert_eq!(
            px4_attitude_setpoint(&target(39, 0.0, [2.0, 0.0, -1.5])).unwrap().thrust_frd,
            Vector3::new(2.0, 0.0, -1.5)
        );
        assert!(px4_attitude_setpoint(&target(128 | 7, 0.5, [0.0; 3])).is_err());
        assert!(px4_attitude_setpoint(&target(39, 0.0, [f32::NAN, 0.0, 0.0])).is_err());
    }
}
