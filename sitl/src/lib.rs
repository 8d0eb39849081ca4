//! `formation-sitl`: the vehicle side of the formation project. A non-planar fully actuated
//! hexacopter (tilted rotors), its PD flight controller (the paper's eqs. 14–15), the 6-DoF
//! rigid body with the paper's disturbances, and the MAVLink 2 autopilot endpoint that makes
//! it a software-in-the-loop vehicle.
//!
//! Of the project's crates this one depends on the physics crate (`formation-physics`) only:
//! it is the "real vehicle" the companion talks to, and it implements its side of PROTOCOL.md
//! on its own. The physics modules are re-exported under their old paths
//! (`formation_sitl::plant`, ...), so this crate's API is unchanged by the split.
//!
//! # Layout
//! - Re-exported from `formation-physics`: [`attitude`] (quaternion / MRP / `G(p)` / Euler
//!   1-2-3 conventions, shared by both sides), [`airframe`] (geometry and 6×6 allocation),
//!   [`rotor`] (rotor lag and limits), [`plant`] (rigid-body dynamics and integrators),
//!   [`disturbance`], [`flight_control`] (the PD inner loop), [`hold`] (the onboard hold
//!   controller, PX4's structure and gains), [`vehicle`] (one vehicle as a step function),
//!   [`rng`] (the seeded generator behind every random thing), [`names`] (one table of names
//!   per enumerated setting, and [`named_enum!`]), [`frames`] (the one ENU/RFU ↔ NED/FRD map
//!   of the wire), [`geodesy`] (ENU → latitude / longitude / altitude).
//! - [`onboard`]: one vehicle step under the autopilot's control (which controller flies).
//! - [`autopilot`]: arming, PX4 modes, Offboard rules, failsafe (pure state machine).
//! - [`px4`]: the `px4` firmware: stock PX4's Offboard controllers, allocation, parameters.
//! - [`parameters`]: the parameter table, its values, PX4's wire encoding, PARAM_SET rules.
//! - [`telemetry`]: streams, default rates, the 511-settable schedule (pure).
//! - [`codec`]: datagram framing with drop reasons, encoding, setpoint validation (pure).
//! - [`signing`]: MAVLink 2 signing: the key, signing what is sent, checking what arrives.
//! - [`endpoint`]: one vehicle's MAVLink side: commands, ACKs, setpoints, telemetry, peers.
//! - [`faults`]: seeded link impairments and scripted faults.
//! - [`world`]: N vehicles on one clock over UDP, real time or lockstep: [`world::start`].

pub use formation_physics::{
    airframe, attitude, disturbance, flight_control, frames, geodesy, hold, named_enum, names, plant, rng, rotor,
    vehicle,
};

pub mod autopilot;
pub mod codec;
pub mod endpoint;
pub mod faults;
pub mod firmware_parameters;
pub mod onboard;
pub mod parameters;
pub mod px4;
pub mod signing;
pub mod telemetry;
pub mod world;
