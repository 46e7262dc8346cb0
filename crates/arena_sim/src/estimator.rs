//! An EKF2-like state estimator for the simulated autopilot: an error-state Kalman filter
//! (Solà, "Quaternion kinematics for the error-state Kalman filter", 2017; PX4's EKF2 has
//! the same structure with a 24-state vector).
//!
//! Pure: IMU samples, external-vision (EV) samples and rangefinder readings in, an
//! [`Estimate`] out; the caller gives every time. Frames are m7's: world ENU, body FLU.
//!
//! - Nominal state: position and velocity (world ENU), attitude (body FLU → world ENU),
//!   gyroscope bias and accelerometer bias (body FLU). Error state: 15 values, the attitude
//!   error a rotation vector in the body frame (`q = q̂ ⊗ exp(δθ)`).
//! - Prediction from every IMU sample (specific force and angular rate minus the biases).
//! - EV (position, yaw, velocity when given): scalar updates with the sample's covariance,
//!   floored by [`EkfParams::ev_pos_noise`] etc., gated at [`EkfParams::ev_gate`] sigmas.
//!   Delay as EKF2 handles it: a sample is fused at its own time `stamp − ev_delay` on a
//!   buffer of past states and IMU samples, and the filter is re-propagated to now.
//!   The first sample, a change of its reset counter, or a sustained innovation failure
//!   resets position and yaw to it (the reset counter counts those).
//! - Rangefinder along body −z: height above the floor (z = 0), tilt-compensated, gated at
//!   [`EkfParams::rng_gate`] (readings off robots' tops and poles are short and rejected).
//! - Without horizontal aiding on the ground: a fake position fusion (EKF2's, noise 0.5 m)
//!   keeps the horizontal states bounded; in the air they run free on the IMU.
//! - Validity: attitude after the first IMU sample; horizontal position while EV was fused
//!   within [`EkfParams::noaid_timeout`]; height while EV or the rangefinder was fused
//!   within that time.
//!
//! NaN or infinite inputs are counted ([`EstimatorStats`]) and skipped, never fused.

use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};
use std::collections::VecDeque;

/// Standard gravity `[m/s^2]` (the simulator's constant).
const G: f64 = msgs::GRAVITY;

/// Which estimate the autopilot acts on (`vehicle.toml [autopilot] estimator`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimatorKind {
    /// The simulator's true state (PX4's EKF2 replaced by truth; the rate loop still on the
    /// simulated gyroscope).
    #[default]
    Truth,
    /// [`Ekf2`]: IMU, external vision (MAVLink ODOMETRY) and the rangefinder.
    Ekf2,
}

impl EstimatorKind {
    /// The name in `vehicle.toml` (`"truth"`, `"ekf2"`).
    pub fn name(self) -> &'static str {
        match self {
            EstimatorKind::Truth => "truth",
            EstimatorKind::Ekf2 => "ekf2",
        }
    }
}

/// The estimator's parameters (`vehicle.toml [autopilot.ekf2]`); PX4's names in brackets.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EkfParams {
    /// Accelerometer noise for the prediction (EKF2_ACC_NOISE) `[m/s^2]`, 0.001 ..= 5,
    /// default 0.1.
    pub accel_noise: f64,
    /// Gyroscope noise for the prediction (EKF2_GYR_NOISE) `[rad/s]`, 0.0001 ..= 1,
    /// default 0.015.
    pub gyro_noise: f64,
    /// Accelerometer bias process noise (EKF2_ACC_B_NOISE) `[m/s^3]`, 0 ..= 1,
    /// default 0.003.
    pub accel_bias_noise: f64,
    /// Gyroscope bias process noise (EKF2_GYR_B_NOISE) `[rad/s^2]`, 0 ..= 1, default 0.001.
    pub gyro_bias_noise: f64,
    /// Initial standard deviation of the accelerometer bias (EKF2_ABIAS_INIT) `[m/s^2]`,
    /// 0 ..= 5, default 0.3.
    pub accel_bias_init: f64,
    /// Initial standard deviation of the gyroscope bias (EKF2_GBIAS_INIT) `[rad/s]`,
    /// 0 ..= 1, default 0.05.
    pub gyro_bias_init: f64,
    /// Delay of EV samples behind their stamp (EKF2_EV_DELAY) `[s]`, 0 ..= 0.3, default 0.
    pub ev_delay: f64,
    /// Lower bound of the EV position noise (EKF2_EVP_NOISE) `[m]`, 0.001 ..= 10,
    /// default 0.02.
    pub ev_pos_noise: f64,
    /// Lower bound of the EV yaw noise (EKF2_EVA_NOISE) `[rad]`, 0.001 ..= 1, default 0.05.
    pub ev_att_noise: f64,
    /// Lower bound of the EV velocity noise (EKF2_EVV_NOISE) `[m/s]`, 0.001 ..= 10,
    /// default 0.1.
    pub ev_vel_noise: f64,
    /// EV innovation gate (EKF2_EV_GATE) `[sigma]`, 1 ..= 100, default 5.
    pub ev_gate: f64,
    /// Reset position and yaw to EV after its innovations failed this long
    /// (EKF2's reset on a sustained innovation failure) `[s]`, 0.1 ..= 60, default 1.
    pub ev_reset_timeout: f64,
    /// Rangefinder noise (EKF2_RNG_NOISE) `[m]`, 0.001 ..= 1, default 0.03.
    pub rng_noise: f64,
    /// Rangefinder innovation gate (EKF2_RNG_GATE) `[sigma]`, 1 ..= 100, default 3 (PX4: 5;
    /// 3 rejects a robot's top 0.1 m above the floor).
    pub rng_gate: f64,
    /// Rangefinder position below the body origin along body z (EKF2_RNG_POS_Z, FRD: +down)
    /// `[m]`, −1 ..= 1, default 0.15 (the bottom of the simulated frame).
    pub rng_pos_z: f64,
    /// Largest tilt at which the rangefinder is fused `[deg]`, 0 ..= 80, default 45.
    pub rng_max_tilt_deg: f64,
    /// Horizontal position invalid this long after the last EV fusion (EKF2_NOAID_TOUT)
    /// `[s]`, 0.1 ..= 60, default 5.
    pub noaid_timeout: f64,
    /// Longest IMU history kept for delayed fusion `[s]`, 0.05 ..= 2, default 0.3; an EV
    /// sample older than this is rejected.
    pub buffer_seconds: f64,
}

impl EkfParams {
    /// The shipped `vehicle.toml` values.
    pub fn default_m7() -> Self {
        EkfParams {
            accel_noise: 0.1,
            gyro_noise: 0.015,
            accel_bias_noise: 0.003,
            gyro_bias_noise: 0.001,
            accel_bias_init: 0.3,
            gyro_bias_init: 0.05,
            ev_delay: 0.0,
            ev_pos_noise: 0.02,
            ev_att_noise: 0.05,
            ev_vel_noise: 0.1,
            ev_gate: 5.0,
            ev_reset_timeout: 1.0,
            rng_noise: 0.03,
            rng_gate: 3.0,
            rng_pos_z: 0.15,
            rng_max_tilt_deg: 45.0,
            noaid_timeout: 5.0,
            buffer_seconds: 0.3,
        }
    }

    /// `(key under autopilot.ekf2, value, min, max, unit)` of every field, for the range check.
    pub fn ranges(&self) -> Vec<(&'static str, f64, f64, f64, &'static str)> {
        vec![
            ("accel_noise", self.accel_noise, 0.001, 5.0, "m/s^2"),
            ("gyro_noise", self.gyro_noise, 0.0001, 1.0, "rad/s"),
            ("accel_bias_noise", self.accel_bias_noise, 0.0, 1.0, "m/s^3"),
            ("gyro_bias_noise", self.gyro_bias_noise, 0.0, 1.0, "rad/s^2"),
            ("accel_bias_init", self.accel_bias_init, 0.0, 5.0, "m/s^2"),
            ("gyro_bias_init", self.gyro_bias_init, 0.0, 1.0, "rad/s"),
            ("ev_delay", self.ev_delay, 0.0, 0.3, "s"),
            ("ev_pos_noise", self.ev_pos_noise, 0.001, 10.0, "m"),
            ("ev_att_noise", self.ev_att_noise, 0.001, 1.0, "rad"),
            ("ev_vel_noise", self.ev_vel_noise, 0.001, 10.0, "m/s"),
            ("ev_gate", self.ev_gate, 1.0, 100.0, "sigma"),
            ("ev_reset_timeout", self.ev_reset_timeout, 0.1, 60.0, "s"),
            ("rng_noise", self.rng_noise, 0.001, 1.0, "m"),
            ("rng_gate", self.rng_gate, 1.0, 100.0, "sigma"),
            ("rng_pos_z", self.rng_pos_z, -1.0, 1.0, "m"),
            ("rng_max_tilt_deg", self.rng_max_tilt_deg, 0.0, 80.0, "deg"),
            ("noaid_timeout", self.noaid_timeout, 0.1, 60.0, "s"),
            ("buffer_seconds", self.buffer_seconds, 0.05, 2.0, "s"),
        ]
    }
}

/// One IMU sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuSample {
    /// Sample time on the autopilot's clock `[ns]`.
    pub t_ns: u64,
    /// Specific force, body FLU `[m/s^2]` (at rest ≈ (0, 0, +9.81)).
    pub accel: [f64; 3],
    /// Angular rate, body FLU `[rad/s]`.
    pub gyro: [f64; 3],
}

/// One external-vision sample in m7's frames (made from ODOMETRY by
/// [`crate::autopilot::ev_from_odometry`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvSample {
    /// Time the pose was valid on the autopilot's clock, before [`EkfParams::ev_delay`] is
    /// subtracted `[ns]`.
    pub t_ns: u64,
    /// Position, world ENU `[m]`.
    pub position: [f64; 3],
    /// Variance of each position axis, world ENU `[m^2]`; NaN: unknown (the floor is used).
    pub position_var: [f64; 3],
    /// Yaw of the body x axis, ENU (0 = east, counter-clockwise) `[rad]`; NaN: not given.
    pub yaw: f64,
    /// Yaw variance `[rad^2]`; NaN: unknown.
    pub yaw_var: f64,
    /// Velocity, world ENU `[m/s]`; NaN: not given.
    pub velocity: [f64; 3],
    /// Variance of each velocity axis `[m^2/s^2]`; NaN: unknown.
    pub velocity_var: [f64; 3],
    /// The source's reset counter; a change resets position and yaw to this sample.
    pub reset_counter: u8,
}

/// The estimator's output (PX4's `vehicle_local_position` and `vehicle_attitude` in one).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Estimate {
    /// Position, world ENU `[m]`.
    pub position: [f64; 3],
    /// Velocity, world ENU `[m/s]`.
    pub velocity: [f64; 3],
    /// Attitude, body FLU → world ENU, `[x, y, z, w]`.
    pub orientation: [f64; 4],
    /// Angular rate, body FLU, gyroscope minus its estimated bias `[rad/s]`.
    pub rates: [f64; 3],
    /// Gyroscope bias, body FLU `[rad/s]`.
    pub gyro_bias: [f64; 3],
    /// Accelerometer bias, body FLU `[m/s^2]`.
    pub accel_bias: [f64; 3],
    /// Standard deviation of the horizontal position (the larger axis) `[m]`.
    pub position_sigma_xy: f64,
    /// The attitude is valid (initialised from gravity).
    pub attitude_valid: bool,
    /// The horizontal position and velocity are valid (EV fused within `noaid_timeout`).
    pub position_valid: bool,
    /// The height is valid (EV or rangefinder fused within `noaid_timeout`).
    pub height_valid: bool,
    /// Position / yaw resets so far (EKF2's `xy_reset_counter`).
    pub reset_counter: u8,
}

/// What the estimator fused and refused so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EstimatorStats {
    /// EV samples fused.
    pub ev_fused: u64,
    /// EV samples rejected by the innovation gate, too old for the buffer, or before the
    /// attitude was initialised.
    pub ev_rejected: u64,
    /// EV samples with NaN or infinite fields where a number was needed (skipped).
    pub ev_invalid: u64,
    /// Rangefinder readings fused.
    pub range_fused: u64,
    /// Rangefinder readings rejected by the gate or the tilt limit.
    pub range_rejected: u64,
    /// IMU samples with NaN or infinite fields (skipped).
    pub imu_invalid: u64,
    /// Position / yaw resets to EV.
    pub resets: u64,
}

type Cov = SMatrix<f64, 15, 15>;
type Row = SVector<f64, 15>;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Nominal {
    p: Vector3<f64>,
    v: Vector3<f64>,
    q: UnitQuaternion<f64>,
    bg: Vector3<f64>,
    ba: Vector3<f64>,
}

/// A buffered step: the IMU sample that led to `t_ns`, the range reading fused there, and
/// the state after both.
#[derive(Debug, Clone)]
struct Entry {
    t_ns: u64,
    imu: ImuSample,
    dt: f64,
    range: Option<f64>,
    x: Nominal,
    cov: Cov,
}

/// The error-state Kalman filter.
#[derive(Debug, Clone)]
pub struct Ekf2 {
    p: EkfParams,
    x: Nominal,
    cov: Cov,
    t_ns: u64,
    last_imu: Option<ImuSample>,
    initialised: bool,
    in_air: bool,
    buffer: VecDeque<Entry>,
    /// Time of the last EV fusion (sample time) `[ns]`.
    last_ev_ns: Option<u64>,
    /// Time of the last height fusion `[ns]`.
    last_height_ns: Option<u64>,
    /// First EV rejection since the last fusion `[ns]`.
    ev_failing_since: Option<u64>,
    ev_reset_counter: Option<u8>,
    fake_pos: [f64; 2],
    reset_counter: u8,
    stats: EstimatorStats,
}

fn skew(v: &Vector3<f64>) -> SMatrix<f64, 3, 3> {
    SMatrix::<f64, 3, 3>::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

fn finite3(a: &[f64; 3]) -> bool {
    a.iter().all(|x| x.is_finite())
}

fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    q.euler_angles().2
}

impl Ekf2 {
    /// A filter waiting for its first IMU sample.
    pub fn new(params: EkfParams) -> Ekf2 {
        Ekf2 {
            p: params,
            x: Nominal {
                p: Vector3::zeros(),
                v: Vector3::zeros(),
                q: UnitQuaternion::identity(),
                bg: Vector3::zeros(),
                ba: Vector3::zeros(),
            },
            cov: Cov::identity(),
            t_ns: 0,
            last_imu: None,
            initialised: false,
            in_air: false,
            buffer: VecDeque::new(),
            last_ev_ns: None,
            last_height_ns: None,
            ev_failing_since: None,
            ev_reset_counter: None,
            fake_pos: [0.0; 2],
            reset_counter: 0,
            stats: EstimatorStats::default(),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &EkfParams {
        &self.p
    }

    /// What was fused and refused so far.
    pub fn stats(&self) -> EstimatorStats {
        self.stats
    }

    /// Tells the filter whether the vehicle is in the air (the land detector): on the ground
    /// without aiding it fuses a fake position.
    pub fn set_in_air(&mut self, in_air: bool) {
        self.in_air = in_air;
    }

    /// Time of the newest IMU sample `[ns]`.
    pub fn time_ns(&self) -> u64 {
        self.t_ns
    }

    /// Sets the initial state: position and velocity world ENU, attitude `[x, y, z, w]`
    /// (for tests and for starting from a known pose). Marks the attitude initialised.
    pub fn set_state(&mut self, position: [f64; 3], velocity: [f64; 3], orientation: [f64; 4]) {
        self.x.p = Vector3::from(position);
        self.x.v = Vector3::from(velocity);
        self.x.q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            orientation[3],
            orientation[0],
            orientation[1],
            orientation[2],
        ));
        self.initialised = true;
        self.init_cov();
        self.fake_pos = [position[0], position[1]];
    }

    fn init_cov(&mut self) {
        let p = &self.p;
        let mut d = [0.0; 15];
        d[..3].copy_from_slice(&[100.0, 100.0, 1.0]);
        d[3..6].copy_from_slice(&[0.25; 3]);
        d[6..9].copy_from_slice(&[0.01, 0.01, 1.0]);
        d[9..12].copy_from_slice(&[p.gyro_bias_init.powi(2).max(1e-12); 3]);
        d[12..15].copy_from_slice(&[p.accel_bias_init.powi(2).max(1e-12); 3]);
        self.cov = Cov::from_diagonal(&SVector::from(d));
    }

    /// Propagates the filter with one IMU sample (the first one initialises the attitude from
    /// gravity, yaw 0). A sample with NaN, infinite or non-increasing time is counted and
    /// skipped.
    pub fn predict(&mut self, imu: &ImuSample) {
        if !finite3(&imu.accel) || !finite3(&imu.gyro) {
            self.stats.imu_invalid += 1;
            return;
        }
        let Some(prev) = self.last_imu else {
            if !self.initialised {
                self.align(imu);
            }
            self.last_imu = Some(*imu);
            self.t_ns = imu.t_ns;
            self.push_entry(*imu, 0.0);
            return;
        };
        if imu.t_ns <= prev.t_ns {
            self.stats.imu_invalid += 1;
            return;
        }
        let dt = ((imu.t_ns - prev.t_ns) as f64 * 1e-9).min(0.1);
        self.last_imu = Some(*imu);
        self.t_ns = imu.t_ns;
        self.propagate(imu, dt);
        self.no_aid_fusion(imu.t_ns);
        self.push_entry(*imu, dt);
    }

    fn align(&mut self, imu: &ImuSample) {
        let f = Vector3::from(imu.accel);
        if f.norm() > 0.5 * G {
            // The smallest rotation taking the measured "up" (body) onto world z: yaw ≈ 0.
            self.x.q = UnitQuaternion::rotation_between(&f.normalize(), &Vector3::z())
                .unwrap_or_else(UnitQuaternion::identity);
        }
        self.initialised = true;
        self.init_cov();
    }

    fn push_entry(&mut self, imu: ImuSample, dt: f64) {
        self.buffer.push_back(Entry {
            t_ns: imu.t_ns,
            imu,
            dt,
            range: None,
            x: self.x,
            cov: self.cov,
        });
        let keep = (self.p.ev_delay + self.p.buffer_seconds) * 1e9;
        while let Some(front) = self.buffer.front() {
            if ((self.t_ns - front.t_ns) as f64) > keep && self.buffer.len() > 1 {
                self.buffer.pop_front();
            } else {
                break;
            }
        }
    }

    fn propagate(&mut self, imu: &ImuSample, dt: f64) {
        let p = &self.p;
        let r = self.x.q.to_rotation_matrix().into_inner();
        let a = Vector3::from(imu.accel) - self.x.ba;
        let w = Vector3::from(imu.gyro) - self.x.bg;
        let acc = r * a + Vector3::new(0.0, 0.0, -G);
        self.x.p += self.x.v * dt + 0.5 * acc * dt * dt;
        self.x.v += acc * dt;
        self.x.q *= UnitQuaternion::from_scaled_axis(w * dt);
        let mut f = Cov::identity();
        let i3 = SMatrix::<f64, 3, 3>::identity();
        f.fixed_view_mut::<3, 3>(0, 3).copy_from(&(i3 * dt));
        f.fixed_view_mut::<3, 3>(3, 6)
            .copy_from(&(-r * skew(&a) * dt));
        f.fixed_view_mut::<3, 3>(3, 12).copy_from(&(-r * dt));
        f.fixed_view_mut::<3, 3>(6, 6).copy_from(
            &UnitQuaternion::from_scaled_axis(w * dt)
                .to_rotation_matrix()
                .into_inner()
                .transpose(),
        );
        f.fixed_view_mut::<3, 3>(6, 9).copy_from(&(-i3 * dt));
        let mut cov = f * self.cov * f.transpose();
        let qv = (p.accel_noise * dt).powi(2);
        let qa = (p.gyro_noise * dt).powi(2);
        let qbg = p.gyro_bias_noise.powi(2) * dt;
        let qba = p.accel_bias_noise.powi(2) * dt;
        for i in 0..3 {
            cov[(3 + i, 3 + i)] += qv;
            cov[(6 + i, 6 + i)] += qa;
            cov[(9 + i, 9 + i)] += qbg;
            cov[(12 + i, 12 + i)] += qba;
        }
        self.cov = cov;
    }

    /// A scalar update; `gate` in sigmas (`None`: no gate). Returns whether it passed.
    fn test(&self, h: &Row, innov: f64, var: f64, gate: f64) -> bool {
        let s = (h.transpose() * self.cov * h)[(0, 0)] + var;
        innov * innov <= gate * gate * s
    }

    fn fuse_scalar(&mut self, h: &Row, innov: f64, var: f64) {
        let ph = self.cov * h;
        let s = h.dot(&ph) + var;
        if !(s > 0.0 && s.is_finite()) {
            return;
        }
        let k = ph / s;
        let dx = k * innov;
        self.cov -= k * ph.transpose();
        self.cov = (self.cov + self.cov.transpose()) * 0.5;
        for i in 0..15 {
            self.cov[(i, i)] = self.cov[(i, i)].max(1e-12);
        }
        self.inject(&dx);
    }

    fn inject(&mut self, dx: &Row) {
        self.x.p += dx.fixed_rows::<3>(0);
        self.x.v += dx.fixed_rows::<3>(3);
        self.x.q *= UnitQuaternion::from_scaled_axis(dx.fixed_rows::<3>(6).into_owned());
        self.x.bg += dx.fixed_rows::<3>(9);
        self.x.ba += dx.fixed_rows::<3>(12);
    }

    fn unit(i: usize) -> Row {
        let mut h = Row::zeros();
        h[i] = 1.0;
        h
    }

    /// The yaw row: world-z component of the body-frame attitude error.
    fn yaw_row(&self) -> Row {
        let r = self.x.q.to_rotation_matrix().into_inner();
        let mut h = Row::zeros();
        for j in 0..3 {
            h[6 + j] = r[(2, j)];
        }
        h
    }

    fn no_aid_fusion(&mut self, t_ns: u64) {
        // On the ground only: in the air the horizontal states run free until aiding returns
        // (the position-loss failsafe lands level, needing no position).
        if self.in_air || self.aided_at(t_ns) {
            return;
        }
        let var = 0.25;
        for i in 0..2 {
            let innov = self.fake_pos[i] - self.x.p[i];
            self.fuse_scalar(&Self::unit(i), innov, var);
        }
    }

    fn aided_at(&self, t_ns: u64) -> bool {
        self.last_ev_ns
            .is_some_and(|t| t_ns.saturating_sub(t) as f64 * 1e-9 <= self.p.noaid_timeout)
    }

    /// Fuses a rangefinder reading `[m]` taken at the newest IMU sample's time (NaN: no
    /// return, ignored). Returns whether it was fused.
    pub fn fuse_range(&mut self, range: f64) -> bool {
        if !range.is_finite() || !self.initialised {
            return false;
        }
        let ok = self.range_update(range);
        if ok {
            self.stats.range_fused += 1;
            self.last_height_ns = Some(self.t_ns);
        } else {
            self.stats.range_rejected += 1;
        }
        if let Some(e) = self.buffer.back_mut() {
            e.range = Some(range);
            e.x = self.x;
            e.cov = self.cov;
        }
        ok
    }

    fn range_update(&mut self, range: f64) -> bool {
        let r = self.x.q.to_rotation_matrix().into_inner();
        let c = r[(2, 2)];
        if c < self.p.rng_max_tilt_deg.to_radians().cos() {
            return false;
        }
        let height = (range + self.p.rng_pos_z) * c;
        let var = (self.p.rng_noise * c).powi(2);
        let h = Self::unit(2);
        let innov = height - self.x.p.z;
        if !self.test(&h, innov, var, self.p.rng_gate) {
            return false;
        }
        self.fuse_scalar(&h, innov, var);
        true
    }

    /// Fuses an EV sample (at `ev.t_ns − ev_delay`, re-propagating to now). Returns whether
    /// it was fused.
    pub fn fuse_ev(&mut self, ev: &EvSample) -> bool {
        if !finite3(&ev.position) {
            self.stats.ev_invalid += 1;
            return false;
        }
        let delay_ns = (self.p.ev_delay * 1e9) as u64;
        let t_m = ev.t_ns.saturating_sub(delay_ns);
        if !self.initialised || self.buffer.is_empty() {
            self.stats.ev_rejected += 1;
            return false;
        }
        // The newest buffered state at or before the sample time.
        let Some(k) = self.buffer.iter().rposition(|e| e.t_ns <= t_m) else {
            self.stats.ev_rejected += 1;
            return false;
        };
        let now_x = self.x;
        let now_cov = self.cov;
        self.x = self.buffer[k].x;
        self.cov = self.buffer[k].cov;
        let reset = self.ev_reset_counter != Some(ev.reset_counter)
            || self.last_ev_ns.is_none()
            || self
                .ev_failing_since
                .is_some_and(|t| t_m.saturating_sub(t) as f64 * 1e-9 >= self.p.ev_reset_timeout);
        let fused = if reset {
            self.reset_to_ev(ev);
            true
        } else {
            self.ev_update(ev)
        };
        if !fused {
            self.x = now_x;
            self.cov = now_cov;
            self.stats.ev_rejected += 1;
            self.ev_failing_since.get_or_insert(t_m);
            return false;
        }
        self.ev_reset_counter = Some(ev.reset_counter);
        self.ev_failing_since = None;
        self.last_ev_ns = Some(self.last_ev_ns.map_or(t_m, |t| t.max(t_m)));
        self.last_height_ns = Some(self.last_height_ns.map_or(t_m, |t| t.max(t_m)));
        self.fake_pos = [ev.position[0], ev.position[1]];
        self.stats.ev_fused += 1;
        // Re-propagate from the fusion time to now through the buffer.
        self.buffer[k].x = self.x;
        self.buffer[k].cov = self.cov;
        for j in k + 1..self.buffer.len() {
            let (imu, dt, range, t) = {
                let e = &self.buffer[j];
                (e.imu, e.dt, e.range, e.t_ns)
            };
            self.propagate(&imu, dt);
            self.no_aid_fusion(t);
            if let Some(r) = range {
                self.range_update(r);
            }
            self.buffer[j].x = self.x;
            self.buffer[j].cov = self.cov;
        }
        true
    }

    fn reset_to_ev(&mut self, ev: &EvSample) {
        let p = &self.p;
        self.x.p = Vector3::from(ev.position);
        let var = |v: f64, floor: f64| {
            if v.is_finite() {
                v.max(floor * floor)
            } else {
                floor * floor
            }
        };
        for i in 0..3 {
            for j in 0..15 {
                self.cov[(i, j)] = 0.0;
                self.cov[(j, i)] = 0.0;
            }
            self.cov[(i, i)] = var(ev.position_var[i], p.ev_pos_noise);
        }
        if finite3(&ev.velocity) {
            self.x.v = Vector3::from(ev.velocity);
        }
        if ev.yaw.is_finite() {
            let (roll, pitch, yaw) = self.x.q.euler_angles();
            let _ = yaw;
            self.x.q = UnitQuaternion::from_euler_angles(roll, pitch, ev.yaw);
            for j in 0..15 {
                self.cov[(8, j)] = 0.0;
                self.cov[(j, 8)] = 0.0;
            }
            self.cov[(8, 8)] = var(ev.yaw_var, p.ev_att_noise);
        }
        self.reset_counter = self.reset_counter.wrapping_add(1);
        self.stats.resets += 1;
    }

    fn ev_update(&mut self, ev: &EvSample) -> bool {
        let p = self.p.clone();
        let var = |v: f64, floor: f64| {
            if v.is_finite() {
                v.max(floor * floor)
            } else {
                floor * floor
            }
        };
        // Position: all three axes pass the gate or none is fused (EKF2).
        let pos: Vec<(Row, f64, f64)> = (0..3)
            .map(|i| {
                (
                    Self::unit(i),
                    ev.position[i] - self.x.p[i],
                    var(ev.position_var[i], p.ev_pos_noise),
                )
            })
            .collect();
        if !pos.iter().all(|(h, e, v)| self.test(h, *e, *v, p.ev_gate)) {
            return false;
        }
        for (h, e, v) in &pos {
            self.fuse_scalar(h, *e, *v);
        }
        if finite3(&ev.velocity) {
            let vel: Vec<(Row, f64, f64)> = (0..3)
                .map(|i| {
                    (
                        Self::unit(3 + i),
                        ev.velocity[i] - self.x.v[i],
                        var(ev.velocity_var[i], p.ev_vel_noise),
                    )
                })
                .collect();
            if vel.iter().all(|(h, e, v)| self.test(h, *e, *v, p.ev_gate)) {
                for (h, e, v) in &vel {
                    self.fuse_scalar(h, *e, *v);
                }
            }
        }
        if ev.yaw.is_finite() {
            let h = self.yaw_row();
            let innov = crate::control::wrap_pi(ev.yaw - yaw_of(&self.x.q));
            let v = var(ev.yaw_var, p.ev_att_noise);
            if self.test(&h, innov, v, p.ev_gate) {
                self.fuse_scalar(&h, innov, v);
            }
        }
        true
    }

    /// The estimate at the newest IMU sample.
    pub fn estimate(&self) -> Estimate {
        let q = self.x.q.into_inner().coords;
        let gyro = self.last_imu.map_or([0.0; 3], |i| i.gyro);
        let t = self.t_ns;
        let recent = |l: Option<u64>| {
            l.is_some_and(|l| t.saturating_sub(l) as f64 * 1e-9 <= self.p.noaid_timeout)
        };
        Estimate {
            position: self.x.p.into(),
            velocity: self.x.v.into(),
            orientation: [q[0], q[1], q[2], q[3]],
            rates: [
                gyro[0] - self.x.bg.x,
                gyro[1] - self.x.bg.y,
                gyro[2] - self.x.bg.z,
            ],
            gyro_bias: self.x.bg.into(),
            accel_bias: self.x.ba.into(),
            position_sigma_xy: self.cov[(0, 0)].max(self.cov[(1, 1)]).sqrt(),
            attitude_valid: self.initialised && self.last_imu.is_some(),
            position_valid: self.initialised && recent(self.last_ev_ns),
            height_valid: self.initialised && recent(self.last_height_ns),
            reset_counter: self.reset_counter,
        }
    }
}
