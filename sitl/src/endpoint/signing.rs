//! The endpoint's MAVLink 2 signing ([`crate::signing`]): received frames are admitted or
//! dropped (and counted by reason) as they arrive, before anything else sees them; the
//! frames it sends are sealed just before they leave; SETUP_SIGNING sets or clears the key,
//! refused while armed as PX4 refuses signing key changes while armed (PX4 user guide,
//! "MAVLink Message Signing": "Signing key changes (enable, disable, or rotate) are rejected
//! while the vehicle is armed").
//!
//! With a key every frame must be signed, HEARTBEAT included (PX4 takes unsigned HEARTBEAT
//! and RADIO_STATUS, `mavlink_sign_control.cpp`); an unsigned client therefore never becomes
//! a peer of a signing vehicle and gets nothing from it but what goes to the configured peer.

use mavlink::dialects::common::{MavSeverity, SETUP_SIGNING_DATA};

use super::{Endpoint, Outbound};
use crate::codec::{Datagram, Frame};

impl Endpoint {
    /// Gives the vehicle a signing key (`None`: none), as a key provisioned before boot.
    pub fn set_signing_key(&mut self, key: Option<[u8; 32]>) {
        self.signing = crate::signing::Signing::new(key);
    }

    /// True when the vehicle has a signing key.
    pub fn signing_active(&self) -> bool {
        self.signing.active()
    }

    /// Drops (and counts, by reason) every frame of `datagram` that the vehicle's signing does
    /// not admit at signing time `now` (10 µs units since 2015): a dropped frame reaches
    /// neither the lockstep barrier nor the peer list nor the autopilot.
    pub fn authenticate(&mut self, datagram: &mut Datagram, now: u64) {
        if !self.signing.active() {
            return;
        }
        let (signing, counters) = (&mut self.signing, &mut self.counters);
        datagram.frames.retain(|frame: &Frame| match signing.admit(frame.wire(), now) {
            Ok(()) => true,
            Err(reason) => {
                counters.frames += 1;
                counters.count(reason);
                false
            }
        });
    }

    /// Signs every frame of `out` when the vehicle has a key, as sent at signing time `now`.
    pub fn seal(&mut self, out: &mut [Outbound], now: u64) {
        for outbound in out {
            self.signing.seal(&mut outbound.frame, now);
        }
    }

    /// SETUP_SIGNING addressed to this vehicle: refused while armed (a STATUSTEXT says so);
    /// otherwise the key is set, or cleared by an all-zero key and timestamp. Its answer, a
    /// STATUSTEXT, is the first frame signed with the new key. Neither says the key.
    pub(super) fn setup_signing(&mut self, data: &SETUP_SIGNING_DATA, out: &mut Vec<Outbound>) {
        let system_id = self.config.system_id;
        if self.autopilot.armed() {
            tracing::warn!(system_id, "SETUP_SIGNING refused: armed");
            let text = "SETUP_SIGNING refused: disarm first";
            self.status_text(MavSeverity::MAV_SEVERITY_WARNING, text, out);
            return;
        }
        self.signing.provision(data.secret_key, data.initial_timestamp);
        let text = if self.signing.active() { "Signing key set: signed frames only" } else { "Signing disabled" };
        tracing::info!(system_id, "{text}");
        self.status_text(MavSeverity::MAV_SEVERITY_INFO, text, out);
    }
}
