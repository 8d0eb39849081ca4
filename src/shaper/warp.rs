//! The mission clock under the operator's pause and resume (docs/MATH.md section 4.2): mission
//! time `τ` advances at a rate `ρ(t) ∈ [0, 1]` of flight time `t`, `τ(t) = ∫ ρ`. A pause ramps
//! `ρ` from 1 to 0, a resume from 0 to 1, each by the smoothstep `h(s) = 3s² − 2s³` over its
//! ramp, so `ρ̇ = Δρ h′(s) / T` is continuous (0 at both ends) and the warped reference's
//! acceleration has no step. The warped reference is the reference at `τ` with the chain rule's
//! derivatives (`ṙ = r′ρ`, `r̈ = r″ρ² + r′ρ̇`, alike for the body rates), so every vehicle
//! passes through the same poses as unwarped, at the same mission time as every other vehicle:
//! the separation certified over mission time holds under any warp. Pure: times passed in.

use super::{Reference, VehicleReference};

/// Shortest ramp, s: below it the ramp's `ρ̇` would ask the vehicles for more than their
/// reference's own acceleration on any mission slow enough to need it.
pub const MIN_RAMP_S: f64 = 0.2;
/// Longest ramp, s: a mission whose limits leave no headroom still stops within this.
pub const MAX_RAMP_S: f64 = 10.0;
/// `max |h′(s)| = h′(½)`: the ramp's largest `|ρ̇|` is this times `|Δρ| / T`.
const SMOOTHSTEP_SLOPE_MAX: f64 = 1.5;

/// One ramp of the clock's rate from `from` to `to`, over `duration_s` from `start_s` (flight
/// time, s); `tau_start_s` is the mission time at its start.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Ramp {
    /// Flight time at the ramp's start, s.
    pub start_s: f64,
    /// Mission time at the ramp's start, s.
    pub tau_start_s: f64,
    /// The rate before the ramp.
    pub from: f64,
    /// The rate after it.
    pub to: f64,
    /// Its length, s.
    pub duration_s: f64,
}

impl Ramp {
    /// Flight time at which the ramp ends, s.
    pub fn end_s(&self) -> f64 {
        self.start_s + self.duration_s
    }

    /// Mission time gained over the whole ramp: `T (ρ₀ + Δρ/2)`.
    fn tau_gained_s(&self) -> f64 {
        self.duration_s * (self.from + 0.5 * (self.to - self.from))
    }
}

/// The clock at one flight instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockSample {
    /// Mission time `τ`, s.
    pub tau_s: f64,
    /// `ρ = dτ/dt`, in [0, 1].
    pub rho: f64,
    /// `ρ̇`, 1/s.
    pub rho_dot: f64,
}

impl ClockSample {
    /// The clock of an unwarped mission at `t_s`.
    pub fn unwarped(t_s: f64) -> ClockSample {
        ClockSample { tau_s: t_s, rho: 1.0, rho_dot: 0.0 }
    }
}

/// The mission clock: `τ = τ₀ + t − t₀` until the first ramp (`t₀ = τ₀ = 0` but for a clock
/// restarted for a new reference, [`TimeWarp::restarted_at`]); the ramps in flight-time order,
/// never overlapping (a ramp asked for during another starts where that one ends).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TimeWarp {
    ramps: Vec<Ramp>,
    /// `t₀`, s of flight time.
    origin_s: f64,
    /// `τ₀`, s of mission time.
    tau_origin_s: f64,
    /// The ramps of the clocks this one restarted (for the record only).
    past: Vec<Ramp>,
}

/// `h(s) = 3s² − 2s³`, its derivative and its integral from 0, at `s ∈ [0, 1]`.
fn smoothstep(s: f64) -> (f64, f64, f64) {
    (s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s), s * s * s * (1.0 - 0.5 * s))
}

impl TimeWarp {
    /// A clock at rate 1 whose mission time is `tau_s` at flight time `t_s`: a reference
    /// planned anew (the way back from 0, a skip to a leg from its start) flown from `t_s` on.
    pub fn restarted_at(t_s: f64, tau_s: f64) -> TimeWarp {
        TimeWarp { ramps: Vec::new(), origin_s: t_s, tau_origin_s: tau_s, past: Vec::new() }
    }

    /// [`TimeWarp::restarted_at`], keeping this clock's ramps in the record ([`TimeWarp::history`]).
    pub fn restart(&self, t_s: f64, tau_s: f64) -> TimeWarp {
        let past = self.history();
        TimeWarp { past, ..TimeWarp::restarted_at(t_s, tau_s) }
    }

    /// Every ramp flown, the restarted clocks' first, in flight-time order.
    pub fn history(&self) -> Vec<Ramp> {
        self.past.iter().chain(&self.ramps).copied().collect()
    }

    /// The clock at flight time `t_s`.
    pub fn at(&self, t_s: f64) -> ClockSample {
        let k = self.ramps.partition_point(|r| r.start_s <= t_s);
        let Some(ramp) = k.checked_sub(1).map(|k| &self.ramps[k]) else {
            return ClockSample::unwarped(self.tau_origin_s + t_s - self.origin_s);
        };
        let since_s = t_s - ramp.start_s;
        let delta = ramp.to - ramp.from;
        if since_s < ramp.duration_s {
            let s = since_s / ramp.duration_s;
            let (h, slope, integral) = smoothstep(s);
            return ClockSample {
                tau_s: ramp.tau_start_s + ramp.duration_s * (ramp.from * s + delta * integral),
                rho: ramp.from + delta * h,
                rho_dot: delta * slope / ramp.duration_s,
            };
        }
        ClockSample {
            tau_s: ramp.tau_start_s + ramp.tau_gained_s() + ramp.to * (since_s - ramp.duration_s),
            rho: ramp.to,
            rho_dot: 0.0,
        }
    }

    /// `reference` as flown at flight time `t_s`: at mission time `τ(t)`, its rates warped.
    /// Without a ramp exactly `reference.at(t_s)`, to the bit.
    pub fn reference_at(&self, reference: &VehicleReference, t_s: f64) -> Reference {
        self.flown(reference, t_s).0
    }

    /// [`TimeWarp::reference_at`] with the clock it was taken at.
    pub fn flown(&self, reference: &VehicleReference, t_s: f64) -> (Reference, ClockSample) {
        if self.ramps.is_empty() && self.origin_s == 0.0 && self.tau_origin_s == 0.0 {
            return (reference.at(t_s), ClockSample::unwarped(t_s));
        }
        let clock = self.at(t_s);
        (warp(&reference.at(clock.tau_s), &clock), clock)
    }

    /// The clock is stopped at `t_s`: its last ramp took the rate to 0 and has ended.
    pub fn stopped_at(&self, t_s: f64) -> bool {
        self.final_rate() == 0.0 && t_s >= self.settled_s()
    }

    /// The rate the clock settles at once every ramp is done.
    pub fn final_rate(&self) -> f64 {
        self.ramps.last().map_or(1.0, |r| r.to)
    }

    /// Flight time at which the last ramp ends (0 without ramps), s.
    pub fn settled_s(&self) -> f64 {
        self.ramps.last().map_or(0.0, Ramp::end_s)
    }

    /// Every ramp so far, in order.
    pub fn ramps(&self) -> &[Ramp] {
        &self.ramps
    }

    /// Ramps the rate to `to` (clamped to [0, 1]) from flight time `at_s`, or from the end of a
    /// ramp still under way then; `full_ramp_s` is the ramp from 1 to 0, a partial change takes
    /// its share. `None` when the clock is already heading for `to` (nothing to do).
    pub fn ramp_to(&mut self, at_s: f64, to: f64, full_ramp_s: f64) -> Option<Ramp> {
        let to = to.clamp(0.0, 1.0);
        let from = self.final_rate();
        if (to - from).abs() < 1e-12 || !at_s.is_finite() {
            return None;
        }
        let start_s = at_s.max(self.settled_s());
        let duration_s = full_ramp_s.clamp(MIN_RAMP_S, MAX_RAMP_S) * (to - from).abs();
        let ramp = Ramp { start_s, tau_start_s: self.at(start_s).tau_s, from, to, duration_s };
        self.ramps.push(ramp);
        Some(ramp)
    }

    /// The earliest flight time at which mission time reaches `tau_s` (`None`: never, the
    /// clock stopped before it). Exact outside ramps, to 1e-9 s inside them.
    pub fn flight_time_of(&self, tau_s: f64) -> Option<f64> {
        let mut before_t_s = self.origin_s;
        let mut before_tau_s = self.tau_origin_s;
        let mut rate = 1.0;
        for ramp in &self.ramps {
            if tau_s <= ramp.tau_start_s {
                break;
            }
            if tau_s <= ramp.tau_start_s + ramp.tau_gained_s() {
                return Some(self.bisect(ramp, tau_s));
            }
            before_t_s = ramp.end_s();
            before_tau_s = ramp.tau_start_s + ramp.tau_gained_s();
            rate = ramp.to;
        }
        if tau_s <= before_tau_s {
            return Some(before_t_s - (before_tau_s - tau_s));
        }
        (rate > 0.0).then(|| before_t_s + (tau_s - before_tau_s) / rate)
    }

    /// The flight time within `ramp` at which `τ` reaches `tau_s` (τ is nondecreasing there).
    fn bisect(&self, ramp: &Ramp, tau_s: f64) -> f64 {
        let (mut low, mut high) = (ramp.start_s, ramp.end_s());
        while high - low > 1e-9 {
            let middle = 0.5 * (low + high);
            if self.at(middle).tau_s < tau_s {
                low = middle;
            } else {
                high = middle;
            }
        }
        high
    }
}

/// `reference` (the unwarped reference at mission time `clock.tau_s`) as flown in flight time:
/// the pose unchanged, its rates by the chain rule.
pub fn warp(reference: &Reference, clock: &ClockSample) -> Reference {
    let (rho, rho_dot) = (clock.rho, clock.rho_dot);
    Reference {
        velocity_mps: reference.velocity_mps * rho,
        acceleration_mps2: reference.acceleration_mps2 * (rho * rho) + reference.velocity_mps * rho_dot,
        angular_velocity_radps: reference.angular_velocity_radps * rho,
        angular_acceleration_radps2: reference.angular_acceleration_radps2 * (rho * rho)
            + reference.angular_velocity_radps * rho_dot,
        ..*reference
    }
}

/// The reference's largest rates over a mission, which a ramp's `ρ̇` scales.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RampPeaks {
    /// m/s.
    pub speed_mps: f64,
    /// m/s².
    pub acceleration_mps2: f64,
    /// rad/s.
    pub angular_rate_radps: f64,
    /// rad/s².
    pub angular_acceleration_radps2: f64,
}

/// The full ramp (`ρ` from 1 to 0) as short as the mission allows, s, in
/// [[`MIN_RAMP_S`], [`MAX_RAMP_S`]]. Over a ramp `|r̈| ≤ |r″| + |r′| · 1.5/T` (`ρ ≤ 1`), so the
/// warped reference keeps `max_acceleration_mps2` when `T ≥ 1.5 v / (a_max − a)` with the
/// reference's peaks `v`, `a`; without that limit (or without headroom under it) the ramp adds
/// at most the reference's own peak (`T ≥ 1.5 v / a`), and the body rates likewise. Speeds and
/// body rates only fall (`ρ ≤ 1`), so the other limits hold as certified.
pub fn ramp_duration_s(peaks: &RampPeaks, max_acceleration_mps2: Option<f64>) -> f64 {
    let needed = |rate: f64, own: f64, headroom: Option<f64>| {
        if rate <= 0.0 || !rate.is_finite() {
            return 0.0;
        }
        let room = headroom.filter(|h| *h > 0.0).unwrap_or(own);
        if room > 0.0 && room.is_finite() {
            SMOOTHSTEP_SLOPE_MAX * rate / room
        } else {
            MAX_RAMP_S
        }
    };
    let headroom = max_acceleration_mps2.map(|limit| limit - peaks.acceleration_mps2);
    let translation = needed(peaks.speed_mps, peaks.acceleration_mps2, headroom);
    let rotation = needed(peaks.angular_rate_radps, peaks.angular_acceleration_radps2, None);
    translation.max(rotation).clamp(MIN_RAMP_S, MAX_RAMP_S)
}

/// What a ramp's `ρ̇` may add up to: the warped reference's acceleration and body angular
/// acceleration at most these (`None`: unbounded).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RampBounds {
    /// `|r̈|`, m/s².
    pub acceleration_mps2: Option<f64>,
    /// `|ω̇|`, rad/s².
    pub angular_acceleration_radps2: Option<f64>,
}

/// Samples of a candidate ramp at which the warped reference is held to its bounds.
const RAMP_SAMPLES: usize = 100;
/// Bisection steps of the shortest ramp (the ramp found is within 2⁻¹⁶ of the range above it).
const RAMP_BISECTIONS: usize = 16;

/// The shortest full ramp (rate 1 ↔ 0), s, in [[`MIN_RAMP_S`], [`MAX_RAMP_S`]], that takes
/// `warp`'s rate to `to` from flight time `at_s` with every vehicle's warped reference
/// (`references`) within `bounds` over the ramp, sampled; [`MAX_RAMP_S`] when none is. Unlike
/// [`ramp_duration_s`] it looks at the references where the ramp falls, not at their peaks
/// over the whole mission, so a pause while cruising is as short as the cruise allows.
pub fn shortest_ramp_s(
    references: &[VehicleReference],
    warp: &TimeWarp,
    at_s: f64,
    to: f64,
    bounds: &RampBounds,
) -> f64 {
    let within = |full_ramp_s: f64| {
        let mut trial = warp.clone();
        let Some(ramp) = trial.ramp_to(at_s, to, full_ramp_s) else { return true };
        (0..=RAMP_SAMPLES).all(|k| {
            let t_s = ramp.start_s + ramp.duration_s * k as f64 / RAMP_SAMPLES as f64;
            references.iter().all(|reference| {
                let r = trial.reference_at(reference, t_s);
                let keeps = |value: f64, bound: Option<f64>| bound.is_none_or(|b| value <= b);
                keeps(r.acceleration_mps2.norm(), bounds.acceleration_mps2)
                    && keeps(r.angular_acceleration_radps2.norm(), bounds.angular_acceleration_radps2)
            })
        })
    };
    if within(MIN_RAMP_S) {
        return MIN_RAMP_S;
    }
    if !within(MAX_RAMP_S) {
        return MAX_RAMP_S;
    }
    let (mut short_s, mut long_s) = (MIN_RAMP_S, MAX_RAMP_S);
    for _ in 0..RAMP_BISECTIONS {
        let middle_s = 0.5 * (short_s + long_s);
        if within(middle_s) {
            long_s = middle_s;
        } else {
            short_s = middle_s;
        }
    }
    long_s
}

#[cfg(test)]
mod tests {
    use nalgebra::{UnitQuaternion, Vector3};

    use super::*;

    fn paused_at(t_s: f64, ramp_s: f64) -> TimeWarp {
        let mut warp = TimeWarp::default();
        warp.ramp_to(t_s, 0.0, ramp_s).expect("a pause");
        warp
    }

    #[test]
    fn a_pause_ramp_gains_half_its_length_and_its_rate_is_smooth() {
        let warp = paused_at(4.0, 2.0);
        assert_eq!(warp.at(3.0), ClockSample::unwarped(3.0));
        assert_eq!(warp.at(4.0), ClockSample { tau_s: 4.0, rho: 1.0, rho_dot: 0.0 });
        let middle = warp.at(5.0);
        assert!((middle.rho - 0.5).abs() < 1e-15 && (middle.rho_dot + 0.75).abs() < 1e-15, "{middle:?}");
        // τ over the ramp: 4 + 2 (s − s³ + s⁴/2) at s = 1/2 is 4 + 2 · 0.40625.
        assert!((middle.tau_s - 4.8125).abs() < 1e-15, "{middle:?}");
        let end = warp.at(6.0);
        assert_eq!((end.tau_s, end.rho, end.rho_dot), (5.0, 0.0, 0.0));
        assert_eq!(warp.at(100.0).tau_s, 5.0, "stopped");
        // ρ̇ vanishes at both ends from inside the ramp too.
        assert!(warp.at(4.0 + 1e-9).rho_dot.abs() < 1e-8 && warp.at(6.0 - 1e-9).rho_dot.abs() < 1e-8);
    }

    #[test]
    fn rho_and_rho_dot_are_the_derivatives_of_tau_and_rho() {
        let mut warp = paused_at(1.0, 1.3);
        warp.ramp_to(3.0, 1.0, 1.3).unwrap();
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for k in 0..400 {
            let t = 0.5 + k as f64 * 0.01;
            let (before, at, after) = (warp.at(t - h), warp.at(t), warp.at(t + h));
            worst = worst.max(((after.tau_s - before.tau_s) / (2.0 * h) - at.rho).abs());
            worst = worst.max(((after.rho - before.rho) / (2.0 * h) - at.rho_dot).abs());
        }
        assert!(worst < 1e-6, "worst central-difference error {worst}");
    }

    #[test]
    fn a_pause_and_a_resume_delay_the_mission_by_the_time_between_them() {
        // Pause at 4 s, resume at 9 s, 1.2 s ramps: the pause ramp loses 0.6 s, the stop 3.8 s,
        // the resume ramp 0.6 s: 5 s in all, the time between the two commands.
        let mut warp = paused_at(4.0, 1.2);
        warp.ramp_to(9.0, 1.0, 1.2).unwrap();
        for t_s in [10.2, 12.0, 100.0] {
            assert!((warp.at(t_s).tau_s - (t_s - 5.0)).abs() < 1e-12, "{t_s}");
        }
        assert!((warp.flight_time_of(20.0).unwrap() - 25.0).abs() < 1e-12);
        assert_eq!(warp.flight_time_of(3.0), Some(3.0));
        let paused_tau = warp.at(7.0).tau_s;
        let reached = warp.flight_time_of(paused_tau).unwrap();
        // τ is flat to (1 − s)³ at the ramp's end: the instant is found to where τ no longer
        // tells it from 5.2 s.
        let flat = (warp.at(reached).tau_s - paused_tau).abs();
        assert!(reached <= 5.2 && reached > 5.19 && flat < 1e-12, "the earliest instant it was reached: {reached}");
        let inside = warp.flight_time_of(4.3).unwrap();
        assert!((warp.at(inside).tau_s - 4.3).abs() < 1e-8, "{inside}");
        assert_eq!(paused_at(4.0, 1.2).flight_time_of(6.0), None, "never resumed");
    }

    #[test]
    fn a_restarted_clock_counts_from_its_origin_and_ramps_as_any() {
        let mut warp = TimeWarp::restarted_at(20.0, 0.0);
        assert_eq!(warp.at(21.5), ClockSample::unwarped(1.5));
        assert_eq!(warp.flight_time_of(3.0), Some(23.0));
        warp.ramp_to(22.0, 0.0, 1.0).unwrap();
        assert_eq!(warp.at(30.0).tau_s, 2.5);
        let skipped = TimeWarp::restarted_at(20.0, 18.0);
        assert_eq!(skipped.at(21.5), ClockSample::unwarped(19.5));
        assert_eq!(skipped.flight_time_of(19.0), Some(21.0));
    }

    #[test]
    fn a_ramp_asked_for_during_another_starts_where_it_ends_and_a_repeat_is_nothing() {
        let mut warp = paused_at(4.0, 2.0);
        assert_eq!(warp.ramp_to(4.5, 0.0, 2.0), None, "already pausing");
        let resume = warp.ramp_to(5.0, 1.0, 2.0).unwrap();
        assert_eq!((resume.start_s, resume.tau_start_s, resume.duration_s), (6.0, 5.0, 2.0));
        let half = warp.ramp_to(6.5, 0.5, 2.0).unwrap();
        assert_eq!((half.start_s, half.from, half.to, half.duration_s), (8.0, 1.0, 0.5, 1.0));
        assert_eq!(warp.final_rate(), 0.5);
        assert_eq!(warp.ramp_to(f64::NAN, 0.0, 2.0), None);
        let short = TimeWarp::default().ramp_to(0.0, 0.0, 0.0).unwrap();
        assert_eq!(short.duration_s, MIN_RAMP_S);
    }

    /// A reference turning and moving along a curve in mission time.
    fn curve(tau: f64) -> Reference {
        let (w, a) = (0.7, 1.3);
        Reference {
            position_m: Vector3::new(a * (w * tau).sin(), tau * tau, 2.0),
            velocity_mps: Vector3::new(a * w * (w * tau).cos(), 2.0 * tau, 0.0),
            acceleration_mps2: Vector3::new(-a * w * w * (w * tau).sin(), 2.0, 0.0),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3 * tau * tau),
            angular_velocity_radps: Vector3::new(0.0, 0.0, 0.6 * tau),
            angular_acceleration_radps2: Vector3::new(0.0, 0.0, 0.6),
        }
    }

    #[test]
    fn the_warped_reference_is_differentiated_by_the_chain_rule() {
        let mut warp = paused_at(1.0, 1.5);
        warp.ramp_to(3.0, 1.0, 1.5).unwrap();
        let flown = |t: f64| {
            let clock = warp.at(t);
            super::warp(&curve(clock.tau_s), &clock)
        };
        let h = 1e-5;
        let mut worst: f64 = 0.0;
        for k in 0..300 {
            let t = 0.5 + k as f64 * 0.013;
            let (b, r, a) = (flown(t - h), flown(t), flown(t + h));
            worst = worst.max(((a.position_m - b.position_m) / (2.0 * h) - r.velocity_mps).norm());
            worst = worst.max(((a.velocity_mps - b.velocity_mps) / (2.0 * h) - r.acceleration_mps2).norm());
            let yaw = |q: &UnitQuaternion<f64>| q.euler_angles().2;
            worst = worst.max(((yaw(&a.attitude) - yaw(&b.attitude)) / (2.0 * h) - r.angular_velocity_radps.z).abs());
            let dw = (a.angular_velocity_radps - b.angular_velocity_radps) / (2.0 * h);
            worst = worst.max((dw - r.angular_acceleration_radps2).norm());
        }
        assert!(worst < 1e-6, "worst central-difference error {worst}");
        // Stopped: the pose of mission time 2.5 s, at rest.
        let stopped = flown(2.7);
        assert!(stopped.velocity_mps.norm() == 0.0 && stopped.acceleration_mps2.norm() == 0.0);
        assert_eq!(stopped.position_m, curve(warp.at(2.7).tau_s).position_m);
    }

    #[test]
    fn the_shortest_ramp_keeps_the_bound_where_it_falls_and_no_shorter_one_does() {
        // One vehicle cruising east at 3 m/s (an S-curve of 30 m over 15 s: cruise 5–10 s).
        let leg = crate::shaper::LegSpec {
            formation: crate::shaper::FormationSpec {
                final_position_m: Vector3::new(30.0, 0.0, 0.0),
                final_attitude: UnitQuaternion::identity(),
                t1_s: 15.0,
                t2_s: 15.0,
                t3_s: 15.0,
            },
            shape: vec![crate::shaper::FormationSlot {
                offset_m: Vector3::zeros(),
                attitude_in_formation: UnitQuaternion::identity(),
            }],
            shape_change: crate::shaper::ShapeChange::Linear,
            start_s: 0.0,
            hold_s: 0.0,
        };
        let start = crate::shaper::StartPose { position_m: Vector3::zeros(), attitude: UnitQuaternion::identity() };
        let references = crate::shaper::plan_references(&[leg], &[start]);
        let bounds = RampBounds { acceleration_mps2: Some(1.0), angular_acceleration_radps2: None };
        let at_s = 6.0;
        let ramp_s = shortest_ramp_s(&references, &TimeWarp::default(), at_s, 0.0, &bounds);
        // At cruise the ramp's own term dominates, 3 m/s · 1.5 / T ≤ 1 m/s²: about 4.5 s.
        assert!((ramp_s - 4.5).abs() < 0.05, "{ramp_s}");
        let peak = |full_s: f64| {
            let mut warp = TimeWarp::default();
            let ramp = warp.ramp_to(at_s, 0.0, full_s).unwrap();
            (0..=1000)
                .map(|k| warp.reference_at(&references[0], ramp.start_s + ramp.duration_s * f64::from(k) / 1000.0))
                .map(|r| r.acceleration_mps2.norm())
                .fold(0.0, f64::max)
        };
        assert!(peak(ramp_s) <= 1.0 + 1e-3, "{}", peak(ramp_s));
        assert!(peak(0.95 * ramp_s) > 1.0, "a shorter ramp breaks the bound: {}", peak(0.95 * ramp_s));
        // At rest every ramp keeps it: the shortest.
        let rest = shortest_ramp_s(&references, &TimeWarp::default(), 20.0, 0.0, &bounds);
        assert_eq!(rest, MIN_RAMP_S);
    }

    #[test]
    fn the_ramp_is_as_short_as_the_acceleration_limit_allows() {
        // An S-curve of 20 m over 10 s: peak speed 3 m/s, acceleration 0.9 m/s².
        let peaks = RampPeaks { speed_mps: 3.0, acceleration_mps2: 0.9, ..RampPeaks::default() };
        // 2 m/s² leaves 1.1 m/s² for the ramp: 1.5 · 3 / 1.1.
        assert!((ramp_duration_s(&peaks, Some(2.0)) - 4.5 / 1.1).abs() < 1e-12);
        // Without a limit the ramp adds at most the reference's own 0.9 m/s².
        assert!((ramp_duration_s(&peaks, None) - 5.0).abs() < 1e-12);
        assert_eq!(ramp_duration_s(&peaks, Some(0.9)), 5.0, "no headroom: the reference's own peak");
        assert_eq!(ramp_duration_s(&RampPeaks::default(), Some(2.0)), MIN_RAMP_S, "a mission at rest");
        let spinning = RampPeaks { angular_rate_radps: 1.0, angular_acceleration_radps2: 0.05, ..peaks };
        assert_eq!(ramp_duration_s(&spinning, Some(2.0)), MAX_RAMP_S);
        // Over the ramp the warped acceleration stays within the limit (the worst case: the
        // peaks at once, at the ramp's steepest instant).
        let t = ramp_duration_s(&peaks, Some(2.0));
        assert!(0.9 + 3.0 * 1.5 / t <= 2.0 + 1e-12);
    }
}
