//! The vehicle's MAVLink 2 signing (mavlink.io, "Message Signing"), as a PX4 autopilot with a
//! provisioned key does it: with a key, every frame it sends is signed, and every frame it
//! receives must be signed with that key, fresh, and in order, or it is dropped and counted
//! by reason; without a key nothing is signed or checked. SETUP_SIGNING sets or clears the
//! key ([`Signing::provision`]; the endpoint refuses it while armed).
//!
//! Pure: the signing clock (10 µs units since 2015-01-01 UTC, [`signing_time`]) is passed in by
//! the world, which reads the wall clock for it, as the spec asks. Nothing here reaches the
//! simulation: a signature's timestamp only decides whether a frame is taken, and no
//! simulated quantity depends on it, so lockstep runs stay bit-identical with signing on.
//! The SHA-256 is the `mavlink` crate's (`MAVLinkV2MessageRaw::calculate_signature`).

use mavlink::dialects::common::MavMessage;
use mavlink::{calculate_crc, MAVLinkV2MessageRaw, Message};

use crate::codec::{DropReason, Wire};

/// Seconds from the UNIX epoch to 2015-01-01 00:00 UTC, where signing time starts.
const SIGNING_EPOCH_S: u64 = 1_420_070_400;
/// The spec's limit on a new stream's first timestamp: one minute from the vehicle's clock,
/// in 10 µs units.
pub const NEW_STREAM_WINDOW: u64 = 6_000_000;
/// Streams remembered; a new one beyond them takes the place of the quietest.
pub const STREAM_CAPACITY: usize = 16;
/// The signed flag of a MAVLink 2 frame's incompatibility flags.
const SIGNED_FLAG: u8 = 0x01;
/// Where MAVLink 2's header ends and its payload begins.
const PAYLOAD_START: usize = 10;

/// Signing time of UNIX time `unix_us`: 10 µs units since 2015 (0 before).
pub fn signing_time(unix_us: u64) -> u64 {
    unix_us.saturating_sub(SIGNING_EPOCH_S * 1_000_000) / 10
}

/// The link id of everything a vehicle signs: each vehicle has one MAVLink link (its socket),
/// and its frames are told apart from other vehicles' by their system id.
pub const LINK_ID: u8 = 0;

/// One (link id, system, component) stream the vehicle has accepted signed frames from.
#[derive(Debug, Clone, Copy)]
struct Heard {
    link: u8,
    system: u8,
    component: u8,
    /// Its newest accepted timestamp.
    newest: u64,
}

/// A vehicle's signing state: its key, the timestamp of the last frame it signed, and the
/// streams it has heard.
#[derive(Debug, Clone, Default)]
pub struct Signing {
    key: Option<[u8; 32]>,
    last_stamp: u64,
    heard: Vec<Heard>,
}

impl Signing {
    /// Signing with `key` from the start (`None`: off until SETUP_SIGNING sets one).
    pub fn new(key: Option<[u8; 32]>) -> Signing {
        Signing { key, last_stamp: 0, heard: Vec::new() }
    }

    /// True when the vehicle has a key (signs, and requires signed frames).
    pub fn active(&self) -> bool {
        self.key.is_some()
    }

    /// SETUP_SIGNING's effect: an all-zero key with a zero timestamp clears the key (the
    /// message's own definition); anything else becomes the key, and the next timestamp is
    /// at least `initial_timestamp`. The streams heard are forgotten with the old key.
    pub fn provision(&mut self, secret_key: [u8; 32], initial_timestamp: u64) {
        self.heard.clear();
        if initial_timestamp == 0 && secret_key.iter().all(|&b| b == 0) {
            self.key = None;
            return;
        }
        self.key = Some(secret_key);
        self.last_stamp = self.last_stamp.max(initial_timestamp.saturating_sub(1));
    }

    /// Whether a received frame framed as `wire` may be used, at signing time `now`; `Err`
    /// names why not. Without a key everything passes.
    pub fn admit(&mut self, wire: &Wire, now: u64) -> Result<(), DropReason> {
        let Some(key) = self.key else {
            return Ok(());
        };
        let frame = match wire {
            Wire::V1 => return Err(DropReason::Mavlink1),
            Wire::Unsigned => return Err(DropReason::Unsigned),
            Wire::Signed(frame) => frame,
        };
        let mut computed = [0u8; 6];
        frame.calculate_signature(&key, &mut computed);
        if frame.signature_value() != computed {
            return Err(DropReason::BadSignature);
        }
        let (link, system, component) = (frame.signature_link_id(), frame.system_id() as u8, frame.component_id());
        let stamp = frame.signature_timestamp();
        match self.heard.iter_mut().find(|h| (h.link, h.system, h.component) == (link, system, component)) {
            Some(stream) if stamp > stream.newest => stream.newest = stamp,
            Some(_) => return Err(DropReason::Replayed),
            None if stamp.abs_diff(now) > NEW_STREAM_WINDOW => return Err(DropReason::OutsideWindow),
            None => self.remember(Heard { link, system, component, newest: stamp }),
        }
        Ok(())
    }

    /// Adds a stream, in place of the one with the oldest timestamp when full.
    fn remember(&mut self, stream: Heard) {
        if self.heard.len() >= STREAM_CAPACITY {
            if let Some(quietest) = self.heard.iter().enumerate().min_by_key(|(_, h)| h.newest).map(|(k, _)| k) {
                self.heard.swap_remove(quietest);
            }
        }
        self.heard.push(stream);
    }

    /// Signs `frame` (an unsigned MAVLink 2 frame as the codec encodes it) when the vehicle
    /// has a key, as sent at signing time `now`: the signed flag and the checksum over it,
    /// the link id, a timestamp after the last one and not before `now`, the signature.
    pub fn seal(&mut self, frame: &mut MAVLinkV2MessageRaw, now: u64) {
        let Some(key) = self.key else {
            return;
        };
        let stamp = (self.last_stamp + 1).max(now);
        self.last_stamp = stamp;
        *frame.incompatibility_flags_mut() |= SIGNED_FLAG;
        let crc_end = PAYLOAD_START + usize::from(frame.payload_length());
        let crc = calculate_crc(&frame.as_slice()[1..crc_end], MavMessage::extra_crc(frame.message_id()));
        frame.as_mut_slice()[crc_end..crc_end + 2].copy_from_slice(&crc.to_le_bytes());
        *frame.signature_link_id_mut() = LINK_ID;
        frame.signature_timestamp_bytes_mut().copy_from_slice(&stamp.to_le_bytes()[..6]);
        let mut signature = [0u8; 6];
        frame.calculate_signature(&key, &mut signature);
        frame.signature_value_mut().copy_from_slice(&signature);
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::common::HEARTBEAT_DATA;

    use super::*;
    use crate::codec::{decode_datagram, encode, Frame};

    const KEY: [u8; 32] = [0x5a; 32];
    const NOW: u64 = 310_000_000_000;

    /// A heartbeat from `system` sealed by `signing` at `now`, as received.
    fn received(signing: &mut Signing, system: u8, now: u64) -> Wire {
        let mut frame = encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()), system, 1, 0);
        signing.seal(&mut frame, now);
        let datagram = decode_datagram(frame.raw_bytes());
        assert!(datagram.drops.is_empty(), "{:?}", datagram.drops);
        match &datagram.frames[0] {
            Frame::Message { wire, .. } => wire.clone(),
            Frame::UnknownCommand { .. } => unreachable!(),
        }
    }

    #[test]
    fn sealed_frames_decode_and_are_admitted_in_order_only() {
        let mut sender = Signing::new(Some(KEY));
        let mut vehicle = Signing::new(Some(KEY));
        let first = received(&mut sender, 245, NOW);
        let Wire::Signed(frame) = &first else { panic!("not signed: {first:?}") };
        assert_eq!((frame.signature_link_id(), frame.signature_timestamp()), (LINK_ID, NOW));
        assert_eq!(vehicle.admit(&first, NOW), Ok(()));
        assert_eq!(vehicle.admit(&first, NOW), Err(DropReason::Replayed));
        // Two frames in the same 10 µs get consecutive timestamps.
        let second = received(&mut sender, 245, NOW);
        assert_eq!(vehicle.admit(&second, NOW), Ok(()));
    }

    #[test]
    fn without_the_key_nothing_unsigned_or_forged_passes() {
        let mut vehicle = Signing::new(Some(KEY));
        assert_eq!(vehicle.admit(&Wire::Unsigned, NOW), Err(DropReason::Unsigned));
        assert_eq!(vehicle.admit(&Wire::V1, NOW), Err(DropReason::Mavlink1));
        let forged = received(&mut Signing::new(Some([1; 32])), 245, NOW);
        assert_eq!(vehicle.admit(&forged, NOW), Err(DropReason::BadSignature));
        let stale = received(&mut Signing::new(Some(KEY)), 245, NOW - NEW_STREAM_WINDOW - 1);
        assert_eq!(vehicle.admit(&stale, NOW), Err(DropReason::OutsideWindow));
        // A vehicle without a key takes everything.
        let mut open = Signing::new(None);
        assert_eq!(open.admit(&Wire::Unsigned, NOW), Ok(()));
        assert_eq!(open.admit(&forged, NOW), Ok(()));
    }

    #[test]
    fn setup_signing_sets_and_clears_the_key() {
        let mut vehicle = Signing::new(None);
        vehicle.provision(KEY, NOW + 500);
        assert!(vehicle.active());
        let mut frame = encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()), 1, 1, 0);
        vehicle.seal(&mut frame, NOW);
        assert_eq!(frame.signature_timestamp(), NOW + 500, "not before the initial timestamp");
        vehicle.provision([0; 32], 0);
        assert!(!vehicle.active());
        let mut unsigned = encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()), 1, 1, 0);
        vehicle.seal(&mut unsigned, NOW);
        assert_eq!(unsigned.incompatibility_flags(), 0);
        assert_eq!(signing_time(SIGNING_EPOCH_S * 1_000_000 + 20), 2);
    }

    #[test]
    fn the_quietest_stream_makes_room() {
        let mut vehicle = Signing::new(Some(KEY));
        for system in 0..=STREAM_CAPACITY as u8 {
            let wire = received(&mut Signing::new(Some(KEY)), 100 + system, NOW + u64::from(system));
            assert_eq!(vehicle.admit(&wire, NOW), Ok(()));
        }
        assert_eq!(vehicle.heard.len(), STREAM_CAPACITY);
        assert!(vehicle.heard.iter().all(|h| h.system != 100), "the oldest was forgotten");
    }
}
