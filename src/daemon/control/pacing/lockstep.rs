//! Lockstep pacing (with the SITL's lockstep, sitl/LOCKSTEP.md): the tick that answers what
//! the vehicles sent up to a hold of the simulation (known complete by the heartbeat each
//! vehicle ends the hold with), and the gate at which the loop withholds its answer while the
//! lifecycle acts, waiting on the lifecycle's orders. Data ages count on the vehicles' clock,
//! and each setpoint is stamped with the time of the sample it answers.

use std::time::{Duration, Instant};

use super::super::{run_paced, ControlSetup, ControlShared, LoopStatus, Request, Slot};
use super::{AnswerGrace, Next, Pacing, Tick, TickSource, TimeBase};
use crate::link::{Telemetry, TelemetrySignal};

/// How long one wait for the vehicles' samples lasts before the loop looks at the
/// lifecycle's requests again.
const RECHECK: Duration = Duration::from_millis(50);
/// Once a hold's first new sample is in, the longest wait on the telemetry signal
/// between looks for the hold's closing heartbeats (which raise no signal). A wait, not a
/// spin: on two cores a spinning loop delays the very receive tasks it waits for
/// (`docs/PERFORMANCE.md`).
const HOLD_POLL: Duration = Duration::from_micros(20);
/// How long a vehicle that closed the last hold is waited for, from the hold's
/// first new sample: beyond the SITL's keepalive period (0.2 s), which closes a hold too.
const HOLD_CLOSE_TIMEOUT: Duration = Duration::from_millis(250);
/// How long (wall time) the vehicles' clock waits at its gate for the answers to a command.
/// Answers on a good link are in long before; a command or answer lost on the link is retried
/// after 0.5 s of wall time, and two such losses would outlast the SITL's 1 s stall timeout,
/// cutting the hold stream. After this the clock runs on while the answers come.
const ANSWER_GRACE: Duration = Duration::from_millis(200);
/// How far the vehicles' clock moves at a time while answers are still awaited, s.
const ANSWER_STEP_S: f64 = 0.05;
/// The preflight's line: the link is not measured.
const LINK_CHECK_SKIPPED: &str =
    "preflight: link check skipped in lockstep (the link is simulated, its delays are not the wall clock's)";

/// Lockstep: the vehicles' clock (a lockstep SITL).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Lockstep {
    /// Once one vehicle's sample has arrived, wait at most this long (wall) for the others
    /// before ticking without them (they are late, or their link is down).
    pub(crate) partial_wait: Duration,
}

impl Pacing for Lockstep {
    fn name(&self) -> &'static str {
        "lockstep"
    }

    fn run_loop(&self, setup: ControlSetup, shared: &ControlShared) -> LoopStatus {
        let ticks = LockstepTicks::new(*self, &setup);
        run_paced(setup, ticks, shared)
    }

    /// The link is simulated, and its clock is not the wall's.
    fn skips_link_check(&self) -> Option<&'static str> {
        Some(LINK_CHECK_SKIPPED)
    }

    fn gate_for(&self, target_s: f64) -> Option<u64> {
        Some(gate_us(target_s))
    }

    fn reached_s(&self, status: &LoopStatus, target_s: f64) -> Option<f64> {
        let target_us = gate_us(target_s);
        status.paused_at_us.filter(|p| *p >= target_us).map(|p| p as f64 * 1e-6)
    }

    fn stream_started_s(&self, status: &LoopStatus) -> Option<f64> {
        status.paused_at_us.map(|paused_us| paused_us as f64 * 1e-6)
    }

    /// The vehicles' clock waits at its gate for 200 ms of wall time (so on a good link every
    /// run is the same), then runs on in steps of 0.05 s, the hold stream flowing, while
    /// retries recover a lost command or answer.
    fn answer_grace(&self) -> Option<AnswerGrace> {
        Some(AnswerGrace { wait: ANSWER_GRACE, step_s: ANSWER_STEP_S })
    }

    fn keeps_disturbance_phase(&self) -> bool {
        true
    }

    fn runs_on_wall_clock(&self) -> bool {
        false
    }
}

/// The gate for loop-clock time `target_s`, µs of the vehicles' clock.
fn gate_us(target_s: f64) -> u64 {
    (target_s * 1e6).round() as u64
}

/// A tick's time on the vehicles' clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(in crate::daemon::control) struct VehicleTime {
    time_us: u64,
}

impl TimeBase for VehicleTime {
    /// The vehicles' clock since the sample was taken.
    fn telemetry_age_s(&self, telemetry: Option<&Telemetry>) -> Option<f64> {
        telemetry.map(|t| self.time_us.saturating_sub(t.sample.time_us) as f64 * 1e-6)
    }

    /// Heartbeats carry no time, and their wall age says nothing about the simulated link: 0,
    /// so only the telemetry age counts.
    fn heartbeat_age_s(&self, _heard_at: Option<Instant>) -> Option<f64> {
        Some(0.0)
    }

    /// 0: the vehicle's clock waits for the answer.
    fn held_us(&self, _telemetry: &Telemetry) -> u64 {
        0
    }

    /// The vehicle's sample's own time, so the SITL's lockstep barrier for that sample, and
    /// no later one, releases.
    fn boot_ms(&self, telemetry: Option<&Telemetry>) -> u32 {
        (telemetry.map_or(self.time_us, |t| t.sample.time_us) / 1000) as u32
    }

    fn answers_new_samples_only(&self) -> bool {
        true
    }
}

/// The lockstep ticks of one control loop.
#[derive(Debug)]
pub(in crate::daemon::control) struct LockstepTicks {
    pacing: Lockstep,
    signal: std::sync::Arc<TelemetrySignal>,
    /// The time of the last tick's sample, µs.
    last_tick_us: Option<u64>,
    /// Vehicles that did not close the last hold; waited for only `partial_wait`.
    late: Vec<bool>,
    /// When the first sample of the hold being waited for came in.
    first_new_sample: Option<Instant>,
    /// Scratch: the vehicles whose heartbeat has not closed the hold yet.
    missing: Vec<bool>,
    /// When the last tick was handed out, after its gate: a vehicle's heartbeat that arrived
    /// later closes the hold that tick's answers released (sitl/LOCKSTEP.md). `None` before
    /// the first tick.
    round_start: Option<Instant>,
    /// The mission's first tick: its sample time, µs.
    mission_start: Option<u64>,
}

impl LockstepTicks {
    /// The ticks of the loop `setup` describes.
    fn new(pacing: Lockstep, setup: &ControlSetup) -> LockstepTicks {
        let vehicles = setup.links.len();
        LockstepTicks {
            pacing,
            signal: setup.signal.clone(),
            last_tick_us: None,
            late: vec![false; vehicles],
            first_new_sample: None,
            missing: Vec::with_capacity(vehicles),
            round_start: None,
            mission_start: None,
        }
    }

    /// Waits for the hold that the last tick's answers let the simulation run to,
    /// then returns the tick's time (the newest sample, never before the last tick's), or
    /// `None` to re-check the requests. The SITL ends each hold with a heartbeat from every
    /// vehicle, sent after everything else it sent before the hold (sitl/LOCKSTEP.md); one
    /// vehicle's datagrams are taken in in order, so once every vehicle's heartbeat since the
    /// last tick is in, the loop holds exactly what the simulation sent up to the hold, on
    /// every run, whichever vehicles' samples a faulty link delayed or lost. Before the first
    /// tick (no hold yet) a vehicle is in once it has a new sample.
    ///
    /// A vehicle that closed the last hold is waited for up to [`HOLD_CLOSE_TIMEOUT`] from
    /// the hold's first new sample (a loaded machine may pause a thread for milliseconds); one
    /// that did not (a peer that does not close holds) only [`Lockstep::partial_wait`]. The
    /// tick then goes without the missing ones.
    fn wait_for_hold(&mut self, slots: &[Slot], shared: &ControlShared) -> Option<u64> {
        let give_up = Instant::now() + RECHECK;
        let round_start = self.round_start;
        let is_in = |slot: &Slot| match round_start {
            Some(start) => slot.link.heartbeat().is_some_and(|h| h.at > start),
            None => new_sample_us(slot).is_some(),
        };
        loop {
            let generation = self.signal.generation();
            let newest = slots.iter().filter_map(new_sample_us).max();
            let mut missing = std::mem::take(&mut self.missing);
            missing.clear();
            missing.extend(slots.iter().map(|slot| !is_in(slot)));
            let ticked = newest.and_then(|newest| self.close_hold(slots, &missing, newest));
            self.missing = missing;
            if ticked.is_some() {
                return ticked;
            }
            if Instant::now() >= give_up || shared.orders().request == Request::Stop {
                return None;
            }
            let (arrivals, timeout) = match self.first_new_sample {
                // The hold's heartbeats come with or microseconds behind its samples: wake at
                // the samples that may still come, and look for the heartbeats soon.
                Some(_) => {
                    let to_come = slots.iter().zip(&self.missing).filter(|(s, m)| **m && new_sample_us(s).is_none());
                    (to_come.count() as u64, HOLD_POLL)
                }
                // Nothing new yet: the simulation is still running to its hold.
                None => (1, Duration::from_millis(2)),
            };
            self.signal.wait_arrivals(generation, arrivals, timeout);
        }
    }

    /// With a new sample of `newest` µs in and the vehicles still `missing` their
    /// heartbeat: the tick's time once none is waited for any longer (the missing ones are
    /// then late), else `None`.
    fn close_hold(&mut self, slots: &[Slot], missing: &[bool], newest: u64) -> Option<u64> {
        let partial_wait = self.pacing.partial_wait;
        let first = *self.first_new_sample.get_or_insert_with(Instant::now);
        let waited = first.elapsed();
        let waited_for = |(missing, late): (&bool, &bool)| {
            *missing && waited < if *late { partial_wait } else { HOLD_CLOSE_TIMEOUT }
        };
        if missing.iter().zip(&self.late).any(waited_for) {
            return None;
        }
        for ((slot, late), missing) in slots.iter().zip(self.late.iter_mut()).zip(missing) {
            if *missing && !*late {
                tracing::warn!(
                    vehicle = %slot.step.vehicle,
                    waited_ms = waited.as_secs_f64() * 1e3,
                    "lockstep: no heartbeat closed the hold; ticking without it"
                );
            }
            *late = *missing;
        }
        self.first_new_sample = None;
        Some(newest.max(self.last_tick_us.unwrap_or(0)))
    }
}

impl TickSource for LockstepTicks {
    type Base = VehicleTime;

    fn pause(&mut self) {
        self.first_new_sample = None;
    }

    fn next(&mut self, slots: &[Slot], shared: &ControlShared) -> Next<VehicleTime> {
        let Some(time_us) = self.wait_for_hold(slots, shared) else {
            return Next::Again;
        };
        if !hold_at_gate(shared, time_us) {
            return Next::Stop;
        }
        let wake = Instant::now();
        self.round_start = Some(wake);
        self.last_tick_us = Some(time_us);
        let starts_mission = self.mission_start.is_none() && shared.orders().request == Request::StartMission;
        if starts_mission {
            self.mission_start = Some(time_us);
        }
        let mission_t_s = self.mission_start.map(|start| (time_us - start) as f64 * 1e-6);
        let base = VehicleTime { time_us };
        Next::Tick(Tick { time_us, wake, lateness: None, mission_t_s, starts_mission, base })
    }
}

/// The time of `slot`'s newest sample if no tick has answered it yet, µs.
fn new_sample_us(slot: &Slot) -> Option<u64> {
    let time = slot.link.telemetry().map(|t| t.sample.time_us);
    time.filter(|t| slot.last_used_us.is_none_or(|used| *t > used))
}

/// The gate: while the lifecycle's gate is at or before `time_us`, withholds the
/// tick (the simulation waits) and shows `paused_at_us`, waiting for the orders to change;
/// false when a stop came instead.
fn hold_at_gate(shared: &ControlShared, time_us: u64) -> bool {
    let orders = shared.orders();
    if !orders.holds(time_us) {
        return true;
    }
    shared.publish(|status| status.paused_at_us = Some(time_us));
    let released = shared.wait_at_gate(orders, time_us).request != Request::Stop;
    shared.publish(|status| status.paused_at_us = None);
    released
}

#[cfg(test)]
mod tests {
    use std::time::Instant;

    use super::*;

    /// Runs the gate for a tick at `time_us` on its own thread, as the loop does.
    fn gate_on_a_thread(shared: &std::sync::Arc<ControlShared>, time_us: u64) -> std::thread::JoinHandle<bool> {
        let shared = shared.clone();
        std::thread::spawn(move || hold_at_gate(&shared, time_us))
    }

    #[tokio::test]
    async fn the_gate_holds_a_tick_until_the_lifecycle_moves_it_and_a_stop_ends_the_wait() {
        let shared = ControlShared::new();
        let deadline = || Instant::now() + Duration::from_secs(5);
        // An open gate, or one beyond the tick, lets it through at once.
        assert!(hold_at_gate(&shared, 1_000));
        shared.set_gate_us(Some(1_001));
        assert!(hold_at_gate(&shared, 1_000));

        shared.set_gate_us(Some(1_000));
        let held = gate_on_a_thread(&shared, 1_000);
        let paused = shared.wait_status(deadline(), |s| s.paused_at_us).await;
        assert_eq!(paused.ok(), Some(1_000));
        assert!(!held.is_finished());
        shared.set_gate_us(Some(2_000));
        assert!(held.join().unwrap(), "released by the gate's move");
        assert_eq!(shared.wait_status(deadline(), |s| s.paused_at_us.is_none().then_some(())).await.ok(), Some(()));

        let held = gate_on_a_thread(&shared, 2_500);
        assert_eq!(shared.wait_status(deadline(), |s| s.paused_at_us).await.ok(), Some(2_500));
        shared.request(Request::Stop);
        assert!(!held.join().unwrap(), "a stop ends the wait, and the tick");
    }

    #[tokio::test]
    async fn a_wait_on_the_status_ends_at_its_deadline_with_the_status_then() {
        let shared = ControlShared::new();
        shared.publish(|s| s.clock_s = 1.5);
        let started = Instant::now();
        let waited =
            shared.wait_status(started + Duration::from_millis(50), |s| (s.clock_s >= 2.0).then_some(())).await;
        assert_eq!(waited.map_err(|s| s.clock_s), Err(1.5));
        assert!(started.elapsed() >= Duration::from_millis(50));
    }
}
