//! The VIO per `down` frame on one core: `cargo bench --bench vio`.
//!
//! The input is recorded once at start-up: a 2.2 s flight rendered by the renderer at 150 Hz
//! (seed 1's arena at 10 s, robots standing), with its IMU at 200 Hz and rangefinder at 50 Hz
//! synthesised from the same path: 0.6 s hovering at 2.5 m (the pipeline initialises), then a
//! smooth start to 1 m/s east with a 0.2 rad/s yaw rate. `vio/frame` times the pipeline from
//! the end of the hover through 75 frames (0.5 s of flight; the IMU and rangefinder samples
//! between them included), reported per frame; the median and p99 of single frames over the
//! whole moving part are printed beside it.

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::Vector3;
use vio::VioPipeline;
use vio::pipeline::{LaunchPose, VioConfig};

#[path = "../tests/common/vio_flight.rs"]
mod flight;

use flight::{HOVER, Input, feed, path, record};

fn bench(c: &mut Criterion) {
    let (inputs, model) = record(HOVER + 1.6);
    let launch = LaunchPose {
        position: Vector3::new(6.0, 5.0, 0.0),
        yaw: 0.0,
    };
    let mut vio = VioPipeline::new(model, VioConfig::default(), launch).unwrap();
    // Through the hover: the pipeline initialises on the still IMU.
    let start = inputs
        .iter()
        .position(|i| matches!(i, Input::Frame(h, _) if h.header.stamp_ns as f64 * 1e-9 >= HOVER))
        .unwrap();
    for i in &inputs[..start] {
        feed(&mut vio, i);
    }
    assert!(vio.filter().is_some(), "the VIO initialised in the hover");
    // Single frames over the moving part, for the median and p99.
    let mut times = Vec::new();
    for _ in 0..5 {
        let mut v = vio.clone();
        for i in &inputs[start..] {
            let t0 = std::time::Instant::now();
            if feed(&mut v, i) {
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
        if times.len() < 100 {
            continue;
        }
        let (p, _) = v.vio_pose().unwrap();
        let (truth, ..) = path(2.2);
        eprintln!(
            "vio: {} features, position error at the end {:.4} m",
            v.features(),
            (p - truth).norm()
        );
    }
    times.sort_by(f64::total_cmp);
    eprintln!(
        "vio single frames: median {:.3} ms, p99 {:.3} ms ({} frames)",
        times[times.len() / 2],
        times[(times.len() as f64 * 0.99) as usize],
        times.len()
    );
    // 75 frames with their IMU and rangefinder samples.
    let frames: Vec<usize> = inputs[start..]
        .iter()
        .enumerate()
        .filter(|(_, i)| matches!(i, Input::Frame(..)))
        .map(|(n, _)| n + start)
        .collect();
    let stop = frames[75.min(frames.len() - 1)];
    let mut g = c.benchmark_group("vio");
    g.sample_size(20);
    g.throughput(Throughput::Elements(75));
    g.bench_function("frame", |b| {
        b.iter_batched(
            || vio.clone(),
            |mut v| {
                for i in &inputs[start..stop] {
                    feed(&mut v, i);
                }
                v
            },
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
