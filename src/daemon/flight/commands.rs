//! Commands to every vehicle at once: sent together, their answers awaited together (one
//! vehicle's retries do not delay the next) and, while the loop clock may have to move for
//! them to come, awaited with it as the pacing says.

use std::future::Future;

use mavlink::dialects::common::MavSeverity;
use tokio::task::JoinSet;

use super::{Flight, StepError};
use crate::link::codec::{Px4Mode, VehicleCommand};
use crate::link::{CommandError, CommandFailure};
use crate::mission::VehicleName;

/// One command sent to every vehicle (the first tries are out), its answers not awaited yet.
pub(super) struct SentCommands<F> {
    command: VehicleCommand,
    /// Each vehicle's id and its answer to come, in mission order.
    pending: Vec<(VehicleName, F)>,
}

impl<F> SentCommands<F>
where
    F: Future<Output = Result<(), CommandError>> + Send + 'static,
{
    /// Every vehicle's answer, awaited at once so that one vehicle's retries do not delay the
    /// next; in mission order.
    async fn answers(self) -> Vec<Result<(), CommandError>> {
        let mut tasks = JoinSet::new();
        let vehicles: Vec<VehicleName> = self.pending.iter().map(|(vehicle, _)| vehicle.clone()).collect();
        for (index, (_, answer)) in self.pending.into_iter().enumerate() {
            tasks.spawn(async move { (index, answer.await) });
        }
        let mut answers: Vec<Option<Result<(), CommandError>>> = vehicles.iter().map(|_| None).collect();
        while let Some(joined) = tasks.join_next().await {
            match joined {
                Ok((index, answer)) => answers[index] = Some(answer),
                Err(e) if e.is_panic() => std::panic::resume_unwind(e.into_panic()),
                // Cancelled: only when the runtime shuts down; answered as a closed link below.
                Err(_) => {}
            }
        }
        let command = self.command;
        let closed = |vehicle| Err(CommandError { vehicle, command, failure: CommandFailure::Closed });
        answers.into_iter().zip(vehicles).map(|(answer, vehicle)| answer.unwrap_or_else(|| closed(vehicle))).collect()
    }
}

/// The failures among `answers`, as one message; `Ok` when every vehicle accepted.
pub(super) fn first_error(answers: Vec<Result<(), CommandError>>) -> Result<(), String> {
    let errors: Vec<String> = answers.into_iter().filter_map(|r| r.err()).map(|e| e.to_string()).collect();
    if errors.is_empty() {
        Ok(())
    } else {
        Err(errors.join("; "))
    }
}

impl Flight {
    /// Sends `command` to every vehicle now; the answers are awaited with
    /// [`SentCommands::answers`].
    pub(super) fn send_all(
        &self,
        command: VehicleCommand,
    ) -> SentCommands<impl Future<Output = Result<(), CommandError>> + Send + 'static> {
        SentCommands { command, pending: self.links.iter().map(|l| (l.vehicle_label(), l.command(command))).collect() }
    }

    /// `command` to every vehicle, and every answer, in mission order.
    pub(super) async fn all(&self, command: VehicleCommand) -> Vec<Result<(), CommandError>> {
        self.send_all(command).answers().await
    }

    /// HOLD for every vehicle at once; one line per vehicle.
    pub(in crate::daemon) async fn hold_all(&self) -> Vec<String> {
        self.announce(MavSeverity::MAV_SEVERITY_WARNING, "hold: every vehicle commanded to HOLD");
        let results = self.all(VehicleCommand::SetMode(Px4Mode::Hold)).await;
        let answers: Vec<String> = self
            .links
            .iter()
            .zip(results)
            .map(|(link, r)| match r {
                Ok(()) => format!("vehicle {} accepted", link.vehicle_name()),
                Err(e) => format!("vehicle {}: {}", link.vehicle_name(), e.failure),
            })
            .collect();
        tracing::warn!("hold: {}", answers.join(", "));
        answers
    }

    /// The answers to `sent`, awaited with the loop clock at `clock_s`; returns them and the
    /// clock after. With the pacing's [`Pacing::answer_grace`] (lockstep) the loop clock
    /// waits at its gate for the grace (so on a good link every run is the same), then runs on
    /// in its steps, the hold stream flowing, while retries recover a lost command or answer.
    pub(super) async fn answers_at<F>(
        &self,
        sent: SentCommands<F>,
        clock_s: f64,
    ) -> Result<(Vec<Result<(), CommandError>>, f64), StepError>
    where
        F: Future<Output = Result<(), CommandError>> + Send + 'static,
    {
        let answers = sent.answers();
        tokio::pin!(answers);
        let Some(grace) = self.pacing.answer_grace() else {
            return Ok((answers.await, clock_s));
        };
        if let Ok(answers) = tokio::time::timeout(grace.wait, &mut answers).await {
            return Ok((answers, clock_s));
        }
        let mut clock_s = clock_s;
        loop {
            tokio::select! {
                answers = &mut answers => return Ok((answers, clock_s)),
                reached = self.wait_clock(clock_s + grace.step_s, self.step_timeout()) => clock_s = reached?,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::pin::Pin;
    use std::time::Duration;

    use tokio::sync::oneshot;

    use super::*;

    type Answer = Pin<Box<dyn Future<Output = Result<(), CommandError>> + Send>>;

    #[tokio::test]
    async fn every_vehicles_answer_is_awaited_at_once_and_returned_in_mission_order() {
        let no_answer = CommandError {
            vehicle: 1.into(),
            command: VehicleCommand::Arm,
            failure: CommandFailure::NoAnswer { tries: 4, timeout_ms: 500 },
        };
        let (answered_2, after_2) = oneshot::channel::<()>();
        // Vehicle 1's answer comes only after vehicle 2's: awaited one after the other, the
        // answers would never come.
        let expected = no_answer.clone();
        let first: Answer = Box::pin(async move {
            let _ = after_2.await;
            Err(expected)
        });
        let second: Answer = Box::pin(async move {
            let _ = answered_2.send(());
            Ok(())
        });
        let sent = SentCommands { command: VehicleCommand::Arm, pending: vec![(1.into(), first), (2.into(), second)] };

        let answers = tokio::time::timeout(Duration::from_secs(5), sent.answers()).await;

        assert_eq!(answers, Ok(vec![Err(no_answer), Ok(())]));
    }
}
