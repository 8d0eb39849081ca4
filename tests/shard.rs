//! `fly --shard K/N`, the real binary, two processes on loopback (config/paper.toml's three
//! vehicles in two shards, each with its own built-in SITL, in real time): both complete from
//! one start (skew measured: at most one 1 ms tick apart, plus 1 ms of scheduling), the second shard's vehicle flies the whole
//! formation's slot, and `formation status --once` shows all three vehicles in the mission
//! from both shards; a shard alone refuses before arming, naming the other's locator; a shard
//! killed mid-flight puts the other's vehicles in HOLD within 0.2 s; a pause and a resume asked
//! of shard 1 ramp both shards' mission clocks from the same flight time (their starts on the
//! system clock within 5 ms), and the merged shape error stays within three times the
//! unpaused flight's, while a landing is refused. Refused before any
//! network step: a mission without `[cluster]`, N not the endpoints' count, and `--shard` in a
//! build without the feature. Run with `cargo test --features cluster --test shard`.

#[path = "common/scratch.rs"]
mod scratch;

use std::process::Command;

/// `fly ARGS…`'s exit status and stderr.
fn fly(args: &[&str]) -> (Option<i32>, String) {
    let output = Command::new(env!("CARGO_BIN_EXE_formation")).arg("fly").args(args).output().unwrap();
    (output.status.code(), String::from_utf8_lossy(&output.stderr).into_owned())
}

const PAPER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml");

#[cfg(not(feature = "cluster"))]
#[test]
fn a_build_without_the_cluster_layer_refuses_shards() {
    let (code, err) = fly(&[PAPER, "--sitl", "--shard", "1/2"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("--shard 1/2: this formation was built without the cargo feature `cluster`"), "{err}");
}

#[cfg(feature = "cluster")]
mod shards {
    use super::*;
    use std::fs::File;
    use std::path::{Path, PathBuf};
    use std::process::{Child, ExitStatus, Stdio};
    use std::sync::Mutex;
    use std::time::{Duration, Instant, SystemTime};

    use crate::scratch::Scratch;

    #[test]
    fn shards_the_mission_does_not_name_are_refused_before_any_network_step() {
        let (code, err) = fly(&[PAPER, "--sitl", "--shard", "1/2"]);
        assert_eq!(code, Some(1), "{err}");
        assert!(err.contains("--shard 1/2: ") && err.contains("has no [cluster] section"), "{err}");
        let dir = Scratch::temp("shard-count");
        let (mission, _) = mission(&dir, "");
        let (code, err) = fly(&[mission.to_str().unwrap(), "--sitl", "--shard", "1/3"]);
        assert_eq!(code, Some(1), "{err}");
        assert!(err.contains("N = 3 but the mission's cluster.endpoints names 2 shards"), "{err}");
        let (code, err) = fly(&[mission.to_str().unwrap(), "--sitl", "--shard", "3/2"]);
        assert_eq!(code, Some(1), "{err}");
        assert!(err.contains("K = 3: shards are numbered from 1 to N = 2"), "{err}");
    }

    /// One real-time flight of two shards at a time: the machine's cores are the loops'.
    static FLIGHTS: Mutex<()> = Mutex::new(());

    fn free_port() -> u16 {
        std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
    }

    /// The paper mission with a `[cluster]` of two shards on free loopback ports, and those.
    fn mission(dir: &Path, extra: &str) -> (PathBuf, [String; 2]) {
        let paper = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml")).unwrap();
        let endpoints = [format!("tcp/127.0.0.1:{}", free_port()), format!("tcp/127.0.0.1:{}", free_port())];
        let cluster = format!("\n[cluster]\nendpoints = [\"{}\", \"{}\"]\n{extra}\n", endpoints[0], endpoints[1]);
        let path = dir.join("mission.toml");
        std::fs::write(&path, paper + &cluster).unwrap();
        (path, endpoints)
    }

    /// `fly --sitl --shard K/2` into `dir/oK`, its stdout and stderr in `dir/K.out`, `dir/K.err`.
    fn shard(dir: &Path, mission: &Path, k: u32) -> Child {
        Command::new(env!("CARGO_BIN_EXE_formation"))
            .args(["fly", mission.to_str().unwrap(), "--sitl", "--no-report", "--shard", &format!("{k}/2"), "--out"])
            .arg(dir.join(format!("o{k}")))
            .stdout(Stdio::from(File::create(dir.join(format!("{k}.out"))).unwrap()))
            .stderr(Stdio::from(File::create(dir.join(format!("{k}.err"))).unwrap()))
            .spawn()
            .expect("the binary runs")
    }

    fn read(dir: &Path, name: &str) -> String {
        std::fs::read_to_string(dir.join(name)).unwrap_or_default()
    }

    fn wait_exit(child: &mut Child, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                return status;
            }
            if Instant::now() >= deadline {
                let _ = child.kill();
                panic!("a shard did not exit within {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn wait_for(dir: &Path, name: &str, text: &str, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while !read(dir, name).contains(text) {
            assert!(Instant::now() < deadline, "{name} did not show {text:?} within {timeout:?}:\n{}", read(dir, name));
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The final position `(x, y, z)` the summary table prints for `vehicle`.
    fn final_position(stdout: &str, vehicle: &str) -> [f64; 3] {
        let line = stdout.lines().find(|l| l.split_whitespace().next() == Some(vehicle)).expect("the vehicle's row");
        let inside = &line[line.find('(').unwrap() + 1..line.find(')').unwrap()];
        let v: Vec<f64> = inside.split(',').map(|x| x.trim().parse().unwrap()).collect();
        [v[0], v[1], v[2]]
    }

    fn json(dir: &Path, name: &str) -> serde_json::Value {
        serde_json::from_str(&read(dir, name)).unwrap_or_else(|e| panic!("{name}: {e}"))
    }

    #[test]
    fn two_shards_fly_the_paper_formation_from_one_start() {
        let _one = FLIGHTS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let dir = Scratch::temp("shard-fly");
        let (mission, _) = mission(&dir, "");
        let (mut first, mut second) = (shard(&dir, &mission, 1), shard(&dir, &mission, 2));
        wait_for(&dir, "1.err", "formation::daemon: mission ", Duration::from_secs(60));
        wait_for(&dir, "2.err", "formation::daemon: mission ", Duration::from_secs(60));
        let status = Command::new(env!("CARGO_BIN_EXE_formation"))
            .args(["status", mission.to_str().unwrap(), "--once", "--timeout", "5"])
            .output()
            .unwrap();
        let table = String::from_utf8_lossy(&status.stdout).into_owned();
        assert!(status.status.success(), "{table}{}", String::from_utf8_lossy(&status.stderr));
        let rows: Vec<Vec<&str>> = table.lines().skip(1).take(3).map(|l| l.split_whitespace().collect()).collect();
        for (row, (shard, vehicle)) in rows.iter().zip([("1", "1"), ("1", "2"), ("2", "3")]) {
            assert_eq!((row[0], row[1], row[2], row[3]), (shard, vehicle, "mission", "OFFBOARD"), "{table}");
            let error_mm: f64 = row[5].parse().unwrap();
            assert!(error_mm < 50.0, "{table}");
        }
        let shape = table.lines().last().unwrap();
        assert!(
            shape.starts_with("shape error across shards (pair distances against the last leg's shape): "),
            "{table}"
        );
        let (a, b) = (wait_exit(&mut first, Duration::from_secs(90)), wait_exit(&mut second, Duration::from_secs(90)));
        assert!(a.success() && b.success(), "{a} {b}:\n{}\n{}", read(&dir, "1.err"), read(&dir, "2.err"));
        let (one, two) = (json(&dir, "o1/shard.json"), json(&dir, "o2/shard.json"));
        let skew_ms = one["start_skew_ms"].as_f64().expect("the start skew");
        // Each shard starts at its own loop's first tick after the epoch, and the two loops'
        // 1 ms grids have unrelated phases: up to one period apart, plus scheduling.
        assert!((0.0..=2.0).contains(&skew_ms), "start skew {skew_ms} ms");
        assert_eq!(one["started_unix_ns"], two["started_unix_ns"], "both shards saw the same starts");
        assert_eq!(one["epoch_unix_ns"], two["epoch_unix_ns"]);
        assert_eq!(two["vehicles"], serde_json::json!(["3"]));
        let (out1, out2) = (read(&dir, "1.out"), read(&dir, "2.out"));
        assert!(out1.contains(&format!("start skew across 2 shards: {skew_ms:.3} ms")), "{out1}");
        // Shard 1's shape error is of its two vehicles; vehicle 3 ends at the whole formation's
        // slot: [4, 6, 10] + (-2, 0, 0), which only the shared anchor gives it.
        let shape = out1.lines().find(|l| l.starts_with("shape error")).expect("shard 1's shape error");
        assert!(shape.contains("max") && shape.contains("mm"), "{shape}");
        let end = final_position(&out2, "3");
        for (got, want) in end.iter().zip([2.0, 6.0, 10.0]) {
            assert!((got - want).abs() < 0.01, "vehicle 3 ends at {end:?}");
        }
    }

    /// `formation ctl RUN_DIR WORD`'s stdout (the flight's answer line).
    fn ctl(run_dir: &Path, word: &str) -> String {
        let output = Command::new(env!("CARGO_BIN_EXE_formation")).arg("ctl").arg(run_dir).arg(word).output().unwrap();
        String::from_utf8_lossy(&output.stdout).into_owned()
    }

    /// Asks `status` of the flight in `run_dir` until its answer satisfies `reached`.
    fn wait_status(run_dir: &Path, reached: impl Fn(&str) -> bool, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let line = ctl(run_dir, "status");
            if reached(&line) {
                return line;
            }
            assert!(Instant::now() < deadline, "{} did not reach it within {timeout:?}: {line}", run_dir.display());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The flight time a `status` answer gives (`..., t = 5.012 s, ...`).
    fn status_t_s(line: &str) -> Option<f64> {
        let after = &line[line.find(", t = ")? + 6..];
        after.split_whitespace().next()?.parse().ok()
    }

    /// The merged shape error across two shards of the unpaused two-shard real-time flight of
    /// the paper mission (docs/CLUSTER.md, "A sharded flight against the one-process flight").
    const UNPAUSED_SHAPE_ERROR_MAX_M: f64 = 0.944e-3;

    #[test]
    fn a_pause_asked_of_one_shard_ramps_every_shards_clock_from_one_instant() {
        let _one = FLIGHTS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let dir = Scratch::temp("shard-pause");
        let (mission, _) = mission(&dir, "");
        let (mut first, mut second) = (shard(&dir, &mission, 1), shard(&dir, &mission, 2));
        let (o1, o2) = (dir.join("o1"), dir.join("o2"));
        let at_5_s = |line: &str| status_t_s(line).is_some_and(|t| t >= 5.0);
        wait_status(&o1, at_5_s, Duration::from_secs(90));
        let paused = ctl(&o1, "pause");
        assert!(paused.starts_with("ACCEPTED: pausing: ") && paused.contains("in every shard"), "{paused}");
        for run_dir in [&o1, &o2] {
            wait_status(run_dir, |line| line.contains("(paused)"), Duration::from_secs(15));
        }
        let resumed = ctl(&o1, "resume");
        assert!(resumed.starts_with("ACCEPTED: resuming: "), "{resumed}");
        let refused = ctl(&o2, "land");
        assert!(refused.starts_with("DENIED: land is not flown by a sharded formation"), "{refused}");
        let (a, b) = (wait_exit(&mut first, Duration::from_secs(90)), wait_exit(&mut second, Duration::from_secs(90)));
        assert!(a.success() && b.success(), "{a} {b}:\n{}\n{}", read(&dir, "1.err"), read(&dir, "2.err"));

        let (outcome1, outcome2) = (json(&dir, "o1/outcome.json"), json(&dir, "o2/outcome.json"));
        let words = |outcome: &serde_json::Value, source: &str| -> Vec<(String, f64)> {
            let commands = outcome["commands"].as_array().unwrap().iter();
            let mine = commands.filter(|c| c["source"] == source && c["verdict"] == "ACCEPTED");
            mine.map(|c| (c["command"].as_str().unwrap().to_owned(), c["applies_at_s"].as_f64().unwrap())).collect()
        };
        let asked = words(&outcome1, "the shell (formation ctl)");
        assert_eq!(asked, words(&outcome2, "shard 1"), "both shards record the same commands at the same instants");
        assert_eq!(asked.iter().map(|(w, _)| w.as_str()).collect::<Vec<_>>(), ["pause", "resume"]);
        let (ramps1, ramps2) =
            (outcome1["clock_ramps"].as_array().unwrap(), outcome2["clock_ramps"].as_array().unwrap());
        assert_eq!(ramps1, ramps2, "the same ramps of the mission clock in both shards");
        assert_eq!(ramps1.len(), 2);
        for (ramp, (word, at_s)) in ramps1.iter().zip(&asked) {
            assert_eq!(ramp["start_s"].as_f64(), Some(*at_s), "{word}: the ramp starts at the agreed instant");
        }
        // The ramps' starts on each shard's system clock: its first mission tick + start_s.
        let (shard1, shard2) = (json(&dir, "o1/shard.json"), json(&dir, "o2/shard.json"));
        assert_eq!(shard1["started_unix_ns"], shard2["started_unix_ns"], "both shards saw the same starts");
        let started = |shard: &serde_json::Value, k: &str| shard["started_unix_ns"][k].as_i64().unwrap();
        let start_skew_ms = (started(&shard1, "1") - started(&shard1, "2")) as f64 * 1e-6;
        for ((word, at_s), ramp) in asked.iter().zip(ramps1) {
            let on_clock = |k: &str| started(&shard1, k) as f64 * 1e-9 + ramp["start_s"].as_f64().unwrap();
            let skew_ms = (on_clock("1") - on_clock("2")) * 1e3;
            let length_s = ramp["duration_s"].as_f64().unwrap();
            eprintln!(
                "{word} at t = {at_s:.4} s over {length_s:.3} s: ramp starts {skew_ms:+.3} ms apart across the shards \
                 (start skew {start_skew_ms:+.3} ms)"
            );
            assert!(skew_ms.abs() <= 5.0, "{word}: ramp starts {skew_ms} ms apart");
        }
        // How far ahead of its instant shard 2 heard each command (COMMAND_LEAD_MS less the way).
        let err2 = read(&dir, "2.err");
        let heard: Vec<&str> = err2.lines().filter(|l| l.contains("ms before its instant")).collect();
        assert_eq!(heard.len(), 2, "shard 2 heard both in time:\n{err2}");
        for line in heard {
            eprintln!("{}", &line[line.find("shard 1's").unwrap()..]);
        }

        let merged = dir.join("merged");
        let report = Command::new(env!("CARGO_BIN_EXE_formation"))
            .args(["report", "--merge"])
            .args([&o1, &o2])
            .arg("--out")
            .arg(&merged)
            .output()
            .unwrap();
        assert!(report.status.success(), "{}", String::from_utf8_lossy(&report.stderr));
        let summary = json(&merged, "summary.json");
        let (max_m, rms_m) =
            (summary["shape_error_max_m"].as_f64().unwrap(), summary["shape_error_rms_m"].as_f64().unwrap());
        eprintln!("merged shape error, paused and resumed: max {:.3} mm, rms {:.3} mm", max_m * 1e3, rms_m * 1e3);
        // 1.2 to 1.9 times the unpaused figure in seven runs on this shared machine: the 2.5 s
        // ramps add some tracking lag; three times leaves room for a loaded machine's.
        assert!(max_m <= 3.0 * UNPAUSED_SHAPE_ERROR_MAX_M, "merged shape error {max_m} m");
    }

    #[test]
    fn a_shard_alone_refuses_before_arming_naming_the_other() {
        let dir = Scratch::temp("shard-alone");
        let (mission, endpoints) = mission(&dir, "ready_timeout_s = 1");
        let mut alone = shard(&dir, &mission, 1);
        let status = wait_exit(&mut alone, Duration::from_secs(60));
        let err = read(&dir, "1.err");
        assert_eq!(status.code(), Some(2), "{err}");
        assert!(err.contains("refused before arming anything"), "{err}");
        assert!(err.contains(&format!("shard 2 ({}) not heard from within 1.0 s", endpoints[1])), "{err}");
        assert!(!err.contains("lifecycle step=\"arming\""), "{err}");
    }

    /// The seconds of the day (UTC) of a log line's timestamp, `2026-12-22T14:44:37.406890Z`.
    fn log_seconds(line: &str) -> f64 {
        let time = line.split_whitespace().next().unwrap();
        let clock = &time[time.find('T').unwrap() + 1..time.len() - 1];
        let parts: Vec<f64> = clock.split(':').map(|p| p.parse().unwrap()).collect();
        parts[0] * 3600.0 + parts[1] * 60.0 + parts[2]
    }

    #[test]
    fn a_killed_shard_holds_the_others_vehicles_within_0_2_s() {
        let _one = FLIGHTS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let dir = Scratch::temp("shard-kill");
        let (mission, _) = mission(&dir, "on_shard_lost = \"hold-all\"");
        let (mut first, mut second) = (shard(&dir, &mission, 1), shard(&dir, &mission, 2));
        wait_for(&dir, "2.err", "formation::daemon: mission ", Duration::from_secs(60));
        second.kill().unwrap(); // SIGKILL
        let killed = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).unwrap().as_secs_f64() % 86_400.0;
        let _ = second.wait();
        let status = wait_exit(&mut first, Duration::from_secs(60));
        let err = read(&dir, "1.err");
        assert!(!status.success(), "{err}");
        assert!(err.contains("shard 2 lost (cluster.on_shard_lost = \"hold-all\")"), "{err}");
        let held = err.lines().find(|l| l.contains("hold: vehicle 1 accepted, vehicle 2 accepted")).expect(&err);
        let after_s = log_seconds(held) - killed;
        eprintln!("from the kill to every vehicle of shard 1 in HOLD: {:.1} ms", after_s * 1e3);
        assert!((0.0..0.2).contains(&after_s), "held {after_s} s after the kill");
    }
}
