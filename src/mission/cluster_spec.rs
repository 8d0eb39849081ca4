//! `[cluster]`: how the shards of one mission find each other when `fly --shard K/N` splits its
//! vehicles between processes (docs/CLUSTER.md). Parsed in every build, so one mission file
//! serves a binary built with or without the `cluster` feature; only a binary with it joins.

/// What the other shards do when one of them is lost (`cluster.on_shard_lost`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OnShardLost {
    /// Every shard puts its vehicles in HOLD and the mission stops (the default): the lost
    /// shard's vehicles fly their last setpoint open loop, so the formation's shape is no
    /// longer certified.
    #[default]
    HoldAll,
    /// The other shards fly on; the lost shard's vehicles are its autopilots' failsafe's.
    Continue,
}
formation_physics::named_enum!(OnShardLost { HoldAll => "hold-all", Continue => "continue" });

/// `cluster.max_clock_offset_ms` unless the mission says otherwise, ms. On one host every
/// shard reads the same clock, and the measured offset is the round trip's asymmetry, well
/// under 1 ms even loaded; between machines chrony on a LAN holds well under 1 ms. 5 ms is a
/// start skew of 1 cm at 2 m/s, and refuses a machine whose clock is not synchronised at all
/// (such clocks differ by tens of milliseconds to seconds).
pub const DEFAULT_MAX_CLOCK_OFFSET_MS: f64 = 5.0;
/// The largest `cluster.max_clock_offset_ms` accepted, ms: a second of skew between shards is
/// metres of formation error, never a formation.
pub const MAX_CLOCK_OFFSET_MS: f64 = 1000.0;
/// `cluster.ready_timeout_s` unless the mission says otherwise, s: shards started together
/// by a script are all ready within a second; ten leaves room for a slower machine.
pub const DEFAULT_READY_TIMEOUT_S: f64 = 10.0;
/// The largest `cluster.ready_timeout_s` accepted, s (as every lifecycle wait of `fly`).
pub const MAX_READY_TIMEOUT_S: f64 = 600.0;
/// The most shards a mission may be split into (`--shard K/N` refuses N beyond it).
pub const MAX_SHARDS: usize = 64;
/// The form of a shard's endpoint, for messages.
pub const LOCATOR_FORM: &str =
    "a Zenoh TCP locator tcp/HOST:PORT with an IP address or a host name and a port from 1 to 65535, such as \"tcp/127.0.0.1:7447\" or \"tcp/[::1]:7447\"";

/// The shards of a mission (`[cluster]`), validated.
#[derive(Debug, Clone, PartialEq)]
pub struct ClusterSpec {
    /// One Zenoh locator per shard, in shard order: shard `K` (from 1) listens on the `K`-th
    /// and connects to every other. Each is `tcp/HOST:PORT`; no two alike.
    pub endpoints: Vec<String>,
    /// The largest clock offset between this shard and another it starts with, ms, in
    /// (0, [`MAX_CLOCK_OFFSET_MS`]].
    pub max_clock_offset_ms: f64,
    /// What the other shards do when one is lost.
    pub on_shard_lost: OnShardLost,
    /// How long a shard waits for every other to be ready, s, in (0, [`MAX_READY_TIMEOUT_S`]].
    pub ready_timeout_s: f64,
}

/// Checks that `text` is `tcp/HOST:PORT`; the reason says what is allowed. Nothing is
/// resolved: Zenoh resolves a host name when it connects.
pub fn check_locator(text: &str) -> Result<(), String> {
    let Some(address) = text.strip_prefix("tcp/") else {
        return Err(format!("expected {LOCATOR_FORM} (only the TCP transport is built in)"));
    };
    if address.parse::<std::net::SocketAddr>().is_ok_and(|a| a.port() != 0) {
        return Ok(());
    }
    let Some((host, port)) = address.rsplit_once(':') else {
        return Err(format!("no port: expected {LOCATOR_FORM}"));
    };
    let host_ok = !host.is_empty()
        && host.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '.')
        && !host.starts_with(['-', '.']);
    if !host_ok {
        return Err(format!("host {host:?} is not an IP address or a host name: expected {LOCATOR_FORM}"));
    }
    match port.parse::<u16>() {
        Ok(p) if p != 0 => Ok(()),
        _ => Err(format!("port {port:?} is not from 1 to 65535: expected {LOCATOR_FORM}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locators_are_tcp_host_and_port() {
        for good in ["tcp/127.0.0.1:7447", "tcp/[::1]:7448", "tcp/shard-2.local:7449", "tcp/localhost:1"] {
            assert_eq!(check_locator(good), Ok(()), "{good}");
        }
        for (bad, says) in [
            ("udp/127.0.0.1:7447", "only the TCP transport"),
            ("127.0.0.1:7447", "only the TCP transport"),
            ("tcp/127.0.0.1", "no port"),
            ("tcp/127.0.0.1:0", "port \"0\""),
            ("tcp/127.0.0.1:70000", "port \"70000\""),
            ("tcp/:7447", "host \"\""),
            ("tcp/a b:7447", "host \"a b\""),
        ] {
            let reason = check_locator(bad).expect_err(bad);
            assert!(reason.contains(says), "{bad}: {reason}");
            assert!(reason.contains("tcp/HOST:PORT"), "{bad}: {reason}");
        }
    }

    #[test]
    fn on_shard_lost_reads_its_two_words() {
        assert_eq!("hold-all".parse::<OnShardLost>().ok(), Some(OnShardLost::HoldAll));
        assert_eq!("continue".parse::<OnShardLost>().ok(), Some(OnShardLost::Continue));
        assert!("land".parse::<OnShardLost>().is_err());
    }
}
