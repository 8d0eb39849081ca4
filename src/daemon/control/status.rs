//! The loop's status: its running figures (latency histograms, counters, data ages), and the
//! copy of them in [`ControlShared`] that the lifecycle and the live status line read,
//! published every [`STATUS_PERIOD`] and when the mission is complete.

use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::Vector3;

use super::pacing::{Alignment, Tick};
use super::step::StepTally;
use super::{leg_at, ControlShared, LoopStatus};
use crate::daemon::stats::LatencyHistogram;
use crate::metrics::{shape_pairs, ShapePair};
use crate::mission::Mission;
use crate::shaper::warp::{ClockSample, TimeWarp};
use crate::shaper::{LegSpec, StartPose, VehicleReference};

/// How often the status is published.
const STATUS_PERIOD: Duration = Duration::from_millis(20);
/// Above this many vehicles the live shape error is left to the recorder (pairs grow as n²).
const LIVE_SHAPE_MAX_VEHICLES: usize = 20;

/// The loop's status as it runs, and its publication.
#[derive(Debug)]
pub(super) struct StatusPublisher {
    /// Everything but what the steps record (losses, non-finite commands: [`StepTally`]).
    status: LoopStatus,
    lateness: LatencyHistogram,
    compute: LatencyHistogram,
    /// Telemetry arrival to setpoint send.
    latency: LatencyHistogram,
    last_publish: Instant,
    /// The mission's legs: the live shape error is shown from the current leg's t2 (its shape
    /// is reached) to the next leg's start.
    legs: Vec<LegSpec>,
    /// Each leg's pairs, with its shape's distances, for the live shape error; `None` for a
    /// fleet too large for it.
    pairs: Option<Vec<Vec<ShapePair>>>,
}

impl StatusPublisher {
    /// The status of a loop that has not ticked yet.
    pub(crate) fn new(mission: &Mission) -> StatusPublisher {
        let n = mission.vehicles.len();
        StatusPublisher {
            status: LoopStatus {
                ages_s: vec![None; n],
                sliding_abs: vec![None; n],
                vehicle_time_at_start_us: vec![None; n],
                ..LoopStatus::default()
            },
            lateness: LatencyHistogram::default(),
            compute: LatencyHistogram::default(),
            latency: LatencyHistogram::default(),
            last_publish: Instant::now(),
            legs: mission.legs.clone(),
            pairs: (n <= LIVE_SHAPE_MAX_VEHICLES).then(|| {
                let offsets = |leg: &LegSpec| leg.shape.iter().map(|slot| slot.offset_m).collect::<Vec<_>>();
                mission.legs.iter().map(|leg| shape_pairs(&offsets(leg))).collect()
            }),
        }
    }

    /// A tick began: its lateness, and the loop clock at the first one (the hold's start).
    pub(crate) fn tick_started<B>(&mut self, tick: &Tick<B>) {
        if let Some(late) = tick.lateness {
            self.lateness.record(late);
        }
        self.status.hold_started_s.get_or_insert(tick.time_us as f64 * 1e-6);
    }

    /// Every vehicle's reference flown, at the mission's start and at a skip to a leg.
    pub(crate) fn set_references(&mut self, references: Arc<[VehicleReference]>) {
        self.status.references = Some(references);
    }

    /// Every vehicle's start pose at mission t = 0.
    pub(crate) fn set_home(&mut self, home: Arc<[StartPose]>) {
        self.status.home = Some(home);
    }

    /// The formation flies its way back, over `duration_s`.
    pub(crate) fn set_returning(&mut self, duration_s: f64) {
        self.status.returning_s = Some(duration_s);
    }

    /// Vehicle `index`'s clock at mission t = 0, µs.
    pub(crate) fn set_start_time(&mut self, index: usize, time_us: Option<u64>) {
        self.status.vehicle_time_at_start_us[index] = time_us;
    }

    /// Age of vehicle `index`'s newest data at this tick, s.
    pub(crate) fn set_age(&mut self, index: usize, age_s: Option<f64>) {
        self.status.ages_s[index] = age_s;
    }

    /// Adds a tick's lock takes on the control thread.
    pub(crate) fn count_locks(&mut self, lock_takes: u64) {
        self.status.lock_takes += lock_takes;
    }

    /// |s| of vehicle `index`'s command at this tick.
    pub(crate) fn set_sliding(&mut self, index: usize, sliding_abs: f64) {
        self.status.sliding_abs[index] = Some(sliding_abs);
    }

    /// A sample that arrived at `received` has just been answered.
    pub(crate) fn sample_answered(&mut self, received: Instant) {
        self.latency.record(Instant::now().saturating_duration_since(received));
    }

    /// Every vehicle's setpoints of the tick that woke at `wake` are sent.
    pub(crate) fn tick_computed(&mut self, wake: Instant) {
        self.compute.record(Instant::now().saturating_duration_since(wake));
    }

    /// The tick grid was aligned to the telemetry.
    pub(crate) fn aligned(&mut self, alignment: &Alignment) {
        self.status.phase_shift_us = Some(alignment.shift_ns as f64 * 1e-3);
        self.status.arrival_spread_us = Some(alignment.spread_ns as f64 * 1e-3);
    }

    /// The mission clock at the tick at flight time `t_s` (`None`: before the mission):
    /// `clock` and every ramp of `warp`.
    pub(crate) fn set_clock(&mut self, t_s: Option<f64>, clock: Option<ClockSample>, warp: &Arc<TimeWarp>) {
        let status = &mut self.status;
        status.clock = clock;
        status.paused = t_s.is_some_and(|t| warp.stopped_at(t));
        if !Arc::ptr_eq(&status.warp, warp) {
            status.warp = warp.clone();
        }
    }

    /// The tick is done: its counters, and every [`STATUS_PERIOD`] (or once `complete`) the
    /// status published, with the shape error of the vehicles at `positions` (mission order)
    /// and the predictions' totals (both evaluated only then).
    pub(crate) fn tick_done<B>(
        &mut self,
        tick: &Tick<B>,
        complete: bool,
        (missed_ticks, tally): (u64, &StepTally),
        (positions, predictor): (
            impl FnOnce() -> Vec<Vector3<f64>>,
            impl FnOnce() -> Option<crate::guidance::discrete::PredictorSteps>,
        ),
        shared: &ControlShared,
    ) {
        let status = &mut self.status;
        status.ticks += 1;
        status.clock_s = tick.time_us as f64 * 1e-6;
        status.mission_t_s = tick.mission_t_s;
        status.complete = complete;
        status.missed_ticks = missed_ticks;
        status.non_finite_commands = tally.non_finite_commands;
        status.thrust_body_clamps = tally.thrust_body_clamps;
        if self.last_publish.elapsed() < STATUS_PERIOD && !complete {
            return;
        }
        self.last_publish = Instant::now();
        // On the way back no leg is flown and no shape held.
        if let (Some(t), None) = (self.status.clock.map(|c| c.tau_s), self.status.returning_s) {
            let (leg, shaped) = leg_at(&self.legs, t);
            self.status.leg = (self.legs.len() > 1).then_some(leg);
            if let Some(pairs) = &self.pairs {
                // During a leg's shape change there is no shape to be off from.
                self.status.shape_error_m = if shaped { shape_error_m(&pairs[leg], &positions()) } else { None };
            }
        } else if self.status.returning_s.is_some() {
            (self.status.leg, self.status.shape_error_m) = (None, None);
        }
        self.update_percentiles();
        self.status.predictor = predictor();
        let snapshot =
            LoopStatus { losses: tally.losses.clone(), hold_all: tally.hold_all.clone(), ..self.status.clone() };
        // The gate's pause is the clock's to show, not this copy's.
        shared.publish(|published| *published = LoopStatus { paused_at_us: published.paused_at_us, ..snapshot });
    }

    /// The loop has stopped: the final status, published and returned.
    pub(crate) fn finish(
        mut self,
        tally: StepTally,
        predictor: Option<crate::guidance::discrete::PredictorSteps>,
        shared: &ControlShared,
    ) -> LoopStatus {
        self.update_percentiles();
        self.status.predictor = predictor;
        self.status.non_finite_commands = tally.non_finite_commands;
        self.status.thrust_body_clamps = tally.thrust_body_clamps;
        self.status.losses = tally.losses;
        self.status.hold_all = tally.hold_all;
        let last = self.status.clone();
        shared.publish(|published| *published = last);
        self.status
    }

    fn update_percentiles(&mut self) {
        self.status.lateness = self.lateness.percentiles();
        self.status.compute = self.compute.percentiles();
        self.status.telemetry_to_setpoint = self.latency.percentiles();
    }
}

/// The largest deviation of a pair's distance from its desired distance, m.
fn shape_error_m(pairs: &[ShapePair], positions: &[Vector3<f64>]) -> Option<f64> {
    pairs
        .iter()
        .map(|p| ((positions[p.indices.0] - positions[p.indices.1]).norm() - p.desired_distance_m).abs())
        .reduce(f64::max)
}
