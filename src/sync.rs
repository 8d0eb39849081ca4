//! Locking that outlives a panicking holder. The companion's shared states are plain data
//! (counters, the latest sample, a step name, a byte buffer of whole records), so a holder
//! that panicked cannot leave one half-written in a way that matters more than stopping the
//! flight over it: every lock in the crate takes the state as it is and goes on.

use std::sync::{Mutex, MutexGuard};

/// Locks `m`, taking the state as it is if a holder panicked.
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}
