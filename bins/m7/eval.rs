//! `m7 eval tracking`: the tracker on simulated games, scored against the truth (issue 6);
//! `m7 eval vision` is in `vision_eval`.
//! The simulator runs headless (no drone body, no renderer); detections come from the
//! documented detection model of `ukf::eval` along a fixed sweep.

use crate::ConfigArgs;
use crate::config::{self, Config};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use std::io::Write;
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum EvalCmd {
    /// Track every robot from simulated detections and score the tracks against the truth.
    Tracking(TrackingArgs),
    /// Run vision on rendered frames along a camera path and score it against the truth.
    Vision(crate::vision_eval::VisionArgs),
}

#[derive(Args, Debug)]
pub struct TrackingArgs {
    /// Seeds to play, e.g. `--seed 1` or `--seed 1,2,3` [default: arena.seed].
    #[arg(long, value_delimiter = ',')]
    pub seed: Vec<u64>,
    /// Game length in seconds [default: mission.duration].
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Write the scores as JSON here (one game: its scores; several: the mean of each score
    /// at the top level and every game under `games`).
    #[arg(long, value_name = "PATH")]
    pub summary_json: Option<PathBuf>,
    /// Write the error series (every robot, every frame) as CSV here.
    #[arg(long, value_name = "PATH")]
    pub csv: Option<PathBuf>,
    #[command(flatten)]
    pub config: ConfigArgs,
}

pub fn run(cmd: EvalCmd) -> Result<()> {
    match cmd {
        EvalCmd::Tracking(a) => tracking(a),
        EvalCmd::Vision(a) => crate::vision_eval::vision(a),
    }
}

/// What every `m7 eval` command starts from: the configuration, the seeds (`--seed`, else
/// `arena.seed`) and the checked duration (`--duration`, else `default_duration`) `[s]`.
pub(crate) fn setup(
    config: &ConfigArgs,
    seed: &[u64],
    duration: Option<f64>,
    default_duration: impl FnOnce(&Config) -> f64,
) -> Result<(Config, Vec<u64>, f64)> {
    let dir = config
        .config_dir
        .clone()
        .unwrap_or_else(config::default_dir);
    let cfg = Config::load(&dir, &config.overrides)?;
    let duration = duration.unwrap_or_else(|| default_duration(&cfg));
    if !(duration.is_finite() && duration > 0.0) {
        bail!("--duration must be a positive number of seconds, got {duration}");
    }
    let seeds = if seed.is_empty() {
        vec![cfg.arena.seed]
    } else {
        seed.to_vec()
    };
    Ok((cfg, seeds, duration))
}

fn tracking(a: TrackingArgs) -> Result<()> {
    let (cfg, seeds, duration) = setup(&a.config, &a.seed, a.duration, |c| c.mission.duration)?;
    // The detection model of issue 6 (documented in `ukf::eval`): the down camera and the four
    // obliques; `m7 sim`'s stand-in detector uses vision's own footprints instead.
    let cameras: Vec<camera::CameraModel> = ["down", "front", "left", "right", "back"]
        .iter()
        .filter_map(|n| cfg.rig.get(n).map(|c| c.model.clone()))
        .collect();
    let dt_ns = (1e9 / cfg.mission.tick_rate).round() as u64;
    let mut csv = match &a.csv {
        Some(p) => {
            let f = std::fs::File::create(p)
                .with_context(|| format!("cannot create the CSV file {}", p.display()))?;
            let mut w = std::io::BufWriter::new(f);
            writeln!(
                w,
                "seed,t,robot,track,in_view,true_x,true_y,true_heading,est_x,est_y,est_heading,position_error,heading_error,position_sigma,mode,heading_scored"
            )?;
            Some(w)
        }
        None => None,
    };
    let mut games = Vec::new();
    for &seed in &seeds {
        let mut acfg = stack::sim::arena_config(&cfg, dt_ns)?;
        acfg.seed = seed;
        acfg.drone = false;
        let mut arena = arena_sim::Arena::new(acfg);
        let tracker = ukf::tracker::Tracker::new(cfg.mission.tracking.tracker(&cfg.arena), 0.0);
        let mut ev = ukf::eval::Evaluation::new(tracker, cameras.clone(), seed);
        ev.keep_series = csv.is_some();
        let wall = std::time::Instant::now();
        ev.run(duration, |t_ns| {
            while arena.time_ns() < t_ns {
                arena.step();
            }
            Some(arena.truth())
        });
        let wall = wall.elapsed().as_secs_f64();
        let s = arena.score();
        let r = ev.report((s.over_green, s.lost));
        println!(
            "seed {seed}: position RMSE {:.3} m, heading RMSE {:.1} deg ({:.1} by track age), reversal spike {:.2} (worst {:.2}), \
             timer phase error {:.3} s, coverage {:.3} ({} samples; {:.3}/{:.3}/{:.3} at <2/2-5/5-10 s), id swaps {} ({} robot id changes), obstacle RMSE {:.3} m ({:.1} s wall)",
            r.position_rmse_m,
            r.heading_rmse_deg,
            r.heading_rmse_track_age_deg,
            r.reversal_spike_ratio,
            r.reversal_spike_ratio_worst,
            r.timer_phase_error_s,
            r.coverage_95,
            r.coverage_samples,
            r.coverage_95_by_horizon[0],
            r.coverage_95_by_horizon[1],
            r.coverage_95_by_horizon[2],
            r.id_swaps,
            r.robot_id_changes,
            r.obstacle_rmse_m,
            wall
        );
        if let Some(w) = &mut csv {
            for row in &ev.series {
                writeln!(
                    w,
                    "{seed},{:.4},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{},{}",
                    row.t,
                    row.robot,
                    if row.track == u32::MAX {
                        -1
                    } else {
                        row.track as i64
                    },
                    row.in_view as u8,
                    row.truth[0],
                    row.truth[1],
                    row.truth[2],
                    row.estimate[0],
                    row.estimate[1],
                    row.estimate[2],
                    row.position_error,
                    row.heading_error,
                    row.position_sigma,
                    row.mode,
                    row.heading_scored as u8
                )?;
            }
        }
        let mut v = serde_json::to_value(&r)?;
        v["seed"] = seed.into();
        v["wall_seconds"] = wall.into();
        games.push(v);
    }
    if let Some(w) = &mut csv {
        w.flush()?;
    }
    if let Some(p) = &a.summary_json {
        let out = if games.len() == 1 {
            games.pop().unwrap_or_default()
        } else {
            let mut top = serde_json::Map::new();
            if let Some(first) = games.first().and_then(|g| g.as_object()) {
                for k in first.keys() {
                    let vals: Vec<f64> = games.iter().filter_map(|g| g[k].as_f64()).collect();
                    if k != "seed" && vals.len() == games.len() {
                        top.insert(
                            k.clone(),
                            (vals.iter().sum::<f64>() / vals.len() as f64).into(),
                        );
                    }
                }
            }
            top.insert("seeds".into(), seeds.clone().into());
            top.insert("games".into(), games.into());
            serde_json::Value::Object(top)
        };
        std::fs::write(p, serde_json::to_string_pretty(&out)? + "\n")
            .with_context(|| format!("cannot write the summary {}", p.display()))?;
    }
    Ok(())
}
