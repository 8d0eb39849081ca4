//! Tests of the report of a paused flight: a trace written by the writers as `fly` writes it
//! (the mission clock columns, from a real [`TimeWarp`]) is read back with its clock, its
//! paused interval found, shaded and listed, its leg markers moved to the flight times the
//! clock reached them; a `simulate` trace has no clock columns and reports as before.

use std::path::{Path, PathBuf};

use formation_physics::plant::RigidBodyState;
use nalgebra::{UnitQuaternion, Vector3, Vector6};

use super::plot::{render_rgb, Figure};
use super::run::Run;
use super::synthetic::SyntheticRun;
use super::{register_font, write_report, ReportOptions};
use crate::guidance::Command;
use crate::record::{self, TraceFile, TraceFormat, TraceMetadata, TraceRow, TraceSettings, TraceSink, FLY_SOURCE};
use crate::shaper::warp::{ClockSample, TimeWarp};
use crate::shaper::Reference;

/// Rows per vehicle per second of the test traces: one row is 20 ms.
const RATE_HZ: f64 = 50.0;
/// Flight time recorded, s.
const FLIGHT_S: f64 = 10.0;

/// The operator's pause: the clock ramps 1 → 0 over [2, 3] s, stands, ramps 0 → 1 over
/// [5, 6] s; mission time is then 3 s behind flight time.
fn paused_warp() -> TimeWarp {
    let mut warp = TimeWarp::default();
    warp.ramp_to(2.0, 0.0, 1.0).expect("the pause ramps");
    warp.ramp_to(5.0, 1.0, 1.0).expect("the resume ramps");
    warp
}

/// The delta shape of the synthetic run (its desired distances), m.
const OFFSETS_M: [[f64; 3]; 3] =
    [[0.0, 0.0, 0.0], [std::f64::consts::SQRT_2, -std::f64::consts::SQRT_2, 0.0], [-2.0, 0.0, 0.0]];

/// A scratch directory of its own for `name`.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("formation-paused-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// Writes [`FLIGHT_S`] of three vehicles flying the shape east at 0.5 m/s of mission time,
/// each 1 mm off its reference, with `clock`'s samples (`None`: a `simulate` trace, written
/// as `simulate` writes it), and the summary of a mission of two legs, the second from
/// mission time 4 s, over 7 s of mission time.
fn write_run(dir: &Path, format: TraceFormat, clock: Option<&TimeWarp>) {
    let settings = TraceSettings { format, rate_hz: None, wrench: clock.is_none(), truth: false, networks: false };
    let source = if clock.is_some() { FLY_SOURCE } else { "simulate" };
    let metadata = TraceMetadata { source: source.to_owned(), ..TraceMetadata::default() };
    let mut trace = TraceFile::create(dir, &settings, &metadata).expect("trace created");
    let rows = (FLIGHT_S * RATE_HZ) as u32;
    for k in 0..=rows {
        let t_s = f64::from(k) / RATE_HZ;
        let sample = clock.map_or(ClockSample::unwarped(t_s), |warp| warp.at(t_s));
        for (index, offset) in OFFSETS_M.iter().enumerate() {
            let at = Vector3::new(offset[0] + 0.5 * sample.tau_s, offset[1], 10.0);
            let reference = Reference {
                position_m: at,
                velocity_mps: Vector3::new(0.5 * sample.rho, 0.0, 0.0),
                acceleration_mps2: Vector3::zeros(),
                attitude: UnitQuaternion::identity(),
                angular_velocity_radps: Vector3::zeros(),
                angular_acceleration_radps2: Vector3::zeros(),
            };
            let state = RigidBodyState::at_rest(at + Vector3::new(0.0, 1e-3, 0.0), UnitQuaternion::identity());
            let command = Command { position_m: at, attitude_mrp: Vector3::zeros(), sliding: Vector6::zeros() };
            trace
                .write(&TraceRow {
                    network: None,
                    t_s,
                    vehicle: index as u8 + 1,
                    state: &state,
                    reference: &reference,
                    command: &command,
                    wrench: None,
                    sliding: Some(&command.sliding),
                    true_position: None,
                    clock: clock.map(|_| sample),
                })
                .expect("row written");
        }
    }
    trace.close().expect("trace closed");
    let summary =
        SyntheticRun { duration_s: 7.0, rate_hz: RATE_HZ, ..SyntheticRun::default() }.summary_json_two_legs(4.0, 0.0);
    std::fs::write(dir.join("summary.json"), summary).expect("summary written");
}

/// Within one row's time (20 ms).
fn within_a_row(got: f64, want: f64) -> bool {
    (got - want).abs() <= 1.0 / RATE_HZ + 1e-9
}

#[test]
fn a_paused_flight_reads_back_its_clock_in_both_formats() {
    let warp = paused_warp();
    for format in [TraceFormat::Csv, TraceFormat::Parquet] {
        let dir = scratch(&format!("clock-{format}"));
        write_run(&dir, format, Some(&warp));
        let run = Run::load(&dir).expect("the run loads");
        let vehicle = &run.trace.vehicles[1];
        let (tau_s, rho) = (vehicle.mission_time_s(), vehicle.clock_rate());
        for (i, &t_s) in vehicle.t_s().iter().enumerate() {
            let written = warp.at(t_s);
            assert_eq!(tau_s[i], written.tau_s, "{format}: τ at {t_s} s is f64 in both formats");
            let stored = match format {
                TraceFormat::Csv => written.rho,
                TraceFormat::Parquet => f64::from(written.rho as f32),
            };
            assert_eq!(rho[i], stored, "{format}: ρ at {t_s} s");
        }
        // The pause ramps from 2 s: the first row below rate 1 is the next one, 2.02 s; the
        // resume ends at 6 s, the first row back at 1.
        assert_eq!(run.clock.paused_s().len(), 1, "{format}");
        let [from, to] = run.clock.paused_s()[0];
        assert!(within_a_row(from, 2.0) && within_a_row(to, 6.0), "{format}: paused {from}..{to} s");
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn a_paused_flight_draws_its_legs_at_the_flight_times_the_clock_reached_them() {
    let dir = scratch("legs");
    write_run(&dir, TraceFormat::Parquet, Some(&paused_warp()));
    let run = Run::load(&dir).expect("the run loads");
    // Mission time 3 s (leg 0's t2) is reached at the end of the resume, 6 s; leg 1 starts at
    // mission time 4 s, flight time 7 s; its t2 at 4.5 s, flight time 7.5 s.
    let cases = [(3.0, 6.0), (4.0, 7.0), (4.5, 7.5), (1.0, 1.0)];
    for (tau_s, t_s) in cases {
        let flight_s = run.clock.flight_time_s(tau_s);
        assert!(within_a_row(flight_s, t_s), "mission time {tau_s} s at flight time {flight_s} s, not {t_s} s");
    }
    // The desired distances step at leg 1's start in flight time.
    let (times_s, _) = &run.pair_desired_m[0];
    assert!(within_a_row(times_s[1], 7.0), "{times_s:?}");
    // The shape error of leg 0 covers the flight up to 7 s, the stop included.
    let before = run.t_s.partition_point(|&t| t < 6.9);
    assert!(run.shape_error_m[..before].iter().all(|e| *e < 0.01), "leg 0 flown to its shape");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Pixels of the paused band's grey (the light grey at 30 % on white), as a fraction of the
/// image.
fn band_fraction(figure: &Figure<'_>) -> f64 {
    let (rgb, _) = render_rgb(figure).expect("figure renders");
    let grey = |p: &[u8]| p[0] == p[1] && p[1] == p[2] && (224..=228).contains(&p[0]);
    rgb.chunks_exact(3).filter(|p| grey(p)).count() as f64 / (rgb.len() / 3) as f64
}

#[test]
fn a_paused_flight_is_shaded_and_listed_and_a_simulate_run_is_not() {
    register_font().expect("font registers");
    let (paused_dir, simulate_dir) = (scratch("report"), scratch("simulate"));
    write_run(&paused_dir, TraceFormat::Csv, Some(&paused_warp()));
    write_run(&simulate_dir, TraceFormat::Csv, None);
    let paused = Run::load(&paused_dir).expect("the paused run loads");
    let simulate = Run::load(&simulate_dir).expect("the simulate run loads");
    // The band spans 4 s of the 10 s axis over the plot's height: a fifth of the image.
    let shaded = band_fraction(&Figure::Separation(&paused));
    let unshaded = band_fraction(&Figure::Separation(&simulate));
    assert!(shaded > 0.15 && unshaded < 0.01, "band: {shaded} paused, {unshaded} simulate");
    assert!(band_fraction(&Figure::Position(&paused, 0)) > 0.1, "every time panel is shaded");

    let written = write_report(&paused_dir, &ReportOptions::default()).expect("report written");
    assert!(written.iter().all(|path| path.exists()), "{written:?}");
    assert!(paused_dir.join("position.png").exists());
    let text = std::fs::read_to_string(paused_dir.join("report.md")).expect("report.md");
    assert!(text.contains("**Paused (clock rate below 1):** 2.02–6.00 s of flight time"), "{text}");

    write_report(&simulate_dir, &ReportOptions::default()).expect("report written");
    let text = std::fs::read_to_string(simulate_dir.join("report.md")).expect("report.md");
    assert!(!text.contains("Paused"), "{text}");
    assert!(simulate.clock.paused_s().is_empty());
    assert_eq!(simulate.clock.flight_time_s(4.0), 4.0, "a simulate run's leg times are its times");
    let header = std::fs::read_to_string(simulate_dir.join("trace.csv")).expect("trace.csv");
    assert_eq!(header.lines().next(), Some(record::TRACE_HEADER), "a simulate trace has no clock columns");
    let _ = std::fs::remove_dir_all(&paused_dir);
    let _ = std::fs::remove_dir_all(&simulate_dir);
}

#[test]
fn a_simulate_parquet_trace_has_no_clock_columns_and_a_flight_has_both() {
    for (clock, expected) in [(None, None), (Some(paused_warp()), Some(["tau_s", "clock_rate"]))] {
        let dir = scratch(&format!("schema-{}", clock.is_some()));
        write_run(&dir, TraceFormat::Parquet, clock.as_ref());
        let file = std::fs::File::open(dir.join("trace.parquet")).expect("trace.parquet");
        let builder = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).expect("parquet");
        let names: Vec<&str> = builder.schema().fields().iter().map(|f| f.name().as_str()).collect();
        match expected {
            None => {
                assert_eq!(names.len(), 40, "{names:?}");
                assert_eq!(names.last(), Some(&"s6"));
            }
            Some(clock_columns) => {
                // A flight: no wrench, the clock after s6.
                assert_eq!(names.len(), 36, "{names:?}");
                assert_eq!(names[34..], clock_columns);
                let schema = builder.schema();
                let data_type = |name: &str| schema.field_with_name(name).expect("a clock column").data_type().clone();
                assert_eq!(data_type("tau_s"), arrow_schema::DataType::Float64);
                assert_eq!(data_type("clock_rate"), arrow_schema::DataType::Float32);
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
