//! A small filter over (x, y, yaw): predicted by the vehicle's own motion (velocity and yaw
//! rate, from the IMU-based estimate of the autopilot until `vio` exists), corrected by grid
//! fixes, so that the pose is continuous between fixes; and it keeps the cell hypotheses.
//!
//! The grid repeats every `spacing`: a fix is only known up to whole cells. Each fix is tried
//! at the nine cell offsets around it; their weights are the Gaussian likelihoods of the
//! innovation (fix − prediction, covariance S = P + R). The fix is fused at the offset that
//! holds at least `commit` of the weight; when none does, the cell is ambiguous and the fix is
//! held back ([`Update::Ambiguous`]): no commitment to a cell the odometry cannot tell apart.

use crate::Fix;
use crate::fit::wrap;
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

/// Knobs of the filter.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterConfig {
    /// Random walk of the position prediction per axis `[m/√s]` (> 0).
    pub position_walk: f64,
    /// Random walk of the yaw prediction `[deg/√s]` (> 0).
    pub yaw_walk_deg: f64,
    /// Share of the cell hypotheses' weight the best one needs to be fused `[-]` in (0.5, 1).
    pub commit: f64,
    /// A fix whose best hypothesis is farther than this Mahalanobis distance (over x, y,
    /// yaw) is an outlier `[-]` (> 0).
    pub gate: f64,
    /// Grid spacing `[m]` (> 0).
    pub spacing: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        FilterConfig {
            position_walk: 0.06,
            yaw_walk_deg: 0.3,
            commit: 0.99,
            gate: 5.0,
            spacing: 1.0,
        }
    }
}

/// What a fix did to the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Update {
    /// Fused, after moving it by whole cells `(i, j)` (0, 0 when the locator's cell held).
    Fused([i32; 2]),
    /// No cell holds `commit` of the weight: the best one's share.
    Ambiguous(f64),
    /// The best cell is farther than `gate` (Mahalanobis).
    Outlier(f64),
}

/// The filter's state.
#[derive(Debug, Clone, PartialEq)]
pub struct GridFilter {
    cfg: FilterConfig,
    /// (x, y `[m]`, yaw `[rad]`), world ENU.
    x: Vector3<f64>,
    p: Matrix3<f64>,
}

impl GridFilter {
    /// A filter at `x` (x, y `[m]`, yaw `[rad]`) with standard deviations `sigma` (per axis).
    pub fn new(cfg: FilterConfig, x: Vector3<f64>, sigma: Vector3<f64>) -> GridFilter {
        GridFilter {
            cfg,
            x,
            p: Matrix3::from_diagonal(&sigma.component_mul(&sigma)),
        }
    }

    /// The state (x, y `[m]`, yaw `[rad]`).
    pub fn state(&self) -> Vector3<f64> {
        self.x
    }

    /// Its covariance.
    pub fn covariance(&self) -> Matrix3<f64> {
        self.p
    }

    /// Moves the state by `dt` `[s]` at world velocity `v` (ENU `[m/s]`) and yaw rate `r`
    /// `[rad/s]`, growing the covariance by the walks.
    pub fn predict(&mut self, dt: f64, v: [f64; 2], r: f64) {
        if !(dt > 0.0 && dt.is_finite()) {
            return;
        }
        self.x += Vector3::new(v[0], v[1], r) * dt;
        self.x[2] = wrap(self.x[2]);
        let qp = self.cfg.position_walk.powi(2) * dt;
        let qy = self.cfg.yaw_walk_deg.to_radians().powi(2) * dt;
        self.p += Matrix3::from_diagonal(&Vector3::new(qp, qp, qy));
    }

    /// Fuses a fix, choosing its cell (see the module's notes).
    pub fn update(&mut self, fix: &Fix) -> Update {
        let c = &fix.covariance;
        let r = Matrix3::new(
            c[(0, 0)],
            c[(0, 1)],
            c[(0, 3)],
            c[(1, 0)],
            c[(1, 1)],
            c[(1, 3)],
            c[(3, 0)],
            c[(3, 1)],
            c[(3, 3)],
        );
        let s = self.p + r;
        let Some(si) = s.try_inverse() else {
            return Update::Outlier(f64::INFINITY);
        };
        let z = Vector3::new(fix.position.x, fix.position.y, fix.yaw);
        let mut nu0 = z - self.x;
        nu0[2] = wrap(nu0[2]);
        let sp = self.cfg.spacing;
        let mut best = (f64::INFINITY, [0i32; 2], nu0);
        let mut weights: Vec<f64> = Vec::with_capacity(9);
        // Cells are tried only along the axes the fix sees (a partial fix keeps the other).
        let span = |seen: bool| if seen { -1..=1 } else { 0..=0 };
        for i in span(fix.observed[0]) {
            for j in span(fix.observed[1]) {
                let nu = nu0 + Vector3::new(i as f64 * sp, j as f64 * sp, 0.0);
                let d2 = (nu.transpose() * si * nu)[0];
                weights.push(d2);
                if d2 < best.0 {
                    best = (d2, [i, j], nu);
                }
            }
        }
        let total: f64 = weights.iter().map(|d| (-0.5 * (d - best.0)).exp()).sum();
        let share = 1.0 / total;
        if best.0.sqrt() > self.cfg.gate {
            return Update::Outlier(best.0.sqrt());
        }
        if share < self.cfg.commit {
            return Update::Ambiguous(share);
        }
        let k = self.p * si;
        self.x += k * best.2;
        self.x[2] = wrap(self.x[2]);
        self.p = (Matrix3::identity() - k) * self.p;
        self.p = 0.5 * (self.p + self.p.transpose());
        Update::Fused(best.1)
    }

    /// The 2-σ-ish horizontal uncertainty: the largest standard deviation of (x, y) `[m]`.
    pub fn position_sigma(&self) -> f64 {
        let m = Matrix2::new(
            self.p[(0, 0)],
            self.p[(0, 1)],
            self.p[(1, 0)],
            self.p[(1, 1)],
        );
        m.symmetric_eigenvalues().max().max(0.0).sqrt()
    }

    /// The horizontal position `[m]`.
    pub fn position(&self) -> Vector2<f64> {
        Vector2::new(self.x[0], self.x[1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix4;

    fn fix(x: f64, y: f64, yaw: f64, sigma: f64) -> Fix {
        Fix {
            position: nalgebra::Vector3::new(x, y, 2.0),
            yaw,
            covariance: Matrix4::from_diagonal(&nalgebra::Vector4::new(
                sigma * sigma,
                sigma * sigma,
                1e-4,
                1e-6,
            )),
            points: [100, 100],
            lines: [3, 3],
            residual_px: 0.5,
            correction: [0.0; 2],
            edge: None,
            observed: [true; 2],
        }
    }

    #[test]
    fn a_fix_pulls_the_state_as_the_kalman_gain_says() {
        // Scalar check on x: prior variance 0.01, fix variance 0.0001, fix 0.1 m off:
        // the state moves 0.1 · 0.01 / 0.0101.
        let mut f = GridFilter::new(
            FilterConfig::default(),
            Vector3::new(5.0, 5.0, 0.0),
            Vector3::new(0.1, 0.1, 0.01),
        );
        assert_eq!(f.update(&fix(5.1, 5.0, 0.0, 0.01)), Update::Fused([0, 0]));
        assert!((f.state()[0] - (5.0 + 0.1 * 0.01 / 0.0101)).abs() < 1e-9);
        assert!((f.covariance()[(0, 0)] - 0.01 * 0.0001 / 0.0101).abs() < 1e-12);
    }

    #[test]
    fn the_cell_is_chosen_only_when_the_odometry_tells_it() {
        // The locator aligned to the cell next to the truth (fix 0.9 m off the state) while
        // the state is sure to 5 cm: the fix is moved back one cell and fused.
        let mut f = GridFilter::new(
            FilterConfig::default(),
            Vector3::new(5.0, 5.0, 0.0),
            Vector3::new(0.05, 0.05, 0.01),
        );
        assert_eq!(f.update(&fix(5.9, 5.02, 0.0, 0.01)), Update::Fused([-1, 0]));
        assert!((f.state()[0] - 4.9).abs() < 0.02);
        // With the state unsure (σ 0.4 m), cells one metre apart are both likely: held back.
        let mut g = GridFilter::new(
            FilterConfig::default(),
            Vector3::new(5.0, 5.0, 0.0),
            Vector3::new(0.4, 0.4, 0.01),
        );
        assert!(matches!(g.update(&fix(5.5, 5.0, 0.0, 0.01)), Update::Ambiguous(s) if s < 0.99));
        assert_eq!(g.state()[0], 5.0);
    }

    #[test]
    fn prediction_moves_and_widens() {
        let mut f = GridFilter::new(
            FilterConfig::default(),
            Vector3::new(1.0, 2.0, 0.0),
            Vector3::new(0.01, 0.01, 0.01),
        );
        f.predict(2.0, [0.5, -0.25], 0.1);
        assert!((f.state() - Vector3::new(2.0, 1.5, 0.2)).norm() < 1e-12);
        assert!((f.covariance()[(0, 0)] - (1e-4 + 0.06f64.powi(2) * 2.0)).abs() < 1e-12);
    }
}
