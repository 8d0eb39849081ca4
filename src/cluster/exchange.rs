//! What shards ask each other by query rather than by publication, so that a shard that
//! joins late still hears it: readiness (`formation/hello/*`), clock probes, the epoch and
//! the start reports. A query that finds no one yet is asked again every [`POLL`].

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use tokio::sync::oneshot;
use zenoh::query::{QueryTarget, Reply};
use zenoh::sample::Locality;

use super::clock::{best_offset, ClockOffset, ClockSample};
use super::error::ClusterError;
use super::lock;
use super::session::Cluster;
use super::wire::{decode, encode, shard_of, unix_ns, ClockReply, EpochMessage, Hello, Ready, StartedMessage};
use super::{CLOCK_PROBES, EPOCH_LEAD_MS};

/// How often an unanswered query is asked again.
const POLL: Duration = Duration::from_millis(10);
/// The longest one query waits for its replies.
const QUERY_TIMEOUT: Duration = Duration::from_millis(500);

impl Cluster {
    /// Announces this shard ready, flying `vehicles` (MAVLink system ids, mission order).
    pub fn announce_ready(&self, vehicles: &[u8]) {
        lock(&self.shared.hello).vehicles = Some(vehicles.to_vec());
    }

    /// As [`Cluster::announce_ready`], with the formation frame's origin before leg 1 that
    /// shard 1 measured (its first vehicle's start, ENU, m), for the others' references.
    pub fn announce_ready_at(&self, vehicles: &[u8], anchor_m: [f64; 3]) {
        let mut hello = lock(&self.shared.hello);
        hello.vehicles = Some(vehicles.to_vec());
        hello.anchor_m = Some(anchor_m);
    }

    /// Waits until every other shard is ready (announced, same mission digest, same N); the
    /// others' announcements by shard. Fails at once on a shard of another mission, and after
    /// `timeout` naming the shards not heard from (or not ready) and their locators.
    pub async fn wait_all_ready(&self, timeout: Duration) -> Result<BTreeMap<u32, Ready>, ClusterError> {
        let deadline = Instant::now() + timeout;
        let ours = lock(&self.shared.hello).clone();
        loop {
            let mut ready = BTreeMap::new();
            for (key, bytes) in self.ask("formation/hello/*", None).await? {
                let Some(hello) = decode::<Hello>(&bytes).filter(|h| Some(h.shard) == shard_of(&key)) else {
                    continue;
                };
                self.same_mission(&ours, &hello)?;
                if let Some(vehicles) = hello.vehicles {
                    ready.insert(hello.shard, Ready { shard: hello.shard, vehicles, anchor_m: hello.anchor_m });
                }
            }
            let missing = self.others().filter(|k| !ready.contains_key(k)).collect::<Vec<_>>();
            if missing.is_empty() {
                return Ok(ready);
            }
            if Instant::now() >= deadline {
                return Err(self.not_heard(&missing, timeout));
            }
            tokio::time::sleep(POLL).await;
        }
    }

    /// Refuses a hello of another mission file or another N.
    fn same_mission(&self, ours: &Hello, theirs: &Hello) -> Result<(), ClusterError> {
        let reason = if theirs.digest != ours.digest {
            format!("its mission digest is {}, this shard's {}", theirs.digest, ours.digest)
        } else if theirs.shards != ours.shards {
            format!("it was started as --shard {}/{}, this shard as {}", theirs.shard, theirs.shards, self.shard)
        } else {
            return Ok(());
        };
        let locator = self.locator_of(theirs.shard);
        Err(ClusterError::OtherMission { shard: theirs.shard, locator, reason })
    }

    /// Measures every other shard's clock ([`CLOCK_PROBES`] probes each, the shortest round
    /// trip kept), and refuses one beyond `cluster.max_clock_offset_ms`.
    pub async fn check_clocks(&self) -> Result<BTreeMap<u32, ClockOffset>, ClusterError> {
        let mut offsets = BTreeMap::new();
        for shard in self.others().collect::<Vec<_>>() {
            let mut samples = Vec::with_capacity(CLOCK_PROBES);
            for _ in 0..CLOCK_PROBES {
                samples.extend(self.probe_clock(shard).await?);
            }
            let locator = self.locator_of(shard);
            let Some(offset) = best_offset(&samples) else {
                return Err(ClusterError::NotHeard {
                    missing: vec![(shard, locator)],
                    timeout_s: QUERY_TIMEOUT.as_secs_f64(),
                });
            };
            let max_ms = self.spec.max_clock_offset_ms;
            if offset.offset_ms.abs() > max_ms {
                let (offset_ms, round_trip_ms) = (offset.offset_ms, offset.round_trip_ms);
                return Err(ClusterError::ClockOffset { shard, locator, offset_ms, round_trip_ms, max_ms });
            }
            offsets.insert(shard, offset);
        }
        Ok(offsets)
    }

    /// One probe of `shard`'s clock; `None` when it did not answer. `t4` is stamped in Zenoh's
    /// reply callback, before any task switch.
    async fn probe_clock(&self, shard: u32) -> Result<Option<ClockSample>, ClusterError> {
        let (tx, rx) = oneshot::channel::<(i64, Vec<u8>)>();
        let tx = std::sync::Mutex::new(Some(tx));
        let t1 = unix_ns();
        self.session
            .get(self.keys.of("clock", shard))
            .payload(encode("clock probe", &t1)?)
            .allowed_destination(Locality::Remote)
            .timeout(QUERY_TIMEOUT)
            .callback(move |reply: Reply| {
                let t4 = unix_ns();
                if let (Ok(sample), Some(tx)) = (reply.result(), lock(&tx).take()) {
                    let _ = tx.send((t4, sample.payload().to_bytes().into_owned()));
                }
            })
            .await
            .map_err(|e| ClusterError::zenoh(format!("probing shard {shard}'s clock"), e))?;
        let Ok((t4, bytes)) = rx.await else { return Ok(None) };
        Ok(decode::<ClockReply>(&bytes).filter(|r| r.t1 == t1).map(|ClockReply { t1, t2, t3 }| ClockSample {
            t1,
            t2,
            t3,
            t4,
        }))
    }

    /// The formation's t = 0, ns on CLOCK_REALTIME: shard 1 proposes now + [`EPOCH_LEAD_MS`]
    /// (once; asked again it answers the same), the others ask it until it answers, within
    /// `cluster.ready_timeout_s`. Call after [`Cluster::wait_all_ready`] and
    /// [`Cluster::check_clocks`]; refused when the epoch has passed on arrival.
    pub async fn epoch(&self) -> Result<i64, ClusterError> {
        if self.shard.index == 1 {
            let mut epoch = lock(&self.shared.epoch);
            let message =
                *epoch.get_or_insert(EpochMessage { epoch_unix_ns: unix_ns() + (EPOCH_LEAD_MS * 1e6) as i64 });
            return Ok(message.epoch_unix_ns);
        }
        let timeout = Duration::from_secs_f64(self.spec.ready_timeout_s);
        let deadline = Instant::now() + timeout;
        loop {
            let replies = self.ask(&self.keys.epoch(), None).await?;
            if let Some(message) = replies.iter().find_map(|(_, bytes)| decode::<EpochMessage>(bytes)) {
                let late_ns = unix_ns() - message.epoch_unix_ns;
                if late_ns > 0 {
                    return Err(ClusterError::EpochPassed { late_ms: late_ns as f64 * 1e-6, lead_ms: EPOCH_LEAD_MS });
                }
                return Ok(message.epoch_unix_ns);
            }
            if Instant::now() >= deadline {
                return Err(self.not_heard(&[1], timeout));
            }
            tokio::time::sleep(POLL).await;
        }
    }

    /// Records the instant this shard actually started its mission clock (ns on
    /// CLOCK_REALTIME), for the others' [`Cluster::start_reports`].
    pub fn report_started(&self, started_unix_ns: i64) {
        *lock(&self.shared.started) = Some(StartedMessage { shard: self.shard.index, started_unix_ns });
    }

    /// Every shard's reported start instant (this one's included once reported), waiting up
    /// to `timeout` for the others': the start skew of the formation is their spread.
    pub async fn start_reports(&self, timeout: Duration) -> Result<BTreeMap<u32, i64>, ClusterError> {
        let deadline = Instant::now() + timeout;
        loop {
            let mut reports: BTreeMap<u32, i64> = self
                .ask(&self.keys.of("started", "*"), None)
                .await?
                .iter()
                .filter_map(|(key, bytes)| decode::<StartedMessage>(bytes).filter(|m| Some(m.shard) == shard_of(key)))
                .map(|m| (m.shard, m.started_unix_ns))
                .collect();
            if let Some(own) = *lock(&self.shared.started) {
                reports.insert(own.shard, own.started_unix_ns);
            }
            let missing: Vec<u32> = self.others().filter(|k| !reports.contains_key(k)).collect();
            if missing.is_empty() {
                return Ok(reports);
            }
            if Instant::now() >= deadline {
                return Err(self.not_heard(&missing, timeout));
            }
            tokio::time::sleep(POLL).await;
        }
    }

    /// Every other shard's reply to `selector`, as (key, payload).
    async fn ask(&self, selector: &str, payload: Option<Vec<u8>>) -> Result<Vec<(String, Vec<u8>)>, ClusterError> {
        let mut get = self
            .session
            .get(selector)
            .target(QueryTarget::All)
            .allowed_destination(Locality::Remote)
            .timeout(QUERY_TIMEOUT);
        if let Some(payload) = payload {
            get = get.payload(payload);
        }
        let replies = get.await.map_err(|e| ClusterError::zenoh(format!("querying {selector}"), e))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                out.push((sample.key_expr().as_str().to_owned(), sample.payload().to_bytes().into_owned()));
            }
        }
        Ok(out)
    }

    /// The other shards, from 1.
    fn others(&self) -> impl Iterator<Item = u32> + '_ {
        (1..=self.shard.count).filter(|k| *k != self.shard.index)
    }

    fn locator_of(&self, shard: u32) -> String {
        self.spec.endpoints.get(shard as usize - 1).cloned().unwrap_or_else(|| "no endpoint".to_owned())
    }

    fn not_heard(&self, missing: &[u32], timeout: Duration) -> ClusterError {
        let missing = missing.iter().map(|k| (*k, self.locator_of(*k))).collect();
        ClusterError::NotHeard { missing, timeout_s: timeout.as_secs_f64() }
    }
}
