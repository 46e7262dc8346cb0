//! The `traj` stage's logic, pure: goals in (`decision`), the autopilot's estimate in
//! (`vehicle_local_position`), trajectories and a setpoint stream out.
//!
//! - A goal comes with every [`Decision`] whose action flies somewhere (`GOTO`, `SEARCH`,
//!   `TOUCH`, `BLOCK`, `WAIT`). `NONE` and `LAND` stop the stream (the autopilot lands on its
//!   own).
//! - A goal may move (`goal_velocity` finite and non-zero: following a target): it is at
//!   `goal_position + goal_velocity (t − stamp)`. The plan then ends on the moving goal at its
//!   velocity (the end point found by one fixed-point step on the plan's duration), and after
//!   the plan the setpoint follows the goal with its velocity as feed-forward.
//! - When the goal moves by more than `replan_distance` (or there is no plan), a minimum-time
//!   trajectory is planned from the current state: position and velocity from the estimate,
//!   acceleration and jerk from the reference of the plan being flown (zero without one), to
//!   the goal at rest, within `force_limits`.
//! - Setpoints (position, velocity, acceleration, jerk, yaw, yaw rate) are sampled from the
//!   plan at `setpoint_rate`; after its end the goal is held.
//! - If planning fails the error is kept, counted and logged, and the stream falls back to a
//!   plain position setpoint at the goal (zero velocity feed-forward), so the autopilot's own
//!   position controller flies there: the vehicle is never left without setpoints while a
//!   goal stands. A goal the vehicle is already at (within 1 mm) is held the same way. A goal
//!   farther than [`FAR_FALLBACK`] is not flown so: the vehicle holds where it is and the plan
//!   is tried again every [`RETRY_PERIOD`] (a 12 m position step at the cruise height made the
//!   autopilot tilt to its limit and sink 1.2 m, into a pole's height: m7 sim seed 16, 388 s).
//! - The tracking error (reference position − estimate) is accumulated while a plan runs and
//!   for 1 s after it ends.

use crate::flat::Model;
use crate::minsnap::{Boundary, Constraints, Problem, Waypoint};
use crate::mintime::{MinTimeOptions, plan_min_time};
use crate::poly::Trajectory;
use msgs::{
    Decision, Header, MAX_TRAJ_SEGMENTS, Setpoint, TRAJ_COEFFS, VehicleLocalPosition, action,
};

/// The stage's settings (`[traj]` in `mission.toml`).
#[derive(Debug, Clone, PartialEq)]
pub struct StreamConfig {
    /// Setpoint rate `[Hz]`.
    pub setpoint_rate: f64,
    /// Goal movement that triggers a replan `[m]`.
    pub replan_distance: f64,
    /// The motor force band plans may use `[N]`.
    pub force_limits: [f64; 2],
    /// The horizontal specific thrust plans may use `[m/s²]` (see
    /// [`MinTimeOptions::max_horizontal_accel`]); `None` = only the force band limits it.
    pub max_horizontal_accel: Option<f64>,
    /// Altitude floor and ceiling for plans, world ENU z `[m]`; `None` = unconstrained.
    pub altitude: Option<[f64; 2]>,
    /// The area goals are kept in, `[x_min, y_min, x_max, y_max]` world ENU `[m]` (the
    /// field: a goal outside it, such as a target's predicted position past an edge, is
    /// moved onto its edge, so no plan leads into the autopilot's geofence); `None` = none.
    pub area: Option<[f64; 4]>,
}

/// Tracking and planning statistics for the run's summary.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StreamReport {
    /// Trajectories planned.
    pub plans: u32,
    /// Plans that failed (the stream fell back to a position setpoint).
    pub plan_failures: u32,
    /// The last planning error.
    pub last_error: Option<String>,
    /// Tracking samples (estimate vs reference) `[-]`.
    pub tracking_samples: u64,
    /// RMS of |reference − estimate| position `[m]`.
    pub tracking_rms_m: f64,
    /// Largest |reference − estimate| position `[m]`.
    pub tracking_max_m: f64,
    /// Sum of the planned durations `[s]`.
    pub planned_seconds: f64,
    /// Braking plans flown because the goal could not be reached from the state `[-]`.
    pub braking_plans: u32,
    /// Plans replanned from rest acceleration and jerk because the first one wandered out of
    /// the box of its start and goal (see [`wanders`]) `[-]`.
    pub detours_avoided: u32,
    /// Plans that could not be made from the state as it was and were made again keeping the
    /// current yaw, or from rest acceleration and jerk `[-]`.
    pub retried_plans: u32,
    /// Braking plans flown first because the plan to the goal sank under or rose over its
    /// vertical box (see [`vertical_box`]) `[-]`.
    pub vertical_boxed: u32,
    /// Plans that left the area by more than [`AREA_MARGIN`], a braking plan flown first
    /// instead `[-]`.
    pub area_boxed: u32,
    sum_sq: f64,
}

/// A goal, fixed or moving.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Goal {
    /// Position at `stamp_ns`, world ENU `[m]`.
    position: [f64; 3],
    /// Velocity, world ENU `[m/s]` (zero for a fixed goal).
    velocity: [f64; 3],
    /// Time of `position` `[ns]`.
    stamp_ns: u64,
    /// Yaw at the goal `[rad]`; `None` = keep.
    yaw: Option<f64>,
}

impl Goal {
    fn moving(&self) -> bool {
        self.velocity.iter().any(|v| *v != 0.0)
    }
    /// Where the goal is at `t_ns` (a moving goal stops at the altitude limits; any goal at
    /// the area's edge).
    fn at(&self, t_ns: u64, altitude: Option<[f64; 2]>, area: Option<[f64; 4]>) -> [f64; 3] {
        let dt = (t_ns as f64 - self.stamp_ns as f64) * 1e-9;
        let mut p = self.position;
        for (p, v) in p.iter_mut().zip(self.velocity) {
            *p += v * dt;
        }
        if let Some([lo, hi]) = altitude
            && self.moving()
        {
            p[2] = p[2].clamp(lo, hi);
        }
        if let Some([x0, y0, x1, y1]) = area {
            p[0] = p[0].clamp(x0, x1);
            p[1] = p[1].clamp(y0, y1);
        }
        p
    }
}

#[derive(Clone)]
struct Active {
    trajectory: Trajectory,
    start_ns: u64,
    goal: Goal,
    /// A braking plan flown because the goal could not be reached from the current state:
    /// replanned to the goal once it ends, and tried again every [`INTERIM_RETRY`] before
    /// (kept when the goal still cannot be planned).
    interim: bool,
    /// When the goal is next tried while this braking plan is flown `[ns]`.
    retry_ns: u64,
}

/// Within this of a moving goal's position `[m]` and velocity `[m/s]` the goal is followed by
/// plain setpoints instead of a plan.
const FOLLOW_DISTANCE: f64 = 0.6;

/// Deceleration of a braking plan `[m/s^2]` (within the 4.2 m/s² the default force band gives).
const BRAKE_ACCELERATION: f64 = 2.5;

/// How often the goal is tried again while a braking plan is flown `[ns]`. A touch sensed
/// while the drone still came down at 0.67 m/s, 0.24 m up, had no plan to the hover height
/// inside the altitude band; the plate stopped the drone 60 ms later, but the 1.3 s braking
/// plan was flown to its end, the drone sitting on the plate until the robot drove into its
/// side (m7 sim seed 53 at perfect information, 15.25 s: a rules violation).
pub const INTERIM_RETRY: u64 = 100_000_000;

/// A goal this far or farther whose plan failed is not given to the autopilot as a position
/// setpoint; the vehicle holds where it is instead `[m]`.
pub const FAR_FALLBACK: f64 = 3.0;

/// How often a failed plan to a far goal is tried again `[ns]`.
pub const RETRY_PERIOD: u64 = 500_000_000;

/// Whether `traj` leaves the box spanned by its start `from` and goal `to` `[m]`, widened by
/// 1 m and by the braking distance of the start velocity `v` `[m/s]` (at
/// `BRAKE_ACCELERATION`), on any axis (sampled every 50 ms).
fn wanders(traj: &Trajectory, from: [f64; 3], to: [f64; 3], v: [f64; 3]) -> bool {
    let speed2 = v.iter().map(|x| x * x).sum::<f64>();
    let margin = 1.0 + speed2 / (2.0 * BRAKE_ACCELERATION);
    let lo: Vec<f64> = (0..3).map(|i| from[i].min(to[i]) - margin).collect();
    let hi: Vec<f64> = (0..3).map(|i| from[i].max(to[i]) + margin).collect();
    let n = (traj.duration() / 0.05).ceil() as usize;
    (0..=n).any(|k| {
        let p = traj.sample(k as f64 * 0.05).position;
        (0..3).any(|i| p[i] < lo[i] || p[i] > hi[i])
    })
}

/// How far a plan may go below the lower (above the higher) of its start, as braked at
/// `BRAKE_ACCELERATION`, and its goal before a braking plan is flown first instead `[m]`.
pub const VERTICAL_MARGIN: f64 = 0.5;

/// The altitude band `[floor, ceiling]` world ENU z `[m]` a plan from `from` with velocity `v`
/// `[m/s]` to `to` `[m]` should stay in: the lower and higher of the goal and the start braked
/// to rest vertically at `BRAKE_ACCELERATION`, widened by [`VERTICAL_MARGIN`], within the
/// configured band `limits`. A minimum-time plan keeps its start velocity's shape as it is
/// time-scaled: from 3.35 m down at 2 m/s to a goal at 3.05 m 6 m away it sank to 1.4 m (the
/// drone stops within 0.8 m), and such a dip took the drone to 0.09 m beside a 1.7 m pole
/// (m7 sim seed 117 at perfect information, 368 s).
fn vertical_box(from: [f64; 3], v: [f64; 3], to: [f64; 3], limits: Option<[f64; 2]>) -> [f64; 2] {
    let brake = v[2] * v[2] / (2.0 * BRAKE_ACCELERATION);
    let stop = from[2] + v[2].signum() * brake;
    let lo = from[2].min(stop).min(to[2]) - VERTICAL_MARGIN;
    let hi = from[2].max(stop).max(to[2]) + VERTICAL_MARGIN;
    match limits {
        Some([l, h]) => [lo.max(l), hi.min(h)],
        None => [lo, hi],
    }
}

/// True when the trajectory's altitude stays within `[floor, ceiling]`, sampled every 20 ms.
fn within_altitude_coarse(tr: &Trajectory, [lo, hi]: [f64; 2]) -> bool {
    let n = (tr.duration() / 0.02).ceil() as usize;
    (0..=n).all(|k| {
        let z = tr.sample(k as f64 * 0.02).position[2];
        (lo..=hi).contains(&z)
    })
}

/// How far past the configured area (the field) a plan may go before a braking plan is flown
/// first instead `[m]` (the autopilot's geofence is 1 m outside the field).
pub const AREA_MARGIN: f64 = 0.5;

/// Whether `tr` stays inside `area` `[x_min, y_min, x_max, y_max]` `[m]`, widened to take in
/// the plan's start `from` `[m]`, plus [`AREA_MARGIN`] (sampled every 0.02 s). A minimum-time
/// plan made at 5 m/s toward a goal 2 m from the north edge ran 3 m past it into the geofence,
/// which landed the drone and ended the game (m7 sim seed 1 at the detector level, 317 s).
fn within_area(tr: &Trajectory, from: [f64; 3], area: [f64; 4]) -> bool {
    let lo = [
        area[0].min(from[0]) - AREA_MARGIN,
        area[1].min(from[1]) - AREA_MARGIN,
    ];
    let hi = [
        area[2].max(from[0]) + AREA_MARGIN,
        area[3].max(from[1]) + AREA_MARGIN,
    ];
    let n = (tr.duration() / 0.02).ceil() as usize;
    (0..=n).all(|k| {
        let q = tr.sample(k as f64 * 0.02).position;
        (0..2).all(|i| (lo[i]..=hi[i]).contains(&q[i]))
    })
}

/// Goals to setpoints.
pub struct Streamer {
    cfg: StreamConfig,
    model: Model,
    goal: Option<Goal>,
    plan: Option<Active>,
    /// A goal held by a plain position setpoint (already there, or planning failed).
    hold: Option<Goal>,
    /// Planning to a far goal failed: the position held instead (world ENU `[m]`) and when
    /// to try again `[ns]`.
    hold_here: Option<([f64; 3], u64)>,
    local: Option<VehicleLocalPosition>,
    last_setpoint_ns: Option<u64>,
    report: StreamReport,
}

fn f64s(a: [f32; 3]) -> [f64; 3] {
    a.map(f64::from)
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Yaw (ENU, about z) of a body FLU → world ENU quaternion `[x, y, z, w]` `[rad]`.
pub fn yaw_of(q: [f32; 4]) -> f64 {
    let [x, y, z, w] = q.map(f64::from);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

impl Streamer {
    /// A streamer for `model` with `cfg`.
    pub fn new(model: Model, cfg: StreamConfig) -> Streamer {
        Streamer {
            cfg,
            model,
            goal: None,
            plan: None,
            hold: None,
            hold_here: None,
            local: None,
            last_setpoint_ns: None,
            report: StreamReport::default(),
        }
    }

    /// The statistics so far.
    pub fn report(&self) -> &StreamReport {
        &self.report
    }

    /// The trajectory being flown and its start time `[ns]`.
    pub fn active(&self) -> Option<(&Trajectory, u64)> {
        self.plan.as_ref().map(|a| (&a.trajectory, a.start_ns))
    }

    /// A planner decision: a new goal, or stop.
    pub fn on_decision(&mut self, d: &Decision) {
        match d.action {
            action::GOTO | action::SEARCH | action::TOUCH | action::BLOCK | action::WAIT => {
                let p = f64s(d.goal_position);
                if p.iter().all(|x| x.is_finite()) {
                    let yaw = d.goal_yaw.is_finite().then_some(f64::from(d.goal_yaw));
                    let v = f64s(d.goal_velocity);
                    let velocity = if v.iter().all(|x| x.is_finite()) {
                        v
                    } else {
                        [0.0; 3]
                    };
                    self.goal = Some(Goal {
                        position: p,
                        velocity,
                        stamp_ns: d.header.stamp_ns,
                        yaw,
                    });
                } else {
                    tracing::warn!("traj: ignoring a decision whose goal is not finite");
                }
            }
            _ => {
                self.goal = None;
                self.plan = None;
                self.hold = None;
            }
        }
    }

    /// The autopilot's newest estimate; scores the tracking error against the reference.
    pub fn on_local(&mut self, l: &VehicleLocalPosition) {
        if !l.position.iter().chain(&l.velocity).all(|x| x.is_finite()) {
            return;
        }
        self.local = Some(*l);
        if let Some(a) = &self.plan {
            let t = l.header.stamp_ns.saturating_sub(a.start_ns) as f64 * 1e-9;
            if l.header.stamp_ns >= a.start_ns && t <= a.trajectory.duration() + 1.0 {
                let r = a.trajectory.sample(t).position;
                let e = dist(r, f64s(l.position));
                let rep = &mut self.report;
                rep.tracking_samples += 1;
                rep.sum_sq += e * e;
                rep.tracking_rms_m = (rep.sum_sq / rep.tracking_samples as f64).sqrt();
                rep.tracking_max_m = rep.tracking_max_m.max(e);
            }
        }
    }

    fn replan(&mut self, now: u64, g: Goal) -> Option<msgs::Trajectory> {
        let local = self.local?;
        let yaw = g.yaw;
        let p = f64s(local.position);
        let v = f64s(local.velocity);
        let current_yaw = yaw_of(local.orientation);
        let (mut a, mut j, mut yaw0) = ([0.0; 3], [0.0; 3], current_yaw);
        if let Some(act) = &self.plan {
            let s = act
                .trajectory
                .sample(now.saturating_sub(act.start_ns) as f64 * 1e-9);
            (a, j, yaw0) = (s.acceleration, s.jerk, s.yaw);
        }
        let mut goal_yaw = yaw.unwrap_or(yaw0);
        let problem =
            |goal: [f64; 3], end_velocity: [f64; 3], goal_yaw: f64, a: [f64; 3], j: [f64; 3]| {
                Problem {
                    waypoints: vec![
                        Waypoint {
                            position: p,
                            yaw: Some(yaw0),
                        },
                        Waypoint {
                            position: goal,
                            yaw: Some(goal_yaw),
                        },
                    ],
                    start: Boundary {
                        velocity: Some(v),
                        acceleration: Some(a),
                        jerk: Some(j),
                        yaw_rate: Some(0.0),
                        yaw_acceleration: Some(0.0),
                    },
                    end: Boundary {
                        velocity: Some(end_velocity),
                        ..Boundary::rest()
                    },
                    constraints: Constraints::default(),
                }
            };
        let opts = MinTimeOptions {
            force_limits: Some(self.cfg.force_limits),
            max_horizontal_accel: self.cfg.max_horizontal_accel,
            ..MinTimeOptions::default()
        };
        // The closed form first; the QP with the altitude limits only where its curve leaves
        // them (checked at 1 ms). The band is widened to take in the start: an estimate a
        // little under the floor on the pad (z = −0.02 m in a rendered game flown on the VIO)
        // made every plan from there infeasible.
        let altitude = self
            .cfg
            .altitude
            .map(|[lo, hi]| [lo.min(p[2]), hi.max(p[2])]);
        let solve = |problem: Problem| {
            let mut result = plan_min_time(&problem, &self.model, &opts);
            if let (Ok(r), Some(limits)) = (&result, altitude)
                && !within_altitude(&r.trajectory, limits)
            {
                let mut p = problem.clone();
                p.constraints.altitude = Some(limits);
                result = plan_min_time(&p, &self.model, &opts);
            }
            result
        };
        let mut goal = g.at(now, self.cfg.altitude, self.cfg.area);
        // The acceleration and jerk carried over from the plan being flown keep the setpoints
        // smooth, but a long minimum-time plan that must start with them can bulge far out:
        // a 7 s plan to the field's centre that began accelerating east at 3 m/s² flew 10 m
        // east first, 4.6 m/s over the field's edge into the geofence (m7 sim seed 1, 22 s,
        // with vision in the loop). Such a plan is made again from zero acceleration and jerk.
        let mut result = solve(problem(goal, g.velocity, goal_yaw, a, j));
        if let Ok(r) = &result
            && wanders(&r.trajectory, p, goal, v)
            && let Ok(r0) = solve(problem(goal, g.velocity, goal_yaw, [0.0; 3], [0.0; 3]))
            && !wanders(&r0.trajectory, p, goal, v)
        {
            tracing::debug!(
                "traj: the plan wandered out of its box; replanned from rest acceleration"
            );
            self.report.detours_avoided += 1;
            (a, j) = ([0.0; 3], [0.0; 3]);
            result = Ok(r0);
        }
        // A plan that cannot be made from the state as it is: a start whose carried jerk
        // leaves the force band within moments cannot be planned at any timing (the start's
        // derivatives do not scale with it), and a yaw turn of half a circle stretches a short
        // hop's timing until the curve from a fast descent dives through the floor. Made again
        // keeping the current yaw (with the carried acceleration and jerk, then from rest), and
        // then from rest with the goal's yaw.
        if let Err(e) = &result
            && !matches!(e, crate::PlanError::DuplicateWaypoint { .. })
        {
            let zero = [0.0; 3];
            for (y, a0, j0) in [(yaw0, a, j), (yaw0, zero, zero), (goal_yaw, zero, zero)] {
                if let Ok(r) = solve(problem(goal, g.velocity, y, a0, j0)) {
                    tracing::debug!("traj: {e}; replanned keeping the yaw or from rest");
                    self.report.retried_plans += 1;
                    (a, j, goal_yaw) = (a0, j0, y);
                    result = Ok(r);
                    break;
                }
            }
        }
        if g.moving() && dist(goal, p) < FOLLOW_DISTANCE && dist(g.velocity, v) < FOLLOW_DISTANCE {
            // Already on the moving goal: follow it with position and velocity setpoints (the
            // autopilot's controller tracks them); a plan would only chase its own end point.
            self.plan = None;
            self.hold = Some(g);
            return None;
        }
        if g.moving() {
            // Meet the goal where it will be when the plan ends: a few fixed-point steps on the
            // duration, averaged (one step aimed where the goal would be after the first plan's
            // duration, raced there in a shorter one and overshot).
            let mut duration = result.as_ref().map_or(0.0, |r| r.total_time);
            for _ in 0..3 {
                let Ok(r) = &result else { break };
                let d = 0.5 * (duration + r.total_time);
                goal = g.at(now + (d * 1e9) as u64, self.cfg.altitude, self.cfg.area);
                duration = d;
                result = solve(problem(goal, g.velocity, goal_yaw, a, j));
                if let Ok(r2) = &result
                    && (r2.total_time - d).abs() < 0.05
                {
                    break;
                }
            }
        }
        // A plan that sinks under (or rises over) its vertical box is flown only if no braking
        // plan can be made instead: braking first and planning from a state moving less
        // vertically keeps the drone near its height (the goal is tried again every
        // `INTERIM_RETRY` while braking).
        let band = vertical_box(p, v, goal, self.cfg.altitude);
        let mut dipping = None;
        let mut leaving = false;
        if let Ok(r) = &result
            && !within_altitude_coarse(&r.trajectory, band)
        {
            tracing::debug!("traj: the plan left its vertical box {band:?}; braking first");
            let e = crate::PlanError::Infeasible(format!(
                "the plan leaves its vertical box [{:.2}, {:.2}] m",
                band[0], band[1]
            ));
            dipping = std::mem::replace(&mut result, Err(e)).ok();
        } else if let (Ok(r), Some(area)) = (&result, self.cfg.area)
            && !within_area(&r.trajectory, p, area)
        {
            tracing::debug!("traj: the plan left the area {area:?}; braking first");
            let e = crate::PlanError::Infeasible(format!(
                "the plan leaves the area {area:?} by more than {AREA_MARGIN} m"
            ));
            dipping = std::mem::replace(&mut result, Err(e)).ok();
            leaving = true;
        }
        let mut interim = false;
        if let Err(e) = &result
            && !matches!(e, crate::PlanError::DuplicateWaypoint { .. })
        {
            // The goal cannot be reached from this state (a fast vehicle and a near goal):
            // brake to rest first, then replan to it. Without this the fallback position
            // setpoint let the autopilot overshoot by metres.
            let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            let k = speed / (2.0 * BRAKE_ACCELERATION);
            let mut stop = [p[0] + v[0] * k, p[1] + v[1] * k, p[2] + v[2] * k];
            if let Some([lo, hi]) = self.cfg.altitude {
                stop[2] = stop[2].clamp(lo, hi);
            }
            if dist(stop, p) > 1e-3 {
                for (a0, j0) in [(a, j), ([0.0; 3], [0.0; 3])] {
                    if let Ok(r) = solve(problem(stop, [0.0; 3], goal_yaw, a0, j0)) {
                        tracing::debug!("traj: {e}; braking to rest first");
                        result = Ok(r);
                        interim = true;
                        break;
                    }
                }
            }
        }
        match (&result, dipping) {
            (Ok(_), Some(_)) if leaving => self.report.area_boxed += 1,
            (Ok(_), Some(_)) => self.report.vertical_boxed += 1,
            (Err(_), Some(d)) => result = Ok(d),
            _ => {}
        }
        match result {
            Ok(r) => {
                self.report.plans += 1;
                self.report.planned_seconds += r.total_time;
                let msg =
                    trajectory_message(&r.trajectory, now, r.peak_motor_force, r.min_motor_force);
                self.plan = Some(Active {
                    trajectory: r.trajectory,
                    start_ns: now,
                    goal: g,
                    interim,
                    retry_ns: now + INTERIM_RETRY,
                });
                self.hold = None;
                self.hold_here = None;
                Some(msg)
            }
            Err(crate::PlanError::DuplicateWaypoint { .. }) => {
                // Already there: hold.
                self.plan = None;
                self.hold = Some(g);
                self.hold_here = None;
                None
            }
            Err(e) => {
                tracing::warn!(
                    "traj: planning to {goal:?} failed ({e}); holding a position setpoint at the goal \
                     (start: position {p:?}, velocity {v:?}, acceleration {a:?}, jerk {j:?}, yaw {yaw0}; goal yaw {yaw:?})"
                );
                self.report.plan_failures += 1;
                self.report.last_error = Some(e.to_string());
                self.plan = None;
                self.hold = Some(g);
                self.hold_here = (dist(goal, p) >= FAR_FALLBACK).then_some((p, now + RETRY_PERIOD));
                None
            }
        }
    }

    /// When [`Streamer::tick`] next has a setpoint to give without new input `[ns]`: a period
    /// after the last one while there is a plan or a hold; `None` otherwise.
    pub fn next_setpoint_ns(&self) -> Option<u64> {
        if self.goal.is_none() || (self.plan.is_none() && self.hold.is_none()) {
            return None;
        }
        let period = (1e9 / self.cfg.setpoint_rate) as u64;
        Some(self.last_setpoint_ns.map_or(0, |t| t + period))
    }

    /// Advances to `now` `[ns]`: the trajectory when one was planned, and the setpoint when
    /// one is due.
    pub fn tick(&mut self, now: u64) -> (Option<Setpoint>, Option<msgs::Trajectory>) {
        let Some(goal) = self.goal else {
            return (None, None);
        };
        let mut planned = None;
        let rd = self.cfg.replan_distance;
        // Stale when the goal now is away from where the flown goal is now, or moves
        // differently (a velocity change that shifts it by `rd` within a second).
        let (alt, area) = (self.cfg.altitude, self.cfg.area);
        let differs = |g: &Goal| {
            dist(g.at(now, alt, area), goal.at(now, alt, area)) > rd
                || dist(g.velocity, goal.velocity) > rd
                || g.yaw != goal.yaw && (g.moving() || goal.moving())
        };
        let stale = match (&self.plan, &self.hold) {
            (Some(a), _) => {
                differs(&a.goal)
                    || a.interim
                        && (now >= a.start_ns + (a.trajectory.duration() * 1e9) as u64
                            || now >= a.retry_ns)
            }
            (None, Some(h)) => differs(h) || self.hold_here.is_some_and(|(_, t)| now >= t),
            (None, None) => true,
        };
        if stale {
            // Only trying the goal again during a braking plan: a new braking plan would start
            // from a state still moving and stop farther along (a descent braked again every
            // 0.1 s sank 1.4 m under its goal, beside a pole: seed 117), so the one being
            // flown is kept unless the goal itself can now be planned.
            let retry = match &self.plan {
                Some(a) => {
                    a.interim
                        && !differs(&a.goal)
                        && now < a.start_ns + (a.trajectory.duration() * 1e9) as u64
                }
                None => false,
            };
            let saved = retry.then(|| {
                (
                    self.plan.clone(),
                    self.hold,
                    self.hold_here,
                    self.report.clone(),
                )
            });
            planned = self.replan(now, goal);
            let direct = planned.is_some() && self.plan.as_ref().is_some_and(|a| !a.interim);
            if let Some((plan, hold, hold_here, report)) = saved
                && !direct
            {
                self.plan = plan.map(|a| Active {
                    retry_ns: now + INTERIM_RETRY,
                    ..a
                });
                (self.hold, self.hold_here, self.report) = (hold, hold_here, report);
                planned = None;
            }
            if planned.is_some()
                && let Some(a) = &self.plan
                && a.interim
            {
                self.report.braking_plans += 1;
            }
        }
        let period = (1e9 / self.cfg.setpoint_rate) as u64;
        let due = self.last_setpoint_ns.is_none_or(|t| now >= t + period);
        if !due || (self.plan.is_none() && self.hold.is_none()) {
            return (None, planned);
        }
        self.last_setpoint_ns = Some(now);
        let mut sp = Setpoint::unset(now);
        match &self.plan {
            Some(a) => {
                let t = now.saturating_sub(a.start_ns) as f64 * 1e-9;
                let s = a.trajectory.sample(t);
                let f = |v: [f64; 3]| v.map(|x| x as f32);
                sp.position = f(s.position);
                if t <= a.trajectory.duration() {
                    sp.velocity = f(s.velocity);
                    sp.acceleration = f(s.acceleration);
                    sp.jerk = f(s.jerk);
                    sp.yaw_rate = s.yaw_rate as f32;
                } else {
                    // After the plan: on the goal, moving with it.
                    let end = a.start_ns + (a.trajectory.duration() * 1e9) as u64;
                    let mut p = s.position;
                    for (p, v) in p.iter_mut().zip(a.goal.velocity) {
                        *p += v * now.saturating_sub(end) as f64 * 1e-9;
                    }
                    if let Some([lo, hi]) = self.cfg.altitude {
                        p[2] = p[2].clamp(lo, hi);
                    }
                    sp.position = f(p);
                    sp.velocity = f(a.goal.velocity);
                    sp.acceleration = [0.0; 3];
                    sp.jerk = [0.0; 3];
                    sp.yaw_rate = 0.0;
                }
                sp.yaw = s.yaw as f32;
            }
            None => {
                // Hold: position (moving with the goal) with its velocity as feed-forward
                // (PX4 position control).
                let h = self.hold.unwrap_or(goal);
                sp.position = h
                    .at(now, self.cfg.altitude, self.cfg.area)
                    .map(|x| x as f32);
                sp.velocity = h.velocity.map(|x| x as f32);
                sp.yaw = h.yaw.map_or(f32::NAN, |y| y as f32);
                if let Some((here, _)) = self.hold_here {
                    // A far goal that could not be planned: stay here until a plan is made.
                    sp.position = here.map(|x| x as f32);
                    sp.velocity = [0.0; 3];
                }
            }
        }
        (Some(sp), planned)
    }
}

/// True when the trajectory's altitude stays within `[floor, ceiling]` at every millisecond.
fn within_altitude(tr: &Trajectory, [lo, hi]: [f64; 2]) -> bool {
    let n = (tr.duration() / 1e-3).ceil() as usize;
    (0..=n).all(|k| {
        let z = tr.sample(k as f64 * 1e-3).position[2];
        (lo..=hi).contains(&z)
    })
}

/// A trajectory as the `trajectory` topic's message (at most [`MAX_TRAJ_SEGMENTS`] segments;
/// longer ones are cut there and say so by their `segment_count`).
pub fn trajectory_message(tr: &Trajectory, start_ns: u64, peak: f64, min: f64) -> msgs::Trajectory {
    let mut m = msgs::Trajectory {
        header: Header {
            stamp_ns: start_ns,
            ..Default::default()
        },
        start_ns,
        segment_count: tr.segments().min(MAX_TRAJ_SEGMENTS) as u32,
        duration: tr.duration() as f32,
        max_motor_force: peak as f32,
        min_motor_force: min as f32,
        ..Default::default()
    };
    for i in 0..(m.segment_count as usize) {
        m.segment_durations[i] = tr.durations[i] as f32;
        for ax in 0..4 {
            for k in 0..TRAJ_COEFFS {
                m.coefficients[i][ax][k] = tr.coeffs[i][ax][k] as f32;
            }
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flat::Vehicle;

    /// The stage's settings over the 20 m field, 0-6 m up.
    fn config(force_limits: [f64; 2], max_horizontal_accel: Option<f64>) -> StreamConfig {
        StreamConfig {
            setpoint_rate: 50.0,
            replan_distance: 0.05,
            force_limits,
            max_horizontal_accel,
            altitude: Some([0.0, 6.0]),
            area: Some([0.0, 0.0, 20.0, 20.0]),
        }
    }

    fn streamer(limits: [f64; 2]) -> Streamer {
        Streamer::new(Model::new(&Vehicle::m7()).unwrap(), config(limits, None))
    }

    fn local(p: [f32; 3], t: u64) -> VehicleLocalPosition {
        VehicleLocalPosition {
            header: Header {
                stamp_ns: t,
                ..Default::default()
            },
            position: p,
            orientation: [0.0, 0.0, 0.0, 1.0],
            ..Default::default()
        }
    }

    fn goto(p: [f32; 3]) -> Decision {
        Decision {
            action: action::GOTO,
            goal_position: p,
            goal_yaw: f32::NAN,
            ..Default::default()
        }
    }

    #[test]
    fn a_plan_that_would_sink_far_under_its_start_and_goal_brakes_first() {
        // Down at 2 m/s and west at 3 m/s, 3.35 m up, to a goal 6 m east at 3.05 m: the
        // minimum-time curve keeps the start velocity's shape as its timing stretches and sinks
        // under 1 m (seed 117 at perfect information sank to 1.43 m beside a 1.7 m pole).
        let cfg = config([2.0, 14.0], Some(4.0));
        let (start, v, goal) = ([8.0, 10.0, 3.35], [-3.0, 0.0, -2.0], [14.0, 10.0, 3.05]);
        let model = Model::new(&Vehicle::m7()).unwrap();
        // The reference: the plan to the goal as the minimum-time planner makes it.
        let mut problem = Problem::rest_to_rest(&[start, goal]);
        problem.start.velocity = Some(v);
        let opts = MinTimeOptions {
            force_limits: Some(cfg.force_limits),
            max_horizontal_accel: cfg.max_horizontal_accel,
            ..MinTimeOptions::default()
        };
        let direct = plan_min_time(&problem, &model, &opts).unwrap();
        let lowest = |tr: &Trajectory| {
            (0..=(tr.duration() / 0.01) as usize)
                .map(|k| tr.sample(k as f64 * 0.01).position[2])
                .fold(f64::MAX, f64::min)
        };
        assert!(
            lowest(&direct.trajectory) < 1.0,
            "{}",
            lowest(&direct.trajectory)
        );
        // Flown through the streamer, its setpoints followed exactly.
        let mut s = Streamer::new(model, cfg);
        let t0 = 1_000_000_000u64;
        let mut l = local(start.map(|x| x as f32), t0);
        l.velocity = v.map(|x| x as f32);
        s.on_local(&l);
        s.on_decision(&goto(goal.map(|x| x as f32)));
        let (mut t, mut low, mut arrived) = (t0, f32::MAX, None);
        while t < t0 + 8_000_000_000 {
            let (sp, _) = s.tick(t);
            let sp = sp.expect("a setpoint every tick");
            low = low.min(sp.position[2]);
            let off = (0..3)
                .map(|i| (sp.position[i] - goal[i] as f32).powi(2))
                .sum::<f32>();
            if arrived.is_none() && off.sqrt() < 0.05 {
                arrived = Some((t - t0) as f64 * 1e-9);
            }
            t += 20_000_000;
            let mut l = local(sp.position, t);
            l.velocity = sp.velocity;
            s.on_local(&l);
        }
        let r = s.report();
        assert_eq!((r.vertical_boxed, r.braking_plans), (1, 1), "{r:?}");
        assert!(low > 1.4, "sank to {low} m");
        // No slower than the direct plan (5.2 s flown this way).
        let arrived = arrived.expect("at the goal");
        assert!(
            arrived < direct.total_time + 0.1,
            "{arrived} s against {}",
            direct.total_time
        );
    }

    #[test]
    fn a_plan_that_would_run_past_the_field_edge_brakes_first() {
        // m7 sim seed 1 at the detector level, 316.71 s: north at 5.0 m/s at the cruise height,
        // still accelerating (a plan to a wait point that started with the acceleration
        // carried over), when a block's landing point 1.1 m from the north edge, low, became
        // the goal. The plan from that state ran 2 m past the edge and the autopilot's
        // geofence (1 m out) landed the drone, ending the game.
        let cfg = config([2.0, 14.0], Some(4.0));
        let model = Model::new(&Vehicle::m7()).unwrap();
        let (p, v) = ([14.136, 15.435, 3.081], [1.172, 5.006, 0.004]);
        let (a, j) = ([0.492, 0.912, 0.020], [-1.253, -3.332, 0.015]);
        let goal = [14.96, 18.94, 0.95];
        let opts = MinTimeOptions {
            force_limits: Some(cfg.force_limits),
            max_horizontal_accel: cfg.max_horizontal_accel,
            ..MinTimeOptions::default()
        };
        let from = |to: [f64; 3]| {
            let mut problem = Problem::rest_to_rest(&[p, to]);
            problem.start.velocity = Some(v);
            problem.start.acceleration = Some(a);
            problem.start.jerk = Some(j);
            plan_min_time(&problem, &model, &opts).unwrap()
        };
        let north = |tr: &Trajectory| {
            (0..=(tr.duration() / 0.01) as usize)
                .map(|k| tr.sample(k as f64 * 0.01).position[1])
                .fold(f64::MIN, f64::max)
        };
        // The reference: the plan to the goal from that state runs past the geofence.
        let direct = from(goal).trajectory;
        assert!(north(&direct) > 21.0, "{}", north(&direct));
        // The streamer flying a plan that is in that state now (to the earlier, high goal).
        let mut s = Streamer::new(model.clone(), cfg);
        let t0 = 1_000_000_000u64;
        let mut l = local(p.map(|x| x as f32), t0);
        l.velocity = v.map(|x| x as f32);
        s.on_local(&l);
        let high = [14.89, 18.72, 3.05];
        s.on_decision(&goto(high.map(|x| x as f32)));
        s.tick(t0);
        let active = s.plan.as_mut().expect("a plan to the high goal");
        active.trajectory = from(high).trajectory;
        active.start_ns = t0;
        s.on_decision(&goto(goal.map(|x| x as f32)));
        let (mut t, mut far, mut last) = (t0 + 20_000_000, f32::MIN, None);
        while t < t0 + 12_000_000_000 {
            let (sp, _) = s.tick(t);
            let sp = sp.expect("a setpoint every tick");
            far = far.max(sp.position[1]);
            last = Some(sp.position);
            t += 20_000_000;
            let mut l = local(sp.position, t);
            l.velocity = sp.velocity;
            s.on_local(&l);
        }
        let r = s.report();
        assert!(r.area_boxed >= 1 && r.braking_plans >= 1, "{r:?}");
        // Braked at 2.5 m/s² from 5.1 m/s: 0.6 m short of the direct plan's overshoot (the
        // setpoints, not the vehicle, which lags them: in the game it stayed inside the
        // geofence and played on). A harder braking plan (3.5 m/s² to a nearer stop) ran
        // farther, 22.0 m: the planner cannot stop at the nearer point from the carried jerk.
        assert!(
            f64::from(far) < north(&direct) - 0.5,
            "{far} m north (the direct plan {} m)",
            north(&direct)
        );
        let last = last.unwrap();
        let off = (0..3)
            .map(|i| (last[i] - goal[i] as f32).powi(2))
            .sum::<f32>()
            .sqrt();
        assert!(off < 0.05, "ended {off} m from the goal: {last:?}");
    }

    #[test]
    fn a_braking_plan_gives_way_to_the_goal_as_soon_as_the_goal_can_be_planned() {
        // m7 sim seed 53 at perfect information, 13.92 s: a touch sensed with the drone still
        // descending at 0.67 m/s 0.24 m up, the climb's goal at the hover height. No plan
        // reaches it inside the altitude band from there, so a braking plan is flown; 60 ms
        // later the plate has stopped the drone (0.22 m, 0.03 m/s down).
        let mut s = Streamer::new(
            Model::new(&Vehicle::m7()).unwrap(),
            config([2.0, 14.0], Some(4.0)),
        );
        let t0 = 13_920_000_000u64;
        let mut l = local([11.372, 15.522, 0.244], t0);
        l.velocity = [0.144, 0.486, -0.667];
        s.on_local(&l);
        s.on_decision(&Decision {
            action: action::TOUCH,
            goal_position: [11.478, 15.366, 0.95],
            goal_velocity: [f32::NAN; 3],
            ..goto([0.0; 3])
        });
        let (_, first) = s.tick(t0);
        let first = first.expect("a plan");
        assert_eq!(s.report().braking_plans, 1, "{:?}", s.report());
        assert!(first.duration > 1.0, "{}", first.duration);
        // Still coming down at the first retry: the goal cannot be planned yet, and the
        // braking plan being flown is kept (a new one from here would stop lower).
        let t1 = t0 + INTERIM_RETRY;
        let mut l = local([11.386, 15.570, 0.12], t1);
        l.velocity = [0.14, 0.48, -0.8];
        s.on_local(&l);
        let (_, again) = s.tick(t1);
        assert!(again.is_none(), "{again:?}");
        assert_eq!(s.report().braking_plans, 1, "{:?}", s.report());
        assert_eq!(s.report().plans, 1, "{:?}", s.report());
        // The plate has stopped it.
        let mut t = t1;
        let mut climbing = None;
        while t < t0 + 600 * 1_000_000 {
            t += 20_000_000;
            let mut l = local([11.378, 15.548, 0.22], t);
            l.velocity = [0.0, 0.0, -0.03];
            s.on_local(&l);
            let (_, plan) = s.tick(t);
            if plan.is_some() && s.report().braking_plans == 1 {
                climbing = Some(t);
                break;
            }
        }
        let at = climbing.expect("the goal planned once the drone had stopped");
        assert!(
            at <= t1 + INTERIM_RETRY + 20_000_000,
            "{} ms",
            (at - t0) / 1_000_000
        );
        // The new plan climbs: half a second on it is well above the plate (the braking plan
        // was at 0.03 m then, under it).
        let (sp, _) = s.tick(at + 500_000_000);
        let sp = sp.expect("a setpoint");
        assert!(sp.position[2] > 0.35, "{:?}", sp.position);
    }

    #[test]
    fn a_plan_that_must_start_with_the_old_acceleration_can_bulge_and_one_from_rest_does_not() {
        // The state of m7 sim seed 1 at 19.4 s (vision in the loop): 3.1 m/s² east from the
        // plan being flown when the goal switched to the field's centre, south-west of it.
        let model = Model::new(&Vehicle::m7()).unwrap();
        let (p, v, goal) = (
            [10.6, 12.75, 3.07],
            [1.25, 1.46, 0.02],
            [10.16, 10.14, 3.05],
        );
        let plan = |a: [f64; 3], j: [f64; 3]| {
            let problem = Problem {
                waypoints: vec![
                    Waypoint {
                        position: p,
                        yaw: Some(0.6),
                    },
                    Waypoint {
                        position: goal,
                        yaw: Some(0.6),
                    },
                ],
                start: Boundary {
                    velocity: Some(v),
                    acceleration: Some(a),
                    jerk: Some(j),
                    yaw_rate: Some(0.0),
                    yaw_acceleration: Some(0.0),
                },
                end: Boundary::rest(),
                constraints: Constraints::default(),
            };
            let opts = MinTimeOptions {
                force_limits: Some([2.0, 12.0]),
                ..MinTimeOptions::default()
            };
            plan_min_time(&problem, &model, &opts).unwrap().trajectory
        };
        let carried = plan([3.17, -0.58, -0.02], [0.65, -0.66, -0.01]);
        let reach = |t: &Trajectory| {
            (0..=(t.duration() / 0.05) as usize)
                .map(|k| t.sample(k as f64 * 0.05).position[0])
                .fold(f64::MIN, f64::max)
        };
        let rest = plan([0.0; 3], [0.0; 3]);
        eprintln!(
            "carried: {:.2} s, east to x = {:.2}; from rest: {:.2} s, x = {:.2}",
            carried.duration(),
            reach(&carried),
            rest.duration(),
            reach(&rest)
        );
        assert!(wanders(&carried, p, goal, v), "east to {}", reach(&carried));
        assert!(!wanders(&rest, p, goal, v), "east to {}", reach(&rest));
    }

    #[test]
    fn a_start_a_little_under_the_floor_still_plans() {
        // The pad's estimate 2 cm under the floor (a rendered game flown on the VIO): the
        // plan starts there, inside a band widened to take it in, and stays above it.
        let mut s = streamer([2.0, 14.0]);
        s.on_local(&local([0.5, 0.5, -0.02], 0));
        s.on_decision(&goto([0.5, 0.5, 0.8]));
        let (_, plan) = s.tick(0);
        assert!(plan.is_some(), "{:?}", s.report());
        assert_eq!(s.report().plan_failures, 0, "{:?}", s.report());
        let (tr, _) = s.active().unwrap();
        let lowest = (0..=(tr.duration() / 0.01) as usize)
            .map(|k| tr.sample(k as f64 * 0.01).position[2])
            .fold(f64::INFINITY, f64::min);
        assert!(lowest >= -0.02 - 1e-6, "{lowest}");
    }

    #[test]
    fn a_moving_goal_is_met_at_its_velocity_and_then_followed() {
        // A target 3 m east driving north at 0.33 m/s: the plan ends on it, moving with it.
        let mut s = streamer([2.0, 12.0]);
        s.on_local(&local([10.0, 10.0, 1.0], 0));
        let v = [0.0f32, 0.33, 0.0];
        s.on_decision(&Decision {
            action: action::TOUCH,
            goal_position: [13.0, 10.0, 1.0],
            goal_velocity: v,
            goal_yaw: f32::NAN,
            ..Default::default()
        });
        let (_, plan) = s.tick(0);
        let plan = plan.expect("a plan");
        let end_ns = (f64::from(plan.duration) * 1e9) as u64;
        // Where the goal is at the plan's end, and the plan's own end.
        let (tr, _) = s.active().unwrap();
        let end = tr.sample(tr.duration());
        let goal_then = [13.0, 10.0 + 0.33 * tr.duration(), 1.0];
        assert!(
            dist(end.position, goal_then) < 0.05,
            "{:?} vs {goal_then:?}",
            end.position
        );
        assert!(
            dist(end.velocity, [0.0, 0.33, 0.0]) < 1e-6,
            "{:?}",
            end.velocity
        );
        // After the plan: on the goal, its velocity as feed-forward.
        let t = end_ns + 2_000_000_000;
        let (sp, _) = s.tick(t);
        let sp = sp.unwrap();
        let want = 10.0 + 0.33 * t as f64 * 1e-9;
        assert!(
            (f64::from(sp.position[1]) - want).abs() < 0.05,
            "{sp:?} vs y {want}"
        );
        assert_eq!(sp.velocity, v);
    }

    #[test]
    fn a_goal_becomes_a_plan_streamed_at_50_hz_and_held_at_its_end() {
        let mut s = streamer([2.0, 12.0]);
        assert_eq!(s.tick(0), (None, None), "no goal, no stream");
        s.on_local(&local([10.0, 10.0, 2.0], 0));
        s.on_decision(&goto([13.0, 10.0, 2.0]));
        let (sp, plan) = s.tick(1_000_000);
        let plan = plan.expect("planned");
        let sp = sp.expect("streams");
        assert_eq!(plan.segment_count, 1);
        assert!(plan.max_motor_force <= 12.0 && plan.min_motor_force >= 2.0);
        assert!(
            (sp.position[0] - 10.0).abs() < 1e-4,
            "starts where the vehicle is"
        );
        let dur = (plan.duration as f64 * 1e9) as u64;
        let mut n = 0;
        for k in 1..=100u64 {
            let (sp, plan) = s.tick(1_000_000 + k * 5_000_000);
            assert!(plan.is_none(), "no replan while the goal stands");
            n += usize::from(sp.is_some());
        }
        assert_eq!(n, 25, "50 Hz over 0.5 s");
        let (sp, _) = s.tick(1_000_000 + dur + 100_000_000);
        let sp = sp.unwrap();
        assert!((sp.position[0] - 13.0).abs() < 1e-4 && sp.velocity == [0.0; 3]);
        // Tracking error against an estimate that lags by 0.1 m.
        let t = 1_000_000 + dur / 2;
        let r = s
            .active()
            .unwrap()
            .0
            .sample((t - 1_000_000) as f64 * 1e-9)
            .position;
        s.on_local(&local([r[0] as f32 - 0.1, r[1] as f32, r[2] as f32], t));
        assert!((s.report().tracking_max_m - 0.1).abs() < 1e-4);
        // The goal moves: a replan from the current state.
        s.on_decision(&goto([13.0, 12.0, 2.0]));
        let (_, plan) = s.tick(1_000_000 + dur + 200_000_000);
        assert!(plan.is_some());
        assert_eq!(s.report().plans, 2);
        // LAND stops the stream.
        s.on_decision(&Decision {
            action: action::LAND,
            ..Default::default()
        });
        assert_eq!(s.tick(1_000_000 + dur + 300_000_000), (None, None));
    }

    #[test]
    fn a_plan_that_cannot_be_made_from_the_state_is_made_again_keeping_the_yaw() {
        // m7 sim seed 34 at perfect information, 441.7 s: braking a 1.28 m/s descent (the plan
        // being flown had 1.2 m/s² and 9.6 m/s³ up), the drone was given a goal 2.3 m away
        // facing it, 3.05 rad round. No plan with that turn kept the force band ("even 10^4
        // times slower the motors leave their limits"), and from rest acceleration it dove
        // through the floor; the stream flew a position setpoint at the goal, and the
        // autopilot dived there at 3 m/s, to 0.28 m over the floor.
        let (p, v) = (
            [14.165740, 17.661724, 1.320487],
            [-0.132953, -0.443327, -1.277487],
        );
        let (a, j) = (
            [-0.125153, 0.742946, 1.159036],
            [0.989367, 2.643317, 9.640501],
        );
        // The yaw then (unwrapped) and the goal's: facing it, 3.05 rad round.
        const YAW: f64 = -4.255380;
        let goal_yaw = -1.207185_f32;
        let model = Model::new(&Vehicle::m7()).unwrap();
        let problem = |goal: [f64; 3], a: [f64; 3], j: [f64; 3]| Problem {
            waypoints: vec![
                Waypoint {
                    position: p,
                    yaw: Some(YAW),
                },
                Waypoint {
                    position: goal,
                    yaw: Some(YAW),
                },
            ],
            start: Boundary {
                velocity: Some(v),
                acceleration: Some(a),
                jerk: Some(j),
                yaw_rate: Some(0.0),
                yaw_acceleration: Some(0.0),
            },
            end: Boundary::rest(),
            constraints: Constraints::default(),
        };
        let band = |f: [f64; 2]| MinTimeOptions {
            force_limits: Some(f),
            max_horizontal_accel: Some(4.0),
            ..MinTimeOptions::default()
        };
        let goal = [15.125732, 15.517890, 0.95];
        // The plan being flown, as the stream had it (within the motors' own band).
        let flown = plan_min_time(
            &problem([14.117, 17.600, 0.95], a, j),
            &model,
            &band([0.5, 25.0]),
        )
        .unwrap()
        .trajectory;
        let mut s = streamer([2.0, 14.0]);
        s.cfg.max_horizontal_accel = Some(4.0);
        let t = 1_000_000_000;
        let f = |x: [f64; 3]| x.map(|c| c as f32);
        let mut l = local(f(p), t);
        l.velocity = f(v);
        s.on_local(&l);
        s.plan = Some(Active {
            trajectory: flown,
            start_ns: t,
            goal: Goal {
                position: [14.117, 17.600, 0.95],
                velocity: [0.0; 3],
                stamp_ns: t,
                yaw: None,
            },
            interim: false,
            retry_ns: 0,
        });
        s.on_decision(&Decision {
            goal_yaw,
            ..goto(f(goal))
        });
        let (sp, plan) = s.tick(t);
        assert_eq!(s.report().plan_failures, 0, "{:?}", s.report());
        assert!(plan.is_some(), "{:?}", s.report());
        assert_eq!(s.report().retried_plans, 1, "{:?}", s.report());
        // Setpoints from the vehicle's state, not a jump to the goal.
        let sp = sp.unwrap();
        assert!(dist(f64s(sp.position), p) < 0.01, "{sp:?}");
        let (tr, _) = s.active().unwrap();
        let end = tr.sample(tr.duration());
        assert!((end.yaw - YAW).abs() < 1e-6, "the yaw kept: {}", end.yaw);
        let lowest = (0..=(tr.duration() / 0.01) as usize)
            .map(|k| tr.sample(k as f64 * 0.01).position[2])
            .fold(f64::INFINITY, f64::min);
        assert!(lowest > 0.3, "the plan dives to {lowest:.2} m");
    }

    #[test]
    fn a_failed_plan_falls_back_to_a_position_setpoint_at_the_goal() {
        // A force band outside the motors' own cannot be planned in.
        let mut s = streamer([0.1, 30.0]);
        s.on_local(&local([10.0, 10.0, 2.0], 0));
        s.on_decision(&goto([12.0, 10.0, 2.0]));
        let (sp, plan) = s.tick(0);
        assert!(plan.is_none());
        let sp = sp.unwrap();
        assert_eq!(sp.position, [12.0, 10.0, 2.0]);
        assert_eq!(
            sp.velocity, [0.0; 3],
            "no feed-forward: the autopilot flies there"
        );
        assert!(sp.acceleration[0].is_nan());
        assert_eq!(s.report().plan_failures, 1);
        assert!(
            s.report()
                .last_error
                .as_deref()
                .unwrap()
                .contains("force limits")
        );
        // Not retried every tick.
        s.tick(20_000_000);
        assert_eq!(s.report().plan_failures, 1);
        // A goal that is not finite is ignored.
        s.on_decision(&goto([f32::NAN, 0.0, 0.0]));
        assert_eq!(s.tick(40_000_000).0.unwrap().position, [12.0, 10.0, 2.0]);
    }

    #[test]
    fn a_failed_plan_to_a_far_goal_holds_where_it_is_and_tries_again() {
        let mut s = streamer([0.1, 30.0]);
        s.on_local(&local([10.0, 10.0, 2.0], 0));
        s.on_decision(&goto([2.0, 4.0, 3.0]));
        let (sp, plan) = s.tick(0);
        assert!(plan.is_none());
        let sp = sp.unwrap();
        assert_eq!(sp.position, [10.0, 10.0, 2.0], "held where it is");
        assert_eq!(sp.velocity, [0.0; 3]);
        assert_eq!(s.report().plan_failures, 1);
        // Not retried before the retry period, then retried (and failing again, held).
        s.tick(RETRY_PERIOD - 20_000_000);
        assert_eq!(s.report().plan_failures, 1);
        let (sp, _) = s.tick(RETRY_PERIOD);
        assert_eq!(s.report().plan_failures, 2);
        assert_eq!(sp.unwrap().position, [10.0, 10.0, 2.0]);
    }

    #[test]
    fn a_goal_past_the_field_edge_is_flown_to_the_edge() {
        // m7 sim seed 1 at 173.6 s (flying on the VIO): the planner chased a target whose
        // predicted position was 1.4-2.5 m past the west edge; the plan went there and the
        // autopilot's geofence (1 m outside) landed the vehicle, ending the mission.
        let mut s = streamer([0.5, 20.0]);
        s.on_local(&local([4.0, 12.7, 2.9], 0));
        s.on_decision(&goto([-2.5, 12.9, 2.9]));
        let mut min_x = f32::INFINITY;
        let mut last = None;
        for k in 0..400u64 {
            let t = k * 20_000_000;
            if let (Some(sp), _) = s.tick(t) {
                min_x = min_x.min(sp.position[0]);
                s.on_local(&local(sp.position, t));
                last = Some(sp.position);
            }
        }
        let last = last.unwrap();
        assert!(min_x >= 0.0, "a setpoint {min_x} m past the edge");
        assert!(
            last[0].abs() < 1e-3 && (last[1] - 12.9).abs() < 1e-3,
            "{last:?}"
        );
    }
}
