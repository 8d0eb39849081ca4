//! The loop delay from the vehicle's report of the setpoint in effect (POSITION_TARGET_LOCAL_NED,
//! docs/PROTOCOL-vehicle.md "Targets in effect"): the companion remembers, for its recent position
//! setpoints, the float32 position it sent, the sample time it answered and how long it held
//! that sample before sending; a report carrying one of those positions and the vehicle time
//! it began to act gives one measurement of the delay from sample to effect. Pure.

/// How many recent setpoints a report may match: more than a loop delay's worth at 1 kHz
/// (20 ms of delay is 20 setpoints).
const REMEMBERED: usize = 64;

/// One setpoint sent.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sent {
    /// The position as it went on the wire (NED, f32): what the report carries back.
    position_ned: [f32; 3],
    /// Vehicle time of the sample the setpoint answered, µs.
    answers_us: u64,
    /// How long the companion held that sample before sending, µs (0 in lockstep, where the
    /// vehicle's clock waits for the answer).
    held_us: u64,
}

/// The companion's recent position setpoints to one vehicle, newest last.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct SentSetpoints {
    ring: Vec<Sent>,
    next: usize,
}

impl SentSetpoints {
    /// Remembers a setpoint sent with `position_ned` on the wire, answering the sample of
    /// `answers_us` after holding it `held_us`.
    pub(crate) fn note(&mut self, position_ned: [f32; 3], answers_us: u64, held_us: u64) {
        let sent = Sent { position_ned, answers_us, held_us };
        if self.ring.len() < REMEMBERED {
            self.ring.push(sent);
        } else {
            self.ring[self.next] = sent;
        }
        self.next = (self.next + 1) % REMEMBERED;
    }

    /// The delay a report measures: the vehicle says the setpoint with `position_ned` acts
    /// since `effect_us`; the newest remembered setpoint with that exact position (its bits)
    /// answered a sample of `answers_us`, so the loop delay, less the companion's holding, is
    /// `effect_us - answers_us - held_us`. `None` when no remembered setpoint matches or the
    /// figures are impossible (an effect before its sample).
    pub(crate) fn delay_us(&self, position_ned: [f32; 3], effect_us: u64) -> Option<u64> {
        let bits = |p: &[f32; 3]| p.map(f32::to_bits);
        let wanted = bits(&position_ned);
        let newest_first = (0..self.ring.len()).map(|k| (self.next + self.ring.len() - 1 - k) % self.ring.len());
        let sent = newest_first.map(|i| &self.ring[i]).find(|s| bits(&s.position_ned) == wanted)?;
        effect_us.checked_sub(sent.answers_us)?.checked_sub(sent.held_us)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_is_matched_to_the_newest_setpoint_with_its_position() {
        let mut sent = SentSetpoints::default();
        sent.note([1.0, 2.0, -3.0], 10_000, 0);
        sent.note([1.5, 2.0, -3.0], 20_000, 150);
        // The second setpoint acts from 32.4 ms: 12.4 ms after its sample, 150 µs of it ours.
        assert_eq!(sent.delay_us([1.5, 2.0, -3.0], 32_400), Some(12_250));
        assert_eq!(sent.delay_us([1.0, 2.0, -3.0], 22_000), Some(12_000));
        // Nothing sent had this position; an effect before its sample is not a delay.
        assert_eq!(sent.delay_us([9.0, 9.0, 9.0], 40_000), None);
        assert_eq!(sent.delay_us([1.0, 2.0, -3.0], 5_000), None);
        // A repeated position is the newest one.
        sent.note([1.0, 2.0, -3.0], 30_000, 0);
        assert_eq!(sent.delay_us([1.0, 2.0, -3.0], 41_000), Some(11_000));
        // The ring forgets the oldest.
        for k in 0..REMEMBERED {
            sent.note([k as f32, 0.0, 0.0], 50_000 + k as u64, 0);
        }
        assert_eq!(sent.delay_us([1.5, 2.0, -3.0], 60_000), None);
        assert_eq!(sent.delay_us([3.0, 0.0, 0.0], 60_003), Some(10_000));
    }
}
