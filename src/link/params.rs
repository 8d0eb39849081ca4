//! The companion's side of MAVLink's parameter protocol, pure: PARAM_REQUEST_READ by id,
//! and a PARAM_VALUE's value decoded as its vehicle encodes it: a REAL32 as its float; an
//! INT32 as the float whose bytes are the integer's when the vehicle announces
//! `MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE` (PX4, and this project's SITL), else as the
//! float the integer was cast to (MAVLink's C-cast encoding). Ids are at most 16 bytes,
//! null-padded, with no terminator at exactly 16.

use mavlink::dialects::common::{MavMessage, MavParamType, MavProtocolCapability, PARAM_REQUEST_READ_DATA};

use super::codec::{ParamReport, AUTOPILOT_COMPONENT_ID, PARAM_ID_LEN};

/// AUTOPILOT_VERSION's capability bit of the byte-wise parameter encoding.
pub(crate) const PARAM_ENCODE_BYTEWISE: u64 =
    MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE.bits();
/// AUTOPILOT_VERSION's message id, asked for with MAV_CMD_REQUEST_MESSAGE.
pub(crate) const AUTOPILOT_VERSION_MESSAGE_ID: u32 = 148;

/// Why a PARAM_VALUE is not the parameter a reader expects, as received: its type or its
/// encoding, never a range (the caller knows the range).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub(crate) enum ParamTypeError {
    /// `param_type` is not the parameter's type in PX4's (or this project's) definition.
    #[error(
        "PARAM_VALUE of type {}, expected {} ({})",
        type_name(*.got),
        type_name(*.expected),
        encoding_note(*.expected)
    )]
    WrongType {
        /// The received `param_type`.
        got: MavParamType,
        /// The type the parameter is defined with.
        expected: MavParamType,
    },
    /// An INT32 whose `param_value` no C cast of an integer makes (a fraction, a subnormal, a
    /// NaN): its bytes are the integer, the byte-wise encoding, which the vehicle's
    /// AUTOPILOT_VERSION did not announce (or did not arrive to announce).
    #[error(
        "PARAM_VALUE of type INT32 whose param_value {value:e} is no integer cast to a float: its bytes \
         are the integer {bytewise} (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, as PX4 encodes INT32), \
         but the vehicle's AUTOPILOT_VERSION did not announce that encoding"
    )]
    UnannouncedBytewise {
        /// The wire float.
        value: f32,
        /// Its bytes read as the integer.
        bytewise: i32,
    },
}

/// "REAL32" for MAV_PARAM_TYPE_REAL32.
pub(crate) fn type_name(kind: MavParamType) -> String {
    format!("{kind:?}").trim_start_matches("MAV_PARAM_TYPE_").to_owned()
}

fn encoding_note(expected: MavParamType) -> &'static str {
    match expected {
        MavParamType::MAV_PARAM_TYPE_INT32 => {
            "PX4 encodes an integer parameter as INT32, its four bytes in param_value \
             (mavlink_parameters.cpp, MavlinkParametersManager::send_param)"
        }
        _ => "PX4 defines it as a float, sent as REAL32",
    }
}

/// A parameter's value, decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum ParamValue {
    /// MAV_PARAM_TYPE_REAL32.
    Real32(f32),
    /// MAV_PARAM_TYPE_INT32.
    Int32(i32),
    /// Another type, by its MAV_PARAM_TYPE number, with the wire float.
    Other(u32, f32),
}

impl std::fmt::Display for ParamValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ParamValue::Real32(x) => write!(f, "{x}"),
            ParamValue::Int32(i) => write!(f, "{i}"),
            ParamValue::Other(kind, x) => write!(f, "{x} (MAV_PARAM_TYPE {kind})"),
        }
    }
}

/// The decoding of a received PARAM_VALUE (the codec only carries it).
impl ParamReport {
    /// The value as an INT32 (`bytewise`: the vehicle announced [`PARAM_ENCODE_BYTEWISE`]), or
    /// why the report is not one.
    pub(crate) fn int32(&self, bytewise: bool) -> Result<i32, ParamTypeError> {
        let int = MavParamType::MAV_PARAM_TYPE_INT32;
        if self.kind != int {
            return Err(ParamTypeError::WrongType { got: self.kind, expected: int });
        }
        if bytewise {
            return Ok(self.value.to_bits() as i32);
        }
        // A C cast of an i32 is a whole float within i32's range; anything else is bytes.
        let cast = self.value.is_finite() && self.value.fract() == 0.0 && self.value.abs() <= i32::MAX as f32;
        if !cast || (self.value != 0.0 && !self.value.is_normal()) {
            return Err(ParamTypeError::UnannouncedBytewise {
                value: self.value,
                bytewise: self.value.to_bits() as i32,
            });
        }
        Ok(self.value as i32)
    }

    /// The value as a REAL32, or why the report is not one.
    pub(crate) fn real32(&self) -> Result<f32, ParamTypeError> {
        let real = MavParamType::MAV_PARAM_TYPE_REAL32;
        if self.kind == real {
            Ok(self.value)
        } else {
            Err(ParamTypeError::WrongType { got: self.kind, expected: real })
        }
    }

    /// The id as text (up to its first null).
    pub(crate) fn name(&self) -> String {
        id_text(&self.id)
    }

    /// The value, decoded with the vehicle's encoding (`bytewise`: its AUTOPILOT_VERSION has
    /// [`PARAM_ENCODE_BYTEWISE`]).
    pub(crate) fn decoded(&self, bytewise: bool) -> ParamValue {
        match self.kind {
            MavParamType::MAV_PARAM_TYPE_REAL32 => ParamValue::Real32(self.value),
            MavParamType::MAV_PARAM_TYPE_INT32 if bytewise => ParamValue::Int32(self.value.to_bits() as i32),
            // A cast: exact for the small integers parameters hold.
            MavParamType::MAV_PARAM_TYPE_INT32 => ParamValue::Int32(self.value as i32),
            kind => ParamValue::Other(kind as u32, self.value),
        }
    }
}

/// A received id's text: its bytes up to the first null (or all 16), lossy UTF-8.
pub(crate) fn id_text(raw: &[u8; PARAM_ID_LEN]) -> String {
    let end = raw.iter().position(|b| *b == 0).unwrap_or(PARAM_ID_LEN);
    String::from_utf8_lossy(&raw[..end]).into_owned()
}

/// PARAM_REQUEST_READ of `id` (by id: `param_index` -1) from vehicle `target_system`.
pub(crate) fn param_request_read(target_system: u8, id: &str) -> MavMessage {
    let mut raw = [0u8; PARAM_ID_LEN];
    let n = id.len().min(PARAM_ID_LEN);
    raw[..n].copy_from_slice(&id.as_bytes()[..n]);
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system,
        target_component: AUTOPILOT_COMPONENT_ID,
        param_id: raw.into(),
    })
}

/// `flight_sw_version` as `major.minor.patch` (the release-type byte dropped).
pub(crate) fn version_text(flight_sw_version: u32) -> String {
    let [major, minor, patch, _] = flight_sw_version.to_be_bytes();
    format!("{major}.{minor}.{patch}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn int32_is_decoded_as_its_vehicle_encodes_it() {
        let report = |value, kind| ParamReport { id: [0; 16], value, kind };
        let int = MavParamType::MAV_PARAM_TYPE_INT32;
        assert_eq!(report(f32::from_bits(1), int).decoded(true), ParamValue::Int32(1));
        assert_eq!(report(1.0, int).decoded(false), ParamValue::Int32(1));
        assert_eq!(report(0.5, MavParamType::MAV_PARAM_TYPE_REAL32).decoded(true), ParamValue::Real32(0.5));
        assert_eq!(version_text((1 << 24) | (15 << 16) | 0xFF), "1.15.0");
    }

    #[test]
    fn a_wrong_type_or_encoding_is_named_not_misdecoded() {
        let report = |value, kind| ParamReport { id: [0; 16], value, kind };
        let (int, real) = (MavParamType::MAV_PARAM_TYPE_INT32, MavParamType::MAV_PARAM_TYPE_REAL32);
        // PX4's CA_ROTOR_COUNT 6 sent as a REAL32 6.0.
        let text = report(6.0, real).int32(true).unwrap_err().to_string();
        assert!(text.starts_with("PARAM_VALUE of type REAL32, expected INT32 (PX4 encodes an integer"), "{text}");
        assert_eq!(report(f32::from_bits(6), int).int32(true), Ok(6));
        assert_eq!(report(6.0, int).int32(false), Ok(6));
        assert_eq!(report(-1.0, int).int32(false), Ok(-1));
        // Byte-wise 6 read by a companion that did not hear AUTOPILOT_VERSION: the float is a
        // subnormal, which a cast would have made 0.
        let unannounced = report(f32::from_bits(6), int).int32(false).unwrap_err();
        assert_eq!(unannounced, ParamTypeError::UnannouncedBytewise { value: f32::from_bits(6), bytewise: 6 });
        assert!(unannounced.to_string().contains("its bytes are the integer 6"), "{unannounced}");
        assert_eq!(report(0.0, int).int32(false), Ok(0));
        assert_eq!(report(0.25, real).real32(), Ok(0.25));
        let text = report(f32::from_bits(1), int).real32().unwrap_err().to_string();
        assert!(text.starts_with("PARAM_VALUE of type INT32, expected REAL32"), "{text}");
        assert_eq!(type_name(MavParamType::MAV_PARAM_TYPE_UINT8), "UINT8");
    }

    #[test]
    fn ids_are_null_padded_and_sixteen_bytes_have_no_terminator() {
        let MavMessage::PARAM_REQUEST_READ(r) = param_request_read(2, "FMT_K3_Y") else { panic!() };
        let raw: [u8; 16] = r.param_id.into();
        assert_eq!(&raw[..9], b"FMT_K3_Y\0");
        assert_eq!((r.param_index, r.target_system, r.target_component), (-1, 2, 1));
        assert_eq!(id_text(b"ABCDEFGHIJKLMNOP"), "ABCDEFGHIJKLMNOP");
    }
}
