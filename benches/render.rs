//! Camera frames per second on this machine's adapter (lavapipe without a GPU), read back into
//! memory as `m7 sim` does into its loaned slices: each camera alone, the whole rig in one
//! submission, and the split between shading and readback for `down`. `cargo bench --bench render`.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use render::{Request, scenes};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let (mut r, cams) = match scenes::asset_renderer(1) {
        Ok(x) => x,
        Err(e) => {
            eprintln!("render bench skipped: {e}");
            return;
        }
    };
    eprintln!("adapter: {}", r.adapter());
    // Mid-game: 10 targets about the centre, the drone at 2.5 m looking north.
    let scene = scenes::arena_scene(1, 3.0);
    let reqs = scenes::rig_requests(&cams, [10.5, 8.5, 2.5], std::f64::consts::FRAC_PI_2);
    let mut buf = vec![0u8; cams.iter().map(|c| c.frame_bytes()).max().unwrap_or(0)];
    let mut g = c.benchmark_group("render");
    g.sample_size(20);
    g.throughput(Throughput::Elements(1));
    let mut frame = 0u64;
    g.bench_function("down_frame", |b| {
        b.iter(|| {
            frame += 1;
            let q = [Request { frame, ..reqs[0] }];
            r.render(&scene, &q, false, |f| {
                buf[..f.pixels.len()].copy_from_slice(f.pixels)
            })
            .unwrap();
            black_box(&buf);
        })
    });
    // Each other camera alone (the obliques are rgb8, the stereo pair 752 × 480).
    for (i, cam) in cams.iter().enumerate().skip(1) {
        g.bench_function(format!("{}_frame", cam.model.name), |b| {
            b.iter(|| {
                frame += 1;
                let q = [Request { frame, ..reqs[i] }];
                r.render(&scene, &q, false, |f| {
                    buf[..f.pixels.len()].copy_from_slice(f.pixels)
                })
                .unwrap();
                black_box(&buf);
            })
        });
    }
    g.bench_function("down_shade_only", |b| {
        b.iter(|| r.shade_only(&scene, &reqs[..1]).unwrap())
    });
    g.bench_function("down_readback_only", |b| {
        b.iter(|| {
            r.readback_only(&reqs[..1], |f| {
                buf[..f.pixels.len()].copy_from_slice(f.pixels)
            })
            .unwrap();
            black_box(&buf);
        })
    });
    g.throughput(Throughput::Elements(reqs.len() as u64));
    g.bench_function("rig_7_cameras", |b| {
        b.iter(|| {
            frame += 1;
            let q: Vec<Request> = reqs.iter().map(|x| Request { frame, ..*x }).collect();
            r.render(&scene, &q, false, |f| {
                buf[..f.pixels.len()].copy_from_slice(f.pixels)
            })
            .unwrap();
            black_box(&buf);
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
