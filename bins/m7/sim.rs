//! `m7 sim` (the arena, its simulated PX4 and the companion graph in one process, lockstep),
//! `m7 sitl` (the arena and its simulated PX4 alone, on PX4 SITL's UDP ports, in real time)
//! and `m7 fly` (the companion graph against a real or SITL autopilot). The graph is
//! `stack::companion` in all of them; they differ in the source that feeds it.

use crate::RunArgs;
use crate::run::{Run, default_log_path, load_config, progress, stop_flag};
use anyhow::{Context, Result, bail};
use bus::{Mode, MonotonicClock, SimClock, StageError};
use log::Profile;
use mavlink_link::{Endpoint, Transport};
use msgs::topics::*;
use serde_json::{Value, json};
use stack::cameras::{Demand, SimCameras};
use stack::config::Config;
use stack::sim::{AutopilotLinks, SimWorld, udp_link};
use stack::{AutopilotLink, companion};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// The log profile and log path of a run (`what`: `sim`, `sitl`, `fly`).
fn log_identity(args: &RunArgs, cfg: &Config, what: &str) -> Result<(Profile, PathBuf)> {
    let profile = Profile::parse(&cfg.mission.log_profile).context("mission.log_profile")?;
    let log_path = args
        .log
        .clone()
        .unwrap_or_else(|| default_log_path(cfg.arena.seed, what));
    Ok((profile, log_path))
}

/// `m7 sim`: lockstep (or `--realtime`), with the companion graph talking MAVLink to the
/// simulated autopilot over the bus; with `--realtime` a ground station can watch on UDP 14550.
pub fn sim(args: RunArgs) -> Result<()> {
    let (_, crash) = play(args)?;
    if let Some(c) = crash {
        bail!("the run failed: {c}; the log is complete up to the crash");
    }
    Ok(())
}

/// `m7 sim`'s game in this process (the Python bindings' `m7.sim`): the summary that
/// `--summary-json` writes. The drone crashing ends the game, not the call: the summary says
/// so (`crash`); a configuration, log or stage error is an error.
pub fn game(args: RunArgs) -> Result<Value> {
    play(args).map(|(summary, _)| summary)
}

/// The summary and the crash, if the drone crashed.
fn play(args: RunArgs) -> Result<(Value, Option<String>)> {
    let cfg = load_config(&args)?;
    let gcs = if args.realtime {
        let l = &cfg.mavlink;
        match udp_link(&l.sitl_gcs_bind, &l.sitl_gcs_remote, "gcs") {
            Ok(t) => {
                tracing::info!(
                    "ground-station link: {} -> {} (QGroundControl listens on 14550)",
                    l.sitl_gcs_bind,
                    l.sitl_gcs_remote
                );
                Some(t)
            }
            Err(e) => {
                tracing::warn!("no ground-station link: {e:#}");
                None
            }
        }
    } else {
        None
    };
    world(args, cfg, "sim", |_| Ok(AutopilotLinks::Bus { gcs }))
}

/// `m7 sitl`: the simulated world and autopilot only, in real time, on UDP (PX4 SITL's ports
/// by default); connect `m7 fly`, MAVSDK, pymavlink or QGroundControl.
pub fn sitl(mut args: RunArgs) -> Result<()> {
    let cfg = load_config(&args)?;
    args.realtime = true;
    let (_, crash) = world(args, cfg, "sitl", |cfg| {
        let l = &cfg.mavlink;
        Ok(AutopilotLinks::Udp {
            onboard: udp_link(&l.sitl_onboard_bind, &l.sitl_onboard_remote, "onboard")?,
            gcs: udp_link(&l.sitl_gcs_bind, &l.sitl_gcs_remote, "gcs")?,
        })
    })?;
    if let Some(c) = crash {
        bail!("the run failed: {c}; the log is complete up to the crash");
    }
    Ok(())
}

fn world(
    args: RunArgs,
    mut cfg: Config,
    what: &str,
    links: impl FnOnce(&Config) -> Result<AutopilotLinks>,
) -> Result<(Value, Option<String>)> {
    let stop = stop_flag()?;
    let sitl = what == "sitl";
    // Vision needs frames: without rendering the stand-in detector makes the detections (the
    // recorded configuration says so, and `m7 replay` rebuilds the same graph).
    if (sitl || !cfg.render.enabled || args.no_render) && cfg.vision.runs() {
        cfg.vision.detections = "model".into();
    }
    // Grid localization needs the down camera's frames too.
    if sitl || !cfg.render.enabled || args.no_render {
        cfg.grid_loc.enabled = false;
        cfg.vio.enabled = false;
    }
    // The autopilot flies on its estimator fed by the VIO when the VIO runs (recorded in the
    // log's configuration, so `m7 replay` rebuilds the same graph).
    if cfg.vio.enabled && cfg.vio.fly_on_estimate {
        cfg.vehicle.autopilot.estimator = arena_sim::estimator::EstimatorKind::Ekf2;
    }
    let (profile, log_path) = log_identity(&args, &cfg, what)?;
    let mode = if args.realtime {
        Mode::Realtime
    } else {
        Mode::Lockstep
    };
    // The autopilot's links first (a port in use is the likeliest error), then the cameras
    // (rendered unless --no-render or [render] enabled = false; `m7 sitl` never renders):
    // before the log and the bus, so a missing adapter leaves nothing behind.
    let links = links(&cfg)?;
    let stages = if sitl {
        Vec::new()
    } else {
        companion(&cfg, AutopilotLink::Bus)?
    };
    let cameras = if !sitl && cfg.render.enabled && !args.no_render {
        // A camera renders at its rate when a companion stage or the log's raw channel takes
        // its frames, at the thumbnail rate when only the log's thumbnails do.
        // Vision takes every n-th frame of its cameras (vision.rate), grid_loc of down
        // (grid_loc.rate), other stages all.
        let consumed: Vec<(&'static str, &str)> = stages
            .iter()
            .flat_map(|s| {
                let name = match s.name().as_str() {
                    "vision" => "vision",
                    "grid_loc" => "grid_loc",
                    _ => "",
                };
                s.inputs().into_iter().map(move |t| (t.name, name))
            })
            .collect();
        let thumbnails = log::THUMBNAIL_PERIOD_NS;
        let rates: std::collections::BTreeMap<&str, f64> = cfg
            .rig
            .cameras
            .iter()
            .map(|c| (c.model.name.as_str(), c.rate))
            .collect();
        Some(SimCameras::new(&cfg, |name, topic| {
            let rate = rates.get(name).copied().unwrap_or(1.0);
            let taken = consumed
                .iter()
                .filter(|(t, _)| *t == topic.name)
                .map(|(_, stage)| match *stage {
                    "vision" => cfg.vision.every(rate),
                    "grid_loc" => cfg.grid_loc.every(rate),
                    _ => 1,
                })
                .chain(profile.records(topic).then_some(1))
                .min();
            let thumbs = profile.subscriptions().iter().any(|t| t.name == topic.name);
            Demand::of(rate, taken, thumbs.then_some(thumbnails))
        })?)
    } else {
        None
    };
    let mut world = SimWorld::new(&cfg, links, cameras)?;
    let clock = Arc::new(SimClock::new());
    let mut run = Run::start(
        &args,
        mode,
        clock.clone(),
        log_path,
        profile,
        log::Compression::parse(&cfg.mission.log_compression).context("mission.log_compression")?,
        vec![
            ("command", what.into()),
            ("seed", cfg.arena.seed.to_string()),
            ("config", cfg.to_toml()?),
        ],
    )?;
    run.spawn_all(stages)?;
    let mut source = run
        .graph
        .source("arena_sim", &world.outputs(), &world.inputs())?;
    let instance = run.instance.clone();
    if sitl {
        let l = &cfg.mavlink;
        tracing::info!(
            %instance, log = %run.log_path.display(),
            "SITL for {:.0} s: onboard link {} -> {}, ground station {} -> {} (e.g. `m7 fly --mavlink udp://:{}`)",
            cfg.mission.duration, l.sitl_onboard_bind, l.sitl_onboard_remote, l.sitl_gcs_bind, l.sitl_gcs_remote,
            l.sitl_onboard_remote.rsplit(':').next().unwrap_or("14540")
        );
    } else {
        tracing::info!(%instance, log = %run.log_path.display(), "simulating {:.0} s (attach with `m7 topics list --instance {instance}`)", cfg.mission.duration);
    }
    let total_ns = (cfg.mission.duration * 1e9).round() as u64;
    let pb = progress(total_ns);
    if sitl || args.quiet {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let wall = Instant::now();
    let mut sim_ns = 0;
    let mut interrupted = false;
    let mut failed: Option<StageError> = None;
    loop {
        let t = world.next_time_ns();
        if t > total_ns {
            break;
        }
        if stop.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        clock.set_ns(t);
        sim_ns = t;
        let rtf = if mode == Mode::Realtime {
            t as f32 * 1e-9 / wall.elapsed().as_secs_f32().max(1e-9)
        } else {
            f32::NAN
        };
        world.tick(&mut source, rtf)?;
        if let Err(e) = run.graph.settle() {
            failed = Some(e);
            break;
        }
        if world.crash().is_some() {
            break;
        }
        if mode == Mode::Realtime {
            let ahead = Duration::from_nanos(t).saturating_sub(wall.elapsed());
            std::thread::sleep(ahead);
            if let Some(e) = run.graph.failed_stage() {
                failed = Some(e);
                break;
            }
        }
        if world.ticks() % 200 == 1 {
            pb.set_position(t / 1_000_000);
            let sc = world.arena().score();
            pb.set_message(format!(
                "{:.1} s, {} over green, {} lost, {:?}",
                t as f64 * 1e-9,
                sc.over_green,
                sc.lost,
                world.autopilot().mode()
            ));
        }
    }
    pb.finish_and_clear();
    let mut outcome = world.outcome();
    outcome["seed"] = json!(cfg.arena.seed);
    let crash = world.crash().map(str::to_string);
    let summary = run.finish(
        &args,
        Some(source),
        sim_ns,
        interrupted,
        failed.as_ref(),
        outcome,
    )?;
    if let Some(e) = failed {
        return Err(anyhow::Error::from(e).context("the run stopped"));
    }
    Ok((summary, crash))
}

/// `m7 fly --mavlink URL`: the companion graph against an autopilot (PX4 on the vehicle, PX4
/// SITL or `m7 sitl`), in real time; ends at `mission.duration`, a second after the vehicle
/// landed and disarmed after a flight, or when a stage fails (then the offboard stream stops
/// with the graph, and PX4's offboard-loss failsafe takes over).
pub fn fly(url: Option<String>, args: RunArgs) -> Result<()> {
    let cfg = load_config(&args)?;
    let url = url.unwrap_or_else(|| cfg.mavlink.fly_url.clone());
    let endpoint: Endpoint = url.parse()?;
    let stop = stop_flag()?;
    let (profile, log_path) = log_identity(&args, &cfg, "fly")?;
    let transport = Transport::open(&endpoint)?;
    let describe = transport.describe();
    let clock = Arc::new(MonotonicClock::new());
    // The vehicle's cameras (cameras.toml [NAME.device]), opened before anything starts: a
    // camera that is absent or refuses its settings stops the flight before its log begins.
    let cameras = stack::camera_stage::CameraStage::new(&cfg, clock.clone()).context(
        "the cameras (cameras.toml [NAME.device]; `m7 cameras list` shows what is attached)",
    )?;
    if cameras.is_none() {
        tracing::info!(
            "no camera configured (cameras.toml has no [NAME.device] table): flying without cameras"
        );
    }
    let mut run = Run::start(
        &args,
        Mode::Realtime,
        clock.clone(),
        log_path,
        profile,
        log::Compression::parse(&cfg.mission.log_compression).context("mission.log_compression")?,
        vec![
            ("command", "fly".into()),
            ("mavlink", endpoint.to_string()),
            ("config", cfg.to_toml()?),
        ],
    )?;
    tracing::info!(instance = %run.instance, log = %run.log_path.display(), "companion stack on {} ({})", endpoint, describe);
    run.spawn_all(companion(&cfg, AutopilotLink::Transport(transport))?)?;
    if let Some(cams) = cameras {
        tracing::info!("cameras: {}", cams.names().join(", "));
        run.graph.spawn(Box::new(cams))?;
    }
    let mut source = run.graph.source("fly", &[], &[VEHICLE_STATUS.info])?;
    let total = Duration::from_secs_f64(cfg.mission.duration);
    let wall = Instant::now();
    let mut interrupted = false;
    let mut failed = None;
    let mut flew = false;
    let mut done_at: Option<Instant> = None;
    let mut inbox = bus::Inbox::default();
    loop {
        if stop.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        if let Some(e) = run.graph.failed_stage() {
            tracing::error!(
                "{e}: stopping the companion (PX4's offboard-loss failsafe takes over)"
            );
            failed = Some(e);
            break;
        }
        if wall.elapsed() >= total {
            break;
        }
        source.receive(&mut inbox)?;
        for s in inbox.messages(VEHICLE_STATUS) {
            flew |= s.armed == 1;
            if flew && s.armed == 0 && s.landed == 1 && done_at.is_none() {
                done_at = Some(Instant::now());
            }
        }
        inbox.clear();
        // Keep the link up a moment after the flight so the last telemetry reaches the log.
        if done_at.is_some_and(|t| t.elapsed() > Duration::from_secs(1)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let summary = run.finish(
        &args,
        Some(source),
        wall.elapsed().as_nanos() as u64,
        interrupted,
        failed.as_ref(),
        json!({"mavlink": endpoint.to_string(), "seed": cfg.arena.seed}),
    )?;
    let demo = summary
        .get("mission")
        .or_else(|| summary.get("demo_flight"))
        .cloned()
        .unwrap_or(Value::Null);
    println!(
        "flight: {}",
        if demo.is_null() {
            "not flown".to_string()
        } else {
            format!(
                "completed {}, phase {}, commands {}",
                demo["completed"], demo["phase"], demo["commands"]
            )
        }
    );
    if let Some(e) = failed {
        return Err(anyhow::Error::from(e).context("the flight stopped"));
    }
    if let Some(why) = demo["aborted"].as_str() {
        bail!("the flight stopped early: {why}");
    }
    Ok(())
}
