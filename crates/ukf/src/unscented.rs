//! The scaled unscented transform and the UKF.
//!
//! Sigma points (van der Merwe's scaled set, 2n + 1 of them) for a mean `x` and covariance `P`
//! of dimension `n`: `λ = α² (n + κ) − n`, `χ₀ = x`, `χᵢ = x + [√((n + λ) P)]ᵢ` and
//! `χₙ₊ᵢ = x − [√((n + λ) P)]ᵢ` for `i = 1..n`, where `[√A]ᵢ` is column `i` of the lower
//! Cholesky factor of `A`. Weights: `Wm₀ = λ / (n + λ)`, `Wc₀ = Wm₀ + 1 − α² + β`,
//! `Wmᵢ = Wcᵢ = 1 / (2 (n + λ))`. (The seed paper's equations 24–26 are garbled; these are the
//! standard ones, as in filterpy's `MerweScaledSigmaPoints`.)
//!
//! Angles: a state or measurement component listed as an angle is averaged as the direction of
//! the weighted sum of unit vectors (`atan2(Σ w sin, Σ w cos)`) and its residuals are wrapped
//! to `[−π, π)`.

use nalgebra::{DMatrix, DVector};

/// What can go wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UkfError {
    /// A covariance that should be positive definite is not (Cholesky failed).
    #[error(
        "{what} is not positive definite (smallest eigenvalue {min_eigenvalue:e}); \
         `repair_covariance` projects it back (symmetrise, clamp eigenvalues)"
    )]
    NotPositiveDefinite {
        /// Which matrix.
        what: &'static str,
        /// Its smallest eigenvalue.
        min_eigenvalue: f64,
    },
    /// Dimensions do not agree.
    #[error("dimension mismatch: {0}")]
    Dimension(String),
    /// A NaN or infinite value entered the filter.
    #[error("non-finite {0}")]
    NonFinite(&'static str),
}

/// Wraps an angle to `[−π, π)` `[rad]`.
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI
}

/// The documented repair of a covariance that lost positive definiteness (round-off, or a
/// bad update): symmetrise, then clamp every eigenvalue to at least `floor` (the nearest
/// symmetric matrix with that spectrum bound, in the Frobenius norm).
pub fn repair_covariance(p: &DMatrix<f64>, floor: f64) -> DMatrix<f64> {
    let s = (p + p.transpose()) * 0.5;
    let e = s.symmetric_eigen();
    let d = e.eigenvalues.map(|v| v.max(floor));
    &e.eigenvectors * DMatrix::from_diagonal(&d) * e.eigenvectors.transpose()
}

/// Lower Cholesky factor of `scale · a`; the error reports `a`'s smallest eigenvalue.
fn cholesky(a: &DMatrix<f64>, scale: f64, what: &'static str) -> Result<DMatrix<f64>, UkfError> {
    match (a * scale).cholesky() {
        Some(c) => Ok(c.l()),
        None => {
            let s = (a + a.transpose()) * 0.5;
            let min = s.symmetric_eigenvalues().min();
            Err(UkfError::NotPositiveDefinite {
                what,
                min_eigenvalue: min,
            })
        }
    }
}

/// Van der Merwe's scaled sigma points.
#[derive(Debug, Clone, PartialEq)]
pub struct MerweScaled {
    /// State dimension.
    pub n: usize,
    /// Spread `α` (small, e.g. 1e-3 … 1).
    pub alpha: f64,
    /// Prior knowledge of the distribution `β` (2 is optimal for a Gaussian).
    pub beta: f64,
    /// Secondary scaling `κ` (often 0 or 3 − n).
    pub kappa: f64,
}

impl MerweScaled {
    /// The set for dimension `n`.
    pub fn new(n: usize, alpha: f64, beta: f64, kappa: f64) -> MerweScaled {
        MerweScaled {
            n,
            alpha,
            beta,
            kappa,
        }
    }
    /// `λ = α² (n + κ) − n`.
    pub fn lambda(&self) -> f64 {
        self.alpha * self.alpha * (self.n as f64 + self.kappa) - self.n as f64
    }
    /// Number of points, `2n + 1`.
    pub fn count(&self) -> usize {
        2 * self.n + 1
    }
    /// Mean weights `Wm` and covariance weights `Wc`.
    pub fn weights(&self) -> (DVector<f64>, DVector<f64>) {
        let n = self.n as f64;
        let l = self.lambda();
        let c = 0.5 / (n + l);
        let mut wm = DVector::from_element(self.count(), c);
        let mut wc = wm.clone();
        wm[0] = l / (n + l);
        wc[0] = l / (n + l) + (1.0 - self.alpha * self.alpha + self.beta);
        (wm, wc)
    }
    /// The points, one per row (`(2n + 1) × n`).
    pub fn points(&self, x: &DVector<f64>, p: &DMatrix<f64>) -> Result<DMatrix<f64>, UkfError> {
        if x.len() != self.n || p.nrows() != self.n || p.ncols() != self.n {
            return Err(UkfError::Dimension(format!(
                "sigma points of dimension {} for a mean of {} and a {}×{} covariance",
                self.n,
                x.len(),
                p.nrows(),
                p.ncols()
            )));
        }
        if !x.iter().chain(p.iter()).all(|v| v.is_finite()) {
            return Err(UkfError::NonFinite("mean or covariance"));
        }
        let l = cholesky(p, self.n as f64 + self.lambda(), "the covariance")?;
        let mut s = DMatrix::zeros(self.count(), self.n);
        s.row_mut(0).copy_from(&x.transpose());
        for i in 0..self.n {
            let col = l.column(i);
            s.row_mut(i + 1).copy_from(&(x + col).transpose());
            s.row_mut(self.n + i + 1).copy_from(&(x - col).transpose());
        }
        Ok(s)
    }
}

/// Weighted mean of row vectors, circular for the listed angle components.
pub fn weighted_mean(points: &DMatrix<f64>, w: &DVector<f64>, angles: &[usize]) -> DVector<f64> {
    let mut m = points.transpose() * w;
    for &a in angles {
        let (mut s, mut c) = (0.0, 0.0);
        for (i, wi) in w.iter().enumerate() {
            s += wi * points[(i, a)].sin();
            c += wi * points[(i, a)].cos();
        }
        m[a] = s.atan2(c);
    }
    m
}

/// `a − b` with the listed angle components wrapped.
pub fn residual(a: &DVector<f64>, b: &DVector<f64>, angles: &[usize]) -> DVector<f64> {
    let mut d = a - b;
    for &i in angles {
        d[i] = wrap_angle(d[i]);
    }
    d
}

/// The unscented transform of propagated points: mean and covariance (plus `noise`).
pub fn unscented_transform(
    points: &DMatrix<f64>,
    wm: &DVector<f64>,
    wc: &DVector<f64>,
    noise: &DMatrix<f64>,
    angles: &[usize],
) -> (DVector<f64>, DMatrix<f64>) {
    let m = weighted_mean(points, wm, angles);
    let mut p = noise.clone();
    for i in 0..points.nrows() {
        let d = residual(&points.row(i).transpose(), &m, angles);
        p += &d * d.transpose() * wc[i];
    }
    (m, p)
}

/// Which sigma points the measurement update maps through `h`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum UpdatePoints {
    /// Drawn afresh from the prior `(x, P)`, process noise included (the additive-noise UKF of
    /// Wan & van der Merwe, and filterpy's, which redraws `sigmas_f` after predict): exact for
    /// linear models.
    #[default]
    Redraw,
    /// The points `predict` propagated through the process model, reused: one Cholesky fewer,
    /// but the process noise `Q` then reaches neither `S` nor `Pxz`, and for a nonlinear
    /// process the points carry its higher moments (sometimes wanted, rarely).
    Propagated,
}

/// An unscented Kalman filter with additive process and measurement noise.
#[derive(Debug, Clone)]
pub struct Ukf {
    /// State mean.
    pub x: DVector<f64>,
    /// State covariance.
    pub p: DMatrix<f64>,
    /// Process noise (added after the transform).
    pub q: DMatrix<f64>,
    /// Measurement noise.
    pub r: DMatrix<f64>,
    /// The sigma-point set.
    pub points: MerweScaled,
    /// Angle components of the state.
    pub state_angles: Vec<usize>,
    /// Angle components of the measurement.
    pub measurement_angles: Vec<usize>,
    /// Which points the update uses.
    pub update_points: UpdatePoints,
    /// The sigma points after the last predict, one per row.
    pub sigmas_f: DMatrix<f64>,
    /// Predicted measurement of the last update.
    pub z_pred: DVector<f64>,
    /// Innovation covariance of the last update.
    pub s: DMatrix<f64>,
    /// Gain of the last update.
    pub k: DMatrix<f64>,
}

impl Ukf {
    /// A filter of state dimension `n` and measurement dimension `m`.
    pub fn new(n: usize, m: usize, points: MerweScaled) -> Ukf {
        Ukf {
            x: DVector::zeros(n),
            p: DMatrix::identity(n, n),
            q: DMatrix::zeros(n, n),
            r: DMatrix::identity(m, m),
            sigmas_f: DMatrix::zeros(points.count(), n),
            points,
            state_angles: Vec::new(),
            measurement_angles: Vec::new(),
            update_points: UpdatePoints::default(),
            z_pred: DVector::zeros(m),
            s: DMatrix::zeros(m, m),
            k: DMatrix::zeros(n, m),
        }
    }

    /// Propagates the sigma points through `f` and forms the prior.
    pub fn predict(&mut self, f: impl Fn(&DVector<f64>) -> DVector<f64>) -> Result<(), UkfError> {
        let s = self.points.points(&self.x, &self.p)?;
        let n = self.x.len();
        let mut out = DMatrix::zeros(s.nrows(), n);
        for i in 0..s.nrows() {
            let y = f(&s.row(i).transpose());
            if y.len() != n {
                return Err(UkfError::Dimension(format!(
                    "process model returned {} values for a state of {n}",
                    y.len()
                )));
            }
            out.row_mut(i).copy_from(&y.transpose());
        }
        let (wm, wc) = self.points.weights();
        let (x, p) = unscented_transform(&out, &wm, &wc, &self.q, &self.state_angles);
        self.x = x;
        self.p = p;
        self.sigmas_f = out;
        Ok(())
    }

    /// Fuses measurement `z` with model `h` (applied to the sigma points of
    /// [`Self::update_points`]).
    pub fn update(
        &mut self,
        z: &DVector<f64>,
        h: impl Fn(&DVector<f64>) -> DVector<f64>,
    ) -> Result<(), UkfError> {
        if !z.iter().all(|v| v.is_finite()) {
            return Err(UkfError::NonFinite("measurement"));
        }
        let m = z.len();
        let points = match self.update_points {
            UpdatePoints::Redraw => self.points.points(&self.x, &self.p)?,
            UpdatePoints::Propagated => self.sigmas_f.clone(),
        };
        let rows = points.nrows();
        let mut zs = DMatrix::zeros(rows, m);
        for i in 0..rows {
            let y = h(&points.row(i).transpose());
            if y.len() != m {
                return Err(UkfError::Dimension(format!(
                    "measurement model returned {} values for a measurement of {m}",
                    y.len()
                )));
            }
            zs.row_mut(i).copy_from(&y.transpose());
        }
        let (wm, wc) = self.points.weights();
        let (zp, s) = unscented_transform(&zs, &wm, &wc, &self.r, &self.measurement_angles);
        let mut pxz = DMatrix::zeros(self.x.len(), m);
        for i in 0..rows {
            let dx = residual(&points.row(i).transpose(), &self.x, &self.state_angles);
            let dz = residual(&zs.row(i).transpose(), &zp, &self.measurement_angles);
            pxz += dx * dz.transpose() * wc[i];
        }
        let s_inv = s
            .clone()
            .cholesky()
            .ok_or(UkfError::NotPositiveDefinite {
                what: "the innovation covariance",
                min_eigenvalue: ((&s + s.transpose()) * 0.5).symmetric_eigenvalues().min(),
            })?
            .inverse();
        let k = &pxz * s_inv;
        let y = residual(z, &zp, &self.measurement_angles);
        self.x = &self.x + &k * y;
        for &a in &self.state_angles {
            self.x[a] = wrap_angle(self.x[a]);
        }
        self.p = &self.p - &k * &s * k.transpose();
        self.z_pred = zp;
        self.s = s;
        self.k = k;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_problem_matches_the_kalman_filter() {
        // For a linear model the UT is exact: compare with the closed-form KF step.
        let mut f = Ukf::new(2, 1, MerweScaled::new(2, 0.5, 2.0, 1.0));
        f.x = DVector::from_vec(vec![1.0, 2.0]);
        f.p = DMatrix::from_row_slice(2, 2, &[2.0, 0.3, 0.3, 1.0]);
        f.q = DMatrix::from_row_slice(2, 2, &[0.1, 0.0, 0.0, 0.2]);
        f.r = DMatrix::from_element(1, 1, 0.5);
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 1.0]);
        let hm = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        let (x0, p0) = (f.x.clone(), f.p.clone());
        f.predict(|x| &a * x).unwrap();
        f.update(&DVector::from_vec(vec![1.7]), |x| &hm * x)
            .unwrap();
        let xp = &a * x0;
        let pp = &a * p0 * a.transpose() + &f.q;
        let s = &hm * &pp * hm.transpose() + &f.r;
        let k = &pp * hm.transpose() * s.clone().try_inverse().unwrap();
        let x = &xp + &k * (DVector::from_vec(vec![1.7]) - &hm * &xp);
        let p = &pp - &k * s * k.transpose();
        assert!((&f.x - &x).amax() < 1e-12, "{} vs {}", f.x, x);
        assert!((&f.p - &p).amax() < 1e-12, "{} vs {}", f.p, p);
    }

    #[test]
    fn both_update_schemes_agree_for_a_linear_model_without_process_noise() {
        let run = |mode| {
            let mut f = Ukf::new(2, 1, MerweScaled::new(2, 0.5, 2.0, 0.0));
            f.update_points = mode;
            f.x = DVector::from_vec(vec![0.3, 1.0]);
            f.p = DMatrix::from_row_slice(2, 2, &[0.5, 0.1, 0.1, 0.4]);
            f.predict(|x| DVector::from_vec(vec![x[0] + 0.1 * x[1], x[1]]))
                .unwrap();
            f.update(&DVector::from_vec(vec![0.9]), |x| {
                DVector::from_vec(vec![x[0] + 2.0 * x[1]])
            })
            .unwrap();
            (f.x, f.p)
        };
        let (a, b) = (run(UpdatePoints::Redraw), run(UpdatePoints::Propagated));
        assert!((&a.0 - &b.0).amax() < 1e-12 && (&a.1 - &b.1).amax() < 1e-12);
    }

    #[test]
    fn weights_sum_to_one_and_match_the_formulas() {
        let sp = MerweScaled::new(4, 0.1, 2.0, -1.0);
        let (wm, wc) = sp.weights();
        assert!((wm.sum() - 1.0).abs() < 1e-9);
        let l = 0.01 * 3.0 - 4.0;
        assert!((wm[0] - l / (4.0 + l)).abs() < 1e-12);
        assert!((wc[0] - (l / (4.0 + l) + 1.0 - 0.01 + 2.0)).abs() < 1e-12);
        assert!((wm[3] - 1.0 / (2.0 * (4.0 + l))).abs() < 1e-12);
    }

    #[test]
    fn a_covariance_that_is_not_positive_definite_is_an_error_and_can_be_repaired() {
        let sp = MerweScaled::new(2, 1.0, 2.0, 0.0);
        let x = DVector::zeros(2);
        let bad = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        let e = sp.points(&x, &bad).unwrap_err();
        assert!(
            matches!(e, UkfError::NotPositiveDefinite { min_eigenvalue, .. } if (min_eigenvalue + 1.0).abs() < 1e-9),
            "{e}"
        );
        let fixed = repair_covariance(&bad, 1e-9);
        assert!(sp.points(&x, &fixed).is_ok());
        // A healthy covariance is unchanged by the repair.
        let good = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 1.0]);
        assert!((repair_covariance(&good, 1e-9) - &good).amax() < 1e-12);
        let nan = DMatrix::from_element(2, 2, f64::NAN);
        assert!(matches!(sp.points(&x, &nan), Err(UkfError::NonFinite(_))));
    }

    #[test]
    fn angles_average_across_the_wrap() {
        let pts = DMatrix::from_row_slice(2, 1, &[3.1, -3.1]);
        let w = DVector::from_vec(vec![0.5, 0.5]);
        let m = weighted_mean(&pts, &w, &[0]);
        assert!((m[0].abs() - std::f64::consts::PI).abs() < 1e-9, "{}", m[0]);
        let r = residual(
            &DVector::from_vec(vec![3.1]),
            &DVector::from_vec(vec![-3.1]),
            &[0],
        );
        assert!((r[0] - (6.2 - std::f64::consts::TAU)).abs() < 1e-12);
        assert!((wrap_angle(std::f64::consts::PI) + std::f64::consts::PI).abs() < 1e-12);
    }
}
