//! More than 2^16 hostile datagrams at one vehicle over real UDP: the vehicle keeps every
//! total in u64 (snapshots, the run's statistics) and SYS_STATUS carries them modulo 2^16.

mod common;

use std::time::{Duration, Instant};

use common::*;
use formation_sitl::codec::DropReason;
use formation_sitl::world::start;
use mavlink::dialects::common::MavMessage;

const SECOND: Duration = Duration::from_secs(1);
/// More than a u16 holds.
const DATAGRAMS: u64 = 70_000;
/// Datagrams in flight at most: Linux's default 208 KiB receive buffer holds about 300 of
/// them (each costs an skb of some 700 bytes), so none is lost before the vehicle counts it.
const WINDOW: u64 = 150;
/// Datagrams sent at once.
const BURST: u64 = 50;

#[tokio::test]
async fn drop_totals_pass_two_to_the_sixteen_and_sys_status_wraps() {
    let world = start(config(1)).await.expect("world starts");
    let mut client = Client::greeted(world.addresses[0], 1).await;

    // Byte 0x55 alone: no frame marker, one "garbage" drop per datagram.
    let mut sent = 0u64;
    let counted = |world: &formation_sitl::world::WorldHandle| world.snapshot()[0].counters.get(DropReason::Garbage);
    while sent < DATAGRAMS {
        for _ in 0..BURST {
            client.send_bytes(&[0x55]).await;
        }
        sent += BURST;
        // Flow control: wait (bounded) until the vehicle has counted all but a window.
        let deadline = Instant::now() + 5 * SECOND;
        while counted(&world) + WINDOW < sent {
            assert!(Instant::now() < deadline, "the vehicle counted {} of {sent}", counted(&world));
            tokio::task::yield_now().await;
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    }
    let snapshot = wait_snapshot(&world, 0, 5 * SECOND, |s| s.counters.get(DropReason::Garbage) >= DATAGRAMS)
        .await
        .expect("every datagram counted");
    let total = snapshot.counters.total();
    assert_eq!(total, DATAGRAMS, "{}", snapshot.counters);

    // SYS_STATUS (5 Hz): the totals modulo 2^16.
    client.clear();
    let status = client
        .wait_for(2 * SECOND, |r| match &r.message {
            MavMessage::SYS_STATUS(s) => Some(s.clone()),
            _ => None,
        })
        .await
        .expect("SYS_STATUS");
    assert_eq!(u64::from(status.errors_comm), DATAGRAMS % 65_536);
    assert_eq!(u64::from(status.errors_count2), DATAGRAMS % 65_536, "garbage is counted in errors_count2");
    assert!(status.drop_rate_comm > 9_990, "nearly everything received was dropped: {}", status.drop_rate_comm);

    world.shutdown();
    let stats = world.join().await.expect("clean end");
    let counters = stats.vehicles[0].counters;
    assert_eq!(counters.get(DropReason::Garbage), DATAGRAMS);
    assert!(counters.to_string().contains("dropped 70000 (garbage 70000, truncated 0"), "{counters}");
}
