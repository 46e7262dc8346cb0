//! The arena in rapier: ground robots as rigid bodies driven by their firmware, contacts as
//! bumpers, removal and scoring at the edges, ground truth and game events.
//!
//! Robots are dynamic bodies moving in the floor plane (z translation and x/y rotation locked,
//! no gravity): each tick their firmware's wheel speeds set the body velocity, and the solver
//! resolves contacts, so robots push each other and a stopped robot can be shoved. A robot's
//! collider is a sphere of the robot's radius centred at bumper height: in the plane it is the
//! robot's circular footprint, and sphere–sphere contacts are rapier's cheapest. A contact
//! whose normal points into a robot's front half presses that robot's front bumper.
//!
//! **The drone is not simulated yet** (issue 3 continues): it is a fixed box on its start pad,
//! which robots bump into. No flight, no top touches, no IMU or rangefinder until the
//! quadrotor lands; `truth.drone` reports that static pad pose.
//!
//! rapier's math is glam (`f32`); conversions to the `msgs` arrays and to the firmware's
//! `f64` poses happen in [`Arena::robot_pose`] and [`Arena::truth`] only.

use crate::firmware::{ObstacleFirmware, Pose2, Profile, Switches, TargetFirmware, WheelSpeeds};
use crate::layout::{self, Start};
use msgs::{
    Events, GameEvent, Header, MAX_EVENTS, RobotTruth, Truth, event_kind, robot_kind, robot_mode,
};
use rapier3d::prelude::*;

/// Radius of a ground robot's footprint (iRobot Create class) `[m]`.
pub const ROBOT_RADIUS: f32 = 0.17;
/// Height of a robot's bumper centre above the floor `[m]`.
pub const BUMPER_HEIGHT: f32 = 0.05;
/// Mass of a ground robot `[kg]`.
pub const ROBOT_MASS: f32 = 3.0;
/// Half extents of the parked drone's box (frame and legs) `[m]`.
pub const DRONE_HALF_EXTENTS: [f32; 3] = [0.35, 0.35, 0.15];

/// What the arena needs from `arena.toml` and `mission.toml`.
#[derive(Debug, Clone)]
pub struct ArenaConfig {
    /// Seed of every random process.
    pub seed: u64,
    /// Side of the square field `[m]`.
    pub size: f64,
    /// Robot behaviour profile.
    pub profile: Profile,
    /// Targets `[-]`.
    pub target_count: u32,
    /// Obstacles `[-]`.
    pub obstacle_count: u32,
    /// Radius of the targets' start circle `[m]`.
    pub target_start_radius: f64,
    /// Radius of the obstacles' circle `[m]`.
    pub obstacle_circle_radius: f64,
    /// Simulation tick `[ns]`.
    pub tick_ns: u64,
    /// Whether the parked drone is an obstacle on its pad.
    pub drone_on_pad: bool,
}

impl ArenaConfig {
    /// The IARC Mission 7 defaults at a 200 Hz tick.
    pub fn mission7(seed: u64) -> Self {
        ArenaConfig {
            seed,
            size: 20.0,
            profile: Profile::Firmware,
            target_count: 10,
            obstacle_count: 4,
            target_start_radius: 1.0,
            obstacle_circle_radius: 5.0,
            tick_ns: 5_000_000,
            drone_on_pad: true,
        }
    }
}

enum Brain {
    Target(TargetFirmware),
    Obstacle(ObstacleFirmware),
}

struct Robot {
    id: u32,
    brain: Brain,
    body: Option<RigidBodyHandle>,
    collider: Option<ColliderHandle>,
    color: u32,
    pole_height: f32,
    rng: rand_pcg::Pcg64Mcg,
    switches: Switches,
    /// The front bumper was pressed during the previous tick (events fire on the press edge).
    was_pressed: bool,
    wheels: WheelSpeeds,
    /// Where it left the field, once it has.
    left_at: Option<[f32; 2]>,
}

/// Running totals of the game.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Score {
    /// Targets that left over the green edge.
    pub over_green: u32,
    /// Targets that left over another edge.
    pub lost: u32,
    /// Top touches by the drone.
    pub top_touches: u32,
    /// Front-bumper presses caused by the drone (blocks).
    pub blocks: u32,
    /// Drone contacts with obstacles or poles.
    pub crashes: u32,
}

/// What one tick produced.
#[derive(Debug, Clone, Default)]
pub struct TickOutput {
    /// Events of this tick (scores, losses, bumper presses, ...).
    pub events: Vec<GameEvent>,
}

/// The Mission 7 arena.
pub struct Arena {
    cfg: ArenaConfig,
    world: PhysicsWorld,
    robots: Vec<Robot>,
    drone: Option<ColliderHandle>,
    t_ns: u64,
    score: Score,
}

fn yaw_of(q: &Rotation) -> f64 {
    let (x, y, z, w) = (q.x as f64, q.y as f64, q.z as f64, q.w as f64);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

impl Arena {
    /// The standard start: targets on their circle, obstacles on theirs.
    pub fn new(cfg: ArenaConfig) -> Arena {
        let c = (cfg.size / 2.0, cfg.size / 2.0);
        let targets = layout::targets(c, cfg.target_start_radius, cfg.target_count);
        let mut rng = crate::robot_rng(cfg.seed, u32::MAX);
        let obstacles =
            layout::obstacles(c, cfg.obstacle_circle_radius, cfg.obstacle_count, &mut rng);
        Arena::with_starts(cfg, &targets, &obstacles)
    }

    /// A custom start (tests): target ids 0.., obstacle ids follow.
    pub fn with_starts(cfg: ArenaConfig, targets: &[Start], obstacles: &[Start]) -> Arena {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::ZERO;
        world.integration_parameters.dt = cfg.tick_ns as f32 * 1e-9;
        let mut robots = Vec::new();
        let all = targets
            .iter()
            .map(|s| (true, s))
            .chain(obstacles.iter().map(|s| (false, s)));
        for (i, (is_target, s)) in all.enumerate() {
            let id = i as u32;
            let body = RigidBodyBuilder::dynamic()
                .translation(Vector::new(s.pose.x as f32, s.pose.y as f32, BUMPER_HEIGHT))
                .rotation(Vector::new(0.0, 0.0, s.pose.heading as f32))
                .locked_axes(
                    LockedAxes::TRANSLATION_LOCKED_Z
                        | LockedAxes::ROTATION_LOCKED_X
                        | LockedAxes::ROTATION_LOCKED_Y,
                )
                .gravity_scale(0.0)
                .can_sleep(false);
            let collider = ColliderBuilder::ball(ROBOT_RADIUS)
                .mass(ROBOT_MASS)
                .friction(0.0)
                .restitution(0.0);
            let (bh, ch) = world.insert(body, collider);
            let brain = if is_target {
                Brain::Target(TargetFirmware::new(cfg.profile))
            } else {
                Brain::Obstacle(ObstacleFirmware::new(
                    cfg.profile,
                    cfg.obstacle_circle_radius,
                ))
            };
            robots.push(Robot {
                id,
                brain,
                body: Some(bh),
                collider: Some(ch),
                color: s.color,
                pole_height: s.pole_height as f32,
                rng: crate::robot_rng(cfg.seed, id),
                switches: Switches::default(),
                was_pressed: false,
                wheels: WheelSpeeds::default(),
                left_at: None,
            });
        }
        let drone = cfg.drone_on_pad.then(|| {
            let [hx, hy, hz] = DRONE_HALF_EXTENTS;
            let pad = RigidBodyBuilder::fixed().translation(Vector::new(
                (cfg.size / 2.0) as f32,
                (cfg.size / 2.0) as f32,
                hz,
            ));
            world.insert(pad, ColliderBuilder::cuboid(hx, hy, hz)).1
        });
        Arena {
            cfg,
            world,
            robots,
            drone,
            t_ns: 0,
            score: Score::default(),
        }
    }

    /// Simulated time since the start signal `[ns]`.
    pub fn time_ns(&self) -> u64 {
        self.t_ns
    }

    /// The score so far.
    pub fn score(&self) -> Score {
        self.score
    }

    /// Targets still on the field.
    pub fn targets_remaining(&self) -> u32 {
        self.robots
            .iter()
            .filter(|r| matches!(r.brain, Brain::Target(_)) && r.left_at.is_none())
            .count() as u32
    }

    /// A robot's planar pose (world ENU), `None` once removed.
    pub fn robot_pose(&self, id: u32) -> Option<Pose2> {
        let r = self.robots.get(id as usize)?;
        let b = &self.world.bodies[r.body?];
        let t = b.translation();
        Some(Pose2 {
            x: t.x as f64,
            y: t.y as f64,
            heading: yaw_of(b.rotation()),
        })
    }

    /// The firmware mode code (`msgs::robot_mode`) of a robot.
    pub fn robot_mode(&self, id: u32) -> Option<u32> {
        let r = self.robots.get(id as usize)?;
        Some(if r.left_at.is_some() {
            robot_mode::LEFT_FIELD
        } else {
            match &r.brain {
                Brain::Target(fw) => fw.mode().code(),
                Brain::Obstacle(fw) => {
                    if fw.is_stopped() {
                        robot_mode::STOPPED
                    } else {
                        robot_mode::DRIVING
                    }
                }
            }
        })
    }

    /// Advances the world by one tick: firmware, physics, bumpers, removal.
    pub fn step(&mut self) -> TickOutput {
        let mut out = TickOutput::default();
        let t = self.t_ns;
        // 1. Firmware: wheel speeds from the switches read during the last tick.
        for r in self.robots.iter_mut().filter(|r| r.left_at.is_none()) {
            let sw = std::mem::take(&mut r.switches);
            r.wheels = match &mut r.brain {
                Brain::Target(fw) => fw.step(t, sw, &mut r.rng),
                Brain::Obstacle(fw) => fw.step(t, sw.front_bump),
            };
            let Some(bh) = r.body else { continue };
            let b = &mut self.world.bodies[bh];
            let h = yaw_of(b.rotation());
            let v = r.wheels.forward();
            b.set_linvel(
                Vector::new((v * h.cos()) as f32, (v * h.sin()) as f32, 0.0),
                true,
            );
            b.set_angvel(Vector::new(0.0, 0.0, r.wheels.yaw_rate() as f32), true);
        }
        // 2. Physics.
        self.world.step();
        self.t_ns += self.cfg.tick_ns;
        // 3. Bumpers: a contact whose normal points into a robot's front half.
        let index_of = |ch: ColliderHandle, robots: &[Robot]| {
            robots.iter().position(|r| r.collider == Some(ch))
        };
        let mut presses: Vec<(usize, bool)> = Vec::new();
        for pair in self.world.narrow_phase.contact_pairs() {
            if !pair.has_any_active_contact() {
                continue;
            }
            let Some(m) = pair.manifolds().iter().find(|m| !m.points.is_empty()) else {
                continue;
            };
            let n = m.data.normal; // world frame, from collider1 towards collider2
            for (ch, sign, other) in [
                (pair.collider1, 1.0f32, pair.collider2),
                (pair.collider2, -1.0, pair.collider1),
            ] {
                if let Some(i) = index_of(ch, &self.robots) {
                    let Some(bh) = self.robots[i].body else {
                        continue;
                    };
                    let h = yaw_of(self.world.bodies[bh].rotation());
                    let forward = Vector::new(h.cos() as f32, h.sin() as f32, 0.0);
                    if (n * sign).dot(forward) > 0.0 {
                        presses.push((i, Some(other) == self.drone));
                    }
                }
            }
        }
        for (i, by_drone) in presses {
            let r = &mut self.robots[i];
            let spinning = matches!(&r.brain, Brain::Target(fw) if fw.mode().is_spinning());
            if !r.switches.front_bump && !r.was_pressed && !spinning {
                let p =
                    self.world.bodies[r.body.expect("pressed robots have bodies")].translation();
                out.events.push(GameEvent {
                    stamp_ns: self.t_ns,
                    kind: event_kind::BUMPER,
                    robot_id: r.id,
                    position: [p.x, p.y],
                });
                if by_drone {
                    self.score.blocks += 1;
                }
            }
            r.switches.front_bump = true;
        }
        for r in self.robots.iter_mut() {
            r.was_pressed = r.switches.front_bump;
        }
        // 4. Removal once fully off the field; targets over green (y > size) score.
        let size = self.cfg.size as f32;
        for r in self.robots.iter_mut().filter(|r| r.left_at.is_none()) {
            let Some(bh) = r.body else { continue };
            let p = self.world.bodies[bh].translation();
            let out_of = |v: f32| v < -ROBOT_RADIUS || v > size + ROBOT_RADIUS;
            if out_of(p.x) || out_of(p.y) {
                r.left_at = Some([p.x, p.y]);
                let is_target = matches!(r.brain, Brain::Target(_));
                let scored = is_target && p.y > size + ROBOT_RADIUS;
                let kind = if scored {
                    event_kind::SCORED
                } else {
                    event_kind::LOST
                };
                if is_target {
                    if scored {
                        self.score.over_green += 1;
                    } else {
                        self.score.lost += 1;
                    }
                }
                out.events.push(GameEvent {
                    stamp_ns: self.t_ns,
                    kind,
                    robot_id: r.id,
                    position: [p.x, p.y],
                });
                self.world.remove_body_with_colliders(bh, true);
                r.body = None;
                r.collider = None;
            }
        }
        out
    }

    /// Ground truth now.
    pub fn truth(&self) -> Truth {
        let mut t = Truth {
            header: Header {
                stamp_ns: self.t_ns,
                ..Default::default()
            },
            game_time: self.t_ns as f32 * 1e-9,
            robot_count: self.robots.len().min(msgs::MAX_ROBOTS) as u32,
            ..Default::default()
        };
        let c = (self.cfg.size / 2.0) as f32;
        t.drone.position = [c, c, 0.0];
        t.drone.orientation = [0.0, 0.0, 0.0, 1.0];
        for (slot, r) in t.robots.iter_mut().zip(&self.robots) {
            let (kind, timer_phase, time_in_mode) = match &r.brain {
                Brain::Target(fw) => (
                    robot_kind::TARGET,
                    fw.timer_phase_ns(self.t_ns) as f32 * 1e-9,
                    fw.time_in_mode_ns(self.t_ns) as f32 * 1e-9,
                ),
                Brain::Obstacle(_) => (robot_kind::OBSTACLE, 0.0, 0.0),
            };
            *slot = RobotTruth {
                id: r.id,
                kind,
                color: r.color,
                mode: self.robot_mode(r.id).unwrap_or(robot_mode::LEFT_FIELD),
                timer_phase,
                time_in_mode,
                pole_height: r.pole_height,
                ..Default::default()
            };
            match r.body {
                Some(bh) => {
                    let b = &self.world.bodies[bh];
                    let p = b.translation();
                    let v = b.linvel();
                    slot.position = [p.x, p.y, 0.0];
                    slot.heading = yaw_of(b.rotation()) as f32;
                    slot.velocity = [v.x, v.y];
                    slot.yaw_rate = b.angvel().z;
                }
                None => {
                    let [x, y] = r.left_at.unwrap_or_default();
                    slot.position = [x, y, 0.0];
                }
            }
        }
        t
    }

    /// `events` messages carrying `new` (several when there are more than [`MAX_EVENTS`]),
    /// each with the running totals; none when `new` is empty.
    pub fn events_messages(&self, new: &[GameEvent]) -> Vec<Events> {
        new.chunks(MAX_EVENTS)
            .map(|chunk| {
                let mut e = Events {
                    header: Header {
                        stamp_ns: self.t_ns,
                        ..Default::default()
                    },
                    score: self.score.over_green,
                    lost: self.score.lost,
                    top_touches: self.score.top_touches,
                    blocks: self.score.blocks,
                    crashes: self.score.crashes,
                    count: chunk.len() as u32,
                    ..Default::default()
                };
                e.events[..chunk.len()].copy_from_slice(chunk);
                e
            })
            .collect()
    }
}
