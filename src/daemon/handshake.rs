//! The handshake before arming: what each vehicle is (HEARTBEAT's autopilot and type,
//! AUTOPILOT_VERSION's `flight_sw_version`, asked for with MAV_CMD_REQUEST_MESSAGE), and the
//! parameters its route needs, read with PARAM_REQUEST_READ (bounded retries); then, pure, the
//! decision: the route each vehicle is flown by, or every reason to refuse it.
//!
//! - `autopilot = "formation"`: `FMT_PROTO` must answer (≥ 1: it flies the setpoint pair with
//!   the paper's PD), and the PD gains, mass, inertia and rotor figures the law inverts and
//!   predicts with must equal the mission's to float32 rounding (one unit in the last place).
//! - `autopilot = "px4"`: HEARTBEAT must say PX4; `CA_ROTOR_COUNT` and each rotor's
//!   `CA_ROTORn_*` must answer and span all six wrench axes; they give the route's thrust
//!   normalisation ([`super::control::route`]), and hovering at the mission's mass in the
//!   vehicle's start or final attitude may take at most `MAX_HOVER_SHARE` of the clamp on each
//!   body axis. `CA_AIRFRAME` must be an allocation of rotors alone (0 or 7);
//!   `COM_OBL_RC_ACT` must not end in Return without RC (0 to 3, unless
//!   `px4.allow_rtl_on_offboard_loss`) nor stop the motors (6, 7); the guidance rate may not
//!   exceed the estimator's, `1e6 / EKF2_PREDICT_US` Hz. A parameter of the wrong type or an
//!   unannounced byte-wise INT32 is named as such (docs/PX4.md "The handshake").
//! - ArduPilot (HEARTBEAT autopilot 3) is refused on either route.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavAutopilot;
use nalgebra::Vector3;

use super::control::route::{px4_normalisation, CaRotor, Px4Hover, Px4Route, Route};
use crate::link::codec::{Heartbeat, ParamReport, VehicleCommand};
use crate::link::params::{
    version_text, ParamTypeError, ParamValue, AUTOPILOT_VERSION_MESSAGE_ID, PARAM_ENCODE_BYTEWISE,
};
use crate::link::VehicleLink;
use crate::mission::{AutopilotKind, Mission};
use crate::open_loop::ReferenceMotion;

/// Tries of a parameter read (the first and the retries).
pub(crate) const PARAM_TRIES: u32 = 3;
/// Wait for the answers of one try.
pub(crate) const PARAM_TRY_TIMEOUT: Duration = Duration::from_millis(500);
/// How long AUTOPILOT_VERSION may take after its request was accepted.
const VERSION_TIMEOUT: Duration = Duration::from_millis(500);
/// PX4 allows at most this many rotors (`CA_ROTOR0` … `CA_ROTOR11`).
pub(crate) const PX4_MAX_ROTORS: usize = 12;
/// The `CA_ROTORn_*` fields, in [`CaRotor`] order.
const ROTOR_FIELDS: [&str; 8] = ["PX", "PY", "PZ", "AX", "AY", "AZ", "CT", "KM"];
/// The largest share of the `thrust_body` clamp (±1 on each body axis) hovering may take on
/// the PX4 route: the rest is the position PD's and the law's switching term's, and the paper's
/// climb and switching took up to 0.08 more on this project's hexacopter (docs/PX4.md).
pub(crate) const MAX_HOVER_SHARE: f64 = 0.8;
/// The PX4 route's parameters besides the rotors' `CA_ROTORn_*`.
const PX4_SCALARS: [&str; 6] =
    ["CA_AIRFRAME", "CA_ROTOR_COUNT", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "EKF2_PREDICT_US", "NAV_DLL_ACT"];
/// PX4's `COM_OBL_RC_ACT` for Hold mode, the offboard-loss action the route asks for.
pub(crate) const PX4_OFFBOARD_LOSS_HOLD: i32 = 5;
/// What docs/PX4.md's checklist sets on a real PX4 that the built-in SITL as PX4 also has:
/// `fly --sitl` boots its PX4 vehicles with these (before the operator's `--px4-param`s), so
/// that it flies out of the box while `formation sitl --autopilot px4` serves PX4's defaults.
const PX4_CHECKLIST_PARAMS: [&str; 1] = ["COM_OBL_RC_ACT=5"];
/// `FMT_PROTO` of the first wire contract: the setpoint pair flown by the paper's PD.
pub(crate) const WIRE_CONTRACT_VERSION: i32 = 1;

/// What the handshake learnt of one vehicle.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct HandshakeFacts {
    /// Its name (its system id; `NAME/ID` on a mission's network).
    pub(crate) vehicle: crate::mission::VehicleName,
    /// Its last heartbeat.
    pub(crate) heartbeat: Option<Heartbeat>,
    /// AUTOPILOT_VERSION's `flight_sw_version` and `capabilities`.
    pub(crate) version: Option<(u32, u64)>,
    /// Each parameter asked for that was answered: its value, or `None` for PARAM_ERROR.
    pub(crate) params: BTreeMap<String, Option<ParamReport>>,
}

impl HandshakeFacts {
    /// "vehicle 2 (PX4 1.15.0; HEARTBEAT autopilot MAV_AUTOPILOT_PX4 (12), type
    /// MAV_TYPE_HEXAROTOR (13))".
    pub(crate) fn describe(&self) -> String {
        let firmware = match self.heartbeat.map(|h| h.autopilot) {
            Some(MavAutopilot::MAV_AUTOPILOT_PX4) => "PX4",
            Some(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA) => "ArduPilot",
            _ => "autopilot",
        };
        let version = self.version.map_or("version unknown".to_owned(), |(v, _)| version_text(v));
        let heartbeat = match self.heartbeat {
            Some(h) => format!(
                "HEARTBEAT autopilot {:?} ({}), type {:?} ({})",
                h.autopilot, h.autopilot as u32, h.mav_type, h.mav_type as u32
            ),
            None => "no HEARTBEAT".to_owned(),
        };
        format!("vehicle {} ({firmware} {version}; {heartbeat})", self.vehicle)
    }

    /// Whether the vehicle's AUTOPILOT_VERSION announced the byte-wise INT32 encoding.
    fn bytewise(&self) -> bool {
        self.version.is_some_and(|(_, capabilities)| capabilities & PARAM_ENCODE_BYTEWISE != 0)
    }

    /// Parameter `id` decoded, `Err` saying how it did not answer.
    fn param(&self, id: &str) -> Result<ParamValue, &'static str> {
        self.report(id).map(|report| report.decoded(self.bytewise()))
    }

    fn report(&self, id: &str) -> Result<&ParamReport, &'static str> {
        match self.params.get(id) {
            Some(Some(report)) => Ok(report),
            Some(None) => Err("PARAM_ERROR: no such parameter"),
            None => Err("no PARAM_VALUE"),
        }
    }

    /// Parameter `id` as the INT32 PX4 defines it, or what is wrong with it.
    fn int32(&self, id: &str) -> Result<i32, ParamProblem> {
        let report = self.report(id).map_err(ParamProblem::Unanswered)?;
        report.int32(self.bytewise()).map_err(ParamProblem::Type)
    }

    /// Parameter `id` as the REAL32 PX4 defines it, or what is wrong with it.
    fn real32(&self, id: &str) -> Result<f32, ParamProblem> {
        let report = self.report(id).map_err(ParamProblem::Unanswered)?;
        report.real32().map_err(ParamProblem::Type)
    }
}

/// Why a parameter the route needs cannot be read.
#[derive(Debug, Clone, Copy, PartialEq)]
enum ParamProblem {
    /// No PARAM_VALUE (how: PARAM_ERROR or silence).
    Unanswered(&'static str),
    /// A PARAM_VALUE of the wrong type or encoding.
    Type(ParamTypeError),
}

impl ParamProblem {
    /// The sentence naming vehicle `who`, parameter `id` and, when it did not answer, what
    /// the route needs it for.
    fn sentence(&self, who: &str, id: &str, needed_for: &str) -> String {
        match self {
            ParamProblem::Unanswered(how) => format!("{who} does not answer {id} ({how}), {needed_for}"),
            ParamProblem::Type(e) => format!("{who}: {id}: {e}"),
        }
    }
}

/// The parameters a route reads.
pub(crate) fn wanted(kind: AutopilotKind) -> Vec<String> {
    match kind {
        AutopilotKind::Formation => {
            std::iter::once("FMT_PROTO".to_owned()).chain(formation_figures_ids().map(str::to_owned)).collect()
        }
        AutopilotKind::Px4 => {
            let mut ids: Vec<String> = PX4_SCALARS.map(String::from).into();
            for k in 0..PX4_MAX_ROTORS {
                ids.extend(ROTOR_FIELDS.iter().map(|f| format!("CA_ROTOR{k}_{f}")));
            }
            ids
        }
    }
}

fn formation_figures_ids() -> impl Iterator<Item = &'static str> {
    FORMATION_FIGURES.iter().map(|(id, _)| *id)
}

/// Each `FMT_*` figure and its mission key.
const FORMATION_FIGURES: [(&str, &str); 19] = [
    ("FMT_K1_X", "flight_control.k1[0]"),
    ("FMT_K1_Y", "flight_control.k1[1]"),
    ("FMT_K1_Z", "flight_control.k1[2]"),
    ("FMT_K2_X", "flight_control.k2[0]"),
    ("FMT_K2_Y", "flight_control.k2[1]"),
    ("FMT_K2_Z", "flight_control.k2[2]"),
    ("FMT_K3_X", "flight_control.k3[0]"),
    ("FMT_K3_Y", "flight_control.k3[1]"),
    ("FMT_K3_Z", "flight_control.k3[2]"),
    ("FMT_K4_X", "flight_control.k4[0]"),
    ("FMT_K4_Y", "flight_control.k4[1]"),
    ("FMT_K4_Z", "flight_control.k4[2]"),
    ("FMT_MASS", "airframe.mass_kg"),
    ("FMT_IXX", "airframe.inertia_diag_kgm2[0]"),
    ("FMT_IYY", "airframe.inertia_diag_kgm2[1]"),
    ("FMT_IZZ", "airframe.inertia_diag_kgm2[2]"),
    ("FMT_ROT_TAU", "airframe.rotor_time_constant_s"),
    ("FMT_ROT_FMIN", "airframe.rotor_min_thrust_n"),
    ("FMT_ROT_FMAX", "airframe.rotor_max_thrust_n"),
];

/// The mission's value of each [`FORMATION_FIGURES`] entry, in its order.
fn mission_figures(mission: &Mission) -> [f64; 19] {
    let (g, a) = (&mission.pd_gains, &mission.airframe);
    let j = &a.inertia_kgm2;
    [
        g.k1.x,
        g.k1.y,
        g.k1.z,
        g.k2.x,
        g.k2.y,
        g.k2.z,
        g.k3.x,
        g.k3.y,
        g.k3.z,
        g.k4.x,
        g.k4.y,
        g.k4.z,
        a.mass_kg,
        j[(0, 0)],
        j[(1, 1)],
        j[(2, 2)],
        a.rotor_time_constant_s,
        a.rotor_min_thrust_n,
        a.rotor_max_thrust_n,
    ]
}

/// Equal to float32 rounding: the vehicle's f32 within one unit in the last place of the
/// mission's value rounded to f32.
fn same_to_f32(vehicle: f32, mission: f64) -> bool {
    let mission = mission as f32;
    vehicle == mission || (vehicle - mission).abs() <= f32::EPSILON * mission.abs()
}

/// The route of vehicle `index` of `mission` from what the handshake learnt, or every reason
/// to refuse it (each a sentence naming the vehicle, what it is, the value and what to do).
/// `rate_hz` is the guidance rate the flight runs at (`guidance.rate_hz` or `--rate-hz`).
pub(crate) fn decide(
    mission: &Mission,
    index: usize,
    facts: &HandshakeFacts,
    rate_hz: f64,
) -> Result<Route, Vec<String>> {
    let who = facts.describe();
    if facts.heartbeat.is_some_and(|h| h.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA) {
        return Err(vec![format!(
            "{who} is ArduPilot, which has no route here: its Guided sub-modes are exclusive (the last \
             SET_POSITION_TARGET_* or SET_ATTITUDE_TARGET wins, so the position + attitude pair is not flown \
             together), it never reads SET_ATTITUDE_TARGET's thrust_body, and a 6-DoF frame needs a Lua \
             script; fly this mission with PX4 (autopilot = \"px4\") or this project's firmware"
        )]);
    }
    match mission.autopilot(index) {
        AutopilotKind::Formation => decide_formation(mission, index, facts, &who),
        AutopilotKind::Px4 => decide_px4(mission, index, facts, &who, rate_hz),
    }
}

fn decide_formation(mission: &Mission, index: usize, facts: &HandshakeFacts, who: &str) -> Result<Route, Vec<String>> {
    let key = format!("vehicles[{index}].autopilot");
    match facts.param("FMT_PROTO") {
        Ok(ParamValue::Int32(v)) if v >= WIRE_CONTRACT_VERSION => {}
        Ok(other) => {
            return Err(vec![format!(
                "{who}: FMT_PROTO = {other}, expected an INT32 ≥ {WIRE_CONTRACT_VERSION} (the position + \
                 attitude pair flown by the paper's PD); update the vehicle's firmware, or fly it with \
                 autopilot = \"px4\" ({key} or fly.autopilot)"
            )])
        }
        Err(how) => {
            return Err(vec![format!(
                "{who} does not answer FMT_PROTO ({how}): a stock autopilot, which flies neither the position + \
                 attitude setpoint pair nor the paper's PD the law inverts; fly it with autopilot = \"px4\" \
                 ({key}, fly.autopilot or fly --autopilot px4) if it is a fully actuated PX4, or load this \
                 project's firmware"
            )])
        }
    }
    let problems: Vec<String> = FORMATION_FIGURES
        .iter()
        .zip(mission_figures(mission))
        .filter_map(|(&(id, mission_key), want)| match facts.param(id) {
            Ok(ParamValue::Real32(got)) if same_to_f32(got, want) => None,
            Ok(got) => Some(format!(
                "{who}: {id} = {got} on the vehicle, {want} in the mission ({mission_key}): the law would \
                 invert a loop the vehicle does not fly; fix {mission_key} or set {id} to {want} on the vehicle \
                 (disarmed), or fly it with autopilot = \"px4\" ({key})"
            )),
            Err(how) => Some(format!(
                "{who} does not answer {id} ({how}), which the law needs ({mission_key} = {want}); check the \
                 vehicle's firmware, or fly it with autopilot = \"px4\" ({key})"
            )),
        })
        .collect();
    if problems.is_empty() {
        Ok(Route::Pair)
    } else {
        Err(problems)
    }
}

fn decide_px4(
    mission: &Mission,
    index: usize,
    facts: &HandshakeFacts,
    who: &str,
    rate_hz: f64,
) -> Result<Route, Vec<String>> {
    if facts.heartbeat.is_some_and(|h| h.autopilot != MavAutopilot::MAV_AUTOPILOT_PX4) {
        return Err(vec![format!("{who}: autopilot = \"px4\" needs a PX4 autopilot (HEARTBEAT autopilot 12)")]);
    }
    let mut problems: Vec<String> = px4_airframe(facts, who).into_iter().collect();
    problems.extend(px4_offboard_loss(mission, facts, who));
    problems.extend(px4_loss_timeout(mission, facts, who, rate_hz));
    problems.extend(px4_gcs_loss(facts, who));
    let odometry_hz = px4_odometry_rate(facts, who, rate_hz).unwrap_or_else(|problem| {
        problems.push(problem);
        None
    });
    let rotors = px4_rotor_count(facts, who).and_then(|count| ca_rotors(facts, count, who));
    let route = match rotors {
        Ok(rotors) => px4_route(mission, index, &rotors, who).map_err(|problem| vec![problem]),
        Err(p) => Err(p),
    };
    match route {
        Ok(Route::Px4(mut route)) if problems.is_empty() => {
            route.hover.odometry_hz = odometry_hz;
            Ok(Route::Px4(route))
        }
        Ok(route) if problems.is_empty() => Ok(route),
        Ok(_) => Err(problems),
        Err(mut p) => {
            problems.append(&mut p);
            Err(problems)
        }
    }
}

/// `CA_AIRFRAME` must select an allocation the route's normalisation describes: 0
/// (Multirotor) or 7 (Motors 6DOF), both rotors only from `CA_ROTORn_*` with roll, pitch and
/// yaw normalised (`ActuatorEffectivenessMultirotor`, `ActuatorEffectivenessUUV`). 9 (Custom)
/// leaves the torque unnormalised and adds servos, 8 tilts its rotors in flight.
fn px4_airframe(facts: &HandshakeFacts, who: &str) -> Option<String> {
    match facts.int32("CA_AIRFRAME") {
        Ok(0 | 7) => None,
        Ok(value) => Some(format!(
            "{who}: CA_AIRFRAME = {value} ({}), which the PX4 route cannot fly: it computes PX4's allocation of \
             rotors alone, CA_AIRFRAME 0 (Multirotor) or 7 (Motors 6DOF); set CA_AIRFRAME 0 with the rotors' \
             geometry in CA_ROTORn_*",
            px4_airframe_name(value)
        )),
        Err(p) => Some(p.sentence(who, "CA_AIRFRAME", "which says whether PX4 allocates by CA_ROTORn_*")),
    }
}

/// PX4 1.14's `CA_AIRFRAME` names (control_allocator/module.yaml).
fn px4_airframe_name(value: i32) -> &'static str {
    const NAMES: [&str; 11] = [
        "Multirotor",
        "Fixed-wing",
        "Standard VTOL",
        "Tiltrotor VTOL",
        "Tailsitter VTOL",
        "Rover (Ackermann)",
        "Rover (Differential)",
        "Motors (6DOF)",
        "Multirotor with Tilt",
        "Custom",
        "Helicopter",
    ];
    usize::try_from(value).ok().and_then(|i| NAMES.get(i)).copied().unwrap_or("not one of PX4's")
}

/// What PX4 does when the stream pauses beyond `COM_OF_LOSS_T`, by `COM_OBL_RC_ACT`
/// (`Failsafe::fromOffboardLossActParam` and `FailsafeBase::getSelectedAction` in
/// src/modules/commander/failsafe/).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum OffboardLoss {
    /// Hold mode (5): each vehicle brakes and hovers where it is.
    Hold,
    /// Land mode (4): each vehicle lands where it is.
    Land,
    /// Return mode, directly (3) or through a manual mode (0 Position, 1 Altitude, 2
    /// Stabilized), which a lost RC turns into `NAV_RCL_ACT`'s action (2, Return, by default;
    /// on PX4's main branch no RC at all does, `manualControlLossFallbackAction`): each vehicle
    /// climbs and flies home on its own, across the others' paths.
    Return(&'static str),
    /// Terminate (6) or Disarm (7): the motors stop in the air.
    MotorsStop(&'static str),
    /// Not one of PX4's values (PX4 flies it as 0).
    Unknown,
}

impl OffboardLoss {
    /// `COM_OBL_RC_ACT = value` as PX4 1.14–1.16 reads it.
    pub(crate) fn from_param(value: i32) -> OffboardLoss {
        match value {
            0 => OffboardLoss::Return("Position mode"),
            1 => OffboardLoss::Return("Altitude mode"),
            2 => OffboardLoss::Return("Stabilized"),
            3 => OffboardLoss::Return("Return mode"),
            4 => OffboardLoss::Land,
            5 => OffboardLoss::Hold,
            6 => OffboardLoss::MotorsStop("Terminate"),
            7 => OffboardLoss::MotorsStop("Disarm"),
            _ => OffboardLoss::Unknown,
        }
    }
}

/// `COM_OBL_RC_ACT` and `COM_OF_LOSS_T`: refused when a pause longer than `COM_OF_LOSS_T`
/// would send the vehicle home (unless `px4.allow_rtl_on_offboard_loss`), stop its motors in
/// the air, or is not PX4's; Land is flown and logged.
fn px4_offboard_loss(mission: &Mission, facts: &HandshakeFacts, who: &str) -> Vec<String> {
    let (timeout_s, action) = match (facts.real32("COM_OF_LOSS_T"), facts.int32("COM_OBL_RC_ACT")) {
        (Ok(t), Ok(a)) => (t, a),
        (t, a) => {
            let t = t
                .err()
                .map(|p| p.sentence(who, "COM_OF_LOSS_T", "the pause PX4 allows the stream before its failsafe"));
            let a = a.err().map(|p| p.sentence(who, "COM_OBL_RC_ACT", "what PX4 does when the stream pauses"));
            return t.into_iter().chain(a).collect();
        }
    };
    tracing::info!(vehicle = %facts.vehicle, "COM_OF_LOSS_T = {timeout_s} s, COM_OBL_RC_ACT = {action}");
    let fix = format!(
        "set COM_OBL_RC_ACT to {PX4_OFFBOARD_LOSS_HOLD} (Hold mode) on the vehicle (param set COM_OBL_RC_ACT \
         {PX4_OFFBOARD_LOSS_HOLD})"
    );
    let pause = format!("when the setpoint stream pauses beyond COM_OF_LOSS_T = {timeout_s} s");
    let refusal = match OffboardLoss::from_param(action) {
        OffboardLoss::Hold => None,
        OffboardLoss::Land => {
            tracing::warn!(vehicle = %facts.vehicle, "COM_OBL_RC_ACT = 4 (Land mode): {pause} the vehicle lands");
            None
        }
        OffboardLoss::Return(_) if mission.px4.allow_rtl_on_offboard_loss => {
            tracing::warn!(
                vehicle = %facts.vehicle,
                "COM_OBL_RC_ACT = {action}: {pause} the vehicle returns to launch (px4.allow_rtl_on_offboard_loss)"
            );
            None
        }
        OffboardLoss::Return(name) => {
            let how = if action == 3 {
                "returns to launch".to_owned()
            } else {
                format!(
                    "switches to {name}, a manual mode, which a lost RC turns into NAV_RCL_ACT's Return (default 2)"
                )
            };
            Some(format!(
                "{who}: COM_OBL_RC_ACT = {action} ({name}): {pause} PX4 {how}, and each vehicle climbs and flies home \
                 on its own, across the formation; {fix}, or accept it with px4.allow_rtl_on_offboard_loss = true"
            ))
        }
        OffboardLoss::MotorsStop(name) => {
            Some(format!("{who}: COM_OBL_RC_ACT = {action} ({name}): {pause} the motors stop in the air; {fix}"))
        }
        OffboardLoss::Unknown => Some(format!(
            "{who}: COM_OBL_RC_ACT = {action}, not one of PX4's 0 to 7 (PX4 flies it as 0, Position mode); {fix}"
        )),
    };
    refusal.into_iter().collect()
}

/// Setpoint periods a `COM_OF_LOSS_T` must span at least: shorter, a few late or lost frames of
/// a healthy stream would trip PX4's failsafe.
const MIN_LOSS_TIMEOUT_PERIODS: f64 = 5.0;

/// `COM_OF_LOSS_T` against the mission: PX4 flies the last setpoint open loop that long when
/// the stream stops (docs/PX4.md, "A paused stream"), so a vehicle cut at the mission's worst
/// instant travels about `v T + ½ a T²` before its failsafe (src/open_loop.rs). Refused beyond
/// `px4.max_open_loop_drift_m`, naming the longest timeout within it; refused as well when that
/// timeout is shorter than [`MIN_LOSS_TIMEOUT_PERIODS`] setpoint periods (the mission is too fast
/// for the bound at this rate). Unanswered or mistyped, [`px4_offboard_loss`] has said so.
fn px4_loss_timeout(mission: &Mission, facts: &HandshakeFacts, who: &str, rate_hz: f64) -> Option<String> {
    // Said as the vehicle's f32 (0.08, not 0.07999999821186066), computed in f64.
    let said = facts.real32("COM_OF_LOSS_T").ok()?;
    let timeout_s = f64::from(said);
    let bound_m = mission.px4.max_open_loop_drift_m;
    let motion = ReferenceMotion::of_mission(mission);
    let worst = motion.worst_drift(timeout_s)?;
    if worst.drift_m <= bound_m {
        tracing::info!(
            vehicle = %facts.vehicle,
            "COM_OF_LOSS_T = {said} s: a stream cut moves a vehicle at most {:.3} m before PX4's failsafe \
             (px4.max_open_loop_drift_m = {bound_m} m)",
            worst.drift_m
        );
        return None;
    }
    let longest_s = motion.longest_hold_within(bound_m, timeout_s);
    let shortest_s = MIN_LOSS_TIMEOUT_PERIODS / rate_hz;
    let cut = format!(
        "{who}: COM_OF_LOSS_T = {said} s: PX4 flies the last setpoint open loop that long when the stream \
         stops, and at this mission's worst instant for it (vehicle {} at t = {:.2} s, {:.2} m/s) that carries \
         a vehicle about {:.2} m before its failsafe, beyond px4.max_open_loop_drift_m = {bound_m} m",
        worst.vehicle, worst.t_s, worst.speed_mps, worst.drift_m
    );
    Some(if longest_s + 1e-9 >= shortest_s {
        format!(
            "{cut}; set COM_OF_LOSS_T to {longest_s:.2} s or less on the vehicle (param set COM_OF_LOSS_T \
             {longest_s:.2}), or raise px4.max_open_loop_drift_m"
        )
    } else {
        format!(
            "{cut}; within it COM_OF_LOSS_T would be {longest_s:.2} s, under {MIN_LOSS_TIMEOUT_PERIODS} setpoint \
             periods at {rate_hz} Hz ({shortest_s:.3} s), which a healthy stream's late frames would trip: slow \
             the mission (formation.t1_s...), fly at a higher rate, or raise px4.max_open_loop_drift_m"
        )
    })
}

/// The `COM_OF_LOSS_T` a SITL PX4 vehicle boots with for `mission` (`fly --sitl --autopilot px4`
/// and the tests' PX4 vehicles): the longest within `px4.max_open_loop_drift_m`, at most PX4's
/// default of 1 s.
pub fn px4_loss_timeout_for(mission: &Mission) -> f64 {
    ReferenceMotion::of_mission(mission)
        .longest_hold_within(mission.px4.max_open_loop_drift_m, PX4_DEFAULT_LOSS_TIMEOUT_S)
}

/// PX4's `COM_OF_LOSS_T` default (commander_params.c), s.
const PX4_DEFAULT_LOSS_TIMEOUT_S: f64 = 1.0;

/// The PX4 parameters of docs/PX4.md's checklist, `NAME=VALUE`, as `formation sitl --px4-param`
/// takes them: Hold on offboard loss, and the mission's `COM_OF_LOSS_T`.
pub fn px4_checklist_params(mission: &Mission) -> Vec<String> {
    let mut params: Vec<String> = PX4_CHECKLIST_PARAMS.iter().map(|p| p.to_string()).collect();
    params.push(format!("COM_OF_LOSS_T={:.2}", px4_loss_timeout_for(mission)));
    params
}

/// The guidance rate against the vehicle's estimator: PX4 publishes a new state every
/// `EKF2_PREDICT_US` (ekf2_params.c, 10000 µs by default), so ODOMETRY above `1e6 /
/// EKF2_PREDICT_US` Hz repeats states and the law would act on stale ones: refused, not flown
/// slower, since the law's gains and predictor were sized for the mission's rate. A vehicle
/// that does not answer is flown and logged (this project's SITL before it had the parameter).
fn px4_odometry_rate(facts: &HandshakeFacts, who: &str, rate_hz: f64) -> Result<Option<f64>, String> {
    let period_us = match facts.int32("EKF2_PREDICT_US") {
        Ok(us) if us > 0 => us,
        Ok(us) => return Err(format!("{who}: EKF2_PREDICT_US = {us}, expected a period from 1000 to 20000 µs")),
        Err(ParamProblem::Unanswered(how)) => {
            tracing::warn!(
                vehicle = %facts.vehicle,
                "EKF2_PREDICT_US: {how}: the vehicle's ODOMETRY rate is unknown, flown at {rate_hz} Hz"
            );
            return Ok(None);
        }
        Err(ParamProblem::Type(e)) => return Err(format!("{who}: EKF2_PREDICT_US: {e}")),
    };
    let odometry_hz = 1e6 / f64::from(period_us);
    tracing::info!(vehicle = %facts.vehicle, "EKF2_PREDICT_US = {period_us} µs: ODOMETRY at up to {odometry_hz} Hz");
    // Equal rates pass whatever the rounding of 1e6 / period.
    if rate_hz <= odometry_hz * (1.0 + 1e-9) {
        return Ok(Some(odometry_hz));
    }
    let needed_us = (1e6 / rate_hz).floor();
    Err(format!(
        "{who}: EKF2_PREDICT_US = {period_us} µs: PX4's estimator, and so its ODOMETRY, runs at {odometry_hz} Hz, \
         below the guidance rate {rate_hz} Hz: the law would act on repeated states; fly at {odometry_hz} Hz \
         (guidance.rate_hz or --rate-hz) or set EKF2_PREDICT_US to at most {needed_us} µs on the vehicle (a multiple \
         of its IMU interval, 4000 for 250 Hz), and stream ODOMETRY at that rate"
    ))
}

/// `NAV_DLL_ACT`, what PX4 does when no ground station's heartbeat (`MAV_TYPE_GCS`) has come
/// for `COM_DL_LOSS_T`: the companion is none (it is `MAV_TYPE_ONBOARD_CONTROLLER`), so any
/// value above 0 also keeps PX4 from arming without a ground station (`rcAndDataLinkCheck.cpp`),
/// logged; Return (2), Terminate (5) and Disarm (6) on a ground station's loss are refused as
/// the offboard-loss ones are. A vehicle that does not answer is flown (this project's SITL).
fn px4_gcs_loss(facts: &HandshakeFacts, who: &str) -> Option<String> {
    let action = match facts.int32("NAV_DLL_ACT") {
        Ok(0) | Err(ParamProblem::Unanswered(_)) => return None,
        Ok(a) => a,
        Err(ParamProblem::Type(e)) => return Some(format!("{who}: NAV_DLL_ACT: {e}")),
    };
    tracing::warn!(
        vehicle = %facts.vehicle,
        "NAV_DLL_ACT = {action}: PX4 arms only with a ground station's heartbeat, which the companion does not send"
    );
    let name = match action {
        2 => "Return mode: each vehicle climbs and flies home on its own, across the formation",
        5 => "Terminate: the motors stop in the air",
        6 => "Disarm: the motors stop in the air",
        _ => return None,
    };
    Some(format!(
        "{who}: NAV_DLL_ACT = {action} ({name}) when the ground station's heartbeat stops; set NAV_DLL_ACT to 0 \
         (Disabled) on the vehicle (param set NAV_DLL_ACT 0): the companion is not a ground station"
    ))
}

/// `CA_ROTOR_COUNT`, an INT32 from 1 to [`PX4_MAX_ROTORS`].
fn px4_rotor_count(facts: &HandshakeFacts, who: &str) -> Result<usize, Vec<String>> {
    match facts.int32("CA_ROTOR_COUNT") {
        Ok(n) if (1..=PX4_MAX_ROTORS as i32).contains(&n) => Ok(n as usize),
        Ok(n) => Err(vec![format!("{who}: CA_ROTOR_COUNT = {n}, expected 1 to {PX4_MAX_ROTORS}")]),
        Err(p) => Err(vec![p.sentence(
            who,
            "CA_ROTOR_COUNT",
            "which the PX4 route needs: it normalises thrust_body by PX4's control allocation (CA_ROTORn_*); use \
             a PX4 with a rotor airframe (CA_AIRFRAME 0), or autopilot = \"formation\" for this project's firmware",
        )]),
    }
}

/// The `count` rotors' `CA_ROTORn_*`, or which of them did not answer.
fn ca_rotors(facts: &HandshakeFacts, count: usize, who: &str) -> Result<Vec<CaRotor>, Vec<String>> {
    let mut rotors = Vec::with_capacity(count);
    let (mut missing, mut wrong) = (Vec::new(), Vec::new());
    for k in 0..count {
        let mut field = [0.0; 8];
        for (slot, name) in field.iter_mut().zip(ROTOR_FIELDS) {
            let id = format!("CA_ROTOR{k}_{name}");
            match facts.real32(&id) {
                Ok(value) => *slot = f64::from(value),
                Err(ParamProblem::Unanswered(how)) => missing.push(format!("{id} ({how})")),
                Err(ParamProblem::Type(e)) => wrong.push(format!("{who}: {id}: {e}")),
            }
        }
        rotors.push(CaRotor {
            position_m: Vector3::new(field[0], field[1], field[2]),
            axis: Vector3::new(field[3], field[4], field[5]),
            thrust_coefficient: field[6],
            moment_ratio: field[7],
        });
    }
    if !missing.is_empty() {
        wrong.push(format!("{who} does not answer {}: the PX4 route needs every rotor's geometry", missing.join(", ")));
    }
    if wrong.is_empty() {
        Ok(rotors)
    } else {
        Err(wrong)
    }
}

/// The PX4 route of vehicle `index` over `rotors`: refused when the geometry is not fully
/// actuated or when hovering at the mission's mass, in its start or final attitude, needs more
/// than `MAX_HOVER_SHARE` of the clamp on a body axis.
fn px4_route(mission: &Mission, index: usize, rotors: &[CaRotor], who: &str) -> Result<Route, String> {
    let normalisation = px4_normalisation(rotors)
        .map_err(|e| format!("{who}: {e}; the PX4 route needs a fully actuated airframe (e.g. PX4's omnicopter)"))?;
    let mass_kg = mission.airframe.mass_kg;
    let Some(vehicle) = mission.vehicles.get(index) else {
        return Err(format!(
            "{who}: vehicle index {index} is not in the mission's {} vehicles",
            mission.vehicles.len()
        ));
    };
    // The start and every leg's final attitude: the worst of them.
    let hover = mission
        .legs
        .iter()
        .map(|leg| {
            let end = leg.formation.final_attitude * leg.shape[index].attitude_in_formation;
            Px4Hover::new(mass_kg, &normalisation.thrust_per_n, &vehicle.initial_attitude, &end)
        })
        .max_by(|a, b| a.share().total_cmp(&b.share()))
        .expect("a mission has a leg");
    // A NaN share (a NaN mass) is refused too.
    let within = hover.share() <= MAX_HOVER_SHARE;
    if !within {
        let (t, unit) = (hover.thrust_body, normalisation.thrust_unit_n());
        return Err(format!(
            "{who}: hovering at the mission's mass (airframe.mass_kg = {mass_kg} kg) in its {} attitude needs \
             thrust_body ({:.3}, {:.3}, {:.3}), {:.3} of the clamp, beyond the PX4 route's {MAX_HOVER_SHARE} (one \
             normalised unit is {:.2} / {:.2} / {:.2} N along body x / y / z by PX4's allocation of its \
             CA_ROTORn_*): the rest would not hold the climb and the law's switching; check CA_ROTORn_CT and \
             airframe.mass_kg, or fly it with stronger rotors",
            hover.attitude.name(),
            t[0],
            t[1],
            t[2],
            hover.share(),
            unit.x,
            unit.y,
            unit.z
        ));
    }
    Ok(Route::Px4(Px4Route { mass_kg, k1: mission.pd_gains.k1, k2: mission.pd_gains.k2, normalisation, hover }))
}

/// Asks every vehicle for AUTOPILOT_VERSION and its route's parameters, all at once, and
/// collects what came back: each parameter is asked for again, up to [`PARAM_TRIES`] times
/// [`PARAM_TRY_TIMEOUT`] apart, until it is answered (a value or PARAM_ERROR).
pub(crate) async fn gather(mission: &Mission, links: &[VehicleLink]) -> Vec<HandshakeFacts> {
    let started = Instant::now();
    let mut versions = tokio::task::JoinSet::new();
    for link in links {
        versions.spawn(link.command(VehicleCommand::RequestMessage { message_id: AUTOPILOT_VERSION_MESSAGE_ID }));
    }
    let wanted: Vec<Vec<String>> = (0..links.len()).map(|i| wanted(mission.autopilot(i))).collect();
    for _ in 0..PARAM_TRIES {
        let unanswered = |link: &VehicleLink, ids: &[String]| -> Vec<String> {
            let state = link.state();
            ids.iter().filter(|id| state.params.get(*id).is_none_or(|r| r.at < started)).cloned().collect()
        };
        let mut waiting = false;
        for (link, ids) in links.iter().zip(&wanted) {
            let missing = unanswered(link, ids);
            waiting |= !missing.is_empty();
            link.request_params(&missing.iter().map(String::as_str).collect::<Vec<_>>());
        }
        if !waiting {
            break;
        }
        let deadline = Instant::now() + PARAM_TRY_TIMEOUT;
        while Instant::now() < deadline && links.iter().zip(&wanted).any(|(l, ids)| !unanswered(l, ids).is_empty()) {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
    // The version requests' answers; a refusal leaves the version unknown, no more.
    while versions.join_next().await.is_some() {}
    let deadline = Instant::now() + VERSION_TIMEOUT;
    while Instant::now() < deadline && links.iter().any(|l| l.state().autopilot_version.is_none()) {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    links
        .iter()
        .zip(&wanted)
        .map(|(link, ids)| {
            let state = link.state();
            HandshakeFacts {
                vehicle: link.vehicle_label(),
                heartbeat: state.heartbeat.map(|h| h.value),
                version: state.autopilot_version.map(|v| v.value),
                params: ids.iter().filter_map(|id| state.params.get(id).map(|r| (id.clone(), r.value))).collect(),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use formation_physics::frames::swap_vector;
    use mavlink::dialects::common::{MavParamType, MavState, MavType};

    use super::*;
    use crate::daemon::control::route::HoverAttitude;

    /// [`super::decide`] at 100 Hz, PX4's default estimator rate.
    fn decide(mission: &Mission, index: usize, facts: &HandshakeFacts) -> Result<Route, Vec<String>> {
        super::decide(mission, index, facts, 100.0)
    }
    use crate::link::codec::Px4Mode;

    fn mission() -> Mission {
        Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap()
    }

    fn facts(autopilot: MavAutopilot, params: &[(&str, ParamValue)]) -> HandshakeFacts {
        let report = |id: &str, value: ParamValue| {
            let mut raw = [0u8; 16];
            raw[..id.len()].copy_from_slice(id.as_bytes());
            let (value, kind) = match value {
                ParamValue::Real32(x) => (x, MavParamType::MAV_PARAM_TYPE_REAL32),
                ParamValue::Int32(i) => (f32::from_bits(i as u32), MavParamType::MAV_PARAM_TYPE_INT32),
                ParamValue::Other(_, x) => (x, MavParamType::MAV_PARAM_TYPE_UINT8),
            };
            ParamReport { id: raw, value, kind }
        };
        HandshakeFacts {
            vehicle: 2.into(),
            heartbeat: Some(Heartbeat {
                mode: Px4Mode::Hold,
                armed: false,
                custom_mode_enabled: true,
                status: MavState::MAV_STATE_STANDBY,
                mav_type: MavType::MAV_TYPE_HEXAROTOR,
                autopilot,
            }),
            version: Some(((4 << 24) | (5 << 16) | (1 << 8) | 0xFF, PARAM_ENCODE_BYTEWISE)),
            params: params.iter().map(|(id, v)| (id.to_string(), Some(report(id, *v)))).collect(),
        }
    }

    /// The paper's figures as a vehicle reports them, with `FMT_PROTO` 1.
    fn paper_params() -> Vec<(&'static str, ParamValue)> {
        let mut params = vec![("FMT_PROTO", ParamValue::Int32(1))];
        params.extend(
            FORMATION_FIGURES
                .iter()
                .zip(mission_figures(&mission()))
                .map(|((id, _), v)| (*id, ParamValue::Real32(v as f32))),
        );
        params
    }

    #[test]
    fn a_vehicle_with_the_missions_figures_flies_the_pair() {
        assert_eq!(decide(&mission(), 1, &facts(MavAutopilot::MAV_AUTOPILOT_PX4, &paper_params())), Ok(Route::Pair));
    }

    #[test]
    fn a_gain_that_differs_is_refused_with_both_values() {
        let mut params = paper_params();
        params.iter_mut().find(|(id, _)| *id == "FMT_K3_Y").unwrap().1 = ParamValue::Real32(4.5);
        let problems = decide(&mission(), 1, &facts(MavAutopilot::MAV_AUTOPILOT_PX4, &params)).unwrap_err();
        assert_eq!(problems.len(), 1);
        let text = &problems[0];
        assert!(text.starts_with("vehicle 2 (PX4 4.5.1; HEARTBEAT autopilot MAV_AUTOPILOT_PX4 (12), type MAV_TYPE_HEXAROTOR (13)): FMT_K3_Y = 4.5 on the vehicle, 3 in the mission (flight_control.k3[1])"), "{text}");
        assert!(text.contains("autopilot = \"px4\""), "{text}");
    }

    #[test]
    fn ardupilot_is_refused_on_either_route_with_the_reason() {
        for kind in [AutopilotKind::Formation, AutopilotKind::Px4] {
            let mut m = mission();
            m.set_autopilot(kind);
            let problems =
                decide(&m, 0, &facts(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, &paper_params())).unwrap_err();
            assert!(
                problems[0].contains("ArduPilot 4.5.1")
                    && problems[0].contains("thrust_body")
                    && problems[0].contains("Lua"),
                "{}",
                problems[0]
            );
        }
    }

    #[test]
    fn without_fmt_proto_a_stock_autopilot_is_refused_and_told_of_the_px4_route() {
        let mut f = facts(MavAutopilot::MAV_AUTOPILOT_PX4, &[]);
        f.params.insert("FMT_PROTO".into(), None);
        let problems = decide(&mission(), 1, &f).unwrap_err();
        assert!(
            problems[0].contains("does not answer FMT_PROTO (PARAM_ERROR: no such parameter): a stock autopilot"),
            "{}",
            problems[0]
        );
        assert!(problems[0].contains("fly --autopilot px4"), "{}", problems[0]);
    }

    /// PX4's parameters for the mission's airframe, as the SITL's PX4 publishes them
    /// (`px4::allocation::px4_rotors`): FRD positions and axes, `CT` the largest thrust,
    /// `KM = spin · c_τ`.
    fn px4_params(mission: &Mission) -> Vec<(String, ParamValue)> {
        let mut params = vec![
            ("CA_AIRFRAME".to_owned(), ParamValue::Int32(0)),
            ("CA_ROTOR_COUNT".to_owned(), ParamValue::Int32(6)),
            ("COM_OF_LOSS_T".to_owned(), ParamValue::Real32(px4_loss_timeout_for(mission) as f32)),
            ("COM_OBL_RC_ACT".to_owned(), ParamValue::Int32(PX4_OFFBOARD_LOSS_HOLD)),
        ];
        let airframe = &mission.airframe;
        for k in 0..formation_physics::airframe::ROTOR_COUNT {
            let (p, a) = (swap_vector(&airframe.rotor_position_m(k)), swap_vector(&airframe.rotor_axis(k)));
            let km = airframe.rotor_spin(k) * airframe.drag_torque_per_thrust_m;
            let values = [p.x, p.y, p.z, a.x, a.y, a.z, airframe.rotor_max_thrust_n, km];
            for (field, v) in ROTOR_FIELDS.iter().zip(values) {
                params.push((format!("CA_ROTOR{k}_{field}"), ParamValue::Real32(v as f32)));
            }
        }
        params
    }

    fn decide_px4_with_mass(mass_kg: f64) -> Result<Route, Vec<String>> {
        decide_px4_with(mass_kg, |_| {})
    }

    /// The paper's vehicle on the PX4 route at `mass_kg`, its parameters changed by `change`.
    fn decide_px4_with(
        mass_kg: f64,
        change: impl FnOnce(&mut Vec<(String, ParamValue)>),
    ) -> Result<Route, Vec<String>> {
        let mut m = mission();
        m.set_autopilot(AutopilotKind::Px4);
        m.airframe.mass_kg = mass_kg;
        let mut params = px4_params(&m);
        change(&mut params);
        let borrowed: Vec<(&str, ParamValue)> = params.iter().map(|(id, v)| (id.as_str(), *v)).collect();
        decide(&m, 1, &facts(MavAutopilot::MAV_AUTOPILOT_PX4, &borrowed))
    }

    fn set(params: &mut [(String, ParamValue)], id: &str, value: ParamValue) {
        params.iter_mut().find(|(name, _)| name == id).unwrap().1 = value;
    }

    #[test]
    fn a_loss_timeout_longer_than_the_missions_open_loop_bound_is_refused_naming_the_longest() {
        // The paper's mission allows 0.12 s of open-loop flight within 0.3 m.
        let longest_s = px4_loss_timeout_for(&mission());
        assert!((longest_s - 0.12).abs() < 1e-9, "{longest_s} s");
        assert!(decide_px4_with(1.0, |_| {}).is_ok());
        let problems = decide_px4_with(1.0, |p| set(p, "COM_OF_LOSS_T", ParamValue::Real32(1.0))).unwrap_err();
        assert_eq!(problems.len(), 1, "{problems:#?}");
        eprintln!("{}", problems[0]);
        let want = format!("set COM_OF_LOSS_T to {longest_s:.2} s or less on the vehicle (param set COM_OF_LOSS_T");
        assert!(problems[0].starts_with("vehicle 2 "), "{}", problems[0]);
        assert!(problems[0].contains("COM_OF_LOSS_T = 1 s: PX4 flies the last setpoint open loop"), "{}", problems[0]);
        assert!(problems[0].contains("beyond px4.max_open_loop_drift_m = 0.3 m") && problems[0].contains(&want));
        // The bound raised to what 1 s at the mission's worst instant costs: accepted.
        let mut m = mission();
        m.set_autopilot(AutopilotKind::Px4);
        m.px4.max_open_loop_drift_m = ReferenceMotion::of_mission(&m).worst_drift(1.0).unwrap().drift_m + 1e-6;
        let mut params = px4_params(&m);
        set(&mut params, "COM_OF_LOSS_T", ParamValue::Real32(1.0));
        let borrowed: Vec<(&str, ParamValue)> = params.iter().map(|(id, v)| (id.as_str(), *v)).collect();
        assert!(decide(&m, 1, &facts(MavAutopilot::MAV_AUTOPILOT_PX4, &borrowed)).is_ok());
    }

    #[test]
    fn a_mission_too_fast_for_its_open_loop_bound_at_the_flown_rate_is_refused() {
        // 5 periods at 10 Hz is 0.5 s, beyond what 0.3 m allows the paper's mission (0.12 s).
        let mut m = mission();
        m.set_autopilot(AutopilotKind::Px4);
        let mut params = px4_params(&m);
        let borrowed: Vec<(&str, ParamValue)> = params.iter().map(|(id, v)| (id.as_str(), *v)).collect();
        let within = facts(MavAutopilot::MAV_AUTOPILOT_PX4, &borrowed);
        assert_eq!(px4_loss_timeout(&m, &within, "vehicle 2", 10.0), None, "within the bound at its timeout");
        set(&mut params, "COM_OF_LOSS_T", ParamValue::Real32(1.0));
        let borrowed: Vec<(&str, ParamValue)> = params.iter().map(|(id, v)| (id.as_str(), *v)).collect();
        let beyond = facts(MavAutopilot::MAV_AUTOPILOT_PX4, &borrowed);
        let problem = px4_loss_timeout(&m, &beyond, "vehicle 2", 10.0).expect("refused");
        assert!(problem.contains("under 5 setpoint periods at 10 Hz (0.500 s)"), "{problem}");
        assert!(problem.contains("slow the mission"), "{problem}");
    }

    #[test]
    fn an_offboard_loss_that_returns_to_launch_is_refused_with_the_fix() {
        let problems = decide_px4_with(1.0, |p| set(p, "COM_OBL_RC_ACT", ParamValue::Int32(0))).unwrap_err();
        assert_eq!(problems.len(), 1, "{problems:#?}");
        assert_eq!(
            problems[0],
            "vehicle 2 (PX4 4.5.1; HEARTBEAT autopilot MAV_AUTOPILOT_PX4 (12), type MAV_TYPE_HEXAROTOR (13)): \
             COM_OBL_RC_ACT = 0 (Position mode): when the setpoint stream pauses beyond COM_OF_LOSS_T = 0.12 s PX4 \
             switches to Position mode, a manual mode, which a lost RC turns into NAV_RCL_ACT's Return (default 2), \
             and each vehicle climbs and flies home on its own, across the formation; set COM_OBL_RC_ACT to 5 \
             (Hold mode) on the vehicle (param set COM_OBL_RC_ACT 5), or accept it with \
             px4.allow_rtl_on_offboard_loss = true"
        );
        let mut m = mission();
        m.set_autopilot(AutopilotKind::Px4);
        m.px4.allow_rtl_on_offboard_loss = true;
        let mut params = px4_params(&m);
        set(&mut params, "COM_OBL_RC_ACT", ParamValue::Int32(3));
        let borrowed: Vec<(&str, ParamValue)> = params.iter().map(|(id, v)| (id.as_str(), *v)).collect();
        assert!(matches!(decide(&m, 1, &facts(MavAutopilot::MAV_AUTOPILOT_PX4, &borrowed)), Ok(Route::Px4(_))));
        // Land flies; Terminate, Disarm and a value PX4 does not define are refused even when
        // Return is accepted.
        assert!(decide_px4_with(1.0, |p| set(p, "COM_OBL_RC_ACT", ParamValue::Int32(4))).is_ok());
        for (value, words) in [(6, "(Terminate)"), (7, "(Disarm)"), (8, "not one of PX4's 0 to 7")] {
            let problems = decide_px4_with(1.0, |p| set(p, "COM_OBL_RC_ACT", ParamValue::Int32(value))).unwrap_err();
            assert!(problems[0].contains(words) && problems[0].contains("set COM_OBL_RC_ACT to 5"), "{problems:?}");
        }
        let verdicts: Vec<OffboardLoss> = (0..=8).map(OffboardLoss::from_param).collect();
        assert!(verdicts[..4].iter().all(|v| matches!(v, OffboardLoss::Return(_))), "{verdicts:?}");
        assert_eq!(verdicts[4..6], [OffboardLoss::Land, OffboardLoss::Hold]);
        assert_eq!(verdicts[8], OffboardLoss::Unknown);
    }

    #[test]
    fn a_parameter_of_the_wrong_type_or_encoding_is_named_as_such() {
        let problems = decide_px4_with(1.0, |p| set(p, "CA_ROTOR_COUNT", ParamValue::Real32(6.0))).unwrap_err();
        assert!(
            problems[0].ends_with(
                "(13)): CA_ROTOR_COUNT: PARAM_VALUE of type REAL32, expected INT32 (PX4 encodes an integer parameter \
                 as INT32, its four bytes in param_value (mavlink_parameters.cpp, MavlinkParametersManager::send_param))"
            ),
            "{problems:?}"
        );
        let problems = decide_px4_with(1.0, |p| set(p, "CA_ROTOR3_CT", ParamValue::Int32(6))).unwrap_err();
        assert!(problems[0].contains("CA_ROTOR3_CT: PARAM_VALUE of type INT32, expected REAL32"), "{problems:?}");
        // A byte-wise 6 from a vehicle whose AUTOPILOT_VERSION did not arrive.
        let mut m = mission();
        m.set_autopilot(AutopilotKind::Px4);
        let params = px4_params(&m);
        let borrowed: Vec<(&str, ParamValue)> = params.iter().map(|(id, v)| (id.as_str(), *v)).collect();
        let mut f = facts(MavAutopilot::MAV_AUTOPILOT_PX4, &borrowed);
        f.version = None;
        let problems = decide(&m, 1, &f).unwrap_err();
        assert!(
            problems.iter().any(|p| p.contains(
                "CA_ROTOR_COUNT: PARAM_VALUE of type INT32 whose param_value 8e-45 is no integer cast to a float: its \
                 bytes are the integer 6"
            )),
            "{problems:#?}"
        );
    }

    #[test]
    fn a_guidance_rate_above_the_estimators_is_refused() {
        let mut m = mission();
        m.set_autopilot(AutopilotKind::Px4);
        let mut params = px4_params(&m);
        params.push(("EKF2_PREDICT_US".to_owned(), ParamValue::Int32(10_000)));
        let borrowed: Vec<(&str, ParamValue)> = params.iter().map(|(id, v)| (id.as_str(), *v)).collect();
        let f = facts(MavAutopilot::MAV_AUTOPILOT_PX4, &borrowed);
        let Ok(Route::Px4(route)) = super::decide(&m, 1, &f, 100.0) else { panic!("100 Hz is served") };
        assert_eq!(route.hover.odometry_hz, Some(100.0));
        let problems = super::decide(&m, 1, &f, 250.0).unwrap_err();
        assert_eq!(problems.len(), 1, "{problems:#?}");
        assert!(
            problems[0].ends_with(
                "(13)): EKF2_PREDICT_US = 10000 µs: PX4's estimator, and so its ODOMETRY, runs at 100 Hz, below the \
                 guidance rate 250 Hz: the law would act on repeated states; fly at 100 Hz (guidance.rate_hz or \
                 --rate-hz) or set EKF2_PREDICT_US to at most 4000 µs on the vehicle (a multiple of its IMU interval, \
                 4000 for 250 Hz), and stream ODOMETRY at that rate"
            ),
            "{problems:?}"
        );
        // 4000 µs serves 250 Hz exactly.
        params.last_mut().unwrap().1 = ParamValue::Int32(4000);
        let borrowed: Vec<(&str, ParamValue)> = params.iter().map(|(id, v)| (id.as_str(), *v)).collect();
        assert!(super::decide(&m, 1, &facts(MavAutopilot::MAV_AUTOPILOT_PX4, &borrowed), 250.0).is_ok());
    }

    #[test]
    fn a_ground_station_loss_that_returns_or_stops_the_motors_is_refused() {
        for value in [0, 1, 3] {
            let with = |p: &mut Vec<(String, ParamValue)>| p.push(("NAV_DLL_ACT".to_owned(), ParamValue::Int32(value)));
            assert!(decide_px4_with(1.0, with).is_ok(), "NAV_DLL_ACT {value}");
        }
        let with = |p: &mut Vec<(String, ParamValue)>| p.push(("NAV_DLL_ACT".to_owned(), ParamValue::Int32(2)));
        let problems = decide_px4_with(1.0, with).unwrap_err();
        assert!(
            problems[0].ends_with(
                "(13)): NAV_DLL_ACT = 2 (Return mode: each vehicle climbs and flies home on its own, across the \
                 formation) when the ground station's heartbeat stops; set NAV_DLL_ACT to 0 (Disabled) on the \
                 vehicle (param set NAV_DLL_ACT 0): the companion is not a ground station"
            ),
            "{problems:?}"
        );
    }

    #[test]
    fn an_airframe_the_route_does_not_allocate_for_is_refused() {
        assert!(decide_px4_with(1.0, |p| set(p, "CA_AIRFRAME", ParamValue::Int32(7))).is_ok());
        let problems = decide_px4_with(1.0, |p| set(p, "CA_AIRFRAME", ParamValue::Int32(9))).unwrap_err();
        assert!(problems[0].contains("CA_AIRFRAME = 9 (Custom), which the PX4 route cannot fly"), "{problems:?}");
    }

    #[test]
    fn the_px4_route_keeps_the_hover_and_refuses_one_beyond_its_share_of_the_clamp() {
        let Ok(Route::Px4(route)) = decide_px4_with_mass(1.0) else { panic!("the paper's vehicle flies") };
        // Level at the start, 1 kg: m g over the 25.46 N z unit; the final attitude (20°, 5°,
        // 10°) needs less on every axis.
        let hover = route.hover;
        assert_eq!(hover.attitude, HoverAttitude::Start);
        assert!((hover.thrust_body[2] + formation_physics::plant::GRAVITY_MPS2 / 25.4558).abs() < 1e-4, "{hover:?}");
        assert!((hover.clamp_margin[2] - (1.0 - hover.share())).abs() < 1e-12, "{hover:?}");
        // 2.1 kg: 0.809 of the clamp on body z.
        let problems = decide_px4_with_mass(2.1).unwrap_err();
        assert_eq!(problems.len(), 1, "{problems:#?}");
        assert!(
            problems[0].starts_with(
                "vehicle 2 (PX4 4.5.1; HEARTBEAT autopilot MAV_AUTOPILOT_PX4 (12), type MAV_TYPE_HEXAROTOR (13)): \
                 hovering at the mission's mass (airframe.mass_kg = 2.1 kg) in its start attitude needs thrust_body \
                 (0.000, 0.000, -0.809), 0.809 of the clamp, beyond the PX4 route's 0.8 (one normalised unit is \
                 19.09 / 14.70 / 25.46 N along body x / y / z"
            ),
            "{}",
            problems[0]
        );
    }

    #[test]
    fn the_px4_route_needs_the_allocation_geometry() {
        let mut m = mission();
        m.set_autopilot(AutopilotKind::Px4);
        let problems = decide(&m, 0, &facts(MavAutopilot::MAV_AUTOPILOT_PX4, &paper_params())).unwrap_err();
        // Every parameter is named, the rotor count's with what the route needs it for.
        assert!(
            problems.iter().any(|p| p.contains("does not answer CA_ROTOR_COUNT (no PARAM_VALUE), which the PX4 route")),
            "{problems:#?}"
        );
        assert!(problems.iter().any(|p| p.contains("does not answer COM_OBL_RC_ACT")), "{problems:#?}");
        assert_eq!(problems.len(), 4, "{problems:#?}");
    }
}
