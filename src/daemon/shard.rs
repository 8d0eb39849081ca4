//! What the lifecycle asks of the other shards when this flight is one shard of a formation
//! (`fly --shard K/N`): the daemon knows nothing of the network between shards (the binary
//! implements [`ShardGate`] over `formation::cluster`), only where its steps wait on it.

use std::future::Future;
use std::pin::Pin;
use std::time::SystemTime;

use nalgebra::Vector3;
use tokio::sync::{mpsc, watch};

use crate::shaper::StartPose;

/// A gate's answer, later: an error is a sentence naming what failed.
pub type GateFuture<'a, T> = Pin<Box<dyn Future<Output = Result<T, String>> + Send + 'a>>;

/// The other shards, as the lifecycle sees them.
pub trait ShardGate: Send + Sync + std::fmt::Debug {
    /// After the start-pose check, before anything is armed: this shard's vehicles are ready
    /// at `starts` (its block's, mission order). Resolves once every shard is ready and their
    /// clocks agree, to the formation frame's origin before leg 1 (ENU, m): the whole
    /// mission's first vehicle's start as shard 1 measured it. An error refuses the flight.
    fn ready(&self, starts: Vec<StartPose>) -> GateFuture<'_, Vector3<f64>>;
    /// Once armed: the formation's t = 0, agreed between the shards, on the system clock.
    fn epoch(&self) -> GateFuture<'_, SystemTime>;
    /// This shard's mission clock started at `at` (its first mission tick, system clock).
    fn started(&self, at: SystemTime);
    /// This shard's flight put its vehicles in HOLD for `reason`: the others are told
    /// (resolves once sent).
    fn hold_all(&self, reason: String) -> GateFuture<'_, ()>;
    /// This shard's vehicles now, about 5 times a second (for `formation status`).
    fn publish(&self, vehicles: Vec<VehicleNow>);
    /// Why every vehicle of this shard is to hold (another shard's failsafe, a lost shard
    /// under `on_shard_lost = "hold-all"`); `None` while nothing asks it.
    fn holds(&self) -> watch::Receiver<Option<String>>;
    /// The formation's full ramp of the mission clock (rate 1 to 0), s, the same in every
    /// shard: the peak-based ramp of the WHOLE mission
    /// ([`crate::shaper::warp::ramp_duration_s`] of its [`crate::shaper::home::reference_peaks`]),
    /// which keeps every vehicle of every block within the ramp's bounds wherever it falls.
    fn ramp_s(&self) -> f64;
    /// An operator's `command` (its word), accepted by this shard, to every other shard with
    /// the full ramp `ramp_s`: resolves, once sent, to the instant (system clock) at which
    /// every shard, this one included, applies it.
    fn command(&self, word: String, ramp_s: f64) -> GateFuture<'_, SystemTime>;
    /// The commands the other shards send, in the order they arrive; `Some` once only.
    fn take_commands(&self) -> Option<mpsc::UnboundedReceiver<ShardCommand>>;
}

/// An operator's command another shard accepted, for this one to apply at the same instant.
#[derive(Debug, Clone, PartialEq)]
pub struct ShardCommand {
    /// The command word (`pause`, `resume`, as the operator's socket words them).
    pub word: String,
    /// The shard the operator asked.
    pub from_shard: u32,
    /// When every shard applies it (system clock).
    pub at: SystemTime,
    /// The full ramp of the mission clock the sender chose ([`ShardGate::ramp_s`]), s.
    pub ramp_s: f64,
}

/// One vehicle of this shard as the loop last published it, for the other shards and the
/// operator's `formation status` (what the cluster layer publishes, as it is).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VehicleNow {
    /// MAVLink system id.
    pub id: u8,
    /// The lifecycle's step (`discovery`, `mission`, `on_complete`, ...).
    pub phase: String,
    /// The autopilot's mode from its last heartbeat (`-` before one).
    pub mode: String,
    /// Age of its latest telemetry, s.
    pub telemetry_age_s: f64,
    /// Distance from its reference at the loop's last mission time, m (0 before the mission).
    pub position_error_m: f64,
    /// Its position, mission frame ENU, m.
    pub position_enu_m: [f64; 3],
}
