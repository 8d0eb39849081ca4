//! Seeded property tests of the attitude conventions (MATH.md section 1): MRP ↔ quaternion
//! on both branches, `G⁻¹ G = I`, MRP kinematics against finite differences of a propagated
//! quaternion, and Euler 1-2-3 against the explicit matrix product.

use formation_sitl::attitude::{
    euler123_from_quaternion, mrp_from_quaternion_signed, mrp_kinematics, mrp_kinematics_inverse, mrp_principal,
    quaternion_from_euler123, quaternion_from_mrp, rotation_angle,
};
use formation_sitl::rng::SplitMix64;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

fn random_vector(rng: &mut SplitMix64, scale: f64) -> Vector3<f64> {
    Vector3::new(rng.uniform(-scale, scale), rng.uniform(-scale, scale), rng.uniform(-scale, scale))
}

fn random_quaternion(rng: &mut SplitMix64) -> UnitQuaternion<f64> {
    loop {
        let q = Quaternion::new(
            rng.uniform(-1.0, 1.0),
            rng.uniform(-1.0, 1.0),
            rng.uniform(-1.0, 1.0),
            rng.uniform(-1.0, 1.0),
        );
        if q.norm() > 0.1 && q.norm() <= 1.0 {
            return UnitQuaternion::from_quaternion(q);
        }
    }
}

#[test]
fn mrp_round_trips_keep_the_branch_including_negative_w() {
    let mut rng = SplitMix64::new(11);
    let mut negative_w = 0;
    for _ in 0..10_000 {
        // MRPs up to |p| = 30: the guidance sends about 23 for the paper's gains.
        let p = random_vector(&mut rng, 30.0);
        let q = quaternion_from_mrp(&p);
        assert!((q.quaternion().norm() - 1.0).abs() < 1e-12);
        if q.w < 0.0 {
            negative_w += 1;
        }
        let back = mrp_from_quaternion_signed(q.quaternion()).expect("finite MRP");
        assert!((back - p).norm() <= 1e-9 * (1.0 + p.norm_squared()), "{p:?} → {q:?} → {back:?}");
        // Every quaternion, of either sign, survives the trip the other way.
        let q = random_quaternion(&mut rng);
        if q.w > -0.999 {
            let p = mrp_from_quaternion_signed(q.quaternion()).unwrap();
            let again = quaternion_from_mrp(&p);
            assert!((again.coords - q.coords).norm() < 1e-9, "{q:?} → {p:?} → {again:?}");
        }
    }
    assert!(negative_w > 1000, "the test must exercise w < 0 ({negative_w} cases)");
}

#[test]
fn principal_mrp_is_the_short_rotation() {
    let mut rng = SplitMix64::new(12);
    for _ in 0..10_000 {
        let q = random_quaternion(&mut rng);
        let p = mrp_principal(&q);
        assert!(p.norm() <= 1.0 + 1e-12);
        let r = quaternion_from_mrp(&p);
        // Same rotation as q (possibly the other sign).
        assert!(rotation_angle(&(r.inverse() * q)) < 1e-7);
        // And the same as the signed MRP of -q when q has w < 0.
        let flipped = UnitQuaternion::new_unchecked(-q.into_inner());
        let canonical = if q.w >= 0.0 { q } else { flipped };
        let signed = mrp_from_quaternion_signed(canonical.quaternion()).unwrap();
        assert!((signed - p).norm() < 1e-9);
    }
}

#[test]
fn kinematics_matrix_inverse_and_orthogonality() {
    let mut rng = SplitMix64::new(13);
    for _ in 0..10_000 {
        let p = random_vector(&mut rng, 5.0);
        let g = mrp_kinematics(&p);
        let k = (1.0 + p.norm_squared()) / 4.0;
        assert!((g.transpose() * g - Matrix3::identity() * k * k).norm() < 1e-9 * k * k);
        assert!((mrp_kinematics_inverse(&p) * g - Matrix3::identity()).norm() < 1e-10);
    }
}

#[test]
fn mrp_kinematics_match_finite_differences_of_a_propagated_quaternion() {
    let mut rng = SplitMix64::new(14);
    let h = 1e-6;
    let mut checked = 0;
    for _ in 0..5_000 {
        let q = random_quaternion(&mut rng);
        let omega = random_vector(&mut rng, 3.0);
        let p = mrp_principal(&q);
        if p.norm() > 0.95 {
            continue; // the principal branch jumps at |p| = 1
        }
        // Body-axes angular velocity: q(t + h) = q ⊗ exp(ω h / 2).
        let forward = q * UnitQuaternion::from_scaled_axis(omega * h);
        let backward = q * UnitQuaternion::from_scaled_axis(-omega * h);
        let rate = (mrp_principal(&forward) - mrp_principal(&backward)) / (2.0 * h);
        let expected = mrp_kinematics(&p) * omega;
        assert!((rate - expected).norm() < 1e-7 * (1.0 + expected.norm()), "{rate:?} vs {expected:?}");
        checked += 1;
    }
    assert!(checked > 4000);
}

fn rx(a: f64) -> Matrix3<f64> {
    Matrix3::new(1.0, 0.0, 0.0, 0.0, a.cos(), -a.sin(), 0.0, a.sin(), a.cos())
}
fn ry(a: f64) -> Matrix3<f64> {
    Matrix3::new(a.cos(), 0.0, a.sin(), 0.0, 1.0, 0.0, -a.sin(), 0.0, a.cos())
}
fn rz(a: f64) -> Matrix3<f64> {
    Matrix3::new(a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0)
}

#[test]
fn euler_123_is_rx_ry_rz_and_not_nalgebras_sequence() {
    let mut rng = SplitMix64::new(15);
    for _ in 0..5_000 {
        let (phi, theta, psi) = (rng.uniform(-3.1, 3.1), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1));
        let q = quaternion_from_euler123(phi, theta, psi);
        let explicit = rx(phi) * ry(theta) * rz(psi);
        assert!((q.to_rotation_matrix().into_inner() - explicit).norm() < 1e-12);
        // The passive form of Markley & Crassidis: D = R3(ψ) R2(θ) R1(φ) = Rᵀ.
        let passive = rz(psi).transpose() * ry(theta).transpose() * rx(phi).transpose();
        assert!((passive - explicit.transpose()).norm() < 1e-12);
        let angles = euler123_from_quaternion(&q);
        assert!((angles - Vector3::new(phi, theta, psi)).norm() < 1e-9, "{angles:?} vs {phi} {theta} {psi}");
    }
    // The paper's (20, 5, 10)° differs from nalgebra's roll-pitch-yaw with the same numbers.
    let (a, b, c) = (20f64.to_radians(), 5f64.to_radians(), 10f64.to_radians());
    let ours = quaternion_from_euler123(a, b, c);
    let nalgebra = UnitQuaternion::from_euler_angles(a, b, c);
    assert!(rotation_angle(&(ours.inverse() * nalgebra)) > 1e-3);
}
