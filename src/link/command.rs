//! Commands to a vehicle (COMMAND_LONG) and their answers: the first try sent at once, then
//! PROTOCOL.md's retries, and every MAV_RESULT handled by name.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::MavResult;
use tokio::sync::mpsc;

use super::codec::{self, ack_meaning, AckMeaning, VehicleCommand};
use super::vehicle::LinkShared;
use crate::sync::lock;

/// PROTOCOL.md: a command is retried when its COMMAND_ACK has not come 0.5 s after a try.
pub const COMMAND_TIMEOUT: Duration = Duration::from_millis(500);
/// Retransmissions after the first try (PROTOCOL.md: 3).
pub const COMMAND_RETRIES: u8 = 3;

/// Why a command did not succeed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("vehicle {vehicle}: {command}: {failure}")]
pub struct CommandError {
    /// The vehicle.
    pub vehicle: u8,
    /// The command.
    pub command: VehicleCommand,
    /// What happened.
    pub failure: CommandFailure,
}

/// How a command failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandFailure {
    /// The vehicle answered with a refusal.
    #[error("refused with MAV_RESULT_{result_name}")]
    Refused {
        /// The result.
        result: MavResult,
        /// Its name.
        result_name: &'static str,
    },
    /// No COMMAND_ACK after every try.
    #[error("no COMMAND_ACK after {tries} tries {timeout_ms} ms apart")]
    NoAnswer {
        /// Tries made.
        tries: u8,
        /// Wait per try.
        timeout_ms: u64,
    },
    /// The vehicle's address is not known yet.
    #[error("its address is not known (no frame received from it yet)")]
    NoPeer,
    /// The link is closed.
    #[error("the link is closed")]
    Closed,
}

/// Clears the link's ACK waiter when the command's future ends or is dropped.
struct ClearWaiter<'a>(&'a LinkShared);

impl Drop for ClearWaiter<'_> {
    fn drop(&mut self) {
        *lock(&self.0.ack_waiter) = None;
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
    if has_peer {
        *lock(&shared.ack_waiter) = Some((command.mav_cmd(), tx));
        lock(&shared.state).counters.commands += 1;
        let mut scratch = Vec::with_capacity(64);
        shared.send(&mut scratch, &[codec::command_long(vehicle, &command, 0)]);
    }
    async move {
        if !has_peer {
            return Err(CommandError { vehicle, command, failure: CommandFailure::NoPeer });
        }
        let _clear = ClearWaiter(&shared);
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
            shared.send(&mut scratch, &[codec::command_long(shared.config.vehicle_id, &command, confirmation)]);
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
