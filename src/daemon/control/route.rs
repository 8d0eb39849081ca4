//! How a vehicle is commanded (`autopilot` in the mission): this project's firmware takes the
//! law's `(r̄, p̄)` as the position + attitude setpoint pair; a stock PX4 takes one
//! SET_ATTITUDE_TARGET per tick with a body thrust, so the companion closes the paper's
//! position PD itself (MATH.md section 10, docs/PX4.md). Pure.
//!
//! The PX4 route: `f = m (g e3 + K1 (r̄ - r) - K2 ṙ)` (eq. 14, ground ENU, from the state the law
//! used), turned into body FRD with that state's attitude, normalised per body axis as PX4's
//! control allocation expects `thrust_body` (PX4 1.14 and later,
//! `ControlAllocationPseudoInverse::updateControlAllocationMatrixScale`: the scale of axis `j` is
//! the mean of `|mix(i, 3 + j)|` over the rotors where it is non-zero, `mix` the pseudo-inverse
//! of the effectiveness matrix made from the vehicle's `CA_ROTORn_*`), each component clamped to
//! `[-1, 1]` (counted). The attitude sent is the reference's, `w ≥ 0`.

use formation_physics::plant::{RigidBodyState, GRAVITY_MPS2};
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
        /// The effectiveness matrix's rank (after PX4 zeroes its weak rows).
        rank: usize,
    },
}

/// `FLT_EPSILON`, PX4's threshold for a non-zero axis, thrust coefficient or scale.
const FLT_EPSILON: f64 = f32::EPSILON as f64;
/// PX4's `ControlAllocator` zeroes an effectiveness row whose entries are all at most this
/// (`update_effectiveness_matrix_if_needed`): an axis with marginal authority is not controlled.
const WEAK_ROW: f64 = 0.05;
/// A mix entry counts towards the roll and pitch scales above this (PX4's `1e-3f`).
const NON_ZERO_TORQUE: f64 = 1e-3;

/// PX4's normalisation of a geometry: `_control_allocation_scale`, what the allocation divides
/// each column of its pseudo-inverse by, so that a normalised setpoint of `1` on an axis is
/// `1 / scale` N (thrust) or N·m (torque) of that axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4Normalisation {
    /// Normalised `thrust_body` units per newton along body FRD x, y, z.
    pub(crate) thrust_per_n: Vector3<f64>,
    /// Normalised torque units per N·m about FRD roll, pitch, yaw.
    pub torque_per_nm: Vector3<f64>,
}

impl Px4Normalisation {
    /// One normalised unit of `thrust_body` along body FRD x, y, z, N.
    pub fn thrust_unit_n(&self) -> Vector3<f64> {
        self.thrust_per_n.map(|s| 1.0 / s)
    }
}

/// PX4's effectiveness matrix of `rotors` (`ActuatorEffectivenessRotors::computeEffectivenessMatrix`:
/// rows roll, pitch, yaw moment and x, y, z thrust, FRD, per unit of actuator command; a rotor
/// with a zero axis or `CT` is left out), with the weak rows zeroed as `ControlAllocator` does.
fn effectiveness(rotors: &[CaRotor]) -> DMatrix<f64> {
    let mut effectiveness = DMatrix::<f64>::zeros(6, rotors.len());
    for (i, rotor) in rotors.iter().enumerate() {
        let norm = rotor.axis.norm();
        let ct = rotor.thrust_coefficient;
        // A NaN figure leaves the rotor out too.
        let usable = norm > FLT_EPSILON && ct.abs() >= FLT_EPSILON;
        if !usable {
            continue;
        }
        let axis = rotor.axis / norm;
        let moment = rotor.position_m.cross(&axis) * ct - axis * (ct * rotor.moment_ratio);
        for j in 0..3 {
            effectiveness[(j, i)] = moment[j];
            effectiveness[(3 + j, i)] = axis[j] * ct;
        }
    }
    for mut row in effectiveness.row_iter_mut() {
        if row.iter().all(|e| e.abs() <= WEAK_ROW) {
            row.fill(0.0);
        }
    }
    effectiveness
}

/// PX4's roll (or pitch) scale of a pseudo-inverse column: `sqrt(|col|² / (n / 2))`, `n` the
/// rotors whose entry exceeds `1e-3`; 1 when there are none.
fn roll_pitch_scale(column: &[f64]) -> f64 {
    let counted = column.iter().filter(|m| m.abs() > NON_ZERO_TORQUE).count();
    if counted == 0 {
        return 1.0;
    }
    (column.iter().map(|m| m * m).sum::<f64>() / (counted as f64 / 2.0)).sqrt()
}

/// PX4's thrust scale of a pseudo-inverse column: the mean of `|entry|` over the non-zero
/// entries; `None` when there are none.
fn thrust_axis_scale(column: &[f64]) -> Option<f64> {
    let counted = column.iter().filter(|m| m.abs() > FLT_EPSILON).count();
    (counted > 0).then(|| column.iter().map(|m| m.abs()).sum::<f64>() / counted as f64)
}

/// PX4's normalisation of `rotors` (`updateControlAllocationMatrixScale` and the guards of
/// `normalizeControlAllocationMatrix`, where a scale at most `FLT_EPSILON` leaves its columns
/// as they are: 1 unit per N), refused when the geometry does not span all six wrench axes.
pub fn px4_normalisation(rotors: &[CaRotor]) -> Result<Px4Normalisation, AllocationError> {
    let effectiveness = effectiveness(rotors);
    let svd = effectiveness.clone().svd(false, false);
    let largest = svd.singular_values.max();
    let rank = svd.singular_values.iter().filter(|s| **s > 1e-9 * largest).count();
    let not_fully_actuated = AllocationError::NotFullyActuated { rotors: rotors.len(), rank };
    if rank < 6 {
        return Err(not_fully_actuated);
    }
    let mix = effectiveness.pseudo_inverse(1e-12).map_err(|_| not_fully_actuated)?;
    let column = |j: usize| mix.column(j).iter().copied().collect::<Vec<f64>>();
    let roll_pitch = roll_pitch_scale(&column(0)).max(roll_pitch_scale(&column(1)));
    // A signed maximum over PX4's 16 actuator rows, the unused ones 0.
    let yaw = column(2).into_iter().fold(0.0, f64::max);
    let z = thrust_axis_scale(&column(5)).unwrap_or(1.0);
    let thrust =
        Vector3::new(thrust_axis_scale(&column(3)).unwrap_or(z), thrust_axis_scale(&column(4)).unwrap_or(z), z);
    let applied = |scale: f64, gate: f64| if gate > FLT_EPSILON { scale } else { 1.0 };
    Ok(Px4Normalisation {
        thrust_per_n: thrust.map(|s| applied(s, thrust.x)),
        torque_per_nm: Vector3::new(
            applied(roll_pitch, roll_pitch),
            applied(roll_pitch, roll_pitch),
            applied(yaw, yaw),
        ),
    })
}

/// Which of the mission's attitudes a hover figure is taken in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum HoverAttitude {
    /// The vehicle's start attitude (`vehicles[i].initial_attitude_euler123_deg`).
    Start,
    /// Its attitude at the end of the reference (the formation's final attitude times the
    /// vehicle's in the formation).
    Final,
}

impl HoverAttitude {
    /// `start` or `final`, as `links.json` writes it.
    pub(crate) fn name(self) -> &'static str {
        match self {
            HoverAttitude::Start => "start",
            HoverAttitude::Final => "final",
        }
    }
}

/// The `thrust_body` that holds a vehicle still at the mission's mass, in whichever of its
/// start and final attitudes needs the larger share of the clamp, and what the clamp leaves.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Px4Hover {
    /// Normalised, body FRD (`z` negative: up).
    pub thrust_body: [f64; 3],
    /// `1 - |thrust_body|` per axis: what the clamp at ±1 leaves for the position PD and the
    /// law's switching term.
    pub clamp_margin: [f64; 3],
    /// The attitude it is taken in.
    pub(crate) attitude: HoverAttitude,
    /// The vehicle's ODOMETRY rate, `1e6 / EKF2_PREDICT_US` Hz, which the guidance rate may not
    /// exceed; `None` when the vehicle did not answer `EKF2_PREDICT_US`.
    pub odometry_hz: Option<f64>,
}

impl Px4Hover {
    /// The hover of a vehicle of `mass_kg` normalised by `thrust_per_n` (FRD), in the larger of
    /// its needs at `start` and `end` (body RFU → ENU); the start's when they are equal.
    pub(crate) fn new(
        mass_kg: f64,
        thrust_per_n: &Vector3<f64>,
        start: &UnitQuaternion<f64>,
        end: &UnitQuaternion<f64>,
    ) -> Px4Hover {
        let need = |attitude: &UnitQuaternion<f64>| {
            let weight_n = Vector3::new(0.0, 0.0, mass_kg * GRAVITY_MPS2);
            swap(&attitude.inverse_transform_vector(&weight_n)).component_mul(thrust_per_n)
        };
        let (at_start, at_end) = (need(start), need(end));
        let (thrust, attitude) = if at_end.amax() > at_start.amax() {
            (at_end, HoverAttitude::Final)
        } else {
            (at_start, HoverAttitude::Start)
        };
        Px4Hover {
            thrust_body: thrust.into(),
            clamp_margin: thrust.map(|t| 1.0 - t.abs()).into(),
            attitude,
            odometry_hz: None,
        }
    }

    /// The largest component's share of the clamp, `max |thrust_body|` (NaN if any is).
    pub(crate) fn share(&self) -> f64 {
        self.thrust_body.iter().map(|t| t.abs()).fold(0.0, |m, t| if t.is_nan() || t > m { t } else { m })
    }
}

/// The PX4 route of one vehicle: the mission's mass and position gains, the vehicle's thrust
/// normalisation.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Px4Route {
    /// The mission's mass, kg.
    pub(crate) mass_kg: f64,
    /// The mission's `K1`, 1/s².
    pub(crate) k1: Vector3<f64>,
    /// The mission's `K2`, 1/s.
    pub(crate) k2: Vector3<f64>,
    /// PX4's normalisation of the vehicle's `CA_ROTORn_*` geometry.
    pub(crate) normalisation: Px4Normalisation,
    /// What hovering takes of the clamp.
    pub(crate) hover: Px4Hover,
}

/// One SET_ATTITUDE_TARGET of the route, as it goes on the wire.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Px4Setpoint {
    /// Attitude, body FRD → NED, `w ≥ 0`.
    pub(crate) q: [f32; 4],
    /// Normalised thrust, body FRD, each in [-1, 1].
    pub(crate) thrust_body: [f32; 3],
    /// A component was beyond ±1 and clamped.
    pub(crate) clamped: bool,
}

impl Px4Route {
    /// The setpoint for the law's position command `r̄` at `state` (the state the law was
    /// evaluated at: measured, or predicted to the command's effect), with the attitude target
    /// `attitude` (body RFU → ENU).
    pub(crate) fn setpoint(
        &self,
        position_command_m: &Vector3<f64>,
        state: &RigidBodyState,
        attitude: &UnitQuaternion<f64>,
    ) -> Px4Setpoint {
        let force_n = (Vector3::new(0.0, 0.0, GRAVITY_MPS2)
            + self.k1.component_mul(&(position_command_m - state.position_m))
            - self.k2.component_mul(&state.velocity_mps))
            * self.mass_kg;
        let thrust =
            swap(&state.attitude.inverse_transform_vector(&force_n)).component_mul(&self.normalisation.thrust_per_n);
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

/// What one vehicle is sent at a tick on its route, less the header the loop stamps (system
/// id, `time_boot_ms`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Outgoing {
    /// The pair: SET_POSITION_TARGET_LOCAL_NED with `r̄` (ground ENU, m) and
    /// SET_ATTITUDE_TARGET with `p̄` as a quaternion (body RFU → ENU).
    Pair {
        /// `r̄`, ground ENU, m.
        position_m: Vector3<f64>,
        /// `p̄`'s quaternion, body RFU → ENU.
        attitude: UnitQuaternion<f64>,
    },
    /// The PX4 route's one SET_ATTITUDE_TARGET with `thrust_body`.
    Px4(Px4Setpoint),
    /// No setpoint: a PX4 vehicle lost by its link.
    Nothing,
}

/// How one vehicle is commanded.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) enum Route {
    /// The position + attitude pair (this project's firmware).
    #[default]
    Pair,
    /// One SET_ATTITUDE_TARGET with `thrust_body` (stock PX4).
    Px4(Px4Route),
}

impl Route {
    /// The PX4 route's hover figures; `None` for the pair.
    pub(crate) fn px4_hover(&self) -> Option<Px4Hover> {
        match self {
            Route::Pair => None,
            Route::Px4(px4) => Some(px4.hover),
        }
    }

    /// The route in the words of the log.
    pub(crate) fn name(&self) -> String {
        match self {
            Route::Pair => "the position + attitude setpoint pair".to_owned(),
            Route::Px4(px4) => {
                let unit = px4.normalisation.thrust_unit_n();
                let hover = px4.hover.thrust_body;
                format!(
                    "the PX4 route (SET_ATTITUDE_TARGET with thrust_body; one normalised unit is {:.2} / {:.2} / \
                     {:.2} N along body x / y / z; hover at ({:.3}, {:.3}, {:.3}) in the {} attitude)",
                    unit.x,
                    unit.y,
                    unit.z,
                    hover[0],
                    hover[1],
                    hover[2],
                    px4.hover.attitude.name()
                )
            }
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
    fn hover_needs_the_weight_over_the_allocations_z_unit_along_minus_z() {
        let normalisation = px4_normalisation(&tilted_hexacopter()).unwrap();
        let s = normalisation.thrust_per_n;
        let level = UnitQuaternion::identity();
        let hover = Px4Hover::new(1.0, &s, &level, &level);
        let route = Px4Route { mass_kg: 1.0, k1: Vector3::repeat(1.0), k2: Vector3::repeat(2.0), normalisation, hover };
        let state = RigidBodyState::at_rest(Vector3::new(1.0, 2.0, 3.0), level);
        let sp = route.setpoint(&state.position_m, &state, &level);
        assert_eq!(sp.q, [1.0, 0.0, 0.0, 0.0]);
        assert!((f64::from(sp.thrust_body[2]) + GRAVITY_MPS2 * s.z).abs() < 1e-6, "{:?}", sp.thrust_body);
        assert_eq!((sp.thrust_body[0], sp.thrust_body[1]), (0.0, 0.0));
        assert!((hover.thrust_body[2] + GRAVITY_MPS2 * s.z).abs() < 1e-12 && hover.attitude == HoverAttitude::Start);
        assert!((hover.clamp_margin[2] - (1.0 - GRAVITY_MPS2 * s.z)).abs() < 1e-12 && hover.clamp_margin[0] == 1.0);
        // 1 m east of where it is: the force points east, in body FRD that is body right (y),
        // normalised by the y axis's own scale.
        let sp = route.setpoint(&(state.position_m + Vector3::x()), &state, &level);
        assert!((f64::from(sp.thrust_body[1]) - s.y).abs() < 1e-6 && sp.thrust_body[0] == 0.0);
        assert!(!sp.clamped);
        // Far away: clamped, and said so.
        let far = route.setpoint(&(state.position_m + 1000.0 * Vector3::x()), &state, &level);
        assert!(far.clamped && far.thrust_body[1] == 1.0);
    }

    #[test]
    fn the_hover_is_taken_in_the_attitude_that_needs_more() {
        let s = Vector3::new(0.05, 0.09, 0.04);
        let level = UnitQuaternion::identity();
        // Rolled 30° about body y (RFU forward): half the weight moves onto body FRD y, whose
        // unit is the smaller (0.09 per N against 0.04 on z), so it needs more than level.
        let rolled = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 30f64.to_radians());
        let hover = Px4Hover::new(2.0, &s, &level, &rolled);
        assert_eq!(hover.attitude, HoverAttitude::Final);
        let w = 2.0 * GRAVITY_MPS2;
        let want = [0.0, -w * 0.5 * s.y, -w * 30f64.to_radians().cos() * s.z];
        assert!(hover.thrust_body.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12), "{:?}", hover.thrust_body);
        assert!((hover.share() - w * 0.5 * s.y).abs() < 1e-12, "{}", hover.share());
        assert_eq!(Px4Hover::new(2.0, &s, &rolled, &level).attitude, HoverAttitude::Start);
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
        assert_eq!(px4_normalisation(&quad), Err(AllocationError::NotFullyActuated { rotors: 4, rank: 4 }));
    }
}
