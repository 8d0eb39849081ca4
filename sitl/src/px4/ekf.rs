//! When a PX4 vehicle's ODOMETRY carries a new state: EKF2 publishes `vehicle_odometry` once per
//! filter update, every `EKF2_PREDICT_US` (10 000 µs, 100 Hz; `EKF2::Run` publishes after
//! `Ekf::update`), and PX4's ODOMETRY stream (`streams/ODOMETRY.hpp`) sends only when that topic
//! has updated, stamped with the sample's `timestamp_sample`. A stream asked for faster than the
//! filter runs therefore still sends each update once; one asked for slower sends the latest.
//! Pure.

use crate::plant::RigidBodyState;

/// PX4's `EKF2_PREDICT_US` default, µs.
pub const EKF2_PREDICT_US: u64 = 10_000;

/// The filter's latest output and whether ODOMETRY has sent it.
#[derive(Debug, Clone)]
pub struct EkfOutput {
    period_us: u64,
    /// The latest update: its time (µs since boot), the state then and the reset counter it
    /// was published with (a reset between two updates shows with the update that has it).
    latest: Option<(u64, RigidBodyState, u8)>,
    /// Whether `latest` has gone out.
    sent: bool,
}

impl EkfOutput {
    /// A filter updating every `period_us` (at least 1 µs).
    pub fn new(period_us: u64) -> EkfOutput {
        EkfOutput { period_us: period_us.max(1), latest: None, sent: false }
    }

    /// The vehicle's state at `now_us` and its estimator's reset counter, seen every physics
    /// step: an update falls on the first step at or after each multiple of the period.
    pub fn observe(&mut self, now_us: u64, body: &RigidBodyState, reset_counter: u8) {
        let due = match self.latest {
            None => true,
            Some((at_us, ..)) => now_us / self.period_us > at_us / self.period_us,
        };
        if due {
            self.latest = Some((now_us, *body, reset_counter));
            self.sent = false;
        }
    }

    /// The update ODOMETRY sends when it is due: the latest, once.
    pub fn take_unsent(&mut self) -> Option<(u64, RigidBodyState, u8)> {
        if self.sent {
            return None;
        }
        self.sent = true;
        self.latest
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{UnitQuaternion, Vector3};

    use super::*;

    #[test]
    fn a_1khz_request_gets_each_100hz_update_once_and_a_slow_one_the_latest() {
        let at = |z: f64| RigidBodyState::at_rest(Vector3::new(0.0, 0.0, z), UnitQuaternion::identity());
        let mut ekf = EkfOutput::new(EKF2_PREDICT_US);
        let mut sent = Vec::new();
        for step in 0..=40u64 {
            let t = step * 1_000;
            ekf.observe(t, &at(t as f64), 0);
            if let Some((sample_us, body, _)) = ekf.take_unsent() {
                assert_eq!(body.position_m.z, sample_us as f64);
                sent.push(sample_us);
            }
        }
        assert_eq!(sent, [0, 10_000, 20_000, 30_000, 40_000]);
        // Asked every 33 ms: the update of 30 ms, stamped 30 ms.
        let mut ekf = EkfOutput::new(EKF2_PREDICT_US);
        for step in 0..=33u64 {
            ekf.observe(step * 1_000, &at(step as f64), u8::from(step >= 25));
        }
        // The update of 30 ms carries the reset counter of 30 ms.
        assert_eq!(ekf.take_unsent().map(|(t, b, r)| (t, b.position_m.z, r)), Some((30_000, 30.0, 1)));
        assert_eq!(ekf.take_unsent().map(|(t, ..)| t), None);
    }
}
