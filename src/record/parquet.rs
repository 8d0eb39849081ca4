//! `trace.parquet`: the trace as Apache Parquet through the `arrow`/`parquet` crates, zstd
//! compressed, row groups written as the run goes so memory stays flat however long it is.
//!
//! Rows are gathered into column buffers of [`BATCH_ROWS`], handed to the Arrow writer,
//! which encodes and compresses them into the open row group and writes that group out every
//! [`ROW_GROUP_ROWS`] rows. Floats are stored byte-stream-split (each byte of the values in
//! its own stream) before zstd, which makes the paper run's trace 10 % smaller than plain
//! encoding; `t_s` and `vehicle`, which repeat, are dictionary encoded. A file is readable once closed
//! (its footer): [`ParquetTraceWriter::close`], or dropping the writer, writes it; what a run
//! keeps through a crash is in `parts.rs`.

use std::io::{self, Write};
use std::sync::Arc;

use arrow_array::{ArrayRef, Float32Array, Float64Array, RecordBatch, UInt8Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::errors::ParquetError;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::format::KeyValue;
use parquet::schema::types::ColumnPath;

use super::columns::{self, Storage, TraceColumns, COLUMNS, KEY_COLUMNS, VALUES};
use super::{TraceRow, TraceSink};

/// Rows of one row group: about 1.4 s of a 254-vehicle flight at 100 Hz, 22 s of the paper's
/// three vehicles at 1 kHz; what the writer holds in memory is one group, compressed.
pub const ROW_GROUP_ROWS: usize = 1 << 15;

/// Rows gathered before they are handed to the Arrow writer.
const BATCH_ROWS: usize = 4096;

/// zstd level: zstd's own default (1 % larger at level 1, 1 % smaller at level 9).
const ZSTD_LEVEL: i32 = 3;

/// What the file says about its run (Parquet key-value metadata, keys `formation.*`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TraceMetadata {
    /// The run's id, also in its `summary.json` (`report` checks that they match).
    pub run_id: String,
    /// Mission name.
    pub mission: String,
    /// What wrote it: `simulate` or `fly`.
    pub source: String,
    /// Guidance law of the run, e.g. `gsmc` or `pd-only`.
    pub guidance: String,
    /// Decimated trace rate, Hz (`None`: every step).
    pub trace_rate_hz: Option<f64>,
}

/// Key of the run id in the file's metadata.
pub const RUN_ID_KEY: &str = "formation.run_id";

impl TraceMetadata {
    fn key_values(&self) -> Vec<KeyValue> {
        let mut pairs = vec![
            ("formation.schema", "formation-trace/1".to_owned()),
            ("formation.version", env!("CARGO_PKG_VERSION").to_owned()),
            (RUN_ID_KEY, self.run_id.clone()),
            ("formation.mission", self.mission.clone()),
            ("formation.source", self.source.clone()),
            ("formation.guidance", self.guidance.clone()),
        ];
        if let Some(rate_hz) = self.trace_rate_hz {
            pairs.push(("formation.trace_rate_hz", rate_hz.to_string()));
        }
        pairs.into_iter().map(|(key, value)| KeyValue::new(key.to_owned(), value)).collect()
    }
}

/// One value column's rows not yet handed to the Arrow writer.
enum Buffer {
    F64(Vec<f64>),
    F32(Vec<f32>),
}

/// Writes trace rows as Parquet to any writer (a `File` in practice).
pub struct ParquetTraceWriter<W: Write + Send> {
    /// `None` once closed.
    writer: Option<ArrowWriter<W>>,
    schema: SchemaRef,
    /// Index in the values of [`columns::values`] of each value column written.
    value_columns: Vec<usize>,
    t_s: Vec<f64>,
    vehicle: Vec<u8>,
    buffers: Vec<Buffer>,
    rows: u64,
}

impl<W: Write + Send> ParquetTraceWriter<W> {
    /// Starts a file (its magic bytes) with the optional columns of `optional`.
    pub fn new(out: W, metadata: &TraceMetadata, optional: TraceColumns) -> io::Result<Self> {
        Self::with_row_groups(out, metadata, optional, ROW_GROUP_ROWS)
    }

    /// [`Self::new`] with `row_group_rows` rows per row group.
    pub(crate) fn with_row_groups(
        out: W,
        metadata: &TraceMetadata,
        optional: TraceColumns,
        row_group_rows: usize,
    ) -> io::Result<Self> {
        let written: Vec<usize> = (0..COLUMNS.len()).filter(|&i| optional.has(&COLUMNS[i])).collect();
        let schema = Arc::new(Schema::new(
            written
                .iter()
                .map(|&i| {
                    let data_type = match COLUMNS[i].storage {
                        Storage::F64 => DataType::Float64,
                        Storage::F32 => DataType::Float32,
                        Storage::U8 => DataType::UInt8,
                    };
                    Field::new(COLUMNS[i].name, data_type, false)
                })
                .collect::<Vec<_>>(),
        ));
        let properties = properties(&written, metadata, row_group_rows)?;
        let writer = ArrowWriter::try_new(out, schema.clone(), Some(properties)).map_err(io_error)?;
        let value_columns: Vec<usize> =
            written.iter().filter(|&&i| i >= KEY_COLUMNS).map(|i| i - KEY_COLUMNS).collect();
        let buffers = value_columns
            .iter()
            .map(|&v| match COLUMNS[v + KEY_COLUMNS].storage {
                Storage::F32 => Buffer::F32(Vec::with_capacity(BATCH_ROWS)),
                _ => Buffer::F64(Vec::with_capacity(BATCH_ROWS)),
            })
            .collect();
        Ok(Self {
            writer: Some(writer),
            schema,
            value_columns,
            t_s: Vec::with_capacity(BATCH_ROWS),
            vehicle: Vec::with_capacity(BATCH_ROWS),
            buffers,
            rows: 0,
        })
    }

    /// Appends one row; unknown wrench, sliding or true values are NaN.
    pub(crate) fn write(&mut self, row: &TraceRow<'_>) -> io::Result<()> {
        self.write_values(row.t_s, row.vehicle, &columns::values(row))
    }

    /// Appends one row given as the values of [`columns::values`].
    pub(super) fn write_values(&mut self, t_s: f64, vehicle: u8, values: &[f64; VALUES]) -> io::Result<()> {
        if self.writer.is_none() {
            return Err(io::Error::other("the Parquet trace is already closed"));
        }
        self.t_s.push(t_s);
        self.vehicle.push(vehicle);
        for (buffer, &v) in self.buffers.iter_mut().zip(&self.value_columns) {
            match buffer {
                Buffer::F64(column) => column.push(values[v]),
                // Rounds to nearest; NaN and infinities stay what they are.
                Buffer::F32(column) => column.push(values[v] as f32),
            }
        }
        self.rows += 1;
        if self.t_s.len() >= BATCH_ROWS {
            self.write_batch()?;
        }
        Ok(())
    }

    /// Rows written so far.
    pub(crate) fn rows(&self) -> u64 {
        self.rows
    }

    /// Bytes held in memory: the open row group (encoded) and the rows not yet handed over.
    pub fn memory_bytes(&self) -> usize {
        let buffered = self.t_s.len() * (9 + 8 * self.buffers.len());
        buffered + self.writer.as_ref().map_or(0, ArrowWriter::memory_size)
    }

    /// Writes the buffered rows and the footer; the file is then complete. Later writes fail.
    pub(crate) fn close(&mut self) -> io::Result<()> {
        self.finish().map(drop)
    }

    /// Ends the writer without its footer or its buffered rows: a file about to be removed.
    /// Later writes fail.
    pub(crate) fn discard(&mut self) {
        self.writer = None;
        self.t_s.clear();
        self.vehicle.clear();
        for buffer in &mut self.buffers {
            match buffer {
                Buffer::F64(column) => column.clear(),
                Buffer::F32(column) => column.clear(),
            }
        }
    }

    /// Closes the file and returns the writer it went to.
    pub(crate) fn into_inner(mut self) -> io::Result<W> {
        self.finish()?.ok_or_else(|| io::Error::other("the Parquet trace is already closed"))
    }

    fn finish(&mut self) -> io::Result<Option<W>> {
        if self.writer.is_none() {
            return Ok(None);
        }
        let batched = self.write_batch();
        // Taken even when the last batch failed: the footer then describes the row groups
        // already written, and a second close does not try again.
        let writer = self.writer.take().map(|w| w.into_inner().map_err(io_error)).transpose();
        batched?;
        writer
    }

    /// Hands the buffered rows to the Arrow writer as one record batch.
    fn write_batch(&mut self) -> io::Result<()> {
        if self.t_s.is_empty() {
            return Ok(());
        }
        let Some(writer) = self.writer.as_mut() else {
            return Ok(());
        };
        let mut arrays: Vec<ArrayRef> = Vec::with_capacity(self.buffers.len() + KEY_COLUMNS);
        arrays.push(Arc::new(Float64Array::from(std::mem::replace(&mut self.t_s, Vec::with_capacity(BATCH_ROWS)))));
        arrays.push(Arc::new(UInt8Array::from(std::mem::replace(&mut self.vehicle, Vec::with_capacity(BATCH_ROWS)))));
        for buffer in &mut self.buffers {
            arrays.push(match buffer {
                Buffer::F64(column) => {
                    Arc::new(Float64Array::from(std::mem::replace(column, Vec::with_capacity(BATCH_ROWS))))
                }
                Buffer::F32(column) => {
                    Arc::new(Float32Array::from(std::mem::replace(column, Vec::with_capacity(BATCH_ROWS))))
                }
            });
        }
        let batch = RecordBatch::try_new(self.schema.clone(), arrays).map_err(io::Error::other)?;
        writer.write(&batch).map_err(io_error)
    }
}

impl<W: Write + Send> TraceSink for ParquetTraceWriter<W> {
    fn write(&mut self, row: &TraceRow<'_>) -> io::Result<()> {
        ParquetTraceWriter::write(self, row)
    }

    /// Nothing to do: a row group goes to the file when full, and the file is readable only
    /// once closed.
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }

    fn close(&mut self) -> io::Result<()> {
        ParquetTraceWriter::close(self)
    }

    fn rows(&self) -> u64 {
        self.rows
    }
}

/// Closes the file on every path that drops the writer unclosed (an error returned early, a
/// panic unwinding), so what was written stays readable; a failure here has nowhere to go.
impl<W: Write + Send> Drop for ParquetTraceWriter<W> {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

/// zstd, byte-stream-split floats, dictionaries only for the repeating key columns, column
/// statistics (min/max per row group, for readers that skip groups), the run's metadata.
fn properties(written: &[usize], metadata: &TraceMetadata, row_group_rows: usize) -> io::Result<WriterProperties> {
    let level = ZstdLevel::try_new(ZSTD_LEVEL).map_err(io_error)?;
    let mut builder = WriterProperties::builder()
        .set_compression(Compression::ZSTD(level))
        .set_max_row_group_size(row_group_rows.max(1))
        .set_dictionary_enabled(false)
        .set_statistics_enabled(EnabledStatistics::Chunk)
        .set_key_value_metadata(Some(metadata.key_values()));
    for &i in written {
        let path = ColumnPath::from(COLUMNS[i].name);
        builder = match COLUMNS[i].storage {
            Storage::U8 => builder.set_column_dictionary_enabled(path, true),
            _ if i < KEY_COLUMNS => builder.set_column_dictionary_enabled(path, true),
            _ => builder.set_column_encoding(path, Encoding::BYTE_STREAM_SPLIT),
        };
    }
    Ok(builder.build())
}

/// A Parquet error as an I/O error: the operating system's own error when that is what it
/// wraps (a full disk reads "No space left on device (os error 28)"), once.
fn io_error(error: ParquetError) -> io::Error {
    match error {
        ParquetError::External(inner) => match inner.downcast::<io::Error>() {
            Ok(io) => *io,
            Err(other) => io::Error::other(other),
        },
        other => io::Error::other(other),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::guidance::Command;
    use crate::record::testing::{still_reference, FullAfter};
    use crate::shaper::Reference;
    use arrow_array::cast::AsArray;
    use arrow_array::types::{Float32Type, Float64Type, UInt8Type};
    use bytes::Bytes;
    use formation_physics::plant::{RigidBodyState, Wrench};
    use nalgebra::{UnitQuaternion, Vector3, Vector6};
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

    /// Rows of vehicles 1 and 2 at 1 kHz, vehicle 2 at x = 100 m + a micrometre fraction.
    fn write_rows(writer: &mut impl TraceSink, steps: u32, wrench: bool) {
        let reference = Reference {
            position_m: Vector3::new(1.0, 2.0, 3.0),
            velocity_mps: Vector3::zeros(),
            acceleration_mps2: Vector3::zeros(),
            attitude: UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
            angular_velocity_radps: Vector3::zeros(),
            angular_acceleration_radps2: Vector3::zeros(),
        };
        let command = Command {
            position_m: Vector3::new(4.0, 5.0, 6.0),
            attitude_mrp: Vector3::new(20.0, -1.5, 0.25),
            sliding: Vector6::new(0.1, 0.2, 0.3, 0.4, 0.5, 0.6),
        };
        let applied = Wrench { force_n: Vector3::new(0.0, 0.0, 14.7), torque_nm: Vector3::new(0.01, 0.0, -0.02) };
        for k in 0..steps {
            for vehicle in [1u8, 2] {
                let x_m = f64::from(vehicle - 1) * 100.0 + 1.234_567e-6 * f64::from(k);
                let mut state = RigidBodyState::at_rest(Vector3::new(x_m, -0.5, 10.0), reference.attitude);
                state.velocity_mps = Vector3::new(0.123_456_789, -3.0, 0.5);
                let row = TraceRow {
                    network: None,
                    t_s: f64::from(k) * 0.001,
                    vehicle,
                    state: &state,
                    reference: &reference,
                    command: &command,
                    wrench: wrench.then_some(&applied),
                    sliding: Some(&command.sliding),
                    true_position: None,
                    clock: None,
                };
                writer.write(&row).expect("row written");
            }
        }
    }

    fn metadata() -> TraceMetadata {
        TraceMetadata {
            run_id: "abc-1".to_owned(),
            mission: "paper".to_owned(),
            source: "simulate".to_owned(),
            guidance: "gsmc".to_owned(),
            trace_rate_hz: None,
        }
    }

    #[test]
    fn rows_read_back_typed_with_their_metadata_over_several_row_groups() {
        let mut writer = ParquetTraceWriter::with_row_groups(
            Vec::new(),
            &metadata(),
            TraceColumns { wrench: true, truth: false, clock: false, network: false },
            1000,
        )
        .expect("writer");
        write_rows(&mut writer, 5000, true);
        assert_eq!(writer.rows(), 10_000);
        let bytes = Bytes::from(writer.into_inner().expect("closed"));
        let builder = ParquetRecordBatchReaderBuilder::try_new(bytes).expect("a Parquet file");
        let file = builder.metadata().file_metadata();
        assert_eq!(file.num_rows(), 10_000);
        assert_eq!(builder.metadata().num_row_groups(), 10);
        let value = |key: &str| {
            file.key_value_metadata().and_then(|kv| kv.iter().find(|p| p.key == key)).and_then(|p| p.value.clone())
        };
        assert_eq!(value(RUN_ID_KEY).as_deref(), Some("abc-1"));
        assert_eq!(value("formation.guidance").as_deref(), Some("gsmc"));
        let schema = builder.schema().clone();
        assert_eq!(schema.fields().len(), 40);
        assert_eq!(schema.field_with_name("x_m").expect("x_m").data_type(), &DataType::Float64);
        assert_eq!(schema.field_with_name("qw").expect("qw").data_type(), &DataType::Float32);
        assert_eq!(schema.field_with_name("vehicle").expect("vehicle").data_type(), &DataType::UInt8);
        let batch = builder.with_batch_size(20_000).build().expect("reader").next().expect("a batch").expect("ok");
        let x = batch.column_by_name("x_m").expect("x_m").as_primitive::<Float64Type>();
        // Row 9999: vehicle 2 at step 4999, f64 exactly.
        assert_eq!(x.value(9999), 100.0 + 1.234_567e-6 * 4999.0);
        let vehicle = batch.column_by_name("vehicle").expect("vehicle").as_primitive::<UInt8Type>();
        assert_eq!((vehicle.value(0), vehicle.value(1)), (1, 2));
        let vx = batch.column_by_name("vx_mps").expect("vx").as_primitive::<Float32Type>();
        assert!((f64::from(vx.value(3)) - 0.123_456_789).abs() < 1e-8);
        let p1 = batch.column_by_name("cmd_p1").expect("cmd_p1").as_primitive::<Float32Type>();
        assert_eq!(p1.value(0), 20.0);
        let fz = batch.column_by_name("force_z_n").expect("force_z_n").as_primitive::<Float32Type>();
        assert!((f64::from(fz.value(0)) - 14.7).abs() < 1e-6);
    }

    #[test]
    fn a_flight_trace_has_no_wrench_columns() {
        let mut writer = ParquetTraceWriter::new(Vec::new(), &metadata(), TraceColumns::default()).expect("writer");
        write_rows(&mut writer, 10, false);
        let bytes = Bytes::from(writer.into_inner().expect("closed"));
        let builder = ParquetRecordBatchReaderBuilder::try_new(bytes).expect("a Parquet file");
        let names: Vec<String> = builder.schema().fields().iter().map(|f| f.name().clone()).collect();
        assert_eq!(names.len(), 34);
        assert!(!names.iter().any(|n| n.starts_with("force") || n.starts_with("torque")), "{names:?}");
        assert_eq!(names.last().map(String::as_str), Some("s6"));
    }

    #[test]
    fn a_full_disk_is_the_operating_systems_error_once() {
        let mut writer = ParquetTraceWriter::with_row_groups(
            FullAfter { budget: 20_000 },
            &metadata(),
            TraceColumns { wrench: true, truth: false, clock: false, network: false },
            1000,
        )
        .expect("writer");
        let mut failure = None;
        for _ in 0..100_000 {
            if let Err(error) = write_one(&mut writer) {
                failure = Some(error);
                break;
            }
        }
        let error = failure.expect("the sink fills up");
        assert_eq!(error.raw_os_error(), Some(28), "{error}");
        assert_eq!(error.to_string().matches("os error 28").count(), 1, "{error}");
        assert!(std::error::Error::source(&error).is_none(), "{error:?}");
        // Closing tries once more and fails; a second close and the drop do nothing more.
        let closing = writer.close().expect_err("cannot close on a full disk");
        eprintln!("closing after the failure: {closing}");
        writer.close().expect("a closed writer closes again without error");
    }

    fn write_one(writer: &mut ParquetTraceWriter<FullAfter>) -> io::Result<()> {
        let state = RigidBodyState::at_rest(Vector3::new(1.0, 2.0, 3.0), UnitQuaternion::identity());
        let reference = still_reference(state.position_m);
        let command =
            Command { position_m: state.position_m, attitude_mrp: Vector3::zeros(), sliding: Vector6::zeros() };
        let t_s = writer.rows() as f64 * 1e-3;
        writer.write(&TraceRow {
            network: None,
            t_s,
            vehicle: 1,
            state: &state,
            reference: &reference,
            command: &command,
            wrench: None,
            sliding: None,
            true_position: None,
            clock: None,
        })
    }

    #[test]
    fn dropping_an_unclosed_writer_leaves_a_readable_file() {
        let path = std::env::temp_dir().join(format!("formation-parquet-drop-{}.parquet", std::process::id()));
        {
            let file = std::fs::File::create(&path).expect("file");
            let mut writer = ParquetTraceWriter::new(
                file,
                &metadata(),
                TraceColumns { wrench: true, truth: false, clock: false, network: false },
            )
            .expect("writer");
            write_rows(&mut writer, 300, true);
            // Dropped here without close, as an early return with `?` would.
        }
        let file = std::fs::File::open(&path).expect("file");
        let builder = ParquetRecordBatchReaderBuilder::try_new(file).expect("readable after drop");
        assert_eq!(builder.metadata().file_metadata().num_rows(), 600);
        let _ = std::fs::remove_file(&path);
    }
}
