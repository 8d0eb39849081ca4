//! The cluster layer (feature `cluster`, docs/CLUSTER.md): the shards of one mission, each a
//! process flying a contiguous block of its vehicles (`fly --shard K/N`), over Zenoh in peer
//! mode. Each vehicle's law needs only its own state and the shared reference, so shards share
//! no state: only the mission (its digest), one start instant (the epoch), their clocks'
//! agreement, formation-wide events (the failsafe, the operator's commands), each other's
//! liveliness, and their vehicles' status for the operator.
//!
//! The pure parts ([`shard`], [`clock`], [`wire`]) are apart from the session ([`Cluster`]).
//! A daemon calls, in order: [`Cluster::join`], [`Cluster::announce_ready`] once its vehicles
//! are, [`Cluster::wait_all_ready`], [`Cluster::check_clocks`], [`Cluster::epoch`] (then
//! sleeps until it), [`Cluster::report_started`]; in flight it reads
//! [`Cluster::take_notices`]'s receiver and calls [`Cluster::broadcast`] (or
//! [`Cluster::hold_all`], [`Cluster::command`]) and [`Cluster::publish_status`]. Every call is
//! async and runs on a multi-thread tokio runtime.

pub mod block;
pub mod clock;
mod config;
pub mod error;
mod exchange;
mod session;
pub mod shard;
mod status;
pub mod wire;

pub use block::block_mission;
pub use clock::{ClockOffset, ClockSample};
pub use config::LEASE_MS;
pub use error::ClusterError;
pub use session::Cluster;
pub use shard::{partition, ShardSpec};
pub use status::StatusWatch;
pub use wire::{unix_ns, Event, MissionDigest, Notice, Ready, ShardStatus, VehicleStatus};

/// How far ahead of now shard 1 puts the epoch, ms: long enough for every other shard, polling
/// every 10 ms, to receive it over a LAN or Wi-Fi (tens of ms at worst) on a loaded machine,
/// and short enough not to be noticed before a flight.
pub const EPOCH_LEAD_MS: f64 = 500.0;
/// How far ahead of its arrival an operator's command is applied everywhere, ms: the one-way
/// latency between shards is about 0.2 ms on one host, p99 under 1 ms (docs/CLUSTER.md), a
/// LAN adds a millisecond and Wi-Fi tens; 50 ms covers all of it and is one or two guidance
/// ticks, below what an operator notices.
pub const COMMAND_LEAD_MS: f64 = 50.0;
/// Clock probes per other shard in [`Cluster::check_clocks`].
pub const CLOCK_PROBES: usize = 8;

/// A lock that survives a panicked holder: the values behind it are replaced whole, never
/// left half-written.
pub(crate) fn lock<T>(mutex: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}
