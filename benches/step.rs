//! Speed of the core loop (issue 2): one vehicle step (shaper, guidance, PD, allocation,
//! rotors and plant; target 0.3 µs) and the whole 12 s paper run without trace output
//! (target 12 ms). Run: `cargo bench --bench step`.

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use formation::guidance::GuidanceGains;
use formation::guidance::GuidanceMode;
use formation::mission::Mission;
use formation::record::TraceWriter;
use formation::simulate::{initial_vehicles, run, step_vehicle, vehicle_model, SimulationOptions};

fn paper() -> Mission {
    Mission::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).expect("paper mission")
}

fn one_vehicle_step(c: &mut Criterion) {
    let mission = paper();
    let options = SimulationOptions::from_mission(&mission);
    let model = vehicle_model(&mission, &options).unwrap();
    let gains = GuidanceGains { switching: options.switching, ..mission.guidance.gains };
    let mut vehicles = initial_vehicles(&mission, &model);
    let start = vehicles[1].clone();
    let mut k = 0u64;
    c.bench_function("one vehicle step (rotors)", |b| {
        b.iter(|| {
            // Walk through the 12 s mission so the bench sees every phase, then start over.
            if k == 12_000 {
                k = 0;
                vehicles[1] = start.clone();
            }
            let t_s = k as f64 * 1e-3;
            k += 1;
            black_box(step_vehicle(
                &mut vehicles[1],
                &model,
                &gains,
                GuidanceMode::Gsmc,
                &options.disturbance,
                t_s,
                1e-3,
            ))
        })
    });
}

fn paper_run(c: &mut Criterion) {
    let mission = paper();
    let options = SimulationOptions::from_mission(&mission);
    let mut group = c.benchmark_group("paper run");
    group.sample_size(20);
    group.bench_function("12 s, 3 vehicles, rotors, no trace", |b| {
        b.iter(|| black_box(run(&mission, &options, None::<&mut TraceWriter<std::io::Sink>>).unwrap()))
    });
    group.bench_function("12 s, 3 vehicles, rotors, trace to memory", |b| {
        b.iter(|| {
            let mut trace = TraceWriter::new(Vec::with_capacity(16 << 20)).unwrap();
            black_box(run(&mission, &options, Some(&mut trace)).unwrap());
            black_box(trace.rows())
        })
    });
    group.finish();
}

criterion_group!(benches, one_vehicle_step, paper_run);
criterion_main!(benches);
