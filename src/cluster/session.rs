//! The Zenoh session of one shard (configured by [`super::config`]): the declarations every
//! shard makes when it joins, events and status out, liveliness in.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use tokio::sync::mpsc;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::{Query, Queryable};
use zenoh::sample::{Locality, Sample, SampleKind};
use zenoh::{Session, Wait};

use super::config::zenoh_config;
use super::error::ClusterError;
use super::shard::ShardSpec;
use super::status::StatusWatch;
use super::wire::{
    decode, encode, shard_of, unix_ns, ClockReply, EpochMessage, Event, Hello, Keys, MissionDigest, Notice,
    ShardStatus, StartedMessage, VehicleStatus,
};
use super::{lock, COMMAND_LEAD_MS};
use crate::mission::ClusterSpec;

/// What the callbacks Zenoh runs on its own threads share with the shard.
pub(crate) struct Shared {
    pub(crate) hello: Mutex<Hello>,
    pub(crate) epoch: Mutex<Option<EpochMessage>>,
    pub(crate) started: Mutex<Option<StartedMessage>>,
    pub(crate) alive: Mutex<BTreeSet<u32>>,
    notices: mpsc::UnboundedSender<Notice>,
    malformed: AtomicU64,
}

impl Shared {
    fn malformed(&self) {
        self.malformed.fetch_add(1, Ordering::Relaxed);
    }
}

/// One shard's membership of its formation. Dropping it (or [`Cluster::close`]) leaves: the
/// others see the shard lost.
pub struct Cluster {
    pub(crate) session: Session,
    pub(crate) spec: ClusterSpec,
    pub(crate) shard: ShardSpec,
    pub(crate) keys: Keys,
    pub(crate) shared: Arc<Shared>,
    notices: Option<mpsc::UnboundedReceiver<Notice>>,
    events: Publisher<'static>,
    status: Publisher<'static>,
    _token: LivelinessToken,
    _subscribers: Vec<Subscriber<()>>,
    _queryables: Vec<Queryable<()>>,
}

impl Cluster {
    /// Joins the formation as `shard`: opens the session (listening on the shard's endpoint,
    /// connecting to the others in the background, retrying until they are up), answers
    /// hellos, clock probes and epoch queries, and declares its liveliness token. Returns
    /// once listening; [`Cluster::wait_all_ready`] waits for the others.
    pub async fn join(spec: &ClusterSpec, shard: ShardSpec, digest: &MissionDigest) -> Result<Cluster, ClusterError> {
        shard.check(spec)?;
        let locator = shard.locator(spec).to_owned();
        let session = zenoh::open(zenoh_config(spec, Some(&locator))?)
            .await
            .map_err(|e| ClusterError::zenoh(format!("shard {shard}: cannot listen on {locator}"), e))?;
        let keys = Keys::new(digest);
        let (tx, rx) = mpsc::unbounded_channel();
        let hello =
            Hello { shard: shard.index, shards: shard.count, digest: digest.clone(), vehicles: None, anchor_m: None };
        let shared = Arc::new(Shared {
            hello: Mutex::new(hello),
            epoch: Mutex::new(None),
            started: Mutex::new(None),
            alive: Mutex::new(BTreeSet::new()),
            notices: tx,
            malformed: AtomicU64::new(0),
        });
        let queryables = declare_queryables(&session, &keys, shard.index, &shared).await?;
        let subscribers = declare_subscribers(&session, &keys, &shared).await?;
        let token = session
            .liveliness()
            .declare_token(keys.of("alive", shard.index))
            .await
            .map_err(|e| ClusterError::zenoh("declaring the liveliness token", e))?;
        let events =
            publisher(&session, keys.of("event", shard.index), CongestionControl::Block, Priority::RealTime).await?;
        let status =
            publisher(&session, keys.of("status", shard.index), CongestionControl::Drop, Priority::Data).await?;
        Ok(Cluster {
            session,
            spec: spec.clone(),
            shard,
            keys,
            shared,
            notices: Some(rx),
            events,
            status,
            _token: token,
            _subscribers: subscribers,
            _queryables: queryables,
        })
    }

    /// This shard.
    pub fn shard(&self) -> ShardSpec {
        self.shard
    }

    /// The mission's `[cluster]` this shard joined with (its `on_shard_lost` is the daemon's
    /// to apply on [`Notice::Lost`]).
    pub fn spec(&self) -> &ClusterSpec {
        &self.spec
    }

    /// The receiver of events other shards sent and of lost shards; `None` once taken. Events
    /// are rare (a failsafe, an operator's command), so the channel is unbounded.
    pub fn take_notices(&mut self) -> Option<mpsc::UnboundedReceiver<Notice>> {
        self.notices.take()
    }

    /// The other shards whose liveliness token is declared now.
    pub fn alive(&self) -> BTreeSet<u32> {
        lock(&self.shared.alive).clone()
    }

    /// Messages from other shards that were not of the form expected, dropped.
    pub fn malformed(&self) -> u64 {
        self.shared.malformed.load(Ordering::Relaxed)
    }

    /// Sends `event` to every other shard (reliably, at Zenoh's real-time priority, blocking
    /// on congestion rather than dropping it). This shard applies its own events itself.
    pub async fn broadcast(&self, event: &Event) -> Result<(), ClusterError> {
        let bytes = encode("an event", event)?;
        self.events.put(bytes).await.map_err(|e| ClusterError::zenoh("broadcasting an event", e))
    }

    /// An operator's `word`, asked of this shard, to apply everywhere [`COMMAND_LEAD_MS`] from
    /// now with the mission clock's full ramp `ramp_s` (s): broadcast, and returned for this
    /// shard to apply at the same instant.
    pub async fn command(&self, word: &str, ramp_s: f64) -> Result<Event, ClusterError> {
        let at_unix_ns = unix_ns() + (COMMAND_LEAD_MS * 1e6) as i64;
        let event = Event::Command { word: word.to_owned(), from_shard: self.shard.index, at_unix_ns, ramp_s };
        self.broadcast(&event).await?;
        Ok(event)
    }

    /// This shard's failsafe, `reason`, sent to the others as [`Event::HoldAll`].
    pub async fn hold_all(&self, reason: &str) -> Result<Event, ClusterError> {
        let event = Event::HoldAll { from_shard: self.shard.index, reason: reason.to_owned() };
        self.broadcast(&event).await?;
        Ok(event)
    }

    /// Publishes this shard's vehicles' status, stamped now; meant for a few times a second.
    /// Dropped rather than queued when the network is congested: only the latest matters.
    pub async fn publish_status(&self, vehicles: Vec<VehicleStatus>) -> Result<(), ClusterError> {
        let status = ShardStatus { shard: self.shard.index, at_unix_ns: unix_ns(), vehicles };
        let bytes = encode("a status", &status)?;
        self.status.put(bytes).await.map_err(|e| ClusterError::zenoh("publishing the status", e))
    }

    /// The latest status of every shard, this one's included, as it arrives.
    pub async fn watch_status(&self) -> Result<StatusWatch, ClusterError> {
        StatusWatch::on(&self.session, &self.keys).await
    }

    /// Leaves the formation: the others see this shard lost at once.
    pub async fn close(self) -> Result<(), ClusterError> {
        self.session.close().await.map_err(|e| ClusterError::zenoh("closing the session", e))
    }
}

async fn publisher(
    session: &Session,
    key: String,
    congestion: CongestionControl,
    priority: Priority,
) -> Result<Publisher<'static>, ClusterError> {
    session
        .declare_publisher(key.clone())
        .congestion_control(congestion)
        .priority(priority)
        .express(true)
        .await
        .map_err(|e| ClusterError::zenoh(format!("declaring a publisher on {key}"), e))
}

/// The hello, clock, epoch and start-report queryables, answering other shards only.
async fn declare_queryables(
    session: &Session,
    keys: &Keys,
    me: u32,
    shared: &Arc<Shared>,
) -> Result<Vec<Queryable<()>>, ClusterError> {
    type Answer = fn(&Shared, &Query) -> Option<Vec<u8>>;
    let answers: [(String, Answer); 4] = [
        (Keys::hello(me), |s, _| encode("hello", &*lock(&s.hello)).ok()),
        (keys.of("clock", me), answer_clock),
        (keys.epoch(), |s, _| lock(&s.epoch).as_ref().and_then(|m| encode("epoch", m).ok())),
        (keys.of("started", me), |s, _| lock(&s.started).as_ref().and_then(|m| encode("start", m).ok())),
    ];
    let mut queryables = Vec::new();
    for (key, answer) in answers {
        let (shared, reply_key) = (Arc::clone(shared), key.clone());
        let queryable = session
            .declare_queryable(key.clone())
            .allowed_origin(Locality::Remote)
            .callback(move |query: Query| {
                if let Some(bytes) = answer(&shared, &query) {
                    // A reply that cannot be sent is the requester's loss: it asks again.
                    let _ = query.reply(reply_key.clone(), bytes).wait();
                }
            })
            .await
            .map_err(|e| ClusterError::zenoh(format!("declaring a queryable on {key}"), e))?;
        queryables.push(queryable);
    }
    Ok(queryables)
}

/// A clock probe's reply: `t2` as it arrived, `t3` as the reply leaves.
fn answer_clock(shared: &Shared, query: &Query) -> Option<Vec<u8>> {
    let t2 = unix_ns();
    let Some(t1) = query.payload().and_then(|p| decode::<i64>(&p.to_bytes())) else {
        shared.malformed();
        return None;
    };
    encode("clock reply", &ClockReply { t1, t2, t3: unix_ns() }).ok()
}

/// The other shards' events, and every shard's liveliness.
async fn declare_subscribers(
    session: &Session,
    keys: &Keys,
    shared: &Arc<Shared>,
) -> Result<Vec<Subscriber<()>>, ClusterError> {
    let on_event = Arc::clone(shared);
    let events = session
        .declare_subscriber(keys.of("event", "*"))
        .allowed_origin(Locality::Remote)
        .callback(move |sample: Sample| receive_event(&on_event, &sample))
        .await
        .map_err(|e| ClusterError::zenoh("subscribing to events", e))?;
    let on_alive = Arc::clone(shared);
    let alive = session
        .liveliness()
        .declare_subscriber(keys.of("alive", "*"))
        .history(true)
        .callback(move |sample: Sample| liveliness_changed(&on_alive, &sample))
        .await
        .map_err(|e| ClusterError::zenoh("subscribing to liveliness", e))?;
    Ok(vec![events, alive])
}

fn receive_event(shared: &Shared, sample: &Sample) {
    let sender = shard_of(sample.key_expr().as_str());
    match decode::<Event>(&sample.payload().to_bytes()) {
        Some(event) if sender == Some(event_shard(&event)) => {
            let _ = shared.notices.send(Notice::Event(event));
        }
        _ => shared.malformed(),
    }
}

fn event_shard(event: &Event) -> u32 {
    match event {
        Event::HoldAll { from_shard, .. } | Event::Command { from_shard, .. } => *from_shard,
    }
}

fn liveliness_changed(shared: &Shared, sample: &Sample) {
    let at_unix_ns = unix_ns();
    let me = lock(&shared.hello).shard;
    let Some(shard) = shard_of(sample.key_expr().as_str()).filter(|k| *k != me) else { return };
    let mut alive = lock(&shared.alive);
    match sample.kind() {
        SampleKind::Put => {
            alive.insert(shard);
        }
        SampleKind::Delete => {
            if alive.remove(&shard) {
                let _ = shared.notices.send(Notice::Lost { shard, at_unix_ns });
            }
        }
    }
}
