//! The lockstep run loop: simulated time runs as fast as the CPU allows but waits, at each
//! tick, for the setpoints that answer the ODOMETRY each vehicle sent (the barrier of
//! [`super::sim_vehicle::SimVehicle::waiting`]); before the first tick it waits for the start
//! condition ([`super::LockstepStart`]). What a client must do is in `sitl/LOCKSTEP.md`.

use std::time::{Duration, Instant};

use super::config::{LockstepConfig, LockstepStart};
use super::tick::World;
use super::WorldStats;

/// Wall time a lockstep world still waits at t = 0 once its start condition holds, for the
/// rest of the first setpoints (sent together, but on several sockets).
const START_GRACE: Duration = Duration::from_millis(20);

impl World {
    /// Runs until shutdown or simulated time `end_us`, then sends the telemetry of the end
    /// time and returns the run's figures.
    pub(super) async fn run_lockstep(&mut self, lockstep: LockstepConfig, end_us: Option<u64>) -> WorldStats {
        let start = Instant::now();
        let mut waited = Duration::ZERO;
        if lockstep.start != LockstepStart::Immediately {
            waited += self.wait_for_start(lockstep).await;
        }
        for vehicle in &mut self.vehicles {
            vehicle.activate_faults();
        }
        loop {
            if self.stopping() || end_us.is_some_and(|end| self.now_us >= end) {
                break;
            }
            self.drain();
            self.heartbeats_end_holds();
            self.pre_step();
            if self.any_waiting() {
                waited += self.wait_for_setpoints(lockstep).await;
            } else {
                self.send_datagrams();
            }
            self.step();
            self.publish(false);
            // Let the receive tasks run: this is a single-threaded runtime.
            tokio::task::yield_now().await;
        }
        self.pre_step();
        self.send_datagrams();
        self.publish(true);
        let wall = start.elapsed().as_secs_f64();
        tracing::info!(sim_s = %format_args!("{:.3}", self.now_us as f64 * 1e-6), wall_s = wall, "lockstep world stopped");
        self.stats(wall, 0.0, waited.as_secs_f64())
    }

    /// While any vehicle's setpoint stream is alive time holds at its samples, and every
    /// vehicle's heartbeats end the holds instead of following their schedule.
    fn heartbeats_end_holds(&mut self) {
        let now = self.now_us;
        let holding = self.vehicles.iter().any(|v| v.stream_alive(now));
        for vehicle in &mut self.vehicles {
            vehicle.set_heartbeats_end_holds(holding);
        }
    }

    /// Some vehicle's barrier holds time back (clears the barriers whose setpoints came, up to
    /// the first that still holds).
    fn any_waiting(&mut self) -> bool {
        let now = self.now_us;
        self.vehicles.iter_mut().any(|v| v.waiting(now))
    }

    /// Holds t = 0, with keepalives, until `lockstep.start` holds, then [`START_GRACE`] more;
    /// returns the wall time it waited.
    async fn wait_for_start(&mut self, lockstep: LockstepConfig) -> Duration {
        let keepalive = Duration::from_secs_f64(lockstep.keepalive_s);
        self.publish(true);
        self.keepalive();
        let wait_start = Instant::now();
        let started = |world: &World| match lockstep.start {
            LockstepStart::OnFirstSetpoint => world.vehicles.iter().any(|v| v.has_setpoint()),
            _ => world.vehicles.iter().all(|v| v.has_setpoint()),
        };
        while !self.stopping() && !started(self) {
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
        wait_start.elapsed()
    }

    /// Holds the current tick, with keepalives, until no vehicle is waiting or the stall
    /// timeout gives up on those that still are; returns the wall time it waited.
    async fn wait_for_setpoints(&mut self, lockstep: LockstepConfig) -> Duration {
        let keepalive = Duration::from_secs_f64(lockstep.keepalive_s);
        let stall = Duration::from_secs_f64(lockstep.stall_timeout_s);
        self.end_hold();
        self.publish(true);
        let wait_start = Instant::now();
        let mut last_keepalive = wait_start;
        while !self.stopping() && self.any_waiting() {
            let since = wait_start.elapsed();
            if since >= stall {
                let now = self.now_us;
                for vehicle in &mut self.vehicles {
                    vehicle.give_up_barrier(now);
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
        wait_start.elapsed()
    }
}
