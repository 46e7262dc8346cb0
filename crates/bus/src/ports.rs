//! Typed ports over iceoryx2 ipc services.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use msgs::{FrameHeader, ImageTopic, Message, Topic, TopicInfo, TopicKind, TopicVisitor};
use std::cell::Cell;
use std::collections::BTreeMap;

type Svc = ipc::Service;

/// Subscriber queue depth of message topics `[samples]`. Lockstep delivers every message of a
/// round before the next one, so this bounds the messages one topic may carry per round.
pub const MESSAGE_BUFFER: usize = 256;
/// Subscriber queue depth of camera topics `[frames]`.
pub const IMAGE_BUFFER: usize = 4;
const MAX_SUBSCRIBERS: usize = 16;
const MAX_PUBLISHERS: usize = 4;
const MAX_NODES: usize = 32;

/// Errors of the bus.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The instance id cannot be part of a service name.
    #[error("invalid instance id `{0}`: use 1-64 characters from [A-Za-z0-9_-]")]
    InvalidInstance(String),
    /// iceoryx2 refused to create the node.
    #[error("cannot create the iceoryx2 node `{node}`: {reason}")]
    Node {
        /// Node name.
        node: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// Opening or creating a service failed.
    #[error("cannot open service `{service}`: {reason}")]
    Service {
        /// Full service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// Creating a port failed.
    #[error("cannot create a {port} on `{service}`: {reason}")]
    Port {
        /// Port kind.
        port: &'static str,
        /// Full service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// Sending or receiving failed.
    #[error("{op} on `{service}` failed: {reason}")]
    Transfer {
        /// `send` or `receive`.
        op: &'static str,
        /// Full service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// No topic of that name exists.
    #[error("unknown topic `{0}` (see `m7 topics list`)")]
    UnknownTopic(String),
    /// An image does not fit the header it claims.
    #[error("camera frame on `{topic}`: header says {expected} bytes, got {got}")]
    ImageSize {
        /// Topic name.
        topic: &'static str,
        /// stride × height.
        expected: usize,
        /// Bytes provided.
        got: usize,
    },
}

fn err<E: core::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

/// One connection to the bus: an iceoryx2 node namespaced by an instance id. Ports are created
/// from it; like iceoryx2's ipc ports they stay on the thread that created them.
#[derive(Debug)]
pub struct Bus {
    instance: String,
    node: Node<Svc>,
}

impl Bus {
    /// Connects to instance `instance` as node `m7-<instance>-<role>`, first removing the stale
    /// resources of dead nodes (a run killed by SIGKILL), with a log line when it did.
    pub fn new(instance: &str, role: &str) -> Result<Bus, BusError> {
        validate_instance(instance)?;
        let node_name = format!("m7-{instance}-{role}");
        let name = NodeName::new(&node_name).map_err(|e| BusError::Node {
            node: node_name.clone(),
            reason: err(e),
        })?;
        // iceoryx2 would clean dead nodes silently at creation; do it ourselves to say so.
        let mut config = Config::global_config().clone();
        config.global.node.cleanup_dead_nodes_on_creation = false;
        let node = NodeBuilder::new()
            .config(&config)
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| BusError::Node {
                node: node_name.clone(),
                reason: err(e),
            })?;
        let state = node.try_cleanup_dead_nodes();
        if state.cleanups > 0 || state.failed_cleanups > 0 {
            tracing::info!(
                cleaned = state.cleanups,
                failed = state.failed_cleanups,
                "removed stale iceoryx2 resources left by dead nodes (a killed earlier run)"
            );
        }
        Ok(Bus {
            instance: instance.to_string(),
            node,
        })
    }

    /// The instance id.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// The full iceoryx2 service name of a topic: `m7/<instance>/<topic>`.
    pub fn service_name(&self, topic: &str) -> String {
        service_name(&self.instance, topic)
    }

    fn name(&self, topic: &str) -> Result<(String, ServiceName), BusError> {
        let full = self.service_name(topic);
        let sn = ServiceName::new(&full).map_err(|e| BusError::Service {
            service: full.clone(),
            reason: err(e),
        })?;
        Ok((full, sn))
    }

    fn event_ports(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, BusError> {
        let (full, sn) = self.name(topic)?;
        self.node
            .service_builder(&sn)
            .event()
            .max_nodes(MAX_NODES)
            .max_listeners(MAX_SUBSCRIBERS)
            .max_notifiers(MAX_PUBLISHERS)
            .open_or_create()
            .map_err(|e| BusError::Service {
                service: full,
                reason: err(e),
            })
    }

    fn notifier(&self, topic: &str) -> Result<Notifier<Svc>, BusError> {
        self.event_ports(topic)?
            .notifier_builder()
            .create()
            .map_err(|e| BusError::Port {
                port: "notifier",
                service: self.service_name(topic),
                reason: err(e),
            })
    }

    fn listener(&self, topic: &str) -> Result<Listener<Svc>, BusError> {
        self.event_ports(topic)?
            .listener_builder()
            .create()
            .map_err(|e| BusError::Port {
                port: "listener",
                service: self.service_name(topic),
                reason: err(e),
            })
    }

    fn message_service<T: Message>(
        &self,
        topic: Topic<T>,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, T, ()>, BusError>
    {
        let (full, sn) = self.name(topic.name())?;
        self.node
            .service_builder(&sn)
            .publish_subscribe::<T>()
            .max_nodes(MAX_NODES)
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(MESSAGE_BUFFER)
            .subscriber_max_borrowed_samples(4)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| BusError::Service {
                service: full,
                reason: err(e),
            })
    }

    fn image_service(
        &self,
        topic: ImageTopic,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], FrameHeader>,
        BusError,
    > {
        let (full, sn) = self.name(topic.info.name)?;
        self.node
            .service_builder(&sn)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .max_nodes(MAX_NODES)
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(8)
            .subscriber_max_buffer_size(IMAGE_BUFFER)
            .subscriber_max_borrowed_samples(IMAGE_BUFFER)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| BusError::Service {
                service: full,
                reason: err(e),
            })
    }

    /// A publisher of a message topic (it also notifies waiting subscribers).
    pub fn publisher<T: Message>(&self, topic: Topic<T>) -> Result<Publisher<T>, BusError> {
        let service = self.message_service(topic)?;
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| BusError::Port {
                port: "publisher",
                service: self.service_name(topic.name()),
                reason: err(e),
            })?;
        Ok(Publisher {
            topic,
            service_name: self.service_name(topic.name()),
            publisher,
            notifier: self.notifier(topic.name())?,
            seq: Cell::new(0),
        })
    }

    /// A subscriber of a message topic, with a listener to wait on.
    pub fn subscriber<T: Message>(&self, topic: Topic<T>) -> Result<Subscriber<T>, BusError> {
        let service = self.message_service(topic)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(MESSAGE_BUFFER)
            .create()
            .map_err(|e| BusError::Port {
                port: "subscriber",
                service: self.service_name(topic.name()),
                reason: err(e),
            })?;
        Ok(Subscriber {
            topic,
            service_name: self.service_name(topic.name()),
            subscriber,
            listener: self.listener(topic.name())?,
        })
    }

    /// A publisher of camera frames of at most `max_len` bytes (grows on demand).
    pub fn image_publisher(
        &self,
        topic: ImageTopic,
        max_len: usize,
    ) -> Result<ImagePublisher, BusError> {
        let service = self.image_service(topic)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_len.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| BusError::Port {
                port: "publisher",
                service: self.service_name(topic.info.name),
                reason: err(e),
            })?;
        Ok(ImagePublisher {
            topic,
            service_name: self.service_name(topic.info.name),
            publisher,
            notifier: self.notifier(topic.info.name)?,
            seq: Cell::new(0),
        })
    }

    /// A subscriber of camera frames.
    pub fn image_subscriber(&self, topic: ImageTopic) -> Result<ImageSubscriber, BusError> {
        let service = self.image_service(topic)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(IMAGE_BUFFER)
            .create()
            .map_err(|e| BusError::Port {
                port: "subscriber",
                service: self.service_name(topic.info.name),
                reason: err(e),
            })?;
        Ok(ImageSubscriber {
            topic,
            service_name: self.service_name(topic.info.name),
            subscriber,
            listener: self.listener(topic.info.name)?,
        })
    }

    /// A type-erased subscriber of the topic named `name` (the recorder, `m7 topics echo`).
    pub fn erased_subscriber(&self, name: &str) -> Result<Box<dyn ErasedSubscriber>, BusError> {
        struct Make<'a> {
            bus: &'a Bus,
            name: &'a str,
            out: Option<Result<Box<dyn ErasedSubscriber>, BusError>>,
        }
        impl TopicVisitor for Make<'_> {
            fn message<T: Message>(&mut self, topic: Topic<T>) {
                if self.out.is_none() && topic.name() == self.name {
                    self.out = Some(
                        self.bus
                            .subscriber(topic)
                            .map(|s| Box::new(s) as Box<dyn ErasedSubscriber>),
                    );
                }
            }
            fn image(&mut self, topic: ImageTopic) {
                if self.out.is_none() && topic.info.name == self.name {
                    self.out = Some(
                        self.bus
                            .image_subscriber(topic)
                            .map(|s| Box::new(s) as Box<dyn ErasedSubscriber>),
                    );
                }
            }
        }
        let mut m = Make {
            bus: self,
            name,
            out: None,
        };
        msgs::visit_topics(&mut m);
        m.out
            .unwrap_or_else(|| Err(BusError::UnknownTopic(name.to_string())))
    }
}

fn validate_instance(instance: &str) -> Result<(), BusError> {
    let ok = !instance.is_empty()
        && instance.len() <= 64
        && instance
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(BusError::InvalidInstance(instance.to_string()))
    }
}

/// `m7/<instance>/<topic>`.
pub fn service_name(instance: &str, topic: &str) -> String {
    format!("m7/{instance}/{topic}")
}

/// Publishes one message topic and wakes its subscribers.
#[derive(Debug)]
pub struct Publisher<T: Message> {
    topic: Topic<T>,
    service_name: String,
    publisher: iceoryx2::port::publisher::Publisher<Svc, T, ()>,
    notifier: Notifier<Svc>,
    seq: Cell<u32>,
}

impl<T: Message> Publisher<T> {
    /// The topic.
    pub fn topic(&self) -> Topic<T> {
        self.topic
    }

    /// Publishes `value` with the next sequence number (its `header.seq` is overwritten) and
    /// notifies waiting subscribers. Returns the number of subscribers that received it.
    pub fn publish(&self, value: &T) -> Result<usize, BusError> {
        let n = self.send(value)?;
        self.notify()?;
        Ok(n)
    }

    /// Publishes without the wake-up (for receivers that poll).
    pub fn send(&self, value: &T) -> Result<usize, BusError> {
        let sample = self.publisher.loan_uninit().map_err(|e| self.transfer(e))?;
        let mut v = *value;
        v.header_mut().seq = self.seq.get();
        self.seq.set(self.seq.get().wrapping_add(1));
        sample.write_payload(v).send().map_err(|e| self.transfer(e))
    }

    /// Loans a zeroed payload in shared memory to be filled in place (large messages, or a
    /// stamp taken just before sending); [`MessageLoan::send`] sends it.
    pub fn loan(&self) -> Result<MessageLoan<'_, T>, BusError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| self.transfer(e))?
            .write_payload(T::zeroed());
        Ok(MessageLoan {
            publisher: self,
            sample,
        })
    }

    /// Wakes every listener of this topic.
    pub fn notify(&self) -> Result<(), BusError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| self.transfer(e))
    }

    fn transfer<E: core::fmt::Debug>(&self, e: E) -> BusError {
        BusError::Transfer {
            op: "send",
            service: self.service_name.clone(),
            reason: err(e),
        }
    }
}

/// A loaned message in shared memory, not yet sent.
pub struct MessageLoan<'a, T: Message> {
    publisher: &'a Publisher<T>,
    sample: iceoryx2::sample_mut::SampleMut<Svc, T, ()>,
}

impl<T: Message> MessageLoan<'_, T> {
    /// The payload, to be written in place.
    pub fn payload_mut(&mut self) -> &mut T {
        self.sample.payload_mut()
    }
    /// Sends it (with the next sequence number) and wakes waiting subscribers.
    pub fn send(self) -> Result<usize, BusError> {
        let p = self.publisher;
        let n = self.send_without_notify()?;
        p.notify()?;
        Ok(n)
    }
    /// Sends it without the wake-up (for receivers that poll).
    pub fn send_without_notify(mut self) -> Result<usize, BusError> {
        let p = self.publisher;
        self.sample.payload_mut().header_mut().seq = p.seq.get();
        p.seq.set(p.seq.get().wrapping_add(1));
        self.sample.send().map_err(|e| p.transfer(e))
    }
}

/// Receives one message topic.
#[derive(Debug)]
pub struct Subscriber<T: Message> {
    topic: Topic<T>,
    service_name: String,
    subscriber: iceoryx2::port::subscriber::Subscriber<Svc, T, ()>,
    listener: Listener<Svc>,
}

impl<T: Message> Subscriber<T> {
    /// The topic.
    pub fn topic(&self) -> Topic<T> {
        self.topic
    }
    /// The oldest unread sample, zero-copy, or `None`.
    pub fn receive(&self) -> Result<Option<Sample<Svc, T, ()>>, BusError> {
        self.subscriber.receive().map_err(|e| BusError::Transfer {
            op: "receive",
            service: self.service_name.clone(),
            reason: err(e),
        })
    }
    /// The listener that wakes when a publisher notifies.
    pub fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }
}

/// Publishes camera frames: the pixels are written straight into a loaned shared-memory slice.
#[derive(Debug)]
pub struct ImagePublisher {
    topic: ImageTopic,
    service_name: String,
    publisher: iceoryx2::port::publisher::Publisher<Svc, [u8], FrameHeader>,
    notifier: Notifier<Svc>,
    seq: Cell<u32>,
}

impl ImagePublisher {
    /// The topic.
    pub fn topic(&self) -> ImageTopic {
        self.topic
    }

    /// Loans `header.stride × header.height` bytes of shared memory (zeroed) for a frame; write
    /// the pixels in place with [`ImageLoan::pixels_mut`] and [`ImageLoan::send`] it: no copy.
    /// `header.seq` and `camera_id` are set here.
    pub fn loan(&self, header: &FrameHeader) -> Result<ImageLoan<'_>, BusError> {
        let len = header.buffer_len();
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| self.transfer(e))?;
        let mut h = *header;
        h.header.seq = self.seq.get();
        h.camera_id = self.topic.camera_id;
        self.seq.set(self.seq.get().wrapping_add(1));
        *sample.user_header_mut() = h;
        for b in sample.payload_mut().iter_mut() {
            b.write(0);
        }
        // SAFETY: every byte of the payload was initialised just above.
        let sample = unsafe { sample.assume_init() };
        Ok(ImageLoan {
            publisher: self,
            sample,
        })
    }

    /// Loans a frame, lets `fill` write the pixels in place, sends it and wakes subscribers.
    pub fn publish_with(
        &self,
        header: &FrameHeader,
        fill: impl FnOnce(&mut [u8]),
    ) -> Result<usize, BusError> {
        let mut loan = self.loan(header)?;
        fill(loan.pixels_mut());
        loan.send()
    }

    /// Copies `pixels` (exactly `stride × height` bytes) into a loan and publishes it.
    pub fn publish(&self, header: &FrameHeader, pixels: &[u8]) -> Result<usize, BusError> {
        if pixels.len() != header.buffer_len() {
            return Err(BusError::ImageSize {
                topic: self.topic.info.name,
                expected: header.buffer_len(),
                got: pixels.len(),
            });
        }
        self.publish_with(header, |buf| buf.copy_from_slice(pixels))
    }

    fn transfer<E: core::fmt::Debug>(&self, e: E) -> BusError {
        BusError::Transfer {
            op: "send",
            service: self.service_name.clone(),
            reason: err(e),
        }
    }
}

/// A loaned camera frame in shared memory, not yet sent.
pub struct ImageLoan<'a> {
    publisher: &'a ImagePublisher,
    sample: iceoryx2::sample_mut::SampleMut<Svc, [u8], FrameHeader>,
}

impl ImageLoan<'_> {
    /// The frame's header as it will be sent (e.g. to stamp it just before [`Self::send`]).
    pub fn header_mut(&mut self) -> &mut FrameHeader {
        self.sample.user_header_mut()
    }
    /// The frame's pixels (`stride × height` bytes), to be written in place.
    pub fn pixels_mut(&mut self) -> &mut [u8] {
        self.sample.payload_mut()
    }
    /// Sends the frame and wakes waiting subscribers; returns the number of receivers.
    pub fn send(self) -> Result<usize, BusError> {
        let p = self.publisher;
        let n = self.send_without_notify()?;
        p.notifier.notify().map_err(|e| p.transfer(e))?;
        Ok(n)
    }
    /// Sends the frame without the wake-up (for receivers that poll).
    pub fn send_without_notify(self) -> Result<usize, BusError> {
        let p = self.publisher;
        self.sample.send().map_err(|e| p.transfer(e))
    }
}

/// Receives camera frames.
#[derive(Debug)]
pub struct ImageSubscriber {
    topic: ImageTopic,
    service_name: String,
    subscriber: iceoryx2::port::subscriber::Subscriber<Svc, [u8], FrameHeader>,
    listener: Listener<Svc>,
}

impl ImageSubscriber {
    /// The topic.
    pub fn topic(&self) -> ImageTopic {
        self.topic
    }
    /// The oldest unread frame, zero-copy (`user_header()` is the [`FrameHeader`]), or `None`.
    pub fn receive(&self) -> Result<Option<Sample<Svc, [u8], FrameHeader>>, BusError> {
        self.subscriber.receive().map_err(|e| BusError::Transfer {
            op: "receive",
            service: self.service_name.clone(),
            reason: err(e),
        })
    }
    /// The listener that wakes when a publisher notifies.
    pub fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }
}

/// What a stage was given: one received message or frame.
#[derive(Debug)]
pub struct Received {
    /// Which topic.
    pub topic: &'static TopicInfo,
    /// Index of the topic in [`msgs::TOPICS`] (the tie-break of the canonical order).
    pub topic_index: usize,
    /// `header.stamp_ns` of the payload `[ns]`.
    pub stamp_ns: u64,
    /// `header.seq` of the payload.
    pub seq: u32,
    data: ReceivedData,
}

enum ReceivedData {
    /// A message, copied out of shared memory (all messages are a few KiB at most).
    Message(Vec<u8>),
    /// A camera frame, still in shared memory (zero-copy).
    Image(Sample<Svc, [u8], FrameHeader>),
}

impl core::fmt::Debug for ReceivedData {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ReceivedData::Message(b) => write!(f, "Message({} B)", b.len()),
            ReceivedData::Image(s) => {
                write!(f, "Image({:?}, {} B)", s.user_header(), s.payload().len())
            }
        }
    }
}

impl Received {
    /// A received message from raw payload bytes (used by replay and tests).
    pub fn from_message_bytes(topic: &'static TopicInfo, bytes: Vec<u8>) -> Option<Received> {
        let topic_index = msgs::topics::find(topic.name).map(|_| topic_index(topic))?;
        let header: msgs::Header =
            bytemuck::pod_read_unaligned(bytes.get(..core::mem::size_of::<msgs::Header>())?);
        Some(Received {
            topic,
            topic_index,
            stamp_ns: header.stamp_ns,
            seq: header.seq,
            data: ReceivedData::Message(bytes),
        })
    }

    /// The payload decoded as `T` if this came from `topic`.
    pub fn get<T: Message>(&self, topic: Topic<T>) -> Option<T> {
        if self.topic.name != topic.name() {
            return None;
        }
        match &self.data {
            ReceivedData::Message(b) => T::from_bytes(b),
            ReceivedData::Image(_) => None,
        }
    }

    /// The frame header and pixels if this is a camera frame.
    pub fn image(&self) -> Option<(&FrameHeader, &[u8])> {
        match &self.data {
            ReceivedData::Image(s) => Some((s.user_header(), s.payload())),
            ReceivedData::Message(_) => None,
        }
    }

    /// The raw payload bytes (for a frame: the pixels).
    pub fn bytes(&self) -> &[u8] {
        match &self.data {
            ReceivedData::Message(b) => b,
            ReceivedData::Image(s) => s.payload(),
        }
    }

    /// The canonical order of a step's inputs: by stamp, then topic, then sequence number.
    pub fn order_key(&self) -> (u64, usize, u32) {
        (self.stamp_ns, self.topic_index, self.seq)
    }
}

/// The inputs of one step, in canonical order ([`Received::order_key`]).
#[derive(Debug, Default)]
pub struct Inbox {
    items: Vec<Received>,
}

impl Inbox {
    /// Adds an input.
    pub fn push(&mut self, r: Received) {
        self.items.push(r);
    }
    /// Sorts into the canonical order.
    pub fn sort(&mut self) {
        self.items.sort_by_key(|r| r.order_key());
    }
    /// Number of inputs.
    pub fn len(&self) -> usize {
        self.items.len()
    }
    /// No inputs.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
    /// The inputs in order.
    pub fn iter(&self) -> core::slice::Iter<'_, Received> {
        self.items.iter()
    }
    /// Every input of `topic`, decoded, in order.
    pub fn messages<T: Message>(&self, topic: Topic<T>) -> impl Iterator<Item = T> + '_ {
        self.items.iter().filter_map(move |r| r.get(topic))
    }
    /// Drops every input (releasing held frames).
    pub fn clear(&mut self) {
        self.items.clear();
    }
}

impl<'a> IntoIterator for &'a Inbox {
    type Item = &'a Received;
    type IntoIter = core::slice::Iter<'a, Received>;
    fn into_iter(self) -> Self::IntoIter {
        self.items.iter()
    }
}

/// A subscriber of any topic.
pub trait ErasedSubscriber {
    /// The topic.
    fn info(&self) -> &'static TopicInfo;
    /// The oldest unread input, or `None`.
    fn receive_erased(&self) -> Result<Option<Received>, BusError>;
    /// The listener to wait on.
    fn wake_listener(&self) -> &Listener<Svc>;
}

pub(crate) fn topic_index(info: &TopicInfo) -> usize {
    msgs::TOPICS
        .iter()
        .position(|t| t.name == info.name)
        .unwrap_or(usize::MAX)
}

impl<T: Message> ErasedSubscriber for Subscriber<T> {
    fn info(&self) -> &'static TopicInfo {
        self.topic.info
    }
    fn receive_erased(&self) -> Result<Option<Received>, BusError> {
        Ok(self.receive()?.map(|s| {
            let v: &T = s.payload();
            Received {
                topic: self.topic.info,
                topic_index: topic_index(self.topic.info),
                stamp_ns: v.header().stamp_ns,
                seq: v.header().seq,
                data: ReceivedData::Message(v.as_bytes().to_vec()),
            }
        }))
    }
    fn wake_listener(&self) -> &Listener<Svc> {
        &self.listener
    }
}

impl ErasedSubscriber for ImageSubscriber {
    fn info(&self) -> &'static TopicInfo {
        self.topic.info
    }
    fn receive_erased(&self) -> Result<Option<Received>, BusError> {
        Ok(self.receive()?.map(|s| {
            let h = *s.user_header();
            Received {
                topic: self.topic.info,
                topic_index: topic_index(self.topic.info),
                stamp_ns: h.header.stamp_ns,
                seq: h.header.seq,
                data: ReceivedData::Image(s),
            }
        }))
    }
    fn wake_listener(&self) -> &Listener<Svc> {
        &self.listener
    }
}

/// One topic of a running instance, as found by [`list_topics`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicListEntry {
    /// Topic name (`imu`).
    pub topic: String,
    /// Known payload type, if the topic is in [`msgs::TOPICS`].
    pub type_name: Option<&'static str>,
    /// Message or image, if known.
    pub kind: Option<TopicKind>,
}

fn for_each_pubsub_service(mut f: impl FnMut(&str)) -> Result<(), BusError> {
    <Svc as iceoryx2::service::Service>::list(Config::global_config(), |s| {
        if matches!(
            s.static_details.messaging_pattern(),
            iceoryx2::service::static_config::messaging_pattern::MessagingPattern::PublishSubscribe(
                _
            )
        ) {
            f(s.static_details.name().as_str());
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::Service {
        service: "m7/*".into(),
        reason: err(e),
    })
}

/// The publish-subscribe topics that exist for `instance` (from any process), sorted by name.
pub fn list_topics(instance: &str) -> Result<Vec<TopicListEntry>, BusError> {
    validate_instance(instance)?;
    let prefix = format!("m7/{instance}/");
    let mut found = BTreeMap::new();
    for_each_pubsub_service(|name| {
        if let Some(topic) = name.strip_prefix(&prefix) {
            let known = msgs::topics::find(topic);
            found.insert(
                topic.to_string(),
                TopicListEntry {
                    topic: topic.to_string(),
                    type_name: known.map(|t| t.type_name),
                    kind: known.map(|t| t.kind),
                },
            );
        }
    })?;
    Ok(found.into_values().collect())
}

/// The instance ids that currently have services.
pub fn list_instances() -> Result<Vec<String>, BusError> {
    let mut found = std::collections::BTreeSet::new();
    for_each_pubsub_service(|name| {
        if let Some(rest) = name.strip_prefix("m7/")
            && let Some((inst, _)) = rest.split_once('/')
        {
            found.insert(inst.to_string());
        }
    })?;
    Ok(found.into_iter().collect())
}
