//! Commands to a vehicle (COMMAND_LONG) and their answers: the first try sent at once, then
//! PROTOCOL.md's retries, and every MAV_RESULT handled by name.

use std::future::Future;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::MavResult;
use tokio::sync::mpsc;

use super::codec::{self, ack_meaning, AckMeaning, VehicleCommand};
use super::shared::{AckWaiter, LinkShared};
use crate::sync::lock;

/// PROTOCOL.md: a command is retried when its COMMAND_ACK has not come 0.5 s after a try.
pub(crate) const COMMAND_TIMEOUT: Duration = Duration::from_millis(500);
/// Retransmissions after the first try (PROTOCOL.md: 3).
pub(crate) const COMMAND_RETRIES: u8 = 3;

/// Why a command did not succeed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("vehicle {vehicle}: {command}: {failure}")]
pub(crate) struct CommandError {
    /// The vehicle's name (its id, or `NAME/ID` on a mission's network).
    pub(crate) vehicle: crate::mission::VehicleName,
    /// The command, as its first try was sent.
    pub(crate) command: VehicleCommand,
    /// How it failed.
    pub(crate) failure: CommandFailure,
}

/// How a command failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub(crate) enum CommandFailure {
    /// The vehicle answered with a refusal.
    #[error("refused with MAV_RESULT_{result_name}")]
    Refused {
        /// The MAV_RESULT the vehicle answered.
        result: MavResult,
        /// Its name without the `MAV_RESULT_` prefix.
        result_name: &'static str,
    },
    /// No COMMAND_ACK after every try.
    #[error("no COMMAND_ACK after {tries} tries {timeout_ms} ms apart")]
    NoAnswer {
        /// Tries made: the first and every retransmission.
        tries: u8,
        /// The wait after each try, ms.
        timeout_ms: u64,
    },
    /// The vehicle's address is not known yet.
    #[error("its address is not known (no frame received from it yet)")]
    NoPeer,
    /// The wait was given up without an answer: a newer command on the same link took over
    /// the ACK (ACKs carry only the MAV_CMD), or the link is gone.
    #[error("the link is closed")]
    Closed,
}

/// Clears the link's ACK waiter, if it is still this command's, when the command's future
/// ends or is dropped.
struct ClearWaiter<'a> {
    shared: &'a LinkShared,
    serial: u64,
}

impl Drop for ClearWaiter<'_> {
    fn drop(&mut self) {
        let mut waiter = lock(&self.shared.ack_waiter);
        if waiter.as_ref().is_some_and(|w| w.serial == self.serial) {
            *waiter = None;
        }
    }
}

/// Sends `command` at once and returns the future that waits for its answer (see
/// [`super::VehicleLink::command`]).
pub(super) fn command(
    shared: Arc<LinkShared>,
    command: VehicleCommand,
) -> impl Future<Output = Result<(), CommandError>> + Send + 'static {
    let vehicle = shared.config.vehicle_id;
    let (tx, rx) = mpsc::unbounded_channel();
    let has_peer = lock(&shared.peer).is_some();
    let serial = shared.command_serial.fetch_add(1, Ordering::Relaxed);
    if has_peer {
        *lock(&shared.ack_waiter) = Some(AckWaiter { command: command.mav_cmd(), results: tx, serial });
        lock(&shared.state).counters.commands += 1;
        let mut scratch = Vec::with_capacity(64);
        shared.send(&mut scratch, &[codec::command_long(vehicle, &command, 0)], None);
    }
    async move {
        let vehicle = shared.config.label();
        if !has_peer {
            return Err(CommandError { vehicle, command, failure: CommandFailure::NoPeer });
        }
        let _clear = ClearWaiter { shared: &shared, serial };
        answer(&shared, command, rx).await.map_err(|failure| CommandError { vehicle, command, failure })
    }
}

/// Waits for the COMMAND_ACK of `command`, whose first try is out, retransmitting it after
/// each [`COMMAND_TIMEOUT`] without an answer; `IN_PROGRESS` extends the wait without a
/// retransmission.
async fn answer(
    shared: &LinkShared,
    command: VehicleCommand,
    mut results: mpsc::UnboundedReceiver<MavResult>,
) -> Result<(), CommandFailure> {
    let mut scratch = Vec::with_capacity(64);
    for confirmation in 0..=COMMAND_RETRIES {
        if confirmation > 0 {
            lock(&shared.state).counters.command_retries += 1;
            shared.send(&mut scratch, &[codec::command_long(shared.config.vehicle_id, &command, confirmation)], None);
        }
        let mut deadline = tokio::time::Instant::now() + COMMAND_TIMEOUT;
        loop {
            match tokio::time::timeout_at(deadline, results.recv()).await {
                Ok(Some(result)) => match ack_meaning(result) {
                    (AckMeaning::Accepted, _) => return Ok(()),
                    (AckMeaning::InProgress, _) => deadline = tokio::time::Instant::now() + COMMAND_TIMEOUT,
                    (AckMeaning::Refused, result_name) => return Err(CommandFailure::Refused { result, result_name }),
                },
                Ok(None) => return Err(CommandFailure::Closed),
                Err(_elapsed) => break,
            }
        }
    }
    Err(CommandFailure::NoAnswer { tries: COMMAND_RETRIES + 1, timeout_ms: COMMAND_TIMEOUT.as_millis() as u64 })
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::common::{MavCmd, MavMessage, COMMAND_ACK_DATA};

    use super::*;
    use crate::link::codec::{encode_into, Identity};
    use crate::link::{CompanionClock, LinkConfig, TelemetrySignal, VehicleLink};

    #[tokio::test(flavor = "current_thread")]
    async fn an_older_commands_end_leaves_the_newer_commands_waiter_alone() {
        let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let companion = Identity { system_id: 245, component_id: 191 };
        let config = LinkConfig::new(1, companion, Some(vehicle.local_addr().unwrap()));
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let link =
            VehicleLink::start(socket, config, CompanionClock::start(), None, Arc::new(TelemetrySignal::default()))
                .unwrap();

        // The older command is waiting (polled once), then a newer one replaces it.
        let mut older = Box::pin(link.command(VehicleCommand::Arm));
        tokio::select! {
            biased;
            _ = &mut older => panic!("answered before any ACK"),
            () = std::future::ready(()) => {}
        }
        let newer = link.command(VehicleCommand::Disarm);
        // The older one's future ends after the newer was registered, as an aborted task's does.
        drop(older);

        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_ACCEPTED,
            target_system: 245,
            target_component: 191,
            ..Default::default()
        });
        let mut bytes = Vec::new();
        encode_into(&mut bytes, Identity { system_id: 1, component_id: 1 }, 0, &ack);
        vehicle.send_to(&bytes, link.local_address()).unwrap();

        let answer = tokio::time::timeout(COMMAND_TIMEOUT / 2, newer).await;
        assert_eq!(answer, Ok(Ok(())), "the newer command got its ACK on the first try");
        assert_eq!(link.state().counters.command_retries, 0);
    }
}
