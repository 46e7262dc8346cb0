//! `m7 eval vio`: the VIO on rendered `down` frames along a flown flight, scored against the
//! truth (issue 21).
//!
//! The flight: the simulated quadrotor (rapier, its IMU and rangefinder models with their
//! noise and turn-on biases) under the simulated autopilot, on the truth estimate (the flight
//! is the test bench, the VIO is what is judged): 1.5 s still on the launch pad, take-off to
//! 2 m, then a Lissajous sweep of the field (amplitude 7.5 m, periods 60 s and 43 s: 0.8–1.1
//! m/s) with the height swept 1.0–3.4 m (37 s), at least 2.5 m over the obstacles' circle
//! (their poles stand up to 2 m), and yaw ±40° (13 s) plus a turn every 90 s. A crash into a
//! robot or pole is counted (`crashes`).
//! Ground robots move as the simulator plays them. The `down` camera renders at 150 Hz on
//! the simulator's 200 Hz ticks (each frame stamped at its tick).
//!
//! Two VIO pipelines see the same inputs: one alone (no `grid_fix`: its drift), one fused with
//! the grid locator, whose prior is that pipeline's own odometry (no truth).

use crate::ConfigArgs;
use anyhow::{Context, Result};
use clap::Args;
use mavlink_link::mavlink::MavHeader;
use mavlink_link::mavlink::dialects::common::*;
use nalgebra::{UnitQuaternion, Vector3};
use serde_json::{Value, json};
use std::io::Write;
use std::path::PathBuf;
use vio::trajectory::{Pose, ate_rmse, path_length, rpe, write_tum};

#[derive(Args, Debug)]
pub struct VioArgs {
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
    /// Write the true, VIO-alone and fused trajectories in TUM format here (for `evo`):
    /// `truth_<seed>.tum`, `vio_<seed>.tum`, `fused_<seed>.tum`.
    #[arg(long, value_name = "DIR")]
    pub tum_dir: Option<PathBuf>,
    #[command(flatten)]
    pub config: ConfigArgs,
}

const COMPANION: MavHeader = MavHeader {
    system_id: 1,
    component_id: 191,
    sequence: 0,
};
/// The `down` camera's rate `[Hz]`.
const FRAME_HZ: f64 = 150.0;
/// RPE segment `[m]`.
const SEGMENT: f64 = 10.0;

/// The flight's setpoint at `t` `[s]`: position world ENU `[m]`, yaw `[rad]`.
fn flight(t: f64, launch: [f64; 2]) -> (Vector3<f64>, f64) {
    use std::f64::consts::TAU;
    let smooth = |x: f64| {
        let x = x.clamp(0.0, 1.0);
        x * x * (3.0 - 2.0 * x)
    };
    let (t_climb, t_move, t_sweep) = (1.5, 5.5, 15.5);
    let start = [2.5, 2.5];
    if t < t_move {
        let z = 2.0 * smooth((t - t_climb) / (t_move - t_climb));
        return (Vector3::new(launch[0], launch[1], z), 0.0);
    }
    if t < t_sweep {
        let s = smooth((t - t_move) / (t_sweep - t_move));
        return (
            Vector3::new(
                launch[0] + (start[0] - launch[0]) * s,
                launch[1] + (start[1] - launch[1]) * s,
                2.0,
            ),
            0.0,
        );
    }
    let tau = t - t_sweep;
    let x = 10.0 - 7.5 * (TAU * tau / 60.0).cos();
    let y = 10.0 - 7.5 * (TAU * tau / 43.0).cos();
    let ramp = smooth(tau / 10.0);
    // 2.0 m at the start of the sweep, then 1.0–3.4 m; at least 2.5 m over the obstacles'
    // circle (5 m about the centre, poles up to 2 m), blended in over 0.6 m.
    let z = 2.0 + ramp * (0.2 + 1.2 * (TAU * tau / 37.0).sin());
    let r = ((x - 10.0f64).powi(2) + (y - 10.0f64).powi(2)).sqrt();
    let band = 1.0 - smooth(((r - 5.0).abs() - 1.0) / 0.6);
    let z = z + (z.max(2.5) - z) * band;
    let yaw = ramp * (40f64.to_radians() * (TAU * tau / 13.0).sin() + TAU * tau / 90.0);
    (Vector3::new(x, y, z), yaw)
}

fn setpoint_msg(p: Vector3<f64>, v: Vector3<f64>, yaw: f64) -> MavMessage {
    // Position and velocity; acceleration, yaw rate ignored.
    let mask = PositionTargetTypemask::from_bits_truncate(0b0000_1001_1100_0000);
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        x: p.y as f32,
        y: p.x as f32,
        z: -p.z as f32,
        vx: v.y as f32,
        vy: v.x as f32,
        vz: -v.z as f32,
        yaw: msgs::frames::yaw_enu_to_ned(yaw as f32),
        type_mask: mask,
        target_system: 1,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    })
}

fn command(cmd: MavCmd, p1: f32, p2: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p1,
        param2: p2,
        param7: f32::NAN,
        command: cmd,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}

fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    let x = q * Vector3::x();
    x.y.atan2(x.x)
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// What one flight gave.
#[derive(Default)]
struct Run {
    truth: Vec<Pose>,
    alone: Vec<Pose>,
    fused: Vec<Pose>,
    frame_ms: Vec<f64>,
    counts_alone: vio::pipeline::VioCounts,
    counts_fused: vio::pipeline::VioCounts,
    grid_fixes: u64,
    crashes: u32,
}

fn figures(r: &Run) -> Value {
    let nan = |v: f64| if v.is_finite() { json!(v) } else { Value::Null };
    let len = path_length(&r.truth);
    let final_err = match (r.truth.last(), r.alone.last()) {
        (Some(t), Some(e)) => (t.p - e.p).norm(),
        _ => f64::NAN,
    };
    let seg = rpe(&r.truth, &r.alone, SEGMENT);
    // No segment (a path shorter than SEGMENT): no RPE.
    let rpe_mean = if seg.is_empty() {
        f64::NAN
    } else {
        seg.iter().sum::<f64>() / seg.len() as f64
    };
    let fused_rmse = ate_rmse(&r.truth, &r.fused);
    let yaw_rmse = {
        let n = r.truth.len().min(r.fused.len()).max(1);
        let s: f64 = r
            .truth
            .iter()
            .zip(&r.fused)
            .map(|(t, e)| vio_wrap(yaw_of(&e.q) - yaw_of(&t.q)).powi(2))
            .sum();
        (s / n as f64).sqrt().to_degrees()
    };
    let mut ms = r.frame_ms.clone();
    json!({
        "frames": r.truth.len(),
        "distance_m": len,
        "vio_drift_percent": nan(100.0 * final_err / len),
        "vio_final_error_m": nan(final_err),
        "vio_rpe_mean_m": nan(rpe_mean),
        "vio_rpe_drift_percent": nan(100.0 * rpe_mean / SEGMENT),
        "vio_rpe_segments": seg.len(),
        "vio_ate_rmse_m": nan(ate_rmse(&r.truth, &r.alone)),
        "fused_position_rmse_m": nan(fused_rmse),
        "fused_yaw_rmse_deg": nan(yaw_rmse),
        "frame_ms_median": nan(percentile(&mut ms, 0.5)),
        "frame_ms_p99": nan(percentile(&mut ms, 0.99)),
        "tracking_failures": r.counts_alone.tracking_failures + r.counts_fused.tracking_failures,
        "grid_fixes": r.grid_fixes,
        "crashes": r.crashes,
        "vio_alone": serde_json::to_value(r.counts_alone).unwrap_or(Value::Null),
        "vio_fused": serde_json::to_value(r.counts_fused).unwrap_or(Value::Null),
    })
}

fn vio_wrap(a: f64) -> f64 {
    grid_loc::fit::wrap(a)
}

pub fn vio(a: VioArgs) -> Result<()> {
    let (cfg, seeds, duration) = crate::eval::setup(&a.config, &a.seed, a.duration, |_| 60.0)?;
    let mut csv = crate::eval::csv_writer(
        &a.csv,
        "seed,t,x,y,z,yaw_deg,alone_x,alone_y,alone_z,alone_yaw_deg,fused_x,fused_y,fused_z,fused_yaw_deg,features,frame_ms",
    )?;
    if let Some(d) = &a.tum_dir {
        std::fs::create_dir_all(d)
            .with_context(|| format!("cannot create the TUM folder {}", d.display()))?;
    }
    let (mut renderer, cams) = stack::cameras::renderer(&cfg)?;
    let down = cams
        .iter()
        .position(|c| c.model.name == "down")
        .context("no down camera in cameras.toml")?;
    let mut model = cams[down].model.clone();
    model.intrinsics = renderer.intrinsics(down).context("camera intrinsics")?;
    let dt_ns = (1e9 / cfg.mission.tick_rate).round() as u64;
    let launch_xy = cfg.arena.launch_position();
    let launch = vio::pipeline::LaunchPose {
        position: Vector3::new(launch_xy[0], launch_xy[1], 0.0),
        yaw: 0.0,
    };
    let mut games = Vec::new();
    let mut pooled = Run::default();
    let mut drift_pct = Vec::new();
    let mut rpe_pct = Vec::new();
    for &seed in &seeds {
        let mut acfg = stack::sim::arena_config(&cfg, dt_ns)?;
        acfg.seed = seed;
        acfg.drone = true;
        let mut arena = arena_sim::Arena::new(acfg.clone());
        let mut ap = arena_sim::Autopilot::new(
            acfg.vehicle.autopilot.clone(),
            &acfg.vehicle,
            acfg.size,
            &[arena_sim::LinkKind::Onboard],
        );
        let mut sensors = arena_sim::autopilot::Sensors::default();
        let mut alone =
            vio::VioPipeline::new(model.clone(), cfg.vio.pipeline, launch).context("vio.toml")?;
        let mut fused = alone.clone();
        let mut grid = grid_loc::pipeline::GridPipeline::new(
            model.clone(),
            cfg.grid_loc.locator,
            cfg.grid_loc.filter,
            cfg.grid_loc.rate,
        )
        .context("grid_loc.toml")?;
        let mut run = Run::default();
        let wall = std::time::Instant::now();
        let mut next_frame = 0.0f64;
        let mut k = 0u64;
        let mut armed_sent = false;
        loop {
            let out = arena.step();
            k += 1;
            let t_ns = arena.time_ns();
            let t = t_ns as f64 * 1e-9;
            if t > duration {
                break;
            }
            let truth = arena.drone_truth().context("the drone")?;
            sensors = arena_sim::autopilot::Sensors::from_sim(
                &truth,
                out.imu.as_ref(),
                out.range.as_ref(),
                &sensors,
            );
            // Setpoints at 50 Hz from 1 s; arm and offboard at 1.5 s.
            if k.is_multiple_of(4) && t >= 1.0 {
                let (p, yaw) = flight(t, launch_xy);
                let (p1, _) = flight(t + 0.01, launch_xy);
                let (p0, _) = flight(t - 0.01, launch_xy);
                let v = (p1 - p0) / 0.02;
                ap.handle_message(0, &COMPANION, &setpoint_msg(p, v, yaw));
            }
            if !armed_sent && t >= 1.5 {
                ap.handle_message(
                    0,
                    &COMPANION,
                    &command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0),
                );
                ap.handle_message(
                    0,
                    &COMPANION,
                    &command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 6.0),
                );
                armed_sent = true;
            }
            let (cmd, armed) = ap.step(t_ns, &sensors);
            arena.set_armed(armed);
            arena.set_motor_commands(cmd);
            ap.take_outgoing(0);
            if let Some(m) = &out.imu {
                alone.on_imu(m);
                fused.on_imu(m);
            }
            if let Some(m) = &out.range {
                alone.on_range(m);
                fused.on_range(m);
                grid.on_range(m.header.stamp_ns, f64::from(m.distance));
            }
            // A down frame when one is due (the first tick at or after each 1/150 s).
            if t + 1e-9 < next_frame {
                continue;
            }
            while next_frame <= t + 1e-9 {
                next_frame += 1.0 / FRAME_HZ;
            }
            let (_, scene) = crate::eval::scene_at(&mut arena, t_ns);
            let pb = Vector3::from(truth.position.map(f64::from));
            let q = truth.orientation.map(f64::from);
            let qb =
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]));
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
            let c0 = std::time::Instant::now();
            let oa = alone.on_frame(&header, &px);
            let ms = c0.elapsed().as_secs_f64() * 1e3;
            let of = fused.on_frame(&header, &px);
            if let Some(o) = &of {
                let p = Vector3::from(o.position.map(f64::from));
                let qq = o.orientation.map(f64::from);
                let qo = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    qq[3], qq[0], qq[1], qq[2],
                ));
                let v = Vector3::from(o.velocity.map(f64::from));
                grid.on_pose(t_ns, p, qo, v);
                if let Some(fix) = grid.on_frame(&header, &px) {
                    if fix.valid == 1 {
                        run.grid_fixes += 1;
                    }
                    fused.on_grid_fix(&fix);
                }
            }
            let (Some(_), Some(o)) = (oa, of) else {
                continue;
            };
            let Some((pa, qa)) = alone.vio_pose() else {
                continue;
            };
            let qq = o.orientation.map(f64::from);
            let qf = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                qq[3], qq[0], qq[1], qq[2],
            ));
            let pf = Vector3::from(o.position.map(f64::from));
            run.truth.push(Pose { t, p: pb, q: qb });
            run.alone.push(Pose { t, p: pa, q: qa });
            run.fused.push(Pose { t, p: pf, q: qf });
            run.frame_ms.push(ms);
            if let Some(w) = &mut csv {
                writeln!(
                    w,
                    "{seed},{t:.4},{:.4},{:.4},{:.4},{:.2},{:.4},{:.4},{:.4},{:.2},{:.4},{:.4},{:.4},{:.2},{},{ms:.3}",
                    pb.x,
                    pb.y,
                    pb.z,
                    yaw_of(&qb).to_degrees(),
                    pa.x,
                    pa.y,
                    pa.z,
                    yaw_of(&qa).to_degrees(),
                    pf.x,
                    pf.y,
                    pf.z,
                    yaw_of(&qf).to_degrees(),
                    o.features
                )?;
            }
        }
        run.crashes = arena.score().crashes;
        run.counts_alone = *alone.counts();
        run.counts_fused = *fused.counts();
        let wall = wall.elapsed().as_secs_f64();
        let mut g = figures(&run);
        println!(
            "seed {seed}: {:.0} m flown; VIO alone drift {:.3} % (final {:.3} m), RPE {:.3} % over {} m, ATE {:.3} m; \
             fused RMSE {:.4} m, yaw {:.3} deg; frame median {:.3} ms p99 {:.3} ms; {} tracking failures, {} crashes ({:.0} s wall)",
            g["distance_m"].as_f64().unwrap_or(f64::NAN),
            g["vio_drift_percent"].as_f64().unwrap_or(f64::NAN),
            g["vio_final_error_m"].as_f64().unwrap_or(f64::NAN),
            g["vio_rpe_drift_percent"].as_f64().unwrap_or(f64::NAN),
            SEGMENT,
            g["vio_ate_rmse_m"].as_f64().unwrap_or(f64::NAN),
            g["fused_position_rmse_m"].as_f64().unwrap_or(f64::NAN),
            g["fused_yaw_rmse_deg"].as_f64().unwrap_or(f64::NAN),
            g["frame_ms_median"].as_f64().unwrap_or(f64::NAN),
            g["frame_ms_p99"].as_f64().unwrap_or(f64::NAN),
            g["tracking_failures"],
            run.crashes,
            wall
        );
        if let Some(d) = &a.tum_dir {
            for (name, poses) in [
                ("truth", &run.truth),
                ("vio", &run.alone),
                ("fused", &run.fused),
            ] {
                let p = d.join(format!("{name}_{seed}.tum"));
                let mut w = std::io::BufWriter::new(
                    std::fs::File::create(&p)
                        .with_context(|| format!("cannot create {}", p.display()))?,
                );
                write_tum(&mut w, poses)?;
                w.flush()?;
            }
        }
        drift_pct.push(g["vio_drift_percent"].as_f64().unwrap_or(f64::NAN));
        rpe_pct.push(g["vio_rpe_drift_percent"].as_f64().unwrap_or(f64::NAN));
        g["seed"] = seed.into();
        g["wall_seconds"] = wall.into();
        games.push(g);
        pooled.frame_ms.extend(&run.frame_ms);
        pooled.truth.extend(run.truth);
        pooled.alone.extend(run.alone);
        pooled.fused.extend(run.fused);
        pooled.grid_fixes += run.grid_fixes;
        pooled.crashes += run.crashes;
        pooled.counts_alone.tracking_failures += run.counts_alone.tracking_failures;
        pooled.counts_fused.tracking_failures += run.counts_fused.tracking_failures;
    }
    if let Some(w) = &mut csv {
        w.flush()?;
    }
    if let Some(p) = &a.summary_json {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let mut ms = pooled.frame_ms.clone();
        let fused_rmse = ate_rmse(&pooled.truth, &pooled.fused);
        let summary = json!({
            "seeds": seeds,
            "duration_s": duration,
            "adapter": renderer.adapter(),
            "vio_drift_percent": mean(&drift_pct),
            "vio_drift_percent_max": drift_pct.iter().copied().fold(f64::NAN, f64::max),
            "vio_rpe_drift_percent": mean(&rpe_pct),
            "fused_position_rmse_m": fused_rmse,
            "frame_ms_median": percentile(&mut ms, 0.5),
            "frame_ms_p99": percentile(&mut ms, 0.99),
            "tracking_failures": pooled.counts_alone.tracking_failures + pooled.counts_fused.tracking_failures,
            "crashes": pooled.crashes,
            "games": games,
        });
        std::fs::write(p, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("cannot write the summary {}", p.display()))?;
    }
    Ok(())
}
