//! Locking that outlives a panicking holder. The companion's shared states are plain data
//! (counters, the latest sample, a step name, a byte buffer of whole records), so a holder
//! that panicked cannot leave one half-written in a way that matters more than stopping the
//! flight over it: every lock in the crate takes the state as it is and goes on.

use std::cell::Cell;
use std::sync::{Mutex, MutexGuard};

thread_local! {
    /// Locks taken through [`lock`] on this thread: the control loop counts its own per tick
    /// (a thread's counter, so counting costs no shared cache line).
    static LOCK_TAKES: Cell<u64> = const { Cell::new(0) };
}

/// Locks `m`, taking the state as it is if a holder panicked.
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    LOCK_TAKES.with(|n| n.set(n.get() + 1));
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Locks taken through [`lock`] on the calling thread so far.
pub(crate) fn lock_takes() -> u64 {
    LOCK_TAKES.with(Cell::get)
}
