//! The endpoint's side of MAVLink's mission protocol, for ground stations that read or clear
//! the mission on connecting (QGroundControl, MAVProxy's `wp list`): this vehicle flies Offboard
//! only and stores no mission items, so it has an empty mission of every type.
//!
//! Answers follow PX4's `mavlink_mission.cpp` with a capacity of zero items:
//! - MISSION_REQUEST_LIST: MISSION_COUNT 0 of the requested type.
//! - MISSION_COUNT 0 (a client clearing by upload) and MISSION_CLEAR_ALL: MISSION_ACK ACCEPTED.
//! - MISSION_COUNT > 0: MISSION_ACK NO_SPACE, PX4's answer to a count beyond its capacity
//!   (checked before the type), with a STATUSTEXT saying why.
//! - MISSION_ITEM(_INT) outside a transfer: MISSION_ACK ERROR, as PX4 ("No transfer").
//! - MISSION_REQUEST(_INT) outside a transfer: ignored, as PX4.

use std::net::SocketAddr;

use mavlink::dialects::common::{MavMessage, MavMissionResult, MavSeverity, MISSION_ACK_DATA, MISSION_COUNT_DATA};

use super::{Endpoint, Outbound, To};

impl Endpoint {
    /// Answers a mission-protocol message; false if `message` is not one.
    pub(super) fn handle_mission(
        &mut self,
        from: SocketAddr,
        requester: (u8, u8),
        message: &MavMessage,
        out: &mut Vec<Outbound>,
    ) -> bool {
        let ack = |mission_type, result| (mission_type, result);
        let (mission_type, result) = match message {
            MavMessage::MISSION_REQUEST_LIST(request) => {
                let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: 0,
                    target_system: requester.0,
                    target_component: requester.1,
                    mission_type: request.mission_type,
                    opaque_id: 0,
                });
                self.send(To::Peer(from), &count, out);
                return true;
            }
            MavMessage::MISSION_COUNT(c) if c.count == 0 => ack(c.mission_type, MavMissionResult::MAV_MISSION_ACCEPTED),
            MavMessage::MISSION_COUNT(c) => {
                let text = format!("Mission of {} items refused: this vehicle stores none, it flies Offboard", c.count);
                self.status_text(MavSeverity::MAV_SEVERITY_WARNING, &text, out);
                ack(c.mission_type, MavMissionResult::MAV_MISSION_NO_SPACE)
            }
            MavMessage::MISSION_CLEAR_ALL(c) => ack(c.mission_type, MavMissionResult::MAV_MISSION_ACCEPTED),
            MavMessage::MISSION_ITEM_INT(item) => ack(item.mission_type, MavMissionResult::MAV_MISSION_ERROR),
            MavMessage::MISSION_ITEM(item) => ack(item.mission_type, MavMissionResult::MAV_MISSION_ERROR),
            MavMessage::MISSION_REQUEST_INT(_) | MavMessage::MISSION_REQUEST(_) => return true,
            _ => return false,
        };
        let ack = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: requester.0,
            target_component: requester.1,
            mavtype: result,
            mission_type,
            opaque_id: 0,
        });
        self.send(To::Peer(from), &ack, out);
        true
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::common::{
        MavMissionType, MISSION_CLEAR_ALL_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA,
        MISSION_REQUEST_LIST_DATA,
    };
    use nalgebra::Vector3;

    use super::*;
    use crate::endpoint::testing::{at_rest, decoded, deliver, endpoint, texts};
    use crate::telemetry::TelemetryConfig;

    fn answers(message: MavMessage) -> (Vec<MavMessage>, Vec<String>) {
        let body = at_rest(Vector3::zeros());
        let mut ep = endpoint(TelemetryConfig::default(), body);
        let mut out = Vec::new();
        deliver(&mut ep, 0, &body, &message, &mut out);
        (decoded(&out).into_iter().filter(|m| !matches!(m, MavMessage::STATUSTEXT(_))).collect(), texts(&out))
    }

    fn ack_of(message: MavMessage) -> (MavMissionResult, MavMissionType, Vec<String>) {
        let (answers, texts) = answers(message);
        match answers.as_slice() {
            [MavMessage::MISSION_ACK(a)] => {
                assert_eq!((a.target_system, a.target_component), (245, 191), "to the requester");
                (a.mavtype, a.mission_type, texts)
            }
            other => panic!("one MISSION_ACK expected, got {other:?}"),
        }
    }

    #[test]
    fn the_mission_is_empty_of_every_type() {
        for mission_type in [MavMissionType::MAV_MISSION_TYPE_MISSION, MavMissionType::MAV_MISSION_TYPE_FENCE] {
            let (answers, _) = answers(MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type,
            }));
            match answers.as_slice() {
                [MavMessage::MISSION_COUNT(c)] => {
                    assert_eq!((c.count, c.mission_type, c.target_system), (0, mission_type, 245))
                }
                other => panic!("one MISSION_COUNT expected, got {other:?}"),
            }
        }
    }

    #[test]
    fn uploads_are_refused_unless_empty_and_clearing_is_accepted() {
        let count = |count| {
            MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count,
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_RALLY,
                opaque_id: 0,
            })
        };
        let rally = MavMissionType::MAV_MISSION_TYPE_RALLY;
        assert_eq!(ack_of(count(0)), (MavMissionResult::MAV_MISSION_ACCEPTED, rally, vec![]));
        let (result, mission_type, texts) = ack_of(count(3));
        assert_eq!((result, mission_type), (MavMissionResult::MAV_MISSION_NO_SPACE, rally));
        assert_eq!(texts.concat(), "Mission of 3 items refused: this vehicle stores none, it flies Offboard");
        let clear = MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_ALL,
        });
        assert_eq!(ack_of(clear).0, MavMissionResult::MAV_MISSION_ACCEPTED);
        let item = MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        assert_eq!(ack_of(item).0, MavMissionResult::MAV_MISSION_ERROR);
        let request = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        assert_eq!(answers(request), (vec![], vec![]), "no transfer: ignored, as PX4");
    }
}
