//! An obstacle robot as the tracker models it (issue 6): it drives clockwise along its circle
//! about the arena centre at a constant tangential speed and stops while its front bumper is
//! pressed. State `[angle, radius, speed]`: angle on the circle (ENU, counter-clockwise from
//! +x) `[rad]`, radius `[m]`, tangential speed (positive clockwise) `[m/s]`. The speed is the
//! mean speed with stops included, nearly constant (its random walk is small). The stops
//! themselves enter as diffusion of the angle: in 20 obstacle-games of the simulator an
//! obstacle stood blocked 3.8 % of the time (0.108 stops a second, mostly short; their lag
//! `0.33 m/s × duration` has a variance of about 0.014 m²/s along the circle, 5.6e-4 rad²/s
//! at 5 m). A random walk on the speed (0.002 (m/s)²/s before) grows the position spread as
//! t^1.5 (σ 4 m after 30 s unseen, half the spacing of two obstacles) where the stops grow it as
//! t^0.5 (σ 0.65 m): with it, obstacle tracks swapped 21–27 times a game, now 0–7.
//!
//! Recalibrated (issue 17) against the tracks of whole detector-level games, the error along
//! the circle against the simulator's truth by time unseen (seeds 3, 5, 8: 7000 samples;
//! `python3 python/scripts/obstacle_calibration.py` on their logs): with
//! 5.6e-4 rad²/s, a speed σ of 0.03 m/s at the start and a speed random walk of 1e-5
//! (m/s)²/s, the median |error|/σ was 0.24–0.33 at every age (a Gaussian's is 0.67), σ 3.3 m
//! and 8 m at 90 s and 200 s unseen against a p95 error of 3.5 m and 4.3 m (the mean speed,
//! stops included, is known better than 0.03 m/s), while 10–30 s unseen had 7 % beyond 2 σ
//! (the stops' lag is heavier-tailed than 0.014 m²/s). Now 2e-3 rad²/s (0.05 m²/s at 5 m), a
//! start σ of 0.01 m/s and 1e-6 (m/s)²/s: 98–100 % within 2 σ at every age, σ 2.4 m at 90 s
//! and 4.1 m at 200 s. The planner keeps clear of 2 σ of the angle (`mdp::plausible_arc`).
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
            angle_diffusion: 2.0e-3,
            radius_diffusion: 1e-4,
            speed_diffusion: 1e-6,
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
            0.01f64.powi(2),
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

    /// Predicts `filter` by `dt` `[s]`; if its covariance has lost positive definiteness (the
    /// unscented transform's negative centre weight over long unseen predictions), repairs it
    /// first ([`repair_covariance`]) rather than leave the filter frozen where it failed.
    pub fn predict_repaired(&self, filter: &mut Ukf, dt: f64) -> Result<(), UkfError> {
        match self.predict(filter, dt) {
            Ok(()) => Ok(()),
            Err(_) => {
                repair_covariance(&mut filter.p);
                self.predict(filter, dt)
            }
        }
    }

    /// Fuses a detection as [`Self::update`] does, repairing the covariance first if the update
    /// fails on it.
    pub fn update_repaired(&self, filter: &mut Ukf, z: [f64; 2]) -> Result<(), UkfError> {
        match self.update(filter, z) {
            Ok(()) => Ok(()),
            Err(UkfError::NonFinite(w)) => Err(UkfError::NonFinite(w)),
            Err(_) => {
                repair_covariance(&mut filter.p);
                self.update(filter, z)
            }
        }
    }

    /// Fuses a position detection `[x, y]` `[m]`.
    pub fn update(&self, filter: &mut Ukf, z: [f64; 2]) -> Result<(), UkfError> {
        filter.update(&DVector::from_vec(z.to_vec()), |s| self.position(s))
    }
}

/// The nearest symmetric positive-definite matrix to `p` in the eigenvalues: symmetrised,
/// eigenvalues below 1e-9 (or not finite) raised to 1e-9, eigenvectors kept. A non-finite `p`
/// becomes the identity.
pub fn repair_covariance(p: &mut DMatrix<f64>) {
    let n = p.nrows();
    if !p.iter().all(|v| v.is_finite()) {
        *p = DMatrix::identity(n, n);
        return;
    }
    let sym = (&*p + p.transpose()) * 0.5;
    let e = nalgebra::SymmetricEigen::new(sym);
    let vals = e
        .eigenvalues
        .map(|v| if v.is_finite() { v.max(1e-9) } else { 1e-9 });
    *p = &e.eigenvectors * DMatrix::from_diagonal(&vals) * e.eigenvectors.transpose();
}
