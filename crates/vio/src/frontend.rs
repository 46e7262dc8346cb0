//! The front end: corners on the `down` camera and their alignment in each new frame.
//!
//! - [`GrayImage`]: an owned mono8 image with bilinear sampling, and its half-size level
//!   ([`GrayImage::half`]) for detection.
//! - [`detect`]: Shi–Tomasi corners (the smaller eigenvalue of the structure tensor) on the
//!   half-size level, the best one per cell of a grid over the image, only in cells without a
//!   tracked feature. On this floor they are the grid's nodes, line ends cut by the image
//!   edge, and the floor's grain.
//! - [`Template`]: a feature's patch as its first frame (the anchor) saw it, `PATCH` pixels
//!   square. [`align`] finds it in a new frame as SVO's feature alignment does: the anchor
//!   patch is warped by the affine map the floor's homography predicts between the anchor and
//!   the new view (rotation, scale and shear from the pose change), then Gauss–Newton over
//!   the 2-D position and a brightness offset (exposure varies frame to frame). Aligning
//!   against the anchor patch rather than the previous frame keeps the pixel error from
//!   accumulating along the track.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

/// Side of the anchor patch kept per feature `[px]` (warps up to about 2× fit).
pub const PATCH: usize = 24;
/// Half side of the aligned window `[px]` (a 9 × 9 window).
pub const HALF: i32 = 4;

/// An owned 8-bit grey image.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    /// Width `[px]`.
    pub width: usize,
    /// Height `[px]`.
    pub height: usize,
    /// Row-major pixels, `width` per row.
    pub data: Vec<u8>,
}

impl GrayImage {
    /// Copies a frame (`stride` bytes per row) into an image; `None` if the buffer is short.
    pub fn from_frame(width: usize, height: usize, stride: usize, pixels: &[u8]) -> Option<Self> {
        if width == 0
            || height == 0
            || stride < width
            || pixels.len() < stride * (height - 1) + width
        {
            return None;
        }
        let mut data = Vec::with_capacity(width * height);
        for r in 0..height {
            data.extend_from_slice(&pixels[r * stride..r * stride + width]);
        }
        Some(GrayImage {
            width,
            height,
            data,
        })
    }

    /// The pixel at integer `(x, y)` (no bounds check beyond the slice's).
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        f32::from(self.data[y * self.width + x])
    }

    /// Bilinear sample at `(x, y)` `[px]` (pixel centres at integers); `None` outside.
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> Option<f32> {
        if !(x >= 0.0 && y >= 0.0) {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        if x0 + 1 >= self.width || y0 + 1 >= self.height {
            return None;
        }
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let i = y0 * self.width + x0;
        let d = &self.data;
        let a = f32::from(d[i]);
        let b = f32::from(d[i + 1]);
        let c = f32::from(d[i + self.width]);
        let e = f32::from(d[i + self.width + 1]);
        Some((a + (b - a) * fx) * (1.0 - fy) + (c + (e - c) * fx) * fy)
    }

    /// The half-size level: each pixel the mean of a 2 × 2 block.
    pub fn half(&self) -> GrayImage {
        let (w, h) = (self.width / 2, self.height / 2);
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            let r0 = &self.data[2 * y * self.width..];
            let r1 = &self.data[(2 * y + 1) * self.width..];
            for x in 0..w {
                let s = u16::from(r0[2 * x])
                    + u16::from(r0[2 * x + 1])
                    + u16::from(r1[2 * x])
                    + u16::from(r1[2 * x + 1]);
                data.push(((s + 2) / 4) as u8);
            }
        }
        GrayImage {
            width: w,
            height: h,
            data,
        }
    }
}

/// Detection settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectConfig {
    /// Grid of cells over the image (columns, rows); at most one corner per cell `[-]`.
    pub cells: (usize, usize),
    /// Distance from the image border `[px]` (full size).
    pub margin: usize,
    /// Smallest Shi–Tomasi score (smaller eigenvalue of the 5 × 5 structure tensor of the
    /// half-size level, per pixel, `[DN²]`).
    pub min_score: f32,
}

/// Shi–Tomasi corners on `half` (the half-size level), one per free cell: `occupied[cell]`
/// marks cells that already hold a feature. Returns full-size pixel positions and scores.
pub fn detect(half: &GrayImage, cfg: &DetectConfig, occupied: &[bool]) -> Vec<([f32; 2], f32)> {
    let (cols, rows) = cfg.cells;
    let (w, h) = (half.width, half.height);
    let m = (cfg.margin / 2).max(3);
    let mut best: Vec<Option<([f32; 2], f32)>> = vec![None; cols * rows];
    if w <= 2 * m || h <= 2 * m {
        return Vec::new();
    }
    // Gradients on a stride-2 lattice of the half level (every other pixel): corners of the
    // floor's 2 cm grain and the grid's nodes span several pixels there.
    let step = 2;
    for y in (m..h - m).step_by(step) {
        for x in (m..w - m).step_by(step) {
            let cell = (x * 2 * cols / (2 * w)).min(cols - 1)
                + cols * (y * 2 * rows / (2 * h)).min(rows - 1);
            if occupied.get(cell).copied().unwrap_or(false) {
                continue;
            }
            let (mut sxx, mut syy, mut sxy) = (0f32, 0f32, 0f32);
            for dy in -2i32..=2 {
                let yy = (y as i32 + dy) as usize;
                for dx in -2i32..=2 {
                    let xx = (x as i32 + dx) as usize;
                    let gx = half.at(xx + 1, yy) - half.at(xx - 1, yy);
                    let gy = half.at(xx, yy + 1) - half.at(xx, yy - 1);
                    sxx += gx * gx;
                    syy += gy * gy;
                    sxy += gx * gy;
                }
            }
            let tr = 0.5 * (sxx + syy);
            let det = sxx * syy - sxy * sxy;
            let score = (tr - (tr * tr - det).max(0.0).sqrt()) / 25.0;
            if score >= cfg.min_score && best[cell].is_none_or(|(_, s)| score > s) {
                best[cell] = Some(([2.0 * x as f32 + 0.5, 2.0 * y as f32 + 0.5], score));
            }
        }
    }
    best.into_iter().flatten().collect()
}

/// A feature's anchor patch: `PATCH × PATCH` pixels centred on the anchor position.
#[derive(Debug, Clone, PartialEq)]
pub struct Template {
    /// Pixels, row-major `[DN]`.
    pub pixels: Vec<f32>,
}

impl Template {
    /// The patch of `img` centred at `(x, y)` `[px]`; `None` if it is not all inside.
    pub fn grab(img: &GrayImage, x: f32, y: f32) -> Option<Template> {
        let c = (PATCH as f32 - 1.0) / 2.0;
        let mut pixels = Vec::with_capacity(PATCH * PATCH);
        for r in 0..PATCH {
            for q in 0..PATCH {
                pixels.push(img.sample(x + q as f32 - c, y + r as f32 - c)?);
            }
        }
        Some(Template { pixels })
    }

    /// Bilinear sample at offset `(dx, dy)` from the patch centre `[px]`.
    #[inline]
    fn sample(&self, dx: f32, dy: f32) -> Option<f32> {
        let c = (PATCH as f32 - 1.0) / 2.0;
        let (x, y) = (dx + c, dy + c);
        if !(x >= 0.0 && y >= 0.0) {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        if x0 + 1 >= PATCH || y0 + 1 >= PATCH {
            return None;
        }
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let i = y0 * PATCH + x0;
        let p = &self.pixels;
        Some(
            (p[i] + (p[i + 1] - p[i]) * fx) * (1.0 - fy)
                + (p[i + PATCH] + (p[i + PATCH + 1] - p[i + PATCH]) * fx) * fy,
        )
    }
}

/// The outcome of aligning a template in a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aligned {
    /// Position in the frame `[px]`.
    pub position: [f32; 2],
    /// RMS photometric residual after the fit `[DN]`.
    pub rms: f32,
    /// Smaller eigenvalue of the window's Gauss–Newton matrix over position, per pixel
    /// `[DN²/px²]` (texture: the inverse of the position's variance per unit noise).
    pub min_eig: f32,
}

/// Finds `t` in `img` near `guess` `[px]`, with `a` the affine map from offsets in the new
/// frame to offsets in the anchor patch (2 × 2). At most `iterations` Gauss–Newton steps;
/// `None` if the window leaves either image, the system is singular, or the position moved
/// more than `max_shift` `[px]` from the guess.
pub fn align(
    img: &GrayImage,
    t: &Template,
    a: &Matrix2<f32>,
    guess: [f32; 2],
    iterations: usize,
    max_shift: f32,
) -> Option<Aligned> {
    const W: usize = (2 * HALF + 1) as usize;
    // The warped template and its gradients (central differences on the warped samples).
    let mut tv = [0f32; W * W];
    let mut gx = [0f32; W * W];
    let mut gy = [0f32; W * W];
    let warp = |dx: f32, dy: f32| -> Option<f32> {
        let o = a * Vector2::new(dx, dy);
        t.sample(o.x, o.y)
    };
    for (r, dy) in (-HALF..=HALF).enumerate() {
        for (q, dx) in (-HALF..=HALF).enumerate() {
            let (dx, dy) = (dx as f32, dy as f32);
            let i = r * W + q;
            tv[i] = warp(dx, dy)?;
            gx[i] = 0.5 * (warp(dx + 1.0, dy)? - warp(dx - 1.0, dy)?);
            gy[i] = 0.5 * (warp(dx, dy + 1.0)? - warp(dx, dy - 1.0)?);
        }
    }
    // Inverse compositional: the Hessian over (x, y, offset) from the template's gradients.
    let mut h = Matrix3::<f32>::zeros();
    for i in 0..W * W {
        let j = Vector3::new(gx[i], gy[i], -1.0);
        h += j * j.transpose();
    }
    let hi = h.try_inverse()?;
    let n = (W * W) as f32;
    let hp = Matrix2::new(h[(0, 0)], h[(0, 1)], h[(1, 0)], h[(1, 1)]);
    let min_eig = hp.symmetric_eigenvalues().min() / n;
    let (mut u, mut v) = (guess[0], guess[1]);
    let mut offset = 0f32;
    let mut rms = f32::INFINITY;
    for _ in 0..iterations.max(1) {
        let mut b = Vector3::<f32>::zeros();
        let mut ss = 0f32;
        for (r, dy) in (-HALF..=HALF).enumerate() {
            for (q, dx) in (-HALF..=HALF).enumerate() {
                let i = r * W + q;
                let s = img.sample(u + dx as f32, v + dy as f32)?;
                let e = s - tv[i] - offset;
                ss += e * e;
                b += Vector3::new(gx[i], gy[i], -1.0) * e;
            }
        }
        rms = (ss / n).sqrt();
        let d = hi * b;
        // Inverse compositional for a translation: the template moves by d, so the window
        // moves by −d; the offset's step adds.
        u -= d.x;
        v -= d.y;
        offset -= d.z;
        if !(u.is_finite() && v.is_finite()) {
            return None;
        }
        if (u - guess[0]).hypot(v - guess[1]) > max_shift {
            return None;
        }
        if d.x * d.x + d.y * d.y < 1e-4 {
            break;
        }
    }
    Some(Aligned {
        position: [u, v],
        rms,
        min_eig,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth random texture (sum of sinusoids) with a few strong corners.
    fn texture(x: f32, y: f32) -> f32 {
        let mut s = 120.0;
        let waves = [
            (0.31, 0.17, 0.0, 18.0),
            (-0.23, 0.41, 1.3, 14.0),
            (0.52, -0.29, 2.1, 10.0),
            (0.11, 0.63, 0.7, 9.0),
            (0.71, 0.08, 2.9, 7.0),
        ];
        for (kx, ky, ph, amp) in waves {
            s += amp * (kx * x + ky * y + ph).sin();
        }
        s
    }

    fn image(w: usize, h: usize, f: impl Fn(f32, f32) -> f32) -> GrayImage {
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                data.push(f(x as f32, y as f32).round().clamp(0.0, 255.0) as u8);
            }
        }
        GrayImage {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn alignment_recovers_a_known_rotation_scale_and_shift_to_a_twentieth_of_a_pixel() {
        // The anchor view: texture at identity. The new view: the same floor rotated by 20°,
        // scaled by 1.15 and shifted; the offset brightens it by 6 DN.
        let anchor = image(160, 160, texture);
        let (ang, sc) = (20f32.to_radians(), 1.15f32);
        let rot = Matrix2::new(ang.cos(), -ang.sin(), ang.sin(), ang.cos()) * sc;
        let centre = Vector2::new(80.0f32, 80.0);
        let shift = Vector2::new(3.3f32, -2.6);
        // new = rot (anchor − centre) + centre + shift  ⇒  anchor = rot⁻¹ (new − centre − shift) + centre.
        let inv = rot.try_inverse().unwrap();
        let new = image(160, 160, |x, y| {
            let p = inv * (Vector2::new(x, y) - centre - shift) + centre;
            texture(p.x, p.y) + 6.0
        });
        let t = Template::grab(&anchor, 80.0, 80.0).unwrap();
        let truth = centre + shift;
        // A guess 1.5 px off, the warp from the true geometry.
        let got = align(&new, &t, &inv, [truth.x + 1.2, truth.y - 0.9], 30, 6.0).unwrap();
        let err = (Vector2::new(got.position[0], got.position[1]) - truth).norm();
        assert!(err < 0.05, "error {err} px, rms {}", got.rms);
        assert!(got.rms < 1.5, "rms {}", got.rms);
    }

    #[test]
    fn a_flat_patch_has_no_texture_and_no_alignment() {
        let flat = image(64, 64, |_, _| 100.0);
        let t = Template::grab(&flat, 32.0, 32.0).unwrap();
        assert!(align(&flat, &t, &Matrix2::identity(), [32.0, 32.0], 10, 5.0).is_none());
    }

    #[test]
    fn detection_finds_a_checkerboard_corner_in_its_cell_and_leaves_occupied_cells_alone() {
        // One corner of a checkerboard at (100, 60) in a 200 × 120 image.
        let img = image(200, 120, |x, y| {
            if (x < 100.0) ^ (y < 60.0) {
                200.0
            } else {
                50.0
            }
        });
        let half = img.half();
        let cfg = DetectConfig {
            cells: (1, 1),
            margin: 8,
            min_score: 10.0,
        };
        let got = detect(&half, &cfg, &[false]);
        assert_eq!(got.len(), 1);
        let ([x, y], _) = got[0];
        // The score is taken on a stride-2 lattice of the half-size level: 4 px steps.
        assert!(
            (x - 100.0).abs() <= 4.0 && (y - 60.0).abs() <= 4.0,
            "{x}, {y}"
        );
        assert!(detect(&half, &cfg, &[true]).is_empty());
    }

    #[test]
    fn frames_with_a_short_buffer_are_refused() {
        assert!(GrayImage::from_frame(10, 10, 10, &[0u8; 99]).is_none());
        assert!(GrayImage::from_frame(10, 10, 12, &[0u8; 118]).is_some());
        assert!(GrayImage::from_frame(10, 10, 8, &[0u8; 100]).is_none());
    }
}
