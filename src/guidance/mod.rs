//! The global sliding mode guidance law (MATH.md section 5, the paper's eqs. 18–35), per
//! vehicle and pure: from the reference and the measured state to the commands `(r̄, p̄)`
//! for the vehicle's PD inner loop, and the sliding variable `s`.
//!
//! The law is derived against the *corrected* closed loop of MATH.md section 3 (the paper's
//! eq. 16 swaps K1 and K2; eq. 27 has three typos, MATH.md section 7). The derivation test in
//! `tests/derivation.rs` checks `ṡ = -K sign(s) + (disturbance term)` by integrating the
//! plant, so a sign or a term wrong here fails there.

use formation_physics::attitude::{mrp_kinematics, mrp_kinematics_inverse, mrp_principal, sign};
use formation_physics::flight_control::PdGains;
use formation_physics::names::ParseNameError;
use formation_physics::plant::RigidBodyState;
use nalgebra::{Matrix3, Vector3, Vector6};

use crate::shaper::Reference;

pub mod discrete;
pub mod law;
pub mod uncertainty;

/// Which outer loop closes around the vehicles' PD: `gsmc`, `discrete-gsmc` or `pd-only` on
/// the command line, in missions (`guidance.law`) and in summaries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GuidanceMode {
    /// The paper's global sliding mode guidance, as derived in continuous time (MATH.md
    /// section 5): right at 1 kHz with no delay.
    Gsmc,
    /// The discrete-time, delay-aware GSMC of MATH.md section 9: for real links (50–1000 Hz,
    /// up to 10 ms each way).
    DiscreteGsmc,
    /// No guidance: the PD is commanded the reference itself (`r̄ = r̂`, `p̄ = MRP(q̂)`), the
    /// baseline the paper's law is compared with.
    PdOnly,
}

formation_physics::named_enum!(GuidanceMode { Gsmc => "gsmc", DiscreteGsmc => "discrete-gsmc", PdOnly => "pd-only" });

/// How `discrete-gsmc` carries its prediction over a segment of constant command
/// (`guidance.predictor`, MATH.md section 9.9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PredictorKind {
    /// The closed loop's exact linear map, a segment at a time, stepping the model only where
    /// a rotor nears a limit: the default.
    #[default]
    Linear,
    /// The vehicle model stepped at every physics step: the vehicle itself, at several times
    /// the cost.
    Stepped,
}

formation_physics::named_enum!(PredictorKind { Linear => "linear", Stepped => "stepped" });

impl GuidanceMode {
    /// The switching function the law applies, for summaries: the mission's `switching` for
    /// `gsmc`, the layer MATH.md section 9.4 sizes for `discrete-gsmc`, none for `pd-only`.
    pub(crate) fn switching_label(self, switching: Switching) -> String {
        match self {
            GuidanceMode::Gsmc => switching.to_string(),
            GuidanceMode::DiscreteGsmc => "boundary-layer:K(T/2+tau)".to_owned(),
            GuidanceMode::PdOnly => "none".to_owned(),
        }
    }
}

/// The switching function applied to each component of `s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Switching {
    /// The paper's discontinuous `sign(s)`, with `sign(0) = 0`.
    Sign,
    /// `sat(s / Φ)`: linear inside the boundary layer `|s| < Φ`, trading the chattering for an
    /// error of order `Φ`.
    BoundaryLayer {
        /// Width `Φ` of the layer.
        width: f64,
    },
}

impl Switching {
    /// The switching term of one component.
    pub fn apply(&self, s: f64) -> f64 {
        match *self {
            Switching::Sign => sign(s),
            Switching::BoundaryLayer { width } => (s / width).clamp(-1.0, 1.0),
        }
    }
}

/// `sign` or `boundary-layer:PHI`, as the command line, mission files and summaries write it.
impl std::fmt::Display for Switching {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Switching::Sign => write!(f, "sign"),
            Switching::BoundaryLayer { width } => write!(f, "boundary-layer:{width}"),
        }
    }
}

/// Reads what [`Display`](std::fmt::Display) writes: `sign`, or `boundary-layer:PHI` with
/// PHI a finite number > 0; the error says what is allowed.
impl std::str::FromStr for Switching {
    type Err = ParseNameError;

    fn from_str(text: &str) -> Result<Switching, ParseNameError> {
        if text == "sign" {
            return Ok(Switching::Sign);
        }
        if let Some(width) = text.strip_prefix("boundary-layer:") {
            if let Ok(width) = width.trim().parse::<f64>() {
                if width.is_finite() && width > 0.0 {
                    return Ok(Switching::BoundaryLayer { width });
                }
            }
        }
        Err(ParseNameError {
            value: text.to_owned(),
            allowed: "\"sign\" or \"boundary-layer:PHI\" with PHI a number > 0, e.g. \"boundary-layer:0.05\""
                .to_owned(),
        })
    }
}

/// Everything the law needs to know about the loop it closes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuidanceGains {
    /// The vehicle's PD gains (the law inverts the inner loop, so it must know them).
    pub pd: PdGains,
    /// Diagonal sliding gain `K = (K_r, K_p)`.
    pub sliding: Vector6<f64>,
    /// Switching function.
    pub switching: Switching,
}

/// The law's output for one vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Position command `r̄`, ground frame.
    pub position_m: Vector3<f64>,
    /// Attitude command `p̄` as an MRP on its own branch (may exceed 1: a half turn and more).
    pub attitude_mrp: Vector3<f64>,
    /// Sliding variable `s = (s_r, s_p)`.
    pub sliding: Vector6<f64>,
}

/// Position and attitude tracking errors, as the law defines them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingErrors {
    /// `r̃ = r̂ - r`.
    pub(crate) position_m: Vector3<f64>,
    /// `ṙ̃ = ṙ̂ - ṙ`.
    pub(crate) velocity_mps: Vector3<f64>,
    /// `p̃ = MRP(q̂⁻¹ ⊗ q)`, principal branch.
    pub attitude_mrp: Vector3<f64>,
    /// `ω̃ = ω - R(q̃)ᵀ ω̂`.
    pub(crate) angular_velocity_radps: Vector3<f64>,
    /// `R(q̃)ᵀ`, i.e. the paper's `D̃`.
    pub(crate) attitude_error_matrix: Matrix3<f64>,
}

/// The errors of eqs. (18), (22), (23), (25).
pub fn tracking_errors(reference: &Reference, state: &RigidBodyState) -> TrackingErrors {
    let error_attitude = reference.attitude.inverse() * state.attitude;
    let d_tilde = error_attitude.to_rotation_matrix().into_inner().transpose();
    TrackingErrors {
        position_m: reference.position_m - state.position_m,
        velocity_mps: reference.velocity_mps - state.velocity_mps,
        attitude_mrp: mrp_principal(&error_attitude),
        angular_velocity_radps: state.angular_velocity_radps - d_tilde * reference.angular_velocity_radps,
        attitude_error_matrix: d_tilde,
    }
}

/// The sliding variable `s = x1 + ẋ1` (eq. 31): `s_r = r̃ + ṙ̃`, `s_p = p̃ + G(p̃) ω̃`.
pub fn sliding_variable(errors: &TrackingErrors) -> Vector6<f64> {
    let s_r = errors.position_m + errors.velocity_mps;
    let s_p = errors.attitude_mrp + mrp_kinematics(&errors.attitude_mrp) * errors.angular_velocity_radps;
    Vector6::new(s_r.x, s_r.y, s_r.z, s_p.x, s_p.y, s_p.z)
}

/// The GSMC law of eq. (34), rows written out (MATH.md section 5):
///
/// `r̄ = r + K1⁻¹ (ṙ̃ + r̂̈ + K2 ṙ + K_r sw(s_r))`, giving `ṡ_r = -K_r sw(s_r) - f_d/m`;
///
/// `p̄ = p + K3⁻¹ (c - G(p̃)⁻¹ (Ġω̃ + K_p sw(s_p)))` with
/// `c = K4 ω - ω̃ × (D̃ω̂) + D̃ ω̂̇ - ω̃`, giving `ṡ_p = -K_p sw(s_p) + G(p̃) J⁻¹ τ_d`.
///
/// `p` is the principal MRP of the measured attitude, exactly what the PD subtracts.
pub fn command(reference: &Reference, state: &RigidBodyState, gains: &GuidanceGains) -> Command {
    let k = &gains.sliding;
    steer(reference, state, &gains.pd, |j, s| k[j] * gains.switching.apply(s), None)
}

/// The PD-only baseline: the PD commanded the reference itself (`r̄ = r̂`, `p̄ = MRP(q̂)` on the
/// principal branch), with the sliding variable it leaves.
pub(crate) fn pd_only(reference: &Reference, state: &RigidBodyState) -> Command {
    Command {
        position_m: reference.position_m,
        attitude_mrp: mrp_principal(&reference.attitude),
        sliding: sliding_variable(&tracking_errors(reference, state)),
    }
}

/// Eq. (34) with the switching term of channel `j` given as `switching(j, s_j)` (the paper's
/// `K_j sw(s_j)`) and, when given, a disturbance estimate cancelled in the equivalent control
/// (MATH.md section 9.4): `estimate` is `(d̂_a, d̂_ω)`, the ground-frame linear and the
/// body-frame angular acceleration the disturbance adds to the inner loop. Without an
/// estimate this is the paper's law operation for operation.
pub(crate) fn steer(
    reference: &Reference,
    state: &RigidBodyState,
    pd: &PdGains,
    switching: impl Fn(usize, f64) -> f64,
    estimate: Option<&Vector6<f64>>,
) -> Command {
    let errors = tracking_errors(reference, state);
    let s = sliding_variable(&errors);

    let switching_r = Vector3::new(switching(0, s[0]), switching(1, s[1]), switching(2, s[2]));
    let mut acceleration =
        errors.velocity_mps + reference.acceleration_mps2 + pd.k2.component_mul(&state.velocity_mps) + switching_r;
    if let Some(d) = estimate {
        acceleration -= Vector3::new(d[0], d[1], d[2]);
    }
    let position_m = state.position_m + acceleration.component_div(&pd.k1);

    let p_tilde = errors.attitude_mrp;
    let w_tilde = errors.angular_velocity_radps;
    let g = mrp_kinematics(&p_tilde);
    let p_tilde_rate = g * w_tilde;
    // Ġ ω̃: the time derivative of G(p̃) applied to ω̃.
    let g_dot_w = (-w_tilde * p_tilde.dot(&p_tilde_rate)
        + p_tilde_rate.cross(&w_tilde)
        + p_tilde_rate * p_tilde.dot(&w_tilde)
        + p_tilde * p_tilde_rate.dot(&w_tilde))
        * 0.5;
    let reference_rate_body = errors.attitude_error_matrix * reference.angular_velocity_radps;
    let mut c = pd.k4.component_mul(&state.angular_velocity_radps) - w_tilde.cross(&reference_rate_body)
        + errors.attitude_error_matrix * reference.angular_acceleration_radps2
        - w_tilde;
    if let Some(d) = estimate {
        c -= Vector3::new(d[3], d[4], d[5]);
    }
    let switching_p = Vector3::new(switching(3, s[3]), switching(4, s[4]), switching(5, s[5]));
    let p = mrp_principal(&state.attitude);
    let attitude_mrp = p + (c - mrp_kinematics_inverse(&p_tilde) * (g_dot_w + switching_p)).component_div(&pd.k3);

    Command { position_m, attitude_mrp, sliding: s }
}

/// The smallest `K` eq. (35) allows for disturbance bounds `|f_d| ≤ force_bound_n` (ground)
/// and `|τ_d| ≤ torque_bound_nm` (body), before the margin `δ`:
/// `K_r = f_max / m` and `K_p = |G J⁻¹| τ_max` with the constant bound
/// `|G(p̃)|_kj ≤ (1 + |p̃|²)/4 ≤ 1/2` on the principal branch (`|p̃| ≤ 1`).
pub(crate) fn minimum_gain(
    force_bound_n: &Vector3<f64>,
    torque_bound_nm: &Vector3<f64>,
    mass_kg: f64,
    inertia_kgm2: &Matrix3<f64>,
) -> Vector6<f64> {
    let position = force_bound_n / mass_kg;
    let inertia_inverse = inertia_kgm2.try_inverse().unwrap_or_else(Matrix3::zeros).abs();
    // |G J⁻¹|_kj ≤ Σ_l |G_kl| |J⁻¹_lj| ≤ ½ Σ_l |J⁻¹_lj|, the same for every row k.
    let column_sums = inertia_inverse.row_sum().transpose();
    let attitude = 0.5 * column_sums.dot(torque_bound_nm);
    Vector6::new(position.x, position.y, position.z, attitude, attitude, attitude)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn switching_parse_display_and_apply() {
        assert_eq!("sign".parse(), Ok(Switching::Sign));
        assert_eq!("boundary-layer:0.05".parse(), Ok(Switching::BoundaryLayer { width: 0.05 }));
        for text in ["boundary-layer:0", "boundary-layer:-1", "boundary-layer:nan", "tanh"] {
            let error = text.parse::<Switching>().unwrap_err().to_string();
            assert!(error.starts_with(&format!("{text:?}: expected \"sign\" or \"boundary-layer:PHI\"")), "{error}");
        }
        for switching in [Switching::Sign, Switching::BoundaryLayer { width: 0.05 }] {
            assert_eq!(switching.to_string().parse(), Ok(switching));
        }
        assert_eq!(Switching::Sign.apply(0.0), 0.0);
        assert_eq!(Switching::BoundaryLayer { width: 0.1 }.apply(0.05), 0.5);
        assert_eq!(Switching::BoundaryLayer { width: 0.1 }.apply(-3.0), -1.0);
    }

    #[test]
    fn paper_gains_meet_eq_35() {
        let minimum = minimum_gain(
            &Vector3::new(0.6, 0.5, 0.4),
            &Vector3::new(0.1, 0.08, 0.05),
            1.0,
            &Matrix3::from_diagonal_element(0.015),
        );
        let paper = Vector6::new(1.32, 1.1, 0.88, 17.33, 13.33, 10.67);
        assert!((minimum.fixed_rows::<3>(0) - Vector3::new(0.6, 0.5, 0.4)).norm() < 1e-12);
        // ½ · (0.1 + 0.08 + 0.05) / 0.015 = 7.667 rad/s².
        assert!((minimum[3] - 7.666_666_666_666_667).abs() < 1e-9);
        assert!((0..6).all(|j| paper[j] > minimum[j]));
    }
}
