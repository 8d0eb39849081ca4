//! Real-time scheduling of the control thread for the length of a flight: `SCHED_FIFO` at a
//! priority, the policy real-time Linux control loops run under (ros2_control's controller
//! manager asks for FIFO 50 the same way, and carries on with a warning when refused).
//!
//! Under the default policy a thread woken on the control thread's CPU (a receive task, the
//! in-process SITL, the recorder) may preempt it for a scheduler slice of milliseconds in the
//! middle of a tick. A FIFO thread is preempted only by a FIFO thread of higher priority and
//! by the kernel's per-CPU stopper (`migration/N`, which moves a preempted thread to the other
//! CPU: about once in 12 ticks here), so a tick's sends go out back to back. What it changes
//! in a tick's compute and send is measured in `docs/PERFORMANCE.md` (`--rt-priority off`).
//!
//! It needs `CAP_SYS_NICE` (root) or an `rtprio` limit (`/etc/security/limits.conf`); without
//! either a flight still runs, and says so. The kernel's real-time throttling (95 % of each
//! second by default) keeps a FIFO thread from starving the machine.

use thread_priority::unix::{
    set_thread_priority_and_policy, thread_native_id, thread_schedule_policy_param, RealtimeThreadSchedulePolicy,
    ThreadSchedulePolicy,
};
use thread_priority::{ThreadPriority, ThreadPriorityValue};

/// The FIFO priority a flight asks for unless told otherwise: the middle of Linux's 1–99, the
/// priority of the kernel's threaded interrupt handlers (which it therefore does not preempt).
pub const DEFAULT_PRIORITY: u8 = 50;

/// What became of the request, for `links.json` and the log.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum RtPriorityStatus {
    /// Not asked for (`--rt-priority off`).
    #[default]
    Off,
    /// The control thread runs under `SCHED_FIFO` at `priority`.
    Held {
        /// The FIFO priority, 1–99.
        priority: u8,
    },
    /// Asked for and refused; the flight ran under the default policy.
    Unavailable {
        /// The FIFO priority asked for.
        priority: u8,
        /// Why, in words.
        reason: String,
    },
}

/// Puts the calling thread under `SCHED_FIFO` at `priority` (`None`: leaves it alone),
/// logging a refusal as a warning.
pub fn raise_current(priority: Option<u8>) -> RtPriorityStatus {
    let Some(priority) = priority else {
        return RtPriorityStatus::Off;
    };
    match set_fifo(priority) {
        Ok(()) => {
            tracing::debug!(priority, "control thread under SCHED_FIFO");
            RtPriorityStatus::Held { priority }
        }
        Err(reason) => {
            tracing::warn!(
                "cannot put the control thread under SCHED_FIFO {priority}: {reason} (needs CAP_SYS_NICE, e.g. \
                 root, or an rtprio limit; `--rt-priority off` skips the request); a busy machine may delay ticks"
            );
            RtPriorityStatus::Unavailable { priority, reason }
        }
    }
}

/// Puts the calling thread under `SCHED_FIFO` at `priority`, or says why not.
pub fn set_fifo(priority: u8) -> Result<(), String> {
    let value = ThreadPriorityValue::try_from(priority).map_err(|e| format!("priority {priority}: {e}"))?;
    let policy = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
    set_thread_priority_and_policy(thread_native_id(), ThreadPriority::Crossplatform(value), policy).map_err(describe)
}

/// The calling thread's `SCHED_FIFO` priority, `None` under another policy.
pub fn current_fifo_priority() -> Option<u8> {
    match thread_schedule_policy_param(thread_native_id()) {
        Ok((ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo), params)) => {
            u8::try_from(params.sched_priority).ok()
        }
        _ => None,
    }
}

/// The library's error in words, an OS error as the OS says it.
fn describe(error: thread_priority::Error) -> String {
    match error {
        thread_priority::Error::OS(code) => std::io::Error::from_raw_os_error(code).to_string(),
        other => other.to_string(),
    }
}

/// Parses the `--rt-priority` value: `off`, or a `SCHED_FIFO` priority from 1 to 99.
pub fn parse_option(text: &str) -> Result<Option<u8>, String> {
    crate::cpu_latency::parse_off_or(text, 1..=99, "a SCHED_FIFO priority")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `raise_current(priority)` reports on a fresh thread, and that thread's FIFO
    /// priority afterwards.
    fn raised_on_a_thread(priority: Option<u8>) -> (RtPriorityStatus, Option<u8>) {
        std::thread::spawn(move || (raise_current(priority), current_fifo_priority())).join().unwrap()
    }

    #[test]
    fn the_option_takes_off_or_a_fifo_priority_and_names_what_it_refuses() {
        assert_eq!(parse_option("off"), Ok(None));
        assert_eq!(parse_option(" OFF "), Ok(None));
        assert_eq!(parse_option("1"), Ok(Some(1)));
        assert_eq!(parse_option("99"), Ok(Some(99)));
        for bad in ["0", "100", "-3", "high", ""] {
            let error = parse_option(bad).unwrap_err();
            assert!(error.contains(&format!("`{bad}`")) && error.contains("1 to 99"), "{error}");
        }
    }

    #[test]
    fn off_leaves_the_thread_under_the_default_policy() {
        assert_eq!(raised_on_a_thread(None), (RtPriorityStatus::Off, None));
    }

    /// Held exactly when the thread then runs under FIFO at that priority; refused with the
    /// OS's reason otherwise (an unprivileged run), and the thread is left as it was.
    #[test]
    fn a_held_request_is_the_threads_policy_and_a_refused_one_says_why() {
        match raised_on_a_thread(Some(7)) {
            (RtPriorityStatus::Held { priority }, policy) => {
                assert_eq!(priority, 7);
                assert_eq!(policy, Some(7));
            }
            (RtPriorityStatus::Unavailable { priority, reason }, policy) => {
                assert_eq!(priority, 7);
                assert!(reason.contains("not permitted"), "{reason}");
                assert_eq!(policy, None);
            }
            (RtPriorityStatus::Off, _) => panic!("asked for and reported off"),
        }
    }
}
