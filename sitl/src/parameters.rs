//! The vehicle's onboard parameters as MAVLink's parameter protocol sees them (pure): what
//! every firmware's table shares (a value and its wire encoding, ids, the refusals and
//! effects of PARAM_SET), and this project's firmware's own table (id, type, unit, when it
//! may be set) with its values ([`FormationParameters`], from the vehicle's [`VehicleModel`]).
//! PX4's table is [`crate::px4::params`]; the vehicle holds one of the two
//! ([`crate::firmware_parameters`]).
//!
//! Wire encoding as PX4's `mavlink_parameters.cpp` does it ("byte-wise",
//! `MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE`): a REAL32 travels as its float, an INT32
//! as the float whose four bytes are the integer's (`memcpy`, not a cast). Ids are at most 16
//! bytes, null-padded; an id of exactly 16 bytes has no terminator (MAVLink's PARAM_VALUE).

use mavlink::dialects::common::MavParamType;

use crate::flight_control::PdGains;
use crate::vehicle::VehicleModel;

/// Length of a parameter id on the wire.
pub const PARAM_ID_LEN: usize = 16;
/// `FMT_PROTO`: the version of the wire contract this vehicle implements. 1: it flies the
/// SET_POSITION_TARGET_LOCAL_NED + SET_ATTITUDE_TARGET pair with the paper's PD
/// (PROTOCOL.md "Setpoints").
pub const WIRE_CONTRACT_VERSION: i32 = 1;
/// Largest `COM_OF_LOSS_T`, s: PX4's bound (`commander_params.c`, `@max 60`).
pub const OFFBOARD_LOSS_TIMEOUT_MAX_S: f64 = 60.0;
/// Largest PD gain accepted, 1/s² or 1/s: far beyond what six 6 N rotors can follow, small
/// enough that the PD's output stays finite.
pub const GAIN_MAX: f64 = 1000.0;

/// A parameter value with its MAVLink type.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// MAV_PARAM_TYPE_REAL32.
    Real32(f32),
    /// MAV_PARAM_TYPE_INT32.
    Int32(i32),
}

impl Value {
    /// The `param_value` / `param_type` pair of PARAM_VALUE and PARAM_SET: an INT32 as the
    /// float with the integer's bytes.
    pub fn to_wire(self) -> (f32, MavParamType) {
        match self {
            Value::Real32(x) => (x, MavParamType::MAV_PARAM_TYPE_REAL32),
            Value::Int32(i) => (f32::from_bits(i as u32), MavParamType::MAV_PARAM_TYPE_INT32),
        }
    }

    /// The value of a wire pair; `None` for a type this vehicle has no parameter of.
    pub fn from_wire(value: f32, kind: MavParamType) -> Option<Value> {
        match kind {
            MavParamType::MAV_PARAM_TYPE_REAL32 => Some(Value::Real32(value)),
            MavParamType::MAV_PARAM_TYPE_INT32 => Some(Value::Int32(value.to_bits() as i32)),
            _ => None,
        }
    }

    /// `REAL32` or `INT32`, as refusals name the type.
    pub fn type_name(self) -> &'static str {
        match self {
            Value::Real32(_) => "REAL32",
            Value::Int32(_) => "INT32",
        }
    }
}

/// When a parameter may be set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Only while disarmed (the PD gains: the companion's law inverts them in flight).
    Disarmed,
    /// At any time.
    Always,
    /// Never: a physical property of the airframe, or what the vehicle is.
    ReadOnly,
}

/// What a parameter is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Slot {
    /// `K1..K4` (0-based) on axis x, y, z (0-based), ENU / RFU as the PD applies them.
    Gain(usize, usize),
    Mass,
    /// Diagonal of the inertia, body x, y, z.
    Inertia(usize),
    RotorTimeConstant,
    RotorMinThrust,
    RotorMaxThrust,
    OffboardLossTimeout,
    WireContract,
}

/// One row of the table: id, what it is, its unit (for the documentation).
struct Definition {
    id: &'static str,
    slot: Slot,
    unit: &'static str,
}

const fn gain(id: &'static str, k: usize, axis: usize, unit: &'static str) -> Definition {
    Definition { id, slot: Slot::Gain(k, axis), unit }
}

/// Every parameter, in `param_index` order.
const TABLE: [Definition; 21] = [
    gain("FMT_K1_X", 0, 0, "1/s²"),
    gain("FMT_K1_Y", 0, 1, "1/s²"),
    gain("FMT_K1_Z", 0, 2, "1/s²"),
    gain("FMT_K2_X", 1, 0, "1/s"),
    gain("FMT_K2_Y", 1, 1, "1/s"),
    gain("FMT_K2_Z", 1, 2, "1/s"),
    gain("FMT_K3_X", 2, 0, "1/s²"),
    gain("FMT_K3_Y", 2, 1, "1/s²"),
    gain("FMT_K3_Z", 2, 2, "1/s²"),
    gain("FMT_K4_X", 3, 0, "1/s"),
    gain("FMT_K4_Y", 3, 1, "1/s"),
    gain("FMT_K4_Z", 3, 2, "1/s"),
    Definition { id: "FMT_MASS", slot: Slot::Mass, unit: "kg" },
    Definition { id: "FMT_IXX", slot: Slot::Inertia(0), unit: "kg·m²" },
    Definition { id: "FMT_IYY", slot: Slot::Inertia(1), unit: "kg·m²" },
    Definition { id: "FMT_IZZ", slot: Slot::Inertia(2), unit: "kg·m²" },
    Definition { id: "FMT_ROT_TAU", slot: Slot::RotorTimeConstant, unit: "s" },
    Definition { id: "FMT_ROT_FMIN", slot: Slot::RotorMinThrust, unit: "N" },
    Definition { id: "FMT_ROT_FMAX", slot: Slot::RotorMaxThrust, unit: "N" },
    Definition { id: "COM_OF_LOSS_T", slot: Slot::OffboardLossTimeout, unit: "s" },
    Definition { id: "FMT_PROTO", slot: Slot::WireContract, unit: "" },
];

/// Number of parameters (PARAM_VALUE's `param_count`).
pub const COUNT: usize = TABLE.len();

impl Slot {
    fn access(self) -> Access {
        match self {
            Slot::Gain(..) => Access::Disarmed,
            Slot::OffboardLossTimeout => Access::Always,
            _ => Access::ReadOnly,
        }
    }

    /// Why a read-only parameter cannot be set.
    fn read_only_reason(self) -> &'static str {
        match self {
            Slot::WireContract => "what this vehicle implements",
            _ => "a physical property of the airframe",
        }
    }
}

/// A `COM_OF_LOSS_T` set to `x` as the timeout in s, `0 < T <= 60` (PX4 allows 0, which
/// would declare the stream lost between any two setpoints).
pub(crate) fn offboard_loss_timeout_s(id: &'static str, x: f32) -> Result<f64, Refusal> {
    if x.is_finite() && x > 0.0 && f64::from(x) <= OFFBOARD_LOSS_TIMEOUT_MAX_S {
        Ok(f64::from(x))
    } else {
        Err(Refusal::OutOfRange { id, value: x, allowed: "0 < T <= 60 s" })
    }
}

/// The id of parameter `index`.
pub fn id(index: usize) -> Option<&'static str> {
    TABLE.get(index).map(|d| d.id)
}

/// The unit of parameter `index` ("" for a number without one).
pub fn unit(index: usize) -> Option<&'static str> {
    TABLE.get(index).map(|d| d.unit)
}

/// An id as it travels: its bytes, null-padded to 16 (no terminator at exactly 16).
pub fn encode_id(id: &str) -> [u8; PARAM_ID_LEN] {
    let mut bytes = [0u8; PARAM_ID_LEN];
    let n = id.len().min(PARAM_ID_LEN);
    bytes[..n].copy_from_slice(&id.as_bytes()[..n]);
    bytes
}

/// The bytes of a received id up to its first null, or all 16 when it has none.
pub fn id_bytes(raw: &[u8; PARAM_ID_LEN]) -> &[u8] {
    let end = raw.iter().position(|b| *b == 0).unwrap_or(PARAM_ID_LEN);
    &raw[..end]
}

/// The index of the parameter a received id names.
pub fn index_of(raw: &[u8; PARAM_ID_LEN]) -> Option<usize> {
    let wanted = id_bytes(raw);
    TABLE.iter().position(|d| d.id.as_bytes() == wanted)
}

/// Why a PARAM_SET was refused; the text goes into a STATUSTEXT.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// No parameter has this id.
    #[error("PARAM_SET {id}: no such parameter")]
    Unknown {
        /// The id received (lossy UTF-8).
        id: String,
    },
    /// Sent as another type than the parameter's.
    #[error("{id}: sent as {sent}, it is {expected}")]
    TypeMismatch {
        /// The parameter.
        id: &'static str,
        /// The type received ("type 3" for one this vehicle has none of).
        sent: String,
        /// Its type.
        expected: &'static str,
    },
    /// A read-only parameter.
    #[error("{id} is read-only: {reason}")]
    ReadOnly {
        /// The parameter.
        id: &'static str,
        /// What it is.
        reason: &'static str,
    },
    /// A gain set while armed.
    #[error("{id}: gains are set only while disarmed")]
    Armed {
        /// The parameter.
        id: &'static str,
    },
    /// A value that is not a number of the parameter's type (a startup setting's text).
    #[error("{id}={text}: not a number of {id}'s type")]
    Unparsable {
        /// The parameter.
        id: String,
        /// The text given.
        text: String,
    },
    /// A value outside the parameter's range.
    #[error("{id} {value}: allowed {allowed}")]
    OutOfRange {
        /// The parameter.
        id: &'static str,
        /// The value received.
        value: f32,
        /// What is allowed.
        allowed: &'static str,
    },
}

/// What an accepted PARAM_SET changed, for the vehicle to apply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Effect {
    /// The PD gains (flown from the next physics step).
    Gains,
    /// The offboard-loss timeout, s.
    OffboardLossTimeout(f64),
    /// PX4's `COM_OBL_RC_ACT`, as set.
    OffboardLossAction(i32),
    /// PX4's `EKF2_PREDICT_US`, µs as set: the filter's period when set at boot.
    FilterPeriod(i32),
}

/// The values of this project's firmware's parameters (the `FMT_*` table) of one vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct FormationParameters {
    gains: PdGains,
    mass_kg: f64,
    inertia_diag_kgm2: [f64; 3],
    rotor_time_constant_s: f64,
    rotor_min_thrust_n: f64,
    rotor_max_thrust_n: f64,
    offboard_loss_timeout_s: f64,
}

impl FormationParameters {
    /// The values of a vehicle: its model's airframe and PD gains, and this offboard-loss
    /// timeout, s.
    pub fn new(model: &VehicleModel, offboard_loss_timeout_s: f64) -> Self {
        let airframe = &model.airframe;
        let inertia = &model.mass.inertia_kgm2;
        Self {
            gains: model.gains,
            mass_kg: model.mass.mass_kg,
            inertia_diag_kgm2: [inertia[(0, 0)], inertia[(1, 1)], inertia[(2, 2)]],
            rotor_time_constant_s: airframe.rotor_time_constant_s,
            rotor_min_thrust_n: airframe.rotor_min_thrust_n,
            rotor_max_thrust_n: airframe.rotor_max_thrust_n,
            offboard_loss_timeout_s,
        }
    }

    /// The PD gains in effect.
    pub fn gains(&self) -> &PdGains {
        &self.gains
    }

    /// The value of parameter `index` (an f64 rounded to the nearest f32).
    pub fn value(&self, index: usize) -> Option<Value> {
        let slot = TABLE.get(index)?.slot;
        let real = |x: f64| Some(Value::Real32(x as f32));
        match slot {
            Slot::Gain(k, axis) => {
                let g = &self.gains;
                real([g.k1, g.k2, g.k3, g.k4][k][axis])
            }
            Slot::Mass => real(self.mass_kg),
            Slot::Inertia(axis) => real(self.inertia_diag_kgm2[axis]),
            Slot::RotorTimeConstant => real(self.rotor_time_constant_s),
            Slot::RotorMinThrust => real(self.rotor_min_thrust_n),
            Slot::RotorMaxThrust => real(self.rotor_max_thrust_n),
            Slot::OffboardLossTimeout => real(self.offboard_loss_timeout_s),
            Slot::WireContract => Some(Value::Int32(WIRE_CONTRACT_VERSION)),
        }
    }

    fn gain_mut(&mut self, k: usize) -> &mut nalgebra::Vector3<f64> {
        match k {
            0 => &mut self.gains.k1,
            1 => &mut self.gains.k2,
            2 => &mut self.gains.k3,
            _ => &mut self.gains.k4,
        }
    }

    /// PARAM_SET of parameter `index` to `value`, `armed` being the vehicle's state now. On
    /// a refusal nothing changes. `index` must come from [`index_of`].
    pub fn set(&mut self, index: usize, value: Value, armed: bool) -> Result<Effect, Refusal> {
        let Some(definition) = TABLE.get(index) else {
            return Err(Refusal::Unknown { id: format!("#{index}") });
        };
        let id = definition.id;
        let slot = definition.slot;
        match slot.access() {
            Access::ReadOnly => return Err(Refusal::ReadOnly { id, reason: slot.read_only_reason() }),
            Access::Disarmed if armed => return Err(Refusal::Armed { id }),
            _ => {}
        }
        let Value::Real32(x) = value else {
            return Err(Refusal::TypeMismatch { id, sent: value.type_name().into(), expected: "REAL32" });
        };
        match slot {
            Slot::Gain(k, axis) => {
                if !(x.is_finite() && x > 0.0 && f64::from(x) <= GAIN_MAX) {
                    return Err(Refusal::OutOfRange { id, value: x, allowed: "0 < K <= 1000" });
                }
                self.gain_mut(k)[axis] = f64::from(x);
                Ok(Effect::Gains)
            }
            Slot::OffboardLossTimeout => {
                self.offboard_loss_timeout_s = offboard_loss_timeout_s(id, x)?;
                Ok(Effect::OffboardLossTimeout(self.offboard_loss_timeout_s))
            }
            _ => Err(Refusal::ReadOnly { id, reason: slot.read_only_reason() }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::ActuatorModel;

    fn parameters() -> FormationParameters {
        FormationParameters::new(&VehicleModel::reference(ActuatorModel::Rotors), 1.0)
    }

    #[test]
    fn the_table_holds_the_vehicles_own_values() {
        let p = parameters();
        let named = |id: &str| p.value(index_of(&encode_id(id)).expect(id)).expect(id);
        assert_eq!(COUNT, 21);
        assert_eq!(named("FMT_K1_X"), Value::Real32(1.0));
        assert_eq!(named("FMT_K2_Y"), Value::Real32(2.0));
        assert_eq!(named("FMT_K4_Z"), Value::Real32(3.0));
        assert_eq!(named("FMT_MASS"), Value::Real32(1.0));
        assert_eq!(named("FMT_IYY"), Value::Real32(0.015));
        assert_eq!(named("FMT_ROT_TAU"), Value::Real32(0.015));
        assert_eq!(named("FMT_ROT_FMAX"), Value::Real32(6.0));
        assert_eq!(named("COM_OF_LOSS_T"), Value::Real32(1.0));
        assert_eq!(named("FMT_PROTO"), Value::Int32(WIRE_CONTRACT_VERSION));
        for index in 0..COUNT {
            let id = id(index).unwrap();
            assert!(id.len() <= PARAM_ID_LEN && id.is_ascii(), "{id}");
            assert_eq!(index_of(&encode_id(id)), Some(index));
        }
    }

    #[test]
    fn int32_travels_as_its_bytes() {
        for i in [0, 1, -1, i32::MAX, i32::MIN, 0x7F80_0001] {
            let (wire, kind) = Value::Int32(i).to_wire();
            assert_eq!(kind, MavParamType::MAV_PARAM_TYPE_INT32);
            assert_eq!(wire.to_bits(), i as u32, "byte-wise, not a cast");
            assert_eq!(Value::from_wire(wire, kind), Some(Value::Int32(i)));
        }
        // 1 as INT32 is a denormal float, not 1.0.
        assert_eq!(Value::Int32(1).to_wire().0, f32::from_bits(1));
        assert_eq!(Value::from_wire(1.5, MavParamType::MAV_PARAM_TYPE_UINT8), None);
    }

    #[test]
    fn ids_are_null_padded_and_sixteen_bytes_are_unterminated() {
        assert_eq!(&encode_id("FMT_MASS")[..9], b"FMT_MASS\0");
        let full = encode_id("ABCDEFGHIJKLMNOPQ");
        assert_eq!(&full, b"ABCDEFGHIJKLMNOP");
        assert_eq!(id_bytes(&full), b"ABCDEFGHIJKLMNOP");
        assert_eq!(index_of(&full), None);
        // Bytes after the terminator do not count.
        let mut raw = encode_id("FMT_PROTO");
        raw[12] = b'X';
        assert_eq!(index_of(&raw), index_of(&encode_id("FMT_PROTO")));
        assert_eq!(index_of(&encode_id("FMT_PROT")), None);
    }

    #[test]
    fn gains_only_disarmed_physical_figures_never_timeout_within_px4s_range() {
        let mut p = parameters();
        let k3y = index_of(&encode_id("FMT_K3_Y")).unwrap();
        assert_eq!(p.set(k3y, Value::Real32(4.5), true), Err(Refusal::Armed { id: "FMT_K3_Y" }));
        assert_eq!(p.gains().k3.y, 3.0);
        assert_eq!(p.set(k3y, Value::Real32(4.5), false), Ok(Effect::Gains));
        assert_eq!(p.gains().k3, nalgebra::Vector3::new(3.0, 4.5, 3.0));
        for bad in [0.0, -1.0, f32::NAN, f32::INFINITY, 1001.0] {
            assert!(matches!(p.set(k3y, Value::Real32(bad), false), Err(Refusal::OutOfRange { .. })), "{bad}");
        }
        let mass = index_of(&encode_id("FMT_MASS")).unwrap();
        let refusal = p.set(mass, Value::Real32(2.0), false).unwrap_err();
        assert_eq!(refusal.to_string(), "FMT_MASS is read-only: a physical property of the airframe");
        let proto = index_of(&encode_id("FMT_PROTO")).unwrap();
        assert!(matches!(p.set(proto, Value::Int32(2), false), Err(Refusal::ReadOnly { .. })));
        let timeout = index_of(&encode_id("COM_OF_LOSS_T")).unwrap();
        assert_eq!(p.set(timeout, Value::Real32(2.5), true), Ok(Effect::OffboardLossTimeout(2.5)));
        assert_eq!(p.value(timeout), Some(Value::Real32(2.5)));
        for bad in [0.0, 60.5, f32::NAN] {
            assert!(p.set(timeout, Value::Real32(bad), false).is_err(), "{bad}");
        }
        assert_eq!(p.set(timeout, Value::Real32(60.0), false), Ok(Effect::OffboardLossTimeout(60.0)));
    }
}
