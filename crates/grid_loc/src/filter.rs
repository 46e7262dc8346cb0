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
    /// Consecutive gated-out fixes that agree with each other (within 5 cm and 1° of their
    /// mean innovation) after which the filter is re-acquired from them `[-]` (≥ 2; the
    /// filter's yaw or position went off faster than its walks allow, and the fixes, located
    /// from its own prior and so in its cell, all say by how much).
    pub reacquire: usize,
}

impl Default for FilterConfig {
    fn default() -> Self {
        FilterConfig {
            position_walk: 0.06,
            yaw_walk_deg: 0.3,
            commit: 0.99,
            gate: 5.0,
            spacing: 1.0,
            reacquire: 5,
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
    /// Gated out, but the last `reacquire` fixes agreed with each other: the state was set
    /// from this one (in its own cell).
    Reacquired,
}

/// The filter's state.
#[derive(Debug, Clone, PartialEq)]
pub struct GridFilter {
    cfg: FilterConfig,
    /// (x, y `[m]`, yaw `[rad]`), world ENU.
    x: Vector3<f64>,
    p: Matrix3<f64>,
    /// Innovations (fix − state, the fix's own cell) of the consecutive gated-out fixes.
    rejected: Vec<Vector3<f64>>,
}

impl GridFilter {
    /// A filter at `x` (x, y `[m]`, yaw `[rad]`) with standard deviations `sigma` (per axis).
    pub fn new(cfg: FilterConfig, x: Vector3<f64>, sigma: Vector3<f64>) -> GridFilter {
        GridFilter {
            cfg,
            x,
            p: Matrix3::from_diagonal(&sigma.component_mul(&sigma)),
            rejected: Vec::new(),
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

    /// Turns the yaw by `dyaw` `[rad]` (a measured turn of the vehicle) over `dt` `[s]`,
    /// growing its variance by the yaw walk over `dt`.
    pub fn turn(&mut self, dyaw: f64, dt: f64) {
        if !dyaw.is_finite() {
            return;
        }
        self.x[2] = wrap(self.x[2] + dyaw);
        if dt > 0.0 && dt.is_finite() {
            self.p[(2, 2)] += self.cfg.yaw_walk_deg.to_radians().powi(2) * dt;
        }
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
            self.rejected.push(nu0);
            if self.rejected.len() > self.cfg.reacquire {
                self.rejected.remove(0);
            }
            let n = self.rejected.len();
            let mean = self.rejected.iter().sum::<Vector3<f64>>() / n as f64;
            let agree = n == self.cfg.reacquire
                && self.rejected.iter().all(|r| {
                    (r.xy() - mean.xy()).norm() < 0.05
                        && wrap(r[2] - mean[2]).abs() < 1f64.to_radians()
                });
            if agree {
                self.rejected.clear();
                self.x = z;
                self.x[2] = wrap(self.x[2]);
                // The fix's own covariance, and the spread a cell's position has in it.
                self.p = r + Matrix3::from_diagonal(&Vector3::new(1e-4, 1e-4, 1e-6));
                return Update::Reacquired;
            }
            return Update::Outlier(best.0.sqrt());
        }
        self.rejected.clear();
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

    #[test]
    fn agreeing_outliers_reacquire_and_scattered_ones_do_not() {
        let start = || {
            GridFilter::new(
                FilterConfig::default(),
                Vector3::new(5.0, 5.0, 0.0),
                Vector3::new(0.01, 0.01, 0.1f64.to_radians()),
            )
        };
        // The filter's yaw went 6° off (a turn it missed): every fix says so, each one far
        // outside the gate (σ 0.1° + the fix's 0.06°).
        let mut f = start();
        let yaw = 6f64.to_radians();
        for k in 0..4 {
            assert!(
                matches!(f.update(&fix(5.0, 5.0, yaw, 0.01)), Update::Outlier(_)),
                "fix {k}"
            );
        }
        assert_eq!(f.update(&fix(5.0, 5.0, yaw, 0.01)), Update::Reacquired);
        assert!((f.state() - Vector3::new(5.0, 5.0, yaw)).norm() < 1e-12);
        // Then the next one is fused as usual.
        assert_eq!(f.update(&fix(5.0, 5.0, yaw, 0.01)), Update::Fused([0, 0]));
        // Outliers that do not agree with each other (10 cm apart) never reacquire it.
        let mut f = start();
        for k in 0..20 {
            let dx = if k % 2 == 0 { 0.3 } else { 0.4 };
            assert!(
                matches!(f.update(&fix(5.0 + dx, 5.0, 0.0, 0.01)), Update::Outlier(_)),
                "fix {k}"
            );
        }
        // A fused fix in between breaks the run of outliers.
        let mut f = start();
        for k in 0..12 {
            let u = if k % 4 == 3 {
                f.update(&fix(5.0, 5.0, 0.0, 0.01))
            } else {
                f.update(&fix(5.0, 5.0, yaw, 0.01))
            };
            assert_ne!(u, Update::Reacquired, "fix {k}");
        }
    }

    #[test]
    fn a_turn_moves_the_yaw_and_grows_its_variance_by_the_walk() {
        let mut f = GridFilter::new(
            FilterConfig::default(),
            Vector3::new(1.0, 1.0, 3.0),
            Vector3::new(0.01, 0.01, 0.01),
        );
        f.turn(0.5, 2.0);
        assert!((f.state()[2] - wrap(3.5)).abs() < 1e-12);
        let want = 1e-4 + 0.3f64.to_radians().powi(2) * 2.0;
        assert!((f.covariance()[(2, 2)] - want).abs() < 1e-15);
        f.turn(f64::NAN, 1.0);
        assert!((f.state()[2] - wrap(3.5)).abs() < 1e-12);
    }
}
