//! The derivation test of the GSMC law (MATH.md section 5): at thousands of seeded
//! random states, apply the law once, hold its command, integrate the closed loop (plant +
//! PD inner loop + a constant disturbance) over ±h with RK4, and compare the central
//! difference of the sliding variable with what the law promises:
//!
//! `ṡ_r = -K_r sw(s_r) - f_d/m`,   `ṡ_p = -K_p sw(s_p) + G(p̃) J⁻¹ τ_d`.
//!
//! A wrong sign, a missing term or one of the paper's typos left in would show up here as an
//! O(1) mismatch; a correct law leaves only the O(h²) truncation error.

use formation::guidance::{command, sliding_variable, tracking_errors, GuidanceGains, Switching};
use formation::shaper::{formation_references, FormationSpec, StartPose, VehicleReference, VehicleSpec};
use formation_sitl::attitude::mrp_kinematics;
use formation_sitl::flight_control::{pd_wrench, PdGains};
use formation_sitl::plant::{derivative, integrate, Integrator, MassProperties, RigidBodyState, Wrench};
use formation_sitl::rng::SplitMix64;
use nalgebra::{Matrix3, UnitQuaternion, Vector3, Vector6};

const STEP_H_S: f64 = 1e-5;
const TOLERANCE: f64 = 1e-6;

fn random_vector(rng: &mut SplitMix64, scale: f64) -> Vector3<f64> {
    Vector3::new(rng.uniform(-scale, scale), rng.uniform(-scale, scale), rng.uniform(-scale, scale))
}

fn random_rotation(rng: &mut SplitMix64, max_angle_rad: f64) -> UnitQuaternion<f64> {
    let axis = random_vector(rng, 1.0);
    let axis = if axis.norm() < 1e-3 { Vector3::x() } else { axis.normalize() };
    UnitQuaternion::from_scaled_axis(axis * rng.uniform(0.0, max_angle_rad))
}

/// A random reference: a formation of one vehicle from a random start pose to a random goal,
/// with random S-curve durations, evaluated at a random time away from the S-curve breaks.
fn random_reference(rng: &mut SplitMix64) -> (VehicleReference, f64) {
    let formation = FormationSpec {
        final_position_m: random_vector(rng, 10.0),
        final_attitude: random_rotation(rng, 1.0),
        t1_s: rng.uniform(2.0, 10.0),
        t2_s: rng.uniform(1.0, 5.0),
        t3_s: rng.uniform(1.0, 6.0),
    };
    let vehicle = VehicleSpec {
        id: 1,
        initial_position_m: random_vector(rng, 5.0),
        initial_attitude: random_rotation(rng, 1.2),
        offset_m: random_vector(rng, 2.0),
        attitude_in_formation: random_rotation(rng, 1.0),
    };
    let start = StartPose { position_m: vehicle.initial_position_m, attitude: vehicle.initial_attitude };
    let reference = formation_references(&formation, std::slice::from_ref(&vehicle), &[start]).remove(0);
    let breaks: Vec<f64> =
        [formation.t1_s, formation.t2_s, formation.t3_s].iter().flat_map(|t| [t / 3.0, 2.0 * t / 3.0, *t]).collect();
    loop {
        let t = rng.uniform(0.01, 8.0);
        if breaks.iter().all(|b| (t - b).abs() > 10.0 * STEP_H_S) {
            return (reference, t);
        }
    }
}

#[test]
fn sliding_variable_obeys_the_law_at_random_states() {
    let mut rng = SplitMix64::new(0x5EED_0001);
    let mut worst = 0.0f64;
    let mut checked = 0;
    let cases = 4000;
    for case in 0..cases {
        let (reference_path, t_s) = random_reference(&mut rng);
        let reference = reference_path.at(t_s);
        // The state near the reference: position and rates anywhere plausible, attitude error
        // well inside the principal MRP branch (|p̃| < 1 means less than a half turn).
        let state = RigidBodyState {
            position_m: reference.position_m + random_vector(&mut rng, 2.0),
            velocity_mps: reference.velocity_mps + random_vector(&mut rng, 2.0),
            attitude: reference.attitude * random_rotation(&mut rng, 2.0),
            angular_velocity_radps: random_vector(&mut rng, 3.0),
        };
        if state.attitude.w.abs() < 0.2 {
            // The PD's measured MRP switches branch at a half turn; stay clear of it so the
            // closed loop is smooth over ±h.
            continue;
        }
        let mass_kg = rng.uniform(0.5, 3.0);
        let inertia = Matrix3::from_diagonal(&Vector3::new(
            rng.uniform(0.01, 0.05),
            rng.uniform(0.01, 0.05),
            rng.uniform(0.01, 0.05),
        ));
        let mass = MassProperties::new(mass_kg, inertia).unwrap();
        let pd = PdGains {
            k1: Vector3::new(rng.uniform(0.5, 3.0), rng.uniform(0.5, 3.0), rng.uniform(0.5, 3.0)),
            k2: Vector3::new(rng.uniform(1.0, 4.0), rng.uniform(1.0, 4.0), rng.uniform(1.0, 4.0)),
            k3: Vector3::new(rng.uniform(1.0, 5.0), rng.uniform(1.0, 5.0), rng.uniform(1.0, 5.0)),
            k4: Vector3::new(rng.uniform(1.0, 5.0), rng.uniform(1.0, 5.0), rng.uniform(1.0, 5.0)),
        };
        let switching =
            if case % 2 == 0 { Switching::Sign } else { Switching::BoundaryLayer { width: rng.uniform(0.01, 1.0) } };
        let gains = GuidanceGains {
            pd,
            sliding: Vector6::from_fn(|j, _| if j < 3 { rng.uniform(0.1, 2.0) } else { rng.uniform(1.0, 20.0) }),
            switching,
        };
        let disturbance = Wrench { force_n: random_vector(&mut rng, 1.0), torque_nm: random_vector(&mut rng, 0.1) };

        let u = command(&reference, &state, &gains);
        let closed_loop = |s: &RigidBodyState| {
            let control = pd_wrench(s, &u.position_m, &u.attitude_mrp, &pd, mass_kg, &inertia);
            derivative(s, &(control + disturbance), &mass)
        };
        let forward = integrate(&state, STEP_H_S, Integrator::Rk4, closed_loop);
        let backward = integrate(&state, -STEP_H_S, Integrator::Rk4, closed_loop);
        let s_forward = sliding_variable(&tracking_errors(&reference_path.at(t_s + STEP_H_S), &forward));
        let s_backward = sliding_variable(&tracking_errors(&reference_path.at(t_s - STEP_H_S), &backward));
        let s_rate = (s_forward - s_backward) / (2.0 * STEP_H_S);

        let s = u.sliding;
        let errors = tracking_errors(&reference, &state);
        let torque_term = mrp_kinematics(&errors.attitude_mrp) * (mass.inertia_inverse * disturbance.torque_nm);
        let expected = Vector6::from_fn(|j, _| {
            let switching_term = -gains.sliding[j] * switching.apply(s[j]);
            if j < 3 {
                switching_term - disturbance.force_n[j] / mass_kg
            } else {
                switching_term + torque_term[j - 3]
            }
        });
        let mismatch = (s_rate - expected).amax();
        worst = worst.max(mismatch);
        checked += 1;
        assert!(
            mismatch <= TOLERANCE,
            "case {case}: ṡ = {s_rate:?}, law says {expected:?} (mismatch {mismatch:e}) at t = {t_s}, state {state:?}"
        );
    }
    eprintln!("worst mismatch over {checked} of {cases} cases: {worst:e}");
    assert!(checked >= 3000, "only {checked} states were checked");
}

/// The same check on the paper's typo (eq. 27 uses `D̃ ω̃̇` where `D̃ ω̂̇` is right) fails: the
/// test above is sensitive to exactly the kind of error MATH.md section 7 corrects.
#[test]
fn the_check_detects_a_wrong_reference_acceleration_term() {
    let mut rng = SplitMix64::new(0x5EED_0002);
    let (reference_path, t_s) = loop {
        let (path, t) = random_reference(&mut rng);
        if path.at(t).angular_acceleration_radps2.norm() > 0.05 {
            break (path, t);
        }
    };
    let reference = reference_path.at(t_s);
    let state = RigidBodyState {
        position_m: reference.position_m,
        velocity_mps: reference.velocity_mps,
        attitude: reference.attitude * UnitQuaternion::from_scaled_axis(Vector3::new(0.2, -0.1, 0.3)),
        angular_velocity_radps: Vector3::new(0.3, 0.1, -0.2),
    };
    let inertia = Matrix3::from_diagonal_element(0.015);
    let mass = MassProperties::new(1.0, inertia).unwrap();
    let pd = PdGains {
        k1: Vector3::repeat(1.0),
        k2: Vector3::repeat(2.0),
        k3: Vector3::repeat(3.0),
        k4: Vector3::repeat(3.0),
    };
    let gains =
        GuidanceGains { pd, sliding: Vector6::new(1.32, 1.1, 0.88, 17.33, 13.33, 10.67), switching: Switching::Sign };
    // A reference with the angular acceleration dropped, as if the law ignored ω̂̇.
    let mut wrong_reference = reference;
    wrong_reference.angular_acceleration_radps2 = Vector3::zeros();
    let u = command(&wrong_reference, &state, &gains);
    let closed_loop =
        |s: &RigidBodyState| derivative(s, &pd_wrench(s, &u.position_m, &u.attitude_mrp, &pd, 1.0, &inertia), &mass);
    let forward = integrate(&state, STEP_H_S, Integrator::Rk4, closed_loop);
    let backward = integrate(&state, -STEP_H_S, Integrator::Rk4, closed_loop);
    let s_rate = (sliding_variable(&tracking_errors(&reference_path.at(t_s + STEP_H_S), &forward))
        - sliding_variable(&tracking_errors(&reference_path.at(t_s - STEP_H_S), &backward)))
        / (2.0 * STEP_H_S);
    let expected = Vector6::from_fn(|j, _| -gains.sliding[j] * gains.switching.apply(u.sliding[j]));
    assert!((s_rate - expected).amax() > 1e-3, "a dropped ω̂̇ term must be visible: {s_rate:?} vs {expected:?}");
}
