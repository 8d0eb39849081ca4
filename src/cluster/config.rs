//! The Zenoh configuration of a shard: peer mode, listening on its own endpoint, connected to
//! every other, multicast and gossip scouting off (the endpoints are all written in the
//! mission); and of an observer, which only connects.

use super::error::ClusterError;
use crate::mission::ClusterSpec;

/// A link that carries nothing for this long is closed and its shard lost, ms (Zenoh's lease,
/// 10 s by default; a keep-alive goes every quarter of it). A killed process's TCP links close
/// at once, far sooner; the lease is for a machine that vanishes (power, cable).
pub const LEASE_MS: u64 = 1000;
/// First and longest wait between attempts to connect to a shard not up yet, ms (Zenoh's
/// defaults are 1 s and 4 s, too slow for shards started together).
const RETRY_MS: (u64, u64) = (50, 500);

/// The Zenoh configuration of a shard (`listen` its endpoint, `connect` the others) or, with
/// `listen` `None`, of an observer that only connects.
pub(crate) fn zenoh_config(spec: &ClusterSpec, listen: Option<&str>) -> Result<zenoh::Config, ClusterError> {
    let others: Vec<&String> = spec.endpoints.iter().filter(|e| Some(e.as_str()) != listen).collect();
    let listen: Vec<&str> = listen.into_iter().collect();
    let settings: [(&str, String); 9] = [
        ("mode", "\"peer\"".into()),
        ("listen/endpoints", serde_json::json!(listen).to_string()),
        ("connect/endpoints", serde_json::json!(others).to_string()),
        ("connect/retry", serde_json::json!({"period_init_ms": RETRY_MS.0, "period_max_ms": RETRY_MS.1, "period_increase_factor": 2.0}).to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        // How long opening waits for connected peers' declarations; peers not up yet are
        // waited for by readiness, not here.
        ("scouting/delay", "200".into()),
        ("transport/link/tx/lease", LEASE_MS.to_string()),
        ("adminspace/enabled", "false".into()),
    ];
    let mut config = zenoh::Config::default();
    for (key, value) in settings {
        config
            .insert_json5(key, &value)
            .map_err(|e| ClusterError::zenoh(format!("Zenoh setting {key} = {value}"), e))?;
    }
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::OnShardLost;

    #[test]
    fn a_shard_listens_on_its_endpoint_and_connects_to_the_others() {
        let endpoints = ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448", "tcp/127.0.0.1:7449"].map(str::to_owned);
        let spec = ClusterSpec {
            endpoints: endpoints.to_vec(),
            max_clock_offset_ms: 5.0,
            on_shard_lost: OnShardLost::HoldAll,
            ready_timeout_s: 10.0,
        };
        let config = zenoh_config(&spec, Some("tcp/127.0.0.1:7448")).unwrap();
        let get = |key: &str| config.get_json(key).unwrap().replace(' ', "");
        assert_eq!(get("mode"), "\"peer\"");
        assert!(get("listen/endpoints").contains("[\"tcp/127.0.0.1:7448\"]"), "{}", get("listen/endpoints"));
        assert!(get("connect/endpoints").contains("[\"tcp/127.0.0.1:7447\",\"tcp/127.0.0.1:7449\"]"));
        assert_eq!(get("scouting/multicast/enabled"), "false");
        assert_eq!(get("scouting/gossip/enabled"), "false");
        assert_eq!(get("transport/link/tx/lease"), "1000");
        let observer = zenoh_config(&spec, None).unwrap();
        let connect = observer.get_json("connect/endpoints").unwrap().replace(' ', "");
        assert!(connect.contains("7447\",\"tcp/127.0.0.1:7448\",\"tcp/127.0.0.1:7449"), "{connect}");
    }
}
