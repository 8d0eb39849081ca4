//! Latency histograms for the control loop (tick lateness, compute-and-send time,
//! telemetry-to-setpoint latency): fixed memory however long the flight, percentiles exact to
//! 1 µs below 1 ms and to 1/64 of the value above.

use serde::Serialize;

/// Values below this many µs have a bucket each.
const LINEAR_US: u64 = 1024;
/// Sub-buckets per power of two above [`LINEAR_US`].
const SUB_BUCKETS: u64 = 64;
/// Powers of two covered above [`LINEAR_US`] (up to about 1.1e9 µs, 18 minutes).
const OCTAVES: u64 = 20;

/// A histogram of durations in µs.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    counts: Vec<u64>,
    count: u64,
    sum_us: f64,
    max_us: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self { counts: vec![0; (LINEAR_US + SUB_BUCKETS * OCTAVES) as usize], count: 0, sum_us: 0.0, max_us: 0 }
    }
}

fn bucket(us: u64) -> usize {
    if us < LINEAR_US {
        return us as usize;
    }
    let octave = u64::from(63 - us.leading_zeros()) - 10; // LINEAR_US = 2^10
    let octave = octave.min(OCTAVES - 1);
    let base = LINEAR_US << octave;
    let sub = ((us - base) * SUB_BUCKETS / base).min(SUB_BUCKETS - 1);
    (LINEAR_US + octave * SUB_BUCKETS + sub) as usize
}

fn bucket_value(index: usize) -> u64 {
    let index = index as u64;
    if index < LINEAR_US {
        return index;
    }
    let octave = (index - LINEAR_US) / SUB_BUCKETS;
    let sub = (index - LINEAR_US) % SUB_BUCKETS;
    let base = LINEAR_US << octave;
    // Upper edge of the bucket: percentiles never understate.
    base + (sub + 1) * base / SUB_BUCKETS
}

/// Percentiles of a histogram, µs: each the upper edge of its bucket (never understated),
/// at most the largest sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Percentiles {
    /// Samples recorded (all zero when none).
    pub(crate) count: u64,
    /// Mean of the samples, each truncated to whole µs.
    pub(crate) mean_us: f64,
    /// 50th percentile (median).
    pub p50_us: f64,
    /// 90th percentile.
    pub(crate) p90_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub(crate) p999_us: f64,
    /// Largest sample, exact.
    pub max_us: f64,
}

impl LatencyHistogram {
    /// Adds one sample in µs (fractions are truncated).
    pub(crate) fn record_us(&mut self, us: f64) {
        let value = if us.is_finite() && us > 0.0 { us as u64 } else { 0 };
        self.counts[bucket(value)] += 1;
        self.count += 1;
        self.sum_us += value as f64;
        self.max_us = self.max_us.max(value);
    }

    /// Adds one sample (below 1 µs counts as 0).
    pub fn record(&mut self, duration: std::time::Duration) {
        self.record_us(duration.as_secs_f64() * 1e6);
    }

    /// How many samples were recorded.
    #[cfg(test)]
    pub(crate) fn count(&self) -> u64 {
        self.count
    }

    /// The value at quantile `q` in `[0, 1]` (0 when empty).
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (index, &n) in self.counts.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return (bucket_value(index).min(self.max_us)) as f64;
            }
        }
        self.max_us as f64
    }

    /// The count, mean, p50, p90, p99, p99.9 and maximum.
    pub fn percentiles(&self) -> Percentiles {
        Percentiles {
            count: self.count,
            mean_us: if self.count == 0 { 0.0 } else { self.sum_us / self.count as f64 },
            p50_us: self.quantile_us(0.5),
            p90_us: self.quantile_us(0.9),
            p99_us: self.quantile_us(0.99),
            p999_us: self.quantile_us(0.999),
            max_us: self.max_us as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_below_a_millisecond() {
        let mut h = LatencyHistogram::default();
        for us in 1..=100 {
            h.record_us(us as f64);
        }
        let p = h.percentiles();
        assert_eq!((p.p50_us, p.p90_us, p.p99_us, p.max_us), (50.0, 90.0, 99.0, 100.0));
        assert!((p.mean_us - 50.5).abs() < 1e-9);
    }

    #[test]
    fn within_two_percent_above() {
        let mut h = LatencyHistogram::default();
        for _ in 0..10 {
            h.record_us(50_000.0);
        }
        let p99 = h.quantile_us(0.99);
        assert!((p99 - 50_000.0).abs() / 50_000.0 < 0.02, "{p99}");
        assert_eq!(h.quantile_us(0.0), 50_000.0_f64.min(p99));
    }

    #[test]
    fn empty_and_huge_values_do_not_panic() {
        let mut h = LatencyHistogram::default();
        assert_eq!(h.percentiles().p99_us, 0.0);
        h.record_us(f64::NAN);
        h.record_us(1e15);
        assert_eq!(h.count(), 2);
    }
}
