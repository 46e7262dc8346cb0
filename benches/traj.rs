//! The planner's cost and its time optimality (issue 7). `cargo bench --bench traj`.
//!
//! - `min_time_5_waypoints`: the whole minimum-time plan through five waypoints, rest to
//!   rest, including the dense 1 ms verification (target ≤ 1 ms; the seed paper's C++ took
//!   < 50 ms). Its pieces beside it: one closed-form minimum-snap solve, one clarabel QP solve
//!   of the same problem with an altitude band, and the 1 ms verification alone.
//! - `replan_single_segment`: from a moving state (1.5 m/s, 1 m/s²) to a goal 3 m away at
//!   rest (target ≤ 100 µs).
//!
//! Printed first: for rest-to-rest straight moves of 1, 2, 5 and 10 m, the ratio of the
//! planned time to the thrust-limited bang-bang bound T* = 2 sqrt(d/a_max),
//! a_max = sqrt((4 f_max/m)² − g²) (target ≤ 1.5 at 5 and 10 m); and the seed paper's style
//! of case, four waypoints from a 10 s allocation.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use traj::minsnap::{self, Boundary};
use traj::mintime::{self, bang_bang_time};
use traj::{MinTimeOptions, Model, Problem, Vehicle, plan_min_time};

fn five() -> Problem {
    Problem::rest_to_rest(&[
        [2.0, 2.0, 2.0],
        [6.0, 3.0, 2.5],
        [8.0, 8.0, 2.0],
        [12.0, 9.0, 3.0],
        [15.0, 14.0, 2.0],
    ])
}

fn replan() -> Problem {
    let mut p = Problem::rest_to_rest(&[[10.0, 10.0, 2.0], [12.5, 11.5, 2.5]]);
    p.start = Boundary {
        velocity: Some([1.5, 0.0, 0.0]),
        acceleration: Some([1.0, 0.0, 0.0]),
        jerk: Some([0.0; 3]),
        ..Boundary::rest()
    };
    p
}

fn limits(model: &Model) {
    let o = MinTimeOptions::default();
    println!("time optimality (rest to rest, straight, constant altitude):");
    for d in [1.0, 2.0, 5.0, 10.0] {
        let p = Problem::rest_to_rest(&[[5.0, 10.0, 2.0], [5.0 + d, 10.0, 2.0]]);
        let r = plan_min_time(&p, model, &o).expect("plans");
        let tb = bang_bang_time(model, d);
        println!(
            "  {d:>4} m: {:.3} s vs bang-bang {:.3} s, ratio {:.3} (peak {:.2} N, min {:.2} N)",
            r.total_time,
            tb,
            r.total_time / tb,
            r.peak_motor_force,
            r.min_motor_force
        );
    }
    let paper = Problem::rest_to_rest(&[
        [2.0, 2.0, 1.5],
        [8.0, 4.0, 2.0],
        [12.0, 10.0, 2.5],
        [16.0, 16.0, 2.0],
    ]);
    let lens = paper.segment_lengths();
    let total: f64 = lens.iter().sum();
    let o10 = MinTimeOptions {
        initial_durations: Some(lens.iter().map(|l| l / total * 10.0).collect()),
        ..MinTimeOptions::default()
    };
    let r = plan_min_time(&paper, model, &o10).expect("plans");
    println!(
        "  paper-style case (4 waypoints, from a 10 s allocation): {:.3} s ({} solves)",
        r.total_time, r.solves
    );
}

fn bench(c: &mut Criterion) {
    let model = Model::new(&Vehicle::m7()).unwrap();
    limits(&model);
    let o = MinTimeOptions::default();
    let p = five();
    let r = plan_min_time(&p, &model, &o).unwrap();
    let mut g = c.benchmark_group("traj");
    g.bench_function("min_time_5_waypoints", |b| {
        b.iter(|| plan_min_time(black_box(&p), &model, &o).unwrap())
    });
    let d = r.trajectory.durations.clone();
    g.bench_function("closed_form_5_waypoints", |b| {
        b.iter(|| minsnap::closed_form(black_box(&p), &d).unwrap())
    });
    let mut pq = p.clone();
    pq.constraints.altitude = Some([1.0, 3.5]);
    g.bench_function("qp_5_waypoints_altitude_band", |b| {
        b.iter(|| minsnap::qp(black_box(&pq), &d).unwrap())
    });
    g.bench_function("verify_1ms_5_waypoints", |b| {
        b.iter(|| mintime::verify(&model, black_box(&r.trajectory), r.force_limits, 1e-3))
    });
    let rp = replan();
    g.bench_function("replan_single_segment", |b| {
        b.iter(|| plan_min_time(black_box(&rp), &model, &o).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
