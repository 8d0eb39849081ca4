//! The offline closed loop of the paper's section 4: shaper + guidance (the paper's GSMC, the
//! discrete-time GSMC, or the PD-only baseline) + the vehicle model of `formation-sitl`,
//! stepped at the mission's `dt` with no network. The paper's loop computes the command from
//! the exact state at every step; with a [`LinkModel`] (and always for `discrete-gsmc`) the
//! loop runs over a modelled MAVLink link instead (`link.rs`). In a [`World`] other than the
//! exact one (`--world`), each vehicle is its true plant and the law reads its sensors'
//! estimate instead (`truth.rs`); the metrics are of what the law read, with the true shape
//! error beside them. Writes the trace as it goes and returns the summary, so memory stays
//! flat however long the run.

pub(crate) mod link;
mod truth;

use formation_physics::disturbance::Disturbance;
use formation_physics::plant::Integrator;
use formation_physics::plant::RigidBodyState;
use formation_physics::rotor::Saturation;
use formation_physics::vehicle::{ActuatorModel, ModelError, StepReport, VehicleModel, VehicleState};
use formation_physics::world::World;
use nalgebra::Vector3;

use crate::guidance::law::{Law, Predictor};
use crate::guidance::{Command, GuidanceGains, GuidanceMode, Switching};
use crate::metrics::{MetricsAccumulator, RunMetrics};
use crate::mission::Mission;
use crate::record::{TraceRow, TraceSink};
use crate::shaper::{expected_starts, Reference, VehicleReference};
use crate::summary::{Settings, Summary};
use link::LinkedVehicle;
pub use link::{LinkModel, LinkModelError};
use truth::TrueVehicle;

/// Settings of one offline run; [`SimulationOptions::from_mission`] gives the mission's.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationOptions {
    /// The law around the PD ([`SimulationOptions::from_mission`]: the mission's `guidance.law`,
    /// else `gsmc`).
    pub guidance: GuidanceMode,
    /// `ideal` or `rotors`; with `rotors` the summary records how often a rotor saturated.
    pub actuators: ActuatorModel,
    /// Switching function of the GSMC (unused by `pd-only`).
    pub switching: Switching,
    /// Length of the run, s; the loop takes `round(duration_s / dt_s)` steps.
    pub duration_s: f64,
    /// Physics and guidance step, s.
    pub dt_s: f64,
    /// Plant integrator (`euler` or `rk4`).
    pub integrator: Integrator,
    /// Disturbance (the mission's, or none).
    pub disturbance: Disturbance,
    /// The link the commands cross (`None`: the paper's loop, the command computed from the
    /// exact state at every step; `discrete-gsmc` then flies a perfect link at `1/dt_s`).
    pub link: Option<LinkModel>,
    /// What the vehicles really are and fly in ([`World::exact`]: the mission's model, exact
    /// state, still air, today's loop bit for bit).
    pub world: World,
    /// The world file as given on the command line, for the summary (`None`: no world file).
    pub world_name: Option<String>,
}

impl SimulationOptions {
    /// The mission's own settings.
    pub fn from_mission(mission: &Mission) -> Self {
        Self {
            guidance: mission.guidance.law.unwrap_or(GuidanceMode::Gsmc),
            actuators: mission.simulation.actuators,
            switching: mission.guidance.gains.switching,
            duration_s: mission.simulation.duration_s,
            dt_s: mission.simulation.dt_s,
            integrator: mission.simulation.integrator,
            disturbance: mission.disturbance.clone(),
            link: None,
            world: World::exact(),
            world_name: None,
        }
    }

    /// Refuses a `duration_s` that is not a number of seconds above 0 of at most 1e8 steps
    /// (the mission's own bound on `simulation.duration_s`).
    pub fn check_duration(&self) -> Result<(), SimulateError> {
        let d = self.duration_s;
        if !(d.is_finite() && d > 0.0 && d / self.dt_s <= 1e8) {
            return Err(SimulateError::Duration(d));
        }
        Ok(())
    }

    /// The link the run flies over, if it flies over one.
    pub(crate) fn effective_link(&self) -> Option<LinkModel> {
        match (self.link, self.guidance) {
            (Some(link), _) => Some(link),
            (None, GuidanceMode::DiscreteGsmc) => Some(LinkModel::perfect(1.0 / self.dt_s)),
            (None, _) => None,
        }
    }
}

/// Why a simulation could not run or finish.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// The vehicle model is invalid.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A link setting is out of range.
    #[error(transparent)]
    Link(#[from] LinkModelError),
    /// The duration is not a number of seconds above 0, or more than 1e8 steps.
    #[error("--duration {0}: expected a number of seconds > 0 and at most 1e8 steps")]
    Duration(f64),
    /// Writing the trace failed.
    #[error("writing the trace")]
    Trace(#[from] std::io::Error),
    /// The loop diverged: the state is not finite, or a vehicle is farther from its reference
    /// or spins faster than any flight of the mission could (`DIVERGED_POSITION_M`,
    /// `DIVERGED_RATE_RADPS`).
    #[error("vehicle {vehicle} diverged at t = {t_s:.3} s ({what}); what was simulated so far is in the trace")]
    Diverged {
        /// Mission id of the vehicle.
        vehicle: u8,
        /// Start of the step whose result diverged, s.
        t_s: f64,
        /// What diverged, with the value and the bound.
        what: String,
    },
}

/// One vehicle of the closed loop: its reference, model and state.
#[derive(Debug, Clone)]
pub struct ClosedLoopVehicle {
    /// Mission id.
    pub id: u8,
    /// Index in the mission (the disturbance's `i - 1`).
    pub(crate) index: usize,
    /// Its reference, from the expected start pose.
    pub reference: VehicleReference,
    /// Rigid body and rotors at the current step's time.
    pub state: VehicleState,
}

/// What one closed-loop step computed for one vehicle.
#[derive(Debug, Clone, Copy)]
pub struct VehicleStep {
    /// What the law read of the state at the start of the step (the true state in an exact
    /// world).
    pub(crate) seen: RigidBodyState,
    /// The reference at the start of the step.
    pub(crate) reference: Reference,
    /// What the outer loop commanded the PD, with the sliding variable at the step's start.
    pub(crate) command: Command,
    /// What the actuators did.
    pub(crate) report: StepReport,
}

/// One closed-loop step of one vehicle at `t_s`: shaper, guidance (`law`, answering the
/// exact state with no sample timing: `discrete-gsmc` needs a link to predict over, and
/// `simulate::run` flies it over one), PD, actuators, plant. The state passed in is the one at
/// `t_s`; on return it is the one at `t_s + dt_s`.
pub fn step_vehicle(
    vehicle: &mut ClosedLoopVehicle,
    model: &VehicleModel,
    law: &mut Law,
    disturbance: &Disturbance,
    t_s: f64,
    dt_s: f64,
) -> VehicleStep {
    let mut exact = TrueVehicle::exact(vehicle.index);
    step_in_world(vehicle, &mut exact, model, law, disturbance, t_s, dt_s)
}

/// [`step_vehicle`] in a world: the law reads what `truth`'s sensors make of the state and
/// its command acts on `truth`'s plant.
fn step_in_world(
    vehicle: &mut ClosedLoopVehicle,
    truth: &mut TrueVehicle,
    model: &VehicleModel,
    law: &mut Law,
    disturbance: &Disturbance,
    t_s: f64,
    dt_s: f64,
) -> VehicleStep {
    let seen = truth.sense(&vehicle.state.body);
    let reference = vehicle.reference.at(t_s);
    let reference_at = |t_us: u64| vehicle.reference.at(t_us as f64 * 1e-6);
    let command = law.command(&reference, &seen, None, reference_at);
    let setpoint = (&command.position_m, &command.attitude_mrp);
    let report = truth.step(model, &mut vehicle.state, setpoint, disturbance, t_s, dt_s);
    VehicleStep { seen, reference, command, report }
}

/// Builds the model of a mission's vehicles for the given settings.
pub fn vehicle_model(mission: &Mission, options: &SimulationOptions) -> Result<VehicleModel, ModelError> {
    VehicleModel::new(mission.airframe.clone(), mission.pd_gains, options.actuators, options.integrator)
}

/// The vehicles of a mission at their expected start poses, rotors at hover.
pub fn initial_vehicles(mission: &Mission, model: &VehicleModel) -> Vec<ClosedLoopVehicle> {
    let starts = expected_starts(&mission.vehicles);
    let references = mission.references(&starts);
    mission
        .vehicles
        .iter()
        .zip(references)
        .enumerate()
        .map(|(index, (spec, reference))| ClosedLoopVehicle {
            id: spec.id,
            index,
            state: model.initial_state(spec.initial_position_m, spec.initial_attitude),
            reference,
        })
        .collect()
}

/// Runs the closed loop; rows go to `trace` when given (flushed, not closed: the caller
/// closes it on every path). Returns the summary even when the trace is not written.
pub fn run(
    mission: &Mission,
    options: &SimulationOptions,
    trace: Option<&mut impl TraceSink>,
) -> Result<Summary, SimulateError> {
    options.check_duration()?;
    let model = vehicle_model(mission, options)?;
    let gains = GuidanceGains { switching: options.switching, ..mission.guidance.gains };
    let mut vehicles = initial_vehicles(mission, &model);
    let truths = vehicles
        .iter()
        .map(|v| TrueVehicle::new(&options.world, v.id, v.index, &model, options.dt_s))
        .collect::<Result<Vec<_>, _>>()?;
    for (vehicle, truth) in vehicles.iter_mut().zip(&truths) {
        truth.start(&mut vehicle.state);
    }
    let mut record = RunRecord::new(mission, options, trace);
    match options.effective_link() {
        None => {
            let law = Law::from_mission(mission, options.guidance, gains, options.dt_s, None);
            run_exact(&vehicles, truths, &model, &law, options, &mut record)?
        }
        Some(link) => {
            link.validate(options.dt_s)?;
            let period_s = link.period_us() as f64 * 1e-6;
            let predictor = Predictor { model: &model, dt_s: options.dt_s };
            let law = Law::from_mission(mission, options.guidance, gains, period_s, Some(predictor));
            run_linked(&vehicles, truths, &model, &law, options, &link, &mut record)?;
        }
    }
    record.finish(mission, options)
}

/// The paper's loop: at every step each vehicle's copy of `law` computes its command from the
/// state its sensors give (in an exact world, the exact state).
fn run_exact<T: TraceSink>(
    initial: &[ClosedLoopVehicle],
    mut truths: Vec<TrueVehicle>,
    model: &VehicleModel,
    law: &Law,
    options: &SimulationOptions,
    record: &mut RunRecord<'_, T>,
) -> Result<(), SimulateError> {
    let mut vehicles = initial.to_vec();
    let mut laws = vec![law.clone(); vehicles.len()];
    for k in 0..record.steps {
        let t_s = k as f64 * options.dt_s;
        for (slot, ((vehicle, law), truth)) in vehicles.iter_mut().zip(&mut laws).zip(&mut truths).enumerate() {
            let before = vehicle.state.body;
            let step = step_in_world(vehicle, truth, model, law, &options.disturbance, t_s, options.dt_s);
            record.vehicle(slot, vehicle.id, t_s, &before, &vehicle.state, &step)?;
        }
        record.formation(t_s);
    }
    record.finals = vehicles.iter().map(|v| v.state.body.position_m).collect();
    Ok(())
}

/// The loop over a modelled link ([`link`]): samples every period, delays, losses, float32
/// rounding, and each vehicle's copy of `law` flown from the first step after its command
/// arrives. The samples carry what each vehicle's sensors give.
fn run_linked<T: TraceSink>(
    initial: &[ClosedLoopVehicle],
    mut truths: Vec<TrueVehicle>,
    model: &VehicleModel,
    law: &Law,
    options: &SimulationOptions,
    link: &LinkModel,
    record: &mut RunRecord<'_, T>,
) -> Result<(), SimulateError> {
    let dt_us = (options.dt_s * 1e6).round() as u64;
    let period_us = link.period_us();
    let mut vehicles: Vec<LinkedVehicle> =
        initial.iter().map(|v| LinkedVehicle::new(v.id, v.state.clone(), law.clone(), link)).collect();
    let mut next_sample_us = 0;
    for k in 0..record.steps {
        let t_us = k * dt_us;
        let t_s = t_us as f64 * 1e-6;
        let sample = t_us >= next_sample_us;
        if sample {
            next_sample_us += period_us;
        }
        for (slot, ((vehicle, spec), truth)) in vehicles.iter_mut().zip(initial).zip(&mut truths).enumerate() {
            let before = vehicle.state.body;
            let seen = truth.sense(&before);
            vehicle.exchange(t_us, sample, &seen, &spec.reference);
            let (position_m, attitude_mrp) = vehicle.flying();
            let setpoint = (&position_m, &attitude_mrp);
            let report = truth.step(model, &mut vehicle.state, setpoint, &options.disturbance, t_s, options.dt_s);
            let command = Command { position_m, attitude_mrp, sliding: vehicle.last_command.sliding };
            let step = VehicleStep { seen, reference: spec.reference.at(t_s), command, report };
            record.vehicle(slot, spec.id, t_s, &before, &vehicle.state, &step)?;
        }
        record.formation(t_s);
    }
    record.finals = vehicles.iter().map(|v| v.state.body.position_m).collect();
    record.delays_us = vehicles.iter().map(LinkedVehicle::delay_estimate_us).collect();
    Ok(())
}

/// A vehicle this far from its reference has left the mission, m: no law and no disturbance of
/// a mission puts it there (the PD-only baseline, which tumbles, stays within 5 m).
pub(crate) const DIVERGED_POSITION_M: f64 = 100.0;
/// A vehicle spinning this fast has lost its attitude control, rad/s (the tumbling PD-only
/// baseline stays below 20 rad/s).
pub(crate) const DIVERGED_RATE_RADPS: f64 = 200.0;

/// Why `state` counts as diverged from `reference`, if it does.
fn diverged(state: &VehicleState, reference: &Reference) -> Option<String> {
    let body = &state.body;
    if !body.is_finite() {
        return Some("state not finite".to_owned());
    }
    let error_m = (reference.position_m - body.position_m).norm();
    if error_m > DIVERGED_POSITION_M {
        return Some(format!("{error_m:.1} m from its reference, more than {DIVERGED_POSITION_M} m"));
    }
    let rate = body.angular_velocity_radps.norm();
    (rate > DIVERGED_RATE_RADPS).then(|| format!("spinning at {rate:.0} rad/s, more than {DIVERGED_RATE_RADPS} rad/s"))
}

/// What a run accumulates step by step: the metrics, rotor saturation, the trace.
struct RunRecord<'a, T: TraceSink> {
    metrics: MetricsAccumulator,
    saturated_steps: Vec<u64>,
    /// What the law read of each vehicle at the current step, ENU, m.
    positions: Vec<Vector3<f64>>,
    /// Where each vehicle really was at the current step, ENU, m, when the world is not exact
    /// (`None`: exact, where the law reads the true state).
    true_positions: Option<Vec<Vector3<f64>>>,
    trace: Option<&'a mut T>,
    steps: u64,
    finals: Vec<Vector3<f64>>,
    /// Over a link: each vehicle's loop delay as the companion estimated it at the end, µs.
    delays_us: Vec<Option<u64>>,
    /// Each vehicle's network index, for the trace's `network` column (empty: a mission
    /// without networks).
    networks: Vec<u8>,
}

impl<'a, T: TraceSink> RunRecord<'a, T> {
    fn new(mission: &Mission, options: &SimulationOptions, trace: Option<&'a mut T>) -> Self {
        let n = mission.vehicles.len();
        Self {
            metrics: MetricsAccumulator::for_mission(mission, options.duration_s),
            saturated_steps: vec![0; n],
            positions: vec![Vector3::zeros(); n],
            true_positions: (!options.world.is_exact()).then(|| vec![Vector3::zeros(); n]),
            trace,
            steps: (options.duration_s / options.dt_s).round() as u64,
            finals: Vec::new(),
            delays_us: Vec::new(),
            // At most 255 networks (the mission's validation): every index is a u8.
            networks: mission.networks.of_vehicle.iter().map(|&n| n as u8).collect(),
        }
    }

    /// One vehicle's step from `before` (the true state at `t_s`; what the law read of it is
    /// `step.seen`) to `after`; a non-finite `after` ends the run with what was recorded so
    /// far flushed.
    fn vehicle(
        &mut self,
        slot: usize,
        id: u8,
        t_s: f64,
        before: &RigidBodyState,
        after: &VehicleState,
        step: &VehicleStep,
    ) -> Result<(), SimulateError> {
        if let Some(what) = diverged(after, &step.reference) {
            if let Some(trace) = self.trace.as_mut() {
                trace.flush()?;
            }
            return Err(SimulateError::Diverged { vehicle: id, t_s, what });
        }
        if step.report.saturation != Saturation::default() {
            self.saturated_steps[slot] += 1;
        }
        let seen = &step.seen;
        self.metrics.record_vehicle(slot, seen, &step.reference, &step.command);
        self.positions[slot] = seen.position_m;
        let true_position = self.true_positions.as_mut().map(|truths| {
            truths[slot] = before.position_m;
            &before.position_m
        });
        if let Some(trace) = self.trace.as_mut() {
            trace.write(&TraceRow {
                network: self.networks.get(slot).copied(),
                t_s,
                vehicle: id,
                state: seen,
                true_position,
                reference: &step.reference,
                command: &step.command,
                wrench: Some(&step.report.applied),
                sliding: Some(&step.command.sliding),
                clock: None,
            })?;
        }
        Ok(())
    }

    fn formation(&mut self, t_s: f64) {
        self.metrics.record_formation(t_s, &self.positions);
        if let Some(truths) = &self.true_positions {
            self.metrics.record_true_formation(t_s, truths);
        }
    }

    fn finish(mut self, mission: &Mission, options: &SimulationOptions) -> Result<Summary, SimulateError> {
        if let Some(trace) = self.trace.as_mut() {
            trace.flush()?;
        }
        let steps = self.steps.max(1) as f64;
        let saturation = match options.actuators {
            ActuatorModel::Ideal => None,
            ActuatorModel::Rotors => Some(self.saturated_steps.iter().map(|n| *n as f64 / steps).collect()),
        };
        let mut summary = summarize(mission, options, &self.metrics.finish(), &self.finals, saturation, "simulate");
        if !self.delays_us.is_empty() {
            let delays: Vec<Option<f64>> = self.delays_us.iter().map(|d| d.map(|us| us as f64 * 1e-3)).collect();
            summary.settings.other.insert("delay_estimate_ms".to_owned(), serde_json::json!(delays));
        }
        Ok(summary)
    }
}

/// The summary's settings block of an offline run: each option by the name the command line
/// gives it, and `disturbance_label` (`mission` or `none`).
pub(crate) fn settings(options: &SimulationOptions, disturbance_label: &str) -> Settings {
    Settings {
        guidance: Some(options.guidance.to_string()),
        actuators: Some(options.actuators.to_string()),
        switching: Some(options.guidance.switching_label(options.switching)),
        duration_s: Some(options.duration_s),
        dt_s: Some(options.dt_s),
        integrator: Some(options.integrator.to_string()),
        disturbance: Some(disturbance_label.to_owned()),
        other: world_settings(options, link_settings(options.effective_link().as_ref())),
    }
}

/// `other` with the world the run flew in, named as given and with its seed, if it had one.
fn world_settings(
    options: &SimulationOptions,
    mut other: std::collections::BTreeMap<String, serde_json::Value>,
) -> std::collections::BTreeMap<String, serde_json::Value> {
    if let Some(name) = &options.world_name {
        other.insert("world".to_owned(), serde_json::json!(name));
        other.insert("world_seed".to_owned(), serde_json::json!(options.world.seed));
    }
    other
}

/// The link a run flew over, for the summary: rate and impairments.
fn link_settings(link: Option<&LinkModel>) -> std::collections::BTreeMap<String, serde_json::Value> {
    let mut other = std::collections::BTreeMap::new();
    if let Some(link) = link {
        let f = &link.faults;
        other.insert("rate_hz".to_owned(), serde_json::json!(link.rate_hz));
        other.insert("latency_ms".to_owned(), serde_json::json!(f.latency_ms));
        other.insert("jitter_ms".to_owned(), serde_json::json!(f.jitter_ms));
        other.insert("loss".to_owned(), serde_json::json!(f.loss_probability));
        other.insert("seed".to_owned(), serde_json::json!(f.seed));
    }
    other
}

/// The summary of a run before its first step: the mission's geometry and the settings, no
/// metrics (absent, "—" in the report). Written first, so that `report` can read what a
/// killed run's trace kept (docs/TRACE.md); the run's own summary replaces it at the end.
pub fn provisional_summary(mission: &Mission, options: &SimulationOptions) -> Summary {
    let none = MetricsAccumulator::for_mission(mission, options.duration_s).finish();
    Summary {
        shape_error_max_m: None,
        shape_error_rms_m: None,
        position_error_rms_m: Vec::new(),
        position_error_max_m: Vec::new(),
        attitude_error_rms_deg: Vec::new(),
        attitude_error_max_deg: Vec::new(),
        min_separation_m: None,
        command_total_variation_per_s: None,
        ..summarize(mission, options, &none, &[], None, "simulate")
    }
}

/// Builds the `summary.json` content from a run's metrics.
pub(crate) fn summarize(
    mission: &Mission,
    options: &SimulationOptions,
    metrics: &RunMetrics,
    final_positions_m: &[Vector3<f64>],
    rotor_saturation_fraction: Option<Vec<f64>>,
    source: &str,
) -> Summary {
    let disturbance_label = if options.disturbance == Disturbance::None { "none" } else { "mission" };
    Summary::from_metrics(
        mission,
        settings(options, disturbance_label),
        metrics,
        final_positions_m,
        rotor_saturation_fraction,
        source,
    )
}
