//! The ground stations' commands over real UDP on ephemeral ports, against the forwarder
//! itself: a stand-in dispatcher task owns the operator channel's receiving end, records
//! every request and answers it; each ground station is a socket of its own that learns the
//! companion's address from its first heartbeat, as QGroundControl does.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, MavSeverity, COMMAND_ACK_DATA, COMMAND_LONG_DATA};
use mavlink::{MavHeader, Message};
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, oneshot};

use super::*;
use crate::daemon::operator::{self, CommandSource, OperatorCommand, OperatorReply, OperatorRequest, Verdict};
use crate::keyfile::SigningKey;
use crate::link::signing::{self, Signer};

/// The companion's ids in these tests.
const COMPANION: Identity = Identity { system_id: 245, component_id: 191 };
/// A ground station's ids (QGroundControl's defaults).
const STATION: Identity = Identity { system_id: 255, component_id: 190 };
/// How long any one expected datagram may take.
const WAIT: Duration = Duration::from_secs(5);

/// What the stand-in dispatcher was asked, in order.
type Asked = Arc<Mutex<Vec<(OperatorCommand, CommandSource)>>>;

/// A dispatcher that records every request and answers it with `answer`'s reply, after
/// `gate` (if any) has fired.
fn dispatcher(
    mut requests: mpsc::Receiver<OperatorRequest>,
    answer: impl Fn(OperatorCommand) -> OperatorReply + Send + 'static,
    mut gate: Option<oneshot::Receiver<()>>,
) -> Asked {
    let asked = Asked::default();
    let record = asked.clone();
    tokio::spawn(async move {
        while let Some(request) = requests.recv().await {
            record.lock().unwrap().push((request.command, request.source));
            if let Some(gate) = gate.take() {
                let _ = gate.await;
            }
            let _ = request.reply.send(answer(request.command));
        }
    });
    asked
}

/// ACCEPTED, naming the command.
fn accept(command: OperatorCommand) -> OperatorReply {
    OperatorReply::new(Verdict::Accepted, command.word())
}

/// One ground station: its socket, the companion's address once heard, and its own
/// sequence numbers and signer.
struct Station {
    socket: UdpSocket,
    companion: Option<SocketAddr>,
    sequence: u8,
    signer: Option<Signer>,
    /// The chunks of a long STATUSTEXT heard so far.
    partial: String,
}

/// What a ground station heard from the companion, one frame.
enum Heard {
    Ack(MavHeader, COMMAND_ACK_DATA),
    /// An ACK the dialect cannot decode (an unknown command): its raw payload.
    RawAck(Vec<u8>),
    Text(MavSeverity, String),
}

impl Station {
    async fn new() -> Station {
        let socket = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        Station { socket, companion: None, sequence: 0, signer: None, partial: String::new() }
    }

    fn address(&self) -> SocketAddr {
        self.socket.local_addr().unwrap()
    }

    /// The companion's frames that matter here, as they come (heartbeats teach its address),
    /// a STATUSTEXT in chunks as one line.
    async fn next(&mut self) -> Heard {
        let mut buffer = vec![0u8; 2048];
        loop {
            let (n, from) = tokio::time::timeout(WAIT, self.socket.recv_from(&mut buffer))
                .await
                .expect("the companion answers in time")
                .unwrap();
            let mut heard = Vec::new();
            codec::decode_datagram(&buffer[..n], |frame| {
                assert_eq!((frame.header.system_id, frame.header.component_id), (245, 191));
                match frame.message {
                    Ok(MavMessage::COMMAND_ACK(ack)) => heard.push(Heard::Ack(frame.header, ack)),
                    Ok(MavMessage::STATUSTEXT(d)) => {
                        let chunk = String::from_utf8_lossy(d.text.as_slice()).trim_end_matches('\0').to_owned();
                        let whole = d.id == 0 || chunk.len() < d.text.as_slice().len();
                        self.partial.push_str(&chunk);
                        if whole {
                            heard.push(Heard::Text(d.severity, std::mem::take(&mut self.partial)));
                        }
                    }
                    Err(_) if frame.raw.message_id() == 77 => heard.push(Heard::RawAck(frame.raw.payload().to_vec())),
                    _ => {}
                }
            });
            self.companion.get_or_insert(from);
            if let Some(first) = heard.into_iter().next() {
                return first;
            }
        }
    }

    /// Waits for the companion's first datagram (its heartbeat, sent at start).
    async fn hear_companion(&mut self) -> SocketAddr {
        let mut buffer = vec![0u8; 2048];
        while self.companion.is_none() {
            let (_, from) = tokio::time::timeout(WAIT, self.socket.recv_from(&mut buffer)).await.unwrap().unwrap();
            self.companion = Some(from);
        }
        self.companion.unwrap()
    }

    /// The next COMMAND_ACK and the STATUSTEXT after it (none: `with_text` false).
    async fn ack(&mut self, with_text: bool) -> (MavHeader, COMMAND_ACK_DATA, Option<(MavSeverity, String)>) {
        let (header, ack) = match self.next().await {
            Heard::Ack(header, ack) => (header, ack),
            Heard::Text(_, text) => panic!("a line before the ACK: {text:?}"),
            Heard::RawAck(payload) => panic!("an undecodable ACK: {payload:?}"),
        };
        if !with_text {
            return (header, ack, None);
        }
        match self.next().await {
            Heard::Text(severity, text) => (header, ack, Some((severity, text))),
            _ => panic!("no line after the ACK of {:?}", ack.command),
        }
    }

    /// Sends COMMAND_LONG `command` (param1 `param1`) to the companion, at `to` or where its
    /// heartbeat came from, signed when the station has a signer.
    async fn command(&mut self, command: MavCmd, param1: f32, confirmation: u8, to: Option<SocketAddr>) {
        let message = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1,
            command,
            target_system: COMPANION.system_id,
            target_component: COMPANION.component_id,
            confirmation,
            ..COMMAND_LONG_DATA::default()
        });
        let bytes = self.encode(&message);
        self.send(&bytes, to).await;
    }

    fn encode(&mut self, message: &MavMessage) -> Vec<u8> {
        let mut bytes = Vec::new();
        self.sequence = self.sequence.wrapping_add(1);
        match &mut self.signer {
            Some(signer) => {
                let now = signing::timestamp(CompanionClock::start().unix_us(Instant::now()));
                codec::encode_signed_into(&mut bytes, STATION, self.sequence, message, signer, now);
            }
            None => codec::encode_into(&mut bytes, STATION, self.sequence, message),
        }
        bytes
    }

    async fn send(&mut self, bytes: &[u8], to: Option<SocketAddr>) {
        let to = match to {
            Some(to) => to,
            None => self.hear_companion().await,
        };
        self.socket.send_to(bytes, to).await.unwrap();
    }
}

/// A forwarder showing the flight to `stations` (their addresses), commands asked of `port`.
fn forwarder(stations: &[&Station], port: Option<OperatorPort>, signing: Option<LinkSigning>) -> GcsForwarder {
    GcsForwarder::start(GcsSetup {
        targets: stations.iter().map(|s| s.address()).collect(),
        rate_hz: 2.0,
        identity: COMPANION,
        vehicles: vec![1, 2],
        clock: CompanionClock::start(),
        control: ControlShared::new(),
        legs: 3,
        require_signed: signing.as_ref().is_some_and(|s| s.require),
        port,
        signing,
    })
    .unwrap()
}

/// Waits until the dispatcher was asked `n` times (the asks run in tasks of their own).
async fn asked_count(asked: &Asked, n: usize) -> Vec<(OperatorCommand, CommandSource)> {
    let deadline = Instant::now() + WAIT;
    loop {
        let now = asked.lock().unwrap().clone();
        if now.len() >= n || Instant::now() > deadline {
            return now;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

#[tokio::test]
async fn each_command_reaches_the_dispatcher_and_comes_back_acked_to_its_sender() {
    let (port, requests) = operator::channel();
    let asked = dispatcher(
        requests,
        |command| match command {
            OperatorCommand::GoToLeg(7) => OperatorReply::new(Verdict::Denied, "no leg 7: the mission has legs 0-2"),
            other => accept(other),
        },
        None,
    );
    let mut station = Station::new().await;
    let forwarder = forwarder(&[&station], Some(port), None);
    let sent = [
        (MavCmd::MAV_CMD_DO_PAUSE_CONTINUE, 0.0, OperatorCommand::Pause, "ACCEPTED: pause"),
        (MavCmd::MAV_CMD_DO_PAUSE_CONTINUE, 1.0, OperatorCommand::Resume, "ACCEPTED: resume"),
        (MavCmd::MAV_CMD_NAV_LAND, 0.0, OperatorCommand::Land, "ACCEPTED: land"),
        (MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, 0.0, OperatorCommand::Return, "ACCEPTED: return"),
        (MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT, 2.0, OperatorCommand::GoToLeg(2), "ACCEPTED: leg 2"),
    ];
    for (command, param1, _, line) in sent {
        station.command(command, param1, 0, None).await;
        let (header, ack, text) = station.ack(true).await;
        assert_eq!(
            (ack.command, ack.result, ack.progress, ack.result_param2),
            (command, MavResult::MAV_RESULT_ACCEPTED, 0, 0)
        );
        assert_eq!((ack.target_system, ack.target_component), (255, 190), "the sender's ids");
        assert_eq!((header.system_id, header.component_id), (245, 191));
        assert_eq!(text, Some((MavSeverity::MAV_SEVERITY_INFO, line.to_owned())));
    }
    station.command(MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT, 7.0, 0, None).await;
    let (_, ack, text) = station.ack(true).await;
    assert_eq!((ack.command, ack.result), (MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT, MavResult::MAV_RESULT_DENIED));
    let line = "DENIED: no leg 7: the mission has legs 0-2";
    assert_eq!(text, Some((MavSeverity::MAV_SEVERITY_WARNING, line.to_owned())));

    let from = CommandSource::GroundStation(station.address());
    let expected: Vec<_> = sent.iter().map(|s| (s.2, from)).chain([(OperatorCommand::GoToLeg(7), from)]).collect();
    assert_eq!(*asked.lock().unwrap(), expected);
    let counts = forwarder.finish().await.commands;
    assert_eq!((counts.received, counts.accepted, counts.refused.by_flight), (6, 5, 1), "{counts:?}");
    assert_eq!((counts.malformed, counts.not_ours, counts.retransmissions), (0, 0, 0));
}

#[tokio::test]
async fn an_unlisted_ground_station_is_denied_and_the_dispatcher_sees_nothing() {
    let (port, requests) = operator::channel();
    let asked = dispatcher(requests, accept, None);
    let mut listed = Station::new().await;
    let mut stranger = Station::new().await;
    let forwarder = forwarder(&[&listed], Some(port), None);
    let companion = listed.hear_companion().await;
    stranger.command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0, Some(companion)).await;
    let (_, ack, text) = stranger.ack(true).await;
    assert_eq!((ack.command, ack.result), (MavCmd::MAV_CMD_NAV_LAND, MavResult::MAV_RESULT_DENIED));
    assert_eq!((ack.target_system, ack.target_component), (255, 190));
    let line = format!("DENIED: command from an unlisted ground station {} refused", stranger.address());
    assert_eq!(text, Some((MavSeverity::MAV_SEVERITY_WARNING, line)));
    // The listed station's command after it is the dispatcher's first.
    listed.command(MavCmd::MAV_CMD_DO_PAUSE_CONTINUE, 0.0, 0, None).await;
    assert_eq!(listed.ack(true).await.1.result, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(*asked.lock().unwrap(), [(OperatorCommand::Pause, CommandSource::GroundStation(listed.address()))]);
    let counts = forwarder.finish().await.commands;
    assert_eq!((counts.received, counts.refused.unlisted, counts.accepted), (2, 1, 1), "{counts:?}");
}

#[tokio::test]
async fn an_unlisted_address_is_answered_ten_times_a_second_at_most() {
    let (port, requests) = operator::channel();
    let asked = dispatcher(requests, accept, None);
    let mut listed = Station::new().await;
    let mut stranger = Station::new().await;
    let forwarder = forwarder(&[&listed], Some(port), None);
    let companion = listed.hear_companion().await;
    // Twelve commands in one datagram: one instant, ten answers.
    let land = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_NAV_LAND,
        target_system: 245,
        ..COMMAND_LONG_DATA::default()
    });
    let burst: Vec<u8> = (0..12).flat_map(|_| stranger.encode(&land)).collect();
    stranger.send(&burst, Some(companion)).await;
    for _ in 0..10 {
        let (_, ack, _) = stranger.ack(true).await;
        assert_eq!(ack.result, MavResult::MAV_RESULT_DENIED);
    }
    listed.command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0, None).await;
    assert_eq!(listed.ack(true).await.1.result, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(asked.lock().unwrap().len(), 1);
    let counts = forwarder.finish().await.commands;
    assert_eq!((counts.refused.unlisted, counts.refused.unlisted_unanswered), (12, 2), "{counts:?}");
}

#[tokio::test]
async fn under_signing_require_only_a_command_signed_with_the_formation_key_is_asked() {
    let key = SigningKey::from_bytes([7; 32]);
    let (port, requests) = operator::channel();
    let asked = dispatcher(requests, accept, None);
    let mut unsigned = Station::new().await;
    let mut signed = Station::new().await;
    signed.signer = Some(Signer::new(key.clone(), 1));
    let mut other_key = Station::new().await;
    other_key.signer = Some(Signer::new(SigningKey::from_bytes([8; 32]), 1));
    let signing = Some(LinkSigning { key, require: true });
    let forwarder = forwarder(&[&unsigned, &signed, &other_key], Some(port), signing);

    unsigned.command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0, None).await;
    let (_, ack, text) = unsigned.ack(true).await;
    assert_eq!(ack.result, MavResult::MAV_RESULT_DENIED);
    let line = "DENIED: MAV_CMD_NAV_LAND refused: not signed, and signing.require is set";
    assert_eq!(text.unwrap().1, line);
    other_key.command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0, None).await;
    let (_, ack, text) = other_key.ack(true).await;
    assert_eq!(ack.result, MavResult::MAV_RESULT_DENIED);
    assert_eq!(
        text.unwrap().1,
        "DENIED: MAV_CMD_NAV_LAND refused: not signed with the formation's key (signing.key_file)"
    );
    signed.command(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, 0.0, 0, None).await;
    let (_, ack, _) = signed.ack(true).await;
    assert_eq!((ack.command, ack.result), (MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, MavResult::MAV_RESULT_ACCEPTED));

    assert_eq!(*asked.lock().unwrap(), [(OperatorCommand::Return, CommandSource::GroundStation(signed.address()))]);
    let counts = forwarder.finish().await.commands;
    assert_eq!((counts.received, counts.refused.signing, counts.accepted), (3, 2, 1), "{counts:?}");
}

#[tokio::test]
async fn without_require_an_unsigned_command_is_taken_and_require_without_a_formation_key_takes_none() {
    let key = SigningKey::from_bytes([7; 32]);
    let (port, requests) = operator::channel();
    let asked = dispatcher(requests, accept, None);
    let mut unsigned = Station::new().await;
    let mut other_key = Station::new().await;
    other_key.signer = Some(Signer::new(SigningKey::from_bytes([8; 32]), 1));
    let signing = Some(LinkSigning { key, require: false });
    let forwarder = forwarder(&[&unsigned, &other_key], Some(port.clone()), signing);
    unsigned.command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0, None).await;
    assert_eq!(unsigned.ack(true).await.1.result, MavResult::MAV_RESULT_ACCEPTED);
    other_key.command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0, None).await;
    assert_eq!(other_key.ack(true).await.1.result, MavResult::MAV_RESULT_DENIED, "a bad signature, even so");
    assert_eq!(forwarder.finish().await.commands.refused.signing, 1);

    // signing.require, every vehicle with its own key and no formation key.
    let mut station = Station::new().await;
    let setup = GcsSetup {
        targets: vec![station.address()],
        rate_hz: 2.0,
        identity: COMPANION,
        vehicles: vec![1],
        clock: CompanionClock::start(),
        control: ControlShared::new(),
        legs: 1,
        port: Some(port),
        signing: None,
        require_signed: true,
    };
    let forwarder = GcsForwarder::start(setup).unwrap();
    station.command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0, None).await;
    let (_, ack, text) = station.ack(true).await;
    assert_eq!(ack.result, MavResult::MAV_RESULT_DENIED);
    let line = "DENIED: MAV_CMD_NAV_LAND refused: signing.require is set and the mission names no signing.key_file to sign commands with";
    assert_eq!(text.unwrap().1, line);
    assert_eq!(forwarder.finish().await.commands.refused.signing, 1);
    assert_eq!(asked.lock().unwrap().len(), 1, "only the first station's unsigned land");
}

/// `frame`'s COMMAND_LONG with its command number replaced by `command` (a number the dialect
/// does not know), the checksum computed anew.
fn with_command_number(mut frame: Vec<u8>, command: u16) -> Vec<u8> {
    let length = usize::from(frame[1]);
    frame[10 + 28..10 + 30].copy_from_slice(&command.to_le_bytes());
    let crc = mavlink::calculate_crc(&frame[1..10 + length], MavMessage::extra_crc(76));
    frame[10 + length..12 + length].copy_from_slice(&crc.to_le_bytes());
    frame
}

#[tokio::test]
async fn other_commands_are_unsupported_and_bad_parameters_denied_without_asking() {
    let (port, requests) = operator::channel();
    let asked = dispatcher(requests, accept, None);
    let mut station = Station::new().await;
    let forwarder = forwarder(&[&station], Some(port), None);

    station.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0, None).await;
    let (_, ack, text) = station.ack(true).await;
    assert_eq!((ack.command, ack.result), (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_UNSUPPORTED));
    let (severity, line) = text.unwrap();
    assert_eq!(severity, MavSeverity::MAV_SEVERITY_WARNING);
    assert!(
        line.starts_with("UNSUPPORTED: MAV_CMD_COMPONENT_ARM_DISARM (400) is not a command of the companion"),
        "{line}"
    );

    // A number the dialect does not know: answered all the same, in a frame of its own making.
    let land = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_NAV_LAND,
        target_system: 245,
        target_component: 0,
        ..COMMAND_LONG_DATA::default()
    });
    let frame = with_command_number(station.encode(&land), 31_999);
    station.send(&frame, None).await;
    let Heard::RawAck(payload) = station.next().await else { panic!("no ACK of command 31999") };
    // command (u16), result, progress, result_param2 (i32), target_system, target_component.
    assert_eq!(payload, [0xff, 0x7c, 3, 0, 0, 0, 0, 0, 255, 190]);
    let Heard::Text(_, line) = station.next().await else { panic!("no line") };
    assert!(line.starts_with("UNSUPPORTED: command 31999 (31999) is not a command"), "{line}");

    let denied = [
        (
            MavCmd::MAV_CMD_DO_PAUSE_CONTINUE,
            0.5,
            "DENIED: MAV_CMD_DO_PAUSE_CONTINUE param1 0.5: param1 must be 0 (pause) or 1 (continue)",
        ),
        (
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
            1.5,
            "DENIED: MAV_CMD_DO_SET_MISSION_CURRENT param1 1.5: the leg must be a whole number from 0 to 65535",
        ),
        (
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
            -1.0,
            "DENIED: MAV_CMD_DO_SET_MISSION_CURRENT param1 -1: the leg must be a whole number from 0 to 65535",
        ),
        (
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
            f32::NAN,
            "DENIED: MAV_CMD_DO_SET_MISSION_CURRENT param1 NaN: the leg must be a whole number from 0 to 65535",
        ),
    ];
    for (command, param1, line) in denied {
        station.command(command, param1, 0, None).await;
        let (_, ack, text) = station.ack(true).await;
        assert_eq!((ack.command, ack.result), (command, MavResult::MAV_RESULT_DENIED));
        assert_eq!(text.unwrap().1, line);
    }
    assert!(asked.lock().unwrap().is_empty());
    let counts = forwarder.finish().await.commands;
    assert_eq!((counts.received, counts.refused.unsupported, counts.refused.bad_parameter), (6, 2, 4), "{counts:?}");
}

#[tokio::test]
async fn garbage_and_commands_for_others_are_counted_and_change_nothing() {
    let (port, requests) = operator::channel();
    let asked = dispatcher(requests, accept, None);
    let mut station = Station::new().await;
    let forwarder = forwarder(&[&station], Some(port), None);

    let land = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_NAV_LAND,
        target_system: 245,
        ..COMMAND_LONG_DATA::default()
    });
    let good = station.encode(&land);
    let mut bad_crc = good.clone();
    let last = bad_crc.len() - 1;
    bad_crc[last] ^= 0xff;
    for garbage in [b"not mavlink at all".to_vec(), good[..good.len() - 3].to_vec(), bad_crc, vec![0xfd; 300]] {
        station.send(&garbage, None).await;
    }
    // For a vehicle, for another component of the companion's system.
    for (system, component) in [(1, 1), (245, 1)] {
        let other = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_NAV_LAND,
            target_system: system,
            target_component: component,
            ..COMMAND_LONG_DATA::default()
        });
        let bytes = station.encode(&other);
        station.send(&bytes, None).await;
    }
    // The first answer heard is the pause's: nothing before it was answered.
    station.command(MavCmd::MAV_CMD_DO_PAUSE_CONTINUE, 0.0, 0, None).await;
    let (_, ack, _) = station.ack(true).await;
    assert_eq!((ack.command, ack.result), (MavCmd::MAV_CMD_DO_PAUSE_CONTINUE, MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(asked_count(&asked, 1).await.iter().map(|a| a.0).collect::<Vec<_>>(), [OperatorCommand::Pause]);
    let counts = forwarder.finish().await.commands;
    assert_eq!((counts.datagrams_received, counts.malformed), (7, 4), "{counts:?}");
    assert_eq!((counts.not_ours, counts.received, counts.accepted), (2, 1, 1), "{counts:?}");
}

#[tokio::test]
async fn a_retransmission_is_in_progress_while_asked_then_acked_again_without_asking_twice() {
    let (port, requests) = operator::channel();
    let (release, gate) = oneshot::channel();
    let asked = dispatcher(requests, accept, Some(gate));
    let mut station = Station::new().await;
    let forwarder = forwarder(&[&station], Some(port), None);

    station.command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0, None).await;
    asked_count(&asked, 1).await;
    station.command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 1, None).await;
    let (_, ack, _) = station.ack(false).await;
    assert_eq!(
        (ack.command, ack.result, ack.progress),
        (MavCmd::MAV_CMD_NAV_LAND, MavResult::MAV_RESULT_IN_PROGRESS, 255)
    );
    release.send(()).unwrap();
    let (_, ack, text) = station.ack(true).await;
    assert_eq!((ack.result, ack.progress), (MavResult::MAV_RESULT_ACCEPTED, 0));
    assert_eq!(text.unwrap().1, "ACCEPTED: land");
    station.command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 2, None).await;
    let (_, ack, _) = station.ack(false).await;
    assert_eq!(ack.result, MavResult::MAV_RESULT_ACCEPTED);
    // A new transmission (confirmation 0) is a new command.
    station.command(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0, None).await;
    assert_eq!(station.ack(true).await.1.result, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(asked.lock().unwrap().len(), 2);
    let counts = forwarder.finish().await.commands;
    assert_eq!((counts.received, counts.retransmissions, counts.accepted), (4, 2, 2), "{counts:?}");
}

#[tokio::test]
async fn a_flight_without_a_dispatcher_answers_temporarily_rejected() {
    let mut station = Station::new().await;
    let forwarder = forwarder(&[&station], None, None);
    station.command(MavCmd::MAV_CMD_DO_PAUSE_CONTINUE, 0.0, 0, None).await;
    let (_, ack, text) = station.ack(true).await;
    assert_eq!(ack.result, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
    assert_eq!(
        text,
        Some((MavSeverity::MAV_SEVERITY_WARNING, "TEMPORARILY_REJECTED: this flight takes no commands".into()))
    );
    assert_eq!(forwarder.finish().await.commands.refused.no_dispatcher, 1);
}

#[test]
fn mission_current_carries_the_leg_the_legs_and_the_state_once_started() {
    let current = |status: &LoopStatus, legs| match mission_current(status, legs) {
        Some(MavMessage::MISSION_CURRENT(d)) => Some((d.seq, d.total, d.mission_state)),
        _ => None,
    };
    assert_eq!(current(&LoopStatus::default(), 3), None, "not before the mission starts");
    let flying = LoopStatus { mission_t_s: Some(8.5), leg: Some(1), ..LoopStatus::default() };
    assert_eq!(current(&flying, 3), Some((1, 3, MissionState::MISSION_STATE_ACTIVE)));
    let paused = LoopStatus { paused: true, leg: Some(2), ..flying.clone() };
    assert_eq!(current(&paused, 3), Some((2, 3, MissionState::MISSION_STATE_PAUSED)));
    let one_leg = LoopStatus { leg: None, complete: true, ..flying };
    assert_eq!(current(&one_leg, 1), Some((0, 1, MissionState::MISSION_STATE_COMPLETE)));
}
