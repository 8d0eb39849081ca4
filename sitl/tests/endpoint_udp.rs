//! The SITL as a MAVLink autopilot over real UDP on ephemeral ports: identity and telemetry,
//! the arm / mode / COMMAND_ACK state machine, the Offboard rules, setpoint tracking against
//! the PD's closed form, and a garbage corpus that must not stop it.

// PING is deprecated in common.xml, and still answered (PROTOCOL.md).
#![allow(deprecated)]

mod common;

use std::time::Duration;

use common::*;
use formation_sitl::autopilot::FlightMode;
use formation_sitl::codec::DropReason;
use formation_sitl::rng::SplitMix64;
use formation_sitl::world::start;
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavState, MavType, PING_DATA, TIMESYNC_DATA,
};
use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader};

const SECOND: Duration = Duration::from_secs(1);

#[tokio::test]
async fn identity_telemetry_commands_and_acks() {
    let world = start(config(2)).await.expect("world starts");
    let mut client = Client::connect(world.addresses[1], 2).await;
    client.heartbeat().await;

    let heartbeat = client.wait_heartbeat(3 * SECOND).await.expect("heartbeat within 3 s");
    assert_eq!(heartbeat.mavtype, MavType::MAV_TYPE_HEXAROTOR);
    assert_eq!(heartbeat.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert_eq!(heartbeat.base_mode, MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, "disarmed");
    assert_eq!(heartbeat.custom_mode, CUSTOM_MODE_HOLD, "spawns in Hold");
    assert_eq!(heartbeat.system_status, MavState::MAV_STATE_STANDBY);

    // ODOMETRY: NED / FRD, at rest on the ground at the spawn point (3, 0, 0) ENU.
    let odometry = client
        .wait_for(SECOND, |r| match &r.message {
            MavMessage::ODOMETRY(o) => Some(o.clone()),
            _ => None,
        })
        .await
        .expect("odometry");
    assert_eq!(odometry.frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
    assert_eq!(odometry.child_frame_id, MavFrame::MAV_FRAME_BODY_FRD);
    assert_eq!((odometry.x, odometry.y, odometry.z), (0.0, 3.0, 0.0));
    assert_eq!(odometry.q, [1.0, 0.0, 0.0, 0.0]);

    // Arm, idempotently; the heartbeat says so.
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    client.clear();
    let heartbeat = client.wait_heartbeat(2 * SECOND).await.expect("heartbeat");
    assert!(heartbeat.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    assert_eq!(heartbeat.system_status, MavState::MAV_STATE_ACTIVE);

    // Offboard without a stream, a mode it does not have, a base mode without the custom bit.
    let rejected = Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
    assert_eq!(client.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, OFFBOARD).await, rejected);
    assert_eq!(client.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 2.0, 0.0, NAN, NAN, NAN, NAN]).await, rejected);
    assert_eq!(client.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, [128.0, 4.0, 3.0, NAN, NAN, NAN, NAN]).await, rejected);
    assert_eq!(client.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, HOLD).await, Some(MavResult::MAV_RESULT_ACCEPTED));
    // Invalid parameter values are denied, unused NaN ones ignored (above).
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [NAN; 7]).await,
        Some(MavResult::MAV_RESULT_DENIED)
    );
    // Unsupported known command.
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0; 7]).await,
        Some(MavResult::MAV_RESULT_UNSUPPORTED)
    );
    // A command id the dialect does not know: patched into the frame by hand.
    let mut unknown = MAVLinkV2MessageRaw::new();
    unknown.serialize_message(
        MavHeader { system_id: 245, component_id: 191, sequence: 0 },
        &client.command(MavCmd::MAV_CMD_NAV_TAKEOFF, [1.0; 7], 0),
    );
    let mut bytes = unknown.raw_bytes().to_vec();
    bytes[10 + 28..10 + 30].copy_from_slice(&4321u16.to_le_bytes());
    let end = bytes.len() - 2;
    let crc = mavlink::calculate_crc(&bytes[1..end], 152);
    bytes[end..].copy_from_slice(&crc.to_le_bytes());
    client.clear();
    client.send_bytes(&bytes).await;
    let unsupported_ack = client
        .wait_for_raw(Duration::from_millis(500), |raw| {
            raw.len() > 13
                && raw[0] == 0xFD
                && u32::from_le_bytes([raw[7], raw[8], raw[9], 0]) == 77
                && u16::from_le_bytes([raw[10], raw[11]]) == 4321
                && raw[12] == MavResult::MAV_RESULT_UNSUPPORTED as u8
        })
        .await;
    assert!(unsupported_ack, "unknown command id answered UNSUPPORTED");

    // 511 / 512: rates, a message it cannot send, AUTOPILOT_VERSION on request.
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [331.0, 5000.0, NAN, NAN, NAN, NAN, NAN]).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [24.0, 5000.0, NAN, NAN, NAN, NAN, NAN]).await,
        Some(MavResult::MAV_RESULT_FAILED)
    );
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_REQUEST_MESSAGE, [24.0, NAN, NAN, NAN, NAN, NAN, NAN]).await,
        Some(MavResult::MAV_RESULT_FAILED)
    );
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_REQUEST_MESSAGE, [148.0, NAN, NAN, NAN, NAN, NAN, NAN]).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let version = client
        .wait_for(SECOND, |r| match &r.message {
            MavMessage::AUTOPILOT_VERSION(v) => Some(v.clone()),
            _ => None,
        })
        .await
        .expect("AUTOPILOT_VERSION");
    assert!(version.capabilities.bits() & 8192 != 0, "advertises MAVLink 2");
    // ODOMETRY at 200 Hz now: count samples over 0.5 s of simulated time.
    client.clear();
    let mut stamps = Vec::new();
    client
        .wait_for(2 * SECOND, |r| {
            if let MavMessage::ODOMETRY(o) = &r.message {
                stamps.push(o.time_usec);
            }
            (stamps.len() >= 2 && stamps[stamps.len() - 1] - stamps[0] >= 500_000).then_some(())
        })
        .await
        .expect("odometry stream");
    assert!((95..=106).contains(&stamps.len()), "{} samples in 0.5 s at 200 Hz", stamps.len());
    assert!(stamps.iter().all(|t| t % 5000 == 0), "on the 5 ms grid");

    // A retransmission (confirmation 1) of an accepted disarm is answered, not re-executed.
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, DISARM).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let retry = client.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, DISARM, 1);
    client.send(&retry).await;
    assert_eq!(client.wait_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM).await, Some(MavResult::MAV_RESULT_ACCEPTED));

    // A command for another system, or another component, gets no ACK (waited out: 0.5 s).
    let mut other = client.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM, 0);
    if let MavMessage::COMMAND_LONG(c) = &mut other {
        c.target_system = 1;
    }
    client.send(&other).await;
    if let MavMessage::COMMAND_LONG(c) = &mut other {
        c.target_system = 2;
        c.target_component = 100;
    }
    client.send(&other).await;
    assert_eq!(client.wait_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM).await, None);
    assert!(!world.snapshot()[1].armed);

    // MAVLink 1 request, MAVLink 2 answer.
    let mut v1 = MAVLinkV1MessageRaw::new();
    v1.serialize_message(
        MavHeader { system_id: 245, component_id: 191, sequence: 0 },
        &client.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM, 0),
    );
    client.clear();
    client.send_bytes(v1.raw_bytes()).await;
    let magic = client
        .wait_for(Duration::from_millis(500), |r| matches!(r.message, MavMessage::COMMAND_ACK(_)).then_some(r.magic))
        .await;
    assert_eq!(magic, Some(0xFD));

    // TIMESYNC mirrors ts1 and gives the vehicle's clock; PING is answered to the requester.
    client
        .send(&MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1: 123_456_789, target_system: 0, target_component: 0 }))
        .await;
    let timesync = client
        .wait_for(SECOND, |r| match &r.message {
            MavMessage::TIMESYNC(t) if t.tc1 != 0 => Some(t.clone()),
            _ => None,
        })
        .await
        .expect("timesync answer");
    assert_eq!(timesync.ts1, 123_456_789);
    assert_eq!((timesync.target_system, timesync.target_component), (CLIENT_SYSTEM, CLIENT_COMPONENT));
    let ping = MavMessage::PING(PING_DATA { time_usec: 42, seq: 7, target_system: 0, target_component: 0 });
    client.send(&ping).await;
    let pong = client
        .wait_for(SECOND, |r| match &r.message {
            MavMessage::PING(p) => Some((p.time_usec, p.seq, p.target_system, p.target_component)),
            _ => None,
        })
        .await;
    assert_eq!(pong, Some((42, 7, CLIENT_SYSTEM, CLIENT_COMPONENT)));

    // Vehicle 1 never heard from this client; its counters and the world are separate.
    let snapshot = world.snapshot();
    assert_eq!(snapshot[0].counters.frames, 0);
    assert!(snapshot[1].counters.get(DropReason::WrongTarget) >= 2);
    world.shutdown();
    let stats = world.join().await.expect("clean end");
    assert!(stats.vehicles[1].commands >= 15);
}

#[tokio::test]
async fn offboard_refused_without_stream_accepted_after_one_second_lost_after_timeout() {
    let world = start(config(1)).await.expect("world starts");
    let mut client = Client::connect(world.addresses[0], 1).await;
    client.heartbeat().await;
    client.wait_heartbeat(3 * SECOND).await.expect("heartbeat");
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );

    // Stream the spawn point; refused until the stream is more than 1 s old.
    let stream = stream_positions(client.socket.clone(), client.vehicle, 1, [0.0, 0.0, -1.0]);
    let stream_start_s = world.sim_time_s();
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, OFFBOARD).await,
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    let mut accepted_at_s = None;
    for _ in 0..40 {
        let result = client.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, OFFBOARD).await;
        if result == Some(MavResult::MAV_RESULT_ACCEPTED) {
            accepted_at_s = Some(world.sim_time_s());
            break;
        }
        assert_eq!(result, Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED));
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let accepted_at_s = accepted_at_s.expect("accepted once the stream is 1 s old");
    let age = accepted_at_s - stream_start_s;
    assert!((1.0..1.3).contains(&age), "accepted after {age:.3} s of stream");
    let snapshot = wait_snapshot(&world, 0, SECOND, |s| s.mode == FlightMode::Offboard).await.expect("offboard");
    assert!(snapshot.armed);
    // It takes off towards 1 m.
    wait_snapshot(&world, 0, 5 * SECOND, |s| s.state.position_m.z > 0.3).await.expect("climbs");

    // Stop the stream: Hold and CRITICAL after 1.0 s of silence.
    drop(stream);
    let stopped_s = world.sim_time_s();
    let lost = wait_snapshot(&world, 0, 3 * SECOND, |s| s.mode == FlightMode::Hold).await.expect("offboard lost");
    let silence = lost.time_s - stopped_s;
    assert!((0.9..1.15).contains(&silence), "lost after {silence:.3} s");
    client.clear();
    let heartbeat = client.wait_heartbeat(2 * SECOND).await.expect("heartbeat");
    assert_eq!(heartbeat.custom_mode, CUSTOM_MODE_HOLD);
    assert_eq!(heartbeat.system_status, MavState::MAV_STATE_CRITICAL);
    // Holds where it was (in the air), armed.
    let held = world.snapshot()[0].clone();
    assert!(held.armed && held.state.position_m.z > 0.3);

    // Later setpoints do not resume Offboard; asking for it does, and clears CRITICAL.
    let stream = stream_positions(client.socket.clone(), client.vehicle, 1, [0.0, 0.0, -1.0]);
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(world.snapshot()[0].mode, FlightMode::Hold);
    let mut resumed = false;
    for _ in 0..40 {
        if client.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, OFFBOARD).await == Some(MavResult::MAV_RESULT_ACCEPTED) {
            resumed = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(resumed);
    client.clear();
    let heartbeat = client.wait_heartbeat(2 * SECOND).await.expect("heartbeat");
    assert_eq!(heartbeat.custom_mode, CUSTOM_MODE_OFFBOARD);
    assert_eq!(heartbeat.system_status, MavState::MAV_STATE_ACTIVE);
    drop(stream);
}

#[tokio::test]
async fn a_setpoint_step_is_tracked_as_the_pd_predicts_then_lands() {
    let world = start(config(1)).await.expect("world starts");
    let mut client = Client::connect(world.addresses[0], 1).await;
    client.heartbeat().await;
    client.wait_heartbeat(3 * SECOND).await.expect("heartbeat");
    // ODOMETRY every 1 ms: the step time is then known to a millisecond.
    let stream = fly_offboard_from_the_origin(&mut client).await;
    // Still on the ground: armed, holding the spawn point, not drifting.
    let resting = world.snapshot()[0].clone();
    assert!(resting.landed && resting.state.position_m.norm() < 1e-9);

    // Step: 1 m east and 2 m up (NED y = 1, z = -2). Each axis of the PD is then
    // x(t) = X (1 − e^{−t}(1 + t)) (K1 = 1, K2 = 2: critically damped, MATH.md section 3).
    client.clear();
    stream.send(Some([0.0, 1.0, -2.0])).expect("stream alive");
    let sent_at_us = world.snapshot()[0].time_s * 1e6;
    let mut trace: Vec<(u64, f32, f32)> = Vec::new();
    client
        .wait_for(5 * SECOND, |r| {
            if let MavMessage::ODOMETRY(o) = &r.message {
                trace.push((o.time_usec, o.y, o.z));
            }
            trace.last().is_some_and(|(t, _, _)| *t as f64 > sent_at_us + 2.6e6).then_some(())
        })
        .await
        .expect("two seconds of odometry");
    // The step's first effect: the first sample off the ground.
    let lift_off_us = trace.iter().find(|(_, _, z)| *z < 0.0).expect("lifts off").0;
    let t0_us = lift_off_us - 1000;
    let at = |t_us: u64| trace.iter().find(|(t, _, _)| *t >= t_us).copied().expect("sample");
    let (_, east, down) = at(t0_us + 2_000_000);
    let expected = 1.0 - (-2.0f64).exp() * 3.0;
    eprintln!("at t0 + 2 s: east {east:.4} m, up {:.4} m; PD: {expected:.4}, {:.4}", -down, 2.0 * expected);
    assert!((f64::from(east) - expected).abs() < 0.03, "east {east} m at 2 s, PD predicts {expected:.4}");
    assert!(
        (-f64::from(down) - 2.0 * expected).abs() < 0.05,
        "up {} m at 2 s, PD predicts {:.4}",
        -down,
        2.0 * expected
    );

    // Land: descends at about 0.5 m/s and disarms on touchdown.
    assert_eq!(client.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, LAND).await, Some(MavResult::MAV_RESULT_ACCEPTED));
    let landed = wait_snapshot(&world, 0, 15 * SECOND, |s| !s.armed).await.expect("lands and disarms");
    assert!(landed.landed && landed.state.position_m.z.abs() < 1e-9);
    assert_eq!(landed.mode, FlightMode::Hold);
    drop(stream);
}

#[tokio::test]
async fn a_garbage_corpus_does_not_stop_telemetry_and_is_counted() {
    let world = start(config(1)).await.expect("world starts");
    let mut client = Client::connect(world.addresses[0], 1).await;
    client.heartbeat().await;
    client.wait_heartbeat(3 * SECOND).await.expect("heartbeat");

    // Valid frames to mutate: a command, setpoints, a heartbeat, ODOMETRY-sized telemetry.
    let seeds: Vec<Vec<u8>> = [
        client.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM, 0),
        position_setpoint(1, 10, [1.0, 2.0, -3.0]),
        attitude_setpoint(1, 10, [1.0, 0.0, 0.0, 0.0]),
    ]
    .iter()
    .map(|m| {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(MavHeader { system_id: 245, component_id: 191, sequence: 3 }, m);
        raw.raw_bytes().to_vec()
    })
    .collect();
    let mut rng = SplitMix64::new(0x5EED);
    let mut corpus: Vec<Vec<u8>> = Vec::new();
    for k in 0..3000 {
        let seed = &seeds[k % seeds.len()];
        let datagram = match k % 5 {
            // Random bytes, sometimes starting with a frame marker.
            0 => {
                let n = (rng.next_u64() % 300) as usize;
                let mut bytes: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                if n > 0 && k % 2 == 0 {
                    bytes[0] = 0xFD;
                }
                bytes
            }
            // Truncations.
            1 => seed[..(rng.next_u64() as usize % seed.len())].to_vec(),
            // Bit flips (1 to 3).
            2 => {
                let mut bytes = seed.clone();
                for _ in 0..1 + rng.next_u64() % 3 {
                    let i = rng.next_u64() as usize % bytes.len();
                    bytes[i] ^= 1 << (rng.next_u64() % 8);
                }
                bytes
            }
            // A valid frame with an unknown message id (CRC cannot be checked).
            3 => {
                let mut bytes = seed.clone();
                bytes[7] = 0xEE;
                bytes[8] = 0xEE;
                bytes
            }
            // Valid frames glued to garbage, and a setpoint with NaN position.
            _ => {
                let mut bytes = vec![0x55; 7];
                bytes.extend_from_slice(&seeds[1]);
                let mut bad = MAVLinkV2MessageRaw::new();
                bad.serialize_message(
                    MavHeader { system_id: 245, component_id: 191, sequence: 4 },
                    &position_setpoint(1, 11, [f32::NAN, 0.0, 0.0]),
                );
                bytes.extend_from_slice(bad.raw_bytes());
                bytes
            }
        };
        corpus.push(datagram);
    }
    client.clear();
    for (k, datagram) in corpus.iter().enumerate() {
        client.send_bytes(datagram).await;
        if k % 50 == 0 {
            // Small bursts: a flood would overflow the kernel's socket buffer, and those
            // datagrams would never reach the vehicle to be counted.
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    }
    // Telemetry goes on, commands are still answered.
    client.clear();
    client.wait_heartbeat(3 * SECOND).await.expect("heartbeat after the corpus");
    let odometry = client.wait_for(SECOND, |r| matches!(r.message, MavMessage::ODOMETRY(_)).then_some(())).await;
    assert!(odometry.is_some(), "odometry after the corpus");
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, DISARM).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );

    // Everything was counted, and reported in SYS_STATUS.
    let counters =
        wait_snapshot(&world, 0, 3 * SECOND, |s| s.counters.datagrams >= 3001).await.expect("all received").counters;
    for reason in [
        DropReason::Garbage,
        DropReason::Truncated,
        DropReason::BadCrc,
        DropReason::UnknownMessage,
        DropReason::InvalidSetpoint,
    ] {
        assert!(counters.get(reason) > 0, "{reason:?} counted: {counters:?}");
    }
    assert!(counters.total() > 2000, "{counters:?}");
    let errors = client
        .wait_for(2 * SECOND, |r| match &r.message {
            MavMessage::SYS_STATUS(s) => Some(s.errors_comm),
            _ => None,
        })
        .await
        .expect("SYS_STATUS");
    assert!(u64::from(errors) >= counters.total() - 10, "{errors} of {}", counters.total());
    // The state was never corrupted: still on the ground where it spawned.
    let snapshot = world.snapshot()[0].clone();
    assert!(snapshot.state.is_finite() && snapshot.state.position_m.norm() < 1e-6);
}
