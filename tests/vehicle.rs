//! The vehicle model seen from the companion's side: hover equilibrium with the rotor model,
//! the PD closed loop's step response (MATH.md section 3: `s² + 2s + 1` for the paper's
//! K1, K2), and the allocation's wrench round trip at an arbitrary attitude.

use std::path::Path;

use formation::mission::Mission;
use formation_sitl::attitude::mrp_principal;
use formation_sitl::plant::{Integrator, Wrench};
use formation_sitl::vehicle::{ActuatorModel, VehicleModel};
use nalgebra::{UnitQuaternion, Vector3};

fn model(actuators: ActuatorModel) -> VehicleModel {
    let mission = Mission::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap();
    VehicleModel::new(mission.airframe, mission.pd_gains, actuators, Integrator::Euler).unwrap()
}

#[test]
fn hover_is_an_equilibrium_with_rotors() {
    let model = model(ActuatorModel::Rotors);
    let home = Vector3::new(1.0, 2.0, 5.0);
    let mut state = model.initial_state(home, UnitQuaternion::identity());
    for _ in 0..10_000 {
        model.step(&mut state, &home, &Vector3::zeros(), &Wrench::default(), 1e-3);
    }
    assert!((state.body.position_m - home).norm() < 1e-9, "{:?}", state.body.position_m);
    assert!(state.body.velocity_mps.norm() < 1e-9);
    assert!(state.body.attitude.angle() < 1e-9);
}

#[test]
fn pd_position_step_is_critically_damped() {
    // K1 = 1, K2 = 2: x(t) = 1 - e^{-t}(1 + t) for a unit step, with ideal actuators.
    let mut model = model(ActuatorModel::Ideal);
    model.integrator = Integrator::Rk4;
    let mut state = model.initial_state(Vector3::new(0.0, 0.0, 5.0), UnitQuaternion::identity());
    let target = Vector3::new(1.0, 0.0, 5.0);
    let dt = 1e-3;
    for k in 1..=4000 {
        model.step(&mut state, &target, &Vector3::zeros(), &Wrench::default(), dt);
        let t = k as f64 * dt;
        let expected = 1.0 - (-t).exp() * (1.0 + t);
        // The PD is held over each 1 ms step (zero-order hold): O(dt) deviation.
        assert!(
            (state.body.position_m.x - expected).abs() < 2e-3,
            "t = {t}: {} vs {expected}",
            state.body.position_m.x
        );
    }
}

#[test]
fn attitude_step_settles_on_the_commanded_mrp() {
    let model = model(ActuatorModel::Rotors);
    let home = Vector3::new(0.0, 0.0, 5.0);
    let mut state = model.initial_state(home, UnitQuaternion::identity());
    let target = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.3);
    let p = mrp_principal(&target);
    // The PD acts on the MRP, and ṗ ≈ ω/4 near zero: the attitude loop is
    // s² + K4 s + K3/4 = s² + 3s + 0.75, whose slow pole at -0.275/s sets the time scale
    // (one reason the PD alone cannot hold the paper's disturbance). 40 s ≈ 11 time constants.
    for _ in 0..40_000 {
        model.step(&mut state, &home, &p, &Wrench::default(), 1e-3);
    }
    let error = (state.body.attitude.inverse() * target).angle();
    assert!(error < 1e-4, "error {error} rad, position {:?}", state.body.position_m);
}

#[test]
fn allocation_round_trip_at_any_attitude() {
    let model = model(ActuatorModel::Rotors);
    let attitude = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0);
    let wrench = Wrench { force_n: Vector3::new(0.5, -0.3, 9.0), torque_nm: Vector3::new(0.05, 0.02, -0.04) };
    let thrusts = model.rotor_commands_n(&wrench, &attitude);
    let back = model.wrench_of_thrusts(&thrusts, &attitude);
    assert!((back.force_n - wrench.force_n).norm() < 1e-12 && (back.torque_nm - wrench.torque_nm).norm() < 1e-12);
}
