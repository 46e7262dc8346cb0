//! An obstacle robot as the tracker models it (issue 6): it drives clockwise along its circle
//! about the arena centre at a constant tangential speed and stops while its front bumper is
//! pressed. State `[angle, radius, speed]`: angle on the circle (ENU, counter-clockwise from
//! +x) `[rad]`, radius `[m]`, tangential speed (positive clockwise) `[m/s]`. A stop is a speed
//! near zero: the random-walk on the speed lets the filter follow one.
//! Measurement: position world ENU `[m]`.

use crate::unscented::{MerweScaled, Ukf, UkfError};
use nalgebra::{DMatrix, DVector};

/// The obstacle model and its noise.
#[derive(Debug, Clone, PartialEq)]
pub struct ObstacleModel {
    /// Centre of the circle, world ENU `[m]`.
    pub centre: [f64; 2],
    /// Random walk of the angle `[rad²/s]`.
    pub angle_diffusion: f64,
    /// Random walk of the radius `[m²/s]`.
    pub radius_diffusion: f64,
    /// Random walk of the speed (stops and restarts) `[(m/s)²/s]`.
    pub speed_diffusion: f64,
    /// Position measurement noise σ `[m]`.
    pub position_sigma: f64,
}

impl ObstacleModel {
    /// Mission 7: circle about the arena centre `centre`, detections with σ = `position_sigma`.
    pub fn mission7(centre: [f64; 2], position_sigma: f64) -> ObstacleModel {
        ObstacleModel {
            centre,
            angle_diffusion: 1e-5,
            radius_diffusion: 1e-4,
            speed_diffusion: 0.002,
            position_sigma,
        }
    }

    /// A filter started from a first detection `[x, y]` `[m]` at the nominal speed.
    pub fn start(&self, z: [f64; 2], nominal_speed: f64) -> Ukf {
        let (dx, dy) = (z[0] - self.centre[0], z[1] - self.centre[1]);
        let mut f = Ukf::new(3, 2, MerweScaled::new(3, 0.5, 2.0, 0.0));
        let r = dx.hypot(dy).max(0.1);
        f.x = DVector::from_vec(vec![dy.atan2(dx), r, nominal_speed]);
        let sa = self.position_sigma / r;
        f.p = DMatrix::from_diagonal(&DVector::from_vec(vec![
            sa * sa,
            self.position_sigma.powi(2),
            0.1,
        ]));
        f.r = DMatrix::identity(2, 2) * self.position_sigma.powi(2);
        f.state_angles = vec![0];
        f
    }

    /// Mean motion over `dt` `[s]`: clockwise along the circle.
    pub fn propagate(s: &DVector<f64>, dt: f64) -> DVector<f64> {
        let r = s[1].max(1e-3);
        DVector::from_vec(vec![s[0] - s[2] / r * dt, s[1], s[2]])
    }

    /// The position of a state `[m]`.
    pub fn position(&self, s: &DVector<f64>) -> DVector<f64> {
        DVector::from_vec(vec![
            self.centre[0] + s[1] * s[0].cos(),
            self.centre[1] + s[1] * s[0].sin(),
        ])
    }

    /// Predicts `filter` by `dt` `[s]`.
    pub fn predict(&self, filter: &mut Ukf, dt: f64) -> Result<(), UkfError> {
        filter.q = DMatrix::from_diagonal(&DVector::from_vec(vec![
            self.angle_diffusion * dt,
            self.radius_diffusion * dt,
            self.speed_diffusion * dt,
        ]));
        filter.predict(|s| Self::propagate(s, dt))
    }

    /// Fuses a position detection `[x, y]` `[m]`.
    pub fn update(&self, filter: &mut Ukf, z: [f64; 2]) -> Result<(), UkfError> {
        filter.update(&DVector::from_vec(z.to_vec()), |s| self.position(s))
    }
}
