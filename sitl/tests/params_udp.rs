//! The parameter protocol over real UDP, as a ground station speaks it (frames encoded with
//! the `mavlink` crate): a full listing, reads by id and by index, PX4's byte-wise INT32,
//! and PARAM_SET of a gain, which changes the PD the vehicle flies while disarmed and is
//! refused (with a STATUSTEXT, the value unchanged) while armed.

mod common;

use std::collections::BTreeMap;
use std::time::Duration;

use common::*;
use formation_sitl::airframe::Airframe;
use formation_sitl::flight_control::PdGains;
use formation_sitl::plant::Integrator;
use formation_sitl::vehicle::{ActuatorModel, VehicleModel};
use formation_sitl::world::start;
use mavlink::dialects::common::{
    MavMessage, MavParamType, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA, PARAM_VALUE_DATA,
};
use nalgebra::{Matrix3, Vector3};

const SECOND: Duration = Duration::from_secs(1);

fn id(name: &str) -> mavlink::types::CharArray<16> {
    name.into()
}

fn list() -> MavMessage {
    MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA { target_system: 1, target_component: 1 })
}

fn read(name: &str, param_index: i16) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index,
        target_system: 1,
        target_component: 1,
        param_id: id(name),
    })
}

fn set(name: &str, param_value: f32, param_type: MavParamType) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value,
        target_system: 1,
        target_component: 1,
        param_id: id(name),
        param_type,
    })
}

/// The next PARAM_VALUE (within 1 s) whose id is `name`.
async fn value_of(client: &mut Client, name: &str) -> Option<PARAM_VALUE_DATA> {
    client
        .wait_for(SECOND, |r| match &r.message {
            MavMessage::PARAM_VALUE(v) if v.param_id.to_str() == Ok(name) => Some(v.clone()),
            _ => None,
        })
        .await
}

/// A vehicle unlike the reference one, so the values can only come from its own model.
fn odd_vehicle() -> VehicleModel {
    let airframe = Airframe {
        mass_kg: 1.25,
        inertia_kgm2: Matrix3::from_diagonal(&Vector3::new(0.014, 0.016, 0.027)),
        rotor_time_constant_s: 0.02,
        rotor_max_thrust_n: 7.5,
        ..Airframe::reference()
    };
    let gains = PdGains { k3: Vector3::new(3.0, 3.5, 2.5), ..PdGains::paper() };
    VehicleModel::new(airframe, gains, ActuatorModel::Rotors, Integrator::Euler).expect("valid model")
}

#[tokio::test]
async fn a_listing_has_every_parameter_once_with_the_vehicles_own_values() {
    let mut config = config(1);
    config.vehicles[0].model = odd_vehicle();
    // ODOMETRY and the other state streams at 1 kHz: the listing shares the link with them.
    config.telemetry = config.telemetry.with_state_rate_hz(1000.0);
    config.offboard_loss_timeout_s = 1.5;
    let world = start(config).await.expect("world starts");
    let mut client = Client::greeted(world.addresses[0], 1).await;

    client.send(&list()).await;
    let mut seen: BTreeMap<u16, PARAM_VALUE_DATA> = BTreeMap::new();
    let mut duplicates = 0;
    client
        .wait_for(2 * SECOND, |r| {
            if let MavMessage::PARAM_VALUE(v) = &r.message {
                if seen.insert(v.param_index, v.clone()).is_some() {
                    duplicates += 1;
                }
            }
            (seen.len() >= 21).then_some(())
        })
        .await
        .expect("the whole listing within 2 s");
    assert_eq!(duplicates, 0);
    assert_eq!(seen.keys().copied().collect::<Vec<_>>(), (0..21).collect::<Vec<u16>>());
    assert!(seen.values().all(|v| v.param_count == 21));
    let by_id: BTreeMap<&str, &PARAM_VALUE_DATA> =
        seen.values().map(|v| (v.param_id.to_str().expect("ASCII id"), v)).collect();
    let real = |name: &str| {
        let v = by_id[name];
        assert_eq!(v.param_type, MavParamType::MAV_PARAM_TYPE_REAL32, "{name}");
        v.param_value
    };
    assert_eq!(real("FMT_MASS"), 1.25);
    assert_eq!((real("FMT_IXX"), real("FMT_IYY"), real("FMT_IZZ")), (0.014, 0.016, 0.027));
    assert_eq!((real("FMT_K3_X"), real("FMT_K3_Y"), real("FMT_K3_Z")), (3.0, 3.5, 2.5));
    assert_eq!((real("FMT_K1_X"), real("FMT_K2_Z"), real("FMT_K4_Y")), (1.0, 2.0, 3.0));
    assert_eq!((real("FMT_ROT_TAU"), real("FMT_ROT_FMIN"), real("FMT_ROT_FMAX")), (0.02, 0.0, 7.5));
    assert_eq!(real("COM_OF_LOSS_T"), 1.5);
    let proto = by_id["FMT_PROTO"];
    assert_eq!(proto.param_type, MavParamType::MAV_PARAM_TYPE_INT32);
    assert_eq!(proto.param_value.to_bits() as i32, 1, "INT32 byte-wise: the float's bits are the integer");
}

#[tokio::test]
async fn reads_by_id_and_index_and_int32_round_trips_its_bytes() {
    let world = start(config(1)).await.expect("world starts");
    let mut client = Client::greeted(world.addresses[0], 1).await;

    client.send(&read("FMT_K2_Y", -1)).await;
    let k2y = value_of(&mut client, "FMT_K2_Y").await.expect("read by id");
    assert_eq!((k2y.param_value, k2y.param_index, k2y.param_count), (2.0, 4, 21));
    // By index: the id field is ignored when param_index ≥ 0.
    client.send(&read("IGNORED", 20)).await;
    let proto = value_of(&mut client, "FMT_PROTO").await.expect("read by index");
    assert_eq!((proto.param_index, proto.param_type), (20, MavParamType::MAV_PARAM_TYPE_INT32));
    assert_eq!(proto.param_value.to_bits(), 1);

    // An INT32 sent byte-wise is decoded as its bits: FMT_PROTO = 7 is refused as read-only
    // (not as a type mismatch), and the value in effect comes back unchanged.
    client.clear();
    client.send(&set("FMT_PROTO", f32::from_bits(7), MavParamType::MAV_PARAM_TYPE_INT32)).await;
    let answer = value_of(&mut client, "FMT_PROTO").await.expect("answered");
    assert_eq!(answer.param_value.to_bits(), 1);
    let text = client.wait_status_text(SECOND).await.expect("a STATUSTEXT says why");
    assert!(text.starts_with("FMT_PROTO is read-only"), "{text}");
}

/// Flies Offboard, steps to a position 2 m above the spawn point and returns the height 1 s
/// after lift-off (from 1 kHz ODOMETRY), with the stream, still going.
async fn height_one_second_after_lift_off(client: &mut Client) -> (f64, PositionStream) {
    let stream = fly_offboard_from_the_origin(client).await;
    client.clear();
    stream.send(Some([0.0, 0.0, -2.0])).expect("stream alive");
    let mut lift_off_us = None;
    let height = client
        .wait_for(5 * SECOND, |r| match &r.message {
            MavMessage::ODOMETRY(o) if o.z < 0.0 => {
                let t0 = *lift_off_us.get_or_insert(o.time_usec - 1000);
                (o.time_usec >= t0 + 1_000_000).then_some(-f64::from(o.z))
            }
            _ => None,
        })
        .await
        .expect("a second of flight");
    (height, stream)
}

#[tokio::test]
async fn a_gain_set_disarmed_is_flown_and_refused_armed() {
    let world = start(config(1)).await.expect("world starts");
    let mut client = Client::greeted(world.addresses[0], 1).await;

    // K1_z = K2_z = 4: critically damped at 2 rad/s instead of 1, z(t) = Z(1 - e^{-2t}(1 + 2t)).
    for (name, value) in [("FMT_K1_Z", 4.0), ("FMT_K2_Z", 4.0)] {
        client.send(&set(name, value, MavParamType::MAV_PARAM_TYPE_REAL32)).await;
        let answer = value_of(&mut client, name).await.expect("answered");
        assert_eq!(answer.param_value, value, "{name} in effect");
    }
    let (height, stream) = height_one_second_after_lift_off(&mut client).await;
    let stiff = 2.0 * (1.0 - (-2.0f64).exp() * 3.0);
    let paper = 2.0 * (1.0 - (-1.0f64).exp() * 2.0);
    eprintln!("height at 1 s: {height:.4} m; K = 4: {stiff:.4}, the paper's K: {paper:.4}");
    assert!((height - stiff).abs() < 0.06, "{height} m flown, the new gains predict {stiff:.4}");

    // Armed now: refused, the value in effect comes back, a STATUSTEXT says why.
    client.clear();
    client.send(&set("FMT_K1_Z", 9.0, MavParamType::MAV_PARAM_TYPE_REAL32)).await;
    let answer = value_of(&mut client, "FMT_K1_Z").await.expect("answered");
    assert_eq!(answer.param_value, 4.0, "unchanged");
    let text = client.wait_status_text(SECOND).await;
    assert_eq!(text.as_deref(), Some("FMT_K1_Z: gains are set only while disarmed"));
    client.send(&read("FMT_K1_Z", -1)).await;
    assert_eq!(value_of(&mut client, "FMT_K1_Z").await.map(|v| v.param_value), Some(4.0));
    drop(stream);
}
