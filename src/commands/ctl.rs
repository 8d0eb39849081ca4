//! `formation ctl RUN_DIR WORD`: one operator command to a flight in progress, over its run
//! directory's Unix socket (docs/PROTOCOL.md, "The operator's socket"). The flight's answer
//! is printed as it came; its verdict is the exit status. Blocking std sockets: one
//! connection, one line each way, no runtime needed.

use std::io::{self, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use formation::daemon::ctl::CTL_SOCKET;
use formation::daemon::operator::Verdict;

use crate::cli;

/// The longest answer read, in bytes: the flight's answers are one short line.
const MAX_ANSWER: usize = 4096;

/// The longest `--timeout`, s.
const MAX_TIMEOUT_S: f64 = 3600.0;

/// Exit status of a usage error, as clap's own.
const EXIT_USAGE: u8 = 2;

/// Exit status of TEMPORARILY_REJECTED: not now, ask again.
const EXIT_NOT_NOW: u8 = 3;

/// Exit status of DENIED, UNSUPPORTED and FAILED.
const EXIT_REFUSED: u8 = 4;

/// `ctl RUN_DIR WORD [--timeout S]`.
pub fn run(args: cli::CtlArgs) -> Result<ExitCode> {
    let Some(timeout) =
        Duration::try_from_secs_f64(args.timeout).ok().filter(|t| !t.is_zero() && args.timeout <= MAX_TIMEOUT_S)
    else {
        eprintln!("error: --timeout {}: expected a time over 0 and at most {MAX_TIMEOUT_S} s", args.timeout);
        return Ok(ExitCode::from(EXIT_USAGE));
    };
    let deadline = Instant::now() + timeout;
    let path = args.run_dir.join(CTL_SOCKET);
    let stream = connect(&args.run_dir, &path)?;
    let line =
        exchange(stream, &args.word.word(), deadline, &path).map_err(|error| no_answer(error, args.timeout, &path))?;
    let verdict = verdict_of(&line)
        .ok_or_else(|| anyhow!("{}: the answer {line:?} does not start with a MAV_RESULT word", path.display()))?;
    println!("{line}");
    Ok(match verdict {
        Verdict::Accepted => ExitCode::SUCCESS,
        Verdict::TemporarilyRejected => ExitCode::from(EXIT_NOT_NOW),
        Verdict::Denied | Verdict::Unsupported | Verdict::Failed => ExitCode::from(EXIT_REFUSED),
    })
}

/// The connection to the flight, or why there is none, in the operator's terms.
fn connect(run_dir: &Path, path: &Path) -> Result<UnixStream> {
    let dir = run_dir.display();
    match UnixStream::connect(path) {
        Ok(stream) => Ok(stream),
        Err(error) if error.kind() == io::ErrorKind::NotFound && !run_dir.is_dir() => {
            bail!("no flight is listening in {dir} (no such directory): is `formation fly` running with --out {dir}?")
        }
        Err(error) if error.kind() == io::ErrorKind::NotFound => {
            bail!("no flight is listening in {dir} (no {CTL_SOCKET}): is `formation fly` running with --out {dir}?")
        }
        Err(error) if error.kind() == io::ErrorKind::ConnectionRefused => bail!(
            "{} is stale: no flight answers on it (a flight that was killed left it); \
             `formation fly --out {dir}` replaces it",
            path.display()
        ),
        Err(error) if error.kind() == io::ErrorKind::PermissionDenied => bail!(
            "{}: permission denied: the socket is its owner's only (mode 0600); run formation ctl as the user flying",
            path.display()
        ),
        Err(error) => Err(error).with_context(|| format!("connecting to {}", path.display())),
    }
}

/// Sends `word` as one line and reads the one-line answer (without its `\n`) by `deadline`.
fn exchange(mut stream: UnixStream, word: &str, deadline: Instant, path: &Path) -> io::Result<String> {
    stream.set_write_timeout(Some(remaining(deadline)?))?;
    match stream.write_all(format!("{word}\n").as_bytes()) {
        // A flight over its bound of connections answers without reading, and may have
        // closed before the line was written: its answer is still there to read.
        Err(error) if matches!(error.kind(), io::ErrorKind::BrokenPipe | io::ErrorKind::ConnectionReset) => {}
        other => other?,
    }
    let mut answer = Vec::new();
    let mut chunk = [0u8; 512];
    loop {
        stream.set_read_timeout(Some(remaining(deadline)?))?;
        let n = match stream.read(&mut chunk) {
            Ok(n) => n,
            // The server closed with bytes of ours unread: a reset after its answer.
            Err(error) if error.kind() == io::ErrorKind::ConnectionReset => 0,
            Err(error) => return Err(error),
        };
        if n == 0 {
            break;
        }
        answer.extend_from_slice(&chunk[..n]);
        if answer.contains(&b'\n') || answer.len() >= MAX_ANSWER {
            break;
        }
    }
    let end = answer.iter().position(|&b| b == b'\n').unwrap_or(answer.len());
    if end == 0 {
        let closed = format!("the flight closed {} without answering", path.display());
        return Err(io::Error::new(io::ErrorKind::UnexpectedEof, closed));
    }
    Ok(String::from_utf8_lossy(&answer[..end]).into_owned())
}

/// The time left before `deadline`, or a timeout error when none is.
fn remaining(deadline: Instant) -> io::Result<Duration> {
    let left = deadline.saturating_duration_since(Instant::now());
    if left.is_zero() {
        return Err(io::Error::from(io::ErrorKind::TimedOut));
    }
    Ok(left)
}

/// The error of an exchange that brought no answer: a timeout is said in seconds.
fn no_answer(error: io::Error, timeout_s: f64, path: &Path) -> anyhow::Error {
    match error.kind() {
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut => {
            anyhow!("no answer from the flight within {timeout_s} s on {} (see --timeout)", path.display())
        }
        io::ErrorKind::UnexpectedEof => anyhow!("{error}"),
        _ => anyhow!(error).context(format!("asking the flight on {}", path.display())),
    }
}

/// The verdict an answer line starts with (`ACCEPTED: ...`).
fn verdict_of(line: &str) -> Option<Verdict> {
    let (word, _) = line.split_once(':')?;
    [Verdict::Accepted, Verdict::TemporarilyRejected, Verdict::Denied, Verdict::Unsupported, Verdict::Failed]
        .into_iter()
        .find(|verdict| verdict.word() == word)
}
