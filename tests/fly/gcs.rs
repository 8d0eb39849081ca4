//! `fly --gcs`: a ground station's socket (real UDP, an ephemeral port) sees, during a
//! lockstep flight of the paper mission, every vehicle's heartbeat and telemetry under the
//! vehicle's own ids, decimated to the GCS rate; the companion's heartbeat; the lifecycle's
//! STATUSTEXT lines; NAMED_VALUE_FLOAT shape errors bounded by the summary's; and
//! MISSION_CURRENT with the one leg of the mission, active; and a ground station that pauses
//! config/tour.toml at 4 s and resumes it 5 s later with COMMAND_LONG, acknowledged.

use std::collections::{BTreeMap, BTreeSet};
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use formation::daemon::FlyOutcome;
use formation::link::codec::decode_datagram;
use formation::sitl_world::SitlOptions;
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, MissionState, COMMAND_LONG_DATA};

use crate::common;

/// What the ground station heard.
#[derive(Debug, Default)]
pub(crate) struct Heard {
    /// (system id, component id) of every HEARTBEAT.
    heartbeats: BTreeSet<(u32, u8)>,
    /// STATUSTEXT lines of the companion (single-chunk ones and first chunks).
    pub(crate) texts: Vec<String>,
    /// `shape_err` values, m.
    shape_err: Vec<f32>,
    /// `s_abs_N` names seen.
    sliding_names: BTreeSet<String>,
    /// Frames per (system id, message name).
    frames: BTreeMap<(u32, &'static str), u64>,
    /// The companion's MISSION_CURRENT: (seq, total, mission_state).
    mission_current: Vec<(u16, u16, MissionState)>,
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).trim_end_matches('\0').to_owned()
}

/// A ground station on `socket`: what it heard, once `stop` is set and a read has timed out.
pub(crate) fn listen(socket: UdpSocket, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<Heard> {
    socket.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
    std::thread::spawn(move || {
        let mut heard = Heard::default();
        let mut buffer = vec![0u8; 65_536];
        // After `stop`, one more read that times out: everything sent is in.
        loop {
            match socket.recv_from(&mut buffer) {
                Ok((n, _)) => {
                    decode_datagram(&buffer[..n], |frame| {
                        let system = frame.header.system_id;
                        let Ok(message) = frame.message else { return };
                        *heard.frames.entry((system, mavlink::Message::message_name(&message))).or_default() += 1;
                        match message {
                            MavMessage::HEARTBEAT(_) => {
                                heard.heartbeats.insert((system, frame.header.component_id));
                            }
                            MavMessage::STATUSTEXT(d) if system == 245 => heard.texts.push(text(d.text.as_slice())),
                            MavMessage::MISSION_CURRENT(d) if system == 245 => {
                                heard.mission_current.push((d.seq, d.total, d.mission_state))
                            }
                            MavMessage::NAMED_VALUE_FLOAT(d) => match text(d.name.as_slice()).as_str() {
                                "shape_err" => heard.shape_err.push(d.value),
                                name => {
                                    heard.sliding_names.insert(name.to_owned());
                                }
                            },
                            _ => {}
                        }
                    });
                }
                Err(_) if stop.load(Ordering::SeqCst) => return heard,
                Err(_) => {}
            }
        }
    })
}

#[test]
fn a_ground_station_sees_every_vehicle_the_companion_its_lines_and_the_shape_error() {
    let _alone = common::alone();
    let mut mission = common::mission("paper.toml");
    mission.fly.duration_s = 6.0;
    mission.fly.hold_s = 0.5;
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    let gcs_address = gcs.local_addr().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let listener = listen(gcs, stop.clone());
    let rate_hz = 20.0;
    let started = Instant::now();

    let sitl = SitlOptions { lockstep: true, ..SitlOptions::ephemeral() };
    let flown = common::fly(
        &mission,
        sitl,
        |o| {
            o.gcs = vec![gcs_address];
            o.gcs_rate_hz = rate_hz;
        },
        |_| {},
        "fly-gcs",
    );
    let elapsed_s = started.elapsed().as_secs_f64();
    stop.store(true, Ordering::SeqCst);
    let heard = listener.join().unwrap();

    assert!(matches!(flown.report.outcome, FlyOutcome::Completed { .. }), "{}", flown.report.outcome);
    let expected: BTreeSet<(u32, u8)> = [(1, 1), (2, 1), (3, 1), (245, 191)].into();
    assert_eq!(heard.heartbeats, expected, "heartbeats of the vehicles and the companion");
    for line in ["formation: discovery", "discovery done: 3 vehicles", "armed: every vehicle OFFBOARD and armed"] {
        assert!(heard.texts.iter().any(|t| t == line), "{line:?} not in {:?}", heard.texts);
    }
    let started_at = heard.texts.iter().position(|t| t.starts_with("mission started"));
    let completed_at = heard.texts.iter().position(|t| t == "mission completed");
    assert!(started_at.is_some() && started_at < completed_at, "{:?}", heard.texts);
    assert_eq!(heard.sliding_names, ["s_abs_1", "s_abs_2", "s_abs_3"].iter().map(|s| s.to_string()).collect());

    // Telemetry forwarded as received, decimated: at most one ODOMETRY per period per vehicle.
    for vehicle in 1..=3 {
        let odometry = heard.frames.get(&(vehicle, "ODOMETRY")).copied().unwrap_or(0);
        assert!(odometry >= 1, "vehicle {vehicle}: no ODOMETRY forwarded: {:?}", heard.frames);
        assert!(
            odometry as f64 <= rate_hz * elapsed_s + 1.0,
            "vehicle {vehicle}: {odometry} ODOMETRY in {elapsed_s:.1} s at {rate_hz} Hz"
        );
        assert!(heard.frames.contains_key(&(vehicle, "GLOBAL_POSITION_INT")), "{:?}", heard.frames);
    }
    let gcs_counts = flown.report.links.gcs.expect("links.json has the GCS counts");
    assert_eq!(gcs_counts.dropped, 0, "{gcs_counts:?}");
    assert_eq!((gcs_counts.commands.received, gcs_counts.commands.malformed), (0, 0), "{gcs_counts:?}");

    // MISSION_CURRENT from the mission's start: leg 0 of 1, active, then complete at most.
    let current = &heard.mission_current;
    assert!(current.contains(&(0, 1, MissionState::MISSION_STATE_ACTIVE)), "{current:?}");
    let complete = (0, 1, MissionState::MISSION_STATE_COMPLETE);
    assert!(current.iter().all(|c| *c == (0, 1, MissionState::MISSION_STATE_ACTIVE) || *c == complete), "{current:?}");

    // The live shape error is the summary's, sampled.
    let summary_max_m = flown.report.summary.as_ref().and_then(|s| s.shape_error_max_m).expect("a shape error");
    let heard_max_m = heard.shape_err.iter().copied().fold(0.0_f32, f32::max) as f64;
    assert!(!heard.shape_err.is_empty(), "no shape_err received");
    eprintln!("shape_err: {} values, max {heard_max_m:.6} m; summary max {summary_max_m:.6} m", heard.shape_err.len());
    // Every value is one of the loop's (f32, within 1 %); sampled at 20 Hz of wall time over a
    // lockstep flight of about 2 s, the largest heard was 71 % of the largest of all ticks.
    assert!(heard_max_m <= summary_max_m * 1.01 + 1e-6, "heard {heard_max_m} m > summary {summary_max_m} m");
    assert!(heard_max_m >= 0.2 * summary_max_m, "heard at most {heard_max_m} m, summary {summary_max_m} m");
}

/// What the commanding ground station saw: each COMMAND_ACK (command, result) and whether a
/// MISSION_CURRENT said PAUSED.
#[derive(Debug, Default)]
struct Commanded {
    acks: Vec<(MavCmd, MavResult)>,
    paused_seen: bool,
}

/// A ground station on `socket` that, once the companion says the mission started, sends
/// COMMAND_LONG DO_PAUSE_CONTINUE 0 when vehicle 1's forwarded ODOMETRY is `pause_s` into the
/// mission and 1 at `resume_s` (vehicle time, so lockstep-exact to the forwarding rate), each
/// to the address the companion's frames come from, until `stop`.
fn command(
    socket: UdpSocket,
    (pause_s, resume_s): (f64, f64),
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<Commanded> {
    socket.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
    std::thread::spawn(move || {
        let mut seen = Commanded::default();
        let (mut started, mut start_us, mut sent, mut sequence) = (false, None, 0, 0u8);
        let mut buffer = vec![0u8; 65_536];
        let station = formation::link::codec::Identity { system_id: 255, component_id: 190 };
        while !stop.load(Ordering::SeqCst) {
            let Ok((n, from)) = socket.recv_from(&mut buffer) else { continue };
            let mut due = None;
            decode_datagram(&buffer[..n], |frame| {
                let Ok(message) = frame.message else { return };
                match message {
                    MavMessage::STATUSTEXT(d) if text(d.text.as_slice()).starts_with("mission started") => {
                        started = true
                    }
                    MavMessage::ODOMETRY(d) if started && frame.header.system_id == 1 => {
                        let since_s = (d.time_usec - *start_us.get_or_insert(d.time_usec)) as f64 * 1e-6;
                        if (sent == 0 && since_s >= pause_s) || (sent == 1 && since_s >= resume_s) {
                            due = Some(if sent == 0 { 0.0 } else { 1.0 });
                        }
                    }
                    MavMessage::COMMAND_ACK(d) => seen.acks.push((d.command, d.result)),
                    MavMessage::MISSION_CURRENT(d) => {
                        seen.paused_seen |= d.mission_state == MissionState::MISSION_STATE_PAUSED
                    }
                    _ => {}
                }
            });
            if let Some(param1) = due {
                let pause = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    param1,
                    command: MavCmd::MAV_CMD_DO_PAUSE_CONTINUE,
                    target_system: 245,
                    target_component: 191,
                    ..COMMAND_LONG_DATA::default()
                });
                let mut bytes = Vec::new();
                sequence = sequence.wrapping_add(1);
                formation::link::codec::encode_into(&mut bytes, station, sequence, &pause);
                socket.send_to(&bytes, from).unwrap();
                sent += 1;
            }
        }
        seen
    })
}

#[test]
fn a_ground_station_pauses_the_tour_at_4_s_and_resumes_it_5_s_later_in_lockstep() {
    let _alone = common::alone();
    let mission = common::mission("tour.toml");
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    let gcs_address = gcs.local_addr().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let station = command(gcs, (4.0, 9.0), stop.clone());
    let sitl = SitlOptions { lockstep: true, ..SitlOptions::ephemeral() };
    // The station times itself by the forwarded ODOMETRY: at 50 Hz, within 20 ms.
    let flown = common::fly(
        &mission,
        sitl,
        |o| {
            o.gcs = vec![gcs_address];
            o.gcs_rate_hz = 50.0;
        },
        |_| {},
        "fly-gcs-pause",
    );
    stop.store(true, Ordering::SeqCst);
    let seen = station.join().unwrap();
    eprintln!("{seen:?}\n{}", flown.report.outcome);
    let accepted = (MavCmd::MAV_CMD_DO_PAUSE_CONTINUE, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(seen.acks, [accepted, accepted], "{seen:?}");
    assert!(seen.paused_seen, "MISSION_CURRENT said PAUSED");
    assert!(matches!(flown.report.outcome, FlyOutcome::Completed { .. }), "{}", flown.report.outcome);
    let summary = flown.report.summary.as_ref().expect("a summary");
    let ramps = &summary.clock_ramps;
    assert_eq!(ramps.len(), 2, "{ramps:?}");
    eprintln!("{ramps:?}");
    // The simulation does not wait for a command: each ramp starts at the loop's first tick
    // after the dispatcher took it (its instant in outcome.json), which comes after the
    // station's instant by the forwarding period and the command's way through the network
    // task while the simulation runs on (measured 0.23–0.87 s of simulated time).
    let outcome: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(flown.report.out_dir.join("outcome.json")).unwrap()).unwrap();
    let commands = outcome["commands"].as_array().unwrap();
    let taken_s: Vec<f64> = commands.iter().map(|c| c["t_s"].as_f64().unwrap()).collect();
    for (ramp, taken_s) in ramps.iter().zip(&taken_s) {
        assert!(ramp.start_s >= *taken_s && ramp.start_s - taken_s < 0.2, "{ramps:?} {taken_s}");
    }
    assert!(ramps[0].start_s >= 4.0 && (ramps[1].start_s - ramps[0].start_s - 5.0).abs() < 1.5, "{ramps:?}");
    for leg in &summary.legs {
        let max_m = leg.shape_error_max_m.expect("samples in every leg");
        eprintln!("leg {}: shape error max {:.3} mm", leg.index, max_m * 1e3);
        assert!(max_m <= 5e-3, "leg {}: {max_m} m", leg.index);
    }
    let sources: Vec<&str> = commands.iter().map(|c| c["source"].as_str().unwrap()).collect();
    let station = format!("ground station {gcs_address}");
    assert_eq!(sources, [station.as_str(), station.as_str()]);
}
