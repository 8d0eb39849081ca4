//! Addresses as a mission (and the command line) writes them, parsed but not resolved: a
//! UDP peer is an IP socket address or a host name with a port, a vehicle may instead be on a
//! serial device. Nothing here touches the network: the link layer resolves a host name when
//! `fly` binds the vehicle's socket, so loading or checking a mission never waits on DNS, and
//! a name is resolved once.

use std::net::SocketAddr;
use std::path::PathBuf;

/// The form of an address, for messages.
pub const ADDRESS_FORM: &str =
    "HOST:PORT with a host name or an IP address, such as \"127.0.0.1:14580\" or \"localhost:14580\"";
/// The form of a ground station's address, for messages.
pub const GCS_FORM: &str = "udpout:HOST:PORT, such as \"udpout:localhost:14550\"";
/// The form of a serial address, for messages.
pub const SERIAL_FORM: &str = "serial:DEVICE:BAUD, such as \"serial:/dev/ttyUSB0:921600\"";

/// The baud rates a serial link may use: the standard termios ones from 9600 up.
pub const SERIAL_BAUD_RATES: [u32; 14] = [
    9_600, 19_200, 38_400, 57_600, 115_200, 230_400, 460_800, 500_000, 576_000, 921_600, 1_000_000, 1_500_000,
    2_000_000, 3_000_000,
];

/// A UDP address as written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum UdpAddress {
    /// An IP socket address literal (`127.0.0.1:14580`, `[::1]:14580`): nothing to resolve.
    Ip(SocketAddr),
    /// A host name and a port (`localhost:14580`); the link resolves the name to its first
    /// IPv4 address when it binds.
    Name {
        /// The host name, without white space or a colon.
        host: String,
        /// The port.
        port: u16,
    },
}

impl std::fmt::Display for UdpAddress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            UdpAddress::Ip(address) => write!(f, "{address}"),
            UdpAddress::Name { host, port } => write!(f, "{host}:{port}"),
        }
    }
}

/// A serial device and its baud rate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialDevice {
    /// The device, e.g. `/dev/ttyUSB0`.
    pub path: PathBuf,
    /// Bits per second, one of [`SERIAL_BAUD_RATES`].
    pub baud: u32,
}

/// Where the companion sends to a vehicle (`vehicles[i].address`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// A UDP peer.
    Udp(UdpAddress),
    /// A serial port, bridged to the vehicle's link in the companion (`serial:DEVICE:BAUD`).
    Serial(SerialDevice),
}

/// Why a text is not an address of the form asked for; shown as the text given, then
/// [`FormError::reason`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FormError {
    /// Not of the form allowed.
    Form {
        /// The text given, trimmed.
        text: String,
        /// What is allowed.
        allowed: &'static str,
    },
    /// A serial device where only a UDP address is allowed.
    Serial {
        /// The text given, trimmed.
        text: String,
    },
}

impl FormError {
    /// What is wrong, without the text given (for a message that names it already).
    pub fn reason(&self) -> String {
        match self {
            FormError::Form { allowed, .. } => format!("expected {allowed}"),
            FormError::Serial { .. } => "a serial device is only a vehicle's address (`vehicles[i].address = \
                 \"serial:/dev/ttyUSB0:921600\"`, bridged in the companion); here give HOST:PORT"
                .to_owned(),
        }
    }

    /// The text given, trimmed.
    pub fn text(&self) -> &str {
        match self {
            FormError::Form { text, .. } | FormError::Serial { text } => text,
        }
    }
}

impl std::fmt::Display for FormError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}: {}", self.text(), self.reason())
    }
}

impl std::error::Error for FormError {}

/// `HOST:PORT` (or an IP socket address literal) as a UDP address; a serial device is
/// refused by name.
pub fn parse_udp(text: &str) -> Result<UdpAddress, FormError> {
    let text = text.trim();
    if let Ok(address) = text.parse::<SocketAddr>() {
        return Ok(UdpAddress::Ip(address));
    }
    if text.starts_with("serial:") || text.starts_with("/dev/") {
        return Err(FormError::Serial { text: text.to_owned() });
    }
    let form = || FormError::Form { text: text.to_owned(), allowed: ADDRESS_FORM };
    let (host, port) = text.rsplit_once(':').ok_or_else(form)?;
    let port: u16 = port.parse().map_err(|_| form())?;
    if host.is_empty() || host.contains(':') || host.contains(char::is_whitespace) {
        return Err(form());
    }
    Ok(UdpAddress::Name { host: host.to_owned(), port })
}

/// A ground station's `udpout:HOST:PORT` as the UDP address its datagrams go to.
pub fn parse_gcs(text: &str) -> Result<UdpAddress, FormError> {
    let trimmed = text.trim();
    let form = || FormError::Form { text: trimmed.to_owned(), allowed: GCS_FORM };
    let Some(rest) = trimmed.strip_prefix("udpout:") else {
        if trimmed.starts_with("serial:") {
            return Err(FormError::Serial { text: trimmed.to_owned() });
        }
        return Err(form());
    };
    parse_udp(rest).map_err(|e| match e {
        FormError::Form { .. } => form(),
        other => other,
    })
}

/// `serial:DEVICE:BAUD` as a device; `None` when `text` is no serial address, else why it is
/// not a valid one (the form or the rates allowed).
pub fn parse_serial(text: &str) -> Option<Result<SerialDevice, String>> {
    let rest = text.trim().strip_prefix("serial:")?;
    let Some((path, baud)) = rest.rsplit_once(':').filter(|(p, _)| !p.is_empty()) else {
        return Some(Err(format!("expected {SERIAL_FORM}")));
    };
    let allowed = || SERIAL_BAUD_RATES.map(|b| b.to_string()).join(", ");
    Some(match baud.parse::<u32>().ok().filter(|b| SERIAL_BAUD_RATES.contains(b)) {
        Some(baud) => Ok(SerialDevice { path: PathBuf::from(path), baud }),
        None => Err(format!("baud rate {baud:?}: one of {}", allowed())),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn literals_stay_literal_and_names_wait_for_the_link() {
        assert_eq!(parse_udp("127.0.0.1:14580"), Ok(UdpAddress::Ip("127.0.0.1:14580".parse().unwrap())));
        assert_eq!(parse_udp("[::1]:14580"), Ok(UdpAddress::Ip("[::1]:14580".parse().unwrap())));
        let name = parse_udp(" no-such-host.invalid:14550 ").unwrap();
        assert_eq!(name, UdpAddress::Name { host: "no-such-host.invalid".into(), port: 14550 });
        assert_eq!(name.to_string(), "no-such-host.invalid:14550");
    }

    #[test]
    fn a_bad_form_names_the_text_and_the_form() {
        for text in ["localhost", "localhost:", ":14550", "localhost:99999", "a b:1"] {
            let error = parse_udp(text).unwrap_err();
            assert!(matches!(error, FormError::Form { .. }), "{text}: {error}");
            assert!(error.to_string().contains(&format!("{:?}", text.trim())), "{error}");
            assert!(error.to_string().contains("HOST:PORT"), "{error}");
        }
    }

    #[test]
    fn serial_is_a_vehicle_address_only() {
        for text in ["serial:/dev/ttyUSB0:921600", "/dev/ttyUSB0:921600"] {
            let error = parse_udp(text).unwrap_err();
            assert!(matches!(error, FormError::Serial { .. }));
            assert!(error.to_string().contains("only a vehicle's address"), "{error}");
        }
        assert!(matches!(parse_gcs("serial:/dev/ttyUSB0:57600"), Err(FormError::Serial { .. })));
        assert_eq!(
            parse_serial(" serial:/dev/ttyUSB0:921600"),
            Some(Ok(SerialDevice { path: PathBuf::from("/dev/ttyUSB0"), baud: 921_600 }))
        );
    }

    #[test]
    fn a_serial_address_needs_a_device_and_a_standard_rate() {
        assert_eq!(parse_serial("/dev/ttyUSB0:921600"), None);
        assert_eq!(parse_serial("serial:/dev/ttyUSB0"), Some(Err(format!("expected {SERIAL_FORM}"))));
        assert_eq!(parse_serial("serial::921600"), Some(Err(format!("expected {SERIAL_FORM}"))));
        let error = parse_serial("serial:/dev/ttyUSB0:12345").unwrap().unwrap_err();
        assert!(error.starts_with("baud rate \"12345\": one of 9600, 19200,"), "{error}");
        assert!(error.ends_with("2000000, 3000000"), "{error}");
    }

    #[test]
    fn ground_stations_are_udpout() {
        assert_eq!(parse_gcs("udpout:localhost:14550"), Ok(UdpAddress::Name { host: "localhost".into(), port: 14550 }));
        assert_eq!(parse_gcs("udpout:10.0.0.2:14551"), Ok(UdpAddress::Ip("10.0.0.2:14551".parse().unwrap())));
        for text in ["localhost:14550", "udp:localhost:14550", "udpout:localhost", "udpout:"] {
            let error = parse_gcs(text).unwrap_err();
            assert_eq!(error, FormError::Form { text: text.to_owned(), allowed: GCS_FORM }, "{text}");
            assert!(error.to_string().contains("udpout:HOST:PORT"));
        }
    }
}
