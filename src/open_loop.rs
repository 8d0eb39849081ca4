//! How far a vehicle travels while its autopilot flies the last setpoint on, open loop, after
//! the companion's stream stops: PX4 keeps the last attitude and `thrust_body` until
//! `COM_OF_LOSS_T` and only then enters its failsafe (docs/PX4.md, "A paused stream").
//!
//! The last tick before a pause is not known in advance, so the bound is taken over every
//! instant of the mission's references. At a cut at `t` the vehicle moves on at the
//! reference's velocity `v(t)` plus its tracking error, and the held attitude and thrust keep
//! the acceleration the setpoint asked for, the reference's `a(t)` plus the law's correction:
//! the model is `d(t, T) = μ |v(t)| T + ½ κ |a(t)| T²`, with `μ` = [`VELOCITY_MARGIN`] and
//! `κ` = [`ACCELERATION_MARGIN`] covering the errors. `tests/px4_stream_cut.rs` measures the real drift through the SITL's PX4
//! firmware at every tick of a climb against this bound.
//!
//! Pure: references in, figures out.

use crate::mission::Mission;
use crate::shaper::{expected_starts, VehicleReference};

/// Factor on the reference's acceleration in the open-loop model: the held thrust carries the
/// reference's acceleration and the law's correction of the tracking error, which peaks where
/// the reference accelerates hardest. 2 covers the worst of 5400 cuts of `config/short.toml`'s
/// climb through the SITL's PX4 firmware (`tests/px4_stream_cut.rs`).
pub const ACCELERATION_MARGIN: f64 = 2.0;

/// Factor on the reference's speed: a vehicle cut at the speed peak of that climb moves 1.4 %
/// faster than its reference (its tracking error and the rotors' lag); 5 % covers it.
pub const VELOCITY_MARGIN: f64 = 1.05;

/// PX4's increment of `COM_OF_LOSS_T` (commander_params.c), s: the hold advised is rounded down
/// to it.
pub const LOSS_TIMEOUT_INCREMENT_S: f64 = 0.01;

/// Where the references are sampled for the worst cut, s: 5 ms resolves an S-curve of a second
/// or more to well under a millimetre of drift.
const SAMPLE_STEP_S: f64 = 0.005;

/// The worst open-loop drift over a mission, for one hold time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpenLoopDrift {
    /// The model's distance from the cut point after the hold, m.
    pub drift_m: f64,
    /// The vehicle whose cut drifts farthest.
    pub vehicle: u8,
    /// Mission time of that cut, s.
    pub t_s: f64,
    /// That vehicle's reference speed at the cut, m/s.
    pub speed_mps: f64,
}

/// One instant of one vehicle's reference, as the drift model reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Cut {
    vehicle: u8,
    t_s: f64,
    speed_mps: f64,
    acceleration_mps2: f64,
}

impl Cut {
    /// The drift model at this cut: μ times the reference's speed and κ times its acceleration,
    /// held for `hold_s`.
    fn drift_m(&self, hold_s: f64) -> f64 {
        VELOCITY_MARGIN * self.speed_mps * hold_s + 0.5 * ACCELERATION_MARGIN * self.acceleration_mps2 * hold_s * hold_s
    }
}

/// The speed and acceleration of every vehicle's reference at every [`SAMPLE_STEP_S`] of a
/// mission, evaluated once: each hold asked about is then arithmetic on them.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceMotion {
    cuts: Vec<Cut>,
}

impl ReferenceMotion {
    /// `references` (of vehicles `ids`) over `[0, end_s]`.
    pub fn sample(references: &[VehicleReference], ids: &[u8], end_s: f64) -> ReferenceMotion {
        let steps = (end_s.max(0.0) / SAMPLE_STEP_S).ceil() as usize;
        let cuts = references
            .iter()
            .zip(ids)
            .flat_map(|(reference, &vehicle)| {
                (0..=steps).map(move |k| {
                    let t_s = (k as f64 * SAMPLE_STEP_S).min(end_s);
                    let r = reference.at(t_s);
                    Cut {
                        vehicle,
                        t_s,
                        speed_mps: r.velocity_mps.norm(),
                        acceleration_mps2: r.acceleration_mps2.norm(),
                    }
                })
            })
            .collect();
        ReferenceMotion { cuts }
    }

    /// The mission's references from its own start poses (the measured ones differ by at most
    /// the start-pose tolerance), to the end of its longest S-curve (at rest after it).
    pub fn of_mission(mission: &Mission) -> ReferenceMotion {
        let starts = expected_starts(&mission.vehicles);
        let references = mission.references(&starts);
        let ids: Vec<u8> = mission.vehicles.iter().map(|v| v.id).collect();
        ReferenceMotion::sample(&references, &ids, mission.reference_end_s())
    }

    /// The worst drift over every vehicle and instant for a hold of `hold_s`; `None` without
    /// vehicles.
    pub fn worst_drift(&self, hold_s: f64) -> Option<OpenLoopDrift> {
        let mut worst: Option<OpenLoopDrift> = None;
        for cut in &self.cuts {
            let drift_m = cut.drift_m(hold_s);
            if worst.is_none_or(|w| drift_m > w.drift_m) {
                worst = Some(OpenLoopDrift { drift_m, vehicle: cut.vehicle, t_s: cut.t_s, speed_mps: cut.speed_mps });
            }
        }
        worst
    }

    /// The longest hold, s (rounded down to [`LOSS_TIMEOUT_INCREMENT_S`]), whose worst drift
    /// stays within `bound_m`; `max_s` when even that one does. The drift grows with the hold
    /// at every cut, so the worst does too, and a bisection finds it.
    pub fn longest_hold_within(&self, bound_m: f64, max_s: f64) -> f64 {
        let within = |hold_s: f64| self.worst_drift(hold_s).is_none_or(|w| w.drift_m <= bound_m);
        if within(max_s) {
            return max_s;
        }
        let (mut low, mut high) = (0.0, max_s);
        while high - low > 1e-4 {
            let mid = 0.5 * (low + high);
            if within(mid) {
                low = mid;
            } else {
                high = mid;
            }
        }
        (low / LOSS_TIMEOUT_INCREMENT_S).floor() * LOSS_TIMEOUT_INCREMENT_S
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn short_mission() -> Mission {
        Mission::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/short.toml")).unwrap()
    }

    fn short() -> (Vec<VehicleReference>, Vec<u8>, f64) {
        let mission = short_mission();
        let starts = expected_starts(&mission.vehicles);
        let references = mission.references(&starts);
        let ids = mission.vehicles.iter().map(|v| v.id).collect();
        let end_s = mission.reference_end_s();
        (references, ids, end_s)
    }

    #[test]
    fn a_vehicle_at_rest_does_not_drift_and_one_at_speed_drifts_speed_times_hold_at_least() {
        let (references, ids, end_s) = short();
        let motion = ReferenceMotion::sample(&references, &ids, end_s);
        let none = motion.worst_drift(0.0).unwrap();
        assert_eq!(none.drift_m, 0.0);
        let worst = motion.worst_drift(0.1).unwrap();
        // At the speed peak the acceleration is zero: the drift there is μ × speed × hold.
        assert!(worst.drift_m >= VELOCITY_MARGIN * worst.speed_mps * 0.1 - 1e-12, "{worst:?}");
        let peak_speed = references
            .iter()
            .flat_map(|r| (0..=3000).map(move |k| r.at(k as f64 * 1e-3).velocity_mps.norm()))
            .fold(0.0, f64::max);
        assert!(worst.drift_m >= VELOCITY_MARGIN * peak_speed * 0.1 - 1e-6, "{} < {}", worst.drift_m, peak_speed);
    }

    #[test]
    fn the_longest_hold_within_a_bound_is_the_bisection_of_a_growing_drift() {
        let motion = ReferenceMotion::of_mission(&short_mission());
        let hold_s = motion.longest_hold_within(0.3, 60.0);
        let at = |h: f64| motion.worst_drift(h).unwrap().drift_m;
        assert!(at(hold_s) <= 0.3, "{} m at {hold_s} s", at(hold_s));
        let next = hold_s + LOSS_TIMEOUT_INCREMENT_S;
        assert!(at(next) > 0.3, "{} m at {next} s", at(next));
        // A bound no mission reaches returns the ceiling.
        assert_eq!(motion.longest_hold_within(1e6, 60.0), 60.0);
    }
}
