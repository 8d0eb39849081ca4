//! `fly --shard K/N` (feature `cluster`): the daemon's [`ShardGate`] over
//! `formation::cluster`: readiness, clocks and the shared anchor before arming, the epoch,
//! the start reports (the start skew, written to `shard.json`), the formation-wide
//! failsafe both ways, and the operator's pause and resume both ways (sent with the agreed
//! instant and the formation's ramp; another shard's handed to the daemon's dispatcher).

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime};

use anyhow::{bail, Context, Result};
use formation::cluster::{self, block_mission, Cluster, ClusterError, MissionDigest, Notice, ShardSpec};
use formation::daemon::shard::{GateFuture, ShardCommand, ShardGate, VehicleNow};
use formation::mission::{ClusterSpec, Mission, OnShardLost};
use formation::shaper::home::reference_peaks;
use formation::shaper::warp::ramp_duration_s;
use formation::shaper::StartPose;
use nalgebra::Vector3;
use serde::Serialize;
use tokio::sync::{mpsc, watch};

/// What `--shard K/N` of a mission makes of it, checked before any network step.
pub struct ShardPlan {
    /// This shard.
    pub spec: ShardSpec,
    /// The mission's `[cluster]`.
    pub cluster: ClusterSpec,
    /// The mission file's digest, the same for every shard of one mission.
    pub digest: MissionDigest,
    /// This shard's vehicles, mission order indices.
    pub block: Range<usize>,
    /// The formation's full ramp of the mission clock, s: the whole mission's, from its
    /// reference's peaks, so the same in every shard and within bounds for every block.
    pub ramp_s: f64,
}

impl ShardPlan {
    /// `--shard text` of the mission read from `path`: refused for a mission without
    /// `[cluster]`, a K/N not of that form or whose N is not the endpoints' count.
    pub fn new(text: &str, mission: &Mission, path: &Path) -> Result<ShardPlan> {
        let Some(cluster) = mission.cluster.clone() else {
            bail!("--shard {text}: {} has no [cluster] section naming the shards' endpoints", path.display());
        };
        let spec: ShardSpec = text.parse()?;
        spec.check(&cluster)?;
        let block = spec.block(mission.vehicles.len())?;
        let file = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let ramp_s = ramp_duration_s(&reference_peaks(mission), mission.limits.max_acceleration_mps2);
        Ok(ShardPlan { spec, cluster, digest: MissionDigest::of_text(&file), block, ramp_s })
    }

    /// The mission this shard flies: its block's.
    pub fn mission(&self, whole: &Mission) -> Mission {
        block_mission(whole, self.block.clone())
    }
}

/// What a shard records of the formation in `shard.json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ShardRecord {
    /// `K/N`.
    pub shard: String,
    /// This shard's vehicles, by name.
    pub vehicles: Vec<String>,
    /// Each other shard's clock offset from this one's, ms (its clock minus ours).
    pub clock_offsets_ms: BTreeMap<u32, f64>,
    /// The formation's t = 0, ns since the Unix epoch.
    pub epoch_unix_ns: Option<i64>,
    /// Every shard's first mission tick, ns since the Unix epoch.
    pub started_unix_ns: BTreeMap<u32, i64>,
    /// The spread of `started_unix_ns`, ms: the formation's start skew.
    pub start_skew_ms: Option<f64>,
    /// Formation-wide events this shard saw (another's failsafe, a lost shard).
    pub events: Vec<String>,
}

/// The daemon's gate over one shard's session.
pub struct ClusterGate {
    cluster: Arc<Cluster>,
    ids: Vec<u8>,
    holds: watch::Receiver<Option<String>>,
    commands: Mutex<Option<mpsc::UnboundedReceiver<ShardCommand>>>,
    ramp_s: f64,
    record: Arc<Mutex<ShardRecord>>,
    reports: Mutex<Option<tokio::task::JoinHandle<()>>>,
}

impl std::fmt::Debug for ClusterGate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "shard {}", self.cluster.shard())
    }
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl ClusterGate {
    /// Joins the formation as `plan`'s shard, flying `mission` (its block); must run inside
    /// the runtime. A port this shard cannot listen on is refused, naming its locator.
    pub async fn join(plan: &ShardPlan, mission: &Mission) -> Result<Arc<ClusterGate>> {
        let mut cluster = Cluster::join(&plan.cluster, plan.spec, &plan.digest).await?;
        let notices = cluster.take_notices().context("the session's notices")?;
        let record =
            ShardRecord { shard: plan.spec.to_string(), vehicles: mission.vehicle_names(), ..Default::default() };
        let record = Arc::new(Mutex::new(record));
        let (tx, holds) = watch::channel(None);
        let (commands_tx, commands) = mpsc::unbounded_channel();
        let to = Outlets { holds: tx, commands: commands_tx, record: record.clone() };
        tokio::spawn(watch_notices(notices, plan.cluster.on_shard_lost, to));
        println!(
            "shard {}: listening on {}, vehicles {}",
            plan.spec,
            plan.spec.locator(&plan.cluster),
            mission.vehicle_names().join(", ")
        );
        Ok(Arc::new(ClusterGate {
            cluster: Arc::new(cluster),
            ids: mission.vehicles.iter().map(|v| v.id).collect(),
            holds,
            commands: Mutex::new(Some(commands)),
            ramp_s: plan.ramp_s,
            record,
            reports: Mutex::new(None),
        }))
    }

    /// After the flight: waits (a few seconds at most) for the start reports, writes
    /// `shard.json` into `out`, prints the start skew, and leaves the formation.
    pub async fn finish(self: Arc<Self>, out: &Path) -> Result<()> {
        let reports = lock(&self.reports).take();
        if let Some(task) = reports {
            let _ = tokio::time::timeout(Duration::from_secs(3), task).await;
        }
        let record = lock(&self.record).clone();
        if let Some(skew) = record.start_skew_ms {
            println!("start skew across {} shards: {skew:.3} ms", record.started_unix_ns.len());
        }
        if out.exists() {
            let text = serde_json::to_string_pretty(&record)?;
            std::fs::write(out.join("shard.json"), text)
                .with_context(|| format!("writing {}/shard.json", out.display()))?;
        }
        if let Ok(cluster) = Arc::try_unwrap(self).map(|g| g.cluster) {
            if let Ok(cluster) = Arc::try_unwrap(cluster) {
                cluster.close().await?;
            }
        }
        Ok(())
    }

    async fn all_ready(&self, starts: Vec<StartPose>) -> Result<Vector3<f64>, ClusterError> {
        let own = starts.first().map(|s| s.position_m);
        match (self.cluster.shard().index, own) {
            (1, Some(p)) => self.cluster.announce_ready_at(&self.ids, [p.x, p.y, p.z]),
            _ => self.cluster.announce_ready(&self.ids),
        }
        let timeout = Duration::from_secs_f64(self.cluster.spec().ready_timeout_s);
        let ready = self.cluster.wait_all_ready(timeout).await?;
        let offsets = self.cluster.check_clocks().await?;
        let mut record = lock(&self.record);
        for (shard, offset) in &offsets {
            record.clock_offsets_ms.insert(*shard, offset.offset_ms);
        }
        let anchor = match self.cluster.shard().index {
            1 => own,
            _ => ready.get(&1).and_then(|r| r.anchor_m).map(Vector3::from),
        };
        anchor.ok_or_else(|| ClusterError::Mismatch {
            shard: self.cluster.shard().to_string(),
            reason: "shard 1 announced itself ready without its first vehicle's start".to_owned(),
        })
    }
}

impl ShardGate for ClusterGate {
    fn ready(&self, starts: Vec<StartPose>) -> GateFuture<'_, Vector3<f64>> {
        Box::pin(async move { self.all_ready(starts).await.map_err(|e| e.to_string()) })
    }

    fn epoch(&self) -> GateFuture<'_, SystemTime> {
        Box::pin(async move {
            let epoch_ns = self.cluster.epoch().await.map_err(|e| e.to_string())?;
            lock(&self.record).epoch_unix_ns = Some(epoch_ns);
            Ok(system_time(epoch_ns))
        })
    }

    fn started(&self, at: SystemTime) {
        let at_ns = at.duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64);
        self.cluster.report_started(at_ns);
        let (cluster, record) = (self.cluster.clone(), self.record.clone());
        let timeout = Duration::from_secs_f64(self.cluster.spec().ready_timeout_s);
        let task = tokio::spawn(async move {
            match cluster.start_reports(timeout).await {
                Ok(reports) => {
                    let (min, max) = (reports.values().min().copied(), reports.values().max().copied());
                    let mut record = lock(&record);
                    record.start_skew_ms = min.zip(max).map(|(a, b)| (b - a) as f64 * 1e-6);
                    record.started_unix_ns = reports;
                }
                Err(e) => tracing::warn!("start skew not measured: {e}"),
            }
        });
        *lock(&self.reports) = Some(task);
    }

    fn hold_all(&self, reason: String) -> GateFuture<'_, ()> {
        Box::pin(async move { self.cluster.hold_all(&reason).await.map(|_| ()).map_err(|e| e.to_string()) })
    }

    fn publish(&self, vehicles: Vec<VehicleNow>) {
        let cluster = self.cluster.clone();
        tokio::spawn(async move {
            // A status lost is replaced by the next, 0.2 s later.
            let _ = cluster.publish_status(vehicles).await;
        });
    }

    fn holds(&self) -> watch::Receiver<Option<String>> {
        self.holds.clone()
    }

    fn ramp_s(&self) -> f64 {
        self.ramp_s
    }

    fn command(&self, word: String, ramp_s: f64) -> GateFuture<'_, SystemTime> {
        Box::pin(async move {
            let event = self.cluster.command(&word, ramp_s).await.map_err(|e| e.to_string())?;
            let cluster::Event::Command { at_unix_ns, .. } = &event else {
                return Err(format!("the cluster layer answered a command with {event:?}"));
            };
            let at = system_time(*at_unix_ns);
            lock(&self.record).events.push(format!("sent {event:?}"));
            Ok(at)
        })
    }

    fn take_commands(&self) -> Option<mpsc::UnboundedReceiver<ShardCommand>> {
        lock(&self.commands).take()
    }
}

fn system_time(unix_ns: i64) -> SystemTime {
    SystemTime::UNIX_EPOCH + Duration::from_nanos(unix_ns.max(0) as u64)
}

/// Where the other shards' notices go: the holds, the commands, the record.
struct Outlets {
    holds: watch::Sender<Option<String>>,
    commands: mpsc::UnboundedSender<ShardCommand>,
    record: Arc<Mutex<ShardRecord>>,
}

/// Another shard's failsafe, or a lost shard under `on_shard_lost = "hold-all"`: this shard's
/// vehicles to hold (`holds`); a lost shard under "continue" is logged; another shard's
/// operator command goes to the dispatcher (`commands`), late ones said so.
async fn watch_notices(mut notices: mpsc::UnboundedReceiver<Notice>, on_lost: OnShardLost, to: Outlets) {
    while let Some(notice) = notices.recv().await {
        let hold = match &notice {
            Notice::Event(cluster::Event::HoldAll { from_shard, reason }) => {
                Some(format!("shard {from_shard} holds its vehicles: {reason}"))
            }
            Notice::Event(cluster::Event::Command { word, from_shard, at_unix_ns, ramp_s }) => {
                let late_ms = (cluster::unix_ns() - at_unix_ns) as f64 * 1e-6;
                if late_ms > 0.0 {
                    tracing::warn!("shard {from_shard}'s {word:?} arrived {late_ms:.3} ms after its instant");
                } else {
                    tracing::info!("shard {from_shard}'s {word:?} arrived {:.3} ms before its instant", -late_ms);
                }
                let at = system_time(*at_unix_ns);
                let command = ShardCommand { word: word.clone(), from_shard: *from_shard, at, ramp_s: *ramp_s };
                // The dispatcher is gone once the flight is over: nothing to apply then.
                let _ = to.commands.send(command);
                None
            }
            Notice::Lost { shard, .. } => match on_lost {
                OnShardLost::HoldAll => Some(format!("shard {shard} lost (cluster.on_shard_lost = \"hold-all\")")),
                OnShardLost::Continue => {
                    tracing::warn!("shard {shard} lost: flying on (cluster.on_shard_lost = \"continue\")");
                    None
                }
            },
        };
        let seen = format!("{:?}", notice);
        lock(&to.record).events.push(seen);
        if let Some(reason) = hold {
            tracing::warn!("every vehicle of this shard to HOLD: {reason}");
            to.holds.send_replace(Some(reason));
        }
    }
}
