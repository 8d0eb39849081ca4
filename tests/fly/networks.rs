//! config/networks.toml in lockstep: two MAVLink networks whose vehicles share system ids
//! (a/1, a/2, b/1, b/2), each served by its own world of the built-in SITL. The flight
//! completes; every record names the vehicles NAME/ID and keeps four distinct vehicles;
//! `report` draws it. With a large fleet's rates (`fly.fallback_telemetry_hz = 0`,
//! `fly.echo_rate_hz = 0`) the vehicles stop the streams the companion does not read.

use std::sync::Arc;
use std::time::Duration;

use formation::daemon::{self, FlyOptions};
use formation::mission::{Mission, VehicleName};
use formation::report::{write_report, ReportOptions};
use formation::sitl_fleet::start_fleet_for;
use formation::sitl_world::SitlOptions;

use crate::common;

#[test]
fn two_networks_sharing_ids_fly_as_four_vehicles_named_by_network() {
    let _cpu = common::alone();
    let mission = common::mission("networks.toml");
    let out = common::out_dir("networks");
    let rt = common::runtime();
    let report = rt.block_on(async {
        let sitl = SitlOptions { lockstep: true, ..SitlOptions::ephemeral() };
        let (fleet, endpoints) = start_fleet_for(&mission, &sitl, |_, _| {}).unwrap();
        assert_eq!(fleet.worlds.len(), 2, "one world per network");
        let mut options = FlyOptions::new(&mission, out.to_path_buf());
        options.lockstep = true;
        options.live_status = false;
        let truth = fleet.truth().map(|t| Arc::new(t) as Arc<dyn formation::record::TruthSource>);
        let flight = daemon::run(mission.clone(), endpoints, options, truth, std::future::pending());
        let report = tokio::time::timeout(Duration::from_secs(120), flight).await.expect("the flight ends").unwrap();
        fleet.shutdown();
        let _ = fleet.join().await;
        report
    });
    assert_eq!(report.exit_code(), 0, "{}", report.outcome);
    let names = ["a/1", "a/2", "b/1", "b/2"];
    let summary = report.summary.as_ref().expect("a summary");
    let summary_names: Vec<String> = summary.vehicle_ids.iter().map(VehicleName::to_string).collect();
    assert_eq!(summary_names, names);
    assert_eq!(summary.networks, ["a", "b"]);
    // Completed in the shape: sub-millimetre, as short.toml's flight.
    let shape_m = summary.shape_error_max_m.expect("a shape error");
    assert!(shape_m < 0.002, "shape error {shape_m} m");
    // Four vehicles apart, each where the mission ends it: a/1 and b/1 are not one vehicle.
    let finals = &summary.final_position_m;
    assert_eq!(finals.len(), 4);
    for (i, a) in finals.iter().enumerate() {
        for b in &finals[i + 1..] {
            let apart_m = (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt();
            assert!(apart_m > 1.4, "{finals:?}");
        }
    }
    // The records as written: names in summary.json, links.json and outcome.json.
    let read = |file: &str| std::fs::read_to_string(report.out_dir.join(file)).unwrap();
    let json: serde_json::Value = serde_json::from_str(&read("summary.json")).unwrap();
    assert_eq!(json["vehicle_ids"], serde_json::json!(names));
    assert_eq!(json["pairs"][1]["pair"], serde_json::json!(["a/1", "b/1"]));
    let links: serde_json::Value = serde_json::from_str(&read("links.json")).unwrap();
    let linked: Vec<&str> =
        links["vehicles"].as_array().unwrap().iter().map(|v| v["vehicle"].as_str().unwrap()).collect();
    assert_eq!(linked, names);
    let outcome: serde_json::Value = serde_json::from_str(&read("outcome.json")).unwrap();
    assert_eq!(outcome["outcome"], "completed");
    // Every link heard its own vehicle, on its own socket.
    for v in &report.links.vehicles {
        assert!(v.counters.frames_in > 1000, "{}: {} frames", v.vehicle, v.counters.frames_in);
    }
    // The report tells the trace's two vehicles of id 1 apart by the network column.
    let written = write_report(
        &report.out_dir,
        &ReportOptions { vehicle: Some("b/1".parse().unwrap()), ..ReportOptions::default() },
    )
    .expect("report draws the flight");
    assert!(written.len() >= 6, "{written:?}");
    let markdown = read("report.md");
    assert!(markdown.contains("vehicles a/1, a/2, b/1, b/2"), "{markdown}");
    assert!(markdown.contains("Position of vehicle b/1"), "{markdown}");
}

/// (time µs, message id) of every MAVLink 2 frame of a tlog (8-byte big-endian stamps, each
/// followed by one frame; PROTOCOL.md).
fn tlog_frames(bytes: &[u8]) -> Vec<(u64, u32)> {
    let mut frames = Vec::new();
    let mut at = 0;
    while at + 8 + 12 <= bytes.len() {
        let stamp = u64::from_be_bytes(bytes[at..at + 8].try_into().unwrap());
        let frame = &bytes[at + 8..];
        assert_eq!(frame[0], 0xFD, "a MAVLink 2 frame at byte {}", at + 8);
        let signed = if frame[2] & 1 == 1 { 13 } else { 0 };
        frames.push((stamp, u32::from_le_bytes([frame[7], frame[8], frame[9], 0])));
        at += 8 + 12 + usize::from(frame[1]) + signed;
    }
    frames
}

#[test]
fn a_fleets_rates_turn_off_the_streams_the_companion_does_not_read() {
    let _cpu = common::alone();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/networks.toml");
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("[fly]\n", "[fly]\nfallback_telemetry_hz = 0\necho_rate_hz = 0\n");
    let mission = Mission::parse(&text, &path).unwrap();
    assert_eq!((mission.fly.fallback_telemetry_hz, mission.fly.echo_rate_hz), (Some(0.0), 0.0));
    let out = common::out_dir("networks-rates");
    let report = common::runtime().block_on(async {
        let sitl = SitlOptions { lockstep: true, ..SitlOptions::ephemeral() };
        let (fleet, endpoints) = start_fleet_for(&mission, &sitl, |_, _| {}).unwrap();
        let mut options = FlyOptions::new(&mission, out.to_path_buf());
        options.lockstep = true;
        options.live_status = false;
        options.tlog.policy = formation::tlog::TlogPolicy::Full;
        let flight = daemon::run(mission.clone(), endpoints, options, None, std::future::pending());
        let report = tokio::time::timeout(Duration::from_secs(120), flight).await.expect("the flight ends").unwrap();
        fleet.shutdown();
        let _ = fleet.join().await;
        report
    });
    assert_eq!(report.exit_code(), 0, "{}", report.outcome);
    let frames = tlog_frames(&std::fs::read(report.out_dir.join("flight.tlog")).unwrap());
    // From the first setpoint (after the rates step) to the end: ODOMETRY, and none of
    // LOCAL_POSITION_NED (32), ATTITUDE_QUATERNION (31), POSITION_TARGET_LOCAL_NED (85).
    let first_setpoint_us = frames.iter().find(|(_, id)| *id == 84).expect("setpoints were sent").0;
    let after = |id: u32| frames.iter().filter(|(t, m)| *m == id && *t > first_setpoint_us).count();
    assert!(after(331) > 1000, "ODOMETRY flows: {}", after(331));
    assert_eq!((after(32), after(31), after(85)), (0, 0, 0), "the fallback and the echo are off");
    assert!(frames.iter().any(|(t, m)| *m == 32 && *t < first_setpoint_us), "the fallback was on before");
}
