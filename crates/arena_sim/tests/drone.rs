//! The quadrotor and its sensors against closed forms: free fall with linear drag, hover
//! thrust balance, the motors' first-order step response, IMU noise statistics and the
//! rangefinder over the floor and over a robot's top.

use arena_sim::layout::Start;
use arena_sim::sensors::{ImuModel, ImuParams};
use arena_sim::vehicle::{Motors, VehicleParams};
use arena_sim::world::{DRONE_HALF_EXTENTS, GRAVITY, ROBOT_TOP};
use arena_sim::{Arena, ArenaConfig, Pose2};

fn empty_arena() -> Arena {
    Arena::with_starts(ArenaConfig::mission7(1), &[], &[])
}

/// A green target at (5, 5) facing east.
fn green_target_at_5_5() -> Start {
    Start {
        pose: Pose2 {
            x: 5.0,
            y: 5.0,
            heading: 0.0,
        },
        color: msgs::color::GREEN,
        pole_height: 0.0,
    }
}

fn std_dev(v: &[f64]) -> f64 {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

#[test]
fn free_fall_matches_the_closed_form_with_linear_drag() {
    let mut a = empty_arena();
    let z0 = 5.0;
    a.place_drone([10.0, 10.0, z0]);
    let p = VehicleParams::default_m7();
    let (m, c) = (p.airframe.mass, p.airframe.linear_drag);
    for k in 1..=100 {
        a.step();
        let t = k as f64 * 0.005;
        let expect = z0 - GRAVITY * m / c * (t - m / c * (1.0 - (-c * t / m).exp()));
        let (pos, _) = a.drone_state().unwrap();
        assert!(
            (pos[2] - expect).abs() < 0.02,
            "t = {t}: z = {} vs {expect}",
            pos[2]
        );
    }
}

#[test]
fn hover_thrust_balances_weight() {
    let mut a = empty_arena();
    let p = VehicleParams::default_m7();
    a.place_drone([10.0, 10.0, 3.0]);
    let hover = p.airframe.mass * GRAVITY / 4.0;
    a.set_armed(true);
    a.set_motor_commands([Motors::command_for(&p, hover); 4]);
    for _ in 0..100 {
        a.step(); // motors settle (20 time constants)
    }
    let thrust: f64 = a.motor_thrust().iter().sum();
    assert!(
        (thrust - p.airframe.mass * GRAVITY).abs() / (p.airframe.mass * GRAVITY) < 0.01,
        "4 × thrust = {thrust} N"
    );
    let (_, v0) = a.drone_state().unwrap();
    for _ in 0..100 {
        a.step();
    }
    let (pos, v1) = a.drone_state().unwrap();
    let accel = (v1[2] - v0[2]) / 0.5;
    assert!(
        accel.abs() < 0.01 * GRAVITY,
        "vertical acceleration at hover {accel} m/s²"
    );
    assert!(
        v1[0].abs() < 1e-4 && v1[1].abs() < 1e-4,
        "no horizontal drift: {v1:?}"
    );
    assert!(pos[2] > 2.5, "it hovers rather than falls: z = {}", pos[2]);
}

#[test]
fn motor_step_response_has_the_configured_time_constant() {
    let p = VehicleParams::default_m7();
    let mut m = Motors {
        armed: true,
        ..Default::default()
    };
    m.command = [1.0, 0.5, 0.25, 0.0];
    let target = m.target(&p);
    let dt = 0.005;
    let steps = (p.airframe.motor_time_constant / dt).round() as usize; // 7 steps = 35 ms
    for _ in 0..steps {
        m.advance(&p, dt);
    }
    for (i, (thrust, target)) in m.thrust.iter().zip(target).enumerate() {
        let frac = thrust / target;
        assert!(
            (frac - (1.0 - (-1.0f64).exp())).abs() < 1e-9,
            "motor {i}: {frac} of the step after one τ"
        );
    }
    // And through the arena: the drone's motors follow the same lag.
    let mut a = empty_arena();
    a.set_armed(true);
    a.set_motor_commands([1.0; 4]);
    for _ in 0..steps {
        a.step();
    }
    let f = a.motor_thrust()[0] / p.airframe.motor_max_thrust;
    assert!((f - (1.0 - (-1.0f64).exp())).abs() < 1e-6, "{f}");
    // Disarmed motors do nothing.
    let mut d = Motors {
        command: [1.0; 4],
        ..Default::default()
    };
    d.advance(&p, 1.0);
    assert_eq!(d.thrust, [0.0; 4]);
}

#[test]
fn imu_white_noise_on_a_long_static_run_matches_the_datasheet() {
    let mut a = empty_arena();
    let (mut ax, mut az, mut gz) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..40_000 {
        if let Some(imu) = a.step().imu {
            ax.push(imu.accel[0] as f64);
            az.push(imu.accel[2] as f64);
            gz.push(imu.gyro[2] as f64);
        }
    }
    assert_eq!(az.len(), 40_000, "200 Hz IMU at the 200 Hz tick");
    let p = ImuParams::default_m7();
    // Differences cancel the biases (the random walk adds a negligible rw²·dt).
    let diff = |v: &[f64]| v.windows(2).map(|w| w[1] - w[0]).collect::<Vec<_>>();
    let sa = std_dev(&diff(&az)) / 2f64.sqrt();
    let sg = std_dev(&diff(&gz)) / 2f64.sqrt();
    let (ea, eg) = (
        p.accel_noise_density * p.rate.sqrt(),
        p.gyro_noise_density * p.rate.sqrt(),
    );
    assert!(
        (sa / ea - 1.0).abs() < 0.1,
        "accel white noise {sa} vs {ea}"
    );
    assert!((sg / eg - 1.0).abs() < 0.1, "gyro white noise {sg} vs {eg}");
    // At rest on the floor the accelerometer reads +g up (plus its errors), ~0 sideways.
    let mz = az.iter().sum::<f64>() / az.len() as f64;
    let mx = ax.iter().sum::<f64>() / ax.len() as f64;
    let (bias, _) = a.imu_constant_bias().unwrap();
    assert!(
        (mz - GRAVITY - bias[2]).abs() < 4.0 * p.scale_error * GRAVITY + 0.05,
        "z mean {mz}"
    );
    assert!((mx - bias[0]).abs() < 0.05, "x mean {mx}, bias {}", bias[0]);
}

#[test]
fn imu_bias_walk_turn_on_bias_and_scale_error_match_their_parameters() {
    use rand::SeedableRng;
    let base = ImuParams::default_m7();
    // Random walk alone: per-sample increments have σ = rw·√dt.
    let walk_only = ImuParams {
        accel_noise_density: 0.0,
        gyro_noise_density: 0.0,
        accel_bias: 0.0,
        gyro_bias: 0.0,
        scale_error: 0.0,
        ..base.clone()
    };
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
    let mut m = ImuModel::new(walk_only, &mut rng);
    let xs: Vec<f64> = (0..20_000)
        .map(|_| m.sample([0.0; 3], [0.0; 3], &mut rng).0[1])
        .collect();
    let inc = std_dev(&xs.windows(2).map(|w| w[1] - w[0]).collect::<Vec<_>>());
    let expect = base.accel_random_walk * (1.0 / base.rate).sqrt();
    assert!(
        (inc / expect - 1.0).abs() < 0.1,
        "walk increments {inc} vs {expect}"
    );
    // Turn-on bias and scale error over many IMUs.
    let (mut bias, mut scale) = (Vec::new(), Vec::new());
    let quiet = ImuParams {
        accel_noise_density: 0.0,
        gyro_noise_density: 0.0,
        accel_random_walk: 0.0,
        gyro_random_walk: 0.0,
        ..base.clone()
    };
    for seed in 0..2000 {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let mut m = ImuModel::new(quiet.clone(), &mut rng);
        let b = m.constant_bias().0[0];
        bias.push(b);
        let (a, _) = m.sample([1.0, 0.0, 0.0], [0.0; 3], &mut rng);
        scale.push(a[0] - b - 1.0);
    }
    assert!(
        (std_dev(&bias) / base.accel_bias - 1.0).abs() < 0.1,
        "turn-on bias σ {}",
        std_dev(&bias)
    );
    assert!(
        (std_dev(&scale) / base.scale_error - 1.0).abs() < 0.1,
        "scale σ {}",
        std_dev(&scale)
    );
}

#[test]
fn rangefinder_over_the_floor_and_over_a_robot_top() {
    let target = green_target_at_5_5();
    let mut cfg = ArenaConfig::mission7(2);
    cfg.vehicle.rangefinder.rate = 200.0;
    let mut a = Arena::with_starts(cfg.clone(), &[target], &[]);
    let z = 1.5;
    let sensor_height = z - DRONE_HALF_EXTENTS[2] as f64;
    let mut over_floor = Vec::new();
    for _ in 0..800 {
        a.place_drone([12.0, 12.0, z]);
        over_floor.push(a.step().range.unwrap().distance as f64);
    }
    let mean = over_floor.iter().sum::<f64>() / over_floor.len() as f64;
    assert!(
        (mean - sensor_height).abs() < 0.005,
        "floor: {mean} vs {sensor_height}"
    );
    assert!(
        (std_dev(&over_floor) / cfg.vehicle.rangefinder.sigma - 1.0).abs() < 0.1,
        "σ {}",
        std_dev(&over_floor)
    );
    // Over the target's top plate: the plate is ROBOT_TOP above the floor.
    let mut b = Arena::with_starts(
        ArenaConfig {
            vehicle: cfg.vehicle.clone(),
            ..ArenaConfig::mission7(3)
        },
        &[target],
        &[],
    );
    let mut over_robot = Vec::new();
    for _ in 0..400 {
        let p = b.robot_pose(0).unwrap();
        b.place_drone([p.x, p.y, z]);
        over_robot.push(b.step().range.unwrap().distance as f64);
    }
    let mean = over_robot.iter().sum::<f64>() / over_robot.len() as f64;
    let expect = sensor_height - ROBOT_TOP as f64;
    assert!(
        (mean - expect).abs() < 0.01,
        "robot top: {mean} vs {expect}"
    );
    // Out of range: NaN.
    let mut c = Arena::with_starts(
        ArenaConfig {
            vehicle: cfg.vehicle.clone(),
            ..ArenaConfig::mission7(4)
        },
        &[],
        &[],
    );
    c.place_drone([10.0, 10.0, 60.0]);
    assert!(c.step().range.unwrap().distance.is_nan());
    // Landed: the sensor at the bottom of the frame is closer than its minimum range.
    let mut d = Arena::with_starts(
        ArenaConfig {
            vehicle: cfg.vehicle.clone(),
            ..ArenaConfig::mission7(4)
        },
        &[],
        &[],
    );
    assert!(
        d.step().range.unwrap().distance.is_nan(),
        "below min range reads NaN"
    );
}

#[test]
fn a_drone_landing_on_a_target_is_a_top_touch_and_it_turns_45_degrees() {
    let target = Start {
        pose: Pose2 {
            x: 5.0,
            y: 5.0,
            heading: 0.0,
        },
        color: msgs::color::RED,
        pole_height: 0.0,
    };
    let mut a = Arena::with_starts(ArenaConfig::mission7(5), &[target], &[]);
    // Let it drive, then drop the drone onto it from just above its plate.
    for _ in 0..100 {
        a.step();
    }
    let p = a.robot_pose(0).unwrap();
    a.place_drone([
        p.x,
        p.y,
        ROBOT_TOP as f64 + DRONE_HALF_EXTENTS[2] as f64 + 0.02,
    ]);
    let mut touch = None;
    for _ in 0..40 {
        let out = a.step();
        if let Some(e) = out
            .events
            .iter()
            .find(|e| e.kind == msgs::event_kind::TOP_TOUCH)
        {
            touch = Some(e.robot_id);
        }
    }
    assert_eq!(touch, Some(0));
    assert_eq!(a.score().top_touches, 1);
    assert_eq!(a.robot_mode(0), Some(msgs::robot_mode::SPIN_TOUCH));
}

#[test]
fn touching_an_obstacle_is_a_crash() {
    let obstacle = Start {
        pose: Pose2 {
            x: 10.0,
            y: 5.0,
            heading: std::f64::consts::PI,
        },
        color: msgs::color::UNKNOWN,
        pole_height: 1.8,
    };
    let mut a = Arena::with_starts(ArenaConfig::mission7(6), &[], &[obstacle]);
    let p = a.robot_pose(0).unwrap();
    // Hover-height drone drifting into the pole: place it beside the pole at 1 m.
    a.place_drone([p.x, p.y + 0.3, 1.0]);
    let mut crashed = false;
    for _ in 0..60 {
        crashed |= a
            .step()
            .events
            .iter()
            .any(|e| e.kind == msgs::event_kind::CRASH);
    }
    assert!(
        crashed,
        "the drone falling beside the pole onto the obstacle must crash"
    );
    assert!(a.score().crashes >= 1);
}

#[test]
fn the_rangefinder_sees_robots_outside_the_physics_world_as_inside_it() {
    // A target's top plate and an obstacle's 1.5 m pole under a drone at 2.5 m: far enough
    // that neither robot joins the rapier world (the ray is cast on their shapes through
    // parry), and again with every robot kept in the world. Readings without noise agree.
    let target = green_target_at_5_5();
    let obstacle = Start {
        pose: Pose2 {
            x: 14.0,
            y: 14.0,
            heading: 0.0,
        },
        color: msgs::color::UNKNOWN,
        pole_height: 1.5,
    };
    let z = 2.5;
    let sensor_height = z - DRONE_HALF_EXTENTS[2] as f64;
    for (id, top) in [(0u32, ROBOT_TOP as f64), (1, 1.5)] {
        let mut readings = Vec::new();
        for engage_all in [false, true] {
            let mut cfg = ArenaConfig::mission7(7);
            cfg.engage_all = engage_all;
            cfg.vehicle.rangefinder.sigma = 0.0;
            cfg.vehicle.rangefinder.rate = 200.0;
            let mut a = Arena::with_starts(cfg, &[target], &[obstacle]);
            a.step();
            let p = a.robot_pose(id).unwrap();
            a.place_drone([p.x, p.y, z]);
            let d = a.step().range.unwrap().distance as f64;
            assert_eq!(a.robot_engaged(id), Some(engage_all));
            readings.push(d);
        }
        let expect = sensor_height - top;
        for d in &readings {
            assert!((d - expect).abs() < 5e-3, "robot {id}: {d} vs {expect}");
        }
        assert!((readings[0] - readings[1]).abs() < 1e-4, "{readings:?}");
    }
}
