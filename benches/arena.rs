//! Headless physics of the full arena (10 targets + 4 obstacles + the drone on its pad with its
//! IMU and rangefinder, renderer off) at the 200 Hz tick: the real-time factor on one core.
//! `cargo bench --bench arena`. The simulated autopilot is not in the loop here (its controller
//! step is timed in `benches/mavlink.rs`).

use arena_sim::{Arena, ArenaConfig};
use criterion::{Criterion, criterion_group, criterion_main};
use std::time::Instant;

fn realtime_factor(c: &mut Criterion) {
    let mut g = c.benchmark_group("arena");
    g.sample_size(10);
    // One simulated minute per iteration, truth built at 50 Hz as `m7 sim` does.
    g.bench_function("60 s of game, 200 Hz tick", |b| {
        b.iter(|| {
            let mut a = Arena::new(ArenaConfig::mission7(1));
            for k in 0..12_000u32 {
                a.step();
                if k % 4 == 0 {
                    std::hint::black_box(a.truth());
                }
            }
            a.score()
        })
    });
    g.finish();
    // The same as a real-time factor over full 10-minute games (median of 5), and the same
    // games with every robot kept in the rapier world all the time (the reference physics,
    // `ArenaConfig::engage_all`), interleaved so that both see the same machine load.
    let game = |seed: u64, engage_all: bool| {
        let mut a = Arena::new(ArenaConfig {
            engage_all,
            ..ArenaConfig::mission7(seed)
        });
        let t = Instant::now();
        for k in 0..120_000u32 {
            a.step();
            if k % 4 == 0 {
                std::hint::black_box(a.truth());
            }
        }
        600.0 / t.elapsed().as_secs_f64()
    };
    let (mut rtf, mut reference): (Vec<f64>, Vec<f64>) = (0..5)
        .map(|seed| (game(seed, false), game(seed, true)))
        .unzip();
    rtf.sort_by(f64::total_cmp);
    reference.sort_by(f64::total_cmp);
    println!(
        "arena real-time factor, 10-minute games, median of 5: {:.0}x (min {:.0}x, max {:.0}x)",
        rtf[2], rtf[0], rtf[4]
    );
    println!(
        "  reference, every robot always in the rapier world: {:.0}x (min {:.0}x, max {:.0}x); ratio {:.2}",
        reference[2],
        reference[0],
        reference[4],
        rtf[2] / reference[2]
    );
}

criterion_group!(benches, realtime_factor);
criterion_main!(benches);
