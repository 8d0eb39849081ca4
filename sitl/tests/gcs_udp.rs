//! What a ground station sees over real UDP: GLOBAL_POSITION_INT and HOME_POSITION from the
//! configured origin, an empty mission, and a STATUSTEXT with a refusal.

mod common;

use std::time::Duration;

use common::*;
use formation_sitl::geodesy::GeodeticOrigin;
use formation_sitl::world::{start, SitlError};
use mavlink::dialects::common::{MavCmd, MavMessage, MavMissionType, MavResult, MISSION_REQUEST_LIST_DATA};

const SECOND: Duration = Duration::from_secs(1);

#[tokio::test]
async fn a_ground_station_sees_the_vehicle_on_the_map_an_empty_mission_and_why_it_refuses() {
    let mut config = config(2);
    // Sydney Opera House, 5 m above the sea; vehicle 2 spawns 3 m east of the origin.
    config.origin = GeodeticOrigin { lat_deg: -33.8568, lon_deg: 151.2153, alt_m: 5.0 };
    let world = start(config).await.expect("world starts");
    let mut client = Client::greeted(world.addresses[1], 2).await;

    let global = client
        .wait_for(SECOND, |r| match &r.message {
            MavMessage::GLOBAL_POSITION_INT(g) => Some(g.clone()),
            _ => None,
        })
        .await
        .expect("GLOBAL_POSITION_INT at 5 Hz");
    // 3 m east at 33.86° S: 3 / 92 540 m per degree of longitude = 324 · 1e-7°.
    assert_eq!(global.lat, -338_568_000);
    assert_eq!(global.lon - 1_512_153_000, 324);
    assert_eq!((global.alt, global.relative_alt, global.vx, global.hdg), (5_000, 0, 0, 0));
    client.send(&client.command(MavCmd::MAV_CMD_REQUEST_MESSAGE, [242.0, NAN, NAN, NAN, NAN, NAN, NAN], 0)).await;
    let home = client
        .wait_for(SECOND, |r| match &r.message {
            MavMessage::HOME_POSITION(h) => Some(h.clone()),
            _ => None,
        })
        .await
        .expect("HOME_POSITION on request");
    assert_eq!((home.latitude, home.longitude, home.altitude), (global.lat, global.lon, 5_000));
    assert_eq!((home.x, home.y, home.z), (0.0, 3.0, 0.0), "the spawn point, NED");

    // MAVProxy's `wp list`: an empty mission.
    client
        .send(&MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: 2,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        }))
        .await;
    let count = client
        .wait_for(SECOND, |r| match &r.message {
            MavMessage::MISSION_COUNT(c) => Some(c.count),
            _ => None,
        })
        .await;
    assert_eq!(count, Some(0));

    // Offboard without a stream: refused, and a STATUSTEXT says why.
    assert_eq!(
        client.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, OFFBOARD).await,
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    assert_eq!(client.wait_status_text(SECOND).await.as_deref(), Some("Offboard refused: no setpoint stream"));
}

#[tokio::test]
async fn an_origin_off_the_map_is_refused() {
    let mut config = config(1);
    config.origin.lat_deg = 90.0;
    match start(config).await {
        Err(SitlError::Origin(e)) => assert_eq!(e.field, "lat_deg"),
        other => panic!("expected an origin error, got {other:?}"),
    }
}
