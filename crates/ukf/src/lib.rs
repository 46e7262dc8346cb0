//! # ukf: tracking the ground robots (issue 6)
//!
//! So far the filter core only ([`unscented`]): the scaled unscented transform (van der Merwe's
//! sigma points) and an unscented Kalman filter over nalgebra, with angle-aware means and
//! residuals and a clear error, plus a documented repair, when a covariance stops being
//! positive definite. Cross-checked against `filterpy` to 1e-9 (`tests/filterpy.rs`).
//! [`assign`]: global nearest-neighbour association (Kuhn–Munkres under a χ² gate).
//! [`target`]: a target's firmware motion and its prediction over a horizon as a mixture
//! split at the firmware's branch points (the 20 s reversal). [`phase`]: the shared 20 s timer
//! phase estimated jointly from every target's observed reversals, bump spins gated out.
//! [`obstacle`]: an obstacle on its circle (angle, radius, speed), a UKF on position detections.
//!
//! Not yet: bumps and top touches as branches, detecting spin starts in tracks (the
//! phase estimator takes their times), track management, the `ukf` stage and the evaluation command. They are issue 6's remaining work.
#![warn(missing_docs)]

pub mod assign;
pub mod obstacle;
pub mod phase;
pub mod target;
pub mod unscented;

pub use unscented::{
    MerweScaled, Ukf, UkfError, UpdatePoints, repair_covariance, unscented_transform, wrap_angle,
};
