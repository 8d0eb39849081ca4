//! N simulated vehicles on one simulated clock, each a MAVLink endpoint on its own UDP
//! socket: the shell around [`crate::endpoint`] and [`crate::vehicle`]. [`start`] binds every
//! socket, spawns the world on its own thread (a single-threaded tokio runtime, so the
//! caller's runtime is never starved and "vehicles per core" means one core) and returns a
//! [`WorldHandle`] with the bound addresses.
//!
//! # One tick
//! At simulated time `t` (a multiple of `dt`), for every vehicle: deliver the datagrams whose
//! (fault-delayed) time has come, apply scripted faults, run the autopilot's automatic
//! transitions, send the telemetry due at `t` (the state at `t`), then, in lockstep, wait for
//! the setpoints of `t` (below), and finally step PD + actuators + rigid body + ground contact
//! from `t` to `t + dt` with the commands held over the step.
//!
//! # Pacing
//! - [`Pacing::Realtime`]: absolute deadlines. Tick `k` runs once the wall clock has passed
//!   `start + k·dt`; the world sleeps until the next deadline and, when it was late, runs the
//!   missed ticks at once (burst). Simulated time is therefore always `floor(elapsed/dt)·dt`,
//!   with no accumulated drift; it can only lag while the CPU cannot keep up, which
//!   [`WorldStats::max_lag_s`] reports.
//! - [`Pacing::Lockstep`]: simulated time advances as fast as the CPU allows, except that it
//!   waits for the client. The barrier follows each vehicle's ODOMETRY stream: when a vehicle
//!   whose setpoint stream is alive (a valid setpoint within the offboard-loss timeout, in any
//!   mode) sends ODOMETRY stamped `t`, time does not pass `t` until a
//!   SET_POSITION_TARGET_LOCAL_NED with `time_boot_ms ≥ t/1 ms` has *arrived* for it (and a
//!   SET_ATTITUDE_TARGET likewise if its stream carries attitudes). A client that sets
//!   ODOMETRY to its guidance period (511) and answers each sample with setpoints stamped with
//!   the sample's time therefore closes the loop exactly as an offline simulation would: the
//!   command computed from the state at `t` acts over `[t, t + P)`. (With link latency the
//!   barrier is raised when the delayed sample actually goes out, and a lost sample raises
//!   none: the loop then sees the latency and the loss, deterministically.) Vehicles without a stream
//!   do not hold time back. A vehicle whose setpoints do not come within
//!   [`LockstepConfig::stall_timeout_s`] of wall time is marked stalled and not waited for
//!   until a setpoint for the current tick arrives again (so a vanished client costs one
//!   timeout, then its vehicle falls into the offboard-loss failsafe in simulated time). While
//!   time stands still, each vehicle sends a heartbeat and its state every
//!   [`LockstepConfig::keepalive_s`] of wall time (around the fault layer). By default
//!   ([`LockstepStart::WhenAllHaveSetpoints`]) the clock stays at 0 until every vehicle has
//!   received a setpoint, so the whole flight, warm-up included, is on the lockstep clock. Given the same client behaviour, two runs
//!   produce bit-identical telemetry; `sitl/LOCKSTEP.md` says what the client must do.
//!
//! Link faults act per vehicle link and direction on simulated time; in lockstep the barrier
//! looks at datagrams as they arrive, before the fault layer, so a delayed or lost setpoint
//! still releases it (and acts late, or never, as the fault says).

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::{UnitQuaternion, Vector3, Vector6};
use tokio::sync::{mpsc, oneshot, Notify};

use crate::airframe::ROTOR_COUNT;
use crate::autopilot::{AutopilotConfig, FlightMode, VehicleStatus};
use crate::codec::{decode_datagram, Datagram};
use crate::disturbance::Disturbance;
use crate::endpoint::{setpoint_stamps, DropCounters, Endpoint, EndpointConfig, Outbound, To, VehicleView};
use crate::faults::{FaultError, FaultyLink, LinkFaults, LinkStats, ScriptedFault};
use crate::geodesy::{GeodeticOrigin, OriginError};
use crate::onboard;
use crate::plant::{apply_ground_contact, RigidBodyState, GRAVITY_MPS2};
use crate::telemetry::{RateError, TelemetryConfig};
use crate::vehicle::{VehicleModel, VehicleState};

/// Snapshots are published every this much simulated time (and whenever time stands still).
const SNAPSHOT_PERIOD_US: u64 = 10_000;
/// Wall time a lockstep world still waits at t = 0 once its start condition holds, for the
/// rest of the first setpoints (sent together, but on several sockets).
const START_GRACE: Duration = Duration::from_millis(20);
/// Capacity of the queue from the receive tasks to the world (datagrams).
const INBOUND_QUEUE: usize = 8192;
/// In real time, the last part of each wait is a thread sleep rather than tokio's 1 ms timer.
const PRECISE_WAIT: Duration = Duration::from_micros(1500);
/// Largest UDP payload.
const DATAGRAM_MAX: usize = 65_536;

/// One simulated vehicle.
#[derive(Debug, Clone)]
pub struct VehicleConfig {
    /// MAVLink system id, 1..=255, unique (vehicle i has id i).
    pub system_id: u8,
    /// Airframe, PD gains, actuators, integrator.
    pub model: VehicleModel,
    /// Spawn position, ENU (on the ground: z = 0).
    pub initial_position_m: Vector3<f64>,
    /// Spawn attitude, body RFU → ENU.
    pub initial_attitude: UnitQuaternion<f64>,
    /// Address to bind (port 0: ephemeral; PROTOCOL: 14580 + i - 1).
    pub bind: SocketAddr,
    /// Peer always sent telemetry (PROTOCOL: 14540 + i - 1), `None` to wait for one.
    pub peer: Option<SocketAddr>,
}

/// When a lockstep world starts its clock. Until then t = 0, and every vehicle sends
/// keepalives (heartbeat and state) and answers commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LockstepStart {
    /// At once (e.g. a benchmark without a client).
    Immediately,
    /// When the first setpoint reaches any vehicle.
    OnFirstSetpoint,
    /// When every vehicle has received a setpoint: a mission that flies all its vehicles
    /// starts them on the same tick whatever order their first setpoints arrive in.
    #[default]
    WhenAllHaveSetpoints,
}

/// Lockstep settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LockstepConfig {
    /// When the clock starts.
    pub start: LockstepStart,
    /// Wall time to wait for a vehicle's setpoints before running without them.
    pub stall_timeout_s: f64,
    /// Wall period of heartbeat + state while simulated time stands still.
    pub keepalive_s: f64,
}

impl Default for LockstepConfig {
    fn default() -> Self {
        Self { start: LockstepStart::WhenAllHaveSetpoints, stall_timeout_s: 1.0, keepalive_s: 0.2 }
    }
}

/// How simulated time relates to wall time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// Simulated time follows the wall clock (absolute deadlines).
    Realtime,
    /// Simulated time waits for the client's setpoints (see the module documentation).
    Lockstep(LockstepConfig),
}

/// Everything about a world.
#[derive(Debug, Clone)]
pub struct WorldConfig {
    /// The vehicles.
    pub vehicles: Vec<VehicleConfig>,
    /// Physics and PD step (the paper: 0.001 s); a whole number of microseconds.
    pub dt_s: f64,
    /// Real time or lockstep.
    pub pacing: Pacing,
    /// Default telemetry rates (clients change them with 511).
    pub telemetry: TelemetryConfig,
    /// Impairments of every link.
    pub link_faults: LinkFaults,
    /// Scripted faults.
    pub script: Vec<ScriptedFault>,
    /// Offboard loss timeout (PX4 `COM_OF_LOSS_T`, 1 s).
    pub offboard_loss_timeout_s: f64,
    /// External disturbance on every vehicle (`Disturbance::None` for plain clients).
    pub disturbance: Disturbance,
    /// Stop by itself at this simulated time; `None` runs until [`WorldHandle::shutdown`].
    pub duration_s: Option<f64>,
    /// Where the local frame's origin is on Earth (GLOBAL_POSITION_INT, HOME_POSITION).
    pub origin: GeodeticOrigin,
}

impl WorldConfig {
    /// A real-time world of `vehicles` with the defaults: 1 kHz physics, PX4 telemetry rates,
    /// perfect links, no script, 1 s offboard loss timeout, no disturbance, no end.
    pub fn new(vehicles: Vec<VehicleConfig>) -> Self {
        Self {
            vehicles,
            dt_s: 0.001,
            pacing: Pacing::Realtime,
            telemetry: TelemetryConfig::default(),
            link_faults: LinkFaults::default(),
            script: Vec::new(),
            offboard_loss_timeout_s: 1.0,
            disturbance: Disturbance::None,
            duration_s: None,
            origin: GeodeticOrigin::default(),
        }
    }
}

/// Why a world cannot start or failed.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    /// No vehicle.
    #[error("a world needs at least one vehicle")]
    NoVehicles,
    /// System id 0 (broadcast) cannot be a vehicle's.
    #[error("system id 0 is the broadcast id: vehicle system ids must lie in 1..=255")]
    SystemIdZero,
    /// Two vehicles with one system id.
    #[error("system id {system_id} is used by two vehicles: system ids must be unique")]
    DuplicateSystemId {
        /// The duplicate.
        system_id: u8,
    },
    /// A numeric setting out of range.
    #[error("{name} = {value}: {allowed}")]
    InvalidSetting {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What is allowed.
        allowed: &'static str,
    },
    /// A scripted fault that cannot apply.
    #[error("scripted fault {fault:?}: {reason}")]
    Script {
        /// The fault.
        fault: ScriptedFault,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A telemetry rate out of range.
    #[error(transparent)]
    Telemetry(#[from] RateError),
    /// A link fault setting out of range.
    #[error(transparent)]
    LinkFaults(#[from] FaultError),
    /// The origin is not a place on Earth the map can use.
    #[error(transparent)]
    Origin(#[from] OriginError),
    /// A socket could not be bound.
    #[error("cannot bind UDP {address} for system {system_id}: {source}")]
    Bind {
        /// The vehicle.
        system_id: u8,
        /// The address.
        address: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// The world's thread or runtime could not be created.
    #[error("cannot start the world's thread or runtime: {0}")]
    Runtime(std::io::Error),
    /// The world's thread ended without a result (it panicked).
    #[error("the world's thread ended abnormally")]
    WorldThread,
}

/// The state of one vehicle as the world last published it.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleSnapshot {
    /// System id.
    pub system_id: u8,
    /// Simulated time of the sample.
    pub time_s: f64,
    /// Rigid-body state (ENU / RFU).
    pub state: RigidBodyState,
    /// Rotor thrusts.
    pub rotor_thrust_n: Vector6<f64>,
    /// Armed.
    pub armed: bool,
    /// Flight mode.
    pub mode: FlightMode,
    /// Heartbeat status.
    pub status: VehicleStatus,
    /// In ground contact.
    pub landed: bool,
    /// Received-traffic counters.
    pub counters: DropCounters,
}

/// What one vehicle's link saw over the run.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleStats {
    /// System id.
    pub system_id: u8,
    /// Bound address.
    pub address: SocketAddr,
    /// Received-traffic counters (drops by reason).
    pub counters: DropCounters,
    /// Datagrams sent.
    pub datagrams_sent: u64,
    /// Sends the OS refused (buffer full, unreachable).
    pub send_errors: u64,
    /// Commands answered.
    pub commands: u64,
    /// Fault layer, vehicle ← clients.
    pub inbound: LinkStats,
    /// Fault layer, vehicle → clients.
    pub outbound: LinkStats,
    /// Lockstep barriers given up on after the stall timeout.
    pub lockstep_stalls: u64,
}

/// Summary of a finished run.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldStats {
    /// Simulated time reached.
    pub sim_time_s: f64,
    /// Wall time from the first tick to the end.
    pub wall_time_s: f64,
    /// Physics steps (of all vehicles together: ticks).
    pub ticks: u64,
    /// Real time: the largest lag of simulated behind wall time (CPU overrun); lockstep: 0.
    pub max_lag_s: f64,
    /// Lockstep: wall time spent waiting for clients.
    pub lockstep_wait_s: f64,
    /// Per vehicle.
    pub vehicles: Vec<VehicleStats>,
}

impl WorldStats {
    /// Simulated seconds per wall second.
    pub fn real_time_factor(&self) -> f64 {
        if self.wall_time_s > 0.0 {
            self.sim_time_s / self.wall_time_s
        } else {
            0.0
        }
    }
}

#[derive(Debug)]
struct Shared {
    shutdown: AtomicBool,
    wake: Notify,
    sim_time_us: AtomicU64,
    snapshots: Mutex<Vec<VehicleSnapshot>>,
}

/// A running world. Dropping it shuts the world down.
#[derive(Debug)]
pub struct WorldHandle {
    /// Bound address of each vehicle, in the order of [`WorldConfig::vehicles`].
    pub addresses: Vec<SocketAddr>,
    shared: Arc<Shared>,
    result: Option<oneshot::Receiver<WorldStats>>,
    thread: Option<JoinHandle<()>>,
}

impl WorldHandle {
    /// Asks the world to stop after the current tick.
    pub fn shutdown(&self) {
        self.shared.shutdown.store(true, Ordering::SeqCst);
        self.shared.wake.notify_one();
    }

    /// Simulated time now.
    pub fn sim_time_s(&self) -> f64 {
        self.shared.sim_time_us.load(Ordering::SeqCst) as f64 * 1e-6
    }

    /// The vehicles as last published (every 10 ms of simulated time, and while waiting).
    pub fn snapshot(&self) -> Vec<VehicleSnapshot> {
        match self.shared.snapshots.lock() {
            Ok(s) => s.clone(),
            Err(poisoned) => poisoned.into_inner().clone(),
        }
    }

    /// Waits for the end of the run (by [`WorldConfig::duration_s`] or after
    /// [`WorldHandle::shutdown`]) and returns its statistics.
    pub async fn join(mut self) -> Result<WorldStats, SitlError> {
        let receiver = self.result.take().ok_or(SitlError::WorldThread)?;
        let stats = receiver.await.map_err(|_| SitlError::WorldThread);
        if let Some(thread) = self.thread.take() {
            // The thread has sent its result and only tears its runtime down now.
            let _ = tokio::task::spawn_blocking(move || thread.join()).await;
        }
        stats
    }

    /// [`WorldHandle::join`] for callers without a runtime.
    pub fn join_blocking(mut self) -> Result<WorldStats, SitlError> {
        let receiver = self.result.take().ok_or(SitlError::WorldThread)?;
        let stats = receiver.blocking_recv().map_err(|_| SitlError::WorldThread);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        stats
    }
}

impl Drop for WorldHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Validates `config`, binds every vehicle's socket and starts the world on its own thread.
/// Returns once the sockets are bound; the world runs until [`WorldHandle::shutdown`] or
/// [`WorldConfig::duration_s`].
pub async fn start(config: WorldConfig) -> Result<WorldHandle, SitlError> {
    start_blocking(config)
}

/// [`start`] for callers without a runtime (examples, benchmarks). Does not block for long:
/// it binds the sockets and spawns the thread.
pub fn start_blocking(config: WorldConfig) -> Result<WorldHandle, SitlError> {
    let dt_us = validate(&config)?;
    let mut sockets = Vec::with_capacity(config.vehicles.len());
    let mut addresses = Vec::with_capacity(config.vehicles.len());
    for vehicle in &config.vehicles {
        let bind_error = |source| SitlError::Bind { system_id: vehicle.system_id, address: vehicle.bind, source };
        let socket = std::net::UdpSocket::bind(vehicle.bind).map_err(bind_error)?;
        socket.set_nonblocking(true).map_err(bind_error)?;
        addresses.push(socket.local_addr().map_err(bind_error)?);
        sockets.push(socket);
    }
    let shared = Arc::new(Shared {
        shutdown: AtomicBool::new(false),
        wake: Notify::new(),
        sim_time_us: AtomicU64::new(0),
        snapshots: Mutex::new(Vec::new()),
    });
    let (result_tx, result_rx) = oneshot::channel();
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().map_err(SitlError::Runtime)?;
    let world_shared = shared.clone();
    let world_addresses = addresses.clone();
    let thread = std::thread::Builder::new()
        .name("formation-sitl-world".into())
        .spawn(move || {
            let stats = runtime.block_on(run(config, dt_us, sockets, world_addresses, world_shared));
            let _ = result_tx.send(stats);
        })
        .map_err(SitlError::Runtime)?;
    tracing::info!(vehicles = addresses.len(), ?addresses, "SITL world started");
    Ok(WorldHandle { addresses, shared, result: Some(result_rx), thread: Some(thread) })
}

fn setting(name: &'static str, value: f64, ok: bool, allowed: &'static str) -> Result<(), SitlError> {
    if ok {
        Ok(())
    } else {
        Err(SitlError::InvalidSetting { name, value, allowed })
    }
}

/// Checks the configuration; returns `dt` in µs.
fn validate(config: &WorldConfig) -> Result<u64, SitlError> {
    if config.vehicles.is_empty() {
        return Err(SitlError::NoVehicles);
    }
    let mut seen = [false; 256];
    for vehicle in &config.vehicles {
        if vehicle.system_id == 0 {
            return Err(SitlError::SystemIdZero);
        }
        if std::mem::replace(&mut seen[usize::from(vehicle.system_id)], true) {
            return Err(SitlError::DuplicateSystemId { system_id: vehicle.system_id });
        }
        let p = vehicle.initial_position_m;
        setting("initial_position_m", p.norm(), p.iter().all(|x| x.is_finite()), "must be finite")?;
    }
    let dt = config.dt_s;
    let dt_us = (dt * 1e6).round();
    setting(
        "dt_s",
        dt,
        dt.is_finite() && (1.0..=100_000.0).contains(&dt_us) && (dt_us * 1e-6 - dt).abs() < 1e-12,
        "must be a whole number of microseconds in [1e-6, 0.1] s",
    )?;
    setting(
        "offboard_loss_timeout_s",
        config.offboard_loss_timeout_s,
        config.offboard_loss_timeout_s.is_finite() && config.offboard_loss_timeout_s > 0.0,
        "must be finite and > 0",
    )?;
    if let Some(d) = config.duration_s {
        setting("duration_s", d, d.is_finite() && d > 0.0, "must be finite and > 0")?;
    }
    if let Pacing::Lockstep(l) = config.pacing {
        setting(
            "stall_timeout_s",
            l.stall_timeout_s,
            l.stall_timeout_s.is_finite() && l.stall_timeout_s > 0.0,
            "must be finite and > 0",
        )?;
        setting(
            "keepalive_s",
            l.keepalive_s,
            l.keepalive_s.is_finite() && l.keepalive_s > 0.0,
            "must be finite and > 0",
        )?;
    }
    config.telemetry.validate()?;
    config.link_faults.validate()?;
    config.origin.validate()?;
    for fault in &config.script {
        if !config.vehicles.iter().any(|v| v.system_id == fault.system_id()) {
            return Err(SitlError::Script { fault: *fault, reason: "no vehicle has this system id" });
        }
        match *fault {
            ScriptedFault::LinkDown { from_s, to_s, .. } => {
                if !(from_s.is_finite() && to_s.is_finite() && 0.0 <= from_s && from_s < to_s) {
                    return Err(SitlError::Script {
                        fault: *fault,
                        reason: "times must be finite with 0 ≤ from_s < to_s",
                    });
                }
            }
            ScriptedFault::RotorFailure { rotor, at_s, .. } => {
                if rotor >= ROTOR_COUNT {
                    return Err(SitlError::Script { fault: *fault, reason: "rotors are numbered 0..6" });
                }
                if !(at_s.is_finite() && at_s >= 0.0) {
                    return Err(SitlError::Script { fault: *fault, reason: "at_s must be finite and ≥ 0" });
                }
            }
        }
    }
    Ok(dt_us as u64)
}

fn seconds_to_us(s: f64) -> u64 {
    (s * 1e6).round().max(0.0) as u64
}

/// A datagram on its way out through the fault layer; `odometry_ms` is set for scheduled
/// ODOMETRY in lockstep, whose sending raises the barrier.
#[derive(Debug, Clone)]
struct Queued {
    to: SocketAddr,
    bytes: Vec<u8>,
    odometry_ms: Option<u32>,
}

/// ODOMETRY's message id.
const ODOMETRY_ID: u32 = 331;

/// A datagram as received, decoded, on its way through the fault layer.
#[derive(Debug, Clone)]
struct Arrival {
    from: SocketAddr,
    datagram: Datagram,
}

struct Inbound {
    vehicle: usize,
    arrival: Arrival,
}

struct SimVehicle {
    system_id: u8,
    disturbance_index: usize,
    model: VehicleModel,
    state: VehicleState,
    landed: bool,
    endpoint: Endpoint,
    socket: std::net::UdpSocket,
    address: SocketAddr,
    inbound: FaultyLink<Arrival>,
    outbound: FaultyLink<Queued>,
    rotor_failures: Vec<(u64, usize)>,
    arrived_position_ms: Option<u32>,
    arrived_attitude_ms: Option<u32>,
    barrier_ms: Option<u32>,
    stalled: bool,
    stalls: u64,
    datagrams_sent: u64,
    send_errors: u64,
    targets: Vec<SocketAddr>,
    released: Vec<Queued>,
    lockstep: bool,
    /// False while a lockstep clock has not started: a delay in simulated time would never
    /// elapse, so datagrams pass the fault layer untouched until the first tick.
    faults_active: bool,
}

impl SimVehicle {
    fn view(&self) -> (RigidBodyState, bool, [bool; ROTOR_COUNT]) {
        (self.state.body, self.landed, self.state.rotors.failed)
    }

    /// True while lockstep must wait for this vehicle's setpoints of its last ODOMETRY.
    fn waiting(&mut self, now_us: u64) -> bool {
        let Some(barrier) = self.barrier_ms else {
            return false;
        };
        let attitude_needed = self.endpoint.autopilot().attitude_stream_alive(now_us);
        let arrived = self.arrived_position_ms.is_some_and(|t| t >= barrier)
            && (!attitude_needed || self.arrived_attitude_ms.is_some_and(|t| t >= barrier));
        if arrived {
            self.stalled = false;
            self.barrier_ms = None;
            return false;
        }
        !self.stalled
    }

    fn snapshot(&self, time_us: u64) -> VehicleSnapshot {
        let autopilot = self.endpoint.autopilot();
        VehicleSnapshot {
            system_id: self.system_id,
            time_s: time_us as f64 * 1e-6,
            state: self.state.body,
            rotor_thrust_n: self.state.rotors.thrust_n,
            armed: autopilot.armed(),
            mode: autopilot.mode(),
            status: autopilot.status(),
            landed: self.landed,
            counters: self.endpoint.counters(),
        }
    }

    fn stats(&self) -> VehicleStats {
        VehicleStats {
            system_id: self.system_id,
            address: self.address,
            counters: self.endpoint.counters(),
            datagrams_sent: self.datagrams_sent,
            send_errors: self.send_errors,
            commands: self.endpoint.commands_handled(),
            inbound: self.inbound.stats(),
            outbound: self.outbound.stats(),
            lockstep_stalls: self.stalls,
        }
    }

    fn send_now(&mut self, to: SocketAddr, bytes: &[u8]) {
        match self.socket.send_to(bytes, to) {
            Ok(_) => self.datagrams_sent += 1,
            Err(error) => {
                self.send_errors += 1;
                tracing::trace!(system_id = self.system_id, %to, %error, "send failed");
            }
        }
    }

    /// A scheduled ODOMETRY stamped `stamp_ms` went out: in lockstep, time may not pass it
    /// until the setpoints for it have arrived (if this vehicle has a setpoint stream).
    fn raise_barrier(&mut self, now_us: u64, stamp_ms: u32) {
        if self.endpoint.autopilot().stream_alive(now_us) {
            self.barrier_ms = Some(self.barrier_ms.map_or(stamp_ms, |b| b.max(stamp_ms)));
        }
    }

    /// Sends (or queues in the fault layer) every outbound frame.
    fn flush(&mut self, now_us: u64, out: &mut Vec<Outbound>) {
        if out.is_empty() {
            return;
        }
        let mut targets = std::mem::take(&mut self.targets);
        for outbound in out.drain(..) {
            targets.clear();
            let odometry_ms =
                (self.lockstep && outbound.to == To::AllPeers && outbound.frame.message_id() == ODOMETRY_ID)
                    .then_some((now_us / 1000) as u32);
            match outbound.to {
                To::Peer(address) => targets.push(address),
                To::AllPeers => targets.extend(self.endpoint.destinations()),
            }
            let bytes = outbound.frame.raw_bytes();
            for &to in &targets {
                if self.outbound.is_transparent() || !self.faults_active {
                    if self.faults_active {
                        self.outbound.count_bypass();
                    } else {
                        self.outbound.pass_untouched();
                    }
                    self.send_now(to, bytes);
                    if let Some(stamp) = odometry_ms {
                        self.raise_barrier(now_us, stamp);
                    }
                } else {
                    self.outbound.submit(now_us, Queued { to, bytes: bytes.to_vec(), odometry_ms });
                }
            }
        }
        self.targets = targets;
    }

    /// Sends every outbound frame at once, around the fault layer and the barrier: for
    /// keepalives, whose number depends on wall time and must not disturb the seeded faults.
    fn flush_direct(&mut self, out: &mut Vec<Outbound>) {
        let mut targets = std::mem::take(&mut self.targets);
        for outbound in out.drain(..) {
            targets.clear();
            match outbound.to {
                To::Peer(address) => targets.push(address),
                To::AllPeers => targets.extend(self.endpoint.destinations()),
            }
            for &to in &targets {
                self.send_now(to, outbound.frame.raw_bytes());
            }
        }
        self.targets = targets;
    }

    /// Records an arrival for the barrier and passes it to the fault layer; with a
    /// transparent link it is handled at once.
    fn arrive(&mut self, now_us: u64, arrival: Arrival, out: &mut Vec<Outbound>) {
        let (position, attitude) = setpoint_stamps(self.system_id, &arrival.datagram);
        self.arrived_position_ms = self.arrived_position_ms.max(position);
        self.arrived_attitude_ms = self.arrived_attitude_ms.max(attitude);
        if !self.faults_active {
            self.inbound.pass_untouched();
            self.handle(now_us, &arrival, out);
        } else if self.inbound.is_transparent() {
            self.inbound.count_bypass();
            self.handle(now_us, &arrival, out);
        } else {
            self.inbound.submit(now_us, arrival);
        }
        self.flush(now_us, out);
    }

    fn handle(&mut self, now_us: u64, arrival: &Arrival, out: &mut Vec<Outbound>) {
        let (body, landed, failed) = self.view();
        let view = VehicleView { time_us: now_us, body: &body, landed, rotor_failed: &failed };
        self.endpoint.handle_datagram(arrival.from, &arrival.datagram, &view, out);
    }

    /// Everything of a tick before the physics step.
    fn pre_step(&mut self, now_us: u64, scratch: &mut Vec<Arrival>, out: &mut Vec<Outbound>) {
        if !self.inbound.is_transparent() {
            self.inbound.release(now_us, scratch);
            for arrival in scratch.drain(..) {
                self.handle(now_us, &arrival, out);
            }
        }
        if !self.outbound.is_transparent() {
            let mut due = std::mem::take(&mut self.released);
            self.outbound.release(now_us, &mut due);
            for queued in due.drain(..) {
                self.send_now(queued.to, &queued.bytes);
                if let Some(stamp) = queued.odometry_ms {
                    self.raise_barrier(now_us, stamp);
                }
            }
            self.released = due;
        }
        while let Some(&(at_us, rotor)) = self.rotor_failures.first() {
            if at_us > now_us {
                break;
            }
            self.rotor_failures.remove(0);
            self.state.rotors.failed[rotor] = true;
            tracing::warn!(system_id = self.system_id, rotor, t_s = now_us as f64 * 1e-6, "scripted rotor failure");
        }
        let (body, landed, failed) = self.view();
        let view = VehicleView { time_us: now_us, body: &body, landed, rotor_failed: &failed };
        self.endpoint.update_autopilot(&view, out);
        self.endpoint.telemetry(&view, out);
        self.flush(now_us, out);
    }

    fn step(&mut self, now_us: u64, dt_s: f64, disturbance: &Disturbance) {
        let wrench_d = disturbance.evaluate(self.disturbance_index, now_us as f64 * 1e-6);
        let control = self.endpoint.autopilot().control(now_us);
        let gains = self.endpoint.pd_gains();
        let report = onboard::fly(&self.model, gains, &mut self.state, &control, now_us, &wrench_d, dt_s);
        let net_upward_n = report.applied.force_n.z + wrench_d.force_n.z - self.model.mass.mass_kg * GRAVITY_MPS2;
        self.landed = apply_ground_contact(&mut self.state.body, net_upward_n);
    }
}

fn build_vehicles(
    config: &WorldConfig,
    sockets: Vec<std::net::UdpSocket>,
    addresses: &[SocketAddr],
) -> Vec<SimVehicle> {
    let unix_time_at_boot_us = match config.pacing {
        Pacing::Realtime => {
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).ok().map(|d| d.as_micros() as u64)
        }
        Pacing::Lockstep(_) => None,
    };
    config
        .vehicles
        .iter()
        .zip(sockets)
        .zip(addresses)
        .map(|((v, socket), &address)| {
            let mut state = v.model.initial_state(v.initial_position_m, v.initial_attitude);
            // Disarmed on the ground: rotors stopped.
            state.rotors.thrust_n = Vector6::zeros();
            let down: Vec<(u64, u64)> = config
                .script
                .iter()
                .filter_map(|f| match *f {
                    ScriptedFault::LinkDown { system_id, from_s, to_s } if system_id == v.system_id => {
                        Some((seconds_to_us(from_s), seconds_to_us(to_s)))
                    }
                    _ => None,
                })
                .collect();
            let mut rotor_failures: Vec<(u64, usize)> = config
                .script
                .iter()
                .filter_map(|f| match *f {
                    ScriptedFault::RotorFailure { system_id, rotor, at_s } if system_id == v.system_id => {
                        Some((seconds_to_us(at_s), rotor))
                    }
                    _ => None,
                })
                .collect();
            rotor_failures.sort_unstable();
            let endpoint = Endpoint::new(
                EndpointConfig {
                    system_id: v.system_id,
                    configured_peer: v.peer,
                    telemetry: config.telemetry,
                    autopilot: AutopilotConfig {
                        offboard_loss_timeout_s: config.offboard_loss_timeout_s,
                        ..AutopilotConfig::default()
                    },
                    model: v.model.clone(),
                    origin: config.origin,
                    unix_time_at_boot_us,
                },
                state.body,
            );
            // Independent fault streams per vehicle and direction.
            let stream = u64::from(v.system_id).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            SimVehicle {
                system_id: v.system_id,
                disturbance_index: usize::from(v.system_id) - 1,
                model: v.model.clone(),
                landed: v.initial_position_m.z <= 0.0,
                state,
                endpoint,
                socket,
                address,
                inbound: FaultyLink::new(config.link_faults, stream, down.clone()),
                outbound: FaultyLink::new(config.link_faults, stream ^ 0xD1B5_4A32_D192_ED03, down),
                rotor_failures,
                arrived_position_ms: None,
                arrived_attitude_ms: None,
                barrier_ms: None,
                stalled: false,
                stalls: 0,
                datagrams_sent: 0,
                send_errors: 0,
                targets: Vec::new(),
                released: Vec::new(),
                lockstep: matches!(config.pacing, Pacing::Lockstep(_)),
                faults_active: !matches!(
                    config.pacing,
                    Pacing::Lockstep(LockstepConfig { start: LockstepStart::OnFirstSetpoint, .. })
                        | Pacing::Lockstep(LockstepConfig { start: LockstepStart::WhenAllHaveSetpoints, .. })
                ),
            }
        })
        .collect()
}

async fn receive(vehicle: usize, socket: tokio::net::UdpSocket, queue: mpsc::Sender<Inbound>) {
    let mut buffer = vec![0u8; DATAGRAM_MAX];
    loop {
        match socket.recv_from(&mut buffer).await {
            Ok((length, from)) => {
                let datagram = decode_datagram(&buffer[..length]);
                if queue.send(Inbound { vehicle, arrival: Arrival { from, datagram } }).await.is_err() {
                    return;
                }
            }
            Err(error) => {
                // ICMP errors of earlier sends (e.g. connection refused) surface here; they are
                // about a peer, not this socket. Pause a little so a persistent error cannot spin.
                tracing::debug!(vehicle, %error, "receive error");
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        }
    }
}

struct World {
    vehicles: Vec<SimVehicle>,
    dt_us: u64,
    dt_s: f64,
    disturbance: Disturbance,
    shared: Arc<Shared>,
    queue: mpsc::Receiver<Inbound>,
    now_us: u64,
    ticks: u64,
    last_snapshot_us: Option<u64>,
    out: Vec<Outbound>,
    scratch: Vec<Arrival>,
}

impl World {
    fn stopping(&self) -> bool {
        self.shared.shutdown.load(Ordering::SeqCst)
    }

    fn accept(&mut self, inbound: Inbound) {
        let now = self.now_us;
        if let Some(vehicle) = self.vehicles.get_mut(inbound.vehicle) {
            vehicle.arrive(now, inbound.arrival, &mut self.out);
        }
    }

    /// Handles every datagram already queued.
    fn drain(&mut self) -> usize {
        let mut n = 0;
        while let Ok(inbound) = self.queue.try_recv() {
            self.accept(inbound);
            n += 1;
        }
        n
    }

    /// Pre-step of every vehicle.
    fn pre_step(&mut self) {
        let now = self.now_us;
        for vehicle in &mut self.vehicles {
            vehicle.pre_step(now, &mut self.scratch, &mut self.out);
        }
    }

    fn step(&mut self) {
        let now = self.now_us;
        for vehicle in &mut self.vehicles {
            vehicle.step(now, self.dt_s, &self.disturbance);
        }
        self.now_us += self.dt_us;
        self.ticks += 1;
        self.shared.sim_time_us.store(self.now_us, Ordering::SeqCst);
    }

    fn publish(&mut self, force: bool) {
        let due = self.last_snapshot_us.is_none_or(|last| self.now_us >= last + SNAPSHOT_PERIOD_US);
        if !(force || due) {
            return;
        }
        self.last_snapshot_us = Some(self.now_us);
        let snapshots: Vec<VehicleSnapshot> = self.vehicles.iter().map(|v| v.snapshot(self.now_us)).collect();
        match self.shared.snapshots.lock() {
            Ok(mut s) => *s = snapshots,
            Err(poisoned) => *poisoned.into_inner() = snapshots,
        }
    }

    fn keepalive(&mut self) {
        let now = self.now_us;
        for vehicle in &mut self.vehicles {
            let (body, landed, failed) = vehicle.view();
            let view = VehicleView { time_us: now, body: &body, landed, rotor_failed: &failed };
            vehicle.endpoint.keepalive(&view, &mut self.out);
            vehicle.flush_direct(&mut self.out);
        }
    }

    /// Waits for one datagram (handled) or the timeout; false on timeout or shutdown.
    async fn wait_inbound(&mut self, timeout: Duration) -> bool {
        let shared = self.shared.clone();
        tokio::select! {
            received = tokio::time::timeout(timeout, self.queue.recv()) => match received {
                Ok(Some(inbound)) => {
                    self.accept(inbound);
                    self.drain();
                    true
                }
                _ => false,
            },
            _ = shared.wake.notified() => false,
        }
    }

    fn stats(&self, wall_time_s: f64, max_lag_s: f64, lockstep_wait_s: f64) -> WorldStats {
        WorldStats {
            sim_time_s: self.now_us as f64 * 1e-6,
            wall_time_s,
            ticks: self.ticks,
            max_lag_s,
            lockstep_wait_s,
            vehicles: self.vehicles.iter().map(SimVehicle::stats).collect(),
        }
    }

    async fn run_realtime(&mut self, end_us: Option<u64>) -> WorldStats {
        let start = tokio::time::Instant::now();
        let mut max_lag_s: f64 = 0.0;
        loop {
            if self.stopping() {
                break;
            }
            self.drain();
            let elapsed_us = start.elapsed().as_micros() as u64;
            let mut target_us = (elapsed_us / self.dt_us) * self.dt_us;
            if let Some(end) = end_us {
                target_us = target_us.min(end);
            }
            max_lag_s = max_lag_s.max(elapsed_us.saturating_sub(self.now_us) as f64 * 1e-6);
            while self.now_us < target_us {
                self.pre_step();
                self.step();
            }
            self.publish(false);
            if end_us.is_some_and(|end| self.now_us >= end) {
                break;
            }
            let deadline = start + Duration::from_micros(self.now_us + self.dt_us);
            let shared = self.shared.clone();
            // tokio's timer has a 1 ms grain: sleeping on it alone would send each tick's
            // telemetry up to 1 ms late, in bursts. So it only covers the wait down to
            // PRECISE_WAIT; the rest is a thread sleep (tens of µs of slack) on this
            // dedicated thread, then a yield so the receive tasks and the I/O driver run.
            let coarse = deadline.checked_sub(PRECISE_WAIT).filter(|at| *at > tokio::time::Instant::now());
            if let Some(coarse) = coarse {
                tokio::select! {
                    _ = tokio::time::sleep_until(coarse) => {}
                    _ = shared.wake.notified() => continue,
                }
            }
            let remaining = deadline.saturating_duration_since(tokio::time::Instant::now());
            if !remaining.is_zero() {
                std::thread::sleep(remaining);
            }
            tokio::task::yield_now().await;
        }
        // The last tick's telemetry: the state at the end time.
        self.pre_step();
        self.publish(true);
        let wall = start.elapsed().as_secs_f64();
        tracing::info!(sim_s = self.now_us as f64 * 1e-6, wall_s = wall, max_lag_s, "real-time world stopped");
        self.stats(wall, max_lag_s, 0.0)
    }

    async fn run_lockstep(&mut self, lockstep: LockstepConfig, end_us: Option<u64>) -> WorldStats {
        let start = Instant::now();
        let keepalive = Duration::from_secs_f64(lockstep.keepalive_s);
        let stall = Duration::from_secs_f64(lockstep.stall_timeout_s);
        let mut waited = Duration::ZERO;
        if lockstep.start != LockstepStart::Immediately {
            self.publish(true);
            self.keepalive();
            let wait_start = Instant::now();
            // A setpoint that arrived counts, even if the fault layer delays it.
            let has = |v: &SimVehicle| v.arrived_position_ms.is_some() || v.arrived_attitude_ms.is_some();
            let started = |vehicles: &[SimVehicle]| match lockstep.start {
                LockstepStart::OnFirstSetpoint => vehicles.iter().any(has),
                _ => vehicles.iter().all(has),
            };
            while !self.stopping() && !started(&self.vehicles) {
                if !self.wait_inbound(keepalive).await {
                    self.keepalive();
                }
            }
            // The rest of the first setpoints (a vehicle's attitude after its position, say) is
            // on its way: take it in at t = 0 too, so the first tick sees the same setpoints
            // on every run.
            let grace_end = Instant::now() + START_GRACE;
            while let Some(left) = grace_end.checked_duration_since(Instant::now()) {
                if self.stopping() {
                    break;
                }
                self.wait_inbound(left).await;
            }
            waited += wait_start.elapsed();
        }
        for vehicle in &mut self.vehicles {
            vehicle.faults_active = true;
        }
        loop {
            if self.stopping() || end_us.is_some_and(|end| self.now_us >= end) {
                break;
            }
            self.drain();
            self.pre_step();
            let now = self.now_us;
            if self.vehicles.iter_mut().any(|v| v.waiting(now)) {
                self.publish(true);
                let wait_start = Instant::now();
                let mut last_keepalive = wait_start;
                loop {
                    let now = self.now_us;
                    if self.stopping() || !self.vehicles.iter_mut().any(|v| v.waiting(now)) {
                        break;
                    }
                    let since = wait_start.elapsed();
                    if since >= stall {
                        for vehicle in self.vehicles.iter_mut().filter(|v| v.barrier_ms.is_some() && !v.stalled) {
                            vehicle.stalled = true;
                            vehicle.stalls += 1;
                            tracing::warn!(
                                system_id = vehicle.system_id,
                                t_s = now as f64 * 1e-6,
                                "lockstep: no setpoint within the stall timeout, running without it"
                            );
                        }
                        break;
                    }
                    let until_keepalive = keepalive.saturating_sub(last_keepalive.elapsed());
                    let timeout = until_keepalive.min(stall - since);
                    if !self.wait_inbound(timeout).await && last_keepalive.elapsed() >= keepalive {
                        self.keepalive();
                        last_keepalive = Instant::now();
                    }
                }
                waited += wait_start.elapsed();
            }
            self.step();
            self.publish(false);
            // Let the receive tasks run: this is a single-threaded runtime.
            tokio::task::yield_now().await;
        }
        self.pre_step();
        self.publish(true);
        let wall = start.elapsed().as_secs_f64();
        tracing::info!(sim_s = self.now_us as f64 * 1e-6, wall_s = wall, "lockstep world stopped");
        self.stats(wall, 0.0, waited.as_secs_f64())
    }
}

async fn run(
    config: WorldConfig,
    dt_us: u64,
    sockets: Vec<std::net::UdpSocket>,
    addresses: Vec<SocketAddr>,
    shared: Arc<Shared>,
) -> WorldStats {
    let (queue_tx, queue_rx) = mpsc::channel(INBOUND_QUEUE);
    let mut receivers = Vec::new();
    let mut senders = Vec::new();
    for (index, socket) in sockets.into_iter().enumerate() {
        // One descriptor to receive (tokio), a duplicate to send without readiness tracking.
        let receiver = socket.try_clone().and_then(tokio::net::UdpSocket::from_std);
        match receiver {
            Ok(receiver) => receivers.push(tokio::spawn(receive(index, receiver, queue_tx.clone()))),
            Err(error) => {
                tracing::error!(index, %error, "cannot register a socket: this vehicle will not hear clients")
            }
        }
        senders.push(socket);
    }
    drop(queue_tx);
    let vehicles = build_vehicles(&config, senders, &addresses);
    let mut world = World {
        vehicles,
        dt_us,
        dt_s: dt_us as f64 * 1e-6,
        disturbance: config.disturbance.clone(),
        shared,
        queue: queue_rx,
        now_us: 0,
        ticks: 0,
        last_snapshot_us: None,
        out: Vec::new(),
        scratch: Vec::new(),
    };
    let end_us = config.duration_s.map(seconds_to_us);
    let stats = match config.pacing {
        Pacing::Realtime => world.run_realtime(end_us).await,
        Pacing::Lockstep(lockstep) => world.run_lockstep(lockstep, end_us).await,
    };
    for receiver in receivers {
        receiver.abort();
    }
    stats
}
