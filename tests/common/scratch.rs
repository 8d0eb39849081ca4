//! Scratch directories of the integration tests: removed when the test passes, kept (and
//! named on stderr) when it fails. A paper flight records about 45 MB; left behind on every
//! run they filled CI's disk, yet a failing test's recording is what explains the failure.

#![allow(dead_code)]

use std::ops::Deref;
use std::path::{Path, PathBuf};

/// A directory that a test writes into, removed on drop unless the thread is panicking.
#[derive(Debug)]
pub struct Scratch {
    path: PathBuf,
}

impl Scratch {
    /// `root/name-PID`, emptied of what an earlier run of the same process id left. Not
    /// created: the code under test creates its output directory itself.
    pub fn under(root: &Path, name: &str) -> Scratch {
        let path = root.join(format!("{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        Scratch { path }
    }

    /// A scratch directory under the system temp dir, created.
    pub fn temp(name: &str) -> Scratch {
        let scratch = Scratch::under(&std::env::temp_dir(), &format!("formation-test-{name}"));
        std::fs::create_dir_all(&scratch.path).expect("scratch dir");
        scratch
    }
}

impl Deref for Scratch {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.path
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.path
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("test failed: its outputs are kept in {}", self.path.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}
