//! `m7`: the IARC Mission 7 flight stack, one binary.
//!
//! `m7` (or `m7 sim`) runs a simulated mission; `m7 fly` runs on the companion computer;
//! `m7 replay`, `m7 info` work on MCAP logs; `m7 topics` attaches to a running stack.

mod cameras_cmd;
mod campaign;
mod eval;
mod grid_eval;
mod tools;
mod vio_eval;
mod vision_eval;

use m7::{ConfigArgs, RunArgs, run, sim, traj_cmd};
use stack::config;

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(name = "m7", version, about = "IARC Mission 7 autonomous aerial herding stack", long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Options of `sim`, when no subcommand is given.
    #[command(flatten)]
    sim: RunArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a simulated mission (the default).
    Sim(RunArgs),
    /// Fly from the companion computer: the stack against PX4 (or `m7 sitl`) over MAVLink.
    Fly {
        /// Autopilot link, e.g. udp://:14540 or serial:///dev/ttyTHS1:921600
        /// [default: mavlink.toml's fly_url].
        #[arg(long, value_name = "URL")]
        mavlink: Option<String>,
        #[command(flatten)]
        run: RunArgs,
    },
    /// The simulated world and autopilot alone, in real time on PX4 SITL's UDP ports
    /// (onboard 14580 -> 14540, ground station 18570 -> 14550), for `m7 fly`, MAVSDK,
    /// pymavlink or QGroundControl.
    Sitl(RunArgs),
    /// Re-run the stack on the inputs recorded in a log (replay profile) and write a new log.
    Replay {
        /// The log to replay.
        log_file: PathBuf,
        #[command(flatten)]
        run: RunArgs,
    },
    /// Describe a log: channels, counts, duration, profile.
    Info {
        /// The log.
        log_file: PathBuf,
        /// Print as JSON.
        #[arg(long)]
        json: bool,
        /// Also print each channel's schema text.
        #[arg(long)]
        schemas: bool,
    },
    /// The vehicle's real cameras: `list` what is attached, `test` the configured ones.
    Cameras {
        #[command(subcommand)]
        cmd: cameras_cmd::CamerasCmd,
    },
    /// Attach to a running stack's topics.
    Topics {
        #[command(subcommand)]
        cmd: TopicsCmd,
    },
    /// Evaluate a part of the stack on simulated games (`m7 eval tracking --seed N`).
    Eval {
        #[command(subcommand)]
        cmd: eval::EvalCmd,
    },
    /// Plan a minimum-time trajectory through waypoints and print its duration, the solve
    /// time and the motor forces (`m7 traj --waypoints "x,y,z; x,y,z"`).
    Traj(traj_cmd::TrajArgs),
    /// Play one truth-only game per seed (child `m7 sim` processes, several at a time) and
    /// aggregate them: mean targets over green with its 95 % CI, crashes, violations, the
    /// herding curve (`m7 campaign --seeds 1-20 --summary-json campaign.json`).
    Campaign(campaign::CampaignArgs),
    /// Show the configuration.
    Config {
        /// Print the merged configuration (files + --set) as TOML.
        #[arg(long)]
        print: bool,
        #[command(flatten)]
        config: ConfigArgs,
    },
}

#[derive(Subcommand, Debug)]
pub enum TopicsCmd {
    /// List the topics of a running instance (or, with --table, every topic m7 defines).
    List {
        #[arg(long)]
        instance: Option<String>,
        /// Print the static topic table (Markdown) instead.
        #[arg(long)]
        table: bool,
    },
    /// Print messages of a topic as they arrive.
    Echo {
        topic: String,
        #[arg(long)]
        instance: Option<String>,
        /// Exit after this many messages.
        #[arg(long)]
        count: Option<u64>,
        /// Give up after this many seconds without completing.
        #[arg(long)]
        timeout: Option<f64>,
    },
    /// Measure a topic's rate.
    Hz {
        topic: String,
        #[arg(long)]
        instance: Option<String>,
        /// Measure for this many seconds, then exit.
        #[arg(long)]
        duration: Option<f64>,
    },
}

fn init_tracing() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_env("M7_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

fn main() -> std::process::ExitCode {
    init_tracing();
    bus::set_iceoryx2_log_level(iceoryx2_level());
    let cli = Cli::parse();
    match dispatch(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn iceoryx2_level() -> bus::LogLevel {
    match std::env::var("M7_IOX2_LOG").as_deref() {
        Ok("debug") => bus::LogLevel::Debug,
        Ok("info") => bus::LogLevel::Info,
        Ok("warn") => bus::LogLevel::Warn,
        _ => bus::LogLevel::Error,
    }
}

fn dispatch(cli: Cli) -> Result<()> {
    match cli.command {
        None => sim::sim(cli.sim),
        Some(Command::Sim(args)) => sim::sim(args),
        Some(Command::Fly { mavlink, run }) => sim::fly(mavlink, run),
        Some(Command::Sitl(args)) => sim::sitl(args),
        Some(Command::Replay { log_file, run }) => run::replay(&log_file, run),
        Some(Command::Info {
            log_file,
            json,
            schemas,
        }) => tools::info(&log_file, json, schemas),
        Some(Command::Topics { cmd }) => tools::topics(cmd),
        Some(Command::Cameras { cmd }) => cameras_cmd::run(cmd),
        Some(Command::Eval { cmd }) => eval::run(cmd),
        Some(Command::Traj(a)) => traj_cmd::run(a),
        Some(Command::Campaign(a)) => campaign::run(a),
        Some(Command::Config { print, config }) => {
            let dir = config
                .config_dir
                .clone()
                .unwrap_or_else(config::default_dir);
            let cfg = config::Config::load(&dir, &config.overrides)?;
            if print {
                print!("{}", cfg.to_toml()?);
            } else {
                println!(
                    "configuration in {} is valid (use --print to show it)",
                    dir.display()
                );
            }
            Ok(())
        }
    }
}
