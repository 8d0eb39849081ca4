//! Seeded link impairments (loss, latency, jitter, duplication, reordering) and outage
//! intervals on one direction of one vehicle's link. Pure: time is the vehicle's clock in µs,
//! randomness comes from [`SplitMix64`], so a run with the same seed and the same traffic
//! makes the same decisions. The SITL's world applies it to its UDP links (and re-exports it
//! as `formation_sitl::faults`, beside its scripted faults); the companion's offline
//! `simulate` applies it to a modelled link, so both draw the same faults from one seed.
//!
//! A [`FaultyLink`] is one direction of one vehicle's link: items go in with
//! [`FaultyLink::submit`] and come out of [`FaultyLink::release`] when their delivery time
//! has come. A [`LinkDirection`] pairs two of them, so that traffic the wall clock paces
//! (heartbeats, TIMESYNC, commands) neither draws from nor queues behind the simulation's own.

use std::collections::BinaryHeap;

use crate::rng::SplitMix64;

/// Impairments applied to every vehicle's link, both directions, each with its own seeded
/// stream (derived from `seed`, the system id and the direction).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkFaults {
    /// Probability that a datagram is lost, in `[0, 1]`.
    pub loss_probability: f64,
    /// Fixed one-way delay.
    pub latency_ms: f64,
    /// Uniform extra delay in `[-jitter, +jitter]` (the total never below zero); without
    /// reordering, jitter keeps the order of the datagrams (each waits for the one before).
    pub jitter_ms: f64,
    /// Probability that a datagram is delivered twice.
    pub duplicate_probability: f64,
    /// Probability that a datagram is held back by an extra `2 · jitter + 5 ms` and may be
    /// overtaken by later ones.
    pub reorder_probability: f64,
    /// Seed of the fault decisions.
    pub seed: u64,
}

impl Default for LinkFaults {
    /// A perfect link.
    fn default() -> Self {
        Self {
            loss_probability: 0.0,
            latency_ms: 0.0,
            jitter_ms: 0.0,
            duplicate_probability: 0.0,
            reorder_probability: 0.0,
            seed: 0,
        }
    }
}

/// A fault setting outside its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("link fault {name} = {value}: {allowed}")]
pub struct FaultError {
    /// The setting.
    pub name: &'static str,
    /// Its value.
    pub value: f64,
    /// What is allowed.
    pub allowed: &'static str,
}

impl LinkFaults {
    /// True when no impairment is configured (the fast path sends directly).
    pub fn is_perfect(&self) -> bool {
        self.loss_probability == 0.0
            && self.latency_ms == 0.0
            && self.jitter_ms == 0.0
            && self.duplicate_probability == 0.0
            && self.reorder_probability == 0.0
    }

    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), FaultError> {
        for (name, value) in [
            ("loss", self.loss_probability),
            ("duplicate", self.duplicate_probability),
            ("reorder", self.reorder_probability),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(FaultError { name, value, allowed: "a probability must lie in [0, 1]" });
            }
        }
        for (name, value) in [("latency_ms", self.latency_ms), ("jitter_ms", self.jitter_ms)] {
            if !(value.is_finite() && (0.0..=60_000.0).contains(&value)) {
                return Err(FaultError { name, value, allowed: "a delay must lie in [0, 60000] ms" });
            }
        }
        Ok(())
    }
}

/// What the fault layer did on one link direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStats {
    /// Items submitted.
    pub submitted: u64,
    /// Lost to the random loss.
    pub lost: u64,
    /// Lost because the link was down (scripted).
    pub link_down: u64,
    /// Extra copies delivered.
    pub duplicated: u64,
    /// Items held back so that later ones could overtake them.
    pub reordered: u64,
    /// Items delivered.
    pub delivered: u64,
}

impl std::ops::Add for LinkStats {
    type Output = LinkStats;

    fn add(self, other: LinkStats) -> LinkStats {
        LinkStats {
            submitted: self.submitted + other.submitted,
            lost: self.lost + other.lost,
            link_down: self.link_down + other.link_down,
            duplicated: self.duplicated + other.duplicated,
            reordered: self.reordered + other.reordered,
            delivered: self.delivered + other.delivered,
        }
    }
}

#[derive(Debug)]
struct Pending<T> {
    release_us: u64,
    order: u64,
    item: T,
}

impl<T> PartialEq for Pending<T> {
    fn eq(&self, other: &Self) -> bool {
        (self.release_us, self.order) == (other.release_us, other.order)
    }
}
impl<T> Eq for Pending<T> {}
impl<T> PartialOrd for Pending<T> {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl<T> Ord for Pending<T> {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        // Min-heap on (release time, submission order): ties leave in submission order.
        (other.release_us, other.order).cmp(&(self.release_us, self.order))
    }
}

/// One direction of one link with its impairments and its delay queue.
#[derive(Debug)]
pub struct FaultyLink<T> {
    faults: LinkFaults,
    rng: SplitMix64,
    queue: BinaryHeap<Pending<T>>,
    order: u64,
    last_in_order_release_us: u64,
    down: Vec<(u64, u64)>,
    stats: LinkStats,
}

fn ms_to_us(ms: f64) -> f64 {
    ms * 1000.0
}

impl<T: Clone> FaultyLink<T> {
    /// A link with `faults`, its random stream fixed by `stream_seed`, and the intervals
    /// `[from_us, to_us)` during which it is down.
    pub fn new(faults: LinkFaults, stream_seed: u64, down: Vec<(u64, u64)>) -> Self {
        Self {
            faults,
            rng: SplitMix64::new(faults.seed ^ stream_seed),
            queue: BinaryHeap::new(),
            order: 0,
            last_in_order_release_us: 0,
            down,
            stats: LinkStats::default(),
        }
    }

    /// True when items pass straight through (no impairment, never down): the caller may
    /// skip the queue.
    pub fn is_transparent(&self) -> bool {
        self.faults.is_perfect() && self.down.is_empty()
    }

    /// True when the link is down at `now_us`.
    pub fn is_down(&self, now_us: u64) -> bool {
        self.down.iter().any(|&(from, to)| (from..to).contains(&now_us))
    }

    /// What happened so far.
    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    /// Counts an item that bypassed the queue (transparent link).
    pub fn count_bypass(&mut self) {
        self.stats.submitted += 1;
        self.stats.delivered += 1;
    }

    /// Counts an item that passed untouched while the faults were not yet active, drawing the
    /// random numbers it would have used: the stream then stays aligned with the items, however
    /// many passed before the faults began.
    pub fn pass_untouched(&mut self) {
        self.draw();
        self.count_bypass();
    }

    /// The random numbers of one item: every one for every item, used or not, so that one
    /// setting does not shift the stream another setting sees.
    fn draw(&mut self) -> (bool, f64, bool, bool, f64) {
        let f = self.faults;
        let lose = self.rng.next_f64() < f.loss_probability;
        let jitter = self.rng.uniform(-1.0, 1.0) * ms_to_us(f.jitter_ms);
        let reorder = self.rng.next_f64() < f.reorder_probability;
        let duplicate = self.rng.next_f64() < f.duplicate_probability;
        let duplicate_lag = self.rng.uniform(0.0, ms_to_us(f.jitter_ms).max(1000.0));
        (lose, jitter, reorder, duplicate, duplicate_lag)
    }

    /// Offers an item at `now_us`; it is lost (false), or queued for delivery (once or twice).
    pub fn submit(&mut self, now_us: u64, item: T) -> bool {
        self.stats.submitted += 1;
        if self.is_down(now_us) {
            self.stats.link_down += 1;
            return false;
        }
        let f = self.faults;
        let (lose, jitter, reorder, duplicate, duplicate_lag) = self.draw();
        if lose {
            self.stats.lost += 1;
            return false;
        }
        let delay = (ms_to_us(f.latency_ms) + jitter).max(0.0);
        let mut release_us = now_us + delay.round() as u64;
        if reorder {
            self.stats.reordered += 1;
            release_us += (ms_to_us(2.0 * f.jitter_ms + 5.0)).round() as u64;
        } else {
            // In order: never before the previous in-order item.
            release_us = release_us.max(self.last_in_order_release_us);
            self.last_in_order_release_us = release_us;
        }
        if duplicate {
            self.stats.duplicated += 1;
            self.push(release_us + duplicate_lag.round() as u64, item.clone());
        }
        self.push(release_us, item);
        true
    }

    fn push(&mut self, release_us: u64, item: T) {
        self.order += 1;
        self.queue.push(Pending { release_us, order: self.order, item });
    }

    /// Moves every item due at `now_us` into `out`, in delivery order.
    pub fn release(&mut self, now_us: u64, out: &mut Vec<T>) {
        while self.queue.peek().is_some_and(|p| p.release_us <= now_us) {
            if let Some(pending) = self.queue.pop() {
                self.stats.delivered += 1;
                out.push(pending.item);
            }
        }
    }

    /// Items waiting.
    pub fn pending(&self) -> usize {
        self.queue.len()
    }
}

/// Whose pace an item keeps, which decides the fault layer it goes through.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Traffic {
    /// The simulation's: telemetry on its schedule, and the setpoints that answer it.
    Simulated,
    /// The wall clock's: heartbeats, TIMESYNC, commands and parameter requests (retried
    /// after wall-clock timeouts) and the vehicle's answers, as many per simulated second as
    /// the run's speed makes. Were they to draw from the simulation's stream, or wait behind
    /// it in order, a lockstep run would see other faults on every run.
    WallClock,
}

/// One direction of one vehicle's link: a fault layer for each [`Traffic`], alike but for
/// their random streams, each keeping its own items in order.
#[derive(Debug)]
pub struct LinkDirection<T> {
    simulated: FaultyLink<T>,
    wall_clock: FaultyLink<T>,
}

impl<T: Clone> LinkDirection<T> {
    /// Both layers with `faults`, their streams fixed by `stream_seed`, down over `down`.
    pub fn new(faults: LinkFaults, stream_seed: u64, down: Vec<(u64, u64)>) -> Self {
        Self {
            simulated: FaultyLink::new(faults, stream_seed, down.clone()),
            wall_clock: FaultyLink::new(faults, stream_seed ^ 0x5851_F42D_4C95_7F2D, down),
        }
    }

    /// The layer of `traffic`.
    pub fn of(&mut self, traffic: Traffic) -> &mut FaultyLink<T> {
        match traffic {
            Traffic::Simulated => &mut self.simulated,
            Traffic::WallClock => &mut self.wall_clock,
        }
    }

    /// True when items pass straight through ([`FaultyLink::is_transparent`]).
    pub fn is_transparent(&self) -> bool {
        self.simulated.is_transparent()
    }

    /// Moves every item due at `now_us` into `out`: the simulation's, then the wall clock's.
    pub fn release(&mut self, now_us: u64, out: &mut Vec<T>) {
        self.simulated.release(now_us, out);
        self.wall_clock.release(now_us, out);
    }

    /// What both layers did.
    pub fn stats(&self) -> LinkStats {
        self.simulated.stats() + self.wall_clock.stats()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(faults: LinkFaults, n: u64) -> (Vec<(u64, u64)>, LinkStats) {
        let mut link = FaultyLink::new(faults, 1, vec![]);
        let mut delivered = Vec::new();
        let mut out = Vec::new();
        for t in 0..(n * 1000 + 200_000) {
            if t % 1000 == 0 && t / 1000 < n {
                link.submit(t, t / 1000);
            }
            link.release(t, &mut out);
            for item in out.drain(..) {
                delivered.push((t, item));
            }
        }
        (delivered, link.stats())
    }

    #[test]
    fn perfect_link_delivers_everything_at_once() {
        let (delivered, stats) = run(LinkFaults::default(), 100);
        assert_eq!(delivered.len(), 100);
        assert!(delivered.iter().all(|&(t, item)| t == item * 1000));
        assert_eq!(stats.delivered, 100);
    }

    #[test]
    fn loss_is_seeded_and_near_its_probability() {
        let faults = LinkFaults { loss_probability: 0.2, seed: 9, ..LinkFaults::default() };
        let (a, stats) = run(faults, 5000);
        let (b, _) = run(faults, 5000);
        assert_eq!(a, b);
        // 1000 ± 28 (1σ) expected losses; 5σ bound.
        assert!((stats.lost as i64 - 1000).abs() < 140, "lost {}", stats.lost);
    }

    #[test]
    fn latency_and_jitter_keep_order_without_reordering() {
        let faults = LinkFaults { latency_ms: 20.0, jitter_ms: 5.0, seed: 3, ..LinkFaults::default() };
        let (delivered, _) = run(faults, 1000);
        assert_eq!(delivered.len(), 1000);
        assert!(delivered.windows(2).all(|w| w[0].1 < w[1].1));
        assert!(delivered.iter().all(|&(t, item)| t >= item * 1000 + 15_000));
    }

    #[test]
    fn reorder_and_duplicate_happen() {
        let faults =
            LinkFaults { reorder_probability: 0.1, duplicate_probability: 0.1, seed: 4, ..LinkFaults::default() };
        let (delivered, stats) = run(faults, 1000);
        assert_eq!(delivered.len() as u64, 1000 + stats.duplicated);
        assert!(stats.duplicated > 50 && stats.reordered > 50);
        assert!(delivered.windows(2).any(|w| w[0].1 > w[1].1), "some overtaking");
    }

    #[test]
    fn link_down_interval_drops_everything() {
        let mut link = FaultyLink::new(LinkFaults::default(), 0, vec![(5, 7)]);
        let mut out = Vec::new();
        for t in 0..10 {
            link.submit(t, t);
            link.release(t, &mut out);
        }
        assert_eq!(out, vec![0, 1, 2, 3, 4, 7, 8, 9]);
        assert_eq!(link.stats().link_down, 2);
    }

    #[test]
    fn wall_clock_traffic_leaves_the_simulations_faults_alone() {
        let faults =
            LinkFaults { latency_ms: 5.0, jitter_ms: 2.0, loss_probability: 0.1, seed: 5, ..LinkFaults::default() };
        // The simulation's items at every ms; wall-clock items in between, as many as `every`
        // makes (a run's speed): the simulation's items come out at the same times either way.
        let run = |every: u64| {
            let mut link = LinkDirection::new(faults, 2, vec![]);
            let (mut out, mut delivered) = (Vec::new(), Vec::new());
            for t in 0..300_000u64 {
                if t % 1000 == 0 {
                    link.of(Traffic::Simulated).submit(t, (true, t));
                }
                if t % every == 7 {
                    link.of(Traffic::WallClock).submit(t, (false, t));
                }
                link.release(t, &mut out);
                delivered.extend(out.drain(..).filter(|(simulated, _)| *simulated).map(|item| (t, item.1)));
            }
            (delivered, link.stats())
        };
        let (slow, slow_stats) = run(700);
        let (fast, fast_stats) = run(90);
        assert_eq!(slow, fast);
        assert!(slow.len() > 250 && slow.len() < 290, "{} of 300 delivered", slow.len());
        assert!(fast_stats.submitted > slow_stats.submitted);
    }

    #[test]
    fn ranges_are_checked() {
        assert!(LinkFaults { loss_probability: 1.5, ..LinkFaults::default() }.validate().is_err());
        assert!(LinkFaults { jitter_ms: f64::NAN, ..LinkFaults::default() }.validate().is_err());
        assert!(LinkFaults::default().validate().is_ok());
    }
}
