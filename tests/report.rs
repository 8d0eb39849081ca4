//! Integration tests of `formation::report`: synthetic runs written to a temporary
//! directory, reported as PNG and SVG, compared; bad traces give errors that name the line
//! and the column.

#[path = "common/scratch.rs"]
mod scratch;
#[path = "../src/report/synthetic.rs"]
mod synthetic;

use std::path::{Path, PathBuf};

use formation::report::{write_comparison, write_report, ImageFormat, ReportError, ReportOptions};
use scratch::Scratch;
use synthetic::SyntheticRun;

/// A fresh directory under the system temp dir, unique per test and per process, removed
/// when the test passes.
fn temp_dir(name: &str) -> Scratch {
    Scratch::temp(&format!("report-{name}"))
}

/// Width and height from a PNG's IHDR chunk, after checking the signature.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).expect("png readable");
    assert!(bytes.len() > 33, "{} is too short", path.display());
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{} signature", path.display());
    assert_eq!(&bytes[12..16], b"IHDR", "{} first chunk", path.display());
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

/// Width and height attributes of an SVG's root element.
fn svg_size(path: &Path) -> (u32, u32) {
    let text = std::fs::read_to_string(path).expect("svg readable");
    let start = text.find("<svg").unwrap_or_else(|| panic!("{} has no <svg", path.display()));
    assert!(
        text[..start].trim().is_empty() || text[..start].trim_start().starts_with("<?xml"),
        "{} starts with something else",
        path.display()
    );
    let root = &text[start..start + text[start..].find('>').expect("root element closes")];
    let attribute = |name: &str| -> u32 {
        let key = format!("{name}=\"");
        let at = root.find(&key).unwrap_or_else(|| panic!("no {name} in {root}")) + key.len();
        let end = root[at..].find('"').expect("attribute closes") + at;
        root[at..end].parse().expect("numeric size")
    };
    assert!(text.trim_end().ends_with("</svg>"), "{} is not closed", path.display());
    (attribute("width"), attribute("height"))
}

fn expected_size(path: &Path) -> (u32, u32) {
    match path.file_stem().and_then(|s| s.to_str()) {
        Some("separation") => (1200, 800),
        _ => (1600, 1000),
    }
}

#[test]
fn png_report_writes_every_file_at_the_expected_size() {
    let dir = temp_dir("png");
    SyntheticRun::default().write(&dir).expect("synthetic run");
    let written = write_report(&dir, &ReportOptions::default()).expect("report");
    let names: Vec<String> =
        written.iter().map(|p| p.file_name().expect("file").to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["formation.png", "position.png", "attitude.png", "separation.png", "errors.png", "report.md"]);
    for path in &written {
        assert!(path.starts_with(&dir), "{} outside the run dir", path.display());
        let size = std::fs::metadata(path).expect("written").len();
        if path.extension().is_some_and(|e| e == "png") {
            assert_eq!(png_size(path), expected_size(path), "{}", path.display());
            // A blank 1600×1000 PNG compresses to a few kB; plots with text are far larger.
            assert!(size > 20_000, "{} is only {size} bytes", path.display());
        }
    }
    let report = std::fs::read_to_string(dir.join("report.md")).expect("report.md");
    for needle in [
        "# Formation report: paper",
        "| guidance | gsmc |",
        "![",
        "(formation.png)",
        "(errors.png)",
        "position error rms (m)",
        "minimum separation | 1.16 m, vehicles 2–3 at t = 1.2 s",
        "Position of vehicle 1",
    ] {
        assert!(report.contains(needle), "report.md lacks `{needle}`:\n{report}");
    }
}

#[test]
fn svg_report_of_a_flight_without_wrench_and_another_vehicle() {
    let dir = temp_dir("svg");
    SyntheticRun { duration_s: 2.0, record_wrench: false, ..SyntheticRun::default() }
        .write(&dir)
        .expect("synthetic run");
    let options = ReportOptions { vehicle: Some(3.into()), format: ImageFormat::Svg };
    let written = write_report(&dir, &options).expect("report without force and torque");
    assert_eq!(written.len(), 6);
    for path in written.iter().filter(|p| p.extension().is_some_and(|e| e == "svg")) {
        assert_eq!(svg_size(path), expected_size(path), "{}", path.display());
    }
    let position = std::fs::read_to_string(dir.join("position.svg")).expect("position.svg");
    assert!(position.contains("force not recorded"));
    let attitude = std::fs::read_to_string(dir.join("attitude.svg")).expect("attitude.svg");
    assert!(attitude.contains("torque not recorded"));
    let report = std::fs::read_to_string(dir.join("report.md")).expect("report.md");
    // Rotors that were not recorded are "not measured", not "ideal" (what a flight shows).
    assert!(report.contains("(position.svg)") && report.contains("— (not measured)"), "{report}");
    assert!(!report.contains("(ideal)"), "{report}");
}

/// Makes the synthetic run in `dir` a flight of a 12 s mission that ended as `outcome` says
/// (an `outcome.json` as `fly` writes it).
fn as_flight(dir: &Path, outcome: &str) {
    let path = dir.join("summary.json");
    let mut summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    summary["source"] = "fly".into();
    summary["settings"]["duration_s"] = 12.0.into();
    std::fs::write(&path, summary.to_string()).unwrap();
    std::fs::write(dir.join("outcome.json"), outcome).unwrap();
}

#[test]
fn the_report_of_an_interrupted_or_stopped_flight_says_so_and_what_span_was_recorded() {
    let interrupted = temp_dir("interrupted");
    SyntheticRun { duration_s: 2.0, ..SyntheticRun::default() }.write(&interrupted).expect("run");
    as_flight(
        &interrupted,
        r#"{"outcome": "interrupted", "step": "mission", "hold": ["1 accepted", "2 accepted", "3 accepted"],
            "exit_status": 130, "recording_complete": true, "recording_problems": []}"#,
    );
    write_report(&interrupted, &ReportOptions::default()).expect("report");
    let report = std::fs::read_to_string(interrupted.join("report.md")).expect("report.md");
    for needle in [
        "**Outcome:** interrupted at t = 1.999 s (Ctrl-C or SIGTERM) during mission, the time of the trace's last row; every vehicle commanded to HOLD: 1 accepted, 2 accepted, 3 accepted.",
        "**Recorded:** t = 0 to 1.999 s (planned duration 12 s).",
        "| planned duration | 12 s |",
        "last recorded position (m)",
    ] {
        assert!(report.contains(needle), "report.md lacks `{needle}`:\n{report}");
    }
    assert!(!report.contains("| duration |"), "{report}");

    let stopped = temp_dir("stopped");
    SyntheticRun { duration_s: 1.5, ..SyntheticRun::default() }.write(&stopped).expect("run");
    as_flight(
        &stopped,
        r#"{"outcome": "vehicle-lost", "event": {"vehicle": 2, "reason": "position error 0.61 m > safety.max_position_error_m = 0.5 m",
            "age_s": 0.0, "detected_at_s": 1.25, "recovered_at_s": null, "kind": "safety-bound"}, "hold": [],
            "exit_status": 5, "recording_complete": false, "recording_problems": ["flight.tlog stopped: disk full"]}"#,
    );
    write_report(&stopped, &ReportOptions::default()).expect("report");
    let report = std::fs::read_to_string(stopped.join("report.md")).expect("report.md");
    let needle = "**Outcome:** stopped by a safety bound at t = 1.25 s (vehicle 2): position error 0.61 m > \
                  safety.max_position_error_m = 0.5 m; the recording is incomplete: flight.tlog stopped: disk full.";
    assert!(report.contains(needle), "report.md lacks `{needle}`:\n{report}");

    let simulated = temp_dir("simulated");
    SyntheticRun { duration_s: 2.5, seed: 7, ..SyntheticRun::default() }.write(&simulated).expect("run");
    let path = simulated.join("summary.json");
    let text = std::fs::read_to_string(&path).unwrap().replace(r#""source": "synthetic""#, r#""source": "simulate""#);
    std::fs::write(&path, text).unwrap();
    let dirs = [interrupted.to_path_buf(), stopped.to_path_buf(), simulated.to_path_buf()];
    let written = write_comparison(&dirs, &interrupted, ImageFormat::Svg).expect("compare");
    let table = std::fs::read_to_string(&written[1]).expect("compare.md");
    for needle in [
        "| outcome | interrupted at t = 1.999 s | stopped by a safety bound at t = 1.25 s (vehicle 2); recording incomplete | completed |",
        "| recorded span | t = 0 to 1.999 s | t = 0 to 1.499 s | t = 0 to 2.499 s |",
    ] {
        assert!(table.contains(needle), "compare.md lacks `{needle}`:\n{table}");
    }
}

#[test]
fn comparison_of_two_runs_writes_the_figure_and_the_table() {
    let a = temp_dir("compare-a");
    let b = temp_dir("compare-b");
    let out_root = temp_dir("compare-out");
    let out = out_root.join("nested");
    SyntheticRun { duration_s: 2.0, ..SyntheticRun::default() }.write(&a).expect("run a");
    SyntheticRun { duration_s: 2.5, seed: 7, ..SyntheticRun::default() }.write(&b).expect("run b");
    let written = write_comparison(&[a.to_path_buf(), b.to_path_buf()], &out, ImageFormat::Png).expect("compare");
    assert_eq!(written, vec![out.join("compare.png"), out.join("compare.md")]);
    assert_eq!(png_size(&written[0]), (1600, 1000));
    let table = std::fs::read_to_string(&written[1]).expect("compare.md");
    assert!(table.contains("gsmc / rotors / sign ("), "labels made unique:\n{table}");
    assert!(table.contains("![comparison](compare.png)"), "{table}");
    assert!(table.contains("shape error max"), "{table}");
    assert!(matches!(write_comparison(&[], Path::new("."), ImageFormat::Png), Err(ReportError::NoRuns)));
}

#[test]
fn a_run_in_a_world_reports_the_true_shape_error_beside_the_seen_one() {
    let world = temp_dir("world");
    let exact = temp_dir("exact");
    let out = temp_dir("world-compare");
    // The same run but for the estimates: 2 mm of seeded error on each axis of every sample.
    SyntheticRun { estimate_error_m: Some(0.002), ..SyntheticRun::default() }.write(&world).expect("run in a world");
    SyntheticRun::default().write(&exact).expect("exact run");
    for dir in [&world, &exact] {
        write_report(dir, &ReportOptions::default()).expect("report");
        assert!(std::fs::metadata(dir.join("errors.png")).expect("errors.png").len() > 20_000);
    }
    let report = std::fs::read_to_string(world.join("report.md")).expect("report.md");
    for needle in [
        "| shape error max, t ≥ t2 (seen) | 0.0061 m |",
        "| shape error rms, t ≥ t2 (seen) | 0.0021 m |",
        "| true shape error max, t ≥ t2 | 0.0052 m |",
        "| true shape error rms, t ≥ t2 | 0.0018 m |",
    ] {
        assert!(report.contains(needle), "report.md lacks `{needle}`:\n{report}");
    }
    let report = std::fs::read_to_string(exact.join("report.md")).expect("report.md");
    assert!(report.contains("| shape error max, t ≥ t2 | 0.0061 m |"), "{report}");
    assert!(!report.contains("true shape error") && !report.contains("(seen)"), "{report}");
    // The errors figure draws both shape errors, so it is not the exact run's.
    let figure = |dir: &Path| std::fs::read(dir.join("errors.png")).expect("errors.png");
    assert_ne!(figure(&world), figure(&exact));
    let written =
        write_comparison(&[world.to_path_buf(), exact.to_path_buf()], &out, ImageFormat::Png).expect("compare");
    let table = std::fs::read_to_string(&written[1]).expect("compare.md");
    assert!(table.contains("| true shape error max, t ≥ t2 (m) | 0.0052 | — |"), "{table}");
}

#[test]
fn a_non_numeric_cell_is_reported_with_its_line_and_column() {
    let dir = temp_dir("bad-cell");
    let run = SyntheticRun { duration_s: 0.1, ..SyntheticRun::default() };
    run.write(&dir).expect("synthetic run");
    let text = run.trace_csv();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    // Line 5 of the file (index 4): replace the ref_z_m cell, field 17.
    let mut cells: Vec<String> = lines[4].split(',').map(str::to_string).collect();
    cells[17] = "1O.0".to_string();
    lines[4] = cells.join(",");
    std::fs::write(dir.join("trace.csv"), lines.join("\n")).expect("write bad trace");
    let error = write_report(&dir, &ReportOptions::default()).expect_err("bad cell");
    match &error {
        ReportError::Csv { line, column, .. } => {
            assert_eq!(*line, 5);
            assert_eq!(column, "ref_z_m");
        }
        other => panic!("expected a CSV error, got {other:?}"),
    }
    let message = error.to_string();
    assert!(message.contains("line 5") && message.contains("ref_z_m") && message.contains("1O.0"), "{message}");
}

#[test]
fn a_missing_column_is_named() {
    let dir = temp_dir("missing-column");
    let run = SyntheticRun { duration_s: 0.1, ..SyntheticRun::default() };
    run.write(&dir).expect("synthetic run");
    let text = run.trace_csv().replacen("cmd_p2", "cmd_pp", 1);
    std::fs::write(dir.join("trace.csv"), text).expect("write trace");
    let error = write_report(&dir, &ReportOptions::default()).expect_err("missing column");
    assert!(matches!(&error, ReportError::MissingColumn { column, .. } if column == "cmd_p2"), "{error:?}");
    assert!(error.to_string().contains("`cmd_p2`"), "{error}");
}

#[test]
fn missing_files_unknown_vehicles_and_bad_summaries_are_clear_errors() {
    let dir = temp_dir("errors");
    let error = write_report(&dir, &ReportOptions::default()).expect_err("no files");
    assert!(matches!(&error, ReportError::Io { path, .. } if path.ends_with("summary.json")), "{error:?}");

    let run = SyntheticRun { duration_s: 0.1, ..SyntheticRun::default() };
    run.write(&dir).expect("synthetic run");
    let options = ReportOptions { vehicle: Some(9.into()), ..ReportOptions::default() };
    let error = write_report(&dir, &options).expect_err("no vehicle 9");
    assert!(error.to_string().contains("vehicle 9") && error.to_string().contains("1, 2, 3"), "{error}");

    std::fs::write(dir.join("summary.json"), r#"{"pairs": []}"#).expect("summary");
    let error = write_report(&dir, &ReportOptions::default()).expect_err("no t2_s");
    assert!(matches!(&error, ReportError::Json { .. }) && error.to_string().contains("t2_s"), "{error}");
    std::fs::write(dir.join("summary.json"), r#"{"t2_s": 3, "pairs": [{"pair": [1, 4], "desired_distance_m": 2}]}"#)
        .expect("summary");
    let error = write_report(&dir, &ReportOptions::default()).expect_err("no vehicle 4");
    assert!(error.to_string().contains("vehicle 4"), "{error}");

    // A bare summary (only the geometry) still gives a full report.
    std::fs::write(dir.join("summary.json"), r#"{"t2_s": 3, "pairs": []}"#).expect("summary");
    write_report(&dir, &ReportOptions::default()).expect("minimal summary is enough");
}

/// The paper-sized report (12 s, 3 vehicles, 1 kHz: 36 000 rows), timed. Run it with
/// `cargo test --release --test report -- --ignored --nocapture`; with
/// `FORMATION_REPORT_KEEP=DIR` the runs and their reports stay in DIR for a look.
#[test]
#[ignore = "timing and images for a person to look at; run in release"]
fn paper_sized_report_timing() {
    let keep = std::env::var_os("FORMATION_REPORT_KEEP").map(PathBuf::from);
    // Held to the end: without FORMATION_REPORT_KEEP the runs are removed when it passes.
    let held = keep.is_none().then(|| temp_dir("paper-sized"));
    let root = keep.or_else(|| held.as_ref().map(|s| s.to_path_buf())).expect("a directory");
    let paper = root.join("paper");
    let flight = root.join("no-wrench");
    SyntheticRun { duration_s: 12.0, ..SyntheticRun::default() }.write(&paper).expect("paper-sized run");
    SyntheticRun {
        duration_s: 12.0,
        record_wrench: false,
        seed: 3,
        guidance: "pd",
        error_scale: 30.0,
        ..SyntheticRun::default()
    }
    .write(&flight)
    .expect("run without wrench");
    for format in [ImageFormat::Png, ImageFormat::Svg] {
        let options = ReportOptions { format, ..ReportOptions::default() };
        let start = std::time::Instant::now();
        write_report(&paper, &options).expect("report");
        println!("write_report, 36 000 rows, {format}: {:.3} s", start.elapsed().as_secs_f64());
    }
    write_report(&flight, &ReportOptions::default()).expect("report without wrench");
    let start = std::time::Instant::now();
    write_comparison(&[paper, flight], &root.join("compare"), ImageFormat::Png).expect("comparison");
    println!("write_comparison, 2 × 36 000 rows: {:.3} s", start.elapsed().as_secs_f64());
    let long = root.join("long");
    SyntheticRun { duration_s: 34.0, ..SyntheticRun::default() }.write(&long).expect("102 000-row run");
    let start = std::time::Instant::now();
    write_report(&long, &ReportOptions::default()).expect("long report");
    println!("write_report, 102 000 rows, png: {:.3} s", start.elapsed().as_secs_f64());
}
