//! The cluster layer between two processes on this machine (feature `cluster`): one-way
//! latency and round trip of a small event (a `Command` of ~100 bytes of JSON), shard 1 to
//! shard 2 and back, ping-pong so that nothing queues; and how soon shard 1 sees shard 2 lost
//! after SIGKILL. On one host both stamp CLOCK_REALTIME, so the one-way latency is the
//! difference of the stamps; RTT/2 is printed beside it.
//!
//! `cargo bench --features cluster --bench cluster` (`-- --messages N --kills K`, defaults
//! 10 000 and 20). It runs itself as the second shard, with `FORMATION_CLUSTER_BENCH_CHILD` set.

use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{bail, Context};
use formation::cluster::{unix_ns, Cluster, Event, MissionDigest, Notice, ShardSpec};
use formation::mission::{ClusterSpec, OnShardLost};
use tokio::sync::mpsc::UnboundedReceiver;

const CHILD_ENV: &str = "FORMATION_CLUSTER_BENCH_CHILD";
const MISSION: &str = "name = \"cluster bench\"\n";

fn spec(endpoints: Vec<String>) -> ClusterSpec {
    ClusterSpec { endpoints, max_clock_offset_ms: 5.0, on_shard_lost: OnShardLost::HoldAll, ready_timeout_s: 20.0 }
}

fn free_endpoints() -> anyhow::Result<Vec<String>> {
    let listeners = [std::net::TcpListener::bind("127.0.0.1:0")?, std::net::TcpListener::bind("127.0.0.1:0")?];
    listeners.iter().map(|l| Ok(format!("tcp/127.0.0.1:{}", l.local_addr()?.port()))).collect()
}

fn spawn_child(endpoints: &[String]) -> anyhow::Result<Child> {
    Command::new(std::env::current_exe()?)
        .env(CHILD_ENV, endpoints.join(","))
        .stdout(Stdio::null())
        .spawn()
        .context("running the bench as shard 2")
}

/// Shard 2: echoes every command back, its word replaced by the instant it arrived.
async fn child(endpoints: String) -> anyhow::Result<()> {
    let spec = spec(endpoints.split(',').map(str::to_owned).collect());
    let mut cluster = Cluster::join(&spec, "2/2".parse()?, &MissionDigest::of_text(MISSION)).await?;
    let mut notices = cluster.take_notices().context("notices")?;
    cluster.announce_ready(&[2]);
    cluster.wait_all_ready(Duration::from_secs(20)).await?;
    while let Some(notice) = notices.recv().await {
        let arrived = unix_ns();
        match notice {
            Notice::Event(Event::Command { at_unix_ns, ramp_s, .. }) => {
                let echo = Event::Command { word: arrived.to_string(), from_shard: 2, at_unix_ns, ramp_s };
                cluster.broadcast(&echo).await?;
            }
            Notice::Lost { .. } => return Ok(()),
            Notice::Event(_) => {}
        }
    }
    Ok(())
}

/// Shard 1 and a freshly spawned shard 2, both ready.
async fn pair() -> anyhow::Result<(Cluster, UnboundedReceiver<Notice>, Child)> {
    let endpoints = free_endpoints()?;
    let shard: ShardSpec = "1/2".parse()?;
    let mut cluster = Cluster::join(&spec(endpoints.clone()), shard, &MissionDigest::of_text(MISSION)).await?;
    let notices = cluster.take_notices().context("notices")?;
    let child = spawn_child(&endpoints)?;
    cluster.announce_ready(&[1]);
    cluster.wait_all_ready(Duration::from_secs(20)).await?;
    while cluster.alive().is_empty() {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    Ok((cluster, notices, child))
}

/// p50, p99 and max of `values`, in µs from ns.
fn summary(name: &str, values: &mut [i64]) {
    values.sort_unstable();
    let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize] as f64 * 1e-3;
    let mean = values.iter().sum::<i64>() as f64 / values.len() as f64 * 1e-3;
    let sd = (values.iter().map(|v| (*v as f64 * 1e-3 - mean).powi(2)).sum::<f64>() / values.len() as f64).sqrt();
    println!(
        "{name:<10} p50 {:8.1} µs  p99 {:8.1} µs  max {:8.1} µs  mean {mean:8.1} µs  jitter (sd) {sd:7.1} µs",
        at(0.5),
        at(0.99),
        at(1.0)
    );
}

async fn latency(messages: usize) -> anyhow::Result<()> {
    let (cluster, mut notices, mut child) = pair().await?;
    let (mut one_way, mut back, mut half_rtt) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..messages + 100 {
        let sent = unix_ns();
        let event = Event::Command { word: "bench".into(), from_shard: 1, at_unix_ns: sent, ramp_s: 1.0 };
        cluster.broadcast(&event).await?;
        let notice = tokio::time::timeout(Duration::from_secs(5), notices.recv()).await?;
        let returned = unix_ns();
        let Some(Notice::Event(Event::Command { word, at_unix_ns, .. })) = notice else { bail!("{notice:?}") };
        if at_unix_ns != sent {
            bail!("echo of {at_unix_ns}, expected {sent}");
        }
        // The first hundred warm the path (routing tables, allocations) and are not counted.
        if i >= 100 {
            let arrived: i64 = word.parse()?;
            one_way.push(arrived - sent);
            back.push(returned - arrived);
            half_rtt.push((returned - sent) / 2);
        }
    }
    println!("{messages} events shard 1 → shard 2 → shard 1, two processes on this machine:");
    summary("one-way", &mut one_way);
    summary("way back", &mut back);
    summary("RTT/2", &mut half_rtt);
    child.kill()?;
    child.wait()?;
    Ok(())
}

async fn kills(count: usize) -> anyhow::Result<()> {
    let mut seen = Vec::new();
    for _ in 0..count {
        let (_cluster, mut notices, mut child) = pair().await?;
        let killed = unix_ns();
        child.kill()?;
        let notice = tokio::time::timeout(Duration::from_secs(15), notices.recv()).await?;
        child.wait()?;
        let Some(Notice::Lost { shard: 2, at_unix_ns }) = notice else { bail!("{notice:?}") };
        seen.push(at_unix_ns - killed);
    }
    println!("{count} shard processes killed with SIGKILL, seen lost by the other after:");
    summary("lost", &mut seen);
    Ok(())
}

fn argument(name: &str, default: usize) -> anyhow::Result<usize> {
    let args: Vec<String> = std::env::args().collect();
    match args.iter().position(|a| a == name) {
        Some(i) => args
            .get(i + 1)
            .context("a number after it")?
            .parse()
            .with_context(|| format!("{name} takes a whole number")),
        None => Ok(default),
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    if let Ok(endpoints) = std::env::var(CHILD_ENV) {
        return child(endpoints).await;
    }
    latency(argument("--messages", 10_000)?).await?;
    kills(argument("--kills", 20)?).await
}
