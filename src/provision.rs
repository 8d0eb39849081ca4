//! `formation provision`: gives every vehicle of a mission its signing key with SETUP_SIGNING,
//! the spec's provisioning message, and confirms it by the vehicle's next frame verifying with
//! that key. Separate from `fly` on purpose: SETUP_SIGNING carries the key in clear, so it is
//! sent once, over a link the operator trusts (a cable, a bench network), never on every
//! flight over the radio; the flights then only ever send signatures.
//!
//! For each vehicle, each step bounded by the timeout: hear its heartbeat; send SETUP_SIGNING
//! (itself signed with the key, which a vehicle already signing with it needs) every 0.5 s
//! until a frame signed with the key arrives, and stop when its heartbeat says it is armed
//! (PX4 rejects signing key changes while armed, and so does the built-in SITL). A vehicle whose frames already verify with the
//! key is left as it is; one that signs with another key is reported, since only a frame
//! signed with its current key could change it.

use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavMessage, SETUP_SIGNING_DATA};

use crate::daemon::VehicleEndpoint;
use crate::keyfile::{KeyFileError, SigningKey};
use crate::link::codec::{Identity, AUTOPILOT_COMPONENT_ID};
use crate::link::{signing, CompanionClock, LinkConfig, LinkSigning, TelemetrySignal, VehicleLink};
use crate::mission::Mission;

/// How often SETUP_SIGNING is sent again until the vehicle signs (PROTOCOL.md's command
/// retry period: a lost datagram costs this much).
const RESEND: Duration = Duration::from_millis(500);
/// How often the link is looked at while waiting.
const POLL: Duration = Duration::from_millis(10);

/// The timeouts taken for each step of one vehicle (its heartbeat, then its first signed
/// frame), s.
pub const TIMEOUT_RANGE_S: std::ops::RangeInclusive<f64> = 0.1..=3600.0;

/// A timeout outside [`TIMEOUT_RANGE_S`], or not a number.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("--timeout {0}: expected a number of seconds from 0.1 to 3600")]
pub struct TimeoutError(pub f64);

/// The wait of each step, from `seconds` in [`TIMEOUT_RANGE_S`].
pub fn timeout(seconds: f64) -> Result<Duration, TimeoutError> {
    if !(seconds.is_finite() && TIMEOUT_RANGE_S.contains(&seconds)) {
        return Err(TimeoutError(seconds));
    }
    Ok(Duration::from_secs_f64(seconds))
}

/// What provisioning did to one vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Provisioned {
    /// It took the key: its frames are now signed with it.
    KeySet,
    /// Its frames already verified with the key: nothing was sent.
    AlreadySigning,
}

/// Why a vehicle was not provisioned.
#[derive(Debug, thiserror::Error)]
pub enum ProvisionError {
    /// The mission names no key for this vehicle.
    #[error(
        "vehicle {vehicle}: the mission names no signing key for it (signing.key_file or vehicles[].signing_key_file)"
    )]
    NoKey {
        /// The vehicle.
        vehicle: u8,
    },
    /// A key file could not be used.
    #[error(transparent)]
    KeyFile(#[from] KeyFileError),
    /// Its socket could not be set up.
    #[error("vehicle {vehicle}: cannot set up its socket")]
    Socket {
        /// The vehicle.
        vehicle: u8,
        /// What the OS said.
        source: std::io::Error,
    },
    /// No heartbeat within the timeout.
    #[error("vehicle {vehicle}: no heartbeat within {timeout_s} s on {listening}")]
    NoHeartbeat {
        /// The vehicle.
        vehicle: u8,
        /// The socket it was listened for on.
        listening: std::net::SocketAddr,
        /// The timeout, s.
        timeout_s: f64,
    },
    /// Its frames are signed with another key.
    #[error(
        "vehicle {vehicle}: {frames} frames received on {listening} signed with another key; clear its key first (only a SETUP_SIGNING signed with its current key can change it)"
    )]
    OtherKey {
        /// The vehicle.
        vehicle: u8,
        /// The socket the frames came in on.
        listening: std::net::SocketAddr,
        /// Frames that failed the signature check.
        frames: u64,
    },
    /// Armed: key changes are refused.
    #[error("vehicle {vehicle} is armed: signing key changes need it disarmed (as PX4 requires)")]
    Armed {
        /// The vehicle.
        vehicle: u8,
    },
    /// SETUP_SIGNING sent, but nothing signed with the key came back.
    #[error(
        "vehicle {vehicle}: no frame signed with the key on {listening} within {timeout_s} s of SETUP_SIGNING (sent {sent} times): it ignored or refused it"
    )]
    NotConfirmed {
        /// The vehicle.
        vehicle: u8,
        /// The socket listened on.
        listening: std::net::SocketAddr,
        /// The timeout, s.
        timeout_s: f64,
        /// SETUP_SIGNING messages sent.
        sent: u32,
    },
}

/// Provisions every vehicle of `mission` with its key, one after the other, on its socket
/// (`endpoints`, in mission order, as `fly` binds them); returns each vehicle's result. Must
/// be called inside a tokio runtime.
pub async fn run(
    mission: &Mission,
    endpoints: Vec<VehicleEndpoint>,
    timeout: Duration,
) -> Vec<(u8, Result<Provisioned, ProvisionError>)> {
    let keys = match signing::for_mission(&mission.signing) {
        Ok(keys) => keys,
        Err(error) => return vec![(0, Err(error.into()))],
    };
    let identity = Identity { system_id: mission.fly.system_id, component_id: mission.fly.component_id };
    let clock = CompanionClock::start();
    let mut results = Vec::with_capacity(mission.vehicles.len());
    for ((spec, endpoint), key) in mission.vehicles.iter().zip(endpoints).zip(keys) {
        let vehicle = spec.id;
        let result = match key {
            None => Err(ProvisionError::NoKey { vehicle }),
            Some(LinkSigning { key, .. }) => {
                // Verify with the key, but take unsigned frames: the vehicle has no key yet.
                let signing = Some(LinkSigning { key: key.clone(), require: false });
                let config = LinkConfig { signing, ..LinkConfig::new(vehicle, identity, endpoint.peer) };
                let signal = std::sync::Arc::new(TelemetrySignal::default());
                match VehicleLink::start(endpoint.socket, config, clock, None, signal) {
                    Ok(link) => provision_one(&link, &key, clock, timeout).await,
                    Err(source) => Err(ProvisionError::Socket { vehicle, source }),
                }
            }
        };
        results.push((vehicle, result));
    }
    results
}

/// One vehicle, on its link (which signs with `key` and verifies with it).
async fn provision_one(
    link: &VehicleLink,
    key: &SigningKey,
    clock: CompanionClock,
    timeout: Duration,
) -> Result<Provisioned, ProvisionError> {
    let (vehicle, listening) = (link.vehicle_id(), link.local_address());
    let timeout_s = timeout.as_secs_f64();
    let heard = wait(timeout, || link.heartbeat().is_some()).await;
    let signing = link.state().counters.signing;
    if !heard {
        return Err(match signing.dropped.bad_signature {
            0 => ProvisionError::NoHeartbeat { vehicle, listening, timeout_s },
            frames => ProvisionError::OtherKey { vehicle, listening, frames },
        });
    }
    if signing.signed_in > 0 {
        return Ok(Provisioned::AlreadySigning);
    }
    let deadline = Instant::now() + timeout;
    let mut scratch = Vec::with_capacity(128);
    let mut sent = 0;
    while Instant::now() < deadline {
        // The newest heartbeat each time: the first ones read may have waited in the socket.
        if link.heartbeat().is_some_and(|h| h.value.armed) {
            return Err(ProvisionError::Armed { vehicle });
        }
        let initial_timestamp = signing::timestamp(clock.unix_us(Instant::now()));
        link.send_now(&mut scratch, &[setup_signing(vehicle, key, initial_timestamp)]);
        sent += 1;
        if wait(RESEND.min(deadline - Instant::now()), || link.state().counters.signing.signed_in > 0).await {
            return Ok(Provisioned::KeySet);
        }
    }
    Err(ProvisionError::NotConfirmed { vehicle, listening, timeout_s, sent })
}

/// SETUP_SIGNING giving `vehicle`'s autopilot `key`.
fn setup_signing(vehicle: u8, key: &SigningKey, initial_timestamp: u64) -> MavMessage {
    MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
        initial_timestamp,
        target_system: vehicle,
        target_component: AUTOPILOT_COMPONENT_ID,
        secret_key: *key.bytes(),
    })
}

/// Polls `done` every [`POLL`] until it holds (true) or `timeout` passes (false).
async fn wait(timeout: Duration, done: impl Fn() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if done() {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        tokio::time::sleep(POLL).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_timeout_is_taken_from_0_1_to_3600_s_and_refused_outside() {
        assert_eq!(timeout(0.1), Ok(Duration::from_millis(100)));
        assert_eq!(timeout(3600.0), Ok(Duration::from_secs(3600)));
        for bad in [0.09, 3600.5, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(
                timeout(bad).unwrap_err().to_string(),
                format!("--timeout {bad}: expected a number of seconds from 0.1 to 3600")
            );
        }
    }
}
