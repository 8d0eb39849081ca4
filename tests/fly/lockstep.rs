//! The paper mission flown over real UDP in lockstep with the built-in SITL (rotor model,
//! the paper's disturbance): as good as the offline `simulate`, at its final positions,
//! identical on two runs, and its `flight.tlog` reads back with pymavlink; over a jittery
//! link, faster than real time and identical on two runs.

use std::process::Command;

use formation::daemon::FlyOutcome;
use formation::record::TraceWriter;
use formation::simulate::{self, SimulationOptions};
use formation::sitl_world::SitlOptions;
use formation_sitl::faults::LinkFaults;

use crate::common;

/// `run`'s summary.json, less its run id (each run's own, checked present).
fn summary_without_run_id(run: &common::Flown) -> serde_json::Value {
    let text = std::fs::read_to_string(run.report.out_dir.join("summary.json")).unwrap();
    let mut summary: serde_json::Value = serde_json::from_str(&text).unwrap();
    let run_id = summary["run_id"].take();
    assert!(run_id.as_str().is_some_and(|id| !id.is_empty()), "{text}");
    summary
}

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

    // The second with the default tlog, decimated (the first's is full).
    let decimated = |o: &mut formation::daemon::FlyOptions| o.tlog.policy = formation::tlog::TlogPolicy::Decimated;
    let second = common::fly(&mission, sitl, decimated, |_| {}, "fly-lockstep-2");
    // Identical but for the run id, which is each run's own.
    assert_eq!(
        summary_without_run_id(&first),
        summary_without_run_id(&second),
        "two lockstep runs give identical summaries"
    );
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
    let setpoints = |flown: &common::Flown| {
        let output = Command::new("python3")
            .arg(script)
            .arg(flown.report.out_dir.join("flight.tlog"))
            .arg(mission.vehicles.len().to_string())
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
        assert!(
            output.status.success(),
            "tlog read-back failed:\n{stdout}\n{}",
            String::from_utf8_lossy(&output.stderr)
        );
        // The script prints "setpoints N" (the 84 and 82 frames in the tlog), "span_s S".
        let figure = |name: &str| {
            stdout
                .lines()
                .find_map(|l| l.strip_prefix(name))
                .and_then(|n| n.trim().parse::<f64>().ok())
                .unwrap_or_else(|| panic!("the script prints {name}"))
        };
        (figure("setpoints ") as u64, figure("span_s "))
    };
    // Full: every setpoint sent is in the tlog.
    let ((full, _), ticks) = (setpoints(&first), links.ticks);
    assert!(full >= 2 * ticks * mission.vehicles.len() as u64 - 2, "{full} setpoints for {ticks} ticks");
    assert!(full <= sent);
    // Decimated: each vehicle's pair at most once per 100 ms slot of the tlog's stamps (wall
    // time: a lockstep flight is faster than its mission), and in most slots of the mission.
    let (decimated, span_s) = setpoints(&second);
    let slots = (span_s * formation::tlog::DECIMATED_RATE_HZ as f64).ceil() as u64 + 1;
    let most = 2 * mission.vehicles.len() as u64 * slots;
    assert!(decimated <= most && decimated * 10 < full, "{decimated} setpoints over {span_s} s (full {full})");
    assert!(decimated >= most / 4, "{decimated} setpoints over {span_s} s");
}

/// `fly config/paper.toml --sitl --lockstep --rate-hz 200 --latency-ms 5 --jitter-ms 2`: one
/// vehicle's sample of an instant leaves its link at another simulated time than another's,
/// and the simulation reaches the later one only once the earlier is answered. The loop used
/// to wait a 5 ms wall-clock timeout for it at almost every instant (0.4 times real time, and
/// the arming step failed); it now waits for the heartbeats that end each hold.
#[test]
fn paper_mission_over_a_jittery_link_runs_faster_than_real_time_and_repeats_exactly() {
    let _alone = common::alone();
    let mission = common::mission("paper.toml");
    let faults = LinkFaults { latency_ms: 5.0, jitter_ms: 2.0, ..LinkFaults::default() };
    let sitl = SitlOptions { lockstep: true, link_faults: faults, ..SitlOptions::ephemeral() };
    let fly = |test| common::fly(&mission, sitl.clone(), |options| options.rate_hz = 200.0, |_| {}, test);

    let first = fly("fly-lockstep-jitter-1");
    assert!(matches!(first.report.outcome, FlyOutcome::Completed { .. }), "{}", first.report.outcome);
    // The world's wall time runs on after the flight, one stall timeout (1 s) while this
    // harness waits for its last snapshot: about 6 times real time overall, 0.4 before.
    let world = first.world.as_ref().expect("the world's figures");
    assert!(world.real_time_factor() > 1.0, "{} s simulated in {} s", world.sim_time_s, world.wall_time_s);
    let shape_m = first.report.summary.as_ref().and_then(|s| s.shape_error_max_m).expect("a shape error");
    // 0.92 mm measured (1.43 mm in real time over the same link).
    assert!(shape_m < 3e-3, "shape error {} mm", shape_m * 1e3);

    let second = fly("fly-lockstep-jitter-2");
    assert_eq!(summary_without_run_id(&first), summary_without_run_id(&second), "two runs with the same seed differ");
}
