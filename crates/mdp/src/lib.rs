//! # mdp: which target to turn next, and how
//!
//! The herding planner of the seed paper's section J, finished: a Markov decision process whose
//! actions are the drone's maneuvers on one target (k top touches, each a 45° clockwise turn; a
//! block, a 180° turn), a revisit of a stale track, a search and a wait; whose action outcomes
//! come from the scaled unscented transform of the target's belief (position, heading and the
//! shared 20 s timer phase, `ukf::MerweScaled` sigma points) pushed through the target
//! firmware's motion with **absorbing field edges** (over the green edge it scores, over another
//! it is lost); and whose choice is greedy over a receding horizon: each candidate's gain over
//! doing nothing, per second of drone time, replanned at every call (the mission calls at
//! ≥ 1 Hz and on every event).
//!
//! Value of one sigma point's outcome over the horizon (until the target's next reversal after
//! the maneuver ends, at least 6 s, at most the game's end):
//! - over the green edge at time `t`: `1 − 0.2 (t − now) / horizon` (sooner is better);
//! - over another edge: `−loss_penalty`;
//! - still on the field: `progress_weight · Δy / field_size` (northward progress; the drone is
//!   expected to correct it again after its next reversal).
//!
//! A maneuver applies to a sigma point only if that point is where the drone aims (within the
//! drone's reach at the contact): the weight of the points it applies to is the action's success
//! probability. Candidates whose contact point comes within `clearance` of an obstacle's
//! predicted position, or lies off the field, are not considered.
//!
//! Not used: `ukf::tracker::Tracker::predict_ahead`. It predicts the tracker's own mixture
//! (97 µs per target and 10 s) but has no absorbing edges (a robot predicted past the green
//! edge would come back at its reversal) and needs the tracker's internal state, which the
//! planner, reading only the `tracks` topic, does not have. The outcome model here uses the
//! same firmware constants and the same sigma points.
#![warn(missing_docs)]
#![allow(clippy::too_many_arguments)]

use msgs::{RobotTrack, Tracks, robot_kind, robot_mode};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_4, PI};
use ukf::MerweScaled;

/// The planner's settings (`mission.toml [planner]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerConfig {
    /// Target cruise speed (firmware: 330 mm/s) `[m/s]`.
    pub robot_speed: f64,
    /// Period of the shared reversal timer `[s]` (20).
    pub reversal_period: f64,
    /// Duration of a 180° spin `[s]` (2.456).
    pub reversal_spin: f64,
    /// Robot radius: a robot leaves the field when its centre is this far past an edge `[m]`.
    pub robot_radius: f64,
    /// Effective horizontal acceleration of the drone's flights `[m/s^2]` (time estimates).
    pub drone_acceleration: f64,
    /// Top speed of the drone's flights `[m/s]` (time estimates).
    pub drone_speed: f64,
    /// Longest transit the mission flies at the hover height (when its path keeps the
    /// clearance from every obstacle); longer ones climb to the cruise height `[m]`.
    pub low_transit_max: f64,
    /// What a transit longer than `low_transit_max` takes beyond [`flight_time`]'s level
    /// flight: the climb to the cruise height, its settling, and the descent `[s]`.
    pub high_transit_time: f64,
    /// From above a target at hover height to the contact with its plate `[s]`.
    pub touch_descent_time: f64,
    /// From one touch to the next on the same target (climb, spin, descent) `[s]`.
    pub touch_cycle: f64,
    /// Climb after the last touch `[s]`.
    pub touch_climb_time: f64,
    /// From above the landing point to standing on the floor `[s]`.
    pub block_land_time: f64,
    /// How long before the target's bumper arrives the drone should be standing `[s]`.
    pub block_lead_time: f64,
    /// Take-off after a block `[s]`.
    pub takeoff_time: f64,
    /// Distance from a robot's centre to the drone's at a bump (robot radius + box half side) `[m]`.
    pub contact_distance: f64,
    /// How far from the aimed point a target may be and still be touched `[m]`.
    pub touch_reach: f64,
    /// Least horizontal distance between a contact point and any obstacle's predicted position `[m]`.
    pub clearance: f64,
    /// Standard deviations of an obstacle track's position added to every clearance from it
    /// (at most `MAX_CLEARANCE_MARGIN`) `[-]`.
    pub clearance_sigmas: f64,
    /// An obstacle track's position is also kept clear of along its circle ([`plausible_arc`]):
    /// this many σ of its angle either side of its mean; 0 = off `[-]`.
    pub arc_sigmas: f64,
    /// …and behind it (counter-clockwise, where it comes from) by the road it may have lost
    /// standing against something since its last detection: `robot_speed` × its age, at
    /// most this `[m]`.
    pub stop_lag: f64,
    /// Value of a target lost over a non-green edge `[-]` (negative of).
    pub loss_penalty: f64,
    /// Value of a field's length of northward progress `[-]`.
    pub progress_weight: f64,
    /// Heading diffusion of the firmware's 5 s noise segments `[rad^2/s]`.
    pub heading_diffusion: f64,
    /// Smallest gain worth acting on `[-]`.
    pub min_gain: f64,
    /// Factor on the score of the target being worked on (hysteresis) `[-]`.
    pub commitment: f64,
    /// Further factor on the continuation of the maneuver being flown (the same block, or the
    /// same number of touches on the same target) over the other candidates `[-]`.
    pub persistence: f64,
    /// A track not detected for this long is stale: worth a revisit `[s]`.
    pub stale_after: f64,
    /// Value of re-observing a stale track, at full staleness (20 s) `[-]`.
    pub revisit_weight: f64,
    /// Horizontal distance from a stale track's predicted position at which a revisit looks
    /// at it (the oblique cameras see from about 0.2 h to 4–7 m around at height h; right
    /// under the drone they see nothing) `[m]`.
    pub view_distance: f64,
    /// Radius around a stale track's predicted position that a revisit sees `[m]`.
    pub view_radius: f64,
    /// Tracks older than this get no maneuver candidates, only a revisit `[s]`.
    pub stale_maneuver_age: f64,
    /// Lookahead: this many of the best-scoring candidates are each followed by the best
    /// maneuver from the situation they leave (the drone where the maneuver ends, every
    /// target moved on to then), and their choice is the two-step value (see [`decide`]);
    /// 0 = greedy, one step `[-]`.
    pub lookahead: u32,
    /// Weight of the second step's value in the lookahead `[-]`.
    pub lookahead_weight: f64,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        PlannerConfig {
            robot_speed: 0.33,
            reversal_period: 20.0,
            reversal_spin: 2.456,
            robot_radius: 0.17,
            drone_acceleration: 2.5,
            drone_speed: 3.5,
            low_transit_max: 4.0,
            high_transit_time: 0.0,
            touch_descent_time: 1.3,
            touch_cycle: 3.0,
            touch_climb_time: 0.8,
            block_land_time: 2.2,
            block_lead_time: 1.0,
            takeoff_time: 1.2,
            contact_distance: 0.52,
            touch_reach: 0.3,
            clearance: 1.5,
            clearance_sigmas: 1.0,
            arc_sigmas: 2.0,
            stop_lag: 3.0,
            loss_penalty: 1.0,
            progress_weight: 1.0,
            heading_diffusion: 0.002,
            min_gain: 0.02,
            commitment: 2.0,
            persistence: 1.5,
            stale_after: 4.0,
            revisit_weight: 0.03,
            view_distance: 2.0,
            view_radius: 2.0,
            stale_maneuver_age: 10.0,
            lookahead: 0,
            lookahead_weight: 1.0,
        }
    }
}

impl PlannerConfig {
    /// Out-of-range settings, each as `key = value: allowed lo ..= hi unit`.
    pub fn check(&self) -> Vec<String> {
        let mut e = Vec::new();
        let mut r = |k: &str, v: f64, lo: f64, hi: f64, unit: &str| {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                e.push(format!(
                    "`planner.{k}` = {v} is out of range: allowed {lo} ..= {hi} {unit}"
                ));
            }
        };
        r("robot_speed", self.robot_speed, 0.01, 3.0, "m/s");
        r("reversal_period", self.reversal_period, 1.0, 600.0, "s");
        r("reversal_spin", self.reversal_spin, 0.1, 20.0, "s");
        r("robot_radius", self.robot_radius, 0.0, 1.0, "m");
        r(
            "drone_acceleration",
            self.drone_acceleration,
            0.1,
            20.0,
            "m/s^2",
        );
        r("drone_speed", self.drone_speed, 0.1, 20.0, "m/s");
        r("low_transit_max", self.low_transit_max, 0.0, 30.0, "m");
        r("high_transit_time", self.high_transit_time, 0.0, 30.0, "s");
        r(
            "touch_descent_time",
            self.touch_descent_time,
            0.0,
            20.0,
            "s",
        );
        r("touch_cycle", self.touch_cycle, 0.5, 30.0, "s");
        r("touch_climb_time", self.touch_climb_time, 0.0, 20.0, "s");
        r("block_land_time", self.block_land_time, 0.0, 20.0, "s");
        r("block_lead_time", self.block_lead_time, 0.0, 20.0, "s");
        r("takeoff_time", self.takeoff_time, 0.0, 20.0, "s");
        r("contact_distance", self.contact_distance, 0.1, 3.0, "m");
        r("touch_reach", self.touch_reach, 0.01, 3.0, "m");
        r("clearance", self.clearance, 0.0, 10.0, "m");
        r("clearance_sigmas", self.clearance_sigmas, 0.0, 10.0, "");
        r("arc_sigmas", self.arc_sigmas, 0.0, 10.0, "");
        r("stop_lag", self.stop_lag, 0.0, 30.0, "m");
        r("loss_penalty", self.loss_penalty, 0.0, 100.0, "");
        r("progress_weight", self.progress_weight, 0.0, 100.0, "");
        r(
            "heading_diffusion",
            self.heading_diffusion,
            0.0,
            1.0,
            "rad^2/s",
        );
        r("min_gain", self.min_gain, 0.0, 10.0, "");
        r("commitment", self.commitment, 1.0, 10.0, "");
        r("persistence", self.persistence, 1.0, 10.0, "");
        r("stale_after", self.stale_after, 0.1, 600.0, "s");
        r("revisit_weight", self.revisit_weight, 0.0, 100.0, "");
        r("view_distance", self.view_distance, 0.0, 10.0, "m");
        r("view_radius", self.view_radius, 0.1, 10.0, "m");
        r(
            "stale_maneuver_age",
            self.stale_maneuver_age,
            0.0,
            600.0,
            "s",
        );
        r("lookahead", f64::from(self.lookahead), 0.0, 64.0, "");
        r("lookahead_weight", self.lookahead_weight, 0.0, 10.0, "");
        e
    }

    fn spin_rate(&self) -> f64 {
        PI / self.reversal_spin
    }
}

/// The planner's belief about one target.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    /// Track id (not an identity: a robot may get a new one).
    pub id: u32,
    /// Position, world ENU `[m]`.
    pub position: [f64; 2],
    /// Heading, ENU `[rad]`.
    pub heading: f64,
    /// Covariance of (x `[m]`, y `[m]`, heading `[rad]`).
    pub covariance: [[f64; 3]; 3],
    /// Clockwise turn still to come of the spin it is in (0 when driving) `[rad]`.
    pub spin_remaining: f64,
    /// Time since its last detection `[s]`.
    pub age: f64,
}

/// The planner's belief about one obstacle robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// Position, world ENU `[m]`.
    pub position: [f64; 2],
    /// Velocity, world ENU `[m/s]` (zero while it is stopped against something).
    pub velocity: [f64; 2],
    /// Heading it drives along, also while stopped, ENU `[rad]`.
    pub heading: f64,
    /// Added to every clearance from it: `clearance_sigmas` × the σ of its position along its
    /// worst axis, at most `MAX_CLEARANCE_MARGIN` `[m]` (a track seen long ago, or only ever
    /// predicted from the rules' start, is kept farther from).
    pub margin: f64,
    /// σ of its angle on its circle about the field's centre (the tracker's) `[rad]`.
    pub angle_sigma: f64,
    /// Time since its last detection (infinite: never detected) `[s]`.
    pub age: f64,
}

/// The most an obstacle's uncertainty adds to a clearance `[m]`.
pub const MAX_CLEARANCE_MARGIN: f64 = 2.0;

/// Most points [`plausible_arc`] puts on one obstacle's arc `[-]`.
const ARC_POINTS: usize = 24;

/// Where else on its circle (about `centre`, nominal `radius`, world ENU `[m]`) obstacle `o`
/// may be: the arc from `arc_sigmas` σ of its angle ahead of its mean (clockwise, the way it
/// drives) to as many σ plus the stop lag behind it, cut into pieces of at most a metre (at
/// most [`ARC_POINTS`] of them), a keep-clear obstacle at the middle of each moving along the
/// circle with it, with a margin of half a piece. Empty when the arc is under a metre (a track seen just now),
/// with `arc_sigmas` 0, or for an obstacle not on a circle about `centre`.
///
/// Why: a track unseen for a minute was 6–7 m off at a σ of 2 m (the obstacles stop while
/// something stands in front of them, which the tracker's circle model spreads only as
/// diffusion), and its position σ in x, y, a margin round one point capped at
/// [`MAX_CLEARANCE_MARGIN`], cannot hold an angle spread over the circle: the crashes at the
/// detector level were into such poles.
pub fn plausible_arc(
    cfg: &PlannerConfig,
    o: &Obstacle,
    centre: [f64; 2],
    radius: f64,
) -> Vec<Obstacle> {
    use std::f64::consts::TAU;
    if cfg.arc_sigmas <= 0.0 || !(radius > 0.5) {
        return Vec::new();
    }
    let (dx, dy) = (o.position[0] - centre[0], o.position[1] - centre[1]);
    let rho = dx.hypot(dy);
    if !(rho > 0.5) {
        return Vec::new();
    }
    let sa = if o.angle_sigma.is_finite() {
        o.angle_sigma.max(0.0)
    } else {
        TAU
    };
    // The mean of an angle spread σ lies inside the circle (exp(−σ²/2) of the radius for a
    // wrapped normal; the UKF's sigma points put it anywhere in): the track's own distance
    // while the spread is small, else the nominal circle.
    let r = if sa < 0.3 { rho } else { radius }.clamp(radius - 1.0, radius + 1.0);
    let lag = if o.age.is_finite() {
        (cfg.robot_speed * o.age).min(cfg.stop_lag)
    } else {
        cfg.stop_lag
    }
    .max(0.0);
    let theta = dy.atan2(dx);
    let ahead = cfg.arc_sigmas * sa;
    let behind = cfg.arc_sigmas * sa + lag / r;
    let span = (ahead + behind).min(TAU);
    let length = span * r;
    if !(length >= 1.0) {
        return Vec::new();
    }
    // One point at the middle of each of n equal pieces of the arc, its margin half a
    // piece: the points' discs cover the arc and end where it ends. (Points at the arc's
    // ends with margins of half their spacing reached half a spacing past each end: a track
    // unseen for 1–3 s, its arc 1–1.6 m long in two points, was kept clear of to 4 σ along
    // its circle, and its 0.5–0.8 m margins ended 8 of 11 touch descents abandoned in
    // detector-level seeds 1–4 with the nearest pole 1.65–3.5 m off.)
    let n = (length.ceil() as usize).clamp(2, ARC_POINTS);
    let step = span / n as f64;
    let speed = o.velocity[0].hypot(o.velocity[1]);
    (0..n)
        .map(|k| {
            // From ahead (clockwise, smaller angles) to behind.
            let a = theta - ahead + step * (k as f64 + 0.5);
            let heading = a - std::f64::consts::FRAC_PI_2;
            Obstacle {
                position: [centre[0] + r * a.cos(), centre[1] + r * a.sin()],
                velocity: [speed * heading.cos(), speed * heading.sin()],
                heading,
                margin: (0.5 * step * r).min(MAX_CLEARANCE_MARGIN),
                angle_sigma: 0.0,
                age: o.age,
            }
        })
        .collect()
}

impl Obstacle {
    /// Where it will be `dt` `[s]` from now turning about `centre` (world ENU `[m]`) at the
    /// angular rate its velocity has about it: the obstacles circle the field's centre, and
    /// over 10 s a straight line leaves their circle by a metre `[m]`.
    pub fn about(&self, centre: [f64; 2], dt: f64) -> [f64; 2] {
        let r = [self.position[0] - centre[0], self.position[1] - centre[1]];
        let r2 = r[0] * r[0] + r[1] * r[1];
        if r2 < 1e-6 {
            return self.at(dt);
        }
        let w = (r[0] * self.velocity[1] - r[1] * self.velocity[0]) / r2;
        let (s, c) = (w * dt).sin_cos();
        [
            centre[0] + c * r[0] - s * r[1],
            centre[1] + s * r[0] + c * r[1],
        ]
    }

    /// The same obstacle driving again at `speed` `[m/s]` along its heading (a stopped
    /// obstacle restarts when what stopped it moves away).
    pub fn resumed(&self, speed: f64) -> Obstacle {
        Obstacle {
            velocity: [speed * self.heading.cos(), speed * self.heading.sin()],
            ..*self
        }
    }

    /// The same obstacle `dt` `[s]` from now, turned about `centre` as [`Obstacle::about`]
    /// has it (its velocity and heading turned with it).
    pub fn advanced(&self, centre: [f64; 2], dt: f64) -> Obstacle {
        let p = self.about(centre, dt);
        let a0 = (self.position[1] - centre[1]).atan2(self.position[0] - centre[0]);
        let a1 = (p[1] - centre[1]).atan2(p[0] - centre[0]);
        let (s, c) = (a1 - a0).sin_cos();
        let v = self.velocity;
        Obstacle {
            position: p,
            velocity: [c * v[0] - s * v[1], s * v[0] + c * v[1]],
            heading: self.heading + (a1 - a0),
            ..*self
        }
    }

    /// Where it will be `dt` `[s]` from now (constant velocity) `[m]`.
    pub fn at(&self, dt: f64) -> [f64; 2] {
        [
            self.position[0] + self.velocity[0] * dt,
            self.position[1] + self.velocity[1] * dt,
        ]
    }
}

/// What the planner knows at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct Situation {
    /// Now, on the run's clock `[s]`.
    pub now: f64,
    /// Game time now (since the start signal) `[s]`.
    pub game_time: f64,
    /// Game length `[s]`.
    pub game_length: f64,
    /// Side of the square field `[m]` (green edge at y = size).
    pub field_size: f64,
    /// The drone's position, world ENU `[m]`.
    pub drone: [f64; 3],
    /// Phase of the targets' shared 20 s timer now (time since the last reversal began) `[s]`.
    pub timer_phase: f64,
    /// Variance of `timer_phase` `[s^2]`.
    pub timer_phase_variance: f64,
    /// The targets still on the field.
    pub targets: Vec<Target>,
    /// The obstacle robots.
    pub obstacles: Vec<Obstacle>,
    /// The target being worked on, if any (its score gets `commitment`).
    pub current: Option<u32>,
    /// The choice being flown, if any: a block keeps its landing point and bump time while
    /// they stay feasible (its continuation is scored as a candidate, with `persistence`), so
    /// that a replan does not push the landing point ahead of the target at every call.
    pub plan: Option<Choice>,
}

/// A planned action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// `count` top touches on a target.
    Touch {
        /// Track id.
        target: u32,
        /// Touches `[-]`.
        count: u32,
    },
    /// Land in the target's path and let its bumper hit the drone.
    Block {
        /// Track id.
        target: u32,
    },
    /// Fly over a stale track's predicted position to see it again.
    Revisit {
        /// Track id.
        target: u32,
    },
    /// Look for targets around a point.
    Search,
    /// Nothing worth doing: wait near the targets.
    Wait,
}

/// The planner's choice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    /// What to do.
    pub action: Action,
    /// Where: the first contact's point (touch), the landing point (block), the point to fly
    /// over (revisit, search, wait), world ENU `[m]`.
    pub aim: [f64; 2],
    /// The target's predicted position at the first contact (touch: `aim`; block: the robot's
    /// centre at the bump), world ENU `[m]`.
    pub contact: [f64; 2],
    /// When the first contact is expected (touch, block), on the run's clock `[s]`; `now` plus
    /// the flight time otherwise.
    pub at: f64,
    /// Value gained over doing nothing `[-]` (expected targets scored, in the value's units).
    pub gain: f64,
    /// Gain per second of drone time `[1/s]`: what the choice maximised.
    pub score: f64,
    /// Probability that the maneuver applies to the target (the sigma points it reaches) `[-]`.
    pub success_probability: f64,
    /// Drone time the action takes `[s]`.
    pub duration: f64,
    /// Candidates evaluated `[-]`.
    pub candidates: u32,
}

/// How a rollout ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Exit {
    /// Still on the field at the horizon.
    Inside,
    /// Over the green edge at the time `[s]`.
    Green(f64),
    /// Over another edge at the time `[s]`.
    Lost(f64),
}

/// A maneuver's contact in a rollout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// When `[s]`.
    pub t: f64,
    /// A block (180°, the robot stops first) or a touch (45°).
    pub block: bool,
    /// Where the drone makes it, world ENU `[m]`.
    pub aim: [f64; 2],
    /// How far from `aim` the robot may be for it to happen `[m]`.
    pub reach: f64,
}

/// A robot's state in a rollout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// Position `[m]`.
    pub position: [f64; 2],
    /// Heading `[rad]`: now, on input; after the spin in progress, on output.
    pub heading: f64,
    /// Clockwise turn left of the spin it is in `[rad]`.
    pub spin_remaining: f64,
}

/// The firmware's motion of one robot from `t0` to `t1` `[s]`, with reversals at `next_rev`,
/// `next_rev + period`, …, the `contacts` (each applies if the robot is driving and within its
/// reach at its time), absorbing edges. Returns the exit, the final state and how many
/// contacts applied.
pub fn rollout(
    cfg: &PlannerConfig,
    field: f64,
    start: RobotState,
    t0: f64,
    t1: f64,
    mut next_rev: f64,
    contacts: &[Contact],
) -> (Exit, RobotState, u32) {
    let rate = cfg.spin_rate();
    let v = cfg.robot_speed;
    let r = cfg.robot_radius;
    let mut s = start;
    // From here on `heading` is the heading after the spin in progress.
    s.heading -= s.spin_remaining.max(0.0);
    let mut t = t0;
    let mut spin_end = if s.spin_remaining > 0.0 {
        t0 + s.spin_remaining / rate
    } else {
        f64::NEG_INFINITY
    };
    let mut k = 0;
    let mut applied = 0;
    while next_rev < t0 {
        next_rev += cfg.reversal_period;
    }
    while t < t1 - 1e-9 {
        let ev = contacts.get(k).map_or(f64::INFINITY, |c| c.t);
        if t < spin_end {
            // Spinning in place; contacts during the spin are ignored (the firmware does).
            let next = spin_end.min(t1).min(next_rev);
            while k < contacts.len() && contacts[k].t <= next {
                k += 1;
            }
            t = next;
            if t >= spin_end - 1e-9 {
                s.spin_remaining = 0.0;
            } else {
                s.spin_remaining = (spin_end - t) * rate;
            }
            if (t - next_rev).abs() < 1e-9 {
                // The timer fires while it spins: a full 180° from here.
                s.heading -= PI;
                spin_end = t + cfg.reversal_spin;
                s.spin_remaining = PI;
                next_rev += cfg.reversal_period;
            }
            continue;
        }
        let next = t1.min(next_rev).min(ev);
        let dt = next - t;
        let (c, sn) = (s.heading.cos(), s.heading.sin());
        // Earliest time the centre passes an edge by the radius.
        let mut exit: Option<(f64, bool)> = None;
        let mut check = |p: f64, d: f64, green_if_high: bool| {
            if d > 1e-12 {
                let tau = (field + r - p) / d;
                if tau >= 0.0 && tau <= dt && exit.is_none_or(|e| tau < e.0) {
                    exit = Some((tau, green_if_high));
                }
            } else if d < -1e-12 {
                let tau = (-r - p) / d;
                if tau >= 0.0 && tau <= dt && exit.is_none_or(|e| tau < e.0) {
                    exit = Some((tau, false));
                }
            }
        };
        check(s.position[0], v * c, false);
        check(s.position[1], v * sn, true);
        if let Some((tau, green)) = exit {
            s.position = [s.position[0] + v * c * tau, s.position[1] + v * sn * tau];
            let at = t + tau;
            return (
                if green {
                    Exit::Green(at)
                } else {
                    Exit::Lost(at)
                },
                s,
                applied,
            );
        }
        s.position = [s.position[0] + v * c * dt, s.position[1] + v * sn * dt];
        t = next;
        if (t - next_rev).abs() < 1e-9 {
            s.heading -= PI;
            spin_end = t + cfg.reversal_spin;
            s.spin_remaining = PI;
            next_rev += cfg.reversal_period;
        } else if (t - ev).abs() < 1e-9 {
            let ct = contacts[k];
            k += 1;
            let d = (s.position[0] - ct.aim[0]).hypot(s.position[1] - ct.aim[1]);
            if d <= ct.reach {
                applied += 1;
                let turn = if ct.block { PI } else { FRAC_PI_4 };
                s.heading -= turn;
                spin_end = t + turn / rate;
                s.spin_remaining = turn;
            }
        }
    }
    (Exit::Inside, s, applied)
}

/// The expected outcome of a target's belief under a set of contacts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// Expected value `[-]`.
    pub value: f64,
    /// Probability of leaving over the green edge before the horizon `[-]`.
    pub p_green: f64,
    /// Probability of leaving over another edge before the horizon `[-]`.
    pub p_lost: f64,
    /// Probability that the first contact applies `[-]`.
    pub p_applied: f64,
}

fn points() -> MerweScaled {
    // n = 4, α = 1, β = 2, κ = 1: λ = 1, every weight positive (1/5 and 1/10).
    MerweScaled::new(4, 1.0, 2.0, 1.0)
}

/// The unscented transform of `target`'s belief (x, y, heading, timer phase) through
/// [`rollout`] from `now` to `horizon` `[s]`, scored as the module docs say.
pub fn outcome(
    cfg: &PlannerConfig,
    sit: &Situation,
    target: &Target,
    horizon: f64,
    contacts: &[Contact],
) -> Outcome {
    let sp = points();
    let mut x = DVector::zeros(4);
    x[0] = target.position[0];
    x[1] = target.position[1];
    x[2] = target.heading;
    x[3] = sit.timer_phase;
    let mut p = DMatrix::zeros(4, 4);
    for i in 0..3 {
        for j in 0..3 {
            p[(i, j)] = target.covariance[i][j];
        }
    }
    let span = (horizon - sit.now).max(0.0);
    p[(2, 2)] += cfg.heading_diffusion * span;
    p[(3, 3)] = sit.timer_phase_variance.clamp(1e-6, 25.0);
    for i in 0..4 {
        p[(i, i)] = p[(i, i)].max(1e-8);
    }
    let pts = match sp.points(&x, &p) {
        Ok(m) => m,
        Err(_) => DMatrix::from_fn(1, 4, |_, j| x[j]),
    };
    let (wm, _) = sp.weights();
    let mut out = Outcome {
        value: 0.0,
        p_green: 0.0,
        p_lost: 0.0,
        p_applied: 0.0,
    };
    let n = pts.nrows();
    let wsum: f64 = if n == 1 { 1.0 } else { wm.iter().sum() };
    for i in 0..n {
        let w = if n == 1 { 1.0 } else { wm[i] / wsum };
        let phase = pts[(i, 3)];
        let next_rev = sit.now + (cfg.reversal_period - phase.rem_euclid(cfg.reversal_period));
        let start = RobotState {
            position: [pts[(i, 0)], pts[(i, 1)]],
            heading: pts[(i, 2)],
            spin_remaining: target.spin_remaining,
        };
        let (exit, end, applied) = rollout(
            cfg,
            sit.field_size,
            start,
            sit.now,
            horizon,
            next_rev,
            contacts,
        );
        if applied > 0 {
            out.p_applied += w;
        }
        let v = match exit {
            Exit::Green(t) => {
                out.p_green += w;
                1.0 - 0.2 * (t - sit.now) / span.max(1.0)
            }
            Exit::Lost(_) => {
                out.p_lost += w;
                -cfg.loss_penalty
            }
            Exit::Inside => {
                cfg.progress_weight * (end.position[1] - start.position[1]) / sit.field_size
            }
        };
        out.value += w * v;
    }
    out
}

/// The probability that `tg` is within `view_radius` of its predicted position: its position
/// covariance's 2-D Gaussian mass in that circle, by the isotropic bound of its larger
/// eigenvalue (`1 − exp(−r² / 2λ_max)`, a lower bound) `[-]`.
pub fn found_probability(cfg: &PlannerConfig, tg: &Target) -> f64 {
    let c = &tg.covariance;
    let l = largest_eigenvalue(c[0][0], c[0][1], c[1][1]);
    if !(l.is_finite() && l > 0.0) {
        return if l == 0.0 { 1.0 } else { 0.0 };
    }
    1.0 - (-cfg.view_radius * cfg.view_radius / (2.0 * l)).exp()
}

/// The larger eigenvalue of the symmetric 2 × 2 matrix `[[a, b], [b, d]]` (a position
/// covariance's variance along its worst axis).
fn largest_eigenvalue(a: f64, b: f64, d: f64) -> f64 {
    0.5 * (a + d) + (0.25 * (a - d) * (a - d) + b * b).sqrt()
}

/// Time the drone needs to fly `d` `[m]` from rest to rest (trapezoidal speed profile), and
/// `high_transit_time` more beyond `low_transit_max` (the climb to the cruise height and the
/// descent) `[s]`.
pub fn flight_time(cfg: &PlannerConfig, d: f64) -> f64 {
    let high = if d > cfg.low_transit_max {
        cfg.high_transit_time
    } else {
        0.0
    };
    level_flight_time(cfg, d) + high
}

/// [`flight_time`] at one height: the trapezoidal speed profile only `[s]`.
pub fn level_flight_time(cfg: &PlannerConfig, d: f64) -> f64 {
    let (a, v) = (cfg.drone_acceleration, cfg.drone_speed);
    if d <= v * v / a {
        2.0 * (d.max(0.0) / a).sqrt()
    } else {
        d / v + v / a
    }
}

/// The mean path of `target` (no contacts): its position at `t` `[s]`.
pub fn mean_position(cfg: &PlannerConfig, sit: &Situation, target: &Target, t: f64) -> [f64; 2] {
    let next_rev =
        sit.now + (cfg.reversal_period - sit.timer_phase.rem_euclid(cfg.reversal_period));
    let start = RobotState {
        position: target.position,
        heading: target.heading,
        spin_remaining: target.spin_remaining,
    };
    rollout(
        cfg,
        sit.field_size,
        start,
        sit.now,
        t.max(sit.now),
        next_rev,
        &[],
    )
    .1
    .position
}

/// The earliest time the drone, flying from where it is, can be over `target`'s mean path
/// with `lead` `[s]` to spare, and the point there.
fn intercept(cfg: &PlannerConfig, sit: &Situation, target: &Target, lead: f64) -> (f64, [f64; 2]) {
    let d0 = |p: [f64; 2]| (p[0] - sit.drone[0]).hypot(p[1] - sit.drone[1]);
    let mut t = sit.now + flight_time(cfg, d0(target.position)) + lead;
    for _ in 0..4 {
        let p = mean_position(cfg, sit, target, t);
        t = sit.now + flight_time(cfg, d0(p)) + lead;
    }
    (t, mean_position(cfg, sit, target, t))
}

/// The next reversal at or after `t` `[s]`.
fn next_reversal(cfg: &PlannerConfig, sit: &Situation, t: f64) -> f64 {
    let mut r = sit.now + (cfg.reversal_period - sit.timer_phase.rem_euclid(cfg.reversal_period));
    while r < t {
        r += cfg.reversal_period;
    }
    r
}

impl Situation {
    fn game_end(&self) -> f64 {
        self.now + (self.game_length - self.game_time).max(0.0)
    }
    fn inside(&self, p: [f64; 2], margin: f64) -> bool {
        p.iter()
            .all(|&x| x >= margin && x <= self.field_size - margin)
    }
    fn clear_of_obstacles(&self, p: [f64; 2], from: f64, to: f64, clearance: f64) -> bool {
        self.obstacles.iter().all(|o| {
            let mut t = from;
            loop {
                let q = o.at(t - self.now);
                if (q[0] - p[0]).hypot(q[1] - p[1]) < clearance + o.margin {
                    return false;
                }
                if t >= to {
                    return true;
                }
                t = (t + 0.5).min(to);
            }
        })
    }
}

/// A scored candidate and the contacts it makes on its target (for the lookahead's
/// successor situation).
#[derive(Debug, Clone)]
struct Candidate {
    choice: Choice,
    contacts: Vec<Contact>,
}

/// Every candidate action of `sit`, scored (with the commitment and persistence factors), into
/// `out`; returns how many were evaluated.
fn candidates(cfg: &PlannerConfig, sit: &Situation, out: &mut Vec<Candidate>) -> u32 {
    let mut candidates = 0;
    let end = sit.game_end();
    let mut consider = |c: Choice, contacts: &[Contact]| {
        out.push(Candidate {
            choice: c,
            contacts: contacts.to_vec(),
        });
    };
    for tg in &sit.targets {
        let commit = if sit.current == Some(tg.id) {
            cfg.commitment
        } else {
            1.0
        };
        // Revisit a stale track: fly to where it is in view (`view_distance` from its
        // predicted position, on the line from the drone), worth the chance of finding it
        // there: the share of its belief within `view_radius` of the predicted position.
        // Nearer than that, the drone backs off to the view distance: the oblique cameras see
        // nothing under it, and a revisit that held the drone over the prediction never saw
        // it and never ended (seed 62: 170 s hovering over a track of a robot gone).
        if tg.age > cfg.stale_after {
            candidates += 1;
            let (dx, dy) = (tg.position[0] - sit.drone[0], tg.position[1] - sit.drone[1]);
            let d = dx.hypot(dy);
            let (ux, uy) = if d > 1e-3 {
                (dx / d, dy / d)
            } else {
                // Right over it: back off toward the field's centre.
                let c = 0.5 * sit.field_size;
                let (cx, cy) = (tg.position[0] - c, tg.position[1] - c);
                let n = cx.hypot(cy);
                if n > 1e-3 {
                    (cx / n, cy / n)
                } else {
                    (1.0, 0.0)
                }
            };
            let inside = |x: f64| x.clamp(0.5, (sit.field_size - 0.5).max(0.5));
            let aim = [
                inside(tg.position[0] - cfg.view_distance * ux),
                inside(tg.position[1] - cfg.view_distance * uy),
            ];
            let dur = flight_time(cfg, (d - cfg.view_distance).abs());
            let found = found_probability(cfg, tg);
            let gain = cfg.revisit_weight * (tg.age / 20.0).min(1.0) * found;
            consider(
                Choice {
                    action: Action::Revisit { target: tg.id },
                    aim,
                    contact: tg.position,
                    at: sit.now + dur,
                    gain,
                    score: commit * gain / (dur + 1.0),
                    success_probability: found,
                    duration: dur,
                    candidates: 0,
                },
                &[],
            );
            if tg.age > cfg.stale_maneuver_age {
                continue;
            }
        }
        // Touches.
        let (t_hover, _) = intercept(cfg, sit, tg, 0.0);
        for count in 1..=4u32 {
            candidates += 1;
            let mut contacts = Vec::new();
            let mut ok = true;
            for k in 0..count {
                let t = t_hover + cfg.touch_descent_time + k as f64 * cfg.touch_cycle;
                // Aim at the mean path, with the turns of the touches before.
                let aim = {
                    let next_rev = next_reversal(cfg, sit, sit.now);
                    let (_, s, _) = rollout(
                        cfg,
                        sit.field_size,
                        RobotState {
                            position: tg.position,
                            heading: tg.heading,
                            spin_remaining: tg.spin_remaining,
                        },
                        sit.now,
                        t,
                        next_rev,
                        &contacts,
                    );
                    s.position
                };
                if !sit.inside(aim, 0.3)
                    || !sit.clear_of_obstacles(aim, t - 1.5, t + 1.0, cfg.clearance)
                {
                    ok = false;
                    break;
                }
                contacts.push(Contact {
                    t,
                    block: false,
                    aim,
                    reach: cfg.touch_reach,
                });
            }
            if !ok {
                break;
            }
            let last = contacts.last().map_or(sit.now, |c| c.t);
            let done = last + cfg.touch_climb_time;
            if done > end {
                break;
            }
            let horizon = (next_reversal(cfg, sit, done) + cfg.reversal_spin)
                .max(done + 6.0)
                .min(end);
            let with = outcome(cfg, sit, tg, horizon, &contacts);
            let without = outcome(cfg, sit, tg, horizon, &[]);
            let gain = with.value - without.value;
            let dur = done - sit.now;
            let persist = match sit.plan.map(|p| p.action) {
                Some(Action::Touch { target, count: k }) if target == tg.id && k == count => {
                    cfg.persistence
                }
                _ => 1.0,
            };
            consider(
                Choice {
                    action: Action::Touch {
                        target: tg.id,
                        count,
                    },
                    aim: contacts[0].aim,
                    contact: contacts[0].aim,
                    at: contacts[0].t,
                    gain,
                    score: persist * commit * gain / (dur + 1.0),
                    success_probability: with.p_applied,
                    duration: dur,
                    candidates: 0,
                },
                &contacts,
            );
        }
        // The block being flown, with its landing point and bump time kept.
        if let Some(plan) = sit.plan
            && plan.action == (Action::Block { target: tg.id })
        {
            candidates += 1;
            if let Some(c) = block_choice(cfg, sit, tg, plan.aim, plan.contact, plan.at, end, true)
            {
                let c = Choice {
                    score: cfg.persistence * commit * c.score,
                    ..c
                };
                consider(c, &[block_contact(cfg, &c)]);
            }
        }
        // A block: standing `block_lead_time` before the bumper arrives.
        candidates += 1;
        let (t_over, _) = intercept(cfg, sit, tg, cfg.block_land_time + cfg.block_lead_time);
        // The drone's centre one contact distance ahead of the robot at the bump, on its path;
        // the bump later (the landing point farther along the path) while the robot would
        // spin or pass within the box's corner reach of it once the drone is low.
        let next_rev = next_reversal(cfg, sit, sit.now);
        let start = RobotState {
            position: tg.position,
            heading: tg.heading,
            spin_remaining: tg.spin_remaining,
        };
        let mut block = None;
        for k in 0..=BLOCK_DELAYS {
            let t_bump = t_over + k as f64 * BLOCK_DELAY_STEP;
            let then = rollout(cfg, sit.field_size, start, sit.now, t_bump, next_rev, &[]).1;
            let land = [
                then.position[0] + cfg.contact_distance * then.heading.cos(),
                then.position[1] + cfg.contact_distance * then.heading.sin(),
            ];
            let d = (land[0] - sit.drone[0]).hypot(land[1] - sit.drone[1]);
            let standing = sit.now + flight_time(cfg, d) + cfg.block_land_time;
            if block_side_clear(
                cfg,
                sit,
                tg,
                land,
                standing.min(t_bump) - BLOCK_LOW_TIME,
                t_bump,
            ) {
                block = Some((land, then.position, t_bump));
                break;
            }
        }
        if let Some((land, at_bump, t_bump)) = block
            && let Some(c) = block_choice(cfg, sit, tg, land, at_bump, t_bump, end, false)
        {
            let c = Choice {
                score: commit * c.score,
                ..c
            };
            consider(c, &[block_contact(cfg, &c)]);
        }
    }
    candidates
}

/// The contact of a block choice (its bump).
fn block_contact(cfg: &PlannerConfig, c: &Choice) -> Contact {
    Contact {
        t: c.at,
        block: true,
        aim: c.contact,
        reach: cfg.touch_reach,
    }
}

/// The situation `c` leaves: its time and the drone where it ends (over its target after
/// touches, on the landing point after a block, at the aim otherwise), every target moved on
/// along its mean path to then (its own with the candidate's contacts; those gone over an edge
/// dropped; beliefs' covariances and ages kept: the drone watches them as it goes), the
/// obstacles moved on about the field's centre; nothing being worked on.
fn successor(cfg: &PlannerConfig, sit: &Situation, c: &Candidate) -> Situation {
    let done = sit.now + c.choice.duration.max(0.0);
    let dt = done - sit.now;
    let target = match c.choice.action {
        Action::Touch { target, .. } | Action::Block { target } => Some(target),
        _ => None,
    };
    let next_rev = next_reversal(cfg, sit, sit.now);
    let mut drone = [c.choice.aim[0], c.choice.aim[1], sit.drone[2]];
    let mut targets = Vec::with_capacity(sit.targets.len());
    for tg in &sit.targets {
        let contacts: &[Contact] = if Some(tg.id) == target {
            &c.contacts
        } else {
            &[]
        };
        let start = RobotState {
            position: tg.position,
            heading: tg.heading,
            spin_remaining: tg.spin_remaining,
        };
        let (exit, s, _) = rollout(
            cfg,
            sit.field_size,
            start,
            sit.now,
            done,
            next_rev,
            contacts,
        );
        if Some(tg.id) == target && matches!(c.choice.action, Action::Touch { .. }) {
            drone[0] = s.position[0];
            drone[1] = s.position[1];
        }
        if exit != Exit::Inside {
            continue;
        }
        targets.push(Target {
            position: s.position,
            // The rollout's heading is the one after the spin in progress.
            heading: s.heading + s.spin_remaining,
            spin_remaining: s.spin_remaining,
            ..tg.clone()
        });
    }
    let centre = [0.5 * sit.field_size, 0.5 * sit.field_size];
    let obstacles = sit
        .obstacles
        .iter()
        .map(|o| o.advanced(centre, dt))
        .collect();
    Situation {
        now: done,
        game_time: sit.game_time + dt,
        drone,
        timer_phase: sit.timer_phase + dt,
        targets,
        obstacles,
        current: None,
        plan: None,
        ..sit.clone()
    }
}

/// Chooses the next action (see the module docs).
///
/// Greedy (`lookahead` 0): the candidate of the highest score, its gain per second of drone
/// time (`gain / (duration + 1)`, with the commitment and persistence factors). With the
/// lookahead, the `lookahead` best are each valued over two steps at the best score `ρ` as the
/// rate of drone time: `g − ρ (d + 1) + w · max(0, max_B g_B − ρ (d_B + 1))`, where `B` ranges
/// over the candidates of the situation the first leaves ([`successor`]) and `w` is
/// `lookahead_weight`. The first term is at most 0 and is 0 for the greedy choice, so the
/// lookahead picks another only where what it leaves the drone placed for beats the best rate
/// by more than what it costs now (an average-reward comparison, one step deeper).
pub fn decide(cfg: &PlannerConfig, sit: &Situation) -> Choice {
    let mut cands = Vec::new();
    let mut evaluated = candidates(cfg, sit, &mut cands);
    let mut best: Option<Choice> = None;
    for c in &cands {
        if best.is_none_or(|b| c.choice.score > b.score) {
            best = Some(c.choice);
        }
    }
    if cfg.lookahead > 0
        && let Some(b) = best
        && b.gain >= cfg.min_gain
        && b.score > 0.0
    {
        let rho = b.score;
        let mut order: Vec<usize> = (0..cands.len())
            .filter(|&i| cands[i].choice.gain >= cfg.min_gain && cands[i].choice.score > 0.0)
            .collect();
        // Best first; ties keep the candidates' order (deterministic).
        order.sort_by(|&i, &j| cands[j].choice.score.total_cmp(&cands[i].choice.score));
        order.truncate(cfg.lookahead as usize);
        let mut second = Vec::new();
        let mut best_q = f64::NEG_INFINITY;
        for &i in &order {
            let c = &cands[i];
            let d = c.choice.duration + 1.0;
            let first = c.choice.score * d - rho * d;
            let next = successor(cfg, sit, c);
            second.clear();
            evaluated += candidates(cfg, &next, &mut second);
            let bonus = second
                .iter()
                .filter(|s| s.choice.gain >= cfg.min_gain)
                .map(|s| s.choice.gain - rho * (s.choice.duration + 1.0))
                .fold(0.0f64, f64::max);
            let q = first + cfg.lookahead_weight * bonus;
            if q > best_q {
                best_q = q;
                best = Some(c.choice);
            }
        }
    }
    let mut choice = match best {
        Some(c) if c.gain >= cfg.min_gain => c,
        _ => {
            // Nothing worth doing: search when nothing is known, else wait over the targets.
            let action = if sit.targets.is_empty() {
                Action::Search
            } else {
                Action::Wait
            };
            let aim = if sit.targets.is_empty() {
                [sit.field_size / 2.0, sit.field_size / 2.0]
            } else {
                let n = sit.targets.len() as f64;
                let c = sit.targets.iter().fold([0.0, 0.0], |a, t| {
                    [a[0] + t.position[0] / n, a[1] + t.position[1] / n]
                });
                c
            };
            let d = (aim[0] - sit.drone[0]).hypot(aim[1] - sit.drone[1]);
            Choice {
                action,
                aim,
                contact: aim,
                at: sit.now + flight_time(cfg, d),
                gain: 0.0,
                score: 0.0,
                success_probability: 1.0,
                duration: flight_time(cfg, d),
                candidates: 0,
            }
        }
    };
    choice.candidates = evaluated;
    choice
}

/// How long before it stands on the floor a landing drone is taken to be low enough to meet a
/// robot's side `[s]`: its box's bottom is under the robots' 0.10 m tops for the last 0.1 m
/// of the landing only, but the touchdown's time is the planner's estimate (the drone lands
/// as soon as it is over the point, then waits).
const BLOCK_LOW_TIME: f64 = 0.7;

/// Added to [`corner_reach`] for the drone's landing error `[m]`.
const SIDE_MARGIN: f64 = 0.1;

/// A block whose landing point the robot would spin or pass by within the corner reach of
/// is tried with the bump this much later, farther along its path `[s]`, …
const BLOCK_DELAY_STEP: f64 = 0.25;
/// … at most this many times `[-]`.
const BLOCK_DELAYS: usize = 12;

/// The distance between a robot's centre and the drone's at which the drone's box (square,
/// its half side `contact_distance − robot_radius`) can meet the robot at a corner: half its
/// diagonal plus the robot's radius, 0.665 m by default `[m]`.
pub fn corner_reach(cfg: &PlannerConfig) -> f64 {
    (cfg.contact_distance - cfg.robot_radius).max(0.0) * std::f64::consts::SQRT_2 + cfg.robot_radius
}

/// True when `tg`'s mean path, from `from` until the bump at `t_bump` `[s]`, never has it
/// within the drone box's corner reach of `land` `[m]` (plus [`SIDE_MARGIN`]) but driving at
/// it: spinning there (a reversal, or a touch's turn), or passing by, the box standing low on
/// `land` meets the robot's side, a rules violation. Four of the five violations over seeds
/// 101–200 at perfect information were such blocks, planned while the target spun under the
/// hovering drone just after its timer reversal began, landed 0.58–0.65 m from it; `decide`
/// now plans the bump later instead, farther along the robot's new path.
///
/// The other targets likewise, from `from` until the drone has taken off again
/// (`t_bump + takeoff_time`): two of the four violations over seeds 1–200 at perfect
/// information were another robot spinning (seed 16) or passing by (seed 84) 0.65–0.71 m from
/// a block's landing point. One driving at the box is a block of that robot, within the rules.
fn block_side_clear(
    cfg: &PlannerConfig,
    sit: &Situation,
    tg: &Target,
    land: [f64; 2],
    from: f64,
    t_bump: f64,
) -> bool {
    let reach = corner_reach(cfg) + SIDE_MARGIN;
    let next_rev = next_reversal(cfg, sit, sit.now);
    let from = from.max(sit.now);
    let up = t_bump + cfg.takeoff_time;
    sit.targets.iter().all(|other| {
        let own = other.id == tg.id;
        let until = if own { t_bump } else { up };
        // A robot that cannot come within reach by then is clear.
        let d0 = (land[0] - other.position[0]).hypot(land[1] - other.position[1]);
        if !own && d0 > reach + cfg.robot_speed * (until - sit.now) + 1e-6 {
            return true;
        }
        path_clear_of(cfg, sit, other, land, reach, next_rev, from, until)
    })
}

/// True when `tg`'s mean path from `from` to `until` `[s]` (sampled every 0.1 s) never has it
/// within `reach` `[m]` of `land` `[m]` but driving at it (within 45° of it, not spinning).
fn path_clear_of(
    cfg: &PlannerConfig,
    sit: &Situation,
    tg: &Target,
    land: [f64; 2],
    reach: f64,
    next_rev: f64,
    from: f64,
    until: f64,
) -> bool {
    let start = RobotState {
        position: tg.position,
        heading: tg.heading,
        spin_remaining: tg.spin_remaining,
    };
    let mut t = from;
    loop {
        let (exit, s, _) = rollout(cfg, sit.field_size, start, sit.now, t, next_rev, &[]);
        let (dx, dy) = (land[0] - s.position[0], land[1] - s.position[1]);
        let d = dx.hypot(dy);
        if d < reach {
            // Driving at the landing point: within 45° of it (its centre passes the box's
            // front face, not a corner).
            let at_it = s.spin_remaining <= 0.0
                && (d < 1e-9
                    || (dx * s.heading.cos() + dy * s.heading.sin()) / d > FRAC_PI_4.cos());
            if !at_it {
                return false;
            }
        }
        if exit != Exit::Inside || t >= until {
            return true;
        }
        t = (t + 0.1).min(until);
    }
}

/// A block on `tg`: the drone standing on `land` `[m]` for the bump of the robot's centre at
/// `at_bump` `[m]` at `t_bump` `[s]`; `None` when the landing point is off the field or near an
/// obstacle, the game ends first, or (`kept`: a plan from before) the drone can no longer be
/// standing there `block_lead_time / 2` before the bump. Its score is the gain per second
/// before any commitment factor.
fn block_choice(
    cfg: &PlannerConfig,
    sit: &Situation,
    tg: &Target,
    land: [f64; 2],
    at_bump: [f64; 2],
    t_bump: f64,
    end: f64,
    kept: bool,
) -> Option<Choice> {
    let done = t_bump + cfg.takeoff_time;
    let d = (land[0] - sit.drone[0]).hypot(land[1] - sit.drone[1]);
    let standing = sit.now + flight_time(cfg, d) + cfg.block_land_time;
    if !(sit.inside(land, 0.5)
        && (!kept || standing <= t_bump - 0.5 * cfg.block_lead_time)
        && sit.clear_of_obstacles(
            land,
            (t_bump - cfg.block_land_time - 1.0).max(sit.now),
            done,
            cfg.clearance,
        )
        && done <= end)
    {
        return None;
    }
    let contacts = [Contact {
        t: t_bump,
        block: true,
        aim: at_bump,
        reach: cfg.touch_reach,
    }];
    let horizon = (next_reversal(cfg, sit, done) + cfg.reversal_spin)
        .max(done + 6.0)
        .min(end);
    let with = outcome(cfg, sit, tg, horizon, &contacts);
    let without = outcome(cfg, sit, tg, horizon, &[]);
    let gain = with.value - without.value;
    let dur = done - sit.now;
    Some(Choice {
        action: Action::Block { target: tg.id },
        aim: land,
        contact: at_bump,
        at: t_bump,
        gain,
        score: gain / (dur + 1.0),
        success_probability: with.p_applied,
        duration: dur,
        candidates: 0,
    })
}

/// The planner's beliefs from a `tracks` message at `now` `[s]`: the targets still on the field
/// (not retired) and the obstacles, and the timer phase with its variance (the message's, or
/// `fallback_phase` with a variance of 0.01 s² where the tracker does not know it yet).
pub fn beliefs(
    cfg: &PlannerConfig,
    tracks: &Tracks,
    now: f64,
    fallback_phase: f64,
) -> (Vec<Target>, Vec<Obstacle>, f64, f64) {
    let mut targets = Vec::new();
    let mut obstacles = Vec::new();
    // Time since a track's last detection (infinite: never detected) `[s]`.
    let age_of = |t: &RobotTrack| {
        if t.last_seen_ns == 0 {
            f64::INFINITY
        } else {
            (now - t.last_seen_ns as f64 * 1e-9).max(0.0)
        }
    };
    let n = (tracks.count as usize).min(tracks.tracks.len());
    let rate = cfg.spin_rate();
    for t in &tracks.tracks[..n] {
        let pos = [f64::from(t.position[0]), f64::from(t.position[1])];
        let h = f64::from(t.heading);
        if !(pos.iter().all(|x| x.is_finite()) && h.is_finite()) {
            continue;
        }
        let mp = &t.mode_probabilities;
        if mp[robot_mode::LEFT_FIELD as usize] > 0.5 {
            continue;
        }
        if t.kind == robot_kind::OBSTACLE {
            let s = f64::from(t.speed);
            let s = if s.is_finite() { s } else { 0.0 };
            let c = &t.covariance;
            let l = largest_eigenvalue(f64::from(c[0]), f64::from(c[1]), f64::from(c[4]));
            let margin = if l.is_finite() && l > 0.0 {
                (cfg.clearance_sigmas * l.sqrt()).min(MAX_CLEARANCE_MARGIN)
            } else if l.is_finite() {
                0.0
            } else {
                MAX_CLEARANCE_MARGIN
            };
            // The message's heading variance is the angle's on the circle (the heading is
            // the tangent's).
            let va = f64::from(c[8]);
            let angle_sigma = if va.is_finite() && va > 0.0 {
                va.sqrt()
            } else {
                0.0
            };
            let age = age_of(t);
            obstacles.push(Obstacle {
                position: pos,
                velocity: [s * h.cos(), s * h.sin()],
                heading: h,
                margin,
                angle_sigma,
                age,
            });
            continue;
        }
        if t.kind != robot_kind::TARGET {
            continue;
        }
        let (mut best, mut bp) = (0usize, -1.0f32);
        for (i, &p) in mp.iter().enumerate() {
            if p > bp {
                (best, bp) = (i, p);
            }
        }
        let tim = f64::from(t.time_in_mode).max(0.0);
        let tim = if tim.is_finite() { tim } else { 0.0 };
        let spin_remaining = match best as u32 {
            robot_mode::SPIN_TIMER | robot_mode::SPIN_BUMP => (PI - rate * tim).max(0.0),
            robot_mode::SPIN_TOUCH => (FRAC_PI_4 - rate * tim).max(0.0),
            _ => 0.0,
        };
        let mut cov = [[0.0; 3]; 3];
        for (i, row) in cov.iter_mut().enumerate() {
            for (j, c) in row.iter_mut().enumerate() {
                let v = f64::from(t.covariance[i * 3 + j]);
                *c = if v.is_finite() { v } else { 0.0 };
            }
        }
        let age = age_of(t);
        targets.push(Target {
            id: t.id,
            position: pos,
            // The heading it will drive on once the current spin is over.
            heading: h,
            covariance: cov,
            spin_remaining,
            age,
        });
    }
    let (phase, var) = if tracks.timer_phase.is_finite() && tracks.timer_phase_variance.is_finite()
    {
        (
            f64::from(tracks.timer_phase),
            f64::from(tracks.timer_phase_variance),
        )
    } else {
        (fallback_phase, 0.01)
    };
    (targets, obstacles, phase, var)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn target(id: u32, x: f64, y: f64, heading: f64) -> Target {
        Target {
            id,
            position: [x, y],
            heading,
            covariance: [[1e-6, 0.0, 0.0], [0.0, 1e-6, 0.0], [0.0, 0.0, 1e-6]],
            spin_remaining: 0.0,
            age: 0.0,
        }
    }

    fn situation(targets: Vec<Target>, obstacles: Vec<Obstacle>) -> Situation {
        Situation {
            now: 50.0,
            game_time: 50.0,
            game_length: 600.0,
            field_size: 20.0,
            drone: [10.0, 8.0, 0.8],
            timer_phase: 3.0,
            timer_phase_variance: 1e-6,
            targets,
            obstacles,
            current: None,
            plan: None,
        }
    }

    /// An obstacle on the 5 m circle about the centre, driving clockwise at 0.33 m/s.
    fn circling(angle: f64) -> Obstacle {
        let h = angle - FRAC_PI_2;
        Obstacle {
            position: [10.0 + 5.0 * angle.cos(), 10.0 + 5.0 * angle.sin()],
            velocity: [0.33 * h.cos(), 0.33 * h.sin()],
            heading: h,
            margin: 0.0,
            angle_sigma: 0.0,
            age: 0.0,
        }
    }

    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn the_successor_moves_every_target_and_obstacle_on_to_the_end_of_the_maneuver() {
        let cfg = PlannerConfig::default();
        // Heading south (worth turning) next to the drone; another driving east far off; one
        // a metre from the green edge heading north, gone over it within a few seconds.
        let sit = situation(
            vec![
                target(1, 10.0, 9.0, -FRAC_PI_2),
                target(2, 3.0, 15.0, 0.0),
                target(3, 16.0, 19.5, FRAC_PI_2),
            ],
            vec![circling(-2.0)],
        );
        let mut cands = Vec::new();
        candidates(&cfg, &sit, &mut cands);
        let c = cands
            .iter()
            .find(|c| {
                matches!(
                    c.choice.action,
                    Action::Touch {
                        target: 1,
                        count: 2
                    }
                )
            })
            .expect("two touches on target 1");
        assert_eq!(c.contacts.len(), 2);
        let next = successor(&cfg, &sit, c);
        let done = sit.now + c.choice.duration;
        assert!((next.now - done).abs() < 1e-12);
        assert!((next.timer_phase - (sit.timer_phase + c.choice.duration)).abs() < 1e-12);
        assert!(next.current.is_none() && next.plan.is_none());
        // Target 3 left over the green edge (0.67 m at 0.33 m/s: 2 s) before the end.
        assert!(c.choice.duration > 3.0, "{}", c.choice.duration);
        let ids: Vec<u32> = next.targets.iter().map(|t| t.id).collect();
        assert_eq!(ids, vec![1, 2]);
        // Target 2 on its mean path: 0.33 m/s east until the reversal at 17 s from now.
        let t2 = &next.targets[1];
        let expect = mean_position(&cfg, &sit, &sit.targets[1], done);
        assert!((t2.position[0] - expect[0]).abs() < 1e-9);
        let dt = c.choice.duration.min(17.0);
        assert!(
            (t2.position[0] - (3.0 + 0.33 * dt)).abs() < 1e-6,
            "{:?}",
            t2.position
        );
        // Target 1 turned by both touches (90° clockwise: from south to west), the drone over it.
        let t1 = &next.targets[0];
        let final_heading = t1.heading - t1.spin_remaining;
        let d = (final_heading - (-PI)).rem_euclid(2.0 * PI);
        assert!(d.min(2.0 * PI - d) < 1e-6, "heading {final_heading}");
        assert_eq!(next.drone[0], t1.position[0]);
        assert_eq!(next.drone[1], t1.position[1]);
        // The obstacle on its circle, 0.33 m/s × dt along it, still tangent.
        let o = next.obstacles[0];
        let r = (o.position[0] - 10.0).hypot(o.position[1] - 10.0);
        assert!((r - 5.0).abs() < 1e-9, "{r}");
        let a = (o.position[1] - 10.0).atan2(o.position[0] - 10.0);
        let turned = (-2.0 - a).rem_euclid(2.0 * PI);
        assert!(
            (turned - 0.33 * c.choice.duration / 5.0).abs() < 1e-6,
            "{turned}"
        );
        let radial =
            o.velocity[0] * (o.position[0] - 10.0) + o.velocity[1] * (o.position[1] - 10.0);
        assert!(radial.abs() < 1e-9);
        assert!((o.velocity[0].hypot(o.velocity[1]) - 0.33).abs() < 1e-12);
        assert!(
            ((o.heading - (a - FRAC_PI_2)).rem_euclid(2.0 * PI))
                .min((a - FRAC_PI_2 - o.heading).rem_euclid(2.0 * PI))
                < 1e-9
        );
    }

    #[test]
    fn a_lookahead_of_one_is_the_greedy_choice_and_a_deeper_one_picks_among_the_best() {
        let greedy = PlannerConfig::default();
        let sit = situation(
            vec![
                target(1, 10.0, 9.0, -FRAC_PI_2),
                target(2, 3.0, 12.0, -1.0),
                target(3, 14.0, 6.0, -2.5),
                target(4, 12.0, 11.0, PI),
            ],
            vec![circling(-2.0)],
        );
        let g = decide(&greedy, &sit);
        let one = decide(
            &PlannerConfig {
                lookahead: 1,
                ..greedy.clone()
            },
            &sit,
        );
        assert_eq!(g.action, one.action);
        assert_eq!(g.aim, one.aim);
        let deep_cfg = PlannerConfig {
            lookahead: 4,
            ..greedy.clone()
        };
        let deep = decide(&deep_cfg, &sit);
        assert!(deep.candidates > g.candidates);
        let mut cands = Vec::new();
        candidates(&greedy, &sit, &mut cands);
        let mut scores: Vec<f64> = cands.iter().map(|c| c.choice.score).collect();
        scores.sort_by(|a, b| b.total_cmp(a));
        assert!(
            deep.score >= scores[3],
            "{} not among the best 4 {:?}",
            deep.score,
            &scores[..4]
        );
    }
}
