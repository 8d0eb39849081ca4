//! The fixed-rate control loop, on its own thread: every tick it reads the newest telemetry
//! of every vehicle, runs shaper + GSMC, and sends both setpoints (84 and 82, one datagram)
//! to every vehicle, with no allocation on the send path and no `.await`.
//!
//! Clocks:
//! - real time: absolute deadlines `epoch + k·P` (no drift); the thread sleeps to
//!   `deadline - spin` and spins the rest, and the lateness of every tick is measured. Ticks
//!   missed by more than a period are skipped, not bursted (a burst of stale commands helps
//!   no one); mission time is `k·P` from the start tick, so it cannot drift either. Optionally
//!   the grid's phase is aligned once, before the mission, to the vehicles' telemetry
//!   arrivals; from then on a tick fires as soon as every vehicle's sample of the period is in
//!   (blocking on the telemetry signal, at most `EARLY_WINDOW` before its deadline, more when
//!   a large fleet's arrivals spread wider, never after it), so commands answer the freshest
//!   state within tens of microseconds. With `busy_poll` the thread spins through that
//!   window instead of blocking until a receive task signals, and reads the sockets itself,
//!   so neither its own wake-up nor a slow receive task stands between arrival and answer.
//! - lockstep (with the SITL's lockstep, `sitl/LOCKSTEP.md`): a tick is the answer to the
//!   vehicles' ODOMETRY of one instant, stamped with that instant (`time_boot_ms`), and mission
//!   time is the vehicles' own clock. A *gate* lets the lifecycle act at exact simulated times
//!   (the loop withholds its answer at the gate, so the simulation waits), which makes a whole
//!   flight, arming included, deterministic.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use formation_sitl::attitude::{mrp_principal, quaternion_from_mrp};
use mavlink::dialects::common::MavMessage;
use nalgebra::{UnitQuaternion, Vector3, Vector6};

use super::lifecycle::{loss, LossReason};
use super::recorder::{RecordSender, RowRecord, TickRecord};
use super::stats::{LatencyHistogram, Percentiles};
use crate::guidance::{self, Command, GuidanceGains};
use crate::link::codec::{attitude_target, position_target};
use crate::link::{FlightClock, Telemetry, TelemetrySignal, VehicleLink};
use crate::metrics::shape_pairs;
use crate::mission::{Mission, OnVehicleLost};
use crate::shaper::{formation_references, Reference, StartPose, VehicleReference};
use crate::sync::lock;

/// How the control loop is clocked (the SITL's own pacing is another type, on the vehicles' side).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoopPacing {
    /// Wall-clock deadlines.
    Realtime {
        /// Spin (instead of sleeping) for this long before each deadline: the OS wakes a
        /// sleeping thread 50–100 µs late.
        spin: Duration,
        /// Align the tick phase to the telemetry arrivals once, before the mission.
        align_to_telemetry: bool,
        /// Once aligned, read the sockets on the control thread in a spin for the window
        /// before each tick instead of blocking until the receive tasks signal an arrival.
        busy_poll: bool,
    },
    /// The vehicles' clock (lockstep SITL).
    Lockstep {
        /// Once one vehicle's sample has arrived, wait at most this long (wall) for the others
        /// before ticking without them (they are late, or their link is down).
        partial_wait: Duration,
    },
}

/// What the lifecycle asks of the loop.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// Send nothing.
    Idle,
    /// Stream hold setpoints at these poses.
    Hold(Vec<StartPose>),
    /// Start the mission clock at the next tick (t = 0 for every vehicle).
    StartMission,
    /// Leave the loop.
    Stop,
}

/// A loss of a vehicle, as the loop saw it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LossEvent {
    /// Vehicle id.
    pub vehicle: u8,
    /// Why, in words.
    pub reason: String,
    /// Age of its data when detected, s.
    pub age_s: f64,
    /// Mission time of the detection.
    pub detected_at_s: f64,
    /// Mission time its telemetry came back, if it did.
    pub recovered_at_s: Option<f64>,
}

/// The loop's state, published about every 20 ms for the lifecycle and the status line.
#[derive(Debug, Clone, Default)]
pub struct LoopStatus {
    /// Ticks run (any phase).
    pub ticks: u64,
    /// The loop's clock now, s (wall since the loop started, or the vehicles' clock).
    pub clock_s: f64,
    /// Loop clock when hold streaming began.
    pub hold_started_s: Option<f64>,
    /// Mission time of the last tick, once started.
    pub mission_t_s: Option<f64>,
    /// The mission and its hold are over (the loop keeps streaming until `Stop`).
    pub complete: bool,
    /// Lockstep: the sample time the loop is withholding its answer to, µs.
    pub paused_at_us: Option<u64>,
    /// Loss events, in order.
    pub losses: Vec<LossEvent>,
    /// A hold-all loss happened: the mission is over.
    pub hold_all: Option<LossEvent>,
    /// Age of each vehicle's newest data, s.
    pub ages_s: Vec<Option<f64>>,
    /// Current shape error (small formations only), m.
    pub shape_error_m: Option<f64>,
    /// Vehicle clock at mission t = 0, µs, per vehicle.
    pub vehicle_time_at_start_us: Vec<Option<u64>>,
    /// Tick lateness (real time), µs.
    pub lateness: Percentiles,
    /// Time to compute and send one tick for all vehicles, µs.
    pub compute: Percentiles,
    /// From a telemetry sample's arrival to the send of the setpoints computed from it, µs.
    /// Counted from the phase alignment on (or the mission start, if that comes first): the
    /// alignment's own ticks run on an arbitrary grid to measure where the arrivals fall, so
    /// their latency is whatever that grid's phase happened to be, up to a period.
    pub telemetry_to_setpoint: Percentiles,
    /// Ticks skipped because the loop was more than a period late.
    pub missed_ticks: u64,
    /// Commands that came out non-finite and were replaced by the reference.
    pub non_finite_commands: u64,
    /// Tick phase shift applied by the alignment, µs.
    pub phase_shift_us: Option<f64>,
    /// Spread of the telemetry arrivals of one period found by the alignment, µs.
    pub arrival_spread_us: Option<f64>,
}

/// Shared between the loop thread and the lifecycle.
#[derive(Debug)]
pub struct ControlShared {
    request: Mutex<Request>,
    gate_us: Mutex<Option<u64>>,
    status: Mutex<LoopStatus>,
}

impl ControlShared {
    /// A loop that starts idle.
    pub fn new() -> Arc<ControlShared> {
        Arc::new(ControlShared {
            request: Mutex::new(Request::Idle),
            gate_us: Mutex::new(None),
            status: Mutex::new(LoopStatus::default()),
        })
    }

    /// Asks for a phase.
    pub fn request(&self, request: Request) {
        *lock(&self.request) = request;
    }

    /// Lockstep: withhold the answer to samples at or after `gate_us` (vehicle clock) until
    /// the gate moves; `None` opens it. Ignored in real time.
    pub fn set_gate_us(&self, gate_us: Option<u64>) {
        *lock(&self.gate_us) = gate_us;
    }

    /// A copy of the status.
    pub fn status(&self) -> LoopStatus {
        lock(&self.status).clone()
    }
}

/// Everything the loop needs.
pub struct ControlSetup {
    /// The mission.
    pub mission: Mission,
    /// Guidance gains.
    pub gains: GuidanceGains,
    /// One link per vehicle, in mission order.
    pub links: Vec<VehicleLink>,
    /// The companion's clock.
    pub clock: FlightClock,
    /// Woken on telemetry (lockstep).
    pub signal: Arc<TelemetrySignal>,
    /// The tick period.
    pub period: Duration,
    /// Real time or lockstep.
    pub pacing: LoopPacing,
    /// Where ticks are recorded.
    pub recorder: Option<RecordSender>,
}

struct Slot {
    link: VehicleLink,
    id: u8,
    reference: Option<VehicleReference>,
    last_used_us: Option<u64>,
    lost: Option<usize>,
    late: bool,
    state: Option<Telemetry>,
}

/// How often the status is published.
const STATUS_PERIOD: Duration = Duration::from_millis(20);
/// Most ticks of arrival phases collected before aligning (fewer at low rates).
const ALIGN_SAMPLES: usize = 200;
/// Margin after the late edge of the telemetry's arrival phases at which the deadline is
/// placed. Generous: ticks fire at the arrivals (EARLY_WINDOW), the deadline only bounds them.
const ALIGN_MARGIN: Duration = Duration::from_micros(250);
/// Real time, once aligned: how far before its deadline a tick may fire when every vehicle's
/// telemetry of the period has arrived (the window covers the arrival cluster).
const EARLY_WINDOW: Duration = Duration::from_micros(550);
/// A sample is of this period if it arrived at most this long before the deadline.
const FRESH_SINCE: Duration = Duration::from_micros(650);
/// Above this many vehicles the live shape error is left to the recorder (pairs grow as n²).
const LIVE_SHAPE_MAX_VEHICLES: usize = 20;

/// Runs the loop until [`Request::Stop`]; returns the final status.
pub fn run(setup: ControlSetup, shared: Arc<ControlShared>) -> LoopStatus {
    let ControlSetup { mission, gains, links, clock, signal, period, pacing, recorder } = setup;
    let n = links.len();
    let mut slots: Vec<Slot> = links
        .into_iter()
        .zip(&mission.vehicles)
        .map(|(link, spec)| Slot {
            link,
            id: spec.id,
            reference: None,
            last_used_us: None,
            lost: None,
            late: false,
            state: None,
        })
        .collect();
    let period_s = period.as_secs_f64();
    let mission_ticks = (mission.fly.duration_s / period_s).round() as u64;
    let hold_ticks = (mission.fly.hold_s / period_s).round() as u64;
    let telemetry_timeout_s = mission.fly.telemetry_timeout_s;
    let heartbeat_timeout_s = mission.fly.heartbeat_timeout_s;
    let pairs = shape_pairs(&mission.vehicles.iter().map(|v| v.offset_m).collect::<Vec<_>>());

    let mut lateness = LatencyHistogram::default();
    let mut compute = LatencyHistogram::default();
    let mut latency = LatencyHistogram::default();
    let mut scratch: Vec<u8> = Vec::with_capacity(256);
    // Busy-poll reads: as large as the receive task's, so neither reader truncates what the
    // other would not.
    let mut receive_buffer = vec![0u8; crate::link::DATAGRAM_MAX];
    let mut messages: [MavMessage; 2] =
        [position_target(0, 0, &Vector3::zeros()), attitude_target(0, 0, UnitQuaternion::identity().quaternion())];
    let mut status =
        LoopStatus { ages_s: vec![None; n], vehicle_time_at_start_us: vec![None; n], ..LoopStatus::default() };
    let mut last_publish = Instant::now();

    let loop_start = Instant::now();
    let mut grid_epoch = loop_start;
    let mut k: u64 = 0;
    let mut last_tick_us: Option<u64> = None;
    let mut hold_poses: Option<Vec<StartPose>> = None;
    let mut mission_start: Option<(u64, u64)> = None; // (grid index or sample µs, its clock)
    let mut was_streaming = false;
    // At least 20 ticks, at most ALIGN_SAMPLES, and no more than 0.2 s of them: at 100 Hz the
    // hold before the mission is too short for 200 ticks.
    let align_ticks = ((0.2 / period_s).round() as usize).clamp(20, ALIGN_SAMPLES);
    let mut phases: Vec<u64> = Vec::with_capacity(align_ticks * n);
    let (mut early_window, mut fresh_since) = (EARLY_WINDOW, FRESH_SINCE);
    let mut aligned = false;
    let mut missed_ticks = 0;
    let mut non_finite = 0;
    let mut hold_started_s = None;
    let mut hold_all: Option<LossEvent> = None;

    loop {
        // Look at the request without cloning it: during the hold it carries a Vec, and this
        // runs every tick. The poses are copied once.
        let (stop, idle) = {
            let request = lock(&shared.request);
            if let (Request::Hold(poses), None) = (&*request, &hold_poses) {
                hold_poses = Some(poses.clone());
            }
            (matches!(*request, Request::Stop), matches!(*request, Request::Idle))
        };
        if stop {
            break;
        }
        if idle {
            was_streaming = false;
            std::thread::sleep(Duration::from_millis(1));
            continue;
        }
        // Wait for the tick.
        let (wake, tick_us, lateness_this) = match pacing {
            LoopPacing::Realtime { spin, busy_poll, .. } => {
                if !was_streaming {
                    // (Re)start the grid now.
                    grid_epoch = Instant::now();
                    k = 0;
                }
                let mut deadline = grid_epoch + period.mul_f64(k as f64);
                let now = Instant::now();
                if now > deadline + period {
                    let behind = (now - grid_epoch).as_secs_f64() / period_s;
                    let next = behind.ceil() as u64;
                    missed_ticks += next.saturating_sub(k);
                    k = next;
                    deadline = grid_epoch + period.mul_f64(k as f64);
                }
                // Once the grid is aligned to the telemetry, a tick fires as soon as every
                // vehicle's sample of this period is in, within EARLY_WINDOW before its
                // deadline: the answer leaves right after the last sample instead of at the
                // grid point. Still one tick per period on the absolute grid, never later than
                // the deadline. By default the thread blocks on the telemetry signal: on two
                // cores a thread spinning on it delays the very receive tasks it waits for.
                // With busy_poll it reads the sockets itself in the window instead.
                let wake = if aligned {
                    wait_until(deadline.checked_sub(early_window).unwrap_or(deadline), Duration::ZERO);
                    let since = deadline.checked_sub(fresh_since.min(period)).unwrap_or(deadline);
                    if busy_poll {
                        poll_for_period_telemetry(&slots, &mut receive_buffer, since, deadline)
                    } else {
                        wait_for_period_telemetry(&slots, &signal, since, deadline, spin)
                    }
                } else {
                    wait_until(deadline, spin)
                };
                let tick_us = (deadline - loop_start).as_micros() as u64;
                (wake, tick_us, Some(wake.saturating_duration_since(deadline)))
            }
            LoopPacing::Lockstep { partial_wait } => {
                match wait_lockstep(&mut slots, &signal, last_tick_us, partial_wait, &shared) {
                    Some(tick_us) => {
                        // The gate: withhold the answer so the simulation waits for the lifecycle.
                        let gate = *lock(&shared.gate_us);
                        if gate.is_some_and(|g| tick_us >= g) && !matches!(*lock(&shared.request), Request::Stop) {
                            lock(&shared.status).paused_at_us = Some(tick_us);
                            let released = loop {
                                let gate = *lock(&shared.gate_us);
                                let stop = matches!(*lock(&shared.request), Request::Stop);
                                if stop || gate.is_none_or(|g| tick_us < g) {
                                    break !stop;
                                }
                                std::thread::sleep(Duration::from_micros(200));
                            };
                            lock(&shared.status).paused_at_us = None;
                            if !released {
                                break;
                            }
                        }
                        (Instant::now(), tick_us, None)
                    }
                    None => continue,
                }
            }
        };
        was_streaming = true;
        let this_k = k;
        k += 1;
        last_tick_us = Some(tick_us);
        if let Some(late) = lateness_this {
            lateness.record(late);
        }
        let clock_s = tick_us as f64 * 1e-6;
        if hold_started_s.is_none() {
            hold_started_s = Some(clock_s);
        }

        // The current request may start the mission at this tick.
        let start_requested = matches!(*lock(&shared.request), Request::StartMission);
        if start_requested && mission_start.is_none() {
            let starts: Vec<StartPose> = slots
                .iter()
                .enumerate()
                .map(|(i, s)| match s.link.telemetry() {
                    Some(t) => StartPose { position_m: t.sample.state.position_m, attitude: t.sample.state.attitude },
                    None => hold_poses.as_ref().and_then(|p| p.get(i).copied()).unwrap_or(StartPose {
                        position_m: mission.vehicles[i].initial_position_m,
                        attitude: mission.vehicles[i].initial_attitude,
                    }),
                })
                .collect();
            let references = formation_references(&mission.formation, &mission.vehicles, &starts);
            for (i, (slot, reference)) in slots.iter_mut().zip(references).enumerate() {
                slot.reference = Some(reference);
                status.vehicle_time_at_start_us[i] = slot.link.telemetry().map(|t| t.sample.time_us);
            }
            let index = match pacing {
                LoopPacing::Realtime { .. } => this_k,
                LoopPacing::Lockstep { .. } => tick_us,
            };
            mission_start = Some((index, tick_us));
        }
        let mission_t_s = mission_start.map(|(index, _)| match pacing {
            LoopPacing::Realtime { .. } => (this_k - index) as f64 * period_s,
            LoopPacing::Lockstep { .. } => (tick_us - index) as f64 * 1e-6,
        });
        let mission_tick = mission_t_s.map(|t| (t / period_s).round() as u64);
        let in_metrics = mission_tick.is_some_and(|m| m < mission_ticks);
        let complete = mission_tick.is_some_and(|m| m >= mission_ticks + hold_ticks);

        let measuring_latency = aligned
            || mission_start.is_some()
            || !matches!(pacing, LoopPacing::Realtime { align_to_telemetry: true, .. });

        // One pass over the vehicles: read, decide, compute, send.
        let mut rows = match &recorder {
            Some(recorder) if mission_t_s.is_some() && !complete => recorder.rows_buffer(n),
            _ => Vec::new(),
        };
        for (i, slot) in slots.iter_mut().enumerate() {
            let telemetry = slot.link.telemetry();
            slot.state = telemetry;
            let age_s = telemetry.map(|t| match pacing {
                LoopPacing::Realtime { .. } => wake.saturating_duration_since(t.received).as_secs_f64(),
                LoopPacing::Lockstep { .. } => tick_us.saturating_sub(t.sample.time_us) as f64 * 1e-6,
            });
            status.ages_s[i] = age_s;
            // Heartbeats carry no time: in lockstep their wall age says nothing about the
            // simulated link, so only the telemetry age counts there.
            let heartbeat_age_s = match pacing {
                LoopPacing::Realtime { .. } => {
                    slot.link.heartbeat().map(|h| wake.saturating_duration_since(h.at).as_secs_f64())
                }
                LoopPacing::Lockstep { .. } => Some(0.0),
            };
            let lost_reason = loss(age_s, heartbeat_age_s, telemetry_timeout_s, heartbeat_timeout_s);
            if let Some(t) = mission_t_s {
                match (lost_reason, slot.lost) {
                    (Some(reason), None) => {
                        let event = loss_event(slot.id, reason, t);
                        slot.lost = Some(status.losses.len());
                        status.losses.push(event.clone());
                        if mission.fly.on_vehicle_lost == OnVehicleLost::HoldAll && hold_all.is_none() {
                            hold_all = Some(event);
                        }
                    }
                    (None, Some(index)) => {
                        if let Some(event) = status.losses.get_mut(index) {
                            event.recovered_at_s = Some(t);
                        }
                        slot.lost = None;
                    }
                    _ => {}
                }
            }
            // The reference: the mission's, or before it one at rest at the hold pose. The
            // hold is flown by the GSMC too: the PD alone cannot hold the paper's torque
            // disturbance (MATH.md section 5), and an armed vehicle must not tumble before t = 0.
            let (r, reference) = match (&slot.reference, mission_t_s) {
                (Some(reference), Some(t)) => {
                    let r = reference.at(t);
                    (r, Some(r))
                }
                _ => {
                    let pose = hold_poses.as_ref().and_then(|p| p.get(i).copied()).unwrap_or(StartPose {
                        position_m: mission.vehicles[i].initial_position_m,
                        attitude: mission.vehicles[i].initial_attitude,
                    });
                    (at_rest(&pose), None)
                }
            };
            // The reference itself with a bounded attitude command: for a lost vehicle (if the
            // link comes back, it does not receive a stale switching term) and in place of a
            // non-finite GSMC command.
            let bounded = Command {
                position_m: r.position_m,
                attitude_mrp: mrp_principal(&r.attitude),
                sliding: Vector6::zeros(),
            };
            let command = match (slot.lost, telemetry) {
                (None, Some(tel)) => {
                    let c = guidance::command(&r, &tel.sample.state, &gains);
                    if c.position_m.iter().chain(c.attitude_mrp.iter()).all(|x| x.is_finite()) {
                        c
                    } else {
                        non_finite += 1;
                        bounded
                    }
                }
                _ => bounded,
            };
            let time_boot_ms = match pacing {
                LoopPacing::Realtime { .. } => clock.boot_ms(wake),
                // SITL lockstep: stamp with the sample's own time so the barrier releases.
                LoopPacing::Lockstep { .. } => {
                    (telemetry.map_or(tick_us, |t| t.sample.time_us.max(tick_us)) / 1000) as u32
                }
            };
            messages[0] = position_target(slot.id, time_boot_ms, &command.position_m);
            messages[1] =
                attitude_target(slot.id, time_boot_ms, quaternion_from_mrp(&command.attitude_mrp).quaternion());
            slot.link.send_now(&mut scratch, &messages);
            if let Some(tel) = telemetry {
                if slot.last_used_us.is_none_or(|u| tel.sample.time_us > u) {
                    if measuring_latency {
                        latency.record(Instant::now().saturating_duration_since(tel.received));
                    }
                    slot.last_used_us = Some(tel.sample.time_us);
                    if let (LoopPacing::Realtime { align_to_telemetry: true, .. }, false, None) =
                        (pacing, aligned, mission_start)
                    {
                        phases.push(
                            (tel.received.saturating_duration_since(grid_epoch).as_nanos() as u64)
                                % (period.as_nanos() as u64).max(1),
                        );
                    }
                }
            }
            if let (Some(reference), true) = (reference, rows.capacity() > 0) {
                let state = telemetry.map(|t| t.sample.state).unwrap_or_else(|| {
                    formation_sitl::plant::RigidBodyState::at_rest(reference.position_m, reference.attitude)
                });
                rows.push(RowRecord { vehicle: slot.id, state, reference, command });
            }
        }
        compute.record(Instant::now().saturating_duration_since(wake));
        if let (Some(recorder), Some(t)) = (&recorder, mission_t_s) {
            if !rows.is_empty() {
                recorder.tick(TickRecord { t_s: t, in_metrics, rows });
            }
        }

        // Phase alignment, once, before the mission.
        if !aligned && phases.len() >= align_ticks * n && mission_start.is_none() {
            if let LoopPacing::Realtime { align_to_telemetry: true, .. } = pacing {
                let alignment = align_to_arrivals(&phases, period.as_nanos() as u64, ALIGN_MARGIN.as_nanos() as u64);
                grid_epoch += Duration::from_nanos(alignment.shift_ns);
                (early_window, fresh_since) =
                    tick_windows(Duration::from_nanos(alignment.spread_ns), ALIGN_MARGIN, period);
                // Next deadline: the first shifted slot after now.
                let since = Instant::now().saturating_duration_since(grid_epoch).as_secs_f64();
                k = (since / period_s).ceil() as u64 + 1;
                status.phase_shift_us = Some(alignment.shift_ns as f64 * 1e-3);
                status.arrival_spread_us = Some(alignment.spread_ns as f64 * 1e-3);
            }
            aligned = true;
        }

        status.ticks += 1;
        status.clock_s = clock_s;
        status.mission_t_s = mission_t_s;
        status.complete = complete;
        status.missed_ticks = missed_ticks;
        status.non_finite_commands = non_finite;
        if last_publish.elapsed() >= STATUS_PERIOD || complete {
            last_publish = Instant::now();
            if n <= LIVE_SHAPE_MAX_VEHICLES && mission_t_s.is_some_and(|t| t >= mission.formation.t2_s) {
                let positions: Vec<Vector3<f64>> =
                    slots.iter().map(|s| s.state.map_or(Vector3::zeros(), |t| t.sample.state.position_m)).collect();
                status.shape_error_m = pairs
                    .iter()
                    .map(|p| ((positions[p.indices.0] - positions[p.indices.1]).norm() - p.desired_distance_m).abs())
                    .reduce(f64::max);
            }
            status.lateness = lateness.percentiles();
            status.compute = compute.percentiles();
            status.telemetry_to_setpoint = latency.percentiles();
            status.hold_started_s = hold_started_s;
            status.hold_all = hold_all.clone();
            let paused = lock(&shared.status).paused_at_us;
            *lock(&shared.status) = LoopStatus { paused_at_us: paused, ..status.clone() };
        }
    }
    status.lateness = lateness.percentiles();
    status.compute = compute.percentiles();
    status.telemetry_to_setpoint = latency.percentiles();
    status.hold_started_s = hold_started_s;
    status.hold_all = hold_all;
    *lock(&shared.status) = status.clone();
    status
}

/// A reference standing still at `pose`.
fn at_rest(pose: &StartPose) -> Reference {
    Reference {
        position_m: pose.position_m,
        velocity_mps: Vector3::zeros(),
        acceleration_mps2: Vector3::zeros(),
        attitude: pose.attitude,
        angular_velocity_radps: Vector3::zeros(),
        angular_acceleration_radps2: Vector3::zeros(),
    }
}

fn loss_event(vehicle: u8, reason: LossReason, t_s: f64) -> LossEvent {
    let age_s = match reason {
        LossReason::TelemetryTimeout { age_s, .. } | LossReason::HeartbeatTimeout { age_s, .. } => age_s,
    };
    LossEvent { vehicle, reason: reason.to_string(), age_s, detected_at_s: t_s, recovered_at_s: None }
}

/// Sleeps to `deadline - spin`, then spins; returns the wake-up instant.
pub fn wait_until(deadline: Instant, spin: Duration) -> Instant {
    loop {
        let now = Instant::now();
        if now >= deadline {
            return now;
        }
        let left = deadline - now;
        if left > spin {
            std::thread::sleep(left - spin);
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Lockstep: waits until every vehicle not known to be late has a sample newer than the last
/// tick; returns the tick's time (the newest sample), or `None` to re-check the requests.
fn wait_lockstep(
    slots: &mut [Slot],
    signal: &TelemetrySignal,
    last_tick_us: Option<u64>,
    partial_wait: Duration,
    shared: &ControlShared,
) -> Option<u64> {
    let mut first_arrival: Option<Instant> = None;
    let give_up = Instant::now() + Duration::from_millis(50);
    loop {
        let generation = signal.generation();
        let mut newest: Option<u64> = None;
        let mut waiting = 0;
        for slot in slots.iter_mut() {
            let time = slot.link.telemetry().map(|t| t.sample.time_us);
            let fresh = time.is_some_and(|t| last_tick_us.is_none_or(|l| t > l));
            if fresh {
                slot.late = false;
                newest = newest.max(time);
            } else if !slot.late {
                waiting += 1;
            }
        }
        if let Some(newest) = newest {
            if waiting == 0 {
                return Some(newest);
            }
            let first = *first_arrival.get_or_insert_with(Instant::now);
            if first.elapsed() >= partial_wait {
                for slot in slots.iter_mut() {
                    let time = slot.link.telemetry().map(|t| t.sample.time_us);
                    if time.is_none_or(|t| last_tick_us.is_some_and(|l| t <= l)) {
                        slot.late = true;
                    }
                }
                return Some(newest);
            }
        }
        if Instant::now() >= give_up || matches!(*lock(&shared.request), Request::Stop) {
            return None;
        }
        // Woken once the vehicles waited for could all have answered, not at every arrival.
        signal.wait_arrivals(generation, waiting.max(1), Duration::from_millis(2));
    }
}

/// How many vehicles that have telemetry (and are not lost) lack a sample that arrived at or
/// after `since` and is newer than the one their last tick used. A lost vehicle is not waited
/// for: its telemetry may never come.
fn waiting_for_telemetry(slots: &[Slot], since: Instant) -> usize {
    slots
        .iter()
        .filter(|slot| slot.lost.is_none())
        .filter(|slot| match slot.link.telemetry() {
            Some(t) => t.received < since || slot.last_used_us.is_some_and(|used| t.sample.time_us <= used),
            None => false,
        })
        .count()
}

/// Blocks until no vehicle is [waited for](waiting_for_telemetry), or until `deadline`;
/// returns when it stopped.
///
/// When a sample is late the tick fires at the deadline: the last `spin` before it is spent
/// spinning on the telemetry state, because a timed wait wakes 50–100 µs late.
fn wait_for_period_telemetry(
    slots: &[Slot],
    signal: &TelemetrySignal,
    since: Instant,
    deadline: Instant,
    spin: Duration,
) -> Instant {
    let block_until = deadline.checked_sub(spin).unwrap_or(deadline);
    loop {
        // Read the generation before looking, so an arrival in between ends the wait at once.
        let seen = signal.generation();
        let now = Instant::now();
        let waiting = waiting_for_telemetry(slots, since);
        if waiting == 0 || now >= deadline {
            return now;
        }
        if now < block_until {
            signal.wait_arrivals(seen, waiting as u64, block_until - now);
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Like [`wait_for_period_telemetry`], in a spin that also reads every vehicle's socket on
/// this thread: no wake-up stands between an arrival and the tick.
fn poll_for_period_telemetry(slots: &[Slot], buffer: &mut [u8], since: Instant, deadline: Instant) -> Instant {
    loop {
        for slot in slots {
            slot.link.poll_receive(buffer);
        }
        let now = Instant::now();
        if waiting_for_telemetry(slots, since) == 0 || now >= deadline {
            return now;
        }
        std::hint::spin_loop();
    }
}

/// Where the telemetry of a period arrives, relative to the tick grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Alignment {
    /// The shift of the tick grid (ns, in `[0, period)`) that puts each tick `margin` after
    /// the late edge (95th percentile) of the cluster of arrival phases.
    pub shift_ns: u64,
    /// From the cluster's first arrival to its late edge, ns: a few µs for three vehicles,
    /// 2–5 ms for 254 at 100 Hz (measured; the vehicles' datagrams come one after another,
    /// and each vehicle's stream keeps its own phase).
    pub spread_ns: u64,
}

/// Finds the cluster of telemetry arrival phases (ns modulo `period_ns`; it may wrap) and
/// the grid shift that puts a tick `margin_ns` after its late edge.
pub fn align_to_arrivals(phases_ns: &[u64], period_ns: u64, margin_ns: u64) -> Alignment {
    if phases_ns.is_empty() || period_ns == 0 {
        return Alignment { shift_ns: 0, spread_ns: 0 };
    }
    let mut sorted: Vec<u64> = phases_ns.iter().map(|p| p % period_ns).collect();
    sorted.sort_unstable();
    // The cluster starts after the largest circular gap.
    let mut start = sorted[0];
    let mut largest_gap = sorted[0] + period_ns - sorted[sorted.len() - 1];
    for w in sorted.windows(2) {
        if w[1] - w[0] > largest_gap {
            largest_gap = w[1] - w[0];
            start = w[1];
        }
    }
    let mut unwrapped: Vec<u64> = sorted.iter().map(|p| (p + period_ns - start) % period_ns).collect();
    unwrapped.sort_unstable();
    let late = unwrapped[((unwrapped.len() - 1) as f64 * 0.95).round() as usize];
    Alignment { shift_ns: (start + late + margin_ns) % period_ns, spread_ns: late }
}

/// The tick's windows once aligned: `(early, fresh)`. A tick may fire `early` before its
/// deadline, and a sample counts as this period's if it arrived at most `fresh` before the
/// deadline. Both cover the arrival cluster: `fresh` must reach back past its first arrival
/// (the deadline is `margin` after its late edge), else the early vehicles of a large fleet
/// never count and every tick waits for its deadline. At most 90% of the period.
fn tick_windows(spread: Duration, margin: Duration, period: Duration) -> (Duration, Duration) {
    let slack = Duration::from_micros(100);
    let fresh = FRESH_SINCE.max(spread + margin + slack).min(period.mul_f64(0.9));
    let early = EARLY_WINDOW.max(fresh.saturating_sub(slack)).min(fresh);
    (early, fresh)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_follows_the_cluster_across_the_wrap() {
        // Arrivals at 990..999 µs and 0..5 µs of a 1000 µs period: the late edge is ~5 µs.
        let phases: Vec<u64> = (990..1000).chain(0..6).map(|us| us * 1000).collect();
        let alignment = align_to_arrivals(&phases, 1_000_000, 40_000);
        assert!((44_000..=46_000).contains(&alignment.shift_ns), "{alignment:?}");
        assert!((14_000..=15_000).contains(&alignment.spread_ns), "{alignment:?}");
        let simple: Vec<u64> = (300..310).map(|us| us * 1000).collect();
        let alignment = align_to_arrivals(&simple, 1_000_000, 40_000);
        assert!((348_000..=350_000).contains(&alignment.shift_ns), "{alignment:?}");
    }

    #[test]
    fn the_tick_windows_cover_a_wide_arrival_cluster() {
        let us = Duration::from_micros;
        // Three vehicles at 1 kHz: the fixed windows.
        assert_eq!(tick_windows(us(10), ALIGN_MARGIN, us(1000)), (EARLY_WINDOW, FRESH_SINCE));
        // 254 vehicles at 100 Hz, arrivals spread over 1.2 ms: the first one still counts.
        let (early, fresh) = tick_windows(us(1200), ALIGN_MARGIN, us(10_000));
        assert!(fresh > us(1200) + ALIGN_MARGIN, "{fresh:?}");
        assert!(early <= fresh && early >= EARLY_WINDOW, "{early:?}");
        // Never more than 90% of the period.
        let (early, fresh) = tick_windows(us(5000), ALIGN_MARGIN, us(2000));
        assert_eq!(fresh, us(1800));
        assert!(early <= fresh);
    }

    #[test]
    fn waiting_until_a_deadline_is_never_early() {
        let deadline = Instant::now() + Duration::from_millis(3);
        assert!(wait_until(deadline, Duration::from_micros(100)) >= deadline);
    }
}
