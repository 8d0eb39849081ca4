//! Lockstep's numbering of a vehicle's frames as they leave its socket. In lockstep a hold
//! ends with a heartbeat sent around the fault layer (sitl/LOCKSTEP.md), while frames the
//! layer delays are still on their way; numbered when built, the heartbeat would overtake
//! them and a client would see every hold as a run of late frames (a second sender, to a
//! client that looks for one). Numbered as they leave instead, each peer sees its frames in
//! order: a frame the fault layer loses skips a number (the peer counts it lost), and a
//! duplicate repeats its original's bytes, number and signature (the peer drops it as a copy).

use std::cell::Cell;
use std::net::SocketAddr;
use std::rc::Rc;

use mavlink::dialects::common::MavMessage;
use mavlink::{calculate_crc, MAVLinkV2MessageRaw, Message};

/// Where a MAVLink 2 frame's sequence number sits.
const SEQUENCE_AT: usize = 4;
/// Where MAVLink 2's header ends and its payload begins.
const PAYLOAD_START: usize = 10;

/// The frame as a queued item first went out, shared with its duplicate (set by the first
/// copy out).
pub(super) type FirstCopy = Rc<Cell<Option<MAVLinkV2MessageRaw>>>;

/// The next sequence number of each peer the vehicle sends to.
#[derive(Debug, Default)]
pub(super) struct WireNumbers {
    next: Vec<(SocketAddr, u8)>,
}

impl WireNumbers {
    /// The number of the next frame to `to`, which it uses up.
    pub(super) fn take(&mut self, to: SocketAddr) -> u8 {
        let slot = match self.next.iter().position(|(peer, _)| *peer == to) {
            Some(i) => &mut self.next[i].1,
            None => {
                self.next.push((to, 0));
                &mut self.next.last_mut().expect("just pushed").1
            }
        };
        let sequence = *slot;
        *slot = slot.wrapping_add(1);
        sequence
    }
}

/// `frame` (unsigned, as the codec encodes it) with `sequence`, its checksum made again.
pub(super) fn renumber(frame: &mut MAVLinkV2MessageRaw, sequence: u8) {
    frame.as_mut_slice()[SEQUENCE_AT] = sequence;
    let crc_end = PAYLOAD_START + usize::from(frame.payload_length());
    let crc = calculate_crc(&frame.as_slice()[1..crc_end], MavMessage::extra_crc(frame.message_id()));
    frame.as_mut_slice()[crc_end..crc_end + 2].copy_from_slice(&crc.to_le_bytes());
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::common::HEARTBEAT_DATA;

    use super::*;
    use crate::codec::{decode_datagram, encode};

    #[test]
    fn each_peer_counts_its_own_numbers_and_a_renumbered_frame_still_decodes() {
        let (a, b): (SocketAddr, SocketAddr) = ("127.0.0.1:1".parse().unwrap(), "127.0.0.1:2".parse().unwrap());
        let mut numbers = WireNumbers::default();
        assert_eq!([numbers.take(a), numbers.take(a), numbers.take(b), numbers.take(a)], [0, 1, 0, 2]);
        for _ in 0..253 {
            numbers.take(a);
        }
        assert_eq!(numbers.take(a), 0, "wraps after 255");

        let mut frame = encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()), 3, 1, 17);
        renumber(&mut frame, 200);
        assert_eq!(frame.sequence(), 200);
        let datagram = decode_datagram(frame.raw_bytes());
        assert!(datagram.drops.is_empty() && datagram.frames.len() == 1, "{:?}", datagram.drops);
    }
}
