//! What shards say to each other: the key expressions, the messages (JSON, small and rare
//! enough that serde_json's few microseconds per message do not matter), the mission digest
//! and the Unix clock they are stamped with.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::error::ClusterError;

/// A mission file's identity: the first 64 bits of the SHA-256 of its text, in hex. Shards of
/// one formation must fly the same file byte for byte; two missions' shards never mix, since
/// every key but `formation/hello/*` is under `formation/<digest>/`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct MissionDigest(String);

impl MissionDigest {
    /// The digest of a mission file's text, as read (not as parsed: a comment changed is
    /// another mission, on purpose, so that every shard provably flies the same file).
    pub fn of_text(text: &str) -> MissionDigest {
        let hash = Sha256::digest(text.as_bytes());
        MissionDigest(hash[..8].iter().map(|b| format!("{b:02x}")).collect())
    }

    /// The 16 hex digits.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for MissionDigest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Now on CLOCK_REALTIME, ns since the Unix epoch (0 for a clock set before 1970, which no
/// synchronised machine has).
pub fn unix_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

/// The key expressions of one formation (docs/CLUSTER.md, "Key expressions").
#[derive(Debug, Clone)]
pub(crate) struct Keys {
    root: String,
}

impl Keys {
    pub(crate) fn new(digest: &MissionDigest) -> Keys {
        Keys { root: format!("formation/{digest}") }
    }

    /// `formation/hello/<K>`: shard `K`'s [`Hello`], outside the digest so that a shard of
    /// another mission is heard and refused by name rather than never heard.
    pub(crate) fn hello(shard: u32) -> String {
        format!("formation/hello/{shard}")
    }

    /// `formation/<digest>/<what>/<K>`, `K` a shard or `*`.
    pub(crate) fn of(&self, what: &str, shard: impl std::fmt::Display) -> String {
        format!("{}/{what}/{shard}", self.root)
    }

    /// `formation/<digest>/epoch`, served by shard 1.
    pub(crate) fn epoch(&self) -> String {
        format!("{}/epoch", self.root)
    }
}

/// The shard index at the end of a key expression (`…/3` → 3).
pub(crate) fn shard_of(key: &str) -> Option<u32> {
    key.rsplit('/').next()?.parse().ok()
}

/// A shard's answer to `formation/hello/<K>`, from the moment it joins.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    /// The shard, from 1.
    pub shard: u32,
    /// N of its `--shard K/N`.
    pub shards: u32,
    /// Its mission file's digest.
    pub digest: MissionDigest,
    /// Its vehicles' MAVLink system ids once it announced itself ready; `None` before.
    pub vehicles: Option<Vec<u8>>,
    /// Shard 1's, once ready: its first vehicle's measured start position (ENU, m), the
    /// formation frame's origin before leg 1 for every shard; absent from the others.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub anchor_m: Option<[f64; 3]>,
}

/// Another shard, ready: its vehicles' ids, in mission order.
#[derive(Debug, Clone, PartialEq)]
pub struct Ready {
    /// The shard, from 1.
    pub shard: u32,
    /// Its vehicles' MAVLink system ids.
    pub vehicles: Vec<u8>,
    /// Shard 1's first vehicle's measured start position (ENU, m); `None` from the others.
    pub anchor_m: Option<[f64; 3]>,
}

/// A formation-wide event, sent to every other shard.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Event {
    /// A failsafe: every shard puts its vehicles in HOLD and stops its mission.
    HoldAll {
        /// The shard whose failsafe triggered.
        from_shard: u32,
        /// Why, for the operator (`vehicle 4: position error 2.3 m`).
        reason: String,
    },
    /// An operator's command (`pause`, `resume`, `land`, `return`, `next`, `hold`, as the
    /// operator's socket words them) that every shard applies from the same instant.
    Command {
        /// The command word.
        word: String,
        /// The shard the operator asked.
        from_shard: u32,
        /// When every shard applies it, ns on CLOCK_REALTIME: [`super::COMMAND_LEAD_MS`] after
        /// the asked shard received it.
        at_unix_ns: i64,
        /// The full ramp of the mission clock (rate 1 to 0) every shard flies it with, s: one
        /// length for the formation, or the shards' mission clocks would part.
        ramp_s: f64,
    },
}

/// What the notices receiver of a [`super::Cluster`] yields.
#[derive(Debug, Clone, PartialEq)]
pub enum Notice {
    /// An event another shard sent.
    Event(Event),
    /// Shard `shard`'s liveliness token went away (its process died, its links closed, or
    /// its lease expired), at `at_unix_ns` on this shard's clock.
    Lost {
        /// The lost shard, from 1.
        shard: u32,
        /// When this shard saw it, ns on CLOCK_REALTIME.
        at_unix_ns: i64,
    },
}

/// One vehicle's status, as a shard publishes it: the daemon's own record of it.
pub use crate::daemon::shard::VehicleNow as VehicleStatus;

/// One shard's status: its vehicles', stamped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardStatus {
    /// The shard, from 1.
    pub shard: u32,
    /// When it was published, ns on the publishing shard's CLOCK_REALTIME.
    pub at_unix_ns: i64,
    /// Its vehicles, in mission order.
    pub vehicles: Vec<VehicleStatus>,
}

/// The epoch shard 1 proposed: t = 0 of the mission, ns on CLOCK_REALTIME.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct EpochMessage {
    pub(crate) epoch_unix_ns: i64,
}

/// When a shard actually started its mission clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct StartedMessage {
    pub(crate) shard: u32,
    pub(crate) started_unix_ns: i64,
}

/// A clock probe's reply: the requester's send stamp echoed, the replier's receive and send
/// stamps, ns on their CLOCK_REALTIME.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct ClockReply {
    pub(crate) t1: i64,
    pub(crate) t2: i64,
    pub(crate) t3: i64,
}

/// `value` as JSON.
pub(crate) fn encode<T: Serialize>(what: &'static str, value: &T) -> Result<Vec<u8>, ClusterError> {
    serde_json::to_vec(value).map_err(|e| ClusterError::Encode { what, message: e.to_string() })
}

/// A message from JSON; `None` for anything else (the caller counts it as malformed).
pub(crate) fn decode<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> Option<T> {
    serde_json::from_slice(bytes).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_digest_is_sixteen_hex_digits_of_the_text() {
        let a = MissionDigest::of_text("name = \"a\"\n");
        assert_eq!(a.as_str().len(), 16);
        assert!(a.as_str().bytes().all(|b| b.is_ascii_hexdigit()));
        assert_eq!(a, MissionDigest::of_text("name = \"a\"\n"));
        assert_ne!(a, MissionDigest::of_text("name = \"a\" # edited\n"));
        // SHA-256 of the empty string begins e3b0c44298fc1c14.
        assert_eq!(MissionDigest::of_text("").as_str(), "e3b0c44298fc1c14");
    }

    #[test]
    fn keys_sit_under_the_digest_and_name_the_shard() {
        let keys = Keys::new(&MissionDigest::of_text(""));
        assert_eq!(keys.of("status", 3), "formation/e3b0c44298fc1c14/status/3");
        assert_eq!(keys.of("event", "*"), "formation/e3b0c44298fc1c14/event/*");
        assert_eq!(keys.epoch(), "formation/e3b0c44298fc1c14/epoch");
        assert_eq!(Keys::hello(2), "formation/hello/2");
        assert_eq!(shard_of("formation/e3b0c44298fc1c14/alive/12"), Some(12));
        assert_eq!(shard_of("formation/x/alive/twelve"), None);
    }

    #[test]
    fn events_round_trip_and_junk_is_refused() {
        let events = [
            Event::HoldAll { from_shard: 2, reason: "vehicle 4: position error 2.3 m".into() },
            Event::Command { word: "pause".into(), from_shard: 1, at_unix_ns: 1_766_000_000_000_000_000, ramp_s: 1.25 },
        ];
        for event in events {
            let bytes = encode("event", &event).unwrap();
            assert_eq!(decode::<Event>(&bytes), Some(event));
        }
        let text = br#"{"kind":"hold-all","from_shard":2,"reason":"x"}"#;
        assert!(matches!(decode::<Event>(text), Some(Event::HoldAll { from_shard: 2, .. })));
        // The form docs/CLUSTER.md shows, field for field.
        let text = br#"{"kind":"command","word":"pause","from_shard":1,"at_unix_ns":1766400000050000000,"ramp_s":1.2}"#;
        let command =
            Event::Command { word: "pause".into(), from_shard: 1, at_unix_ns: 1_766_400_000_050_000_000, ramp_s: 1.2 };
        assert_eq!(decode::<Event>(text), Some(command.clone()));
        assert_eq!(encode("event", &command).unwrap(), text.to_vec());
        // A command without its ramp is no command: the shards could not agree on its length.
        assert_eq!(decode::<Event>(br#"{"kind":"command","word":"pause","from_shard":1,"at_unix_ns":1}"#), None);
        assert_eq!(decode::<Event>(b"{\"kind\":\"explode\"}"), None);
        assert_eq!(decode::<Event>(b"\xff\x00"), None);
    }
}
