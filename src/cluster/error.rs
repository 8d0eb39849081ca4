//! What can go wrong when shards join, wait for each other, agree on time or talk.

/// A cluster operation that failed; every message names the shard, its locator or the value,
/// and what is allowed.
#[derive(Debug, thiserror::Error)]
pub enum ClusterError {
    /// `--shard` is not `K/N` with 1 ≤ K ≤ N ≤ 64.
    #[error("--shard {text:?}: {reason}")]
    Shard {
        /// The text given.
        text: String,
        /// What is wrong and what is allowed.
        reason: String,
    },
    /// `--shard K/N` does not match the mission's `[cluster]` (one endpoint per shard) or its
    /// vehicles (every shard flies at least one).
    #[error("--shard {shard}: {reason}")]
    Mismatch {
        /// The shard, as `K/N`.
        shard: String,
        /// What disagrees.
        reason: String,
    },
    /// Zenoh refused an operation (a listener's port in use, a bad locator, a closed session).
    #[error("{what}: {message}")]
    Zenoh {
        /// What was being done, naming the endpoint or key expression.
        what: String,
        /// Zenoh's message.
        message: String,
    },
    /// Some shards did not answer within the wait.
    #[error("{} not heard from within {timeout_s:.1} s", listing(missing))]
    NotHeard {
        /// The silent shards (from 1) with the locator each was expected on.
        missing: Vec<(u32, String)>,
        /// How long the shard waited, s.
        timeout_s: f64,
    },
    /// A shard answered for another mission file (or another split of this one).
    #[error("shard {shard} ({locator}) flies another mission: {reason}; every shard must be started with the same mission file and the same N of --shard K/N")]
    OtherMission {
        /// The shard that answered.
        shard: u32,
        /// Its locator, as in `[cluster] endpoints`.
        locator: String,
        /// What differs (the digests, or N).
        reason: String,
    },
    /// Another shard's clock is too far from this one's.
    #[error("shard {shard} ({locator}): clock offset {offset_ms:+.3} ms (round trip {round_trip_ms:.3} ms) beyond cluster.max_clock_offset_ms = {max_ms} ms; synchronise the machines' clocks (chrony or PTP) before flying")]
    ClockOffset {
        /// The other shard.
        shard: u32,
        /// Its locator.
        locator: String,
        /// Its clock minus this shard's, ms.
        offset_ms: f64,
        /// The round trip of the sample the offset came from, ms.
        round_trip_ms: f64,
        /// The bound, ms.
        max_ms: f64,
    },
    /// The epoch shard 1 proposed had passed when it arrived: this shard would start late.
    #[error("the epoch shard 1 proposed passed {late_ms:.1} ms before this shard received it (shard 1 proposes it {lead_ms:.0} ms ahead); start every shard within cluster.ready_timeout_s of the others")]
    EpochPassed {
        /// How long before its arrival the epoch was, ms.
        late_ms: f64,
        /// How far ahead shard 1 proposes it, ms.
        lead_ms: f64,
    },
    /// A message of this shard could not be encoded.
    #[error("cannot encode {what}: {message}")]
    Encode {
        /// The message.
        what: &'static str,
        /// serde_json's message.
        message: String,
    },
}

/// `shard 3 (tcp/127.0.0.1:7449)` or `shards 2 (…), 3 (…)`.
fn listing(missing: &[(u32, String)]) -> String {
    let each: Vec<String> = missing.iter().map(|(k, locator)| format!("{k} ({locator})")).collect();
    let noun = if missing.len() == 1 { "shard" } else { "shards" };
    format!("{noun} {}", each.join(", "))
}

impl ClusterError {
    /// A Zenoh error while doing `what`.
    pub(crate) fn zenoh(what: impl Into<String>, error: impl std::fmt::Display) -> ClusterError {
        ClusterError::Zenoh { what: what.into(), message: error.to_string() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn silent_shards_are_named_with_their_locators() {
        let one = ClusterError::NotHeard { missing: vec![(3, "tcp/127.0.0.1:7449".into())], timeout_s: 5.0 };
        assert_eq!(one.to_string(), "shard 3 (tcp/127.0.0.1:7449) not heard from within 5.0 s");
        let two =
            ClusterError::NotHeard { missing: vec![(2, "tcp/a:1".into()), (4, "tcp/b:2".into())], timeout_s: 0.5 };
        assert_eq!(two.to_string(), "shards 2 (tcp/a:1), 4 (tcp/b:2) not heard from within 0.5 s");
    }
}
