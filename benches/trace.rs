//! Trace writing and reading at flight scale: 254 vehicles × 60 s at 100 Hz (1.524 M rows),
//! written through [`TraceFile`] as the flight recorder writes it (no wrench columns), as
//! Parquet (with its crash copy, `trace.parts/`) and as CSV; then `report` on each. Prints the
//! size on disk, the write cost per row and per 254-vehicle tick, the writer's peak memory,
//! and the report time, as the range over `FORMATION_TRACE_BENCH_REPEAT` runs (default 3);
//! then what the crash copy costs: the write time and the process's CPU time with it and
//! with the Parquet writer alone, and the size of the parts a flight closes every 2 s. Rows imitate a flight: smooth paths with
//! millimetre noise, a chattering command (the GSMC's sign switching) and a sliding variable
//! near zero.
//!
//! `cargo bench --bench trace` (release); `FORMATION_TRACE_BENCH_KEEP=DIR` keeps the runs.
#![allow(missing_docs)]

#[path = "../src/report/synthetic.rs"]
mod synthetic;

use std::path::{Path, PathBuf};
use std::time::Instant;

use formation::guidance::Command;
use formation::record::{
    ParquetTraceWriter, TraceColumns, TraceFile, TraceFormat, TraceMetadata, TraceParts, TraceRow, TraceSettings,
    TraceSink, PARTS_DIR,
};
use formation::report::{write_report, ReportOptions};
use formation::shaper::Reference;
use formation_sitl::plant::RigidBodyState;
use nalgebra::{UnitQuaternion, Vector3, Vector6};
use synthetic::Rng;

const VEHICLES: u8 = 254;
const RATE_HZ: f64 = 100.0;
const DURATION_S: f64 = 60.0;

/// Writes every row of the synthetic flight to `sink`; returns the seconds spent in `write`.
fn write_flight<S: TraceSink>(sink: &mut S, mut on_tick: impl FnMut(&S)) -> f64 {
    let mut rng = Rng(0x00c0_ffee);
    let steps = (DURATION_S * RATE_HZ) as u32;
    let mut spent_s = 0.0;
    for step in 0..steps {
        let t_s = f64::from(step) / RATE_HZ;
        let mut rows = Vec::with_capacity(usize::from(VEHICLES));
        for v in 0..VEHICLES {
            let k = f64::from(v);
            let centre = Vector3::new(20.0 * (k % 16.0), 20.0 * (k / 16.0).floor(), 10.0);
            let path = Vector3::new(5.0 * (0.1 * t_s).sin(), 5.0 * (0.1 * t_s).cos(), 0.02 * t_s);
            let attitude = UnitQuaternion::from_euler_angles(0.05 * (t_s + k).sin(), 0.05 * (t_s + k).cos(), 0.1 * t_s);
            let reference = Reference {
                position_m: centre + path,
                velocity_mps: Vector3::new(0.5 * (0.1 * t_s).cos(), -0.5 * (0.1 * t_s).sin(), 0.02),
                acceleration_mps2: Vector3::zeros(),
                attitude,
                angular_velocity_radps: Vector3::new(0.0, 0.0, 0.1),
                angular_acceleration_radps2: Vector3::zeros(),
            };
            let noise = Vector3::new(rng.unit() - 0.5, rng.unit() - 0.5, rng.unit() - 0.5) * 2e-3;
            let state = RigidBodyState {
                position_m: reference.position_m + noise,
                velocity_mps: reference.velocity_mps + noise * 10.0,
                attitude: attitude
                    * UnitQuaternion::from_euler_angles((rng.unit() - 0.5) * 1e-3, (rng.unit() - 0.5) * 1e-3, 0.0),
                angular_velocity_radps: reference.angular_velocity_radps + noise * 5.0,
            };
            let sign = |rng: &mut Rng| if rng.unit() < 0.5 { -1.0 } else { 1.0 };
            let command = Command {
                position_m: reference.position_m + Vector3::new(sign(&mut rng), sign(&mut rng), sign(&mut rng)) * 1.2,
                attitude_mrp: Vector3::new(sign(&mut rng), sign(&mut rng), sign(&mut rng)) * 0.4,
                sliding: Vector6::from_fn(|_, _| (rng.unit() - 0.5) * 1e-3),
            };
            rows.push((state, reference, command));
        }
        let start = Instant::now();
        for (v, (state, reference, command)) in rows.iter().enumerate() {
            let row = TraceRow {
                network: None,
                t_s,
                vehicle: v as u8 + 1,
                state,
                reference,
                command,
                wrench: None,
                sliding: Some(&command.sliding),
                true_position: None,
                clock: None,
            };
            sink.write(&row).expect("row written");
        }
        spent_s += start.elapsed().as_secs_f64();
        on_tick(sink);
    }
    let start = Instant::now();
    sink.close().expect("trace closed");
    spent_s + start.elapsed().as_secs_f64()
}

/// CPU time of this process so far (every thread, user and system), s, from
/// `/proc/self/stat` (clock ticks of 10 ms); `NaN` where there is none.
fn cpu_s() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return f64::NAN };
    // The fields after the command name, which is in parentheses: utime and stime are the
    // 12th and 13th of them.
    let fields: Vec<&str> = stat.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|f| f.parse::<f64>().ok()).unwrap_or(f64::NAN);
    (ticks(11) + ticks(12)) / 100.0
}

/// A [`TraceParts`] as a sink whose part closes every 200 ticks (2 s of the flight): the
/// crash copy a real-time flight leaves, however fast the bench writes it.
struct PartsEvery2s {
    parts: TraceParts,
    rows: u64,
}

impl TraceSink for PartsEvery2s {
    fn write(&mut self, row: &TraceRow<'_>) -> std::io::Result<()> {
        let tick = (row.t_s * RATE_HZ).round() as u64;
        if row.vehicle == 1 && tick > 0 && tick % 200 == 0 {
            self.parts.publish()?;
        }
        self.rows += 1;
        self.parts.write(row)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }

    fn close(&mut self) -> std::io::Result<()> {
        self.parts.keep()
    }

    fn rows(&self) -> u64 {
        self.rows
    }
}

/// Bytes of the files in `dir`, and their number.
fn dir_size(dir: &Path) -> (u64, usize) {
    let entries: Vec<u64> =
        std::fs::read_dir(dir).expect("parts").map(|e| e.expect("entry").metadata().expect("size").len()).collect();
    (entries.iter().sum(), entries.len())
}

/// What the crash copy costs: the Parquet writer alone against [`TraceFile`] (trace and
/// copy), in write time and in CPU time; and the size of a flight's parts, against
/// `trace.parquet`'s.
fn crash_copy_cost(root: &Path, repeat: usize, trace_bytes: u64) {
    let mut alone = (Vec::new(), Vec::new());
    let mut copied = (Vec::new(), Vec::new());
    let settings =
        TraceSettings { format: TraceFormat::Parquet, rate_hz: None, wrench: false, truth: false, networks: false };
    for _ in 0..repeat {
        let file = std::fs::File::create(root.join("alone.parquet")).expect("file");
        let mut writer =
            ParquetTraceWriter::new(file, &TraceMetadata::default(), TraceColumns::default()).expect("writer");
        let cpu = cpu_s();
        alone.0.push(write_flight(&mut writer, |_| {}));
        alone.1.push(cpu_s() - cpu);
        let dir = root.join("copied");
        std::fs::create_dir_all(&dir).expect("run dir");
        let mut file = TraceFile::create(&dir, &settings, &TraceMetadata::default()).expect("trace created");
        let cpu = cpu_s();
        copied.0.push(write_flight(&mut file, |_| {}));
        copied.1.push(cpu_s() - cpu);
    }
    println!(
        "crash copy: write {} s with it, {} s with the Parquet writer alone; CPU {} s with it, {} s alone",
        range(&copied.0),
        range(&alone.0),
        range(&copied.1),
        range(&alone.1)
    );
    let dir = root.join("parts");
    std::fs::create_dir_all(&dir).expect("run dir");
    let parts = TraceParts::create(&dir, &TraceMetadata::default(), TraceColumns::default()).expect("parts");
    write_flight(&mut PartsEvery2s { parts, rows: 0 }, |_| {});
    let (bytes, count) = dir_size(&dir.join(PARTS_DIR));
    println!(
        "crash copy: {count} parts of 2 s, {:.1} MB ({:+.1} % of trace.parquet's {:.1} MB)",
        bytes as f64 / 1e6,
        (bytes as f64 / trace_bytes as f64 - 1.0) * 100.0,
        trace_bytes as f64 / 1e6
    );
}

/// The summary of the synthetic flight: a line formation of neighbours 20 m apart.
fn write_summary(dir: &Path) {
    let ids: Vec<String> = (1..=VEHICLES).map(|v| v.to_string()).collect();
    let pairs: Vec<String> =
        (1..VEHICLES).map(|v| format!(r#"{{"pair": [{v}, {}], "desired_distance_m": 20.0}}"#, v + 1)).collect();
    let text = format!(
        r#"{{"mission": "bench-254", "source": "fly", "t2_s": 3.0, "trace_format": "", "vehicle_ids": [{}], "pairs": [{}]}}"#,
        ids.join(", "),
        pairs.join(", ")
    );
    std::fs::write(dir.join("summary.json"), text).expect("summary written");
}

fn range(values: &[f64]) -> String {
    let min = values.iter().copied().fold(f64::INFINITY, f64::min);
    let max = values.iter().copied().fold(0.0, f64::max);
    format!("{min:.3}–{max:.3}")
}

fn main() {
    let keep = std::env::var_os("FORMATION_TRACE_BENCH_KEEP").map(PathBuf::from);
    let root = keep
        .clone()
        .unwrap_or_else(|| std::env::temp_dir().join(format!("formation-trace-bench-{}", std::process::id())));
    let repeat: usize =
        std::env::var("FORMATION_TRACE_BENCH_REPEAT").ok().and_then(|r| r.parse().ok()).unwrap_or(3).max(1);
    let rows = f64::from(VEHICLES) * DURATION_S * RATE_HZ;
    let ticks = DURATION_S * RATE_HZ;
    let mut parquet_bytes = 0;
    for format in [TraceFormat::Parquet, TraceFormat::Csv] {
        let dir = root.join(format.to_string());
        std::fs::create_dir_all(&dir).expect("run dir");
        let mut write_s = Vec::new();
        for _ in 0..repeat {
            let settings = TraceSettings { format, rate_hz: None, wrench: false, truth: false, networks: false };
            let mut file = TraceFile::create(&dir, &settings, &TraceMetadata::default()).expect("trace created");
            write_s.push(write_flight(&mut file, |_| {}));
        }
        let path = dir.join(format.file_name());
        let size = std::fs::metadata(&path).expect("written").len();
        if format == TraceFormat::Parquet {
            parquet_bytes = size;
        }
        let per_row_us: Vec<f64> = write_s.iter().map(|s| s / rows * 1e6).collect();
        let per_tick_us: Vec<f64> = write_s.iter().map(|s| s / ticks * 1e6).collect();
        println!(
            "{format}: {rows} rows, {:.1} MB on disk, write {} s in all, {} µs/row, {} µs per 254-vehicle tick",
            size as f64 / 1e6,
            range(&write_s),
            range(&per_row_us),
            range(&per_tick_us)
        );
        write_summary(&dir);
        let mut report_s = Vec::new();
        for _ in 0..repeat {
            let start = Instant::now();
            write_report(&dir, &ReportOptions::default()).expect("report");
            report_s.push(start.elapsed().as_secs_f64());
        }
        println!("{format}: report {} s", range(&report_s));
    }
    // The Parquet writer's memory as it goes: it holds one row group, however long the run.
    let file = std::fs::File::create(root.join("memory.parquet")).expect("file");
    let mut writer = ParquetTraceWriter::new(file, &TraceMetadata::default(), TraceColumns::default()).expect("writer");
    let mut peak_bytes = 0;
    write_flight(&mut writer, |w| peak_bytes = peak_bytes.max(w.memory_bytes()));
    println!("parquet writer: at most {:.1} MB in memory over {rows} rows", peak_bytes as f64 / 1e6);
    crash_copy_cost(&root, repeat, parquet_bytes);
    if keep.is_none() {
        let _ = std::fs::remove_dir_all(&root);
    }
}
