//! Interoperability with stock MAVLink clients: runs `tests/interop/run.sh`, which flies
//! vehicle 1 of `formation sitl config/paper.toml --disturbance none` with a pymavlink script
//! and with MAVSDK (the real C++ core), each against a fresh SITL process in real time: once
//! with this project's firmware, once with `--autopilot px4` (stock PX4's Offboard controllers);
//! and lists the default firmware's parameters with pymavlink's parameter calls (what
//! MAVProxy's `param fetch` does).
//!
//! Needs `pip install pymavlink 'mavsdk>=4'`. Without them the test says so and passes on a
//! developer machine; with `CI` set (as `.ci/run` does, after installing them) it fails.

use std::process::Command;
use std::sync::{Mutex, PoisonError};

/// The SITL processes bind PROTOCOL.md's ports: one run at a time.
static PORTS: Mutex<()> = Mutex::new(());

const FLIGHTS: &str = "tests/interop/pymavlink_offboard.py tests/interop/mavsdk_offboard.py";

/// Runs `run.sh` with `scripts` against `formation sitl config/paper.toml --disturbance none`
/// plus `sitl_args`; asserts every script passed.
fn run(sitl_args: &str, scripts: &str, count: usize) {
    let _ports = PORTS.lock().unwrap_or_else(PoisonError::into_inner);
    let sitl = format!("{} sitl config/paper.toml --disturbance none {sitl_args}", env!("CARGO_BIN_EXE_formation"));
    let output = Command::new("bash")
        .arg("tests/interop/run.sh")
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("SITL_CMD", sitl)
        .env("SCRIPTS", scripts)
        .output()
        .expect("bash runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "interop ({sitl_args}) failed:\n{stdout}\n{stderr}");
    assert!(stdout.contains(&format!("interop: {count} passed, 0 failed")), "{stdout}\n{stderr}");
}

/// Whether the Python clients are installed; without them, fails under CI and skips elsewhere.
fn have_clients() -> bool {
    let have =
        Command::new("python3").args(["-c", "import pymavlink, mavsdk.asyncio"]).status().is_ok_and(|s| s.success());
    if !have {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI is set but pymavlink / mavsdk >= 4 are not installed (pip install pymavlink 'mavsdk>=4')"
        );
        eprintln!("skipped: pymavlink and mavsdk >= 4 not installed (pip install pymavlink 'mavsdk>=4')");
    }
    have
}

#[test]
fn pymavlink_and_mavsdk_fly_the_sitl() {
    if have_clients() {
        run("", FLIGHTS, 2);
    }
}

#[test]
fn pymavlink_and_mavsdk_fly_the_sitl_as_stock_px4() {
    if have_clients() {
        run("--autopilot px4", FLIGHTS, 2);
    }
}

#[test]
fn pymavlinks_parameter_calls_list_the_fmt_parameters() {
    if have_clients() {
        run("", "tests/interop/pymavlink_params.py", 1);
    }
}
