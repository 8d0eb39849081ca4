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

use std::time::{Duration, Instant};

use formation::daemon::stats::LatencyHistogram;
use formation::daemon::{self, FlyOptions, FlyReport};
use formation::guidance;
use formation::link::codec::{attitude_target, encode_into, position_target, Identity};
use formation::mission::Mission;
use formation::rt_priority;
use formation::shaper::expected_starts;
use formation::sitl_world::{start_world_for, SitlOptions};
use formation_sitl::attitude::quaternion_from_mrp;
use formation_sitl::plant::RigidBodyState;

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

/// One tick's work for `n` vehicles, `ticks` times: reference, GSMC, encode both setpoints,
/// one `sendto` per vehicle.
fn tick_cost(n: usize, ticks: usize) -> LatencyHistogram {
    // Beyond 254 vehicles (the MAVLink id space) the per-vehicle work is repeated on the
    // same references: the cost is the same, the ids are not the point here.
    let mission = grid_mission(n.min(254), 1.0);
    let m = mission.vehicles.len();
    let references = mission.references(&expected_starts(&mission.vehicles));
    let sender = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    // Sinks nobody reads: the kernel drops what overflows, the send costs the same.
    let sinks: Vec<std::net::UdpSocket> =
        (0..n.min(64)).map(|_| std::net::UdpSocket::bind("127.0.0.1:0").unwrap()).collect();
    let targets: Vec<_> = sinks.iter().map(|s| s.local_addr().unwrap()).collect();
    sender.set_nonblocking(true).unwrap();
    let identity = Identity { system_id: 245, component_id: 191 };
    let mut histogram = LatencyHistogram::default();
    let mut scratch = Vec::with_capacity(256);
    let states: Vec<RigidBodyState> =
        mission.vehicles.iter().map(|v| RigidBodyState::at_rest(v.initial_position_m, v.initial_attitude)).collect();
    for k in 0..ticks {
        let t = k as f64 * 0.01;
        let start = Instant::now();
        for j in 0..n {
            let i = j % m;
            let r = references[i].at(t);
            let c = guidance::command(&r, &states[i], &mission.guidance.gains);
            scratch.clear();
            encode_into(
                &mut scratch,
                identity,
                k as u8,
                &position_target(mission.vehicles[i].id, k as u32, &c.position_m),
            );
            encode_into(
                &mut scratch,
                identity,
                k as u8,
                &attitude_target(mission.vehicles[i].id, k as u32, quaternion_from_mrp(&c.attitude_mrp).quaternion()),
            );
            let _ = sender.send_to(&scratch, targets[j % targets.len()]);
        }
        histogram.record(start.elapsed());
        std::thread::sleep(Duration::from_micros(500));
    }
    histogram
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
    if let Some(s) = &report.summary {
        println!("shape error max {:.3} mm", s.shape_error_max_m.unwrap_or(f64::NAN) * 1e3);
    }
}

fn main() {
    // `cargo test --benches` runs benches with --bench absent: keep that quick.
    let quick = !std::env::args().any(|a| a == "--bench");
    if quick {
        let h = tick_cost(10, 20);
        println!("fly bench (quick): 10 vehicles, p99 {:.0} µs", h.quantile_us(0.99));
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

    println!("\n== 3. cost of one tick against the number of vehicles (no SITL, 200 ticks each)");
    println!("{:>9} {:>10} {:>10} {:>10} {:>14}", "vehicles", "p50 µs", "p99 µs", "max µs", "p50 µs/vehicle");
    for n in [10, 100, 300, 1000] {
        let p = tick_cost(n, 200).percentiles();
        println!("{n:>9} {:>10.0} {:>10.0} {:>10.0} {:>14.2}", p.p50_us, p.p99_us, p.max_us, p.p50_us / n as f64);
    }
}
