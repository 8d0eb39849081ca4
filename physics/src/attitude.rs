//! Attitude conventions shared by both sides of the link (MATH.md section 1): Hamilton unit
//! quaternions body → ground, modified Rodrigues parameters (MRP) with an explicit choice of
//! branch, the MRP kinematics matrix `G(p)` and its closed-form inverse, Euler 1-2-3 as
//! Markley & Crassidis define it, and a `sign` with `sign(0) = 0`.
//!
//! One definition serves the vehicle and the companion on purpose: MATH.md requires "the same
//! rule on both sides of the link", and a second copy could only drift. Nothing here allocates,
//! reads a clock or does I/O.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Skew-symmetric matrix `[a×]` of eq. (1): `skew(a) * b == a.cross(&b)`.
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// Mathematical sign with `sign(0) = 0` (unlike `f64::signum`, which gives `1.0` at zero, so
/// the first guidance step at `s = 0` would switch). NaN maps to 0 so it cannot propagate.
pub fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// Componentwise [`sign`].
pub fn sign3(v: &Vector3<f64>) -> Vector3<f64> {
    v.map(sign)
}

/// MRP of a quaternion on the branch the quaternion's sign selects: `p = v / (1 + w)`.
///
/// Used for commands, whose sign is meaningful (`w < 0` is an MRP beyond a half turn).
/// Returns `None` when `1 + w` is too small for a finite MRP (a full turn, `w → -1`).
pub fn mrp_from_quaternion_signed(q: &Quaternion<f64>) -> Option<Vector3<f64>> {
    let denominator = 1.0 + q.w;
    if denominator <= 1e-12 {
        return None;
    }
    Some(q.imag() / denominator)
}

/// MRP of an attitude on the principal branch (`w ≥ 0`, `|p| ≤ 1`): the one to use for
/// measured attitudes and attitude errors.
pub fn mrp_principal(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    if q.w >= 0.0 {
        q.imag() / (1.0 + q.w)
    } else {
        -q.imag() / (1.0 - q.w)
    }
}

/// Unit quaternion of an MRP, without canonicalising: `|p| > 1` gives `w < 0`, so
/// [`mrp_from_quaternion_signed`] recovers `p` exactly.
pub fn quaternion_from_mrp(p: &Vector3<f64>) -> UnitQuaternion<f64> {
    let p2 = p.norm_squared();
    let scale = 1.0 / (1.0 + p2);
    let w = (1.0 - p2) * scale;
    let v = p * (2.0 * scale);
    UnitQuaternion::new_unchecked(Quaternion::new(w, v.x, v.y, v.z))
}

/// MRP kinematics matrix of eq. (26): `ṗ = G(p) ω`,
/// `G(p) = ¼((1 - pᵀp) I + 2[p×] + 2 p pᵀ)`.
pub fn mrp_kinematics(p: &Vector3<f64>) -> Matrix3<f64> {
    let p2 = p.norm_squared();
    (Matrix3::identity() * (1.0 - p2) + skew(p) * 2.0 + p * p.transpose() * 2.0) * 0.25
}

/// Closed-form inverse of [`mrp_kinematics`]: `Gᵀ G = ((1 + pᵀp)/4)² I`, so
/// `G⁻¹ = 16 / (1 + pᵀp)² · Gᵀ`; no general matrix inverse, never singular.
pub fn mrp_kinematics_inverse(p: &Vector3<f64>) -> Matrix3<f64> {
    let k = 1.0 + p.norm_squared();
    mrp_kinematics(p).transpose() * (16.0 / (k * k))
}

/// Attitude of the Euler 1-2-3 angles `(φ, θ, ψ)` of Markley & Crassidis, in radians:
/// `D = R3(ψ) R2(θ) R1(φ)` (passive), i.e. the active rotation `R = Rx(φ) Ry(θ) Rz(ψ)`.
/// Not nalgebra's `from_euler_angles`, which is `Rz Ry Rx`.
pub fn quaternion_from_euler123(phi_rad: f64, theta_rad: f64, psi_rad: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), phi_rad)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), theta_rad)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), psi_rad)
}

/// Euler 1-2-3 angles `(φ, θ, ψ)` in radians of an attitude (inverse of
/// [`quaternion_from_euler123`], `θ ∈ [-π/2, π/2]`).
pub fn euler123_from_quaternion(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let r = q.to_rotation_matrix();
    let r = r.matrix();
    let theta = r[(0, 2)].clamp(-1.0, 1.0).asin();
    let phi = (-r[(1, 2)]).atan2(r[(2, 2)]);
    let psi = (-r[(0, 1)]).atan2(r[(0, 0)]);
    Vector3::new(phi, theta, psi)
}

/// Rotation angle of an attitude in radians, in `[0, π]`.
pub fn rotation_angle(q: &UnitQuaternion<f64>) -> f64 {
    2.0 * q.w.abs().min(1.0).acos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sign_of_zero_is_zero() {
        assert_eq!(sign(0.0), 0.0);
        assert_eq!(sign(-0.0), 0.0);
        assert_eq!(sign(3.0), 1.0);
        assert_eq!(sign(-1e-300), -1.0);
        assert_eq!(sign(f64::NAN), 0.0);
    }

    #[test]
    fn skew_is_cross_product() {
        let a = Vector3::new(0.3, -1.2, 2.0);
        let b = Vector3::new(-0.7, 0.1, 0.9);
        assert!((skew(&a) * b - a.cross(&b)).norm() < 1e-15);
    }
}
