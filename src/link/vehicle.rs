//! One vehicle's link: its own UDP socket, a tokio task that receives and decodes every
//! datagram, heartbeat (1 Hz) and TIMESYNC tasks, commands with retries, and the newest
//! telemetry, shared with the control thread.
//!
//! The control thread sends setpoints synchronously through a clone of the same socket
//! (one `sendto` per vehicle per tick, both setpoints in one datagram), so a tick never waits
//! for the async runtime. Locks are held for copies only, never across an `.await`.
//! Dropping the [`VehicleLink`] aborts its tasks.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavCmd, MavMessage, MavResult};
use serde::Serialize;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

use super::codec::{
    self, ack_meaning, interpret, AckMeaning, AttitudeSample, Heartbeat, Identity, LocalPosition, StateSample,
    VehicleCommand, VehicleMessage, AUTOPILOT_COMPONENT_ID,
};
use super::stats::{SequenceTracker, TimesyncStats};
use super::FlightClock;
use crate::sync::lock;
use crate::tlog::TlogSink;
use formation_sitl::plant::RigidBodyState;

/// PROTOCOL.md: commands are retried after 0.5 s, 3 times.
pub const COMMAND_TIMEOUT: Duration = Duration::from_millis(500);
/// Retransmissions after the first try.
pub const COMMAND_RETRIES: u8 = 3;
/// Largest UDP datagram.
pub const DATAGRAM_MAX: usize = 65_536;
/// ODOMETRY is preferred unless the fallback pair is this much newer (a vehicle that stopped
/// sending ODOMETRY but still sends LOCAL_POSITION_NED + ATTITUDE_QUATERNION).
const ODOMETRY_PREFERENCE: Duration = Duration::from_millis(50);
/// How many of our recent TIMESYNC requests an answer may match.
const TIMESYNC_OUTSTANDING: usize = 4;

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
        }
    }
}

/// Something received that does not fit the mission's vehicle on this link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IdentityProblem {
    /// An autopilot (component 1) with another system id talked on this link.
    UnexpectedSystem {
        /// The id it used.
        system_id: u8,
        /// From where.
        from: SocketAddr,
    },
    /// Two senders claim to be this vehicle's autopilot.
    Duplicate {
        /// The first one heard.
        first: SocketAddr,
        /// The other.
        second: SocketAddr,
    },
}

impl std::fmt::Display for IdentityProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IdentityProblem::UnexpectedSystem { system_id, from } => {
                write!(f, "an autopilot with system id {system_id} answered from {from}")
            }
            IdentityProblem::Duplicate { first, second } => {
                write!(f, "two autopilots claim this system id, at {first} and at {second}")
            }
        }
    }
}

/// A value and when it arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received<T> {
    /// The value.
    pub value: T,
    /// When its datagram was read.
    pub at: Instant,
}

/// Counters of one link, for `links.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LinkCounters {
    /// Datagrams received.
    pub datagrams_in: u64,
    /// Of those, datagrams read by the control thread's busy poll (the rest by the receive
    /// task).
    pub datagrams_polled: u64,
    /// Bytes received.
    pub bytes_in: u64,
    /// CRC-valid frames received.
    pub frames_in: u64,
    /// Frames whose payload did not decode (e.g. an unknown enum value).
    pub undecodable_frames: u64,
    /// Telemetry rejected (non-finite, non-unit quaternion, unknown frame), never used.
    pub rejected_telemetry: u64,
    /// The last rejection, in words.
    pub last_rejection: Option<String>,
    /// Frames from the vehicle's autopilot: received and lost (sequence gaps).
    pub autopilot_sequence: SequenceTracker,
    /// ODOMETRY samples accepted.
    pub odometry: u64,
    /// Telemetry older than what the link already holds (reordered, or read by the other of
    /// two readers a moment later), dropped.
    pub out_of_order_telemetry: u64,
    /// Datagrams sent.
    pub datagrams_out: u64,
    /// Frames sent.
    pub frames_out: u64,
    /// Sends that failed (buffer full, no route).
    pub send_errors: u64,
    /// Receive errors.
    pub receive_errors: u64,
    /// Commands sent (first tries).
    pub commands: u64,
    /// Command retransmissions.
    pub command_retries: u64,
    /// TIMESYNC round trips.
    pub timesync: TimesyncStats,
}

/// What the link knows about its vehicle.
#[derive(Debug, Clone, Default)]
pub struct LinkState {
    /// The last heartbeat of the vehicle's autopilot.
    pub heartbeat: Option<Received<Heartbeat>>,
    /// Where the autopilot's frames come from.
    pub autopilot_address: Option<SocketAddr>,
    /// The first identity problem seen.
    pub identity_problem: Option<IdentityProblem>,
    /// Newest ODOMETRY.
    pub odometry: Option<Received<StateSample>>,
    /// Newest LOCAL_POSITION_NED (with `attitude`, the state when ODOMETRY is missing or stale).
    pub local_position: Option<Received<LocalPosition>>,
    /// Newest ATTITUDE_QUATERNION (the other half of that fallback).
    pub attitude: Option<Received<AttitudeSample>>,
    /// Counters.
    pub counters: LinkCounters,
}

/// The newest usable state of a vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Telemetry {
    /// The state and its time on the vehicle's clock.
    pub sample: StateSample,
    /// When it arrived.
    pub received: Instant,
    /// From ODOMETRY (one consistent message) or the fallback pair.
    pub from_odometry: bool,
}

impl LinkState {
    /// The newest state: ODOMETRY when it is current, else LOCAL_POSITION_NED +
    /// ATTITUDE_QUATERNION (time and arrival of the older of the two).
    pub fn telemetry(&self) -> Option<Telemetry> {
        let fallback = match (&self.local_position, &self.attitude) {
            (Some(p), Some(a)) => Some(Telemetry {
                sample: StateSample {
                    state: RigidBodyState {
                        position_m: p.value.position_m,
                        velocity_mps: p.value.velocity_mps,
                        attitude: a.value.attitude,
                        angular_velocity_radps: a.value.angular_velocity_radps,
                    },
                    time_us: p.value.time_us.min(a.value.time_us),
                },
                received: p.at.min(a.at),
                from_odometry: false,
            }),
            _ => None,
        };
        let odometry = self.odometry.map(|o| Telemetry { sample: o.value, received: o.at, from_odometry: true });
        match (odometry, fallback) {
            (Some(o), Some(f)) if f.received > o.received + ODOMETRY_PREFERENCE => Some(f),
            (Some(o), _) => Some(o),
            (None, f) => f,
        }
    }
}

/// Wakes the control thread when telemetry arrives on any link (lockstep waits on it).
///
/// A waiter says how many arrivals it waits for, and an arrival wakes it only once that many
/// have come: the control thread waiting for three vehicles is woken once per tick, not three
/// times, and an arrival with nobody to wake makes no system call. On a small machine each
/// wake-up costs a context switch and can preempt the thread that should be running.
#[derive(Debug, Default)]
pub struct TelemetrySignal {
    state: Mutex<SignalState>,
    cond: Condvar,
}

#[derive(Debug, Default)]
struct SignalState {
    generation: u64,
    /// The generation a waiter wants woken at, if one is waiting.
    wake_at: Option<u64>,
}

impl TelemetrySignal {
    /// Counts an arrival and wakes the waiter if it has had the arrivals it waits for.
    pub fn notify(&self) {
        let wake = {
            let mut state = lock(&self.state);
            state.generation += 1;
            state.wake_at.is_some_and(|at| state.generation >= at)
        };
        if wake {
            self.cond.notify_all();
        }
    }

    /// The current generation.
    pub fn generation(&self) -> u64 {
        lock(&self.state).generation
    }

    /// Waits until `arrivals` (at least 1) have been counted since generation `seen`, or
    /// `timeout` passes; returns the generation. Ask for no more arrivals than can come: an
    /// arrival of a vehicle not waited for counts too, so asking for fewer only wakes early.
    pub fn wait_arrivals(&self, seen: u64, arrivals: u64, timeout: Duration) -> u64 {
        let target = seen.saturating_add(arrivals.max(1));
        let mut state = lock(&self.state);
        state.wake_at = Some(target);
        let (mut state, _) = match self.cond.wait_timeout_while(state, timeout, |s| s.generation < target) {
            Ok(r) => r,
            Err(poisoned) => poisoned.into_inner(),
        };
        state.wake_at = None;
        state.generation
    }
}

/// Why a command did not succeed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("vehicle {vehicle}: {command}: {failure}")]
pub struct CommandError {
    /// The vehicle.
    pub vehicle: u8,
    /// The command.
    pub command: VehicleCommand,
    /// What happened.
    pub failure: CommandFailure,
}

/// How a command failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandFailure {
    /// The vehicle answered with a refusal.
    #[error("refused with MAV_RESULT_{result_name}")]
    Refused {
        /// The result.
        result: MavResult,
        /// Its name.
        result_name: &'static str,
    },
    /// No COMMAND_ACK after every try.
    #[error("no COMMAND_ACK after {tries} tries {timeout_ms} ms apart")]
    NoAnswer {
        /// Tries made.
        tries: u8,
        /// Wait per try.
        timeout_ms: u64,
    },
    /// The vehicle's address is not known yet.
    #[error("its address is not known (no frame received from it yet)")]
    NoPeer,
    /// The link is closed.
    #[error("the link is closed")]
    Closed,
}

struct Shared {
    config: LinkConfig,
    clock: FlightClock,
    socket: ReceiveSocket,
    /// The same socket (a dup), for synchronous sends and busy-poll reads off the runtime.
    direct: std::net::UdpSocket,
    local_address: SocketAddr,
    peer: Mutex<Option<SocketAddr>>,
    sequence: AtomicU8,
    state: Mutex<LinkState>,
    tlog: Option<TlogSink>,
    signal: Arc<TelemetrySignal>,
    ack_waiter: Mutex<Option<(MavCmd, mpsc::UnboundedSender<MavResult>)>>,
    timesync_sent: Mutex<[i64; TIMESYNC_OUTSTANDING]>,
}

/// One vehicle's link. Cheap to clone (the clones share the socket and the tasks); the tasks
/// stop when the last clone is dropped.
#[derive(Clone)]
pub struct VehicleLink {
    shared: Arc<Shared>,
    _tasks: Arc<TaskGuard>,
}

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
        let shared = Arc::new(Shared {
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
            timesync_sent: Mutex::new([i64::MIN; TIMESYNC_OUTSTANDING]),
        });
        let tasks = vec![
            tokio::spawn(receive_loop(shared.clone())),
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

    /// The last heartbeat of the vehicle's autopilot.
    pub fn heartbeat(&self) -> Option<Received<Heartbeat>> {
        lock(&self.shared.state).heartbeat
    }

    /// Reads and handles every datagram already queued on the socket, on the calling thread,
    /// with `buffer` ([`DATAGRAM_MAX`] bytes, as the receive task's: a datagram longer than
    /// the buffer is truncated and fails its CRC); returns how many. For a control thread
    /// that busy-polls before its tick: a datagram whose receive task is not running yet (on
    /// a VM, waking a halted vCPU costs hundreds of µs) is handled at once. The receive task
    /// reads the same socket; whichever reader gets a datagram handles it the same way, and
    /// a sample older than the one held is dropped, so the two cannot reorder the telemetry.
    pub fn poll_receive(&self, buffer: &mut [u8]) -> usize {
        let mut handled = 0;
        loop {
            match self.shared.direct.recv_from(buffer) {
                Ok((length, from)) => {
                    handle_datagram(&self.shared, &buffer[..length], from, Instant::now(), Reader::Poll);
                    handled += 1;
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return handled,
                Err(_) => {
                    lock(&self.shared.state).counters.receive_errors += 1;
                    return handled;
                }
            }
        }
    }

    /// Encodes `messages` into one datagram (in `scratch`, reused by the caller so a tick does
    /// not allocate), sends it synchronously and records every frame in the tlog.
    /// Returns false when it could not be sent (counted).
    pub fn send_now(&self, scratch: &mut Vec<u8>, messages: &[MavMessage]) -> bool {
        send(&self.shared, scratch, messages)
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
        let shared = self.shared.clone();
        let vehicle = shared.config.vehicle_id;
        let error = move |failure| CommandError { vehicle, command, failure };
        let (tx, mut rx) = mpsc::unbounded_channel();
        let has_peer = self.peer().is_some();
        if has_peer {
            *lock(&shared.ack_waiter) = Some((command.mav_cmd(), tx));
            lock(&shared.state).counters.commands += 1;
            let mut scratch = Vec::with_capacity(64);
            send(&shared, &mut scratch, &[codec::command_long(vehicle, &command, 0)]);
        }
        async move {
            if !has_peer {
                return Err(error(CommandFailure::NoPeer));
            }
            let _clear = ClearWaiter(&shared);
            let mut scratch = Vec::with_capacity(64);
            for confirmation in 0..=COMMAND_RETRIES {
                if confirmation > 0 {
                    lock(&shared.state).counters.command_retries += 1;
                    send(&shared, &mut scratch, &[codec::command_long(vehicle, &command, confirmation)]);
                }
                let mut deadline = tokio::time::Instant::now() + COMMAND_TIMEOUT;
                loop {
                    match tokio::time::timeout_at(deadline, rx.recv()).await {
                        Ok(Some(result)) => match ack_meaning(result) {
                            (AckMeaning::Accepted, _) => return Ok(()),
                            (AckMeaning::InProgress, _) => deadline = tokio::time::Instant::now() + COMMAND_TIMEOUT,
                            (AckMeaning::Refused, result_name) => {
                                return Err(error(CommandFailure::Refused { result, result_name }))
                            }
                        },
                        Ok(None) => return Err(error(CommandFailure::Closed)),
                        Err(_elapsed) => break,
                    }
                }
            }
            Err(error(CommandFailure::NoAnswer {
                tries: COMMAND_RETRIES + 1,
                timeout_ms: COMMAND_TIMEOUT.as_millis() as u64,
            }))
        }
    }
}

struct ClearWaiter<'a>(&'a Shared);

impl Drop for ClearWaiter<'_> {
    fn drop(&mut self) {
        *lock(&self.0.ack_waiter) = None;
    }
}

fn send(shared: &Shared, scratch: &mut Vec<u8>, messages: &[MavMessage]) -> bool {
    let Some(peer) = *lock(&shared.peer) else {
        return false;
    };
    scratch.clear();
    let mut frames: [(usize, usize); 4] = [(0, 0); 4];
    let count = messages.len().min(frames.len());
    for (k, message) in messages.iter().take(count).enumerate() {
        let start = scratch.len();
        let sequence = shared.sequence.fetch_add(1, Ordering::Relaxed);
        codec::encode_into(scratch, shared.config.identity, sequence, message);
        frames[k] = (start, scratch.len());
    }
    let now = Instant::now();
    let ok = shared.direct.send_to(scratch, peer).is_ok();
    if let Some(tlog) = &shared.tlog {
        let data: &[u8] = scratch;
        tlog.append(shared.clock.unix_us(now), frames[..count].iter().map(|&(a, b)| &data[a..b]));
    }
    let mut state = lock(&shared.state);
    if ok {
        state.counters.datagrams_out += 1;
        state.counters.frames_out += count as u64;
    } else {
        state.counters.send_errors += 1;
    }
    ok
}

/// How far back a sample's time may jump and still be taken for a reordered datagram rather
/// than a vehicle that rebooted (its clock restarts at zero).
const REORDER_WINDOW_US: u64 = 1_000_000;

/// True when a sample at `time_us` is older than the held one at `held_us`, by less than the
/// reorder window: it is dropped so the newest state is never replaced by an older one.
fn older(held_us: Option<u64>, time_us: u64) -> bool {
    held_us.is_some_and(|held| time_us < held && held - time_us < REORDER_WINDOW_US)
}

/// The socket as the runtime sees it: registered for readability only. Every send goes
/// through the `direct` dup, and a registration for writability too (which
/// `tokio::net::UdpSocket` always makes) wakes the runtime each time a sent datagram frees its
/// buffer space: at 254 vehicles that was 254 wake-ups of the network thread per tick, each
/// preempting the control thread in the middle of its sends (`perf sched`: ~7 preemptions
/// a tick, tick p99 1.4–2.8 ms).
#[cfg(unix)]
type ReceiveSocket = tokio::io::unix::AsyncFd<std::net::UdpSocket>;
#[cfg(not(unix))]
type ReceiveSocket = tokio::net::UdpSocket;

#[cfg(unix)]
// tokio deprecates its safe constructors (tokio#8587) because an arbitrary `AsRawFd` may not
// own its descriptor, which could then be closed while registered. A `std::net::UdpSocket`
// owns its descriptor and is moved into the `AsyncFd`, which deregisters before dropping it:
// the case the constructor is sound for, without an `unsafe` block in this crate.
#[allow(deprecated)]
fn receive_socket(socket: std::net::UdpSocket) -> std::io::Result<ReceiveSocket> {
    tokio::io::unix::AsyncFd::with_interest(socket, tokio::io::Interest::READABLE)
}

#[cfg(not(unix))]
fn receive_socket(socket: std::net::UdpSocket) -> std::io::Result<ReceiveSocket> {
    tokio::net::UdpSocket::from_std(socket)
}

#[cfg(unix)]
async fn receive_from(socket: &ReceiveSocket, buffer: &mut [u8]) -> std::io::Result<(usize, SocketAddr)> {
    loop {
        let mut ready = socket.readable().await?;
        // `try_io` clears the readiness on WouldBlock (another reader, e.g. the busy poll,
        // took the datagram), so the next `readable` waits for a new one.
        if let Ok(result) = ready.try_io(|socket| socket.get_ref().recv_from(buffer)) {
            return result;
        }
    }
}

#[cfg(not(unix))]
async fn receive_from(socket: &ReceiveSocket, buffer: &mut [u8]) -> std::io::Result<(usize, SocketAddr)> {
    socket.recv_from(buffer).await
}

async fn receive_loop(shared: Arc<Shared>) {
    let mut buffer = vec![0u8; DATAGRAM_MAX];
    loop {
        match receive_from(&shared.socket, &mut buffer).await {
            Ok((length, from)) => handle_datagram(&shared, &buffer[..length], from, Instant::now(), Reader::Task),
            Err(_) => {
                lock(&shared.state).counters.receive_errors += 1;
                // Errors on an unconnected UDP socket are transient (e.g. ICMP); do not spin.
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        }
    }
}

/// Who read a datagram: the link's receive task, or a busy poll on the control thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Reader {
    Task,
    Poll,
}

/// One received datagram: tlog, identity checks, telemetry, ACKs, TIMESYNC.
fn handle_datagram(shared: &Shared, bytes: &[u8], from: SocketAddr, now: Instant, reader: Reader) {
    let vehicle = shared.config.vehicle_id;
    let unix_us = shared.clock.unix_us(now);
    let mut replies: Vec<MavMessage> = Vec::new();
    let mut odometry_arrived = false;
    let mut acks: Vec<(MavCmd, MavResult)> = Vec::new();
    let mut learned_peer = false;
    {
        let mut state = lock(&shared.state);
        state.counters.datagrams_in += 1;
        state.counters.datagrams_polled += u64::from(reader == Reader::Poll);
        state.counters.bytes_in += bytes.len() as u64;
        codec::decode_datagram(bytes, |frame| {
            if let Some(tlog) = &shared.tlog {
                tlog.append(unix_us, [frame.bytes()]);
            }
            state.counters.frames_in += 1;
            let system_id = frame.header.system_id;
            let from_autopilot = frame.header.component_id == AUTOPILOT_COMPONENT_ID;
            if from_autopilot && system_id != u32::from(vehicle) {
                if state.identity_problem.is_none() {
                    state.identity_problem = Some(IdentityProblem::UnexpectedSystem {
                        system_id: u8::try_from(system_id).unwrap_or(u8::MAX),
                        from,
                    });
                }
                return;
            }
            if !from_autopilot || system_id != u32::from(vehicle) {
                // Another component of the vehicle (camera, gimbal) or a stray sender.
                return;
            }
            match state.autopilot_address {
                None => {
                    state.autopilot_address = Some(from);
                    learned_peer = true;
                }
                Some(first) if first != from => {
                    if state.identity_problem.is_none() {
                        state.identity_problem = Some(IdentityProblem::Duplicate { first, second: from });
                    }
                    return;
                }
                Some(_) => {}
            }
            state.counters.autopilot_sequence.record(frame.header.sequence);
            let message = match frame.message {
                Ok(m) => m,
                Err(_) => {
                    state.counters.undecodable_frames += 1;
                    return;
                }
            };
            match interpret(&message) {
                Ok(VehicleMessage::Heartbeat(h)) => state.heartbeat = Some(Received { value: h, at: now }),
                Ok(VehicleMessage::Odometry(sample)) => {
                    if older(state.odometry.map(|o| o.value.time_us), sample.time_us) {
                        state.counters.out_of_order_telemetry += 1;
                        return;
                    }
                    state.counters.odometry += 1;
                    state.odometry = Some(Received { value: sample, at: now });
                    odometry_arrived = true;
                }
                Ok(VehicleMessage::LocalPosition(position)) => {
                    if older(state.local_position.map(|p| p.value.time_us), position.time_us) {
                        state.counters.out_of_order_telemetry += 1;
                        return;
                    }
                    state.local_position = Some(Received { value: position, at: now });
                }
                Ok(VehicleMessage::AttitudeQuaternion(attitude)) => {
                    if older(state.attitude.map(|a| a.value.time_us), attitude.time_us) {
                        state.counters.out_of_order_telemetry += 1;
                        return;
                    }
                    state.attitude = Some(Received { value: attitude, at: now });
                }
                Ok(VehicleMessage::CommandAck { command, result, target_system, target_component }) => {
                    let ours = (target_system == 0 || target_system == shared.config.identity.system_id)
                        && (target_component == 0 || target_component == shared.config.identity.component_id);
                    if ours {
                        acks.push((command, result));
                    }
                }
                Ok(VehicleMessage::Timesync { tc1, ts1, target_system }) => {
                    if tc1 == 0 {
                        replies.push(codec::timesync_answer(vehicle, shared.clock.ns(now), ts1));
                    } else if target_system == 0 || target_system == shared.config.identity.system_id {
                        let ours = lock(&shared.timesync_sent).contains(&ts1);
                        if ours {
                            state.counters.timesync.record_answer(tc1, ts1, shared.clock.ns(now));
                        }
                    }
                }
                Ok(VehicleMessage::Other { .. }) => {}
                Err(rejection) => {
                    state.counters.rejected_telemetry += 1;
                    state.counters.last_rejection = Some(rejection.to_string());
                }
            }
        });
    }
    if learned_peer {
        let mut peer = lock(&shared.peer);
        if peer.is_none() {
            *peer = Some(from);
        }
    }
    if odometry_arrived {
        shared.signal.notify();
    }
    if !acks.is_empty() {
        if let Some((waiting_for, tx)) = lock(&shared.ack_waiter).as_ref() {
            for (command, result) in acks {
                if command == *waiting_for {
                    let _ = tx.send(result);
                }
            }
        }
    }
    if !replies.is_empty() {
        let mut scratch = Vec::with_capacity(64);
        send(shared, &mut scratch, &replies);
    }
}

async fn heartbeat_loop(shared: Arc<Shared>) {
    let mut interval = tokio::time::interval(shared.config.heartbeat_period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut scratch = Vec::with_capacity(32);
    let heartbeat = codec::companion_heartbeat();
    loop {
        // The first tick is immediate: a vehicle that waits for a peer learns us at once.
        interval.tick().await;
        send(&shared, &mut scratch, std::slice::from_ref(&heartbeat));
    }
}

async fn timesync_loop(shared: Arc<Shared>) {
    let mut interval = tokio::time::interval(shared.config.timesync_period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut scratch = Vec::with_capacity(32);
    let mut slot = 0;
    loop {
        interval.tick().await;
        let now_ns = shared.clock.ns(Instant::now()).max(1);
        lock(&shared.timesync_sent)[slot] = now_ns;
        slot = (slot + 1) % TIMESYNC_OUTSTANDING;
        send(&shared, &mut scratch, &[codec::timesync_request(shared.config.vehicle_id, now_ns)]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{MavEstimatorType, MavFrame, ODOMETRY_DATA};

    fn odometry(time_us: u64, north_m: f32) -> MavMessage {
        let mut unknown = [0.0f32; 21];
        unknown[0] = f32::NAN;
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: time_us,
            x: north_m,
            q: [1.0, 0.0, 0.0, 0.0],
            pose_covariance: unknown,
            velocity_covariance: unknown,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_AUTOPILOT,
            quality: 100,
            ..Default::default()
        })
    }

    #[test]
    fn the_signal_wakes_its_waiter_once_the_arrivals_it_waits_for_have_come() {
        let signal = Arc::new(TelemetrySignal::default());
        // With nobody waiting an arrival is only counted.
        signal.notify();
        let seen = signal.generation();
        assert_eq!(seen, 1);
        let notifier = signal.clone();
        let arrivals = std::thread::spawn(move || {
            for _ in 0..3 {
                std::thread::sleep(Duration::from_millis(5));
                notifier.notify();
            }
        });
        // Three arrivals asked for: not woken before the third (or the 5 s timeout).
        let started = Instant::now();
        let generation = signal.wait_arrivals(seen, 3, Duration::from_secs(5));
        assert!(started.elapsed() < Duration::from_secs(4), "woken by the arrivals, not the timeout");
        assert_eq!(generation, seen + 3);
        arrivals.join().unwrap();
        // More asked for than come: the timeout ends the wait, with what did come.
        let generation = signal.wait_arrivals(seen, 10, Duration::from_millis(30));
        assert_eq!(generation, seen + 3);
        // Zero arrivals asked for is one.
        let notifier = signal.clone();
        let one = std::thread::spawn(move || notifier.notify());
        let generation = signal.wait_arrivals(seen + 3, 0, Duration::from_secs(5));
        assert_eq!(generation, seen + 4);
        one.join().unwrap();
    }

    /// Polls until a datagram was handled, or panics after 2 s.
    fn poll_one(link: &VehicleLink, buffer: &mut [u8]) {
        let deadline = Instant::now() + Duration::from_secs(2);
        while link.poll_receive(buffer) == 0 {
            assert!(Instant::now() < deadline, "no datagram reached the link");
            std::thread::yield_now();
        }
    }

    // A current-thread runtime runs the link's own receive task only at an `.await`, and this
    // test never awaits: every datagram is read by `poll_receive`.
    #[tokio::test(flavor = "current_thread")]
    async fn polled_telemetry_is_handled_on_the_calling_thread_and_never_goes_back_in_time() {
        let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let companion = Identity { system_id: 245, component_id: 191 };
        let config = LinkConfig::new(1, companion, Some(vehicle.local_addr().unwrap()));
        let signal = Arc::new(TelemetrySignal::default());
        let link = VehicleLink::start(socket, config, FlightClock::start(), None, signal.clone()).unwrap();
        let autopilot = Identity { system_id: 1, component_id: 1 };
        let mut buffer = vec![0u8; DATAGRAM_MAX];
        let send = |sequence: u8, message: MavMessage| {
            let mut bytes = Vec::new();
            codec::encode_into(&mut bytes, autopilot, sequence, &message);
            vehicle.send_to(&bytes, link.local_address()).unwrap();
        };

        let generation = signal.generation();
        send(0, odometry(2_000_000, 3.0));
        poll_one(&link, &mut buffer);
        let telemetry = link.telemetry().expect("the sample is in");
        assert_eq!(telemetry.sample.time_us, 2_000_000);
        assert!((telemetry.sample.state.position_m.y - 3.0).abs() < 1e-6, "north is ENU y");
        assert_eq!(signal.generation(), generation + 1, "the control thread's signal was raised");

        // 1 ms older (a reordered datagram): dropped and counted.
        send(1, odometry(1_999_000, 9.0));
        poll_one(&link, &mut buffer);
        assert_eq!(link.telemetry().unwrap().sample.time_us, 2_000_000);
        assert_eq!(link.state().counters.out_of_order_telemetry, 1);
        assert_eq!(link.state().counters.odometry, 1);

        // Newer: taken.
        send(2, odometry(2_001_000, 4.0));
        poll_one(&link, &mut buffer);
        assert_eq!(link.telemetry().unwrap().sample.time_us, 2_001_000);

        // Far older than the reorder window: the vehicle rebooted, its clock restarted.
        send(3, odometry(1_000, 0.5));
        poll_one(&link, &mut buffer);
        assert_eq!(link.telemetry().unwrap().sample.time_us, 1_000);
        assert_eq!(link.state().counters.out_of_order_telemetry, 1);
        assert_eq!(link.state().counters.datagrams_in, 4);
        assert_eq!(link.state().counters.datagrams_polled, 4);
    }
}
