//! A bound on how long an idle CPU may take to wake up, held for the length of a flight.
//!
//! A 1 kHz loop lives on wake-ups: a datagram arrives and a receive task must run, a deadline
//! comes and the control thread must run. When a CPU is idle the kernel puts it in an idle
//! state, and the deeper the state the longer the wake-up; in a virtual machine an idle vCPU
//! halts and its wake-up costs an exit to the hypervisor. What the bound changes in the
//! telemetry-to-setpoint latency is measured in `docs/PERFORMANCE.md` (`--cpu-latency off`).
//!
//! The bound is the kernel's PM QoS interface, the one `cyclictest` and real-time guides use:
//! write a 32-bit latency in µs to `/dev/cpu_dma_latency` and keep the file open. The kernel
//! then picks no idle state whose exit latency exceeds it (0: the CPUs poll when idle) and
//! drops the request when the file is closed, so it cannot outlive the process, however the
//! process ends. It costs power (polling CPUs do not rest) and needs write access to the
//! device (root, or a udev rule); without it a flight still runs, and says so.

use std::fs::File;
use std::io::Write;
use std::path::Path;

/// The kernel's PM QoS device for the CPU wake-up latency bound.
pub const DEVICE: &str = "/dev/cpu_dma_latency";

/// A held request; dropping it (or the process ending) releases the bound.
#[derive(Debug)]
pub struct CpuLatencyRequest {
    // Never read: the request lives as long as the file is open.
    _device: File,
    /// The bound held, µs.
    pub latency_us: u32,
}

/// Why the request could not be made.
#[derive(Debug, thiserror::Error)]
#[error("cannot bound the CPU wake-up latency to {latency_us} µs through {path}: {source} (needs write access to it, e.g. root; `--cpu-latency off` skips the request)")]
pub struct CpuLatencyError {
    /// The device tried.
    pub path: String,
    /// The bound asked for, µs.
    pub latency_us: u32,
    /// The OS error.
    pub source: std::io::Error,
}

impl CpuLatencyRequest {
    /// Asks the kernel to keep every CPU's wake-up latency at or under `latency_us` until the
    /// request is dropped.
    pub fn hold(latency_us: u32) -> Result<CpuLatencyRequest, CpuLatencyError> {
        Self::hold_at(Path::new(DEVICE), latency_us)
    }

    /// [`hold`](Self::hold) through another path (tests).
    pub fn hold_at(path: &Path, latency_us: u32) -> Result<CpuLatencyRequest, CpuLatencyError> {
        let error = |source| CpuLatencyError { path: path.display().to_string(), latency_us, source };
        let mut device = std::fs::OpenOptions::new().write(true).open(path).map_err(error)?;
        // The device takes the value as a binary s32 in native byte order (a text value is
        // also accepted, but only the binary form is documented for every kernel).
        device.write_all(&(latency_us.min(i32::MAX as u32) as i32).to_ne_bytes()).map_err(error)?;
        Ok(CpuLatencyRequest { _device: device, latency_us })
    }
}

/// What became of a flight's request, for `links.json` and the log.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "state")]
pub enum CpuLatencyStatus {
    /// Not asked for (`--cpu-latency off`).
    #[default]
    Off,
    /// Held for the whole flight.
    Held {
        /// The bound, µs.
        latency_us: u32,
    },
    /// Asked for and refused; the flight ran without it.
    Unavailable {
        /// The bound asked for, µs.
        latency_us: u32,
        /// Why, in words.
        reason: String,
    },
}

/// Makes the request `latency_us` asks for (`None`: none), logging a refusal as a warning.
/// Returns the held request (keep it alive for the flight) and its status.
pub fn request(latency_us: Option<u32>) -> (Option<CpuLatencyRequest>, CpuLatencyStatus) {
    let Some(latency_us) = latency_us else {
        return (None, CpuLatencyStatus::Off);
    };
    match CpuLatencyRequest::hold(latency_us) {
        Ok(held) => {
            tracing::debug!(latency_us, "CPU wake-up latency bound held");
            (Some(held), CpuLatencyStatus::Held { latency_us })
        }
        Err(error) => {
            tracing::warn!("{error}; real-time timing will be worse");
            (None, CpuLatencyStatus::Unavailable { latency_us, reason: error.to_string() })
        }
    }
}

/// Parses the `--cpu-latency` value: `off`, or a bound in µs from 0 to 1 000 000.
pub fn parse_option(text: &str) -> Result<Option<u32>, String> {
    parse_off_or(text, 0..=1_000_000, "a wake-up latency in µs")
}

/// Parses a real-time option's value (`--cpu-latency`, `--rt-priority`): `off` (any case), or
/// a number within `allowed`; the error names the text, and `what` the number is.
pub fn parse_off_or<T>(text: &str, allowed: std::ops::RangeInclusive<T>, what: &str) -> Result<Option<T>, String>
where
    T: std::str::FromStr + PartialOrd + std::fmt::Display,
{
    let text = text.trim();
    if text.eq_ignore_ascii_case("off") {
        return Ok(None);
    }
    match text.parse::<T>() {
        Ok(value) if allowed.contains(&value) => Ok(Some(value)),
        _ => Err(format!("`{text}`: expected `off` or {what} from {} to {}", allowed.start(), allowed.end())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_request_is_a_native_s32_written_to_the_device() {
        let path = std::env::temp_dir().join(format!("formation-cpu-latency-{}", std::process::id()));
        std::fs::write(&path, b"").unwrap();
        let held = CpuLatencyRequest::hold_at(&path, 25).unwrap();
        assert_eq!(held.latency_us, 25);
        assert_eq!(std::fs::read(&path).unwrap(), 25i32.to_ne_bytes());
        drop(held);
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn a_refused_request_names_the_device_the_bound_and_the_way_out() {
        let missing = Path::new("/nonexistent-formation-dir/cpu_dma_latency");
        let error = CpuLatencyRequest::hold_at(missing, 0).unwrap_err().to_string();
        assert!(error.contains("/nonexistent-formation-dir/cpu_dma_latency"), "{error}");
        assert!(error.contains("0 µs") && error.contains("--cpu-latency off"), "{error}");
    }

    #[test]
    fn the_option_takes_off_or_microseconds() {
        assert_eq!(parse_option("off"), Ok(None));
        assert_eq!(parse_option("OFF"), Ok(None));
        assert_eq!(parse_option("0"), Ok(Some(0)));
        assert_eq!(parse_option("50"), Ok(Some(50)));
        for bad in ["-1", "1.5", "fast", "", "2000000"] {
            let error = parse_option(bad).unwrap_err();
            assert!(error.contains("expected `off`"), "{bad}: {error}");
        }
    }
}
