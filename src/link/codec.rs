//! The companion's MAVLink codec, pure: datagrams → frames (with their raw bytes, for the
//! tlog), wire messages → domain values in the control frames (ENU / RFU), and domain values
//! → the messages the companion sends (heartbeat, setpoints, commands, TIMESYNC).
//!
//! No sockets, no clocks, no logging: every function is a function of its arguments, tested
//! with golden frames made by pymavlink (an independent implementation). Nothing here can
//! panic on network data: a bad frame is skipped by the crate's reader (CRC), an undecodable
//! payload is returned as an error to count, and a non-finite or malformed value is rejected
//! before it can reach the guidance.

use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavParamType, MavResult, MavState,
    MavType, PositionTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA, ODOMETRY_DATA, SET_ATTITUDE_TARGET_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA, TIMESYNC_DATA,
};
use mavlink::error::{MessageReadError, ParserError};
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkReader, Message};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::axes::{swap, swap_quaternion};
use super::signing::Signer;
use formation_physics::plant::RigidBodyState;

/// SET_POSITION_TARGET_LOCAL_NED type_mask: position only (velocity, acceleration, yaw and
/// yaw rate ignored), PROTOCOL.md.
pub(crate) const POSITION_ONLY_TYPE_MASK: u16 = 3576;
/// SET_ATTITUDE_TARGET type_mask: attitude only (body rates and throttle ignored).
pub(crate) const ATTITUDE_ONLY_TYPE_MASK: u8 = 71;
/// Every vehicle's autopilot is component 1 (PROTOCOL.md).
pub(crate) const AUTOPILOT_COMPONENT_ID: u8 = 1;
/// Length of a parameter id on the wire (null-padded, no terminator at exactly 16).
pub(crate) const PARAM_ID_LEN: usize = 16;
/// Telemetry quaternions must be unit length within this (f32 on the wire leaves ~1e-7).
pub(crate) const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;
/// MAVLink message id of ODOMETRY, the stream the companion asks for at its guidance rate.
pub(crate) const ODOMETRY_MESSAGE_ID: u32 = 331;
/// MAVLink message id of POSITION_TARGET_LOCAL_NED: the setpoint in effect, which the
/// companion asks the vehicle to report so it can measure the loop delay.
pub(crate) const POSITION_TARGET_MESSAGE_ID: u32 = 85;
/// MAVLink message ids of the fallback state's two halves: LOCAL_POSITION_NED and
/// ATTITUDE_QUATERNION.
pub(crate) const FALLBACK_MESSAGE_IDS: [u32; 2] = [32, 31];
/// MAV_CMD_SET_MESSAGE_INTERVAL's interval that turns a stream off (common.xml).
pub(crate) const INTERVAL_DISABLED_US: f32 = -1.0;

/// PX4 main modes and sub modes (`px4_custom_mode.h`), as PROTOCOL.md lists them.
const PX4_MAIN_AUTO: u8 = 4;
const PX4_MAIN_OFFBOARD: u8 = 6;
const PX4_SUB_AUTO_LOITER: u8 = 3;
const PX4_SUB_AUTO_LAND: u8 = 6;
/// [`Px4Mode::Land`]'s descent rate, m/s (PROTOCOL.md): LAND descends level and disarms on
/// touchdown.
pub(crate) const LAND_SPEED_MPS: f64 = 0.5;

/// A PX4 flight mode as the heartbeat's `custom_mode` encodes it (`main << 16 | sub << 24`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Px4Mode {
    /// OFFBOARD (main 6): the vehicle tracks the companion's setpoints.
    Offboard,
    /// AUTO.LOITER (main 4, sub 3), which PX4 and MAVSDK call Hold.
    Hold,
    /// AUTO.LAND (main 4, sub 6).
    Land,
    /// Any other mode, kept by number.
    Other {
        /// PX4 main mode (`custom_mode` bits 16–23).
        main: u8,
        /// PX4 sub mode (`custom_mode` bits 24–31).
        sub: u8,
    },
}

impl Px4Mode {
    /// The mode of a heartbeat's `custom_mode`.
    pub(crate) fn from_custom_mode(custom_mode: u32) -> Px4Mode {
        let main = ((custom_mode >> 16) & 0xff) as u8;
        let sub = ((custom_mode >> 24) & 0xff) as u8;
        match (main, sub) {
            (PX4_MAIN_OFFBOARD, _) => Px4Mode::Offboard,
            (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER) => Px4Mode::Hold,
            (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND) => Px4Mode::Land,
            (main, sub) => Px4Mode::Other { main, sub },
        }
    }

    /// PX4 main and sub mode, as DO_SET_MODE's param2 and param3 take them.
    pub(crate) fn main_sub(self) -> (u8, u8) {
        match self {
            Px4Mode::Offboard => (PX4_MAIN_OFFBOARD, 0),
            Px4Mode::Hold => (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
            Px4Mode::Land => (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
            Px4Mode::Other { main, sub } => (main, sub),
        }
    }
}

impl std::fmt::Display for Px4Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Px4Mode::Offboard => f.write_str("OFFBOARD"),
            Px4Mode::Hold => f.write_str("HOLD"),
            Px4Mode::Land => f.write_str("LAND"),
            Px4Mode::Other { main, sub } => write!(f, "PX4 mode {main}.{sub}"),
        }
    }
}

/// What a vehicle's heartbeat says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Heartbeat {
    /// Flight mode (meaningful when `custom_mode_enabled`).
    pub mode: Px4Mode,
    /// `base_mode` has SAFETY_ARMED.
    pub(crate) armed: bool,
    /// `base_mode` has CUSTOM_MODE_ENABLED (PX4 always sets it).
    pub(crate) custom_mode_enabled: bool,
    /// `system_status` (standby, active, critical, ...).
    pub(crate) status: MavState,
    /// `type` (a hexarotor for this project's vehicles).
    pub(crate) mav_type: MavType,
    /// `autopilot` (PX4 for a PX4 vehicle; the SITL says the same).
    pub(crate) autopilot: MavAutopilot,
}

/// One consistent state sample in the control frames, with its time on the vehicle's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSample {
    /// Position, velocity (ground ENU), attitude (body RFU → ENU) and body rates (RFU).
    pub state: RigidBodyState,
    /// Time of the sample since the vehicle's boot, µs.
    pub(crate) time_us: u64,
    /// ODOMETRY's `reset_counter`: the estimator's resets so far, wrapping at 256 (0 for a
    /// state pieced together from LOCAL_POSITION_NED and ATTITUDE_QUATERNION).
    pub(crate) reset_counter: u8,
}

/// LOCAL_POSITION_NED in the control frame: half of the fallback state when a vehicle sends
/// no ODOMETRY.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalPosition {
    /// Position, ground ENU, m.
    pub(crate) position_m: Vector3<f64>,
    /// Velocity, ground ENU, m/s.
    pub(crate) velocity_mps: Vector3<f64>,
    /// The message's `time_boot_ms` (vehicle clock) in µs.
    pub(crate) time_us: u64,
}

/// ATTITUDE_QUATERNION in the control frames: the other half of the fallback state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSample {
    /// Attitude, body RFU → ground ENU, unit, `w ≥ 0` as sent.
    pub(crate) attitude: UnitQuaternion<f64>,
    /// Body rates, RFU, rad/s.
    pub(crate) angular_velocity_radps: Vector3<f64>,
    /// The message's `time_boot_ms` (vehicle clock) in µs.
    pub(crate) time_us: u64,
}

/// A PARAM_VALUE as it arrived; `link::params` decodes its value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamReport {
    /// The id, null-padded.
    pub(crate) id: [u8; PARAM_ID_LEN],
    /// `param_value`, still in the wire encoding.
    pub(crate) value: f32,
    /// `param_type`.
    pub(crate) kind: MavParamType,
}

/// One message from a vehicle, decoded: telemetry in the control frames (ENU / RFU), the
/// answers the companion waits for (COMMAND_ACK, TIMESYNC), and anything else by id.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VehicleMessage {
    /// HEARTBEAT.
    Heartbeat(Heartbeat),
    /// ODOMETRY: one consistent state (preferred).
    Odometry(StateSample),
    /// LOCAL_POSITION_NED (fallback, with ATTITUDE_QUATERNION).
    LocalPosition(LocalPosition),
    /// ATTITUDE_QUATERNION (fallback, with LOCAL_POSITION_NED).
    AttitudeQuaternion(AttitudeSample),
    /// COMMAND_ACK.
    CommandAck {
        /// The MAV_CMD acknowledged (the only link to the command sent).
        command: MavCmd,
        /// Accepted, in progress, or why not.
        result: MavResult,
        /// Addressed system (0 from senders that leave the extension out).
        target_system: u8,
        /// Addressed component (0 as for `target_system`).
        target_component: u8,
    },
    /// TIMESYNC: a request (`tc1 == 0`) or an answer.
    Timesync {
        /// `tc1`, ns (0 in a request).
        tc1: i64,
        /// `ts1`, ns.
        ts1: i64,
        /// Addressed system (0: broadcast or a sender without the extension).
        target_system: u8,
    },
    /// POSITION_TARGET_LOCAL_NED: the position setpoint the vehicle flies now, as it arrived
    /// (NED, f32), and the vehicle time it began to act.
    PositionTarget {
        /// `time_boot_ms` of the report: when the setpoint began to act, ms.
        effect_ms: u32,
        /// The setpoint's `x, y, z` exactly as carried (NED, m).
        position_ned: [f32; 3],
    },
    /// PARAM_VALUE: one parameter as the vehicle holds it, still in its wire encoding.
    ParamValue(ParamReport),
    /// PARAM_ERROR: a parameter read or set that failed.
    ParamError {
        /// The id asked for, null-padded.
        id: [u8; 16],
        /// Why.
        error: mavlink::dialects::common::MavParamError,
    },
    /// AUTOPILOT_VERSION.
    AutopilotVersion {
        /// `flight_sw_version`: major, minor, patch, release type, one byte each.
        flight_sw_version: u32,
        /// `capabilities` (MAV_PROTOCOL_CAPABILITY bits).
        capabilities: u64,
    },
    /// SYS_STATUS: the battery's voltage and charge (the rest of the message is not used).
    SysStatus(super::battery::BatteryReport),
    /// BATTERY_STATUS of the vehicle's first battery (`id` 0, the one SYS_STATUS reports);
    /// another battery's is [`VehicleMessage::Other`].
    BatteryStatus(super::battery::BatteryReport),
    /// Any other message (counted, otherwise ignored).
    Other {
        /// Its MAVLink message id.
        message_id: u32,
    },
}

/// Why a decoded message was not accepted as telemetry.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TelemetryError {
    /// NaN or infinite field.
    #[error("{message}.{field} is not finite")]
    NonFinite {
        /// The message, by its MAVLink name.
        message: &'static str,
        /// The field, by its MAVLink name.
        field: &'static str,
    },
    /// A quaternion whose norm is not 1 within `QUATERNION_NORM_TOLERANCE` (1e-3).
    #[error("{message}.q has norm {norm}: it must be 1 within 1e-3")]
    NonUnitQuaternion {
        /// The message, by its MAVLink name.
        message: &'static str,
        /// The norm of its `q`.
        norm: f64,
    },
    /// ODOMETRY in frames the companion cannot interpret.
    #[error("ODOMETRY in frame {frame_id:?} / child frame {child_frame_id:?}: expected MAV_FRAME_LOCAL_NED / MAV_FRAME_BODY_FRD (or LOCAL_NED)")]
    UnsupportedFrame {
        /// `frame_id`.
        frame_id: MavFrame,
        /// `child_frame_id`.
        child_frame_id: MavFrame,
    },
}

fn finite(message: &'static str, field: &'static str, value: f32) -> Result<f64, TelemetryError> {
    if value.is_finite() {
        Ok(f64::from(value))
    } else {
        Err(TelemetryError::NonFinite { message, field })
    }
}

fn vector(message: &'static str, fields: [&'static str; 3], values: [f32; 3]) -> Result<Vector3<f64>, TelemetryError> {
    Ok(Vector3::new(
        finite(message, fields[0], values[0])?,
        finite(message, fields[1], values[1])?,
        finite(message, fields[2], values[2])?,
    ))
}

/// A wire quaternion `(w, x, y, z)` body FRD → NED as a unit quaternion body RFU → ENU.
fn attitude_from_wire(message: &'static str, q: [f32; 4]) -> Result<UnitQuaternion<f64>, TelemetryError> {
    let mut components = [0.0; 4];
    for (slot, value) in components.iter_mut().zip(q) {
        *slot = finite(message, "q", value)?;
    }
    let ned = Quaternion::new(components[0], components[1], components[2], components[3]);
    let norm = ned.norm();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(TelemetryError::NonUnitQuaternion { message, norm });
    }
    Ok(UnitQuaternion::new_normalize(swap_quaternion(&ned)))
}

/// Interprets a decoded message as a domain value in the control frames.
pub fn interpret(message: &MavMessage) -> Result<VehicleMessage, TelemetryError> {
    match message {
        MavMessage::HEARTBEAT(h) => Ok(VehicleMessage::Heartbeat(Heartbeat {
            mode: Px4Mode::from_custom_mode(h.custom_mode),
            armed: h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode_enabled: h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            status: h.system_status,
            mav_type: h.mavtype,
            autopilot: h.autopilot,
        })),
        MavMessage::ODOMETRY(o) => odometry(o).map(VehicleMessage::Odometry),
        MavMessage::LOCAL_POSITION_NED(p) => {
            const NAME: &str = "LOCAL_POSITION_NED";
            Ok(VehicleMessage::LocalPosition(LocalPosition {
                position_m: swap(&vector(NAME, ["x", "y", "z"], [p.x, p.y, p.z])?),
                velocity_mps: swap(&vector(NAME, ["vx", "vy", "vz"], [p.vx, p.vy, p.vz])?),
                time_us: u64::from(p.time_boot_ms) * 1000,
            }))
        }
        MavMessage::ATTITUDE_QUATERNION(a) => {
            const NAME: &str = "ATTITUDE_QUATERNION";
            Ok(VehicleMessage::AttitudeQuaternion(AttitudeSample {
                attitude: attitude_from_wire(NAME, [a.q1, a.q2, a.q3, a.q4])?,
                angular_velocity_radps: swap(&vector(
                    NAME,
                    ["rollspeed", "pitchspeed", "yawspeed"],
                    [a.rollspeed, a.pitchspeed, a.yawspeed],
                )?),
                time_us: u64::from(a.time_boot_ms) * 1000,
            }))
        }
        MavMessage::COMMAND_ACK(a) => Ok(VehicleMessage::CommandAck {
            command: a.command,
            result: a.result,
            target_system: a.target_system,
            target_component: a.target_component,
        }),
        MavMessage::TIMESYNC(t) => {
            Ok(VehicleMessage::Timesync { tc1: t.tc1, ts1: t.ts1, target_system: t.target_system })
        }
        MavMessage::POSITION_TARGET_LOCAL_NED(p) => {
            Ok(VehicleMessage::PositionTarget { effect_ms: p.time_boot_ms, position_ned: [p.x, p.y, p.z] })
        }
        MavMessage::PARAM_VALUE(v) => Ok(VehicleMessage::ParamValue(ParamReport {
            id: v.param_id.into(),
            value: v.param_value,
            kind: v.param_type,
        })),
        MavMessage::PARAM_ERROR(e) => Ok(VehicleMessage::ParamError { id: e.param_id.into(), error: e.error }),
        MavMessage::AUTOPILOT_VERSION(v) => Ok(VehicleMessage::AutopilotVersion {
            flight_sw_version: v.flight_sw_version,
            capabilities: v.capabilities.bits(),
        }),
        MavMessage::SYS_STATUS(s) => Ok(VehicleMessage::SysStatus(super::battery::sys_status(s))),
        MavMessage::BATTERY_STATUS(b) if b.id == 0 => {
            Ok(VehicleMessage::BatteryStatus(super::battery::battery_status(b)))
        }
        other => Ok(VehicleMessage::Other { message_id: other.message_id() }),
    }
}

/// An ODOMETRY as one consistent state sample in the control frames: position and attitude
/// from LOCAL_NED, the body-FRD velocity rotated into the ground frame with the same sample's
/// attitude.
fn odometry(o: &ODOMETRY_DATA) -> Result<StateSample, TelemetryError> {
    const NAME: &str = "ODOMETRY";
    if o.frame_id != MavFrame::MAV_FRAME_LOCAL_NED {
        return Err(TelemetryError::UnsupportedFrame { frame_id: o.frame_id, child_frame_id: o.child_frame_id });
    }
    let attitude = attitude_from_wire(NAME, o.q)?;
    let position_m = swap(&vector(NAME, ["x", "y", "z"], [o.x, o.y, o.z])?);
    let velocity = swap(&vector(NAME, ["vx", "vy", "vz"], [o.vx, o.vy, o.vz])?);
    // PROTOCOL.md: the velocity is in body FRD; rotate it into the ground frame with
    // this same sample's attitude. A LOCAL_NED child frame means ground already.
    let velocity_mps = match o.child_frame_id {
        MavFrame::MAV_FRAME_BODY_FRD => attitude * velocity,
        MavFrame::MAV_FRAME_LOCAL_NED => velocity,
        child_frame_id => return Err(TelemetryError::UnsupportedFrame { frame_id: o.frame_id, child_frame_id }),
    };
    let angular_velocity_radps =
        swap(&vector(NAME, ["rollspeed", "pitchspeed", "yawspeed"], [o.rollspeed, o.pitchspeed, o.yawspeed])?);
    Ok(StateSample {
        state: RigidBodyState { position_m, velocity_mps, attitude, angular_velocity_radps },
        time_us: o.time_usec,
        reset_counter: o.reset_counter,
    })
}

/// The `x, y, z` (NED, f32) of a SET_POSITION_TARGET_LOCAL_NED, as it goes on the wire.
pub(crate) fn position_target_ned(message: &MavMessage) -> Option<[f32; 3]> {
    match message {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(p) => Some([p.x, p.y, p.z]),
        _ => None,
    }
}

/// One frame of a datagram: who sent it, its exact bytes (for the tlog), and its payload
/// decoded, or the reason it did not decode (an unknown enum value rejects a whole message).
pub struct Frame {
    /// Sender and sequence number.
    pub header: MavHeader,
    /// The frame as received, for the tlog.
    pub(crate) raw: MAVLinkMessageRaw,
    /// The payload decoded, or why it did not decode.
    pub message: Result<MavMessage, ParserError>,
}

impl Frame {
    /// The frame's bytes as received, signature included.
    pub(crate) fn bytes(&self) -> &[u8] {
        match &self.raw {
            MAVLinkMessageRaw::V1(raw) => raw.raw_bytes(),
            MAVLinkMessageRaw::V2(raw) => raw.raw_bytes(),
        }
    }
}

/// Splits a datagram into its CRC-valid frames (several per datagram are allowed; garbage in
/// between is skipped by the reader) and calls `each` with every one. Returns the number of
/// frames.
pub fn decode_datagram(bytes: &[u8], mut each: impl FnMut(Frame)) -> usize {
    let mut reader = MavlinkReader::with_capacity(0, bytes);
    let mut count = 0;
    loop {
        match reader.read_any_raw_message::<MavMessage>() {
            Ok(raw) => {
                count += 1;
                let header = MavHeader {
                    system_id: raw.system_id(),
                    component_id: raw.component_id(),
                    sequence: raw.sequence(),
                };
                let message = MavMessage::parse(raw.version(), raw.message_id(), raw.payload());
                each(Frame { header, raw, message });
            }
            // End of the datagram (or an I/O error, impossible on a slice): done.
            Err(MessageReadError::Io(_)) => break,
            // The raw reader does not parse, but be robust to any future variant.
            Err(MessageReadError::Parse(_)) => continue,
        }
    }
    count
}

/// The companion's identity on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    /// System id (PROTOCOL.md: 245).
    pub system_id: u8,
    /// Component id (PROTOCOL.md: 191, onboard computer).
    pub component_id: u8,
}

/// Encodes `message` as one MAVLink 2 frame and appends its bytes to `out`. A fresh raw buffer
/// each time (PROTOCOL.md: a reused one keeps the flags of an earlier signed message).
pub fn encode_into(out: &mut Vec<u8>, identity: Identity, sequence: u8, message: &MavMessage) {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        MavHeader { system_id: u32::from(identity.system_id), component_id: identity.component_id, sequence },
        message,
    );
    out.extend_from_slice(raw.raw_bytes());
}

/// [`encode_into`] for a signed link: the frame carries the signed flag, `signer`'s link id,
/// its next timestamp for a frame sent at `now` (10 µs units since 2015) and the signature.
/// Returns how far that timestamp is ahead of `now`.
pub fn encode_signed_into(
    out: &mut Vec<u8>,
    identity: Identity,
    sequence: u8,
    message: &MavMessage,
    signer: &mut Signer,
    now: u64,
) -> u64 {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message_for_signing(
        MavHeader { system_id: u32::from(identity.system_id), component_id: identity.component_id, sequence },
        message,
    );
    let lead = signer.sign(&mut raw, now);
    out.extend_from_slice(raw.raw_bytes());
    lead
}

/// The companion's heartbeat (PROTOCOL.md: an onboard controller, no autopilot).
pub fn companion_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// SET_POSITION_TARGET_LOCAL_NED, position only, for the commanded position `r̄` (ENU).
pub fn position_target(target_system: u8, time_boot_ms: u32, position_enu_m: &Vector3<f64>) -> MavMessage {
    let ned = swap(position_enu_m);
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x: ned.x as f32,
        y: ned.y as f32,
        z: ned.z as f32,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_retain(POSITION_ONLY_TYPE_MASK),
        target_system,
        target_component: AUTOPILOT_COMPONENT_ID,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// SET_ATTITUDE_TARGET, attitude only, for the commanded attitude `q̄` (body RFU → ENU).
/// The quaternion is sent with its sign: `w < 0` is an MRP beyond a half turn.
pub fn attitude_target(target_system: u8, time_boot_ms: u32, attitude_enu: &Quaternion<f64>) -> MavMessage {
    let q = wire_quaternion(&swap_quaternion(attitude_enu));
    set_attitude_target(target_system, time_boot_ms, q, ATTITUDE_ONLY_TYPE_MASK, [0.0; 3])
}

/// A quaternion's `(w, x, y, z)` as SET_ATTITUDE_TARGET carries it (f32).
pub(crate) fn wire_quaternion(q: &Quaternion<f64>) -> [f32; 4] {
    [q.w as f32, q.i as f32, q.j as f32, q.k as f32]
}

/// SET_ATTITUDE_TARGET with `q` and `thrust_body` as given, body rates and throttle 0.
fn set_attitude_target(
    target_system: u8,
    time_boot_ms: u32,
    q: [f32; 4],
    type_mask: u8,
    thrust_body: [f32; 3],
) -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q,
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.0,
        thrust: 0.0,
        target_system,
        target_component: AUTOPILOT_COMPONENT_ID,
        type_mask: AttitudeTargetTypemask::from_bits_retain(type_mask),
        thrust_body,
    })
}

/// SET_ATTITUDE_TARGET type_mask of the PX4 route: body rates ignored (1 | 2 | 4), the 3-D
/// `thrust_body` used (bit 32, ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET); attitude and throttle
/// bits clear, as PX4's `handle_message_set_attitude_target` needs them to publish the
/// attitude setpoint with that thrust.
pub const ATTITUDE_THRUST_BODY_TYPE_MASK: u8 = 39;

/// SET_ATTITUDE_TARGET of the PX4 route: the attitude `q` (body FRD → NED, as sent) and the
/// normalised body thrust `thrust_body` (FRD).
pub(crate) fn attitude_thrust_target(
    target_system: u8,
    time_boot_ms: u32,
    q: [f32; 4],
    thrust_body: [f32; 3],
) -> MavMessage {
    set_attitude_target(target_system, time_boot_ms, q, ATTITUDE_THRUST_BODY_TYPE_MASK, thrust_body)
}

/// A command the companion sends (COMMAND_LONG).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VehicleCommand {
    /// MAV_CMD_COMPONENT_ARM_DISARM, param1 = 1.
    Arm,
    /// MAV_CMD_COMPONENT_ARM_DISARM, param1 = 0.
    Disarm,
    /// MAV_CMD_DO_SET_MODE with a PX4 custom mode.
    SetMode(Px4Mode),
    /// MAV_CMD_SET_MESSAGE_INTERVAL (511).
    SetMessageInterval {
        /// The MAVLink id of the message to stream.
        message_id: u32,
        /// Interval in µs (-1 disables, 0 is the default rate).
        interval_us: f32,
    },
    /// MAV_CMD_REQUEST_MESSAGE (512): send this message once.
    RequestMessage {
        /// The MAVLink id of the message.
        message_id: u32,
    },
}

impl VehicleCommand {
    /// The MAV_CMD it is sent as, which its COMMAND_ACK carries back.
    pub(crate) fn mav_cmd(&self) -> MavCmd {
        match self {
            VehicleCommand::Arm | VehicleCommand::Disarm => MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            VehicleCommand::SetMode(_) => MavCmd::MAV_CMD_DO_SET_MODE,
            VehicleCommand::SetMessageInterval { .. } => MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            VehicleCommand::RequestMessage { .. } => MavCmd::MAV_CMD_REQUEST_MESSAGE,
        }
    }

    /// Its seven parameters. Unused ones are 0 (allowed to be NaN, but 0 is what every
    /// receiver accepts).
    pub(crate) fn params(&self) -> [f32; 7] {
        match *self {
            VehicleCommand::Arm => [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            VehicleCommand::Disarm => [0.0; 7],
            VehicleCommand::SetMode(mode) => {
                let (main, sub) = mode.main_sub();
                let base = f32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits());
                [base, f32::from(main), f32::from(sub), 0.0, 0.0, 0.0, 0.0]
            }
            // A message id is at most 2^24, exactly representable in an f32.
            VehicleCommand::SetMessageInterval { message_id, interval_us } => {
                [message_id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0]
            }
            VehicleCommand::RequestMessage { message_id } => [message_id as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        }
    }
}

impl std::fmt::Display for VehicleCommand {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            VehicleCommand::Arm => f.write_str("arm (MAV_CMD_COMPONENT_ARM_DISARM 1)"),
            VehicleCommand::Disarm => f.write_str("disarm (MAV_CMD_COMPONENT_ARM_DISARM 0)"),
            VehicleCommand::SetMode(mode) => write!(f, "set mode {mode} (MAV_CMD_DO_SET_MODE)"),
            VehicleCommand::SetMessageInterval { message_id, interval_us } => {
                write!(f, "set message {message_id} interval to {interval_us} µs (MAV_CMD_SET_MESSAGE_INTERVAL)")
            }
            VehicleCommand::RequestMessage { message_id } => {
                write!(f, "request message {message_id} (MAV_CMD_REQUEST_MESSAGE)")
            }
        }
    }
}

/// COMMAND_LONG for `command` to vehicle `target_system` (component 1); `confirmation` counts
/// the retransmissions (0 the first time).
pub fn command_long(target_system: u8, command: &VehicleCommand, confirmation: u8) -> MavMessage {
    let p = command.params();
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command: command.mav_cmd(),
        target_system,
        target_component: AUTOPILOT_COMPONENT_ID,
        confirmation,
    })
}

/// What a COMMAND_ACK result means for the sender.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum AckMeaning {
    /// Done.
    Accepted,
    /// Still running; a final ACK follows.
    InProgress,
    /// Will not be done; the result says why.
    Refused,
}

/// Every MAV_RESULT by name, and what it means (handled explicitly, PROTOCOL.md).
pub(crate) fn ack_meaning(result: MavResult) -> (AckMeaning, &'static str) {
    match result {
        MavResult::MAV_RESULT_ACCEPTED => (AckMeaning::Accepted, "ACCEPTED"),
        MavResult::MAV_RESULT_IN_PROGRESS => (AckMeaning::InProgress, "IN_PROGRESS"),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED => (AckMeaning::Refused, "TEMPORARILY_REJECTED"),
        MavResult::MAV_RESULT_DENIED => (AckMeaning::Refused, "DENIED"),
        MavResult::MAV_RESULT_UNSUPPORTED => (AckMeaning::Refused, "UNSUPPORTED"),
        MavResult::MAV_RESULT_FAILED => (AckMeaning::Refused, "FAILED"),
        MavResult::MAV_RESULT_CANCELLED => (AckMeaning::Refused, "CANCELLED"),
        MavResult::MAV_RESULT_COMMAND_LONG_ONLY => (AckMeaning::Refused, "COMMAND_LONG_ONLY"),
        MavResult::MAV_RESULT_COMMAND_INT_ONLY => (AckMeaning::Refused, "COMMAND_INT_ONLY"),
        MavResult::MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME => (AckMeaning::Refused, "COMMAND_UNSUPPORTED_MAV_FRAME"),
        MavResult::MAV_RESULT_NOT_IN_CONTROL => (AckMeaning::Refused, "NOT_IN_CONTROL"),
    }
}

/// A TIMESYNC request: `tc1 = 0`, `ts1 = now` (ns).
pub(crate) fn timesync_request(target_system: u8, now_ns: i64) -> MavMessage {
    MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1: now_ns, target_system, target_component: AUTOPILOT_COMPONENT_ID })
}

/// The answer to a TIMESYNC request: `tc1 = now` (ns), `ts1` mirrored.
pub(crate) fn timesync_answer(target_system: u8, now_ns: i64, request_ts1: i64) -> MavMessage {
    MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: now_ns,
        ts1: request_ts1,
        target_system,
        target_component: AUTOPILOT_COMPONENT_ID,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::MavlinkVersion;

    fn hex(text: &str) -> Vec<u8> {
        (0..text.len()).step_by(2).map(|i| u8::from_str_radix(&text[i..i + 2], 16).unwrap()).collect()
    }

    const COMPANION: Identity = Identity { system_id: 245, component_id: 191 };

    // Golden frames made by pymavlink 2 (common dialect), an implementation independent of
    // the `mavlink` crate; the Python that made each is in its comment.

    /// `set_position_target_local_ned(1234, 2, 1, 1, 3576, 6, 4, -10, 0..)`, seq 7.
    const GOLDEN_POSITION: &str = "fd35000007f5bf540000d20400000000c04000008040000020c10000000000000000000000000000000000000000000000000000000000000000f80d02010111ab";
    /// `set_attitude_target(1234, 2, 1, 71, [-0.5, 0.5, 0.5, -0.5], 0, 0, 0, 0)`, seq 8.
    const GOLDEN_ATTITUDE: &str =
        "fd27000008f5bf520000d2040000000000bf0000003f0000003f000000bf0000000000000000000000000000000002014769ef";
    /// `odometry(5000000, 1, 12, 1, 2, -3, [c, 0, 0, s], 0.5, 0, 0, 0.1, 0.2, 0.3, [nan, 0..],
    /// [nan, 0..], 0, 0, 100)` from system 2, seq 42, c = cos 45°, s = sin 45°.
    const GOLDEN_ODOMETRY: &str = "fde900002a02014b0100404b4c00000000000000803f00000040000040c0f304353f0000000000000000f304353f0000003f0000000000000000cdcccc3dcdcc4c3e9a99993e0000c07f00000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000c07f0000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000010c000064b6f3";
    /// The same with `x = nan`.
    const GOLDEN_ODOMETRY_NAN: &str = "fde900002a02014b0100404b4c00000000000000c07f00000040000040c0f304353f0000000000000000f304353f0000003f0000000000000000cdcccc3dcdcc4c3e9a99993e0000c07f00000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000c07f0000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000010c0000647c2e";
    /// `heartbeat(13, 12, 129, 0x00060000, 4, 3)` from system 1, seq 3.
    const GOLDEN_HEARTBEAT: &str = "fd090000030101000000000006000d0c8104037a36";
    /// `command_ack(400, 0, 0, 0, 245, 191)` from system 1, seq 3.
    const GOLDEN_ACK: &str = "fd0a00000301014d00009001000000000000f5bfd909";

    fn decode_one(bytes: &[u8]) -> Frame {
        let mut frames = Vec::new();
        assert_eq!(decode_datagram(bytes, |f| frames.push(f)), 1);
        frames.pop().unwrap()
    }

    #[test]
    fn position_setpoint_matches_pymavlink_byte_for_byte() {
        let mut out = Vec::new();
        // ENU (4, 6, 10) is NED (6, 4, -10).
        encode_into(&mut out, COMPANION, 7, &position_target(2, 1234, &Vector3::new(4.0, 6.0, 10.0)));
        assert_eq!(out, hex(GOLDEN_POSITION));
    }

    #[test]
    fn attitude_setpoint_keeps_its_sign_and_matches_pymavlink() {
        let mut out = Vec::new();
        // ENU (w, x, y, z) = (-0.5, 0.5, 0.5, 0.5) is NED (-0.5, 0.5, 0.5, -0.5): w < 0 kept.
        encode_into(&mut out, COMPANION, 8, &attitude_target(2, 1234, &Quaternion::new(-0.5, 0.5, 0.5, 0.5)));
        assert_eq!(out, hex(GOLDEN_ATTITUDE));
    }

    #[test]
    fn two_setpoints_share_one_datagram() {
        let mut out = Vec::new();
        encode_into(&mut out, COMPANION, 7, &position_target(2, 1234, &Vector3::new(4.0, 6.0, 10.0)));
        encode_into(&mut out, COMPANION, 8, &attitude_target(2, 1234, &Quaternion::new(-0.5, 0.5, 0.5, 0.5)));
        let mut ids = Vec::new();
        decode_datagram(&out, |f| ids.push((f.header.sequence, f.message.unwrap().message_id())));
        assert_eq!(ids, vec![(7, 84), (8, 82)]);
    }

    #[test]
    fn odometry_decodes_into_enu_with_the_velocity_rotated_to_ground() {
        let frame = decode_one(&hex(GOLDEN_ODOMETRY));
        assert_eq!((frame.header.system_id, frame.header.component_id, frame.header.sequence), (2, 1, 42));
        assert_eq!(frame.bytes(), &hex(GOLDEN_ODOMETRY)[..]);
        let VehicleMessage::Odometry(sample) = interpret(&frame.message.unwrap()).unwrap() else {
            panic!("not odometry")
        };
        assert_eq!(sample.time_us, 5_000_000);
        let s = sample.state;
        assert!((s.position_m - Vector3::new(2.0, 1.0, 3.0)).norm() < 1e-6, "{}", s.position_m);
        // Heading east in NED: body forward points east. Body FRD vx = 0.5 forward → ENU
        // velocity 0.5 east.
        assert!((s.velocity_mps - Vector3::new(0.5, 0.0, 0.0)).norm() < 1e-6, "{}", s.velocity_mps);
        assert!((s.attitude * Vector3::y() - Vector3::x()).norm() < 1e-6, "forward is east");
        // FRD rates (0.1, 0.2, 0.3) are RFU (0.2, 0.1, -0.3).
        assert!((s.angular_velocity_radps - Vector3::new(0.2, 0.1, -0.3)).norm() < 1e-6);
    }

    #[test]
    fn non_finite_telemetry_is_rejected() {
        let frame = decode_one(&hex(GOLDEN_ODOMETRY_NAN));
        assert_eq!(
            interpret(&frame.message.unwrap()),
            Err(TelemetryError::NonFinite { message: "ODOMETRY", field: "x" })
        );
    }

    #[test]
    fn heartbeat_shows_offboard_and_armed() {
        let frame = decode_one(&hex(GOLDEN_HEARTBEAT));
        let VehicleMessage::Heartbeat(h) = interpret(&frame.message.unwrap()).unwrap() else {
            panic!("not a heartbeat")
        };
        assert_eq!(h.mode, Px4Mode::Offboard);
        assert!(h.armed && h.custom_mode_enabled);
        assert_eq!(h.status, MavState::MAV_STATE_ACTIVE);
        assert_eq!(h.mav_type, MavType::MAV_TYPE_HEXAROTOR);
    }

    #[test]
    fn command_ack_names_its_target() {
        let frame = decode_one(&hex(GOLDEN_ACK));
        assert_eq!(
            interpret(&frame.message.unwrap()).unwrap(),
            VehicleMessage::CommandAck {
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                result: MavResult::MAV_RESULT_ACCEPTED,
                target_system: 245,
                target_component: 191
            }
        );
    }

    #[test]
    fn px4_modes_round_trip_through_custom_mode() {
        for (mode, custom) in
            [(Px4Mode::Offboard, 0x0006_0000u32), (Px4Mode::Hold, 0x0304_0000), (Px4Mode::Land, 0x0604_0000)]
        {
            assert_eq!(Px4Mode::from_custom_mode(custom), mode);
            let (main, sub) = mode.main_sub();
            assert_eq!((u32::from(main) << 16) | (u32::from(sub) << 24), custom);
        }
        assert_eq!(Px4Mode::from_custom_mode(0x0002_0000), Px4Mode::Other { main: 2, sub: 0 });
    }

    #[test]
    fn set_mode_sets_the_custom_mode_bit_and_px4_numbers() {
        let MavMessage::COMMAND_LONG(c) = command_long(3, &VehicleCommand::SetMode(Px4Mode::Hold), 2) else {
            panic!("not a command")
        };
        assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!((c.param1, c.param2, c.param3), (1.0, 4.0, 3.0));
        assert_eq!((c.target_system, c.target_component, c.confirmation), (3, 1, 2));
    }

    #[test]
    fn every_result_has_a_name_and_only_accepted_accepts() {
        for value in 0..=10u32 {
            let result: MavResult = num_traits_from(value);
            let (meaning, name) = ack_meaning(result);
            assert!(!name.is_empty());
            assert_eq!(meaning == AckMeaning::Accepted, value == 0, "{name}");
        }
    }

    fn num_traits_from(value: u32) -> MavResult {
        // Decode through the wire so the test does not need num_traits.
        let ack = MavMessage::COMMAND_ACK(mavlink::dialects::common::COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_ACCEPTED,
            progress: 0,
            result_param2: 0,
            target_system: 245,
            target_component: 191,
        });
        let mut bytes = Vec::new();
        encode_into(&mut bytes, Identity { system_id: 1, component_id: 1 }, 0, &ack);
        // Rebuild with the result byte patched (payload offset 2) and a fresh checksum.
        let payload_len = usize::from(bytes[1]);
        let mut payload = bytes[10..10 + payload_len].to_vec();
        payload.resize(10, 0);
        payload[2] = value as u8;
        let message = MavMessage::parse(MavlinkVersion::V2, 77, &payload).unwrap();
        let MavMessage::COMMAND_ACK(a) = message else { unreachable!() };
        a.result
    }

    #[test]
    fn garbage_and_truncated_frames_are_skipped() {
        let mut bytes = vec![0x00, 0xfd, 0x13, 0x37];
        bytes.extend(hex(GOLDEN_HEARTBEAT));
        let mut cut = hex(GOLDEN_ACK);
        cut.truncate(cut.len() - 3);
        bytes.extend(cut);
        let mut ids = Vec::new();
        decode_datagram(&bytes, |f| ids.push(f.message.unwrap().message_id()));
        assert_eq!(ids, vec![0]);
        assert_eq!(decode_datagram(&[], |_| {}), 0);
    }

    #[test]
    fn an_unknown_enum_value_is_an_error_to_count_not_a_crash() {
        // A heartbeat whose `type` byte (payload offset 4) is 250, no such MAV_TYPE.
        let mut bytes = hex(GOLDEN_HEARTBEAT);
        bytes[10 + 4] = 250;
        let crc = mavlink::calculate_crc(&bytes[1..10 + 9], MavMessage::extra_crc(0));
        bytes[19..21].copy_from_slice(&crc.to_le_bytes());
        let frame = decode_one(&bytes);
        assert!(frame.message.is_err());
    }

    #[test]
    fn timesync_answer_mirrors_ts1() {
        let MavMessage::TIMESYNC(t) = timesync_answer(1, 99, 42) else { panic!() };
        assert_eq!((t.tc1, t.ts1), (99, 42));
        let MavMessage::TIMESYNC(t) = timesync_request(1, 7) else { panic!() };
        assert_eq!((t.tc1, t.ts1), (0, 7));
    }
}
