//! The receive side of the vehicles' sockets: one tokio task per socket decodes each datagram
//! as it arrives and queues it, tagged with its vehicle, for the world's thread, which takes it
//! in between ticks (or while a lockstep barrier waits). Sending needs no task: the world
//! writes to a duplicate of each descriptor directly.

use std::net::SocketAddr;
use std::time::Duration;

use tokio::sync::mpsc;
use tokio::task::JoinHandle;

use crate::codec::{decode_datagram, Datagram};

/// Capacity of the queue from the receive tasks to the world, in datagrams; a full queue
/// makes the tasks wait, so the sockets' own buffers take the excess.
const RECEIVE_QUEUE: usize = 8192;
/// Largest UDP payload.
const DATAGRAM_MAX: usize = 65_536;

/// A datagram as received, decoded, on its way through the fault layer.
#[derive(Debug, Clone)]
pub(super) struct Arrival {
    /// The sender (becomes a peer of the vehicle if it speaks MAVLink to it).
    pub(super) from: SocketAddr,
    pub(super) datagram: Datagram,
}

/// What a receive task queues for the world.
pub(super) struct ReceivedDatagram {
    /// Index of the receiving vehicle in [`super::WorldConfig::vehicles`].
    pub(super) vehicle: usize,
    pub(super) arrival: Arrival,
}

/// The receive tasks of a world's sockets, and what the world keeps of them.
pub(super) struct Receivers {
    /// The tasks, aborted when the world stops.
    pub(super) tasks: Vec<JoinHandle<()>>,
    /// One send descriptor per vehicle, in order (the sockets as given).
    pub(super) senders: Vec<std::net::UdpSocket>,
    /// Every task's datagrams, in arrival order.
    pub(super) queue: mpsc::Receiver<ReceivedDatagram>,
}

/// Spawns a receive task on a duplicate of each socket (on the current runtime). A socket
/// that cannot be registered with tokio is logged and left without one: that vehicle still
/// sends, but hears no client.
pub(super) fn spawn_receivers(sockets: Vec<std::net::UdpSocket>) -> Receivers {
    let (queue_tx, queue) = mpsc::channel(RECEIVE_QUEUE);
    let mut tasks = Vec::new();
    let mut senders = Vec::new();
    for (index, socket) in sockets.into_iter().enumerate() {
        // One descriptor to receive (tokio), a duplicate to send without readiness tracking.
        let receiver = socket.try_clone().and_then(tokio::net::UdpSocket::from_std);
        match receiver {
            Ok(receiver) => tasks.push(tokio::spawn(receive(index, receiver, queue_tx.clone()))),
            Err(error) => {
                tracing::error!(index, %error, "cannot register a socket: this vehicle will not hear clients")
            }
        }
        senders.push(socket);
    }
    Receivers { tasks, senders, queue }
}

/// Receives on `socket` until the world drops its end of the queue.
async fn receive(vehicle: usize, socket: tokio::net::UdpSocket, queue: mpsc::Sender<ReceivedDatagram>) {
    let mut buffer = vec![0u8; DATAGRAM_MAX];
    loop {
        match socket.recv_from(&mut buffer).await {
            Ok((length, from)) => {
                let datagram = decode_datagram(&buffer[..length]);
                let received = ReceivedDatagram { vehicle, arrival: Arrival { from, datagram } };
                if queue.send(received).await.is_err() {
                    return;
                }
            }
            Err(error) => {
                // ICMP errors of earlier sends (e.g. connection refused) surface here; they are
                // about a peer, not this socket. Pause a little so a persistent error cannot spin.
                tracing::debug!(vehicle, %error, "receive error");
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        }
    }
}
