//! The flight recorder: a thread that turns the control loop's ticks into trace rows (the
//! `simulate` schema without the wrench, [`crate::record`]) and the run metrics, and rewrites
//! `summary.json` every second (a fleet whose summary costs more than 20 ms to write: every 50
//! times that), so the control thread never encodes a row or touches a file and a killed
//! daemon still leaves a recent summary (and a Parquet trace readable up to its last part,
//! `docs/TRACE.md`).
//!
//! A trace that fails to write (a full disk, a file-size limit) is reported when it happens
//! and closed as far as it can be; the recorder goes on with the metrics and the summary. On
//! "no space left" the run directory's reserve ([`super::ballast`]) is released first, so the
//! Parquet footer and the summary still fit. A summary that cannot be written is reported and
//! tried again at the next flush.

use std::io;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, TryRecvError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use formation_physics::plant::RigidBodyState;
use nalgebra::Vector3;

use super::ballast::Ballast;
use crate::guidance::Command;
use crate::metrics::{MetricsAccumulator, RunMetrics};
use crate::record::{TraceRow, TraceSink, TruthSource};
use crate::shaper::warp::ClockSample;
use crate::shaper::Reference;
use crate::summary::Summary;
use crate::sync::lock;

/// How often the trace is flushed (a CSV trace's rows reach the file; a Parquet trace's crash
/// copy closes a part when [`crate::record::PART_PERIOD`] has passed) and `summary.json` rewritten.
pub(crate) const FLUSH_PERIOD: Duration = Duration::from_secs(1);
/// The largest share of the recorder thread's time the in-flight rewrites of `summary.json`
/// take: 2 %.
const SUMMARY_COST_SHARE: f64 = 0.02;

/// How often the thread takes what the control loop queued. It polls rather than blocking on
/// the queue: a blocked receiver is woken by every tick (1000 wake-ups a second at 1 kHz), and
/// each wake-up can preempt the control thread on a small machine; polling wakes it 50 times.
pub(crate) const BATCH_PERIOD: Duration = Duration::from_millis(20);

/// What a trace that could not be closed holds, for the recording's problems.
const UNCLOSED: &str = "a Parquet trace then has no footer and cannot be read, but for the parts its crash copy \
     (trace.parts/) closed, if any; a CSV trace keeps its whole rows";

/// One vehicle at one tick: one row of the trace.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RowRecord {
    pub(crate) vehicle: u8,
    /// Mission time of its sample, s (its own clock since mission t = 0): the row's time. The
    /// samples of one tick need not be of one instant (a late one, a link that delays one
    /// vehicle more than another).
    pub(crate) t_s: f64,
    /// `time_usec` of its sample on the vehicle's clock, µs (`None`: no telemetry yet): what
    /// the flight's [`TruthSource`] is asked about.
    pub(crate) sample_us: Option<u64>,
    /// Measured state used by the guidance (the reference at rest, for a vehicle that never
    /// sent telemetry).
    pub(crate) state: RigidBodyState,
    /// The mission's reference at `t_s`.
    pub(crate) reference: Reference,
    /// The command sent (the bounded fallback for a lost vehicle).
    pub(crate) command: Command,
    /// The mission clock at `t_s`: the mission time `τ` the reference is taken at, its rate.
    pub(crate) clock: ClockSample,
}

/// All vehicles at one tick, in mission order.
#[derive(Debug, Clone)]
pub(crate) struct TickRecord {
    /// Flight time of the tick, s (since mission t = 0).
    pub(crate) t_s: f64,
    /// Mission time `τ` of the tick, s: `t_s` but where the operator paused the mission
    /// clock; the metrics' windows (each leg's) are in it.
    pub(crate) tau_s: f64,
    /// True inside `[0, fly.duration_s)` of mission time: the window the metrics cover (the `simulate` run).
    pub(crate) in_metrics: bool,
    /// One row per vehicle, in a buffer from [`RecordSender::rows_buffer`] (reused).
    pub(crate) rows: Vec<RowRecord>,
}

/// Builds a summary from the metrics so far and the final positions.
pub(crate) type SummaryBuilder = Box<dyn Fn(&RunMetrics, &[Vector3<f64>]) -> Summary + Send>;

enum Message {
    Tick(TickRecord),
    Finish,
}

/// What the recorder leaves at the end.
#[derive(Debug, Clone)]
pub(crate) struct Recording {
    /// The summary, as last written to `summary.json`.
    pub(crate) summary: Summary,
    /// Rows written to the trace.
    pub(crate) rows: u64,
    /// Why the trace stopped before the end (the rows after it were not written), and whether
    /// it could still be closed (a Parquet trace without its footer is unreadable).
    pub(crate) trace_error: Option<String>,
    /// Why the last write of `summary.json` failed, when it did (the file on disk, if any, is
    /// an older one).
    pub(crate) summary_error: Option<String>,
}

/// Where the recorder writes, and what it asks besides the ticks.
pub(crate) struct RecorderSinks {
    /// The trace, closed at the end.
    pub(crate) trace: Box<dyn TraceSink + Send>,
    /// Where `summary.json` is rewritten.
    pub(crate) summary_path: PathBuf,
    /// Released at the first "no space left".
    pub(crate) ballast: Option<Ballast>,
    /// The true positions behind the samples (a simulated world), for the trace's true
    /// columns and the true shape error.
    pub(crate) truth: Option<Arc<dyn TruthSource>>,
    /// Each vehicle's network (its `[[networks]]` index), for the trace's `network` column;
    /// empty for a mission without networks.
    pub(crate) networks: Vec<u8>,
}

/// The recorder thread and its queue.
pub(crate) struct Recorder {
    tx: mpsc::Sender<Message>,
    spare: SpareRows,
    thread: Option<JoinHandle<Recording>>,
}

/// Row buffers the recorder has emptied, for the control loop to fill again. A tick's rows
/// are freed on another thread than the one that allocated them, and at 254 vehicles a fresh
/// buffer each tick (90 kB) cost the control thread page faults in the middle of its sends.
type SpareRows = Arc<Mutex<Vec<Vec<RowRecord>>>>;

/// At most this many spare buffers are kept (the queue between two polls of the recorder).
const SPARE_ROWS_MAX: usize = 64;

impl Recorder {
    /// Starts the thread, writing into `sinks`.
    pub(crate) fn start(
        sinks: RecorderSinks,
        vehicles: usize,
        metrics: MetricsAccumulator,
        summary: SummaryBuilder,
    ) -> io::Result<Recorder> {
        let (tx, rx) = mpsc::channel();
        let spare = SpareRows::default();
        let thread_spare = spare.clone();
        let thread = std::thread::Builder::new().name("formation-recorder".into()).spawn(move || {
            let state = RecorderState::new(sinks, metrics, vehicles);
            record(rx, thread_spare, state, summary)
        })?;
        Ok(Recorder { tx, spare, thread: Some(thread) })
    }

    /// A handle for the control thread to queue ticks with, without blocking.
    pub(crate) fn sender(&self) -> RecordSender {
        RecordSender { tx: self.tx.clone(), spare: self.spare.clone() }
    }

    /// Writes everything queued, the final summary, and returns the recording.
    pub(crate) fn finish(mut self) -> io::Result<Recording> {
        let _ = self.tx.send(Message::Finish);
        match self.thread.take() {
            Some(thread) => thread.join().map_err(|_| io::Error::other("the recorder thread panicked")),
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
pub(crate) struct RecordSender {
    tx: mpsc::Sender<Message>,
    spare: SpareRows,
}

impl RecordSender {
    /// An empty row buffer for `vehicles` rows: one the recorder has emptied if there is one.
    pub(crate) fn rows_buffer(&self, vehicles: usize) -> Vec<RowRecord> {
        let reused = lock(&self.spare).pop();
        let mut rows = reused.unwrap_or_default();
        rows.reserve(vehicles);
        rows
    }

    /// Queues one tick (dropped silently once the recorder has finished).
    pub(crate) fn tick(&self, tick: TickRecord) {
        let _ = self.tx.send(Message::Tick(tick));
    }
}

fn write_summary(path: &Path, summary: &Summary) -> io::Result<()> {
    // Write then rename: a reader (or a kill) never sees half a file.
    let temporary = path.with_extension("json.tmp");
    let text = summary.to_json().map_err(io::Error::other)?;
    std::fs::write(&temporary, text)?;
    std::fs::rename(&temporary, path)
}

/// What the recorder thread holds: the trace while it writes, the metrics so far.
struct RecorderState {
    trace: Option<Box<dyn TraceSink + Send>>,
    trace_error: Option<String>,
    rows: u64,
    metrics: MetricsAccumulator,
    vehicles: usize,
    positions: Vec<Vector3<f64>>,
    finals: Vec<Vector3<f64>>,
    truth: Option<Arc<dyn TruthSource>>,
    /// Each vehicle's network index, for the trace (empty: no `network` column).
    networks: Vec<u8>,
    /// The true positions of the tick being recorded, carried to its instant as `positions`.
    true_positions: Vec<Vector3<f64>>,
    ballast: Option<Ballast>,
    summary_path: PathBuf,
    summary_error: Option<String>,
}

impl RecorderState {
    fn new(sinks: RecorderSinks, metrics: MetricsAccumulator, vehicles: usize) -> Self {
        Self {
            trace: Some(sinks.trace),
            trace_error: None,
            rows: 0,
            metrics,
            vehicles,
            positions: vec![Vector3::zeros(); vehicles],
            finals: vec![Vector3::zeros(); vehicles],
            truth: sinks.truth,
            networks: sinks.networks,
            true_positions: vec![Vector3::zeros(); vehicles],
            ballast: sinks.ballast,
            summary_path: sinks.summary_path,
            summary_error: None,
        }
    }

    /// Releases the reserve when `error` is a full disk; true when space was freed now.
    fn free_space_on(&self, error: &io::Error) -> bool {
        self.ballast.as_ref().is_some_and(|b| b.release_on(error))
    }

    /// Writes `summary.json`, once more after freeing the reserve on a full disk; a failure is
    /// reported when it first happens and kept for the recording.
    fn save_summary(&mut self, summary: &Summary) {
        let mut written = write_summary(&self.summary_path, summary);
        if let Err(error) = &written {
            if self.free_space_on(error) {
                written = write_summary(&self.summary_path, summary);
            }
        }
        match written {
            Ok(()) => self.summary_error = None,
            Err(error) => {
                if self.summary_error.is_none() {
                    tracing::error!(
                        "{}: {error}; the flight goes on, tried again every second",
                        self.summary_path.display()
                    );
                }
                self.summary_error = Some(format!("{}: {error}", self.summary_path.display()));
            }
        }
    }

    /// One tick into the trace and, inside the metrics window, the metrics; with a truth, the
    /// true shape error too, at the ticks where every vehicle's truth is known.
    fn tick(&mut self, tick: &TickRecord) {
        let mut truths = 0;
        for (slot, row) in tick.rows.iter().enumerate().take(self.vehicles) {
            let truth = self.truth.as_ref().zip(row.sample_us).and_then(|(t, us)| t.true_position(slot, us));
            let network = self.networks.get(slot).copied();
            self.trace_row(row.t_s, (row, network), truth.as_ref());
            if tick.in_metrics {
                self.metrics.record_vehicle(slot, &row.state, &row.reference, &row.command);
                // The shape is measured at one instant, the tick's: each position is carried
                // there from its sample with its velocity (exact for samples of the tick's
                // instant; a tenth of a millimetre off for one 20 ms old at 0.5 m/s²). The
                // true position is carried alike, so both figures are of the same instant.
                let carry = row.state.velocity_mps * (tick.t_s - row.t_s);
                self.positions[slot] = row.state.position_m + carry;
                if let Some(truth) = truth {
                    self.true_positions[slot] = truth + carry;
                    truths += 1;
                }
            }
        }
        if tick.in_metrics && tick.rows.len() == self.vehicles {
            self.metrics.record_formation(tick.tau_s, &self.positions);
            if truths == self.vehicles {
                self.metrics.record_true_formation(tick.tau_s, &self.true_positions);
            }
            self.finals.clone_from(&self.positions);
        }
    }

    fn trace_row(&mut self, t_s: f64, (row, network): (&RowRecord, Option<u8>), true_position: Option<&Vector3<f64>>) {
        let Some(trace) = self.trace.as_mut() else {
            return;
        };
        let written = trace.write(&TraceRow {
            network,
            t_s,
            vehicle: row.vehicle,
            state: &row.state,
            reference: &row.reference,
            command: &row.command,
            wrench: None,
            sliding: Some(&row.command.sliding),
            true_position,
            clock: Some(row.clock),
        });
        if let Err(error) = written {
            self.stop_trace(error);
        }
    }

    /// Flushes the trace (CSV rows reach the file); a failure stops it.
    fn flush_trace(&mut self) {
        if let Some(Err(error)) = self.trace.as_mut().map(|t| t.flush()) {
            self.stop_trace(error);
        }
    }

    /// Reports a trace failure once, closes what can be closed (after freeing the reserve on
    /// a full disk), and writes no more rows.
    fn stop_trace(&mut self, error: io::Error) {
        tracing::error!("writing the trace failed: {error}; the flight goes on, unrecorded from here");
        self.free_space_on(&error);
        let first = error.to_string();
        let mut message = first.clone();
        if let Some(mut trace) = self.trace.take() {
            let closed = trace.close();
            // After the close: a CSV trace cut back to whole rows counts those.
            self.rows = trace.rows();
            match closed {
                Ok(()) => message.push_str(&format!("; closed with {} rows", self.rows)),
                Err(close) => {
                    tracing::error!("closing the trace after its failure failed too: {close}");
                    message.push_str("; it could not be closed either");
                    if close.to_string() != first {
                        message.push_str(&format!(" ({close})"));
                    }
                    message.push_str(&format!(": {UNCLOSED}"));
                }
            }
        }
        self.trace_error = Some(message);
    }

    /// Closes the trace and returns the recording.
    fn finish(mut self, summary: &SummaryBuilder) -> Recording {
        if let Some(mut trace) = self.trace.take() {
            let closed = trace.close();
            self.rows = trace.rows();
            if let Err(error) = closed {
                tracing::error!("closing the trace failed: {error}");
                self.trace_error = Some(format!("{error}; it could not be closed: {UNCLOSED}"));
            }
        }
        let run = self.metrics.finish();
        let summary = summary(&run, &self.finals);
        self.save_summary(&summary);
        Recording { summary, rows: self.rows, trace_error: self.trace_error, summary_error: self.summary_error }
    }
}

fn record(
    rx: mpsc::Receiver<Message>,
    spare: SpareRows,
    mut state: RecorderState,
    summary: SummaryBuilder,
) -> Recording {
    let (mut last_flush, mut last_summary, mut summary_every) = (Instant::now(), Instant::now(), FLUSH_PERIOD);
    loop {
        loop {
            let tick = match rx.try_recv() {
                Ok(Message::Tick(tick)) => tick,
                Err(TryRecvError::Empty) => break,
                Ok(Message::Finish) | Err(TryRecvError::Disconnected) => return state.finish(&summary),
            };
            state.tick(&tick);
            let mut rows = tick.rows;
            rows.clear();
            let mut spare = lock(&spare);
            if spare.len() < SPARE_ROWS_MAX {
                spare.push(rows);
            }
        }
        if last_flush.elapsed() >= FLUSH_PERIOD {
            last_flush = Instant::now();
            state.flush_trace();
        }
        if last_summary.elapsed() >= summary_every {
            let started = Instant::now();
            let now = summary(&state.metrics.finish(), &state.finals);
            state.save_summary(&now);
            last_summary = Instant::now();
            // A large fleet's summary (1000 vehicles: half a million pairs) takes a good part
            // of a second to build and write, on the cores the flight runs on: it is rewritten
            // no more often than every SUMMARY_COST_SHARE⁻¹ times its own cost.
            summary_every = FLUSH_PERIOD.max(started.elapsed().mul_f64(1.0 / SUMMARY_COST_SHARE));
        }
        std::thread::sleep(BATCH_PERIOD);
    }
}

#[cfg(test)]
mod tests {
    use formation_physics::plant::RigidBodyState;
    use nalgebra::{UnitQuaternion, Vector3, Vector6};

    use super::*;
    use crate::record::testing::{still_reference, FullAfter};
    use crate::record::{ParquetTraceWriter, TraceColumns, TraceMetadata};

    fn row(vehicle: u8, x_m: f64, t_s: f64) -> RowRecord {
        let state = RigidBodyState::at_rest(Vector3::new(x_m, 0.0, 10.0), UnitQuaternion::identity());
        RowRecord {
            t_s,
            sample_us: Some((t_s * 1e6).round() as u64),
            vehicle,
            state,
            reference: still_reference(state.position_m),
            command: Command {
                position_m: state.position_m,
                attitude_mrp: Vector3::zeros(),
                sliding: Vector6::zeros(),
            },
            clock: ClockSample::unwarped(t_s),
        }
    }

    /// A world where vehicle `i` (from 0) truly is `i · t` metres east of where it says it is
    /// at `t` s, known from 5 ms on.
    struct Drifting;

    impl TruthSource for Drifting {
        fn true_position(&self, vehicle_index: usize, time_us: u64) -> Option<Vector3<f64>> {
            let seen_x_m = 3.0 * vehicle_index as f64;
            let drift_m = vehicle_index as f64 * time_us as f64 * 1e-6;
            (time_us >= 5_000).then(|| Vector3::new(seen_x_m + drift_m, 0.0, 10.0))
        }
    }

    #[test]
    fn with_a_truth_the_trace_and_the_metrics_carry_where_the_vehicles_really_were() {
        use crate::record::{TraceFile, TraceFormat, TraceSettings};
        let dir = std::env::temp_dir().join(format!("formation-recorder-truth-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch dir");
        let settings =
            TraceSettings { format: TraceFormat::Csv, rate_hz: None, wrench: false, truth: true, networks: false };
        let trace = TraceFile::create(&dir, &settings, &TraceMetadata::default()).expect("trace");
        let offsets = [Vector3::zeros(), Vector3::new(3.0, 0.0, 0.0)];
        let metrics = MetricsAccumulator::new(2, crate::metrics::shape_pairs(&offsets), 0.0);
        let last = Arc::new(Mutex::new(None));
        let seen = last.clone();
        let summary: SummaryBuilder = Box::new(move |run, _| {
            *seen.lock().expect("not poisoned") = Some(run.clone());
            serde_json::from_str(r#"{"t2_s": 0, "pairs": []}"#).expect("summary")
        });
        let truth: Option<Arc<dyn TruthSource>> = Some(Arc::new(Drifting));
        let sinks = RecorderSinks {
            trace: Box::new(trace),
            summary_path: dir.join("summary.json"),
            ballast: None,
            truth,
            networks: Vec::new(),
        };
        let recorder = Recorder::start(sinks, 2, metrics, summary).expect("starts");
        let sender = recorder.sender();
        for k in 0..10u32 {
            let t_s = f64::from(k) * 1e-3;
            let mut rows = sender.rows_buffer(2);
            rows.extend([row(1, 0.0, t_s), row(2, 3.0, t_s)]);
            sender.tick(TickRecord { t_s, tau_s: t_s, in_metrics: true, rows });
        }
        recorder.finish().expect("recorded");
        let run = last.lock().expect("not poisoned").clone().expect("a summary was built");
        // Seen, the pair is 3 m apart throughout; truly 3 m + t from 5 ms, the ticks before
        // (no truth yet) not counted.
        assert_eq!((run.shape_error_max_m, run.shape_error_rms_m), (0.0, 0.0));
        let errors_m: Vec<f64> = (5..10).map(|k| f64::from(k) * 1e-3).collect();
        let rms_m = (errors_m.iter().map(|e| e * e).sum::<f64>() / 5.0).sqrt();
        let max_m = run.true_shape_error_max_m.expect("a truth was recorded");
        assert!((max_m - 9e-3).abs() < 1e-12, "{max_m}");
        assert!((run.true_shape_error_rms_m.expect("recorded") - rms_m).abs() < 1e-12);
        let text = std::fs::read_to_string(dir.join("trace.csv")).expect("trace written");
        let lines: Vec<&str> = text.lines().collect();
        assert!(lines[0].ends_with(",s6,true_x_m,true_y_m,true_z_m"), "{}", lines[0]);
        // Vehicle 2 at 2 ms (line 6) has no truth yet; at 7 ms (line 16) it is 3.007 m east.
        assert!(lines[6].starts_with("0.002,2,") && lines[6].ends_with(",,,"), "{}", lines[6]);
        let cells: Vec<&str> = lines[16].split(',').collect();
        assert_eq!((cells[0], cells[1], cells.len()), ("0.007", "2", 43));
        let true_x_m: f64 = cells[40].parse().expect("a number");
        assert!((true_x_m - 3.007).abs() < 1e-12 && cells[41..] == ["0.0", "10.0"], "{}", lines[16]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_full_disk_stops_the_trace_but_not_the_metrics_and_is_reported() {
        let dir = std::env::temp_dir().join(format!("formation-recorder-full-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch dir");
        let trace = ParquetTraceWriter::with_row_groups(
            FullAfter { budget: 30_000 },
            &TraceMetadata::default(),
            TraceColumns::default(),
            500,
        )
        .expect("writer");
        // The final positions the recorder hands to the summary, as the summary is built.
        let finals = Arc::new(Mutex::new(Vec::new()));
        let seen = finals.clone();
        let summary: SummaryBuilder = Box::new(move |_, positions| {
            *seen.lock().expect("not poisoned") = positions.to_vec();
            serde_json::from_str(r#"{"t2_s": 3, "pairs": []}"#).expect("summary")
        });
        let metrics = MetricsAccumulator::new(2, Vec::new(), 3.0);
        let sinks = RecorderSinks {
            networks: Vec::new(),
            trace: Box::new(trace),
            summary_path: dir.join("summary.json"),
            ballast: None,
            truth: None,
        };
        let recorder = Recorder::start(sinks, 2, metrics, summary).expect("starts");
        let sender = recorder.sender();
        let ticks: u32 = 20_000;
        for k in 0..ticks {
            let mut rows = sender.rows_buffer(2);
            rows.extend([row(1, f64::from(k), f64::from(k) * 1e-3), row(2, -f64::from(k), f64::from(k) * 1e-3)]);
            let t_s = f64::from(k) * 1e-3;
            sender.tick(TickRecord { t_s, tau_s: t_s, in_metrics: true, rows });
        }
        let recording = recorder.finish().expect("the recorder goes on after the trace fails");
        let error = recording.trace_error.expect("the failure is reported");
        assert!(error.contains("No space left on device") && error.matches("os error 28").count() == 1, "{error}");
        assert!(recording.rows > 0 && recording.rows < 2 * u64::from(ticks), "{} rows", recording.rows);
        // The metrics saw every tick, after the failure too.
        let last = f64::from(ticks - 1);
        let finals = finals.lock().expect("not poisoned");
        assert_eq!((finals[0].x, finals[1].x), (last, -last));
        assert!(dir.join("summary.json").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
