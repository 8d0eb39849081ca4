//! What one link knows about its vehicle: the newest heartbeat, telemetry and battery reports
//! with their arrival times, the identity problems seen, and the counters of `links.json`. Written by
//! the receive side (`receive`), read by the control loop and the lifecycle.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use serde::Serialize;

use super::battery::{BatteryReading, BatteryReport};
use super::codec::{AttitudeSample, Heartbeat, LocalPosition, ParamReport, StateSample};
use super::delay::DelayEstimator;
use super::echo::SentSetpoints;
use super::signing::SigningCounters;
use super::stats::{SequenceTracker, TimesyncStats};
use formation_physics::plant::RigidBodyState;

/// ODOMETRY is preferred unless the fallback pair is this much newer (a vehicle that stopped
/// sending ODOMETRY but still sends LOCAL_POSITION_NED + ATTITUDE_QUATERNION).
const ODOMETRY_PREFERENCE: Duration = Duration::from_millis(50);

/// Something received that does not fit the mission's vehicle on this link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum IdentityProblem {
    /// An autopilot (component 1) with another system id talked on this link.
    UnexpectedSystem {
        /// The system id it used (255 for an id beyond a byte).
        system_id: u8,
        /// Its address.
        from: SocketAddr,
    },
    /// Two senders claim to be this vehicle's autopilot.
    Duplicate {
        /// The address heard first, which the link keeps listening to.
        first: SocketAddr,
        /// The other address, whose frames are ignored.
        second: SocketAddr,
    },
}

impl std::fmt::Display for IdentityProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IdentityProblem::UnexpectedSystem { system_id, from } => {
                write!(f, "an autopilot with system id {system_id} answered from {from}")
            }
            IdentityProblem::Duplicate { first, second } => {
                write!(f, "two autopilots claim this system id, at {first} and at {second}")
            }
        }
    }
}

/// A value from the vehicle and when it arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Received<T> {
    /// What the vehicle sent, decoded.
    pub(crate) value: T,
    /// When its datagram was read (companion's monotonic clock).
    pub(crate) at: Instant,
}

/// Counters of one link, for `links.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LinkCounters {
    /// Datagrams read from the socket, by either reader.
    pub datagrams_in: u64,
    /// Of those, datagrams read by the control thread's busy poll (the rest by the receive
    /// task).
    pub datagrams_polled: u64,
    /// Bytes in those datagrams.
    pub(crate) bytes_in: u64,
    /// CRC-valid frames received.
    pub frames_in: u64,
    /// Frames whose payload did not decode (e.g. an unknown enum value).
    pub undecodable_frames: u64,
    /// Telemetry rejected (non-finite, non-unit quaternion, unknown frame), never used.
    pub rejected_telemetry: u64,
    /// Why the last rejected sample was rejected, in words.
    pub(crate) last_rejection: Option<String>,
    /// Frames from the vehicle's autopilot by their sequence numbers: received, lost, late,
    /// copies (dropped), numbers reused by other content, and when a second sequence stream
    /// appeared (`crate::link::stats::SequenceTracker`).
    pub autopilot_sequence: SequenceTracker,
    /// ODOMETRY samples accepted.
    pub(crate) odometry: u64,
    /// Telemetry older than what the link already holds (reordered, or read by the other of
    /// two readers a moment later), dropped.
    pub(crate) out_of_order_telemetry: u64,
    /// Datagrams sent (setpoints, heartbeats, commands, TIMESYNC).
    pub(crate) datagrams_out: u64,
    /// Frames in those datagrams.
    pub frames_out: u64,
    /// Sends that failed (buffer full, no route).
    pub(crate) send_errors: u64,
    /// Failed reads of the socket (ICMP errors on an unconnected socket, e.g.).
    pub(crate) receive_errors: u64,
    /// Commands sent (first tries).
    pub(crate) commands: u64,
    /// Command retransmissions after a try without an answer.
    pub(crate) command_retries: u64,
    /// Round trips and clock offset from the answers to the companion's TIMESYNC requests.
    pub timesync: TimesyncStats,
    /// Frames from an address other than the vehicle's (the one its autopilot was first heard
    /// from): whatever they claim, never used.
    pub(crate) foreign_frames: u64,
    /// The last address such a frame came from.
    pub(crate) last_foreign_address: Option<SocketAddr>,
    /// Telemetry samples outside the innovation gate (`crate::link::gate`), never used.
    pub gate_rejections: u64,
    /// The last one, in words.
    pub last_gate_rejection: Option<String>,
    /// Samples that failed the gate since the last one taken.
    pub(crate) gated_in_a_row: u64,
    /// Estimator resets taken from ODOMETRY's `reset_counter` (`gate::check_with_resets`):
    /// each re-baselined the gate and the delay estimate.
    pub estimator_resets: u64,
    /// The last one: the vehicle time and the jump the gate saw, in words.
    pub last_estimator_reset: Option<String>,
    /// Telemetry stamped ahead of the vehicle's clock as the link knows it (see
    /// [`VehicleClockBound`]), never used: a forged sample stamped to replace the true ones.
    pub future_stamped: u64,
    /// The last one, in words.
    pub(crate) last_future_stamped: Option<String>,
    /// MAVLink 2 signing: frames signed and verified, dropped by reason, the timestamp's lead.
    pub signing: SigningCounters,
    /// The address the last frame dropped by signing came from (a vehicle signing with
    /// another key is named by it before it is ever heard).
    pub(crate) last_signing_drop_address: Option<SocketAddr>,
}

/// What the link knows about its vehicle.
#[derive(Debug, Clone, Default)]
pub struct LinkState {
    /// The last heartbeat of the vehicle's autopilot (mode, armed).
    pub(crate) heartbeat: Option<Received<Heartbeat>>,
    /// Where the autopilot's frames come from: the address it was first heard from.
    pub(crate) autopilot_address: Option<SocketAddr>,
    /// The first identity problem seen (later ones are not kept).
    pub(crate) identity_problem: Option<IdentityProblem>,
    /// Newest ODOMETRY: one consistent state, preferred.
    pub(crate) odometry: Option<Received<StateSample>>,
    /// Newest LOCAL_POSITION_NED (with `attitude`, the state when ODOMETRY is missing or stale).
    pub(crate) local_position: Option<Received<LocalPosition>>,
    /// Newest ATTITUDE_QUATERNION (the other half of that fallback).
    pub(crate) attitude: Option<Received<AttitudeSample>>,
    /// What `links.json` reports of the link.
    pub counters: LinkCounters,
    /// The companion's recent position setpoints, for matching the vehicle's reports.
    pub(crate) sent: SentSetpoints,
    /// The loop delay, from those reports (or TIMESYNC without them).
    pub(crate) delay: DelayEstimator,
    /// Every parameter the vehicle reported (PARAM_VALUE), or said it lacks (PARAM_ERROR:
    /// `None`), by id.
    pub(crate) params: std::collections::BTreeMap<String, Received<Option<ParamReport>>>,
    /// AUTOPILOT_VERSION's `flight_sw_version` and `capabilities`.
    pub(crate) autopilot_version: Option<Received<(u32, u64)>>,
    /// The sample times the companion's setpoints answered (the lockstep clock's bound).
    pub(crate) answered: AnsweredSamples,
    /// A second sequence stream appeared on the link (kept from the first time).
    pub(crate) spoofing: Option<SpoofingAlarm>,
    /// The battery as the newest SYS_STATUS reported it.
    pub(crate) sys_status_battery: Option<Received<BatteryReport>>,
    /// The first battery as the newest BATTERY_STATUS of `id` 0 reported it.
    pub(crate) battery_status: Option<Received<BatteryReport>>,
}

/// A second MAVLink sequence stream among the frames that come from the vehicle's address
/// with its autopilot's identity: someone else sends as the vehicle (unsigned links only;
/// signing drops such frames before they are counted).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct SpoofingAlarm {
    pub(crate) vehicle: u8,
    /// The address the frames came from (the vehicle's own: the sender forged it).
    pub from: SocketAddr,
    /// The companion's socket of the link.
    pub(crate) local: SocketAddr,
    /// Frames received from the autopilot's address when it was raised.
    pub(crate) at_frame: u64,
}

impl std::fmt::Display for SpoofingAlarm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "a second MAVLink sequence stream on the link of vehicle {} ({} to {}, after {} frames): someone else sends as its autopilot",
            self.vehicle, self.from, self.local, self.at_frame
        )
    }
}

/// How far a sample may be stamped ahead of the vehicle's clock as the link bounds it: the
/// TIMESYNC offset's error (half the round trip each way) is in the bound already; this covers
/// the world's catch-up after a stall of this machine and relative drift of the two clocks
/// since the offset was measured. A forged stream stamped ahead of the true samples by more
/// cannot replace them.
pub(crate) const FUTURE_MARGIN_US: u64 = 100_000;

/// The newest sample time (vehicle clock) a setpoint of the companion answered, and the
/// interval from the one before. In lockstep the simulation does not pass a sample's time
/// until it has the answer, so it is never more than an interval ahead of the newest answered.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct AnsweredSamples {
    /// The newest answered, µs.
    pub(crate) newest_us: Option<u64>,
    /// From the previous newest to it, µs.
    pub(crate) interval_us: u64,
}

impl AnsweredSamples {
    /// A setpoint answering the sample of `sample_us` went out.
    pub(crate) fn note(&mut self, sample_us: u64) {
        match self.newest_us {
            Some(newest) if sample_us <= newest => {}
            Some(newest) => {
                self.interval_us = sample_us - newest;
                self.newest_us = Some(sample_us);
            }
            None => self.newest_us = Some(sample_us),
        }
    }
}

/// What the link knows of how far the vehicle's clock can be, µs: a sample stamped later is
/// future-stamped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum VehicleClockBound {
    /// The vehicle's clock runs on its own (real time): now through the TIMESYNC offset, plus
    /// the smallest round trip, plus [`FUTURE_MARGIN_US`].
    Wall,
    /// The vehicle's clock is a lockstep simulation's, held at each sample until answered:
    /// the newest answered sample plus twice the interval between answers, plus
    /// [`FUTURE_MARGIN_US`].
    Lockstep,
}

impl VehicleClockBound {
    /// The bound for a sample arriving at `now_ns` (companion clock), `None` while the link
    /// knows nothing of the vehicle's clock (no TIMESYNC answer, or nothing answered yet).
    pub(crate) fn bound_us(self, state: &LinkState, now_ns: i64) -> Option<u64> {
        match self {
            VehicleClockBound::Wall => {
                let timesync = &state.counters.timesync;
                let now_us = super::stats::vehicle_now_us(now_ns, timesync.offset_ns?)?;
                let rtt_us = timesync.min_rtt_us? as u64;
                Some(now_us.saturating_add(rtt_us).saturating_add(FUTURE_MARGIN_US))
            }
            VehicleClockBound::Lockstep => {
                let answered = state.answered;
                let ahead_us = answered.interval_us.saturating_mul(2).saturating_add(FUTURE_MARGIN_US);
                Some(answered.newest_us?.saturating_add(ahead_us))
            }
        }
    }
}

/// The newest usable state of a vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Telemetry {
    /// The state and its time on the vehicle's clock.
    pub(crate) sample: StateSample,
    /// When its datagram was read (the older of the two for the fallback pair).
    pub(crate) received: Instant,
    /// From ODOMETRY (one consistent message), not the fallback pair.
    pub(crate) from_odometry: bool,
}

/// What the control tick reads of a link, copied under one take of the state lock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TickSnapshot {
    /// The newest usable state ([`LinkState::telemetry`]).
    pub(crate) telemetry: Option<Telemetry>,
    /// The link's spoofing alarm, once raised.
    pub(crate) spoofing: Option<SpoofingAlarm>,
    /// When the autopilot's last heartbeat arrived (companion's monotonic clock).
    pub(crate) heartbeat_at: Option<Instant>,
    /// The loop delay estimate, µs, less the companion's own holding of a sample.
    pub(crate) delay_estimate_us: Option<u64>,
    /// Telemetry samples in a row that failed the innovation gate since the last one taken.
    pub(crate) gated_in_a_row: u64,
}

impl LinkState {
    /// What the control tick reads of the link.
    pub(crate) fn tick_snapshot(&self) -> TickSnapshot {
        TickSnapshot {
            telemetry: self.telemetry(),
            spoofing: self.spoofing,
            heartbeat_at: self.heartbeat.map(|h| h.at),
            delay_estimate_us: self.delay.estimate_us(),
            gated_in_a_row: self.counters.gated_in_a_row,
        }
    }

    /// The vehicle's battery, the newest of each quantity SYS_STATUS and BATTERY_STATUS
    /// reported; `None` before either said anything usable.
    pub(crate) fn battery(&self) -> Option<BatteryReading> {
        fn of(r: &Received<BatteryReport>) -> (&BatteryReport, std::time::Instant) {
            (&r.value, r.at)
        }
        super::battery::reading(self.sys_status_battery.as_ref().map(of), self.battery_status.as_ref().map(of))
    }

    /// The newest state: ODOMETRY when it is current, else LOCAL_POSITION_NED +
    /// ATTITUDE_QUATERNION (time and arrival of the older of the two).
    pub(crate) fn telemetry(&self) -> Option<Telemetry> {
        let fallback = match (&self.local_position, &self.attitude) {
            (Some(p), Some(a)) => Some(Telemetry {
                sample: StateSample {
                    state: RigidBodyState {
                        position_m: p.value.position_m,
                        velocity_mps: p.value.velocity_mps,
                        attitude: a.value.attitude,
                        angular_velocity_radps: a.value.angular_velocity_radps,
                    },
                    time_us: p.value.time_us.min(a.value.time_us),
                    reset_counter: 0,
                },
                received: p.at.min(a.at),
                from_odometry: false,
            }),
            _ => None,
        };
        let odometry = self.odometry.map(|o| Telemetry { sample: o.value, received: o.at, from_odometry: true });
        match (odometry, fallback) {
            (Some(o), Some(f)) if f.received > o.received + ODOMETRY_PREFERENCE => Some(f),
            (Some(o), _) => Some(o),
            (None, f) => f,
        }
    }
}
