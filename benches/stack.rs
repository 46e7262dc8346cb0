//! The whole stack's cost in lockstep: what a tick costs the runtime when no stage has work, and
//! a truth-only 10-minute game (`m7 sim --no-render`: physics, the simulated PX4, MAVLink both
//! ways, the stand-in detector, the companion graph and the MCAP recorder) against the physics
//! alone in the same run. `cargo bench --bench stack`. Targets (issue 16): idle tick ≤ 2 µs;
//! the game ≥ 100× real time (≤ 6 s wall).

use bus::{Graph, Inbox, Mode, Outbox, SimClock, Stage, StageError};
use criterion::{Criterion, criterion_group, criterion_main};
use msgs::TopicInfo;
use msgs::topics::*;
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A stage with inputs that never come and no timer.
struct Idle(&'static str, &'static TopicInfo, &'static TopicInfo);

impl Stage for Idle {
    fn name(&self) -> String {
        self.0.into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![self.1]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![self.2]
    }
    fn step(&mut self, _: &Inbox, _: &mut Outbox) -> Result<(), StageError> {
        Ok(())
    }
}

/// A stage whose timer is always far ahead.
struct Sleeper(&'static TopicInfo);

impl Stage for Sleeper {
    fn name(&self) -> String {
        "sleeper".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![self.0]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![]
    }
    fn step(&mut self, _: &Inbox, _: &mut Outbox) -> Result<(), StageError> {
        Ok(())
    }
    fn deadline_ns(&self) -> Option<u64> {
        Some(u64::MAX)
    }
}

fn idle_tick(c: &mut Criterion) {
    let clock = Arc::new(SimClock::new());
    let mut g = Graph::new(
        &format!("bench-idle-{}", std::process::id()),
        Mode::Lockstep,
        clock.clone(),
    )
    .unwrap();
    let chain = [
        IMU.info,
        ODOMETRY.info,
        GRID_FIX.info,
        TARGETS.info,
        TRACKS.info,
        DECISION.info,
        SETPOINT.info,
    ];
    let names = ["s1", "s2", "s3", "s4", "s5", "s6"];
    for (i, n) in names.iter().enumerate() {
        g.spawn(Box::new(Idle(n, chain[i], chain[i + 1]))).unwrap();
    }
    g.spawn(Box::new(Sleeper(SETPOINT.info))).unwrap();
    let mut t = 0u64;
    let mut group = c.benchmark_group("lockstep idle");
    group.measurement_time(Duration::from_secs(5));
    group.bench_function("tick with nothing to do, 7 stages", |b| {
        b.iter(|| {
            t += 5_000_000;
            clock.set_ns(t);
            assert_eq!(g.settle().unwrap(), 0);
        })
    });
    group.finish();
    g.shutdown().unwrap();
}

/// Median of `v` (sorted in place).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn game(_: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    // `cargo test --benches` runs this once without `--bench`, on the debug binary: a 5 s game
    // as a smoke test, then nothing to time.
    let timing = std::env::args().any(|a| a == "--bench");
    let (runs, seconds) = if timing { (3, "600") } else { (1, "5") };
    let (mut wall, mut physics) = (Vec::new(), Vec::new());
    for i in 0..runs {
        if !timing {
            physics.push(0.0);
            let log = dir.path().join("smoke.mcap");
            let out = Command::new(env!("CARGO_BIN_EXE_m7"))
                .current_dir(env!("CARGO_MANIFEST_DIR"))
                .env("M7_LOG", "warn")
                .args(["sim", "--no-render", "--duration", seconds, "--log"])
                .arg(&log)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            continue;
        }
        // The physics alone, as benches/arena.rs runs it: the floor under the whole game.
        let t = Instant::now();
        let mut a = arena_sim::Arena::new(arena_sim::ArenaConfig::mission7(1));
        for k in 0..120_000u32 {
            a.step();
            if k % 4 == 0 {
                std::hint::black_box(a.truth());
            }
        }
        physics.push(t.elapsed().as_secs_f64());
        let log = dir.path().join(format!("game{i}.mcap"));
        let summary = dir.path().join(format!("game{i}.json"));
        let t = Instant::now();
        let out = Command::new(env!("CARGO_BIN_EXE_m7"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .env("M7_LOG", "warn")
            .args([
                "sim",
                "--no-render",
                "--seed",
                "1",
                "--duration",
                seconds,
                "--log",
            ])
            .arg(&log)
            .arg("--summary-json")
            .arg(&summary)
            .output()
            .unwrap();
        wall.push(t.elapsed().as_secs_f64());
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        if i == 0 {
            let size = std::fs::metadata(&log).unwrap().len();
            println!(
                "10-minute truth-only log (default profile): {:.1} MB",
                size as f64 / 1e6
            );
        }
    }
    if !timing {
        return;
    }
    let (w, p) = (median(&mut wall), median(&mut physics));
    println!(
        "truth-only 10-minute game (`m7 sim --no-render`), median of {runs}: {w:.2} s wall = {:.0}x real time (target >= 100x, <= 6 s); the physics alone in the same run {p:.2} s ({:.0}x); the rest of the stack {:.2} s",
        600.0 / w,
        600.0 / p,
        w - p
    );
}

criterion_group!(benches, idle_tick, game);
criterion_main!(benches);
