//! The trace shared by `simulate` and `fly`: one row per vehicle per recorded step, the
//! columns of `COLUMNS` (schema: `docs/TRACE.md`), as `trace.parquet` (the default: zstd,
//! float32 where it holds the value to better than 1 µm and 0.001°) or `trace.csv` (the
//! original text format, every number exactly). Both writers implement [`TraceSink`];
//! [`TraceFile`] is one of them in a run directory, decimated to a trace rate if asked, and
//! readable after a crash up to the last [`PART_PERIOD`]: a CSV trace is flushed that often, a
//! Parquet trace keeps a copy in rolling complete files (`parts.rs`) until it is closed.
//!
//! Force, torque and `s` are unknown where the writer is not given them: empty CSV cells,
//! NaN in Parquet; a flight's Parquet trace has no force or torque columns at all (a
//! companion in flight cannot measure the wrench). A flight's trace alone has the mission
//! clock (`tau_s`, `clock_rate`: the operator's pause warps it), which a `simulate` trace
//! does not write, so its files are what they were before the clock existed.

mod columns;
mod parquet;
pub(crate) mod parts;
mod truth;

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use formation_physics::plant::{RigidBodyState, Wrench};
use nalgebra::{Vector3, Vector6};

use crate::guidance::Command;
use crate::shaper::warp::ClockSample;
use crate::shaper::Reference;

#[cfg(test)]
pub(crate) use columns::Storage;
pub use columns::TraceColumns;
pub(crate) use columns::{Column, COLUMNS};
pub use parquet::{ParquetTraceWriter, TraceMetadata, ROW_GROUP_ROWS, RUN_ID_KEY};
pub use parts::{TraceParts, PARTS_DIR, PART_PERIOD};
pub use truth::TruthSource;

/// Where trace rows go: a CSV or Parquet writer, or a test's stand-in.
pub trait TraceSink {
    /// Appends one row (or, decimated, drops it).
    fn write(&mut self, row: &TraceRow<'_>) -> io::Result<()>;
    /// Hands what was written to the operating system: CSV rows are then in the file; a
    /// Parquet file becomes readable only when it is closed (its footer), so a
    /// [`TraceFile`] closes a part of its crash copy here when one is due.
    fn flush(&mut self) -> io::Result<()>;
    /// Writes what is buffered and ends the file (the Parquet footer); later writes fail.
    fn close(&mut self) -> io::Result<()>;
    /// Rows written so far.
    fn rows(&self) -> u64;
}

/// File format of the trace; `parquet` or `csv` on the command line.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum TraceFormat {
    /// `trace.parquet`: columnar, compressed, typed.
    #[default]
    Parquet,
    /// `trace.csv`: one text line per row, every number exactly.
    Csv,
}

formation_physics::named_enum!(TraceFormat { Parquet => "parquet", Csv => "csv" });

impl TraceFormat {
    /// The trace's file name in a run directory.
    pub fn file_name(self) -> &'static str {
        match self {
            TraceFormat::Parquet => "trace.parquet",
            TraceFormat::Csv => "trace.csv",
        }
    }
}

/// The trace file names of every format, the order `report` looks for them in.
pub const TRACE_FILES: [&str; 2] = ["trace.parquet", "trace.csv"];

/// How a run's trace is written.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceSettings {
    /// File format.
    pub format: TraceFormat,
    /// Rows per vehicle per second written, Hz (`None`: every step). The metrics and the
    /// summary always use every step.
    pub rate_hz: Option<f64>,
    /// Whether the force and torque columns exist (Parquet; `simulate` knows the wrench).
    pub wrench: bool,
    /// Whether the true position columns exist (both formats): a run in a simulated world
    /// (a world file), whose rows carry [`TraceRow::true_position`].
    pub truth: bool,
    /// Whether the `network` column exists (both formats): a run of a mission with
    /// `[[networks]]`, whose rows carry [`TraceRow::network`].
    pub networks: bool,
}

/// [`TraceMetadata::source`] of a flight: its trace has the mission clock columns.
pub const FLY_SOURCE: &str = "fly";

/// A trace rate that is no rate of the run: not a number above 0 Hz, or faster than its steps.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("--trace-rate-hz {rate_hz}: expected a rate > 0 Hz and at most {step_rate} ({step_rate_hz} Hz)")]
pub struct TraceRateError {
    /// The rate refused, Hz.
    pub(crate) rate_hz: f64,
    /// The run's step rate, Hz.
    pub(crate) step_rate_hz: f64,
    /// What that step rate is, in words: `the guidance rate`, `the step rate 1/dt`.
    pub(crate) step_rate: &'static str,
}

/// Checks a trace rate (`None`: every step) against the run's `step_rate_hz`, named
/// `step_rate` in the error: above 0 Hz and at most the step rate, within 1e-9 of it so that a
/// step rate computed as `1/dt` is taken as a trace rate.
pub fn check_trace_rate(
    rate_hz: Option<f64>,
    step_rate_hz: f64,
    step_rate: &'static str,
) -> Result<(), TraceRateError> {
    match rate_hz {
        Some(rate) if !(rate.is_finite() && rate > 0.0 && rate <= step_rate_hz * (1.0 + 1e-9)) => {
            Err(TraceRateError { rate_hz: rate, step_rate_hz, step_rate })
        }
        _ => Ok(()),
    }
}

/// A trace being written into a run directory, decimated to `TraceSettings::rate_hz`; what
/// was written reaches the disk in readable form at least every [`PART_PERIOD`] (at the
/// first row of a new time after it, or at a flush).
pub struct TraceFile {
    writer: FormatWriter,
    decimator: Decimator,
    path: PathBuf,
    /// A write or flush failed (a full disk, a file-size limit).
    failed: bool,
    /// A Parquet trace's copy in rolling parts, until the trace is closed.
    parts: Option<TraceParts>,
    /// When the rows written next reach the disk readable: a CSV flush, a part closed.
    checkpoint_due: Instant,
    /// Time between two of those, [`PART_PERIOD`] unless set.
    checkpoint_period: Duration,
    /// Time of the last row written, s; a step's rows share it and stay in one part.
    last_t_s: f64,
}

enum FormatWriter {
    Csv(TraceWriter<BufWriter<File>>),
    // Boxed: the Arrow writer's state is four times the CSV writer's.
    Parquet(Box<ParquetTraceWriter<File>>),
    /// A CSV trace closed after a failure, cut back to its last complete row.
    Cut(CutTrace),
}

/// What is left of a CSV trace cut after a failure: its row count; it takes no more rows.
struct CutTrace {
    rows: u64,
}

impl TraceSink for CutTrace {
    fn write(&mut self, _: &TraceRow<'_>) -> io::Result<()> {
        Err(io::Error::other("the trace was closed after a write failed"))
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }

    fn close(&mut self) -> io::Result<()> {
        Ok(())
    }

    fn rows(&self) -> u64 {
        self.rows
    }
}

/// Cuts the file at `path` after its last newline, so a reader sees whole lines only (a
/// failed write may have left part of one), and returns its number of lines. Rows are under
/// 1 kB, so the last newline is in the last 64 KiB, or the file holds no whole line.
fn cut_to_last_line(path: &Path) -> io::Result<u64> {
    use std::io::{Read, Seek, SeekFrom};
    let mut file = std::fs::OpenOptions::new().read(true).write(true).open(path)?;
    let len = file.metadata()?.len();
    let start = len.saturating_sub(1 << 16);
    file.seek(SeekFrom::Start(start))?;
    let mut tail = Vec::new();
    file.read_to_end(&mut tail)?;
    let keep = tail.iter().rposition(|b| *b == b'\n').map_or(0, |at| start + at as u64 + 1);
    file.set_len(keep)?;
    file.seek(SeekFrom::Start(0))?;
    let mut lines = 0;
    let mut block = vec![0u8; 1 << 16];
    loop {
        let n = file.read(&mut block)?;
        if n == 0 {
            return Ok(lines);
        }
        lines += block[..n].iter().filter(|b| **b == b'\n').count() as u64;
    }
}

impl TraceFile {
    /// Creates `dir/trace.parquet` or `dir/trace.csv` (replacing one that is there); a trace
    /// rate that is not a finite number of hertz above 0 is refused. A trace whose
    /// `metadata.source` is [`FLY_SOURCE`] has the mission clock columns.
    pub fn create(dir: &Path, settings: &TraceSettings, metadata: &TraceMetadata) -> io::Result<TraceFile> {
        if let Some(rate_hz) = settings.rate_hz.filter(|r| !(r.is_finite() && *r > 0.0)) {
            let message = format!("trace rate {rate_hz} Hz: expected a finite rate above 0 Hz");
            return Err(io::Error::new(io::ErrorKind::InvalidInput, message));
        }
        let path = dir.join(settings.format.file_name());
        let file = File::create(&path)?;
        let optional = TraceColumns {
            wrench: settings.wrench,
            truth: settings.truth,
            clock: metadata.source == FLY_SOURCE,
            network: settings.networks,
        };
        let (writer, parts) = match settings.format {
            TraceFormat::Csv => {
                let out = BufWriter::with_capacity(1 << 20, file);
                (FormatWriter::Csv(TraceWriter::with_columns(out, optional)?), None)
            }
            TraceFormat::Parquet => (
                FormatWriter::Parquet(Box::new(ParquetTraceWriter::new(file, metadata, optional)?)),
                Some(TraceParts::create(dir, metadata, optional)?),
            ),
        };
        Ok(TraceFile {
            writer,
            decimator: Decimator::new(settings.rate_hz),
            path,
            failed: false,
            parts,
            checkpoint_due: Instant::now() + PART_PERIOD,
            checkpoint_period: PART_PERIOD,
            last_t_s: f64::NAN,
        })
    }

    /// Makes what is written readable on disk every `period` instead of every
    /// [`PART_PERIOD`] (zero: at every new time).
    #[cfg(test)]
    pub(crate) fn checkpoint_every(mut self, period: Duration) -> TraceFile {
        self.checkpoint_due = Instant::now() + period;
        self.checkpoint_period = period;
        self
    }

    /// Makes the rows written so far readable on disk when [`PART_PERIOD`] has passed since
    /// the last time: flushes a CSV trace, closes the open part of a Parquet one.
    fn checkpoint_if_due(&mut self) -> io::Result<()> {
        let now = Instant::now();
        if now < self.checkpoint_due {
            return Ok(());
        }
        self.checkpoint_due = now + self.checkpoint_period;
        match (&mut self.writer, &mut self.parts) {
            (FormatWriter::Csv(csv), _) => csv.flush(),
            (_, Some(parts)) => {
                if let Err(error) = parts.publish() {
                    self.drop_parts(&error);
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// The crash copy failed (a full disk, a file-size limit): said once, and removed, which
    /// frees its space; `trace.parquet` goes on as it would without it, and is then lost if
    /// the run is killed.
    fn drop_parts(&mut self, error: &io::Error) {
        if let Some(mut parts) = self.parts.take() {
            tracing::warn!(
                "writing the trace's crash copy in {} failed: {error}; removed, {} goes on without it \
                 (a kill now loses the trace)",
                parts.dir().display(),
                self.path.display()
            );
            // The error that stopped it is the one just said.
            let _ = parts.remove();
        }
    }

    /// Ends the crash copy once the trace is closed: removed when `trace.parquet` is complete
    /// (`complete`), else its open part closed and kept, as the rows the trace may lack.
    fn close_parts(&mut self, complete: bool) {
        let Some(mut parts) = self.parts.take() else {
            return;
        };
        let (ended, what) = if complete { (parts.remove(), "removing") } else { (parts.keep(), "closing") };
        if let Err(error) = ended {
            tracing::warn!("{what} the trace's crash copy in {}: {error}", parts.dir().display());
        }
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the rows also go to a crash copy (`trace.parts/`): a Parquet trace whose copy
    /// has not failed, until it is closed.
    #[cfg(test)]
    pub(crate) fn has_crash_copy(&self) -> bool {
        self.parts.is_some()
    }

    fn sink(&mut self) -> &mut dyn TraceSink {
        match &mut self.writer {
            FormatWriter::Csv(csv) => csv,
            FormatWriter::Parquet(parquet) => parquet.as_mut(),
            FormatWriter::Cut(cut) => cut,
        }
    }

    /// Marks the trace failed when `result` is an error.
    fn note(&mut self, result: io::Result<()>) -> io::Result<()> {
        self.failed |= result.is_err();
        result
    }

    /// A CSV trace that failed: what could not be written is dropped (never flushed later,
    /// mid-line) and the file cut back to its last complete row; its rows are then those in
    /// the file.
    fn cut_csv(&mut self) -> io::Result<()> {
        if !matches!(self.writer, FormatWriter::Csv(_)) {
            return Ok(());
        }
        let rows = self.rows();
        if let FormatWriter::Csv(csv) = std::mem::replace(&mut self.writer, FormatWriter::Cut(CutTrace { rows })) {
            let (_file, _unwritten) = csv.into_inner().into_parts();
            let lines = cut_to_last_line(&self.path)?;
            // Less the header.
            self.writer = FormatWriter::Cut(CutTrace { rows: lines.saturating_sub(1) });
        }
        Ok(())
    }
}

impl TraceSink for TraceFile {
    fn write(&mut self, row: &TraceRow<'_>) -> io::Result<()> {
        if !self.decimator.keep(row.t_s) {
            return Ok(());
        }
        if row.t_s != self.last_t_s {
            self.last_t_s = row.t_s;
            let checkpoint = self.checkpoint_if_due();
            self.note(checkpoint)?;
        }
        let written = self.sink().write(row);
        self.note(written)?;
        if let Some(Err(error)) = self.parts.as_mut().map(|parts| parts.write(row)) {
            self.drop_parts(&error);
        }
        Ok(())
    }

    fn flush(&mut self) -> io::Result<()> {
        let flushed = self.sink().flush();
        self.note(flushed)?;
        let checkpoint = self.checkpoint_if_due();
        self.note(checkpoint)
    }

    fn close(&mut self) -> io::Result<()> {
        let closed = self.sink().close();
        self.close_parts(!self.failed && closed.is_ok());
        if self.failed || closed.is_err() {
            self.cut_csv()?;
        }
        closed
    }

    fn rows(&self) -> u64 {
        match &self.writer {
            FormatWriter::Csv(csv) => csv.rows(),
            FormatWriter::Parquet(parquet) => parquet.rows(),
            FormatWriter::Cut(cut) => cut.rows,
        }
    }
}

/// Closes the trace on every path that drops it unclosed (an early return, a panic), so a
/// completed `trace.parquet` is there and its crash copy removed.
impl Drop for TraceFile {
    fn drop(&mut self) {
        let _ = self.close();
    }
}

/// Keeps the first step at or after each multiple of a trace period, with all its rows
/// (the rows of one step share their time).
#[derive(Debug, Clone)]
pub(crate) struct Decimator {
    period_s: Option<f64>,
    last_slot: Option<f64>,
    last_t_s: f64,
    last_keep: bool,
}

impl Decimator {
    /// Every step (`None`), or `rate_hz` steps per second.
    pub(crate) fn new(rate_hz: Option<f64>) -> Decimator {
        Decimator { period_s: rate_hz.map(|r| 1.0 / r), last_slot: None, last_t_s: f64::NAN, last_keep: true }
    }

    /// Whether the rows at `t_s` are written; times must not decrease.
    pub(crate) fn keep(&mut self, t_s: f64) -> bool {
        let Some(period_s) = self.period_s else {
            return true;
        };
        if t_s == self.last_t_s {
            return self.last_keep;
        }
        // A millionth of a period absorbs the rounding of `k · dt` (0.1 + 0.2 > 0.3).
        let slot = (t_s / period_s + 1e-6).floor();
        let keep = self.last_slot.is_none_or(|last| slot > last);
        if keep {
            self.last_slot = Some(slot);
        }
        self.last_t_s = t_s;
        self.last_keep = keep;
        keep
    }
}

/// Header of `trace.csv`.
pub(crate) const TRACE_HEADER: &str = "t_s,vehicle,x_m,y_m,z_m,vx_mps,vy_mps,vz_mps,qw,qx,qy,qz,wx_radps,wy_radps,wz_radps,ref_x_m,ref_y_m,ref_z_m,ref_qw,ref_qx,ref_qy,ref_qz,cmd_x_m,cmd_y_m,cmd_z_m,cmd_p1,cmd_p2,cmd_p3,force_x_n,force_y_n,force_z_n,torque_x_nm,torque_y_nm,torque_z_nm,s1,s2,s3,s4,s5,s6";

/// One row of the trace.
#[derive(Debug, Clone, Copy)]
pub struct TraceRow<'a> {
    /// Flight time since mission t = 0, s: mission time but where the operator paused.
    pub t_s: f64,
    /// Vehicle id (from 1).
    pub vehicle: u8,
    /// Measured state.
    pub state: &'a RigidBodyState,
    /// Reference at `t_s`.
    pub reference: &'a Reference,
    /// Command sent at `t_s`.
    pub command: &'a Command,
    /// Control wrench applied (ground force, body torque), when known.
    pub wrench: Option<&'a Wrench>,
    /// Sliding variable, when known.
    pub sliding: Option<&'a Vector6<f64>>,
    /// Where the vehicle really was at `t_s`, ground ENU, m, when a simulated world knows
    /// it (`state` is then the estimate the companion received); written only by a trace
    /// created with [`TraceSettings::truth`].
    pub true_position: Option<&'a Vector3<f64>>,
    /// The mission clock at `t_s` (its mission time `τ`, the reference's time, and its rate
    /// `ρ`), for a flight, whose operator may pause it; `None` for `simulate`, whose mission
    /// time is `t_s`. Written only by a trace with the clock columns ([`FLY_SOURCE`]).
    pub clock: Option<ClockSample>,
    /// The index of the vehicle's `[[networks]]` entry, from 0, in a mission with networks
    /// (`vehicle` is then its id on that network); written only by a trace created with
    /// [`TraceSettings::networks`].
    pub network: Option<u8>,
}

/// The mission clock columns of a flight's `trace.csv`, after [`TRACE_HEADER`].
pub(crate) const CLOCK_HEADER: &str = "tau_s,clock_rate";

/// The true position columns of `trace.csv`, after [`TRACE_HEADER`] (and [`CLOCK_HEADER`]),
/// when a run has them.
pub(crate) const TRUTH_HEADER: &str = "true_x_m,true_y_m,true_z_m";

/// The network column of `trace.csv`, last, when a mission has `[[networks]]`.
pub(crate) const NETWORK_HEADER: &str = "network";

/// Writes trace rows to any writer (a `BufWriter<File>` in practice).
pub struct TraceWriter<W: Write> {
    out: W,
    rows: u64,
    line: Vec<u8>,
    floats: ryu::Buffer,
    /// The rows have the mission clock columns.
    clock: bool,
    /// The rows end with the true position columns.
    truth: bool,
    /// ... then with the network column.
    network: bool,
}

impl<W: Write> TraceWriter<W> {
    /// Writes the header.
    pub fn new(out: W) -> io::Result<Self> {
        Self::with_columns(out, TraceColumns::default())
    }

    /// Writes the header, with the mission clock columns when `columns.clock` and the true
    /// position columns when `columns.truth` (a CSV trace always has the wrench columns, so
    /// `columns.wrench` is not asked).
    pub fn with_columns(mut out: W, columns: TraceColumns) -> io::Result<Self> {
        let mut header = String::from(TRACE_HEADER);
        for (wanted, more) in
            [(columns.clock, CLOCK_HEADER), (columns.truth, TRUTH_HEADER), (columns.network, NETWORK_HEADER)]
        {
            if wanted {
                header.push(',');
                header.push_str(more);
            }
        }
        writeln!(out, "{header}")?;
        Ok(Self {
            out,
            rows: 0,
            line: Vec::with_capacity(1024),
            floats: ryu::Buffer::new(),
            clock: columns.clock,
            truth: columns.truth,
            network: columns.network,
        })
    }

    /// Appends one row. Numbers are written in the shortest form that reads back to the
    /// same `f64` (ryu), so the trace holds exactly what was simulated; a non-finite value
    /// is written as `NaN` / `inf` / `-inf`.
    pub(crate) fn write(&mut self, row: &TraceRow<'_>) -> io::Result<()> {
        self.line.clear();
        push_float(&mut self.line, &mut self.floats, row.t_s);
        self.line.push(b',');
        // Writing into a Vec cannot fail; no per-row String.
        let _ = write!(self.line, "{}", row.vehicle);
        for x in columns::state_values(row) {
            self.line.push(b',');
            push_float(&mut self.line, &mut self.floats, x);
        }
        match row.wrench {
            Some(w) => {
                for x in w.force_n.iter().chain(w.torque_nm.iter()) {
                    self.line.push(b',');
                    push_float(&mut self.line, &mut self.floats, *x);
                }
            }
            None => self.line.extend_from_slice(b",,,,,,"),
        }
        match row.sliding {
            Some(v) => {
                for x in v.iter() {
                    self.line.push(b',');
                    push_float(&mut self.line, &mut self.floats, *x);
                }
            }
            None => self.line.extend_from_slice(b",,,,,,"),
        }
        if self.clock {
            self.push_clock(row.clock);
        }
        if self.truth {
            self.push_truth(row.true_position);
        }
        if self.network {
            self.line.push(b',');
            if let Some(network) = row.network {
                // Writing into a Vec cannot fail.
                let _ = write!(self.line, "{network}");
            }
        }
        self.line.push(b'\n');
        self.out.write_all(&self.line)?;
        self.rows += 1;
        Ok(())
    }

    /// The mission clock cells of a row, `τ` and `ρ` exactly: empty where not known.
    fn push_clock(&mut self, clock: Option<ClockSample>) {
        match clock {
            Some(clock) => {
                for x in [clock.tau_s, clock.rho] {
                    self.line.push(b',');
                    push_float(&mut self.line, &mut self.floats, x);
                }
            }
            None => self.line.extend_from_slice(b",,"),
        }
    }

    /// The true position cells of a row: empty where the truth is not known.
    fn push_truth(&mut self, true_position: Option<&Vector3<f64>>) {
        match true_position {
            Some(p) => {
                for x in p.iter() {
                    self.line.push(b',');
                    push_float(&mut self.line, &mut self.floats, *x);
                }
            }
            None => self.line.extend_from_slice(b",,,"),
        }
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Flushes buffered rows to the underlying writer (so what was recorded is on disk).
    pub(crate) fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// The writer, as it is (nothing flushed).
    pub(crate) fn into_inner(self) -> W {
        self.out
    }

    /// Flushes and returns the writer.
    #[cfg(test)]
    pub(crate) fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

impl<W: Write> TraceSink for TraceWriter<W> {
    fn write(&mut self, row: &TraceRow<'_>) -> io::Result<()> {
        TraceWriter::write(self, row)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    fn close(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    fn rows(&self) -> u64 {
        self.rows
    }
}

/// Appends `x` in shortest round-trip form; ryu's output for non-finite values ("NaN",
/// "inf", "-inf") is what the report's reader and most CSV tools accept.
fn push_float(line: &mut Vec<u8>, buffer: &mut ryu::Buffer, x: f64) {
    line.extend_from_slice(buffer.format(x).as_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trace_rate_is_taken_up_to_the_step_rate_and_refused_above_or_at_0() {
        assert_eq!(check_trace_rate(None, 100.0, "the guidance rate"), Ok(()));
        assert_eq!(check_trace_rate(Some(100.0), 100.0, "the guidance rate"), Ok(()));
        assert_eq!(check_trace_rate(Some(1.0 / 1e-3), 1.0 / 1e-3, "the step rate 1/dt"), Ok(()));
        let refused = check_trace_rate(Some(5000.0), 1000.0, "the step rate 1/dt").unwrap_err();
        assert_eq!(
            refused.to_string(),
            "--trace-rate-hz 5000: expected a rate > 0 Hz and at most the step rate 1/dt (1000 Hz)"
        );
        for bad in [0.0, -1.0, f64::NAN, 100.001] {
            assert!(check_trace_rate(Some(bad), 100.0, "the guidance rate").is_err(), "{bad}");
        }
    }
    use nalgebra::UnitQuaternion;

    #[test]
    fn row_has_forty_columns_and_round_trips_exactly() {
        let state = RigidBodyState::at_rest(Vector3::new(0.1, -2.0 / 3.0, 1e-300), UnitQuaternion::identity());
        let reference = Reference {
            position_m: Vector3::new(1.0, 2.0, 3.0),
            velocity_mps: Vector3::zeros(),
            acceleration_mps2: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            angular_velocity_radps: Vector3::zeros(),
            angular_acceleration_radps2: Vector3::zeros(),
        };
        let command = Command {
            position_m: Vector3::new(f64::NAN, 0.0, 0.0),
            attitude_mrp: Vector3::zeros(),
            sliding: Vector6::zeros(),
        };
        let mut writer = TraceWriter::new(Vec::new()).unwrap();
        writer
            .write(&TraceRow {
                network: None,
                t_s: 0.001,
                vehicle: 2,
                state: &state,
                reference: &reference,
                command: &command,
                wrench: None,
                sliding: None,
                true_position: None,
                clock: None,
            })
            .unwrap();
        let text = String::from_utf8(writer.finish().unwrap()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0].split(',').count(), 40);
        let cells: Vec<&str> = lines[1].split(',').collect();
        assert_eq!(cells.len(), 40);
        assert_eq!(cells[0], "0.001");
        assert_eq!(cells[1], "2");
        assert_eq!(cells[3].parse::<f64>().unwrap(), -2.0 / 3.0);
        assert_eq!(cells[4].parse::<f64>().unwrap(), 1e-300);
        assert_eq!(cells[22], "NaN");
        assert!(cells[28..].iter().all(|c| c.is_empty()));
    }
}

/// Stand-ins for the tests of the writers and of the flight recorder.
#[cfg(test)]
pub(crate) mod testing {
    use std::io::{self, Write};

    use nalgebra::{UnitQuaternion, Vector3};

    use crate::shaper::Reference;

    /// A reference holding still at `position_m`, level.
    pub(crate) fn still_reference(position_m: Vector3<f64>) -> Reference {
        Reference {
            position_m,
            velocity_mps: Vector3::zeros(),
            acceleration_mps2: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            angular_velocity_radps: Vector3::zeros(),
            angular_acceleration_radps2: Vector3::zeros(),
        }
    }

    /// Writes `steps` steps at 1 kHz of vehicles 1 and 2 holding still at x = 1 m and 2 m.
    pub(crate) fn write_steps(sink: &mut impl super::TraceSink, steps: u32) {
        use formation_physics::plant::RigidBodyState;
        use nalgebra::Vector6;
        for k in 0..steps {
            for vehicle in [1u8, 2] {
                let state =
                    RigidBodyState::at_rest(Vector3::new(f64::from(vehicle), 0.0, 2.0), UnitQuaternion::identity());
                let reference = still_reference(state.position_m);
                let command = crate::guidance::Command {
                    position_m: state.position_m,
                    attitude_mrp: Vector3::zeros(),
                    sliding: Vector6::zeros(),
                };
                let row = super::TraceRow {
                    network: None,
                    t_s: f64::from(k) * 1e-3,
                    vehicle,
                    state: &state,
                    reference: &reference,
                    command: &command,
                    wrench: None,
                    sliding: Some(&command.sliding),
                    true_position: None,
                    clock: None,
                };
                sink.write(&row).expect("row written");
            }
        }
    }

    /// A writer that takes `budget` bytes, then fails as a full disk does (ENOSPC).
    pub(crate) struct FullAfter {
        /// Bytes it still accepts.
        pub(crate) budget: usize,
    }

    impl Write for FullAfter {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            if buf.len() > self.budget {
                return Err(io::Error::from_raw_os_error(28));
            }
            self.budget -= buf.len();
            Ok(buf.len())
        }

        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }
}

#[cfg(test)]
mod format_tests {
    use super::*;

    #[test]
    fn the_column_table_is_the_csv_header() {
        let names: Vec<&str> =
            COLUMNS.iter().filter(|c| !c.truth_only && !c.fly_only && !c.network_only).map(|c| c.name).collect();
        assert_eq!(names.join(","), TRACE_HEADER);
        let all: Vec<&str> = COLUMNS.iter().map(|c| c.name).collect();
        let expected = format!("{TRACE_HEADER},{CLOCK_HEADER},{TRUTH_HEADER},{NETWORK_HEADER}");
        assert_eq!(all.join(","), expected, "the clock after s6, the true position, the network last");
        let simulate_only: Vec<&str> = COLUMNS.iter().filter(|c| c.simulate_only).map(|c| c.name).collect();
        assert_eq!(simulate_only, ["force_x_n", "force_y_n", "force_z_n", "torque_x_nm", "torque_y_nm", "torque_z_nm"]);
        let fly_only: Vec<(&str, Storage)> =
            COLUMNS.iter().filter(|c| c.fly_only).map(|c| (c.name, c.storage)).collect();
        assert_eq!(fly_only, [("tau_s", Storage::F64), ("clock_rate", Storage::F32)]);
    }

    #[test]
    fn decimation_keeps_the_first_step_of_each_period_with_all_its_rows() {
        let mut every = Decimator::new(None);
        assert!((0..5).all(|k| every.keep(f64::from(k) * 1e-3)));
        // 1 kHz steps at 100 Hz: steps 0, 10, 20, ... (k · 0.001 is not exact in binary).
        let mut decimator = Decimator::new(Some(100.0));
        let kept: Vec<u32> = (0..35).filter(|&k| decimator.keep(f64::from(k) * 0.001)).collect();
        assert_eq!(kept, [0, 10, 20, 30]);
        // Three vehicles share a step's time: all three rows or none.
        let mut decimator = Decimator::new(Some(100.0));
        let rows: Vec<bool> = [0.0, 0.0, 0.0, 0.001, 0.001, 0.01, 0.01].iter().map(|&t| decimator.keep(t)).collect();
        assert_eq!(rows, [true, true, true, false, false, true, true]);
        // 300 Hz from 1 kHz: the first step at or after each multiple of 1/300 s.
        let mut decimator = Decimator::new(Some(300.0));
        let kept: Vec<u32> = (0..11).filter(|&k| decimator.keep(f64::from(k) * 0.001)).collect();
        assert_eq!(kept, [0, 4, 7, 10]);
    }

    #[test]
    fn a_failed_csv_trace_is_cut_to_its_last_complete_row() {
        let dir = std::env::temp_dir().join(format!("formation-cut-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("trace.csv");
        std::fs::write(&path, "t,vehicle\n0,1\n0.001,1\n0.002,").unwrap();
        assert_eq!(cut_to_last_line(&path).unwrap(), 3);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "t,vehicle\n0,1\n0.001,1\n");
        cut_to_last_line(&path).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "t,vehicle\n0,1\n0.001,1\n", "whole lines stay");
        std::fs::write(&path, "t,veh").unwrap();
        assert_eq!(cut_to_last_line(&path).unwrap(), 0);
        assert_eq!(std::fs::read(&path).unwrap(), b"");
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn parquet_trace(dir: &Path) -> TraceFile {
        let settings =
            TraceSettings { format: TraceFormat::Parquet, rate_hz: None, wrench: false, truth: false, networks: false };
        let metadata = TraceMetadata { run_id: "run-7".to_owned(), ..TraceMetadata::default() };
        TraceFile::create(dir, &settings, &metadata).expect("trace created").checkpoint_every(Duration::ZERO)
    }

    fn parquet_rows(path: &Path) -> (i64, Option<String>) {
        let file = File::open(path).expect("part");
        let reader = ::parquet::file::reader::SerializedFileReader::new(file).expect("a complete Parquet file");
        let metadata = ::parquet::file::reader::FileReader::metadata(&reader).file_metadata().clone();
        let run_id =
            metadata.key_value_metadata().and_then(|kv| kv.iter().find(|p| p.key == RUN_ID_KEY)?.value.clone());
        (metadata.num_rows(), run_id)
    }

    /// Waits until the parts' thread has published `path`, at most 10 s.
    fn wait_for(path: &Path) {
        let deadline = Instant::now() + Duration::from_secs(10);
        while !path.exists() {
            assert!(Instant::now() < deadline, "{} never appeared", path.display());
            std::thread::yield_now();
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("formation-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch dir");
        dir
    }

    #[test]
    fn a_killed_parquet_trace_leaves_its_closed_parts_readable() {
        let dir = scratch("parts-killed");
        let mut trace = parquet_trace(&dir);
        testing::write_steps(&mut trace, 5);
        // Killed: nothing more runs, not even the drop.
        std::mem::forget(trace);
        wait_for(&dir.join(PARTS_DIR).join("part-000003.parquet"));
        let mut names: Vec<String> = std::fs::read_dir(dir.join(PARTS_DIR))
            .expect("parts")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        // Each new time closed the part before it; the last step's rows had not yet left the
        // writing thread.
        assert_eq!(names, ["part-000000.parquet", "part-000001.parquet", "part-000002.parquet", "part-000003.parquet"]);
        for name in &names {
            assert_eq!(parquet_rows(&dir.join(PARTS_DIR).join(name)), (2, Some("run-7".to_owned())), "{name}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_closed_parquet_trace_removes_its_parts() {
        let dir = scratch("parts-closed");
        let mut trace = parquet_trace(&dir);
        testing::write_steps(&mut trace, 5);
        wait_for(&dir.join(PARTS_DIR).join("part-000003.parquet"));
        trace.close().expect("closed");
        assert!(!dir.join(PARTS_DIR).exists(), "the parts are gone");
        assert_eq!(parquet_rows(&dir.join("trace.parquet")), (10, Some("run-7".to_owned())));
        // Dropped unclosed, as on an early return: the same.
        let mut trace = parquet_trace(&dir);
        testing::write_steps(&mut trace, 3);
        drop(trace);
        assert!(!dir.join(PARTS_DIR).exists(), "the parts are gone after a drop");
        assert_eq!(parquet_rows(&dir.join("trace.parquet")).0, 6);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_failed_crash_copy_is_removed_and_the_trace_goes_on() {
        let dir = scratch("parts-failed");
        let mut trace = parquet_trace(&dir);
        testing::write_steps(&mut trace, 3);
        wait_for(&dir.join(PARTS_DIR).join("part-000001.parquet"));
        // The parts' directory gone under it: the next part cannot be created.
        std::fs::remove_dir_all(dir.join(PARTS_DIR)).expect("removed");
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut steps = 3;
        while trace.has_crash_copy() {
            assert!(Instant::now() < deadline, "the crash copy never failed");
            testing::write_steps(&mut trace, 1);
            steps += 1;
        }
        testing::write_steps(&mut trace, 2);
        trace.close().expect("trace.parquet closes");
        assert_eq!(parquet_rows(&dir.join("trace.parquet")).0, 2 * (steps + 2));
        assert!(!dir.join(PARTS_DIR).exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_csv_trace_is_flushed_at_each_checkpoint() {
        let dir = scratch("csv-checkpoint");
        let settings =
            TraceSettings { format: TraceFormat::Csv, rate_hz: None, wrench: false, truth: false, networks: false };
        let mut trace = TraceFile::create(&dir, &settings, &TraceMetadata::default())
            .expect("trace created")
            .checkpoint_every(Duration::ZERO);
        testing::write_steps(&mut trace, 4);
        // The header and the three steps before the last are in the file, without a flush.
        let text = std::fs::read_to_string(dir.join("trace.csv")).expect("trace.csv");
        assert_eq!(text.lines().count(), 1 + 6, "{text}");
        assert!(!dir.join(PARTS_DIR).exists());
        std::mem::forget(trace);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A flight's CSV trace: the clock's two cells after `s6`, `τ` and `ρ` exactly, empty for
    /// a row without a clock; the true position after them. Any other source: no clock.
    #[test]
    fn a_flight_csv_trace_has_the_clock_after_s6_and_others_have_none() {
        let dir = scratch("csv-clock");
        let state = RigidBodyState::at_rest(Vector3::new(1.0, 2.0, 3.0), nalgebra::UnitQuaternion::identity());
        let reference = testing::still_reference(state.position_m);
        let command =
            Command { position_m: state.position_m, attitude_mrp: Vector3::zeros(), sliding: Vector6::zeros() };
        let clock = ClockSample { tau_s: 2.0 + 1.0 / 3.0, rho: 0.123_456_789, rho_dot: -1.5 };
        let truth = Vector3::new(1.5, 2.5, 3.5);
        for (source, expected) in [(FLY_SOURCE, true), ("simulate", false), ("", false)] {
            let settings =
                TraceSettings { format: TraceFormat::Csv, rate_hz: None, wrench: false, truth: true, networks: false };
            let metadata = TraceMetadata { source: source.to_owned(), ..TraceMetadata::default() };
            let mut trace = TraceFile::create(&dir, &settings, &metadata).expect("trace created");
            for (t_s, clock) in [(0.0, Some(clock)), (0.01, None)] {
                let row = TraceRow {
                    network: None,
                    t_s,
                    vehicle: 1,
                    state: &state,
                    reference: &reference,
                    command: &command,
                    wrench: None,
                    sliding: None,
                    true_position: Some(&truth),
                    clock,
                };
                trace.write(&row).expect("row written");
            }
            trace.close().expect("closed");
            let text = std::fs::read_to_string(dir.join("trace.csv")).expect("trace.csv");
            let lines: Vec<&str> = text.lines().collect();
            if !expected {
                assert_eq!(lines[0], format!("{TRACE_HEADER},{TRUTH_HEADER}"), "source {source:?}");
                assert_eq!(lines[1].split(',').count(), 43);
                continue;
            }
            assert_eq!(lines[0], format!("{TRACE_HEADER},{CLOCK_HEADER},{TRUTH_HEADER}"));
            let cells: Vec<&str> = lines[1].split(',').collect();
            assert_eq!(cells.len(), 45);
            assert_eq!(cells[40].parse::<f64>().expect("τ"), 2.0 + 1.0 / 3.0);
            assert_eq!(cells[41].parse::<f64>().expect("ρ"), 0.123_456_789);
            assert_eq!(cells[42], "1.5", "the true position after the clock");
            let cells: Vec<&str> = lines[2].split(',').collect();
            assert_eq!((cells.len(), cells[40], cells[41]), (45, "", ""), "no clock: empty cells");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn trace_formats_by_name() {
        assert_eq!("csv".parse::<TraceFormat>().ok(), Some(TraceFormat::Csv));
        assert_eq!(TraceFormat::default().file_name(), "trace.parquet");
        assert!("feather".parse::<TraceFormat>().is_err());
    }
}
