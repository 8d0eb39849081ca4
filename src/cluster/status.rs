//! The latest status of every shard, gathered from their publications: what a `formation
//! status` command prints, from a shard's own session or from an observer's.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

use super::config::zenoh_config;
use super::error::ClusterError;
use super::lock;
use super::wire::{decode, shard_of, Keys, MissionDigest, ShardStatus};
use crate::mission::ClusterSpec;

/// A subscription to every shard's status; the latest of each is kept.
pub struct StatusWatch {
    latest: Arc<Mutex<BTreeMap<u32, ShardStatus>>>,
    _subscriber: Subscriber<()>,
    /// The observer's own session ([`StatusWatch::connect`]); `None` on a shard's.
    _session: Option<Session>,
}

impl StatusWatch {
    /// Watches from an observer that is no shard: a peer that listens nowhere and connects to
    /// every endpoint of the mission's `[cluster]`.
    pub async fn connect(spec: &ClusterSpec, digest: &MissionDigest) -> Result<StatusWatch, ClusterError> {
        let session = zenoh::open(zenoh_config(spec, None)?)
            .await
            .map_err(|e| ClusterError::zenoh("opening the observer's session", e))?;
        let mut watch = StatusWatch::on(&session, &Keys::new(digest)).await?;
        watch._session = Some(session);
        Ok(watch)
    }

    pub(crate) async fn on(session: &Session, keys: &Keys) -> Result<StatusWatch, ClusterError> {
        let latest = Arc::new(Mutex::new(BTreeMap::new()));
        let into = Arc::clone(&latest);
        let subscriber = session
            .declare_subscriber(keys.of("status", "*"))
            .callback(move |sample: Sample| keep(&into, &sample))
            .await
            .map_err(|e| ClusterError::zenoh("subscribing to the status", e))?;
        Ok(StatusWatch { latest, _subscriber: subscriber, _session: None })
    }

    /// The latest status heard of each shard, by shard.
    pub fn latest(&self) -> BTreeMap<u32, ShardStatus> {
        lock(&self.latest).clone()
    }
}

/// Keeps a status if it is well formed, from the shard its key names, and newer than the one
/// kept; anything else is dropped.
fn keep(latest: &Mutex<BTreeMap<u32, ShardStatus>>, sample: &Sample) {
    let Some(status) = decode::<ShardStatus>(&sample.payload().to_bytes()) else { return };
    if shard_of(sample.key_expr().as_str()) != Some(status.shard) {
        return;
    }
    let mut latest = lock(latest);
    if latest.get(&status.shard).is_none_or(|old| old.at_unix_ns <= status.at_unix_ns) {
        latest.insert(status.shard, status);
    }
}
