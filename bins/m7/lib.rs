//! The `m7` binary's runs as a library: `m7 sim`'s game ([`sim::game`]), `m7 fly`, `m7 sitl`
//! `m7 replay` and `m7 traj`'s planning, with the options they share. The binary (`bins/m7/main.rs`) parses the
//! command line into these; the Python bindings (`crates/py`) call [`sim::game`] in-process.

pub mod run;
pub mod sim;
pub mod traj_cmd;

use clap::Args;
use std::path::PathBuf;

/// Where the configuration comes from and what overrides it.
#[derive(Args, Debug, Clone, Default)]
pub struct ConfigArgs {
    /// Folder with arena.toml, vehicle.toml, cameras.toml, mission.toml [default: ./assets].
    #[arg(long, global = true, value_name = "DIR")]
    pub config_dir: Option<PathBuf>,
    /// Override a config value: FILE.KEY=VALUE (e.g. --set arena.seed=3). Repeatable.
    #[arg(long = "set", global = true, value_name = "FILE.KEY=VALUE")]
    pub overrides: Vec<String>,
}

/// The options of a run (`m7 sim`, `fly`, `sitl`, `replay`).
#[derive(Args, Debug, Clone, Default)]
pub struct RunArgs {
    /// MCAP log file [default: runs/<time>-seed<seed>.mcap].
    #[arg(long, value_name = "PATH")]
    pub log: Option<PathBuf>,
    /// Write a machine-readable end-of-run summary (JSON) here.
    #[arg(long, value_name = "PATH")]
    pub summary_json: Option<PathBuf>,
    /// Bus instance id; topics are m7/<instance>/<topic> [default: m7-<pid>].
    #[arg(long)]
    pub instance: Option<String>,
    /// Free-running instead of lockstep (not reproducible; paced to wall-clock time).
    #[arg(long)]
    pub realtime: bool,
    /// Seed of the run (same as --set arena.seed=N).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Game length in seconds (same as --set mission.duration=S).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Do not render camera frames (the fast truth-only path; same as --set cameras.render.enabled=false).
    #[arg(long)]
    pub no_render: bool,
    /// Perfect information: the planner gets the simulator's truth as `tracks` (the upper
    /// bound; same as --set mission.tracking.perfect_info=true).
    #[arg(long)]
    pub perfect_info: bool,
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Print nothing at the end (the Python bindings' games; not a command-line flag).
    #[arg(skip)]
    pub quiet: bool,
}
