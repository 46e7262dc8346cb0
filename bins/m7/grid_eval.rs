//! `m7 eval grid_loc`: the grid locator and its filter on rendered `down` frames along a
//! flight, scored against the truth (issue 20).
//!
//! The flight: the tracking evaluation's lawnmower sweep at 1 m/s, its height swept 0.3–4 m
//! (period 47 s), roll ±8° and pitch ±6° (manoeuvres), yaw ±40° off the path. Ground robots
//! move as the simulator plays them (their bodies and shadows cover lines).
//!
//! What the locator gets is what the vehicle would have, not the truth: the prior is the
//! filter's own state; the filter is predicted at 150 Hz from an odometry stand-in for the
//! autopilot's IMU-based estimate (true velocity plus a Gauss-Markov bias of σ 0.02 m/s with a
//! 30 s correlation time and white noise 0.05 m/s per axis; yaw rate plus a 0.1°/s bias and
//! 0.5°/s noise), fed through the same `grid_loc::pipeline` the stage runs; roll and
//! pitch carry 0.3° of noise per frame; the height is the rangefinder's (1 % noise). A fix
//! counts only as the filter takes it (its cell chosen): a fix held back as ambiguous or an
//! outlier is no fix. `M7_EVAL_DEBUG=1` prints every frame without a fix.

use crate::ConfigArgs;
use anyhow::{Context, Result};
use clap::Args;
use grid_loc::eval::{Row, Scorer};
use grid_loc::fit::{wrap, yaw_of};
use nalgebra::{Matrix2, UnitQuaternion, Vector2, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use serde_json::{Value, json};
use std::io::Write;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct GridArgs {
    /// Seeds to play, e.g. `--seed 1` or `--seed 1,2,3` [default: arena.seed].
    #[arg(long, value_delimiter = ',')]
    pub seed: Vec<u64>,
    /// Flight length in seconds [default: 60].
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Write the scores as JSON here (all seeds pooled at the top level, each under `games`).
    #[arg(long, value_name = "PATH")]
    pub summary_json: Option<PathBuf>,
    /// Write one row per `down` frame as CSV here.
    #[arg(long, value_name = "PATH")]
    pub csv: Option<PathBuf>,
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// The prediction rate of the filter (the `down` camera's) `[Hz]`.
const PREDICT_HZ: f64 = 150.0;
/// The odometry stand-in's velocity bias: standard deviation `[m/s]` and correlation time `[s]`.
const BIAS_SIGMA: f64 = 0.02;
const BIAS_TAU: f64 = 30.0;

/// The flight's body pose at `t` `[s]`: position world ENU `[m]` (z: height), attitude.
fn flight(t: f64) -> (Vector3<f64>, UnitQuaternion<f64>) {
    use std::f64::consts::TAU;
    let (p, yaw) = ukf::eval::Sweep::default().pose_at(t);
    let z = 2.15 - 1.85 * (TAU * t / 47.0).cos();
    let roll = 8f64.to_radians() * (TAU * t / 7.0).sin();
    let pitch = 6f64.to_radians() * (TAU * t / 5.3 + 1.0).sin();
    let yaw = yaw + 40f64.to_radians() * (TAU * t / 13.0).sin();
    (
        Vector3::new(p.x, p.y, z),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

fn figures_json(s: &Scorer, reasons: &[u64]) -> Value {
    let f = s.figures(None);
    let nan = |v: f64| if v.is_finite() { json!(v) } else { Value::Null };
    let mut bands = serde_json::Map::new();
    for (lo, hi) in [(0.0, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 4.5)] {
        let b = s.figures(Some((lo, hi)));
        bands.insert(
            format!("{lo}-{hi}"),
            json!({"frames": b.frames, "fixes": b.fixes, "availability": nan(b.availability),
                   "position_error_median_m": nan(b.position_error_median_m),
                   "position_error_p99_m": nan(b.position_error_p99_m),
                   "wrong_cell_fixes": b.wrong_cell_fixes, "coverage_95": nan(b.coverage_95)}),
        );
    }
    let mut why = serde_json::Map::new();
    for (i, n) in grid_loc::NoFix::NAMES.iter().enumerate() {
        why.insert((*n).into(), json!(reasons.get(i + 1).copied().unwrap_or(0)));
    }
    why.insert(
        "filter_ambiguous".into(),
        json!(reasons.get(9).copied().unwrap_or(0)),
    );
    why.insert(
        "filter_outlier".into(),
        json!(reasons.get(10).copied().unwrap_or(0)),
    );
    why.insert(
        "partial_fix".into(),
        json!(reasons.get(11).copied().unwrap_or(0)),
    );
    json!({
        "frames": f.frames,
        "frames_above_0_5m": f.frames_above,
        "fixes": f.fixes,
        "availability": nan(f.availability),
        "position_error_median_m": nan(f.position_error_median_m),
        "position_error_p99_m": nan(f.position_error_p99_m),
        "yaw_error_median_deg": nan(f.yaw_error_median_deg),
        "z_error_median_m": nan(f.z_error_median_m),
        "wrong_cell_fixes": f.wrong_cell_fixes,
        "coverage_95": nan(f.coverage_95),
        "fused_error_median_m": nan(f.fused_error_median_m),
        "fused_error_p99_m": nan(f.fused_error_p99_m),
        "fused_error_max_m": nan(f.fused_error_max_m),
        "fused_samples": f.fused_samples,
        "fused_rate_hz": PREDICT_HZ,
        "no_fix": why,
        "per_height": bands,
    })
}

pub fn grid(a: GridArgs) -> Result<()> {
    let (cfg, seeds, duration) = crate::eval::setup(&a.config, &a.seed, a.duration, |_| 60.0)?;
    let mut csv = crate::eval::csv_writer(
        &a.csv,
        "seed,t,height_m,fixed,reason,error_m,yaw_error_deg,z_error_m,mahalanobis2,sigma_m,fused_error_m,fused_sigma_m",
    )?;
    let (mut renderer, cams) = stack::cameras::renderer(&cfg)?;
    let down = cams
        .iter()
        .position(|c| c.model.name == "down")
        .context("no down camera in cameras.toml")?;
    let mut model = cams[down].model.clone();
    model.intrinsics = renderer.intrinsics(down).context("camera intrinsics")?;
    let rate = if cfg.grid_loc.rate > 0.0 {
        cfg.grid_loc.rate
    } else {
        PREDICT_HZ
    };
    let every = (PREDICT_HZ / rate).round().max(1.0) as u64;
    let dt_ns = (1e9 / cfg.mission.tick_rate).round() as u64;
    let debug = std::env::var_os("M7_EVAL_DEBUG").is_some();
    let mut pooled = Scorer::default();
    let mut pooled_reasons = [0u64; 12];
    let mut games = Vec::new();
    for &seed in &seeds {
        let mut pipe = grid_loc::pipeline::GridPipeline::new(
            model.clone(),
            cfg.grid_loc.locator,
            cfg.grid_loc.filter,
            0.0,
        )
        .context("grid_loc.toml")?;
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed ^ 0x6772_6964);
        let n01 = Normal::new(0.0, 1.0).expect("unit normal");
        let mut bias = Vector2::<f64>::zeros();
        let yaw_bias = 0.1f64.to_radians() * if seed % 2 == 0 { 1.0 } else { -1.0 };
        let mut yaw_stream = yaw_of(&flight(0.0).1);
        let mut acfg = stack::sim::arena_config(&cfg, dt_ns)?;
        acfg.seed = seed;
        acfg.drone = false;
        let mut arena = arena_sim::Arena::new(acfg);
        let mut scorer = Scorer::default();
        let mut reasons = [0u64; 12];
        let wall = std::time::Instant::now();
        let ticks = (duration * PREDICT_HZ).floor() as u64;
        let dt = 1.0 / PREDICT_HZ;
        let att_noise = 0.3f64.to_radians();
        let mut prev: Option<(Vector3<f64>, UnitQuaternion<f64>)> = None;
        for k in 0..=ticks {
            let t = k as f64 * dt;
            let t_ns = (t * 1e9).round() as u64;
            // The pose stream (the autopilot's IMU-based estimate, see the module notes).
            // The previous tick's pose as it was (recomputing it from t − dt can land on the
            // other side of a corner of the path in floating point).
            let (pb, qb) = flight(t);
            let (pa, qa) = prev.unwrap_or((pb, qb));
            prev = Some((pb, qb));
            let v = (pb - pa) / dt;
            // First-order Gauss-Markov bias: σ 0.02 m/s, 30 s correlation time.
            let decay = (-dt / BIAS_TAU).exp();
            for i in 0..2 {
                bias[i] = bias[i] * decay
                    + BIAS_SIGMA * (1.0 - decay * decay).sqrt() * n01.sample(&mut rng);
            }
            if k > 0 {
                yaw_stream += wrap(yaw_of(&qb) - yaw_of(&qa))
                    + (yaw_bias + 0.5f64.to_radians() * n01.sample(&mut rng)) * dt;
            }
            let (roll, pitch, _) = qb.euler_angles();
            let att = UnitQuaternion::from_euler_angles(
                roll + att_noise * n01.sample(&mut rng),
                pitch + att_noise * n01.sample(&mut rng),
                yaw_stream,
            );
            let vel = Vector3::new(
                v.x + bias[0] + 0.05 * n01.sample(&mut rng),
                v.y + bias[1] + 0.05 * n01.sample(&mut rng),
                v.z,
            );
            pipe.on_pose(t_ns, pb, att, vel);
            // The rangefinder along the body's down axis, 1 % noise.
            let tilt = (roll.cos() * pitch.cos()).max(0.1);
            pipe.on_range(t_ns, pb.z / tilt * (1.0 + 0.01 * n01.sample(&mut rng)));
            if k > 0
                && let Some((x, _)) = pipe.fused()
            {
                scorer.fused.push((x[0] - pb.x).hypot(x[1] - pb.y));
            }
            if k == 0 || k % every != 0 {
                continue;
            }
            // A down frame.
            let (_, scene) = crate::eval::scene_at(&mut arena, t_ns);
            let (header, px) = crate::eval::render_down(
                &mut renderer,
                &scene,
                (down, &cams[down]),
                &model,
                pb,
                qb,
                k,
                t_ns,
            )?;
            let Some(msg) = pipe.on_frame(&header, &px) else {
                continue;
            };
            // A partial fix (one family of lines seen) fixes one axis: fused, not counted as a
            // fix (reason 11 in the CSV).
            let full = msg.valid == 1 && msg.covariance[0] < 1.0 && msg.covariance[4] < 1.0;
            let mut row = Row {
                t,
                height: pb.z,
                fixed: full,
                reason: msg.reason,
                error: f64::NAN,
                yaw_error_deg: f64::NAN,
                z_error: f64::NAN,
                mahalanobis2: f64::NAN,
                sigma: f64::NAN,
                fused_error: f64::NAN,
                fused_sigma: f64::NAN,
            };
            if let Some((x, p)) = pipe.fused() {
                row.fused_error = (x[0] - pb.x).hypot(x[1] - pb.y);
                row.fused_sigma =
                    nalgebra::Matrix2::new(p[(0, 0)], p[(0, 1)], p[(1, 0)], p[(1, 1)])
                        .symmetric_eigenvalues()
                        .max()
                        .max(0.0)
                        .sqrt();
            }
            if msg.valid == 1 && !full {
                row.reason = 11;
            }
            reasons[(row.reason as usize).min(11)] += 1;
            if full {
                let e = Vector2::new(msg.position[0] as f64 - pb.x, msg.position[1] as f64 - pb.y);
                // Upper triangle of (x, y, z, yaw): [0] xx, [1] xy, [4] yy.
                let cv = msg.covariance.map(|v| v as f64);
                let c = Matrix2::new(cv[0], cv[1], cv[1], cv[4]);
                row.error = e.norm();
                row.yaw_error_deg = wrap(msg.yaw as f64 - yaw_of(&qb)).to_degrees();
                row.z_error = msg.position[2] as f64 - pb.z;
                row.mahalanobis2 = c
                    .try_inverse()
                    .map_or(f64::INFINITY, |ci| (e.transpose() * ci * e)[0]);
                row.sigma = c.symmetric_eigenvalues().max().max(0.0).sqrt();
            } else if debug {
                let why = match msg.reason {
                    9 => "filter: ambiguous cell",
                    10 => "filter: outlier",
                    r => grid_loc::NoFix::NAMES
                        .get(r as usize - 1)
                        .copied()
                        .unwrap_or("?"),
                };
                eprintln!(
                    "t {t:.2} z {:.2} at ({:.2}, {:.2}): no fix: {why} ({})",
                    pb.z,
                    pb.x,
                    pb.y,
                    pipe.last_error().unwrap_or("")
                );
            }
            scorer.rows.push(row);
        }
        let wall = wall.elapsed().as_secs_f64();
        let f = scorer.figures(None);
        println!(
            "seed {seed}: availability {:.3} ({} of {} frames above 0.5 m), error median {:.4} m p99 {:.4} m, \
             yaw median {:.3} deg, z median {:.4} m, {} wrong-cell fixes, coverage {:.3}; fused median {:.4} m p99 {:.4} m max {:.3} m ({:.1} s wall)",
            f.availability,
            scorer
                .rows
                .iter()
                .filter(|r| r.fixed && r.height >= 0.5)
                .count(),
            f.frames_above,
            f.position_error_median_m,
            f.position_error_p99_m,
            f.yaw_error_median_deg,
            f.z_error_median_m,
            f.wrong_cell_fixes,
            f.coverage_95,
            f.fused_error_median_m,
            f.fused_error_p99_m,
            f.fused_error_max_m,
            wall
        );
        if let Some(w) = &mut csv {
            for r in &scorer.rows {
                writeln!(
                    w,
                    "{seed},{:.4},{:.3},{},{},{:.5},{:.4},{:.4},{:.3},{:.5},{:.4},{:.4}",
                    r.t,
                    r.height,
                    r.fixed as u8,
                    r.reason,
                    r.error,
                    r.yaw_error_deg,
                    r.z_error,
                    r.mahalanobis2,
                    r.sigma,
                    r.fused_error,
                    r.fused_sigma
                )?;
            }
        }
        let mut g = figures_json(&scorer, &reasons);
        g["seed"] = seed.into();
        g["wall_seconds"] = wall.into();
        games.push(g);
        pooled.rows.extend(scorer.rows);
        pooled.fused.extend(scorer.fused);
        for (a, b) in pooled_reasons.iter_mut().zip(reasons) {
            *a += b;
        }
    }
    if let Some(w) = &mut csv {
        w.flush()?;
    }
    let f = pooled.figures(None);
    if seeds.len() > 1 {
        println!(
            "all seeds: availability {:.3}, error median {:.4} m p99 {:.4} m, yaw median {:.3} deg, {} wrong-cell fixes, coverage {:.3}; fused median {:.4} m p99 {:.4} m",
            f.availability,
            f.position_error_median_m,
            f.position_error_p99_m,
            f.yaw_error_median_deg,
            f.wrong_cell_fixes,
            f.coverage_95,
            f.fused_error_median_m,
            f.fused_error_p99_m
        );
    }
    if let Some(p) = &a.summary_json {
        let mut summary = figures_json(&pooled, &pooled_reasons);
        summary["seeds"] = json!(seeds);
        summary["duration_s"] = json!(duration);
        summary["rate_hz"] = json!(rate);
        summary["adapter"] = json!(renderer.adapter());
        summary["games"] = json!(games);
        std::fs::write(p, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("cannot write the summary {}", p.display()))?;
    }
    Ok(())
}
