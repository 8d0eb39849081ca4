//! How a vehicle is commanded (`autopilot` in the mission): this project's firmware takes the
//! law's `(r̄, p̄)` as the position + attitude setpoint pair; a stock PX4 takes one
//! SET_ATTITUDE_TARGET per tick with a body thrust, so the companion closes the paper's
//! position PD itself (MATH.md section 10, docs/PX4.md). Pure.
//!
//! The PX4 route: `f = m (g e3 + K1 (r̄ - r) - K2 ṙ)` (eq. 14, ground ENU, from the state the law
//! used), turned into body FRD with that state's attitude, normalised as PX4's control
//! allocation expects `thrust_body` (`ControlAllocationPseudoInverse`: one normalised unit is
//! `1 / s` N along any body axis, `s` the mean over rotors of the norm of each rotor's thrust
//! row of the effectiveness matrix's pseudo-inverse, read from the vehicle's `CA_ROTORn_*`), each
//! component clamped to `[-1, 1]` (counted). The attitude sent is the reference's, `w ≥ 0`.

use formation_sitl::plant::{RigidBodyState, GRAVITY_MPS2};
use nalgebra::{DMatrix, UnitQuaternion, Vector3};

use crate::link::axes::{swap, swap_quaternion};
use crate::link::codec::wire_quaternion;

/// One rotor as PX4's `CA_ROTORn_*` parameters describe it, body FRD.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaRotor {
    /// `CA_ROTORn_PX/PY/PZ`, m.
    pub position_m: Vector3<f64>,
    /// `CA_ROTORn_AX/AY/AZ` (normalised here, as PX4 does).
    pub axis: Vector3<f64>,
    /// `CA_ROTORn_CT`.
    pub thrust_coefficient: f64,
    /// `CA_ROTORn_KM`.
    pub moment_ratio: f64,
}

/// Why PX4's allocation of a geometry cannot take a 3-D body thrust.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AllocationError {
    /// Fewer than 6 independent wrench directions: not fully actuated.
    #[error("its CA_ geometry ({rotors} rotors) spans {rank} of the 6 wrench axes: not fully actuated, so thrust_body along body x and y cannot be made")]
    NotFullyActuated {
        /// `CA_ROTOR_COUNT`.
        rotors: usize,
        /// The effectiveness matrix's rank.
        rank: usize,
    },
}

/// PX4's normalisation of body thrust for `rotors`: normalised units per newton (`s` above).
pub fn thrust_scale_per_n(rotors: &[CaRotor]) -> Result<f64, AllocationError> {
    let mut effectiveness = DMatrix::<f64>::zeros(6, rotors.len());
    for (i, rotor) in rotors.iter().enumerate() {
        let axis = rotor.axis.try_normalize(f64::EPSILON).unwrap_or_else(Vector3::zeros);
        let ct = rotor.thrust_coefficient;
        let moment = rotor.position_m.cross(&axis) * ct - axis * (ct * rotor.moment_ratio);
        for j in 0..3 {
            effectiveness[(j, i)] = moment[j];
            effectiveness[(3 + j, i)] = axis[j] * ct;
        }
    }
    let svd = effectiveness.clone().svd(false, false);
    let largest = svd.singular_values.max();
    let rank = svd.singular_values.iter().filter(|s| **s > 1e-9 * largest).count();
    if rank < 6 {
        return Err(AllocationError::NotFullyActuated { rotors: rotors.len(), rank });
    }
    let mix = effectiveness
        .pseudo_inverse(1e-12)
        .map_err(|_| AllocationError::NotFullyActuated { rotors: rotors.len(), rank })?;
    let norms: Vec<f64> = (0..rotors.len()).map(|i| mix.view((i, 3), (1, 3)).norm()).collect();
    let nonzero = norms.iter().filter(|n| **n > f64::from(f32::EPSILON)).count().max(1);
    Ok(norms.iter().sum::<f64>() / nonzero as f64)
}

/// The PX4 route of one vehicle: the mission's mass and position gains, the vehicle's thrust
/// normalisation.
#[derive(Debug, Clone, PartialEq)]
pub struct Px4Route {
    /// The mission's mass, kg.
    pub mass_kg: f64,
    /// The mission's `K1`, 1/s².
    pub k1: Vector3<f64>,
    /// The mission's `K2`, 1/s.
    pub k2: Vector3<f64>,
    /// Normalised thrust units per newton (from the vehicle's `CA_ROTORn_*`).
    pub thrust_scale_per_n: f64,
}

/// One SET_ATTITUDE_TARGET of the route, as it goes on the wire.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4Setpoint {
    /// Attitude, body FRD → NED, `w ≥ 0`.
    pub q: [f32; 4],
    /// Normalised thrust, body FRD, each in [-1, 1].
    pub thrust_body: [f32; 3],
    /// A component was beyond ±1 and clamped.
    pub clamped: bool,
}

impl Px4Route {
    /// The setpoint for the law's position command `r̄` at `state` (the state the law was
    /// evaluated at: measured, or predicted to the command's effect), with the attitude target
    /// `attitude` (body RFU → ENU).
    pub fn setpoint(
        &self,
        position_command_m: &Vector3<f64>,
        state: &RigidBodyState,
        attitude: &UnitQuaternion<f64>,
    ) -> Px4Setpoint {
        let force_n = (Vector3::new(0.0, 0.0, GRAVITY_MPS2)
            + self.k1.component_mul(&(position_command_m - state.position_m))
            - self.k2.component_mul(&state.velocity_mps))
            * self.mass_kg;
        let thrust = swap(&state.attitude.inverse_transform_vector(&force_n)) * self.thrust_scale_per_n;
        let within = thrust.map(|t| if t.is_nan() { 0.0 } else { t.clamp(-1.0, 1.0) });
        let q = swap_quaternion(attitude.quaternion());
        let q = if q.w < 0.0 { -q } else { q };
        Px4Setpoint {
            q: wire_quaternion(&q),
            thrust_body: [within.x as f32, within.y as f32, within.z as f32],
            clamped: within != thrust,
        }
    }
}

/// How one vehicle is commanded.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Route {
    /// The position + attitude pair (this project's firmware).
    #[default]
    Pair,
    /// One SET_ATTITUDE_TARGET with `thrust_body` (stock PX4).
    Px4(Px4Route),
}

impl Route {
    /// The route in the words of the log.
    pub fn name(&self) -> String {
        match self {
            Route::Pair => "the position + attitude setpoint pair".to_owned(),
            Route::Px4(px4) => format!(
                "the PX4 route (SET_ATTITUDE_TARGET with thrust_body, {:.4} normalised units per N)",
                px4.thrust_scale_per_n
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hexacopter with arms at 60° and rotors tilted ±45° about their arms (the paper's
    /// airframe), in PX4's FRD terms, `CT` 6 N, `KM` ±0.016 m.
    fn tilted_hexacopter() -> Vec<CaRotor> {
        (0..6)
            .map(|k| {
                let azimuth = k as f64 * std::f64::consts::FRAC_PI_3;
                let tilt = if k % 2 == 0 { 45f64.to_radians() } else { -45f64.to_radians() };
                // RFU, then the FRD swap (y, x, -z).
                let axis = Vector3::new(tilt.sin() * azimuth.sin(), -tilt.sin() * azimuth.cos(), tilt.cos());
                let position = Vector3::new(azimuth.cos(), azimuth.sin(), 0.0) * 0.5;
                CaRotor {
                    position_m: swap(&position),
                    axis: swap(&axis),
                    thrust_coefficient: 6.0,
                    moment_ratio: if k % 2 == 0 { 0.016 } else { -0.016 },
                }
            })
            .collect()
    }

    #[test]
    fn hover_needs_the_weight_over_the_allocations_unit_along_minus_z() {
        let scale = thrust_scale_per_n(&tilted_hexacopter()).unwrap();
        let route =
            Px4Route { mass_kg: 1.0, k1: Vector3::repeat(1.0), k2: Vector3::repeat(2.0), thrust_scale_per_n: scale };
        let state = RigidBodyState::at_rest(Vector3::new(1.0, 2.0, 3.0), UnitQuaternion::identity());
        let sp = route.setpoint(&state.position_m, &state, &UnitQuaternion::identity());
        assert_eq!(sp.q, [1.0, 0.0, 0.0, 0.0]);
        assert!((f64::from(sp.thrust_body[2]) + GRAVITY_MPS2 * scale).abs() < 1e-6, "{:?}", sp.thrust_body);
        assert_eq!((sp.thrust_body[0], sp.thrust_body[1]), (0.0, 0.0));
        // 1 m east of where it is: the force points east, in body FRD that is body right (y).
        let sp = route.setpoint(&(state.position_m + Vector3::x()), &state, &UnitQuaternion::identity());
        assert!((f64::from(sp.thrust_body[1]) - scale).abs() < 1e-6 && sp.thrust_body[0] == 0.0);
        assert!(!sp.clamped);
        // Far away: clamped, and said so.
        let far = route.setpoint(&(state.position_m + 1000.0 * Vector3::x()), &state, &UnitQuaternion::identity());
        assert!(far.clamped && far.thrust_body[1] == 1.0);
    }

    #[test]
    fn a_planar_quadrotor_is_refused() {
        let quad: Vec<CaRotor> = (0..4)
            .map(|k| {
                let a = std::f64::consts::FRAC_PI_4 + k as f64 * std::f64::consts::FRAC_PI_2;
                CaRotor {
                    position_m: Vector3::new(a.cos(), a.sin(), 0.0) * 0.25,
                    axis: Vector3::new(0.0, 0.0, -1.0),
                    thrust_coefficient: 6.5,
                    moment_ratio: if k % 2 == 0 { 0.05 } else { -0.05 },
                }
            })
            .collect();
        assert_eq!(thrust_scale_per_n(&quad), Err(AllocationError::NotFullyActuated { rotors: 4, rank: 4 }));
    }
}
