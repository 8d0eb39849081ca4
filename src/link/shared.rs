//! How a link is set up ([`LinkConfig`]) and what its clones and tasks share ([`LinkShared`]): the socket, the state the receive
//! side writes, the one command waiting for its COMMAND_ACK and the signer, with the one way
//! every sender (control thread, heartbeat, TIMESYNC, commands) puts a datagram on the socket.
//! The link ([`super::vehicle`]), its commands ([`super::command`]) and its receive side
//! (`receive`) all depend on this module; it depends on none of them.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicU8, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavCmd, MavMessage, MavResult};
use tokio::sync::mpsc;

use super::codec::{self, Identity};
use super::gate::GateLimits;
use super::gcs::{GcsTap, LinkTap};
use super::signal::TelemetrySignal;
use super::signing::{self, LinkSigning, Signer, Verifier};
use super::socket::{receive_socket, ReceiveSocket};
use super::state::{LinkState, VehicleClockBound};
use super::CompanionClock;
use crate::sync::lock;
use crate::tlog::TlogSink;

/// How one vehicle's link is set up.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    /// The vehicle's system id (its autopilot is component 1).
    pub(crate) vehicle_id: u8,
    /// The name of the vehicle's network when the mission has networks (`None`: the vehicle
    /// is named by its id alone).
    pub(crate) network: Option<Arc<str>>,
    /// The companion's identity.
    pub(crate) identity: Identity,
    /// Where the vehicle listens; `None`: learn it from the vehicle's first valid frame.
    pub(crate) peer: Option<SocketAddr>,
    /// Heartbeat period (PROTOCOL.md: 1 Hz).
    pub(crate) heartbeat_period: Duration,
    /// TIMESYNC request period.
    pub(crate) timesync_period: Duration,
    /// Measure the loop delay from TIMESYNC while the vehicle reports no setpoint (real
    /// time only: in lockstep the vehicle's clock is simulated and TIMESYNC's wall-clock round
    /// trip says nothing about its link).
    pub(crate) delay_from_timesync: bool,
    /// The innovation gate on the vehicle's telemetry (`None`: every plausible sample taken).
    pub(crate) gate: Option<GateLimits>,
    /// MAVLink 2 signing of the link (`None`: frames go out unsigned and are taken as they
    /// come).
    pub(crate) signing: Option<LinkSigning>,
    /// Where the autopilot's telemetry is forwarded for the ground stations (`None`: nowhere).
    pub(crate) gcs: Option<GcsTap>,
    /// How far the vehicle's clock can be: telemetry stamped later is dropped as
    /// future-stamped.
    pub(crate) clock_bound: VehicleClockBound,
}

impl LinkConfig {
    /// The vehicle's name: `NAME/ID` on a mission's network, else its id.
    pub(crate) fn label(&self) -> crate::mission::VehicleName {
        match &self.network {
            Some(network) => crate::mission::VehicleName::Named { network: network.clone(), id: self.vehicle_id },
            None => crate::mission::VehicleName::Id(self.vehicle_id),
        }
    }

    /// PROTOCOL.md's periods for vehicle `vehicle_id`.
    pub fn new(vehicle_id: u8, identity: Identity, peer: Option<SocketAddr>) -> LinkConfig {
        LinkConfig {
            vehicle_id,
            network: None,
            identity,
            peer,
            heartbeat_period: Duration::from_secs(1),
            timesync_period: Duration::from_secs(1),
            delay_from_timesync: true,
            gate: None,
            signing: None,
            gcs: None,
            clock_bound: VehicleClockBound::Wall,
        }
    }
}

/// How many of our recent TIMESYNC requests an answer may match.
pub(super) const TIMESYNC_OUTSTANDING: usize = 4;

/// The command a link waits for an answer to. ACKs carry only the MAV_CMD, so a link has one
/// at a time: a newer command replaces it (the older one's future then ends `Closed`).
#[derive(Debug)]
pub(super) struct AckWaiter {
    /// The command's MAV_CMD, which its COMMAND_ACKs carry.
    pub(crate) command: MavCmd,
    /// Where the receive side passes the results.
    pub(crate) results: mpsc::UnboundedSender<MavResult>,
    /// Which call registered it, so that an older command's future, ending later (a task
    /// aborted on another thread), does not clear a newer command's waiter.
    pub(crate) serial: u64,
}

/// What a link's clones and tasks share: the socket, the state the receive side writes, and
/// the one command waiting for its COMMAND_ACK.
pub(super) struct LinkShared {
    pub(super) config: LinkConfig,
    pub(super) clock: CompanionClock,
    /// Registered with the runtime for the receive task.
    pub(super) socket: ReceiveSocket,
    /// The same socket (a dup), for synchronous sends and busy-poll reads off the runtime.
    pub(super) direct: std::net::UdpSocket,
    pub(super) local_address: SocketAddr,
    /// Where datagrams go: the configured peer, else the autopilot's first address.
    pub(super) peer: Mutex<Option<SocketAddr>>,
    /// The MAVLink sequence number of the companion's next frame on this link.
    sequence: AtomicU8,
    pub(super) state: Mutex<LinkState>,
    pub(super) tlog: Option<TlogSink>,
    pub(super) signal: Arc<TelemetrySignal>,
    /// The command awaiting its COMMAND_ACK.
    pub(super) ack_waiter: Mutex<Option<AckWaiter>>,
    /// Numbers the commands sent on this link (see [`AckWaiter`]).
    pub(super) command_serial: AtomicU64,
    /// `ts1` (ns) of our last TIMESYNC requests, which an answer must echo.
    pub(super) timesync_sent: Mutex<[i64; TIMESYNC_OUTSTANDING]>,
    /// The slot of `timesync_sent` the next request takes.
    timesync_slot: AtomicUsize,
    /// Signs what the link sends (link id: the vehicle's system id); held from the first
    /// timestamp of a datagram until it is on the socket, so the timestamps reach the vehicle
    /// in the order they were given whichever thread sends.
    signer: Option<Mutex<Signer>>,
    /// Checks what the link receives (locked inside the state lock, and only there).
    pub(super) verifier: Option<Mutex<Verifier>>,
    /// The ground stations' end of the link (locked inside the state lock, and only there).
    pub(super) gcs: Option<LinkTap>,
}

impl LinkShared {
    /// The shared part of a link on `socket` (already bound), set non-blocking and registered
    /// with the runtime (so: inside a tokio runtime); nothing is sent yet.
    pub(super) fn new(
        socket: std::net::UdpSocket,
        config: LinkConfig,
        clock: CompanionClock,
        tlog: Option<TlogSink>,
        signal: Arc<TelemetrySignal>,
    ) -> std::io::Result<LinkShared> {
        socket.set_nonblocking(true)?;
        widen_receive_buffer(&socket);
        let local_address = socket.local_addr()?;
        let direct = socket.try_clone()?;
        let socket = receive_socket(socket)?;
        let signer = config.signing.as_ref().map(|s| Mutex::new(Signer::new(s.key.clone(), config.vehicle_id)));
        let verifier = config.signing.clone().map(|s| Mutex::new(Verifier::new(s)));
        let gcs = config.gcs.clone().map(LinkTap::new);
        Ok(LinkShared {
            peer: Mutex::new(config.peer),
            config,
            clock,
            socket,
            direct,
            local_address,
            sequence: AtomicU8::new(0),
            state: Mutex::new(LinkState::default()),
            tlog,
            signal,
            ack_waiter: Mutex::new(None),
            command_serial: AtomicU64::new(0),
            timesync_sent: Mutex::new([i64::MIN; TIMESYNC_OUTSTANDING]),
            timesync_slot: AtomicUsize::new(0),
            signer,
            verifier,
            gcs,
        })
    }

    /// Encodes `messages` (at most 4) into one datagram in `scratch`, signed when the link
    /// has a key, sends it to the peer and records every frame in the tlog; false when there
    /// is no peer yet or the send failed (counted).
    pub(super) fn send(
        &self,
        scratch: &mut Vec<u8>,
        messages: &[MavMessage],
        setpoint: Option<([f32; 3], u64, u64)>,
    ) -> bool {
        let Some(peer) = *lock(&self.peer) else {
            return false;
        };
        // The clock is read with the signer held: a sender preempted between the two would
        // otherwise sign after a later one and run the link's timestamp ahead by the preemption.
        let mut signer = self.signer.as_ref().map(lock);
        let unix_us = self.clock.unix_us(Instant::now());
        let mut frames: [(usize, usize); 4] = [(0, 0); 4];
        let count = messages.len().min(frames.len());
        let lead = self.encode(scratch, &messages[..count], signer.as_deref_mut(), unix_us, &mut frames);
        let ok = self.direct.send_to(scratch, peer).is_ok();
        drop(signer);
        if let Some(tlog) = &self.tlog {
            let data: &[u8] = scratch;
            tlog.append(unix_us, frames[..count].iter().map(|&(a, b)| &data[a..b]));
        }
        let mut state = lock(&self.state);
        if ok {
            state.counters.datagrams_out += 1;
            state.counters.frames_out += count as u64;
            if let Some(lead) = lead {
                state.counters.signing.sent(count as u64, lead);
            }
            if let Some((position_ned, answers_us, held_us)) = setpoint {
                state.sent.note(position_ned, answers_us, held_us);
            }
        } else {
            state.counters.send_errors += 1;
        }
        ok
    }

    /// A TIMESYNC request stamped now, remembered so that its answer can be matched.
    pub(super) fn send_timesync_request(&self, scratch: &mut Vec<u8>) -> bool {
        let now_ns = self.clock.ns(Instant::now()).max(1);
        let slot = self.timesync_slot.fetch_add(1, Ordering::Relaxed) % TIMESYNC_OUTSTANDING;
        lock(&self.timesync_sent)[slot] = now_ns;
        self.send(scratch, &[codec::timesync_request(self.config.vehicle_id, now_ns)], None)
    }

    /// Encodes `messages` into `scratch` (cleared first), each with the link's next sequence
    /// number, signed as sent at `unix_us` when there is a `signer`; `frames` gets each frame's
    /// byte range. Returns the largest timestamp lead (10 µs units) when signed.
    fn encode(
        &self,
        scratch: &mut Vec<u8>,
        messages: &[MavMessage],
        mut signer: Option<&mut Signer>,
        unix_us: u64,
        frames: &mut [(usize, usize)],
    ) -> Option<u64> {
        scratch.clear();
        let stamp = signing::timestamp(unix_us);
        let mut lead = signer.as_ref().map(|_| 0);
        for (k, message) in messages.iter().enumerate() {
            let start = scratch.len();
            let sequence = self.sequence.fetch_add(1, Ordering::Relaxed);
            let identity = self.config.identity;
            match signer.as_deref_mut() {
                Some(signer) => {
                    let ahead = codec::encode_signed_into(scratch, identity, sequence, message, signer, stamp);
                    lead = lead.max(Some(ahead));
                }
                None => codec::encode_into(scratch, identity, sequence, message),
            }
            frames[k] = (start, scratch.len());
        }
        lead
    }
}

/// What each vehicle's socket asks the OS to buffer of its inbound datagrams, bytes: about
/// 5 s of PX4's default streams (130 datagrams a second, ~1.2 kB each as the kernel counts
/// them), where Linux's default (`net.core.rmem_default`, 208 kB) holds 1–2 s, so a companion
/// starved of its cores for a moment (a large fleet's summary written, a build) loses nothing.
/// Linux caps it at `net.core.rmem_max` without privileges.
pub(crate) const RECEIVE_BUFFER_BYTES: usize = 1 << 20;

/// Asks for [`RECEIVE_BUFFER_BYTES`] on `socket` when it has less; a refusal keeps the OS's
/// size and is logged (the link works, it just buffers less).
fn widen_receive_buffer(socket: &std::net::UdpSocket) {
    let socket = socket2::SockRef::from(socket);
    if socket.recv_buffer_size().is_ok_and(|bytes| bytes >= RECEIVE_BUFFER_BYTES) {
        return;
    }
    if let Err(error) = socket.set_recv_buffer_size(RECEIVE_BUFFER_BYTES) {
        tracing::debug!(%error, "the socket keeps the OS's receive buffer");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Linux reports twice what was asked (its bookkeeping) and caps the request at
    /// `net.core.rmem_max`: the socket holds at least the smaller of the two.
    #[test]
    #[cfg(target_os = "linux")]
    fn a_vehicle_socket_buffers_a_megabyte_where_the_os_allows_it() {
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let before = socket2::SockRef::from(&socket).recv_buffer_size().unwrap();
        widen_receive_buffer(&socket);
        let after = socket2::SockRef::from(&socket).recv_buffer_size().unwrap();
        let max: usize = std::fs::read_to_string("/proc/sys/net/core/rmem_max").unwrap().trim().parse().unwrap();
        assert!(after >= RECEIVE_BUFFER_BYTES.min(max).max(before), "{before} → {after} B (rmem_max {max})");
    }
}
