//! The operator's commands when the flight is one shard of a formation (`fly --shard K/N`,
//! docs/CLUSTER.md "Commands across shards"). Pause and resume act on the whole formation: the
//! shard asked sends the command through its [`ShardGate`], which stamps it with an instant
//! [`crate::cluster::COMMAND_LEAD_MS`] ahead, and every shard, the asked one included, starts
//! the same ramp of its mission clock at the same flight time, that instant less the epoch,
//! over the same length, the formation's ([`ShardGate::ramp_s`]): so every shard's mission
//! time is the same function of its flight time, paused or not. Hold acts on the whole
//! formation by the failsafe's path (the shard's outcome is sent as a hold to the others).
//! Land, return and the skips to a leg are refused in a sharded flight: a shard certifies only
//! its own vehicles' way down, back or to the leg, never their separation from the others'.

use std::sync::Arc;
use std::time::SystemTime;

use tokio::sync::mpsc;

use super::RampStart;
use crate::daemon::flight::Flight;
use crate::daemon::operation::Dispatch;
use crate::daemon::operator::{CommandSource, OperatorCommand, OperatorReply, Verdict};
use crate::daemon::shard::{ShardCommand, ShardGate};

/// The commands every shard applies at one agreed instant: the mission clock's ramps.
pub(super) fn is_formation_wide(command: OperatorCommand) -> bool {
    matches!(command, OperatorCommand::Pause | OperatorCommand::Resume)
}

/// A sharded flight's refusal of `command`: land, return, next and a leg (pause, resume, hold
/// and status are answered).
pub(super) fn refused(command: OperatorCommand) -> Option<OperatorReply> {
    if is_formation_wide(command) || matches!(command, OperatorCommand::Hold | OperatorCommand::Status) {
        return None;
    }
    let text = format!(
        "{} is not flown by a sharded formation: each shard certifies only its own vehicles' way, not their \
         separation from the other shards' vehicles; pause, resume and hold act on every shard",
        command.word()
    );
    Some(OperatorReply::new(Verdict::Denied, text))
}

/// Flight time of the system-clock instant `at` in a flight whose mission t = 0 is `epoch`, s
/// (negative before it).
fn flight_time_s(at: SystemTime, epoch: SystemTime) -> f64 {
    match at.duration_since(epoch) {
        Ok(after) => after.as_secs_f64(),
        Err(before) => -before.duration().as_secs_f64(),
    }
}

impl Dispatch {
    /// The operator's pause or resume to this shard: when it changes the clock (the mission is
    /// flown, no ending asked, the clock not already heading there), sent to every other shard
    /// and applied here at the instant the gate stamped it with; answered here otherwise, as
    /// without shards. A command the gate could not send changes nothing (FAILED).
    pub(super) async fn decide_across(
        &self,
        flight: &Flight,
        gate: &dyn ShardGate,
        command: OperatorCommand,
        source: CommandSource,
    ) -> OperatorReply {
        let status = flight.control.status();
        let target = if command == OperatorCommand::Pause { 0.0 } else { 1.0 };
        let epoch = self.epoch.get().copied();
        let (Ok(_), Some(epoch)) = (self.flying(flight, &status), epoch) else {
            return self.decide(flight, command, source);
        };
        if status.warp.final_rate() == target {
            return self.decide(flight, command, source);
        }
        let ramp_s = gate.ramp_s();
        match gate.command(command.word(), ramp_s).await {
            Ok(at) => {
                let start = RampStart::At { start_s: flight_time_s(at, epoch), ramp_s };
                self.decide_from(flight, command, source, None, start)
            }
            Err(problem) => {
                let reply = OperatorReply::new(
                    Verdict::Failed,
                    format!("the other shards could not be told ({problem}): nothing changed"),
                );
                self.record(flight, &status, (command, source), &reply, None);
                reply
            }
        }
    }

    /// Another shard's command: a pause or resume applied at its instant, recorded with that
    /// shard as the source; anything else is answered UNSUPPORTED (this build sends only those).
    fn decide_from_shard(&self, flight: &Flight, sent: ShardCommand) -> OperatorReply {
        let source = CommandSource::Shard(sent.from_shard);
        let Some(command) = OperatorCommand::parse(&sent.word).ok().filter(|c| is_formation_wide(*c)) else {
            let text = format!("{:?} from shard {} is not applied across shards", sent.word, sent.from_shard);
            let reply = OperatorReply::new(Verdict::Unsupported, text);
            tracing::warn!("{}", reply.line());
            return reply;
        };
        let Some(epoch) = self.epoch.get().copied() else {
            let reply = OperatorReply::new(Verdict::TemporarilyRejected, "the formation's epoch is not agreed yet");
            self.record(flight, &flight.control.status(), (command, source), &reply, None);
            return reply;
        };
        let own_s = flight.options.shard.as_ref().map_or(sent.ramp_s, |gate| gate.ramp_s());
        if (own_s - sent.ramp_s).abs() > 1e-9 * own_s {
            // Shards of one mission file compute one ramp: another build's differs. One clock
            // for the formation matters more than either length, so the sender's is flown.
            tracing::warn!(
                "shard {}'s ramp of {:.3} s is not this shard's {own_s:.3} s (another build?): flown as sent",
                sent.from_shard,
                sent.ramp_s
            );
        }
        let start = RampStart::At { start_s: flight_time_s(sent.at, epoch), ramp_s: sent.ramp_s };
        self.decide_from(flight, command, source, None, start)
    }
}

/// Applies every command the other shards send ([`ShardGate::take_commands`]) until the
/// flight ends (this task is aborted then) or the gate drops its sender.
pub(crate) async fn serve_shards(
    flight: Arc<Flight>,
    dispatch: Arc<Dispatch>,
    mut commands: mpsc::UnboundedReceiver<ShardCommand>,
) {
    while let Some(sent) = commands.recv().await {
        dispatch.decide_from_shard(&flight, sent);
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    #[test]
    fn only_the_clock_crosses_shards_and_land_return_and_skips_are_refused() {
        assert!(is_formation_wide(OperatorCommand::Pause) && is_formation_wide(OperatorCommand::Resume));
        for command in [OperatorCommand::Hold, OperatorCommand::Status, OperatorCommand::Pause] {
            assert_eq!(refused(command), None, "{command:?}");
        }
        for command in
            [OperatorCommand::Land, OperatorCommand::Return, OperatorCommand::Next, OperatorCommand::GoToLeg(1)]
        {
            let reply = refused(command).unwrap();
            assert_eq!(reply.verdict, Verdict::Denied);
            assert!(reply.text.starts_with(&format!("{} is not flown by a sharded formation", command.word())));
        }
    }

    #[test]
    fn an_instant_is_a_flight_time_from_the_epoch_either_side_of_it() {
        let epoch = SystemTime::UNIX_EPOCH + Duration::from_secs(1_766_400_000);
        assert_eq!(flight_time_s(epoch + Duration::from_millis(5_050), epoch), 5.05);
        assert_eq!(flight_time_s(epoch - Duration::from_millis(250), epoch), -0.25);
    }
}
