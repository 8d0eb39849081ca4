//! What the links hand to the ground stations (`fly --gcs`): the `GcsTap` each vehicle link
//! forwards its autopilot's telemetry frames through, as received (the header keeps the
//! vehicle's own system and component ids), decimated per message id to the GCS rate and
//! queued with one non-blocking send; and the companion's own messages to a GCS (STATUSTEXT
//! in chunks, NAMED_VALUE_FLOAT). The task that sends them is `crate::daemon::gcs`.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavMessage, MavSeverity, NAMED_VALUE_FLOAT_DATA, STATUSTEXT_DATA};
use tokio::sync::mpsc;

use crate::sync::lock;

/// Largest MAVLink 2 frame: header 10, payload 255, checksum 2, signature 13 bytes.
pub(crate) const FRAME_MAX: usize = 280;
/// Default rate of every forwarded message, per message id per vehicle, Hz.
pub const DEFAULT_GCS_RATE_HZ: f64 = 10.0;
/// Frames and texts queued for the ground stations before new ones are dropped (counted).
pub(crate) const GCS_QUEUE: usize = 4096;
/// STATUSTEXT's text field, bytes.
const TEXT_CHUNK: usize = 50;
/// NAMED_VALUE_FLOAT's name field, bytes.
const NAME_MAX: usize = 10;

/// The autopilot messages forwarded to a ground station, by id (STATUSTEXT is never
/// decimated: every refusal reaches the GCS).
pub(crate) const FORWARDED: [(u32, &str); 13] = [
    (0, "HEARTBEAT"),
    (1, "SYS_STATUS"),
    (24, "GPS_RAW_INT"),
    (30, "ATTITUDE"),
    (31, "ATTITUDE_QUATERNION"),
    (32, "LOCAL_POSITION_NED"),
    (33, "GLOBAL_POSITION_INT"),
    (74, "VFR_HUD"),
    (147, "BATTERY_STATUS"),
    (242, "HOME_POSITION"),
    (245, "EXTENDED_SYS_STATE"),
    (STATUSTEXT_ID, "STATUSTEXT"),
    (331, "ODOMETRY"),
];
const STATUSTEXT_ID: u32 = 253;

/// One frame's bytes, without an allocation.
#[derive(Clone, Copy)]
pub(crate) struct FrameBytes {
    bytes: [u8; FRAME_MAX],
    length: usize,
}

impl FrameBytes {
    /// A copy of `bytes` (`None`: longer than a MAVLink frame).
    pub(crate) fn copy(bytes: &[u8]) -> Option<FrameBytes> {
        let mut frame = FrameBytes { bytes: [0; FRAME_MAX], length: bytes.len() };
        frame.bytes.get_mut(..bytes.len())?.copy_from_slice(bytes);
        Some(frame)
    }

    /// The frame's bytes.
    pub(crate) fn bytes(&self) -> &[u8] {
        &self.bytes[..self.length]
    }
}

/// What goes to the ground stations. A frame is held inline so that forwarding one
/// allocates nothing (the queue's 4096 slots take 1.2 MB).
#[allow(clippy::large_enum_variant)]
pub(crate) enum GcsItem {
    /// A vehicle's frame, as received.
    Frame(FrameBytes),
    /// A line of the companion's, sent as STATUSTEXT.
    Text(MavSeverity, String),
}

/// What the tap counts.
#[derive(Debug, Default)]
pub(crate) struct GcsCounters {
    /// Vehicle frames queued for the ground stations.
    pub(crate) frames_queued: AtomicU64,
    /// Frames and texts dropped because the queue was full.
    pub(crate) dropped: AtomicU64,
}

/// The queue to the ground stations and its rate, shared by every link and the lifecycle.
#[derive(Clone)]
pub(crate) struct GcsTap {
    sender: mpsc::Sender<GcsItem>,
    period: Duration,
    counters: Arc<GcsCounters>,
}

impl std::fmt::Debug for GcsTap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GcsTap").field("period", &self.period).finish_non_exhaustive()
    }
}

impl GcsTap {
    /// A tap forwarding each message id of each vehicle at most at `rate_hz`, and the
    /// receiving end of its queue.
    pub(crate) fn new(rate_hz: f64) -> (GcsTap, mpsc::Receiver<GcsItem>) {
        let (sender, receiver) = mpsc::channel(GCS_QUEUE);
        let period = Duration::from_secs_f64(1.0 / rate_hz);
        (GcsTap { sender, period, counters: Arc::default() }, receiver)
    }

    pub(crate) fn counters(&self) -> &GcsCounters {
        &self.counters
    }

    /// Queues a companion's line for every ground station (dropped, and counted, when the
    /// queue is full).
    pub(crate) fn text(&self, severity: MavSeverity, text: impl Into<String>) {
        self.queue(GcsItem::Text(severity, text.into()));
    }

    fn queue(&self, item: GcsItem) -> bool {
        let queued = self.sender.try_send(item).is_ok();
        if !queued {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
        }
        queued
    }
}

/// One link's end of the tap: when each message id was last forwarded.
#[derive(Debug)]
pub(crate) struct LinkTap {
    tap: GcsTap,
    last: Mutex<[Option<Instant>; FORWARDED.len()]>,
}

impl LinkTap {
    /// A link's end of `tap`.
    pub(crate) fn new(tap: GcsTap) -> LinkTap {
        LinkTap { tap, last: Mutex::new([None; FORWARDED.len()]) }
    }

    /// Forwards the frame `bytes` of message `message_id` received at `now` if that id is
    /// forwarded and its last frame went out a period or more ago. Costs a table look-up, a
    /// compare and, about `rate` times a second per id, a copy and a non-blocking send.
    pub(crate) fn offer(&self, message_id: u32, bytes: &[u8], now: Instant) {
        let Some(slot) = FORWARDED.iter().position(|(id, _)| *id == message_id) else {
            return;
        };
        if message_id != STATUSTEXT_ID {
            let mut last = lock(&self.last);
            if last[slot].is_some_and(|at| now.saturating_duration_since(at) < self.tap.period) {
                return;
            }
            last[slot] = Some(now);
        }
        if let Some(frame) = FrameBytes::copy(bytes) {
            if self.tap.queue(GcsItem::Frame(frame)) {
                self.tap.counters.frames_queued.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// `text` as STATUSTEXT messages: one when it fits in 50 bytes, otherwise chunks of 50 bytes
/// sharing the non-zero `id`, numbered from 0 (a text of a whole number of chunks ends with
/// an empty one, whose null ends it). At most 256 chunks; the rest is cut.
pub(crate) fn statustext(severity: MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    let text = ascii(text);
    let bytes = text.as_bytes();
    let message = |chunk: &[u8], id: u16, chunk_seq: u8| {
        let mut field = [0u8; TEXT_CHUNK];
        field[..chunk.len()].copy_from_slice(chunk);
        MavMessage::STATUSTEXT(STATUSTEXT_DATA { severity, text: field.into(), id, chunk_seq })
    };
    if bytes.len() <= TEXT_CHUNK {
        return vec![message(bytes, 0, 0)];
    }
    let mut chunks: Vec<&[u8]> = bytes.chunks(TEXT_CHUNK).collect();
    if bytes.len() % TEXT_CHUNK == 0 {
        chunks.push(&[]);
    }
    chunks.iter().take(256).enumerate().map(|(seq, chunk)| message(chunk, id.max(1), seq as u8)).collect()
}

/// `text` in ASCII, for STATUSTEXT: a text longer than one chunk is cut into chunks of exactly
/// 50 bytes (a shorter chunk ends it), so a cut can fall inside a UTF-8 character, which a
/// ground station that decodes chunk by chunk (pymavlink) shows garbled. The symbols this
/// companion writes become their ASCII spellings, anything else `?`.
fn ascii(text: &str) -> std::borrow::Cow<'_, str> {
    if text.is_ascii() {
        return std::borrow::Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            c if c.is_ascii() => out.push(c),
            '→' => out.push_str("->"),
            '–' | '—' | '−' => out.push('-'),
            '≥' => out.push_str(">="),
            '≤' => out.push_str("<="),
            '²' => out.push_str("^2"),
            '³' => out.push_str("^3"),
            'µ' | 'μ' => out.push('u'),
            '°' => out.push_str(" deg"),
            '×' => out.push('x'),
            'τ' => out.push_str("tau"),
            'ρ' => out.push_str("rho"),
            'σ' => out.push_str("sigma"),
            _ => out.push('?'),
        }
    }
    std::borrow::Cow::Owned(out)
}

/// NAMED_VALUE_FLOAT `name` (cut to its 10 bytes) = `value`.
pub(crate) fn named_value(time_boot_ms: u32, name: &str, value: f32) -> MavMessage {
    let mut field = [0u8; NAME_MAX];
    let length = name.len().min(NAME_MAX);
    field[..length].copy_from_slice(&name.as_bytes()[..length]);
    MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA { time_boot_ms, value, name: field.into() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ground_stations_line_is_ascii_so_no_chunk_cuts_a_character() {
        let line = "ACCEPTED: pausing: the mission clock's rate 1 → 0 over 1.47 s from t = 3.041 s (τ ≥ 2 m/s²)";
        let chunks = statustext(MavSeverity::MAV_SEVERITY_INFO, line, 7);
        let mut joined = Vec::new();
        for chunk in &chunks {
            let (_, _, text) = text_of(chunk);
            assert!(text.is_ascii(), "{text:?}");
            joined.extend_from_slice(text.as_bytes());
        }
        let expected =
            "ACCEPTED: pausing: the mission clock's rate 1 -> 0 over 1.47 s from t = 3.041 s (tau >= 2 m/s^2)";
        assert_eq!(String::from_utf8(joined).unwrap(), expected);
        assert_eq!(ascii("plain"), "plain");
        assert_eq!(ascii("a ✓ b"), "a ? b");
    }

    fn text_of(message: &MavMessage) -> (u16, u8, String) {
        let MavMessage::STATUSTEXT(data) = message else { panic!("not a STATUSTEXT") };
        let text = data.text.to_str().unwrap().trim_end_matches('\0').to_owned();
        (data.id, data.chunk_seq, text)
    }

    #[test]
    fn a_short_text_is_one_message_and_a_long_one_numbered_chunks() {
        let short = statustext(MavSeverity::MAV_SEVERITY_INFO, "mission started", 7);
        assert_eq!(short.iter().map(text_of).collect::<Vec<_>>(), vec![(0, 0, "mission started".to_owned())]);
        let long = "x".repeat(120);
        let chunks: Vec<_> = statustext(MavSeverity::MAV_SEVERITY_CRITICAL, &long, 7).iter().map(text_of).collect();
        assert_eq!(chunks.len(), 3);
        assert_eq!((chunks[2].0, chunks[2].1, chunks[2].2.len()), (7, 2, 20));
        let exact = statustext(MavSeverity::MAV_SEVERITY_INFO, &"y".repeat(100), 0);
        assert_eq!(
            exact.iter().map(text_of).map(|(id, seq, t)| (id, seq, t.len())).collect::<Vec<_>>(),
            [(1, 0, 50), (1, 1, 50), (1, 2, 0)]
        );
    }

    #[test]
    fn a_name_is_cut_to_ten_bytes() {
        let MavMessage::NAMED_VALUE_FLOAT(data) = named_value(5, "s_abs_12345", 0.5) else { panic!() };
        assert_eq!(data.name.to_str().unwrap().trim_end_matches('\0'), "s_abs_1234");
        assert_eq!((data.time_boot_ms, data.value), (5, 0.5));
    }

    #[test]
    fn each_message_id_is_forwarded_at_most_once_a_period_and_others_not_at_all() {
        let (tap, mut receiver) = GcsTap::new(10.0);
        let link = LinkTap::new(tap.clone());
        let t0 = Instant::now();
        for k in 0..100u64 {
            // 1 kHz of ATTITUDE_QUATERNION for 0.1 s, and a SET_POSITION_TARGET echo.
            let at = t0 + Duration::from_millis(k);
            link.offer(31, &[0xfd, 1, 2], at);
            link.offer(85, &[0xfd, 3], at);
        }
        link.offer(31, &[0xfd, 4], t0 + Duration::from_millis(100));
        link.offer(STATUSTEXT_ID, &[0xfd, 5], t0);
        link.offer(STATUSTEXT_ID, &[0xfd, 6], t0);
        let mut got = Vec::new();
        while let Ok(GcsItem::Frame(frame)) = receiver.try_recv() {
            got.push(frame.bytes().to_vec());
        }
        assert_eq!(got, vec![vec![0xfd, 1, 2], vec![0xfd, 4], vec![0xfd, 5], vec![0xfd, 6]]);
        assert_eq!(tap.counters().frames_queued.load(Ordering::Relaxed), 4);
    }

    #[test]
    fn a_full_queue_drops_and_counts() {
        let (tap, _receiver) = GcsTap::new(10.0);
        for _ in 0..GCS_QUEUE + 3 {
            tap.text(MavSeverity::MAV_SEVERITY_INFO, "x");
        }
        assert_eq!(tap.counters().dropped.load(Ordering::Relaxed), 3);
        assert!(FrameBytes::copy(&[0; FRAME_MAX + 1]).is_none());
    }
}
