//! `formation`: a real-time MAVLink ground-control companion that flies a formation of
//! fully actuated multirotors with the global sliding mode guidance of Ricardo Jr & Santos
//! ("Formation Guidance of Fully Actuated Multirotor Aerial Vehicles Using Global Sliding
//! Modes"), with the corrections of `MATH.md`.
//!
//! # Layout
//! - [`mission`]: TOML mission schema → validated [`mission::Mission`].
//! - [`shaper`]: S-curves and the formation reference, pure functions of time.
//! - [`guidance`]: the GSMC law, pure.
//! - [`simulate`]: the offline closed loop with the vehicle model of `formation-sitl`.
//! - [`check`]: pre-flight checks of a mission (gains vs eq. 35, minimum separation).
//! - [`cpu_latency`]: the CPU wake-up latency bound a real-time flight holds (PM QoS).
//! - [`rt_priority`]: `SCHED_FIFO` for the control thread of a flight.
//! - [`metrics`], [`record`]: run metrics and the trace (Parquet, or CSV on request), shared by
//!   `simulate` and `fly`.
//! - [`summary`]: the `summary.json` schema, filled from the metrics; read by [`report`].
//! - [`report`]: figures and tables from a run's trace and `summary.json`.
//! - [`link`]: the companion's MAVLink side (codec, axes, one task per vehicle).
//! - [`daemon`]: `formation fly`: lifecycle, the fixed-rate control loop, failsafes, recording.
//! - [`keyfile`]: MAVLink 2 signing key files (`formation keygen`), read only when private.
//! - [`provision`]: `formation provision`, each vehicle's signing key by SETUP_SIGNING.
//! - [`tlog`]: `flight.tlog`, the frames in and out (high-rate ones at 10 Hz), in the layout pymavlink reads.
//! - [`study`]: `formation study`, a mission over a grid of laws, rates and link latencies.
//! - [`sitl_world`]: a mission as a `formation-sitl` world (`formation sitl`, `fly --sitl`).
//! - [`world_file`]: world files (`--world`): the true vehicles, sensors, wind and battery.
//! - `cluster` (feature `cluster`): the shards of `fly --shard K/N` over Zenoh (docs/CLUSTER.md).
//! - [`utc`]: UTC calendar time from the Unix clock, for run directories' names.

pub mod check;
#[cfg(feature = "cluster")]
pub mod cluster;
pub mod cpu_latency;
pub mod daemon;
pub mod descriptors;
pub mod error_chain;
pub mod guidance;
pub mod keyfile;
pub mod link;
pub mod metrics;
pub mod mission;
pub mod open_loop;
pub mod provision;
pub mod record;
pub mod report;
pub mod rt_priority;
pub mod shaper;
pub mod simulate;
pub mod sitl_fleet;
pub mod sitl_world;
pub mod study;
pub mod summary;
mod sync;
pub mod tlog;
pub mod utc;
pub mod world_file;
