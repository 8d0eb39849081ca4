//! The fixed-rate control loop, on its own thread: every tick it reads the newest telemetry
//! of every vehicle, runs shaper + GSMC, and sends both setpoints (84 and 82, one datagram;
//! on the PX4 route one SET_ATTITUDE_TARGET with `thrust_body`, [`route`]) to every vehicle,
//! with no allocation on the send path and no `.await`.
//!
//! Pacings (`Pacing`, chosen once per flight):
//! - real time (`Realtime`): absolute deadlines `epoch + k·P` (no drift); the thread sleeps to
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
//! - lockstep (`Lockstep`, with the SITL's lockstep, `sitl/LOCKSTEP.md`): a tick answers the vehicles'
//!   new ODOMETRY samples up to a hold of the simulation (complete once every vehicle's
//!   heartbeat that ends the hold is in), each stamped with its sample's time (`time_boot_ms`),
//!   and mission time is the vehicles' own clock. A *gate* lets the lifecycle act at exact
//!   simulated times (the loop withholds its answer at the gate, so the simulation waits, and
//!   the loop waits for the lifecycle's orders to change), which makes a whole flight, arming
//!   included, deterministic.
//!
//! The parts: `pacing` gives the ticks (deadlines, spin, alignment, the lockstep gate), each
//! with its time base (data ages, setpoint stamps); `protocol` is what the lifecycle and the
//! loop say to each other (orders one way, the status the other); `step` is one vehicle's
//! part of a tick, pure (loss, reference, command or its bounded fallback, and the message
//! that carries it on the vehicle's route); `status` keeps the figures and publishes them.
//! `run` is the shell that drives them: per tick it asks the pacing's tick source, reads
//! each vehicle's link under one take of its lock (`TickSnapshot`), decides every vehicle
//! (loss, reference), computes and sends the commands (one datagram per vehicle, scratch
//! buffers reused; in lockstep all computed first and sent back to back), records, and
//! publishes.

mod pacing;
mod protocol;
pub mod route;
mod status;
pub(crate) mod step;

use std::sync::Arc;
use std::time::Duration;

use formation_physics::plant::RigidBodyState;
use formation_physics::vehicle::VehicleModel;
use mavlink::dialects::common::MavMessage;
use nalgebra::{UnitQuaternion, Vector3};

use super::recorder::{RecordSender, RowRecord, TickRecord};
use crate::guidance::law::{Law, Predictor, SampleTiming};
use crate::guidance::{Command, GuidanceGains, GuidanceMode};
use crate::link::codec::{attitude_target, attitude_thrust_target, position_target};
use crate::link::{CompanionClock, Telemetry, TelemetrySignal, TickSnapshot, VehicleLink};
use crate::mission::Mission;
use crate::shaper::home::{ReturnLimits, ReturnPlan};
use crate::shaper::warp::{ClockSample, TimeWarp};
use crate::shaper::{replan_references, LegSpec, Reference, StartPose, VehicleReference};
pub(crate) use pacing::{Lockstep, Pacing, Realtime};
use pacing::{Next, Tick, TickSource, TimeBase};
use protocol::TimedRamps;
pub(crate) use protocol::{ControlShared, LoopStatus, Request};
use route::Outgoing;
use status::StatusPublisher;
pub(crate) use step::LossEvent;
use step::{elapsed_s, Answer, Flown, StepSettings, StepTally, Target, VehicleFacts, VehicleStep};

/// Everything the loop needs, moved onto its thread.
pub(crate) struct ControlSetup {
    /// The mission: its formation and vehicles (references, hold poses), its `fly` timeouts
    /// and durations.
    pub(crate) mission: Mission,
    /// The gains the commands are computed with.
    pub(crate) gains: GuidanceGains,
    /// The law the vehicles are flown with.
    pub(crate) law: GuidanceMode,
    /// One link per vehicle, in mission order.
    pub(crate) links: Vec<VehicleLink>,
    /// The companion's clock: `time_boot_ms` of the real-time setpoints counts from its epoch.
    pub(crate) clock: CompanionClock,
    /// The signal every link raises on ODOMETRY, which the loop blocks on.
    pub(crate) signal: Arc<TelemetrySignal>,
    /// The tick period (the guidance rate's inverse).
    pub(crate) period: Duration,
    /// Real time or lockstep: what the loop's ticks come from.
    pub(crate) pacing: Arc<dyn Pacing>,
    /// Where the mission's ticks are recorded (`trace.csv`, metrics), if anywhere.
    pub(crate) recorder: Option<RecordSender>,
}

/// One vehicle in the loop.
#[derive(Debug)]
struct Slot {
    link: VehicleLink,
    /// Its loss state across ticks; carries its id.
    step: VehicleStep,
    /// Where it stands still before the mission: the lifecycle's hold pose, else the
    /// mission's initial pose.
    hold: StartPose,
    /// Its reference, from the mission's first tick on.
    reference: Option<VehicleReference>,
    /// Where its reference started at mission t = 0 (where the way back ends).
    home: StartPose,
    /// Vehicle-clock time of the newest sample a tick has answered, µs.
    last_used_us: Option<u64>,
    /// Its telemetry at the last tick (for the live shape error).
    state: Option<Telemetry>,
    /// Its clock at mission t = 0, µs (the sample the first mission tick answered).
    start_us: Option<u64>,
    /// The last command sent to it (the trace's row when a lockstep tick has nothing new
    /// for it).
    last_command: Option<Command>,
    /// Its distance from its reference at the last tick of the mission, m.
    position_error_m: Option<f64>,
}

/// The setpoint messages and the datagram they are encoded into, reused every tick so that
/// sending allocates nothing.
struct Setpoints {
    scratch: Vec<u8>,
    messages: [MavMessage; 2],
}

impl Setpoints {
    fn new() -> Setpoints {
        Setpoints {
            scratch: Vec::with_capacity(256),
            messages: [
                position_target(0, 0, &Vector3::zeros()),
                attitude_target(0, 0, UnitQuaternion::identity().quaternion()),
            ],
        }
    }

    /// The setpoints of `outgoing` to vehicle `id`, in one datagram; `answers` is the sample
    /// it answers and how long it was held (µs), remembered for the delay measurement.
    fn send(&mut self, link: &VehicleLink, id: u8, time_boot_ms: u32, outgoing: Outgoing, answers: Option<(u64, u64)>) {
        let messages = match outgoing {
            Outgoing::Pair { position_m, attitude } => {
                self.messages[0] = position_target(id, time_boot_ms, &position_m);
                self.messages[1] = attitude_target(id, time_boot_ms, attitude.quaternion());
                &self.messages[..]
            }
            Outgoing::Px4(setpoint) => {
                self.messages[1] = attitude_thrust_target(id, time_boot_ms, setpoint.q, setpoint.thrust_body);
                &self.messages[1..]
            }
            Outgoing::Nothing => return,
        };
        match answers {
            Some((sample_us, held_us)) => link.send_setpoints(&mut self.scratch, messages, sample_us, held_us),
            None => link.send_now(&mut self.scratch, messages),
        };
    }
}

/// Where mission time falls, in ticks of the guidance period.
#[derive(Debug, Clone, Copy)]
struct MissionWindow {
    period_s: f64,
    /// Ticks of `fly.duration_s`: the window the metrics cover.
    mission_ticks: u64,
    /// Ticks of `fly.hold_s` after it, before the mission is complete.
    hold_ticks: u64,
}

impl MissionWindow {
    /// `(in the metrics' window, complete)` at mission time `t_s`.
    fn at(&self, t_s: Option<f64>) -> (bool, bool) {
        let tick = t_s.map(|t| (t / self.period_s).round() as u64);
        (tick.is_some_and(|m| m < self.mission_ticks), tick.is_some_and(|m| m >= self.mission_ticks + self.hold_ticks))
    }
}

/// The leg flown at mission time `t_s` (from 0: the last one started by then) and whether its
/// shape is reached (`t_s` at or past the leg's t2, [`LegSpec::shape_from_s`]).
pub(crate) fn leg_at(legs: &[LegSpec], t_s: f64) -> (usize, bool) {
    let k = legs.partition_point(|leg| leg.start_s <= t_s).saturating_sub(1);
    (k, legs.get(k).is_some_and(|leg| t_s >= leg.shape_from_s()))
}

/// The loop's state between ticks.
struct ControlLoop<T: TickSource> {
    mission: Mission,
    settings: StepSettings,
    slots: Vec<Slot>,
    ticks: T,
    window: MissionWindow,
    tally: StepTally,
    publisher: StatusPublisher,
    setpoints: Setpoints,
    recorder: Option<RecordSender>,
    /// The lifecycle's hold poses have been taken.
    hold_taken: bool,
    /// Each vehicle's tick between its decision and its send (reused).
    pending: Vec<Pending>,
    /// The mission clock: every vehicle's reference is flown at mission time `τ(t)`.
    warp: Arc<TimeWarp>,
    /// The formation flies its way back (its references replaced, the clock restarted): how
    /// long it takes, s; the mission's window no longer applies.
    returning_s: Option<f64>,
    /// The leg to fly from where the formation stops, once the clock has stopped.
    skip_to: Option<usize>,
    /// Ramps of the mission clock waiting for their start.
    timed: TimedRamps,
    /// Flight time of the last mission tick, s.
    last_t_s: Option<f64>,
}

/// What the lifecycle's request leaves the loop to do this time round.
enum Phase {
    Stop,
    Idle,
    Stream,
}

/// Runs the loop, paced as `setup` says, until [`Request::Stop`]; returns the final status.
pub(crate) fn run(setup: ControlSetup, shared: Arc<ControlShared>) -> LoopStatus {
    let pacing = setup.pacing.clone();
    pacing.run_loop(setup, &shared)
}

/// `run` with the pacing's ticks (the pacing's [`Pacing::run_loop`] calls it with its own).
fn run_paced<T: TickSource>(setup: ControlSetup, ticks: T, shared: &ControlShared) -> LoopStatus {
    let mut control = ControlLoop::new(setup, ticks);
    loop {
        match control.phase(shared) {
            Phase::Stop => break,
            Phase::Idle => {
                control.ticks.pause();
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
            Phase::Stream => {}
        }
        match control.ticks.next(&control.slots, shared) {
            Next::Tick(tick) => control.tick(&tick, shared),
            Next::Again => continue,
            Next::Stop => break,
        }
    }
    control.publisher.finish(control.tally, predictor_steps(&control.slots), shared)
}

/// What every vehicle's `discrete-gsmc` prediction has done, summed (`None`: no vehicle flies
/// one): read when the status is published, not every tick.
fn predictor_steps(slots: &[Slot]) -> Option<crate::guidance::discrete::PredictorSteps> {
    slots.iter().filter_map(|s| s.step.predictor_steps()).reduce(|a, b| a + b)
}

impl<T: TickSource> ControlLoop<T> {
    fn new(setup: ControlSetup, ticks: T) -> ControlLoop<T> {
        let ControlSetup { mission, gains, law, links, period, recorder, .. } = setup;
        let period_s = period.as_secs_f64();
        let law = vehicle_law(&mission, gains, law, period_s);
        let slots: Vec<Slot> = links
            .into_iter()
            .zip(&mission.vehicles)
            .enumerate()
            .map(|(index, (link, spec))| Slot {
                link,
                step: VehicleStep::new(mission.vehicle_label(index), law.clone()),
                hold: StartPose { position_m: spec.initial_position_m, attitude: spec.initial_attitude },
                reference: None,
                home: StartPose { position_m: spec.initial_position_m, attitude: spec.initial_attitude },
                last_used_us: None,
                state: None,
                start_us: None,
                last_command: None,
                position_error_m: None,
            })
            .collect();
        ControlLoop {
            settings: StepSettings::new(&mission),
            ticks,
            window: MissionWindow {
                period_s,
                mission_ticks: (mission.fly.duration_s / period_s).round() as u64,
                hold_ticks: (mission.fly.hold_s / period_s).round() as u64,
            },
            tally: StepTally::default(),
            publisher: StatusPublisher::new(&mission),
            setpoints: Setpoints::new(),
            recorder,
            hold_taken: false,
            pending: Vec::with_capacity(slots.len()),
            slots,
            mission,
            warp: Arc::default(),
            returning_s: None,
            skip_to: None,
            timed: TimedRamps::default(),
            last_t_s: None,
        }
    }

    /// Looks at the request without cloning it (during the hold it carries a Vec, and this
    /// runs every tick); the hold poses are copied once.
    fn phase(&mut self, shared: &ControlShared) -> Phase {
        let orders = shared.orders();
        match &orders.request {
            Request::Stop => Phase::Stop,
            Request::Idle => Phase::Idle,
            Request::Hold(poses) if !self.hold_taken => {
                for (slot, pose) in self.slots.iter_mut().zip(poses) {
                    slot.hold = *pose;
                }
                for (slot, route) in self.slots.iter_mut().zip(shared.take_routes().unwrap_or_default()) {
                    slot.step.set_route(route);
                }
                self.hold_taken = true;
                Phase::Stream
            }
            Request::Hold(_) | Request::StartMission => Phase::Stream,
        }
    }

    /// One tick: start the mission if it starts here, step and send every vehicle, record,
    /// align the grid once, publish.
    fn tick(&mut self, tick: &Tick<T::Base>, shared: &ControlShared) {
        let locks_before = crate::sync::lock_takes();
        self.publisher.tick_started(tick);
        if tick.starts_mission {
            self.start_mission(shared.anchor_m());
        }
        let clock = self.clock_at(tick.mission_t_s, shared);
        let tau_s = clock.map(|c| c.tau_s);
        let (in_metrics, complete) = match self.returning_s {
            Some(duration_s) => (false, tau_s.is_some_and(|t| t >= duration_s)),
            None => self.window.at(tau_s),
        };
        let mut rows = match &self.recorder {
            Some(recorder) if tick.mission_t_s.is_some() && !complete => recorder.rows_buffer(self.slots.len()),
            _ => Vec::new(),
        };
        self.steer_all(tick, complete, &mut rows);
        if let (false, None, Some(tau_s)) = (complete, self.returning_s, tau_s) {
            self.check_shape(tick, tau_s);
        }
        self.publisher.tick_computed(tick.wake);
        if let (Some(recorder), Some(t_s)) = (&self.recorder, tick.mission_t_s) {
            if !rows.is_empty() {
                recorder.tick(TickRecord { t_s, tau_s: tau_s.unwrap_or(t_s), in_metrics, rows });
            }
        }
        if let Some(alignment) = self.ticks.align_if_ready() {
            self.publisher.aligned(&alignment);
        }
        let slots = &self.slots;
        let positions =
            || slots.iter().map(|s| s.state.map_or(Vector3::zeros(), |t| t.sample.state.position_m)).collect();
        let figures = (self.ticks.missed_ticks(), &self.tally);
        self.publisher.set_clock(tick.mission_t_s, clock, &self.warp);
        self.publisher.count_locks(crate::sync::lock_takes() - locks_before);
        let predictor = || predictor_steps(slots);
        self.publisher.tick_done(tick, complete, figures, (positions, predictor), shared);
        self.prepare_next_samples();
    }

    /// The mission clock at flight time `t_s` (`None` before the mission), once the ramps
    /// asked for since the last tick start here (each where the one before it ends).
    fn clock_at(&mut self, t_s: Option<f64>, shared: &ControlShared) -> Option<ClockSample> {
        let t_s = t_s?;
        if let Some(limits) = shared.take_return() {
            self.fly_home(t_s, &limits);
        }
        self.skip_to = shared.take_skip().or(self.skip_to);
        if let Some(leg) = self.skip_to.filter(|_| self.warp.stopped_at(t_s)) {
            self.skip_to = None;
            self.fly_leg_from_here(t_s, leg);
        }
        self.start_due_ramps(t_s, shared);
        self.last_t_s = Some(t_s);
        Some(self.warp.at(t_s))
    }

    /// The ramps due to start by flight time `t_s` (this tick), in the order of their starts
    /// ([`TimedRamps::due`]); one agreed across shards that came too late is logged.
    fn start_due_ramps(&mut self, t_s: f64, shared: &ControlShared) {
        for (request, start_s) in self.timed.due(shared.take_clock_requests(), self.last_t_s, t_s) {
            if start_s != request.start_s && request.start_s != protocol::NEXT_TICK_S {
                tracing::warn!(
                    agreed_s = %format!("{:.4}", request.start_s),
                    late_ms = %format!("{:.3}", (t_s - request.start_s) * 1e3),
                    "a mission clock ramp agreed across shards reached the loop after its instant: started at t = {t_s:.4} s"
                );
            }
            self.ramp_clock(start_s, request.rate, request.full_ramp_s);
        }
    }

    /// Ramps the mission clock to `rate` from flight time `start_s` (or the end of the ramp
    /// under way); a resume cancels a skip to a leg not yet begun.
    fn ramp_clock(&mut self, start_s: f64, rate: f64, full_ramp_s: f64) {
        if rate > 0.0 && self.skip_to.take().is_some() {
            tracing::info!("a resume before the formation stopped: the skip to a leg is cancelled");
        }
        if let Some(ramp) = Arc::make_mut(&mut self.warp).ramp_to(start_s, rate, full_ramp_s) {
            tracing::info!(
                from = ramp.from,
                to = ramp.to,
                start_s = %format!("{:.4}", ramp.start_s),
                duration_s = %format!("{:.3}", ramp.duration_s),
                "mission clock ramp"
            );
        }
    }

    /// From flight time `t_s` on, every vehicle flies from its reference's pose now to its
    /// start pose ([`ReturnPlan`]), on a clock restarted at 0.
    fn fly_home(&mut self, t_s: f64, limits: &ReturnLimits) {
        let from = self.reference_poses(t_s);
        let home: Vec<StartPose> = self.slots.iter().map(|s| s.home).collect();
        let ids = self.mission.vehicle_labels();
        let plan = ReturnPlan::certified(&from, &home, limits, &ids, self.mission.safety.min_separation_m);
        self.fly_anew(plan.references, t_s, 0.0);
        self.returning_s = Some(plan.duration_s);
        self.publisher.set_returning(plan.duration_s);
        tracing::info!(t_s = %format!("{t_s:.3}"), duration_s = %format!("{:.3}", plan.duration_s), "flying home");
    }

    /// Every vehicle's reference pose as flown at flight time `t_s` (its hold pose before the
    /// mission).
    fn reference_poses(&self, t_s: f64) -> Vec<StartPose> {
        let flown = |r: &VehicleReference| self.warp.reference_at(r, t_s).pose();
        self.slots.iter().map(|s| s.reference.as_ref().map_or(s.hold, flown)).collect()
    }

    /// From flight time `t_s` on, every vehicle flies `references` (mission order), on the
    /// clock restarted at mission time `tau_s` (its ramps kept for the record).
    fn fly_anew(&mut self, references: Vec<VehicleReference>, t_s: f64, tau_s: f64) {
        self.publisher.set_references(references.clone().into());
        for (slot, reference) in self.slots.iter_mut().zip(references) {
            slot.reference = Some(reference);
        }
        self.warp = Arc::new(self.warp.restart(t_s, tau_s));
    }

    /// From flight time `t_s` on (the formation stopped), leg `leg` and the legs after it are
    /// flown from every vehicle's reference pose now, on a clock restarted at the leg's start.
    fn fly_leg_from_here(&mut self, t_s: f64, leg: usize) {
        let Some(first) = self.mission.legs.get(leg) else { return };
        let start_s = first.start_s;
        let stops = self.reference_poses(t_s);
        let before = leg.checked_sub(1).map(|k| &self.mission.legs[k]);
        let references = replan_references(&self.mission.legs[leg..], before, &stops);
        self.fly_anew(references, t_s, start_s);
        tracing::info!(t_s = %format!("{t_s:.3}"), leg, start_s, "flying a leg from where the formation stopped");
    }

    /// Each commanded vehicle's prediction carried on to its next sample, one period after
    /// the one just answered: work the next tick would otherwise do before its commands, done
    /// now, while the loop waits for that sample (254 vehicles at 100 Hz: 10 model steps
    /// each, about a quarter of a millisecond).
    fn prepare_next_samples(&mut self) {
        let period_us = (self.window.period_s * 1e6).round() as u64;
        for p in &self.pending {
            if let (Work::Law { .. }, Some(timing)) = (&p.work, p.facts.timing) {
                self.slots[p.index].step.prepare(timing.sample_us + period_us);
            }
        }
    }

    /// t = 0: every vehicle's reference from where it is now (or its hold pose, without
    /// telemetry), the formation frame at `anchor_m` when a shard flies a block.
    fn start_mission(&mut self, anchor_m: Option<nalgebra::Vector3<f64>>) {
        let starts: Vec<StartPose> = self
            .slots
            .iter()
            .map(|s| match s.link.telemetry() {
                Some(t) => StartPose { position_m: t.sample.state.position_m, attitude: t.sample.state.attitude },
                None => s.hold,
            })
            .collect();
        let references = match anchor_m {
            Some(anchor_m) => crate::shaper::plan_anchored(&self.mission.legs, anchor_m, &starts),
            None => self.mission.references(&starts),
        };
        self.publisher.set_references(references.clone().into());
        self.publisher.set_home(starts.clone().into());
        for (slot, start) in self.slots.iter_mut().zip(&starts) {
            slot.home = *start;
        }
        for (i, (slot, reference)) in self.slots.iter_mut().zip(references).enumerate() {
            slot.reference = Some(reference);
            slot.start_us = slot.link.telemetry().map(|t| t.sample.time_us);
            self.publisher.set_start_time(i, slot.start_us);
        }
    }

    /// From a leg's t2 to the next leg's start (the last leg: to the end), a pair of vehicles
    /// whose distance is farther from the one of the leg's shape than
    /// `safety.max_shape_error_m` breaks the shape: the one of the two farther from its
    /// reference is lost to the safety bound. Never during a leg's shape change (before its
    /// t2). A pair's error is at most the sum of its two vehicles' position errors, so only
    /// pairs with a vehicle beyond half the bound are measured (no pair at all while every
    /// vehicle tracks its reference).
    fn check_shape(&mut self, tick: &Tick<T::Base>, tau_s: f64) {
        let Some(t_s) = tick.mission_t_s else {
            return;
        };
        let (leg, shaped) = leg_at(&self.mission.legs, tau_s);
        if !shaped {
            return;
        }
        let shape = &self.mission.legs[leg].shape;
        let limit_m = self.mission.safety.max_shape_error_m;
        let flying = |slot: &Slot| !slot.step.is_lost() && slot.state.is_some();
        let suspect = |slot: &Slot| flying(slot) && slot.position_error_m.is_some_and(|e| e > 0.5 * limit_m);
        if !self.slots.iter().any(suspect) {
            return;
        }
        // Positions at the tick's instant, each carried from its sample with its velocity.
        let at_tick = |slot: &Slot| {
            let telemetry = slot.state?;
            let sample_t_s = slot.start_us.map_or(t_s, |start| elapsed_s(start, telemetry.sample.time_us));
            Some(telemetry.sample.state.position_m + telemetry.sample.state.velocity_mps * (t_s - sample_t_s))
        };
        let broken = (0..self.slots.len()).filter(|&i| suspect(&self.slots[i])).find_map(|i| {
            (0..self.slots.len()).filter(|&j| j != i && flying(&self.slots[j])).find_map(|j| {
                let (pi, pj) = (at_tick(&self.slots[i])?, at_tick(&self.slots[j])?);
                let desired_m = (shape[i].offset_m - shape[j].offset_m).norm();
                let distance_m = (pi - pj).norm();
                ((distance_m - desired_m).abs() > limit_m).then_some((i, j, distance_m, desired_m))
            })
        });
        if let Some((i, j, distance_m, desired_m)) = broken {
            let worse = if self.slots[i].position_error_m >= self.slots[j].position_error_m { i } else { j };
            let (a, b) = (&self.slots[i].step.vehicle, &self.slots[j].step.vehicle);
            let reason = format!(
                "vehicles {a} and {b} are {distance_m:.3} m apart, {desired_m:.3} m desired: a shape error of {:.3} m, \
                 beyond safety.max_shape_error_m = {limit_m} m",
                (distance_m - desired_m).abs()
            );
            self.slots[worse].step.lose_to_safety(reason, t_s, &self.settings, &mut self.tally);
        }
    }

    /// One pass over the vehicles: read and decide every vehicle, then compute and send the
    /// commands, with the trace rows when `rows` has room for them. In lockstep every command
    /// is computed before the first is sent, so the sends go out back to back: the simulation
    /// waits for the last one anyway, and a receiver woken by one datagram is still awake for
    /// the next. In real time each command leaves as soon as it is computed, so no vehicle's
    /// answer waits for the rest of the fleet's laws (both measured in `docs/PERFORMANCE.md`).
    fn steer_all(&mut self, tick: &Tick<T::Base>, complete: bool, rows: &mut Vec<RowRecord>) {
        self.decide_all(tick, complete);
        if tick.base.answers_new_samples_only() {
            self.command_all();
        }
        self.send_all(tick, rows);
    }

    /// Each vehicle's telemetry, facts, target and loss decision, into `self.pending`.
    fn decide_all(&mut self, tick: &Tick<T::Base>, complete: bool) {
        let mut pending = std::mem::take(&mut self.pending);
        pending.clear();
        for (index, slot) in self.slots.iter_mut().enumerate() {
            let link = slot.link.tick_snapshot();
            let telemetry = link.telemetry;
            if let Some(alarm) = link.spoofing.filter(|_| !slot.step.is_spoofed()) {
                let t_s = tick.mission_t_s.unwrap_or(0.0);
                slot.step.spoofed(alarm.to_string(), t_s, &self.settings, &mut self.tally);
            }
            slot.state = telemetry;
            let fresh = telemetry.is_some_and(|t| slot.last_used_us.is_none_or(|u| t.sample.time_us > u));
            let held_us = telemetry.map(|t| tick.base.held_us(&t));
            let facts = vehicle_facts(&self.settings, tick, &link, held_us);
            self.publisher.set_age(index, facts.telemetry_age_s);
            let target = target(tick, complete, slot, telemetry, &self.warp);
            let work = if !fresh && tick.base.answers_new_samples_only() {
                let observed = slot.step.observe(&self.settings, &facts, target, &mut self.tally);
                Work::Observed { in_mission: observed.is_some() }
            } else {
                let flown = slot.step.decide(&self.settings, &facts, &target, &mut self.tally);
                Work::Law { target, flown, answer: None }
            };
            pending.push(Pending { index, telemetry, fresh, held_us, facts, work });
        }
        self.pending = pending;
    }

    /// The answer of every decided vehicle, before any is sent.
    fn command_all(&mut self) {
        for p in &mut self.pending {
            if let Work::Law { target, flown, answer } = &mut p.work {
                *answer = Some(self.slots[p.index].step.answer(&p.facts, target, flown));
            }
        }
    }

    /// Sends every vehicle its command (computing it first when [`ControlLoop::command_all`]
    /// has not), and folds the tick into the loop's figures and the trace rows, in the
    /// vehicles' order.
    fn send_all(&mut self, tick: &Tick<T::Base>, rows: &mut Vec<RowRecord>) {
        let pending = std::mem::take(&mut self.pending);
        for p in &pending {
            match &p.work {
                &Work::Observed { in_mission } => {
                    let slot = &self.slots[p.index];
                    if let (true, Some(command)) = (in_mission, slot.last_command) {
                        push_row(rows, slot, tick, p.facts.state, command, &self.warp);
                    }
                }
                Work::Law { target, flown, answer } => {
                    let answer = answer.unwrap_or_else(|| self.slots[p.index].step.answer(&p.facts, target, flown));
                    self.send_one(tick, p, flown.mission(), &answer, rows);
                }
            }
        }
        self.pending = pending;
    }

    /// One vehicle's `answer` out, its figures and its trace row (with `reference`, the
    /// mission's reference at the tick; `None` during the hold).
    fn send_one(
        &mut self,
        tick: &Tick<T::Base>,
        p: &Pending,
        reference: Option<Reference>,
        answer: &Answer,
        rows: &mut Vec<RowRecord>,
    ) {
        self.tally.non_finite_commands += u64::from(answer.non_finite);
        self.tally.thrust_body_clamps += u64::from(matches!(answer.outgoing, Outgoing::Px4(s) if s.clamped));
        let slot = &mut self.slots[p.index];
        slot.last_command = Some(answer.command);
        self.publisher.set_sliding(p.index, answer.command.sliding.norm());
        slot.position_error_m = reference.zip(p.facts.state).map(|(r, state)| (r.position_m - state.position_m).norm());
        let time_boot_ms = tick.base.boot_ms(p.telemetry.as_ref());
        let answers = p.telemetry.zip(p.held_us).map(|(t, held_us)| (t.sample.time_us, held_us));
        self.setpoints.send(&slot.link, slot.step.vehicle.id(), time_boot_ms, answer.outgoing, answers);
        if let Some(tel) = p.telemetry.filter(|_| p.fresh) {
            if self.ticks.measures_latency() {
                self.publisher.sample_answered(tel.received);
            }
            slot.last_used_us = Some(tel.sample.time_us);
            self.ticks.note_arrival(tel.received);
        }
        if reference.is_some() {
            push_row(rows, slot, tick, p.facts.state, answer.command, &self.warp);
        }
    }
}

/// One vehicle's tick between its loss decision and its send (the loop's scratch, reused).
struct Pending {
    /// Its slot.
    index: usize,
    /// Its newest telemetry at the tick.
    telemetry: Option<Telemetry>,
    /// That telemetry is a sample no tick has answered yet.
    fresh: bool,
    /// How long the companion held that sample before this tick, µs.
    held_us: Option<u64>,
    facts: VehicleFacts,
    work: Work,
}

/// What a vehicle's tick does after its decision. The variants differ in size on purpose:
/// the pending list is allocated once and reused, where boxing the law's part would allocate
/// for every vehicle every tick.
#[allow(clippy::large_enum_variant)]
enum Work {
    /// Lockstep with nothing new from it: the loss decision only; in the mission its trace
    /// row repeats the last command.
    Observed { in_mission: bool },
    /// The law's part: what it is to fly, the reference decided, and its answer once computed.
    Law { target: Target, flown: Flown, answer: Option<Answer> },
}

/// What `slot` is to fly at `tick`: its mission reference once the mission has started,
/// else its hold pose.
fn target(
    tick: &Tick<impl TimeBase>,
    complete: bool,
    slot: &Slot,
    telemetry: Option<Telemetry>,
    warp: &Arc<TimeWarp>,
) -> Target {
    match (&slot.reference, tick.mission_t_s) {
        (Some(reference), Some(t_s)) => {
            // In lockstep each vehicle's mission time is its own sample's: a tick may
            // answer samples of several instants when the link delays them unequally.
            let t_s = match (tick.base.answers_new_samples_only(), telemetry, slot.start_us) {
                (true, Some(t), Some(start)) => elapsed_s(start, t.sample.time_us),
                _ => t_s,
            };
            Target::Mission {
                reference: reference.clone(),
                warp: warp.clone(),
                t_s,
                start_us: slot.start_us,
                bounded: !complete,
            }
        }
        _ => Target::Hold(slot.hold),
    }
}

/// What the loop measured of a vehicle at `tick` from its `link`'s snapshot, its newest
/// telemetry held `held_us`.
fn vehicle_facts(
    settings: &StepSettings,
    tick: &Tick<impl TimeBase>,
    link: &TickSnapshot,
    held_us: Option<u64>,
) -> VehicleFacts {
    let telemetry = link.telemetry;
    let timing = telemetry.zip(held_us).map(|(t, held_us)| SampleTiming {
        sample_us: t.sample.time_us,
        effect_us: t.sample.time_us + link.delay_estimate_us.unwrap_or(0) + held_us,
    });
    let telemetry_age_s = tick.base.telemetry_age_s(telemetry.as_ref());
    // Only a vehicle about to be lost needs the gate's count (for the loss's reason).
    let stale = telemetry_age_s.is_some_and(|age| age > 0.5 * settings.telemetry_timeout_s);
    VehicleFacts {
        state: telemetry.map(|t| t.sample.state),
        telemetry_age_s,
        heartbeat_age_s: tick.base.heartbeat_age_s(link.heartbeat_at),
        timing,
        gated_in_a_row: if stale { link.gated_in_a_row } else { 0 },
    }
}

/// The trace row of `slot` at `tick` (when `rows` has room for it): its sample, at the
/// sample's own flight time, with the reference flown there (at mission time `τ` of `warp`),
/// and the command it was sent.
fn push_row(
    rows: &mut Vec<RowRecord>,
    slot: &Slot,
    tick: &Tick<impl TimeBase>,
    state: Option<RigidBodyState>,
    command: Command,
    warp: &TimeWarp,
) {
    let (Some(reference), Some(tick_t_s), true) = (&slot.reference, tick.mission_t_s, rows.capacity() > 0) else {
        return;
    };
    let t_s = match (slot.state, slot.start_us) {
        (Some(t), Some(start)) => elapsed_s(start, t.sample.time_us),
        _ => tick_t_s,
    };
    let (reference, clock) = warp.flown(reference, t_s);
    let state = state.unwrap_or_else(|| RigidBodyState::at_rest(reference.position_m, reference.attitude));
    let sample_us = slot.state.map(|t| t.sample.time_us);
    rows.push(RowRecord { vehicle: slot.step.vehicle.id(), t_s, sample_us, state, reference, command, clock });
}

/// The `law` of one vehicle of `mission` (each vehicle flies its own copy), answering every
/// `period_s`: `discrete-gsmc` predicts with the mission's airframe, PD gains and actuator
/// model at its physics step. A validated mission's airframe always builds (the mission checks
/// mass, inertia and tilt); without the model the law is the paper's rather than nothing.
fn vehicle_law(mission: &Mission, gains: GuidanceGains, law: GuidanceMode, period_s: f64) -> Law {
    let sim = &mission.simulation;
    let model = VehicleModel::new(mission.airframe.clone(), mission.pd_gains, sim.actuators, sim.integrator).ok();
    let predictor = model.as_ref().map(|model| Predictor { model, dt_s: sim.dt_s });
    Law::from_mission(mission, law, gains, period_s, predictor)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// config/tour.toml's legs start at 0, 7 and 18 s with t2 = 6, 10 and 6 s: the shape bound
    /// and the live shape error hold from 6 to 7 s with the line, 17 to 18 s with the line
    /// turned, from 24 s on with the square, and never in between.
    #[test]
    fn the_shape_is_held_from_each_legs_t2_to_the_next_legs_start() {
        let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/tour.toml"));
        let legs = Mission::load(path).expect("tour.toml loads").legs;
        let at = |t_s: f64| leg_at(&legs, t_s);
        let expected = [
            (0.0, (0, false)),
            (5.999, (0, false)),
            (6.0, (0, true)),
            (6.999, (0, true)),
            (7.0, (1, false)),
            (16.999, (1, false)),
            (17.0, (1, true)),
            (18.0, (2, false)),
            (23.999, (2, false)),
            (24.0, (2, true)),
            (30.0, (2, true)),
        ];
        for (t_s, leg) in expected {
            assert_eq!(at(t_s), leg, "at {t_s} s");
        }
        // Before the mission starts (a negative time) no shape is held.
        assert_eq!(at(-1.0), (0, false));
        // A mission without legs' one leg: from its t2 on, as it always was.
        let paper = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"));
        let paper = Mission::load(paper).expect("paper.toml loads").legs;
        assert_eq!(
            (leg_at(&paper, 2.999), leg_at(&paper, 3.0), leg_at(&paper, 1e6)),
            ((0, false), (0, true), (0, true))
        );
    }
}
