//! A vehicle's estimate frame after scripted estimator resets: the frame its autopilot
//! estimates, reports and flies its own loops in, a rigid motion of the world's. Each reset
//! moves the estimate of the vehicle's position by the scripted jump and turns the frame by
//! the scripted yaw about the vertical through that (estimated) position, so at the instant
//! of a reset the reported position jumps by exactly the scripted amount, the reported
//! heading and velocity turn by the yaw jump, and the vehicle itself does not move. A rotation
//! about the vertical and a translation leave gravity, the rigid-body equations and every
//! body-axis quantity as they are: the vehicle flies in the estimate frame exactly as it would
//! in the world's. Pure.

use nalgebra::{UnitQuaternion, Vector3};

use crate::plant::{RigidBodyState, Wrench};

/// `p_estimate = rotation · p_world + translation`, `rotation` a turn about ENU up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct EstimateFrame {
    rotation: UnitQuaternion<f64>,
    translation_m: Vector3<f64>,
}

impl Default for EstimateFrame {
    /// The world's own frame (no reset yet).
    fn default() -> Self {
        Self { rotation: UnitQuaternion::identity(), translation_m: Vector3::zeros() }
    }
}

impl EstimateFrame {
    /// The frame after one more reset, while the vehicle's true state is `world`: its
    /// estimated position moves by `position_m` (ENU, m) and the frame turns by `yaw_deg`
    /// (counter-clockwise from above) about the vertical through the estimated position.
    pub(super) fn reset(&self, world: &RigidBodyState, position_m: Vector3<f64>, yaw_deg: f64) -> EstimateFrame {
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians());
        let pivot = self.rotation * world.position_m + self.translation_m;
        EstimateFrame {
            rotation: turn * self.rotation,
            translation_m: turn * self.translation_m + pivot - turn * pivot + position_m,
        }
    }

    /// `world` as the vehicle estimates it.
    pub(super) fn estimate(&self, world: &RigidBodyState) -> RigidBodyState {
        RigidBodyState {
            position_m: self.rotation * world.position_m + self.translation_m,
            velocity_mps: self.rotation * world.velocity_mps,
            attitude: self.rotation * world.attitude,
            angular_velocity_radps: world.angular_velocity_radps,
        }
    }

    /// The true state of a vehicle whose estimate is `estimate`.
    pub(super) fn world(&self, estimate: &RigidBodyState) -> RigidBodyState {
        let back = self.rotation.inverse();
        RigidBodyState {
            position_m: back * (estimate.position_m - self.translation_m),
            velocity_mps: back * estimate.velocity_mps,
            attitude: back * estimate.attitude,
            angular_velocity_radps: estimate.angular_velocity_radps,
        }
    }

    /// A wrench of the world (force in ground axes, torque in body axes) in the estimate frame.
    pub(super) fn wrench(&self, world: &Wrench) -> Wrench {
        Wrench { force_n: self.rotation * world.force_n, torque_nm: world.torque_nm }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moving() -> RigidBodyState {
        RigidBodyState {
            position_m: Vector3::new(3.0, -2.0, 5.0),
            velocity_mps: Vector3::new(1.0, 0.0, 0.5),
            attitude: UnitQuaternion::from_euler_angles(0.1, -0.05, 0.3),
            angular_velocity_radps: Vector3::new(0.2, 0.1, -0.3),
        }
    }

    #[test]
    fn a_reset_jumps_the_estimate_by_the_script_and_leaves_the_vehicle_where_it_is() {
        let world = moving();
        let frame = EstimateFrame::default().reset(&world, Vector3::new(0.5, 0.0, 0.0), 10.0);
        let estimate = frame.estimate(&world);
        assert!((estimate.position_m - world.position_m - Vector3::new(0.5, 0.0, 0.0)).norm() < 1e-12);
        // The velocity and the heading turn by 10° about up; body rates do not change.
        let turned = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 10f64.to_radians());
        assert!((estimate.velocity_mps - turned * world.velocity_mps).norm() < 1e-12);
        assert!((estimate.attitude.angle_to(&world.attitude) - 10f64.to_radians()).abs() < 1e-12);
        assert_eq!(estimate.angular_velocity_radps, world.angular_velocity_radps);
        // Back to the world exactly (to rounding).
        let back = frame.world(&estimate);
        assert!((back.position_m - world.position_m).norm() < 1e-12);
        assert!(back.attitude.angle_to(&world.attitude) < 1e-12);
        // A second reset jumps the estimate again by its own amount, from where it was.
        let mut later = world;
        later.position_m += Vector3::new(2.0, 1.0, 0.0);
        let before = frame.estimate(&later).position_m;
        let twice = frame.reset(&later, Vector3::new(0.0, 0.0, -0.2), -30.0);
        assert!((twice.estimate(&later).position_m - before - Vector3::new(0.0, 0.0, -0.2)).norm() < 1e-12);
        // Gravity (a vertical force) is the same in both frames.
        let weight = Wrench { force_n: Vector3::new(0.0, 0.0, -9.8), torque_nm: Vector3::new(0.1, 0.0, 0.0) };
        assert!((twice.wrench(&weight).force_n - weight.force_n).norm() < 1e-12);
    }
}
