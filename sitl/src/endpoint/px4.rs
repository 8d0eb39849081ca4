//! The endpoint's part of the `px4` firmware ([`crate::px4`]): SET_ATTITUDE_TARGET read as stock
//! PX4 reads it, and what the vehicle flies, chosen by the latest setpoint message.

use mavlink::dialects::common::SET_ATTITUDE_TARGET_DATA;

use super::Endpoint;
use crate::attitude::quaternion_from_mrp;
use crate::autopilot::{AttitudeSetpoint, Control};
use crate::codec::{self, SetpointError};
use crate::plant::yaw_of;
use crate::px4::setpoint::px4_attitude_setpoint;
use crate::px4::{Firmware, Px4Control};

impl Endpoint {
    /// A received SET_ATTITUDE_TARGET, validated as the firmware takes it (the `px4` firmware
    /// also keeps its body thrust).
    pub(super) fn attitude_setpoint(
        &mut self,
        data: &SET_ATTITUDE_TARGET_DATA,
    ) -> Result<AttitudeSetpoint, SetpointError> {
        match self.config.autopilot.firmware {
            Firmware::Formation => codec::attitude_setpoint(data),
            Firmware::Px4 => {
                let setpoint = px4_attitude_setpoint(data)?;
                self.px4_attitude = Some(setpoint);
                Ok(setpoint.setpoint)
            }
        }
    }

    /// What a `px4` vehicle flies under the autopilot's `control` (idle, its own hold, or a
    /// live Offboard stream): in the stream, the latest message's controller.
    pub fn px4_control(&self, control: &Control) -> Px4Control {
        match *control {
            Control::Idle => Px4Control::Idle,
            Control::Hold(reference) => Px4Control::Hold(reference),
            Control::Pd { position_m, mrp } => match self.px4_attitude {
                Some(attitude) if self.autopilot.latest_is_attitude() => {
                    Px4Control::Attitude { attitude: attitude.attitude, thrust_frd: attitude.thrust_frd }
                }
                // A position stream's level attitude carries the yaw it flies.
                _ => Px4Control::Position { position_m, yaw_rad: yaw_of(&quaternion_from_mrp(&mrp)) },
            },
        }
    }
}
