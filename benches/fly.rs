//! Benchmarks of `formation fly` (prints figures; `cargo bench --bench fly`):
//! 1. 3 vehicles at 1 kHz in real time on loopback against the built-in SITL: tick lateness
//!    and telemetry-to-setpoint latency percentiles (targets: p99 ≤ 100 µs and ≤ 200 µs);
//! 2. 254 vehicles (MAVLink's 8-bit system ids allow no more on one network) at 100 Hz in
//!    lockstep with the SITL: compute-and-send time of one tick for all vehicles (target for
//!    300: p99 ≤ 2 ms; part 3 gives 300 and 1000 without a SITL); 2b the same in real time,
//!    the SITL on the other core;
//! 3. how the per-tick cost grows with 10, 100, 300, 1000 vehicles (shaper + GSMC + encode +
//!    one `sendto` per vehicle, to loopback sockets that drop what they get).
//!
//! `FORMATION_BENCH_LAW=gsmc` flies the paper's law instead of `fly`'s default;
//! `FORMATION_BENCH_RT=off` keeps the control thread under the default policy.

use std::time::Instant;

use formation::daemon::stats::LatencyHistogram;
use formation::daemon::{self, FlyOptions, FlyReport};
use formation::guidance;
use formation::guidance::law::{Law, Predictor, SampleTiming};
use formation::guidance::{GuidanceMode, PredictorKind};
use formation::link::codec::{attitude_target, encode_into, position_target, Identity};
use formation::mission::Mission;
use formation::rt_priority;
use formation::shaper::expected_starts;
use formation::sitl_world::{start_world_for, SitlOptions};
use formation_sitl::attitude::{mrp_principal, quaternion_from_mrp};
use formation_sitl::vehicle::{VehicleModel, VehicleState};
use nalgebra::Vector3;

fn root() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The paper's mission with `n` vehicles on a square grid 3 m apart, flying to the same grid
/// 10 m up (the shape is the grid), and a short duration.
fn grid_mission(n: usize, duration_s: f64) -> Mission {
    let text = std::fs::read_to_string(root().join("config/paper.toml")).unwrap();
    let head = &text[..text.find("[[vehicles]]").unwrap()];
    let tail = &text[text.find("[airframe]").unwrap()..];
    let side = (n as f64).sqrt().ceil() as usize;
    let mut vehicles = String::new();
    // System ids are 8 bits: 1..=255 without the companion's 245, so at most 254 vehicles.
    let ids = (1..=255u16).filter(|id| *id != 245);
    for (i, id) in ids.take(n).enumerate() {
        let (x, y) = ((i % side) as f64 * 3.0, (i / side) as f64 * 3.0);
        vehicles.push_str(&format!(
            "[[vehicles]]\nid = {id}\ninitial_position_m = [{x}, {y}, 0.0]\noffset_m = [{x}, {y}, 0.0]\nattitude_euler123_deg = [20.0, 5.0, 10.0]\n\n"
        ));
    }
    let text = format!("{head}{vehicles}{tail}")
        .replace("final_position_m = [4.0, 6.0, 10.0]", "final_position_m = [0.0, 0.0, 10.0]")
        .replace(
            "duration_s = 12.0                              # not in the paper: the simulation's length",
            &format!("duration_s = {duration_s}"),
        )
        .replace("hold_s = 2.0 ", "hold_s = 0.2 ");
    Mission::parse(&text, std::path::Path::new("grid.toml")).unwrap()
}

fn fly(
    mission: &Mission,
    lockstep: bool,
    rate_hz: f64,
    disturbance: bool,
    busy_poll: bool,
    cpu_latency_us: Option<u32>,
) -> (FlyReport, f64) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(daemon::NETWORK_WORKER_THREADS)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let sitl = SitlOptions { lockstep, disturbance, ..SitlOptions::ephemeral() };
        let (world, endpoints) = start_world_for(mission, &sitl, |_| {}).unwrap();
        let out =
            std::env::temp_dir().join(format!("formation-bench-fly-{}-{}", mission.vehicles.len(), std::process::id()));
        let mut options = FlyOptions::new(mission, out.clone());
        options.rate_hz = rate_hz;
        options.lockstep = lockstep;
        options.busy_poll = busy_poll;
        options.cpu_latency_us = cpu_latency_us;
        options.live_status = false;
        // `FORMATION_BENCH_RT=off` measures the control thread under the default policy.
        if let Some(priority) =
            std::env::var("FORMATION_BENCH_RT").ok().and_then(|p| rt_priority::parse_option(&p).ok())
        {
            options.rt_priority = priority;
        }
        // `FORMATION_BENCH_LAW=gsmc` measures the paper's law instead of fly's default.
        if let Some(law) = std::env::var("FORMATION_BENCH_LAW").ok().and_then(|l| l.parse().ok()) {
            options.guidance = law;
        }
        let started = Instant::now();
        let flown = daemon::run(mission.clone(), endpoints, options, None, std::future::pending()).await;
        let wall_s = started.elapsed().as_secs_f64();
        world.shutdown();
        let _ = world.join().await;
        // Removed before the result is looked at: a 254-vehicle recording is over 1 GB.
        let _ = std::fs::remove_dir_all(out);
        (flown.unwrap(), wall_s)
    })
}

/// The mission of the 254-vehicle flights, s: long enough that its ticks, not the lifecycle's
/// before it (6.3 s in lockstep, with the preflight's TIMESYNC bursts), make the percentiles.
const SCALE_MISSION_S: f64 = 10.0;

/// The guidance period of the cost section, µs (100 Hz), and the delay from a sample to its
/// command's effect the laws are told, µs.
const COST_PERIOD_US: u64 = 10_000;
const COST_EFFECT_US: u64 = 5_000;

/// What one tick of the cost section costs, per tick: the compute (each vehicle's reference,
/// law with its prediction to the effect and on to the next sample, both setpoints encoded)
/// and the sends (one `sendto` per vehicle); and how the predictions advanced.
struct TickCost {
    compute: LatencyHistogram,
    send: LatencyHistogram,
    steps: guidance::discrete::PredictorSteps,
}

/// What the cost section flies: the law, `discrete-gsmc`'s predictor, and the threads the
/// fleet's compute is split over.
#[derive(Clone, Copy)]
struct CostCase {
    mode: GuidanceMode,
    predictor: PredictorKind,
    threads: usize,
}

/// `n` vehicles flown as `case` says in closed loop with their models (stepped between ticks,
/// untimed), `ticks` ticks at 100 Hz. Beyond 254 vehicles (the MAVLink id space) the mission's
/// vehicles are repeated: each of the `n` has its own law and plant, the references are shared.
fn tick_cost(n: usize, ticks: usize, case: CostCase) -> TickCost {
    let CostCase { mode, predictor, threads } = case;
    let mut mission = grid_mission(n.min(254), 10.0);
    mission.guidance.predictor = predictor;
    let m = mission.vehicles.len();
    let references = mission.references(&expected_starts(&mission.vehicles));
    let sim = &mission.simulation;
    let model = VehicleModel::new(mission.airframe.clone(), mission.pd_gains, sim.actuators, sim.integrator).unwrap();
    let period_s = COST_PERIOD_US as f64 * 1e-6;
    let law =
        Law::from_mission(&mission, mode, mission.guidance.gains, period_s, Some(Predictor::new(&model, sim.dt_s)));
    let mut fleet: Vec<CostVehicle> = (0..n)
        .map(|j| {
            let v = &mission.vehicles[j % m];
            let plant = model.initial_state(v.initial_position_m, v.initial_attitude);
            let flying = (plant.body.position_m, mrp_principal(&plant.body.attitude));
            let datagram = Vec::with_capacity(128);
            CostVehicle { index: j % m, id: v.id, law: law.clone(), plant, flying, sent: flying, datagram }
        })
        .collect();
    let sender = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    // Sinks nobody reads: the kernel drops what overflows, the send costs the same.
    let sinks: Vec<std::net::UdpSocket> =
        (0..n.min(64)).map(|_| std::net::UdpSocket::bind("127.0.0.1:0").unwrap()).collect();
    let targets: Vec<_> = sinks.iter().map(|s| s.local_addr().unwrap()).collect();
    sender.set_nonblocking(true).unwrap();
    let (mut compute, mut send) = (LatencyHistogram::default(), LatencyHistogram::default());
    for k in 0..ticks as u64 {
        let t_us = k * COST_PERIOD_US;
        let start = Instant::now();
        let chunk = n.div_ceil(threads);
        let references = &references;
        std::thread::scope(|scope| {
            let mut parts = fleet.chunks_mut(chunk);
            let first = parts.next().unwrap_or_default();
            for part in parts {
                scope.spawn(move || part.iter_mut().for_each(|v| v.compute(references, t_us, k)));
            }
            first.iter_mut().for_each(|v| v.compute(references, t_us, k));
        });
        compute.record(start.elapsed());
        let start = Instant::now();
        for (j, v) in fleet.iter().enumerate() {
            let _ = sender.send_to(&v.datagram, targets[j % targets.len()]);
        }
        send.record(start.elapsed());
        fleet.iter_mut().for_each(|v| v.fly(&model));
    }
    let steps = fleet.iter().filter_map(|v| v.law.predictor_steps()).sum();
    TickCost { compute, send, steps }
}

/// One vehicle of the cost section: its law, its plant, the setpoint the plant flies and the
/// one sent last (position m, MRP).
struct CostVehicle {
    index: usize,
    id: u8,
    law: Law,
    plant: VehicleState,
    flying: (Vector3<f64>, Vector3<f64>),
    sent: (Vector3<f64>, Vector3<f64>),
    datagram: Vec<u8>,
}

impl CostVehicle {
    /// The tick's compute: the reference, the law on the plant's state sampled at `t_us`
    /// (acting [`COST_EFFECT_US`] later), both setpoints encoded into one datagram, and the
    /// prediction carried on to the next sample, as the daemon's loop does it.
    fn compute(&mut self, references: &[formation::shaper::VehicleReference], t_us: u64, k: u64) {
        let reference = &references[self.index];
        let flown = reference.at(t_us as f64 * 1e-6);
        let timing = SampleTiming { sample_us: t_us, effect_us: t_us + COST_EFFECT_US };
        let c = self.law.command(&flown, &self.plant.body, Some(timing), |u| reference.at(u as f64 * 1e-6));
        let identity = Identity { system_id: 245, component_id: 191 };
        self.datagram.clear();
        encode_into(&mut self.datagram, identity, k as u8, &position_target(self.id, k as u32, &c.position_m));
        let q = quaternion_from_mrp(&c.attitude_mrp);
        encode_into(&mut self.datagram, identity, k as u8, &attitude_target(self.id, k as u32, q.quaternion()));
        self.law.prepare(t_us + COST_PERIOD_US);
        self.sent = (c.position_m, c.attitude_mrp);
    }

    /// The plant over the period after a tick (untimed): the setpoint flown so far until the
    /// one just sent takes effect, [`COST_EFFECT_US`] after the sample, then that one.
    fn fly(&mut self, model: &VehicleModel) {
        let still = formation_sitl::plant::Wrench::default();
        for step_us in (0..COST_PERIOD_US).step_by(1000) {
            if step_us == COST_EFFECT_US {
                self.flying = self.sent;
            }
            model.step(&mut self.plant, &self.flying.0, &self.flying.1, &still, 1e-3);
        }
    }
}

/// The loop figures of one benchmark flight (tick lateness and latency are empty in lockstep).
fn print_flight((report, wall_s): (FlyReport, f64)) {
    let l = &report.links;
    println!("CPU wake-up latency bound: {:?}; control thread: {:?}", l.cpu_latency, l.rt_priority);
    println!(
        "outcome: {}; {:.1} s wall; {} vehicles; {} ticks, {} missed; phase shift {:?} µs, arrival spread {:?} µs",
        report.outcome,
        wall_s,
        l.vehicles.len(),
        l.ticks,
        l.missed_ticks,
        l.phase_shift_us,
        l.arrival_spread_us
    );
    println!("tick lateness         µs: {:?}", l.tick_lateness_us);
    println!("telemetry → setpoint  µs: {:?}", l.telemetry_to_setpoint_us);
    println!("compute + send (tick) µs: {:?}", l.tick_compute_us);
    println!("lock takes per tick: {:.1}; predictions: {:?}", l.tick_lock_takes, l.predictor);
    if let Some(s) = &report.summary {
        println!("shape error max {:.3} mm", s.shape_error_max_m.unwrap_or(f64::NAN) * 1e3);
    }
}

fn main() {
    // `cargo test --benches` runs benches with --bench absent: keep that quick.
    let quick = !std::env::args().any(|a| a == "--bench");
    if quick {
        let case = CostCase { mode: GuidanceMode::DiscreteGsmc, predictor: PredictorKind::Linear, threads: 1 };
        let h = tick_cost(10, 20, case).compute;
        println!("fly bench (quick): 10 vehicles, compute p99 {:.0} µs", h.quantile_us(0.99));
        return;
    }

    // Optional section filter: `cargo bench --bench fly -- latency|scale|scale-realtime|cost`
    // runs one part, `latency:N` only the Nth (from 1) mode of part 1.
    let only: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let wanted = |section: &str| only.as_deref().is_none_or(|o| o.split(':').next() == Some(section));
    let mode_wanted =
        |mode: usize| only.as_deref().and_then(|o| o.split_once(':')).is_none_or(|(_, m)| m.parse() == Ok(mode + 1));

    let short = Mission::load(&root().join("config/short.toml")).unwrap();
    let modes = [
        ("blocking on the receive tasks (default)", false, Some(0)),
        ("--busy-poll", true, Some(0)),
        ("blocking, --cpu-latency off", false, None),
        ("--busy-poll --cpu-latency off", true, None),
    ];
    for (mode, (label, busy_poll, cpu_latency_us)) in modes.into_iter().enumerate() {
        if !wanted("latency") || !mode_wanted(mode) {
            continue;
        }
        println!("== 1. 3 vehicles, 1 kHz, real time, loopback, built-in SITL (config/short.toml), {label}");
        print_flight(fly(&short, false, 1000.0, true, busy_poll, cpu_latency_us));
    }

    let scales = [
        ("scale", "2. 254 vehicles (the most MAVLink ids allow), 100 Hz, lockstep with the built-in SITL", true),
        ("scale-realtime", "2b. 254 vehicles, 100 Hz, real time, the built-in SITL on the other core", false),
    ];
    for (section, label, lockstep) in scales {
        if wanted(section) {
            println!("\n== {label}");
            print_flight(fly(&grid_mission(254, SCALE_MISSION_S), lockstep, 100.0, false, false, Some(0)));
        }
    }
    if !wanted("cost") {
        return;
    }

    println!("\n== 3. cost of one tick against the number of vehicles (no SITL, 100 Hz, 200 ticks each)");
    println!("compute: reference + law (prediction to the effect 5 ms on, and to the next sample) + encode;");
    println!("send: one sendto per vehicle to loopback sinks");
    println!(
        "{:>9} {:>14} {:>8} {:>8} {:>10} {:>10} {:>12} {:>12} {:>9}",
        "vehicles", "law", "pred.", "threads", "p50 µs", "p99 µs", "µs/vehicle", "send µs/veh", "stepped"
    );
    let discrete = CostCase { mode: GuidanceMode::DiscreteGsmc, predictor: PredictorKind::Linear, threads: 1 };
    let mut cases: Vec<(usize, CostCase)> = [10, 100, 300, 1000].map(|n| (n, discrete)).to_vec();
    cases.push((1000, CostCase { threads: 2, ..discrete }));
    cases.push((1000, CostCase { predictor: PredictorKind::Stepped, ..discrete }));
    cases.push((1000, CostCase { mode: GuidanceMode::Gsmc, ..discrete }));
    for (n, case) in cases {
        let cost = tick_cost(n, 200, case);
        let (p, send) = (cost.compute.percentiles(), cost.send.percentiles());
        let stepped = cost.steps.stepped as f64 / (cost.steps.linear + cost.steps.stepped).max(1) as f64;
        println!(
            "{n:>9} {:>14} {:>8} {:>8} {:>10.0} {:>10.0} {:>12.2} {:>12.2} {:>8.1}%",
            case.mode.to_string(),
            case.predictor.to_string(),
            case.threads,
            p.p50_us,
            p.p99_us,
            p.p50_us / n as f64,
            send.p50_us / n as f64,
            stepped * 100.0
        );
    }
}
