//! Interoperability with stock tools: `tests/interop/run.sh` flies vehicle 1 of
//! `formation sitl config/paper.toml --disturbance none` with a pymavlink script, with MAVSDK
//! (the real C++ core), and with pymavlink signing with the key of a SITL started with
//! `--signing-key` (after its unsigned commands went unanswered); flies pymavlink and MAVSDK
//! against the SITL as stock PX4 (`--autopilot px4`); lists the parameters with pymavlink's
//! parameter calls (what MAVProxy's `param fetch` does), each against a fresh SITL process in
//! real time; pymavlink as a ground station (`tests/interop/pymavlink_gcs.py`) watches a
//! lockstep `fly --sitl --gcs`; and `tests/interop/trace_parquet.py` reads a simulated `trace.parquet` with
//! pandas and polars, and the crash copy of a killed simulation with pandas, pyarrow and polars.
//!
//! Needs `pip install pymavlink 'mavsdk>=4' pandas pyarrow polars`. Without them a test says
//! so and passes on a developer machine; with `CI` set (as `.ci/run` does, after installing
//! them) it fails.

#[path = "common/scratch.rs"]
mod scratch;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

/// Whether `python3 -c "import MODULES"` works; without, a skip message naming `install`
/// (a failure under `CI`).
fn python_has(modules: &str, install: &str) -> bool {
    let found = Command::new("python3").args(["-c", &format!("import {modules}")]).status().is_ok_and(|s| s.success());
    if !found {
        assert!(std::env::var_os("CI").is_none(), "CI is set but {modules} cannot be imported ({install})");
        eprintln!("skipped: {modules} not installed ({install})");
    }
    found
}

/// The SITL processes bind PROTOCOL.md's ports: one run at a time.
static PORTS: Mutex<()> = Mutex::new(());

/// Runs `run.sh` with `SUITE=suite`; asserts its `count` scripts passed.
fn run(suite: &str, count: usize) {
    if !python_has("pymavlink, mavsdk.asyncio", "pip install pymavlink 'mavsdk>=4'") {
        return;
    }
    let _ports = PORTS.lock().unwrap_or_else(PoisonError::into_inner);
    let sitl = format!("{} sitl config/paper.toml --disturbance none", env!("CARGO_BIN_EXE_formation"));
    let output = Command::new("bash")
        .arg("tests/interop/run.sh")
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("SITL_CMD", sitl)
        .env("SUITE", suite)
        .output()
        .expect("bash runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "interop ({suite}) failed:\n{stdout}\n{stderr}");
    assert!(stdout.contains(&format!("interop: {count} passed, 0 failed")), "{stdout}\n{stderr}");
}

#[test]
fn pymavlink_and_mavsdk_fly_the_sitl() {
    run("flights", 3);
}

#[test]
fn pymavlink_and_mavsdk_fly_the_sitl_as_stock_px4() {
    run("px4", 2);
}

#[test]
fn pymavlinks_parameter_calls_list_the_fmt_parameters() {
    run("params", 1);
}

#[test]
fn pandas_and_polars_read_the_parquet_trace() {
    if !python_has("pandas, pyarrow, polars", "pip install pandas pyarrow polars") {
        return;
    }
    let root = scratch::Scratch::under(Path::new(env!("CARGO_TARGET_TMPDIR")), "interop-trace");
    let simulate = |name: &str, format: &str| {
        let out = root.join(name);
        let output = Command::new(env!("CARGO_BIN_EXE_formation"))
            .args(["simulate", "config/paper.toml", "--duration", "1", "--trace-format", format, "--out"])
            .arg(&out)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .expect("formation runs");
        assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
        out
    };
    let parquet = simulate("parquet", "parquet");
    let csv = simulate("csv", "csv");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(parquet.join("summary.json")).expect("summary")).expect("json");
    let run_id = summary["run_id"].as_str().expect("a run id");
    let stdout = trace_parquet_py(&[
        parquet.join("trace.parquet").as_os_str(),
        csv.join("trace.csv").as_os_str(),
        run_id.as_ref(),
    ]);
    assert!(stdout.contains("rows 3000, columns 40") && stdout.contains("trace_parquet: ok"), "{stdout}");
}

/// `simulate` killed (SIGKILL) once its crash copy has closed two parts: `report` reads the
/// trace from them and says so, and pandas, pyarrow.dataset and polars read the same rows
/// from `trace.parts/` (docs/TRACE.md).
#[test]
fn a_killed_simulations_trace_is_read_by_report_pandas_pyarrow_and_polars() {
    let root = scratch::Scratch::under(Path::new(env!("CARGO_TARGET_TMPDIR")), "interop-killed");
    let out = root.join("run");
    let mut child = Command::new(env!("CARGO_BIN_EXE_formation"))
        .args(["simulate", "config/paper.toml", "--duration", "3000", "--out"])
        .arg(&out)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("formation runs");
    let second_part = out.join("trace.parts").join("part-000001.parquet");
    let deadline = Instant::now() + Duration::from_secs(60);
    while !second_part.exists() {
        assert!(Instant::now() < deadline, "no second part after 60 s");
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().expect("killed");
    let _ = child.wait();
    let report = Command::new(env!("CARGO_BIN_EXE_formation")).arg("report").arg(&out).output().expect("report runs");
    let stderr = String::from_utf8_lossy(&report.stderr);
    assert!(report.status.success(), "{stderr}");
    let line = stderr.lines().find(|l| l.contains("recovered from a crash, ")).unwrap_or_else(|| panic!("{stderr}"));
    let rows: usize =
        line.split("recovered from a crash, ").nth(1).and_then(|r| r.split(' ').next()).unwrap().parse().unwrap();
    // Parts end at a step: whole steps of the three vehicles.
    assert!(rows > 0 && rows % 3 == 0, "{line}");
    let markdown = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(markdown.contains("killed before the end"), "{markdown}");
    if !python_has("pandas, pyarrow, polars", "pip install pandas pyarrow polars") {
        return;
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary")).expect("json");
    let (parts, rows, run_id) =
        (out.join("trace.parts"), rows.to_string(), summary["run_id"].as_str().expect("a run id"));
    let stdout = trace_parquet_py(&["--parts".as_ref(), parts.as_os_str(), rows.as_ref(), run_id.as_ref()]);
    assert!(stdout.contains(&format!("rows {rows}")) && stdout.contains("trace_parquet: ok"), "{stdout}");
}

#[test]
fn pymavlink_as_a_ground_station_sees_every_vehicle_and_the_companion() {
    if !python_has("pymavlink", "pip install pymavlink") {
        return;
    }
    let root = scratch::Scratch::under(Path::new(env!("CARGO_TARGET_TMPDIR")), "interop-gcs");
    // A port free a moment ago; the script binds it before the flight starts.
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut gcs = Command::new("python3")
        .args(["tests/interop/pymavlink_gcs.py", &port.to_string(), "3", "90"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 runs");
    let mut lines = BufReader::new(gcs.stdout.take().unwrap()).lines();
    assert_eq!(lines.next().and_then(Result::ok).as_deref(), Some("ready"));
    let fly = Command::new(env!("CARGO_BIN_EXE_formation"))
        .args(["fly", "config/paper.toml", "--sitl", "--lockstep", "--no-report", "--gcs"])
        .arg(format!("udpout:localhost:{port}"))
        .arg("--out")
        .arg(root.join("flight"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("formation runs");
    assert!(fly.status.success(), "{}", String::from_utf8_lossy(&fly.stderr));
    let status = gcs.wait().expect("the script ends");
    let stdout: Vec<String> = lines.map_while(Result::ok).collect();
    assert!(status.success() && stdout.iter().any(|l| l == "pymavlink_gcs: ok"), "{}", stdout.join("\n"));
}

/// `tests/interop/trace_parquet.py ARGS` from the repository's root: its standard output,
/// once it has succeeded (its output and errors in the failure otherwise).
fn trace_parquet_py(args: &[&std::ffi::OsStr]) -> String {
    let output = Command::new("python3")
        .arg("tests/interop/trace_parquet.py")
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(output.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
    stdout
}
