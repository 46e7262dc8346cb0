//! Byte transports: UDP and serial through rust-mavlink's connections, and an in-process
//! pipe (`m7 sim` carries the very same MAVLink 2 frames over the bus, so a seeded run stays
//! bit-reproducible; UDP delivery order and timing are not).

use crate::codec::{Decoder, Sender, encode};
use crate::url::Endpoint;
use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{Connectable, Connection, MavConnection, MavHeader, UdpConfig, UdpMode};
use std::net::UdpSocket;

/// A transport failure.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// Opening the endpoint failed.
    #[error("cannot open MAVLink endpoint {endpoint}: {source}")]
    Open {
        /// The endpoint.
        endpoint: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Sending failed.
    #[error("MAVLink send failed: {0}")]
    Send(String),
    /// Receiving failed for a reason other than "nothing there".
    #[error("MAVLink receive failed: {0}")]
    Receive(String),
}

/// In-process byte pipe: frames out, bytes in.
#[derive(Default)]
pub struct Pipe {
    decoder: Decoder,
    outgoing: Vec<Vec<u8>>,
}

impl Pipe {
    /// Bytes received from the peer.
    pub fn push(&mut self, bytes: &[u8]) {
        self.decoder.push(bytes);
    }

    /// The frames sent since the last call, one per message.
    pub fn take_outgoing(&mut self) -> Vec<Vec<u8>> {
        std::mem::take(&mut self.outgoing)
    }
}

/// Where the link's bytes go.
pub enum Transport {
    /// UDP or serial (rust-mavlink; it numbers the frames itself).
    Connection(Box<Connection<MavMessage>>, String),
    /// The in-process pipe, with our own sequence numbering.
    Pipe(Pipe, Sender),
}

impl Transport {
    /// Opens a UDP or serial endpoint.
    pub fn open(ep: &Endpoint) -> Result<Transport, TransportError> {
        let name = ep.to_string();
        let open_err = |source| TransportError::Open {
            endpoint: name.clone(),
            source,
        };
        let conn = match ep {
            Endpoint::UdpIn(a) => UdpSocket::bind(a)
                .and_then(|s| UdpConfig::from_socket(s, UdpMode::Udpin))
                .and_then(|c| c.connect::<MavMessage>()),
            Endpoint::UdpOut(a) => {
                UdpSocket::bind(if a.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" })
                    .and_then(|s| {
                        s.connect(a)?;
                        UdpConfig::from_socket(s, UdpMode::Udpout)
                    })
                    .and_then(|c| c.connect::<MavMessage>())
            }
            Endpoint::Serial { path, baud } => {
                mavlink::SerialConfig::new(path.clone(), *baud).connect::<MavMessage>()
            }
        }
        .map_err(open_err)?;
        Ok(Transport::from_connection(conn, name))
    }

    /// A UDP transport on an already bound socket: `listen` = reply to whoever sends
    /// (udpin); otherwise the socket must be connected to its peer (udpout).
    pub fn udp(socket: UdpSocket, listen: bool) -> Result<Transport, TransportError> {
        let name = socket
            .local_addr()
            .map(|a| format!("udp://{a}"))
            .unwrap_or_else(|_| "udp".into());
        let mode = if listen {
            UdpMode::Udpin
        } else {
            UdpMode::Udpout
        };
        let conn = UdpConfig::from_socket(socket, mode)
            .and_then(|c| c.connect::<MavMessage>())
            .map_err(|source| TransportError::Open {
                endpoint: name.clone(),
                source,
            })?;
        Ok(Transport::from_connection(conn, name))
    }

    fn from_connection(mut conn: Connection<MavMessage>, name: String) -> Transport {
        conn.set_protocol_version(mavlink::MavlinkVersion::V2);
        conn.set_allow_recv_any_version(true);
        Transport::Connection(Box::new(conn), name)
    }

    /// The in-process pipe, sending as `system_id`/`component_id`.
    pub fn pipe(system_id: u8, component_id: u8) -> Transport {
        Transport::Pipe(Pipe::default(), Sender::new(system_id, component_id))
    }

    /// The pipe, when this is one.
    pub fn as_pipe(&mut self) -> Option<&mut Pipe> {
        match self {
            Transport::Pipe(p, _) => Some(p),
            Transport::Connection(..) => None,
        }
    }

    /// A short description (`udp://127.0.0.1:14540`, `pipe`).
    pub fn describe(&self) -> String {
        match self {
            Transport::Connection(_, n) => n.clone(),
            Transport::Pipe(..) => "in-process pipe".into(),
        }
    }

    /// Sends one message as `system_id`/`component_id`. A UDP listener that has not heard
    /// from its peer yet drops it (there is nobody to send to).
    pub fn send(
        &mut self,
        system_id: u8,
        component_id: u8,
        msg: &MavMessage,
    ) -> Result<(), TransportError> {
        match self {
            Transport::Connection(c, _) => {
                let header = MavHeader {
                    system_id: u32::from(system_id),
                    component_id,
                    sequence: 0,
                };
                match c.send(&header, msg) {
                    Ok(_) => Ok(()),
                    // Nobody listening on the other end yet (ICMP port unreachable).
                    Err(mavlink::error::MessageWriteError::Io(e))
                        if e.kind() == std::io::ErrorKind::ConnectionRefused =>
                    {
                        Ok(())
                    }
                    Err(e) => Err(TransportError::Send(e.to_string())),
                }
            }
            Transport::Pipe(p, s) => {
                s.system_id = system_id;
                s.component_id = component_id;
                let mut buf = Vec::with_capacity(64);
                encode(s.next_header(), msg, &mut buf);
                p.outgoing.push(buf);
                Ok(())
            }
        }
    }

    /// The next received message, `None` when nothing is waiting. Frames that fail to parse
    /// are skipped.
    pub fn try_recv(&mut self) -> Result<Option<(MavHeader, MavMessage)>, TransportError> {
        match self {
            Transport::Connection(c, _) => loop {
                match c.try_recv() {
                    Ok(m) => return Ok(Some(m)),
                    Err(MessageReadError::Parse(_)) => continue,
                    Err(MessageReadError::Io(e))
                        if matches!(
                            e.kind(),
                            std::io::ErrorKind::WouldBlock
                                | std::io::ErrorKind::TimedOut
                                | std::io::ErrorKind::UnexpectedEof
                                | std::io::ErrorKind::ConnectionRefused
                        ) =>
                    {
                        return Ok(None);
                    }
                    Err(e) => return Err(TransportError::Receive(e.to_string())),
                }
            },
            Transport::Pipe(p, _) => Ok(p.decoder.next_message()),
        }
    }
}
