//! Reading `trace.parquet`: only the columns the report draws (a projection), batch by batch,
//! into the same per-vehicle columns as the CSV reader, with the same checks.
//!
//! Float columns may be float32 or float64 and the vehicle any integer type, so a trace
//! rewritten by pandas or polars still reads. A file without its footer (a writer killed
//! before it closed it) is named as such.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use arrow_array::cast::AsArray;
use arrow_array::types::{
    Float32Type, Float64Type, Int16Type, Int32Type, Int64Type, Int8Type, UInt16Type, UInt32Type, UInt64Type, UInt8Type,
};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;

use super::trace::{Trace, TraceBuilder, COLUMNS, SLOTS, SLOT_VEHICLE};
use super::ReportError;
use crate::record::RUN_ID_KEY;

/// Rows decoded at a time.
const BATCH_ROWS: usize = 1 << 16;

/// Reads and checks `path`.
pub(super) fn read(path: &Path) -> Result<Trace, ReportError> {
    let io_error = |source| ReportError::Io { path: path.to_path_buf(), source };
    let mut file = File::open(path).map_err(io_error)?;
    check_footer(path, &mut file)?;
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
    for (name, optional) in COLUMNS {
        match names.iter().position(|n| n == name) {
            Some(leaf) => leaves.push(leaf),
            None if optional => {}
            None => return Err(ReportError::MissingColumn { path: path.to_path_buf(), column: name.to_string() }),
        }
    }
    let mask = ProjectionMask::leaves(file_metadata.schema_descr(), leaves);
    let reader = builder.with_projection(mask).with_batch_size(BATCH_ROWS).build().map_err(parquet_error)?;
    let mut trace = TraceBuilder::default();
    let mut first_row = 0;
    for batch in reader {
        let batch =
            batch.map_err(|error| ReportError::Parquet { path: path.to_path_buf(), message: error.to_string() })?;
        add_batch(path, &mut trace, &batch, first_row)?;
        first_row += batch.num_rows();
    }
    trace.finish(path, run_id)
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
             (killed, or out of disk space), so its rows cannot be read; docs/TRACE.md says what \
             survives a crash"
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
    for (name, _) in COLUMNS {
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
                COLUMNS[SLOT_VEHICLE].0,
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
