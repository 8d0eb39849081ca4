//! File descriptors for a fleet: every vehicle holds sockets open for the whole flight, and a
//! thousand vehicles pass the soft `RLIMIT_NOFILE` of 1024 many systems start processes with.
//! [`ensure`] raises the soft limit to what the fleet needs (up to the hard limit, which an
//! unprivileged process may do) before anything binds, or refuses with both numbers.

use nix::sys::resource::{getrlimit, setrlimit, Resource};

/// Descriptors each vehicle's companion link holds: its socket and the duplicate its receive
/// task reads (`link::shared`).
pub const PER_COMPANION_LINK: u64 = 2;

/// Descriptors each vehicle of the built-in SITL holds: its socket and the duplicate its
/// receive task reads (`formation_sitl::world`).
pub const PER_SITL_VEHICLE: u64 = 2;

/// What a process has open besides its vehicles' sockets: standard streams, the runtime's
/// event and timer descriptors, the trace, the tlog, `links.json`, the operator's socket, the
/// ground stations' socket, with room to spare.
pub const BASE: u64 = 64;

/// The descriptors `companion_links` links and `sitl_vehicles` built-in SITL vehicles need
/// in one process, [`BASE`] included.
pub fn needed(companion_links: usize, sitl_vehicles: usize) -> u64 {
    BASE + PER_COMPANION_LINK * companion_links as u64 + PER_SITL_VEHICLE * sitl_vehicles as u64
}

/// Why the fleet's descriptors cannot be had.
#[derive(Debug, thiserror::Error)]
pub enum DescriptorError {
    /// The hard limit is below the need.
    #[error(
        "{vehicles} vehicles need {needed} file descriptors, above this process's hard limit of {hard} \
         (RLIMIT_NOFILE; raise it with `ulimit -Hn {needed}` as root or in limits.conf, or fly fewer vehicles per process)"
    )]
    HardLimit {
        /// Vehicles in the process (companion links and SITL vehicles).
        vehicles: usize,
        /// Descriptors needed.
        needed: u64,
        /// The hard limit.
        hard: u64,
    },
    /// The limits could not be read or set.
    #[error("RLIMIT_NOFILE: {0}")]
    System(#[from] nix::errno::Errno),
}

/// The soft limit now, and whether it was raised to meet the need.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DescriptorLimit {
    /// Descriptors needed.
    pub needed: u64,
    /// The soft limit before.
    pub was: u64,
    /// The soft limit now (at least `needed`).
    pub soft: u64,
}

/// Makes sure this process may open the descriptors of `companion_links` links and
/// `sitl_vehicles` built-in SITL vehicles: raises the soft `RLIMIT_NOFILE` to [`needed`] when
/// it is lower (never above the hard limit, and never lowers it), or refuses with the number
/// needed and the hard limit.
pub fn ensure(companion_links: usize, sitl_vehicles: usize) -> Result<DescriptorLimit, DescriptorError> {
    let needed = needed(companion_links, sitl_vehicles);
    let (soft, hard) = getrlimit(Resource::RLIMIT_NOFILE)?;
    if soft >= needed {
        return Ok(DescriptorLimit { needed, was: soft, soft });
    }
    if hard < needed {
        return Err(DescriptorError::HardLimit { vehicles: companion_links.max(sitl_vehicles), needed, hard });
    }
    setrlimit(Resource::RLIMIT_NOFILE, needed, hard)?;
    tracing::info!("raised the soft RLIMIT_NOFILE from {soft} to {needed} for the fleet's sockets");
    Ok(DescriptorLimit { needed, was: soft, soft: needed })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thousand_vehicles_with_the_builtin_sitl_need_4064() {
        assert_eq!(needed(1000, 1000), 4064);
        assert_eq!(needed(3, 0), 70);
    }

    #[test]
    fn a_need_within_the_soft_limit_changes_nothing_and_beyond_the_hard_one_is_refused() {
        let (soft, hard) = getrlimit(Resource::RLIMIT_NOFILE).unwrap();
        let small = ensure(1, 0).unwrap();
        assert_eq!((small.was, small.soft), (soft, soft));
        assert_eq!(getrlimit(Resource::RLIMIT_NOFILE).unwrap(), (soft, hard));
        if hard < u64::MAX / 4 {
            let too_many = usize::try_from(hard).unwrap();
            let error = ensure(too_many, 0).unwrap_err().to_string();
            assert!(error.contains(&format!("need {}", needed(too_many, 0))), "{error}");
            assert!(error.contains(&format!("hard limit of {hard}")), "{error}");
        }
    }
}
