//! Benchmark of a fleet larger than one MAVLink network (prints figures; `cargo bench --bench
//! fleet`): 1000 vehicles on 4 networks of 250 (system ids 1..=251 without the companion's
//! 245 on each), on a grid 3 m apart flying the paper's shaper to the same grid 10 m up, from
//! one `formation fly` process:
//! (a) lockstep with the built-in SITL (one world per network) at 100 Hz: it completes; the
//!     shape error max and the tick's compute-and-send p50/p99 (target p99 ≤ 5 ms), beside a
//!     3-vehicle flight of the same spacing (acceptance: the shape error within 1 mm of it);
//! (b) real time at 50 Hz against `formation sitl` run as a separate process (the built
//!     binary, serving every network where its vehicles are expected), with a large fleet's
//!     rates (`fly.fallback_telemetry_hz = 0`, `fly.echo_rate_hz = 5`): missed ticks (target
//!     ≤ 1 %) and the telemetry → setpoint percentiles.
//!
//! `FORMATION_BENCH_LAW=gsmc` flies the paper's law instead of `fly`'s default
//! (`discrete-gsmc`). `cargo bench --bench fleet -- lockstep|realtime` runs one part.
//! Without `--bench` (`cargo test --benches`) it flies 2 networks of 2 vehicles for 3.5 s.

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use formation::daemon::{self, FlyOptions, FlyReport, VehicleEndpoint};
use formation::mission::Mission;
use formation::sitl_fleet::start_fleet_for;
use formation::sitl_world::SitlOptions;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Where the companion listens for network `n`'s vehicles: `20000 + 1000 n + k`.
fn port_base(n: usize) -> u16 {
    20000 + 1000 * n as u16
}

/// config/paper.toml's mission with `networks` networks of `per_network` vehicles on a square
/// grid 3 m apart (network after network, in mission order), flying to the same grid 10 m up
/// (the shape is the grid) in `duration_s`; the companion listens on 127.0.0.1. One network
/// without `[[networks]]` when `networks` is 0 (the comparison flight).
fn fleet_text(networks: usize, per_network: usize, duration_s: f64) -> String {
    let text = std::fs::read_to_string(root().join("config/paper.toml")).unwrap();
    let head = &text[..text.find("[[vehicles]]").unwrap()];
    let tail = &text[text.find("[airframe]").unwrap()..];
    let n = per_network * networks.max(1);
    let side = (n as f64).sqrt().ceil() as usize;
    let mut vehicles = String::new();
    for i in 0..n {
        let (x, y) = ((i % side) as f64 * 3.0, (i / side) as f64 * 3.0);
        // Ids 1..=251 without the companion's 245 on each network: 250 of them.
        let id = (1..=255u16).filter(|id| *id != 245).nth(i % per_network).unwrap();
        let network = if networks == 0 { String::new() } else { format!("network = \"n{}\"\n", i / per_network) };
        vehicles.push_str(&format!(
            "[[vehicles]]\n{network}id = {id}\ninitial_position_m = [{x}, {y}, 0.0]\noffset_m = [{x}, {y}, 0.0]\nattitude_euler123_deg = [20.0, 5.0, 10.0]\n\n"
        ));
    }
    let mut text = format!("{head}{vehicles}{tail}")
        .replace("final_position_m = [4.0, 6.0, 10.0]", "final_position_m = [0.0, 0.0, 10.0]")
        .replace(
            "duration_s = 12.0                              # not in the paper: the simulation's length",
            &format!("duration_s = {duration_s}"),
        )
        .replace("hold_s = 2.0 ", "hold_s = 0.2 ")
        // A lockstep tick of a thousand vehicles and their simulation takes ~0.1 s of wall
        // time on two cores: the lifecycle's waits are in wall time.
        .replace("[fly]\n", "[fly]\nstep_timeout_s = 600.0\ndiscover_timeout_s = 120.0\n");
    for k in 0..networks {
        text.push_str(&format!(
            "\n[[networks]]\nname = \"n{k}\"\nlisten = \"127.0.0.1\"\nport_base = {}\n",
            port_base(k)
        ));
    }
    text
}

fn fleet(networks: usize, per_network: usize, duration_s: f64) -> Mission {
    Mission::parse(&fleet_text(networks, per_network, duration_s), Path::new("fleet.toml")).unwrap()
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(daemon::NETWORK_WORKER_THREADS)
        .enable_all()
        .build()
        .unwrap()
}

fn options(mission: &Mission, out: &Path, rate_hz: f64, lockstep: bool) -> FlyOptions {
    let mut options = FlyOptions::new(mission, out.to_path_buf());
    options.rate_hz = rate_hz;
    options.lockstep = lockstep;
    options.live_status = false;
    // The trace of 1000 vehicles at 100 Hz is tens of MB a second; one row a second each.
    options.trace_rate_hz = Some(1.0);
    if let Some(law) = std::env::var("FORMATION_BENCH_LAW").ok().and_then(|l| l.parse().ok()) {
        options.guidance = law;
    }
    options
}

fn out_dir(label: &str) -> PathBuf {
    std::env::temp_dir().join(format!("formation-bench-fleet-{label}-{}", std::process::id()))
}

/// Flies `mission` in lockstep with the built-in SITL at `rate_hz`.
fn lockstep(mission: &Mission, rate_hz: f64) -> (FlyReport, f64) {
    runtime().block_on(async {
        let sitl = SitlOptions { lockstep: true, disturbance: false, ..SitlOptions::ephemeral() };
        let (fleet, endpoints) = start_fleet_for(mission, &sitl, |_, _| {}).unwrap();
        let out = out_dir(&format!("lockstep-{}", mission.vehicles.len()));
        let started = Instant::now();
        let flown = daemon::run(
            mission.clone(),
            endpoints,
            options(mission, &out, rate_hz, true),
            None,
            std::future::pending(),
        )
        .await;
        let wall_s = started.elapsed().as_secs_f64();
        fleet.shutdown();
        let _ = fleet.join().await;
        let _ = std::fs::remove_dir_all(out);
        (flown.unwrap(), wall_s)
    })
}

/// Open descriptors of this process.
fn open_descriptors() -> usize {
    std::fs::read_dir("/proc/self/fd").map_or(0, |d| d.count())
}

/// `formation sitl` for `mission_path` as a child process, real time, every vehicle bound on
/// 127.0.0.1 from port 30000 and sending to its network's companion ports; returns once it
/// has printed every vehicle's port.
fn spawn_sitl(mission_path: &Path, vehicles: usize) -> std::process::Child {
    let binary = PathBuf::from(env!("CARGO_BIN_EXE_formation"));
    let mut child = std::process::Command::new(binary)
        .args(["sitl", mission_path.to_str().unwrap(), "--port-base", "30000", "--disturbance", "none"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("formation sitl starts");
    let stdout = child.stdout.take().unwrap();
    let mut lines = std::io::BufReader::new(stdout).lines();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut listening = 0;
    while listening < vehicles && Instant::now() < deadline {
        match lines.next() {
            Some(Ok(line)) if line.contains("listening on") => listening += 1,
            Some(Ok(_)) => {}
            _ => break,
        }
    }
    assert_eq!(listening, vehicles, "formation sitl printed every vehicle's port");
    // The rest of its output (the figures at the end) is read and dropped.
    std::thread::spawn(move || lines.for_each(drop));
    child
}

/// Flies `mission` (written at `path`) in real time at `rate_hz` against `formation sitl`.
fn realtime(mission: &Mission, path: &Path, rate_hz: f64) -> (FlyReport, f64, usize) {
    let mut sitl = spawn_sitl(path, mission.vehicles.len());
    let flown = runtime().block_on(async {
        formation::descriptors::ensure(mission.vehicles.len(), 0).unwrap();
        let endpoints: Vec<VehicleEndpoint> = (0..mission.vehicles.len())
            .map(|i| {
                let network = mission.network_of(i).unwrap();
                let port = network.port_base + mission.index_in_network(i) as u16;
                let socket = std::net::UdpSocket::bind(("127.0.0.1", port)).unwrap();
                VehicleEndpoint { socket, peer: None }
            })
            .collect();
        let out = out_dir("realtime");
        let started = Instant::now();
        let run = daemon::run(mission.clone(), endpoints, options(mission, &out, rate_hz, false), None, async {
            tokio::time::sleep(Duration::from_secs(120)).await
        });
        let descriptors = open_descriptors();
        let flown = run.await;
        let wall_s = started.elapsed().as_secs_f64();
        let _ = std::fs::remove_dir_all(out);
        (flown.unwrap(), wall_s, descriptors)
    });
    // SIGTERM, by this child's id: the SITL prints its figures and exits 0.
    let _ = std::process::Command::new("kill").args(["-TERM", &sitl.id().to_string()]).status();
    let _ = sitl.wait();
    flown
}

fn print_flight(label: &str, (report, wall_s): &(FlyReport, f64)) -> f64 {
    let l = &report.links;
    let shape_m = report.summary.as_ref().and_then(|s| s.shape_error_max_m).unwrap_or(f64::NAN);
    println!(
        "{label}: {}; {:.1} s wall; {} vehicles; {} ticks, {} missed ({:.2} %); shape error max {:.3} mm",
        report.outcome,
        wall_s,
        l.vehicles.len(),
        l.ticks,
        l.missed_ticks,
        100.0 * l.missed_ticks as f64 / l.ticks.max(1) as f64,
        shape_m * 1e3
    );
    println!(
        "  compute + send (tick) µs: p50 {:.0}, p99 {:.0}, max {:.0}",
        l.tick_compute_us.p50_us, l.tick_compute_us.p99_us, l.tick_compute_us.max_us
    );
    println!(
        "  telemetry → setpoint  µs: p50 {:.0}, p99 {:.0}, max {:.0}; tick lateness p99 {:.0} µs",
        l.telemetry_to_setpoint_us.p50_us,
        l.telemetry_to_setpoint_us.p99_us,
        l.telemetry_to_setpoint_us.max_us,
        l.tick_lateness_us.p99_us
    );
    shape_m
}

fn main() {
    let law = std::env::var("FORMATION_BENCH_LAW").unwrap_or_else(|_| "discrete-gsmc (fly's default)".into());
    // `cargo test --benches` runs benches with --bench absent: keep that quick.
    if !std::env::args().any(|a| a == "--bench") {
        let flown = lockstep(&fleet(2, 2, 3.5), 100.0);
        let names: Vec<String> = flown.0.links.vehicles.iter().map(|v| v.vehicle.to_string()).collect();
        assert_eq!(names, ["n0/1", "n0/2", "n1/1", "n1/2"]);
        print_flight("fleet bench (quick): 2 networks × 2, lockstep", &flown);
        return;
    }
    let only: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let wanted = |part: &str| only.as_deref().is_none_or(|o| o == part);
    println!("law: {law}");
    if wanted("lockstep") {
        println!("== (a) 1000 vehicles, 4 networks × 250, 100 Hz, lockstep with the built-in SITL");
        let before = open_descriptors();
        let big = print_flight("1000 vehicles", &lockstep(&fleet(4, 250, 10.0), 100.0));
        println!("  descriptors open before the flight {before}, need {}", formation::descriptors::needed(1000, 1000));
        let small = print_flight("3 vehicles, same spacing", &lockstep(&fleet(0, 3, 10.0), 100.0));
        println!(
            "  shape error max: 1000 vehicles {:.3} mm, 3 vehicles {:.3} mm, difference {:.3} mm",
            big * 1e3,
            small * 1e3,
            (big - small).abs() * 1e3
        );
    }
    if wanted("realtime") {
        println!("== (b) 1000 vehicles, 4 networks × 250, 50 Hz, real time, formation sitl as a separate process");
        // A large fleet's rates: no fallback state, setpoint echoes at 5 Hz (PROTOCOL.md).
        let text = fleet_text(4, 250, 10.0).replace("[fly]\n", "[fly]\nfallback_telemetry_hz = 0\necho_rate_hz = 5\n");
        let mission = Mission::parse(&text, Path::new("fleet.toml")).unwrap();
        let path = std::env::temp_dir().join(format!("formation-bench-fleet-{}.toml", std::process::id()));
        std::fs::write(&path, &text).unwrap();
        let (report, wall_s, descriptors) = realtime(&mission, &path, 50.0);
        print_flight("1000 vehicles", &(report, wall_s));
        println!("  descriptors open in flight (companion process): {descriptors}");
        let _ = std::fs::remove_file(path);
    }
}
