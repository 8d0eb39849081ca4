//! The flight recorder: a thread that turns the control loop's ticks into `trace.csv` rows
//! (the `simulate` schema, wrench columns empty) and the run metrics, and rewrites
//! `summary.json` every second, so the control thread never formats text or touches a file and
//! a killed daemon still leaves a summary at most a second old.

use std::fs::File;
use std::io::{self, BufWriter};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, TryRecvError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use formation_sitl::plant::RigidBodyState;
use nalgebra::Vector3;

use crate::guidance::Command;
use crate::metrics::{MetricsAccumulator, RunMetrics};
use crate::record::{TraceRow, TraceWriter};
use crate::shaper::Reference;
use crate::summary::Summary;
use crate::sync::lock;

/// How often the trace is flushed and `summary.json` rewritten.
pub const FLUSH_PERIOD: Duration = Duration::from_secs(1);

/// How often the thread takes what the control loop queued. It polls rather than blocking on
/// the queue: a blocked receiver is woken by every tick (1000 wake-ups a second at 1 kHz), and
/// each wake-up can preempt the control thread on a small machine; polling wakes it 50 times.
pub const BATCH_PERIOD: Duration = Duration::from_millis(20);

/// One vehicle at one tick: one row of `trace.csv`.
#[derive(Debug, Clone, Copy)]
pub struct RowRecord {
    /// The vehicle's system id.
    pub vehicle: u8,
    /// Mission time of its sample, s (its own clock since mission t = 0): the row's time. The
    /// samples of one tick need not be of one instant (a late one, a link that delays one
    /// vehicle more than another).
    pub t_s: f64,
    /// Measured state used by the guidance (the reference at rest, for a vehicle that never
    /// sent telemetry).
    pub state: RigidBodyState,
    /// The mission's reference at `t_s`.
    pub reference: Reference,
    /// The command sent (the bounded fallback for a lost vehicle).
    pub command: Command,
}

/// All vehicles at one tick, in mission order.
#[derive(Debug, Clone)]
pub struct TickRecord {
    /// Mission time of the tick, s.
    pub t_s: f64,
    /// True inside `[0, fly.duration_s)`: the window the metrics cover (the `simulate` run).
    pub in_metrics: bool,
    /// One row per vehicle, in a buffer from [`RecordSender::rows_buffer`] (reused).
    pub rows: Vec<RowRecord>,
}

/// Builds a summary from the metrics so far and the final positions.
pub type SummaryBuilder = Box<dyn Fn(&RunMetrics, &[Vector3<f64>]) -> Summary + Send>;

enum Message {
    Tick(TickRecord),
    Finish,
}

/// What the recorder leaves at the end.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The metrics over the metrics window.
    pub metrics: RunMetrics,
    /// Positions at the last tick of the metrics window.
    pub final_positions_m: Vec<Vector3<f64>>,
    /// The summary, as last written to `summary.json`.
    pub summary: Summary,
    /// Rows written to `trace.csv`.
    pub rows: u64,
}

/// The recorder thread and its queue.
pub struct Recorder {
    tx: mpsc::Sender<Message>,
    spare: SpareRows,
    thread: Option<JoinHandle<io::Result<Recording>>>,
}

/// Row buffers the recorder has emptied, for the control loop to fill again. A tick's rows
/// are freed on another thread than the one that allocated them, and at 254 vehicles a fresh
/// buffer each tick (90 kB) cost the control thread page faults in the middle of its sends.
type SpareRows = Arc<Mutex<Vec<Vec<RowRecord>>>>;

/// At most this many spare buffers are kept (the queue between two polls of the recorder).
const SPARE_ROWS_MAX: usize = 64;

impl Recorder {
    /// Creates `trace.csv` in `dir` and starts the thread.
    pub fn start(
        dir: &Path,
        vehicles: usize,
        metrics: MetricsAccumulator,
        summary: SummaryBuilder,
    ) -> io::Result<Recorder> {
        let trace_path = dir.join("trace.csv");
        let summary_path = dir.join("summary.json");
        let file = File::create(&trace_path)?;
        let trace = TraceWriter::new(BufWriter::with_capacity(1 << 20, file))?;
        let (tx, rx) = mpsc::channel();
        let spare = SpareRows::default();
        let thread_spare = spare.clone();
        let thread = std::thread::Builder::new().name("formation-recorder".into()).spawn(move || {
            let recording = record(rx, thread_spare, trace, metrics, summary, summary_path, vehicles);
            // Said when it happens (a full disk, say), not only when the flight ends:
            // the flight goes on, the ticks queued from now on are dropped.
            if let Err(error) = &recording {
                tracing::error!("trace.csv / summary.json: {error}; no more rows are recorded");
            }
            recording
        })?;
        Ok(Recorder { tx, spare, thread: Some(thread) })
    }

    /// A handle for the control thread to queue ticks with, without blocking.
    pub fn sender(&self) -> RecordSender {
        RecordSender { tx: self.tx.clone(), spare: self.spare.clone() }
    }

    /// Writes everything queued, the final summary, and returns the recording.
    pub fn finish(mut self) -> io::Result<Recording> {
        let _ = self.tx.send(Message::Finish);
        match self.thread.take() {
            Some(thread) => thread.join().map_err(|_| io::Error::other("the recorder thread panicked"))?,
            None => Err(io::Error::other("the recorder has already finished")),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        let _ = self.tx.send(Message::Finish);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Queues ticks for the recorder; never blocks.
#[derive(Clone)]
pub struct RecordSender {
    tx: mpsc::Sender<Message>,
    spare: SpareRows,
}

impl RecordSender {
    /// An empty row buffer for `vehicles` rows: one the recorder has emptied if there is one.
    pub fn rows_buffer(&self, vehicles: usize) -> Vec<RowRecord> {
        let reused = lock(&self.spare).pop();
        let mut rows = reused.unwrap_or_default();
        rows.reserve(vehicles);
        rows
    }

    /// Queues one tick (dropped silently once the recorder has finished).
    pub fn tick(&self, tick: TickRecord) {
        let _ = self.tx.send(Message::Tick(tick));
    }
}

fn write_summary(path: &PathBuf, summary: &Summary) -> io::Result<()> {
    // Write then rename: a reader (or a kill) never sees half a file.
    let temporary = path.with_extension("json.tmp");
    let text = serde_json::to_string_pretty(summary).map_err(io::Error::other)? + "\n";
    std::fs::write(&temporary, text)?;
    std::fs::rename(&temporary, path)
}

fn record(
    rx: mpsc::Receiver<Message>,
    spare: SpareRows,
    mut trace: TraceWriter<BufWriter<File>>,
    mut metrics: MetricsAccumulator,
    summary: SummaryBuilder,
    summary_path: PathBuf,
    vehicles: usize,
) -> io::Result<Recording> {
    let mut positions = vec![Vector3::zeros(); vehicles];
    let mut finals = vec![Vector3::zeros(); vehicles];
    let mut last_flush = Instant::now();
    loop {
        loop {
            let tick = match rx.try_recv() {
                Ok(Message::Tick(tick)) => tick,
                Err(TryRecvError::Empty) => break,
                Ok(Message::Finish) | Err(TryRecvError::Disconnected) => {
                    trace.flush()?;
                    let run = metrics.finish();
                    let summary = summary(&run, &finals);
                    write_summary(&summary_path, &summary)?;
                    return Ok(Recording { metrics: run, final_positions_m: finals, summary, rows: trace.rows() });
                }
            };
            for (slot, row) in tick.rows.iter().enumerate().take(vehicles) {
                trace.write(&TraceRow {
                    t_s: row.t_s,
                    vehicle: row.vehicle,
                    state: &row.state,
                    reference: &row.reference,
                    command: &row.command,
                    wrench: None,
                    sliding: Some(&row.command.sliding),
                })?;
                if tick.in_metrics {
                    metrics.record_vehicle(slot, &row.state, &row.reference, &row.command);
                    // The shape is measured at one instant, the tick's: each position is carried
                    // there from its sample with its velocity (exact for samples of the tick's
                    // instant; a tenth of a millimetre off for one 20 ms old at 0.5 m/s²).
                    positions[slot] = row.state.position_m + row.state.velocity_mps * (tick.t_s - row.t_s);
                }
            }
            if tick.in_metrics && tick.rows.len() == vehicles {
                metrics.record_formation(tick.t_s, &positions);
                finals.clone_from(&positions);
            }
            let mut rows = tick.rows;
            rows.clear();
            let mut spare = lock(&spare);
            if spare.len() < SPARE_ROWS_MAX {
                spare.push(rows);
            }
        }
        if last_flush.elapsed() >= FLUSH_PERIOD {
            last_flush = Instant::now();
            trace.flush()?;
            write_summary(&summary_path, &summary(&metrics.finish(), &finals))?;
        }
        std::thread::sleep(BATCH_PERIOD);
    }
}
