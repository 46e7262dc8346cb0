//! `m7 sim` (the arena, its simulated PX4 and the companion stack in one process, lockstep),
//! `m7 sitl` (the arena and its simulated PX4 alone, on PX4 SITL's UDP ports, in real time)
//! and `m7 fly` (the companion stack against a real or SITL autopilot).

use crate::RunArgs;
use crate::cameras::SimCameras;
use crate::config::Config;
use crate::demo::{DemoConfig, DemoReport, DemoStage};
use crate::run::{
    Finished, TRUTH_RATE, arena_config, default_log_path, finish, load_config, progress, recorder,
    stop_flag, wrap_up,
};
use crate::tracking::{SimDetectorStage, UkfStage};
use crate::traj_stage::{self, TrajStage};
use anyhow::{Context, Result, bail};
use arena_sim::autopilot::Sensors;
use arena_sim::{Arena, Autopilot, LinkKind};
use bus::{Graph, Inbox, Mode, MonotonicClock, SimClock};
use log::Profile;
use mavlink_link::{Endpoint, LinkConfig, LinkStage, Transport};
use msgs::topics::*;
use msgs::{Header, MavlinkFrame, event_kind};
use serde_json::json;
use std::net::UdpSocket;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The component id of the simulated autopilot (`MAV_COMP_ID_AUTOPILOT1`).
const AUTOPILOT_COMPONENT: u8 = 1;

fn link_config(cfg: &Config, publish_sensors: bool) -> LinkConfig {
    let l = &cfg.mavlink;
    LinkConfig {
        system_id: l.system_id,
        component_id: l.component_id,
        target_system: l.target_system,
        target_component: l.target_component,
        heartbeat_period: l.heartbeat_period,
        setpoint_rate: l.setpoint_rate,
        setpoint_stale: l.setpoint_stale,
        offboard_prestream: l.offboard_prestream,
        link_timeout: l.link_timeout,
        command_timeout: l.command_timeout,
        command_retries: l.command_retries,
        publish_sensors,
        status_period: 1.0 / cfg.mission.status_rate,
    }
}

fn demo_config(cfg: &Config) -> DemoConfig {
    let f = &cfg.mission.flight;
    let c = (cfg.arena.size / 2.0) as f32;
    DemoConfig {
        altitude: f.altitude as f32,
        centre: [c, c],
        half_side: f.half_side as f32,
        acceptance: f.acceptance_radius as f32,
        hover: f.hover as f32,
    }
}

fn report_json(r: &Option<Arc<Mutex<DemoReport>>>) -> serde_json::Value {
    match r {
        None => serde_json::Value::Null,
        Some(r) => {
            let r = r.lock().unwrap_or_else(|p| p.into_inner());
            json!({
                "phase": r.phase,
                "completed": r.completed,
                "aborted": r.aborted,
                "commands": r.commands,
                "finished_at_s": r.finished_at,
            })
        }
    }
}

/// The bus instance, log profile and log path of a run (`what`: `sim`, `sitl`, `fly`).
fn run_identity(args: &RunArgs, cfg: &Config, what: &str) -> Result<(String, Profile, PathBuf)> {
    let instance = args
        .instance
        .clone()
        .unwrap_or_else(|| format!("m7-{}", std::process::id()));
    let profile = Profile::parse(&cfg.mission.log_profile).context("mission.log_profile")?;
    let log_path = args
        .log
        .clone()
        .unwrap_or_else(|| default_log_path(cfg.arena.seed, what));
    Ok((instance, profile, log_path))
}

/// How the simulated autopilot talks.
enum Links {
    /// `m7 sim`: the companion in process, over the bus.
    Pipe,
    /// `m7 sitl`: onboard and ground-station UDP links as PX4 SITL.
    Udp {
        onboard: (String, String),
        gcs: (String, String),
    },
}

fn udp_link(bind: &str, remote: &str, what: &str) -> Result<Transport> {
    let socket = UdpSocket::bind(bind).with_context(|| {
        format!("cannot bind the {what} link to {bind} (is another PX4 SITL or `m7 sitl` running? change it with --set mavlink.sitl_{what}_bind=IP:PORT)")
    })?;
    socket
        .connect(remote)
        .with_context(|| format!("cannot aim the {what} link at {remote}"))?;
    Ok(Transport::udp(socket, false)?)
}

/// `m7 sim`: lockstep, with the companion stack (`mavlink_link` and the demonstration flight)
/// talking MAVLink to the simulated autopilot over the bus.
pub fn sim(args: RunArgs) -> Result<()> {
    let cfg = load_config(&args)?;
    world(args, cfg, Links::Pipe)
}

/// `m7 sitl`: the simulated world and autopilot only, in real time, on UDP (PX4 SITL's ports
/// by default); connect `m7 fly`, MAVSDK, pymavlink or QGroundControl.
pub fn sitl(mut args: RunArgs) -> Result<()> {
    let cfg = load_config(&args)?;
    args.realtime = true;
    let l = &cfg.mavlink;
    let links = Links::Udp {
        onboard: (l.sitl_onboard_bind.clone(), l.sitl_onboard_remote.clone()),
        gcs: (l.sitl_gcs_bind.clone(), l.sitl_gcs_remote.clone()),
    };
    world(args, cfg, links)
}

fn world(args: RunArgs, cfg: Config, links: Links) -> Result<()> {
    let stop = stop_flag()?;
    let seed = cfg.arena.seed;
    let sitl = matches!(links, Links::Udp { .. });
    let what = if sitl { "sitl" } else { "sim" };
    let (instance, profile, log_path) = run_identity(&args, &cfg, what)?;
    let mode = if args.realtime {
        Mode::Realtime
    } else {
        Mode::Lockstep
    };
    // The autopilot's links first: a port in use is the likeliest error.
    let (mut ap_links, kinds) = match &links {
        Links::Pipe => (
            vec![Transport::pipe(
                cfg.vehicle.autopilot.system_id,
                AUTOPILOT_COMPONENT,
            )],
            vec![LinkKind::Onboard],
        ),
        Links::Udp { onboard, gcs } => (
            vec![
                udp_link(&onboard.0, &onboard.1, "onboard")?,
                udp_link(&gcs.0, &gcs.1, "gcs")?,
            ],
            vec![LinkKind::Onboard, LinkKind::Gcs],
        ),
    };
    // Cameras: rendered in lockstep by `m7 sim` unless --no-render or [render] enabled = false;
    // `m7 sitl` runs in real time for MAVLink peers and never renders.
    // Before the log and the bus: a missing adapter leaves nothing behind.
    let mut cameras = if !sitl && cfg.render.enabled && !args.no_render {
        Some(SimCameras::new(&cfg)?)
    } else {
        None
    };
    let clock = Arc::new(SimClock::new());
    let mut graph = Graph::new(&instance, mode, clock.clone())?;
    let rec = recorder(
        &mut graph,
        &log_path,
        profile,
        cfg.mission.log_compress,
        vec![
            ("command", what.into()),
            ("seed", seed.to_string()),
            ("instance", instance.clone()),
            ("config", cfg.to_toml()?),
        ],
    )?;
    let mut demo = None;
    let mut traj = None;
    if !sitl {
        graph.spawn(Box::new(LinkStage::new(
            link_config(&cfg, false),
            Transport::pipe(cfg.mavlink.system_id, cfg.mavlink.component_id),
        )))?;
        if cfg.mission.flight.enabled {
            let (stage, report) = DemoStage::new(demo_config(&cfg));
            graph.spawn(Box::new(stage))?;
            demo = Some(report);
            let (stage, report) = TrajStage::new(&cfg)?;
            graph.spawn(Box::new(stage))?;
            traj = Some(report);
        }
        // Tracking: the stand-in detector (until `vision`) and the tracker.
        graph.spawn(Box::new(SimDetectorStage::new(&cfg.rig, seed)))?;
        graph.spawn(Box::new(UkfStage::new(&cfg.rig)))?;
    }
    let mut outputs = vec![CLOCK.info, IMU.info, RANGE.info, TRUTH.info, EVENTS.info];
    let mut inputs = vec![];
    if !sitl {
        outputs.push(MAVLINK_FROM_AUTOPILOT.info);
        inputs.push(MAVLINK_TO_AUTOPILOT.info);
    }
    if let Some(c) = &cameras {
        outputs.extend(c.topics());
    }
    let mut source = graph.source("arena_sim", &outputs, &inputs)?;
    let dt_ns = (1e9 / cfg.mission.tick_rate).round() as u64;
    let mut arena = Arena::new(arena_config(&cfg, dt_ns)?);
    let mut ap = Autopilot::new(
        cfg.vehicle.autopilot.clone(),
        &cfg.vehicle,
        cfg.arena.size,
        &kinds,
    );
    let mut sensors = Sensors::default();
    match &links {
        Links::Pipe => {
            tracing::info!(%instance, log = %log_path.display(), "simulating {:.0} s (attach with `m7 topics list --instance {instance}`)", cfg.mission.duration)
        }
        Links::Udp { onboard, gcs } => tracing::info!(
            %instance, log = %log_path.display(),
            "SITL for {:.0} s: onboard link {} -> {}, ground station {} -> {} (e.g. `m7 fly --mavlink udp://:{}`)",
            cfg.mission.duration, onboard.0, onboard.1, gcs.0, gcs.1,
            onboard.1.rsplit(':').next().unwrap_or("14540")
        ),
    }
    let truth_every = (cfg.mission.tick_rate / TRUTH_RATE).round().max(1.0) as u64;
    let total_ns = (cfg.mission.duration * 1e9).round() as u64;
    let pb = progress(total_ns);
    if sitl {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let wall = Instant::now();
    let mut inbox = Inbox::default();
    let mut sim_ns = 0;
    let mut interrupted = false;
    let mut crash: Option<String> = None;
    let mut tick = 0u64;
    loop {
        let t = tick * dt_ns;
        if t > total_ns {
            break;
        }
        if stop.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        clock.set_ns(t);
        sim_ns = t;
        // MAVLink in: frames the companion sent during the previous tick.
        source.receive(&mut inbox)?;
        for r in &inbox {
            if let Some(f) = r.get(MAVLINK_TO_AUTOPILOT)
                && let Some(p) = ap_links[0].as_pipe()
            {
                p.push(f.data());
            }
        }
        inbox.clear();
        for (i, l) in ap_links.iter_mut().enumerate() {
            while let Some((h, m)) = l.try_recv()? {
                ap.handle_message(i, &h, &m);
            }
        }
        let step = if tick > 0 {
            arena.step()
        } else {
            Default::default()
        };
        debug_assert_eq!(arena.time_ns(), t);
        if let Some(truth) = arena.drone_truth() {
            sensors = Sensors::from_sim(&truth, step.imu.as_ref(), step.range.as_ref(), &sensors);
            let (commands, armed) = ap.step(t, &sensors);
            arena.set_armed(armed);
            arena.set_motor_commands(commands);
        }
        for (i, l) in ap_links.iter_mut().enumerate() {
            for m in ap.take_outgoing(i) {
                l.send(cfg.vehicle.autopilot.system_id, AUTOPILOT_COMPONENT, &m)?;
            }
            if let Some(p) = l.as_pipe() {
                for bytes in p.take_outgoing() {
                    source
                        .outbox()
                        .publish(MAVLINK_FROM_AUTOPILOT, &MavlinkFrame::new(t, &bytes))?;
                }
            }
        }
        if let Some(imu) = &step.imu {
            source.outbox().publish(IMU, imu)?;
        }
        if let Some(range) = &step.range {
            source.outbox().publish(RANGE, range)?;
        }
        let rtf = if mode == Mode::Realtime {
            t as f32 * 1e-9 / wall.elapsed().as_secs_f32().max(1e-9)
        } else {
            f32::NAN
        };
        let header = Header {
            stamp_ns: t,
            ..Default::default()
        };
        source.outbox().publish(
            CLOCK,
            &msgs::Clock {
                header,
                tick,
                real_time_factor: rtf,
                reserved: 0,
            },
        )?;
        for e in arena.events_messages(&step.events) {
            source.outbox().publish(EVENTS, &e)?;
        }
        if tick.is_multiple_of(truth_every) {
            source.outbox().publish(TRUTH, &arena.truth())?;
        }
        if let Some(c) = &mut cameras {
            c.tick(t, &arena, source.outbox())?;
        }
        if let Some(e) = step.events.iter().find(|e| e.kind == event_kind::CRASH) {
            crash = Some(format!(
                "the drone hit obstacle {} (robot or pole) at ({:.2}, {:.2}) m, t = {:.3} s",
                e.robot_id,
                e.position[0],
                e.position[1],
                t as f64 * 1e-9
            ));
        }
        graph.settle()?;
        if crash.is_some() {
            break;
        }
        if mode == Mode::Realtime {
            let ahead = Duration::from_nanos(t).saturating_sub(wall.elapsed());
            std::thread::sleep(ahead);
            if graph.any_stage_exited() {
                break;
            }
        }
        if tick.is_multiple_of(200) {
            pb.set_position(t / 1_000_000);
            let sc = arena.score();
            pb.set_message(format!(
                "{:.1} s, {} over green, {} lost, {:?}",
                t as f64 * 1e-9,
                sc.over_green,
                sc.lost,
                ap.mode()
            ));
        }
        tick += 1;
    }
    pb.finish_and_clear();
    let (stages, recording) = wrap_up(graph, source, &rec)?;
    let sc = arena.score();
    let fl = ap.flight_log();
    let flight = json!({
        "took_off": fl.took_off,
        "landed": fl.landed,
        "max_altitude_m": fl.max_altitude,
        "flight_seconds": fl.flight_seconds,
        "failsafes": fl.failsafes,
        "modes": fl.modes.iter().map(|(t, m)| json!({"t": t, "mode": m})).collect::<Vec<_>>(),
        "demo_flight": report_json(&demo),
        "traj": traj_stage::report_json(&traj),
    });
    println!(
        "flight: took off {}, landed {}, max altitude {:.2} m, {:.1} s in the air, failsafes {:?}",
        fl.took_off, fl.landed, fl.max_altitude, fl.flight_seconds, fl.failsafes
    );
    if let Some(t) = &traj {
        let t = t.lock().unwrap_or_else(|p| p.into_inner());
        println!(
            "traj: {} plans ({} failed), tracking error RMS {:.3} m, max {:.3} m (reference vs the autopilot's estimate)",
            t.plans, t.plan_failures, t.tracking_rms_m, t.tracking_max_m
        );
    }
    let mut extra = json!({
        "ticks": tick,
        "rendered": cameras.is_some(),
        "camera_frames": cameras.as_ref().map(|c| {
            c.topics().zip(&c.frames).map(|(t, n)| (t.name.to_string(), json!(n))).collect::<serde_json::Map<_, _>>()
        }),
        "render_adapter": cameras.as_ref().map(|c| c.adapter().to_string()),
        "targets_over_green": sc.over_green,
        "targets_lost": sc.lost,
        "targets_remaining": arena.targets_remaining(),
        "top_touches": sc.top_touches,
        "blocks": sc.blocks,
        "drone_crashed": sc.crashes > 0,
        "crash": crash,
    });
    if let (Some(e), Some(f)) = (extra.as_object_mut(), flight.as_object()) {
        for (k, v) in f {
            e.insert(k.clone(), v.clone());
        }
    }
    finish(
        &args,
        &instance,
        mode,
        Finished {
            log_path,
            seed,
            sim_ns,
            wall: wall.elapsed(),
            interrupted,
            recording,
            stages,
            extra,
        },
    )?;
    if let Some(c) = crash {
        bail!("the run failed: {c}; the log is complete up to the crash");
    }
    Ok(())
}

/// `m7 fly --mavlink URL`: the companion stack against an autopilot (PX4 on the vehicle, PX4
/// SITL or `m7 sitl`), in real time; ends when the demonstration flight has finished.
pub fn fly(url: Option<String>, args: RunArgs) -> Result<()> {
    let cfg = load_config(&args)?;
    let url = url.unwrap_or_else(|| cfg.mavlink.fly_url.clone());
    let endpoint: Endpoint = url.parse()?;
    let stop = stop_flag()?;
    let (instance, profile, log_path) = run_identity(&args, &cfg, "fly")?;
    let transport = Transport::open(&endpoint)?;
    let clock = Arc::new(MonotonicClock::new());
    let mut graph = Graph::new(&instance, Mode::Realtime, clock.clone())?;
    let rec = recorder(
        &mut graph,
        &log_path,
        profile,
        cfg.mission.log_compress,
        vec![
            ("command", "fly".into()),
            ("mavlink", endpoint.to_string()),
            ("instance", instance.clone()),
            ("config", cfg.to_toml()?),
        ],
    )?;
    tracing::info!(%instance, log = %log_path.display(), "companion stack on {} ({})", endpoint, transport.describe());
    graph.spawn(Box::new(LinkStage::new(link_config(&cfg, true), transport)))?;
    let mut demo = None;
    let mut traj = None;
    if cfg.mission.flight.enabled {
        let (stage, report) = DemoStage::new(demo_config(&cfg));
        graph.spawn(Box::new(stage))?;
        demo = Some(report);
        let (stage, report) = TrajStage::new(&cfg)?;
        graph.spawn(Box::new(stage))?;
        traj = Some(report);
    } else {
        tracing::warn!("mission.flight.enabled = false: only the link runs (telemetry to the log)");
    }
    let mut source = graph.source("clock", &[CLOCK.info], &[])?;
    let period = Duration::from_secs_f64(1.0 / cfg.mission.tick_rate);
    let total = Duration::from_secs_f64(cfg.mission.duration);
    let wall = Instant::now();
    let mut tick = 0u64;
    let mut interrupted = false;
    let mut done_at: Option<Instant> = None;
    loop {
        if stop.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        if wall.elapsed() >= total || graph.any_stage_exited() {
            break;
        }
        let now = bus::Clock::now_ns(&*clock);
        source.outbox().publish(
            CLOCK,
            &msgs::Clock {
                header: Header {
                    stamp_ns: now,
                    ..Default::default()
                },
                tick,
                real_time_factor: 1.0,
                reserved: 0,
            },
        )?;
        let finished = demo.as_ref().is_some_and(|d| {
            let r = d.lock().unwrap_or_else(|p| p.into_inner());
            r.completed || r.aborted.is_some()
        });
        if finished && done_at.is_none() {
            done_at = Some(Instant::now());
        }
        // Keep the link up a moment after the flight so the last telemetry reaches the log.
        if done_at.is_some_and(|t| t.elapsed() > Duration::from_secs(1)) {
            break;
        }
        tick += 1;
        let next = period * tick as u32;
        std::thread::sleep(next.saturating_sub(wall.elapsed()));
    }
    let (stages, recording) = wrap_up(graph, source, &rec)?;
    let report = report_json(&demo);
    let failed = report["aborted"].as_str().map(str::to_string);
    println!(
        "flight: {}",
        if report.is_null() {
            "not flown".to_string()
        } else {
            format!(
                "completed {}, phase {}, commands {}",
                report["completed"], report["phase"], report["commands"]
            )
        }
    );
    finish(
        &args,
        &instance,
        Mode::Realtime,
        Finished {
            log_path,
            seed: cfg.arena.seed,
            sim_ns: wall.elapsed().as_nanos() as u64,
            wall: wall.elapsed(),
            interrupted,
            recording,
            stages,
            extra: json!({"mavlink": endpoint.to_string(), "demo_flight": report, "traj": traj_stage::report_json(&traj)}),
        },
    )?;
    if let Some(why) = failed {
        bail!("the flight stopped early: {why}");
    }
    Ok(())
}
