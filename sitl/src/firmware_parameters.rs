//! A SITL vehicle's parameters by the firmware it runs: this project's `FMT_*` table
//! ([`crate::parameters`]) or PX4's ([`crate::px4::params`]), one of the two, answered through
//! one set of calls for the endpoint's parameter protocol. Pure.

use mavlink::dialects::common::MavParamType;

use crate::autopilot::AutopilotConfig;
use crate::flight_control::PdGains;
use crate::parameters::{self, encode_id, Effect, FormationParameters, Refusal, Value, PARAM_ID_LEN};
use crate::px4::control::Px4Gains;
use crate::px4::params::{self as px4_params, Px4Parameters};
use crate::px4::Firmware;
use crate::vehicle::VehicleModel;

/// The parameters of one vehicle, by its firmware.
#[derive(Debug, Clone, PartialEq)]
pub enum Parameters {
    /// This project's firmware: the `FMT_*` table.
    Formation(FormationParameters),
    /// Stock PX4's table.
    Px4 {
        /// Its values.
        table: Px4Parameters,
        /// The model's PD gains, which no PX4 parameter sets (PX4's own loops fly the vehicle).
        gains: PdGains,
    },
}

impl Parameters {
    /// The values of a vehicle flying `model` with `autopilot`'s firmware and offboard-loss
    /// timeout.
    pub fn new(model: &VehicleModel, autopilot: &AutopilotConfig) -> Self {
        let timeout_s = autopilot.offboard_loss_timeout_s;
        match autopilot.firmware {
            Firmware::Formation => Parameters::Formation(FormationParameters::new(model, timeout_s)),
            Firmware::Px4 => Parameters::Px4 {
                table: Px4Parameters::new(model, &Px4Gains::default(), timeout_s),
                gains: model.gains,
            },
        }
    }

    /// The PD gains in effect.
    pub fn gains(&self) -> &PdGains {
        match self {
            Parameters::Formation(table) => table.gains(),
            Parameters::Px4 { gains, .. } => gains,
        }
    }

    /// Number of parameters (PARAM_VALUE's `param_count`).
    pub fn count(&self) -> usize {
        match self {
            Parameters::Formation(_) => parameters::COUNT,
            Parameters::Px4 { .. } => px4_params::COUNT,
        }
    }

    /// The id of parameter `index`.
    pub fn id(&self, index: usize) -> Option<&'static str> {
        match self {
            Parameters::Formation(_) => parameters::id(index),
            Parameters::Px4 { .. } => px4_params::id(index),
        }
    }

    /// The index of the parameter a received id names.
    pub fn index_of(&self, raw: &[u8; PARAM_ID_LEN]) -> Option<usize> {
        match self {
            Parameters::Formation(_) => parameters::index_of(raw),
            Parameters::Px4 { .. } => px4_params::index_of(raw),
        }
    }

    /// The value of parameter `index`.
    pub fn value(&self, index: usize) -> Option<Value> {
        match self {
            Parameters::Formation(table) => table.value(index),
            Parameters::Px4 { table, .. } => table.value(index),
        }
    }

    /// PARAM_SET of parameter `index` to `value`, `armed` being the vehicle's state now (PX4
    /// sets its parameters armed or not). On a refusal nothing changes. `index` must come from
    /// [`Parameters::index_of`].
    pub fn set(&mut self, index: usize, value: Value, armed: bool) -> Result<Effect, Refusal> {
        match self {
            Parameters::Formation(table) => table.set(index, value, armed),
            Parameters::Px4 { table, .. } => table.set(index, value),
        }
    }

    /// The index and value of a parameter set by name with its value as text (PX4's `param set
    /// NAME VALUE`): `text` is read as the parameter's type.
    pub fn startup_value(&self, id: &str, text: &str) -> Result<(usize, Value), Refusal> {
        let index = Some(id)
            .filter(|id| id.len() <= PARAM_ID_LEN)
            .and_then(|id| self.index_of(&encode_id(id)))
            .ok_or_else(|| Refusal::Unknown { id: id.to_owned() })?;
        let value = match self.value(index) {
            Some(Value::Int32(_)) => text.trim().parse().ok().map(Value::Int32),
            _ => text.trim().parse().ok().map(Value::Real32),
        };
        let value = value.ok_or_else(|| Refusal::Unparsable { id: id.to_owned(), text: text.to_owned() })?;
        Ok((index, value))
    }

    /// A type check for PARAM_SET before [`Parameters::set`]: the received pair must carry
    /// the parameter's own type.
    pub fn decode_set(&self, index: usize, value: f32, kind: MavParamType) -> Result<Value, Refusal> {
        let id = self.id(index).unwrap_or("?");
        let expected = match self.value(index) {
            Some(v) => v.type_name(),
            None => return Err(Refusal::Unknown { id: id.into() }),
        };
        match Value::from_wire(value, kind) {
            Some(v) if v.type_name() == expected => Ok(v),
            Some(v) => Err(Refusal::TypeMismatch { id, sent: v.type_name().into(), expected }),
            None => Err(Refusal::TypeMismatch { id, sent: format!("type {}", kind as u8), expected }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::ActuatorModel;

    fn parameters(firmware: Firmware) -> Parameters {
        let autopilot = AutopilotConfig { firmware, ..AutopilotConfig::default() };
        Parameters::new(&VehicleModel::reference(ActuatorModel::Rotors), &autopilot)
    }

    #[test]
    fn a_set_must_carry_the_parameters_type() {
        let p = parameters(Firmware::Formation);
        let k1x = p.index_of(&encode_id("FMT_K1_X")).unwrap();
        assert_eq!(p.decode_set(k1x, 2.0, MavParamType::MAV_PARAM_TYPE_REAL32), Ok(Value::Real32(2.0)));
        let refusal = p.decode_set(k1x, 2.0, MavParamType::MAV_PARAM_TYPE_INT32).unwrap_err();
        assert_eq!(refusal.to_string(), "FMT_K1_X: sent as INT32, it is REAL32");
        assert!(p.decode_set(k1x, 2.0, MavParamType::MAV_PARAM_TYPE_UINT8).is_err());
        let proto = p.index_of(&encode_id("FMT_PROTO")).unwrap();
        assert_eq!(p.decode_set(proto, f32::from_bits(1), MavParamType::MAV_PARAM_TYPE_INT32), Ok(Value::Int32(1)));
    }

    /// Each firmware answers with its own table only, and sets by its own rules: this
    /// project's gains only disarmed, PX4's parameters armed or not.
    #[test]
    fn each_firmware_lists_and_sets_its_own_table() {
        let mut own = parameters(Firmware::Formation);
        let mut px4 = parameters(Firmware::Px4);
        assert_eq!((own.count(), px4.count()), (21, px4_params::COUNT));
        assert_eq!(px4.index_of(&encode_id("FMT_K1_X")), None);
        assert_eq!(own.index_of(&encode_id("EKF2_PREDICT_US")), None);
        let own_timeout = own.index_of(&encode_id("COM_OF_LOSS_T")).unwrap();
        let px4_timeout = px4.index_of(&encode_id("COM_OF_LOSS_T")).unwrap();
        assert_eq!((own_timeout, px4_timeout), (19, 0));
        assert_eq!(px4.set(px4_timeout, Value::Real32(2.5), true), Ok(Effect::OffboardLossTimeout(2.5)));
        assert_eq!(px4.value(px4_timeout), Some(Value::Real32(2.5)));
        let k1x = own.index_of(&encode_id("FMT_K1_X")).unwrap();
        assert_eq!(own.set(k1x, Value::Real32(2.0), true), Err(Refusal::Armed { id: "FMT_K1_X" }));
        let action = px4.startup_value("COM_OBL_RC_ACT", "4").unwrap();
        assert_eq!(action, (1, Value::Int32(4)));
        assert_eq!(px4.gains(), own.gains());
    }
}
