//! Link statistics as pure accumulators: frame loss from MAVLink sequence numbers, and the
//! round trip and clock offset from TIMESYNC. Fed by the link task, read for `links.json`.

use serde::Serialize;

/// Counts frames lost on one sender's stream from the gaps in its 8-bit sequence numbers
/// (the method QGroundControl and MAVProxy use).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SequenceTracker {
    last: Option<u8>,
    /// Frames received from this sender.
    pub received: u64,
    /// Frames missing from the sequence.
    pub lost: u64,
}

impl SequenceTracker {
    /// Records a frame with sequence number `sequence`.
    pub fn record(&mut self, sequence: u8) {
        if let Some(last) = self.last {
            let gap = sequence.wrapping_sub(last).wrapping_sub(1);
            // A gap of 255 is a duplicate or a one-step reorder, not 255 losses.
            if gap != u8::MAX {
                self.lost += u64::from(gap);
            }
        }
        self.last = Some(sequence);
        self.received += 1;
    }

    /// What was received and lost since `earlier`, a reading of this tracker.
    pub fn since(&self, earlier: &SequenceTracker) -> SequenceTracker {
        SequenceTracker {
            last: self.last,
            received: self.received.saturating_sub(earlier.received),
            lost: self.lost.saturating_sub(earlier.lost),
        }
    }

    /// Lost / (received + lost), 0 before anything was received.
    pub fn loss_fraction(&self) -> f64 {
        let total = self.received + self.lost;
        if total == 0 {
            0.0
        } else {
            self.lost as f64 / total as f64
        }
    }
}

/// Round trips and clock offsets measured with TIMESYNC.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TimesyncStats {
    /// Answers matched to one of our requests.
    pub samples: u64,
    /// Last round trip, µs.
    pub last_rtt_us: Option<f64>,
    /// Smallest round trip, µs.
    pub min_rtt_us: Option<f64>,
    /// Largest round trip, µs.
    pub max_rtt_us: Option<f64>,
    /// Mean round trip, µs.
    pub mean_rtt_us: Option<f64>,
    /// Vehicle clock minus companion clock at the smallest round trip (the least disturbed
    /// estimate), ns.
    pub offset_ns: Option<i64>,
    #[serde(skip)]
    rtt_sum_us: f64,
}

impl TimesyncStats {
    /// An answer `(tc1, ts1)` to our request sent at `ts1` arrived at `now_ns` (our clock).
    /// Answers from the future or older than 10 s are ignored (not ours, or stale).
    pub fn record_answer(&mut self, tc1_ns: i64, ts1_ns: i64, now_ns: i64) -> Option<f64> {
        let rtt_ns = now_ns.checked_sub(ts1_ns)?;
        if !(0..=10_000_000_000).contains(&rtt_ns) {
            return None;
        }
        let rtt_us = rtt_ns as f64 * 1e-3;
        self.samples += 1;
        self.rtt_sum_us += rtt_us;
        self.last_rtt_us = Some(rtt_us);
        self.mean_rtt_us = Some(self.rtt_sum_us / self.samples as f64);
        self.max_rtt_us = Some(self.max_rtt_us.map_or(rtt_us, |m| m.max(rtt_us)));
        if self.min_rtt_us.is_none_or(|m| rtt_us <= m) {
            self.min_rtt_us = Some(rtt_us);
            // Assume a symmetric path: the vehicle stamped tc1 half way through.
            // Saturating: a forged tc1 near i64::MIN / MAX must not wrap (or panic in a build
            // with overflow checks).
            self.offset_ns = Some(tc1_ns.saturating_sub(ts1_ns.saturating_add(rtt_ns / 2)));
        }
        Some(rtt_us)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_count_as_losses_across_the_wrap() {
        let mut s = SequenceTracker::default();
        for seq in [250u8, 251, 254, 255, 0, 3] {
            s.record(seq);
        }
        assert_eq!((s.received, s.lost), (6, 4));
        assert!((s.loss_fraction() - 0.4).abs() < 1e-12);
    }

    #[test]
    fn since_counts_what_came_after_an_earlier_reading() {
        let mut s = SequenceTracker::default();
        s.record(1);
        s.record(3);
        let earlier = s;
        s.record(4);
        s.record(7);
        let window = s.since(&earlier);
        assert_eq!((window.received, window.lost), (2, 2));
        assert!((window.loss_fraction() - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_duplicate_is_not_255_losses() {
        let mut s = SequenceTracker::default();
        s.record(5);
        s.record(5);
        assert_eq!(s.lost, 0);
    }

    #[test]
    fn round_trip_and_offset() {
        let mut t = TimesyncStats::default();
        // Sent at 1000 ns, vehicle clock 5000 ns ahead, 200 ns each way.
        assert_eq!(t.record_answer(1000 + 200 + 5000, 1000, 1400), Some(0.4));
        assert_eq!(t.offset_ns, Some(5000));
        assert_eq!(t.record_answer(0, 2000, 1000), None, "from the future");
        assert_eq!(t.samples, 1);
    }

    #[test]
    fn an_extreme_answer_saturates_instead_of_wrapping() {
        let mut t = TimesyncStats::default();
        assert!(t.record_answer(i64::MIN, 1000, 1400).is_some());
        assert_eq!(t.offset_ns, Some(i64::MIN));
        let mut t = TimesyncStats::default();
        assert!(t.record_answer(i64::MAX, 1000, 1400).is_some());
        assert_eq!(t.offset_ns, Some(i64::MAX - 1200));
    }
}
