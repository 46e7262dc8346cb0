//! # ukf: tracking the ground robots (issue 6)
//!
//! So far the filter core only ([`unscented`]): the scaled unscented transform (van der Merwe's
//! sigma points) and an unscented Kalman filter over nalgebra, with angle-aware means and
//! residuals and a clear error, plus a documented repair, when a covariance stops being
//! positive definite. Cross-checked against `filterpy` to 1e-9 (`tests/filterpy.rs`).
//! [`assign`]: global nearest-neighbour association (Kuhn–Munkres under a χ² gate).
//! [`target`]: a target's firmware motion and its prediction over a horizon as a mixture
//! split at the firmware's branch points (the 20 s reversal).
//!
//! Not yet: bumps and top touches as branches, obstacles, the joint estimate of the shared
//! timer phase, track management, the `ukf` stage and the evaluation command. They are issue 6's remaining work.
#![warn(missing_docs)]

pub mod assign;
pub mod target;
pub mod unscented;

pub use unscented::{
    MerweScaled, Ukf, UkfError, UpdatePoints, repair_covariance, unscented_transform, wrap_angle,
};
