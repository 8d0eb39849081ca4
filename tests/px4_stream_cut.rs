//! The PX4 route's stream cut, flown by the SITL's PX4 firmware: the paper's GSMC and the
//! route's position PD fly a vehicle through SET_ATTITUDE_TARGET (`q̂` and `thrust_body`, as
//! `formation fly --autopilot px4` sends them) during config/short.toml's climb, the stream
//! stops after tick N, and PX4's rule applies: the last attitude and `thrust_body` are flown
//! on, open loop, until `COM_OF_LOSS_T` (1 s), then the failsafe (`COM_OBL_RC_ACT` 5, Hold).
//! Every tick of the climb is cut; the worst distance a vehicle moves from where it was cut
//! before the failsafe is printed (`cargo test --test px4_stream_cut -- --nocapture`) and
//! recorded in docs/PX4.md.

use formation::guidance;
use formation::mission::Mission;
use formation::simulate::{initial_vehicles, vehicle_model, SimulationOptions};
use formation_sitl::attitude::mrp_principal;
use formation_sitl::autopilot::{
    AttitudeSetpoint, Autopilot, AutopilotConfig, AutopilotEvent, Control, FlightMode, OffboardLossAction,
};
use formation_sitl::disturbance::Disturbance;
use formation_sitl::frames::swap_vector;
use formation_sitl::plant::{Wrench, GRAVITY_MPS2};
use formation_sitl::px4::{Firmware, Px4Control, Px4Vehicle};
use formation_sitl::vehicle::{VehicleModel, VehicleState};
use nalgebra::{UnitQuaternion, Vector3};

const TICK_US: u64 = 1_000;
/// The mission clock starts here: a stream of more than 1 s before the switch to Offboard.
const START_US: u64 = 1_200_000;

/// The last SET_ATTITUDE_TARGET as the PX4 firmware flies it: attitude (body RFU → ENU) and
/// normalised FRD thrust.
type Sent = (UnitQuaternion<f64>, Vector3<f64>);

/// One 1 ms physics step of the PX4 firmware under the autopilot, after its transitions.
fn step(
    model: &VehicleModel,
    px4: &mut Px4Vehicle,
    autopilot: &mut Autopilot,
    state: &mut VehicleState,
    sent: &Sent,
    now_us: u64,
) -> Option<AutopilotEvent> {
    let event = autopilot.update(now_us, &state.body, false);
    let control = match autopilot.control(now_us) {
        Control::Pd { .. } => Px4Control::Attitude { attitude: sent.0, thrust_frd: sent.1 },
        Control::Hold(reference) => Px4Control::Hold(reference),
        Control::Idle => panic!("disarmed in flight"),
    };
    px4.fly(model, state, &control, now_us, &Wrench::default(), TICK_US as f64 * 1e-6);
    event
}

/// What the cuts of one run did, each measured from the cut point.
struct Cuts {
    /// The farthest a vehicle moved before the failsafe, m.
    worst_m: f64,
    /// The most height lost before the failsafe, m.
    worst_drop_m: f64,
    /// The farthest a vehicle moved until `settle_ms` after the cut, PX4's Hold braking it, m.
    worst_settled_m: f64,
    /// How many cuts.
    checked: usize,
}

/// Every `every`-th tick of `cuts`, cut with `COM_OF_LOSS_T` = `loss_timeout_s`, and followed for
/// `settle_ms` after the failsafe.
fn cut_every(cuts: std::ops::Range<u64>, every: u64, loss_timeout_s: f64, settle_ms: u64) -> Cuts {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/short.toml");
    let mission = Mission::load(&path).unwrap();
    let mut options = SimulationOptions::from_mission(&mission);
    options.disturbance = Disturbance::None;
    let model = vehicle_model(&mission, &options).unwrap();
    let gains = &mission.guidance.gains;
    let (k1, k2, mass_kg) = (mission.pd_gains.k1, mission.pd_gains.k2, model.mass.mass_kg);
    let mut out = Cuts { worst_m: 0.0, worst_drop_m: 0.0, worst_settled_m: 0.0, checked: 0 };
    for mut vehicle in initial_vehicles(&mission, &model) {
        let mut px4 = Px4Vehicle::new(&model).expect("short.toml's airframe is fully actuated");
        let unit_n = px4.allocation.thrust_unit_n();
        let config = AutopilotConfig {
            firmware: Firmware::Px4,
            offboard_loss_action: OffboardLossAction::Hold,
            offboard_loss_timeout_s: loss_timeout_s,
            ..AutopilotConfig::default()
        };
        let ground = vehicle.state.body;
        let mut autopilot = Autopilot::new(config, &ground);
        let level = AttitudeSetpoint { mrp: mrp_principal(&ground.attitude), time_boot_ms: 0 };
        for t_us in (0..=START_US).step_by(20_000) {
            autopilot.accept_attitude_setpoint(t_us, level);
        }
        autopilot.arm_disarm(true, false, START_US, &ground, true);
        autopilot.set_mode(FlightMode::Offboard, START_US, &ground, true);
        assert_eq!(autopilot.mode(), FlightMode::Offboard);
        for tick in 0..cuts.end {
            let now_us = START_US + tick * TICK_US;
            let reference = vehicle.reference.at(tick as f64 * 1e-3);
            let command = guidance::command(&reference, &vehicle.state.body, gains);
            // The route's position PD at the measured state, in body FRD, normalised.
            let body = &vehicle.state.body;
            let force_n = (Vector3::z() * GRAVITY_MPS2 + k1.component_mul(&(command.position_m - body.position_m))
                - k2.component_mul(&body.velocity_mps))
                * mass_kg;
            let thrust = swap_vector(&body.attitude.inverse_transform_vector(&force_n)).component_div(&unit_n);
            let sent: Sent = (reference.attitude, thrust.map(|t| t.clamp(-1.0, 1.0)));
            let time_boot_ms = (now_us / 1000) as u32;
            autopilot.accept_attitude_setpoint(now_us, AttitudeSetpoint { mrp: mrp_principal(&sent.0), time_boot_ms });
            step(&model, &mut px4, &mut autopilot, &mut vehicle.state, &sent, now_us);
            if !cuts.contains(&tick) || (tick - cuts.start) % every != 0 {
                continue;
            }
            let (mut cut_px4, mut cut_autopilot, mut cut_state) =
                (px4.clone(), autopilot.clone(), vehicle.state.clone());
            let cut_m = cut_state.body.position_m;
            let (mut farthest_m, mut lowest_m, mut settled_m) = (0.0f64, cut_m.z, 0.0f64);
            let mut lost_after_ms = None;
            let timeout_ms = (loss_timeout_s * 1e3).round() as u64;
            for k in 1..=timeout_ms + settle_ms {
                let event = step(&model, &mut cut_px4, &mut cut_autopilot, &mut cut_state, &sent, now_us + k * TICK_US);
                if event == Some(AutopilotEvent::OffboardLost) {
                    lost_after_ms = Some(k);
                }
                if lost_after_ms.is_none() {
                    farthest_m = farthest_m.max((cut_state.body.position_m - cut_m).norm());
                    lowest_m = lowest_m.min(cut_state.body.position_m.z);
                }
                settled_m = settled_m.max((cut_state.body.position_m - cut_m).norm());
            }
            let lost_ms =
                lost_after_ms.unwrap_or_else(|| panic!("vehicle {} cut at tick {tick}: no failsafe", vehicle.id));
            assert!((timeout_ms..=timeout_ms + 2).contains(&lost_ms), "offboard loss {lost_ms} ms after the cut");
            assert_eq!(cut_autopilot.mode(), FlightMode::Hold);
            assert!(farthest_m.is_finite(), "vehicle {} cut at tick {tick}", vehicle.id);
            out.worst_m = out.worst_m.max(farthest_m);
            out.worst_drop_m = out.worst_drop_m.max(cut_m.z - lowest_m);
            out.worst_settled_m = out.worst_settled_m.max(settled_m);
            out.checked += 1;
        }
    }
    out
}

#[test]
fn a_stream_cut_in_the_short_climb_is_flown_open_loop_until_the_loss_timeout() {
    // The climb to 2 m: from 0.8 s (z ≈ 0.1 m) to 2.6 s (z ≈ 1.9 m), every tick.
    let Cuts { worst_m, worst_drop_m, checked, .. } = cut_every(800..2600, 1, 1.0, 100);
    assert_eq!(checked, 3 * 1800);
    eprintln!(
        "short.toml, PX4 firmware: {checked} cuts, worst distance moved before the failsafe {worst_m:.3} m, \
         worst altitude loss {:.1} mm",
        worst_drop_m * 1e3
    );
    // Measured: 4.316 m and 527 mm. The last `thrust_body` carries the PD's climb and error
    // terms; flown open loop for 1 s with the attitude held, it keeps accelerating the vehicle.
    assert!((4.2..4.45).contains(&worst_m), "{worst_m} m");
    assert!((0.45..0.6).contains(&worst_drop_m), "{worst_drop_m} m");
}

#[test]
fn with_the_handshakes_loss_timeout_no_cut_moves_a_vehicle_more_than_the_bound() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/short.toml");
    let motion = formation::open_loop::ReferenceMotion::of_mission(&Mission::load(&path).unwrap());
    let bound_m = formation::mission::DEFAULT_MAX_OPEN_LOOP_DRIFT_M;
    let timeout_s = motion.longest_hold_within(bound_m, 60.0);
    let model = motion.worst_drift(timeout_s).unwrap();
    // Every tick of the mission, from the first to the last of its S-curves.
    let Cuts { worst_m, worst_drop_m, worst_settled_m, checked } = cut_every(0..3000, 1, timeout_s, 3000);
    assert_eq!(checked, 3 * 3000);
    eprintln!(
        "short.toml, PX4 firmware, COM_OF_LOSS_T = {timeout_s} s (the handshake's longest for {bound_m} m): \
         {checked} cuts, worst distance moved before the failsafe {worst_m:.3} m (model {:.3} m, vehicle {} at \
         t = {:.3} s, {:.2} m/s), worst altitude loss {:.1} mm; {:.3} m with PX4's Hold braking, 3 s after",
        model.drift_m,
        model.vehicle,
        model.t_s,
        model.speed_mps,
        worst_drop_m * 1e3,
        worst_settled_m
    );
    assert!(worst_m <= bound_m, "{worst_m} m over {bound_m} m at COM_OF_LOSS_T = {timeout_s} s");
    assert!(worst_m <= model.drift_m, "measured {worst_m} m, model {} m", model.drift_m);
}
