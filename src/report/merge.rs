//! `formation report --merge DIR... --out DIR`: the run directories of one mission flown in
//! shards (`fly --shard K/N`, each directory a shard's vehicles) as one run: one summary.json
//! and one report, the shape error measured across shards from the traces.
//!
//! Every shard flies the same mission from the same `t = 0`, so their traces share the
//! mission clock; the merged run's time base is the first shard's first vehicle's, onto which
//! every vehicle is resampled as in a one-process report. A pair of vehicles of two shards is
//! in no shard's summary: its desired distance in each leg is its references' distance at the
//! leg's shape time `t2` (where every reference has reached its shape, so it is the shape's).
//! The traces stay where they are: the merged directory's summary names them
//! (`settings.merged_from`) and has no trace of its own.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::run::legs::sample_ranges;
use super::run::Run;
use super::trace::{resample, Trace};
use super::{ImageFormat, ReportError, ReportOptions};
use crate::mission::VehicleName;
use crate::summary::{LegSummary, MinSeparation, PairSpec, Summary};

/// Reads the shards' run directories `dirs`, writes the merged summary.json, report.md and
/// figures into `out`; returns the paths written.
pub fn write_merged(dirs: &[PathBuf], out: &Path, format: ImageFormat) -> Result<Vec<PathBuf>, ReportError> {
    if dirs.len() < 2 {
        return Err(ReportError::Merge {
            message: format!("{} run directories: a merge takes two or more", dirs.len()),
        });
    }
    let runs = dirs.iter().map(|dir| Run::load(dir)).collect::<Result<Vec<_>, _>>()?;
    check_one_mission(&runs)?;
    let trace = merged_trace(&runs);
    let summary = merged_summary(&runs, &trace, dirs);
    let run = Run::new(out, summary, trace)?;
    let summary = with_figures(&run);
    std::fs::create_dir_all(out).map_err(|source| ReportError::Io { path: out.to_path_buf(), source })?;
    let summary_path = out.join("summary.json");
    let text = summary
        .to_json()
        .map_err(|error| ReportError::Json { path: summary_path.clone(), message: error.to_string() })?;
    super::write_text(&summary_path, &text)?;
    let run = Run { summary, ..run };
    let mut written = super::render_report(&run, out, &ReportOptions { vehicle: None, format })?;
    written.insert(0, summary_path);
    Ok(written)
}

/// The shards flew one mission: the same name, the same legs (windows equal to the
/// microsecond), and no vehicle in two of them.
fn check_one_mission(runs: &[Run]) -> Result<(), ReportError> {
    let first = &runs[0];
    let mut owner: BTreeMap<&VehicleName, &Path> = BTreeMap::new();
    for run in runs {
        let differs = |what: &str, a: String, b: String| ReportError::Merge {
            message: format!(
                "{} has {what} {b}, {} has {a}: the directories are not shards of one flight",
                run.dir.display(),
                first.dir.display()
            ),
        };
        if run.summary.mission != first.summary.mission {
            return Err(differs("mission", first.summary.mission.clone(), run.summary.mission.clone()));
        }
        let windows = |legs: &[LegSummary]| -> Vec<[i64; 2]> {
            legs.iter().map(|l| [(l.t_start_s * 1e6).round() as i64, (l.shape_from_s * 1e6).round() as i64]).collect()
        };
        if windows(&run.legs) != windows(&first.legs) {
            return Err(differs("legs", format!("{:?}", windows(&first.legs)), format!("{:?}", windows(&run.legs))));
        }
        for vehicle in &run.trace.vehicles {
            if let Some(other) = owner.insert(&vehicle.id, &run.dir) {
                return Err(ReportError::Merge {
                    message: format!("vehicle {} is in both {} and {}", vehicle.id, other.display(), run.dir.display()),
                });
            }
        }
    }
    Ok(())
}

/// Every shard's vehicles in one trace, by name.
fn merged_trace(runs: &[Run]) -> Trace {
    let mut vehicles: Vec<_> = runs.iter().flat_map(|run| run.trace.vehicles.iter().cloned()).collect();
    vehicles.sort_by(|a, b| a.id.cmp(&b.id));
    let rows = runs.iter().map(|run| run.trace.rows).sum();
    Trace { vehicles, rows, run_id: None, recovered: None }
}

/// The first shard's summary with every shard's vehicles, per-vehicle figures and pairs (the
/// pairs across shards added with their shape's distances); the shape figures are
/// [`with_figures`]'s.
fn merged_summary(runs: &[Run], trace: &Trace, dirs: &[PathBuf]) -> Summary {
    let mut summary = runs[0].summary.clone();
    summary.source = format!("report --merge of {} shards", runs.len());
    summary.run_id = String::new();
    summary.trace_format = "none".to_string();
    summary.vehicle_ids = trace.vehicle_ids();
    let merged_from: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
    summary.settings.other.insert("merged_from".to_string(), serde_json::json!(merged_from));
    let per_vehicle = |pick: &dyn Fn(&Summary) -> &Vec<f64>| -> Vec<f64> {
        let by_name: BTreeMap<&VehicleName, f64> = runs
            .iter()
            .flat_map(|run| run.summary.vehicle_ids.iter().zip(pick(&run.summary).iter().copied()))
            .collect();
        trace.vehicles.iter().map(|v| by_name.get(&v.id).copied().unwrap_or(f64::NAN)).collect()
    };
    summary.position_error_rms_m = per_vehicle(&|s| &s.position_error_rms_m);
    summary.position_error_max_m = per_vehicle(&|s| &s.position_error_max_m);
    summary.attitude_error_rms_deg = per_vehicle(&|s| &s.attitude_error_rms_deg);
    summary.attitude_error_max_deg = per_vehicle(&|s| &s.attitude_error_max_deg);
    let finals: BTreeMap<&VehicleName, [f64; 3]> = runs
        .iter()
        .flat_map(|run| run.summary.vehicle_ids.iter().zip(run.summary.final_position_m.iter().copied()))
        .collect();
    summary.final_position_m =
        trace.vehicles.iter().map(|v| finals.get(&v.id).copied().unwrap_or([f64::NAN; 3])).collect();
    summary.rotor_saturation_fraction = runs
        .iter()
        .map(|run| run.summary.rotor_saturation_fraction.clone())
        .collect::<Option<Vec<_>>>()
        .map(|parts| parts.concat());
    summary.command_total_variation_per_s = None;
    summary.legs = merged_legs(runs, trace);
    summary.pairs = summary.legs.first().map(|leg| leg.pairs.clone()).unwrap_or_default();
    summary
}

/// Each leg with every pair of the merged vehicles: a shard's own pairs as its summary has
/// them, a pair across shards with its references' distance at the leg's `t2`.
fn merged_legs(runs: &[Run], trace: &Trace) -> Vec<LegSummary> {
    let names = trace.vehicle_ids();
    runs[0]
        .legs
        .iter()
        .enumerate()
        .map(|(k, leg)| {
            let known: BTreeMap<[VehicleName; 2], f64> = runs
                .iter()
                .filter_map(|run| run.legs.get(k))
                .flat_map(|l| l.pairs.iter().map(|p| (p.pair.clone(), p.desired_distance_m)))
                .collect();
            let mut pairs = Vec::new();
            for (i, a) in names.iter().enumerate() {
                for b in &names[i + 1..] {
                    let pair = [a.clone(), b.clone()];
                    let desired =
                        known.get(&pair).copied().or_else(|| reference_distance_m(trace, &pair, leg.shape_from_s));
                    if let Some(desired_distance_m) = desired {
                        pairs.push(PairSpec { pair, desired_distance_m });
                    }
                }
            }
            LegSummary { pairs, ..leg.clone() }
        })
        .collect()
}

/// The distance between the references of `pair` at the first sample at or after mission
/// time `at_s`, m; `None` where either has none.
fn reference_distance_m(trace: &Trace, pair: &[VehicleName; 2], at_s: f64) -> Option<f64> {
    let reference = |name: &VehicleName| -> Option<[f64; 3]> {
        let vehicle = &trace.vehicles[trace.index_of(name).ok()?];
        let tau = vehicle.mission_time_s();
        let i = tau.partition_point(|&t| t < at_s - 1e-9);
        (i < vehicle.len()).then(|| std::array::from_fn(|axis| vehicle.ref_position_m(axis)[i]))
    };
    let (a, b) = (reference(&pair[0])?, reference(&pair[1])?);
    let distance = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    distance.is_finite().then_some(distance)
}

/// `run`'s summary with its shape figures measured on the merged time base as a flight
/// measures them (`metrics::ShapeError`): each leg's max and RMS over every pair's error at
/// each of its samples from its `t2` to its end, the run's over every leg's, the same of the
/// true positions where the traces have them, and the closest approach of any two vehicles.
fn with_figures(run: &Run) -> Summary {
    let mut summary = run.summary.clone();
    let tau = run.clock.tau_s();
    let ranges = sample_ranges(&run.legs, tau);
    let truth = run.trace.has_truth().then(|| positions_on_base(run, |v, axis| v.true_position_m(axis)));
    let (mut seen, mut true_seen) = (Vec::new(), Vec::new());
    for (leg, range) in summary.legs.iter_mut().zip(&ranges) {
        let samples: Vec<usize> =
            range.clone().filter(|&i| tau[i] >= leg.shape_from_s && tau[i] < leg.t_end_s).collect();
        let errors = pair_errors(run, leg, &samples, &run.positions_m);
        (leg.shape_error_max_m, leg.shape_error_rms_m) = max_rms(&errors);
        seen.extend(errors);
        if let Some(truth) = &truth {
            let errors = pair_errors(run, leg, &samples, truth);
            (leg.true_shape_error_max_m, leg.true_shape_error_rms_m) = max_rms(&errors);
            true_seen.extend(errors);
        }
    }
    (summary.shape_error_max_m, summary.shape_error_rms_m) = max_rms(&seen);
    if truth.is_some() {
        (summary.true_shape_error_max_m, summary.true_shape_error_rms_m) = max_rms(&true_seen);
    }
    summary.min_separation_m = closest_approach(run);
    summary
}

/// Every vehicle's `column` (trace order) resampled onto the run's time base.
fn positions_on_base(run: &Run, column: impl Fn(&super::trace::VehicleTrace, usize) -> &[f64]) -> Vec<[Vec<f64>; 3]> {
    let base = &run.t_s;
    run.trace.vehicles.iter().map(|v| std::array::from_fn(|axis| resample(v.t_s(), column(v, axis), base))).collect()
}

/// The error of each pair of `leg` at each of `samples`, `positions_m` on the run's time base
/// (trace order); a pair without finite positions there counts nothing.
fn pair_errors(run: &Run, leg: &LegSummary, samples: &[usize], positions_m: &[[Vec<f64>; 3]]) -> Vec<f64> {
    let index = |name: &VehicleName| run.index(name);
    let mut errors = Vec::with_capacity(samples.len() * leg.pairs.len());
    for &i in samples {
        for pair in &leg.pairs {
            let (Some(a), Some(b)) = (index(&pair.pair[0]), index(&pair.pair[1])) else { continue };
            let d2: f64 = (0..3).map(|axis| (positions_m[a][axis][i] - positions_m[b][axis][i]).powi(2)).sum();
            let error = (d2.sqrt() - pair.desired_distance_m).abs();
            if error.is_finite() {
                errors.push(error);
            }
        }
    }
    errors
}

/// Largest and RMS of `values`; `None` for none (never 0).
fn max_rms(values: &[f64]) -> (Option<f64>, Option<f64>) {
    if values.is_empty() {
        return (None, None);
    }
    let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let rms = (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt();
    (Some(max), Some(rms))
}

/// The closest two vehicles came on the merged time base, which pair and when (flight time).
fn closest_approach(run: &Run) -> Option<MinSeparation> {
    let mut best: Option<MinSeparation> = None;
    for (pair, distances) in &run.all_pair_distances_m {
        for (i, &d) in distances.iter().enumerate() {
            if d.is_finite() && best.as_ref().is_none_or(|b| d < b.value_m) {
                best = Some(MinSeparation { value_m: d, pair: pair.clone(), t_s: run.t_s[i] });
            }
        }
    }
    best
}
