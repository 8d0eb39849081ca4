//! The `px4` firmware's HOLD under the paper's disturbance (`config/paper.toml`: d_i = ν cos(t +
//! (i-1)π/2), ν = (-0.6, 0.5, -0.4 N, -0.1, 0.08, -0.05 N·m), 1 kg, J = 0.015 I, rotors 0-6 N
//! with 15 ms lag, Euler at 1 ms): PX4's multicopter position control, the multicopter way
//! (level, tilted for lateral force), with PX4's default gains through PX4's allocation of the
//! tilted hexacopter. Flown with the SITL's own step ([`formation_sitl::px4::Px4Vehicle::fly`],
//! what the world calls every tick), no sockets, so every case is exact and fast.
//!
//! What it holds: the largest distance from where HOLD began over 30 s, each of the paper's
//! three vehicles (three disturbance phases), from rest at 10 m, and its largest tilt.

use formation_sitl::autopilot::{Autopilot, AutopilotConfig, FlightMode};
use formation_sitl::disturbance::Disturbance;
use formation_sitl::plant::{apply_ground_contact, GRAVITY_MPS2};
use formation_sitl::px4::{Firmware, Px4Control, Px4Vehicle};
use formation_sitl::vehicle::{ActuatorModel, VehicleModel};
use nalgebra::{UnitQuaternion, Vector3, Vector6};

const DT_US: u64 = 1_000;

/// HOLD from rest at `start` for `duration_us`: the largest distance from `start` and the
/// largest tilt from level, degrees.
fn hold(index: usize, start: Vector3<f64>, duration_us: u64) -> (f64, f64) {
    let model = VehicleModel::reference(ActuatorModel::Rotors);
    let mut px4 = Px4Vehicle::new(&model).expect("fully actuated");
    let mut state = model.initial_state(start, UnitQuaternion::identity());
    let config = AutopilotConfig { firmware: Firmware::Px4, ..AutopilotConfig::default() };
    let mut autopilot = Autopilot::new(config, &state.body);
    autopilot.arm_disarm(true, false, 0, &state.body, false);
    assert_eq!(autopilot.mode(), FlightMode::Hold);
    let disturbance = Disturbance::Cosine {
        amplitude: Vector6::new(-0.6, 0.5, -0.4, -0.1, 0.08, -0.05),
        angular_frequency_radps: 1.0,
        phase_step_rad: std::f64::consts::FRAC_PI_2,
    };
    let (mut worst_m, mut tilt_deg): (f64, f64) = (0.0, 0.0);
    let mut landed = false;
    for step in 0..duration_us / DT_US {
        let now_us = step * DT_US;
        autopilot.update(now_us, &state.body, landed);
        let control = match autopilot.control(now_us) {
            formation_sitl::autopilot::Control::Hold(reference) => Px4Control::Hold(reference),
            other => panic!("HOLD flies the hold reference, not {other:?}"),
        };
        let wrench = disturbance.evaluate(index, now_us as f64 * 1e-6);
        let report = px4.fly(&model, &mut state, &control, now_us, &wrench, DT_US as f64 * 1e-6);
        let up = report.applied.force_n.z + wrench.force_n.z - model.mass.mass_kg * GRAVITY_MPS2;
        landed = apply_ground_contact(&mut state.body, up);
        assert!(state.body.is_finite(), "diverged at {now_us} µs");
        worst_m = worst_m.max((state.body.position_m - start).norm());
        tilt_deg = tilt_deg.max((state.body.attitude * Vector3::z()).z.clamp(-1.0, 1.0).acos().to_degrees());
    }
    (worst_m, tilt_deg)
}

#[test]
fn px4_hold_keeps_every_vehicle_within_three_quarters_of_a_metre_for_30_s() {
    for index in 0..3 {
        let (worst_m, tilt_deg) = hold(index, Vector3::new(4.0, 6.0, 10.0), 30_000_000);
        eprintln!("px4 HOLD, vehicle {}: largest distance {worst_m:.3} m, largest tilt {tilt_deg:.2}°", index + 1);
        assert!(worst_m < 0.75, "vehicle {}: {worst_m:.3} m", index + 1);
        assert!(tilt_deg < 10.0, "vehicle {}: tilted {tilt_deg:.2}°", index + 1);
    }
}
