//! `fly --shard K/N`, the real binary, two processes on loopback (config/paper.toml's three
//! vehicles in two shards, each with its own built-in SITL, in real time): both complete from
//! one start (skew measured: at most one 1 ms tick apart, plus 1 ms of scheduling), the second shard's vehicle flies the whole
//! formation's slot, and `formation status --once` shows all three vehicles in the mission
//! from both shards; a shard alone refuses before arming, naming the other's locator; a shard
//! killed mid-flight puts the other's vehicles in HOLD within 0.2 s. Refused before any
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
