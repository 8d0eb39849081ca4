//! One run loaded for the report: its trace, its summary and the series derived from them
//! (pair distances, separation, shape, position and attitude errors).
//!
//! The derived series are computed once here, so every figure and table draws the same
//! numbers. Vehicles are compared on one time base, the first vehicle's; vehicles logged on
//! the same clock (the trace's rows are grouped by time) are compared sample for sample,
//! others are interpolated linearly. The time base is flight time; a sample belongs to the
//! leg of its mission time, which the operator's pause holds back ([`clock::MissionClock`]).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use self::clock::MissionClock;
use self::legs::{desired_by_pair, pair_union, sample_ranges};
use super::trace::{attitude_error_deg, resample, Trace, VehicleTrace};
use super::ReportError;
use crate::mission::VehicleName;
use crate::record::{TraceFormat, TRACE_FILES};
use crate::summary::{LegSummary, RecordedOutcome, Summary};

pub(crate) mod clock;
pub(crate) mod legs;

/// Reads the trace `path`: Parquet when its name ends in `.parquet`, CSV otherwise.
fn read_trace(path: &Path) -> Result<Trace, ReportError> {
    if path.extension().is_some_and(|e| e == "parquet") {
        super::parquet::read(path)
    } else {
        Trace::read_csv(path)
    }
}

/// `dir/outcome.json`, `None` where there is none.
fn read_outcome(dir: &Path) -> Result<Option<RecordedOutcome>, ReportError> {
    let path = dir.join("outcome.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(ReportError::Io { path, source }),
    };
    serde_json::from_str(&text).map(Some).map_err(|error| ReportError::Json { path, message: error.to_string() })
}

/// A run directory, read and digested.
pub(crate) struct Run {
    /// Where it was read from.
    pub(crate) dir: PathBuf,
    /// `summary.json`.
    pub(crate) summary: Summary,
    /// `outcome.json`, where the run has one (a flight).
    pub(crate) outcome: Option<RecordedOutcome>,
    /// The trace (`trace.parquet` or `trace.csv`).
    pub(crate) trace: Trace,
    /// Legend label: the settings, e.g. `gsmc / rotors / sign`, or the directory name.
    pub(crate) label: String,
    /// Common time base, s (the first vehicle's sample times): flight time.
    pub(crate) t_s: Vec<f64>,
    /// The mission clock on `t_s`: mission time, the paused intervals, and the flight time
    /// of a mission time (a leg's start).
    pub(crate) clock: MissionClock,
    /// Position of every vehicle (trace order) on `t_s`: `[vehicle][axis][sample]`, m.
    pub(crate) positions_m: Vec<[Vec<f64>; 3]>,
    /// The legs, in order (one for a mission without legs or a summary written before them).
    pub(crate) legs: Vec<LegSummary>,
    /// The pairs of every leg, in order of first appearance (the first leg's: `summary.pairs`).
    pub(crate) pairs: Vec<[VehicleName; 2]>,
    /// Distance of each pair of `pairs` on `t_s`, m.
    pub(crate) pair_distances_m: Vec<Vec<f64>>,
    /// Desired distance of each pair of `pairs`, each leg's from its start to its end (a
    /// step at a leg start; absent over a leg without the pair): (flight time s, distance m).
    pub(crate) pair_desired_m: Vec<(Vec<f64>, Vec<f64>)>,
    /// Every pair of vehicles with its distance on `t_s`, m.
    pub(crate) all_pair_distances_m: Vec<([VehicleName; 2], Vec<f64>)>,
    /// Smallest distance between any two vehicles on `t_s`, m (NaN with one vehicle).
    pub(crate) min_separation_m: Vec<f64>,
    /// Max over the pairs of the sample's leg (see [`legs::leg_at`]) of |distance − desired|
    /// with that leg's desired distances, on `t_s`, m.
    pub(crate) shape_error_m: Vec<f64>,
    /// The same from the true positions, when the trace has them (a simulated world, where
    /// `shape_error_m` is what the companion saw), m.
    pub(crate) true_shape_error_m: Option<Vec<f64>>,
    /// Per vehicle, on its own times: ‖reference − position‖, m.
    pub(crate) position_error_m: Vec<Vec<f64>>,
    /// Per vehicle, on its own times: attitude error angle, deg.
    pub(crate) attitude_error_deg: Vec<Vec<f64>>,
    /// Max over vehicles of the position error, on `t_s`, m.
    pub(crate) worst_position_error_m: Vec<f64>,
    /// Max over vehicles of the attitude error, on `t_s`, deg.
    pub(crate) worst_attitude_error_deg: Vec<f64>,
}

impl Run {
    /// Reads `dir/summary.json` and the trace of its run (see [`trace_path`]), and checks
    /// that both are of one run when both carry a run id.
    pub(crate) fn load(dir: &Path) -> Result<Self, ReportError> {
        let summary_path = dir.join("summary.json");
        let text = std::fs::read_to_string(&summary_path).map_err(|source| {
            let trace = TRACE_FILES.iter().find(|name| dir.join(name).exists());
            match trace {
                Some(trace) if source.kind() == std::io::ErrorKind::NotFound => {
                    ReportError::NoSummary { dir: dir.to_path_buf(), trace: (*trace).to_owned() }
                }
                _ => ReportError::Io { path: summary_path.clone(), source },
            }
        })?;
        let summary: Summary = serde_json::from_str(&text)
            .map_err(|error| ReportError::Json { path: summary_path.clone(), message: error.to_string() })?;
        let trace_path = trace_path(dir, &summary)?;
        let mut trace = read_trace(&trace_path)?;
        trace.name_networks(&summary.networks);
        match &trace.run_id {
            Some(trace_run) if !summary.run_id.is_empty() && *trace_run != summary.run_id => {
                return Err(ReportError::RunMismatch {
                    trace: trace_path,
                    trace_run: trace_run.clone(),
                    summary: summary_path,
                    summary_run: summary.run_id.clone(),
                })
            }
            _ => {}
        }
        let outcome = read_outcome(dir)?;
        Ok(Self { outcome, ..Self::new(dir, summary, trace)? })
    }

    /// Derives the series of a run from its parts.
    pub(crate) fn new(dir: &Path, summary: Summary, trace: Trace) -> Result<Self, ReportError> {
        let legs = summary.leg_list();
        check_pairs(dir, &legs, &trace)?;
        let label = label(dir, &summary);
        let t_s = trace.vehicles.first().map(|v| v.t_s().to_vec()).unwrap_or_default();
        let clock = MissionClock::new(&trace, &t_s);
        let positions_m: Vec<[Vec<f64>; 3]> = trace
            .vehicles
            .iter()
            .map(|v| std::array::from_fn(|axis| resample(v.t_s(), v.position_m(axis), &t_s)))
            .collect();
        let pairs = pair_union(&legs);
        let index = |id: &VehicleName| trace.index_of(id).unwrap_or(0);
        let pair_distances_m: Vec<Vec<f64>> =
            pairs.iter().map(|p| distances_m(&positions_m[index(&p[0])], &positions_m[index(&p[1])])).collect();
        let desired = desired_by_pair(&legs);
        let pair_desired_m = pairs.iter().map(|pair| desired_steps_m(&legs, &desired, &clock, pair, &t_s)).collect();
        let ranges = sample_ranges(&legs, clock.tau_s());
        let shape_error_m = shape_error_m(&legs, &ranges, &pairs, &pair_distances_m, t_s.len());
        let true_shape_error_m = trace.has_truth().then(|| true_shape_error_m(&legs, &ranges, &trace, &t_s));
        let all_pair_distances_m = all_pair_distances_m(&trace, &positions_m);
        let min_separation_m = min_separation_m(&all_pair_distances_m, t_s.len());
        let position_error_m: Vec<Vec<f64>> = trace.vehicles.iter().map(position_error_m).collect();
        let attitude_error_deg: Vec<Vec<f64>> = trace
            .vehicles
            .iter()
            .map(|v| (0..v.len()).map(|i| attitude_error_deg(v.ref_quaternion(i), v.quaternion(i))).collect())
            .collect();
        let worst_position_error_m = worst_on_base(&trace, &position_error_m, &t_s);
        let worst_attitude_error_deg = worst_on_base(&trace, &attitude_error_deg, &t_s);

        Ok(Self {
            dir: dir.to_path_buf(),
            summary,
            outcome: None,
            trace,
            label,
            t_s,
            clock,
            positions_m,
            legs,
            pairs,
            pair_distances_m,
            pair_desired_m,
            all_pair_distances_m,
            min_separation_m,
            shape_error_m,
            true_shape_error_m,
            position_error_m,
            attitude_error_deg,
            worst_position_error_m,
            worst_attitude_error_deg,
        })
    }

    /// Index in the trace of vehicle `id`.
    pub(crate) fn index(&self, id: &VehicleName) -> Option<usize> {
        self.trace.index_of(id).ok()
    }
}

/// The trace of the summary's run: the file its `trace_format` names; for a summary that
/// names none, `trace.parquet` if there is one, else `trace.csv`.
fn trace_path(dir: &Path, summary: &Summary) -> Result<PathBuf, ReportError> {
    match summary.trace_format.as_str() {
        "none" => Err(ReportError::NoTrace { path: dir.join("summary.json"), run_id: summary.run_id.clone() }),
        "parquet" => Ok(dir.join(TraceFormat::Parquet.file_name())),
        "csv" => Ok(dir.join(TraceFormat::Csv.file_name())),
        _ => Ok(TRACE_FILES
            .iter()
            .map(|name| dir.join(name))
            .find(|path| path.exists())
            .unwrap_or_else(|| dir.join(TraceFormat::Parquet.file_name()))),
    }
}

/// Every vehicle of every leg's pairs must be in the trace.
fn check_pairs(dir: &Path, legs: &[LegSummary], trace: &Trace) -> Result<(), ReportError> {
    for pair in legs.iter().flat_map(|leg| &leg.pairs) {
        for id in &pair.pair {
            if trace.index_of(id).is_err() {
                return Err(ReportError::UnknownPairVehicle {
                    path: dir.join("summary.json"),
                    pair: pair.pair.clone(),
                    vehicle: id.clone(),
                    available: trace.vehicle_ids(),
                });
            }
        }
    }
    Ok(())
}

/// The desired distance of `pair` as a line over the recorded span `t_s` (flight time): each
/// leg's from its start (the first leg's from the first sample) to the next leg's start (the
/// last leg's to the last sample), a vertical step between legs, the legs' starts taken from
/// mission time to flight time through `clock`; a leg whose shape has no such pair adds no
/// points.
fn desired_steps_m(
    legs: &[LegSummary],
    desired: &[HashMap<&[VehicleName; 2], f64>],
    clock: &MissionClock,
    pair: &[VehicleName; 2],
    t_s: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    let (Some(&first_s), Some(&last_s)) = (t_s.first(), t_s.last()) else {
        return (Vec::new(), Vec::new());
    };
    let (mut times_s, mut desired_m) = (Vec::new(), Vec::new());
    for (k, leg) in legs.iter().enumerate() {
        let from_s = if k == 0 { first_s } else { clock.flight_time_s(leg.t_start_s).max(first_s) };
        let to_s = legs.get(k + 1).map_or(last_s, |next| clock.flight_time_s(next.t_start_s).min(last_s));
        let Some(&desired) = desired[k].get(pair) else {
            continue;
        };
        if from_s > last_s || to_s < from_s {
            continue;
        }
        times_s.extend([from_s, to_s]);
        desired_m.extend([desired, desired]);
    }
    (times_s, desired_m)
}

/// The settings' label, or the directory's name when the summary records no settings.
fn label(dir: &Path, summary: &Summary) -> String {
    let settings = summary.settings.label();
    if settings.is_empty() {
        dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| dir.display().to_string())
    } else {
        settings
    }
}

/// Distance between two vehicles sample by sample, from positions on one time base
/// (`[axis][sample]`, m).
fn distances_m(a: &[Vec<f64>; 3], b: &[Vec<f64>; 3]) -> Vec<f64> {
    (0..a[0].len())
        .map(|i| {
            let dx = a[0][i] - b[0][i];
            let dy = a[1][i] - b[1][i];
            let dz = a[2][i] - b[2][i];
            (dx * dx + dy * dy + dz * dz).sqrt()
        })
        .collect()
}

/// Max over the pairs of each sample's leg of |distance − desired| at each of `samples`
/// instants; `ranges`: each leg's samples, `pair_distances_m`: the distances of `pairs`.
fn shape_error_m(
    legs: &[LegSummary],
    ranges: &[std::ops::Range<usize>],
    pairs: &[[VehicleName; 2]],
    pair_distances_m: &[Vec<f64>],
    samples: usize,
) -> Vec<f64> {
    let mut shape_error_m = vec![f64::NAN; samples];
    let index: HashMap<&[VehicleName; 2], usize> = pairs.iter().enumerate().map(|(k, p)| (p, k)).collect();
    for (leg, range) in legs.iter().zip(ranges) {
        for pair in &leg.pairs {
            let Some(&k) = index.get(&pair.pair) else {
                continue;
            };
            for (error, d) in shape_error_m[range.clone()].iter_mut().zip(&pair_distances_m[k][range.clone()]) {
                // f64::max ignores NaN, so the first pair replaces the initial NaN.
                *error = error.max((d - pair.desired_distance_m).abs());
            }
        }
    }
    shape_error_m
}

/// [`shape_error_m`] of the true positions on the time base `t_s`, m: NaN where a vehicle of
/// a pair has no true position.
fn true_shape_error_m(legs: &[LegSummary], ranges: &[std::ops::Range<usize>], trace: &Trace, t_s: &[f64]) -> Vec<f64> {
    let positions_m: Vec<[Vec<f64>; 3]> = trace
        .vehicles
        .iter()
        .map(|v| std::array::from_fn(|axis| resample(v.t_s(), v.true_position_m(axis), t_s)))
        .collect();
    let index = |id: &VehicleName| trace.index_of(id).unwrap_or(0);
    let mut shape_error_m = vec![f64::NAN; t_s.len()];
    for (leg, range) in legs.iter().zip(ranges) {
        if !leg.pairs.is_empty() {
            shape_error_m[range.clone()].fill(0.0);
        }
        for pair in &leg.pairs {
            let distances_m = distances_m(&positions_m[index(&pair.pair[0])], &positions_m[index(&pair.pair[1])]);
            for (error, d) in shape_error_m[range.clone()].iter_mut().zip(&distances_m[range.clone()]) {
                // A NaN distance (a truth not known there) keeps the instant NaN rather than
                // the other pairs' max: a true figure is of every pair or of none.
                *error = if d.is_nan() || error.is_nan() {
                    f64::NAN
                } else {
                    error.max((d - pair.desired_distance_m).abs())
                };
            }
        }
    }
    shape_error_m
}

/// Every pair of vehicles (trace order) with its distances on the time base.
fn all_pair_distances_m(trace: &Trace, positions_m: &[[Vec<f64>; 3]]) -> Vec<([VehicleName; 2], Vec<f64>)> {
    let n = trace.vehicles.len();
    let mut all = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            all.push((
                [trace.vehicles[a].id.clone(), trace.vehicles[b].id.clone()],
                distances_m(&positions_m[a], &positions_m[b]),
            ));
        }
    }
    all
}

/// The smallest of the pair distances at each of `samples` instants (NaN without a pair).
fn min_separation_m(all_pair_distances_m: &[([VehicleName; 2], Vec<f64>)], samples: usize) -> Vec<f64> {
    let mut min_separation_m = vec![f64::NAN; samples];
    for (_, d) in all_pair_distances_m {
        for (m, d) in min_separation_m.iter_mut().zip(d) {
            *m = m.min(*d);
        }
    }
    min_separation_m
}

/// ‖reference − position‖ of one vehicle on its own times, m.
fn position_error_m(v: &VehicleTrace) -> Vec<f64> {
    (0..v.len())
        .map(|i| {
            (0..3)
                .map(|axis| {
                    let e = v.ref_position_m(axis)[i] - v.position_m(axis)[i];
                    e * e
                })
                .sum::<f64>()
                .sqrt()
        })
        .collect()
}

/// Max over vehicles of a per-vehicle series, each resampled onto the time base `t_s`.
fn worst_on_base(trace: &Trace, per_vehicle: &[Vec<f64>], t_s: &[f64]) -> Vec<f64> {
    let mut worst = vec![f64::NAN; t_s.len()];
    for (v, series) in trace.vehicles.iter().zip(per_vehicle) {
        let on_base = resample(v.t_s(), series, t_s);
        for (w, e) in worst.iter_mut().zip(on_base) {
            *w = w.max(e);
        }
    }
    worst
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::report::synthetic::SyntheticRun;

    /// The synthetic run of 6 s (the delta shape from 3 s on) with a second leg from 4.5 s whose
    /// shape asks every pair 0.5 m more than the vehicles fly.
    pub(crate) fn two_leg_run() -> Run {
        let synthetic = SyntheticRun { duration_s: 6.0, rate_hz: 200.0, ..SyntheticRun::default() };
        let trace = Trace::parse(Path::new("trace.csv"), &synthetic.trace_csv()).expect("trace parses");
        let summary: Summary = serde_json::from_str(&synthetic.summary_json_two_legs(4.5, 0.5)).expect("parses");
        Run::new(Path::new("two-legs"), summary, trace).expect("run derives")
    }

    fn max_over(run: &Run, series: &[f64], (from_s, to_s): (f64, f64)) -> f64 {
        let (a, b) = (run.t_s.partition_point(|&t| t < from_s), run.t_s.partition_point(|&t| t < to_s));
        series[a..b].iter().fold(f64::NAN, |m, e| m.max(*e))
    }

    fn min_over(run: &Run, series: &[f64], (from_s, to_s): (f64, f64)) -> f64 {
        let (a, b) = (run.t_s.partition_point(|&t| t < from_s), run.t_s.partition_point(|&t| t < to_s));
        series[a..b].iter().fold(f64::NAN, |m, e| m.min(*e))
    }

    #[test]
    fn each_leg_measures_the_shape_with_its_own_distances() {
        let run = two_leg_run();
        assert_eq!(run.legs.len(), 2);
        // Leg 1 from its t2 (3 s) to its end: the shape flown is its own, within millimetres.
        assert!(max_over(&run, &run.shape_error_m, (3.0, 4.5)) < 0.01);
        // Leg 2: the same positions against distances 0.5 m longer, so 0.5 m within the same
        // millimetres, from its first sample on.
        let (low, high) =
            (min_over(&run, &run.shape_error_m, (4.5, 6.0)), max_over(&run, &run.shape_error_m, (4.5, 6.0)));
        assert!((low - 0.5).abs() < 0.01 && (high - 0.5).abs() < 0.01, "leg 2: {low}..{high}");
    }

    #[test]
    fn the_desired_distance_steps_at_the_leg_start() {
        let run = two_leg_run();
        let k = run.pairs.iter().position(|p| *p == [1, 2]).expect("pair 1-2");
        let (times_s, desired_m) = &run.pair_desired_m[k];
        let last_s = *run.t_s.last().unwrap();
        assert_eq!(times_s, &vec![0.0, 4.5, 4.5, last_s]);
        assert_eq!(desired_m, &vec![2.0, 2.0, 2.5, 2.5]);
    }

    #[test]
    fn a_summary_without_legs_is_measured_with_its_pairs_over_the_whole_run() {
        let synthetic = SyntheticRun { duration_s: 4.0, rate_hz: 200.0, ..SyntheticRun::default() };
        let trace = Trace::parse(Path::new("trace.csv"), &synthetic.trace_csv()).expect("trace parses");
        let summary: Summary = serde_json::from_str(&synthetic.summary_json()).expect("summary parses");
        assert!(summary.legs.is_empty());
        let run = Run::new(Path::new("one-leg"), summary, trace).expect("run derives");
        assert_eq!(run.legs.len(), 1);
        assert_eq!(run.pairs, vec![[1, 2], [1, 3], [2, 3]]);
        // Before t2 the vehicles are still forming the shape: the error is the distance to it.
        assert!(run.shape_error_m[0] > 0.5);
        assert!(max_over(&run, &run.shape_error_m, (3.2, 4.0)) < 0.01);
        assert_eq!(run.pair_desired_m[0].0.len(), 2);
    }
}
