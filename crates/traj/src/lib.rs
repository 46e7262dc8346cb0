//! m7 trajectories: minimum-snap piecewise polynomials through waypoints, timed as fast as the
//! motors allow.
//!
//! - [`poly`]: a segment's degree-7 polynomial and its derivatives.
//! - [`minsnap`]: minimum snap (Mellinger & Kumar 2011; Richter, Bry & Roy 2013) for given
//!   segment durations. [`minsnap::solve`] is the closed form (the Euler–Lagrange conditions:
//!   C⁶ at interior knots, natural conditions at free end derivatives, one banded linear
//!   system); [`minsnap::solve_qp`] is the same problem as a clarabel QP with snap continuity,
//!   plus inequality constraints (altitude floor and ceiling, per-segment corridor boxes,
//!   keep-out columns, a speed limit). Inequalities are imposed on the Bernstein coefficients,
//!   so by the convex-hull property they hold for every instant of the segment, not only at
//!   samples.
//! - [`flat`]: differential flatness of the quadrotor (thrust from acceleration and linear
//!   drag; attitude from thrust direction and yaw; body rates from jerk; angular accelerations
//!   from snap; torques from the inertia, gyroscopic term and angular drag; the X mixer's
//!   inverse to four motor forces).
//! - [`mintime`]: the segment durations that make the total time small while every motor's
//!   force stays within its limits; the result is verified densely before it is returned.
//!
//! Frames: world ENU (z up), body FLU, as everywhere in m7. Time in seconds from the
//! trajectory's start.

// Index loops mirror the formulas (sums over k, l, j); iterator chains would hide them.
#![allow(clippy::needless_range_loop)]

pub mod flat;
pub mod minsnap;
pub mod mintime;
pub mod poly;
pub mod stream;

pub use flat::{FlatState, Model, Sample, Vehicle};
pub use minsnap::{Boundary, Column, Constraints, Corridor, Problem, Waypoint};
pub use mintime::{MinTimeOptions, MinTimeReport, plan_min_time};
pub use poly::Trajectory;

/// Gravity `[m/s^2]` ([`msgs::GRAVITY`], the simulator's).
pub const GRAVITY: f64 = msgs::GRAVITY;

/// Why a trajectory could not be planned. Each names what the caller can change.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// Fewer than two waypoints.
    #[error("a trajectory needs at least 2 waypoints, got {0}")]
    TooFewWaypoints(usize),
    /// NaN or infinite input.
    #[error("{what} is not finite")]
    NonFinite {
        /// The offending input.
        what: String,
    },
    /// Two consecutive waypoints at the same place.
    #[error("waypoints {index} and {} are at the same position (closer than 1 mm)", index + 1)]
    DuplicateWaypoint {
        /// Index of the first of the two.
        index: usize,
    },
    /// A segment duration that is not positive and finite.
    #[error("segment {segment} has duration {value} s; durations must be positive and finite")]
    BadDuration {
        /// Segment index.
        segment: usize,
        /// The duration `[s]`.
        value: f64,
    },
    /// A waypoint outside the altitude floor/ceiling.
    #[error(
        "waypoint {index} is at z = {z:.3} m, outside the altitude limits [{floor:.3}, {ceiling:.3}] m"
    )]
    WaypointOutsideAltitude {
        /// Waypoint index.
        index: usize,
        /// Its altitude `[m]`.
        z: f64,
        /// Floor `[m]`.
        floor: f64,
        /// Ceiling `[m]`.
        ceiling: f64,
    },
    /// A segment's corridor does not contain both its end waypoints.
    #[error("the corridor of segment {segment} does not contain its end waypoints")]
    CorridorExcludesWaypoint {
        /// Segment index.
        segment: usize,
    },
    /// A waypoint inside a keep-out column (with margin).
    #[error("waypoint {index} is inside keep-out column {column} (radius plus margin)")]
    WaypointInKeepOut {
        /// Waypoint index.
        index: usize,
        /// Column index.
        column: usize,
    },
    /// The straight line of a segment crosses a keep-out column, so no half-plane separates
    /// the segment from it: a waypoint around the column is needed.
    #[error(
        "segment {segment} passes through keep-out column {column}: add a waypoint that goes around it"
    )]
    SegmentCrossesKeepOut {
        /// Segment index.
        segment: usize,
        /// Column index.
        column: usize,
    },
    /// The constraints leave no trajectory (the QP is infeasible).
    #[error("the constraints cannot all be met: {0}")]
    Infeasible(String),
    /// The thrust cannot produce a requested end state at any timing.
    #[error(
        "thrust insufficient at the {at}: the requested acceleration needs {needed:.2} N collective, the motors give {min:.2}..{max:.2} N"
    )]
    ThrustInsufficient {
        /// `start` or `end`.
        at: &'static str,
        /// Collective thrust the end state needs `[N]`.
        needed: f64,
        /// Least collective thrust `[N]`.
        min: f64,
        /// Most collective thrust `[N]`.
        max: f64,
    },
    /// No timing found whose motor forces stay within limits.
    #[error("no timing keeps every motor within its limits: {0}")]
    NoFeasibleTiming(String),
    /// The vehicle description cannot fly (e.g. it cannot hover).
    #[error("vehicle: {0}")]
    BadVehicle(String),
    /// The QP solver failed.
    #[error("QP solver: {0}")]
    Solver(String),
}
