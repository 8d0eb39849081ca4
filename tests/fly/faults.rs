//! Failsafes over real UDP with the built-in SITL in real time: one vehicle's link down for
//! 1 s mid-flight (the SITL's fault script) is detected within 0.3 s, and `hold-all` and
//! `continue` each do what they say; a vehicle away from its start is refused before
//! anything is armed.

use formation::daemon::FlyOutcome;
use formation::mission::OnVehicleLost;
use formation::sitl_world::SitlOptions;
use formation_sitl::autopilot::FlightMode;
use formation_sitl::faults::ScriptedFault;

use crate::common;

/// Vehicle 2's link is down from this simulated time (mid-mission: t = 0 comes 5–6 s after
/// the SITL starts, the 2 s preflight included) for 1 s.
const DOWN_FROM_S: f64 = 7.0;

fn link_down() -> SitlOptions {
    SitlOptions {
        disturbance: false,
        script: vec![ScriptedFault::LinkDown { system_id: 2, from_s: DOWN_FROM_S, to_s: DOWN_FROM_S + 1.0 }],
        ..SitlOptions::ephemeral()
    }
}

/// When the loss was detected, on the vehicle's clock, after the link went down.
fn detection_delay_s(report: &formation::daemon::FlyReport, detected_at_s: f64) -> f64 {
    let start_us = report.links.vehicles[1].vehicle_time_at_start_us.expect("vehicle clock at t = 0");
    start_us as f64 * 1e-6 + detected_at_s - DOWN_FROM_S
}

#[test]
fn hold_all_holds_every_vehicle_and_names_the_lost_one() {
    let _alone = common::alone();
    let mut mission = common::mission("short.toml");
    mission.fly.on_vehicle_lost = OnVehicleLost::HoldAll;
    let flown = common::fly(&mission, link_down(), |_| {}, |_| {}, "fly-hold-all");
    let FlyOutcome::VehicleLost { event, hold } = &flown.report.outcome else {
        panic!("expected a lost vehicle: {}", flown.report.outcome)
    };
    assert_eq!(event.vehicle, 2);
    let delay = detection_delay_s(&flown.report, event.detected_at_s);
    assert!((0.15..=0.3).contains(&delay), "detected {delay} s after the link went down");
    assert_eq!(flown.report.outcome.exit_code(), 3);
    let message = flown.report.outcome.to_string();
    assert!(message.contains("vehicle 2") && message.contains("HOLD"), "{message}");
    assert_eq!(hold.len(), 3);
    for v in &flown.vehicles {
        assert_eq!(v.mode, FlightMode::Hold, "vehicle {}", v.system_id);
        assert!(v.armed, "vehicle {} still armed", v.system_id);
        // Vehicles 1 and 3 got HOLD at once; vehicle 2, cut off, held its pose once its stream
        // was stale (5 ms) and went to HOLD at its offboard-loss timeout. All still airborne.
        assert!(v.state.position_m.z > 0.3, "vehicle {} at z = {}", v.system_id, v.state.position_m.z);
    }
}

#[test]
fn continue_keeps_flying_the_others() {
    let _alone = common::alone();
    let mut mission = common::mission("short.toml");
    mission.fly.on_vehicle_lost = OnVehicleLost::Continue;
    let flown = common::fly(&mission, link_down(), |_| {}, |_| {}, "fly-continue");
    let FlyOutcome::Completed { losses, .. } = &flown.report.outcome else {
        panic!("expected the mission to complete: {}", flown.report.outcome)
    };
    let loss = losses.iter().find(|l| l.vehicle == 2).expect("vehicle 2 was lost");
    let delay = detection_delay_s(&flown.report, loss.detected_at_s);
    assert!(delay <= 0.3, "detected {delay} s after the link went down");
    assert!(loss.recovered_at_s.is_some(), "its telemetry came back");
    assert!(losses.iter().all(|l| l.vehicle == 2), "{losses:?}");
    let summary = flown.report.summary.as_ref().unwrap();
    let finals = common::expected_finals(&mission);
    for k in [0, 2] {
        let error = (nalgebra::Vector3::from(summary.final_position_m[k]) - finals[k]).norm();
        assert!(error < 0.05, "vehicle {} ends {error} m from its final position", k + 1);
    }
}

#[test]
fn a_vehicle_away_from_its_start_is_refused_before_arming() {
    let _alone = common::alone();
    let mission = common::mission("short.toml");
    let flown = common::fly(
        &mission,
        SitlOptions { disturbance: false, ..SitlOptions::ephemeral() },
        |_| {},
        |world| world.vehicles[1].initial_position_m.x += 1.0,
        "fly-refused",
    );
    let FlyOutcome::Refused { problems } = &flown.report.outcome else {
        panic!("expected a refusal: {}", flown.report.outcome)
    };
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(problems[0].contains("vehicle 2") && problems[0].contains("initial_tolerance_m"), "{}", problems[0]);
    assert_eq!(flown.report.outcome.exit_code(), 2);
    assert!(flown.vehicles.iter().all(|v| !v.armed), "nothing was armed");
    assert!(flown.report.summary.is_none());
}
