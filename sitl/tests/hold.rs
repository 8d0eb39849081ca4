//! Vehicles that survive their companion: the onboard hold controller under the paper's
//! disturbance (`config/paper.toml`: d_i = ν cos(t + (i-1)π/2), ν = (-0.6, 0.5, -0.4 N,
//! -0.1, 0.08, -0.05 N·m), 1 kg, J = 0.015 I, rotors 0-6 N with 15 ms lag, Euler at 1 ms).
//!
//! Flown with the SITL's own step functions ([`formation_sitl::onboard::fly`] is what the world
//! calls every tick), without sockets or a clock, so every case is exact and fast:
//! - from rest at 10 m, level and at the paper's formation attitude (Euler 1-2-3 20°, 5°,
//!   10°), each of the paper's three vehicles (three disturbance phases): HOLD begins at t = 0
//!   and the largest distance from where the vehicle was over 30 s must stay below 0.5 m;
//! - from a moving start (2 m/s east, north, up, down and diagonally): the reference brakes to
//!   the stopping point (0.67 m further at 3 m/s²) and the largest distance from that point
//!   after the braking, to 30 s, must stay below 0.5 m;
//! - a stale stream: an Offboard stream that stops, held by the same controller, then HOLD
//!   at the loss timeout, as after a kill -9 of the companion;
//! - LAND from 10 m: 0.5 m/s down under the disturbance, disarmed at touchdown.

use formation_sitl::attitude::quaternion_from_euler123;
use formation_sitl::autopilot::{
    AttitudeSetpoint, Autopilot, AutopilotConfig, AutopilotEvent, FlightMode, PositionSetpoint,
};
use formation_sitl::disturbance::Disturbance;
use formation_sitl::onboard;
use formation_sitl::plant::{apply_ground_contact, GRAVITY_MPS2};
use formation_sitl::vehicle::{ActuatorModel, VehicleModel, VehicleState};
use nalgebra::{UnitQuaternion, Vector3, Vector6};

const DT_US: u64 = 1_000;
const HOLD_US: u64 = 30_000_000;

fn paper_disturbance() -> Disturbance {
    Disturbance::Cosine {
        amplitude: Vector6::new(-0.6, 0.5, -0.4, -0.1, 0.08, -0.05),
        angular_frequency_radps: 1.0,
        phase_step_rad: std::f64::consts::FRAC_PI_2,
    }
}

/// One vehicle flown as the SITL's world flies it.
struct Flight {
    model: VehicleModel,
    autopilot: Autopilot,
    state: VehicleState,
    disturbance: Disturbance,
    vehicle_index: usize,
    now_us: u64,
    landed: bool,
}

impl Flight {
    /// Vehicle `index` (0-based) at `position_m` with `attitude` and `velocity_mps`, rotors at
    /// hover, armed in HOLD at t = 0.
    fn armed_in_hold(
        index: usize,
        position_m: Vector3<f64>,
        attitude: UnitQuaternion<f64>,
        velocity_mps: Vector3<f64>,
    ) -> Self {
        let model = VehicleModel::reference(ActuatorModel::Rotors);
        let mut state = model.initial_state(position_m, attitude);
        state.body.velocity_mps = velocity_mps;
        let mut autopilot = Autopilot::new(AutopilotConfig::default(), &state.body);
        autopilot.arm_disarm(true, false, 0, &state.body, false);
        assert_eq!(autopilot.mode(), FlightMode::Hold);
        Flight {
            model,
            autopilot,
            state,
            disturbance: paper_disturbance(),
            vehicle_index: index,
            now_us: 0,
            landed: false,
        }
    }

    /// One physics step, in the world's order: transitions, then control, plant, ground.
    fn step(&mut self) -> Option<AutopilotEvent> {
        let event = self.autopilot.update(self.now_us, &self.state.body, self.landed);
        let wrench_d = self.disturbance.evaluate(self.vehicle_index, self.now_us as f64 * 1e-6);
        let control = self.autopilot.control(self.now_us);
        let gains = self.model.gains;
        let report =
            onboard::fly(&self.model, &gains, &mut self.state, &control, self.now_us, &wrench_d, DT_US as f64 * 1e-6);
        let up = report.applied.force_n.z + wrench_d.force_n.z - self.model.mass.mass_kg * GRAVITY_MPS2;
        self.landed = apply_ground_contact(&mut self.state.body, up);
        self.now_us += DT_US;
        event
    }

    /// Flies until `until_us`; the largest distance from `point` from `from_us` on.
    fn worst_distance(&mut self, point: Vector3<f64>, from_us: u64, until_us: u64) -> f64 {
        let mut worst: f64 = 0.0;
        while self.now_us < until_us {
            self.step();
            if self.now_us >= from_us {
                worst = worst.max((self.state.body.position_m - point).norm());
            }
            assert!(self.state.body.is_finite(), "diverged at {} µs", self.now_us);
        }
        worst
    }
}

#[test]
fn from_rest_at_ten_metres_every_vehicle_holds_within_half_a_metre_for_30_s() {
    let formation_attitude = quaternion_from_euler123(20f64.to_radians(), 5f64.to_radians(), 10f64.to_radians());
    let mut worst_overall: f64 = 0.0;
    for (name, attitude) in [("level", UnitQuaternion::identity()), ("formation attitude", formation_attitude)] {
        for index in 0..3 {
            let start = Vector3::new(4.0, 6.0, 10.0);
            let mut flight = Flight::armed_in_hold(index, start, attitude, Vector3::zeros());
            let worst = flight.worst_distance(start, 0, HOLD_US);
            let tilt = flight.state.body.attitude.angle_to(&attitude).to_degrees();
            eprintln!(
                "{name}, vehicle {}: largest distance over 30 s {worst:.3} m, attitude error at 30 s {tilt:.2}°",
                index + 1
            );
            assert!(worst < 0.5, "{name}, vehicle {}: {worst:.3} m from where it was", index + 1);
            assert!(tilt < 2.0, "{name}, vehicle {}: attitude {tilt:.2}° off", index + 1);
            worst_overall = worst_overall.max(worst);
        }
    }
    eprintln!("from rest: worst {worst_overall:.3} m");
}

#[test]
fn from_two_metres_per_second_it_stops_and_holds_within_half_a_metre_of_the_stopping_point() {
    let diagonal = Vector3::new(1.0, 1.0, 1.0).normalize();
    let directions = [Vector3::x(), Vector3::y(), Vector3::z(), -Vector3::z(), diagonal, -diagonal];
    let mut worst_overall: f64 = 0.0;
    for direction in directions {
        for index in 0..3 {
            let start = Vector3::new(4.0, 6.0, 10.0);
            let velocity = direction * 2.0;
            let mut flight = Flight::armed_in_hold(index, start, UnitQuaternion::identity(), velocity);
            // 2 m/s braked at 3 m/s²: 0.67 s, the stopping point 0.67 m ahead.
            let stop = start + velocity * (2.0 / (2.0 * 3.0));
            let braking_us = 666_667;
            let worst = flight.worst_distance(stop, braking_us, HOLD_US);
            eprintln!(
                "2 m/s along {:?}, vehicle {}: largest distance from the stopping point after braking {worst:.3} m",
                direction.as_slice(),
                index + 1
            );
            assert!(worst < 0.5, "2 m/s along {direction:?}, vehicle {}: {worst:.3} m", index + 1);
            worst_overall = worst_overall.max(worst);
        }
    }
    eprintln!("from 2 m/s: worst {worst_overall:.3} m");
}

#[test]
fn a_stale_stream_is_held_by_the_same_controller_then_hold_at_the_loss_timeout() {
    let start = Vector3::new(4.0, 6.0, 10.0);
    let mut flight = Flight::armed_in_hold(0, start, UnitQuaternion::identity(), Vector3::zeros());
    flight.autopilot = Autopilot::new(AutopilotConfig::default(), &flight.state.body);
    // A 1 kHz stream of the current pose for 1.2 s (so Offboard may be selected), then silence.
    let setpoint =
        |t_us: u64| PositionSetpoint { position_m: start, yaw_rad: Some(0.0), time_boot_ms: (t_us / 1000) as u32 };
    while flight.now_us < 1_200_000 {
        let (t, body) = (flight.now_us, flight.state.body);
        flight.autopilot.accept_position_setpoint(t, setpoint(t), &body);
        flight
            .autopilot
            .accept_attitude_setpoint(t, AttitudeSetpoint { mrp: Vector3::zeros(), time_boot_ms: (t / 1000) as u32 });
        if t == 0 {
            flight.autopilot.arm_disarm(true, false, 0, &body, false);
        }
        if t == 1_100_000 {
            flight.autopilot.set_mode(FlightMode::Offboard, t, &body, false);
        }
        flight.step();
    }
    assert_eq!(flight.autopilot.mode(), FlightMode::Offboard);
    let cut = flight.state.body.position_m;
    let mut lost_at_us = None;
    let mut worst: f64 = 0.0;
    while flight.now_us < 1_200_000 + HOLD_US {
        if flight.step() == Some(AutopilotEvent::OffboardLost) {
            lost_at_us = Some(flight.now_us - DT_US);
        }
        worst = worst.max((flight.state.body.position_m - cut).norm());
    }
    let lost_after_us = lost_at_us.expect("the failsafe") - 1_199_000;
    eprintln!("stream cut: HOLD {lost_after_us} µs after the last setpoint, largest distance over 30 s {worst:.3} m");
    assert!((1_000_000..=1_001_000).contains(&lost_after_us), "HOLD at the 1.0 s timeout, not {lost_after_us} µs");
    assert_eq!(flight.autopilot.mode(), FlightMode::Hold);
    assert!(flight.autopilot.critical());
    assert!(worst < 0.5, "{worst:.3} m from the cut");
}

#[test]
fn land_descends_at_half_a_metre_per_second_under_the_disturbance_and_disarms_on_touchdown() {
    let start = Vector3::new(4.0, 6.0, 10.0);
    let mut flight = Flight::armed_in_hold(1, start, UnitQuaternion::identity(), Vector3::zeros());
    let body = flight.state.body;
    flight.autopilot.set_mode(FlightMode::Land, 0, &body, false);
    let mut touchdown_us = None;
    let mut speeds = Vec::new();
    let mut drift: f64 = 0.0;
    while flight.now_us < 40_000_000 && touchdown_us.is_none() {
        if flight.step() == Some(AutopilotEvent::LandedAndDisarmed) {
            touchdown_us = Some(flight.now_us);
        }
        let z = flight.state.body.position_m.z;
        if (2.0..8.0).contains(&z) {
            speeds.push(-flight.state.body.velocity_mps.z);
        }
        let horizontal = flight.state.body.position_m - start;
        drift = drift.max(Vector3::new(horizontal.x, horizontal.y, 0.0).norm());
    }
    let touchdown_s = touchdown_us.expect("touches down and disarms") as f64 * 1e-6;
    let mean = speeds.iter().sum::<f64>() / speeds.len() as f64;
    let spread = speeds.iter().map(|v| (v - 0.5).abs()).fold(0.0, f64::max);
    eprintln!("land: touchdown at {touchdown_s:.2} s, mean descent {mean:.3} m/s (±{spread:.3}) from 8 m to 2 m, drift {drift:.3} m");
    assert!((mean - 0.5).abs() < 0.01, "descends at {mean:.3} m/s");
    assert!(spread < 0.1, "speed within 0.1 m/s of 0.5: {spread:.3}");
    assert!((19.5..21.5).contains(&touchdown_s), "10 m at 0.5 m/s: about 20 s, not {touchdown_s:.2} s");
    assert!(!flight.autopilot.armed() && flight.landed);
    assert!(drift < 0.5, "drifted {drift:.3} m sideways");
}
