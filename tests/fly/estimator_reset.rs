//! An estimator reset mid-flight (the SITL's `estimator-reset` fault: vehicle 1's estimate
//! jumps 0.5 m east and turns 10° at mission t ≈ 6 s), in lockstep on the paper mission, on
//! this project's firmware at 1 kHz and on the PX4 firmware at 100 Hz: ODOMETRY's
//! `reset_counter` re-baselines the innovation gate, so the flight completes with no vehicle
//! lost and no sample refused, the reset is counted once, and once the law has flown the
//! vehicle back onto its reference the shape error is millimetre-level again.

use formation::daemon::handshake::px4_checklist_params;
use formation::daemon::FlyOutcome;
use formation::mission::AutopilotKind;
use formation::record::TraceFormat;
use formation::sitl_world::SitlOptions;
use formation_sitl::faults::ScriptedFault;
use formation_sitl::px4::Firmware;
use nalgebra::Vector3;

use crate::common;

/// The reset, SITL time: the paper mission's t = 0 comes 6.28-6.29 s after the lockstep
/// clock starts (preflight and arming), so this is mission t ≈ 6 s.
const RESET_AT_S: f64 = 12.29;
/// The jump the vehicle's estimate makes, ENU m, and its heading turn, degrees.
const JUMP_M: [f64; 3] = [0.5, 0.0, 0.0];
const YAW_DEG: f64 = 10.0;
/// The transient: the law's error decays with a time constant of about 1 s (its gains K1-K3
/// of 1.32, 1.1, 0.88 on the position), so 0.5 m takes about 4.7 s to fall below 5 mm.
const TRANSIENT_S: f64 = 5.0;

/// Shape error over the trace: at each instant, the largest `| |p_i − p_j| − |ref_i − ref_j| |`
/// over the pairs (the reference distances are the formation's desired ones), with its time.
fn shape_errors(trace: &str) -> Vec<(f64, f64)> {
    let mut rows: Vec<(f64, Vector3<f64>, Vector3<f64>)> = Vec::new();
    for line in trace.lines().skip(1) {
        let f: Vec<f64> = line.split(',').take(18).map(|x| x.parse().unwrap_or(f64::NAN)).collect();
        rows.push((f[0], Vector3::new(f[2], f[3], f[4]), Vector3::new(f[15], f[16], f[17])));
    }
    rows.chunk_by(|a, b| a.0 == b.0)
        .map(|instant| {
            let mut worst = 0.0f64;
            for (i, a) in instant.iter().enumerate() {
                for b in &instant[i + 1..] {
                    worst = worst.max(((a.1 - b.1).norm() - (a.2 - b.2).norm()).abs());
                }
            }
            (instant[0].0, worst)
        })
        .collect()
}

/// Flies the paper mission in lockstep with the reset scripted, checks what both sides saw,
/// and returns (the reset's mission time, the peak shape error, the largest one after the
/// transient), m.
fn fly_with_a_reset(firmware: Firmware, test: &str) -> (f64, f64, f64) {
    let mut mission = common::mission("paper.toml");
    let script =
        vec![ScriptedFault::EstimatorReset { system_id: 1, at_s: RESET_AT_S, position_m: JUMP_M, yaw_deg: YAW_DEG }];
    let mut sitl = SitlOptions { lockstep: true, disturbance: true, script, ..SitlOptions::ephemeral() };
    let mut rate_hz = mission.guidance.rate_hz;
    if firmware == Firmware::Px4 {
        mission.set_autopilot(AutopilotKind::Px4);
        sitl.firmware = Firmware::Px4;
        sitl.px4_params = px4_checklist_params(&mission);
        rate_hz = 100.0;
    }
    let flown = common::fly(
        &mission,
        sitl,
        |o| {
            o.rate_hz = rate_hz;
            o.trace_format = TraceFormat::Csv;
        },
        |_| {},
        test,
    );
    let FlyOutcome::Completed { losses, .. } = &flown.report.outcome else {
        panic!("{test}: expected the mission to complete: {}", flown.report.outcome)
    };
    assert!(losses.is_empty(), "{test}: {losses:?}");
    let links = &flown.report.links.vehicles;
    let resets: Vec<u64> = links.iter().map(|v| v.counters.estimator_resets).collect();
    assert_eq!(resets, [1, 0, 0], "{test}: {:?}", links[0].counters.last_estimator_reset);
    let seen = links[0].counters.last_estimator_reset.as_deref().unwrap_or_default();
    assert!(seen.contains("(0.500 m), attitude turned by 10.00°"), "{test}: {seen}");
    assert!(links.iter().all(|v| v.counters.gate_rejections == 0), "{test}: a sample was refused");
    let start_s = links[0].vehicle_time_at_start_us.expect("vehicle clock at t = 0") as f64 * 1e-6;
    let reset_s = RESET_AT_S - start_s;
    assert!((5.9..6.1).contains(&reset_s), "{test}: the reset came at mission t = {reset_s} s");
    let trace = std::fs::read_to_string(flown.report.out_dir.join("trace.csv")).unwrap();
    if firmware == Firmware::Formation {
        assert_moved_by_the_jump(&flown, &mission, &trace, reset_s, test);
    }
    let errors = shape_errors(&trace);
    let peak = errors.iter().filter(|(t, _)| *t >= reset_s).map(|e| e.1).fold(0.0, f64::max);
    let after: Vec<f64> = errors.iter().filter(|(t, _)| *t >= reset_s + TRANSIENT_S).map(|e| e.1).collect();
    assert!(after.len() > 100, "{test}: {} samples after the transient", after.len());
    let settled = after.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "{test}: reset at mission t = {reset_s:.3} s; shape error peak {:.1} mm, max from {TRANSIENT_S} s after {:.3} mm",
        peak * 1e3,
        settled * 1e3
    );
    (reset_s, peak, settled)
}

/// The vehicle flew its estimate onto the reference, so it really moved: its true final
/// position (the SITL's) is the final reference taken back through the reset, the estimate
/// frame turned by the yaw about vehicle 1's position at the reset (the trace's last sample
/// before it) and moved by the jump. This project's firmware only: the snapshot comes after
/// the flight, and the PX4 firmware flies the last setpoint open loop for up to
/// `COM_OF_LOSS_T` once the stream ends (8.6 and 14 cm from the figure in two runs), where
/// this project's holds its pose.
fn assert_moved_by_the_jump(
    flown: &common::Flown,
    mission: &formation::mission::Mission,
    trace: &str,
    reset_s: f64,
    test: &str,
) {
    let pivot = trace
        .lines()
        .skip(1)
        .map(|line| line.split(',').take(5).map(|x| x.parse().unwrap_or(f64::NAN)).collect::<Vec<f64>>())
        .filter(|f| f[1] == 1.0 && f[0] < reset_s)
        .last()
        .map(|f| Vector3::new(f[2], f[3], f[4]))
        .expect("a sample of vehicle 1 before the reset");
    let back = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -YAW_DEG.to_radians());
    let final_m = common::expected_finals(mission)[0];
    let expected = back * (final_m - pivot - Vector3::from(JUMP_M)) + pivot;
    let true_m = flown.vehicles[0].state.position_m;
    assert!((true_m - expected).norm() < 0.02, "{test}: vehicle 1 ends at {true_m:?}, expected {expected:?}");
    assert!((true_m - final_m).norm() > 0.1, "{test}: the vehicle did not move");
}

#[test]
fn an_estimator_reset_re_baselines_the_gate_and_the_law_flies_the_jump_out() {
    let _alone = common::alone();
    for (firmware, test) in [(Firmware::Formation, "reset-own"), (Firmware::Px4, "reset-px4")] {
        let (_, peak, settled) = fly_with_a_reset(firmware, test);
        // The companion saw the whole jump, and flew it out.
        assert!((0.45..0.55).contains(&peak), "{test}: peak shape error {peak} m");
        assert!(settled <= 5e-3, "{test}: shape error {} mm after the transient", settled * 1e3);
    }
}
