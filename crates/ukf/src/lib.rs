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
//! [`tracker`]: the multi-robot tracker — per target a Gaussian mixture over
//! `[x, y, heading]` with firmware modes that branches where the firmware does (reversals at
//! the shared phase, unexplained spins, known drone events, predicted contacts), at most 8
//! components; obstacles on their circle; GNN association on mixture likelihoods; spawn,
//! confirm, re-identify, retire with fate; `predict_ahead` for the planner.
//! [`footprint`]: what the cameras see on the floor. [`eval`]: the documented detection model
//! and the scores of `m7 eval tracking`.
//!
//! Not yet (issue 6 stays open): the heading (10.3° RMSE against ≤ 10°), identity-swap (≈ 73
//! per game against ≤ 1) and coverage (0.83–0.91 against 0.90–0.99) targets; robot-robot
//! contacts enter only as a bump hazard. The bus stage is in the binary (`bins/m7/tracking.rs`).
#![warn(missing_docs)]

pub mod assign;
pub mod contact;
pub mod eval;
pub mod footprint;
pub mod obstacle;
pub mod phase;
pub mod target;
pub mod tracker;
pub mod unscented;

pub use unscented::{
    MerweScaled, Ukf, UkfError, UpdatePoints, repair_covariance, unscented_transform, wrap_angle,
};
