//! The cluster layer over real Zenoh sessions on loopback ports (feature `cluster`): 2 and 4
//! shards ready, one epoch, clocks within 1 ms of each other on one host, a failsafe heard by
//! every other shard, status gathered, a shard of another mission and an absent shard
//! refused by name, and a shard process killed with SIGKILL seen lost within 0.2 s.
//!
//! Run with `cargo test --features cluster --test cluster`.

use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use formation::cluster::{
    unix_ns, Cluster, ClusterError, Event, MissionDigest, Notice, ShardSpec, StatusWatch, VehicleStatus,
};
use formation::mission::{ClusterSpec, OnShardLost};
use tokio::sync::mpsc::UnboundedReceiver;

/// The environment variable that makes this test binary a child shard: the endpoints,
/// comma-separated; the child is shard 2 of them.
const CHILD_ENV: &str = "FORMATION_CLUSTER_CHILD";
/// The mission text every shard of these tests flies (only its digest matters here).
const MISSION: &str = "name = \"cluster test\"\n";

/// `n` loopback TCP endpoints on ports the OS just handed out (bound, then released).
fn free_endpoints(n: usize) -> Vec<String> {
    let listeners: Vec<std::net::TcpListener> =
        (0..n).map(|_| std::net::TcpListener::bind("127.0.0.1:0").expect("a free port")).collect();
    listeners.iter().map(|l| format!("tcp/127.0.0.1:{}", l.local_addr().unwrap().port())).collect()
}

fn spec(endpoints: Vec<String>) -> ClusterSpec {
    ClusterSpec { endpoints, max_clock_offset_ms: 1.0, on_shard_lost: OnShardLost::HoldAll, ready_timeout_s: 10.0 }
}

fn shard(index: u32, count: u32) -> ShardSpec {
    format!("{index}/{count}").parse().unwrap()
}

/// Every shard of `spec` joined, concurrently, in shard order.
async fn join_all(spec: &ClusterSpec, digest: &MissionDigest) -> Vec<Cluster> {
    let count = spec.endpoints.len() as u32;
    let joins: Vec<_> = (1..=count)
        .map(|k| {
            let (spec, digest) = (spec.clone(), digest.clone());
            tokio::spawn(async move { Cluster::join(&spec, shard(k, count), &digest).await })
        })
        .collect();
    let mut shards = Vec::new();
    for join in joins {
        shards.push(join.await.unwrap().expect("shard joins"));
    }
    shards
}

/// The next notice within `timeout`, or `None`.
async fn next_notice(rx: &mut UnboundedReceiver<Notice>, timeout: Duration) -> Option<Notice> {
    tokio::time::timeout(timeout, rx.recv()).await.ok().flatten()
}

/// Every shard ready, clocks checked and one epoch, concurrently as separate daemons would;
/// then each starts at the epoch and reports it. The start skew is returned, ns.
async fn start_together(shards: &[std::sync::Arc<Cluster>]) -> (Vec<i64>, i64) {
    let tasks: Vec<_> = shards
        .iter()
        .map(|cluster| {
            let cluster = std::sync::Arc::clone(cluster);
            tokio::spawn(async move {
                let ready = cluster.wait_all_ready(Duration::from_secs(10)).await.expect("all ready");
                assert_eq!(ready.len(), cluster.shard().count as usize - 1);
                for (k, other) in &ready {
                    assert_eq!(other.vehicles, [*k as u8 * 10], "shard {k}'s vehicles");
                }
                let offsets = cluster.check_clocks().await.expect("clocks agree");
                for (k, offset) in &offsets {
                    assert!(offset.offset_ms.abs() < 1.0, "shard {k}: {offset:?}");
                    assert_eq!(offset.samples, 8, "shard {k}: {offset:?}");
                }
                let epoch = cluster.epoch().await.expect("an epoch");
                let wait = Duration::from_nanos((epoch - unix_ns()).max(0) as u64);
                tokio::time::sleep(wait).await;
                cluster.report_started(unix_ns());
                epoch
            })
        })
        .collect();
    let mut epochs = Vec::new();
    for task in tasks {
        epochs.push(task.await.unwrap());
    }
    let reports = shards[0].start_reports(Duration::from_secs(5)).await.expect("every start reported");
    let (min, max) = (reports.values().min().unwrap(), reports.values().max().unwrap());
    (epochs, max - min)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn four_shards_start_on_one_epoch_and_all_hear_a_failsafe() {
    let digest = MissionDigest::of_text(MISSION);
    let spec = spec(free_endpoints(4));
    let mut shards = join_all(&spec, &digest).await;
    let mut notices: Vec<_> = shards.iter_mut().map(|c| c.take_notices().unwrap()).collect();
    for cluster in &shards {
        cluster.announce_ready(&[cluster.shard().index as u8 * 10]);
    }
    let shards: Vec<_> = shards.into_iter().map(std::sync::Arc::new).collect();
    let (epochs, skew_ns) = start_together(&shards).await;
    assert!(epochs.iter().all(|e| *e == epochs[0]), "one epoch: {epochs:?}");
    println!("start skew of 4 shards: {:.3} ms", skew_ns as f64 * 1e-6);
    assert!(skew_ns < 20_000_000, "start skew {skew_ns} ns");

    let sent = shards[2].hold_all("vehicle 30: position error 2.3 m").await.unwrap();
    assert_eq!(sent, Event::HoldAll { from_shard: 3, reason: "vehicle 30: position error 2.3 m".into() });
    for (k, rx) in notices.iter_mut().enumerate() {
        let heard = next_notice(rx, Duration::from_millis(500)).await;
        if k == 2 {
            assert_eq!(heard, None, "a shard does not hear its own event");
        } else {
            assert_eq!(heard, Some(Notice::Event(sent.clone())), "shard {}", k + 1);
        }
    }
    for cluster in &shards {
        assert_eq!(cluster.malformed(), 0);
        assert_eq!(cluster.alive().len(), 3);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_shards_share_commands_and_status_with_an_observer() {
    let digest = MissionDigest::of_text(MISSION);
    let spec = spec(free_endpoints(2));
    let mut shards = join_all(&spec, &digest).await;
    let mut second = shards[1].take_notices().unwrap();
    shards[0].announce_ready(&[1, 2]);
    shards[1].announce_ready(&[3]);
    let ready = shards[0].wait_all_ready(Duration::from_secs(10)).await.unwrap();
    assert_eq!(ready[&2].vehicles, [3]);

    let before = unix_ns();
    let command = shards[0].command("pause", 1.25).await.unwrap();
    let Event::Command { ref word, from_shard: 1, at_unix_ns, ramp_s } = command else { panic!("{command:?}") };
    assert_eq!((word.as_str(), ramp_s), ("pause", 1.25));
    let ahead_ms = (at_unix_ns - before) as f64 * 1e-6;
    assert!((50.0..60.0).contains(&ahead_ms), "applied {ahead_ms} ms ahead");
    assert_eq!(next_notice(&mut second, Duration::from_millis(500)).await, Some(Notice::Event(command)));
    assert!(unix_ns() < at_unix_ns, "heard before the instant it applies from");

    let watch = shards[0].watch_status().await.unwrap();
    let observer = StatusWatch::connect(&spec, &digest).await.unwrap();
    let vehicle = VehicleStatus {
        id: 3,
        phase: "mission".into(),
        mode: "offboard".into(),
        telemetry_age_s: 0.02,
        position_error_m: 0.12,
        position_enu_m: [1.0, 2.0, 3.0],
    };
    let heard = |watch: &StatusWatch| watch.latest().get(&2).map(|s| s.vehicles.clone());
    let deadline = Instant::now() + Duration::from_secs(5);
    while heard(&watch).is_none() || heard(&observer).is_none() {
        assert!(Instant::now() < deadline, "status not heard within 5 s");
        shards[1].publish_status(vec![vehicle.clone()]).await.unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(heard(&watch), Some(vec![vehicle.clone()]));
    assert_eq!(heard(&observer), Some(vec![vehicle]));
    assert!(!watch.latest().contains_key(&1), "shard 1 published nothing");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_shard_of_another_mission_is_refused_by_name() {
    let spec = spec(free_endpoints(2));
    let ours = Cluster::join(&spec, shard(1, 2), &MissionDigest::of_text(MISSION)).await.unwrap();
    let theirs = MissionDigest::of_text("name = \"another\"\n");
    let other = Cluster::join(&spec, shard(2, 2), &theirs).await.unwrap();
    other.announce_ready(&[2]);
    let started = Instant::now();
    let refused = ours.wait_all_ready(Duration::from_secs(10)).await.unwrap_err();
    assert!(started.elapsed() < Duration::from_secs(5), "refused at once, not at the timeout");
    let message = refused.to_string();
    assert!(matches!(refused, ClusterError::OtherMission { shard: 2, .. }), "{message}");
    assert!(message.contains(&format!("shard 2 ({})", spec.endpoints[1])), "{message}");
    assert!(message.contains(&format!("its mission digest is {theirs}")), "{message}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn absent_shards_are_named_with_their_locators_at_the_timeout() {
    let spec = spec(free_endpoints(3));
    let alone = Cluster::join(&spec, shard(1, 3), &MissionDigest::of_text(MISSION)).await.unwrap();
    let started = Instant::now();
    let refused = alone.wait_all_ready(Duration::from_millis(500)).await.unwrap_err();
    let waited = started.elapsed();
    assert!(waited >= Duration::from_millis(500) && waited < Duration::from_millis(1500), "{waited:?}");
    let expected = format!("shards 2 ({}), 3 ({}) not heard from within 0.5 s", spec.endpoints[1], spec.endpoints[2]);
    assert_eq!(refused.to_string(), expected);
    // Shard 1 is up but proposes no epoch until its own `epoch()`: shard 2 waits for it no
    // longer than cluster.ready_timeout_s.
    let impatient = ClusterSpec { ready_timeout_s: 0.3, ..spec.clone() };
    let second = Cluster::join(&impatient, shard(2, 3), &MissionDigest::of_text(MISSION)).await.unwrap();
    let refused = second.epoch().await.unwrap_err();
    assert_eq!(refused.to_string(), format!("shard 1 ({}) not heard from within 0.3 s", spec.endpoints[0]));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_shard_killed_is_seen_lost_within_a_fifth_of_a_second() {
    let digest = MissionDigest::of_text(MISSION);
    let spec = spec(free_endpoints(2));
    let mut parent = Cluster::join(&spec, shard(1, 2), &digest).await.unwrap();
    let mut notices = parent.take_notices().unwrap();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--ignored", "--exact", "child_shard", "--nocapture"])
        .env(CHILD_ENV, spec.endpoints.join(","))
        .stdout(Stdio::null())
        .spawn()
        .expect("the test binary runs as a child shard");
    parent.announce_ready(&[1]);
    let ready = parent.wait_all_ready(Duration::from_secs(20)).await;
    let deadline = Instant::now() + Duration::from_secs(5);
    while parent.alive().is_empty() && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    if ready.is_err() || parent.alive().is_empty() {
        let _ = child.kill();
        panic!("the child shard never became ready: {ready:?}");
    }
    let killed = unix_ns();
    child.kill().expect("SIGKILL");
    let notice = next_notice(&mut notices, Duration::from_secs(5)).await;
    let _ = child.wait();
    let Some(Notice::Lost { shard: 2, at_unix_ns }) = notice else { panic!("no loss seen: {notice:?}") };
    let after_ms = (at_unix_ns - killed) as f64 * 1e-6;
    println!("shard 2 seen lost {after_ms:.1} ms after SIGKILL");
    assert!((0.0..200.0).contains(&after_ms), "seen lost {after_ms} ms after SIGKILL");
    assert!(parent.alive().is_empty());
}

/// Shard 2 of the endpoints in `FORMATION_CLUSTER_CHILD`, for
/// `a_shard_killed_is_seen_lost_within_a_fifth_of_a_second`, which runs this binary as
/// `--ignored --exact child_shard` and kills it; it leaves by itself after 30 s.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a child process of a_shard_killed_is_seen_lost_within_a_fifth_of_a_second"]
async fn child_shard() {
    let endpoints = std::env::var(CHILD_ENV).expect("run as a child shard, with FORMATION_CLUSTER_CHILD set");
    let spec = spec(endpoints.split(',').map(str::to_owned).collect());
    let cluster = Cluster::join(&spec, shard(2, 2), &MissionDigest::of_text(MISSION)).await.unwrap();
    cluster.announce_ready(&[2]);
    let ready: BTreeMap<_, _> = cluster.wait_all_ready(Duration::from_secs(20)).await.unwrap();
    assert!(ready.contains_key(&1));
    tokio::time::sleep(Duration::from_secs(30)).await;
}
