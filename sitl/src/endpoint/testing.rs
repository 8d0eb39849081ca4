//! Helpers of the endpoint's unit tests: an endpoint of the reference vehicle, delivery of a
//! message as a client sends it, and the decoded answers.

use std::net::SocketAddr;

use mavlink::dialects::common::MavMessage;
use nalgebra::{UnitQuaternion, Vector3};

use super::{Endpoint, EndpointConfig, Outbound, VehicleView};
use crate::airframe::ROTOR_COUNT;
use crate::autopilot::AutopilotConfig;
use crate::codec::{self, Frame};
use crate::geodesy::GeodeticOrigin;
use crate::plant::RigidBodyState;
use crate::telemetry::TelemetryConfig;
use crate::vehicle::{ActuatorModel, VehicleModel};

/// The client's address.
pub const CLIENT: &str = "127.0.0.1:9";

/// Vehicle 1, the reference vehicle, with these telemetry rates and the client as its peer.
pub fn endpoint(telemetry: TelemetryConfig, home: RigidBodyState) -> Endpoint {
    let config = EndpointConfig {
        system_id: 1,
        configured_peer: Some(client()),
        telemetry,
        autopilot: AutopilotConfig::default(),
        model: VehicleModel::reference(ActuatorModel::Rotors),
        origin: GeodeticOrigin::default(),
        unix_time_at_boot_us: None,
    };
    Endpoint::new(config, home)
}

/// Vehicle 1 as [`endpoint`], on the `px4` firmware.
pub fn px4_endpoint(telemetry: TelemetryConfig, home: RigidBodyState) -> Endpoint {
    let mut config = endpoint(telemetry, home).config;
    config.autopilot.firmware = crate::px4::Firmware::Px4;
    Endpoint::new(config, home)
}

/// The client's socket address.
pub fn client() -> SocketAddr {
    CLIENT.parse().expect("address")
}

/// At rest, level, at `position_m` (ENU).
pub fn at_rest(position_m: Vector3<f64>) -> RigidBodyState {
    RigidBodyState::at_rest(position_m, UnitQuaternion::identity())
}

/// Delivers `message` from the companion (245/191) at `time_us` to a vehicle at `body`.
pub fn deliver(ep: &mut Endpoint, time_us: u64, body: &RigidBodyState, message: &MavMessage, out: &mut Vec<Outbound>) {
    let failed = [false; ROTOR_COUNT];
    let view = VehicleView { time_us, body, landed: body.position_m.z <= 0.0, rotor_failed: &failed };
    let datagram = codec::decode_datagram(codec::encode(message, 245, 191, 0).raw_bytes());
    ep.handle_datagram(client(), &datagram, &view, out);
}

/// Every message in `out`, decoded as a client would.
pub fn decoded(out: &[Outbound]) -> Vec<MavMessage> {
    out.iter()
        .flat_map(|o| codec::decode_datagram(o.frame.raw_bytes()).frames)
        .filter_map(|f| match f {
            Frame::Message { message, .. } => Some(*message),
            Frame::UnknownCommand { .. } => None,
        })
        .collect()
}

/// The texts of the STATUSTEXTs in `out`, one per chunk.
pub fn texts(out: &[Outbound]) -> Vec<String> {
    decoded(out)
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap_or("").to_owned()),
            _ => None,
        })
        .collect()
}
