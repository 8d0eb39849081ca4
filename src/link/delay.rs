//! The loop delay a vehicle's commands see (MATH.md section 9.5), estimated from what the
//! companion measures: per command, the vehicle time its sample was taken and the vehicle time
//! the command began to act (reported back by the vehicle with the setpoint in effect), or,
//! without that report, the sample's age on arrival and the TIMESYNC round trip. Pure.

/// How many recent measurements the estimate is the median of: a few tenths of a second of
/// reports at the rates vehicles stream them, so one late datagram does not move it.
const WINDOW: usize = 15;

/// Where a measurement came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum DelaySource {
    /// The vehicle reported the setpoint in effect and the time it began to act.
    Echo,
    /// The sample's age on arrival (its `time_usec` against the TIMESYNC clock offset) plus
    /// half the TIMESYNC round trip.
    Timesync,
}

/// The median of the last [`WINDOW`] measurements of one vehicle's loop delay, µs: from a
/// sample's time to the instant a command answering it acts on the vehicle, less the time the
/// companion held the sample before answering (added back per command by the caller).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct DelayEstimator {
    recent_us: [u64; WINDOW],
    count: usize,
    next: usize,
    source: Option<DelaySource>,
    measurements: u64,
    /// The median, kept with each measurement: the control loop reads it every tick.
    median_us: Option<u64>,
}

impl Default for DelayEstimator {
    fn default() -> Self {
        Self { recent_us: [0; WINDOW], count: 0, next: 0, source: None, measurements: 0, median_us: None }
    }
}

impl DelayEstimator {
    /// Takes one measurement. Echo measurements replace TIMESYNC ones: once a vehicle reports
    /// its setpoints, the estimate is only theirs.
    pub(crate) fn observe(&mut self, delay_us: u64, source: DelaySource) {
        if source == DelaySource::Timesync && self.source == Some(DelaySource::Echo) {
            return;
        }
        if self.source != Some(source) {
            self.count = 0;
            self.next = 0;
            self.source = Some(source);
        }
        self.recent_us[self.next] = delay_us;
        self.next = (self.next + 1) % WINDOW;
        self.count = (self.count + 1).min(WINDOW);
        self.measurements += 1;
        let mut sorted = self.recent_us;
        let window = &mut sorted[..self.count];
        window.sort_unstable();
        self.median_us = Some(window[self.count / 2]);
    }

    /// Starts the window afresh after the vehicle's estimator reset: the median is taken again
    /// from the measurements that follow alone, and until the first of them the estimate held
    /// stays (a reset steps the state, not the link, so the last figure is the best guess).
    pub(crate) fn rebaseline(&mut self) {
        self.count = 0;
        self.next = 0;
    }

    /// The estimate, µs; `None` before the first measurement.
    pub(crate) fn estimate_us(&self) -> Option<u64> {
        self.median_us
    }

    /// What the estimate comes from.
    pub(crate) fn source(&self) -> Option<DelaySource> {
        self.source
    }

    /// Measurements taken so far.
    pub(crate) fn measurements(&self) -> u64 {
        self.measurements
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estimate_is_the_median_and_echoes_win_over_timesync() {
        let mut estimator = DelayEstimator::default();
        assert_eq!(estimator.estimate_us(), None);
        estimator.observe(9_000, DelaySource::Timesync);
        assert_eq!(estimator.estimate_us(), Some(9_000));
        // The first echo replaces the TIMESYNC figures; later TIMESYNC ones are ignored.
        estimator.observe(20_000, DelaySource::Echo);
        estimator.observe(4_000, DelaySource::Timesync);
        assert_eq!(estimator.estimate_us(), Some(20_000));
        assert_eq!(estimator.source(), Some(DelaySource::Echo));
        // One late report does not move the median.
        for delay in [20_000, 21_000, 19_000, 95_000, 20_000] {
            estimator.observe(delay, DelaySource::Echo);
        }
        assert_eq!(estimator.estimate_us(), Some(20_000));
        // The window forgets: after WINDOW new figures only they count.
        for _ in 0..WINDOW {
            estimator.observe(5_000, DelaySource::Echo);
        }
        assert_eq!(estimator.estimate_us(), Some(5_000));
        assert_eq!(estimator.measurements(), 2 + 5 + WINDOW as u64);
        // After a re-baseline the estimate holds until the next figure, which alone is the
        // median then: the old window's fourteen 5 ms figures no longer outvote it.
        estimator.rebaseline();
        assert_eq!(estimator.estimate_us(), Some(5_000));
        estimator.observe(7_000, DelaySource::Echo);
        assert_eq!(estimator.estimate_us(), Some(7_000));
        assert_eq!(estimator.source(), Some(DelaySource::Echo));
    }
}
