//! The link's socket as the async runtime sees it: registered for readability only, with
//! every send made synchronously on a dup of the same socket (see [`ReceiveSocket`]).

use std::net::SocketAddr;

/// Largest UDP datagram: the size of every receive buffer, so no reader truncates a datagram
/// another reader would not.
pub const DATAGRAM_MAX: usize = 65_536;

/// The socket as the runtime sees it: registered for readability only. Every send goes
/// through the `direct` dup, and a registration for writability too (which
/// `tokio::net::UdpSocket` always makes) wakes the runtime each time a sent datagram frees its
/// buffer space: at 254 vehicles that was 254 wake-ups of the network thread per tick, each
/// preempting the control thread in the middle of its sends (`perf sched`: ~7 preemptions
/// a tick, tick p99 1.4–2.8 ms).
#[cfg(unix)]
pub(super) type ReceiveSocket = tokio::io::unix::AsyncFd<std::net::UdpSocket>;
#[cfg(not(unix))]
pub(super) type ReceiveSocket = tokio::net::UdpSocket;

/// Registers `socket` (already non-blocking) with the runtime, for readability only.
#[cfg(unix)]
// tokio deprecates its safe constructors (tokio#8587) because an arbitrary `AsRawFd` may not
// own its descriptor, which could then be closed while registered. A `std::net::UdpSocket`
// owns its descriptor and is moved into the `AsyncFd`, which deregisters before dropping it:
// the case the constructor is sound for, without an `unsafe` block in this crate.
#[allow(deprecated)]
pub(super) fn receive_socket(socket: std::net::UdpSocket) -> std::io::Result<ReceiveSocket> {
    tokio::io::unix::AsyncFd::with_interest(socket, tokio::io::Interest::READABLE)
}

/// Registers `socket` with the runtime (elsewhere than on unix, for both directions).
#[cfg(not(unix))]
pub(super) fn receive_socket(socket: std::net::UdpSocket) -> std::io::Result<ReceiveSocket> {
    tokio::net::UdpSocket::from_std(socket)
}

/// Waits for the next datagram and reads it into `buffer`: its length and sender.
#[cfg(unix)]
pub(super) async fn receive_from(socket: &ReceiveSocket, buffer: &mut [u8]) -> std::io::Result<(usize, SocketAddr)> {
    loop {
        let mut ready = socket.readable().await?;
        // `try_io` clears the readiness on WouldBlock (another reader, e.g. the busy poll,
        // took the datagram), so the next `readable` waits for a new one.
        if let Ok(result) = ready.try_io(|socket| socket.get_ref().recv_from(buffer)) {
            return result;
        }
    }
}

/// Waits for the next datagram and reads it into `buffer`: its length and sender.
#[cfg(not(unix))]
pub(super) async fn receive_from(socket: &ReceiveSocket, buffer: &mut [u8]) -> std::io::Result<(usize, SocketAddr)> {
    socket.recv_from(buffer).await
}
