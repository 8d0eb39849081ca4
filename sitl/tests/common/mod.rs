//! Test-local helpers for the SITL's UDP tests: the paper-like vehicle, a world on ephemeral
//! ports, and a minimal MAVLink client written directly on the `mavlink` crate (not the
//! companion's code: these tests check the vehicle against the wire contract alone).
//! Every wait is bounded and ends on a condition.

#![allow(dead_code)]

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use formation_sitl::vehicle::{ActuatorModel, VehicleModel};
use formation_sitl::world::{VehicleConfig, WorldConfig, WorldHandle};
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavCmd, MavFrame, MavMessage, MavResult, PositionTargetTypemask, HEARTBEAT_DATA,
    SET_ATTITUDE_TARGET_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkReader};
use nalgebra::{UnitQuaternion, Vector3};
use tokio::net::UdpSocket;
use tokio::sync::mpsc;

/// The client's identity: a companion computer (PROTOCOL.md).
pub const CLIENT_SYSTEM: u8 = 245;
/// Onboard computer component.
pub const CLIENT_COMPONENT: u8 = 191;

/// The vehicle of config/paper.toml (`VehicleModel::reference`).
pub fn model() -> VehicleModel {
    VehicleModel::reference(ActuatorModel::Rotors)
}

/// `n` vehicles on the ground 3 m apart, ephemeral ports, no configured peer.
pub fn config(n: u8) -> WorldConfig {
    let vehicles = (1..=n)
        .map(|id| VehicleConfig {
            system_id: id,
            model: model(),
            initial_position_m: Vector3::new(3.0 * f64::from(id - 1), 0.0, 0.0),
            initial_attitude: UnitQuaternion::identity(),
            bind: "127.0.0.1:0".parse().expect("address"),
            peer: None,
        })
        .collect();
    WorldConfig::new(vehicles)
}

/// A received message with its raw datagram.
#[derive(Debug, Clone)]
pub struct Received {
    /// Header of the frame.
    pub header: MavHeader,
    /// The message.
    pub message: MavMessage,
    /// First byte of the frame (0xFD for MAVLink 2).
    pub magic: u8,
}

/// A minimal MAVLink client on one UDP socket, talking to one vehicle.
pub struct Client {
    pub socket: Arc<UdpSocket>,
    pub vehicle: SocketAddr,
    pub target_system: u8,
    incoming: mpsc::UnboundedReceiver<Received>,
    raw: mpsc::UnboundedReceiver<Vec<u8>>,
    sequence: u8,
}

impl Client {
    /// [`Client::connect`], then a heartbeat so the vehicle learns this peer, and its first
    /// heartbeat back (within 3 s).
    pub async fn greeted(vehicle: SocketAddr, target_system: u8) -> Client {
        let mut client = Client::connect(vehicle, target_system).await;
        client.heartbeat().await;
        client.wait_heartbeat(Duration::from_secs(3)).await.expect("a heartbeat from the vehicle");
        client
    }

    /// Binds an ephemeral port and starts receiving.
    pub async fn connect(vehicle: SocketAddr, target_system: u8) -> Client {
        let socket = Arc::new(UdpSocket::bind("127.0.0.1:0").await.expect("bind client"));
        let (tx, incoming) = mpsc::unbounded_channel();
        let (raw_tx, raw) = mpsc::unbounded_channel();
        let rx_socket = socket.clone();
        tokio::spawn(async move {
            let mut buffer = vec![0u8; 65_536];
            loop {
                let Ok((n, _)) = rx_socket.recv_from(&mut buffer).await else {
                    continue;
                };
                let bytes = buffer[..n].to_vec();
                let magic = bytes.first().copied().unwrap_or(0);
                let _ = raw_tx.send(bytes.clone());
                let mut reader = MavlinkReader::with_capacity(0, &bytes[..]);
                loop {
                    match reader.read_any_message::<MavMessage>() {
                        Ok((header, message)) => {
                            if tx.send(Received { header, message, magic }).is_err() {
                                return;
                            }
                        }
                        Err(mavlink::error::MessageReadError::Io(_)) => break,
                        Err(_) => continue,
                    }
                }
            }
        });
        Client { socket, vehicle, target_system, incoming, raw, sequence: 0 }
    }

    /// Sends one message as MAVLink 2.
    pub async fn send(&mut self, message: &MavMessage) {
        let mut raw = MAVLinkV2MessageRaw::new();
        let header =
            MavHeader { system_id: u32::from(CLIENT_SYSTEM), component_id: CLIENT_COMPONENT, sequence: self.sequence };
        self.sequence = self.sequence.wrapping_add(1);
        raw.serialize_message(header, message);
        self.send_bytes(raw.raw_bytes()).await;
    }

    /// Sends one message as MAVLink 2 to another vehicle than the client's own.
    pub async fn send_to(&mut self, vehicle: SocketAddr, message: &MavMessage) {
        let mut raw = MAVLinkV2MessageRaw::new();
        let header =
            MavHeader { system_id: u32::from(CLIENT_SYSTEM), component_id: CLIENT_COMPONENT, sequence: self.sequence };
        self.sequence = self.sequence.wrapping_add(1);
        raw.serialize_message(header, message);
        self.socket.send_to(raw.raw_bytes(), vehicle).await.expect("send");
    }

    /// Sends raw bytes.
    pub async fn send_bytes(&self, bytes: &[u8]) {
        self.socket.send_to(bytes, self.vehicle).await.expect("send");
    }

    /// A GCS-like heartbeat, so the vehicle learns this peer.
    pub async fn heartbeat(&mut self) {
        self.send(&companion_heartbeat()).await;
    }

    /// Waits up to `timeout` for a message matching `predicate`, discarding the others.
    pub async fn wait_for<T>(
        &mut self,
        timeout: Duration,
        mut predicate: impl FnMut(&Received) -> Option<T>,
    ) -> Option<T> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.checked_duration_since(Instant::now())?;
            match tokio::time::timeout(left, self.incoming.recv()).await {
                Ok(Some(received)) => {
                    if let Some(value) = predicate(&received) {
                        return Some(value);
                    }
                }
                _ => return None,
            }
        }
    }

    /// Waits up to `timeout` for a raw datagram matching `predicate`.
    pub async fn wait_for_raw(&mut self, timeout: Duration, mut predicate: impl FnMut(&[u8]) -> bool) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            let Some(left) = deadline.checked_duration_since(Instant::now()) else {
                return false;
            };
            match tokio::time::timeout(left, self.raw.recv()).await {
                Ok(Some(bytes)) if predicate(&bytes) => return true,
                Ok(Some(_)) => {}
                _ => return false,
            }
        }
    }

    /// Forgets everything received so far.
    pub fn clear(&mut self) {
        while self.incoming.try_recv().is_ok() {}
        while self.raw.try_recv().is_ok() {}
    }

    /// A COMMAND_LONG to the vehicle's autopilot.
    pub fn command(&self, command: MavCmd, params: [f32; 7], confirmation: u8) -> MavMessage {
        command_long(self.target_system, command, params, confirmation)
    }

    /// Sends a command and waits (≤ 0.5 s, PROTOCOL.md) for its ACK.
    pub async fn command_ack(&mut self, command: MavCmd, params: [f32; 7]) -> Option<MavResult> {
        let message = self.command(command, params, 0);
        self.send(&message).await;
        self.wait_ack(command).await
    }

    /// Waits ≤ 0.5 s for the ACK of `command`, which must be addressed to this client.
    pub async fn wait_ack(&mut self, command: MavCmd) -> Option<MavResult> {
        self.wait_for(Duration::from_millis(500), |r| match &r.message {
            MavMessage::COMMAND_ACK(a) if a.command == command => {
                assert_eq!(
                    (a.target_system, a.target_component),
                    (CLIENT_SYSTEM, CLIENT_COMPONENT),
                    "ACK to the requester"
                );
                Some(a.result)
            }
            _ => None,
        })
        .await
    }

    /// Waits up to `timeout` for the next STATUSTEXT's text (one chunk).
    pub async fn wait_status_text(&mut self, timeout: Duration) -> Option<String> {
        self.wait_for(timeout, |r| match &r.message {
            MavMessage::STATUSTEXT(t) => t.text.to_str().ok().map(str::to_owned),
            _ => None,
        })
        .await
    }

    /// Waits for the next heartbeat from the vehicle's autopilot.
    pub async fn wait_heartbeat(&mut self, timeout: Duration) -> Option<HEARTBEAT_DATA> {
        let system = self.target_system;
        self.wait_for(timeout, |r| match &r.message {
            MavMessage::HEARTBEAT(h) if r.header.system_id == u32::from(system) && r.header.component_id == 1 => {
                Some(h.clone())
            }
            _ => None,
        })
        .await
    }
}

/// NaN: an unused command parameter, as MAVSDK sends it.
pub const NAN: f32 = f32::NAN;

/// ARM (param1 = 1).
pub const ARM: [f32; 7] = [1.0, NAN, NAN, NAN, NAN, NAN, NAN];
/// DISARM.
pub const DISARM: [f32; 7] = [0.0, NAN, NAN, NAN, NAN, NAN, NAN];
/// DO_SET_MODE Offboard, base mode 129 as MAVSDK sends when armed.
pub const OFFBOARD: [f32; 7] = [129.0, 6.0, 0.0, NAN, NAN, NAN, NAN];
/// DO_SET_MODE Hold (AUTO.LOITER).
pub const HOLD: [f32; 7] = [1.0, 4.0, 3.0, NAN, NAN, NAN, NAN];
/// DO_SET_MODE Land.
pub const LAND: [f32; 7] = [1.0, 4.0, 6.0, NAN, NAN, NAN, NAN];

/// PX4 custom modes in the heartbeat.
pub const CUSTOM_MODE_OFFBOARD: u32 = 0x0006_0000;
/// Hold.
pub const CUSTOM_MODE_HOLD: u32 = 0x0304_0000;

/// The heartbeat of a companion computer (PROTOCOL.md: onboard controller, no autopilot).
pub fn companion_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: mavlink::dialects::common::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: mavlink::dialects::common::MavModeFlag::empty(),
        system_status: mavlink::dialects::common::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// A COMMAND_LONG to the autopilot (component 1) of `target_system`.
pub use formation_sitl::codec::command_long;

/// A position-only setpoint (type_mask 3576) in NED.
pub fn position_setpoint(target_system: u8, time_boot_ms: u32, ned_m: [f32; 3]) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x: ned_m[0],
        y: ned_m[1],
        z: ned_m[2],
        vx: NAN,
        vy: NAN,
        vz: NAN,
        afx: NAN,
        afy: NAN,
        afz: NAN,
        yaw: NAN,
        yaw_rate: NAN,
        type_mask: PositionTargetTypemask::from_bits_retain(3576),
        target_system,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// An attitude-only setpoint (type_mask 71), quaternion body FRD → NED `(w, x, y, z)`.
pub fn attitude_setpoint(target_system: u8, time_boot_ms: u32, q: [f32; 4]) -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q,
        body_roll_rate: NAN,
        body_pitch_rate: NAN,
        body_yaw_rate: NAN,
        thrust: NAN,
        target_system,
        target_component: 1,
        type_mask: AttitudeTargetTypemask::from_bits_retain(71),
        thrust_body: [0.0; 3],
    })
}

/// Streams a position setpoint every 50 ms (MAVSDK's 20 Hz) until the returned sender is
/// dropped or sent a new target; returns the sender of new targets.
pub fn stream_positions(
    client_socket: Arc<UdpSocket>,
    vehicle: SocketAddr,
    target_system: u8,
    first: [f32; 3],
) -> tokio::sync::watch::Sender<Option<[f32; 3]>> {
    let (tx, mut rx) = tokio::sync::watch::channel(Some(first));
    tokio::spawn(async move {
        let start = Instant::now();
        let mut sequence = 0u8;
        let mut interval = tokio::time::interval(Duration::from_millis(50));
        loop {
            tokio::select! {
                _ = interval.tick() => {}
                changed = rx.changed() => if changed.is_err() { return },
            }
            let Some(target) = *rx.borrow() else { return };
            let message = position_setpoint(target_system, start.elapsed().as_millis() as u32, target);
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.serialize_message(
                MavHeader { system_id: u32::from(CLIENT_SYSTEM), component_id: CLIENT_COMPONENT, sequence },
                &message,
            );
            sequence = sequence.wrapping_add(1);
            let _ = client_socket.send_to(raw.raw_bytes(), vehicle).await;
        }
    });
    tx
}

/// The sender of a position stream (see [`stream_positions`]).
pub type PositionStream = tokio::sync::watch::Sender<Option<[f32; 3]>>;

/// ODOMETRY at 1 kHz, a 20 Hz stream of the spawn point (vehicle at the origin), armed, and
/// Offboard once the stream is old enough (asked every 50 ms, at most 40 times); returns the
/// stream.
pub async fn fly_offboard_from_the_origin(client: &mut Client) -> PositionStream {
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [331.0, 1000.0, NAN, NAN, NAN, NAN, NAN]).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let stream = stream_positions(client.socket.clone(), client.vehicle, client.target_system, [0.0, 0.0, 0.0]);
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    for _ in 0..40 {
        if client.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, OFFBOARD).await == Some(MavResult::MAV_RESULT_ACCEPTED) {
            return stream;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("Offboard was never accepted");
}

/// Waits up to `timeout` for a snapshot condition on vehicle `index`, polling every 2 ms.
pub async fn wait_snapshot(
    world: &WorldHandle,
    index: usize,
    timeout: Duration,
    mut condition: impl FnMut(&formation_sitl::world::VehicleSnapshot) -> bool,
) -> Option<formation_sitl::world::VehicleSnapshot> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(snapshot) = world.snapshot().get(index) {
            if condition(snapshot) {
                return Some(snapshot.clone());
            }
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    None
}
