//! What the lifecycle and the control loop say to each other. The lifecycle's orders (its
//! [`Request`] and the lockstep gate) are under one mutex with a condition variable, which the
//! loop's gate waits on; the loop's [`LoopStatus`] is a `tokio::sync::watch` value, whose
//! changes the lifecycle awaits instead of looking at it on a timer.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};

use nalgebra::Vector3;
use tokio::sync::watch;
use tokio::time::Instant;

use super::route::{Px4Hover, Route};
use super::step::LossEvent;
use crate::daemon::stats::Percentiles;
use crate::shaper::home::ReturnLimits;
use crate::shaper::warp::{ClockSample, TimeWarp};
use crate::shaper::{StartPose, VehicleReference};
use crate::sync::lock;

/// What the lifecycle asks of the loop.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Request {
    /// Send nothing (before the hold; the real-time grid restarts when streaming resumes).
    Idle,
    /// Stream hold setpoints at these poses (mission order; a vehicle without one holds its
    /// mission initial pose). Only the first `Hold` request's poses are taken.
    Hold(Vec<StartPose>),
    /// Start the mission clock at the next tick (t = 0 for every vehicle).
    StartMission,
    /// Leave the loop: [`super::run`] returns its final status.
    Stop,
}

/// A ramp's start before any tick's: the tick that takes the request starts it
/// ([`ControlShared::request_clock_rate`]).
pub(super) const NEXT_TICK_S: f64 = f64::NEG_INFINITY;

/// A ramp of the mission clock to start at a flight time: an agreed one
/// ([`ControlShared::request_clock_rate_at`]) or [`NEXT_TICK_S`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TimedRate {
    /// The rate to ramp to (0: pause, 1: resume).
    pub(crate) rate: f64,
    /// A full ramp's length (rate 1 to 0), s; a partial change takes its share.
    pub(crate) full_ramp_s: f64,
    /// Flight time the ramp starts at, s since this flight's mission t = 0.
    pub(crate) start_s: f64,
}

/// The loop's ramps to start at later flight times, in the order of their starts.
#[derive(Debug, Default)]
pub(super) struct TimedRamps {
    pending: Vec<TimedRate>,
}

impl TimedRamps {
    /// Takes `new` and returns the ramps due at the tick at flight time `t_s` (start at or
    /// before it), in the order of their starts, each with the flight time it starts at: its
    /// agreed start when that is not before the last tick's `flown_s` (mission time already
    /// flown is then unchanged: a ramp changes nothing before its start), `t_s` otherwise (it
    /// came too late). Without a last tick, `flown_s` is `t_s`.
    pub(super) fn due(&mut self, new: Vec<TimedRate>, flown_s: Option<f64>, t_s: f64) -> Vec<(TimedRate, f64)> {
        if new.is_empty() && self.pending.first().is_none_or(|r| r.start_s > t_s) {
            return Vec::new();
        }
        self.pending.extend(new);
        self.pending.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
        let due = self.pending.partition_point(|r| r.start_s <= t_s);
        let flown_s = flown_s.unwrap_or(t_s);
        let start = |r: TimedRate| (r, if r.start_s >= flown_s { r.start_s } else { t_s });
        self.pending.drain(..due).map(start).collect()
    }
}

/// The loop's state, published about every 20 ms for the lifecycle and the status line.
#[derive(Debug, Clone, Default)]
pub(crate) struct LoopStatus {
    /// Ticks run (any phase).
    pub(crate) ticks: u64,
    /// The loop's clock now, s (wall since the loop started, or the vehicles' clock).
    pub(crate) clock_s: f64,
    /// Loop clock when hold streaming began.
    pub(crate) hold_started_s: Option<f64>,
    /// Mission time of the last tick, once started.
    pub(crate) mission_t_s: Option<f64>,
    /// The mission and its hold are over (the loop keeps streaming until `Stop`).
    pub(crate) complete: bool,
    /// Lockstep: the sample time the loop is withholding its answer to, µs.
    pub(crate) paused_at_us: Option<u64>,
    /// Loss events, in order.
    pub(crate) losses: Vec<LossEvent>,
    /// A hold-all loss happened: the mission is over.
    pub(crate) hold_all: Option<LossEvent>,
    /// Age of each vehicle's newest data, s.
    pub(crate) ages_s: Vec<Option<f64>>,
    /// Current shape error (small formations only; from the current leg's t2), m.
    pub(crate) shape_error_m: Option<f64>,
    /// The leg being flown, from 0, once the mission started; `None` for a mission of one leg.
    pub(crate) leg: Option<usize>,
    /// The mission clock at the last tick, once the mission started: mission time `τ`, its
    /// rate `ρ` (below 1 while pausing or paused) and `ρ̇`.
    pub(crate) clock: Option<ClockSample>,
    /// The mission clock is stopped: the last ramp took `ρ` to 0 and has ended.
    pub(crate) paused: bool,
    /// Every ramp of the mission clock so far (shared, copied only when a ramp is added).
    pub(crate) warp: Arc<TimeWarp>,
    /// Every vehicle's reference flown (from its measured start pose, or from where the
    /// formation stopped for a skip to a leg), once the mission started.
    pub(crate) references: Option<Arc<[VehicleReference]>>,
    /// Every vehicle's start pose at mission t = 0 (where the way back ends).
    pub(crate) home: Option<Arc<[StartPose]>>,
    /// The formation flies its way back: how long it takes, s (its clock from 0 at the swap).
    pub(crate) returning_s: Option<f64>,
    /// |s| of each vehicle's last command (mission order; `None` before its first).
    pub(crate) sliding_abs: Vec<Option<f64>>,
    /// Vehicle clock at mission t = 0, µs, per vehicle.
    pub(crate) vehicle_time_at_start_us: Vec<Option<u64>>,
    /// Tick lateness (real time), µs.
    pub(crate) lateness: Percentiles,
    /// Time to compute and send one tick for all vehicles, µs.
    pub(crate) compute: Percentiles,
    /// From a telemetry sample's arrival to the send of the setpoints computed from it, µs.
    /// Counted from the phase alignment on (or the mission start, if that comes first): the
    /// alignment's own ticks run on an arbitrary grid to measure where the arrivals fall, so
    /// their latency is whatever that grid's phase happened to be, up to a period.
    pub(crate) telemetry_to_setpoint: Percentiles,
    /// Ticks skipped because the loop was more than a period late.
    pub(crate) missed_ticks: u64,
    /// GSMC commands that came out non-finite and were replaced by the bounded fallback.
    pub(crate) non_finite_commands: u64,
    /// PX4-route setpoints with a `thrust_body` component clamped to ±1.
    pub(crate) thrust_body_clamps: u64,
    /// Tick phase shift applied by the alignment, µs.
    pub(crate) phase_shift_us: Option<f64>,
    /// Spread of the telemetry arrivals of one period found by the alignment, µs.
    pub(crate) arrival_spread_us: Option<f64>,
    /// Locks the control thread took in its ticks, all ticks.
    pub(crate) lock_takes: u64,
    /// What every vehicle's `discrete-gsmc` prediction did, summed (`None`: no vehicle flies
    /// one).
    pub(crate) predictor: Option<crate::guidance::discrete::PredictorSteps>,
}

/// The lifecycle's orders to the loop, read by the loop every time round.
#[derive(Debug)]
pub(super) struct Orders {
    pub(crate) request: Request,
    /// Lockstep: the vehicle-clock time (µs) from which the loop withholds its answers.
    pub(crate) gate_us: Option<u64>,
}

impl Orders {
    /// Lockstep: the tick at `time_us` is withheld (a stop releases it, to end the loop).
    pub(crate) fn holds(&self, time_us: u64) -> bool {
        self.gate_us.is_some_and(|g| time_us >= g) && self.request != Request::Stop
    }
}

/// What the lifecycle and the loop thread share: the lifecycle's orders, the loop's published
/// status, and the routes the handshake chose. Each lock is held for a copy only, but for the
/// gate's wait, which releases the orders' lock while it waits.
#[derive(Debug)]
pub(crate) struct ControlShared {
    orders: Mutex<Orders>,
    /// Raised whenever the orders change: the lockstep gate waits on it.
    orders_changed: Condvar,
    status: watch::Sender<LoopStatus>,
    /// Each vehicle's route from the handshake, taken by the loop with the hold poses.
    routes: Mutex<Option<Vec<Route>>>,
    /// Each vehicle's PX4-route hover figures from the handshake (`None`: the pair's route),
    /// kept for `links.json`.
    px4_hover: Mutex<Vec<Option<Px4Hover>>>,
    /// Ramps of the mission clock asked for, taken by the loop at its next tick, which keeps
    /// each until its start ([`TimedRamps`]).
    clock_requests: Mutex<Vec<TimedRate>>,
    /// `clock_requests` is not empty: the loop's every-tick look without the lock.
    clock_pending: AtomicBool,
    /// The way back is to be flown from the loop's next tick, within these limits.
    return_home: Mutex<Option<ReturnLimits>>,
    /// `return_home` is set.
    return_pending: AtomicBool,
    /// The leg (from 0) to fly next from where the formation stops, once it has stopped.
    skip_to: Mutex<Option<usize>>,
    /// `skip_to` is set.
    skip_pending: AtomicBool,
    /// A shard's formation frame before leg 1 (ENU, m): the whole mission's first vehicle's
    /// start, which another shard may have measured; `None`: this flight's first vehicle's.
    anchor_m: Mutex<Option<Vector3<f64>>>,
}

impl ControlShared {
    /// A loop that starts idle.
    pub(crate) fn new() -> Arc<ControlShared> {
        Arc::new(ControlShared {
            orders: Mutex::new(Orders { request: Request::Idle, gate_us: None }),
            orders_changed: Condvar::new(),
            status: watch::Sender::new(LoopStatus::default()),
            routes: Mutex::new(None),
            px4_hover: Mutex::new(Vec::new()),
            clock_requests: Mutex::new(Vec::new()),
            clock_pending: AtomicBool::new(false),
            return_home: Mutex::new(None),
            return_pending: AtomicBool::new(false),
            skip_to: Mutex::new(None),
            skip_pending: AtomicBool::new(false),
            anchor_m: Mutex::new(None),
        })
    }

    /// The formation frame's origin before leg 1 for the references planned at t = 0 (ENU,
    /// m), set before the mission starts.
    pub(crate) fn set_anchor_m(&self, anchor_m: Vector3<f64>) {
        *lock(&self.anchor_m) = Some(anchor_m);
    }

    /// What [`ControlShared::set_anchor_m`] set.
    pub(crate) fn anchor_m(&self) -> Option<Vector3<f64>> {
        *lock(&self.anchor_m)
    }

    /// Each vehicle's route (mission order), from the handshake; the loop takes them with the
    /// first [`Request::Hold`] (before it, every vehicle has the pair's route).
    pub(crate) fn set_routes(&self, routes: Vec<Route>) {
        *lock(&self.px4_hover) = routes.iter().map(Route::px4_hover).collect();
        *lock(&self.routes) = Some(routes);
    }

    /// Vehicle `index`'s PX4-route hover figures, once the handshake chose its route.
    pub(crate) fn px4_hover(&self, index: usize) -> Option<Px4Hover> {
        lock(&self.px4_hover).get(index).copied().flatten()
    }

    /// Replaces the current request; the loop reads it at its next tick.
    pub(crate) fn request(&self, request: Request) {
        self.order(|orders| orders.request = request);
    }

    /// Lockstep: withhold the answer to samples at or after `gate_us` (vehicle clock) until
    /// the gate moves; `None` opens it. Ignored in real time.
    pub(crate) fn set_gate_us(&self, gate_us: Option<u64>) {
        self.order(|orders| orders.gate_us = gate_us);
    }

    /// The mission's start: [`Request::StartMission`] and the gate opened in one change, so a
    /// lockstep tick released by the gate is the mission's first.
    pub(crate) fn start_mission(&self) {
        self.order(|orders| *orders = Orders { request: Request::StartMission, gate_us: None });
    }

    fn order(&self, change: impl FnOnce(&mut Orders)) {
        change(&mut lock(&self.orders));
        self.orders_changed.notify_all();
    }

    /// A copy of the status as last published (every 20 ms, and at completion).
    pub(crate) fn status(&self) -> LoopStatus {
        self.status.borrow().clone()
    }

    /// Every change of the published status from now on.
    pub(crate) fn status_changes(&self) -> watch::Receiver<LoopStatus> {
        self.status.subscribe()
    }

    /// Waits until `reached` finds what it looks for in the published status (it is asked at
    /// once, then at every change), or until `deadline`; the status then when it did not.
    pub(crate) async fn wait_status<T>(
        &self,
        deadline: std::time::Instant,
        mut reached: impl FnMut(&LoopStatus) -> Option<T>,
    ) -> Result<T, LoopStatus> {
        let mut changes = self.status.subscribe();
        let mut found = None;
        let waited = changes.wait_for(|status| {
            found = reached(status);
            found.is_some()
        });
        // The sender lives in `self`, so the wait ends only with a find or the deadline.
        let in_time = tokio::time::timeout_at(Instant::from_std(deadline), waited).await.is_ok_and(|r| r.is_ok());
        match found {
            Some(value) if in_time => Ok(value),
            _ => Err(self.status()),
        }
    }

    /// Ramps the mission clock's rate to `rate` (0: pause, 1: resume) from the loop's next
    /// tick, or from the end of a ramp under way then, over `full_ramp_s` (a full ramp's
    /// length; a partial one takes its share).
    pub(crate) fn request_clock_rate(&self, rate: f64, full_ramp_s: f64) {
        self.request_clock_rate_at(rate, full_ramp_s, NEXT_TICK_S);
    }

    /// Ramps the mission clock's rate to `rate` over `full_ramp_s` (a full ramp's length)
    /// starting at flight time `start_s` exactly: the loop applies it at its first tick at or
    /// after `start_s`, which lies between that tick and the one before, so no mission time
    /// already flown moves. A request that reaches the loop after a later tick has run starts
    /// at the tick that takes it, and the loop logs how late it is. A ramp still under way at
    /// `start_s` delays it to its end, as [`ControlShared::request_clock_rate`].
    pub(crate) fn request_clock_rate_at(&self, rate: f64, full_ramp_s: f64, start_s: f64) {
        lock(&self.clock_requests).push(TimedRate { rate, full_ramp_s, start_s });
        self.clock_pending.store(true, Ordering::Release);
    }

    /// The loop's side: the ramps asked for since the last take (none: no lock taken).
    pub(super) fn take_clock_requests(&self) -> Vec<TimedRate> {
        if !self.clock_pending.swap(false, Ordering::AcqRel) {
            return Vec::new();
        }
        std::mem::take(&mut *lock(&self.clock_requests))
    }

    /// From the loop's next tick, every vehicle flies from its reference's pose then (the
    /// formation stopped) to its start pose, within `limits` ([`crate::shaper::home::ReturnPlan`]).
    pub(crate) fn request_return(&self, limits: ReturnLimits) {
        *lock(&self.return_home) = Some(limits);
        self.return_pending.store(true, Ordering::Release);
    }

    /// The loop's side: the way back's limits, once asked for (no lock taken otherwise).
    pub(super) fn take_return(&self) -> Option<ReturnLimits> {
        if !self.return_pending.swap(false, Ordering::AcqRel) {
            return None;
        }
        lock(&self.return_home).take()
    }

    /// Once the mission clock has stopped, leg `leg` (from 0) is flown from where the formation
    /// stands ([`crate::shaper::replan_references`]), its clock from the leg's start.
    pub(crate) fn request_skip(&self, leg: usize) {
        *lock(&self.skip_to) = Some(leg);
        self.skip_pending.store(true, Ordering::Release);
    }

    /// The loop's side: the leg to skip to, once asked for (no lock taken otherwise).
    pub(super) fn take_skip(&self) -> Option<usize> {
        if !self.skip_pending.swap(false, Ordering::AcqRel) {
            return None;
        }
        lock(&self.skip_to).take()
    }

    /// The loop's side: its orders, locked for a look.
    pub(super) fn orders(&self) -> MutexGuard<'_, Orders> {
        lock(&self.orders)
    }

    /// The loop's side: waits while `orders` hold the tick at `time_us`, with the lock
    /// released; returns the orders that released it.
    pub(super) fn wait_at_gate<'a>(&self, orders: MutexGuard<'a, Orders>, time_us: u64) -> MutexGuard<'a, Orders> {
        self.orders_changed.wait_while(orders, |orders| orders.holds(time_us)).unwrap_or_else(|e| e.into_inner())
    }

    /// The loop's side: the routes from the handshake, taken once.
    pub(super) fn take_routes(&self) -> Option<Vec<Route>> {
        lock(&self.routes).take()
    }

    /// The loop's side: changes the published status in place, waking the lifecycle's waits.
    pub(super) fn publish(&self, change: impl FnOnce(&mut LoopStatus)) {
        self.status.send_modify(change);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAUSE: TimedRate = TimedRate { rate: 0.0, full_ramp_s: 1.2, start_s: 5.0505 };

    /// Ticks every 1 ms from `phase_s`, the ramps taken at the tick `taken_at` (its index),
    /// applied as the loop applies them: the warp flown.
    fn flown(phase_s: f64, taken_at: usize, requests: &[TimedRate]) -> TimeWarp {
        let (mut timed, mut warp, mut last) = (TimedRamps::default(), TimeWarp::default(), None);
        for k in 0..12_000 {
            let t_s = phase_s + k as f64 * 1e-3;
            let new = if k == taken_at { requests.to_vec() } else { Vec::new() };
            for (request, start_s) in timed.due(new, last, t_s) {
                warp.ramp_to(start_s, request.rate, request.full_ramp_s);
            }
            last = Some(t_s);
        }
        warp
    }

    #[test]
    fn an_agreed_ramp_starts_at_its_instant_whatever_the_ticks_phase() {
        let resume = TimedRate { rate: 1.0, start_s: 8.0, ..PAUSE };
        // Two shards whose 1 ms grids are 0.4 ms apart, told 50 ms ahead in the reverse order.
        let a = flown(0.0, 5_000, &[resume, PAUSE]);
        let b = flown(0.0004, 5_003, &[resume, PAUSE]);
        assert_eq!(a, b, "the same clock in both");
        let ramps = a.ramps();
        assert_eq!((ramps.len(), ramps[0].start_s, ramps[0].duration_s), (2, 5.0505, 1.2));
        // The resume waits for the pause's end.
        assert_eq!((ramps[1].start_s, ramps[1].to), (8.0, 1.0));
        assert_eq!(a.at(9.0).tau_s, b.at(9.0).tau_s);
        // Paused: τ = 5.0505 + 1.2 / 2.
        assert!((a.at(7.0).tau_s - 5.6505).abs() < 1e-12, "{}", a.at(7.0).tau_s);
    }

    #[test]
    fn a_ramp_too_late_for_its_instant_starts_at_the_tick_that_takes_it() {
        let mut timed = TimedRamps::default();
        // Taken at 5.052 s, after the tick at 5.051 s: mission time flown then would move.
        let due = timed.due(vec![PAUSE], Some(5.051), 5.052);
        assert_eq!(due, [(PAUSE, 5.052)]);
        // Between the last tick and this one: at its instant, τ at 5.050 s untouched.
        assert_eq!(timed.due(vec![PAUSE], Some(5.050), 5.051), [(PAUSE, 5.0505)]);
        // Not yet due: kept, then due at its tick.
        assert!(timed.due(vec![PAUSE], Some(5.0), 5.001).is_empty());
        assert!(timed.due(Vec::new(), Some(5.001), 5.002).is_empty());
        assert_eq!(timed.due(Vec::new(), Some(5.050), 5.051), [(PAUSE, 5.0505)]);
        assert!(timed.due(Vec::new(), Some(5.051), 5.052).is_empty(), "taken once");
    }
}
