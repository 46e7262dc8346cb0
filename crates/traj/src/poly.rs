//! Piecewise degree-7 polynomials in x, y, z and yaw, and sampling them.

use crate::flat::{FlatState, Model, Sample};
use nalgebra::SimdValue;
use simba::simd::WideF64x4;

/// Coefficients per segment: 8 (degree 7).
pub const N_COEFF: usize = 8;
/// Axes: x, y, z (world ENU `[m]`) and yaw (`[rad]`, ENU: 0 = east, CCW positive).
pub const N_AXES: usize = 4;

/// `FALLING[r][k]` = k!/(k−r)! (0 for k < r): the factor of τ^(k−r) in the r-th derivative.
pub const FALLING: [[f64; N_COEFF]; N_COEFF] = falling();

const fn falling() -> [[f64; N_COEFF]; N_COEFF] {
    let mut f = [[0.0; N_COEFF]; N_COEFF];
    let mut r = 0;
    while r < N_COEFF {
        let mut k = r;
        while k < N_COEFF {
            let mut p = 1.0;
            let mut i = 0;
            while i < r {
                p *= (k - i) as f64;
                i += 1;
            }
            f[r][k] = p;
            k += 1;
        }
        r += 1;
    }
    f
}

/// Derivatives 0..=`R` of `Σ c_k τ^k` at `tau`.
#[inline]
pub fn derivatives<const R: usize>(c: &[f64; N_COEFF], tau: f64) -> [f64; R] {
    let mut pw = [1.0; N_COEFF];
    for k in 1..N_COEFF {
        pw[k] = pw[k - 1] * tau;
    }
    let mut out = [0.0; R];
    for (r, o) in out.iter_mut().enumerate() {
        let mut s = 0.0;
        for k in r..N_COEFF {
            s += FALLING[r][k] * c[k] * pw[k - r];
        }
        *o = s;
    }
    out
}

/// Horner's rule on the first `n` coefficients of `c` at `tau`.
#[inline]
fn horner(c: &[f64; N_COEFF], n: usize, tau: f64) -> f64 {
    let mut s = c[n - 1];
    for k in (0..n - 1).rev() {
        s = s * tau + c[k];
    }
    s
}

/// One segment prepared for the motor-force checks: the specific-thrust polynomial
/// `t(τ) = a + g e_z + (c/m) v` per axis with its first two derivatives, and the yaw's
/// derivatives, each evaluated by Horner's rule (position is never needed).
#[derive(Debug, Clone)]
pub struct ForceEval {
    t: [[[f64; N_COEFF]; 3]; 3],
    yaw: [[f64; N_COEFF]; 3],
    constant_yaw: Option<(f64, f64)>,
}

impl ForceEval {
    /// Prepares segment `c` for a vehicle with drag per mass `k` `[1/s]`.
    pub fn new(c: &[[f64; N_COEFF]; N_AXES], k: f64) -> ForceEval {
        let mut t = [[[0.0; N_COEFF]; 3]; 3];
        for ax in 0..3 {
            // t = p'' + k p' (+ g on z): coefficients in τ.
            let mut base = [0.0; N_COEFF];
            for i in 0..N_COEFF {
                let acc = if i + 2 < N_COEFF {
                    FALLING[2][i + 2] * c[ax][i + 2]
                } else {
                    0.0
                };
                let vel = if i + 1 < N_COEFF {
                    FALLING[1][i + 1] * c[ax][i + 1]
                } else {
                    0.0
                };
                base[i] = acc + k * vel;
            }
            if ax == 2 {
                base[0] += crate::GRAVITY;
            }
            for r in 0..3 {
                for i in r..N_COEFF {
                    t[ax][r][i - r] = FALLING[r][i] * base[i];
                }
            }
        }
        let mut yaw = [[0.0; N_COEFF]; 3];
        for r in 0..3 {
            for i in r..N_COEFF {
                yaw[r][i - r] = FALLING[r][i] * c[3][i];
            }
        }
        let constant_yaw = c[3][1..]
            .iter()
            .all(|&x| x == 0.0)
            .then(|| c[3][0].sin_cos());
        ForceEval {
            t,
            yaw,
            constant_yaw,
        }
    }

    /// `[t, ṫ, ẗ]`, `[ψ̇, ψ̈]` and `(sin ψ, cos ψ)` at local time `tau`.
    #[inline]
    pub fn at(&self, tau: f64) -> ([[f64; 3]; 3], [f64; 2], (f64, f64)) {
        let h = horner;
        // t has degree 6 (velocity): 7 − r coefficients in its r-th derivative.
        let n = |r: usize| N_COEFF - 1 - r;
        let tv = |r: usize| {
            [
                h(&self.t[0][r], n(r), tau),
                h(&self.t[1][r], n(r), tau),
                h(&self.t[2][r], n(r), tau),
            ]
        };
        let t = [tv(0), tv(1), tv(2)];
        match self.constant_yaw {
            Some(sc) => (t, [0.0, 0.0], sc),
            None => (
                t,
                [
                    h(&self.yaw[1], N_COEFF - 1, tau),
                    h(&self.yaw[2], N_COEFF - 2, tau),
                ],
                h(&self.yaw[0], N_COEFF, tau).sin_cos(),
            ),
        }
    }
}

impl ForceEval {
    /// [`ForceEval::at`] for four instants at once, as SIMD lanes.
    #[inline(always)]
    pub fn at_x4(
        &self,
        tau: [f64; 4],
    ) -> (
        [nalgebra::Vector3<WideF64x4>; 3],
        [WideF64x4; 2],
        (WideF64x4, WideF64x4),
    ) {
        let x = WideF64x4::from(tau);
        let h = |c: &[f64; N_COEFF], n: usize| {
            let mut s = WideF64x4::splat(c[n - 1]);
            for k in (0..n - 1).rev() {
                s = s * x + WideF64x4::splat(c[k]);
            }
            s
        };
        let n = |r: usize| N_COEFF - 1 - r;
        let tv = |r: usize| {
            nalgebra::Vector3::new(
                h(&self.t[0][r], n(r)),
                h(&self.t[1][r], n(r)),
                h(&self.t[2][r], n(r)),
            )
        };
        let t = [tv(0), tv(1), tv(2)];
        match self.constant_yaw {
            Some((sy, cy)) => (
                t,
                [WideF64x4::splat(0.0), WideF64x4::splat(0.0)],
                (WideF64x4::splat(sy), WideF64x4::splat(cy)),
            ),
            None => {
                let yaw = h(&self.yaw[0], N_COEFF);
                let sc: [(f64, f64); 4] = std::array::from_fn(|l| yaw.extract(l).sin_cos());
                (
                    t,
                    [h(&self.yaw[1], N_COEFF - 1), h(&self.yaw[2], N_COEFF - 2)],
                    (
                        WideF64x4::from(sc.map(|v| v.0)),
                        WideF64x4::from(sc.map(|v| v.1)),
                    ),
                )
            }
        }
    }
}

/// A trajectory: consecutive segments, each a polynomial per axis in the time since the
/// segment began.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Segment durations `[s]`.
    pub durations: Vec<f64>,
    /// `coeffs[segment][axis][k]`: coefficient of τ^k, τ `[s]` since the segment's start;
    /// axes x, y, z `[m]` (world ENU) and yaw `[rad]`.
    pub coeffs: Vec<[[f64; N_COEFF]; N_AXES]>,
}

impl Trajectory {
    /// Total duration `[s]`.
    pub fn duration(&self) -> f64 {
        self.durations.iter().sum()
    }

    /// Number of segments.
    pub fn segments(&self) -> usize {
        self.durations.len()
    }

    /// Start time of each segment and the end, `[s]` (`segments() + 1` entries).
    pub fn knot_times(&self) -> Vec<f64> {
        let mut t = vec![0.0];
        for d in &self.durations {
            t.push(t.last().copied().unwrap_or(0.0) + d);
        }
        t
    }

    /// The segment and local time for `t` (clamped to the trajectory).
    pub fn locate(&self, t: f64) -> (usize, f64) {
        let t = if t.is_nan() { 0.0 } else { t.max(0.0) };
        let mut start = 0.0;
        for (i, d) in self.durations.iter().enumerate() {
            if t < start + d || i + 1 == self.durations.len() {
                return (i, (t - start).min(*d));
            }
            start += d;
        }
        (0, 0.0)
    }

    /// Derivatives 0..=`R` of every axis of segment `i` at local time `tau`.
    #[inline]
    pub fn segment_derivatives<const R: usize>(&self, i: usize, tau: f64) -> [[f64; R]; N_AXES] {
        let c = &self.coeffs[i];
        [
            derivatives::<R>(&c[0], tau),
            derivatives::<R>(&c[1], tau),
            derivatives::<R>(&c[2], tau),
            derivatives::<R>(&c[3], tau),
        ]
    }

    /// The sample at segment `i`, local time `tau`.
    pub fn sample_segment(&self, i: usize, tau: f64, t: f64) -> Sample {
        let d = self.segment_derivatives::<5>(i, tau);
        let v = |r: usize| [d[0][r], d[1][r], d[2][r]];
        Sample {
            t,
            position: v(0),
            velocity: v(1),
            acceleration: v(2),
            jerk: v(3),
            snap: v(4),
            yaw: d[3][0],
            yaw_rate: d[3][1],
            yaw_acceleration: d[3][2],
        }
    }

    /// The sample at `t` `[s]` (clamped to `[0, duration]`).
    pub fn sample(&self, t: f64) -> Sample {
        let (i, tau) = self.locate(t);
        let tc = if t.is_nan() {
            0.0
        } else {
            t.clamp(0.0, self.duration())
        };
        self.sample_segment(i, tau, tc)
    }

    /// The sample at `t` with the flatness feed-forward (attitude, body rates, thrust, motor
    /// forces); `None` where the thrust vanishes (free fall: the attitude is undefined).
    pub fn sample_flat(&self, model: &Model, t: f64) -> (Sample, Option<FlatState>) {
        let s = self.sample(t);
        let f = model.flat_state(&s);
        (s, f)
    }

    /// The same trajectory starting `offset` seconds later along itself: the remainder from
    /// `offset` on, re-based to start at 0 (segments before it dropped).
    pub fn remainder(&self, offset: f64) -> Trajectory {
        let (i, tau) = self.locate(offset);
        let mut durations = vec![self.durations[i] - tau];
        let mut coeffs = vec![shift(&self.coeffs[i], tau)];
        durations.extend_from_slice(&self.durations[i + 1..]);
        coeffs.extend_from_slice(&self.coeffs[i + 1..]);
        Trajectory { durations, coeffs }
    }
}

/// The coefficients of `p(τ + a)` for each axis (Taylor shift).
fn shift(c: &[[f64; N_COEFF]; N_AXES], a: f64) -> [[f64; N_COEFF]; N_AXES] {
    let mut out = [[0.0; N_COEFF]; N_AXES];
    for (ax, o) in out.iter_mut().enumerate() {
        let d = derivatives::<N_COEFF>(&c[ax], a);
        for r in 0..N_COEFF {
            o[r] = d[r] / FALLING[r][r];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivatives_match_the_expanded_polynomial() {
        let c = [1.0, -2.0, 0.5, 3.0, -1.0, 0.25, 0.1, -0.05];
        let t = 0.7_f64;
        let p: f64 = (0..8).map(|k| c[k] * t.powi(k as i32)).sum();
        let dp: f64 = (1..8).map(|k| k as f64 * c[k] * t.powi(k as i32 - 1)).sum();
        let d = derivatives::<2>(&c, t);
        assert!((d[0] - p).abs() < 1e-12 && (d[1] - dp).abs() < 1e-12);
        // The 7th derivative is 7! c7.
        let d = derivatives::<8>(&c, t);
        assert!((d[7] - 5040.0 * c[7]).abs() < 1e-9);
    }

    #[test]
    fn remainder_is_the_same_curve() {
        let c = [[1.0, -2.0, 0.5, 3.0, -1.0, 0.25, 0.1, -0.05]; 4];
        let tr = Trajectory {
            durations: vec![1.0, 2.0],
            coeffs: vec![c, c],
        };
        let r = tr.remainder(0.4);
        for t in [0.0, 0.3, 0.59, 1.2, 2.5] {
            let a = tr.sample(t + 0.4);
            let b = r.sample(t);
            for k in 0..3 {
                assert!((a.position[k] - b.position[k]).abs() < 1e-9, "{t}");
                assert!((a.snap[k] - b.snap[k]).abs() < 1e-7, "{t}");
            }
        }
    }
}
