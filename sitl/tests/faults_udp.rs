//! Real-time pacing and fault injection over UDP: a run with a duration ends on time, a
//! scripted link outage silences the vehicle for exactly its interval, a scripted rotor
//! failure shows in SYS_STATUS, seeded loss drops about its share, and bad configurations are
//! refused with errors that name the value.

mod common;

use std::time::{Duration, Instant};

use common::*;
use formation_sitl::faults::{LinkFaults, ScriptedFault};
use formation_sitl::world::{start, SitlError};
use mavlink::dialects::common::{MavMessage, MavSysStatusSensor};

#[tokio::test]
async fn realtime_run_ends_on_time() {
    let mut config = config(3);
    config.duration_s = Some(2.0);
    let wall = Instant::now();
    let world = start(config).await.expect("world starts");
    let stats = world.join().await.expect("clean end");
    let elapsed = wall.elapsed().as_secs_f64();
    assert_eq!(stats.sim_time_s, 2.0);
    assert_eq!(stats.ticks, 2000);
    // Absolute deadlines: the run ends within 10 ms of its simulated duration.
    assert!((stats.wall_time_s - 2.0).abs() < 0.010, "wall {:.4} s", stats.wall_time_s);
    assert!(elapsed < 2.5, "joined after {elapsed:.3} s");
    assert!(stats.max_lag_s < 0.05, "lag {:.4} s", stats.max_lag_s);
}

#[tokio::test]
async fn scripted_link_down_rotor_failure_and_seeded_loss() {
    let mut config = config(1);
    config.script = vec![
        ScriptedFault::LinkDown { system_id: 1, from_s: 1.0, to_s: 2.0 },
        ScriptedFault::RotorFailure { system_id: 1, rotor: 2, at_s: 0.5 },
    ];
    config.link_faults = LinkFaults { loss_probability: 0.3, seed: 5, ..LinkFaults::default() };
    config.duration_s = Some(3.0);
    let world = start(config).await.expect("world starts");
    let mut client = Client::connect(world.addresses[0], 1).await;
    let mut odometry_us = Vec::new();
    let mut motor_health = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(4);
    // Keep talking (the link loses 30 %), collect telemetry until the run ends.
    while Instant::now() < deadline && world.sim_time_s() < 3.0 {
        client.heartbeat().await;
        client
            .wait_for(Duration::from_millis(50), |r| {
                match &r.message {
                    MavMessage::ODOMETRY(o) => odometry_us.push(o.time_usec),
                    MavMessage::SYS_STATUS(s) => motor_health.push(
                        s.onboard_control_sensors_health
                            .contains(MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS),
                    ),
                    _ => {}
                }
                None::<()>
            })
            .await;
    }
    let stats = world.join().await.expect("clean end");
    let during: Vec<_> = odometry_us.iter().filter(|t| (1_000_000..2_000_000).contains(*t)).collect();
    assert!(during.is_empty(), "nothing gets through while the link is down: {during:?}");
    let after = odometry_us.iter().filter(|t| **t >= 2_000_000).count();
    assert!(after > 10, "the link comes back ({after} samples)");
    assert_eq!(motor_health.last(), Some(&false), "rotor 2 failed");
    let link = &stats.vehicles[0];
    assert!(link.inbound.link_down > 0 && link.outbound.link_down > 0, "{link:?}");
    // ODOMETRY at 30 Hz after the first heartbeat, 30 % lost outbound.
    let sent_after_peer = link.outbound.submitted - link.outbound.link_down;
    let lost_share = link.outbound.lost as f64 / sent_after_peer as f64;
    assert!((0.22..0.38).contains(&lost_share), "lost {lost_share:.3} of what was sent");
}

#[tokio::test]
async fn bad_configurations_are_refused_with_the_value() {
    let mut duplicate = config(2);
    duplicate.vehicles[1].system_id = 1;
    let error = start(duplicate).await.expect_err("duplicate ids");
    assert!(matches!(error, SitlError::DuplicateSystemId { system_id: 1 }));

    let mut dt = config(1);
    dt.dt_s = 0.000_000_5;
    let message = start(dt).await.expect_err("dt below 1 µs").to_string();
    assert!(message.contains("dt_s = 0.0000005") && message.contains("microseconds"), "{message}");

    let mut rotor = config(1);
    rotor.script = vec![ScriptedFault::RotorFailure { system_id: 1, rotor: 6, at_s: 1.0 }];
    assert!(start(rotor).await.expect_err("rotor 6").to_string().contains("0..6"));

    let mut loss = config(1);
    loss.link_faults.loss_probability = 2.0;
    assert!(start(loss).await.expect_err("loss 2").to_string().contains("loss = 2"));

    // A taken port is a bind error naming the address.
    let world = start(config(1)).await.expect("world starts");
    let mut clash = config(1);
    clash.vehicles[0].bind = world.addresses[0];
    let message = start(clash).await.expect_err("port taken").to_string();
    assert!(message.contains(&world.addresses[0].to_string()), "{message}");
}
