//! `m7 traj`: the minimum-time planner from the shell (issue 7), on `vehicle.toml`'s vehicle.

use crate::ConfigArgs;
use anyhow::{Context, Result, bail};
use clap::Args;
use stack::config::{self, Config};
use std::io::Write;
use std::path::PathBuf;
use traj::{Boundary, Column, MinTimeOptions, Model, Problem, Waypoint, plan_min_time};

#[derive(Args, Debug)]
pub struct TrajArgs {
    /// Waypoints, world ENU [m]: "x,y,z; x,y,z; ..." (at least two; the first is the start);
    /// a fourth number is the yaw there, ENU [deg] (0 = east, counter-clockwise).
    #[arg(long, value_name = "X,Y,Z[,YAW]; ...")]
    pub waypoints: String,
    /// Velocity at the start, world ENU [m/s] [default: rest].
    #[arg(long, value_name = "VX,VY,VZ")]
    pub start_velocity: Option<String>,
    /// Velocity at the end, world ENU [m/s] [default: rest].
    #[arg(long, value_name = "VX,VY,VZ")]
    pub end_velocity: Option<String>,
    /// Leave the end velocity, acceleration and jerk free (the optimiser chooses).
    #[arg(long, conflicts_with = "end_velocity")]
    pub free_end: bool,
    /// Altitude floor and ceiling, world ENU z [m]: "FLOOR,CEILING" [default: mission.toml's
    /// traj.altitude_limits, as the `traj` stage plans].
    #[arg(long, value_name = "FLOOR,CEILING")]
    pub altitude: Option<String>,
    /// Plan without the altitude band and the arena's bounds (the closed-form minimum snap).
    #[arg(long, conflicts_with = "altitude")]
    pub unbounded: bool,
    /// Keep-out columns (obstacle poles): "x,y,radius; ..." [m].
    #[arg(long, value_name = "X,Y,R; ...")]
    pub keep_out: Option<String>,
    /// Clearance added to every keep-out radius [m].
    #[arg(long, default_value_t = 0.3, value_name = "M")]
    pub margin: f64,
    /// Motor force band to plan within [N]: "MIN,MAX" [default: vehicle.toml's motor limits].
    #[arg(long, value_name = "MIN,MAX")]
    pub force_limits: Option<String>,
    /// Largest horizontal specific thrust to plan within, |p̈_xy + k ṗ_xy| [m/s²] (the mission's
    /// `[traj] max_accel_xy`) [default: only the force band limits it].
    #[arg(long, value_name = "M/S2")]
    pub max_accel_xy: Option<f64>,
    /// Start the search from this total time, spread over the segments by distance [s]
    /// (the seed paper started from 10 s).
    #[arg(long, value_name = "SECONDS")]
    pub initial_time: Option<f64>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Write the sampled trajectory (with the flatness feed-forward) as CSV here.
    #[arg(long, value_name = "PATH")]
    pub csv: Option<PathBuf>,
    /// Sample spacing of the CSV [s].
    #[arg(long, default_value_t = 0.01, value_name = "SECONDS")]
    pub csv_step: f64,
    #[command(flatten)]
    pub config: ConfigArgs,
}

fn numbers(s: &str, n: usize, what: &str) -> Result<Vec<f64>> {
    numbers_of(s, &[n], what)
}

fn numbers_of(s: &str, counts: &[usize], what: &str) -> Result<Vec<f64>> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .with_context(|| format!("{what}: `{}` is not a number", x.trim()))
        })
        .collect::<Result<_>>()?;
    if !counts.contains(&v.len()) {
        let want = counts
            .iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(" or ");
        bail!(
            "{what}: expected {want} comma-separated numbers, got {} in `{s}`",
            v.len()
        );
    }
    if let Some(x) = v.iter().find(|x| !x.is_finite()) {
        bail!("{what}: {x} is not finite");
    }
    Ok(v)
}

fn triple(s: &str, what: &str) -> Result<[f64; 3]> {
    let v = numbers(s, 3, what)?;
    Ok([v[0], v[1], v[2]])
}

fn pair(s: &str, what: &str) -> Result<[f64; 2]> {
    let v = numbers(s, 2, what)?;
    Ok([v[0], v[1]])
}

fn list<T>(s: &str, what: &str, f: impl Fn(&str, &str) -> Result<T>) -> Result<Vec<T>> {
    s.split(';')
        .map(str::trim)
        .filter(|p| !p.is_empty())
        .enumerate()
        .map(|(i, p)| f(p, &format!("{what} {}", i + 1)))
        .collect()
}

/// The problem the arguments describe, inside `cfg`'s arena (x, y in `[0, arena.size]`) and
/// altitude band unless `--unbounded`.
pub fn problem(a: &TrajArgs, cfg: &Config) -> Result<Problem> {
    let waypoints = list(&a.waypoints, "--waypoints: waypoint", |x, w| {
        let v = numbers_of(x, &[3, 4], w)?;
        Ok(Waypoint {
            position: [v[0], v[1], v[2]],
            yaw: v.get(3).map(|d| d.to_radians()),
        })
    })?;
    if waypoints.len() < 2 {
        bail!(
            "--waypoints: need at least two waypoints (start and goal) separated by ';', got {}",
            waypoints.len()
        );
    }
    let points: Vec<[f64; 3]> = waypoints.iter().map(|w| w.position).collect();
    let mut p = Problem::rest_to_rest(&points);
    p.waypoints = waypoints;
    if let Some(v) = &a.start_velocity {
        p.start.velocity = Some(triple(v, "--start-velocity")?);
    }
    if let Some(v) = &a.end_velocity {
        p.end.velocity = Some(triple(v, "--end-velocity")?);
    }
    if a.free_end {
        p.end = Boundary::free();
    }
    if let Some(s) = &a.altitude {
        let [lo, hi] = pair(s, "--altitude")?;
        if lo > hi {
            bail!("--altitude: the floor {lo} m is above the ceiling {hi} m");
        }
        p.constraints.altitude = Some([lo, hi]);
    } else if !a.unbounded {
        p.constraints.altitude = Some(cfg.mission.traj.altitude_limits);
    }
    if !a.unbounded {
        let size = cfg.arena.size;
        for (i, w) in p.waypoints.iter().enumerate() {
            let [x, y, _] = w.position;
            if !(0.0..=size).contains(&x) || !(0.0..=size).contains(&y) {
                bail!(
                    "--waypoints: waypoint {} ({x}, {y}) lies outside the {size} m arena (arena.toml; --unbounded plans anyway)",
                    i + 1
                );
            }
        }
        let [lo, hi] = p.constraints.altitude.unwrap_or([f64::MIN, f64::MAX]);
        p.constraints.corridors = (0..p.waypoints.len() - 1)
            .map(|segment| traj::Corridor {
                segment,
                min: [0.0, 0.0, lo],
                max: [size, size, hi],
            })
            .collect();
    }
    if let Some(s) = &a.keep_out {
        p.constraints.keep_out = list(s, "--keep-out: column", |x, w| {
            let v = triple(x, w)?;
            if v[2] <= 0.0 {
                bail!("{w}: the radius must be positive, got {}", v[2]);
            }
            Ok(Column {
                centre: [v[0], v[1]],
                radius: v[2],
            })
        })?;
    }
    if !(a.margin.is_finite() && a.margin >= 0.0) {
        bail!("--margin must be >= 0 m, got {}", a.margin);
    }
    p.constraints.keep_out_margin = a.margin;
    Ok(p)
}

/// A planned trajectory: what `m7 traj --json` prints and the samples its `--csv` writes.
pub struct Solved {
    /// The `--json` object.
    pub summary: serde_json::Value,
    /// The trajectory.
    pub trajectory: traj::Trajectory,
    /// The planner's model of the vehicle.
    pub model: Model,
}

/// Plans as `m7 traj` does (the Python bindings' `m7.traj.plan`).
pub fn solve(a: &TrajArgs) -> Result<Solved> {
    let dir = a
        .config
        .config_dir
        .clone()
        .unwrap_or_else(config::default_dir);
    let cfg = Config::load(&dir, &a.config.overrides)?;
    let problem = problem(a, &cfg)?;
    let model = Model::new(&stack::traj_stage::planner_vehicle(&cfg.vehicle))
        .map_err(|e| anyhow::anyhow!("vehicle.toml: {e}"))?;
    let mut opts = MinTimeOptions::default();
    if let Some(s) = &a.force_limits {
        opts.force_limits = Some(pair(s, "--force-limits")?);
    }
    if let Some(a) = a.max_accel_xy {
        if !(a.is_finite() && a > 0.0) {
            bail!("--max-accel-xy must be a positive number of m/s², got {a}");
        }
        opts.max_horizontal_accel = Some(a);
    }
    if let Some(t) = a.initial_time {
        if !(t.is_finite() && t > 0.0) {
            bail!("--initial-time must be a positive number of seconds, got {t}");
        }
        let d: Vec<f64> = problem
            .segment_lengths()
            .iter()
            .map(|l| l.max(1e-3))
            .collect();
        let total: f64 = d.iter().sum();
        opts.initial_durations = Some(d.iter().map(|x| x / total * t).collect());
    }
    if !(a.csv_step.is_finite() && a.csv_step > 0.0) {
        bail!("--csv-step must be positive, got {}", a.csv_step);
    }
    let wall = std::time::Instant::now();
    let r = plan_min_time(&problem, &model, &opts).context("planning failed")?;
    let solve_ms = wall.elapsed().as_secs_f64() * 1e3;
    let summary = serde_json::json!({
        "segments": r.trajectory.segments(),
        "duration_s": r.total_time,
        "segment_durations_s": r.trajectory.durations,
        "solve_ms": solve_ms,
        "solves": r.solves,
        "peak_motor_force_n": r.peak_motor_force,
        "min_motor_force_n": r.min_motor_force,
        "force_limits_n": r.force_limits,
        "peak_horizontal_accel_mps2": r.peak_horizontal_accel,
        "verified_samples": r.verified_samples,
    });
    Ok(Solved {
        summary,
        trajectory: r.trajectory,
        model,
    })
}

/// The CSV's columns, in order.
pub const SAMPLE_COLUMNS: &str =
    "t,x,y,z,vx,vy,vz,ax,ay,az,jx,jy,jz,sx,sy,sz,yaw,yaw_rate,qw,qx,qy,qz,p,q,r,thrust,f1,f2,f3,f4";

/// The trajectory sampled every `step` seconds from 0 to its end (inclusive), one row of
/// [`SAMPLE_COLUMNS`] per sample: flat outputs and the flatness feed-forward (attitude,
/// body rates, collective thrust, motor forces; NaN where it does not exist).
pub fn samples(tr: &traj::Trajectory, model: &Model, step: f64) -> Vec<[f64; 30]> {
    let mut out = Vec::new();
    let n = (tr.duration() / step).floor() as usize;
    for k in 0..=n + 1 {
        let t = (k as f64 * step).min(tr.duration());
        let (s, f) = tr.sample_flat(model, t);
        let mut row = [f64::NAN; 30];
        row[0] = t;
        for (i, v) in [s.position, s.velocity, s.acceleration, s.jerk, s.snap]
            .iter()
            .enumerate()
        {
            row[1 + 3 * i..4 + 3 * i].copy_from_slice(v);
        }
        row[16] = s.yaw;
        row[17] = s.yaw_rate;
        if let Some(f) = f {
            row[18..22].copy_from_slice(&f.attitude);
            row[22..25].copy_from_slice(&f.body_rate);
            row[25] = f.collective_thrust;
            row[26..30].copy_from_slice(&f.motor_forces);
        }
        out.push(row);
        if t >= tr.duration() {
            break;
        }
    }
    out
}

/// `m7 traj`.
pub fn run(a: TrajArgs) -> Result<()> {
    let Solved {
        summary,
        trajectory,
        model,
    } = solve(&a)?;
    let r = &summary;
    if let Some(path) = &a.csv {
        write_csv(path, &trajectory, &model, a.csv_step)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(r)?);
    } else {
        let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "{} segments, {:.3} s ({}), solved in {:.2} ms ({} minimum-snap solves)",
            trajectory.segments(),
            f("duration_s"),
            trajectory
                .durations
                .iter()
                .map(|d| format!("{d:.3}"))
                .collect::<Vec<_>>()
                .join(" + "),
            f("solve_ms"),
            r["solves"]
        );
        println!(
            "motor force: peak {:.2} N, minimum {:.2} N (limits {:.2}..{:.2} N, checked at {} instants, 1 ms apart)",
            f("peak_motor_force_n"),
            f("min_motor_force_n"),
            r["force_limits_n"][0].as_f64().unwrap_or(f64::NAN),
            r["force_limits_n"][1].as_f64().unwrap_or(f64::NAN),
            r["verified_samples"]
        );
    }
    Ok(())
}

fn write_csv(path: &PathBuf, tr: &traj::Trajectory, model: &Model, step: f64) -> Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(w, "{SAMPLE_COLUMNS}")?;
    for row in samples(tr, model, step) {
        let line: Vec<String> = row.iter().map(|x| format!("{x:.6}")).collect();
        writeln!(w, "{}", line.join(","))?;
    }
    w.flush()?;
    Ok(())
}
