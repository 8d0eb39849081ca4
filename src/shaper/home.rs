//! The way back: one leg from where the formation stopped to every vehicle's start pose, each
//! vehicle on the straight line between the two (the formation's point and every offset on
//! the same S-curve, in ground axes), or, where that line brings two vehicles too close, three
//! (each vehicle to an altitude of its own, across, down), timed so their peaks keep the
//! mission's limits, and the closest approach, which the operator's `return` is certified by
//! before it is flown (docs/MATH.md section 4.3); and the limits a mission gives the way back, the one
//! computation of `fly`'s dispatcher and of `formation check`. Pure.

use nalgebra::{UnitQuaternion, Vector3};

use super::warp::RampPeaks;
use super::{
    closest_approach_within, expected_starts, plan_references, ClosestApproach, FormationSlot, FormationSpec, LegSpec,
    ShapeChange, StartPose, VehicleReference,
};
use crate::guidance::uncertainty::MotionPeaks;
use crate::mission::{Limits, Mission, VehicleName};

/// The shortest way back, s: a formation a few centimetres from home still moves gently.
pub const MIN_RETURN_S: f64 = 2.0;
/// The S-curve's peak speed is `1.5 d / T` (eq. 39: `σ̇ ≤ 1.5 / T`).
const PEAK_SPEED_PER_DISTANCE: f64 = 1.5;
/// Its peak acceleration is `4.5 d / T²` (eq. 39: `|σ̈| ≤ 4.5 / T²`).
const PEAK_ACCELERATION_PER_DISTANCE: f64 = 4.5;
/// Sampling step of the way back's closest approach, s (refined between samples).
const SEPARATION_STEP_S: f64 = 0.01;
/// Without `[limits]` and with a reference at rest, the way back flies at most this fast, m/s.
const RETURN_SPEED_MPS: f64 = 1.0;
/// ... accelerates at most this much, m/s² ...
const RETURN_ACCELERATION_MPS2: f64 = 1.0;
/// ... and turns at most this fast, rad/s.
const RETURN_ANGULAR_RATE_RADPS: f64 = 0.5;

/// What the way back may ask of the vehicles: the mission's `[limits]`, or the mission's own
/// reference peaks where it has none.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReturnLimits {
    /// m/s.
    pub speed_mps: f64,
    /// m/s².
    pub acceleration_mps2: f64,
    /// rad/s.
    pub angular_rate_radps: f64,
}

impl ReturnLimits {
    /// The way back's limits under `limits`: each of its speed, acceleration and body rate
    /// where the mission sets it, else the reference's own peak in `own` (what it already
    /// flies), else gentle defaults (1 m/s, 1 m/s², 0.5 rad/s).
    pub fn of(limits: &Limits, own: &RampPeaks) -> ReturnLimits {
        let or_own =
            |limit: Option<f64>, own: f64, default: f64| limit.unwrap_or(if own > 0.0 { own } else { default });
        ReturnLimits {
            speed_mps: or_own(limits.max_speed_mps, own.speed_mps, RETURN_SPEED_MPS),
            acceleration_mps2: or_own(limits.max_acceleration_mps2, own.acceleration_mps2, RETURN_ACCELERATION_MPS2),
            angular_rate_radps: or_own(
                limits.max_angular_rate_degps.map(f64::to_radians),
                own.angular_rate_radps,
                RETURN_ANGULAR_RATE_RADPS,
            ),
        }
    }

    /// [`ReturnLimits::of`] `mission`'s `[limits]` and its [`reference_peaks`].
    pub fn of_mission(mission: &Mission) -> ReturnLimits {
        ReturnLimits::of(&mission.limits, &reference_peaks(mission))
    }
}

/// The largest speed, acceleration, body rate and body angular acceleration of `mission`'s
/// reference from its expected start poses over `[0, its end]` ([`MotionPeaks::of`]).
pub fn reference_peaks(mission: &Mission) -> RampPeaks {
    let references = mission.references(&expected_starts(&mission.vehicles));
    let motion = MotionPeaks::of(&references, mission.reference_end_s(), mission.airframe.rotor_time_constant_s);
    RampPeaks {
        speed_mps: motion.speed_mps,
        acceleration_mps2: motion.acceleration_mps2.norm(),
        angular_rate_radps: motion.angular_rate_radps,
        angular_acceleration_radps2: motion.angular_acceleration_radps2.norm(),
    }
}

/// Vertical room between two layers of the layered way back, as a multiple of the minimum
/// separation: the vehicles track their references within millimetres, a quarter more keeps
/// the certificate's margin for them.
pub const LAYER_MARGIN: f64 = 1.25;

/// The way back from `from` (each vehicle's reference pose where the formation stopped) to
/// `home` (its start pose): its legs and every vehicle's reference over them, from mission
/// time 0.
#[derive(Debug, Clone)]
pub struct ReturnPlan {
    /// One leg (straight home) or three (to its layer, across, down), from mission time 0.
    pub legs: Vec<LegSpec>,
    /// Each vehicle's reference over them, mission order.
    pub references: Vec<VehicleReference>,
    /// How long it takes, s.
    pub duration_s: f64,
}

impl ReturnPlan {
    /// The way back within `limits`: one S-curve of `T` for the point, the offsets and the
    /// attitudes, `T` the shortest that keeps the largest distance's peak speed and
    /// acceleration and the largest turn's body rate within them (and at least
    /// [`MIN_RETURN_S`]).
    pub fn new(from: &[StartPose], home: &[StartPose], limits: &ReturnLimits) -> ReturnPlan {
        ReturnPlan::through(from, &[home.to_vec()], limits)
    }

    /// The way back in layers: every vehicle first straight up or down to its own altitude
    /// (the highest vehicle's, less `layer_m` per vehicle above it, so the vertical order is
    /// kept), then straight across to above its start at that altitude, turning to its start
    /// attitude, then straight down to its start. No two layers are closer than `layer_m`, so
    /// the crossing cannot bring two vehicles closer than that whatever their paths do side by
    /// side; the climb and the descent keep every pair's vertical order.
    pub fn layered(from: &[StartPose], home: &[StartPose], limits: &ReturnLimits, layer_m: f64) -> ReturnPlan {
        let top_m = from.iter().map(|p| p.position_m.z).fold(f64::NEG_INFINITY, f64::max);
        let mut order: Vec<usize> = (0..from.len()).collect();
        order.sort_by(|&a, &b| from[b].position_m.z.total_cmp(&from[a].position_m.z).then(a.cmp(&b)));
        let mut layer_m_of = vec![top_m; from.len()];
        for (rank, &i) in order.iter().enumerate() {
            layer_m_of[i] = top_m - rank as f64 * layer_m;
        }
        let at_layer = |poses: &[StartPose], attitudes: &[StartPose]| -> Vec<StartPose> {
            poses
                .iter()
                .zip(attitudes)
                .zip(&layer_m_of)
                .map(|((p, a), z)| StartPose {
                    position_m: Vector3::new(p.position_m.x, p.position_m.y, *z),
                    attitude: a.attitude,
                })
                .collect()
        };
        let up = at_layer(from, from);
        let across = at_layer(home, home);
        ReturnPlan::through(from, &[up, across, home.to_vec()], limits)
    }

    /// The way back `from` through each set of `waypoints` (the last: home), one straight leg
    /// to each, each timed within `limits` ([`ReturnPlan::new`]), one after the other.
    fn through(from: &[StartPose], waypoints: &[Vec<StartPose>], limits: &ReturnLimits) -> ReturnPlan {
        let mut legs = Vec::with_capacity(waypoints.len());
        let (mut start_s, mut at) = (0.0, from);
        for targets in waypoints {
            let duration_s = straight_duration_s(at, targets, limits);
            legs.push(straight_leg(targets, start_s, duration_s));
            start_s += duration_s;
            at = targets;
        }
        let references = plan_references(&legs, from);
        ReturnPlan { legs, references, duration_s: start_s }
    }

    /// The way back that keeps `min_separation_m` (`ids`: the vehicles', mission order): the
    /// straight one when it does, else the layered one (layers [`LAYER_MARGIN`] times the
    /// separation apart); the caller certifies the result with [`ReturnPlan::closest`].
    pub fn certified(
        from: &[StartPose],
        home: &[StartPose],
        limits: &ReturnLimits,
        ids: &[VehicleName],
        min_separation_m: f64,
    ) -> ReturnPlan {
        let straight = ReturnPlan::new(from, home, limits);
        if straight.closest(ids).is_none_or(|c| c.distance_m >= min_separation_m) {
            return straight;
        }
        ReturnPlan::layered(from, home, limits, LAYER_MARGIN * min_separation_m)
    }

    /// The closest approach of any two vehicles on the way back (`ids` in mission order).
    pub fn closest(&self, ids: &[VehicleName]) -> Option<ClosestApproach<VehicleName>> {
        closest_approach_within(&self.references, ids, (0.0, self.duration_s), SEPARATION_STEP_S)
    }
}

/// The shortest S-curve from `from` to `to` within `limits`: the largest distance's peak speed
/// and acceleration and the largest turn's body rate within them, at least [`MIN_RETURN_S`].
fn straight_duration_s(from: &[StartPose], to: &[StartPose], limits: &ReturnLimits) -> f64 {
    let distance_m = from.iter().zip(to).map(|(a, b)| (a.position_m - b.position_m).norm()).fold(0.0, f64::max);
    let turn_rad = from.iter().zip(to).map(|(a, b)| a.attitude.angle_to(&b.attitude)).fold(0.0, f64::max);
    [
        MIN_RETURN_S,
        PEAK_SPEED_PER_DISTANCE * distance_m / limits.speed_mps,
        (PEAK_ACCELERATION_PER_DISTANCE * distance_m / limits.acceleration_mps2).sqrt(),
        PEAK_SPEED_PER_DISTANCE * turn_rad / limits.angular_rate_radps,
    ]
    .into_iter()
    .filter(|t| t.is_finite())
    .fold(0.0, f64::max)
}

/// The leg from `start_s` over `duration_s` whose formation ends at `targets`: its point at the
/// first vehicle's target, ground axes, every slot the vehicle's target relative to it (the
/// linear rule then moves every vehicle on its straight line).
fn straight_leg(targets: &[StartPose], start_s: f64, duration_s: f64) -> LegSpec {
    let origin_m = targets.first().map_or_else(Vector3::zeros, |h| h.position_m);
    let shape = targets
        .iter()
        .map(|h| FormationSlot { offset_m: h.position_m - origin_m, attitude_in_formation: h.attitude })
        .collect();
    LegSpec {
        formation: FormationSpec {
            final_position_m: origin_m,
            final_attitude: UnitQuaternion::identity(),
            t1_s: duration_s,
            t2_s: duration_s,
            t3_s: duration_s,
        },
        shape,
        shape_change: ShapeChange::Linear,
        start_s,
        hold_s: 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64, y: f64, z: f64, yaw_deg: f64) -> StartPose {
        StartPose {
            position_m: Vector3::new(x, y, z),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians()),
        }
    }

    const LIMITS: ReturnLimits = ReturnLimits { speed_mps: 2.0, acceleration_mps2: 1.0, angular_rate_radps: 0.5 };

    #[test]
    fn every_vehicle_flies_home_on_its_straight_line_within_the_limits() {
        let from = [pose(2.0, 20.0, 5.0, 90.0), pose(2.0, 22.0, 5.0, 90.0), pose(0.0, 21.0, 6.0, 90.0)];
        let home = [pose(0.0, 0.0, 0.0, 0.0), pose(2.0, 0.0, 0.0, 0.0), pose(4.0, 0.0, 0.0, 0.0)];
        let plan = ReturnPlan::new(&from, &home, &LIMITS);
        // The longest line is vehicle 2's, sqrt(0 + 22² + 5²): its speed 1.5 d / T ≤ 2 m/s sets T.
        let longest_m = (22.0f64 * 22.0 + 25.0).sqrt();
        assert!((plan.duration_s - 1.5 * longest_m / 2.0).abs() < 1e-12, "{}", plan.duration_s);
        for (i, reference) in plan.references.iter().enumerate() {
            let (a, b) = (from[i].position_m, home[i].position_m);
            let line = (b - a).normalize();
            let mut fastest: f64 = 0.0;
            for k in 0..=200 {
                let r = reference.at(plan.duration_s * f64::from(k) / 200.0);
                let off_line = ((r.position_m - a) - line * (r.position_m - a).dot(&line)).norm();
                assert!(off_line < 1e-9, "vehicle {i} {off_line} m off its line");
                fastest = fastest.max(r.velocity_mps.norm());
                assert!(r.acceleration_mps2.norm() <= LIMITS.acceleration_mps2 + 1e-9);
                assert!(r.angular_velocity_radps.norm() <= LIMITS.angular_rate_radps + 1e-9);
            }
            assert!(fastest <= LIMITS.speed_mps + 1e-9, "vehicle {i} at {fastest} m/s");
            let end = reference.at(plan.duration_s + 1.0);
            assert!((end.position_m - b).norm() < 1e-12 && end.velocity_mps.norm() == 0.0, "vehicle {i} home");
            assert!(end.attitude.angle_to(&home[i].attitude) < 1e-9);
        }
    }

    #[test]
    fn the_way_back_of_two_vehicles_that_swap_sides_passes_them_through_each_other() {
        // Each home where the other stopped: their lines cross at mid-way.
        let from = [pose(0.0, 0.0, 5.0, 0.0), pose(4.0, 0.0, 5.0, 0.0)];
        let home = [pose(4.0, 0.0, 5.0, 0.0), pose(0.0, 0.0, 5.0, 0.0)];
        let plan = ReturnPlan::new(&from, &home, &LIMITS);
        let closest = plan.closest(&[1.into(), 2.into()]).unwrap();
        assert!(closest.distance_m < 1e-6, "{closest:?}");
        assert!((closest.t_s - 0.5 * plan.duration_s).abs() < 1e-3, "{closest:?}");
        // Side by side, both 20 m back: always 2 m apart.
        let from = [pose(0.0, 20.0, 5.0, 0.0), pose(2.0, 20.0, 5.0, 0.0)];
        let home = [pose(0.0, 0.0, 0.0, 0.0), pose(2.0, 0.0, 0.0, 0.0)];
        let closest = ReturnPlan::new(&from, &home, &LIMITS).closest(&[1.into(), 2.into()]).unwrap();
        assert!((closest.distance_m - 2.0).abs() < 1e-9, "{closest:?}");
    }

    #[test]
    fn the_way_back_keeps_the_missions_limits_else_its_own_peaks_else_the_defaults() {
        let own = RampPeaks { speed_mps: 3.0, acceleration_mps2: 0.0, angular_rate_radps: 0.2, ..RampPeaks::default() };
        let limits = Limits { max_speed_mps: Some(4.0), ..Limits::default() };
        let of = ReturnLimits::of(&limits, &own);
        // The limit, the default (a reference that never accelerates), the reference's own rate.
        assert_eq!(of, ReturnLimits { speed_mps: 4.0, acceleration_mps2: 1.0, angular_rate_radps: 0.2 });
        let degps = Limits { max_angular_rate_degps: Some(90.0), ..Limits::default() };
        let of = ReturnLimits::of(&degps, &RampPeaks::default());
        assert_eq!((of.speed_mps, of.angular_rate_radps), (1.0, std::f64::consts::FRAC_PI_2));
    }

    #[test]
    fn a_formation_already_home_takes_the_shortest_way_back() {
        let home = [pose(0.0, 0.0, 0.0, 0.0), pose(2.0, 0.0, 0.0, 0.0)];
        assert_eq!(ReturnPlan::new(&home, &home, &LIMITS).duration_s, MIN_RETURN_S);
    }
}

#[cfg(test)]
mod layered_tests {
    use super::*;

    #[test]
    fn the_tours_square_swaps_two_vehicles_on_the_straight_way_back_and_keeps_them_apart_in_layers() {
        let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/tour.toml"));
        let tour = Mission::load(path).unwrap();
        let planned = tour.references(&expected_starts(&tour.vehicles));
        let from = crate::shaper::poses_at(&planned, 26.0);
        let home = expected_starts(&tour.vehicles);
        let ids = tour.vehicle_labels();
        let limits = ReturnLimits::of_mission(&tour);
        let straight = ReturnPlan::new(&from, &home, &limits).closest(&ids).unwrap();
        assert!(straight.distance_m < 1e-6, "the straight way back swaps vehicles 1 and 2: {straight:?}");
        let plan = ReturnPlan::certified(&from, &home, &limits, &ids, tour.safety.min_separation_m);
        assert_eq!(plan.legs.len(), 3, "layered");
        let closest = plan.closest(&ids).unwrap();
        assert!(closest.distance_m >= tour.safety.min_separation_m, "{closest:?}");
        // Every vehicle home at rest, and never above where the highest one stopped.
        for (i, reference) in plan.references.iter().enumerate() {
            let end = reference.at(plan.duration_s + 1.0);
            assert!((end.position_m - home[i].position_m).norm() < 1e-12 && end.velocity_mps.norm() == 0.0);
            for k in 0..=400 {
                let z = reference.at(plan.duration_s * f64::from(k) / 400.0).position_m.z;
                assert!(z <= 5.0 + 1e-9, "vehicle {i} at {z} m");
            }
        }
        // The layers: 5, 3.75, 2.5 and 1.25 m, the vertical order kept (ties by mission order).
        let layers: Vec<f64> = plan.references.iter().map(|r| r.at(plan.legs[1].start_s).position_m.z).collect();
        assert_eq!(layers, [5.0, 3.75, 2.5, 1.25]);
        // A formation already apart flies straight home.
        let line = crate::shaper::poses_at(&planned, 7.0);
        assert_eq!(ReturnPlan::certified(&line, &home, &limits, &ids, 1.0).legs.len(), 1);
    }
}
