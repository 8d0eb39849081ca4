//! Telemetry that cannot steer silently: false ODOMETRY from the vehicle's own address (the
//! built-in SITL's scripted forgery, as an attacker who forges the source address sends it) is
//! refused by the innovation gate and counted, and its own sequence numbers raise the spoofing
//! alarm (flown on here, `safety.on_spoofing = "warn"`, to see the gate alone hold); the flight
//! stays as good as a clean one. And a vehicle that breaks a safety bound never leaves a flight
//! "completed".

use formation::daemon::FlyOutcome;
use formation::sitl_world::SitlOptions;
use formation_sitl::faults::ScriptedFault;

use crate::common;

#[test]
fn forged_telemetry_two_metres_off_is_refused_by_the_gate_and_counted() {
    let _alone = common::alone();
    let mut mission = common::mission("paper.toml");
    mission.safety.on_spoofing = formation::mission::OnSpoofing::Warn;
    let sitl = SitlOptions { lockstep: true, ..SitlOptions::ephemeral() };
    let clean = common::fly(&mission, sitl.clone(), |o| o.rate_hz = 250.0, |_| {}, "forged-clean");
    let forged_sitl = SitlOptions {
        script: vec![ScriptedFault::ForgedTelemetry {
            system_id: 1,
            from_s: 4.0,
            to_s: 9.0,
            offset_m: [0.0, 2.0, 0.0],
        }],
        ..sitl
    };
    let forged = common::fly(&mission, forged_sitl, |o| o.rate_hz = 250.0, |_| {}, "forged");
    let outcome = &forged.report.outcome;
    let FlyOutcome::Completed { losses, .. } = outcome else { panic!("{outcome}") };
    assert_eq!(outcome.exit_code(), 0, "{outcome}");
    assert!(losses.len() == 1 && losses[0].is_spoofing() && losses[0].vehicle == 1, "{losses:?}");
    assert!(forged.report.links.vehicles[0].spoofing.is_some() && forged.report.links.vehicles[1].spoofing.is_none());
    assert!(clean.report.links.vehicles.iter().all(|v| v.spoofing.is_none()));
    let shape = |f: &common::Flown| f.report.summary.as_ref().unwrap().shape_error_max_m.unwrap();
    let (clean_m, forged_m) = (shape(&clean), shape(&forged));
    assert!(forged_m <= 2.0 * clean_m, "shape error {forged_m} m forged, {clean_m} m clean");
    let counters = &forged.report.links.vehicles[0].counters;
    let sent = forged.world.as_ref().unwrap().vehicles[0].forged_frames;
    assert!(sent > 1000, "{sent} forged frames");
    assert_eq!(counters.gate_rejections, sent, "every forged sample refused: {:?}", counters.last_gate_rejection);
    let rejection = counters.last_gate_rejection.as_deref().unwrap_or_default();
    assert!(rejection.contains("position"), "{rejection}");
    assert_eq!(forged.report.links.vehicles[1].counters.gate_rejections, 0, "vehicle 2 was not forged");
}

#[test]
fn a_flight_beyond_the_position_bound_stops_and_is_not_completed() {
    let _alone = common::alone();
    let mission = common::mission("paper.toml");
    let sitl = SitlOptions { lockstep: true, ..SitlOptions::ephemeral() };
    // The PD alone cannot hold the paper's torque disturbance: the vehicles tumble off their
    // references, past safety.max_position_error_m = 1 m.
    let flown = common::fly(
        &mission,
        sitl,
        |o| {
            o.rate_hz = 250.0;
            o.guidance = formation::guidance::GuidanceMode::PdOnly;
        },
        |_| {},
        "safety-bound",
    );
    let outcome = &flown.report.outcome;
    assert_eq!(outcome.exit_code(), 5, "{outcome}");
    let FlyOutcome::VehicleLost { event, hold } = outcome else { panic!("{outcome}") };
    assert!(event.is_safety() && event.reason.contains("safety.max_position_error_m"), "{}", event.reason);
    assert_eq!(hold.len(), 3, "every vehicle to HOLD");
    assert!(outcome.to_string().contains("broke a safety bound"), "{outcome}");
}
