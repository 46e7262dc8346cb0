//! The planner against independent references: the QP against the closed form, the flatness
//! map against finite differences and the simulator's own mixer, a thousand random plans
//! against an independent dense force check.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use rand::{RngExt, SeedableRng};
use traj::minsnap::{self, snap_cost};
use traj::*;

fn model() -> Model {
    Model::new(&Vehicle::m7()).unwrap()
}

fn three_segments() -> Problem {
    Problem {
        waypoints: vec![
            Waypoint {
                position: [2.0, 3.0, 1.5],
                yaw: Some(0.2),
            },
            Waypoint::at([4.0, 5.0, 2.5]),
            Waypoint {
                position: [7.0, 4.0, 2.0],
                yaw: Some(1.5),
            },
            Waypoint::at([9.0, 8.0, 3.0]),
        ],
        start: Boundary {
            velocity: Some([0.5, -0.3, 0.2]),
            acceleration: Some([0.4, 0.1, -0.2]),
            jerk: Some([0.0, 0.3, 0.0]),
            yaw_rate: Some(0.1),
            yaw_acceleration: Some(0.0),
        },
        end: Boundary {
            velocity: Some([1.0, 0.0, 0.0]),
            ..Boundary::free()
        },
        constraints: Constraints::default(),
    }
}

fn derivs(tr: &Trajectory, seg: usize, tau: f64) -> [[f64; 8]; 4] {
    tr.segment_derivatives::<8>(seg, tau)
}

#[test]
fn closed_form_hits_waypoints_is_continuous_to_snap_and_meets_end_states() {
    let p = three_segments();
    let durations = [1.3, 2.1, 1.7];
    let tr = minsnap::closed_form(&p, &durations).unwrap();
    let yaws = p.yaws();
    for (i, w) in p.waypoints.iter().enumerate() {
        let (seg, tau) = if i < 3 { (i, 0.0) } else { (2, durations[2]) };
        let d = derivs(&tr, seg, tau);
        for ax in 0..3 {
            assert!((d[ax][0] - w.position[ax]).abs() < 1e-9, "waypoint {i}");
        }
        assert!((d[3][0] - yaws[i]).abs() < 1e-9);
    }
    for knot in 1..3 {
        let a = derivs(&tr, knot - 1, durations[knot - 1]);
        let b = derivs(&tr, knot, 0.0);
        for ax in 0..4 {
            // Continuity up to snap is the requirement; the optimum is C⁶.
            for r in 0..=6 {
                let scale = a[ax][r].abs().max(1.0);
                assert!(
                    (a[ax][r] - b[ax][r]).abs() < 1e-7 * scale,
                    "knot {knot} axis {ax} derivative {r}: {} vs {}",
                    a[ax][r],
                    b[ax][r]
                );
            }
        }
    }
    let s = derivs(&tr, 0, 0.0);
    let sv = p.start.velocity.unwrap();
    let sa = p.start.acceleration.unwrap();
    let sj = p.start.jerk.unwrap();
    for ax in 0..3 {
        assert!((s[ax][1] - sv[ax]).abs() < 1e-9);
        assert!((s[ax][2] - sa[ax]).abs() < 1e-9);
        assert!((s[ax][3] - sj[ax]).abs() < 1e-9);
    }
    assert!((s[3][1] - 0.1).abs() < 1e-9);
    let e = derivs(&tr, 2, durations[2]);
    for ax in 0..3 {
        assert!((e[ax][1] - [1.0, 0.0, 0.0][ax]).abs() < 1e-9);
        // Free acceleration and jerk: the natural conditions d⁵ = d⁴ = 0.
        assert!(e[ax][5].abs() < 1e-6 && e[ax][4].abs() < 1e-6);
    }
}

#[test]
fn the_qp_without_inequalities_lands_on_the_closed_form() {
    let p = three_segments();
    let durations = [1.3, 2.1, 1.7];
    let cf = minsnap::closed_form(&p, &durations).unwrap();
    let qp = minsnap::qp(&p, &durations).unwrap();
    let (jc, jq) = (snap_cost(&cf), snap_cost(&qp));
    assert!((jc - jq).abs() < 1e-6 * jc, "snap cost {jc} vs {jq}");
    for k in 0..=100 {
        let t = cf.duration() * k as f64 / 100.0;
        let (a, b) = (cf.sample(t), qp.sample(t));
        for ax in 0..3 {
            assert!((a.position[ax] - b.position[ax]).abs() < 1e-5, "t {t}");
            assert!(
                (a.acceleration[ax] - b.acceleration[ax]).abs() < 1e-3,
                "t {t}"
            );
        }
    }
    // And the closed form is a minimum: perturbing the QP's free coefficients only adds cost
    // (checked through the QP itself on a tighter problem below); here the durations move it.
    let other = minsnap::closed_form(&p, &[1.3, 2.1, 1.7].map(|d: f64| d * 1.1)).unwrap();
    assert!(
        snap_cost(&other) < jc,
        "longer durations must lower the snap cost"
    );
}

fn dense_extremes(tr: &Trajectory, f: impl Fn(&Sample) -> f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let n = (tr.duration() / 1e-3) as usize;
    for k in 0..=n {
        let v = f(&tr.sample(k as f64 * 1e-3));
        lo = lo.min(v);
        hi = hi.max(v);
    }
    (lo, hi)
}

#[test]
fn inequality_constraints_hold_everywhere_and_bind() {
    // Plateaus just under the 3 m ceiling and just over the 1 m floor: unconstrained, the
    // curve bulges through both between their waypoints.
    let mut p = Problem::rest_to_rest(&[
        [2.0, 2.0, 2.0],
        [3.0, 2.0, 2.95],
        [4.0, 2.0, 2.95],
        [5.0, 2.0, 1.05],
        [6.0, 2.0, 1.05],
        [7.0, 2.0, 2.0],
    ]);
    let d = [0.8; 5];
    let free = minsnap::closed_form(&p, &d).unwrap();
    let (zlo, zhi) = dense_extremes(&free, |s| s.position[2]);
    assert!(
        zhi > 3.0 && zlo < 1.0,
        "the test case must violate: {zlo}..{zhi}"
    );
    p.constraints.altitude = Some([1.0, 3.0]);
    let con = minsnap::qp(&p, &d).unwrap();
    let (zlo, zhi) = dense_extremes(&con, |s| s.position[2]);
    assert!(zlo >= 1.0 - 1e-6 && zhi <= 3.0 + 1e-6, "{zlo}..{zhi}");
    for (i, w) in p.waypoints.iter().enumerate() {
        let s = con.sample(con.knot_times()[i]);
        assert!((s.position[2] - w.position[2]).abs() < 1e-5);
    }

    // A pole just beyond a corner, where the unconstrained curve overshoots.
    let mut p = Problem::rest_to_rest(&[[2.0, 2.0, 2.0], [4.0, 2.0, 2.0], [4.0, 4.0, 2.0]]);
    let col = Column {
        centre: [4.45, 1.8],
        radius: 0.2,
    };
    let d = [1.5, 1.5];
    let dist = |s: &Sample| {
        ((s.position[0] - col.centre[0]).powi(2) + (s.position[1] - col.centre[1]).powi(2)).sqrt()
    };
    let free = minsnap::closed_form(&p, &d).unwrap();
    // The straight legs clear radius + margin (0.48 m; the corner is 0.492 m away); the free
    // curve swings wider than the corner and does not.
    let (dlo, _) = dense_extremes(&free, dist);
    p.constraints.keep_out = vec![col];
    p.constraints.keep_out_margin = 0.28;
    assert!(
        dlo < 0.48,
        "the free curve must come within radius + margin: {dlo}"
    );
    let con = minsnap::qp(&p, &d).unwrap();
    let (dlo, _) = dense_extremes(&con, dist);
    assert!(dlo >= 0.48 - 1e-6, "keep-out violated: {dlo}");

    // A per-axis speed limit.
    // (One rest-to-rest segment cannot be limited: its velocity is c·s³(1−s)³. Three can.)
    let mut p = Problem::rest_to_rest(&[
        [2.0, 2.0, 2.0],
        [4.0, 2.0, 2.0],
        [6.0, 2.0, 2.0],
        [8.0, 2.0, 2.0],
    ]);
    let d = [1.0; 3];
    let free = minsnap::closed_form(&p, &d).unwrap();
    let (_, vfree) = dense_extremes(&free, |s| s.velocity[0]);
    let limit = 0.93 * vfree;
    p.constraints.max_velocity = Some([limit, 4.0, 1.0]);
    let con = minsnap::qp(&p, &d).unwrap();
    let (vlo, vhi) = dense_extremes(&con, |s| s.velocity[0]);
    assert!(
        vhi <= limit + 1e-6 && vlo >= -limit - 1e-6,
        "{vlo}..{vhi} vs {limit}"
    );
}

/// Mellinger's attitude construction, written again here.
fn attitude(s: &Sample) -> Matrix3<f64> {
    let v = Vehicle::m7();
    let t = Vector3::from(s.acceleration)
        + Vector3::new(0.0, 0.0, GRAVITY)
        + Vector3::from(s.velocity) * (v.linear_drag / v.mass);
    let z = t.normalize();
    let xc = Vector3::new(s.yaw.cos(), s.yaw.sin(), 0.0);
    let y = z.cross(&xc).normalize();
    let x = y.cross(&z);
    Matrix3::from_columns(&[x, y, z])
}

fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

/// Body rate by a central difference of the attitude.
fn fd_rate(tr: &Trajectory, t: f64, h: f64) -> Vector3<f64> {
    let r = attitude(&tr.sample(t));
    let d = (attitude(&tr.sample(t + h)) - attitude(&tr.sample(t - h))) / (2.0 * h);
    vee(&(r.transpose() * d))
}

/// The simulator's mixer as a matrix, from its own `wrench`.
fn sim_mixer() -> Matrix4<f64> {
    let p = arena_sim::vehicle::VehicleParams::default_m7();
    let mut a = Matrix4::zeros();
    for i in 0..4 {
        let mut f = [0.0; 4];
        f[i] = 1.0;
        let (c, tau) = p.wrench(f);
        a[(0, i)] = c;
        a[(1, i)] = tau[0];
        a[(2, i)] = tau[1];
        a[(3, i)] = tau[2];
    }
    a
}

/// Motor forces by finite differences and the simulator's mixer: independent of
/// `traj::flat` except for the trajectory samples.
fn fd_forces(tr: &Trajectory, t: f64, inv: &Matrix4<f64>) -> [f64; 4] {
    let v = Vehicle::m7();
    let h = 1e-4;
    let s = tr.sample(t);
    let t_vec = Vector3::from(s.acceleration)
        + Vector3::new(0.0, 0.0, GRAVITY)
        + Vector3::from(s.velocity) * (v.linear_drag / v.mass);
    let w = fd_rate(tr, t, h);
    let wd = (fd_rate(tr, t + h, h) - fd_rate(tr, t - h, h)) / (2.0 * h);
    let j = Vector3::from(v.inertia);
    let tau = j.component_mul(&wd) + w.cross(&j.component_mul(&w)) + w * v.angular_drag;
    let f = inv * Vector4::new(v.mass * t_vec.norm(), tau.x, tau.y, tau.z);
    [f[0], f[1], f[2], f[3]]
}

#[test]
fn the_flatness_map_matches_finite_differences_and_the_simulators_mixer() {
    let m = model();
    let p = three_segments();
    let tr = minsnap::closed_form(&p, &[1.1, 1.4, 1.2]).unwrap();
    let inv = sim_mixer().try_inverse().unwrap();
    let mut checked = 0;
    for k in 1..60 {
        let t = tr.duration() * k as f64 / 60.0;
        let f = m.flat_state(&tr.sample(t)).unwrap();
        // Attitude.
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            f.attitude[0],
            f.attitude[1],
            f.attitude[2],
            f.attitude[3],
        ));
        let r = attitude(&tr.sample(t));
        assert!((q.to_rotation_matrix().matrix() - r).norm() < 1e-9);
        // Thrust: m a = F z − m g e_z − c v.
        let s = tr.sample(t);
        let v = Vehicle::m7();
        let lhs = Vector3::from(s.acceleration) * v.mass;
        let rhs = r.column(2) * f.collective_thrust
            - Vector3::new(0.0, 0.0, v.mass * GRAVITY)
            - Vector3::from(s.velocity) * v.linear_drag;
        assert!((lhs - rhs).norm() < 1e-9);
        // Body rates and angular accelerations.
        let h = 1e-4;
        let w = fd_rate(&tr, t, h);
        let wd = (fd_rate(&tr, t + h, h) - fd_rate(&tr, t - h, h)) / (2.0 * h);
        for a in 0..3 {
            assert!(
                (f.body_rate[a] - w[a]).abs() < 1e-6 * (1.0 + w[a].abs()),
                "t {t} rate {a}: {} vs {}",
                f.body_rate[a],
                w[a]
            );
            assert!(
                (f.angular_acceleration[a] - wd[a]).abs() < 1e-3 * (1.0 + wd[a].abs()),
                "t {t} angular acceleration {a}: {} vs {}",
                f.angular_acceleration[a],
                wd[a]
            );
        }
        // Motor forces through the simulator's mixer.
        let fd = fd_forces(&tr, t, &inv);
        for i in 0..4 {
            assert!((f.motor_forces[i] - fd[i]).abs() < 1e-3, "t {t} motor {i}");
        }
        // And forward: the simulator's wrench of our forces is our thrust and torque.
        let (c, tau) = arena_sim::vehicle::VehicleParams::default_m7().wrench(f.motor_forces);
        assert!((c - f.collective_thrust).abs() < 1e-9);
        for a in 0..3 {
            assert!((tau[a] - f.torque[a]).abs() < 1e-9);
        }
        checked += 1;
    }
    assert_eq!(checked, 59);
}

#[test]
fn straight_moves_are_within_one_and_a_half_of_the_bang_bang_bound() {
    let m = model();
    for d in [5.0, 10.0] {
        let p = Problem::rest_to_rest(&[[5.0, 10.0, 2.0], [5.0 + d, 10.0, 2.0]]);
        let r = plan_min_time(&p, &m, &MinTimeOptions::default()).unwrap();
        let ratio = r.total_time / mintime::bang_bang_time(&m, d);
        assert!(ratio > 1.0 && ratio <= 1.5, "{d} m: ratio {ratio}");
        // It is also near the limit: 2 % faster breaks it.
        let faster: Vec<f64> = r.trajectory.durations.iter().map(|x| x * 0.98).collect();
        let tr = minsnap::solve(&p, &faster).unwrap();
        let v = mintime::verify(&m, &tr, r.force_limits, 1e-3);
        assert!(
            v.violation_at.is_some(),
            "{d} m: not time-optimal along its own scaling"
        );
    }
}

#[test]
fn a_thousand_random_plans_pass_an_independent_dense_force_check() {
    let m = model();
    let inv = sim_mixer().try_inverse().unwrap();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    let (mut planned, mut refused, mut samples) = (0, 0, 0usize);
    let mut worst_margin = f64::INFINITY;
    for case in 0..1000 {
        let n = rng.random_range(2..=8);
        let mut pts: Vec<[f64; 3]> = Vec::new();
        while pts.len() < n {
            let p = [
                rng.random_range(0.5..19.5),
                rng.random_range(0.5..19.5),
                rng.random_range(0.5..4.0),
            ];
            if pts.last().is_none_or(|q: &[f64; 3]| {
                (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>() > 0.25
            }) {
                pts.push(p);
            }
        }
        let mut vel = || {
            [
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-1.0..1.0),
            ]
        };
        let (v0, v1) = (vel(), vel());
        let mut p = Problem::rest_to_rest(&pts);
        p.start.velocity = Some(v0);
        p.end.velocity = Some(v1);
        // Every tenth case asks for an end acceleration the motors cannot give.
        if case % 10 == 9 {
            p.end.acceleration = Some([25.0, 0.0, 0.0]);
        }
        match plan_min_time(&p, &m, &MinTimeOptions::default()) {
            Ok(r) => {
                planned += 1;
                let tr = &r.trajectory;
                let k_max = (tr.duration() / 1e-3).floor() as usize;
                for k in 0..=k_max {
                    let t = (k as f64 * 1e-3).clamp(2e-4, tr.duration() - 2e-4);
                    let f = fd_forces(tr, t, &inv);
                    for x in f {
                        worst_margin = worst_margin.min(25.0 - x).min(x - 0.5);
                    }
                    samples += 1;
                }
                assert!(
                    worst_margin > -0.01,
                    "case {case}: a returned trajectory leaves the motor limits by {} N",
                    -worst_margin
                );
                // Waypoints and end states as asked.
                let e = tr.sample(tr.duration());
                for a in 0..3 {
                    assert!((e.velocity[a] - v1[a]).abs() < 1e-6);
                    assert!((e.position[a] - pts[n - 1][a]).abs() < 1e-6);
                }
            }
            Err(e) => {
                refused += 1;
                assert!(
                    case % 10 == 9 && matches!(e, PlanError::ThrustInsufficient { at: "end", .. }),
                    "case {case}: unexpected refusal {e}"
                );
            }
        }
    }
    assert_eq!((planned, refused), (900, 100));
    assert!(samples > 1_000_000, "{samples}");
    // The plans use the motors: the tightest sample is close to a limit.
    assert!(worst_margin < 0.05, "{worst_margin}");
}

#[test]
fn bad_requests_are_typed_errors() {
    let m = model();
    let o = MinTimeOptions::default();
    let mut p = Problem::rest_to_rest(&[[1.0, 1.0, 1.0], [f64::NAN, 2.0, 2.0]]);
    assert!(matches!(
        plan_min_time(&p, &m, &o),
        Err(PlanError::NonFinite { .. })
    ));
    p.waypoints[1].position = [1.0, 1.0, 1.0];
    assert_eq!(
        plan_min_time(&p, &m, &o),
        Err(PlanError::DuplicateWaypoint { index: 0 })
    );
    let mut p = Problem::rest_to_rest(&[[1.0, 1.0, 1.0], [3.0, 2.0, 5.0]]);
    p.constraints.altitude = Some([0.5, 4.0]);
    assert!(matches!(
        plan_min_time(&p, &m, &o),
        Err(PlanError::WaypointOutsideAltitude { index: 1, .. })
    ));
    assert_eq!(
        plan_min_time(&Problem::rest_to_rest(&[[1.0, 1.0, 1.0]]), &m, &o),
        Err(PlanError::TooFewWaypoints(1))
    );
    // A corridor that closes: leaving at 3 m/s while the speed limit is 1 m/s.
    let mut p = Problem::rest_to_rest(&[[1.0, 1.0, 1.0], [3.0, 1.0, 1.0]]);
    p.start.velocity = Some([3.0, 0.0, 0.0]);
    p.constraints.max_velocity = Some([1.0, 1.0, 1.0]);
    assert!(matches!(
        minsnap::qp(&p, &[2.0]),
        Err(PlanError::Infeasible(_))
    ));
    // A pole on the straight line.
    let mut p = Problem::rest_to_rest(&[[1.0, 1.0, 1.0], [5.0, 1.0, 1.0]]);
    p.constraints.keep_out = vec![Column {
        centre: [3.0, 1.1],
        radius: 0.2,
    }];
    assert_eq!(
        plan_min_time(&p, &m, &o),
        Err(PlanError::SegmentCrossesKeepOut {
            segment: 0,
            column: 0
        })
    );
    // An end state the thrust cannot hold.
    let mut p = Problem::rest_to_rest(&[[1.0, 1.0, 1.0], [5.0, 1.0, 1.0]]);
    p.end.acceleration = Some([0.0, 0.0, -10.0]);
    assert!(matches!(
        plan_min_time(&p, &m, &o),
        Err(PlanError::ThrustInsufficient { at: "end", .. })
    ));
    // A vehicle that cannot hover.
    let mut v = Vehicle::m7();
    v.motor_max_thrust = 10.0;
    assert!(matches!(Model::new(&v), Err(PlanError::BadVehicle(_))));
    assert!(matches!(
        minsnap::closed_form(&Problem::rest_to_rest(&[[1.0; 3], [2.0; 3]]), &[0.0]),
        Err(PlanError::BadDuration { .. })
    ));
}

#[test]
fn minimum_time_with_constraints_uses_the_qp_and_keeps_them() {
    let m = model();
    let mut p = Problem::rest_to_rest(&[[2.0, 2.0, 1.5], [4.0, 4.0, 2.8], [6.0, 2.0, 1.5]]);
    p.constraints.altitude = Some([1.0, 3.0]);
    p.constraints.keep_out = vec![Column {
        centre: [4.0, 3.3],
        radius: 0.2,
    }];
    p.constraints.keep_out_margin = 0.2;
    let r = plan_min_time(&p, &m, &MinTimeOptions::default()).unwrap();
    let tr = &r.trajectory;
    let (zlo, zhi) = dense_extremes(tr, |s| s.position[2]);
    assert!(zlo >= 1.0 - 1e-6 && zhi <= 3.0 + 1e-6);
    let (dlo, _) = dense_extremes(tr, |s| {
        ((s.position[0] - 4.0).powi(2) + (s.position[1] - 3.3).powi(2)).sqrt()
    });
    assert!(dlo >= 0.4 - 1e-6, "{dlo}");
    assert!(r.peak_motor_force <= 25.0 && r.min_motor_force >= 0.5);
}

/// The horizontal limit, checked on finite differences of the planned positions (not the
/// planner's own derivatives): every 5 ms, `|a_xy + k v_xy| <= limit` to within the
/// differencing error, and the limit is what binds (the plan is slower than without it, and
/// its peak is at the limit).
#[test]
fn a_horizontal_acceleration_limit_holds_on_finite_differences_and_binds() {
    let m = model();
    let k = m.drag_per_mass();
    let mut p = Problem::rest_to_rest(&[[2.0, 3.0, 1.5], [9.0, 8.0, 2.5], [15.0, 4.0, 1.0]]);
    p.start.velocity = Some([1.5, 0.0, 0.0]);
    p.start.acceleration = Some([1.0, 0.5, 0.0]);
    let free = plan_min_time(&p, &m, &MinTimeOptions::default()).unwrap();
    for limit in [2.5, 4.0] {
        let opts = MinTimeOptions {
            max_horizontal_accel: Some(limit),
            ..MinTimeOptions::default()
        };
        let r = plan_min_time(&p, &m, &opts).unwrap();
        assert!(
            r.total_time > free.total_time * 1.05,
            "{limit} m/s²: {} s against {} s unlimited",
            r.total_time,
            free.total_time
        );
        let tr = &r.trajectory;
        let h = 1e-4;
        let pos = |t: f64| tr.sample(t).position;
        let mut peak: f64 = 0.0;
        let mut t = h;
        while t < tr.duration() - h {
            let (a, b, c) = (pos(t - h), pos(t), pos(t + h));
            let acc = |i: usize| (a[i] - 2.0 * b[i] + c[i]) / (h * h);
            let vel = |i: usize| (c[i] - a[i]) / (2.0 * h);
            let hor = (acc(0) + k * vel(0)).hypot(acc(1) + k * vel(1));
            peak = peak.max(hor);
            t += 5e-3;
        }
        assert!(peak <= limit * 1.01, "{limit} m/s²: peak {peak}");
        assert!(
            peak >= limit * 0.95,
            "{limit} m/s²: peak {peak}, the limit does not bind"
        );
        assert!((r.peak_horizontal_accel - peak).abs() < 0.05 * limit);
    }
    // The unlimited plan goes past the tighter limit (so the test above can fail).
    assert!(
        free.peak_horizontal_accel > 4.0 * 1.2,
        "{}",
        free.peak_horizontal_accel
    );
    // A start state that already needs more than the limit is refused with a reason.
    let opts = MinTimeOptions {
        max_horizontal_accel: Some(0.5),
        ..MinTimeOptions::default()
    };
    match plan_min_time(&p, &m, &opts) {
        Err(traj::PlanError::Infeasible(msg)) => assert!(msg.contains("start"), "{msg}"),
        other => panic!("expected a refusal, got {other:?}"),
    }
}
