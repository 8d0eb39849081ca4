//! The lifecycle of a flight, one async function per step: discover → handshake → telemetry rates →
//! preflight (links and free space) → start-pose check → hold stream → Offboard → arm → mission → on_complete. Each step is
//! bounded by a timeout and returns a [`StepError`] naming what failed; [`Flight::lifecycle`]
//! composes them with `?` and turns the first error into the [`FlyOutcome`]. The decisions
//! are in [`super::lifecycle`] (pure); these functions gather the facts, wait and act.

use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavSeverity;
use tokio::task::JoinSet;

use super::control::{ControlShared, LossEvent, Pacing, Request};
use super::lifecycle::{check_start, discovery, Discovery, StartProblem};
use super::outcome::FlyOutcome;
use super::preflight::{self, LinkBounds, LinkFigures};
use super::FlyOptions;
use crate::cpu_latency::CpuLatencyStatus;
use crate::link::codec::{Px4Mode, VehicleCommand, LAND_SPEED_MPS, ODOMETRY_MESSAGE_ID, POSITION_TARGET_MESSAGE_ID};
use crate::link::gcs::GcsTap;
use crate::link::{CommandError, CommandFailure, VehicleLink};
use crate::mission::{Mission, OnComplete, OnSpoofing, OnVehicleLost};
use crate::rt_priority::RtPriorityStatus;
use crate::shaper::StartPose;
use crate::sync::lock;

/// PROTOCOL.md / PX4: Offboard needs setpoints for *more than* 1 s; stream a margin longer.
pub const HOLD_STREAM_S: f64 = 1.2;
/// Loop-clock time between the switch to Offboard and the arming, s: the commands' answers
/// come while the loop clock runs (in lockstep, the vehicles answer only then).
pub const ARM_SETTLE_S: f64 = 0.5;
/// Loop-clock time given to a heartbeat (1 Hz) to show a new mode before checking again.
pub const MODE_CHECK_S: f64 = 1.2;
/// Added to the touchdown timeout: settling on the ground, then the disarm.
const LAND_MARGIN_S: f64 = 5.0;
/// How often the touchdown is checked, flight clock.
const LAND_CHECK_S: f64 = 0.25;
/// How often discovery says which vehicles it has found.
const DISCOVERY_REPORT: Duration = Duration::from_secs(1);
/// How often the lifecycle looks at the facts it waits for.
const POLL: Duration = Duration::from_millis(5);
/// How often the preflight asks every vehicle for a TIMESYNC round trip (besides the link's
/// own request every second): 40 answers in the default 2 s.
const PREFLIGHT_TIMESYNC_PERIOD: Duration = Duration::from_millis(50);
/// Highest rate the vehicles are asked to report their setpoint in effect at, Hz: each report
/// is one measurement of the loop delay, whose estimate is the median of the last 15.
const ECHO_RATE_HZ: f64 = 50.0;

/// Where the flight is, for messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Step {
    Discover,
    Handshake,
    Rates,
    Preflight,
    StartCheck,
    HoldStream,
    Offboard,
    Arm,
    Mission,
    Complete,
}

impl Step {
    /// The step in the words of the messages and `links.json`.
    pub(super) fn name(self) -> &'static str {
        match self {
            Step::Discover => "discovery",
            Step::Handshake => "handshake",
            Step::Rates => "setting telemetry rates",
            Step::Preflight => "preflight",
            Step::StartCheck => "start-pose check",
            Step::HoldStream => "hold stream",
            Step::Offboard => "switch to Offboard",
            Step::Arm => "arming",
            Step::Mission => "mission",
            Step::Complete => "on_complete",
        }
    }
}

/// Why a step ends the flight before it completes.
#[derive(Debug)]
enum StepError {
    /// The step failed (a timeout, a refused or unanswered command): what happened.
    Failed(String),
    /// The start-pose check refused the mission: every problem found.
    Refused(Vec<String>),
    /// A vehicle was lost under `on_vehicle_lost = "hold-all"`; every vehicle was commanded
    /// to HOLD, with these answers.
    VehicleLost {
        /// The first loss, which ended the mission.
        event: LossEvent,
        /// Each vehicle's answer to HOLD, one line each.
        hold: Vec<String>,
    },
}

impl From<String> for StepError {
    fn from(message: String) -> StepError {
        StepError::Failed(message)
    }
}

/// One flight: what the lifecycle steps share with the shell and its side tasks.
pub(super) struct Flight {
    pub(super) mission: Mission,
    pub(super) options: FlyOptions,
    /// One per vehicle, in mission order.
    pub(super) links: Vec<VehicleLink>,
    pub(super) control: Arc<ControlShared>,
    /// Real time or lockstep: what the lifecycle's waits differ in.
    pub(super) pacing: Arc<dyn Pacing>,
    /// The step running now.
    step: Mutex<Step>,
    /// Every step begun, with the loop clock then, s.
    pub(super) steps: Mutex<Vec<(String, f64)>>,
    /// Arming was commanded: an interruption or a failure from here on puts every vehicle
    /// in HOLD.
    pub(super) armed: AtomicBool,
    /// What the flight holds of the machine for its real-time loop.
    pub(super) scheduling: Scheduling,
    /// The ground stations' queue, for the lifecycle's lines.
    gcs: Option<GcsTap>,
}

/// One command sent to every vehicle (the first tries are out), its answers not awaited yet.
struct SentCommands<F> {
    command: VehicleCommand,
    /// Each vehicle's id and its answer to come, in mission order.
    pending: Vec<(u8, F)>,
}

impl<F> SentCommands<F>
where
    F: Future<Output = Result<(), CommandError>> + Send + 'static,
{
    /// Every vehicle's answer, awaited at once so that one vehicle's retries do not delay the
    /// next; in mission order.
    async fn answers(self) -> Vec<Result<(), CommandError>> {
        let mut tasks = JoinSet::new();
        let vehicles: Vec<u8> = self.pending.iter().map(|(vehicle, _)| *vehicle).collect();
        for (index, (_, answer)) in self.pending.into_iter().enumerate() {
            tasks.spawn(async move { (index, answer.await) });
        }
        let mut answers: Vec<Option<Result<(), CommandError>>> = vehicles.iter().map(|_| None).collect();
        while let Some(joined) = tasks.join_next().await {
            match joined {
                Ok((index, answer)) => answers[index] = Some(answer),
                Err(e) if e.is_panic() => std::panic::resume_unwind(e.into_panic()),
                // Cancelled: only when the runtime shuts down; answered as a closed link below.
                Err(_) => {}
            }
        }
        let command = self.command;
        let closed = |vehicle| Err(CommandError { vehicle, command, failure: CommandFailure::Closed });
        answers.into_iter().zip(vehicles).map(|(answer, vehicle)| answer.unwrap_or_else(|| closed(vehicle))).collect()
    }
}

/// The failures among `answers`, as one message; `Ok` when every vehicle accepted.
fn first_error(answers: Vec<Result<(), CommandError>>) -> Result<(), String> {
    let errors: Vec<String> = answers.into_iter().filter_map(|r| r.err()).map(|e| e.to_string()).collect();
    if errors.is_empty() {
        Ok(())
    } else {
        Err(errors.join("; "))
    }
}

/// What the flight holds of the machine for its real-time loop.
#[derive(Debug, Clone)]
pub(super) struct Scheduling {
    /// The CPU wake-up latency bound.
    pub cpu_latency: CpuLatencyStatus,
    /// The control thread's policy.
    pub rt_priority: RtPriorityStatus,
}

impl Flight {
    /// A flight about to discover its vehicles.
    pub(super) fn new(
        mission: Mission,
        options: FlyOptions,
        links: Vec<VehicleLink>,
        control: Arc<ControlShared>,
        pacing: Arc<dyn Pacing>,
        scheduling: Scheduling,
        gcs: Option<GcsTap>,
    ) -> Flight {
        Flight {
            mission,
            options,
            links,
            control,
            pacing,
            step: Mutex::new(Step::Discover),
            steps: Mutex::new(Vec::new()),
            armed: AtomicBool::new(false),
            scheduling,
            gcs,
        }
    }

    /// A line for the ground stations (STATUSTEXT), if the flight has any.
    fn announce(&self, severity: MavSeverity, text: impl Into<String>) {
        if let Some(gcs) = &self.gcs {
            gcs.text(severity, text);
        }
    }

    /// How the flight ended, for the ground stations: NOTICE when completed, CRITICAL when
    /// refused, failed or stopped by a loss, WARNING when interrupted.
    pub(super) fn announce_outcome(&self, outcome: &FlyOutcome) {
        let severity = match outcome {
            FlyOutcome::Completed { .. } if outcome.exit_code() == 0 => MavSeverity::MAV_SEVERITY_NOTICE,
            FlyOutcome::Interrupted { .. } => MavSeverity::MAV_SEVERITY_WARNING,
            _ => MavSeverity::MAV_SEVERITY_CRITICAL,
        };
        self.announce(severity, format!("formation: {outcome}"));
    }

    /// The whole lifecycle, until the flight completes or a step ends it.
    pub(super) async fn lifecycle(&self) -> FlyOutcome {
        match self.fly().await {
            Ok(outcome) => outcome,
            Err(StepError::Failed(message)) => {
                FlyOutcome::Failed { step: self.step().name().to_owned(), message, hold: Vec::new() }
            }
            Err(StepError::Refused(problems)) => FlyOutcome::Refused { problems },
            Err(StepError::VehicleLost { event, hold }) => FlyOutcome::VehicleLost { event, hold },
        }
    }

    async fn fly(&self) -> Result<FlyOutcome, StepError> {
        self.discover().await?;
        self.handshake().await?;
        self.set_rates().await?;
        self.preflight().await?;
        let starts = self.check_start_poses().await?;
        let clock_s = self.stream_hold(starts).await?;
        let clock_s = self.switch_to_offboard(clock_s).await?;
        let clock_s = self.arm(clock_s).await?;
        self.start_on_disturbance_period(clock_s).await?;
        self.fly_mission().await?;
        self.complete().await
    }

    /// The step running now.
    pub(super) fn step(&self) -> Step {
        *lock(&self.step)
    }

    fn set_step(&self, step: Step) {
        *lock(&self.step) = step;
        let status = self.control.status();
        let clock = status.paused_at_us.map_or(status.clock_s, |p| p as f64 * 1e-6);
        lock(&self.steps).push((step.name().to_owned(), clock));
        tracing::info!(step = step.name(), "lifecycle");
        self.announce(MavSeverity::MAV_SEVERITY_INFO, format!("formation: {}", step.name()));
    }

    fn step_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.mission.fly.step_timeout_s)
    }

    /// Step 1: every vehicle's autopilot has sent a heartbeat, and no link has heard a wrong or
    /// duplicate identity. Says where it listens, then once a second which vehicles it has
    /// found and which it still waits for.
    async fn discover(&self) -> Result<(), StepError> {
        self.set_step(Step::Discover);
        tracing::info!("discovery: listening for {}", self.listening());
        let started = Instant::now();
        let deadline = started + Duration::from_secs_f64(self.mission.fly.discover_timeout_s);
        let mut next_report = started + DISCOVERY_REPORT;
        loop {
            let facts: Vec<_> = self
                .links
                .iter()
                .map(|l| {
                    let s = l.state();
                    (l.vehicle_id(), s.heartbeat.is_some(), s.identity_problem)
                })
                .collect();
            match discovery(&facts) {
                Discovery::Complete => {
                    let text = format!("discovery done: {} vehicles", self.links.len());
                    tracing::info!("{text}");
                    self.announce(MavSeverity::MAV_SEVERITY_INFO, text);
                    return Ok(());
                }
                Discovery::Failed { vehicle, problem } => {
                    return Err(format!(
                        "on the link of vehicle {vehicle} (expected system id {vehicle}, component 1): {problem}"
                    )
                    .into())
                }
                Discovery::Waiting(missing) if Instant::now() >= deadline => {
                    return Err(self.not_discovered(&missing).into())
                }
                Discovery::Waiting(missing) => {
                    if Instant::now() >= next_report {
                        next_report += DISCOVERY_REPORT;
                        tracing::info!("discovery: {}", found_and_missing(&facts, &missing, started.elapsed()));
                    }
                    tokio::time::sleep(POLL).await
                }
            }
        }
    }

    /// Each vehicle's socket, and where its vehicle is expected, in one line.
    fn listening(&self) -> String {
        let each: Vec<String> = self
            .links
            .iter()
            .map(|l| {
                let from = l.peer().map_or("its first heartbeat's sender".to_owned(), |p| p.to_string());
                format!("vehicle {} on {} (sending to {from})", l.vehicle_id(), l.local_address())
            })
            .collect();
        each.join(", ")
    }

    /// After discovery, before anything is armed: what every vehicle is and whether its route
    /// can fly it (the parameters the
    /// route needs, [`super::handshake`]); refused with every problem of every vehicle named.
    /// The routes go to the control loop.
    async fn handshake(&self) -> Result<(), StepError> {
        self.set_step(Step::Handshake);
        let facts = super::handshake::gather(&self.mission, &self.links).await;
        let mut routes = Vec::with_capacity(facts.len());
        let mut problems = Vec::new();
        for (index, facts) in facts.iter().enumerate() {
            match super::handshake::decide(&self.mission, index, facts, self.options.rate_hz) {
                Ok(route) => {
                    tracing::info!(vehicle = facts.vehicle, "{}: {}", facts.describe(), route.name());
                    routes.push(route);
                }
                Err(mut refusals) => problems.append(&mut refusals),
            }
        }
        if !problems.is_empty() {
            return Err(StepError::Refused(problems));
        }
        self.control.set_routes(routes);
        Ok(())
    }

    /// The discovery timeout's message: every vehicle not heard from, and where it was
    /// expected. A vehicle whose frames all failed signing is named with their count by
    /// reason: its cause is the key, not a vehicle that is not running.
    fn not_discovered(&self, missing: &[u8]) -> String {
        let mut refused_by_signing = false;
        let detail: Vec<String> = missing
            .iter()
            .map(|id| {
                let link = self.links.iter().find(|l| l.vehicle_id() == *id);
                let at = link.and_then(|l| l.peer()).map_or("an address still unknown".to_owned(), |p| p.to_string());
                let mut text = format!("vehicle {id} (system id {id}, component 1, at {at})");
                if let Some(link) = link {
                    let counters = link.state().counters;
                    let dropped = counters.signing.dropped;
                    if dropped.total() > 0 {
                        refused_by_signing = true;
                        let from = counters.last_signing_drop_address.map_or(String::new(), |a| format!(" from {a}"));
                        text += &format!(
                            ": {} frames received on {}{from} and dropped by signing: {}",
                            dropped.total(),
                            link.local_address(),
                            signing_drops(&dropped)
                        );
                    }
                }
                text
            })
            .collect();
        let hint = if refused_by_signing {
            "their frames are not signed with the mission's key: give the vehicles the mission's key \
             (formation provision MISSION), or the mission theirs (signing.key_file)"
        } else {
            "start the vehicles (formation sitl MISSION) or fly with --sitl"
        };
        format!(
            "no heartbeat within fly.discover_timeout_s = {} s from {} (listening on {}); {hint}",
            self.mission.fly.discover_timeout_s,
            detail.join(", "),
            self.links.iter().map(|l| l.local_address().to_string()).collect::<Vec<_>>().join(", ")
        )
    }

    /// Step 2: ODOMETRY at the guidance rate, from every vehicle; then the report of the
    /// setpoint in effect (POSITION_TARGET_LOCAL_NED) at up to [`ECHO_RATE_HZ`], from which the
    /// loop delay is measured. A vehicle that cannot report it is flown on the TIMESYNC
    /// estimate of the delay: its refusal is logged, not an error.
    async fn set_rates(&self) -> Result<(), StepError> {
        self.set_step(Step::Rates);
        let interval_us = (1e6 / self.options.rate_hz) as f32;
        let command = VehicleCommand::SetMessageInterval { message_id: ODOMETRY_MESSAGE_ID, interval_us };
        first_error(self.all(command).await)?;
        let echo_us = (1e6 / self.options.rate_hz.min(ECHO_RATE_HZ)) as f32;
        let echo = VehicleCommand::SetMessageInterval { message_id: POSITION_TARGET_MESSAGE_ID, interval_us: echo_us };
        for (link, result) in self.links.iter().zip(self.all(echo).await) {
            if let Err(e) = result {
                tracing::warn!(
                    vehicle = link.vehicle_id(),
                    "no report of the setpoint in effect ({e}): the loop delay is estimated from TIMESYNC"
                );
            }
        }
        Ok(())
    }

    /// Step 3: before anything is armed, the output directory's free space against the
    /// recording's estimated size, and (real time) every link against what the flown law
    /// tolerates at the flown rate; refused with every problem named.
    async fn preflight(&self) -> Result<(), StepError> {
        self.set_step(Step::Preflight);
        let mut problems: Vec<String> = self.check_free_space().into_iter().collect();
        problems.extend(self.check_links().await);
        if problems.is_empty() {
            Ok(())
        } else {
            Err(StepError::Refused(problems))
        }
    }

    /// The free space of the output directory's file system against twice the estimate.
    fn check_free_space(&self) -> Option<String> {
        let options = &self.options;
        let estimate = preflight::estimate_recording(
            &self.mission,
            options.rate_hz,
            options.trace_rate_hz,
            options.trace_format,
            super::ballast::BALLAST_BYTES,
        );
        match preflight::free_bytes(&options.out_dir) {
            Ok(free) => {
                let problem = preflight::check_disk(&options.out_dir, free, &estimate);
                if problem.is_none() {
                    tracing::info!(
                        "preflight: {free} bytes free for a recording of about {} bytes",
                        estimate.total_bytes()
                    );
                }
                problem
            }
            Err(e) => {
                tracing::warn!(
                    "preflight: cannot read the free space of {}: {e}; not checked",
                    options.out_dir.display()
                );
                None
            }
        }
    }

    /// Every link's round trip and loss over `safety.preflight_s` against the law's bounds;
    /// skipped in lockstep, where the link is simulated and its clock is not the wall's.
    async fn check_links(&self) -> Vec<String> {
        let window_s = self.mission.safety.preflight_s;
        if let Some(skipped) = self.pacing.skips_link_check() {
            tracing::info!("{skipped}");
            return Vec::new();
        }
        if window_s == 0.0 {
            tracing::info!("preflight: link check disabled (safety.preflight_s = 0)");
            return Vec::new();
        }
        let bounds = LinkBounds::new(&self.mission, self.options.guidance, self.options.rate_hz);
        let mut problems: Vec<String> = preflight::check_rate(&bounds).into_iter().collect();
        let links = self.measure_links(window_s).await;
        for figures in &links {
            tracing::info!(
                vehicle = figures.vehicle,
                "preflight: TIMESYNC round trip {} over {} answers, telemetry loss {:.2} % (bounds {} ms, {} for {} at {} Hz)",
                figures.round_trip_ms().map_or("-".to_owned(), |r| format!("{r:.2} ms")),
                figures.round_trips_ms.len(),
                figures.sequence.loss_fraction() * 100.0,
                bounds.max_round_trip_ms,
                bounds.max_loss_fraction,
                bounds.law,
                bounds.rate_hz
            );
        }
        problems.extend(preflight::check_links(&links, &bounds));
        problems
    }

    /// Each link over `window_s`: a TIMESYNC request every [`PREFLIGHT_TIMESYNC_PERIOD`] and
    /// every answer's round trip, and the autopilot's frames received and lost.
    async fn measure_links(&self, window_s: f64) -> Vec<LinkFigures> {
        let counters = |l: &VehicleLink| l.state().counters;
        let start: Vec<_> = self.links.iter().map(counters).collect();
        let mut answered: Vec<u64> = start.iter().map(|c| c.timesync.samples).collect();
        let mut round_trips_ms: Vec<Vec<f64>> = vec![Vec::new(); self.links.len()];
        let begun = Instant::now();
        let window = Duration::from_secs_f64(window_s);
        let mut next_request = begun;
        while begun.elapsed() < window {
            if Instant::now() >= next_request {
                for link in &self.links {
                    // A request that could not be sent is one answer fewer, counted by the link.
                    let _ = link.request_timesync();
                }
                next_request += PREFLIGHT_TIMESYNC_PERIOD;
            }
            for (k, link) in self.links.iter().enumerate() {
                let timesync = counters(link).timesync;
                if timesync.samples > answered[k] {
                    answered[k] = timesync.samples;
                    round_trips_ms[k].extend(timesync.last_rtt_us.map(|us| us * 1e-3));
                }
            }
            tokio::time::sleep(POLL).await;
        }
        let window_s = begun.elapsed().as_secs_f64();
        self.links
            .iter()
            .zip(start)
            .zip(round_trips_ms)
            .map(|((link, before), round_trips_ms)| {
                let sequence = counters(link).autopilot_sequence.counts().since(&before.autopilot_sequence.counts());
                LinkFigures { vehicle: link.vehicle_id(), round_trips_ms, sequence, window_s }
            })
            .collect()
    }

    /// Step 4: the measured start poses, before anything is armed; refused unless every vehicle
    /// is at its mission start and at rest.
    async fn check_start_poses(&self) -> Result<Vec<StartPose>, StepError> {
        self.set_step(Step::StartCheck);
        let deadline = Instant::now() + self.step_timeout();
        let measured = loop {
            let telemetry: Vec<_> = self.links.iter().map(|l| l.telemetry().map(|t| t.sample.state)).collect();
            if telemetry.iter().all(Option::is_some) || Instant::now() >= deadline {
                break telemetry;
            }
            tokio::time::sleep(POLL).await;
        };
        check_start(&self.mission, &measured)
            .map_err(|problems| StepError::Refused(problems.iter().map(StartProblem::to_string).collect()))
    }

    /// Step 5: hold setpoints at `starts`, streamed for more than 1 s; returns the loop clock
    /// then.
    async fn stream_hold(&self, starts: Vec<StartPose>) -> Result<f64, StepError> {
        self.set_step(Step::HoldStream);
        // Lockstep: stop at the first tick, to learn the clock.
        if let Some(gate_us) = self.pacing.gate_for(0.0) {
            self.control.set_gate_us(Some(gate_us));
        }
        self.control.request(Request::Hold(starts));
        let hold_start_s = self.stream_start_s().await?;
        let clock_s = self.wait_clock(hold_start_s + HOLD_STREAM_S, self.step_timeout()).await?;
        self.lost_before_start()?;
        Ok(clock_s)
    }

    /// The loop clock at the hold stream's first tick.
    async fn stream_start_s(&self) -> Result<f64, String> {
        let deadline = Instant::now() + self.step_timeout();
        self.control.wait_status(deadline, |status| self.pacing.stream_started_s(status)).await.map_err(|_| {
            format!("the control loop did not start streaming within {} s", self.mission.fly.step_timeout_s)
        })
    }

    /// Step 6: Offboard first, then arm: the vehicle's own HOLD is its PD alone, which cannot
    /// hold the paper's torque disturbance (MATH.md section 5), so the GSMC hold stream is in
    /// control from the moment the rotors spin (Offboard may be selected disarmed). The answers
    /// are awaited once the loop clock has moved on by [`ARM_SETTLE_S`].
    async fn switch_to_offboard(&self, clock_s: f64) -> Result<f64, StepError> {
        self.set_step(Step::Offboard);
        let switching = self.send_all(VehicleCommand::SetMode(Px4Mode::Offboard));
        let clock_s = self.wait_clock(clock_s + ARM_SETTLE_S, self.step_timeout()).await?;
        let (answers, clock_s) = self.answers_at(switching, clock_s).await?;
        first_error(answers)?;
        self.announce(MavSeverity::MAV_SEVERITY_INFO, "offboard: every vehicle accepted");
        Ok(clock_s)
    }

    /// Step 7: arm all, confirmed by every heartbeat (OFFBOARD and armed); returns the loop
    /// clock then.
    async fn arm(&self, mut clock_s: f64) -> Result<f64, StepError> {
        self.set_step(Step::Arm);
        self.armed.store(true, Ordering::SeqCst);
        let mut arming = Some(self.send_all(VehicleCommand::Arm));
        let armed_at = Instant::now();
        let deadline = Instant::now() + self.step_timeout();
        loop {
            clock_s = self.wait_clock(clock_s + MODE_CHECK_S, self.step_timeout()).await?;
            // The answers, once the clock has moved on (in lockstep the vehicle answers
            // only while its clock runs).
            if let Some(sent) = arming.take() {
                let (answers, clock) = self.answers_at(sent, clock_s).await?;
                clock_s = clock;
                first_error(answers)?;
            }
            let not_yet = self.not_offboard_and_armed(armed_at);
            if not_yet.is_empty() {
                self.announce(MavSeverity::MAV_SEVERITY_NOTICE, "armed: every vehicle OFFBOARD and armed");
                break;
            }
            if Instant::now() >= deadline {
                return Err(format!(
                    "not every heartbeat shows OFFBOARD and armed within fly.step_timeout_s = {} s: {}",
                    self.mission.fly.step_timeout_s,
                    not_yet.join(", ")
                )
                .into());
            }
        }
        self.lost_before_start()?;
        Ok(clock_s)
    }

    /// The vehicles whose last heartbeat since `since` does not show OFFBOARD and armed.
    fn not_offboard_and_armed(&self, since: Instant) -> Vec<String> {
        self.links
            .iter()
            .filter_map(|l| match l.heartbeat() {
                Some(h) if h.at > since && h.value.mode == Px4Mode::Offboard && h.value.armed => None,
                Some(h) => Some(format!(
                    "vehicle {} shows {}{}",
                    l.vehicle_id(),
                    h.value.mode,
                    if h.value.armed { ", armed" } else { ", disarmed" }
                )),
                None => Some(format!("vehicle {} sends no heartbeat", l.vehicle_id())),
            })
            .collect()
    }

    /// Lockstep: waits for a whole period of a periodic disturbance, so the vehicles see it
    /// with the phase `simulate` uses (t = 0 at the mission's start) and the two compare.
    async fn start_on_disturbance_period(&self, clock_s: f64) -> Result<(), StepError> {
        if !self.pacing.keeps_disturbance_phase() {
            return Ok(());
        }
        if let Some(period_s) = disturbance_period_s(&self.mission.disturbance) {
            let start_s = (clock_s / period_s).ceil() * period_s;
            self.wait_clock(start_s, self.step_timeout()).await?;
        }
        Ok(())
    }

    /// Step 8: the mission clock, t = 0 for every vehicle at the same tick, until the mission
    /// and its hold are complete or a vehicle is lost under hold-all.
    async fn fly_mission(&self) -> Result<(), StepError> {
        self.set_step(Step::Mission);
        self.control.start_mission();
        self.announce(MavSeverity::MAV_SEVERITY_NOTICE, format!("mission started: {} s", self.mission.fly.duration_s));
        let mut reported = 0;
        let mut changes = self.control.status_changes();
        loop {
            let status = changes.borrow_and_update().clone();
            for event in status.losses.iter().skip(reported) {
                if event.is_spoofing() {
                    self.announce_spoofing(event);
                    continue;
                }
                let reaction = match self.mission.fly.on_vehicle_lost {
                    OnVehicleLost::HoldAll => "every vehicle to HOLD",
                    OnVehicleLost::Continue => "flying the others",
                };
                tracing::warn!(
                    vehicle = event.vehicle,
                    t_s = %log_time(event.detected_at_s),
                    "vehicle lost: {} ({reaction})",
                    event.reason
                );
                self.announce(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    format!(
                        "vehicle {} lost at t = {:.2} s: {} ({reaction})",
                        event.vehicle, event.detected_at_s, event.reason
                    ),
                );
            }
            reported = status.losses.len();
            if let Some(event) = status.hold_all {
                let hold = self.hold_all().await;
                return Err(StepError::VehicleLost { event, hold });
            }
            if status.complete {
                self.announce(MavSeverity::MAV_SEVERITY_NOTICE, "mission completed");
                return Ok(());
            }
            if changes.changed().await.is_err() {
                return Err("the control loop stopped publishing its status".to_owned().into());
            }
        }
    }

    /// A spoofing alarm, in the log and to the ground stations, with what the flight does.
    fn announce_spoofing(&self, event: &LossEvent) {
        let reaction = match self.mission.safety.on_spoofing {
            OnSpoofing::HoldAll => "every vehicle to HOLD (safety.on_spoofing = \"hold-all\")",
            OnSpoofing::Warn => "flying on (safety.on_spoofing = \"warn\")",
        };
        tracing::error!(vehicle = event.vehicle, t_s = %log_time(event.detected_at_s), "{} ({reaction})", event.reason);
        self.announce(
            MavSeverity::MAV_SEVERITY_ALERT,
            format!("t = {:.2} s: {} ({reaction})", event.detected_at_s, event.reason),
        );
    }

    /// Step 9: `on_complete`: HOLD, or LAND until every vehicle has landed and disarmed.
    async fn complete(&self) -> Result<FlyOutcome, StepError> {
        self.set_step(Step::Complete);
        let mode = match self.mission.fly.on_complete {
            OnComplete::Hold => Px4Mode::Hold,
            OnComplete::Land => Px4Mode::Land,
        };
        let landing_at = Instant::now();
        first_error(self.all(VehicleCommand::SetMode(mode)).await)?;
        self.announce(MavSeverity::MAV_SEVERITY_INFO, format!("{}: every vehicle accepted", mode_word(mode)));
        if self.mission.fly.on_complete == OnComplete::Land {
            self.wait_for_touchdown(landing_at).await?;
        }
        let losses = self.control.status().losses;
        let still_lost =
            losses.iter().filter(|l| l.recovered_at_s.is_none() && !l.is_spoofing()).map(|l| l.vehicle).collect();
        Ok(FlyOutcome::Completed { losses, still_lost })
    }

    /// Waits until the loop clock reaches `target_s`; in lockstep the loop stops there (the
    /// simulation waits) until the gate moves.
    async fn wait_clock(&self, target_s: f64, timeout: Duration) -> Result<f64, String> {
        let deadline = Instant::now() + timeout;
        if let Some(gate_us) = self.pacing.gate_for(target_s) {
            self.control.set_gate_us(Some(gate_us));
        }
        let reached = |status: &_| self.pacing.reached_s(status, target_s);
        self.control.wait_status(deadline, reached).await.map_err(|status| {
            format!(
                "the control loop did not reach t = {target_s:.3} s (it is at {:.3} s) within {:.1} s",
                status.clock_s,
                timeout.as_secs_f64()
            )
        })
    }

    /// The answers to `sent`, awaited with the loop clock at `clock_s`; returns them and the
    /// clock after. With the pacing's [`Pacing::answer_grace`] (lockstep) the loop clock
    /// waits at its gate for the grace (so on a good link every run is the same), then runs on
    /// in its steps, the hold stream flowing, while retries recover a lost command or answer.
    async fn answers_at<F>(
        &self,
        sent: SentCommands<F>,
        clock_s: f64,
    ) -> Result<(Vec<Result<(), CommandError>>, f64), StepError>
    where
        F: Future<Output = Result<(), CommandError>> + Send + 'static,
    {
        let answers = sent.answers();
        tokio::pin!(answers);
        let Some(grace) = self.pacing.answer_grace() else {
            return Ok((answers.await, clock_s));
        };
        if let Ok(answers) = tokio::time::timeout(grace.wait, &mut answers).await {
            return Ok((answers, clock_s));
        }
        let mut clock_s = clock_s;
        loop {
            tokio::select! {
                answers = &mut answers => return Ok((answers, clock_s)),
                reached = self.wait_clock(clock_s + grace.step_s, self.step_timeout()) => clock_s = reached?,
            }
        }
    }

    /// Sends `command` to every vehicle now; the answers are awaited with
    /// [`SentCommands::answers`].
    fn send_all(
        &self,
        command: VehicleCommand,
    ) -> SentCommands<impl Future<Output = Result<(), CommandError>> + Send + 'static> {
        SentCommands { command, pending: self.links.iter().map(|l| (l.vehicle_id(), l.command(command))).collect() }
    }

    /// `command` to every vehicle, and every answer, in mission order.
    async fn all(&self, command: VehicleCommand) -> Vec<Result<(), CommandError>> {
        self.send_all(command).answers().await
    }

    /// HOLD for every vehicle at once; one line per vehicle.
    pub(super) async fn hold_all(&self) -> Vec<String> {
        self.announce(MavSeverity::MAV_SEVERITY_WARNING, "hold: every vehicle commanded to HOLD");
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

    /// After LAND: waits until every heartbeat sent after `since` shows the vehicle disarmed
    /// (PROTOCOL.md: LAND descends at 0.5 m/s and disarms on touchdown), allowing 1.5 times
    /// the descent of the highest vehicle plus a margin, on the flight's clock.
    async fn wait_for_touchdown(&self, since: Instant) -> Result<(), String> {
        let height_m = |l: &VehicleLink| l.telemetry().map(|t| t.sample.state.position_m.z);
        let highest_m = self.links.iter().filter_map(height_m).fold(0.0, f64::max);
        let allowed_s = 1.5 * highest_m / LAND_SPEED_MPS + LAND_MARGIN_S;
        let step_timeout = self.step_timeout();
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
                tracing::info!(after_s = %log_time(clock_s - (end_s - allowed_s)), "every vehicle landed and disarmed");
                self.announce(MavSeverity::MAV_SEVERITY_INFO, "land: every vehicle landed and disarmed");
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

    /// A vehicle whose telemetry stopped before the mission started fails the step, and so
    /// does a link with a second sequence stream under `safety.on_spoofing = "hold-all"`.
    fn lost_before_start(&self) -> Result<(), String> {
        let spoofed = self.links.iter().find_map(VehicleLink::spoofing);
        if let (Some(alarm), OnSpoofing::HoldAll) = (spoofed, self.mission.safety.on_spoofing) {
            return Err(format!("{alarm} (safety.on_spoofing = \"hold-all\")"));
        }
        let status = self.control.status();
        let timeout = self.mission.fly.telemetry_timeout_s;
        let lost = self.links.iter().zip(&status.ages_s).find_map(|(l, age)| match age {
            Some(a) if *a <= timeout => None,
            Some(a) => Some(format!(
                "vehicle {}: telemetry {a:.3} s old (fly.telemetry_timeout_s = {timeout} s)",
                l.vehicle_id()
            )),
            None => Some(format!("vehicle {}: no telemetry", l.vehicle_id())),
        });
        lost.map_or(Ok(()), Err)
    }
}

/// Signing's drops of a link by reason, the nonzero ones: `1285 signed with another key`.
fn signing_drops(dropped: &crate::link::signing::SigningDrops) -> String {
    let reasons = [
        (dropped.bad_signature, "signed with another key"),
        (dropped.unsigned, "unsigned"),
        (dropped.mavlink1, "in MAVLink 1, which has no signature"),
        (dropped.replayed, "replayed"),
        (dropped.outside_window, "stamped outside the 60 s window"),
    ];
    let each: Vec<String> = reasons.iter().filter(|(n, _)| *n > 0).map(|(n, reason)| format!("{n} {reason}")).collect();
    each.join(" and ")
}

/// A time in seconds for a log field, to the millisecond (a mission time is a whole number
/// of control periods, which `f64` prints as `7.9799999999999995`).
fn log_time(t_s: f64) -> String {
    format!("{t_s:.3}")
}

/// Discovery's line of the second: the vehicles found and the ones `missing`, after `elapsed`.
fn found_and_missing(
    facts: &[(u8, bool, Option<crate::link::IdentityProblem>)],
    missing: &[u8],
    elapsed: Duration,
) -> String {
    let ids = |ids: Vec<u8>| {
        if ids.is_empty() {
            "none".to_owned()
        } else {
            ids.iter().map(u8::to_string).collect::<Vec<_>>().join(", ")
        }
    };
    let found = facts.iter().filter(|(_, seen, _)| *seen).map(|(id, ..)| *id).collect();
    format!("{:.0} s: found {}; waiting for {}", elapsed.as_secs_f64(), ids(found), ids(missing.to_vec()))
}

/// `mode` in the ground stations' lines.
fn mode_word(mode: Px4Mode) -> &'static str {
    match mode {
        Px4Mode::Land => "land",
        _ => "hold",
    }
}

/// The period of a periodic disturbance, s.
fn disturbance_period_s(disturbance: &formation_physics::disturbance::Disturbance) -> Option<f64> {
    match disturbance {
        formation_physics::disturbance::Disturbance::Cosine { angular_frequency_radps, .. }
            if *angular_frequency_radps > 0.0 =>
        {
            Some(std::f64::consts::TAU / angular_frequency_radps)
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use std::pin::Pin;

    use tokio::sync::oneshot;

    use super::*;

    type Answer = Pin<Box<dyn Future<Output = Result<(), CommandError>> + Send>>;

    #[tokio::test]
    async fn every_vehicles_answer_is_awaited_at_once_and_returned_in_mission_order() {
        let no_answer = CommandError {
            vehicle: 1,
            command: VehicleCommand::Arm,
            failure: CommandFailure::NoAnswer { tries: 4, timeout_ms: 500 },
        };
        let (answered_2, after_2) = oneshot::channel::<()>();
        // Vehicle 1's answer comes only after vehicle 2's: awaited one after the other, the
        // answers would never come.
        let expected = no_answer.clone();
        let first: Answer = Box::pin(async move {
            let _ = after_2.await;
            Err(expected)
        });
        let second: Answer = Box::pin(async move {
            let _ = answered_2.send(());
            Ok(())
        });
        let sent = SentCommands { command: VehicleCommand::Arm, pending: vec![(1, first), (2, second)] };

        let answers = tokio::time::timeout(Duration::from_secs(5), sent.answers()).await;

        assert_eq!(answers, Ok(vec![Err(no_answer), Ok(())]));
    }
}
