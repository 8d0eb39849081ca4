//! The output directory of `simulate`, `fly` and `study`: an `--out` that holds an earlier
//! run is refused unless `--force` (which removes that run's files first), and a default one,
//! `runs/<mission>-<what>-<UTC yyyymmdd-hhmmss>`, takes a suffix `-2`, `-3`... when the name is
//! taken, created with `create_dir` so that two processes started in the same second never
//! share one.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use formation::record::TRACE_FILES;
use formation::utc::UtcTime;

/// What marks a directory as holding a run: the files (and the study's `flights/`
/// directory) `simulate`, `fly`, `study` and `report` write.
const RUN_FILES: [&str; 8] =
    ["summary.json", "outcome.json", "links.json", "flight.tlog", "study.csv", "study.md", "report.md", "flights"];

/// Suffixes tried after the bare default name before giving up: far more runs of one mission
/// in one second than a machine starts.
const MAX_SUFFIX: u32 = 1000;

/// The directory a command writes into.
pub struct OutDir {
    /// Where it is.
    pub path: PathBuf,
    /// Whether this command created it (so may remove it again if it recorded nothing).
    pub created: bool,
}

/// The output directory: `out` if given (refused when it holds a run, unless `force`), else a
/// new default one for `mission` and `what` (`simulate`, `fly`, `study`).
pub fn prepare(out: Option<&Path>, mission: &str, what: &str, force: bool) -> Result<OutDir> {
    match out {
        Some(out) => prepare_given(out, force),
        None => Ok(OutDir { path: create_unique(&default_run_dir(mission, what))?, created: true }),
    }
}

/// A given `--out`: refused when it holds a run unless `force`, which removes the run's files
/// first, so that a new run's files never sit beside an old run's.
fn prepare_given(out: &Path, force: bool) -> Result<OutDir> {
    let mut run_files: Vec<PathBuf> =
        TRACE_FILES.iter().chain(&RUN_FILES).map(|name| out.join(name)).filter(|p| p.exists()).collect();
    // The tlog's later files (`flight.1.tlog`...), which a larger flight wrote.
    run_files.extend(formation::tlog::later_parts(&out.join("flight.tlog")));
    if !run_files.is_empty() {
        let names: Vec<String> =
            run_files.iter().filter_map(|p| p.file_name()).map(|n| n.to_string_lossy().into_owned()).collect();
        if !force {
            bail!(
                "--out {} already holds a run ({}); choose another directory, or add --force to replace it",
                out.display(),
                names.join(", ")
            );
        }
        for path in &run_files {
            let removed = if path.is_dir() { std::fs::remove_dir_all(path) } else { std::fs::remove_file(path) };
            removed.with_context(|| format!("removing {}", path.display()))?;
        }
    }
    let created = !out.exists();
    std::fs::create_dir_all(out).with_context(|| format!("creating output directory {}", out.display()))?;
    Ok(OutDir { path: out.to_owned(), created })
}

/// Creates `base`, or `base-2`, `base-3`... if taken, each with one `create_dir` (which fails
/// when the directory exists, so two processes cannot both take a name); returns the one made.
pub fn create_unique(base: &Path) -> Result<PathBuf> {
    if let Some(parent) = base.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating output directory {}", parent.display()))?;
    }
    for n in 1..=MAX_SUFFIX {
        let path = if n == 1 { base.to_owned() } else { PathBuf::from(format!("{}-{n}", base.display())) };
        match std::fs::create_dir(&path) {
            Ok(()) => return Ok(path),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("creating output directory {}", path.display())),
        }
    }
    bail!("{} and its suffixes -2 to -{MAX_SUFFIX} are all taken; give --out", base.display())
}

/// `runs/<name>-<what>-<UTC yyyymmdd-hhmmss>`.
fn default_run_dir(mission: &str, what: &str) -> PathBuf {
    PathBuf::from("runs").join(format!("{mission}-{what}-{}", UtcTime::now().compact()))
}

/// Removes `dir` if this command created it and left it empty (a run refused or failed before
/// it wrote anything); a directory with files in it is kept.
pub fn remove_if_empty(dir: &OutDir) {
    if dir.created {
        let _ = std::fs::remove_dir(&dir.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("formation-out-dir-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn a_taken_default_name_gets_the_next_suffix_and_racing_threads_each_get_their_own() {
        let dir = scratch("unique");
        let base = dir.join("runs").join("short-simulate-20261222-001048");
        assert_eq!(create_unique(&base).unwrap(), base);
        assert_eq!(create_unique(&base).unwrap(), dir.join("runs").join("short-simulate-20261222-001048-2"));
        let made: Vec<PathBuf> = std::thread::scope(|scope| {
            let threads: Vec<_> = (0..8).map(|_| scope.spawn(|| create_unique(&base).unwrap())).collect();
            threads.into_iter().map(|t| t.join().unwrap()).collect()
        });
        let mut names: Vec<String> =
            made.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), 8, "{names:?}");
        for n in 3..=10 {
            assert!(names.contains(&format!("short-simulate-20261222-001048-{n}")), "{n} not in {names:?}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_given_directory_with_a_run_is_refused_unless_forced_and_forcing_removes_its_files() {
        let dir = scratch("given");
        std::fs::create_dir_all(dir.join("flights").join("cell")).unwrap();
        std::fs::write(dir.join("outcome.json"), "{}").unwrap();
        std::fs::write(dir.join("notes.txt"), "mine").unwrap();
        let refused = prepare_given(&dir, false).err().unwrap().to_string();
        assert!(
            refused.contains("already holds a run (outcome.json, flights)") && refused.contains("--force"),
            "{refused}"
        );
        assert!(dir.join("outcome.json").exists());
        let forced = prepare_given(&dir, true).unwrap();
        assert!(!forced.created && !dir.join("outcome.json").exists() && !dir.join("flights").exists());
        assert_eq!(std::fs::read_to_string(dir.join("notes.txt")).unwrap(), "mine");
        let fresh = prepare_given(&dir.join("new"), false).unwrap();
        assert!(fresh.created && fresh.path.is_dir());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn forcing_removes_every_file_of_a_rotated_tlog() {
        let dir = scratch("tlog-parts");
        std::fs::create_dir_all(&dir).unwrap();
        for name in ["flight.tlog", "flight.1.tlog", "flight.2.tlog"] {
            std::fs::write(dir.join(name), [0u8; 8]).unwrap();
        }
        let refused = prepare_given(&dir, false).err().unwrap().to_string();
        assert!(refused.contains("(flight.tlog, flight.1.tlog, flight.2.tlog)"), "{refused}");
        prepare_given(&dir, true).unwrap();
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0, "every part removed");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
