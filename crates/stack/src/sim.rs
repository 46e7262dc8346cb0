//! The simulator as the companion graph's source (`m7 sim`) or alone on UDP (`m7 sitl`): the
//! arena, its PX4-like autopilot and the autopilot's MAVLink links, the rendered cameras, and
//! until `vision` exists the stand-in detector ([`SimDetector`]) that turns the simulator's
//! truth into `targets` and `obstacles` (a stand-in for cameras plus vision, so it is part of
//! the simulator: no companion stage reads truth).
//!
//! [`SimWorld::tick`] advances the world by one tick and publishes everything stamped at that
//! tick: `clock`, `imu`, `range`, the autopilot's MAVLink bytes (`mavlink/from_autopilot`),
//! `events`, and at 50 Hz `truth` and (with the detector) `targets`/`obstacles`, and camera
//! frames. These, with their stamps, are the boundary `m7 replay` re-publishes.

use crate::cameras::SimCameras;
use crate::config::Config;
use crate::tracking::{detection_cameras, footprint};
use anyhow::{Context, Result};
use arena_sim::autopilot::Sensors;
use arena_sim::{Arena, ArenaConfig, Autopilot, LinkKind};
use bus::{Inbox, Source};
use mavlink_link::Transport;
use msgs::topics::*;
use msgs::{
    Header, MavlinkFrame, ObstacleDetection, Obstacles, RobotTrack, TargetDetection, Targets,
    TopicInfo, Tracks, Truth, color, event_kind, robot_kind, robot_mode,
};
use rand::SeedableRng;
use serde_json::json;
use std::net::UdpSocket;
use ukf::eval::DetectionModel;
use ukf::footprint::FootprintModel;
use ukf::tracker::{Class, Detection};

/// The component id of the simulated autopilot (`MAV_COMP_ID_AUTOPILOT1`).
pub const AUTOPILOT_COMPONENT: u8 = 1;

/// Rate of the `truth` topic `[Hz]`.
pub const TRUTH_RATE: f64 = 50.0;

/// The arena's parameters from the configuration, at a tick of `tick_ns`.
pub fn arena_config(cfg: &Config, tick_ns: u64) -> Result<ArenaConfig> {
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
        drone_start: a.launch_position(),
        vehicle: v.clone(),
        engage_all: false,
    })
}

/// The lockstep tick of the configuration `[ns]`.
pub fn tick_ns(cfg: &Config) -> u64 {
    (1e9 / cfg.mission.tick_rate).round() as u64
}

/// A UDP link of the autopilot bound to `bind`, sending to `remote`.
pub fn udp_link(bind: &str, remote: &str, what: &str) -> Result<Transport> {
    let socket = UdpSocket::bind(bind).with_context(|| {
        format!("cannot bind the {what} link to {bind} (is another PX4 SITL or `m7 sitl` running? change it with --set mavlink.sitl_{what}_bind=IP:PORT)")
    })?;
    socket
        .connect(remote)
        .with_context(|| format!("cannot aim the {what} link at {remote}"))?;
    Ok(Transport::udp(socket, false)?)
}

/// How the simulated autopilot talks.
pub enum AutopilotLinks {
    /// `m7 sim`: the companion in process, over the bus, and optionally a ground station on UDP
    /// (`m7 sim --realtime`, as PX4 SITL's 18570 → 14550).
    Bus {
        /// The ground-station link.
        gcs: Option<Transport>,
    },
    /// `m7 sitl`: onboard and ground-station UDP links as PX4 SITL.
    Udp {
        /// The onboard (companion) link.
        onboard: Transport,
        /// The ground-station link.
        gcs: Transport,
    },
}

/// The stand-in detector of `m7 sim` without rendering (`vision.detections = "model"`): the
/// documented detection model of `ukf::eval` applied to the simulator's truth on the first
/// truth message (50 Hz) at or after each frame time of `vision.rate` (10 Hz: every fifth truth
/// message), with the footprints vision has: plates inside the floor footprint of
/// `vision.toml`'s colour cameras, obstacles inside the stereo pair's (`tracking`'s
/// obstacle footprint), at the drone's true pose; each class with the probability, noise and
/// false alarms of `vision.toml [model]` (calibrated to vision's measured figures).
pub struct SimDetector {
    plates: DetectionModel,
    obstacles: DetectionModel,
    footprint: FootprintModel,
    obstacle_footprint: FootprintModel,
    /// Poles in the colour cameras (`vision.oblique`): their model and footprint.
    oblique: Option<(DetectionModel, FootprintModel)>,
    rng: rand_pcg::Pcg64Mcg,
    next_ns: u64,
    frame: u64,
}

impl SimDetector {
    /// Detections seeded from the run's seed.
    pub fn new(cfg: &Config) -> Self {
        let m = &cfg.vision.model;
        // At vision's rate, as rendered runs see detections.
        let base = DetectionModel {
            rate: if cfg.vision.rate > 0.0 {
                cfg.vision.rate
            } else {
                30.0
            },
            ..DetectionModel::default()
        };
        // The model draws a false alarm's class uniformly from three: a third are obstacles.
        let plates = DetectionModel {
            probability: m.plate_probability,
            sigma: m.plate_sigma,
            false_alarms: m.plate_false_alarms * 1.5,
            max_range: m.plate_max_range,
            ..base.clone()
        };
        let obstacles = DetectionModel {
            probability: m.obstacle_probability,
            sigma: m.obstacle_sigma,
            false_alarms: m.obstacle_false_alarms * 3.0,
            max_range: m.obstacle_max_range,
            ..base
        };
        SimDetector {
            footprint: plates.footprint_model(&detection_cameras(cfg)),
            obstacle_footprint: crate::tracking::obstacle_footprint_of(
                &cfg.rig
                    .get("stereo_left")
                    .filter(|_| cfg.vision.obstacles)
                    .map(|c| vec![c.model.clone()])
                    .unwrap_or_default(),
                m.obstacle_max_range,
            ),
            oblique: (cfg.vision.obstacles && cfg.vision.oblique.enabled).then(|| {
                (
                    DetectionModel {
                        probability: m.oblique_probability,
                        sigma: m.oblique_sigma,
                        false_alarms: 0.0,
                        max_range: m.obstacle_max_range,
                        ..obstacles.clone()
                    },
                    crate::tracking::obstacle_footprint_of(
                        &detection_cameras(cfg),
                        m.obstacle_max_range,
                    ),
                )
            }),
            plates,
            obstacles,
            rng: rand_pcg::Pcg64Mcg::seed_from_u64(cfg.arena.seed ^ 0x7669_7369_6f6e),
            next_ns: 0,
            frame: 0,
        }
    }

    /// The frame due at `truth`'s time, if one is: the first truth message at or after each
    /// frame time of the detection model's rate.
    pub fn on_truth(&mut self, truth: &Truth) -> Option<(Targets, Obstacles)> {
        if truth.header.stamp_ns < self.next_ns {
            return None;
        }
        self.frame += 1;
        self.next_ns = (self.frame as f64 * 1e9 / self.plates.rate).round() as u64;
        Some(self.detect(truth))
    }

    fn detect(&mut self, truth: &Truth) -> (Targets, Obstacles) {
        let d = &truth.drone;
        let fp = footprint(&self.footprint, d.position, d.orientation);
        let fo = footprint(&self.obstacle_footprint, d.position, d.orientation);
        let (mut dets, _) = self.plates.detect(truth, &fp, &mut self.rng);
        dets.retain(|d| d.class != Class::Obstacle);
        let (mut obs, _) = self.obstacles.detect(truth, &fo, &mut self.rng);
        obs.retain(|d| d.class == Class::Obstacle);
        if let Some((model, fm)) = &self.oblique {
            let f = footprint(fm, d.position, d.orientation);
            let (o, _) = model.detect(truth, &f, &mut self.rng);
            obs.extend(o.into_iter().filter(|d| d.class == Class::Obstacle));
            // One pole seen by both: one detection, the better one (vision merges the same way).
            let trace = |d: &Detection| d.covariance[0] + d.covariance[3];
            obs.sort_by(|a, b| trace(a).total_cmp(&trace(b)));
            let mut kept: Vec<Detection> = Vec::new();
            for o in obs {
                if kept.iter().all(|k| {
                    (k.position[0] - o.position[0]).hypot(k.position[1] - o.position[1])
                        > crate::vision_stage::POLE_MERGE_RADIUS
                }) {
                    kept.push(o);
                }
            }
            obs = kept;
        }
        dets.extend(obs);
        let header = Header {
            stamp_ns: truth.header.stamp_ns,
            ..Default::default()
        };
        let mut targets = Targets {
            header,
            ..Default::default()
        };
        let mut obstacles = Obstacles {
            header,
            ..Default::default()
        };
        for det in &dets {
            let cov = det.covariance.map(|v| v as f32);
            let (x, y) = (det.position[0] as f32, det.position[1] as f32);
            match det.class {
                Class::Obstacle => {
                    let n = obstacles.count as usize;
                    if n < obstacles.detections.len() {
                        obstacles.detections[n] = ObstacleDetection {
                            position: [x, y, 0.0],
                            radius: arena_sim::world::ROBOT_RADIUS,
                            height: f32::NAN,
                            position_covariance: cov,
                            points: 0,
                        };
                        obstacles.count += 1;
                    }
                }
                class => {
                    let n = targets.count as usize;
                    if n < targets.detections.len() {
                        targets.detections[n] = TargetDetection {
                            position: [x, y, self.plates.plate_height as f32],
                            heading: f32::NAN,
                            position_covariance: cov,
                            pixel: [f32::NAN; 2],
                            color: if class == Class::Red {
                                color::RED
                            } else {
                                color::GREEN
                            },
                            camera_id: u32::MAX,
                            confidence: 1.0,
                            reserved: 0,
                        };
                        targets.count += 1;
                    }
                }
            }
        }
        (targets, obstacles)
    }
}

/// The simulated world of one run.
pub struct SimWorld {
    arena: Arena,
    autopilot: Autopilot,
    links: Vec<Transport>,
    /// `links[0]` is the in-process pipe to the bus.
    bus_link: bool,
    cameras: Option<SimCameras>,
    detector: Option<SimDetector>,
    sensors: Sensors,
    system_id: u8,
    tick: u64,
    tick_ns: u64,
    truth_every: u64,
    crash: Option<String>,
    inbox: Inbox,
    /// Publish the truth as `tracks` (perfect information) instead of detections.
    perfect_info: bool,
    /// Game times of the targets scored and lost `[s]`.
    scored_at: Vec<f64>,
    lost_at: Vec<f64>,
}

/// Perfect information: the simulator's truth as a `tracks` message (ids are the robots',
/// covariances 1e-6, the firmware's mode with probability 1, seen now, the true timer phase).
pub fn truth_tracks(truth: &Truth) -> Tracks {
    let mut m = Tracks {
        header: Header {
            stamp_ns: truth.header.stamp_ns,
            ..Default::default()
        },
        timer_phase: f32::NAN,
        timer_phase_variance: f32::INFINITY,
        ..Default::default()
    };
    let n = (truth.robot_count as usize).min(truth.robots.len());
    for r in &truth.robots[..n] {
        if r.kind == robot_kind::TARGET && m.timer_phase.is_nan() {
            m.timer_phase = r.timer_phase;
            m.timer_phase_variance = 1e-6;
        }
        let mut probs = [0.0f32; robot_mode::COUNT];
        probs[(r.mode as usize).min(robot_mode::COUNT - 1)] = 1.0;
        let k = m.count as usize;
        m.tracks[k] = RobotTrack {
            id: r.id,
            kind: r.kind,
            color: r.color,
            components: 1,
            position: [r.position[0], r.position[1]],
            heading: r.heading,
            speed: r.velocity[0].hypot(r.velocity[1]),
            covariance: [1e-6, 0.0, 0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, 1e-6],
            mode_probabilities: probs,
            time_in_mode: r.time_in_mode,
            reserved: 0,
            last_seen_ns: truth.header.stamp_ns,
        };
        m.count += 1;
    }
    m
}

impl SimWorld {
    /// The world of `cfg` with the autopilot on `links`; `cameras` renders the rig.
    pub fn new(cfg: &Config, links: AutopilotLinks, cameras: Option<SimCameras>) -> Result<Self> {
        let ap_id = cfg.vehicle.autopilot.system_id;
        let (links, kinds, bus_link) = match links {
            AutopilotLinks::Bus { gcs } => {
                let mut l = vec![Transport::pipe(ap_id, AUTOPILOT_COMPONENT)];
                let mut k = vec![LinkKind::Onboard];
                if let Some(g) = gcs {
                    l.push(g);
                    k.push(LinkKind::Gcs);
                }
                (l, k, true)
            }
            AutopilotLinks::Udp { onboard, gcs } => (
                vec![onboard, gcs],
                vec![LinkKind::Onboard, LinkKind::Gcs],
                false,
            ),
        };
        let tick_ns = tick_ns(cfg);
        Ok(SimWorld {
            arena: Arena::new(arena_config(cfg, tick_ns)?),
            autopilot: Autopilot::new(
                cfg.vehicle.autopilot.clone(),
                &cfg.vehicle,
                cfg.arena.size,
                &kinds,
            ),
            links,
            bus_link,
            cameras,
            detector: (bus_link && !cfg.mission.tracking.perfect_info && !cfg.vision.runs())
                .then(|| SimDetector::new(cfg)),
            sensors: Sensors::default(),
            system_id: ap_id,
            tick: 0,
            tick_ns,
            truth_every: (cfg.mission.tick_rate / TRUTH_RATE).round().max(1.0) as u64,
            crash: None,
            inbox: Inbox::default(),
            perfect_info: bus_link && cfg.mission.tracking.perfect_info,
            scored_at: Vec::new(),
            lost_at: Vec::new(),
        })
    }

    /// What the world publishes.
    pub fn outputs(&self) -> Vec<&'static TopicInfo> {
        let mut v = vec![CLOCK.info, IMU.info, RANGE.info, TRUTH.info, EVENTS.info];
        if self.perfect_info {
            v.extend([MAVLINK_FROM_AUTOPILOT.info, TRACKS.info]);
        } else if self.bus_link {
            v.push(MAVLINK_FROM_AUTOPILOT.info);
            if self.detector.is_some() {
                v.extend([TARGETS.info, OBSTACLES.info]);
            }
        }
        if let Some(c) = &self.cameras {
            v.extend(c.topics());
        }
        v
    }

    /// What the world reads (the companion's MAVLink bytes).
    pub fn inputs(&self) -> Vec<&'static TopicInfo> {
        if self.bus_link {
            vec![MAVLINK_TO_AUTOPILOT.info]
        } else {
            vec![]
        }
    }

    /// The time of the next tick `[ns]`.
    pub fn next_time_ns(&self) -> u64 {
        self.tick * self.tick_ns
    }

    /// Ticks run.
    pub fn ticks(&self) -> u64 {
        self.tick
    }

    /// The crash that ended the run, if one did.
    pub fn crash(&self) -> Option<&str> {
        self.crash.as_deref()
    }

    /// The arena.
    pub fn arena(&self) -> &Arena {
        &self.arena
    }

    /// The autopilot.
    pub fn autopilot(&self) -> &Autopilot {
        &self.autopilot
    }

    /// The cameras, when rendering.
    pub fn cameras(&self) -> Option<&SimCameras> {
        self.cameras.as_ref()
    }

    /// One tick at [`SimWorld::next_time_ns`] (the graph's clock must already show it): the
    /// companion's MAVLink in, physics, autopilot, and everything stamped at the tick out.
    /// `real_time_factor` goes into `clock` (NaN in lockstep).
    pub fn tick(&mut self, source: &mut Source, real_time_factor: f32) -> Result<()> {
        let t = self.next_time_ns();
        // MAVLink in: frames the companion sent during the previous tick.
        source.receive(&mut self.inbox)?;
        for r in &self.inbox {
            if let Some(f) = r.get(MAVLINK_TO_AUTOPILOT)
                && let Some(p) = self.links[0].as_pipe()
            {
                p.push(f.data());
            }
        }
        self.inbox.clear();
        for (i, l) in self.links.iter_mut().enumerate() {
            while let Some((h, m)) = l.try_recv()? {
                self.autopilot.handle_message(i, &h, &m);
            }
        }
        let step = if self.tick > 0 {
            self.arena.step()
        } else {
            Default::default()
        };
        debug_assert_eq!(self.arena.time_ns(), t);
        if let Some(truth) = self.arena.drone_truth() {
            self.sensors = Sensors::from_sim(
                &truth,
                step.imu.as_ref(),
                step.range.as_ref(),
                &self.sensors,
            );
            let (commands, armed) = self.autopilot.step(t, &self.sensors);
            self.arena.set_armed(armed);
            self.arena.set_motor_commands(commands);
        }
        let out = source.outbox();
        for (i, l) in self.links.iter_mut().enumerate() {
            for m in self.autopilot.take_outgoing(i) {
                l.send(self.system_id, AUTOPILOT_COMPONENT, &m)?;
            }
            if let Some(p) = l.as_pipe() {
                for bytes in p.take_outgoing() {
                    out.publish(MAVLINK_FROM_AUTOPILOT, &MavlinkFrame::new(t, &bytes))?;
                }
            }
        }
        if let Some(imu) = &step.imu {
            out.publish(IMU, imu)?;
        }
        if let Some(range) = &step.range {
            out.publish(RANGE, range)?;
        }
        let header = Header {
            stamp_ns: t,
            ..Default::default()
        };
        out.publish(
            CLOCK,
            &msgs::Clock {
                header,
                tick: self.tick,
                real_time_factor,
                reserved: 0,
            },
        )?;
        for e in self.arena.events_messages(&step.events) {
            out.publish(EVENTS, &e)?;
        }
        for e in &step.events {
            match e.kind {
                event_kind::SCORED => self.scored_at.push(e.stamp_ns as f64 * 1e-9),
                event_kind::LOST if e.robot_id < msgs::MAX_TARGETS as u32 => {
                    self.lost_at.push(e.stamp_ns as f64 * 1e-9)
                }
                _ => {}
            }
        }
        if self.tick.is_multiple_of(self.truth_every) {
            let truth = self.arena.truth();
            out.publish(TRUTH, &truth)?;
            if self.perfect_info {
                out.publish(TRACKS, &truth_tracks(&truth))?;
            }
            if let Some(d) = &mut self.detector
                && let Some((targets, obstacles)) = d.on_truth(&truth)
            {
                out.publish(TARGETS, &targets)?;
                out.publish(OBSTACLES, &obstacles)?;
            }
        }
        if let Some(c) = &mut self.cameras {
            c.tick(t, &self.arena, out)?;
        }
        if let Some(e) = step.events.iter().find(|e| e.kind == event_kind::CRASH) {
            self.crash = Some(format!(
                "the drone hit obstacle {} (robot or pole) at ({:.2}, {:.2}) m, t = {:.3} s",
                e.robot_id,
                e.position[0],
                e.position[1],
                t as f64 * 1e-9
            ));
        }
        self.tick += 1;
        Ok(())
    }

    /// The game and the flight as the run summary's fields.
    pub fn outcome(&self) -> serde_json::Value {
        let sc = self.arena.score();
        let fl = self.autopilot.flight_log();
        json!({
            "ticks": self.tick,
            "rendered": self.cameras.is_some(),
            "camera_frames": self.cameras.as_ref().map(|c| {
                c.topics().zip(&c.frames).map(|(t, n)| (t.name.to_string(), json!(n))).collect::<serde_json::Map<_, _>>()
            }),
            "render_adapter": self.cameras.as_ref().map(|c| c.adapter().to_string()),
            "targets_over_green": sc.over_green,
            "targets_lost": sc.lost,
            "targets_remaining": self.arena.targets_remaining(),
            "top_touches": sc.top_touches,
            "blocks": sc.blocks,
            "violations": sc.violations,
            "perfect_info": self.perfect_info,
            "min_obstacle_clearance_m": Some(self.arena.min_obstacle_clearance()).filter(|c| c.is_finite()),
            "scored_at_s": self.scored_at,
            "lost_at_s": self.lost_at,
            "drone_crashed": sc.crashes > 0,
            "crash": self.crash,
            "took_off": fl.took_off,
            "landed": fl.landed,
            "max_altitude_m": fl.max_altitude,
            "flight_seconds": fl.flight_seconds,
            "failsafes": fl.failsafes,
            "modes": fl.modes.iter().map(|(t, m)| json!({"t": t, "mode": m})).collect::<Vec<_>>(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::{DroneTruth, RobotTruth};

    /// A truth with the drone level at (5, 10, 2.9) m facing east and one obstacle pole
    /// `ahead` `[m]` east of it.
    fn truth_with_pole(ahead: f32) -> Truth {
        let mut t = Truth {
            header: Header {
                stamp_ns: 0,
                ..Default::default()
            },
            robot_count: 1,
            drone: DroneTruth {
                position: [5.0, 10.0, 2.9],
                orientation: [0.0, 0.0, 0.0, 1.0],
                ..Default::default()
            },
            ..Default::default()
        };
        t.robots[0] = RobotTruth {
            id: 10,
            kind: robot_kind::OBSTACLE,
            position: [5.0 + ahead, 10.0, 0.0],
            pole_height: 2.0,
            ..Default::default()
        };
        t
    }

    fn poles_seen(overrides: &[&str], ahead: f32) -> usize {
        let mut o: Vec<String> = vec![
            "vision.model.oblique_probability=1.0".into(),
            "vision.model.obstacle_probability=1.0".into(),
            "vision.model.obstacle_false_alarms=0.0".into(),
        ];
        o.extend(overrides.iter().map(|s| s.to_string()));
        let cfg = Config::load(&crate::config::default_dir(), &o).unwrap();
        let mut d = SimDetector::new(&cfg);
        let (_, obstacles) = d.on_truth(&truth_with_pole(ahead)).unwrap();
        obstacles.count as usize
    }

    #[test]
    fn the_stand_in_sees_poles_out_to_its_obstacle_range_and_no_further() {
        // 4 m ahead: inside the default 6 m footprint.
        assert_eq!(poles_seen(&[], 4.0), 1);
        // 9 m ahead: outside it, inside a 12 m one.
        assert_eq!(poles_seen(&[], 9.0), 0);
        assert_eq!(poles_seen(&["vision.model.obstacle_max_range=12"], 9.0), 1);
    }
}
