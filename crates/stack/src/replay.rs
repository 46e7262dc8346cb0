//! A log as the companion graph's source (`m7 replay`).
//!
//! The companion is built again from the configuration the log recorded (with `--set`
//! overrides applied), and the log re-publishes its **boundary** only: the recorded inputs
//! (sensors, cameras, the clock, `mavlink/from_autopilot`, and from `m7 sim` the stand-in
//! detector's `targets` and `obstacles`) that none of the companion's stages publishes. The replay
//! walks the recorded run's ticks (`mission.tick_rate` from 0 to the last recorded tick): at
//! tick `t_k` it sets the clock, publishes every boundary message stamped in `(t_(k-1), t_k]`
//! and settles the graph, as the simulator did. Every stage therefore sees what it saw in the
//! recorded run, in the same rounds, and with the same configuration re-publishes the recorded
//! `tracks`, `decision`, `trajectory`, `setpoint` and `mavlink/to_autopilot` byte for byte.

use anyhow::{Result, bail};
use bus::{Graph, SimClock, Source};
use log::{LogInfo, LogReader};
use msgs::{TopicInfo, TopicKind};
use std::sync::atomic::{AtomicBool, Ordering};

/// What can be replayed from a log.
#[derive(Debug, Clone)]
pub struct ReplayPlan {
    /// Input topics the log has, re-published.
    pub inputs: Vec<&'static TopicInfo>,
    /// The lockstep tick `[ns]`.
    pub tick_ns: u64,
    /// The log's last message `[ns]`: the replay runs to the first tick at or after it.
    pub end_ns: u64,
}

/// What to re-publish from `info`'s log around a companion that publishes `outputs`: every
/// recorded input topic (sensors, cameras, the clock, the autopilot's bytes, the stand-in
/// detections: [`msgs::TopicInfo::replay_input`]) that no companion stage publishes. A topic in
/// `required` that the log lacks is an error naming it.
pub fn plan(
    info: &LogInfo,
    outputs: &[&'static TopicInfo],
    required: &[&'static TopicInfo],
    tick_ns: u64,
) -> Result<ReplayPlan> {
    let has = |t: &TopicInfo| info.channels.iter().any(|c| c.topic == t.name);
    let missing: Vec<&str> = required
        .iter()
        .filter(|t| !has(t))
        .map(|t| t.name)
        .collect();
    if !missing.is_empty() {
        bail!(
            "{} cannot be replayed: it lacks {}, which the companion reads (the `{}` profile recorded it without them); record with the default or the replay profile of this version",
            info.path.display(),
            missing
                .iter()
                .map(|m| format!("`{m}`"))
                .collect::<Vec<_>>()
                .join(", "),
            info.profile().unwrap_or("unknown"),
        );
    }
    let inputs: Vec<_> = msgs::TOPICS
        .iter()
        .filter(|t| t.replay_input && has(t) && !outputs.iter().any(|o| o.name == t.name))
        .collect();
    let clock_end = info
        .channels
        .iter()
        .find(|c| c.topic == "clock")
        .map(|_| info.end_ns);
    Ok(ReplayPlan {
        inputs,
        tick_ns,
        end_ns: clock_end.unwrap_or(info.end_ns),
    })
}

/// How a replay ended.
#[derive(Debug, Clone, Default)]
pub struct Replayed {
    /// Boundary messages re-published.
    pub published: u64,
    /// Ticks run.
    pub ticks: u64,
    /// The last tick's time `[ns]`.
    pub last_ns: u64,
    /// Stopped by `stop`.
    pub interrupted: bool,
}

/// Runs the replay: `source` publishes `plan.inputs` from `reader`, tick by tick on `clock`,
/// with `graph` settled after each; `progress` is told each tick's time `[ns]`.
pub fn run(
    reader: &LogReader,
    plan: &ReplayPlan,
    graph: &mut Graph,
    source: &mut Source,
    clock: &SimClock,
    stop: &AtomicBool,
    mut progress: impl FnMut(u64),
) -> Result<Replayed> {
    let mut messages = reader.messages().filter(|m| match m {
        Ok(m) => plan.inputs.iter().any(|t| t.name == m.topic),
        Err(_) => true,
    });
    let mut next = messages.next().transpose()?;
    let mut done = Replayed::default();
    let mut k = 0u64;
    // The first tick at or after the log's last message: a realtime log (`m7 fly`) does not end
    // on a tick, and its last messages must not be left out.
    let last_tick = plan.end_ns.div_ceil(plan.tick_ns.max(1)) * plan.tick_ns;
    loop {
        let t = k * plan.tick_ns;
        if t > last_tick {
            break;
        }
        if stop.load(Ordering::SeqCst) {
            done.interrupted = true;
            break;
        }
        clock.set_ns(t);
        while let Some(m) = next.take_if(|m| m.log_time <= t) {
            publish(source, plan, &m)?;
            done.published += 1;
            next = messages.next().transpose()?;
        }
        graph.settle()?;
        done.ticks += 1;
        done.last_ns = t;
        if k.is_multiple_of(200) {
            progress(t);
        }
        k += 1;
    }
    Ok(done)
}

fn publish(source: &mut Source, plan: &ReplayPlan, m: &log::LoggedMessage<'_>) -> Result<()> {
    let Some(topic) = plan.inputs.iter().find(|t| t.name == m.topic) else {
        return Ok(());
    };
    match topic.kind {
        TopicKind::Message => {
            // decode() checks that the log's layout is this build's before re-publishing.
            struct Check<'a>(
                &'a log::LoggedMessage<'a>,
                Option<Result<(), log::LogError>>,
            );
            impl msgs::TopicVisitor for Check<'_> {
                fn message<T: msgs::Message>(&mut self, t: msgs::Topic<T>) {
                    if t.name() == self.0.topic {
                        self.1 = Some(self.0.decode::<T>().map(|_| ()));
                    }
                }
                fn image(&mut self, _: msgs::ImageTopic) {}
            }
            let mut c = Check(m, None);
            msgs::visit_topics(&mut c);
            c.1.unwrap_or(Ok(()))?;
            source.outbox().publish_bytes(topic, &m.data)?;
        }
        TopicKind::Image => {
            let (h, px) = m.image()?;
            if let Some(cam) = msgs::topics::CAMERAS
                .iter()
                .find(|c| c.info.name == topic.name)
            {
                source
                    .outbox()
                    .publish_image(*cam, &h, |buf| buf.copy_from_slice(px))?;
            }
        }
    }
    Ok(())
}
