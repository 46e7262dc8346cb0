//! A 10-minute game of the arena alone, timed (for profiling the physics with `perf`):
//! `cargo run -p m7-arena-sim --release --example game`.
fn main() {
    let mut a = arena_sim::Arena::new(arena_sim::ArenaConfig::mission7(1));
    let t = std::time::Instant::now();
    for k in 0..120_000u32 {
        a.step();
        if k % 4 == 0 {
            std::hint::black_box(a.truth());
        }
    }
    println!("{:.0}x real time", 600.0 / t.elapsed().as_secs_f64());
}
