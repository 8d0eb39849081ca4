//! The discrete-time, delay-aware GSMC (`discrete-gsmc`, MATH.md section 9): the paper's law
//! evaluated on the state predicted to the instant the command takes effect, with the lumped
//! disturbance estimated from successive samples and cancelled, and a boundary layer sized
//! from the guidance period and the rotor lag. Per vehicle, a step function with time passed
//! in (the vehicle's clock, µs): no clock, no I/O.
//!
//! The predictor is the vehicle's own inner loop — PD, allocation, rotor lag and limits, rigid
//! body: the `formation-sitl` step function with the mission's gains, mass, inertia and rotor
//! time constant — at the vehicle's physics step over the commands still in flight, advanced a
//! constant-command segment at a time by its closed loop's exact linear map
//! ([`LinearLoop`], MATH.md section 9.9) and stepped where that does not hold (a rotor near a
//! limit). The prediction is kept as knots: the state at the sample and at each segment's end.

use std::collections::VecDeque;

use formation_physics::attitude::mrp_principal;
use formation_physics::linear_loop::{LinearLoop, MAX_CHUNK_STEPS};
use formation_physics::plant::{RigidBodyState, Wrench};
use formation_physics::rotor::Rotors;
use formation_physics::vehicle::{VehicleModel, VehicleState};
use nalgebra::{Vector3, Vector6};

use super::uncertainty::estimate_gain;
use super::{steer, Command, GuidanceGains};
use crate::shaper::Reference;

/// Default time constant of the disturbance estimate, s: long enough to filter telemetry
/// noise, short next to the paper's disturbance (1 rad/s); measured to hold 2.3 mm in every
/// cell of 50–1000 Hz × 0–10 ms (MATH.md section 9.3).
pub(crate) const ESTIMATOR_TIME_CONSTANT_S: f64 = 0.02;
/// Averaging time of the measured velocity noise, s.
pub(crate) const NOISE_WINDOW_S: f64 = 0.5;
/// The estimate is kept within this multiple of the mission's disturbance bounds.
const ESTIMATE_BOUND_SCALE: f64 = 1.5;

/// What the law does beyond the paper's: each part can be switched off to measure what it is
/// worth (the defaults are the law).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscreteSettings {
    /// Predict the state to the instant the command takes effect (else: use the sample).
    pub(crate) predict: bool,
    /// Estimate the lumped disturbance and cancel it.
    pub(crate) estimate: bool,
    /// Time constant of the estimate, s; 0 takes the whole innovation at each sample. The law
    /// lengthens it while the velocities it reads are noisy (MATH.md section 9.8).
    pub(crate) estimator_time_constant_s: f64,
    /// The velocity noise the mission states (one sigma, m/s): the least the law assumes
    /// whatever it measures.
    pub(crate) velocity_noise_mps: f64,
    /// Advance the prediction by the closed loop's linear map where it holds (else: step the
    /// model at every physics step, as the vehicle does; the same trajectory to ~1e-6 m/s
    /// over a period, at several times the cost).
    pub(crate) linear: bool,
}

impl Default for DiscreteSettings {
    fn default() -> Self {
        Self {
            predict: true,
            estimate: true,
            estimator_time_constant_s: ESTIMATOR_TIME_CONSTANT_S,
            velocity_noise_mps: 0.0,
            linear: true,
        }
    }
}

/// One knot of the predicted trajectory: the vehicle time (µs) and the rigid body and rotor
/// thrusts there, all a prediction carries (the declared model's rotors never fail or sag,
/// and its hold controller does not fly).
#[derive(Debug, Clone, Copy)]
struct Knot {
    t_us: u64,
    body: RigidBodyState,
    thrust_n: Vector6<f64>,
}

impl Knot {
    fn of(t_us: u64, state: &VehicleState) -> Knot {
        Knot { t_us, body: state.body, thrust_n: state.rotors.thrust_n }
    }

    fn state(&self) -> VehicleState {
        VehicleState { body: self.body, rotors: Rotors::new(self.thrust_n), hold: Default::default() }
    }
}

/// Physics steps a prediction advanced, by how, and the states it kept.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct PredictorSteps {
    /// By the closed loop's linear map.
    #[serde(rename = "linear_steps")]
    pub linear: u64,
    /// By stepping the model (a rotor near a limit, or no linear map for the model).
    #[serde(rename = "stepped_steps")]
    pub stepped: u64,
    /// States written onto the prediction's tape (each a copy of a rigid body and six
    /// thrusts, 152 bytes).
    pub knots: u64,
}

impl std::ops::Add for PredictorSteps {
    type Output = PredictorSteps;
    fn add(self, other: PredictorSteps) -> PredictorSteps {
        PredictorSteps {
            linear: self.linear + other.linear,
            stepped: self.stepped + other.stepped,
            knots: self.knots + other.knots,
        }
    }
}

impl std::iter::Sum for PredictorSteps {
    fn sum<I: Iterator<Item = PredictorSteps>>(steps: I) -> PredictorSteps {
        steps.fold(PredictorSteps::default(), std::ops::Add::add)
    }
}

/// A command sent, and the vehicle time (µs) from which it acts.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    effect_us: u64,
    position_m: Vector3<f64>,
    attitude_mrp: Vector3<f64>,
}

/// One vehicle's law and its memory: the commands in flight, the last predicted trajectory,
/// the disturbance estimate.
#[derive(Debug, Clone)]
pub struct DiscreteGsmc {
    /// Shared by the clones of one law: a fleet flying one model keeps one copy of it.
    model: std::sync::Arc<VehicleModel>,
    gains: GuidanceGains,
    /// The vehicle's physics step, µs (its PD applies a setpoint from the first step at or
    /// after its arrival); every time is rounded to it.
    dt_us: u64,
    settings: DiscreteSettings,
    /// `Φ_j = K_j (T/2 + τ)`.
    layer: Vector6<f64>,
    /// Bound of the estimate, in its units.
    bound: Vector6<f64>,
    /// Commands sent, by effect time; the first is the one in effect at the last sample.
    history: VecDeque<InFlight>,
    /// The model's closed loop advanced a segment at a time (`None`: stepped only).
    linear: Option<LinearLoop>,
    /// Physics steps the prediction advanced by the linear map and by stepping the model.
    steps_taken: PredictorSteps,
    /// The trajectory predicted at the last sample, as knots `(vehicle time µs, state)` in
    /// time order: the sample's state first, then the state at each segment's end, up to the
    /// last command's effect time (and once prepared, on to the next sample).
    tape: Vec<Knot>,
    /// The time the last command was computed for (its prediction's), µs.
    computed_for_us: u64,
    /// `(d̂_a, d̂_ω)`: ground-frame linear (m/s²) and body angular (rad/s²) acceleration.
    estimate: Vector6<f64>,
    /// The velocity innovation of the last sample, m/s (ground frame).
    last_innovation_mps: Vector3<f64>,
    /// The white part of the velocity innovations' power, per axis, m²/s², measured as
    /// `-E[ν_k · ν_{k-1}] / 3` (white noise `n` gives `ν_k = n_k - n_{k-1}`, whose lag-one
    /// product is `-σ²`; a disturbance the estimate lags gives positive products, never a
    /// noise), an exponential mean over [`NOISE_WINDOW_S`].
    noise_power_m2ps2: f64,
    /// `(Δt, 1 - e^{-Δt/window})` of the last sample interval: the noise mean's weight, kept
    /// while the interval repeats (every sample of a steady rate).
    noise_weight: (f64, f64),
    /// How long before its timestamp a sample describes the vehicle, µs (its estimator's
    /// delay, as the mission states it): the sample is taken to be of that earlier instant.
    sample_age_us: u64,
}

impl DiscreteGsmc {
    /// The law of one vehicle flying `model` with the guidance `gains`, answering samples every
    /// `period_s`, the model stepped every `dt_s`; `disturbance_bound` is the mission's
    /// `(force N, torque N·m)` bound.
    pub fn new(
        model: VehicleModel,
        gains: GuidanceGains,
        dt_s: f64,
        period_s: f64,
        disturbance_bound: &Vector6<f64>,
        settings: DiscreteSettings,
    ) -> Self {
        let mass = model.mass;
        let torque_bound = Vector3::new(disturbance_bound[3], disturbance_bound[4], disturbance_bound[5]);
        let angular = mass.inertia_inverse.abs() * torque_bound;
        let bound = Vector6::new(
            disturbance_bound[0] / mass.mass_kg,
            disturbance_bound[1] / mass.mass_kg,
            disturbance_bound[2] / mass.mass_kg,
            angular.x,
            angular.y,
            angular.z,
        ) * ESTIMATE_BOUND_SCALE;
        let layer = gains.sliding * (0.5 * period_s + model.airframe.rotor_time_constant_s);
        let linear = if settings.linear { LinearLoop::new(&model, dt_s) } else { None };
        Self {
            linear,
            steps_taken: PredictorSteps::default(),
            model: std::sync::Arc::new(model),
            gains,
            dt_us: (dt_s * 1e6).round().max(1.0) as u64,
            settings,
            layer,
            bound,
            history: VecDeque::new(),
            tape: Vec::new(),
            computed_for_us: 0,
            estimate: Vector6::zeros(),
            sample_age_us: 0,
            last_innovation_mps: Vector3::zeros(),
            noise_power_m2ps2: 0.0,
            noise_weight: (f64::NAN, 0.0),
        }
    }

    /// The law with the estimate's projection widened by the model-error part of the lumped
    /// disturbance, `model_error` in the estimate's units (MATH.md section 9.7): the estimate
    /// then covers a vehicle that is not its model, within what the mission says it may be.
    /// Zero leaves the law exactly as it was.
    pub fn with_model_error(mut self, model_error: &Vector6<f64>) -> Self {
        if *model_error != Vector6::zeros() {
            self.bound += model_error * ESTIMATE_BOUND_SCALE;
        }
        self
    }

    /// The law reading each sample as the state `age_s` before its timestamp (a vehicle whose
    /// estimator reports late, by a delay the mission states): the prediction starts there, so
    /// its horizon to the command's effect grows by the age (MATH.md section 9.8).
    pub fn with_sample_age(mut self, age_s: f64) -> Self {
        self.sample_age_us = (age_s.max(0.0) * 1e6).round() as u64;
        self
    }

    /// The estimate's projection bound, in its units.
    #[cfg(test)]
    pub(crate) fn bound(&self) -> Vector6<f64> {
        self.bound
    }

    /// The disturbance estimate `(d̂_a, d̂_ω)`, m/s² (ground) and rad/s² (body).
    #[cfg(test)]
    pub(crate) fn estimate(&self) -> Vector6<f64> {
        self.estimate
    }

    /// The boundary layer `Φ`.
    #[cfg(test)]
    pub(crate) fn layer(&self) -> Vector6<f64> {
        self.layer
    }

    /// The guidance gains it was built with (the paper's law, which it flies when a sample
    /// comes without its timing).
    pub(crate) fn gains(&self) -> &GuidanceGains {
        &self.gains
    }

    /// The state the last command was computed for (its prediction at its effect time), and
    /// that time, µs.
    pub(crate) fn prediction(&self) -> Option<(u64, &RigidBodyState)> {
        let knot = self.tape.iter().rev().find(|k| k.t_us <= self.computed_for_us)?;
        (knot.t_us == self.computed_for_us).then_some((knot.t_us, &knot.body))
    }

    /// Physics steps the prediction has advanced so far, by the linear map and by stepping.
    pub fn predictor_steps(&self) -> PredictorSteps {
        self.steps_taken
    }

    /// Carries the prediction on to the next sample, expected at `next_sample_us` (vehicle
    /// clock), with the commands in flight: the next [`DiscreteGsmc::command`] then reads the
    /// state there off the tape instead of integrating to it first. The same steps, in the
    /// same order, so the same numbers, done while the loop waits for the sample instead of
    /// while it computes; a sample that comes later is continued from the tape's end, an
    /// earlier one read off it. Call it after the tick's commands are recorded.
    pub(crate) fn prepare(&mut self, next_sample_us: u64) {
        let to_us = self.on_grid(next_sample_us.saturating_sub(self.sample_age_us));
        let (Some(end_us), Some(first)) = (self.tape_end_us(), self.history.front()) else {
            return;
        };
        if to_us > end_us {
            // The tape is past the first command's effect, so the pose held before it is unused.
            let hold = (first.position_m, first.attitude_mrp);
            self.continue_tape(to_us, hold, true);
        }
    }

    /// The time of the tape's last knot, µs (`None`: no tape).
    fn tape_end_us(&self) -> Option<u64> {
        self.tape.last().map(|k| k.t_us)
    }

    /// The tape's last state carried on to `to_us` with the commands in flight, each
    /// segment's end pushed onto the tape when `record`.
    fn continue_tape(&mut self, to_us: u64, hold: (Vector3<f64>, Vector3<f64>), record: bool) -> Option<VehicleState> {
        let last = self.tape.last()?;
        let (from_us, mut state) = (last.t_us, last.state());
        self.integrate(&mut state, from_us, to_us, hold, record);
        Some(state)
    }

    /// Forgets the commands in flight, the prediction and the estimate (the vehicle was not
    /// flying what this law sent, e.g. disarmed on the ground, or its link came back).
    pub(crate) fn reset(&mut self) {
        self.history.clear();
        self.tape.clear();
        self.estimate = Vector6::zeros();
        self.last_innovation_mps = Vector3::zeros();
    }

    /// The command for the sample `measured` taken at `time_us` (vehicle clock), which will
    /// act from `effect_us`; `reference_at(t_us)` is the reference at vehicle time `t_us`.
    pub fn command(
        &mut self,
        time_us: u64,
        measured: &RigidBodyState,
        effect_us: u64,
        reference_at: impl Fn(u64) -> Reference,
    ) -> Command {
        let time_us = self.on_grid(time_us.saturating_sub(self.sample_age_us));
        let effect_us = self.on_grid(effect_us).max(time_us);
        let hold = (measured.position_m, mrp_principal(&measured.attitude));
        let tape_start_us = self.tape.first().map(|k| k.t_us);
        let rotors = match (self.predicted_at(time_us, hold), tape_start_us) {
            (Some(predicted), Some(start_us)) => {
                if self.settings.estimate {
                    let interval_s = (time_us - start_us) as f64 * 1e-6;
                    self.update_estimate(measured, &predicted.body, interval_s);
                }
                predicted.rotors
            }
            // The same sample again (a real-time tick without a new one): predict from it anew,
            // with the commands sent since.
            (None, Some(start_us)) if time_us == start_us => self.tape[0].state().rotors,
            _ => self.model.initial_state(measured.position_m, measured.attitude).rotors,
        };
        // The command in effect at `time_us` and the later ones are all the prediction needs.
        while self.history.len() > 1 && self.history[1].effect_us <= time_us {
            self.history.pop_front();
        }
        let mut predicted = VehicleState { body: *measured, rotors, hold: Default::default() };
        self.tape.clear();
        self.tape.push(Knot::of(time_us, &predicted));
        self.steps_taken.knots += 1;
        let to_us = if self.settings.predict { effect_us } else { time_us };
        self.integrate(&mut predicted, time_us, to_us, hold, true);
        self.computed_for_us = to_us;
        let reference = reference_at(to_us);
        let (k, layer) = (&self.gains.sliding, &self.layer);
        let estimate = self.settings.estimate.then_some(&self.estimate);
        let command =
            steer(&reference, &predicted.body, &self.gains.pd, |j, s| k[j] * (s / layer[j]).clamp(-1.0, 1.0), estimate);
        self.record(effect_us, &command);
        command
    }

    /// Records a command sent to the vehicle, acting from `effect_us`: this law's own (done by
    /// [`DiscreteGsmc::command`]), or one the caller sent instead (a bounded fallback).
    pub(crate) fn record(&mut self, effect_us: u64, command: &Command) {
        let effect_us = self.on_grid(effect_us);
        while self.history.back().is_some_and(|c| c.effect_us >= effect_us) {
            self.history.pop_back();
        }
        // States after `effect_us` were predicted without this command.
        let keep = self.tape.partition_point(|k| k.t_us <= effect_us);
        self.tape.truncate(keep);
        self.history.push_back(InFlight {
            effect_us,
            position_m: command.position_m,
            attitude_mrp: command.attitude_mrp,
        });
    }

    fn on_grid(&self, t_us: u64) -> u64 {
        (t_us + self.dt_us / 2) / self.dt_us * self.dt_us
    }

    fn estimated_wrench(&self) -> Wrench {
        let e = &self.estimate;
        let mass = &self.model.mass;
        Wrench {
            force_n: Vector3::new(e[0], e[1], e[2]) * mass.mass_kg,
            torque_nm: mass.inertia_kgm2 * Vector3::new(e[3], e[4], e[5]),
        }
    }

    /// Advances `state` from `from_us` to `to_us` with the commands in flight (`hold` before
    /// the first of them) and the estimate, a constant-command segment at a time, pushing each
    /// segment's end onto the tape when `record`.
    fn integrate(
        &mut self,
        state: &mut VehicleState,
        from_us: u64,
        to_us: u64,
        hold: (Vector3<f64>, Vector3<f64>),
        record: bool,
    ) {
        let disturbance = if self.settings.estimate { self.estimated_wrench() } else { Wrench::default() };
        let (mut t, mut next, mut current) = (from_us, 0, hold);
        while t < to_us {
            while let Some(c) = self.history.get(next).filter(|c| c.effect_us <= t) {
                current = (c.position_m, c.attitude_mrp);
                next += 1;
            }
            let segment_end_us = self.history.get(next).map_or(to_us, |c| c.effect_us.min(to_us));
            let steps = (segment_end_us - t).div_ceil(self.dt_us);
            self.advance(state, current, &disturbance, steps as usize);
            t += steps * self.dt_us;
            if record {
                self.tape.push(Knot::of(t, state));
                self.steps_taken.knots += 1;
            }
        }
    }

    /// `steps` physics steps of `state` towards the PD setpoint `command`: by the linear map in
    /// pieces of at most [`MAX_CHUNK_STEPS`], stepping the model over a piece it refuses.
    fn advance(&mut self, state: &mut VehicleState, command: (Vector3<f64>, Vector3<f64>), d: &Wrench, steps: usize) {
        let dt_s = self.dt_us as f64 * 1e-6;
        let mut left = steps;
        while left > 0 {
            let n = left.min(MAX_CHUNK_STEPS);
            let linear = self
                .linear
                .as_ref()
                .is_some_and(|l| l.advance(&self.model, state, &command.0, &command.1, d, n).is_ok());
            if linear {
                self.steps_taken.linear += n as u64;
            } else {
                for _ in 0..n {
                    self.model.step(state, &command.0, &command.1, d, dt_s);
                }
                self.steps_taken.stepped += n as u64;
            }
            left -= n;
        }
    }

    /// The model's state at `time_us` from the last prediction: a knot's, or carried on from
    /// the last knot before it with the commands recorded since; `None` before the first
    /// sample.
    fn predicted_at(&mut self, time_us: u64, hold: (Vector3<f64>, Vector3<f64>)) -> Option<VehicleState> {
        if time_us <= self.tape.first()?.t_us {
            return None;
        }
        let before = &self.tape[self.tape.partition_point(|k| k.t_us <= time_us) - 1];
        let (from_us, mut state) = (before.t_us, before.state());
        if from_us < time_us {
            self.integrate(&mut state, from_us, time_us, hold, false);
        }
        Some(state)
    }

    /// The estimate's gain for this sample: that of the mission's time constant, or a smaller
    /// one (a longer time constant) for the velocity noise measured so far or stated, whichever
    /// is larger (MATH.md section 9.8).
    fn estimate_gain(&mut self, innovation_mps: &Vector3<f64>, interval_s: f64) -> f64 {
        if innovation_mps.iter().all(|x| x.is_finite()) {
            let product = -innovation_mps.dot(&self.last_innovation_mps) / 3.0;
            if self.noise_weight.0 != interval_s {
                self.noise_weight = (interval_s, 1.0 - (-interval_s / NOISE_WINDOW_S).exp());
            }
            self.noise_power_m2ps2 += self.noise_weight.1 * (product - self.noise_power_m2ps2);
            self.last_innovation_mps = *innovation_mps;
        }
        let measured_mps = self.noise_power_m2ps2.max(0.0).sqrt();
        let noise_mps = measured_mps.max(self.settings.velocity_noise_mps);
        estimate_gain(self.settings.estimator_time_constant_s, noise_mps, interval_s)
    }

    /// The velocity noise the law has measured, one sigma per axis, m/s.
    #[cfg(test)]
    pub(crate) fn measured_velocity_noise_mps(&self) -> f64 {
        self.noise_power_m2ps2.max(0.0).sqrt()
    }

    /// MATH.md section 9.3: `d̂ += α ν / Δt`, `α = 1 - e^{-Δt/τ_e}`, within the bound.
    fn update_estimate(&mut self, measured: &RigidBodyState, predicted: &RigidBodyState, interval_s: f64) {
        let dv = measured.velocity_mps - predicted.velocity_mps;
        let dw = measured.angular_velocity_radps - predicted.angular_velocity_radps;
        let alpha = self.estimate_gain(&dv, interval_s);
        let innovation = Vector6::new(dv.x, dv.y, dv.z, dw.x, dw.y, dw.z) * (alpha / interval_s);
        if innovation.iter().all(|x| x.is_finite()) {
            self.estimate += innovation;
        }
        for j in 0..6 {
            self.estimate[j] = self.estimate[j].clamp(-self.bound[j], self.bound[j]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::guidance::{self, Switching};
    use crate::shaper::StartPose;
    use formation_physics::flight_control::PdGains;
    use formation_physics::vehicle::ActuatorModel;
    use nalgebra::UnitQuaternion;

    /// At rest 5 m up, level.
    fn hover_at_5_m(_t: f64) -> Reference {
        Reference {
            position_m: Vector3::new(0.0, 0.0, 5.0),
            velocity_mps: Vector3::zeros(),
            acceleration_mps2: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            angular_velocity_radps: Vector3::zeros(),
            angular_acceleration_radps2: Vector3::zeros(),
        }
    }

    fn reference_model() -> VehicleModel {
        VehicleModel::reference(ActuatorModel::Rotors)
    }

    fn gains(k: f64) -> GuidanceGains {
        GuidanceGains { pd: PdGains::paper(), sliding: Vector6::repeat(k), switching: Switching::Sign }
    }

    /// A moving reference: the paper's first vehicle.
    fn moving_reference() -> impl Fn(f64) -> Reference {
        let mission = crate::mission::Mission::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/paper.toml"
        )))
        .unwrap();
        let starts = vec![StartPose { position_m: Vector3::new(0.0, 0.0, 1.0), attitude: UnitQuaternion::identity() }];
        let reference = mission.references(&starts).remove(0);
        move |t| reference.at(t)
    }

    #[test]
    fn without_delay_and_estimate_at_1_khz_it_is_the_papers_law_with_its_layer() {
        let model = reference_model();
        let k = 2.0;
        let settings = DiscreteSettings { estimate: false, ..DiscreteSettings::default() };
        let mut law = DiscreteGsmc::new(model.clone(), gains(k), 0.001, 0.001, &Vector6::repeat(1.0), settings);
        let width = law.layer()[0];
        assert!((width - k * (0.0005 + 0.015)).abs() < 1e-15);
        let paper = GuidanceGains { switching: Switching::BoundaryLayer { width }, ..gains(k) };
        let reference = moving_reference();
        let mut rng = formation_physics::rng::SplitMix64::new(7);
        let mut worst: f64 = 0.0;
        for i in 0..400u64 {
            let t_us = i * 1000;
            let r = reference(t_us as f64 * 1e-6);
            let mut jitter = |scale: f64| {
                Vector3::new(rng.uniform(-scale, scale), rng.uniform(-scale, scale), rng.uniform(-scale, scale))
            };
            let state = RigidBodyState {
                position_m: r.position_m + jitter(0.05),
                velocity_mps: r.velocity_mps + jitter(0.2),
                attitude: r.attitude * UnitQuaternion::from_scaled_axis(jitter(0.1)),
                angular_velocity_radps: r.angular_velocity_radps + jitter(0.3),
            };
            let ours = law.command(t_us, &state, t_us, |u| reference(u as f64 * 1e-6));
            let theirs = guidance::command(&r, &state, &paper);
            let difference =
                (ours.position_m - theirs.position_m).amax().max((ours.attitude_mrp - theirs.attitude_mrp).amax());
            worst = worst.max(difference);
        }
        assert!(worst < 1e-12, "largest difference {worst:e}");
    }

    /// A closed loop with exact link delays: the plant is the vehicle model, sampled every
    /// `period_us`, each command acting `delay_us` after its sample. Returns the worst
    /// prediction error (when asked), the rotor saturation fraction, the worst position error
    /// after `settle_s`, and the estimate at the end.
    struct Loop {
        prediction_error: f64,
        saturation: f64,
        position_error_m: f64,
        estimate: Vector6<f64>,
        estimate_history: Vec<(f64, Vector6<f64>)>,
    }

    fn fly(
        settings: DiscreteSettings,
        period_us: u64,
        delay_us: u64,
        disturbance: &dyn Fn(f64) -> Wrench,
        duration_s: f64,
        settle_s: f64,
        reference: &dyn Fn(f64) -> Reference,
    ) -> Loop {
        let mission_gains = GuidanceGains {
            pd: PdGains::paper(),
            sliding: Vector6::new(1.32, 1.1, 0.88, 17.33, 13.33, 10.67),
            switching: Switching::Sign,
        };
        let bound = Vector6::new(0.6, 0.5, 0.4, 0.1, 0.08, 0.05);
        let law = DiscreteGsmc::new(reference_model(), mission_gains, 0.001, period_us as f64 * 1e-6, &bound, settings);
        fly_law(law, period_us, delay_us, disturbance, duration_s, settle_s, reference)
    }

    /// [`fly`] with a law built elsewhere.
    fn fly_law(
        mut law: DiscreteGsmc,
        period_us: u64,
        delay_us: u64,
        disturbance: &dyn Fn(f64) -> Wrench,
        duration_s: f64,
        settle_s: f64,
        reference: &dyn Fn(f64) -> Reference,
    ) -> Loop {
        let model = reference_model();
        let r0 = reference(0.0);
        let mut plant = model.initial_state(r0.position_m, r0.attitude);
        let mut pending: VecDeque<(u64, Command, Option<RigidBodyState>)> = VecDeque::new();
        let mut setpoint = (r0.position_m, mrp_principal(&r0.attitude));
        let (mut prediction_error, mut saturated, mut position_error_m): (f64, u64, f64) = (0.0, 0, 0.0);
        let mut estimate_history = Vec::new();
        let steps = (duration_s * 1000.0).round() as u64;
        for k in 0..steps {
            let t_us = k * 1000;
            let t_s = t_us as f64 * 1e-6;
            while pending.front().is_some_and(|p| p.0 <= t_us) {
                let (_, command, predicted) = pending.pop_front().unwrap();
                if let Some(predicted) = predicted {
                    let error = (predicted.position_m - plant.body.position_m)
                        .amax()
                        .max((predicted.velocity_mps - plant.body.velocity_mps).amax())
                        .max((predicted.angular_velocity_radps - plant.body.angular_velocity_radps).amax())
                        .max(predicted.attitude.angle_to(&plant.body.attitude));
                    prediction_error = prediction_error.max(error);
                }
                setpoint = (command.position_m, command.attitude_mrp);
            }
            if t_us % period_us == 0 {
                let command = law.command(t_us, &plant.body, t_us + delay_us, |u| reference(u as f64 * 1e-6));
                let predicted = law.prediction().map(|(_, s)| *s);
                pending.push_back((t_us + delay_us, command, predicted));
                estimate_history.push((t_s, law.estimate()));
                if delay_us == 0 {
                    let (_, command, _) = pending.pop_back().unwrap();
                    setpoint = (command.position_m, command.attitude_mrp);
                }
            }
            if t_s >= settle_s {
                position_error_m = position_error_m.max((reference(t_s).position_m - plant.body.position_m).norm());
            }
            let report = model.step(&mut plant, &setpoint.0, &setpoint.1, &disturbance(t_s), 0.001);
            saturated += u64::from(report.saturation.rotors_at_limit > 0);
        }
        Loop {
            prediction_error,
            saturation: saturated as f64 / steps as f64,
            position_error_m,
            estimate: law.estimate(),
            estimate_history,
        }
    }

    /// A law prepared after every command against one that is not, over the paper's first
    /// vehicle at the sample instants `samples` (each command acting 5 ms after its sample,
    /// preparing for a sample 10 ms after the last), under a disturbance: the largest
    /// difference of their commands, and how many samples the prepared law had reached.
    fn prepared_against_lazy(samples: &[u64]) -> (f64, usize) {
        let model = reference_model();
        let bound = Vector6::new(0.6, 0.5, 0.4, 0.1, 0.08, 0.05);
        let mut lazy = DiscreteGsmc::new(model.clone(), gains(1.0), 0.001, 0.01, &bound, DiscreteSettings::default());
        let mut prepared = lazy.clone();
        let reference = moving_reference();
        let reference_at = |u: u64| reference(u as f64 * 1e-6);
        let r0 = reference(0.0);
        let mut plant = model.initial_state(r0.position_m, r0.attitude);
        let mut setpoint = (r0.position_m, mrp_principal(&r0.attitude));
        let mut in_flight: VecDeque<(u64, Command)> = VecDeque::new();
        let disturbance = Wrench { force_n: Vector3::new(0.3, -0.2, 0.1), torque_nm: Vector3::new(0.02, 0.0, -0.01) };
        let mut next = samples.iter().peekable();
        let (mut apart, mut extended): (f64, usize) = (0.0, 0);
        for t_us in (0..3_000_000u64).step_by(1000) {
            while in_flight.front().is_some_and(|(effect, _)| *effect <= t_us) {
                let (_, c) = in_flight.pop_front().unwrap();
                setpoint = (c.position_m, c.attitude_mrp);
            }
            if next.peek().is_some_and(|s| **s == t_us) {
                next.next();
                let a = lazy.command(t_us, &plant.body, t_us + 5_000, reference_at);
                let b = prepared.command(t_us, &plant.body, t_us + 5_000, reference_at);
                apart = apart.max((a.position_m - b.position_m).amax().max((a.attitude_mrp - b.attitude_mrp).amax()));
                if a == b {
                    let body = |law: &DiscreteGsmc| law.prediction().map(|(t, s)| (t, *s));
                    assert_eq!(body(&lazy), body(&prepared));
                }
                prepared.prepare(t_us + 10_000);
                // The tape now reaches the expected sample (one more knot, 5 ms past the effect).
                extended += usize::from(prepared.tape_end_us() == Some(t_us + 10_000));
                in_flight.push_back((t_us + 5_000, a));
            }
            model.step(&mut plant, &setpoint.0, &setpoint.1, &disturbance, 0.001);
        }
        assert!(lazy.estimate().norm() > 0.1, "the disturbance was estimated: {}", lazy.estimate());
        (apart, extended)
    }

    /// Preparing the next sample moves work, not numbers: with every sample when expected, a
    /// prepared law gives bit for bit the commands of one that is not; with samples early,
    /// late and missing the segments end elsewhere, and the commands differ by what the linear
    /// map holds over a segment.
    #[test]
    fn preparing_the_next_sample_changes_no_command() {
        let regular: Vec<u64> = (1..300u64).map(|k| k * 10_000).collect();
        assert_eq!(prepared_against_lazy(&regular), (0.0, regular.len()));
        // Every third sample 3 ms late, every seventh 2 ms early, every eleventh lost.
        let irregular: Vec<u64> = (1..300u64)
            .filter(|k| k % 11 != 0)
            .map(|k| k * 10_000 + if k % 3 == 0 { 3_000 } else { 0 } - if k % 7 == 0 { 2_000 } else { 0 })
            .collect();
        let (apart, extended) = prepared_against_lazy(&irregular);
        assert_eq!(extended, irregular.len(), "every sample prepared for");
        // Measured 4.6e-5 (m of the position setpoint, through the estimates' differing paths).
        assert!(apart < 1e-4, "commands {apart:e} apart");
    }

    /// The stepped predictor is the plant itself; the linear map differs from it by what it
    /// holds over a segment (measured 1.9e-6, a velocity in m/s, over the paper's first 6 s).
    #[test]
    fn the_predictor_matches_the_plant_over_20_ms_without_disturbance() {
        let reference = moving_reference();
        let stepped = DiscreteSettings { linear: false, ..DiscreteSettings::default() };
        let result = fly(stepped, 10_000, 20_000, &|_| Wrench::default(), 6.0, 0.0, &reference);
        assert!(result.prediction_error < 1e-9, "prediction error {:e}", result.prediction_error);
        assert_eq!(result.estimate, Vector6::zeros(), "nothing to estimate");
        let result = fly(DiscreteSettings::default(), 10_000, 20_000, &|_| Wrench::default(), 6.0, 0.0, &reference);
        assert!(result.prediction_error < 5e-6, "prediction error {:e}", result.prediction_error);
    }

    #[test]
    fn a_constant_disturbance_is_estimated_within_a_tenth_of_a_second() {
        let force = Vector3::new(0.3, -0.2, 0.4);
        let torque = Vector3::new(0.05, -0.03, 0.02);
        let disturbance = |_t: f64| Wrench { force_n: force, torque_nm: torque };
        let hover = hover_at_5_m;
        let result = fly(DiscreteSettings::default(), 10_000, 20_000, &disturbance, 1.0, 0.5, &hover);
        // Acceleration space: f/m (1 kg), J⁻¹τ (J = 0.015 I).
        let truth = Vector6::new(0.3, -0.2, 0.4, 0.05 / 0.015, -0.03 / 0.015, 0.02 / 0.015);
        let within = |e: &Vector6<f64>| (0..6).all(|j| (e[j] - truth[j]).abs() <= 0.01 * truth[j].abs());
        let converged_s = result
            .estimate_history
            .iter()
            .rev()
            .take_while(|(_, e)| within(e))
            .last()
            .map(|(t, _)| *t)
            .expect("the estimate ends within 1 %");
        assert!(converged_s <= 0.1, "within 1 % from t = {converged_s} s on");
        assert!(within(&result.estimate));
        assert!(result.position_error_m < 1e-3, "holds within a millimetre: {}", result.position_error_m);
    }

    /// The paper's mission with `[uncertainty]` appended.
    fn paper_with(uncertainty: &str) -> crate::mission::Mission {
        let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"));
        let text = std::fs::read_to_string(path).unwrap() + uncertainty;
        crate::mission::Mission::parse(&text, path).unwrap()
    }

    /// A vehicle 20 % heavier than its model hovers 0.2 g short of what its PD expects: the
    /// estimate must reach that, which only the mission's `[uncertainty]` lets it.
    #[test]
    fn the_projection_covers_the_model_error_the_mission_states() {
        let plain = paper_with("");
        let uncertain = paper_with("\n[uncertainty]\nmass_fraction = 0.2\ninertia_fraction = 0.3\n");
        let model = reference_model();
        let gains = plain.guidance.gains;
        let without = plain.guidance.discrete_gsmc(model.clone(), gains, 0.001, 0.01);
        let with = uncertain.guidance.discrete_gsmc(model.clone(), gains, 0.001, 0.01);
        assert_eq!(
            without.bound(),
            DiscreteGsmc::new(
                model.clone(),
                gains,
                0.001,
                0.01,
                &Vector6::new(0.6, 0.5, 0.4, 0.1, 0.08, 0.05),
                DiscreteSettings::default()
            )
            .bound()
        );
        let deficit = 0.2 * formation_physics::plant::GRAVITY_MPS2 / 1.2;
        assert!(without.bound()[2] < deficit, "the paper's bound alone: {}", without.bound()[2]);
        assert!(with.bound()[2] > 1.5 * 0.2 * formation_physics::plant::GRAVITY_MPS2, "{}", with.bound()[2]);
        // Fly it: a hover against the deficit (as a force on the 1 kg model), 100 Hz, 20 ms.
        let hover = hover_at_5_m;
        let heavy = |_t: f64| Wrench { force_n: Vector3::new(0.0, 0.0, -deficit), torque_nm: Vector3::zeros() };
        let run = |law: DiscreteGsmc| fly_law(law, 10_000, 20_000, &heavy, 5.0, 4.0, &hover);
        let (covered, clamped) = (run(with), run(without));
        assert!((covered.estimate[2] + deficit).abs() < 1e-3 * deficit, "estimate {}", covered.estimate[2]);
        assert!(covered.position_error_m < 1e-3, "with [uncertainty]: {} m", covered.position_error_m);
        assert!(clamped.position_error_m > 20.0 * covered.position_error_m, "without: {} m", clamped.position_error_m);
    }

    /// White velocity noise is measured by the innovations' lag-one product, and lengthens the
    /// estimate's time constant; the paper's smooth disturbance measures as no noise at all.
    #[test]
    fn the_law_measures_white_velocity_noise_and_no_noise_in_a_smooth_disturbance() {
        let model = reference_model();
        let bound = Vector6::new(0.6, 0.5, 0.4, 0.1, 0.08, 0.05);
        let paper = |t: f64| {
            let nu = Vector6::new(-0.6, 0.5, -0.4, -0.1, 0.08, -0.05) * t.cos();
            Wrench { force_n: Vector3::new(nu[0], nu[1], nu[2]), torque_nm: Vector3::new(nu[3], nu[4], nu[5]) }
        };
        let reference = moving_reference();
        for (sigma, period_us) in [(0.0, 1_000u64), (0.005, 1_000), (0.02, 10_000)] {
            let mut law = DiscreteGsmc::new(
                model.clone(),
                gains(1.0),
                0.001,
                period_us as f64 * 1e-6,
                &bound,
                Default::default(),
            );
            let r0 = reference(0.0);
            let mut plant = model.initial_state(r0.position_m, r0.attitude);
            let mut rng = formation_physics::rng::SplitMix64::new(5);
            let mut setpoint = (r0.position_m, mrp_principal(&r0.attitude));
            for k in 0..6_000u64 {
                let t_us = k * 1000;
                if t_us % period_us == 0 {
                    let mut seen = plant.body;
                    seen.velocity_mps += Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * sigma;
                    let c = law.command(t_us, &seen, t_us, |u| reference(u as f64 * 1e-6));
                    setpoint = (c.position_m, c.attitude_mrp);
                }
                model.step(&mut plant, &setpoint.0, &setpoint.1, &paper(t_us as f64 * 1e-6), 0.001);
            }
            let measured = law.measured_velocity_noise_mps();
            if sigma == 0.0 {
                assert!(measured < 1e-4, "a smooth disturbance measured as {measured} m/s of noise");
            } else {
                assert!((measured / sigma - 1.0).abs() < 0.15, "{sigma} m/s measured as {measured}");
            }
        }
    }

    #[test]
    fn without_the_prediction_10_ms_each_way_drive_the_rotors_into_their_limits() {
        let reference = moving_reference();
        let paper = |t: f64| {
            let nu = Vector6::new(-0.6, 0.5, -0.4, -0.1, 0.08, -0.05) * t.cos();
            Wrench { force_n: Vector3::new(nu[0], nu[1], nu[2]), torque_nm: Vector3::new(nu[3], nu[4], nu[5]) }
        };
        let with = fly(DiscreteSettings::default(), 4_000, 20_000, &paper, 6.0, 3.0, &reference);
        let without = fly(
            DiscreteSettings { predict: false, ..DiscreteSettings::default() },
            4_000,
            20_000,
            &paper,
            6.0,
            3.0,
            &reference,
        );
        assert!(with.saturation < 0.01, "with the prediction: {} % at a limit", with.saturation * 100.0);
        assert!(with.position_error_m < 2e-3, "with the prediction: {} m", with.position_error_m);
        // The acceptance bound is 1 % of the time at a limit; without the prediction the
        // measured figure is 3.8 %, and the error three times larger.
        assert!(without.saturation > 0.02, "without: {} % at a limit", without.saturation * 100.0);
        assert!(without.position_error_m > 2.0 * with.position_error_m, "without: {} m", without.position_error_m);
    }
}
