//! Pre-flight checks of a mission (`formation check`): the sliding gains against the bounds
//! of eq. (35), and the paper's Assumption 2 (as a minimum separation, MATH.md section 7) on
//! the reference trajectory, leg by leg, and the reference's `[limits]`, the guidance rate
//! against what the law needs over a real link, the mission's signing key files as `fly`
//! reads them, and from which instants the operator's `land` and `return` are certified
//! ([`operator`]). No output: the binary prints and sets the exit status.

use nalgebra::Vector6;

mod limits;
mod operator;

pub use limits::{LegPeaks, Peak, Quantity};
pub use operator::{
    operator_check, Certificate, OperatorCheck, WorstInstant, OPERATOR_SAMPLE_S, RETURN_PAIR_INSTANTS_MAX,
};

use crate::guidance::uncertainty::{authority_problem, external_acceleration_bound, minimum_gain_for, MotionPeaks};
use crate::guidance::{minimum_gain, GuidanceMode};
use crate::mission::VehicleName;
use crate::mission::{FailsafeAction, GainSource, Mission};
use crate::shaper::{
    closest_approach_within, expected_starts, ClosestApproach, ShapeChange, StartPose, VehicleReference,
};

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
    /// Closest approach of any two references over the whole mission: the closest of
    /// `legs`'.
    pub closest: Option<ClosestApproach<VehicleName>>,
    /// Each leg's separation and limits, in mission order.
    pub legs: Vec<LegCheck>,
    /// The separation required.
    pub min_separation_m: f64,
    /// Why the mission's guidance rate is too slow for its law in a real-time flight, if it is
    /// ([`rate_problem`]).
    pub rate_problem: Option<String>,
    /// Each key file of the mission (once, in mission order) and why `fly` would refuse it
    /// (missing, unreadable, accessible to group or others, not one key), if it would.
    pub key_files: Vec<(std::path::PathBuf, Option<String>)>,
    /// From which instants the operator's `land` and `return` keep the minimum separation.
    /// Not a check that fails: `fly` refuses them where they do not.
    pub operator: OperatorCheck,
    /// Each failsafe whose action (`land`, `return`) is not certified from some instant, and
    /// that it falls back to every vehicle to HOLD there. Warnings: the exit status is unchanged.
    pub operator_warnings: Vec<String>,
}

impl CheckReport {
    /// Components of `K` that do not exceed the eq. (35) bound.
    pub fn gain_violations(&self) -> Vec<usize> {
        // NaN-safe: a NaN gain is a violation too.
        (0..6).filter(|&j| self.gain[j].is_nan() || self.gain[j] <= self.minimum_gain[j]).collect()
    }

    /// True when the reference keeps the minimum separation.
    pub fn separation_ok(&self) -> bool {
        self.closest.as_ref().is_none_or(|c| c.distance_m >= self.min_separation_m)
    }

    /// The key files `fly` would refuse, each with why.
    pub fn key_problems(&self) -> Vec<&str> {
        self.key_files.iter().filter_map(|(_, problem)| problem.as_deref()).collect()
    }

    /// True when every check passes.
    pub fn ok(&self) -> bool {
        self.gain_violations().is_empty()
            && self.separation_ok()
            && self.legs.iter().all(|leg| leg.violations.is_empty())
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
    let guidance = &mission.guidance;
    let law = mission.guidance.law.unwrap_or(GuidanceMode::DiscreteGsmc);
    let (lumped, uncertainty_warnings) = lumped_bound(mission, law, &references);
    let min_separation_m = min_separation_m.unwrap_or(mission.safety.min_separation_m);
    let legs = check_legs(mission, &starts, &references, min_separation_m);
    let operator = operator_check(mission, &references, min_separation_m);
    let operator_warnings = failsafe_warnings(mission, &operator);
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
        closest: overall_closest(&legs),
        legs,
        min_separation_m,
        rate_problem: rate_problem(mission, law, None, false),
        key_files: key_files(mission),
        operator,
        operator_warnings,
    })
}

/// Mission times as `t = 3.25–6.50 s, 9.00 s`, a single instant as one time and an interval
/// that reaches `end_s` (the reference's end, at rest after it) as `21.25–24.00 s and after`.
pub fn intervals_text(intervals: &[(f64, f64)], end_s: f64) -> String {
    let each: Vec<String> = intervals
        .iter()
        .map(|&(from, to)| match (from == to, to >= end_s) {
            (false, true) => format!("{from:.2}–{to:.2} s and after"),
            (true, _) => format!("{from:.2} s"),
            (false, false) => format!("{from:.2}–{to:.2} s"),
        })
        .collect();
    format!("t = {}", each.join(", "))
}

/// A warning for each of `fly.on_low_battery` and `fly.on_geofence` that asks `land` or
/// `return` where `operator` does not certify it: the dispatcher refuses it there and the
/// failsafe holds every vehicle instead. A landing it cannot certify in place is flown by the
/// way back (the formation moves aside to its start poses), so `land` is uncertified only
/// where both are.
fn failsafe_warnings(mission: &Mission, operator: &OperatorCheck) -> Vec<String> {
    let mut out = Vec::new();
    for (key, action) in
        [("fly.on_low_battery", mission.fly.on_low_battery), ("fly.on_geofence", mission.fly.on_geofence)]
    {
        let uncertified = match action {
            FailsafeAction::Land => intersection(&operator.land.uncertified, &operator.return_home.uncertified),
            FailsafeAction::Return => operator.return_home.uncertified.clone(),
            FailsafeAction::HoldAll => continue,
        };
        if uncertified.is_empty() {
            continue;
        }
        out.push(format!(
            "{key} = \"{action}\" is not certified from {}: the failsafe would fall back to hold-all there \
             (a warning: check's exit status is unchanged)",
            intervals_text(&uncertified, mission.reference_end_s())
        ));
    }
    out
}

/// The intervals (closed, s) both `a` and `b` cover, each list in time order.
fn intersection(a: &[(f64, f64)], b: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for &(a0, a1) in a {
        for &(b0, b1) in b {
            let (from, to) = (a0.max(b0), a1.min(b1));
            if from <= to {
                out.push((from, to));
            }
        }
    }
    out
}

/// One leg's checks: its closest approach over its whole window, and its reference's peaks
/// against `[limits]`.
#[derive(Debug, Clone, PartialEq)]
pub struct LegCheck {
    /// The leg's index, from 0 (as in `legs[k]` keys).
    pub index: usize,
    /// The window of the separation check, s of mission time: the leg's start to the next
    /// leg's (its hold included); the last leg's to its motion end, at rest after it.
    pub window_s: (f64, f64),
    /// How the leg moves the offsets.
    pub shape_change: ShapeChange,
    /// The closest approach of any two references within `window_s`.
    pub closest: Option<ClosestApproach<VehicleName>>,
    /// For a `linear` leg below the minimum separation: its closest approach flown `rigid`
    /// instead, when that keeps the separation.
    pub rigid_closest: Option<ClosestApproach<VehicleName>>,
    /// The largest of each quantity over the leg's motion, of any vehicle (the holds are at
    /// rest, at the motion's final values).
    pub peaks: LegPeaks,
    /// Each vehicle's peak beyond a limit, vehicle by vehicle in mission order.
    pub violations: Vec<LimitViolation>,
}

/// One vehicle's reference beyond one of `[limits]` within one leg.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitViolation {
    /// What is beyond its limit.
    pub quantity: Quantity,
    /// The vehicle's largest value of it in the leg, where and when.
    pub peak: Peak,
    /// The limit, in the quantity's unit (0 m for the geofence).
    pub limit: f64,
}

impl LegCheck {
    /// Why `fly` refuses the leg (each sentence names the leg where `named`, the pair or the
    /// vehicle, the instant and the value against its bound).
    pub fn refusals(&self, min_separation_m: f64, named: bool) -> Vec<String> {
        let leg = if named { format!("leg {}: ", self.index) } else { String::new() };
        let mut out = Vec::new();
        if let Some(c) = self.closest.as_ref().filter(|c| c.distance_m.is_nan() || c.distance_m < min_separation_m) {
            let mut sentence = format!(
                "{leg}vehicles {} and {} come within {:.4} m at t = {:.3} s, below the minimum separation of {:.3} m",
                c.pair.0, c.pair.1, c.distance_m, c.t_s, min_separation_m
            );
            if let Some(rigid) = &self.rigid_closest {
                sentence +=
                    &format!("; with shape_change = \"rigid\" its closest approach is {:.4} m", rigid.distance_m);
            }
            out.push(sentence);
        }
        let leg = if named { format!("leg {}, ", self.index) } else { String::new() };
        for v in &self.violations {
            let (value, bound) = (v.peak.value, v.limit);
            let what = match v.quantity {
                Quantity::Altitude => format!("altitude {value:.3} m above {} = {bound}", v.quantity.key()),
                Quantity::Speed => format!("speed {value:.3} m/s above {} = {bound}", v.quantity.key()),
                Quantity::Acceleration => format!("acceleration {value:.3} m/s² above {} = {bound}", v.quantity.key()),
                Quantity::AngularRate => format!("angular rate {value:.3} deg/s above {} = {bound}", v.quantity.key()),
                Quantity::GeofenceExcursion => format!("{value:.3} m outside {}", v.quantity.key()),
            };
            out.push(format!("{leg}vehicle {}, t = {:.3} s: {what}", v.peak.vehicle, v.peak.t_s));
        }
        out
    }
}

/// Checks the reference of `mission` from its expected start poses as `fly` does before it
/// listens for any vehicle: every leg's closest approach against `safety.min_separation_m` and
/// its peaks against `[limits]`. `Err`: every refusal, `; `-separated.
pub fn certify(mission: &Mission) -> Result<(), String> {
    let starts = expected_starts(&mission.vehicles);
    certify_from(mission, &mission.references(&starts), 0)
}

/// [`certify`] of `references` (a re-plan of `mission`'s legs from `from_leg` on, as the
/// operator's skip to a leg flies them, each vehicle at rest at its start before) over the
/// legs from `from_leg` on. `Err`: every refusal, `; `-separated.
pub fn certify_from(mission: &Mission, references: &[VehicleReference], from_leg: usize) -> Result<(), String> {
    let starts: Vec<StartPose> = references.iter().map(VehicleReference::start).collect();
    let min_separation_m = mission.safety.min_separation_m;
    let legs = check_legs(mission, &starts, references, min_separation_m);
    let refusals: Vec<String> =
        legs.iter().skip(from_leg).flat_map(|leg| leg.refusals(min_separation_m, mission.legs.len() > 1)).collect();
    if refusals.is_empty() {
        Ok(())
    } else {
        Err(refusals.join("; "))
    }
}

/// Every leg of `mission` checked ([`LegCheck`]) on `references` (from `starts`).
fn check_legs(
    mission: &Mission,
    starts: &[StartPose],
    references: &[VehicleReference],
    min_separation_m: f64,
) -> Vec<LegCheck> {
    let ids: Vec<u8> = mission.vehicles.iter().map(|v| v.id).collect();
    let names = mission.vehicle_labels();
    let fence = mission.limits.geofence.as_ref();
    (0..mission.legs.len())
        .map(|index| {
            let leg = &mission.legs[index];
            let window_s = (leg.start_s, mission.leg_end_s(index, leg.motion_end_s()));
            let closest = leg_closest(references, &names, window_s);
            let rigid_closest = match &closest {
                Some(c)
                    if (c.distance_m.is_nan() || c.distance_m < min_separation_m)
                        && leg.shape_change == ShapeChange::Linear =>
                {
                    let mut rigid = mission.clone();
                    rigid.legs[index].shape_change = ShapeChange::Rigid;
                    leg_closest(&rigid.references(starts), &names, window_s)
                        .filter(|r| r.distance_m >= min_separation_m)
                }
                _ => None,
            };
            let per_vehicle: Vec<LegPeaks> = references
                .iter()
                .zip(&ids)
                .map(|(reference, &id)| limits::vehicle_peaks(reference, id, leg, fence))
                .collect();
            LegCheck {
                index,
                window_s,
                shape_change: leg.shape_change,
                closest,
                rigid_closest,
                peaks: per_vehicle.iter().fold(LegPeaks::default(), |all, v| all.max(*v)),
                violations: violations(&per_vehicle, &mission.limits),
            }
        })
        .collect()
}

/// The closest approach within one leg's window, at most [`SEPARATION_SAMPLES_MAX`] samples.
fn leg_closest(
    references: &[VehicleReference],
    ids: &[VehicleName],
    window_s: (f64, f64),
) -> Option<ClosestApproach<VehicleName>> {
    let step_s = SEPARATION_SAMPLE_S.max((window_s.1 - window_s.0) / SEPARATION_SAMPLES_MAX);
    closest_approach_within(references, ids, window_s, step_s)
}

/// Each vehicle's peak beyond its limit (the geofence: any excursion above 0 m).
fn violations(per_vehicle: &[LegPeaks], limits: &crate::mission::Limits) -> Vec<LimitViolation> {
    let mut out = Vec::new();
    for peaks in per_vehicle {
        for quantity in Quantity::ALL {
            let (Some(limit), Some(peak)) = (quantity.limit(limits), peaks.get(quantity)) else { continue };
            // NaN-safe: a peak that is no number breaks its limit too.
            if peak.value.is_nan() || peak.value > limit {
                out.push(LimitViolation { quantity, peak, limit });
            }
        }
    }
    out
}

/// The closest of the legs' closest approaches (the first leg's on a tie).
fn overall_closest(legs: &[LegCheck]) -> Option<ClosestApproach<VehicleName>> {
    legs.iter().filter_map(|leg| leg.closest.clone()).fold(None, |best: Option<ClosestApproach<VehicleName>>, c| {
        if best.as_ref().is_none_or(|b| c.distance_m < b.distance_m) {
            Some(c)
        } else {
            best
        }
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
    fn certify_says_a_one_leg_refusal_as_check_always_has_and_names_no_leg() {
        let mut paper =
            Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap();
        assert_eq!(certify(&paper), Ok(()));
        paper.safety.min_separation_m = 1.2;
        let too_close = "vehicles 1 and 2 come within 1.1547 m at t = 1.167 s, below the minimum separation of 1.200 m";
        assert_eq!(certify(&paper).unwrap_err(), too_close);
        paper.safety.min_separation_m = 1.0;
        paper.limits.max_altitude_m = Some(9.5);
        let refused = certify(&paper).unwrap_err();
        let sentences: Vec<&str> = refused.split("; ").collect();
        assert_eq!(sentences.len(), 3, "every vehicle ends at 10 m: {refused}");
        for (sentence, id) in sentences.iter().zip(1..) {
            assert!(sentence.starts_with(&format!("vehicle {id}, t = ")), "{sentence}");
            assert!(sentence.ends_with(" s: altitude 10.000 m above limits.max_altitude_m = 9.5"), "{sentence}");
        }
    }

    #[test]
    fn a_skip_from_the_takeoff_to_the_square_breaks_the_tours_speed_limit_and_to_the_crossing_does_not() {
        let tour =
            Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/tour.toml"))).unwrap();
        let planned = tour.references(&expected_starts(&tour.vehicles));
        let stops = crate::shaper::poses_at(&planned, 3.0);
        let to_crossing = crate::shaper::replan_references(&tour.legs[1..], Some(&tour.legs[0]), &stops);
        assert_eq!(certify_from(&tour, &to_crossing, 1), Ok(()));
        // The square's 6 s now cover the whole 20 m crossing and the rest of the climb, and the
        // line, never turned, is pressed into the square through itself.
        let to_square = crate::shaper::replan_references(&tour.legs[2..], Some(&tour.legs[1]), &stops);
        let refused = certify_from(&tour, &to_square, 2).unwrap_err();
        assert!(refused.starts_with("leg 2: vehicles 1 and 2 come within 0.0000 m"), "{refused}");
        assert!(refused.contains("leg 2, vehicle 3, t = 20.001 s: speed 5.379 m/s above limits.max_speed_mps = 4"));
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
