//! # m7 runtime
//!
//! - [`Bus`]: typed publishers and subscribers over iceoryx2 **ipc** services named
//!   `m7/<instance>/<topic>`, so another process (`m7 topics echo`, a Python script) can attach
//!   to a running stack and two instances never see each other.
//! - [`Stage`]: a pure step (inputs in, outputs out, an optional timer). In [`Mode::Lockstep`]
//!   the [`Graph`] steps its stages on the calling thread in bulk-synchronous rounds, so that a
//!   seeded simulation produces identical bytes whatever the machine (see [`lockstep`]); in
//!   [`Mode::Realtime`] each stage has its own thread and sleeps in an iceoryx2 `WaitSet` until
//!   one of its inputs notifies or its timer falls due.
//! - [`Clock`]: monotonic time on the vehicle, simulated time in the simulator.
#![warn(missing_docs)]

pub mod clock;
pub mod graph;
pub mod lockstep;
mod ports;

pub use clock::{Clock, MonotonicClock, SimClock};
pub use graph::{Graph, Mode, Outbox, Source, Stage, StageError, StageReport};
pub use iceoryx2::prelude::LogLevel;
pub use ports::{
    Bus, BusError, ErasedSubscriber, ImageLoan, ImagePublisher, ImageSubscriber, Inbox,
    MessageLoan, Publisher, Received, Subscriber, TopicListEntry, list_instances, list_topics,
};

/// Silences iceoryx2's own logging below `level` (it logs through `tracing`).
pub fn set_iceoryx2_log_level(level: iceoryx2::prelude::LogLevel) {
    iceoryx2::prelude::set_log_level(level);
}
