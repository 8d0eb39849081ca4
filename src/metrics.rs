//! Run metrics accumulated online, one sample of all vehicles per step, so neither
//! `simulate` nor `fly` keeps the trace in memory: the shape error of each leg from its `t2`
//! to the next leg's start ([`LegWindow`], with that leg's own pair distances) and over all
//! the legs' windows together, per-vehicle position and attitude tracking errors, closest
//! approach, and the total variation of the commands (how much they chatter).

use formation_physics::attitude::rotation_angle;
use formation_physics::plant::RigidBodyState;
use nalgebra::Vector3;

use crate::guidance::Command;
use crate::mission::Mission;
use crate::shaper::Reference;

/// The pairs whose distances define the shape, with the desired distances.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapePair {
    /// Indices into the vehicle list.
    pub indices: (usize, usize),
    /// `‖ř_i/f − ř_j/f‖`.
    pub desired_distance_m: f64,
}

/// All pairs of a formation, from the desired offsets in the formation frame.
pub fn shape_pairs(offsets_m: &[Vector3<f64>]) -> Vec<ShapePair> {
    let mut pairs = Vec::new();
    for i in 0..offsets_m.len() {
        for j in i + 1..offsets_m.len() {
            pairs.push(ShapePair { indices: (i, j), desired_distance_m: (offsets_m[i] - offsets_m[j]).norm() });
        }
    }
    pairs
}

#[derive(Debug, Clone, Default)]
struct VehicleAccumulator {
    position_error_sq_sum: f64,
    position_error_max_m: f64,
    attitude_error_sq_sum: f64,
    attitude_error_max_deg: f64,
    samples: u64,
    position_command_variation_m: f64,
    attitude_command_variation: f64,
    last_command: Option<Command>,
}

/// Where one leg's shape is measured, and against which distances.
#[derive(Debug, Clone, PartialEq)]
pub struct LegWindow {
    /// Mission time the leg starts, s.
    pub start_s: f64,
    /// Mission time the next leg starts, s; for the last leg the run's planned end (its
    /// samples count up to the run's last, whenever that is). Infinite: no planned end.
    pub end_s: f64,
    /// Mission time from which the leg's shape is measured, s (its start plus its `t2`).
    pub shape_from_s: f64,
    /// The leg's pairs, with the distances of the leg's own shape.
    pub pairs: Vec<ShapePair>,
}

/// The shape windows of `mission`'s legs for a run of `duration_s`: each to the next leg's
/// start, the last to `duration_s`, none past `duration_s`.
pub fn leg_windows(mission: &Mission, duration_s: f64) -> Vec<LegWindow> {
    mission
        .legs
        .iter()
        .enumerate()
        .map(|(k, leg)| LegWindow {
            start_s: leg.start_s,
            // A run shorter than the legs ends the leg it stops in, and the later ones at their start.
            end_s: mission.leg_end_s(k, duration_s).min(duration_s).max(leg.start_s),
            shape_from_s: leg.shape_from_s(),
            pairs: shape_pairs(&leg.shape.iter().map(|slot| slot.offset_m).collect::<Vec<_>>()),
        })
        .collect()
}

/// Largest and summed squared shape error over a window, all pairs.
#[derive(Debug, Clone, Copy, Default)]
struct ShapeError {
    max_m: f64,
    sq_sum: f64,
    samples: u64,
}

impl ShapeError {
    /// Adds the error of every pair at one instant of a leg's window, to the run's figure and
    /// to the leg's, term by term in pair order (so the run's figure of a one-leg mission is
    /// the sum it always was).
    fn add(run: &mut ShapeError, leg: &mut ShapeError, pairs: &[ShapePair], positions_m: &[Vector3<f64>]) {
        for pair in pairs {
            let (i, j) = pair.indices;
            let error = ((positions_m[i] - positions_m[j]).norm() - pair.desired_distance_m).abs();
            for shape in [&mut *run, &mut *leg] {
                shape.max_m = shape.max_m.max(error);
                shape.sq_sum += error * error;
                shape.samples += 1;
            }
        }
    }

    fn rms_m(&self) -> f64 {
        if self.samples == 0 {
            0.0
        } else {
            (self.sq_sum / self.samples as f64).sqrt()
        }
    }

    /// `(max, rms)`, `None` for a window without a sample.
    fn figures(&self) -> Option<(f64, f64)> {
        (self.samples > 0).then(|| (self.max_m, self.rms_m()))
    }
}

/// One leg's window and what was measured in it.
#[derive(Debug, Clone)]
struct LegAccumulator {
    window: LegWindow,
    shape: ShapeError,
    true_shape: ShapeError,
}

/// One leg's figures at the end of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct LegMetrics {
    /// Mission time the leg starts, s.
    pub start_s: f64,
    /// Mission time it ended, s: the next leg's start, or the run's planned end, clipped to
    /// the samples' span (the last one plus one sample interval) when the run stopped first;
    /// a leg never reached ends where it starts. With no sample at all, the planned end.
    pub end_s: f64,
    /// Mission time from which its shape is measured, s.
    pub shape_from_s: f64,
    /// Its pairs, with its shape's distances.
    pub pairs: Vec<ShapePair>,
    /// Largest pair error over `[shape_from_s, end_s)`, m; `None` when no sample fell there.
    pub shape_error_max_m: Option<f64>,
    /// RMS of the same, m.
    pub shape_error_rms_m: Option<f64>,
    /// The same of the true positions, m; `None` without a truth or a sample.
    pub true_shape_error_max_m: Option<f64>,
    /// RMS of the same, m.
    pub true_shape_error_rms_m: Option<f64>,
}

/// Accumulates the metrics of a run.
#[derive(Debug, Clone)]
pub struct MetricsAccumulator {
    /// At least one, in mission order.
    legs: Vec<LegAccumulator>,
    vehicles: Vec<VehicleAccumulator>,
    /// Over every leg's window, each with its pairs.
    shape: ShapeError,
    /// The same of the true positions ([`MetricsAccumulator::record_true_formation`]).
    true_shape: ShapeError,
    /// A true position was recorded.
    truth_recorded: bool,
    closest: Option<(f64, (usize, usize), f64)>,
    first_t_s: Option<f64>,
    last_t_s: f64,
    /// The formation sample before the last one, s.
    previous_t_s: Option<f64>,
}

/// Final metrics of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunMetrics {
    /// Largest `|‖r_i − r_j‖ − ‖ř_i − ř_j‖|` over every leg's window (`t ≥ t2` for one leg),
    /// each with its pairs.
    pub shape_error_max_m: f64,
    /// RMS of the same over all pairs and samples.
    pub shape_error_rms_m: f64,
    /// Whether any instant of a leg's window was recorded: a run stopped before `t2` has no
    /// shape error at all (its `shape_error_*` are 0 here, `None` in the summary).
    pub shape_sampled: bool,
    /// Per leg, in mission order.
    pub legs: Vec<LegMetrics>,
    /// The shape error's largest value from the true positions (a simulated world where the
    /// companion sees estimates), same definition; `None` when no truth was recorded.
    pub true_shape_error_max_m: Option<f64>,
    /// RMS of the same; `None` when no truth was recorded.
    pub true_shape_error_rms_m: Option<f64>,
    /// Per vehicle RMS of `‖r̂ − r‖`.
    pub position_error_rms_m: Vec<f64>,
    /// Per vehicle max of `‖r̂ − r‖`.
    pub position_error_max_m: Vec<f64>,
    /// Per vehicle RMS of the rotation angle of `q̂⁻¹ q`.
    pub attitude_error_rms_deg: Vec<f64>,
    /// Per vehicle max of the same.
    pub attitude_error_max_deg: Vec<f64>,
    /// Closest approach: distance, pair (indices), time.
    pub min_separation: Option<(f64, (usize, usize), f64)>,
    /// Per vehicle `Σ‖Δr̄‖ / duration`.
    pub position_command_variation_mps: Vec<f64>,
    /// Per vehicle `Σ‖Δp̄‖ / duration`.
    pub attitude_command_variation_per_s: Vec<f64>,
}

impl MetricsAccumulator {
    /// For `vehicle_count` vehicles flying one leg from 0 with the shape `pairs`, measured
    /// from `t2_s` to the run's end.
    pub fn new(vehicle_count: usize, pairs: Vec<ShapePair>, t2_s: f64) -> Self {
        let window = LegWindow { start_s: 0.0, end_s: f64::INFINITY, shape_from_s: t2_s, pairs };
        Self::with_legs(vehicle_count, vec![window])
    }

    /// For `vehicle_count` vehicles flying the legs `windows` (mission order; an empty list is
    /// one leg without pairs).
    pub fn with_legs(vehicle_count: usize, windows: Vec<LegWindow>) -> Self {
        let mut windows = windows;
        if windows.is_empty() {
            windows.push(LegWindow { start_s: 0.0, end_s: f64::INFINITY, shape_from_s: 0.0, pairs: Vec::new() });
        }
        let legs = windows
            .into_iter()
            .map(|window| LegAccumulator { window, shape: ShapeError::default(), true_shape: ShapeError::default() })
            .collect();
        Self {
            legs,
            vehicles: vec![VehicleAccumulator::default(); vehicle_count],
            shape: ShapeError::default(),
            true_shape: ShapeError::default(),
            truth_recorded: false,
            closest: None,
            first_t_s: None,
            last_t_s: 0.0,
            previous_t_s: None,
        }
    }

    /// For `mission`'s vehicles and legs, for a run of `duration_s` ([`leg_windows`]).
    pub fn for_mission(mission: &Mission, duration_s: f64) -> Self {
        Self::with_legs(mission.vehicles.len(), leg_windows(mission, duration_s))
    }

    /// The leg whose shape window holds mission time `t_s`: the last leg started by then, if
    /// `t_s` is past its `shape_from_s` and (but for the last leg) before its end.
    fn measured_leg(&self, t_s: f64) -> Option<usize> {
        let k = self.legs.partition_point(|leg| leg.window.start_s <= t_s).saturating_sub(1);
        let window = &self.legs[k].window;
        let last = k + 1 == self.legs.len();
        (t_s >= window.shape_from_s && (last || t_s < window.end_s)).then_some(k)
    }

    /// Adds one vehicle's sample at `t_s`. Call [`MetricsAccumulator::record_formation`]
    /// once per instant after all vehicles.
    pub fn record_vehicle(&mut self, index: usize, state: &RigidBodyState, reference: &Reference, command: &Command) {
        let v = &mut self.vehicles[index];
        let position_error_m = (reference.position_m - state.position_m).norm();
        let attitude_error_deg = rotation_angle(&(reference.attitude.inverse() * state.attitude)).to_degrees();
        v.position_error_sq_sum += position_error_m * position_error_m;
        v.position_error_max_m = v.position_error_max_m.max(position_error_m);
        v.attitude_error_sq_sum += attitude_error_deg * attitude_error_deg;
        v.attitude_error_max_deg = v.attitude_error_max_deg.max(attitude_error_deg);
        v.samples += 1;
        if let Some(last) = &v.last_command {
            v.position_command_variation_m += (command.position_m - last.position_m).norm();
            v.attitude_command_variation += (command.attitude_mrp - last.attitude_mrp).norm();
        }
        v.last_command = Some(*command);
    }

    /// Adds the formation-level sample at `t_s` from the positions of all vehicles.
    pub fn record_formation(&mut self, t_s: f64, positions_m: &[Vector3<f64>]) {
        if self.first_t_s.is_some() {
            self.previous_t_s = Some(self.last_t_s);
        }
        self.first_t_s.get_or_insert(t_s);
        self.last_t_s = t_s;
        self.record_closest(t_s, positions_m);
        if let Some(k) = self.measured_leg(t_s) {
            let leg = &mut self.legs[k];
            ShapeError::add(&mut self.shape, &mut leg.shape, &leg.window.pairs, positions_m);
        }
    }

    /// Adds the true positions of all vehicles at `t_s` (where they really were, beside the
    /// estimates [`MetricsAccumulator::record_formation`] is given): the true shape error,
    /// nothing else. Call it at the instants of `record_formation`.
    pub fn record_true_formation(&mut self, t_s: f64, positions_m: &[Vector3<f64>]) {
        self.truth_recorded = true;
        if let Some(k) = self.measured_leg(t_s) {
            let leg = &mut self.legs[k];
            ShapeError::add(&mut self.true_shape, &mut leg.true_shape, &leg.window.pairs, positions_m);
        }
    }

    /// The closest pair so far (the first of equals), with one square root per new best
    /// instead of per pair (a fleet of 254 has 32 131 pairs per sample). A pair whose squared
    /// distance is not below the best's square cannot be closer: `sqrt` rounds monotonically
    /// and `sqrt(x·x) = x` in IEEE arithmetic, so the result is the one the distances give.
    fn record_closest(&mut self, t_s: f64, positions_m: &[Vector3<f64>]) {
        let mut best_sq = self.closest.map(|(d, ..)| d * d);
        for i in 0..positions_m.len() {
            for j in i + 1..positions_m.len() {
                let d_sq = (positions_m[i] - positions_m[j]).norm_squared();
                if best_sq.is_some_and(|best_sq| d_sq >= best_sq) {
                    continue;
                }
                // A smaller square can still have the same root: the distance decides.
                let d = d_sq.sqrt();
                if self.closest.is_none_or(|(best, ..)| d < best) {
                    self.closest = Some((d, (i, j), t_s));
                    best_sq = Some(d_sq);
                }
            }
        }
    }

    /// The metrics so far.
    pub fn finish(&self) -> RunMetrics {
        let duration_s = (self.last_t_s - self.first_t_s.unwrap_or(0.0)).max(f64::MIN_POSITIVE);
        let rms = |sum: f64, n: u64| if n == 0 { 0.0 } else { (sum / n as f64).sqrt() };
        let truth = self.true_figures(&self.true_shape);
        RunMetrics {
            shape_error_max_m: self.shape.max_m,
            shape_error_rms_m: self.shape.rms_m(),
            shape_sampled: self.shape.samples > 0,
            legs: self.leg_metrics(),
            true_shape_error_max_m: truth.map(|(max_m, _)| max_m),
            true_shape_error_rms_m: truth.map(|(_, rms_m)| rms_m),
            position_error_rms_m: self.vehicles.iter().map(|v| rms(v.position_error_sq_sum, v.samples)).collect(),
            position_error_max_m: self.vehicles.iter().map(|v| v.position_error_max_m).collect(),
            attitude_error_rms_deg: self.vehicles.iter().map(|v| rms(v.attitude_error_sq_sum, v.samples)).collect(),
            attitude_error_max_deg: self.vehicles.iter().map(|v| v.attitude_error_max_deg).collect(),
            min_separation: self.closest,
            position_command_variation_mps: self
                .vehicles
                .iter()
                .map(|v| v.position_command_variation_m / duration_s)
                .collect(),
            attitude_command_variation_per_s: self
                .vehicles
                .iter()
                .map(|v| v.attitude_command_variation / duration_s)
                .collect(),
        }
    }

    /// `(max, rms)` of a true shape error, `None` without a truth or a sample.
    fn true_figures(&self, shape: &ShapeError) -> Option<(f64, f64)> {
        self.truth_recorded.then(|| shape.figures()).flatten()
    }

    /// Each leg's figures, its end clipped to what ran ([`LegMetrics::end_s`]).
    fn leg_metrics(&self) -> Vec<LegMetrics> {
        let interval_s = self.previous_t_s.map_or(0.0, |previous| self.last_t_s - previous);
        let covered_to_s = self.first_t_s.map(|_| self.last_t_s + interval_s);
        self.legs
            .iter()
            .map(|leg| {
                let w = &leg.window;
                let end_s = match covered_to_s {
                    // Within half a sample of the planned end, the run reached it.
                    Some(covered) if w.end_s - covered > 0.5 * interval_s => covered.max(w.start_s),
                    None if !w.end_s.is_finite() => w.start_s,
                    _ => w.end_s,
                };
                let (seen, truth) = (leg.shape.figures(), self.true_figures(&leg.true_shape));
                LegMetrics {
                    start_s: w.start_s,
                    end_s,
                    shape_from_s: w.shape_from_s,
                    pairs: w.pairs.clone(),
                    shape_error_max_m: seen.map(|(max_m, _)| max_m),
                    shape_error_rms_m: seen.map(|(_, rms_m)| rms_m),
                    true_shape_error_max_m: truth.map(|(max_m, _)| max_m),
                    true_shape_error_rms_m: truth.map(|(_, rms_m)| rms_m),
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closest pair by every distance, the first of equals, as the metric defines it.
    fn closest_by_distances(positions_m: &[Vector3<f64>]) -> (f64, (usize, usize)) {
        let mut best = (f64::INFINITY, (0, 0));
        for i in 0..positions_m.len() {
            for j in i + 1..positions_m.len() {
                let d = (positions_m[i] - positions_m[j]).norm();
                if d < best.0 {
                    best = (d, (i, j));
                }
            }
        }
        best
    }

    #[test]
    fn the_closest_pair_is_the_one_the_distances_give_ties_included() {
        // Seeded xorshift; positions on a 0.1 m lattice so that many distances tie exactly.
        let mut state = 0x9E37_79B9_7F4A_7C15_u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % 40) as f64 * 0.1
        };
        let mut metrics = MetricsAccumulator::new(30, Vec::new(), 0.0);
        let mut overall = (f64::INFINITY, (0, 0), 0.0);
        let mut improvements = 0;
        for sample in 0..50 {
            let t_s = sample as f64 * 0.01;
            let positions: Vec<Vector3<f64>> = (0..30).map(|_| Vector3::new(next(), next(), next())).collect();
            let (d, pair) = closest_by_distances(&positions);
            if d < overall.0 {
                overall = (d, pair, t_s);
                improvements += 1;
            }
            metrics.record_formation(t_s, &positions);
            assert_eq!(metrics.finish().min_separation, Some(overall), "after sample {sample}");
        }
        assert!(improvements >= 3, "the closest pair changed {improvements} times: the test needs it to move");
    }

    /// Three vehicles 2 m, 3 m and √13 m apart (a right triangle), all at `shift_m`, and
    /// the accumulator for them with t2 = 1 s.
    fn triangle(shift_m: Vector3<f64>) -> (Vec<Vector3<f64>>, MetricsAccumulator) {
        let offsets = [Vector3::zeros(), Vector3::new(2.0, 0.0, 0.0), Vector3::new(0.0, 3.0, 0.0)];
        let metrics = MetricsAccumulator::new(3, shape_pairs(&offsets), 1.0);
        (offsets.iter().map(|o| o + shift_m).collect(), metrics)
    }

    /// A run stopped before t2 has no shape error, seen or true, rather than one of 0.
    #[test]
    fn a_run_that_never_reaches_t2_has_no_shape_error() {
        let (positions, mut metrics) = triangle(Vector3::zeros());
        let wrong: Vec<Vector3<f64>> = positions.iter().map(|p| p * 3.0).collect();
        for k in 0..50 {
            metrics.record_formation(f64::from(k) * 0.01, &wrong);
            metrics.record_true_formation(f64::from(k) * 0.01, &wrong);
        }
        let stopped = metrics.finish();
        assert!(!stopped.shape_sampled);
        assert_eq!(stopped.true_shape_error_max_m, None);
        metrics.record_formation(1.0, &wrong);
        metrics.record_true_formation(1.0, &wrong);
        let reached = metrics.finish();
        assert!(reached.shape_sampled && reached.shape_error_max_m > 1.0);
        assert_eq!(reached.true_shape_error_max_m, Some(reached.shape_error_max_m));
    }

    #[test]
    fn the_true_shape_error_is_the_seen_one_for_the_same_positions() {
        let (mut positions, mut metrics) = triangle(Vector3::new(10.0, -4.0, 2.0));
        for k in 0..200 {
            let t_s = f64::from(k) * 0.01;
            // Vehicle 3 wanders off its place, and back, by up to 7 cm.
            positions[2].y = 3.0 - 4.0 + 0.07 * (f64::from(k) * 0.1).sin();
            metrics.record_formation(t_s, &positions);
            metrics.record_true_formation(t_s, &positions);
        }
        let run = metrics.finish();
        assert!(run.shape_error_max_m > 0.06, "{}", run.shape_error_max_m);
        assert_eq!(run.true_shape_error_max_m, Some(run.shape_error_max_m));
        assert_eq!(run.true_shape_error_rms_m, Some(run.shape_error_rms_m));
    }

    #[test]
    fn the_true_shape_error_differs_from_the_seen_one_by_the_known_offset() {
        let (seen, mut metrics) = triangle(Vector3::new(1.0, 1.0, 1.0));
        assert_eq!((metrics.finish().true_shape_error_max_m, metrics.finish().true_shape_error_rms_m), (None, None));
        // Truly, vehicle 3 is 5 cm further north than the companion sees it: the 3 m pair is
        // 3.05 m, the √13 m one √(4 + 3.05²) m, the 2 m one exact.
        let mut truth = seen.clone();
        truth[2].y += 0.05;
        // Before t2 nothing counts, however wrong.
        let far: Vec<Vector3<f64>> = truth.iter().map(|p| p * 100.0).collect();
        metrics.record_formation(0.5, &seen);
        metrics.record_true_formation(0.5, &far);
        for k in 0..10 {
            let t_s = 1.0 + f64::from(k) * 0.1;
            metrics.record_formation(t_s, &seen);
            metrics.record_true_formation(t_s, &truth);
        }
        let run = metrics.finish();
        assert_eq!((run.shape_error_max_m, run.shape_error_rms_m), (0.0, 0.0));
        let hypotenuse_m = (4.0f64 + 3.05 * 3.05).sqrt() - 13.0f64.sqrt();
        let max_m = run.true_shape_error_max_m.expect("a truth was recorded");
        let rms_m = run.true_shape_error_rms_m.expect("a truth was recorded");
        assert!((max_m - 0.05).abs() < 1e-12, "{max_m}");
        let expected_rms_m = ((0.05f64.powi(2) + hypotenuse_m.powi(2)) / 3.0).sqrt();
        assert!((rms_m - expected_rms_m).abs() < 1e-12, "{rms_m} against {expected_rms_m}");
        // The truth touches nothing else.
        assert_eq!(run.min_separation.map(|(d, pair, _)| (d, pair)), Some((2.0, (0, 1))));
    }

    /// Three legs: a right triangle measured from 1 s, a line of 1 m spacing from 3 s (the
    /// leg starts at 2 s), a third leg from 4 s measured from 5 s; every leg's window 2 s.
    fn three_legs() -> MetricsAccumulator {
        let triangle = [Vector3::zeros(), Vector3::new(2.0, 0.0, 0.0), Vector3::new(0.0, 3.0, 0.0)];
        let line = [Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0), Vector3::new(2.0, 0.0, 0.0)];
        let window = |start_s: f64, offsets: &[Vector3<f64>]| LegWindow {
            start_s,
            end_s: start_s + 2.0,
            shape_from_s: start_s + 1.0,
            pairs: shape_pairs(offsets),
        };
        MetricsAccumulator::with_legs(3, vec![window(0.0, &triangle), window(2.0, &line), window(4.0, &line)])
    }

    #[test]
    fn each_leg_is_measured_from_its_t2_to_its_end_with_its_own_pairs() {
        let mut metrics = three_legs();
        // Far from any shape: what a leg's shape change looks like to a wrong pair list.
        let wrong = [Vector3::zeros(), Vector3::new(40.0, 0.0, 0.0), Vector3::new(0.0, 70.0, 0.0)];
        // The triangle with vehicle 3 5 cm too far north; the line with vehicle 2 2 cm east.
        let triangle = [Vector3::zeros(), Vector3::new(2.0, 0.0, 0.0), Vector3::new(0.0, 3.05, 0.0)];
        let line = [Vector3::zeros(), Vector3::new(1.02, 0.0, 0.0), Vector3::new(2.0, 0.0, 0.0)];
        for k in 0..10 {
            let t_s = f64::from(k) * 0.5;
            let positions = match t_s {
                t if (1.0..2.0).contains(&t) => &triangle,
                t if (3.0..4.0).contains(&t) => &line,
                _ => &wrong,
            };
            metrics.record_formation(t_s, positions);
            metrics.record_true_formation(t_s, positions);
        }
        let run = metrics.finish();
        let hypotenuse_m = (4.0f64 + 3.05 * 3.05).sqrt() - 13.0f64.sqrt();
        let [first, second, third] = &run.legs[..] else { panic!("{} legs", run.legs.len()) };
        assert_eq!((first.start_s, first.end_s, first.shape_from_s), (0.0, 2.0, 1.0));
        assert!((first.shape_error_max_m.expect("sampled") - 0.05).abs() < 1e-12, "{first:?}");
        let first_rms_m = ((0.05f64.powi(2) + hypotenuse_m.powi(2)) / 3.0).sqrt();
        assert!((first.shape_error_rms_m.expect("sampled") - first_rms_m).abs() < 1e-12, "{first:?}");
        // The line's own distances (1, 2, 1 m): under the triangle's its errors would be metres.
        assert_eq!((second.start_s, second.end_s, second.shape_from_s), (2.0, 4.0, 3.0));
        assert!((second.shape_error_max_m.expect("sampled") - 0.02).abs() < 1e-12, "{second:?}");
        let second_rms_m = 0.02 * (2.0f64 / 3.0).sqrt();
        assert!((second.shape_error_rms_m.expect("sampled") - second_rms_m).abs() < 1e-12, "{second:?}");
        assert_eq!(second.true_shape_error_max_m, second.shape_error_max_m);
        // Reached at 4 s, stopped at 4.5 s (covered to 5 s), before its t2: no shape error.
        assert_eq!((third.start_s, third.end_s, third.shape_from_s), (4.0, 5.0, 5.0));
        assert_eq!((third.shape_error_max_m, third.shape_error_rms_m), (None, None));
        assert_eq!(third.true_shape_error_max_m, None);
        // The run's figure is over the union, each leg with its pairs.
        assert!((run.shape_error_max_m - 0.05).abs() < 1e-12);
        let run_rms_m = ((2.0 * (0.05f64.powi(2) + hypotenuse_m.powi(2)) + 4.0 * 0.02f64.powi(2)) / 12.0).sqrt();
        assert!((run.shape_error_rms_m - run_rms_m).abs() < 1e-12, "{} against {run_rms_m}", run.shape_error_rms_m);
        assert_eq!(run.true_shape_error_rms_m, Some(run.shape_error_rms_m));
    }

    #[test]
    fn a_leg_the_run_never_reached_ends_where_it_starts_and_has_no_shape_error() {
        let mut metrics = three_legs();
        let triangle = [Vector3::zeros(), Vector3::new(2.0, 0.0, 0.0), Vector3::new(0.0, 3.0, 0.0)];
        for k in 0..=24 {
            metrics.record_formation(f64::from(k) * 0.05, &triangle);
        }
        let run = metrics.finish();
        // The last sample at 1.2 s, one 0.05 s interval on: covered to 1.25 s.
        assert!((run.legs[0].end_s - 1.25).abs() < 1e-12, "{:?}", run.legs[0]);
        assert_eq!(run.legs[0].shape_error_max_m, Some(0.0));
        assert_eq!((run.legs[1].end_s, run.legs[1].shape_error_max_m), (2.0, None));
        assert_eq!((run.legs[2].end_s, run.legs[2].shape_error_rms_m), (4.0, None));
        assert_eq!(run.legs[2].true_shape_error_rms_m, None);
    }

    #[test]
    fn without_a_sample_each_leg_keeps_its_planned_window() {
        let run = three_legs().finish();
        let windows: Vec<(f64, f64)> = run.legs.iter().map(|leg| (leg.start_s, leg.end_s)).collect();
        assert_eq!(windows, [(0.0, 2.0), (2.0, 4.0), (4.0, 6.0)]);
        assert!(run.legs.iter().all(|leg| leg.shape_error_max_m.is_none()));
        let one = MetricsAccumulator::new(2, Vec::new(), 1.0).finish();
        assert_eq!((one.legs[0].start_s, one.legs[0].end_s, one.legs[0].shape_from_s), (0.0, 0.0, 1.0));
    }

    #[test]
    fn a_mission_without_legs_is_one_window_from_t2_with_its_pairs() {
        let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"));
        let mission = Mission::load(path).expect("paper.toml loads");
        let windows = leg_windows(&mission, 12.0);
        let offsets: Vec<Vector3<f64>> = mission.vehicles.iter().map(|v| v.offset_m).collect();
        let expected = LegWindow {
            start_s: 0.0,
            end_s: 12.0,
            shape_from_s: mission.legs[0].formation.t2_s,
            pairs: shape_pairs(&offsets),
        };
        assert_eq!(windows, [expected]);
    }

    #[test]
    fn of_equally_close_pairs_the_first_seen_stays() {
        let mut metrics = MetricsAccumulator::new(4, Vec::new(), 0.0);
        let p = |x: f64, y: f64| Vector3::new(x, y, 0.0);
        // (0, 1) and (2, 3) are both 0.3 m apart (0.1 + 0.2 is not 0.3 in binary: both are
        // built the same way so the distances tie exactly); the second sample ties again.
        metrics.record_formation(0.0, &[p(0.0, 0.0), p(0.1 + 0.2, 0.0), p(5.0, 0.0), p(5.0, 0.1 + 0.2)]);
        metrics.record_formation(0.5, &[p(0.0, 0.0), p(9.0, 0.0), p(5.0, 0.0), p(5.0, 0.1 + 0.2)]);
        let (d, pair, t_s) = metrics.finish().min_separation.unwrap();
        assert_eq!((pair, t_s), ((0, 1), 0.0), "{d} m");
        assert_eq!(d, 0.1 + 0.2);
    }
}
