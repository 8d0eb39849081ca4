//! The second stage for `[cluster]`: its endpoints, one per shard, and its bounds.

use super::{number, Validator, LIFECYCLE_WAIT};
use crate::mission::cluster_spec::{
    check_locator, ClusterSpec, DEFAULT_MAX_CLOCK_OFFSET_MS, DEFAULT_READY_TIMEOUT_S, MAX_CLOCK_OFFSET_MS,
    MAX_READY_TIMEOUT_S, MAX_SHARDS,
};
use crate::mission::schema::RawCluster;
use crate::mission::MissionError;

impl Validator<'_> {
    /// `[cluster]`, if the mission has one; `vehicles` is the mission's vehicle count, since
    /// every shard flies at least one.
    pub(in crate::mission) fn cluster(
        &self,
        raw: Option<&RawCluster>,
        vehicles: usize,
    ) -> Result<Option<ClusterSpec>, MissionError> {
        let Some(raw) = raw else { return Ok(None) };
        let most = MAX_SHARDS.min(vehicles);
        if raw.endpoints.is_empty() || raw.endpoints.len() > most {
            return Err(self.invalid(
                "cluster.endpoints",
                format!("{} endpoints", raw.endpoints.len()),
                format!("one endpoint per shard, from 1 to {most} (at most {MAX_SHARDS} shards, each flying at least one of the {vehicles} vehicles)"),
            ));
        }
        for (k, text) in raw.endpoints.iter().enumerate() {
            let key = format!("cluster.endpoints[{k}]");
            check_locator(text).map_err(|reason| self.invalid(&key, format!("{text:?}"), reason))?;
            if let Some(first) = raw.endpoints[..k].iter().position(|other| other == text) {
                return Err(self.invalid(key, format!("{text:?}"), format!("an endpoint of its own: cluster.endpoints[{first}] is the same, and two shards cannot listen on one")));
            }
        }
        let max_clock_offset_ms = raw.max_clock_offset_ms.unwrap_or(DEFAULT_MAX_CLOCK_OFFSET_MS);
        if !(max_clock_offset_ms > 0.0 && max_clock_offset_ms <= MAX_CLOCK_OFFSET_MS) {
            return Err(self.invalid(
                "cluster.max_clock_offset_ms",
                number(max_clock_offset_ms),
                format!("from 0 (excluded) to {MAX_CLOCK_OFFSET_MS} ms (a second of skew between shards is metres of formation error)"),
            ));
        }
        let ready_timeout_s = self.duration(
            "cluster.ready_timeout_s",
            raw.ready_timeout_s.unwrap_or(DEFAULT_READY_TIMEOUT_S),
            MAX_READY_TIMEOUT_S,
            LIFECYCLE_WAIT,
        )?;
        Ok(Some(ClusterSpec {
            endpoints: raw.endpoints.clone(),
            max_clock_offset_ms,
            on_shard_lost: raw.on_shard_lost,
            ready_timeout_s,
        }))
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use crate::mission::{Mission, MissionError, OnShardLost};

    const PAPER: &str = include_str!("../../../config/paper.toml");

    fn with_cluster(section: &str) -> Result<Mission, MissionError> {
        Mission::parse(&format!("{PAPER}\n[cluster]\n{section}\n"), Path::new("paper.toml"))
    }

    fn refusal(section: &str) -> String {
        with_cluster(section).expect_err(section).to_string()
    }

    #[test]
    fn a_mission_without_cluster_has_none_and_one_with_it_gets_the_defaults() {
        assert_eq!(Mission::parse(PAPER, Path::new("paper.toml")).unwrap().cluster, None);
        let spec =
            with_cluster(r#"endpoints = ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"]"#).unwrap().cluster.unwrap();
        assert_eq!(spec.endpoints, ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"]);
        assert_eq!(spec.max_clock_offset_ms, 5.0);
        assert_eq!(spec.ready_timeout_s, 10.0);
        assert_eq!(spec.on_shard_lost, OnShardLost::HoldAll);
        let spec = with_cluster(
            "endpoints = [\"tcp/a:1\", \"tcp/b:2\", \"tcp/c:3\"]\nmax_clock_offset_ms = 0.5\non_shard_lost = \"continue\"\nready_timeout_s = 30",
        )
        .unwrap()
        .cluster
        .unwrap();
        assert_eq!(
            (spec.max_clock_offset_ms, spec.ready_timeout_s, spec.on_shard_lost),
            (0.5, 30.0, OnShardLost::Continue)
        );
    }

    #[test]
    fn bad_cluster_sections_are_refused_naming_the_key_and_the_value() {
        // paper.toml flies three vehicles: a fourth shard would fly none.
        let four = r#"endpoints = ["tcp/a:1", "tcp/a:2", "tcp/a:3", "tcp/a:4"]"#;
        assert!(
            refusal(four).contains("`cluster.endpoints` = 4 endpoints: one endpoint per shard, from 1 to 3"),
            "{}",
            refusal(four)
        );
        assert!(refusal("endpoints = []").contains("0 endpoints"));
        let udp = refusal(r#"endpoints = ["tcp/a:1", "udp/a:2"]"#);
        assert!(udp.contains("`cluster.endpoints[1]` = \"udp/a:2\": expected a Zenoh TCP locator"), "{udp}");
        let twice = refusal(r#"endpoints = ["tcp/a:1", "tcp/a:1"]"#);
        assert!(twice.contains("cluster.endpoints[0] is the same"), "{twice}");
        let offset = refusal("endpoints = [\"tcp/a:1\"]\nmax_clock_offset_ms = 0");
        assert!(offset.contains("`cluster.max_clock_offset_ms` = 0: from 0 (excluded) to 1000 ms"), "{offset}");
        let wait = refusal("endpoints = [\"tcp/a:1\"]\nready_timeout_s = 601");
        assert!(wait.contains("`cluster.ready_timeout_s` = 601"), "{wait}");
        let word = refusal("endpoints = [\"tcp/a:1\"]\non_shard_lost = \"land\"");
        assert!(word.contains("land") && word.contains("hold-all"), "{word}");
        let unknown = refusal("endpoints = [\"tcp/a:1\"]\nmulticast = true");
        assert!(unknown.contains("multicast"), "{unknown}");
    }
}
