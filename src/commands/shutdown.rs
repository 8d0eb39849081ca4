//! The one way a command learns of Ctrl-C (SIGINT) or SIGTERM: as a future for the async
//! commands (`fly`, `sitl`), which the flight or the SITL's world ends on, or as a flag for
//! `simulate`, whose loop is synchronous. Either way the signals are caught (they no longer
//! end the process) from the call that asks for them on.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};

/// Ctrl-C and SIGTERM, caught from its creation on; created inside a tokio runtime's context.
struct Signals {
    /// SIGINT and SIGTERM; `None` where either could not be listened to, and then Ctrl-C is
    /// waited for alone.
    #[cfg(unix)]
    streams: Option<(tokio::signal::unix::Signal, tokio::signal::unix::Signal)>,
}

impl Signals {
    fn listen() -> Signals {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{signal, SignalKind};
            let streams = match (signal(SignalKind::interrupt()), signal(SignalKind::terminate())) {
                (Ok(interrupt), Ok(terminate)) => Some((interrupt, terminate)),
                _ => None,
            };
            Signals { streams }
        }
        #[cfg(not(unix))]
        Signals {}
    }

    /// Resolves on the first of the signals.
    async fn recv(self) {
        #[cfg(unix)]
        if let Some((mut interrupt, mut terminate)) = self.streams {
            tokio::select! {
                _ = interrupt.recv() => {}
                _ = terminate.recv() => {}
            }
            return;
        }
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// Resolves on Ctrl-C or SIGTERM, which are caught from this call on (made inside a tokio
/// runtime): one arriving before the future is first polled is not lost.
pub fn signal() -> impl std::future::Future<Output = ()> + Send + 'static {
    Signals::listen().recv()
}

/// A flag raised by Ctrl-C or SIGTERM. The signals are caught before this returns (one from
/// then on raises the flag instead of ending the process); a thread waits for them.
pub fn flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let raised = stop.clone();
    let runtime =
        tokio::runtime::Builder::new_current_thread().enable_all().build().context("starting the signal handler")?;
    let signals = {
        let _entered = runtime.enter();
        Signals::listen()
    };
    std::thread::Builder::new()
        .name("formation-signals".into())
        .spawn(move || {
            runtime.block_on(signals.recv());
            raised.store(true, Ordering::SeqCst);
        })
        .context("starting the signal handler")?;
    Ok(stop)
}
