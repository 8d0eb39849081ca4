//! `formation fly`: the daemon that flies a mission over MAVLink. The lifecycle (discover →
//! handshake ([`handshake`]) → telemetry rates → preflight ([`preflight`]) → start-pose check → hold stream → Offboard → arm → mission → hold →
//! on_complete), each step bounded by a timeout with a message naming what failed
//! (`flight`); the control loop on its own thread ([`control`]); failsafes; recording
//! (`recorder`, [`crate::tlog`], `links.json`: `links_report`); the live status.
//!
//! The shell is handed its resources ([`run`] takes bound sockets and a shutdown future), so
//! tests fly on ephemeral loopback ports. Decisions are in `lifecycle` (pure); [`run`]
//! starts the links, the recorder and the control thread, flies the lifecycle until it ends
//! or `shutdown` resolves, then stops everything and writes the records.

pub(crate) mod ballast;
pub mod control;
pub mod ctl;
mod dispatch;
pub mod failsafe;
mod flight;
mod gcs;
pub mod handshake;
pub(crate) mod lifecycle;
pub(crate) mod links_report;
pub mod live;
mod operation;
pub mod operator;
pub(crate) mod outcome;
pub mod preflight;
pub(crate) mod recorder;
pub mod shard;
pub mod stats;

use std::future::Future;
use std::io::IsTerminal;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use serde::Serialize;

use crate::guidance::GuidanceMode;
use crate::link::codec::Identity;
use crate::link::gate::GateLimits;
use crate::link::{CompanionClock, LinkConfig, LinkSigning, TelemetrySignal, VehicleClockBound, VehicleLink};
use crate::metrics::MetricsAccumulator;
use crate::mission::Mission;
use crate::record::{TraceFile, TraceFormat, TraceMetadata, TraceSettings, TruthSource};
use crate::summary::{Settings, Summary};
use crate::tlog::{TlogOptions, TlogWriter};
use ballast::Ballast;
use control::{ControlSetup, ControlShared, Lockstep, LoopStatus, Pacing, Realtime, Request};
use flight::{Flight, FlightSides, Scheduling};
pub(crate) use gcs::GcsCounts;
use gcs::{GcsForwarder, GcsSetup};
pub(crate) use links_report::LinksReport;
use operation::Dispatch;
pub(crate) use outcome::OutcomeRecord;
pub use outcome::{Ending, FlyError, FlyOutcome};
use recorder::{Recorder, RecorderSinks, SummaryBuilder};

/// Settings of one flight that are not in the mission.
#[derive(Debug, Clone)]
pub struct FlyOptions {
    /// Guidance rate [default: the mission's `guidance.rate_hz`].
    pub rate_hz: f64,
    /// Lockstep with a lockstep SITL instead of the wall clock.
    pub lockstep: bool,
    /// Real time: spin this long before each deadline.
    pub spin: Duration,
    /// Real time: align the tick phase to the telemetry once before the mission.
    pub align_to_telemetry: bool,
    /// Real time, once aligned: spin through the window before each tick, reading the
    /// sockets on the control thread too (lowest latency; costs up to half a core at 1 kHz).
    pub busy_poll: bool,
    /// Bound the CPUs' wake-up latency to this many µs for the flight (`None`: leave the
    /// kernel's idle states alone); see [`crate::cpu_latency`].
    pub cpu_latency_us: Option<u32>,
    /// Run the control thread under `SCHED_FIFO` at this priority (`None`: the default
    /// policy); see [`crate::rt_priority`].
    pub rt_priority: Option<u8>,
    /// Where the flight's files go (created if missing): `trace.parquet` (or `trace.csv`),
    /// `summary.json`, `flight.tlog`, `links.json`, `outcome.json`.
    pub out_dir: PathBuf,
    /// Format of the trace.
    pub trace_format: TraceFormat,
    /// Rows per vehicle per second in the trace, Hz, at most `rate_hz` (`None`: every
    /// tick); the metrics and the summary use every tick.
    pub trace_rate_hz: Option<f64>,
    /// Id of the flight, in its summary and its Parquet trace.
    pub(crate) run_id: String,
    /// Show the live status bar (a terminal); otherwise plain log lines.
    pub live_status: bool,
    /// What the vehicles' disturbance is, for the summary (`mission`, `none`, or unknown).
    pub disturbance_label: Option<String>,
    /// What the vehicles' actuators are, for the summary (`rotors`, `ideal`, or unknown).
    pub actuators_label: Option<String>,
    /// The law the vehicles are flown with [default: the mission's `guidance.law`, else
    /// `discrete-gsmc`, which real links need].
    pub guidance: GuidanceMode,
    /// Ground stations the flight is shown to, resolved (`fly` puts the mission's `fly.gcs`
    /// and then `--gcs` here; empty: none).
    pub gcs: Vec<SocketAddr>,
    /// Rate of each message id per vehicle forwarded to the ground stations, and of the
    /// named values, Hz.
    pub gcs_rate_hz: f64,
    /// Which frames `flight.tlog` keeps, and its files' largest size ([`crate::tlog`]).
    pub tlog: TlogOptions,
    /// The other shards when this flight is one shard of a formation (`None`: it is the
    /// whole formation): readiness before arming, the start instant, the failsafe.
    pub shard: Option<std::sync::Arc<dyn shard::ShardGate>>,
}

impl FlyOptions {
    /// The mission's rate, real time, into `out_dir`.
    pub fn new(mission: &Mission, out_dir: PathBuf) -> FlyOptions {
        FlyOptions {
            rate_hz: mission.guidance.rate_hz,
            lockstep: false,
            spin: Duration::from_micros(150),
            align_to_telemetry: true,
            busy_poll: false,
            cpu_latency_us: Some(0),
            rt_priority: Some(crate::rt_priority::DEFAULT_PRIORITY),
            out_dir,
            trace_format: TraceFormat::default(),
            trace_rate_hz: None,
            run_id: crate::summary::new_run_id(),
            live_status: std::io::stderr().is_terminal(),
            disturbance_label: None,
            actuators_label: None,
            guidance: mission.guidance.law.unwrap_or(GuidanceMode::DiscreteGsmc),
            gcs: Vec::new(),
            gcs_rate_hz: crate::link::gcs::DEFAULT_GCS_RATE_HZ,
            tlog: TlogOptions::default(),
            shard: None,
        }
    }
}

/// Worker threads of the tokio runtime the network tasks run on. One is enough for hundreds
/// of vehicles (a datagram costs a few µs), and a second only adds wake-ups: an idle worker is
/// woken to steal what the busy one already handles, and on a 2-core machine every such
/// wake-up competes with the control thread.
pub const NETWORK_WORKER_THREADS: usize = 1;

/// Lockstep: once a hold's first new sample has arrived, how long (wall) the loop waits for the
/// heartbeat that ends the hold (sitl/LOCKSTEP.md) from a vehicle that did not end the last
/// one with a heartbeat (a simulator that does not). A vehicle that did is waited for longer
/// (`control`'s lockstep pacing): the loop never waits on the wall clock for a sample, which a jittery
/// or lossy link may hold back until the simulation has the answers to the others.
pub(crate) const LOCKSTEP_PARTIAL_WAIT: Duration = Duration::from_millis(5);

/// One vehicle's socket (bound by the caller) and where the vehicle listens (`None`: learn
/// it from the vehicle's first frame).
#[derive(Debug)]
pub struct VehicleEndpoint {
    /// The companion's socket for this vehicle.
    pub socket: std::net::UdpSocket,
    /// Where the vehicle listens; `None`: learn it from its autopilot's first frame.
    pub peer: Option<SocketAddr>,
}

/// What a flight leaves behind.
#[derive(Debug, Clone)]
pub struct FlyReport {
    /// How it ended (also in `outcome.json`).
    pub outcome: FlyOutcome,
    /// The summary written (when the mission started).
    pub summary: Option<Summary>,
    /// The link and loop statistics written to `links.json`.
    pub links: LinksReport,
    /// Where its files were written (`FlyOptions::out_dir`).
    pub out_dir: PathBuf,
    /// What its recording lacks, one sentence each (a trace or tlog cut by a full disk or a
    /// file-size limit, a summary that could not be written); empty when complete.
    pub recording: Vec<String>,
}

impl FlyReport {
    /// The process exit status: the outcome's ([`FlyOutcome::exit_code`]), but 6 for a
    /// mission completed whose recording is incomplete.
    pub fn exit_code(&self) -> u8 {
        OutcomeRecord::new(&self.outcome, &self.recording).exit_status
    }
}

/// Flies `mission` with one bound socket per vehicle (in mission order) until it completes,
/// fails, or `shutdown` resolves (then every vehicle is put in HOLD: exit status 130). Must be
/// called inside a multi-threaded tokio runtime. Everything is recorded in
/// `options.out_dir`: the trace, `summary.json`, `flight.tlog`, `links.json`, `outcome.json`.
/// `truth` (a simulator that knows where its vehicles really are; `None` for real vehicles)
/// adds the true positions to the trace and the true shape error to the summary.
pub async fn run(
    mission: Mission,
    endpoints: Vec<VehicleEndpoint>,
    options: FlyOptions,
    truth: Option<Arc<dyn TruthSource>>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<FlyReport, FlyError> {
    check_options(&mission, endpoints.len(), &options)?;
    let signing = crate::link::signing::for_mission(&mission.signing)?;
    let out = options.out_dir.clone();
    let created = !out.exists();
    std::fs::create_dir_all(&out).map_err(output_error(&out))?;
    let ballast = create_ballast(&out);
    let clock = CompanionClock::start();
    let control = ControlShared::new();
    let (port, requests) = operator::channel();
    let gcs = start_gcs(&mission, &options, clock, &control, &port)?;
    let tap = gcs.as_ref().map(|g| g.tap.clone());
    let tlog_path = out.join("flight.tlog");
    let tlog_ballast = ballast.clone();
    let release = Box::new(move |e: &std::io::Error| {
        if let Some(ballast) = &tlog_ballast {
            ballast.release_on(e);
        }
    });
    let tlog = TlogWriter::create_with_hook(&tlog_path, options.tlog, release).map_err(output_error(&tlog_path))?;
    let signal = Arc::new(TelemetrySignal::default());
    let sinks = LinkSinks { tlog: &tlog, signal: &signal, gcs: tap.as_ref() };
    let pacing = loop_pacing(&options);
    let links = start_links(&mission, endpoints, signing, clock, sinks, pacing.runs_on_wall_clock())?;
    let period_s = 1.0 / options.rate_hz;
    let figures = operation::OperatorFigures::of(&mission);
    let recorder = start_recorder(&mission, &options, pacing.as_ref(), period_s, ballast.clone(), &control, truth)?;
    let setup = ControlSetup {
        mission: mission.clone(),
        gains: mission.guidance.gains,
        law: options.guidance,
        links: links.clone(),
        clock,
        signal,
        period: Duration::from_secs_f64(period_s),
        pacing: pacing.clone(),
        recorder: Some(recorder.sender()),
    };
    // Held until this function returns (the kernel drops it if the process dies first).
    let (_cpu_latency_request, cpu_latency) = crate::cpu_latency::request(options.cpu_latency_us);
    let (control_thread, rt_priority) = spawn_control(setup, control.clone(), options.rt_priority)?;
    let scheduling = Scheduling { cpu_latency, rt_priority };
    let dispatch = Dispatch::new();
    let sides = FlightSides { gcs: tap, dispatch: dispatch.clone(), figures };
    let flight = Arc::new(Flight::new(mission, options, links, control.clone(), pacing, scheduling, sides));
    // links.json every second and the live status.
    let side = tokio::spawn(side_tasks(flight.clone(), out.join("links.json")));
    let deciding = spawn_dispatch(&flight, dispatch, requests);
    let ctl = start_ctl(&out, port);
    let outcome = fly_until_done(&flight, shutdown).await;
    side.abort();
    if let Some(ctl) = ctl {
        ctl.finish().await;
    }
    for task in deciding {
        task.abort();
    }
    flight.announce_outcome(&outcome);
    let (status, summary, recording) = stop(&control, control_thread, recorder).await;
    let mut links_report = links_report::links_report(&flight, &status);
    if let Some(gcs) = gcs {
        links_report.gcs = Some(gcs.finish().await);
    }
    let operator = OperatorRecord { commands: flight.dispatch.log(), clock_ramps: status.warp.history() };
    let recording = write_records(&out, (&outcome, &operator), &links_report, recording, tlog);
    drop(ballast);
    if created && links_report.vehicles.iter().all(|v| v.counters.frames_in == 0) {
        // No vehicle was ever heard: the directory holds empty files only.
        if let Err(e) = std::fs::remove_dir_all(&out) {
            tracing::warn!("removing {}, where nothing was recorded: {e}", out.display());
        }
    }
    Ok(FlyReport { outcome, summary, links: links_report, out_dir: out, recording })
}

/// One socket per vehicle, the rates within what the daemon runs at, and a reference that
/// keeps the minimum separation and the mission's `[limits]`.
fn check_options(mission: &Mission, sockets: usize, options: &FlyOptions) -> Result<(), FlyError> {
    if sockets != mission.vehicles.len() {
        return Err(FlyError::Endpoints { sockets, vehicles: mission.vehicles.len() });
    }
    if !(options.rate_hz.is_finite() && (1.0..=10_000.0).contains(&options.rate_hz)) {
        return Err(FlyError::Rate(options.rate_hz));
    }
    check_gcs_rate(options.gcs_rate_hz)?;
    check_gcs_ids(mission, options)?;
    crate::record::check_trace_rate(options.trace_rate_hz, options.rate_hz, "the guidance rate")?;
    crate::check::certify(mission).map_err(FlyError::Reference)?;
    Ok(())
}

/// Ground stations only for a fleet whose system ids are unique across its networks.
fn check_gcs_ids(mission: &Mission, options: &FlyOptions) -> Result<(), FlyError> {
    if options.gcs.is_empty() {
        return Ok(());
    }
    let mut holders: std::collections::BTreeMap<u8, Vec<String>> = std::collections::BTreeMap::new();
    for index in 0..mission.vehicles.len() {
        holders.entry(mission.vehicles[index].id).or_default().push(mission.vehicle_name(index));
    }
    match holders.into_values().find(|names| names.len() > 1) {
        Some(names) => Err(FlyError::GcsSharedIds { shared: names.join(" and ") }),
        None => Ok(()),
    }
}

/// The rate of each message sent to the ground stations, Hz: 0.1–1000.
pub fn check_gcs_rate(rate_hz: f64) -> Result<(), FlyError> {
    if !(rate_hz.is_finite() && (0.1..=1000.0).contains(&rate_hz)) {
        return Err(FlyError::GcsRate(rate_hz));
    }
    Ok(())
}

/// Starts the control loop's thread, which puts itself under `SCHED_FIFO` at `priority`
/// before its first tick; returns it and how that went.
fn spawn_control(
    setup: ControlSetup,
    shared: Arc<ControlShared>,
    priority: Option<u8>,
) -> Result<(JoinHandle<LoopStatus>, crate::rt_priority::RtPriorityStatus), FlyError> {
    let (raised_tx, raised) = std::sync::mpsc::sync_channel(1);
    let thread = std::thread::Builder::new()
        .name("formation-control".into())
        .spawn(move || {
            let _ = raised_tx.send(crate::rt_priority::raise_current(priority));
            control::run(setup, shared)
        })
        .map_err(FlyError::Thread)?;
    Ok((thread, raised.recv().unwrap_or_default()))
}

/// The run directory's reserve of disk space; a flight without one (it could not be written)
/// goes on, warned.
fn create_ballast(out: &Path) -> Option<Ballast> {
    Ballast::create(out)
        .inspect_err(|e| {
            tracing::warn!("no disk space reserve in {}: {e}; a full disk may cut the trace's end", out.display())
        })
        .ok()
}

/// The records after the flight, the most valuable first: `links.json`, `outcome.json` (with
/// every recording problem so far), and only then the tlog is closed (the largest, the one a
/// full disk hits first); a tlog that fails at its close is added to `outcome.json` after.
/// Returns every recording problem, one sentence each.
fn write_records(
    out: &Path,
    (outcome, operator): (&FlyOutcome, &OperatorRecord),
    links: &LinksReport,
    mut recording: Vec<String>,
    tlog: TlogWriter,
) -> Vec<String> {
    let tlog_problem = |e: &dyn std::fmt::Display| format!("flight.tlog stopped: {e}");
    if let Some(e) = tlog.failure() {
        recording.push(tlog_problem(&e));
    }
    let links_path = out.join("links.json");
    if let Err(e) = write_json(&links_path, links) {
        tracing::error!("writing {}: {e}", links_path.display());
        recording.push(format!("{}: {e}", links_path.display()));
    }
    let known = recording.len();
    write_outcome(out, outcome, &recording, operator);
    match tlog.close() {
        Err(e) if recording.iter().all(|p| !p.starts_with("flight.tlog")) => recording.push(tlog_problem(&e)),
        _ => {}
    }
    if recording.len() > known {
        write_outcome(out, outcome, &recording, operator);
    }
    recording
}

/// `outcome.json`: how the flight ended, its exit status, and what its recording lacks.
/// What the operator did to a flight, for `outcome.json`.
struct OperatorRecord {
    commands: Vec<operation::CommandRecord>,
    clock_ramps: Vec<crate::shaper::warp::Ramp>,
}

fn write_outcome(out: &Path, outcome: &FlyOutcome, recording: &[String], operator: &OperatorRecord) {
    let path = out.join("outcome.json");
    let record = OutcomeRecord {
        commands: &operator.commands,
        clock_ramps: &operator.clock_ramps,
        ..OutcomeRecord::new(outcome, recording)
    };
    if let Err(e) = write_json(&path, &record) {
        tracing::error!("writing {}: {e}", path.display());
    }
}

/// The error of a file or directory at `path` that could not be written.
fn output_error(path: &Path) -> impl FnOnce(std::io::Error) -> FlyError {
    let path = path.to_owned();
    move |source| FlyError::Output { path, source }
}

/// The operator's socket in the run directory (`formation ctl`); a flight without it (the
/// socket could not be made, another flight answers on it) goes on, warned: Ctrl-C still
/// holds every vehicle.
fn start_ctl(out: &Path, port: operator::OperatorPort) -> Option<ctl::CtlServer> {
    ctl::CtlServer::start(out, port)
        .inspect_err(|e| {
            let e = crate::error_chain::chain(e);
            tracing::warn!("no operator socket: {e}; formation ctl cannot reach this flight");
        })
        .ok()
}

/// The ground-station forwarder, when the flight has ground stations.
fn start_gcs(
    mission: &Mission,
    options: &FlyOptions,
    clock: CompanionClock,
    control: &Arc<ControlShared>,
    port: &operator::OperatorPort,
) -> Result<Option<GcsForwarder>, FlyError> {
    if options.gcs.is_empty() {
        return Ok(None);
    }
    let setup = GcsSetup {
        targets: options.gcs.clone(),
        rate_hz: options.gcs_rate_hz,
        identity: Identity { system_id: mission.fly.system_id, component_id: mission.fly.component_id },
        vehicles: mission.vehicles.iter().map(|v| v.id).collect(),
        clock,
        control: control.clone(),
        legs: u16::try_from(mission.legs.len()).unwrap_or(u16::MAX),
        port: Some(port.clone()),
        signing: gcs_signing(mission)?,
        require_signed: mission.signing.require,
    };
    GcsForwarder::start(setup).map(Some).map_err(FlyError::GcsSocket)
}

/// The key ground stations sign their commands with: the formation's `signing.key_file`.
fn gcs_signing(mission: &Mission) -> Result<Option<LinkSigning>, FlyError> {
    let Some(path) = &mission.signing.key_file else { return Ok(None) };
    Ok(Some(LinkSigning { key: crate::keyfile::load(path)?, require: mission.signing.require }))
}

/// Where every link's received frames go besides the link itself.
struct LinkSinks<'a> {
    /// Every frame, recorded.
    tlog: &'a TlogWriter,
    /// Wakes the control thread on telemetry.
    signal: &'a Arc<TelemetrySignal>,
    /// The ground stations' queue, if any.
    gcs: Option<&'a crate::link::gcs::GcsTap>,
}

/// One link per vehicle, in mission order, signed as `signing` says (one entry per vehicle),
/// every frame recorded in the tlog.
fn start_links(
    mission: &Mission,
    endpoints: Vec<VehicleEndpoint>,
    signing: Vec<Option<LinkSigning>>,
    clock: CompanionClock,
    sinks: LinkSinks<'_>,
    delay_from_timesync: bool,
) -> Result<Vec<VehicleLink>, FlyError> {
    mission
        .vehicles
        .iter()
        .zip(endpoints)
        .zip(signing)
        .enumerate()
        .map(|(index, ((spec, endpoint), signing))| {
            // The companion's id on the vehicle's network.
            let identity =
                Identity { system_id: mission.companion_system_id(index), component_id: mission.fly.component_id };
            let gate = GateLimits::for_airframe(
                &mission.airframe,
                &mission.guidance.force_bound_n,
                &mission.guidance.torque_bound_nm,
                mission.safety.gate_tolerances,
            );
            let clock_bound = if delay_from_timesync { VehicleClockBound::Wall } else { VehicleClockBound::Lockstep };
            let config = LinkConfig {
                delay_from_timesync,
                clock_bound,
                gate: Some(gate),
                signing,
                gcs: sinks.gcs.cloned(),
                network: mission.network_of(index).map(|n| n.name.as_str().into()),
                ..LinkConfig::new(spec.id, identity, endpoint.peer)
            };
            VehicleLink::start(endpoint.socket, config, clock, Some(sinks.tlog.sink()), sinks.signal.clone())
                .map_err(|source| FlyError::Socket { vehicle: mission.vehicle_name(index), source })
        })
        .collect()
}

/// The recorder thread: the trace (no force or torque columns: the companion cannot measure
/// them; the true positions when there is a `truth`), the metrics, and `summary.json` every
/// second.
fn start_recorder(
    mission: &Mission,
    options: &FlyOptions,
    pacing: &dyn Pacing,
    period_s: f64,
    ballast: Option<Ballast>,
    control: &Arc<ControlShared>,
    truth: Option<Arc<dyn TruthSource>>,
) -> Result<Recorder, FlyError> {
    let out = &options.out_dir;
    let metrics = MetricsAccumulator::for_mission(mission, mission.fly.duration_s);
    let settings = fly_settings(mission, options, pacing, period_s);
    let trace_settings = TraceSettings {
        format: options.trace_format,
        rate_hz: options.trace_rate_hz,
        wrench: false,
        truth: truth.is_some(),
        networks: mission.has_networks(),
    };
    let metadata = TraceMetadata {
        run_id: options.run_id.clone(),
        mission: mission.name.clone(),
        source: "fly".to_owned(),
        guidance: settings.guidance.clone().unwrap_or_default(),
        trace_rate_hz: options.trace_rate_hz,
    };
    let trace_path = out.join(options.trace_format.file_name());
    let trace = TraceFile::create(out, &trace_settings, &metadata).map_err(output_error(&trace_path))?;
    let summary_mission = mission.clone();
    let (run_id, trace_format) = (options.run_id.clone(), options.trace_format.to_string());
    // The PX4 route's clamps as the loop counted them when the summary is written (the last
    // one after the loop stopped).
    let px4 = (0..mission.vehicles.len()).any(|i| mission.autopilot(i) == crate::mission::AutopilotKind::Px4);
    let loop_status = control.clone();
    let summary: SummaryBuilder = Box::new(move |m, finals| Summary {
        run_id: run_id.clone(),
        trace_format: trace_format.clone(),
        thrust_body_clamps: px4.then(|| loop_status.status().thrust_body_clamps),
        clock_ramps: loop_status.status().warp.history(),
        ..Summary::from_metrics(&summary_mission, settings.clone(), m, finals, None, "fly")
    });
    // A mission has at most 255 networks (the mission's validation): every index is a u8.
    let networks = mission.networks.of_vehicle.iter().map(|&n| n as u8).collect();
    let sinks =
        RecorderSinks { trace: Box::new(trace), summary_path: out.join("summary.json"), ballast, truth, networks };
    Recorder::start(sinks, mission.vehicles.len(), metrics, summary).map_err(output_error(&trace_path))
}

/// The control loop's pacing for `options`.
fn loop_pacing(options: &FlyOptions) -> Arc<dyn Pacing> {
    if options.lockstep {
        Arc::new(Lockstep { partial_wait: LOCKSTEP_PARTIAL_WAIT })
    } else {
        Arc::new(Realtime {
            spin: options.spin,
            align_to_telemetry: options.align_to_telemetry,
            busy_poll: options.busy_poll,
        })
    }
}

/// The lifecycle until it ends, or until `shutdown`; every vehicle is put in HOLD when the
/// flight is interrupted or fails after arming, while the loop still streams.
async fn fly_until_done(flight: &Flight, shutdown: impl Future<Output = ()>) -> FlyOutcome {
    let outcome = tokio::select! {
        outcome = flight.lifecycle() => outcome,
        () = shutdown => {
            let step = flight.step().name().to_owned();
            let hold = if flight.armed.load(Ordering::SeqCst) { flight.hold_all().await } else { Vec::new() };
            FlyOutcome::Interrupted { step, hold }
        }
    };
    let outcome = match outcome {
        FlyOutcome::Failed { step, message, hold } if hold.is_empty() && flight.armed.load(Ordering::SeqCst) => {
            let hold = flight.hold_all().await;
            FlyOutcome::Failed { step, message, hold }
        }
        other => other,
    };
    tell_other_shards(flight, &outcome).await;
    outcome
}

/// The dispatcher's tasks: the failsafes, the operator's requests, and (a shard) the other
/// shards' commands; aborted when the flight ends.
fn spawn_dispatch(
    flight: &Arc<Flight>,
    dispatch: Arc<Dispatch>,
    requests: tokio::sync::mpsc::Receiver<operator::OperatorRequest>,
) -> Vec<tokio::task::JoinHandle<()>> {
    let mut tasks = vec![tokio::spawn(dispatch::watch_failsafes(flight.clone(), dispatch.clone()))];
    if let Some(commands) = flight.options.shard.as_ref().and_then(|gate| gate.take_commands()) {
        tasks.push(tokio::spawn(dispatch::serve_shards(flight.clone(), dispatch.clone(), commands)));
    }
    tasks.push(tokio::spawn(dispatch::serve(flight.clone(), dispatch, requests)));
    tasks
}

/// A shard whose vehicles went to HOLD after arming (anything but completion) tells the
/// others, which hold theirs: one formation, one failsafe.
async fn tell_other_shards(flight: &Flight, outcome: &FlyOutcome) {
    let Some(gate) = &flight.options.shard else { return };
    if !flight.armed() || matches!(outcome, FlyOutcome::Completed { .. }) {
        return;
    }
    if let Err(e) = gate.hold_all(outcome.to_string()).await {
        tracing::warn!("the other shards were not told to hold: {e}");
    }
}

/// Stops the control loop and the recorder: the loop's final status, the summary when the
/// mission started, and what the recording lacks (one sentence each).
async fn stop(
    control: &Arc<ControlShared>,
    control_thread: JoinHandle<LoopStatus>,
    recorder: Recorder,
) -> (LoopStatus, Option<Summary>, Vec<String>) {
    control.request(Request::Stop);
    let status = tokio::task::spawn_blocking(move || control_thread.join())
        .await
        .ok()
        .and_then(|r| r.ok())
        .unwrap_or_else(|| control.status());
    let recording = tokio::task::spawn_blocking(move || recorder.finish()).await;
    let mut problems = Vec::new();
    let summary = match recording {
        Ok(Ok(r)) => {
            if let Some(error) = &r.trace_error {
                tracing::warn!("the trace stopped after {} rows: {error} (docs/TRACE.md says what it keeps)", r.rows);
                problems.push(format!("the trace stopped after {} rows: {error}", r.rows));
            }
            problems.extend(r.summary_error.clone());
            status.mission_t_s.is_some().then_some(r.summary)
        }
        Ok(Err(e)) => {
            tracing::warn!("recording failed: {e}");
            problems.push(format!("recording failed: {e}"));
            None
        }
        Err(e) => {
            problems.push(format!("recording failed: {e}"));
            None
        }
    };
    (status, summary, problems)
}

fn write_json(path: &Path, value: &impl Serialize) -> std::io::Result<()> {
    let temporary = path.with_extension("json.tmp");
    std::fs::write(&temporary, serde_json::to_string_pretty(value).map_err(std::io::Error::other)? + "\n")?;
    std::fs::rename(&temporary, path)
}

/// The summary's settings block of a flight: only what is the same on every run (wall-clock
/// figures go to `links.json`), so two lockstep runs give identical summaries.
fn fly_settings(mission: &Mission, options: &FlyOptions, pacing: &dyn Pacing, period_s: f64) -> Settings {
    let mut other = std::collections::BTreeMap::new();
    other.insert("pacing".to_owned(), serde_json::json!(pacing.name()));
    other.insert("rate_hz".to_owned(), serde_json::json!(options.rate_hz));
    other.insert("hold_s".to_owned(), serde_json::json!(mission.fly.hold_s));
    if let Some(rate_hz) = options.trace_rate_hz {
        other.insert("trace_rate_hz".to_owned(), serde_json::json!(rate_hz));
    }
    Settings {
        guidance: Some(options.guidance.to_string()),
        actuators: options.actuators_label.clone(),
        switching: Some(options.guidance.switching_label(mission.guidance.gains.switching)),
        duration_s: Some(mission.fly.duration_s),
        dt_s: Some(period_s),
        integrator: None,
        disturbance: options.disturbance_label.clone(),
        other,
    }
}

async fn side_tasks(flight: Arc<Flight>, links_path: PathBuf) {
    let bar = flight.options.live_status.then(live::LiveBar::show);
    let mut tick = tokio::time::interval(Duration::from_millis(200));
    let mut n: u64 = 0;
    loop {
        tick.tick().await;
        n += 1;
        let status = flight.control.status();
        if let Some(gate) = &flight.options.shard {
            gate.publish(vehicles_now(&flight, &status));
        }
        let line = status_line(&flight, &status);
        match &bar {
            Some(bar) => bar.set(line),
            None if n % 5 == 0 && flight.step() != flight::Step::Discover => tracing::info!("{line}"),
            None => {}
        }
        if n % 5 == 0 {
            let report = links_report::links_report(&flight, &status);
            if let Err(e) = write_json(&links_path, &report) {
                tracing::warn!("writing {}: {e}", links_path.display());
            }
        }
    }
}

/// This shard's vehicles with telemetry, as `status` shows them (a vehicle never heard is
/// left out: the others see it missing).
fn vehicles_now(flight: &Flight, status: &LoopStatus) -> Vec<shard::VehicleNow> {
    let phase = flight.step().name().to_owned();
    let reference_at = |i: usize| {
        let (references, t_s) = (status.references.as_ref()?, status.mission_t_s?);
        Some(references.get(i)?.at(t_s).position_m)
    };
    flight
        .links
        .iter()
        .enumerate()
        .filter_map(|(i, link)| {
            let position_m = link.telemetry()?.sample.state.position_m;
            Some(shard::VehicleNow {
                id: link.vehicle_id(),
                phase: phase.clone(),
                mode: link.heartbeat().map_or("-".to_owned(), |h| h.value.mode.to_string()),
                telemetry_age_s: status.ages_s.get(i).copied().flatten().unwrap_or(0.0),
                position_error_m: reference_at(i).map_or(0.0, |r| (r - position_m).norm()),
                position_enu_m: [position_m.x, position_m.y, position_m.z],
            })
        })
        .collect()
}

/// The live status of `flight` now ([`live::status_line`]).
fn status_line(flight: &Flight, status: &LoopStatus) -> String {
    let vehicles: Vec<live::VehicleStatus> = flight
        .links
        .iter()
        .zip(&status.ages_s)
        .map(|(link, age)| {
            let state = link.state();
            let name = link.vehicle_label();
            live::VehicleStatus {
                lost: status.losses.iter().any(|l| l.vehicle == name && l.recovered_at_s.is_none() && !l.is_spoofing()),
                id: name,
                heartbeat: state.heartbeat.map(|h| (h.value.mode, h.value.armed)),
                telemetry_age_s: *age,
                delay_us: state.delay.estimate_us(),
                sequence: state.counters.autopilot_sequence.counts(),
                spoofed: state.spoofing.is_some(),
            }
        })
        .collect();
    let legs = &flight.mission.legs;
    let facts = live::StatusFacts {
        step: flight.step().name(),
        mission_t_s: status.mission_t_s,
        duration_s: flight.mission.fly.duration_s,
        hold_s: flight.mission.fly.hold_s,
        vehicles: &vehicles,
        shape_error_m: status.shape_error_m,
        leg: status.leg.filter(|_| legs.len() > 1).map(|index| live::LegFacts {
            index,
            count: legs.len(),
            start_s: legs[index].start_s,
            end_s: flight.mission.leg_end_s(index, flight.mission.fly.duration_s),
        }),
        lateness_p99_us: flight.pacing.runs_on_wall_clock().then_some(status.lateness.p99_us),
    };
    live::status_line(&facts)
}
