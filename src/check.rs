//! Pre-flight checks of a mission (`formation check`): the sliding gains against the bounds
//! of eq. (35), and the paper's Assumption 2 (as a minimum separation, MATH.md section 7) on
//! the reference trajectory, the guidance rate against what the law needs over a real link,
//! and the mission's signing key files as `fly` reads them. No output: the binary prints and
//! sets the exit status.

use nalgebra::Vector6;

use crate::guidance::uncertainty::{authority_problem, external_acceleration_bound, minimum_gain_for, MotionPeaks};
use crate::guidance::{minimum_gain, GuidanceMode};
use crate::mission::{GainSource, Mission};
use crate::shaper::{closest_approach, expected_starts, ClosestApproach};

/// The sliding gain's components in the order of its vector.
pub const COMPONENT_NAMES: [&str; 6] = ["x", "y", "z", "p1", "p2", "p3"];
/// Sampling step of the separation check; refined by golden section afterwards.
const SEPARATION_SAMPLE_S: f64 = 1e-3;
/// At most this many samples over the reference: a long mission is sampled more coarsely (an
/// hour at 0.18 s), the refinement still finds the closest time between two samples.
const SEPARATION_SAMPLES_MAX: f64 = 20_000.0;

/// The result of checking a mission.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckReport {
    /// The gain the guidance uses.
    pub gain: Vector6<f64>,
    /// How it was obtained.
    pub gain_source: GainSource,
    /// The smallest gain eq. (35) allows for the mission's disturbance bounds (δ = 0).
    pub minimum_gain: Vector6<f64>,
    /// The lumped disturbance bound, law units (ground m/s², body rad/s²): the external
    /// disturbance's, and what `[uncertainty]` adds (MATH.md section 9.7).
    pub lumped: LumpedBound,
    /// Why the mission's `[uncertainty]` is not covered, if it is not: a law without an
    /// estimate whose `K` does not exceed the bound with the uncertainty, or rotors that no gain
    /// within their limits suffices for. Warnings: the flight is flown and its figure reported.
    pub uncertainty_warnings: Vec<String>,
    /// Closest approach of any two references.
    pub closest: Option<ClosestApproach>,
    /// The separation required.
    pub min_separation_m: f64,
    /// Why the mission's guidance rate is too slow for its law in a real-time flight, if it is
    /// ([`rate_problem`]).
    pub rate_problem: Option<String>,
    /// Each key file of the mission (once, in mission order) and why `fly` would refuse it
    /// (missing, unreadable, accessible to group or others, not one key), if it would.
    pub key_files: Vec<(std::path::PathBuf, Option<String>)>,
}

impl CheckReport {
    /// Components of `K` that do not exceed the eq. (35) bound.
    pub fn gain_violations(&self) -> Vec<usize> {
        // NaN-safe: a NaN gain is a violation too.
        (0..6).filter(|&j| self.gain[j].is_nan() || self.gain[j] <= self.minimum_gain[j]).collect()
    }

    /// True when the reference keeps the minimum separation.
    pub fn separation_ok(&self) -> bool {
        self.closest.is_none_or(|c| c.distance_m >= self.min_separation_m)
    }

    /// The key files `fly` would refuse, each with why.
    pub fn key_problems(&self) -> Vec<&str> {
        self.key_files.iter().filter_map(|(_, problem)| problem.as_deref()).collect()
    }

    /// True when every check passes.
    pub fn ok(&self) -> bool {
        self.gain_violations().is_empty()
            && self.separation_ok()
            && self.rate_problem.is_none()
            && self.key_problems().is_empty()
    }
}

/// The lumped disturbance's bound with and without the mission's uncertainty.
#[derive(Debug, Clone, PartialEq)]
pub struct LumpedBound {
    /// The external disturbance's bound, `f_max / m` and `|J⁻¹| τ_max`.
    pub external: Vector6<f64>,
    /// The model-error part (zero without `[uncertainty]`).
    pub model_error: Vector6<f64>,
    /// The smallest gain eq. 35 allows for the sum.
    pub minimum_gain: Vector6<f64>,
}

/// A minimum separation that is no distance: not finite, or below 0.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("--min-separation-m {0}: expected a finite distance ≥ 0")]
pub struct MinSeparationError(pub f64);

/// Checks `mission`; `min_separation_m` overrides the mission's limit when given (refused
/// unless a finite distance ≥ 0).
pub fn check(mission: &Mission, min_separation_m: Option<f64>) -> Result<CheckReport, MinSeparationError> {
    if let Some(limit) = min_separation_m.filter(|m| !(m.is_finite() && *m >= 0.0)) {
        return Err(MinSeparationError(limit));
    }
    let starts = expected_starts(&mission.vehicles);
    let references = mission.references(&starts);
    let ids: Vec<u8> = mission.vehicles.iter().map(|v| v.id).collect();
    let guidance = &mission.guidance;
    let law = mission.guidance.law.unwrap_or(GuidanceMode::DiscreteGsmc);
    let (lumped, uncertainty_warnings) = lumped_bound(mission, law, &references);
    Ok(CheckReport {
        lumped,
        uncertainty_warnings,
        gain: guidance.gains.sliding,
        gain_source: guidance.gain_source.clone(),
        minimum_gain: minimum_gain(
            &guidance.force_bound_n,
            &guidance.torque_bound_nm,
            mission.airframe.mass_kg,
            &mission.airframe.inertia_kgm2,
        ),
        closest: closest_approach(
            &references,
            &ids,
            mission.reference_end_s(),
            SEPARATION_SAMPLE_S.max(mission.reference_end_s() / SEPARATION_SAMPLES_MAX),
        ),
        min_separation_m: min_separation_m.unwrap_or(mission.safety.min_separation_m),
        rate_problem: rate_problem(mission, law, None, false),
        key_files: key_files(mission),
    })
}

/// The lumped bound of `mission` flown with `law`, and what its uncertainty leaves uncovered.
fn lumped_bound(
    mission: &Mission,
    law: GuidanceMode,
    references: &[crate::shaper::VehicleReference],
) -> (LumpedBound, Vec<String>) {
    let guidance = &mission.guidance;
    let external = external_acceleration_bound(&guidance.force_bound_n, &guidance.torque_bound_nm, &mission.airframe);
    let model_error = guidance.model_error_bound;
    let minimum = minimum_gain_for(&(external + model_error));
    let mut warnings = Vec::new();
    if guidance.uncertainty.is_none() {
        return (LumpedBound { external, model_error, minimum_gain: minimum }, warnings);
    }
    let uncovered: Vec<&str> = (0..6)
        .filter(|&j| guidance.gains.sliding[j].is_nan() || guidance.gains.sliding[j] <= minimum[j])
        .map(|j| COMPONENT_NAMES[j])
        .collect();
    if law == GuidanceMode::Gsmc && !uncovered.is_empty() {
        warnings.push(format!(
            "the paper's gsmc has no disturbance estimate and its K does not cover the lumped disturbance of \
             [uncertainty] on {uncovered:?}: a vehicle that far from its model leaves the sliding surface \
             (discrete-gsmc estimates it)"
        ));
    }
    let peaks = MotionPeaks::of(references, mission.reference_end_s(), mission.airframe.rotor_time_constant_s);
    warnings.extend(authority_problem(&mission.airframe, &guidance.uncertainty, &peaks, &(external + model_error)));
    (LumpedBound { external, model_error, minimum_gain: minimum }, warnings)
}

/// Why `law` at `rate_hz` (`None`: the mission's `guidance.rate_hz`) would be refused by
/// `fly`'s preflight, one sentence, if it would: below the slowest rate the law is flown at
/// over a real link, in real time with the preflight on (`safety.preflight_s` > 0). A
/// lockstep flight's link is simulated, and any rate is flown. The one rule of `check`, of
/// `fly`'s option checks (before any network step) and of the preflight itself.
pub fn rate_problem(mission: &Mission, law: GuidanceMode, rate_hz: Option<f64>, lockstep: bool) -> Option<String> {
    if lockstep || mission.safety.preflight_s == 0.0 {
        return None;
    }
    let rate_hz = rate_hz.unwrap_or(mission.guidance.rate_hz);
    crate::daemon::preflight::check_rate(&crate::daemon::preflight::LinkBounds::new(mission, law, rate_hz))
}

/// Every key file of `mission`, once, loaded as `fly` loads it; the error with its cause
/// (the OS error of a missing file) where it fails.
fn key_files(mission: &Mission) -> Vec<(std::path::PathBuf, Option<String>)> {
    let mut files: Vec<(std::path::PathBuf, Option<String>)> = Vec::new();
    for path in mission.signing.key_files.iter().flatten() {
        if files.iter().any(|(seen, _)| seen == path) {
            continue;
        }
        let problem = crate::keyfile::load(path).err().map(|error| crate::error_chain::chain(&error));
        files.push((path.clone(), problem));
    }
    files
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_minimum_separation_that_is_no_distance_is_refused_and_zero_is_taken() {
        let mission =
            Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/short.toml"))).unwrap();
        for bad in [-0.5, f64::NAN, f64::INFINITY] {
            let refused = check(&mission, Some(bad)).unwrap_err().to_string();
            assert_eq!(refused, format!("--min-separation-m {bad}: expected a finite distance ≥ 0"));
        }
        assert_eq!(check(&mission, Some(0.0)).unwrap().min_separation_m, 0.0);
        assert_eq!(check(&mission, None).unwrap().min_separation_m, mission.safety.min_separation_m);
    }

    #[test]
    fn a_slow_rate_is_refused_in_real_time_with_the_preflight_on_only() {
        let mut mission =
            Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/short.toml"))).unwrap();
        let slow = rate_problem(&mission, GuidanceMode::Gsmc, Some(100.0), false).expect("gsmc at 100 Hz");
        assert!(slow.contains("100 Hz is below the 250 Hz"), "{slow}");
        assert_eq!(rate_problem(&mission, GuidanceMode::Gsmc, Some(250.0), false), None);
        assert_eq!(rate_problem(&mission, GuidanceMode::Gsmc, Some(50.0), true), None, "lockstep flies any rate");
        assert_eq!(rate_problem(&mission, GuidanceMode::DiscreteGsmc, None, false), None, "the mission's 1 kHz");
        mission.safety.preflight_s = 0.0;
        assert_eq!(rate_problem(&mission, GuidanceMode::Gsmc, Some(100.0), false), None, "preflight off");
    }
}
