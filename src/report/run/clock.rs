//! The mission clock of a run as the report reads it from the trace: a flight's rows carry
//! their mission time `τ` (`tau_s`) and the clock's rate `ρ` (`clock_rate`) beside their
//! flight time `t_s` (docs/MATH.md section 4.2, `shaper::warp::TimeWarp`). The figures' time
//! axis is flight time; `summary.json`'s leg times are mission time, so they are converted
//! here, and the intervals where the operator's pause held the clock back (`ρ < 1`) are found
//! here. A trace without the columns (a `simulate` run, an older flight) has `τ = t`, `ρ = 1`.

use super::super::trace::Trace;

/// The mission clock on a run's time base (the first vehicle's rows: every vehicle flies on
/// the one clock).
#[derive(Debug, Clone, Default)]
pub(crate) struct MissionClock {
    /// Flight time of each sample, s.
    t_s: Vec<f64>,
    /// The mission time reached by each sample, s: the largest `τ` so far, which is `τ`
    /// itself (`ρ ≥ 0`) but after a clock restarted at 0 for the way back
    /// (`TimeWarp::restarted_at`), where the legs flown stay reached.
    tau_s: Vec<f64>,
    /// Whether some sample's `τ` differs from its `t`; if not, every conversion is the
    /// identity, to the bit.
    warped: bool,
    /// Flight-time intervals `[from, to]` of the samples with `ρ < 1`, s.
    paused_s: Vec<[f64; 2]>,
}

impl MissionClock {
    /// The clock of `trace` on its first vehicle's time base `t_s`.
    pub(crate) fn new(trace: &Trace, t_s: &[f64]) -> Self {
        let Some(first) = trace.vehicles.first() else {
            return Self::default();
        };
        Self::from_samples(t_s.to_vec(), first.mission_time_s(), &first.clock_rate())
    }

    /// The clock of samples at flight times `t_s` with mission times `tau_s` and rates `rho`
    /// (as long as `t_s`).
    pub(crate) fn from_samples(t_s: Vec<f64>, tau_s: Vec<f64>, rho: &[f64]) -> Self {
        let warped = t_s != tau_s;
        let paused_s = paused_intervals(&t_s, rho);
        let mut reached_s = f64::NEG_INFINITY;
        let tau_s = tau_s
            .into_iter()
            .map(|tau| {
                reached_s = reached_s.max(tau);
                reached_s
            })
            .collect();
        Self { t_s, tau_s, warped, paused_s }
    }

    /// Mission time reached at each sample of the time base, s (non-decreasing).
    pub(crate) fn tau_s(&self) -> &[f64] {
        &self.tau_s
    }

    /// Flight-time intervals `[from, to]`, s, over which the clock ran slow or stood: from
    /// the first sample with `ρ < 1` to the first after it with `ρ` back at 1 (the last
    /// sample when the run ended paused). Empty for a run never paused.
    pub(crate) fn paused_s(&self) -> &[[f64; 2]] {
        &self.paused_s
    }

    /// The flight time at which the mission clock reached `tau_s`, s: interpolated between
    /// the last sample before it and the first sample at or after it (so, within one sample
    /// interval, the first sample whose `τ ≥ tau_s`); before the first sample or after the
    /// last, at rate 1 from it. `tau_s` itself for a clock never warped.
    pub(crate) fn flight_time_s(&self, tau_s: f64) -> f64 {
        let n = self.tau_s.len();
        if !self.warped || n == 0 || !tau_s.is_finite() {
            return tau_s;
        }
        let k = self.tau_s.partition_point(|&tau| tau < tau_s);
        if k == 0 {
            return self.t_s[0] - (self.tau_s[0] - tau_s);
        }
        if k == n {
            return self.t_s[n - 1] + (tau_s - self.tau_s[n - 1]);
        }
        let (tau0, tau1) = (self.tau_s[k - 1], self.tau_s[k]);
        let (t0, t1) = (self.t_s[k - 1], self.t_s[k]);
        if tau1 > tau0 {
            t0 + (tau_s - tau0) / (tau1 - tau0) * (t1 - t0)
        } else {
            t1
        }
    }
}

/// The flight-time intervals of the samples at `t_s` whose rate `rho` is below 1 (a NaN rate
/// counts as 1: not recorded); see [`MissionClock::paused_s`].
fn paused_intervals(t_s: &[f64], rho: &[f64]) -> Vec<[f64; 2]> {
    let mut intervals = Vec::new();
    let mut from: Option<f64> = None;
    for (&t, &rate) in t_s.iter().zip(rho) {
        match (from, rate < 1.0) {
            (None, true) => from = Some(t),
            (Some(start), false) => {
                intervals.push([start, t]);
                from = None;
            }
            _ => {}
        }
    }
    if let (Some(start), Some(&last)) = (from, t_s.last()) {
        intervals.push([start, last]);
    }
    intervals
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 10 Hz samples over 10 s of a clock that ramps 1 → 0 over [2, 3] s, stands until 5 s,
    /// ramps back over [5, 6] s: `τ` gains 0.5 s on each ramp.
    fn paused_clock() -> MissionClock {
        let t_s: Vec<f64> = (0..=100).map(|k| f64::from(k) / 10.0).collect();
        let rho: Vec<f64> = t_s
            .iter()
            .map(|&t| match t {
                t if t <= 2.0 => 1.0,
                t if t < 3.0 => 1.0 - (t - 2.0),
                t if t <= 5.0 => 0.0,
                t if t < 6.0 => t - 5.0,
                _ => 1.0,
            })
            .collect();
        let tau_s: Vec<f64> = t_s
            .iter()
            .map(|&t| match t {
                t if t <= 2.0 => t,
                t if t < 3.0 => 2.0 + (t - 2.0) - 0.5 * (t - 2.0) * (t - 2.0),
                t if t <= 5.0 => 2.5,
                t if t < 6.0 => 2.5 + 0.5 * (t - 5.0) * (t - 5.0),
                t => t - 3.0,
            })
            .collect();
        MissionClock::from_samples(t_s, tau_s, &rho)
    }

    #[test]
    fn the_paused_interval_runs_from_the_first_slow_sample_to_the_rate_back_at_one() {
        let clock = paused_clock();
        assert_eq!(clock.paused_s().len(), 1);
        let [from, to] = clock.paused_s()[0];
        assert!((from - 2.1).abs() < 1e-9 && (to - 6.0).abs() < 1e-9, "{from}..{to}");
    }

    #[test]
    fn mission_times_map_to_the_flight_time_the_clock_reached_them() {
        let clock = paused_clock();
        // Before the pause τ = t.
        assert!((clock.flight_time_s(1.25) - 1.25).abs() < 1e-12);
        // τ = 2.5 s is reached at the end of the first ramp, 3 s, within a sample.
        assert!((clock.flight_time_s(2.5) - 3.0).abs() <= 0.1, "{}", clock.flight_time_s(2.5));
        // After the resume τ = t − 3 s.
        assert!((clock.flight_time_s(4.0) - 7.0).abs() < 1e-9);
        // Past the trace's end, at rate 1.
        assert!((clock.flight_time_s(8.0) - 11.0).abs() < 1e-9);
    }

    #[test]
    fn a_clock_never_warped_is_the_identity_and_never_paused() {
        let t_s: Vec<f64> = (0..50).map(|k| f64::from(k) * 0.02).collect();
        let clock = MissionClock::from_samples(t_s.clone(), t_s, &[1.0; 50]);
        assert!(clock.paused_s().is_empty());
        for tau in [0.0, 0.333, 2.0, 7.5] {
            assert_eq!(clock.flight_time_s(tau), tau);
        }
    }

    #[test]
    fn a_clock_restarted_for_the_way_back_keeps_the_mission_time_reached() {
        let t_s = vec![0.0, 1.0, 2.0, 3.0, 4.0];
        let clock = MissionClock::from_samples(t_s, vec![0.0, 1.0, 2.0, 0.0, 1.0], &[1.0; 5]);
        assert_eq!(clock.tau_s(), [0.0, 1.0, 2.0, 2.0, 2.0]);
        assert_eq!(clock.flight_time_s(1.5), 1.5, "the first time the clock reached it");
    }

    #[test]
    fn a_run_that_ends_paused_is_paused_to_its_last_sample() {
        let t_s = vec![0.0, 1.0, 2.0, 3.0];
        let clock = MissionClock::from_samples(t_s, vec![0.0, 1.0, 1.5, 1.5], &[1.0, 1.0, 0.0, f64::NAN]);
        assert_eq!(clock.paused_s(), [[2.0, 3.0]]);
        let clock = MissionClock::from_samples(vec![0.0, 1.0, 2.0], vec![0.0, 0.5, 1.0], &[0.5, 0.5, 0.5]);
        assert_eq!(clock.paused_s(), [[0.0, 2.0]]);
    }
}
