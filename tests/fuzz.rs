//! Seeded fuzzing of both sides' decoders: the companion's link (a real UDP socket, each
//! datagram read on this thread with `poll_receive`, through identity checks, the innovation
//! gate, telemetry, ACKs and TIMESYNC) and the SITL's endpoint (its decoder and every handler),
//! fed the same inputs: valid frames of the messages either side handles with random payloads
//! and a correct checksum (so the payload parsers see NaN, infinities and enum values out of
//! range), bit flips, truncations, concatenations, MAVLink 1 frames, the signed flag with a
//! random signature, and garbage. Nothing may panic, and the counters add up.
//!
//! 10⁵ inputs by default (a few seconds); `FUZZ_INPUTS=1000000 cargo test --release --test
//! fuzz -- --ignored` runs 10⁶.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;

use formation::link::codec::Identity;
use formation::link::{CompanionClock, LinkConfig, TelemetrySignal, VehicleLink};
use formation_sitl::airframe::ROTOR_COUNT;
use formation_sitl::autopilot::AutopilotConfig;
use formation_sitl::endpoint::{Endpoint, EndpointConfig, VehicleView};
use formation_sitl::geodesy::GeodeticOrigin;
use formation_sitl::plant::RigidBodyState;
use formation_sitl::rng::SplitMix64;
use formation_sitl::telemetry::TelemetryConfig;
use formation_sitl::vehicle::{ActuatorModel, VehicleModel};
use mavlink::dialects::common::MavMessage;
use mavlink::Message;
use nalgebra::{UnitQuaternion, Vector3};

/// The messages either side handles (and a few it does not), by id.
const IDS: [u32; 24] = [0, 1, 2, 4, 20, 21, 22, 23, 31, 32, 33, 39, 40, 43, 44, 45, 76, 77, 82, 83, 84, 85, 111, 331];

/// A MAVLink 2 frame of message `id` from `system`/`component` with `payload` and the right
/// checksum (the message's CRC_EXTRA), so it reaches the payload parser.
fn frame(rng: &mut SplitMix64, id: u32, system: u8, component: u8, payload: &[u8]) -> Vec<u8> {
    let mut bytes = vec![0xFD, payload.len() as u8, 0, 0, rng.next_u64() as u8, system, component];
    bytes.extend_from_slice(&id.to_le_bytes()[..3]);
    bytes.extend_from_slice(payload);
    let crc = mavlink::calculate_crc(&bytes[1..], MavMessage::extra_crc(id));
    bytes.extend_from_slice(&crc.to_le_bytes());
    bytes
}

/// A MAVLink 1 frame likewise (ids below 256).
fn frame_v1(rng: &mut SplitMix64, id: u8, payload: &[u8]) -> Vec<u8> {
    let mut bytes = vec![0xFE, payload.len() as u8, rng.next_u64() as u8, 1, 1, id];
    bytes.extend_from_slice(payload);
    let crc = mavlink::calculate_crc(&bytes[1..], MavMessage::extra_crc(u32::from(id)));
    bytes.extend_from_slice(&crc.to_le_bytes());
    bytes
}

/// Payload bytes with the float patterns parsers must survive.
fn payload(rng: &mut SplitMix64) -> Vec<u8> {
    let length = (rng.next_u64() % 256) as usize;
    let mut bytes: Vec<u8> = (0..length).map(|_| rng.next_u64() as u8).collect();
    let specials = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MAX, 1e30, -0.0, 1.0];
    for chunk in bytes.chunks_mut(4).filter(|c| c.len() == 4) {
        if rng.next_f64() < 0.2 {
            let special = specials[(rng.next_u64() % specials.len() as u64) as usize];
            chunk.copy_from_slice(&special.to_le_bytes());
        }
    }
    bytes
}

/// One fuzz input: a datagram of one of the kinds in the module's doc.
fn datagram(rng: &mut SplitMix64, system: u8) -> Vec<u8> {
    let id = IDS[(rng.next_u64() % IDS.len() as u64) as usize];
    let component = if rng.next_f64() < 0.8 { 1 } else { (rng.next_u64() % 256) as u8 };
    let sender = if rng.next_f64() < 0.9 { system } else { (rng.next_u64() % 256) as u8 };
    let mut bytes = match rng.next_u64() % 8 {
        0 => (0..rng.next_u64() % 300).map(|_| rng.next_u64() as u8).collect(),
        1 => {
            let p = payload(rng);
            frame_v1(rng, id as u8, &p)
        }
        2 => {
            // Several frames in one datagram.
            let mut bytes = Vec::new();
            for _ in 0..1 + rng.next_u64() % 4 {
                let id = IDS[(rng.next_u64() % IDS.len() as u64) as usize];
                let p = payload(rng);
                bytes.extend(frame(rng, id, sender, component, &p));
            }
            bytes
        }
        3 => {
            // The signed flag and 13 random signature bytes.
            let p = payload(rng);
            let mut bytes = frame(rng, id, sender, component, &p);
            bytes[2] = 0x01;
            bytes.extend((0..13).map(|_| rng.next_u64() as u8));
            bytes
        }
        _ => {
            let p = payload(rng);
            frame(rng, id, sender, component, &p)
        }
    };
    // Bit flips or a truncation on a third of them.
    match rng.next_u64() % 6 {
        0 if !bytes.is_empty() => {
            for _ in 0..1 + rng.next_u64() % 8 {
                let at = (rng.next_u64() % bytes.len() as u64) as usize;
                bytes[at] ^= 1 << (rng.next_u64() % 8);
            }
        }
        1 => bytes.truncate((rng.next_u64() % (bytes.len() as u64 + 1)) as usize),
        _ => {}
    }
    bytes
}

fn inputs() -> usize {
    std::env::var("FUZZ_INPUTS").ok().and_then(|n| n.parse().ok()).unwrap_or(100_000)
}

/// The SITL's endpoint fed `n` inputs: no panic; every datagram counted; every frame decoded
/// counted; every drop counted once.
fn fuzz_the_vehicle(n: usize, seed: u64) {
    let config = EndpointConfig {
        system_id: 1,
        configured_peer: None,
        telemetry: TelemetryConfig::default(),
        autopilot: AutopilotConfig::default(),
        model: VehicleModel::reference(ActuatorModel::Rotors),
        origin: GeodeticOrigin::default(),
        unix_time_at_boot_us: None,
    };
    let body = RigidBodyState::at_rest(Vector3::new(0.0, 0.0, 5.0), UnitQuaternion::identity());
    let mut endpoint = Endpoint::new(config, body);
    let from: SocketAddr = "127.0.0.1:9".parse().unwrap();
    let failed = [false; ROTOR_COUNT];
    let (mut rng, mut out) = (SplitMix64::new(seed), Vec::new());
    let (mut frames, mut drops) = (0u64, 0u64);
    for k in 0..n {
        let bytes = datagram(&mut rng, 1);
        let decoded = formation_sitl::codec::decode_datagram(&bytes);
        frames += decoded.frames.len() as u64;
        drops += decoded.drops.len() as u64;
        let view = VehicleView { time_us: k as u64 * 1000, body: &body, landed: false, rotor_failed: &failed };
        endpoint.handle_datagram(from, &decoded, &view, &mut out);
        out.clear();
    }
    let counters = endpoint.counters();
    assert_eq!(counters.datagrams, n as u64);
    assert_eq!(counters.frames, frames, "every decoded frame counted");
    // Frames refused after decoding (wrong target, bad setpoint, bad payload) add to the drops.
    assert!(counters.total() >= drops, "{} dropped for {drops} decoder drops", counters.total());
    assert!(frames > n as u64 / 4 && drops > n as u64 / 4, "{frames} frames, {drops} drops: the mix reaches both");
}

/// The companion's link fed `n` inputs over a real socket from the vehicle's address: no panic;
/// every datagram counted; frames counted as the decoder sees them.
fn fuzz_the_companion(n: usize, seed: u64) {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let _entered = runtime.enter();
    let vehicle = UdpSocket::bind("127.0.0.1:0").unwrap();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let config =
        LinkConfig::new(1, Identity { system_id: 245, component_id: 191 }, Some(vehicle.local_addr().unwrap()));
    let link = VehicleLink::start(socket, config, CompanionClock::start(), None, Arc::new(TelemetrySignal::default()))
        .unwrap();
    let mut buffer = vec![0u8; formation::link::DATAGRAM_MAX];
    let (mut rng, mut frames, mut handled) = (SplitMix64::new(seed), 0u64, 0u64);
    for _ in 0..n {
        let bytes = datagram(&mut rng, 1);
        frames += formation::link::codec::decode_datagram(&bytes, |_| {}) as u64;
        vehicle.send_to(&bytes, link.local_address()).unwrap();
        // Read on this thread (the runtime's receive task never runs: nothing here awaits).
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
        let mut got = 0;
        while got == 0 {
            got = link.poll_receive(&mut buffer);
            assert!(std::time::Instant::now() < deadline, "a datagram did not arrive");
        }
        handled += got as u64;
    }
    let counters = link.state().counters;
    assert_eq!((handled, counters.datagrams_in), (n as u64, n as u64));
    assert_eq!(counters.frames_in, frames, "every decoded frame counted");
    let refused = counters.undecodable_frames + counters.rejected_telemetry + counters.gate_rejections;
    assert!(refused > 0 && refused <= frames, "{refused} refused of {frames}");
}

#[test]
fn the_vehicles_decoder_survives_fuzzing_and_counts_every_datagram() {
    fuzz_the_vehicle(inputs(), 0x5EED);
}

#[test]
fn the_companions_link_survives_fuzzing_and_counts_every_datagram() {
    fuzz_the_companion(inputs(), 0xC0FFEE);
}

#[test]
#[ignore = "10⁶ inputs each: FUZZ_INPUTS=1000000 cargo test --release --test fuzz -- --ignored"]
fn a_million_inputs_each() {
    let n = inputs().max(1_000_000);
    fuzz_the_vehicle(n, 1);
    fuzz_the_companion(n, 2);
}
