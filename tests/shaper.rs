//! The reference shaper (MATH.md section 4): S-curve endpoints, continuity and peak
//! acceleration, derivatives against finite differences, the paper's final formation, the
//! reference attitude reaching `q̌` at `t3` with `ω̂ = σ̇ φ`, a rotated formation frame, and
//! the closest approach of Assumption 2.

use std::path::Path;

use formation::mission::Mission;
use formation::shaper::{closest_approach, expected_starts, formation_references, unit_s_curve};
use formation_sitl::attitude::{quaternion_from_euler123, rotation_angle};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

fn paper() -> Mission {
    Mission::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap()
}

#[test]
fn s_curve_endpoints_continuity_and_peak_acceleration() {
    for duration in [0.5, 3.0, 9.0] {
        assert_eq!(unit_s_curve(duration, 0.0), (0.0, 0.0, 0.0));
        let (s, v, _) = unit_s_curve(duration, duration);
        assert!((s - 1.0).abs() < 1e-15 && v.abs() < 1e-15);
        assert_eq!(unit_s_curve(duration, duration + 1.0), (1.0, 0.0, 0.0));
        let eps = 1e-10;
        for break_s in [duration / 3.0, 2.0 * duration / 3.0, duration] {
            let (s0, v0, _) = unit_s_curve(duration, break_s - eps);
            let (s1, v1, _) = unit_s_curve(duration, break_s + eps);
            assert!((s1 - s0).abs() < 1e-8 && (v1 - v0).abs() < 1e-8, "discontinuous at {break_s}");
        }
        // Peak acceleration 4.5 Z / T² for Z = 1, positive then negative.
        let peak = 4.5 / (duration * duration);
        assert!((unit_s_curve(duration, duration / 6.0).2 - peak).abs() < 1e-12);
        assert!((unit_s_curve(duration, duration * 5.0 / 6.0).2 + peak).abs() < 1e-12);
        assert_eq!(unit_s_curve(duration, duration / 2.0).2, 0.0);
        // Velocity and acceleration are the derivatives of position, away from the breaks.
        let h = 1e-6;
        for k in 1..60 {
            let t = duration * k as f64 / 61.0;
            let (s_plus, v_plus, _) = unit_s_curve(duration, t + h);
            let (s_minus, v_minus, _) = unit_s_curve(duration, t - h);
            let (_, v, a) = unit_s_curve(duration, t);
            assert!(((s_plus - s_minus) / (2.0 * h) - v).abs() < 1e-6);
            if [duration / 3.0, 2.0 * duration / 3.0].iter().all(|b| (t - b).abs() > 2.0 * h) {
                assert!(((v_plus - v_minus) / (2.0 * h) - a).abs() < 1e-6);
            }
        }
    }
}

#[test]
fn paper_formation_ends_where_table_1_says() {
    let mission = paper();
    let references =
        formation_references(&mission.legs[0].formation, &mission.vehicles, &expected_starts(&mission.vehicles));
    let expected = [Vector3::new(4.0, 6.0, 10.0), Vector3::new(5.4142, 4.5858, 10.0), Vector3::new(2.0, 6.0, 10.0)];
    for (reference, goal) in references.iter().zip(expected) {
        let end = reference.at(mission.reference_end_s());
        assert!((end.position_m - goal).norm() < 1e-12, "{:?} vs {goal:?}", end.position_m);
        assert!(end.velocity_mps.norm() < 1e-12);
        // Eq. 39 decelerates up to and including t = T; at rest after it.
        let after = reference.at(mission.reference_end_s() + 1e-9);
        assert!((after.position_m - goal).norm() < 1e-12 && after.acceleration_mps2.norm() == 0.0);
        // At rest at the start: Assumption 1 holds by construction.
        let start = reference.at(0.0);
        assert!(start.velocity_mps.norm() == 0.0 && start.angular_velocity_radps.norm() == 0.0);
    }
    // The shape holds from t2 on: |r1 - r2| = |r1 - r3| = 2 m.
    for k in 0..=90 {
        let t = mission.legs[0].formation.t2_s + k as f64 * 0.1;
        let r: Vec<Vector3<f64>> = references.iter().map(|r| r.at(t).position_m).collect();
        assert!(((r[0] - r[1]).norm() - 2.0).abs() < 1e-4, "t = {t}");
        assert!(((r[0] - r[2]).norm() - 2.0).abs() < 1e-12, "t = {t}");
    }
}

#[test]
fn reference_attitude_reaches_the_goal_at_t3_with_omega_sigma_dot_phi() {
    let mission = paper();
    let references =
        formation_references(&mission.legs[0].formation, &mission.vehicles, &expected_starts(&mission.vehicles));
    let goal = quaternion_from_euler123(20f64.to_radians(), 5f64.to_radians(), 10f64.to_radians());
    let t3 = mission.legs[0].formation.t3_s;
    for reference in &references {
        assert!(rotation_angle(&(reference.at(t3).attitude.inverse() * goal)) < 1e-12);
        assert!(reference.at(t3 + 1.0).angular_velocity_radps.norm() < 1e-15);
        // ω̂ is the body rate of q̂: 2 q̂⁻¹ q̂̇ by central differences.
        let h = 1e-6;
        for k in 1..50 {
            let t = t3 * k as f64 / 50.0;
            let now = reference.at(t);
            let rate: Quaternion<f64> =
                (reference.at(t + h).attitude.into_inner() - reference.at(t - h).attitude.into_inner()) / (2.0 * h);
            let body_rate = (now.attitude.into_inner().conjugate() * rate * 2.0).imag();
            assert!(
                (body_rate - now.angular_velocity_radps).norm() < 1e-7,
                "t = {t}: {body_rate:?} vs {:?}",
                now.angular_velocity_radps
            );
            // ω̂ is parallel to the fixed rotation vector φ, scaled by σ̇.
            let (_, sigma_rate, _) = unit_s_curve(t3, t);
            let phi = reference.at(t3).angular_velocity_radps; // zero at t3 exactly
            assert_eq!(phi.norm(), 0.0);
            let axis = (reference.start().attitude.inverse() * goal).scaled_axis();
            assert!((now.angular_velocity_radps - axis * sigma_rate).norm() < 1e-12);
        }
    }
}

#[test]
fn rotated_formation_frame_rotates_offsets_and_attitudes() {
    let mut mission = paper();
    let formation_attitude = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7);
    mission.legs[0].formation.final_attitude = formation_attitude;
    let references =
        formation_references(&mission.legs[0].formation, &mission.vehicles, &expected_starts(&mission.vehicles));
    for (reference, vehicle) in references.iter().zip(&mission.vehicles) {
        let end = reference.at(mission.reference_end_s());
        let goal = mission.legs[0].formation.final_position_m + formation_attitude * vehicle.offset_m;
        assert!((end.position_m - goal).norm() < 1e-12);
        let attitude_goal = formation_attitude * vehicle.attitude_in_formation;
        assert!(rotation_angle(&(end.attitude.inverse() * attitude_goal)) < 1e-12);
    }
    // Pairwise distances are those of the shape, whatever the frame's attitude.
    let r: Vec<Vector3<f64>> = references.iter().map(|r| r.at(10.0).position_m).collect();
    assert!(((r[0] - r[1]).norm() - 2.0).abs() < 1e-4);
}

#[test]
fn paper_closest_approach_is_1_155_m_near_1_2_s() {
    let mission = paper();
    let references =
        formation_references(&mission.legs[0].formation, &mission.vehicles, &expected_starts(&mission.vehicles));
    let ids = mission.vehicle_labels();
    let closest = closest_approach(&references, &ids, mission.reference_end_s(), 1e-3).unwrap();
    // Analytic: pair (1, 2), σ2 = 1/3 at t = 7/6 s, distance √((1-2.4142/3)² + (1+0.4142/3)²).
    let sigma: f64 = 1.0 / 3.0;
    let analytic = ((1.0 - 2.4142 * sigma).powi(2) + (1.0 + 0.4142 * sigma).powi(2)).sqrt();
    assert_eq!(closest.pair, (1.into(), 2.into()));
    assert!((closest.distance_m - analytic).abs() < 1e-6, "{closest:?} vs {analytic}");
    assert!((closest.t_s - 7.0 / 6.0).abs() < 1e-3, "{closest:?}");
}
