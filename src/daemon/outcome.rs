//! How a flight ended ([`FlyOutcome`], written to `outcome.json`, with the process's exit
//! status) and why one could not start ([`FlyError`]).

use std::path::PathBuf;

use serde::Serialize;

use super::control::LossEvent;
use super::operation::CommandRecord;

/// How a flight ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "outcome", rename_all = "kebab-case")]
pub enum FlyOutcome {
    /// The mission, its hold and `on_complete` were done.
    Completed {
        /// Vehicles lost on the way (with `on_vehicle_lost = "continue"`).
        losses: Vec<LossEvent>,
        /// Ids of the vehicles whose telemetry had not come back at the end (exit status 4).
        still_lost: Vec<crate::mission::VehicleName>,
    },
    /// Refused before arming anything.
    Refused {
        /// Every problem the start-pose check found, one sentence each.
        problems: Vec<String>,
    },
    /// A vehicle was lost with `on_vehicle_lost = "hold-all"`, or its link showed a second
    /// sequence stream with `safety.on_spoofing = "hold-all"` (the event's kind says which).
    VehicleLost {
        /// The first loss, which ended the mission.
        event: LossEvent,
        /// What each vehicle answered to HOLD.
        hold: Vec<String>,
    },
    /// The operator (`formation ctl`, a ground station) or a failsafe ended the mission
    /// before its end: every vehicle landed, or held.
    Ended {
        /// Who: `the operator (SOURCE)` or `a failsafe: MESSAGE`.
        by: String,
        /// What was done: landed, returned (and landed), or held.
        how: Ending,
        /// Flight time of the command, s since mission t = 0.
        at_s: f64,
        /// What each vehicle answered to HOLD (empty for a landing).
        hold: Vec<String>,
    },
    /// Ctrl-C or SIGTERM.
    Interrupted {
        /// The lifecycle step running then, by name.
        step: String,
        /// What each vehicle answered to HOLD (empty before arming).
        hold: Vec<String>,
    },
    /// A lifecycle step failed (timeout, refused command).
    Failed {
        /// The step that failed, by name.
        step: String,
        /// What failed: the value, the limit, and the vehicles concerned.
        message: String,
        /// What each vehicle answered to HOLD (empty before arming).
        hold: Vec<String>,
    },
}

/// How the operator (or a failsafe) ended a mission.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Ending {
    /// The formation stopped, then every vehicle landed where it was.
    Landed,
    /// The formation stopped, flew back to its start poses and landed there.
    Returned,
    /// Every vehicle to HOLD where it was.
    Held,
}

impl FlyOutcome {
    /// The process exit status: 0 completed, 1 failed, 2 refused, 3 vehicle lost or its link
    /// spoofed (hold-all),
    /// 4 completed with a vehicle still lost (continue), 5 a safety bound broken (the mission
    /// stopped under hold-all, or flown to its end without that vehicle under continue: never
    /// "completed"), 7 ended by the operator, 8 ended by a failsafe, 130 interrupted; a
    /// completed mission whose recording is incomplete exits 6 (`OutcomeRecord`,
    /// `FlyReport::exit_code`).
    pub fn exit_code(&self) -> u8 {
        match self {
            FlyOutcome::Completed { losses, .. } if losses.iter().any(LossEvent::is_safety) => 5,
            FlyOutcome::Completed { still_lost, .. } if still_lost.is_empty() => 0,
            FlyOutcome::Completed { .. } => 4,
            FlyOutcome::Failed { .. } => 1,
            FlyOutcome::Refused { .. } => 2,
            FlyOutcome::VehicleLost { event, .. } if event.is_safety() => 5,
            FlyOutcome::VehicleLost { .. } => 3,
            FlyOutcome::Ended { by, .. } if by.starts_with("a failsafe") => 8,
            FlyOutcome::Ended { .. } => 7,
            FlyOutcome::Interrupted { .. } => 130,
        }
    }
}

impl std::fmt::Display for FlyOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let hold = |f: &mut std::fmt::Formatter<'_>, hold: &[String]| {
            if hold.is_empty() {
                Ok(())
            } else {
                write!(f, "; every vehicle commanded to HOLD: {}", hold.join(", "))
            }
        };
        match self {
            FlyOutcome::Completed { losses, still_lost } => write_completed(f, losses, still_lost),
            FlyOutcome::Refused { problems } => write!(f, "refused before arming anything: {}", problems.join("; ")),
            FlyOutcome::VehicleLost { event, hold: h } if event.is_safety() => {
                write!(
                    f,
                    "vehicle {} broke a safety bound at t = {:.3} s: {}; mission stopped (on_vehicle_lost = hold-all)",
                    event.vehicle, event.detected_at_s, event.reason
                )?;
                hold(f, h)
            }
            FlyOutcome::VehicleLost { event, hold: h } if event.is_spoofing() => {
                write!(
                    f,
                    "at t = {:.3} s {}; mission stopped (safety.on_spoofing = hold-all)",
                    event.detected_at_s, event.reason
                )?;
                hold(f, h)
            }
            FlyOutcome::VehicleLost { event, hold: h } => {
                write!(
                    f,
                    "vehicle {} lost at t = {:.3} s: {} (data {:.3} s old); mission stopped (on_vehicle_lost = hold-all)",
                    event.vehicle, event.detected_at_s, event.reason, event.age_s
                )?;
                hold(f, h)
            }
            FlyOutcome::Ended { by, how: Ending::Landed, at_s, .. } => {
                write!(
                    f,
                    "landed by {by} at t = {at_s:.3} s: every vehicle landed and disarmed; the mission NOT completed"
                )
            }
            FlyOutcome::Ended { by, how: Ending::Returned, at_s, .. } => write!(
                f,
                "returned and landed by {by} from t = {at_s:.3} s: every vehicle flown back to its start pose, landed \
                 and disarmed; the mission NOT completed"
            ),
            FlyOutcome::Ended { by, how: Ending::Held, at_s, hold: h } => {
                write!(f, "held by {by} at t = {at_s:.3} s; the mission NOT completed")?;
                hold(f, h)
            }
            FlyOutcome::Interrupted { step, hold: h } => {
                write!(f, "interrupted during {step}")?;
                hold(f, h)
            }
            FlyOutcome::Failed { step, message, hold: h } => {
                write!(f, "{step} failed: {message}")?;
                hold(f, h)
            }
        }
    }
}

/// A mission flown to its end: completed or not, and every loss on the way.
fn write_completed(
    f: &mut std::fmt::Formatter<'_>,
    losses: &[LossEvent],
    still_lost: &[crate::mission::VehicleName],
) -> std::fmt::Result {
    if losses.iter().any(LossEvent::is_safety) {
        write!(f, "mission flown to its end, NOT completed: a safety bound was broken")?;
    } else {
        write!(f, "mission completed")?;
    }
    for l in losses {
        if l.is_spoofing() {
            write!(f, "; at t = {:.3} s {} (safety.on_spoofing = warn)", l.detected_at_s, l.reason)?;
            continue;
        }
        write!(f, "; vehicle {} was lost at t = {:.3} s ({})", l.vehicle, l.detected_at_s, l.reason)?;
        match l.recovered_at_s {
            Some(t) => write!(f, ", back at t = {t:.3} s")?,
            None => write!(f, ", not back")?,
        }
    }
    if !still_lost.is_empty() {
        let names: Vec<String> = still_lost.iter().map(ToString::to_string).collect();
        write!(f, "; still lost at the end: [{}]", names.join(", "))?;
    }
    Ok(())
}

/// `outcome.json`: the outcome's fields, the exit status, and whether the recording is complete.
#[derive(Debug, Serialize)]
pub(crate) struct OutcomeRecord<'a> {
    /// How the flight ended.
    #[serde(flatten)]
    pub(crate) outcome: &'a FlyOutcome,
    /// The process's exit status (6: completed, recording incomplete).
    pub(crate) exit_status: u8,
    /// True when every record was written to its end.
    pub(crate) recording_complete: bool,
    /// What the recording lacks, one sentence each.
    pub(crate) recording_problems: &'a [String],
    /// Every operator command (and failsafe request) with its source, instant and answer.
    pub(crate) commands: &'a [CommandRecord],
    /// Every ramp of the mission clock, as the loop flew it (flight time, mission time, the
    /// rates before and after, the length): the mission's re-timing by the pauses.
    pub(crate) clock_ramps: &'a [crate::shaper::warp::Ramp],
}

impl<'a> OutcomeRecord<'a> {
    /// The record of `outcome` with `recording`'s problems.
    pub(crate) fn new(outcome: &'a FlyOutcome, recording: &'a [String]) -> OutcomeRecord<'a> {
        let exit_status = match outcome.exit_code() {
            0 if !recording.is_empty() => RECORDING_INCOMPLETE,
            code => code,
        };
        OutcomeRecord {
            outcome,
            exit_status,
            recording_complete: recording.is_empty(),
            recording_problems: recording,
            commands: &[],
            clock_ramps: &[],
        }
    }
}

/// The exit status of a mission completed whose recording is incomplete.
pub(crate) const RECORDING_INCOMPLETE: u8 = 6;

/// Why a flight could not even start (nothing was sent). An OS error is the error's
/// [`source`](std::error::Error::source), not repeated in its message, so a report of the
/// whole chain prints it once.
#[derive(Debug, thiserror::Error)]
pub enum FlyError {
    /// The output directory or a file in it.
    #[error("cannot write {path}")]
    Output {
        /// The file or directory.
        path: PathBuf,
        /// Why it could not be written.
        source: std::io::Error,
    },
    /// A socket could not be set up.
    #[error("vehicle {vehicle}: cannot set up its socket")]
    Socket {
        /// The vehicle whose socket it is, by its name (its id, or `NAME/ID` on a network).
        vehicle: String,
        /// Why (making it non-blocking, reading its address, duplicating it, registering it).
        source: std::io::Error,
    },
    /// Sockets and mission vehicles do not match.
    #[error("{sockets} sockets for {vehicles} mission vehicles: give one socket per vehicle")]
    Endpoints {
        /// Sockets given.
        sockets: usize,
        /// Vehicles in the mission.
        vehicles: usize,
    },
    /// `--rate-hz` not finite or outside 1–10000 Hz.
    #[error("--rate-hz {0}: expected a rate from 1 to 10000 Hz")]
    Rate(f64),
    /// `--gcs-rate-hz` not finite or outside 0.1–1000 Hz.
    #[error("--gcs-rate-hz {0}: expected a rate from 0.1 to 1000 Hz")]
    GcsRate(f64),
    /// Ground stations for a mission whose networks share system ids: a ground station tells
    /// vehicles apart by id alone, so two of one id would show as one.
    #[error(
        "ground stations (--gcs, fly.gcs) see vehicles by system id, and the mission's networks share ids \
         ({shared}): give every vehicle an id no other network has, or fly without ground stations"
    )]
    GcsSharedIds {
        /// The vehicles that share an id, `a/1 and b/1`, the first such id's.
        shared: String,
    },
    /// `--trace-rate-hz` not above 0 Hz or faster than the guidance rate.
    #[error(transparent)]
    TraceRate(#[from] crate::record::TraceRateError),
    /// The socket to the ground stations could not be set up.
    #[error("cannot set up the socket to the ground stations")]
    GcsSocket(#[source] std::io::Error),
    /// The control thread could not start.
    #[error("cannot start the control thread: {0}")]
    Thread(std::io::Error),
    /// A signing key file of the mission could not be used.
    #[error(transparent)]
    Signing(#[from] crate::keyfile::KeyFileError),
    /// The mission's reference breaks its minimum separation or its `[limits]`
    /// ([`crate::check::certify`]): every refusal.
    #[error("refused before arming anything: {0}")]
    Reference(String),
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error_chain::chain;

    #[test]
    fn the_outcome_record_flattens_the_outcome_and_says_what_the_recording_lacks() {
        let completed = FlyOutcome::Completed { losses: Vec::new(), still_lost: Vec::new() };
        let problems = vec!["the trace stopped after 10 rows: File too large (os error 27)".to_owned()];
        let json = serde_json::to_value(OutcomeRecord::new(&completed, &problems)).unwrap();
        assert_eq!(json["outcome"], "completed");
        assert_eq!(json["exit_status"], 6);
        assert_eq!(json["recording_complete"], false);
        assert_eq!(json["recording_problems"][0], problems[0]);
        let refused = FlyOutcome::Refused { problems: vec!["no".to_owned()] };
        let json = serde_json::to_value(OutcomeRecord::new(&refused, &problems)).unwrap();
        assert_eq!((json["outcome"].as_str(), json["exit_status"].as_u64()), (Some("refused"), Some(2)));
        let json = serde_json::to_value(OutcomeRecord::new(&completed, &[])).unwrap();
        assert_eq!((json["exit_status"].as_u64(), json["recording_complete"].as_bool()), (Some(0), Some(true)));
    }

    #[test]
    fn an_os_error_is_printed_once() {
        let denied = || std::io::Error::new(std::io::ErrorKind::PermissionDenied, "permission denied");
        let output = FlyError::Output { path: PathBuf::from("/flights/1/trace.csv"), source: denied() };
        assert_eq!(chain(&output), "cannot write /flights/1/trace.csv: permission denied");
        let socket = FlyError::Socket { vehicle: "3".into(), source: denied() };
        assert_eq!(chain(&socket), "vehicle 3: cannot set up its socket: permission denied");
        assert_eq!(chain(&FlyError::Thread(denied())), "cannot start the control thread: permission denied");
    }
}
