//! Tracking on the bus (issue 6): the `ukf` stage, and in `m7 sim` the stand-in detector that
//! feeds it until `vision` exists.
//!
//! - [`SimDetectorStage`] (`sim_detector`, `m7 sim` only): the documented detection model of
//!   `ukf::eval` applied to the simulator's `truth`, on the first truth message (50 Hz) at or
//!   after each 30 Hz frame time (so frames come 20 or 40 ms apart, 25 per second): robots
//!   inside the floor footprint of the `down` camera and the four obliques at the drone's true
//!   pose, detected with probability 0.9 at σ 0.10 m, plus 0.1 false alarms per frame;
//!   published as `targets` and `obstacles`.
//! - [`UkfStage`] (`ukf`): `targets`, `obstacles` and the drone's own `events` (top touches,
//!   blocks) into `ukf::tracker::Tracker`; the footprint for negative information from the
//!   vehicle's own pose (`vehicle_local_position`) and the rig; publishes `tracks` after every
//!   `targets` message (the camera tick).

use bus::{Inbox, Outbox, Stage, StageError};
use camera::CameraModel;
use msgs::topics::*;
use msgs::{
    Header, ObstacleDetection, Obstacles, RobotTrack, TargetDetection, Targets, TopicInfo, Tracks,
    Truth, color, event_kind, robot_kind,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rand::SeedableRng;
use ukf::eval::DetectionModel;
use ukf::footprint::Footprint;
use ukf::tracker::{Class, Detection, DroneEvent, Frame, Tracker, TrackerConfig};

/// The cameras whose footprint counts for detection (`vision`'s colour cameras).
pub const DETECTION_CAMERAS: [&str; 5] = ["down", "front", "left", "right", "back"];

/// The classes of a `targets` message.
const TARGET_CLASSES: [Class; 2] = [Class::Red, Class::Green];

/// The rig's detection cameras.
pub fn detection_cameras(rig: &camera::Rig) -> Vec<CameraModel> {
    DETECTION_CAMERAS
        .iter()
        .filter_map(|n| rig.get(n).map(|c| c.model.clone()))
        .collect()
}

/// The floor footprint of `cams` for a body at `p` (world ENU `[m]`) with attitude `q`
/// (`[x, y, z, w]`, body FLU → world ENU): the one conversion from the message arrays.
fn footprint(model: &DetectionModel, cams: &[CameraModel], p: [f32; 3], q: [f32; 4]) -> Footprint {
    let att = UnitQuaternion::from_quaternion(Quaternion::new(
        q[3] as f64,
        q[0] as f64,
        q[1] as f64,
        q[2] as f64,
    ));
    model.footprint(
        cams,
        Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64),
        att,
    )
}

/// The stand-in detector of `m7 sim`.
pub struct SimDetectorStage {
    model: DetectionModel,
    cameras: Vec<CameraModel>,
    rng: rand_pcg::Pcg64Mcg,
    next_ns: u64,
    frame: u64,
}

impl SimDetectorStage {
    /// Detections seeded from the run's seed.
    pub fn new(rig: &camera::Rig, seed: u64) -> Self {
        SimDetectorStage {
            model: DetectionModel::default(),
            cameras: detection_cameras(rig),
            rng: rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0x7669_7369_6f6e),
            next_ns: 0,
            frame: 0,
        }
    }

    fn detect(&mut self, truth: &Truth) -> (Targets, Obstacles) {
        let d = &truth.drone;
        let fp = footprint(&self.model, &self.cameras, d.position, d.orientation);
        let (dets, _) = self.model.detect(truth, &fp, &mut self.rng);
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
                            position: [x, y, self.model.plate_height as f32],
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

impl Stage for SimDetectorStage {
    fn name(&self) -> String {
        "sim_detector".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![TRUTH.info]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![TARGETS.info, OBSTACLES.info]
    }
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        for truth in inbox.messages(TRUTH) {
            if truth.header.stamp_ns < self.next_ns {
                continue;
            }
            self.frame += 1;
            self.next_ns = (self.frame as f64 * 1e9 / self.model.rate).round() as u64;
            let (t, o) = self.detect(&truth);
            out.publish(TARGETS, &t)?;
            out.publish(OBSTACLES, &o)?;
        }
        Ok(())
    }
}

/// The `ukf` stage.
pub struct UkfStage {
    tracker: Tracker,
    model: DetectionModel,
    cameras: Vec<CameraModel>,
    pose: Option<([f32; 3], [f32; 4])>,
    started: bool,
    blocks: u32,
}

impl UkfStage {
    /// A tracker for the Mission 7 arena with the rig's detection cameras.
    pub fn new(rig: &camera::Rig) -> Self {
        UkfStage {
            tracker: Tracker::new(TrackerConfig::mission7(), 0.0),
            model: DetectionModel::default(),
            cameras: detection_cameras(rig),
            pose: None,
            started: false,
            blocks: 0,
        }
    }

    fn advance(&mut self, stamp_ns: u64) {
        let t = stamp_ns as f64 * 1e-9;
        if !self.started {
            self.tracker = Tracker::new(self.tracker.config.clone(), t);
            self.started = true;
        }
        let dt = t - self.tracker.time();
        if dt > 0.0 {
            self.tracker.predict(dt);
        }
    }

    /// Predicts to `stamp_ns` and fuses one message's detections of `classes`, with the
    /// footprint at the vehicle's latest pose.
    fn fuse(&mut self, stamp_ns: u64, detections: &[Detection], classes: &[Class]) {
        self.advance(stamp_ns);
        let fp = match self.pose {
            Some((p, q)) => footprint(&self.model, &self.cameras, p, q),
            None => Footprint::empty(),
        };
        self.tracker.update(Frame {
            detections,
            footprint: &fp,
            classes,
        });
    }
}

/// `msgs::Tracks` from the tracker's estimates (confirmed and retired tracks; retired ones
/// with all their probability on `robot_mode::LEFT_FIELD`). The timer phase is NaN, with an
/// infinite variance, until the tracker knows it.
pub fn tracks_message(tracker: &Tracker, stamp_ns: u64) -> Tracks {
    let mut m = Tracks {
        header: Header {
            stamp_ns,
            ..Default::default()
        },
        ..Default::default()
    };
    match tracker.timer_offset() {
        Some((o, sd)) => {
            let p = tracker.config.period;
            m.timer_phase = (tracker.time() - o).rem_euclid(p) as f32;
            m.timer_phase_variance = (sd * sd) as f32;
        }
        None => {
            m.timer_phase = f32::NAN;
            m.timer_phase_variance = f32::INFINITY;
        }
    }
    for e in tracker.estimates().iter().take(m.tracks.len()) {
        let n = m.count as usize;
        let mut probs = [0.0f32; 7];
        for (p, v) in probs.iter_mut().zip(e.mode_probabilities) {
            *p = v as f32;
        }
        m.tracks[n] = RobotTrack {
            id: e.id,
            kind: if e.class == Class::Obstacle {
                robot_kind::OBSTACLE
            } else {
                robot_kind::TARGET
            },
            color: match e.class {
                Class::Red => color::RED,
                Class::Green => color::GREEN,
                Class::Obstacle => color::UNKNOWN,
            },
            components: e.components as u32,
            position: [e.mean[0] as f32, e.mean[1] as f32],
            heading: e.mean[2] as f32,
            speed: e.speed as f32,
            covariance: e.cov.map(|v| v as f32),
            mode_probabilities: probs,
            time_in_mode: e.time_in_mode as f32,
            reserved: 0,
            last_seen_ns: (e.last_seen.max(0.0) * 1e9).round() as u64,
        };
        m.count += 1;
    }
    m
}

fn detections_of_targets(t: &Targets) -> Vec<Detection> {
    t.detections
        .iter()
        .take(t.count as usize)
        .filter_map(|d| {
            let class = match d.color {
                color::RED => Class::Red,
                color::GREEN => Class::Green,
                _ => return None,
            };
            Some(Detection {
                class,
                position: [d.position[0] as f64, d.position[1] as f64],
                covariance: d.position_covariance.map(|v| v as f64),
            })
        })
        .collect()
}

fn detections_of_obstacles(o: &Obstacles) -> Vec<Detection> {
    o.detections
        .iter()
        .take(o.count as usize)
        .map(|d| Detection {
            class: Class::Obstacle,
            position: [d.position[0] as f64, d.position[1] as f64],
            covariance: d.position_covariance.map(|v| v as f64),
        })
        .collect()
}

impl UkfStage {
    /// The drone's own actions from `events`: its top touches, and its blocks. `events`
    /// reports every bumper press; the drone's are the ones its `blocks` count grew by,
    /// taken nearest to its own position.
    fn on_events(&mut self, e: &msgs::Events) {
        let evs = &e.events[..(e.count as usize).min(e.events.len())];
        for ev in evs.iter().filter(|ev| ev.kind == event_kind::TOP_TOUCH) {
            let p = [ev.position[0] as f64, ev.position[1] as f64];
            self.tracker.event(DroneEvent::TopTouch(p));
        }
        let new_blocks = e.blocks.saturating_sub(self.blocks);
        self.blocks = e.blocks;
        if new_blocks > 0 {
            let me = self.pose.map(|p| p.0).unwrap_or([0.0; 3]);
            let d = |ev: &msgs::GameEvent| (ev.position[0] - me[0]).hypot(ev.position[1] - me[1]);
            let mut bumps: Vec<_> = evs
                .iter()
                .filter(|ev| ev.kind == event_kind::BUMPER)
                .collect();
            bumps.sort_by(|a, b| d(a).total_cmp(&d(b)));
            for ev in bumps.into_iter().take(new_blocks as usize) {
                let p = [ev.position[0] as f64, ev.position[1] as f64];
                self.tracker.event(DroneEvent::Block(p));
            }
        }
    }
}

impl Stage for UkfStage {
    fn name(&self) -> String {
        "ukf".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![
            TARGETS.info,
            OBSTACLES.info,
            EVENTS.info,
            VEHICLE_LOCAL_POSITION.info,
        ]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![TRACKS.info]
    }
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        for r in inbox {
            if let Some(p) = r.get(VEHICLE_LOCAL_POSITION) {
                self.pose = Some((p.position, p.orientation));
            } else if let Some(t) = r.get(TARGETS) {
                self.fuse(
                    t.header.stamp_ns,
                    &detections_of_targets(&t),
                    &TARGET_CLASSES,
                );
                out.publish(TRACKS, &tracks_message(&self.tracker, t.header.stamp_ns))?;
            } else if let Some(o) = r.get(OBSTACLES) {
                self.fuse(
                    o.header.stamp_ns,
                    &detections_of_obstacles(&o),
                    &[Class::Obstacle],
                );
            } else if let Some(e) = r.get(EVENTS) {
                self.on_events(&e);
            }
        }
        Ok(())
    }
}
