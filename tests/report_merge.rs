//! `formation report --merge`: a run split by vehicle into two shard directories merges back
//! into the run it came from (the same shape error, pairs, per-vehicle figures), and
//! directories that are not shards of one flight are refused naming what differs.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn formation() -> Command {
    Command::new(env!("CARGO_BIN_EXE_formation"))
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("formation-merge-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// The paper's mission simulated with a CSV trace into `dir`.
fn simulate(dir: &Path) {
    let mission = concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml");
    let status = formation()
        .args(["simulate", mission, "--trace-format", "csv", "--out"])
        .arg(dir)
        .status()
        .expect("formation runs");
    assert!(status.success());
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The run `whole` cut to the vehicles `keep` in `dir`: their trace rows, and a summary with
/// their ids, per-vehicle figures and the pairs among them alone (what a shard flying them
/// would have written).
fn shard_of(whole: &Path, keep: &[u64], dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    let text = std::fs::read_to_string(whole.join("trace.csv")).unwrap();
    let mut lines = text.lines();
    let mut out = vec![lines.next().unwrap().to_string()];
    for line in lines {
        let vehicle: u64 = line.split(',').nth(1).unwrap().parse().unwrap();
        if keep.contains(&vehicle) {
            out.push(line.to_string());
        }
    }
    std::fs::write(dir.join("trace.csv"), out.join("\n") + "\n").unwrap();
    let mut summary = read_json(&whole.join("summary.json"));
    let ids: Vec<u64> = summary["vehicle_ids"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    let kept: Vec<usize> = (0..ids.len()).filter(|&i| keep.contains(&ids[i])).collect();
    summary["vehicle_ids"] = kept.iter().map(|&i| ids[i]).collect();
    for key in ["position_error_rms_m", "position_error_max_m", "attitude_error_rms_deg", "attitude_error_max_deg"] {
        summary[key] = kept.iter().map(|&i| summary[key][i].clone()).collect();
    }
    summary["final_position_m"] = kept.iter().map(|&i| summary["final_position_m"][i].clone()).collect();
    summary["rotor_saturation_fraction"] =
        kept.iter().map(|&i| summary["rotor_saturation_fraction"][i].clone()).collect();
    let within = |pair: &Value| pair["pair"].as_array().unwrap().iter().all(|v| keep.contains(&v.as_u64().unwrap()));
    let pairs: Vec<Value> = summary["pairs"].as_array().unwrap().iter().filter(|p| within(p)).cloned().collect();
    summary["pairs"] = pairs.clone().into();
    summary["legs"][0]["pairs"] = pairs.into();
    std::fs::write(dir.join("summary.json"), serde_json::to_string_pretty(&summary).unwrap()).unwrap();
}

fn merge(dirs: &[&Path], out: &Path) -> std::process::Output {
    let mut command = formation();
    command.args(["report", "--merge"]).args(dirs).arg("--out").arg(out);
    command.output().expect("formation runs")
}

#[test]
fn a_run_split_into_two_shards_merges_back_into_its_figures() {
    let (whole, a, b, merged) = (temp_dir("whole"), temp_dir("a"), temp_dir("b"), temp_dir("merged"));
    simulate(&whole);
    shard_of(&whole, &[1, 2], &a);
    shard_of(&whole, &[3], &b);
    let output = merge(&[&a, &b], &merged);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let (original, summary) = (read_json(&whole.join("summary.json")), read_json(&merged.join("summary.json")));
    assert_eq!(summary["vehicle_ids"], original["vehicle_ids"]);
    // Vehicle 3 is alone in its shard: its pairs with 1 and 2 come from the references at t2.
    let pairs = summary["legs"][0]["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 3);
    for (ours, theirs) in pairs.iter().zip(original["pairs"].as_array().unwrap()) {
        assert_eq!(ours["pair"], theirs["pair"]);
        let (d, e) = (ours["desired_distance_m"].as_f64().unwrap(), theirs["desired_distance_m"].as_f64().unwrap());
        assert!((d - e).abs() < 1e-9, "{}: {d} against {e}", ours["pair"]);
    }
    for key in ["shape_error_max_m", "shape_error_rms_m"] {
        let (ours, theirs) = (summary[key].as_f64().unwrap(), original[key].as_f64().unwrap());
        assert!((ours - theirs).abs() <= 1e-6 * theirs, "{key}: merged {ours} against {theirs}");
    }
    for key in ["position_error_max_m", "final_position_m", "rotor_saturation_fraction"] {
        assert_eq!(summary[key], original[key], "{key}");
    }
    let separation = (&summary["min_separation_m"], &original["min_separation_m"]);
    assert_eq!(separation.0["pair"], separation.1["pair"]);
    assert!((separation.0["value"].as_f64().unwrap() - separation.1["value"].as_f64().unwrap()).abs() < 1e-12);
    assert_eq!(summary["settings"]["merged_from"].as_array().map(Vec::len), Some(2));
    assert!(merged.join("report.md").exists() && merged.join("formation.png").exists());
    for dir in [whole, a, b, merged] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn directories_that_are_not_shards_of_one_flight_are_refused_naming_what_differs() {
    let (whole, a, merged) = (temp_dir("whole-refused"), temp_dir("a-refused"), temp_dir("merged-refused"));
    simulate(&whole);
    shard_of(&whole, &[1, 2], &a);
    let output = merge(&[&whole, &a], &merged);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("vehicle 1 is in both"), "{stderr}");
    let mut other = read_json(&a.join("summary.json"));
    other["mission"] = "tour".into();
    let b = temp_dir("b-refused");
    shard_of(&whole, &[3], &b);
    std::fs::write(
        b.join("summary.json"),
        serde_json::to_string(&{
            let mut s = read_json(&b.join("summary.json"));
            s["mission"] = other["mission"].clone();
            s
        })
        .unwrap(),
    )
    .unwrap();
    let output = merge(&[&a, &b], &merged);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success() && stderr.contains("mission tour") && stderr.contains("not shards of one flight"),
        "{stderr}"
    );
    assert!(!merged.join("summary.json").exists(), "nothing written on a refusal");
    for dir in [whole, a, b, merged] {
        let _ = std::fs::remove_dir_all(dir);
    }
}
