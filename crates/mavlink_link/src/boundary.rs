//! The one frame boundary of the companion: m7's world ENU / body FLU ↔ PX4's local NED /
//! body FRD, with MAVLink's `[w, x, y, z]` quaternions. Every message that carries a pose
//! or a velocity goes through [`to_px4`] or [`from_px4`] (built on [`msgs::frames`]).

use msgs::frames;

/// A kinematic state in m7's frames.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EnuState {
    /// Position, world ENU `[m]`.
    pub position: [f32; 3],
    /// Velocity, world ENU `[m/s]`.
    pub velocity: [f32; 3],
    /// Attitude body FLU → world ENU, `[x, y, z, w]`.
    pub orientation: [f32; 4],
    /// Angular velocity, body FLU `[rad/s]`.
    pub angular_velocity: [f32; 3],
}

/// The same state as PX4 and MAVLink state it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Px4State {
    /// Position, local NED `[m]`.
    pub position: [f32; 3],
    /// Velocity, local NED `[m/s]`.
    pub velocity: [f32; 3],
    /// Attitude body FRD → local NED, MAVLink order `[w, x, y, z]`.
    pub q: [f32; 4],
    /// Angular velocity, body FRD `[rad/s]`.
    pub angular_velocity: [f32; 3],
}

/// m7 (ENU/FLU) → PX4 (NED/FRD).
pub fn to_px4(s: &EnuState) -> Px4State {
    let q = frames::attitude_enu_flu_to_ned_frd(s.orientation);
    Px4State {
        position: frames::enu_to_ned(s.position),
        velocity: frames::enu_to_ned(s.velocity),
        q: [q[3], q[0], q[1], q[2]],
        angular_velocity: frames::flu_to_frd(s.angular_velocity),
    }
}

/// PX4 (NED/FRD) → m7 (ENU/FLU); the inverse of [`to_px4`].
pub fn from_px4(s: &Px4State) -> EnuState {
    let [w, x, y, z] = s.q;
    EnuState {
        position: frames::ned_to_enu(s.position),
        velocity: frames::ned_to_enu(s.velocity),
        orientation: frames::attitude_ned_frd_to_enu_flu([x, y, z, w]),
        angular_velocity: frames::frd_to_flu(s.angular_velocity),
    }
}

/// A 6×6 matrix `[row][column]`.
pub type Mat6 = [[f32; 6]; 6];

/// ENU → NED for world vectors as a matrix (a proper rotation: x ↔ y, z → −z).
pub const ENU_TO_NED: [[f32; 3]; 3] = [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]];
/// FLU → FRD for body vectors (y → −y, z → −z).
pub const FLU_TO_FRD: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];

/// The rotation matrix of a `[x, y, z, w]` unit quaternion.
pub fn rotation_matrix(q: [f32; 4]) -> [[f32; 3]; 3] {
    let [x, y, z, w] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// The block-diagonal 6×6 matrix `diag(a, b)`.
pub fn block_diag(a: [[f32; 3]; 3], b: [[f32; 3]; 3]) -> Mat6 {
    let mut m = [[0.0; 6]; 6];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = a[i][j];
            m[i + 3][j + 3] = b[i][j];
        }
    }
    m
}

#[allow(clippy::needless_range_loop)] // i, j index rows and columns of two matrices
/// `M P Mᵀ` of a covariance stored as MAVLink's row-major upper triangle (21 entries):
/// the covariance of `M x` when `x` has covariance `P`.
pub fn transform_covariance(upper: &[f32; 21], m: &Mat6) -> [f32; 21] {
    let mut p = [[0.0f32; 6]; 6];
    let mut k = 0;
    for i in 0..6 {
        for j in i..6 {
            p[i][j] = upper[k];
            p[j][i] = upper[k];
            k += 1;
        }
    }
    let mut out = [0.0; 21];
    let mut k = 0;
    for i in 0..6 {
        for j in i..6 {
            let mut acc = 0.0;
            for a in 0..6 {
                for b in 0..6 {
                    acc += m[i][a] * p[a][b] * m[j][b];
                }
            }
            out[k] = acc;
            k += 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covariances_follow_the_axes() {
        // σx² = 1 (east), σy² = 4 (north), σz² = 9, cov(x, z) = 0.5, σyaw² = 0.01 in ENU.
        let mut p = [0.0f32; 21];
        p[0] = 1.0; // (0, 0)
        p[2] = 0.5; // (0, 2)
        p[6] = 4.0; // (1, 1)
        p[11] = 9.0; // (2, 2)
        p[20] = 0.01; // (5, 5)
        let q = transform_covariance(&p, &block_diag(ENU_TO_NED, ENU_TO_NED));
        assert_eq!(q[0], 4.0, "north variance first in NED");
        assert_eq!(q[6], 1.0);
        assert_eq!(q[11], 9.0);
        assert_eq!(q[7], -0.5, "cov(east, down) = −cov(east, up)");
        assert_eq!(q[20], 0.01);
        assert_eq!(q.iter().filter(|x| **x != 0.0).count(), 5);
    }

    fn close(a: &[f32], b: &[f32]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
    }

    #[test]
    fn hand_computed_case() {
        // Flying north-east at 1 m/s east, 2 m/s north, climbing 0.5 m/s, 3 m up, nose
        // pointing north (ENU yaw +90°), rolling right... as PX4 would see it:
        let yaw = std::f32::consts::FRAC_PI_2;
        let s = EnuState {
            position: [1.0, 2.0, 3.0],
            velocity: [1.0, 2.0, 0.5],
            orientation: [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()],
            angular_velocity: [0.1, 0.2, 0.3],
        };
        let p = to_px4(&s);
        assert!(close(&p.position, &[2.0, 1.0, -3.0]));
        assert!(close(&p.velocity, &[2.0, 1.0, -0.5]));
        // Nose north in NED is heading 0: the identity attitude (up to sign).
        let q = if p.q[0] < 0.0 { p.q.map(|c| -c) } else { p.q };
        assert!(close(&q, &[1.0, 0.0, 0.0, 0.0]), "{q:?}");
        // FLU (roll 0.1, pitch 0.2 nose-up... left-handed signs flip for y and z).
        assert!(close(&p.angular_velocity, &[0.1, -0.2, -0.3]));
        // Nose east in ENU (yaw 0) is NED heading +90°: q = (cos 45°, 0, 0, sin 45°).
        let east = to_px4(&EnuState {
            orientation: [0.0, 0.0, 0.0, 1.0],
            ..s
        });
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let q = if east.q[0] < 0.0 {
            east.q.map(|c| -c)
        } else {
            east.q
        };
        assert!(close(&q, &[h, 0.0, 0.0, h]), "{q:?}");
    }

    #[test]
    fn round_trip() {
        let s = EnuState {
            position: [3.5, -1.25, 2.0],
            velocity: [0.3, -0.7, 0.1],
            orientation: {
                let q: [f32; 4] = [0.1, -0.2, 0.3, 0.9];
                let n = q.iter().map(|c| c * c).sum::<f32>().sqrt();
                q.map(|c| c / n)
            },
            angular_velocity: [0.5, -0.4, 0.3],
        };
        let back = from_px4(&to_px4(&s));
        assert!(close(&back.position, &s.position));
        assert!(close(&back.velocity, &s.velocity));
        assert!(close(&back.angular_velocity, &s.angular_velocity));
        let sign = if back.orientation[3] * s.orientation[3] < 0.0 {
            -1.0
        } else {
            1.0
        };
        assert!(close(&back.orientation.map(|c| c * sign), &s.orientation));
    }
}
