//! The drone's own top touches and blocks, inferred on the vehicle from its own state estimate
//! and the tracks: nothing from the simulator (`events` is truth, for the log and the tests).
//!
//! - **Top touch**: the vehicle's bottom comes down to within `touch_margin` of a plate's
//!   height while a confirmed target track lies under it (centre within `under_radius`). One
//!   event per descent: the monitor re-arms once the bottom is `rearm_height` above the plate.
//! - **Block**: the vehicle rests on the floor (bottom within `floor_margin`, speed below
//!   `rest_speed`) and a confirmed target track that is most probably driving comes within
//!   `block_distance` of its centre, heading at it. One event per approach: a track blocked
//!   once is blocked again only after it has been `block_distance + rearm_height` away.
//!
//! Limitation: a robot pushing against the landed vehicle is below every camera's view, so its
//! track coasts; fed only tracks detected in the last 0.5 s (as the `ukf` stage does) the
//! monitor inferred none of the 30 bumps of a 10-minute game, and fed coasting tracks too,
//! 17 blocks of which only 2 were real. The IMU (a jolt while landed) is the sensor for it.
//!
//! [`ContactMonitor::on_pose`] returns the events for [`crate::tracker::Tracker::event`], which
//! gives them to the confirmed target nearest the position.

use crate::tracker::{Class, DroneEvent, Estimate, Status};

/// Geometry and thresholds (from the arena and vehicle configuration).
#[derive(Debug, Clone, PartialEq)]
pub struct ContactConfig {
    /// Height of a target's top plate above the floor `[m]` (arena: 0.10).
    pub plate_top: f64,
    /// From the vehicle's reference point (its local position) down to its bottom `[m]`.
    pub bottom_offset: f64,
    /// Horizontal half size of the vehicle `[m]`.
    pub half_width: f64,
    /// A target's radius `[m]`.
    pub robot_radius: f64,
    /// A bottom this close above a plate touches it `[m]`.
    pub touch_margin: f64,
    /// Re-arm height of the touch detector above the plate `[m]`.
    pub rearm_height: f64,
    /// A track centre this close horizontally is under the vehicle `[m]`.
    pub under_radius: f64,
    /// A bottom this close to the floor is on the floor `[m]`.
    pub floor_margin: f64,
    /// Slower than this the vehicle rests `[m/s]`.
    pub rest_speed: f64,
    /// A driving track's centre this close to the vehicle's centre bumps into it `[m]`.
    pub block_distance: f64,
}

impl ContactConfig {
    /// The Mission 7 target (plate 0.10 m up, radius 0.17 m) and a vehicle whose body is a box
    /// of half extents `half_width` × `half_width` × `half_height` about its reference point.
    pub fn mission7(half_width: f64, half_height: f64) -> ContactConfig {
        ContactConfig {
            plate_top: 0.10,
            bottom_offset: half_height,
            half_width,
            robot_radius: 0.17,
            touch_margin: 0.04,
            rearm_height: 0.15,
            under_radius: 0.25,
            floor_margin: 0.03,
            rest_speed: 0.15,
            // The box's corner is half_width·√2 from the centre: a bumper meets it at up
            // to that plus the robot's radius (0.66 m for the m7 vehicle).
            block_distance: half_width * std::f64::consts::SQRT_2 + 0.17 + 0.03,
        }
    }
}

/// The detector's state.
#[derive(Debug, Clone)]
pub struct ContactMonitor {
    cfg: ContactConfig,
    armed: bool,
    /// Tracks already blocked during this rest on the floor.
    blocked: Vec<u32>,
}

fn is_target(e: &Estimate) -> bool {
    e.class != Class::Obstacle && e.status == Status::Confirmed
}

impl ContactMonitor {
    /// Armed, nothing blocked.
    pub fn new(cfg: ContactConfig) -> ContactMonitor {
        ContactMonitor {
            cfg,
            armed: true,
            blocked: Vec::new(),
        }
    }

    /// Whether a vehicle at height `z` (its reference point, world ENU `[m]`) is low enough
    /// to touch a plate or rest on the floor: only then does [`ContactMonitor::on_pose`] need
    /// the tracks (with none it still re-arms and ends a rest).
    pub fn may_touch(&self, z: f64) -> bool {
        z - self.cfg.bottom_offset <= self.cfg.plate_top + self.cfg.touch_margin
    }

    /// The events a vehicle at `position` (world ENU `[m]`) moving at `velocity` (`[m/s]`)
    /// causes among `tracks` (the tracker's estimates at the same time).
    pub fn on_pose(
        &mut self,
        position: [f64; 3],
        velocity: [f64; 3],
        tracks: &[Estimate],
    ) -> Vec<DroneEvent> {
        let c = &self.cfg;
        let mut out = Vec::new();
        if !position.iter().chain(&velocity).all(|v| v.is_finite()) {
            return out;
        }
        let bottom = position[2] - c.bottom_offset;
        let xy = [position[0], position[1]];
        let dist = |e: &Estimate| (e.mean[0] - xy[0]).hypot(e.mean[1] - xy[1]);
        if bottom > c.plate_top + c.rearm_height {
            self.armed = true;
        }
        if self.armed && bottom > c.floor_margin && bottom <= c.plate_top + c.touch_margin {
            let under = tracks
                .iter()
                .filter(|e| is_target(e) && dist(e) <= c.under_radius)
                .min_by(|a, b| dist(a).total_cmp(&dist(b)));
            if under.is_some() {
                self.armed = false;
                out.push(DroneEvent::TopTouch(xy));
            }
        }
        let speed = velocity.iter().map(|v| v * v).sum::<f64>().sqrt();
        if bottom > c.floor_margin || speed > c.rest_speed {
            self.blocked.clear();
            return out;
        }
        // A track blocked during this rest can be blocked again once it has left.
        self.blocked.retain(|id| {
            tracks
                .iter()
                .any(|e| e.id == *id && dist(e) <= c.block_distance + c.rearm_height)
        });
        for e in tracks.iter().filter(|e| is_target(e)) {
            let driving = e.mode_probabilities[0] + e.mode_probabilities[1] > 0.5;
            let (dx, dy) = (xy[0] - e.mean[0], xy[1] - e.mean[1]);
            let d = dx.hypot(dy);
            let towards = (dx * e.mean[2].cos() + dy * e.mean[2].sin()) > 0.5 * d;
            if driving && towards && d <= c.block_distance && !self.blocked.contains(&e.id) {
                self.blocked.push(e.id);
                out.push(DroneEvent::Block([e.mean[0], e.mean[1]]));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(id: u32, x: f64, y: f64, heading: f64) -> Estimate {
        Estimate {
            id,
            class: Class::Red,
            status: Status::Confirmed,
            mean: [x, y, heading],
            cov: [0.0; 9],
            speed: 0.33,
            mode_probabilities: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            time_in_mode: 0.0,
            last_seen: 0.0,
            components: 1,
        }
    }

    fn monitor() -> ContactMonitor {
        ContactMonitor::new(ContactConfig::mission7(0.35, 0.15))
    }

    #[test]
    fn a_descent_onto_a_plate_touches_once_and_rearms_after_climbing() {
        let mut m = monitor();
        let t = [track(1, 5.0, 5.0, 0.0)];
        let mut touches = 0;
        // Down from 1.5 m to the plate (bottom 0.12 m), up again, down again.
        let profile: Vec<f64> = (0..=40)
            .map(|i| 1.5 - i as f64 * (1.5 - 0.27) / 40.0)
            .chain((0..=40).map(|i| 0.27 + i as f64 * 0.03))
            .chain((0..=40).map(|i| 1.47 - i as f64 * (1.47 - 0.27) / 40.0))
            .collect();
        for z in profile {
            touches += m
                .on_pose([5.05, 5.0, z], [0.0, 0.0, -0.3], &t)
                .iter()
                .filter(|e| matches!(e, DroneEvent::TopTouch(_)))
                .count();
        }
        assert_eq!(touches, 2);
    }

    #[test]
    fn no_touch_without_a_track_under_the_vehicle() {
        let mut m = monitor();
        // The tracks matter only with the bottom within the touch band (0.29 m up here).
        assert!(m.may_touch(0.28) && m.may_touch(0.16) && !m.may_touch(0.30));
        let t = [track(1, 5.6, 5.0, 0.0)];
        assert!(m.on_pose([5.0, 5.0, 0.26], [0.0; 3], &t).is_empty());
    }

    #[test]
    fn a_robot_driving_into_the_landed_vehicle_is_blocked_once() {
        let mut m = monitor();
        // Robot west of the vehicle heading east (at it), and one heading away.
        let t = [track(1, 4.45, 5.0, 0.0), track(2, 5.5, 5.0, 0.0)];
        let first = m.on_pose([5.0, 5.0, 0.16], [0.0; 3], &t);
        assert_eq!(first, vec![DroneEvent::Block([4.45, 5.0])]);
        assert!(m.on_pose([5.0, 5.0, 0.16], [0.0; 3], &t).is_empty());
        // Once it has driven off, the same robot can be blocked again.
        let away = [track(1, 3.9, 5.0, 0.0), track(2, 5.5, 5.0, 0.0)];
        assert!(m.on_pose([5.0, 5.0, 0.16], [0.0; 3], &away).is_empty());
        assert_eq!(m.on_pose([5.0, 5.0, 0.16], [0.0; 3], &t).len(), 1);
        // Airborne in between: the same robot can be blocked again after the next landing.
        assert!(m.on_pose([5.0, 5.0, 1.0], [0.0; 3], &t).is_empty());
        assert_eq!(m.on_pose([5.0, 5.0, 0.16], [0.0; 3], &t).len(), 1);
    }

    #[test]
    fn no_block_while_moving_or_from_a_spinning_robot() {
        let mut m = monitor();
        let mut spinning = track(1, 4.45, 5.0, 0.0);
        spinning.mode_probabilities = [0.1, 0.0, 0.9, 0.0, 0.0, 0.0, 0.0];
        assert!(
            m.on_pose([5.0, 5.0, 0.16], [0.0; 3], &[spinning])
                .is_empty()
        );
        let t = [track(2, 4.45, 5.0, 0.0)];
        assert!(m.on_pose([5.0, 5.0, 0.16], [0.5, 0.0, 0.0], &t).is_empty());
        assert!(m.on_pose([5.0, 5.0, f64::NAN], [0.0; 3], &t).is_empty());
    }
}
