//! The ground-station forwarder of a flight (`fly --gcs udpout:HOST:PORT`): one task owning
//! one UDP socket that sends every ground station the vehicles' frames the links forwarded
//! ([`crate::link::gcs`], under the vehicles' own ids), and under the companion's ids its
//! HEARTBEAT at 1 Hz, its STATUSTEXT lines and, at the GCS rate, NAMED_VALUE_FLOAT
//! `shape_err` (m) and `s_abs_N` (|s| of vehicle N) and MISSION_CURRENT from the control
//! loop's published status. The same socket takes the ground stations' commands
//! ([`commands`]): COMMAND_LONG in, COMMAND_ACK and a STATUSTEXT line out.
//! Nothing here runs on the control thread: the links only queue, without blocking.

#[cfg(test)]
mod command_tests;
mod commands;

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavMessage, MavSeverity, MissionState, MISSION_CURRENT_DATA};
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;

use super::control::{ControlShared, LoopStatus};
use super::operator::OperatorPort;
use crate::link::codec::{self, Identity};
use crate::link::gcs::{named_value, statustext, GcsItem, GcsTap};
use crate::link::signing::LinkSigning;
use crate::link::{CompanionClock, DATAGRAM_MAX};
pub use commands::CommandCounts;
use commands::{Answer, CommandDesk, CommandSetup, Reply};

/// The companion's HEARTBEAT period to the ground stations.
const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
/// How long the end of a flight waits for the last lines to go out.
const FLUSH_TIMEOUT: Duration = Duration::from_secs(1);

/// What the forwarder sends, besides the frames of the queue.
pub(super) struct GcsSetup {
    /// Where the ground stations listen.
    pub(crate) targets: Vec<SocketAddr>,
    /// Rate of each forwarded message id per vehicle, and of the named values, Hz.
    pub(crate) rate_hz: f64,
    /// The companion's ids (`fly.system_id`, `fly.component_id`).
    pub(crate) identity: Identity,
    /// The vehicles' ids, in mission order (the names `s_abs_N`).
    pub(crate) vehicles: Vec<u8>,
    /// The companion's clock (`time_boot_ms`).
    pub(crate) clock: CompanionClock,
    /// The loop whose status the named values come from.
    pub(crate) control: Arc<ControlShared>,
    /// The mission's legs (MISSION_CURRENT's `total`).
    pub(crate) legs: u16,
    /// The flight's dispatcher the ground stations' commands are asked of; `None`: every
    /// command is answered TEMPORARILY_REJECTED ("this flight takes no commands").
    pub(crate) port: Option<OperatorPort>,
    /// The key ground stations sign their commands with, the formation's `signing.key_file`,
    /// with `signing.require`; `None`: the mission names no formation key.
    pub(crate) signing: Option<LinkSigning>,
    /// `signing.require`: with no formation key every command is DENIED.
    pub(crate) require_signed: bool,
}

/// The running forwarder: the tap the links and the lifecycle queue to, and how to stop it.
pub(super) struct GcsForwarder {
    /// The queue to the ground stations.
    pub(crate) tap: GcsTap,
    stop: oneshot::Sender<()>,
    task: JoinHandle<GcsCounts>,
}

/// What the forwarder sent, for `links.json`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct GcsCounts {
    /// Datagrams sent (one per frame per ground station).
    pub(crate) datagrams_sent: u64,
    /// Sends that failed (a full socket buffer, an unreachable network).
    pub(crate) send_errors: u64,
    /// Vehicle frames forwarded (before the copy to each ground station).
    pub(crate) frames_forwarded: u64,
    /// Frames and lines dropped because the queue was full.
    pub dropped: u64,
    /// What the ground stations sent the companion: their commands, counted by outcome.
    pub commands: CommandCounts,
}

impl GcsForwarder {
    /// Binds the socket (IPv4, any port) and starts the task. Must be called inside a tokio
    /// runtime.
    /// The ground stations' commands come to the same socket, from the address they see
    /// the companion's frames come from.
    pub(crate) fn start(mut setup: GcsSetup) -> std::io::Result<GcsForwarder> {
        let socket = std::net::UdpSocket::bind(("0.0.0.0", 0))?;
        socket.set_nonblocking(true)?;
        let socket = Arc::new(UdpSocket::from_std(socket)?);
        let (tap, queue) = GcsTap::new(setup.rate_hz);
        let (stop, stopped) = oneshot::channel();
        let (desk, answers) = CommandDesk::new(CommandSetup {
            identity: setup.identity,
            listed: setup.targets.clone(),
            port: setup.port.take(),
            signing: setup.signing.take(),
            require_signed: setup.require_signed,
            clock: setup.clock,
        });
        let sender = Sender {
            socket: socket.clone(),
            targets: setup.targets.clone(),
            sequence: 0,
            text_id: 0,
            counts: GcsCounts::default(),
        };
        let ends = Ends { socket, queue, answers, stopped };
        let task = tokio::spawn(forward(setup, sender, desk, ends));
        Ok(GcsForwarder { tap, stop, task })
    }

    /// Sends what is queued (at most [`FLUSH_TIMEOUT`]) and stops: what was sent.
    pub(crate) async fn finish(self) -> GcsCounts {
        let _ = self.stop.send(());
        let counters = self.tap.counters();
        let (forwarded, dropped) =
            (counters.frames_queued.load(Ordering::Relaxed), counters.dropped.load(Ordering::Relaxed));
        let counts = match tokio::time::timeout(FLUSH_TIMEOUT, self.task).await {
            Ok(Ok(counts)) => counts,
            _ => GcsCounts::default(),
        };
        GcsCounts { frames_forwarded: forwarded, dropped, ..counts }
    }
}

/// The socket and the companion's sequence numbers.
struct Sender {
    socket: Arc<UdpSocket>,
    targets: Vec<SocketAddr>,
    sequence: u8,
    /// The id of the last chunked STATUSTEXT.
    text_id: u16,
    counts: GcsCounts,
}

impl Sender {
    /// `bytes` to `to`, without waiting (a full socket buffer is a send error).
    fn send_bytes_to(&mut self, to: SocketAddr, bytes: &[u8]) {
        match self.socket.try_send_to(bytes, to) {
            Ok(_) => self.counts.datagrams_sent += 1,
            Err(_) => self.counts.send_errors += 1,
        }
    }

    fn send_bytes(&mut self, bytes: &[u8]) {
        for k in 0..self.targets.len() {
            self.send_bytes_to(self.targets[k], bytes);
        }
    }

    /// `message` as the companion's next frame.
    fn encode(&mut self, identity: Identity, message: &MavMessage) -> Vec<u8> {
        let mut bytes = Vec::with_capacity(64);
        codec::encode_into(&mut bytes, identity, self.sequence, message);
        self.sequence = self.sequence.wrapping_add(1);
        bytes
    }

    fn send(&mut self, identity: Identity, message: &MavMessage) {
        let bytes = self.encode(identity, message);
        self.send_bytes(&bytes);
    }

    /// `text` as STATUSTEXT to `to`, or to every ground station.
    fn send_text(&mut self, identity: Identity, severity: MavSeverity, text: &str, to: Option<SocketAddr>) {
        self.text_id = self.text_id.checked_add(1).unwrap_or(1);
        for message in statustext(severity, text, self.text_id) {
            let bytes = self.encode(identity, &message);
            match to {
                Some(to) => self.send_bytes_to(to, &bytes),
                None => self.send_bytes(&bytes),
            }
        }
    }

    fn send_item(&mut self, identity: Identity, item: GcsItem) {
        match item {
            GcsItem::Frame(frame) => self.send_bytes(frame.bytes()),
            GcsItem::Text(severity, text) => self.send_text(identity, severity, &text, None),
        }
    }

    /// A command's COMMAND_ACK, then its line, to the ground station that sent it.
    fn send_reply(&mut self, identity: Identity, reply: Reply) {
        let bytes = reply.ack.encode(identity, self.sequence);
        self.sequence = self.sequence.wrapping_add(1);
        self.send_bytes_to(reply.to, &bytes);
        if let Some((severity, text)) = reply.text {
            self.send_text(identity, severity, &text, Some(reply.to));
        }
    }
}

/// The receiving ends of the forwarder's task.
struct Ends {
    /// The socket, for the ground stations' datagrams.
    socket: Arc<UdpSocket>,
    /// The frames and lines of the links and the lifecycle.
    queue: mpsc::Receiver<GcsItem>,
    /// The dispatcher's answers to the ground stations' commands.
    answers: mpsc::Receiver<Answer>,
    /// The end of the flight.
    stopped: oneshot::Receiver<()>,
}

/// The task: the queue as it comes, each datagram of a ground station and each answer to
/// one's command, the heartbeat every second, the named values and MISSION_CURRENT every GCS
/// period; on `stopped`, what is still queued, then the end.
async fn forward(setup: GcsSetup, mut sender: Sender, mut desk: CommandDesk, ends: Ends) -> GcsCounts {
    let Ends { socket, mut queue, mut answers, mut stopped } = ends;
    let identity = setup.identity;
    let mut buffer = vec![0u8; DATAGRAM_MAX];
    let mut heartbeat = tokio::time::interval(HEARTBEAT_PERIOD);
    let mut values = tokio::time::interval(Duration::from_secs_f64(1.0 / setup.rate_hz));
    values.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    heartbeat.tick().await;
    sender.send(identity, &codec::companion_heartbeat());
    loop {
        tokio::select! {
            biased;
            _ = &mut stopped => {
                while let Ok(item) = queue.try_recv() {
                    sender.send_item(identity, item);
                }
                break;
            }
            Some(answer) = answers.recv() => {
                if let Some(reply) = desk.answer(answer, Instant::now()) {
                    sender.send_reply(identity, reply);
                }
            }
            received = socket.recv_from(&mut buffer) => match received {
                Ok((length, from)) => {
                    for reply in desk.datagram(&buffer[..length], from, Instant::now()) {
                        sender.send_reply(identity, reply);
                    }
                }
                Err(_) => desk.counts.receive_errors += 1,
            },
            item = queue.recv() => match item {
                Some(item) => sender.send_item(identity, item),
                None => break,
            },
            _ = heartbeat.tick() => sender.send(identity, &codec::companion_heartbeat()),
            _ = values.tick() => {
                let status = setup.control.status();
                let time_boot_ms = setup.clock.boot_ms(Instant::now());
                let current = mission_current(&status, setup.legs);
                for message in named_values(&status, &setup.vehicles, time_boot_ms).iter().chain(&current) {
                    sender.send(identity, message);
                }
            }
        }
    }
    GcsCounts { commands: desk.counts, ..sender.counts }
}

/// MISSION_CURRENT once the mission has started: `seq` the leg flown (from 0, as `legs[k]`;
/// 0 for a mission of one leg), `total` the mission's `legs`, `mission_state` ACTIVE, PAUSED
/// while the mission clock is stopped, COMPLETE once the mission and its hold are over.
fn mission_current(status: &LoopStatus, legs: u16) -> Option<MavMessage> {
    status.mission_t_s?;
    let mission_state = if status.complete {
        MissionState::MISSION_STATE_COMPLETE
    } else if status.paused {
        MissionState::MISSION_STATE_PAUSED
    } else {
        MissionState::MISSION_STATE_ACTIVE
    };
    let seq = status.leg.map_or(0, |k| u16::try_from(k).unwrap_or(u16::MAX));
    Some(MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA { seq, total: legs, mission_state, ..Default::default() }))
}

/// NAMED_VALUE_FLOAT `shape_err` (m, while a leg's shape is to be held), `leg` (the leg flown,
/// from 0, for a mission of several) and `s_abs_N` for every vehicle with a command
/// (`vehicles`: their ids in mission order), from the loop's `status`.
fn named_values(status: &LoopStatus, vehicles: &[u8], time_boot_ms: u32) -> Vec<MavMessage> {
    let shape = status.shape_error_m.map(|e| named_value(time_boot_ms, "shape_err", e as f32));
    let leg = status.leg.map(|k| named_value(time_boot_ms, "leg", k as f32));
    let sliding = vehicles
        .iter()
        .zip(&status.sliding_abs)
        .filter_map(|(id, s)| s.map(|s| named_value(time_boot_ms, &format!("s_abs_{id}"), s as f32)));
    shape.into_iter().chain(leg).chain(sliding).collect()
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::common::MavSeverity;

    use super::*;

    fn names(messages: &[MavMessage]) -> Vec<String> {
        messages
            .iter()
            .filter_map(|m| match m {
                MavMessage::NAMED_VALUE_FLOAT(d) => {
                    Some(format!("{}={}", d.name.to_str().unwrap().trim_end_matches('\0'), d.value))
                }
                _ => None,
            })
            .collect()
    }

    #[tokio::test]
    async fn every_ground_station_gets_the_heartbeat_the_lines_and_the_values() {
        let control = ControlShared::new();
        let listeners: Vec<std::net::UdpSocket> =
            (0..2).map(|_| std::net::UdpSocket::bind("127.0.0.1:0").unwrap()).collect();
        let setup = GcsSetup {
            targets: listeners.iter().map(|l| l.local_addr().unwrap()).collect(),
            rate_hz: 20.0,
            identity: Identity { system_id: 245, component_id: 191 },
            vehicles: vec![5, 6],
            clock: CompanionClock::start(),
            control: control.clone(),
            legs: 1,
            port: None,
            signing: None,
            require_signed: false,
        };
        let status =
            LoopStatus { shape_error_m: Some(0.25), sliding_abs: vec![Some(1.5), None], ..LoopStatus::default() };
        assert_eq!(names(&named_values(&status, &setup.vehicles, 0)), ["shape_err=0.25", "s_abs_5=1.5"]);
        assert!(named_values(&LoopStatus::default(), &setup.vehicles, 0).is_empty());
        let third_leg = LoopStatus { leg: Some(2), ..status.clone() };
        assert_eq!(names(&named_values(&third_leg, &setup.vehicles, 0)), ["shape_err=0.25", "leg=2", "s_abs_5=1.5"]);
        let forwarder = GcsForwarder::start(setup).unwrap();
        forwarder.tap.text(MavSeverity::MAV_SEVERITY_INFO, "mission started");
        let counts = forwarder.finish().await;
        for listener in &listeners {
            listener.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            let mut seen = Vec::new();
            let mut buffer = [0u8; 512];
            while seen.len() < 2 {
                let (n, _) = listener.recv_from(&mut buffer).unwrap();
                codec::decode_datagram(&buffer[..n], |frame| {
                    assert_eq!((frame.header.system_id, frame.header.component_id), (245, 191));
                    match frame.message {
                        Ok(MavMessage::HEARTBEAT(_)) => seen.push("heartbeat".to_owned()),
                        Ok(MavMessage::STATUSTEXT(d)) => {
                            seen.push(d.text.to_str().unwrap().trim_end_matches('\0').to_owned())
                        }
                        _ => {}
                    }
                });
            }
            assert!(seen.contains(&"heartbeat".to_owned()) && seen.contains(&"mission started".to_owned()), "{seen:?}");
        }
        assert!(counts.datagrams_sent >= 4, "{counts:?}");
        assert_eq!(counts.send_errors, 0);
    }
}
