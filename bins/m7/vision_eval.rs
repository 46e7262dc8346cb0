//! `m7 eval vision`: vision on rendered frames, scored against the renderer's per-pixel ids
//! and the simulator's positions (issue 19).
//!
//! The flight is a fixed camera path (the simulated drone stays on its pad, as in
//! `m7 eval tracking`): `ukf::eval::Sweep`'s lawnmower through the field, its altitude
//! swinging between 0.8 and 3.2 m (23 s period), rolling ±6° (7 s) and pitching ±5° (5.3 s),
//! its yaw along the path plus ±30° (11 s). At each frame time of `vision.rate` (30 Hz when
//! 0) the colour cameras of `vision.toml` and the stereo pair are rendered with their ids,
//! from the truth at that instant; the pipeline (`vision::pipeline::Vision`, what the stage
//! runs) gets the true pose, and `vision::eval::Scorer` scores its output. `M7_EVAL_DEBUG=1`
//! prints every false pole with the body's position and the truth poles of its pair.

use crate::ConfigArgs;
use anyhow::{Context, Result};
use clap::Args;
use nalgebra::{UnitQuaternion, Vector3};
use render::{Request, Scene};
use serde_json::{Value, json};
use std::io::Write;
use std::path::{Path, PathBuf};
use vision::eval::{RANGE_BINS, Scored, Scorer, TruthPlate};
use vision::pipeline::{BodyPose, Output, Vision};

#[derive(Args, Debug)]
pub struct VisionArgs {
    /// Seeds to play, e.g. `--seed 1` or `--seed 1,2,3` [default: arena.seed].
    #[arg(long, value_delimiter = ',')]
    pub seed: Vec<u64>,
    /// Flight length in seconds [default: 20].
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Write the scores as JSON here (all seeds pooled at the top level, each under `games`).
    #[arg(long, value_name = "PATH")]
    pub summary_json: Option<PathBuf>,
    /// Write one row per truth object and frame (and per false alarm) as CSV here.
    #[arg(long, value_name = "PATH")]
    pub csv: Option<PathBuf>,
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// The camera path's body pose at `t` `[s]`: position world ENU `[m]` and attitude.
fn flight(t: f64) -> (Vector3<f64>, UnitQuaternion<f64>) {
    use std::f64::consts::TAU;
    let (p, yaw) = ukf::eval::Sweep::default().pose_at(t);
    let z = 2.0 + 1.2 * (TAU * t / 23.0).sin();
    let roll = 6f64.to_radians() * (TAU * t / 7.0).sin();
    let pitch = 5f64.to_radians() * (TAU * t / 5.3 + 1.0).sin();
    let yaw = yaw + 30f64.to_radians() * (TAU * t / 11.0).sin();
    (
        Vector3::new(p.x, p.y, z),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

fn figures_json(s: &Scorer) -> Value {
    let p = s.figures("plate", None, None);
    let o = s.figures("pole", None, None);
    let q = s.figures("oblique_pole", None, None);
    let m = s.figures("merged_pole", None, None);
    let b = s.figures("other_pole", None, None);
    let mut cams = serde_json::Map::new();
    let mut names: Vec<&str> = s.plate_frames.iter().map(|(c, _)| c.as_str()).collect();
    names.sort();
    for c in names {
        let f = s.figures("plate", Some(c), None);
        cams.insert(
            c.to_string(),
            json!({"frames": f.frames, "precision": f.precision, "recall": f.recall,
                   "recall_count": f.recall_count, "error_median_m": f.error_median,
                   "error_p95_m": f.error_p95, "false_alarms_per_frame": f.false_alarms_per_frame}),
        );
    }
    let mut bins = Vec::new();
    let mut lo = 0.0;
    for hi in RANGE_BINS {
        let f = s.figures("plate", None, Some((lo, hi)));
        let g = s.figures("pole", None, Some((lo, hi)));
        bins.push(
            json!({"from_m": lo, "to_m": if hi.is_finite() { json!(hi) } else { json!(null) },
            "plate_recall": f.recall, "plate_recall_count": f.recall_count,
            "plate_error_median_m": f.error_median, "plate_error_p95_m": f.error_p95,
            "obstacle_recall": g.recall, "obstacle_recall_count": g.recall_count,
            "obstacle_error_median_m": g.error_median}),
        );
        lo = hi;
    }
    let nan = |v: f64| if v.is_finite() { json!(v) } else { json!(null) };
    json!({
        "plate_precision": nan(p.precision),
        "plate_recall": nan(p.recall),
        "plate_recall_count": p.recall_count,
        "plate_detections": p.detections,
        "plate_position_error_median_m": nan(p.error_median),
        "plate_position_error_p95_m": nan(p.error_p95),
        "false_alarms_per_frame": nan(p.false_alarms_per_frame),
        "colour_frames": p.frames,
        "obstacle_precision": nan(o.precision),
        "obstacle_recall": nan(o.recall),
        "obstacle_recall_count": o.recall_count,
        "obstacle_detections": o.detections,
        "obstacle_missed_inside_3m": o.missed_inside_3m,
        "obstacle_position_error_median_m": nan(o.error_median),
        "obstacle_position_error_p95_m": nan(o.error_p95),
        "obstacle_false_alarms_per_pair": nan(o.false_alarms_per_frame),
        "stereo_pairs": o.frames,
        "oblique_obstacle_precision": nan(q.precision),
        "oblique_obstacle_recall": nan(q.recall),
        "oblique_obstacle_recall_count": q.recall_count,
        "oblique_obstacle_detections": q.detections,
        "oblique_obstacle_missed_inside_3m": q.missed_inside_3m,
        "oblique_obstacle_position_error_median_m": nan(q.error_median),
        "oblique_obstacle_position_error_p95_m": nan(q.error_p95),
        "oblique_obstacle_false_alarms_per_frame": nan(q.false_alarms_per_frame),
        "published_obstacle_recall": nan(m.recall),
        "published_obstacle_missed_inside_3m": m.missed_inside_3m,
        "stereobm_obstacle_precision": nan(b.precision),
        "stereobm_obstacle_recall": nan(b.recall),
        "stereobm_obstacle_missed_inside_3m": (b.recall_count > 0).then_some(b.missed_inside_3m),
        "stereobm_obstacle_position_error_median_m": nan(b.error_median),
        "per_camera": cams,
        "per_distance": bins,
    })
}

pub fn vision(a: VisionArgs) -> Result<()> {
    let (cfg, seeds, duration) = crate::eval::setup(&a.config, &a.seed, a.duration, |_| 20.0)?;
    let mut csv = crate::eval::csv_writer(
        &a.csv,
        "seed,t,camera,kind,robot,range_m,visible,pixels,in_recall,detected,error_m,det_x,det_y",
    )?;
    let mut rig = VisionRig::new(&cfg)?;
    let rate = rig.rate;
    let dt_ns = (1e9 / cfg.mission.tick_rate).round() as u64;
    let mut pooled = Scorer::default();
    let mut games = Vec::new();
    // Side by side with OpenCV's StereoBM (`python/scripts/stereobm_poles.py`):
    // `M7_EVAL_PAIRS=DIR` writes every pair's rectified eyes there; `M7_EVAL_DISPARITY=DIR`
    // reads StereoBM's disparity of each pair from there and scores m7's points and clusters
    // on it beside the pair's own.
    let pairs_dir = std::env::var_os("M7_EVAL_PAIRS").map(PathBuf::from);
    let mut other = match (std::env::var_os("M7_EVAL_DISPARITY"), &rig.stereo_models) {
        (Some(dir), Some((l, r))) => Some((
            PathBuf::from(dir),
            vision::stereo::StereoMatcher::new(l, r, cfg.vision.stereo).context("vision.toml")?,
        )),
        _ => None,
    };
    for &seed in &seeds {
        let mut vis = rig.vision(&cfg)?;
        let debug = std::env::var_os("M7_EVAL_DEBUG").is_some();
        vis.explain(debug);
        let mut acfg = stack::sim::arena_config(&cfg, dt_ns)?;
        acfg.seed = seed;
        acfg.drone = false;
        let mut arena = arena_sim::Arena::new(acfg);
        let mut scorer = Scorer::default();
        let wall = std::time::Instant::now();
        let frames = (duration * rate).floor() as u64;
        for k in 1..=frames {
            let t_ns = (k as f64 * 1e9 / rate).round() as u64;
            let (_, scene) = crate::eval::scene_at(&mut arena, t_ns);
            let t = t_ns as f64 * 1e-9;
            let (pos, att) = flight(t);
            vis.on_pose(BodyPose {
                stamp_ns: t_ns,
                position: pos,
                attitude: att,
                velocity: Vector3::zeros(),
                angular_velocity: Vector3::zeros(),
            });
            let outs = rig.frame(&mut vis, &scene, k, t_ns, pos, att)?;
            for Seen {
                camera: ci,
                output: out,
                ids,
                pose,
            } in &outs
            {
                let (ci, pose) = (*ci, *pose);
                let k = rig.renderer.intrinsics(ci).context("camera intrinsics")?;
                match out {
                    Some(Output::Colour { plates, poles }) => {
                        // Poles: every obstacle with pixels of its pole, its foot (the body's
                        // top at the axis) in view when it projects 8 px inside the image and
                        // the body shows.
                        let model = &rig.cams[ci].model;
                        let truth: Vec<(u32, [f64; 2], f64, u32, bool)> =
                            render::truth::pole_visibility(ids, &pose, &scene)
                                .into_iter()
                                .filter_map(|v| {
                                    let r = scene.robots.iter().find(|r| r.id == v.robot)?;
                                    let body = ids
                                        .iter()
                                        .filter(|&&i| {
                                            render::id::split(i) == (render::id::OBSTACLE, v.robot)
                                        })
                                        .count();
                                    let foot = nalgebra::Point3::new(
                                        r.position[0],
                                        r.position[1],
                                        r.height,
                                    );
                                    let inside =
                                        model.project_world(&pose, foot).is_some_and(|p| {
                                            p[0] >= 8.0
                                                && p[1] >= 8.0
                                                && p[0] <= k.width as f64 - 9.0
                                                && p[1] <= k.height as f64 - 9.0
                                        });
                                    Some((
                                        v.robot,
                                        [v.world[0], v.world[1]],
                                        v.range,
                                        v.pixels,
                                        inside && body >= 30,
                                    ))
                                })
                                .collect();
                        let dets: Vec<Scored> = scored(poles);
                        scorer.oblique_poles(t, &model.name, &truth, &dets);
                        let truth: Vec<TruthPlate> =
                            render::truth::plate_visibility(ids, &k, &pose, &scene)
                                .into_iter()
                                .map(|v| TruthPlate {
                                    robot: v.robot,
                                    color: v.color,
                                    world: v.world,
                                    visible: v.visible,
                                    range: v.range,
                                    pixels: v.pixels,
                                })
                                .collect();
                        let dets: Vec<Scored> = plates
                            .iter()
                            .map(|p| Scored {
                                color: p.color,
                                position: [p.position[0], p.position[1]],
                            })
                            .collect();
                        scorer.plates(t, &rig.cams[ci].model.name, &truth, &dets);
                    }
                    Some(Output::Poles(poles)) => {
                        // The pair's truth: the poles both eyes see (their fewer pixels),
                        // the range from the left eye.
                        let Some((l, r)) = rig.stereo else { continue };
                        let (Some(left), Some(right)) = (
                            outs.iter().find(|o| o.camera == l),
                            outs.iter().find(|o| o.camera == r),
                        ) else {
                            continue;
                        };
                        let lpose = left.pose;
                        let in_right =
                            render::truth::pole_visibility(&right.ids, &right.pose, &scene);
                        let truth: Vec<(u32, [f64; 2], f64, u32)> =
                            render::truth::pole_visibility(&left.ids, &lpose, &scene)
                                .into_iter()
                                .map(|v| {
                                    let rp = in_right
                                        .iter()
                                        .find(|q| q.robot == v.robot)
                                        .map_or(0, |q| q.pixels);
                                    (v.robot, [v.world[0], v.world[1]], v.range, v.pixels.min(rp))
                                })
                                .collect();
                        let dets: Vec<Scored> = scored(poles);
                        if debug {
                            for p in poles.iter() {
                                let near = truth.iter().any(|q| {
                                    (q.1[0] - p.position[0]).hypot(q.1[1] - p.position[1]) < 0.5
                                });
                                if !near {
                                    eprintln!(
                                        "false pole t {t:.2} body {:.2?} pole {:.2?} r {:.2} h {:.2} n {} truth {:?}",
                                        pos.as_slice(),
                                        p.position,
                                        p.radius,
                                        p.height,
                                        p.points,
                                        truth
                                    );
                                }
                            }
                        }
                        if debug
                            && explain_misses(t, pos.as_slice(), &truth, &dets, vis.explained())
                        {
                            if let (Some(dir), Some(m)) =
                                (std::env::var_os("M7_EVAL_DUMP"), vis.stereo_matcher())
                            {
                                dump_pair(Path::new(&dir), seed, t, m);
                            }
                        }
                        scorer.poles(t, &truth, &dets);
                        if let (Some(dir), Some(m)) = (&pairs_dir, vis.stereo_matcher()) {
                            write_eyes(dir, seed, t, m)?;
                        }
                        if let Some((dir, m)) = &mut other {
                            let path = dir.join(format!("s{seed}_t{t:.2}_bm.f32"));
                            let bytes = std::fs::read(&path).with_context(|| {
                                format!(
                                    "{}: run python/scripts/stereobm_poles.py on the \
                                     M7_EVAL_PAIRS folder first",
                                    path.display()
                                )
                            })?;
                            let d: Vec<f32> = bytes
                                .chunks_exact(4)
                                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                                .collect();
                            let pts = m
                                .points_from_disparity(&d)
                                .with_context(|| format!("{}", path.display()))?;
                            let found = vision::cluster::poles(pts, &lpose, &cfg.vision.cluster);
                            let bm = scored(&found);
                            scorer.other_poles(t, &truth, &bm);
                        }
                        // What the stage publishes: these and the colour cameras' poles of
                        // the same instant.
                        let mut all = dets;
                        for o in &outs {
                            if let Some(Output::Colour { poles, .. }) = &o.output {
                                all.extend(scored(poles));
                            }
                        }
                        scorer.merged_poles(t, &truth, &all);
                    }
                    _ => {}
                }
            }
        }
        let wall = wall.elapsed().as_secs_f64();
        let p = scorer.figures("plate", None, None);
        let o = scorer.figures("pole", None, None);
        let q = scorer.figures("oblique_pole", None, None);
        println!(
            "seed {seed}: oblique poles precision {:.4} recall {:.4} ({} in recall, {} missed inside 3 m), \
             error median {:.3} m p95 {:.3} m, {:.4} false alarms/frame",
            q.precision,
            q.recall,
            q.recall_count,
            q.missed_inside_3m,
            q.error_median,
            q.error_p95,
            q.false_alarms_per_frame
        );
        let (_, found) = vis.counts();
        println!(
            "seed {seed}: plates precision {:.4} recall {:.4} ({} in recall), error median {:.3} m p95 {:.3} m, \
             {:.3} false alarms/frame; obstacles precision {:.3} recall {:.3} ({} in recall, {} missed inside 3 m), \
             error median {:.3} m; {} colour frames, {} pairs, {} plates, {} poles ({:.1} s wall)",
            p.precision,
            p.recall,
            p.recall_count,
            p.error_median,
            p.error_p95,
            p.false_alarms_per_frame,
            o.precision,
            o.recall,
            o.recall_count,
            o.missed_inside_3m,
            o.error_median,
            p.frames,
            o.frames,
            found[0],
            found[1],
            wall
        );
        if let Some(w) = &mut csv {
            for r in &scorer.rows {
                writeln!(
                    w,
                    "{seed},{:.4},{},{},{},{:.3},{:.3},{},{},{},{:.4},{:.3},{:.3}",
                    r.t,
                    r.camera,
                    r.kind,
                    if r.robot == u32::MAX {
                        -1
                    } else {
                        r.robot as i64
                    },
                    r.range,
                    r.visible,
                    r.pixels,
                    r.in_recall as u8,
                    r.detected as u8,
                    r.error,
                    r.position[0],
                    r.position[1]
                )?;
            }
        }
        pooled.rows.extend(scorer.rows.iter().cloned());
        for (c, n) in &scorer.plate_frames {
            match pooled.plate_frames.iter_mut().find(|(x, _)| x == c) {
                Some(e) => e.1 += n,
                None => pooled.plate_frames.push((c.clone(), *n)),
            }
        }
        pooled.stereo_frames += scorer.stereo_frames;
        let mut g = figures_json(&scorer);
        g["seed"] = json!(seed);
        g["wall_seconds"] = json!(wall);
        games.push(g);
    }
    if let Some(w) = &mut csv {
        w.flush()?;
    }
    let mut summary = figures_json(&pooled);
    summary["seeds"] = json!(seeds);
    summary["duration_s"] = json!(duration);
    summary["rate_hz"] = json!(rate);
    summary["adapter"] = json!(rig.renderer.adapter());
    summary["games"] = Value::Array(games);
    if seeds.len() > 1 {
        let p = pooled.figures("plate", None, None);
        let o = pooled.figures("pole", None, None);
        println!(
            "all seeds: plates precision {:.4} recall {:.4}, error median {:.3} m p95 {:.3} m, {:.3} false alarms/frame; \
             obstacles precision {:.3} recall {:.3}, {} missed inside 3 m, error median {:.3} m",
            p.precision,
            p.recall,
            p.error_median,
            p.error_p95,
            p.false_alarms_per_frame,
            o.precision,
            o.recall,
            o.missed_inside_3m,
            o.error_median
        );
        let m = pooled.figures("merged_pole", None, None);
        println!(
            "all seeds: obstacles as published (the pair's and the colour cameras' poles) recall {:.3}, {} missed inside 3 m",
            m.recall, m.missed_inside_3m
        );
        let b = pooled.figures("other_pole", None, None);
        if b.recall_count > 0 {
            println!(
                "all seeds: StereoBM's disparity through m7's points and clusters: precision {:.3} recall {:.3}, \
                 {} missed inside 3 m, error median {:.3} m",
                b.precision, b.recall, b.missed_inside_3m, b.error_median
            );
        }
    }
    if let Some(path) = &a.summary_json {
        std::fs::write(path, serde_json::to_string_pretty(&summary)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

/// `M7_EVAL_DEBUG`: for each pole in the stereo view within 3 m that vision missed, the
/// pair's points near it and the clusters there that were not poles, with the reason.
fn explain_misses(
    t: f64,
    body: &[f64],
    truth: &[(u32, [f64; 2], f64, u32)],
    dets: &[Scored],
    (rejected, points): (&[vision::cluster::RejectedCluster], &[[f32; 3]]),
) -> bool {
    let mut missed = false;
    for p in truth.iter().filter(|p| p.2 <= 3.0 && p.3 >= 20) {
        let hit = dets
            .iter()
            .any(|d| (d.position[0] - p.1[0]).hypot(d.position[1] - p.1[1]) <= 0.5);
        if hit {
            continue;
        }
        missed = true;
        let near = |x: f64, y: f64| (x - p.1[0]).hypot(y - p.1[1]) <= 0.5;
        let pts: Vec<_> = points
            .iter()
            .filter(|q| near(q[0] as f64, q[1] as f64))
            .collect();
        let above = pts.iter().filter(|q| q[2] >= 0.5).count();
        let zmax = pts.iter().map(|q| q[2]).fold(f32::MIN, f32::max);
        eprintln!(
            "missed pole t {t:.2} body {:.2?} robot {} at {:.2?} range {:.2} px {}: {} points within 0.5 m ({} at z >= 0.5, top {:.2}) of {}",
            body,
            p.0,
            p.1,
            p.2,
            p.3,
            pts.len(),
            above,
            zmax,
            points.len()
        );
        for r in rejected
            .iter()
            .filter(|r| (r.centroid[0] - p.1[0]).hypot(r.centroid[1] - p.1[1]) <= 1.0)
        {
            eprintln!(
                "    cluster at {:.2?} ({} voxels): {:?}",
                r.centroid, r.voxels, r.reason
            );
        }
    }
    missed
}

/// Poles as the scorer takes them (colour 0, floor xy).
fn scored(poles: &[vision::cluster::Pole]) -> Vec<Scored> {
    poles
        .iter()
        .map(|p| Scored {
            color: 0,
            position: [p.position[0], p.position[1]],
        })
        .collect()
}

/// `M7_EVAL_PAIRS=DIR`: a pair's rectified eyes as PGM files, `DIR/s{seed}_t{t}_{left,right}.pgm`.
fn write_eyes(dir: &Path, seed: u64, t: f64, m: &vision::stereo::StereoMatcher) -> Result<()> {
    let (l, r) = m.rectified();
    for (name, px) in [("left", l), ("right", r)] {
        write_pgm(dir, seed, t, name, m.size(), px)?;
    }
    Ok(())
}

/// `DIR/s{seed}_t{t}_{name}.pgm`, an 8-bit image of `size` (width, height) `[px]`.
fn write_pgm(
    dir: &Path,
    seed: u64,
    t: f64,
    name: &str,
    (w, h): (usize, usize),
    px: &[u8],
) -> Result<()> {
    let path = dir.join(format!("s{seed}_t{t:.2}_{name}.pgm"));
    let mut bytes = format!("P5\n{w} {h}\n255\n").into_bytes();
    bytes.extend_from_slice(px);
    std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))
}

/// `M7_EVAL_DUMP=DIR` (with `M7_EVAL_DEBUG`): a missed pair's rectified eyes and disparity
/// (×3) as PGM files, `DIR/s{seed}_t{t}_{left,right,disp}.pgm`.
fn dump_pair(dir: &Path, seed: u64, t: f64, m: &vision::stereo::StereoMatcher) {
    let (w, h) = m.size();
    let (l, r) = m.rectified();
    let d: Vec<u8> = m
        .disparity()
        .iter()
        .map(|&v| {
            if v.is_finite() {
                (v * 3.0).clamp(0.0, 255.0) as u8
            } else {
                0
            }
        })
        .collect();
    for (name, px) in [("left", l), ("right", r), ("disp", &d[..])] {
        if let Err(e) = write_pgm(dir, seed, t, name, (w, h), px) {
            eprintln!("{e:#}");
        }
    }
}

/// What one camera of [`VisionRig::frame`] gave: its index in the rig, vision's output on its
/// frame, the renderer's per-pixel ids, and the camera's pose.
pub(crate) struct Seen {
    pub camera: usize,
    pub output: Option<Output>,
    pub ids: Vec<u32>,
    pub pose: camera::CameraPose,
}

/// The renderer and the cameras vision reads (`vision.toml`: the colour cameras, the stereo
/// pair), for the evaluations that render a flight and run vision on it.
pub(crate) struct VisionRig {
    pub renderer: render::Renderer,
    pub cams: Vec<render::RenderCamera>,
    pub colour: Vec<usize>,
    pub stereo: Option<(usize, usize)>,
    colour_models: Vec<camera::CameraModel>,
    stereo_models: Option<(camera::CameraModel, camera::CameraModel)>,
    /// Frames per second vision takes (`vision.rate`, 0: 30) `[Hz]`.
    pub rate: f64,
}

impl VisionRig {
    pub fn new(cfg: &crate::config::Config) -> Result<VisionRig> {
        let (renderer, cams) = stack::cameras::renderer(cfg)?;
        let index = |name: &str| cams.iter().position(|c| c.model.name == name);
        let colour: Vec<usize> = cfg.vision.cameras.iter().filter_map(|n| index(n)).collect();
        let stereo = if cfg.vision.obstacles {
            Some((
                index("stereo_left").context("no stereo_left camera")?,
                index("stereo_right").context("no stereo_right camera")?,
            ))
        } else {
            None
        };
        // The pipeline sees the renderer's intrinsics (what frame headers carry).
        let model = |i: usize| -> Result<camera::CameraModel> {
            let mut m = cams[i].model.clone();
            m.intrinsics = renderer.intrinsics(i).context("camera intrinsics")?;
            Ok(m)
        };
        let colour_models: Vec<_> = colour.iter().map(|&i| model(i)).collect::<Result<_>>()?;
        let stereo_models = match stereo {
            Some((l, r)) => Some((model(l)?, model(r)?)),
            None => None,
        };
        let rate = if cfg.vision.rate > 0.0 {
            cfg.vision.rate
        } else {
            30.0
        };
        Ok(VisionRig {
            renderer,
            cams,
            colour,
            stereo,
            colour_models,
            stereo_models,
            rate,
        })
    }

    /// A fresh pipeline for these cameras that takes every frame it is given.
    pub fn vision(&self, cfg: &crate::config::Config) -> Result<Vision> {
        let mut pcfg = cfg.vision.pipeline();
        pcfg.rate = 0.0;
        Vision::new(self.colour_models.clone(), self.stereo_models.clone(), pcfg)
            .context("vision.toml")
    }

    /// Renders vision's cameras for a body at `pos` (world ENU `[m]`) with attitude `att` at
    /// `t_ns` (frame number `k`) and gives each frame to `vis` (its pose must be given first).
    pub fn frame(
        &mut self,
        vis: &mut Vision,
        scene: &Scene,
        k: u64,
        t_ns: u64,
        pos: Vector3<f64>,
        att: UnitQuaternion<f64>,
    ) -> Result<Vec<Seen>> {
        let mut wanted = self.colour.clone();
        if let Some((l, r)) = self.stereo {
            wanted.extend([l, r]);
        }
        let cams = &self.cams;
        let reqs: Vec<Request> = wanted
            .iter()
            .map(|&i| {
                let p = camera::world_from_camera(pos, att, &cams[i].model.mount);
                Request {
                    camera: i,
                    start: p,
                    end: p,
                    frame: k,
                }
            })
            .collect();
        let mut outs = Vec::new();
        self.renderer.render(scene, &reqs, true, |f| {
            let c = &cams[f.camera];
            let k = &c.model.intrinsics;
            let bpp = if c.pixel_format == msgs::pixel_format::RGB8 {
                3
            } else {
                1
            };
            let header = msgs::FrameHeader {
                header: msgs::Header {
                    stamp_ns: t_ns,
                    ..Default::default()
                },
                camera_id: c.model.id,
                width: k.width,
                height: k.height,
                stride: k.width * bpp,
                pixel_format: c.pixel_format,
                ..Default::default()
            };
            let output = vis.on_frame(&header, f.pixels);
            let pose = reqs
                .iter()
                .find(|q| q.camera == f.camera)
                .map(|q| q.start)
                .expect("a frame of a requested camera");
            outs.push(Seen {
                camera: f.camera,
                output,
                ids: f.ids.map(<[u32]>::to_vec).unwrap_or_default(),
                pose,
            });
        })?;
        Ok(outs)
    }
}
