//! The flight's dispatcher: the one place the operator's commands ([`super::operator`]) are
//! decided, whatever sent them. Pause and resume ramp the mission clock (the loop starts the
//! ramp at its next tick, docs/MATH.md section 4.2; a shard's at an instant every shard
//! agrees, [`across`]); land and hold end the mission, which the
//! lifecycle carries out (`flight::mission`); status changes nothing. Every request and its
//! answer is logged, sent to the ground stations and kept for `outcome.json`.

use std::sync::Arc;

use mavlink::dialects::common::MavSeverity;
use nalgebra::Vector3;
use tokio::sync::mpsc;

use super::control::LoopStatus;
use super::failsafe::{BatterySample, FailsafeMonitor, VehicleSample};
use super::flight::{Flight, Step};
use super::operation::{CommandRecord, Dispatch, EndRequest};
use super::operator::{CommandSource, OperatorCommand, OperatorReply, OperatorRequest, Verdict};
use crate::mission::VehicleName;
use crate::shaper::home::ReturnPlan;
use crate::shaper::warp::{shortest_ramp_s, MAX_RAMP_S};
use crate::shaper::{poses_at, replan_references, StartPose};
use crate::sync::lock;

mod across;

pub(crate) use across::serve_shards;

/// When a ramp of the mission clock the dispatcher asks for starts.
#[derive(Debug, Clone, Copy, PartialEq)]
enum RampStart {
    /// At the loop's next tick, as short as the references there allow ([`ramp_for`]).
    NextTick,
    /// At flight time `start_s`, over the full ramp `ramp_s`: a command across shards, which
    /// every shard applies at the same flight time with the same ramp.
    At {
        /// s since mission t = 0.
        start_s: f64,
        /// s, the formation's ([`crate::daemon::shard::ShardGate::ramp_s`]).
        ramp_s: f64,
    },
}

impl Dispatch {
    /// Decides `command` from `source` in `flight`'s state now, carries it out, logs it and
    /// tells the ground stations.
    pub(crate) fn decide(&self, flight: &Flight, command: OperatorCommand, source: CommandSource) -> OperatorReply {
        self.decide_because(flight, command, source, None)
    }

    /// [`Dispatch::decide`] with the failsafe's `reason`, kept with the ending.
    pub(crate) fn decide_because(
        &self,
        flight: &Flight,
        command: OperatorCommand,
        source: CommandSource,
        reason: Option<String>,
    ) -> OperatorReply {
        self.decide_from(flight, command, source, reason, RampStart::NextTick)
    }

    /// [`Dispatch::decide_because`] with the ramp's start.
    fn decide_from(
        &self,
        flight: &Flight,
        command: OperatorCommand,
        source: CommandSource,
        reason: Option<String>,
        start: RampStart,
    ) -> OperatorReply {
        let status = flight.control.status();
        let reply = self.answer(flight, &status, (command, source, reason), start);
        let applies_at_s = match start {
            RampStart::At { start_s, .. } => Some(start_s),
            RampStart::NextTick => None,
        };
        self.record(flight, &status, (command, source), &reply, applies_at_s);
        reply
    }

    /// Logs `reply` to `command` from `source`, tells the ground stations, and keeps it for
    /// `outcome.json` (a status is neither logged nor kept).
    fn record(
        &self,
        flight: &Flight,
        status: &LoopStatus,
        (command, source): (OperatorCommand, CommandSource),
        reply: &OperatorReply,
        applies_at_s: Option<f64>,
    ) {
        let record = CommandRecord {
            t_s: status.mission_t_s,
            tau_s: status.clock.map(|c| c.tau_s),
            source: source.to_string(),
            command: command.word(),
            verdict: reply.verdict.word(),
            text: reply.text.clone(),
            applies_at_s,
        };
        // A status changes nothing and may be asked many times a second: not recorded.
        if command == OperatorCommand::Status {
            return;
        }
        tracing::warn!(source = %record.source, command = %record.command, "operator: {}", reply.line());
        let severity = match reply.verdict {
            Verdict::Accepted => MavSeverity::MAV_SEVERITY_NOTICE,
            _ => MavSeverity::MAV_SEVERITY_WARNING,
        };
        flight.announce(severity, format!("{} from {}: {}", record.command, record.source, reply.line()));
        lock(&self.log).push(record);
    }

    fn answer(
        &self,
        flight: &Flight,
        status: &LoopStatus,
        (command, source, reason): (OperatorCommand, CommandSource, Option<String>),
        start: RampStart,
    ) -> OperatorReply {
        if command == OperatorCommand::Status {
            return OperatorReply::new(Verdict::Accepted, describe(flight, status, self.ending.borrow().as_ref()));
        }
        let t_s = match self.flying(flight, status) {
            Ok(t_s) => t_s,
            Err(refused) => return refused,
        };
        if let Some(refused) = flight.options.shard.as_ref().and_then(|_| across::refused(command)) {
            return refused;
        }
        match command {
            OperatorCommand::Pause | OperatorCommand::Resume => self.ramp_clock(flight, status, command, t_s, start),
            OperatorCommand::Land => self.land(flight, status, (source, t_s, reason)),
            OperatorCommand::Hold => {
                self.ending.send_replace(Some(EndRequest { command, source, at_s: t_s, reason }));
                OperatorReply::new(Verdict::Accepted, "every vehicle to HOLD; the mission ends")
            }
            OperatorCommand::Return => self.fly_home(flight, status, (source, t_s, reason)),
            OperatorCommand::Next => match status.leg.map(|k| k + 1).filter(|k| *k < flight.mission.legs.len()) {
                Some(next) => self.skip(flight, status, t_s, next),
                None => OperatorReply::new(Verdict::Denied, "this is the mission's last leg: there is no next one"),
            },
            OperatorCommand::GoToLeg(leg) if leg >= flight.mission.legs.len() => OperatorReply::new(
                Verdict::Denied,
                format!("leg {leg}: the mission's legs are 0 to {}", flight.mission.legs.len() - 1),
            ),
            OperatorCommand::GoToLeg(leg) => self.skip(flight, status, t_s, leg),
            OperatorCommand::Status => unreachable!("answered above"),
        }
    }

    /// The flight time now when the mission is being flown and no ending is asked for; the
    /// refusal otherwise (a command other than status is answered only then).
    fn flying(&self, flight: &Flight, status: &LoopStatus) -> Result<f64, OperatorReply> {
        if let Some(ending) = self.ending.borrow().as_ref() {
            let text = format!("the mission is ending: {} asked by {}", ending.command.word(), ending.source);
            return Err(OperatorReply::new(Verdict::TemporarilyRejected, text));
        }
        let step = flight.step();
        match (step == Step::Mission, status.mission_t_s) {
            (true, Some(t_s)) => Ok(t_s),
            _ => {
                let when = match (step, flight.armed()) {
                    (Step::Mission, _) => "is starting: ask again",
                    (_, true) => "is no longer flown",
                    (_, false) => "has not started",
                };
                Err(OperatorReply::new(
                    Verdict::TemporarilyRejected,
                    format!("the mission {when} (step: {}); only status is answered", step.name()),
                ))
            }
        }
    }

    /// Pause (rate 0) and resume (rate 1) from flight time `t_s`, or from the agreed instant
    /// of a command across shards, which is carried out even when the clock already heads
    /// there: the loop applies every shard's ramps in the order of their instants, so that two
    /// operators' commands leave every shard with the same clock.
    fn ramp_clock(
        &self,
        flight: &Flight,
        status: &LoopStatus,
        command: OperatorCommand,
        t_s: f64,
        start: RampStart,
    ) -> OperatorReply {
        let (rate, word) = match command {
            OperatorCommand::Pause => (0.0, "pausing: the mission clock's rate 1 → 0"),
            _ => (1.0, "resuming: the mission clock's rate 0 → 1"),
        };
        let (ramp_s, from) = match start {
            RampStart::NextTick if status.warp.final_rate() == rate => {
                let already =
                    if rate == 0.0 { "already paused (or pausing)" } else { "not paused: the mission flies on" };
                return OperatorReply::new(Verdict::Accepted, already);
            }
            RampStart::NextTick => {
                let ramp_s = ramp_for(flight, status, t_s, rate);
                flight.control.request_clock_rate(rate, ramp_s);
                // A resume's instant is the pause's end, whenever asked: not said.
                (ramp_s, if rate == 0.0 { format!(" from t = {t_s:.3} s") } else { String::new() })
            }
            RampStart::At { start_s, ramp_s } => {
                flight.control.request_clock_rate_at(rate, ramp_s, start_s);
                (ramp_s, format!(" from t = {start_s:.3} s in every shard"))
            }
        };
        OperatorReply::new(Verdict::Accepted, format!("{word} over {ramp_s:.2} s{from}"))
    }

    /// Return: the formation stops, flies back to its start poses and lands there; refused
    /// when that way back (from where the pause will stop the reference) brings two vehicles
    /// within the minimum separation.
    fn fly_home(
        &self,
        flight: &Flight,
        status: &LoopStatus,
        (source, t_s, reason): (CommandSource, f64, Option<String>),
    ) -> OperatorReply {
        let (Some(stop), Some(home)) = (Stop::ahead(flight, status, t_s), status.home.as_deref()) else {
            return OperatorReply::new(Verdict::TemporarilyRejected, "the mission's references are not planned yet");
        };
        let Stop { ramp_s, tau_s: tau_stop_s, poses: from } = stop;
        let ids = flight.mission.vehicle_labels();
        let min_m = flight.mission.safety.min_separation_m;
        let plan = ReturnPlan::certified(&from, home, &flight.figures.return_limits, &ids, min_m);
        if let Some(c) = plan.closest(&ids).filter(|c| c.distance_m.is_nan() || c.distance_m < min_m) {
            let text = format!(
                "on the way back from mission time {tau_stop_s:.3} s vehicles {} and {} would come within {:.3} m \
                 ({:.3} s into it), below safety.min_separation_m = {min_m} m: land or hold instead",
                c.pair.0, c.pair.1, c.distance_m, c.t_s
            );
            return OperatorReply::new(Verdict::Denied, text);
        }
        flight.control.request_clock_rate(0.0, ramp_s);
        let ending = EndRequest { command: OperatorCommand::Return, source, at_s: t_s, reason };
        self.ending.send_replace(Some(ending));
        let way = if plan.legs.len() > 1 { "in layers (each to its own altitude, across, down)" } else { "straight" };
        let text = format!(
            "returning: the formation stops over {ramp_s:.2} s, flies {:.1} s back to its start poses {way}, then lands",
            plan.duration_s
        );
        OperatorReply::new(Verdict::Accepted, text)
    }

    /// Next and leg k: the formation stops, then leg `leg` and the ones after it are flown from
    /// where it stopped ([`replan_references`]); refused when that plan, from where the pause
    /// will stop the reference, brings two vehicles within the minimum separation.
    fn skip(&self, flight: &Flight, status: &LoopStatus, t_s: f64, leg: usize) -> OperatorReply {
        let Some(Stop { ramp_s, poses: stops, .. }) = Stop::ahead(flight, status, t_s) else {
            return OperatorReply::new(Verdict::TemporarilyRejected, "the mission's references are not planned yet");
        };
        let legs = &flight.mission.legs;
        let replanned = replan_references(&legs[leg..], leg.checked_sub(1).map(|k| &legs[k]), &stops);
        // Its separation and `[limits]`, as check and fly certify the mission's own legs.
        if let Err(refusals) = crate::check::certify_from(&flight.mission, &replanned, leg) {
            let text = format!("leg {leg} flown from where the formation stops: {refusals}");
            return OperatorReply::new(Verdict::Denied, text);
        }
        flight.control.request_clock_rate(0.0, ramp_s);
        flight.control.request_skip(leg);
        let text = format!(
            "leg {leg}: the formation stops over {ramp_s:.2} s, then flies leg {leg} from there (mission time from {:.3} s)",
            legs[leg].start_s
        );
        OperatorReply::new(Verdict::Accepted, text)
    }

    /// Land: the formation stops and then lands where it is; where two vehicles are closer
    /// side by side than the minimum separation (descending together at one speed, a pair
    /// ends as far apart as its horizontal distance, never closer before), it moves aside
    /// first: the way back to the start poses, certified as `return` is, and lands there;
    /// refused when that is not certified either.
    fn land(
        &self,
        flight: &Flight,
        status: &LoopStatus,
        (source, t_s, reason): (CommandSource, f64, Option<String>),
    ) -> OperatorReply {
        let positions: Vec<(VehicleName, Option<Vector3<f64>>)> = flight
            .links
            .iter()
            .map(|l| (l.vehicle_label(), l.telemetry().map(|t| t.sample.state.position_m)))
            .collect();
        if let Some(problem) = landing_problem(&positions, flight.mission.safety.min_separation_m) {
            let aside = self.fly_home(flight, status, (source, t_s, reason));
            let text = match aside.verdict {
                Verdict::Accepted => format!("landing: {problem}: the formation moves aside first, {}", aside.text),
                _ => format!("{problem}, and it cannot move aside: {}", aside.text),
            };
            return OperatorReply::new(aside.verdict, text);
        }
        let ramp_s = ramp_for(flight, status, t_s, 0.0);
        flight.control.request_clock_rate(0.0, ramp_s);
        let ending = EndRequest { command: OperatorCommand::Land, source, at_s: t_s, reason };
        self.ending.send_replace(Some(ending));
        OperatorReply::new(
            Verdict::Accepted,
            format!("landing: the formation stops over {ramp_s:.2} s, then every vehicle lands"),
        )
    }
}

/// Where a pause asked at flight time `t_s` will stop the formation: its ramp ([`ramp_for`]),
/// the mission time the clock stops at, and every vehicle's reference pose there.
struct Stop {
    ramp_s: f64,
    tau_s: f64,
    poses: Vec<StartPose>,
}

impl Stop {
    /// `None` before the loop has published the mission's references.
    fn ahead(flight: &Flight, status: &LoopStatus, t_s: f64) -> Option<Stop> {
        let references = status.references.as_ref()?;
        let ramp_s = ramp_for(flight, status, t_s, 0.0);
        let mut warp = (*status.warp).clone();
        warp.ramp_to(t_s, 0.0, ramp_s);
        let tau_s = warp.at(warp.settled_s()).tau_s;
        Some(Stop { ramp_s, tau_s, poses: poses_at(references, tau_s) })
    }
}

/// The loop starts a ramp at its next tick, up to a status period after the instant the ramp
/// is found for: the ramp is this much longer than the shortest that keeps the bounds there.
const RAMP_MARGIN: f64 = 1.05;

/// The full ramp taking the mission clock to `rate` from about `t_s`: the shortest that keeps
/// every vehicle's warped reference within the mission's ramp bounds where it falls
/// ([`shortest_ramp_s`]), with [`RAMP_MARGIN`]; before the references are known, the bound
/// from the mission's peaks.
fn ramp_for(flight: &Flight, status: &LoopStatus, t_s: f64, rate: f64) -> f64 {
    status.references.as_ref().map_or(flight.figures.pause_ramp_s, |references| {
        let bounds = &flight.figures.ramp_bounds;
        (RAMP_MARGIN * shortest_ramp_s(references, &status.warp, t_s, rate, bounds)).min(MAX_RAMP_S)
    })
}

/// Why landing every vehicle at once from `positions` (name, measured position) would bring
/// two within `min_separation_m`: the closest pair side by side, if it is closer than that; a
/// vehicle without telemetry cannot be certified either.
pub(crate) fn landing_problem<N: std::fmt::Display>(
    positions: &[(N, Option<Vector3<f64>>)],
    min_separation_m: f64,
) -> Option<String> {
    if let Some((id, _)) = positions.iter().find(|(_, p)| p.is_none()) {
        return Some(format!("vehicle {id} has sent no position, so its landing cannot be certified"));
    }
    let mut closest: Option<(f64, &N, &N)> = None;
    for (i, (a, pa)) in positions.iter().enumerate() {
        for (b, pb) in &positions[i + 1..] {
            let (Some(pa), Some(pb)) = (pa, pb) else { continue };
            let side_m = (pa.xy() - pb.xy()).norm();
            if closest.is_none_or(|(d, ..)| side_m < d) {
                closest = Some((side_m, a, b));
            }
        }
    }
    let (side_m, a, b) = closest.filter(|(d, ..)| d.is_nan() || *d < min_separation_m)?;
    Some(format!(
        "vehicles {a} and {b} are {side_m:.3} m apart side by side, below safety.min_separation_m = {min_separation_m} m: \
         landing together would bring them that close"
    ))
}

/// The status line `status` answers with.
fn describe(flight: &Flight, status: &LoopStatus, ending: Option<&EndRequest>) -> String {
    let mut out = format!("step {}", flight.step().name());
    if let (Some(t_s), Some(clock)) = (status.mission_t_s, status.clock) {
        let state = if status.paused {
            "paused"
        } else if clock.rho < 1.0 || status.warp.final_rate() < 1.0 {
            "ramping"
        } else {
            "flying"
        };
        out += &format!(", t = {t_s:.3} s, mission time {:.3} s, clock rate {:.3} ({state})", clock.tau_s, clock.rho);
    }
    if let Some(leg) = status.leg {
        out += &format!(", leg {leg} of 0–{}", flight.mission.legs.len() - 1);
    }
    if let Some(ending) = ending {
        out += &format!(", ending: {} by {}", ending.command.word(), ending.source);
    }
    out
}

/// How often the failsafes look at the vehicles, wall clock (a lockstep flight's mission time
/// runs faster: the monitor's own hold times are in mission time).
const FAILSAFE_PERIOD: std::time::Duration = std::time::Duration::from_millis(20);

/// The flight's failsafes ([`FailsafeMonitor`]) while the mission runs: each vehicle's battery
/// and measured position at every [`FAILSAFE_PERIOD`]; a trigger asks its action of the
/// dispatcher (source: a failsafe, reason: its message), and an action the dispatcher refuses
/// (a way back or a landing it cannot certify) falls back to every vehicle to HOLD.
pub(crate) async fn watch_failsafes(flight: Arc<Flight>, dispatch: Arc<Dispatch>) {
    let mut monitor = FailsafeMonitor::new(&flight.mission);
    if monitor.is_idle() {
        return;
    }
    let mut tick = tokio::time::interval(FAILSAFE_PERIOD);
    loop {
        tick.tick().await;
        let status = flight.control.status();
        let (Step::Mission, Some(t_s)) = (flight.step(), status.mission_t_s) else { continue };
        let samples: Vec<VehicleSample> = flight
            .links
            .iter()
            .map(|link| VehicleSample {
                id: link.vehicle_id(),
                battery: link.battery().as_ref().map(BatterySample::from),
                position_m: link.telemetry().map(|t| t.sample.state.position_m),
            })
            .collect();
        let Some(trigger) = monitor.check(t_s, &samples) else { continue };
        tracing::error!(vehicle = trigger.vehicle, "failsafe: {}", trigger.message);
        let asked = trigger.action.command();
        let reply = dispatch.decide_because(&flight, asked, CommandSource::Failsafe, Some(trigger.message.clone()));
        if reply.verdict == Verdict::Denied && asked != OperatorCommand::Hold {
            dispatch.decide_because(&flight, OperatorCommand::Hold, CommandSource::Failsafe, Some(trigger.message));
        }
    }
}

/// Answers every request on `requests` until the flight drops its port (the channel closes).
pub(crate) async fn serve(flight: Arc<Flight>, dispatch: Arc<Dispatch>, mut requests: mpsc::Receiver<OperatorRequest>) {
    while let Some(request) = requests.recv().await {
        let reply = match &flight.options.shard {
            Some(gate) if across::is_formation_wide(request.command) => {
                dispatch.decide_across(&flight, gate.as_ref(), request.command, request.source).await
            }
            _ => dispatch.decide(&flight, request.command, request.source),
        };
        // A source that gave up waiting is nothing to worry about.
        let _ = request.reply.send(reply);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_landing_is_certified_by_the_horizontal_distances() {
        let at = |x: f64, y: f64, z: f64| Some(Vector3::new(x, y, z));
        let line = [(1, at(0.0, 0.0, 5.0)), (2, at(2.0, 0.0, 5.0)), (3, at(4.0, 0.0, 6.0))];
        assert_eq!(landing_problem(&line, 1.0), None);
        // Stacked: 3 m apart, but 0.3 m side by side.
        let stacked = [(1, at(0.0, 0.0, 5.0)), (2, at(0.3, 0.0, 8.0))];
        let refused = landing_problem(&stacked, 1.0).unwrap();
        assert!(refused.starts_with("vehicles 1 and 2 are 0.300 m apart side by side"), "{refused}");
        let unknown = landing_problem(&[(1, at(0.0, 0.0, 5.0)), (4, None)], 1.0).unwrap();
        assert_eq!(unknown, "vehicle 4 has sent no position, so its landing cannot be certified");
        let nan = [(1, at(f64::NAN, 0.0, 5.0)), (2, at(3.0, 0.0, 5.0))];
        assert!(landing_problem(&nan, 1.0).is_some(), "a NaN position is no certificate");
    }
}
