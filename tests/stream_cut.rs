//! A companion that dies mid-climb, at every guidance tick: the paper's GSMC flies a SITL
//! vehicle (its autopilot's Offboard rules, PD and hold controller, rotors, plant; no sockets), the
//! setpoint stream stops after tick N, and the vehicle must stay in the air: it stops flying
//! the last setpoint (which carries the whole switching term) once the stream is stale,
//! holds its pose, and is in HOLD by the offboard-loss failsafe at 1.0 s.
//!
//! Why every tick: the damage depends on the sign pattern of the last command. With the
//! last setpoint flown for 20 ms (this SITL's first stale rule), 27 of these 5400 cuts lost
//! more than 0.1 m and the worst 1.9 m; `tests/fly/kill.rs` met one of them in CI.

use formation::guidance;
use formation::mission::Mission;
use formation::simulate::{initial_vehicles, vehicle_model, SimulationOptions};
use formation_sitl::autopilot::{
    AttitudeSetpoint, Autopilot, AutopilotConfig, AutopilotEvent, Control, FlightMode, PositionSetpoint,
};
use formation_sitl::disturbance::Disturbance;
use formation_sitl::onboard;
use formation_sitl::plant::Wrench;
use formation_sitl::vehicle::{VehicleModel, VehicleState};

const TICK_US: u64 = 1_000;
/// The mission clock starts here: a stream of more than 1 s before the switch to Offboard.
const START_US: u64 = 1_200_000;

/// One physics step of 1 ms under the autopilot's control, after its transitions, as the
/// SITL's world flies it (the PD for a live stream, the hold controller once it is stale).
fn step(
    model: &VehicleModel,
    autopilot: &mut Autopilot,
    state: &mut VehicleState,
    now_us: u64,
) -> Option<AutopilotEvent> {
    let event = autopilot.update(now_us, &state.body, false);
    let control = autopilot.control(now_us);
    assert_ne!(control, Control::Idle, "disarmed in flight");
    onboard::fly(model, &model.gains, state, &control, now_us, &Wrench::default(), TICK_US as f64 * 1e-6);
    event
}

/// The worst altitude loss over every cut, m; panics on a loss of 0.1 m or more, or a
/// failsafe that does not come at the loss timeout.
fn cut_every(mission_file: &str, cuts: std::ops::Range<u64>, every: usize) -> (f64, usize) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config").join(mission_file);
    let mission = Mission::load(&path).unwrap();
    let mut options = SimulationOptions::from_mission(&mission);
    options.disturbance = Disturbance::None; // as the SITL of tests/fly/kill.rs
    let model = vehicle_model(&mission, &options).unwrap();
    let gains = &mission.guidance.gains;
    let mut worst_drop_m: f64 = 0.0;
    let mut checked = 0;
    for mut vehicle in initial_vehicles(&mission, &model) {
        let mut autopilot = Autopilot::new(AutopilotConfig::default(), &vehicle.state.body);
        let ground = vehicle.state.body;
        for t_us in (0..=START_US).step_by(20_000) {
            let hold = PositionSetpoint { position_m: ground.position_m, yaw_rad: Some(0.0), time_boot_ms: 0 };
            autopilot.accept_position_setpoint(t_us, hold, &ground);
        }
        autopilot.arm_disarm(true, false, START_US, &ground, true);
        autopilot.set_mode(FlightMode::Offboard, START_US, &ground, true);
        assert_eq!(autopilot.mode(), FlightMode::Offboard);

        for tick in 0..cuts.end {
            let now_us = START_US + tick * TICK_US;
            let command = guidance::command(&vehicle.reference.at(tick as f64 * 1e-3), &vehicle.state.body, gains);
            let time_boot_ms = (now_us / 1000) as u32;
            let position = PositionSetpoint { position_m: command.position_m, yaw_rad: None, time_boot_ms };
            autopilot.accept_position_setpoint(now_us, position, &vehicle.state.body);
            autopilot.accept_attitude_setpoint(now_us, AttitudeSetpoint { mrp: command.attitude_mrp, time_boot_ms });
            step(&model, &mut autopilot, &mut vehicle.state, now_us);
            if !cuts.contains(&tick) || (tick - cuts.start) % every as u64 != 0 {
                continue;
            }
            // The stream stops here: 1.6 s without setpoints, as in tests/fly/kill.rs.
            let (mut cut_autopilot, mut cut_state) = (autopilot.clone(), vehicle.state.clone());
            let cut_z_m = cut_state.body.position_m.z;
            let mut lowest_m = cut_z_m;
            let mut lost_after_ms = None;
            for k in 1..=1_600u64 {
                let event = step(&model, &mut cut_autopilot, &mut cut_state, now_us + k * TICK_US);
                if event == Some(AutopilotEvent::OffboardLost) {
                    lost_after_ms = Some(k);
                }
                lowest_m = lowest_m.min(cut_state.body.position_m.z);
            }
            let drop_m = cut_z_m - lowest_m;
            assert!(
                drop_m < 0.1,
                "{mission_file}: vehicle {} cut at tick {tick} (z {cut_z_m:.3} m) fell {drop_m:.3} m to {lowest_m:.3} m",
                vehicle.id
            );
            let lost_ms =
                lost_after_ms.unwrap_or_else(|| panic!("vehicle {} cut at tick {tick}: no failsafe", vehicle.id));
            assert!((1_000..=1_002).contains(&lost_ms), "offboard loss {lost_ms} ms after the cut");
            assert_eq!(cut_autopilot.mode(), FlightMode::Hold);
            worst_drop_m = worst_drop_m.max(drop_m);
            checked += 1;
        }
    }
    (worst_drop_m, checked)
}

#[test]
fn a_stream_cut_at_any_tick_of_the_short_climb_leaves_the_vehicle_holding_in_the_air() {
    // The climb to 2 m: from 0.8 s (z ≈ 0.1 m) to 2.6 s (z ≈ 1.9 m), every tick.
    let (worst_drop_m, checked) = cut_every("short.toml", 800..2600, 1);
    assert_eq!(checked, 3 * 1800);
    eprintln!("short.toml: {checked} cuts, worst drop {:.1} mm", worst_drop_m * 1e3);
}

#[test]
fn a_stream_cut_anywhere_in_the_paper_mission_leaves_the_vehicle_holding_in_the_air() {
    // The whole 12 s flight, every 4th tick (the sign pattern changes every tick).
    let (worst_drop_m, checked) = cut_every("paper.toml", 100..12_000, 4);
    assert_eq!(checked, 3 * 2975);
    eprintln!("paper.toml: {checked} cuts, worst drop {:.1} mm", worst_drop_m * 1e3);
}
