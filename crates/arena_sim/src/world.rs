//! The arena in rapier: ground robots as rigid bodies driven by their firmware, contacts as
//! bumpers, removal and scoring at the edges, ground truth and game events.
//!
//! Robots are dynamic bodies moving in the floor plane (z translation and x/y rotation locked,
//! no gravity): each tick their firmware's wheel speeds set the body velocity, and the solver
//! resolves contacts, so robots push each other and a stopped robot can be shoved.
//!
//! A robot's collider is a sphere of the robot's radius centred at bumper height: in the plane
//! it is the robot's circular footprint, and sphere–sphere contacts are rapier's cheapest. A
//! touching contact (closer than [`TOUCH_DISTANCE`], not one of rapier's speculative contacts)
//! whose normal points into a robot's front half presses that robot's front bumper.
//!
//! **Engagement.** A robot is in the rapier world only while something could touch it: another
//! robot within [`ENGAGE_MARGIN`] of its footprint, or the drone's box within that margin.
//! A robot that is clear of everything moves by its wheels' exact unobstructed kinematics
//! ([`crate::firmware::drive`]), which is what the solver computes for a body without
//! contacts, and costs rapier nothing. Rapier's cost is per moving body (about 0.15 µs a tick,
//! mostly the island solver and the broad phase), and that was most of a tick. A robot joins
//! the world the tick it comes within the margin: at 0.7 m/s closing speed two robots move
//! 3.5 mm a tick, and the margin is 15 cm. It leaves after [`DISENGAGE_TICKS`] ticks clear of
//! a wider margin. Every contact, bumper press, push, touch and crash therefore happens between
//! rapier bodies. The rangefinder's ray is cast against the world and, with parry's ray casts,
//! against the shapes of the robots outside it. [`ArenaConfig::engage_all`] keeps every robot
//! in the world: the reference the scheme is tested and benchmarked against.
//!
//! The drone is a dynamic body under gravity with four lagged motors ([`crate::vehicle`]),
//! linear and angular drag, standing on the floor until its motors lift it. Its contacts: the
//! floor; a target from above (a top touch: the target's top switch) or from the side (its
//! bumper, a block when in the target's front half); an obstacle or its pole (a crash). It
//! carries the IMU and the downward rangefinder ([`crate::sensors`]). Until the autopilot
//! lands (issue 4) nothing commands the motors: the drone stays disarmed on its pad.
//!
//! Collision groups keep the work small: robots touch robots and the drone; the floor and the
//! poles touch only the drone. A robot's sphere is centred 7 cm below the floor so that its
//! top is the plate at 10 cm and its footprint where robots meet is the robot's radius.
//!
//! rapier's math is glam (`f32`); conversions to the `msgs` arrays and to the firmware's
//! `f64` poses happen in this file only.

use crate::firmware::{ObstacleFirmware, Pose2, Profile, Switches, TargetFirmware, WheelSpeeds};
use crate::layout::{self, Start};
use crate::sensors::ImuModel;
use crate::vehicle::{Motors, VehicleParams};
use msgs::{
    Events, GameEvent, Header, Imu, MAX_EVENTS, Range, RobotTruth, Truth, event_kind, robot_kind,
    robot_mode,
};
use rapier3d::prelude::*;

/// Radius of a ground robot's footprint (iRobot Create class) `[m]`.
pub const ROBOT_RADIUS: f32 = 0.17;
/// Height of a robot's sphere centre (below the floor, so its top is the plate) `[m]`.
pub const ROBOT_CENTER_Z: f32 = -0.07;
/// Height of a target's top plate above the floor `[m]`.
pub const ROBOT_TOP: f32 = ROBOT_CENTER_Z + ROBOT_RADIUS;
/// Mass of a ground robot `[kg]`.
pub const ROBOT_MASS: f32 = 3.0;
/// Friction coefficient of a robot's shell (plastic on plastic) `[-]`. Frictionless shells
/// let a target wedged between two robots spin in place forever: its 180° bump spins
/// alternated between them and nothing moved (one game in 30 jammed for 330 s). With
/// friction, a spin drags at the contact and the jam comes apart.
pub const ROBOT_FRICTION: f32 = 0.3;
/// Radius of an obstacle's pole `[m]`.
pub const POLE_RADIUS: f32 = 0.05;
/// Half extents of the drone's collision box (frame and legs) `[m]`.
pub const DRONE_HALF_EXTENTS: [f32; 3] = [0.35, 0.35, 0.15];
/// Gravity `[m/s^2]` ([`msgs::GRAVITY`], shared with the planner).
pub const GRAVITY: f64 = msgs::GRAVITY;
/// Two shapes closer than this touch: bumpers, top switches and crashes `[m]`.
pub const TOUCH_DISTANCE: f32 = 1e-3;
/// A robot joins the rapier world when another robot's footprint or the drone's box comes
/// this close to its own `[m]` (see the module docs, "Engagement").
pub const ENGAGE_MARGIN: f64 = 0.15;
/// A robot leaves the rapier world only when nothing is within this margin `[m]`...
pub const DISENGAGE_MARGIN: f64 = 0.25;
/// ...for this many consecutive ticks `[-]` (hysteresis: no churn at the boundary).
pub const DISENGAGE_TICKS: u32 = 40;

const FLOOR: Group = Group::GROUP_1;
const ROBOTS: Group = Group::GROUP_2;
const DRONE: Group = Group::GROUP_3;
const POLES: Group = Group::GROUP_4;

fn groups(member: Group, filter: Group) -> InteractionGroups {
    InteractionGroups::new(member, filter, InteractionTestMode::And)
}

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
    /// Simulate the drone (on its pad at `drone_start`).
    pub drone: bool,
    /// Centre of the drone's launch pad, world ENU x, y `[m]` (IARC 2017: one of the four
    /// corner 1 m × 1 m squares; [`ArenaConfig::mission7`] puts it in the south-west one).
    pub drone_start: [f64; 2],
    /// The vehicle.
    pub vehicle: VehicleParams,
    /// Keep every robot in the rapier world all the time (the reference the engagement
    /// scheme is tested and benchmarked against; see the module docs). Default `false`.
    pub engage_all: bool,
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
            drone: true,
            drone_start: [0.5, 0.5],
            vehicle: VehicleParams::default_m7(),
            engage_all: false,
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
    /// The rapier body while the robot is engaged (see the module docs), else `None`.
    body: Option<RigidBodyHandle>,
    collider: Option<ColliderHandle>,
    pole: Option<ColliderHandle>,
    /// Planar pose, world ENU; authoritative while not engaged (else the body's).
    pose: Pose2,
    /// `(sin, cos)` of `pose.heading`, kept with it while not engaged.
    heading_sin_cos: (f64, f64),
    /// World velocity at the end of the last tick while not engaged `[m/s]`.
    velocity: [f64; 2],
    /// Ticks in a row with nothing within [`DISENGAGE_MARGIN`] `[-]`.
    clear_ticks: u32,
    color: u32,
    pole_height: f32,
    rng: rand_pcg::Pcg64Mcg,
    switches: Switches,
    /// The front bumper was pressed during the previous tick (events fire on the press edge).
    was_pressed: bool,
    wheels: WheelSpeeds,
    /// Where it left the field, once it has.
    left_at: Option<[f32; 2]>,
    /// The drone touched it during the previous tick (events fire on the first contact).
    drone_contact: bool,
}

/// The simulated quadrotor.
struct Drone {
    body: RigidBodyHandle,
    collider: ColliderHandle,
    motors: Motors,
    imu: ImuModel,
    rng: rand_pcg::Pcg64Mcg,
    /// World velocity before the last step, for the accelerometer `[m/s]`.
    last_velocity: Vector,
    /// Specific force over the last tick, body FLU `[m/s^2]`.
    specific_force: [f64; 3],
    /// In contact with an obstacle during the previous tick.
    crashing: bool,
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
    /// Drone–target contacts the rules do not allow: a contact that starts neither from
    /// above (a top touch) nor in the target's front half (a block), i.e. a push with the
    /// drone's body from the side or the rear.
    pub violations: u32,
}

/// What one tick produced.
#[derive(Debug, Clone, Default)]
pub struct TickOutput {
    /// Events of this tick (scores, losses, bumper presses, ...).
    pub events: Vec<GameEvent>,
    /// An IMU sample, when one is due this tick.
    pub imu: Option<Imu>,
    /// A rangefinder sample, when one is due this tick.
    pub range: Option<Range>,
}

/// The Mission 7 arena.
pub struct Arena {
    cfg: ArenaConfig,
    world: PhysicsWorld,
    robots: Vec<Robot>,
    drone: Option<Drone>,
    t_ns: u64,
    tick: u64,
    score: Score,
    /// Scratch for [`Arena::update_engagement`]: each robot's centre this tick.
    centres: Vec<Option<[f64; 2]>>,
    /// Smallest [`Arena::obstacle_clearance`] so far `[m]`.
    min_clearance: f64,
}

fn game_event(stamp_ns: u64, kind: u32, robot_id: u32, p: Vector) -> GameEvent {
    GameEvent {
        stamp_ns,
        kind,
        robot_id,
        position: [p.x, p.y],
    }
}

/// `(cos, sin)` of the heading of a robot's rotation, which is about z only (its other
/// rotations are locked): `q = (0, 0, sin h/2, cos h/2)`, without the `atan2` of [`yaw_of`].
fn heading_cos_sin(q: &Rotation) -> (f32, f32) {
    let (z, w) = (q.z, q.w);
    let n = z * z + w * w;
    ((w * w - z * z) / n, 2.0 * w * z / n)
}

/// A robot's planar state now: pose, world velocity `[m/s]` and yaw rate `[rad/s]`, from its
/// body while engaged, else from its own kinematics. `None` once it has left the field.
fn robot_state(world: &PhysicsWorld, r: &Robot) -> Option<(Pose2, [f64; 2], f64)> {
    if r.left_at.is_some() {
        return None;
    }
    Some(match r.body {
        Some(bh) => {
            let b = &world.bodies[bh];
            let (t, v) = (b.translation(), b.linvel());
            let pose = Pose2 {
                x: t.x as f64,
                y: t.y as f64,
                heading: yaw_of(b.rotation()),
            };
            (pose, [v.x as f64, v.y as f64], b.angvel().z as f64)
        }
        None => (r.pose, r.velocity, r.wheels.yaw_rate()),
    })
}

/// Puts a robot into the rapier world at its pose, moving with its wheels.
fn engage(world: &mut PhysicsWorld, r: &mut Robot) {
    let (p, (s, c)) = (r.pose, r.heading_sin_cos);
    let v = r.wheels.forward();
    let body = RigidBodyBuilder::dynamic()
        .translation(Vector::new(p.x as f32, p.y as f32, ROBOT_CENTER_Z))
        .rotation(Vector::new(0.0, 0.0, p.heading as f32))
        .linvel(Vector::new((v * c) as f32, (v * s) as f32, 0.0))
        .angvel(Vector::new(0.0, 0.0, r.wheels.yaw_rate() as f32))
        .locked_axes(
            LockedAxes::TRANSLATION_LOCKED_Z
                | LockedAxes::ROTATION_LOCKED_X
                | LockedAxes::ROTATION_LOCKED_Y,
        )
        .gravity_scale(0.0)
        .can_sleep(false);
    let collider = ColliderBuilder::ball(ROBOT_RADIUS)
        .mass(ROBOT_MASS)
        .friction(ROBOT_FRICTION)
        .restitution(0.0)
        .collision_groups(groups(ROBOTS, ROBOTS | DRONE));
    let (bh, ch) = world.insert(body, collider);
    let has_pole = matches!(r.brain, Brain::Obstacle(_)) && r.pole_height > 0.0;
    r.pole = has_pole.then(|| {
        let h = r.pole_height;
        // A z-aligned capsule spanning the pole's height (its ends rounded by the 5 cm
        // radius): its bounding box is analytic, where a cylinder rotated upright cost a
        // support-map box every tick (about 12 % of the arena's step).
        let c = ColliderBuilder::capsule_z((h / 2.0 - POLE_RADIUS).max(0.0), POLE_RADIUS)
            .translation(Vector::new(0.0, 0.0, h / 2.0 - ROBOT_CENTER_Z))
            .density(0.0)
            .collision_groups(groups(POLES, DRONE));
        world.insert_collider(c, Some(bh))
    });
    r.body = Some(bh);
    r.collider = Some(ch);
}

/// Takes a robot out of the rapier world, keeping its pose.
fn disengage(world: &mut PhysicsWorld, r: &mut Robot) {
    if let Some((pose, velocity, _)) = robot_state(world, r) {
        r.pose = pose;
        r.heading_sin_cos = pose.heading.sin_cos();
        r.velocity = velocity;
    }
    if let Some(bh) = r.body.take() {
        world.remove_body_with_colliders(bh, true);
    }
    r.collider = None;
    r.pole = None;
}

/// Where `ray` first meets a robot outside the world (its sphere and, for an obstacle, its
/// pole), as rapier's `cast_ray` would report it for the robot's colliders: the time of
/// impact `[m]` along the unit direction, `None` beyond `max_toi`. For the rangefinder.
fn cast_free_robot(r: &Robot, ray: &Ray, max_toi: f32) -> Option<f32> {
    use rapier3d::parry::query::RayCast;
    use rapier3d::parry::shape::{Ball, Capsule};
    let c = Vector::new(r.pose.x as f32, r.pose.y as f32, ROBOT_CENTER_Z);
    let local = |centre: Vector| Ray::new(ray.origin - centre, ray.dir);
    let mut best = Ball::new(ROBOT_RADIUS).cast_local_ray(&local(c), max_toi, true);
    if matches!(r.brain, Brain::Obstacle(_)) && r.pole_height > 0.0 {
        let h = r.pole_height;
        let pole = Capsule::new_z((h / 2.0 - POLE_RADIUS).max(0.0), POLE_RADIUS);
        let centre = Vector::new(c.x, c.y, h / 2.0);
        if let Some(t) = pole.cast_local_ray(&local(centre), max_toi, true) {
            best = Some(best.map_or(t, |b| b.min(t)));
        }
    }
    best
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
        world.gravity = Vector::new(0.0, 0.0, -GRAVITY as f32);
        world.integration_parameters.dt = cfg.tick_ns as f32 * 1e-9;
        // One solver iteration for the robots (driven by their wheel speeds each tick); the
        // drone, and whatever touches it, gets four (one made a resting drone jitter).
        world.integration_parameters.num_solver_iterations = 1;
        // No CCD: at ≤ 10 m/s the drone moves ≤ 5 cm a tick, less than its 15 cm height and
        // 35 cm width, so it cannot pass through the floor, a robot or a pole between ticks.
        world.integration_parameters.max_ccd_substeps = 0;
        // No contact recycling: it keeps a pair's contact points while the pair has moved
        // less than 5 cm since its last full update, so a bumper fired up to 5 cm late (a
        // head-on pair overlapped 7 mm before its bumpers pressed). Few pairs are ever close.
        world.integration_parameters.contact_recycling = false;
        let size = cfg.size as f32;
        // The floor: top face at z = 0, a margin around the field.
        let floor = world.insert_body(RigidBodyBuilder::fixed().translation(Vector::new(
            size / 2.0,
            size / 2.0,
            -0.5,
        )));
        world.insert_collider(
            ColliderBuilder::cuboid(size / 2.0 + 5.0, size / 2.0 + 5.0, 0.5)
                .friction(0.8)
                .collision_groups(groups(FLOOR, DRONE)),
            Some(floor),
        );
        let mut robots = Vec::new();
        let all = targets
            .iter()
            .map(|s| (true, s))
            .chain(obstacles.iter().map(|s| (false, s)));
        for (i, (is_target, s)) in all.enumerate() {
            let id = i as u32;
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
                body: None,
                collider: None,
                pole: None,
                pose: s.pose,
                heading_sin_cos: s.pose.heading.sin_cos(),
                velocity: [0.0; 2],
                clear_ticks: 0,
                color: s.color,
                pole_height: s.pole_height as f32,
                rng: crate::robot_rng(cfg.seed, id),
                switches: Switches::default(),
                was_pressed: false,
                wheels: WheelSpeeds::default(),
                left_at: None,
                drone_contact: false,
            });
        }
        let drone = cfg.drone.then(|| {
            let v = &cfg.vehicle;
            let [hx, hy, hz] = DRONE_HALF_EXTENTS;
            let mass = MassProperties::new(
                Vector::ZERO,
                v.airframe.mass as f32,
                Vector::new(
                    v.airframe.inertia[0] as f32,
                    v.airframe.inertia[1] as f32,
                    v.airframe.inertia[2] as f32,
                ),
            );
            let body = RigidBodyBuilder::dynamic()
                .translation(Vector::new(
                    cfg.drone_start[0] as f32,
                    cfg.drone_start[1] as f32,
                    hz,
                ))
                .additional_mass_properties(mass)
                .additional_solver_iterations(3);
            let collider = ColliderBuilder::cuboid(hx, hy, hz)
                .density(0.0)
                .friction(0.8)
                .collision_groups(groups(DRONE, FLOOR | ROBOTS | POLES));
            let (body, collider) = world.insert(body, collider);
            let mut rng = crate::robot_rng(cfg.seed, 1_000);
            let imu = ImuModel::new(cfg.vehicle.imu.clone(), &mut rng);
            Drone {
                body,
                collider,
                motors: Motors::default(),
                imu,
                rng,
                last_velocity: Vector::ZERO,
                specific_force: [0.0, 0.0, GRAVITY],
                crashing: false,
            }
        });
        Arena {
            cfg,
            world,
            robots,
            drone,
            t_ns: 0,
            tick: 0,
            score: Score::default(),
            centres: Vec::new(),
            min_clearance: f64::INFINITY,
        }
    }

    /// Arms or disarms the motors (disarmed: thrust decays to 0).
    pub fn set_armed(&mut self, armed: bool) {
        if let Some(d) = &mut self.drone {
            d.motors.armed = armed;
        }
    }

    /// Sets the four normalised motor commands in [0, 1] (PX4 quad-X order).
    pub fn set_motor_commands(&mut self, command: [f64; 4]) {
        if let Some(d) = &mut self.drone {
            d.motors.command = command;
        }
    }

    /// The motors' actual thrust `[N]`.
    pub fn motor_thrust(&self) -> [f64; 4] {
        self.drone.as_ref().map_or([0.0; 4], |d| d.motors.thrust)
    }

    /// The drone's position, world ENU `[m]`, and velocity `[m/s]`.
    pub fn drone_state(&self) -> Option<([f64; 3], [f64; 3])> {
        let d = self.drone.as_ref()?;
        let b = &self.world.bodies[d.body];
        let (p, v) = (b.translation(), b.linvel());
        Some((
            [p.x as f64, p.y as f64, p.z as f64],
            [v.x as f64, v.y as f64, v.z as f64],
        ))
    }

    /// The drone's true state (position, attitude, velocity, body rates, motor thrust).
    pub fn drone_truth(&self) -> Option<msgs::DroneTruth> {
        let d = self.drone.as_ref()?;
        let b = &self.world.bodies[d.body];
        let (p, q, v) = (b.translation(), *b.rotation(), b.linvel());
        let w = q.inverse() * b.angvel();
        Some(msgs::DroneTruth {
            position: [p.x, p.y, p.z],
            orientation: [q.x, q.y, q.z, q.w],
            velocity: [v.x, v.y, v.z],
            angular_velocity: [w.x, w.y, w.z],
            motor_thrust: d.motors.thrust.map(|x| x as f32),
        })
    }

    /// Places the drone (tests): position world ENU `[m]`, at rest, level.
    pub fn place_drone(&mut self, position: [f64; 3]) {
        if let Some(d) = &self.drone {
            let b = &mut self.world.bodies[d.body];
            b.set_translation(
                Vector::new(position[0] as f32, position[1] as f32, position[2] as f32),
                true,
            );
            b.set_rotation(Rotation::IDENTITY, true);
            b.set_linvel(Vector::ZERO, true);
            b.set_angvel(Vector::ZERO, true);
        }
    }

    /// The IMU's turn-on biases (accelerometer, gyroscope), for tests.
    pub fn imu_constant_bias(&self) -> Option<([f64; 3], [f64; 3])> {
        self.drone.as_ref().map(|d| d.imu.constant_bias())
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
        robot_state(&self.world, r).map(|(pose, _, _)| pose)
    }

    /// Whether a robot is in the rapier world now (see the module docs, "Engagement");
    /// `None` for an unknown id or once it has left the field.
    pub fn robot_engaged(&self, id: u32) -> Option<bool> {
        let r = self.robots.get(id as usize)?;
        r.left_at.is_none().then_some(r.body.is_some())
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

    /// Advances the world by one tick: firmware, motors, physics, contacts, removal, sensors.
    pub fn step(&mut self) -> TickOutput {
        let mut out = TickOutput::default();
        let t = self.t_ns;
        let dt = self.cfg.tick_ns as f64 * 1e-9;
        // 1. Firmware: wheel speeds from the switches read during the last tick.
        for r in self.robots.iter_mut().filter(|r| r.left_at.is_none()) {
            let sw = std::mem::take(&mut r.switches);
            r.wheels = match &mut r.brain {
                Brain::Target(fw) => fw.step(t, sw, &mut r.rng),
                Brain::Obstacle(fw) => fw.step(t, sw.front_bump),
            };
        }
        // 1b. Robots near something join the rapier world, robots clear of everything leave.
        self.update_engagement();
        // 1c. Engaged robots: the wheels set the body's velocity for the solver. The others
        //     drive their exact unobstructed arc.
        for r in self.robots.iter_mut().filter(|r| r.left_at.is_none()) {
            let Some(bh) = r.body else {
                let (pose, (s, c)) =
                    crate::firmware::drive_with(r.pose, r.heading_sin_cos, r.wheels, dt);
                let v = r.wheels.forward();
                (r.pose, r.heading_sin_cos, r.velocity) = (pose, (s, c), [v * c, v * s]);
                continue;
            };
            let b = &mut self.world.bodies[bh];
            let (c, sn) = heading_cos_sin(b.rotation());
            let v = r.wheels.forward() as f32;
            let linvel = Vector::new(v * c, v * sn, 0.0);
            let angvel = Vector::new(0.0, 0.0, r.wheels.yaw_rate() as f32);
            // Only a changed velocity is written: each write is a user change that rapier
            // re-processes, and writing the value it already has changes nothing.
            if b.linvel() != linvel {
                b.set_linvel(linvel, true);
            }
            if b.angvel() != angvel {
                b.set_angvel(angvel, true);
            }
        }
        // 2. Motors and drag act on the drone over the step.
        if let Some(d) = &mut self.drone {
            let p = &self.cfg.vehicle;
            d.motors.advance(p, dt);
            let (collective, tau) = p.wrench(d.motors.thrust);
            let b = &mut self.world.bodies[d.body];
            let q = *b.rotation();
            let wake = d.motors.armed || collective > 0.0;
            let force = q * Vector::new(0.0, 0.0, collective as f32)
                - b.linvel() * p.airframe.linear_drag as f32;
            let torque = q * Vector::new(tau[0] as f32, tau[1] as f32, tau[2] as f32)
                - b.angvel() * p.airframe.angular_drag as f32;
            b.reset_forces(false);
            b.reset_torques(false);
            b.add_force(force, wake);
            b.add_torque(torque, wake);
            d.last_velocity = b.linvel();
        }
        // 3. Physics.
        self.world.step();
        self.t_ns += self.cfg.tick_ns;
        self.tick += 1;
        // 4. Contacts: bumpers (a normal into a robot's front half), the drone's touches,
        //    blocks and crashes.
        let drone_collider = self.drone.as_ref().map(|d| d.collider);
        let robot_of = |ch: ColliderHandle, robots: &[Robot]| {
            robots
                .iter()
                .position(|r| r.collider == Some(ch) || r.pole == Some(ch))
        };
        let mut presses: Vec<(usize, bool)> = Vec::new();
        let mut drone_touching: Vec<(usize, bool, bool)> = Vec::new(); // (robot, from above, into its front half)
        for pair in self.world.narrow_phase.contact_pairs() {
            if !pair.has_any_active_contact() {
                continue;
            }
            // A touch, not a speculative contact: rapier makes solver contacts up to its
            // prediction distance (2 cm) ahead, which pressed bumpers before robots met.
            let touching = |m: &&ContactManifold| m.points.iter().any(|p| p.dist <= TOUCH_DISTANCE);
            let Some(m) = pair.manifolds().iter().find(touching) else {
                continue;
            };
            let n = m.data.normal; // world frame, from collider1 towards collider2
            for (ch, sign, other) in [
                (pair.collider1, 1.0f32, pair.collider2),
                (pair.collider2, -1.0, pair.collider1),
            ] {
                let Some(i) = robot_of(ch, &self.robots) else {
                    continue;
                };
                let by_drone = Some(other) == drone_collider;
                let towards_other = n * sign;
                let front = self.robots[i].body.is_some_and(|bh| {
                    let (c, sn) = heading_cos_sin(self.world.bodies[bh].rotation());
                    towards_other.dot(Vector::new(c, sn, 0.0)) > 0.0
                });
                if by_drone {
                    // The drone is above when the normal from the robot to it points up.
                    let above = towards_other.z > 0.7;
                    drone_touching.push((i, above, front));
                    if above {
                        continue;
                    }
                }
                if Some(ch) != self.robots[i].collider || self.robots[i].body.is_none() {
                    continue; // a pole has no bumper
                }
                if front {
                    presses.push((i, by_drone));
                }
            }
        }
        for (i, by_drone) in presses {
            let r = &mut self.robots[i];
            let spinning = matches!(&r.brain, Brain::Target(fw) if fw.mode().is_spinning());
            if !r.switches.front_bump && !r.was_pressed && !spinning {
                let p =
                    self.world.bodies[r.body.expect("pressed robots have bodies")].translation();
                out.events
                    .push(game_event(self.t_ns, event_kind::BUMPER, r.id, p));
                if by_drone {
                    self.score.blocks += 1;
                }
            }
            r.switches.front_bump = true;
        }
        for r in self.robots.iter_mut() {
            r.was_pressed = r.switches.front_bump;
        }
        let mut crashing = false;
        let mut touched = vec![false; self.robots.len()];
        for &(i, from_above, front) in &drone_touching {
            if touched[i] {
                continue; // one contact a robot a tick (a pole and a body, two manifolds)
            }
            touched[i] = true;
            let r = &mut self.robots[i];
            let first = !r.drone_contact;
            let p = robot_state(&self.world, r)
                .map(|(p, _, _)| Vector::new(p.x as f32, p.y as f32, 0.0))
                .unwrap_or(Vector::ZERO);
            match r.brain {
                Brain::Obstacle(_) => {
                    crashing = true;
                    if first {
                        self.score.crashes += 1;
                        out.events
                            .push(game_event(self.t_ns, event_kind::CRASH, r.id, p));
                    }
                }
                Brain::Target(ref fw) if from_above => {
                    r.switches.top_touch = true;
                    if first && !fw.mode().is_spinning() {
                        self.score.top_touches += 1;
                        out.events
                            .push(game_event(self.t_ns, event_kind::TOP_TOUCH, r.id, p));
                    }
                }
                Brain::Target(_) if first && !front => {
                    self.score.violations += 1;
                    out.events
                        .push(game_event(self.t_ns, event_kind::VIOLATION, r.id, p));
                }
                Brain::Target(_) => {}
            }
        }
        for (r, &t) in self.robots.iter_mut().zip(&touched) {
            r.drone_contact = t;
        }
        if let Some(d) = &mut self.drone {
            d.crashing = crashing;
        }
        // 5. Removal once fully off the field; targets over green (y > size) score.
        let size = self.cfg.size as f32;
        for r in self.robots.iter_mut().filter(|r| r.left_at.is_none()) {
            let Some((pose, _, _)) = robot_state(&self.world, r) else {
                continue;
            };
            let p = Vector::new(pose.x as f32, pose.y as f32, ROBOT_CENTER_Z);
            let out_of = |v: f32| v < -ROBOT_RADIUS || v > size + ROBOT_RADIUS;
            if out_of(p.x) || out_of(p.y) {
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
                out.events.push(game_event(self.t_ns, kind, r.id, p));
                disengage(&mut self.world, r);
                r.left_at = Some([p.x, p.y]);
            }
        }
        // 6. Sensors, stamped at the end of the tick.
        self.sample_sensors(dt, &mut out);
        if let Some(c) = self.obstacle_clearance() {
            self.min_clearance = self.min_clearance.min(c);
        }
        out
    }

    /// The distance between the drone's box and the nearest obstacle robot (its body, a
    /// 0.17 m cylinder up to the top plate, and its pole, a 0.05 m one up to its height) now
    /// `[m]`; 0 in contact. The box is taken level (its yaw kept, its tilt ignored). `None`
    /// without a drone or obstacles.
    pub fn obstacle_clearance(&self) -> Option<f64> {
        let d = self.drone.as_ref()?;
        let b = &self.world.bodies[d.body];
        let (p, yaw) = (b.translation(), yaw_of(b.rotation()));
        let [hx, hy, hz] = DRONE_HALF_EXTENTS.map(f64::from);
        let (bottom, top) = (p.z as f64 - hz, p.z as f64 + hz);
        let (c, sn) = (yaw.cos(), yaw.sin());
        let mut best: Option<f64> = None;
        for r in &self.robots {
            if !matches!(r.brain, Brain::Obstacle(_)) || r.left_at.is_some() {
                continue;
            }
            let Some((pose, _, _)) = robot_state(&self.world, r) else {
                continue;
            };
            // The obstacle's axis in the box's frame; the horizontal gap to the box.
            let (dx, dy) = (pose.x - p.x as f64, pose.y - p.y as f64);
            let (lx, ly) = (c * dx + sn * dy, -sn * dx + c * dy);
            let h = ((lx.abs() - hx).max(0.0)).hypot((ly.abs() - hy).max(0.0));
            let part = |radius: f64, height: f64| {
                let gap_h = (h - radius).max(0.0);
                let gap_v = (bottom - height).max(0.0) + (0.0 - top).max(0.0);
                gap_h.hypot(gap_v)
            };
            let mut c = part(f64::from(ROBOT_RADIUS), f64::from(ROBOT_TOP));
            if r.pole_height > 0.0 {
                c = c.min(part(f64::from(POLE_RADIUS), f64::from(r.pole_height)));
            }
            best = Some(best.map_or(c, |b: f64| b.min(c)));
        }
        best
    }

    /// The smallest [`Arena::obstacle_clearance`] over the ticks so far `[m]` (infinite
    /// before the first).
    pub fn min_obstacle_clearance(&self) -> f64 {
        self.min_clearance
    }

    /// Engages every robot that something could touch within the next ticks and disengages
    /// those clear of everything for [`DISENGAGE_TICKS`] (see the module docs).
    fn update_engagement(&mut self) {
        let mut centres = std::mem::take(&mut self.centres);
        centres.clear();
        centres.extend(
            self.robots
                .iter()
                .map(|r| robot_state(&self.world, r).map(|(p, _, _)| [p.x, p.y])),
        );
        let drone_box = self
            .drone
            .as_ref()
            // From the body's pose, not the collider's: a drone placed by hand (tests) has
            // its collider moved only by the next step. The box is centred on the body.
            .map(|d| {
                let pose = self.world.bodies[d.body].position();
                self.world.colliders[d.collider].shape().compute_aabb(pose)
            });
        let footprint = 2.0 * ROBOT_RADIUS as f64;
        for i in 0..self.robots.len() {
            let Some([x, y]) = centres[i] else { continue };
            // Clearance to the nearest other robot's footprint and to the drone's box `[m]`.
            let nearest_sq = centres
                .iter()
                .enumerate()
                .filter_map(|(j, c)| c.filter(|_| j != i))
                .map(|[xj, yj]| (x - xj).powi(2) + (y - yj).powi(2))
                .fold(f64::INFINITY, f64::min);
            let mut gap = nearest_sq.sqrt() - footprint;
            let r = &self.robots[i];
            if let Some(a) = &drone_box {
                let rr = ROBOT_RADIUS as f64;
                let top = match r.brain {
                    Brain::Obstacle(_) => r.pole_height.max(ROBOT_TOP) as f64,
                    Brain::Target(_) => ROBOT_TOP as f64,
                };
                let lo = [x - rr, y - rr, (ROBOT_CENTER_Z - ROBOT_RADIUS) as f64];
                let hi = [x + rr, y + rr, top];
                let (amin, amax) = (a.mins.to_array(), a.maxs.to_array());
                // The boxes' separation along the axis that separates them most: never more
                // than their true distance, so the test errs towards engaging.
                let sep = (0..3)
                    .map(|k| (lo[k] - amax[k] as f64).max(amin[k] as f64 - hi[k]))
                    .fold(f64::NEG_INFINITY, f64::max);
                gap = gap.min(sep);
            }
            let r = &mut self.robots[i];
            if self.cfg.engage_all {
                gap = f64::NEG_INFINITY;
            }
            if gap < DISENGAGE_MARGIN {
                r.clear_ticks = 0;
                if gap < ENGAGE_MARGIN && r.body.is_none() {
                    engage(&mut self.world, r);
                }
            } else {
                r.clear_ticks = r.clear_ticks.saturating_add(1);
                if r.body.is_some() && r.clear_ticks >= DISENGAGE_TICKS {
                    disengage(&mut self.world, r);
                }
            }
        }
        self.centres = centres;
    }

    fn every(&self, rate: f64) -> bool {
        let n = ((1e9 / self.cfg.tick_ns as f64) / rate).round().max(1.0) as u64;
        self.tick.is_multiple_of(n)
    }

    fn sample_sensors(&mut self, dt: f64, out: &mut TickOutput) {
        let imu_due = self.every(self.cfg.vehicle.imu.rate);
        let range_due = self.every(self.cfg.vehicle.rangefinder.rate);
        let Some(d) = &mut self.drone else { return };
        let b = &self.world.bodies[d.body];
        let q = *b.rotation();
        let inv = q.inverse();
        // Specific force: acceleration over the tick minus gravity, in the body frame.
        let a = (b.linvel() - d.last_velocity) / dt as f32 - Vector::new(0.0, 0.0, -GRAVITY as f32);
        let f = inv * a;
        d.specific_force = [f.x as f64, f.y as f64, f.z as f64];
        let header = Header {
            stamp_ns: self.t_ns,
            ..Default::default()
        };
        if imu_due {
            let w = inv * b.angvel();
            let (acc, gyro) = d.imu.sample(
                d.specific_force,
                [w.x as f64, w.y as f64, w.z as f64],
                &mut d.rng,
            );
            out.imu = Some(Imu {
                header,
                accel: acc.map(|x| x as f32),
                gyro: gyro.map(|x| x as f32),
                temperature: f32::NAN,
                reserved: 0,
            });
        }
        if range_due {
            // The sensor sits at the bottom centre of the frame and looks along body −z.
            let down = q * Vector::new(0.0, 0.0, -1.0);
            let origin = b.translation() + down * (DRONE_HALF_EXTENTS[2] + 1e-3);
            let ray = Ray::new(origin, down);
            let rf = &self.cfg.vehicle.rangefinder;
            let filter = QueryFilter::default().exclude_rigid_body(d.body);
            let max_toi = rf.max_range as f32;
            let in_world = self
                .world
                .cast_ray(&ray, max_toi, true, filter)
                .map(|(_, toi)| toi);
            let hit = self
                .robots
                .iter()
                .filter(|r| r.left_at.is_none() && r.body.is_none())
                .filter_map(|r| cast_free_robot(r, &ray, max_toi))
                .chain(in_world)
                .min_by(f32::total_cmp)
                .map(|toi| toi as f64 + 1e-3);
            out.range = Some(Range {
                header,
                distance: rf.reading(hit, &mut d.rng),
                min_distance: rf.min_range as f32,
                max_distance: rf.max_range as f32,
                sigma: rf.sigma as f32,
            });
        }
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
        if let Some(d) = self.drone_truth() {
            t.drone = d;
        }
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
            match robot_state(&self.world, r) {
                Some((p, v, yaw_rate)) => {
                    slot.position = [p.x as f32, p.y as f32, 0.0];
                    slot.heading = p.heading as f32;
                    slot.velocity = [v[0] as f32, v[1] as f32];
                    slot.yaw_rate = yaw_rate as f32;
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
                    violations: self.score.violations,
                    count: chunk.len() as u32,
                    ..Default::default()
                };
                e.events[..chunk.len()].copy_from_slice(chunk);
                e
            })
            .collect()
    }
}
