//! A target robot's motion as the tracker predicts it, and the prediction over a horizon as a
//! Gaussian mixture that branches where the firmware does (issue 6, first part).
//!
//! State `[x, y, heading, phase]`: position world ENU `[m]`, heading ENU `[rad]`, and the phase
//! of the shared 20 s timer `[s]` (time since the last reversal started, in [0, 20)). The mean
//! motion follows the firmware: drive straight at 0.33 m/s; at every multiple of 20 s spin
//! clockwise in place at ±0.165 m/s wheel speed for 2.456 s (180°). The 5 s noise segments
//! (wheel offsets uniform in −32..+31 mm/s for 850 ms, zero mean) enter as heading diffusion.
//!
//! The map from the initial state to the state a horizon later is continuous but has kinks in
//! the phase (where a spin starts or ends exactly at the beginning or the end of the horizon),
//! so a single unscented transform across a kink blends two motions. [`TargetModel::predict`]
//! splits the phase distribution at those points into truncated pieces (each conditioned
//! exactly, the other states shifted through their correlation with the phase), transforms
//! each piece with the UT, and prunes pieces below a weight floor: at most
//! [`MAX_COMPONENTS`] components.
//!
//! Not yet: bumps and top touches as branches and events, robot-robot contacts, the first
//! 20 s of a game (no reversal has run then, the model assumes one did).

use crate::unscented::{MerweScaled, unscented_transform, wrap_angle};
use nalgebra::{DMatrix, DVector};

/// Components kept per prediction.
pub const MAX_COMPONENTS: usize = 6;

/// A Gaussian over the target state.
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussian {
    /// Mean `[x, y, heading, phase]`.
    pub mean: DVector<f64>,
    /// Covariance.
    pub cov: DMatrix<f64>,
}

/// A weighted sum of Gaussians.
#[derive(Debug, Clone, PartialEq)]
pub struct Mixture {
    /// `(weight, component)`, weights summing to 1.
    pub components: Vec<(f64, Gaussian)>,
}

impl Mixture {
    /// The mixture's mean; the heading is the circular mean of the mixture of wrapped
    /// normals (each component's resultant shortened by `exp(−σ²/2)`).
    pub fn mean(&self) -> DVector<f64> {
        let mut m = DVector::zeros(4);
        let (mut hs, mut hc) = (0.0, 0.0);
        for (w, g) in &self.components {
            m += &g.mean * *w;
            let r = (-0.5 * g.cov[(2, 2)]).exp();
            hs += w * r * g.mean[2].sin();
            hc += w * r * g.mean[2].cos();
        }
        m[2] = hs.atan2(hc);
        m
    }
    /// The mixture's covariance about [`Self::mean`].
    pub fn covariance(&self) -> DMatrix<f64> {
        let m = self.mean();
        let mut p = DMatrix::zeros(4, 4);
        for (w, g) in &self.components {
            let mut d = &g.mean - &m;
            d[2] = wrap_angle(d[2]);
            p += (&g.cov + &d * d.transpose()) * *w;
        }
        p
    }
}

/// The target's firmware as the tracker models it.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetModel {
    /// Cruise speed `[m/s]`.
    pub speed: f64,
    /// Yaw rate while spinning (clockwise) `[rad/s]`.
    pub spin_rate: f64,
    /// Reversal period `[s]`.
    pub period: f64,
    /// Reversal spin duration `[s]`.
    pub spin: f64,
    /// Heading diffusion from the noise segments `[rad²/s]`.
    pub heading_diffusion: f64,
    /// Position diffusion (wheel slip, contacts not modelled) `[m²/s]`.
    pub position_diffusion: f64,
    /// Phase diffusion (clock drift) `[s²/s]`.
    pub phase_diffusion: f64,
    /// Components lighter than this are dropped `[-]`.
    pub weight_floor: f64,
}

impl TargetModel {
    /// The competition firmware (`../shared/design.md`): 330 mm/s, 2456 ms spins at
    /// ±165 mm/s on a 0.258 m wheel base every 20 s. Heading diffusion: one noise segment per
    /// 5 s turns the heading by `2 o t / b` with `o` uniform on −32..+31 mm/s (σ 18.5 mm/s),
    /// `t` = 0.85 s, `b` = 0.258 m: σ 0.122 rad per 5 s, 0.0030 rad²/s.
    pub fn firmware() -> TargetModel {
        let sigma_o = ((64.0f64 * 64.0 - 1.0) / 12.0).sqrt() * 1e-3;
        let per_segment = 2.0 * sigma_o * 0.85 / 0.258;
        TargetModel {
            speed: 0.330,
            spin_rate: 2.0 * 0.165 / 0.258,
            period: 20.0,
            spin: 2.456,
            heading_diffusion: per_segment * per_segment / 5.0,
            position_diffusion: 1e-4,
            phase_diffusion: 1e-6,
            weight_floor: 1e-3,
        }
    }

    /// The mean motion of `[x, y, heading, phase]` over `dt` `[s]`, exactly piecewise.
    pub fn propagate(&self, s: &DVector<f64>, dt: f64) -> DVector<f64> {
        let (mut x, mut y, mut h) = (s[0], s[1], s[2]);
        let mut ph = s[3].rem_euclid(self.period);
        let mut t = dt;
        while t > 1e-12 {
            if ph < self.spin {
                let d = (self.spin - ph).min(t);
                h -= self.spin_rate * d;
                ph += d;
                t -= d;
            } else {
                let d = (self.period - ph).min(t);
                x += self.speed * d * h.cos();
                y += self.speed * d * h.sin();
                ph += d;
                t -= d;
                if ph >= self.period - 1e-12 {
                    ph -= self.period;
                }
            }
        }
        DVector::from_vec(vec![x, y, wrap_angle(h), ph])
    }

    /// The kinks of `propagate(·, dt)` in the initial phase that lie in `[lo, hi]`.
    fn kinks(&self, dt: f64, lo: f64, hi: f64) -> Vec<f64> {
        let mut out = Vec::new();
        for c in [0.0, self.spin, -dt, self.spin - dt] {
            let k0 = ((lo - c) / self.period).floor() as i64;
            let k1 = ((hi - c) / self.period).ceil() as i64;
            for k in k0..=k1 {
                let b = c + k as f64 * self.period;
                if b > lo && b < hi {
                    out.push(b);
                }
            }
        }
        out.sort_by(f64::total_cmp);
        out.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        out
    }

    /// The state distribution `horizon` `[s]` ahead of `prior`, as a mixture split at the
    /// firmware's branch points (see the module notes).
    pub fn predict(&self, prior: &Gaussian, horizon: f64) -> Mixture {
        self.predict_pieces(prior, horizon, true)
    }

    /// The same with one unscented transform across every branch point: the naive baseline
    /// the mixture is measured against.
    pub fn predict_single(&self, prior: &Gaussian, horizon: f64) -> Mixture {
        self.predict_pieces(prior, horizon, false)
    }

    fn predict_pieces(&self, prior: &Gaussian, horizon: f64, split: bool) -> Mixture {
        let mu = prior.mean[3];
        let var = prior.cov[(3, 3)].max(1e-12);
        let sd = var.sqrt();
        let (lo, hi) = (mu - 6.0 * sd, mu + 6.0 * sd);
        let mut edges = vec![lo];
        if split {
            edges.extend(self.kinks(horizon, lo, hi));
        }
        edges.push(hi);
        let q = DMatrix::from_diagonal(&DVector::from_vec(vec![
            self.position_diffusion * horizon,
            self.position_diffusion * horizon,
            self.heading_diffusion * horizon,
            self.phase_diffusion * horizon,
        ]));
        let sp = MerweScaled::new(4, 0.5, 2.0, 0.0);
        let (wm, wc) = sp.weights();
        let mut comps = Vec::new();
        for w in edges.windows(2) {
            let (a, b) = ((w[0] - mu) / sd, (w[1] - mu) / sd);
            let mass = phi(b) - phi(a);
            if mass < self.weight_floor {
                continue;
            }
            // Truncated normal on [a, b] (standardised): mean and variance.
            let (pa, pb) = (pdf(a), pdf(b));
            let m1 = (pa - pb) / mass;
            let v1 = 1.0 + (a * pa - b * pb) / mass - m1 * m1;
            let (ph_mean, ph_var) = (mu + sd * m1, var * v1.max(1e-9));
            // Condition the joint Gaussian on the phase piece: the other states move along
            // their regression on the phase.
            let k = prior.cov.column(3) / var;
            let mean = &prior.mean + &k * (ph_mean - mu);
            let cov = &prior.cov - &k * k.transpose() * (var - ph_var);
            let cov = (&cov + cov.transpose()) * 0.5;
            let Ok(points) = sp.points(&mean, &cov) else {
                continue;
            };
            let mut out = DMatrix::zeros(points.nrows(), 4);
            for i in 0..points.nrows() {
                let y = self.propagate(&points.row(i).transpose(), horizon);
                out.row_mut(i).copy_from(&y.transpose());
            }
            // Keep the phase unwrapped relative to this piece's mean (it is a clock, not an
            // angle on the circle the UT should average).
            let centre = self.propagate(&mean, horizon)[3];
            for i in 0..out.nrows() {
                let d = out[(i, 3)] - centre;
                out[(i, 3)] = centre + d - self.period * (d / self.period).round();
            }
            let (m, p) = unscented_transform(&out, &wm, &wc, &q, &[2]);
            comps.push((mass, Gaussian { mean: m, cov: p }));
        }
        comps.sort_by(|x, y| y.0.total_cmp(&x.0));
        comps.truncate(MAX_COMPONENTS);
        let total: f64 = comps.iter().map(|c| c.0).sum();
        for c in &mut comps {
            c.0 /= total;
        }
        Mixture { components: comps }
    }
}

fn pdf(x: f64) -> f64 {
    (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

/// Standard normal CDF (Abramowitz–Stegun 7.1.26 on erf, |error| < 1.5e-7).
pub(crate) fn phi(x: f64) -> f64 {
    let z = x.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * z);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-z * z).exp();
    if x >= 0.0 {
        0.5 * (1.0 + erf)
    } else {
        0.5 * (1.0 - erf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn propagate_drives_spins_and_drives_back() {
        let m = TargetModel::firmware();
        // 1 s before a reversal, heading east: 1 s east, the 180° spin, then west.
        let s = DVector::from_vec(vec![10.0, 10.0, 0.0, 19.0]);
        let e = m.propagate(&s, 1.0 + m.spin + 2.0);
        // The firmware's spin is 3.1414 rad, not quite π.
        assert!((e[0] - (10.0 + 0.33 - 0.66)).abs() < 1e-6, "{e}");
        assert!((e[2].abs() - std::f64::consts::PI).abs() < 1e-3, "{e}");
        assert!((e[3] - (m.spin + 2.0)).abs() < 1e-9);
    }

    #[test]
    fn normal_cdf_is_accurate() {
        assert!((phi(0.0) - 0.5).abs() < 1e-7);
        assert!((phi(1.96) - 0.975_002_1).abs() < 2e-7);
        assert!((phi(-1.0) - 0.158_655_25).abs() < 2e-7);
    }
}
