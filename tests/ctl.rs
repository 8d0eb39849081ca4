//! `formation ctl RUN_DIR WORD`, the real binary, against the operator's socket of a flight
//! stood in for by `CtlServer` and a dispatcher that answers each word with a chosen verdict:
//! the answer printed as it came, the exit status of each verdict (0, 3, 4; 3 also over the
//! socket's bound of connections), and the operator's messages when nothing answers (no
//! socket, a stale one, a silent flight: 1) or the word is unknown (2, nothing sent).

#[path = "common/scratch.rs"]
mod scratch;

use std::path::Path;
use std::process::{Command, Output};
use std::sync::{Arc, Mutex};

use formation::daemon::ctl::{CtlServer, CTL_SOCKET};
use formation::daemon::operator::{self, OperatorCommand, OperatorPort, OperatorReply, Verdict};
use scratch::Scratch;
use tokio::sync::oneshot;

/// Runs the binary off the runtime's workers, so the server keeps answering meanwhile.
async fn formation(args: Vec<String>) -> Output {
    tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_formation")).args(args).output().expect("binary runs")
    })
    .await
    .unwrap()
}

async fn ctl(run_dir: &Path, word: &str, extra: &[&str]) -> Output {
    let mut args = vec!["ctl".to_owned(), run_dir.to_str().unwrap().to_owned(), word.to_owned()];
    args.extend(extra.iter().map(|a| a.to_string()));
    formation(args).await
}

fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// Replies that are never sent: the flight that does not answer `status`.
type Unanswered = Arc<Mutex<Vec<oneshot::Sender<OperatorReply>>>>;

/// A dispatcher with one verdict per word; `status` is never answered.
fn dispatcher() -> (OperatorPort, Arc<Mutex<Vec<OperatorCommand>>>, Unanswered) {
    let (port, mut requests) = operator::channel();
    let asked = Arc::new(Mutex::new(Vec::new()));
    let unanswered = Unanswered::default();
    let (record, hold) = (Arc::clone(&asked), Arc::clone(&unanswered));
    tokio::spawn(async move {
        while let Some(request) = requests.recv().await {
            record.lock().unwrap().push(request.command);
            let reply = match request.command {
                OperatorCommand::Pause => (Verdict::Accepted, "pausing: ρ 1 → 0 over 1.20 s from t = 4.000 s"),
                OperatorCommand::Land => (Verdict::TemporarilyRejected, "the mission has not started"),
                OperatorCommand::Next => (Verdict::Denied, "leg 2 is the last"),
                OperatorCommand::Return => (Verdict::Unsupported, "no start poses"),
                OperatorCommand::Hold => (Verdict::Failed, "the flight is over"),
                _ => {
                    hold.lock().unwrap().push(request.reply);
                    continue;
                }
            };
            let _ = request.reply.send(OperatorReply::new(reply.0, reply.1));
        }
    });
    (port, asked, unanswered)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ctl_prints_the_flights_answer_and_exits_by_its_verdict() {
    let dir = Scratch::temp("ctl-verdicts");
    let (port, asked, unanswered) = dispatcher();
    let server = CtlServer::start(&dir, port).unwrap();

    let paused = ctl(&dir, "pause", &[]).await;
    assert_eq!(stdout(&paused), "ACCEPTED: pausing: ρ 1 → 0 over 1.20 s from t = 4.000 s\n", "{}", stderr(&paused));
    assert_eq!(paused.status.code(), Some(0));
    let cases = [
        ("land", "TEMPORARILY_REJECTED: the mission has not started\n", 3),
        ("next", "DENIED: leg 2 is the last\n", 4),
        ("return", "UNSUPPORTED: no start poses\n", 4),
        ("hold", "FAILED: the flight is over\n", 4),
    ];
    for (word, answer, code) in cases {
        let output = ctl(&dir, word, &[]).await;
        assert_eq!(stdout(&output), answer, "{word}: {}", stderr(&output));
        assert_eq!(output.status.code(), Some(code), "{word}");
    }
    use OperatorCommand::*;
    assert_eq!(*asked.lock().unwrap(), [Pause, Land, Next, Return, Hold]);

    // A flight that does not answer in time: exit 1, the wait named.
    let silent = ctl(&dir, "status", &["--timeout", "0.3"]).await;
    assert_eq!(silent.status.code(), Some(1));
    assert!(stdout(&silent).is_empty());
    let expected =
        format!("error: no answer from the flight within 0.3 s on {} (see --timeout)\n", server.path().display());
    assert_eq!(stderr(&silent), expected);

    // An unknown word is a usage error, refused before connecting.
    let before = server.counts().connections;
    let unknown = ctl(&dir, "Pause", &[]).await;
    assert_eq!(unknown.status.code(), Some(2));
    assert!(stderr(&unknown).contains("invalid value 'Pause'"), "{}", stderr(&unknown));
    assert!(stderr(&unknown).contains("[possible values: pause, resume, land, return, next, hold, status]"));
    assert_eq!(server.counts().connections, before);
    let zero = ctl(&dir, "pause", &["--timeout", "0"]).await;
    assert_eq!(zero.status.code(), Some(2));
    assert_eq!(stderr(&zero), "error: --timeout 0: expected a time over 0 and at most 3600 s\n");
    assert_eq!(server.counts().connections, before);
    assert_eq!(asked.lock().unwrap().len(), 6);
    // The waiting connection is answered FAILED once its reply is dropped; none is left.
    unanswered.lock().unwrap().clear();
    server.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ctl_says_when_no_flight_listens_or_its_socket_is_stale() {
    let dir = Scratch::temp("ctl-nobody");
    let missing = ctl(&dir, "pause", &[]).await;
    assert_eq!(missing.status.code(), Some(1));
    let d = dir.display();
    assert_eq!(
        stderr(&missing),
        format!("error: no flight is listening in {d} (no ctl.sock): is `formation fly` running with --out {d}?\n")
    );
    let absent = dir.join("absent");
    let no_dir = ctl(&absent, "pause", &[]).await;
    assert_eq!(no_dir.status.code(), Some(1));
    assert!(stderr(&no_dir).contains("(no such directory)"), "{}", stderr(&no_dir));

    // A killed flight's socket: the file stays, nobody accepts on it.
    drop(std::os::unix::net::UnixListener::bind(dir.join(CTL_SOCKET)).unwrap());
    let stale = ctl(&dir, "status", &[]).await;
    assert_eq!(stale.status.code(), Some(1));
    assert_eq!(
        stderr(&stale),
        format!(
            "error: {d}/ctl.sock is stale: no flight answers on it (a flight that was killed left it); \
             `formation fly --out {d}` replaces it\n"
        )
    );
    // And the flight that starts there replaces it.
    let (port, _asked, _unanswered) = dispatcher();
    let server = CtlServer::start(&dir, port).unwrap();
    let paused = ctl(&dir, "pause", &[]).await;
    assert_eq!(paused.status.code(), Some(0), "{}", stderr(&paused));
    server.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ctl_over_the_bound_of_connections_is_told_to_ask_again() {
    let dir = Scratch::temp("ctl-busy");
    let (port, asked, _unanswered) = dispatcher();
    let server = CtlServer::start(&dir, port).unwrap();
    let mut waiting = Vec::new();
    for _ in 0..formation::daemon::ctl::MAX_CONNECTIONS {
        waiting.push(tokio::net::UnixStream::connect(server.path()).await.unwrap());
    }
    let start = std::time::Instant::now();
    while server.counts().connections < 8 {
        assert!(start.elapsed() < std::time::Duration::from_secs(5), "8 connections not accepted");
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
    // The server answers without reading and closes: the client still prints the answer.
    let busy = ctl(&dir, "pause", &[]).await;
    assert_eq!(stdout(&busy), "TEMPORARILY_REJECTED: 8 commands are being answered; ask again\n", "{}", stderr(&busy));
    assert_eq!(busy.status.code(), Some(3));
    assert!(asked.lock().unwrap().is_empty());
    drop(waiting);
    let counts = server.finish().await;
    assert_eq!((counts.busy, counts.commands), (1, 0));
}

#[test]
fn ctl_help_lists_the_words_and_the_exit_statuses() {
    let output = Command::new(env!("CARGO_BIN_EXE_formation")).args(["ctl", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success());
    for text in ["pause", "status", "0 ACCEPTED", "3 TEMPORARILY_REJECTED", "4 DENIED, UNSUPPORTED or FAILED"] {
        assert!(help.contains(text), "{text} missing from:\n{help}");
    }
}
