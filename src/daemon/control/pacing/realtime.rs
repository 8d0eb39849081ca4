//! Real-time pacing: absolute deadlines on a grid, the sleep-then-spin before each, skipped
//! ticks, the one phase alignment to the telemetry arrivals and, after it, the early tick once
//! every vehicle's sample of the period is in (blocking on the telemetry signal, or
//! busy-polling the sockets). Data ages count on the wall clock from the tick's wake-up, and
//! setpoints are stamped with the companion's boot clock.

use std::sync::Arc;
use std::time::{Duration, Instant};

use super::super::{run_paced, ControlSetup, ControlShared, LoopStatus, Request, Slot};
use super::{AnswerGrace, Next, Pacing, Tick, TickSource, TimeBase};
use crate::link::{CompanionClock, Telemetry, TelemetrySignal, DATAGRAM_MAX};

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

/// Real time: wall-clock deadlines.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Realtime {
    /// Spin (instead of sleeping) for this long before each deadline: the OS wakes a
    /// sleeping thread late (by how much: `docs/PERFORMANCE.md`).
    pub(crate) spin: Duration,
    /// Align the tick phase to the telemetry arrivals once, before the mission.
    pub(crate) align_to_telemetry: bool,
    /// Once aligned, read the sockets on the control thread in a spin for the window
    /// before each tick instead of blocking until the receive tasks signal an arrival.
    pub(crate) busy_poll: bool,
}

impl Pacing for Realtime {
    fn name(&self) -> &'static str {
        "realtime"
    }

    fn run_loop(&self, setup: ControlSetup, shared: &ControlShared) -> LoopStatus {
        let ticks = RealtimeTicks::new(*self, &setup);
        run_paced(setup, ticks, shared)
    }

    fn skips_link_check(&self) -> Option<&'static str> {
        None
    }

    /// The wall clock waits for no one.
    fn gate_for(&self, _target_s: f64) -> Option<u64> {
        None
    }

    fn reached_s(&self, status: &LoopStatus, target_s: f64) -> Option<f64> {
        Some(status.clock_s).filter(|c| *c >= target_s)
    }

    fn stream_started_s(&self, status: &LoopStatus) -> Option<f64> {
        status.hold_started_s
    }

    fn answer_grace(&self) -> Option<AnswerGrace> {
        None
    }

    fn keeps_disturbance_phase(&self) -> bool {
        false
    }

    fn runs_on_wall_clock(&self) -> bool {
        true
    }
}

/// A tick's time on the wall clock: when the loop woke for it.
#[derive(Debug, Clone, Copy)]
pub(in crate::daemon::control) struct WallTime {
    wake: Instant,
    /// The companion's clock, for `time_boot_ms`.
    boot: CompanionClock,
}

impl TimeBase for WallTime {
    /// Wall time since the sample arrived.
    fn telemetry_age_s(&self, telemetry: Option<&Telemetry>) -> Option<f64> {
        telemetry.map(|t| self.wake.saturating_duration_since(t.received).as_secs_f64())
    }

    fn heartbeat_age_s(&self, heard_at: Option<Instant>) -> Option<f64> {
        heard_at.map(|at| self.wake.saturating_duration_since(at).as_secs_f64())
    }

    /// The wall time since the sample's arrival.
    fn held_us(&self, telemetry: &Telemetry) -> u64 {
        self.wake.saturating_duration_since(telemetry.received).as_micros() as u64
    }

    /// The companion's clock at the wake-up.
    fn boot_ms(&self, _telemetry: Option<&Telemetry>) -> u32 {
        self.boot.boot_ms(self.wake)
    }

    fn answers_new_samples_only(&self) -> bool {
        false
    }
}

/// The one alignment of the tick grid's phase to the telemetry arrivals.
#[derive(Debug)]
struct PhaseAlignment {
    /// `align_to_telemetry`.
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

/// The real-time ticks of one control loop.
#[derive(Debug)]
pub(in crate::daemon::control) struct RealtimeTicks {
    pacing: Realtime,
    period: Duration,
    /// The companion's clock, for `time_boot_ms`.
    boot: CompanionClock,
    signal: Arc<TelemetrySignal>,
    loop_start: Instant,
    /// Deadline `k` is `grid_epoch + k·period`.
    grid_epoch: Instant,
    /// Grid index of the next tick.
    next_k: u64,
    /// The loop ticked last time round: after a pause the grid restarts.
    streaming: bool,
    /// The mission's first tick: its grid index.
    mission_start: Option<u64>,
    alignment: PhaseAlignment,
    /// Ticks skipped because the loop was more than a period late.
    missed_ticks: u64,
    /// Busy poll: the receive buffer, as large as the receive task's so neither reader
    /// truncates what the other would not.
    receive_buffer: Vec<u8>,
}

impl RealtimeTicks {
    /// The ticks of the loop `setup` describes, started now.
    fn new(pacing: Realtime, setup: &ControlSetup) -> RealtimeTicks {
        let (period, vehicles) = (setup.period, setup.links.len());
        // At least 20 ticks, at most ALIGN_SAMPLES, and no more than 0.2 s of them: at 100 Hz
        // the hold before the mission is too short for 200 ticks.
        let align_ticks = ((0.2 / period.as_secs_f64()).round() as usize).clamp(20, ALIGN_SAMPLES);
        let loop_start = Instant::now();
        RealtimeTicks {
            pacing,
            period,
            boot: setup.clock,
            signal: setup.signal.clone(),
            loop_start,
            grid_epoch: loop_start,
            next_k: 0,
            streaming: false,
            mission_start: None,
            alignment: PhaseAlignment {
                enabled: pacing.align_to_telemetry,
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

    /// Waits for deadline `k` (skipping the ticks more than a period late) and returns the
    /// wake-up, the tick's time (µs) and its lateness.
    fn wait(&mut self, slots: &[Slot]) -> (Instant, u64, Duration) {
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
        let spin = self.pacing.spin;
        let wake = if self.alignment.aligned {
            let alignment = &self.alignment;
            wait_until(deadline.checked_sub(alignment.early_window).unwrap_or(deadline), Duration::ZERO);
            let since = deadline.checked_sub(alignment.fresh_since.min(self.period)).unwrap_or(deadline);
            if self.pacing.busy_poll {
                poll_for_period_telemetry(slots, &mut self.receive_buffer, since, deadline)
            } else {
                wait_for_period_telemetry(slots, &self.signal, since, deadline, spin)
            }
        } else {
            wait_until(deadline, spin)
        };
        let time_us = (deadline - self.loop_start).as_micros() as u64;
        (wake, time_us, wake.saturating_duration_since(deadline))
    }
}

impl TickSource for RealtimeTicks {
    type Base = WallTime;

    fn pause(&mut self) {
        self.streaming = false;
    }

    fn next(&mut self, slots: &[Slot], shared: &ControlShared) -> Next<WallTime> {
        let (wake, time_us, lateness) = self.wait(slots);
        self.streaming = true;
        let k = self.next_k;
        self.next_k += 1;
        let starts_mission = self.mission_start.is_none() && shared.orders().request == Request::StartMission;
        if starts_mission {
            self.mission_start = Some(k);
        }
        let mission_t_s = self.mission_start.map(|start| (k - start) as f64 * self.period.as_secs_f64());
        let base = WallTime { wake, boot: self.boot };
        Next::Tick(Tick { time_us, wake, lateness: Some(lateness), mission_t_s, starts_mission, base })
    }

    /// From the phase alignment on, or the mission start if that comes first (the
    /// alignment's own ticks run on an arbitrary grid, so their latency is whatever its phase
    /// happened to be).
    fn measures_latency(&self) -> bool {
        !self.alignment.enabled || self.alignment.aligned || self.mission_start.is_some()
    }

    /// Before the alignment, the sample's arrival phase is collected.
    fn note_arrival(&mut self, received: Instant) {
        let alignment = &mut self.alignment;
        if alignment.enabled && !alignment.aligned && self.mission_start.is_none() {
            alignment.phases.push(
                (received.saturating_duration_since(self.grid_epoch).as_nanos() as u64)
                    % (self.period.as_nanos() as u64).max(1),
            );
        }
    }

    /// Once enough arrival phases are in (and before the mission), shifts the grid onto
    /// them, once.
    fn align_if_ready(&mut self) -> Option<Alignment> {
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

    fn missed_ticks(&self) -> u64 {
        self.missed_ticks
    }
}

/// Sleeps to `deadline - spin`, then spins; returns the wake-up instant.
pub(crate) fn wait_until(deadline: Instant, spin: Duration) -> Instant {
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
/// spinning on the telemetry state, because a timed wait wakes late.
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
pub(crate) struct Alignment {
    /// The shift of the tick grid (ns, in `[0, period)`) that puts each tick `margin` after
    /// the late edge (95th percentile) of the cluster of arrival phases.
    pub(crate) shift_ns: u64,
    /// From the cluster's first arrival to its late edge, ns: small for a few vehicles,
    /// milliseconds for hundreds (their datagrams come one after another, and each vehicle's
    /// stream keeps its own phase; measured in `docs/PERFORMANCE.md`).
    pub(crate) spread_ns: u64,
}

/// Finds the cluster of telemetry arrival phases (ns modulo `period_ns`; it may wrap) and
/// the grid shift that puts a tick `margin_ns` after its late edge.
pub(crate) fn align_to_arrivals(phases_ns: &[u64], period_ns: u64, margin_ns: u64) -> Alignment {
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
