//! `flight.tlog`: the MAVLink frames in and out, each as an 8-byte big-endian UNIX
//! timestamp in microseconds followed by the raw frame, the layout pymavlink's `mavutil`
//! (and so MAVExplorer and MAVProxy) reads for `.tlog` files.
//!
//! What is kept is a [`TlogPolicy`]: by default every frame but the high-rate telemetry and
//! setpoints, which are kept at most [`DECIMATED_RATE_HZ`] per stream ([`SECONDARY_RATE_HZ`]
//! for the streams that copy others; the Parquet trace holds them at full rate); [`TlogPolicy::Full`] keeps every frame. The record is cut into files of
//! at most [`TlogOptions::file_bytes`] (`flight.tlog`, `flight.1.tlog`, `flight.2.tlog`...),
//! each on a record boundary, so each is a tlog of its own.
//!
//! Writers on any thread append to a shared in-memory buffer (one short lock per datagram,
//! never a system call), and a writer thread moves the buffer to the file every
//! [`FLUSH_PERIOD`], so a flight loses at most that much on a hard kill and the control loop
//! never waits for the disk.

use std::collections::HashMap;
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::sync::lock;

/// How often the buffer goes to the file, so the most of a flight a hard kill can lose.
pub const FLUSH_PERIOD: Duration = Duration::from_millis(200);

/// MAVLink message id of SETUP_SIGNING, whose payload is a signing key in clear: it is never
/// recorded, in either direction.
const SETUP_SIGNING_ID: u32 = 256;

/// Frames kept per second of each high-rate stream under [`TlogPolicy::Decimated`], Hz:
/// enough to replay a flight's paths and setpoints in MAVExplorer (a multirotor's formation
/// changes over seconds), while the trace holds every tick; at 1 kHz it keeps 1 % of them.
pub const DECIMATED_RATE_HZ: u64 = 10;

/// The high-rate streams [`TlogPolicy::Decimated`] thins out, by message id: ODOMETRY (331),
/// LOCAL_POSITION_NED (32) and ATTITUDE_QUATERNION (31) in, SET_POSITION_TARGET_LOCAL_NED
/// (84) and SET_ATTITUDE_TARGET (82) out, POSITION_TARGET_LOCAL_NED (85) and
/// ATTITUDE_TARGET (83), their echoes (the ids `link::codec` sends and reads).
pub const DECIMATED_IDS: [u32; 7] = [331, 32, 31, 84, 82, 85, 83];

/// Of [`DECIMATED_IDS`], the copies of what the others hold, kept at most
/// [`SECONDARY_RATE_HZ`]: LOCAL_POSITION_NED (32) and ATTITUDE_QUATERNION (31), the fallback
/// state ODOMETRY already carries, and the setpoint echoes POSITION_TARGET_LOCAL_NED (85) and
/// ATTITUDE_TARGET (83), which repeat the setpoints sent. At 10 Hz they were 30 % of a
/// 254-vehicle tlog.
pub const SECONDARY_IDS: [u32; 4] = [32, 31, 85, 83];

/// Frames kept per second of each [`SECONDARY_IDS`] stream under [`TlogPolicy::Decimated`],
/// Hz: enough to see that a stream flowed and what it said.
pub const SECONDARY_RATE_HZ: u64 = 2;

/// HEARTBEAT's message id and payload length (MAVLink 1 and 2). A heartbeat whose payload
/// (mode, state) differs from its sender's last recorded one is always kept; repeats are kept
/// at most [`DECIMATED_RATE_HZ`], which keeps every one of a real autopilot's 1 Hz heartbeats
/// but thins the lockstep simulator's, one per step (sitl/src/world/lockstep.rs).
const HEARTBEAT_ID: u32 = 0;
/// See [`HEARTBEAT_ID`].
const HEARTBEAT_LEN: usize = 9;

/// Largest file of the record by default, bytes: 256 MiB, a few minutes of a large formation
/// at full rate, and well within what a tlog viewer loads at once.
pub const DEFAULT_FILE_BYTES: u64 = 256 << 20;

/// Which frames the tlog keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TlogPolicy {
    /// Every frame except the [`DECIMATED_IDS`] streams, which are kept at most
    /// [`DECIMATED_RATE_HZ`] per sender, target and message id.
    #[default]
    Decimated,
    /// Every frame (but SETUP_SIGNING, never recorded).
    Full,
}

formation_physics::named_enum!(TlogPolicy { Decimated => "decimated", Full => "full" });

/// How a tlog is recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TlogOptions {
    /// Which frames are kept.
    pub policy: TlogPolicy,
    /// Largest file, bytes (at least one record each: a record larger than this gets a file
    /// of its own).
    pub file_bytes: u64,
}

impl Default for TlogOptions {
    fn default() -> TlogOptions {
        TlogOptions { policy: TlogPolicy::default(), file_bytes: DEFAULT_FILE_BYTES }
    }
}

/// The header fields a frame is decimated by, read from its first bytes (MAVLink 1 `0xFE`
/// or MAVLink 2 `0xFD`); `None` for anything else or a frame too short to hold them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
struct StreamKey {
    system: u8,
    component: u8,
    message: u32,
    /// The target system of the setpoints the companion sends to every vehicle under one
    /// sender id (0 for the other streams), so that each vehicle's setpoints are kept.
    target: u8,
}

/// Offset in the payload of `target_system`, in the setpoint messages (fields sorted by size,
/// as MAVLink lays them out: SET_POSITION_TARGET_LOCAL_NED's after 12 floats and a u16,
/// SET_ATTITUDE_TARGET's after 9 floats).
fn target_offset(message: u32) -> Option<usize> {
    match message {
        84 => Some(50),
        82 => Some(36),
        _ => None,
    }
}

/// The first [`HEARTBEAT_LEN`] bytes of the frame's payload, zero past those it holds (as a
/// MAVLink 2 truncated payload reads).
fn heartbeat_payload(frame: &[u8]) -> [u8; HEARTBEAT_LEN] {
    let start = if frame[0] == 0xFD { 10 } else { 6 };
    let length = usize::from(frame[1]).min(HEARTBEAT_LEN);
    let sent = frame.get(start..).unwrap_or_default();
    let mut payload = [0; HEARTBEAT_LEN];
    let held = length.min(sent.len());
    payload[..held].copy_from_slice(&sent[..held]);
    payload
}

/// The frame's stream, from its header alone.
fn stream_key(frame: &[u8]) -> Option<StreamKey> {
    let (system, component, message, payload_at) = match *frame {
        [0xFD, _, _, _, _, system, component, a, b, c, ..] => (system, component, u32::from_le_bytes([a, b, c, 0]), 10),
        [0xFE, _, _, system, component, id, ..] => (system, component, u32::from(id), 6),
        _ => return None,
    };
    let length = usize::from(frame[1]);
    // MAVLink 2 drops a payload's trailing zeros: a target beyond the bytes sent is 0.
    let target = target_offset(message)
        .filter(|&offset| offset < length)
        .and_then(|offset| frame.get(payload_at + offset).copied())
        .unwrap_or(0);
    Some(StreamKey { system, component, message, target })
}

/// True for a SETUP_SIGNING frame (MAVLink 2 only: MAVLink 1 cannot carry id 256).
fn carries_a_key(frame: &[u8]) -> bool {
    frame.len() >= 10 && frame[0] == 0xFD && u32::from_le_bytes([frame[7], frame[8], frame[9], 0]) == SETUP_SIGNING_ID
}

/// Which frames of the high-rate streams are kept: the first of each stream in each
/// 1/[`DECIMATED_RATE_HZ`] s slot (1/[`SECONDARY_RATE_HZ`] s for [`SECONDARY_IDS`]) of the
/// timestamps passed in, so a stream never exceeds its rate, whatever its jitter.
#[derive(Debug, Default)]
struct Decimator {
    last_slot: HashMap<StreamKey, u64>,
    /// Each heartbeat sender's last recorded slot and payload.
    last_heartbeat: HashMap<StreamKey, (u64, [u8; HEARTBEAT_LEN])>,
}

impl Decimator {
    /// Whether `frame`, stamped `unix_time_us`, is recorded under `policy`. Frames whose
    /// header cannot be read are kept: they are what a reader of the tlog wants to see.
    fn keeps(&mut self, policy: TlogPolicy, unix_time_us: u64, frame: &[u8]) -> bool {
        if carries_a_key(frame) {
            return false;
        }
        if policy == TlogPolicy::Full {
            return true;
        }
        let Some(key) = stream_key(frame) else {
            return true;
        };
        let rate_hz = if SECONDARY_IDS.contains(&key.message) { SECONDARY_RATE_HZ } else { DECIMATED_RATE_HZ };
        let slot = unix_time_us / (1_000_000 / rate_hz);
        if key.message == HEARTBEAT_ID {
            let payload = heartbeat_payload(frame);
            let repeat = self.last_heartbeat.get(&key) == Some(&(slot, payload));
            if !repeat {
                self.last_heartbeat.insert(key, (slot, payload));
            }
            return !repeat;
        }
        if !DECIMATED_IDS.contains(&key.message) {
            return true;
        }
        !matches!(self.last_slot.insert(key, slot), Some(last) if last == slot)
    }
}

/// Appends one record (timestamp + frame) to `out`: the tlog layout.
pub fn append_record(out: &mut Vec<u8>, unix_time_us: u64, frame: &[u8]) {
    out.extend_from_slice(&unix_time_us.to_be_bytes());
    out.extend_from_slice(frame);
}

/// The `index`th file of the record at `path`: `path` itself for 0, else the index before
/// its extension (`flight.tlog` → `flight.1.tlog`, `flight.2.tlog`...).
pub fn part_path(path: &Path, index: u32) -> PathBuf {
    if index == 0 {
        return path.to_path_buf();
    }
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    let name = match path.extension() {
        Some(extension) => format!("{stem}.{index}.{}", extension.to_string_lossy()),
        None => format!("{stem}.{index}"),
    };
    path.with_file_name(name)
}

/// The files after the first of the record at `path` that exist: [`part_path`] 1, 2... up to
/// the first missing (a writer makes them in that order).
pub fn later_parts(path: &Path) -> Vec<PathBuf> {
    (1..).map(|index| part_path(path, index)).take_while(|part| part.exists()).collect()
}

struct Buffer {
    bytes: Vec<u8>,
    /// Offsets in `bytes` where a new file begins (each on a record boundary).
    cuts: Vec<usize>,
    /// Bytes of the current file, written or still in `bytes`.
    file_bytes: u64,
    frames: u64,
    closed: bool,
    last_us: u64,
    options: TlogOptions,
    decimator: Decimator,
    /// Why writing stopped (a full disk), once it has.
    failed: Option<String>,
}

impl Buffer {
    fn new(options: TlogOptions) -> Buffer {
        Buffer {
            bytes: Vec::new(),
            cuts: Vec::new(),
            file_bytes: 0,
            frames: 0,
            closed: false,
            last_us: 0,
            options,
            decimator: Decimator::default(),
            failed: None,
        }
    }

    /// Appends one record, starting a new file first where it would pass the cap.
    fn push(&mut self, unix_time_us: u64, frame: &[u8]) {
        let record = 8 + frame.len() as u64;
        if self.file_bytes > 0 && self.file_bytes + record > self.options.file_bytes {
            self.cuts.push(self.bytes.len());
            self.file_bytes = 0;
        }
        append_record(&mut self.bytes, unix_time_us, frame);
        self.file_bytes += record;
        self.frames += 1;
    }
}

/// What the sinks and the writer thread share: the frames not yet written, and the condition
/// variable that wakes the writer early (at close).
struct TlogBuffer {
    buffer: Mutex<Buffer>,
    wake: Condvar,
}

impl TlogBuffer {
    /// The buffer, even if a writer panicked while holding it ([`crate::sync::lock`]).
    fn buffer(&self) -> MutexGuard<'_, Buffer> {
        lock(&self.buffer)
    }
}

/// A handle to append frames to the tlog; cheap to clone, usable from any thread.
#[derive(Clone)]
pub struct TlogSink {
    shared: Arc<TlogBuffer>,
}

impl std::fmt::Debug for TlogSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TlogSink").finish_non_exhaustive()
    }
}

impl TlogSink {
    /// Appends frames that were sent or received together at `unix_time_us` (UNIX time, µs),
    /// those the policy keeps (never a SETUP_SIGNING: it carries a key).
    pub fn append<'a>(&self, unix_time_us: u64, frames: impl IntoIterator<Item = &'a [u8]>) {
        let mut buffer = self.shared.buffer();
        if buffer.closed {
            return;
        }
        // Threads stamp before they take the lock, so stamps can arrive a few µs out of
        // order; keep the file monotonic (readers assume it) by never going back.
        let unix_time_us = unix_time_us.max(buffer.last_us);
        buffer.last_us = unix_time_us;
        let policy = buffer.options.policy;
        for frame in frames {
            if buffer.decimator.keeps(policy, unix_time_us, frame) {
                buffer.push(unix_time_us, frame);
            }
        }
    }
}

/// Called with the error that stopped the tlog, on the writer thread (to free the disk space
/// held back for the rest of the recording).
pub type WriteErrorHook = Box<dyn Fn(&io::Error) + Send>;

/// The writer thread's side: the file being written and where the next ones go.
struct RecordFiles {
    path: PathBuf,
    index: u32,
    file: File,
}

impl RecordFiles {
    /// Writes `bytes`, opening the next file at each of `cuts` (offsets into `bytes`).
    fn write(&mut self, bytes: &[u8], cuts: &[usize]) -> io::Result<()> {
        let mut start = 0;
        for &cut in cuts {
            self.file.write_all(&bytes[start..cut])?;
            self.file.flush()?;
            self.index += 1;
            self.file = File::create(part_path(&self.path, self.index))?;
            start = cut;
        }
        self.file.write_all(&bytes[start..])?;
        self.file.flush()
    }
}

/// The tlog's files and their writer thread.
pub struct TlogWriter {
    shared: Arc<TlogBuffer>,
    thread: Option<JoinHandle<io::Result<u64>>>,
}

impl TlogWriter {
    /// Creates (truncates) `path` and starts the writer thread, with the default options.
    pub fn create(path: &Path) -> io::Result<TlogWriter> {
        TlogWriter::create_with_hook(path, TlogOptions::default(), Box::new(|_| {}))
    }

    /// Creates (truncates) `path`, the first file of the record, and starts the writer
    /// thread, which calls `on_error` with the write error that stops it.
    pub fn create_with_hook(path: &Path, options: TlogOptions, on_error: WriteErrorHook) -> io::Result<TlogWriter> {
        let file = File::create(path)?;
        let files = RecordFiles { path: path.to_path_buf(), index: 0, file };
        let shared = Arc::new(TlogBuffer { buffer: Mutex::new(Buffer::new(options)), wake: Condvar::new() });
        let thread_shared = shared.clone();
        let thread = std::thread::Builder::new()
            .name("formation-tlog".into())
            .spawn(move || write_loop(&thread_shared, files, on_error))?;
        Ok(TlogWriter { shared, thread: Some(thread) })
    }

    /// A handle for appending.
    pub fn sink(&self) -> TlogSink {
        TlogSink { shared: self.shared.clone() }
    }

    /// Why the tlog stopped before its end, once it has (the files hold what came before).
    pub fn failure(&self) -> Option<String> {
        self.shared.buffer().failed.clone()
    }

    /// Writes what is buffered, closes the file and returns the number of frames recorded.
    /// Later appends are dropped.
    pub fn close(mut self) -> io::Result<u64> {
        self.close_inner()
    }

    fn close_inner(&mut self) -> io::Result<u64> {
        {
            let mut buffer = self.shared.buffer();
            buffer.closed = true;
        }
        self.shared.wake.notify_all();
        match self.thread.take() {
            Some(thread) => thread.join().map_err(|_| io::Error::other("the tlog writer thread panicked"))?,
            None => Ok(0),
        }
    }
}

/// The writer thread: every [`FLUSH_PERIOD`] (or at close) takes the buffer and writes it,
/// until closed or a write fails; returns the frames recorded.
fn write_loop(shared: &TlogBuffer, mut files: RecordFiles, on_error: WriteErrorHook) -> io::Result<u64> {
    let (mut spare, mut spare_cuts) = (Vec::new(), Vec::new());
    loop {
        let (closed, frames) = {
            let guard = shared.buffer();
            let (mut guard, _) = shared.wake.wait_timeout(guard, FLUSH_PERIOD).unwrap_or_else(|p| p.into_inner());
            // Swap buffers so writers never wait for the disk.
            std::mem::swap(&mut guard.bytes, &mut spare);
            std::mem::swap(&mut guard.cuts, &mut spare_cuts);
            (guard.closed, guard.frames)
        };
        if !spare.is_empty() {
            if let Err(error) = files.write(&spare, &spare_cuts) {
                // A full disk: stop recording rather than buffer the rest of the flight in
                // memory (40 MB/s at 254 vehicles in full). What is on disk stays.
                let mut guard = shared.buffer();
                guard.closed = true;
                guard.bytes = Vec::new();
                guard.failed = Some(error.to_string());
                drop(guard);
                tracing::error!("flight.tlog: {error}; no more frames are recorded");
                on_error(&error);
                return Err(error);
            }
            spare.clear();
            spare_cuts.clear();
        }
        if closed {
            return Ok(frames);
        }
    }
}

impl Drop for TlogWriter {
    fn drop(&mut self) {
        let _ = self.close_inner();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A MAVLink 2 frame from `system`/`component` of `message` with a `payload_len`-byte
    /// payload (its bytes 0x11, but `target` at `target_at` if given) and a dummy CRC: the
    /// writer reads only the header.
    fn frame2(system: u8, component: u8, message: u32, payload_len: u8, target: Option<(usize, u8)>) -> Vec<u8> {
        let id = message.to_le_bytes();
        let mut frame = vec![0xFD, payload_len, 0, 0, 0, system, component, id[0], id[1], id[2]];
        frame.extend(std::iter::repeat_n(0x11, usize::from(payload_len)));
        if let Some((at, system)) = target {
            frame[10 + at] = system;
        }
        frame.extend_from_slice(&[0xAB, 0xCD]);
        frame
    }

    /// A fresh directory under the system's temp dir for one test.
    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("formation-tlog-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// The records of a tlog file, (timestamp µs, frame), read as a tlog reader does: an
    /// 8-byte stamp, then a frame whose length its header gives; panics on a torn record.
    fn read_records(bytes: &[u8]) -> Vec<(u64, Vec<u8>)> {
        let mut records = Vec::new();
        let mut at = 0;
        while at < bytes.len() {
            let stamp = u64::from_be_bytes(bytes[at..at + 8].try_into().expect("a whole stamp"));
            let frame = &bytes[at + 8..];
            let length = match frame[0] {
                0xFD => 12 + usize::from(frame[1]) + if frame[2] & 1 == 1 { 13 } else { 0 },
                0xFE => 8 + usize::from(frame[1]),
                other => panic!("a record at {at} starts with {other:#x}, not a frame"),
            };
            assert!(frame.len() >= length, "a torn record at {at}");
            records.push((stamp, frame[..length].to_vec()));
            at += 8 + length;
        }
        records
    }

    /// 2 vehicles' ODOMETRY at 1 kHz and their HEARTBEAT at 1 Hz for 10 s, stamped from
    /// `start_us`, into a writer with `options`; returns the frames appended.
    fn fly_ten_seconds(path: &Path, options: TlogOptions, start_us: u64) -> u64 {
        let writer = TlogWriter::create_with_hook(path, options, Box::new(|_| {})).unwrap();
        let sink = writer.sink();
        let mut appended = 0;
        for tick in 0..10_000_u64 {
            let now = start_us + tick * 1000;
            for system in [1, 2] {
                sink.append(now, [&frame2(system, 1, 331, 230, None)[..]]);
                appended += 1;
                if tick % 1000 == 0 {
                    sink.append(now, [&frame2(system, 1, 0, 9, None)[..]]);
                    appended += 1;
                }
            }
        }
        assert!(writer.close().is_ok());
        appended
    }

    #[test]
    fn the_default_keeps_odometry_at_ten_hz_and_every_heartbeat() {
        let dir = temp_dir("decimated");
        let path = dir.join("flight.tlog");
        assert_eq!(fly_ten_seconds(&path, TlogOptions::default(), 1_700_000_000_000_000), 20_020);
        let records = read_records(&std::fs::read(&path).unwrap());
        let count = |system: u8, message: u32| {
            records
                .iter()
                .filter(|(_, f)| stream_key(f).unwrap() == StreamKey { system, component: 1, message, target: 0 })
                .count()
        };
        // 10 Hz × 10 s of each vehicle's ODOMETRY, and its 10 heartbeats.
        assert_eq!([count(1, 331), count(2, 331), count(1, 0), count(2, 0)], [100, 100, 10, 10]);
        assert_eq!(records.len(), 220);
        // One ODOMETRY of vehicle 1 in each 100 ms slot, the first of it.
        let stamps: Vec<u64> = records.iter().filter(|(_, f)| f[5] == 1 && f[7] == 75).map(|r| r.0).collect();
        assert!(stamps.windows(2).all(|w| w[1] - w[0] == 100_000), "{:?}", &stamps[..3]);
        assert!(!part_path(&path, 1).exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// At 1 kHz for a second: ODOMETRY kept at 10 Hz, its copy LOCAL_POSITION_NED and the
    /// echo POSITION_TARGET_LOCAL_NED at 2 Hz, each the first of its slot.
    #[test]
    fn the_copies_of_other_streams_are_kept_at_two_hz() {
        let mut decimator = Decimator::default();
        let kept = |d: &mut Decimator, id: u32| {
            (0..1000u64).filter(|ms| d.keeps(TlogPolicy::Decimated, ms * 1000, &frame2(1, 1, id, 40, None))).count()
        };
        assert_eq!([kept(&mut decimator, 331), kept(&mut decimator, 32), kept(&mut decimator, 85)], [10, 2, 2]);
        let mut full = Decimator::default();
        assert!((0..1000u64).all(|ms| full.keeps(TlogPolicy::Full, ms * 1000, &frame2(1, 1, 32, 40, None))));
    }

    #[test]
    fn full_keeps_every_frame() {
        let dir = temp_dir("full");
        let path = dir.join("flight.tlog");
        let options = TlogOptions { policy: TlogPolicy::Full, ..TlogOptions::default() };
        assert_eq!(fly_ten_seconds(&path, options, 1_700_000_000_000_000), 20_020);
        let records = read_records(&std::fs::read(&path).unwrap());
        assert_eq!(records.len(), 20_020);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 20_000 * (8 + 242) + 20 * (8 + 21));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn each_vehicle_keeps_its_own_setpoints() {
        // One sender (the companion, 245/191) for both vehicles: the target tells them apart,
        // SET_POSITION_TARGET_LOCAL_NED's at payload byte 50, SET_ATTITUDE_TARGET's at 36.
        let mut decimator = Decimator::default();
        let policy = TlogPolicy::Decimated;
        let position = |target| frame2(245, 191, 84, 53, Some((50, target)));
        let attitude = |target| frame2(245, 191, 82, 51, Some((36, target)));
        let kept = |d: &mut Decimator, t: u64, f: Vec<u8>| d.keeps(policy, t, &f);
        assert!(kept(&mut decimator, 0, position(1)));
        assert!(kept(&mut decimator, 0, position(2)));
        assert!(!kept(&mut decimator, 99_999, position(1)));
        assert!(kept(&mut decimator, 100_000, position(1)));
        assert!(kept(&mut decimator, 5, attitude(1)));
        assert!(!kept(&mut decimator, 6, attitude(1)));
        assert!(kept(&mut decimator, 7, attitude(3)));
    }

    #[test]
    fn a_heartbeat_with_news_is_kept_and_repeats_at_ten_hz() {
        let mut decimator = Decimator::default();
        let policy = TlogPolicy::Decimated;
        // Base mode (payload byte 6) 0x11 then armed 0x91, 1 ms apart, then repeats.
        let disarmed = frame2(1, 1, 0, 9, None);
        let mut armed = disarmed.clone();
        armed[10 + 6] = 0x91;
        let kept: Vec<bool> = [(0, &disarmed), (1_000, &disarmed), (2_000, &armed), (3_000, &armed), (100_000, &armed)]
            .into_iter()
            .map(|(t, f)| decimator.keeps(policy, t, f))
            .collect();
        assert_eq!(kept, [true, false, true, false, true]);
        // Another vehicle's heartbeat is its own stream; a truncated one reads as zeros.
        assert!(decimator.keeps(policy, 3_000, &frame2(2, 1, 0, 9, None)));
        assert!(decimator.keeps(policy, 3_000, &frame2(1, 1, 0, 2, None)));
    }

    #[test]
    fn malformed_and_short_frames_are_kept() {
        let mut decimator = Decimator::default();
        for frame in [&[][..], &[0xFD][..], &[0xFD, 3, 0, 0, 0, 1, 1, 0x4B][..], &[0x55; 40][..], &[0xFE, 1][..]] {
            for t in [0, 1, 2] {
                assert!(decimator.keeps(TlogPolicy::Decimated, t, frame), "{frame:?} at {t}");
            }
        }
        // A MAVLink 1 ODOMETRY cannot be (id 331 > 255); a MAVLink 1 id 32 is decimated.
        let local_position = [0xFE, 28, 0, 1, 1, 32, 0, 0];
        assert!(decimator.keeps(TlogPolicy::Decimated, 10, &local_position));
        assert!(!decimator.keeps(TlogPolicy::Decimated, 11, &local_position));
        // A setpoint cut before its target: target 0, kept once per slot.
        let cut = frame2(245, 191, 84, 20, None);
        assert!(decimator.keeps(TlogPolicy::Decimated, 10, &cut));
        assert!(!decimator.keeps(TlogPolicy::Decimated, 11, &cut));
    }

    #[test]
    fn a_small_cap_rotates_into_files_of_whole_records() {
        let dir = temp_dir("rotation");
        let path = dir.join("flight.tlog");
        let options = TlogOptions { policy: TlogPolicy::Decimated, file_bytes: 4096 };
        fly_ten_seconds(&path, options, 1_700_000_000_000_000);
        let mut total = 0;
        let mut last_stamp = 0;
        for index in 0.. {
            let part = part_path(&path, index);
            if !part.exists() {
                // 100 × 2 ODOMETRY of 250 B + 20 HEARTBEAT of 29 B = 50 580 B over 4 096 B files.
                assert_eq!(index, 13, "files");
                break;
            }
            let bytes = std::fs::read(&part).unwrap();
            assert!(!bytes.is_empty() && bytes.len() <= 4096, "{}: {} B", part.display(), bytes.len());
            let records = read_records(&bytes);
            assert!(records[0].0 >= last_stamp, "{} goes back in time", part.display());
            last_stamp = records.last().unwrap().0;
            total += records.len();
        }
        assert_eq!(total, 220);
        assert_eq!(later_parts(&path).len(), 12);
        assert_eq!(part_path(&path, 2), dir.join("flight.2.tlog"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn records_are_timestamp_then_frame() {
        let dir = std::env::temp_dir().join(format!("formation-tlog-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.tlog");
        let writer = TlogWriter::create(&path).unwrap();
        let sink = writer.sink();
        sink.append(0x0102_0304_0506_0708, [&[0xfd, 1, 2][..], &[0xfe][..]]);
        assert_eq!(writer.close().unwrap(), 2);
        sink.append(1, [&[9u8][..]]);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes, [1, 2, 3, 4, 5, 6, 7, 8, 0xfd, 1, 2, 1, 2, 3, 4, 5, 6, 7, 8, 0xfe]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_setup_signing_frame_is_never_recorded() {
        let dir = std::env::temp_dir().join(format!("formation-tlog-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.tlog");
        let writer = TlogWriter::create(&path).unwrap();
        // MAVLink 2 header: id 256 (0x000100) at bytes 7..10; then a heartbeat (id 0).
        let setup_signing = [0xfd, 42, 0, 0, 0, 245, 191, 0x00, 0x01, 0x00, 0xaa];
        let heartbeat = [0xfd, 9, 0, 0, 0, 245, 191, 0, 0, 0, 0xbb];
        writer.sink().append(5, [&setup_signing[..], &heartbeat[..]]);
        assert_eq!(writer.close().unwrap(), 1);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[8..], &heartbeat[..]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// `/dev/full` fails every write with ENOSPC, as a full disk does.
    #[cfg(target_os = "linux")]
    #[test]
    fn a_full_disk_stops_the_recording_and_is_reported_at_close() {
        let writer = TlogWriter::create(Path::new("/dev/full")).expect("/dev/full opens");
        let sink = writer.sink();
        sink.append(1, [&[0xfd_u8; 64][..]]);
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        // Once the writer has met the error, appends are dropped, not buffered.
        while !sink.shared.buffer().closed {
            assert!(std::time::Instant::now() < deadline, "the writer never tried to write");
            sink.append(2, [&[0xfd_u8; 64][..]]);
            std::thread::sleep(Duration::from_millis(5));
        }
        sink.append(3, [&[0xfd_u8; 1 << 16][..]]);
        assert!(sink.shared.buffer().bytes.is_empty());
        let error = writer.close().unwrap_err();
        const ENOSPC: i32 = 28;
        assert_eq!(error.raw_os_error(), Some(ENOSPC), "{error}");
    }
}
