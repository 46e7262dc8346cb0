//! The one frame boundary: m7's world ENU / body FLU ↔ PX4's local NED / body FRD.
//!
//! Used only by `mavlink_link` (and the simulated autopilot speaking MAVLink). Vectors map by
//! `(x, y, z)_NED = (y, x, −z)_ENU` (world) and `(x, y, z)_FRD = (x, −y, −z)_FLU` (body); an
//! attitude `q` (body → world) maps as `q_NED_FRD = q_ENU→NED ⊗ q_ENU_FLU ⊗ q_FRD→FLU`.
//! Quaternions are `[x, y, z, w]`.

const S: f32 = core::f32::consts::FRAC_1_SQRT_2;
/// Rotation taking ENU coordinates to NED: 180° about (1, 1, 0)/√2.
const Q_ENU_TO_NED: [f32; 4] = [S, S, 0.0, 0.0];
/// Rotation taking FRD coordinates to FLU: 180° about x.
const Q_FRD_TO_FLU: [f32; 4] = [1.0, 0.0, 0.0, 0.0];

/// World vector (position, velocity, acceleration) ENU → NED.
pub fn enu_to_ned(v: [f32; 3]) -> [f32; 3] {
    [v[1], v[0], -v[2]]
}

/// World vector NED → ENU (the inverse of [`enu_to_ned`]).
pub fn ned_to_enu(v: [f32; 3]) -> [f32; 3] {
    [v[1], v[0], -v[2]]
}

/// Body vector (angular rate, specific force) FLU → FRD.
pub fn flu_to_frd(v: [f32; 3]) -> [f32; 3] {
    [v[0], -v[1], -v[2]]
}

/// Body vector FRD → FLU (the inverse of [`flu_to_frd`]).
pub fn frd_to_flu(v: [f32; 3]) -> [f32; 3] {
    [v[0], -v[1], -v[2]]
}

/// Yaw ENU (0 = east, counter-clockwise) → NED heading (0 = north, clockwise) `[rad]`, in (−π, π].
pub fn yaw_enu_to_ned(yaw: f32) -> f32 {
    wrap_pi(core::f32::consts::FRAC_PI_2 - yaw)
}

/// NED heading → ENU yaw (the inverse of [`yaw_enu_to_ned`]) `[rad]`, in (−π, π].
pub fn yaw_ned_to_enu(yaw: f32) -> f32 {
    wrap_pi(core::f32::consts::FRAC_PI_2 - yaw)
}

/// Attitude body FLU → world ENU, to body FRD → world NED. Quaternions `[x, y, z, w]`.
pub fn attitude_enu_flu_to_ned_frd(q: [f32; 4]) -> [f32; 4] {
    normalize(mul(mul(Q_ENU_TO_NED, q), Q_FRD_TO_FLU))
}

/// Attitude body FRD → world NED, to body FLU → world ENU (inverse of
/// [`attitude_enu_flu_to_ned_frd`]; both fixed rotations are their own inverses).
pub fn attitude_ned_frd_to_enu_flu(q: [f32; 4]) -> [f32; 4] {
    normalize(mul(mul(Q_ENU_TO_NED, q), Q_FRD_TO_FLU))
}

/// Hamilton product `a ⊗ b` of `[x, y, z, w]` quaternions.
pub fn mul(a: [f32; 4], b: [f32; 4]) -> [f32; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

/// Rotates `v` by the unit quaternion `q` (`q ⊗ v ⊗ q*`).
pub fn rotate(q: [f32; 4], v: [f32; 3]) -> [f32; 3] {
    let p = mul(mul(q, [v[0], v[1], v[2], 0.0]), [-q[0], -q[1], -q[2], q[3]]);
    [p[0], p[1], p[2]]
}

fn normalize(q: [f32; 4]) -> [f32; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    // Canonical sign (w ≥ 0) so that a round trip returns the same 4 numbers.
    let s = if q[3] < 0.0 { -1.0 / n } else { 1.0 / n };
    [q[0] * s, q[1] * s, q[2] * s, q[3] * s]
}

fn wrap_pi(a: f32) -> f32 {
    let two_pi = core::f32::consts::TAU;
    let mut r = a % two_pi;
    if r <= -core::f32::consts::PI {
        r += two_pi;
    } else if r > core::f32::consts::PI {
        r -= two_pi;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rotation matrix of a unit quaternion, written out independently of [`rotate`].
    fn matrix(q: [f32; 4]) -> [[f32; 3]; 3] {
        let [x, y, z, w] = q;
        [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
            ],
            [
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
            ],
            [
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ]
    }
    fn apply(m: [[f32; 3]; 3], v: [f32; 3]) -> [f32; 3] {
        [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
    }
    fn close(a: &[f32], b: &[f32], tol: f32) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
    }
    fn from_axis_angle(axis: [f32; 3], angle: f32) -> [f32; 4] {
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let s = (angle / 2.0).sin() / n;
        [axis[0] * s, axis[1] * s, axis[2] * s, (angle / 2.0).cos()]
    }

    #[test]
    fn vectors_round_trip_and_match_axes() {
        // East (ENU x) is NED y; up (ENU z) is NED −z.
        assert_eq!(enu_to_ned([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]);
        assert_eq!(enu_to_ned([0.0, 0.0, 2.0]), [0.0, 0.0, -2.0]);
        assert_eq!(enu_to_ned([0.0, 3.0, 0.0]), [3.0, 0.0, 0.0]);
        let v = [1.5, -2.25, 3.0];
        assert_eq!(ned_to_enu(enu_to_ned(v)), v);
        assert_eq!(frd_to_flu(flu_to_frd(v)), v);
        // Body left (FLU y) is FRD −y.
        assert_eq!(flu_to_frd([0.0, 1.0, 0.0]), [0.0, -1.0, 0.0]);
    }

    #[test]
    fn yaw_conventions() {
        use core::f32::consts::FRAC_PI_2;
        // Facing east: ENU yaw 0, NED heading +90°. Facing north: ENU 90°, NED 0.
        assert!((yaw_enu_to_ned(0.0) - FRAC_PI_2).abs() < 1e-6);
        assert!(yaw_enu_to_ned(FRAC_PI_2).abs() < 1e-6);
        for yaw in [-3.0f32, -1.0, 0.3, 2.9] {
            assert!((yaw_ned_to_enu(yaw_enu_to_ned(yaw)) - yaw).abs() < 1e-5);
        }
    }

    #[test]
    fn attitude_maps_body_vectors_consistently() {
        // For random attitudes: R_ned_frd · v_frd must equal enu_to_ned(R_enu_flu · frd_to_flu(v_frd)).
        let attitudes = [
            from_axis_angle([0.0, 0.0, 1.0], 0.0),
            from_axis_angle([0.0, 0.0, 1.0], 1.0),
            from_axis_angle([1.0, 0.3, -0.2], 0.7),
            from_axis_angle([-0.4, 1.0, 0.5], 2.5),
        ];
        let vectors = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.3, -0.5, 0.8]];
        for q in attitudes {
            let q_ned = attitude_enu_flu_to_ned_frd(q);
            for v_frd in vectors {
                let expect = enu_to_ned(apply(matrix(q), frd_to_flu(v_frd)));
                assert!(
                    close(&apply(matrix(q_ned), v_frd), &expect, 1e-5),
                    "{q:?} {v_frd:?}"
                );
                assert!(close(&rotate(q_ned, v_frd), &expect, 1e-5));
            }
            let back = attitude_ned_frd_to_enu_flu(q_ned);
            let canon = if q[3] < 0.0 { q.map(|c| -c) } else { q };
            assert!(close(&back, &canon, 1e-6), "{back:?} vs {canon:?}");
        }
    }

    #[test]
    fn level_east_facing_drone_has_ned_heading_90() {
        // Level, facing east in ENU → in NED the nose points east: yaw +90° about NED down.
        let q = attitude_enu_flu_to_ned_frd([0.0, 0.0, 0.0, 1.0]);
        let expect = from_axis_angle([0.0, 0.0, 1.0], core::f32::consts::FRAC_PI_2);
        assert!(close(&q, &expect, 1e-6), "{q:?}");
    }
}
