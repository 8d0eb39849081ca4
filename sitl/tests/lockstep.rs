//! Lockstep over real UDP: a client that answers every ODOMETRY sample with setpoints stamped
//! with the sample's time flies two vehicles twice, and the two telemetry traces are
//! bit-identical, with a perfect link and with seeded link faults. Each vehicle's frames come
//! numbered in order (gaps where the faults lost one), and a heartbeat ends every hold.

mod common;

use std::collections::BTreeMap;
use std::time::Duration;

use common::*;
use formation_sitl::disturbance::Disturbance;
use formation_sitl::faults::LinkFaults;
use formation_sitl::world::{start, LockstepConfig, SimPacing, WorldStats};
use mavlink::dialects::common::{MavCmd, MavMessage};
use nalgebra::Vector6;

/// One ODOMETRY sample as bits: (system id, time_usec) → position, quaternion, velocity, rates.
type Trace = BTreeMap<(u32, u64), [u32; 13]>;

const GUIDANCE_PERIOD_US: u64 = 10_000;

/// What one vehicle's frames showed the client, in arrival order.
#[derive(Debug, Default)]
struct Arrivals {
    newest_sequence: Option<u8>,
    /// The numbers received, by number (a copy repeats one).
    seen: Vec<bool>,
    /// Numbers skipped (frames the fault layer lost).
    gaps: u64,
    /// Frames numbered behind the newest that are no copy: a frame overtook them.
    late: u64,
    heartbeat_since_sample: bool,
    /// Samples after the first that held time, with no heartbeat since the sample before:
    /// a hold left open.
    samples_without_heartbeat: Vec<u64>,
}

impl Arrivals {
    /// `received`; `new_sample`: an ODOMETRY of `time_us` the client had not seen.
    fn note(&mut self, received: &Received, new_sample: Option<u64>) {
        let sequence = received.header.sequence;
        self.seen.resize(256, false);
        match self.newest_sequence.map(|newest| sequence.wrapping_sub(newest)) {
            Some(0) | None => {}
            Some(ahead) if ahead < 128 => {
                self.gaps += u64::from(ahead - 1);
                for skipped in 1..ahead {
                    self.seen[usize::from(sequence.wrapping_sub(skipped))] = false;
                }
            }
            Some(_) if self.seen[usize::from(sequence)] => {}
            Some(_) => self.late += 1,
        }
        if self.newest_sequence.is_none_or(|newest| sequence.wrapping_sub(newest) < 128) {
            self.newest_sequence = Some(sequence);
        }
        self.seen[usize::from(sequence)] = true;
        if matches!(received.message, MavMessage::HEARTBEAT(_)) {
            self.heartbeat_since_sample = true;
        }
        if let Some(time_us) = new_sample {
            // The clock's first tick (t = 0) answers the start's samples and holds nothing.
            if time_us > GUIDANCE_PERIOD_US && !self.heartbeat_since_sample {
                self.samples_without_heartbeat.push(time_us);
            }
            self.heartbeat_since_sample = false;
        }
    }
}
const END_US: u64 = 4_000_000;

fn command_long_to(target_system: u8, command: MavCmd, params: [f32; 7]) -> MavMessage {
    command_long(target_system, command, params, 0)
}

async fn fly(link_faults: LinkFaults) -> (Trace, WorldStats) {
    let mut config = config(2);
    config.pacing = SimPacing::Lockstep(LockstepConfig::default());
    config.link_faults = link_faults;
    // Forces only: a PD-only vehicle cannot hold the paper's torques (MATH.md section 5), and
    // a time-dependent disturbance shows that the clock is the same in both runs.
    config.disturbance = Disturbance::Cosine {
        amplitude: Vector6::new(-0.3, 0.25, -0.2, 0.0, 0.0, 0.0),
        angular_frequency_radps: 1.0,
        phase_step_rad: std::f64::consts::FRAC_PI_2,
    };
    let world = start(config).await.expect("world starts");
    let addresses = world.addresses.clone();
    let mut client = Client::connect(addresses[0], 1).await;

    // Before the clock starts: become a peer, get ODOMETRY at the guidance period. Retried
    // until acknowledged (the faulty link loses some); time stands still meanwhile.
    for (i, address) in addresses.iter().enumerate() {
        let system = i as u8 + 1;
        let mut acknowledged = false;
        for _ in 0..20 {
            client.send_to(*address, &companion_heartbeat()).await;
            let command = command_long_to(
                system,
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [331.0, GUIDANCE_PERIOD_US as f32, NAN, NAN, NAN, NAN, NAN],
            );
            client.send_to(*address, &command).await;
            let ack = client
                .wait_for(Duration::from_millis(300), |r| match &r.message {
                    MavMessage::COMMAND_ACK(a) if r.header.system_id == u32::from(system) => Some(a.result),
                    _ => None,
                })
                .await;
            if ack.is_some() {
                acknowledged = true;
                break;
            }
        }
        assert!(acknowledged, "vehicle {system} acknowledges 511");
    }
    assert_eq!(world.sim_time_s(), 0.0, "the clock waits for the setpoints");

    // The first setpoints start the clock.
    let spawn_east = [0.0f32, 3.0];
    for (i, address) in addresses.iter().enumerate() {
        let system = i as u8 + 1;
        client.send_to(*address, &position_setpoint(system, 0, [0.0, spawn_east[i], 0.0])).await;
        client.send_to(*address, &attitude_setpoint(system, 0, [1.0, 0.0, 0.0, 0.0])).await;
    }

    let mut trace = Trace::new();
    let mut last: [Option<u64>; 2] = [None, None];
    let mut arrivals: [Arrivals; 2] = Default::default();
    while last.iter().any(|t| t.is_none_or(|t| t < END_US)) {
        let received =
            client.wait_for(Duration::from_secs(5), |r| Some(r.clone())).await.expect("telemetry keeps coming");
        let system = received.header.system_id;
        let index = (system - 1) as usize;
        let sample = match &received.message {
            MavMessage::ODOMETRY(o) => Some(o.time_usec),
            _ => None,
        };
        // Answer each sample once: duplicates, late (reordered) copies and keepalive repeats
        // are ignored, as LOCKSTEP.md asks.
        let new_sample = sample.is_some_and(|t| last[index].is_none_or(|last| t > last));
        arrivals[index].note(&received, sample.filter(|_| new_sample));
        let (MavMessage::ODOMETRY(o), true) = (&received.message, new_sample) else {
            continue;
        };
        last[index] = Some(o.time_usec);
        let bits =
            [o.x, o.y, o.z, o.q[0], o.q[1], o.q[2], o.q[3], o.vx, o.vy, o.vz, o.rollspeed, o.pitchspeed, o.yawspeed]
                .map(f32::to_bits);
        trace.insert((system, o.time_usec), bits);
        let t = o.time_usec;
        let address = addresses[index];
        let target = system as u8;
        // Commands before the tick's setpoints, so they act on this tick. Sent three times
        // (idempotent) so a lossy link still gets them through, deterministically.
        let command = |cmd, params| command_long_to(target, cmd, params);
        if [300_000, 400_000, 500_000].contains(&t) {
            let arm = command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ARM);
            client.send_to(address, &arm).await;
        }
        if [1_200_000, 1_300_000, 1_400_000].contains(&t) {
            let offboard = command(MavCmd::MAV_CMD_DO_SET_MODE, OFFBOARD);
            client.send_to(address, &offboard).await;
        }
        let t_s = t as f64 * 1e-6;
        let east = spawn_east[index] + (0.5 * t_s.sin()) as f32;
        let stamp = (t / 1000) as u32;
        client.send_to(address, &position_setpoint(target, stamp, [0.0, east, -1.5])).await;
        // Yaw 0.3 rad in NED, w ≥ 0.
        client.send_to(address, &attitude_setpoint(target, stamp, [0.15f32.cos(), 0.0, 0.0, 0.15f32.sin()])).await;
    }
    world.shutdown();
    let stats = world.join().await.expect("clean end");
    for (vehicle, seen) in arrivals.iter().enumerate() {
        assert!(seen.late == 0 && seen.samples_without_heartbeat.is_empty(), "vehicle {}: {seen:?}", vehicle + 1);
        let lost = stats.vehicles[vehicle].outbound.lost + stats.vehicles[vehicle].outbound.link_down;
        assert_eq!(seen.gaps > 0, lost > 0, "vehicle {}: {seen:?}, {lost} lost", vehicle + 1);
    }
    (trace, stats)
}

fn check_flight(trace: &Trace, stats: &WorldStats) {
    for vehicle in &stats.vehicles {
        assert_eq!(vehicle.lockstep_stalls, 0, "no barrier timed out: {vehicle:?}");
    }
    for system in [1, 2] {
        let ((_, t), bits) = trace.range((system, 0)..(system, u64::MAX)).next_back().expect("samples");
        let up = -f32::from_bits(bits[2]);
        assert!(*t >= END_US && up > 0.8, "vehicle {system} flew: {up} m at {t} µs");
        assert!(trace.range((system, 0)..(system, u64::MAX)).all(|((_, t), _)| t % GUIDANCE_PERIOD_US == 0));
    }
}

#[tokio::test]
async fn lockstep_traces_are_bit_identical() {
    let (first, stats) = fly(LinkFaults::default()).await;
    check_flight(&first, &stats);
    assert_eq!(first.len(), 2 * (END_US / GUIDANCE_PERIOD_US + 1) as usize, "every sample arrived");
    let (second, _) = fly(LinkFaults::default()).await;
    assert!(first == second, "two lockstep runs differ");
}

#[tokio::test]
async fn lockstep_traces_are_bit_identical_with_seeded_link_faults() {
    let faults = LinkFaults {
        loss_probability: 0.02,
        latency_ms: 3.0,
        jitter_ms: 2.0,
        duplicate_probability: 0.02,
        reorder_probability: 0.02,
        seed: 11,
    };
    let (first, stats) = fly(faults).await;
    check_flight(&first, &stats);
    let link = &stats.vehicles[0];
    assert!(link.outbound.lost > 0 && link.outbound.duplicated > 0 && link.inbound.reordered > 0, "{link:?}");
    let (second, _) = fly(faults).await;
    assert!(first == second, "two lockstep runs with the same seed differ");
    let (perfect, _) = fly(LinkFaults::default()).await;
    assert!(first != perfect, "the faults change the flight");
}
