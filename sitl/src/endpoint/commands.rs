//! The endpoint's commands (COMMAND_LONG / COMMAND_INT): arming, modes, landing, message
//! intervals and requests, each answered with a COMMAND_ACK to the requester (PROTOCOL.md
//! "Commands and modes"). A retransmission of an accepted command is answered from a cache, not
//! executed twice. Every refusal of arming, disarming, a mode or a landing also goes out as a
//! STATUSTEXT saying why (CRITICAL, as PX4's "Arming denied" messages are); refusals of
//! message requests do not, since ground stations probe for many messages a vehicle lacks.

use std::net::SocketAddr;

use mavlink::dialects::common::{
    MavCmd, MavMessage, MavModeFlag, MavResult, MavSeverity, COMMAND_ACK_DATA, MESSAGE_INTERVAL_DATA,
};

use super::{CachedCommand, CommandRequest, Endpoint, Outbound, To, VehicleView, COMMAND_CACHE_US};
use crate::autopilot::{FlightMode, Outcome};
use crate::telemetry::{IntervalRequest, Stream};

/// param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces arming / disarming (PX4, MAVLink).
const FORCE_ARM_DISARM_MAGIC: f32 = 21196.0;
const AUTOPILOT_VERSION_ID: u32 = 148;

#[derive(Debug, Clone, Copy)]
enum RequestedMessage {
    Id(u32),
    Interval(u32),
}

/// A command's result and, for a refusal a user should see, why.
#[derive(Debug, Clone, PartialEq)]
struct Answer {
    result: MavResult,
    reason: Option<String>,
}

impl From<MavResult> for Answer {
    fn from(result: MavResult) -> Self {
        Answer { result, reason: None }
    }
}

impl Answer {
    fn refused(result: MavResult, reason: String) -> Self {
        Answer { result, reason: Some(reason) }
    }
}

impl From<Outcome> for Answer {
    fn from(outcome: Outcome) -> Self {
        match outcome {
            Outcome::Accepted => MavResult::MAV_RESULT_ACCEPTED.into(),
            Outcome::TemporarilyRejected(refusal) => {
                Answer::refused(MavResult::MAV_RESULT_TEMPORARILY_REJECTED, refusal.to_string())
            }
        }
    }
}

fn can_send(id: u32) -> bool {
    id == AUTOPILOT_VERSION_ID || Stream::from_message_id(id).is_some()
}

/// A message id in a float parameter: finite, integral, within MAVLink 2's 24 bits.
fn message_id_param(x: f32) -> Option<u32> {
    (x.is_finite() && x >= 0.0 && x.fract() == 0.0 && x < 16_777_216.0).then_some(x as u32)
}

/// A byte in a float parameter: finite, integral, 0..=255.
fn byte_param(x: f32) -> Option<u8> {
    (x.is_finite() && (0.0..=255.0).contains(&x) && x.fract() == 0.0).then_some(x as u8)
}

impl Endpoint {
    pub(super) fn handle_command(
        &mut self,
        from: SocketAddr,
        requester: (u8, u8),
        request: CommandRequest,
        view: &VehicleView,
        out: &mut Vec<Outbound>,
    ) {
        self.commands_handled += 1;
        let params = request.params.map(f32::to_bits);
        let now_us = view.time_us;
        self.command_cache.retain(|c| now_us.saturating_sub(c.at_us) <= COMMAND_CACHE_US);
        let repeated = request.confirmation > 0
            && self
                .command_cache
                .iter()
                .any(|c| c.requester == requester && c.command == request.command && c.params == params);
        let (answer, follow_up) = if repeated {
            // Already executed and accepted: answer again, do not execute twice.
            (Answer::from(MavResult::MAV_RESULT_ACCEPTED), self.follow_up(&request))
        } else {
            let answer = self.execute(&request, view);
            if answer.result == MavResult::MAV_RESULT_ACCEPTED {
                self.command_cache.push(CachedCommand { requester, command: request.command, params, at_us: now_us });
                (answer, self.follow_up(&request))
            } else {
                (answer, None)
            }
        };
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: request.command,
            result: answer.result,
            progress: 0,
            result_param2: 0,
            target_system: requester.0,
            target_component: requester.1,
        });
        self.send(To::Peer(from), &ack, out);
        if let Some(reason) = answer.reason {
            tracing::info!(system_id = self.config.system_id, command = ?request.command, "{reason}");
            self.status_text(MavSeverity::MAV_SEVERITY_CRITICAL, &reason, out);
        }
        if let Some(message) = follow_up.and_then(|m| self.requested_message(m, view)) {
            self.send(To::Peer(from), &message, out);
        }
    }

    /// The message a command asks to be sent after its ACK (512, 520, 510).
    fn follow_up(&self, request: &CommandRequest) -> Option<RequestedMessage> {
        match request.command {
            MavCmd::MAV_CMD_REQUEST_MESSAGE => message_id_param(request.params[0]).map(RequestedMessage::Id),
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => Some(RequestedMessage::Id(AUTOPILOT_VERSION_ID)),
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => message_id_param(request.params[0]).map(RequestedMessage::Interval),
            _ => None,
        }
    }

    fn execute(&mut self, request: &CommandRequest, view: &VehicleView) -> Answer {
        let p = request.params;
        match request.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.arm_disarm(&p, view),
            MavCmd::MAV_CMD_DO_SET_MODE => self.set_mode(&p, view),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let Some(id) = message_id_param(p[0]) else {
                    return MavResult::MAV_RESULT_DENIED.into();
                };
                let Some(stream) = Stream::from_message_id(id) else {
                    return MavResult::MAV_RESULT_FAILED.into();
                };
                let Some(interval) = IntervalRequest::from_param(p[1]) else {
                    return MavResult::MAV_RESULT_DENIED.into();
                };
                self.schedule.set_interval(stream, interval, view.time_us);
                MavResult::MAV_RESULT_ACCEPTED.into()
            }
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => match message_id_param(p[0]) {
                Some(_) => MavResult::MAV_RESULT_ACCEPTED.into(),
                None => MavResult::MAV_RESULT_DENIED.into(),
            },
            MavCmd::MAV_CMD_REQUEST_MESSAGE => match message_id_param(p[0]) {
                // A target stream has nothing to send while disarmed (PX4: FAILED).
                Some(id) if can_send(id) && self.requested_message(RequestedMessage::Id(id), view).is_some() => {
                    MavResult::MAV_RESULT_ACCEPTED.into()
                }
                Some(_) => MavResult::MAV_RESULT_FAILED.into(),
                None => MavResult::MAV_RESULT_DENIED.into(),
            },
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => MavResult::MAV_RESULT_ACCEPTED.into(),
            // MAVSDK's `action.land()`; PX4 switches to Land here, whatever the position
            // parameters (land where it is).
            MavCmd::MAV_CMD_NAV_LAND => {
                self.autopilot.set_mode(FlightMode::Land, view.time_us, view.body, view.landed).into()
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED.into(),
        }
    }

    /// MAV_CMD_COMPONENT_ARM_DISARM: param1 is exactly 1 (arm) or 0 (disarm), anything else
    /// is not a request; param2 21196 forces.
    fn arm_disarm(&mut self, p: &[f32; 7], view: &VehicleView) -> Answer {
        let arm = if p[0] == 1.0 {
            true
        } else if p[0] == 0.0 {
            false
        } else {
            let reason = format!("Arming refused: param1 {} is neither 1 (arm) nor 0 (disarm)", p[0]);
            return Answer::refused(MavResult::MAV_RESULT_DENIED, reason);
        };
        let force = p[1] == FORCE_ARM_DISARM_MAGIC;
        self.autopilot.arm_disarm(arm, force, view.time_us, view.body, view.landed).into()
    }

    /// MAV_CMD_DO_SET_MODE: the custom-mode bit of param1 (tested, not compared: MAVSDK
    /// sends 129 when armed), PX4's main mode in param2 and sub mode in param3.
    fn set_mode(&mut self, p: &[f32; 7], view: &VehicleView) -> Answer {
        if !p[0].is_finite() || p[0] < 0.0 {
            return Answer::refused(MavResult::MAV_RESULT_DENIED, format!("Mode refused: base mode {}", p[0]));
        }
        if (p[0] as u32) & u32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits()) == 0 {
            let reason = format!("Mode refused: base mode {} lacks the custom-mode flag 1", p[0]);
            return Answer::refused(MavResult::MAV_RESULT_TEMPORARILY_REJECTED, reason);
        }
        let main = byte_param(p[1]);
        let sub = if p[2].is_nan() { None } else { byte_param(p[2]) };
        let (Some(main), true) = (main, p[2].is_nan() || sub.is_some()) else {
            let reason = format!("Mode refused: PX4 mode {}/{} is not a pair of bytes", p[1], p[2]);
            return Answer::refused(MavResult::MAV_RESULT_DENIED, reason);
        };
        match FlightMode::from_px4(main, sub) {
            Some(mode) => self.autopilot.set_mode(mode, view.time_us, view.body, view.landed).into(),
            None => {
                let sub = sub.map_or("-".to_owned(), |s| s.to_string());
                let reason = format!("Mode refused: PX4 mode {main}/{sub} not here (Hold 4/3, Land 4/6, Offboard 6)");
                Answer::refused(MavResult::MAV_RESULT_TEMPORARILY_REJECTED, reason)
            }
        }
    }

    fn requested_message(&self, request: RequestedMessage, view: &VehicleView) -> Option<MavMessage> {
        match request {
            RequestedMessage::Id(AUTOPILOT_VERSION_ID) => Some(self.autopilot_version()),
            RequestedMessage::Id(id) => Stream::from_message_id(id).and_then(|s| self.build(s, view)),
            RequestedMessage::Interval(id) => {
                let interval_us = match Stream::from_message_id(id) {
                    Some(stream) => self.schedule.interval_us(stream).map_or(-1, |us| us.min(i32::MAX as u64) as i32),
                    // MAVLink: 0 means the message is not available.
                    None => 0,
                };
                Some(MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA { interval_us, message_id: id as u16 }))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::codec::command_long;
    use crate::endpoint::testing::{at_rest, deliver, endpoint, texts};
    use crate::telemetry::TelemetryConfig;

    const NAN: f32 = f32::NAN;
    const OFFBOARD: [f32; 7] = [1.0, 6.0, NAN, NAN, NAN, NAN, NAN];

    #[test]
    fn every_refusal_says_why() {
        let ground = at_rest(Vector3::zeros());
        let air = at_rest(Vector3::new(0.0, 0.0, 3.0));
        let mut ep = endpoint(TelemetryConfig::default().with_state_rate_hz(0.0), ground);
        let said = |ep: &mut Endpoint, t_us: u64, body, command, params| {
            let mut out = Vec::new();
            deliver(ep, t_us, body, &command_long(1, command, params, 0), &mut out);
            texts(&out).concat()
        };
        let offboard = MavCmd::MAV_CMD_DO_SET_MODE;
        assert_eq!(said(&mut ep, 0, &ground, offboard, OFFBOARD), "Offboard refused: no setpoint stream");
        let setpoint = mavlink::dialects::common::SET_POSITION_TARGET_LOCAL_NED_DATA {
            type_mask: mavlink::dialects::common::PositionTargetTypemask::from_bits_retain(3576),
            target_system: 1,
            coordinate_frame: mavlink::dialects::common::MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        };
        let mut out = Vec::new();
        deliver(&mut ep, 100_000, &ground, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(setpoint), &mut out);
        assert_eq!(
            said(&mut ep, 520_000, &ground, offboard, OFFBOARD),
            "Offboard refused: setpoint stream 420 ms old, needs more than 1000 ms"
        );
        let arm = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
        assert_eq!(
            said(&mut ep, 600_000, &ground, arm, [0.5, NAN, NAN, NAN, NAN, NAN, NAN]),
            "Arming refused: param1 0.5 is neither 1 (arm) nor 0 (disarm)"
        );
        assert_eq!(said(&mut ep, 600_000, &ground, arm, [1.0, NAN, NAN, NAN, NAN, NAN, NAN]), "", "accepted");
        assert_eq!(
            said(&mut ep, 700_000, &air, arm, [0.0, NAN, NAN, NAN, NAN, NAN, NAN]),
            "Disarming refused: in the air (force with param2 21196)"
        );
        assert_eq!(
            said(&mut ep, 700_000, &air, offboard, [0.0, 6.0, NAN, NAN, NAN, NAN, NAN]),
            "Mode refused: base mode 0 lacks the custom-mode flag 1"
        );
        assert_eq!(
            said(&mut ep, 700_000, &air, offboard, [1.0, 4.0, 4.0, NAN, NAN, NAN, NAN]),
            "Mode refused: PX4 mode 4/4 not here (Hold 4/3, Land 4/6, Offboard 6)"
        );
        // Probing for messages the vehicle lacks is answered FAILED, without a STATUSTEXT.
        let request = MavCmd::MAV_CMD_REQUEST_MESSAGE;
        assert_eq!(said(&mut ep, 700_000, &air, request, [24.0, NAN, NAN, NAN, NAN, NAN, NAN]), "");
    }
}
