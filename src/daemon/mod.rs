//! `formation fly`: the daemon that flies a mission over MAVLink. The lifecycle (discover →
//! telemetry rates → start-pose check → hold stream → arm → Offboard → mission → hold →
//! on_complete), each step bounded by a timeout with a message naming what failed; the
//! control loop on its own thread ([`control`]); failsafes; recording ([`recorder`],
//! [`crate::tlog`], `links.json`); the live status.
//!
//! The shell is handed its resources ([`run`] takes bound sockets and a shutdown future), so
//! tests fly on ephemeral loopback ports. Decisions are in [`lifecycle`] (pure); this module
//! gathers facts, waits with bounds, and acts.

pub mod control;
pub mod lifecycle;
pub mod links_report;
pub mod outcome;
pub mod recorder;
pub mod stats;

use std::future::Future;
use std::io::IsTerminal;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use serde::Serialize;

use crate::cpu_latency::CpuLatencyStatus;
use crate::guidance::GuidanceGains;
use crate::link::codec::{Identity, Px4Mode, VehicleCommand, ODOMETRY_MESSAGE_ID};
use crate::link::{CommandError, FlightClock, LinkConfig, TelemetrySignal, VehicleLink};
use crate::metrics::{shape_pairs, MetricsAccumulator};
use crate::mission::{Mission, OnComplete, OnVehicleLost};
use crate::report::{Settings, Summary};
use crate::sync::lock;
use crate::tlog::TlogWriter;
use control::{ControlSetup, ControlShared, LoopPacing, LoopStatus, Request};
use lifecycle::{check_start, discovery, Discovery, StartProblem};
use links_report::links_report;
pub use links_report::{LinksReport, VehicleLinkReport};
pub use outcome::{FlyError, FlyOutcome};
use recorder::Recorder;

/// PROTOCOL.md / PX4: Offboard needs setpoints for *more than* 1 s; stream a margin longer.
pub const HOLD_STREAM_S: f64 = 1.2;
/// Loop-clock time between arming and the switch to Offboard (lets the rotors spin up).
pub const ARM_SETTLE_S: f64 = 0.5;
/// Loop-clock time given to a heartbeat (1 Hz) to show a new mode before checking again.
pub const MODE_CHECK_S: f64 = 1.2;
/// LAND's descent rate (PROTOCOL.md), for the touchdown timeout.
const LAND_SPEED_MPS: f64 = 0.5;
/// Added to the touchdown timeout: settling on the ground, then the disarm.
const LAND_MARGIN_S: f64 = 5.0;
/// How often the touchdown is checked, flight clock.
const LAND_CHECK_S: f64 = 0.25;
/// How often the lifecycle looks at the facts it waits for.
const POLL: Duration = Duration::from_millis(5);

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
    /// Where everything is recorded.
    pub out_dir: PathBuf,
    /// Show the live status bar (a terminal); otherwise plain log lines.
    pub live_status: bool,
    /// What the vehicles' disturbance is, for the summary (`mission`, `none`, or unknown).
    pub disturbance_label: Option<String>,
    /// What the vehicles' actuators are, for the summary (`rotors`, `ideal`, or unknown).
    pub actuators_label: Option<String>,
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
            out_dir,
            live_status: std::io::stderr().is_terminal(),
            disturbance_label: None,
            actuators_label: None,
        }
    }
}

/// Worker threads of the tokio runtime the network tasks run on. One is enough for hundreds
/// of vehicles (a datagram costs a few µs), and a second only adds wake-ups: an idle worker is
/// woken to steal what the busy one already handles, and on a 2-core machine every such
/// wake-up competes with the control thread.
pub const NETWORK_WORKER_THREADS: usize = 1;

/// One vehicle's socket (bound by the caller) and where the vehicle listens (`None`: learn
/// it from the vehicle's first frame).
#[derive(Debug)]
pub struct VehicleEndpoint {
    /// The companion's socket for this vehicle.
    pub socket: std::net::UdpSocket,
    /// The vehicle's address.
    pub peer: Option<SocketAddr>,
}

/// What a flight leaves behind.
#[derive(Debug, Clone)]
pub struct FlyReport {
    /// How it ended.
    pub outcome: FlyOutcome,
    /// The summary written (when the mission started).
    pub summary: Option<Summary>,
    /// The link and loop statistics written to `links.json`.
    pub links: LinksReport,
    /// The output directory.
    pub out_dir: PathBuf,
}

fn write_json(path: &Path, value: &impl Serialize) -> std::io::Result<()> {
    let temporary = path.with_extension("json.tmp");
    std::fs::write(&temporary, serde_json::to_string_pretty(value).map_err(std::io::Error::other)? + "\n")?;
    std::fs::rename(&temporary, path)
}

/// The summary's settings block of a flight: only what is the same on every run (wall-clock
/// figures go to `links.json`), so two lockstep runs give identical summaries.
fn fly_settings(mission: &Mission, options: &FlyOptions, period_s: f64) -> Settings {
    let mut other = std::collections::BTreeMap::new();
    other.insert("pacing".to_owned(), serde_json::json!(if options.lockstep { "lockstep" } else { "realtime" }));
    other.insert("rate_hz".to_owned(), serde_json::json!(options.rate_hz));
    other.insert("hold_s".to_owned(), serde_json::json!(mission.fly.hold_s));
    Settings {
        guidance: Some("gsmc".to_owned()),
        actuators: options.actuators_label.clone(),
        switching: Some(mission.guidance.gains.switching.to_string()),
        duration_s: Some(mission.fly.duration_s),
        dt_s: Some(period_s),
        integrator: None,
        disturbance: options.disturbance_label.clone(),
        other,
    }
}

/// Where the flight is, for messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Step {
    Discover,
    Rates,
    StartCheck,
    HoldStream,
    Arm,
    Offboard,
    Mission,
    Complete,
}

impl Step {
    fn name(self) -> &'static str {
        match self {
            Step::Discover => "discovery",
            Step::Rates => "setting telemetry rates",
            Step::StartCheck => "start-pose check",
            Step::HoldStream => "hold stream",
            Step::Arm => "arming",
            Step::Offboard => "switch to Offboard",
            Step::Mission => "mission",
            Step::Complete => "on_complete",
        }
    }
}

struct Flight {
    mission: Mission,
    options: FlyOptions,
    links: Vec<VehicleLink>,
    control: Arc<ControlShared>,
    step: std::sync::Mutex<Step>,
    steps: std::sync::Mutex<Vec<(String, f64)>>,
    armed: AtomicBool,
    cpu_latency: CpuLatencyStatus,
}

impl Flight {
    fn set_step(&self, step: Step) {
        *lock(&self.step) = step;
        let status = self.control.status();
        let clock = status.paused_at_us.map_or(status.clock_s, |p| p as f64 * 1e-6);
        lock(&self.steps).push((step.name().to_owned(), clock));
        tracing::info!(step = step.name(), "lifecycle");
    }

    fn step(&self) -> Step {
        *lock(&self.step)
    }

    fn failed(&self, message: String) -> FlyOutcome {
        FlyOutcome::Failed { step: self.step().name().to_owned(), message, hold: Vec::new() }
    }

    /// Waits until the loop clock reaches `target_s`; in lockstep the loop stops there (the
    /// simulation waits) until the gate moves.
    async fn wait_clock(&self, target_s: f64, timeout: Duration) -> Result<f64, String> {
        let deadline = Instant::now() + timeout;
        let target_us = (target_s * 1e6).round() as u64;
        if self.options.lockstep {
            self.control.set_gate_us(Some(target_us));
        }
        loop {
            let status = self.control.status();
            let reached = if self.options.lockstep {
                status.paused_at_us.filter(|p| *p >= target_us).map(|p| p as f64 * 1e-6)
            } else {
                Some(status.clock_s).filter(|c| *c >= target_s)
            };
            if let Some(clock_s) = reached {
                return Ok(clock_s);
            }
            if Instant::now() >= deadline {
                return Err(format!(
                    "the control loop did not reach t = {target_s:.3} s (it is at {:.3} s) within {:.1} s",
                    status.clock_s,
                    timeout.as_secs_f64()
                ));
            }
            tokio::time::sleep(POLL).await;
        }
    }

    async fn all(&self, command: VehicleCommand) -> Vec<Result<(), CommandError>> {
        let futures: Vec<_> = self.links.iter().map(|l| l.command(command)).collect();
        let mut results = Vec::with_capacity(futures.len());
        for f in futures {
            results.push(f.await);
        }
        results
    }

    fn first_error(results: Vec<Result<(), CommandError>>) -> Result<(), String> {
        let errors: Vec<String> = results.into_iter().filter_map(|r| r.err()).map(|e| e.to_string()).collect();
        if errors.is_empty() {
            Ok(())
        } else {
            Err(errors.join("; "))
        }
    }

    /// HOLD for every vehicle at once; one line per vehicle.
    async fn hold_all(&self) -> Vec<String> {
        let results = self.all(VehicleCommand::SetMode(Px4Mode::Hold)).await;
        self.links
            .iter()
            .zip(results)
            .map(|(link, r)| match r {
                Ok(()) => format!("vehicle {} accepted", link.vehicle_id()),
                Err(e) => format!("vehicle {}: {}", link.vehicle_id(), e.failure),
            })
            .collect()
    }

    async fn lifecycle(&self) -> FlyOutcome {
        let fly = &self.mission.fly;
        let step_timeout = Duration::from_secs_f64(fly.step_timeout_s);

        // 1. Discovery.
        self.set_step(Step::Discover);
        let deadline = Instant::now() + Duration::from_secs_f64(fly.discover_timeout_s);
        loop {
            let facts: Vec<(u8, bool, Option<crate::link::IdentityProblem>)> = self
                .links
                .iter()
                .map(|l| {
                    let s = l.state();
                    (l.vehicle_id(), s.heartbeat.is_some(), s.identity_problem)
                })
                .collect();
            match discovery(&facts) {
                Discovery::Complete => break,
                Discovery::Failed { vehicle, problem } => {
                    return self.failed(format!(
                        "on the link of vehicle {vehicle} (expected system id {vehicle}, component 1): {problem}"
                    ))
                }
                Discovery::Waiting(missing) => {
                    if Instant::now() >= deadline {
                        let detail: Vec<String> = missing
                            .iter()
                            .map(|id| {
                                let link = self.links.iter().find(|l| l.vehicle_id() == *id);
                                let at = link
                                    .and_then(|l| l.peer())
                                    .map_or("an address still unknown".to_owned(), |p| p.to_string());
                                format!("vehicle {id} (system id {id}, component 1, at {at})")
                            })
                            .collect();
                        return self.failed(format!(
                            "no heartbeat within fly.discover_timeout_s = {} s from {}",
                            fly.discover_timeout_s,
                            detail.join(", ")
                        ));
                    }
                    tokio::time::sleep(POLL).await;
                }
            }
        }

        // 2. Telemetry rates: ODOMETRY at the guidance rate.
        self.set_step(Step::Rates);
        let interval_us = (1e6 / self.options.rate_hz) as f32;
        if let Err(e) = Self::first_error(
            self.all(VehicleCommand::SetMessageInterval { message_id: ODOMETRY_MESSAGE_ID, interval_us }).await,
        ) {
            return self.failed(e);
        }

        // 3. Start poses, before anything is armed.
        self.set_step(Step::StartCheck);
        let deadline = Instant::now() + step_timeout;
        let measured = loop {
            let telemetry: Vec<_> = self.links.iter().map(|l| l.telemetry().map(|t| t.sample.state)).collect();
            if telemetry.iter().all(Option::is_some) || Instant::now() >= deadline {
                break telemetry;
            }
            tokio::time::sleep(POLL).await;
        };
        let starts = match check_start(&self.mission, &measured) {
            Ok(starts) => starts,
            Err(problems) => {
                return FlyOutcome::Refused { problems: problems.iter().map(StartProblem::to_string).collect() };
            }
        };

        // 4. Stream hold setpoints for more than 1 s.
        self.set_step(Step::HoldStream);
        if self.options.lockstep {
            // Stop at the first tick, to learn the clock.
            self.control.set_gate_us(Some(0));
        }
        self.control.request(Request::Hold(starts));
        let deadline = Instant::now() + step_timeout;
        let hold_start_s = loop {
            let status = self.control.status();
            if self.options.lockstep {
                if let Some(paused_us) = status.paused_at_us {
                    break paused_us as f64 * 1e-6;
                }
            } else if let Some(start) = status.hold_started_s {
                break start;
            }
            if Instant::now() >= deadline {
                return self
                    .failed(format!("the control loop did not start streaming within {} s", fly.step_timeout_s));
            }
            tokio::time::sleep(POLL).await;
        };
        let mut clock_s = match self.wait_clock(hold_start_s + HOLD_STREAM_S, step_timeout).await {
            Ok(c) => c,
            Err(e) => return self.failed(e),
        };
        if let Some(lost) = self.lost_before_start() {
            return self.failed(lost);
        }

        // 5. Offboard first, then arm: the vehicle's own HOLD is its PD alone, which cannot
        // hold the paper's torque disturbance (MATH.md section 5), so the GSMC hold stream is
        // in control from the moment the rotors spin (Offboard may be selected disarmed).
        self.set_step(Step::Offboard);
        let switching: Vec<_> =
            self.links.iter().map(|l| l.command(VehicleCommand::SetMode(Px4Mode::Offboard))).collect();
        clock_s = match self.wait_clock(clock_s + ARM_SETTLE_S, step_timeout).await {
            Ok(c) => c,
            Err(e) => return self.failed(e),
        };
        let mut results = Vec::new();
        for f in switching {
            results.push(f.await);
        }
        if let Err(e) = Self::first_error(results) {
            return self.failed(e);
        }

        // 6. Arm all, confirmed by every heartbeat (OFFBOARD and armed).
        self.set_step(Step::Arm);
        self.armed.store(true, Ordering::SeqCst);
        let mut arming: Vec<_> = self.links.iter().map(|l| Some(l.command(VehicleCommand::Arm))).collect();
        let armed_at = Instant::now();
        let deadline = Instant::now() + step_timeout;
        loop {
            clock_s = match self.wait_clock(clock_s + MODE_CHECK_S, step_timeout).await {
                Ok(c) => c,
                Err(e) => return self.failed(e),
            };
            // The answers, once the clock has moved on (in lockstep the vehicle answers
            // only while its clock runs).
            let mut results = Vec::new();
            for f in arming.iter_mut().filter_map(Option::take) {
                results.push(f.await);
            }
            if let Err(e) = Self::first_error(results) {
                return self.failed(e);
            }
            let not_yet: Vec<String> = self
                .links
                .iter()
                .filter_map(|l| match l.heartbeat() {
                    Some(h) if h.at > armed_at && h.value.mode == Px4Mode::Offboard && h.value.armed => None,
                    Some(h) => Some(format!(
                        "vehicle {} shows {}{}",
                        l.vehicle_id(),
                        h.value.mode,
                        if h.value.armed { ", armed" } else { ", disarmed" }
                    )),
                    None => Some(format!("vehicle {} sends no heartbeat", l.vehicle_id())),
                })
                .collect();
            if not_yet.is_empty() {
                break;
            }
            if Instant::now() >= deadline {
                return self.failed(format!(
                    "not every heartbeat shows OFFBOARD and armed within fly.step_timeout_s = {} s: {}",
                    fly.step_timeout_s,
                    not_yet.join(", ")
                ));
            }
        }
        if let Some(lost) = self.lost_before_start() {
            return self.failed(lost);
        }
        if self.options.lockstep {
            // Start on a whole period of a periodic disturbance: the vehicles then see it with
            // the phase `simulate` uses (t = 0 at the mission's start), so the two compare.
            if let Some(period_s) = disturbance_period_s(&self.mission.disturbance) {
                let start_s = (clock_s / period_s).ceil() * period_s;
                if let Err(e) = self.wait_clock(start_s, step_timeout).await {
                    return self.failed(e);
                }
            }
        }

        // 7. The mission clock: t = 0 for every vehicle at the same tick.
        self.set_step(Step::Mission);
        self.control.request(Request::StartMission);
        self.control.set_gate_us(None);
        let mut reported = 0;
        loop {
            let status = self.control.status();
            for event in status.losses.iter().skip(reported) {
                tracing::warn!(
                    vehicle = event.vehicle,
                    t_s = event.detected_at_s,
                    "vehicle lost: {} ({})",
                    event.reason,
                    match fly.on_vehicle_lost {
                        OnVehicleLost::HoldAll => "every vehicle to HOLD",
                        OnVehicleLost::Continue => "flying the others",
                    }
                );
            }
            reported = status.losses.len();
            if let Some(event) = status.hold_all {
                let hold = self.hold_all().await;
                return FlyOutcome::VehicleLost { event, hold };
            }
            if status.complete {
                break;
            }
            tokio::time::sleep(POLL).await;
        }

        // 8. on_complete.
        self.set_step(Step::Complete);
        let mode = match fly.on_complete {
            OnComplete::Hold => Px4Mode::Hold,
            OnComplete::Land => Px4Mode::Land,
        };
        let landing_at = Instant::now();
        if let Err(e) = Self::first_error(self.all(VehicleCommand::SetMode(mode)).await) {
            return self.failed(e);
        }
        if fly.on_complete == OnComplete::Land {
            if let Err(e) = self.wait_for_touchdown(landing_at).await {
                return self.failed(e);
            }
        }
        let status = self.control.status();
        let losses = status.losses.clone();
        let still_lost = losses.iter().filter(|l| l.recovered_at_s.is_none()).map(|l| l.vehicle).collect();
        FlyOutcome::Completed { losses, still_lost }
    }

    /// After LAND: waits until every heartbeat sent after `since` shows the vehicle disarmed
    /// (PROTOCOL.md: LAND descends at 0.5 m/s and disarms on touchdown), allowing 1.5 times
    /// the descent of the highest vehicle plus a margin, on the flight's clock.
    async fn wait_for_touchdown(&self, since: Instant) -> Result<(), String> {
        let height_m = |l: &VehicleLink| l.telemetry().map(|t| t.sample.state.position_m.z);
        let highest_m = self.links.iter().filter_map(height_m).fold(0.0, f64::max);
        let allowed_s = 1.5 * highest_m / LAND_SPEED_MPS + LAND_MARGIN_S;
        let step_timeout = Duration::from_secs_f64(self.mission.fly.step_timeout_s);
        let mut clock_s = self.control.status().clock_s;
        let end_s = clock_s + allowed_s;
        loop {
            clock_s = self.wait_clock(clock_s + LAND_CHECK_S, step_timeout).await?;
            let flying: Vec<String> = self
                .links
                .iter()
                .filter_map(|l| match l.heartbeat() {
                    Some(h) if h.at > since && !h.value.armed => None,
                    _ => Some(format!("vehicle {} at z = {:.2} m", l.vehicle_id(), height_m(l).unwrap_or(f64::NAN))),
                })
                .collect();
            if flying.is_empty() {
                tracing::info!(after_s = clock_s - (end_s - allowed_s), "every vehicle landed and disarmed");
                return Ok(());
            }
            if clock_s >= end_s {
                return Err(format!(
                    "not every vehicle landed and disarmed within {allowed_s:.1} s of LAND: {}",
                    flying.join(", ")
                ));
            }
        }
    }

    /// A vehicle whose telemetry stopped before the mission started.
    fn lost_before_start(&self) -> Option<String> {
        let status = self.control.status();
        let timeout = self.mission.fly.telemetry_timeout_s;
        self.links.iter().zip(&status.ages_s).find_map(|(l, age)| match age {
            Some(a) if *a <= timeout => None,
            Some(a) => Some(format!(
                "vehicle {}: telemetry {a:.3} s old (fly.telemetry_timeout_s = {timeout} s)",
                l.vehicle_id()
            )),
            None => Some(format!("vehicle {}: no telemetry", l.vehicle_id())),
        })
    }
}

/// Flies `mission` with one bound socket per vehicle (in mission order) until it completes,
/// fails, or `shutdown` resolves (then every vehicle is put in HOLD: exit status 130). Must be
/// called inside a multi-threaded tokio runtime. Everything is recorded in
/// `options.out_dir`: `trace.csv`, `summary.json`, `flight.tlog`, `links.json`.
pub async fn run(
    mission: Mission,
    endpoints: Vec<VehicleEndpoint>,
    options: FlyOptions,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<FlyReport, FlyError> {
    if endpoints.len() != mission.vehicles.len() {
        return Err(FlyError::Endpoints { sockets: endpoints.len(), vehicles: mission.vehicles.len() });
    }
    if !(options.rate_hz.is_finite() && (1.0..=10_000.0).contains(&options.rate_hz)) {
        return Err(FlyError::Rate(options.rate_hz));
    }
    let out = options.out_dir.clone();
    let output_error = |path: &Path| {
        let path = path.to_owned();
        move |source| FlyError::Output { path, source }
    };
    std::fs::create_dir_all(&out).map_err(output_error(&out))?;
    let clock = FlightClock::start();
    let tlog_path = out.join("flight.tlog");
    let tlog = TlogWriter::create(&tlog_path).map_err(output_error(&tlog_path))?;
    let signal = Arc::new(TelemetrySignal::default());
    let identity = Identity { system_id: mission.fly.system_id, component_id: mission.fly.component_id };
    let mut links = Vec::with_capacity(endpoints.len());
    for (spec, endpoint) in mission.vehicles.iter().zip(endpoints) {
        let config = LinkConfig::new(spec.id, identity, endpoint.peer);
        let link = VehicleLink::start(endpoint.socket, config, clock, Some(tlog.sink()), signal.clone())
            .map_err(|source| FlyError::Socket { vehicle: spec.id, source })?;
        links.push(link);
    }

    let period_s = 1.0 / options.rate_hz;
    let period = Duration::from_secs_f64(period_s);
    let pairs = shape_pairs(&mission.vehicles.iter().map(|v| v.offset_m).collect::<Vec<_>>());
    let metrics = MetricsAccumulator::new(mission.vehicles.len(), pairs, mission.formation.t2_s);
    let settings = fly_settings(&mission, &options, period_s);
    let summary_mission = mission.clone();
    let recorder = Recorder::start(
        &out,
        mission.vehicles.len(),
        metrics,
        Box::new(move |m, finals| {
            crate::simulate::summarize_with_settings(&summary_mission, settings.clone(), m, finals, None, "fly")
        }),
    )
    .map_err(output_error(&out.join("trace.csv")))?;

    let control = ControlShared::new();
    let pacing = if options.lockstep {
        LoopPacing::Lockstep { partial_wait: Duration::from_millis(100) }
    } else {
        LoopPacing::Realtime {
            spin: options.spin,
            align_to_telemetry: options.align_to_telemetry,
            busy_poll: options.busy_poll,
        }
    };
    let gains: GuidanceGains = mission.guidance.gains;
    let setup = ControlSetup {
        mission: mission.clone(),
        gains,
        links: links.clone(),
        clock,
        signal,
        period,
        pacing,
        recorder: Some(recorder.sender()),
    };
    // Held until this function returns (the kernel drops it if the process dies first).
    let (_cpu_latency_request, cpu_latency) = crate::cpu_latency::request(options.cpu_latency_us);
    let loop_shared = control.clone();
    let control_thread = std::thread::Builder::new()
        .name("formation-control".into())
        .spawn(move || control::run(setup, loop_shared))
        .map_err(FlyError::Thread)?;

    let flight = Arc::new(Flight {
        mission,
        options: options.clone(),
        links,
        control: control.clone(),
        step: std::sync::Mutex::new(Step::Discover),
        steps: std::sync::Mutex::new(Vec::new()),
        armed: AtomicBool::new(false),
        cpu_latency,
    });

    // links.json every second and the live status.
    let side = tokio::spawn(side_tasks(flight.clone(), out.join("links.json")));

    let interrupted = Arc::new(AtomicBool::new(false));
    let outcome = tokio::select! {
        outcome = flight.lifecycle() => outcome,
        () = shutdown => {
            interrupted.store(true, Ordering::SeqCst);
            let step = flight.step().name().to_owned();
            let hold = if flight.armed.load(Ordering::SeqCst) { flight.hold_all().await } else { Vec::new() };
            FlyOutcome::Interrupted { step, hold }
        }
    };
    // A failure after arming: every vehicle to HOLD, while the loop still streams.
    let outcome = match outcome {
        FlyOutcome::Failed { step, message, hold } if hold.is_empty() && flight.armed.load(Ordering::SeqCst) => {
            let hold = flight.hold_all().await;
            FlyOutcome::Failed { step, message, hold }
        }
        other => other,
    };
    side.abort();
    control.request(Request::Stop);
    let status = tokio::task::spawn_blocking(move || control_thread.join())
        .await
        .ok()
        .and_then(|r| r.ok())
        .unwrap_or_else(|| control.status());
    let recording = tokio::task::spawn_blocking(move || recorder.finish()).await.ok();
    let summary = match recording {
        Some(Ok(r)) if status.mission_t_s.is_some() => Some(r.summary),
        Some(Err(e)) => {
            tracing::warn!("recording the trace failed: {e}");
            None
        }
        _ => None,
    };
    let links_report = links_report(&flight, &status);
    let links_path = out.join("links.json");
    write_json(&links_path, &links_report).map_err(output_error(&links_path))?;
    let outcome_path = out.join("outcome.json");
    write_json(&outcome_path, &outcome).map_err(output_error(&outcome_path))?;
    if let Err(e) = tlog.close() {
        tracing::warn!("closing {}: {e}", tlog_path.display());
    }
    Ok(FlyReport { outcome, summary, links: links_report, out_dir: out })
}

async fn side_tasks(flight: Arc<Flight>, links_path: PathBuf) {
    let bar = if flight.options.live_status {
        let bar = indicatif::ProgressBar::new_spinner();
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        Some(bar)
    } else {
        None
    };
    let mut tick = tokio::time::interval(Duration::from_millis(200));
    let mut n: u64 = 0;
    loop {
        tick.tick().await;
        n += 1;
        let status = flight.control.status();
        let line = status_line(&flight, &status);
        match &bar {
            Some(bar) => {
                bar.set_message(line);
                bar.tick();
            }
            None if n % 5 == 0 => tracing::info!("{line}"),
            None => {}
        }
        if n % 5 == 0 {
            let report = links_report(&flight, &status);
            if let Err(e) = write_json(&links_path, &report) {
                tracing::warn!("writing {}: {e}", links_path.display());
            }
        }
    }
}

fn status_line(flight: &Flight, status: &LoopStatus) -> String {
    let mut line = match status.mission_t_s {
        Some(t) => format!("t = {t:6.2} s"),
        None => flight.step().name().to_owned(),
    };
    for (link, age) in flight.links.iter().zip(&status.ages_s) {
        let lost = status.losses.iter().any(|l| l.vehicle == link.vehicle_id() && l.recovered_at_s.is_none());
        let state = if lost { "LOST" } else { "ok" };
        match age {
            Some(a) => line.push_str(&format!(" | v{} {state} {:.0} ms", link.vehicle_id(), a * 1e3)),
            None => line.push_str(&format!(" | v{} no data", link.vehicle_id())),
        }
    }
    if let Some(e) = status.shape_error_m {
        line.push_str(&format!(" | shape {:.1} mm", e * 1e3));
    }
    if !flight.options.lockstep {
        line.push_str(&format!(" | late p99 {:.0} µs", status.lateness.p99_us));
    }
    line
}

/// The period of a periodic disturbance.
fn disturbance_period_s(disturbance: &formation_sitl::disturbance::Disturbance) -> Option<f64> {
    match disturbance {
        formation_sitl::disturbance::Disturbance::Cosine { angular_frequency_radps, .. }
            if *angular_frequency_radps > 0.0 =>
        {
            Some(std::f64::consts::TAU / angular_frequency_radps)
        }
        _ => None,
    }
}

/// Final positions of a summary as vectors (for tests and the comparison table).
pub fn final_positions(summary: &Summary) -> Vec<Vector3<f64>> {
    summary.final_position_m.iter().map(|p| Vector3::from(*p)).collect()
}
