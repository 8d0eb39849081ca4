//! The vehicle's MAVLink codec, pure: datagram → frames (with the reason for every byte run
//! that was not a valid frame), message → bytes, and the wire setpoints (NED / FRD) → the
//! validated control setpoints (ENU / RFU) of [`crate::autopilot`].
//!
//! Framing is done here rather than by `MavlinkReader` because the reader silently skips bad
//! frames, and the vehicle must count what it dropped and why (truncated, bad CRC, unknown
//! message, bad enum value, unsupported flags). Decoding the payload still uses the
//! `mavlink` crate's generated parsers. Nothing here can panic on any input.

use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavResult, COMMAND_ACK_DATA, COMMAND_LONG_DATA, SET_ATTITUDE_TARGET_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::{calculate_crc, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use nalgebra::{Quaternion, Vector3};

use crate::attitude::mrp_from_quaternion_signed;
use crate::autopilot::{AttitudeSetpoint, PositionSetpoint};
use crate::frames::{enu_yaw_from_ned_rad, swap_quaternion, swap_vector};

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const V1_HEADER_LEN: usize = 6;
const V2_HEADER_LEN: usize = 10;
const CHECKSUM_LEN: usize = 2;
const SIGNATURE_LEN: usize = 13;
/// The only incompatibility flag MAVLink 2 defines (signed); a frame with any other must be
/// dropped (MAVLink spec, "incompat_flags").
const IFLAG_SIGNED: u8 = 0x01;

/// Why received bytes were dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DropReason {
    /// No frame start marker: bytes that are not MAVLink at all.
    Garbage,
    /// A frame header announcing more bytes than the datagram holds.
    Truncated,
    /// Checksum mismatch (corrupted or wrong CRC_EXTRA).
    BadCrc,
    /// A MAVLink 2 incompatibility flag this vehicle does not support.
    UnsupportedFlags,
    /// A message id the common dialect does not define (its CRC cannot be checked).
    UnknownMessage,
    /// A valid frame whose payload does not decode (e.g. an enum value out of range).
    InvalidPayload,
    /// Addressed to another system or component.
    WrongTarget,
    /// A setpoint with a bad field (NaN, infinite, non-unit quaternion, unsupported frame
    /// or type_mask).
    InvalidSetpoint,
    /// An unsigned MAVLink 2 frame to a vehicle with a signing key.
    Unsigned,
    /// A MAVLink 1 frame (which cannot be signed) to a vehicle with a signing key.
    Mavlink1,
    /// A signature that does not match the frame and the vehicle's key.
    BadSignature,
    /// A signed frame whose timestamp is not after the last of its (link id, system,
    /// component) stream: a replay, or a copy delayed behind newer frames.
    Replayed,
    /// The first signed frame of a stream, stamped more than a minute from the vehicle's
    /// clock.
    OutsideWindow,
}

impl DropReason {
    /// How many reasons there are.
    pub const COUNT: usize = 13;

    /// Every reason, for reports.
    pub const ALL: [DropReason; DropReason::COUNT] = [
        DropReason::Garbage,
        DropReason::Truncated,
        DropReason::BadCrc,
        DropReason::UnsupportedFlags,
        DropReason::UnknownMessage,
        DropReason::InvalidPayload,
        DropReason::WrongTarget,
        DropReason::InvalidSetpoint,
        DropReason::Unsigned,
        DropReason::Mavlink1,
        DropReason::BadSignature,
        DropReason::Replayed,
        DropReason::OutsideWindow,
    ];

    /// Index into a counter array.
    pub fn index(self) -> usize {
        self as usize
    }

    /// A short name for reports.
    pub fn name(self) -> &'static str {
        match self {
            DropReason::Garbage => "garbage",
            DropReason::Truncated => "truncated",
            DropReason::BadCrc => "bad-crc",
            DropReason::UnsupportedFlags => "unsupported-flags",
            DropReason::UnknownMessage => "unknown-message",
            DropReason::InvalidPayload => "invalid-payload",
            DropReason::WrongTarget => "wrong-target",
            DropReason::InvalidSetpoint => "invalid-setpoint",
            DropReason::Unsigned => "unsigned",
            DropReason::Mavlink1 => "mavlink1",
            DropReason::BadSignature => "bad-signature",
            DropReason::Replayed => "replayed",
            DropReason::OutsideWindow => "outside-window",
        }
    }
}

/// A COMMAND_LONG / COMMAND_INT whose command id the dialect does not know: still answered,
/// with `UNSUPPORTED` (PROTOCOL.md), so its addressing is kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownCommand {
    /// The raw command id.
    pub command: u16,
    /// Addressed system.
    pub target_system: u8,
    /// Addressed component.
    pub target_component: u8,
}

/// How a frame came on the wire, for signing.
#[derive(Debug, Clone, PartialEq)]
pub enum Wire {
    /// MAVLink 1, which cannot be signed.
    V1,
    /// MAVLink 2 without a signature.
    Unsigned,
    /// MAVLink 2 with a signature: the whole frame as received, to check it against.
    Signed(Box<MAVLinkV2MessageRaw>),
}

/// One valid frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    /// A decoded message.
    Message {
        /// Sender and sequence.
        header: MavHeader,
        /// MAVLink 1 or 2.
        version: MavlinkVersion,
        /// The message.
        message: Box<MavMessage>,
        /// Signed or not.
        wire: Wire,
    },
    /// A command with an unknown id.
    UnknownCommand {
        /// Sender and sequence.
        header: MavHeader,
        /// The command.
        command: UnknownCommand,
        /// Signed or not.
        wire: Wire,
    },
}

impl Frame {
    /// The sender's header.
    pub fn header(&self) -> &MavHeader {
        match self {
            Frame::Message { header, .. } | Frame::UnknownCommand { header, .. } => header,
        }
    }

    /// Signed or not.
    pub fn wire(&self) -> &Wire {
        match self {
            Frame::Message { wire, .. } | Frame::UnknownCommand { wire, .. } => wire,
        }
    }
}

/// What one datagram contained.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Datagram {
    /// The valid frames, in order.
    pub frames: Vec<Frame>,
    /// One reason per dropped stretch of bytes (a run of bytes between valid frames counts
    /// once, with the reason of its first frame candidate, or [`DropReason::Garbage`]).
    pub drops: Vec<DropReason>,
}

enum Candidate {
    Frame(Frame, usize),
    /// A well-formed frame with a good checksum that did not decode: skip all of it.
    Rejected(DropReason, usize),
    /// Not a frame here: resynchronise one byte later.
    Miss(DropReason),
}

/// Splits a datagram into frames. Several frames per datagram and garbage between them are
/// fine; every byte ends up in a frame or in a counted drop.
pub fn decode_datagram(bytes: &[u8]) -> Datagram {
    let mut out = Datagram::default();
    let mut run: Option<DropReason> = None;
    let mut i = 0;
    while i < bytes.len() {
        let b = bytes[i];
        if b != STX_V1 && b != STX_V2 {
            run.get_or_insert(DropReason::Garbage);
            i += 1;
            continue;
        }
        match candidate(&bytes[i..]) {
            Candidate::Frame(frame, len) => {
                if let Some(reason) = run.take() {
                    out.drops.push(reason);
                }
                out.frames.push(frame);
                i += len;
            }
            Candidate::Rejected(reason, len) => {
                if let Some(previous) = run.take() {
                    out.drops.push(previous);
                }
                out.drops.push(reason);
                i += len;
            }
            Candidate::Miss(reason) => {
                // The first candidate of a run names it (a stray marker inside the rest of a
                // truncated frame must not relabel it).
                if matches!(run, None | Some(DropReason::Garbage)) {
                    run = Some(reason);
                }
                i += 1;
            }
        }
    }
    if let Some(reason) = run {
        out.drops.push(reason);
    }
    out
}

fn candidate(bytes: &[u8]) -> Candidate {
    let version = if bytes[0] == STX_V2 { MavlinkVersion::V2 } else { MavlinkVersion::V1 };
    let header_len = match version {
        MavlinkVersion::V1 => V1_HEADER_LEN,
        MavlinkVersion::V2 => V2_HEADER_LEN,
    };
    // Marker, length and (MAVLink 2) the incompatibility flags are needed to go on.
    if bytes.len() < 3 {
        return Candidate::Miss(DropReason::Truncated);
    }
    let payload_len = usize::from(bytes[1]);
    let mut signature_len = 0;
    if version == MavlinkVersion::V2 {
        let incompat = bytes[2];
        if incompat & !IFLAG_SIGNED != 0 {
            return Candidate::Miss(DropReason::UnsupportedFlags);
        }
        if incompat & IFLAG_SIGNED != 0 {
            signature_len = SIGNATURE_LEN;
        }
    }
    let frame_len = header_len + payload_len + CHECKSUM_LEN + signature_len;
    if bytes.len() < frame_len {
        return Candidate::Miss(DropReason::Truncated);
    }
    let (sequence, system_id, component_id, message_id) = match version {
        MavlinkVersion::V1 => (bytes[2], bytes[3], bytes[4], u32::from(bytes[5])),
        MavlinkVersion::V2 => (bytes[4], bytes[5], bytes[6], u32::from_le_bytes([bytes[7], bytes[8], bytes[9], 0])),
    };
    if MavMessage::default_message_from_id(message_id).is_none() {
        return Candidate::Miss(DropReason::UnknownMessage);
    }
    let crc_end = header_len + payload_len;
    let expected = u16::from_le_bytes([bytes[crc_end], bytes[crc_end + 1]]);
    if calculate_crc(&bytes[1..crc_end], MavMessage::extra_crc(message_id)) != expected {
        return Candidate::Miss(DropReason::BadCrc);
    }
    let header = MavHeader { system_id: u32::from(system_id), component_id, sequence };
    let payload = &bytes[header_len..crc_end];
    let wire = || wire(version, signature_len > 0, &bytes[..frame_len]);
    match MavMessage::parse(version, message_id, payload) {
        Ok(message) => {
            Candidate::Frame(Frame::Message { header, version, message: Box::new(message), wire: wire() }, frame_len)
        }
        Err(mavlink::error::ParserError::InvalidEnum { enum_type: "MavCmd", .. })
            if message_id == COMMAND_LONG_ID || message_id == COMMAND_INT_ID =>
        {
            Candidate::Frame(Frame::UnknownCommand { header, command: raw_command(payload), wire: wire() }, frame_len)
        }
        Err(_) => Candidate::Rejected(DropReason::InvalidPayload, frame_len),
    }
}

/// How a valid frame of `version` was framed; a signed one keeps its bytes (`frame`, at
/// most 280) for the signature check.
fn wire(version: MavlinkVersion, signed: bool, frame: &[u8]) -> Wire {
    match (version, signed) {
        (MavlinkVersion::V1, _) => Wire::V1,
        (MavlinkVersion::V2, false) => Wire::Unsigned,
        (MavlinkVersion::V2, true) => {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.as_mut_slice()[..frame.len()].copy_from_slice(frame);
            Wire::Signed(Box::new(raw))
        }
    }
}

const COMMAND_INT_ID: u32 = 75;
const COMMAND_LONG_ID: u32 = 76;
/// COMMAND_LONG and COMMAND_INT both carry `command` at byte 28 and the targets at 30, 31.
const RAW_COMMAND_OFFSET: usize = 28;

fn raw_command(payload: &[u8]) -> UnknownCommand {
    // MAVLink 2 trims trailing zero bytes: read missing bytes as zero.
    let byte = |k: usize| payload.get(k).copied().unwrap_or(0);
    UnknownCommand {
        command: u16::from_le_bytes([byte(RAW_COMMAND_OFFSET), byte(RAW_COMMAND_OFFSET + 1)]),
        target_system: byte(RAW_COMMAND_OFFSET + 2),
        target_component: byte(RAW_COMMAND_OFFSET + 3),
    }
}

/// Encodes a message as a MAVLink 2 frame (a fresh buffer each time: a reused one would keep
/// the flags of an earlier message, PROTOCOL.md).
pub fn encode(message: &MavMessage, system_id: u8, component_id: u8, sequence: u8) -> MAVLinkV2MessageRaw {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(MavHeader { system_id: u32::from(system_id), component_id, sequence }, message);
    raw
}

/// A COMMAND_LONG to the autopilot (component 1) of `target_system`, as a ground station
/// sends it (for the SITL's tests and for clients written against this crate).
pub fn command_long(target_system: u8, command: MavCmd, params: [f32; 7], confirmation: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        param5: params[4],
        param6: params[5],
        param7: params[6],
        command,
        target_system,
        target_component: 1,
        confirmation,
    })
}

/// A COMMAND_ACK for a command id the dialect has no name for: serialised with a placeholder
/// command, then the id bytes are patched and the checksum recomputed.
pub fn encode_unknown_command_ack(
    command: u16,
    result: MavResult,
    target_system: u8,
    target_component: u8,
    header: (u8, u8, u8),
) -> MAVLinkV2MessageRaw {
    let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        result,
        progress: 0,
        result_param2: 0,
        target_system,
        target_component,
    });
    let mut raw = encode(&ack, header.0, header.1, header.2);
    let payload_len = usize::from(raw.payload_length());
    let bytes = raw.as_mut_slice();
    // COMMAND_ACK's payload starts with `command` (u16); the placeholder 400 is non-zero, so
    // the trimmed payload is at least 2 bytes long and the patch stays inside it.
    bytes[V2_HEADER_LEN..V2_HEADER_LEN + 2].copy_from_slice(&command.to_le_bytes());
    let crc_end = V2_HEADER_LEN + payload_len;
    let crc = calculate_crc(&bytes[1..crc_end], MavMessage::extra_crc(77));
    bytes[crc_end..crc_end + 2].copy_from_slice(&crc.to_le_bytes());
    raw
}

/// Why a setpoint was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetpointError {
    /// A field the type_mask uses is NaN or infinite.
    #[error("setpoint field {field} is {value}: it must be finite")]
    NonFinite {
        /// The field's MAVLink name.
        field: &'static str,
        /// Its value.
        value: f32,
    },
    /// A coordinate beyond [`POSITION_LIMIT_M`].
    #[error("setpoint field {field} = {value} m: it must lie within ±{limit} m")]
    OutOfRange {
        /// The field's MAVLink name.
        field: &'static str,
        /// Its value.
        value: f32,
        /// The limit.
        limit: f64,
    },
    /// Coordinate frame other than LOCAL_NED.
    #[error("setpoint frame {frame:?}: only MAV_FRAME_LOCAL_NED (1) is supported")]
    UnsupportedFrame {
        /// The frame given.
        frame: MavFrame,
    },
    /// A type_mask this vehicle does not implement.
    #[error("{message} type_mask {type_mask}: allowed are {allowed}")]
    UnsupportedTypeMask {
        /// Which message.
        message: &'static str,
        /// The mask given.
        type_mask: u16,
        /// The masks supported.
        allowed: &'static str,
    },
    /// The quaternion is not of unit length within 1e-3.
    #[error("attitude quaternion of norm {norm}: it must be 1 within 1e-3")]
    NonUnitQuaternion {
        /// Its norm.
        norm: f64,
    },
    /// `w = -1`: a full turn, which has no finite MRP.
    #[error("attitude quaternion with w = -1 (a full turn) has no finite MRP: send w > -1")]
    FullTurn,
}

/// SET_POSITION_TARGET_LOCAL_NED type_mask: position only, yaw and rates ignored.
pub const POSITION_ONLY_MASK: u16 = 3576;
/// SET_POSITION_TARGET_LOCAL_NED type_mask: position and yaw (MAVSDK's `set_position_ned`).
pub const POSITION_YAW_MASK: u16 = 2552;
/// SET_ATTITUDE_TARGET type_mask: attitude only (body rates and throttle ignored).
pub const ATTITUDE_ONLY_MASK: u8 = 71;
/// Largest accepted deviation of an attitude quaternion's norm from 1.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// `value` as f64 when finite; else the error naming `field`.
pub(crate) fn finite(field: &'static str, value: f32) -> Result<f64, SetpointError> {
    if value.is_finite() {
        Ok(f64::from(value))
    } else {
        Err(SetpointError::NonFinite { field, value })
    }
}

/// Largest accepted position coordinate: a local frame is a few km across, and a finite but
/// absurd target (3e38 m) would drive an ideal-actuator vehicle to infinity.
pub const POSITION_LIMIT_M: f64 = 100_000.0;

fn position(field: &'static str, value: f32) -> Result<f64, SetpointError> {
    let x = finite(field, value)?;
    if x.abs() > POSITION_LIMIT_M {
        return Err(SetpointError::OutOfRange { field, value, limit: POSITION_LIMIT_M });
    }
    Ok(x)
}

/// SET_POSITION_TARGET_LOCAL_NED → an ENU position setpoint. Fields the mask ignores may hold
/// anything (MAVSDK sends NaN there).
pub fn position_setpoint(data: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Result<PositionSetpoint, SetpointError> {
    if data.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
        return Err(SetpointError::UnsupportedFrame { frame: data.coordinate_frame });
    }
    let type_mask = data.type_mask.bits();
    let uses_yaw = match type_mask {
        POSITION_ONLY_MASK => false,
        POSITION_YAW_MASK => true,
        _ => {
            return Err(SetpointError::UnsupportedTypeMask {
                message: "SET_POSITION_TARGET_LOCAL_NED",
                type_mask,
                allowed: "3576 (position) and 2552 (position and yaw)",
            })
        }
    };
    let ned = Vector3::new(position("x", data.x)?, position("y", data.y)?, position("z", data.z)?);
    let yaw_rad = if uses_yaw { Some(enu_yaw_from_ned_rad(finite("yaw", data.yaw)?)) } else { None };
    Ok(PositionSetpoint { position_m: swap_vector(&ned), yaw_rad, time_boot_ms: data.time_boot_ms })
}

/// A setpoint's quaternion `q` (w, x, y, z; body FRD → NED) as received: every component
/// finite and the norm within [`QUATERNION_NORM_TOLERANCE`] of 1; returned normalised.
pub fn received_quaternion(q: &[f32; 4]) -> Result<Quaternion<f64>, SetpointError> {
    let q = Quaternion::new(finite("q[0]", q[0])?, finite("q[1]", q[1])?, finite("q[2]", q[2])?, finite("q[3]", q[3])?);
    let norm = q.norm();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(SetpointError::NonUnitQuaternion { norm });
    }
    Ok(q / norm)
}

/// SET_ATTITUDE_TARGET → an MRP setpoint, body RFU → ENU, on the branch the quaternion's sign
/// selects (MATH.md section 5: `w < 0` is an MRP beyond a half turn, kept as sent).
pub fn attitude_setpoint(data: &SET_ATTITUDE_TARGET_DATA) -> Result<AttitudeSetpoint, SetpointError> {
    let type_mask = data.type_mask.bits();
    if type_mask != ATTITUDE_ONLY_MASK {
        return Err(SetpointError::UnsupportedTypeMask {
            message: "SET_ATTITUDE_TARGET",
            type_mask: u16::from(type_mask),
            allowed: "71 (attitude only)",
        });
    }
    let enu = swap_quaternion(&received_quaternion(&data.q)?);
    let mrp = mrp_from_quaternion_signed(&enu).ok_or(SetpointError::FullTurn)?;
    Ok(AttitudeSetpoint { mrp, time_boot_ms: data.time_boot_ms })
}

/// The `(target_system, target_component)` a message is addressed to, if it has targets.
pub fn targets(message: &MavMessage) -> (Option<u8>, Option<u8>) {
    (message.target_system_id(), message.target_component_id())
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{AttitudeTargetTypemask, PositionTargetTypemask, HEARTBEAT_DATA};

    fn heartbeat_bytes() -> Vec<u8> {
        let raw = encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()), 245, 191, 7);
        raw.raw_bytes().to_vec()
    }

    #[test]
    fn two_frames_and_garbage_between() {
        let mut bytes = heartbeat_bytes();
        bytes.extend_from_slice(&[1, 2, 3]);
        bytes.extend_from_slice(&heartbeat_bytes());
        let datagram = decode_datagram(&bytes);
        assert_eq!(datagram.frames.len(), 2);
        assert_eq!(datagram.drops, vec![DropReason::Garbage]);
        assert_eq!(datagram.frames[0].header().system_id, 245);
    }

    #[test]
    fn truncation_and_bit_flip_are_named() {
        let bytes = heartbeat_bytes();
        let datagram = decode_datagram(&bytes[..bytes.len() - 1]);
        assert!(datagram.frames.is_empty());
        assert_eq!(datagram.drops, vec![DropReason::Truncated]);
        let mut flipped = bytes.clone();
        flipped[12] ^= 0x10;
        let datagram = decode_datagram(&flipped);
        assert!(datagram.frames.is_empty());
        assert_eq!(datagram.drops, vec![DropReason::BadCrc]);
    }

    #[test]
    fn mavlink1_frames_decode() {
        let mut raw = mavlink::MAVLinkV1MessageRaw::new();
        raw.serialize_message(
            MavHeader { system_id: 200, component_id: 1, sequence: 0 },
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        );
        let datagram = decode_datagram(raw.raw_bytes());
        assert_eq!(datagram.frames.len(), 1);
        assert!(matches!(datagram.frames[0], Frame::Message { version: MavlinkVersion::V1, .. }));
    }

    #[test]
    fn unknown_command_is_kept_and_its_ack_decodes() {
        let ack = encode_unknown_command_ack(4321, MavResult::MAV_RESULT_UNSUPPORTED, 245, 191, (3, 1, 9));
        let datagram = decode_datagram(ack.raw_bytes());
        // 4321 is not a MavCmd: the ACK itself comes back as an invalid payload, with a good
        // checksum (otherwise it would be BadCrc).
        assert_eq!(datagram.drops, vec![DropReason::InvalidPayload]);
    }

    fn position(mask: u16) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
        SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 10,
            x: 1.0,
            y: 2.0,
            z: -3.0,
            vx: f32::NAN,
            yaw: 0.5,
            type_mask: PositionTargetTypemask::from_bits_retain(mask),
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        }
    }

    #[test]
    fn position_setpoints_convert_and_validate() {
        let sp = position_setpoint(&position(POSITION_ONLY_MASK)).expect("valid");
        assert_eq!(sp.position_m, Vector3::new(2.0, 1.0, 3.0));
        assert_eq!(sp.yaw_rad, None);
        let sp = position_setpoint(&position(POSITION_YAW_MASK)).expect("valid");
        assert_eq!(sp.yaw_rad, Some(-0.5));
        assert!(position_setpoint(&position(0)).is_err());
        let mut bad = position(POSITION_ONLY_MASK);
        bad.z = f32::INFINITY;
        assert!(matches!(position_setpoint(&bad), Err(SetpointError::NonFinite { field: "z", .. })));
        bad = position(POSITION_ONLY_MASK);
        bad.x = 1e30;
        assert!(matches!(position_setpoint(&bad), Err(SetpointError::OutOfRange { field: "x", .. })));
        bad = position(POSITION_ONLY_MASK);
        bad.coordinate_frame = MavFrame::MAV_FRAME_BODY_FRD;
        assert!(position_setpoint(&bad).is_err());
    }

    #[test]
    fn attitude_setpoints_keep_the_sign() {
        let mut data = SET_ATTITUDE_TARGET_DATA {
            q: [-0.5, 0.5, 0.5, 0.5],
            type_mask: AttitudeTargetTypemask::from_bits_retain(ATTITUDE_ONLY_MASK),
            ..Default::default()
        };
        let sp = attitude_setpoint(&data).expect("valid");
        // (w, x, y, z) = (-0.5, 0.5, 0.5, 0.5) NED → (-0.5, 0.5, 0.5, -0.5) ENU → v / (1 + w).
        assert!((sp.mrp - Vector3::new(1.0, 1.0, -1.0)).norm() < 1e-12);
        assert!(sp.mrp.norm() > 1.0, "beyond a half turn, not canonicalised");
        data.q = [1.01, 0.0, 0.0, 0.0];
        assert!(matches!(attitude_setpoint(&data), Err(SetpointError::NonUnitQuaternion { .. })));
        data.q = [-1.0, 0.0, 0.0, 0.0];
        assert_eq!(attitude_setpoint(&data), Err(SetpointError::FullTurn));
        data.q = [1.0, 0.0, 0.0, 0.0];
        data.type_mask = AttitudeTargetTypemask::from_bits_retain(7);
        assert!(attitude_setpoint(&data).is_err());
    }
}
