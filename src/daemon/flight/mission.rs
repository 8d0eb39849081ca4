//! Steps 8 and 9 of the lifecycle: the mission (t = 0 for every vehicle at one tick; its
//! losses and spoofing alarms reported as the loop's status shows them, until it is complete
//! or a loss ends it), then `on_complete`: HOLD, or LAND until every vehicle has disarmed.

use std::time::{Duration, Instant, SystemTime};

use mavlink::dialects::common::MavSeverity;

use super::commands::first_error;
use super::{Flight, Step, StepError};
use crate::daemon::control::LossEvent;
use crate::daemon::operation::EndRequest;
use crate::daemon::operator::{CommandSource, OperatorCommand};
use crate::daemon::outcome::Ending;
use crate::daemon::outcome::FlyOutcome;
use crate::link::codec::{Px4Mode, VehicleCommand, LAND_SPEED_MPS};
use crate::link::VehicleLink;
use crate::mission::{OnComplete, OnSpoofing, OnVehicleLost};

/// Resolves when another shard asks this one's vehicles to hold; never without shards.
async fn other_shards(holds: &mut Option<tokio::sync::watch::Receiver<Option<String>>>) {
    let Some(holds) = holds else { return std::future::pending().await };
    if holds.changed().await.is_err() {
        // The gate dropped its sender: nothing will ask a hold any more.
        std::future::pending::<()>().await;
    }
}

/// Added to the touchdown timeout: settling on the ground, then the disarm.
const LAND_MARGIN_S: f64 = 5.0;
/// How often the touchdown is checked, flight clock.
const LAND_CHECK_S: f64 = 0.25;

impl Flight {
    /// Step 8: the mission clock, t = 0 for every vehicle at the same tick, until the mission
    /// and its hold are complete, a vehicle is lost under hold-all, or the operator (or a
    /// failsafe) ends it: `Some` ending then.
    pub(super) async fn fly_mission(&self) -> Result<Option<EndRequest>, StepError> {
        self.set_step(Step::Mission);
        let mut holds = self.options.shard.as_ref().map(|gate| gate.holds());
        self.start_at_epoch().await?;
        self.control.start_mission();
        self.report_started().await?;
        self.announce(MavSeverity::MAV_SEVERITY_NOTICE, format!("mission started: {} s", self.mission.fly.duration_s));
        let mut reported = 0;
        let mut changes = self.control.status_changes();
        let mut endings = self.dispatch.endings();
        loop {
            if let Some(ending) = endings.borrow_and_update().clone() {
                return Ok(Some(ending));
            }
            let status = changes.borrow_and_update().clone();
            for event in status.losses.iter().skip(reported) {
                if event.is_spoofing() {
                    self.announce_spoofing(event);
                    continue;
                }
                let reaction = match self.mission.fly.on_vehicle_lost {
                    OnVehicleLost::HoldAll => "every vehicle to HOLD",
                    OnVehicleLost::Continue => "flying the others",
                };
                tracing::warn!(
                    vehicle = %event.vehicle,
                    t_s = %log_time(event.detected_at_s),
                    "vehicle lost: {} ({reaction})",
                    event.reason
                );
                self.announce(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    format!(
                        "vehicle {} lost at t = {:.2} s: {} ({reaction})",
                        event.vehicle, event.detected_at_s, event.reason
                    ),
                );
            }
            reported = status.losses.len();
            if let Some(event) = status.hold_all {
                let hold = self.hold_all().await;
                return Err(StepError::VehicleLost { event, hold });
            }
            if status.complete {
                self.announce(MavSeverity::MAV_SEVERITY_NOTICE, "mission completed");
                return Ok(None);
            }
            if let Some(reason) = holds.as_mut().and_then(|h| h.borrow_and_update().clone()) {
                return Err(reason.into());
            }
            tokio::select! {
                changed = changes.changed() => if changed.is_err() {
                    return Err("the control loop stopped publishing its status".to_owned().into());
                },
                // The sender lives as long as the flight.
                _ = endings.changed() => {}
                _ = other_shards(&mut holds) => {}
            }
        }
    }

    /// A shard: waits for the formation's t = 0 (the epoch the shards agreed, system clock),
    /// the last 2 ms yielding rather than sleeping (a timer wakes up to a millisecond late).
    async fn start_at_epoch(&self) -> Result<(), StepError> {
        let Some(gate) = &self.options.shard else { return Ok(()) };
        let epoch = gate.epoch().await?;
        self.dispatch.set_epoch(epoch);
        let spin_from = epoch - Duration::from_millis(2);
        if let Ok(wait) = spin_from.duration_since(SystemTime::now()) {
            tokio::time::sleep(wait).await;
        }
        while SystemTime::now() < epoch {
            tokio::task::yield_now().await;
        }
        Ok(())
    }

    /// A shard: the system-clock instant of its first mission tick, for the start skew.
    async fn report_started(&self) -> Result<(), StepError> {
        let Some(gate) = &self.options.shard else { return Ok(()) };
        let deadline = Instant::now() + Duration::from_secs_f64(self.mission.fly.step_timeout_s);
        let started = self.control.wait_status(deadline, |s| s.mission_t_s).await;
        let mission_t_s =
            started.map_err(|_| "the control loop did not start the mission within fly.step_timeout_s".to_owned())?;
        gate.started(SystemTime::now() - Duration::from_secs_f64(mission_t_s.max(0.0)));
        Ok(())
    }

    /// A spoofing alarm, in the log and to the ground stations, with what the flight does.
    fn announce_spoofing(&self, event: &LossEvent) {
        let reaction = match self.mission.safety.on_spoofing {
            OnSpoofing::HoldAll => "every vehicle to HOLD (safety.on_spoofing = \"hold-all\")",
            OnSpoofing::Warn => "flying on (safety.on_spoofing = \"warn\")",
        };
        tracing::error!(vehicle = %event.vehicle, t_s = %log_time(event.detected_at_s), "{} ({reaction})", event.reason);
        self.announce(
            MavSeverity::MAV_SEVERITY_ALERT,
            format!("t = {:.2} s: {} ({reaction})", event.detected_at_s, event.reason),
        );
    }

    /// The operator's (or a failsafe's) end of the mission: HOLD at once; or, once the
    /// mission clock has stopped, LAND (and for a return, first the way back), until every
    /// vehicle has landed and disarmed.
    pub(super) async fn end_by(&self, ending: EndRequest) -> Result<FlyOutcome, StepError> {
        self.set_step(Step::Complete);
        let by = ending_words(&ending);
        let at_s = ending.at_s;
        if ending.command == OperatorCommand::Hold {
            let hold = self.hold_all().await;
            return Ok(FlyOutcome::Ended { by, how: Ending::Held, at_s, hold });
        }
        self.wait_until_stopped().await?;
        let how = if ending.command == OperatorCommand::Return {
            self.fly_home().await?;
            Ending::Returned
        } else {
            Ending::Landed
        };
        let landing_at = Instant::now();
        first_error(self.all(VehicleCommand::SetMode(Px4Mode::Land)).await)?;
        self.announce(MavSeverity::MAV_SEVERITY_INFO, format!("land ({by}): every vehicle accepted"));
        self.wait_for_touchdown(landing_at).await?;
        Ok(FlyOutcome::Ended { by, how, at_s, hold: Vec::new() })
    }

    /// Waits until the mission clock has stopped: two of the longest ramps (one may be under
    /// way before the pause's), plus a step's timeout (wall clock).
    async fn wait_until_stopped(&self) -> Result<(), StepError> {
        let allowed_s = 2.0 * crate::shaper::warp::MAX_RAMP_S + self.mission.fly.step_timeout_s;
        let deadline = Instant::now() + Duration::from_secs_f64(allowed_s);
        match self.control.wait_status(deadline, |s| s.paused.then_some(())).await {
            Ok(()) => Ok(()),
            Err(status) => Err(format!(
                "the formation did not stop within {allowed_s:.1} s of the pause (clock rate {:.3})",
                status.clock.map_or(f64::NAN, |c| c.rho)
            )
            .into()),
        }
    }

    /// Flies the formation from where it stopped back to its start poses (the loop plans the
    /// way back from its references at its next tick) and waits until it is there: the way
    /// back's length, twice over, plus a step's timeout (wall clock).
    async fn fly_home(&self) -> Result<(), StepError> {
        self.control.request_return(self.figures.return_limits);
        let planned = Instant::now() + Duration::from_secs_f64(self.mission.fly.step_timeout_s);
        let duration_s = self
            .control
            .wait_status(planned, |s| s.returning_s)
            .await
            .map_err(|_| "the control loop did not plan the way back".to_owned())?;
        self.announce(MavSeverity::MAV_SEVERITY_INFO, format!("return: {duration_s:.1} s back to the start poses"));
        let allowed_s = 2.0 * duration_s + self.mission.fly.step_timeout_s;
        let deadline = Instant::now() + Duration::from_secs_f64(allowed_s);
        match self.control.wait_status(deadline, |s| s.complete.then_some(())).await {
            Ok(()) => Ok(()),
            Err(status) => Err(format!(
                "the formation was not back at its start poses within {allowed_s:.1} s (t = {:.3} s)",
                status.mission_t_s.unwrap_or(f64::NAN)
            )
            .into()),
        }
    }

    /// Step 9: `on_complete`: HOLD, or LAND until every vehicle has landed and disarmed.
    pub(super) async fn complete(&self) -> Result<FlyOutcome, StepError> {
        self.set_step(Step::Complete);
        let mode = match self.mission.fly.on_complete {
            OnComplete::Hold => Px4Mode::Hold,
            OnComplete::Land => Px4Mode::Land,
        };
        let landing_at = Instant::now();
        first_error(self.all(VehicleCommand::SetMode(mode)).await)?;
        self.announce(MavSeverity::MAV_SEVERITY_INFO, format!("{}: every vehicle accepted", mode_word(mode)));
        if self.mission.fly.on_complete == OnComplete::Land {
            self.wait_for_touchdown(landing_at).await?;
        }
        let losses = self.control.status().losses;
        let still_lost = losses
            .iter()
            .filter(|l| l.recovered_at_s.is_none() && !l.is_spoofing())
            .map(|l| l.vehicle.clone())
            .collect();
        Ok(FlyOutcome::Completed { losses, still_lost })
    }

    /// After LAND: waits until every heartbeat sent after `since` shows the vehicle disarmed
    /// (PROTOCOL.md: LAND descends at 0.5 m/s and disarms on touchdown), allowing 1.5 times
    /// the descent of the highest vehicle plus a margin, on the flight's clock.
    async fn wait_for_touchdown(&self, since: Instant) -> Result<(), String> {
        let height_m = |l: &VehicleLink| l.telemetry().map(|t| t.sample.state.position_m.z);
        let highest_m = self.links.iter().filter_map(height_m).fold(0.0, f64::max);
        let allowed_s = 1.5 * highest_m / LAND_SPEED_MPS + LAND_MARGIN_S;
        let step_timeout = self.step_timeout();
        let mut clock_s = self.control.status().clock_s;
        let end_s = clock_s + allowed_s;
        loop {
            clock_s = self.wait_clock(clock_s + LAND_CHECK_S, step_timeout).await?;
            let flying: Vec<String> = self
                .links
                .iter()
                .filter_map(|l| match l.heartbeat() {
                    Some(h) if h.at > since && !h.value.armed => None,
                    _ => Some(format!("vehicle {} at z = {:.2} m", l.vehicle_name(), height_m(l).unwrap_or(f64::NAN))),
                })
                .collect();
            if flying.is_empty() {
                tracing::info!(after_s = %log_time(clock_s - (end_s - allowed_s)), "every vehicle landed and disarmed");
                self.announce(MavSeverity::MAV_SEVERITY_INFO, "land: every vehicle landed and disarmed");
                return Ok(());
            }
            if clock_s >= end_s {
                return Err(format!(
                    "not every vehicle landed and disarmed within {allowed_s:.1} s of LAND: {}",
                    flying.join(", ")
                ));
            }
        }
    }
}

/// A time in seconds for a log field, to the millisecond (a mission time is a whole number
/// of control periods, which `f64` prints as `7.9799999999999995`).
fn log_time(t_s: f64) -> String {
    format!("{t_s:.3}")
}

/// Who ended the mission and why, as the outcome says it: `the operator (the shell (formation
/// ctl))`, or the failsafe's message.
fn ending_words(ending: &EndRequest) -> String {
    match (&ending.source, &ending.reason) {
        (CommandSource::Failsafe, Some(reason)) => format!("a failsafe: {reason}"),
        (source, _) => format!("the operator ({source})"),
    }
}

/// `mode` in the ground stations' lines.
fn mode_word(mode: Px4Mode) -> &'static str {
    match mode {
        Px4Mode::Land => "land",
        _ => "hold",
    }
}
