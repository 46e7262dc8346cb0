//! `m7 info` and `m7 topics`.

use crate::TopicsCmd;
use anyhow::{Context, Result, anyhow, bail};
use bus::{Bus, Received};
use log::LogReader;
use serde_json::json;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// `m7 info <log>`.
pub fn info(path: &Path, as_json: bool, schemas: bool) -> Result<()> {
    let reader = LogReader::open(path)?;
    let i = reader.info();
    if as_json {
        let v = json!({
            "path": i.path,
            "file_bytes": i.file_bytes,
            "complete": i.complete,
            "profile": i.profile(),
            "metadata": i.metadata.iter().filter(|(k, _)| k.as_str() != "config").collect::<std::collections::BTreeMap<_, _>>(),
            "messages": i.messages,
            "chunks": i.chunks,
            "start_ns": i.start_ns,
            "end_ns": i.end_ns,
            "duration_s": i.duration_s(),
            "channels": i.channels.iter().map(|c| json!({
                "topic": c.topic, "schema": c.schema_name, "schema_encoding": c.schema_encoding,
                "message_encoding": c.message_encoding, "messages": c.messages, "bytes": c.bytes,
                "first_ns": c.first_ns, "last_ns": c.last_ns,
            })).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!("log:       {} ({} bytes)", i.path.display(), i.file_bytes);
    if i.complete {
        println!("state:     complete (summary and footer present)");
    } else {
        println!(
            "state:     INCOMPLETE: cut short; recovered {} messages in {} complete chunks",
            i.messages, i.chunks
        );
    }
    println!("profile:   {}", i.profile().unwrap_or("unknown"));
    for (k, v) in &i.metadata {
        if k != "config" && k != "profile" {
            println!("{:<10} {v}", format!("{k}:"));
        }
    }
    println!(
        "duration:  {:.3} s ({:.3} s .. {:.3} s)",
        i.duration_s(),
        i.start_ns as f64 * 1e-9,
        i.end_ns as f64 * 1e-9
    );
    println!("messages:  {} in {} chunks", i.messages, i.chunks);
    println!("channels:");
    println!(
        "  {:<22} {:<26} {:<10} {:>9} {:>9}",
        "topic", "schema", "encoding", "messages", "rate Hz"
    );
    for c in &i.channels {
        let span = (c.last_ns.saturating_sub(c.first_ns)) as f64 * 1e-9;
        let rate = if c.messages > 1 && span > 0.0 {
            format!("{:.1}", (c.messages - 1) as f64 / span)
        } else {
            "-".into()
        };
        println!(
            "  {:<22} {:<26} {:<10} {:>9} {:>9}",
            c.topic, c.schema_name, c.message_encoding, c.messages, rate
        );
    }
    if schemas {
        let mut shown = std::collections::BTreeSet::new();
        for m in reader.messages() {
            let m = m?;
            if m.is_m7() && shown.insert(m.topic.clone()) {
                println!(
                    "\n# {} ({})\n{}",
                    m.topic,
                    m.schema_name,
                    String::from_utf8_lossy(&m.schema)
                );
            }
        }
    }
    Ok(())
}

fn resolve_instance(given: Option<String>) -> Result<String> {
    if let Some(i) = given {
        return Ok(i);
    }
    let found = bus::list_instances()?;
    match found.len() {
        0 => bail!(
            "no running m7 instance found (start one with `m7 sim`, or name it with --instance)"
        ),
        1 => Ok(found.into_iter().next().unwrap_or_default()),
        _ => bail!(
            "several m7 instances are running ({}); choose one with --instance",
            found.join(", ")
        ),
    }
}

fn ctrlc_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::SeqCst))
        .context("cannot install the Ctrl-C handler")?;
    Ok(stop)
}

/// One line describing a received message, decoded with its type.
fn describe(r: &Received) -> String {
    struct D<'a>(&'a Received, Option<String>);
    impl msgs::TopicVisitor for D<'_> {
        fn message<T: msgs::Message>(&mut self, t: msgs::Topic<T>) {
            if let Some(v) = self.0.get(t) {
                self.1 = Some(format!("{v:?}"));
            }
        }
        fn image(&mut self, _: msgs::ImageTopic) {}
    }
    if let Some((h, px)) = r.image() {
        return format!("{h:?} + {} bytes of pixels", px.len());
    }
    let mut d = D(r, None);
    msgs::visit_topics(&mut d);
    d.1.unwrap_or_else(|| format!("{} bytes", r.bytes().len()))
}

/// `m7 topics ...`.
pub fn topics(cmd: TopicsCmd) -> Result<()> {
    match cmd {
        TopicsCmd::List { instance, table } => {
            if table {
                print!("{}", msgs::topics::markdown_table());
                return Ok(());
            }
            let instance = resolve_instance(instance)?;
            let list = bus::list_topics(&instance)?;
            if list.is_empty() {
                bail!("instance `{instance}` has no topics (is it running?)");
            }
            for t in list {
                println!(
                    "{:<22} {}",
                    t.topic,
                    t.type_name.unwrap_or("(unknown type)")
                );
            }
            Ok(())
        }
        TopicsCmd::Echo {
            topic,
            instance,
            count,
            timeout,
        } => {
            let instance = resolve_instance(instance)?;
            msgs::topics::find(&topic)
                .ok_or_else(|| anyhow!("unknown topic `{topic}` (see `m7 topics list --table`)"))?;
            let bus = Bus::new(&instance, &format!("echo-{}", std::process::id()))?;
            let sub = bus.erased_subscriber(&topic)?;
            let stop = ctrlc_flag()?;
            let start = Instant::now();
            let mut n = 0u64;
            while !stop.load(Ordering::SeqCst) {
                let _ = sub
                    .wake_listener()
                    .timed_wait(|_| {}, Duration::from_millis(100));
                while let Some(r) = sub.receive_erased()? {
                    println!(
                        "[{:.6}] {topic} seq={} {}",
                        r.stamp_ns as f64 * 1e-9,
                        r.seq,
                        describe(&r)
                    );
                    n += 1;
                    if count.is_some_and(|c| n >= c) {
                        return Ok(());
                    }
                }
                if timeout.is_some_and(|t| start.elapsed().as_secs_f64() > t) {
                    bail!(
                        "timed out after {:.1} s with {n} messages on `{topic}` of instance `{instance}`",
                        start.elapsed().as_secs_f64()
                    );
                }
            }
            Ok(())
        }
        TopicsCmd::Hz {
            topic,
            instance,
            duration,
        } => {
            let instance = resolve_instance(instance)?;
            msgs::topics::find(&topic)
                .ok_or_else(|| anyhow!("unknown topic `{topic}` (see `m7 topics list --table`)"))?;
            let bus = Bus::new(&instance, &format!("hz-{}", std::process::id()))?;
            let sub = bus.erased_subscriber(&topic)?;
            let stop = ctrlc_flag()?;
            let start = Instant::now();
            let mut window = Instant::now();
            let (mut n, mut total) = (0u64, 0u64);
            while !stop.load(Ordering::SeqCst) {
                let _ = sub
                    .wake_listener()
                    .timed_wait(|_| {}, Duration::from_millis(50));
                while sub.receive_erased()?.is_some() {
                    n += 1;
                    total += 1;
                }
                let el = window.elapsed().as_secs_f64();
                if el >= 1.0 {
                    println!(
                        "{topic}: {:.1} Hz ({n} messages in {el:.2} s wall)",
                        n as f64 / el
                    );
                    n = 0;
                    window = Instant::now();
                }
                if duration.is_some_and(|d| start.elapsed().as_secs_f64() >= d) {
                    break;
                }
            }
            println!(
                "{topic}: {total} messages in {:.2} s wall",
                start.elapsed().as_secs_f64()
            );
            Ok(())
        }
    }
}
