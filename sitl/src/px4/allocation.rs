//! PX4's control allocation for rotors, as `ActuatorEffectivenessRotors` and
//! `ControlAllocationPseudoInverse` compute it, for this airframe: the geometry in PX4's terms
//! (the `CA_ROTORn_*` parameters, body FRD), the 6×6 effectiveness matrix, its pseudo-inverse
//! normalised so that a normalised torque and thrust setpoint (what the rate controller and
//! `thrust_body` carry) maps to actuator commands in `[0, 1]`, and the physical wrench one unit
//! of each normalised axis is.
//!
//! PX4's effectiveness of rotor `i` (axis `a_i`, position `p_i`, thrust coefficient `ct_i`,
//! moment ratio `km_i`): thrust `ct a`, moment `ct p × a - ct km a`, per unit of actuator
//! command. Normalisation (`updateControlAllocationMatrixScale`): roll and pitch columns of the
//! pseudo-inverse divided by `sqrt(max(|col0|², |col1|²) / (n / 2))`, yaw by the largest entry
//! of its column, the three thrust columns by the mean over rotors of the norm of each rotor's
//! thrust row. Pure.

use nalgebra::{Matrix6, SVector, Vector3, Vector6};

use crate::airframe::{Airframe, ROTOR_COUNT};
use crate::frames::swap_vector;

/// One rotor in PX4's terms (`CA_ROTORn_*`), body FRD.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4Rotor {
    /// `CA_ROTORn_PX/PY/PZ`: position, m, FRD.
    pub position_m: Vector3<f64>,
    /// `CA_ROTORn_AX/AY/AZ`: thrust axis, unit, FRD (`(0, 0, -1)` for an upright rotor).
    pub axis: Vector3<f64>,
    /// `CA_ROTORn_CT`: thrust at full command, N (PX4's linearised thrust model).
    pub thrust_coefficient_n: f64,
    /// `CA_ROTORn_KM`: drag torque per unit thrust, m; positive for a counter-clockwise rotor.
    pub moment_ratio_m: f64,
}

/// The rotors of `airframe` as PX4's parameters describe them: FRD positions and axes, the
/// largest thrust as `CT` (the command range `[0, 1]` spans 0 to `CT` N), `KM = spin · c_τ`.
pub fn px4_rotors(airframe: &Airframe) -> [Px4Rotor; ROTOR_COUNT] {
    std::array::from_fn(|k| Px4Rotor {
        position_m: swap_vector(&airframe.rotor_position_m(k)),
        axis: swap_vector(&airframe.rotor_axis(k)),
        thrust_coefficient_n: airframe.rotor_max_thrust_n,
        moment_ratio_m: airframe.rotor_spin(k) * airframe.drag_torque_per_thrust_m,
    })
}

/// PX4's allocation of one airframe: the normalised mix and the scales it was normalised by.
#[derive(Debug, Clone, PartialEq)]
pub struct Px4Allocation {
    /// Rows: rotors; columns: roll, pitch, yaw torque and x, y, z thrust (FRD), normalised.
    mix: Matrix6<f64>,
    /// `_control_allocation_scale`: per axis, what the normalisation divided by.
    scale: Vector6<f64>,
    /// Each rotor's `CT`, N.
    thrust_coefficient_n: Vector6<f64>,
}

impl Px4Allocation {
    /// The allocation of `rotors`; `None` when the geometry is not fully actuated.
    pub fn new(rotors: &[Px4Rotor; ROTOR_COUNT]) -> Option<Px4Allocation> {
        let mut effectiveness = Matrix6::zeros();
        for (i, rotor) in rotors.iter().enumerate() {
            let axis = rotor.axis.normalize();
            let ct = rotor.thrust_coefficient_n;
            let moment = rotor.position_m.cross(&axis) * ct - axis * (ct * rotor.moment_ratio_m);
            let thrust = axis * ct;
            for j in 0..3 {
                effectiveness[(j, i)] = moment[j];
                effectiveness[(j + 3, i)] = thrust[j];
            }
        }
        let singular = effectiveness.singular_values();
        // Rank 6 with margin; a NaN figure fails too.
        let well_conditioned = singular.min() > 1e-9 * singular.max();
        if !well_conditioned {
            return None;
        }
        let mut mix = effectiveness.try_inverse()?;
        let n = ROTOR_COUNT as f64;
        let roll_pitch = (mix.column(0).norm_squared().max(mix.column(1).norm_squared()) / (n / 2.0)).sqrt();
        let yaw = mix.column(2).max();
        let thrust = (0..ROTOR_COUNT).map(|i| mix.fixed_view::<1, 3>(i, 3).norm()).sum::<f64>() / n;
        let scale = Vector6::new(roll_pitch, roll_pitch, yaw, thrust, thrust, thrust);
        for j in 0..6 {
            if scale[j] > f64::EPSILON {
                mix.column_mut(j).unscale_mut(scale[j]);
            }
        }
        let thrust_coefficient_n = Vector6::from_fn(|i, _| rotors[i].thrust_coefficient_n);
        Some(Px4Allocation { mix, scale, thrust_coefficient_n })
    }

    /// The allocation of this SITL's airframe.
    pub fn of(airframe: &Airframe) -> Option<Px4Allocation> {
        Px4Allocation::new(&px4_rotors(airframe))
    }

    /// Actuator commands in `[0, 1]` (clipped, as PX4's pseudo-inverse allocation does) for
    /// the normalised torque (roll, pitch, yaw; FRD) and thrust (FRD).
    pub fn actuators(&self, torque: &Vector3<f64>, thrust: &Vector3<f64>) -> Vector6<f64> {
        let control: SVector<f64, 6> = Vector6::new(torque.x, torque.y, torque.z, thrust.x, thrust.y, thrust.z);
        (self.mix * control).map(|u| u.clamp(0.0, 1.0))
    }

    /// Rotor thrust commands, N, for actuator commands `u` (PX4's linear model: `CT u`).
    pub fn rotor_thrusts_n(&self, actuators: &Vector6<f64>) -> Vector6<f64> {
        actuators.component_mul(&self.thrust_coefficient_n)
    }

    /// One normalised unit of torque about FRD roll, pitch, yaw, in N·m.
    pub fn torque_unit_nm(&self) -> Vector3<f64> {
        Vector3::new(1.0 / self.scale[0], 1.0 / self.scale[1], 1.0 / self.scale[2])
    }

    /// One normalised unit of thrust along any body axis, in N.
    pub fn thrust_unit_n(&self) -> f64 {
        1.0 / self.scale[3]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::airframe::Airframe;

    #[test]
    fn a_normalised_setpoint_is_the_physical_wrench_over_the_scale() {
        let airframe = Airframe::reference();
        let allocation = Px4Allocation::of(&airframe).expect("the tilted hexacopter is fully actuated");
        let (torque, thrust) = (Vector3::new(0.02, -0.01, 0.03), Vector3::new(0.05, -0.04, -0.3));
        let thrusts = allocation.rotor_thrusts_n(&allocation.actuators(&torque, &thrust));
        // The wrench of those thrusts, in FRD, from the airframe's own allocation (RFU).
        let body = airframe.allocation() * thrusts;
        let force_frd = swap_vector(&Vector3::new(body[0], body[1], body[2]));
        let torque_frd = swap_vector(&Vector3::new(body[3], body[4], body[5]));
        assert!((force_frd - thrust * allocation.thrust_unit_n()).norm() < 1e-9, "{force_frd}");
        assert!((torque_frd - torque.component_mul(&allocation.torque_unit_nm())).norm() < 1e-9, "{torque_frd}");
        // Hover: 9.81 N up is a normalised -z thrust of m g / unit, within [-1, 1].
        let hover = 9.81 / allocation.thrust_unit_n();
        assert!((0.1..1.0).contains(&hover), "hover at {hover}");
    }

    #[test]
    fn an_untilted_hexacopter_has_no_allocation() {
        let flat = Airframe { tilt_rad: 0.0, ..Airframe::reference() };
        assert_eq!(Px4Allocation::of(&flat), None);
    }
}
