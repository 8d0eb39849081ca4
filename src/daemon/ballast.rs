//! Disk space held back for the end of a recording: a file of [`BALLAST_BYTES`] in the run
//! directory, written before the flight and deleted at the first "no space left on device"
//! any of the flight's writers meets, so that the Parquet trace's footer, `summary.json` and
//! `outcome.json` can still be written on a file system the flight filled. Deleted at the end
//! of every flight that was not killed.

use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// The reserve, bytes: a Parquet row group's buffers (a few MB at 1 kHz), the footer, the
/// summary and the outcome, with room to spare.
pub(crate) const BALLAST_BYTES: u64 = 4 << 20;

/// Its name in the run directory.
pub(crate) const BALLAST_FILE: &str = ".ballast";

/// ENOSPC on Linux: only this error is helped by freeing space (EFBIG, a file-size limit, is
/// not).
const NO_SPACE: i32 = 28;

/// The reserve file; cheap to clone, released once by whichever writer fails first.
#[derive(Debug, Clone)]
pub(crate) struct Ballast {
    inner: Arc<Inner>,
}

#[derive(Debug)]
struct Inner {
    path: PathBuf,
    released: AtomicBool,
}

impl Drop for Inner {
    fn drop(&mut self) {
        if !self.released.swap(true, Ordering::SeqCst) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

impl Ballast {
    /// Writes the reserve into `dir` (real blocks, not a sparse file: only blocks in use can
    /// be given back). A partial file is removed.
    pub(crate) fn create(dir: &Path) -> io::Result<Ballast> {
        let path = dir.join(BALLAST_FILE);
        let written = write_zeros(&path, BALLAST_BYTES);
        if let Err(error) = written {
            let _ = std::fs::remove_file(&path);
            return Err(error);
        }
        Ok(Ballast { inner: Arc::new(Inner { path, released: AtomicBool::new(false) }) })
    }

    /// Releases the reserve if `error` is "no space left on device"; true when it was this
    /// call that released it.
    pub(crate) fn release_on(&self, error: &io::Error) -> bool {
        error.raw_os_error() == Some(NO_SPACE) && self.release()
    }

    /// Deletes the reserve (once); true when this call did.
    pub(crate) fn release(&self) -> bool {
        if self.inner.released.swap(true, Ordering::SeqCst) {
            return false;
        }
        match std::fs::remove_file(&self.inner.path) {
            Ok(()) => tracing::warn!(
                "the file system is full: released the {BALLAST_BYTES}-byte reserve {} to finish the recording",
                self.inner.path.display()
            ),
            Err(e) => tracing::error!(
                "the file system is full and the reserve {} cannot be deleted: {e}",
                self.inner.path.display()
            ),
        }
        true
    }
}

fn write_zeros(path: &Path, bytes: u64) -> io::Result<()> {
    let mut file = std::fs::File::create(path)?;
    let block = vec![0u8; 1 << 16];
    let mut left = bytes;
    while left > 0 {
        let n = left.min(block.len() as u64) as usize;
        file.write_all(&block[..n])?;
        left -= n as u64;
    }
    file.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn released_once_on_a_full_disk_only_and_removed_at_the_end() {
        let dir = std::env::temp_dir().join(format!("formation-ballast-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ballast = Ballast::create(&dir).unwrap();
        let path = dir.join(BALLAST_FILE);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), BALLAST_BYTES);
        let too_big = io::Error::from_raw_os_error(27);
        assert!(!ballast.release_on(&too_big), "EFBIG frees nothing");
        assert!(path.exists());
        let full = io::Error::from_raw_os_error(NO_SPACE);
        assert!(ballast.clone().release_on(&full));
        assert!(!path.exists());
        assert!(!ballast.release_on(&full), "once");
        let again = Ballast::create(&dir).unwrap();
        drop(again);
        assert!(!path.exists(), "removed when the flight ends");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_ballast_that_cannot_be_written_leaves_nothing() {
        assert!(Ballast::create(Path::new("/proc")).is_err());
    }
}
