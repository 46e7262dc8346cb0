//! The renderer's per-pixel rays.
//!
//! The lens model is inverted as [`camera::Intrinsics::undistort`] does but in `f32` and with a
//! fixed number of steps: a radial polynomial fitted per camera ([`Lens::fit`]) gives the first
//! guess and [`NEWTON_STEPS`] Newton steps on the full radial-tangential model finish it.
//! [`Lens::ray`] does it on the CPU: its rays fill the texture the shader reads per pixel (on
//! lavapipe a texel fetch is a gather, cheaper than computing the ray there, while a
//! storage-buffer read is a loop over the lanes through the stack: the storage table the
//! shader read before cost 4.5 ms of a 21 ms `down` frame). The shader's `lens_ray` is the same
//! arithmetic, for sub-pixel rays (motion blur). [`Lens::fit`] checks [`Lens::ray`] at every
//! pixel against the `f64` model and refuses a camera where it is off by more than
//! [`MAX_REPROJECTION_PX`], so a lens the two steps cannot invert is an error at start-up,
//! never a silently wrong picture.

use camera::Intrinsics;

/// Newton steps after the polynomial guess (the shader's `NEWTON_STEPS`).
pub const NEWTON_STEPS: usize = 2;

/// Largest distance `[px]` between a pixel centre and the projection (by the `f64` model) of
/// the ray [`Lens::ray`] gives for it, over every pixel of a camera.
pub const MAX_REPROJECTION_PX: f64 = 0.01;

/// One camera's lens as the shader computes it: intrinsics, distortion and the inverse guess.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lens {
    /// `fx, fy, cx, cy` `[px]`.
    pub intrinsics: [f32; 4],
    /// `k1, k2, p1, p2, k3` `[-]`.
    pub distortion: [f32; 5],
    /// Undistorted radius over distorted radius ≈ `1 + a1 rd² + a2 rd⁴ + a3 rd⁶ + a4 rd⁸` `[-]`.
    pub inverse: [f32; 4],
    /// Vignetting: blend toward cos⁴ of the angle off the axis `[-]`.
    pub vignetting: f32,
}

/// What the shader needs of one pixel's ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelRay {
    /// Undistorted normalised coordinates `(x, y)` of the pixel centre (the ray `(x, y, 1)`,
    /// camera optical frame) `[-]`.
    pub n: [f32; 2],
    /// `d(x, y) / du`: the ray's change per pixel across `[1/px]`.
    pub du: [f32; 2],
    /// `d(x, y) / dv` `[1/px]`.
    pub dv: [f32; 2],
    /// Angular size of the pixel `[rad]`: the geometric mean of the ray's angular rate along
    /// `u` and `v`.
    pub alpha: f32,
    /// Vignetting factor `[-]`.
    pub vignetting: f32,
}

/// Why a camera's lens cannot be rendered.
#[derive(Debug, Clone, PartialEq)]
pub enum LensError {
    /// The `f64` model has no inverse at this pixel.
    NotInvertible {
        /// Pixel column `[px]`.
        u: u32,
        /// Pixel row `[px]`.
        v: u32,
    },
    /// The renderer's inverse misses the model by `error_px` at this pixel.
    Inaccurate {
        /// Pixel column `[px]`.
        u: u32,
        /// Pixel row `[px]`.
        v: u32,
        /// Distance between the pixel and its ray's projection `[px]`.
        error_px: f64,
    },
}

impl std::fmt::Display for LensError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LensError::NotInvertible { u, v } => {
                write!(f, "the distortion cannot be inverted at pixel ({u}, {v})")
            }
            LensError::Inaccurate { u, v, error_px } => write!(
                f,
                "the renderer's {NEWTON_STEPS}-step inverse of the distortion is off by \
                 {error_px:.4} px at pixel ({u}, {v}) (at most {MAX_REPROJECTION_PX} px): \
                 the distortion is too strong for it"
            ),
        }
    }
}

impl Lens {
    /// The lens of `k`, its inverse guess fitted over the image, checked at every pixel.
    /// Also returns the half-angle of the cone holding every ray of the image `[rad]`.
    pub fn fit(k: &Intrinsics, vignetting: f32) -> Result<(Lens, f64), LensError> {
        let [k1, k2, p1, p2, k3] = k.distortion;
        // The largest undistorted radius the image needs (its corners), with a margin.
        let mut half_angle: f64 = 0.0;
        let mut r_max: f64 = 0.0;
        let (w, h) = (k.width as f64, k.height as f64);
        for (u, v) in [
            (-0.5, -0.5),
            (w - 0.5, -0.5),
            (-0.5, h - 0.5),
            (w - 0.5, h - 0.5),
        ] {
            let r = k.pixel_ray(u, v).ok_or(LensError::NotInvertible {
                u: u as u32,
                v: v as u32,
            })?;
            let rr = (r.x * r.x + r.y * r.y).sqrt();
            r_max = r_max.max(rr);
            half_angle = half_angle.max(rr.atan());
        }
        // Least squares of ru / rd − 1 on rd², rd⁴, rd⁶, rd⁸ over the radial model.
        let n = 400;
        let mut a = nalgebra::DMatrix::<f64>::zeros(n, 4);
        let mut b = nalgebra::DVector::<f64>::zeros(n);
        for i in 0..n {
            let ru = 1.05 * r_max * (i as f64 + 0.5) / n as f64;
            let r2 = ru * ru;
            let rd = ru * (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)));
            let d2 = rd * rd;
            for j in 0..4 {
                a[(i, j)] = d2.powi(j as i32 + 1);
            }
            b[i] = if rd.abs() > 1e-12 { ru / rd - 1.0 } else { 0.0 };
        }
        let coef = a
            .svd(true, true)
            .solve(&b, 1e-14)
            .unwrap_or_else(|_| nalgebra::DVector::zeros(4));
        let lens = Lens {
            intrinsics: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
            distortion: [k1 as f32, k2 as f32, p1 as f32, p2 as f32, k3 as f32],
            inverse: [
                coef[0] as f32,
                coef[1] as f32,
                coef[2] as f32,
                coef[3] as f32,
            ],
            vignetting,
        };
        for v in 0..k.height {
            for u in 0..k.width {
                let r = lens.ray(u, v);
                let (x, y) = (r.n[0] as f64, r.n[1] as f64);
                if !(x.is_finite() && y.is_finite()) {
                    return Err(LensError::NotInvertible { u, v });
                }
                let (xd, yd) = k.distort(x, y);
                let e = (k.fx * xd + k.cx - u as f64).hypot(k.fy * yd + k.cy - v as f64);
                if e.is_nan() || e > MAX_REPROJECTION_PX {
                    return Err(LensError::Inaccurate { u, v, error_px: e });
                }
                half_angle = half_angle.max((x * x + y * y).sqrt().atan());
            }
        }
        Ok((lens, half_angle))
    }

    /// The ray of pixel `(u, v)`, computed as `camera.wgsl`'s `lens_ray` computes it.
    pub fn ray(&self, u: u32, v: u32) -> PixelRay {
        let [fx, fy, cx, cy] = self.intrinsics;
        let [k1, k2, p1, p2, k3] = self.distortion;
        let [a1, a2, a3, a4] = self.inverse;
        let xd = (u as f32 - cx) / fx;
        let yd = (v as f32 - cy) / fy;
        let d2 = xd * xd + yd * yd;
        let s = 1.0 + d2 * (a1 + d2 * (a2 + d2 * (a3 + d2 * a4)));
        let (mut x, mut y) = (xd * s, yd * s);
        let mut jac = [1.0f32, 0.0, 0.0, 1.0];
        for _ in 0..NEWTON_STEPS {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let dr = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3);
            let ex = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd;
            let ey = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd;
            let ja = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x;
            let jb = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y;
            let jd = radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x;
            let det = ja * jd - jb * jb;
            x -= (jd * ex - jb * ey) / det;
            y -= (ja * ey - jb * ex) / det;
            jac = [ja, jb, jb, jd];
        }
        // d(x, y)/d(xd, yd) is the inverse of the last Jacobian.
        let [ja, jb, _, jd] = jac;
        let det = ja * jd - jb * jb;
        let du = [jd / det / fx, -jb / det / fx];
        let dv = [-jb / det / fy, ja / det / fy];
        let q = x * x + y * y + 1.0;
        let rate = |m: [f32; 2]| {
            let dot = x * m[0] + y * m[1];
            ((m[0] * m[0] + m[1] * m[1]) - dot * dot / q)
                .max(0.0)
                .sqrt()
                / q.sqrt()
        };
        let cos4 = 1.0 / (q * q);
        PixelRay {
            n: [x, y],
            du,
            dv,
            alpha: (rate(du) * rate(dv)).sqrt(),
            vignetting: 1.0 + self.vignetting * (cos4 - 1.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn down() -> Intrinsics {
        Intrinsics {
            width: 640,
            height: 480,
            fx: 357.0,
            fy: 357.0,
            cx: 319.5,
            cy: 239.5,
            distortion: [-0.28, 0.074, 0.0002, 0.00002, 0.0],
        }
    }

    #[test]
    fn rays_match_the_f64_model_at_every_pixel() {
        let k = down();
        let (lens, half) = Lens::fit(&k, 0.35).unwrap();
        // The same check Lens::fit makes, here with the error reported: the f64 Newton inverse
        // of the camera crate is the independent reference.
        let mut worst: f64 = 0.0;
        for v in (0..k.height).step_by(7) {
            for u in (0..k.width).step_by(5) {
                let r = lens.ray(u, v);
                let reference = k.pixel_ray(u as f64, v as f64).unwrap();
                let e = ((r.n[0] as f64 - reference.x).hypot(r.n[1] as f64 - reference.y)) * k.fx;
                worst = worst.max(e);
            }
        }
        assert!(worst < 0.005, "worst {worst} px");
        assert!(half > 0.9 && half < 1.2, "half-angle {half}");
    }

    #[test]
    fn pixel_size_and_vignetting_match_finite_differences() {
        let k = down();
        let (lens, _) = Lens::fit(&k, 0.35).unwrap();
        let angle = |a: nalgebra::Vector3<f64>, b: nalgebra::Vector3<f64>| {
            a.normalize().dot(&b.normalize()).clamp(-1.0, 1.0).acos()
        };
        for (u, v) in [(320, 240), (10, 10), (600, 50), (100, 400), (630, 470)] {
            let r = lens.ray(u, v);
            let ray = |du: f64, dv: f64| k.pixel_ray(u as f64 + du, v as f64 + dv).unwrap();
            let au = angle(ray(-1.0, 0.0), ray(1.0, 0.0)) / 2.0;
            let av = angle(ray(0.0, -1.0), ray(0.0, 1.0)) / 2.0;
            let alpha = (au * av).sqrt();
            assert!(
                ((r.alpha as f64) / alpha - 1.0).abs() < 1e-3,
                "({u}, {v}): {} against {alpha}",
                r.alpha
            );
            let du = (ray(1.0, 0.0) - ray(-1.0, 0.0)) / 2.0;
            assert!((r.du[0] as f64 - du.x).abs() < 1e-5 && (r.du[1] as f64 - du.y).abs() < 1e-5);
            let c = ray(0.0, 0.0);
            let cos = 1.0 / c.norm();
            let vig = 1.0 + 0.35 * (cos.powi(4) - 1.0);
            assert!((r.vignetting as f64 - vig).abs() < 1e-5);
        }
    }

    #[test]
    fn a_pinhole_is_exact_and_a_wild_lens_is_refused() {
        let mut k = down();
        k.distortion = [0.0; 5];
        let (lens, _) = Lens::fit(&k, 0.0).unwrap();
        assert_eq!(lens.inverse, [0.0; 4]);
        let r = lens.ray(0, 0);
        assert!((r.n[0] + 319.5 / 357.0).abs() < 1e-6);
        // Distortion this strong folds inside the image: refused with the pixel named.
        k.distortion = [-0.9, 0.0, 0.0, 0.0, 0.0];
        let e = Lens::fit(&k, 0.0).unwrap_err();
        assert!(e.to_string().contains("pixel"), "{e}");
    }
}
