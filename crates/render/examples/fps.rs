//! Frames per second of the rig on this machine's adapter (quick check; the criterion bench
//! is `cargo bench --bench render`).
//!
//! `cargo run -p m7-render --release --example fps -- [frames] [down|rig|all]`
use render::{Request, scenes};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(50);
    let which = std::env::args().nth(2).unwrap_or_else(|| "all".into());
    let (mut r, cams) = scenes::asset_renderer(1)?;
    eprintln!("adapter: {}", r.adapter());
    let scene = scenes::arena_scene(1, 3.0);
    let reqs = scenes::rig_requests(&cams, [10.5, 8.5, 2.5], std::f64::consts::FRAC_PI_2);
    let mut sum = 0u64;
    for (name, set) in [("down", &reqs[..1]), ("rig", &reqs[..])] {
        if which != "all" && which != name {
            continue;
        }
        r.render(&scene, set, false, |_| {})?;
        let mut times = Vec::new();
        for k in 0..n {
            let set: Vec<Request> = set
                .iter()
                .map(|q| Request {
                    frame: k as u64,
                    ..*q
                })
                .collect();
            let t = Instant::now();
            r.render(&scene, &set, false, |f| sum += f.pixels[0] as u64)?;
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        let (med, min) = (times[n / 2], times[0]);
        println!(
            "{name}: median {:.2} ms per call ({:.1} frames/s), min {:.2} ms",
            med * 1e3,
            set.len() as f64 / med,
            min * 1e3
        );
    }
    std::hint::black_box(sum);
    Ok(())
}
