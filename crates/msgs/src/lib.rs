//! # m7 topic payloads
//!
//! Every message that travels between m7's stages is defined here, once. Payloads are
//! `#[repr(C)]`, `Copy`, fixed size, free of padding and pointers (bytemuck `Pod`) and, with the
//! `iceoryx2` feature (which `bus` turns on), `ZeroCopySend`, so they live directly in iceoryx2
//! shared memory and their bytes are well defined (a seeded simulation logs identical bytes
//! every time). Without the feature the crate has no iceoryx2 dependency: the pure algorithm
//! crates (`ukf`, `traj`, `camera`, `arena_sim`) build without it.
//!
//! ## Conventions (as PX4's uORB `.msg` files state them)
//! - **World frame: ENU**, z up, origin at the arena's south-west corner; the arena centre is
//!   `(10, 10, 0)`. **Body frame: FLU** (x forward, y left, z up), as ROS REP-103.
//!   PX4 speaks NED / FRD: the only conversion is [`frames`], used at the MAVLink boundary.
//! - Quaternions are `[x, y, z, w]` (Hamilton, the ROS and Foxglove order) and rotate body
//!   vectors into the world frame.
//! - Time: `stamp_ns` in every [`Header`] is the *measurement* time on the run's clock
//!   (simulated time in `m7 sim`, monotonic time since start on the vehicle) `[ns]`.
//! - `NaN` means "not set / invalid" in float fields where a field's doc says so (setpoints,
//!   a rangefinder without return).
//! - Fixed-capacity arrays carry a `count`; entries past `count` are zero.
#![warn(missing_docs)]

pub mod airframe;
pub mod frames;
pub mod layout;
pub mod topics;

#[cfg(feature = "iceoryx2")]
pub use iceoryx2::prelude::ZeroCopySend;

/// What shared memory needs of a payload: iceoryx2's `ZeroCopySend` with the `iceoryx2`
/// feature (the runtime, `bus`, turns it on); nothing more without it, so the pure algorithm
/// crates build without iceoryx2.
#[cfg(feature = "iceoryx2")]
pub trait ShmSafe: ZeroCopySend {}
#[cfg(feature = "iceoryx2")]
impl<T: ZeroCopySend> ShmSafe for T {}
/// What shared memory needs of a payload (nothing without the `iceoryx2` feature).
#[cfg(not(feature = "iceoryx2"))]
pub trait ShmSafe {}
#[cfg(not(feature = "iceoryx2"))]
impl<T> ShmSafe for T {}
pub use airframe::Airframe;
pub use layout::{Describe, layout_of};
pub use topics::{ImageTopic, TOPICS, Topic, TopicInfo, TopicKind, TopicVisitor, visit_topics};

/// Number of target robots in Mission 7.
pub const MAX_TARGETS: usize = 10;
/// Gravity `[m/s^2]`, world ENU −z: the one value the simulator's physics, its autopilot's
/// controller and the trajectory planner all use.
pub const GRAVITY: f64 = 9.81;
/// Number of obstacle robots in Mission 7.
pub const MAX_OBSTACLES: usize = 4;
/// Capacity of every per-robot array: 10 targets + 4 obstacles.
pub const MAX_ROBOTS: usize = MAX_TARGETS + MAX_OBSTACLES;
/// Capacity of one `targets` message (several cameras may see the same robot).
pub const MAX_TARGET_DETECTIONS: usize = 16;
/// Capacity of one `obstacles` message.
pub const MAX_OBSTACLE_DETECTIONS: usize = 8;
/// Capacity of one `trajectory` message in polynomial segments.
pub const MAX_TRAJ_SEGMENTS: usize = 16;
/// Polynomial coefficients per axis and segment (degree 7: minimum snap).
pub const TRAJ_COEFFS: usize = 8;
/// Capacity of one `events` message.
pub const MAX_EVENTS: usize = 8;

/// A payload that travels on a topic: padding-free, zero-copy, self-describing.
pub trait Message:
    bytemuck::Pod + ShmSafe + Describe + core::fmt::Debug + Default + PartialEq + Send + 'static
{
    /// The stable type name, `m7_msgs/<Type>`; also the iceoryx2 type name.
    const TYPE_NAME: &'static str;
    /// Bumped by hand whenever the meaning (not only the layout) of a field changes.
    const VERSION: u32;
    /// The common header.
    fn header(&self) -> &Header;
    /// The common header, mutable (the bus fills `seq`).
    fn header_mut(&mut self) -> &mut Header;
    /// The self-describing schema: version line and the layout of every struct involved.
    fn schema() -> String {
        format!(
            "{} v{}\n{}",
            Self::TYPE_NAME,
            Self::VERSION,
            layout_of::<Self>()
        )
    }
    /// The payload's bytes (exactly `size_of::<Self>()`, no padding).
    fn as_bytes(&self) -> &[u8] {
        bytemuck::bytes_of(self)
    }
    /// Decodes a payload from bytes of exactly `size_of::<Self>()`; `None` on a size mismatch.
    fn from_bytes(bytes: &[u8]) -> Option<Self> {
        (bytes.len() == core::mem::size_of::<Self>()).then(|| bytemuck::pod_read_unaligned(bytes))
    }
}

macro_rules! messages {
    ($($t:ident = $name:literal v $v:literal),* $(,)?) => {
        $(
            impl Message for $t {
                const TYPE_NAME: &'static str = $name;
                const VERSION: u32 = $v;
                fn header(&self) -> &Header { &self.header }
                fn header_mut(&mut self) -> &mut Header { &mut self.header }
            }
        )*
    };
}

pod_struct! {
    /// Common header on every payload.
    pub struct Header: "m7_msgs/Header" {
        /// Measurement time on the run's clock `[ns]` (simulated or monotonic since start).
        pub stamp_ns: u64,
        /// Per-topic sequence number, filled by the publisher, starting at 0 `[-]`.
        pub seq: u32,
        /// Reserved, always 0 (keeps the struct free of padding).
        pub reserved: u32,
    }
}

pod_struct! {
    /// Simulation clock tick (like ROS `/clock`): published once per lockstep tick.
    pub struct Clock: "m7_msgs/Clock" {
        /// `stamp_ns` is the simulated time of this tick.
        pub header: Header,
        /// Tick index since the start of the run `[-]`.
        pub tick: u64,
        /// Real-time factor achieved so far (simulated / wall time) `[-]`; NaN when unknown.
        pub real_time_factor: f32,
        /// Reserved, always 0.
        pub reserved: u32,
    }
}

pod_struct! {
    /// Inertial measurement (the autopilot's IMU), body frame FLU.
    pub struct Imu: "m7_msgs/Imu" {
        /// `stamp_ns`: sample time.
        pub header: Header,
        /// Specific force (acceleration minus gravity), body FLU `[m/s^2]`; at rest ≈ (0, 0, +9.81).
        pub accel: [f32; 3],
        /// Angular velocity, body FLU `[rad/s]`.
        pub gyro: [f32; 3],
        /// Sensor temperature `[degC]`; NaN when unknown.
        pub temperature: f32,
        /// Reserved, always 0.
        pub reserved: u32,
    }
}

pod_struct! {
    /// Downward rangefinder (LidarLite class) along the body −z axis.
    pub struct Range: "m7_msgs/Range" {
        /// `stamp_ns`: sample time.
        pub header: Header,
        /// Measured distance along the sensor axis `[m]`; NaN when nothing was hit within
        /// `min_distance` ..= `max_distance`.
        pub distance: f32,
        /// Minimum valid distance `[m]`.
        pub min_distance: f32,
        /// Maximum valid distance `[m]`.
        pub max_distance: f32,
        /// Measurement noise standard deviation `[m]`.
        pub sigma: f32,
    }
}

/// Pixel formats of camera frames ([`FrameHeader::pixel_format`]).
pub mod pixel_format {
    /// 8-bit grey, one byte per pixel.
    pub const MONO8: u32 = 1;
    /// 8-bit RGB, three bytes per pixel.
    pub const RGB8: u32 = 2;
}

/// Camera identifiers ([`FrameHeader::camera_id`]), in the order of [`topics::CAMERAS`].
pub mod camera_id {
    /// Downward mono camera (VIO and grid), 150 Hz.
    pub const DOWN: u32 = 0;
    /// Oblique colour camera, front, 30 Hz.
    pub const FRONT: u32 = 1;
    /// Oblique colour camera, left, 30 Hz.
    pub const LEFT: u32 = 2;
    /// Oblique colour camera, right, 30 Hz.
    pub const RIGHT: u32 = 3;
    /// Oblique colour camera, back, 30 Hz.
    pub const BACK: u32 = 4;
    /// Forward stereo pair, left, 30 Hz.
    pub const STEREO_LEFT: u32 = 5;
    /// Forward stereo pair, right, 30 Hz.
    pub const STEREO_RIGHT: u32 = 6;
}

pod_struct! {
    /// User header of a camera frame; the pixels travel as the iceoryx2 `[u8]` slice beside it.
    pub struct FrameHeader: "m7_msgs/FrameHeader" {
        /// `stamp_ns`: middle of the exposure.
        pub header: Header,
        /// Which camera ([`camera_id`]).
        pub camera_id: u32,
        /// Image width `[px]`.
        pub width: u32,
        /// Image height `[px]`.
        pub height: u32,
        /// Bytes per row `[B]` (≥ width × bytes per pixel).
        pub stride: u32,
        /// Pixel format ([`pixel_format`]).
        pub pixel_format: u32,
        /// Exposure duration `[ns]`.
        pub exposure_ns: u32,
        /// Focal length x `[px]`.
        pub fx: f32,
        /// Focal length y `[px]`.
        pub fy: f32,
        /// Principal point x `[px]` (from the left edge).
        pub cx: f32,
        /// Principal point y `[px]` (from the top edge).
        pub cy: f32,
        /// Radial-tangential distortion (k1, k2, p1, p2, k3), OpenCV convention `[-]`.
        pub distortion: [f32; 5],
        /// Reserved, always 0.
        pub reserved: u32,
    }
}

pod_struct! {
    /// Visual-inertial odometry estimate of the drone.
    pub struct Odometry: "m7_msgs/Odometry" {
        /// `stamp_ns`: time the estimate is valid for.
        pub header: Header,
        /// Position of the body origin, world ENU `[m]`.
        pub position: [f32; 3],
        /// Attitude, body FLU → world ENU, `[x, y, z, w]`.
        pub orientation: [f32; 4],
        /// Velocity, world ENU `[m/s]`.
        pub velocity: [f32; 3],
        /// Angular velocity, body FLU `[rad/s]`.
        pub angular_velocity: [f32; 3],
        /// Upper triangle (row-major, 21 entries) of the 6×6 pose covariance over
        /// (x, y, z `[m]`, roll, pitch, yaw `[rad]`), as MAVLink ODOMETRY; NaN in [0] = unknown.
        pub pose_covariance: [f32; 21],
        /// Upper triangle (21) of the 6×6 covariance over (vx, vy, vz `[m/s]`, wx, wy, wz `[rad/s]`).
        pub velocity_covariance: [f32; 21],
        /// Incremented whenever the estimate jumps (re-initialisation) `[-]`.
        pub reset_counter: u32,
        /// Tracked features used in this update `[-]`.
        pub features: u32,
        /// Reserved, always 0.
        pub reserved: u32,
    }
}

pod_struct! {
    /// Global position fix from the floor grid.
    pub struct GridFix: "m7_msgs/GridFix" {
        /// `stamp_ns`: exposure time of the frame the fix came from.
        pub header: Header,
        /// Camera-derived body position, world ENU `[m]`.
        pub position: [f32; 3],
        /// Yaw of body x about world z (ENU: 0 = east, counter-clockwise positive) `[rad]`.
        pub yaw: f32,
        /// Upper triangle (10) of the 4×4 covariance over (x, y, z `[m]`, yaw `[rad]`).
        pub covariance: [f32; 10],
        /// Grid line points matched (inliers of the fit; the grid's nodes are not needed
        /// apart) `[-]`.
        pub nodes_matched: u32,
        /// RMS reprojection residual `[px]`.
        pub residual_px: f32,
        /// 1 when the fix is valid, 0 otherwise (position, yaw and covariance NaN).
        pub valid: u32,
        /// Why there is no fix (0 with one): `grid_loc::NoFix::code` 1-8 (frame, no_prior,
        /// height, tilt, few_points, ambiguous, diverged, poor_fit), 9 the filter found the
        /// cell ambiguous, 10 the filter gated the fix out.
        pub reason: u32,
    }
}

/// Plate colours ([`TargetDetection::color`], [`RobotTrack::color`], [`RobotTruth::color`]).
pub mod color {
    /// Not known / not applicable.
    pub const UNKNOWN: u32 = 0;
    /// Red top plate.
    pub const RED: u32 = 1;
    /// Green top plate.
    pub const GREEN: u32 = 2;
}

pod_struct! {
    /// One detected target robot.
    pub struct TargetDetection: "m7_msgs/TargetDetection" {
        /// Plate centre, world ENU `[m]`.
        pub position: [f32; 3],
        /// Heading of the robot, world ENU (0 = east, CCW positive) `[rad]`; NaN when unknown.
        pub heading: f32,
        /// Row-major 2×2 covariance of (x, y) `[m^2]`.
        pub position_covariance: [f32; 4],
        /// Plate centroid in the image `[px]`.
        pub pixel: [f32; 2],
        /// Plate colour ([`color`]).
        pub color: u32,
        /// Camera that saw it ([`camera_id`]).
        pub camera_id: u32,
        /// Detector confidence in [0, 1] `[-]`.
        pub confidence: f32,
        /// Reserved, always 0.
        pub reserved: u32,
    }
}

pod_struct! {
    /// Target detections of one perception cycle.
    pub struct Targets: "m7_msgs/Targets" {
        /// `stamp_ns`: exposure time of the frames used.
        pub header: Header,
        /// Valid entries in `detections` `[-]`.
        pub count: u32,
        /// Reserved, always 0.
        pub reserved: u32,
        /// Detections, `count` valid.
        pub detections: [TargetDetection; MAX_TARGET_DETECTIONS],
    }
}

pod_struct! {
    /// One obstacle (robot with pole) from the stereo point cloud.
    pub struct ObstacleDetection: "m7_msgs/ObstacleDetection" {
        /// Cluster centroid at floor level, world ENU `[m]`.
        pub position: [f32; 3],
        /// Horizontal radius of the cluster `[m]`.
        pub radius: f32,
        /// Height of the highest point (the pole top) `[m]`.
        pub height: f32,
        /// Row-major 2×2 covariance of (x, y) `[m^2]`.
        pub position_covariance: [f32; 4],
        /// Points in the cluster `[-]`.
        pub points: u32,
    }
}

pod_struct! {
    /// Obstacle detections of one stereo frame.
    pub struct Obstacles: "m7_msgs/Obstacles" {
        /// `stamp_ns`: exposure time of the stereo pair.
        pub header: Header,
        /// Valid entries in `detections` `[-]`.
        pub count: u32,
        /// Reserved, always 0.
        pub reserved: u32,
        /// Detections, `count` valid.
        pub detections: [ObstacleDetection; MAX_OBSTACLE_DETECTIONS],
    }
}

/// Robot kinds ([`RobotTrack::kind`], [`RobotTruth::kind`]).
pub mod robot_kind {
    /// Target robot (iRobot Create class with a plate).
    pub const TARGET: u32 = 1;
    /// Obstacle robot carrying a pole.
    pub const OBSTACLE: u32 = 2;
}

/// Ground-robot behaviour modes, the firmware's states (index into mode probabilities).
pub mod robot_mode {
    /// Driving straight at cruise speed.
    pub const DRIVING: u32 = 0;
    /// Driving with the 5 s wheel-speed offset (noise segment).
    pub const NOISE: u32 = 1;
    /// Spinning 180° after the 20 s timer.
    pub const SPIN_TIMER: u32 = 2;
    /// Spinning 180° after a front bump.
    pub const SPIN_BUMP: u32 = 3;
    /// Spinning 45° after a top touch.
    pub const SPIN_TOUCH: u32 = 4;
    /// Stopped (obstacle with its bumper pressed, or a target before the start signal).
    pub const STOPPED: u32 = 5;
    /// Left the field (removed); scored if over the green edge.
    pub const LEFT_FIELD: u32 = 6;
    /// Number of modes.
    pub const COUNT: usize = 7;
}

pod_struct! {
    /// Tracker estimate of one ground robot.
    pub struct RobotTrack: "m7_msgs/RobotTrack" {
        /// Track identity, stable over the run `[-]`.
        pub id: u32,
        /// Robot kind ([`robot_kind`]).
        pub kind: u32,
        /// Plate colour ([`color`]).
        pub color: u32,
        /// Mixture components currently held for this robot `[-]`.
        pub components: u32,
        /// Mean position, world ENU `[m]`.
        pub position: [f32; 2],
        /// Mean heading, world ENU (0 = east, CCW positive) `[rad]`.
        pub heading: f32,
        /// Mean ground speed along the heading `[m/s]`.
        pub speed: f32,
        /// Row-major 3×3 covariance of (x `[m]`, y `[m]`, heading `[rad]`).
        pub covariance: [f32; 9],
        /// Probability of each [`robot_mode`] `[-]`, summing to 1.
        pub mode_probabilities: [f32; robot_mode::COUNT],
        /// Expected time spent in the most probable mode `[s]`.
        pub time_in_mode: f32,
        /// Reserved, always 0.
        pub reserved: u32,
        /// Time of the last detection associated with this track `[ns]`; 0 = never seen.
        pub last_seen_ns: u64,
    }
}

pod_struct! {
    /// Tracker output: every ground robot.
    pub struct Tracks: "m7_msgs/Tracks" {
        /// `stamp_ns`: time the estimates are propagated to.
        pub header: Header,
        /// Valid entries in `tracks` `[-]`.
        pub count: u32,
        /// Estimated phase of the targets' shared 20 s timer `[s]` in [0, 20).
        pub timer_phase: f32,
        /// Variance of `timer_phase` `[s^2]`.
        pub timer_phase_variance: f32,
        /// Reserved, always 0.
        pub reserved: u32,
        /// Tracks, `count` valid.
        pub tracks: [RobotTrack; MAX_ROBOTS],
    }
}

/// Herding actions ([`Decision::action`]).
pub mod action {
    /// Nothing decided (waiting for estimates).
    pub const NONE: u32 = 0;
    /// Search for robots (no confident track).
    pub const SEARCH: u32 = 1;
    /// Touch the target's top plate (45° turn).
    pub const TOUCH: u32 = 2;
    /// Land in front of the target (180° turn).
    pub const BLOCK: u32 = 3;
    /// Hover above the target and wait.
    pub const WAIT: u32 = 4;
    /// Return to the start pad and land.
    pub const LAND: u32 = 5;
    /// Fly to `goal_position` and hold there (the demonstration flight's waypoints).
    pub const GOTO: u32 = 6;
}

pod_struct! {
    /// The planner's choice of what to do next.
    pub struct Decision: "m7_msgs/Decision" {
        /// `stamp_ns`: time of the tracks the decision used.
        pub header: Header,
        /// Chosen action ([`action`]).
        pub action: u32,
        /// Track id of the robot acted on; `u32::MAX` for none.
        pub target_id: u32,
        /// Where the drone should go, world ENU `[m]`.
        pub goal_position: [f32; 3],
        /// Yaw at the goal, world ENU `[rad]`; NaN = keep current.
        pub goal_yaw: f32,
        /// Time at which the action should happen (e.g. the touch) `[ns]`.
        pub goal_time_ns: u64,
        /// Expected value of the chosen action (expected robots scored) `[-]`.
        pub expected_value: f32,
        /// Probability the action has its intended effect `[-]`.
        pub success_probability: f32,
        /// Velocity of the goal, world ENU `[m/s]`: the goal moves as `goal_position +
        /// goal_velocity (t - stamp)` (following a target); NaN = a fixed goal, reached at rest.
        pub goal_velocity: [f32; 3],
        /// The mission's phase ([`mission_phase`]).
        pub phase: u32,
    }
}

/// The mission's phases ([`Decision::phase`]).
pub mod mission_phase {
    /// Not started (waiting for the link and the estimate).
    pub const IDLE: u32 = 0;
    /// Arming, switching to OFFBOARD, taking off.
    pub const TAKEOFF: u32 = 1;
    /// Looking for targets.
    pub const SEARCH: u32 = 2;
    /// Flying to a target or following it.
    pub const APPROACH: u32 = 3;
    /// Descending onto a target's top plate.
    pub const TOUCH_DESCENT: u32 = 4;
    /// Climbing away after a touch.
    pub const CLIMB: u32 = 5;
    /// Descending to land in a target's path.
    pub const BLOCK_DESCENT: u32 = 6;
    /// On the floor in a target's path, waiting for its bumper.
    pub const BLOCK_WAIT: u32 = 7;
    /// Landing at the end of the game (or on a failsafe).
    pub const LAND: u32 = 8;
    /// Landed and finished.
    pub const DONE: u32 = 9;
    /// Stopped commanding (link lost, left OFFBOARD, commands refused).
    pub const STOPPED: u32 = 10;
}

/// What the drone did to a target ([`Maneuver::kind`]).
pub mod maneuver_kind {
    /// A top touch (45° clockwise turn expected).
    pub const TOP_TOUCH: u32 = 1;
    /// A block: the target's bumper met the landed drone (180° turn expected).
    pub const BLOCK: u32 = 2;
}

/// How a [`Maneuver`] was known to have happened ([`Maneuver::evidence`]).
pub mod maneuver_evidence {
    /// The rangefinder read the plate at contact distance while above the floor.
    pub const RANGEFINDER: u32 = 1;
    /// The target's track came within contact distance of the landed drone.
    pub const TRACK_CONTACT: u32 = 2;
    /// The IMU felt the bump while landed.
    pub const IMU: u32 = 3;
}

pod_struct! {
    /// The mission's account of a touch or block it made, from the vehicle's own sensors and
    /// commands (never from the simulator's events): the tracker branches the target on it.
    pub struct Maneuver: "m7_msgs/Maneuver" {
        /// `stamp_ns`: time of the contact.
        pub header: Header,
        /// Kind ([`maneuver_kind`]).
        pub kind: u32,
        /// Track id of the target acted on; `u32::MAX` for none.
        pub target_id: u32,
        /// Where the target was at the contact, world ENU `[m]`.
        pub target_position: [f32; 2],
        /// Where the drone was at the contact (its estimate), world ENU `[m]`.
        pub drone_position: [f32; 3],
        /// How the contact was sensed ([`maneuver_evidence`]).
        pub evidence: u32,
    }
}

pod_struct! {
    /// A piecewise-polynomial trajectory in world ENU: per segment and axis (x, y, z, yaw),
    /// coefficients `c[0] + c[1] t + … + c[7] t^7` with `t` in seconds from the segment start.
    pub struct Trajectory: "m7_msgs/Trajectory" {
        /// `stamp_ns`: time the plan was made.
        pub header: Header,
        /// Start time of segment 0 on the run's clock `[ns]`.
        pub start_ns: u64,
        /// Valid segments `[-]`.
        pub segment_count: u32,
        /// Total duration `[s]`.
        pub duration: f32,
        /// Duration of each segment `[s]`.
        pub segment_durations: [f32; MAX_TRAJ_SEGMENTS],
        /// Coefficients `[segment][axis x,y,z,yaw][power]` `[m/s^k]`, `[rad/s^k]`.
        pub coefficients: [[[f32; TRAJ_COEFFS]; 4]; MAX_TRAJ_SEGMENTS],
        /// Peak motor force along the trajectory `[N]`.
        pub max_motor_force: f32,
        /// Minimum motor force along the trajectory `[N]`.
        pub min_motor_force: f32,
    }
}

pod_struct! {
    /// Offboard setpoint, world ENU (PX4 `TrajectorySetpoint` in our frame). NaN = not set.
    pub struct Setpoint: "m7_msgs/Setpoint" {
        /// `stamp_ns`: time the setpoint is for.
        pub header: Header,
        /// Position, world ENU `[m]`; NaN = not controlled.
        pub position: [f32; 3],
        /// Velocity, world ENU `[m/s]`; NaN = not controlled (feed-forward when position is set).
        pub velocity: [f32; 3],
        /// Acceleration, world ENU `[m/s^2]`; NaN = not set.
        pub acceleration: [f32; 3],
        /// Jerk, world ENU `[m/s^3]`; NaN = not set.
        pub jerk: [f32; 3],
        /// Yaw, world ENU (0 = east, CCW positive) `[rad]`; NaN = hold.
        pub yaw: f32,
        /// Yaw rate about world z `[rad/s]`; NaN = not set.
        pub yaw_rate: f32,
    }
}

/// Flight modes ([`VehicleStatus::mode`]), PX4's main modes we use.
pub mod flight_mode {
    /// Unknown / not reported.
    pub const UNKNOWN: u8 = 0;
    /// Manual.
    pub const MANUAL: u8 = 1;
    /// Position hold.
    pub const HOLD: u8 = 2;
    /// Offboard (the companion computer commands).
    pub const OFFBOARD: u8 = 3;
    /// Land.
    pub const LAND: u8 = 4;
    /// Automatic take-off to the autopilot's take-off altitude.
    pub const TAKEOFF: u8 = 5;
    /// Position control (PX4 `POSCTL`; without sticks the same as hold).
    pub const POSITION: u8 = 6;
}

/// Commands the mission layer asks the link to send ([`VehicleCommand::command`]).
pub mod vehicle_command {
    /// Arm the motors (the autopilot runs its arming checks).
    pub const ARM: u16 = 1;
    /// Disarm (refused by the autopilot while flying).
    pub const DISARM: u16 = 2;
    /// Disarm at once, in the air too: cuts the motors (the kill switch).
    pub const FORCE_DISARM: u16 = 3;
    /// Switch to OFFBOARD (the link streams setpoints first, as PX4 requires).
    pub const SET_MODE_OFFBOARD: u16 = 4;
    /// Switch to hold (PX4 `AUTO.LOITER`).
    pub const SET_MODE_HOLD: u16 = 5;
    /// Land where the vehicle is (PX4 `AUTO.LAND`).
    pub const LAND: u16 = 6;

    /// The command's name (`ARM`, ...; `?` for an unknown one), for reports and logs.
    pub fn name(c: u16) -> &'static str {
        match c {
            ARM => "ARM",
            DISARM => "DISARM",
            FORCE_DISARM => "FORCE_DISARM",
            SET_MODE_OFFBOARD => "SET_MODE_OFFBOARD",
            SET_MODE_HOLD => "SET_MODE_HOLD",
            LAND => "LAND",
            _ => "?",
        }
    }
}

/// Results of a command ([`VehicleCommandAck::result`]): MAVLink's `MAV_RESULT` values, plus
/// the link's own outcomes from 100 up.
pub mod command_result {
    /// Accepted and executed.
    pub const ACCEPTED: u8 = 0;
    /// Temporarily rejected (for example OFFBOARD without a setpoint stream).
    pub const TEMPORARILY_REJECTED: u8 = 1;
    /// Denied (for example arming checks failed).
    pub const DENIED: u8 = 2;
    /// Not supported by the autopilot.
    pub const UNSUPPORTED: u8 = 3;
    /// Failed while executing.
    pub const FAILED: u8 = 4;
    /// No acknowledgement after every retry.
    pub const TIMEOUT: u8 = 100;
    /// Not sent: the link is lost.
    pub const LINK_LOST: u8 = 101;
    /// OFFBOARD not requested: no setpoint stream to the autopilot.
    pub const NO_SETPOINT_STREAM: u8 = 102;

    /// The result's name (`ACCEPTED`, ...), for reports and logs.
    pub fn name(r: u8) -> &'static str {
        match r {
            ACCEPTED => "ACCEPTED",
            TEMPORARILY_REJECTED => "TEMPORARILY_REJECTED",
            DENIED => "DENIED",
            UNSUPPORTED => "UNSUPPORTED",
            FAILED => "FAILED",
            TIMEOUT => "TIMEOUT",
            LINK_LOST => "LINK_LOST",
            NO_SETPOINT_STREAM => "NO_SETPOINT_STREAM",
            _ => "IN_PROGRESS/OTHER",
        }
    }
}

/// Link states ([`VehicleStatus::link`]).
pub mod link_state {
    /// No link configured (pure simulation without autopilot).
    pub const NONE: u8 = 0;
    /// Heartbeats arrive.
    pub const CONNECTED: u8 = 1;
    /// No heartbeat for more than 1 s.
    pub const LOST: u8 = 2;
}

/// Camera stream states ([`CameraStatus::state`]).
pub mod camera_state {
    /// Opening the device, or not yet delivering.
    pub const STARTING: u8 = 0;
    /// Frames arrive.
    pub const STREAMING: u8 = 1;
    /// The device is open but no frame came for longer than the stall timeout.
    pub const STALLED: u8 = 2;
    /// The device is gone (unplugged, control lost); reopening it periodically.
    pub const DISCONNECTED: u8 = 3;
}

/// Camera back ends ([`CameraStatus::backend`]).
pub mod camera_backend {
    /// The simulator's renderer.
    pub const RENDERER: u8 = 0;
    /// A GenICam camera (USB3 Vision, GigE Vision) through Aravis.
    pub const ARAVIS: u8 = 1;
    /// A Video4Linux2 device.
    pub const V4L2: u8 = 2;
}

pod_struct! {
    /// Health of one camera stream (`m7 fly`), like PX4's `vehicle_status` for a sensor:
    /// counters since the start of the run.
    pub struct CameraStatus: "m7_msgs/CameraStatus" {
        /// `stamp_ns`: time of this status.
        pub header: Header,
        /// Which camera ([`camera_id`]).
        pub camera_id: u32,
        /// Stream state ([`camera_state`]).
        pub state: u8,
        /// Back end ([`camera_backend`]).
        pub backend: u8,
        /// Reserved, always 0.
        pub reserved: u16,
        /// Frames published on the camera's topic `[-]`.
        pub frames: u64,
        /// Frames the device sent that never arrived (gaps in its frame counter) `[-]`.
        pub dropped: u64,
        /// Frames that arrived incomplete or malformed and were skipped `[-]`.
        pub incomplete: u64,
        /// Times the stream stalled (no frame for longer than the stall timeout) `[-]`.
        pub stalls: u32,
        /// Times the device was opened again after it was lost `[-]`.
        pub reconnects: u32,
        /// Stamp of the last published frame (middle of its exposure) `[ns]`; 0 = none yet.
        pub last_frame_ns: u64,
        /// Frames per second published since the previous status `[Hz]`.
        pub rate: f32,
        /// Mean delay from the middle of the exposure to the frame's arrival since the previous
        /// status `[s]`; NaN = no frame.
        pub latency: f32,
    }
}

pod_struct! {
    /// Autopilot and link status.
    pub struct VehicleStatus: "m7_msgs/VehicleStatus" {
        /// `stamp_ns`: time of this status.
        pub header: Header,
        /// Time of the last autopilot heartbeat `[ns]`; 0 = never.
        pub last_heartbeat_ns: u64,
        /// Battery voltage `[V]`; NaN = unknown.
        pub battery_voltage: f32,
        /// Remaining battery fraction in [0, 1] `[-]`; NaN = unknown.
        pub battery_remaining: f32,
        /// 1 = armed, 0 = disarmed.
        pub armed: u8,
        /// Flight mode ([`flight_mode`]).
        pub mode: u8,
        /// Link state ([`link_state`]).
        pub link: u8,
        /// 1 = landed, 0 = in air, 255 = unknown.
        pub landed: u8,
        /// Reserved, always 0.
        pub reserved: u32,
    }
}

pod_struct! {
    /// A command from the mission layer to the autopilot, sent by `mavlink_link` as
    /// COMMAND_LONG with retries.
    pub struct VehicleCommand: "m7_msgs/VehicleCommand" {
        /// `stamp_ns`: time of the request.
        pub header: Header,
        /// What to do ([`vehicle_command`]).
        pub command: u16,
        /// Reserved, always 0.
        pub reserved0: u16,
        /// Caller's id for this request, echoed in [`VehicleCommandAck::request_id`] `[-]`.
        pub request_id: u32,
    }
}

pod_struct! {
    /// The outcome of a [`VehicleCommand`].
    pub struct VehicleCommandAck: "m7_msgs/VehicleCommandAck" {
        /// `stamp_ns`: time the outcome was known.
        pub header: Header,
        /// The command ([`vehicle_command`]).
        pub command: u16,
        /// Result ([`command_result`]).
        pub result: u8,
        /// COMMAND_LONG transmissions used (1 = no retry) `[-]`.
        pub attempts: u8,
        /// The request's [`VehicleCommand::request_id`] `[-]`.
        pub request_id: u32,
    }
}

pod_struct! {
    /// The autopilot's own state estimate (PX4 `vehicle_local_position` and attitude, from
    /// LOCAL_POSITION_NED and ATTITUDE_QUATERNION), converted to m7's frames.
    pub struct VehicleLocalPosition: "m7_msgs/VehicleLocalPosition" {
        /// `stamp_ns`: receive time of the newest part.
        pub header: Header,
        /// Position, world ENU `[m]`.
        pub position: [f32; 3],
        /// Velocity, world ENU `[m/s]`.
        pub velocity: [f32; 3],
        /// Attitude, body FLU → world ENU, `[x, y, z, w]`.
        pub orientation: [f32; 4],
        /// Angular velocity, body FLU `[rad/s]`.
        pub angular_velocity: [f32; 3],
        /// Autopilot boot time of the position part `[ms]`.
        pub time_boot_ms: u32,
    }
}

/// Capacity of [`LogText::text`] `[B]` (MAVLink STATUSTEXT carries at most 50).
pub const MAX_LOG_TEXT: usize = 56;

pod_struct! {
    /// A text message for the operator and the log: the autopilot's STATUSTEXT.
    pub struct LogText: "m7_msgs/LogText" {
        /// `stamp_ns`: receive time.
        pub header: Header,
        /// Severity, MAVLink `MAV_SEVERITY` (0 emergency ... 7 debug) `[-]`.
        pub severity: u8,
        /// Who said it: 0 = the autopilot `[-]`.
        pub source: u8,
        /// Reserved, always 0.
        pub reserved: u16,
        /// Valid bytes in `text` `[B]`.
        pub len: u32,
        /// UTF-8 text, `len` valid, the rest zero.
        pub text: [u8; MAX_LOG_TEXT],
    }
}

impl MavlinkFrame {
    /// A frame carrying `bytes` (cut to [`MAX_MAVLINK_FRAME`]) sent at `stamp_ns`.
    pub fn new(stamp_ns: u64, bytes: &[u8]) -> MavlinkFrame {
        let n = bytes.len().min(MAX_MAVLINK_FRAME);
        let mut f = MavlinkFrame {
            header: Header {
                stamp_ns,
                ..Default::default()
            },
            len: n as u32,
            ..Default::default()
        };
        f.bytes[..n].copy_from_slice(&bytes[..n]);
        f
    }

    /// The valid bytes.
    pub fn data(&self) -> &[u8] {
        &self.bytes[..(self.len as usize).min(MAX_MAVLINK_FRAME)]
    }
}

impl LogText {
    /// A message with `text` cut to [`MAX_LOG_TEXT`] bytes (at a character boundary).
    pub fn new(stamp_ns: u64, severity: u8, source: u8, text: &str) -> LogText {
        let mut end = text.len().min(MAX_LOG_TEXT);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut t = LogText {
            header: Header {
                stamp_ns,
                ..Default::default()
            },
            severity,
            source,
            len: end as u32,
            ..Default::default()
        };
        t.text[..end].copy_from_slice(&text.as_bytes()[..end]);
        t
    }

    /// The text (invalid UTF-8 replaced).
    pub fn as_str(&self) -> std::borrow::Cow<'_, str> {
        String::from_utf8_lossy(&self.text[..(self.len as usize).min(MAX_LOG_TEXT)])
    }
}

/// Capacity of [`MavlinkFrame::bytes`]: one MAVLink 2 frame with signature `[B]`.
pub const MAX_MAVLINK_FRAME: usize = 292;

pod_struct! {
    /// One serialized MAVLink 2 frame, for the in-process link of `m7 sim` (the bytes are
    /// exactly what UDP or a serial port would carry).
    pub struct MavlinkFrame: "m7_msgs/MavlinkFrame" {
        /// `stamp_ns`: send time.
        pub header: Header,
        /// Valid bytes in `bytes` `[B]`.
        pub len: u32,
        /// The frame, `len` valid, the rest zero.
        pub bytes: [u8; MAX_MAVLINK_FRAME],
    }
}

pod_struct! {
    /// Simulator ground truth of the drone.
    pub struct DroneTruth: "m7_msgs/DroneTruth" {
        /// Body origin, world ENU `[m]`.
        pub position: [f32; 3],
        /// Attitude, body FLU → world ENU, `[x, y, z, w]`.
        pub orientation: [f32; 4],
        /// Velocity, world ENU `[m/s]`.
        pub velocity: [f32; 3],
        /// Angular velocity, body FLU `[rad/s]`.
        pub angular_velocity: [f32; 3],
        /// Actual thrust of motors 1–4 (PX4 quad-X order) `[N]`.
        pub motor_thrust: [f32; 4],
    }
}

pod_struct! {
    /// Simulator ground truth of one ground robot.
    pub struct RobotTruth: "m7_msgs/RobotTruth" {
        /// Robot id: targets 0–9, obstacles 10–13 `[-]`.
        pub id: u32,
        /// Robot kind ([`robot_kind`]).
        pub kind: u32,
        /// Plate colour ([`color`]).
        pub color: u32,
        /// Current firmware mode ([`robot_mode`]).
        pub mode: u32,
        /// Centre of the robot at floor level, world ENU `[m]`.
        pub position: [f32; 3],
        /// Heading, world ENU (0 = east, CCW positive) `[rad]`.
        pub heading: f32,
        /// Velocity, world ENU `[m/s]`.
        pub velocity: [f32; 2],
        /// Yaw rate `[rad/s]`.
        pub yaw_rate: f32,
        /// Time inside the current mode `[s]`.
        pub time_in_mode: f32,
        /// Phase of the 20 s reversal timer `[s]` in [0, 20).
        pub timer_phase: f32,
        /// Pole height (obstacles) `[m]`; 0 for targets.
        pub pole_height: f32,
    }
}

pod_struct! {
    /// Simulator ground truth: drone and every robot.
    pub struct Truth: "m7_msgs/Truth" {
        /// `stamp_ns`: simulated time.
        pub header: Header,
        /// Game time since the start signal `[s]`.
        pub game_time: f32,
        /// Valid entries in `robots` `[-]`.
        pub robot_count: u32,
        /// The drone.
        pub drone: DroneTruth,
        /// Robots, `robot_count` valid (removed robots stay with mode LEFT_FIELD).
        pub robots: [RobotTruth; MAX_ROBOTS],
        /// Reserved, always 0.
        pub reserved: u32,
    }
}

/// Game event kinds ([`GameEvent::kind`]).
pub mod event_kind {
    /// A target left over the green edge (scored).
    pub const SCORED: u32 = 1;
    /// A robot left over another edge (lost).
    pub const LOST: u32 = 2;
    /// The drone touched a target's top plate.
    pub const TOP_TOUCH: u32 = 3;
    /// A robot's front bumper was pressed (by the drone: a block).
    pub const BUMPER: u32 = 4;
    /// The drone touched an obstacle or its pole: the run failed.
    pub const CRASH: u32 = 5;
    /// The game time ran out.
    pub const TIME_UP: u32 = 6;
    /// The drone touched a target other than by a top touch or a block (a rules violation).
    pub const VIOLATION: u32 = 7;
}

pod_struct! {
    /// One game event.
    pub struct GameEvent: "m7_msgs/GameEvent" {
        /// Time of the event `[ns]`.
        pub stamp_ns: u64,
        /// Kind ([`event_kind`]).
        pub kind: u32,
        /// Robot involved; `u32::MAX` for none.
        pub robot_id: u32,
        /// Where it happened, world ENU `[m]`.
        pub position: [f32; 2],
    }
}

pod_struct! {
    /// Game events since the previous message, with running totals.
    pub struct Events: "m7_msgs/Events" {
        /// `stamp_ns`: time of publication.
        pub header: Header,
        /// Targets scored over the green edge so far `[-]`.
        pub score: u32,
        /// Robots lost over other edges so far `[-]`.
        pub lost: u32,
        /// Top touches so far `[-]`.
        pub top_touches: u32,
        /// Bumper hits caused by the drone (blocks) so far `[-]`.
        pub blocks: u32,
        /// Drone collisions with obstacles so far `[-]`; any is a failed run.
        pub crashes: u32,
        /// Drone–target contacts the rules do not allow so far (neither a top touch nor a
        /// block: a push with the drone's body, a side or rear contact) `[-]`.
        pub violations: u32,
        /// Reserved, always 0.
        pub reserved: u32,
        /// Valid entries in `events` `[-]`.
        pub count: u32,
        /// New events, `count` valid.
        pub events: [GameEvent; MAX_EVENTS],
    }
}

messages! {
    Clock = "m7_msgs/Clock" v 1,
    Imu = "m7_msgs/Imu" v 1,
    Range = "m7_msgs/Range" v 1,
    Odometry = "m7_msgs/Odometry" v 1,
    GridFix = "m7_msgs/GridFix" v 2,
    Targets = "m7_msgs/Targets" v 1,
    Obstacles = "m7_msgs/Obstacles" v 1,
    Tracks = "m7_msgs/Tracks" v 1,
    Decision = "m7_msgs/Decision" v 2,
    Maneuver = "m7_msgs/Maneuver" v 1,
    Trajectory = "m7_msgs/Trajectory" v 1,
    Setpoint = "m7_msgs/Setpoint" v 1,
    VehicleStatus = "m7_msgs/VehicleStatus" v 1,
    CameraStatus = "m7_msgs/CameraStatus" v 1,
    VehicleCommand = "m7_msgs/VehicleCommand" v 1,
    VehicleCommandAck = "m7_msgs/VehicleCommandAck" v 1,
    VehicleLocalPosition = "m7_msgs/VehicleLocalPosition" v 1,
    MavlinkFrame = "m7_msgs/MavlinkFrame" v 1,
    LogText = "m7_msgs/LogText" v 1,
    Truth = "m7_msgs/Truth" v 1,
    Events = "m7_msgs/Events" v 2,
}

impl FrameHeader {
    /// Bytes per pixel of `pixel_format`, `None` for an unknown format.
    pub fn bytes_per_pixel(&self) -> Option<u32> {
        match self.pixel_format {
            pixel_format::MONO8 => Some(1),
            pixel_format::RGB8 => Some(3),
            _ => None,
        }
    }
    /// The size of the pixel buffer this header describes `[B]`.
    pub fn buffer_len(&self) -> usize {
        self.stride as usize * self.height as usize
    }
    /// The schema text of a camera frame (header layout; the pixels follow as bytes).
    pub fn schema() -> String {
        format!("m7_msgs/Image v1\n{}", layout_of::<FrameHeader>())
    }
}

impl Setpoint {
    /// A setpoint with every field unset (NaN), at `stamp_ns`.
    pub fn unset(stamp_ns: u64) -> Self {
        Setpoint {
            header: Header {
                stamp_ns,
                ..Default::default()
            },
            position: [f32::NAN; 3],
            velocity: [f32::NAN; 3],
            acceleration: [f32::NAN; 3],
            jerk: [f32::NAN; 3],
            yaw: f32::NAN,
            yaw_rate: f32::NAN,
        }
    }
}

/// Helpers for tests and benches.
pub mod testing {
    use crate::Message;

    /// A payload whose every byte is set from `salt` (all bit patterns are valid for `Pod`
    /// types), so a round trip that drops or moves a byte is caught.
    pub fn pattern<T: Message>(salt: u8) -> T {
        let mut v = T::default();
        for (i, b) in bytemuck::bytes_of_mut(&mut v).iter_mut().enumerate() {
            *b = (i as u8).wrapping_mul(31).wrapping_add(salt) ^ ((i >> 8) as u8);
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_has_a_distinct_name_and_a_schema() {
        let mut names: Vec<_> = TOPICS.iter().map(|t| t.name).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), TOPICS.len());
        assert!(Imu::schema().starts_with("m7_msgs/Imu v1\nstruct m7_msgs/Header size=16 align=8"));
        assert!(Truth::schema().contains("robots: [m7_msgs/RobotTruth; 14] @"));
    }

    #[test]
    fn header_is_first_in_every_message() {
        struct V;
        impl TopicVisitor for V {
            fn message<T: Message>(&mut self, _: Topic<T>) {
                let mut v = T::default();
                v.header_mut().stamp_ns = 42;
                v.header_mut().seq = 7;
                let h: Header = bytemuck::pod_read_unaligned(&v.as_bytes()[..16]);
                assert_eq!((h.stamp_ns, h.seq), (42, 7), "{}", T::TYPE_NAME);
            }
            fn image(&mut self, _: ImageTopic) {}
        }
        visit_topics(&mut V);
    }

    #[test]
    fn readme_topic_table_matches_code() {
        let readme = include_str!("../../../README.md");
        assert!(
            readme.contains(&topics::markdown_table()),
            "README.md's topic table is out of date: paste the output of `m7 topics list --table`"
        );
    }
}
