//! Benchmark of `formation report` on the paper-sized run: a synthetic 12 s trace of three
//! vehicles at 1 kHz (36 000 rows, commands chattering at every step). Target: the whole
//! report (parse, derive, five PNGs, report.md) in under 2 s.
// `criterion_group!` generates an undocumented `pub fn`.
#![allow(missing_docs)]

#[path = "../src/report/synthetic.rs"]
mod synthetic;

use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use formation::report::{write_report, ImageFormat, ReportOptions};
use synthetic::SyntheticRun;

fn report(c: &mut Criterion) {
    let dir = std::env::temp_dir().join(format!("formation-report-bench-{}", std::process::id()));
    SyntheticRun { duration_s: 12.0, ..SyntheticRun::default() }.write(&dir).expect("synthetic run");

    // One timed run first, so the figure is printed even with a short criterion budget.
    let start = Instant::now();
    write_report(&dir, &ReportOptions::default()).expect("report");
    println!("write_report, 36 000 rows, PNG: {:.3} s (first run)", start.elapsed().as_secs_f64());

    let mut group = c.benchmark_group("report");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(20));
    for format in [ImageFormat::Png, ImageFormat::Svg] {
        let options = ReportOptions { format, ..ReportOptions::default() };
        group.bench_function(format!("write_report_36000_rows_{format}"), |b| {
            b.iter(|| write_report(&dir, &options).expect("report"))
        });
    }
    group.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, report);
criterion_main!(benches);
