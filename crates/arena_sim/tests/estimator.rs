//! The EKF2-like estimator on synthetic inputs: propagation against the closed form, delayed
//! EV fusion against an undelayed reference, range gating, NaN handling, and the ODOMETRY
//! boundary against the companion's forward conversion.

use arena_sim::autopilot::ev_from_odometry;
use arena_sim::estimator::{Ekf2, EkfParams, EvSample, ImuSample};
use mavlink::dialects::common::MavMessage;

const G: f64 = msgs::GRAVITY;
const DT_NS: u64 = 5_000_000; // 200 Hz

fn level_imu(t_ns: u64, accel_world: [f64; 3]) -> ImuSample {
    // Level, yaw 0: body FLU = world ENU; specific force = a − g.
    ImuSample {
        t_ns,
        accel: [accel_world[0], accel_world[1], accel_world[2] + G],
        gyro: [0.0; 3],
    }
}

fn ev(t_ns: u64, p: [f64; 3]) -> EvSample {
    EvSample {
        t_ns,
        position: p,
        position_var: [0.02f64.powi(2); 3],
        yaw: 0.0,
        yaw_var: 0.05f64.powi(2),
        velocity: [f64::NAN; 3],
        velocity_var: [f64::NAN; 3],
        reset_counter: 0,
    }
}

#[test]
fn propagation_with_a_constant_velocity_imu_matches_the_closed_form() {
    let mut f = Ekf2::new(EkfParams::default_m7());
    let v0 = [1.0, -0.5, 0.2];
    f.set_state([1.0, 2.0, 3.0], v0, [0.0, 0.0, 0.0, 1.0]);
    f.set_in_air(true);
    for k in 0..=400u64 {
        f.predict(&level_imu(k * DT_NS, [0.0; 3]));
    }
    let e = f.estimate();
    let t = 2.0;
    let expect = [1.0 + v0[0] * t, 2.0 + v0[1] * t, 3.0 + v0[2] * t];
    for i in 0..3 {
        assert!((e.position[i] - expect[i]).abs() < 1e-9, "{:?}", e.position);
        assert!((e.velocity[i] - v0[i]).abs() < 1e-9);
    }
    // Constant acceleration: p = p0 + v0 t + a t^2 / 2.
    let mut f = Ekf2::new(EkfParams::default_m7());
    f.set_state([0.0; 3], [0.0; 3], [0.0, 0.0, 0.0, 1.0]);
    f.set_in_air(true);
    let a = [0.5, 0.0, -0.2];
    for k in 0..=200u64 {
        f.predict(&level_imu(k * DT_NS, a));
    }
    let e = f.estimate();
    #[allow(clippy::needless_range_loop)] // i indexes three arrays
    for i in 0..3 {
        assert!(
            (e.position[i] - 0.5 * a[i]).abs() < 1e-9,
            "{:?}",
            e.position
        );
        assert!((e.velocity[i] - a[i]).abs() < 1e-9);
    }
}

/// A filter moving at 1 m/s east, fused with an EV sample of a 0.1 m offset position.
/// `late`: deliver the sample 60 ms after its capture, stamped this much after the capture
/// `[s]`; `None`: fuse it at once.
fn run_delayed(delay_s: f64, late: Option<f64>) -> ([f64; 3], [f64; 3]) {
    let p = EkfParams {
        ev_delay: delay_s,
        ..EkfParams::default_m7()
    };
    let mut f = Ekf2::new(p);
    f.set_state([0.0, 0.0, 2.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]);
    f.set_in_air(true);
    let mut k = 0u64;
    let mut step = |f: &mut Ekf2| {
        f.predict(&level_imu(k * DT_NS, [0.0; 3]));
        k += 1;
    };
    for _ in 0..=100 {
        step(&mut f);
    }
    // First EV (a reset) at t = 0.5 s: the true position.
    let first_stamp = 100 * DT_NS
        + late
            .map_or(0, |o| (o * 1e9) as u64)
            .min((delay_s * 1e9) as u64);
    assert!(f.fuse_ev(&ev(first_stamp, [0.5, 0.0, 2.0])));
    for _ in 0..20 {
        step(&mut f);
    }
    // The sample valid at t = 0.6 s (k = 120) says y = 0.1.
    let sample = ev(120 * DT_NS, [0.6, 0.1, 2.0]);
    if let Some(stamp_offset) = late {
        // Arriving 60 ms later.
        for _ in 0..12 {
            step(&mut f);
        }
        let late = EvSample {
            t_ns: sample.t_ns + (stamp_offset * 1e9) as u64,
            ..sample
        };
        assert!(f.fuse_ev(&late));
    } else {
        f.fuse_ev(&sample);
        for _ in 0..12 {
            step(&mut f);
        }
    }
    let e = f.estimate();
    (e.position, e.velocity)
}

#[test]
fn a_delayed_ev_sample_corrects_the_state_at_its_own_time() {
    let (p_ref, v_ref) = run_delayed(0.0, None);
    // Stamped 50 ms after its capture (EKF2_EV_DELAY = 50 ms), received 60 ms after it.
    let (p_del, v_del) = run_delayed(0.05, Some(0.05));
    // The correction happened (y pulled towards 0.1) ...
    assert!(p_ref[1] > 0.05, "{p_ref:?}");
    // ... and the delayed path ends where the undelayed reference does.
    for i in 0..3 {
        assert!(
            (p_ref[i] - p_del[i]).abs() < 1e-9 && (v_ref[i] - v_del[i]).abs() < 1e-9,
            "reference {p_ref:?} {v_ref:?}, delayed {p_del:?} {v_del:?}"
        );
    }
    // Fusing the late sample as if it were valid on arrival gives a different answer.
    let (p_naive, _) = run_delayed(0.0, Some(0.06));
    assert!((p_naive[1] - p_ref[1]).abs() > 1e-4 || (p_naive[0] - p_ref[0]).abs() > 1e-4);
}

#[test]
fn an_ev_sample_older_than_the_buffer_is_rejected() {
    let mut f = Ekf2::new(EkfParams::default_m7());
    f.set_state([0.0; 3], [0.0; 3], [0.0, 0.0, 0.0, 1.0]);
    for k in 0..=200u64 {
        f.predict(&level_imu(k * DT_NS, [0.0; 3]));
    }
    assert!(!f.fuse_ev(&ev(0, [0.0; 3])));
    assert_eq!(f.stats().ev_rejected, 1);
    assert!(f.fuse_ev(&ev(200 * DT_NS, [0.0; 3])));
    assert!(f.estimate().position_valid);
}

#[test]
fn range_gating_rejects_a_reading_0_4_m_short_and_fuses_the_floor() {
    let p = EkfParams::default_m7();
    let off = p.rng_pos_z;
    let mut f = Ekf2::new(p);
    f.set_state([5.0, 5.0, 2.0], [0.0; 3], [0.0, 0.0, 0.0, 1.0]);
    f.set_in_air(true);
    let mut k = 0u64;
    for _ in 0..=20 {
        f.predict(&level_imu(k * DT_NS, [0.0; 3]));
        k += 1;
    }
    f.fuse_ev(&ev((k - 1) * DT_NS, [5.0, 5.0, 2.0]));
    for _ in 0..200 {
        f.predict(&level_imu(k * DT_NS, [0.0; 3]));
        if k.is_multiple_of(6) {
            f.fuse_ev(&ev(k * DT_NS, [5.0, 5.0, 2.0]));
        }
        if k.is_multiple_of(4) {
            assert!(f.fuse_range(2.0 - off), "the floor");
        }
        k += 1;
    }
    let before = f.stats();
    // A robot's top 0.4 m (and 0.1 m) above the floor, and a pole 1.5 m below the drone.
    assert!(!f.fuse_range(2.0 - off - 0.4));
    assert!(!f.fuse_range(2.0 - off - 0.1));
    assert!(!f.fuse_range(0.5 - off));
    assert_eq!(f.stats().range_rejected, before.range_rejected + 3);
    assert!((f.estimate().position[2] - 2.0).abs() < 0.01);
    // Tilt compensation: 30 deg roll, the slant range to the floor is h / cos 30.
    let mut f2 = Ekf2::new(EkfParams::default_m7());
    let h = (30f64.to_radians() / 2.0).sin_cos();
    f2.set_state([5.0, 5.0, 2.0], [0.0; 3], [h.0, 0.0, 0.0, h.1]);
    f2.predict(&ImuSample {
        t_ns: 0,
        accel: [0.0, G * 0.5, G * 30f64.to_radians().cos()],
        gyro: [0.0; 3],
    });
    assert!(f2.fuse_range(2.0 / 30f64.to_radians().cos() - off));
    assert!((f2.estimate().position[2] - 2.0).abs() < 0.01);
}

#[test]
fn nan_inputs_are_counted_and_skipped() {
    let mut f = Ekf2::new(EkfParams::default_m7());
    f.set_state([1.0, 1.0, 1.0], [0.0; 3], [0.0, 0.0, 0.0, 1.0]);
    f.predict(&level_imu(0, [0.0; 3]));
    f.predict(&ImuSample {
        t_ns: DT_NS,
        accel: [f64::NAN, 0.0, G],
        gyro: [0.0; 3],
    });
    assert_eq!(f.stats().imu_invalid, 1);
    let mut bad = ev(0, [f64::NAN, 0.0, 0.0]);
    assert!(!f.fuse_ev(&bad));
    assert_eq!(f.stats().ev_invalid, 1);
    bad.position = [1.0, 1.0, 1.0];
    bad.yaw = f64::NAN;
    bad.position_var = [f64::NAN; 3];
    assert!(
        f.fuse_ev(&bad),
        "NaN yaw and covariance: position still fused"
    );
    assert!(!f.fuse_range(f64::NAN));
    let e = f.estimate();
    assert!(
        e.position
            .iter()
            .chain(&e.orientation)
            .all(|x| x.is_finite())
    );
}

#[test]
fn the_odometry_boundary_inverts_the_companions_conversion() {
    let q = {
        // yaw 0.7 rad, roll 0.1, pitch −0.05 (ENU/FLU)
        let (r, p, y) = (0.1f64, -0.05f64, 0.7f64);
        let (sr, cr) = (r / 2.0).sin_cos();
        let (sp, cp) = (p / 2.0).sin_cos();
        let (sy, cy) = (y / 2.0).sin_cos();
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    };
    let mut pose_cov = [0.0f32; 21];
    // x, y, z, roll, pitch, yaw variances (ENU).
    for (i, v) in [
        (0usize, 1e-4f32),
        (6, 4e-4),
        (11, 9e-4),
        (15, 1e-3),
        (18, 1e-3),
        (20, 2.5e-3),
    ] {
        pose_cov[i] = v;
    }
    let mut vel_cov = [0.0f32; 21];
    for i in [0usize, 6, 11, 15, 18, 20] {
        vel_cov[i] = 0.01;
    }
    let o = msgs::Odometry {
        header: msgs::Header {
            stamp_ns: 1_970_000_000,
            ..Default::default()
        },
        position: [3.0, 4.0, 2.5],
        orientation: q.map(|x| x as f32),
        velocity: [0.5, -0.25, 0.1],
        angular_velocity: [0.0; 3],
        pose_covariance: pose_cov,
        velocity_covariance: vel_cov,
        reset_counter: 3,
        ..Default::default()
    };
    let MavMessage::ODOMETRY(m) = mavlink_link::link::odometry_to_mavlink(&o) else {
        panic!("ODOMETRY");
    };
    let ev = ev_from_odometry(&m, 2_000_000_000).expect("supported frames");
    assert_eq!(ev.t_ns, 1_970_000_000);
    assert_eq!(ev.reset_counter, 3);
    for i in 0..3 {
        assert!((ev.position[i] - f64::from(o.position[i])).abs() < 1e-6);
        assert!(
            (ev.velocity[i] - f64::from(o.velocity[i])).abs() < 1e-5,
            "{:?}",
            ev.velocity
        );
        assert!((ev.velocity_var[i] - 0.01).abs() < 1e-6);
    }
    assert!((ev.yaw - 0.7).abs() < 1e-5, "yaw {}", ev.yaw);
    assert!((ev.position_var[0] - 1e-4).abs() < 1e-9);
    assert!((ev.position_var[1] - 4e-4).abs() < 1e-9);
    assert!((ev.position_var[2] - 9e-4).abs() < 1e-9);
    assert!((ev.yaw_var - 2.5e-3).abs() < 1e-9);
    // A stamp from another clock: the receive time.
    assert_eq!(ev_from_odometry(&m, 500_000_000).unwrap().t_ns, 500_000_000);
    // Unsupported frame.
    let mut m2 = m.clone();
    m2.frame_id = mavlink::dialects::common::MavFrame::MAV_FRAME_GLOBAL;
    assert!(ev_from_odometry(&m2, 2_000_000_000).is_none());
}
