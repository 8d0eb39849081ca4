//! The receive side of a link: the receive task, the control thread's busy poll, and what
//! one datagram does to the link, in named steps (signature, identity checks, telemetry,
//! COMMAND_ACKs, TIMESYNC). Both readers handle a datagram the same way; a sample older than
//! the one held is dropped, so the two cannot reorder the telemetry.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavCmd, MavMessage, MavResult};
use mavlink::{MAVLinkMessageRaw, MavHeader, Message};

use super::codec::{
    self, interpret, AttitudeSample, Identity, LocalPosition, StateSample, VehicleMessage, AUTOPILOT_COMPONENT_ID,
};
use super::delay::DelaySource;
use super::gate;
use super::shared::{LinkShared, TIMESYNC_OUTSTANDING};
use super::signing;
use super::socket::{receive_from, DATAGRAM_MAX};
use super::state::{IdentityProblem, LinkState, Received, SpoofingAlarm};
use super::stats::{self, Arrival};
use crate::sync::lock;

/// How far back a sample's time may jump and still be taken for a reordered datagram rather
/// than a vehicle that rebooted (its clock restarts at zero).
const REORDER_WINDOW_US: u64 = 1_000_000;

/// Who read a datagram: the link's receive task, or a busy poll on the control thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Reader {
    Task,
    Poll,
}

/// The receive task: every datagram of the link's socket, until the link is dropped.
pub(super) async fn receive_loop(shared: Arc<LinkShared>) {
    let mut buffer = vec![0u8; DATAGRAM_MAX];
    loop {
        match receive_from(&shared.socket, &mut buffer).await {
            Ok((length, from)) => handle_datagram(&shared, &buffer[..length], from, Instant::now(), Reader::Task),
            Err(_) => {
                lock(&shared.state).counters.receive_errors += 1;
                // Errors on an unconnected UDP socket are transient (e.g. ICMP); do not spin.
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        }
    }
}

/// Reads and handles every datagram already queued, on the calling thread (see
/// [`super::VehicleLink::poll_receive`]); returns how many.
pub(super) fn poll_receive(shared: &LinkShared, buffer: &mut [u8]) -> usize {
    let mut handled = 0;
    loop {
        match shared.direct.recv_from(buffer) {
            Ok((length, from)) => {
                handle_datagram(shared, &buffer[..length], from, Instant::now(), Reader::Poll);
                handled += 1;
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return handled,
            Err(_) => {
                lock(&shared.state).counters.receive_errors += 1;
                return handled;
            }
        }
    }
}

/// What a datagram leaves to do once the state lock is released: each touches another lock
/// (the peer, the ACK waiter, the telemetry signal) or the socket.
#[derive(Default)]
struct AfterDatagram {
    /// The autopilot was heard from for the first time, at the datagram's sender.
    learned_peer: bool,
    /// An ODOMETRY sample was taken: wake the control thread.
    odometry_arrived: bool,
    /// COMMAND_ACKs addressed to the companion.
    acks: Vec<(MavCmd, MavResult)>,
    /// Answers to the vehicle's TIMESYNC requests.
    replies: Vec<MavMessage>,
}

/// One received datagram: tlog, identity checks, telemetry, ACKs, TIMESYNC.
fn handle_datagram(shared: &LinkShared, bytes: &[u8], from: SocketAddr, now: Instant, reader: Reader) {
    let unix_us = shared.clock.unix_us(now);
    let mut after = AfterDatagram::default();
    {
        let mut state = lock(&shared.state);
        state.counters.datagrams_in += 1;
        state.counters.datagrams_polled += u64::from(reader == Reader::Poll);
        state.counters.bytes_in += bytes.len() as u64;
        codec::decode_datagram(bytes, |frame| {
            if let Some(tlog) = &shared.tlog {
                tlog.append(unix_us, [frame.bytes()]);
            }
            state.counters.frames_in += 1;
            if !authentic(shared, &mut state, &frame, unix_us) {
                state.counters.last_signing_drop_address = Some(from);
                return;
            }
            if state.autopilot_address.is_some_and(|vehicle| vehicle != from) {
                state.counters.foreign_frames += 1;
                state.counters.last_foreign_address = Some(from);
            }
            match sender(&mut state, &frame.header, shared.config.vehicle_id, from) {
                Sender::Other => return,
                Sender::NewAutopilot => after.learned_peer = true,
                Sender::Autopilot => {}
            }
            if !in_sequence(shared, &mut state, &frame, from) {
                return;
            }
            if let (Some(gcs), Ok(message)) = (&shared.gcs, &frame.message) {
                gcs.offer(message.message_id(), frame.bytes(), now);
            }
            let Ok(message) = frame.message else {
                state.counters.undecodable_frames += 1;
                return;
            };
            match interpret(&message) {
                Ok(message) => handle_message(shared, &mut state, message, now, &mut after),
                Err(rejection) => {
                    state.counters.rejected_telemetry += 1;
                    state.counters.last_rejection = Some(rejection.to_string());
                }
            }
        });
    }
    finish_datagram(shared, after, from);
}

/// Signing's verdict on `frame`, received at `unix_us`, counted; false when it is dropped.
/// Checked before anything else reads the frame, so a forged one cannot even record an
/// identity problem.
fn authentic(shared: &LinkShared, state: &mut LinkState, frame: &codec::Frame, unix_us: u64) -> bool {
    let Some(verifier) = &shared.verifier else {
        return true;
    };
    let verdict = lock(verifier).check(&frame.raw, signing::timestamp(unix_us));
    state.counters.signing.count(verdict)
}

/// The autopilot's `frame` from `from` to its sender's sequence: counted; a copy of a frame
/// already received is dropped (false), and a second sequence stream raises the link's
/// spoofing alarm (once).
fn in_sequence(shared: &LinkShared, state: &mut LinkState, frame: &codec::Frame, from: SocketAddr) -> bool {
    let checksum = match &frame.raw {
        MAVLinkMessageRaw::V1(raw) => raw.checksum(),
        MAVLinkMessageRaw::V2(raw) => raw.checksum(),
    };
    let sequence = &mut state.counters.autopilot_sequence;
    let arrival = sequence.record(frame.header.sequence, checksum);
    if let (Some(at_frame), None) = (sequence.second_stream_at_frame, state.spoofing) {
        let alarm = SpoofingAlarm { vehicle: shared.config.vehicle_id, from, local: shared.local_address, at_frame };
        tracing::error!(vehicle = alarm.vehicle, "{alarm}");
        state.spoofing = Some(alarm);
    }
    arrival != Arrival::Duplicate
}

/// Who sent a frame, as far as the link is concerned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sender {
    /// The vehicle's autopilot, heard from for the first time.
    NewAutopilot,
    /// The vehicle's autopilot, at the address it was first heard from.
    Autopilot,
    /// Another component of the vehicle (camera, gimbal), a stray sender, or one with an
    /// identity problem (recorded in `state`): the frame is ignored.
    Other,
}

/// The identity checks of one frame from `from`: an autopilot (component 1) must have the
/// link's vehicle id and always the same address; the first problem seen is recorded.
fn sender(state: &mut LinkState, header: &MavHeader, vehicle: u8, from: SocketAddr) -> Sender {
    let system_id = header.system_id;
    let from_autopilot = header.component_id == AUTOPILOT_COMPONENT_ID;
    if from_autopilot && system_id != u32::from(vehicle) {
        let system_id = u8::try_from(system_id).unwrap_or(u8::MAX);
        state.identity_problem.get_or_insert(IdentityProblem::UnexpectedSystem { system_id, from });
        return Sender::Other;
    }
    if !from_autopilot {
        return Sender::Other;
    }
    match state.autopilot_address {
        None => {
            state.autopilot_address = Some(from);
            Sender::NewAutopilot
        }
        Some(first) if first != from => {
            state.identity_problem.get_or_insert(IdentityProblem::Duplicate { first, second: from });
            Sender::Other
        }
        Some(_) => Sender::Autopilot,
    }
}

/// One message of the vehicle's autopilot.
fn handle_message(
    shared: &LinkShared,
    state: &mut LinkState,
    message: VehicleMessage,
    now: Instant,
    after: &mut AfterDatagram,
) {
    let identity = shared.config.identity;
    match message {
        VehicleMessage::Heartbeat(h) => state.heartbeat = Some(Received { value: h, at: now }),
        VehicleMessage::Odometry(sample) => take_odometry(shared, state, sample, now, after),
        VehicleMessage::PositionTarget { effect_ms, position_ned } => {
            if let Some(delay_us) = state.sent.delay_us(position_ned, u64::from(effect_ms) * 1000) {
                state.delay.observe(delay_us, DelaySource::Echo);
            }
        }
        VehicleMessage::LocalPosition(position) => take_local_position(shared, state, position, now),
        VehicleMessage::AttitudeQuaternion(attitude) => take_attitude(shared, state, attitude, now),
        VehicleMessage::CommandAck { command, result, target_system, target_component } => {
            if addressed_to(identity, target_system, target_component) {
                after.acks.push((command, result));
            }
        }
        VehicleMessage::Timesync { tc1: 0, ts1, .. } => {
            after.replies.push(codec::timesync_answer(shared.config.vehicle_id, shared.clock.ns(now), ts1));
        }
        // Matched by `ts1` alone: PX4 (v1.14-v1.16) leaves an answer's target bytes unset.
        VehicleMessage::Timesync { tc1, ts1, .. } => {
            if take_request(&shared.timesync_sent, ts1) {
                state.counters.timesync.record_answer(tc1, ts1, shared.clock.ns(now));
            } else {
                state.counters.timesync.unmatched();
            }
        }
        VehicleMessage::ParamValue(report) => {
            state.params.insert(report.name(), Received { value: Some(report), at: now });
        }
        VehicleMessage::ParamError { id, .. } => {
            state.params.insert(super::params::id_text(&id), Received { value: None, at: now });
        }
        VehicleMessage::AutopilotVersion { flight_sw_version, capabilities } => {
            state.autopilot_version = Some(Received { value: (flight_sw_version, capabilities), at: now });
        }
        VehicleMessage::SysStatus(report) => state.sys_status_battery = Some(Received { value: report, at: now }),
        VehicleMessage::BatteryStatus(report) => state.battery_status = Some(Received { value: report, at: now }),
        VehicleMessage::Other { .. } => {}
    }
}

/// An ODOMETRY sample: through the innovation gate (a rejection counted and the sample
/// dropped), then kept if newer than the last; without echoes, a TIMESYNC delay measurement.
fn take_odometry(
    shared: &LinkShared,
    state: &mut LinkState,
    sample: StateSample,
    now: Instant,
    after: &mut AfterDatagram,
) {
    if future_stamped(shared, state, "ODOMETRY", sample.time_us, now) {
        return;
    }
    let last = state.odometry.as_ref().map(|o| (o.value.time_us, &o.value.state, o.value.reset_counter));
    let verdict = match shared.config.gate {
        Some(g) => gate::check_with_resets(&g, last, sample.time_us, &sample.state, sample.reset_counter),
        None => Ok(None),
    };
    let reset = match verdict {
        Ok(reset) => reset,
        Err(rejection) => {
            state.counters.gated_in_a_row += 1;
            count_rejection(state, format_args!("ODOMETRY of {} µs: {rejection}", sample.time_us));
            return;
        }
    };
    let out_of_order = &mut state.counters.out_of_order_telemetry;
    if keep_newest(&mut state.odometry, sample, now, out_of_order) {
        state.counters.gated_in_a_row = 0;
        state.counters.odometry += 1;
        after.odometry_arrived = true;
        if let Some(jump) = reset {
            take_estimator_reset(shared, state, sample.time_us, &jump);
        }
        if shared.config.delay_from_timesync {
            timesync_delay(shared, state, sample.time_us, now);
        }
    }
}

/// An estimator reset the gate took (the sample of `time_us` is now its reference): counted,
/// logged once, and the delay estimate restarted from the measurements after it.
fn take_estimator_reset(shared: &LinkShared, state: &mut LinkState, time_us: u64, jump: &gate::ResetJump) {
    state.counters.estimator_resets += 1;
    let what = format!("ODOMETRY of {time_us} µs: {jump}");
    tracing::warn!(
        vehicle = shared.config.vehicle_id,
        t_s = %format_args!("{:.3}", time_us as f64 * 1e-6),
        "estimator reset, {what}: the innovation gate and the delay estimate re-baselined on it"
    );
    state.counters.last_estimator_reset = Some(what);
    state.delay.rebaseline();
}

/// A LOCAL_POSITION_NED: through the gate's translation part, then kept if newer.
fn take_local_position(shared: &LinkShared, state: &mut LinkState, position: LocalPosition, now: Instant) {
    if future_stamped(shared, state, "LOCAL_POSITION_NED", position.time_us, now) {
        return;
    }
    if let (Some(limits), Some(last)) = (shared.config.gate, state.telemetry()) {
        let last = Some((last.sample.time_us, &last.sample.state));
        let (p, v) = (&position.position_m, &position.velocity_mps);
        if let Err(rejection) = gate::check_translation(&limits, last, position.time_us, p, v) {
            return count_rejection(state, format_args!("LOCAL_POSITION_NED: {rejection}"));
        }
    }
    keep_newest(&mut state.local_position, position, now, &mut state.counters.out_of_order_telemetry);
}

/// An ATTITUDE_QUATERNION: through the gate's rotation part, then kept if newer.
fn take_attitude(shared: &LinkShared, state: &mut LinkState, attitude: AttitudeSample, now: Instant) {
    if future_stamped(shared, state, "ATTITUDE_QUATERNION", attitude.time_us, now) {
        return;
    }
    if let (Some(limits), Some(last)) = (shared.config.gate, state.telemetry()) {
        let last = Some((last.sample.time_us, &last.sample.state));
        if let Err(rejection) = gate::check_rotation(&limits, last, attitude.time_us, &attitude.attitude) {
            return count_rejection(state, format_args!("ATTITUDE_QUATERNION: {rejection}"));
        }
    }
    keep_newest(&mut state.attitude, attitude, now, &mut state.counters.out_of_order_telemetry);
}

/// True (and counted) when a `what` sample stamped `time_us` lies ahead of the vehicle's
/// clock as the link bounds it ([`super::state::VehicleClockBound`]): it cannot have been
/// sampled yet.
fn future_stamped(shared: &LinkShared, state: &mut LinkState, what: &str, time_us: u64, now: Instant) -> bool {
    let Some(bound_us) = shared.config.clock_bound.bound_us(state, shared.clock.ns(now)) else {
        return false;
    };
    if time_us <= bound_us {
        return false;
    }
    state.counters.future_stamped += 1;
    state.counters.last_future_stamped =
        Some(format!("{what} of {time_us} µs: {} µs ahead of the vehicle's clock bound", time_us - bound_us));
    true
}

/// A telemetry sample the innovation gate rejected: counted, and `what` kept as the last.
fn count_rejection(state: &mut LinkState, what: std::fmt::Arguments) {
    state.counters.gate_rejections += 1;
    state.counters.last_gate_rejection = Some(what.to_string());
}

/// Without the vehicle's reports of its setpoints, one measurement of the loop delay from a
/// sample of `sample_us` (vehicle clock) read at `now`: its age on arrival through the TIMESYNC
/// clock offset, plus half the least disturbed round trip for the way back.
fn timesync_delay(shared: &LinkShared, state: &mut LinkState, sample_us: u64, now: Instant) {
    let timesync = &state.counters.timesync;
    let (Some(offset_ns), Some(rtt_us)) = (timesync.offset_ns, timesync.min_rtt_us) else {
        return;
    };
    if let Some(age_us) = stats::age_on_arrival_us(shared.clock.ns(now), offset_ns, sample_us) {
        state.delay.observe(age_us.saturating_add((rtt_us / 2.0) as u64), DelaySource::Timesync);
    }
}

/// True when `ts1` is one of our recent TIMESYNC request stamps, which it then leaves: one
/// answer per request (a copy, or a forged second answer, matches nothing).
fn take_request(sent: &std::sync::Mutex<[i64; TIMESYNC_OUTSTANDING]>, ts1: i64) -> bool {
    let mut sent = lock(sent);
    match sent.iter_mut().find(|s| **s == ts1 && ts1 != i64::MIN) {
        Some(slot) => {
            *slot = i64::MIN;
            true
        }
        None => false,
    }
}

/// True when a message addressed to `target_system` / `target_component` is for the
/// companion (0 is a broadcast, or a sender that leaves the extension fields out).
fn addressed_to(identity: Identity, target_system: u8, target_component: u8) -> bool {
    (target_system == 0 || target_system == identity.system_id)
        && (target_component == 0 || target_component == identity.component_id)
}

/// A telemetry sample with its time on the vehicle's clock.
trait SampleTime {
    fn time_us(&self) -> u64;
}

impl SampleTime for StateSample {
    fn time_us(&self) -> u64 {
        self.time_us
    }
}

impl SampleTime for LocalPosition {
    fn time_us(&self) -> u64 {
        self.time_us
    }
}

impl SampleTime for AttitudeSample {
    fn time_us(&self) -> u64 {
        self.time_us
    }
}

/// Holds `sample` unless it is [older](older) than the sample held (then it is counted in
/// `out_of_order`); true when it was taken.
fn keep_newest<T: SampleTime>(held: &mut Option<Received<T>>, sample: T, now: Instant, out_of_order: &mut u64) -> bool {
    if older(held.as_ref().map(|h| h.value.time_us()), sample.time_us()) {
        *out_of_order += 1;
        return false;
    }
    *held = Some(Received { value: sample, at: now });
    true
}

/// True when a sample at `time_us` is older than the held one at `held_us`, by less than the
/// reorder window: it is dropped so the newest state is never replaced by an older one.
fn older(held_us: Option<u64>, time_us: u64) -> bool {
    held_us.is_some_and(|held| time_us < held && held - time_us < REORDER_WINDOW_US)
}

/// What the datagram left to do, outside the state lock.
fn finish_datagram(shared: &LinkShared, after: AfterDatagram, from: SocketAddr) {
    if after.learned_peer {
        lock(&shared.peer).get_or_insert(from);
    }
    if after.odometry_arrived {
        shared.signal.notify();
    }
    if !after.acks.is_empty() {
        if let Some(waiter) = lock(&shared.ack_waiter).as_ref() {
            for (command, result) in after.acks {
                if command == waiter.command {
                    let _ = waiter.results.send(result);
                }
            }
        }
    }
    if !after.replies.is_empty() {
        let mut scratch = Vec::with_capacity(64);
        shared.send(&mut scratch, &after.replies, None);
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use mavlink::dialects::common::{MavEstimatorType, MavFrame, ODOMETRY_DATA, TIMESYNC_DATA};

    use super::*;
    use crate::link::{CompanionClock, LinkConfig, TelemetrySignal, VehicleLink};

    fn odometry(time_us: u64, north_m: f32) -> MavMessage {
        let mut unknown = [0.0f32; 21];
        unknown[0] = f32::NAN;
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: time_us,
            x: north_m,
            q: [1.0, 0.0, 0.0, 0.0],
            pose_covariance: unknown,
            velocity_covariance: unknown,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_AUTOPILOT,
            quality: 100,
            ..Default::default()
        })
    }

    /// Polls until a datagram was handled, or panics after 2 s.
    fn poll_one(link: &VehicleLink, buffer: &mut [u8]) {
        let deadline = Instant::now() + Duration::from_secs(2);
        while link.poll_receive(buffer) == 0 {
            assert!(Instant::now() < deadline, "no datagram reached the link");
            std::thread::yield_now();
        }
    }

    // A current-thread runtime runs the link's own receive task only at an `.await`, and this
    // test never awaits: every datagram is read by `poll_receive`.
    #[tokio::test(flavor = "current_thread")]
    async fn polled_telemetry_is_handled_on_the_calling_thread_and_never_goes_back_in_time() {
        let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let companion = Identity { system_id: 245, component_id: 191 };
        let config = LinkConfig::new(1, companion, Some(vehicle.local_addr().unwrap()));
        let signal = Arc::new(TelemetrySignal::default());
        let link = VehicleLink::start(socket, config, CompanionClock::start(), None, signal.clone()).unwrap();
        let autopilot = Identity { system_id: 1, component_id: 1 };
        let mut buffer = vec![0u8; DATAGRAM_MAX];
        let send = |sequence: u8, message: MavMessage| {
            let mut bytes = Vec::new();
            codec::encode_into(&mut bytes, autopilot, sequence, &message);
            vehicle.send_to(&bytes, link.local_address()).unwrap();
        };

        let generation = signal.generation();
        send(0, odometry(2_000_000, 3.0));
        poll_one(&link, &mut buffer);
        let telemetry = link.telemetry().expect("the sample is in");
        assert_eq!(telemetry.sample.time_us, 2_000_000);
        assert!((telemetry.sample.state.position_m.y - 3.0).abs() < 1e-6, "north is ENU y");
        assert_eq!(signal.generation(), generation + 1, "the control thread's signal was raised");

        // 1 ms older (a reordered datagram): dropped and counted.
        send(1, odometry(1_999_000, 9.0));
        poll_one(&link, &mut buffer);
        assert_eq!(link.telemetry().unwrap().sample.time_us, 2_000_000);
        assert_eq!(link.state().counters.out_of_order_telemetry, 1);
        assert_eq!(link.state().counters.odometry, 1);

        // Newer: taken.
        send(2, odometry(2_001_000, 4.0));
        poll_one(&link, &mut buffer);
        assert_eq!(link.telemetry().unwrap().sample.time_us, 2_001_000);

        // Far older than the reorder window: the vehicle rebooted, its clock restarted.
        send(3, odometry(1_000, 0.5));
        poll_one(&link, &mut buffer);
        assert_eq!(link.telemetry().unwrap().sample.time_us, 1_000);
        assert_eq!(link.state().counters.out_of_order_telemetry, 1);
        assert_eq!(link.state().counters.datagrams_in, 4);
        assert_eq!(link.state().counters.datagrams_polled, 4);
    }

    /// ODOMETRY with its `reset_counter` over UDP, through a link with the paper airframe's
    /// gate: a 0.5 m jump with the counter raised is taken as an estimator reset (counted,
    /// described, the gate's new reference), the same jump with the counter fallen back is a
    /// gate rejection, and the samples after the reset pass as usual.
    #[tokio::test(flavor = "current_thread")]
    async fn a_raised_reset_counter_is_an_estimator_reset_and_a_fallen_one_is_not() {
        let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let companion = Identity { system_id: 245, component_id: 191 };
        let airframe = formation_physics::airframe::Airframe::reference();
        let zero = nalgebra::Vector3::zeros();
        let gate = gate::GateLimits::for_airframe(&airframe, &zero, &zero, (0.05, 0.5, 5f64.to_radians()));
        let config =
            LinkConfig { gate: Some(gate), ..LinkConfig::new(1, companion, Some(vehicle.local_addr().unwrap())) };
        let link =
            VehicleLink::start(socket, config, CompanionClock::start(), None, Arc::new(TelemetrySignal::default()))
                .unwrap();
        let autopilot = Identity { system_id: 1, component_id: 1 };
        let mut buffer = vec![0u8; DATAGRAM_MAX];
        let mut sequence = 0u8;
        let mut send = |time_us: u64, north_m: f32, reset_counter: u8| {
            let MavMessage::ODOMETRY(mut data) = odometry(time_us, north_m) else { unreachable!() };
            data.reset_counter = reset_counter;
            let mut bytes = Vec::new();
            codec::encode_into(&mut bytes, autopilot, sequence, &MavMessage::ODOMETRY(data));
            sequence = sequence.wrapping_add(1);
            vehicle.send_to(&bytes, link.local_address()).unwrap();
            poll_one(&link, &mut buffer);
        };
        send(1_000_000, 1.0, 3);
        send(1_010_000, 1.5, 4);
        let state = link.state();
        assert_eq!((state.counters.estimator_resets, state.counters.gate_rejections), (1, 0));
        let seen = state.counters.last_estimator_reset.clone().unwrap_or_default();
        assert!(seen.contains("ODOMETRY of 1010000 µs: 1 reset(s)") && seen.contains("(0.500 m)"), "{seen}");
        assert!((state.telemetry().unwrap().sample.state.position_m.y - 1.5).abs() < 1e-6, "north is ENU y");
        // Back by 0.5 m with the counter fallen to 3: not a reset, refused.
        send(1_020_000, 1.0, 3);
        // On from the new reference with the new counter: taken as usual.
        send(1_030_000, 1.5, 4);
        let state = link.state();
        assert_eq!((state.counters.estimator_resets, state.counters.gate_rejections), (1, 1));
        assert!(state.counters.last_gate_rejection.as_deref().is_some_and(|r| r.starts_with("ODOMETRY of 1020000")));
        assert_eq!(state.telemetry().unwrap().sample.time_us, 1_030_000);
    }

    /// A link that requires signing, over UDP: only the frames signed with its key, in order,
    /// reach its state; the rest are counted by reason, and what it sends is signed.
    #[tokio::test(flavor = "current_thread")]
    async fn a_signed_link_takes_only_fresh_frames_signed_with_its_key() {
        use crate::keyfile::SigningKey;
        use crate::link::signing::{self, LinkSigning, Signer};

        let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let companion = Identity { system_id: 245, component_id: 191 };
        let key = SigningKey::from_bytes([9; 32]);
        let signing = Some(LinkSigning { key: key.clone(), require: true });
        let config = LinkConfig { signing, ..LinkConfig::new(1, companion, Some(vehicle.local_addr().unwrap())) };
        let clock = CompanionClock::start();
        let link = VehicleLink::start(socket, config, clock, None, Arc::new(TelemetrySignal::default())).unwrap();
        let autopilot = Identity { system_id: 1, component_id: 1 };
        let now = || signing::timestamp(clock.unix_us(Instant::now()));
        let mut buffer = vec![0u8; DATAGRAM_MAX];
        let mut send = |bytes: &[u8]| {
            vehicle.send_to(bytes, link.local_address()).unwrap();
            poll_one(&link, &mut buffer);
        };
        let mut signer = Signer::new(key, 0);
        let mut genuine = Vec::new();
        codec::encode_signed_into(&mut genuine, autopilot, 0, &odometry(1_000_000, 1.0), &mut signer, now());
        send(&genuine);
        assert_eq!(link.telemetry().unwrap().sample.time_us, 1_000_000);
        send(&genuine); // the same frame again
        let mut unsigned = Vec::new();
        codec::encode_into(&mut unsigned, autopilot, 1, &odometry(2_000_000, 2.0));
        send(&unsigned);
        let mut forged = Vec::new();
        let mut other = Signer::new(SigningKey::from_bytes([8; 32]), 0);
        codec::encode_signed_into(&mut forged, autopilot, 2, &odometry(3_000_000, 3.0), &mut other, now());
        send(&forged);
        let mut stale = Vec::new();
        let mut late = Signer::new(SigningKey::from_bytes([9; 32]), 5);
        codec::encode_signed_into(&mut stale, autopilot, 3, &odometry(4_000_000, 4.0), &mut late, now() - 7_000_000);
        send(&stale);
        let state = link.state();
        assert_eq!(state.telemetry().unwrap().sample.time_us, 1_000_000, "only the genuine sample was taken");
        let c = state.counters.signing;
        assert_eq!((c.signed_in, c.unsigned_accepted), (1, 0));
        assert_eq!(
            (c.dropped.replayed, c.dropped.unsigned, c.dropped.bad_signature, c.dropped.outside_window),
            (1, 1, 1, 1)
        );
        assert_eq!(state.counters.frames_in, 5);
        assert_eq!(state.identity_problem, None);

        // What the link sends is signed: the vehicle sees the signed flag and its link id 1.
        link.send_now(&mut Vec::new(), &[codec::companion_heartbeat()]);
        vehicle.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let mut datagram = [0u8; 512];
        let n = loop {
            let (n, _) = vehicle.recv_from(&mut datagram).expect("the heartbeat arrives");
            if datagram[2] & 1 == 1 {
                break n;
            }
        };
        assert_eq!(n, 10 + 9 + 2 + 13, "header, heartbeat payload, checksum and signature");
        assert_eq!(datagram[n - 13], 1, "link id: the vehicle's system id");
        assert!(link.state().counters.signing.signed_out >= 1);
    }

    /// A link to a fake vehicle on loopback, unsigned, with the given clock bound.
    fn fake_vehicle(clock: CompanionClock) -> (std::net::UdpSocket, VehicleLink) {
        let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        vehicle.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let companion = Identity { system_id: 245, component_id: 191 };
        let config = LinkConfig::new(1, companion, Some(vehicle.local_addr().unwrap()));
        let link = VehicleLink::start(socket, config, clock, None, Arc::new(TelemetrySignal::default())).unwrap();
        (vehicle, link)
    }

    /// The `ts1` of the next TIMESYNC request the fake vehicle reads.
    fn next_request(vehicle: &std::net::UdpSocket) -> i64 {
        let mut datagram = [0u8; 512];
        loop {
            let (n, _) = vehicle.recv_from(&mut datagram).expect("a request arrives");
            let mut ts1 = None;
            codec::decode_datagram(&datagram[..n], |frame| {
                if let Ok(MavMessage::TIMESYNC(d)) = frame.message {
                    ts1 = ts1.or((d.tc1 == 0).then_some(d.ts1));
                }
            });
            if let Some(ts1) = ts1 {
                return ts1;
            }
        }
    }

    /// Vehicle clock minus companion clock of the fake vehicles, ns.
    const FAKE_OFFSET_NS: i64 = 40_000_000_000;

    /// TIMESYNC answers are matched by `ts1` alone: with seeded random target bytes (PX4
    /// leaves them unset) the round trip and offset are the clean answers' within 0.1 ms; a
    /// second answer to a request, or one to none, is counted and not taken.
    #[tokio::test(flavor = "current_thread")]
    async fn timesync_answers_are_matched_by_their_stamp_alone() {
        let mut rng = formation_physics::rng::SplitMix64::new(5);
        let autopilot = Identity { system_id: 1, component_id: 1 };
        let mut figures = Vec::new();
        for random_targets in [false, true] {
            let (vehicle, link) = fake_vehicle(CompanionClock::start());
            let mut buffer = vec![0u8; DATAGRAM_MAX];
            let mut send = |sequence: u8, message: &MavMessage| {
                let mut bytes = Vec::new();
                codec::encode_into(&mut bytes, autopilot, sequence, message);
                vehicle.send_to(&bytes, link.local_address()).unwrap();
                poll_one(&link, &mut buffer);
            };
            let mut last = None;
            for sequence in 0..20u8 {
                assert!(link.request_timesync());
                let ts1 = next_request(&vehicle);
                let (target_system, target_component) =
                    if random_targets { (rng.next_u64() as u8, rng.next_u64() as u8) } else { (245, 191) };
                let tc1 = ts1 + FAKE_OFFSET_NS;
                let message = MavMessage::TIMESYNC(TIMESYNC_DATA { tc1, ts1, target_system, target_component });
                send(sequence, &message);
                last = Some(message);
            }
            // The last answer again (a new frame, not a copy), and an answer to no request.
            send(20, &last.unwrap());
            send(21, &codec::timesync_answer(245, FAKE_OFFSET_NS, 12_345));
            let t = link.state().counters.timesync;
            assert_eq!((t.samples, t.dropped.unmatched, t.dropped.out_of_bounds), (20, 2, 0), "{random_targets}");
            let (offset_ns, rtt_us) = (t.offset_ns.unwrap(), t.min_rtt_us.unwrap());
            // The fake stamps tc1 at the request's own time: the estimate is off by exactly
            // half the smallest round trip.
            let expected_ns = FAKE_OFFSET_NS - (rtt_us * 500.0).round() as i64;
            assert!((offset_ns - expected_ns).abs() <= 1, "{random_targets}: offset {offset_ns} ns, {rtt_us} µs");
            figures.push((offset_ns, rtt_us));
        }
        let ((clean_ns, clean_us), (random_ns, random_us)) = (figures[0], figures[1]);
        assert!((clean_ns - random_ns).abs() < 100_000, "offsets {clean_ns} and {random_ns} ns");
        assert!((clean_us - random_us).abs() < 100.0, "round trips {clean_us} and {random_us} µs");
    }

    /// In real time a sample stamped beyond the vehicle's clock (TIMESYNC offset, round trip,
    /// 100 ms) is dropped and counted; a copy of a frame is dropped as a copy; a second
    /// sequence stream raises the alarm, naming the link.
    #[tokio::test(flavor = "current_thread")]
    async fn future_stamps_copies_and_a_second_stream() {
        let clock = CompanionClock::start();
        let (vehicle, link) = fake_vehicle(clock);
        let autopilot = Identity { system_id: 1, component_id: 1 };
        let mut buffer = vec![0u8; DATAGRAM_MAX];
        let mut send = |sequence: u8, message: &MavMessage, times: usize| {
            let mut bytes = Vec::new();
            codec::encode_into(&mut bytes, autopilot, sequence, message);
            for _ in 0..times {
                vehicle.send_to(&bytes, link.local_address()).unwrap();
                poll_one(&link, &mut buffer);
            }
        };
        let vehicle_now_us = || ((clock.ns(Instant::now()) + FAKE_OFFSET_NS) / 1000) as u64;
        // Before any TIMESYNC answer nothing is known of the vehicle's clock: taken, however
        // far ahead (an hour here).
        send(0, &odometry(vehicle_now_us() + 3_600_000_000, 1.0), 1);
        assert_eq!(link.state().counters.future_stamped, 0);
        assert!(link.request_timesync());
        let ts1 = next_request(&vehicle);
        send(1, &codec::timesync_answer(245, ts1 + FAKE_OFFSET_NS, ts1), 1);
        assert_eq!(link.state().counters.timesync.samples, 1);
        // 300 ms ahead: dropped; now: taken (an hour older than the held one: the reboot rule).
        send(2, &odometry(vehicle_now_us() + 300_000, 2.0), 1);
        let now_us = vehicle_now_us();
        send(3, &odometry(now_us, 3.0), 2);
        let state = link.state();
        assert_eq!(state.counters.future_stamped, 1, "{:?}", state.counters.last_future_stamped);
        assert!(state.counters.last_future_stamped.as_deref().is_some_and(|w| w.starts_with("ODOMETRY of")));
        assert_eq!(state.telemetry().unwrap().sample.time_us, now_us);
        assert_eq!(state.counters.autopilot_sequence.counts.duplicates, 1);
        assert_eq!(state.counters.odometry, 2, "the first sample and the one at now; the copy dropped");
        assert_eq!(link.spoofing(), None);
        // A second stream, numbered from 200, between the vehicle's frames.
        for k in 0..20u8 {
            send(4 + k, &codec::companion_heartbeat(), 1);
            send(200u8.wrapping_add(k), &codec::companion_heartbeat(), 1);
        }
        let alarm = link.spoofing().expect("the second stream is seen");
        assert_eq!((alarm.vehicle, alarm.from, alarm.local), (1, vehicle.local_addr().unwrap(), link.local_address()));
        assert!(alarm.to_string().contains(&format!("vehicle 1 ({}", vehicle.local_addr().unwrap())), "{alarm}");
    }

    #[test]
    fn only_the_vehicles_autopilot_at_its_first_address_is_heard() {
        let header = |system_id, component_id| MavHeader { system_id, component_id, sequence: 0 };
        let first: SocketAddr = "127.0.0.1:14550".parse().unwrap();
        let second: SocketAddr = "127.0.0.1:14551".parse().unwrap();
        let mut state = LinkState::default();
        // A camera of vehicle 2 is ignored, without a problem.
        assert_eq!(sender(&mut state, &header(2, 100), 2, first), Sender::Other);
        assert_eq!(state.identity_problem, None);
        assert_eq!(sender(&mut state, &header(2, 1), 2, first), Sender::NewAutopilot);
        assert_eq!(sender(&mut state, &header(2, 1), 2, first), Sender::Autopilot);
        // The same autopilot from elsewhere: a duplicate, and the first address is kept.
        assert_eq!(sender(&mut state, &header(2, 1), 2, second), Sender::Other);
        assert_eq!(state.identity_problem, Some(IdentityProblem::Duplicate { first, second }));
        assert_eq!(state.autopilot_address, Some(first));
        // Another autopilot on this link: ignored, and the first problem stays the one named.
        assert_eq!(sender(&mut state, &header(7, 1), 2, first), Sender::Other);
        assert_eq!(state.identity_problem, Some(IdentityProblem::Duplicate { first, second }));
        let mut fresh = LinkState::default();
        assert_eq!(sender(&mut fresh, &header(7, 1), 2, first), Sender::Other);
        assert_eq!(fresh.identity_problem, Some(IdentityProblem::UnexpectedSystem { system_id: 7, from: first }));
    }
}
