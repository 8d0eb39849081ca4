//! Reading `trace.parquet`: only the columns the report draws (a projection), batch by batch,
//! into the same per-vehicle columns as the CSV reader, with the same checks.
//!
//! Float columns may be float32 or float64 and the vehicle any integer type, so a trace
//! rewritten by pandas or polars still reads. A `trace.parquet` without its footer (a writer
//! killed before it closed it) is read from its crash copy, the closed parts in
//! `trace.parts/` beside it (docs/TRACE.md), and said so; with no part closed it is named as
//! unreadable.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{
    Float32Type, Float64Type, Int16Type, Int32Type, Int64Type, Int8Type, UInt16Type, UInt32Type, UInt64Type, UInt8Type,
};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;

use super::trace::{Recovered, Trace, TraceBuilder, COLUMNS, SLOTS, SLOT_VEHICLE};
use super::ReportError;
use crate::record::{PARTS_DIR, RUN_ID_KEY};

/// Rows decoded at a time.
const BATCH_ROWS: usize = 1 << 16;

/// Reads and checks `path`; a `trace.parquet` that is not there or has no footer is read
/// from the closed parts of its crash copy, when there is one.
pub(super) fn read(path: &Path) -> Result<Trace, ReportError> {
    let opened = File::open(path).map_err(|source| ReportError::Io { path: path.to_path_buf(), source });
    let complete = opened.and_then(|mut file| check_footer(path, &mut file).map(|()| file));
    match complete {
        Ok(file) => {
            let mut trace = TraceBuilder::default();
            let run_id = read_file(path, file, &mut trace)?;
            trace.finish(path, run_id)
        }
        Err(error) => match closed_parts(path)? {
            Some(parts) => read_parts(path, &parts),
            None => Err(error),
        },
    }
}

/// The closed parts of the crash copy beside `path` (a `trace.parquet`), in order; `None`
/// when there is no copy or no part of it was closed.
fn closed_parts(path: &Path) -> Result<Option<(PathBuf, Vec<PathBuf>)>, ReportError> {
    if path.file_name().is_none_or(|name| name != "trace.parquet") {
        return Ok(None);
    }
    let dir = path.with_file_name(PARTS_DIR);
    let entries = match std::fs::read_dir(&dir) {
        Ok(entries) => entries,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(ReportError::Io { path: dir, source }),
    };
    let mut parts = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| ReportError::Io { path: dir.clone(), source })?;
        let name = entry.file_name();
        // The part being written when the run stopped is hidden (`.part-….partial`).
        let name = name.to_string_lossy();
        if name.starts_with("part-") && name.ends_with(".parquet") {
            parts.push(entry.path());
        }
    }
    parts.sort();
    Ok((!parts.is_empty()).then_some((dir, parts)))
}

/// Reads the parts of a crash copy as one trace (they must be of one run), and says so.
fn read_parts(path: &Path, (dir, parts): &(PathBuf, Vec<PathBuf>)) -> Result<Trace, ReportError> {
    let mut builder = TraceBuilder::default();
    let mut run_id: Option<Option<String>> = None;
    for part in parts {
        let mut file = File::open(part).map_err(|source| ReportError::Io { path: part.clone(), source })?;
        check_footer(part, &mut file)?;
        let id = read_file(part, file, &mut builder)?;
        match &run_id {
            Some(first) if *first != id => {
                return Err(ReportError::Parquet {
                    path: part.clone(),
                    message: format!(
                        "run id {} differs from {}'s {}: the parts are of two runs",
                        id.as_deref().unwrap_or("(none)"),
                        parts[0].display(),
                        first.as_deref().unwrap_or("(none)")
                    ),
                })
            }
            _ => run_id = Some(id),
        }
    }
    let mut trace = builder.finish(dir, run_id.flatten())?;
    let span = |pick: fn(&[f64]) -> Option<&f64>, fold: fn(f64, f64) -> f64, start: f64| {
        trace.vehicles.iter().filter_map(|v| pick(v.t_s()).copied()).fold(start, fold)
    };
    let span_s = [span(<[f64]>::first, f64::min, f64::INFINITY), span(<[f64]>::last, f64::max, f64::NEG_INFINITY)];
    tracing::warn!(
        "{} has no footer (its writer was killed before it closed it): recovered from a crash, \
         {} rows from {} parts in {}, t = {:.3} s to {:.3} s",
        path.display(),
        trace.rows,
        parts.len(),
        dir.display(),
        span_s[0],
        span_s[1]
    );
    trace.recovered = Some(Recovered { dir: dir.clone(), parts: parts.len(), span_s });
    Ok(trace)
}

/// Reads the rows of one complete Parquet file into `trace`; returns its run id.
fn read_file(path: &Path, file: File, trace: &mut TraceBuilder) -> Result<Option<String>, ReportError> {
    let parquet_error = |error: parquet::errors::ParquetError| ReportError::Parquet {
        path: path.to_path_buf(),
        message: error.to_string(),
    };
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(parquet_error)?;
    let file_metadata = builder.metadata().file_metadata();
    let run_id = file_metadata
        .key_value_metadata()
        .and_then(|pairs| pairs.iter().find(|kv| kv.key == RUN_ID_KEY))
        .and_then(|kv| kv.value.clone());
    let names: Vec<String> = file_metadata.schema_descr().columns().iter().map(|c| c.name().to_owned()).collect();
    let mut leaves = Vec::new();
    for column in COLUMNS {
        match names.iter().position(|n| n == column.name) {
            Some(leaf) => leaves.push(leaf),
            None if column.optional() => {}
            None => {
                return Err(ReportError::MissingColumn { path: path.to_path_buf(), column: column.name.to_string() })
            }
        }
    }
    let mask = ProjectionMask::leaves(file_metadata.schema_descr(), leaves);
    let reader = builder.with_projection(mask).with_batch_size(BATCH_ROWS).build().map_err(parquet_error)?;
    let mut first_row = 0;
    for batch in reader {
        let batch =
            batch.map_err(|error| ReportError::Parquet { path: path.to_path_buf(), message: error.to_string() })?;
        add_batch(path, trace, &batch, first_row)?;
        first_row += batch.num_rows();
    }
    Ok(run_id)
}

/// A Parquet file ends with its footer and the magic `PAR1`; a writer killed before it
/// closed the file left neither.
fn check_footer(path: &Path, file: &mut File) -> Result<(), ReportError> {
    let io_error = |source| ReportError::Io { path: path.to_path_buf(), source };
    let length = file.seek(SeekFrom::End(0)).map_err(io_error)?;
    let mut magic = [0u8; 4];
    if length >= 12 {
        file.seek(SeekFrom::End(-4)).map_err(io_error)?;
        file.read_exact(&mut magic).map_err(io_error)?;
    }
    file.seek(SeekFrom::Start(0)).map_err(io_error)?;
    if &magic == b"PAR1" {
        return Ok(());
    }
    Err(ReportError::Parquet {
        path: path.to_path_buf(),
        message: format!(
            "{length} bytes and no Parquet footer: the writer was stopped before it closed the file \
             (killed, or out of disk space), and no part of its crash copy ({PARTS_DIR}/ beside it) \
             was closed, so its rows cannot be read; docs/TRACE.md says what survives a crash"
        ),
    })
}

/// Adds the rows of one batch; `first_row` is the index in the file of its first row.
fn add_batch(path: &Path, trace: &mut TraceBuilder, batch: &RecordBatch, first_row: usize) -> Result<(), ReportError> {
    let row_error = |row: usize, column: &str, message: String| ReportError::ParquetRow {
        path: path.to_path_buf(),
        row: first_row + row + 1,
        column: column.to_owned(),
        message,
    };
    let mut columns: Vec<Option<Vec<f64>>> = Vec::with_capacity(SLOTS);
    for column in COLUMNS {
        let name = column.name;
        columns.push(match batch.column_by_name(name) {
            Some(array) => Some(
                as_f64(array)
                    .ok_or_else(|| row_error(0, name, format!("type {} is not a number column", array.data_type())))?,
            ),
            None => None,
        });
    }
    let vehicles = columns[SLOT_VEHICLE].take().unwrap_or_default();
    for (row, &vehicle) in vehicles.iter().enumerate() {
        if !(1.0..=255.0).contains(&vehicle) || vehicle.fract() != 0.0 {
            return Err(row_error(
                row,
                COLUMNS[SLOT_VEHICLE].name,
                format!("`{vehicle}` is not a vehicle number (an integer from 1 to 255)"),
            ));
        }
        let values: [f64; SLOTS] =
            std::array::from_fn(|slot| columns[slot].as_ref().map_or(f64::NAN, |column| column[row]));
        trace.push(vehicle as u8, &values).map_err(|(column, message)| row_error(row, column, message))?;
    }
    Ok(())
}

/// A numeric column as f64 (nulls as NaN); `None` for a column of another type.
fn as_f64(array: &ArrayRef) -> Option<Vec<f64>> {
    fn convert<T: arrow_array::ArrowPrimitiveType>(array: &ArrayRef, f: impl Fn(T::Native) -> f64) -> Vec<f64> {
        let values = array.as_primitive::<T>();
        (0..values.len()).map(|i| if values.is_null(i) { f64::NAN } else { f(values.value(i)) }).collect()
    }
    Some(match array.data_type() {
        DataType::Float64 => convert::<Float64Type>(array, |x| x),
        DataType::Float32 => convert::<Float32Type>(array, f64::from),
        DataType::UInt8 => convert::<UInt8Type>(array, f64::from),
        DataType::UInt16 => convert::<UInt16Type>(array, f64::from),
        DataType::UInt32 => convert::<UInt32Type>(array, f64::from),
        DataType::UInt64 => convert::<UInt64Type>(array, |x| x as f64),
        DataType::Int8 => convert::<Int8Type>(array, f64::from),
        DataType::Int16 => convert::<Int16Type>(array, f64::from),
        DataType::Int32 => convert::<Int32Type>(array, f64::from),
        DataType::Int64 => convert::<Int64Type>(array, |x| x as f64),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::record::testing::write_steps;
    use crate::record::{TraceFile, TraceFormat, TraceMetadata, TraceSettings};

    fn killed_run(name: &str, steps: u32) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("formation-report-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch dir");
        let settings =
            TraceSettings { format: TraceFormat::Parquet, rate_hz: None, wrench: false, truth: false, networks: false };
        let metadata = TraceMetadata { run_id: "run-9".to_owned(), ..TraceMetadata::default() };
        let mut trace = TraceFile::create(&dir, &settings, &metadata).expect("trace").checkpoint_every(Duration::ZERO);
        write_steps(&mut trace, steps);
        // Killed: no footer, no drop.
        std::mem::forget(trace);
        if steps > 1 {
            // The parts' thread publishes the last closed part on its own time.
            let last = dir.join(PARTS_DIR).join(crate::record::parts::part_name(steps - 2));
            let deadline = std::time::Instant::now() + Duration::from_secs(10);
            while !last.exists() {
                assert!(std::time::Instant::now() < deadline, "{} never appeared", last.display());
                std::thread::yield_now();
            }
        }
        dir
    }

    #[test]
    fn a_trace_without_its_footer_is_read_from_its_closed_parts() {
        let dir = killed_run("recovered", 6);
        let trace = read(&dir.join("trace.parquet")).expect("recovered");
        // Steps 0..4 are in closed parts; step 5 was in the open one.
        assert_eq!(trace.rows, 10);
        assert_eq!(trace.vehicle_ids(), [1, 2]);
        assert_eq!(trace.run_id.as_deref(), Some("run-9"));
        let recovered = trace.recovered.expect("said to be recovered");
        assert_eq!((recovered.parts, recovered.span_s), (5, [0.0, 0.004]));
        assert_eq!(trace.vehicles[1].position_m(0), [2.0; 5]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_trace_killed_before_its_first_part_closed_is_named_unreadable() {
        let dir = killed_run("unrecovered", 1);
        let error = read(&dir.join("trace.parquet")).expect_err("nothing closed");
        let message = error.to_string();
        assert!(message.contains("no Parquet footer") && message.contains("trace.parts"), "{message}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
