//! `--shard K/N`: which of a mission's shards this process is, and the vehicles each flies.
//! Pure: nothing here touches the network.

use std::ops::Range;

use super::error::ClusterError;
use crate::mission::cluster_spec::MAX_SHARDS;
use crate::mission::ClusterSpec;

/// Shard `index` of `count`, both from 1 (as `--shard=1/3` of test runners).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ShardSpec {
    /// This shard, 1..=`count`.
    pub index: u32,
    /// How many shards fly the mission, 1..=[`MAX_SHARDS`].
    pub count: u32,
}

impl std::fmt::Display for ShardSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl std::str::FromStr for ShardSpec {
    type Err = ClusterError;

    fn from_str(text: &str) -> Result<ShardSpec, ClusterError> {
        let refuse = |reason: String| ClusterError::Shard { text: text.to_owned(), reason };
        let form = format!("expected K/N, shard K of N, with 1 ≤ K ≤ N ≤ {MAX_SHARDS}, such as 1/3");
        let Some((k, n)) = text.trim().split_once('/') else { return Err(refuse(form)) };
        let (Ok(index), Ok(count)) = (k.trim().parse::<u32>(), n.trim().parse::<u32>()) else {
            return Err(refuse(form));
        };
        if count == 0 || count as usize > MAX_SHARDS {
            return Err(refuse(format!("N = {count}: from 1 to {MAX_SHARDS} shards")));
        }
        if index == 0 || index > count {
            return Err(refuse(format!("K = {index}: shards are numbered from 1 to N = {count}")));
        }
        Ok(ShardSpec { index, count })
    }
}

impl ShardSpec {
    /// The vehicles of this shard, as a range of mission order indices out of `vehicles`
    /// (see [`partition`]); refused when some shard would fly none.
    pub fn block(&self, vehicles: usize) -> Result<Range<usize>, ClusterError> {
        if vehicles < self.count as usize {
            return Err(ClusterError::Mismatch {
                shard: self.to_string(),
                reason: format!("{} shards for {vehicles} vehicles: every shard flies at least one", self.count),
            });
        }
        Ok(partition(vehicles, self.count as usize)[self.index as usize - 1].clone())
    }

    /// Checks this shard against the mission's `[cluster]`: one endpoint per shard.
    pub fn check(&self, spec: &ClusterSpec) -> Result<(), ClusterError> {
        if spec.endpoints.len() == self.count as usize {
            return Ok(());
        }
        Err(ClusterError::Mismatch {
            shard: self.to_string(),
            reason: format!(
                "N = {} but the mission's cluster.endpoints names {} shards (one endpoint each)",
                self.count,
                spec.endpoints.len()
            ),
        })
    }

    /// This shard's locator, `[cluster] endpoints[index - 1]`.
    pub fn locator<'a>(&self, spec: &'a ClusterSpec) -> &'a str {
        &spec.endpoints[self.index as usize - 1]
    }
}

/// `vehicles` (in mission order) in `shards` contiguous blocks whose sizes differ by at most
/// one, the larger first: 7 in 3 are `0..3, 3..5, 5..7`. Blocks are empty when there are
/// fewer vehicles than shards; no shard is given none when there are as many or more.
pub fn partition(vehicles: usize, shards: usize) -> Vec<Range<usize>> {
    if shards == 0 {
        return Vec::new();
    }
    let (size, extra) = (vehicles / shards, vehicles % shards);
    let mut start = 0;
    (0..shards)
        .map(|k| {
            let len = size + usize::from(k < extra);
            start += len;
            start - len..start
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_as_k_of_n_from_one() {
        assert_eq!("1/3".parse::<ShardSpec>().unwrap(), ShardSpec { index: 1, count: 3 });
        assert_eq!(" 64/64 ".parse::<ShardSpec>().unwrap(), ShardSpec { index: 64, count: 64 });
        assert_eq!("2/5".parse::<ShardSpec>().unwrap().to_string(), "2/5");
        for (bad, says) in [
            ("0/3", "K = 0: shards are numbered from 1 to N = 3"),
            ("4/3", "K = 4: shards are numbered from 1 to N = 3"),
            ("1/0", "N = 0: from 1 to 64 shards"),
            ("1/65", "N = 65: from 1 to 64 shards"),
            ("3", "expected K/N"),
            ("a/b", "expected K/N"),
            ("-1/3", "expected K/N"),
            ("1/3/4", "expected K/N"),
        ] {
            let message = bad.parse::<ShardSpec>().unwrap_err().to_string();
            assert!(message.starts_with(&format!("--shard {bad:?}: ")), "{message}");
            assert!(message.contains(says), "{bad}: {message}");
        }
    }

    #[test]
    fn partition_is_contiguous_and_balanced() {
        assert_eq!(partition(7, 3), [0..3, 3..5, 5..7]);
        assert_eq!(partition(6, 3), [0..2, 2..4, 4..6]);
        assert_eq!(partition(3, 1), vec![0..3usize]);
        assert_eq!(partition(2, 3), [0..1, 1..2, 2..2]);
        for vehicles in 0..70 {
            for shards in 1..=MAX_SHARDS {
                let blocks = partition(vehicles, shards);
                assert_eq!(blocks.len(), shards);
                assert_eq!(blocks[0].start, 0);
                assert_eq!(blocks[shards - 1].end, vehicles);
                assert!(blocks.windows(2).all(|w| w[0].end == w[1].start));
                let sizes: Vec<usize> = blocks.iter().map(|b| b.len()).collect();
                let (min, max) = (sizes.iter().min().unwrap(), sizes.iter().max().unwrap());
                assert!(max - min <= 1, "{vehicles} in {shards}: {sizes:?}");
            }
        }
    }

    #[test]
    fn a_shard_gets_its_block_or_a_refusal() {
        let second: ShardSpec = "2/3".parse().unwrap();
        assert_eq!(second.block(7).unwrap(), 3..5);
        let refused = "2/4".parse::<ShardSpec>().unwrap().block(3).unwrap_err().to_string();
        assert_eq!(refused, "--shard 2/4: 4 shards for 3 vehicles: every shard flies at least one");
        let spec = ClusterSpec {
            endpoints: vec!["tcp/a:1".into(), "tcp/a:2".into()],
            max_clock_offset_ms: 5.0,
            on_shard_lost: Default::default(),
            ready_timeout_s: 10.0,
        };
        assert_eq!("2/2".parse::<ShardSpec>().unwrap().locator(&spec), "tcp/a:2");
        let wrong = second.check(&spec).unwrap_err().to_string();
        assert!(wrong.contains("N = 3 but the mission's cluster.endpoints names 2 shards"), "{wrong}");
    }
}
