//! `m7 sim` and `m7 replay`: a graph of stages in lockstep with a source, recorded to MCAP.

use crate::RunArgs;
use crate::config::{self, Config};
use anyhow::{Context, Result, bail};
use arena_sim::ArenaConfig;
use bus::{Graph, Mode, SimClock, StageReport};
use log::{LogReader, Profile, RecorderConfig, RecorderStage, RecordingSummary};
use msgs::TopicKind;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Installs the Ctrl-C / SIGTERM handler; the returned flag turns true on a request to stop.
pub(crate) fn stop_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || {
        if s.swap(true, Ordering::SeqCst) {
            eprintln!("second interrupt: exiting without finishing the log");
            std::process::exit(130);
        }
    })
    .context("cannot install the Ctrl-C/SIGTERM handler")?;
    Ok(stop)
}

/// Rate of the `truth` topic `[Hz]`.
pub(crate) const TRUTH_RATE: f64 = 50.0;

/// The arena's parameters from the configuration, at a tick of `tick_ns`.
pub(crate) fn arena_config(cfg: &Config, tick_ns: u64) -> Result<ArenaConfig> {
    let (a, v) = (&cfg.arena, &cfg.vehicle);
    Ok(ArenaConfig {
        seed: a.seed,
        size: a.size,
        profile: arena_sim::Profile::parse(&a.profile)
            .with_context(|| format!("arena.profile = {:?}", a.profile))?,
        target_count: a.target_count,
        obstacle_count: a.obstacle_count,
        target_start_radius: a.target_start_radius,
        obstacle_circle_radius: a.obstacle_circle_radius,
        tick_ns,
        drone: true,
        vehicle: v.clone(),
        engage_all: false,
    })
}

pub(crate) fn load_config(args: &RunArgs) -> Result<Config> {
    let dir = args
        .config
        .config_dir
        .clone()
        .unwrap_or_else(config::default_dir);
    let mut overrides = args.config.overrides.clone();
    if let Some(seed) = args.seed {
        overrides.push(format!("arena.seed={seed}"));
    }
    if let Some(d) = args.duration {
        overrides.push(format!("mission.duration={d:?}"));
    }
    Config::load(&dir, &overrides)
}

pub(crate) fn default_log_path(seed: u64, what: &str) -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (h, m, s) = ((secs / 3600) % 24, (secs / 60) % 60, secs % 60);
    let days = secs / 86_400;
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let mo = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(mo <= 2);
    PathBuf::from("runs").join(format!(
        "{y:04}{mo:02}{d:02}-{h:02}{m:02}{s:02}-{what}-seed{seed}.mcap"
    ))
}

pub(crate) fn progress(total_ns: u64) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::with_draw_target(
        Some(total_ns / 1_000_000),
        indicatif::ProgressDrawTarget::stderr(),
    );
    pb.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} sim {msg} [{bar:30}] {percent}% ({elapsed} wall, {eta} left)",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    pb
}

pub(crate) struct Finished {
    pub log_path: PathBuf,
    pub seed: u64,
    pub sim_ns: u64,
    pub wall: Duration,
    pub interrupted: bool,
    pub recording: Option<RecordingSummary>,
    pub stages: Vec<StageReport>,
    pub extra: serde_json::Value,
}

pub(crate) fn finish(args: &RunArgs, instance: &str, mode: Mode, f: Finished) -> Result<()> {
    let summary = json!({
        "log_path": f.log_path,
        "seed": f.seed,
        "sim_seconds": f.sim_ns as f64 * 1e-9,
        "wall_seconds": f.wall.as_secs_f64(),
        "interrupted": f.interrupted,
        "instance": instance,
        "mode": if mode == Mode::Lockstep { "lockstep" } else { "realtime" },
        "logged_messages": f.recording.as_ref().map(|r| r.messages),
        "stages": f.stages.iter().map(|s| json!({"name": s.name, "steps": s.steps, "received": s.received, "published": s.published})).collect::<Vec<_>>(),
        "realtime_factor": f.sim_ns as f64 * 1e-9 / f.wall.as_secs_f64().max(1e-9),
    });
    let mut summary = summary;
    if let (Some(obj), Some(extra)) = (summary.as_object_mut(), f.extra.as_object()) {
        for (k, v) in extra {
            obj.insert(k.clone(), v.clone());
        }
    }
    if let Some(g) = f.extra.get("targets_over_green") {
        println!(
            "game: {g} over green, {} lost, {} remaining, {} top touches, {} blocks, crashed: {} ({:.1} s simulated in {:.2} s wall)",
            f.extra["targets_lost"],
            f.extra["targets_remaining"],
            f.extra["top_touches"],
            f.extra["blocks"],
            f.extra["drone_crashed"],
            f.sim_ns as f64 * 1e-9,
            f.wall.as_secs_f64()
        );
    }
    if let Some(p) = &args.summary_json {
        if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        std::fs::write(p, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("cannot write the summary to {}", p.display()))?;
    }
    if f.interrupted {
        tracing::warn!(
            "stopped by signal after {:.3} s of simulated time; the log was finished properly",
            f.sim_ns as f64 * 1e-9
        );
    }
    println!("log: {}", f.log_path.display());
    Ok(())
}

/// Stops the stages, then the source, and collects the recording's summary.
pub(crate) fn wrap_up(
    graph: Graph,
    source: bus::Source,
    rec: &std::sync::Mutex<Option<RecordingSummary>>,
) -> Result<(Vec<StageReport>, Option<RecordingSummary>)> {
    // Shut the stages down before the source's publishers go: iceoryx2 drops the unread
    // samples of a publisher that is gone.
    let stages = graph.shutdown()?;
    drop(source);
    Ok((stages, rec.lock().unwrap_or_else(|p| p.into_inner()).take()))
}

pub(crate) fn recorder(
    graph: &mut Graph,
    path: &Path,
    profile: Profile,
    compress: bool,
    metadata: Vec<(&str, String)>,
) -> Result<Arc<std::sync::Mutex<Option<RecordingSummary>>>> {
    let mut rcfg = RecorderConfig::new(path, profile);
    rcfg.compress = compress;
    for (k, v) in metadata {
        rcfg.metadata.insert(k.into(), v);
    }
    let (stage, handle) = RecorderStage::create(rcfg)
        .with_context(|| format!("cannot create the log {}", path.display()))?;
    graph.spawn(Box::new(stage))?;
    Ok(handle)
}

/// `m7 replay`: re-publishes the recorded inputs of a log through the same graph, tick by tick
/// in lockstep, and records a new log.
pub fn replay(log_file: &Path, args: RunArgs) -> Result<()> {
    let reader = LogReader::open(log_file)?;
    let info = reader.info().clone();
    let stop = stop_flag()?;
    let seed: u64 = info
        .metadata
        .get("seed")
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let profile = info
        .profile()
        .and_then(Profile::parse)
        .unwrap_or(Profile::Default);
    if profile != Profile::Replay {
        tracing::warn!(
            "{} was recorded with the `{}` profile, which lacks the full-rate sensor inputs; only the inputs it has are replayed (record with --set mission.log_profile=replay)",
            log_file.display(),
            profile.name()
        );
    }
    let inputs: Vec<&'static msgs::TopicInfo> = msgs::TOPICS
        .iter()
        .filter(|t| t.replay_input && info.channels.iter().any(|c| c.topic == t.name))
        .collect();
    if inputs.is_empty() {
        bail!("{} has no input topics to replay", log_file.display());
    }
    let instance = args
        .instance
        .clone()
        .unwrap_or_else(|| format!("m7-{}", std::process::id()));
    let log_path = args
        .log
        .clone()
        .unwrap_or_else(|| default_log_path(seed, "replay"));
    if log_path
        .canonicalize()
        .ok()
        .is_some_and(|p| log_file.canonicalize().ok() == Some(p))
    {
        bail!(
            "--log {} would overwrite the log being replayed",
            log_path.display()
        );
    }
    let clock = Arc::new(SimClock::new());
    let mut graph = Graph::new(&instance, Mode::Lockstep, clock.clone())?;
    let rec = recorder(
        &mut graph,
        &log_path,
        profile,
        true,
        vec![
            ("command", "replay".into()),
            ("seed", seed.to_string()),
            ("instance", instance.clone()),
            ("replayed_from", log_file.display().to_string()),
            (
                "config",
                info.metadata.get("config").cloned().unwrap_or_default(),
            ),
        ],
    )?;
    let mut source = graph.source("replay", &inputs, &[])?;
    let pb = progress(info.end_ns.saturating_sub(info.start_ns));
    let wall = Instant::now();
    let mut current: Option<u64> = None;
    let mut last_topic = 0usize;
    let (mut published, mut interrupted) = (0u64, false);
    for m in reader.messages() {
        let m = m?;
        let Some(topic) = inputs.iter().find(|t| t.name == m.topic) else {
            continue;
        };
        // The recorder orders each lockstep round by (stamp, topic, seq); messages of one
        // time stamp that came in later rounds follow in a new run of topics. Starting a new
        // round where the topic order goes back reproduces the recorded order exactly.
        let topic_idx = msgs::TOPICS
            .iter()
            .position(|t| t.name == topic.name)
            .unwrap_or(0);
        if current == Some(m.log_time) && topic_idx < last_topic {
            graph.settle()?;
        }
        last_topic = topic_idx;
        if current != Some(m.log_time) {
            if current.is_some() {
                graph.settle()?;
            }
            if stop.load(Ordering::SeqCst) {
                interrupted = true;
                break;
            }
            current = Some(m.log_time);
            clock.set_ns(m.log_time);
            pb.set_position(m.log_time.saturating_sub(info.start_ns) / 1_000_000);
        }
        match topic.kind {
            TopicKind::Message => {
                // decode() checks that the log's layout is this build's before republishing.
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
                let mut c = Check(&m, None);
                msgs::visit_topics(&mut c);
                c.1.unwrap_or(Ok(()))?;
                source.outbox().publish_bytes(topic, &m.data)?;
            }
            TopicKind::Image => {
                let (h, px) = m.image()?;
                let cam = msgs::topics::CAMERAS
                    .iter()
                    .find(|c| c.info.name == topic.name)
                    .copied();
                if let Some(cam) = cam {
                    source
                        .outbox()
                        .publish_image(cam, &h, |buf| buf.copy_from_slice(px))?;
                }
            }
        }
        published += 1;
    }
    graph.settle()?;
    pb.finish_and_clear();
    let (stages, recording) = wrap_up(graph, source, &rec)?;
    finish(
        &args,
        &instance,
        Mode::Lockstep,
        Finished {
            log_path,
            seed,
            sim_ns: current.unwrap_or(0),
            wall: wall.elapsed(),
            interrupted,
            recording,
            stages,
            extra: json!({"replayed_from": log_file, "replayed_messages": published, "source_complete": info.complete}),
        },
    )
}
