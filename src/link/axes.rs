//! The companion's copy of the one axis map of PROTOCOL.md (coordinate frames, not MAVLink
//! frames): ground ENU ↔ `MAV_FRAME_LOCAL_NED` and body RFU ↔ FRD are the same swap
//! `M(x, y, z) = (y, x, -z)`, and quaternions map as `(w, x, y, z) → (w, y, x, -z)`. `M` is
//! its own inverse, so each function converts both ways.
//!
//! A copy on purpose, not the SITL's: the two sides of the wire are written independently so
//! that the loopback tests check that they agree. Nothing here canonicalises a quaternion:
//! the sign of `w` carries the MRP branch of a command (MATH.md section 5).

use nalgebra::{Quaternion, Vector3};

/// `M(x, y, z) = (y, x, -z)`: ENU ↔ NED for ground vectors, RFU ↔ FRD for body vectors.
pub(crate) fn swap(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.y, v.x, -v.z)
}

/// `(w, x, y, z) → (w, y, x, -z)`: body RFU → ENU becomes body FRD → NED, and back. The sign
/// of `w` is kept.
pub(crate) fn swap_quaternion(q: &Quaternion<f64>) -> Quaternion<f64> {
    Quaternion::new(q.w, q.j, q.i, -q.k)
}

#[cfg(test)]
mod tests {
    use nalgebra::UnitQuaternion;

    use super::*;

    #[test]
    fn vector_swap_is_its_own_inverse() {
        let v = Vector3::new(1.0, -2.0, 3.5);
        assert_eq!(swap(&v), Vector3::new(-2.0, 1.0, -3.5));
        assert_eq!(swap(&swap(&v)), v);
    }

    #[test]
    fn quaternion_swap_agrees_with_the_vector_swap() {
        // R_ned(q') M v = M R_enu(q) v for every body vector v: one map for everything.
        let q = UnitQuaternion::from_euler_angles(0.4, -1.1, 2.3);
        let q_ned = UnitQuaternion::new_unchecked(swap_quaternion(q.quaternion()));
        for v in [Vector3::x(), Vector3::y(), Vector3::z(), Vector3::new(0.3, 0.2, -0.9)] {
            assert!((q_ned * swap(&v) - swap(&(q * v))).norm() < 1e-12);
        }
    }

    #[test]
    fn east_in_enu_is_east_in_ned() {
        // ENU x (east) is NED y (east); ENU z (up) is NED -z.
        assert_eq!(swap(&Vector3::x()), Vector3::y());
        assert_eq!(swap(&Vector3::z()), -Vector3::z());
    }

    #[test]
    fn the_sign_of_w_survives() {
        let q = Quaternion::new(-0.5, 0.5, 0.5, 0.5);
        assert_eq!(swap_quaternion(&q), Quaternion::new(-0.5, 0.5, 0.5, -0.5));
    }
}
