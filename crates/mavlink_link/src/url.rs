//! Endpoint URLs as PX4 and MAVSDK users write them.
//!
//! - `udp://[host]:port` or `udpin://host:port`: listen on `host:port` (all interfaces when
//!   `host` is empty) and answer whoever sends (MAVSDK's `udp://:14540`, `udpin://0.0.0.0:14540`).
//! - `udpout://host:port`: send to `host:port` from an ephemeral port (PX4's remote port).
//! - `serial:///dev/ttyTHS1:921600` (MAVSDK's form; the baud rate defaults to 57600).

use std::net::SocketAddr;

/// A parsed endpoint.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// Listen on this address; reply to the last sender.
    UdpIn(SocketAddr),
    /// Send to this address.
    UdpOut(SocketAddr),
    /// A serial port.
    Serial {
        /// Device path, such as `/dev/ttyTHS1`.
        path: String,
        /// Baud rate `[bit/s]`.
        baud: u32,
    },
}

/// A URL that cannot be used, with the reason.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error(
    "invalid MAVLink endpoint `{url}`: {reason} (expected udp://:14540, udpin://HOST:PORT, udpout://HOST:PORT or serial:///dev/ttyX:BAUD)"
)]
pub struct UrlError {
    /// The URL as given.
    pub url: String,
    /// What is wrong with it.
    pub reason: String,
}

fn socket(url: &str, rest: &str) -> Result<SocketAddr, UrlError> {
    let err = |reason: String| UrlError {
        url: url.to_string(),
        reason,
    };
    let (host, port) = rest
        .rsplit_once(':')
        .ok_or_else(|| err("missing `:PORT`".into()))?;
    let port: u16 = port
        .parse()
        .map_err(|_| err(format!("`{port}` is not a port number (0-65535)")))?;
    let host = match host.trim_start_matches('[').trim_end_matches(']') {
        "" => "0.0.0.0",
        "localhost" => "127.0.0.1",
        h => h,
    };
    let ip: std::net::IpAddr = host
        .parse()
        .map_err(|_| err(format!("`{host}` is not an IP address")))?;
    Ok(SocketAddr::new(ip, port))
}

impl std::str::FromStr for Endpoint {
    type Err = UrlError;

    fn from_str(url: &str) -> Result<Endpoint, UrlError> {
        let err = |reason: &str| UrlError {
            url: url.to_string(),
            reason: reason.to_string(),
        };
        let (scheme, rest) = url
            .split_once("://")
            .ok_or_else(|| err("missing `scheme://`"))?;
        match scheme {
            "udp" | "udpin" => Ok(Endpoint::UdpIn(socket(url, rest)?)),
            "udpout" => {
                let a = socket(url, rest)?;
                if a.ip().is_unspecified() || a.port() == 0 {
                    return Err(err("udpout needs a destination host and port"));
                }
                Ok(Endpoint::UdpOut(a))
            }
            "serial" => {
                if !rest.starts_with('/') {
                    return Err(err("the serial device must be an absolute path"));
                }
                let (path, baud) = match rest.rsplit_once(':') {
                    Some((p, b)) => (
                        p,
                        b.parse::<u32>()
                            .ok()
                            .filter(|&b| b > 0)
                            .ok_or_else(|| err("the baud rate must be a positive integer"))?,
                    ),
                    None => (rest, 57_600),
                };
                if path.len() <= 1 {
                    return Err(err("missing the serial device path"));
                }
                Ok(Endpoint::Serial {
                    path: path.to_string(),
                    baud,
                })
            }
            other => Err(err(&format!("unknown scheme `{other}`"))),
        }
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::UdpIn(a) => write!(f, "udpin://{a}"),
            Endpoint::UdpOut(a) => write!(f, "udpout://{a}"),
            Endpoint::Serial { path, baud } => write!(f, "serial://{path}:{baud}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_and_mavsdk_forms_parse() {
        assert_eq!(
            "udp://:14540".parse(),
            Ok(Endpoint::UdpIn("0.0.0.0:14540".parse().unwrap()))
        );
        assert_eq!(
            "udpin://127.0.0.1:0".parse(),
            Ok(Endpoint::UdpIn("127.0.0.1:0".parse().unwrap()))
        );
        assert_eq!(
            "udpout://localhost:14550".parse(),
            Ok(Endpoint::UdpOut("127.0.0.1:14550".parse().unwrap()))
        );
        assert_eq!(
            "serial:///dev/ttyTHS1:921600".parse(),
            Ok(Endpoint::Serial {
                path: "/dev/ttyTHS1".into(),
                baud: 921_600
            })
        );
        assert_eq!(
            "serial:///dev/ttyACM0".parse::<Endpoint>().unwrap(),
            Endpoint::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 57_600
            }
        );
    }

    #[test]
    fn bad_urls_say_why() {
        for (url, why) in [
            ("14540", "scheme"),
            ("tcp://:5760", "unknown scheme"),
            ("udp://:port", "not a port"),
            ("udp://:70000", "not a port"),
            ("udp://host:14540", "not an IP"),
            ("udpout://:14550", "destination"),
            ("serial://ttyS0:57600", "absolute"),
            ("serial:///dev/ttyS0:fast", "baud"),
        ] {
            let e = url.parse::<Endpoint>().unwrap_err();
            assert!(e.to_string().contains(why), "{url}: {e}");
        }
    }
}
