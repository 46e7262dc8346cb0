//! Stages and the graph that runs them, one thread each.

use crate::Clock;
use crate::lockstep::Tally;
use crate::ports::{Bus, BusError, ErasedSubscriber, ImagePublisher, Inbox, Publisher};
use iceoryx2::prelude::*;
use msgs::{FrameHeader, ImageTopic, Message, Topic, TopicInfo, TopicVisitor};
use serde_json::Value;
use std::any::Any;
use std::cell::Cell;
use std::collections::BTreeMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

/// How the graph schedules its stages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Bulk-synchronous rounds after every source tick: deterministic ([`crate::lockstep`]).
    Lockstep,
    /// Free running: each stage wakes on its inputs' notifications (iceoryx2 `WaitSet`).
    Realtime,
}

/// Errors of a stage.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// A bus operation failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The stage published on a topic it did not declare as an output.
    #[error("stage `{stage}` published on `{topic}`, which is not among its declared outputs")]
    UndeclaredOutput {
        /// Stage name.
        stage: String,
        /// Topic name.
        topic: &'static str,
    },
    /// The stage's own failure.
    #[error("{0}")]
    Failed(String),
    /// A stage (or the source) failed; names which.
    #[error("stage `{stage}` failed: {message}")]
    InStage {
        /// Stage name.
        stage: String,
        /// What went wrong.
        message: String,
    },
    /// A stage thread panicked.
    #[error("stage `{0}` panicked")]
    Panicked(String),
}

/// A pure step of the stack: inputs in, outputs out. The runtime owns threads, ports and timing;
/// the stage only sees an [`Inbox`] (in canonical order) and an [`Outbox`].
pub trait Stage: Send + 'static {
    /// Name (thread name, node name, log field).
    fn name(&self) -> String;
    /// Topics this stage reads; a new message on any of them wakes it.
    fn inputs(&self) -> Vec<&'static TopicInfo>;
    /// Topics this stage may publish.
    fn outputs(&self) -> Vec<&'static TopicInfo>;
    /// Handles the inputs that arrived since the last step (empty when only its timer fired).
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError>;
    /// The stage's timer: when it next wants to step without new inputs, on the run's clock
    /// `[ns]`; `None`: only inputs wake it. Asked once at start and after every step. In
    /// lockstep a due timer steps the stage in the first round after the source's tick.
    fn deadline_ns(&self) -> Option<u64> {
        None
    }
    /// Called once when the graph shuts down (flush files, publish final state).
    fn finish(&mut self, _out: &mut Outbox) -> Result<(), StageError> {
        Ok(())
    }
    /// What the stage did, for the run's summary and its log (a JSON object; `Null`: nothing
    /// beyond the step counts). Asked after [`Stage::finish`].
    fn report(&self) -> Value {
        Value::Null
    }
    /// A sink (the recorder) finishes after every other stage, and is handed the run's summary
    /// ([`Stage::on_summary`]) just before its own [`Stage::finish`].
    fn is_sink(&self) -> bool {
        false
    }
    /// The run's summary: every other stage's report and the source's outcome (sinks only).
    fn on_summary(&mut self, _summary: &Value) -> Result<(), StageError> {
        Ok(())
    }
}

/// What a stage did over the run.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StageReport {
    /// Stage name.
    pub name: String,
    /// Steps run.
    pub steps: u64,
    /// Inputs received.
    pub received: u64,
    /// Messages published.
    pub published: u64,
    /// Messages that were published on an input but overwritten in this stage's full queue
    /// before it took them, per topic (realtime stages and the source; from the gaps in each
    /// publisher's `seq`). A recorder's count here is what its log lacks.
    pub missed: BTreeMap<&'static str, u64>,
    /// The stage's own report ([`Stage::report`]).
    pub detail: Value,
}

impl StageReport {
    /// The report as JSON (`name`, `steps`, `received`, `published`, `missed` (per topic, the
    /// topics that missed any), and `detail` when set).
    pub fn to_json(&self) -> Value {
        let mut v = serde_json::json!({
            "name": self.name,
            "steps": self.steps,
            "received": self.received,
            "published": self.published,
            "missed": self.missed,
        });
        if !self.detail.is_null() {
            v["detail"] = self.detail.clone();
        }
        v
    }
}

/// The publishing side of a stage (or the source): only declared outputs.
pub struct Outbox {
    owner: String,
    messages: BTreeMap<&'static str, Box<dyn Any>>,
    images: BTreeMap<&'static str, ImagePublisher>,
    clock: Arc<dyn Clock>,
    published: u64,
    /// Lockstep bookkeeping: every publication is counted and marks its readers.
    tap: Option<Arc<Tally>>,
}

impl std::fmt::Debug for Outbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Outbox")
            .field("owner", &self.owner)
            .field("messages", &self.messages.keys().collect::<Vec<_>>())
            .field("images", &self.images.keys().collect::<Vec<_>>())
            .field("published", &self.published)
            .finish()
    }
}

impl Outbox {
    /// Creates publishers for `outputs` on `bus`.
    pub fn new(
        bus: &Bus,
        owner: &str,
        outputs: &[&'static TopicInfo],
        clock: Arc<dyn Clock>,
    ) -> Result<Outbox, BusError> {
        struct Make<'a> {
            bus: &'a Bus,
            outputs: &'a [&'static TopicInfo],
            messages: BTreeMap<&'static str, Box<dyn Any>>,
            images: BTreeMap<&'static str, ImagePublisher>,
            error: Option<BusError>,
        }
        impl TopicVisitor for Make<'_> {
            fn message<T: Message>(&mut self, topic: Topic<T>) {
                if self.error.is_none() && self.outputs.iter().any(|o| o.name == topic.name()) {
                    match self.bus.publisher(topic) {
                        Ok(p) => {
                            self.messages.insert(topic.name(), Box::new(p));
                        }
                        Err(e) => self.error = Some(e),
                    }
                }
            }
            fn image(&mut self, topic: ImageTopic) {
                if self.error.is_none() && self.outputs.iter().any(|o| o.name == topic.info.name) {
                    match self.bus.image_publisher(topic, 752 * 480 * 3) {
                        Ok(p) => {
                            self.images.insert(topic.info.name, p);
                        }
                        Err(e) => self.error = Some(e),
                    }
                }
            }
        }
        for o in outputs {
            if msgs::topics::find(o.name).is_none() {
                return Err(BusError::UnknownTopic(o.name.to_string()));
            }
        }
        let mut m = Make {
            bus,
            outputs,
            messages: BTreeMap::new(),
            images: BTreeMap::new(),
            error: None,
        };
        msgs::visit_topics(&mut m);
        if let Some(e) = m.error {
            return Err(e);
        }
        Ok(Outbox {
            owner: owner.to_string(),
            messages: m.messages,
            images: m.images,
            clock,
            published: 0,
            tap: None,
        })
    }

    /// Publishes `value` on `topic` (its `seq` is set by the publisher).
    pub fn publish<T: Message>(&mut self, topic: Topic<T>, value: &T) -> Result<(), StageError> {
        let p = self
            .messages
            .get(topic.name())
            .and_then(|p| p.downcast_ref::<Publisher<T>>())
            .ok_or_else(|| StageError::UndeclaredOutput {
                stage: self.owner.clone(),
                topic: topic.name(),
            })?;
        p.publish(value)?;
        self.count(topic.info);
        Ok(())
    }

    /// Publishes a camera frame, letting `fill` write the pixels into shared memory in place.
    pub fn publish_image(
        &mut self,
        topic: ImageTopic,
        header: &FrameHeader,
        fill: impl FnOnce(&mut [u8]),
    ) -> Result<(), StageError> {
        let p = self
            .images
            .get(topic.info.name)
            .ok_or_else(|| StageError::UndeclaredOutput {
                stage: self.owner.clone(),
                topic: topic.info.name,
            })?;
        p.publish_with(header, fill)?;
        self.count(topic.info);
        Ok(())
    }

    /// Publishes raw payload bytes recorded earlier on a message topic (replay). The bytes must
    /// be exactly one payload of the topic's type.
    pub fn publish_bytes(
        &mut self,
        topic: &'static TopicInfo,
        bytes: &[u8],
    ) -> Result<(), StageError> {
        struct Pub<'a> {
            outbox: &'a mut Outbox,
            name: &'static str,
            bytes: &'a [u8],
            result: Option<Result<(), StageError>>,
        }
        impl TopicVisitor for Pub<'_> {
            fn message<T: Message>(&mut self, topic: Topic<T>) {
                if topic.name() == self.name {
                    self.result = Some(match T::from_bytes(self.bytes) {
                        Some(v) => self.outbox.publish(topic, &v),
                        None => Err(StageError::Failed(format!(
                            "payload of `{}` has {} bytes, `{}` has {}",
                            self.name,
                            self.bytes.len(),
                            T::TYPE_NAME,
                            core::mem::size_of::<T>()
                        ))),
                    });
                }
            }
            fn image(&mut self, _: ImageTopic) {}
        }
        let mut p = Pub {
            outbox: self,
            name: topic.name,
            bytes,
            result: None,
        };
        msgs::visit_topics(&mut p);
        p.result.unwrap_or_else(|| {
            Err(StageError::Failed(format!(
                "`{}` is not a message topic",
                topic.name
            )))
        })
    }

    fn count(&mut self, topic: &'static TopicInfo) {
        self.published += 1;
        if let Some(tap) = &self.tap {
            tap.published(crate::ports::topic_index(topic));
        }
    }

    /// The run's time now `[ns]` (simulated time in simulation).
    pub fn now_ns(&self) -> u64 {
        self.clock.now_ns()
    }

    /// Messages published so far.
    pub fn published(&self) -> u64 {
        self.published
    }
}

/// Subscribers of a stage's inputs, drained into an [`Inbox`].
struct Inputs {
    subs: Vec<Box<dyn ErasedSubscriber>>,
    /// [`msgs::TOPICS`] index of each input.
    index: Vec<usize>,
    /// Messages received so far on each input (lockstep bookkeeping).
    consumed: Vec<u64>,
    /// The `seq` of the last message taken from each input (cells: a realtime stage's wait set
    /// holds the inputs borrowed while it drains them).
    last_seq: Vec<Cell<Option<u32>>>,
    /// Messages each input missed: gaps in its publisher's `seq` (realtime bookkeeping).
    missed: Vec<Cell<u64>>,
    owner: String,
}

impl Inputs {
    fn new(bus: &Bus, owner: &str, inputs: &[&'static TopicInfo]) -> Result<Inputs, BusError> {
        let subs: Vec<_> = inputs
            .iter()
            .map(|t| bus.erased_subscriber(t.name))
            .collect::<Result<_, _>>()?;
        let index = inputs
            .iter()
            .map(|t| crate::ports::topic_index(t))
            .collect();
        Ok(Inputs {
            consumed: vec![0; subs.len()],
            last_seq: vec![Cell::new(None); subs.len()],
            missed: vec![Cell::new(0); subs.len()],
            subs,
            index,
            owner: owner.to_string(),
        })
    }

    /// Everything waiting (realtime stages and the source; no lockstep bookkeeping). A gap in
    /// an input's `seq` is what its full queue overwrote: counted, and said once per input.
    fn drain(&self, inbox: &mut Inbox) -> Result<usize, BusError> {
        let mut n = 0;
        for (i, s) in self.subs.iter().enumerate() {
            while let Some(r) = s.receive_erased()? {
                let gap = seq_gap(self.last_seq[i].replace(Some(r.seq)), r.seq);
                if gap > 0 {
                    if self.missed[i].get() == 0 {
                        tracing::warn!(
                            stage = %self.owner,
                            topic = s.info().name,
                            missed = gap,
                            "messages overwritten in a full input queue before this stage took them (counted in its report's `missed`)"
                        );
                    }
                    self.missed[i].set(self.missed[i].get() + gap);
                }
                inbox.push(r);
                n += 1;
            }
        }
        Ok(n)
    }

    /// The inputs that missed messages, with how many.
    fn missed(&self) -> BTreeMap<&'static str, u64> {
        self.subs
            .iter()
            .zip(&self.missed)
            .filter(|(_, m)| m.get() > 0)
            .map(|(s, m)| (s.info().name, m.get()))
            .collect()
    }

    /// Whether any input has messages published before `snapshot` that are not consumed yet.
    fn pending(&self, snapshot: &[u64]) -> bool {
        self.index
            .iter()
            .zip(&self.consumed)
            .any(|(&t, &c)| snapshot.get(t).copied().unwrap_or(0) > c)
    }

    /// Up to `snapshot[topic]` messages in total per input (one lockstep round).
    fn drain_until(&mut self, inbox: &mut Inbox, snapshot: &[u64]) -> Result<usize, BusError> {
        let mut n = 0;
        for (i, s) in self.subs.iter().enumerate() {
            let limit = snapshot.get(self.index[i]).copied().unwrap_or(0);
            while self.consumed[i] < limit {
                match s.receive_erased()? {
                    Some(r) => {
                        inbox.push(r);
                        self.consumed[i] += 1;
                        n += 1;
                    }
                    None => {
                        // Counted but never delivered: the subscriber's queue overflowed (more
                        // than its depth in one round). Resynchronise and say so.
                        tracing::error!(
                            stage = %self.owner,
                            topic = s.info().name,
                            lost = limit - self.consumed[i],
                            "lockstep: messages lost to a full subscriber queue; this run is no longer reproducible"
                        );
                        self.consumed[i] = limit;
                    }
                }
            }
        }
        Ok(n)
    }

    fn clear_notifications(&self) {
        for s in &self.subs {
            let _ = s.wake_listener().try_wait(|_| {});
        }
    }
}

/// The graph's own publishing and receiving context on the calling thread: the simulator in
/// `m7 sim`, the log reader in `m7 replay`, a test driver.
pub struct Source {
    outbox: Outbox,
    inputs: Inputs,
    // Dropped last: ports need their node.
    _bus: Bus,
}

impl std::fmt::Debug for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Source")
            .field("outbox", &self.outbox)
            .finish()
    }
}

impl Source {
    /// Where to publish.
    pub fn outbox(&mut self) -> &mut Outbox {
        &mut self.outbox
    }
    /// Moves the source's pending inputs into `inbox` (sorted); call after [`Graph::settle`].
    pub fn receive(&mut self, inbox: &mut Inbox) -> Result<usize, StageError> {
        let n = self.inputs.drain(inbox)?;
        inbox.sort();
        Ok(n)
    }
}

/// A lockstep stage with its ports, stepped on the graph's thread.
struct Member {
    stage: Box<dyn Stage>,
    inputs: Inputs,
    outbox: Outbox,
    deadline: Option<u64>,
    report: StageReport,
    // Dropped last: ports need their node.
    _bus: Bus,
}

impl Member {
    /// Drains up to `snapshot` and steps when there is something to do; `timer`: its timer is due.
    fn run_round(
        &mut self,
        inbox: &mut Inbox,
        snapshot: &[u64],
        timer: bool,
    ) -> Result<bool, StageError> {
        let n = self
            .inputs
            .drain_until(inbox, snapshot)
            .map_err(|e| in_stage(&self.report.name, e.into()))?;
        self.report.received += n as u64;
        if inbox.is_empty() && !timer {
            return Ok(false);
        }
        inbox.sort();
        self.report.steps += 1;
        let (stage, outbox) = (&mut self.stage, &mut self.outbox);
        let r = catch_unwind(AssertUnwindSafe(|| stage.step(inbox, outbox)));
        inbox.clear();
        match r {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(in_stage(&self.report.name, e)),
            Err(_) => return Err(StageError::Panicked(self.report.name.clone())),
        }
        self.deadline = self.stage.deadline_ns();
        Ok(true)
    }

    fn finish(&mut self) -> Result<(), StageError> {
        let (stage, outbox) = (&mut self.stage, &mut self.outbox);
        let r = catch_unwind(AssertUnwindSafe(|| stage.finish(outbox)));
        self.report.published = self.outbox.published();
        self.report.detail = self.stage.report();
        match r {
            Ok(r) => r.map_err(|e| in_stage(&self.report.name, e)),
            Err(_) => Err(StageError::Panicked(self.report.name.clone())),
        }
    }
}

/// Messages missed between a publisher's `seq` `last` and the next one taken, `seq`: none for
/// the first, and none when `seq` went back (a publisher that started again).
fn seq_gap(last: Option<u32>, seq: u32) -> u64 {
    match last {
        Some(l) => {
            let d = seq.wrapping_sub(l);
            if d == 0 || d > u32::MAX / 2 {
                0
            } else {
                u64::from(d - 1)
            }
        }
        None => 0,
    }
}

fn in_stage(stage: &str, e: StageError) -> StageError {
    match e {
        e @ (StageError::InStage { .. } | StageError::Panicked(_)) => e,
        e => StageError::InStage {
            stage: stage.to_string(),
            message: e.to_string(),
        },
    }
}

/// What a realtime stage thread returns.
type WorkerResult = Result<StageReport, StageError>;

struct Worker {
    name: String,
    sink: bool,
    /// Hands a sink the run's summary before it finishes.
    summary: Option<mpsc::Sender<Value>>,
    handle: JoinHandle<WorkerResult>,
}

/// Runs stages: in lockstep on the calling thread, in realtime on a thread each.
pub struct Graph {
    instance: String,
    mode: Mode,
    clock: Arc<dyn Clock>,
    tally: Arc<Tally>,
    /// Lockstep stages, in the order they were added (the order they step in a round).
    members: Vec<Member>,
    snapshot: Vec<u64>,
    inbox: Inbox,
    /// Realtime stage threads.
    workers: Vec<Worker>,
    stop: Arc<AtomicBool>,
    /// Topic → the member that publishes it (one publisher per topic in a graph).
    writers: BTreeMap<&'static str, String>,
    stop_notifier: Publisher<msgs::Clock>,
    _bus: Bus,
}

impl std::fmt::Debug for Graph {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Graph")
            .field("instance", &self.instance)
            .field("mode", &self.mode)
            .field("stages", &self.stage_names())
            .finish()
    }
}

/// The internal topic that wakes realtime stages for shutdown (never logged).
static STOP_TOPIC: TopicInfo = TopicInfo {
    name: "_graph/stop",
    type_name: "m7_msgs/Clock",
    kind: msgs::TopicKind::Message,
    rate: "once",
    producer: "graph",
    consumers: "stages",
    in_default_log: false,
    replay_input: false,
};

impl Graph {
    /// A graph on bus instance `instance`, stamping with `clock`.
    pub fn new(instance: &str, mode: Mode, clock: Arc<dyn Clock>) -> Result<Graph, BusError> {
        let bus = Bus::new(instance, "graph")?;
        let stop_notifier = bus.publisher(msgs::Topic::<msgs::Clock>::internal(&STOP_TOPIC))?;
        Ok(Graph {
            instance: instance.to_string(),
            mode,
            clock,
            tally: Arc::new(Tally::default()),
            members: Vec::new(),
            snapshot: Vec::new(),
            inbox: Inbox::default(),
            workers: Vec::new(),
            stop: Arc::new(AtomicBool::new(false)),
            writers: BTreeMap::new(),
            stop_notifier,
            _bus: bus,
        })
    }

    /// The scheduling mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The bus instance id.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// The graph's clock.
    pub fn clock(&self) -> Arc<dyn Clock> {
        self.clock.clone()
    }

    /// The stages' names, in the order they were added.
    pub fn stage_names(&self) -> Vec<String> {
        self.members
            .iter()
            .map(|m| m.report.name.clone())
            .chain(self.workers.iter().map(|w| w.name.clone()))
            .collect()
    }

    /// The topics some stage or source of this graph publishes.
    pub fn published_topics(&self) -> Vec<&'static str> {
        self.writers.keys().copied().collect()
    }

    fn claim_outputs(
        &mut self,
        member: &str,
        outputs: &[&'static TopicInfo],
    ) -> Result<(), StageError> {
        for o in outputs {
            if let Some(other) = self.writers.get(o.name) {
                return Err(StageError::InStage {
                    stage: member.to_string(),
                    message: format!(
                        "topic `{}` already has a publisher in this graph (`{other}`); a topic has one writer",
                        o.name
                    ),
                });
            }
        }
        for o in outputs {
            self.writers.insert(o.name, member.to_string());
        }
        Ok(())
    }

    fn tap(&self) -> Option<Arc<Tally>> {
        (self.mode == Mode::Lockstep).then(|| self.tally.clone())
    }

    /// A publishing context on the calling thread for `outputs`, receiving `inputs`.
    pub fn source(
        &mut self,
        name: &str,
        outputs: &[&'static TopicInfo],
        inputs: &[&'static TopicInfo],
    ) -> Result<Source, StageError> {
        self.claim_outputs(name, outputs)?;
        let bus = Bus::new(&self.instance, &sanitize(name))?;
        let mut outbox = Outbox::new(&bus, name, outputs, self.clock.clone())?;
        outbox.tap = self.tap();
        let inputs = Inputs::new(&bus, name, inputs)?;
        Ok(Source {
            outbox,
            inputs,
            _bus: bus,
        })
    }

    /// Adds `stage`: in lockstep it steps on the graph's thread in [`Graph::settle`]; in
    /// realtime it starts on its own thread. Returns once its ports exist (so nothing published
    /// afterwards is missed) or with the error that kept it from starting.
    pub fn spawn(&mut self, stage: Box<dyn Stage>) -> Result<(), StageError> {
        let name = stage.name();
        self.claim_outputs(&name, &stage.outputs())?;
        if self.mode == Mode::Lockstep {
            let fail = |e: BusError| StageError::InStage {
                stage: name.clone(),
                message: e.to_string(),
            };
            let bus = Bus::new(&self.instance, &sanitize(&name)).map_err(fail)?;
            let mut outbox =
                Outbox::new(&bus, &name, &stage.outputs(), self.clock.clone()).map_err(fail)?;
            outbox.tap = self.tap();
            let mut inputs = Inputs::new(&bus, &name, &stage.inputs()).map_err(fail)?;
            // Everything published before the stage joined is not its to read.
            inputs.consumed = inputs.index.iter().map(|&t| self.tally.count(t)).collect();
            let deadline = stage.deadline_ns();
            self.members.push(Member {
                stage,
                inputs,
                outbox,
                deadline,
                report: StageReport {
                    name,
                    ..Default::default()
                },
                _bus: bus,
            });
            return Ok(());
        }
        let instance = self.instance.clone();
        let clock = self.clock.clone();
        let stop = self.stop.clone();
        let sink = stage.is_sink();
        let (summary_tx, summary_rx) = if sink {
            let (tx, rx) = mpsc::channel();
            (Some(tx), Some(rx))
        } else {
            (None, None)
        };
        let (ready_tx, ready_rx) = mpsc::channel::<Result<(), BusError>>();
        let handle = std::thread::Builder::new()
            .name(name.clone())
            .spawn(move || run_worker(stage, &instance, clock, &stop, ready_tx, summary_rx))
            .map_err(|e| {
                StageError::Failed(format!("cannot start thread for stage `{name}`: {e}"))
            })?;
        match ready_rx.recv() {
            Ok(Ok(())) => {
                self.workers.push(Worker {
                    name,
                    sink,
                    summary: summary_tx,
                    handle,
                });
                Ok(())
            }
            Ok(Err(e)) => {
                let _ = handle.join();
                Err(StageError::InStage {
                    stage: name,
                    message: e.to_string(),
                })
            }
            Err(_) => {
                let _ = handle.join();
                Err(StageError::Panicked(name))
            }
        }
    }

    /// Lockstep: runs rounds on this thread until every published message has been consumed
    /// and every stage whose timer was due has stepped ([`crate::lockstep`]); returns the
    /// number of rounds. Realtime: returns at once.
    pub fn settle(&mut self) -> Result<usize, StageError> {
        if self.mode == Mode::Realtime {
            return Ok(0);
        }
        let now = self.clock.now_ns();
        let mut rounds = 0;
        loop {
            self.tally.snapshot(&mut self.snapshot);
            let mut stepped = false;
            for m in &mut self.members {
                let timer = rounds == 0 && m.deadline.is_some_and(|d| d <= now);
                if !timer && !m.inputs.pending(&self.snapshot) {
                    continue;
                }
                stepped |= m.run_round(&mut self.inbox, &self.snapshot, timer)?;
            }
            if !stepped {
                return Ok(rounds);
            }
            rounds += 1;
        }
    }

    /// Whether a stage has stopped (after an error; realtime threads only).
    pub fn any_stage_exited(&self) -> bool {
        self.workers.iter().any(|w| w.handle.is_finished())
    }

    /// The first realtime stage that has exited with an error, as that error (the thread is
    /// joined); `None` while every stage runs.
    pub fn failed_stage(&mut self) -> Option<StageError> {
        let i = self.workers.iter().position(|w| w.handle.is_finished())?;
        let w = self.workers.remove(i);
        Some(match w.handle.join() {
            Ok(Ok(_)) => StageError::InStage {
                stage: w.name,
                message: "stopped".into(),
            },
            Ok(Err(e)) => e,
            Err(_) => StageError::Panicked(w.name),
        })
    }

    /// Stops every stage (each runs [`Stage::finish`]), joins the threads and returns their
    /// reports, or the first error.
    pub fn shutdown(self) -> Result<Vec<StageReport>, StageError> {
        self.shutdown_with(|_| Value::Null)
    }

    /// As [`Graph::shutdown`]; `summary` turns the reports of every stage but the sinks into the
    /// run's summary, which the sinks (the recorder) receive before they finish.
    pub fn shutdown_with(
        mut self,
        summary: impl FnOnce(&[StageReport]) -> Value,
    ) -> Result<Vec<StageReport>, StageError> {
        let mut first_error = None;
        let mut reports = Vec::new();
        match self.mode {
            Mode::Lockstep => {
                if let Err(e) = self.settle() {
                    first_error = Some(e);
                }
                let mut members = std::mem::take(&mut self.members);
                let (sinks, others): (Vec<_>, Vec<_>) =
                    members.iter_mut().partition(|m| m.stage.is_sink());
                for m in others {
                    if let Err(e) = m.finish() {
                        first_error.get_or_insert(e);
                    }
                    reports.push(m.report.clone());
                }
                let s = summary(&reports);
                for m in sinks {
                    if let Err(e) = m.stage.on_summary(&s) {
                        first_error.get_or_insert(in_stage(&m.report.name, e));
                    }
                    if let Err(e) = m.finish() {
                        first_error.get_or_insert(e);
                    }
                    reports.push(m.report.clone());
                }
            }
            Mode::Realtime => {
                self.stop.store(true, Ordering::SeqCst);
                let _ = self.stop_notifier.notify();
                let workers = std::mem::take(&mut self.workers);
                let (sinks, others): (Vec<_>, Vec<_>) = workers.into_iter().partition(|w| w.sink);
                for w in others {
                    join_into(w, &mut reports, &mut first_error);
                }
                let s = summary(&reports);
                for w in sinks {
                    if let Some(tx) = &w.summary {
                        let _ = tx.send(s.clone());
                    }
                    join_into(w, &mut reports, &mut first_error);
                }
            }
        }
        match first_error {
            Some(e) => Err(e),
            None => Ok(reports),
        }
    }
}

fn join_into(w: Worker, reports: &mut Vec<StageReport>, first_error: &mut Option<StageError>) {
    match w.handle.join() {
        Ok(Ok(r)) => reports.push(r),
        Ok(Err(e)) => {
            first_error.get_or_insert(e);
        }
        Err(_) => {
            first_error.get_or_insert(StageError::Panicked(w.name));
        }
    }
}

fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// A realtime stage's thread: sleeps in a `WaitSet` until an input notifies, its timer falls
/// due or the graph stops.
fn run_worker(
    mut stage: Box<dyn Stage>,
    instance: &str,
    clock: Arc<dyn Clock>,
    stop: &AtomicBool,
    ready: mpsc::Sender<Result<(), BusError>>,
    summary: Option<mpsc::Receiver<Value>>,
) -> WorkerResult {
    let name = stage.name();
    let setup = (|| {
        let bus = Bus::new(instance, &sanitize(&name))?;
        let outbox = Outbox::new(&bus, &name, &stage.outputs(), clock.clone())?;
        let inputs = Inputs::new(&bus, &name, &stage.inputs())?;
        let stop_sub = bus.subscriber(msgs::Topic::<msgs::Clock>::internal(&STOP_TOPIC))?;
        Ok::<_, BusError>((bus, outbox, inputs, stop_sub))
    })();
    let (_bus, mut outbox, inputs, stop_sub) = match setup {
        Ok(v) => v,
        Err(e) => {
            let _ = ready.send(Err(e));
            return Err(StageError::Failed("setup failed".into()));
        }
    };
    let mut report = StageReport {
        name: name.clone(),
        ..Default::default()
    };
    let mut inbox = Inbox::default();
    let _ = ready.send(Ok(()));
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| StageError::Failed(format!("stage `{name}`: cannot create WaitSet: {e:?}")))?;
    let mut guards = Vec::new();
    for s in inputs.subs.iter() {
        guards.push(
            waitset
                .attach_notification(s.wake_listener())
                .map_err(|e| {
                    StageError::Failed(format!("stage `{name}`: WaitSet attach: {e:?}"))
                })?,
        );
    }
    guards.push(
        waitset
            .attach_notification(stop_sub.listener())
            .map_err(|e| StageError::Failed(format!("stage `{name}`: WaitSet attach: {e:?}")))?,
    );
    let mut deadline = stage.deadline_ns();
    let result = loop {
        // The 500 ms cap only guards against a notification lost to a full listener queue.
        let mut timeout = Duration::from_millis(500);
        if let Some(d) = deadline {
            timeout = timeout.min(Duration::from_nanos(d.saturating_sub(clock.now_ns())));
        }
        if !timeout.is_zero()
            && let Err(e) = waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
        {
            break Err(StageError::Failed(format!(
                "stage `{name}`: WaitSet: {e:?}"
            )));
        }
        inputs.clear_notifications();
        let _ = stop_sub.listener().try_wait(|_| {});
        match inputs.drain(&mut inbox) {
            Ok(n) => report.received += n as u64,
            Err(e) => break Err(e.into()),
        }
        let timer = deadline.is_some_and(|d| d <= clock.now_ns());
        if !inbox.is_empty() || timer {
            inbox.sort();
            report.steps += 1;
            let r = catch_unwind(AssertUnwindSafe(|| stage.step(&inbox, &mut outbox)));
            inbox.clear();
            match r {
                Ok(Ok(())) => {}
                Ok(Err(e)) => {
                    tracing::error!(stage = %name, error = %e, "stage failed; stopping it");
                    break Err(in_stage(&name, e));
                }
                Err(_) => {
                    tracing::error!(stage = %name, "stage panicked; stopping it");
                    break Err(StageError::Panicked(name.clone()));
                }
            }
            deadline = stage.deadline_ns();
        }
        if stop.load(Ordering::SeqCst) {
            break Ok(());
        }
    };
    drop(guards);
    if let Some(rx) = summary
        && result.is_ok()
        && let Ok(s) = rx.recv()
    {
        // Every other stage has finished now: what they published since this sink's last
        // step (their last messages and whatever `finish` published) is taken before its own
        // finish, so the log loses nothing.
        inputs.drain(&mut inbox).map_err(StageError::from)?;
        if !inbox.is_empty() {
            inbox.sort();
            stage
                .step(&inbox, &mut outbox)
                .map_err(|e| in_stage(&name, e))?;
            inbox.clear();
        }
        stage.on_summary(&s).map_err(|e| in_stage(&name, e))?;
    }
    let finish = stage.finish(&mut outbox);
    report.published = outbox.published();
    report.missed = inputs.missed();
    report.detail = stage.report();
    result?;
    finish.map_err(|e| in_stage(&name, e))?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::seq_gap;

    #[test]
    fn seq_gaps_count_what_was_skipped_across_the_wrap_and_not_a_restart() {
        assert_eq!(seq_gap(None, 7), 0);
        assert_eq!(seq_gap(Some(6), 7), 0);
        assert_eq!(seq_gap(Some(6), 10), 3);
        assert_eq!(seq_gap(Some(u32::MAX), 0), 0);
        assert_eq!(seq_gap(Some(u32::MAX - 1), 1), 2);
        // A publisher that started again.
        assert_eq!(seq_gap(Some(500), 0), 0);
        assert_eq!(seq_gap(Some(5), 5), 0);
    }
}
