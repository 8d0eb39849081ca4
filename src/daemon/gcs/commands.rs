//! The ground stations' commands to the companion (`fly --gcs`): every datagram the
//! forwarder's socket receives is split into frames; a COMMAND_LONG addressed to the
//! companion from a listed ground station, signed as the mission asks, is translated into an
//! [`OperatorCommand`] and asked of the flight's dispatcher through its [`OperatorPort`] in a
//! task of its own (the forwarder never waits for an answer); the answer comes back as a
//! COMMAND_ACK to the asker, with the dispatcher's line as STATUSTEXT. Everything refused here
//! is refused without asking the dispatcher, answered (an unlisted address 10 times a second
//! at most) and counted by reason.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, MavSeverity, COMMAND_ACK_DATA, COMMAND_LONG_DATA};
use mavlink::Message;
use tokio::sync::mpsc;

use crate::daemon::operator::{CommandSource, OperatorCommand, OperatorPort, OperatorReply, Verdict};
use crate::link::codec::{self, Frame, Identity};
use crate::link::signing::{self, LinkSigning, SigningDrop, Verifier};
use crate::link::CompanionClock;

/// Commands asked of the dispatcher and not answered yet, at most (the operator port's own
/// queue holds 16): one more is answered TEMPORARILY_REJECTED at once.
pub(super) const MAX_PENDING: usize = 16;
/// How long an answer is kept to re-ACK a retransmission of its command (confirmation above
/// 0): past a sender's retries, which the command protocol makes after each timeout without
/// an ACK, a few times, within seconds (this daemon's own to its vehicles: 3 × 0.5 s).
const ANSWER_KEPT: Duration = Duration::from_secs(5);
/// Answers kept for retransmissions at most (the oldest is forgotten first).
const ANSWERS_KEPT: usize = 32;
/// COMMAND_LONG's message id.
const COMMAND_LONG_ID: u32 = 76;
/// COMMAND_LONG's payload, bytes (a MAVLink 2 payload may arrive with its zeros cut).
const COMMAND_LONG_LEN: usize = 33;
/// COMMAND_ACK's message id.
const COMMAND_ACK_ID: u32 = 77;
/// COMMAND_ACK `progress` when it is not known (MAV_RESULT_IN_PROGRESS).
const PROGRESS_UNKNOWN: u8 = u8::MAX;
/// A MAVLink 2 frame's start byte and header, before the payload, bytes.
const V2_HEADER: usize = 10;
/// Refusals sent to unlisted addresses in one second at most: beyond, their commands are
/// counted and dropped unanswered, so that datagrams with a forged source cannot turn the
/// companion into a reflector of twice their size at whoever that source names.
const UNLISTED_REPLIES_PER_S: u32 = 10;
/// The leg MAV_CMD_DO_SET_MISSION_CURRENT may name at most: MISSION_CURRENT's `seq` is 16 bits.
const MAX_LEG: f32 = u16::MAX as f32;
/// The commands taken, as the refusal of another one lists them.
const TAKEN: &str =
    "MAV_CMD_DO_PAUSE_CONTINUE, MAV_CMD_NAV_LAND, MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_DO_SET_MISSION_CURRENT";

/// What the ground stations' commands need besides the socket.
pub(super) struct CommandSetup {
    /// The companion's ids: a command for another system or component is not its own.
    pub(super) identity: Identity,
    /// The only addresses commands are taken from (ip and port).
    pub(super) listed: Vec<SocketAddr>,
    /// The flight's dispatcher; `None`: every command is answered TEMPORARILY_REJECTED.
    pub(super) port: Option<OperatorPort>,
    /// The formation's key and `signing.require`; `None`: the mission names no formation key.
    pub(super) signing: Option<LinkSigning>,
    /// `signing.require`, for a mission without a formation key: every command is refused.
    pub(super) require_signed: bool,
    /// The companion's clock (signing timestamps).
    pub(super) clock: CompanionClock,
}

/// The ground stations' commands, counted for `links.json` (`gcs.commands`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct CommandCounts {
    /// Datagrams the forwarder's socket received, from anyone.
    pub datagrams_received: u64,
    /// Receives that failed.
    pub receive_errors: u64,
    /// COMMAND_LONG addressed to the companion (its system id; its component id or 0).
    pub received: u64,
    /// Commands the dispatcher answered ACCEPTED.
    pub accepted: u64,
    /// Retransmissions (confirmation above 0) answered from their first transmission without
    /// asking again: IN_PROGRESS while it waits for its answer, its ACK once known.
    pub retransmissions: u64,
    /// Commands refused, by reason.
    pub refused: RefusedCommands,
    /// COMMAND_LONG for another system or component (a vehicle's, say): not answered.
    pub not_ours: u64,
    /// Datagrams without one CRC-valid MAVLink frame, and frames whose payload does not
    /// decode: dropped.
    pub malformed: u64,
}

/// Commands refused, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RefusedCommands {
    /// From an address that is not one of the flight's ground stations: DENIED (answered
    /// or not, see `unlisted_unanswered`).
    pub unlisted: u64,
    /// Of `unlisted`, those beyond 10 a second: dropped without an answer.
    pub unlisted_unanswered: u64,
    /// Not signed, or not signed with the formation's key, as the mission asks: DENIED.
    pub signing: u64,
    /// A parameter out of its range (MAV_CMD_DO_PAUSE_CONTINUE's param1 neither 0 nor 1, a
    /// leg that is no whole number): DENIED.
    pub bad_parameter: u64,
    /// A command the companion does not take: UNSUPPORTED.
    pub unsupported: u64,
    /// A flight without a dispatcher: TEMPORARILY_REJECTED.
    pub no_dispatcher: u64,
    /// Already [`MAX_PENDING`] commands waiting for the dispatcher: TEMPORARILY_REJECTED.
    pub busy: u64,
    /// Answered otherwise than ACCEPTED by the dispatcher.
    pub by_flight: u64,
}

/// Who asked what: the ground station's address, its MAVLink ids and the MAV_CMD number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Asker {
    from: SocketAddr,
    system_id: u8,
    component_id: u8,
    command_id: u16,
}

/// One COMMAND_LONG as received.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Received {
    /// The MAV_CMD number, also one the dialect does not know.
    command_id: u16,
    /// The dialect's command of that number; `None`: unknown to it.
    known: Option<MavCmd>,
    param1: f32,
    target_system: u8,
    target_component: u8,
    /// 0: the first transmission; above: a retransmission.
    confirmation: u8,
}

impl Received {
    fn decoded(data: &COMMAND_LONG_DATA) -> Received {
        Received {
            command_id: data.command as u16,
            known: Some(data.command),
            param1: data.param1,
            target_system: data.target_system,
            target_component: data.target_component,
            confirmation: data.confirmation,
        }
    }

    /// A COMMAND_LONG whose command number the dialect does not know (its enum refuses the
    /// whole message), read from its payload: the 7 params (f32), `command` (u16),
    /// `target_system`, `target_component`, `confirmation`, little-endian, zeros cut at the end.
    fn unknown(payload: &[u8]) -> Received {
        let mut p = [0u8; COMMAND_LONG_LEN];
        let n = payload.len().min(COMMAND_LONG_LEN);
        p[..n].copy_from_slice(&payload[..n]);
        Received {
            command_id: u16::from_le_bytes([p[28], p[29]]),
            known: None,
            param1: f32::from_le_bytes([p[0], p[1], p[2], p[3]]),
            target_system: p[30],
            target_component: p[31],
            confirmation: p[32],
        }
    }

    /// How texts name the command: `MAV_CMD_NAV_LAND`, or `command 31010` when unknown.
    fn name(&self) -> String {
        match self.known {
            Some(command) => format!("{command:?}"),
            None => format!("command {}", self.command_id),
        }
    }
}

/// One COMMAND_ACK to send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Ack {
    command_id: u16,
    known: Option<MavCmd>,
    result: MavResult,
    /// 0–100 %, or [`PROGRESS_UNKNOWN`] (only with MAV_RESULT_IN_PROGRESS).
    progress: u8,
    target_system: u8,
    target_component: u8,
}

impl Ack {
    fn new(asker: &Asker, known: Option<MavCmd>, result: MavResult) -> Ack {
        let progress = if result == MavResult::MAV_RESULT_IN_PROGRESS { PROGRESS_UNKNOWN } else { 0 };
        Ack {
            command_id: asker.command_id,
            known,
            result,
            progress,
            target_system: asker.system_id,
            target_component: asker.component_id,
        }
    }

    /// The ACK as one unsigned MAVLink 2 frame of the companion's, sequence number `sequence`.
    pub(super) fn encode(&self, identity: Identity, sequence: u8) -> Vec<u8> {
        // A placeholder of two non-zero bytes keeps the command's two bytes in the payload.
        let command = self.known.unwrap_or(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
        let message = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result: self.result,
            progress: self.progress,
            result_param2: 0,
            target_system: self.target_system,
            target_component: self.target_component,
        });
        let mut bytes = Vec::with_capacity(32);
        codec::encode_into(&mut bytes, identity, sequence, &message);
        if self.known.is_none() {
            write_ack_command(&mut bytes, self.command_id);
        }
        bytes
    }
}

/// Puts MAV_CMD number `command` into an encoded, unsigned COMMAND_ACK frame and computes
/// its checksum anew: the dialect's enum cannot hold a number it does not know, and
/// COMMAND_ACK's first payload field is that number (u16, little-endian).
fn write_ack_command(frame: &mut [u8], command: u16) {
    let Some(&length) = frame.get(1) else { return };
    let end = V2_HEADER + usize::from(length);
    if usize::from(length) < 2 || frame.len() < end + 2 {
        return;
    }
    frame[V2_HEADER..V2_HEADER + 2].copy_from_slice(&command.to_le_bytes());
    let crc = mavlink::calculate_crc(&frame[1..end], MavMessage::extra_crc(COMMAND_ACK_ID));
    frame[end..end + 2].copy_from_slice(&crc.to_le_bytes());
}

/// What the forwarder sends for a command: an ACK to the ground station that sent it, and
/// with it a line.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Reply {
    /// The ground station that sent the command (its address, as received).
    pub(super) to: SocketAddr,
    pub(super) ack: Ack,
    /// The STATUSTEXT to send `to` after the ACK (none with a retransmission's ACK).
    pub(super) text: Option<(MavSeverity, String)>,
}

/// The dispatcher's answer to the command asked as `id`.
#[derive(Debug)]
pub(super) struct Answer {
    id: u64,
    reply: OperatorReply,
}

/// A command asked of the dispatcher, not answered yet.
#[derive(Debug)]
struct Pending {
    id: u64,
    asker: Asker,
    known: Option<MavCmd>,
}

/// A command answered, kept [`ANSWER_KEPT`] for its retransmissions.
#[derive(Debug)]
struct Answered {
    asker: Asker,
    known: Option<MavCmd>,
    result: MavResult,
    at: Instant,
}

/// Why signing refuses a command.
fn signing_refusal(reason: SigningDrop) -> &'static str {
    match reason {
        SigningDrop::Unsigned => "not signed, and signing.require is set",
        SigningDrop::Mavlink1 => "MAVLink 1, which cannot be signed, and signing.require is set",
        SigningDrop::BadSignature => "not signed with the formation's key (signing.key_file)",
        SigningDrop::Replayed => "its signature's timestamp is not after the last one of its sender (a replay)",
        SigningDrop::OutsideWindow => "signed more than 60 s away from the companion's clock",
    }
}

/// The commands of the ground stations: their checks, the answers waited for and the counts.
pub(super) struct CommandDesk {
    setup: CommandSetup,
    verifier: Option<Verifier>,
    pending: Vec<Pending>,
    answered: VecDeque<Answered>,
    next_id: u64,
    answers: mpsc::Sender<Answer>,
    /// The current second of refusals to unlisted addresses: its start and how many.
    unlisted_window: Option<(Instant, u32)>,
    pub(super) counts: CommandCounts,
}

impl CommandDesk {
    /// A desk for `setup`, and the receiving end of its answers (the forwarder's loop hands
    /// each to [`CommandDesk::answer`]).
    pub(super) fn new(mut setup: CommandSetup) -> (CommandDesk, mpsc::Receiver<Answer>) {
        let (answers, receiver) = mpsc::channel(MAX_PENDING);
        let verifier = setup.signing.take().map(Verifier::new);
        let desk = CommandDesk {
            setup,
            verifier,
            pending: Vec::new(),
            answered: VecDeque::new(),
            next_id: 0,
            answers,
            unlisted_window: None,
            counts: CommandCounts::default(),
        };
        (desk, receiver)
    }

    /// One datagram from `from`, received at `now`: the replies to send at once (the
    /// dispatcher's answers come later, through [`CommandDesk::answer`]).
    pub(super) fn datagram(&mut self, bytes: &[u8], from: SocketAddr, now: Instant) -> Vec<Reply> {
        self.counts.datagrams_received += 1;
        let mut replies = Vec::new();
        let frames = codec::decode_datagram(bytes, |frame| replies.extend(self.frame(&frame, from, now)));
        if frames == 0 {
            self.counts.malformed += 1;
        }
        replies
    }

    /// The reply to the dispatcher's `answer` (none for a command no longer waited for).
    pub(super) fn answer(&mut self, answer: Answer, now: Instant) -> Option<Reply> {
        let index = self.pending.iter().position(|p| p.id == answer.id)?;
        let Pending { asker, known, .. } = self.pending.swap_remove(index);
        let verdict = answer.reply.verdict;
        if verdict == Verdict::Accepted {
            self.counts.accepted += 1;
        } else {
            self.counts.refused.by_flight += 1;
        }
        let result = verdict.mav_result();
        if self.answered.len() == ANSWERS_KEPT {
            self.answered.pop_front();
        }
        self.answered.push_back(Answered { asker, known, result, at: now });
        tracing::debug!("ground station {}: {}", asker.from, answer.reply.line());
        let severity = if verdict == Verdict::Accepted {
            MavSeverity::MAV_SEVERITY_INFO
        } else {
            MavSeverity::MAV_SEVERITY_WARNING
        };
        Some(Reply {
            to: asker.from,
            ack: Ack::new(&asker, known, result),
            text: Some((severity, answer.reply.line())),
        })
    }

    /// One frame: `None` unless it is a command of the companion's.
    fn frame(&mut self, frame: &Frame, from: SocketAddr, now: Instant) -> Option<Reply> {
        let received = match &frame.message {
            Ok(MavMessage::COMMAND_LONG(data)) => Received::decoded(data),
            Ok(_) => return None,
            Err(_) if frame.raw.message_id() == COMMAND_LONG_ID => Received::unknown(frame.raw.payload()),
            Err(_) => {
                self.counts.malformed += 1;
                return None;
            }
        };
        if received.target_system != self.setup.identity.system_id
            || (received.target_component != 0 && received.target_component != self.setup.identity.component_id)
        {
            self.counts.not_ours += 1;
            return None;
        }
        self.counts.received += 1;
        let asker = Asker {
            from,
            system_id: u8::try_from(frame.header.system_id).unwrap_or(0),
            component_id: frame.header.component_id,
            command_id: received.command_id,
        };
        let refuse =
            |verdict: Verdict, text: String| refusal(&asker, received.known, OperatorReply::new(verdict, text));
        if !self.setup.listed.contains(&from) {
            self.counts.refused.unlisted += 1;
            if !self.answer_unlisted(now) {
                self.counts.refused.unlisted_unanswered += 1;
                return None;
            }
            tracing::warn!("{} from {from}, not a ground station of this flight: refused", received.name());
            return Some(refuse(Verdict::Denied, format!("command from an unlisted ground station {from} refused")));
        }
        if let Err(why) = self.authentic(frame, now) {
            self.counts.refused.signing += 1;
            return Some(refuse(Verdict::Denied, format!("{} refused: {why}", received.name())));
        }
        if received.confirmation > 0 {
            if let Some(ack) = self.retransmitted(&asker, now) {
                self.counts.retransmissions += 1;
                return Some(Reply { to: from, ack, text: None });
            }
        }
        let command = match translate(&received) {
            Ok(command) => command,
            Err(reply) => {
                match reply.verdict {
                    Verdict::Unsupported => self.counts.refused.unsupported += 1,
                    _ => self.counts.refused.bad_parameter += 1,
                }
                return Some(refusal(&asker, received.known, reply));
            }
        };
        self.ask(asker, received.known, command)
    }

    /// True when a refusal to an unlisted address may go out at `now`
    /// ([`UNLISTED_REPLIES_PER_S`]), counted.
    fn answer_unlisted(&mut self, now: Instant) -> bool {
        let window = match self.unlisted_window {
            Some((start, sent)) if now.saturating_duration_since(start) < Duration::from_secs(1) => (start, sent),
            _ => (now, 0),
        };
        let answered = window.1 < UNLISTED_REPLIES_PER_S;
        self.unlisted_window = Some((window.0, window.1 + u32::from(answered)));
        answered
    }

    /// Signing's verdict on a listed ground station's command: the formation's key, and
    /// `signing.require` (the verifier keeps each sender's last timestamp).
    fn authentic(&mut self, frame: &Frame, now: Instant) -> Result<(), &'static str> {
        let Some(verifier) = &mut self.verifier else {
            return match self.setup.require_signed {
                true => Err("signing.require is set and the mission names no signing.key_file to sign commands with"),
                false => Ok(()),
            };
        };
        match verifier.check(&frame.raw, signing::timestamp(self.setup.clock.unix_us(now))) {
            signing::Verdict::Dropped(reason) => Err(signing_refusal(reason)),
            signing::Verdict::Signed | signing::Verdict::Unsigned => Ok(()),
        }
    }

    /// The ACK of a retransmission from the same sender of the same command: IN_PROGRESS
    /// while its first transmission waits for the dispatcher, its answer once known (for
    /// [`ANSWER_KEPT`]); `None`: a command not seen, asked as a new one.
    fn retransmitted(&mut self, asker: &Asker, now: Instant) -> Option<Ack> {
        if let Some(pending) = self.pending.iter().find(|p| p.asker == *asker) {
            return Some(Ack::new(asker, pending.known, MavResult::MAV_RESULT_IN_PROGRESS));
        }
        while self.answered.front().is_some_and(|a| now.saturating_duration_since(a.at) > ANSWER_KEPT) {
            self.answered.pop_front();
        }
        let answered = self.answered.iter().rev().find(|a| a.asker == *asker)?;
        Some(Ack::new(asker, answered.known, answered.result))
    }

    /// Asks the dispatcher in a task of its own; a refusal at once when there is none or when
    /// too many commands wait already.
    fn ask(&mut self, asker: Asker, known: Option<MavCmd>, command: OperatorCommand) -> Option<Reply> {
        let Some(port) = &self.setup.port else {
            self.counts.refused.no_dispatcher += 1;
            let reply = OperatorReply::new(Verdict::TemporarilyRejected, "this flight takes no commands");
            return Some(refusal(&asker, known, reply));
        };
        if self.pending.len() >= MAX_PENDING {
            self.counts.refused.busy += 1;
            let reply = OperatorReply::new(Verdict::TemporarilyRejected, "too many commands waiting; ask again");
            return Some(refusal(&asker, known, reply));
        }
        let (port, answers, id) = (port.clone(), self.answers.clone(), self.next_id);
        self.next_id += 1;
        self.pending.push(Pending { id, asker, known });
        tokio::spawn(async move {
            let reply = port.ask(command, CommandSource::GroundStation(asker.from)).await;
            // The forwarder gone (the flight's end): nobody to answer.
            let _ = answers.send(Answer { id, reply }).await;
        });
        None
    }
}

/// A refusal decided here: its ACK and its line (WARNING).
fn refusal(asker: &Asker, known: Option<MavCmd>, reply: OperatorReply) -> Reply {
    let text = Some((MavSeverity::MAV_SEVERITY_WARNING, reply.line()));
    Reply { to: asker.from, ack: Ack::new(asker, known, reply.verdict.mav_result()), text }
}

/// The operator's command of a ground station's COMMAND_LONG, or the refusal (UNSUPPORTED:
/// not one of [`TAKEN`]; DENIED: a parameter out of its range, named).
fn translate(received: &Received) -> Result<OperatorCommand, OperatorReply> {
    let p1 = received.param1;
    match received.known {
        Some(MavCmd::MAV_CMD_DO_PAUSE_CONTINUE) if p1 == 0.0 => Ok(OperatorCommand::Pause),
        Some(MavCmd::MAV_CMD_DO_PAUSE_CONTINUE) if p1 == 1.0 => Ok(OperatorCommand::Resume),
        Some(MavCmd::MAV_CMD_DO_PAUSE_CONTINUE) => Err(OperatorReply::new(
            Verdict::Denied,
            format!("MAV_CMD_DO_PAUSE_CONTINUE param1 {p1}: param1 must be 0 (pause) or 1 (continue)"),
        )),
        Some(MavCmd::MAV_CMD_NAV_LAND) => Ok(OperatorCommand::Land),
        Some(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH) => Ok(OperatorCommand::Return),
        Some(MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT) if (0.0..=MAX_LEG).contains(&p1) && p1.fract() == 0.0 => {
            Ok(OperatorCommand::GoToLeg(p1 as usize))
        }
        Some(MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT) => Err(OperatorReply::new(
            Verdict::Denied,
            format!("MAV_CMD_DO_SET_MISSION_CURRENT param1 {p1}: the leg must be a whole number from 0 to 65535"),
        )),
        _ => Err(OperatorReply::new(
            Verdict::Unsupported,
            format!(
                "{} ({}) is not a command of the companion: it takes {TAKEN}",
                received.name(),
                received.command_id
            ),
        )),
    }
}
