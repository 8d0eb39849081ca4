//! MAVLink 2 message signing on the companion's links (mavlink.io, "Message Signing"): the
//! [`Signer`] of each link stamps and signs every frame the companion sends on it, and the
//! [`Verifier`] of each link checks every frame it receives, counting what it drops by reason
//! in [`SigningCounters`] (`links.json`).
//!
//! Timestamps are the spec's: 10 µs units since 2015-01-01 00:00 UTC (`timestamp`), passed
//! in by the caller, so everything here is a function of its arguments. Each link has its own
//! signer, with its own link id (the vehicle's system id) and its own timestamp, which
//! strictly increases and never falls behind the clock: a link sending a tick's two setpoints
//! runs ahead of the clock by at most one unit (10 µs) at the instant it sends them and is
//! back on the clock by the next tick, where one timestamp shared by a whole fleet would run
//! ahead by `2 × vehicles − 100` units a millisecond at 1 kHz and leave the receivers' 60 s
//! window within seconds.
//!
//! The signature itself (SHA-256 of key, frame and signature header, first 48 bits) is the
//! `mavlink` crate's `MAVLinkV2MessageRaw::calculate_signature`.

use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw};
use serde::Serialize;

use crate::keyfile::{self, KeyFileError, SigningKey};
use crate::mission::SigningSpec;

/// 2015-01-01 00:00 UTC, the signing epoch, in UNIX µs.
pub(crate) const EPOCH_UNIX_US: u64 = 1_420_070_400 * 1_000_000;
/// The spec's window: a new stream's first timestamp may be at most this far (1 minute, in
/// 10 µs units) from the receiver's clock.
pub(crate) const WINDOW: u64 = 60 * 100_000;
/// Streams a verifier remembers; a new one beyond them replaces the stream heard from least
/// recently. A link carries one vehicle's components, a handful at most.
pub(crate) const MAX_STREAMS: usize = 8;
/// The incompatibility flag of a signed MAVLink 2 frame.
const IFLAG_SIGNED: u8 = 0x01;
/// Bytes of the 48-bit timestamp.
const TIMESTAMP_BYTES: usize = 6;

/// The signing timestamp of UNIX time `unix_us` (0 before 2015).
pub(crate) fn timestamp(unix_us: u64) -> u64 {
    unix_us.saturating_sub(EPOCH_UNIX_US) / 10
}

/// How one link signs and verifies: the key, and whether unsigned traffic is dropped.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkSigning {
    /// The key of the link (the vehicle's, or the formation's).
    pub key: SigningKey,
    /// `signing.require`: drop everything that is not correctly signed with `key`.
    pub require: bool,
}

/// Each vehicle's [`LinkSigning`] of a mission, in mission order, its key read from its key
/// file (refused when group or others can access it, or when it does not hold one key).
pub(crate) fn for_mission(spec: &SigningSpec) -> Result<Vec<Option<LinkSigning>>, KeyFileError> {
    spec.key_files
        .iter()
        .map(|file| {
            file.as_deref().map(|path| Ok(LinkSigning { key: keyfile::load(path)?, require: spec.require })).transpose()
        })
        .collect()
}

/// What signs the frames one link sends: its key, its link id and its last timestamp.
#[derive(Debug)]
pub struct Signer {
    key: SigningKey,
    link_id: u8,
    /// The timestamp of the last frame signed (0: none yet).
    last: u64,
}

impl Signer {
    /// A signer for link `link_id` that has signed nothing yet.
    pub fn new(key: SigningKey, link_id: u8) -> Signer {
        Signer { key, link_id, last: 0 }
    }

    /// Signs `raw` (serialised with `serialize_message_for_signing`, which sets the signed
    /// flag and the checksum over it) as sent at `now`: the next timestamp, strictly after
    /// the last one and not before `now`, the link id and the signature. Returns how far the
    /// timestamp is ahead of `now`, in 10 µs units.
    pub fn sign(&mut self, raw: &mut MAVLinkV2MessageRaw, now: u64) -> u64 {
        let stamp = now.max(self.last.saturating_add(1));
        self.last = stamp;
        *raw.signature_link_id_mut() = self.link_id;
        raw.signature_timestamp_bytes_mut().copy_from_slice(&stamp.to_le_bytes()[..TIMESTAMP_BYTES]);
        let mut signature = [0u8; 6];
        raw.calculate_signature(self.key.bytes(), &mut signature);
        raw.signature_value_mut().copy_from_slice(&signature);
        stamp - now
    }
}

/// Why a received frame was dropped by signing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SigningDrop {
    /// A MAVLink 2 frame without a signature, on a link that requires one.
    Unsigned,
    /// A MAVLink 1 frame (which cannot be signed) on a link that requires signing.
    Mavlink1,
    /// The signature does not match the frame and the link's key: forged or corrupted.
    BadSignature,
    /// Correctly signed, but its timestamp is not after the last one of its stream (link id,
    /// system, component): a replay, or a copy delayed behind newer frames.
    Replayed,
    /// Correctly signed, the first frame of its stream, but its timestamp is more than the
    /// 60 s window from the receiver's clock: an old capture replayed to a fresh receiver.
    OutsideWindow,
}

/// What signing made of a received frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Correctly signed and fresh: taken.
    Signed,
    /// Not signed, on a link that does not require it: taken, and counted.
    Unsigned,
    /// Dropped, for this reason.
    Dropped(SigningDrop),
}

/// The newest timestamp heard on one stream.
#[derive(Debug, Clone, Copy)]
struct Stream {
    link_id: u8,
    system_id: u32,
    component_id: u8,
    last: u64,
}

/// What checks the frames one link receives: the key, whether a signature is required, and
/// the newest timestamp of every stream heard from (at most `MAX_STREAMS`).
#[derive(Debug)]
pub struct Verifier {
    signing: LinkSigning,
    streams: [Option<Stream>; MAX_STREAMS],
}

impl Verifier {
    /// A verifier that has heard from no stream yet.
    pub fn new(signing: LinkSigning) -> Verifier {
        Verifier { signing, streams: [None; MAX_STREAMS] }
    }

    /// Signing's verdict on `raw`, received when the clock read `now`: its signature first
    /// (a forged frame's timestamp means nothing), then its freshness.
    pub fn check(&mut self, raw: &MAVLinkMessageRaw, now: u64) -> Verdict {
        let raw = match raw {
            MAVLinkMessageRaw::V1(_) if self.signing.require => return Verdict::Dropped(SigningDrop::Mavlink1),
            MAVLinkMessageRaw::V1(_) => return Verdict::Unsigned,
            MAVLinkMessageRaw::V2(raw) => raw,
        };
        if raw.incompatibility_flags() & IFLAG_SIGNED == 0 {
            return if self.signing.require { Verdict::Dropped(SigningDrop::Unsigned) } else { Verdict::Unsigned };
        }
        let mut expected = [0u8; 6];
        raw.calculate_signature(self.signing.key.bytes(), &mut expected);
        if expected != raw.signature_value() {
            return Verdict::Dropped(SigningDrop::BadSignature);
        }
        self.fresh(raw.signature_link_id(), raw.system_id(), raw.component_id(), raw.signature_timestamp(), now)
    }

    /// The freshness rule of the spec for an authentic frame of stream `(link_id, system,
    /// component)` stamped `stamp`: after the stream's last timestamp, or, for a stream not
    /// heard before, within [`WINDOW`] of `now`; the stream's timestamp advances when it is.
    fn fresh(&mut self, link_id: u8, system_id: u32, component_id: u8, stamp: u64, now: u64) -> Verdict {
        let same = |s: &Stream| (s.link_id, s.system_id, s.component_id) == (link_id, system_id, component_id);
        if let Some(stream) = self.streams.iter_mut().flatten().find(|s| same(s)) {
            if stamp <= stream.last {
                return Verdict::Dropped(SigningDrop::Replayed);
            }
            stream.last = stamp;
            return Verdict::Signed;
        }
        if stamp.abs_diff(now) > WINDOW {
            return Verdict::Dropped(SigningDrop::OutsideWindow);
        }
        let slot = match self.streams.iter().position(Option::is_none) {
            Some(free) => free,
            None => (0..MAX_STREAMS).min_by_key(|&k| self.streams[k].map_or(0, |s| s.last)).unwrap_or(0),
        };
        self.streams[slot] = Some(Stream { link_id, system_id, component_id, last: stamp });
        Verdict::Signed
    }
}

/// Frames dropped by signing, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SigningDrops {
    /// MAVLink 2 frames without a signature ([`SigningDrop::Unsigned`]).
    pub unsigned: u64,
    /// MAVLink 1 frames ([`SigningDrop::Mavlink1`]).
    pub mavlink1: u64,
    /// Signatures that do not match ([`SigningDrop::BadSignature`]).
    pub bad_signature: u64,
    /// Timestamps not after their stream's last ([`SigningDrop::Replayed`]).
    pub replayed: u64,
    /// New streams outside the 60 s window ([`SigningDrop::OutsideWindow`]).
    pub(crate) outside_window: u64,
}

impl SigningDrops {
    /// Everything dropped.
    pub fn total(&self) -> u64 {
        self.unsigned + self.mavlink1 + self.bad_signature + self.replayed + self.outside_window
    }
}

/// What signing did on one link, for `links.json` (all zero on a link without a key).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SigningCounters {
    /// Frames sent signed.
    pub signed_out: u64,
    /// The furthest a sent frame's timestamp was ahead of the clock, µs (a multiple of 10).
    pub max_lead_us: u64,
    /// Frames received correctly signed and fresh.
    pub signed_in: u64,
    /// Frames received unsigned and accepted (the link does not require signing).
    pub unsigned_accepted: u64,
    /// Frames received and dropped, by reason.
    pub dropped: SigningDrops,
}

impl SigningCounters {
    /// Counts `verdict`; true when the frame is taken.
    pub(crate) fn count(&mut self, verdict: Verdict) -> bool {
        let d = &mut self.dropped;
        match verdict {
            Verdict::Signed => self.signed_in += 1,
            Verdict::Unsigned => self.unsigned_accepted += 1,
            Verdict::Dropped(SigningDrop::Unsigned) => d.unsigned += 1,
            Verdict::Dropped(SigningDrop::Mavlink1) => d.mavlink1 += 1,
            Verdict::Dropped(SigningDrop::BadSignature) => d.bad_signature += 1,
            Verdict::Dropped(SigningDrop::Replayed) => d.replayed += 1,
            Verdict::Dropped(SigningDrop::OutsideWindow) => d.outside_window += 1,
        }
        !matches!(verdict, Verdict::Dropped(_))
    }

    /// Counts `frames` sent signed, the furthest `lead` (10 µs units) ahead of the clock.
    pub(crate) fn sent(&mut self, frames: u64, lead: u64) {
        self.signed_out += frames;
        self.max_lead_us = self.max_lead_us.max(lead * 10);
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::common::{MavMessage, HEARTBEAT_DATA};
    use mavlink::{MAVLinkV1MessageRaw, MavHeader};

    use super::*;

    const NOW: u64 = 300_000_000_000; // about 2024-07-04, in 10 µs units

    fn key(byte: u8) -> SigningKey {
        SigningKey::from_bytes([byte; 32])
    }

    fn signed(signer: &mut Signer, system_id: u32, sequence: u8, now: u64) -> MAVLinkV2MessageRaw {
        let mut raw = MAVLinkV2MessageRaw::new();
        let header = MavHeader { system_id, component_id: 1, sequence };
        raw.serialize_message_for_signing(header, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        signer.sign(&mut raw, now);
        raw
    }

    fn verifier(require: bool) -> Verifier {
        Verifier::new(LinkSigning { key: key(7), require })
    }

    #[test]
    fn the_epoch_is_2015_in_10_us_units() {
        assert_eq!(timestamp(EPOCH_UNIX_US), 0);
        assert_eq!(timestamp(EPOCH_UNIX_US + 1_000_000), 100_000);
        assert_eq!(timestamp(0), 0);
    }

    #[test]
    fn a_signed_frame_verifies_once_and_its_replay_is_dropped() {
        let mut signer = Signer::new(key(7), 3);
        let raw = signed(&mut signer, 1, 0, NOW);
        assert_eq!(raw.signature_link_id(), 3);
        assert_eq!(raw.signature_timestamp(), NOW);
        let mut v = verifier(true);
        let frame = MAVLinkMessageRaw::V2(raw);
        assert_eq!(v.check(&frame, NOW), Verdict::Signed);
        assert_eq!(v.check(&frame, NOW + 5), Verdict::Dropped(SigningDrop::Replayed));
        // The next frame of the stream is newer: taken.
        let next = MAVLinkMessageRaw::V2(signed(&mut signer, 1, 1, NOW));
        assert_eq!(v.check(&next, NOW + 5), Verdict::Signed);
    }

    #[test]
    fn another_key_or_a_changed_byte_is_a_bad_signature() {
        let mut v = verifier(false);
        let other = MAVLinkMessageRaw::V2(signed(&mut Signer::new(key(8), 0), 1, 0, NOW));
        assert_eq!(v.check(&other, NOW), Verdict::Dropped(SigningDrop::BadSignature));
        let mut raw = signed(&mut Signer::new(key(7), 0), 1, 0, NOW);
        raw.as_mut_slice()[12] ^= 1; // a payload byte (the checksum is not what is checked here)
        assert_eq!(v.check(&MAVLinkMessageRaw::V2(raw), NOW), Verdict::Dropped(SigningDrop::BadSignature));
    }

    #[test]
    fn unsigned_and_mavlink1_frames_are_dropped_only_when_required() {
        let mut unsigned = MAVLinkV2MessageRaw::new();
        let header = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
        let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        unsigned.serialize_message(header, &heartbeat);
        let mut v1 = MAVLinkV1MessageRaw::new();
        v1.serialize_message(header, &heartbeat);
        let (unsigned, v1) = (MAVLinkMessageRaw::V2(unsigned), MAVLinkMessageRaw::V1(v1));
        assert_eq!(verifier(true).check(&unsigned, NOW), Verdict::Dropped(SigningDrop::Unsigned));
        assert_eq!(verifier(true).check(&v1, NOW), Verdict::Dropped(SigningDrop::Mavlink1));
        assert_eq!(verifier(false).check(&unsigned, NOW), Verdict::Unsigned);
        assert_eq!(verifier(false).check(&v1, NOW), Verdict::Unsigned);
    }

    #[test]
    fn a_new_stream_must_lie_within_a_minute_of_the_clock() {
        let mut signer = Signer::new(key(7), 0);
        let old = MAVLinkMessageRaw::V2(signed(&mut signer, 1, 0, NOW - WINDOW - 1));
        let mut v = verifier(true);
        assert_eq!(v.check(&old, NOW), Verdict::Dropped(SigningDrop::OutsideWindow));
        let mut ahead = Signer::new(key(7), 0);
        let future = MAVLinkMessageRaw::V2(signed(&mut ahead, 2, 0, NOW + WINDOW + 1));
        assert_eq!(v.check(&future, NOW), Verdict::Dropped(SigningDrop::OutsideWindow));
        let edge = MAVLinkMessageRaw::V2(signed(&mut Signer::new(key(7), 0), 3, 0, NOW - WINDOW));
        assert_eq!(v.check(&edge, NOW), Verdict::Signed);
        // Once a stream is known, only its order matters (a slow sender's clock may lag).
        let later = MAVLinkMessageRaw::V2(signed(&mut Signer::new(key(7), 0), 3, 1, NOW - WINDOW + 1));
        assert_eq!(v.check(&later, NOW + 10 * WINDOW), Verdict::Signed);
    }

    #[test]
    fn streams_are_told_apart_by_link_id_system_and_component() {
        let mut v = verifier(true);
        for (link, system) in [(0, 1), (1, 1), (0, 2)] {
            let raw = MAVLinkMessageRaw::V2(signed(&mut Signer::new(key(7), link), system, 0, NOW));
            assert_eq!(v.check(&raw, NOW), Verdict::Signed, "link {link}, system {system}");
        }
        // More streams than remembered: the least recent is forgotten, the newest kept.
        for system in 10..10 + MAX_STREAMS as u32 {
            let raw = MAVLinkMessageRaw::V2(signed(&mut Signer::new(key(7), 0), system, 0, NOW + u64::from(system)));
            assert_eq!(v.check(&raw, NOW), Verdict::Signed);
        }
        let newest = MAVLinkMessageRaw::V2(signed(&mut Signer::new(key(7), 0), 17, 0, NOW + 17));
        assert_eq!(v.check(&newest, NOW), Verdict::Dropped(SigningDrop::Replayed));
    }

    /// A fleet at 1 kHz, each tick two frames per vehicle sent at the same instant: with one
    /// signer per link the timestamps stay one unit ahead at most; one signer shared by 254
    /// vehicles runs 4 ms ahead every millisecond (0.8 s after 0.2 s), out of the receivers'
    /// window within 15 s.
    #[test]
    fn one_signer_per_link_keeps_the_timestamp_on_the_clock() {
        let vehicles = 254;
        let mut per_link: Vec<Signer> = (1..=vehicles).map(|id| Signer::new(key(7), id as u8)).collect();
        let mut shared = Signer::new(key(7), 0);
        let (mut lead, mut shared_lead) = (0, 0);
        for tick in 0..200u64 {
            let now = NOW + 100 * tick;
            for signer in &mut per_link {
                for sequence in 0..2 {
                    let mut raw = MAVLinkV2MessageRaw::new();
                    let header = MavHeader { system_id: 245, component_id: 191, sequence };
                    raw.serialize_message_for_signing(header, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
                    lead = lead.max(signer.sign(&mut raw, now));
                    let mut raw = MAVLinkV2MessageRaw::new();
                    raw.serialize_message_for_signing(header, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
                    shared_lead = shared_lead.max(shared.sign(&mut raw, now));
                }
            }
        }
        assert_eq!(lead, 1, "10 µs at most ahead, per link");
        // Consecutive stamps, 2 × 254 × 200 of them, against a clock that moved 199 ticks.
        assert_eq!(shared_lead, 2 * vehicles as u64 * 200 - 100 * 199 - 1, "a shared timestamp runs ahead");
    }

    #[test]
    fn counters_add_up_by_reason() {
        let mut c = SigningCounters::default();
        assert!(c.count(Verdict::Signed) && c.count(Verdict::Unsigned));
        for reason in [SigningDrop::Unsigned, SigningDrop::Mavlink1, SigningDrop::BadSignature, SigningDrop::Replayed] {
            assert!(!c.count(Verdict::Dropped(reason)));
        }
        assert!(!c.count(Verdict::Dropped(SigningDrop::OutsideWindow)));
        assert_eq!((c.signed_in, c.unsigned_accepted, c.dropped.total()), (1, 1, 5));
        c.sent(2, 1);
        c.sent(2, 0);
        assert_eq!((c.signed_out, c.max_lead_us), (4, 10));
    }
}
