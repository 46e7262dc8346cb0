//! Tracking the simulator's obstacles (rapier world, firmware, contacts) from noisy, sparse
//! position detections with the obstacle UKF: error against the simulator's truth.

use arena_sim::{Arena, ArenaConfig};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use ukf::obstacle::ObstacleModel;

#[test]
fn obstacles_are_tracked_within_a_few_centimetres() {
    let mut cfg = ArenaConfig::mission7(4);
    cfg.drone = false;
    let tick = cfg.tick_ns as f64 * 1e-9;
    let mut arena = Arena::new(cfg);
    let model = ObstacleModel::mission7([10.0, 10.0], 0.10);
    let noise = Normal::new(0.0, 0.10).unwrap();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
    let obstacles: Vec<u32> = (0..arena.truth().robot_count)
        .filter(|&i| arena.truth().robots[i as usize].kind == msgs::robot_kind::OBSTACLE)
        .collect();
    assert_eq!(obstacles.len(), 4);
    let mut filters: Vec<Option<ukf::Ukf>> = vec![None; obstacles.len()];
    let mut last_update = vec![0.0f64; obstacles.len()];
    let (mut sq, mut n) = (0.0, 0usize);
    let mut worst: f64 = 0.0;
    let frames = 30 * 120; // 120 s at 30 Hz
    let ticks_per_frame = (1.0 / 30.0 / tick).round() as usize;
    for frame in 0..frames {
        for _ in 0..ticks_per_frame {
            arena.step();
        }
        let t = frame as f64 / 30.0;
        let truth = arena.truth();
        for (k, &id) in obstacles.iter().enumerate() {
            let r = &truth.robots[id as usize];
            let p = [r.position[0] as f64, r.position[1] as f64];
            // Seen in 90 % of frames, with 0.10 m noise.
            let seen = rng.random_range(0.0..1.0) < 0.9;
            match (&mut filters[k], seen) {
                (None, true) => {
                    let z = [p[0] + noise.sample(&mut rng), p[1] + noise.sample(&mut rng)];
                    filters[k] = Some(model.start(z, 0.33));
                    last_update[k] = t;
                }
                (Some(f), _) => {
                    model.predict(f, t - last_update[k]).unwrap();
                    last_update[k] = t;
                    if seen {
                        let z = [p[0] + noise.sample(&mut rng), p[1] + noise.sample(&mut rng)];
                        model.update(f, z).unwrap();
                    }
                    if t > 10.0 {
                        let est = model.position(&f.x);
                        let e = (est[0] - p[0]).hypot(est[1] - p[1]);
                        sq += e * e;
                        n += 1;
                        worst = worst.max(e);
                    }
                }
                (None, false) => {}
            }
        }
    }
    let rmse = (sq / n as f64).sqrt();
    eprintln!(
        "obstacle position RMSE {rmse:.3} m over {n} frames, worst {worst:.3} m (detections σ 0.10 m)"
    );
    assert!(rmse < 0.05, "rmse {rmse}");
    assert!(worst < 0.25, "worst {worst}");
}

#[test]
fn a_filter_whose_covariance_lost_definiteness_is_repaired_not_frozen() {
    let m = ukf::obstacle::ObstacleModel::mission7([10.0, 10.0], 0.10);
    let mut f = m.start([15.0, 10.0], 0.33);
    // An indefinite covariance, as the negative centre weight leaves after long predictions.
    f.p =
        nalgebra::DMatrix::from_row_slice(3, 3, &[1e-4, 0.0, 0.0, 0.0, -1e-3, 0.0, 0.0, 0.0, 1e-4]);
    let x0 = f.x.clone();
    assert!(
        m.predict(&mut f.clone(), 1.0).is_err(),
        "plain predict fails on it"
    );
    m.predict_repaired(&mut f, 1.0).expect("repaired");
    // Clockwise along the circle by v/r·dt, the radius kept.
    let expect = x0[0] - 0.33 / 5.0;
    assert!((f.x[0] - expect).abs() < 1e-3, "{} vs {expect}", f.x[0]);
    assert!(f.p.clone().cholesky().is_some(), "{}", f.p);
    m.update_repaired(&mut f, [15.0, 9.7]).expect("and updates");
    // A non-finite detection is refused, not repaired around.
    assert!(m.update_repaired(&mut f, [f64::NAN, 1.0]).is_err());
}

#[test]
fn an_obstacle_predicted_unseen_from_the_rules_start_stays_within_two_sigma_of_its_angle() {
    // The arena's own obstacles (stopping when a target is in front of them), never detected:
    // filters started where the rules place them, predicted for 150 s. The angle's 2 σ (the
    // arc the planner keeps clear of) holds the pole at nearly every second, and σ is not
    // inflated far beyond the error (the median error is at least a tenth of σ).
    let model = ObstacleModel::mission7([10.0, 10.0], 0.10);
    let (mut inside, mut n) = (0usize, 0usize);
    let mut z = Vec::new();
    for seed in 1..=6 {
        let mut cfg = ArenaConfig::mission7(seed);
        cfg.drone = false;
        let mut arena = Arena::new(cfg);
        let t0 = arena.truth();
        let obstacles: Vec<usize> = (0..t0.robot_count as usize)
            .filter(|&i| t0.robots[i].kind == msgs::robot_kind::OBSTACLE)
            .collect();
        let mut filters: Vec<ukf::Ukf> = obstacles
            .iter()
            .map(|&i| {
                let p = t0.robots[i].position;
                model.start([f64::from(p[0]), f64::from(p[1])], 0.318)
            })
            .collect();
        for s in 1..=150u64 {
            while arena.time_ns() < s * 1_000_000_000 {
                arena.step();
            }
            let t = arena.truth();
            for (f, &i) in filters.iter_mut().zip(&obstacles) {
                model.predict_repaired(f, 1.0).unwrap();
                let p = t.robots[i].position;
                let a = (f64::from(p[1]) - 10.0).atan2(f64::from(p[0]) - 10.0);
                let d = (a - f.x[0] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
                let sa = f.p[(0, 0)].sqrt();
                if s >= 10 {
                    n += 1;
                    inside += usize::from(d.abs() <= 2.0 * sa);
                    z.push(d.abs() / sa);
                }
            }
        }
    }
    z.sort_by(f64::total_cmp);
    let share = inside as f64 / n as f64;
    let median = z[z.len() / 2];
    eprintln!("within 2 sigma {share:.3} of {n}; median |error|/sigma {median:.2}");
    assert!(share >= 0.95, "{share}");
    assert!(median >= 0.1, "sigma inflated: median |z| {median}");
}
