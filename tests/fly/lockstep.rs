//! The paper mission flown over real UDP in lockstep with the built-in SITL (rotor model,
//! the paper's disturbance): as good as the offline `simulate`, at its final positions,
//! identical on two runs, and its `flight.tlog` reads back with pymavlink.

use std::process::Command;

use formation::daemon::FlyOutcome;
use formation::record::TraceWriter;
use formation::simulate::{self, SimulationOptions};
use formation::sitl_cmd::SitlOptions;

use crate::common;

#[test]
fn paper_mission_in_lockstep_matches_simulate_and_repeats_exactly() {
    let _alone = common::alone();
    let mission = common::mission("paper.toml");
    let offline =
        simulate::run(&mission, &SimulationOptions::from_mission(&mission), None::<&mut TraceWriter<std::io::Sink>>)
            .unwrap();
    let offline_shape = offline.shape_error_max_m.unwrap();
    let sitl = SitlOptions { lockstep: true, ..SitlOptions::ephemeral() };

    let first = common::fly(&mission, sitl.clone(), |_| {}, |_| {}, "fly-lockstep-1");
    assert!(matches!(first.report.outcome, FlyOutcome::Completed { .. }), "{}", first.report.outcome);
    let summary = first.report.summary.clone().expect("a summary");
    let shape = summary.shape_error_max_m.unwrap();
    assert!(shape <= 2.0 * offline_shape + 1e-3, "shape error {shape} m vs offline {offline_shape} m");
    common::assert_finals_within(&summary, &mission, 5e-3);
    assert_eq!(summary.source, "fly");

    let second = common::fly(&mission, sitl, |_| {}, |_| {}, "fly-lockstep-2");
    // Identical but for the run id, which is each run's own.
    let without_run_id = |run: &common::Flown| {
        let text = std::fs::read_to_string(run.report.out_dir.join("summary.json")).unwrap();
        let mut summary: serde_json::Value = serde_json::from_str(&text).unwrap();
        let run_id = summary["run_id"].take();
        assert!(run_id.as_str().is_some_and(|id| !id.is_empty()), "{text}");
        summary
    };
    assert_eq!(without_run_id(&first), without_run_id(&second), "two lockstep runs give identical summaries");
    assert_ne!(first.report.summary.as_ref().unwrap().run_id, second.report.summary.as_ref().unwrap().run_id);

    // The tlog holds every setpoint sent: pymavlink reads it back.
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/interop/tlog_readback.py");
    let links = &first.report.links;
    let sent: u64 = links.vehicles.iter().map(|v| v.counters.frames_out).sum();
    match Command::new("python3").args(["-c", "import pymavlink"]).status() {
        Ok(s) if s.success() => {}
        _ => {
            eprintln!("SKIPPED the tlog read-back: python3 with pymavlink is not installed (.ci/run installs it)");
            return;
        }
    }
    let output = Command::new("python3")
        .arg(script)
        .arg(first.report.out_dir.join("flight.tlog"))
        .arg(mission.vehicles.len().to_string())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "tlog read-back failed:\n{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
    // "setpoints N" is printed by the script: every 84 and 82 frame sent is in the tlog.
    let setpoints: u64 = stdout
        .lines()
        .find_map(|l| l.strip_prefix("setpoints "))
        .and_then(|n| n.trim().parse().ok())
        .expect("the script prints the setpoint count");
    let ticks = links.ticks;
    assert!(setpoints >= 2 * ticks * mission.vehicles.len() as u64 - 2, "{setpoints} setpoints for {ticks} ticks");
    assert!(setpoints <= sent);
}
