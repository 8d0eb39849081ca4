//! Formation reference trajectory shaping (MATH.md section 4, the paper's eqs. 36–41):
//! the unit S-curve with equal acceleration, cruise and deceleration phases, and the
//! per-vehicle reference (position, velocity, acceleration, attitude, angular velocity and
//! acceleration) as a pure function of time. No clock, no state: the same `t` gives the same
//! reference, which is what lets `simulate`, `check` and `fly` share it.
//!
//! The shaper's inputs, [`FormationSpec`] and [`VehicleSpec`], are defined here; a mission
//! holds them once validated.

use nalgebra::{UnitQuaternion, Vector3};

pub mod home;
mod leg;
mod plan;
pub mod warp;

pub use plan::{
    plan_anchored, plan_references, replan_references, FormationSlot, LegSpec, ShapeChange, VehicleReference,
};

/// The desired formation pose and the S-curve durations (a mission's are finite and > 0).
#[derive(Debug, Clone, PartialEq)]
pub struct FormationSpec {
    /// Desired position of the formation reference point `ř_f/g`, ground frame ENU.
    pub final_position_m: Vector3<f64>,
    /// Desired formation attitude `Ď_f/g` as formation → ground.
    pub final_attitude: UnitQuaternion<f64>,
    /// Duration `t1` of the formation's travel from the first vehicle's start to
    /// `final_position_m`.
    pub t1_s: f64,
    /// Duration `t2` of the shape change: after it the offsets are the desired ones.
    pub t2_s: f64,
    /// Duration `t3` of each vehicle's rotation to its final attitude.
    pub t3_s: f64,
}

/// One vehicle of a formation: where it starts and where it belongs in the shape (how the
/// companion reaches it is the mission's `links`, which the shaper has no use for).
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleSpec {
    /// MAVLink system id, 1..=255 and unique in the mission (PROTOCOL.md: vehicle `i` has
    /// system id `i`).
    pub id: u8,
    /// Expected initial position, ground frame ENU; `fly` refuses to start a vehicle
    /// measured farther than `fly.initial_tolerance_m` from it.
    pub initial_position_m: Vector3<f64>,
    /// Expected initial attitude, body → ground.
    pub initial_attitude: UnitQuaternion<f64>,
    /// Desired position in the formation frame `ř_i/f`.
    pub offset_m: Vector3<f64>,
    /// Desired attitude relative to the formation frame (`Ď_i/f`), body → formation.
    pub attitude_in_formation: UnitQuaternion<f64>,
}

/// `(σ, σ̇, σ̈)` of the unit S-curve of duration `duration_s` at `t_s` (eq. 39 with
/// `a = 4.5 / T²`): piecewise quadratic position, piecewise linear velocity, exact.
/// Before 0 it is at rest at 0, after `T` at rest at 1.
pub fn unit_s_curve(duration_s: f64, t_s: f64) -> (f64, f64, f64) {
    let t = duration_s;
    let a = 4.5 / (t * t);
    let third = t / 3.0;
    if t_s <= 0.0 {
        (0.0, 0.0, 0.0)
    } else if t_s < third {
        (0.5 * a * t_s * t_s, a * t_s, a)
    } else if t_s < 2.0 * third {
        let cruise_speed = a * third;
        (0.5 * a * third * third + cruise_speed * (t_s - third), cruise_speed, 0.0)
    } else if t_s <= t {
        let remaining = t - t_s;
        (1.0 - 0.5 * a * remaining * remaining, a * remaining, -a)
    } else {
        (1.0, 0.0, 0.0)
    }
}

/// The reference of one vehicle at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// `r̂`, ground frame.
    pub position_m: Vector3<f64>,
    /// `ṙ̂`.
    pub velocity_mps: Vector3<f64>,
    /// `r̂̈`.
    pub acceleration_mps2: Vector3<f64>,
    /// `q̂`, body → ground.
    pub attitude: UnitQuaternion<f64>,
    /// `ω̂` in reference body axes.
    pub angular_velocity_radps: Vector3<f64>,
    /// `ω̂̇` in reference body axes.
    pub angular_acceleration_radps2: Vector3<f64>,
}

/// The start of one vehicle's reference: the pose it is (measured, or expected) to be in at
/// t = 0 (Assumption 1: the reference starts at the state).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartPose {
    /// Position at t = 0, ground frame ENU.
    pub position_m: Vector3<f64>,
    /// Attitude at t = 0, body → ground.
    pub attitude: UnitQuaternion<f64>,
}

impl Reference {
    /// The pose alone: where a vehicle stands when its reference stops here (the start of a
    /// reference planned from it).
    pub fn pose(&self) -> StartPose {
        StartPose { position_m: self.position_m, attitude: self.attitude }
    }
}

/// Every vehicle's reference pose at mission time `t_s` (mission order).
pub fn poses_at(references: &[VehicleReference], t_s: f64) -> Vec<StartPose> {
    references.iter().map(|r| r.at(t_s).pose()).collect()
}

/// Body-frame rotation vector `log(q)` with `|φ| ≤ π` (the short way round).
fn rotation_vector(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let (w, v) = if q.w < 0.0 { (-q.w, -q.imag()) } else { (q.w, q.imag()) };
    let sin_half = v.norm();
    if sin_half < 1e-15 {
        return v * 2.0;
    }
    v * (2.0 * sin_half.atan2(w) / sin_half)
}

/// The references of every vehicle of a one-leg formation (the paper's case: `formation`
/// with each vehicle's own slot, `linear`), from their start poses.
///
/// `r_f(0)`, which the paper leaves undefined, is the first vehicle's start position (MATH.md:
/// MAV-1 has zero offset in Table 1). Final positions and pairwise distances do not depend on
/// this choice; only the absolute path in between does.
pub fn formation_references(
    formation: &FormationSpec,
    vehicles: &[VehicleSpec],
    starts: &[StartPose],
) -> Vec<VehicleReference> {
    plan_references(&[LegSpec::single(formation, vehicles)], starts)
}

/// Start poses as the mission expects them (used by `simulate` and `check`; `fly` uses the
/// measured ones).
pub fn expected_starts(vehicles: &[VehicleSpec]) -> Vec<StartPose> {
    vehicles.iter().map(|v| StartPose { position_m: v.initial_position_m, attitude: v.initial_attitude }).collect()
}

/// The closest pair over the samples `from_s + k·step_s` of `[from_s, from_s + end_s]`:
/// `(distance, i, j, t)`, `t` from `from_s`, the first in (pair, sample) order of the equal
/// minima (a first distance that is NaN is kept, as no distance is below it). Each sample's
/// positions are taken once and swept in order of `x`, so a pair farther apart in `x` than
/// the best distance so far is never measured: a fleet of a thousand costs milliseconds a
/// sample, not the reference evaluations of half a million pairs.
fn closest_sample(
    references: &[VehicleReference],
    from_s: f64,
    end_s: f64,
    step_s: f64,
) -> Option<(f64, usize, usize, f64)> {
    if references.len() < 2 {
        return None;
    }
    let steps = (end_s / step_s).ceil().max(1.0) as usize;
    let mut positions: Vec<Vector3<f64>> = Vec::with_capacity(references.len());
    let mut order: Vec<usize> = (0..references.len()).collect();
    // The first pair at the first sample, as a search in (pair, sample) order starts.
    let seed = (references[0].at(from_s).position_m - references[1].at(from_s).position_m).norm();
    if seed.is_nan() {
        return Some((seed, 0, 1, 0.0));
    }
    let mut best = (seed, 0, 1, 0usize);
    for k in 0..=steps {
        let t = (k as f64 * step_s).min(end_s);
        positions.clear();
        positions.extend(references.iter().map(|r| r.at(from_s + t).position_m));
        order.sort_by(|&a, &b| positions[a].x.total_cmp(&positions[b].x));
        for (n, &a) in order.iter().enumerate() {
            for &b in &order[n + 1..] {
                // Sorted by x: every later one is at least this far apart.
                if positions[b].x - positions[a].x > best.0 {
                    break;
                }
                let (i, j) = if a < b { (a, b) } else { (b, a) };
                let d = (positions[i] - positions[j]).norm();
                if d < best.0 || (d == best.0 && (i, j, k) < (best.1, best.2, best.3)) {
                    best = (d, i, j, k);
                }
            }
        }
    }
    let (d, i, j, k) = best;
    Some((d, i, j, (k as f64 * step_s).min(end_s)))
}

/// The closest approach of two reference positions over `[0, end_s]`, the pair named by `N`
/// (the mission's `VehicleName`s: `NAME/ID` on its networks, where an id alone is two vehicles).
#[derive(Debug, Clone, PartialEq)]
pub struct ClosestApproach<N> {
    /// Smallest distance, m.
    pub distance_m: f64,
    /// The pair, by the names given.
    pub pair: (N, N),
    /// When, s after the start of the reference.
    pub t_s: f64,
}

/// Minimum pairwise distance of the references over `[0, end_s]` (Assumption 2, as a
/// minimum separation); see [`closest_approach_within`].
pub fn closest_approach<N: Clone>(
    references: &[VehicleReference],
    ids: &[N],
    end_s: f64,
    step_s: f64,
) -> Option<ClosestApproach<N>> {
    closest_approach_within(references, ids, (0.0, end_s), step_s)
}

/// Minimum pairwise distance of the references over mission times `[from_s, to_s]`: sampled
/// every `step_s`, then refined by golden-section search around the best sample, so the time
/// is exact to well below `step_s`.
pub fn closest_approach_within<N: Clone>(
    references: &[VehicleReference],
    ids: &[N],
    (from_s, to_s): (f64, f64),
    step_s: f64,
) -> Option<ClosestApproach<N>> {
    let end_s = to_s - from_s;
    let distance = |i: usize, j: usize, t: f64| {
        (references[i].at(from_s + t).position_m - references[j].at(from_s + t).position_m).norm()
    };
    let (_, i, j, t) = closest_sample(references, from_s, end_s, step_s)?;
    // Refine: the distance is smooth within one sample interval of the minimum.
    let (mut low, mut high) = ((t - step_s).max(0.0), (t + step_s).min(end_s));
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..60 {
        let a = high - ratio * (high - low);
        let b = low + ratio * (high - low);
        if distance(i, j, a) < distance(i, j, b) {
            high = b;
        } else {
            low = a;
        }
    }
    let t_refined = 0.5 * (low + high);
    let (d_refined, t_best) = {
        let d = distance(i, j, t_refined);
        let d0 = distance(i, j, t);
        if d <= d0 {
            (d, t_refined)
        } else {
            (d0, t)
        }
    };
    Some(ClosestApproach { distance_m: d_refined, pair: (ids[i].clone(), ids[j].clone()), t_s: from_s + t_best })
}
