//! The operator's socket: `RUN_DIR/ctl.sock`, a Unix stream socket through which
//! `formation ctl RUN_DIR WORD` asks a flying mission to pause, resume, land, return, skip a
//! leg, hold or tell its status. One line in (a word of [`OperatorCommand::WORDS`]), one line
//! out ([`OperatorReply::line`]), then the server closes; docs/PROTOCOL.md, "The operator's
//! socket", is the contract.
//!
//! The socket is its owner's only (mode 0600) from the first instant anyone could reach it:
//! it is bound inside a private directory (mode 0700) of the run directory, given mode 0600
//! there, and only then renamed to `ctl.sock`. Changing the process's umask instead would
//! also change the mode of every file the flight's other threads create meanwhile.

use std::io;
use std::os::unix::fs::{DirBuilderExt, FileTypeExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use serde::Serialize;
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::{oneshot, Semaphore};
use tokio::task::{JoinHandle, JoinSet};

use super::operator::{CommandSource, OperatorCommand, OperatorPort, OperatorReply, Verdict};

/// The socket's name in the run directory.
pub const CTL_SOCKET: &str = "ctl.sock";

/// The longest request line, in bytes, its `\n` included: the longest word is 6 bytes, so
/// anything near this is no command, and nothing longer is ever read.
pub const MAX_LINE: usize = 64;

/// How long a client has, from its connection, to send its line; one that sends nothing
/// within it is answered DENIED and closed.
pub const READ_TIMEOUT: Duration = Duration::from_secs(5);

/// Connections served at once; the next ones are answered TEMPORARILY_REJECTED at once.
pub const MAX_CONNECTIONS: usize = 8;

/// How long writing the answer may take before the client is given up (one line fits any
/// socket buffer, so only a client that stopped reading waits this long).
const WRITE_TIMEOUT: Duration = Duration::from_secs(1);

/// How long [`CtlServer::finish`] lets connections under way finish their answer.
const FINISH_GRACE: Duration = Duration::from_secs(1);

/// The longest path `sun_path` holds (108 bytes with its terminating NUL, on Linux).
const MAX_SOCKET_PATH: usize = 107;

/// Why the operator's socket could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum CtlError {
    /// Another flight accepts connections on the socket.
    #[error("{path}: another flight answers on this socket; stop it, or give this flight another --out")]
    Live {
        /// The socket.
        path: PathBuf,
    },
    /// Something other than a socket has the socket's name; it is left alone.
    #[error("{path} exists and is not a socket: left alone; move it, or give the flight another --out")]
    NotASocket {
        /// The file in the way.
        path: PathBuf,
    },
    /// The path does not fit a Unix socket address.
    #[error(
        "{path}: {len} bytes, but a Unix socket's path is at most {MAX_SOCKET_PATH}; give the flight a shorter --out"
    )]
    PathTooLong {
        /// The socket path (or the private one it is bound at first).
        path: PathBuf,
        /// Its length in bytes.
        len: usize,
    },
    /// [`CtlServer::start`] was called outside a tokio runtime.
    #[error("the operator's socket needs a running tokio runtime")]
    NoRuntime,
    /// A file system or socket call failed.
    #[error("{what} {path}")]
    Io {
        /// What was being done (`binding`, `renaming to`, ...).
        what: &'static str,
        /// The path it was done to.
        path: PathBuf,
        /// What the OS said.
        source: io::Error,
    },
}

/// What the socket has seen, for `links.json`.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct CtlCounts {
    /// Connections accepted, whatever came of them.
    pub connections: u64,
    /// Commands passed to the dispatcher (each answered with the dispatcher's reply).
    pub commands: u64,
    /// Lines answered DENIED without reaching the dispatcher: an unknown word, an empty line,
    /// a line over [`MAX_LINE`] bytes or not UTF-8.
    pub refused: u64,
    /// Clients that sent no line: hung up at once, or silent for [`READ_TIMEOUT`].
    pub silent: u64,
    /// Connections answered TEMPORARILY_REJECTED because [`MAX_CONNECTIONS`] were being served.
    pub busy: u64,
}

/// The counters, shared by the accepting task and the connections' tasks.
#[derive(Debug, Default)]
struct Counters {
    connections: AtomicU64,
    commands: AtomicU64,
    refused: AtomicU64,
    silent: AtomicU64,
    busy: AtomicU64,
}

impl Counters {
    fn add(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }

    fn snapshot(&self) -> CtlCounts {
        CtlCounts {
            connections: self.connections.load(Ordering::Relaxed),
            commands: self.commands.load(Ordering::Relaxed),
            refused: self.refused.load(Ordering::Relaxed),
            silent: self.silent.load(Ordering::Relaxed),
            busy: self.busy.load(Ordering::Relaxed),
        }
    }
}

/// The operator's socket of one flight, accepting until [`CtlServer::finish`].
#[derive(Debug)]
pub struct CtlServer {
    path: PathBuf,
    /// The socket file's device and inode: only this file is removed at the end, not one
    /// another flight has put in its place since.
    identity: (u64, u64),
    counters: Arc<Counters>,
    stop: Option<oneshot::Sender<()>>,
    task: Option<JoinHandle<()>>,
}

impl CtlServer {
    /// Binds `run_dir/ctl.sock` (mode 0600) and answers on it, each request asked of `port` as
    /// [`CommandSource::Shell`]. A socket file nobody accepts on (left by a killed flight) is
    /// replaced; one a flight answers on is refused ([`CtlError::Live`]). Must be called inside
    /// a tokio runtime, which runs the accepting task.
    pub fn start(run_dir: &Path, port: OperatorPort) -> Result<CtlServer, CtlError> {
        CtlServer::start_with(run_dir, port, READ_TIMEOUT)
    }

    /// [`CtlServer::start`] with another time for a client to send its line.
    fn start_with(run_dir: &Path, port: OperatorPort, read_timeout: Duration) -> Result<CtlServer, CtlError> {
        tokio::runtime::Handle::try_current().map_err(|_| CtlError::NoRuntime)?;
        let path = run_dir.join(CTL_SOCKET);
        check_length(&path)?;
        check_existing(&path)?;
        let listener = bind_private(run_dir, &path)?;
        let metadata = std::fs::symlink_metadata(&path).map_err(io_error("inspecting", &path))?;
        let counters = Arc::new(Counters::default());
        let (stop, stopped) = oneshot::channel();
        let task = tokio::spawn(serve(listener, port, Arc::clone(&counters), stopped, read_timeout));
        Ok(CtlServer { path, identity: (metadata.dev(), metadata.ino()), counters, stop: Some(stop), task: Some(task) })
    }

    /// The socket's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What the socket has seen so far.
    pub fn counts(&self) -> CtlCounts {
        self.counters.snapshot()
    }

    /// Stops accepting, lets the connections under way answer (for at most 1 s; a
    /// dispatcher that is gone makes them answer FAILED at once), and removes the socket
    /// file. Returns the final counts.
    pub async fn finish(mut self) -> CtlCounts {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(task) = self.task.take() {
            if let Err(error) = task.await {
                tracing::warn!("the operator's socket task ended badly: {error}");
            }
        }
        self.remove_file();
        self.counters.snapshot()
    }

    /// Removes the socket file if it is still the one this server bound.
    fn remove_file(&self) {
        let ours = std::fs::symlink_metadata(&self.path).is_ok_and(|m| (m.dev(), m.ino()) == self.identity);
        if ours {
            if let Err(error) = std::fs::remove_file(&self.path) {
                tracing::warn!("removing {}: {error}", self.path.display());
            }
        }
    }
}

impl Drop for CtlServer {
    /// Without [`CtlServer::finish`] (an early return): stops at once and removes the file.
    fn drop(&mut self) {
        if let Some(task) = self.task.take() {
            task.abort();
            self.remove_file();
        }
    }
}

fn io_error(what: &'static str, path: &Path) -> impl FnOnce(io::Error) -> CtlError {
    let path = path.to_path_buf();
    move |source| CtlError::Io { what, path, source }
}

fn check_length(path: &Path) -> Result<(), CtlError> {
    let len = path.as_os_str().len();
    if len > MAX_SOCKET_PATH {
        return Err(CtlError::PathTooLong { path: path.to_path_buf(), len });
    }
    Ok(())
}

/// Refuses a live socket or a file that is no socket at `path`; a stale socket (connecting is
/// refused: nobody listens) is left for the rename to replace.
fn check_existing(path: &Path) -> Result<(), CtlError> {
    let metadata = match std::fs::symlink_metadata(path) {
        Ok(metadata) => metadata,
        Err(error) if error.kind() == io::ErrorKind::NotFound => return Ok(()),
        Err(error) => return Err(io_error("inspecting", path)(error)),
    };
    if !metadata.file_type().is_socket() {
        return Err(CtlError::NotASocket { path: path.to_path_buf() });
    }
    // Connecting to a Unix socket does not wait: it succeeds, or is refused at once.
    match std::os::unix::net::UnixStream::connect(path) {
        Ok(_) => Err(CtlError::Live { path: path.to_path_buf() }),
        Err(error) if matches!(error.kind(), io::ErrorKind::ConnectionRefused | io::ErrorKind::NotFound) => {
            tracing::info!("{}: replacing the socket a flight left behind (nobody answers on it)", path.display());
            Ok(())
        }
        // EAGAIN: a listener whose backlog is full, so alive.
        Err(error) if error.kind() == io::ErrorKind::WouldBlock => Err(CtlError::Live { path: path.to_path_buf() }),
        Err(error) => Err(io_error("checking whether a flight answers on", path)(error)),
    }
}

/// Binds the socket in a private directory of `run_dir`, gives it mode 0600 there and renames
/// it to `path`, so it is never reachable by others, even for an instant.
fn bind_private(run_dir: &Path, path: &Path) -> Result<UnixListener, CtlError> {
    let private = run_dir.join(format!(".ctl-{}", std::process::id()));
    let bound = private.join(CTL_SOCKET);
    check_length(&bound)?;
    if private.exists() {
        // Left by an earlier flight of this process id; it held nothing but a socket.
        std::fs::remove_dir_all(&private).map_err(io_error("removing", &private))?;
    }
    std::fs::DirBuilder::new().mode(0o700).create(&private).map_err(io_error("creating", &private))?;
    let result = bind_and_move(&bound, path);
    if let Err(error) = std::fs::remove_dir_all(&private) {
        tracing::warn!("removing {}: {error}", private.display());
    }
    result
}

fn bind_and_move(bound: &Path, path: &Path) -> Result<UnixListener, CtlError> {
    let listener = UnixListener::bind(bound).map_err(io_error("binding", bound))?;
    std::fs::set_permissions(bound, std::fs::Permissions::from_mode(0o600))
        .map_err(io_error("setting mode 0600 on", bound))?;
    std::fs::rename(bound, path).map_err(io_error("renaming to", path))?;
    Ok(listener)
}

/// Accepts until `stopped`, each connection in its own task, at most [`MAX_CONNECTIONS`] at
/// once; then gives those under way [`FINISH_GRACE`] to answer.
async fn serve(
    listener: UnixListener,
    port: OperatorPort,
    counters: Arc<Counters>,
    mut stopped: oneshot::Receiver<()>,
    read_timeout: Duration,
) {
    let permits = Arc::new(Semaphore::new(MAX_CONNECTIONS));
    let mut connections = JoinSet::new();
    loop {
        tokio::select! {
            _ = &mut stopped => break,
            Some(_) = connections.join_next(), if !connections.is_empty() => {}
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => {
                    Counters::add(&counters.connections);
                    let Ok(permit) = Arc::clone(&permits).try_acquire_owned() else {
                        Counters::add(&counters.busy);
                        refuse_busy(stream);
                        continue;
                    };
                    let (port, counters) = (port.clone(), Arc::clone(&counters));
                    connections.spawn(async move {
                        answer(stream, &port, &counters, read_timeout).await;
                        drop(permit);
                    });
                }
                Err(error) => {
                    // Out of file descriptors, say: wait rather than spin on the error.
                    tracing::warn!("the operator's socket: accepting: {error}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
        }
    }
    drop(listener);
    let _ = tokio::time::timeout(FINISH_GRACE, async { while connections.join_next().await.is_some() {} }).await;
}

/// The answer to a connection over the bound: one non-blocking write, never waiting (the line
/// fits the empty socket buffer of a new connection). Written by the std stream, a plain
/// system call: tokio's `try_write` would refuse until its reactor has seen the new socket
/// writable.
fn refuse_busy(stream: UnixStream) {
    use std::io::Write;
    let reply = OperatorReply::new(
        Verdict::TemporarilyRejected,
        format!("{MAX_CONNECTIONS} commands are being answered; ask again"),
    );
    if let Ok(mut stream) = stream.into_std() {
        let _ = stream.write(format!("{}\n", reply.line()).as_bytes());
    }
}

/// Reads one connection's line, asks the dispatcher if it is a command, and writes the answer.
async fn answer(stream: UnixStream, port: &OperatorPort, counters: &Counters, read_timeout: Duration) {
    let reply = match tokio::time::timeout(read_timeout, read_line(&stream)).await {
        Err(_) => {
            Counters::add(&counters.silent);
            OperatorReply::new(Verdict::Denied, format!("no command within {} s", read_timeout.as_secs_f64()))
        }
        Ok(Err(_)) | Ok(Ok(Request::HungUp)) => {
            Counters::add(&counters.silent);
            return;
        }
        Ok(Ok(Request::Refused(why))) => {
            Counters::add(&counters.refused);
            OperatorReply::new(Verdict::Denied, why)
        }
        Ok(Ok(Request::Command(command))) => {
            Counters::add(&counters.commands);
            port.ask(command, CommandSource::Shell).await
        }
    };
    // The protocol is one line: a reply's text never ends it early.
    let line = format!("{}\n", reply.line().replace(['\n', '\r'], " "));
    let _ = tokio::time::timeout(WRITE_TIMEOUT, write_all(&stream, line.as_bytes())).await;
}

/// What a connection's line asks.
#[derive(Debug, PartialEq)]
enum Request {
    /// A word of [`OperatorCommand::WORDS`].
    Command(OperatorCommand),
    /// No command, and why (the text of the DENIED answer).
    Refused(String),
    /// The client closed without sending a byte.
    HungUp,
}

/// Reads up to the first `\n` (or the end of the stream), never more than [`MAX_LINE`] bytes.
async fn read_line(stream: &UnixStream) -> io::Result<Request> {
    let mut line = Vec::with_capacity(MAX_LINE);
    let mut chunk = [0u8; MAX_LINE];
    loop {
        stream.readable().await?;
        let n = match stream.try_read(&mut chunk[..MAX_LINE - line.len()]) {
            Ok(n) => n,
            Err(error) if error.kind() == io::ErrorKind::WouldBlock => continue,
            Err(error) => return Err(error),
        };
        if n == 0 {
            return Ok(if line.is_empty() { Request::HungUp } else { classify(&line) });
        }
        line.extend_from_slice(&chunk[..n]);
        if let Some(end) = line.iter().position(|&b| b == b'\n') {
            return Ok(classify(&line[..end]));
        }
        if line.len() == MAX_LINE {
            return Ok(Request::Refused(format!("the line is over {MAX_LINE} bytes; send one word")));
        }
    }
}

/// The request of one line, without its `\n` (a `\r` before it, as some terminals send, is
/// dropped).
fn classify(line: &[u8]) -> Request {
    let line = line.strip_suffix(b"\r").unwrap_or(line);
    let Ok(word) = std::str::from_utf8(line) else {
        return Request::Refused("the line is not UTF-8; send one word".to_owned());
    };
    if word.is_empty() {
        return Request::Refused(format!("empty line; expected one of {}", OperatorCommand::WORDS.join(", ")));
    }
    match OperatorCommand::parse(word) {
        Ok(command) => Request::Command(command),
        Err(unknown) => Request::Refused(unknown.to_string()),
    }
}

async fn write_all(stream: &UnixStream, mut bytes: &[u8]) -> io::Result<()> {
    while !bytes.is_empty() {
        stream.writable().await?;
        match stream.try_write(bytes) {
            Ok(n) => bytes = &bytes[n..],
            Err(error) if error.kind() == io::ErrorKind::WouldBlock => continue,
            Err(error) => return Err(error),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;
    use std::time::Instant;

    use super::*;
    use crate::daemon::operator::{self, OperatorRequest};

    /// How long a test waits for anything before failing.
    const PATIENCE: Duration = Duration::from_secs(5);

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("formation-ctl-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// What the stand-in dispatcher was asked.
    type Asked = Arc<Mutex<Vec<(OperatorCommand, CommandSource)>>>;

    /// A dispatcher that records each request and answers ACCEPTED, naming the command.
    fn dispatcher() -> (OperatorPort, Asked) {
        let (port, mut requests) = operator::channel();
        let asked = Asked::default();
        let record = Arc::clone(&asked);
        tokio::spawn(async move {
            while let Some(OperatorRequest { command, source, reply }) = requests.recv().await {
                record.lock().unwrap().push((command, source));
                let _ = reply.send(OperatorReply::new(Verdict::Accepted, format!("{} from {source}", command.word())));
            }
        });
        (port, asked)
    }

    /// Sends `bytes` on a new connection to `path` and returns all the server wrote back.
    async fn exchange(path: &Path, bytes: &[u8]) -> String {
        talk(path, bytes, false).await
    }

    /// As [`exchange`], then closes the writing half (a line ended by the end of the stream).
    /// A blocking std client on the blocking pool, as `formation ctl` is.
    async fn talk(path: &Path, bytes: &[u8], close_writing: bool) -> String {
        let (path, bytes) = (path.to_path_buf(), bytes.to_vec());
        tokio::task::spawn_blocking(move || {
            use std::io::Write;
            let mut stream = std::os::unix::net::UnixStream::connect(&path).unwrap();
            stream.set_read_timeout(Some(PATIENCE)).unwrap();
            // A server that answered without reading (over the bound) may have closed already.
            if let Err(error) = stream.write_all(&bytes) {
                assert_eq!(error.kind(), io::ErrorKind::BrokenPipe, "writing the line: {error}");
            }
            if close_writing {
                stream.shutdown(std::net::Shutdown::Write).unwrap();
            }
            read_all(stream)
        })
        .await
        .unwrap()
    }

    /// What the server wrote, to the end of the stream, or to a reset: the server closing
    /// with bytes it did not read (a refused over-long line) resets the stream after its answer.
    fn read_all(mut stream: std::os::unix::net::UnixStream) -> String {
        use std::io::Read;
        let mut answer = Vec::new();
        let mut chunk = [0u8; 256];
        loop {
            match stream.read(&mut chunk) {
                Ok(0) => break,
                Ok(n) => answer.extend_from_slice(&chunk[..n]),
                Err(error) if error.kind() == io::ErrorKind::ConnectionReset => break,
                Err(error) => panic!("reading the answer: {error}"),
            }
        }
        String::from_utf8(answer).unwrap()
    }

    /// What the server wrote on a connection opened earlier (a silent or waiting client).
    async fn read_to_end(stream: UnixStream) -> String {
        let stream = stream.into_std().unwrap();
        stream.set_nonblocking(false).unwrap();
        stream.set_read_timeout(Some(PATIENCE)).unwrap();
        tokio::task::spawn_blocking(move || read_all(stream)).await.unwrap()
    }

    /// Waits until `condition` holds, failing after [`PATIENCE`].
    async fn until(what: &str, condition: impl Fn() -> bool) {
        let start = Instant::now();
        while !condition() {
            assert!(start.elapsed() < PATIENCE, "waited {PATIENCE:?} for {what}");
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    #[tokio::test]
    async fn every_word_goes_to_the_dispatcher_from_the_shell_and_its_answer_comes_back() {
        let dir = scratch("words");
        let (port, asked) = dispatcher();
        let server = CtlServer::start(&dir, port).unwrap();
        assert_eq!(server.path(), dir.join("ctl.sock"));
        for word in OperatorCommand::WORDS {
            let answer = exchange(server.path(), format!("{word}\n").as_bytes()).await;
            assert_eq!(answer, format!("ACCEPTED: {word} from the shell (formation ctl)\n"));
        }
        // A terminal's "\r\n" and a line ended by the end of the stream are lines too.
        assert_eq!(exchange(server.path(), b"pause\r\n").await, "ACCEPTED: pause from the shell (formation ctl)\n");
        assert_eq!(talk(server.path(), b"hold", true).await, "ACCEPTED: hold from the shell (formation ctl)\n");
        let expected: Vec<_> = OperatorCommand::WORDS
            .iter()
            .chain(&["pause", "hold"])
            .map(|word| (OperatorCommand::parse(word).unwrap(), CommandSource::Shell))
            .collect();
        assert_eq!(*asked.lock().unwrap(), expected);
        let counts = server.finish().await;
        assert_eq!(counts, CtlCounts { connections: 9, commands: 9, refused: 0, silent: 0, busy: 0 });
    }

    #[tokio::test]
    async fn the_socket_is_its_owners_only_and_no_private_directory_is_left() {
        let dir = scratch("mode");
        let (port, _asked) = dispatcher();
        let server = CtlServer::start(&dir, port).unwrap();
        let metadata = std::fs::symlink_metadata(server.path()).unwrap();
        assert!(metadata.file_type().is_socket());
        assert_eq!(metadata.permissions().mode() & 0o777, 0o600);
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, ["ctl.sock"]);
        server.finish().await;
    }

    #[tokio::test]
    async fn bad_lines_are_denied_without_reaching_the_dispatcher() {
        let dir = scratch("refused");
        let (port, asked) = dispatcher();
        let server = CtlServer::start(&dir, port).unwrap();
        let long = [vec![b'x'; 999], vec![b'\n']].concat();
        let cases: [(&[u8], &str); 6] = [
            (b"Pause\n", "DENIED: unknown command \"Pause\": expected one of pause, resume, land, return, next, hold, status\n"),
            (b"pause now\n", "DENIED: unknown command \"pause now\": expected one of pause, resume, land, return, next, hold, status\n"),
            (&long, "DENIED: the line is over 64 bytes; send one word\n"),
            (&[b'x'; 64], "DENIED: the line is over 64 bytes; send one word\n"),
            (b"\xff\xfepause\n", "DENIED: the line is not UTF-8; send one word\n"),
            (b"\n", "DENIED: empty line; expected one of pause, resume, land, return, next, hold, status\n"),
        ];
        for (line, expected) in cases {
            assert_eq!(exchange(server.path(), line).await, expected, "{:?}", String::from_utf8_lossy(line));
        }
        // 63 bytes and the newline fit; the word is still unknown.
        let longest = [vec![b'y'; 63], vec![b'\n']].concat();
        assert!(exchange(server.path(), &longest).await.starts_with("DENIED: unknown command \"yyy"));
        assert!(asked.lock().unwrap().is_empty());
        let counts = server.finish().await;
        assert_eq!(counts, CtlCounts { connections: 7, commands: 0, refused: 7, silent: 0, busy: 0 });
    }

    #[tokio::test]
    async fn a_silent_client_is_answered_denied_after_the_read_timeout_and_one_that_hangs_up_is_counted() {
        let dir = scratch("silent");
        let (port, asked) = dispatcher();
        let server = CtlServer::start_with(&dir, port, Duration::from_millis(200)).unwrap();
        let start = Instant::now();
        let stream = UnixStream::connect(server.path()).await.unwrap();
        assert_eq!(read_to_end(stream).await, "DENIED: no command within 0.2 s\n");
        assert!(start.elapsed() >= Duration::from_millis(200), "{:?}", start.elapsed());
        drop(UnixStream::connect(server.path()).await.unwrap());
        until("two silent clients", || server.counts().silent == 2).await;
        assert!(asked.lock().unwrap().is_empty());
        assert_eq!(server.finish().await.connections, 2);
    }

    #[tokio::test]
    async fn connections_over_the_bound_are_told_to_ask_again() {
        let dir = scratch("busy");
        let (port, _asked) = dispatcher();
        let server = CtlServer::start(&dir, port).unwrap();
        let mut waiting = Vec::new();
        for _ in 0..MAX_CONNECTIONS {
            waiting.push(UnixStream::connect(server.path()).await.unwrap());
        }
        until("8 connections accepted", || server.counts().connections == 8).await;
        let answer = exchange(server.path(), b"status\n").await;
        assert_eq!(answer, "TEMPORARILY_REJECTED: 8 commands are being answered; ask again\n");
        // One served connection answered frees a place.
        write_all(&waiting[0], b"status\n").await.unwrap();
        assert_eq!(read_to_end(waiting.remove(0)).await, "ACCEPTED: status from the shell (formation ctl)\n");
        let answer = exchange(server.path(), b"next\n").await;
        assert_eq!(answer, "ACCEPTED: next from the shell (formation ctl)\n");
        drop(waiting);
        until("7 clients hung up", || server.counts().silent == 7).await;
        let counts = server.finish().await;
        assert_eq!(counts, CtlCounts { connections: 10, commands: 2, refused: 0, silent: 7, busy: 1 });
    }

    #[tokio::test]
    async fn a_stale_socket_is_replaced_a_live_one_refused_and_another_file_left_alone() {
        let dir = scratch("stale");
        let path = dir.join(CTL_SOCKET);
        // A killed flight's socket: the file stays, nobody accepts on it.
        drop(std::os::unix::net::UnixListener::bind(&path).unwrap());
        let (port, _asked) = dispatcher();
        let server = CtlServer::start(&dir, port.clone()).unwrap();
        assert_eq!(exchange(&path, b"status\n").await, "ACCEPTED: status from the shell (formation ctl)\n");

        let error = CtlServer::start(&dir, port.clone()).unwrap_err();
        assert!(matches!(error, CtlError::Live { .. }), "{error}");
        assert_eq!(
            error.to_string(),
            format!(
                "{}: another flight answers on this socket; stop it, or give this flight another --out",
                path.display()
            )
        );
        // The refused start touched nothing: the first flight still answers.
        assert_eq!(exchange(&path, b"resume\n").await, "ACCEPTED: resume from the shell (formation ctl)\n");
        server.finish().await;

        std::fs::write(&path, "notes").unwrap();
        let error = CtlServer::start(&dir, port).unwrap_err();
        assert!(matches!(error, CtlError::NotASocket { .. }), "{error}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "notes");
    }

    #[tokio::test]
    async fn finish_removes_the_socket_and_stops_answering() {
        let dir = scratch("finish");
        let (port, _asked) = dispatcher();
        let server = CtlServer::start(&dir, port).unwrap();
        let path = server.path().to_path_buf();
        assert_eq!(exchange(&path, b"land\n").await, "ACCEPTED: land from the shell (formation ctl)\n");
        server.finish().await;
        assert!(!path.exists());
        let error = UnixStream::connect(&path).await.unwrap_err();
        assert_eq!(error.kind(), io::ErrorKind::NotFound);
        // A flight that never reaches finish (an early return) removes it too.
        let (port, _asked) = dispatcher();
        drop(CtlServer::start(&dir, port).unwrap());
        assert!(!path.exists());
    }

    #[tokio::test]
    async fn a_dispatcher_that_is_gone_is_answered_failed_and_a_long_run_dir_is_named() {
        let dir = scratch("gone");
        let (port, requests) = operator::channel();
        drop(requests);
        let server = CtlServer::start(&dir, port.clone()).unwrap();
        assert_eq!(exchange(server.path(), b"pause\n").await, "FAILED: the flight is over\n");
        server.finish().await;

        let long = dir.join("d".repeat(120));
        let error = CtlServer::start(&long, port).unwrap_err();
        assert!(matches!(error, CtlError::PathTooLong { .. }), "{error}");
        assert!(error.to_string().contains("a Unix socket's path is at most 107"), "{error}");
    }

    #[test]
    fn starting_outside_a_runtime_is_an_error() {
        let (port, _requests) = operator::channel();
        let error = CtlServer::start(&scratch("runtime"), port).unwrap_err();
        assert!(matches!(error, CtlError::NoRuntime), "{error}");
    }
}
