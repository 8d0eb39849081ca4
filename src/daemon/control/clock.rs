//! The control loop's tick clock: when the next tick fires and what time it is. Real time:
//! absolute deadlines on a grid, the sleep-then-spin before each, skipped ticks, the one phase
//! alignment to the telemetry arrivals and, after it, the early tick once every vehicle's
//! sample of the period is in (blocking on the telemetry signal, or busy-polling the
//! sockets). Lockstep: the tick that answers what the vehicles sent up to a hold of the
//! simulation (known complete by the heartbeat each vehicle ends the hold with,
//! sitl/LOCKSTEP.md), and the gate at which the loop withholds its answer. See the module doc
//! of [`super`] for why.
//!
//! The clock yields a [`Tick`]: its time, its lateness, and the mission time once the mission
//! has started; it also says how old a vehicle's data is at that tick and how to stamp the
//! setpoints, since both depend on the pacing.

use std::sync::Arc;
use std::time::{Duration, Instant};

use super::{ControlShared, LoopPacing, Request, Slot};
use crate::link::{FlightClock, Telemetry, TelemetrySignal, VehicleLink, DATAGRAM_MAX};
use crate::sync::lock;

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
/// Lockstep: how long one wait for the vehicles' samples lasts before the loop looks at the
/// lifecycle's requests again.
const LOCKSTEP_RECHECK: Duration = Duration::from_millis(50);
/// Lockstep: how often the loop looks at a closed gate.
const GATE_POLL: Duration = Duration::from_micros(200);
/// Lockstep: once a hold's first new sample is in, the longest wait on the telemetry signal
/// between looks for the hold's closing heartbeats (which raise no signal). A wait, not a
/// spin: on two cores a spinning loop delays the very receive tasks it waits for (measured:
/// spinning for 300-400 µs made each hold 0.4 ms longer).
const HOLD_POLL: Duration = Duration::from_micros(20);
/// Lockstep: how long a vehicle that closed the last hold is waited for, from the hold's
/// first new sample: beyond the SITL's keepalive period (0.2 s), which closes a hold too.
const HOLD_CLOSE_TIMEOUT: Duration = Duration::from_millis(250);

/// One tick, as the clock gives it to the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Tick {
    /// The loop clock at this tick, µs: real time, its deadline since the loop started;
    /// lockstep, the time of the newest sample on the vehicles' clock.
    pub time_us: u64,
    /// When the loop woke for it; compute time and (real time) data ages count from here.
    pub wake: Instant,
    /// Real time: how long after its deadline the tick fired; lockstep: `None`.
    pub lateness: Option<Duration>,
    /// Mission time, s, once the mission has started (`k·P` from the start tick in real
    /// time, the vehicles' clock since the start sample in lockstep).
    pub mission_t_s: Option<f64>,
    /// The mission starts at this tick (t = 0 for every vehicle).
    pub starts_mission: bool,
}

/// What the loop does next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Next {
    /// Run this tick.
    Tick(Tick),
    /// No tick this time round (lockstep: no sample yet): look at the requests again.
    Again,
    /// A stop was requested while the loop waited at the gate.
    Stop,
}

/// Real time: the one alignment of the tick grid's phase to the telemetry arrivals.
#[derive(Debug)]
struct PhaseAlignment {
    /// Real time with `align_to_telemetry`.
    enabled: bool,
    /// Done (or, when not enabled, never to be done).
    aligned: bool,
    /// Arrival phases to collect before aligning: a number of ticks' worth for every vehicle.
    needed: usize,
    /// Arrival phases collected, ns modulo the period.
    phases: Vec<u64>,
    /// Once aligned, how far before its deadline a tick may fire.
    early_window: Duration,
    /// Once aligned, how long before the deadline a sample may have arrived and be this
    /// period's.
    fresh_since: Duration,
}

/// The tick clock of one control loop.
#[derive(Debug)]
pub(super) struct TickClock {
    pacing: LoopPacing,
    period: Duration,
    /// The companion's clock, for `time_boot_ms`.
    flight_clock: FlightClock,
    signal: Arc<TelemetrySignal>,
    loop_start: Instant,
    /// Real time: deadline `k` is `grid_epoch + k·period`.
    grid_epoch: Instant,
    /// Grid index of the next tick.
    next_k: u64,
    /// The loop ticked last time round: after a pause the real-time grid restarts.
    streaming: bool,
    /// Lockstep: the time of the last tick's sample, µs.
    last_tick_us: Option<u64>,
    /// Lockstep: vehicles that did not close the last hold; waited for only `partial_wait`.
    late: Vec<bool>,
    /// Lockstep: when the first sample of the hold being waited for came in.
    first_new_sample: Option<Instant>,
    /// Lockstep scratch: the vehicles whose heartbeat has not closed the hold yet.
    missing: Vec<bool>,
    /// Lockstep: when the last tick was handed out, after its gate: a vehicle's heartbeat
    /// that arrived later closes the hold that tick's answers released (sitl/LOCKSTEP.md).
    /// `None` before the first tick.
    round_start: Option<Instant>,
    /// The mission's first tick: its grid index (real time) or sample time, µs (lockstep).
    mission_start: Option<u64>,
    alignment: PhaseAlignment,
    /// Ticks skipped because the loop was more than a period late.
    missed_ticks: u64,
    /// Busy poll: the receive buffer, as large as the receive task's so neither reader
    /// truncates what the other would not.
    receive_buffer: Vec<u8>,
}

impl TickClock {
    /// A clock for `vehicles` vehicles, started now.
    pub fn new(
        pacing: LoopPacing,
        period: Duration,
        flight_clock: FlightClock,
        signal: Arc<TelemetrySignal>,
        vehicles: usize,
    ) -> TickClock {
        // At least 20 ticks, at most ALIGN_SAMPLES, and no more than 0.2 s of them: at 100 Hz
        // the hold before the mission is too short for 200 ticks.
        let align_ticks = ((0.2 / period.as_secs_f64()).round() as usize).clamp(20, ALIGN_SAMPLES);
        let loop_start = Instant::now();
        TickClock {
            pacing,
            period,
            flight_clock,
            signal,
            loop_start,
            grid_epoch: loop_start,
            next_k: 0,
            streaming: false,
            last_tick_us: None,
            late: vec![false; vehicles],
            round_start: None,
            first_new_sample: None,
            missing: Vec::with_capacity(vehicles),
            mission_start: None,
            alignment: PhaseAlignment {
                enabled: matches!(pacing, LoopPacing::Realtime { align_to_telemetry: true, .. }),
                aligned: false,
                needed: align_ticks * vehicles,
                phases: Vec::with_capacity(align_ticks * vehicles),
                early_window: EARLY_WINDOW,
                fresh_since: FRESH_SINCE,
            },
            missed_ticks: 0,
            receive_buffer: vec![0u8; DATAGRAM_MAX],
        }
    }

    /// The loop is idle: the next tick restarts the real-time grid.
    pub fn pause(&mut self) {
        self.streaming = false;
        self.first_new_sample = None;
    }

    /// Waits for the next tick. The mission starts at it if the lifecycle asks for that now
    /// (read after the wait: in lockstep the request comes with the gate's release).
    pub fn next(&mut self, slots: &[Slot], shared: &ControlShared) -> Next {
        let (wake, time_us, lateness) = match self.pacing {
            LoopPacing::Realtime { spin, busy_poll, .. } => self.wait_realtime(slots, spin, busy_poll),
            LoopPacing::Lockstep { partial_wait } => {
                let Some(time_us) = self.wait_lockstep(slots, partial_wait, shared) else {
                    return Next::Again;
                };
                if !hold_at_gate(shared, time_us) {
                    return Next::Stop;
                }
                let wake = Instant::now();
                self.round_start = Some(wake);
                (wake, time_us, None)
            }
        };
        self.streaming = true;
        let k = self.next_k;
        self.next_k += 1;
        self.last_tick_us = Some(time_us);
        let starts_mission = self.mission_start.is_none() && matches!(*lock(&shared.request), Request::StartMission);
        if starts_mission {
            self.mission_start = Some(match self.pacing {
                LoopPacing::Realtime { .. } => k,
                LoopPacing::Lockstep { .. } => time_us,
            });
        }
        let mission_t_s = self.mission_start.map(|start| match self.pacing {
            LoopPacing::Realtime { .. } => (k - start) as f64 * self.period.as_secs_f64(),
            LoopPacing::Lockstep { .. } => (time_us - start) as f64 * 1e-6,
        });
        Next::Tick(Tick { time_us, wake, lateness, mission_t_s, starts_mission })
    }

    /// Real time: waits for deadline `k` (skipping the ticks more than a period late) and
    /// returns the wake-up, the tick's time (µs) and its lateness.
    fn wait_realtime(&mut self, slots: &[Slot], spin: Duration, busy_poll: bool) -> (Instant, u64, Option<Duration>) {
        if !self.streaming {
            // (Re)start the grid now.
            self.grid_epoch = Instant::now();
            self.next_k = 0;
        }
        let mut deadline = self.grid_epoch + self.period.mul_f64(self.next_k as f64);
        let now = Instant::now();
        if now > deadline + self.period {
            let behind = (now - self.grid_epoch).as_secs_f64() / self.period.as_secs_f64();
            let next = behind.ceil() as u64;
            self.missed_ticks += next.saturating_sub(self.next_k);
            self.next_k = next;
            deadline = self.grid_epoch + self.period.mul_f64(self.next_k as f64);
        }
        // Once the grid is aligned to the telemetry, a tick fires as soon as every vehicle's
        // sample of this period is in, within the early window before its deadline: the
        // answer leaves right after the last sample instead of at the grid point. Still one
        // tick per period on the absolute grid, never later than the deadline. By default
        // the thread blocks on the telemetry signal: on two cores a thread spinning on it
        // delays the very receive tasks it waits for. With busy_poll it reads the sockets
        // itself in the window instead.
        let wake = if self.alignment.aligned {
            let alignment = &self.alignment;
            wait_until(deadline.checked_sub(alignment.early_window).unwrap_or(deadline), Duration::ZERO);
            let since = deadline.checked_sub(alignment.fresh_since.min(self.period)).unwrap_or(deadline);
            if busy_poll {
                poll_for_period_telemetry(slots, &mut self.receive_buffer, since, deadline)
            } else {
                wait_for_period_telemetry(slots, &self.signal, since, deadline, spin)
            }
        } else {
            wait_until(deadline, spin)
        };
        let time_us = (deadline - self.loop_start).as_micros() as u64;
        (wake, time_us, Some(wake.saturating_duration_since(deadline)))
    }

    /// Lockstep: waits for the hold that the last tick's answers let the simulation run to,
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
    /// that did not (a peer that does not close holds) only `partial_wait`. The tick then goes
    /// without the missing ones.
    fn wait_lockstep(&mut self, slots: &[Slot], partial_wait: Duration, shared: &ControlShared) -> Option<u64> {
        let give_up = Instant::now() + LOCKSTEP_RECHECK;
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
            let ticked = newest.and_then(|newest| self.close_hold(slots, &missing, newest, partial_wait));
            self.missing = missing;
            if ticked.is_some() {
                return ticked;
            }
            if Instant::now() >= give_up || matches!(*lock(&shared.request), Request::Stop) {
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

    /// Lockstep, with a new sample of `newest` µs in and the vehicles still `missing` their
    /// heartbeat: the tick's time once none is waited for any longer (the missing ones are
    /// then late), else `None`.
    fn close_hold(&mut self, slots: &[Slot], missing: &[bool], newest: u64, partial_wait: Duration) -> Option<u64> {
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
                    vehicle = slot.step.vehicle,
                    waited_ms = waited.as_secs_f64() * 1e3,
                    "lockstep: no heartbeat closed the hold; ticking without it"
                );
            }
            *late = *missing;
        }
        self.first_new_sample = None;
        Some(newest.max(self.last_tick_us.unwrap_or(0)))
    }

    /// True once the loop measures telemetry-to-setpoint latency: from the phase alignment
    /// on, or the mission start if that comes first (the alignment's own ticks run on an
    /// arbitrary grid, so their latency is whatever its phase happened to be).
    pub fn measures_latency(&self) -> bool {
        !self.alignment.enabled || self.alignment.aligned || self.mission_start.is_some()
    }

    /// A vehicle's new sample that arrived at `received` was used by this tick: before the
    /// alignment, its arrival phase is collected.
    pub fn note_arrival(&mut self, received: Instant) {
        let alignment = &mut self.alignment;
        if alignment.enabled && !alignment.aligned && self.mission_start.is_none() {
            alignment.phases.push(
                (received.saturating_duration_since(self.grid_epoch).as_nanos() as u64)
                    % (self.period.as_nanos() as u64).max(1),
            );
        }
    }

    /// After a tick: once enough arrival phases are in (and before the mission), shifts the
    /// grid onto them, once; returns the alignment made.
    pub fn align_if_ready(&mut self) -> Option<Alignment> {
        let alignment = &mut self.alignment;
        if alignment.aligned || alignment.phases.len() < alignment.needed || self.mission_start.is_some() {
            return None;
        }
        alignment.aligned = true;
        if !alignment.enabled {
            return None;
        }
        let found = align_to_arrivals(&alignment.phases, self.period.as_nanos() as u64, ALIGN_MARGIN.as_nanos() as u64);
        self.grid_epoch += Duration::from_nanos(found.shift_ns);
        (alignment.early_window, alignment.fresh_since) =
            tick_windows(Duration::from_nanos(found.spread_ns), ALIGN_MARGIN, self.period);
        // Next deadline: the first shifted slot after now.
        let since = Instant::now().saturating_duration_since(self.grid_epoch).as_secs_f64();
        self.next_k = (since / self.period.as_secs_f64()).ceil() as u64 + 1;
        Some(found)
    }

    /// Ticks skipped so far because the loop was more than a period late.
    pub fn missed_ticks(&self) -> u64 {
        self.missed_ticks
    }

    /// Age of a vehicle's newest sample at `tick`, s: wall time since it arrived (real
    /// time), or the vehicles' clock since it was taken (lockstep).
    pub fn telemetry_age_s(&self, tick: &Tick, telemetry: Option<&Telemetry>) -> Option<f64> {
        telemetry.map(|t| match self.pacing {
            LoopPacing::Realtime { .. } => tick.wake.saturating_duration_since(t.received).as_secs_f64(),
            LoopPacing::Lockstep { .. } => tick.time_us.saturating_sub(t.sample.time_us) as f64 * 1e-6,
        })
    }

    /// Age of a vehicle's last heartbeat at `tick`, s. Heartbeats carry no time: in lockstep
    /// their wall age says nothing about the simulated link, so it is 0 there and only the
    /// telemetry age counts.
    pub fn heartbeat_age_s(&self, tick: &Tick, link: &VehicleLink) -> Option<f64> {
        match self.pacing {
            LoopPacing::Realtime { .. } => {
                link.heartbeat().map(|h| tick.wake.saturating_duration_since(h.at).as_secs_f64())
            }
            LoopPacing::Lockstep { .. } => Some(0.0),
        }
    }

    /// How long the companion has held `telemetry`'s sample at `tick` before answering it, µs
    /// of the vehicle's clock: the wall time since its arrival in real time, 0 in lockstep
    /// (the vehicle's clock waits for the answer).
    pub fn held_us(&self, tick: &Tick, telemetry: &Telemetry) -> u64 {
        match self.pacing {
            LoopPacing::Realtime { .. } => tick.wake.saturating_duration_since(telemetry.received).as_micros() as u64,
            LoopPacing::Lockstep { .. } => 0,
        }
    }

    /// `time_boot_ms` of the setpoints sent at `tick`: the companion's clock (real time), or
    /// the vehicle's sample's own time so the SITL's lockstep barrier for that sample, and no
    /// later one, releases.
    pub fn boot_ms(&self, tick: &Tick, telemetry: Option<&Telemetry>) -> u32 {
        match self.pacing {
            LoopPacing::Realtime { .. } => self.flight_clock.boot_ms(tick.wake),
            LoopPacing::Lockstep { .. } => (telemetry.map_or(tick.time_us, |t| t.sample.time_us) / 1000) as u32,
        }
    }

    /// True when each vehicle is answered only for a sample it has not been answered for (in
    /// lockstep, where an answer releases the vehicle's clock: one stamped for an older sample
    /// would release the barrier of a sample not yet seen). In real time every vehicle gets a
    /// setpoint every tick, its stream's period.
    pub fn answers_new_samples_only(&self) -> bool {
        matches!(self.pacing, LoopPacing::Lockstep { .. })
    }
}

/// Lockstep: the time of `slot`'s newest sample if no tick has answered it yet, µs.
fn new_sample_us(slot: &Slot) -> Option<u64> {
    let time = slot.link.telemetry().map(|t| t.sample.time_us);
    time.filter(|t| slot.last_used_us.is_none_or(|used| *t > used))
}

/// Lockstep, the gate: while the lifecycle's gate is at or before `time_us`, withholds the
/// tick (the simulation waits) and shows `paused_at_us`; false when a stop came instead.
fn hold_at_gate(shared: &ControlShared, time_us: u64) -> bool {
    let gate = *lock(&shared.gate_us);
    if gate.is_none_or(|g| time_us < g) || matches!(*lock(&shared.request), Request::Stop) {
        return true;
    }
    lock(&shared.status).paused_at_us = Some(time_us);
    let released = loop {
        let gate = *lock(&shared.gate_us);
        let stop = matches!(*lock(&shared.request), Request::Stop);
        if stop || gate.is_none_or(|g| time_us < g) {
            break !stop;
        }
        std::thread::sleep(GATE_POLL);
    };
    lock(&shared.status).paused_at_us = None;
    released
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

/// How many vehicles that have telemetry (and are not lost) lack a sample that arrived at or
/// after `since` and is newer than the one their last tick used. A lost vehicle is not waited
/// for: its telemetry may never come.
fn waiting_for_telemetry(slots: &[Slot], since: Instant) -> usize {
    slots
        .iter()
        .filter(|slot| !slot.step.is_lost())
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
