//! One vehicle's part of a control tick, pure: from its telemetry and the ages of its data,
//! whether it is lost (or back), which reference it flies (the mission's, or before t = 0 one
//! at rest at its hold pose), its command (its [`Law`]'s, or a bounded fallback for a lost
//! vehicle and in place of a non-finite command) and the message that carries the command on
//! its route. No clock, no socket: the loop passes in the time, the ages and the sample's
//! timing (`clock`), and stamps and sends the message.
//!
//! A vehicle's tick is one value's trip through three stages:
//! 1. [`Target`], the loop's: what it is to fly, its hold pose or the mission's reference at
//!    mission time `t`.
//! 2. [`VehicleStep::decide`] gives the [`Flown`] reference: the loss decision taken (in the
//!    mission only), the reference at the tick, or the hold pose at rest.
//! 3. [`VehicleStep::answer`] gives the [`Answer`]: the law's command for it (or the bounded
//!    fallback) and the [`Outgoing`] message of the vehicle's route (the setpoint pair, PX4's
//!    one SET_ATTITUDE_TARGET, or nothing), which the loop sends and whose command the trace
//!    records.

use std::sync::Arc;

use formation_physics::attitude::{mrp_principal, quaternion_from_mrp};
use formation_physics::plant::RigidBodyState;
use nalgebra::{Vector3, Vector6};

use super::route::{Outgoing, Route};
use crate::daemon::lifecycle::{loss, LossReason};
use crate::guidance::law::{Law, SampleTiming};
use crate::guidance::Command;
use crate::mission::{Mission, OnSpoofing, OnVehicleLost, VehicleName};
use crate::shaper::warp::TimeWarp;
use crate::shaper::{Reference, StartPose, VehicleReference};

/// A loss of a vehicle, as the loop saw it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LossEvent {
    /// The vehicle, by its name (its system id; `NAME/ID` on a mission's network).
    pub vehicle: VehicleName,
    /// Why, in words (which age passed which `fly.*_timeout_s`).
    pub reason: String,
    /// Age of the data that timed out when the loss was detected, s.
    pub(crate) age_s: f64,
    /// Mission time of the detection, s.
    pub detected_at_s: f64,
    /// Mission time at which its telemetry was fresh again, s, if it was.
    pub recovered_at_s: Option<f64>,
    /// What was lost: its link (data timed out), or a safety bound (the vehicle is flying,
    /// but not the mission; such a loss does not recover).
    pub(crate) kind: LossKind,
}

impl LossEvent {
    /// An event of `kind` found at mission time `t_s` by what the vehicle sent, not by data
    /// timing out (its age is 0), and one that does not recover.
    fn found(vehicle: VehicleName, reason: String, t_s: f64, kind: LossKind) -> LossEvent {
        LossEvent { vehicle, reason, age_s: 0.0, detected_at_s: t_s, recovered_at_s: None, kind }
    }

    /// A safety bound, not the link.
    pub fn is_safety(&self) -> bool {
        self.kind == LossKind::SafetyBound
    }

    /// A spoofing alarm, not a loss of the vehicle.
    pub fn is_spoofing(&self) -> bool {
        self.kind == LossKind::Spoofing
    }
}

/// What a [`LossEvent`] is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum LossKind {
    /// Its telemetry or heartbeat timed out.
    Link,
    /// It broke `safety.max_position_error_m` or `safety.max_shape_error_m`.
    SafetyBound,
    /// Its link showed a second sequence stream: someone else sends as it. Recorded once; the
    /// vehicle is not lost by it (it holds with the others under `safety.on_spoofing =
    /// "hold-all"`, flies on under `"warn"`).
    Spoofing,
}

/// What the step takes from the mission, fixed for a flight.
#[derive(Debug, Clone)]
pub(crate) struct StepSettings {
    /// A vehicle whose newest telemetry is older than this is lost, s.
    pub(crate) telemetry_timeout_s: f64,
    /// A vehicle whose last heartbeat is older than this is lost, s.
    pub(crate) heartbeat_timeout_s: f64,
    /// With `HoldAll`, the first loss ends the mission ([`StepTally::hold_all`]).
    pub(crate) on_vehicle_lost: OnVehicleLost,
    /// A vehicle farther than this from its reference is lost to the safety bound, m.
    pub(crate) max_position_error_m: f64,
    /// With `HoldAll`, a spoofing alarm ends the mission ([`StepTally::hold_all`]).
    pub(crate) on_spoofing: OnSpoofing,
}

impl StepSettings {
    /// The mission's timeouts and loss policy.
    pub(crate) fn new(mission: &Mission) -> StepSettings {
        StepSettings {
            telemetry_timeout_s: mission.fly.telemetry_timeout_s,
            heartbeat_timeout_s: mission.fly.heartbeat_timeout_s,
            on_vehicle_lost: mission.fly.on_vehicle_lost,
            max_position_error_m: mission.safety.max_position_error_m,
            on_spoofing: mission.safety.on_spoofing,
        }
    }
}

/// One vehicle's data at a tick, as the loop measured it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct VehicleFacts {
    /// Its newest state (ground ENU, body RFU), if it ever sent one.
    pub(crate) state: Option<RigidBodyState>,
    /// Age of that state, s (`None`: never received).
    pub(crate) telemetry_age_s: Option<f64>,
    /// Age of its last heartbeat, s (`None`: never received).
    pub(crate) heartbeat_age_s: Option<f64>,
    /// When that state was sampled and when a command answering it now will act, on the
    /// vehicle's clock (what `discrete-gsmc` predicts over).
    pub(crate) timing: Option<SampleTiming>,
    /// Its samples that failed the innovation gate since the last one taken (named in the
    /// reason of a loss).
    pub(crate) gated_in_a_row: u64,
}

/// What a vehicle is to fly at a tick (the trip's first stage). It owns its reference (a
/// shared handle on the vehicle's legs), so the loop can keep it from the tick's decision to
/// its answer while the vehicles' slots change.
#[derive(Debug, Clone)]
pub(crate) enum Target {
    /// Before the mission: stand still at this pose. The hold is flown by the GSMC too: the
    /// PD alone cannot hold the paper's torque disturbance (MATH.md section 5), and an armed
    /// vehicle must not tumble before t = 0.
    Hold(StartPose),
    /// The mission's reference at mission time `t_s`; losses are detected only here.
    Mission {
        /// The vehicle's reference, from its measured start pose.
        reference: VehicleReference,
        /// The mission clock: the reference is flown at mission time `τ(t_s)`.
        warp: Arc<TimeWarp>,
        /// Mission time, s.
        t_s: f64,
        /// The vehicle's clock at mission t = 0, µs: maps the vehicle times `discrete-gsmc`
        /// works in to mission time (`None`: it had no telemetry then; its sample time is taken
        /// for `t_s`).
        start_us: Option<u64>,
        /// The safety bounds apply: inside the mission and its final hold, not once
        /// `fly.on_complete` has the vehicle (landing leaves the reference on purpose).
        bounded: bool,
    },
}

/// Seconds from `from_us` to `to_us` on the vehicle's clock (negative when `to_us` is earlier):
/// a vehicle time as mission time when `from_us` is its mission's start sample.
pub(crate) fn elapsed_s(from_us: u64, to_us: u64) -> f64 {
    (to_us as f64 - from_us as f64) * 1e-6
}

impl Target {
    /// The reference at vehicle time `t_us`, for a sample taken at `sample_us`.
    fn at_vehicle_time(&self, t_us: u64, sample_us: u64) -> Reference {
        match self {
            Target::Hold(pose) => at_rest(pose),
            Target::Mission { reference, warp, t_s, start_us, .. } => {
                let t = match *start_us {
                    Some(start) => elapsed_s(start, t_us),
                    None => t_s + elapsed_s(sample_us, t_us),
                };
                warp.reference_at(reference, t)
            }
        }
    }
}

/// What the steps of all vehicles have recorded over a flight.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct StepTally {
    /// Every loss, in the order detected; a recovery fills in `recovered_at_s`.
    pub(crate) losses: Vec<LossEvent>,
    /// The loss that ends the mission under `on_vehicle_lost = "hold-all"` (the first one).
    pub(crate) hold_all: Option<LossEvent>,
    /// GSMC commands that came out non-finite and were replaced by the bounded fallback.
    pub(crate) non_finite_commands: u64,
    /// PX4-route setpoints with a `thrust_body` component clamped to ±1.
    pub(crate) thrust_body_clamps: u64,
}

/// The reference a vehicle flies at a tick, once the loss decision is taken (the trip's
/// second stage): what its law is to track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Flown {
    /// The mission's reference at the tick, or the hold pose at rest before the mission.
    pub(crate) reference: Reference,
    /// `reference` is the mission's (not the hold).
    pub(crate) in_mission: bool,
}

impl Flown {
    /// The mission's reference at the tick (`None` during the hold), for the trace.
    pub(crate) fn mission(&self) -> Option<Reference> {
        self.in_mission.then_some(self.reference)
    }
}

/// What a vehicle is answered at a tick (the trip's last stage).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Answer {
    /// The law's command, or the bounded fallback in its place: what the trace records and
    /// `|s|` is taken of (the PX4 route flies the reference's attitude, not this `p̄`).
    pub(crate) command: Command,
    /// The command as the vehicle's route carries it, less the header the loop stamps.
    pub(crate) outgoing: Outgoing,
    /// The law's command was not finite: `command` is the bounded fallback.
    pub(crate) non_finite: bool,
}

/// One vehicle as the step follows it from tick to tick.
#[derive(Debug, Clone)]
pub(crate) struct VehicleStep {
    pub(crate) vehicle: VehicleName,
    /// While the vehicle is lost: the index of its open event in [`StepTally::losses`], and
    /// what was lost.
    lost: Option<(usize, LossKind)>,
    /// Its link's spoofing alarm is recorded.
    spoofed: bool,
    law: Law,
    /// How it is commanded.
    route: Route,
    /// On the PX4 route, lost by its link once: never sent a setpoint again this flight, so
    /// it stays in PX4's offboard-loss action (docs/PX4.md "Lost vehicles").
    px4_released: bool,
}

impl VehicleStep {
    /// A vehicle not lost, flown with `law` on the pair's route.
    pub(crate) fn new(vehicle: impl Into<VehicleName>, law: Law) -> VehicleStep {
        VehicleStep {
            vehicle: vehicle.into(),
            lost: None,
            spoofed: false,
            law,
            route: Route::Pair,
            px4_released: false,
        }
    }

    /// Commands it on `route` from now on (the handshake's choice, taken with the hold poses).
    pub(crate) fn set_route(&mut self, route: Route) {
        self.route = route;
    }

    /// What its law's prediction has done so far (`None`: a law without one).
    pub(crate) fn predictor_steps(&self) -> Option<crate::guidance::discrete::PredictorSteps> {
        self.law.predictor_steps()
    }

    /// Lost and not back yet.
    pub(crate) fn is_lost(&self) -> bool {
        self.lost.is_some()
    }

    /// Lost by its link (telemetry or heartbeat timed out), not back yet: the companion no
    /// longer sees what a setpoint would act on.
    pub(crate) fn is_link_lost(&self) -> bool {
        self.lost.is_some_and(|(_, kind)| kind == LossKind::Link)
    }

    /// One tick: [`VehicleStep::decide`], then [`VehicleStep::answer`], the non-finite
    /// command counted in `record` (what the loop does in its passes, for the tests); with the
    /// mission's reference flown, for the trace.
    #[cfg(test)]
    pub(crate) fn step(
        &mut self,
        settings: &StepSettings,
        facts: &VehicleFacts,
        target: Target,
        tally: &mut StepTally,
    ) -> (Option<Reference>, Answer) {
        let flown = self.decide(settings, facts, &target, tally);
        let answer = self.answer(facts, &target, &flown);
        tally.non_finite_commands += u64::from(answer.non_finite);
        (flown.mission(), answer)
    }

    /// The tick's loss decision (in the mission only) and the reference flown. It writes
    /// `record`, so the loop takes it vehicle by vehicle, in order.
    pub(crate) fn decide(
        &mut self,
        settings: &StepSettings,
        facts: &VehicleFacts,
        target: &Target,
        tally: &mut StepTally,
    ) -> Flown {
        match target {
            &Target::Mission { ref reference, ref warp, t_s, bounded, .. } => {
                self.detect_loss(settings, facts, t_s, tally);
                let r = warp.reference_at(reference, t_s);
                if bounded {
                    self.check_position_error(settings, facts, &r, t_s, tally);
                }
                Flown { reference: r, in_mission: true }
            }
            Target::Hold(pose) => Flown { reference: at_rest(pose), in_mission: false },
        }
    }

    /// The tick's answer once `flown` is decided: the command and the message of its route.
    /// It writes no shared record, so the loop can compute it apart from the decision.
    pub(crate) fn answer(&mut self, facts: &VehicleFacts, target: &Target, flown: &Flown) -> Answer {
        let (command, non_finite) = self.command(facts, target, &flown.reference);
        let outgoing = self.outgoing(&command, &flown.reference, facts);
        Answer { command, outgoing, non_finite }
    }

    /// The law's command towards `flown`, or the bounded fallback for a vehicle lost or
    /// without telemetry, or for a law command that is not finite (flagged `true`).
    fn command(&mut self, facts: &VehicleFacts, target: &Target, flown: &Reference) -> (Command, bool) {
        match (self.lost, facts.state) {
            (None, Some(state)) => {
                let sample_us = facts.timing.map_or(0, |t| t.sample_us);
                let reference_at = |t_us| target.at_vehicle_time(t_us, sample_us);
                let command = self.law.command(flown, &state, facts.timing, reference_at);
                if command.position_m.iter().chain(command.attitude_mrp.iter()).all(|x| x.is_finite()) {
                    (command, false)
                } else {
                    (self.fallback(flown, facts.timing), true)
                }
            }
            _ => (self.fallback(flown, facts.timing), false),
        }
    }

    /// `command` as the vehicle's route carries it. The pair: `r̄` and `p̄`'s quaternion. The
    /// PX4 route: the position PD closed at the state the law evaluated (`discrete-gsmc`: its
    /// prediction at the command's effect, unless the vehicle is lost, when the law no longer
    /// predicts and its last prediction would freeze the PD; otherwise the measured state;
    /// without either, the command's own position at rest, which asks for the weight alone),
    /// towards `flown`'s attitude, which is then what the law knows to be in flight; and
    /// nothing from the first tick the vehicle is lost by its link: PX4 flies its last setpoint
    /// open loop until COM_OF_LOSS_T, then its offboard-loss action, and a setpoint after that
    /// would put it back in Offboard (failsafe.cpp clears the action when the stream resumes)
    /// on a state the companion did not see for a while. One lost to a safety bound is still
    /// seen and still in Offboard: it gets the bounded fallback, closed on its measured state.
    fn outgoing(&mut self, command: &Command, flown: &Reference, facts: &VehicleFacts) -> Outgoing {
        match &self.route {
            Route::Pair => {
                Outgoing::Pair { position_m: command.position_m, attitude: quaternion_from_mrp(&command.attitude_mrp) }
            }
            Route::Px4(_) if self.px4_released || self.is_link_lost() => {
                self.px4_released = true;
                Outgoing::Nothing
            }
            Route::Px4(px4) => {
                let attitude = flown.attitude;
                let predicted = if self.lost.is_none() { self.law.prediction() } else { None };
                let state =
                    predicted.or(facts.state).unwrap_or_else(|| RigidBodyState::at_rest(command.position_m, attitude));
                let setpoint = px4.setpoint(&command.position_m, &state, &attitude);
                let sent = Command { attitude_mrp: mrp_principal(&attitude), ..*command };
                self.law.sent_instead(&sent, facts.timing);
                Outgoing::Px4(setpoint)
            }
        }
    }

    /// The bounded fallback towards `flown`, which the law is told is in flight.
    fn fallback(&mut self, flown: &Reference, timing: Option<SampleTiming>) -> Command {
        let command = bounded(flown);
        self.law.sent_instead(&command, timing);
        command
    }

    /// A tick with nothing new to answer for this vehicle (lockstep): only the loss decision;
    /// returns the reference it is flying, in the mission.
    pub(crate) fn observe(
        &mut self,
        settings: &StepSettings,
        facts: &VehicleFacts,
        target: Target,
        tally: &mut StepTally,
    ) -> Option<Reference> {
        match target {
            Target::Mission { reference, warp, t_s, .. } => {
                self.detect_loss(settings, facts, t_s, tally);
                Some(warp.reference_at(&reference, t_s))
            }
            Target::Hold(_) => None,
        }
    }

    /// Opens `event`: the vehicle is lost (flown the bounded fallback from now on); under
    /// `hold-all` the first event ends the mission.
    fn open(&mut self, event: LossEvent, settings: &StepSettings, tally: &mut StepTally) {
        self.lost = Some((tally.losses.len(), event.kind));
        if settings.on_vehicle_lost == OnVehicleLost::HoldAll && tally.hold_all.is_none() {
            tally.hold_all = Some(event.clone());
        }
        tally.losses.push(event);
    }

    /// A vehicle not lost that is farther from its reference `r` than the safety bound is
    /// lost to it.
    fn check_position_error(
        &mut self,
        settings: &StepSettings,
        facts: &VehicleFacts,
        r: &Reference,
        t_s: f64,
        tally: &mut StepTally,
    ) {
        let Some(state) = facts.state.filter(|_| self.lost.is_none()) else {
            return;
        };
        let error_m = (r.position_m - state.position_m).norm();
        if error_m.is_nan() || error_m > settings.max_position_error_m {
            let reason = format!(
                "{error_m:.3} m from its reference, beyond safety.max_position_error_m = {} m",
                settings.max_position_error_m
            );
            self.lose_to_safety(reason, t_s, settings, tally);
        }
    }

    /// True once its link's spoofing alarm is recorded.
    pub(crate) fn is_spoofed(&self) -> bool {
        self.spoofed
    }

    /// Its link showed a second sequence stream (`reason` names the link) at mission time
    /// `t_s`: recorded once, as an event of its own; under `safety.on_spoofing = "hold-all"`
    /// the first such event, if nothing ended the mission before, ends it.
    pub(crate) fn spoofed(&mut self, reason: String, t_s: f64, settings: &StepSettings, tally: &mut StepTally) {
        if std::mem::replace(&mut self.spoofed, true) {
            return;
        }
        let event = LossEvent::found(self.vehicle.clone(), reason, t_s, LossKind::Spoofing);
        if settings.on_spoofing == OnSpoofing::HoldAll && tally.hold_all.is_none() {
            tally.hold_all = Some(event.clone());
        }
        tally.losses.push(event);
    }

    /// The vehicle broke a safety bound (`reason` says which, by how much): lost to it, for the
    /// rest of the flight.
    pub(crate) fn lose_to_safety(&mut self, reason: String, t_s: f64, settings: &StepSettings, tally: &mut StepTally) {
        if self.lost.is_some_and(|(_, kind)| kind == LossKind::SafetyBound) {
            return;
        }
        let event = LossEvent::found(self.vehicle.clone(), reason, t_s, LossKind::SafetyBound);
        self.open(event, settings, tally);
    }

    /// Carries the law's prediction on to the next sample, expected at `next_sample_us`
    /// ([`Law::prepare`]).
    pub(crate) fn prepare(&mut self, next_sample_us: u64) {
        self.law.prepare(next_sample_us);
    }

    /// Opens a loss event when the vehicle's data times out, and closes it at mission time
    /// `t_s` when the data is fresh again.
    fn detect_loss(&mut self, settings: &StepSettings, facts: &VehicleFacts, t_s: f64, tally: &mut StepTally) {
        let reason = loss(
            facts.telemetry_age_s,
            facts.heartbeat_age_s,
            settings.telemetry_timeout_s,
            settings.heartbeat_timeout_s,
        );
        match (reason, self.lost) {
            (Some(reason), None) => {
                let mut event = loss_event(self.vehicle.clone(), reason, t_s);
                if facts.gated_in_a_row > 0 {
                    event.reason.push_str(&format!(
                        "; its last {} samples failed the innovation gate (links.json: last_gate_rejection)",
                        facts.gated_in_a_row
                    ));
                }
                self.open(event, settings, tally);
            }
            (None, Some((index, LossKind::Link))) => {
                if let Some(event) = tally.losses.get_mut(index) {
                    event.recovered_at_s = Some(t_s);
                }
                self.lost = None;
                // What it predicted and estimated is of before the outage.
                self.law.reset();
            }
            _ => {}
        }
    }
}

/// The reference itself with its attitude on the principal MRP branch (`|p| ≤ 1`) and no
/// switching term: what a lost vehicle is sent (if its link comes back it does not receive a
/// stale switching term), and what replaces a non-finite GSMC command.
fn bounded(reference: &Reference) -> Command {
    Command {
        position_m: reference.position_m,
        attitude_mrp: mrp_principal(&reference.attitude),
        sliding: Vector6::zeros(),
    }
}

/// A reference standing still at `pose`.
fn at_rest(pose: &StartPose) -> Reference {
    Reference {
        position_m: pose.position_m,
        velocity_mps: Vector3::zeros(),
        acceleration_mps2: Vector3::zeros(),
        attitude: pose.attitude,
        angular_velocity_radps: Vector3::zeros(),
        angular_acceleration_radps2: Vector3::zeros(),
    }
}

fn loss_event(vehicle: VehicleName, reason: LossReason, t_s: f64) -> LossEvent {
    let age_s = match reason {
        LossReason::TelemetryTimeout { age_s, .. } | LossReason::HeartbeatTimeout { age_s, .. } => age_s,
    };
    LossEvent {
        vehicle,
        reason: reason.to_string(),
        age_s,
        detected_at_s: t_s,
        recovered_at_s: None,
        kind: LossKind::Link,
    }
}

#[cfg(test)]
mod tests {
    use formation_physics::attitude::{quaternion_from_mrp, rotation_angle};
    use nalgebra::UnitQuaternion;

    use super::*;

    fn mission() -> Mission {
        Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap()
    }

    fn settings(mission: &Mission) -> StepSettings {
        StepSettings::new(mission)
    }

    /// The paper's law with the mission's gains.
    fn gsmc(mission: &Mission) -> Law {
        Law::Gsmc(mission.guidance.gains)
    }

    /// Vehicle 1 of the paper's mission started at its initial position, turned by
    /// `yaw_rad` about up.
    /// The mission target of `reference` at mission time `t_s`, the clock never paused.
    fn unwarped(reference: &VehicleReference, t_s: f64) -> Target {
        Target::Mission { reference: reference.clone(), warp: Arc::default(), t_s, start_us: None, bounded: true }
    }

    fn reference(mission: &Mission, yaw_rad: f64) -> VehicleReference {
        let starts: Vec<StartPose> = mission
            .vehicles
            .iter()
            .map(|v| StartPose {
                position_m: v.initial_position_m,
                attitude: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad),
            })
            .collect();
        mission.references(&starts).swap_remove(0)
    }

    fn fresh(state: RigidBodyState) -> VehicleFacts {
        VehicleFacts {
            state: Some(state),
            telemetry_age_s: Some(0.002),
            heartbeat_age_s: Some(0.4),
            timing: None,
            gated_in_a_row: 0,
        }
    }

    #[test]
    fn a_lost_vehicle_gets_the_reference_on_the_principal_branch_and_no_switching_term() {
        let m = mission();
        // 270° of yaw: the quaternion has w < 0, an MRP of norm above 1 on its own branch.
        let reference = reference(&m, 1.5 * std::f64::consts::PI);
        let r = reference.at(0.0);
        let state = RigidBodyState::at_rest(r.position_m + Vector3::new(0.3, 0.0, 0.0), r.attitude);
        let stale = VehicleFacts { telemetry_age_s: Some(0.5), ..fresh(state) };
        let (mut vehicle, mut tally) = (VehicleStep::new(1, gsmc(&m)), StepTally::default());

        let (flown, answer) = vehicle.step(&settings(&m), &stale, unwarped(&reference, 0.0), &mut tally);

        assert!(vehicle.is_lost());
        assert_eq!(answer.command.position_m, r.position_m);
        assert!(answer.command.attitude_mrp.norm() <= 1.0, "{}", answer.command.attitude_mrp.norm());
        assert!(rotation_angle(&(quaternion_from_mrp(&answer.command.attitude_mrp).inverse() * r.attitude)) < 1e-9);
        assert_eq!(answer.command.sliding, Vector6::zeros());
        assert_eq!(flown, Some(r));
        assert_eq!(tally.losses.len(), 1);
        let event = &tally.losses[0];
        assert_eq!(
            (event.vehicle.clone(), event.age_s, event.detected_at_s, event.recovered_at_s),
            (1.into(), 0.5, 0.0, None)
        );
        assert!(event.reason.contains("telemetry_timeout_s"), "{}", event.reason);
    }

    #[test]
    fn a_non_finite_command_falls_back_to_the_reference_and_is_counted() {
        let m = mission();
        let pose = StartPose { position_m: Vector3::new(1.0, 2.0, 3.0), attitude: UnitQuaternion::identity() };
        let mut state = RigidBodyState::at_rest(pose.position_m, pose.attitude);
        state.velocity_mps.x = f64::NAN;
        let (mut vehicle, mut tally) = (VehicleStep::new(2, gsmc(&m)), StepTally::default());

        let (flown, answer) = vehicle.step(&settings(&m), &fresh(state), Target::Hold(pose), &mut tally);

        assert_eq!(tally.non_finite_commands, 1);
        assert_eq!(answer.command.position_m, Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(answer.command.attitude_mrp, Vector3::zeros());
        assert_eq!(answer.command.sliding, Vector6::zeros());
        assert_eq!(flown, None);
        assert!(!vehicle.is_lost());
    }

    #[test]
    fn stale_data_before_the_mission_is_no_loss_and_the_hold_is_flown_by_the_gsmc() {
        let m = mission();
        let pose = StartPose { position_m: Vector3::new(-1.0, -1.0, 0.0), attitude: UnitQuaternion::identity() };
        // 0.1 m beside the hold pose, its data 10 s old: nobody is lost before t = 0.
        let state = RigidBodyState::at_rest(pose.position_m + Vector3::new(0.1, 0.0, 0.0), pose.attitude);
        let stale = VehicleFacts { telemetry_age_s: Some(10.0), heartbeat_age_s: None, ..fresh(state) };
        let (mut vehicle, mut tally) = (VehicleStep::new(2, gsmc(&m)), StepTally::default());

        let (_, answer) = vehicle.step(&settings(&m), &stale, Target::Hold(pose), &mut tally);

        assert_eq!(tally, StepTally::default());
        assert_eq!(answer.command, crate::guidance::command(&at_rest(&pose), &state, &m.guidance.gains));
        assert!(answer.command.sliding.norm() > 0.0, "the GSMC acts on the 0.1 m error");
    }

    #[test]
    fn a_recovered_vehicle_gets_its_recovery_time_and_the_gsmc_command_again() {
        let m = mission();
        let reference = reference(&m, 0.0);
        let state = RigidBodyState::at_rest(reference.at(2.0).position_m, reference.at(2.0).attitude);
        let (mut vehicle, mut tally) = (VehicleStep::new(3, gsmc(&m)), StepTally::default());
        let at = |t_s| unwarped(&reference, t_s);
        let settings = settings(&m);

        let silent = VehicleFacts { telemetry_age_s: Some(0.1), heartbeat_age_s: Some(3.5), ..fresh(state) };
        vehicle.step(&settings, &silent, at(2.0), &mut tally);
        assert!(tally.losses[0].reason.contains("heartbeat"), "{}", tally.losses[0].reason);
        // Still lost: no second event.
        vehicle.step(&settings, &silent, at(2.5), &mut tally);
        // Back on its reference at 3.25 s.
        let back = RigidBodyState::at_rest(reference.at(3.25).position_m, reference.at(3.25).attitude);
        let (_, answer) = vehicle.step(&settings, &fresh(back), at(3.25), &mut tally);

        assert!(!vehicle.is_lost());
        assert_eq!(tally.losses.len(), 1);
        assert_eq!(tally.losses[0].detected_at_s, 2.0);
        assert_eq!(tally.losses[0].recovered_at_s, Some(3.25));
        assert_eq!(answer.command, crate::guidance::command(&reference.at(3.25), &back, &m.guidance.gains));
    }

    #[test]
    fn under_hold_all_the_first_loss_ends_the_mission_and_stays_the_one_named() {
        let mut m = mission();
        m.fly.on_vehicle_lost = OnVehicleLost::HoldAll;
        let reference = reference(&m, 0.0);
        let never =
            VehicleFacts { state: None, telemetry_age_s: None, heartbeat_age_s: None, timing: None, gated_in_a_row: 0 };
        let mut tally = StepTally::default();
        let settings = settings(&m);

        let (_, answer) = VehicleStep::new(1, gsmc(&m)).step(&settings, &never, unwarped(&reference, 1.0), &mut tally);
        VehicleStep::new(2, gsmc(&m)).step(&settings, &never, unwarped(&reference, 1.5), &mut tally);

        assert_eq!(tally.losses.len(), 2);
        assert_eq!(tally.hold_all.as_ref().map(|e| (e.vehicle.clone(), e.detected_at_s)), Some((1.into(), 1.0)));
        assert!(tally.hold_all.as_ref().is_some_and(|e| e.age_s == f64::INFINITY));
        // No telemetry at all: the reference itself.
        assert_eq!(answer.command.position_m, reference.at(1.0).position_m);
        assert_eq!(tally.non_finite_commands, 0);
    }

    #[test]
    fn a_vehicle_a_metre_and_a_half_off_is_lost_to_the_safety_bound_and_stays_lost() {
        let m = mission();
        let reference = reference(&m, 0.0);
        let r = reference.at(4.0);
        let off = RigidBodyState::at_rest(r.position_m + Vector3::new(0.0, 1.5, 0.0), r.attitude);
        let (mut vehicle, mut tally) = (VehicleStep::new(1, gsmc(&m)), StepTally::default());
        let settings = settings(&m);
        let at = |t_s| unwarped(&reference, t_s);

        let (_, answer) = vehicle.step(&settings, &fresh(off), at(4.0), &mut tally);

        assert!(vehicle.is_lost());
        let event = tally.hold_all.clone().expect("hold-all ends the mission");
        assert!(event.is_safety() && event.reason.starts_with("1.500 m from its reference"), "{}", event.reason);
        assert_eq!(answer.command.sliding, Vector6::zeros(), "the bounded fallback");
        // Back on its reference, fresh data: still lost (a safety loss does not recover).
        let on = RigidBodyState::at_rest(reference.at(4.5).position_m, reference.at(4.5).attitude);
        vehicle.step(&settings, &fresh(on), at(4.5), &mut tally);
        assert!(vehicle.is_lost());
        assert_eq!((tally.losses.len(), tally.losses[0].recovered_at_s), (1, None));
    }

    /// A PX4 route of the mission's mass and position gains, 0.05 / 0.05 / 0.04 normalised
    /// units per newton along body FRD x / y / z.
    fn px4_route(m: &Mission) -> Route {
        use super::super::route::{Px4Hover, Px4Normalisation, Px4Route};
        let normalisation =
            Px4Normalisation { thrust_per_n: Vector3::new(0.05, 0.05, 0.04), torque_per_nm: Vector3::repeat(1.0) };
        let level = UnitQuaternion::identity();
        let mass_kg = m.airframe.mass_kg;
        let hover = Px4Hover::new(mass_kg, &normalisation.thrust_per_n, &level, &level);
        Route::Px4(Px4Route { mass_kg, k1: m.pd_gains.k1, k2: m.pd_gains.k2, normalisation, hover })
    }

    /// The pair carries the law's own `(r̄, p̄)`; the PX4 route the reference's attitude and the
    /// thrust of the position PD, and nothing from the first tick its vehicle is lost by its
    /// link, even once the link is back.
    #[test]
    fn each_route_carries_the_answer_as_its_message_and_px4_is_released_once_link_lost() {
        let m = mission();
        let reference = reference(&m, 0.0);
        let r = reference.at(2.0);
        let off = RigidBodyState::at_rest(r.position_m + Vector3::new(0.05, 0.0, 0.0), r.attitude);
        let at = |t_s| unwarped(&reference, t_s);
        let (settings, mut tally) = (settings(&m), StepTally::default());

        let (_, pair) = VehicleStep::new(1, gsmc(&m)).step(&settings, &fresh(off), at(2.0), &mut tally);
        let Outgoing::Pair { position_m, attitude } = pair.outgoing else { panic!("{:?}", pair.outgoing) };
        assert_eq!(position_m, pair.command.position_m);
        assert_eq!(attitude, quaternion_from_mrp(&pair.command.attitude_mrp));

        let mut px4 = VehicleStep::new(2, gsmc(&m));
        let route = px4_route(&m);
        px4.set_route(route.clone());
        let (_, answer) = px4.step(&settings, &fresh(off), at(2.0), &mut tally);
        assert_eq!(answer.command, pair.command, "the same law's command, for the trace");
        let Route::Px4(px4_route) = &route else { unreachable!() };
        assert_eq!(answer.outgoing, Outgoing::Px4(px4_route.setpoint(&pair.command.position_m, &off, &r.attitude)));
        let Outgoing::Px4(setpoint) = answer.outgoing else { unreachable!() };
        // It lifts (body FRD z negative), within the clamp.
        assert!(setpoint.thrust_body[2] < -0.1 && !setpoint.clamped, "{:?}", setpoint.thrust_body);

        let silent = VehicleFacts { telemetry_age_s: Some(0.5), ..fresh(off) };
        let (_, lost) = px4.step(&settings, &silent, at(2.5), &mut tally);
        assert!(px4.is_link_lost() && lost.outgoing == Outgoing::Nothing);
        let r3 = reference.at(3.0);
        let on = RigidBodyState::at_rest(r3.position_m, r3.attitude);
        let (_, back) = px4.step(&settings, &fresh(on), at(3.0), &mut tally);
        assert!(!px4.is_lost(), "{:?}", tally.losses);
        assert_eq!(back.outgoing, Outgoing::Nothing, "released for the rest of the flight");
    }

    /// A spoofing alarm is one event: under hold-all it ends the mission whatever
    /// `on_vehicle_lost` says; under warn the vehicle flies on, the event recorded.
    #[test]
    fn a_spoofing_alarm_is_recorded_once_and_ends_the_mission_only_under_hold_all() {
        let mut m = mission();
        m.fly.on_vehicle_lost = OnVehicleLost::Continue;
        let reference = reference(&m, 0.0);
        let r = reference.at(4.0);
        let on = RigidBodyState::at_rest(r.position_m, r.attitude);
        let at = unwarped(&reference, 4.0);
        for (policy, ends) in [(OnSpoofing::HoldAll, true), (OnSpoofing::Warn, false)] {
            m.safety.on_spoofing = policy;
            let settings = settings(&m);
            let (mut vehicle, mut tally) = (VehicleStep::new(2, gsmc(&m)), StepTally::default());
            vehicle.spoofed("a second stream".to_owned(), 4.0, &settings, &mut tally);
            vehicle.spoofed("again".to_owned(), 4.5, &settings, &mut tally);
            let (_, answer) = vehicle.step(&settings, &fresh(on), at.clone(), &mut tally);
            assert!(vehicle.is_spoofed() && !vehicle.is_lost(), "{policy}");
            assert_eq!(tally.losses.len(), 1, "{policy}");
            let event = &tally.losses[0];
            assert!(event.is_spoofing() && event.reason == "a second stream" && event.detected_at_s == 4.0);
            assert_eq!(tally.hold_all.is_some(), ends, "{policy}");
            assert_eq!(
                answer.command,
                crate::guidance::command(&r, &on, &m.guidance.gains),
                "{policy}: the law flies it"
            );
        }
    }
}
