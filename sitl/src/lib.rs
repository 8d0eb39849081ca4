//! `formation-sitl`: the vehicle side of the formation project. A non-planar fully actuated
//! hexacopter (tilted rotors), its PD flight controller (the paper's eqs. 14–15), the 6-DoF
//! rigid body with the paper's disturbances, and the MAVLink 2 autopilot endpoint that makes
//! it a software-in-the-loop vehicle.
//!
//! This crate depends on no other crate of the project: it is the "real vehicle" the
//! companion talks to, and it implements its side of PROTOCOL.md on its own.
//!
//! # Layout
//! - [`attitude`]: quaternion / MRP / `G(p)` / Euler 1-2-3 conventions (shared by both sides).
//! - [`airframe`]: geometry and 6×6 allocation; [`rotor`]: rotor lag and limits.
//! - [`plant`]: rigid-body dynamics and integrators; [`disturbance`]: disturbance models.
//! - [`flight_control`]: the PD inner loop; [`hold`]: the onboard hold controller (PX4's
//!   structure and gains); [`vehicle`]: one vehicle as a step function; [`onboard`]: one
//!   step under the autopilot's control (which controller flies).
//! - [`rng`]: the seeded generator behind every random thing.
//! - [`names`]: one table of names per enumerated setting, for `Display` and `FromStr`.
//! - [`frames`]: the one ENU/RFU ↔ NED/FRD map of the wire.
//! - [`geodesy`]: the local frame's place on Earth, ENU → latitude / longitude / altitude.
//! - [`autopilot`]: arming, PX4 modes, Offboard rules, failsafe (pure state machine).
//! - [`px4`]: the `px4` firmware: stock PX4's Offboard controllers, allocation, parameters.
//! - [`parameters`]: the parameter table, its values, PX4's wire encoding, PARAM_SET rules.
//! - [`telemetry`]: streams, default rates, the 511-settable schedule (pure).
//! - [`codec`]: datagram framing with drop reasons, encoding, setpoint validation (pure).
//! - [`signing`]: MAVLink 2 signing: the key, signing what is sent, checking what arrives.
//! - [`endpoint`]: one vehicle's MAVLink side: commands, ACKs, setpoints, telemetry, peers.
//! - [`faults`]: seeded link impairments and scripted faults.
//! - [`world`]: N vehicles on one clock over UDP, real time or lockstep: [`world::start`].

pub mod airframe;
pub mod attitude;
pub mod autopilot;
pub mod codec;
pub mod disturbance;
pub mod endpoint;
pub mod faults;
pub mod flight_control;
pub mod frames;
pub mod geodesy;
pub mod hold;
pub mod names;
pub mod onboard;
pub mod parameters;
pub mod plant;
pub mod px4;
pub mod rng;
pub mod rotor;
pub mod signing;
pub mod telemetry;
pub mod vehicle;
pub mod world;
