//! Interoperability with stock MAVLink clients: runs `tests/interop/run.sh`, which flies
//! vehicle 1 of `formation sitl config/paper.toml --disturbance none` with a pymavlink script,
//! with MAVSDK (the real C++ core), and with pymavlink signing with the key of a SITL started
//! with `--signing-key` (after its unsigned commands went unanswered), each against a fresh
//! SITL process in real time.
//!
//! Needs `pip install pymavlink 'mavsdk>=4'`. Without them the test says so and passes on a
//! developer machine; with `CI` set (as `.ci/run` does, after installing them) it fails.

use std::process::Command;

#[test]
fn pymavlink_and_mavsdk_fly_the_sitl() {
    let have_clients =
        Command::new("python3").args(["-c", "import pymavlink, mavsdk.asyncio"]).status().is_ok_and(|s| s.success());
    if !have_clients {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI is set but pymavlink / mavsdk >= 4 are not installed (pip install pymavlink 'mavsdk>=4')"
        );
        eprintln!("skipped: pymavlink and mavsdk >= 4 not installed (pip install pymavlink 'mavsdk>=4')");
        return;
    }
    let sitl = format!("{} sitl config/paper.toml --disturbance none", env!("CARGO_BIN_EXE_formation"));
    let output = Command::new("bash")
        .arg("tests/interop/run.sh")
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("SITL_CMD", sitl)
        .output()
        .expect("bash runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "interop failed:\n{stdout}\n{stderr}");
    assert!(stdout.contains("interop: 3 passed, 0 failed"), "{stdout}\n{stderr}");
}
