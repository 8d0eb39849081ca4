//! The vehicle's autopilot logic as a pure state machine (PROTOCOL.md "Commands and modes"):
//! arming, PX4 flight modes (Hold, Offboard, Land, Return), the Offboard stream rules, the
//! offboard-loss failsafe, and which controller flies towards what: the paper's PD for a live
//! Offboard stream, the hold controller ([`crate::hold`]) for HOLD, LAND, RETURN and a stale
//! stream. Where the `px4` firmware follows PX4 instead of this project's rules (no stale-stream
//! hold, the failsafe by `COM_OBL_RC_ACT`, Offboard again when setpoints resume), docs/PX4.md
//! names the PX4 source of each rule.
//!
//! Time is passed in as integer microseconds of the vehicle's clock (simulated time since
//! boot), so the same inputs always give the same outputs; no clock reads, no I/O, no logging.
//! Setpoints arrive already validated and converted to the control frames (ENU / RFU).

use nalgebra::{UnitQuaternion, Vector3};

use crate::attitude::mrp_principal;
use crate::hold::{HoldReference, BRAKING_MPS2};
use crate::plant::{yaw_of, RigidBodyState};
use crate::px4::Firmware;

/// PX4 main mode AUTO (`px4_custom_mode.h`).
pub const PX4_MAIN_MODE_AUTO: u8 = 4;
/// PX4 main mode OFFBOARD.
pub const PX4_MAIN_MODE_OFFBOARD: u8 = 6;
/// PX4 AUTO sub mode LOITER, which PX4 and MAVSDK call "Hold".
pub const PX4_SUB_MODE_AUTO_LOITER: u8 = 3;
/// PX4 AUTO sub mode LAND.
pub const PX4_SUB_MODE_AUTO_LAND: u8 = 6;
/// PX4 AUTO sub mode RTL.
pub const PX4_SUB_MODE_AUTO_RTL: u8 = 5;

/// The flight modes this vehicle has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FlightMode {
    /// Stop (braking from the velocity the mode was entered with) and hold there, at the
    /// attitude it was entered with (PX4 AUTO.LOITER).
    Hold,
    /// Track the setpoint stream (PX4 OFFBOARD).
    Offboard,
    /// Descend level at the landing speed and disarm on touchdown (PX4 AUTO.LAND).
    Land,
    /// Climb to the return altitude, fly home, land there (PX4 AUTO.RTL,
    /// [`crate::hold::ReturnPath`]).
    Return,
}

impl FlightMode {
    /// PX4's `custom_mode` encoding for the heartbeat: `main << 16 | sub << 24`.
    pub fn px4_custom_mode(self) -> u32 {
        let (main, sub) = self.px4_main_sub();
        (u32::from(main) << 16) | (u32::from(sub) << 24)
    }

    /// PX4 main and sub mode.
    pub fn px4_main_sub(self) -> (u8, u8) {
        match self {
            FlightMode::Hold => (PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LOITER),
            FlightMode::Offboard => (PX4_MAIN_MODE_OFFBOARD, 0),
            FlightMode::Land => (PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LAND),
            FlightMode::Return => (PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_RTL),
        }
    }

    /// The mode of a PX4 main / sub mode pair; `sub` is `None` when the request left it
    /// unset (NaN), which only a main mode without sub modes (OFFBOARD) accepts.
    pub fn from_px4(main: u8, sub: Option<u8>) -> Option<Self> {
        match (main, sub) {
            (PX4_MAIN_MODE_OFFBOARD, _) => Some(FlightMode::Offboard),
            (PX4_MAIN_MODE_AUTO, Some(PX4_SUB_MODE_AUTO_LOITER)) => Some(FlightMode::Hold),
            (PX4_MAIN_MODE_AUTO, Some(PX4_SUB_MODE_AUTO_LAND)) => Some(FlightMode::Land),
            (PX4_MAIN_MODE_AUTO, Some(PX4_SUB_MODE_AUTO_RTL)) => Some(FlightMode::Return),
            _ => None,
        }
    }
}

/// `system_status` of the heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VehicleStatus {
    /// Disarmed, ready.
    Standby,
    /// Armed.
    Active,
    /// In failsafe (offboard loss) until a mode is accepted or the vehicle disarms.
    Critical,
    /// Flight terminated (PX4's `COM_OBL_RC_ACT` 6): rotors off, for good.
    Terminated,
}

/// What the offboard-loss failsafe does, by PX4's `COM_OBL_RC_ACT`
/// (`Failsafe::fromOffboardLossActParam` and `Failsafe::checkModeFallback`, failsafe.cpp).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OffboardLossAction {
    /// Return to launch.
    Return,
    /// Land where it is.
    Land,
    /// Hold (AUTO.LOITER).
    Hold,
    /// Flight termination: rotors off, never cleared.
    Terminate,
    /// Disarm at once, in the air too.
    Disarm,
}

impl OffboardLossAction {
    /// The action of a `COM_OBL_RC_ACT` value. 0 Position, 1 Altitude and 2 Stabilized are
    /// manual modes; with no RC (this vehicle has none) PX4's `main` replaces them by the
    /// RC-loss fallback (`manualControlLossFallbackAction`, `NAV_RCL_ACT` default 2: Return),
    /// which is what this vehicle does; PX4 1.14-1.16 would stay in the manual mode without
    /// sticks, which it does not model (docs/PX4.md). 3 Return, 4 Land, 5 Hold, 6 Terminate,
    /// 7 Disarm. Any other value is the `default:` of `fromOffboardLossActParam`, Position, so
    /// Return too (PX4's PARAM_SET does not check `@min`/`@max`).
    pub fn from_px4(value: i32) -> OffboardLossAction {
        match value {
            4 => OffboardLossAction::Land,
            5 => OffboardLossAction::Hold,
            6 => OffboardLossAction::Terminate,
            7 => OffboardLossAction::Disarm,
            _ => OffboardLossAction::Return,
        }
    }

    /// As a STATUSTEXT names it.
    pub fn describe(self) -> &'static str {
        match self {
            OffboardLossAction::Return => "returning to launch",
            OffboardLossAction::Land => "landing",
            OffboardLossAction::Hold => "holding position",
            OffboardLossAction::Terminate => "flight terminated",
            OffboardLossAction::Disarm => "disarmed",
        }
    }
}

/// Tunables of the state machine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutopilotConfig {
    /// Longest gap between setpoints before Offboard is lost (PX4 `COM_OF_LOSS_T`, 1 s).
    pub offboard_loss_timeout_s: f64,
    /// How long a stream must have lasted before Offboard is accepted (PX4's documentation:
    /// "more than 1 s").
    pub stream_warmup_s: f64,
    /// Descent speed in Land (PX4 `MPC_LAND_SPEED` default is 0.7; PROTOCOL.md says 0.5).
    pub land_speed_mps: f64,
    /// Deceleration of the hold controller's braking when a hold begins in motion (PX4
    /// `MPC_ACC_HOR`, 3 m/s²).
    pub braking_mps2: f64,
    /// The firmware: which setpoints it takes, how it flies them, its parameters.
    pub firmware: Firmware,
    /// What the offboard-loss failsafe does (PX4 `COM_OBL_RC_ACT`; this project's firmware
    /// always holds).
    pub offboard_loss_action: OffboardLossAction,
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            offboard_loss_timeout_s: 1.0,
            stream_warmup_s: 1.0,
            land_speed_mps: 0.5,
            braking_mps2: BRAKING_MPS2,
            firmware: Firmware::Formation,
            offboard_loss_action: OffboardLossAction::Hold,
        }
    }
}

/// A validated position setpoint in the ground ENU frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionSetpoint {
    /// Commanded position `r̄`.
    pub position_m: Vector3<f64>,
    /// ENU yaw to hold level with; `None` holds the yaw the vehicle had when the yaw-less
    /// stream began (type_mask 3576).
    pub yaw_rad: Option<f64>,
    /// The message's `time_boot_ms` (the guidance tick it belongs to).
    pub time_boot_ms: u32,
}

/// A validated attitude setpoint, body RFU → ENU, as an MRP on the branch the sender chose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSetpoint {
    /// Commanded MRP `p̄` (may lie beyond a half turn, `|p̄| > 1`).
    pub mrp: Vector3<f64>,
    /// The message's `time_boot_ms`.
    pub time_boot_ms: u32,
}

/// What flies the vehicle this step, and towards what.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Control {
    /// Disarmed: rotors commanded to zero.
    Idle,
    /// The paper's PD of eqs. (14)–(15) towards `(r̄, p̄)`: a live Offboard stream.
    Pd {
        /// `r̄`, ENU.
        position_m: Vector3<f64>,
        /// `p̄`, ENU / RFU, sign kept.
        mrp: Vector3<f64>,
    },
    /// The onboard hold controller ([`crate::hold`]) along its reference: HOLD, LAND, and
    /// the hold of a stale stream.
    Hold(HoldReference),
}

/// Outcome of a command, mapped to `MAV_RESULT` by the endpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Done (or already so).
    Accepted,
    /// Not now (state-dependent refusal, PX4's `TEMPORARILY_REJECTED`).
    TemporarilyRejected(Refusal),
}

/// Why a command was refused; the text is the STATUSTEXT a ground station shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    /// Offboard needs a setpoint stream: no valid setpoint within the loss timeout.
    #[error("Offboard refused: no setpoint stream")]
    NoSetpointStream,
    /// Offboard needs a stream older than the warm-up.
    #[error("Offboard refused: setpoint stream {age_ms} ms old, needs more than {warmup_ms} ms")]
    StreamTooShort {
        /// How long the stream has lasted.
        age_ms: u64,
        /// The warm-up it must exceed.
        warmup_ms: u64,
    },
    /// Arming in Offboard needs a live stream (or the force flag).
    #[error("Arming refused: Offboard without a setpoint stream")]
    ArmWithoutStream,
    /// Disarming in the air needs the force flag (21196).
    #[error("Disarming refused: in the air (force with param2 21196)")]
    NotLanded,
    /// Land makes no sense disarmed.
    #[error("Land refused: not armed")]
    NotArmed,
    /// Arming in Land is refused (PX4 arms in Hold or Offboard).
    #[error("Arming refused: in Land, select Hold or Offboard first")]
    ArmInLand,
    /// Arming in Return is refused, as in Land.
    #[error("Arming refused: in Return, select Hold or Offboard first")]
    ArmInReturn,
    /// Return makes no sense disarmed.
    #[error("Return refused: not armed")]
    ReturnNotArmed,
    /// After a flight termination nothing but a disarm is accepted (PX4: "Terminate never
    /// clears", `FailsafeBase::getSelectedAction`).
    #[error("Refused: flight terminated, restart the vehicle")]
    Terminated,
}

/// Where a target the vehicle flies comes from, and the vehicle time (µs) of the physics step
/// at which it began to act.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetOrigin {
    /// The latest setpoint received, flown since `since_us` (its arrival, or the moment the
    /// stream began to be flown: Offboard selected, armed, a stale stream resumed).
    Received {
        /// First step it acted on.
        since_us: u64,
    },
    /// The vehicle's own target: the hold of HOLD or of a stale stream, the landing, the pose
    /// Offboard was entered with, or the level attitude a position-only stream holds.
    Own {
        /// First step it acted on.
        since_us: u64,
    },
}

impl TargetOrigin {
    /// The step it began to act at.
    pub fn since_us(self) -> u64 {
        match self {
            TargetOrigin::Received { since_us } | TargetOrigin::Own { since_us } => since_us,
        }
    }
}

/// What the vehicle flies now, position and attitude apart (an attitude stream may die while
/// the position stream goes on).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InEffect {
    /// The position target.
    pub position: TargetOrigin,
    /// The attitude target.
    pub attitude: TargetOrigin,
}

/// Something the state machine did on its own, for logs and STATUSTEXT.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AutopilotEvent {
    /// No setpoint for the loss timeout: the failsafe action
    /// ([`AutopilotConfig::offboard_loss_action`]; critical when armed).
    OffboardLost,
    /// Touched down in Land and disarmed.
    LandedAndDisarmed,
}

/// A pose: where Offboard was entered, flown by the PD until a setpoint arrives.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Target {
    position_m: Vector3<f64>,
    mrp: Vector3<f64>,
    yaw_rad: f64,
}

impl Target {
    fn of(body: &RigidBodyState) -> Self {
        Self { position_m: body.position_m, mrp: mrp_principal(&body.attitude), yaw_rad: yaw_of(&body.attitude) }
    }
}

/// The state machine of one vehicle.
#[derive(Debug, Clone)]
pub struct Autopilot {
    config: AutopilotConfig,
    loss_timeout_us: u64,
    warmup_us: u64,
    armed: bool,
    mode: FlightMode,
    critical: bool,
    stream_start_us: Option<u64>,
    last_setpoint_us: Option<u64>,
    /// Running estimate of the time between setpoints, µs (see [`Autopilot::stale_after_us`]).
    stream_period_us: Option<f64>,
    /// The hold flown while the stream is stale but not yet lost.
    stale_hold: Option<HoldReference>,
    position: Option<PositionSetpoint>,
    /// When the latest position setpoint arrived.
    position_received_us: u64,
    latched_yaw_rad: Option<f64>,
    attitude: Option<(AttitudeSetpoint, u64)>,
    /// When the stream last began to be flown (Offboard selected, armed in Offboard, a stale
    /// stream resumed).
    flown_since_us: u64,
    /// The hold of HOLD, or the landing of LAND.
    hold: HoldReference,
    offboard_entry: Target,
    /// Where the vehicle was spawned: RTL's destination.
    home_m: Vector3<f64>,
    /// The offboard-loss failsafe put the vehicle in its mode; the user's mode is still
    /// Offboard (PX4's `user_intended_mode`).
    failsafe_fallback: bool,
    /// Flight terminated: rotors off until the vehicle is restarted.
    terminated: bool,
}

/// How much later than its period a setpoint may come before the stream counts as stale: the
/// delivery jitter of a loaded 2-core machine, in µs (see [`Autopilot::stale_after_us`]).
const STALE_JITTER_US: u64 = 4_000;

fn seconds_to_us(s: f64) -> u64 {
    (s * 1e6).round().max(0.0) as u64
}

/// Level attitude with an ENU yaw, as an MRP (principal).
fn level_mrp(yaw_rad: f64) -> Vector3<f64> {
    mrp_principal(&UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad))
}

impl Autopilot {
    /// A vehicle on the ground at `body`, disarmed, in Hold at its pose.
    pub fn new(config: AutopilotConfig, body: &RigidBodyState) -> Self {
        Self {
            config,
            loss_timeout_us: seconds_to_us(config.offboard_loss_timeout_s),
            warmup_us: seconds_to_us(config.stream_warmup_s),
            armed: false,
            mode: FlightMode::Hold,
            critical: false,
            stream_start_us: None,
            last_setpoint_us: None,
            stream_period_us: None,
            stale_hold: None,
            position: None,
            position_received_us: 0,
            latched_yaw_rad: None,
            attitude: None,
            flown_since_us: 0,
            hold: HoldReference::hold(0, body, mrp_principal(&body.attitude), config.braking_mps2),
            offboard_entry: Target::of(body),
            home_m: body.position_m,
            failsafe_fallback: false,
            terminated: false,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &AutopilotConfig {
        &self.config
    }

    /// A new offboard-loss timeout (PARAM_SET of `COM_OF_LOSS_T`), in effect at once: the
    /// stream counts as lost once it has been silent this long.
    pub fn set_offboard_loss_timeout_s(&mut self, timeout_s: f64) {
        self.config.offboard_loss_timeout_s = timeout_s;
        self.loss_timeout_us = seconds_to_us(timeout_s);
    }

    /// A new offboard-loss action (PARAM_SET of `COM_OBL_RC_ACT`), for the next loss.
    pub fn set_offboard_loss_action(&mut self, action: OffboardLossAction) {
        self.config.offboard_loss_action = action;
    }

    /// True while armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Current flight mode.
    pub fn mode(&self) -> FlightMode {
        self.mode
    }

    /// True in failsafe.
    pub fn critical(&self) -> bool {
        self.critical
    }

    /// The heartbeat's status.
    pub fn status(&self) -> VehicleStatus {
        if self.terminated {
            VehicleStatus::Terminated
        } else if self.critical {
            VehicleStatus::Critical
        } else if self.armed {
            VehicleStatus::Active
        } else {
            VehicleStatus::Standby
        }
    }

    /// True when a valid setpoint arrived within the loss timeout.
    pub fn stream_alive(&self, now_us: u64) -> bool {
        self.last_setpoint_us.is_some_and(|last| now_us.saturating_sub(last) <= self.loss_timeout_us)
    }

    /// True when the stream is alive and has lasted longer than the warm-up: Offboard may
    /// be selected.
    pub fn stream_ready(&self, now_us: u64) -> bool {
        self.stream_alive(now_us)
            && self.stream_start_us.is_some_and(|start| now_us.saturating_sub(start) > self.warmup_us)
    }

    /// True when a position setpoint arrived within the loss timeout (the stream carries
    /// positions, not attitudes only).
    pub fn position_stream_alive(&self, now_us: u64) -> bool {
        self.position.is_some() && now_us.saturating_sub(self.position_received_us) <= self.loss_timeout_us
    }

    /// True when the latest setpoint received is an attitude (stock PX4 flies the controller
    /// of the latest message).
    pub fn latest_is_attitude(&self) -> bool {
        match (self.position, self.attitude) {
            (_, None) => false,
            (None, Some(_)) => true,
            (Some(_), Some((_, at_us))) => at_us >= self.position_received_us,
        }
    }

    /// True when an attitude setpoint arrived within the loss timeout (the stream carries
    /// attitudes, not positions only).
    pub fn attitude_stream_alive(&self, now_us: u64) -> bool {
        self.attitude.is_some_and(|(_, at)| now_us.saturating_sub(at) <= self.loss_timeout_us)
    }

    /// Latest `time_boot_ms` of the position and attitude setpoints (for lockstep).
    pub fn latest_stamps_ms(&self) -> (Option<u32>, Option<u32>) {
        (self.position.map(|p| p.time_boot_ms), self.attitude.map(|(a, _)| a.time_boot_ms))
    }

    fn note_setpoint(&mut self, now_us: u64) {
        if !self.stream_alive(now_us) {
            self.stream_start_us = Some(now_us);
            self.stream_period_us = None;
        } else if let Some(last) = self.last_setpoint_us {
            // Both setpoints of one guidance tick arrive together: only gaps between ticks
            // say how fast the stream is.
            let interval_us = now_us.saturating_sub(last) as f64;
            if interval_us > 0.0 {
                self.stream_period_us = Some(match self.stream_period_us {
                    Some(period) => 0.9 * period + 0.1 * interval_us,
                    None => interval_us,
                });
            }
        }
        self.last_setpoint_us = Some(now_us);
        if self.stale_hold.take().is_some() {
            self.flown_since_us = now_us;
        }
        if self.failsafe_fallback && self.armed {
            // PX4's mode fallback is cleared `WhenConditionClears` (the default of
            // `ActionOptions`, failsafe.cpp `checkModeFallback`): the first setpoint ends
            // `offboard_control_signal_lost`, and the user's mode, Offboard, flies again.
            self.failsafe_fallback = false;
            self.critical = false;
            self.mode = FlightMode::Offboard;
            self.flown_since_us = now_us;
        }
    }

    /// How long the stream may pause before the vehicle stops flying its last setpoint and
    /// holds its pose (still in Offboard; the offboard loss of PROTOCOL.md follows at the loss
    /// timeout): two stream periods plus 4 ms of jitter, at most the loss timeout.
    ///
    /// Two periods: a real link loses a datagram now and then, and one lost setpoint must not
    /// take the vehicle out of the loop the companion's guidance predicts. Measured with
    /// `discrete-gsmc` in lockstep over 5 % loss (`fly config/paper.toml --sitl --lockstep
    /// --loss 0.05`): at 50 Hz with 10 ms each way the shape error was 6.4 mm with one period,
    /// 2.9 mm with two; at 100 Hz with 5 ms, one period left the vehicles in their hold when
    /// Offboard began (arming refused), two flew 1.6 mm.
    ///
    /// Why: the GSMC's setpoints carry its switching term (|p̄ - p| ≈ 23 for the paper's
    /// gains, MATH.md section 5), right for one guidance tick only. Flown on, they spin the
    /// vehicle up, and the paper's soft PD, saturating its rotors, may not catch it: the
    /// short mission's 1 kHz GSMC, its stream cut at each of 1800 ticks of the climb, lost
    /// more than 0.1 m in 27 of 5400 cuts (worst 1.9 m, into the ground) when the last
    /// setpoint was flown for 20 ms, none for 12 ms; a 100 Hz stream's last setpoint flown
    /// 15 ms lost up to 0.19 m. `tests/stream_cut.rs` holds this rule to every cut. A 1 kHz
    /// stream goes stale after 6 ms, a 100 Hz one after 24 ms, a 20 Hz MAVSDK one after 104 ms
    /// (a late setpoint of a position stream costs a moment of hold, nothing more).
    pub fn stale_after_us(&self) -> u64 {
        let period_us = self.stream_period_us.map_or(0.0, |p| p.round()) as u64;
        (2 * period_us + STALE_JITTER_US).min(self.loss_timeout_us.max(STALE_JITTER_US))
    }

    /// True while the vehicle holds its pose because its Offboard stream paused.
    pub fn holding_stale_stream(&self) -> bool {
        self.stale_hold.is_some()
    }

    /// A valid position setpoint arrived: proof of life in any mode, acted on in Offboard.
    pub fn accept_position_setpoint(&mut self, now_us: u64, setpoint: PositionSetpoint, body: &RigidBodyState) {
        self.note_setpoint(now_us);
        match setpoint.yaw_rad {
            Some(_) => self.latched_yaw_rad = None,
            None => {
                // Yaw-less stream: hold the yaw the vehicle has when such a stream begins, not
                // the yaw of every step (that would follow any drift instead of holding).
                let continuing = self.position.is_some_and(|p| p.yaw_rad.is_none()) && self.latched_yaw_rad.is_some();
                if !continuing {
                    self.latched_yaw_rad = Some(yaw_of(&body.attitude));
                }
            }
        }
        self.position = Some(setpoint);
        self.position_received_us = now_us;
    }

    /// A valid attitude setpoint arrived.
    pub fn accept_attitude_setpoint(&mut self, now_us: u64, setpoint: AttitudeSetpoint) {
        self.note_setpoint(now_us);
        self.attitude = Some((setpoint, now_us));
    }

    /// MAV_CMD_COMPONENT_ARM_DISARM. `landed` is the ground contact of the current step.
    pub fn arm_disarm(&mut self, arm: bool, force: bool, now_us: u64, body: &RigidBodyState, landed: bool) -> Outcome {
        if arm {
            if self.armed {
                return Outcome::Accepted;
            }
            if self.terminated {
                return Outcome::TemporarilyRejected(Refusal::Terminated);
            }
            match self.mode {
                FlightMode::Land => return Outcome::TemporarilyRejected(Refusal::ArmInLand),
                FlightMode::Return => return Outcome::TemporarilyRejected(Refusal::ArmInReturn),
                FlightMode::Offboard if !self.stream_alive(now_us) && !force => {
                    return Outcome::TemporarilyRejected(Refusal::ArmWithoutStream)
                }
                FlightMode::Hold => self.hold = self.hold_of(now_us, body),
                FlightMode::Offboard => self.flown_since_us = now_us,
            }
            self.armed = true;
            self.critical = false;
            Outcome::Accepted
        } else {
            if !self.armed {
                return Outcome::Accepted;
            }
            if !landed && !force {
                return Outcome::TemporarilyRejected(Refusal::NotLanded);
            }
            self.disarm(now_us, body);
            Outcome::Accepted
        }
    }

    fn disarm(&mut self, now_us: u64, body: &RigidBodyState) {
        self.armed = false;
        self.critical = false;
        self.failsafe_fallback = false;
        if matches!(self.mode, FlightMode::Land | FlightMode::Return) {
            // Ready to arm again: PX4 refuses arming in Land, MAVSDK only switches away from
            // Mission / RTL before arming.
            self.enter_hold(now_us, body);
        }
    }

    /// A hold of `body` from `now_us` at the attitude it has.
    fn hold_of(&self, now_us: u64, body: &RigidBodyState) -> HoldReference {
        HoldReference::hold(now_us, body, mrp_principal(&body.attitude), self.config.braking_mps2)
    }

    fn enter_hold(&mut self, now_us: u64, body: &RigidBodyState) {
        self.mode = FlightMode::Hold;
        self.stale_hold = None;
        self.hold = self.hold_of(now_us, body);
    }

    /// MAV_CMD_DO_SET_MODE with a mode this vehicle has. Selecting the current mode again
    /// changes nothing but clears the failsafe (so a retransmission is harmless).
    pub fn set_mode(&mut self, mode: FlightMode, now_us: u64, body: &RigidBodyState, landed: bool) -> Outcome {
        if self.terminated {
            return Outcome::TemporarilyRejected(Refusal::Terminated);
        }
        if mode == self.mode {
            self.critical = false;
            self.failsafe_fallback = false;
            return Outcome::Accepted;
        }
        match mode {
            FlightMode::Offboard => {
                if !self.stream_alive(now_us) {
                    return Outcome::TemporarilyRejected(Refusal::NoSetpointStream);
                }
                if !self.stream_ready(now_us) {
                    let age_us = self.stream_start_us.map_or(0, |start| now_us.saturating_sub(start));
                    return Outcome::TemporarilyRejected(Refusal::StreamTooShort {
                        age_ms: age_us / 1000,
                        warmup_ms: self.warmup_us / 1000,
                    });
                }
                self.offboard_entry = Target::of(body);
                self.mode = FlightMode::Offboard;
                self.flown_since_us = now_us;
            }
            FlightMode::Hold => self.enter_hold(now_us, body),
            FlightMode::Land => {
                if !self.armed {
                    return Outcome::TemporarilyRejected(Refusal::NotArmed);
                }
                self.begin_landing(now_us, body, landed);
            }
            FlightMode::Return => {
                if !self.armed {
                    return Outcome::TemporarilyRejected(Refusal::ReturnNotArmed);
                }
                self.begin_return(now_us, body, landed);
            }
        }
        self.critical = false;
        self.failsafe_fallback = false;
        Outcome::Accepted
    }

    /// LAND from `body`: level, braking, descending at the landing speed.
    fn begin_landing(&mut self, now_us: u64, body: &RigidBodyState, landed: bool) {
        self.mode = FlightMode::Land;
        let level = level_mrp(yaw_of(&body.attitude));
        let (braking, descent) = (self.config.braking_mps2, self.config.land_speed_mps);
        self.hold = HoldReference::landing(now_us, body, level, braking, descent);
        if landed {
            self.disarm(now_us, body);
        }
    }

    /// RTL from `body` to where the vehicle was spawned; on the ground it disarms instead
    /// (PX4's RTL does not take off: "don't go into RTL if landed").
    fn begin_return(&mut self, now_us: u64, body: &RigidBodyState, landed: bool) {
        self.mode = FlightMode::Return;
        let level = level_mrp(yaw_of(&body.attitude));
        let (braking, descent) = (self.config.braking_mps2, self.config.land_speed_mps);
        self.hold = HoldReference::returning(now_us, body, level, braking, descent, self.home_m);
        if landed {
            self.disarm(now_us, body);
        }
    }

    /// The offboard-loss failsafe of an armed vehicle: this project's firmware holds; the
    /// `px4` firmware does what `COM_OBL_RC_ACT` says, as a mode fallback that the stream's
    /// return clears.
    fn offboard_lost(&mut self, now_us: u64, body: &RigidBodyState, landed: bool) {
        let action = match self.config.firmware {
            Firmware::Formation => OffboardLossAction::Hold,
            Firmware::Px4 => self.config.offboard_loss_action,
        };
        match action {
            OffboardLossAction::Hold => self.enter_hold(now_us, body),
            OffboardLossAction::Land => self.begin_landing(now_us, body, landed),
            OffboardLossAction::Return => self.begin_return(now_us, body, landed),
            OffboardLossAction::Terminate => self.terminated = true,
            OffboardLossAction::Disarm => {
                self.disarm(now_us, body);
                self.enter_hold(now_us, body);
                return;
            }
        }
        self.critical = self.armed;
        self.failsafe_fallback =
            self.armed && self.config.firmware == Firmware::Px4 && action != OffboardLossAction::Terminate;
    }

    /// Advances the automatic transitions to `now_us`: stale stream, offboard loss and
    /// touchdown.
    pub fn update(&mut self, now_us: u64, body: &RigidBodyState, landed: bool) -> Option<AutopilotEvent> {
        // Stock PX4 flies the last setpoint until COM_OF_LOSS_T (`OffboardChecks` declares the
        // signal lost only then): the stale-stream hold is this project's firmware's rule.
        let stale = self.config.firmware == Firmware::Formation
            && self.last_setpoint_us.is_some_and(|last| now_us.saturating_sub(last) > self.stale_after_us());
        if self.mode == FlightMode::Offboard && self.armed && stale && self.stale_hold.is_none() {
            self.stale_hold = Some(self.hold_of(now_us, body));
        }
        match self.mode {
            // A terminated vehicle stays as it is: the failsafe does not trigger again.
            FlightMode::Offboard if !self.stream_alive(now_us) && !self.terminated => {
                if self.armed {
                    self.offboard_lost(now_us, body, landed);
                } else {
                    // A disarmed vehicle losing its stream is not in danger: no failsafe status.
                    self.enter_hold(now_us, body);
                    self.critical = false;
                }
                Some(AutopilotEvent::OffboardLost)
            }
            FlightMode::Land | FlightMode::Return if self.armed && landed && now_us > self.hold.since_us => {
                self.disarm(now_us, body);
                Some(AutopilotEvent::LandedAndDisarmed)
            }
            _ => None,
        }
    }

    /// Where the targets flown now come from and since when; `None` while disarmed. Mirrors
    /// [`Autopilot::control`].
    pub fn in_effect(&self, now_us: u64) -> Option<InEffect> {
        if !self.armed || self.terminated {
            return None;
        }
        let hold = match (self.mode, self.stale_hold) {
            (FlightMode::Offboard, None) => None,
            (FlightMode::Offboard, Some(stale)) => Some(stale),
            _ => Some(self.hold),
        };
        if let Some(hold) = hold {
            let own = TargetOrigin::Own { since_us: hold.since_us };
            return Some(InEffect { position: own, attitude: own });
        }
        let received = |at_us: u64| TargetOrigin::Received { since_us: at_us.max(self.flown_since_us) };
        let entry = TargetOrigin::Own { since_us: self.flown_since_us };
        let position = match self.position {
            Some(_) => received(self.position_received_us),
            None => entry,
        };
        let attitude = match (self.attitude_stream_alive(now_us), self.attitude, self.position) {
            (true, Some((_, at_us)), _) => received(at_us),
            // Level with the message's or the latched yaw, from the position setpoint on.
            (_, _, Some(_)) => TargetOrigin::Own { since_us: position.since_us() },
            _ => entry,
        };
        Some(InEffect { position, attitude })
    }

    /// What flies the vehicle now, and towards what.
    pub fn control(&self, now_us: u64) -> Control {
        if !self.armed || self.terminated {
            return Control::Idle;
        }
        match self.mode {
            FlightMode::Hold | FlightMode::Land | FlightMode::Return => Control::Hold(self.hold),
            FlightMode::Offboard if self.stale_hold.is_some() => Control::Hold(self.stale_hold.unwrap_or(self.hold)),
            FlightMode::Offboard => {
                let position_m = self.position.map_or(self.offboard_entry.position_m, |p| p.position_m);
                let mrp = match (self.attitude_stream_alive(now_us), self.attitude, self.position) {
                    (true, Some((attitude, _)), _) => attitude.mrp,
                    (_, _, Some(position)) => {
                        level_mrp(position.yaw_rad.or(self.latched_yaw_rad).unwrap_or(self.offboard_entry.yaw_rad))
                    }
                    _ => self.offboard_entry.mrp,
                };
                Control::Pd { position_m, mrp }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000;

    /// A hold that started at `since_us` from rest at `position_m`, level.
    fn held(since_us: u64, position_m: Vector3<f64>) -> Control {
        let body = RigidBodyState::at_rest(position_m, UnitQuaternion::identity());
        Control::Hold(HoldReference::hold(since_us, &body, Vector3::zeros(), BRAKING_MPS2))
    }

    fn ground() -> RigidBodyState {
        RigidBodyState::at_rest(Vector3::new(1.0, 2.0, 0.0), UnitQuaternion::identity())
    }

    fn position(t_ms: u32) -> PositionSetpoint {
        PositionSetpoint { position_m: Vector3::new(0.0, 0.0, 5.0), yaw_rad: None, time_boot_ms: t_ms }
    }

    fn stream(ap: &mut Autopilot, from_us: u64, to_us: u64, body: &RigidBodyState) {
        let mut t = from_us;
        while t <= to_us {
            ap.accept_position_setpoint(t, position((t / 1000) as u32), body);
            t += 50_000;
        }
    }

    #[test]
    fn px4_custom_modes() {
        assert_eq!(FlightMode::Offboard.px4_custom_mode(), 0x0006_0000);
        assert_eq!(FlightMode::Hold.px4_custom_mode(), 0x0304_0000);
        assert_eq!(FlightMode::Land.px4_custom_mode(), 0x0604_0000);
        assert_eq!(FlightMode::from_px4(6, None), Some(FlightMode::Offboard));
        assert_eq!(FlightMode::from_px4(4, Some(3)), Some(FlightMode::Hold));
        assert_eq!(FlightMode::from_px4(4, None), None);
        assert_eq!(FlightMode::from_px4(3, Some(0)), None);
    }

    #[test]
    fn spawns_disarmed_in_hold_and_idle() {
        let ap = Autopilot::new(AutopilotConfig::default(), &ground());
        assert!(!ap.armed());
        assert_eq!(ap.mode(), FlightMode::Hold);
        assert_eq!(ap.status(), VehicleStatus::Standby);
        assert_eq!(ap.control(0), Control::Idle);
    }

    #[test]
    fn armed_without_setpoint_holds_the_spawn_pose() {
        let body = ground();
        let mut ap = Autopilot::new(AutopilotConfig::default(), &body);
        assert_eq!(ap.arm_disarm(true, false, 0, &body, true), Outcome::Accepted);
        assert_eq!(ap.status(), VehicleStatus::Active);
        assert_eq!(ap.control(10), held(0, body.position_m));
    }

    #[test]
    fn offboard_needs_more_than_one_second_of_stream() {
        let body = ground();
        let mut ap = Autopilot::new(AutopilotConfig::default(), &body);
        let refused = Outcome::TemporarilyRejected(Refusal::NoSetpointStream);
        assert_eq!(ap.set_mode(FlightMode::Offboard, 0, &body, true), refused);
        stream(&mut ap, 0, S, &body);
        // Exactly 1 s of stream is not "more than 1 s".
        let too_short = Refusal::StreamTooShort { age_ms: 1000, warmup_ms: 1000 };
        assert_eq!(ap.set_mode(FlightMode::Offboard, S, &body, true), Outcome::TemporarilyRejected(too_short));
        assert_eq!(too_short.to_string(), "Offboard refused: setpoint stream 1000 ms old, needs more than 1000 ms");
        ap.accept_position_setpoint(S + 50_000, position(1050), &body);
        assert_eq!(ap.set_mode(FlightMode::Offboard, S + 50_000, &body, true), Outcome::Accepted);
        assert_eq!(ap.mode(), FlightMode::Offboard);
        // Selected before arming: idle until armed.
        assert_eq!(ap.control(S + 60_000), Control::Idle);
    }

    #[test]
    fn a_gap_restarts_the_warmup() {
        let body = ground();
        let mut ap = Autopilot::new(AutopilotConfig::default(), &body);
        stream(&mut ap, 0, S / 2, &body);
        // Gap of 1.5 s > loss timeout, then 0.8 s of stream: not ready.
        stream(&mut ap, 2 * S, 2 * S + 800_000, &body);
        assert!(!ap.stream_ready(2 * S + 800_000));
        stream(&mut ap, 2 * S + 850_000, 3 * S + 100_000, &body);
        assert!(ap.stream_ready(3 * S + 100_000));
    }

    #[test]
    fn offboard_loss_holds_and_goes_critical_until_a_mode_is_accepted() {
        let body = ground();
        let mut ap = Autopilot::new(AutopilotConfig::default(), &body);
        stream(&mut ap, 0, 1_100_000, &body);
        assert_eq!(ap.arm_disarm(true, false, 1_100_000, &body, true), Outcome::Accepted);
        assert_eq!(ap.set_mode(FlightMode::Offboard, 1_100_000, &body, true), Outcome::Accepted);
        let flying = RigidBodyState::at_rest(Vector3::new(3.0, 4.0, 5.0), UnitQuaternion::identity());
        assert_eq!(ap.update(2_100_000, &flying, false), None);
        assert_eq!(ap.update(2_100_001, &flying, false), Some(AutopilotEvent::OffboardLost));
        assert_eq!(ap.mode(), FlightMode::Hold);
        assert_eq!(ap.status(), VehicleStatus::Critical);
        assert_eq!(ap.control(2_200_000), held(2_100_001, flying.position_m));
        // Setpoints again do not resume Offboard.
        stream(&mut ap, 2_200_000, 4 * S, &flying);
        assert_eq!(ap.update(4 * S, &flying, false), None);
        assert_eq!(ap.mode(), FlightMode::Hold);
        assert!(ap.critical());
        assert_eq!(ap.set_mode(FlightMode::Offboard, 4 * S, &flying, false), Outcome::Accepted);
        assert!(!ap.critical());
    }

    #[test]
    fn disarm_in_air_needs_force() {
        let body = ground();
        let mut ap = Autopilot::new(AutopilotConfig::default(), &body);
        ap.arm_disarm(true, false, 0, &body, true);
        assert_eq!(ap.arm_disarm(false, false, 10, &body, false), Outcome::TemporarilyRejected(Refusal::NotLanded));
        assert_eq!(ap.arm_disarm(false, true, 10, &body, false), Outcome::Accepted);
        assert!(!ap.armed());
        // Idempotent.
        assert_eq!(ap.arm_disarm(false, false, 20, &body, false), Outcome::Accepted);
    }

    #[test]
    fn land_descends_and_disarms_on_touchdown() {
        let body = ground();
        let mut ap = Autopilot::new(AutopilotConfig::default(), &body);
        ap.arm_disarm(true, false, 0, &body, true);
        let air = RigidBodyState::at_rest(Vector3::new(0.0, 0.0, 4.0), UnitQuaternion::identity());
        assert_eq!(ap.set_mode(FlightMode::Land, S, &air, false), Outcome::Accepted);
        let Control::Hold(landing) = ap.control(3 * S) else { panic!("the hold controller lands") };
        let point = landing.at(3 * S);
        assert!((point.position_m.z - 3.0).abs() < 1e-12 && point.velocity_mps.z == -0.5);
        assert_eq!(ap.update(9 * S, &body, true), Some(AutopilotEvent::LandedAndDisarmed));
        assert!(!ap.armed());
        assert_eq!(ap.mode(), FlightMode::Hold);
    }

    #[test]
    fn position_only_stream_holds_level_with_message_or_latched_yaw() {
        let yawed = RigidBodyState::at_rest(Vector3::zeros(), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.4));
        let mut ap = Autopilot::new(AutopilotConfig::default(), &yawed);
        stream(&mut ap, 0, 1_100_000, &yawed);
        ap.arm_disarm(true, false, 1_100_000, &yawed, true);
        ap.set_mode(FlightMode::Offboard, 1_100_000, &yawed, true);
        let turned =
            RigidBodyState::at_rest(Vector3::zeros(), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1.0));
        ap.accept_position_setpoint(1_150_000, position(1150), &turned);
        let Control::Pd { mrp, .. } = ap.control(1_150_000) else { panic!("armed in offboard") };
        assert!((mrp - level_mrp(0.4)).norm() < 1e-12, "the yaw latched when the stream began");
        ap.accept_position_setpoint(1_200_000, PositionSetpoint { yaw_rad: Some(-0.2), ..position(1200) }, &turned);
        let Control::Pd { mrp, .. } = ap.control(1_200_000) else { panic!("armed in offboard") };
        assert!((mrp - level_mrp(-0.2)).norm() < 1e-12);
        // An attitude setpoint takes over, with its branch kept.
        let far = Vector3::new(0.0, 0.0, 3.0);
        ap.accept_attitude_setpoint(1_250_000, AttitudeSetpoint { mrp: far, time_boot_ms: 1250 });
        assert_eq!(ap.control(1_250_000), Control::Pd { position_m: Vector3::new(0.0, 0.0, 5.0), mrp: far });
    }

    #[test]
    fn a_paused_stream_stops_flying_the_last_setpoint_after_two_periods_and_the_jitter() {
        let body = ground();
        let mut ap = Autopilot::new(AutopilotConfig::default(), &body);
        // A 1 kHz stream with a bang-bang attitude command, as the GSMC sends.
        let far = Vector3::new(20.0, -5.0, 3.0);
        for k in 0..=1_200u64 {
            let t = k * 1_000;
            ap.accept_position_setpoint(t, position((t / 1000) as u32), &body);
            ap.accept_attitude_setpoint(t, AttitudeSetpoint { mrp: far, time_boot_ms: (t / 1000) as u32 });
        }
        ap.arm_disarm(true, false, 1_200_000, &body, true);
        ap.set_mode(FlightMode::Offboard, 1_200_000, &body, true);
        assert_eq!(ap.stale_after_us(), 6_000, "two 1 ms periods + 4 ms jitter");
        let flying = RigidBodyState::at_rest(Vector3::new(0.3, 0.0, 4.0), UnitQuaternion::identity());
        // 6 ms without setpoints: still the last one.
        assert_eq!(ap.update(1_206_000, &flying, false), None);
        assert_eq!(ap.control(1_206_000), Control::Pd { position_m: Vector3::new(0.0, 0.0, 5.0), mrp: far });
        // 7 ms: the vehicle holds where it is, still in Offboard.
        assert_eq!(ap.update(1_207_000, &flying, false), None);
        assert!(ap.holding_stale_stream());
        assert_eq!(ap.mode(), FlightMode::Offboard);
        assert_eq!(ap.control(1_207_000), held(1_207_000, flying.position_m));
        // A setpoint resumes the stream.
        ap.accept_attitude_setpoint(1_230_000, AttitudeSetpoint { mrp: far, time_boot_ms: 1230 });
        assert!(!ap.holding_stale_stream());
        assert_eq!(ap.control(1_230_000), Control::Pd { position_m: Vector3::new(0.0, 0.0, 5.0), mrp: far });
        // The offboard loss still comes at the loss timeout.
        assert_eq!(ap.update(2_231_000, &flying, false), Some(AutopilotEvent::OffboardLost));
        assert_eq!(ap.mode(), FlightMode::Hold);
    }

    /// A PX4 vehicle in Offboard on a 1 kHz position + attitude stream until 1.2 s, flying.
    fn px4_in_offboard(action: OffboardLossAction) -> (Autopilot, RigidBodyState) {
        let config = AutopilotConfig { firmware: Firmware::Px4, offboard_loss_action: action, ..Default::default() };
        let body = ground();
        let mut ap = Autopilot::new(config, &body);
        for k in 0..=1_200u64 {
            let t = k * 1_000;
            ap.accept_position_setpoint(t, position((t / 1000) as u32), &body);
            ap.accept_attitude_setpoint(t, AttitudeSetpoint { mrp: Vector3::x(), time_boot_ms: (t / 1000) as u32 });
        }
        assert_eq!(ap.arm_disarm(true, false, 1_200_000, &body, true), Outcome::Accepted);
        assert_eq!(ap.set_mode(FlightMode::Offboard, 1_200_000, &body, true), Outcome::Accepted);
        (ap, RigidBodyState::at_rest(Vector3::new(30.0, 0.0, 4.0), UnitQuaternion::identity()))
    }

    #[test]
    fn px4_flies_a_paused_streams_last_setpoint_until_the_loss_timeout() {
        let (mut ap, flying) = px4_in_offboard(OffboardLossAction::Hold);
        let last = Control::Pd { position_m: Vector3::new(0.0, 0.0, 5.0), mrp: Vector3::x() };
        for t in [1_207_000, 1_500_000, 2_200_000] {
            assert_eq!(ap.update(t, &flying, false), None);
            assert!(!ap.holding_stale_stream());
            assert_eq!(ap.control(t), last, "at {t} µs");
        }
        assert_eq!(ap.update(2_200_001, &flying, false), Some(AutopilotEvent::OffboardLost));
        assert_eq!(ap.mode(), FlightMode::Hold);
        assert_eq!(ap.control(2_300_000), held(2_200_001, flying.position_m));
    }

    #[test]
    fn com_obl_rc_act_chooses_px4s_action() {
        let actions: Vec<_> = (-1..=8).map(OffboardLossAction::from_px4).collect();
        use OffboardLossAction::*;
        assert_eq!(actions, [Return, Return, Return, Return, Return, Land, Hold, Terminate, Disarm, Return]);
        let lost = |action| {
            let (mut ap, flying) = px4_in_offboard(action);
            assert_eq!(ap.update(2_200_001, &flying, false), Some(AutopilotEvent::OffboardLost));
            (ap, flying)
        };
        let (ap, _) = lost(Return);
        assert_eq!((ap.mode(), ap.status()), (FlightMode::Return, VehicleStatus::Critical));
        let Control::Hold(reference) = ap.control(2_300_000) else { panic!("RTL flies the hold controller") };
        assert_eq!(reference.return_path.map(|p| (p.home_m, p.altitude_m)), Some((ground().position_m, 60.0)));
        let (ap, _) = lost(Land);
        assert_eq!(ap.mode(), FlightMode::Land);
        let (ap, _) = lost(Disarm);
        assert!(!ap.armed());
        assert_eq!((ap.mode(), ap.status()), (FlightMode::Hold, VehicleStatus::Standby));
        let (mut ap, flying) = lost(Terminate);
        assert_eq!((ap.armed(), ap.status(), ap.control(2_300_000)), (true, VehicleStatus::Terminated, Control::Idle));
        assert_eq!(ap.update(2_300_000, &flying, false), None, "the failsafe once");
        ap.accept_position_setpoint(2_400_000, position(2400), &flying);
        assert_eq!(ap.control(2_400_000), Control::Idle, "termination never clears");
        let refused = Outcome::TemporarilyRejected(Refusal::Terminated);
        assert_eq!(ap.set_mode(FlightMode::Hold, 2_400_000, &flying, false), refused);
        // This project's firmware holds whatever the action says.
        let config = AutopilotConfig { offboard_loss_action: Land, ..Default::default() };
        let mut ap = Autopilot::new(config, &ground());
        stream(&mut ap, 0, 1_100_000, &ground());
        ap.arm_disarm(true, false, 1_100_000, &ground(), true);
        ap.set_mode(FlightMode::Offboard, 1_100_000, &ground(), true);
        assert_eq!(ap.update(2_100_001, &flying, false), Some(AutopilotEvent::OffboardLost));
        assert_eq!(ap.mode(), FlightMode::Hold);
    }

    #[test]
    fn px4_returns_to_offboard_when_setpoints_resume_unless_the_user_took_over() {
        for action in [OffboardLossAction::Return, OffboardLossAction::Land, OffboardLossAction::Hold] {
            let (mut ap, flying) = px4_in_offboard(action);
            ap.update(2_200_001, &flying, false);
            assert!(ap.critical());
            ap.accept_position_setpoint(3_000_000, position(3000), &flying);
            assert_eq!((ap.mode(), ap.status()), (FlightMode::Offboard, VehicleStatus::Active), "{action:?}");
            assert_eq!(
                ap.control(3_000_000),
                Control::Pd { position_m: Vector3::new(0.0, 0.0, 5.0), mrp: level_mrp(0.0) }
            );
        }
        let (mut ap, flying) = px4_in_offboard(OffboardLossAction::Return);
        ap.update(2_200_001, &flying, false);
        assert_eq!(ap.set_mode(FlightMode::Hold, 2_500_000, &flying, false), Outcome::Accepted);
        ap.accept_position_setpoint(3_000_000, position(3000), &flying);
        assert_eq!(ap.mode(), FlightMode::Hold, "the user's mode stays");
    }

    #[test]
    fn in_effect_follows_what_the_pd_flies() {
        let body = ground();
        let mut ap = Autopilot::new(AutopilotConfig::default(), &body);
        assert_eq!(ap.in_effect(0), None, "disarmed");
        stream(&mut ap, 0, 1_100_000, &body); // position only, last one at 1.1 s
        ap.arm_disarm(true, false, 1_120_000, &body, true);
        let own = |since_us| TargetOrigin::Own { since_us };
        assert_eq!(ap.in_effect(1_120_000), Some(InEffect { position: own(1_120_000), attitude: own(1_120_000) }));
        ap.set_mode(FlightMode::Offboard, 1_130_000, &body, true);
        // The position received at 1.1 s acts from the switch; the level attitude derives from it.
        let received = TargetOrigin::Received { since_us: 1_130_000 };
        assert_eq!(ap.in_effect(1_130_000), Some(InEffect { position: received, attitude: own(1_130_000) }));
        ap.accept_attitude_setpoint(1_140_000, AttitudeSetpoint { mrp: Vector3::zeros(), time_boot_ms: 1140 });
        let attitude = TargetOrigin::Received { since_us: 1_140_000 };
        assert_eq!(ap.in_effect(1_140_000), Some(InEffect { position: received, attitude }));
        // Stale, then lost: the vehicle's own hold.
        ap.update(1_300_000, &body, true);
        assert!(ap.holding_stale_stream());
        assert_eq!(ap.in_effect(1_300_000).map(|e| e.position), Some(own(1_300_000)));
    }

    #[test]
    fn a_slow_stream_is_not_stale_between_its_setpoints() {
        let body = ground();
        let mut ap = Autopilot::new(AutopilotConfig::default(), &body);
        stream(&mut ap, 0, 1_100_000, &body); // 20 Hz, as MAVSDK's Offboard
        ap.arm_disarm(true, false, 1_100_000, &body, true);
        ap.set_mode(FlightMode::Offboard, 1_100_000, &body, true);
        assert_eq!(ap.stale_after_us(), 104_000);
        assert_eq!(ap.update(1_200_000 + 4_000, &body, true), None);
        assert!(!ap.holding_stale_stream(), "a setpoint lost, the next 4 ms late: in time");
        assert_eq!(ap.update(1_200_000 + 5_000, &body, true), None);
        assert!(ap.holding_stale_stream());
    }
}
