//! `formation fly`: a mission flown over MAVLink, against the built-in SITL (`--sitl`) or
//! the vehicles' own sockets; the options checked before any network step, the flight's
//! figures printed after, and its outcome as the exit status (`cli::Command::Fly` lists them).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{anyhow, bail, Context, Result};
use formation::mission::Mission;

use super::endpoints::{vehicle_endpoints, LocalPorts};
use super::{load, parse_faults, print_summary, runtime, shutdown};
use crate::{cli, out_dir};

/// `fly MISSION [options]`.
pub fn run(args: cli::FlyArgs) -> Result<ExitCode> {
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
    options.trace_rate_hz = args.trace.trace_rate_hz;
    formation::record::check_trace_rate(options.trace_rate_hz, options.rate_hz, "the guidance rate")?;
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
    if args.world.is_some() && !args.sitl {
        bail!("--world needs --sitl: a world file describes the built-in SITL's vehicles");
    }
    // Read before any network step: a bad world file is refused like a bad option.
    let world = super::sitl::world_for(args.world.as_deref(), &mission)?;
    let mut truth = None;
    let rate = formation::check::rate_problem(&mission, options.guidance, Some(options.rate_hz), options.lockstep);
    if let Some(problem) = rate {
        // What the preflight would refuse after discovery and its link check, said at once.
        return Err(Refused(problem).into());
    }
    // The reference `check` refuses (separation, limits), refused before any socket: the
    // whole formation's, also when this process flies one shard of it.
    formation::check::certify(&mission).map_err(Refused)?;
    let (mission, shard) = shard_of(&args, mission)?;
    let out = out_dir::prepare(args.out.as_deref(), &mission.name, "fly", args.force)?;
    options.out_dir = out.path.clone();
    announce_signing(&mission);
    let flown = runtime().and_then(|rt| {
        rt.block_on(async {
            let gate = join_shard(shard.as_ref(), &mission).await?;
            options.shard = daemon_gate(gate.as_ref());
            let (world, endpoints) = if args.sitl {
                let sitl = formation::sitl_world::SitlOptions {
                    lockstep: args.lockstep,
                    disturbance: args.disturbance == cli::DisturbanceArg::Mission,
                    link_faults,
                    script,
                    firmware: formation::sitl_world::firmware_for(&mission),
                    px4_params: sitl_px4_params(&mission, &args.px4_params),
                    world,
                    ..formation::sitl_world::SitlOptions::ephemeral()
                };
                let (world, endpoints) = formation::sitl_fleet::start_fleet_for(&mission, &sitl, |_, _| {})
                    .context("starting the built-in SITL")?;
                truth = world.truth().map(|t| Arc::new(t) as Arc<dyn formation::record::TruthSource>);
                options.disturbance_label = Some(if sitl.disturbance { "mission" } else { "none" }.to_owned());
                options.actuators_label = Some(mission.simulation.actuators.to_string());
                (Some(world), (endpoints, Vec::new()))
            } else {
                (None, vehicle_endpoints(&mission, &local)?)
            };
            let (endpoints, _serial_bridges) = endpoints;
            let report = daemon::run(mission, endpoints, options, truth, shutdown::signal()).await?;
            if let Some(world) = world {
                world.shutdown();
                let _ = world.join().await;
            }
            finish_shard(gate, &report.out_dir).await?;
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

#[cfg(feature = "cluster")]
type Shard = super::shard::ShardPlan;
#[cfg(feature = "cluster")]
type Gate = Arc<super::shard::ClusterGate>;
#[cfg(not(feature = "cluster"))]
type Shard = std::convert::Infallible;
#[cfg(not(feature = "cluster"))]
type Gate = std::convert::Infallible;

/// `--shard K/N`: the mission of this shard's block, and the plan of its shard; refused in
/// a build without the cluster layer.
#[cfg(feature = "cluster")]
fn shard_of(args: &cli::FlyArgs, mission: Mission) -> Result<(Mission, Option<Shard>)> {
    let Some(text) = &args.shard else { return Ok((mission, None)) };
    let plan = super::shard::ShardPlan::new(text, &mission, &args.mission)?;
    Ok((plan.mission(&mission), Some(plan)))
}

#[cfg(not(feature = "cluster"))]
fn shard_of(args: &cli::FlyArgs, mission: Mission) -> Result<(Mission, Option<Shard>)> {
    match &args.shard {
        None => Ok((mission, None)),
        Some(text) => bail!(
            "--shard {text}: this formation was built without the cargo feature `cluster`; build it with `--features cluster` to fly shards"
        ),
    }
}

/// Joins the formation before anything of the flight starts, so the others can reach it.
#[cfg(feature = "cluster")]
async fn join_shard(shard: Option<&Shard>, mission: &Mission) -> Result<Option<Gate>> {
    match shard {
        Some(plan) => Ok(Some(super::shard::ClusterGate::join(plan, mission).await?)),
        None => Ok(None),
    }
}

#[cfg(not(feature = "cluster"))]
async fn join_shard(shard: Option<&Shard>, _: &Mission) -> Result<Option<Gate>> {
    match shard {
        Some(never) => match *never {},
        None => Ok(None),
    }
}

/// The shard's gate as the daemon takes it.
#[cfg(feature = "cluster")]
fn daemon_gate(gate: Option<&Gate>) -> Option<Arc<dyn formation::daemon::shard::ShardGate>> {
    gate.map(|g| g.clone() as Arc<dyn formation::daemon::shard::ShardGate>)
}

#[cfg(not(feature = "cluster"))]
fn daemon_gate(_: Option<&Gate>) -> Option<Arc<dyn formation::daemon::shard::ShardGate>> {
    None
}

/// After the flight: the start skew, `shard.json`, and leaving the formation.
#[cfg(feature = "cluster")]
async fn finish_shard(gate: Option<Gate>, out: &std::path::Path) -> Result<()> {
    match gate {
        Some(gate) => gate.finish(out).await,
        None => Ok(()),
    }
}

#[cfg(not(feature = "cluster"))]
async fn finish_shard(_: Option<Gate>, _: &std::path::Path) -> Result<()> {
    Ok(())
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
    options.tlog =
        formation::tlog::TlogOptions { policy: args.tlog.unwrap_or_default(), file_bytes: args.tlog_file_mb << 20 };
    options
}

/// The ground stations of `--gcs` after the mission's `fly.gcs`, resolved, and their rate
/// checked as the daemon checks it, here before any network step.
fn gcs_targets(args: &cli::FlyArgs, mission: &Mission) -> Result<Vec<std::net::SocketAddr>> {
    let mut targets = Vec::with_capacity(mission.fly.gcs.len() + args.gcs.len());
    for (index, address) in mission.fly.gcs.iter().enumerate() {
        let resolved = formation::link::address::resolve_udp(address)
            .map_err(|e| anyhow!("fly.gcs[{index}] = \"udpout:{address}\": {}", e.reason()))?;
        targets.push(resolved);
    }
    for text in &args.gcs {
        targets.push(formation::link::address::gcs(text).with_context(|| format!("--gcs {text}"))?);
    }
    formation::daemon::check_gcs_rate(args.gcs_rate_hz)?;
    Ok(targets)
}

fn local_ports(args: &cli::FlyArgs) -> Result<LocalPorts> {
    if args.sitl && (args.listen.listen.is_some() || args.listen.port_base.is_some()) {
        bail!("--listen and --port-base are for vehicles outside this process: --sitl binds ephemeral loopback ports");
    }
    LocalPorts::from_args(&args.listen)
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
        draw_report(report);
    }
    print_end(report);
}

/// The flight's report, drawn on a thread while Ctrl-C and SIGTERM are listened to (the
/// flight's own handler no longer is): a large fleet's report takes minutes, and a signal
/// then ends the process with the flight's exit status, its records complete on disk.
fn draw_report(report: &formation::daemon::FlyReport) {
    let out = report.out_dir.clone();
    let drawing =
        std::thread::spawn(move || formation::report::write_report(&out, &formation::report::ReportOptions::default()));
    let stop = super::shutdown::flag().ok();
    while !drawing.is_finished() {
        if stop.as_ref().is_some_and(|s| s.load(std::sync::atomic::Ordering::SeqCst)) {
            eprintln!(
                "report interrupted: the flight's records in {} are complete; `formation report {}` draws it",
                report.out_dir.display(),
                report.out_dir.display()
            );
            print_end(report);
            std::process::exit(i32::from(report.exit_code()));
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    match drawing.join() {
        Ok(Ok(written)) => println!("report: {} files", written.len()),
        Ok(Err(e)) => tracing::warn!("report not drawn: {:#}", anyhow::Error::from(e)),
        Err(_) => tracing::warn!("report not drawn: its thread panicked"),
    }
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
    let px4 = formation::sitl_world::firmware_for(mission) == formation_sitl::px4::Firmware::Px4;
    let checklist = if px4 { formation::daemon::handshake::px4_checklist_params(mission) } else { Vec::new() };
    if px4 {
        let set: Vec<String> = checklist.iter().map(|p| p.replace('=', " = ")).collect();
        let then =
            if operator.is_empty() { String::new() } else { format!(", then --px4-param {}", operator.join(" ")) };
        println!("built-in SITL as PX4: {} as docs/PX4.md's checklist sets it{then}", set.join(", "));
    }
    checklist.into_iter().chain(operator.iter().cloned()).collect()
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
