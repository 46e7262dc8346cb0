//! # ukf: tracking the ground robots (issue 6)
//!
//! So far the filter core only ([`unscented`]): the scaled unscented transform (van der Merwe's
//! sigma points) and an unscented Kalman filter over nalgebra, with angle-aware means and
//! residuals and a clear error, plus a documented repair, when a covariance stops being
//! positive definite. Cross-checked against `filterpy` to 1e-9 (`tests/filterpy.rs`).
//! [`assign`]: global nearest-neighbour association (Kuhn–Munkres under a χ² gate).
//!
//! Not yet: the robot models (target firmware modes, the shared 20 s timer phase, obstacles),
//! the Gaussian mixture over the firmware's branches, track management, the `ukf` stage and the
//! evaluation command. They are issue 6's remaining work.
#![warn(missing_docs)]

pub mod assign;
pub mod unscented;

pub use unscented::{
    MerweScaled, Ukf, UkfError, UpdatePoints, repair_covariance, unscented_transform, wrap_angle,
};
