//! # arena_sim: the IARC Mission 7 world
//!
//! - [`firmware`]: the ground robots' firmware at the wheel level (`firmware` and `paper`
//!   profiles); [`layout`]: their start positions.
//! - [`world`]: the rapier world — robots that push each other, bumpers from contact normals,
//!   removal and scoring at the edges, the quadrotor ([`vehicle`]: lagged X-frame motors,
//!   drag), top touches, blocks, crashes, the IMU and the rangefinder ([`sensors`]), `truth`
//!   and `events`.
//! - [`autopilot`] and [`control`]: a PX4-like simulated autopilot speaking MAVLink (modes,
//!   arming checks, failsafes, telemetry) with a cascaded controller in PX4's structure; it
//!   acts on the simulator's truth (`estimator = "truth"`) or on [`estimator`], an EKF2-like
//!   error-state Kalman filter fusing the IMU, external vision and the rangefinder.
//!
//! Not yet (issue 3 stays open): 1000× real time (the physics runs at about 600×).
#![warn(missing_docs)]

pub mod autopilot;
pub mod control;
pub mod estimator;
pub mod firmware;
pub mod layout;
pub mod params;
pub mod sensors;
pub mod vehicle;
pub mod world;

pub use autopilot::{Autopilot, AutopilotParams, LinkKind};
pub use firmware::{
    ObstacleFirmware, Pose2, Profile, Switches, TargetFirmware, TargetMode, WheelSpeeds, drive,
};
pub use world::{Arena, ArenaConfig, Score, TickOutput};

/// A per-robot random generator derived from the run's seed (independent streams per robot,
/// so adding a robot does not change the others' noise).
pub fn robot_rng(seed: u64, robot_id: u32) -> rand_pcg::Pcg64Mcg {
    // SplitMix64 of (seed, id) gives well-spread 128-bit seeds.
    let mut z = seed ^ (u64::from(robot_id).wrapping_add(1)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let mut next = || {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut x = z;
        x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        x ^ (x >> 31)
    };
    let s = (u128::from(next()) << 64) | u128::from(next());
    rand_pcg::Pcg64Mcg::new(s | 1)
}
