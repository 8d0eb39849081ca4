//! One leg of one vehicle's reference (MATH.md sections 4 and 4.1): the paper's S-curves from
//! the pose the leg starts in to the leg's final pose, with the shape changed either along a
//! straight line in ground axes (`linear`, eq. 37 as the paper writes it) or turned with the
//! formation (`rigid`: the offsets live in formation axes and the formation frame turns by its
//! own attitude S-curve). Pure: the same leg time gives the same reference.

use nalgebra::{UnitQuaternion, Vector3};

use super::{unit_s_curve, Reference, StartPose};

/// How the offsets move from one shape to the next, in ground axes or in formation axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum LegMotion {
    /// `r_i = r_i0 + Δr_f σ1 + Δs_i σ2`, `q_i = q_i0 ⊗ exp(φ_i σ3)` (eqs. 36–41).
    Linear {
        /// `Δs_i`: the change of the vehicle's offset, ground axes, m.
        shape_change_m: Vector3<f64>,
        /// `φ_i = log(q_i0⁻¹ ⊗ q̌_i)`, body axes, rad.
        rotation_vector_rad: Vector3<f64>,
    },
    /// `r_i = r_f0 + Δr_f σ1 + R_f(t) u_i(t)` with `R_f = R_f0 exp(φ_f σ3)` and
    /// `u_i = u_i0 + Δu_i σ2`; `q_i = q_f(t) ⊗ q_i/f0 ⊗ exp(ψ_i σ3)` (MATH.md section 4.1).
    Rigid(RigidLeg),
}

/// The terms of a rigid leg (MATH.md section 4.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct RigidLeg {
    /// `r_f0`: the formation's reference point where the leg starts, ground, m.
    pub(super) reference_point_start_m: Vector3<f64>,
    /// `q_f0`: the formation's attitude where the leg starts, formation → ground.
    pub(super) formation_start: UnitQuaternion<f64>,
    /// `φ_f = log(q_f0⁻¹ ⊗ q_f1)`, formation axes, rad.
    pub(super) formation_rotation_rad: Vector3<f64>,
    /// `u_i0`: the vehicle's offset where the leg starts, formation axes, m.
    pub(super) offset_start_m: Vector3<f64>,
    /// `Δu_i = u_i1 − u_i0`, formation axes, m.
    pub(super) offset_change_m: Vector3<f64>,
    /// `q_i/f0`: the vehicle's attitude in the formation where the leg starts.
    pub(super) attitude_in_formation_start: UnitQuaternion<f64>,
    /// `ψ_i = log(q_i/f0⁻¹ ⊗ q_i/f1)`, body axes, rad.
    pub(super) rotation_in_formation_rad: Vector3<f64>,
}

/// One vehicle's reference over one leg, in leg time (0 at the leg's start).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct LegReference {
    /// When the leg starts, s of mission time.
    pub(super) start_s: f64,
    /// The vehicle's pose where the leg starts: the measured start (first leg) or the previous
    /// leg's final reference.
    pub(super) start: StartPose,
    /// `Δr_f = r_f1 − r_f0`, ground, m.
    pub(super) formation_travel_m: Vector3<f64>,
    pub(super) t1_s: f64,
    pub(super) t2_s: f64,
    pub(super) t3_s: f64,
    pub(super) motion: LegMotion,
    /// Where the leg ends: `r_f1 + R_f1 u_i1`.
    pub(super) final_position_m: Vector3<f64>,
    /// `q_f1 ⊗ q_i/f1`.
    pub(super) final_attitude: UnitQuaternion<f64>,
}

impl LegReference {
    /// The reference at leg time `t_s`: at rest at the start before 0, at rest at the end after
    /// the longest of `t1`, `t2`, `t3`.
    pub(super) fn at(&self, t_s: f64) -> Reference {
        let s1 = unit_s_curve(self.t1_s, t_s);
        let s2 = unit_s_curve(self.t2_s, t_s);
        let s3 = unit_s_curve(self.t3_s, t_s);
        match &self.motion {
            LegMotion::Linear { shape_change_m, rotation_vector_rad } => {
                self.linear(shape_change_m, rotation_vector_rad, s1, s2, s3)
            }
            LegMotion::Rigid(rigid) => self.rigid(rigid, s1, s2, s3),
        }
    }

    /// Eqs. 36–41: each term a constant vector times one S-curve.
    fn linear(
        &self,
        shape: &Vector3<f64>,
        rotation: &Vector3<f64>,
        (s1, ds1, dds1): (f64, f64, f64),
        (s2, ds2, dds2): (f64, f64, f64),
        (s3, ds3, dds3): (f64, f64, f64),
    ) -> Reference {
        let travel = &self.formation_travel_m;
        Reference {
            position_m: self.start.position_m + travel * s1 + shape * s2,
            velocity_mps: travel * ds1 + shape * ds2,
            acceleration_mps2: travel * dds1 + shape * dds2,
            attitude: self.start.attitude * UnitQuaternion::from_scaled_axis(rotation * s3),
            angular_velocity_radps: rotation * ds3,
            angular_acceleration_radps2: rotation * dds3,
        }
    }

    /// MATH.md section 4.1: the offset `u` in formation axes, carried by the turning formation
    /// frame (angular velocity `w = φ_f σ̇3`, acceleration `α = φ_f σ̈3`, formation axes):
    /// `ṙ = Δr σ̇1 + R_f (w × u + u̇)`,
    /// `r̈ = Δr σ̈1 + R_f (α × u + w × (w × u) + 2 w × u̇ + ü)`;
    /// the attitude `R_f R_i/f` has body rate `R_i/fᵀ w + ψ σ̇3` and acceleration
    /// `R_i/fᵀ α − (ψ σ̇3) × (R_i/fᵀ w) + ψ σ̈3`.
    fn rigid(
        &self,
        leg: &RigidLeg,
        (s1, ds1, dds1): (f64, f64, f64),
        (s2, ds2, dds2): (f64, f64, f64),
        (s3, ds3, dds3): (f64, f64, f64),
    ) -> Reference {
        let travel = &self.formation_travel_m;
        let phi = &leg.formation_rotation_rad;
        let formation = leg.formation_start * UnitQuaternion::from_scaled_axis(phi * s3);
        let (w, alpha) = (phi * ds3, phi * dds3);
        let u = leg.offset_start_m + leg.offset_change_m * s2;
        let (du, ddu) = (leg.offset_change_m * ds2, leg.offset_change_m * dds2);
        let psi = &leg.rotation_in_formation_rad;
        let in_formation = leg.attitude_in_formation_start * UnitQuaternion::from_scaled_axis(psi * s3);
        let (w_body, alpha_body) =
            (in_formation.inverse_transform_vector(&w), in_formation.inverse_transform_vector(&alpha));
        let own_rate = psi * ds3;
        Reference {
            position_m: leg.reference_point_start_m + travel * s1 + formation * u,
            velocity_mps: travel * ds1 + formation * (w.cross(&u) + du),
            acceleration_mps2: travel * dds1
                + formation * (alpha.cross(&u) + w.cross(&w.cross(&u)) + 2.0 * w.cross(&du) + ddu),
            attitude: formation * in_formation,
            angular_velocity_radps: w_body + own_rate,
            angular_acceleration_radps2: alpha_body - own_rate.cross(&w_body) + psi * dds3,
        }
    }

    /// The longest of the leg's three times: the reference is at rest after it, leg time.
    pub(super) fn motion_end_s(&self) -> f64 {
        self.t1_s.max(self.t2_s).max(self.t3_s)
    }
}
