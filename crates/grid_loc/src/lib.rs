//! # m7 grid_loc
//!
//! Global position from the floor grid (the paper's section I, done as a model fit): the only
//! absolute reference in the arena is the floor, white lines every metre, a red edge line at
//! y = 0 and a green one at y = 20 (both darker than the floor in the mono `down` camera).
//!
//! Pure: a `down` frame, the camera model, a prior body pose and the height in; a fix (x, y,
//! yaw, height with a covariance) or the reason there is none out. No threads, no IO; the
//! stage around it is `stack::grid_stage`.
//!
//! 1. [`lines`]: line evidence. Every `scan_step`-th row and column is scanned for ridges (a
//!    pixel brighter than both samples `k` pixels away, `k` from the line width the height
//!    predicts) and, separately, valleys (the red and green edge lines); each run gives one
//!    sub-pixel point (its contrast-weighted centre).
//! 2. [`fit`]: the points go through the lens model (a per-pixel ray table) onto the floor
//!    from the prior camera pose, and a robust point-to-line ICP over (δx, δy, δyaw, δscale)
//!    aligns them to the known grid: each point's residual is its distance to the nearest
//!    line of its family (x = i or y = j), weighted by its pixel noise at its range (the
//!    reprojection error, in metres on the floor), Huber-weighted, re-associated every
//!    iteration. The height (scale) has the rangefinder's prior.
//! 3. The 1 m ambiguity: the fit converges to the alignment nearest the prior, so a fix is
//!    only as good as the prior's cell. A correction larger than `max_correction` means the
//!    prior could belong to the neighbouring cell: no fix ([`NoFix::Ambiguous`]), the filter
//!    widens instead. A valley line seen (the red or green edge) fixes the cell in y
//!    absolutely: the fit moves to the nearest edge's cell ([`Fix::edge`]).
//!
//! [`eval`] scores fixes against the truth (`m7 eval grid_loc`); [`filter`] fuses fixes with
//! an IMU-driven prediction until `vio` exists.
#![warn(missing_docs)]

pub mod eval;
pub mod filter;
pub mod fit;
pub mod lines;
pub mod pipeline;

pub use fit::{Fix, GridConfig, GridLocator, NoFix, Prior};

/// What can go wrong building a locator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridLocError {
    /// A configuration value out of its range.
    #[error("grid_loc config: {0}")]
    Config(String),
    /// The camera's model cannot be used (no ray through its centre, a zero size).
    #[error("grid_loc camera {camera}: {why}")]
    Camera {
        /// Camera name.
        camera: String,
        /// Why.
        why: String,
    },
}
