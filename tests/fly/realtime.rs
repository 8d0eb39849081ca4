//! A short real-time flight (config/short.toml, about 8 s of wall time) over real UDP with the
//! built-in SITL: it completes, records everything, and reports its lateness percentiles.

use formation::daemon::FlyOutcome;
use formation::sitl_world::SitlOptions;

use crate::common;

#[test]
fn short_real_time_flight_completes_and_records() {
    let _alone = common::alone();
    let mission = common::mission("short.toml");
    let flown = common::fly(&mission, SitlOptions::ephemeral(), |_| {}, |_| {}, "fly-realtime");
    let report = &flown.report;
    assert!(matches!(report.outcome, FlyOutcome::Completed { .. }), "{}", report.outcome);
    assert_eq!(report.outcome.exit_code(), 0);
    let summary = report.summary.as_ref().expect("a summary");
    eprintln!(
        "shape error max {:?} m; longest stall {:.1} ms",
        summary.shape_error_max_m,
        flown.longest_stall_s() * 1e3
    );
    // Real time on a shared 2-core machine: looser than lockstep, still centimetre-level.
    flown.assert_shape_error_within_stall_allowance();
    common::assert_finals_within(summary, &mission, 0.05);
    // Every vehicle in HOLD at the end (on_complete = hold), still in the air.
    for v in &flown.vehicles {
        assert_eq!(v.mode, formation_sitl::autopilot::FlightMode::Hold, "vehicle {}", v.system_id);
        assert!(v.state.position_m.z > 1.5, "vehicle {} at z = {}", v.system_id, v.state.position_m.z);
    }
    // Recorded: the trace (one row per vehicle per tick), the summary, the tlog, links.json.
    let dir = &report.out_dir;
    let rows = common::parquet_rows(&dir.join("trace.parquet"));
    let ticks = ((mission.fly.duration_s + mission.fly.hold_s) * mission.guidance.rate_hz) as usize;
    assert!(rows >= 3 * ticks * 9 / 10, "{rows} rows for {ticks} ticks");
    assert!(std::fs::metadata(dir.join("flight.tlog")).unwrap().len() > 100_000);
    let links: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("links.json")).unwrap()).unwrap();
    let lateness = &links["tick_lateness_us"];
    assert!(lateness["count"].as_u64().unwrap() > 1000);
    for key in ["p50_us", "p90_us", "p99_us", "p999_us", "max_us"] {
        assert!(lateness[key].as_f64().is_some(), "{key}");
    }
    eprintln!(
        "lateness p50 {} µs p99 {} µs; telemetry→setpoint p50 {} µs p99 {} µs; compute p99 {} µs",
        lateness["p50_us"],
        lateness["p99_us"],
        links["telemetry_to_setpoint_us"]["p50_us"],
        links["telemetry_to_setpoint_us"]["p99_us"],
        links["tick_compute_us"]["p99_us"]
    );
    assert!(links["vehicles"][0]["counters"]["timesync"]["samples"].as_u64().unwrap() >= 1);
    // The CPU wake-up latency bound is asked for by default, and what became of it recorded:
    // held (root, as here) or refused with the reason (elsewhere), never silently skipped.
    let bound = &links["cpu_latency"];
    match bound["state"].as_str() {
        Some("held") => assert_eq!(bound["latency_us"], 0),
        Some("unavailable") => assert!(bound["reason"].as_str().unwrap().contains("/dev/cpu_dma_latency"), "{bound}"),
        other => panic!("cpu_latency state {other:?}: {bound}"),
    }
}
