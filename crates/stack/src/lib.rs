//! # m7 stack
//!
//! The flight stack assembled: the configuration (`assets/*.toml`), the companion graph that
//! runs on the vehicle ([`companion`]), and the three things that can feed it: the simulator
//! ([`sim::SimWorld`], `m7 sim`), the autopilot over MAVLink (`m7 fly`), and a recorded log
//! ([`replay`], `m7 replay`). `m7` (the binary) keeps the command line and the summary.
//!
//! Every stage is a pure core from an algorithm crate plus a thin adapter here
//! ([`traj_stage::TrajStage`] around `traj::stream::Streamer`, [`tracking::UkfStage`] around
//! `ukf::tracker::Tracker`, [`demo::DemoStage`] around [`demo::DemoFlight`]), so tests, replay
//! and the Python bindings drive the same functions the vehicle runs; [`mission_stage`] around
//! `mission::Mission`, which decides with the `mdp` planner.

pub mod camera_stage;
pub mod cameras;
pub mod companion;
pub mod config;
pub mod demo;
pub mod grid_stage;
pub mod mission_stage;
pub mod replay;
pub mod sim;
pub mod tracking;
pub mod traj_stage;
pub mod vio_stage;
pub mod vision_stage;

pub use companion::{AutopilotLink, boundary_inputs, companion};
pub use config::Config;
