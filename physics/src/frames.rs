//! The one map between the control code's frames (ground ENU, body RFU) and the wire's
//! (`MAV_FRAME_LOCAL_NED`, body FRD), as PROTOCOL.md defines it: `M(x, y, z) = (y, x, -z)` for
//! every vector (positions, velocities, body rates) and `(w, x, y, z) → (w, y, x, -z)` for
//! quaternions. `M` is its own inverse, so each function converts both ways.
//!
//! The scalar part of a quaternion is unchanged, so the sign (the MRP branch) survives the
//! conversion; nothing here canonicalises. Pure functions, no allocation.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// `M(x, y, z) = (y, x, -z)`: ENU ↔ NED for ground vectors, RFU ↔ FRD for body vectors.
pub fn swap_vector(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.y, v.x, -v.z)
}

/// `(w, x, y, z) → (w, y, x, -z)`: an attitude body RFU → ENU becomes body FRD → NED and back.
/// The sign of `w` is kept (a command's MRP branch, MATH.md section 5).
pub fn swap_quaternion(q: &Quaternion<f64>) -> Quaternion<f64> {
    Quaternion::new(q.w, q.j, q.i, -q.k)
}

/// [`swap_quaternion`] for a unit quaternion.
pub fn swap_unit_quaternion(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(swap_quaternion(q.quaternion()))
}

/// The same quaternion with `w ≥ 0`, as telemetry sends it (PROTOCOL.md: "Telemetry
/// quaternions are sent with `w ≥ 0`").
pub fn canonical(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        *q
    }
}

/// Ground ENU yaw (counter-clockwise from north about up, [`crate::plant::yaw_of`]) of a NED
/// heading (clockwise from north about down): the two turn in opposite senses.
pub fn enu_yaw_from_ned_rad(ned_yaw_rad: f64) -> f64 {
    -ned_yaw_rad
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::yaw_of;

    #[test]
    fn vector_map_is_an_involution() {
        let v = Vector3::new(1.0, 2.0, 3.0);
        assert_eq!(swap_vector(&v), Vector3::new(2.0, 1.0, -3.0));
        assert_eq!(swap_vector(&swap_vector(&v)), v);
    }

    #[test]
    fn quaternion_map_agrees_with_the_vector_map() {
        // R_ned(q') M v = M R_enu(q) v for any body vector v.
        let q = UnitQuaternion::from_euler_angles(0.3, -0.7, 1.9);
        let q_ned = swap_unit_quaternion(&q);
        for v in [Vector3::x(), Vector3::y(), Vector3::z(), Vector3::new(0.2, -1.0, 0.5)] {
            let lhs = q_ned * swap_vector(&v);
            let rhs = swap_vector(&(q * v));
            assert!((lhs - rhs).norm() < 1e-12);
        }
    }

    #[test]
    fn sign_is_kept_and_canonical_flips_it() {
        let q = Quaternion::new(-0.5, 0.5, 0.5, 0.5);
        assert_eq!(swap_quaternion(&q).w, -0.5);
        let unit = UnitQuaternion::new_unchecked(q);
        assert_eq!(canonical(&unit).w, 0.5);
    }

    #[test]
    fn ned_heading_maps_to_enu_yaw() {
        // Heading 90° in NED (facing east) is the ENU yaw −90° (turned clockwise from north).
        let ned = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        let enu = swap_unit_quaternion(&ned);
        assert!((yaw_of(&enu) - enu_yaw_from_ned_rad(std::f64::consts::FRAC_PI_2)).abs() < 1e-12);
    }
}
