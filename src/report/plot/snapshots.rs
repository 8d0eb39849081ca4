//! When the formation figure draws the shape: the instants of its snapshots, each with the
//! sample it shows and the leg whose pairs it joins. Choosing them is apart from drawing so
//! it can be tested on numbers.

use super::super::run::legs::leg_at;
use super::super::run::Run;

/// At most this many snapshots at regular times, so a tiny t2 does not bury the paths.
const MAX_SNAPSHOTS: usize = 12;

/// One drawn shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Snapshot {
    /// Flight time written beside it (the time axis of the other figures), s.
    pub(crate) t_s: f64,
    /// Its sample on the run's time base.
    pub(crate) sample: usize,
    /// The leg whose pairs are drawn (for a leg's end, that leg, not the next).
    pub(crate) leg: usize,
    /// Whether it is a leg's end.
    pub(crate) leg_end: bool,
}

/// Times at which the formation shape is drawn: 0, t2, 2·t2, ... up to the end (at most
/// [`MAX_SNAPSHOTS`] of them).
pub(crate) fn snapshot_times(t2_s: f64, t_end_s: f64) -> Vec<f64> {
    let mut times = vec![0.0];
    if t2_s.is_nan() || t2_s <= 0.0 || !t_end_s.is_finite() {
        return times;
    }
    let step_s = t2_s.max(t_end_s / MAX_SNAPSHOTS as f64);
    let mut k = 1.0;
    // Strictly before the end, as the paper's 0, 3, 6, 9 s of a 12 s run: at the end the
    // vehicles are at rest and a last shape would sit on the previous one.
    while k * step_s < t_end_s - 1e-9 && times.len() < MAX_SNAPSHOTS {
        times.push(k * step_s);
        k += 1.0;
    }
    times
}

/// The candidate instants (flight time), in time order: [`snapshot_times`] of the first leg's
/// t2 and, for a run of several legs, each leg's end (index of the leg) that the trace reached
/// (within one sample interval of its last row: the last leg ends at the duration, a sample
/// after the last row), at the flight time the mission clock reached it; a leg end replaces a
/// regular time at the same instant.
fn candidates(run: &Run, t_end_s: f64) -> Vec<(f64, Option<usize>)> {
    let mut times: Vec<(f64, Option<usize>)> =
        snapshot_times(run.summary.t2_s, t_end_s).into_iter().map(|t| (t, None)).collect();
    if run.legs.len() > 1 {
        let interval_s = match (run.t_s.first(), run.t_s.len()) {
            (Some(&first), n) if n > 1 => (t_end_s - first) / (n - 1) as f64,
            _ => 0.0,
        };
        for (k, leg) in run.legs.iter().enumerate() {
            let t = run.clock.flight_time_s(leg.t_end_s);
            if t.is_finite() && leg.t_end_s > leg.t_start_s && t <= t_end_s + interval_s + 1e-9 {
                times.retain(|&(other, _)| (other - t).abs() > 1e-9);
                times.push((t, Some(k)));
            }
        }
        times.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    times
}

/// The shapes to draw. A snapshot where no vehicle has moved by a radius (`radius_m`, else
/// 0.25 m) since the last one drawn (the formation at rest) would only overdraw it, and is
/// left out; a leg's end that finds the formation at rest takes the place of the regular
/// snapshot it would overdraw (not of the first, nor of another leg's end), so every leg's
/// final shape is drawn with its end time.
pub(crate) fn shape_snapshots(run: &Run, radius_m: Option<f64>) -> Vec<Snapshot> {
    let Some(&t_end_s) = run.t_s.last() else {
        return Vec::new();
    };
    let moved_enough_m = radius_m.unwrap_or(0.25).max(0.05);
    let moved = |i: usize, j: usize| {
        run.positions_m.iter().any(|p| {
            let d2: f64 = (0..3).map(|a| (p[a][i] - p[a][j]).powi(2)).sum();
            d2.sqrt() >= moved_enough_m
        })
    };
    let mut snapshots: Vec<Snapshot> = Vec::new();
    for (t_s, leg_end) in candidates(run, t_end_s) {
        let sample = run.t_s.partition_point(|&t| t < t_s - 1e-9).min(run.t_s.len() - 1);
        // The leg of the sample's mission time.
        let leg = leg_end.unwrap_or_else(|| leg_at(&run.legs, run.clock.tau_s().get(sample).copied().unwrap_or(t_s)));
        let snapshot = Snapshot { t_s, sample, leg, leg_end: leg_end.is_some() };
        let count = snapshots.len();
        match snapshots.last_mut() {
            None => snapshots.push(snapshot),
            Some(last) if moved(sample, last.sample) => snapshots.push(snapshot),
            Some(last) if snapshot.leg_end && !last.leg_end && count > 1 => *last = snapshot,
            Some(_) => {}
        }
    }
    snapshots
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::run::tests::two_leg_run;

    #[test]
    fn regular_times_stop_before_the_end() {
        assert_eq!(snapshot_times(3.0, 12.0), vec![0.0, 3.0, 6.0, 9.0]);
        assert_eq!(snapshot_times(0.1, 12.0).len(), MAX_SNAPSHOTS);
        assert_eq!(snapshot_times(f64::NAN, 12.0), vec![0.0]);
    }

    #[test]
    fn every_leg_end_is_drawn_with_its_own_pairs() {
        // 0 and t2 = 3 s, then the legs' ends at 4.5 s and 6 s (past the last row, 5.995 s);
        // the formation flies on (t1 = 9 s), so none overdraws another.
        let run = two_leg_run();
        let snapshots = shape_snapshots(&run, Some(0.5));
        let times: Vec<(f64, usize, bool)> = snapshots.iter().map(|s| (s.t_s, s.leg, s.leg_end)).collect();
        assert_eq!(times, vec![(0.0, 0, false), (3.0, 0, false), (4.5, 0, true), (6.0, 1, true)]);
        assert_eq!(snapshots[3].sample, run.t_s.len() - 1);
    }
}
