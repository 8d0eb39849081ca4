//! The shipped world files (config/worlds/) load and say what their comments say, every
//! shipped mission accepts them, the command line refuses a bad one naming the file once, and
//! `study --worlds` flies every cell in every world.

use std::path::{Path, PathBuf};

use formation::mission::Mission;
use formation::world_file;
use formation_physics::world::Turbulence;
use nalgebra::Vector3;

fn worlds_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config").join("worlds")
}

fn shipped(name: &str) -> formation_physics::world::World {
    world_file::load(&worlds_dir().join(name)).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn every_shipped_world_loads_against_every_shipped_mission() {
    let missions: Vec<Mission> = ["paper.toml", "short.toml", "square.toml", "px4-pair.toml"]
        .iter()
        .map(|m| Mission::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config").join(m)).unwrap())
        .collect();
    let mut count = 0;
    for entry in std::fs::read_dir(worlds_dir()).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            for mission in &missions {
                let ids: Vec<u8> = mission.vehicles.iter().map(|v| v.id).collect();
                let world = world_file::load_for(Some(&path), &ids).unwrap_or_else(|e| panic!("{e}"));
                assert!(!world.is_exact(), "{} changes nothing", path.display());
            }
            count += 1;
        }
    }
    assert_eq!(count, 6, "mocap, outdoor, heavy, light, battery_low and updraft");
}

#[test]
fn battery_low_is_a_27_mah_4s_pack_on_exact_vehicles_in_still_air() {
    let world = shipped("battery_low.toml");
    let battery = world.default.battery.as_ref().expect("a battery");
    assert_eq!((battery.capacity_mah, battery.cells, battery.internal_resistance_ohm), (27.0, 4, 0.02));
    assert!(world.default.truth.is_exact() && world.default.sensors.is_exact() && world.wind.is_still());
    assert!(world.vehicles.is_empty());
}

#[test]
fn updraft_is_one_vertical_gust_on_exact_vehicles() {
    let world = shipped("updraft.toml");
    assert!(world.default.truth.is_exact() && world.default.sensors.is_exact() && world.default.battery.is_none());
    assert!(!world.wind.is_still(), "a gust");
    assert!(world.vehicles.is_empty());
}

#[test]
fn mocap_is_exact_vehicles_in_still_air_with_motion_capture_noise() {
    let world = shipped("mocap.toml");
    assert!(world.default.truth.is_exact() && world.wind.is_still() && world.default.battery.is_none());
    let sensors = &world.default.sensors;
    assert_eq!(sensors.position_noise_m, 0.0005);
    assert_eq!(sensors.velocity_noise_mps, 0.005);
    assert_eq!(sensors.attitude_noise_deg, 0.1);
    assert_eq!(sensors.rate_noise_radps, 0.01);
    assert_eq!(sensors.estimator_delay_ms, 2.0);
}

#[test]
fn outdoor_is_rtk_in_an_east_wind_with_a_heavier_vehicle() {
    let world = shipped("outdoor.toml");
    let sensors = &world.default.sensors;
    assert_eq!((sensors.position_noise_m, sensors.velocity_noise_mps), (0.01, 0.02));
    assert_eq!((sensors.attitude_noise_deg, sensors.rate_noise_radps, sensors.estimator_delay_ms), (0.5, 0.02, 10.0));
    assert_eq!(world.wind.mean_mps, Vector3::new(5.0, 0.0, 0.0));
    assert_eq!(world.wind.turbulence, Turbulence::Moderate);
    assert_eq!(world.wind.gusts.len(), 1);
    assert_eq!((world.wind.gusts[0].at_s, world.wind.gusts[0].duration_s), (6.0, 2.0));
    assert_eq!(world.wind.gusts[0].peak_mps, Vector3::new(4.0, 0.0, 0.0));
    let truth = &world.default.truth;
    assert_eq!((truth.mass_factor, truth.inertia_factor), (1.15, Vector3::repeat(1.25)));
    assert_eq!(truth.rotor_time_constant_s, Some(0.020));
    assert_eq!(truth.rotor_efficiency, [1.0, 1.0, 1.0, 1.0, 1.0, 0.9]);
}

#[test]
fn heavy_and_light_differ_only_in_mass() {
    let (heavy, light) = (shipped("heavy.toml"), shipped("light.toml"));
    assert_eq!(heavy.default.truth.mass_factor, 1.2);
    assert_eq!(light.default.truth.mass_factor, 0.8);
    assert!(heavy.default.sensors.is_exact() && heavy.wind.is_still());
    let mut heavier_light = light.clone();
    heavier_light.default.truth.mass_factor = 1.2;
    assert_eq!(heavier_light, heavy);
    let truth = &heavy.default.truth;
    assert_eq!((truth.inertia_factor, truth.rotor_max_thrust_n), (Vector3::repeat(1.3), Some(5.5)));
    assert_eq!(truth.rotor_time_constant_s, Some(0.025));
    assert_eq!(truth.rotor_efficiency.iter().filter(|e| **e == 0.9).count(), 1);
}

/// `formation simulate` on the short mission with `--world world` (nothing is flown: each
/// world here is refused before the run starts).
fn simulate_with_world(world: &Path) -> std::process::Output {
    let mission = Path::new(env!("CARGO_MANIFEST_DIR")).join("config").join("short.toml");
    let out = std::env::temp_dir().join(format!("formation-world-file-cli-{}", std::process::id()));
    std::process::Command::new(env!("CARGO_BIN_EXE_formation"))
        .args(["simulate".as_ref(), mission.as_os_str(), "--no-trace".as_ref(), "--out".as_ref(), out.as_os_str()])
        .arg("--world")
        .arg(world)
        .output()
        .expect("binary runs")
}

#[test]
fn the_command_line_refuses_a_bad_world_file_naming_it_the_key_and_the_vehicle() {
    let dir = std::env::temp_dir().join(format!("formation-world-file-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cases = [
        ("typo.toml", "[vehicle]\nmass_factr = 1.1\n", "unknown field `mass_factr`, expected one of `mass_factor`"),
        ("range.toml", "[sensors]\nestimator_delay_ms = -1.0\n", "`sensors.estimator_delay_ms` = -1"),
        ("nine.toml", "[[vehicles]]\nid = 9\n", "names vehicle 9; the mission's vehicles are 1, 2, 3"),
    ];
    for (name, text, expected) in cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let result = simulate_with_world(&path);
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert!(!result.status.success(), "{name} accepted");
        assert!(stderr.contains(expected), "{name}: {stderr:?} lacks {expected:?}");
        assert_eq!(stderr.matches(&*path.display().to_string()).count(), 1, "{name}: path once in {stderr:?}");
    }
    let missing = simulate_with_world(&dir.join("absent.toml"));
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert!(!missing.status.success());
    assert_eq!(stderr.matches("No such file or directory").count(), 1, "the OS error once: {stderr:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The binary with `args`, ready to run.
fn formation(args: &[&std::ffi::OsStr]) -> std::process::Command {
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_formation"));
    command.args(args);
    command
}

/// Runs `command`, asserting success.
fn succeeds(mut command: std::process::Command) {
    let result = command.output().expect("binary runs");
    assert!(result.status.success(), "{command:?}: {}", String::from_utf8_lossy(&result.stderr));
}

#[test]
fn study_flies_each_cell_in_each_world_and_its_exact_rows_are_the_study_without_worlds() {
    let short = Path::new(env!("CARGO_MANIFEST_DIR")).join("config").join("short.toml");
    let mocap = worlds_dir().join("mocap.toml");
    let dir = std::env::temp_dir().join(format!("formation-world-file-study-{}", std::process::id()));
    let (plain, worlds, single) = (dir.join("plain"), dir.join("worlds"), dir.join("single"));
    let study = |out: &Path, worlds: Option<&str>| {
        let mut command = formation(&["study".as_ref(), short.as_os_str()]);
        command.args(["--guidance", "discrete-gsmc", "--rates-hz", "250,100", "--latencies-ms", "0", "--out"]).arg(out);
        if let Some(list) = worlds {
            command.args(["--worlds", list]);
        }
        succeeds(command);
        std::fs::read_to_string(out.join("study.csv")).unwrap()
    };
    let without = study(&plain, None);
    let with = study(&worlds, Some(&format!("exact,{}", mocap.display())));
    let (header, rows) = (with.lines().next().unwrap(), with.lines().skip(1).collect::<Vec<_>>());
    assert_eq!(rows.len(), 4, "2 cells × 2 worlds:\n{with}");
    assert_eq!(Some(header.strip_prefix("world,").unwrap()), without.lines().next());
    let exact: Vec<&str> = rows.iter().filter_map(|r| r.strip_prefix("exact,")).collect();
    assert_eq!(exact, without.lines().skip(1).collect::<Vec<_>>(), "the exact world is the study without worlds");
    // In the mocap world the study's shape error is the true one simulate reports.
    let mocap_250 = rows.iter().find(|r| r.starts_with("mocap,discrete-gsmc,250,")).expect("a mocap row");
    let shape: f64 = mocap_250.split(',').nth(6).unwrap().parse().unwrap();
    let mut simulate = formation(&["simulate".as_ref(), short.as_os_str(), "--world".as_ref(), mocap.as_os_str()]);
    simulate.args(["--guidance", "discrete-gsmc", "--rate-hz", "250", "--no-trace", "--out"]).arg(&single);
    succeeds(simulate);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(single.join("summary.json")).unwrap()).unwrap();
    assert_eq!(Some(shape), summary["true_shape_error_max_m"].as_f64());
    assert_ne!(Some(shape), summary["shape_error_max_m"].as_f64(), "the estimates' noise shows in the seen one");
    for file in ["study-discrete-gsmc-exact.png", "study-discrete-gsmc-mocap.png"] {
        assert!(worlds.join(file).metadata().is_ok_and(|m| m.len() > 100), "{file}");
    }
    let md = std::fs::read_to_string(worlds.join("study.md")).unwrap();
    assert!(md.contains("## World `mocap`, jitter 0 ms, loss 0 %"), "{md}");
    // Two worlds named alike would share their rows and figures.
    let twin = dir.join("mocap.toml");
    std::fs::write(&twin, "").unwrap();
    let twins = format!("{},{}", mocap.display(), twin.display());
    let result = formation(&["study".as_ref(), short.as_os_str(), "--worlds".as_ref(), twins.as_ref()])
        .arg("--out")
        .arg(dir.join("twins"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(!result.status.success() && stderr.contains("two worlds are named \"mocap\""), "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn study_over_mavlink_reports_the_true_shape_error_of_a_world_with_sensors() {
    let short = Path::new(env!("CARGO_MANIFEST_DIR")).join("config").join("short.toml");
    let mocap = worlds_dir().join("mocap.toml");
    let out = std::env::temp_dir().join(format!("formation-world-file-mavlink-{}", std::process::id()));
    let mut command = formation(&["study".as_ref(), short.as_os_str(), "--worlds".as_ref(), mocap.as_os_str()]);
    command.args([
        "--over-mavlink",
        "--guidance",
        "discrete-gsmc",
        "--rates-hz",
        "250",
        "--latencies-ms",
        "0",
        "--out",
    ]);
    command.arg(&out);
    succeeds(command);
    let csv = std::fs::read_to_string(out.join("study.csv")).unwrap();
    let row = csv.lines().nth(1).expect("one row");
    assert!(row.starts_with("mocap,discrete-gsmc,250,0,0,0,") && row.ends_with("\"mission completed\""), "{row}");
    let shape: f64 = row.split(',').nth(6).unwrap().parse().unwrap();
    let flight = out.join("flights").join("mocap-discrete-gsmc-250hz-0ms-j0ms-l0").join("summary.json");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(flight).unwrap()).unwrap();
    assert_eq!(Some(shape), summary["true_shape_error_max_m"].as_f64(), "the SITL's truth, not the estimates");
    assert_ne!(Some(shape), summary["shape_error_max_m"].as_f64());
    std::fs::remove_dir_all(&out).unwrap();
}
