//! The state of the operator's commands in one flight, shared by the lifecycle, the dispatcher
//! (`dispatch`, which decides) and the records: what the commands may ask of the vehicles
//! (computed once before the flight), the ending asked for, and every request with its answer.

use std::sync::{Arc, Mutex, OnceLock};
use std::time::SystemTime;

use serde::Serialize;
use tokio::sync::watch;

use super::operator::{CommandSource, OperatorCommand};
use crate::mission::Mission;
use crate::shaper::home::{reference_peaks, ReturnLimits};
use crate::shaper::warp::{ramp_duration_s, RampBounds};
use crate::sync::lock;

/// What the operator's commands may ask of a mission's vehicles, computed once before the
/// flight from its reference's peaks (expected start poses).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct OperatorFigures {
    /// The mission clock's full ramp (rate 1 to 0), s: as short as the mission's
    /// `limits.max_acceleration_mps2` allows ([`ramp_duration_s`]).
    pub(crate) pause_ramp_s: f64,
    /// The way back's limits: the mission's `[limits]`, else its reference's own peaks (what
    /// it already flies), else gentle defaults.
    pub(crate) return_limits: ReturnLimits,
    /// What a ramp may add up to: the warped reference's acceleration within
    /// `limits.max_acceleration_mps2`, else within twice its own peak (the ramp adds at most
    /// as much again); its body angular acceleration within twice its own peak.
    pub(crate) ramp_bounds: RampBounds,
}

impl OperatorFigures {
    /// The figures of `mission`, from its reference's peaks over `[0, its end]`.
    pub(crate) fn of(mission: &Mission) -> OperatorFigures {
        let peaks = reference_peaks(mission);
        let limits = &mission.limits;
        let twice = |peak: f64| (peak > 0.0).then_some(2.0 * peak);
        OperatorFigures {
            pause_ramp_s: ramp_duration_s(&peaks, limits.max_acceleration_mps2),
            ramp_bounds: RampBounds {
                acceleration_mps2: limits.max_acceleration_mps2.or(twice(peaks.acceleration_mps2)),
                angular_acceleration_radps2: twice(peaks.angular_acceleration_radps2),
            },
            return_limits: ReturnLimits::of(limits, &peaks),
        }
    }
}

/// How the operator (or a failsafe) ended the mission, for the lifecycle to carry out.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct EndRequest {
    /// `Land` or `Hold`.
    pub(crate) command: OperatorCommand,
    pub(crate) source: CommandSource,
    /// Flight time of the request, s since mission t = 0.
    pub(crate) at_s: f64,
    /// Why, when a failsafe asked (its message).
    pub(crate) reason: Option<String>,
}

/// One request and its answer, as `outcome.json` lists them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CommandRecord {
    /// Flight time, s since mission t = 0 (`None`: before the mission).
    pub t_s: Option<f64>,
    /// Mission time `τ` then, s.
    pub tau_s: Option<f64>,
    /// Who asked (`the shell (formation ctl)`, `ground station 127.0.0.1:14550`, `a failsafe`).
    pub source: String,
    /// The command's word.
    pub command: String,
    /// The MAV_RESULT name of the answer.
    pub verdict: &'static str,
    /// The answer's line.
    pub text: String,
    /// A command across shards: the flight time its ramp of the mission clock was agreed to
    /// start at, s since this flight's mission t = 0 (the same in every shard); `None`: a
    /// command of this flight alone, from the loop's next tick.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub applies_at_s: Option<f64>,
}

/// What the dispatcher shares with the lifecycle: the ending (watched) and the log.
#[derive(Debug)]
pub(crate) struct Dispatch {
    /// The ending asked for, watched by the lifecycle.
    pub(super) ending: watch::Sender<Option<EndRequest>>,
    /// Every request but `status`, in order.
    pub(super) log: Mutex<Vec<CommandRecord>>,
    /// A shard's: the formation's t = 0 (system clock), from which an instant agreed across
    /// shards is a flight time; set once the shards agreed it.
    pub(super) epoch: OnceLock<SystemTime>,
}

impl Dispatch {
    /// A flight's dispatch state, before any command.
    pub(crate) fn new() -> Arc<Dispatch> {
        Arc::new(Dispatch { ending: watch::Sender::new(None), log: Mutex::new(Vec::new()), epoch: OnceLock::new() })
    }

    /// A shard's: the formation's t = 0 the shards agreed (system clock), before the mission
    /// starts; a second call changes nothing.
    pub(crate) fn set_epoch(&self, epoch: SystemTime) {
        let _ = self.epoch.set(epoch);
    }

    /// The ending, once asked for, and every change of it.
    pub(crate) fn endings(&self) -> watch::Receiver<Option<EndRequest>> {
        self.ending.subscribe()
    }

    /// Every request so far, in order.
    pub(crate) fn log(&self) -> Vec<CommandRecord> {
        lock(&self.log).clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::guidance::uncertainty::MotionPeaks;
    use crate::shaper::expected_starts;

    #[test]
    fn the_tour_pauses_within_its_acceleration_limit_and_returns_within_its_limits() {
        let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/tour.toml"));
        let tour = Mission::load(path).unwrap();
        let figures = OperatorFigures::of(&tour);
        let ramp_s = figures.pause_ramp_s;
        let limits = &tour.limits;
        let expected = ReturnLimits {
            speed_mps: limits.max_speed_mps.unwrap(),
            acceleration_mps2: limits.max_acceleration_mps2.unwrap(),
            angular_rate_radps: limits.max_angular_rate_degps.unwrap().to_radians(),
        };
        assert_eq!(figures.return_limits, expected);
        let limit = tour.limits.max_acceleration_mps2.unwrap();
        // The tour's peaks: its 20 m crossing in 10 s and its square.
        assert!((0.2..=10.0).contains(&ramp_s), "{ramp_s}");
        let references = tour.references(&expected_starts(&tour.vehicles));
        let motion = MotionPeaks::of(&references, tour.reference_end_s(), 0.0);
        assert!(motion.acceleration_mps2.norm() + 1.5 * motion.speed_mps / ramp_s <= limit + 1e-9);
    }
}
