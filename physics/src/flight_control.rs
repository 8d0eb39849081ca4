//! The vehicle's inner loop: the PD flight controller of eqs. (14) and (15) (MATH.md section
//! 3). Pure: from the measured state and the commands `(r̄, p̄)` to the control wrench.

use nalgebra::Vector3;

use crate::attitude::mrp_principal;
use crate::plant::{RigidBodyState, Wrench, GRAVITY_MPS2};

/// Diagonal PD gains `K1..K4` (the paper: `K1 = I, K2 = 2I, K3 = K4 = 3I`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdGains {
    /// Position stiffness `K1`, 1/s².
    pub k1: Vector3<f64>,
    /// Velocity damping `K2`, 1/s.
    pub k2: Vector3<f64>,
    /// Attitude stiffness `K3` on the MRP error, 1/s².
    pub k3: Vector3<f64>,
    /// Angular-rate damping `K4`, 1/s.
    pub k4: Vector3<f64>,
}

impl PdGains {
    /// The paper's gains: `K1 = I`, `K2 = 2I`, `K3 = K4 = 3I`.
    pub fn paper() -> PdGains {
        PdGains {
            k1: Vector3::repeat(1.0),
            k2: Vector3::repeat(2.0),
            k3: Vector3::repeat(3.0),
            k4: Vector3::repeat(3.0),
        }
    }
}

/// Eqs. (14)–(15):
/// `f_c = m(g e3 + K1 (r̄ - r) - K2 ṙ)` in the ground frame and
/// `τ_c = ω × Jω + J K3 (p̄ - p) - J K4 ω` in body axes, with `p` the principal MRP of the
/// measured attitude and `p̄` the commanded MRP on whatever branch it was sent.
pub fn pd_wrench(
    state: &RigidBodyState,
    commanded_position_m: &Vector3<f64>,
    commanded_mrp: &Vector3<f64>,
    gains: &PdGains,
    mass_kg: f64,
    inertia_kgm2: &nalgebra::Matrix3<f64>,
) -> Wrench {
    let position_error_m = commanded_position_m - state.position_m;
    let force_n = (Vector3::new(0.0, 0.0, GRAVITY_MPS2) + gains.k1.component_mul(&position_error_m)
        - gains.k2.component_mul(&state.velocity_mps))
        * mass_kg;
    let omega = state.angular_velocity_radps;
    let mrp = mrp_principal(&state.attitude);
    let angular_acceleration = gains.k3.component_mul(&(commanded_mrp - mrp)) - gains.k4.component_mul(&omega);
    let torque_nm = omega.cross(&(inertia_kgm2 * omega)) + inertia_kgm2 * angular_acceleration;
    Wrench { force_n, torque_nm }
}
