//! Real autopilots over real UDP with the built-in SITL as stock PX4 (`--autopilot px4`):
//! the handshake refuses, before arming anything, a mission of this project's firmware
//! against it, a vehicle whose gain differs from the mission's, PX4's default offboard-loss
//! action (`COM_OBL_RC_ACT` 0) and a guidance rate above PX4's estimator's; the pair of
//! config/px4-pair.toml flies at 100 Hz in lockstep and lands; the PX4 route flies the
//! paper's mission at 250 Hz in lockstep and in real time, sending only SET_ATTITUDE_TARGET
//! with `thrust_body` in [-1, 1]³ and a unit quaternion (read back from `flight.tlog`), and in
//! lockstep with 5 N rotors, where hover takes half of PX4's z unit.

use formation::daemon::handshake::px4_checklist_params;
use formation::daemon::{FlyOutcome, FlyReport};
use formation::link::codec::{decode_datagram, ATTITUDE_THRUST_BODY_TYPE_MASK};
use formation::mission::{AutopilotKind, Mission};
use formation::sitl_world::SitlOptions;
use formation_sitl::px4::Firmware;
use mavlink::dialects::common::{MavCmd, MavMessage};

use crate::common;

/// What the companion sent, read back from the flight's tlog.
#[derive(Debug, Default)]
struct Sent {
    /// MAV_CMD_COMPONENT_ARM_DISARM commands (first tries and retries).
    arm_commands: usize,
    /// SET_POSITION_TARGET_LOCAL_NED frames.
    position_targets: usize,
    /// SET_ATTITUDE_TARGET frames of the PX4 route (type_mask 39).
    thrust_targets: usize,
    /// Other SET_ATTITUDE_TARGET frames.
    other_attitude_targets: usize,
    /// Largest |thrust_body| component and largest | |q| - 1 |; smallest w.
    largest_thrust: f32,
    largest_norm_error: f32,
    smallest_w: f32,
}

/// Every frame the companion (system 245) wrote to `flight.tlog`: the tlog's 8-byte time
/// stamps between the frames are skipped as bytes that are not MAVLink.
fn sent(report: &FlyReport) -> Sent {
    let bytes = std::fs::read(report.out_dir.join("flight.tlog")).expect("the tlog");
    let mut sent = Sent { smallest_w: 1.0, ..Sent::default() };
    decode_datagram(&bytes, |frame| {
        let Ok(message) = frame.message else { return };
        if frame.header.system_id != 245 {
            return;
        }
        match message {
            MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => sent.arm_commands += 1,
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => sent.position_targets += 1,
            MavMessage::SET_ATTITUDE_TARGET(a) if a.type_mask.bits() == ATTITUDE_THRUST_BODY_TYPE_MASK => {
                sent.thrust_targets += 1;
                let norm = a.q.iter().map(|x| x * x).sum::<f32>().sqrt();
                sent.largest_norm_error = sent.largest_norm_error.max((norm - 1.0).abs());
                sent.smallest_w = sent.smallest_w.min(a.q[0]);
                sent.largest_thrust = a.thrust_body.iter().fold(sent.largest_thrust, |m, t| m.max(t.abs()));
            }
            MavMessage::SET_ATTITUDE_TARGET(_) => sent.other_attitude_targets += 1,
            _ => {}
        }
    });
    sent
}

/// The SITL as PX4 set up for `mission` as docs/PX4.md's checklist sets a real one
/// (`COM_OBL_RC_ACT` 5, the mission's `COM_OF_LOSS_T`), then `params`.
fn px4_sitl(mission: &Mission, lockstep: bool, params: &[&str]) -> SitlOptions {
    let px4_params = px4_checklist_params(mission).into_iter().chain(params.iter().map(|p| p.to_string())).collect();
    SitlOptions { lockstep, firmware: Firmware::Px4, px4_params, ..SitlOptions::ephemeral() }
}

/// PX4's estimator at 250 Hz (`EKF2_PREDICT_US` 4000 µs), which a 250 Hz guidance rate needs.
const EKF_250_HZ: &str = "EKF2_PREDICT_US=4000";

/// Asserts a refusal before arming: exit 2, nothing armed on either side, no ARM sent.
fn assert_refused_before_arming(flown: &common::Flown) -> Vec<String> {
    let FlyOutcome::Refused { problems } = &flown.report.outcome else {
        panic!("expected a refusal: {}", flown.report.outcome)
    };
    assert_eq!(flown.report.outcome.exit_code(), 2);
    assert!(flown.vehicles.iter().all(|v| !v.armed), "a vehicle was armed");
    assert_eq!(sent(&flown.report).arm_commands, 0, "an ARM command was sent");
    problems.clone()
}

#[test]
fn this_projects_mission_against_stock_px4_is_refused_before_arming() {
    let _alone = common::alone();
    let mission = common::mission("paper.toml");
    let flown = common::fly(&mission, px4_sitl(&mission, false, &[]), |_| {}, |_| {}, "px4-refused");
    let problems = assert_refused_before_arming(&flown);
    assert_eq!(problems.len(), 3, "every vehicle is named: {problems:#?}");
    for (k, problem) in problems.iter().enumerate() {
        let who = format!(
            "vehicle {} (PX4 1.15.0; HEARTBEAT autopilot MAV_AUTOPILOT_PX4 (12), type MAV_TYPE_HEXAROTOR (13)) \
             does not answer FMT_PROTO (no PARAM_VALUE): a stock autopilot",
            k + 1
        );
        assert!(problem.starts_with(&who), "{problem}");
        assert!(problem.contains("autopilot = \"px4\""), "{problem}");
    }
    eprintln!("{}", flown.report.outcome);
}

#[test]
fn a_vehicle_whose_k3_y_differs_from_the_missions_is_refused_naming_both() {
    let _alone = common::alone();
    let mission = common::mission("paper.toml");
    let flown = common::fly(
        &mission,
        SitlOptions::ephemeral(),
        |_| {},
        |world| world.vehicles[1].model.gains.k3.y = 4.5,
        "px4-k3y",
    );
    let problems = assert_refused_before_arming(&flown);
    assert_eq!(problems.len(), 1, "{problems:#?}");
    assert!(
        problems[0].starts_with(
            "vehicle 2 (PX4 1.15.0; HEARTBEAT autopilot MAV_AUTOPILOT_PX4 (12), type MAV_TYPE_HEXAROTOR (13)): \
             FMT_K3_Y = 4.5 on the vehicle, 3 in the mission (flight_control.k3[1])"
        ),
        "{}",
        problems[0]
    );
    eprintln!("{}", flown.report.outcome);
}

/// The paper's mission on the PX4 route at 250 Hz against the PX4 SITL: what was sent, and
/// the shape and worst attitude error (rms over vehicles' worst) it flew.
fn fly_px4_route(lockstep: bool, test: &str) -> (common::Flown, Sent) {
    fly_px4_mission(common::mission("paper.toml"), lockstep, test)
}

/// `mission` on the PX4 route at 250 Hz against the PX4 SITL built from it.
fn fly_px4_mission(mut mission: Mission, lockstep: bool, test: &str) -> (common::Flown, Sent) {
    mission.set_autopilot(AutopilotKind::Px4);
    let flown = common::fly(&mission, px4_sitl(&mission, lockstep, &[EKF_250_HZ]), |o| o.rate_hz = 250.0, |_| {}, test);
    assert!(matches!(flown.report.outcome, FlyOutcome::Completed { .. }), "{}", flown.report.outcome);
    let sent = sent(&flown.report);
    assert_eq!((sent.position_targets, sent.other_attitude_targets), (0, 0), "{sent:?}");
    let ticks = flown.report.links.ticks as usize;
    assert!(sent.thrust_targets >= 3 * ticks * 9 / 10, "{} setpoints for {ticks} ticks", sent.thrust_targets);
    assert!(sent.largest_thrust <= 1.0 && sent.largest_norm_error < 1e-6 && sent.smallest_w >= 0.0, "{sent:?}");
    let summary = flown.report.summary.as_ref().expect("a summary");
    eprintln!(
        "{test}: shape error max {:.3} mm rms {:.3} mm; attitude error rms {:?}°, max {:?}°; thrust_body clamped {} times; largest |thrust_body| {:.3}",
        summary.shape_error_max_m.unwrap_or(f64::NAN) * 1e3,
        summary.shape_error_rms_m.unwrap_or(f64::NAN) * 1e3,
        summary.attitude_error_rms_deg,
        summary.attitude_error_max_deg,
        flown.report.links.thrust_body_clamps,
        sent.largest_thrust
    );
    (flown, sent)
}

#[test]
fn the_px4_route_flies_the_paper_mission_in_lockstep_at_250_hz() {
    let _alone = common::alone();
    let (flown, _) = fly_px4_route(true, "px4-route-lockstep");
    let summary = flown.report.summary.as_ref().unwrap();
    let shape_m = summary.shape_error_max_m.unwrap();
    assert!(shape_m <= 5e-3, "shape error {} mm", shape_m * 1e3);
    // PX4's attitude loop (P 6.5 on the quaternion error, rate PID) against the paper's torque
    // disturbance and the reference's turn: a few degrees at most (docs/PX4.md).
    assert!(summary.attitude_error_max_deg.iter().all(|e| *e < 5.0), "{:?}", summary.attitude_error_max_deg);
    common::assert_finals_within(summary, &common::mission("paper.toml"), 5e-3);
    // links.json: level at the start, 1 kg over PX4's 25.46 N z unit of this airframe.
    for vehicle in &flown.report.links.vehicles {
        let hover = vehicle.px4_hover.expect("the PX4 route's hover");
        assert!((hover.thrust_body[2] + 0.3854).abs() < 1e-4 && hover.thrust_body[..2] == [0.0, 0.0], "{hover:?}");
        assert!((hover.clamp_margin[2] - 0.6146).abs() < 1e-4, "{hover:?}");
    }
}

#[test]
fn the_px4_route_flies_the_paper_mission_with_5_n_rotors_in_lockstep() {
    let _alone = common::alone();
    // 5 N rotors in the mission and the SITL's vehicles (CA_ROTORn_CT = 5): hover takes 0.46 of
    // PX4's z unit, where one unit for every axis (the pre-1.14 formula) needed 1.03 of it.
    let mut mission: Mission = common::mission("paper.toml");
    mission.airframe.rotor_max_thrust_n = 5.0;
    let (flown, _) = fly_px4_mission(mission.clone(), true, "px4-route-5n");
    let summary = flown.report.summary.as_ref().unwrap();
    let shape_m = summary.shape_error_max_m.unwrap();
    assert!(shape_m <= 5e-3, "shape error {} mm", shape_m * 1e3);
    common::assert_finals_within(summary, &mission, 5e-3);
    let hover = flown.report.links.vehicles[0].px4_hover.expect("the PX4 route's hover");
    assert!((hover.thrust_body[2] + 0.4624).abs() < 1e-4, "{hover:?}");
}

#[test]
fn the_px4_route_flies_the_paper_mission_in_real_time_at_250_hz() {
    let _alone = common::alone();
    let (flown, _) = fly_px4_route(false, "px4-route-realtime");
    flown.assert_shape_error_within_stall_allowance();
    let summary = flown.report.summary.as_ref().unwrap();
    assert!(summary.attitude_error_max_deg.iter().all(|e| *e < 5.0), "{:?}", summary.attitude_error_max_deg);
}

#[test]
fn px4s_default_offboard_loss_action_is_refused_before_arming_naming_the_fix() {
    let _alone = common::alone();
    let mission = common::mission("px4-pair.toml");
    // PX4's defaults: COM_OBL_RC_ACT 0 (Position mode, Return without RC), EKF2_PREDICT_US 10000.
    let sitl = SitlOptions { lockstep: true, firmware: Firmware::Px4, ..SitlOptions::ephemeral() };
    let flown = common::fly(&mission, sitl, |_| {}, |_| {}, "px4-obl-default");
    let problems = assert_refused_before_arming(&flown);
    assert_eq!(problems.len(), 4, "both vehicles are named, twice: {problems:#?}");
    let action: Vec<&String> = problems.iter().filter(|p| p.contains("COM_OBL_RC_ACT = 0 (Position mode")).collect();
    assert_eq!(action.len(), 2, "{problems:#?}");
    for problem in action {
        assert!(problem.contains("set COM_OBL_RC_ACT to 5 (Hold mode) on the vehicle"), "{problem}");
    }
    // PX4's 1 s of open-loop flight at px4-pair's climb is beyond the 0.3 m the mission allows.
    let timeout_s = formation::daemon::handshake::px4_loss_timeout_for(&mission);
    let timeout: Vec<&String> = problems.iter().filter(|p| p.contains("COM_OF_LOSS_T = 1 s: PX4 flies")).collect();
    assert_eq!(timeout.len(), 2, "{problems:#?}");
    for problem in timeout {
        assert!(problem.contains(&format!("set COM_OF_LOSS_T to {timeout_s:.2} s or less")), "{problem}");
    }
    eprintln!("{}", flown.report.outcome);
}

#[test]
fn a_guidance_rate_above_px4s_estimator_rate_is_refused_before_arming() {
    let _alone = common::alone();
    let mut mission = common::mission("px4-pair.toml");
    mission.guidance.rate_hz = 250.0;
    let flown = common::fly(&mission, px4_sitl(&mission, true, &[]), |o| o.rate_hz = 250.0, |_| {}, "px4-ekf-rate");
    let problems = assert_refused_before_arming(&flown);
    assert_eq!(problems.len(), 2, "{problems:#?}");
    assert!(
        problems[0].contains("EKF2_PREDICT_US = 10000 µs: PX4's estimator, and so its ODOMETRY, runs at 100 Hz"),
        "{}",
        problems[0]
    );
}

#[test]
fn the_px4_pair_mission_flies_in_lockstep_at_100_hz_and_lands() {
    let _alone = common::alone();
    let mission = common::mission("px4-pair.toml");
    let flown = common::fly(&mission, px4_sitl(&mission, true, &[]), |_| {}, |_| {}, "px4-pair");
    assert!(matches!(flown.report.outcome, FlyOutcome::Completed { .. }), "{}", flown.report.outcome);
    let summary = flown.report.summary.as_ref().expect("a summary");
    let shape_m = summary.shape_error_max_m.unwrap();
    eprintln!(
        "px4-pair: shape error max {:.3} mm rms {:.3} mm; attitude error max {:?}°; thrust_body clamped {} times",
        shape_m * 1e3,
        summary.shape_error_rms_m.unwrap_or(f64::NAN) * 1e3,
        summary.attitude_error_max_deg,
        flown.report.links.thrust_body_clamps
    );
    assert!(shape_m <= 5e-3, "shape error {} mm", shape_m * 1e3);
    common::assert_finals_within(summary, &mission, 5e-3);
    for vehicle in &flown.report.links.vehicles {
        assert_eq!(vehicle.px4_hover.expect("the PX4 route's hover").odometry_hz, Some(100.0));
    }
    // summary.json carries the route's clamps as links.json counts them.
    let written: formation::summary::Summary =
        serde_json::from_slice(&std::fs::read(flown.report.out_dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(written.thrust_body_clamps, Some(flown.report.links.thrust_body_clamps));
    // on_complete = "land": both on the ground and disarmed when fly returns.
    for v in &flown.vehicles {
        assert!(!v.armed && v.landed, "vehicle {} armed {} landed {}", v.system_id, v.armed, v.landed);
    }
}

/// Every SET_ATTITUDE_TARGET the companion sent to vehicle `target`: its `time_boot_ms`.
fn attitude_targets_to(report: &FlyReport, target: u8) -> Vec<u32> {
    let bytes = std::fs::read(report.out_dir.join("flight.tlog")).expect("the tlog");
    let mut times = Vec::new();
    decode_datagram(&bytes, |frame| match frame.message {
        Ok(MavMessage::SET_ATTITUDE_TARGET(a)) if frame.header.system_id == 245 && a.target_system == target => {
            times.push(a.time_boot_ms)
        }
        _ => {}
    });
    times
}

#[test]
fn a_px4_vehicle_lost_by_its_link_is_sent_nothing_again_and_holds() {
    let _alone = common::alone();
    let mut mission = common::mission("px4-pair.toml");
    mission.fly.on_vehicle_lost = formation::mission::OnVehicleLost::Continue;
    // Vehicle 2's link down for 0.9 s during the climb (SITL time; the mission starts about
    // 6.3 s in): lost 0.2 s after, back within PX4's COM_OF_LOSS_T of 1 s.
    let mut sitl = px4_sitl(&mission, false, &[]);
    sitl.script = vec![formation_sitl::faults::ScriptedFault::LinkDown { system_id: 2, from_s: 10.3, to_s: 11.2 }];
    let flown = common::fly(&mission, sitl, |_| {}, |_| {}, "px4-lost");
    let loss = flown.report.links.losses.first().expect("vehicle 2 lost").clone();
    assert_eq!(loss.vehicle, 2, "{loss:?}");
    let start_us = flown.report.links.vehicles[1].vehicle_time_at_start_us.expect("vehicle clock at t = 0");
    let lost_ms = (start_us as f64 * 1e-3 + loss.detected_at_s * 1e3) as u32;
    let to_lost = attitude_targets_to(&flown.report, 2);
    let after: Vec<u32> = to_lost.iter().copied().filter(|t| *t > lost_ms).collect();
    assert!(
        after.is_empty(),
        "{} setpoints to vehicle 2 after its loss at {lost_ms} ms: {:?}",
        after.len(),
        &after[..after.len().min(5)]
    );
    // Vehicle 1 flew on to the mission's end, 12 s, about 8 s of setpoints after the loss.
    let to_other = attitude_targets_to(&flown.report, 1);
    assert!(to_other.iter().filter(|t| **t > lost_ms).count() >= 700, "{} to vehicle 1", to_other.len());
    // Vehicle 2 stayed in PX4's offboard-loss action (Hold) and came down only when told to land.
    let v2 = &flown.vehicles[1];
    assert!(!v2.armed && v2.landed, "vehicle 2 armed {} landed {}", v2.armed, v2.landed);
    eprintln!("{}", flown.report.outcome);
}
