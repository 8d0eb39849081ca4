//! `flight.tlog`: every MAVLink frame in and out, each as an 8-byte big-endian UNIX
//! timestamp in microseconds followed by the raw frame, the layout pymavlink's `mavutil`
//! (and so MAVExplorer and MAVProxy) reads for `.tlog` files.
//!
//! Writers on any thread append to a shared in-memory buffer (one short lock per datagram,
//! never a system call), and a writer thread moves the buffer to the file every
//! [`FLUSH_PERIOD`], so a flight loses at most that much on a hard kill and the control loop
//! never waits for the disk.

use std::fs::File;
use std::io::{self, Write};
use std::path::Path;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::sync::lock;

/// How often the buffer goes to the file, so the most of a flight a hard kill can lose.
pub const FLUSH_PERIOD: Duration = Duration::from_millis(200);

/// MAVLink message id of SETUP_SIGNING, whose payload is a signing key in clear: it is never
/// recorded, in either direction.
const SETUP_SIGNING_ID: u32 = 256;

/// True for a SETUP_SIGNING frame (MAVLink 2 only: MAVLink 1 cannot carry id 256).
fn carries_a_key(frame: &[u8]) -> bool {
    frame.len() >= 10 && frame[0] == 0xFD && u32::from_le_bytes([frame[7], frame[8], frame[9], 0]) == SETUP_SIGNING_ID
}

/// Appends one record (timestamp + frame) to `out`: the tlog layout.
pub fn append_record(out: &mut Vec<u8>, unix_time_us: u64, frame: &[u8]) {
    out.extend_from_slice(&unix_time_us.to_be_bytes());
    out.extend_from_slice(frame);
}

#[derive(Default)]
struct Buffer {
    bytes: Vec<u8>,
    frames: u64,
    closed: bool,
    last_us: u64,
    /// Why writing stopped (a full disk), once it has.
    failed: Option<String>,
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
    /// Appends frames that were sent or received together at `unix_time_us` (but never a
    /// SETUP_SIGNING: it carries a key).
    pub fn append<'a>(&self, unix_time_us: u64, frames: impl IntoIterator<Item = &'a [u8]>) {
        let mut buffer = self.shared.buffer();
        if buffer.closed {
            return;
        }
        // Threads stamp before they take the lock, so stamps can arrive a few µs out of
        // order; keep the file monotonic (readers assume it) by never going back.
        let unix_time_us = unix_time_us.max(buffer.last_us);
        buffer.last_us = unix_time_us;
        for frame in frames.into_iter().filter(|f| !carries_a_key(f)) {
            append_record(&mut buffer.bytes, unix_time_us, frame);
            buffer.frames += 1;
        }
    }
}

/// Called with the error that stopped the tlog, on the writer thread (to free the disk space
/// held back for the rest of the recording).
pub type WriteErrorHook = Box<dyn Fn(&io::Error) + Send>;

/// The tlog file and its writer thread.
pub struct TlogWriter {
    shared: Arc<TlogBuffer>,
    thread: Option<JoinHandle<io::Result<u64>>>,
}

impl TlogWriter {
    /// Creates (truncates) `path` and starts the writer thread.
    pub fn create(path: &Path) -> io::Result<TlogWriter> {
        TlogWriter::create_with_hook(path, Box::new(|_| {}))
    }

    /// [`TlogWriter::create`], calling `on_error` with the write error that stops it.
    pub fn create_with_hook(path: &Path, on_error: WriteErrorHook) -> io::Result<TlogWriter> {
        let mut file = File::create(path)?;
        let shared = Arc::new(TlogBuffer { buffer: Mutex::new(Buffer::default()), wake: Condvar::new() });
        let thread_shared = shared.clone();
        let thread = std::thread::Builder::new().name("formation-tlog".into()).spawn(move || {
            let mut spare = Vec::new();
            loop {
                let (closed, frames) = {
                    let guard = thread_shared.buffer();
                    let (mut guard, _) =
                        thread_shared.wake.wait_timeout(guard, FLUSH_PERIOD).unwrap_or_else(|p| p.into_inner());
                    // Swap buffers so writers never wait for the disk.
                    std::mem::swap(&mut guard.bytes, &mut spare);
                    (guard.closed, guard.frames)
                };
                if !spare.is_empty() {
                    if let Err(error) = file.write_all(&spare).and_then(|()| file.flush()) {
                        // A full disk: stop recording rather than buffer the rest of the
                        // flight in memory (40 MB/s at 254 vehicles). What is on disk stays.
                        let mut guard = thread_shared.buffer();
                        guard.closed = true;
                        guard.bytes = Vec::new();
                        guard.failed = Some(error.to_string());
                        drop(guard);
                        tracing::error!("flight.tlog: {error}; no more frames are recorded");
                        on_error(&error);
                        return Err(error);
                    }
                    spare.clear();
                }
                if closed {
                    return Ok(frames);
                }
            }
        })?;
        Ok(TlogWriter { shared, thread: Some(thread) })
    }

    /// A handle for appending.
    pub fn sink(&self) -> TlogSink {
        TlogSink { shared: self.shared.clone() }
    }

    /// Why the tlog stopped before its end, once it has (the file holds what came before).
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

impl Drop for TlogWriter {
    fn drop(&mut self) {
        let _ = self.close_inner();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
