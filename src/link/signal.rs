//! The telemetry signal: a counter of telemetry arrivals over every link, with one waiter (the
//! control thread) woken only once the number of arrivals it asked for has come.

use std::sync::{Condvar, Mutex};
use std::time::Duration;

use crate::sync::lock;

/// Wakes the control thread when telemetry arrives on any link (lockstep waits on it).
///
/// A waiter says how many arrivals it waits for, and an arrival wakes it only once that many
/// have come: the control thread waiting for three vehicles is woken once per tick, not three
/// times, and an arrival with nobody to wake makes no system call. On a small machine each
/// wake-up costs a context switch and can preempt the thread that should be running.
#[derive(Debug, Default)]
pub struct TelemetrySignal {
    state: Mutex<SignalState>,
    cond: Condvar,
}

#[derive(Debug, Default)]
struct SignalState {
    /// Arrivals counted since the signal was made.
    generation: u64,
    /// The generation a waiter wants woken at, if one is waiting.
    wake_at: Option<u64>,
}

impl TelemetrySignal {
    /// Counts an arrival and wakes the waiter if it has had the arrivals it waits for.
    pub(crate) fn notify(&self) {
        let wake = {
            let mut state = lock(&self.state);
            state.generation += 1;
            state.wake_at.is_some_and(|at| state.generation >= at)
        };
        if wake {
            self.cond.notify_all();
        }
    }

    /// The current generation.
    pub(crate) fn generation(&self) -> u64 {
        lock(&self.state).generation
    }

    /// Waits until `arrivals` (at least 1) have been counted since generation `seen`, or
    /// `timeout` passes; returns the generation. Ask for no more arrivals than can come: an
    /// arrival of a vehicle not waited for counts too, so asking for fewer only wakes early.
    pub(crate) fn wait_arrivals(&self, seen: u64, arrivals: u64, timeout: Duration) -> u64 {
        let target = seen.saturating_add(arrivals.max(1));
        let mut state = lock(&self.state);
        state.wake_at = Some(target);
        let (mut state, _) = match self.cond.wait_timeout_while(state, timeout, |s| s.generation < target) {
            Ok(r) => r,
            Err(poisoned) => poisoned.into_inner(),
        };
        state.wake_at = None;
        state.generation
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::time::Instant;

    use super::*;

    #[test]
    fn the_signal_wakes_its_waiter_once_the_arrivals_it_waits_for_have_come() {
        let signal = Arc::new(TelemetrySignal::default());
        // With nobody waiting an arrival is only counted.
        signal.notify();
        let seen = signal.generation();
        assert_eq!(seen, 1);
        let notifier = signal.clone();
        let arrivals = std::thread::spawn(move || {
            for _ in 0..3 {
                std::thread::sleep(Duration::from_millis(5));
                notifier.notify();
            }
        });
        // Three arrivals asked for: not woken before the third (or the 5 s timeout).
        let started = Instant::now();
        let generation = signal.wait_arrivals(seen, 3, Duration::from_secs(5));
        assert!(started.elapsed() < Duration::from_secs(4), "woken by the arrivals, not the timeout");
        assert_eq!(generation, seen + 3);
        arrivals.join().unwrap();
        // More asked for than come: the timeout ends the wait, with what did come.
        let generation = signal.wait_arrivals(seen, 10, Duration::from_millis(30));
        assert_eq!(generation, seen + 3);
        // Zero arrivals asked for is one.
        let notifier = signal.clone();
        let one = std::thread::spawn(move || notifier.notify());
        let generation = signal.wait_arrivals(seen + 3, 0, Duration::from_secs(5));
        assert_eq!(generation, seen + 4);
        one.join().unwrap();
    }
}
