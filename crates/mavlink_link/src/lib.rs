//! # mavlink_link: the companion computer's MAVLink link to PX4
//!
//! - [`url`]: endpoint URLs (`udp://:14540`, `udpout://HOST:PORT`, `serial:///dev/ttyTHS1:921600`).
//! - [`codec`]: MAVLink 2 framing (rust-mavlink's reader and writer) over any byte chunking.
//! - [`boundary`]: the one ENU/FLU ↔ NED/FRD conversion of the companion.
//! - [`link`]: the protocol as a pure state machine (heartbeat, offboard setpoint stream,
//!   commands with acknowledgement and retries, link health, ODOMETRY out).
//! - [`transport`]: UDP and serial (rust-mavlink's connections) and the in-process byte pipe.
//! - [`stage`]: the `mavlink_link` stage on the bus.
#![warn(missing_docs)]

pub mod boundary;
pub mod codec;
pub mod link;
pub mod stage;
pub mod timesync;
pub mod transport;
pub mod url;

pub use codec::{Decoder, Sender, encode};
pub use link::{Link, LinkConfig, LinkOutput};
pub use mavlink;
pub use mavlink::dialects::common::MavMessage;
pub use stage::LinkStage;
pub use transport::{Transport, TransportError};
pub use url::Endpoint;
