//! One physics step of the vehicle under its onboard control: the paper's PD flies a live
//! Offboard stream, the hold controller flies HOLD, LAND and a stale stream's hold, and a
//! disarmed vehicle's rotors are commanded to zero. The SITL's world calls this and nothing
//! else to move a vehicle, so tests that call it fly exactly what the SITL flies.

use crate::autopilot::Control;
use crate::flight_control::PdGains;
use crate::hold::hold_wrench;
use crate::plant::Wrench;
use crate::vehicle::{StepReport, VehicleModel, VehicleState};

/// Steps `state` by `dt_s` from `now_us` under `control`, with the PD gains in effect `pd` and
/// the external `disturbance` held over the step.
pub fn fly(
    model: &VehicleModel,
    pd: &PdGains,
    state: &mut VehicleState,
    control: &Control,
    now_us: u64,
    disturbance: &Wrench,
    dt_s: f64,
) -> StepReport {
    match control {
        Control::Idle => model.apply_wrench(state, Wrench::default(), disturbance, dt_s),
        Control::Pd { position_m, mrp } => model.step_with_gains(state, pd, position_m, mrp, disturbance, dt_s),
        Control::Hold(reference) => {
            let wrench =
                hold_wrench(&model.hold_gains, &model.mass, &mut state.hold, &state.body, reference, now_us, dt_s);
            model.apply_wrench(state, wrench, disturbance, dt_s)
        }
    }
}
