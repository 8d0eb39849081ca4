//! The lifecycle of a flight, one async function per step: discover → handshake → telemetry rates →
//! preflight (links and free space) → start-pose check → hold stream → Offboard → arm → mission → on_complete. Each step is
//! bounded by a timeout and returns a [`StepError`] naming what failed; [`Flight::lifecycle`]
//! composes them with `?` and turns the first error into the [`FlyOutcome`]. The decisions
//! are in [`super::lifecycle`] (pure); these functions gather the facts, wait and act.
//!
//! Here: the flight's state, the steps from the handshake to the arming, and the waits on the
//! loop clock, whose difference between real time and lockstep is the [`Pacing`]'s. Apart:
//! discovery (`discover`), the preflight's checks (`checks`), commands to every vehicle and
//! their answers (`commands`), the mission and `on_complete` (`mission`).

mod checks;
mod commands;
mod discover;
mod mission;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavSeverity;

use super::control::{ControlShared, LossEvent, Pacing, Request};
use super::lifecycle::{check_start, StartProblem};
use super::operation::{Dispatch, OperatorFigures};
use super::outcome::FlyOutcome;
use super::FlyOptions;
use crate::cpu_latency::CpuLatencyStatus;
use crate::link::codec::{
    Px4Mode, VehicleCommand, FALLBACK_MESSAGE_IDS, INTERVAL_DISABLED_US, ODOMETRY_MESSAGE_ID,
    POSITION_TARGET_MESSAGE_ID,
};
use crate::link::gcs::GcsTap;
use crate::link::VehicleLink;
use crate::mission::{Mission, OnSpoofing};
use crate::rt_priority::RtPriorityStatus;
use crate::shaper::StartPose;
use crate::sync::lock;
use commands::first_error;

/// PROTOCOL.md / PX4: Offboard needs setpoints for *more than* 1 s; stream a margin longer.
pub(crate) const HOLD_STREAM_S: f64 = 1.2;
/// Loop-clock time between the switch to Offboard and the arming, s: the commands' answers
/// come while the loop clock runs (in lockstep, the vehicles answer only then).
pub(crate) const ARM_SETTLE_S: f64 = 0.5;
/// Loop-clock time given to a heartbeat (1 Hz) to show a new mode before checking again.
pub(crate) const MODE_CHECK_S: f64 = 1.2;
/// How often the lifecycle looks at the facts it waits for.
const POLL: Duration = Duration::from_millis(5);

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
    /// The operator's commands: the ending asked for, and every request.
    pub(super) dispatch: Arc<Dispatch>,
    /// What the operator's commands may ask of the vehicles (the pause ramp, the way back's
    /// limits).
    pub(super) figures: OperatorFigures,
}

/// What a flight talks to besides its vehicles.
pub(super) struct FlightSides {
    /// The ground stations' queue, if the flight has ground stations.
    pub(super) gcs: Option<GcsTap>,
    /// The operator's dispatcher.
    pub(super) dispatch: Arc<Dispatch>,
    /// What the operator's commands may ask of the vehicles.
    pub(super) figures: OperatorFigures,
}

/// What the flight holds of the machine for its real-time loop.
#[derive(Debug, Clone)]
pub(super) struct Scheduling {
    /// The CPU wake-up latency bound.
    pub(crate) cpu_latency: CpuLatencyStatus,
    /// The control thread's policy.
    pub(crate) rt_priority: RtPriorityStatus,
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
        sides: FlightSides,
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
            gcs: sides.gcs,
            dispatch: sides.dispatch,
            figures: sides.figures,
        }
    }

    /// Arming was commanded.
    pub(super) fn armed(&self) -> bool {
        self.armed.load(Ordering::SeqCst)
    }

    /// A line for the ground stations (STATUSTEXT), if the flight has any.
    pub(super) fn announce(&self, severity: MavSeverity, text: impl Into<String>) {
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
        self.shards_ready(&starts).await?;
        let clock_s = self.stream_hold(starts).await?;
        let clock_s = self.switch_to_offboard(clock_s).await?;
        let clock_s = self.arm(clock_s).await?;
        self.start_on_disturbance_period(clock_s).await?;
        match self.fly_mission().await? {
            None => self.complete().await,
            Some(ending) => self.end_by(ending).await,
        }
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
                    tracing::info!(vehicle = %facts.vehicle, "{}: {}", facts.describe(), route.name());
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

    /// Step 2: ODOMETRY at the guidance rate, from every vehicle; then the report of the
    /// setpoint in effect (POSITION_TARGET_LOCAL_NED) at up to `fly.echo_rate_hz`, from which
    /// the loop delay is measured, and the fallback streams at `fly.fallback_telemetry_hz`
    /// when the mission sets it. A vehicle that cannot report its setpoint is flown on the
    /// TIMESYNC estimate of the delay, one that keeps its fallback rates flies as well: their
    /// refusals are logged, not errors.
    async fn set_rates(&self) -> Result<(), StepError> {
        self.set_step(Step::Rates);
        let interval_us = (1e6 / self.options.rate_hz) as f32;
        let command = VehicleCommand::SetMessageInterval { message_id: ODOMETRY_MESSAGE_ID, interval_us };
        first_error(self.all(command).await)?;
        let echo_hz = self.options.rate_hz.min(self.mission.fly.echo_rate_hz);
        let echo = VehicleCommand::SetMessageInterval {
            message_id: POSITION_TARGET_MESSAGE_ID,
            interval_us: interval_for(echo_hz),
        };
        let without_echo = "no report of the setpoint in effect: the loop delay is estimated from TIMESYNC";
        self.logged(echo, without_echo).await;
        if let Some(hz) = self.mission.fly.fallback_telemetry_hz {
            for message_id in FALLBACK_MESSAGE_IDS {
                let fallback = VehicleCommand::SetMessageInterval { message_id, interval_us: interval_for(hz) };
                self.logged(fallback, "the fallback state (fly.fallback_telemetry_hz) keeps its rate").await;
            }
        }
        Ok(())
    }

    /// `command` to every vehicle; a refusal is logged with `meaning`, not an error.
    async fn logged(&self, command: VehicleCommand, meaning: &str) {
        for (link, result) in self.links.iter().zip(self.all(command).await) {
            if let Err(e) = result {
                tracing::warn!(vehicle = %link.vehicle_name(), "{meaning} ({e})");
            }
        }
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

    /// A shard, before anything is armed: every shard ready and the clocks agreeing, and the
    /// formation frame's origin before leg 1 (shard 1's first vehicle's measured start) for
    /// this shard's references; refused otherwise.
    async fn shards_ready(&self, starts: &[StartPose]) -> Result<(), StepError> {
        let Some(gate) = &self.options.shard else { return Ok(()) };
        let anchor_m = gate.ready(starts.to_vec()).await.map_err(|problem| StepError::Refused(vec![problem]))?;
        self.control.set_anchor_m(anchor_m);
        Ok(())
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
                    l.vehicle_name(),
                    h.value.mode,
                    if h.value.armed { ", armed" } else { ", disarmed" }
                )),
                None => Some(format!("vehicle {} sends no heartbeat", l.vehicle_name())),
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
                l.vehicle_name()
            )),
            None => Some(format!("vehicle {}: no telemetry", l.vehicle_name())),
        });
        lost.map_or(Ok(()), Err)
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

/// MAV_CMD_SET_MESSAGE_INTERVAL's interval for a stream at `hz`, µs (0 Hz: off).
fn interval_for(hz: f64) -> f32 {
    if hz > 0.0 {
        (1e6 / hz) as f32
    } else {
        INTERVAL_DISABLED_US
    }
}
