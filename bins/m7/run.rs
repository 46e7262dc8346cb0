//! What every run shares (the configuration, the log, the summary), and `m7 replay`: the
//! companion graph re-run on a log's boundary inputs.

use crate::RunArgs;
use anyhow::{Context, Result, bail};
use bus::{Graph, Mode, SimClock, StageReport};
use log::{LogReader, Profile, RecorderConfig, RecorderStage, RecordingSummary, SummaryHandle};
use serde_json::{Value, json};
use stack::config::{self, Config};
use stack::{AutopilotLink, companion};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Installs the Ctrl-C / SIGTERM handler; the returned flag turns true on a request to stop.
/// Installed once per process (runs after the first, in-process from Python, share it; each
/// run starts with it cleared).
pub fn stop_flag() -> Result<Arc<AtomicBool>> {
    static STOP: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    if let Some(stop) = STOP.get() {
        stop.store(false, Ordering::SeqCst);
        return Ok(stop.clone());
    }
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || {
        if s.swap(true, Ordering::SeqCst) {
            eprintln!("second interrupt: exiting without finishing the log");
            std::process::exit(130);
        }
    })
    .context("cannot install the Ctrl-C/SIGTERM handler")?;
    Ok(STOP.get_or_init(|| stop).clone())
}

pub fn load_config(args: &RunArgs) -> Result<Config> {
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
    if args.perfect_info {
        overrides.push("mission.tracking.perfect_info=true".into());
    }
    Config::load(&dir, &overrides)
}

pub fn default_log_path(seed: u64, what: &str) -> PathBuf {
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

pub fn progress(total_ns: u64) -> indicatif::ProgressBar {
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

/// A run in progress: its identity, its graph with the recorder, and its wall-clock start.
pub struct Run {
    pub instance: String,
    pub mode: Mode,
    pub log_path: PathBuf,
    pub graph: Graph,
    recording: SummaryHandle,
    pub wall: Instant,
}

impl Run {
    /// The graph on instance `--instance` (else `m7-<pid>`), with the recorder spawned first.
    pub fn start(
        args: &RunArgs,
        mode: Mode,
        clock: Arc<dyn bus::Clock>,
        log_path: PathBuf,
        profile: Profile,
        compression: log::Compression,
        metadata: Vec<(&str, String)>,
    ) -> Result<Run> {
        // One instance per run: a second run in the same process (Python's `m7.sim`) gets
        // `m7-<pid>-2`, and so on.
        static RUNS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = RUNS.fetch_add(1, Ordering::SeqCst);
        let instance = args.instance.clone().unwrap_or_else(|| match n {
            0 => format!("m7-{}", std::process::id()),
            n => format!("m7-{}-{}", std::process::id(), n + 1),
        });
        let mut graph = Graph::new(&instance, mode, clock)?;
        let mut rcfg = RecorderConfig::new(&log_path, profile);
        rcfg.compression = compression;
        rcfg.metadata.insert("instance".into(), instance.clone());
        for (k, v) in metadata {
            rcfg.metadata.insert(k.into(), v);
        }
        let (stage, recording) = RecorderStage::create(rcfg)
            .with_context(|| format!("cannot create the log {}", log_path.display()))?;
        graph.spawn(Box::new(stage))?;
        Ok(Run {
            instance,
            mode,
            log_path,
            graph,
            recording,
            wall: Instant::now(),
        })
    }

    /// Spawns the companion's stages.
    pub fn spawn_all(&mut self, stages: Vec<Box<dyn bus::Stage>>) -> Result<()> {
        for s in stages {
            self.graph.spawn(s)?;
        }
        Ok(())
    }

    /// Stops the stages, then the source; the summary (run identity, `outcome`'s fields and
    /// every stage's report) goes into the log (`m7.summary`), to `--summary-json`, and its
    /// key figures to stdout. `failed`: the stage error that ended the run, if one did.
    pub fn finish(
        self,
        args: &RunArgs,
        source: Option<bus::Source>,
        sim_ns: u64,
        interrupted: bool,
        failed: Option<&bus::StageError>,
        outcome: Value,
    ) -> Result<Value> {
        let wall = self.wall.elapsed();
        let mut summary = json!({
            "log_path": self.log_path,
            "sim_seconds": sim_ns as f64 * 1e-9,
            "wall_seconds": wall.as_secs_f64(),
            "interrupted": interrupted,
            "instance": self.instance,
            "mode": if self.mode == Mode::Lockstep { "lockstep" } else { "realtime" },
            "realtime_factor": sim_ns as f64 * 1e-9 / wall.as_secs_f64().max(1e-9),
            "failed_stage": failed.map(|e| json!({"stage": stage_of(e), "error": e.to_string()})),
        });
        merge(&mut summary, &outcome);
        let base = summary.clone();
        // Shut the stages down before the source's publishers go: iceoryx2 drops the unread
        // samples of a publisher that is gone.
        let stages = self.graph.shutdown_with(|reports| {
            let mut s = base;
            add_stages(&mut s, reports);
            s
        });
        drop(source);
        let stages = stages?;
        add_stages(&mut summary, &stages);
        let recording: Option<RecordingSummary> = self
            .recording
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take();
        summary["logged_messages"] = json!(recording.as_ref().map(|r| r.messages));
        if !args.quiet {
            print_summary(&summary);
        }
        if let Some(p) = &args.summary_json {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create {}", dir.display()))?;
            }
            std::fs::write(p, serde_json::to_string_pretty(&summary)? + "\n")
                .with_context(|| format!("cannot write the summary to {}", p.display()))?;
        }
        if interrupted {
            tracing::warn!(
                "stopped by signal after {:.3} s of simulated time; the log was finished properly",
                sim_ns as f64 * 1e-9
            );
        }
        if !args.quiet {
            println!("log: {}", self.log_path.display());
        }
        Ok(summary)
    }
}

/// The stage a graph error names.
pub fn stage_of(e: &bus::StageError) -> Option<&str> {
    match e {
        bus::StageError::InStage { stage, .. } | bus::StageError::Panicked(stage) => Some(stage),
        _ => None,
    }
}

fn merge(into: &mut Value, from: &Value) {
    if let (Some(obj), Some(extra)) = (into.as_object_mut(), from.as_object()) {
        for (k, v) in extra {
            obj.insert(k.clone(), v.clone());
        }
    }
}

/// `stages` (each stage's counts and report), and the reports of the mission (or the
/// demonstration flight), the trajectory stage and the tracker also as `mission`
/// (`demo_flight`), `traj` and `ukf`.
fn add_stages(summary: &mut Value, reports: &[StageReport]) {
    summary["stages"] = json!(reports.iter().map(StageReport::to_json).collect::<Vec<_>>());
    for (stage, key) in [
        ("demo_flight", "demo_flight"),
        ("mission", "mission"),
        ("traj", "traj"),
        ("ukf", "ukf"),
    ] {
        if let Some(r) = reports.iter().find(|r| r.name == stage) {
            summary[key] = r.detail.clone();
        }
    }
}

fn print_summary(s: &Value) {
    if let Some(g) = s.get("targets_over_green") {
        println!(
            "game: {g} over green, {} lost, {} remaining, {} top touches, {} blocks, {} violations, crashed: {}, min obstacle clearance {} m ({:.1} s simulated in {:.2} s wall)",
            s["targets_lost"],
            s["targets_remaining"],
            s["top_touches"],
            s["blocks"],
            s["violations"],
            s["drone_crashed"],
            s["min_obstacle_clearance_m"]
                .as_f64()
                .map_or("-".into(), |c| format!("{c:.2}")),
            s["sim_seconds"].as_f64().unwrap_or(0.0),
            s["wall_seconds"].as_f64().unwrap_or(0.0),
        );
    }
    if s.get("took_off").is_some() {
        println!(
            "flight: took off {}, landed {}, max altitude {:.2} m, {:.1} s in the air, failsafes {}",
            s["took_off"],
            s["landed"],
            s["max_altitude_m"].as_f64().unwrap_or(f64::NAN),
            s["flight_seconds"].as_f64().unwrap_or(0.0),
            s["failsafes"]
        );
    }
    if let Some(t) = s.get("traj").filter(|t| t.is_object()) {
        println!(
            "traj: {} plans ({} failed), tracking error RMS {:.3} m, max {:.3} m (reference vs the autopilot's estimate)",
            t["plans"],
            t["plan_failures"],
            t["tracking_rms_m"].as_f64().unwrap_or(f64::NAN),
            t["tracking_max_m"].as_f64().unwrap_or(f64::NAN)
        );
    }
    if let Some(f) = s.get("failed_stage").filter(|f| !f.is_null()) {
        println!("failed stage: {} ({})", f["stage"], f["error"]);
    }
}

/// `m7 replay`: the companion graph, built again from the configuration the log recorded
/// (with `--set` applied), re-run on the log's boundary inputs tick by tick in lockstep; a new
/// log records the inputs and the re-computed outputs.
pub fn replay(log_file: &Path, args: RunArgs) -> Result<()> {
    let reader = LogReader::open(log_file)?;
    let info = reader.info().clone();
    let command = info.metadata.get("command").cloned().unwrap_or_default();
    if !["sim", "fly", "replay"].contains(&command.as_str()) {
        bail!(
            "{} was recorded by `m7 {command}`: only logs of `m7 sim` and `m7 fly` (and their replays) can be replayed; `m7 {command}` runs no companion",
            log_file.display()
        );
    }
    let recorded_mode = info
        .summary
        .as_deref()
        .and_then(|s| serde_json::from_str::<Value>(s).ok())
        .and_then(|s| s["mode"].as_str().map(str::to_string));
    if recorded_mode.as_deref() == Some("realtime") {
        tracing::warn!(
            "{} was recorded in realtime: its stages stepped as their inputs happened to arrive, so the replay (lockstep) will not reproduce its outputs byte for byte",
            log_file.display()
        );
    }
    let recorded = info.metadata.get("config").with_context(|| {
        format!(
            "{} holds no recorded configuration (`config` in its m7.run metadata)",
            log_file.display()
        )
    })?;
    if args.seed.is_some() || args.duration.is_some() {
        bail!(
            "--seed and --duration do not apply to a replay: the log fixes both (use --set for the companion's settings)"
        );
    }
    let mut cfg = Config::from_run_toml(recorded, log_file, &args.config.overrides)?;
    // Vision re-runs only on recorded frames (the replay profile); a log of `m7 sim` without
    // them replays the detections vision published then. `m7 fly` has no stand-in detector:
    // vision re-runs on the frames the flight recorded (those it lacked were absent then too).
    // What recorded the run first (a replay keeps its original's `origin`).
    let origin = info
        .metadata
        .get("origin")
        .cloned()
        .unwrap_or_else(|| command.clone());
    if cfg.vision.runs() && origin != "fly" {
        use bus::Stage as _;
        let frames: Vec<&str> = stack::vision_stage::VisionStage::new(&cfg)?
            .inputs()
            .into_iter()
            .filter(|t| t.name.starts_with("camera/"))
            .map(|t| t.name)
            .collect();
        let has = |n: &str| info.channels.iter().any(|c| c.topic == n);
        if !frames.iter().all(|n| has(n)) {
            tracing::info!(
                "{} has no camera frames for vision (record with --set mission.log_profile=replay to re-run it): its recorded `targets` and `obstacles` are replayed instead",
                log_file.display()
            );
            cfg.vision.detections = "model".into();
        }
    }
    // Grid localization likewise: without recorded `down` frames its `grid_fix` is replayed.
    if cfg.grid_loc.enabled && !info.channels.iter().any(|c| c.topic == "camera/down") {
        tracing::info!(
            "{} has no down camera frames for grid_loc: its recorded `grid_fix` is replayed instead",
            log_file.display()
        );
        cfg.grid_loc.enabled = false;
    }
    if cfg.vio.enabled && !info.channels.iter().any(|c| c.topic == "camera/down") {
        tracing::info!(
            "{} has no down camera frames for vio: its recorded `odometry` is replayed instead",
            log_file.display()
        );
        cfg.vio.enabled = false;
    }
    let stop = stop_flag()?;
    let profile = info
        .profile()
        .and_then(Profile::parse)
        .unwrap_or(Profile::Default);
    let log_path = args
        .log
        .clone()
        .unwrap_or_else(|| default_log_path(cfg.arena.seed, "replay"));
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
    let stages = companion(&cfg, AutopilotLink::Bus)?;
    // What the simulator fed the companion: without these the replay would be hollow.
    use msgs::topics::{MAVLINK_FROM_AUTOPILOT, OBSTACLES, TARGETS};
    let required: Vec<_> = stack::boundary_inputs(&stages)
        .into_iter()
        .filter(|t| [MAVLINK_FROM_AUTOPILOT.info, TARGETS.info, OBSTACLES.info].contains(t))
        .collect();
    let outputs = stack::companion::outputs(&stages);
    let plan = stack::replay::plan(&info, &outputs, &required, stack::sim::tick_ns(&cfg))?;
    let clock = Arc::new(SimClock::new());
    let mut run = Run::start(
        &args,
        Mode::Lockstep,
        clock.clone(),
        log_path,
        profile,
        log::Compression::Zstd,
        vec![
            ("command", "replay".into()),
            ("seed", cfg.arena.seed.to_string()),
            ("replayed_from", log_file.display().to_string()),
            ("origin", origin.clone()),
            ("config", cfg.to_toml()?),
        ],
    )?;
    run.spawn_all(stages)?;
    let mut source = run.graph.source("replay", &plan.inputs, &[])?;
    tracing::info!(
        "replaying {} ({} boundary topics: {}) through {} stages",
        log_file.display(),
        plan.inputs.len(),
        plan.inputs
            .iter()
            .map(|t| t.name)
            .collect::<Vec<_>>()
            .join(", "),
        run.graph.stage_names().len() - 1
    );
    let pb = progress(plan.end_ns);
    let result = stack::replay::run(
        &reader,
        &plan,
        &mut run.graph,
        &mut source,
        &clock,
        &stop,
        |t| pb.set_position(t / 1_000_000),
    );
    pb.finish_and_clear();
    let (done, failed) = match result {
        Ok(d) => (d, None),
        Err(e) => match e.downcast::<bus::StageError>() {
            Ok(se) => (Default::default(), Some(se)),
            Err(e) => return Err(e),
        },
    };
    run.finish(
        &args,
        Some(source),
        done.last_ns,
        done.interrupted,
        failed.as_ref(),
        json!({
            "seed": cfg.arena.seed,
            "replayed_from": log_file,
            "replayed_messages": done.published,
            "ticks": done.ticks,
            "source_complete": info.complete,
            "recorded_summary": info.summary.as_deref().and_then(|s| serde_json::from_str::<Value>(s).ok()),
        }),
    )?;
    if let Some(e) = failed {
        return Err(e.into());
    }
    Ok(())
}
