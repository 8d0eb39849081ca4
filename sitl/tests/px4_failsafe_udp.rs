//! The `px4` firmware's offboard-loss failsafe over real UDP: `COM_OBL_RC_ACT` at PX4's default
//! (0: Return without RC) or set at boot (`WorldConfig::px4_params`, as `--px4-param` sets it),
//! the action taken 1 s after the stream stops, and Offboard again with the first setpoint
//! after it (PX4's mode fallback clears with its condition).

mod common;

use std::time::Duration;

use common::*;
use formation_sitl::autopilot::FlightMode;
use formation_sitl::px4::Firmware;
use formation_sitl::world::{start, SitlError, WorldConfig};
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, MavState, PARAM_REQUEST_READ_DATA};

const SECOND: Duration = Duration::from_secs(1);

fn px4_world(params: &[(&str, &str)]) -> WorldConfig {
    let mut config = config(1);
    config.firmware = Firmware::Px4;
    config.px4_params = params.iter().map(|(id, value)| (id.to_string(), value.to_string())).collect();
    config
}

/// COM_OBL_RC_ACT as the vehicle reports it.
async fn loss_action(client: &mut Client) -> Option<i32> {
    let read = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: "COM_OBL_RC_ACT".into(),
    });
    client.send(&read).await;
    client
        .wait_for(SECOND, |r| match &r.message {
            MavMessage::PARAM_VALUE(v) if v.param_id.to_str() == Ok("COM_OBL_RC_ACT") => {
                Some(v.param_value.to_bits() as i32)
            }
            _ => None,
        })
        .await
}

/// Armed in Offboard at 2 m on a 20 Hz position stream; returns the stream.
async fn up_in_offboard(world: &formation_sitl::world::WorldHandle, client: &mut Client) -> PositionStream {
    let stream = fly_offboard_from_the_origin(client).await;
    stream.send(Some([0.0, 0.0, -2.0])).expect("stream running");
    wait_snapshot(world, 0, 8 * SECOND, |s| s.state.position_m.z > 1.5).await.expect("climbs to 2 m");
    stream
}

#[tokio::test]
async fn px4s_default_returns_to_launch_and_setpoints_bring_offboard_back() {
    let world = start(px4_world(&[])).await.expect("world starts");
    let mut client = Client::greeted(world.addresses[0], 1).await;
    assert_eq!(loss_action(&mut client).await, Some(0), "PX4's default");
    let stream = up_in_offboard(&world, &mut client).await;
    stream.send(None).expect("stream running");
    let stopped_s = world.sim_time_s();
    let lost = wait_snapshot(&world, 0, 3 * SECOND, |s| s.mode != FlightMode::Offboard).await.expect("offboard lost");
    assert_eq!(lost.mode, FlightMode::Return);
    let silence = lost.time_s - stopped_s;
    assert!((0.9..1.15).contains(&silence), "lost after {silence:.3} s");
    client.clear();
    let heartbeat = client.wait_heartbeat(2 * SECOND).await.expect("heartbeat");
    assert_eq!((heartbeat.custom_mode, heartbeat.system_status), (0x0504_0000, MavState::MAV_STATE_CRITICAL));
    // RTL climbs towards home + 60 m.
    let z_s = world.snapshot()[0].state.position_m.z;
    wait_snapshot(&world, 0, 3 * SECOND, |s| s.state.position_m.z > z_s + 1.0).await.expect("climbs");

    // A setpoint again: Offboard, no mode command needed, flying the stream down to 2 m.
    let stream = stream_positions(client.socket.clone(), client.vehicle, 1, [0.0, 0.0, -2.0]);
    let back = wait_snapshot(&world, 0, SECOND, |s| s.mode == FlightMode::Offboard).await.expect("offboard again");
    assert!(back.armed);
    wait_snapshot(&world, 0, 10 * SECOND, |s| (s.state.position_m.z - 2.0).abs() < 0.3).await.expect("back at 2 m");
    client.clear();
    let heartbeat = client.wait_heartbeat(2 * SECOND).await.expect("heartbeat");
    assert_eq!((heartbeat.custom_mode, heartbeat.system_status), (0x0006_0000, MavState::MAV_STATE_ACTIVE));
    drop(stream);
    world.shutdown();
    world.join().await.expect("clean end");
}

#[tokio::test]
async fn com_obl_rc_act_set_at_boot_holds_and_a_bad_setting_stops_the_world() {
    let world = start(px4_world(&[("COM_OBL_RC_ACT", "5")])).await.expect("world starts");
    let mut client = Client::greeted(world.addresses[0], 1).await;
    assert_eq!(loss_action(&mut client).await, Some(5));
    let stream = up_in_offboard(&world, &mut client).await;
    drop(stream);
    let lost = wait_snapshot(&world, 0, 3 * SECOND, |s| s.mode != FlightMode::Offboard).await.expect("offboard lost");
    assert_eq!(lost.mode, FlightMode::Hold);
    assert!(lost.armed && lost.state.position_m.z > 1.5);
    // The user takes over: a mode selected in the failsafe stays when setpoints resume.
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0]).await,
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let stream = stream_positions(client.socket.clone(), client.vehicle, 1, [0.0, 0.0, -2.0]);
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(world.snapshot()[0].mode, FlightMode::Hold);
    drop(stream);
    world.shutdown();
    world.join().await.expect("clean end");

    for (params, firmware) in [
        (vec![("NO_SUCH_PARAM", "1")], Firmware::Px4),
        (vec![("COM_OBL_RC_ACT", "five")], Firmware::Px4),
        (vec![("MC_ROLL_P", "7")], Firmware::Px4),
        (vec![("COM_OBL_RC_ACT", "5")], Firmware::Formation),
    ] {
        let mut config = px4_world(&params);
        config.firmware = firmware;
        let error = start(config).await.err().unwrap_or_else(|| panic!("{params:?} started"));
        assert!(matches!(&error, SitlError::Px4Param { id, .. } if id == params[0].0), "{error}");
    }
}
