//! Clock offsets between shards, NTP style: four timestamps per probe (the requester's send
//! `t1` and receive `t4` on its clock, the replier's receive `t2` and send `t3` on its), the
//! offset `((t2 − t1) + (t3 − t4)) / 2` and the round trip `(t4 − t1) − (t3 − t2)`. Of a few
//! probes the one with the shortest round trip is kept: its offset's error is bounded by half
//! its round trip, and the shortest is the least delayed by queues and scheduling. Pure.

/// One probe's four stamps, ns on CLOCK_REALTIME of the side that took each.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockSample {
    /// The requester sent the probe (its clock).
    pub t1: i64,
    /// The replier received it (its clock).
    pub t2: i64,
    /// The replier sent its reply (its clock).
    pub t3: i64,
    /// The requester received the reply (its clock).
    pub t4: i64,
}

impl ClockSample {
    /// The replier's clock minus the requester's, ns.
    pub fn offset_ns(&self) -> i64 {
        ((self.t2 - self.t1) + (self.t3 - self.t4)) / 2
    }

    /// The time on the wire both ways, without the replier's own time, ns.
    pub fn round_trip_ns(&self) -> i64 {
        (self.t4 - self.t1) - (self.t3 - self.t2)
    }
}

/// Another shard's clock as measured from this one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockOffset {
    /// Its clock minus this shard's, ms (positive: it is ahead).
    pub offset_ms: f64,
    /// The round trip of the sample kept, ms; the offset is exact to within half of it.
    pub round_trip_ms: f64,
    /// How many probes were answered.
    pub samples: usize,
}

/// The offset of the sample with the shortest round trip; `None` without samples.
pub fn best_offset(samples: &[ClockSample]) -> Option<ClockOffset> {
    let best = samples.iter().min_by_key(|s| s.round_trip_ns())?;
    Some(ClockOffset {
        offset_ms: best.offset_ns() as f64 * 1e-6,
        round_trip_ms: best.round_trip_ns() as f64 * 1e-6,
        samples: samples.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_symmetric_path_gives_the_offset_exactly() {
        // The replier is 3 ms ahead; 100 µs each way; it takes 20 µs to answer.
        let (offset, way, busy) = (3_000_000, 100_000, 20_000);
        let t1 = 1_000_000_000;
        let t2 = t1 + way + offset;
        let s = ClockSample { t1, t2, t3: t2 + busy, t4: t1 + 2 * way + busy };
        assert_eq!(s.offset_ns(), offset);
        assert_eq!(s.round_trip_ns(), 2 * way);
    }

    #[test]
    fn the_shortest_round_trip_is_kept() {
        // One way delayed by a queue (a biased offset), then a clean probe.
        let t1 = 0;
        let queued = ClockSample { t1, t2: 5_000_000, t3: 5_000_000, t4: 5_100_000 };
        let clean = ClockSample { t1: 10_000_000, t2: 10_050_000, t3: 10_060_000, t4: 10_110_000 };
        let best = best_offset(&[queued, clean]).unwrap();
        assert_eq!(best.samples, 2);
        assert!((best.offset_ms - 0.0).abs() < 1e-9, "{best:?}");
        assert!((best.round_trip_ms - 0.1).abs() < 1e-9, "{best:?}");
        assert!(queued.offset_ns() > 2_000_000, "the queued probe alone would say 2.45 ms");
        assert_eq!(best_offset(&[]), None);
    }
}
