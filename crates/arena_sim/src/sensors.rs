//! Sensor models: a MEMS IMU and a LidarLite-class rangefinder.
//!
//! IMU: each axis reads `(1 + s) · true + b_const + b_walk + n`, with `s` a constant scale
//! error, `b_const` a turn-on bias, `b_walk` a random walk (`σ = rw · √dt` per sample) and `n`
//! white noise (`σ = density · √rate`), all drawn from the run's seed.

use rand::Rng;
use rand_distr::{Distribution, Normal, StandardNormal};

/// IMU noise parameters (`vehicle.toml` `[imu]`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuParams {
    /// Sample rate `[Hz]`.
    pub rate: f64,
    /// Accelerometer white-noise density `[m/s^2/√Hz]`.
    pub accel_noise_density: f64,
    /// Gyroscope white-noise density `[rad/s/√Hz]`.
    pub gyro_noise_density: f64,
    /// Accelerometer bias random walk `[m/s^3/√Hz]`.
    pub accel_random_walk: f64,
    /// Gyroscope bias random walk `[rad/s^2/√Hz]`.
    pub gyro_random_walk: f64,
    /// Standard deviation of the accelerometer's turn-on bias `[m/s^2]`.
    pub accel_bias: f64,
    /// Standard deviation of the gyroscope's turn-on bias `[rad/s]`.
    pub gyro_bias: f64,
    /// Standard deviation of the scale error of every axis `[-]`.
    pub scale_error: f64,
}

impl ImuParams {
    /// The shipped defaults (see `assets/vehicle.toml` for the datasheet they come from).
    pub fn default_m7() -> Self {
        ImuParams {
            rate: 200.0,
            accel_noise_density: 9.8e-4,
            gyro_noise_density: 7.0e-5,
            accel_random_walk: 1.0e-3,
            gyro_random_walk: 4.0e-5,
            accel_bias: 0.245,
            gyro_bias: 0.0175,
            scale_error: 0.01,
        }
    }
}

fn gauss<R: Rng + ?Sized>(rng: &mut R, sigma: f64) -> f64 {
    let z: f64 = StandardNormal.sample(rng);
    z * sigma
}

/// One IMU's error state.
#[derive(Debug, Clone)]
pub struct ImuModel {
    params: ImuParams,
    accel_const: [f64; 3],
    gyro_const: [f64; 3],
    accel_walk: [f64; 3],
    gyro_walk: [f64; 3],
    accel_scale: [f64; 3],
    gyro_scale: [f64; 3],
}

impl ImuModel {
    /// Draws the constant errors from `rng`.
    pub fn new<R: Rng + ?Sized>(params: ImuParams, rng: &mut R) -> Self {
        let mut draw = |s: f64| [gauss(rng, s), gauss(rng, s), gauss(rng, s)];
        let accel_const = draw(params.accel_bias);
        let gyro_const = draw(params.gyro_bias);
        let accel_scale = draw(params.scale_error);
        let gyro_scale = draw(params.scale_error);
        ImuModel {
            params,
            accel_const,
            gyro_const,
            accel_walk: [0.0; 3],
            gyro_walk: [0.0; 3],
            accel_scale,
            gyro_scale,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &ImuParams {
        &self.params
    }

    /// The turn-on biases (accelerometer `[m/s^2]`, gyroscope `[rad/s]`).
    pub fn constant_bias(&self) -> ([f64; 3], [f64; 3]) {
        (self.accel_const, self.gyro_const)
    }

    /// One sample from the true specific force `[m/s^2]` and angular rate `[rad/s]` (body FLU).
    pub fn sample<R: Rng + ?Sized>(
        &mut self,
        specific_force: [f64; 3],
        rate: [f64; 3],
        rng: &mut R,
    ) -> ([f64; 3], [f64; 3]) {
        let p = &self.params;
        let dt = 1.0 / p.rate;
        let (na, ng) = (
            p.accel_noise_density * p.rate.sqrt(),
            p.gyro_noise_density * p.rate.sqrt(),
        );
        let (wa, wg) = (
            p.accel_random_walk * dt.sqrt(),
            p.gyro_random_walk * dt.sqrt(),
        );
        let mut a = [0.0; 3];
        let mut g = [0.0; 3];
        for i in 0..3 {
            self.accel_walk[i] += gauss(rng, wa);
            self.gyro_walk[i] += gauss(rng, wg);
            a[i] = (1.0 + self.accel_scale[i]) * specific_force[i]
                + self.accel_const[i]
                + self.accel_walk[i]
                + gauss(rng, na);
            g[i] = (1.0 + self.gyro_scale[i]) * rate[i]
                + self.gyro_const[i]
                + self.gyro_walk[i]
                + gauss(rng, ng);
        }
        (a, g)
    }
}

/// Rangefinder parameters (`vehicle.toml` `[rangefinder]`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangefinderParams {
    /// Sample rate `[Hz]`.
    pub rate: f64,
    /// Noise standard deviation `[m]`.
    pub sigma: f64,
    /// Maximum range `[m]`.
    pub max_range: f64,
    /// Minimum range `[m]`.
    pub min_range: f64,
}

impl RangefinderParams {
    /// LidarLite v3 class: 50 Hz, σ 2.5 cm, 40 m.
    pub fn default_m7() -> Self {
        RangefinderParams {
            rate: 50.0,
            sigma: 0.025,
            max_range: 40.0,
            min_range: 0.05,
        }
    }

    /// A reading from the true distance to the first hit: NaN when nothing is within
    /// `min_range ..= max_range` (as PX4 treats a DISTANCE_SENSOR reading out of its range).
    pub fn reading<R: Rng + ?Sized>(&self, hit: Option<f64>, rng: &mut R) -> f32 {
        match hit {
            Some(d) if d >= self.min_range && d <= self.max_range => {
                let n = Normal::new(0.0, self.sigma)
                    .map(|n| n.sample(rng))
                    .unwrap_or(0.0);
                (d + n).max(0.0) as f32
            }
            _ => f32::NAN,
        }
    }
}
