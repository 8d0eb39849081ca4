//! External disturbance wrenches as pure functions of time and vehicle (MATH.md section 2):
//! the paper's `d_i(t) = ν cos(t + (i-1)π/2)`, none, a constant, and a seeded bounded random
//! one. Force in the ground frame, torque in body axes, as eqs. (2) and (8) take them.

use nalgebra::{Vector3, Vector6};

use crate::plant::Wrench;
use crate::rng::SplitMix64;

/// Number of sinusoids summed per component by [`Disturbance::BoundedRandom`].
const RANDOM_HARMONICS: usize = 4;

/// A disturbance model; `evaluate` is pure, so every run with the same model is the same.
#[derive(Debug, Clone, PartialEq)]
pub enum Disturbance {
    /// No disturbance.
    None,
    /// The paper's `ν cos(ω t + (i-1) phase_step)` with `ω = 1 rad/s`, `phase_step = π/2`.
    Cosine {
        /// Amplitudes `(f_x, f_y, f_z, τ_x, τ_y, τ_z)` in N and N·m.
        amplitude: Vector6<f64>,
        /// Angular frequency of the cosine.
        angular_frequency_radps: f64,
        /// Phase added per vehicle index.
        phase_step_rad: f64,
    },
    /// The same wrench at all times.
    Constant(Vector6<f64>),
    /// Each component a sum of sinusoids with seeded random frequencies (in
    /// `[0.05, max_frequency_hz]`), phases and weights, scaled so `|d_j| ≤ bound_j` always.
    BoundedRandom {
        /// Componentwise bound.
        bound: Vector6<f64>,
        /// Highest frequency of any harmonic.
        max_frequency_hz: f64,
        /// Seed of the random draw (combined with the vehicle index).
        seed: u64,
    },
}

impl Disturbance {
    /// The disturbance on vehicle `vehicle_index` (0-based, the paper's `i - 1`) at `t_s`.
    pub fn evaluate(&self, vehicle_index: usize, t_s: f64) -> Wrench {
        let d = match self {
            Disturbance::None => Vector6::zeros(),
            Disturbance::Cosine { amplitude, angular_frequency_radps, phase_step_rad } => {
                amplitude * (angular_frequency_radps * t_s + vehicle_index as f64 * phase_step_rad).cos()
            }
            Disturbance::Constant(d) => *d,
            Disturbance::BoundedRandom { bound, max_frequency_hz, seed } => {
                let mut rng = SplitMix64::new(seed ^ (vehicle_index as u64).wrapping_mul(0xA24B_AED4_963E_E407));
                let mut d = Vector6::zeros();
                for j in 0..6 {
                    let mut total = 0.0;
                    let mut weight_sum = 0.0;
                    for _ in 0..RANDOM_HARMONICS {
                        let frequency_hz = rng.uniform(0.05, max_frequency_hz.max(0.05));
                        let phase = rng.uniform(0.0, std::f64::consts::TAU);
                        let weight = rng.uniform(0.2, 1.0);
                        total += weight * (std::f64::consts::TAU * frequency_hz * t_s + phase).sin();
                        weight_sum += weight;
                    }
                    d[j] = bound[j] * total / weight_sum;
                }
                d
            }
        };
        Wrench { force_n: Vector3::new(d[0], d[1], d[2]), torque_nm: Vector3::new(d[3], d[4], d[5]) }
    }

    /// Componentwise bound `|d| ≤ bound` of this model over all time (eq. 30's `d_max`).
    pub fn bound(&self) -> Vector6<f64> {
        match self {
            Disturbance::None => Vector6::zeros(),
            Disturbance::Cosine { amplitude, .. } => amplitude.abs(),
            Disturbance::Constant(d) => d.abs(),
            Disturbance::BoundedRandom { bound, .. } => bound.abs(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_disturbance_phases() {
        let nu = Vector6::new(-0.6, 0.5, -0.4, -0.1, 0.08, -0.05);
        let d = Disturbance::Cosine {
            amplitude: nu,
            angular_frequency_radps: 1.0,
            phase_step_rad: std::f64::consts::FRAC_PI_2,
        };
        let w = d.evaluate(0, 0.0);
        assert_eq!(w.force_n, Vector3::new(-0.6, 0.5, -0.4));
        // Vehicle 3 (index 2) at t = 0: cos(π) = -1.
        let w = d.evaluate(2, 0.0);
        assert!((w.torque_nm - Vector3::new(0.1, -0.08, 0.05)).norm() < 1e-15);
    }

    #[test]
    fn bounded_random_stays_within_bound_and_is_seeded() {
        let bound = Vector6::new(0.6, 0.5, 0.4, 0.1, 0.08, 0.05);
        let d = Disturbance::BoundedRandom { bound, max_frequency_hz: 2.0, seed: 42 };
        let mut peak = Vector6::<f64>::zeros();
        for k in 0..20_000 {
            let t = k as f64 * 1e-3;
            let w = d.evaluate(1, t);
            assert_eq!(w, d.evaluate(1, t));
            let v = Vector6::new(w.force_n.x, w.force_n.y, w.force_n.z, w.torque_nm.x, w.torque_nm.y, w.torque_nm.z);
            for j in 0..6 {
                assert!(v[j].abs() <= bound[j] + 1e-12);
                peak[j] = peak[j].max(v[j].abs());
            }
        }
        // It really moves: each component reaches a fair part of its bound in 20 s.
        for j in 0..6 {
            assert!(peak[j] > 0.2 * bound[j], "component {j} peaked at {}", peak[j]);
        }
        assert_ne!(d.evaluate(0, 1.0), d.evaluate(1, 1.0));
    }
}
