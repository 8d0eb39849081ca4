//! The real-time run loop: tick `k` runs once the wall clock has passed `start + k·dt`
//! (absolute deadlines, so no drift accumulates); when the world was late it runs the missed
//! ticks at once, and reports the largest lag ([`super::WorldStats::max_lag_s`]).

use std::time::Duration;

use tokio::time::Instant;

use super::tick::World;
use super::WorldStats;

/// In real time, the last part of each wait is a thread sleep rather than tokio's 1 ms timer.
const PRECISE_WAIT: Duration = Duration::from_micros(1500);

impl World {
    /// Runs until shutdown or simulated time `end_us`, then sends the telemetry of the end
    /// time and returns the run's figures.
    pub(super) async fn run_realtime(&mut self, end_us: Option<u64>) -> WorldStats {
        let start = Instant::now();
        let mut max_lag_s: f64 = 0.0;
        while !self.stopping() {
            self.drain();
            max_lag_s = max_lag_s.max(self.catch_up(start, end_us));
            self.publish(false);
            if end_us.is_some_and(|end| self.now_us >= end) {
                break;
            }
            self.sleep_until(start + Duration::from_micros(self.now_us + self.dt_us)).await;
        }
        // The last tick's telemetry: the state at the end time.
        self.pre_step();
        self.publish(true);
        let wall = start.elapsed().as_secs_f64();
        tracing::info!(sim_s = %format_args!("{:.3}", self.now_us as f64 * 1e-6), wall_s = wall, max_lag_s, "real-time world stopped");
        self.stats(wall, max_lag_s, 0.0)
    }

    /// Runs every tick whose deadline has passed (never beyond `end_us`); returns how far
    /// simulated time lagged behind wall time before, s.
    fn catch_up(&mut self, start: Instant, end_us: Option<u64>) -> f64 {
        let elapsed_us = start.elapsed().as_micros() as u64;
        let mut target_us = (elapsed_us / self.dt_us) * self.dt_us;
        if let Some(end) = end_us {
            target_us = target_us.min(end);
        }
        let lag_s = elapsed_us.saturating_sub(self.now_us) as f64 * 1e-6;
        while self.now_us < target_us {
            self.pre_step();
            self.step();
        }
        lag_s
    }

    /// Waits for `deadline`, or less if the world is woken to shut down.
    async fn sleep_until(&self, deadline: Instant) {
        let shared = self.shared();
        // tokio's timer has a 1 ms grain: sleeping on it alone would send each tick's
        // telemetry up to 1 ms late, in bursts. So it only covers the wait down to
        // PRECISE_WAIT; the rest is a thread sleep (tens of µs of slack) on this
        // dedicated thread, then a yield so the receive tasks and the I/O driver run.
        let coarse = deadline.checked_sub(PRECISE_WAIT).filter(|at| *at > Instant::now());
        if let Some(coarse) = coarse {
            tokio::select! {
                _ = tokio::time::sleep_until(coarse) => {}
                _ = shared.wake.notified() => return,
            }
        }
        let remaining = deadline.saturating_duration_since(Instant::now());
        if !remaining.is_zero() {
            std::thread::sleep(remaining);
        }
        tokio::task::yield_now().await;
    }
}
