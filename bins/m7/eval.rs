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
    /// Run grid localization on rendered down frames along a flight and score it.
    #[command(name = "grid_loc")]
    GridLoc(crate::grid_eval::GridArgs),
    /// Run the VIO on rendered down frames along a flown flight and score it (drift, ATE, RPE).
    Vio(crate::vio_eval::VioArgs),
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
    /// Where the detections come from: `model` (the detection model of `ukf::eval` on the
    /// truth, no rendering) or `vision` (the cameras rendered along the same sweep, vision on
    /// them, at `vision.rate`; about 1 s of wall time per simulated second on lavapipe).
    #[arg(long, value_enum, default_value_t = Detections::Model)]
    pub detections: Detections,
    /// Score a recorded game's own `tracks` against its `truth` instead (the tracker as it
    /// ran in the stack, under the planner's own flight: `m7 sim --no-render --log F`);
    /// `--seed`, `--duration` and `--detections` do not apply.
    #[arg(long, value_name = "MCAP", conflicts_with_all = ["seed", "duration", "csv"])]
    pub log: Option<PathBuf>,
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// Source of `m7 eval tracking`'s detections.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Detections {
    /// `ukf::eval::DetectionModel` on the truth.
    Model,
    /// `vision` on rendered frames.
    Vision,
}

pub fn run(cmd: EvalCmd) -> Result<()> {
    match cmd {
        EvalCmd::Tracking(a) => tracking(a),
        EvalCmd::Vision(a) => crate::vision_eval::vision(a),
        EvalCmd::GridLoc(a) => crate::grid_eval::grid(a),
        EvalCmd::Vio(a) => crate::vio_eval::vio(a),
    }
}

/// The configuration of `--config-dir` (else the shipped one) with the `--set` overrides.
fn load_config(config: &ConfigArgs) -> Result<Config> {
    let dir = config
        .config_dir
        .clone()
        .unwrap_or_else(config::default_dir);
    Config::load(&dir, &config.overrides)
}

/// What every `m7 eval` command starts from: the configuration, the seeds (`--seed`, else
/// `arena.seed`) and the checked duration (`--duration`, else `default_duration`) `[s]`.
pub(crate) fn setup(
    config: &ConfigArgs,
    seed: &[u64],
    duration: Option<f64>,
    default_duration: impl FnOnce(&Config) -> f64,
) -> Result<(Config, Vec<u64>, f64)> {
    let cfg = load_config(config)?;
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

/// The CSV writer of an `m7 eval` command (`--csv`), its header line written.
pub(crate) fn csv_writer(
    path: &Option<PathBuf>,
    header: &str,
) -> Result<Option<std::io::BufWriter<std::fs::File>>> {
    let Some(p) = path else {
        return Ok(None);
    };
    let f = std::fs::File::create(p)
        .with_context(|| format!("cannot create the CSV file {}", p.display()))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(w, "{header}")?;
    Ok(Some(w))
}

/// Renders the `down` camera (`index` in the renderer's rig, `cam` its entry; `model` with the
/// intrinsics the renderer reports) at a body pose at `t_ns` `[ns]`: the frame's header and
/// its mono8 pixels.
#[allow(clippy::too_many_arguments)]
pub(crate) fn render_down(
    renderer: &mut render::Renderer,
    scene: &render::Scene,
    (index, cam): (usize, &render::RenderCamera),
    model: &camera::CameraModel,
    position: nalgebra::Vector3<f64>,
    attitude: nalgebra::UnitQuaternion<f64>,
    frame: u64,
    t_ns: u64,
) -> Result<(msgs::FrameHeader, Vec<u8>)> {
    let pose = camera::world_from_camera(position, attitude, &cam.model.mount);
    let req = render::Request {
        camera: index,
        start: pose,
        end: pose,
        frame,
    };
    let mut px = Vec::new();
    renderer.render(scene, &[req], false, |f| px = f.pixels.to_vec())?;
    let kk = &model.intrinsics;
    let header = msgs::FrameHeader {
        header: msgs::Header {
            stamp_ns: t_ns,
            ..Default::default()
        },
        camera_id: model.id,
        width: kk.width,
        height: kk.height,
        stride: kk.width,
        pixel_format: msgs::pixel_format::MONO8,
        ..Default::default()
    };
    Ok((header, px))
}

/// Steps `arena` to `t_ns` and returns its truth and the scene at exactly `t_ns` (a frame's
/// instant lies between ticks: the robots are carried to it).
pub(crate) fn scene_at(arena: &mut arena_sim::Arena, t_ns: u64) -> (msgs::Truth, render::Scene) {
    while arena.time_ns() < t_ns {
        arena.step();
    }
    let truth = arena.truth();
    let scene =
        render::Scene::from_truth_at(&truth, (t_ns as f64 - truth.header.stamp_ns as f64) * 1e-9);
    (truth, scene)
}

fn tracking(a: TrackingArgs) -> Result<()> {
    if let Some(path) = &a.log {
        return tracking_log(&a, path);
    }
    let (cfg, seeds, duration) = setup(&a.config, &a.seed, a.duration, |c| c.mission.duration)?;
    // The detection model of issue 6 (documented in `ukf::eval`): the down camera and the four
    // obliques; `m7 sim`'s stand-in detector uses vision's own footprints instead.
    let cameras: Vec<camera::CameraModel> = ["down", "front", "left", "right", "back"]
        .iter()
        .filter_map(|n| cfg.rig.get(n).map(|c| c.model.clone()))
        .collect();
    let dt_ns = (1e9 / cfg.mission.tick_rate).round() as u64;
    let mut csv = csv_writer(
        &a.csv,
        "seed,t,robot,track,in_view,true_x,true_y,true_heading,est_x,est_y,est_heading,position_error,heading_error,position_sigma,mode,heading_scored",
    )?;
    let mut games = Vec::new();
    let mut rig = match a.detections {
        Detections::Vision => Some(crate::vision_eval::VisionRig::new(&cfg)?),
        Detections::Model => None,
    };
    for &seed in &seeds {
        let mut acfg = stack::sim::arena_config(&cfg, dt_ns)?;
        acfg.seed = seed;
        acfg.drone = false;
        let mut arena = arena_sim::Arena::new(acfg);
        let tracker = ukf::tracker::Tracker::new(cfg.mission.tracking.tracker(&cfg.arena), 0.0);
        let mut ev = ukf::eval::Evaluation::new(tracker, cameras.clone(), seed);
        ev.keep_series = csv.is_some();
        let wall = std::time::Instant::now();
        match rig.as_mut() {
            None => ev.run(duration, |t_ns| {
                while arena.time_ns() < t_ns {
                    arena.step();
                }
                Some(arena.truth())
            }),
            Some(rig) => track_on_vision(&cfg, rig, &mut ev, &mut arena, duration)?,
        }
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
        v["detections"] = format!("{:?}", a.detections).to_lowercase().into();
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

/// The sweep of `ev` (level, at its altitude) flown through the rendered arena: at
/// `vision.rate` the cameras are rendered, vision runs on them, and its plates (merged over
/// the colour cameras as the vision stage does) and poles go to the tracker with the
/// footprints the `ukf` stage uses (targets: the colour cameras; obstacles: the stereo pair).
fn track_on_vision(
    cfg: &Config,
    rig: &mut crate::vision_eval::VisionRig,
    ev: &mut ukf::eval::Evaluation,
    arena: &mut arena_sim::Arena,
    duration: f64,
) -> Result<()> {
    use nalgebra::{UnitQuaternion, Vector3};
    use ukf::tracker::{Class, Frame};
    let mut vis = rig.vision(cfg)?;
    let target_fp = ukf::eval::DetectionModel::default()
        .footprint_model(&stack::tracking::detection_cameras(cfg));
    let obstacle_fp = stack::tracking::obstacle_footprint_model(cfg);
    let merge = cfg.vision.merge_radius;
    let frames = (duration * rig.rate).floor() as u64;
    for k in 1..=frames {
        let t_ns = (k as f64 * 1e9 / rig.rate).round() as u64;
        let (truth, scene) = scene_at(arena, t_ns);
        let (p, yaw) = ev.sweep.pose_at(t_ns as f64 * 1e-9);
        let pos = Vector3::new(p.x, p.y, ev.sweep.altitude);
        let att = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        vis.on_pose(vision::pipeline::BodyPose {
            stamp_ns: t_ns,
            position: pos,
            attitude: att,
            velocity: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
        });
        let seen = rig.frame(&mut vis, &scene, k, t_ns, pos, att)?;
        let mut plates = Vec::new();
        let mut poles = Vec::new();
        for s in seen {
            match s.output {
                Some(vision::pipeline::Output::Colour {
                    plates: p,
                    poles: q,
                }) => {
                    let id = rig.cams[s.camera].model.id;
                    plates.extend(p.into_iter().map(|p| (id, p)));
                    poles.extend(q);
                }
                Some(vision::pipeline::Output::Poles(p)) => poles.extend(p),
                _ => {}
            }
        }
        let targets = stack::tracking::detections_of_targets(&vision::pipeline::targets_message(
            t_ns, &plates, merge,
        ));
        let obstacles =
            stack::tracking::detections_of_obstacles(&vision::pipeline::obstacles_message(
                t_ns,
                &vision::pipeline::merge_poles(
                    poles,
                    stack::vision_stage::POLE_MERGE_RADIUS,
                    [pos.x, pos.y],
                ),
            ));
        // False alarms: detections farther than 0.5 m from every robot on the field.
        let robots: Vec<[f64; 2]> = truth
            .robots
            .iter()
            .take(truth.robot_count as usize)
            .map(|r| [r.position[0] as f64, r.position[1] as f64])
            .collect();
        let false_alarms = targets
            .iter()
            .chain(&obstacles)
            .filter(|d| {
                !robots
                    .iter()
                    .any(|r| (r[0] - d.position[0]).hypot(r[1] - d.position[1]) <= 0.5)
            })
            .count();
        let (fp, fo) = (target_fp.at(pos, att), obstacle_fp.at(pos, att));
        let looks = [
            Frame {
                detections: &targets,
                footprint: &fp,
                classes: &[Class::Red, Class::Green],
            },
            Frame {
                detections: &obstacles,
                footprint: &fo,
                classes: &[Class::Obstacle],
            },
        ];
        ev.frame_detected(&truth, &looks, &fp, false_alarms);
    }
    Ok(())
}

/// `m7 eval tracking --log F`: every `tracks` message of a recorded game scored against the
/// newest `truth` at most 20 ms before it, in the target footprint (the `ukf` stage's, at the
/// truth's drone pose); `ukf::eval::RecordedScore` explains the scores.
fn tracking_log(a: &TrackingArgs, path: &std::path::Path) -> Result<()> {
    let cfg = load_config(&a.config)?;
    let reader = log::LogReader::open(path)
        .with_context(|| format!("cannot read the log {}", path.display()))?;
    let truth = reader
        .read_topic(msgs::topics::TRUTH)
        .with_context(|| format!("cannot decode `truth` in {}", path.display()))?;
    let tracks = reader
        .read_topic(msgs::topics::TRACKS)
        .with_context(|| format!("cannot decode `tracks` in {}", path.display()))?;
    if truth.is_empty() {
        bail!(
            "{} has no `truth` topic: only simulated games can be scored (record one with `m7 sim --log`)",
            path.display()
        );
    }
    if tracks.is_empty() {
        bail!(
            "{} has no `tracks` topic: the tracker did not run",
            path.display()
        );
    }
    let model = ukf::eval::DetectionModel::default()
        .footprint_model(&stack::tracking::detection_cameras(&cfg));
    let mut score =
        ukf::eval::RecordedScore::new(cfg.mission.tracking.tracker(&cfg.arena).reacquire_after);
    let mut k = 0;
    let mut skipped = 0u64;
    for m in &tracks {
        let stamp = m.header.stamp_ns;
        while k + 1 < truth.len() && truth[k + 1].header.stamp_ns <= stamp {
            k += 1;
        }
        let tr = &truth[k];
        if tr.header.stamp_ns > stamp || stamp - tr.header.stamp_ns > 20_000_000 {
            skipped += 1;
            continue;
        }
        // The tracks' times onto the truth's game clock.
        let shift = f64::from(tr.game_time) - tr.header.stamp_ns as f64 * 1e-9;
        let mut est = stack::tracking::estimates_of(m);
        for e in &mut est {
            e.last_seen += shift;
        }
        let fp = stack::tracking::footprint(&model, tr.drone.position, tr.drone.orientation);
        score.frame(tr, &est, &fp);
    }
    let r = score.report();
    println!(
        "{}: {} frames ({} without a truth within 20 ms), id swaps {} ({} robot id changes), position RMSE {:.3} m, \
         targets in view with a track {:.3}, obstacle RMSE {:.3} m, coverage (Gaussian 95 %) {:.3} ({} samples)",
        path.display(),
        r.frames,
        skipped,
        r.id_swaps,
        r.robot_id_changes,
        r.position_rmse_m,
        r.in_view_matched,
        r.obstacle_rmse_m,
        r.coverage_95_gaussian,
        r.coverage_samples
    );
    if let Some(p) = &a.summary_json {
        let mut v = serde_json::to_value(&r)?;
        v["log"] = path.display().to_string().into();
        std::fs::write(p, serde_json::to_string_pretty(&v)? + "\n")
            .with_context(|| format!("cannot write the summary {}", p.display()))?;
    }
    Ok(())
}
