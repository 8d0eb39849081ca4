//! One vehicle's link: its own UDP socket, a tokio task that receives and decodes every
//! datagram (`receive`), heartbeat (1 Hz) and TIMESYNC tasks, commands with retries
//! ([`super::command`]), and the newest telemetry ([`super::state`]), shared with the control
//! thread; what the clones and tasks share, and how it sends, is in `shared`.
//!
//! The control thread sends setpoints synchronously through a clone of the same socket
//! (one `sendto` per vehicle per tick, both setpoints in one datagram), so a tick never waits
//! for the async runtime. Locks are held for copies only, never across an `.await`.
//! Dropping the last clone of a [`VehicleLink`] aborts its tasks.

use std::net::SocketAddr;
use std::sync::Arc;

use mavlink::dialects::common::MavMessage;
use tokio::task::JoinHandle;

use super::battery::BatteryReading;
use super::codec::{self, Heartbeat, VehicleCommand};
use super::command::CommandError;
use super::shared::{LinkConfig, LinkShared};
use super::signal::TelemetrySignal;
use super::state::{LinkState, Received, SpoofingAlarm, Telemetry, TickSnapshot};
use super::{command, receive, CompanionClock};
use crate::sync::lock;
use crate::tlog::TlogSink;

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
        clock: CompanionClock,
        tlog: Option<TlogSink>,
        signal: Arc<TelemetrySignal>,
    ) -> std::io::Result<VehicleLink> {
        let shared = Arc::new(LinkShared::new(socket, config, clock, tlog, signal)?);
        let tasks = vec![
            tokio::spawn(receive::receive_loop(shared.clone())),
            tokio::spawn(heartbeat_loop(shared.clone())),
            tokio::spawn(timesync_loop(shared.clone())),
        ];
        Ok(VehicleLink { shared, _tasks: Arc::new(TaskGuard(tasks)) })
    }

    pub(crate) fn vehicle_id(&self) -> u8 {
        self.shared.config.vehicle_id
    }

    /// The vehicle's name in messages and records: `NAME/ID` on a mission's network, else
    /// its system id.
    pub(crate) fn vehicle_name(&self) -> String {
        self.vehicle_label().to_string()
    }

    /// [`VehicleLink::vehicle_name`] as records carry it.
    pub(crate) fn vehicle_label(&self) -> crate::mission::VehicleName {
        self.shared.config.label()
    }

    /// The local address of the link's socket.
    pub fn local_address(&self) -> SocketAddr {
        self.shared.local_address
    }

    /// Where the link sends, once known.
    pub(crate) fn peer(&self) -> Option<SocketAddr> {
        *lock(&self.shared.peer)
    }

    /// A copy of everything the link knows.
    pub fn state(&self) -> LinkState {
        lock(&self.shared.state).clone()
    }

    /// The newest usable state of the vehicle.
    pub(crate) fn telemetry(&self) -> Option<Telemetry> {
        lock(&self.shared.state).telemetry()
    }

    /// What the control tick reads of the link for its vehicle (telemetry, spoofing alarm,
    /// heartbeat, delay estimate, gate count), under one take of the state lock.
    pub(crate) fn tick_snapshot(&self) -> TickSnapshot {
        lock(&self.shared.state).tick_snapshot()
    }

    /// The vehicle's battery as SYS_STATUS and BATTERY_STATUS last reported it; `None` before
    /// either reported a usable value (a vehicle without a battery monitor never does).
    pub fn battery(&self) -> Option<BatteryReading> {
        lock(&self.shared.state).battery()
    }

    /// The second sequence stream seen on this link, if one was.
    pub(crate) fn spoofing(&self) -> Option<SpoofingAlarm> {
        lock(&self.shared.state).spoofing
    }

    /// The last heartbeat of the vehicle's autopilot.
    pub(crate) fn heartbeat(&self) -> Option<Received<Heartbeat>> {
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
    pub(crate) fn send_now(&self, scratch: &mut Vec<u8>, messages: &[MavMessage]) -> bool {
        self.shared.send(scratch, messages, None)
    }

    /// [`VehicleLink::send_now`] for a tick's setpoints: `messages[0]` is the position
    /// setpoint, which answers the sample of `answers_us` (vehicle clock) after the companion
    /// held it `held_us`; both are remembered to match the vehicle's report of the setpoint
    /// in effect (the loop delay, [`crate::link::echo`]).
    pub(crate) fn send_setpoints(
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
    pub(crate) fn request_params(&self, ids: &[&str]) -> bool {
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
    pub(crate) fn request_timesync(&self) -> bool {
        self.shared.send_timesync_request(&mut Vec::with_capacity(32))
    }

    /// Sends `command` at once (the first try goes out before this returns, so a caller that
    /// holds the lockstep clock knows when it was sent) and returns a future that waits for
    /// its COMMAND_ACK: PROTOCOL.md's 0.5 s timeout, 3 retransmissions with `confirmation`
    /// incremented, every MAV_RESULT handled by name; `IN_PROGRESS` extends the wait without
    /// a retransmission. One command at a time per link (ACKs carry only the command id).
    pub(crate) fn command(
        &self,
        command: VehicleCommand,
    ) -> impl std::future::Future<Output = Result<(), CommandError>> + Send + 'static {
        command::command(self.shared.clone(), command)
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
