//! Recording under faults: the daemon process flown (lockstep, `config/short.toml`) under a
//! file-size limit (`ulimit -f`, with SIGXFSZ ignored, so a write beyond it fails with EFBIG as
//! a full disk fails with ENOSPC) that the trace reaches mid-flight. The flight goes on to its
//! end, exits 6 (completed, recording incomplete), and leaves `summary.json` and `outcome.json`
//! whole and a CSV trace of whole rows up to the fault. And on a real full disk (a tmpfs,
//! where the test may mount one) the released reserve lets the Parquet trace close whole.

use std::path::Path;
use std::process::Command;

use crate::common::{self, scratch};

const BIN: &str = env!("CARGO_BIN_EXE_formation");

/// The file-size limit, KiB: the CSV trace (about 2 MB a second of this mission) reaches it
/// about 3 s into the 4.5 s it records; the 4 MiB reserve fits under it.
const LIMIT_KIB: u64 = 6144;

/// Flies the short mission in lockstep into `out` with every file limited to `limit_kib`;
/// returns the exit status and the standard error.
fn fly_limited(out: &Path, trace_format: &str, limit_kib: u64) -> (Option<i32>, String) {
    let mission = concat!(env!("CARGO_MANIFEST_DIR"), "/config/short.toml");
    let script = format!("trap '' XFSZ; ulimit -f {limit_kib}; exec \"$0\" \"$@\"");
    let output = Command::new("bash")
        .args(["-c", &script, BIN, "fly", mission, "--sitl", "--lockstep", "--no-report", "--cpu-latency", "off"])
        .args(["--trace-format", trace_format, "--out"])
        .arg(out)
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    (output.status.code(), String::from_utf8_lossy(&output.stderr).into_owned())
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}: {text}", path.display()))
}

/// `summary.json` and `outcome.json` are whole, and say the mission completed with an
/// incomplete recording; returns the recording's problems.
fn assert_completed_records(out: &Path) -> Vec<String> {
    let summary = json(&out.join("summary.json"));
    assert!(summary["shape_error_max_m"].as_f64().is_some_and(|m| m < 0.01), "{summary}");
    let outcome = json(&out.join("outcome.json"));
    assert_eq!(outcome["outcome"], "completed", "{outcome}");
    assert_eq!((outcome["exit_status"].as_u64(), outcome["recording_complete"].as_bool()), (Some(6), Some(false)));
    let problems: Vec<String> = serde_json::from_value(outcome["recording_problems"].clone()).unwrap();
    assert!(problems.iter().any(|p| p.contains("the trace stopped") && p.contains("File too large")), "{problems:?}");
    assert!(!out.join(".ballast").exists(), "the reserve is removed at the end");
    problems
}

#[test]
fn a_file_size_limit_mid_flight_leaves_whole_records_and_exit_6() {
    let _alone = common::alone();
    let out = scratch::Scratch::under(Path::new(env!("CARGO_TARGET_TMPDIR")), "fly-limit-csv");
    let (code, stderr) = fly_limited(&out, "csv", LIMIT_KIB);
    assert_eq!(code, Some(6), "{stderr}");
    assert!(stderr.contains("recording is incomplete"), "{stderr}");
    let problems = assert_completed_records(&out);
    eprintln!("{problems:?}");
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    assert!(trace.len() as u64 <= LIMIT_KIB * 1024 && trace.ends_with('\n'), "{} bytes", trace.len());
    let mut lines = trace.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("t_s,vehicle,"), "{header}");
    let columns = header.split(',').count();
    let rows: Vec<&str> = lines.collect();
    for row in &rows {
        assert_eq!(row.split(',').count(), columns, "an incomplete row: {row}");
    }
    // Cut mid-flight: well into the mission, before its 4 s and the 0.5 s hold were recorded.
    let last_t_s: f64 = rows.last().unwrap().split(',').next().unwrap().parse().unwrap();
    assert!(rows.len() > 3000 && last_t_s < 4.0, "{} rows, the last at t = {last_t_s} s", rows.len());
    let said = format!("the trace stopped after {} rows", rows.len());
    assert!(problems.iter().any(|p| p.starts_with(&said)), "{said}: {problems:?}");
    eprintln!("trace.csv: {} whole rows up to t = {last_t_s:.3} s", rows.len());
}

#[test]
fn a_parquet_trace_cut_by_the_limit_is_reported_and_the_flight_completes() {
    let _alone = common::alone();
    let out = scratch::Scratch::under(Path::new(env!("CARGO_TARGET_TMPDIR")), "fly-limit-parquet");
    // Parquet is 7 times smaller than CSV: 512 KiB cuts it at its second row group (and
    // leaves no room for the reserve, whose absence is only warned about).
    let (code, stderr) = fly_limited(&out, "parquet", 512);
    assert_eq!(code, Some(6), "{stderr}");
    let problems = assert_completed_records(&out);
    // Beyond the limit there is no room for the footer either: said so, not hidden.
    let trace = problems.iter().find(|p| p.contains("the trace stopped")).unwrap();
    assert!(trace.contains("could not be closed") && trace.contains("no footer"), "{trace}");
    eprintln!("{problems:?}");
}

/// The free-space check's estimate against what a flight really writes: never less, and not
/// more than twice as much (the lifecycle's length is a margin in lockstep, where it is short);
/// the tlog decimated (the default) with one format, full with the other.
#[test]
fn the_recording_estimate_covers_what_a_flight_writes() {
    use formation::daemon::preflight::estimate_recording;
    use formation::record::TraceFormat;
    use formation::tlog::TlogPolicy;
    let _alone = common::alone();
    let mission = common::mission("short.toml");
    for (format, tlog) in [(TraceFormat::Csv, TlogPolicy::Decimated), (TraceFormat::Parquet, TlogPolicy::Full)] {
        let sitl =
            formation::sitl_world::SitlOptions { lockstep: true, ..formation::sitl_world::SitlOptions::ephemeral() };
        let options = |o: &mut formation::daemon::FlyOptions| {
            o.trace_format = format;
            o.tlog.policy = tlog;
        };
        let flown = common::fly(&mission, sitl, options, |_| {}, "fly-estimate");
        assert_eq!(flown.report.exit_code(), 0, "{}", flown.report.outcome);
        let size = |name: &str| std::fs::metadata(flown.report.out_dir.join(name)).unwrap().len();
        let (trace, tlog_bytes) = (size(format.file_name()), size("flight.tlog"));
        let estimate = estimate_recording(&mission, mission.guidance.rate_hz, None, format, tlog, 0);
        eprintln!(
            "{format}: trace {trace} B (estimate {}), {tlog} tlog {tlog_bytes} B (estimate {})",
            estimate.trace_bytes, estimate.tlog_bytes
        );
        assert!(trace <= estimate.trace_bytes && estimate.trace_bytes <= 2 * trace, "{format} trace {trace} B");
        assert!(
            tlog_bytes <= estimate.tlog_bytes
                // Decimated, the tlog's stamps are wall time, faster in lockstep than the
                // mission the estimate counts: only full is as large as its estimate here.
                && (tlog == TlogPolicy::Decimated || estimate.tlog_bytes <= 2 * tlog_bytes),
            "{tlog} tlog {tlog_bytes} B"
        );
    }
}

/// A tmpfs of `size_mib` mounted on a fresh directory, unmounted when dropped (`None` where
/// mounting is not allowed: the test then says it was skipped).
struct SmallFileSystem(std::path::PathBuf);

impl SmallFileSystem {
    fn mount(name: &str, size_mib: u64) -> Option<SmallFileSystem> {
        let dir = std::env::temp_dir().join(format!("formation-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok()?;
        let size = format!("size={size_mib}m");
        let mounted = Command::new("mount").args(["-t", "tmpfs", "-o", &size, "tmpfs"]).arg(&dir).output().ok()?;
        if !mounted.status.success() {
            eprintln!("skipped: cannot mount a tmpfs ({})", String::from_utf8_lossy(&mounted.stderr).trim());
            let _ = std::fs::remove_dir(&dir);
            return None;
        }
        Some(SmallFileSystem(dir))
    }
}

impl Drop for SmallFileSystem {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

/// `formation fly config/short.toml --sitl --lockstep` into `out`.
fn short_lockstep_flight(out: &Path) -> Command {
    let mission = concat!(env!("CARGO_MANIFEST_DIR"), "/config/short.toml");
    let mut command = Command::new(BIN);
    command.args(["fly", mission, "--sitl", "--lockstep", "--no-report", "--cpu-latency", "off", "--out"]);
    command.arg(out).env("NO_COLOR", "1");
    command
}

/// Writes zeros into `path` until the file system is full.
fn fill(path: &Path) {
    use std::io::Write;
    let mut file = std::fs::File::create(path).unwrap();
    let block = vec![0u8; 1 << 20];
    while file.write_all(&block).is_ok() {}
}

/// A real full disk mid-flight (a tmpfs filled once the mission has started): the tlog stops,
/// the 4 MiB reserve is released, and the Parquet trace still gets its footer, with every
/// row; `summary.json` and `outcome.json` are whole; exit 6.
#[test]
fn a_disk_filled_mid_flight_keeps_a_readable_parquet_trace_thanks_to_the_reserve() {
    let _alone = common::alone();
    // 56 MiB: room for twice the estimate (54 MB with the Parquet crash copy), so the preflight
    // lets it fly.
    let Some(fs) = SmallFileSystem::mount("full-disk", 56) else { return };
    let out = fs.0.join("run");
    let mut daemon =
        crate::kill::Reap(short_lockstep_flight(&out).stderr(std::process::Stdio::piped()).spawn().unwrap());
    let stderr = crate::kill::lines(daemon.0.stderr.take().unwrap());
    let started = crate::kill::wait_line(&stderr, std::time::Duration::from_secs(30), |l| l.contains("\"mission\""));
    started.expect("the mission starts");
    fill(&fs.0.join("filler"));
    let status = daemon.0.wait().unwrap();
    // Every line, to the end of the stream (the process has exited).
    let log: Vec<String> = stderr.iter().collect();
    assert_eq!(status.code(), Some(6), "{log:?}");
    assert!(log.iter().any(|l| l.contains("released the 4194304-byte reserve")), "{log:?}");
    let outcome = json(&out.join("outcome.json"));
    assert_eq!((outcome["outcome"].as_str(), outcome["exit_status"].as_u64()), (Some("completed"), Some(6)));
    let problems = outcome["recording_problems"].to_string();
    assert!(problems.contains("flight.tlog stopped: No space left on device"), "{problems}");
    assert!(json(&out.join("summary.json"))["shape_error_max_m"].as_f64().is_some());
    // Closed with its footer: readable, every row of the 4 s mission and its 0.5 s hold.
    assert_eq!(common::parquet_rows(&out.join("trace.parquet")), 3 * 4500);
}

/// A file system too small for the recording is refused before arming, naming the path, the
/// free and the needed bytes.
#[test]
fn too_little_free_space_is_refused_before_arming() {
    let _alone = common::alone();
    let Some(fs) = SmallFileSystem::mount("small-disk", 16) else { return };
    let out = fs.0.join("run");
    let output = short_lockstep_flight(&out).output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    let outcome = json(&out.join("outcome.json"));
    assert_eq!(outcome["outcome"], "refused", "{outcome}");
    let problem = outcome["problems"][0].as_str().unwrap();
    // 16 MiB less the 4 MiB reserve (and what the flight wrote so far) is free; twice the
    // estimate is about 54 MB.
    let free: u64 = problem
        .strip_prefix(&format!("{} has ", out.display()))
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{problem}"));
    assert!((12_000_000..=12_582_912).contains(&free), "{problem}");
    assert!(problem.contains("bytes, is required"), "{problem}");
    let steps: serde_json::Value = json(&out.join("links.json"))["steps"].clone();
    assert!(!steps.to_string().contains("arming"), "{steps}");
}
