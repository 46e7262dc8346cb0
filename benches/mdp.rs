//! The planner's decision latency (issue 17: median ≤ 5 ms for 10 targets): `mdp::decide` on
//! a real situation, the truth of a simulated game at 30 s (10 targets spread from the start
//! circle, 4 obstacles) as perfect-information tracks, the drone at the south-west corner.
//! Baseline in the same run: one unscented outcome (9 sigma points through the firmware with
//! absorbing edges over 20 s) — `decide` evaluates about 60 of them plus the intercepts.
//! `cargo bench --bench mdp`.

use arena_sim::{Arena, ArenaConfig};
use criterion::{Criterion, criterion_group, criterion_main};
use mdp::{PlannerConfig, Situation, decide, outcome};

fn situation() -> Situation {
    let mut cfg = ArenaConfig::mission7(1);
    cfg.drone = false;
    let mut arena = Arena::new(cfg);
    while arena.time_ns() < 30_000_000_000 {
        arena.step();
    }
    let truth = arena.truth();
    let tracks = stack::sim::truth_tracks(&truth);
    let pc = PlannerConfig::default();
    let now = truth.header.stamp_ns as f64 * 1e-9;
    let (targets, obstacles, phase, var) = mdp::beliefs(&pc, &tracks, now, now % 20.0);
    assert_eq!(targets.len(), 10);
    assert_eq!(obstacles.len(), 4);
    Situation {
        now,
        game_time: now,
        game_length: 600.0,
        field_size: 20.0,
        drone: [0.5, 0.5, 2.55],
        timer_phase: phase,
        timer_phase_variance: var,
        targets,
        obstacles,
        current: None,
        plan: None,
    }
}

fn planner(c: &mut Criterion) {
    let sit = situation();
    let pc = PlannerConfig::default();
    let choice = decide(&pc, &sit);
    println!("decision: {choice:?}");
    let mut g = c.benchmark_group("mdp");
    g.bench_function("baseline: one unscented outcome, 20 s", |b| {
        b.iter(|| std::hint::black_box(outcome(&pc, &sit, &sit.targets[0], sit.now + 20.0, &[])))
    });
    g.bench_function("decide: 10 targets, 4 obstacles", |b| {
        b.iter(|| std::hint::black_box(decide(&pc, &sit)))
    });
    // The two-step lookahead (`lookahead`, off by default: it cost 0.75 targets a game),
    // its six best candidates each followed from the situation it leaves.
    let deep = PlannerConfig {
        lookahead: 6,
        ..pc.clone()
    };
    g.bench_function(
        "decide with a lookahead of 6: 10 targets, 4 obstacles",
        |b| b.iter(|| std::hint::black_box(decide(&deep, &sit))),
    );
    // The worst case the mission gives it: every obstacle unseen for minutes (angle σ 1 rad),
    // each with its plausible arc (`mdp::plausible_arc`, 24 points: the whole circle).
    let mut wide = sit.clone();
    for o in &mut wide.obstacles {
        o.angle_sigma = 1.0;
        o.age = 300.0;
    }
    let arcs: Vec<_> = wide
        .obstacles
        .iter()
        .flat_map(|o| mdp::plausible_arc(&pc, o, [10.0, 10.0], 5.0))
        .collect();
    wide.obstacles.extend(arcs);
    println!("with arcs: {} obstacles", wide.obstacles.len());
    g.bench_function(
        "decide: 10 targets, 4 obstacles and their arcs (96 in all)",
        |b| b.iter(|| std::hint::black_box(decide(&pc, &wide))),
    );
    g.finish();
}

criterion_group!(benches, planner);
criterion_main!(benches);
