//! `m7 campaign --seeds 1-20`: one truth-only game per seed, each a child `m7 sim` process,
//! a few at a time; the games' summaries aggregated into one JSON (mean targets over green with
//! its 95 % confidence interval, crashes, violations, the closest approach to an obstacle, the
//! herding curve), optionally a CSV with a row per game and a PNG with two plots.
//!
//! A game counts when its child wrote a summary, even if it exited non-zero (a crash of the
//! drone ends `m7 sim` with an error after writing the summary); a seed whose child wrote none
//! is reported with the last lines of its output, the campaign goes on, writes its outputs and
//! then exits non-zero.

use crate::ConfigArgs;
use anyhow::{Context, Result, anyhow, bail, ensure};
use clap::Args;
use serde_json::{Value, json};
use stack::config::{self, Config};
use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

/// `m7 campaign`: options.
#[derive(Args, Debug, Clone)]
pub struct CampaignArgs {
    /// Seeds to play: A-B (inclusive), a comma list (1,4,7) or one seed.
    #[arg(long, value_name = "SEEDS")]
    pub seeds: String,
    /// Games at a time [default: the number of CPUs].
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// Pass --perfect-info to every game.
    #[arg(long)]
    pub perfect_info: bool,
    /// Game length in seconds [default: mission.toml's duration].
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Write the campaign's summary (JSON) here.
    #[arg(long, value_name = "PATH")]
    pub summary_json: PathBuf,
    /// Also write one CSV row per game here.
    #[arg(long, value_name = "PATH")]
    pub csv: Option<PathBuf>,
    /// Also draw the targets over green per game and the herding curve into this PNG.
    #[arg(long, value_name = "PATH")]
    pub plot: Option<PathBuf>,
    /// Keep every game's MCAP log, summary and output in this folder (else they are deleted).
    #[arg(long, value_name = "DIR")]
    pub keep_logs: Option<PathBuf>,
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// Lines of a failed game's output that the campaign reports.
const TAIL_LINES: usize = 12;
/// The herding curve's step [s].
const CURVE_STEP_S: f64 = 10.0;

/// `m7 campaign`.
pub fn run(args: CampaignArgs) -> Result<()> {
    let wall = Instant::now();
    let seeds = parse_seeds(&args.seeds)?;
    let jobs = match args.jobs {
        Some(0) => bail!("--jobs must be at least 1"),
        Some(j) => j,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    }
    .min(seeds.len());
    if let Some(d) = args.duration {
        ensure!(
            d.is_finite() && d > 0.0,
            "--duration must be a positive number of seconds, not {d}"
        );
    }
    if let Some(o) = args
        .config
        .overrides
        .iter()
        .find(|o| o.trim_start().starts_with("arena.seed"))
    {
        bail!("--set {o}: a campaign chooses each game's seed; use --seeds");
    }
    // The configuration every game will load (a bad --set or --config-dir fails here, before
    // any game starts), and the game length the games' ends are judged against.
    let dir = args
        .config
        .config_dir
        .clone()
        .unwrap_or_else(config::default_dir);
    let mut overrides = args.config.overrides.clone();
    if let Some(d) = args.duration {
        overrides.push(format!("mission.duration={d:?}"));
    }
    let duration = Config::load(&dir, &overrides)
        .context("the games' configuration")?
        .mission
        .duration;
    probe_output(&args.summary_json, "--summary-json")?;
    if let Some(p) = &args.csv {
        probe_output(p, "--csv")?;
    }
    if let Some(p) = &args.plot {
        probe_output(p, "--plot")?;
    }
    let exe = std::env::current_exe().context("cannot find the m7 executable to run the games")?;
    let work = match &args.keep_logs {
        Some(d) => {
            std::fs::create_dir_all(d)
                .with_context(|| format!("--keep-logs: cannot create {}", d.display()))?;
            probe_output(&d.join(".m7-campaign-probe"), "--keep-logs")?;
            WorkDir {
                path: d.clone(),
                keep: true,
            }
        }
        None => WorkDir::temp()?,
    };

    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        if let Err(e) = ctrlc::set_handler(move || {
            if s.swap(true, Ordering::SeqCst) {
                eprintln!("second interrupt: stopping the campaign without writing its outputs");
                std::process::exit(130);
            }
            eprintln!(
                "interrupt: no new games start; waiting for the running ones (again to quit at once)"
            );
        }) {
            tracing::warn!("no Ctrl-C handler for the campaign: {e}");
        }
    }

    let pb = indicatif::ProgressBar::with_draw_target(
        Some(seeds.len() as u64),
        indicatif::ProgressDrawTarget::stderr(),
    );
    pb.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} campaign [{bar:30}] {pos}/{len} games, {msg} ({elapsed} wall, {eta} left)",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    pb.set_message("mean over green -");
    pb.enable_steady_tick(Duration::from_millis(200));
    println!(
        "campaign: {} games ({}), {jobs} at a time, {duration} s each{}; game logs in {}",
        seeds.len(),
        describe_seeds(&seeds),
        if args.perfect_info {
            ", perfect info"
        } else {
            ""
        },
        work.path.display()
    );

    let child = ChildSpec {
        exe,
        dir: work.path.clone(),
        keep_logs: work.keep,
        duration: args.duration,
        perfect_info: args.perfect_info,
        config: args.config.clone(),
    };
    let mut outcomes: Vec<Option<Outcome>> = vec![None; seeds.len()];
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::channel::<(usize, Outcome)>();
    std::thread::scope(|s| {
        for _ in 0..jobs {
            let tx = tx.clone();
            let (next, stop, seeds, child) = (&next, &stop, &seeds, &child);
            s.spawn(move || {
                while !stop.load(Ordering::SeqCst) {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(&seed) = seeds.get(i) else { break };
                    if tx.send((i, child.play(seed))).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let (mut sum, mut n) = (0.0, 0usize);
        for (i, outcome) in rx {
            match &outcome {
                Outcome::Game(g) => {
                    sum += g.targets_over_green as f64;
                    n += 1;
                }
                // Not `pb.println`: that prints nothing while stderr is no terminal.
                Outcome::Failed(f) => pb.suspend(|| {
                    eprintln!(
                        "seed {}: {}; its last output:\n{}",
                        f.seed,
                        f.why,
                        indent(&f.tail)
                    )
                }),
            }
            outcomes[i] = Some(outcome);
            pb.inc(1);
            if n > 0 {
                pb.set_message(format!("mean over green {:.2}", sum / n as f64));
            }
        }
    });
    pb.finish_and_clear();
    let interrupted = stop.load(Ordering::SeqCst);
    let skipped: Vec<u64> = seeds
        .iter()
        .zip(&outcomes)
        .filter(|(_, o)| o.is_none())
        .map(|(s, _)| *s)
        .collect();
    let outcomes: Vec<Outcome> = outcomes.into_iter().flatten().collect();
    let report = Report::new(
        &seeds,
        &outcomes,
        duration,
        args.perfect_info,
        wall.elapsed().as_secs_f64(),
        interrupted,
        skipped,
    );

    write_file(
        &args.summary_json,
        serde_json::to_string_pretty(&report.to_json())? + "\n",
    )?;
    if let Some(p) = &args.csv {
        write_file(p, report.csv())?;
    }
    if let Some(p) = &args.plot {
        plot::draw(p, &report).with_context(|| format!("cannot draw the plot {}", p.display()))?;
    }
    print!("{}", report.human());
    println!("summary: {}", args.summary_json.display());
    let failed = report.failed_seeds();
    work.finish(&failed);
    if !failed.is_empty() {
        bail!(
            "{} of {} games wrote no summary ({})",
            failed.len(),
            seeds.len(),
            describe_seeds(&failed)
        );
    }
    if interrupted {
        bail!(
            "stopped by a signal after {} of {} games",
            report.games.len(),
            seeds.len()
        );
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Seeds

/// `A-B` (inclusive), `1,4,7` (each part a number or a range) or `N`; no seed twice.
pub fn parse_seeds(s: &str) -> Result<Vec<u64>> {
    let s = s.trim();
    ensure!(
        !s.is_empty(),
        "--seeds is empty: give A-B, a comma list like 1,4,7, or one seed"
    );
    let num = |p: &str| -> Result<u64> {
        let p = p.trim();
        p.parse::<u64>()
            .map_err(|_| anyhow!("--seeds {s}: `{p}` is not a seed (a whole number ≥ 0)"))
    };
    let mut seeds = Vec::new();
    for part in s.split(',') {
        let part = part.trim();
        ensure!(
            !part.is_empty(),
            "--seeds {s}: an empty item in the comma list"
        );
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                ensure!(a <= b, "--seeds {s}: the range {a}-{b} runs backwards");
                ensure!(
                    b - a < 1_000_000,
                    "--seeds {s}: the range {a}-{b} has more than a million seeds"
                );
                seeds.extend(a..=b);
            }
            None => seeds.push(num(part)?),
        }
    }
    let mut seen = HashSet::new();
    for &x in &seeds {
        ensure!(seen.insert(x), "--seeds {s}: seed {x} is listed twice");
    }
    Ok(seeds)
}

/// `1-5`, `1, 4, 7` or `1-3, 7` (consecutive runs shortened).
fn describe_seeds(seeds: &[u64]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < seeds.len() {
        let mut j = i;
        while j + 1 < seeds.len() && seeds[j + 1] == seeds[j] + 1 {
            j += 1;
        }
        parts.push(if j > i + 1 {
            format!("{}-{}", seeds[i], seeds[j])
        } else if j == i + 1 {
            format!("{}, {}", seeds[i], seeds[j])
        } else {
            seeds[i].to_string()
        });
        i = j + 1;
    }
    if parts.is_empty() {
        "none".into()
    } else {
        format!(
            "seed{} {}",
            if seeds.len() == 1 { "" } else { "s" },
            parts.join(", ")
        )
    }
}

// ---------------------------------------------------------------------------------------------
// Statistics

/// ln Γ(x), x > 0 (Lanczos, g = 7, 9 terms; relative error about 1e-15).
fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x) Γ(1 - x) = π / sin(πx).
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The continued fraction of the incomplete beta function (modified Lentz).
fn beta_cf(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=300 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// The regularized incomplete beta function I_x(a, b).
fn inc_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let front =
        (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_cf(a, b, x) / a
    } else {
        1.0 - front * beta_cf(b, a, 1.0 - x) / b
    }
}

/// P(T ≤ t) for Student's t with `df` degrees of freedom.
fn t_cdf(t: f64, df: f64) -> f64 {
    let tail = 0.5 * inc_beta(df / 2.0, 0.5, df / (df + t * t));
    if t >= 0.0 { 1.0 - tail } else { tail }
}

/// The `p` quantile of Student's t with `df` > 0 degrees of freedom (the t CDF inverted by
/// bisection to 1e-12).
pub fn t_quantile(p: f64, df: f64) -> f64 {
    assert!(p > 0.0 && p < 1.0 && df > 0.0, "t_quantile({p}, {df})");
    if p < 0.5 {
        return -t_quantile(1.0 - p, df);
    }
    let mut hi = 1.0;
    while t_cdf(hi, df) < p && hi < 1e12 {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    while hi - lo > 1e-12 * hi.max(1.0) {
        let mid = 0.5 * (lo + hi);
        if t_cdf(mid, df) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Mean, sample standard deviation and the half-width of the 95 % confidence interval of the
/// mean (t quantile for n − 1 degrees of freedom × sd / √n); `None` where undefined (no values;
/// sd and the interval for a single value).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    pub n: usize,
    pub mean: Option<f64>,
    pub sd: Option<f64>,
    pub ci95: Option<f64>,
}

pub fn stats(xs: &[f64]) -> Stats {
    let n = xs.len();
    if n == 0 {
        return Stats {
            n,
            mean: None,
            sd: None,
            ci95: None,
        };
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return Stats {
            n,
            mean: Some(mean),
            sd: None,
            ci95: None,
        };
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let sd = var.sqrt();
    Stats {
        n,
        mean: Some(mean),
        sd: Some(sd),
        ci95: Some(t_quantile(0.975, (n - 1) as f64) * sd / (n as f64).sqrt()),
    }
}

fn mean(xs: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = xs.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

// ---------------------------------------------------------------------------------------------
// Games and the report

/// One game's figures, read from its `m7 sim` summary (a missing or null key reads as 0, false,
/// none).
#[derive(Debug, Clone, PartialEq)]
pub struct Game {
    pub seed: u64,
    pub targets_over_green: u64,
    pub targets_lost: u64,
    pub top_touches: u64,
    pub blocks: u64,
    pub violations: u64,
    pub drone_crashed: bool,
    pub min_obstacle_clearance_m: Option<f64>,
    /// Game times at which a target crossed the green edge; `None` when the summary has none.
    pub scored_at_s: Option<Vec<f64>>,
    pub sim_seconds: f64,
    pub wall_seconds: f64,
    pub interrupted: bool,
    pub failed_stage: Option<Value>,
}

/// A count: a number, or the length of a list, or the sum of an object's counts.
fn count(v: Option<&Value>) -> u64 {
    match v {
        Some(Value::Number(n)) => n
            .as_u64()
            .unwrap_or_else(|| n.as_f64().map_or(0, |f| f.max(0.0).round() as u64)),
        Some(Value::Array(a)) => a.len() as u64,
        Some(Value::Object(o)) => o.values().map(|v| count(Some(v))).sum(),
        _ => 0,
    }
}

impl Game {
    /// `seed`: the seed the campaign gave the game.
    pub fn from_summary(seed: u64, s: &Value) -> Game {
        let f = |k: &str| s.get(k).and_then(Value::as_f64);
        let b = |k: &str| s.get(k).and_then(Value::as_bool).unwrap_or(false);
        Game {
            seed,
            targets_over_green: count(s.get("targets_over_green")),
            targets_lost: count(s.get("targets_lost")),
            top_touches: count(s.get("top_touches")),
            blocks: count(s.get("blocks")),
            violations: count(s.get("violations")),
            drone_crashed: b("drone_crashed"),
            min_obstacle_clearance_m: f("min_obstacle_clearance_m").filter(|x| x.is_finite()),
            scored_at_s: s
                .get("scored_at_s")
                .and_then(Value::as_array)
                .map(|a| a.iter().filter_map(Value::as_f64).collect()),
            sim_seconds: f("sim_seconds").unwrap_or(0.0),
            wall_seconds: f("wall_seconds").unwrap_or(0.0),
            interrupted: b("interrupted"),
            failed_stage: s.get("failed_stage").filter(|v| !v.is_null()).cloned(),
        }
    }

    /// Ended before the game's `duration` (more than 1 s short), by a signal or by a stage's
    /// failure.
    pub fn ended_early(&self, duration: f64) -> bool {
        self.sim_seconds < duration - 1.0 || self.interrupted || self.failed_stage.is_some()
    }

    fn to_json(&self, duration: f64) -> Value {
        json!({
            "seed": self.seed,
            "targets_over_green": self.targets_over_green,
            "targets_lost": self.targets_lost,
            "top_touches": self.top_touches,
            "blocks": self.blocks,
            "violations": self.violations,
            "drone_crashed": self.drone_crashed,
            "min_obstacle_clearance_m": self.min_obstacle_clearance_m,
            "sim_seconds": self.sim_seconds,
            "wall_seconds": self.wall_seconds,
            "ended_early": self.ended_early(duration),
        })
    }
}

/// A seed whose game wrote no summary.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    pub seed: u64,
    /// How the child ended, and why no summary was read.
    pub why: String,
    /// The last lines of its output.
    pub tail: String,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Game(Game),
    Failed(Failure),
}

impl Outcome {
    /// The outcome of a child that ended with `status`, from its summary file's text (`None`:
    /// not written) and its output's last lines.
    pub fn read(seed: u64, status: &str, summary: Option<&str>, tail: String) -> Outcome {
        let failed = |why: String| {
            Outcome::Failed(Failure {
                seed,
                why: format!("{status}; {why}"),
                tail: tail.clone(),
            })
        };
        match summary {
            None => failed("it wrote no summary".into()),
            Some(text) => match serde_json::from_str::<Value>(text) {
                Ok(v) if v.is_object() => Outcome::Game(Game::from_summary(seed, &v)),
                Ok(_) => failed("its summary is not a JSON object".into()),
                Err(e) => failed(format!("its summary is not JSON: {e}")),
            },
        }
    }
}

/// The campaign's figures.
#[derive(Debug, Clone)]
pub struct Report {
    pub seeds: Vec<u64>,
    pub games: Vec<Game>,
    pub failures: Vec<Failure>,
    /// Seeds never started (the campaign was interrupted).
    pub skipped: Vec<u64>,
    pub duration: f64,
    pub perfect_info: bool,
    pub wall_seconds: f64,
    pub interrupted: bool,
    pub over_green: Stats,
    pub herding_curve: Vec<(f64, f64)>,
    /// Games whose summary has `scored_at_s` (those the herding curve averages).
    pub herding_games: usize,
}

impl Report {
    pub fn new(
        seeds: &[u64],
        outcomes: &[Outcome],
        duration: f64,
        perfect_info: bool,
        wall_seconds: f64,
        interrupted: bool,
        skipped: Vec<u64>,
    ) -> Report {
        let mut games = Vec::new();
        let mut failures = Vec::new();
        for o in outcomes {
            match o {
                Outcome::Game(g) => games.push(g.clone()),
                Outcome::Failed(f) => failures.push(f.clone()),
            }
        }
        let over: Vec<f64> = games.iter().map(|g| g.targets_over_green as f64).collect();
        let (herding_curve, herding_games) = herding_curve(&games, duration);
        Report {
            seeds: seeds.to_vec(),
            over_green: stats(&over),
            games,
            failures,
            skipped,
            duration,
            perfect_info,
            wall_seconds,
            interrupted,
            herding_curve,
            herding_games,
        }
    }

    pub fn failed_seeds(&self) -> Vec<u64> {
        self.failures.iter().map(|f| f.seed).collect()
    }

    fn mean_of(&self, f: impl Fn(&Game) -> u64) -> Option<f64> {
        mean(self.games.iter().map(|g| f(g) as f64))
    }

    pub fn crashes(&self) -> usize {
        self.games.iter().filter(|g| g.drone_crashed).count()
    }

    pub fn total_violations(&self) -> u64 {
        self.games.iter().map(|g| g.violations).sum()
    }

    pub fn ended_early(&self) -> usize {
        self.games
            .iter()
            .filter(|g| g.ended_early(self.duration))
            .count()
    }

    pub fn min_clearance(&self) -> Option<f64> {
        self.games
            .iter()
            .filter_map(|g| g.min_obstacle_clearance_m)
            .reduce(f64::min)
    }

    pub fn to_json(&self) -> Value {
        json!({
            "games": self.games.len(),
            "seeds": self.seeds,
            "perfect_info": self.perfect_info,
            "duration_s": self.duration,
            "mean_targets_over_green": self.over_green.mean,
            "ci95_targets_over_green": self.over_green.ci95,
            "sd_targets_over_green": self.over_green.sd,
            "mean_targets_lost": self.mean_of(|g| g.targets_lost),
            "mean_top_touches": self.mean_of(|g| g.top_touches),
            "mean_blocks": self.mean_of(|g| g.blocks),
            "total_violations": self.total_violations(),
            "crashes": self.crashes(),
            "runs_ended_early": self.ended_early(),
            "min_obstacle_clearance_m": self.min_clearance(),
            "failed_seeds": self.failed_seeds(),
            "failures": self.failures.iter().map(|f| json!({
                "seed": f.seed, "why": f.why, "output_tail": f.tail,
            })).collect::<Vec<_>>(),
            "interrupted": self.interrupted,
            "skipped_seeds": self.skipped,
            "wall_seconds": self.wall_seconds,
            "herding_games": self.herding_games,
            "herding_curve": self.herding_curve.iter().map(|(t, m)| json!({
                "t_s": t, "mean_targets_over_green": m,
            })).collect::<Vec<_>>(),
            "per_game": self.games.iter().map(|g| g.to_json(self.duration)).collect::<Vec<_>>(),
        })
    }

    /// One row per game.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "seed,targets_over_green,targets_lost,top_touches,blocks,violations,drone_crashed,\
             min_obstacle_clearance_m,sim_seconds,wall_seconds,ended_early\n",
        );
        for g in &self.games {
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{},{},{},{}",
                g.seed,
                g.targets_over_green,
                g.targets_lost,
                g.top_touches,
                g.blocks,
                g.violations,
                g.drone_crashed,
                g.min_obstacle_clearance_m
                    .map_or(String::new(), |x| x.to_string()),
                g.sim_seconds,
                g.wall_seconds,
                g.ended_early(self.duration),
            );
        }
        s
    }

    /// The few lines a person reads.
    pub fn human(&self) -> String {
        let opt =
            |x: Option<f64>, digits: usize| x.map_or("-".to_string(), |x| format!("{x:.digits$}"));
        let mut s = String::new();
        let _ = writeln!(
            s,
            "games: {} of {}{}{}",
            self.games.len(),
            self.seeds.len(),
            if self.perfect_info {
                ", perfect info"
            } else {
                ""
            },
            if self.interrupted {
                ", interrupted"
            } else {
                ""
            }
        );
        let st = &self.over_green;
        let _ = match (st.mean, st.ci95, st.sd) {
            (Some(m), Some(c), Some(sd)) => writeln!(
                s,
                "targets over green: {m:.2} ± {c:.2} a game (95 % CI {:.2}..{:.2}; sd {sd:.2})",
                m - c,
                m + c
            ),
            (Some(m), ..) => writeln!(
                s,
                "targets over green: {m:.2} (one game: no confidence interval)"
            ),
            _ => writeln!(s, "targets over green: - (no games)"),
        };
        let _ = writeln!(
            s,
            "targets lost {}, top touches {}, blocks {} a game",
            opt(self.mean_of(|g| g.targets_lost), 2),
            opt(self.mean_of(|g| g.top_touches), 1),
            opt(self.mean_of(|g| g.blocks), 1),
        );
        let _ = writeln!(
            s,
            "crashes: {}, violations: {}, ended early: {}, min obstacle clearance: {}",
            self.crashes(),
            self.total_violations(),
            self.ended_early(),
            self.min_clearance()
                .map_or("-".to_string(), |c| format!("{c:.2} m")),
        );
        if !self.failures.is_empty() {
            let _ = writeln!(
                s,
                "no summary from {}",
                describe_seeds(&self.failed_seeds())
            );
        }
        if !self.skipped.is_empty() {
            let _ = writeln!(s, "not played: {}", describe_seeds(&self.skipped));
        }
        let _ = writeln!(s, "wall time: {:.1} s", self.wall_seconds);
        s
    }
}

/// The mean number of targets over green at game time t = 0, 10, 20, … s and at `duration`,
/// over the games whose summary has `scored_at_s` (their count is the second value); a target
/// counts from the time it crossed the green edge on.
pub fn herding_curve(games: &[Game], duration: f64) -> (Vec<(f64, f64)>, usize) {
    let with: Vec<&Vec<f64>> = games
        .iter()
        .filter_map(|g| g.scored_at_s.as_ref())
        .collect();
    if with.is_empty() || duration.is_nan() || duration < 0.0 {
        return (Vec::new(), 0);
    }
    let mut times: Vec<f64> = (0..)
        .map(|k| k as f64 * CURVE_STEP_S)
        .take_while(|t| *t <= duration + 1e-9)
        .collect();
    if times.last().is_none_or(|t| duration - t > 1e-9) {
        times.push(duration);
    }
    let n = with.len() as f64;
    let curve = times
        .into_iter()
        .map(|t| {
            let over: usize = with
                .iter()
                .map(|s| s.iter().filter(|x| **x <= t + 1e-9).count())
                .sum();
            (t, over as f64 / n)
        })
        .collect();
    (curve, with.len())
}

// ---------------------------------------------------------------------------------------------
// Running the games

/// How to run one game.
struct ChildSpec {
    exe: PathBuf,
    dir: PathBuf,
    keep_logs: bool,
    duration: Option<f64>,
    perfect_info: bool,
    config: ConfigArgs,
}

impl ChildSpec {
    fn command(&self, seed: u64, summary: &Path, mcap: &Path) -> Command {
        let mut c = Command::new(&self.exe);
        c.arg("sim")
            .arg("--seed")
            .arg(seed.to_string())
            .arg("--no-render")
            .arg("--summary-json")
            .arg(summary)
            .arg("--log")
            .arg(mcap);
        if let Some(d) = self.duration {
            c.arg("--duration").arg(d.to_string());
        }
        if self.perfect_info {
            c.arg("--perfect-info");
        }
        if let Some(d) = &self.config.config_dir {
            c.arg("--config-dir").arg(d);
        }
        for o in &self.config.overrides {
            c.arg("--set").arg(o);
        }
        // Plain text in the captured output.
        c.env("NO_COLOR", "1").stdin(Stdio::null());
        c
    }

    /// Plays `seed` to the end; never fails (a game that could not be played is a `Failed`).
    fn play(&self, seed: u64) -> Outcome {
        let summary = self.dir.join(format!("seed{seed}.json"));
        let mcap = self.dir.join(format!("seed{seed}.mcap"));
        let out = self.dir.join(format!("seed{seed}.log"));
        // A summary left by an earlier campaign in --keep-logs must not count for this one.
        let _ = std::fs::remove_file(&summary);
        let failed = |why: String| {
            Outcome::Failed(Failure {
                seed,
                why,
                tail: String::new(),
            })
        };
        let file = match std::fs::File::create(&out) {
            Ok(f) => f,
            Err(e) => return failed(format!("cannot create {}: {e}", out.display())),
        };
        let err = match file.try_clone() {
            Ok(f) => f,
            Err(e) => return failed(format!("cannot share {}: {e}", out.display())),
        };
        let mut c = self.command(seed, &summary, &mcap);
        c.stdout(file).stderr(err);
        let status = match c.status() {
            Ok(s) => s,
            Err(e) => return failed(format!("cannot start {}: {e}", self.exe.display())),
        };
        if !self.keep_logs {
            let _ = std::fs::remove_file(&mcap);
        }
        let text = std::fs::read_to_string(&summary).ok();
        let tail = std::fs::read(&out)
            .map(|b| tail_lines(&String::from_utf8_lossy(&b), TAIL_LINES))
            .unwrap_or_default();
        Outcome::read(seed, &describe_status(status), text.as_deref(), tail)
    }
}

fn describe_status(s: ExitStatus) -> String {
    if let Some(c) = s.code() {
        return format!("exit code {c}");
    }
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        if let Some(sig) = s.signal() {
            return format!("killed by signal {sig}");
        }
    }
    s.to_string()
}

/// The last `n` non-empty lines of `text`, without terminal escape sequences.
fn tail_lines(text: &str, n: usize) -> String {
    let lines: Vec<String> = text
        .lines()
        .map(strip_ansi)
        .filter(|l| !l.trim().is_empty())
        .collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

fn strip_ansi(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            if chars.next() == Some('[') {
                for c in chars.by_ref() {
                    if c.is_ascii_alphabetic() {
                        break;
                    }
                }
            }
        } else if c != '\r' {
            out.push(c);
        }
    }
    out
}

fn indent(s: &str) -> String {
    if s.is_empty() {
        return "    (no output)".into();
    }
    s.lines()
        .map(|l| format!("    {l}"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The folder the games write into: `--keep-logs`, or a fresh temporary one.
struct WorkDir {
    path: PathBuf,
    keep: bool,
}

impl WorkDir {
    fn temp() -> Result<WorkDir> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let path =
            std::env::temp_dir().join(format!("m7-campaign-{}-{nanos:08x}", std::process::id()));
        std::fs::create_dir_all(&path)
            .with_context(|| format!("cannot create the folder {}", path.display()))?;
        Ok(WorkDir { path, keep: false })
    }

    /// A temporary folder goes, except the output of the games in `failed`.
    fn finish(&self, failed: &[u64]) {
        if self.keep {
            let _ = std::fs::remove_file(self.path.join(".m7-campaign-probe"));
            return;
        }
        if failed.is_empty() {
            let _ = std::fs::remove_dir_all(&self.path);
            return;
        }
        let keep: HashSet<String> = failed.iter().map(|s| format!("seed{s}.log")).collect();
        if let Ok(entries) = std::fs::read_dir(&self.path) {
            for e in entries.flatten() {
                if !keep.contains(&e.file_name().to_string_lossy().to_string()) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        println!(
            "the output of the games without a summary is in {}",
            self.path.display()
        );
    }
}

/// Fails unless `path` can be written (its folder is created); leaves no new file behind.
fn probe_output(path: &Path, what: &str) -> Result<()> {
    if path.is_dir() {
        bail!("{what} {}: is a folder", path.display());
    }
    if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d)
            .with_context(|| format!("{what} {}: cannot create {}", path.display(), d.display()))?;
    }
    let existed = path.exists();
    std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(path)
        .with_context(|| format!("{what} {}: cannot write there", path.display()))?;
    if !existed {
        let _ = std::fs::remove_file(path);
    }
    Ok(())
}

fn write_file(path: &Path, text: String) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

// ---------------------------------------------------------------------------------------------
// The plot

mod plot {
    use super::Report;
    use anyhow::{Context, Result, anyhow};
    use plotters::coord::ranged1d::SegmentValue;
    use plotters::prelude::*;
    use std::path::Path;

    /// Noto Sans Regular (SIL Open Font License 1.1, the licence in the file's name table),
    /// cut down to ASCII and a few signs.
    static FONT: &[u8] = include_bytes!("../../assets/fonts/NotoSans-Regular-subset.ttf");
    const FAMILY: &str = "sans-serif";
    const SIZE: (u32, u32) = (1400, 560);

    fn register_font() -> Result<()> {
        static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        let ok = *DONE.get_or_init(|| {
            plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok()
        });
        if ok {
            Ok(())
        } else {
            Err(anyhow!("the built-in font does not load"))
        }
    }

    /// Two panels: targets over green per game with the mean, and the herding curve.
    pub fn draw(path: &Path, r: &Report) -> Result<()> {
        let rgb = render(r)?;
        let file = std::fs::File::create(path)?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), SIZE.0, SIZE.1);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header()?;
        w.write_image_data(&rgb)?;
        w.finish()?;
        Ok(())
    }

    /// The picture as RGB8 rows.
    pub fn render(r: &Report) -> Result<Vec<u8>> {
        register_font()?;
        let mut buf = vec![255u8; (SIZE.0 * SIZE.1 * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
            root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
            let (left, right) = root.split_horizontally(SIZE.0 / 2);
            per_game(&left, r).context("the per-game panel")?;
            curve(&right, r).context("the herding-curve panel")?;
            root.present().map_err(|e| anyhow!("{e}"))?;
        }
        Ok(buf)
    }

    fn y_top(r: &Report) -> f64 {
        r.games
            .iter()
            .map(|g| g.targets_over_green as f64)
            .fold(10.0, f64::max)
    }

    fn per_game(
        area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
        r: &Report,
    ) -> Result<()> {
        let n = r.games.len().max(1) as u32;
        let title = match (r.over_green.mean, r.over_green.ci95) {
            (Some(m), Some(c)) => format!(
                "targets over green: {m:.2} ± {c:.2} (95 % CI, {} games)",
                r.games.len()
            ),
            (Some(m), None) => format!("targets over green: {m:.2} (1 game)"),
            _ => "targets over green: no games".into(),
        };
        let mut chart = ChartBuilder::on(area)
            .caption(title, (FAMILY, 22))
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(48)
            .build_cartesian_2d((0u32..n).into_segmented(), 0f64..y_top(r))
            .map_err(|e| anyhow!("{e}"))?;
        let seeds: Vec<String> = r.games.iter().map(|g| g.seed.to_string()).collect();
        let label = |v: &SegmentValue<u32>| match v {
            SegmentValue::CenterOf(i) | SegmentValue::Exact(i) => {
                seeds.get(*i as usize).cloned().unwrap_or_default()
            }
            SegmentValue::Last => String::new(),
        };
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels((n as usize).min(25))
            .x_label_formatter(&label)
            .y_labels(11)
            .y_label_formatter(&|v| format!("{v:.0}"))
            .light_line_style(RGBColor(238, 238, 238))
            .x_desc("seed")
            .y_desc("targets over green")
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 17))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        let bar = RGBColor(60, 140, 80);
        let crashed = RGBColor(200, 120, 40);
        chart
            .draw_series(r.games.iter().enumerate().map(|(i, g)| {
                let i = i as u32;
                let colour = if g.drone_crashed { crashed } else { bar };
                let mut rect = Rectangle::new(
                    [
                        (SegmentValue::Exact(i), 0.0),
                        (SegmentValue::Exact(i + 1), g.targets_over_green as f64),
                    ],
                    colour.filled(),
                );
                let gap = (120 / n).clamp(1, 8);
                rect.set_margin(0, 0, gap, gap);
                rect
            }))
            .map_err(|e| anyhow!("{e}"))?;
        if r.crashes() > 0 {
            chart
                .draw_series(std::iter::empty::<Rectangle<(SegmentValue<u32>, f64)>>())
                .map_err(|e| anyhow!("{e}"))?
                .label("drone crashed")
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 20, y + 6)], crashed.filled())
                });
        }
        if let Some(m) = r.over_green.mean {
            chart
                .draw_series(LineSeries::new(
                    [(SegmentValue::Exact(0), m), (SegmentValue::Last, m)],
                    RED.stroke_width(2),
                ))
                .map_err(|e| anyhow!("{e}"))?
                .label(format!("mean {m:.2}"))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(2)));
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font((FAMILY, 15))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(|e| anyhow!("{e}"))?;
        }
        Ok(())
    }

    fn curve(area: &DrawingArea<BitMapBackend, plotters::coord::Shift>, r: &Report) -> Result<()> {
        let x_end = r.duration.max(1.0);
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("herding curve ({} games)", r.herding_games),
                (FAMILY, 22),
            )
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(48)
            .build_cartesian_2d(0f64..x_end, 0f64..y_top(r))
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .y_labels(11)
            .y_label_formatter(&|v| format!("{v:.0}"))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .light_line_style(RGBColor(238, 238, 238))
            .x_desc("game time [s]")
            .y_desc("mean targets over green")
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 17))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        if r.herding_curve.is_empty() {
            area.draw_text(
                "no scored_at_s in the games' summaries",
                &(FAMILY, 17).into_text_style(area),
                (120, 260),
            )
            .map_err(|e| anyhow!("{e}"))?;
        } else {
            chart
                .draw_series(LineSeries::new(
                    r.herding_curve.iter().copied(),
                    RGBColor(30, 90, 200).stroke_width(2),
                ))
                .map_err(|e| anyhow!("{e}"))?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_parse() {
        assert_eq!(parse_seeds("1-5").unwrap(), vec![1, 2, 3, 4, 5]);
        assert_eq!(parse_seeds("7").unwrap(), vec![7]);
        assert_eq!(parse_seeds(" 1, 4 ,7").unwrap(), vec![1, 4, 7]);
        assert_eq!(parse_seeds("3-3").unwrap(), vec![3]);
        assert_eq!(parse_seeds("1-3,10").unwrap(), vec![1, 2, 3, 10]);
        assert_eq!(parse_seeds("0-1").unwrap(), vec![0, 1]);
        for bad in [
            "5-2",
            "",
            "a",
            "1,,2",
            "-3",
            "1-",
            "1-2-3",
            "1.5",
            "2,2",
            "1-3,2",
            "0-5000000",
        ] {
            let e = parse_seeds(bad).expect_err(bad).to_string();
            assert!(e.contains("--seeds"), "{bad}: {e}");
        }
        assert!(
            parse_seeds("5-2")
                .unwrap_err()
                .to_string()
                .contains("backwards")
        );
        assert_eq!(describe_seeds(&[1, 2, 3, 7, 9, 10]), "seeds 1-3, 7, 9, 10");
        assert_eq!(describe_seeds(&[4]), "seed 4");
    }

    #[test]
    fn t_quantiles_match_the_tables() {
        // Two-sided 95 %: the 0.975 quantile (printed tables, 3 decimals).
        for (df, t) in [
            (1.0, 12.706),
            (2.0, 4.303),
            (3.0, 3.182),
            (4.0, 2.776),
            (9.0, 2.262),
            (19.0, 2.093),
            (29.0, 2.045),
            (30.0, 2.042),
            (99.0, 1.984),
            (120.0, 1.980),
        ] {
            let q = t_quantile(0.975, df);
            assert!((q - t).abs() < 5e-4, "df {df}: {q} vs {t}");
        }
        // Closed forms for 1 and 2 degrees of freedom; the normal limit.
        for p in [0.6, 0.9, 0.975, 0.995] {
            let cauchy = (std::f64::consts::PI * (p - 0.5)).tan();
            assert!((t_quantile(p, 1.0) - cauchy).abs() < 1e-8 * cauchy.max(1.0));
            let two = (2.0 * p - 1.0) / (2.0 * p * (1.0 - p)).sqrt();
            assert!((t_quantile(p, 2.0) - two).abs() < 1e-9);
        }
        assert!((t_quantile(0.975, 1e7) - 1.959_964).abs() < 1e-5);
        assert!((t_quantile(0.025, 9.0) + 2.262).abs() < 5e-4);
        assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-12);
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-12);
    }

    #[test]
    fn confidence_interval() {
        // 2, 4, 4, 4, 5, 5, 7, 9, 3, 7: mean 5, sample sd 2.108, t(0.975, 9) 2.262.
        let xs = [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0, 3.0, 7.0];
        let s = stats(&xs);
        assert_eq!(s.n, 10);
        assert!((s.mean.unwrap() - 5.0).abs() < 1e-12);
        let sd = (40.0f64 / 9.0).sqrt();
        assert!((s.sd.unwrap() - sd).abs() < 1e-12);
        assert!((s.ci95.unwrap() - 2.262_157 * sd / 10f64.sqrt()).abs() < 1e-5);
        let one = stats(&[3.0]);
        assert_eq!((one.mean, one.sd, one.ci95), (Some(3.0), None, None));
        assert_eq!(stats(&[]).mean, None);
        let same = stats(&[4.0, 4.0]);
        assert_eq!((same.sd, same.ci95), (Some(0.0), Some(0.0)));
    }

    fn summary(seed: u64, over: u64, scored: &[f64]) -> Value {
        json!({
            "seed": seed, "targets_over_green": over, "targets_lost": 1, "targets_remaining": 9 - over,
            "top_touches": 4, "blocks": 2, "violations": 1, "drone_crashed": false,
            "min_obstacle_clearance_m": 1.5, "scored_at_s": scored, "sim_seconds": 60.0,
            "wall_seconds": 0.5, "interrupted": false, "failed_stage": null,
        })
    }

    #[test]
    fn aggregation() {
        let a = summary(1, 2, &[12.0, 30.0]);
        // An older summary: no violations, min_obstacle_clearance_m or scored_at_s; crashed.
        let b = json!({
            "seed": 2, "targets_over_green": 4, "targets_lost": 3, "top_touches": 8, "blocks": 0,
            "drone_crashed": true, "sim_seconds": 20.5, "wall_seconds": 0.2,
            "interrupted": false, "failed_stage": null,
        });
        let mut c = summary(3, 3, &[5.0, 10.0, 59.0]);
        c["min_obstacle_clearance_m"] = json!(0.4);
        c["violations"] = json!(["pole", "boundary"]);
        c["failed_stage"] = json!({"stage": "traj", "error": "boom"});
        let outcomes = vec![
            Outcome::read(1, "exit code 0", Some(&a.to_string()), String::new()),
            Outcome::read(2, "exit code 1", Some(&b.to_string()), String::new()),
            Outcome::read(4, "exit code 101", None, "panicked at x".into()),
            Outcome::read(3, "exit code 1", Some(&c.to_string()), String::new()),
            Outcome::read(5, "exit code 1", Some("{\"seed\": 5,"), String::new()),
        ];
        let r = Report::new(&[1, 2, 3, 4, 5], &outcomes, 60.0, true, 9.0, false, vec![]);
        let j = r.to_json();
        assert_eq!(j["games"], 3);
        assert_eq!(j["seeds"], json!([1, 2, 3, 4, 5]));
        assert_eq!(j["perfect_info"], true);
        assert_eq!(j["failed_seeds"], json!([4, 5]));
        assert_eq!(j["failures"][0]["output_tail"], "panicked at x");
        assert!(
            j["failures"][0]["why"]
                .as_str()
                .unwrap()
                .contains("exit code 101")
        );
        assert!(
            j["failures"][1]["why"]
                .as_str()
                .unwrap()
                .contains("not JSON")
        );
        assert_eq!(j["mean_targets_over_green"], 3.0);
        assert_eq!(j["sd_targets_over_green"], 1.0);
        let ci = j["ci95_targets_over_green"].as_f64().unwrap();
        assert!((ci - 4.302_653 / 3f64.sqrt()).abs() < 1e-5, "{ci}");
        assert!((j["mean_targets_lost"].as_f64().unwrap() - 5.0 / 3.0).abs() < 1e-12);
        assert!((j["mean_top_touches"].as_f64().unwrap() - 16.0 / 3.0).abs() < 1e-12);
        assert!((j["mean_blocks"].as_f64().unwrap() - 4.0 / 3.0).abs() < 1e-12);
        assert_eq!(j["total_violations"], 3);
        assert_eq!(j["crashes"], 1);
        // Seed 2 stopped at 20.5 s of 60, seed 3 with a failed stage.
        assert_eq!(j["runs_ended_early"], 2);
        assert_eq!(j["min_obstacle_clearance_m"], 0.4);
        assert_eq!(j["wall_seconds"], 9.0);
        assert_eq!(j["herding_games"], 2);
        let pg = j["per_game"].as_array().unwrap();
        assert_eq!(pg.len(), 3);
        assert_eq!(pg[1]["seed"], 2);
        assert_eq!(pg[1]["violations"], 0);
        assert_eq!(pg[1]["min_obstacle_clearance_m"], Value::Null);
        assert_eq!(pg[1]["drone_crashed"], true);
        for key in [
            "seed",
            "targets_over_green",
            "targets_lost",
            "top_touches",
            "blocks",
            "violations",
            "drone_crashed",
            "min_obstacle_clearance_m",
            "sim_seconds",
            "wall_seconds",
        ] {
            assert!(pg.iter().all(|g| g.get(key).is_some()), "{key}");
        }
        let csv = r.csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 4);
        assert!(lines[0].starts_with("seed,targets_over_green,"));
        assert_eq!(lines[2], "2,4,3,8,0,0,true,,20.5,0.2,true");
        let h = r.human();
        assert!(h.contains("3.00 ± 2.48"), "{h}");
        assert!(h.contains("no summary from seeds 4, 5"), "{h}");
        assert!(h.contains("min obstacle clearance: 0.40 m"), "{h}");
        // No games at all: nulls, not a panic.
        let none = Report::new(&[9], &outcomes[2..3], 60.0, false, 1.0, false, vec![]).to_json();
        assert_eq!(none["games"], 0);
        assert_eq!(none["mean_targets_over_green"], Value::Null);
        assert_eq!(none["min_obstacle_clearance_m"], Value::Null);
        assert_eq!(none["herding_curve"], json!([]));
    }

    #[test]
    fn herding() {
        let g = |seed, scored: Option<Vec<f64>>| {
            let mut s = summary(seed, 0, &[]);
            match scored {
                Some(v) => {
                    s["targets_over_green"] = json!(v.len());
                    s["scored_at_s"] = json!(v);
                }
                None => {
                    s.as_object_mut().unwrap().remove("scored_at_s");
                }
            }
            Game::from_summary(seed, &s)
        };
        let games = [
            g(1, Some(vec![5.0, 10.0, 24.0])),
            g(2, Some(vec![])),
            g(3, None),
            g(4, Some(vec![35.0])),
        ];
        let (curve, n) = herding_curve(&games, 35.0);
        assert_eq!(n, 3);
        let ts: Vec<f64> = curve.iter().map(|c| c.0).collect();
        assert_eq!(ts, vec![0.0, 10.0, 20.0, 30.0, 35.0]);
        let ms: Vec<f64> = curve.iter().map(|c| c.1 * 3.0).collect();
        assert_eq!(ms, vec![0.0, 2.0, 2.0, 3.0, 4.0]);
        let (curve, _) = herding_curve(&games, 30.0);
        assert_eq!(curve.last().unwrap().0, 30.0);
        assert_eq!(curve.len(), 4);
        assert_eq!(herding_curve(&games[2..3], 30.0), (vec![], 0));
    }

    #[test]
    fn counts_and_tails() {
        assert_eq!(count(Some(&json!(3))), 3);
        assert_eq!(count(Some(&json!(2.0))), 2);
        assert_eq!(count(Some(&json!([1, 2]))), 2);
        assert_eq!(count(Some(&json!({"pole": 1, "edge": 2}))), 3);
        assert_eq!(count(Some(&Value::Null)), 0);
        assert_eq!(count(None), 0);
        let text = "a\n\u{1b}[31mERROR\u{1b}[0m b\n\nc\n";
        assert_eq!(tail_lines(text, 2), "ERROR b\nc");
        assert_eq!(tail_lines(text, 10), "a\nERROR b\nc");
    }

    #[test]
    fn the_plot_draws() {
        let outcomes: Vec<Outcome> = (1..=12)
            .map(|s| {
                let scored: Vec<f64> = (0..s % 7).map(|k| 40.0 * k as f64 + 3.0).collect();
                Outcome::Game(Game::from_summary(
                    s,
                    &summary(s, scored.len() as u64, &scored),
                ))
            })
            .collect();
        let seeds: Vec<u64> = (1..=12).collect();
        let r = Report::new(&seeds, &outcomes, 300.0, false, 1.0, false, vec![]);
        let rgb = plot::render(&r).unwrap();
        assert_eq!(rgb.len(), 1400 * 560 * 3);
        // Something other than white was drawn in both halves (bars, the curve, text).
        let dark = |x0: usize, x1: usize| {
            (0..560).any(|y| (x0..x1).any(|x| rgb[(y * 1400 + x) * 3] < 100))
        };
        assert!(dark(0, 700) && dark(700, 1400));
        // Empty campaigns draw too.
        let empty = Report::new(&[1], &[], 60.0, false, 0.0, false, vec![]);
        plot::render(&empty).unwrap();
        let dir = std::env::temp_dir().join(format!("m7-campaign-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("plot.png");
        plot::draw(&p, &r).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn outputs_are_probed() {
        let dir = std::env::temp_dir().join(format!("m7-campaign-probe-{}", std::process::id()));
        let p = dir.join("sub/out.json");
        probe_output(&p, "--summary-json").unwrap();
        assert!(!p.exists(), "the probe leaves no file");
        assert!(
            probe_output(&dir, "--csv")
                .unwrap_err()
                .to_string()
                .contains("folder")
        );
        let _ = std::fs::remove_dir_all(&dir);
        let e = probe_output(Path::new("/proc/m7-no/such.json"), "--plot").unwrap_err();
        assert!(format!("{e:#}").contains("--plot"));
    }
}
