//! # m7 vio
//!
//! Monocular visual-inertial odometry on the 150 Hz `down` camera, the autopilot's IMU and the
//! downward rangefinder (the paper's section E, finished and measured), fused with the floor
//! grid's global fixes (`grid_fix`) into the drone's pose (`odometry`).
//!
//! Pure: messages in, odometry out; no threads, no IO. The stage around it is
//! `stack::vio_stage`.
//!
//! - [`ekf`]: the back end, a tangent-space error-state EKF over position, velocity, attitude,
//!   both IMU biases and a clone of the keyframe's pose, propagated by every IMU sample; the
//!   image update is a weighted least-squares pose optimisation (a sequential EKF over the
//!   features, each weighted by its pixel covariance and a Huber weight, gated on its
//!   innovation).
//! - [`frontend`]: Shi–Tomasi corners, and their alignment in each frame against the patch
//!   their first frame saw, warped by the floor's homography (SVO's feature alignment).
//! - [`pipeline`]: what the stage runs. Features are anchored in a keyframe, on the floor
//!   plane (z = 0) where their keyframe ray meets it, so each image update measures the motion
//!   since the keyframe (whose pose is a clone in the filter's state); a depth filter per
//!   feature checks that
//!   prior by triangulation as the view moves, and a feature whose depth disagrees (a
//!   robot's top, a pole) is dropped. The rangefinder fixes the height (metric scale);
//!   gravity the tilt. The VIO runs in its own odometry frame, which drifts; `grid_fix`
//!   estimates the offset of that frame from the arena's (x, y, yaw; ROS REP 105's
//!   `map → odom`), and the published `odometry` is the VIO pose carried by that offset,
//!   slew-limited so a correction never jumps.
//! - [`trajectory`]: drift, ATE and RPE against the truth (`m7 eval vio`), and TUM files for
//!   `evo`.
#![warn(missing_docs)]

pub mod ekf;
pub mod frontend;
pub mod pipeline;
pub mod trajectory;

pub use pipeline::{VioConfig, VioPipeline};

/// What can go wrong building the pipeline.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VioError {
    /// A configuration value out of its range.
    #[error("vio config: {0}")]
    Config(String),
    /// The camera's model cannot be used.
    #[error("vio camera {camera}: {why}")]
    Camera {
        /// Camera name.
        camera: String,
        /// Why.
        why: String,
    },
}
