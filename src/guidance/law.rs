//! The law one vehicle is flown with, built once from the mission's [`GuidanceMode`] (the only
//! place that choice is matched) and used alike by `simulate`, its link model and the daemon:
//! the paper's GSMC, the discrete-time GSMC with its memory (MATH.md section 9), or the PD
//! alone. One entry, `Law::command`, answers a sample; the rest keeps `discrete-gsmc`'s
//! memory in step with what the vehicle was really sent.

use formation_physics::plant::RigidBodyState;
use formation_physics::vehicle::VehicleModel;

use super::discrete::DiscreteGsmc;
use super::{command, pd_only, Command, GuidanceGains, GuidanceMode};
use crate::mission::Mission;
use crate::shaper::Reference;

/// A sample's time and its answer's effect time, vehicle clock, µs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleTiming {
    /// The sample's `time_usec`.
    pub sample_us: u64,
    /// The sample's time plus the loop delay estimate and the companion's holding of it.
    pub effect_us: u64,
}

/// The vehicle model `discrete-gsmc` predicts with, and the physics step it is stepped at, s.
#[derive(Debug, Clone, Copy)]
pub struct Predictor<'a> {
    /// The vehicle's inner loop: PD, allocation, rotors, rigid body.
    pub(crate) model: &'a VehicleModel,
    /// The vehicle's physics step, s (every time the law works in is rounded to it).
    pub(crate) dt_s: f64,
}

/// One vehicle's law, with its memory.
#[derive(Debug, Clone)]
pub enum Law {
    /// The paper's GSMC (MATH.md section 5): no memory.
    Gsmc(GuidanceGains),
    /// The discrete-time GSMC: commands in flight, prediction, disturbance estimate.
    Discrete(Box<DiscreteGsmc>),
    /// The PD alone, commanded the reference.
    PdOnly,
}

impl<'a> Predictor<'a> {
    /// The predictor of `model` stepped every `dt_s`.
    pub fn new(model: &'a VehicleModel, dt_s: f64) -> Predictor<'a> {
        Predictor { model, dt_s }
    }
}

impl Law {
    /// The law `mode` of `mission` for one vehicle, with `gains`, answering samples every
    /// `period_s`; `discrete-gsmc` predicts with `predictor` and the mission's disturbance
    /// bounds and estimator time constant. Without a predictor (a model that did not build)
    /// `discrete-gsmc` is flown as the paper's law rather than not at all.
    pub fn from_mission(
        mission: &Mission,
        mode: GuidanceMode,
        gains: GuidanceGains,
        period_s: f64,
        predictor: Option<Predictor<'_>>,
    ) -> Law {
        match (mode, predictor) {
            (GuidanceMode::Gsmc, _) | (GuidanceMode::DiscreteGsmc, None) => Law::Gsmc(gains),
            (GuidanceMode::PdOnly, _) => Law::PdOnly,
            (GuidanceMode::DiscreteGsmc, Some(p)) => {
                Law::Discrete(Box::new(mission.guidance.discrete_gsmc(p.model.clone(), gains, p.dt_s, period_s)))
            }
        }
    }

    /// The command answering `state`, with `flown` the reference at the sample and, for
    /// `discrete-gsmc` given the sample's `timing`, `reference_at(t_us)` the reference at vehicle
    /// time `t_us` (it evaluates the law at the command's effect). Without a timing
    /// `discrete-gsmc` has nothing to predict over and answers as the paper's law.
    pub fn command(
        &mut self,
        flown: &Reference,
        state: &RigidBodyState,
        timing: Option<SampleTiming>,
        reference_at: impl Fn(u64) -> Reference,
    ) -> Command {
        match (self, timing) {
            (Law::Discrete(law), Some(t)) => law.command(t.sample_us, state, t.effect_us, reference_at),
            (Law::Discrete(law), None) => command(flown, state, law.gains()),
            (Law::Gsmc(gains), _) => command(flown, state, gains),
            (Law::PdOnly, _) => pd_only(flown, state),
        }
    }

    /// A command sent in place of the law's, acting from `timing`'s effect (a bounded
    /// fallback, or what the PX4 route flies: the reference attitude, not the law's `p̄`):
    /// `discrete-gsmc` must know it is in flight and predicts with it.
    pub(crate) fn sent_instead(&mut self, command: &Command, timing: Option<SampleTiming>) {
        if let (Law::Discrete(law), Some(t)) = (self, timing) {
            law.record(t.effect_us, command);
        }
    }

    /// The state the last command was computed for: `discrete-gsmc`'s prediction at its
    /// effect; `None` for the laws that evaluate the sample itself.
    pub(crate) fn prediction(&self) -> Option<RigidBodyState> {
        match self {
            Law::Discrete(law) => law.prediction().map(|(_, body)| *body),
            Law::Gsmc(_) | Law::PdOnly => None,
        }
    }

    /// Carries `discrete-gsmc`'s prediction on to the next sample, expected at
    /// `next_sample_us` ([`DiscreteGsmc::prepare`]); nothing for the laws without memory.
    pub fn prepare(&mut self, next_sample_us: u64) {
        if let Law::Discrete(law) = self {
            law.prepare(next_sample_us);
        }
    }

    /// How many physics steps `discrete-gsmc`'s prediction advanced by its linear map and by
    /// stepping the model (`None` for the laws without a prediction).
    pub fn predictor_steps(&self) -> Option<super::discrete::PredictorSteps> {
        match self {
            Law::Discrete(law) => Some(law.predictor_steps()),
            Law::Gsmc(_) | Law::PdOnly => None,
        }
    }

    /// Forgets `discrete-gsmc`'s memory ([`DiscreteGsmc::reset`]): what it predicted and
    /// estimated is of before the vehicle's outage.
    pub(crate) fn reset(&mut self) {
        if let Law::Discrete(law) = self {
            law.reset();
        }
    }
}

#[cfg(test)]
mod tests {
    use formation_physics::vehicle::ActuatorModel;
    use nalgebra::{UnitQuaternion, Vector3};

    use super::*;
    use crate::shaper::expected_starts;

    fn mission() -> Mission {
        Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap()
    }

    /// The paper's vehicle 1 from its expected start, and a state 5 cm east and 0.1 rad of yaw
    /// off its reference at `t_s`.
    fn off_reference(mission: &Mission, t_s: f64) -> (crate::shaper::VehicleReference, RigidBodyState) {
        let starts = expected_starts(&mission.vehicles);
        let reference = mission.references(&starts).swap_remove(0);
        let r = reference.at(t_s);
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.1);
        (reference, RigidBodyState::at_rest(r.position_m + Vector3::new(0.05, 0.0, 0.0), r.attitude * yaw))
    }

    #[test]
    fn each_mode_builds_its_law_and_answers_as_it() {
        let m = mission();
        let gains = m.guidance.gains;
        let model = VehicleModel::reference(ActuatorModel::Rotors);
        let predictor = Some(Predictor { model: &model, dt_s: 0.001 });
        let (reference, state) = off_reference(&m, 2.0);
        let r = reference.at(2.0);
        let at = |t_us: u64| reference.at(t_us as f64 * 1e-6);
        let timing = Some(SampleTiming { sample_us: 2_000_000, effect_us: 2_020_000 });

        let mut gsmc = Law::from_mission(&m, GuidanceMode::Gsmc, gains, 0.01, predictor);
        assert_eq!(gsmc.command(&r, &state, timing, at), command(&r, &state, &gains));
        let mut pd = Law::from_mission(&m, GuidanceMode::PdOnly, gains, 0.01, predictor);
        assert_eq!(pd.command(&r, &state, timing, at), pd_only(&r, &state));
        // Without a model to predict with, discrete-gsmc is flown as the paper's law.
        let unpredicted = Law::from_mission(&m, GuidanceMode::DiscreteGsmc, gains, 0.01, None);
        assert!(matches!(unpredicted, Law::Gsmc(g) if g == gains));

        let mut discrete = Law::from_mission(&m, GuidanceMode::DiscreteGsmc, gains, 0.01, predictor);
        let mut direct = m.guidance.discrete_gsmc(model.clone(), gains, 0.001, 0.01);
        let ours = discrete.command(&r, &state, timing, at);
        assert_eq!(ours, direct.command(2_000_000, &state, 2_020_000, at));
        // Evaluated 20 ms on, at the effect: not the paper's law at the sample.
        assert!((ours.position_m - command(&r, &state, &gains).position_m).norm() > 1e-6);
        assert_eq!(discrete.prediction().map(|s| s.position_m), direct.prediction().map(|(_, s)| s.position_m));
        // A sample without its timing: the paper's law with the law's own gains.
        assert_eq!(discrete.command(&r, &state, None, at), command(&r, &state, &gains));
        assert_eq!(gsmc.prediction(), None);
    }

    #[test]
    fn a_command_sent_instead_is_what_discrete_gsmc_predicts_with() {
        let m = mission();
        let model = VehicleModel::reference(ActuatorModel::Rotors);
        let predictor = Some(Predictor { model: &model, dt_s: 0.001 });
        let (reference, state) = off_reference(&m, 1.0);
        let r = reference.at(1.0);
        let at = |t_us: u64| reference.at(t_us as f64 * 1e-6);
        let mut law = Law::from_mission(&m, GuidanceMode::DiscreteGsmc, m.guidance.gains, 0.01, predictor);
        let mut other = law.clone();
        let first = Some(SampleTiming { sample_us: 1_000_000, effect_us: 1_010_000 });
        let ours = law.command(&r, &state, first, at);
        other.command(&r, &state, first, at);
        // One of the two is told its vehicle flies 1 m higher from 10 ms on: by the next
        // command's effect, 50 ms later, its prediction is 0.7 mm higher.
        let higher = Command { position_m: ours.position_m + Vector3::new(0.0, 0.0, 1.0), ..ours };
        other.sent_instead(&higher, first);
        let next = Some(SampleTiming { sample_us: 1_010_000, effect_us: 1_060_000 });
        let (a, b) = (law.command(&r, &state, next, at), other.command(&r, &state, next, at));
        let (pa, pb) = (law.prediction().unwrap(), other.prediction().unwrap());
        assert!(pb.position_m.z - pa.position_m.z > 5e-4, "predicted {} and {}", pa.position_m.z, pb.position_m.z);
        // r̄ is built on the predicted position: 36 mm higher.
        assert!(b.position_m.z - a.position_m.z > 0.01, "commanded {} and {}", a.position_m.z, b.position_m.z);
        // Reset, the memory is gone: the next sample is answered as by a law built anew.
        let mut fresh = Law::from_mission(&m, GuidanceMode::DiscreteGsmc, m.guidance.gains, 0.01, predictor);
        law.reset();
        let third = Some(SampleTiming { sample_us: 1_020_000, effect_us: 1_040_000 });
        let anew = fresh.command(&r, &state, third, at);
        assert_eq!(law.command(&r, &state, third, at), anew);
        assert_ne!(other.command(&r, &state, third, at), anew, "without the reset, its memory counts");
    }
}
