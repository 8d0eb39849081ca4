//! config/networks.toml in lockstep: two MAVLink networks whose vehicles share system ids
//! (a/1, a/2, b/1, b/2), each served by its own world of the built-in SITL. The flight
//! completes; every record names the vehicles NAME/ID and keeps four distinct vehicles;
//! `report` draws it.

use std::sync::Arc;
use std::time::Duration;

use formation::daemon::{self, FlyOptions};
use formation::mission::VehicleName;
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
