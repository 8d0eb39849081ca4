//! Speed of the core loop: one vehicle step (shaper, guidance, PD, allocation, rotors and
//! plant; target 0.3 µs), the whole 12 s paper run without trace output (target 12 ms), and
//! one vehicle-tick of `discrete-gsmc` at 100 Hz with 10 ms of latency each way (its
//! prediction over the 20 ms loop delay; target 5 µs). Run: `cargo bench --bench step`.

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use formation::guidance::law::Law;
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
    let mut law = Law::from_mission(&mission, GuidanceMode::Gsmc, gains, 1e-3, None);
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
            black_box(step_vehicle(&mut vehicles[1], &model, &mut law, &options.disturbance, t_s, 1e-3))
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

/// `discrete-gsmc` answering one sample: the paper's vehicle 2 flown in closed loop at 100 Hz
/// with 20 ms from sample to effect (the plant stepped between samples, untimed).
fn discrete_vehicle_tick(c: &mut Criterion) {
    use formation::guidance::discrete::{DiscreteGsmc, DiscreteSettings};
    let mission = paper();
    let options = SimulationOptions::from_mission(&mission);
    let model = vehicle_model(&mission, &options).unwrap();
    let (period_us, delay_us) = (10_000u64, 20_000u64);
    let (f, t) = (mission.guidance.force_bound_n, mission.guidance.torque_bound_nm);
    let bound = nalgebra::Vector6::new(f.x, f.y, f.z, t.x, t.y, t.z);
    let new_law =
        || DiscreteGsmc::new(model.clone(), mission.guidance.gains, 1e-3, 1e-2, &bound, DiscreteSettings::default());
    let start = initial_vehicles(&mission, &model).swap_remove(1);
    let (mut vehicle, mut law, mut k) = (start.clone(), new_law(), 0u64);
    let mut in_flight: std::collections::VecDeque<(u64, formation::guidance::Command)> = Default::default();
    let mut flying =
        (vehicle.state.body.position_m, formation_sitl::attitude::mrp_principal(&vehicle.state.body.attitude));
    c.bench_function("discrete-gsmc vehicle tick (100 Hz, 20 ms loop delay)", |b| {
        b.iter_custom(|iters| {
            let mut timed = std::time::Duration::ZERO;
            for _ in 0..iters {
                if k == 1200 {
                    (vehicle, law, k) = (start.clone(), new_law(), 0);
                    in_flight.clear();
                }
                let t_us = k * period_us;
                let sample = vehicle.state.body;
                let began = std::time::Instant::now();
                let command = law.command(t_us, &sample, t_us + delay_us, |u| vehicle.reference.at(u as f64 * 1e-6));
                timed += began.elapsed();
                in_flight.push_back((t_us + delay_us, black_box(command)));
                for step in 0..period_us / 1000 {
                    let now_us = t_us + step * 1000;
                    while in_flight.front().is_some_and(|(at, _)| *at <= now_us) {
                        let (_, c) = in_flight.pop_front().unwrap();
                        flying = (c.position_m, c.attitude_mrp);
                    }
                    let d = options.disturbance.evaluate(1, now_us as f64 * 1e-6);
                    model.step(&mut vehicle.state, &flying.0, &flying.1, &d, 1e-3);
                }
                k += 1;
            }
            timed
        })
    });
}

/// The predictor's two ways over one 100 Hz period (10 physics steps): the linear map of the
/// closed loop in one segment, and the model stepped ten times.
fn predictor_segment(c: &mut Criterion) {
    use formation_physics::linear_loop::LinearLoop;
    use formation_sitl::plant::Wrench;
    let mission = paper();
    let options = SimulationOptions::from_mission(&mission);
    let model = vehicle_model(&mission, &options).unwrap();
    let closed = LinearLoop::new(&model, 1e-3).unwrap();
    let start = initial_vehicles(&mission, &model).swap_remove(1).state;
    let setpoint = start.body.position_m + nalgebra::Vector3::new(0.05, -0.03, 0.02);
    let mrp = formation_sitl::attitude::mrp_principal(&start.body.attitude) + nalgebra::Vector3::new(0.01, 0.0, 0.0);
    let disturbance = Wrench::default();
    c.bench_function("predictor: linear map, 10 steps", |b| {
        b.iter(|| {
            let mut state = start.clone();
            closed.advance(&model, &mut state, &setpoint, &mrp, &disturbance, 10).unwrap();
            black_box(state)
        })
    });
    c.bench_function("predictor: model stepped, 10 steps", |b| {
        b.iter(|| {
            let mut state = start.clone();
            for _ in 0..10 {
                model.step(&mut state, &setpoint, &mrp, &disturbance, 1e-3);
            }
            black_box(state)
        })
    });
}

criterion_group!(benches, one_vehicle_step, paper_run, discrete_vehicle_tick, predictor_segment);
criterion_main!(benches);
