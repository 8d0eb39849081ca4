//! Geometry of the non-planar fully actuated hexacopter (MATH.md section 6) and its 6×6
//! control allocation: six arms at 60°, each rotor axis tilted about its arm by ±α
//! alternately, alternating spin, rotor drag torque `±c_τ f_k`.
//!
//! Body frame RFU (x right, y forward, z up). Arm `k` (0-based) points at azimuth `k·60°`
//! from body x. Tilting about the arm gives every rotor a tangential thrust component, which
//! is what makes the wrench fully actuated: the horizontal forces of opposite tilts cancel in
//! hover and add when the thrusts differ.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// Number of rotors of the hexacopter.
pub const ROTOR_COUNT: usize = 6;

/// Physical parameters of one vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct Airframe {
    /// Total mass.
    pub mass_kg: f64,
    /// Inertia about the centre of mass in body axes.
    pub inertia_kgm2: Matrix3<f64>,
    /// Distance from the centre of mass to each rotor hub.
    pub arm_length_m: f64,
    /// Tilt of each rotor axis about its arm; rotor `k` is tilted by `+α` for even `k` and
    /// `-α` for odd `k`.
    pub tilt_rad: f64,
    /// Rotor drag torque per unit thrust `c_τ`.
    pub drag_torque_per_thrust_m: f64,
    /// First-order time constant of each rotor's thrust response.
    pub rotor_time_constant_s: f64,
    /// Largest thrust one rotor produces.
    pub rotor_max_thrust_n: f64,
    /// Smallest thrust one rotor produces (fixed-pitch propellers do not reverse).
    pub rotor_min_thrust_n: f64,
}

impl Airframe {
    /// The airframe of `config/paper.toml`: the paper's 1 kg, `J = 0.015 I`, 0.5 m arms, and
    /// the rotor values the paper leaves open (45° tilt, `c_τ` = 0.016 m, 15 ms lag, 0–6 N),
    /// justified there. For tests, benches and examples; missions give their own.
    pub fn reference() -> Airframe {
        Airframe {
            mass_kg: 1.0,
            inertia_kgm2: Matrix3::identity() * 0.015,
            arm_length_m: 0.5,
            tilt_rad: 45f64.to_radians(),
            drag_torque_per_thrust_m: 0.016,
            rotor_time_constant_s: 0.015,
            rotor_max_thrust_n: 6.0,
            rotor_min_thrust_n: 0.0,
        }
    }

    /// Unit thrust axis of rotor `k` in body axes.
    pub fn rotor_axis(&self, k: usize) -> Vector3<f64> {
        let azimuth = k as f64 * std::f64::consts::FRAC_PI_3;
        let tilt = if k % 2 == 0 { self.tilt_rad } else { -self.tilt_rad };
        // e3 rotated about the arm direction a = (cos, sin, 0): e3 cos α + (a × e3) sin α.
        Vector3::new(tilt.sin() * azimuth.sin(), -tilt.sin() * azimuth.cos(), tilt.cos())
    }

    /// Position of rotor `k`'s hub in body axes.
    pub fn rotor_position_m(&self, k: usize) -> Vector3<f64> {
        let azimuth = k as f64 * std::f64::consts::FRAC_PI_3;
        Vector3::new(azimuth.cos(), azimuth.sin(), 0.0) * self.arm_length_m
    }

    /// Spin direction of rotor `k` about its thrust axis (+1 counter-clockwise seen from
    /// above); alternating, so that the drag torques cancel in hover.
    pub fn rotor_spin(&self, k: usize) -> f64 {
        if k % 2 == 0 {
            1.0
        } else {
            -1.0
        }
    }

    /// Allocation matrix `A`: body wrench `(force_n, torque_nm) = A · thrusts_n`.
    /// Column `k` is `(u_k, r_k × u_k - spin_k c_τ u_k)`: a rotor spinning counter-clockwise
    /// drags the body clockwise.
    pub fn allocation(&self) -> Matrix6<f64> {
        let mut a = Matrix6::zeros();
        for k in 0..ROTOR_COUNT {
            let axis = self.rotor_axis(k);
            let torque =
                self.rotor_position_m(k).cross(&axis) - axis * (self.rotor_spin(k) * self.drag_torque_per_thrust_m);
            a.fixed_view_mut::<3, 1>(0, k).copy_from(&axis);
            a.fixed_view_mut::<3, 1>(3, k).copy_from(&torque);
        }
        a
    }

    /// Inverse of [`Airframe::allocation`], `None` when the geometry is singular (α = 0).
    pub fn allocation_inverse(&self) -> Option<Matrix6<f64>> {
        let a = self.allocation();
        let svd = a.svd(false, false);
        let smallest = svd.singular_values.min();
        let largest = svd.singular_values.max();
        // NaN-safe: a NaN singular value must also count as singular.
        if smallest.is_nan() || smallest <= 1e-9 * largest {
            return None;
        }
        a.try_inverse()
    }

    /// Rotor thrusts that hold a level hover (every rotor the same, by symmetry).
    pub fn hover_thrusts_n(&self, gravity_mps2: f64) -> Vector6<f64> {
        Vector6::repeat(self.mass_kg * gravity_mps2 / (ROTOR_COUNT as f64 * self.tilt_rad.cos()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_like() -> Airframe {
        Airframe { tilt_rad: 30f64.to_radians(), ..Airframe::reference() }
    }

    #[test]
    fn allocation_full_rank_and_round_trip() {
        let airframe = paper_like();
        let a = airframe.allocation();
        let inverse = airframe.allocation_inverse().expect("full rank for α = 30°");
        let wrench = Vector6::new(0.3, -0.2, 9.81, 0.05, -0.04, 0.02);
        let thrusts = inverse * wrench;
        assert!((a * thrusts - wrench).norm() < 1e-12);
        assert!((inverse * a - Matrix6::identity()).norm() < 1e-12);
    }

    #[test]
    fn untilted_hexacopter_is_not_fully_actuated() {
        let airframe = Airframe { tilt_rad: 0.0, ..paper_like() };
        assert!(airframe.allocation_inverse().is_none());
    }

    #[test]
    fn hover_thrusts_give_pure_lift() {
        let airframe = paper_like();
        let wrench = airframe.allocation() * airframe.hover_thrusts_n(9.81);
        assert!((wrench - Vector6::new(0.0, 0.0, 9.81, 0.0, 0.0, 0.0)).norm() < 1e-12);
    }
}
