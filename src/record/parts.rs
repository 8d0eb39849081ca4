//! `trace.parts/`: what a Parquet trace keeps through a crash. `trace.parquet` is readable
//! only once its footer is written, when the run closes it; so while it is written, the same
//! rows also go to a sequence of small complete Parquet files (same schema, same key-value
//! metadata), one closed every [`PART_PERIOD`]. A part is written under a hidden name
//! (`.part-000003.parquet.partial`, which pyarrow's and the report's readers skip), synced to
//! disk with its footer, then renamed `part-000003.parquet`: a reader never sees half a file,
//! and a power loss keeps what a kill keeps. A run that closes its trace removes the parts,
//! so a completed run directory holds `trace.parquet` alone, byte for byte what it was
//! without them.

use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

use super::parquet::{ParquetTraceWriter, TraceMetadata};
use super::TraceRow;

/// The parts' directory in a run directory.
pub const PARTS_DIR: &str = "trace.parts";

/// Wall time between two parts closed: a crash loses at most this much of the trace (and
/// the rows of the step being written). A part costs a footer (about 10 kB with 40 columns)
/// and a fresh zstd context.
pub const PART_PERIOD: Duration = Duration::from_secs(2);

/// The name of part `index`; six digits keep them in order by name for 23 days of parts.
pub fn part_name(index: u32) -> String {
    format!("part-{index:06}.parquet")
}

/// The rolling parts of one trace.
pub struct TraceParts {
    dir: PathBuf,
    metadata: TraceMetadata,
    wrench: bool,
    open: Option<OpenPart>,
    /// Index of the next part opened.
    next: u32,
}

/// The part being written, under its hidden name.
struct OpenPart {
    writer: ParquetTraceWriter<File>,
    hidden: PathBuf,
    name: PathBuf,
}

impl TraceParts {
    /// Creates `run_dir/trace.parts/`, empty (the parts of an earlier run there are removed).
    pub fn create(run_dir: &Path, metadata: &TraceMetadata, wrench: bool) -> io::Result<TraceParts> {
        let dir = run_dir.join(PARTS_DIR);
        remove_dir(&dir)?;
        std::fs::create_dir(&dir)?;
        Ok(TraceParts { dir, metadata: metadata.clone(), wrench, open: None, next: 0 })
    }

    /// Appends one row to the open part, opening one if there is none.
    pub fn write(&mut self, row: &TraceRow<'_>) -> io::Result<()> {
        if self.open.is_none() {
            self.open = Some(self.start()?);
        }
        match &mut self.open {
            Some(part) => part.writer.write(row),
            None => Ok(()),
        }
    }

    fn start(&mut self) -> io::Result<OpenPart> {
        let name = self.dir.join(part_name(self.next));
        let hidden = self.dir.join(format!(".{}.partial", part_name(self.next)));
        let writer = ParquetTraceWriter::new(File::create(&hidden)?, &self.metadata, self.wrench)?;
        self.next += 1;
        Ok(OpenPart { writer, hidden, name })
    }

    /// Closes the open part (its footer, synced), and gives it its visible name; the next
    /// row opens the next part.
    pub fn publish(&mut self) -> io::Result<()> {
        let Some(part) = self.open.take() else {
            return Ok(());
        };
        let file = part.writer.into_inner()?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&part.hidden, &part.name)?;
        // The rename itself is durable once the directory is synced.
        #[cfg(unix)]
        File::open(&self.dir)?.sync_all()?;
        Ok(())
    }

    /// Removes every part, the open one unwritten: `trace.parquet` is complete.
    pub fn remove(&mut self) -> io::Result<()> {
        if let Some(mut part) = self.open.take() {
            part.writer.discard();
        }
        remove_dir(&self.dir)
    }

    /// The parts' directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// Removes `dir` and what it holds; a directory that is not there is no error.
fn remove_dir(dir: &Path) -> io::Result<()> {
    match std::fs::remove_dir_all(dir) {
        Err(error) if error.kind() != io::ErrorKind::NotFound => Err(error),
        _ => Ok(()),
    }
}
