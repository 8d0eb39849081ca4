//! The companion side of the MAVLink link (PROTOCOL.md), written independently of the SITL's
//! vehicle side so that the loopback tests test interoperability.
//!
//! - [`codec`]: pure MavMessage ↔ domain values in the control frames, golden-frame tested.
//! - `axes`: the one ENU/RFU ↔ NED/FRD map of coordinate axes (not MAVLink frames:
//!   those are [`codec::Frame`]).
//! - `stats`: sequence-number loss and TIMESYNC round trips, pure.
//! - `delay`: the loop-delay estimate from the echoed setpoints or TIMESYNC, pure.
//! - [`battery`]: SYS_STATUS and BATTERY_STATUS as one battery reading per vehicle, pure.
//! - `vehicle`: one vehicle's link ([`VehicleLink`]): its own UDP socket, a receive task,
//!   heartbeat and TIMESYNC tasks, and the newest telemetry for the control loop;
//!   - `state`: what a link knows of its vehicle (telemetry, heartbeat, counters);
//!   - `shared`: its configuration and what its clones and tasks share (socket, state,
//!     the command awaiting its ACK, the signer), and the one send path;
//!   - `receive`: the receive task, the busy poll, and what one datagram does;
//!   - `command`: commands with retries and their answers;
//!   - [`signing`]: MAVLink 2 signing, one signer and one verifier per link;
//!   - `params`: parameter reads and their values;
//!   - `signal`: the telemetry signal that wakes the control thread;
//!   - `socket`: the socket registered with the runtime for readability only;
//!   - [`gcs`]: the autopilot's telemetry forwarded to the ground stations, decimated.
//! - [`address`]: `HOST:PORT` and `udpout:HOST:PORT` as socket addresses, host names resolved.

pub mod address;
pub(crate) mod axes;
pub mod battery;
pub mod codec;
pub(crate) mod command;
pub(crate) mod delay;
pub(crate) mod echo;
pub(crate) mod gate;
pub mod gcs;
pub(crate) mod params;
mod receive;
pub mod serial;
mod shared;
pub(crate) mod signal;
pub mod signing;
mod socket;
pub(crate) mod state;
pub(crate) mod stats;
pub(crate) mod vehicle;

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

pub(crate) use command::{CommandError, CommandFailure};
pub use shared::LinkConfig;
pub use signal::TelemetrySignal;
pub(crate) use signing::LinkSigning;
pub use socket::DATAGRAM_MAX;
pub(crate) use state::{IdentityProblem, LinkCounters, SpoofingAlarm, Telemetry, TickSnapshot, VehicleClockBound};
pub use vehicle::VehicleLink;

/// The companion's clocks, from one epoch: monotonic time for everything that measures, and
/// the UNIX time of the epoch for the tlog's timestamps (so they never jump backwards).
#[derive(Debug, Clone, Copy)]
pub struct CompanionClock {
    /// The companion's "boot": `time_boot_ms` of its messages counts from here.
    pub(crate) epoch: Instant,
    /// UNIX time of `epoch`, µs.
    pub(crate) epoch_unix_us: u64,
}

impl CompanionClock {
    /// A clock whose epoch is now.
    pub fn start() -> CompanionClock {
        let epoch = Instant::now();
        let epoch_unix_us = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_micros() as u64).unwrap_or(0);
        CompanionClock { epoch, epoch_unix_us }
    }

    /// Time since the epoch.
    pub(crate) fn elapsed(&self, at: Instant) -> Duration {
        at.saturating_duration_since(self.epoch)
    }

    /// Nanoseconds since the epoch (TIMESYNC).
    pub(crate) fn ns(&self, at: Instant) -> i64 {
        i64::try_from(self.elapsed(at).as_nanos()).unwrap_or(i64::MAX)
    }

    /// UNIX time in µs (tlog).
    pub(crate) fn unix_us(&self, at: Instant) -> u64 {
        self.epoch_unix_us + self.elapsed(at).as_micros() as u64
    }

    /// `time_boot_ms` of a message sent at `at`.
    pub(crate) fn boot_ms(&self, at: Instant) -> u32 {
        (self.elapsed(at).as_millis() % (u128::from(u32::MAX) + 1)) as u32
    }
}
