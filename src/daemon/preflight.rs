//! The checks before arming that are not about the vehicles' poses, pure and unit-tested:
//! each link's TIMESYNC round trip and telemetry loss against what the flown law tolerates at
//! the flown rate (the measured map of MATH.md section 9), and the free space of the output
//! directory's file system against the recording's estimated size. The shell
//! (`super::flight`) measures; these functions decide and word the refusals.

use crate::guidance::GuidanceMode;
use crate::link::codec::LAND_SPEED_MPS;
use crate::link::stats::SequenceCounts;
use crate::mission::{Mission, OnComplete, VehicleName};
use crate::record::TraceFormat;
use crate::tlog::TlogPolicy;

/// The round trip `law` tolerates when the mission sets no `safety.max_round_trip_ms`, ms:
/// the continuous `gsmc` holds 3.6 mm at 1 ms each way and 71 mm at 2.5 ms (MATH.md section
/// 9's map), so 3 ms (the round trip includes the vehicle's own answer time, about 2 ms for
/// the built-in SITL on loopback at 1 kHz); `discrete-gsmc` holds millimetres up to 10 ms each
/// way and is bounded at twice that.
pub(crate) fn default_max_round_trip_ms(law: GuidanceMode) -> f64 {
    match law {
        GuidanceMode::Gsmc => 3.0,
        GuidanceMode::DiscreteGsmc | GuidanceMode::PdOnly => 40.0,
    }
}

/// The slowest guidance rate `law` is flown at over a real link, Hz (`None`: any): `gsmc`
/// chatters below about 250 Hz, `discrete-gsmc` was measured from 50 Hz.
pub(crate) fn min_rate_hz(law: GuidanceMode) -> Option<f64> {
    match law {
        GuidanceMode::Gsmc => Some(250.0),
        GuidanceMode::DiscreteGsmc => Some(50.0),
        GuidanceMode::PdOnly => None,
    }
}

/// What a link must show before arming.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LinkBounds {
    pub(crate) law: GuidanceMode,
    /// The guidance rate, Hz.
    pub(crate) rate_hz: f64,
    /// `safety.max_round_trip_ms`, else [`default_max_round_trip_ms`].
    pub(crate) max_round_trip_ms: f64,
    /// `safety.max_loss_fraction`.
    pub(crate) max_loss_fraction: f64,
}

impl LinkBounds {
    /// The mission's bounds for `law` at `rate_hz`.
    pub(crate) fn new(mission: &Mission, law: GuidanceMode, rate_hz: f64) -> LinkBounds {
        LinkBounds {
            law,
            rate_hz,
            max_round_trip_ms: mission.safety.max_round_trip_ms.unwrap_or_else(|| default_max_round_trip_ms(law)),
            max_loss_fraction: mission.safety.max_loss_fraction,
        }
    }

    /// What to do about a link too slow or too lossy for this law.
    fn advice(&self) -> &'static str {
        match self.law {
            GuidanceMode::Gsmc => {
                "fly with guidance.law = \"discrete-gsmc\" (or --guidance discrete-gsmc), which holds millimetres up to 10 ms each way, or over a faster link"
            }
            GuidanceMode::DiscreteGsmc | GuidanceMode::PdOnly => {
                "fly over a faster, cleaner link (discrete-gsmc was measured to hold millimetres up to 10 ms each way and 5 % loss)"
            }
        }
    }
}

/// One link as measured over the preflight window.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LinkFigures {
    pub(crate) vehicle: VehicleName,
    /// The TIMESYNC round trips answered in the window, ms.
    pub(crate) round_trips_ms: Vec<f64>,
    /// Frames from the vehicle's autopilot received, missing from its sequence (a late frame
    /// takes its loss back), late and copied in the window.
    pub(crate) sequence: SequenceCounts,
    /// The window's length, s.
    pub(crate) window_s: f64,
}

impl LinkFigures {
    /// The median round trip, ms (robust to one answer delayed by a stalled machine).
    pub(crate) fn round_trip_ms(&self) -> Option<f64> {
        let mut sorted: Vec<f64> = self.round_trips_ms.iter().copied().filter(|r| r.is_finite()).collect();
        if sorted.is_empty() {
            return None;
        }
        sorted.sort_by(f64::total_cmp);
        Some(sorted[sorted.len() / 2])
    }
}

/// The guidance rate against what `bounds.law` is flown at, one sentence when it is too slow.
pub(crate) fn check_rate(bounds: &LinkBounds) -> Option<String> {
    let min_hz = min_rate_hz(bounds.law)?;
    (bounds.rate_hz < min_hz).then(|| {
        format!(
            "the guidance rate {} Hz is below the {min_hz} Hz that guidance.law = \"{}\" needs; {}",
            bounds.rate_hz,
            bounds.law,
            match bounds.law {
                GuidanceMode::Gsmc => "fly with guidance.law = \"discrete-gsmc\" or at 250 Hz or more",
                _ => "fly at a higher rate",
            }
        )
    })
}

/// What is wrong with one link before arming.
#[derive(Debug, Clone, Copy, PartialEq)]
enum LinkProblem {
    /// No telemetry in the window.
    Silent,
    /// No TIMESYNC answer in the window.
    NoTimesync,
    /// The median round trip, ms, over this many answers, beyond the bound.
    RoundTrip { ms: f64, answers: usize },
    /// The telemetry loss fraction, frames lost and expected, beyond the bound.
    Loss { fraction: f64, lost: u64, frames: u64 },
}

impl LinkProblem {
    /// The problem's figure: the round trip in ms, the loss in %.
    fn figure(&self) -> Option<f64> {
        match self {
            LinkProblem::RoundTrip { ms, .. } => Some(*ms),
            LinkProblem::Loss { fraction, .. } => Some(fraction * 100.0),
            LinkProblem::Silent | LinkProblem::NoTimesync => None,
        }
    }

    /// Problems of one kind are worded together.
    fn kind(&self) -> usize {
        match self {
            LinkProblem::Silent => 0,
            LinkProblem::NoTimesync => 1,
            LinkProblem::RoundTrip { .. } => 2,
            LinkProblem::Loss { .. } => 3,
        }
    }
}

/// One link's figures against `bounds`.
fn link_problems(figures: &LinkFigures, bounds: &LinkBounds) -> Vec<LinkProblem> {
    let mut problems = Vec::new();
    let sequence = figures.sequence;
    if sequence.received == 0 {
        problems.push(LinkProblem::Silent);
    }
    match figures.round_trip_ms() {
        None => problems.push(LinkProblem::NoTimesync),
        Some(ms) if ms > bounds.max_round_trip_ms => {
            problems.push(LinkProblem::RoundTrip { ms, answers: figures.round_trips_ms.len() });
        }
        Some(_) => {}
    }
    let fraction = sequence.loss_fraction();
    if fraction > bounds.max_loss_fraction {
        problems.push(LinkProblem::Loss { fraction, lost: sequence.lost, frames: sequence.distinct() + sequence.lost });
    }
    problems
}

/// Every link's figures against `bounds`, one sentence per kind of problem: a problem of one
/// vehicle is worded with its figure, one shared by several names them (as id ranges) with
/// the range of their figures, so a fleet of 254 on a slow network gets one sentence, not 254.
pub(crate) fn check_links(links: &[LinkFigures], bounds: &LinkBounds) -> Vec<String> {
    let found: Vec<(&VehicleName, LinkProblem)> =
        links.iter().flat_map(|f| link_problems(f, bounds).into_iter().map(move |p| (&f.vehicle, p))).collect();
    let mut kinds: Vec<usize> = found.iter().map(|(_, p)| p.kind()).collect();
    kinds.sort_unstable();
    kinds.dedup();
    let window_s = links.first().map_or(0.0, |f| f.window_s);
    kinds
        .into_iter()
        .map(|kind| {
            let group: Vec<(&VehicleName, LinkProblem)> =
                found.iter().copied().filter(|(_, p)| p.kind() == kind).collect();
            word(&group, bounds, window_s)
        })
        .collect()
}

/// One sentence for problems of one kind, `group` non-empty.
fn word(group: &[(&VehicleName, LinkProblem)], bounds: &LinkBounds, window_s: f64) -> String {
    let law = bounds.law;
    let names: Vec<&VehicleName> = group.iter().map(|(v, _)| *v).collect();
    let who = match names.as_slice() {
        [one] => format!("vehicle {one}"),
        many => format!("vehicles {} ({} of them)", name_ranges(many), many.len()),
    };
    let exceed = if group.len() == 1 { "exceeds" } else { "exceed" };
    // The group's figures (one kind, so one unit) from lowest to highest.
    let figures = group.iter().filter_map(|(_, p)| p.figure());
    let (low, high) = figures.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| (lo.min(x), hi.max(x)));
    match group[0].1 {
        LinkProblem::Silent => format!("{who} sent no telemetry in the {window_s:.1} s preflight"),
        LinkProblem::NoTimesync => format!(
            "{who} answered no TIMESYNC request in the {window_s:.1} s preflight: the round trip cannot be measured"
        ),
        LinkProblem::RoundTrip { ms, answers } => {
            let figure = if group.len() == 1 {
                format!("TIMESYNC round trip {ms:.2} ms (median of {answers})")
            } else {
                format!("TIMESYNC round trips {low:.2}–{high:.2} ms (each the median of its answers)")
            };
            format!(
                "{who}: {figure} {exceed} safety.max_round_trip_ms = {} ms for guidance.law = \"{law}\" at {} Hz; {}",
                bounds.max_round_trip_ms,
                bounds.rate_hz,
                bounds.advice()
            )
        }
        LinkProblem::Loss { fraction, lost, frames } => {
            let figure = if group.len() == 1 {
                format!("telemetry loss {:.1} % ({lost} of {frames} frames)", fraction * 100.0)
            } else {
                format!("telemetry loss {low:.1}–{high:.1} %")
            };
            format!(
                "{who}: {figure} exceeds safety.max_loss_fraction = {} for guidance.law = \"{law}\"; {}",
                bounds.max_loss_fraction,
                bounds.advice()
            )
        }
    }
}

/// Vehicle names as ascending ranges of system ids, per network: `1–3, 7, 9–254`, or on a
/// mission's networks `north/1–3, north/7, south/9–250` (an id alone is ambiguous there).
fn name_ranges(names: &[&VehicleName]) -> String {
    let mut sorted: Vec<&VehicleName> = names.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    // (network, first id, last id) of each run of consecutive ids on one network.
    let mut ranges: Vec<(Option<&str>, u8, u8)> = Vec::new();
    for name in sorted {
        let (network, id) = match name {
            VehicleName::Id(id) => (None, *id),
            VehicleName::Named { network, id } => (Some(&**network), *id),
        };
        match ranges.last_mut() {
            Some((n, _, end)) if *n == network && u16::from(*end) + 1 == u16::from(id) => *end = id,
            _ => ranges.push((network, id, id)),
        }
    }
    let words: Vec<String> = ranges
        .iter()
        .map(|&(network, a, b)| {
            let prefix = network.map_or(String::new(), |n| format!("{n}/"));
            if a == b {
                format!("{prefix}{a}")
            } else {
                format!("{prefix}{a}–{b}")
            }
        })
        .collect();
    words.join(", ")
}

/// Bytes of one trace row of `format`, an upper bound of what was measured in lockstep: CSV
/// 651 B (the paper's mission, 42 000 rows) and 653 B (`config/short.toml`, 13 500 rows)
/// before the mission clock's columns, 666 B (the short one) with them; a paused flight's
/// `tau_s` has all 17 digits where an unpaused one repeats `t_s`, up to 18 B more. Parquet
/// (zstd) 91 B at 1 kHz and 98 B at 250 Hz (the paper's), 99 B (the short one), 100.5 B with
/// the clock. Tested against a flight in `tests/fly/recording.rs`.
pub(crate) fn trace_row_bytes(format: TraceFormat) -> u64 {
    match format {
        TraceFormat::Csv => 700,
        TraceFormat::Parquet => 110,
    }
}

/// Bytes of `flight.tlog` per vehicle and guidance tick (ODOMETRY in, the setpoints out, each
/// with its stamp), and per vehicle and second (heartbeats, TIMESYNC, the setpoint report at
/// up to 50 Hz): fitted to the paper's mission flown in lockstep at 1 kHz (24.0 MB, 20 322
/// ticks of 3 vehicles) and 250 Hz (6.41 MB, 5 097 ticks): 385 B a tick, 8.6 kB a second.
pub(crate) const TLOG_BYTES_PER_TICK: u64 = 390;
/// See [`TLOG_BYTES_PER_TICK`].
pub(crate) const TLOG_BYTES_PER_SECOND: u64 = 9_000;

/// The lifecycle around the mission (discovery, handshake, preflight, hold stream, Offboard,
/// arming), s: 6.3 s in lockstep, more in real time.
const LIFECYCLE_S: f64 = 10.0;

/// How much the recording of a flight takes, estimated from the measured per-row and per-tick
/// figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordingEstimate {
    /// The trace, bytes.
    pub trace_bytes: u64,
    /// The Parquet trace's crash copy (`trace.parts/`, docs/TRACE.md), bytes: the same rows
    /// again, held on disk until the trace is closed; 0 for CSV, which is its own crash copy.
    pub(crate) crash_copy_bytes: u64,
    /// `flight.tlog`, bytes.
    pub tlog_bytes: u64,
    /// The space held back for the end of the recording, bytes.
    pub(crate) ballast_bytes: u64,
}

impl RecordingEstimate {
    /// Everything the flight writes.
    pub(crate) fn total_bytes(&self) -> u64 {
        self.trace_bytes + self.crash_copy_bytes + self.tlog_bytes + self.ballast_bytes
    }
}

/// Bytes of `flight.tlog` per vehicle and second under [`TlogPolicy::Decimated`]: the seven
/// high-rate streams at [`crate::tlog::DECIMATED_RATE_HZ`] each (ODOMETRY's 253-byte records
/// 2.5 kB of it) and every low-rate frame, whatever the guidance rate (below the full
/// figure at every rate: that counts the setpoint report's 50 Hz). The short mission flown in real time at 1 kHz wrote
/// 6.75 kB a vehicle and second (192 kB, 3 vehicles, 9.49 s). A lockstep flight writes less:
/// its stamps are wall time, which runs faster than its mission.
pub(crate) const TLOG_DECIMATED_BYTES_PER_SECOND: u64 = 8_000;

/// `flight.tlog`'s bytes per vehicle and second of flight at `rate_hz` under `policy`.
fn tlog_bytes_per_vehicle_second(rate_hz: f64, policy: TlogPolicy) -> f64 {
    let full = rate_hz * TLOG_BYTES_PER_TICK as f64 + TLOG_BYTES_PER_SECOND as f64;
    match policy {
        TlogPolicy::Full => full,
        TlogPolicy::Decimated => TLOG_DECIMATED_BYTES_PER_SECOND as f64,
    }
}

/// The recording of `mission` flown at `rate_hz`, its trace at `trace_rate_hz` (`None`: every
/// tick) in `format`, its tlog under `tlog`.
pub fn estimate_recording(
    mission: &Mission,
    rate_hz: f64,
    trace_rate_hz: Option<f64>,
    format: TraceFormat,
    tlog: TlogPolicy,
    ballast_bytes: u64,
) -> RecordingEstimate {
    let vehicles = mission.vehicles.len() as f64;
    let recorded_s = mission.fly.duration_s + mission.fly.hold_s;
    let landing_s = match mission.fly.on_complete {
        OnComplete::Land => {
            mission.legs.last().map_or(0.0, |leg| leg.formation.final_position_m.z.abs()) / LAND_SPEED_MPS
        }
        OnComplete::Hold => 0.0,
    };
    let flight_s = recorded_s + landing_s + LIFECYCLE_S + mission.safety.preflight_s;
    let rows = vehicles * recorded_s * trace_rate_hz.unwrap_or(rate_hz);
    let tlog = vehicles * flight_s * tlog_bytes_per_vehicle_second(rate_hz, tlog);
    let trace_bytes = (rows * trace_row_bytes(format) as f64).ceil() as u64;
    RecordingEstimate {
        trace_bytes,
        crash_copy_bytes: if format == TraceFormat::Parquet { trace_bytes } else { 0 },
        tlog_bytes: tlog.ceil() as u64,
        ballast_bytes,
    }
}

/// Free space is refused below this many times the estimate.
pub(crate) const DISK_MARGIN: u64 = 2;

/// The free bytes of the file system of `path` against the estimate, one sentence when it is
/// short.
pub(crate) fn check_disk(path: &std::path::Path, free_bytes: u64, estimate: &RecordingEstimate) -> Option<String> {
    let needed = estimate.total_bytes().saturating_mul(DISK_MARGIN);
    (free_bytes < needed).then(|| {
        format!(
            "{} has {free_bytes} bytes free; the recording needs about {} bytes (trace {}, its crash copy {}, flight.tlog {}, reserve {}) and {DISK_MARGIN}× that, {needed} bytes, is required: free some space or record elsewhere (--out)",
            path.display(),
            estimate.total_bytes(),
            estimate.trace_bytes,
            estimate.crash_copy_bytes,
            estimate.tlog_bytes,
            estimate.ballast_bytes
        )
    })
}

/// The bytes an unprivileged writer may still use on the file system of `path`.
pub(crate) fn free_bytes(path: &std::path::Path) -> std::io::Result<u64> {
    let stat = nix::sys::statvfs::statvfs(path).map_err(std::io::Error::from)?;
    // Both are u64 on 64-bit Linux, narrower elsewhere.
    #[allow(clippy::unnecessary_cast)]
    let (blocks, block_bytes) = (stat.blocks_available() as u64, stat.fragment_size() as u64);
    Ok(blocks.saturating_mul(block_bytes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::stats::SequenceTracker;

    fn mission() -> Mission {
        Mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml"))).unwrap()
    }

    /// A link whose autopilot's frames came with sequence gaps of `gaps[k]`.
    fn figures(round_trips_ms: &[f64], gaps: &[u8]) -> LinkFigures {
        let mut sequence = SequenceTracker::default();
        let mut seq = 0u8;
        for gap in gaps {
            seq = seq.wrapping_add(1 + gap);
            sequence.record(seq, u16::from(seq));
        }
        LinkFigures {
            vehicle: 2.into(),
            round_trips_ms: round_trips_ms.to_vec(),
            sequence: sequence.counts(),
            window_s: 2.0,
        }
    }

    #[test]
    fn the_default_round_trip_bound_is_the_laws() {
        let m = mission();
        assert_eq!(LinkBounds::new(&m, GuidanceMode::Gsmc, 1000.0).max_round_trip_ms, 3.0);
        assert_eq!(LinkBounds::new(&m, GuidanceMode::DiscreteGsmc, 1000.0).max_round_trip_ms, 40.0);
        assert_eq!(LinkBounds::new(&m, GuidanceMode::DiscreteGsmc, 1000.0).max_loss_fraction, 0.10);
    }

    #[test]
    fn a_slow_link_is_refused_for_gsmc_and_the_remedy_named() {
        let bounds = LinkBounds::new(&mission(), GuidanceMode::Gsmc, 1000.0);
        let problems = check_links(&[figures(&[40.2, 41.0, 39.9], &[0; 2000])], &bounds);
        assert_eq!(problems.len(), 1, "{problems:?}");
        let p = &problems[0];
        assert!(p.starts_with("vehicle 2: TIMESYNC round trip 40.20 ms"), "{p}");
        assert!(p.contains("safety.max_round_trip_ms = 3 ms") && p.contains("\"gsmc\" at 1000 Hz"), "{p}");
        assert!(p.contains("guidance.law = \"discrete-gsmc\""), "{p}");
        let discrete = LinkBounds::new(&mission(), GuidanceMode::DiscreteGsmc, 1000.0);
        assert!(
            check_links(&[figures(&[39.0, 39.5, 80.0], &[0; 2000])], &discrete).is_empty(),
            "the median, not one outlier"
        );
    }

    /// A 1 % reordered link, nothing lost: the preflight sees no loss (the late frames fill
    /// their gaps), where reading a late frame as 255 lost ones refused it for 45-70 %.
    #[test]
    fn a_reordered_link_is_not_refused_for_loss() {
        let bounds = LinkBounds::new(&mission(), GuidanceMode::DiscreteGsmc, 200.0);
        let mut sequence = SequenceTracker::default();
        for k in 0..2000u16 {
            // Every hundredth frame arrives three frames late.
            let n = match k % 100 {
                50 => k + 1,
                51 => k + 1,
                52 => k + 1,
                53 => k - 3,
                _ => k,
            };
            sequence.record((n & 0xFF) as u8, n);
        }
        let figures = LinkFigures { sequence: sequence.counts(), ..figures(&[1.0], &[]) };
        assert_eq!((figures.sequence.lost, figures.sequence.late), (0, 20));
        assert!(check_links(&[figures], &bounds).is_empty());
    }

    #[test]
    fn loss_silence_and_no_timesync_are_refused() {
        let bounds = LinkBounds::new(&mission(), GuidanceMode::DiscreteGsmc, 100.0);
        // 150 frames, every third after a gap of one: 50 lost of 200.
        let gaps: Vec<u8> = (0..150).map(|k| u8::from(k % 3 == 2)).collect();
        let lossy = check_links(&[figures(&[1.0], &gaps)], &bounds);
        assert_eq!(lossy.len(), 1);
        assert!(lossy[0].contains("telemetry loss 25.0 % (50 of 200 frames)") && lossy[0].contains("0.1"), "{lossy:?}");
        let silent = check_links(&[figures(&[], &[])], &bounds);
        assert_eq!(silent.len(), 2, "{silent:?}");
        assert!(silent[1].contains("answered no TIMESYNC request"), "{silent:?}");
    }

    /// A fleet on one slow, lossy network: one sentence per kind, the vehicles as id ranges
    /// and the figures as their range; a problem of one vehicle keeps its own figure.
    #[test]
    fn a_fleets_problems_are_worded_once_per_kind() {
        let bounds = LinkBounds::new(&mission(), GuidanceMode::Gsmc, 1000.0);
        let gaps: Vec<u8> = (0..150).map(|k| u8::from(k % 3 == 2)).collect();
        let mut links: Vec<LinkFigures> = (1..=254u8)
            .filter(|id| *id != 245)
            .map(|id| LinkFigures { vehicle: id.into(), ..figures(&[3.5 + f64::from(id) * 0.01], &[0; 100]) })
            .collect();
        links[9] = LinkFigures { vehicle: 10.into(), ..figures(&[3.6], &gaps) };
        let problems = check_links(&links, &bounds);
        assert_eq!(problems.len(), 2, "{problems:?}");
        assert!(
            problems[0].starts_with("vehicles 1–244, 246–254 (253 of them): TIMESYNC round trips 3.51–6.04 ms"),
            "{}",
            problems[0]
        );
        assert!(problems[0].contains("ms (each the median of its answers) exceed safety"), "{}", problems[0]);
        assert_eq!(problems[0].matches("fly with").count(), 1, "the remedy once: {}", problems[0]);
        assert!(problems[1].starts_with("vehicle 10: telemetry loss 25.0 % (50 of 200 frames)"), "{}", problems[1]);
        let ids: Vec<VehicleName> = [7, 1, 2, 3, 9, 10, 254].map(VehicleName::Id).into();
        assert_eq!(name_ranges(&ids.iter().collect::<Vec<_>>()), "1–3, 7, 9–10, 254");
    }

    /// On a mission's networks a range is of one network's ids: `n0/5` and `n1/5` are two
    /// vehicles, and `n0/251` and `n1/1` are not consecutive.
    #[test]
    fn ranges_on_networks_name_each_network() {
        let named = |network: &str, id: u8| VehicleName::Named { network: network.into(), id };
        let names = [named("n1", 1), named("n0", 6), named("n0", 5), named("n0", 251), named("n1", 2), named("n1", 5)];
        assert_eq!(name_ranges(&names.iter().collect::<Vec<_>>()), "n0/5–6, n0/251, n1/1–2, n1/5");
    }

    #[test]
    fn gsmc_below_250_hz_is_refused() {
        let m = mission();
        assert!(check_rate(&LinkBounds::new(&m, GuidanceMode::Gsmc, 250.0)).is_none());
        let slow = check_rate(&LinkBounds::new(&m, GuidanceMode::Gsmc, 100.0)).unwrap();
        assert!(slow.contains("100 Hz") && slow.contains("discrete-gsmc"), "{slow}");
        assert!(check_rate(&LinkBounds::new(&m, GuidanceMode::DiscreteGsmc, 50.0)).is_none());
        assert!(check_rate(&LinkBounds::new(&m, GuidanceMode::PdOnly, 1.0)).is_none());
    }

    #[test]
    fn the_estimate_scales_with_vehicles_rate_and_format() {
        let m = mission();
        let csv = estimate_recording(&m, 1000.0, None, TraceFormat::Csv, TlogPolicy::Full, 0);
        // 3 vehicles × 14 s × 1000 Hz rows; the tlog over 14 + 10 + 2 s.
        assert_eq!(csv.trace_bytes, 42_000 * 700);
        assert_eq!(csv.crash_copy_bytes, 0, "a CSV trace is flushed in place");
        assert_eq!(csv.tlog_bytes, 3 * 26 * (1000 * 390 + 9000));
        let parquet = estimate_recording(&m, 1000.0, Some(100.0), TraceFormat::Parquet, TlogPolicy::Full, 4 << 20);
        assert_eq!(parquet.trace_bytes, 4_200 * 110);
        assert_eq!(parquet.crash_copy_bytes, parquet.trace_bytes, "the parts hold every row until the close");
        assert_eq!(parquet.total_bytes(), 2 * parquet.trace_bytes + parquet.tlog_bytes + (4 << 20));
        // Decimated (the default): whatever the rate, below the full figure even at 1 Hz.
        for rate_hz in [1000.0, 100.0, 1.0] {
            let decimated = estimate_recording(&m, rate_hz, None, TraceFormat::Csv, TlogPolicy::Decimated, 0);
            assert_eq!(decimated.tlog_bytes, 3 * 26 * TLOG_DECIMATED_BYTES_PER_SECOND, "at {rate_hz} Hz");
            assert!(decimated.tlog_bytes < 3 * 26 * (390 + 9000));
        }
    }

    /// 254 vehicles for an hour at 100 Hz: 44 GB of tlog in full, 7.3 GB decimated.
    #[test]
    fn a_large_formation_s_tlog_is_bounded_by_the_decimation() {
        let per_hour = |policy| (3600.0 * 254.0 * tlog_bytes_per_vehicle_second(100.0, policy)) as u64;
        assert_eq!(per_hour(TlogPolicy::Full), 3600 * 254 * (100 * 390 + 9000));
        assert_eq!(per_hour(TlogPolicy::Decimated), 3600 * 254 * TLOG_DECIMATED_BYTES_PER_SECOND);
    }

    #[test]
    fn short_free_space_is_refused_with_the_path_and_both_figures() {
        let estimate =
            RecordingEstimate { trace_bytes: 500, crash_copy_bytes: 100, tlog_bytes: 300, ballast_bytes: 100 };
        let path = std::path::Path::new("/flights/1");
        assert!(check_disk(path, 2000, &estimate).is_none());
        let short = check_disk(path, 1999, &estimate).unwrap();
        assert!(short.starts_with("/flights/1 has 1999 bytes free") && short.contains("2000 bytes"), "{short}");
    }

    #[test]
    fn the_free_space_of_a_real_directory_is_read() {
        let free = free_bytes(std::path::Path::new(env!("CARGO_MANIFEST_DIR"))).unwrap();
        assert!(free > 0);
        assert!(free_bytes(std::path::Path::new("/no/such/directory")).is_err());
    }
}
