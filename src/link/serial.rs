//! A vehicle on a serial port (`address = "serial:/dev/ttyUSB0:921600"`), reached through an
//! in-process bridge, as `mavlink-routerd` would do it outside: the device in raw mode at the
//! given baud rate, its byte stream cut into MAVLink frames and each frame sent as one UDP
//! datagram to the vehicle's link on loopback; every datagram the link sends is written to the
//! device. The link itself stays what every link is (one UDP socket, the control thread
//! sending on it directly, the decoder reading whole frames per datagram), and it sees the
//! bridge's loopback address as the vehicle's.

use std::fs::{File, OpenOptions};
use std::io::{self, Read, Write};
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::path::Path;

pub(crate) use crate::mission::SerialDevice;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use nix::sys::termios::{self, BaudRate, SetArg, SpecialCharacterIndices};

/// The termios constant of each baud rate a mission may give
/// (`crate::mission::endpoint::SERIAL_BAUD_RATES`, in its order).
const BAUD_RATES: [(u32, BaudRate); 14] = [
    (9_600, BaudRate::B9600),
    (19_200, BaudRate::B19200),
    (38_400, BaudRate::B38400),
    (57_600, BaudRate::B57600),
    (115_200, BaudRate::B115200),
    (230_400, BaudRate::B230400),
    (460_800, BaudRate::B460800),
    (500_000, BaudRate::B500000),
    (576_000, BaudRate::B576000),
    (921_600, BaudRate::B921600),
    (1_000_000, BaudRate::B1000000),
    (1_500_000, BaudRate::B1500000),
    (2_000_000, BaudRate::B2000000),
    (3_000_000, BaudRate::B3000000),
];

/// The longest MAVLink frame: a signed MAVLink 2 frame with a 255-byte payload.
const MAX_FRAME: usize = 12 + 255 + 13;
/// How long a blocked read of the device or the socket waits before looking at the stop flag.
const POLL: Duration = Duration::from_millis(100);

fn baud_rate(baud: u32) -> Option<BaudRate> {
    BAUD_RATES.iter().find(|(b, _)| *b == baud).map(|(_, rate)| *rate)
}

/// Cuts a byte stream into MAVLink frames (v1 `0xFE` and v2 `0xFD`, signed or not), by their
/// length fields alone: bytes before a start marker are skipped; the CRC is the link decoder's
/// to check, which drops a frame the line corrupted.
#[derive(Debug, Default)]
pub(crate) struct Framer {
    pending: Vec<u8>,
    skipped: u64,
}

impl Framer {
    /// Takes `bytes` and hands every frame they complete to `emit`, in order.
    pub(crate) fn push(&mut self, bytes: &[u8], mut emit: impl FnMut(&[u8])) {
        self.pending.extend_from_slice(bytes);
        let mut start = 0;
        loop {
            match self.pending[start..].iter().position(|&b| b == 0xFD || b == 0xFE) {
                Some(k) => {
                    self.skipped += k as u64;
                    start += k;
                }
                None => {
                    self.skipped += (self.pending.len() - start) as u64;
                    start = self.pending.len();
                    break;
                }
            }
            let rest = &self.pending[start..];
            match frame_length(rest) {
                Some(length) if rest.len() >= length => {
                    emit(&rest[..length]);
                    start += length;
                }
                _ => break,
            }
        }
        self.pending.drain(..start);
    }

    /// Bytes that were no part of a frame (line noise, a partial frame at the start).
    #[cfg(test)]
    pub(crate) fn skipped(&self) -> u64 {
        self.skipped
    }
}

/// The length of the frame `rest` starts with, once its header says it.
fn frame_length(rest: &[u8]) -> Option<usize> {
    let payload = usize::from(*rest.get(1)?);
    let length = match rest[0] {
        0xFE => 8 + payload,
        _ => 12 + payload + if rest.get(2)? & 0x01 != 0 { 13 } else { 0 },
    };
    Some(length.min(MAX_FRAME))
}

/// A running bridge: its loopback address (the vehicle's, as the link sees it) and its two
/// threads, stopped when it is dropped.
#[derive(Debug)]
pub struct SerialBridge {
    address: SocketAddr,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl SerialBridge {
    /// Opens `device` and bridges it to the link whose socket is at `link` (a loopback
    /// address). Errors name the device.
    pub fn start(device: &SerialDevice, link: SocketAddr) -> io::Result<SerialBridge> {
        let named = |e: io::Error| io::Error::new(e.kind(), format!("{}: {e}", device.path.display()));
        let port = open_raw(&device.path, device.baud).map_err(named)?;
        let socket = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0))?;
        socket.connect(link)?;
        socket.set_read_timeout(Some(POLL))?;
        let address = socket.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let down = {
            let (port, socket) = (port.try_clone()?, socket.try_clone()?);
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("formation-serial-in".into())
                .spawn(move || device_to_link(port, &socket, &stop))?
        };
        let up = {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("formation-serial-out".into())
                .spawn(move || link_to_device(port, &socket, &stop))?
        };
        Ok(SerialBridge { address, stop, threads: vec![down, up] })
    }

    /// The bridge's loopback address: where the link sends, and where the vehicle's frames
    /// come from.
    pub fn address(&self) -> SocketAddr {
        self.address
    }
}

impl Drop for SerialBridge {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

/// The device opened for reading and writing, raw (no echo, no line discipline), 8N1 at
/// `baud`, a read returning after at most [`POLL`] with what has come.
fn open_raw(path: &Path, baud: u32) -> io::Result<File> {
    let file = OpenOptions::new().read(true).write(true).open(path)?;
    let rate = baud_rate(baud).ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "unsupported baud rate"))?;
    let mut settings = termios::tcgetattr(&file).map_err(io::Error::from)?;
    termios::cfmakeraw(&mut settings);
    termios::cfsetspeed(&mut settings, rate).map_err(io::Error::from)?;
    settings.control_chars[SpecialCharacterIndices::VMIN as usize] = 0;
    settings.control_chars[SpecialCharacterIndices::VTIME as usize] = (POLL.as_millis() / 100) as u8;
    termios::tcsetattr(&file, SetArg::TCSANOW, &settings).map_err(io::Error::from)?;
    Ok(file)
}

/// Device → link: each complete frame one datagram.
fn device_to_link(mut port: File, socket: &UdpSocket, stop: &AtomicBool) {
    let mut framer = Framer::default();
    let mut buffer = [0u8; 4096];
    while !stop.load(Ordering::Relaxed) {
        match port.read(&mut buffer) {
            Ok(n) => framer.push(&buffer[..n], |frame| {
                // A link not listening yet drops the frame, as a lossy radio would.
                let _ = socket.send(frame);
            }),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => {
                tracing::error!("serial link: reading the device failed: {e}; the vehicle's telemetry stops");
                return;
            }
        }
    }
}

/// Link → device: each datagram written whole.
fn link_to_device(mut port: File, socket: &UdpSocket, stop: &AtomicBool) {
    let mut buffer = [0u8; 2048];
    while !stop.load(Ordering::Relaxed) {
        match socket.recv(&mut buffer) {
            Ok(n) => {
                if let Err(e) = port.write_all(&buffer[..n]) {
                    tracing::error!("serial link: writing the device failed: {e}; the vehicle is not commanded");
                    return;
                }
            }
            Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => {}
            // The link not bound yet (ICMP port unreachable on loopback): nothing to carry.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {}
            Err(e) => {
                tracing::error!("serial link: the bridge's socket failed: {e}");
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    #[test]
    fn every_rate_a_mission_accepts_has_its_termios_constant() {
        let rates: Vec<u32> = BAUD_RATES.iter().map(|(b, _)| *b).collect();
        assert_eq!(rates, crate::mission::endpoint::SERIAL_BAUD_RATES);
        assert_eq!(baud_rate(921_600), Some(BaudRate::B921600));
        assert_eq!(baud_rate(12_345), None);
    }

    /// A v2 frame of `payload` bytes (flags `incompat`), a v1 frame, with recognisable bytes.
    fn v2(payload: u8, incompat: u8, fill: u8) -> Vec<u8> {
        let signature = if incompat & 1 != 0 { 13 } else { 0 };
        let mut frame = vec![0xFD, payload, incompat];
        frame.resize(12 + usize::from(payload) + signature, fill);
        frame
    }

    fn v1(payload: u8, fill: u8) -> Vec<u8> {
        let mut frame = vec![0xFE, payload];
        frame.resize(8 + usize::from(payload), fill);
        frame
    }

    #[test]
    fn the_framer_cuts_frames_split_anywhere_and_skips_noise() {
        let frames = [v2(36, 0, 1), v1(9, 2), v2(53, 1, 3), v2(0, 0, 4)];
        let mut stream = vec![0x00, 0x11, 0x22];
        for frame in &frames {
            stream.extend_from_slice(frame);
        }
        // Every split of the stream into two pieces, and bytes one at a time.
        for cut in 0..=stream.len() {
            let mut framer = Framer::default();
            let mut got = Vec::new();
            framer.push(&stream[..cut], |f| got.push(f.to_vec()));
            framer.push(&stream[cut..], |f| got.push(f.to_vec()));
            assert_eq!(got, frames, "cut at {cut}");
            assert_eq!(framer.skipped(), 3);
        }
        let mut framer = Framer::default();
        let mut got = Vec::new();
        for byte in &stream {
            framer.push(std::slice::from_ref(byte), |f| got.push(f.to_vec()));
        }
        assert_eq!(got, frames);
    }

    /// Real frames as the companion encodes them.
    fn frames() -> Vec<Vec<u8>> {
        use crate::link::codec::{attitude_target, encode_into, position_target, Identity};
        let me = Identity { system_id: 1, component_id: 1 };
        let messages = [
            position_target(1, 10, &nalgebra::Vector3::new(1.0, 2.0, 3.0)),
            attitude_target(1, 10, &nalgebra::Quaternion::new(0.9, 0.1, 0.2, 0.3).normalize()),
            position_target(1, 20, &nalgebra::Vector3::new(-1.0, 0.5, 9.0)),
        ];
        messages
            .iter()
            .enumerate()
            .map(|(k, m)| {
                let mut bytes = Vec::new();
                encode_into(&mut bytes, me, k as u8, m);
                bytes
            })
            .collect()
    }

    #[test]
    fn the_bridge_carries_frames_both_ways_over_a_pseudo_terminal() {
        use std::os::fd::AsRawFd;
        let pty = nix::pty::openpty(None, None).expect("a pseudo-terminal");
        let device = std::fs::read_link(format!("/proc/self/fd/{}", pty.slave.as_raw_fd())).expect("its path");
        let link = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
        link.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let bridge = SerialBridge::start(&SerialDevice { path: device, baud: 921_600 }, link.local_addr().unwrap())
            .expect("the bridge starts");
        let mut master = File::from(pty.master);

        // Vehicle to link: the frames, with line noise before them, in pieces that cut them.
        let frames = frames();
        let mut stream = vec![0x55, 0xAA];
        frames.iter().for_each(|f| stream.extend_from_slice(f));
        for piece in stream.chunks(7) {
            master.write_all(piece).unwrap();
        }
        let mut buffer = [0u8; 512];
        for expected in &frames {
            let n = link.recv(&mut buffer).expect("a datagram per frame");
            assert_eq!(&buffer[..n], &expected[..]);
        }

        // Link to vehicle: a datagram comes out of the device whole.
        link.send_to(&frames[1], bridge.address()).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let length = frames[1].len();
        std::thread::spawn(move || {
            let mut out = vec![0u8; length];
            let _ = tx.send(master.read_exact(&mut out).map(|()| out));
        });
        let written = rx.recv_timeout(Duration::from_secs(5)).expect("the device is written").unwrap();
        assert_eq!(written, frames[1]);
        drop(bridge);
    }

    #[test]
    fn a_missing_device_is_named() {
        let device = SerialDevice { path: PathBuf::from("/dev/no-such-tty"), baud: 57_600 };
        let error = SerialBridge::start(&device, "127.0.0.1:9".parse().unwrap()).unwrap_err();
        assert!(error.to_string().starts_with("/dev/no-such-tty: "), "{error}");
    }
}
