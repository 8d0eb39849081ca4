//! Link statistics as pure accumulators: frame loss, late and repeated frames, and a second
//! sequence stream from MAVLink sequence numbers; the round trip and clock offset from
//! TIMESYNC, with the answers no clock can give dropped. Fed by the link task, read for
//! `links.json` and the preflight.

use serde::Serialize;

/// A frame this many sequence numbers behind the newest or fewer is late or repeated; one
/// ahead by less is the next after a gap (MAVLink's 8-bit sequence wraps: half the space each
/// way).
const BEHIND_WINDOW: u8 = 128;
/// A run of frames behind the newest, each at most this many numbers after the run's previous
/// one, is taken for a stream of its own.
const RUN_STEP: u8 = 2;
/// A run this long with no frame of the main stream between: the sender restarted its
/// numbering (a reboot, or back after more than half the sequence space lost), and the
/// tracking restarts at the run's newest frame.
const RESYNC_RUN: u32 = 8;
/// A run this long with frames of the main stream between: two senders number frames on one
/// link. A reordered link makes such runs only when that many neighbouring frames are each
/// delayed past later ones (at 1 % reorder, a late frame starts one with a probability of
/// about 0.02^11, 2·10^-19).
const SECOND_STREAM_RUN: u32 = 12;
/// A late frame this many numbers or more behind the newest is implausible for one sender: a
/// datagram delayed past 96 later ones (74 ms at the 1.3 kHz of a 1 kHz ODOMETRY stream and
/// the rest), where a reordering network delays by a few. A link that does reorder that far,
/// about one frame in a hundred, reads as two streams.
const FAR_BEHIND: u8 = 96;
/// Implausible frames, each after a frame of the main stream, this many within
/// [`EVIDENCE_SPAN`] frames: two senders. Implausible is a recent number reused with other
/// content (not a copy: a genuine sender reuses a number only after 256 frames, or once after a
/// restart), or a late frame [`FAR_BEHIND`].
const SECOND_STREAM_EVIDENCE: usize = 8;
/// See [`SECOND_STREAM_EVIDENCE`], frames received.
const EVIDENCE_SPAN: u64 = 1024;

/// What one frame was to its sender's sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Arrival {
    /// The first frame heard, or the first after a restart of the numbering.
    First,
    /// Ahead of every frame before it, after this many missing numbers.
    Next {
        /// Numbers skipped, counted lost until they arrive late.
        skipped: u8,
    },
    /// Behind the newest, a number not received yet: reordered on the way.
    Late,
    /// A copy of a frame received (same number, same checksum).
    Duplicate,
    /// A recent number received before with other content: not this stream's frame.
    Conflict,
}

/// The numbers, for `links.json` and the preflight, of one sender's stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub(crate) struct SequenceCounts {
    /// Frames received from this sender, copies included.
    pub(crate) received: u64,
    /// Numbers skipped and not (yet) received late.
    pub(crate) lost: u64,
    /// Frames that arrived behind a later one (reordered), each filling its gap.
    pub(crate) late: u64,
    /// Copies of frames already received.
    pub(crate) duplicates: u64,
    /// Frames that reused a recent number with other content.
    pub(crate) conflicts: u64,
    /// Restarts of the numbering followed (a reboot, or a long silence).
    pub(crate) restarts: u64,
}

impl SequenceCounts {
    /// What was counted since `earlier`, a reading of the same stream (a loss counted before
    /// it and filled after counts nothing).
    pub(crate) fn since(&self, earlier: &SequenceCounts) -> SequenceCounts {
        SequenceCounts {
            received: self.received.saturating_sub(earlier.received),
            lost: self.lost.saturating_sub(earlier.lost),
            late: self.late.saturating_sub(earlier.late),
            duplicates: self.duplicates.saturating_sub(earlier.duplicates),
            conflicts: self.conflicts.saturating_sub(earlier.conflicts),
            restarts: self.restarts.saturating_sub(earlier.restarts),
        }
    }

    /// Distinct frames received (copies not counted).
    pub(crate) fn distinct(&self) -> u64 {
        self.received.saturating_sub(self.duplicates)
    }

    /// Lost / (distinct received + lost), 0 before anything was received.
    pub(crate) fn loss_fraction(&self) -> f64 {
        let total = self.distinct() + self.lost;
        if total == 0 {
            0.0
        } else {
            self.lost as f64 / total as f64
        }
    }
}

/// 256 flags, one per sequence number.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Flags([u64; 4]);

impl Flags {
    fn get(&self, n: u8) -> bool {
        self.0[usize::from(n >> 6)] >> (n & 63) & 1 == 1
    }

    fn set(&mut self, n: u8, on: bool) {
        let (word, bit) = (usize::from(n >> 6), n & 63);
        if on {
            self.0[word] |= 1 << bit;
        } else {
            self.0[word] &= !(1 << bit);
        }
    }
}

/// Frames behind the newest that continue one another: another stream, or the sender's own
/// after a restart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Run {
    /// Its newest number.
    head: u8,
    /// Its frames.
    length: u32,
    /// A frame of the main stream came while it ran.
    interleaved: bool,
}

/// Follows one sender's 8-bit sequence numbers as MAVLink's wrap intends: a frame ahead of the
/// newest by less than half the space is the next one (the numbers between counted lost), a
/// frame behind it is late (filling its gap: the loss is taken back) or a copy. The last 256
/// numbers are remembered (received or counted lost, and each one's checksum), so a late frame
/// un-counts exactly its own loss and a number reused with other content is told from a copy.
/// A second sender numbering frames on the same link (a forged stream from the vehicle's
/// address) shows as runs of its own or as reused numbers between the main stream's frames:
/// [`SequenceTracker::second_stream_at_frame`] is set, and stays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct SequenceTracker {
    #[serde(flatten)]
    pub(crate) counts: SequenceCounts,
    /// A second sequence stream was seen on the link: the count of frames received then.
    pub second_stream_at_frame: Option<u64>,
    #[serde(skip)]
    newest: Option<u8>,
    #[serde(skip)]
    seen: Flags,
    #[serde(skip)]
    missing: Flags,
    #[serde(skip)]
    checksums: [u16; 256],
    #[serde(skip)]
    run: Option<Run>,
    /// A frame of the main stream came since the last implausible one.
    #[serde(skip)]
    main_since_evidence: bool,
    /// `counts.received` at the last [`SECOND_STREAM_EVIDENCE`] implausible frames that
    /// followed a frame of the main stream (a ring).
    #[serde(skip)]
    evidence_at: [u64; SECOND_STREAM_EVIDENCE],
    #[serde(skip)]
    evidence_next: usize,
}

impl Default for SequenceTracker {
    fn default() -> SequenceTracker {
        SequenceTracker {
            counts: SequenceCounts::default(),
            second_stream_at_frame: None,
            newest: None,
            seen: Flags::default(),
            missing: Flags::default(),
            checksums: [0; 256],
            run: None,
            main_since_evidence: false,
            evidence_at: [0; SECOND_STREAM_EVIDENCE],
            evidence_next: 0,
        }
    }
}

impl SequenceTracker {
    /// Records a frame numbered `sequence` whose checksum is `checksum` (what tells a copy
    /// from another frame with the same number).
    pub(crate) fn record(&mut self, sequence: u8, checksum: u16) -> Arrival {
        self.counts.received += 1;
        let Some(newest) = self.newest else {
            self.restart_at(sequence, checksum);
            return Arrival::First;
        };
        let ahead = sequence.wrapping_sub(newest);
        if ahead != 0 && ahead < BEHIND_WINDOW {
            self.advance(newest, sequence, checksum);
            return Arrival::Next { skipped: ahead - 1 };
        }
        if self.seen.get(sequence) && self.checksums[usize::from(sequence)] == checksum {
            self.counts.duplicates += 1;
            return Arrival::Duplicate;
        }
        let arrival = if self.seen.get(sequence) {
            self.counts.conflicts += 1;
            self.implausible();
            Arrival::Conflict
        } else {
            if newest.wrapping_sub(sequence) >= FAR_BEHIND {
                self.implausible();
            }
            if self.missing.get(sequence) {
                self.missing.set(sequence, false);
                self.counts.lost = self.counts.lost.saturating_sub(1);
            }
            self.counts.late += 1;
            self.note(sequence, checksum);
            Arrival::Late
        };
        if self.extend_run(sequence) {
            self.restart_at(sequence, checksum);
            self.counts.restarts += 1;
            return Arrival::First;
        }
        arrival
    }

    pub(crate) fn counts(&self) -> SequenceCounts {
        self.counts
    }

    /// Forgets the numbers: `sequence` is the newest, nothing before it is owed.
    fn restart_at(&mut self, sequence: u8, checksum: u16) {
        self.seen = Flags::default();
        self.missing = Flags::default();
        self.run = None;
        self.newest = Some(sequence);
        self.note(sequence, checksum);
    }

    /// `sequence` is ahead of `newest`: the numbers between are counted lost (forgetting
    /// what they meant 256 frames ago).
    fn advance(&mut self, newest: u8, sequence: u8, checksum: u16) {
        let mut n = newest.wrapping_add(1);
        while n != sequence {
            self.seen.set(n, false);
            self.missing.set(n, true);
            self.counts.lost += 1;
            n = n.wrapping_add(1);
        }
        self.missing.set(sequence, false);
        self.note(sequence, checksum);
        self.newest = Some(sequence);
        self.main_since_evidence = true;
        if let Some(run) = &mut self.run {
            run.interleaved = true;
        }
    }

    fn note(&mut self, sequence: u8, checksum: u16) {
        self.seen.set(sequence, true);
        self.checksums[usize::from(sequence)] = checksum;
    }

    /// An implausible frame: after a frame of the main stream, evidence of a second stream.
    fn implausible(&mut self) {
        if !std::mem::take(&mut self.main_since_evidence) {
            return;
        }
        let now = self.counts.received;
        self.evidence_at[self.evidence_next] = now;
        self.evidence_next = (self.evidence_next + 1) % SECOND_STREAM_EVIDENCE;
        // The ring's oldest entry, now the next to be overwritten.
        let oldest = self.evidence_at[self.evidence_next];
        if oldest > 0 && now - oldest < EVIDENCE_SPAN {
            self.raise();
        }
    }

    /// A frame behind the newest, not a copy: extends the run it continues, or starts one.
    /// True when the run is the sender's own numbering restarted.
    fn extend_run(&mut self, sequence: u8) -> bool {
        let run = match self.run {
            Some(run) if (1..=RUN_STEP).contains(&sequence.wrapping_sub(run.head)) => {
                Run { head: sequence, length: run.length + 1, ..run }
            }
            _ => Run { head: sequence, length: 1, interleaved: false },
        };
        self.run = Some(run);
        if run.interleaved && run.length >= SECOND_STREAM_RUN {
            self.raise();
        }
        !run.interleaved && run.length >= RESYNC_RUN
    }

    fn raise(&mut self) {
        self.second_stream_at_frame.get_or_insert(self.counts.received);
    }
}

/// Longest round trip an answer may imply, ns: an answer to a request older than this is
/// stale, and one to a request not sent yet is not ours.
pub(crate) const MAX_ROUND_TRIP_NS: i64 = 10_000_000_000;
/// Largest vehicle clock an answer's `tc1` may carry, ns: a century (autopilots stamp time
/// since boot; a companion on the Unix epoch is at 56 years). Negative clocks are dropped too.
pub(crate) const MAX_VEHICLE_CLOCK_NS: i64 = 3_155_760_000_000_000_000;
/// Once the offset is established, an answer implying an offset farther from it than its own
/// round trip plus the established one's plus this is dropped: the error of a symmetric
/// estimate is at most half its round trip, and 5 ms covers 100 ppm of relative clock drift over the
/// [`RESTART_AFTER`] answers (8 s at the in-flight rate) it takes to follow a drift this
/// large.
pub(crate) const OFFSET_TOLERANCE_NS: i64 = 5_000_000;
/// This many answers in a row dropped for their offset, agreeing with one another, and
/// nothing else in between: the vehicle's clock did jump (a reboot) and the offset is
/// established anew from them.
pub(crate) const RESTART_AFTER: u32 = 8;

/// Answers dropped, by reason (`links.json`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub(crate) struct TimesyncDrops {
    /// `ts1` is none of our recent requests (or one already answered).
    pub(crate) unmatched: u64,
    /// A round trip outside 0..=10 s, or a vehicle clock (`tc1`) negative or beyond a century.
    pub(crate) out_of_bounds: u64,
    /// An offset farther from the established one than the round trip allows.
    pub(crate) offset_jumps: u64,
}

/// Answers dropped for their offset that agree with one another.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct OffsetCandidate {
    /// The offset of the one with the smallest round trip, ns.
    offset_ns: i64,
    /// That round trip, ns.
    rtt_ns: i64,
    /// How many.
    answers: u32,
}

/// Round trips and clock offsets measured with TIMESYNC.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TimesyncStats {
    /// Answers matched to one of our requests and taken.
    pub(crate) samples: u64,
    /// Last round trip, µs.
    pub(crate) last_rtt_us: Option<f64>,
    /// Smallest round trip, µs.
    pub(crate) min_rtt_us: Option<f64>,
    /// Largest round trip, µs.
    pub(crate) max_rtt_us: Option<f64>,
    /// Mean round trip, µs.
    pub mean_rtt_us: Option<f64>,
    /// Vehicle clock minus companion clock at the smallest round trip (the least disturbed
    /// estimate), ns.
    pub(crate) offset_ns: Option<i64>,
    /// Answers dropped, by reason.
    pub(crate) dropped: TimesyncDrops,
    /// Times the offset was established anew after the vehicle's clock jumped.
    pub(crate) offset_restarts: u64,
    #[serde(skip)]
    rtt_sum_us: f64,
    #[serde(skip)]
    min_rtt_ns: Option<i64>,
    #[serde(skip)]
    candidate: Option<OffsetCandidate>,
}

impl TimesyncStats {
    /// An answer `(tc1, ts1)` to our request sent at `ts1` arrived at `now_ns` (our clock).
    /// Returns its round trip, µs, when it is taken; an answer outside the bounds above is
    /// dropped and counted. Every sum saturates or is checked: no value of the three overflows.
    pub(crate) fn record_answer(&mut self, tc1_ns: i64, ts1_ns: i64, now_ns: i64) -> Option<f64> {
        let rtt_ns = now_ns.checked_sub(ts1_ns).filter(|r| (0..=MAX_ROUND_TRIP_NS).contains(r));
        let (Some(rtt_ns), true) = (rtt_ns, (0..=MAX_VEHICLE_CLOCK_NS).contains(&tc1_ns)) else {
            self.dropped.out_of_bounds += 1;
            return None;
        };
        // Assume a symmetric path: the vehicle stamped tc1 half way through.
        let offset_ns = tc1_ns.saturating_sub(ts1_ns.saturating_add(rtt_ns / 2));
        if let Some(established) = self.offset_ns {
            let tolerance = self.min_rtt_ns.unwrap_or(0).saturating_add(rtt_ns).saturating_add(OFFSET_TOLERANCE_NS);
            if offset_ns.abs_diff(established) > tolerance.unsigned_abs() {
                self.dropped.offset_jumps += 1;
                self.consider_restart(offset_ns, rtt_ns);
                return None;
            }
        }
        self.candidate = None;
        Some(self.take(offset_ns, rtt_ns))
    }

    /// Called to count an answer whose `ts1` is none of ours.
    pub(crate) fn unmatched(&mut self) {
        self.dropped.unmatched += 1;
    }

    /// An answer taken: its round trip in the figures, its offset if it is the least disturbed.
    fn take(&mut self, offset_ns: i64, rtt_ns: i64) -> f64 {
        let rtt_us = rtt_ns as f64 * 1e-3;
        self.samples += 1;
        self.rtt_sum_us += rtt_us;
        self.last_rtt_us = Some(rtt_us);
        self.mean_rtt_us = Some(self.rtt_sum_us / self.samples as f64);
        self.max_rtt_us = Some(self.max_rtt_us.map_or(rtt_us, |m| m.max(rtt_us)));
        if self.min_rtt_ns.is_none_or(|m| rtt_ns <= m) {
            self.min_rtt_ns = Some(rtt_ns);
            self.min_rtt_us = Some(rtt_us);
            self.offset_ns = Some(offset_ns);
        }
        rtt_us
    }

    /// An answer dropped for its offset: after [`RESTART_AFTER`] in a row that agree, their
    /// offset is taken as the vehicle's clock jumped.
    fn consider_restart(&mut self, offset_ns: i64, rtt_ns: i64) {
        let candidate = match self.candidate {
            Some(c) if offset_ns.abs_diff(c.offset_ns) <= (c.rtt_ns + rtt_ns + OFFSET_TOLERANCE_NS).unsigned_abs() => {
                let (offset_ns, rtt_ns) = if rtt_ns < c.rtt_ns { (offset_ns, rtt_ns) } else { (c.offset_ns, c.rtt_ns) };
                OffsetCandidate { offset_ns, rtt_ns, answers: c.answers + 1 }
            }
            _ => OffsetCandidate { offset_ns, rtt_ns, answers: 1 },
        };
        self.candidate = Some(candidate);
        if candidate.answers >= RESTART_AFTER {
            self.candidate = None;
            self.offset_restarts += 1;
            self.min_rtt_ns = Some(candidate.rtt_ns);
            self.min_rtt_us = Some(candidate.rtt_ns as f64 * 1e-3);
            self.offset_ns = Some(candidate.offset_ns);
        }
    }
}

/// The vehicle's clock at `now_ns` (companion clock), µs, through `offset_ns`; `None` when the
/// sum is not a clock (negative).
pub(crate) fn vehicle_now_us(now_ns: i64, offset_ns: i64) -> Option<u64> {
    u64::try_from(now_ns.saturating_add(offset_ns) / 1000).ok()
}

/// The age on arrival at `now_ns` (companion clock) of a sample stamped `sample_us` (vehicle
/// clock), µs, through `offset_ns`; `None` when it is stamped after its arrival.
pub(crate) fn age_on_arrival_us(now_ns: i64, offset_ns: i64, sample_us: u64) -> Option<u64> {
    vehicle_now_us(now_ns, offset_ns)?.checked_sub(sample_us)
}

#[cfg(test)]
mod tests {
    use formation_physics::rng::SplitMix64;

    use super::*;

    /// Frame `i`'s checksum: distinct from its neighbours 256 numbers away.
    fn checksum(i: u64) -> u16 {
        (SplitMix64::new(i).next_u64() & 0xFFFF) as u16
    }

    fn tracker(sequence: impl IntoIterator<Item = u64>) -> SequenceTracker {
        let mut s = SequenceTracker::default();
        for i in sequence {
            s.record((i & 0xFF) as u8, checksum(i));
        }
        s
    }

    #[test]
    fn gaps_count_as_losses_across_the_wrap() {
        let s = tracker([250, 251, 254, 255, 256, 259]);
        assert_eq!((s.counts.received, s.counts.lost), (6, 4));
        assert!((s.counts.loss_fraction() - 0.4).abs() < 1e-12);
    }

    #[test]
    fn since_counts_what_came_after_an_earlier_reading() {
        let mut s = tracker([1, 3]);
        let earlier = s.counts();
        s.record(4, checksum(4));
        s.record(7, checksum(7));
        let window = s.counts().since(&earlier);
        assert_eq!((window.received, window.lost), (2, 2));
        assert!((window.loss_fraction() - 0.5).abs() < 1e-12);
    }

    /// A frame five behind is late and fills its gap, never 251 lost; a copy is a copy.
    #[test]
    fn a_late_frame_fills_its_gap_and_a_copy_is_counted_apart() {
        let mut s = tracker([10, 11, 13, 14, 15, 16, 17]);
        assert_eq!(s.counts.lost, 1);
        assert_eq!(s.record(12, checksum(12)), Arrival::Late);
        assert_eq!((s.counts.lost, s.counts.late), (0, 1));
        assert_eq!(s.record(12, checksum(12)), Arrival::Duplicate);
        assert_eq!(s.record(17, checksum(17)), Arrival::Duplicate);
        assert_eq!(s.record(14, 0xBEEF ^ checksum(14)), Arrival::Conflict);
        let c = s.counts;
        assert_eq!((c.received, c.lost, c.late, c.duplicates, c.conflicts), (11, 0, 1, 2, 1));
        assert_eq!(c.loss_fraction(), 0.0);
        assert_eq!(s.second_stream_at_frame, None);
    }

    /// What a link with these fault rates delivers of `frames` frames, in arrival order:
    /// each lost, delayed past up to `delay` later ones, or copied (the copy up to `delay`
    /// frames later), as drawn from `seed`.
    fn delivered(frames: u64, loss: f64, reorder: f64, duplicate: f64, delay: u64, seed: u64) -> Vec<u64> {
        let mut rng = SplitMix64::new(seed);
        let mut arrivals: Vec<(u64, u64, u64)> = Vec::new();
        for i in 0..frames {
            let (lost, late, copied) = (rng.next_f64() < loss, rng.next_f64() < reorder, rng.next_f64() < duplicate);
            let (lateness, lag) = (1 + rng.next_u64() % delay, rng.next_u64() % delay);
            if lost {
                continue;
            }
            let at = 2 * (i + if late { lateness } else { 0 }) + 1;
            arrivals.push((at, arrivals.len() as u64, i));
            if copied {
                arrivals.push((at + 2 * lag + 1, arrivals.len() as u64, i));
            }
        }
        arrivals.sort_unstable();
        arrivals.into_iter().map(|(_, _, i)| i).collect()
    }

    /// The counts a tracker must give for `arrivals`: every frame behind the newest (first
    /// copies) late, the numbers after the first frame never delivered lost.
    fn truth(arrivals: &[u64]) -> SequenceCounts {
        let mut seen = std::collections::BTreeSet::new();
        let (mut newest, mut late) = (None::<u64>, 0);
        for &i in arrivals {
            if seen.insert(i) && newest.is_some_and(|n| i < n) {
                late += 1;
            }
            newest = newest.max(Some(i));
        }
        let first = arrivals.first().copied().unwrap_or(0);
        let newest = newest.unwrap_or(0);
        let lost = (first..=newest).filter(|i| !seen.contains(i)).count() as u64;
        SequenceCounts {
            received: arrivals.len() as u64,
            lost,
            late,
            duplicates: (arrivals.len() - seen.len()) as u64,
            conflicts: 0,
            restarts: 0,
        }
    }

    /// Seeded mixes of loss, reordering (up to 60 frames late, a copy up to 60 after its
    /// frame: at most 120 behind, inside the 128 a late frame may be) and copies: the counts are the
    /// truth, exactly, and no mix looks like a second stream.
    #[test]
    fn reorder_copies_and_loss_are_counted_as_they_happened() {
        let mut mixes = 0;
        for (seed, loss) in [0.0, 0.01, 0.1, 0.3].into_iter().enumerate() {
            for reorder in [0.0, 0.01, 0.1] {
                for duplicate in [0.0, 0.01, 0.1] {
                    for delay in [1, 3, 20, 60] {
                        let arrivals = delivered(5000, loss, reorder, duplicate, delay, seed as u64 * 1000 + mixes);
                        let s = tracker(arrivals.iter().copied());
                        let what = format!("loss {loss} reorder {reorder} duplicate {duplicate} delay {delay}");
                        assert_eq!(s.counts, truth(&arrivals), "{what}");
                        assert_eq!(s.second_stream_at_frame, None, "{what}");
                        mixes += 1;
                    }
                }
            }
        }
        assert_eq!(mixes, 144);
    }

    /// The 1 % reordered link of the preflight's refusal: nothing lost is nothing lost.
    #[test]
    fn one_percent_reordered_is_no_loss() {
        let arrivals = delivered(20_000, 0.0, 0.01, 0.0, 3, 7);
        let s = tracker(arrivals.iter().copied());
        assert!(s.counts.late > 100, "{:?}", s.counts);
        assert_eq!((s.counts.lost, s.counts.loss_fraction()), (0, 0.0));
    }

    /// A sender that restarts its numbering anywhere (a reboot, or back after a silence
    /// longer than half the sequence space), on a lossy, reordered link: followed, no alarm.
    #[test]
    fn a_restart_of_the_numbering_is_followed_without_an_alarm() {
        for restart_at in [0u64, 1, 37, 100, 127, 128, 129, 200, 255] {
            let before = delivered(3000, 0.05, 0.02, 0.02, 5, restart_at);
            let after = delivered(3000, 0.05, 0.02, 0.02, 5, restart_at + 1);
            let mut s = tracker(before.iter().copied());
            let lost_before = s.counts.lost;
            // The new numbering begins at 0 on the sender's side: frame i is numbered i again.
            for &i in &after {
                s.record((i & 0xFF) as u8, checksum(i + 1_000_000));
            }
            assert_eq!(s.second_stream_at_frame, None, "restart {restart_at}");
            assert!(s.counts.restarts <= 1, "restart {restart_at}: {:?}", s.counts);
            // At most the restart's own jump counted lost beyond the true losses.
            let lost_after = s.counts.lost - lost_before;
            assert!(lost_after <= truth(&after).lost + 255, "restart {restart_at}: {lost_after}");
            let tail = s.counts;
            s.record(((after.last().unwrap() + 1) & 0xFF) as u8, checksum(42));
            assert_eq!(s.counts.lost, tail.lost, "restart {restart_at}: tracking the new numbering");
        }
    }

    /// A second sender numbering its own frames on the link, at any offset from the first and
    /// at the same or half its rate: raised within 300 frames, on a clean and a lossy link.
    #[test]
    fn a_second_stream_is_seen_at_any_offset() {
        for offset in 0..=255u64 {
            for every in [1, 2] {
                for (seed, loss) in [0.0, 0.05].into_iter().enumerate() {
                    let mut rng = SplitMix64::new(offset * 10 + every + seed as u64);
                    let mut s = tracker(0..500);
                    let (mut forged, start) = (0u64, s.counts.received);
                    for i in 500..2000u64 {
                        if rng.next_f64() >= loss {
                            s.record((i & 0xFF) as u8, checksum(i));
                        }
                        if i % every == 0 && rng.next_f64() >= loss {
                            s.record(((i + offset) & 0xFF) as u8, !checksum(i + offset));
                            forged += 1;
                        }
                        if s.second_stream_at_frame.is_some() {
                            break;
                        }
                    }
                    let at = s.second_stream_at_frame.map(|f| f - start);
                    assert!(at.is_some_and(|f| f <= 300), "offset {offset}, 1 in {every}: {at:?} ({forged} forged)");
                }
            }
        }
    }

    /// Forged frames with random numbers between the true ones: raised by the reused numbers
    /// and the frames left far behind, within 200 forged frames, whatever the seed.
    #[test]
    fn random_numbers_between_the_frames_are_a_second_stream() {
        for seed in 0..50 {
            let mut rng = SplitMix64::new(seed);
            let mut s = tracker(0..300);
            let mut forged = 0;
            while s.second_stream_at_frame.is_none() && forged < 200 {
                let i = 300 + forged;
                s.record((i & 0xFF) as u8, checksum(i));
                s.record((rng.next_u64() & 0xFF) as u8, rng.next_u64() as u16);
                forged += 1;
            }
            assert!(s.second_stream_at_frame.is_some(), "seed {seed}: {:?}", s.counts);
        }
    }

    #[test]
    fn round_trip_and_offset() {
        let mut t = TimesyncStats::default();
        // Sent at 1000 ns, vehicle clock 5000 ns ahead, 200 ns each way.
        assert_eq!(t.record_answer(1000 + 200 + 5000, 1000, 1400), Some(0.4));
        assert_eq!(t.offset_ns, Some(5000));
        assert_eq!(t.record_answer(0, 2000, 1000), None, "from the future");
        assert_eq!((t.samples, t.dropped.out_of_bounds), (1, 1));
    }

    /// 129 answers with extreme `tc1` (the forgery that made the preflight refuse): each one
    /// dropped and counted, the offset untouched.
    #[test]
    fn answers_no_clock_can_give_are_dropped() {
        let mut t = TimesyncStats::default();
        let offset = 3_000_000_000;
        t.record_answer(1_000_000 + 500_000 + offset, 1_000_000, 2_000_000).unwrap();
        for k in 0..129i64 {
            let tc1 = [i64::MIN, i64::MAX, -1, MAX_VEHICLE_CLOCK_NS + 1][(k % 4) as usize];
            assert_eq!(t.record_answer(tc1, 5_000_000, 6_000_000), None);
        }
        assert_eq!(t.dropped.out_of_bounds, 129);
        assert_eq!(t.offset_ns, Some(offset));
        // In bounds but 1 s off the established offset: a jump, dropped.
        assert_eq!(t.record_answer(7_000_000 + 500_000 + offset + 1_000_000_000, 7_000_000, 8_000_000), None);
        assert_eq!((t.dropped.offset_jumps, t.samples, t.offset_ns), (1, 1, Some(offset)));
        // A round trip beyond 10 s.
        assert_eq!(t.record_answer(offset, 0, MAX_ROUND_TRIP_NS + 1), None);
        assert_eq!(t.dropped.out_of_bounds, 130);
    }

    /// A vehicle that rebooted: its clock restarts and the answers agree on a new offset;
    /// after [`RESTART_AFTER`] of them it is taken. A genuine answer between forged ones
    /// keeps the established offset.
    #[test]
    fn the_offset_follows_a_reboot_but_not_a_forged_answer_between_genuine_ones() {
        let mut t = TimesyncStats::default();
        let answer = |t: &mut TimesyncStats, k: i64, offset: i64| {
            let ts1 = 1_000_000_000 * k;
            t.record_answer(ts1 + 1_000_000 + offset, ts1, ts1 + 2_000_000)
        };
        assert!(answer(&mut t, 1, 50_000_000_000).is_some());
        for k in 2..20 {
            answer(&mut t, 2 * k, 7_000_000_000);
            assert!(answer(&mut t, 2 * k + 1, 50_000_000_000).is_some());
        }
        assert_eq!((t.offset_ns, t.offset_restarts), (Some(50_000_000_000), 0));
        for k in 100..100 + i64::from(RESTART_AFTER) {
            assert_eq!(answer(&mut t, k, -40_000_000_000), None);
        }
        assert_eq!((t.offset_ns, t.offset_restarts), (Some(-40_000_000_000), 1));
        assert!(answer(&mut t, 200, -40_000_000_000).is_some());
    }

    /// Every extreme of the three inputs and of the offset: no overflow (the test profile
    /// checks), and what is taken is within the bounds.
    #[test]
    fn no_input_overflows_the_offset_or_round_trip_arithmetic() {
        let extremes =
            [i64::MIN, i64::MIN + 1, -MAX_ROUND_TRIP_NS, -1, 0, 1, MAX_ROUND_TRIP_NS, i64::MAX - 1, i64::MAX];
        let mut rng = SplitMix64::new(11);
        let mut values: Vec<i64> = extremes.to_vec();
        values.extend((0..20).map(|_| rng.next_u64() as i64));
        for &tc1 in &values {
            for &ts1 in &values {
                for &now in &values {
                    let mut t = TimesyncStats::default();
                    for _ in 0..3 {
                        if let Some(rtt_us) = t.record_answer(tc1, ts1, now) {
                            assert!((0.0..=1e7).contains(&rtt_us), "{tc1} {ts1} {now}: {rtt_us}");
                        }
                    }
                    for &offset in &values {
                        let _ = vehicle_now_us(now, offset);
                        let _ = age_on_arrival_us(now, offset, tc1 as u64);
                    }
                }
            }
        }
        assert_eq!(age_on_arrival_us(3_000_000, 1_000_000, 2_000), Some(2_000));
        assert_eq!(age_on_arrival_us(3_000_000, 1_000_000, 5_000), None, "stamped after its arrival");
        assert_eq!(vehicle_now_us(i64::MIN, i64::MIN), None);
        assert_eq!(vehicle_now_us(i64::MAX, i64::MAX), Some(i64::MAX as u64 / 1000));
    }
}
