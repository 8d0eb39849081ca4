//! The operator in the loop, over `formation ctl`'s socket in the run directory, in lockstep
//! with the built-in SITL: config/tour.toml paused at t = 4 s and resumed 5 s later, paused
//! again in its rigid turn and resumed (every vehicle still while stopped, every leg's shape
//! within 5 mm, every pair distance within 2 mm of its reference's, done exactly the pauses'
//! length later than unpaused); landed by the operator mid-tour (every vehicle on the ground, no
//! two closer than the minimum separation, exit status 7 naming the operator); held.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use formation::daemon::{Ending, FlyOutcome};
use formation::record::TraceFormat;
use formation::sitl_world::SitlOptions;
use nalgebra::Vector3;

use crate::common;

/// How long the operator waits for the flight's socket, and for each instant, wall clock.
const PATIENCE: Duration = Duration::from_secs(90);

/// One `formation ctl` exchange: `word` in, the answer line out.
fn ask(socket: &Path, word: &str) -> std::io::Result<String> {
    let mut stream = UnixStream::connect(socket)?;
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    stream.write_all(format!("{word}\n").as_bytes())?;
    let mut line = String::new();
    BufReader::new(stream).read_line(&mut line)?;
    Ok(line.trim_end().to_owned())
}

/// The flight time in a `status` answer (`..., t = 4.001 s, ...`), once the mission runs.
fn flight_time_s(status: &str) -> Option<f64> {
    let rest = status.split(", t = ").nth(1)?;
    rest.split(' ').next()?.parse().ok()
}

/// An operator who sends each `(t_s, word)` once the flight's mission time reaches `t_s`
/// (asking `status` in between): the answers, in order.
fn operate(run_dir: PathBuf, script: Vec<(f64, &'static str)>) -> std::thread::JoinHandle<Vec<String>> {
    std::thread::spawn(move || {
        let socket = run_dir.join(formation::daemon::ctl::CTL_SOCKET);
        let mut answers = Vec::new();
        for (at_s, word) in script {
            let since = Instant::now();
            loop {
                assert!(since.elapsed() < PATIENCE, "the flight never reached t = {at_s} s");
                if let Some(t_s) = ask(&socket, "status").ok().as_deref().and_then(flight_time_s) {
                    if t_s >= at_s {
                        break;
                    }
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            answers.push(ask(&socket, word).unwrap_or_else(|e| format!("no answer: {e}")));
        }
        answers
    })
}

/// The built-in SITL in lockstep in the world `name` of config/worlds/ for `mission`'s vehicles.
fn lockstep_in(mission: &formation::mission::Mission, name: &str) -> SitlOptions {
    let ids: Vec<u8> = mission.vehicles.iter().map(|v| v.id).collect();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/worlds").join(name);
    let world = formation::world_file::load_for(Some(&path), &ids).unwrap();
    SitlOptions { lockstep: true, world, ..SitlOptions::ephemeral() }
}

/// Where `common::fly` puts the run of `test`.
fn run_dir(test: &str) -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{test}-{}", std::process::id()))
}

/// config/tour.toml flown in lockstep by `common::fly` as `test` (a CSV trace), with an
/// operator sending `script` ([`operate`]): the flight and the operator's answers.
fn fly_operated(test: &str, script: Vec<(f64, &'static str)>) -> (common::Flown, Vec<String>) {
    let mission = common::mission("tour.toml");
    let operator = operate(run_dir(test), script);
    let sitl = SitlOptions { lockstep: true, ..SitlOptions::ephemeral() };
    let flown = common::fly(&mission, sitl, |o| o.trace_format = TraceFormat::Csv, |_| {}, test);
    let answers = operator.join().expect("the operator");
    eprintln!("{answers:?}\n{}", flown.report.outcome);
    (flown, answers)
}

/// The ramp length in an answer (`... over 1.23 s ...`), s.
fn ramp_s(answer: &str) -> f64 {
    let rest = answer.split(" over ").nth(1).unwrap_or_else(|| panic!("no ramp in {answer:?}"));
    rest.split(' ').next().and_then(|s| s.parse().ok()).unwrap_or_else(|| panic!("no ramp in {answer:?}"))
}

/// One row of a CSV trace: its time, its vehicle's measured and reference positions and its
/// measured speed.
struct Row {
    t_s: f64,
    position_m: Vector3<f64>,
    reference_m: Vector3<f64>,
    speed_mps: f64,
}

fn read_rows(path: &Path) -> Vec<Row> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let column = |name: &str| header.iter().position(|c| *c == name).unwrap_or_else(|| panic!("no column {name}"));
    let [t, x, y, z, rx, ry, rz, vx, vy, vz] =
        ["t_s", "x_m", "y_m", "z_m", "ref_x_m", "ref_y_m", "ref_z_m", "vx_mps", "vy_mps", "vz_mps"].map(column);
    lines
        .map(|line| {
            let cells: Vec<f64> = line.split(',').map(|c| c.parse().unwrap_or(f64::NAN)).collect();
            Row {
                t_s: cells[t],
                position_m: Vector3::new(cells[x], cells[y], cells[z]),
                reference_m: Vector3::new(cells[rx], cells[ry], cells[rz]),
                speed_mps: Vector3::new(cells[vx], cells[vy], cells[vz]).norm(),
            }
        })
        .collect()
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The flight time of each accepted command of `outcome.json` but `status`, in order.
fn command_times_s(outcome: &serde_json::Value) -> Vec<(String, f64)> {
    let commands = outcome["commands"].as_array().unwrap_or_else(|| panic!("no commands in {outcome}"));
    commands
        .iter()
        .filter(|c| c["command"] != "status")
        .map(|c| {
            assert_eq!(c["verdict"], "ACCEPTED", "{c}");
            assert_eq!(c["source"], "the shell (formation ctl)", "{c}");
            (c["command"].as_str().unwrap().to_owned(), c["t_s"].as_f64().expect("a flight time"))
        })
        .collect()
}

#[test]
fn a_paused_tour_stands_still_holds_its_shape_and_ends_the_pauses_later() {
    let _alone = common::alone();
    let mission = common::mission("tour.toml");
    let script = vec![(4.0, "pause"), (9.0, "resume"), (14.0, "pause"), (19.0, "resume")];
    let (flown, answers) = fly_operated("fly-operator-pause", script);
    assert!(answers.iter().all(|a| a.starts_with("ACCEPTED: ")), "{answers:?}");
    assert!(matches!(flown.report.outcome, FlyOutcome::Completed { .. }), "{}", flown.report.outcome);
    assert!(flown.vehicles.iter().all(|v| v.landed && !v.armed), "every vehicle landed");

    let out = &flown.report.out_dir;
    let times = command_times_s(&json(&out.join("outcome.json")));
    let words: Vec<&str> = times.iter().map(|(w, _)| w.as_str()).collect();
    assert_eq!(words, ["pause", "resume", "pause", "resume"]);
    let rows = read_rows(&out.join("trace.csv"));
    let stopped = |(from, to): (f64, f64), ramp: f64| rows.iter().filter(move |r| r.t_s >= from + ramp && r.t_s < to);
    for (pair, answer) in times.chunks(2).zip(answers.iter().step_by(2)) {
        let (window, ramp) = ((pair[0].1, pair[1].1), ramp_s(answer));
        let fastest = stopped(window, ramp).map(|r| r.speed_mps).fold(0.0, f64::max);
        eprintln!(
            "paused {:.3}–{:.3} s (ramp {ramp:.2} s): fastest vehicle {:.2} mm/s",
            window.0,
            window.1,
            fastest * 1e3
        );
        assert!(stopped(window, ramp).count() > 1000, "rows while stopped in {window:?}");
        assert!(fastest <= 0.02, "a vehicle at {fastest} m/s while paused");
    }
    // Each ramp started at the loop's first tick after its command.
    let ramps = json(&out.join("outcome.json"))["clock_ramps"].as_array().cloned().expect("clock_ramps");
    assert_eq!(ramps.len(), 4, "{ramps:?}");
    let start_s = |k: usize| ramps[k]["start_s"].as_f64().unwrap();
    for (k, (_, t_s)) in times.iter().enumerate() {
        assert!(start_s(k) >= *t_s && start_s(k) - t_s < 0.2, "ramp {k} at {} s for a command at {t_s} s", start_s(k));
    }
    // Each pause and its resume delay by `t_r − t_p + (T_r − T_p)/2` (MATH.md 4.2).
    let length_s = |k: usize| ramps[k]["duration_s"].as_f64().unwrap();
    let delay_s: f64 =
        [(0, 1), (2, 3)].iter().map(|&(p, r)| start_s(r) - start_s(p) + 0.5 * (length_s(r) - length_s(p))).sum();
    let end_s = rows.last().expect("rows").t_s;
    let unpaused_end_s = mission.fly.duration_s + mission.fly.hold_s;
    eprintln!("trace ends at {end_s:.3} s: {unpaused_end_s} s unpaused + {delay_s:.3} s paused");
    assert!((end_s - (unpaused_end_s + delay_s)).abs() <= 2e-3, "{end_s} s, expected {unpaused_end_s} + {delay_s}");

    let summary = json(&out.join("summary.json"));
    assert_eq!(summary["clock_ramps"].as_array(), Some(&ramps), "summary.json re-times the legs as outcome.json");
    for leg in summary["legs"].as_array().expect("legs") {
        let max_m = leg["shape_error_max_m"].as_f64().unwrap_or_else(|| panic!("{leg}"));
        eprintln!("leg {}: shape error max {:.3} mm", leg["index"], max_m * 1e3);
        assert!(max_m <= 5e-3, "{leg}");
    }
    // Every pair distance flown within 2 mm of its reference's, the rigid turn and its pause
    // included.
    let vehicles = mission.vehicles.len();
    let worst_m = rows
        .chunks(vehicles)
        .flat_map(|step| {
            (0..vehicles).flat_map(move |i| {
                (i + 1..vehicles).map(move |j| {
                    let flown = (step[i].position_m - step[j].position_m).norm();
                    let planned = (step[i].reference_m - step[j].reference_m).norm();
                    (flown - planned).abs()
                })
            })
        })
        .fold(0.0, f64::max);
    eprintln!("pair distances within {:.3} mm of the reference's", worst_m * 1e3);
    assert!(worst_m <= 2e-3, "a pair distance {worst_m} m off its reference's");
}

#[test]
fn the_operator_lands_the_tour_mid_turn_and_the_exit_status_says_so() {
    let _alone = common::alone();
    let mission = common::mission("tour.toml");
    let (flown, answers) = fly_operated("fly-operator-land", vec![(12.0, "land")]);
    assert!(answers[0].starts_with("ACCEPTED: landing"), "{answers:?}");
    let outcome = &flown.report.outcome;
    assert!(matches!(outcome, FlyOutcome::Ended { how: Ending::Landed, .. }), "{outcome}");
    assert!(outcome.to_string().starts_with("landed by the operator (the shell (formation ctl))"), "{outcome}");
    assert_eq!(flown.report.exit_code(), 7);
    let record = json(&flown.report.out_dir.join("outcome.json"));
    assert_eq!((record["outcome"].as_str(), record["exit_status"].as_u64()), (Some("ended"), Some(7)), "{record}");
    let min_m = mission.safety.min_separation_m;
    for (k, a) in flown.vehicles.iter().enumerate() {
        assert!(a.landed && !a.armed, "vehicle {} landed {}, armed {}", a.system_id, a.landed, a.armed);
        for b in &flown.vehicles[k + 1..] {
            let apart_m = (a.state.position_m - b.state.position_m).norm();
            assert!(apart_m >= min_m, "vehicles {} and {} {apart_m} m apart on the ground", a.system_id, b.system_id);
        }
    }
}

#[test]
fn an_emptying_battery_lands_the_tour_at_its_bound_and_the_exit_status_names_the_failsafe() {
    let _alone = common::alone();
    let mut mission = common::mission("tour.toml");
    mission.safety.min_battery_percent = Some(30.0);
    mission.fly.on_low_battery = formation::mission::FailsafeAction::Land;
    let sitl = lockstep_in(&mission, "battery_low.toml");
    let flown = common::fly(&mission, sitl, |_| {}, |_| {}, "fly-operator-battery");
    let outcome = &flown.report.outcome;
    eprintln!("{outcome}");
    assert!(matches!(outcome, FlyOutcome::Ended { how: Ending::Landed, .. }), "{outcome}");
    let text = outcome.to_string();
    assert!(text.starts_with("landed by a failsafe: vehicle "), "{text}");
    assert!(text.contains("below safety.min_battery_percent = 30"), "{text}");
    assert_eq!(flown.report.exit_code(), 8);
    let record = json(&flown.report.out_dir.join("outcome.json"));
    let asked = &record["commands"][0];
    assert_eq!((asked["source"].as_str(), asked["command"].as_str()), (Some("a failsafe"), Some("land")), "{record}");
    // The pack falls through 30 % about 13 s into the tour (config/worlds/battery_low.toml),
    // held there a second before it counts.
    let at_s = asked["t_s"].as_f64().unwrap();
    assert!((10.0..18.0).contains(&at_s), "triggered at {at_s} s");
    assert!(flown.vehicles.iter().all(|v| v.landed && !v.armed), "every vehicle landed");
}

#[test]
fn the_operator_returns_the_tour_from_its_crossing_to_the_start_poses() {
    let _alone = common::alone();
    let mission = common::mission("tour.toml");
    let (flown, answers) = fly_operated("fly-operator-return", vec![(12.0, "return")]);
    assert!(answers[0].starts_with("ACCEPTED: returning"), "{answers:?}");
    assert!(
        matches!(flown.report.outcome, FlyOutcome::Ended { how: Ending::Returned, .. }),
        "{}",
        flown.report.outcome
    );
    assert_eq!(flown.report.exit_code(), 7);
    let tolerance_m = mission.fly.initial_tolerance_m;
    for (v, spec) in flown.vehicles.iter().zip(&mission.vehicles) {
        assert!(v.landed && !v.armed, "vehicle {} landed {}, armed {}", v.system_id, v.landed, v.armed);
        let home_m = (v.state.position_m - spec.initial_position_m).norm();
        eprintln!("vehicle {} landed {:.1} mm from its start", v.system_id, home_m * 1e3);
        assert!(home_m <= tolerance_m, "vehicle {} {home_m} m from its start", v.system_id);
    }
}

#[test]
fn next_ends_the_takeoff_where_the_formation_stopped_and_flies_the_rest_of_the_tour() {
    let _alone = common::alone();
    let mission = common::mission("tour.toml");
    let (flown, answers) = fly_operated("fly-operator-next", vec![(3.0, "next")]);
    assert!(answers[0].starts_with("ACCEPTED: leg 1: the formation stops"), "{answers:?}");
    assert!(matches!(flown.report.outcome, FlyOutcome::Completed { .. }), "{}", flown.report.outcome);
    let summary = flown.report.summary.as_ref().expect("a summary");
    // The square reached as planned, whatever the skip.
    let planned = mission.references(&formation::shaper::expected_starts(&mission.vehicles));
    for ((got, reference), id) in summary.final_position_m.iter().zip(&planned).zip(1..) {
        let off_m = (Vector3::from(*got) - reference.final_position_m()).norm();
        eprintln!("vehicle {id} ends {:.2} mm from its place in the square", off_m * 1e3);
        assert!(off_m <= 0.01, "vehicle {id} ends {off_m} m from its place in the square");
    }
    let summary = json(&flown.report.out_dir.join("summary.json"));
    for leg in &summary["legs"].as_array().expect("legs")[1..] {
        let max_m = leg["shape_error_max_m"].as_f64().unwrap_or_else(|| panic!("{leg}"));
        eprintln!("leg {}: shape error max {:.3} mm", leg["index"], max_m * 1e3);
        assert!(max_m <= 5e-3, "{leg}");
    }
    assert!(flown.vehicles.iter().all(|v| v.landed && !v.armed), "every vehicle landed");
}

/// `land` at 20 instants spread over the tour (takeoff, crossing, turn, square, hold): every
/// vehicle on the ground, no two closer than the minimum separation there, the exit status 7.
/// About 3 minutes of lockstep flights: run by hand (`cargo test --test fly -- --ignored
/// operator::landing`).
#[test]
#[ignore]
fn landing_from_twenty_instants_of_the_tour() {
    let _alone = common::alone();
    let mission = common::mission("tour.toml");
    let min_m = mission.safety.min_separation_m;
    for k in 0..20 {
        let at_s = 0.5 + 1.35 * f64::from(k);
        let (flown, answers) = fly_operated(&format!("fly-operator-land-{k}"), vec![(at_s, "land")]);
        let closest_m = flown
            .vehicles
            .iter()
            .enumerate()
            .flat_map(|(i, a)| {
                flown.vehicles[i + 1..].iter().map(move |b| (a.state.position_m - b.state.position_m).norm())
            })
            .fold(f64::INFINITY, f64::min);
        eprintln!(
            "land at {at_s:.2} s: {} | {}; closest on the ground {closest_m:.3} m",
            answers[0], flown.report.outcome
        );
        assert!(answers[0].starts_with("ACCEPTED: landing"), "{answers:?}");
        assert_eq!(flown.report.exit_code(), 7, "{}", flown.report.outcome);
        assert!(flown.vehicles.iter().all(|v| v.landed && !v.armed), "every vehicle landed");
        assert!(closest_m >= min_m, "two vehicles {closest_m} m apart on the ground");
    }
}

#[test]
fn an_updraft_out_of_the_fence_lands_the_tour_and_the_exit_status_names_the_geofence() {
    let _alone = common::alone();
    let mut mission = common::mission("tour.toml");
    // The ceiling 3 cm above the tour's 5 m: its reference is certified inside, the updraft
    // (config/worlds/updraft.toml) lifts the vehicles out.
    let Some(formation::mission::Geofence::Box { max_m, .. }) = mission.limits.geofence.as_mut() else {
        panic!("the tour's geofence is a box")
    };
    max_m.z = 5.03;
    mission.limits.max_altitude_m = Some(5.02);
    mission.fly.on_geofence = formation::mission::FailsafeAction::Land;
    assert_eq!(formation::check::certify(&mission), Ok(()), "the reference keeps the fence");
    let sitl = lockstep_in(&mission, "updraft.toml");
    let flown = common::fly(&mission, sitl, |_| {}, |_| {}, "fly-operator-geofence");
    let text = flown.report.outcome.to_string();
    eprintln!("{text}");
    assert!(matches!(flown.report.outcome, FlyOutcome::Ended { how: Ending::Landed, .. }), "{text}");
    assert!(text.starts_with("landed by a failsafe: vehicle "), "{text}");
    assert!(text.contains("outside limits.geofence") && text.contains("(fly.on_geofence = \"land\")"), "{text}");
    assert_eq!(flown.report.exit_code(), 8);
    assert!(flown.vehicles.iter().all(|v| v.landed && !v.armed), "every vehicle landed");
}

#[test]
fn the_operator_returns_the_tour_from_its_square_in_layers() {
    let _alone = common::alone();
    let mission = common::mission("tour.toml");
    let (flown, answers) = fly_operated("fly-operator-return-layers", vec![(26.0, "return")]);
    assert!(answers[0].starts_with("ACCEPTED: returning") && answers[0].contains("in layers"), "{answers:?}");
    assert!(
        matches!(flown.report.outcome, FlyOutcome::Ended { how: Ending::Returned, .. }),
        "{}",
        flown.report.outcome
    );
    let min_m = mission.safety.min_separation_m;
    let summary = json(&flown.report.out_dir.join("summary.json"));
    // The trace runs to the end of the way back: its closest pair is the flight's.
    let rows = read_rows(&flown.report.out_dir.join("trace.csv"));
    let vehicles = mission.vehicles.len();
    let closest_m = rows
        .chunks(vehicles)
        .flat_map(|step| {
            (0..vehicles)
                .flat_map(move |i| (i + 1..vehicles).map(move |j| (step[i].position_m - step[j].position_m).norm()))
        })
        .fold(f64::INFINITY, f64::min);
    eprintln!(
        "closest pair over the flight and the way back {closest_m:.3} m; summary {}",
        summary["min_separation_m"]
    );
    assert!(closest_m >= min_m, "{closest_m} m");
    for (v, spec) in flown.vehicles.iter().zip(&mission.vehicles) {
        let home_m = (v.state.position_m - spec.initial_position_m).norm();
        assert!(
            v.landed && !v.armed && home_m <= mission.fly.initial_tolerance_m,
            "vehicle {} {home_m} m",
            v.system_id
        );
    }
}

#[test]
fn hold_from_the_shell_holds_every_vehicle_where_it_is_and_ends_the_flight() {
    let _alone = common::alone();
    let (flown, answers) = fly_operated("fly-operator-hold", vec![(5.0, "hold")]);
    assert!(answers[0].starts_with("ACCEPTED: every vehicle to HOLD"), "{answers:?}");
    let outcome = &flown.report.outcome;
    assert!(matches!(outcome, FlyOutcome::Ended { how: Ending::Held, .. }), "{outcome}");
    assert!(outcome.to_string().starts_with("held by the operator (the shell (formation ctl))"), "{outcome}");
    assert_eq!(flown.report.exit_code(), 7);
    for v in &flown.vehicles {
        assert_eq!(v.mode, formation_sitl::autopilot::FlightMode::Hold, "vehicle {}", v.system_id);
        assert!(v.armed && !v.landed, "vehicle {} armed {} landed {}", v.system_id, v.armed, v.landed);
    }
}
