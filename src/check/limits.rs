//! The peaks of a mission's reference over one leg's motion, for `formation check`'s
//! `[limits]`: each vehicle's altitude, speed, acceleration, body rate and geofence excursion,
//! sampled at a step that resolves the S-curves and at each of their phase breaks, then refined
//! by golden section around the largest sample. Pure: no output, no clock.

use crate::mission::{Geofence, Limits};
use crate::shaper::{LegSpec, Reference, VehicleReference};

/// Longest sampling step over a leg's motion, s.
const PEAK_SAMPLE_S: f64 = 0.01;
/// A short motion is sampled at least this many times (a 6 s leg every 3 ms).
const PEAK_SAMPLES_MIN: f64 = 2000.0;
/// A long motion is sampled at most this many times (a 3000 s leg every 0.15 s): the phase
/// breaks, where the S-curves' accelerations jump, are sampled exactly whatever the step.
const PEAK_SAMPLES_MAX: f64 = 20_000.0;
/// How far either side of a phase break the one-sided limits are sampled, s: an acceleration
/// jumps there, and its larger side may be the one the break itself does not take.
const BREAK_SIDE_S: f64 = 1e-9;

/// One quantity of the reference that `[limits]` bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    /// `z`, mission frame, m.
    Altitude,
    /// `|ṙ|`, m/s.
    Speed,
    /// `|r̈|`, m/s².
    Acceleration,
    /// `|ω|`, deg/s.
    AngularRate,
    /// How far the position is outside `limits.geofence`, m.
    GeofenceExcursion,
}

impl Quantity {
    /// Every quantity, in the order of [`LegPeaks`].
    pub const ALL: [Quantity; 5] = [
        Quantity::Altitude,
        Quantity::Speed,
        Quantity::Acceleration,
        Quantity::AngularRate,
        Quantity::GeofenceExcursion,
    ];

    /// The quantity of `r`; `None` for the excursion without a geofence.
    fn of(self, r: &Reference, fence: Option<&Geofence>) -> Option<f64> {
        Some(match self {
            Quantity::Altitude => r.position_m.z,
            Quantity::Speed => r.velocity_mps.norm(),
            Quantity::Acceleration => r.acceleration_mps2.norm(),
            Quantity::AngularRate => r.angular_velocity_radps.norm().to_degrees(),
            Quantity::GeofenceExcursion => fence?.outside_by_m(&r.position_m),
        })
    }

    /// The mission key that bounds it.
    pub fn key(self) -> &'static str {
        match self {
            Quantity::Altitude => "limits.max_altitude_m",
            Quantity::Speed => "limits.max_speed_mps",
            Quantity::Acceleration => "limits.max_acceleration_mps2",
            Quantity::AngularRate => "limits.max_angular_rate_degps",
            Quantity::GeofenceExcursion => "limits.geofence",
        }
    }

    /// The bound `limits` sets on it, if any (the excursion's is 0 m, with a geofence).
    pub fn limit(self, limits: &Limits) -> Option<f64> {
        match self {
            Quantity::Altitude => limits.max_altitude_m,
            Quantity::Speed => limits.max_speed_mps,
            Quantity::Acceleration => limits.max_acceleration_mps2,
            Quantity::AngularRate => limits.max_angular_rate_degps,
            Quantity::GeofenceExcursion => limits.geofence.as_ref().map(|_| 0.0),
        }
    }
}

/// The largest value of one quantity: how large, when (mission time, s) and, over several
/// vehicles, whose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// In the quantity's unit ([`Quantity`]).
    pub value: f64,
    /// When, s of mission time.
    pub t_s: f64,
    /// The vehicle's mission id.
    pub vehicle: u8,
}

/// The peak of each [`Quantity`] (in [`Quantity::ALL`]'s order); the excursion's is `None`
/// without a geofence.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LegPeaks(pub [Option<Peak>; 5]);

impl LegPeaks {
    /// The peak of `quantity`.
    pub fn get(&self, quantity: Quantity) -> Option<Peak> {
        self.0[quantity as usize]
    }

    /// The larger of each peak here and in `other`.
    pub fn max(self, other: LegPeaks) -> LegPeaks {
        let mut out = self;
        for (mine, theirs) in out.0.iter_mut().zip(other.0) {
            if let Some(peak) = theirs.filter(|p| mine.is_none_or(|m| p.value > m.value)) {
                *mine = Some(peak);
            }
        }
        out
    }
}

/// The peaks of `reference` (vehicle `vehicle`) over `leg`'s motion, `[start_s, motion_end_s]`:
/// every sample of a grid, every phase break `T/3`, `2T/3`, `T` of its three S-curves and
/// either side of it, then the golden section around the largest sample of each quantity.
pub fn vehicle_peaks(reference: &VehicleReference, vehicle: u8, leg: &LegSpec, fence: Option<&Geofence>) -> LegPeaks {
    let (from_s, to_s) = (leg.start_s, leg.motion_end_s());
    let motion_s = to_s - from_s;
    let step_s = PEAK_SAMPLE_S.min(motion_s / PEAK_SAMPLES_MIN).max(motion_s / PEAK_SAMPLES_MAX);
    let mut peaks = LegPeaks::default();
    let mut take = |t_s: f64| {
        let t_s = t_s.clamp(from_s, to_s);
        let r = reference.at(t_s);
        for (slot, quantity) in peaks.0.iter_mut().zip(Quantity::ALL) {
            if let Some(value) = quantity.of(&r, fence).filter(|v| slot.is_none_or(|p| *v > p.value)) {
                *slot = Some(Peak { value, t_s, vehicle });
            }
        }
    };
    let samples = if step_s > 0.0 { (motion_s / step_s).ceil() as usize } else { 0 };
    for k in 0..=samples {
        take(from_s + k as f64 * step_s);
    }
    let f = &leg.formation;
    for duration_s in [f.t1_s, f.t2_s, f.t3_s] {
        for fraction in [1.0 / 3.0, 2.0 / 3.0, 1.0] {
            let at_s = from_s + duration_s * fraction;
            for side in [-BREAK_SIDE_S, 0.0, BREAK_SIDE_S] {
                take(at_s + side);
            }
        }
    }
    for (slot, quantity) in peaks.0.iter_mut().zip(Quantity::ALL) {
        if let Some(peak) = slot.as_mut() {
            refine(peak, step_s, (from_s, to_s), |t_s| quantity.of(&reference.at(t_s), fence).unwrap_or(0.0));
        }
    }
    peaks
}

/// Golden-section search for the largest `value` within one step of `peak`'s time (inside
/// `window`); `peak` is moved only where the search finds more.
fn refine(peak: &mut Peak, step_s: f64, (from_s, to_s): (f64, f64), value: impl Fn(f64) -> f64) {
    let (mut low, mut high) = ((peak.t_s - step_s).max(from_s), (peak.t_s + step_s).min(to_s));
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..60 {
        let a = high - ratio * (high - low);
        let b = low + ratio * (high - low);
        if value(a) > value(b) {
            high = b;
        } else {
            low = a;
        }
    }
    let t_s = 0.5 * (low + high);
    let found = value(t_s);
    if found > peak.value {
        peak.value = found;
        peak.t_s = t_s;
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{UnitQuaternion, Vector3};

    use super::*;
    use crate::shaper::{plan_references, FormationSlot, FormationSpec, ShapeChange, StartPose};

    /// One vehicle travelling `distance_m` east over `t_s` (every S-curve `t_s` long).
    fn straight(distance_m: f64, t_s: f64) -> (LegSpec, VehicleReference) {
        let leg = LegSpec {
            formation: FormationSpec {
                final_position_m: Vector3::new(distance_m, 0.0, 2.0),
                final_attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0),
                t1_s: t_s,
                t2_s: t_s,
                t3_s: t_s,
            },
            shape: vec![FormationSlot {
                offset_m: Vector3::zeros(),
                attitude_in_formation: UnitQuaternion::identity(),
            }],
            shape_change: ShapeChange::Linear,
            start_s: 0.0,
            hold_s: 0.0,
        };
        let start = StartPose { position_m: Vector3::zeros(), attitude: UnitQuaternion::identity() };
        let reference = plan_references(std::slice::from_ref(&leg), &[start]).remove(0);
        (leg, reference)
    }

    #[test]
    fn the_peaks_of_an_s_curve_are_its_cruise_speed_and_its_acceleration() {
        // Travel d over T: cruise speed 1.5 d / T, acceleration 4.5 d / T², body rate 1.5 rad / T.
        let (leg, reference) = straight(12.0, 6.0);
        let fence = Geofence::Box { min_m: Vector3::new(-1.0, -1.0, 0.0), max_m: Vector3::new(11.5, 1.0, 3.0) };
        let peaks = vehicle_peaks(&reference, 7, &leg, Some(&fence));
        let distance = (12.0f64 * 12.0 + 2.0 * 2.0).sqrt();
        let speed = peaks.get(Quantity::Speed).unwrap();
        assert!((speed.value - 1.5 * distance / 6.0).abs() < 1e-9, "{speed:?}");
        let acceleration = peaks.get(Quantity::Acceleration).unwrap();
        assert!((acceleration.value - 4.5 * distance / 36.0).abs() < 1e-9, "{acceleration:?}");
        let rate = peaks.get(Quantity::AngularRate).unwrap();
        assert!((rate.value - (1.5f64 / 6.0).to_degrees()).abs() < 1e-9, "{rate:?}");
        assert_eq!(peaks.get(Quantity::Altitude).unwrap().value, 2.0);
        let outside = peaks.get(Quantity::GeofenceExcursion).unwrap();
        assert!((outside.value - 0.5).abs() < 1e-12 && outside.vehicle == 7, "{outside:?}");
        assert!(outside.t_s >= 6.0 - 1e-6, "at rest at the end: {outside:?}");
        assert_eq!(vehicle_peaks(&reference, 7, &leg, None).get(Quantity::GeofenceExcursion), None);
    }

    #[test]
    fn a_leg_of_3000_s_is_sampled_within_the_bound_and_still_exact() {
        let (leg, reference) = straight(3000.0, 3000.0);
        let peaks = vehicle_peaks(&reference, 1, &leg, None);
        let distance = (3000.0f64 * 3000.0 + 4.0).sqrt();
        assert!((peaks.get(Quantity::Speed).unwrap().value - 1.5 * distance / 3000.0).abs() < 1e-9);
        let acceleration = peaks.get(Quantity::Acceleration).unwrap().value;
        assert!((acceleration - 4.5 * distance / 3000.0f64.powi(2)).abs() < 1e-12, "{acceleration}");
    }

    #[test]
    fn the_larger_peak_of_two_vehicles_is_kept() {
        let a = LegPeaks([Some(Peak { value: 1.0, t_s: 0.0, vehicle: 1 }), None, None, None, None]);
        let b = LegPeaks([Some(Peak { value: 2.0, t_s: 1.0, vehicle: 2 }), None, None, None, None]);
        assert_eq!(a.max(b).get(Quantity::Altitude).unwrap().vehicle, 2);
        assert_eq!(b.max(a).get(Quantity::Altitude).unwrap().vehicle, 2);
        assert_eq!(LegPeaks::default().max(a), a);
    }
}
