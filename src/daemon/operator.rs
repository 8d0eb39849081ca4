//! The operator's commands to a flight in progress, whatever they come from (`formation ctl`
//! over the run directory's Unix socket, a ground station's COMMAND_LONG, a failsafe): one
//! request type, one channel, one answer each, in the words of MAVLink's MAV_RESULT, so the
//! shell and a ground station are told the same thing. The flight's dispatcher owns the
//! receiving end and decides; the sources only translate and pass the answer back.

use std::net::SocketAddr;

use tokio::sync::{mpsc, oneshot};

/// Requests waiting for the dispatcher at most: an operator cannot type faster, and a flood
/// from a ground station is answered TEMPORARILY_REJECTED rather than queued without bound.
const QUEUE: usize = 16;

/// What an operator can ask of a flying mission.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OperatorCommand {
    /// Slow the mission clock to a stop (a ramp of ρ from 1 to 0).
    Pause,
    /// Bring the mission clock back to its rate (a ramp of ρ from 0 to 1).
    Resume,
    /// Stop the formation (as `Pause`), then land every vehicle.
    Land,
    /// Stop, fly the formation back to its start poses, then land.
    Return,
    /// End the current leg (by a pause) and start the next one from where the formation stopped.
    Next,
    /// Start leg `k` (from 0, as `legs[k]`) from where the formation stopped.
    GoToLeg(usize),
    /// Every vehicle to its autopilot's HOLD, the mission ended (as Ctrl-C).
    Hold,
    /// Nothing changes: the flight's phase, mission time and clock rate.
    Status,
}

impl OperatorCommand {
    /// The words `formation ctl` takes (`GoToLeg` has none: ground stations only).
    pub const WORDS: [&'static str; 7] = ["pause", "resume", "land", "return", "next", "hold", "status"];

    /// The command of one `formation ctl` word (exactly as in [`OperatorCommand::WORDS`]).
    pub fn parse(word: &str) -> Result<OperatorCommand, UnknownCommand> {
        Ok(match word {
            "pause" => OperatorCommand::Pause,
            "resume" => OperatorCommand::Resume,
            "land" => OperatorCommand::Land,
            "return" => OperatorCommand::Return,
            "next" => OperatorCommand::Next,
            "hold" => OperatorCommand::Hold,
            "status" => OperatorCommand::Status,
            _ => return Err(UnknownCommand(word.chars().take(40).collect())),
        })
    }

    /// How logs, STATUSTEXT and the record name it.
    pub fn word(self) -> String {
        match self {
            OperatorCommand::GoToLeg(k) => format!("leg {k}"),
            other => OperatorCommand::WORDS[match other {
                OperatorCommand::Pause => 0,
                OperatorCommand::Resume => 1,
                OperatorCommand::Land => 2,
                OperatorCommand::Return => 3,
                OperatorCommand::Next => 4,
                OperatorCommand::Hold => 5,
                _ => 6,
            }]
            .to_string(),
        }
    }
}

/// A `formation ctl` word that is no command (cut to 40 characters).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown command {0:?}: expected one of pause, resume, land, return, next, hold, status")]
pub struct UnknownCommand(pub String);

/// Who asked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandSource {
    /// `formation ctl` on this machine (the socket is the owner's only).
    Shell,
    /// A ground station of `--gcs` / `fly.gcs`, at this address.
    GroundStation(SocketAddr),
    /// One of the flight's own failsafes.
    Failsafe,
    /// Another shard of the formation, which an operator asked (`fly --shard`): the command
    /// applies here at the instant that shard stamped it with.
    Shard(u32),
}

impl std::fmt::Display for CommandSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CommandSource::Shell => write!(f, "the shell (formation ctl)"),
            CommandSource::GroundStation(address) => write!(f, "ground station {address}"),
            CommandSource::Failsafe => write!(f, "a failsafe"),
            CommandSource::Shard(k) => write!(f, "shard {k}"),
        }
    }
}

/// The answer's kind: MAVLink's MAV_RESULT values that apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Done, or under way (a ramp).
    Accepted,
    /// Not now (the mission has not started, a landing is under way): may be asked again.
    TemporarilyRejected,
    /// Never from this source, or not for this mission (an unlisted ground station, an
    /// unsigned command under `signing.require`, a leg that does not exist).
    Denied,
    /// A command the companion does not know.
    Unsupported,
    /// The flight could not carry it out (it is over, or a step failed).
    Failed,
}

impl Verdict {
    /// The MAV_RESULT name, which `formation ctl` prints first.
    pub fn word(self) -> &'static str {
        match self {
            Verdict::Accepted => "ACCEPTED",
            Verdict::TemporarilyRejected => "TEMPORARILY_REJECTED",
            Verdict::Denied => "DENIED",
            Verdict::Unsupported => "UNSUPPORTED",
            Verdict::Failed => "FAILED",
        }
    }

    /// The MAV_RESULT for a COMMAND_ACK.
    pub fn mav_result(self) -> mavlink::dialects::common::MavResult {
        use mavlink::dialects::common::MavResult;
        match self {
            Verdict::Accepted => MavResult::MAV_RESULT_ACCEPTED,
            Verdict::TemporarilyRejected => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            Verdict::Denied => MavResult::MAV_RESULT_DENIED,
            Verdict::Unsupported => MavResult::MAV_RESULT_UNSUPPORTED,
            Verdict::Failed => MavResult::MAV_RESULT_FAILED,
        }
    }
}

/// The dispatcher's answer to one request.
#[derive(Debug, Clone, PartialEq)]
pub struct OperatorReply {
    /// Accepted, or why not in MAV_RESULT's terms.
    pub verdict: Verdict,
    /// One line, why or what happens now (`pausing: ρ 1 → 0 over 1.20 s from t = 4.000 s`).
    pub text: String,
}

impl OperatorReply {
    /// An answer of `verdict`, saying `text`.
    pub fn new(verdict: Verdict, text: impl Into<String>) -> OperatorReply {
        OperatorReply { verdict, text: text.into() }
    }

    /// `ACCEPTED: pausing ...`: the line `formation ctl` prints and STATUSTEXT carries.
    pub fn line(&self) -> String {
        format!("{}: {}", self.verdict.word(), self.text)
    }
}

/// One request on its way to the dispatcher, with where its answer goes.
#[derive(Debug)]
pub struct OperatorRequest {
    /// What is asked.
    pub command: OperatorCommand,
    /// Who asks.
    pub source: CommandSource,
    /// Where the dispatcher's answer goes.
    pub reply: oneshot::Sender<OperatorReply>,
}

/// The sending end, cloned by every source.
#[derive(Debug, Clone)]
pub struct OperatorPort {
    requests: mpsc::Sender<OperatorRequest>,
}

/// A port and the dispatcher's end of it.
pub fn channel() -> (OperatorPort, mpsc::Receiver<OperatorRequest>) {
    let (requests, receiver) = mpsc::channel(QUEUE);
    (OperatorPort { requests }, receiver)
}

impl OperatorPort {
    /// Asks the dispatcher and waits for its answer: TEMPORARILY_REJECTED when its queue is
    /// full, FAILED when the flight is over (the dispatcher is gone).
    pub async fn ask(&self, command: OperatorCommand, source: CommandSource) -> OperatorReply {
        let (reply, answer) = oneshot::channel();
        match self.requests.try_send(OperatorRequest { command, source, reply }) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(_)) => {
                return OperatorReply::new(Verdict::TemporarilyRejected, "too many commands waiting; ask again")
            }
            Err(mpsc::error::TrySendError::Closed(_)) => {
                return OperatorReply::new(Verdict::Failed, "the flight is over")
            }
        }
        answer.await.unwrap_or_else(|_| OperatorReply::new(Verdict::Failed, "the flight is over"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_word_parses_back_to_its_command_and_others_are_named() {
        for word in OperatorCommand::WORDS {
            assert_eq!(OperatorCommand::parse(word).unwrap().word(), word);
        }
        assert_eq!(OperatorCommand::GoToLeg(2).word(), "leg 2");
        let refused = OperatorCommand::parse("Pause").unwrap_err().to_string();
        assert_eq!(
            refused,
            "unknown command \"Pause\": expected one of pause, resume, land, return, next, hold, status"
        );
    }

    #[tokio::test]
    async fn a_port_whose_dispatcher_is_gone_answers_failed_and_a_full_one_temporarily_rejected() {
        let (port, receiver) = channel();
        let mut waiting = Vec::new();
        for _ in 0..QUEUE {
            let (reply, answer) = oneshot::channel();
            port.requests
                .try_send(OperatorRequest { command: OperatorCommand::Status, source: CommandSource::Shell, reply })
                .unwrap();
            waiting.push(answer);
        }
        let full = port.ask(OperatorCommand::Pause, CommandSource::Shell).await;
        assert_eq!(full.verdict, Verdict::TemporarilyRejected);
        drop(receiver);
        let gone = port.ask(OperatorCommand::Pause, CommandSource::Shell).await;
        assert_eq!(gone.line(), "FAILED: the flight is over");
    }
}
