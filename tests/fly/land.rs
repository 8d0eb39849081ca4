//! `on_complete = "land"`: after the final hold the daemon commands LAND and waits until every
//! vehicle has touched down and disarmed (config/short.toml in lockstep, so it is quick and
//! the same every run).

use formation::daemon::FlyOutcome;
use formation::mission::OnComplete;
use formation::sitl_world::SitlOptions;
use formation_sitl::autopilot::FlightMode;

use crate::common;

#[test]
fn land_on_complete_waits_for_touchdown() {
    let _alone = common::alone();
    let mut mission = common::mission("short.toml");
    mission.fly.on_complete = OnComplete::Land;
    let sitl = SitlOptions { lockstep: true, ..SitlOptions::ephemeral() };
    let flown = common::fly(&mission, sitl, |_| {}, |_| {}, "fly-land");
    assert!(matches!(flown.report.outcome, FlyOutcome::Completed { .. }), "{}", flown.report.outcome);
    assert_eq!(flown.report.outcome.exit_code(), 0);
    for v in &flown.vehicles {
        assert!(!v.armed, "vehicle {} still armed", v.system_id);
        assert!(v.landed, "vehicle {} not on the ground", v.system_id);
        assert!(v.state.position_m.z.abs() < 0.01, "vehicle {} at z = {}", v.system_id, v.state.position_m.z);
        // Disarming after a landing leaves the vehicle in HOLD, ready to arm again.
        assert_eq!(v.mode, FlightMode::Hold, "vehicle {}", v.system_id);
    }
}
