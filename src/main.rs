//! The `formation` binary: parses the command line, sets up logging, and hands each
//! subcommand to the library. Errors are reported with their whole chain (`{:#}`).

mod cli;
mod out_dir;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::Parser;
use formation::check::check;
use formation::mission::{GainSource, Mission};
use formation::record::{TraceFile, TraceMetadata, TraceRow, TraceSettings, TraceSink, TraceWriter};
use formation::simulate::{self, SimulateError, SimulationOptions};
use formation::summary::{new_run_id, Summary};
use formation_sitl::disturbance::Disturbance;

use cli::{Cli, Command, FormatArg};

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(|| formation::daemon::live::LogWriter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let result = match cli.command {
        Command::Simulate(args) => run_simulate(args),
        Command::Check(args) => run_check(args),
        Command::Report(args) => run_report(args),
        Command::Fly(args) => run_fly(args),
        Command::Sitl(args) => run_sitl(args),
        Command::Study(args) => run_study(args),
        Command::Keygen(args) => run_keygen(args),
        Command::Provision(args) => run_provision(args),
    };
    match result {
        Ok(code) => code,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

fn load(path: &Path) -> Result<Mission> {
    Ok(Mission::load(path)?)
}

fn run_simulate(args: cli::SimulateArgs) -> Result<ExitCode> {
    let mission = load(&args.mission)?;
    let mut options = SimulationOptions::from_mission(&mission);
    options.guidance = args.guidance.unwrap_or(options.guidance);
    options.actuators = args.actuators.unwrap_or(options.actuators);
    options.switching = args.switching.unwrap_or(options.switching);
    if let Some(duration) = args.duration {
        if !(duration.is_finite() && duration > 0.0 && duration / options.dt_s <= 1e8) {
            bail!("--duration {duration}: expected a number of seconds > 0 and at most 1e8 steps");
        }
        options.duration_s = duration;
    }
    if args.no_disturbance {
        options.disturbance = Disturbance::None;
    }
    let faults = args.link.faults();
    if args.rate_hz.is_some() || !faults.is_perfect() {
        let link = simulate::LinkModel { rate_hz: args.rate_hz.unwrap_or(mission.guidance.rate_hz), faults };
        link.validate(options.dt_s)?;
        options.link = Some(link);
    }
    let trace_rate_hz = trace_rate(args.trace.trace_rate_hz, 1.0 / options.dt_s, "the step rate 1/dt")?;
    let out_dir = out_dir::prepare(args.out.as_deref(), &mission.name, "simulate", args.force)?;
    let out = out_dir.path.clone();

    let run_id = new_run_id();
    let settings =
        TraceSettings { format: args.trace.trace_format.unwrap_or_default(), rate_hz: trace_rate_hz, wrench: true };
    let started = std::time::Instant::now();
    let mut summary = if args.no_trace {
        simulate::run(&mission, &options, None::<&mut TraceWriter<std::io::Sink>>)
            .inspect_err(|_| out_dir::remove_if_empty(&out_dir))
            .context("simulation failed")?
    } else {
        let metadata = TraceMetadata {
            run_id: run_id.clone(),
            mission: mission.name.clone(),
            source: "simulate".to_owned(),
            guidance: options.guidance.to_string(),
            trace_rate_hz,
        };
        match simulate_traced(&mission, &options, &out, &settings, &metadata)? {
            Ok(summary) => summary,
            Err(interrupted) => {
                eprintln!("error: {interrupted}");
                return Ok(ExitCode::from(130));
            }
        }
    };
    let elapsed = started.elapsed();
    summary.run_id = run_id;
    summary.trace_format = if args.no_trace { "none".to_owned() } else { settings.format.to_string() };
    if let Some(rate_hz) = trace_rate_hz {
        summary.settings.other.insert("trace_rate_hz".to_owned(), serde_json::json!(rate_hz));
    }
    let summary_path = out.join("summary.json");
    std::fs::write(&summary_path, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("writing {}", summary_path.display()))?;
    print_summary(&summary);
    println!("\nwrote {} in {:.2} s", out.display(), elapsed.as_secs_f64());
    if args.report {
        let written = formation::report::write_report(&out, &formation::report::ReportOptions::default())?;
        println!("report: {} files", written.len());
    }
    Ok(ExitCode::SUCCESS)
}

/// `--trace-rate-hz`: `None`, or a rate in (0, `step_rate_hz`].
fn trace_rate(rate_hz: Option<f64>, step_rate_hz: f64, step_rate: &str) -> Result<Option<f64>> {
    match rate_hz {
        Some(rate) if !(rate.is_finite() && rate > 0.0 && rate <= step_rate_hz * (1.0 + 1e-9)) => {
            bail!("--trace-rate-hz {rate}: expected a rate > 0 Hz and at most {step_rate} ({step_rate_hz} Hz)")
        }
        other => Ok(other),
    }
}

/// The closed loop with its trace in `out`, closed on every path (a Parquet file is readable
/// only once closed), and a provisional `summary.json` beside it from the start.
/// `Ok(Err(message))` when Ctrl-C or SIGTERM stopped it: the trace then holds the steps
/// simulated so far.
fn simulate_traced(
    mission: &Mission,
    options: &SimulationOptions,
    out: &Path,
    settings: &TraceSettings,
    metadata: &TraceMetadata,
) -> Result<std::result::Result<Summary, String>> {
    let stop = stop_on_signal()?;
    let mut file = TraceFile::create(out, settings, metadata)
        .with_context(|| format!("creating {}", out.join(settings.format.file_name()).display()))?;
    // Replaced at the end; until then what `report` needs to read a killed run's trace.
    let mut provisional = simulate::provisional_summary(mission, options);
    provisional.run_id = metadata.run_id.clone();
    provisional.trace_format = settings.format.to_string();
    if let Some(rate_hz) = metadata.trace_rate_hz {
        provisional.settings.other.insert("trace_rate_hz".to_owned(), serde_json::json!(rate_hz));
    }
    let summary_path = out.join("summary.json");
    std::fs::write(&summary_path, serde_json::to_string_pretty(&provisional)? + "\n")
        .with_context(|| format!("writing {}", summary_path.display()))?;
    let path = file.path().to_owned();
    let mut trace = Interruptible { inner: &mut file, stop };
    let result = simulate::run(mission, options, Some(&mut trace));
    let closed = file.close().with_context(|| format!("closing {}", path.display()));
    match result {
        Err(SimulateError::Trace(error)) if error.kind() == std::io::ErrorKind::Interrupted => {
            closed?;
            Ok(Err(format!("interrupted; {} holds the {} rows simulated so far", path.display(), file.rows())))
        }
        result => {
            let summary = result.context("simulation failed")?;
            closed?;
            Ok(Ok(summary))
        }
    }
}

/// A flag raised by Ctrl-C or SIGTERM. The handlers are installed before this returns (a
/// signal from then on raises the flag instead of ending the process); a thread waits for them.
fn stop_on_signal() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let raised = stop.clone();
    let runtime =
        tokio::runtime::Builder::new_current_thread().enable_all().build().context("starting the signal handler")?;
    #[cfg(unix)]
    let signals = {
        use tokio::signal::unix::{signal, SignalKind};
        let _entered = runtime.enter();
        (signal(SignalKind::interrupt()), signal(SignalKind::terminate()))
    };
    std::thread::Builder::new()
        .name("formation-signals".into())
        .spawn(move || {
            runtime.block_on(async {
                #[cfg(unix)]
                match signals {
                    (Ok(mut interrupt), Ok(mut terminate)) => {
                        tokio::select! {
                            _ = interrupt.recv() => {}
                            _ = terminate.recv() => {}
                        }
                    }
                    _ => shutdown_signal().await,
                }
                #[cfg(not(unix))]
                shutdown_signal().await;
            });
            raised.store(true, Ordering::SeqCst);
        })
        .context("starting the signal handler")?;
    Ok(stop)
}

/// A trace that fails its next write, with `ErrorKind::Interrupted`, once `stop` is raised:
/// the loop then returns, and the trace is closed.
struct Interruptible<'a> {
    inner: &'a mut TraceFile,
    stop: Arc<AtomicBool>,
}

impl TraceSink for Interruptible<'_> {
    fn write(&mut self, row: &TraceRow<'_>) -> std::io::Result<()> {
        if self.stop.load(Ordering::Relaxed) {
            return Err(std::io::Error::new(std::io::ErrorKind::Interrupted, "interrupted by a signal"));
        }
        self.inner.write(row)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }

    fn close(&mut self) -> std::io::Result<()> {
        self.inner.close()
    }

    fn rows(&self) -> u64 {
        self.inner.rows()
    }
}

fn print_summary(summary: &Summary) {
    let s = &summary.settings;
    println!("mission {}: {}", summary.mission, s.label());
    println!(
        "shape error (t ≥ {} s): max {:.3} mm, rms {:.3} mm",
        summary.t2_s,
        summary.shape_error_max_m.unwrap_or(f64::NAN) * 1e3,
        summary.shape_error_rms_m.unwrap_or(f64::NAN) * 1e3
    );
    if let Some(m) = &summary.min_separation_m {
        println!("min separation: {:.3} m between {} and {} at t = {:.3} s", m.value_m, m.pair[0], m.pair[1], m.t_s);
    }
    println!(
        "{:>7} {:>14} {:>14} {:>14} {:>14} {:>28} {:>10}",
        "vehicle", "pos rms [mm]", "pos max [mm]", "att rms [deg]", "att max [deg]", "final position [m]", "rotor sat"
    );
    for (k, id) in summary.vehicle_ids.iter().enumerate() {
        let f = summary.final_position_m.get(k).copied().unwrap_or([f64::NAN; 3]);
        let sat = summary
            .rotor_saturation_fraction
            .as_ref()
            .and_then(|v| v.get(k))
            .map(|x| format!("{:.2}%", x * 100.0))
            .unwrap_or_else(|| "-".to_owned());
        println!(
            "{:>7} {:>14.4} {:>14.4} {:>14.4} {:>14.4} {:>28} {:>10}",
            id,
            summary.position_error_rms_m.get(k).copied().unwrap_or(f64::NAN) * 1e3,
            summary.position_error_max_m.get(k).copied().unwrap_or(f64::NAN) * 1e3,
            summary.attitude_error_rms_deg.get(k).copied().unwrap_or(f64::NAN),
            summary.attitude_error_max_deg.get(k).copied().unwrap_or(f64::NAN),
            format!("({:.4}, {:.4}, {:.4})", f[0], f[1], f[2]),
            sat
        );
    }
    if let Some(clamps) = summary.thrust_body_clamps {
        let worst = summary.attitude_error_max_deg.iter().copied().fold(f64::NAN, f64::max);
        println!(
            "PX4 route: thrust_body clamped {clamps} times; attitude error max {worst:.2}° (PX4's attitude loop, \
             not the law's; docs/PX4.md)"
        );
    }
}

fn run_check(args: cli::CheckArgs) -> Result<ExitCode> {
    let mission = load(&args.mission)?;
    if let Some(limit) = args.min_separation_m {
        if !(limit.is_finite() && limit >= 0.0) {
            bail!("--min-separation-m {limit}: expected a finite distance ≥ 0");
        }
    }
    let report = check(&mission, args.min_separation_m);
    println!("mission {} ({}): {} vehicles, valid", mission.name, args.mission.display(), mission.vehicles.len());
    match &report.gain_source {
        GainSource::Given => println!("sliding gain K given by the mission"),
        GainSource::Computed { margin } => {
            println!("sliding gain K computed by eq. 35 with margin δ = {:?}", margin.as_slice())
        }
    }
    println!("{:>9} {:>10} {:>18} {:>10}", "component", "K", "eq. 35 bound", "margin");
    let names = ["x", "y", "z", "p1", "p2", "p3"];
    let violations = report.gain_violations();
    for (j, name) in names.iter().enumerate() {
        println!(
            "{:>9} {:>10.4} {:>18.4} {:>10.4}{}",
            name,
            report.gain[j],
            report.minimum_gain[j],
            report.gain[j] - report.minimum_gain[j],
            if violations.contains(&j) { "  VIOLATED" } else { "" }
        );
    }
    match report.closest {
        Some(c) => println!(
            "closest reference approach: {:.4} m between vehicles {} and {} at t = {:.3} s (minimum separation {:.3} m): {}",
            c.distance_m,
            c.pair.0,
            c.pair.1,
            c.t_s,
            report.min_separation_m,
            if report.separation_ok() { "ok" } else { "TOO CLOSE" }
        ),
        None => println!("one vehicle: no separation to check"),
    }
    for (path, problem) in &report.key_files {
        println!("signing key file {}: {}", path.display(), if problem.is_none() { "ok" } else { "REFUSED" });
    }
    if report.ok() {
        Ok(ExitCode::SUCCESS)
    } else {
        if !report.separation_ok() {
            if let Some(c) = report.closest {
                eprintln!(
                    "error: refused: vehicles {} and {} come within {:.4} m at t = {:.3} s, below the minimum separation of {:.3} m",
                    c.pair.0, c.pair.1, c.distance_m, c.t_s, report.min_separation_m
                );
            }
        }
        for problem in report.key_problems() {
            eprintln!("error: refused: {problem}");
        }
        if let Some(problem) = &report.rate_problem {
            eprintln!("error: refused: {problem}");
        }
        if !report.gain_violations().is_empty() {
            eprintln!(
                "error: refused: sliding gain components {:?} do not exceed the eq. 35 bound",
                report.gain_violations().iter().map(|&j| names[j]).collect::<Vec<_>>()
            );
        }
        Ok(ExitCode::from(2))
    }
}

fn run_report(args: cli::ReportArgs) -> Result<ExitCode> {
    let format = match args.format {
        FormatArg::Png => formation::report::ImageFormat::Png,
        FormatArg::Svg => formation::report::ImageFormat::Svg,
    };
    let written = if args.compare.is_empty() {
        let dir = args.dir.context("a run directory is required")?;
        formation::report::write_report(&dir, &formation::report::ReportOptions { vehicle: args.vehicle, format })?
    } else {
        let out = args.out.clone().unwrap_or_else(|| args.compare[0].clone());
        formation::report::write_comparison(&args.compare, &out, format)?
    };
    for path in &written {
        println!("{}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// Resolves on Ctrl-C or SIGTERM.
async fn shutdown_signal() {
    #[cfg(unix)]
    {
        let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(term) => term,
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
                return;
            }
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(formation::daemon::NETWORK_WORKER_THREADS)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

fn parse_faults(faults: &[String]) -> Result<Vec<formation_sitl::faults::ScriptedFault>> {
    faults.iter().map(|f| formation::sitl_cmd::parse_fault(f).map_err(|e| anyhow::anyhow!("--fault {e}"))).collect()
}

fn run_fly(args: cli::FlyArgs) -> Result<ExitCode> {
    let mut mission = load(&args.mission)?;
    if let Some(autopilot) = args.autopilot {
        mission.set_autopilot(autopilot);
    }
    let (report, no_report, out) = match fly(args, mission) {
        Err(error) if error.is::<Refused>() => {
            eprintln!("error: {error}");
            return Ok(ExitCode::from(2));
        }
        flown => flown?,
    };
    if out.created && report.links.vehicles.iter().all(|v| v.counters.frames_in == 0) {
        // No vehicle was ever heard: the directory holds empty files only.
        if let Err(e) = std::fs::remove_dir_all(&out.path) {
            tracing::warn!("removing {}, where nothing was recorded: {e}", out.path.display());
        }
    }
    print_flight(&report, no_report);
    Ok(ExitCode::from(report.exit_code()))
}

/// A flight refused before arming anything, with `fly`'s exit status 2 (as the preflight's).
#[derive(Debug)]
struct Refused(String);

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "refused before arming anything: {}", self.0)
    }
}

impl std::error::Error for Refused {}

/// The flight of `fly`, once its options pass, into the output directory it then prepares;
/// whether to draw no report, and that directory.
fn fly(args: cli::FlyArgs, mission: Mission) -> Result<(formation::daemon::FlyReport, bool, out_dir::OutDir)> {
    use formation::daemon;
    let mut options = fly_options(&args, &mission);
    options.gcs = gcs_targets(&args, &mission)?;
    if args.lockstep && !args.sitl {
        tracing::info!("lockstep without --sitl: the vehicles must run a lockstep SITL (sitl/LOCKSTEP.md)");
    }
    options.trace_rate_hz = trace_rate(args.trace.trace_rate_hz, options.rate_hz, "the guidance rate")?;
    let script = parse_faults(&args.faults)?;
    if !args.sitl && !script.is_empty() {
        bail!("--fault needs --sitl: faults are injected by the built-in SITL");
    }
    let link_faults = args.link.faults();
    link_faults.validate()?;
    if !args.sitl && !link_faults.is_perfect() {
        bail!("--loss, --latency-ms, --jitter-ms, --duplicate and --reorder need --sitl: the built-in SITL's links carry them");
    }
    let local = local_ports(&args)?;
    let rate = formation::check::rate_problem(&mission, options.guidance, Some(options.rate_hz), options.lockstep);
    if let Some(problem) = rate {
        // What the preflight would refuse after discovery and its link check, said at once.
        return Err(Refused(problem).into());
    }
    let out = out_dir::prepare(args.out.as_deref(), &mission.name, "fly", args.force)?;
    options.out_dir = out.path.clone();
    announce_signing(&mission);
    let flown = runtime().and_then(|rt| {
        rt.block_on(async {
            let (world, endpoints) = if args.sitl {
                let sitl = formation::sitl_cmd::SitlOptions {
                    lockstep: args.lockstep,
                    disturbance: args.disturbance == cli::DisturbanceArg::Mission,
                    link_faults,
                    script,
                    firmware: formation::sitl_cmd::firmware_for(&mission),
                    px4_params: sitl_px4_params(&mission, &args.px4_params),
                    ..formation::sitl_cmd::SitlOptions::ephemeral()
                };
                let (world, endpoints) = formation::sitl_cmd::start_world_for(&mission, &sitl, |_| {})
                    .context("starting the built-in SITL")?;
                options.disturbance_label = Some(if sitl.disturbance { "mission" } else { "none" }.to_owned());
                options.actuators_label = Some(mission.simulation.actuators.to_string());
                (Some(world), (endpoints, Vec::new()))
            } else {
                (None, vehicle_endpoints(&mission, &local)?)
            };
            let (endpoints, _serial_bridges) = endpoints;
            let report = daemon::run(mission, endpoints, options, shutdown_signal()).await?;
            if let Some(world) = world {
                world.shutdown();
                let _ = world.join().await;
            }
            anyhow::Ok(report)
        })
    });
    match flown {
        Ok(report) => Ok((report, args.no_report, out)),
        Err(error) => {
            out_dir::remove_if_empty(&out);
            Err(error)
        }
    }
}

/// The daemon's options from `fly`'s command line (rate, pacing, loop).
fn fly_options(args: &cli::FlyArgs, mission: &Mission) -> formation::daemon::FlyOptions {
    // The output directory is set once it is prepared, after the options pass.
    let mut options = formation::daemon::FlyOptions::new(mission, PathBuf::new());
    if let Some(rate) = args.rate_hz {
        options.rate_hz = rate;
    }
    options.lockstep = args.lockstep;
    options.spin = std::time::Duration::from_micros(args.spin_us);
    options.align_to_telemetry = !args.no_align;
    options.busy_poll = args.busy_poll;
    options.cpu_latency_us = args.cpu_latency.us;
    options.rt_priority = args.rt_priority;
    options.guidance = args.guidance.unwrap_or(options.guidance);
    options.trace_format = args.trace.trace_format.unwrap_or_default();
    options.gcs_rate_hz = args.gcs_rate_hz;
    options
}

/// The ground stations of `--gcs` after the mission's `fly.gcs`, resolved.
fn gcs_targets(args: &cli::FlyArgs, mission: &Mission) -> Result<Vec<std::net::SocketAddr>> {
    let mut targets = mission.fly.gcs.clone();
    for text in &args.gcs {
        targets.push(formation::link::address::gcs(text).with_context(|| format!("--gcs {text}"))?);
    }
    if !(args.gcs_rate_hz.is_finite() && (0.1..=1000.0).contains(&args.gcs_rate_hz)) {
        bail!("--gcs-rate-hz {}: expected a rate from 0.1 to 1000 Hz", args.gcs_rate_hz);
    }
    Ok(targets)
}

/// Where the vehicles' sockets bind without a `listen` of their own: `--listen` (every
/// interface by default) and `--port-base` (PROTOCOL-vehicle.md's 14540 by default).
struct LocalPorts {
    ip: std::net::IpAddr,
    port_base: u16,
    /// Whether `--port-base` was given: a bind error then names it, else the default.
    port_base_given: bool,
}

impl Default for LocalPorts {
    fn default() -> LocalPorts {
        LocalPorts {
            ip: std::net::IpAddr::from([0, 0, 0, 0]),
            port_base: formation::sitl_cmd::DEFAULT_PEER_PORT_BASE,
            port_base_given: false,
        }
    }
}

impl LocalPorts {
    /// `--listen` and `--port-base` as `fly` and `provision` take them.
    fn from_args(args: &cli::ListenArgs) -> Result<LocalPorts> {
        let default = LocalPorts::default();
        let ip = match &args.listen {
            Some(text) => formation::link::address::resolve_host(text).with_context(|| format!("--listen {text}"))?,
            None => default.ip,
        };
        Ok(LocalPorts {
            ip,
            port_base: args.port_base.unwrap_or(default.port_base),
            port_base_given: args.port_base.is_some(),
        })
    }

    /// Where the `index`-th vehicle's port came from, for an error binding it.
    fn source(&self, index: usize) -> String {
        if self.port_base_given {
            format!("--port-base {} + {index}", self.port_base)
        } else {
            format!("the default port base {} + {index}; --port-base P moves it", self.port_base)
        }
    }
}

fn local_ports(args: &cli::FlyArgs) -> Result<LocalPorts> {
    if args.sitl && (args.listen.listen.is_some() || args.listen.port_base.is_some()) {
        bail!("--listen and --port-base are for vehicles outside this process: --sitl binds ephemeral loopback ports");
    }
    LocalPorts::from_args(&args.listen)
}

/// One companion socket per vehicle of a real (or external SITL) fleet, bound where the
/// mission says (`vehicles[i].listen`), else on `local` (PROTOCOL-vehicle.md: the i-th vehicle
/// sends to port base + i - 1), sending to `vehicles[i].address` (`None`: learnt from the
/// first frame).
fn vehicle_endpoints(
    mission: &Mission,
    local: &LocalPorts,
) -> Result<(Vec<formation::daemon::VehicleEndpoint>, Vec<formation::link::serial::SerialBridge>)> {
    let mut endpoints = Vec::with_capacity(mission.vehicles.len());
    let mut bridges = Vec::new();
    for (index, spec) in mission.vehicles.iter().enumerate() {
        if let Some(device) = &spec.serial {
            // The link's socket on loopback, the bridge its vehicle.
            let socket = std::net::UdpSocket::bind((std::net::Ipv4Addr::LOCALHOST, 0))
                .with_context(|| format!("vehicle {}: binding a loopback socket for its serial link", spec.id))?;
            let bridge = formation::link::serial::SerialBridge::start(device, socket.local_addr()?)
                .with_context(|| format!("vehicle {}: the serial link (vehicles[{index}].address)", spec.id))?;
            endpoints.push(formation::daemon::VehicleEndpoint { socket, peer: Some(bridge.address()) });
            bridges.push(bridge);
            continue;
        }
        let (listen, source) = match spec.listen {
            Some(listen) => (listen, format!("vehicles[{index}].listen")),
            None => (
                formation::link::address::with_port_base(local.ip, local.port_base, index)
                    .with_context(|| format!("vehicle {}: {} is past port 65535", spec.id, local.source(index)))?,
                local.source(index),
            ),
        };
        let socket = std::net::UdpSocket::bind(listen)
            .with_context(|| format!("vehicle {}: binding {listen} ({source})", spec.id))?;
        endpoints.push(formation::daemon::VehicleEndpoint { socket, peer: spec.address });
    }
    Ok((endpoints, bridges))
}

/// What a flight prints: the summary, the loop's and each link's figures, the report drawn
/// (unless `no_report` or nothing was flown), the output directory, and the outcome (on
/// stderr when it is a failure).
fn print_flight(report: &formation::daemon::FlyReport, no_report: bool) {
    if let Some(summary) = &report.summary {
        print_summary(summary);
    }
    let links = &report.links;
    if links.ticks == 0 {
        // Nothing was flown: no loop and link figures to show.
        print_end(report);
        return;
    }
    println!(
        "loop ({}, {} Hz): tick lateness p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs; compute+send p99 {:.0} µs; telemetry→setpoint p50 {:.0} µs, p99 {:.0} µs; {} ticks, {} missed",
        links.pacing,
        links.rate_hz,
        links.tick_lateness_us.p50_us,
        links.tick_lateness_us.p99_us,
        links.tick_lateness_us.max_us,
        links.tick_compute_us.p99_us,
        links.telemetry_to_setpoint_us.p50_us,
        links.telemetry_to_setpoint_us.p99_us,
        links.ticks,
        links.missed_ticks
    );
    for v in &links.vehicles {
        println!(
            "vehicle {}: {} frames in, loss {:.3}%, TIMESYNC round trip {}, {}",
            v.vehicle,
            v.counters.frames_in,
            v.loss_fraction * 100.0,
            v.counters.timesync.mean_rtt_us.map_or("-".to_owned(), |r| format!("{r:.0} µs mean")),
            signing_line(&v.counters.signing)
        );
    }
    if report.summary.is_some() && !no_report {
        match formation::report::write_report(&report.out_dir, &formation::report::ReportOptions::default()) {
            Ok(written) => println!("report: {} files", written.len()),
            Err(e) => tracing::warn!("report not drawn: {:#}", anyhow::Error::from(e)),
        }
    }
    print_end(report);
}

/// Whether a link was signed, in words: `signed (6785 frames in verified, 7012 out signed, 0
/// dropped)` or `unsigned`.
fn signing_line(signing: &formation::link::signing::SigningCounters) -> String {
    if signing.signed_out == 0 && signing.signed_in == 0 && signing.dropped.total() == 0 {
        return "unsigned".to_owned();
    }
    format!(
        "signed ({} frames in verified, {} out signed, {} dropped by signing)",
        signing.signed_in,
        signing.signed_out,
        signing.dropped.total()
    )
}

/// The PX4 parameters `fly --sitl` boots the SITL's vehicles with: as PX4, docs/PX4.md's
/// checklist's (said once), then the operator's `--px4-param`s, which override them.
fn sitl_px4_params(mission: &Mission, operator: &[String]) -> Vec<String> {
    let px4 = formation::sitl_cmd::firmware_for(mission) == formation_sitl::px4::Firmware::Px4;
    let checklist: &[&str] = if px4 { &formation::daemon::handshake::PX4_CHECKLIST_PARAMS } else { &[] };
    if px4 {
        let set: Vec<String> = checklist.iter().map(|p| p.replace('=', " = ")).collect();
        let then =
            if operator.is_empty() { String::new() } else { format!(", then --px4-param {}", operator.join(" ")) };
        println!("built-in SITL as PX4: {} as docs/PX4.md's checklist sets it{then}", set.join(", "));
    }
    checklist.iter().map(|p| (*p).to_owned()).chain(operator.iter().cloned()).collect()
}

/// Which links of `mission` are signed, said before the flight starts.
fn announce_signing(mission: &Mission) {
    let signed: Vec<String> = mission
        .vehicles
        .iter()
        .zip(&mission.signing.key_files)
        .filter(|(_, file)| file.is_some())
        .map(|(v, _)| v.id.to_string())
        .collect();
    if signed.is_empty() {
        println!("MAVLink 2 signing: off (the mission names no key file); every link unsigned");
    } else {
        println!(
            "MAVLink 2 signing: on for vehicles {} of {}; unsigned frames {}",
            signed.join(", "),
            mission.vehicles.len(),
            if mission.signing.require { "dropped (signing.require)" } else { "accepted and counted" }
        );
    }
}

/// Where the flight's files are, and how it ended.
fn print_end(report: &formation::daemon::FlyReport) {
    if report.out_dir.exists() {
        println!("wrote {}", report.out_dir.display());
    } else {
        println!("no vehicle was heard: nothing recorded, {} not kept", report.out_dir.display());
    }
    match report.exit_code() {
        0 => println!("{}", report.outcome),
        6 => eprintln!("error: {}, but its recording is incomplete: {}", report.outcome, report.recording.join("; ")),
        _ => eprintln!("error: {}", report.outcome),
    }
}

fn run_sitl(args: cli::SitlArgs) -> Result<ExitCode> {
    let mut mission = load(&args.mission)?;
    if let Some(autopilot) = args.autopilot {
        mission.set_autopilot(autopilot);
    }
    let link_faults = args.link.faults();
    link_faults.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    let options = formation::sitl_cmd::SitlOptions {
        bind: args.bind,
        port_base: args.port_base,
        peer: if args.peer_port_base == 0 { None } else { Some((args.peer, args.peer_port_base)) },
        lockstep: args.lockstep,
        disturbance: args.disturbance == cli::DisturbanceArg::Mission,
        link_faults,
        script: parse_faults(&args.faults)?,
        signing_key: args.signing_key.clone(),
        firmware: formation::sitl_cmd::firmware_for(&mission),
        px4_params: args.px4_params.clone(),
    };
    let mut config = formation::sitl_cmd::world_config(&mission, &options, None)?;
    if let Some(rate) = args.telemetry_hz {
        config.telemetry.odometry_hz = rate;
        config.telemetry.local_position_ned_hz = rate;
        config.telemetry.attitude_quaternion_hz = rate;
    }
    if let Some(duration) = args.duration {
        if !(duration.is_finite() && duration > 0.0) {
            bail!("--duration {duration}: expected a number of seconds > 0");
        }
        config.duration_s = Some(duration);
    }
    // Held while the SITL runs; lockstep too, where every simulated step waits on wake-ups.
    let (_cpu_latency_request, _) = formation::cpu_latency::request(args.cpu_latency.us);
    let rt = runtime()?;
    rt.block_on(async {
        let world = formation_sitl::world::start(config).await.context("starting the SITL")?;
        for (spec, address) in mission.vehicles.iter().zip(&world.addresses) {
            // One line per vehicle, machine-readable: tests and scripts read the ports here.
            println!("vehicle {} listening on {address}", spec.id);
        }
        use std::io::Write;
        std::io::stdout().flush()?;
        tokio::select! {
            () = shutdown_signal() => { world.shutdown(); }
            () = async {
                while !world.finished() {
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                }
            } => {}
        }
        let stats = world.join().await?;
        println!("simulated {:.3} s in {:.3} s of wall time", stats.sim_time_s, stats.wall_time_s);
        for line in formation::sitl_cmd::stats_lines(&stats) {
            println!("{line}");
        }
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
}

fn run_keygen(args: cli::KeygenArgs) -> Result<ExitCode> {
    formation::keyfile::generate(&args.file, args.force)?;
    println!("wrote a new signing key to {} (mode 0600)", args.file.display());
    Ok(ExitCode::SUCCESS)
}

fn run_provision(args: cli::ProvisionArgs) -> Result<ExitCode> {
    let mission = load(&args.mission)?;
    if !(args.timeout.is_finite() && (0.1..=3600.0).contains(&args.timeout)) {
        bail!("--timeout {}: expected a number of seconds from 0.1 to 3600", args.timeout);
    }
    let local = LocalPorts::from_args(&args.listen)?;
    let (endpoints, _serial_bridges) = vehicle_endpoints(&mission, &local)?;
    let timeout = std::time::Duration::from_secs_f64(args.timeout);
    let results = runtime()?.block_on(formation::provision::run(&mission, endpoints, timeout));
    let mut failed = false;
    for (vehicle, result) in results {
        match result {
            Ok(formation::provision::Provisioned::KeySet) => {
                println!("vehicle {vehicle}: key set, its frames are signed")
            }
            Ok(formation::provision::Provisioned::AlreadySigning) => {
                println!("vehicle {vehicle}: already signs with this key")
            }
            Err(error) => {
                failed = true;
                eprintln!("error: {:#}", anyhow::Error::from(error));
            }
        }
    }
    Ok(if failed { ExitCode::FAILURE } else { ExitCode::SUCCESS })
}

fn run_study(args: cli::StudyArgs) -> Result<ExitCode> {
    use formation::study;
    let mission = load(&args.mission)?;
    let jobs = args.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from));
    let options = study::StudyOptions {
        laws: args.guidance,
        rates_hz: args.rates_hz,
        latencies_ms: args.latencies_ms,
        jitters_ms: args.jitter_ms,
        losses: args.loss,
        seed: args.seed,
        over_mavlink: args.over_mavlink,
        jobs: jobs.max(1),
    };
    options.validate(&mission)?;
    let out = out_dir::prepare(args.out.as_deref(), &mission.name, "study", args.force)?.path;
    let cells = options.cells().len();
    let bar = indicatif::ProgressBar::new(cells as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} cells, {elapsed} ({eta} left)")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let started = std::time::Instant::now();
    let results = study::run(&mission, &options, &out.join("flights"), &|done, _| bar.set_position(done as u64));
    bar.finish_and_clear();
    let markdown = study::markdown(&mission, &options, &results);
    let written = study::write(&out, &mission, &options, &results, &markdown)?;
    println!("{markdown}");
    println!("{cells} cells in {:.1} s; wrote {}", started.elapsed().as_secs_f64(), out.display());
    for path in written {
        println!("{}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}
