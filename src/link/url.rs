//! MAVLink connection URLs, in the `mavlink` crate / MAVProxy convention (DESIGN.md §3):
//!
//! | URL | meaning |
//! |---|---|
//! | `serial:/dev/ttyUSB0:57600` | serial device at a baud rate |
//! | `udpin:0.0.0.0:14550` | listen on a UDP port; reply to the autopilot (before it is heard, to whoever spoke last) |
//! | `udpout:192.168.1.10:14550` | send to a UDP address (and read what comes back) |
//! | `tcpin:0.0.0.0:5760` | listen for TCP clients; our frames go to the autopilot's |
//! | `tcpout:127.0.0.1:5760` | connect to a TCP server (SITL's default port 5760) |
//!
//! IPv6 hosts go in brackets: `udpin:[::]:14550`.

use std::fmt;

/// A parsed MAVLink URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkUrl {
    /// A serial device path and its baud rate (bits/s).
    Serial { path: String, baud: u32 },
    /// Bind a UDP socket here; replies go to the autopilot (the last valid peer until it is
    /// heard).
    UdpIn(HostPort),
    /// Send UDP datagrams to this address from an ephemeral local port.
    UdpOut(HostPort),
    /// Listen for TCP clients here; the autopilot's connection keeps our frames (the newest
    /// client until it is heard).
    TcpIn(HostPort),
    /// Connect to this TCP server, reconnecting when it closes.
    TcpOut(HostPort),
}

/// A host name or IP literal and a port.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostPort {
    /// Host name or IP address (IPv6 without brackets).
    pub host: String,
    /// TCP/UDP port.
    pub port: u16,
}

impl fmt::Display for HostPort {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.host.contains(':') {
            write!(f, "[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{}:{}", self.host, self.port)
        }
    }
}

impl fmt::Display for LinkUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LinkUrl::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
            LinkUrl::UdpIn(hp) => write!(f, "udpin:{hp}"),
            LinkUrl::UdpOut(hp) => write!(f, "udpout:{hp}"),
            LinkUrl::TcpIn(hp) => write!(f, "tcpin:{hp}"),
            LinkUrl::TcpOut(hp) => write!(f, "tcpout:{hp}"),
        }
    }
}

/// A URL that could not be parsed; renders as one line naming the URL and the problem.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("MAVLink URL `{url}`: {msg}")]
pub struct UrlError {
    /// The URL as given.
    pub url: String,
    /// What is wrong with it.
    pub msg: String,
}

impl From<UrlError> for crate::Error {
    fn from(e: UrlError) -> Self {
        crate::Error::Usage(e.to_string())
    }
}

impl std::str::FromStr for LinkUrl {
    type Err = UrlError;
    fn from_str(s: &str) -> Result<Self, UrlError> {
        LinkUrl::parse(s)
    }
}

impl LinkUrl {
    /// Parse a URL such as `udpin:0.0.0.0:14550` or `serial:/dev/ttyACM0:115200`.
    pub fn parse(url: &str) -> Result<LinkUrl, UrlError> {
        let fail = |msg: String| UrlError {
            url: url.to_string(),
            msg,
        };
        let (scheme, rest) = url.split_once(':').ok_or_else(|| {
            fail(
                "expected SCHEME:ADDRESS with scheme serial, udpin, udpout, tcpin or tcpout".into(),
            )
        })?;
        match scheme {
            "serial" => {
                let (path, baud) = rest.rsplit_once(':').ok_or_else(|| {
                    fail("expected serial:DEVICE:BAUD, the baud rate is missing".into())
                })?;
                if path.is_empty() {
                    return Err(fail("the serial device path is empty".into()));
                }
                let baud: u32 = baud
                    .parse()
                    .map_err(|_| fail(format!("baud rate `{baud}` is not a positive integer")))?;
                if baud == 0 {
                    return Err(fail("baud rate must be positive".into()));
                }
                Ok(LinkUrl::Serial {
                    path: path.to_string(),
                    baud,
                })
            }
            "udpin" | "udpout" | "tcpin" | "tcpout" => {
                let hp = parse_host_port(rest).map_err(fail)?;
                Ok(match scheme {
                    "udpin" => LinkUrl::UdpIn(hp),
                    "udpout" => LinkUrl::UdpOut(hp),
                    "tcpin" => LinkUrl::TcpIn(hp),
                    _ => LinkUrl::TcpOut(hp),
                })
            }
            "udp" | "tcp" | "udpbcast" | "file" => Err(fail(format!(
                "scheme `{scheme}` is not supported; use udpin, udpout, tcpin, tcpout or serial"
            ))),
            other => Err(fail(format!(
                "unknown scheme `{other}`; expected serial, udpin, udpout, tcpin or tcpout"
            ))),
        }
    }

    /// True for transports that carry datagrams (frame boundaries = datagram boundaries).
    pub fn is_datagram(&self) -> bool {
        matches!(self, LinkUrl::UdpIn(_) | LinkUrl::UdpOut(_))
    }
}

fn parse_host_port(s: &str) -> Result<HostPort, String> {
    let (host, port) = if let Some(inner) = s.strip_prefix('[') {
        let (host, after) = inner
            .split_once(']')
            .ok_or_else(|| "an IPv6 host opened with `[` has no closing `]`".to_string())?;
        let port = after
            .strip_prefix(':')
            .ok_or_else(|| "expected HOST:PORT, the port is missing".to_string())?;
        (host, port)
    } else {
        let (host, port) = s
            .rsplit_once(':')
            .ok_or_else(|| "expected HOST:PORT, the port is missing".to_string())?;
        if host.contains(':') {
            return Err("an IPv6 host must be written in brackets, e.g. [::1]:14550".into());
        }
        (host, port)
    };
    if host.is_empty() {
        return Err("the host is empty (use 0.0.0.0 to listen on every interface)".into());
    }
    let port: u16 = port
        .parse()
        .map_err(|_| format!("port `{port}` is not a number in 0..=65535"))?;
    Ok(HostPort {
        host: host.to_string(),
        port,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hp(host: &str, port: u16) -> HostPort {
        HostPort {
            host: host.into(),
            port,
        }
    }

    #[test]
    fn parses_every_scheme() {
        assert_eq!(
            LinkUrl::parse("serial:/dev/ttyUSB0:57600").unwrap(),
            LinkUrl::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 57600
            }
        );
        assert_eq!(
            LinkUrl::parse("udpin:0.0.0.0:14550").unwrap(),
            LinkUrl::UdpIn(hp("0.0.0.0", 14550))
        );
        assert_eq!(
            LinkUrl::parse("udpout:localhost:14551").unwrap(),
            LinkUrl::UdpOut(hp("localhost", 14551))
        );
        assert_eq!(
            LinkUrl::parse("tcpin:127.0.0.1:5760").unwrap(),
            LinkUrl::TcpIn(hp("127.0.0.1", 5760))
        );
        assert_eq!(
            LinkUrl::parse("tcpout:[::1]:5760").unwrap(),
            LinkUrl::TcpOut(hp("::1", 5760))
        );
    }

    #[test]
    fn display_round_trips() {
        for s in [
            "serial:/dev/ttyACM0:115200",
            "udpin:0.0.0.0:14550",
            "udpout:10.0.0.2:14550",
            "tcpin:[::]:5760",
            "tcpout:127.0.0.1:5760",
        ] {
            assert_eq!(LinkUrl::parse(s).unwrap().to_string(), s);
        }
    }

    #[test]
    fn errors_name_the_url_and_the_problem() {
        let cases = [
            ("udpin:0.0.0.0", "port is missing"),
            ("udpin:0.0.0.0:99999", "port `99999`"),
            ("udpin::14550", "host is empty"),
            ("tcpout:::1:5760", "brackets"),
            ("tcpout:[::1:5760", "closing"),
            ("serial:/dev/ttyS0", "baud rate is missing"),
            ("serial:/dev/ttyS0:fast", "baud rate `fast`"),
            ("serial:/dev/ttyS0:0", "positive"),
            ("serial::57600", "path is empty"),
            ("http://x", "unknown scheme `http`"),
            ("udp:1.2.3.4:5", "not supported"),
            ("14550", "SCHEME:ADDRESS"),
        ];
        for (url, want) in cases {
            let e = LinkUrl::parse(url).unwrap_err();
            let msg = e.to_string();
            assert!(msg.starts_with(&format!("MAVLink URL `{url}`: ")), "{msg}");
            assert!(msg.contains(want), "{url}: {msg}");
            assert!(!msg.contains('\n'));
            let err: crate::Error = e.into();
            assert_eq!(err.exit_code(), 2);
        }
    }

    #[test]
    fn datagram_transports() {
        assert!(LinkUrl::parse("udpin:0.0.0.0:1").unwrap().is_datagram());
        assert!(!LinkUrl::parse("tcpin:0.0.0.0:1").unwrap().is_datagram());
    }
}
