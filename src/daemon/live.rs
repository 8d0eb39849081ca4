//! The live status bar of a flight on a terminal, and the writer the binary's log lines go
//! through: while the bar is shown, a line is printed above it (the bar is lifted, the line
//! written, the bar redrawn), so no step leaves a frozen copy of the bar behind.

use std::io::Write;
use std::sync::Mutex;

use crate::sync::lock;

/// The bar shown now, if any.
static BAR: Mutex<Option<indicatif::ProgressBar>> = Mutex::new(None);

/// Log lines to stderr, above the live status bar when there is one (for
/// `tracing_subscriber::fmt().with_writer(|| LogWriter)`).
#[derive(Debug, Default, Clone, Copy)]
pub struct LogWriter;

impl Write for LogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let bar = lock(&BAR).clone();
        match bar {
            Some(bar) => bar.suspend(|| std::io::stderr().write_all(buf)).map(|()| buf.len()),
            None => std::io::stderr().write(buf),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

/// The shown bar; dropping it (the flight's side task ends or is aborted) clears it from the
/// terminal.
pub(super) struct LiveBar {
    bar: indicatif::ProgressBar,
}

impl LiveBar {
    /// A spinner with a message, shown from now on.
    pub(super) fn show() -> LiveBar {
        let bar = indicatif::ProgressBar::new_spinner();
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        *lock(&BAR) = Some(bar.clone());
        LiveBar { bar }
    }

    /// Shows `line`.
    pub(super) fn set(&self, line: String) {
        self.bar.set_message(line);
        self.bar.tick();
    }
}

impl Drop for LiveBar {
    fn drop(&mut self) {
        *lock(&BAR) = None;
        self.bar.finish_and_clear();
    }
}
