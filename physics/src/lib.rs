//! `formation-physics`: the physics both sides of the formation project share. The tilted-rotor
//! hexacopter (geometry, allocation, rotor lag), the 6-DoF rigid body and its integrators, the
//! paper's disturbances, its PD flight controller (eqs. 14–15), the onboard hold controller,
//! and one vehicle as a step function, with the conventions and utilities they need.
//!
//! The SITL (`formation-sitl`) flies these vehicles behind its MAVLink endpoint; the companion
//! (`formation`) uses the same conventions on the wire and the same model in its offline
//! `simulate`. This crate depends on no other crate of the project and does no I/O.
//!
//! # Layout
//! - [`attitude`]: quaternion / MRP / `G(p)` / Euler 1-2-3 conventions.
//! - [`airframe`]: geometry and 6×6 allocation; [`rotor`]: rotor lag and limits.
//! - [`plant`]: rigid-body dynamics and integrators; [`disturbance`]: disturbance models.
//! - [`flight_control`]: the PD inner loop; [`hold`]: the onboard hold controller (PX4's
//!   structure and gains); [`vehicle`]: one vehicle as a step function; [`linear_loop`]: its
//!   closed loop advanced many steps at once, for predictors.
//! - [`rng`]: the seeded generator behind every random thing.
//! - [`names`]: one table of names per enumerated setting, for `Display` and `FromStr`.
//! - [`frames`]: the one ENU/RFU ↔ NED/FRD map of the wire.
//! - [`geodesy`]: the local frame's place on Earth, ENU → latitude / longitude / altitude.
//! - [`link_model`]: seeded link impairments (loss, latency, jitter, duplication,
//!   reordering, outages) on one direction of a link, for the SITL's UDP links and for
//!   `simulate`'s modelled one.
//! - [`world`]: what the vehicles really are and what they fly in (a world file's data).
//! - [`wind`]: the air at each vehicle (mean, Dryden turbulence, gusts) and its drag.
//! - [`sensors`]: a vehicle's state estimate (delayed, biased, noisy truth);
//!   [`battery`]: its pack's charge, loaded voltage and the thrust it still allows.

pub mod airframe;
pub mod attitude;
pub mod battery;
pub mod disturbance;
pub mod flight_control;
pub mod frames;
pub mod geodesy;
pub mod hold;
pub mod linear_loop;
pub mod link_model;
pub mod names;
pub mod plant;
pub mod rng;
pub mod rotor;
pub mod sensors;
pub mod vehicle;
pub mod wind;
pub mod world;
