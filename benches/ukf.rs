//! The tracker's cost (issue 6): one predict + update cycle for all 14 robots with a full
//! detection set, and `predict_ahead` of one target over 10 s. The state is a real one: 40 s
//! of a simulated game tracked with every robot in view. Baseline in the same run: one generic
//! 4-state UKF predict + update (filterpy's `UnscentedKalmanFilter` takes ~300 µs for that).
//! `cargo bench --bench ukf`.

use arena_sim::{Arena, ArenaConfig};
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use ukf::eval::class_of;
use ukf::footprint::Footprint;
use ukf::tracker::{Detection, Frame, Tracker, TrackerConfig};
use ukf::{MerweScaled, Ukf};

fn detections(truth: &msgs::Truth, rng: &mut rand_pcg::Pcg64Mcg) -> Vec<Detection> {
    let n = Normal::new(0.0, 0.1).unwrap();
    truth
        .robots
        .iter()
        .take(truth.robot_count as usize)
        .filter_map(|r| {
            Some(Detection {
                class: class_of(r.kind, r.color)?,
                position: [
                    r.position[0] as f64 + n.sample(rng),
                    r.position[1] as f64 + n.sample(rng),
                ],
                covariance: [0.01, 0.0, 0.0, 0.01],
            })
        })
        .collect()
}

fn tracker(c: &mut Criterion) {
    let everywhere = Footprint {
        polygons: vec![vec![[-5.0, -5.0], [25.0, -5.0], [25.0, 25.0], [-5.0, 25.0]]],
    };
    let mut cfg = ArenaConfig::mission7(1);
    cfg.drone = false;
    let mut arena = Arena::new(cfg);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
    let mut tr = Tracker::new(TrackerConfig::mission7(), 0.0);
    for k in 1..=1200u64 {
        let t_ns = k * 1_000_000_000 / 30;
        while arena.time_ns() < t_ns {
            arena.step();
        }
        let d = detections(&arena.truth(), &mut rng);
        tr.predict(t_ns as f64 * 1e-9 - tr.time());
        tr.update(Frame {
            detections: &d,
            footprint: &everywhere,
            classes: &ukf::tracker::ALL_CLASSES,
        });
    }
    while arena.time_ns() < 40_033_333_333 {
        arena.step();
    }
    let next = detections(&arena.truth(), &mut rng);
    let ests = tr.estimates();
    let comps: usize = ests.iter().map(|e| e.components).sum();
    println!(
        "state: {} tracks, {} components, {} detections in the frame",
        ests.len(),
        comps,
        next.len()
    );
    let mut g = c.benchmark_group("ukf");
    g.bench_function("cycle: predict + update, 14 robots", |b| {
        b.iter_batched_ref(
            || tr.clone(),
            |t| {
                t.predict(1.0 / 30.0);
                t.update(Frame {
                    detections: &next,
                    footprint: &everywhere,
                    classes: &ukf::tracker::ALL_CLASSES,
                });
            },
            BatchSize::SmallInput,
        )
    });
    g.bench_function("clone of the tracker (subtract from the cycle)", |b| {
        b.iter(|| std::hint::black_box(tr.clone()))
    });
    let id = ests
        .iter()
        .find(|e| e.class != ukf::tracker::Class::Obstacle)
        .map(|e| e.id)
        .unwrap_or(0);
    g.bench_function("predict_ahead: one target, 10 s", |b| {
        b.iter(|| std::hint::black_box(tr.predict_ahead(id, 10.0, &[])))
    });
    g.bench_function("baseline: generic 4-state UKF predict + update", |b| {
        let mut f = Ukf::new(4, 2, MerweScaled::new(4, 0.5, 2.0, 0.0));
        f.p = DMatrix::identity(4, 4) * 0.1;
        f.q = DMatrix::identity(4, 4) * 1e-4;
        f.r = DMatrix::identity(2, 2) * 0.01;
        f.state_angles = vec![2];
        let z = DVector::from_vec(vec![0.01, 0.02]);
        b.iter(|| {
            f.predict(|s| {
                DVector::from_vec(vec![
                    s[0] + 0.011 * s[2].cos(),
                    s[1] + 0.011 * s[2].sin(),
                    s[2],
                    s[3],
                ])
            })
            .unwrap();
            f.update(&z, |s| DVector::from_vec(vec![s[0], s[1]]))
                .unwrap();
        })
    });
    g.finish();
}

criterion_group!(benches, tracker);
criterion_main!(benches);
