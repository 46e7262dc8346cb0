//! Tracking on the bus (issue 6): the `ukf` stage.
//!
//! [`UkfStage`] (`ukf`): `targets` and `obstacles` into `ukf::tracker::Tracker`, with the
//! footprint for negative information from the vehicle's own pose (`vehicle_local_position`)
//! and the rig, and the drone's own top touches and blocks from the mission's `maneuver`
//! reports (with the demonstration flight, which reports none: inferred from the pose and the
//! tracks, `ukf::contact`): nothing from the simulator. Publishes `tracks` after every
//! `targets` message (the camera tick). The field and the robot counts come from `arena.toml`.
//!
//! In `m7 sim`, `targets` and `obstacles` come from the stand-in detector of the simulator
//! ([`SimDetector`], until `vision` exists): part of the simulator, not of the companion.

use crate::config::Config;
use bus::{Inbox, Outbox, Stage, StageError};
use camera::CameraModel;
use msgs::topics::*;
use msgs::{Header, Obstacles, RobotTrack, Targets, TopicInfo, Tracks, color, robot_kind};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use ukf::contact::{ContactConfig, ContactMonitor};
use ukf::eval::DetectionModel;
use ukf::footprint::{Footprint, FootprintModel};
use ukf::tracker::{Class, Detection, DroneEvent, Frame, Tracker};

/// The cameras whose footprint counts for target detection: `vision.toml`'s colour cameras
/// (the down camera is mono: it sees no plates).
pub fn detection_cameras(cfg: &Config) -> Vec<CameraModel> {
    cfg.vision
        .cameras
        .iter()
        .filter_map(|n| cfg.rig.get(n).map(|c| c.model.clone()))
        .collect()
}

/// The cameras whose footprint counts for obstacles: the stereo pair's left eye and, with
/// `vision.oblique.enabled`, the colour cameras (vision's poles come from both), none with
/// `vision.obstacles = false`.
pub fn obstacle_cameras(cfg: &Config) -> Vec<CameraModel> {
    if !cfg.vision.obstacles {
        return Vec::new();
    }
    let mut v: Vec<CameraModel> = cfg
        .rig
        .get("stereo_left")
        .map(|c| vec![c.model.clone()])
        .unwrap_or_default();
    if cfg.vision.oblique.enabled {
        v.extend(detection_cameras(cfg));
    }
    v
}

/// The classes of a `targets` message.
const TARGET_CLASSES: [Class; 2] = [Class::Red, Class::Green];

/// The plane an obstacle's footprint lies on: half a metre up its pole `[m]`.
pub const OBSTACLE_FOOTPRINT_HEIGHT: f64 = 0.5;
/// The range cut of the obstacle footprint (vision's recall range) `[m]`.
pub const OBSTACLE_FOOTPRINT_RANGE: f64 = 6.0;

/// The obstacle footprint model of `cfg` (every camera vision finds poles in).
pub fn obstacle_footprint_model(cfg: &Config) -> FootprintModel {
    obstacle_footprint_of(&obstacle_cameras(cfg), OBSTACLE_FOOTPRINT_RANGE)
}

/// The obstacle footprint model of `cameras`, cut at `range` `[m]`.
pub fn obstacle_footprint_of(cameras: &[CameraModel], range: f64) -> FootprintModel {
    FootprintModel::new(cameras, OBSTACLE_FOOTPRINT_HEIGHT, range, 12)
}

/// The floor footprint of `model` for a body at `p` (world ENU `[m]`) with attitude `q`
/// (`[x, y, z, w]`, body FLU → world ENU): the one conversion from the message arrays.
pub fn footprint(model: &FootprintModel, p: [f32; 3], q: [f32; 4]) -> Footprint {
    let att = UnitQuaternion::from_quaternion(Quaternion::new(
        q[3] as f64,
        q[0] as f64,
        q[1] as f64,
        q[2] as f64,
    ));
    model.at(Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64), att)
}

/// Where the rules start the obstacle robots: equally spaced on the obstacle circle about the
/// field's centre (the simulator's layout), world ENU `[m]`.
pub fn obstacle_starts(a: &crate::config::Arena) -> Vec<[f64; 2]> {
    let c = (a.size / 2.0, a.size / 2.0);
    // The layout draws the poles' heights from the generator; positions do not depend on it.
    let mut rng = rand_pcg::Pcg64Mcg::new(0);
    arena_sim::layout::obstacles(c, a.obstacle_circle_radius, a.obstacle_count, &mut rng)
        .iter()
        .map(|s| [s.pose.x, s.pose.y])
        .collect()
}

/// Tracks older than this (since their last detection) take no part in the vehicle's own
/// touches and blocks `[s]`.
const CONTACT_FRESH_S: f64 = 0.5;

/// The `ukf` stage.
pub struct UkfStage {
    tracker: Tracker,
    footprint: FootprintModel,
    obstacle_footprint: FootprintModel,
    /// The target and obstacle footprints at the newest pose.
    footprint_at: Option<(([f32; 3], [f32; 4]), Footprint, Footprint)>,
    contact: ContactMonitor,
    pose: Option<([f32; 3], [f32; 4])>,
    started: bool,
    /// Where the rules start the obstacles (`[tracking] obstacle_prior`), world ENU `[m]`.
    obstacle_starts: Vec<[f64; 2]>,
    /// When the targets' timer started on the run's clock (`[tracking] timer_known`) `[s]`.
    timer_start: Option<f64>,
    touches: u64,
    blocks: u64,
    /// Infer the vehicle's own touches and blocks from its pose (`ukf::contact`) instead of
    /// taking the mission's `maneuver` reports (the demonstration flight reports none).
    infer_contacts: bool,
}

impl UkfStage {
    /// A tracker for the configured arena (`arena.toml`) with the rig's detection cameras; the
    /// vehicle's size for its own touches and blocks.
    pub fn new(cfg: &Config) -> Self {
        let a = &cfg.arena;
        let [hx, _, hz] = arena_sim::world::DRONE_HALF_EXTENTS;
        UkfStage {
            tracker: Tracker::new(cfg.mission.tracking.tracker(a), 0.0),
            footprint: DetectionModel::default().footprint_model(&detection_cameras(cfg)),
            obstacle_footprint: obstacle_footprint_model(cfg),
            footprint_at: None,
            contact: ContactMonitor::new(ContactConfig::mission7(hx as f64, hz as f64)),
            pose: None,
            started: false,
            timer_start: cfg.mission.tracking.timer_known.then_some(0.0),
            obstacle_starts: if cfg.mission.tracking.obstacle_prior {
                obstacle_starts(a)
            } else {
                Vec::new()
            },
            touches: 0,
            blocks: 0,
            infer_contacts: cfg.mission.flight.mode != "mission",
        }
    }

    /// The tracker (for tests and tools).
    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    fn advance(&mut self, stamp_ns: u64) {
        let t = stamp_ns as f64 * 1e-9;
        if !self.started {
            self.tracker = Tracker::new(self.tracker.config.clone(), t);
            self.tracker.expect_obstacles(&self.obstacle_starts);
            if let Some(t0) = self.timer_start {
                self.tracker.know_timer_offset(t0, 0.01);
            }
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
        let empty = Footprint::empty();
        let fp = match self.pose {
            Some(pose) => {
                if self
                    .footprint_at
                    .as_ref()
                    .is_none_or(|(at, _, _)| *at != pose)
                {
                    let fp = footprint(&self.footprint, pose.0, pose.1);
                    let fo = footprint(&self.obstacle_footprint, pose.0, pose.1);
                    self.footprint_at = Some((pose, fp, fo));
                }
                let obstacles = classes == [Class::Obstacle];
                self.footprint_at
                    .as_ref()
                    .map_or(&empty, |(_, fp, fo)| if obstacles { fo } else { fp })
            }
            None => &empty,
        };
        self.tracker.update(Frame {
            detections,
            footprint: fp,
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

/// The estimates of a `tracks` message, the inverse of [`tracks_message`] (times `[s]` on the
/// message's clock; a track with all its probability on `robot_mode::LEFT_FIELD` is retired,
/// its fate unknown to the message and given as over the green edge; tracks never seen have a
/// `last_seen` of −∞).
pub fn estimates_of(m: &Tracks) -> Vec<ukf::tracker::Estimate> {
    use ukf::tracker::{Estimate, Fate, Status};
    m.tracks
        .iter()
        .take((m.count as usize).min(m.tracks.len()))
        .map(|r| {
            let class = if r.kind == robot_kind::OBSTACLE {
                Class::Obstacle
            } else if r.color == color::GREEN {
                Class::Green
            } else {
                Class::Red
            };
            let left = r.mode_probabilities[msgs::robot_mode::LEFT_FIELD as usize] >= 1.0;
            Estimate {
                id: r.id,
                class,
                status: if left {
                    Status::Retired(Fate::Scored)
                } else {
                    Status::Confirmed
                },
                mean: [
                    f64::from(r.position[0]),
                    f64::from(r.position[1]),
                    f64::from(r.heading),
                ],
                cov: r.covariance.map(f64::from),
                speed: f64::from(r.speed),
                mode_probabilities: r.mode_probabilities.map(f64::from),
                time_in_mode: f64::from(r.time_in_mode),
                last_seen: if r.last_seen_ns == 0 {
                    f64::NEG_INFINITY
                } else {
                    r.last_seen_ns as f64 * 1e-9
                },
                components: r.components as usize,
            }
        })
        .collect()
}

/// The tracker's detections of a `targets` message (red and green plates).
pub fn detections_of_targets(t: &Targets) -> Vec<Detection> {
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

/// The tracker's detections of an `obstacles` message.
pub fn detections_of_obstacles(o: &Obstacles) -> Vec<Detection> {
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
    /// The vehicle's pose: the footprint's, and its own touches and blocks given to the tracker.
    fn on_local(&mut self, l: &msgs::VehicleLocalPosition) {
        self.pose = Some((l.position, l.orientation));
        if !self.started || !self.infer_contacts {
            return;
        }
        // Tracks as of the last detection (at most a camera frame old): the filters are
        // predicted to the pose's time only when the drone did touch or block something.
        let f = |v: [f32; 3]| v.map(f64::from);
        // Only tracks detected in the last half second: a coasting track's mean near the
        // landed vehicle says little about a bump (in a 10-minute game, coasting tracks gave
        // most of the inferred blocks, at times no robot touched the vehicle).
        let tracks = if self.contact.may_touch(f64::from(l.position[2])) {
            let now = self.tracker.time();
            let mut t = self.tracker.estimates();
            t.retain(|e| now - e.last_seen < CONTACT_FRESH_S);
            t
        } else {
            Vec::new()
        };
        let events = self.contact.on_pose(f(l.position), f(l.velocity), &tracks);
        if !events.is_empty() {
            self.advance(l.header.stamp_ns);
        }
        for e in events {
            let t = l.header.stamp_ns as f64 * 1e-9;
            match e {
                DroneEvent::TopTouch(p) => {
                    self.touches += 1;
                    tracing::debug!(t, x = p[0], y = p[1], "own top touch");
                }
                DroneEvent::Block(p) => {
                    self.blocks += 1;
                    tracing::debug!(t, x = p[0], y = p[1], "own block");
                }
            }
            self.tracker.event(e);
        }
    }
}

impl Stage for UkfStage {
    fn name(&self) -> String {
        "ukf".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        let mut v = vec![TARGETS.info, OBSTACLES.info, VEHICLE_LOCAL_POSITION.info];
        if !self.infer_contacts {
            v.push(MANEUVER.info);
        }
        v
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![TRACKS.info]
    }
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        for r in inbox {
            if let Some(p) = r.get(VEHICLE_LOCAL_POSITION) {
                self.on_local(&p);
            } else if let Some(m) = r.get(MANEUVER) {
                // The mission's own account of a touch or block: branch the target on it.
                self.advance(m.header.stamp_ns);
                let p = [
                    f64::from(m.target_position[0]),
                    f64::from(m.target_position[1]),
                ];
                if m.kind == msgs::maneuver_kind::TOP_TOUCH {
                    self.touches += 1;
                    self.tracker.event(DroneEvent::TopTouch(p));
                } else if m.kind == msgs::maneuver_kind::BLOCK {
                    self.blocks += 1;
                    self.tracker.event(DroneEvent::Block(p));
                }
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
            }
        }
        Ok(())
    }
    fn report(&self) -> serde_json::Value {
        let est = self.tracker.estimates();
        serde_json::json!({
            "tracks": est.iter().filter(|e| e.status == ukf::tracker::Status::Confirmed).count(),
            "retired": est.iter().filter(|e| matches!(e.status, ukf::tracker::Status::Retired(_))).count(),
            "own_top_touches": self.touches,
            "own_blocks": self.blocks,
        })
    }
}
