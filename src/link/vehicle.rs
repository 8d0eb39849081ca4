//! One vehicle's link: its own UDP socket, a tokio task that receives and decodes every
//! datagram (`receive`), heartbeat (1 Hz) and TIMESYNC tasks, commands with retries
//! ([`super::command`]), and the newest telemetry ([`super::state`]), shared with the control
//! thread.
//!
//! The control thread sends setpoints synchronously through a clone of the same socket
//! (one `sendto` per vehicle per tick, both setpoints in one datagram), so a tick never waits
//! for the async runtime. Locks are held for copies only, never across an `.await`.
//! Dropping the last clone of a [`VehicleLink`] aborts its tasks.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicU8, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;
use tokio::task::JoinHandle;

use super::codec::{self, Heartbeat, Identity, VehicleCommand};
use super::command::{AckWaiter, CommandError};
use super::gate::GateLimits;
use super::gcs::{GcsTap, LinkTap};
use super::signal::TelemetrySignal;
use super::signing::{self, LinkSigning, Signer, Verifier};
use super::socket::{receive_socket, ReceiveSocket};
use super::state::{LinkState, Received, SpoofingAlarm, Telemetry, VehicleClockBound};
use super::{command, receive, FlightClock};
use crate::sync::lock;
use crate::tlog::TlogSink;

/// How many of our recent TIMESYNC requests an answer may match.
pub(super) const TIMESYNC_OUTSTANDING: usize = 4;

/// How one vehicle's link is set up.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    /// The vehicle's system id (its autopilot is component 1).
    pub vehicle_id: u8,
    /// The companion's identity.
    pub identity: Identity,
    /// Where the vehicle listens; `None`: learn it from the vehicle's first valid frame.
    pub peer: Option<SocketAddr>,
    /// Heartbeat period (PROTOCOL.md: 1 Hz).
    pub heartbeat_period: Duration,
    /// TIMESYNC request period.
    pub timesync_period: Duration,
    /// Measure the loop delay from TIMESYNC while the vehicle reports no setpoint (real
    /// time only: in lockstep the vehicle's clock is simulated and TIMESYNC's wall-clock round
    /// trip says nothing about its link).
    pub delay_from_timesync: bool,
    /// The innovation gate on the vehicle's telemetry (`None`: every plausible sample taken).
    pub gate: Option<GateLimits>,
    /// MAVLink 2 signing of the link (`None`: frames go out unsigned and are taken as they
    /// come).
    pub signing: Option<LinkSigning>,
    /// Where the autopilot's telemetry is forwarded for the ground stations (`None`: nowhere).
    pub gcs: Option<GcsTap>,
    /// How far the vehicle's clock can be: telemetry stamped later is dropped as
    /// future-stamped.
    pub clock_bound: VehicleClockBound,
}

impl LinkConfig {
    /// PROTOCOL.md's periods for vehicle `vehicle_id`.
    pub fn new(vehicle_id: u8, identity: Identity, peer: Option<SocketAddr>) -> LinkConfig {
        LinkConfig {
            vehicle_id,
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

/// What a link's clones and tasks share: the socket, the state the receive side writes, and
/// the one command waiting for its COMMAND_ACK.
pub(super) struct LinkShared {
    pub(super) config: LinkConfig,
    pub(super) clock: FlightClock,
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

/// One vehicle's link. Cheap to clone (the clones share the socket and the tasks); the tasks
/// stop when the last clone is dropped.
#[derive(Clone)]
pub struct VehicleLink {
    shared: Arc<LinkShared>,
    _tasks: Arc<TaskGuard>,
}

/// The link's tasks, aborted when the last clone of the link is dropped.
struct TaskGuard(Vec<JoinHandle<()>>);

impl Drop for TaskGuard {
    fn drop(&mut self) {
        for task in &self.0 {
            task.abort();
        }
    }
}

impl std::fmt::Debug for VehicleLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VehicleLink")
            .field("vehicle", &self.shared.config.vehicle_id)
            .field("local", &self.shared.local_address)
            .finish_non_exhaustive()
    }
}

impl VehicleLink {
    /// Starts the link on `socket` (already bound; e.g. `127.0.0.1:0` in tests). Must be
    /// called inside a tokio runtime.
    pub fn start(
        socket: std::net::UdpSocket,
        config: LinkConfig,
        clock: FlightClock,
        tlog: Option<TlogSink>,
        signal: Arc<TelemetrySignal>,
    ) -> std::io::Result<VehicleLink> {
        socket.set_nonblocking(true)?;
        let local_address = socket.local_addr()?;
        let direct = socket.try_clone()?;
        let socket = receive_socket(socket)?;
        let signer = config.signing.as_ref().map(|s| Mutex::new(Signer::new(s.key.clone(), config.vehicle_id)));
        let verifier = config.signing.clone().map(|s| Mutex::new(Verifier::new(s)));
        let gcs = config.gcs.clone().map(LinkTap::new);
        let shared = Arc::new(LinkShared {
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
        });
        let tasks = vec![
            tokio::spawn(receive::receive_loop(shared.clone())),
            tokio::spawn(heartbeat_loop(shared.clone())),
            tokio::spawn(timesync_loop(shared.clone())),
        ];
        Ok(VehicleLink { shared, _tasks: Arc::new(TaskGuard(tasks)) })
    }

    /// The vehicle's system id.
    pub fn vehicle_id(&self) -> u8 {
        self.shared.config.vehicle_id
    }

    /// The local address of the link's socket.
    pub fn local_address(&self) -> SocketAddr {
        self.shared.local_address
    }

    /// Where the link sends, once known.
    pub fn peer(&self) -> Option<SocketAddr> {
        *lock(&self.shared.peer)
    }

    /// A copy of everything the link knows.
    pub fn state(&self) -> LinkState {
        lock(&self.shared.state).clone()
    }

    /// The newest usable state of the vehicle.
    pub fn telemetry(&self) -> Option<Telemetry> {
        lock(&self.shared.state).telemetry()
    }

    /// [`VehicleLink::telemetry`] and [`VehicleLink::spoofing`] under one take of the state
    /// lock: the control tick reads both for every vehicle.
    pub fn telemetry_and_spoofing(&self) -> (Option<Telemetry>, Option<SpoofingAlarm>) {
        let state = lock(&self.shared.state);
        (state.telemetry(), state.spoofing)
    }

    /// How many telemetry samples in a row have failed the innovation gate since the last one
    /// taken (0 while the vehicle's samples are taken).
    pub fn gated_in_a_row(&self) -> u64 {
        lock(&self.shared.state).counters.gated_in_a_row
    }

    /// The second sequence stream seen on this link, if one was.
    pub fn spoofing(&self) -> Option<SpoofingAlarm> {
        lock(&self.shared.state).spoofing
    }

    /// The last heartbeat of the vehicle's autopilot.
    pub fn heartbeat(&self) -> Option<Received<Heartbeat>> {
        lock(&self.shared.state).heartbeat
    }

    /// Reads and handles every datagram already queued on the socket, on the calling thread,
    /// with `buffer` ([`DATAGRAM_MAX`](super::DATAGRAM_MAX) bytes, as the receive task's: a datagram longer than
    /// the buffer is truncated and fails its CRC); returns how many. For a control thread
    /// that busy-polls before its tick: a datagram whose receive task is not running yet (on
    /// a VM, waking a halted vCPU costs hundreds of µs) is handled at once. The receive task
    /// reads the same socket; whichever reader gets a datagram handles it the same way, and
    /// a sample older than the one held is dropped, so the two cannot reorder the telemetry.
    pub fn poll_receive(&self, buffer: &mut [u8]) -> usize {
        receive::poll_receive(&self.shared, buffer)
    }

    /// Encodes `messages` into one datagram (in `scratch`, reused by the caller so a tick does
    /// not allocate), sends it synchronously and records every frame in the tlog.
    /// Returns false when it could not be sent (counted).
    pub fn send_now(&self, scratch: &mut Vec<u8>, messages: &[MavMessage]) -> bool {
        self.shared.send(scratch, messages, None)
    }

    /// [`VehicleLink::send_now`] for a tick's setpoints: `messages[0]` is the position
    /// setpoint, which answers the sample of `answers_us` (vehicle clock) after the companion
    /// held it `held_us`; both are remembered to match the vehicle's report of the setpoint
    /// in effect (the loop delay, [`crate::link::echo`]).
    pub fn send_setpoints(
        &self,
        scratch: &mut Vec<u8>,
        messages: &[MavMessage],
        answers_us: u64,
        held_us: u64,
    ) -> bool {
        let sent = messages.first().and_then(codec::position_target_ned).map(|p| (p, answers_us, held_us));
        let ok = self.shared.send(scratch, messages, sent);
        if ok {
            // Any route's answer (the PX4 route's has no position to echo) bounds a lockstep
            // vehicle's clock.
            lock(&self.shared.state).answered.note(answers_us);
        }
        ok
    }

    /// Sends PARAM_REQUEST_READ for each of `ids` at once, in one datagram per four; the
    /// answers land in [`LinkState::params`]. False when some could not be sent.
    pub fn request_params(&self, ids: &[&str]) -> bool {
        let mut scratch = Vec::with_capacity(256);
        let requests: Vec<MavMessage> =
            ids.iter().map(|id| super::params::param_request_read(self.vehicle_id(), id)).collect();
        // Every chunk is sent, even after one failed.
        let mut all_sent = true;
        for chunk in requests.chunks(4) {
            all_sent &= self.shared.send(&mut scratch, chunk, None);
        }
        all_sent
    }

    /// Sends one TIMESYNC request now, besides the periodic ones (the preflight measures the
    /// round trip more often than once a second); the answer lands in the link's counters.
    pub fn request_timesync(&self) -> bool {
        self.shared.send_timesync_request(&mut Vec::with_capacity(32))
    }

    /// The loop delay estimate, µs, less the companion's own holding of a sample.
    pub fn delay_estimate_us(&self) -> Option<u64> {
        lock(&self.shared.state).delay.estimate_us()
    }

    /// Sends `command` at once (the first try goes out before this returns, so a caller that
    /// holds the lockstep clock knows when it was sent) and returns a future that waits for
    /// its COMMAND_ACK: PROTOCOL.md's 0.5 s timeout, 3 retransmissions with `confirmation`
    /// incremented, every MAV_RESULT handled by name; `IN_PROGRESS` extends the wait without
    /// a retransmission. One command at a time per link (ACKs carry only the command id).
    pub fn command(
        &self,
        command: VehicleCommand,
    ) -> impl std::future::Future<Output = Result<(), CommandError>> + Send + 'static {
        command::command(self.shared.clone(), command)
    }
}

impl LinkShared {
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
    fn send_timesync_request(&self, scratch: &mut Vec<u8>) -> bool {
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

/// The companion's heartbeat to the vehicle, every `heartbeat_period` (the first at once).
async fn heartbeat_loop(shared: Arc<LinkShared>) {
    let mut interval = tokio::time::interval(shared.config.heartbeat_period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut scratch = Vec::with_capacity(32);
    let heartbeat = codec::companion_heartbeat();
    loop {
        // The first tick is immediate: a vehicle that waits for a peer learns us at once.
        interval.tick().await;
        shared.send(&mut scratch, std::slice::from_ref(&heartbeat), None);
    }
}

/// A TIMESYNC request every `timesync_period`; the answers are matched in `receive`.
async fn timesync_loop(shared: Arc<LinkShared>) {
    let mut interval = tokio::time::interval(shared.config.timesync_period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut scratch = Vec::with_capacity(32);
    loop {
        interval.tick().await;
        shared.send_timesync_request(&mut scratch);
    }
}
