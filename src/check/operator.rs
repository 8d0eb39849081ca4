//! From which instants of a mission the operator's `land` and `return` are certified, as `fly`'s
//! dispatcher decides them (docs/MATH.md section 4.3), for `formation check`: mission time `τ`
//! sampled over the reference, and at each instant the closest pair side by side (a landing
//! keeps the pairs' horizontal distances) and the closest approach of the way back from the
//! reference poses at `τ` to the start poses (`shaper::home::ReturnPlan`). Pure: no output.

use crate::mission::{Mission, VehicleName};
use crate::shaper::home::{ReturnLimits, ReturnPlan};
use crate::shaper::{ClosestApproach, StartPose, VehicleReference};

/// Sampling step of mission time, s: every leg's start and motion end are sampled as well.
pub const OPERATOR_SAMPLE_S: f64 = 0.25;
/// At most this many regular instants: a long mission is sampled more coarsely (an hour every
/// 0.18 s).
const INSTANTS_MAX: f64 = 20_000.0;
/// The way back costs its pairs × its samples at every instant: at most this many pairs ×
/// instants, so a large fleet samples the way back from fewer instants (50 vehicles, 1225
/// pairs, every 5.5 s of a 27 s mission) and says so.
pub const RETURN_PAIR_INSTANTS_MAX: usize = 6_000;

/// Whether one operation is certified from every sampled instant.
#[derive(Debug, Clone, PartialEq)]
pub struct Certificate {
    /// The regular step of the sampled mission times, s (every leg's start and motion end
    /// added): [`OPERATOR_SAMPLE_S`] unless the mission is long or, for `return`, its fleet
    /// large.
    pub step_s: f64,
    /// True when `step_s` is coarser than the mission's length asks, to bound the work of a
    /// large fleet's way back ([`RETURN_PAIR_INSTANTS_MAX`]).
    pub fleet_bound: bool,
    /// How many instants were sampled.
    pub instants: usize,
    /// The instant whose closest pair is closest; `None` with one vehicle.
    pub worst: Option<WorstInstant>,
    /// The mission times `(from, to)`, s, of consecutive samples below the minimum separation
    /// (a single sample: `from == to`), in order.
    pub uncertified: Vec<(f64, f64)>,
}

impl Certificate {
    /// True when every sampled instant keeps the minimum separation.
    pub fn certified(&self) -> bool {
        self.uncertified.is_empty()
    }
}

/// The worst instant of one operation.
#[derive(Debug, Clone, PartialEq)]
pub struct WorstInstant {
    /// Mission time the operation is asked from (for `return`: where the reference stops), s.
    pub tau_s: f64,
    /// Its closest pair: for `land` the horizontal distance at `tau_s` (`t_s == tau_s`); for
    /// `return` the 3-D distance on the way back, `t_s` seconds into it.
    pub closest: ClosestApproach<VehicleName>,
}

/// `land`'s and `return`'s certificates for one mission.
#[derive(Debug, Clone, PartialEq)]
pub struct OperatorCheck {
    /// Every vehicle lands where it is, from the reference poses at each instant.
    pub land: Certificate,
    /// The way back to the start poses from where the reference stops at each instant.
    pub return_home: Certificate,
}

/// Certifies `land` and `return` from every sampled instant of `references` (the mission's,
/// from its expected start poses, mission order) against `min_separation_m`; the way back
/// timed within [`ReturnLimits::of_mission`], as the dispatcher times it.
pub fn operator_check(mission: &Mission, references: &[VehicleReference], min_separation_m: f64) -> OperatorCheck {
    let ids = mission.vehicle_labels();
    let pairs = ids.len() * ids.len().saturating_sub(1) / 2;
    let end_s = mission.reference_end_s();
    let land_step_s = OPERATOR_SAMPLE_S.max(end_s / INSTANTS_MAX);
    let return_step_s = land_step_s.max(end_s * pairs as f64 / RETURN_PAIR_INSTANTS_MAX as f64);
    let limits = ReturnLimits::of_mission(mission);
    let home: Vec<StartPose> = references.iter().map(VehicleReference::start).collect();
    let land = certify(&instants(mission, land_step_s), land_step_s, min_separation_m, |tau_s| {
        side_by_side(references, &ids, tau_s)
    });
    let land = refined(land, references, (&ids, end_s), min_separation_m);
    let return_home = certify(&instants(mission, return_step_s), return_step_s, min_separation_m, |tau_s| {
        let from = crate::shaper::poses_at(references, tau_s);
        ReturnPlan::certified(&from, &home, &limits, &ids, min_separation_m).closest(&ids)
    });
    let return_home = Certificate { fleet_bound: return_step_s > land_step_s, ..return_home };
    OperatorCheck { land, return_home }
}

/// Mission times from 0 to the reference's end every `step_s`, every leg's start and motion
/// end, sorted, without duplicates.
fn instants(mission: &Mission, step_s: f64) -> Vec<f64> {
    let end_s = mission.reference_end_s();
    let count = (end_s / step_s).floor().max(0.0) as usize;
    let mut out: Vec<f64> = (0..=count).map(|k| k as f64 * step_s).collect();
    out.push(end_s);
    out.extend(mission.legs.iter().flat_map(|leg| [leg.start_s, leg.motion_end_s()]));
    out.retain(|t| t.is_finite() && (0.0..=end_s).contains(t));
    out.sort_by(f64::total_cmp);
    out.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    out
}

/// The closest pair side by side (horizontal distance) of the reference positions at `tau_s`.
fn side_by_side(
    references: &[VehicleReference],
    ids: &[VehicleName],
    tau_s: f64,
) -> Option<ClosestApproach<VehicleName>> {
    let positions: Vec<_> = references.iter().map(|r| r.at(tau_s).position_m.xy()).collect();
    let mut closest: Option<ClosestApproach<VehicleName>> = None;
    for i in 0..positions.len() {
        for j in i + 1..positions.len() {
            let distance_m = (positions[i] - positions[j]).norm();
            // NaN-safe: a distance that is no number is the closest, and certifies nothing.
            if closest.as_ref().is_none_or(|c| distance_m.is_nan() || distance_m < c.distance_m) {
                closest = Some(ClosestApproach { distance_m, pair: (ids[i].clone(), ids[j].clone()), t_s: tau_s });
            }
            if distance_m.is_nan() {
                return closest;
            }
        }
    }
    closest
}

/// `land` with its worst pair's side-by-side minimum found between the samples either side of
/// its worst instant (golden section, as the separation check refines), and that instant
/// added to the intervals when it is below `min_separation_m` and no sample showed it.
fn refined(
    mut land: Certificate,
    references: &[VehicleReference],
    (ids, end_s): (&[VehicleName], f64),
    min_separation_m: f64,
) -> Certificate {
    let Some(worst) = land.worst.clone().filter(|w| w.closest.distance_m.is_finite()) else { return land };
    let index = |id: &VehicleName| ids.iter().position(|i| i == id);
    let (Some(i), Some(j)) = (index(&worst.closest.pair.0), index(&worst.closest.pair.1)) else { return land };
    let side_m = |t: f64| (references[i].at(t).position_m.xy() - references[j].at(t).position_m.xy()).norm();
    let (mut low, mut high) = ((worst.tau_s - land.step_s).max(0.0), (worst.tau_s + land.step_s).min(end_s));
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..60 {
        let (a, b) = (high - ratio * (high - low), low + ratio * (high - low));
        if side_m(a) < side_m(b) {
            high = b;
        } else {
            low = a;
        }
    }
    let tau_s = 0.5 * (low + high);
    let distance_m = side_m(tau_s);
    if distance_m.is_nan() || distance_m >= worst.closest.distance_m {
        return land;
    }
    land.worst = Some(WorstInstant { tau_s, closest: ClosestApproach { distance_m, t_s: tau_s, ..worst.closest } });
    let covered = land.uncertified.iter().any(|&(from, to)| (from - land.step_s..=to + land.step_s).contains(&tau_s));
    if distance_m < min_separation_m && !covered {
        land.uncertified.push((tau_s, tau_s));
        land.uncertified.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    land
}

/// `closest_at` at every instant of `instants`: the worst, and the runs of consecutive instants
/// below `min_separation_m` (or not a number).
fn certify(
    instants: &[f64],
    step_s: f64,
    min_separation_m: f64,
    closest_at: impl Fn(f64) -> Option<ClosestApproach<VehicleName>>,
) -> Certificate {
    let mut worst: Option<WorstInstant> = None;
    let mut uncertified: Vec<(f64, f64)> = Vec::new();
    let mut run: Option<(f64, f64)> = None;
    for &tau_s in instants {
        let Some(closest) = closest_at(tau_s) else { continue };
        let below = closest.distance_m.is_nan() || closest.distance_m < min_separation_m;
        if worst.as_ref().is_none_or(|w| below_worst(closest.distance_m, w.closest.distance_m)) {
            worst = Some(WorstInstant { tau_s, closest });
        }
        run = match (run, below) {
            (Some((from, _)), true) => Some((from, tau_s)),
            (None, true) => Some((tau_s, tau_s)),
            (Some(ended), false) => {
                uncertified.push(ended);
                None
            }
            (None, false) => None,
        };
    }
    uncertified.extend(run);
    Certificate { step_s, fleet_bound: false, instants: instants.len(), worst, uncertified }
}

/// True when `distance_m` is worse than the worst so far, `worst_m` (a NaN is the worst, the
/// first NaN kept).
fn below_worst(distance_m: f64, worst_m: f64) -> bool {
    !worst_m.is_nan() && (distance_m.is_nan() || distance_m < worst_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn approach(distance_m: f64) -> Option<ClosestApproach<VehicleName>> {
        Some(ClosestApproach { distance_m, pair: (1.into(), 2.into()), t_s: 0.0 })
    }

    #[test]
    fn consecutive_instants_below_the_separation_merge_into_one_interval() {
        let instants = [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5];
        let distances = [2.0, 0.9, 0.5, 1.2, 0.8, 1.5, 0.7];
        let at = |tau_s: f64| approach(distances[(tau_s / 0.25).round() as usize]);
        let certificate = certify(&instants, 0.25, 1.0, at);
        assert_eq!(certificate.uncertified, vec![(0.25, 0.5), (1.0, 1.0), (1.5, 1.5)]);
        let worst = certificate.worst.clone().unwrap();
        assert_eq!((worst.tau_s, worst.closest.distance_m), (0.5, 0.5));
        assert!(!certificate.certified());
        let everywhere = certify(&instants, 0.25, 0.4, at);
        assert!(everywhere.certified() && everywhere.instants == 7);
    }

    #[test]
    fn a_distance_that_is_no_number_is_the_worst_and_certifies_nothing() {
        let at = |tau_s: f64| approach(if tau_s == 0.5 { f64::NAN } else { 3.0 - tau_s });
        let certificate = certify(&[0.0, 0.5, 1.0], 0.5, 1.0, at);
        assert_eq!(certificate.uncertified, vec![(0.5, 0.5)]);
        assert_eq!(certificate.worst.unwrap().tau_s, 0.5);
        assert!(certify(&[0.0], 0.5, 1.0, |_| None).worst.is_none(), "one vehicle: no pair");
    }
}
