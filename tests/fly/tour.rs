//! config/tour.toml, a mission in three legs (a line at 5 m, 20 m north while the line turns
//! 90° rigidly, a square), flown over real UDP in lockstep with the built-in SITL by the law
//! and rate the mission names (discrete-gsmc at 1 kHz), then landed: every leg holds its
//! shape within 5 mm and within 2 mm of the offline `simulate`'s same leg, and during the
//! rigid turn every pair distance of the flight stays within 2 mm of its reference's.

use std::path::Path;

use formation::daemon::FlyOutcome;
use formation::mission::{Mission, OnComplete};
use formation::record::{TraceFormat, TraceWriter};
use formation::simulate::{self, SimulationOptions};
use formation::sitl_world::SitlOptions;
use nalgebra::Vector3;

use crate::common;

/// One step of a trace: every vehicle's measured and reference position, mission order.
struct Step {
    t_s: f64,
    positions_m: Vec<Vector3<f64>>,
    references_m: Vec<Vector3<f64>>,
}

/// The steps of a `trace.csv` of `vehicles` vehicles (rows of one step are consecutive, one
/// per vehicle, in the mission's order).
fn read_steps(path: &Path, vehicles: usize) -> Vec<Step> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let column = |name: &str| header.iter().position(|c| *c == name).unwrap_or_else(|| panic!("no column {name}"));
    let t = column("t_s");
    let at = ["x_m", "y_m", "z_m"].map(column);
    let reference = ["ref_x_m", "ref_y_m", "ref_z_m"].map(column);
    let rows: Vec<Vec<f64>> =
        lines.map(|line| line.split(',').map(|cell| cell.parse().unwrap_or(f64::NAN)).collect()).collect();
    assert_eq!(rows.len() % vehicles, 0, "{} rows for {vehicles} vehicles", rows.len());
    let vector = |row: &[f64], columns: [usize; 3]| Vector3::new(row[columns[0]], row[columns[1]], row[columns[2]]);
    rows.chunks(vehicles)
        .map(|step| {
            assert!(step.iter().all(|row| row[t] == step[0][t]), "a step's rows at one time");
            Step {
                t_s: step[0][t],
                positions_m: step.iter().map(|row| vector(row, at)).collect(),
                references_m: step.iter().map(|row| vector(row, reference)).collect(),
            }
        })
        .collect()
}

/// Every pair `(i, j)`, `i < j`, of `n` vehicles.
fn pairs(n: usize) -> Vec<(usize, usize)> {
    (0..n).flat_map(|i| (i + 1..n).map(move |j| (i, j))).collect()
}

/// Leg `k`'s shape error from the trace: the largest `|‖r_i − r_j‖ − ‖ř_i − ř_j‖|` over its
/// pairs (`ř` its shape's offsets) and its steps from its `t2` to its end, m.
fn leg_shape_error_max_m(mission: &Mission, steps: &[Step], k: usize) -> f64 {
    let leg = &mission.legs[k];
    let window = leg.shape_from_s()..mission.leg_end_s(k, mission.fly.duration_s);
    let pairs = pairs(leg.shape.len());
    let mut max_m = 0.0f64;
    let mut counted = 0;
    for step in steps.iter().filter(|s| window.contains(&s.t_s)) {
        for &(i, j) in &pairs {
            let desired_m = (leg.shape[i].offset_m - leg.shape[j].offset_m).norm();
            max_m = max_m.max(((step.positions_m[i] - step.positions_m[j]).norm() - desired_m).abs());
        }
        counted += 1;
    }
    // A 1 kHz trace has a step every millisecond of the window.
    let expected = (window.end - window.start) * 1e3;
    assert!((counted as f64 - expected).abs() <= 1.0, "leg {k}: {counted} steps in {window:?}");
    max_m
}

/// The largest deviation over the steps of leg `k` of a pair distance from its reference's,
/// `|‖r_i − r_j‖ − ‖r̂_i − r̂_j‖|`, m; and of the reference's from the leg's shape, m.
fn pair_distance_deviations_m(mission: &Mission, steps: &[Step], k: usize) -> (f64, f64) {
    let leg = &mission.legs[k];
    let window = leg.start_s..mission.leg_end_s(k, mission.fly.duration_s);
    let (mut flown_m, mut reference_m) = (0.0f64, 0.0f64);
    for step in steps.iter().filter(|s| window.contains(&s.t_s)) {
        for (i, j) in pairs(leg.shape.len()) {
            let planned_m = (step.references_m[i] - step.references_m[j]).norm();
            flown_m = flown_m.max(((step.positions_m[i] - step.positions_m[j]).norm() - planned_m).abs());
            let desired_m = (leg.shape[i].offset_m - leg.shape[j].offset_m).norm();
            reference_m = reference_m.max((planned_m - desired_m).abs());
        }
    }
    (flown_m, reference_m)
}

/// `summary.json`'s `legs[].shape_error_max_m`, m, each leg checked to start where the
/// mission's does.
fn summary_leg_maxima_m(summary: &serde_json::Value, mission: &Mission) -> Vec<f64> {
    let legs = summary["legs"].as_array().unwrap_or_else(|| panic!("no legs in {summary}"));
    assert_eq!(legs.len(), mission.legs.len(), "{summary}");
    legs.iter()
        .zip(&mission.legs)
        .enumerate()
        .map(|(k, (leg, spec))| {
            assert_eq!(leg["index"], k, "{leg}");
            assert_eq!(leg["t_start_s"].as_f64(), Some(spec.start_s), "{leg}");
            assert_eq!(leg["shape_from_s"].as_f64(), Some(spec.shape_from_s()), "{leg}");
            leg["shape_error_max_m"].as_f64().unwrap_or_else(|| panic!("leg {k} has no shape error: {leg}"))
        })
        .collect()
}

/// `path`'s JSON.
fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The flight completed (outcome.json) and left every vehicle on the ground, disarmed.
fn assert_completed_and_landed(flown: &common::Flown) {
    assert!(matches!(flown.report.outcome, FlyOutcome::Completed { .. }), "{}", flown.report.outcome);
    let outcome = json(&flown.report.out_dir.join("outcome.json"));
    let ended = (outcome["outcome"].as_str(), outcome["exit_status"].as_i64());
    assert_eq!(ended, (Some("completed"), Some(0)), "{outcome}");
    for v in &flown.vehicles {
        assert!(v.landed && !v.armed, "vehicle {} landed {}, armed {}", v.system_id, v.landed, v.armed);
    }
}

/// Each leg's shape error max of the flight (`flown_m`, its summary's) within 5 mm, within
/// 2 mm of the offline run's (`offline_m`), and the trace's own figure.
fn assert_legs_hold_their_shapes(mission: &Mission, steps: &[Step], flown_m: &[f64], offline_m: &[f64]) {
    for k in 0..mission.legs.len() {
        let traced_m = leg_shape_error_max_m(mission, steps, k);
        let (flown_mm, offline_mm, traced_mm) = (flown_m[k] * 1e3, offline_m[k] * 1e3, traced_m * 1e3);
        eprintln!(
            "leg {k}: shape error max {flown_mm:.3} mm flown ({traced_mm:.3} in the trace), {offline_mm:.3} offline"
        );
        assert!(flown_m[k] <= 5e-3, "leg {k}: shape error {flown_mm} mm");
        assert!((flown_m[k] - offline_m[k]).abs() <= 2e-3, "leg {k}: {flown_mm} mm flown, {offline_mm} mm offline");
        // In lockstep each tick's samples are of its instant: the summary measures the trace's rows.
        assert!((traced_m - flown_m[k]).abs() <= 1e-4, "leg {k}: {traced_mm} mm traced, {flown_mm} mm summarised");
    }
}

#[test]
fn the_tour_flown_in_lockstep_holds_every_leg_and_the_rigid_turn_within_millimetres() {
    let _alone = common::alone();
    let started = std::time::Instant::now();
    let mission = common::mission("tour.toml");
    assert_eq!(mission.fly.on_complete, OnComplete::Land);
    let offline =
        simulate::run(&mission, &SimulationOptions::from_mission(&mission), None::<&mut TraceWriter<std::io::Sink>>)
            .unwrap();
    let offline_m = summary_leg_maxima_m(&serde_json::to_value(&offline).unwrap(), &mission);

    let sitl = SitlOptions { lockstep: true, ..SitlOptions::ephemeral() };
    let flown = common::fly(&mission, sitl, |options| options.trace_format = TraceFormat::Csv, |_| {}, "fly-tour");
    assert_completed_and_landed(&flown);
    let flown_m = summary_leg_maxima_m(&json(&flown.report.out_dir.join("summary.json")), &mission);
    let steps = read_steps(&flown.report.out_dir.join("trace.csv"), mission.vehicles.len());
    assert_legs_hold_their_shapes(&mission, &steps, &flown_m, &offline_m);

    let (deviation_m, reference_m) = pair_distance_deviations_m(&mission, &steps, 1);
    eprintln!(
        "the rigid turn: pair distances within {:.3} mm of the reference's, the reference's within {reference_m:.1e} m \
         of the line's",
        deviation_m * 1e3
    );
    assert!(deviation_m <= 2e-3, "a pair distance {} mm off its reference in the turn", deviation_m * 1e3);
    // A rigid leg turns its offsets with the formation: its reference keeps the line's distances.
    assert!(reference_m < 1e-9, "the reference's pair distances move by {reference_m} m in the rigid turn");
    eprintln!("the tour's test took {:.1} s", started.elapsed().as_secs_f64());
}
