//! MAVLink 2 signing on the vehicle over real UDP: a vehicle with a key answers only frames
//! signed with it, in order, and counts the rest by reason; what it sends verifies with the
//! key; SETUP_SIGNING gives a vehicle its key, and is refused while armed. The client signs
//! on its own, directly on the `mavlink` crate (the wire contract, not the vehicle's code).

mod common;

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use common::*;
use formation_sitl::codec::DropReason;
use formation_sitl::world::{start, WorldHandle};
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, SETUP_SIGNING_DATA};
use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader};

const KEY: [u8; 32] = [0x3c; 32];
const SECOND: Duration = Duration::from_secs(1);

/// Signing time now (10 µs units since 2015-01-01).
fn signing_now() -> u64 {
    let unix_us = SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_micros() as u64;
    (unix_us - 1_420_070_400_000_000) / 10
}

/// `message` from the client as a signed frame: link id 7, timestamp `stamp`, key `key`.
fn signed(message: &MavMessage, sequence: u8, key: &[u8; 32], stamp: u64) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    let header = MavHeader { system_id: u32::from(CLIENT_SYSTEM), component_id: CLIENT_COMPONENT, sequence };
    raw.serialize_message_for_signing(header, message);
    *raw.signature_link_id_mut() = 7;
    raw.signature_timestamp_bytes_mut().copy_from_slice(&stamp.to_le_bytes()[..6]);
    let mut signature = [0u8; 6];
    raw.calculate_signature(key, &mut signature);
    raw.signature_value_mut().copy_from_slice(&signature);
    raw.raw_bytes().to_vec()
}

/// True when `frame` (one whole MAVLink 2 frame) is signed with `key`.
fn signed_with(frame: &[u8], key: &[u8; 32]) -> bool {
    if frame.len() < 12 || frame[0] != 0xFD || frame[2] & 1 == 0 || frame.len() > 280 {
        return false;
    }
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.as_mut_slice()[..frame.len()].copy_from_slice(frame);
    let mut signature = [0u8; 6];
    raw.calculate_signature(key, &mut signature);
    signature == raw.signature_value()
}

async fn counters_reach(world: &WorldHandle, reason: DropReason, count: u64) -> u64 {
    wait_snapshot(world, 0, 2 * SECOND, |s| s.counters.get(reason) >= count).await.map_or(0, |s| s.counters.get(reason))
}

#[tokio::test]
async fn a_signing_vehicle_answers_only_fresh_frames_signed_with_its_key() {
    let mut config = config(1);
    config.signing_keys.insert(1, KEY);
    let world = start(config).await.expect("world starts");
    let mut client = Client::connect(world.addresses[0], 1).await;
    let arm = client.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM, 0);

    // Unsigned: no answer, counted; nor does the unsigned heartbeat make the client a peer.
    client.heartbeat().await;
    client.send(&arm).await;
    assert_eq!(client.wait_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM).await, None);
    assert_eq!(counters_reach(&world, DropReason::Unsigned, 2).await, 2);
    // MAVLink 1 cannot be signed; another key is a bad signature; a minute-old capture is
    // outside the window.
    let mut v1 = MAVLinkV1MessageRaw::new();
    v1.serialize_message(MavHeader { system_id: 245, component_id: 191, sequence: 9 }, &arm);
    client.send_bytes(v1.raw_bytes()).await;
    client.send_bytes(&signed(&arm, 1, &[0x11; 32], signing_now())).await;
    client.send_bytes(&signed(&arm, 2, &KEY, signing_now() - 6_100_000)).await;
    assert_eq!(counters_reach(&world, DropReason::Mavlink1, 1).await, 1);
    assert_eq!(counters_reach(&world, DropReason::BadSignature, 1).await, 1);
    assert_eq!(counters_reach(&world, DropReason::OutsideWindow, 1).await, 1);
    assert_eq!(client.wait_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM).await, None, "none was answered");

    // Signed with the key: answered, signed with it.
    let genuine = signed(&arm, 3, &KEY, signing_now());
    client.clear();
    client.send_bytes(&genuine).await;
    assert_eq!(client.wait_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM).await, Some(MavResult::MAV_RESULT_ACCEPTED));
    assert!(client.wait_for_raw(SECOND, |d| signed_with(d, &KEY)).await, "the vehicle signs with the key");
    // Its replay: dropped.
    client.send_bytes(&genuine).await;
    assert_eq!(counters_reach(&world, DropReason::Replayed, 1).await, 1);
    let snapshot = wait_snapshot(&world, 0, SECOND, |s| s.armed).await.expect("armed by the signed command");
    assert_eq!(snapshot.counters.get(DropReason::Unsigned), 2, "{}", snapshot.counters);
}

#[tokio::test]
async fn setup_signing_gives_a_disarmed_vehicle_its_key_and_is_refused_armed() {
    let world = start(config(2)).await.expect("world starts");
    let setup = |target_system| {
        MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
            initial_timestamp: signing_now(),
            target_system,
            target_component: 1,
            secret_key: KEY,
        })
    };

    // Vehicle 2, armed: refused, and it still answers unsigned commands.
    let mut armed = Client::greeted(world.addresses[1], 2).await;
    let result = armed.command_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM).await;
    assert_eq!(result, Some(MavResult::MAV_RESULT_ACCEPTED));
    armed.clear();
    armed.send(&setup(2)).await;
    let text = armed.wait_status_text(2 * SECOND).await.expect("a STATUSTEXT");
    assert_eq!(text, "SETUP_SIGNING refused: disarm first");
    let result = armed.command_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, DISARM).await;
    assert_eq!(result, Some(MavResult::MAV_RESULT_ACCEPTED), "still unsigned");

    // Vehicle 1, disarmed: the key is set, confirmed by a STATUSTEXT signed with it; from
    // then on unsigned commands go unanswered and signed ones are answered.
    let mut client = Client::greeted(world.addresses[0], 1).await;
    client.clear();
    client.send(&setup(1)).await;
    let text = client.wait_status_text(2 * SECOND).await.expect("a STATUSTEXT");
    assert!(text.contains("Signing key set"), "{text}");
    assert!(client.wait_for_raw(SECOND, |d| signed_with(d, &KEY)).await, "signed with the new key");
    client.clear();
    assert_eq!(client.command_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM).await, None);
    assert_eq!(counters_reach(&world, DropReason::Unsigned, 1).await, 1);
    let arm = client.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM, 0);
    client.send_bytes(&signed(&arm, 1, &KEY, signing_now())).await;
    assert_eq!(client.wait_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM).await, Some(MavResult::MAV_RESULT_ACCEPTED));

    // Armed, a signed SETUP_SIGNING that would clear the key is refused too.
    let clear = MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
        initial_timestamp: 0,
        target_system: 1,
        target_component: 1,
        secret_key: [0; 32],
    });
    client.clear();
    client.send_bytes(&signed(&clear, 2, &KEY, signing_now())).await;
    let text = client.wait_status_text(2 * SECOND).await.expect("a STATUSTEXT");
    assert!(text.contains("refused"), "{text}");
    // Snapshots are published every 10 ms of simulated time: wait for one after the arming.
    let snapshot = wait_snapshot(&world, 0, SECOND, |s| s.armed).await.expect("still armed");
    assert_eq!(snapshot.counters.get(DropReason::Unsigned), 1, "{}", snapshot.counters);
}

#[test]
fn a_key_for_no_vehicle_is_refused() {
    let mut config = config(2);
    config.signing_keys.insert(9, KEY);
    let error = formation_sitl::world::start_blocking(config).unwrap_err();
    assert!(error.to_string().contains("system id 9"), "{error}");
}
