//! Interoperability with stock tools: `tests/interop/run.sh` flies vehicle 1 of
//! `formation sitl config/paper.toml --disturbance none` with a pymavlink script, with MAVSDK
//! (the real C++ core), and with pymavlink signing with the key of a SITL started with
//! `--signing-key` (after its unsigned commands went unanswered); flies pymavlink and MAVSDK
//! against the SITL as stock PX4 (`--autopilot px4`); lists the parameters with pymavlink's
//! parameter calls (what MAVProxy's `param fetch` does), each against a fresh SITL process in
//! real time; pymavlink as a ground station (`tests/interop/pymavlink_gcs.py`) watches a
//! lockstep `fly --sitl --gcs`; pymavlink as the operator's ground station
//! (`tests/interop/pymavlink_operator.py`) pauses, resumes and lands a real-time
//! `fly config/paper.toml --sitl --gcs` with COMMAND_LONG, and a second socket's pause is
//! DENIED; and `tests/interop/trace_parquet.py` reads a simulated `trace.parquet` with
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

/// The SITL processes bind PROTOCOL.md's ports, and a real-time flight shares the machine's
/// cores with them: one run at a time.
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

/// A child process killed (if it still runs) and reaped when the test ends, passed or not.
struct Reaped(std::process::Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `child`'s exit status, once it has exited before `deadline` (`None`: still running then).
fn exited_by(child: &mut Reaped, deadline: Instant) -> Option<std::process::ExitStatus> {
    loop {
        if let Some(status) = child.0.try_wait().expect("try_wait") {
            return Some(status);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// pymavlink as the operator's ground station of a real-time `fly config/paper.toml --sitl
/// --gcs udpout:127.0.0.1:PORT` (`tests/interop/pymavlink_operator.py`): a pause from another
/// port is DENIED and the mission stays ACTIVE; the operator's pause at 3 s is ACCEPTED, the
/// mission PAUSED and every vehicle below 5 cm/s; its resume and land are ACCEPTED. The flight
/// exits 7, and `outcome.json` says it ended, landed by the operator (ground station
/// 127.0.0.1:PORT), with pause, resume and land from it, each ACCEPTED, and nothing else; the
/// mission clock gained less than the pause's ramp while paused. All in 120 s.
#[test]
fn pymavlink_as_the_operators_ground_station_pauses_resumes_and_lands_a_real_time_flight() {
    if !python_has("pymavlink", "pip install pymavlink") {
        return;
    }
    let _ports = PORTS.lock().unwrap_or_else(PoisonError::into_inner);
    let root = scratch::Scratch::under(Path::new(env!("CARGO_TARGET_TMPDIR")), "interop-operator");
    std::fs::create_dir_all(&*root).expect("scratch dir");
    let started = Instant::now();
    let deadline = started + Duration::from_secs(120);
    // A port free a moment ago; the script binds it before the flight starts.
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let (mut gcs, lines) = operator_script(port);
    let ready = lines.recv_timeout(Duration::from_secs(30));
    assert_eq!(ready.as_deref(), Ok("ready"), "the script did not start");
    let log = root.join("fly.log");
    let mut fly = Reaped(
        Command::new(env!("CARGO_BIN_EXE_formation"))
            .args(["fly", "config/paper.toml", "--sitl", "--no-report", "--gcs"])
            .arg(format!("udpout:127.0.0.1:{port}"))
            .arg("--out")
            .arg(root.join("flight"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).expect("fly.log"))
            .spawn()
            .expect("formation runs"),
    );
    let script = exited_by(&mut gcs, deadline);
    if script.is_none() {
        let _ = gcs.0.kill();
    }
    // Its last lines, up to the end of its output (the reader thread may still hold some).
    let drained = Instant::now() + Duration::from_secs(5);
    let stdout: Vec<String> =
        std::iter::from_fn(|| lines.recv_timeout(drained.saturating_duration_since(Instant::now())).ok()).collect();
    // A failed script leaves the flight to be killed, not waited for.
    let flown = if script.is_some_and(|s| s.success()) { exited_by(&mut fly, deadline) } else { None };
    let stderr = std::fs::read_to_string(&log).unwrap_or_default();
    let said = format!("script:\n{}\nfly:\n{stderr}", stdout.join("\n"));
    assert!(script.is_some_and(|s| s.success()) && stdout.iter().any(|l| l == "pymavlink_operator: ok"), "{said}");
    assert_eq!(flown.and_then(|s| s.code()), Some(7), "{said}");
    eprintln!("{}\nwall time {:.1} s", stdout.join("\n"), started.elapsed().as_secs_f64());
    let station = format!("ground station 127.0.0.1:{port}");
    assert!(stderr.contains(&format!("landed by the operator ({station})")), "{said}");
    let outcome: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("flight/outcome.json")).expect("outcome.json"))
            .expect("json");
    operator_outcome(&outcome, &station);
}

/// `tests/interop/pymavlink_operator.py PORT 3 110` started, and its standard output's lines
/// as they come.
fn operator_script(port: u16) -> (Reaped, std::sync::mpsc::Receiver<String>) {
    let mut child = Command::new("python3")
        .args(["tests/interop/pymavlink_operator.py", &port.to_string(), "3", "110"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 runs");
    let out = child.stdout.take().expect("piped");
    let (lines, received) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if lines.send(line).is_err() {
                return;
            }
        }
    });
    (Reaped(child), received)
}

/// `outcome.json` of the flight the operator landed from `station`: ended, landed, by it;
/// exactly its pause, resume and land, ACCEPTED, in that order, the pause about 3 s into
/// the mission and the resume 3 s or more later; the mission clock, stopped in between,
/// gained less than the pause's ramp (it gains half the ramp on a linear one).
fn operator_outcome(outcome: &serde_json::Value, station: &str) {
    assert_eq!(outcome["outcome"], "ended", "{outcome:#}");
    assert_eq!(outcome["how"], "landed", "{outcome:#}");
    assert_eq!(outcome["by"], format!("the operator ({station})"), "{outcome:#}");
    assert_eq!(outcome["exit_status"], 7, "{outcome:#}");
    let commands = outcome["commands"].as_array().expect("commands");
    let words: Vec<_> = commands.iter().map(|c| c["command"].as_str().unwrap_or("?")).collect();
    assert_eq!(words, ["pause", "resume", "land"], "{outcome:#}");
    for c in commands {
        assert_eq!((c["source"].as_str(), c["verdict"].as_str()), (Some(station), Some("ACCEPTED")), "{c}");
    }
    let at = |i: usize, key: &str| commands[i][key].as_f64().unwrap_or_else(|| panic!("{key} of {}", commands[i]));
    assert!((2.9..6.0).contains(&at(0, "t_s")), "pause at {} s", at(0, "t_s"));
    assert!(at(1, "t_s") - at(0, "t_s") >= 3.0, "paused {} s", at(1, "t_s") - at(0, "t_s"));
    let ramp_s = outcome["clock_ramps"][0]["duration_s"].as_f64().expect("the pause's ramp");
    let gained_s = at(1, "tau_s") - at(0, "tau_s");
    assert!((0.0..ramp_s).contains(&gained_s), "the clock gained {gained_s} s while paused, ramp {ramp_s} s");
    eprintln!(
        "pause at t {:.3} s, resume at {:.3} s (mission clock +{gained_s:.3} s, ramp {ramp_s:.2} s), land at {:.3} s",
        at(0, "t_s"),
        at(1, "t_s"),
        at(2, "t_s")
    );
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
