//! PX4's control allocation for rotors, as `ActuatorEffectivenessRotors` and
//! `ControlAllocationPseudoInverse` compute it, for this airframe: the geometry in PX4's terms
//! (the `CA_ROTORn_*` parameters, body FRD), the 6×6 effectiveness matrix, its pseudo-inverse
//! normalised so that a normalised torque and thrust setpoint (what the rate controller and
//! `thrust_body` carry) maps to actuator commands in `[0, 1]`, and the physical wrench one unit
//! of each normalised axis is.
//!
//! PX4's effectiveness of rotor `i` (axis `a_i`, position `p_i`, thrust coefficient `ct_i`,
//! moment ratio `km_i`): thrust `ct a`, moment `ct p × a - ct km a`, per unit of actuator
//! command; `ControlAllocator` zeroes a row whose entries are all at most 0.05. Normalisation
//! (PX4 1.14 and later, `ControlAllocationPseudoInverse::updateControlAllocationMatrixScale`):
//! roll and pitch columns of the pseudo-inverse divided by the larger of
//! `sqrt(|col|² / (n / 2))` for the two, `n` the rotors whose entry exceeds `1e-3`; yaw by the
//! largest entry of its column; each thrust column by the mean of its entries' magnitudes over
//! the rotors where it is non-zero (a column with none takes z's). Then
//! `normalizeControlAllocationMatrix` zeroes every entry below `1e-3`. Pure.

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

/// PX4's `1e-3f`: a mix entry below it is zeroed after normalisation, and a roll or pitch
/// entry counts towards its scale above it.
const SMALL_MIX: f64 = 1e-3;
/// `ControlAllocator` zeroes an effectiveness row whose entries are all at most this.
const WEAK_ROW: f64 = 0.05;

/// PX4's effectiveness matrix of `rotors`: rows roll, pitch, yaw moment and x, y, z thrust
/// (FRD) per unit of actuator command, columns rotors; a rotor with a zero axis or `CT` is
/// left out, a weak row zeroed.
fn effectiveness(rotors: &[Px4Rotor; ROTOR_COUNT]) -> Matrix6<f64> {
    let mut effectiveness = Matrix6::zeros();
    let epsilon = f64::from(f32::EPSILON);
    for (i, rotor) in rotors.iter().enumerate() {
        let (norm, ct) = (rotor.axis.norm(), rotor.thrust_coefficient_n);
        // A NaN figure leaves the rotor out too.
        let usable = norm > epsilon && ct.abs() >= epsilon;
        if !usable {
            continue;
        }
        let axis = rotor.axis / norm;
        let moment = rotor.position_m.cross(&axis) * ct - axis * (ct * rotor.moment_ratio_m);
        let thrust = axis * ct;
        for j in 0..3 {
            effectiveness[(j, i)] = moment[j];
            effectiveness[(j + 3, i)] = thrust[j];
        }
    }
    for j in 0..6 {
        if effectiveness.row(j).iter().all(|e| e.abs() <= WEAK_ROW) {
            effectiveness.row_mut(j).fill(0.0);
        }
    }
    effectiveness
}

/// `updateControlAllocationMatrixScale` of the raw pseudo-inverse `mix`: per column (roll,
/// pitch, yaw, x, y, z), what it is divided by.
fn control_allocation_scale(mix: &Matrix6<f64>) -> Vector6<f64> {
    let roll_pitch_of = |j: usize| {
        let counted = mix.column(j).iter().filter(|m| m.abs() > SMALL_MIX).count();
        if counted == 0 {
            1.0
        } else {
            (mix.column(j).norm_squared() / (counted as f64 / 2.0)).sqrt()
        }
    };
    let roll_pitch = roll_pitch_of(0).max(roll_pitch_of(1));
    // PX4 takes the signed maximum over its 16 actuator rows, the unused ones 0.
    let yaw = mix.column(2).max().max(0.0);
    let thrust_of = |j: usize| {
        let counted = mix.column(j).iter().filter(|m| m.abs() > f64::from(f32::EPSILON)).count();
        (counted > 0).then(|| mix.column(j).abs().sum() / counted as f64)
    };
    let z = thrust_of(5).unwrap_or(1.0);
    Vector6::new(roll_pitch, roll_pitch, yaw, thrust_of(3).unwrap_or(z), thrust_of(4).unwrap_or(z), z)
}

/// PX4's allocation of one airframe: the normalised mix and the scales it was normalised by.
#[derive(Debug, Clone, PartialEq)]
pub struct Px4Allocation {
    /// Rows: rotors; columns: roll, pitch, yaw torque and x, y, z thrust (FRD), normalised.
    mix: Matrix6<f64>,
    /// `_control_allocation_scale`: per axis, what the normalisation divided by (1 where PX4's
    /// guard left the column as it was).
    scale: Vector6<f64>,
    /// Each rotor's `CT`, N.
    thrust_coefficient_n: Vector6<f64>,
}

impl Px4Allocation {
    /// The allocation of `rotors`; `None` when the geometry is not fully actuated.
    pub fn new(rotors: &[Px4Rotor; ROTOR_COUNT]) -> Option<Px4Allocation> {
        let effectiveness = effectiveness(rotors);
        let singular = effectiveness.singular_values();
        // Rank 6 with margin; a NaN figure fails too.
        let well_conditioned = singular.min() > 1e-9 * singular.max();
        if !well_conditioned {
            return None;
        }
        let mut mix = effectiveness.try_inverse()?;
        let scale = control_allocation_scale(&mix);
        // normalizeControlAllocationMatrix: x's scale gates all three thrust columns.
        let gates = [0, 0, 2, 3, 3, 3];
        for (j, gate) in gates.into_iter().enumerate() {
            if scale[gate] > f64::from(f32::EPSILON) {
                mix.column_mut(j).unscale_mut(scale[j]);
            }
        }
        mix.apply(|m| {
            if m.abs() < SMALL_MIX {
                *m = 0.0;
            }
        });
        let scale = Vector6::from_fn(|j, _| if scale[gates[j]] > f64::from(f32::EPSILON) { scale[j] } else { 1.0 });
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

    /// One normalised unit of thrust along body FRD x, y, z, in N.
    pub fn thrust_unit_n(&self) -> Vector3<f64> {
        Vector3::new(1.0 / self.scale[3], 1.0 / self.scale[4], 1.0 / self.scale[5])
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
        assert!((force_frd - thrust.component_mul(&allocation.thrust_unit_n())).norm() < 1e-9, "{force_frd}");
        assert!((torque_frd - torque.component_mul(&allocation.torque_unit_nm())).norm() < 1e-9, "{torque_frd}");
        // Hover: 9.81 N up is a normalised -z thrust of m g / unit, within [-1, 1].
        let hover = 9.81 / allocation.thrust_unit_n().z;
        assert!((0.1..1.0).contains(&hover), "hover at {hover}");
    }

    #[test]
    fn an_untilted_hexacopter_has_no_allocation() {
        let flat = Airframe { tilt_rad: 0.0, ..Airframe::reference() };
        assert_eq!(Px4Allocation::of(&flat), None);
    }
}
