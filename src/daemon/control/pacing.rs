//! How the control loop is paced, chosen once per flight: [`Realtime`] (wall-clock deadlines)
//! or [`Lockstep`] (the vehicles' own clock, with a lockstep SITL). Both are a [`Pacing`],
//! which the lifecycle and the loop thread are each handed: the lifecycle asks it what differs
//! between the two (the preflight's link check, where the loop clock stops for it, how long
//! commands' answers are waited for), and the loop thread runs the loop with the pacing's
//! [`TickSource`], monomorphised, so no tick pays for a dynamic call.
//!
//! A tick source yields a [`Tick`]: its time, its lateness, the mission time once the mission
//! has started, and its [`TimeBase`], which says how old a vehicle's data is at that tick and
//! how to stamp the setpoints, so the loop never asks the source again. See the module doc of
//! [`super`] for why the two pacings tick as they do.

mod lockstep;
mod realtime;

use std::time::{Duration, Instant};

use super::{ControlSetup, ControlShared, LoopStatus, Slot};
use crate::link::Telemetry;
pub(crate) use lockstep::Lockstep;
pub(crate) use realtime::{Alignment, Realtime};

/// Real time or lockstep, as the lifecycle and the loop thread see it.
pub(crate) trait Pacing: std::fmt::Debug + Send + Sync {
    /// `realtime` or `lockstep`: the word for it in `summary.json` and `links.json`.
    fn name(&self) -> &'static str;

    /// Runs the control loop on this thread until [`super::Request::Stop`]; returns its final
    /// status.
    fn run_loop(&self, setup: ControlSetup, shared: &ControlShared) -> LoopStatus;

    /// The log line of a preflight that does not measure the links, when it does not.
    fn skips_link_check(&self) -> Option<&'static str>;

    /// Where to set the loop's gate for the lifecycle to act at loop-clock time `target_s`:
    /// `None` when the loop clock does not wait for the lifecycle.
    fn gate_for(&self, target_s: f64) -> Option<u64>;

    /// The loop clock, s, once `status` shows it at or past `target_s` (lockstep: stopped
    /// at the gate [`Pacing::gate_for`] set for it).
    fn reached_s(&self, status: &LoopStatus, target_s: f64) -> Option<f64>;

    /// The loop clock at the hold stream's first tick, s, once `status` shows it (the
    /// lifecycle set the gate at 0 before the stream: in lockstep that tick is withheld).
    fn stream_started_s(&self, status: &LoopStatus) -> Option<f64>;

    /// How commands' answers are awaited: `None`, as they come; else with the loop clock
    /// stopped for a grace, then moving on in steps while they still come.
    fn answer_grace(&self) -> Option<AnswerGrace>;

    /// True when the mission starts on a whole period of a periodic disturbance, so the
    /// vehicles see it with the phase `simulate` uses (t = 0 at the mission's start) and
    /// the two compare.
    fn keeps_disturbance_phase(&self) -> bool;

    /// True when the loop runs on the wall clock: its lateness means something, and a link's
    /// delay is measured on it (TIMESYNC).
    fn runs_on_wall_clock(&self) -> bool;
}

/// How long the loop clock waits for commands' answers, and how it moves on after.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct AnswerGrace {
    /// Wall time the loop clock stays stopped for the answers.
    pub(crate) wait: Duration,
    /// How far the loop clock moves at a time after that while answers are still awaited, s.
    pub(crate) step_s: f64,
}

/// What the control loop's ticks come from: the loop's side of a [`Pacing`].
pub(super) trait TickSource {
    /// The time base of its ticks.
    type Base: TimeBase;

    /// The loop is idle: the next tick starts afresh (real time: the grid restarts).
    fn pause(&mut self);

    /// Waits for the next tick. The mission starts at it if the lifecycle asks for that now
    /// (read after the wait: in lockstep the request comes with the gate's release).
    fn next(&mut self, slots: &[Slot], shared: &ControlShared) -> Next<Self::Base>;

    /// True once the loop measures telemetry-to-setpoint latency.
    fn measures_latency(&self) -> bool {
        true
    }

    /// A vehicle's new sample that arrived at `received` was used by this tick.
    fn note_arrival(&mut self, _received: Instant) {}

    /// After a tick: the alignment of the ticks to the telemetry, when made now.
    fn align_if_ready(&mut self) -> Option<Alignment> {
        None
    }

    /// Ticks skipped so far because the loop was more than a period late.
    fn missed_ticks(&self) -> u64 {
        0
    }
}

/// The time of one tick, as the loop's figures and setpoint stamps need it.
pub(super) trait TimeBase: Copy {
    /// Age of a vehicle's newest sample at the tick, s.
    fn telemetry_age_s(&self, telemetry: Option<&Telemetry>) -> Option<f64>;

    /// Age at the tick of a vehicle's last heartbeat, heard at `heard_at`, s.
    fn heartbeat_age_s(&self, heard_at: Option<Instant>) -> Option<f64>;

    /// How long the companion has held `telemetry`'s sample at the tick before answering
    /// it, µs of the vehicle's clock.
    fn held_us(&self, telemetry: &Telemetry) -> u64;

    /// `time_boot_ms` of the setpoints answering `telemetry` at the tick.
    fn boot_ms(&self, telemetry: Option<&Telemetry>) -> u32;

    /// True when each vehicle is answered only for a sample it has not been answered for (in
    /// lockstep, where an answer releases the vehicle's clock: one stamped for an older sample
    /// would release the barrier of a sample not yet seen). In real time every vehicle gets a
    /// setpoint every tick, its stream's period.
    fn answers_new_samples_only(&self) -> bool;
}

/// One tick, as the tick source gives it to the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Tick<B> {
    /// The loop clock at this tick, µs: real time, its deadline since the loop started;
    /// lockstep, the time of the newest sample on the vehicles' clock.
    pub(crate) time_us: u64,
    /// When the loop woke for it; compute time and (real time) data ages count from here.
    pub(crate) wake: Instant,
    /// Real time: how long after its deadline the tick fired; lockstep: `None`.
    pub(crate) lateness: Option<Duration>,
    /// Mission time, s, once the mission has started (`k·P` from the start tick in real
    /// time, the vehicles' clock since the start sample in lockstep).
    pub(crate) mission_t_s: Option<f64>,
    /// The mission starts at this tick (t = 0 for every vehicle).
    pub(crate) starts_mission: bool,
    /// What the tick's ages and stamps are measured on.
    pub(crate) base: B,
}

/// What the loop does next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Next<B> {
    /// Run this tick.
    Tick(Tick<B>),
    /// No tick this time round (lockstep: no sample yet): look at the requests again.
    Again,
    /// A stop was requested while the loop waited at the gate.
    Stop,
}
