//! # mission: Mission 7, from the pad to the landing
//!
//! The pure state machine the `mission` stage runs (`stack::mission_stage`): the autopilot's
//! status, estimate and command acknowledgements, the `tracks`, the rangefinder and the IMU in;
//! `decision` goals (for `traj`), `vehicle_command`s (for `mavlink_link`) and `maneuver`s (for the
//! tracker) out. The clock is an argument ([`Mission::tick`]), as in `traj::stream::Streamer`.
//!
//! - **Preflight**: wait for the link and a finite estimate; stream the pad as a goal for
//!   `offboard_prestream` (PX4 refuses OFFBOARD without a setpoint stream); ARM, then OFFBOARD;
//!   refusals are retried 5 times a second apart, then the mission stops.
//! - **Take off** to the cruise height (above the obstacles' 2 m poles).
//! - **Herd**: ask the planner (`mdp::decide`) at every `replan_period` and after every maneuver,
//!   then fly its choice:
//!   - *top touch*: fly over the target (at the hover height when the straight path keeps the
//!     clearance from every obstacle, else at the cruise height), follow it (its predicted
//!     velocity as feed-forward), descend at `descent_speed` while following, and climb back to
//!     the hover height on contact. The contact is sensed: the rangefinder (at the bottom of the
//!     frame) reads under `touch_range` or nothing (below its minimum range) while the estimate
//!     says the drone is above the floor by a plate's height;
//!   - *block*: fly over the landing point in the target's path, land there `block_lead_time`
//!     before the bumper is due, wait for the bump (an IMU jolt, or the target's track within
//!     contact distance), take off;
//!   - *revisit* / *search* / *wait*: fly over the planner's point at the cruise height.
//!   Each sensed contact is published as a [`Maneuver`].
//! - **Land** `land_before_end` before the game's end (or when told to): fly to the nearest point
//!   clear of every robot, command LAND, wait for the disarm.
//! - **Failsafes**: a lost link or the autopilot leaving OFFBOARD stops the mission (PX4's own
//!   failsafe decides); an auto-disarm on the floor mid-game (PX4's `COM_DISARM_LAND`) re-arms.
//!
//! Never read: the simulator's truth and events.
#![warn(missing_docs)]

use mdp::{Action, Choice, PlannerConfig, Situation, Target};
use msgs::{
    Decision, Header, Imu, Maneuver, Range, Tracks, VehicleCommand, VehicleCommandAck,
    VehicleLocalPosition, VehicleStatus, action, command_result, flight_mode, link_state,
    maneuver_evidence, maneuver_kind, mission_phase, vehicle_command,
};
use serde::{Deserialize, Serialize};

/// The mission's settings (`mission.toml [herding]`). Heights are of the drone's resting
/// position on the floor (its home), so 0 is standing on the floor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionConfig {
    /// Transit height, above the obstacles' poles (up to 2 m) `[m]`.
    pub cruise_height: f64,
    /// Height over a target between touches, and of low transits `[m]`.
    pub hover_height: f64,
    /// Descent speed onto a top plate `[m/s]`.
    pub descent_speed: f64,
    /// A rangefinder reading under this (or none: below its minimum) is the plate `[m]`.
    pub touch_range: f64,
    /// Height band of the estimate in which a short reading is a plate, not the floor `[m]`.
    pub plate_height: [f64; 2],
    /// Horizontal distance over the target at which the descent starts `[m]`.
    pub arrival_radius: f64,
    /// Give up a touch descent after this long `[s]`.
    pub touch_timeout: f64,
    /// Give up waiting for a bump this long after it was due `[s]`.
    pub block_timeout: f64,
    /// Horizontal specific force that is a bump while standing `[m/s^2]`.
    pub bump_acceleration: f64,
    /// Replan period while flying to a target `[s]`.
    pub replan_period: f64,
    /// Goals farther than this are flown facing them, so that the forward stereo pair
    /// (vision's only obstacle sensor) looks where the drone goes; nearer ones keep the yaw `[m]`.
    pub face_distance: f64,
    /// Near goals of a top touch or a block within this of the obstacles' circle are flown
    /// facing up the circle, where the obstacles come from (they drive clockwise), so that the
    /// forward stereo pair sees one coming; 0 = off (near goals keep the yaw), the default:
    /// at 1.5 m it cost 1.1 targets a game at perfect information (the yaw turns slow the
    /// maneuvers' plans) `[m]`.
    pub watch_band: f64,
    /// How far up the circle the drone looks from such a goal: the arc length to the point it
    /// faces `[m]`.
    pub watch_distance: f64,
    /// Start landing this long before the game's end `[s]` (at most a tenth of the game).
    pub land_before_end: f64,
    /// Distance from every robot of the final landing point `[m]`.
    pub land_clearance: f64,
    /// Goal repeat period while it does not change `[s]`.
    pub goal_repeat: f64,
    /// The planner.
    pub planner: PlannerConfig,
}

impl Default for MissionConfig {
    fn default() -> Self {
        MissionConfig {
            cruise_height: 2.9,
            hover_height: 0.8,
            descent_speed: 0.6,
            touch_range: 0.06,
            plate_height: [0.05, 0.11],
            arrival_radius: 0.2,
            touch_timeout: 3.0,
            block_timeout: 2.0,
            bump_acceleration: 5.0,
            replan_period: 1.0,
            face_distance: 2.0,
            watch_band: 0.0,
            watch_distance: 3.5,
            land_before_end: 12.0,
            land_clearance: 1.5,
            goal_repeat: 1.0,
            planner: PlannerConfig::default(),
        }
    }
}

impl MissionConfig {
    /// Out-of-range settings, each as `` `key` = value is out of range: allowed lo ..= hi unit ``.
    pub fn check(&self) -> Vec<String> {
        let mut e = Vec::new();
        let mut r = |k: &str, v: f64, lo: f64, hi: f64, unit: &str| {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                e.push(format!(
                    "`herding.{k}` = {v} is out of range: allowed {lo} ..= {hi} {unit}"
                ));
            }
        };
        r("cruise_height", self.cruise_height, 0.3, 10.0, "m");
        r(
            "hover_height",
            self.hover_height,
            0.3,
            self.cruise_height,
            "m",
        );
        r("descent_speed", self.descent_speed, 0.1, 2.0, "m/s");
        r("touch_range", self.touch_range, 0.0, 0.5, "m");
        r("plate_height[0]", self.plate_height[0], 0.0, 1.0, "m");
        r(
            "plate_height[1]",
            self.plate_height[1],
            self.plate_height[0],
            1.0,
            "m",
        );
        r("arrival_radius", self.arrival_radius, 0.02, 2.0, "m");
        r("touch_timeout", self.touch_timeout, 0.5, 30.0, "s");
        r("block_timeout", self.block_timeout, 0.1, 30.0, "s");
        r(
            "bump_acceleration",
            self.bump_acceleration,
            0.1,
            50.0,
            "m/s^2",
        );
        r("replan_period", self.replan_period, 0.05, 10.0, "s");
        r("face_distance", self.face_distance, 0.0, 30.0, "m");
        r("watch_band", self.watch_band, 0.0, 20.0, "m");
        r("watch_distance", self.watch_distance, 0.1, 30.0, "m");
        r("land_before_end", self.land_before_end, 0.0, 120.0, "s");
        r("land_clearance", self.land_clearance, 0.0, 10.0, "m");
        r("goal_repeat", self.goal_repeat, 0.05, 10.0, "s");
        e.extend(
            self.planner
                .check()
                .into_iter()
                .map(|s| s.replace("`planner.", "`herding.planner.")),
        );
        e
    }
}

/// The arena as the mission needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    /// Side of the square field `[m]` (green edge at y = size).
    pub size: f64,
    /// Game length `[s]`; the game starts at time 0 of the run's clock.
    pub game_length: f64,
    /// Radius of the circle about the field's centre the obstacles drive clockwise on `[m]`.
    pub obstacle_circle_radius: f64,
}

/// The yaw a near touch or block goal at `at` (world ENU `[m]`) is flown with: facing the point
/// `watch_distance` up the obstacles' circle (counter-clockwise, where they come from) from the
/// circle point nearest `at`, when `at` lies within `watch_band` of the circle; `None` otherwise
/// (world ENU `[rad]`).
pub fn watch_yaw(cfg: &MissionConfig, field: &Field, at: [f64; 2]) -> Option<f64> {
    let r = field.obstacle_circle_radius;
    if cfg.watch_band <= 0.0 || r <= 0.0 {
        return None;
    }
    let c = field.size / 2.0;
    let (dx, dy) = (at[0] - c, at[1] - c);
    if (dx.hypot(dy) - r).abs() > cfg.watch_band {
        return None;
    }
    let phi = dy.atan2(dx) + cfg.watch_distance / r;
    let (ux, uy) = (c + r * phi.cos(), c + r * phi.sin());
    Some((uy - at[1]).atan2(ux - at[0]))
}

/// How the mission went, for the run's summary.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MissionReport {
    /// Current (or final) phase.
    pub phase: String,
    /// Landed and disarmed after the game.
    pub completed: bool,
    /// Why the mission stopped early.
    pub aborted: Option<String>,
    /// Commands sent and their results.
    pub commands: Vec<String>,
    /// Planner calls `[-]`.
    pub decisions: u64,
    /// Touches sensed (published) `[-]`.
    pub touches: u32,
    /// Blocks sensed (published) `[-]`.
    pub blocks: u32,
    /// Touch descents that ended without a contact `[-]`.
    pub touch_misses: u32,
    /// Blocks whose target never bumped `[-]`.
    pub block_misses: u32,
    /// Re-arms after an auto-disarm on the floor `[-]`.
    pub rearms: u32,
    /// Choices by kind: touch, block, revisit, search, wait `[-]`.
    pub choices: [u32; 5],
    /// Mission ticks flying a top touch, by what held the descent back (the first gate
    /// that failed, in [`TOUCH_HOLDS`]'s order), the last entry the ticks it began `[-]`.
    pub touch_holds: [u32; TOUCH_HOLDS.len()],
    /// Top-touch descents by how they ended, in [`TOUCH_ENDS`]'s order `[-]`.
    pub touch_ends: [u32; TOUCH_ENDS.len()],
    /// Time the mission ended `[s]`.
    pub finished_at: Option<f64>,
}

/// What holds a top touch's descent back, in the order the gates are checked (the names of
/// [`MissionReport::touch_holds`]' entries): not yet within `arrival_radius` of the target,
/// moving relative to it, off the hover height, the target spinning, its timer reversal due
/// within the touch timeout, an obstacle near, another robot below the drone, another robot
/// beside the target over the descent and climb; `descend` the ticks the descent began.
pub const TOUCH_HOLDS: [&str; 9] = [
    "far",
    "moving",
    "height",
    "spinning",
    "reversal",
    "obstacle",
    "robot_below",
    "robot_beside",
    "descend",
];

/// How a top touch's descent ends (the names of [`MissionReport::touch_ends`]' entries): on
/// the plate (a touch), given up for another robot near, the timeout, the floor reached, the
/// target more than 0.45 m off, an obstacle near, the target's track gone, or abandoned by the
/// obstacle keep-clear.
pub const TOUCH_ENDS: [&str; 8] = [
    "touched",
    "robot_near",
    "timeout",
    "floor",
    "lost_target",
    "obstacle",
    "track_gone",
    "keep_clear",
];

/// Index of [`TOUCH_HOLDS`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Hold {
    Far,
    Moving,
    Height,
    Spinning,
    Reversal,
    Obstacle,
    RobotBelow,
    RobotBeside,
    Descend,
}

#[derive(Debug, Clone, PartialEq)]
enum Herd {
    Select,
    /// Flying to the choice (over the target or the landing point, or to the point).
    Transit {
        choice: Choice,
        target: Option<u32>,
        planned_ns: u64,
    },
    Descend {
        target: u32,
        since: u64,
        z0: f64,
    },
    Climb {
        target: u32,
    },
    BlockDescend {
        target: u32,
        land: [f64; 2],
        bump_due: f64,
    },
    BlockWait {
        target: u32,
        land: [f64; 2],
        bump_due: f64,
        since: u64,
    },
    BlockTakeoff {
        land: [f64; 2],
    },
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    WaitLink,
    Prestream { since: u64 },
    Arming,
    Offboard,
    Takeoff,
    Herd(Herd),
    LandTransit { point: [f64; 2] },
    Landing,
    Done,
    Stopped,
}

/// One tick's outputs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Output {
    /// A goal for `traj`.
    pub decision: Option<Decision>,
    /// A command for the autopilot.
    pub command: Option<VehicleCommand>,
    /// A sensed touch or block.
    pub maneuver: Option<Maneuver>,
}

/// An obstacle seen within this long `[s]` that lies by the keep-clear escape's point makes the
/// drone climb in place instead (see `Mission::keep_clear`).
const BOXED_IN_AGE: f64 = 1.0;

const MAX_ATTEMPTS: u32 = 5;
const RETRY_DELAY_NS: u64 = 1_000_000_000;
const PRESTREAM_NS: u64 = 500_000_000;

/// A goal: where, how it moves, what for.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Goal {
    action: u32,
    target: u32,
    position: [f64; 3],
    velocity: [f64; 3],
    at_ns: u64,
    value: f64,
    success: f64,
}

impl Goal {
    /// A point to fly to and hold, for no target (`GOTO`), stamped `at_ns` `[ns]`.
    fn goto(position: [f64; 3], at_ns: u64) -> Self {
        Goal {
            action: action::GOTO,
            target: u32::MAX,
            position,
            velocity: [0.0; 3],
            at_ns,
            value: f64::NAN,
            success: f64::NAN,
        }
    }
}

/// The state machine.
pub struct Mission {
    cfg: MissionConfig,
    field: Field,
    phase: Phase,
    status: Option<VehicleStatus>,
    local: Option<VehicleLocalPosition>,
    /// Horizontal acceleration from the estimate's velocity (differenced, each sample at most
    /// 10 m/s², low-passed over 0.05 s), world ENU `[m/s^2]`.
    accel: [f64; 2],
    tracks: Option<Tracks>,
    range: Option<(u64, f32)>,
    imu: Option<Imu>,
    bump: BumpDetector,
    home: [f64; 3],
    waiting_for: Option<(u32, u16)>,
    attempts: u32,
    next_request: u32,
    retry: Option<(u16, u64)>,
    seen_offboard: bool,
    last_goal: Option<(u64, Goal)>,
    last_choice: Option<Choice>,
    report: MissionReport,
    /// The position of the target being worked on when last seen (re-association).
    last_target_position: Option<[f64; 2]>,
    /// The time of the current tick `[s]` (for the log lines).
    now_s: f64,
    /// The yaw the last far goal was flown with, world ENU `[rad]`.
    travel_yaw: Option<f64>,
    /// The keep-clear layer is moving the drone away from an obstacle at the cruise height
    /// (it was high when the threat began): it stays there until the threat is over.
    clear_high: bool,
    /// This tick's goal is the keep-clear layer's escape: flown holding the yaw (facing it, a
    /// turn of 130° stretched the plan, which went on accelerating toward the pole for 0.4 s
    /// and could not stop short of it: seed 13 with `high_transit_time = 3.5`, 367 s).
    escaping: bool,
    /// The distance from the obstacle the keep-clear layer's escape aims at, fixed when the
    /// threat began `[m]`.
    escape_radius: Option<f64>,
    /// Where the drone climbs in place out of a threat because the escape point away from it
    /// lies within the clearance of another obstacle, world ENU `[m]`.
    escape_up_at: Option<[f64; 2]>,
    /// Where the transit's climb to the cruise height began, world ENU `[m]`: the climb's goal
    /// stays there (one recomputed from the drone's own position every tick was replanned
    /// every tick and overshot the cruise height by 1.9 m).
    climb_at: Option<[f64; 2]>,
}

/// A transit crosses at the cruise height only once its climb has slowed to this vertical
/// speed `[m/s]`: a plan to the far goal that began climbing at 1.5 m/s rose 1.9 m over the
/// cruise height before it came down (a single polynomial to a goal 7 m away brakes the climb
/// over its whole duration).
const CLIMB_SETTLED: f64 = 0.3;

/// Standard gravity `[m/s^2]`.
const G: f64 = 9.80665;
/// Least vertical specific force of a bump while standing `[m/s^2]` (g less 1 m/s²: a bump
/// presses the box onto its legs; the landing's motor idle unloads them).
const BUMP_MIN_VERTICAL: f64 = G - 1.0;
/// A vertical specific force off g by more than this is a transient, not standing `[m/s^2]`.
const BUMP_QUIET_VERTICAL: f64 = 2.0;
/// Vertical quiet before a horizontal jolt counts as a bump `[ns]` (0.3 s).
const BUMP_SETTLE_NS: u64 = 300_000_000;

/// The bump of a robot's bumper against the standing drone, from the IMU alone.
///
/// A bump pushes the box sideways and presses it onto its legs: the horizontal specific force
/// jumps (10–23 m/s² in the simulator's bumps) while the vertical one stays at or above g.
/// What else jolts a standing drone comes with a vertical transient first: a bounce off the
/// floor (free fall, then the impact), the autopilot idling its motors once it detects the
/// landing (the legs unload by 2–6 m/s², with 2–6 m/s² horizontally). So a horizontal jolt
/// over the threshold counts only after 0.3 s of vertical quiet (within 2 m/s² of g) and with
/// the vertical force above g − 1 m/s².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BumpDetector {
    /// Horizontal specific force that is a bump `[m/s^2]`.
    threshold: f64,
    /// Stamp of the last sample off g vertically by more than `BUMP_QUIET_VERTICAL` `[ns]`.
    unquiet_ns: u64,
    /// Stamp of the last bump `[ns]`.
    bump_ns: Option<u64>,
}

impl BumpDetector {
    /// A detector for horizontal jolts over `threshold` `[m/s^2]`.
    pub fn new(threshold: f64) -> BumpDetector {
        BumpDetector {
            threshold,
            unquiet_ns: 0,
            bump_ns: None,
        }
    }

    /// One IMU sample (body frame, FLU; a standing drone reads +g on z). Non-finite samples
    /// are ignored.
    pub fn on_imu(&mut self, i: &Imu) {
        let (h, z) = (
            f64::from(i.accel[0]).hypot(f64::from(i.accel[1])),
            f64::from(i.accel[2]),
        );
        if !(h.is_finite() && z.is_finite()) {
            return;
        }
        let t = i.header.stamp_ns;
        let quiet = t.saturating_sub(self.unquiet_ns) >= BUMP_SETTLE_NS;
        if quiet && h > self.threshold && z > BUMP_MIN_VERTICAL {
            self.bump_ns = Some(t);
        }
        if (z - G).abs() > BUMP_QUIET_VERTICAL {
            self.unquiet_ns = t;
        }
    }

    /// Whether a bump was felt at or after `since` `[ns]` and within 50 ms of `now` `[ns]`.
    pub fn felt_since(&self, since: u64, now: u64) -> bool {
        self.bump_ns
            .is_some_and(|b| b >= since && now.saturating_sub(b) < 50_000_000)
    }
}

/// A new travel yaw within this of the last one keeps the last (no replan for a few degrees)
/// `[rad]`.
pub const TRAVEL_YAW_HYSTERESIS: f64 = 0.35;

/// `sit` without the target `id` (the other robots around it).
fn without(sit: &Situation, id: u32) -> Situation {
    Situation {
        targets: sit.targets.iter().filter(|o| o.id != id).cloned().collect(),
        ..sit.clone()
    }
}

/// The horizontal deceleration a stop is assumed to reach `[m/s^2]`.
const STOP_BRAKE: f64 = 2.5;
/// How fast a stop's horizontal acceleration is assumed to change `[m/s^3]`: `traj`'s plans
/// are jerk-limited, and from 3.7 m/s² toward a pole the escape's plans took 0.38 s to stop
/// accelerating and 0.4 s more to brake at 2.5 m/s² (detector level, seed 137, 559 s).
const STOP_JERK: f64 = 7.0;

/// The step of [`stop_path`]'s positions `[s]`: fine enough that a drone at 5 m/s cannot pass
/// a pole between two of them unseen.
const STOP_PATH_STEP: f64 = 0.05;

/// Where a drone at `here` `[m]` moving at `vel` `[m/s]` and accelerating at `acc` `[m/s^2]`
/// (world ENU, horizontal) is at every [`STOP_PATH_STEP`] from now for `steps` steps if it
/// starts stopping now: its acceleration turns, at [`STOP_JERK`], to a braking of
/// [`STOP_BRAKE`] against its velocity until it stands `[m]`.
fn stop_path(here: [f64; 2], vel: [f64; 2], acc: [f64; 2], steps: usize) -> Vec<[f64; 2]> {
    const DT: f64 = 0.01;
    let (mut p, mut v, mut a) = (here, vel, acc);
    let mut out = Vec::with_capacity(steps + 1);
    out.push(p);
    for _ in 0..steps {
        for _ in 0..5 {
            let s = v[0].hypot(v[1]);
            if s <= STOP_BRAKE * DT && a[0] * v[0] + a[1] * v[1] <= 0.0 {
                v = [0.0; 2];
                a = [0.0; 2];
                continue;
            }
            let want = [-STOP_BRAKE * v[0] / s, -STOP_BRAKE * v[1] / s];
            let da = [want[0] - a[0], want[1] - a[1]];
            let n = da[0].hypot(da[1]);
            let k = if n > STOP_JERK * DT {
                STOP_JERK * DT / n
            } else {
                1.0
            };
            a = [a[0] + da[0] * k, a[1] + da[1] * k];
            p = [
                p[0] + (v[0] + 0.5 * a[0] * DT) * DT,
                p[1] + (v[1] + 0.5 * a[1] * DT) * DT,
            ];
            v = [v[0] + a[0] * DT, v[1] + a[1] * DT];
        }
        out.push(p);
    }
    out
}

/// The nearest obstacle that comes within `c` `[m]` (plus its margin) of a drone on `path`
/// (its positions every [`STOP_PATH_STEP`] from now, [`stop_path`]; each obstacle at its own
/// velocity): its distance less its margin `[m]`, its position and its margin. What
/// [`Mission::keep_clear`] escapes from.
fn threat(sit: &Situation, path: &[[f64; 2]], c: f64) -> Option<(f64, [f64; 2], f64)> {
    let start = path.first().copied().unwrap_or_default();
    let reach = path.iter().map(|q| hyp(*q, start)).fold(0.0, f64::max);
    let horizon = path.len().saturating_sub(1) as f64 * STOP_PATH_STEP;
    sit.obstacles
        .iter()
        // Those that cannot come within `c` whatever the path does left out first (the same
        // answer with less work: with the plausible arcs a situation can hold ~100).
        .filter(|o| {
            let drives = o.velocity[0].hypot(o.velocity[1]) * horizon;
            hyp(o.position, start) - o.margin - reach - drives < c + 0.01
        })
        .map(|o| {
            let d = path
                .iter()
                .enumerate()
                .map(|(k, q)| hyp(o.at(k as f64 * STOP_PATH_STEP), *q))
                .fold(f64::INFINITY, f64::min);
            (d - o.margin, o.position, o.margin)
        })
        .filter(|(d, _, _)| *d < c)
        .min_by(|a, b| a.0.total_cmp(&b.0))
}

fn hyp(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

impl Mission {
    /// A mission that starts when the link is up.
    pub fn new(cfg: MissionConfig, field: Field) -> Mission {
        Mission {
            bump: BumpDetector::new(cfg.bump_acceleration),
            cfg,
            field,
            phase: Phase::WaitLink,
            status: None,
            local: None,
            accel: [0.0; 2],
            tracks: None,
            range: None,
            imu: None,
            home: [0.0; 3],
            waiting_for: None,
            attempts: 0,
            next_request: 1,
            retry: None,
            seen_offboard: false,
            last_goal: None,
            last_choice: None,
            travel_yaw: None,
            clear_high: false,
            escaping: false,
            escape_radius: None,
            escape_up_at: None,
            climb_at: None,
            report: MissionReport {
                phase: "wait_link".into(),
                ..Default::default()
            },
            last_target_position: None,
            now_s: 0.0,
        }
    }

    /// The report so far.
    pub fn report(&self) -> &MissionReport {
        &self.report
    }

    /// Still running (not done, not stopped).
    pub fn active(&self) -> bool {
        !matches!(self.phase, Phase::Done | Phase::Stopped)
    }

    /// The newest vehicle status.
    pub fn on_status(&mut self, s: &VehicleStatus) {
        self.status = Some(*s);
    }
    /// The newest autopilot estimate.
    pub fn on_local(&mut self, l: &VehicleLocalPosition) {
        if l.position.iter().chain(&l.velocity).all(|x| x.is_finite()) {
            self.accel = match self.local {
                Some(o) if l.header.stamp_ns > o.header.stamp_ns => {
                    let dt = (l.header.stamp_ns - o.header.stamp_ns) as f64 * 1e-9;
                    if dt <= 0.2 {
                        let w = dt / (dt + 0.05);
                        // Each sample at most 10 m/s² (twice what the autopilot commands): a
                        // reset estimate's jump is not an acceleration.
                        let raw = [0, 1].map(|k| f64::from(l.velocity[k] - o.velocity[k]) / dt);
                        let n = raw[0].hypot(raw[1]);
                        let k = if n > 10.0 { 10.0 / n } else { 1.0 };
                        [
                            self.accel[0] + w * (raw[0] * k - self.accel[0]),
                            self.accel[1] + w * (raw[1] * k - self.accel[1]),
                        ]
                    } else {
                        [0.0; 2]
                    }
                }
                Some(o) if l.header.stamp_ns == o.header.stamp_ns => self.accel,
                _ => [0.0; 2],
            };
            self.local = Some(*l);
        }
    }
    /// The newest tracks.
    pub fn on_tracks(&mut self, t: &Tracks) {
        self.tracks = Some(*t);
    }
    /// A rangefinder sample.
    pub fn on_range(&mut self, r: &Range) {
        self.range = Some((r.header.stamp_ns, r.distance));
    }
    /// An IMU sample.
    pub fn on_imu(&mut self, i: &Imu) {
        self.imu = Some(*i);
        self.bump.on_imu(i);
    }

    /// A command outcome; may answer with the next command.
    pub fn on_ack(&mut self, a: &VehicleCommandAck, now: u64) -> Option<VehicleCommand> {
        let (id, cmd) = self.waiting_for?;
        if a.request_id != id {
            return None;
        }
        self.waiting_for = None;
        self.report.commands.push(format!(
            "{}: {}",
            vehicle_command::name(cmd),
            command_result::name(a.result)
        ));
        if a.result != command_result::ACCEPTED {
            if self.attempts >= MAX_ATTEMPTS {
                self.stop(
                    now,
                    format!(
                        "{} failed {} times (last: {})",
                        vehicle_command::name(cmd),
                        self.attempts,
                        command_result::name(a.result)
                    ),
                );
                return None;
            }
            self.retry = Some((cmd, now + RETRY_DELAY_NS));
            return None;
        }
        self.attempts = 0;
        match (cmd, &self.phase) {
            (vehicle_command::ARM, Phase::Arming) => {
                self.set_phase(Phase::Offboard);
                Some(self.request(vehicle_command::SET_MODE_OFFBOARD, now, true))
            }
            (vehicle_command::SET_MODE_OFFBOARD, Phase::Offboard) => {
                self.set_phase(Phase::Takeoff);
                None
            }
            _ => None,
        }
    }

    fn request(&mut self, command: u16, now: u64, fresh: bool) -> VehicleCommand {
        if fresh {
            self.attempts = 0;
        }
        self.attempts += 1;
        let id = self.next_request;
        self.next_request += 1;
        self.waiting_for = Some((id, command));
        VehicleCommand {
            header: Header {
                stamp_ns: now,
                ..Default::default()
            },
            command,
            reserved0: 0,
            request_id: id,
        }
    }

    fn phase_name(p: &Phase) -> &'static str {
        match p {
            Phase::WaitLink => "wait_link",
            Phase::Prestream { .. } => "prestream",
            Phase::Arming => "arming",
            Phase::Offboard => "offboard",
            Phase::Takeoff => "takeoff",
            Phase::Herd(h) => match h {
                Herd::Select => "select",
                Herd::Transit { .. } => "transit",
                Herd::Descend { .. } => "touch_descent",
                Herd::Climb { .. } => "climb",
                Herd::BlockDescend { .. } => "block_descent",
                Herd::BlockWait { .. } => "block_wait",
                Herd::BlockTakeoff { .. } => "block_takeoff",
            },
            Phase::LandTransit { .. } => "land_transit",
            Phase::Landing => "landing",
            Phase::Done => "done",
            Phase::Stopped => "stopped",
        }
    }

    fn phase_code(&self) -> u32 {
        match &self.phase {
            Phase::WaitLink | Phase::Prestream { .. } => mission_phase::IDLE,
            Phase::Arming | Phase::Offboard | Phase::Takeoff => mission_phase::TAKEOFF,
            Phase::Herd(h) => match h {
                Herd::Select => mission_phase::SEARCH,
                Herd::Transit { .. } => mission_phase::APPROACH,
                Herd::Descend { .. } => mission_phase::TOUCH_DESCENT,
                Herd::Climb { .. } | Herd::BlockTakeoff { .. } => mission_phase::CLIMB,
                Herd::BlockDescend { .. } => mission_phase::BLOCK_DESCENT,
                Herd::BlockWait { .. } => mission_phase::BLOCK_WAIT,
            },
            Phase::LandTransit { .. } | Phase::Landing => mission_phase::LAND,
            Phase::Done => mission_phase::DONE,
            Phase::Stopped => mission_phase::STOPPED,
        }
    }

    fn set_phase(&mut self, p: Phase) {
        let name = Self::phase_name(&p);
        if name != self.report.phase {
            let h = self
                .local
                .map_or(f64::NAN, |l| f64::from(l.position[2]) - self.home[2]);
            tracing::debug!(
                t = format!("{:.2}", self.now_s),
                phase = name,
                height = format!("{h:.2}"),
                "mission"
            );
            self.report.phase = name.into();
        }
        self.phase = p;
    }

    fn stop(&mut self, now: u64, why: String) {
        tracing::error!("mission stopped: {why}");
        self.report.aborted = Some(why);
        self.report.finished_at = Some(now as f64 * 1e-9);
        self.set_phase(Phase::Stopped);
    }

    fn z_of(&self, height: f64) -> f64 {
        self.home[2] + height
    }

    /// The planner's situation now.
    fn situation(&self, now: u64, current: Option<u32>) -> Option<Situation> {
        let local = self.local?;
        let t = now as f64 * 1e-9;
        let pc = &self.cfg.planner;
        let fallback = t.rem_euclid(pc.reversal_period);
        let (targets, obstacles, phase, var) = match &self.tracks {
            Some(tr) => mdp::beliefs(pc, tr, t, fallback),
            None => (Vec::new(), Vec::new(), fallback, 0.01),
        };
        // The beliefs are for the tracks' time: move them to now.
        let stamp = self.tracks.map_or(t, |tr| tr.header.stamp_ns as f64 * 1e-9);
        let lag = (t - stamp).clamp(0.0, 2.0);
        let mut sit = Situation {
            now: stamp,
            game_time: stamp,
            game_length: self.field.game_length,
            field_size: self.field.size,
            drone: local.position.map(f64::from),
            timer_phase: phase,
            timer_phase_variance: var,
            targets,
            obstacles,
            current,
            plan: None,
        };
        if lag > 0.0 {
            let moved: Vec<Target> = sit
                .targets
                .iter()
                .map(|tg| {
                    let mut m = tg.clone();
                    m.position = mdp::mean_position(pc, &sit, tg, t);
                    m
                })
                .collect();
            for o in &mut sit.obstacles {
                o.position = o.at(lag);
            }
            sit.targets = moved;
            sit.timer_phase = (phase + lag).rem_euclid(pc.reversal_period);
            sit.now = t;
            sit.game_time = t;
        }
        // Where else on their circle the obstacles may be (`mdp::plausible_arc`): every check
        // below, and the planner's, keeps clear of those points too.
        let centre = [0.5 * self.field.size, 0.5 * self.field.size];
        let arcs: Vec<mdp::Obstacle> = sit
            .obstacles
            .iter()
            .flat_map(|o| mdp::plausible_arc(pc, o, centre, self.field.obstacle_circle_radius))
            .collect();
        sit.obstacles.extend(arcs);
        Some(sit)
    }

    /// The target `id` now (by id, else the nearest to where it was last, within 1 m).
    fn find_target(&mut self, sit: &Situation, id: u32) -> Option<Target> {
        let found = sit
            .targets
            .iter()
            .find(|t| t.id == id)
            .cloned()
            .or_else(|| {
                let last = self.last_target_position?;
                sit.targets
                    .iter()
                    .filter(|t| hyp(t.position, last) < 1.0)
                    .min_by(|a, b| hyp(a.position, last).total_cmp(&hyp(b.position, last)))
                    .cloned()
            });
        if let Some(t) = &found {
            self.last_target_position = Some(t.position);
        }
        found
    }

    /// The target being worked on and the choice flown, under the id of the track that now
    /// holds it: a target whose track lost its id (a new identity; 24-48 a game at the detector
    /// level) is the nearest track within 1 m of where it was last seen (`find_target`), so the
    /// planner's commitment to it and to its maneuver hold (they are keyed on the id).
    fn reassociate(
        &mut self,
        now: u64,
        target: Option<u32>,
        choice: Choice,
    ) -> (Option<u32>, Choice) {
        let Some(id) = target else {
            return (target, choice);
        };
        let Some(sit) = self.situation(now, target) else {
            return (target, choice);
        };
        if sit.targets.iter().any(|t| t.id == id) {
            return (target, choice);
        }
        let Some(tg) = self.find_target(&sit, id) else {
            return (target, choice);
        };
        let action = match choice.action {
            Action::Touch { count, .. } => Action::Touch {
                target: tg.id,
                count,
            },
            Action::Block { .. } => Action::Block { target: tg.id },
            a => a,
        };
        (Some(tg.id), Choice { action, ..choice })
    }

    fn target_velocity(&self, tg: &Target) -> [f64; 2] {
        if tg.spin_remaining > 0.0 {
            return [0.0; 2];
        }
        let v = self.cfg.planner.robot_speed;
        [v * tg.heading.cos(), v * tg.heading.sin()]
    }

    /// Whether the straight path from the drone to `to` keeps the clearance from every
    /// obstacle (with the planner's margin of 0.5 m more).
    fn low_path_clear(&self, sit: &Situation, to: [f64; 2]) -> bool {
        let from = [sit.drone[0], sit.drone[1]];
        let c = self.cfg.planner.clearance + 0.5;
        let len = hyp(from, to);
        (0..=10).all(|k| {
            let f = k as f64 / 10.0;
            let p = [
                from[0] + f * (to[0] - from[0]),
                from[1] + f * (to[1] - from[1]),
            ];
            let t = mdp::level_flight_time(&self.cfg.planner, f * len);
            sit.obstacles
                .iter()
                .all(|o| hyp(o.position, p) >= c + o.margin && hyp(o.at(t), p) >= c + o.margin)
        })
    }

    /// The safety layer over every herding goal: with an obstacle predicted within the
    /// clearance of the drone (now or in the next 2 s) below the cruise height, the goal climbs
    /// to the cruise height and moves away from the obstacle; a descent or a block in progress
    /// is abandoned.
    fn keep_clear(&mut self, now: u64, p: [f64; 3], g: Goal) -> Goal {
        let Some(sit) = self.situation(now, None) else {
            return g;
        };
        let here = [p[0], p[1]];
        let vel = self.local.map_or([0.0; 2], |l| {
            [f64::from(l.velocity[0]), f64::from(l.velocity[1])]
        });
        let c = self.cfg.planner.clearance;
        let z_cruise = self.z_of(self.cfg.cruise_height);
        // Both move: the obstacle at its velocity for 2 s, the drone as it would if it began
        // to stop now (its acceleration carries it on while the plan turns it round: from
        // its velocity alone, a drone accelerating at 3.7 m/s² toward a pole was thought to
        // stop 0.3 m on, and went 1.7 m into it).
        let path = stop_path(here, vel, self.accel, 40);
        let threat = threat(&sit, &path, c);
        let Some((d, at, margin)) = threat else {
            self.clear_high = false;
            self.escape_radius = None;
            self.escape_up_at = None;
            return g;
        };
        self.escaping = true;
        if p[2] >= z_cruise - 0.1 && g.position[2] >= z_cruise - 0.1 {
            self.escaping = false;
            return g; // over the poles
        }
        if matches!(
            self.phase,
            Phase::Herd(Herd::Descend { .. } | Herd::BlockDescend { .. } | Herd::BlockWait { .. })
        ) {
            if matches!(self.phase, Phase::Herd(Herd::Descend { .. })) {
                self.report.touch_ends[7] += 1;
            }
            tracing::debug!(
                t = format!("{:.2}", self.now_s),
                d,
                "obstacle: maneuver abandoned"
            );
            self.set_phase(Phase::Herd(Herd::Select));
        }
        // Away from the obstacle to clearance + 0.8 m of it, at the cruise height: a point tied
        // to the obstacle, not to the drone (one recomputed from the drone's own position
        // every tick was dragged along with it).
        // Never nearer the obstacle than the drone was when the threat began, if it was closing
        // on it: a point between the two, ahead of a drone at 3.5 m/s, was overshot into the
        // pole (seeds 13 and 22 with low transits of 6 m); one as far as the drone brakes at
        // once. The distance is kept while the threat lasts (one from the drone's distance
        // every tick was dragged along with it into the pole).
        let away = [here[0] - at[0], here[1] - at[1]];
        let n = away[0].hypot(away[1]).max(1e-6);
        let closing = -(vel[0] * away[0] + vel[1] * away[1]) / n;
        let r = *self.escape_radius.get_or_insert(if closing > 0.0 {
            (c + margin + 0.8).max(n)
        } else {
            c + margin + 0.8
        });
        let point = [at[0] + away[0] / n * r, at[1] + away[1] / n * r];
        // Between two obstacles the point away from one can lie by the other: up in place to
        // the cruise height then, at the point where that began (m7 sim seed 198 at perfect
        // information, 405 s: the drone at 0.95 m between a stopped pole 1.5 m off and a
        // moving one 2 m off was sent away from each in turn, toward the other, and came
        // within 0.1 m of the moving one).
        // Only obstacles seen within the last `BOXED_IN_AGE` count: stale tracks and their
        // plausible arcs (kept clear of by their margins) made the drone climb in 125 of 200
        // detector-level games, at 0.20 targets a game.
        let boxed_in = self.escape_up_at.is_some()
            || sit.obstacles.iter().any(|o| {
                o.position != at
                    && o.age <= BOXED_IN_AGE
                    && (hyp(o.position, point) < c + o.margin
                        || hyp(o.at(2.0), point) < c + o.margin)
            });
        if boxed_in {
            let up = *self.escape_up_at.get_or_insert(here);
            self.clear_high = true;
            return Goal::goto([up[0], up[1], z_cruise], now);
        }
        // At the height it is at: a climb in the same plan slowed the whole plan down (the
        // climb is the slow axis), and its horizontal part then carried the drone on towards
        // the pole. It climbs once clear.
        // High already (near the cruise height): stay at the cruise height, never lower.
        // Once high, high until the threat is over: a drone sagging in a hard turn at the
        // cruise height below 0.5 m under it had its goal lowered to where it was, tick after
        // tick, down into a 1.77 m pole (seed 16, 389 s).
        let z = if self.clear_high || p[2] >= z_cruise - 0.5 {
            self.clear_high = true;
            z_cruise
        } else {
            p[2].max(self.z_of(self.cfg.hover_height))
        };
        Goal::goto([point[0], point[1], z], now)
    }

    /// The goal on the way to `dest` (moving at `vel`), arriving at the hover height: straight
    /// there at the hover height when the low path keeps the clearance (or within 1 m of it),
    /// else up to the cruise height first (in place: a climb spread along the path passed a
    /// pole at 1 m), across at the cruise height, and down near `dest`.
    fn transit(
        &mut self,
        sit: &Situation,
        p: [f64; 3],
        dest: [f64; 2],
        vel: [f64; 3],
    ) -> ([f64; 3], [f64; 3]) {
        let here = [p[0], p[1]];
        let z_hover = self.z_of(self.cfg.hover_height);
        // Low only for short hops: a long low transit reached 4.5 m/s, and an obstacle that
        // moved into its path was met before the drone could climb or stop.
        let d = hyp(here, dest);
        if d < 1.0 || d <= self.cfg.planner.low_transit_max && self.low_path_clear(sit, dest) {
            self.climb_at = None;
            return ([dest[0], dest[1], z_hover], vel);
        }
        self.high_transit(p, dest, vel)
    }

    /// The goal on the way to `dest` (moving at `vel`) at the cruise height: up in place
    /// first, at the point where the climb began, and across once the climb has settled.
    fn high_transit(&mut self, p: [f64; 3], dest: [f64; 2], vel: [f64; 3]) -> ([f64; 3], [f64; 3]) {
        let here = [p[0], p[1]];
        let z_cruise = self.z_of(self.cfg.cruise_height);
        let vz = self.local.map_or(0.0, |l| f64::from(l.velocity[2]));
        // The climb's point: kept while the drone is near it (a new transit elsewhere, or a
        // drone pushed away, starts a new one).
        let climbing = self.climb_at.filter(|c| hyp(*c, here) < 1.0);
        if p[2] < z_cruise - 0.2 || climbing.is_some() && vz.abs() > CLIMB_SETTLED {
            let at = climbing.unwrap_or(here);
            self.climb_at = Some(at);
            return ([at[0], at[1], z_cruise], [0.0; 3]);
        }
        self.climb_at = None;
        ([dest[0], dest[1], z_cruise], vel)
    }

    /// Whether a target of `sit` is (or within `ahead` `[s]` will be) close enough to `at` that
    /// the drone's box over `at` would meet its side: robot radius + box half side + 0.1 m.
    /// Whether a target of `sit` is within `r` `[m]` of `at` now or along its mean path
    /// `ahead` `[s]` from now.
    fn robot_below(&self, sit: &Situation, at: [f64; 2], _now: u64, ahead: f64, r: f64) -> bool {
        sit.targets.iter().any(|tg| {
            hyp(tg.position, at) < r
                || hyp(
                    mdp::mean_position(&self.cfg.planner, sit, tg, sit.now + ahead),
                    at,
                ) < r
        })
    }

    /// Whether a target spinning now is within the box's corner reach (plus 0.1 m) of the
    /// drone at `at` `[m]`, or of where its velocity `v` `[m/s]` takes it in 0.3 s: a box coming
    /// down there meets the robot's side.
    fn robot_spinning_near(&self, sit: &Situation, at: [f64; 2], v: [f64; 3]) -> bool {
        let r = mdp::corner_reach(&self.cfg.planner) + 0.1;
        let ahead = [at[0] + v[0] * 0.3, at[1] + v[1] * 0.3];
        sit.targets.iter().any(|tg| {
            tg.spin_remaining > 0.0 && (hyp(tg.position, at) < r || hyp(tg.position, ahead) < r)
        })
    }

    /// Whether another target comes within the box's corner reach of `tg` (plus
    /// 0.1 m) along both mean paths over the next `window` `[s]`, sampled every 0.25 s: a
    /// touch's drone is low over `tg` there, and a robot beside it meets the box's side (seed
    /// 40 at perfect information: another robot 0.62 m from the touched one, the climb at
    /// 0.21 m).
    fn robot_beside(&self, sit: &Situation, tg: &Target, window: f64) -> bool {
        let pc = &self.cfg.planner;
        let r = mdp::corner_reach(pc) + 0.1;
        let n = (window / 0.25).ceil().max(0.0) as usize;
        (0..=n).any(|k| {
            let t = sit.now + (k as f64 * 0.25).min(window);
            let at = mdp::mean_position(pc, sit, tg, t);
            sit.targets
                .iter()
                .filter(|o| o.id != tg.id)
                .any(|o| hyp(mdp::mean_position(pc, sit, o, t), at) < r)
        })
    }

    fn obstacle_near(&self, sit: &Situation, p: [f64; 2], c: f64) -> bool {
        sit.obstacles
            .iter()
            .any(|o| hyp(o.position, p) < c + o.margin || hyp(o.at(1.5), p) < c + o.margin)
    }

    fn height(&self) -> f64 {
        self.local
            .map_or(0.0, |l| f64::from(l.position[2]) - self.home[2])
    }

    /// Advances at `now` `[ns]`.
    pub fn tick(&mut self, now: u64) -> Output {
        self.now_s = now as f64 * 1e-9;
        self.escaping = false;
        let mut out = Output::default();
        let (Some(status), Some(local)) = (self.status, self.local) else {
            return out;
        };
        let link_up = status.link == link_state::CONNECTED;
        let airborne_phase = !matches!(
            self.phase,
            Phase::WaitLink | Phase::Prestream { .. } | Phase::Done | Phase::Stopped
        );
        if airborne_phase && !link_up {
            self.stop(
                now,
                "MAVLink link lost: no longer commanding (PX4's failsafe decides)".into(),
            );
            return out;
        }
        let in_offboard = matches!(
            self.phase,
            Phase::Takeoff | Phase::Herd(_) | Phase::LandTransit { .. }
        );
        if in_offboard && status.mode == flight_mode::OFFBOARD {
            self.seen_offboard = true;
        }
        if in_offboard && self.seen_offboard && status.armed == 0 {
            // PX4 disarmed on the floor (COM_DISARM_LAND during a block): arm again.
            self.report.rearms += 1;
            self.seen_offboard = false;
            self.set_phase(Phase::Arming);
            out.command = Some(self.request(vehicle_command::ARM, now, true));
            return out;
        }
        if in_offboard && self.seen_offboard && status.mode != flight_mode::OFFBOARD {
            self.stop(
                now,
                format!("the autopilot left OFFBOARD (mode {})", status.mode),
            );
            return out;
        }
        if let Some((c, at)) = self.retry
            && now >= at
            && self.phase != Phase::Stopped
        {
            self.retry = None;
            out.command = Some(self.request(c, now, false));
        }
        let t = now as f64 * 1e-9;
        let p = local.position.map(f64::from);
        let v = local.velocity.map(f64::from);
        let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        // (At most a tenth of the game: a short test game still flies.)
        let margin = self.cfg.land_before_end.min(0.1 * self.field.game_length);
        let end_soon = t >= self.field.game_length - margin;
        let mut goal: Option<Goal> = None;
        let hold = |pos: [f64; 3]| Goal::goto(pos, 0);
        if end_soon && matches!(self.phase, Phase::Takeoff | Phase::Herd(_)) {
            let point = self.landing_point(now);
            self.set_phase(Phase::LandTransit { point });
        }
        match self.phase.clone() {
            Phase::WaitLink => {
                if link_up {
                    self.home = p;
                    self.set_phase(Phase::Prestream { since: now });
                }
            }
            Phase::Prestream { since } => {
                goal = Some(hold(self.home));
                if now - since >= PRESTREAM_NS {
                    self.set_phase(Phase::Arming);
                    out.command = Some(self.request(vehicle_command::ARM, now, true));
                }
            }
            Phase::Arming | Phase::Offboard => {
                goal = Some(hold([p[0], p[1], p[2].max(self.home[2])]));
            }
            Phase::Takeoff => {
                let up = [p[0], p[1], self.z_of(self.cfg.cruise_height)];
                goal = Some(hold(up));
                if (p[2] - up[2]).abs() < 0.3 {
                    self.set_phase(Phase::Herd(Herd::Select));
                }
            }
            Phase::Herd(h) => {
                goal = self.herd(h, now, p, v, &mut out);
                goal = goal.map(|g| self.keep_clear(now, p, g));
            }
            Phase::LandTransit { point } => {
                let z = p[2].max(self.z_of(self.cfg.hover_height));
                let g = [point[0], point[1], z];
                goal = Some(hold(g));
                if hyp([p[0], p[1]], point) < 0.3 && speed < 0.3 {
                    self.set_phase(Phase::Landing);
                    out.command = Some(self.request(vehicle_command::LAND, now, true));
                }
            }
            Phase::Landing => {
                if status.armed == 0 {
                    self.report.completed = true;
                    self.report.finished_at = Some(t);
                    self.set_phase(Phase::Done);
                }
            }
            Phase::Done | Phase::Stopped => {}
        }
        if let Some(g) = goal {
            out.decision = self.publish_goal(now, g);
        } else if matches!(self.phase, Phase::Landing)
            && self
                .last_goal
                .is_some_and(|(_, g)| g.action != action::LAND)
        {
            let g = Goal {
                action: action::LAND,
                ..hold(p)
            };
            out.decision = self.publish_goal(now, g);
        }
        out
    }

    /// The nearest point (on a 1 m lattice around the drone) that every robot's predicted path
    /// keeps `land_clearance` from over the next 10 s.
    fn landing_point(&self, now: u64) -> [f64; 2] {
        let Some(sit) = self.situation(now, None) else {
            return [self.home[0], self.home[1]];
        };
        let pc = &self.cfg.planner;
        let here = [sit.drone[0], sit.drone[1]];
        let mut best: Option<([f64; 2], f64)> = None;
        for i in -8i32..=8 {
            for j in -8i32..=8 {
                let q = [here[0] + i as f64, here[1] + j as f64];
                if !q
                    .iter()
                    .all(|&x| (1.0..=self.field.size - 1.0).contains(&x))
                {
                    continue;
                }
                let d = hyp(q, here);
                if best.is_some_and(|b| d >= b.1) {
                    continue;
                }
                // Targets for 10 s; obstacles along their circle for 15 s (the transit, the
                // descent at PX4's land speed and the disarm), with their uncertainty, as
                // they go and, if stopped, driving on.
                let centre = [self.field.size / 2.0, self.field.size / 2.0];
                let clear = (0..=10).all(|k| {
                    let tt = sit.now + k as f64;
                    sit.targets.iter().all(|tg| {
                        hyp(mdp::mean_position(pc, &sit, tg, tt), q) >= self.cfg.land_clearance
                    })
                }) && (0..=30).all(|k| {
                    let dt = k as f64 * 0.5;
                    sit.obstacles.iter().all(|o| {
                        // Stopped against something, it may drive on at any moment.
                        let on = o.resumed(pc.robot_speed);
                        let c = self.cfg.land_clearance + 0.5 + o.margin;
                        hyp(o.at(dt.min(2.0)), q) >= c
                            && hyp(o.about(centre, dt), q) >= c
                            && hyp(on.about(centre, dt), q) >= c
                    })
                });
                if clear {
                    best = Some((q, d));
                }
            }
        }
        best.map_or([self.home[0], self.home[1]], |b| b.0)
    }

    fn choose(&mut self, now: u64, current: Option<u32>, plan: Option<Choice>) -> Option<Choice> {
        let mut sit = self.situation(now, current)?;
        sit.plan = plan;
        let c = mdp::decide(&self.cfg.planner, &sit);
        tracing::trace!(t = format!("{:.2}", self.now_s), action = ?c.action, gain = c.gain, score = c.score, p = c.success_probability, at = c.at - self.now_s, aim = ?c.aim, "planner");
        self.report.decisions += 1;
        let k = match c.action {
            Action::Touch { .. } => 0,
            Action::Block { .. } => 1,
            Action::Revisit { .. } => 2,
            Action::Search => 3,
            Action::Wait => 4,
        };
        if current.is_none() || self.last_choice.is_none_or(|l| l.action != c.action) {
            self.report.choices[k] += 1;
        }
        self.last_choice = Some(c);
        Some(c)
    }

    fn herd(
        &mut self,
        h: Herd,
        now: u64,
        p: [f64; 3],
        v: [f64; 3],
        out: &mut Output,
    ) -> Option<Goal> {
        let t = now as f64 * 1e-9;
        let cfg = self.cfg.clone();
        let z_cruise = self.z_of(cfg.cruise_height);
        let z_hover = self.z_of(cfg.hover_height);
        let here = [p[0], p[1]];
        match h {
            Herd::Select => {
                let c = self.choose(now, None, None)?;
                let target = match c.action {
                    Action::Touch { target, .. } | Action::Block { target } => Some(target),
                    _ => None,
                };
                if let Some(id) = target {
                    self.last_target_position = self
                        .situation(now, None)
                        .and_then(|s| s.targets.iter().find(|t| t.id == id).map(|t| t.position));
                }
                self.set_phase(Phase::Herd(Herd::Transit {
                    choice: c,
                    target,
                    planned_ns: now,
                }));
                None
            }
            Herd::Transit {
                choice,
                target,
                planned_ns,
            } => {
                // Replan at the period.
                if now >= planned_ns + (cfg.replan_period * 1e9) as u64 {
                    let (target, choice) = self.reassociate(now, target, choice);
                    let c = self.choose(now, target, Some(choice))?;
                    let nt = match c.action {
                        Action::Touch { target, .. } | Action::Block { target } => Some(target),
                        _ => None,
                    };
                    if nt != target {
                        self.last_target_position = None;
                        if let Some(id) = nt {
                            self.last_target_position = self.situation(now, None).and_then(|s| {
                                s.targets.iter().find(|t| t.id == id).map(|t| t.position)
                            });
                        }
                    }
                    self.set_phase(Phase::Herd(Herd::Transit {
                        choice: c,
                        target: nt,
                        planned_ns: now,
                    }));
                    return self.last_goal.map(|g| g.1);
                }
                let sit = self.situation(now, target)?;
                let (value, success) = (choice.gain, choice.success_probability);
                match choice.action {
                    Action::Touch { target: id, .. } => {
                        let Some(tg) = self.find_target(&sit, id) else {
                            self.set_phase(Phase::Herd(Herd::Select));
                            return None;
                        };
                        let tv = self.target_velocity(&tg);
                        let over = hyp(here, tg.position);
                        let rel = (v[0] - tv[0]).hypot(v[1] - tv[1]);
                        let pc = &cfg.planner;
                        let to_rev =
                            pc.reversal_period - sit.timer_phase.rem_euclid(pc.reversal_period);
                        // Another robot where the descent would give up on it ("another
                        // robot near"): follow at the hover height until it has gone (the
                        // descent and its climb, started anyway, were repeated every tick).
                        let others = without(&sit, tg.id);
                        let side = mdp::corner_reach(pc) + 0.1;
                        // The descent and the climb after the touch.
                        let descent_window = pc.touch_descent_time + pc.touch_climb_time;
                        let hold = if over >= cfg.arrival_radius {
                            Hold::Far
                        } else if rel >= 0.3 {
                            Hold::Moving
                        } else if (p[2] - z_hover).abs() >= 0.25 {
                            Hold::Height
                        } else if tg.spin_remaining > 0.0 {
                            Hold::Spinning
                        } else if to_rev <= cfg.touch_timeout.min(2.5) {
                            Hold::Reversal
                        } else if self.obstacle_near(&sit, tg.position, pc.clearance) {
                            Hold::Obstacle
                        } else if self.robot_below(&others, here, now, 0.3, side) {
                            Hold::RobotBelow
                        } else if self.robot_beside(&sit, &tg, descent_window) {
                            Hold::RobotBeside
                        } else {
                            Hold::Descend
                        };
                        self.report.touch_holds[hold as usize] += 1;
                        if hold == Hold::Descend {
                            self.set_phase(Phase::Herd(Herd::Descend {
                                target: tg.id,
                                since: now,
                                z0: p[2],
                            }));
                        }
                        let (position, velocity) =
                            self.transit(&sit, p, tg.position, [tv[0], tv[1], 0.0]);
                        Some(Goal {
                            action: action::TOUCH,
                            target: tg.id,
                            position,
                            velocity,
                            at_ns: (choice.at * 1e9) as u64,
                            value,
                            success,
                        })
                    }
                    Action::Block { target: id } => {
                        let Some(tg) = self.find_target(&sit, id) else {
                            self.set_phase(Phase::Herd(Herd::Select));
                            return None;
                        };
                        let land = choice.aim;
                        let arrived = hyp(here, land) < 0.25 && (p[2] - z_hover).abs() < 0.25;
                        let land_at =
                            choice.at - cfg.planner.block_lead_time - cfg.planner.block_land_time;
                        if arrived && t >= land_at - 0.2 && tg.spin_remaining <= 0.0 {
                            self.set_phase(Phase::Herd(Herd::BlockDescend {
                                target: tg.id,
                                land,
                                bump_due: choice.at,
                            }));
                        }
                        let (position, velocity) = self.transit(&sit, p, land, [0.0; 3]);
                        Some(Goal {
                            action: action::BLOCK,
                            target: tg.id,
                            position,
                            velocity,
                            at_ns: (choice.at * 1e9) as u64,
                            value,
                            success,
                        })
                    }
                    Action::Revisit { target: id } => {
                        // Low for hops, as transits are; the planner's point already keeps
                        // the view distance.
                        let (position, _) = self.transit(&sit, p, choice.aim, [0.0; 3]);
                        Some(Goal {
                            action: action::SEARCH,
                            target: id,
                            position,
                            velocity: [0.0; 3],
                            at_ns: (choice.at * 1e9) as u64,
                            value,
                            success,
                        })
                    }
                    // At the cruise height, climbing in place first: a diagonal climb from
                    // the hover height toward a wait point 6 m off met a pole at 1.7 m (seed 82
                    // at perfect information, 534 s).
                    Action::Search | Action::Wait => Some(Goal {
                        action: if choice.action == Action::Search {
                            action::SEARCH
                        } else {
                            action::WAIT
                        },
                        target: u32::MAX,
                        position: if hyp(here, choice.aim) < 1.0 {
                            [choice.aim[0], choice.aim[1], z_cruise]
                        } else {
                            self.high_transit(p, choice.aim, [0.0; 3]).0
                        },
                        velocity: [0.0; 3],
                        at_ns: 0,
                        value,
                        success,
                    }),
                }
            }
            Herd::Descend { target, since, z0 } => {
                let sit = self.situation(now, Some(target))?;
                let Some(tg) = self.find_target(&sit, target) else {
                    self.report.touch_ends[6] += 1;
                    self.set_phase(Phase::Herd(Herd::Climb { target }));
                    return None;
                };
                let height = self.height();
                let r = self
                    .range
                    .filter(|(s, _)| now.saturating_sub(*s) < 100_000_000);
                let short =
                    r.is_some_and(|(_, d)| !d.is_finite() || f64::from(d) < cfg.touch_range);
                let on_plate =
                    short && (cfg.plate_height[0]..=cfg.plate_height[1]).contains(&height);
                if on_plate {
                    self.report.touches += 1;
                    self.report.touch_ends[0] += 1;
                    out.maneuver = Some(Maneuver {
                        header: Header {
                            stamp_ns: now,
                            ..Default::default()
                        },
                        kind: maneuver_kind::TOP_TOUCH,
                        target_id: tg.id,
                        target_position: tg.position.map(|x| x as f32),
                        drone_position: p.map(|x| x as f32),
                        evidence: maneuver_evidence::RANGEFINDER,
                    });
                    self.set_phase(Phase::Herd(Herd::Climb { target }));
                    return None;
                }
                let elapsed = now.saturating_sub(since) as f64 * 1e-9;
                let others = without(&sit, tg.id);
                let side = mdp::corner_reach(&cfg.planner) + 0.1;
                let why = if self.robot_below(&others, here, now, 0.3, side) {
                    Some((1, "another robot near"))
                } else if elapsed > cfg.touch_timeout {
                    Some((2, "timeout"))
                } else if height < cfg.plate_height[0] * 0.5 {
                    Some((3, "reached the floor"))
                } else if hyp(here, tg.position) > 0.45 {
                    Some((4, "lost the target"))
                } else if self.obstacle_near(&sit, here, cfg.planner.clearance * 0.8) {
                    Some((5, "obstacle"))
                } else {
                    None
                };
                if let Some((k, why)) = why {
                    self.report.touch_ends[k] += 1;
                    tracing::debug!(t = format!("{t:.2}"), why, "touch missed");
                    self.report.touch_misses += 1;
                    self.set_phase(Phase::Herd(Herd::Climb { target }));
                    return None;
                }
                let tv = self.target_velocity(&tg);
                let z_goal = (z0 - cfg.descent_speed * elapsed).max(self.home[2]);
                Some(Goal {
                    action: action::TOUCH,
                    target: tg.id,
                    position: [tg.position[0], tg.position[1], z_goal],
                    velocity: [
                        tv[0],
                        tv[1],
                        if z_goal > self.home[2] {
                            -cfg.descent_speed
                        } else {
                            0.0
                        },
                    ],
                    at_ns: now,
                    value: f64::NAN,
                    success: f64::NAN,
                })
            }
            Herd::Climb { target } => {
                let sit = self.situation(now, Some(target))?;
                let tg = self.find_target(&sit, target);
                let (xy, tv) = match &tg {
                    Some(tg) => (tg.position, self.target_velocity(tg)),
                    None => (here, [0.0; 2]),
                };
                if p[2] > z_hover - 0.2 || tg.is_none() {
                    self.set_phase(Phase::Herd(Herd::Select));
                }
                Some(Goal {
                    action: action::TOUCH,
                    target,
                    position: [xy[0], xy[1], z_hover],
                    velocity: [tv[0], tv[1], 0.0],
                    at_ns: now,
                    value: f64::NAN,
                    success: f64::NAN,
                })
            }
            Herd::BlockDescend {
                target,
                land,
                bump_due,
            } => {
                let landed = self.status.is_some_and(|s| s.landed != 0) || self.height() < 0.03;
                // A robot under the box while it comes down would be a side contact (a rules
                // violation) or an accidental top touch: give up unless already standing.
                // So would a robot spinning within the box's corner reach of where the drone is
                // coming down (seed 28 at perfect information: the descent, begun at 0.87 m/s,
                // swung back past its point and landed 0.63 m from its target in its timer
                // reversal; now given up at 0.41 m. Seed 86's like descent lands before it
                // comes within reach: the planner's margin, SIDE_MARGIN, is what holds that).
                if !landed
                    && let Some(sit) = self.situation(now, Some(target))
                    && (self.robot_below(&sit, land, now, 0.6, cfg.planner.contact_distance + 0.1)
                        || self.robot_spinning_near(&sit, here, v))
                {
                    tracing::debug!(
                        t = format!("{t:.2}"),
                        "block: a robot under the landing point"
                    );
                    self.report.block_misses += 1;
                    self.set_phase(Phase::Herd(Herd::BlockTakeoff { land }));
                }
                if landed {
                    self.set_phase(Phase::Herd(Herd::BlockWait {
                        target,
                        land,
                        bump_due,
                        since: now,
                    }));
                }
                if t > bump_due + cfg.block_timeout {
                    self.report.block_misses += 1;
                    self.set_phase(Phase::Herd(Herd::BlockTakeoff { land }));
                }
                Some(Goal {
                    action: action::BLOCK,
                    target,
                    position: [land[0], land[1], self.home[2]],
                    velocity: [0.0; 3],
                    at_ns: (bump_due * 1e9) as u64,
                    value: f64::NAN,
                    success: f64::NAN,
                })
            }
            Herd::BlockWait {
                target,
                land,
                bump_due,
                since,
            } => {
                let sit = self.situation(now, Some(target));
                let tg = sit.as_ref().and_then(|s| self.find_target(s, target));
                // The touchdown's own transient is not a bump: the IMU counts after 0.3 s.
                let settled = now.saturating_sub(since) > 300_000_000;
                // The IMU's bump (`on_imu`), felt while standing here.
                let jolt = settled && self.bump.felt_since(since, now);
                // Its centre at the box's face, or spinning within its corner reach: a bump at
                // the corner turns it with no jolt the IMU feels (seed 47 at perfect information:
                // bumped at 0.61 m, the drone waited out the timeout, and the timer reversal
                // that followed met the box's side as it took off).
                let near = tg.as_ref().is_some_and(|tg| {
                    let d = hyp(tg.position, here);
                    d < cfg.planner.contact_distance + 0.08
                        || (tg.spin_remaining > 0.0 && d < mdp::corner_reach(&cfg.planner))
                });
                if jolt || near {
                    self.report.blocks += 1;
                    let tp = tg.as_ref().map_or(here, |t| t.position);
                    out.maneuver = Some(Maneuver {
                        header: Header {
                            stamp_ns: now,
                            ..Default::default()
                        },
                        kind: maneuver_kind::BLOCK,
                        target_id: tg.as_ref().map_or(target, |t| t.id),
                        target_position: tp.map(|x| x as f32),
                        drone_position: p.map(|x| x as f32),
                        evidence: if jolt {
                            maneuver_evidence::IMU
                        } else {
                            maneuver_evidence::TRACK_CONTACT
                        },
                    });
                    self.set_phase(Phase::Herd(Herd::BlockTakeoff { land }));
                } else if t > bump_due + cfg.block_timeout {
                    self.report.block_misses += 1;
                    self.set_phase(Phase::Herd(Herd::BlockTakeoff { land }));
                }
                Some(Goal {
                    action: action::BLOCK,
                    target,
                    position: [land[0], land[1], self.home[2]],
                    velocity: [0.0; 3],
                    at_ns: (bump_due * 1e9) as u64,
                    value: f64::NAN,
                    success: f64::NAN,
                })
            }
            Herd::BlockTakeoff { land } => {
                if self.height() > cfg.hover_height - 0.3 {
                    self.set_phase(Phase::Herd(Herd::Select));
                }
                Some(Goal::goto([land[0], land[1], z_hover], now))
            }
        }
    }

    fn publish_goal(&mut self, now: u64, g: Goal) -> Option<Decision> {
        let repeat = (self.cfg.goal_repeat * 1e9) as u64;
        let due = match self.last_goal {
            None => true,
            Some((at, last)) => {
                // Where the last goal is now, against the new one.
                let dt = now.saturating_sub(at) as f64 * 1e-9;
                let moved = (0..3)
                    .map(|i| (last.position[i] + last.velocity[i] * dt - g.position[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let dv = (0..3)
                    .map(|i| (last.velocity[i] - g.velocity[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                last.action != g.action
                    || last.target != g.target
                    || moved > 0.03
                    || dv > 0.03
                    || now >= at + repeat
            }
        };
        if !due {
            return None;
        }
        self.last_goal = Some((now, g));
        let moving = g.velocity.iter().any(|x| *x != 0.0);
        // Face a far goal (the stereo pair looks forward); hold the yaw near one.
        let goal_yaw = match self.local {
            Some(_) if self.escaping => f32::NAN,
            Some(l) => {
                let (dx, dy) = (
                    g.position[0] - f64::from(l.position[0]),
                    g.position[1] - f64::from(l.position[1]),
                );
                if dx.hypot(dy) > self.cfg.face_distance {
                    let want = dy.atan2(dx);
                    let keep = self.travel_yaw.filter(|y| {
                        let d = (want - y + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                            - std::f64::consts::PI;
                        d.abs() < TRAVEL_YAW_HYSTERESIS
                    });
                    let yaw = keep.unwrap_or(want);
                    self.travel_yaw = Some(yaw);
                    yaw as f32
                } else if matches!(g.action, action::TOUCH | action::BLOCK) {
                    // Low near the obstacles' circle: watch where they come from.
                    watch_yaw(&self.cfg, &self.field, [g.position[0], g.position[1]])
                        .map_or(f32::NAN, |y| y as f32)
                } else {
                    f32::NAN
                }
            }
            None => f32::NAN,
        };
        Some(Decision {
            header: Header {
                stamp_ns: now,
                ..Default::default()
            },
            action: g.action,
            target_id: g.target,
            goal_position: g.position.map(|x| x as f32),
            goal_yaw,
            goal_time_ns: g.at_ns,
            expected_value: g.value as f32,
            success_probability: g.success as f32,
            goal_velocity: if moving {
                g.velocity.map(|x| x as f32)
            } else {
                [f32::NAN; 3]
            },
            phase: self.phase_code(),
        })
    }
}
