//! Addresses resolved: a mission's or the command line's `HOST:PORT` (parsed by
//! [`crate::mission::endpoint`]) as the socket address the companion binds or sends to, a host
//! name resolved once, when `fly` binds, to its first IPv4 address (every socket of the
//! companion is IPv4 unless an IPv6 literal is given); a ground station's `udpout:HOST:PORT`
//! likewise. A serial device (`serial:/dev/ttyUSB0:921600`) is a vehicle's address only
//! ([`super::serial`]); anywhere else it is refused by name.

use std::net::{SocketAddr, ToSocketAddrs};

use crate::mission::endpoint::{self, FormError, UdpAddress};

/// The form of a local address without a port, for messages.
pub(crate) const HOST_FORM: &str =
    "a host name or an IP address, such as \"0.0.0.0\", \"192.168.1.10\" or \"localhost\"";

/// Why an address was refused; shown as the text given, then [`AddressError::reason`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AddressError {
    /// Not of the form allowed.
    Form {
        /// The text given.
        text: String,
        /// What is allowed.
        allowed: &'static str,
    },
    /// The host name does not resolve (the resolver's reason).
    Unresolved {
        /// The text given.
        text: String,
        /// Its host part.
        host: String,
        /// The resolver's reason.
        reason: String,
    },
    /// The host name resolves, but to no IPv4 address.
    NoIpv4 {
        /// The text given.
        text: String,
        /// Its host part.
        host: String,
    },
    /// A serial device: not a link the companion has.
    Serial {
        /// The text given.
        text: String,
    },
}

impl From<FormError> for AddressError {
    fn from(error: FormError) -> AddressError {
        match error {
            FormError::Form { text, allowed } => AddressError::Form { text, allowed },
            FormError::Serial { text } => AddressError::Serial { text },
        }
    }
}

impl AddressError {
    /// What is wrong, without the text given (for a message that names it already).
    pub fn reason(&self) -> String {
        match self {
            AddressError::Form { text, allowed } => FormError::Form { text: text.clone(), allowed }.reason(),
            AddressError::Unresolved { host, reason, .. } => {
                format!("the host name {host:?} does not resolve ({reason})")
            }
            AddressError::NoIpv4 { host, .. } => format!(
                "the host name {host:?} has no IPv4 address (give an IPv6 literal such as \"[::1]:14580\" for IPv6)"
            ),
            AddressError::Serial { text } => FormError::Serial { text: text.clone() }.reason(),
        }
    }

    fn text(&self) -> &str {
        match self {
            AddressError::Form { text, .. }
            | AddressError::Unresolved { text, .. }
            | AddressError::NoIpv4 { text, .. }
            | AddressError::Serial { text } => text,
        }
    }
}

impl std::fmt::Display for AddressError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}: {}", self.text(), self.reason())
    }
}

impl std::error::Error for AddressError {}

/// `HOST:PORT` (or an IP socket address literal) as a socket address: a host name resolves to
/// its first IPv4 address.
pub(crate) fn resolve(text: &str) -> Result<SocketAddr, AddressError> {
    resolve_udp(&endpoint::parse_udp(text)?)
}

/// A parsed UDP address as a socket address: a literal as it is, a host name resolved (now,
/// by the system's resolver) to its first IPv4 address.
pub fn resolve_udp(address: &UdpAddress) -> Result<SocketAddr, AddressError> {
    let (host, port) = match address {
        UdpAddress::Ip(address) => return Ok(*address),
        UdpAddress::Name { host, port } => (host.as_str(), *port),
    };
    let unresolved =
        |reason: String| AddressError::Unresolved { text: address.to_string(), host: host.to_owned(), reason };
    let mut candidates = (host, port).to_socket_addrs().map_err(|e| unresolved(e.to_string()))?.peekable();
    if candidates.peek().is_none() {
        return Err(unresolved("no address".to_owned()));
    }
    candidates
        .find(SocketAddr::is_ipv4)
        .ok_or_else(|| AddressError::NoIpv4 { text: address.to_string(), host: host.to_owned() })
}
/// A host name or an IP address (no port) as an IP address: a name resolves to its first
/// IPv4 address.
pub fn resolve_host(text: &str) -> Result<std::net::IpAddr, AddressError> {
    let text = text.trim();
    if let Ok(ip) = text.trim_start_matches('[').trim_end_matches(']').parse::<std::net::IpAddr>() {
        return Ok(ip);
    }
    if text.is_empty() || text.contains(':') || text.contains(char::is_whitespace) {
        return Err(AddressError::Form { text: text.to_owned(), allowed: HOST_FORM });
    }
    resolve(&format!("{text}:0")).map(|a| a.ip()).map_err(|e| match e {
        AddressError::Unresolved { host, reason, .. } => {
            AddressError::Unresolved { text: text.to_owned(), host, reason }
        }
        AddressError::NoIpv4 { host, .. } => AddressError::NoIpv4 { text: text.to_owned(), host },
        other => other,
    })
}

/// A ground station's `udpout:HOST:PORT` as the socket address its datagrams go to.
pub fn gcs(text: &str) -> Result<SocketAddr, AddressError> {
    resolve_udp(&endpoint::parse_gcs(text)?)
}

/// The address vehicle number `index` (0 for the mission's first) listens on with the port
/// base `port_base`: `port_base + index` (PROTOCOL-vehicle.md's convention; a base of 0: an
/// ephemeral port each), or `None` past port 65535.
pub fn with_port_base(ip: std::net::IpAddr, port_base: u16, index: usize) -> Option<SocketAddr> {
    if port_base == 0 {
        return Some(SocketAddr::new(ip, 0));
    }
    let port = u16::try_from(usize::from(port_base) + index).ok()?;
    Some(SocketAddr::new(ip, port))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::endpoint::GCS_FORM;

    #[test]
    fn literals_pass_and_localhost_resolves_to_ipv4() {
        assert_eq!(resolve("127.0.0.1:14580"), Ok("127.0.0.1:14580".parse().unwrap()));
        assert_eq!(resolve("[::1]:14580"), Ok("[::1]:14580".parse().unwrap()));
        assert_eq!(resolve(" localhost:14550 "), Ok("127.0.0.1:14550".parse().unwrap()));
    }

    #[test]
    fn a_bad_form_names_the_text_and_the_form() {
        for text in ["localhost", "localhost:", ":14550", "localhost:99999", "a b:1"] {
            let error = resolve(text).unwrap_err();
            assert!(matches!(error, AddressError::Form { .. }), "{text}: {error}");
            assert!(error.to_string().contains(&format!("{:?}", text.trim())), "{error}");
            assert!(error.to_string().contains("HOST:PORT"), "{error}");
        }
    }

    #[test]
    fn an_unresolvable_name_is_named() {
        let error = resolve("no-such-host.invalid:14550").unwrap_err();
        assert!(matches!(error, AddressError::Unresolved { .. }), "{error}");
        assert!(error.to_string().contains("\"no-such-host.invalid\" does not resolve"), "{error}");
    }

    #[test]
    fn serial_is_refused_where_it_is_no_vehicle_address() {
        for text in ["serial:/dev/ttyUSB0:921600", "/dev/ttyUSB0:921600"] {
            let error = resolve(text).unwrap_err();
            assert!(matches!(error, AddressError::Serial { .. }));
            assert!(error.to_string().contains("only a vehicle's address"), "{error}");
        }
        assert!(matches!(gcs("serial:/dev/ttyUSB0:57600"), Err(AddressError::Serial { .. })));
    }

    #[test]
    fn a_listen_host_is_an_ip_or_a_name() {
        assert_eq!(resolve_host("0.0.0.0"), Ok([0, 0, 0, 0].into()));
        assert_eq!(resolve_host("localhost"), Ok([127, 0, 0, 1].into()));
        assert_eq!(resolve_host("::1"), Ok(std::net::Ipv6Addr::LOCALHOST.into()));
        assert_eq!(
            resolve_host("localhost:14540"),
            Err(AddressError::Form { text: "localhost:14540".into(), allowed: HOST_FORM })
        );
        let error = resolve_host("no-such-host.invalid").unwrap_err();
        assert!(error.to_string().starts_with("\"no-such-host.invalid\": the host name"), "{error}");
    }

    #[test]
    fn gcs_specs_are_udpout() {
        assert_eq!(gcs("udpout:localhost:14550"), Ok("127.0.0.1:14550".parse().unwrap()));
        assert_eq!(gcs("udpout:10.0.0.2:14551"), Ok("10.0.0.2:14551".parse().unwrap()));
        for text in ["localhost:14550", "udp:localhost:14550", "udpout:localhost", "udpout:"] {
            let error = gcs(text).unwrap_err();
            assert_eq!(error, AddressError::Form { text: text.to_owned(), allowed: GCS_FORM }, "{text}");
            assert!(error.to_string().contains("udpout:HOST:PORT"));
        }
    }

    #[test]
    fn the_port_base_numbers_vehicles_in_mission_order() {
        let ip = std::net::IpAddr::from([0, 0, 0, 0]);
        assert_eq!(with_port_base(ip, 14540, 0), Some("0.0.0.0:14540".parse().unwrap()));
        assert_eq!(with_port_base(ip, 14540, 2), Some("0.0.0.0:14542".parse().unwrap()));
        assert_eq!(with_port_base(ip, 65535, 1), None);
        assert_eq!(with_port_base(ip, 0, 2), Some("0.0.0.0:0".parse().unwrap()));
    }
}
