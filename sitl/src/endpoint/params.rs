//! The endpoint's side of MAVLink's parameter protocol: PARAM_REQUEST_LIST (every
//! PARAM_VALUE, a few per physics step), PARAM_REQUEST_READ (by id, or by index when
//! `param_index ≥ 0`), PARAM_SET (the value in effect afterwards, also when refused, with a
//! STATUSTEXT saying why). The table and its rules are [`crate::parameters`].
//!
//! This project's firmware answers an unknown id or index with PARAM_ERROR `DOES_NOT_EXIST`
//! and a PARAM_SET of the wrong type with the value in effect. The `px4` firmware answers as
//! PX4 1.14-1.16's `MavlinkParametersManager::handle_message` (`mavlink_parameters.cpp`) does,
//! with no PARAM_ERROR (PX4 `main` added it later): an unknown id read gets nothing, an unknown
//! index read the STATUSTEXT `[pm] unknown param ID: N`, a PARAM_SET of an unknown id
//! `[pm] unknown param: ID` and one of the wrong type `[pm] param types mismatch param: ID`,
//! without a PARAM_VALUE. PARAM_VALUE carries `param_count` and `param_index`. No `_HASH_CHECK`
//! is sent (it only lets QGroundControl skip a download it can do anyway).

use std::net::SocketAddr;

use mavlink::dialects::common::{
    MavMessage, MavParamError, MavSeverity, PARAM_ERROR_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA, PARAM_VALUE_DATA,
};

use super::{Endpoint, Outbound, To};
use crate::autopilot::OffboardLossAction;
use crate::parameters::{self, Effect, Refusal};
use crate::px4::Firmware;

/// PARAM_VALUEs of a PARAM_REQUEST_LIST sent per physics step: a 1 kHz world sends the 21 in
/// 6 ms, and the datagrams never pile up in the socket buffer beside 1 kHz telemetry (PX4 sends
/// up to 20 per pass of its MAVLink loop over UDP, 3 over a radio).
pub const PARAMS_PER_STEP: usize = 4;

/// A PARAM_REQUEST_LIST being answered.
#[derive(Debug, Clone, Copy)]
pub(super) struct Listing {
    to: SocketAddr,
    next: usize,
}

impl Endpoint {
    /// PARAM_REQUEST_LIST: (re)start the listing for the requester; a repeated request starts
    /// it over, as PX4 does.
    pub(super) fn request_param_list(&mut self, from: SocketAddr) {
        match self.param_listings.iter_mut().find(|l| l.to == from) {
            Some(listing) => listing.next = 0,
            None => {
                if self.param_listings.len() >= super::MAX_PEERS {
                    self.param_listings.remove(0);
                }
                self.param_listings.push(Listing { to: from, next: 0 });
            }
        }
    }

    /// Sends up to `budget` PARAM_VALUEs of the listings under way.
    pub(super) fn send_param_listings(&mut self, mut budget: usize, out: &mut Vec<Outbound>) {
        while budget > 0 && !self.param_listings.is_empty() {
            let listing = &mut self.param_listings[0];
            let (to, index) = (listing.to, listing.next);
            listing.next += 1;
            if listing.next >= self.parameters.count() {
                self.param_listings.remove(0);
            }
            self.send_param_value(To::Peer(to), index, out);
            budget -= 1;
        }
    }

    /// PARAM_REQUEST_READ: by index when `param_index ≥ 0`, else by id.
    pub(super) fn read_param(
        &mut self,
        from: SocketAddr,
        requester: (u8, u8),
        request: &PARAM_REQUEST_READ_DATA,
        out: &mut Vec<Outbound>,
    ) {
        let index = if request.param_index >= 0 {
            Some(request.param_index as usize).filter(|i| *i < self.parameters.count())
        } else {
            self.parameters.index_of(&request.param_id)
        };
        match (index, self.config.autopilot.firmware) {
            (Some(index), _) => self.send_param_value(To::Peer(from), index, out),
            (None, Firmware::Formation) => {
                self.send_param_error(from, requester, request.param_id.into(), request.param_index, out)
            }
            (None, Firmware::Px4) if request.param_index >= 0 => {
                let text = format!("[pm] unknown param ID: {}", request.param_index);
                self.status_text(MavSeverity::MAV_SEVERITY_INFO, &text, out);
            }
            (None, Firmware::Px4) => {}
        }
    }

    /// PARAM_SET: applies it when allowed; answers with the value in effect either way.
    pub(super) fn set_param(
        &mut self,
        from: SocketAddr,
        requester: (u8, u8),
        request: &PARAM_SET_DATA,
        out: &mut Vec<Outbound>,
    ) {
        let raw_id: [u8; parameters::PARAM_ID_LEN] = request.param_id.into();
        let px4 = self.config.autopilot.firmware == Firmware::Px4;
        let Some(index) = self.parameters.index_of(&raw_id) else {
            let id = String::from_utf8_lossy(parameters::id_bytes(&raw_id)).into_owned();
            if px4 {
                self.status_text(MavSeverity::MAV_SEVERITY_INFO, &format!("[pm] unknown param: {id}"), out);
            } else {
                self.send_param_error(from, requester, raw_id, -1, out);
                self.refuse(&Refusal::Unknown { id }, out);
            }
            return;
        };
        let decoded = self.parameters.decode_set(index, request.param_value, request.param_type);
        if let (true, Err(Refusal::TypeMismatch { id, .. })) = (px4, &decoded) {
            let text = format!("[pm] param types mismatch param: {id}");
            self.status_text(MavSeverity::MAV_SEVERITY_INFO, &text, out);
            return;
        }
        let result = decoded.and_then(|value| self.apply_param(index, value));
        match result {
            Ok(()) => {
                tracing::info!(system_id = self.config.system_id, id = self.parameters.id(index), "parameter set");
                // Every client sees the change (MAVLink's parameter protocol broadcasts it).
                self.send_param_value(To::AllPeers, index, out);
            }
            Err(refusal) => {
                self.send_param_value(To::Peer(from), index, out);
                self.refuse(&refusal, out);
            }
        }
    }

    /// Sets parameter `index` to `value` by PARAM_SET's rules and applies what it changes.
    fn apply_param(&mut self, index: usize, value: parameters::Value) -> Result<(), Refusal> {
        match self.parameters.set(index, value, self.autopilot.armed())? {
            Effect::Gains | Effect::FilterPeriod(_) => {}
            Effect::OffboardLossTimeout(s) => self.autopilot.set_offboard_loss_timeout_s(s),
            Effect::OffboardLossAction(action) => {
                self.autopilot.set_offboard_loss_action(OffboardLossAction::from_px4(action))
            }
        }
        Ok(())
    }

    /// A parameter set before the vehicle talks to anyone, as PX4's startup script or its shell
    /// (`param set NAME VALUE`) sets it, by PARAM_SET's rules: `text` is read as the
    /// parameter's type.
    pub fn set_startup_param(&mut self, id: &str, text: &str) -> Result<(), Refusal> {
        let (index, value) = self.parameters.startup_value(id, text)?;
        if let (Effect::FilterPeriod(period_us), Some(ekf)) =
            (self.parameters.set(index, value, false)?, &mut self.px4_ekf)
        {
            // Read at boot, as PX4's EKF2 reads it; a period below the physics step gives an
            // update every step.
            *ekf = crate::px4::ekf::EkfOutput::new(u64::try_from(period_us).unwrap_or(1));
            return Ok(());
        }
        self.apply_param(index, value)
    }

    fn refuse(&mut self, refusal: &Refusal, out: &mut Vec<Outbound>) {
        tracing::warn!(system_id = self.config.system_id, "parameter refused: {refusal}");
        self.status_text(MavSeverity::MAV_SEVERITY_WARNING, &refusal.to_string(), out);
    }

    fn send_param_value(&mut self, to: To, index: usize, out: &mut Vec<Outbound>) {
        let (Some(id), Some(value)) = (self.parameters.id(index), self.parameters.value(index)) else {
            return;
        };
        let (param_value, param_type) = value.to_wire();
        let message = MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value,
            param_count: self.parameters.count() as u16,
            param_index: index as u16,
            param_id: parameters::encode_id(id).into(),
            param_type,
        });
        self.send(to, &message, out);
    }

    fn send_param_error(
        &mut self,
        from: SocketAddr,
        requester: (u8, u8),
        param_id: [u8; parameters::PARAM_ID_LEN],
        param_index: i16,
        out: &mut Vec<Outbound>,
    ) {
        let message = MavMessage::PARAM_ERROR(PARAM_ERROR_DATA {
            param_index,
            target_system: requester.0,
            target_component: requester.1,
            param_id: param_id.into(),
            error: MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
        });
        self.send(To::Peer(from), &message, out);
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::common::{MavParamType, PARAM_REQUEST_LIST_DATA};
    use nalgebra::Vector3;

    use super::*;
    use crate::airframe::ROTOR_COUNT;
    use crate::endpoint::testing::{at_rest, decoded, deliver, endpoint as endpoint_with, texts};
    use crate::endpoint::VehicleView;
    use crate::telemetry::TelemetryConfig;

    fn endpoint() -> Endpoint {
        // State streams off: only the answers come out.
        endpoint_with(TelemetryConfig::default().with_state_rate_hz(0.0), at_rest(Vector3::zeros()))
    }

    fn handle(ep: &mut Endpoint, message: MavMessage, out: &mut Vec<Outbound>) {
        deliver(ep, 0, &at_rest(Vector3::zeros()), &message, out);
    }

    fn messages(out: &[Outbound]) -> Vec<MavMessage> {
        decoded(out)
    }

    fn values(out: &[Outbound]) -> Vec<PARAM_VALUE_DATA> {
        messages(out)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::PARAM_VALUE(v) => Some(v),
                _ => None,
            })
            .collect()
    }

    fn set(id: &str, value: f32, param_type: MavParamType) -> MavMessage {
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: parameters::encode_id(id).into(),
            param_type,
        })
    }

    fn read(id: &str, param_index: i16) -> MavMessage {
        MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index,
            target_system: 1,
            target_component: 1,
            param_id: parameters::encode_id(id).into(),
        })
    }

    #[test]
    fn a_listing_goes_out_a_few_per_step_each_parameter_once() {
        let mut ep = endpoint();
        let mut out = Vec::new();
        let list = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA { target_system: 1, target_component: 1 });
        handle(&mut ep, list, &mut out);
        assert!(values(&out).is_empty(), "paced: nothing before the first step");
        let body = at_rest(Vector3::zeros());
        let failed = [false; ROTOR_COUNT];
        let mut per_step = Vec::new();
        let mut all = Vec::new();
        for step in 0..10u64 {
            let view = VehicleView { time_us: step * 1000, body: &body, landed: true, rotor_failed: &failed };
            let mut step_out = Vec::new();
            ep.telemetry(&view, &mut step_out);
            let got = values(&step_out);
            per_step.push(got.len());
            all.extend(got);
        }
        assert_eq!(per_step, vec![4, 4, 4, 4, 4, 1, 0, 0, 0, 0]);
        let indices: Vec<u16> = all.iter().map(|v| v.param_index).collect();
        assert_eq!(indices, (0..parameters::COUNT as u16).collect::<Vec<_>>());
        assert!(all.iter().all(|v| usize::from(v.param_count) == parameters::COUNT));
        assert_eq!(all[0].param_id.to_str(), Ok("FMT_K1_X"));
        let proto = all.iter().find(|v| v.param_id.to_str() == Ok("FMT_PROTO")).unwrap();
        assert_eq!(proto.param_type, MavParamType::MAV_PARAM_TYPE_INT32);
        assert_eq!(proto.param_value.to_bits(), 1);
    }

    #[test]
    fn reads_by_id_and_by_index_and_unknown_ones_get_param_error() {
        let mut ep = endpoint();
        let mut out = Vec::new();
        handle(&mut ep, read("FMT_MASS", -1), &mut out);
        // The index wins over the id when it is ≥ 0 (MAVLink's PARAM_REQUEST_READ).
        handle(&mut ep, read("FMT_MASS", 19), &mut out);
        handle(&mut ep, read("NO_SUCH", -1), &mut out);
        handle(&mut ep, read("", 21), &mut out);
        let got = values(&out);
        assert_eq!(got.len(), 2);
        assert_eq!((got[0].param_id.to_str(), got[0].param_index, got[0].param_value), (Ok("FMT_MASS"), 12, 1.0));
        assert_eq!((got[1].param_id.to_str(), got[1].param_index), (Ok("COM_OF_LOSS_T"), 19));
        let errors: Vec<_> = messages(&out)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::PARAM_ERROR(e) => Some((e.param_index, e.error, e.target_system)),
                _ => None,
            })
            .collect();
        assert_eq!(
            errors,
            vec![
                (-1, MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST, 245),
                (21, MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST, 245)
            ]
        );
    }

    #[test]
    fn a_set_is_answered_with_the_value_in_effect_and_a_refusal_says_why() {
        let mut ep = endpoint();
        let mut out = Vec::new();
        handle(&mut ep, set("FMT_K1_Z", 4.0, MavParamType::MAV_PARAM_TYPE_REAL32), &mut out);
        assert_eq!(values(&out)[0].param_value, 4.0);
        assert_eq!(ep.pd_gains().k1.z, 4.0);
        assert!(texts(&out).is_empty());
        // Armed: refused, the old value comes back, a STATUSTEXT says why.
        ep.autopilot_mut().arm_disarm(true, false, 0, &at_rest(Vector3::zeros()), true);
        out.clear();
        handle(&mut ep, set("FMT_K1_Z", 7.0, MavParamType::MAV_PARAM_TYPE_REAL32), &mut out);
        assert_eq!(values(&out)[0].param_value, 4.0);
        assert_eq!(ep.pd_gains().k1.z, 4.0);
        assert_eq!(texts(&out), vec!["FMT_K1_Z: gains are set only while disarmed"]);
        // The timeout may be set armed, and acts on the autopilot.
        out.clear();
        handle(&mut ep, set("COM_OF_LOSS_T", 0.5, MavParamType::MAV_PARAM_TYPE_REAL32), &mut out);
        assert_eq!(values(&out)[0].param_value, 0.5);
        assert_eq!(ep.autopilot().config().offboard_loss_timeout_s, 0.5);
        // Read-only, with a long reason: chunked STATUSTEXT.
        out.clear();
        handle(&mut ep, set("FMT_ROT_FMAX", 8.0, MavParamType::MAV_PARAM_TYPE_REAL32), &mut out);
        assert_eq!(values(&out)[0].param_value, 6.0);
        let chunks: Vec<(u16, u8)> = messages(&out)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => Some((t.id, t.chunk_seq)),
                _ => None,
            })
            .collect();
        assert_eq!(chunks, vec![(1, 0), (1, 1)]);
        assert_eq!(texts(&out).concat(), "FMT_ROT_FMAX is read-only: a physical property of the airframe");
        // Unknown: STATUSTEXT and PARAM_ERROR, no value.
        out.clear();
        handle(&mut ep, set("FMT_K5_X", 1.0, MavParamType::MAV_PARAM_TYPE_REAL32), &mut out);
        assert!(values(&out).is_empty());
        assert_eq!(texts(&out), vec!["PARAM_SET FMT_K5_X: no such parameter"]);
        assert!(messages(&out).iter().any(|m| matches!(m, MavMessage::PARAM_ERROR(_))));
    }
}
