//! The `formation` binary end to end: `simulate` writes the trace and the summary in the
//! documented schema, `check` accepts the paper's mission and refuses a too-close one with
//! the pair and the time, and bad input gets a clear error and a non-zero status.

#[path = "common/scratch.rs"]
mod scratch;

use std::process::{Command, Output};

use scratch::Scratch;

const TRACE_HEADER: &str = "t_s,vehicle,x_m,y_m,z_m,vx_mps,vy_mps,vz_mps,qw,qx,qy,qz,wx_radps,wy_radps,wz_radps,ref_x_m,ref_y_m,ref_z_m,ref_qw,ref_qx,ref_qy,ref_qz,cmd_x_m,cmd_y_m,cmd_z_m,cmd_p1,cmd_p2,cmd_p3,force_x_n,force_y_n,force_z_n,torque_x_nm,torque_y_nm,torque_z_nm,s1,s2,s3,s4,s5,s6";

fn formation(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_formation")).args(args).output().expect("binary runs")
}

fn paper() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml").to_owned()
}

/// A scratch output directory for one test, removed when the test passes.
fn scratch(name: &str) -> Scratch {
    Scratch::under(&std::env::temp_dir(), &format!("formation-cli-{name}"))
}

#[test]
fn simulate_writes_trace_and_summary() {
    let out = scratch("simulate");
    let result =
        formation(&["simulate", &paper(), "--out", out.to_str().unwrap(), "--duration", "0.5", "--actuators", "ideal"]);
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let stdout = String::from_utf8_lossy(&result.stdout);
    assert!(stdout.contains("shape error") && stdout.contains("gsmc / ideal / sign"), "{stdout}");
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let mut lines = trace.lines();
    assert_eq!(lines.next(), Some(TRACE_HEADER));
    // 0.5 s at 1 ms, three vehicles.
    assert_eq!(lines.count(), 1500);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    for key in [
        "shape_error_max_m",
        "shape_error_rms_m",
        "position_error_rms_m",
        "attitude_error_max_deg",
        "final_position_m",
        "min_separation_m",
        "command_total_variation_per_s",
    ] {
        assert!(summary.get(key).is_some(), "summary lacks {key}: {summary}");
    }
    assert_eq!(summary["settings"]["actuators"], "ideal");
    assert_eq!(summary["position_error_rms_m"].as_array().unwrap().len(), 3);
}

#[test]
fn check_accepts_the_paper_and_reports_the_closest_pair() {
    let result = formation(&["check", &paper()]);
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let stdout = String::from_utf8_lossy(&result.stdout);
    assert!(stdout.contains("1.1547 m between vehicles 1 and 2 at t = 1.167 s"), "{stdout}");
    assert!(stdout.contains("17.3300") && stdout.contains("7.6667"), "{stdout}");
}

#[test]
fn check_refuses_a_mission_below_the_minimum_separation() {
    let result = formation(&["check", &paper(), "--min-separation-m", "1.2"]);
    assert_eq!(result.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(
        stderr.contains("vehicles 1 and 2")
            && stderr.contains("1.1547")
            && stderr.contains("1.167 s")
            && stderr.contains("1.200"),
        "{stderr}"
    );
}

#[test]
fn bad_input_is_a_clear_error() {
    let result = formation(&["check", "/nonexistent.toml"]);
    assert_eq!(result.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&result.stderr).contains("/nonexistent.toml"));

    let result = formation(&["simulate", &paper(), "--switching", "tanh", "--out", scratch("bad").to_str().unwrap()]);
    assert!(!result.status.success());
    assert!(String::from_utf8_lossy(&result.stderr).contains("boundary-layer:PHI"));

    let result = formation(&["simulate", &paper(), "--duration", "-1"]);
    assert!(!result.status.success());
    assert!(String::from_utf8_lossy(&result.stderr).contains("--duration -1"));

    // Refused before anything starts: no socket, no SITL.
    let result = formation(&["fly", &paper(), "--sitl", "--cpu-latency", "fast"]);
    assert_eq!(result.status.code(), Some(2), "clap's usage error");
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(stderr.contains("`fast`") && stderr.contains("expected `off` or a wake-up latency in µs"), "{stderr}");
}

#[test]
fn simulate_flies_a_modelled_link_and_records_it() {
    let out = scratch("simulate-link");
    let result = formation(&[
        "simulate",
        &paper(),
        "--out",
        out.to_str().unwrap(),
        "--no-trace",
        "--guidance",
        "discrete-gsmc",
        "--rate-hz",
        "100",
        "--latency-ms",
        "5",
    ]);
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let settings = &summary["settings"];
    assert_eq!(settings["guidance"], "discrete-gsmc");
    assert_eq!((settings["rate_hz"].as_f64(), settings["latency_ms"].as_f64()), (Some(100.0), Some(5.0)));
    // 5 ms down, 5 ms up: the companion's estimate, per vehicle.
    assert_eq!(settings["delay_estimate_ms"], serde_json::json!([10.0, 10.0, 10.0]));
    assert!(summary["shape_error_max_m"].as_f64().unwrap() < 5e-3, "{summary}");
    // A rate the physics step cannot carry is refused, naming it.
    let result = formation(&["simulate", &paper(), "--out", out.to_str().unwrap(), "--rate-hz", "2000"]);
    assert!(!result.status.success());
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(stderr.contains("--rate-hz 2000") && stderr.contains("1000 Hz"), "{stderr}");
}

#[test]
fn study_maps_both_laws_over_a_small_grid() {
    let out = scratch("study");
    let result = formation(&[
        "study",
        &paper(),
        "--rates-hz",
        "250,50",
        "--latencies-ms",
        "0,10",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let csv = std::fs::read_to_string(out.join("study.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 8, "2 laws × 2 rates × 2 latencies:\n{csv}");
    let shape = |law: &str, rate: &str, latency: &str| -> f64 {
        let prefix = format!("{law},{rate},{latency},");
        let row = rows.iter().find(|r| r.starts_with(&prefix)).unwrap_or_else(|| panic!("no {prefix}"));
        row.split(',').nth(5).unwrap().parse().unwrap()
    };
    assert!(shape("discrete-gsmc", "50", "10") < 5e-3);
    assert!(shape("gsmc", "50", "10") > 0.1);
    for file in ["study.md", "study-gsmc.png", "study-discrete-gsmc.png", "study-ratio.png"] {
        assert!(out.join(file).metadata().is_ok_and(|m| m.len() > 100), "{file}");
    }
    let md = std::fs::read_to_string(out.join("study.md")).unwrap();
    assert!(md.contains("### `discrete-gsmc`") && md.contains("### Ratio `gsmc` / `discrete-gsmc`"), "{md}");
    // A rate beyond the physics step is refused, naming the option.
    let result = formation(&["study", &paper(), "--rates-hz", "5000", "--out", out.to_str().unwrap()]);
    assert!(!result.status.success());
    assert!(
        String::from_utf8_lossy(&result.stderr).contains("--rates-hz"),
        "{}",
        String::from_utf8_lossy(&result.stderr)
    );
}

#[test]
fn keygen_writes_a_private_key_and_refuses_to_overwrite_it() {
    use std::os::unix::fs::PermissionsExt;
    let dir = Scratch::temp("keygen");
    let key = dir.join("fleet.key");
    let first = formation(&["keygen", key.to_str().unwrap()]);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let text = std::fs::read_to_string(&key).unwrap();
    assert!(text.len() == 65 && text[..64].bytes().all(|b| b.is_ascii_hexdigit()), "{text:?}");
    assert_eq!(std::fs::metadata(&key).unwrap().permissions().mode() & 0o777, 0o600);

    let again = formation(&["keygen", key.to_str().unwrap()]);
    assert!(!again.status.success());
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(stderr.contains("exists") && stderr.contains("--force"), "{stderr}");
    assert_eq!(std::fs::read_to_string(&key).unwrap(), text);

    let forced = formation(&["keygen", "--force", key.to_str().unwrap()]);
    assert!(forced.status.success());
    assert_ne!(std::fs::read_to_string(&key).unwrap(), text);
}
