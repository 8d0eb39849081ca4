//! The targets in effect over real UDP, in lockstep so the times are exact: nothing while
//! disarmed, the vehicle's own hold target once armed, then each received setpoint exactly as
//! sent (f32 bits, the quaternion's sign, the type_mask), stamped with the step it began to act
//! at, which in lockstep is the setpoint's own tick.

mod common;

use std::time::Duration;

use common::*;
use formation_sitl::world::{start, LockstepConfig, SimPacing};
use mavlink::dialects::common::{MavCmd, MavMessage};

const PERIOD_US: u64 = 10_000;
const ARM_US: u64 = 300_000;
const OFFBOARD_US: u64 = 1_200_000;
const END_US: u64 = 1_600_000;
/// `w < 0`: the far branch, which the echo must keep.
const FAR_Q: [f32; 4] = [-0.5, 0.5, 0.5, 0.5];

/// The north coordinate of the setpoint of tick `k`: it names the tick.
fn north_of_tick(k: u64) -> f32 {
    k as f32 * 1e-4
}

fn tick_of_north(north: f32) -> u64 {
    (f64::from(north) * 1e4).round() as u64
}

#[tokio::test]
async fn the_echo_is_the_received_setpoint_stamped_with_its_tick() {
    let mut config = config(1);
    config.pacing = SimPacing::Lockstep(LockstepConfig::default());
    let world = start(config).await.expect("world starts");
    let mut client = Client::connect(world.addresses[0], 1).await;
    client.heartbeat().await;
    for id in [331.0, 85.0, 83.0] {
        let interval = [id, PERIOD_US as f32, NAN, NAN, NAN, NAN, NAN];
        assert!(client.command_ack(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, interval).await.is_some(), "511 for {id}");
    }
    client.send(&position_setpoint(1, 0, [north_of_tick(0), 0.0, 0.0])).await;
    client.send(&attitude_setpoint(1, 0, FAR_Q)).await;

    let mut last_odometry: Option<u64> = None;
    let mut own_targets = 0;
    let mut echoes = 0;
    let mut attitude_echoes = 0;
    while last_odometry.is_none_or(|t| t < END_US) {
        let received = client.wait_for(Duration::from_secs(5), |r| Some(r.clone())).await.expect("telemetry");
        match received.message {
            MavMessage::ODOMETRY(o) => {
                if last_odometry.is_some_and(|t| o.time_usec <= t) {
                    continue;
                }
                last_odometry = Some(o.time_usec);
                let t = o.time_usec;
                if t == ARM_US {
                    client.send(&client.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM, 0)).await;
                }
                if t == OFFBOARD_US {
                    client.send(&client.command(MavCmd::MAV_CMD_DO_SET_MODE, OFFBOARD, 0)).await;
                }
                let stamp = (t / 1000) as u32;
                client.send(&position_setpoint(1, stamp, [north_of_tick(t / PERIOD_US), 0.0, 0.0])).await;
                client.send(&attitude_setpoint(1, stamp, FAR_Q)).await;
            }
            MavMessage::POSITION_TARGET_LOCAL_NED(p) => {
                let at_us = last_odometry.unwrap_or(0);
                assert!(at_us >= ARM_US, "nothing is reported disarmed (got one at {at_us} µs)");
                if at_us <= OFFBOARD_US {
                    // Armed in Hold: the vehicle's own target, the hold controller's reference
                    // (position, velocity, acceleration: type_mask 3072) at the spawn point.
                    assert_eq!((p.time_boot_ms, p.x, p.y, p.z, p.type_mask.bits()), (300, 0.0, 0.0, 0.0, 3072));
                    assert_eq!((p.vx, p.vy, p.vz), (0.0, 0.0, 0.0));
                    own_targets += 1;
                } else {
                    let tick = tick_of_north(p.x);
                    assert_eq!(p.x.to_bits(), north_of_tick(tick).to_bits(), "the f32 as sent");
                    assert_eq!(u64::from(p.time_boot_ms) * 1000, tick * PERIOD_US, "began to act at its own tick");
                    assert_eq!(p.type_mask.bits(), 3576);
                    assert!(p.vx.is_nan() && p.yaw.is_nan(), "ignored fields as sent (NaN)");
                    echoes += 1;
                }
            }
            MavMessage::ATTITUDE_TARGET(a) => {
                let at_us = last_odometry.unwrap_or(0);
                assert!(at_us >= ARM_US, "nothing is reported disarmed");
                if at_us > OFFBOARD_US {
                    assert_eq!(a.q.map(f32::to_bits), FAR_Q.map(f32::to_bits), "the sign is kept");
                    assert_eq!(a.type_mask.bits(), 71);
                    attitude_echoes += 1;
                }
            }
            _ => {}
        }
    }
    world.shutdown();
    let stats = world.join().await.expect("clean end");
    assert_eq!(stats.vehicles[0].lockstep_stalls, 0);
    assert!(own_targets >= 80, "{own_targets} hold targets between arming and Offboard");
    assert!(echoes >= 35 && attitude_echoes >= 35, "{echoes} / {attitude_echoes} echoes in Offboard");
}
