//! The offline closed loop of the paper's section 4: shaper + GSMC guidance (or the PD-only
//! baseline) + the vehicle model of `formation-sitl`, stepped in lockstep at the mission's
//! `dt` with no network. Writes the trace as it goes and returns the summary, so memory
//! stays flat however long the run.

use formation_sitl::attitude::mrp_principal;
use formation_sitl::disturbance::Disturbance;
use formation_sitl::plant::Integrator;
use formation_sitl::rotor::Saturation;
use formation_sitl::vehicle::{ActuatorModel, ModelError, StepReport, VehicleModel, VehicleState};
use nalgebra::Vector3;

use crate::guidance::{self, Command, GuidanceGains, Switching};
use crate::metrics::{shape_pairs, MetricsAccumulator, RunMetrics};
use crate::mission::Mission;
use crate::record::{TraceRow, TraceSink};
use crate::shaper::{expected_starts, formation_references, Reference, VehicleReference};
use crate::summary::{Settings, Summary};

/// Which outer loop closes around the vehicles' PD; `gsmc` or `pd-only` on the command line
/// and in summaries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GuidanceMode {
    /// The paper's global sliding mode guidance.
    Gsmc,
    /// No guidance: the PD is commanded the reference itself (`r̄ = r̂`, `p̄ = MRP(q̂)`).
    PdOnly,
}

formation_sitl::named_enum!(GuidanceMode { Gsmc => "gsmc", PdOnly => "pd-only" });

/// Settings of one offline run; [`SimulationOptions::from_mission`] gives the mission's.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationOptions {
    /// Outer loop around the PD; the mission's is always the GSMC.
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
}

impl SimulationOptions {
    /// The mission's own settings.
    pub fn from_mission(mission: &Mission) -> Self {
        Self {
            guidance: GuidanceMode::Gsmc,
            actuators: mission.simulation.actuators,
            switching: mission.guidance.gains.switching,
            duration_s: mission.simulation.duration_s,
            dt_s: mission.simulation.dt_s,
            integrator: mission.simulation.integrator,
            disturbance: mission.disturbance.clone(),
        }
    }
}

/// Why a simulation could not run or finish.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// The vehicle model is invalid.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Writing the trace failed.
    #[error("writing the trace: {0}")]
    Trace(#[from] std::io::Error),
    /// The state became non-finite (the loop diverged).
    #[error(
        "vehicle {vehicle} diverged at t = {t_s:.3} s (state not finite); what was simulated so far is in the trace"
    )]
    Diverged {
        /// Mission id of the vehicle.
        vehicle: u8,
        /// Start of the step whose result was not finite, s.
        t_s: f64,
    },
}

/// One vehicle of the closed loop: its reference, model and state.
#[derive(Debug, Clone)]
pub struct ClosedLoopVehicle {
    /// Mission id.
    pub id: u8,
    /// Index in the mission (the disturbance's `i - 1`).
    pub index: usize,
    /// Its reference, from the expected start pose.
    pub reference: VehicleReference,
    /// Rigid body and rotors at the current step's time.
    pub state: VehicleState,
}

/// What one closed-loop step computed for one vehicle.
#[derive(Debug, Clone, Copy)]
pub struct VehicleStep {
    /// The reference at the start of the step.
    pub reference: Reference,
    /// What the outer loop commanded the PD, with the sliding variable at the step's start.
    pub command: Command,
    /// What the actuators did.
    pub report: StepReport,
}

/// One closed-loop step of one vehicle at `t_s`: shaper, guidance, PD, actuators, plant.
/// The state passed in is the one at `t_s`; on return it is the one at `t_s + dt_s`.
pub fn step_vehicle(
    vehicle: &mut ClosedLoopVehicle,
    model: &VehicleModel,
    gains: &GuidanceGains,
    guidance: GuidanceMode,
    disturbance: &Disturbance,
    t_s: f64,
    dt_s: f64,
) -> VehicleStep {
    let reference = vehicle.reference.at(t_s);
    let body = &vehicle.state.body;
    let command = match guidance {
        GuidanceMode::Gsmc => guidance::command(&reference, body, gains),
        GuidanceMode::PdOnly => Command {
            position_m: reference.position_m,
            attitude_mrp: mrp_principal(&reference.attitude),
            sliding: guidance::sliding_variable(&guidance::tracking_errors(&reference, body)),
        },
    };
    let d = disturbance.evaluate(vehicle.index, t_s);
    let report = model.step(&mut vehicle.state, &command.position_m, &command.attitude_mrp, &d, dt_s);
    VehicleStep { reference, command, report }
}

/// Builds the model of a mission's vehicles for the given settings.
pub fn vehicle_model(mission: &Mission, options: &SimulationOptions) -> Result<VehicleModel, ModelError> {
    VehicleModel::new(mission.airframe.clone(), mission.pd_gains, options.actuators, options.integrator)
}

/// The vehicles of a mission at their expected start poses, rotors at hover.
pub fn initial_vehicles(mission: &Mission, model: &VehicleModel) -> Vec<ClosedLoopVehicle> {
    let starts = expected_starts(&mission.vehicles);
    let references = formation_references(&mission.formation, &mission.vehicles, &starts);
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
    let model = vehicle_model(mission, options)?;
    let gains = GuidanceGains { switching: options.switching, ..mission.guidance.gains };
    let mut vehicles = initial_vehicles(mission, &model);
    let offsets: Vec<Vector3<f64>> = mission.vehicles.iter().map(|v| v.offset_m).collect();
    let pairs = shape_pairs(&offsets);
    let mut metrics = MetricsAccumulator::new(vehicles.len(), pairs.clone(), mission.formation.t2_s);
    let mut saturated_steps = vec![0u64; vehicles.len()];
    let steps = (options.duration_s / options.dt_s).round() as u64;
    let mut positions = vec![Vector3::zeros(); vehicles.len()];
    let mut trace = trace;

    for k in 0..steps {
        let t_s = k as f64 * options.dt_s;
        for (slot, vehicle) in vehicles.iter_mut().enumerate() {
            let before = vehicle.state.body;
            let step = step_vehicle(vehicle, &model, &gains, options.guidance, &options.disturbance, t_s, options.dt_s);
            if !vehicle.state.body.is_finite() {
                if let Some(trace) = trace.as_mut() {
                    trace.flush()?;
                }
                return Err(SimulateError::Diverged { vehicle: vehicle.id, t_s });
            }
            if step.report.saturation != Saturation::default() {
                saturated_steps[slot] += 1;
            }
            metrics.record_vehicle(slot, &before, &step.reference, &step.command);
            positions[slot] = before.position_m;
            if let Some(trace) = trace.as_mut() {
                trace.write(&TraceRow {
                    t_s,
                    vehicle: vehicle.id,
                    state: &before,
                    reference: &step.reference,
                    command: &step.command,
                    wrench: Some(&step.report.applied),
                    sliding: Some(&step.command.sliding),
                })?;
            }
        }
        metrics.record_formation(t_s, &positions);
    }
    if let Some(trace) = trace.as_mut() {
        trace.flush()?;
    }
    let finals: Vec<Vector3<f64>> = vehicles.iter().map(|v| v.state.body.position_m).collect();
    let saturation = match options.actuators {
        ActuatorModel::Ideal => None,
        ActuatorModel::Rotors => Some(saturated_steps.iter().map(|n| *n as f64 / steps.max(1) as f64).collect()),
    };
    Ok(summarize(mission, options, &metrics.finish(), &finals, saturation, "simulate"))
}

/// The summary's settings block of an offline run: each option by the name the command line
/// gives it, and `disturbance_label` (`mission` or `none`).
pub fn settings(options: &SimulationOptions, disturbance_label: &str) -> Settings {
    Settings {
        guidance: Some(options.guidance.to_string()),
        actuators: Some(options.actuators.to_string()),
        switching: Some(options.switching.to_string()),
        duration_s: Some(options.duration_s),
        dt_s: Some(options.dt_s),
        integrator: Some(options.integrator.to_string()),
        disturbance: Some(disturbance_label.to_owned()),
        other: Default::default(),
    }
}

/// Builds the `summary.json` content from a run's metrics.
pub fn summarize(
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
