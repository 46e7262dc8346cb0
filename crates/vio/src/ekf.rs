//! The back end: an error-state (tangent-space) extended Kalman filter over the body's
//! position, velocity, attitude and the IMU's biases (the paper's equations 12–15, after Solà,
//! "Quaternion kinematics for the error-state Kalman filter", 2017).
//!
//! Nominal state: position `p` and velocity `v` (world ENU `[m]`, `[m/s]`), attitude `q` (body
//! FLU → world ENU), accelerometer bias `ba` (body `[m/s²]`), gyroscope bias `bg` (body
//! `[rad/s]`), and a clone of the body pose at the current keyframe (`kp`, `kq`: stochastic
//! cloning, as the MSCKF does with its window, here one pose). Error state (21):
//! `δp, δv, δθ, δba, δbg, δkp, δkθ`, with the attitude errors rotation vectors in the body
//! frame: `q_true = q ⊗ Exp(δθ)`.
//!
//! The features are anchored in the keyframe, so an image update relates the current pose to
//! the clone: it measures motion since the keyframe, never the absolute pose again and again
//! (which would make the filter overconfident and lock the rangefinder out); the keyframe's
//! own uncertainty stays in the clone, corrected with the current pose through their
//! correlation (the rangefinder's height fixes the keyframe's height, hence the scale).
//!
//! Updates take a residual, its Jacobian with respect to the error state and the measurement
//! covariance ([`Eskf::update`]). The image update (in `pipeline`) is the weighted
//! least-squares pose problem over all features solved as a sequential EKF: one 2 × 2 update
//! per feature, each linearised where the previous ones left the state, so its cost grows
//! linearly with the features and never needs an `m × m` inverse.

use nalgebra::{
    DMatrix, DVector, Matrix3, SMatrix, SVector, UnitQuaternion, Vector3, convert as nconvert,
};

/// Error-state dimension.
pub const N: usize = 21;
/// Error-state vector.
pub type ErrVec = SVector<f64, N>;
/// Error-state covariance.
pub type ErrMat = SMatrix<f64, N, N>;

/// Offsets of the blocks in the error state.
pub mod idx {
    /// Position `[m]`.
    pub const P: usize = 0;
    /// Velocity `[m/s]`.
    pub const V: usize = 3;
    /// Attitude (body rotation vector) `[rad]`.
    pub const TH: usize = 6;
    /// Accelerometer bias `[m/s²]`.
    pub const BA: usize = 9;
    /// Gyroscope bias `[rad/s]`.
    pub const BG: usize = 12;
    /// Keyframe clone: position `[m]`.
    pub const KP: usize = 15;
    /// Keyframe clone: attitude (body rotation vector) `[rad]`.
    pub const KT: usize = 18;
}

/// World gravity, ENU `[m/s²]`.
pub fn gravity() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -msgs::GRAVITY)
}

/// The skew-symmetric matrix of `v`: `skew(v) w = v × w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// IMU noise model (continuous-time densities), as in `vehicle.toml [imu]`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuNoise {
    /// Accelerometer white-noise density `[m/s²/√Hz]`.
    pub accel_noise_density: f64,
    /// Gyroscope white-noise density `[rad/s/√Hz]`.
    pub gyro_noise_density: f64,
    /// Accelerometer bias random walk `[m/s³/√Hz]`.
    pub accel_random_walk: f64,
    /// Gyroscope bias random walk `[rad/s²/√Hz]`.
    pub gyro_random_walk: f64,
}

impl Default for ImuNoise {
    fn default() -> Self {
        // vehicle.toml's ICM-20602 figures, inflated 3× for unmodelled vibration and scale
        // errors (the filter must not trust the IMU more than it deserves).
        ImuNoise {
            accel_noise_density: 0.003,
            gyro_noise_density: 0.0002,
            accel_random_walk: 0.003,
            gyro_random_walk: 0.0001,
        }
    }
}

/// The filter.
#[derive(Debug, Clone, PartialEq)]
pub struct Eskf {
    /// Position, world ENU `[m]`.
    pub p: Vector3<f64>,
    /// Velocity, world ENU `[m/s]`.
    pub v: Vector3<f64>,
    /// Attitude, body FLU → world ENU.
    pub q: UnitQuaternion<f64>,
    /// Accelerometer bias, body `[m/s²]`.
    pub ba: Vector3<f64>,
    /// Gyroscope bias, body `[rad/s]`.
    pub bg: Vector3<f64>,
    /// The keyframe's body position, world ENU `[m]`.
    pub kp: Vector3<f64>,
    /// The keyframe's attitude, body FLU → world ENU.
    pub kq: UnitQuaternion<f64>,
    /// Error-state covariance.
    pub cov: ErrMat,
    /// The IMU's noise.
    pub noise: ImuNoise,
}

/// What an update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateStats {
    /// Normalised innovation squared before the update `[-]`.
    pub nis: f64,
    /// The update was applied.
    pub applied: bool,
}

impl Eskf {
    /// A filter at a pose with its standard deviations: position `[m]`, velocity `[m/s]`,
    /// attitude (roll/pitch, yaw) `[rad]`, accelerometer and gyroscope biases.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        p: Vector3<f64>,
        v: Vector3<f64>,
        q: UnitQuaternion<f64>,
        bg: Vector3<f64>,
        sigma: [f64; 6],
        noise: ImuNoise,
    ) -> Eskf {
        let [sp, sv, stilt, syaw, sba, sbg] = sigma;
        let mut cov = ErrMat::zeros();
        for i in 0..3 {
            cov[(idx::P + i, idx::P + i)] = sp * sp;
            cov[(idx::V + i, idx::V + i)] = sv * sv;
            cov[(idx::BA + i, idx::BA + i)] = sba * sba;
            cov[(idx::BG + i, idx::BG + i)] = sbg * sbg;
        }
        // Attitude: tilt and yaw are set in the world frame and carried to the body's.
        let rw = Matrix3::from_diagonal(&Vector3::new(stilt * stilt, stilt * stilt, syaw * syaw));
        let r = q.to_rotation_matrix().into_inner();
        let rb = r.transpose() * rw * r;
        cov.fixed_view_mut::<3, 3>(idx::TH, idx::TH).copy_from(&rb);
        let mut f = Eskf {
            p,
            v,
            q,
            ba: Vector3::zeros(),
            bg,
            kp: p,
            kq: q,
            cov,
            noise,
        };
        f.clone_pose();
        f
    }

    /// Makes the current pose the keyframe: the clone takes its value, its covariance and
    /// its correlations.
    pub fn clone_pose(&mut self) {
        self.kp = self.p;
        self.kq = self.q;
        for (dst, src) in [(idx::KP, idx::P), (idx::KT, idx::TH)] {
            for i in 0..3 {
                for j in 0..N {
                    self.cov[(dst + i, j)] = self.cov[(src + i, j)];
                }
            }
            for i in 0..N {
                for j in 0..3 {
                    self.cov[(i, dst + j)] = self.cov[(i, src + j)];
                }
            }
        }
        // The clone's own block and its cross block with the other clone part.
        for (a, sa) in [(idx::KP, idx::P), (idx::KT, idx::TH)] {
            for (b, sb) in [(idx::KP, idx::P), (idx::KT, idx::TH)] {
                for i in 0..3 {
                    for j in 0..3 {
                        self.cov[(a + i, b + j)] = self.cov[(sa + i, sb + j)];
                    }
                }
            }
        }
    }

    /// Propagates over `dt` `[s]` with one IMU sample: specific force `accel` (body FLU
    /// `[m/s²]`) and angular rate `gyro` (body FLU `[rad/s]`), held over the interval.
    pub fn propagate(&mut self, accel: &Vector3<f64>, gyro: &Vector3<f64>, dt: f64) {
        if !(dt > 0.0 && dt.is_finite()) {
            return;
        }
        let r = self.q.to_rotation_matrix().into_inner();
        let a_b = accel - self.ba;
        let w = gyro - self.bg;
        let a_w = r * a_b + gravity();
        self.p += self.v * dt + 0.5 * a_w * dt * dt;
        self.v += a_w * dt;
        let dq = UnitQuaternion::from_scaled_axis(w * dt);
        self.q = UnitQuaternion::new_normalize((self.q * dq).into_inner());
        // Φ = I + F dt, with the attitude block the exact Exp(−ω dt).
        let mut f = ErrMat::identity();
        f.fixed_view_mut::<3, 3>(idx::P, idx::V)
            .copy_from(&(Matrix3::identity() * dt));
        f.fixed_view_mut::<3, 3>(idx::V, idx::TH)
            .copy_from(&(-r * skew(&a_b) * dt));
        f.fixed_view_mut::<3, 3>(idx::V, idx::BA)
            .copy_from(&(-r * dt));
        f.fixed_view_mut::<3, 3>(idx::TH, idx::TH)
            .copy_from(&dq.to_rotation_matrix().into_inner().transpose());
        f.fixed_view_mut::<3, 3>(idx::TH, idx::BG)
            .copy_from(&(-Matrix3::identity() * dt));
        let n = &self.noise;
        let mut qd = ErrMat::zeros();
        for i in 0..3 {
            qd[(idx::V + i, idx::V + i)] = n.accel_noise_density.powi(2) * dt;
            qd[(idx::TH + i, idx::TH + i)] = n.gyro_noise_density.powi(2) * dt;
            qd[(idx::BA + i, idx::BA + i)] = n.accel_random_walk.powi(2) * dt;
            qd[(idx::BG + i, idx::BG + i)] = n.gyro_random_walk.powi(2) * dt;
        }
        self.cov = f * self.cov * f.transpose() + qd;
        self.symmetrise();
    }

    fn symmetrise(&mut self) {
        self.cov = 0.5 * (self.cov + self.cov.transpose());
    }

    /// Applies an error-state correction to the nominal state.
    pub fn inject(&mut self, dx: &ErrVec) {
        self.p += dx.fixed_rows::<3>(idx::P);
        self.v += dx.fixed_rows::<3>(idx::V);
        let th: Vector3<f64> = dx.fixed_rows::<3>(idx::TH).into();
        self.q = UnitQuaternion::new_normalize(
            (self.q * UnitQuaternion::from_scaled_axis(th)).into_inner(),
        );
        self.ba += dx.fixed_rows::<3>(idx::BA);
        self.bg += dx.fixed_rows::<3>(idx::BG);
        self.kp += dx.fixed_rows::<3>(idx::KP);
        let kt: Vector3<f64> = dx.fixed_rows::<3>(idx::KT).into();
        self.kq = UnitQuaternion::new_normalize(
            (self.kq * UnitQuaternion::from_scaled_axis(kt)).into_inner(),
        );
    }

    /// The error between `self` and `reference` (`self ⊖ reference`).
    pub fn difference(&self, reference: &Eskf) -> ErrVec {
        let mut d = ErrVec::zeros();
        d.fixed_rows_mut::<3>(idx::P)
            .copy_from(&(self.p - reference.p));
        d.fixed_rows_mut::<3>(idx::V)
            .copy_from(&(self.v - reference.v));
        d.fixed_rows_mut::<3>(idx::TH)
            .copy_from(&(reference.q.inverse() * self.q).scaled_axis());
        d.fixed_rows_mut::<3>(idx::BA)
            .copy_from(&(self.ba - reference.ba));
        d.fixed_rows_mut::<3>(idx::BG)
            .copy_from(&(self.bg - reference.bg));
        d.fixed_rows_mut::<3>(idx::KP)
            .copy_from(&(self.kp - reference.kp));
        d.fixed_rows_mut::<3>(idx::KT)
            .copy_from(&(reference.kq.inverse() * self.kq).scaled_axis());
        d
    }

    /// A standard EKF update with residual `r = z − h(x)` (m), Jacobian `h` (m × 15) and
    /// measurement covariance `rcov` (m × m), gated at a normalised innovation squared of
    /// `gate` (∞: never gated). Joseph form.
    pub fn update(
        &mut self,
        r: &DVector<f64>,
        h: &DMatrix<f64>,
        rcov: &DMatrix<f64>,
        gate: f64,
    ) -> UpdateStats {
        let pd: DMatrix<f64> = nconvert(self.cov);
        let s = h * &pd * h.transpose() + rcov;
        let Some(si) = s.clone().try_inverse() else {
            return UpdateStats {
                nis: f64::INFINITY,
                applied: false,
            };
        };
        let nis = (r.transpose() * &si * r)[0];
        if !(nis.is_finite() && nis <= gate) {
            return UpdateStats {
                nis,
                applied: false,
            };
        }
        let k = &pd * h.transpose() * si;
        let dx = &k * r;
        let ikh = DMatrix::<f64>::identity(N, N) - &k * h;
        let pn = &ikh * &pd * ikh.transpose() + &k * rcov * k.transpose();
        self.cov = ErrMat::from_iterator(pn.iter().copied());
        self.symmetrise();
        self.inject(&ErrVec::from_iterator(dx.iter().copied()));
        UpdateStats { nis, applied: true }
    }

    /// The world-frame covariance of position (3 × 3) `[m²]`.
    pub fn position_cov(&self) -> Matrix3<f64> {
        self.cov.fixed_view::<3, 3>(idx::P, idx::P).into()
    }

    /// The attitude covariance carried to the world frame (rotation vector) `[rad²]`.
    pub fn attitude_cov_world(&self) -> Matrix3<f64> {
        let r = self.q.to_rotation_matrix().into_inner();
        r * self.cov.fixed_view::<3, 3>(idx::TH, idx::TH) * r.transpose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn filter() -> Eskf {
        Eskf::new(
            Vector3::new(1.0, 2.0, 3.0),
            Vector3::new(0.5, -0.2, 0.1),
            UnitQuaternion::from_euler_angles(0.1, -0.05, 0.7),
            Vector3::zeros(),
            [0.1, 0.1, 0.02, 0.05, 0.1, 0.01],
            ImuNoise::default(),
        )
    }

    #[test]
    fn propagation_matches_the_closed_form_of_constant_acceleration_and_rotation() {
        let mut f = filter();
        let q0 = f.q;
        let (p0, v0) = (f.p, f.v);
        // A body acceleration fixed in the world: a_w = (0.3, −0.1, 0.2); the body turns at
        // a constant rate, so the specific force it measures turns with it.
        let a_w = Vector3::new(0.3, -0.1, 0.2);
        let w = Vector3::new(0.02, -0.01, 0.3);
        let dt = 0.005;
        let n = 400;
        for k in 0..n {
            // The specific force at the middle of the step (the closed form's attitude).
            let tm = (k as f64 + 0.5) * dt;
            let q = q0 * UnitQuaternion::from_scaled_axis(w * tm);
            let f_b = q.inverse() * (a_w - gravity());
            f.propagate(&f_b, &w, dt);
        }
        let t = n as f64 * dt;
        let p = p0 + v0 * t + 0.5 * a_w * t * t;
        let v = v0 + a_w * t;
        let q = q0 * UnitQuaternion::from_scaled_axis(w * t);
        assert!((f.p - p).norm() < 2e-3, "p {} vs {}", f.p, p);
        assert!((f.v - v).norm() < 2e-3, "v {} vs {}", f.v, v);
        assert!(f.q.angle_to(&q) < 1e-9);
    }

    #[test]
    fn the_transition_matrix_matches_finite_differences() {
        // Propagate a perturbed nominal state and the unperturbed one; the difference of the
        // results must be Φ times the perturbation (first order).
        let base = filter();
        let accel = Vector3::new(0.4, -0.3, 9.9);
        let gyro = Vector3::new(0.1, 0.2, -0.3);
        let dt = 0.01;
        let mut nominal = base.clone();
        nominal.propagate(&accel, &gyro, dt);
        for i in 0..N {
            let mut dx = ErrVec::zeros();
            dx[i] = 1e-6;
            let mut pert = base.clone();
            pert.inject(&dx);
            pert.propagate(&accel, &gyro, dt);
            let got = pert.difference(&nominal) / 1e-6;
            // Column i of Φ from the linearisation.
            let mut f = base.clone();
            f.cov = ErrMat::zeros();
            f.cov[(i, i)] = 1.0;
            f.noise = ImuNoise {
                accel_noise_density: 0.0,
                gyro_noise_density: 0.0,
                accel_random_walk: 0.0,
                gyro_random_walk: 0.0,
            };
            f.propagate(&accel, &gyro, dt);
            // cov = Φ e_i e_iᵀ Φᵀ: its column i scaled by Φ_ii gives Φ's column; use the
            // diagonal-free route: Φ e_i = cov[:, j] / Φ[j, i] for a j with Φ[j,i] ≠ 0.
            let col = f.cov.column(i) / f.cov[(i, i)].sqrt();
            for j in 0..N {
                assert!(
                    (got[j] - col[j]).abs() < 1e-3 * (1.0 + col[j].abs()),
                    "Φ[{j},{i}] {} vs finite difference {}",
                    col[j],
                    got[j]
                );
            }
        }
    }

    #[test]
    fn a_position_update_pulls_toward_the_measurement_by_the_kalman_gain() {
        let mut f = filter();
        let z = f.p + Vector3::new(0.1, 0.0, 0.0);
        let mut h = DMatrix::zeros(3, N);
        for i in 0..3 {
            h[(i, idx::P + i)] = 1.0;
        }
        let r = DVector::from_iterator(3, (z - f.p).iter().copied());
        let rc = DMatrix::from_diagonal_element(3, 3, 0.1 * 0.1);
        let before = f.p.x;
        let s = f.update(&r, &h, &rc, f64::INFINITY);
        assert!(s.applied);
        // Equal prior and measurement variance: halfway.
        assert!((f.p.x - before - 0.05).abs() < 1e-9, "{}", f.p.x - before);
        assert!((f.cov[(0, 0)] - 0.005).abs() < 1e-9);
        // A gate of 1: a 10-sigma innovation is refused.
        let mut g = filter();
        let r = DVector::from_vec(vec![1.0, 0.0, 0.0]);
        assert!(!g.update(&r, &h, &rc, 1.0).applied);
    }
}
