//! Stereo: rectification, block-matching disparity and the point cloud of the forward pair.
//!
//! - **Rectification** from the rig's calibration: a common rectified frame whose x axis runs
//!   along the baseline (left optical centre → right one) and whose z axis is the mean of the
//!   two optical axes, both eyes resampled (bilinear, one remap table per eye computed once in
//!   [`StereoMatcher::new`]) to one ideal pinhole: the left eye's `cx, cy`, its focal lengths
//!   scaled down so that the lens's full width stays in view ([`StereoConfig::fov`]). With the
//!   rig's identical mount rotations this is plain undistortion.
//! - **Prefilter**: a horizontal Sobel response clamped to ±[`StereoConfig::prefilter_cap`]
//!   (insensitive to the two eyes' different exposure gains).
//! - **Disparity**: sum of absolute differences over a square block, winner takes all over
//!   `0 .. max_disparity`, rejected where the block has too little texture or where the best
//!   cost is not unique (a cost more than one disparity away within
//!   [`StereoConfig::uniqueness`] of it); subpixel by a parabola through the three costs
//!   around the minimum.
//! - **Points**: triangulated in the rectified frame and rotated into the left camera's
//!   optical frame (x right, y down, z forward) `[m]`.
//!
//! All buffers live in the [`StereoMatcher`]: the per-frame path allocates nothing.

use crate::{Frame, VisionError};
use camera::{CameraModel, CameraPose};
use nalgebra::{Matrix3, Vector3};

/// How the disparity between integer steps is found from the costs `c₋, c₀, c₊` at the best
/// disparity and its two neighbours.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Subpixel {
    /// A parabola through the three costs.
    Parabola,
    /// Two lines of opposite slope through them (fits the V shape of SAD costs; less
    /// pulled toward whole pixels than the parabola).
    Equiangular,
}

/// Knobs of the matcher.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StereoConfig {
    /// Number of disparities searched, `0 .. max_disparity` `[px]` (a multiple of 16 in
    /// 16 ..= 256, less than half the image width). The nearest depth seen is `fx · b / D`:
    /// at `fov` = 1 (fx ≈ 352 px, b = 0.10 m) 80 reaches 0.44 m, 64 only 0.55 m (a pole in
    /// front of the body, 0.5 m from the camera, would be missed).
    pub max_disparity: usize,
    /// Side of the square matching block `[px]` (odd, 3 ..= 21).
    pub block: usize,
    /// Uniqueness margin `[-]` in [0, 1): a disparity is kept only when every cost more than
    /// one disparity away from the best exceeds the best cost × (1 + `uniqueness`).
    pub uniqueness: f32,
    /// Field of view kept by rectification `[-]` in [0, 1]: 0 keeps the left eye's focal
    /// lengths (the undistorted image is cropped: the barrel lens sees wider than its pinhole),
    /// 1 lowers them so that the raw image's full width (along the principal row) fits the
    /// rectified one; between, linearly. The principal point stays.
    pub fov: f32,
    /// Subpixel interpolation of the disparity.
    pub subpixel: Subpixel,
    /// Left-right consistency: a disparity is kept only when the right image's best match
    /// of its right pixel lies within one disparity of it (rejects occlusions and aliasing).
    pub left_right: bool,
    /// Speckle filter: disparities are kept only in regions (4-connected at `point_step`
    /// spacing, neighbours within one pixel of disparity) of at least this many samples `[-]`
    /// (0: off). Mismatches come in small blobs; a pole's edge is a long streak.
    pub min_region: usize,
    /// Clamp of the horizontal Sobel prefilter `[DN]` (1 ..= 63).
    pub prefilter_cap: u8,
    /// Least mean absolute prefilter response over the block `[DN per px]`: blocks with less
    /// texture (walls, the inside of a pole) get no disparity (≥ 0).
    pub min_texture: f32,
    /// Smallest disparity turned into a point `[px]` (> 0; farther points are too uncertain).
    pub min_disparity: f32,
    /// Points farther than this along the optical axis are dropped `[m]` (> 0).
    pub max_range: f32,
    /// Disparity is computed (and a point emitted) at every `point_step`-th pixel of every
    /// `point_step`-th row `[px]` (1 ..= 8; 1 = dense).
    pub point_step: usize,
    /// Match only the rows whose rays can reach the cluster's volume (heights `ground_cut ..
    /// max_height` within `max_range` of the camera, `ClusterConfig`), from the pose: above
    /// the poles, the rows over the horizon see nothing to cluster (the pipeline's choice;
    /// [`StereoMatcher::rows_seeing`]) `[-]`.
    pub crop_rows: bool,
    /// Rows added each side of that range (pose error, depth error at the volume's edge)
    /// `[px]` (≤ 480).
    pub crop_margin: usize,
}

impl Default for StereoConfig {
    fn default() -> Self {
        StereoConfig {
            max_disparity: 80,
            block: 11,
            uniqueness: 0.3,
            fov: 1.0,
            subpixel: Subpixel::Equiangular,
            left_right: true,
            min_region: 40,
            prefilter_cap: 31,
            min_texture: 6.0,
            min_disparity: 2.0,
            max_range: 12.0,
            point_step: 1,
            crop_rows: true,
            crop_margin: 12,
        }
    }
}

impl StereoConfig {
    /// Checks every field's range (the error names the field).
    pub fn validate(&self) -> Result<(), VisionError> {
        let bad = |s: String| Err(VisionError::Config(s));
        if !(16..=256).contains(&self.max_disparity) || !self.max_disparity.is_multiple_of(16) {
            return bad(format!(
                "stereo.max_disparity = {} must be a multiple of 16 in 16..=256",
                self.max_disparity
            ));
        }
        if !(3..=21).contains(&self.block) || self.block.is_multiple_of(2) {
            return bad(format!(
                "stereo.block = {} must be odd in 3..=21",
                self.block
            ));
        }
        if !(self.uniqueness.is_finite() && (0.0..1.0).contains(&self.uniqueness)) {
            return bad(format!(
                "stereo.uniqueness = {} must be in [0, 1)",
                self.uniqueness
            ));
        }
        if self.min_region > 1 << 20 {
            return bad(format!(
                "stereo.min_region = {} must be at most 2^20",
                self.min_region
            ));
        }
        if !(self.fov.is_finite() && (0.0..=1.0).contains(&self.fov)) {
            return bad(format!("stereo.fov = {} must be in [0, 1]", self.fov));
        }
        if !(1..=63).contains(&self.prefilter_cap) {
            return bad(format!(
                "stereo.prefilter_cap = {} must be in 1..=63",
                self.prefilter_cap
            ));
        }
        if !(self.min_texture.is_finite() && self.min_texture >= 0.0) {
            return bad(format!(
                "stereo.min_texture = {} must be finite, >= 0",
                self.min_texture
            ));
        }
        if !(self.min_disparity.is_finite() && self.min_disparity > 0.0) {
            return bad(format!(
                "stereo.min_disparity = {} must be finite, > 0",
                self.min_disparity
            ));
        }
        if !(self.max_range.is_finite() && self.max_range > 0.0) {
            return bad(format!(
                "stereo.max_range = {} must be finite, > 0",
                self.max_range
            ));
        }
        if self.crop_margin > 480 {
            return bad(format!(
                "stereo.crop_margin = {} must be at most 480 px",
                self.crop_margin
            ));
        }
        if !(1..=8).contains(&self.point_step) {
            return bad(format!(
                "stereo.point_step = {} must be in 1..=8",
                self.point_step
            ));
        }
        Ok(())
    }
}

/// One eye of the pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Eye {
    /// The left camera (the reference: disparities and points are in its terms).
    Left,
    /// The right camera.
    Right,
}

/// A rectified pixel's source in the raw image: the top-left neighbour and the bilinear
/// weights of the right and lower ones `[1/256]`; `x == u16::MAX` (in `new` only, then
/// (0, 0) with `valid` 0): outside the raw image.
#[derive(Debug, Clone, Copy)]
struct Tap {
    x: u16,
    y: u16,
    ax: u16,
    ay: u16,
}

/// The bilinear sample of `px` (stride `s`) at tap `t`, 0 unless `ok` is 1 (the scalar
/// remap's arithmetic). `t.y · s + t.x + s + 1` must lie in `px`.
#[inline]
fn tap_value(px: &[u8], s: usize, t: Tap, ok: u8) -> u8 {
    let i = t.y as usize * s + t.x as usize;
    let (p00, p01, p10, p11) = (
        px[i] as u32,
        px[i + 1] as u32,
        px[i + s] as u32,
        px[i + s + 1] as u32,
    );
    let (ax, ay) = (t.ax as u32, t.ay as u32);
    let top = p00 * (256 - ax) + p01 * ax;
    let bot = p10 * (256 - ax) + p11 * ax;
    ((top * (256 - ay) + bot * ay + 32768) >> 16) as u8 & (0u8.wrapping_sub(ok))
}

const NO_TAP: Tap = Tap {
    x: u16::MAX,
    y: 0,
    ax: 0,
    ay: 0,
};

/// The rectified geometry of the pair.
#[derive(Debug, Clone, Copy)]
struct Rectified {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    /// Baseline `[m]`.
    baseline: f64,
    /// Rotation rectified frame → each eye's optical frame.
    to_eye: [Matrix3<f64>; 2],
}

/// Rectification and block matching of one calibrated pair, with every buffer it needs.
#[derive(Debug)]
pub struct StereoMatcher {
    cfg: StereoConfig,
    width: usize,
    height: usize,
    left: CameraModel,
    right: CameraModel,
    rect: Rectified,
    /// Rotation rectified frame → left optical frame (f32, for the points).
    rect_to_left: [[f32; 3]; 3],
    taps: [Vec<Tap>; 2],
    /// Per eye and rectified pixel, the taps' weights as pairs of i16 for `madd`:
    /// `(256 − ax) | ax << 16`…
    tap_wx: [Vec<u32>; 2],
    /// …and `(256 − ay) | ay << 16`.
    tap_wy: [Vec<u32>; 2],
    /// Per eye and rectified pixel, the tap's offset `y · stride + x` in the raw frame, for
    /// the stride `tap_stride` (0: not built); 0 for the taps in `tap_edge`…
    tap_off: [Vec<u32>; 2],
    tap_stride: [usize; 2],
    /// …the pixels whose 4-byte reads at the tap would pass the frame's end (the raw image's
    /// bottom-right corner), done one by one.
    tap_edge: [Vec<u32>; 2],
    /// Rectified images `[DN]`, `width × height`.
    rectified: [Vec<u8>; 2],
    /// Whether each rectified pixel has a source (1) or not (0), per eye.
    valid: [Vec<u8>; 2],
    /// Prefiltered left image `[DN]` (`cap` = flat), `width × height`.
    filt_left: Vec<u8>,
    /// Prefiltered right image, each row reversed and padded by `max_disparity` flat pixels:
    /// `right[x − d]` is `rev[row · (width + D) + width − 1 − x + d]`.
    filt_right_rev: Vec<u8>,
    /// Box sums of |prefiltered − cap| per pixel (the texture measure) `[DN]`.
    texture: Vec<u32>,
    /// Horizontal box sums of the texture measure.
    tex_h: Vec<u32>,
    /// Running vertical sum of `tex_h`, one row.
    tex_run: Vec<u32>,
    /// Column sums of the SAD over the block's rows, `[x][d]`.
    colsum: Vec<i16>,
    /// Horizontal window sum (the block's SAD) for the current pixel, `[d]`.
    acc: Vec<i16>,
    /// 0 .. D.
    index: Vec<i16>,
    /// `max_disparity` zeros.
    zeros: Vec<u8>,
    /// One prefiltered row before its reversal, `[x]`.
    row_tmp: Vec<u8>,
    /// `acc` with the disparities past the image's left edge set to `i16::MAX`, `[d]`.
    masked: Vec<i16>,
    /// Per right pixel (reversed: `width − 1 − x`) of the current row: its best cost…
    rcost: Vec<i16>,
    /// …and the disparity giving it.
    rdisp: Vec<i16>,
    /// Per left pixel of the current row: the integer winner (−1: none).
    lbest: Vec<i16>,
    /// Disparity of the left rectified image `[px]` (NaN: none).
    disparity: Vec<f32>,
    /// Speckle filter: pixels already in a region.
    seen: Vec<bool>,
    /// Speckle filter by runs: each run of connected disparities in a row, `[y, x0, x1)`…
    runs: Vec<[u32; 3]>,
    /// …its union-find parent and, at roots, its region's size `[px]`…
    parent: Vec<u32>,
    rsize: Vec<u32>,
    /// Speckle filter: the region being grown.
    region: Vec<u32>,
    points: Vec<[f32; 3]>,
    /// Rows of the rectified images the last pair was matched over (`points_in_rows`).
    rows: std::ops::Range<usize>,
    /// The matching kernel in use (the widest the CPU has, or one asked for).
    kernel: Kernel,
}

/// The instruction set of the block matcher's kernels. Every kernel gives bit-identical
/// disparities (tested); they differ in speed only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// SSE2 on x86-64, portable code elsewhere.
    Portable,
    /// AVX2: 16 disparities a register.
    Avx2,
    /// AVX-512 (BW and VL): 32 disparities a register.
    Avx512,
}

impl Kernel {
    /// The widest kernel this CPU runs.
    pub fn best() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512bw")
                && std::arch::is_x86_feature_detected!("avx512vl")
                && std::arch::is_x86_feature_detected!("avx2")
            {
                return Kernel::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Kernel::Avx2;
            }
        }
        Kernel::Portable
    }

    /// Whether this CPU runs the kernel.
    pub fn supported(self) -> bool {
        match (self, Kernel::best()) {
            (Kernel::Portable, _) => true,
            (Kernel::Avx2, Kernel::Avx2 | Kernel::Avx512) => true,
            (Kernel::Avx512, Kernel::Avx512) => true,
            _ => false,
        }
    }

    /// Its name: `portable`, `avx2`, `avx512`.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Portable => "portable",
            Kernel::Avx2 => "avx2",
            Kernel::Avx512 => "avx512",
        }
    }
}

/// Where obstacles can be, for [`StereoMatcher::rows_seeing`]: a slab of heights within a
/// horizontal range of the camera (world ENU).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Volume {
    /// Lowest height of interest, world ENU z `[m]`.
    pub z_min: f64,
    /// Highest `[m]`.
    pub z_max: f64,
    /// Horizontal distance from the camera `[m]`.
    pub range: f64,
}

fn config_err(s: String) -> VisionError {
    VisionError::Config(s)
}

impl StereoMatcher {
    /// A matcher for the pair `left`, `right` (`camera::CameraModel` of `stereo_left` and
    /// `stereo_right`: intrinsics and mount); precomputes the rectification's remap tables.
    /// An error when the configuration is out of range or the two cameras do not form a
    /// horizontal pair of one image size.
    pub fn new(
        left: &CameraModel,
        right: &CameraModel,
        cfg: StereoConfig,
    ) -> Result<StereoMatcher, VisionError> {
        cfg.validate()?;
        let (kl, kr) = (&left.intrinsics, &right.intrinsics);
        if (kl.width, kl.height) != (kr.width, kr.height) {
            return Err(config_err(format!(
                "stereo: left is {}x{} px, right {}x{} px",
                kl.width, kl.height, kr.width, kr.height
            )));
        }
        let (w, h) = (kl.width as usize, kl.height as usize);
        if w >= u16::MAX as usize
            || h >= u16::MAX as usize
            || w < 2 * cfg.max_disparity
            || h < cfg.block + 2
        {
            return Err(config_err(format!(
                "stereo: image {w}x{h} px does not fit max_disparity = {} and block = {}",
                cfg.max_disparity, cfg.block
            )));
        }
        for (name, k) in [(&left.name, kl), (&right.name, kr)] {
            k.validate(name)
                .map_err(|e| config_err(format!("stereo: {e}")))?;
        }
        // The rectified frame, in body coordinates.
        let t = right.mount.position - left.mount.position;
        let baseline = t.norm();
        if !(baseline > 1e-3 && baseline.is_finite()) {
            return Err(config_err(format!(
                "stereo: baseline {baseline} m is too short"
            )));
        }
        let x = t / baseline;
        let zl = left.mount.rotation * Vector3::z();
        let zr = right.mount.rotation * Vector3::z();
        let zm = zl + zr;
        let y = zm.cross(&x);
        if zl.dot(&zr) < 0.9 || y.norm() < 0.5 * zm.norm() {
            return Err(config_err(
                "stereo: the optical axes must be nearly parallel and across the baseline".into(),
            ));
        }
        let y = y.normalize();
        let z = x.cross(&y);
        let rect_to_body = Matrix3::from_columns(&[x, y, z]);
        let to_eye = [
            left.mount.rotation.matrix().transpose() * rect_to_body,
            right.mount.rotation.matrix().transpose() * rect_to_body,
        ];
        // Focal length that fits the raw principal row's ends of both eyes.
        let mut fit = kl.fx;
        for (eye, k) in [kl, kr].into_iter().enumerate() {
            for u in [0.0, (w - 1) as f64] {
                let ray = k
                    .pixel_ray(u, k.cy)
                    .ok_or_else(|| config_err("stereo: lens not invertible".into()))?;
                let r = to_eye[eye].transpose() * ray;
                if r.z > 1e-6 {
                    let x = r.x / r.z;
                    let room = if x < 0.0 {
                        kl.cx
                    } else {
                        (w - 1) as f64 - kl.cx
                    };
                    fit = fit.min(room / x.abs().max(1e-9));
                }
            }
        }
        let fx = kl.fx + cfg.fov as f64 * (fit - kl.fx);
        let fy = fx * kl.fy / kl.fx;
        let rect = Rectified {
            fx,
            fy,
            cx: kl.cx,
            cy: kl.cy,
            baseline,
            to_eye,
        };
        let mut rect_to_left = [[0f32; 3]; 3];
        for (r, row) in rect_to_left.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = to_eye[0][(r, c)] as f32;
            }
        }
        let mut taps = [vec![NO_TAP; w * h], vec![NO_TAP; w * h]];
        for (eye, k) in [kl, kr].into_iter().enumerate() {
            for v in 0..h {
                for u in 0..w {
                    let ray = Vector3::new(
                        (u as f64 - rect.cx) / rect.fx,
                        (v as f64 - rect.cy) / rect.fy,
                        1.0,
                    );
                    let Some(p) = k.project(to_eye[eye] * ray) else {
                        continue;
                    };
                    let (sx, sy) = (p[0], p[1]);
                    if !(sx >= 0.0 && sy >= 0.0 && sx <= (w - 1) as f64 && sy <= (h - 1) as f64) {
                        continue;
                    }
                    // Keep the lower-right neighbour inside: at the last column or row, step
                    // back one with a full weight.
                    let (mut x0, mut y0) = (sx.floor() as usize, sy.floor() as usize);
                    let (mut ax, mut ay) = (sx - x0 as f64, sy - y0 as f64);
                    if x0 == w - 1 {
                        x0 -= 1;
                        ax = 1.0;
                    }
                    if y0 == h - 1 {
                        y0 -= 1;
                        ay = 1.0;
                    }
                    taps[eye][v * w + u] = Tap {
                        x: x0 as u16,
                        y: y0 as u16,
                        ax: (ax * 256.0).round() as u16,
                        ay: (ay * 256.0).round() as u16,
                    };
                }
            }
        }
        let d = cfg.max_disparity;
        let mut valid = [vec![0u8; w * h], vec![0u8; w * h]];
        for (t, v) in taps.iter_mut().zip(valid.iter_mut()) {
            for (t, v) in t.iter_mut().zip(v.iter_mut()) {
                if t.x == u16::MAX {
                    *t = Tap {
                        x: 0,
                        y: 0,
                        ax: 0,
                        ay: 0,
                    };
                } else {
                    *v = 1;
                }
            }
        }
        let weights = |eye: usize, y: bool| -> Vec<u32> {
            taps[eye]
                .iter()
                .map(|t| {
                    let a = if y { t.ay } else { t.ax } as u32;
                    (256 - a) | (a << 16)
                })
                .collect()
        };
        let (tap_wx, tap_wy) = (
            [weights(0, false), weights(1, false)],
            [weights(0, true), weights(1, true)],
        );
        Ok(StereoMatcher {
            cfg,
            width: w,
            height: h,
            left: left.clone(),
            right: right.clone(),
            rect,
            rect_to_left,
            tap_wx,
            tap_wy,
            tap_off: [Vec::new(), Vec::new()],
            tap_stride: [0, 0],
            tap_edge: [Vec::new(), Vec::new()],
            taps,
            rectified: [vec![0; w * h], vec![0; w * h]],
            valid,
            filt_left: vec![0; w * h],
            filt_right_rev: vec![0; (w + d) * h],
            texture: vec![0; w * h],
            tex_h: vec![0; w * h],
            tex_run: vec![0; w],
            colsum: vec![0; w * d],
            acc: vec![0; d],
            index: (0..d as i16).collect(),
            masked: vec![0; d],
            row_tmp: vec![0; w],
            zeros: vec![0; d],
            rcost: vec![i16::MAX; w + d],
            rdisp: vec![-1; w + d],
            lbest: vec![-1; w],
            disparity: vec![f32::NAN; w * h],
            seen: vec![false; w * h],
            region: Vec::with_capacity(w * h),
            runs: Vec::with_capacity(w * h / 8),
            parent: Vec::with_capacity(w * h / 8),
            rsize: Vec::with_capacity(w * h / 8),
            points: Vec::with_capacity(w * h / 4),
            rows: 0..h,
            kernel: Kernel::best(),
        })
    }

    /// The matching kernel in use ([`Kernel::best`] unless set).
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// Runs the matcher on `kernel` (for side-by-side benches; the disparities are the same);
    /// an error when this CPU lacks it.
    pub fn set_kernel(&mut self, kernel: Kernel) -> Result<(), VisionError> {
        if !kernel.supported() {
            return Err(config_err(format!(
                "stereo: this CPU has no {} kernel (best: {})",
                kernel.name(),
                Kernel::best().name()
            )));
        }
        self.kernel = kernel;
        Ok(())
    }

    /// The configuration.
    pub fn config(&self) -> &StereoConfig {
        &self.cfg
    }

    /// The rectified pinhole `(fx, fy, cx, cy)` `[px]` shared by both rectified images (the
    /// left eye's principal point; focal lengths per [`StereoConfig::fov`]).
    pub fn rectified_intrinsics(&self) -> (f64, f64, f64, f64) {
        (self.rect.fx, self.rect.fy, self.rect.cx, self.rect.cy)
    }

    /// The baseline, left optical centre to right `[m]`.
    pub fn baseline(&self) -> f64 {
        self.rect.baseline
    }

    /// Rotation from the rectified frame (x along the baseline, y down, z forward) to the
    /// left camera's optical frame `[-]`.
    pub fn rectified_to_left(&self) -> Matrix3<f64> {
        self.rect.to_eye[0]
    }

    /// Where a raw pixel of `eye` `[px]` lands in that eye's rectified image `[px]`; `None`
    /// outside the distortion model's invertible region.
    pub fn rectify_pixel(&self, eye: Eye, raw: [f64; 2]) -> Option<[f64; 2]> {
        let (k, i) = match eye {
            Eye::Left => (&self.left.intrinsics, 0),
            Eye::Right => (&self.right.intrinsics, 1),
        };
        let ray = k.pixel_ray(raw[0], raw[1])?;
        let r = self.rect.to_eye[i].transpose() * ray;
        if r.z <= 1e-9 {
            return None;
        }
        Some([
            self.rect.fx * r.x / r.z + self.rect.cx,
            self.rect.fy * r.y / r.z + self.rect.cy,
        ])
    }

    /// The last pair's rectified images (left, right), `width × height` `[DN]`.
    pub fn rectified(&self) -> (&[u8], &[u8]) {
        (&self.rectified[0], &self.rectified[1])
    }

    /// The last pair's disparity per pixel of the left rectified image `[px]` (NaN: none),
    /// `width × height`, row-major.
    pub fn disparity(&self) -> &[f32] {
        &self.disparity
    }

    /// The calibrated image size `(width, height)` `[px]`.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The rows of the last pair's disparity that were matched (the others are NaN).
    pub fn rows(&self) -> std::ops::Range<usize> {
        self.rows.clone()
    }

    /// The rows of the rectified images whose rays (from the left eye at `left_pose`, the
    /// camera pose in the world) can reach `volume`, widened by `margin` rows each way: the
    /// rows worth matching. Rows looking over everything (above the highest pole from a
    /// drone cruising over the poles) are left out. Tested at 33 points along each row (a
    /// row's rays form a plane fan; the margin covers what lies between them and pose error).
    /// An empty range when no row can.
    pub fn rows_seeing(
        &self,
        left_pose: &CameraPose,
        volume: Volume,
        margin: usize,
    ) -> std::ops::Range<usize> {
        let (w, h) = (self.width, self.height);
        let m = left_pose.rotation.matrix() * self.rect.to_eye[0];
        let c = left_pose.position;
        let reaches = |u: f64, v: f64| {
            let d = m * Vector3::new(
                (u - self.rect.cx) / self.rect.fx,
                (v - self.rect.cy) / self.rect.fy,
                1.0,
            );
            let dh = d.x.hypot(d.y);
            let t_far = if dh > 1e-12 {
                volume.range / dh
            } else {
                f64::INFINITY
            };
            let (lo, hi) = if d.z.abs() < 1e-12 {
                if c.z >= volume.z_min && c.z <= volume.z_max {
                    (0.0, f64::INFINITY)
                } else {
                    (1.0, 0.0)
                }
            } else {
                let (a, b) = ((volume.z_min - c.z) / d.z, (volume.z_max - c.z) / d.z);
                (a.min(b), a.max(b))
            };
            lo.max(0.0) <= hi.min(t_far)
        };
        const SAMPLES: usize = 33;
        let row_hit = |y: usize| {
            (0..SAMPLES)
                .any(|i| reaches((w - 1) as f64 * i as f64 / (SAMPLES - 1) as f64, y as f64))
        };
        let Some(first) = (0..h).find(|&y| row_hit(y)) else {
            return 0..0;
        };
        let last = (first..h).rev().find(|&y| row_hit(y)).unwrap_or(first);
        first.saturating_sub(margin)..(last + 1 + margin).min(h)
    }

    fn check(&self, f: &Frame<'_>) -> Result<(), VisionError> {
        if f.bpp != 1 {
            return Err(VisionError::Format {
                found: msgs::pixel_format::RGB8,
                expected: msgs::pixel_format::MONO8,
            });
        }
        if (f.width, f.height) != (self.width, self.height) {
            return Err(VisionError::Size {
                found: (f.width as u32, f.height as u32),
                expected: (self.width as u32, self.height as u32),
            });
        }
        if f.stride < f.width {
            return Err(VisionError::Stride {
                stride: f.stride as u32,
                width: f.width as u32,
                bpp: 1,
            });
        }
        let need = f.stride * (f.height - 1) + f.width;
        if f.pixels.len() < need {
            return Err(VisionError::Truncated {
                found: f.pixels.len(),
                expected: need,
            });
        }
        Ok(())
    }

    /// Disparity of a pair (both mono8, the calibrated size); returns the points in the LEFT
    /// camera's optical frame (x right, y down, z forward) `[m]`, valid until the next call.
    pub fn points(
        &mut self,
        left: &Frame<'_>,
        right: &Frame<'_>,
    ) -> Result<&[[f32; 3]], VisionError> {
        self.points_in_rows(left, right, 0..self.height)
    }

    /// [`StereoMatcher::points`] over the rectified rows `rows` alone (clamped to the image;
    /// see [`StereoMatcher::rows_seeing`]): the disparity of the other rows is NaN. Within
    /// `rows` the disparity equals the full frame's but for regions of the speckle filter cut
    /// by the range's ends.
    pub fn points_in_rows(
        &mut self,
        left: &Frame<'_>,
        right: &Frame<'_>,
        rows: std::ops::Range<usize>,
    ) -> Result<&[[f32; 3]], VisionError> {
        self.check(left)?;
        self.check(right)?;
        let r = self.cfg.block / 2;
        let h = self.height;
        // Rows of matching: the block's centre stays r rows inside the image.
        let (y0, y1) = (rows.start.max(r), rows.end.min(h - r));
        self.disparity.fill(f32::NAN);
        self.points.clear();
        if y0 >= y1 {
            self.rows = 0..0;
            return Ok(&self.points);
        }
        self.rows = y0..y1;
        // Prefiltered rows feeding the blocks, rectified rows feeding the prefilter (±1).
        let (f0, f1) = (y0 - r, y1 + r);
        let (g0, g1) = (f0.saturating_sub(1), (f1 + 1).min(h));
        self.remap(0, left, g0..g1);
        self.remap(1, right, g0..g1);
        self.prefilter(f0..f1);
        self.texture_sums(f0..f1);
        self.match_blocks(y0..y1);
        self.despeckle(y0..y1);
        self.triangulate(y0..y1);
        Ok(&self.points)
    }

    /// Rectifies `rows` of one eye (bilinear, from the calibration's taps): 16 pixels at a
    /// time with AVX2 gathers when the kernel has AVX2, one by one otherwise; the same bytes.
    fn remap(&mut self, eye: usize, f: &Frame<'_>, rows: std::ops::Range<usize>) {
        #[cfg(target_arch = "x86_64")]
        if matches!(self.kernel, Kernel::Avx2 | Kernel::Avx512) {
            self.build_offsets(eye, f.stride);
            // SAFETY: the kernel is one the CPU has, and both have AVX2.
            unsafe { self.remap_avx2(eye, f, rows) };
            return;
        }
        self.remap_scalar(eye, f, rows);
    }

    /// The taps' offsets for frames of stride `s` (kept until the stride changes).
    fn build_offsets(&mut self, eye: usize, s: usize) {
        if self.tap_stride[eye] == s {
            return;
        }
        let (w, h) = (self.width, self.height);
        // A frame holds at least s (h − 1) + w bytes; a gather reads 4 from an offset.
        let end = s * (h - 1) + w;
        self.tap_edge[eye].clear();
        self.tap_off[eye] = self.taps[eye]
            .iter()
            .enumerate()
            .map(|(i, t)| {
                let o = t.y as usize * s + t.x as usize;
                if o + s + 4 > end || o + s + 4 > u32::MAX as usize {
                    self.tap_edge[eye].push(i as u32);
                    0
                } else {
                    o as u32
                }
            })
            .collect();
        self.tap_stride[eye] = s;
    }

    /// [`Self::remap`] with AVX2: per 8 pixels two gathers of 4 bytes (the tap's row and the
    /// next), `madd` with the horizontal weights, the vertical blend in 32 bits.
    ///
    /// # Safety
    /// The CPU must support AVX2; `build_offsets(eye, f.stride)` done.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn remap_avx2(&mut self, eye: usize, f: &Frame<'_>, rows: std::ops::Range<usize>) {
        use std::arch::x86_64::*;
        let s = f.stride;
        let px = f.pixels;
        let (w, h) = (self.width, self.height);
        assert!(w >= 2 && h >= 2 && s >= w && px.len() >= s * (h - 1) + w);
        assert_eq!(self.tap_stride[eye], s);
        let span = rows.start * w..rows.end * w;
        let (off, wx, wy) = (&self.tap_off[eye], &self.tap_wx[eye], &self.tap_wy[eye]);
        let (valid, out) = (&self.valid[eye], &mut self.rectified[eye]);
        assert!(off.len() >= span.end && wx.len() >= span.end && wy.len() >= span.end);
        assert!(valid.len() >= span.end && out.len() >= span.end);
        let base0 = px.as_ptr() as *const i32;
        // SAFETY: s < px.len() (h ≥ 2).
        let base1 = unsafe { px.as_ptr().add(s) } as *const i32;
        let (m8, m16) = (_mm256_set1_epi32(0xFF), _mm256_set1_epi32(0xFF_0000));
        let (lo16, half) = (_mm256_set1_epi32(0xFFFF), _mm256_set1_epi32(32768));
        let mut i = span.start;
        while i + 16 <= span.end {
            let mut res = [_mm256_setzero_si256(); 2];
            for (k, r) in res.iter_mut().enumerate() {
                let j = i + 8 * k;
                // SAFETY: j + 8 ≤ span.end ≤ the tables' lengths (asserted); every offset o
                // has o + s + 4 ≤ s (h − 1) + w ≤ px.len() (`build_offsets`), so both
                // gathers read inside the frame.
                unsafe {
                    let o = _mm256_loadu_si256(off.as_ptr().add(j) as *const __m256i);
                    let g0 = _mm256_i32gather_epi32::<1>(base0, o);
                    let g1 = _mm256_i32gather_epi32::<1>(base1, o);
                    // (p00, p01) and (p10, p11) as i16 pairs.
                    let t0 = _mm256_or_si256(
                        _mm256_and_si256(g0, m8),
                        _mm256_and_si256(_mm256_slli_epi32::<8>(g0), m16),
                    );
                    let t1 = _mm256_or_si256(
                        _mm256_and_si256(g1, m8),
                        _mm256_and_si256(_mm256_slli_epi32::<8>(g1), m16),
                    );
                    let wxv = _mm256_loadu_si256(wx.as_ptr().add(j) as *const __m256i);
                    let top = _mm256_madd_epi16(t0, wxv);
                    let bot = _mm256_madd_epi16(t1, wxv);
                    let wyv = _mm256_loadu_si256(wy.as_ptr().add(j) as *const __m256i);
                    let (wy0, wy1) = (_mm256_and_si256(wyv, lo16), _mm256_srli_epi32::<16>(wyv));
                    let sum = _mm256_add_epi32(
                        _mm256_add_epi32(
                            _mm256_mullo_epi32(top, wy0),
                            _mm256_mullo_epi32(bot, wy1),
                        ),
                        half,
                    );
                    *r = _mm256_srli_epi32::<16>(sum);
                }
            }
            // 16 values ≤ 255 to bytes, in order.
            let p16 = _mm256_permute4x64_epi64::<0xD8>(_mm256_packus_epi32(res[0], res[1]));
            let p8 = _mm256_permute4x64_epi64::<0x08>(_mm256_packus_epi16(p16, p16));
            // SAFETY: i + 16 ≤ span.end ≤ valid.len(), out.len().
            unsafe {
                let v = _mm_loadu_si128(valid.as_ptr().add(i) as *const __m128i);
                let keep = _mm_sub_epi8(_mm_setzero_si128(), v);
                _mm_storeu_si128(
                    out.as_mut_ptr().add(i) as *mut __m128i,
                    _mm_and_si128(_mm256_castsi256_si128(p8), keep),
                );
            }
            i += 16;
        }
        let taps = &self.taps[eye];
        for j in i..span.end {
            out[j] = tap_value(px, s, taps[j], valid[j]);
        }
        for &j in &self.tap_edge[eye] {
            let j = j as usize;
            if span.contains(&j) {
                out[j] = tap_value(px, s, taps[j], valid[j]);
            }
        }
    }

    fn remap_scalar(&mut self, eye: usize, f: &Frame<'_>, rows: std::ops::Range<usize>) {
        let s = f.stride;
        let px = f.pixels;
        let out = &mut self.rectified[eye];
        // Every tap reads 2 x 2 pixels from (x, y); `check` ensured stride ≥ width and
        // stride · (height − 1) + width pixels, and taps have x ≤ width − 2, y ≤ height − 2.
        let (w, h) = (self.width, self.height);
        assert!(w >= 2 && h >= 2 && s >= w && px.len() >= s * (h - 1) + w);
        // Branch-free: a tap without source reads pixel (0, 0) and is masked to 0 by `valid`
        // (fixed by the calibration, set in `new`).
        let span = rows.start * w..rows.end * w;
        for ((t, o), &ok) in self.taps[eye][span.clone()]
            .iter()
            .zip(out[span.clone()].iter_mut())
            .zip(self.valid[eye][span].iter())
        {
            let i = t.y as usize * s + t.x as usize;
            // SAFETY: i + s + 1 ≤ (h − 2 + 1) · s + w − 1 < s · (h − 1) + w ≤ px.len()
            // (the taps' bounds, from `new`, and the assert above).
            let (p00, p01, p10, p11) = unsafe {
                (
                    *px.get_unchecked(i) as u32,
                    *px.get_unchecked(i + 1) as u32,
                    *px.get_unchecked(i + s) as u32,
                    *px.get_unchecked(i + s + 1) as u32,
                )
            };
            let (ax, ay) = (t.ax as u32, t.ay as u32);
            let top = p00 * (256 - ax) + p01 * ax;
            let bot = p10 * (256 - ax) + p11 * ax;
            *o = ((top * (256 - ay) + bot * ay + 32768) >> 16) as u8 & (0u8.wrapping_sub(ok));
        }
    }

    /// Horizontal Sobel, clamped to ±cap and offset by cap; the right image reversed and padded.
    fn prefilter(&mut self, rows: std::ops::Range<usize>) {
        let (w, h) = (self.width, self.height);
        let cap = self.cfg.prefilter_cap as i16;
        let d = self.cfg.max_disparity;
        let pw = w + d;
        for eye in 0..2 {
            let img = &self.rectified[eye];
            for y in rows.clone() {
                let up = &img[y.saturating_sub(1) * w..][..w];
                let mid = &img[y * w..][..w];
                let dn = &img[(y + 1).min(h - 1) * w..][..w];
                let out: &mut [u8] = if eye == 0 {
                    &mut self.filt_left[y * w..][..w]
                } else {
                    &mut self.row_tmp[..w]
                };
                out[0] = cap as u8;
                out[w - 1] = cap as u8;
                // Straight-line over slices (vectorised): (x + 1) − (x − 1) columns.
                let (ua, ub) = (&up[2..], &up[..w - 2]);
                let (ma, mb) = (&mid[2..], &mid[..w - 2]);
                let (da, db) = (&dn[2..], &dn[..w - 2]);
                for (i, o) in out[1..w - 1].iter_mut().enumerate() {
                    let g = (ua[i] as i16 + 2 * ma[i] as i16 + da[i] as i16)
                        - (ub[i] as i16 + 2 * mb[i] as i16 + db[i] as i16);
                    *o = (g.clamp(-cap, cap) + cap) as u8;
                }
                if eye == 1 {
                    let row = &mut self.filt_right_rev[y * pw..][..pw];
                    for (o, &v) in row[..w].iter_mut().zip(self.row_tmp[..w].iter().rev()) {
                        *o = v;
                    }
                    row[w..].fill(cap as u8);
                }
            }
        }
    }

    /// Box sums of |prefiltered left − cap| over the block.
    /// Over the prefiltered rows `rows`: valid for rows `rows.start + r .. rows.end − r`.
    fn texture_sums(&mut self, rows: std::ops::Range<usize>) {
        let w = self.width;
        let r = self.cfg.block / 2;
        let cap = self.cfg.prefilter_cap as i32;
        // Horizontal box into `texture`, then vertical in place by a running column sum.
        let b = 2 * r + 1;
        for y in rows.clone() {
            let row = &self.filt_left[y * w..][..w];
            let out = &mut self.tex_h[y * w..][..w];
            let a = |v: u8| (v as i32 - cap).unsigned_abs();
            let mut s: u32 = row[..b - 1].iter().map(|&v| a(v)).sum();
            // Column x − r's box is x − 2r ..= x: add x, write, drop x − 2r.
            for ((o, &new), &old) in out[r..w - r].iter_mut().zip(&row[b - 1..]).zip(row) {
                s += a(new);
                *o = s;
                s -= a(old);
            }
        }
        // Vertical: a running sum per column (rows y − r ..= y + r), row by row.
        self.tex_run.fill(0);
        let y0 = rows.start;
        for y in rows {
            for (s, &v) in self.tex_run.iter_mut().zip(&self.tex_h[y * w..][..w]) {
                *s += v;
            }
            if y >= y0 + b {
                for (s, &v) in self.tex_run.iter_mut().zip(&self.tex_h[(y - b) * w..][..w]) {
                    *s -= v;
                }
            }
            if y >= y0 + 2 * r {
                self.texture[(y - r) * w..][..w].copy_from_slice(&self.tex_run);
            }
        }
    }

    /// The disparity of rows `rows` (`r ≤ start < end ≤ h − r`; the prefiltered rows and
    /// texture sums around them ready).
    fn match_blocks(&mut self, rows: std::ops::Range<usize>) {
        match self.kernel {
            // SAFETY: `kernel` is only ever a kernel the CPU has (`Kernel::best`,
            // `set_kernel`).
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => unsafe { self.match_blocks_avx512(rows) },
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe { self.match_blocks_avx2(rows) },
            _ => self.match_blocks_with::<Base, 0>(rows),
        }
    }

    /// [`Self::match_blocks_with`] compiled for AVX-512 (its kernels inline into it; the rows
    /// past the first `max_disparity` columns run [`avx512::row`]).
    ///
    /// # Safety
    /// The CPU must support AVX2, AVX-512BW and AVX-512VL.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl")]
    unsafe fn match_blocks_avx512(&mut self, rows: std::ops::Range<usize>) {
        self.match_blocks_by_count::<Avx512>(rows)
    }

    /// [`Self::match_blocks_with`] compiled for AVX2 (its kernels inline into it).
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn match_blocks_avx2(&mut self, rows: std::ops::Range<usize>) {
        self.match_blocks_by_count::<Avx2>(rows)
    }

    /// [`Self::match_blocks_with`] for the disparity counts the register kernels specialise
    /// (inlined into the caller's instruction set).
    #[inline(always)]
    fn match_blocks_by_count<K: Kern>(&mut self, rows: std::ops::Range<usize>) {
        match self.cfg.max_disparity {
            32 => self.match_blocks_with::<K, 2>(rows),
            48 => self.match_blocks_with::<K, 3>(rows),
            64 => self.match_blocks_with::<K, 4>(rows),
            80 => self.match_blocks_with::<K, 5>(rows),
            96 => self.match_blocks_with::<K, 6>(rows),
            _ => self.match_blocks_with::<K, 0>(rows),
        }
    }

    /// The matcher; `N > 0` (AVX2 only): `max_disparity = 16 N`, whose rows past the first
    /// `max_disparity` columns run [`avx2::row`] (the window's costs held in registers).
    #[inline(always)]
    fn match_blocks_with<K: Kern, const N: usize>(&mut self, rows: std::ops::Range<usize>) {
        let (w, h) = (self.width, self.height);
        let dn = self.cfg.max_disparity;
        let r = self.cfg.block / 2;
        let b = 2 * r + 1;
        let pw = w + dn;
        let step = self.cfg.point_step;
        let tex_min = (self.cfg.min_texture * (b * b) as f32).ceil() as u32;
        let uniq = 1.0 + self.cfg.uniqueness;
        self.colsum.fill(0);
        let ys = rows.start;
        debug_assert!(ys >= r && rows.end <= h - r);
        // Column sums over rows ys − r ..= ys + r (the block of row ys).
        // (As a row entering while a zero row leaves: |0 − 0| = 0.)
        for j in ys - r..ys - r + b {
            let (l, rr) = (
                &self.filt_left[j * w..][..w],
                &self.filt_right_rev[j * pw..][..pw],
            );
            for x in 0..w {
                K::update(
                    &mut self.colsum[x * dn..][..dn],
                    l[x],
                    &rr[w - 1 - x..][..dn],
                    0,
                    &self.zeros,
                );
            }
        }
        for y in rows {
            let upd = y > ys;
            let (jn, jo) = (y + r, y.wrapping_sub(r + 1));
            let emit_row = (y - r).is_multiple_of(step);
            if !emit_row {
                if upd {
                    for x in 0..w {
                        update_col::<K>(
                            &mut self.colsum,
                            &self.filt_left,
                            &self.filt_right_rev,
                            x,
                            jn,
                            jo,
                            w,
                            dn,
                        );
                    }
                }
                continue;
            }
            // The new row enters column x's sum just before the window first needs it:
            // columns 0 ..= 2r now, column x + r as the window reaches x.
            if upd {
                for x in 0..b {
                    update_col::<K>(
                        &mut self.colsum,
                        &self.filt_left,
                        &self.filt_right_rev,
                        x,
                        jn,
                        jo,
                        w,
                        dn,
                    );
                }
            }
            // Horizontal window: columns 0 .. b − 1 → centre r.
            let acc = &mut self.acc;
            acc.fill(0);
            for x in 0..b {
                for (a, c) in acc.iter_mut().zip(&self.colsum[x * dn..][..dn]) {
                    *a += *c;
                }
            }
            self.rcost.fill(i16::MAX);
            self.rdisp.fill(-1);
            self.lbest.fill(-1);
            let lr = self.cfg.left_right;
            let vl = &self.valid[0][y * w..][..w];
            let vr = &self.valid[1][y * w..][..w];
            let xs = if N > 0 && K::WIDE { r + 1 } else { w - r };
            let equi = self.cfg.subpixel == Subpixel::Equiangular;
            for x in r..xs {
                if x > r {
                    if upd {
                        update_col::<K>(
                            &mut self.colsum,
                            &self.filt_left,
                            &self.filt_right_rev,
                            x + r,
                            jn,
                            jo,
                            w,
                            dn,
                        );
                    }
                    let (add, sub) = (
                        &self.colsum[(x + r) * dn..][..dn],
                        &self.colsum[(x - r - 1) * dn..][..dn],
                    );
                    K::slide(acc, add, sub);
                }
                // Disparities whose right block lies inside the image: x − d ≥ r.
                let n = (x - r + 1).min(dn);
                // Costs of disparities past the image's left edge: none (i16::MAX).
                let costs: &[i16] = if n == dn {
                    &acc[..]
                } else {
                    self.masked.copy_from_slice(acc);
                    self.masked[n..].fill(i16::MAX);
                    &self.masked
                };
                if lr {
                    // The right pixel x − d sees cost acc[d]: keep each right pixel's best.
                    let k0 = w - 1 - x;
                    lr_update::<K>(
                        costs,
                        &self.index,
                        &mut self.rcost[k0..k0 + dn],
                        &mut self.rdisp[k0..k0 + dn],
                    );
                }
                if (step != 1 && !(x - r).is_multiple_of(step))
                    || vl[x] == 0
                    || self.texture[y * w + x] < tex_min
                {
                    continue;
                }
                if n < 3 {
                    continue;
                }
                let (best_cost, best, second) = winner::<K>(costs, &self.index);
                let bi = best as usize;
                if bi == 0 || bi + 1 >= n {
                    continue;
                }
                if (second as f32) <= best_cost as f32 * uniq {
                    continue;
                }
                if vr[x - bi] == 0 {
                    continue;
                }
                let (cm, c0, cp) = (costs[bi - 1], best_cost, costs[bi + 1]);
                self.disparity[y * w + x] = bi as f32 + subpixel_offset(cm, c0, cp, equi);
                self.lbest[x] = best;
            }
            #[cfg(target_arch = "x86_64")]
            if xs < w - r {
                let args = avx2::RowArgs {
                    colsum: &mut self.colsum,
                    fl: &self.filt_left,
                    frr: &self.filt_right_rev,
                    acc: &self.acc,
                    rcost: &mut self.rcost,
                    rdisp: &mut self.rdisp,
                    lbest: &mut self.lbest,
                    disp: &mut self.disparity[y * w..][..w],
                    vl,
                    vr,
                    tex: &self.texture[y * w..][..w],
                    w,
                    r,
                    step,
                    tex_min,
                    uniq,
                    lr,
                    upd,
                    jn,
                    jo,
                    equi,
                };
                if K::ZMM {
                    // SAFETY: `K::ZMM` holds for `Avx<true>` alone, used only where
                    // AVX-512BW and VL were detected.
                    unsafe { avx512::row::<N>(args, xs) };
                } else {
                    // SAFETY: `K::WIDE` holds for `Avx` alone, used only where AVX2 was
                    // detected.
                    unsafe { avx2::row::<N>(args, xs) };
                }
            }
            if lr {
                for x in r..w - r {
                    let b = self.lbest[x];
                    if b >= 0 && (self.rdisp[w - 1 - (x - b as usize)] - b).abs() > 1 {
                        self.disparity[y * w + x] = f32::NAN;
                    }
                }
            }
        }
    }

    /// Drops the disparities of regions smaller than `min_region` samples: a region is a set of
    /// samples joined through 4-neighbours whose disparities differ by at most 1 px (OpenCV's
    /// `filterSpeckles`). By runs and union-find ([`Self::despeckle_runs`]) at a point step
    /// of 1, by a flood fill ([`Self::despeckle_fill`]) otherwise; the two agree (a test).
    fn despeckle(&mut self, rows: std::ops::Range<usize>) {
        if self.cfg.min_region <= 1 {
            return;
        }
        if self.cfg.point_step == 1 {
            self.despeckle_runs(rows);
        } else {
            self.despeckle_fill(rows);
        }
    }

    /// [`Self::despeckle`] by runs: per row the runs of joined neighbours, runs of adjacent
    /// rows joined where a column of their overlap joins, union-find over the runs, then the
    /// runs of small regions cleared. Linear in the pixels, no divisions, sequential access.
    fn despeckle_runs(&mut self, rows: std::ops::Range<usize>) {
        let need = self.cfg.min_region;
        let w = self.width;
        let disp = &mut self.disparity;
        let (runs, parent) = (&mut self.runs, &mut self.parent);
        runs.clear();
        parent.clear();
        fn find(parent: &mut [u32], mut i: u32) -> u32 {
            while parent[i as usize] != i {
                let p = parent[i as usize];
                parent[i as usize] = parent[p as usize];
                i = p;
            }
            i
        }
        let joined = |a: f32, b: f32| (a - b).abs() <= 1.0;
        // Runs of the previous row: `prev .. cur` in `runs`.
        let mut prev = 0usize;
        for y in rows.clone() {
            let row = &disp[y * w..][..w];
            let cur = runs.len();
            let mut x = 0;
            while x < w {
                if !row[x].is_finite() {
                    x += 1;
                    continue;
                }
                let x0 = x;
                x += 1;
                while x < w && joined(row[x], row[x - 1]) {
                    x += 1;
                }
                let id = runs.len() as u32;
                runs.push([y as u32, x0 as u32, x as u32]);
                parent.push(id);
            }
            // Join with the previous row's runs where they overlap (two pointers).
            if y > rows.start {
                let up = &disp[(y - 1) * w..][..w];
                let (mut a, mut b) = (prev, cur);
                while a < cur && b < runs.len() {
                    let ([_, a0, a1], [_, b0, b1]) = (runs[a], runs[b]);
                    let (lo, hi) = (a0.max(b0) as usize, a1.min(b1) as usize);
                    if lo < hi && (lo..hi).any(|x| joined(row[x], up[x])) {
                        let (ra, rb) = (find(parent, a as u32), find(parent, b as u32));
                        if ra != rb {
                            parent[ra.max(rb) as usize] = ra.min(rb);
                        }
                    }
                    if a1 <= b1 {
                        a += 1;
                    } else {
                        b += 1;
                    }
                }
            }
            prev = cur;
        }
        let n = runs.len();
        self.rsize.clear();
        self.rsize.resize(n, 0);
        for i in 0..n {
            let r = find(parent, i as u32) as usize;
            self.rsize[r] += runs[i][2] - runs[i][1];
        }
        for i in 0..n {
            let r = find(parent, i as u32) as usize;
            if (self.rsize[r] as usize) < need {
                let [y, x0, x1] = runs[i];
                disp[y as usize * w..][x0 as usize..x1 as usize].fill(f32::NAN);
            }
        }
    }

    /// [`Self::despeckle`] by a flood fill from every sample not yet in a region.
    fn despeckle_fill(&mut self, rows: std::ops::Range<usize>) {
        let need = self.cfg.min_region;
        let (w, h, st) = (self.width, self.height, self.cfg.point_step);
        // Outside `rows` all is NaN: the fill stays inside.
        let span = rows.start * w..rows.end * w;
        self.seen[span.clone()].fill(false);
        for start in span {
            if self.seen[start] || !self.disparity[start].is_finite() {
                continue;
            }
            // Flood fill from `start`; `region` holds the members.
            self.region.clear();
            self.region.push(start as u32);
            self.seen[start] = true;
            let mut head = 0;
            while head < self.region.len() {
                let i = self.region[head] as usize;
                head += 1;
                let (x, y) = (i % w, i / w);
                let d = self.disparity[i];
                let mut visit = |j: usize| {
                    if !self.seen[j] && (self.disparity[j] - d).abs() <= 1.0 {
                        self.seen[j] = true;
                        self.region.push(j as u32);
                    }
                };
                if x >= st {
                    visit(i - st);
                }
                if x + st < w {
                    visit(i + st);
                }
                if y >= st {
                    visit(i - st * w);
                }
                if y + st < h {
                    visit(i + st * w);
                }
            }
            if self.region.len() < need {
                for &i in &self.region {
                    self.disparity[i as usize] = f32::NAN;
                }
            }
        }
    }

    /// The points of another matcher's disparity of this pair's rectified images
    /// (`width × height`, left image, `[px]`, NaN or ≤ 0: none), as [`Self::points`] makes
    /// them from its own: for side-by-side comparisons (OpenCV's StereoBM in `m7 eval
    /// vision`). An error when the size is not the rectified image's.
    pub fn points_from_disparity(&mut self, disparity: &[f32]) -> Result<&[[f32; 3]], VisionError> {
        let (w, h) = (self.width, self.height);
        if disparity.len() != w * h {
            return Err(VisionError::Truncated {
                found: disparity.len() * 4,
                expected: w * h * 4,
            });
        }
        self.disparity.copy_from_slice(disparity);
        self.rows = 0..h;
        self.triangulate(0..h);
        Ok(&self.points)
    }

    fn triangulate(&mut self, rows: std::ops::Range<usize>) {
        self.points.clear();
        let w = self.width;
        let fx = self.rect.fx as f32;
        let (ifx, ify) = (1.0 / self.rect.fx as f32, 1.0 / self.rect.fy as f32);
        let (cx, cy) = (self.rect.cx as f32, self.rect.cy as f32);
        let fb = fx * self.rect.baseline as f32;
        let m = self.rect_to_left;
        let (dmin, zmax) = (self.cfg.min_disparity, self.cfg.max_range);
        for y in rows {
            let row = &self.disparity[y * w..][..w];
            for (x, &d) in row.iter().enumerate() {
                if !(d >= dmin) {
                    continue;
                }
                let z = fb / d;
                let px = (x as f32 - cx) * ifx * z;
                let py = (y as f32 - cy) * ify * z;
                let p = [
                    m[0][0] * px + m[0][1] * py + m[0][2] * z,
                    m[1][0] * px + m[1][1] * py + m[1][2] * z,
                    m[2][0] * px + m[2][1] * py + m[2][2] * z,
                ];
                if p[2] > zmax || p[2] <= 0.0 {
                    continue;
                }
                self.points.push(p);
            }
        }
    }
}

/// Lanes of the chunked loops (every disparity count is a multiple of it).
const L: usize = 8;

#[inline(always)]
fn lanes<T>(s: &[T]) -> impl Iterator<Item = &[T; L]> {
    s.chunks_exact(L).map(|c| c.try_into().unwrap())
}

#[inline(always)]
fn lanes_mut<T>(s: &mut [T]) -> impl Iterator<Item = &mut [T; L]> {
    s.chunks_exact_mut(L).map(|c| c.try_into().unwrap())
}

/// `colsum[x][d] += |Ln[x] − Rn[x − d]| − |Lo[x] − Ro[x − d]|` for one column `x`: row `jn`
/// enters the sum, row `jo` leaves it.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn update_col<K: Kern>(
    colsum: &mut [i16],
    fl: &[u8],
    frr: &[u8],
    x: usize,
    jn: usize,
    jo: usize,
    w: usize,
    dn: usize,
) {
    let pw = w + dn;
    K::update(
        &mut colsum[x * dn..][..dn],
        fl[jn * w + x],
        &frr[jn * pw + w - 1 - x..][..dn],
        fl[jo * w + x],
        &frr[jo * pw + w - 1 - x..][..dn],
    );
}

/// The disparity between whole steps from the costs `cm, c0, cp` at best − 1, best, best + 1
/// `[px]` (in −0.5 ..= 0.5): equiangular (`equi`) or parabola.
#[inline(always)]
fn subpixel_offset(cm: i16, c0: i16, cp: i16, equi: bool) -> f32 {
    let (cm, c0, cp) = (cm as f32, c0 as f32, cp as f32);
    if equi {
        let s = (cm - c0).max(cp - c0);
        if s > 0.0 { 0.5 * (cm - cp) / s } else { 0.0 }
    } else {
        let den = cm + cp - 2.0 * c0;
        if den > 0.0 {
            0.5 * (cm - cp) / den
        } else {
            0.0
        }
    }
}

/// Keeps, per right pixel, the best cost seen and its disparity (`rc`, `rd` reversed so that
/// they line up with `costs`).
#[inline(always)]
fn lr_update<K: Kern>(costs: &[i16], idx: &[i16], rc: &mut [i16], rd: &mut [i16]) {
    if costs.len().is_multiple_of(16) {
        K::lr_update(costs, idx, rc, rd);
    } else if costs.len().is_multiple_of(L) {
        for (((c, d), rc), rd) in lanes(costs)
            .zip(lanes(idx))
            .zip(lanes_mut(rc))
            .zip(lanes_mut(rd))
        {
            let (c, d, mut cv, mut dv) = (*c, *d, *rc, *rd);
            for k in 0..L {
                let better = c[k] < cv[k];
                dv[k] = if better { d[k] } else { dv[k] };
                cv[k] = if better { c[k] } else { cv[k] };
            }
            *rc = cv;
            *rd = dv;
        }
    } else {
        for (((c, d), rc), rd) in costs.iter().zip(idx).zip(rc).zip(rd) {
            if *c < *rc {
                *rc = *c;
                *rd = *d;
            }
        }
    }
}

/// The winner of `costs`: (best cost, its disparity — the smallest on a tie —, the best cost
/// more than one disparity away from it).
#[inline(always)]
fn winner<K: Kern>(costs: &[i16], idx: &[i16]) -> (i16, i16, i16) {
    if costs.len().is_multiple_of(16) {
        return K::winner(costs, idx);
    }
    if !costs.len().is_multiple_of(L) {
        let best_cost = costs.iter().copied().fold(i16::MAX, i16::min);
        let best = costs
            .iter()
            .zip(idx)
            .filter(|(c, _)| **c == best_cost)
            .map(|(_, i)| *i)
            .next()
            .unwrap_or(0);
        let second = costs
            .iter()
            .zip(idx)
            .filter(|(_, i)| (**i - best).abs() > 1)
            .map(|(c, _)| *c)
            .fold(i16::MAX, i16::min);
        return (best_cost, best, second);
    }
    let mut m = [i16::MAX; L];
    for c in lanes(costs) {
        for k in 0..L {
            m[k] = m[k].min(c[k]);
        }
    }
    let best_cost = m.iter().copied().fold(i16::MAX, i16::min);
    let mut bi = [i16::MAX; L];
    for (c, d) in lanes(costs).zip(lanes(idx)) {
        for k in 0..L {
            bi[k] = bi[k].min(if c[k] == best_cost { d[k] } else { i16::MAX });
        }
    }
    let best = bi.iter().copied().fold(i16::MAX, i16::min);
    let mut s = [i16::MAX; L];
    for (c, d) in lanes(costs).zip(lanes(idx)) {
        for k in 0..L {
            let far = (d[k] - best).abs() > 1;
            s[k] = s[k].min(if far { c[k] } else { i16::MAX });
        }
    }
    (best_cost, best, s.iter().copied().fold(i16::MAX, i16::min))
}

/// The kernels of the matcher, one implementation per instruction set; slices are multiples
/// of 16 long.
trait Kern {
    /// Whether [`avx2::row`] may be used.
    const WIDE: bool;
    /// Whether [`avx512::row`] may be used (and is, instead of [`avx2::row`]).
    const ZMM: bool = false;
    /// `c[d] += |a − rn[d]| − |b − ro[d]|`.
    fn update(c: &mut [i16], a: u8, rn: &[u8], b: u8, ro: &[u8]);
    /// `acc += add − sub`.
    fn slide(acc: &mut [i16], add: &[i16], sub: &[i16]);
    /// `rc = min(rc, c)`, `rd` the index of the winner (the earlier on a tie).
    fn lr_update(c: &[i16], idx: &[i16], rc: &mut [i16], rd: &mut [i16]);
    /// (best cost, its smallest index, the best cost more than one index away).
    fn winner(c: &[i16], idx: &[i16]) -> (i16, i16, i16);
}

/// SSE2 on x86-64, portable code elsewhere.
struct Base;

impl Kern for Base {
    const WIDE: bool = false;
    #[inline(always)]
    fn update(c: &mut [i16], a: u8, rn: &[u8], b: u8, ro: &[u8]) {
        kern::update(c, a, rn, b, ro)
    }
    #[inline(always)]
    fn slide(acc: &mut [i16], add: &[i16], sub: &[i16]) {
        kern::slide(acc, add, sub)
    }
    #[inline(always)]
    fn lr_update(c: &[i16], idx: &[i16], rc: &mut [i16], rd: &mut [i16]) {
        kern::lr_update(c, idx, rc, rd)
    }
    #[inline(always)]
    fn winner(c: &[i16], idx: &[i16]) -> (i16, i16, i16) {
        kern::winner(c, idx)
    }
}

/// The AVX kernels: `Avx<false>` ([`Avx2`]) only used from
/// [`StereoMatcher::match_blocks_avx2`], `Avx<true>` ([`Avx512`]: the same kernels but for the
/// rows, which run [`avx512::row`]) only from [`StereoMatcher::match_blocks_avx512`], each after
/// its run-time check.
#[cfg(target_arch = "x86_64")]
struct Avx<const ZMM: bool>;

#[cfg(target_arch = "x86_64")]
type Avx2 = Avx<false>;
#[cfg(target_arch = "x86_64")]
type Avx512 = Avx<true>;

#[cfg(target_arch = "x86_64")]
impl<const Z: bool> Kern for Avx<Z> {
    const WIDE: bool = true;
    const ZMM: bool = Z;
    #[inline(always)]
    fn update(c: &mut [i16], a: u8, rn: &[u8], b: u8, ro: &[u8]) {
        // SAFETY: `Avx` is used only where AVX2 (and for `Avx<true>` AVX-512) was detected.
        unsafe { avx2::update(c, a, rn, b, ro) }
    }
    #[inline(always)]
    fn slide(acc: &mut [i16], add: &[i16], sub: &[i16]) {
        // SAFETY: as above.
        unsafe { avx2::slide(acc, add, sub) }
    }
    #[inline(always)]
    fn lr_update(c: &[i16], idx: &[i16], rc: &mut [i16], rd: &mut [i16]) {
        // SAFETY: as above.
        unsafe { avx2::lr_update(c, idx, rc, rd) }
    }
    #[inline(always)]
    fn winner(c: &[i16], idx: &[i16]) -> (i16, i16, i16) {
        // SAFETY: as above.
        unsafe { avx2::winner(c, idx) }
    }
}

/// The AVX2 kernels (16 disparities a vector).
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    /// What [`row`] works on: the matcher's buffers for one row `y` and the knobs.
    pub struct RowArgs<'a> {
        /// Column sums `[x][d]`, `w × 16 N`.
        pub colsum: &'a mut [i16],
        /// Prefiltered left image.
        pub fl: &'a [u8],
        /// Prefiltered right image, reversed and padded.
        pub frr: &'a [u8],
        /// The window's costs at the column before the first one of [`row`].
        pub acc: &'a [i16],
        /// Per reversed right pixel: best cost and its disparity.
        pub rcost: &'a mut [i16],
        pub rdisp: &'a mut [i16],
        /// Per left pixel of the row: the integer winner.
        pub lbest: &'a mut [i16],
        /// The row of the disparity image `[px]`.
        pub disp: &'a mut [f32],
        /// Valid rectified pixels of the row, left and right.
        pub vl: &'a [u8],
        pub vr: &'a [u8],
        /// Texture sums of the row.
        pub tex: &'a [u32],
        pub w: usize,
        pub r: usize,
        pub step: usize,
        pub tex_min: u32,
        pub uniq: f32,
        pub lr: bool,
        /// Whether row `jn` enters the column sums and `jo` leaves (as the window reaches them).
        pub upd: bool,
        pub jn: usize,
        pub jo: usize,
        pub equi: bool,
    }

    /// Columns `x0 .. w − r` of one row with `16 N` disparities (those whose right block
    /// would leave the image, `d > x − r`, count as none), `x0 > r`.
    #[target_feature(enable = "avx2")]
    #[allow(clippy::needless_range_loop)] // k indexes several register arrays at once
    pub unsafe fn row<const N: usize>(a: RowArgs<'_>, x0: usize) {
        let dn = 16 * N;
        let (w, r) = (a.w, a.r);
        let pw = w + dn;
        assert!(N > 0 && x0 > r && w > dn + 2 * r);
        assert!(a.colsum.len() >= w * dn && a.acc.len() >= dn);
        assert!(a.rcost.len() >= w + dn && a.rdisp.len() >= w + dn);
        assert!(a.lbest.len() >= w && a.disp.len() >= w && a.vl.len() >= w && a.vr.len() >= w);
        assert!(a.tex.len() >= w);
        if a.upd {
            assert!(a.fl.len() >= (a.jn.max(a.jo) + 1) * w);
            assert!(a.frr.len() >= (a.jn.max(a.jo) + 1) * pw);
        }
        let ld = |p: *const i16| unsafe { _mm256_loadu_si256(p as *const __m256i) };
        let mut v = [_mm256_setzero_si256(); N];
        let mut idx = [_mm256_setzero_si256(); N];
        let mut lanes = [0i16; 16];
        for k in 0..N {
            // SAFETY: acc holds dn = 16 N costs (checked above).
            v[k] = ld(unsafe { a.acc.as_ptr().add(16 * k) });
            for (j, l) in lanes.iter_mut().enumerate() {
                *l = (16 * k + j) as i16;
            }
            idx[k] = ld(lanes.as_ptr());
        }
        let max = _mm256_set1_epi16(i16::MAX);
        let cs = a.colsum.as_mut_ptr();
        let mut buf = [0i16; 16 * 16];
        // The left-right bests in registers, as in `avx512::row`: lane d of the window is
        // right pixel x − d; each column shifts the window up a lane, `rdisp` only written.
        let (mut rc, mut rd) = ([max; N], [_mm256_set1_epi16(-1); N]);
        if a.lr {
            let k0 = w - 1 - x0;
            for k in 0..N {
                // SAFETY: k0 + dn ≤ w + dn ≤ rcost.len(), rdisp.len() (checked above).
                unsafe {
                    rc[k] = ld(a.rcost.as_ptr().add(k0 + 16 * k));
                    rd[k] = ld(a.rdisp.as_ptr().add(k0 + 16 * k));
                }
            }
        }
        let none = _mm256_set1_epi16(-1);
        // One lane up, lane 0 from the register below's lane 15.
        let shift = |cur: __m256i, below: __m256i| {
            _mm256_alignr_epi8::<14>(cur, _mm256_permute2x128_si256::<0x21>(below, cur))
        };
        for x in x0..w - r {
            if a.lr && x > x0 {
                for k in (0..N).rev() {
                    let (bc, bd) = if k == 0 {
                        (max, none)
                    } else {
                        (rc[k - 1], rd[k - 1])
                    };
                    rc[k] = shift(rc[k], bc);
                    rd[k] = shift(rd[k], bd);
                }
            }
            // SAFETY (the whole body): columns x − r − 1 .. = x + r lie in 0 .. w, each of
            // dn sums; the reversed right rows hold pw = w + dn samples, read from
            // w − 1 − (x + r) for dn; rcost and rdisp from w − 1 − x for dn (all checked above).
            unsafe {
                let pa = cs.add((x + r) * dn);
                let ps = cs.add((x - r - 1) * dn);
                let mut add = [_mm256_setzero_si256(); N];
                if a.upd {
                    let c = x + r;
                    let va = _mm_set1_epi8(*a.fl.get_unchecked(a.jn * w + c) as i8);
                    let vb = _mm_set1_epi8(*a.fl.get_unchecked(a.jo * w + c) as i8);
                    let rn = a.frr.as_ptr().add(a.jn * pw + w - 1 - c);
                    let ro = a.frr.as_ptr().add(a.jo * pw + w - 1 - c);
                    for k in 0..N {
                        let p = _mm_loadu_si128(rn.add(16 * k) as *const __m128i);
                        let q = _mm_loadu_si128(ro.add(16 * k) as *const __m128i);
                        let dp = _mm_sub_epi8(_mm_max_epu8(va, p), _mm_min_epu8(va, p));
                        let dq = _mm_sub_epi8(_mm_max_epu8(vb, q), _mm_min_epu8(vb, q));
                        let d =
                            _mm256_sub_epi16(_mm256_cvtepu8_epi16(dp), _mm256_cvtepu8_epi16(dq));
                        let nc = _mm256_add_epi16(ld(pa.add(16 * k)), d);
                        _mm256_storeu_si256(pa.add(16 * k) as *mut __m256i, nc);
                        add[k] = nc;
                    }
                } else {
                    for k in 0..N {
                        add[k] = ld(pa.add(16 * k));
                    }
                }
                for k in 0..N {
                    v[k] = _mm256_add_epi16(v[k], _mm256_sub_epi16(add[k], ld(ps.add(16 * k))));
                }
                // Near the left edge: no costs past x − r.
                let lim = x - r;
                let n = (lim + 1).min(dn);
                let mut vm = v;
                if lim + 1 < dn {
                    let l = _mm256_set1_epi16(lim as i16);
                    for k in 0..N {
                        vm[k] = _mm256_blendv_epi8(v[k], max, _mm256_cmpgt_epi16(idx[k], l));
                    }
                }
                let v = vm;
                if a.lr {
                    let rdp = a.rdisp.as_mut_ptr().add(w - 1 - x);
                    for k in 0..N {
                        let better = _mm256_cmpgt_epi16(rc[k], v[k]);
                        rd[k] = _mm256_blendv_epi8(rd[k], idx[k], better);
                        rc[k] = _mm256_min_epi16(rc[k], v[k]);
                        _mm256_storeu_si256(rdp.add(16 * k) as *mut __m256i, rd[k]);
                    }
                }
                if (a.step != 1 && (x - r) % a.step != 0) || a.vl[x] == 0 || a.tex[x] < a.tex_min {
                    continue;
                }
                let (mut m, mut mi) = (max, max);
                for k in 0..N {
                    let better = _mm256_cmpgt_epi16(m, v[k]);
                    mi = _mm256_blendv_epi8(mi, idx[k], better);
                    m = _mm256_min_epi16(m, v[k]);
                }
                let best_cost = hmin(m);
                let eq = _mm256_cmpeq_epi16(m, _mm256_set1_epi16(best_cost));
                let best = hmin(_mm256_blendv_epi8(max, mi, eq));
                let bi = best as usize;
                if n < 3 || bi == 0 || bi + 1 >= n {
                    continue;
                }
                let (lo, hi) = (_mm256_set1_epi16(best - 1), _mm256_set1_epi16(best + 1));
                let mut s = max;
                for k in 0..N {
                    let far = _mm256_or_si256(
                        _mm256_cmpgt_epi16(lo, idx[k]),
                        _mm256_cmpgt_epi16(idx[k], hi),
                    );
                    s = _mm256_min_epi16(s, _mm256_blendv_epi8(max, v[k], far));
                }
                let second = hmin(s);
                if (second as f32) <= best_cost as f32 * a.uniq {
                    continue;
                }
                if a.vr[x - bi] == 0 {
                    continue;
                }
                for k in 0..N {
                    _mm256_storeu_si256(buf.as_mut_ptr().add(16 * k) as *mut __m256i, v[k]);
                }
                let off = super::subpixel_offset(buf[bi - 1], best_cost, buf[bi + 1], a.equi);
                a.disp[x] = bi as f32 + off;
                a.lbest[x] = best;
            }
        }
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    pub unsafe fn update(c: &mut [i16], a: u8, rn: &[u8], b: u8, ro: &[u8]) {
        let n = c.len();
        assert!(n.is_multiple_of(16) && rn.len() >= n && ro.len() >= n);
        let (va, vb) = (_mm_set1_epi8(a as i8), _mm_set1_epi8(b as i8));
        let mut i = 0;
        while i < n {
            // SAFETY: i + 16 <= n and every slice holds n elements (checked above).
            unsafe {
                let p = _mm_loadu_si128(rn.as_ptr().add(i) as *const __m128i);
                let q = _mm_loadu_si128(ro.as_ptr().add(i) as *const __m128i);
                let dp = _mm_sub_epi8(_mm_max_epu8(va, p), _mm_min_epu8(va, p));
                let dq = _mm_sub_epi8(_mm_max_epu8(vb, q), _mm_min_epu8(vb, q));
                let d = _mm256_sub_epi16(_mm256_cvtepu8_epi16(dp), _mm256_cvtepu8_epi16(dq));
                let cp = c.as_mut_ptr().add(i) as *mut __m256i;
                _mm256_storeu_si256(cp, _mm256_add_epi16(_mm256_loadu_si256(cp), d));
            }
            i += 16;
        }
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    pub unsafe fn slide(acc: &mut [i16], add: &[i16], sub: &[i16]) {
        let n = acc.len();
        assert!(n.is_multiple_of(16) && add.len() >= n && sub.len() >= n);
        let mut i = 0;
        while i < n {
            // SAFETY: as in `update`.
            unsafe {
                let ap = acc.as_mut_ptr().add(i) as *mut __m256i;
                let p = _mm256_loadu_si256(add.as_ptr().add(i) as *const __m256i);
                let m = _mm256_loadu_si256(sub.as_ptr().add(i) as *const __m256i);
                _mm256_storeu_si256(
                    ap,
                    _mm256_add_epi16(_mm256_loadu_si256(ap), _mm256_sub_epi16(p, m)),
                );
            }
            i += 16;
        }
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    pub unsafe fn lr_update(c: &[i16], idx: &[i16], rc: &mut [i16], rd: &mut [i16]) {
        let n = c.len();
        assert!(n.is_multiple_of(16) && idx.len() >= n && rc.len() >= n && rd.len() >= n);
        let mut i = 0;
        while i < n {
            // SAFETY: as in `update`.
            unsafe {
                let v = _mm256_loadu_si256(c.as_ptr().add(i) as *const __m256i);
                let d = _mm256_loadu_si256(idx.as_ptr().add(i) as *const __m256i);
                let rcp = rc.as_mut_ptr().add(i) as *mut __m256i;
                let rdp = rd.as_mut_ptr().add(i) as *mut __m256i;
                let old = _mm256_loadu_si256(rcp);
                let better = _mm256_cmpgt_epi16(old, v);
                let od = _mm256_loadu_si256(rdp);
                _mm256_storeu_si256(rdp, _mm256_blendv_epi8(od, d, better));
                _mm256_storeu_si256(rcp, _mm256_min_epi16(old, v));
            }
            i += 16;
        }
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    fn hmin(m: __m256i) -> i16 {
        let m = _mm_min_epi16(_mm256_castsi256_si128(m), _mm256_extracti128_si256(m, 1));
        let m = _mm_min_epi16(m, _mm_shuffle_epi32(m, 0x4E));
        let m = _mm_min_epi16(m, _mm_shuffle_epi32(m, 0xB1));
        let m = _mm_min_epi16(m, _mm_shufflelo_epi16(m, 0xB1));
        _mm_extract_epi16(m, 0) as i16
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    pub unsafe fn winner(c: &[i16], idx: &[i16]) -> (i16, i16, i16) {
        let n = c.len();
        assert!(n.is_multiple_of(16) && n > 0 && idx.len() >= n);
        let max = _mm256_set1_epi16(i16::MAX);
        // One pass: per lane the least cost and its (earliest) index.
        let (mut m, mut mi) = (max, max);
        let mut i = 0;
        while i < n {
            // SAFETY: as in `update`.
            let (v, d) = unsafe {
                (
                    _mm256_loadu_si256(c.as_ptr().add(i) as *const __m256i),
                    _mm256_loadu_si256(idx.as_ptr().add(i) as *const __m256i),
                )
            };
            let better = _mm256_cmpgt_epi16(m, v);
            mi = _mm256_blendv_epi8(mi, d, better);
            m = _mm256_min_epi16(m, v);
            i += 16;
        }
        let best_cost = hmin(m);
        let eq = _mm256_cmpeq_epi16(m, _mm256_set1_epi16(best_cost));
        let best = hmin(_mm256_blendv_epi8(max, mi, eq));
        let (lo, hi) = (
            _mm256_set1_epi16(best.wrapping_sub(1)),
            _mm256_set1_epi16(best.wrapping_add(1)),
        );
        let mut s = max;
        i = 0;
        while i < n {
            // SAFETY: as in `update`.
            let (v, d) = unsafe {
                (
                    _mm256_loadu_si256(c.as_ptr().add(i) as *const __m256i),
                    _mm256_loadu_si256(idx.as_ptr().add(i) as *const __m256i),
                )
            };
            let far = _mm256_or_si256(_mm256_cmpgt_epi16(lo, d), _mm256_cmpgt_epi16(d, hi));
            s = _mm256_min_epi16(s, _mm256_blendv_epi8(max, v, far));
            i += 16;
        }
        (best_cost, best, hmin(s))
    }
}

/// The AVX-512 row (32 disparities a register): [`avx2::row`] with half the instructions.
/// With `16 N` disparities, `N / 2` full registers and, for odd `N`, one holding 16 (its
/// upper lanes are never stored and count as no cost).
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::avx2::RowArgs;
    use std::arch::x86_64::*;

    /// Registers at most (96 disparities).
    const M: usize = 3;

    /// 32 (`full`) or 16 costs from `p`; the missing lanes 0.
    #[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl")]
    #[inline]
    unsafe fn ld(p: *const i16, full: bool) -> __m512i {
        // SAFETY: the caller's `p` holds 32 (or, masked, 16) costs.
        unsafe {
            if full {
                _mm512_loadu_epi16(p)
            } else {
                _mm512_maskz_loadu_epi16(0xFFFF, p)
            }
        }
    }

    /// Stores 32 (`full`) or the lower 16 costs of `v` at `p`.
    #[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl")]
    #[inline]
    unsafe fn st(p: *mut i16, v: __m512i, full: bool) {
        // SAFETY: the caller's `p` has room for 32 (or 16) costs.
        unsafe {
            if full {
                _mm512_storeu_epi16(p, v)
            } else {
                _mm256_storeu_si256(p as *mut __m256i, _mm512_castsi512_si256(v))
            }
        }
    }

    /// 32 (`full`) or 16 bytes from `p`, the rest 0.
    #[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl")]
    #[inline]
    unsafe fn ld8(p: *const u8, full: bool) -> __m256i {
        // SAFETY: the caller's `p` holds 32 (or 16) bytes.
        unsafe {
            if full {
                _mm256_loadu_si256(p as *const __m256i)
            } else {
                _mm256_zextsi128_si256(_mm_loadu_si128(p as *const __m128i))
            }
        }
    }

    #[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl")]
    #[inline]
    fn hmin(m: __m512i) -> i16 {
        let m = _mm256_min_epi16(_mm512_castsi512_si256(m), _mm512_extracti64x4_epi64::<1>(m));
        let m = _mm_min_epi16(_mm256_castsi256_si128(m), _mm256_extracti128_si256::<1>(m));
        let m = _mm_min_epi16(m, _mm_shuffle_epi32::<0x4E>(m));
        let m = _mm_min_epi16(m, _mm_shuffle_epi32::<0xB1>(m));
        let m = _mm_min_epi16(m, _mm_shufflelo_epi16::<0xB1>(m));
        _mm_extract_epi16::<0>(m) as i16
    }

    /// Columns `x0 .. w − r` of one row with `16 N` disparities: exactly [`avx2::row`]'s
    /// disparities, its winners, ties and left-right bests.
    #[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl")]
    #[allow(clippy::needless_range_loop)] // k indexes several register arrays at once
    pub unsafe fn row<const N: usize>(a: RowArgs<'_>, x0: usize) {
        let dn = 16 * N;
        let m = N.div_ceil(2);
        let (w, r) = (a.w, a.r);
        let pw = w + dn;
        assert!(N > 0 && m <= M && x0 > r && w > dn + 2 * r);
        assert!(a.colsum.len() >= w * dn && a.acc.len() >= dn);
        assert!(a.rcost.len() >= w + dn && a.rdisp.len() >= w + dn);
        assert!(a.lbest.len() >= w && a.disp.len() >= w && a.vl.len() >= w && a.vr.len() >= w);
        assert!(a.tex.len() >= w);
        if a.upd {
            assert!(a.fl.len() >= (a.jn.max(a.jo) + 1) * w);
            assert!(a.frr.len() >= (a.jn.max(a.jo) + 1) * pw);
        }
        // Register k holds disparities 32 k .. 32 k + 32; the last holds 16 when N is odd.
        let full = |k: usize| 32 * k + 32 <= dn;
        let max = _mm512_set1_epi16(i16::MAX);
        let mut v = [_mm512_setzero_si512(); M];
        // Lanes past the disparities: index i16::MAX (above every limit: never a cost).
        let mut idx = [max; M];
        let mut lanes = [0i16; 32];
        for k in 0..m {
            for (j, l) in lanes.iter_mut().enumerate() {
                let d = 32 * k + j;
                *l = if d < dn { d as i16 } else { i16::MAX };
            }
            // SAFETY: `lanes` holds 32; acc holds dn costs (checked above).
            unsafe {
                idx[k] = _mm512_loadu_epi16(lanes.as_ptr());
                v[k] = ld(a.acc.as_ptr().add(32 * k), full(k));
            }
        }
        let top = _mm512_set1_epi16((dn - 1) as i16);
        let cs = a.colsum.as_mut_ptr();
        let mut buf = [0i16; 32 * M];
        // The left-right bests of the right pixels the window reaches, in registers: lane d
        // is right pixel x − d (reversed index w − 1 − x + d). Moving to x + 1 shifts every
        // lane up by one (a new right pixel, no cost yet, enters lane 0; the one leaving the
        // top is final); `rdisp` is only written (a reload of what the previous column stored
        // one lane off would stall on the store forwarding).
        let (mut rc, mut rd) = ([max; M], [_mm512_set1_epi16(-1); M]);
        if a.lr {
            let k0 = w - 1 - x0;
            for k in 0..m {
                // SAFETY: k0 + dn ≤ w + dn ≤ rcost.len(), rdisp.len() (checked above).
                unsafe {
                    rc[k] = ld(a.rcost.as_ptr().add(k0 + 32 * k), full(k));
                    rd[k] = ld(a.rdisp.as_ptr().add(k0 + 32 * k), full(k));
                }
            }
        }
        // Lane 0 from the register below's lane 31 (the `a` operand), lane j from lane j − 1.
        let mut up = [0i16; 32];
        for (j, u) in up.iter_mut().enumerate() {
            *u = if j == 0 { 31 } else { 32 + j as i16 - 1 };
        }
        // SAFETY: `up` holds 32.
        let up = unsafe { _mm512_loadu_epi16(up.as_ptr()) };
        let none = _mm512_set1_epi16(-1);
        for x in x0..w - r {
            if a.lr && x > x0 {
                for k in (0..m).rev() {
                    let (below_c, below_d) = if k == 0 {
                        (max, none)
                    } else {
                        (rc[k - 1], rd[k - 1])
                    };
                    rc[k] = _mm512_permutex2var_epi16(below_c, up, rc[k]);
                    rd[k] = _mm512_permutex2var_epi16(below_d, up, rd[k]);
                }
            }
            // SAFETY (the whole body): as in `avx2::row` — columns x − r − 1 ..= x + r lie in
            // 0 .. w, each of dn sums; the reversed right rows hold pw = w + dn samples, read
            // from w − 1 − (x + r) for dn; rcost and rdisp from w − 1 − x for dn; a register
            // of 16 reads and writes 16 (all checked above).
            unsafe {
                let pa = cs.add((x + r) * dn);
                let ps = cs.add((x - r - 1) * dn);
                let mut add = [_mm512_setzero_si512(); M];
                if a.upd {
                    let c = x + r;
                    let va = _mm256_set1_epi8(*a.fl.get_unchecked(a.jn * w + c) as i8);
                    let vb = _mm256_set1_epi8(*a.fl.get_unchecked(a.jo * w + c) as i8);
                    let rn = a.frr.as_ptr().add(a.jn * pw + w - 1 - c);
                    let ro = a.frr.as_ptr().add(a.jo * pw + w - 1 - c);
                    for k in 0..m {
                        let p = ld8(rn.add(32 * k), full(k));
                        let q = ld8(ro.add(32 * k), full(k));
                        let dp = _mm256_sub_epi8(_mm256_max_epu8(va, p), _mm256_min_epu8(va, p));
                        let dq = _mm256_sub_epi8(_mm256_max_epu8(vb, q), _mm256_min_epu8(vb, q));
                        let d =
                            _mm512_sub_epi16(_mm512_cvtepu8_epi16(dp), _mm512_cvtepu8_epi16(dq));
                        let nc = _mm512_add_epi16(ld(pa.add(32 * k), full(k)), d);
                        st(pa.add(32 * k), nc, full(k));
                        add[k] = nc;
                    }
                } else {
                    for k in 0..m {
                        add[k] = ld(pa.add(32 * k), full(k));
                    }
                }
                for k in 0..m {
                    v[k] = _mm512_add_epi16(
                        v[k],
                        _mm512_sub_epi16(add[k], ld(ps.add(32 * k), full(k))),
                    );
                }
                // Near the left edge no costs past x − r; past the disparities none at all.
                let lim = x - r;
                let n = (lim + 1).min(dn);
                let mut vm = v;
                if lim + 1 < dn {
                    let l = _mm512_set1_epi16(lim as i16);
                    for k in 0..m {
                        vm[k] =
                            _mm512_mask_mov_epi16(v[k], _mm512_cmpgt_epi16_mask(idx[k], l), max);
                    }
                } else if !full(m - 1) {
                    let k = m - 1;
                    vm[k] = _mm512_mask_mov_epi16(v[k], _mm512_cmpgt_epi16_mask(idx[k], top), max);
                }
                let v = vm;
                if a.lr {
                    let rdp = a.rdisp.as_mut_ptr().add(w - 1 - x);
                    for k in 0..m {
                        let better = _mm512_cmpgt_epi16_mask(rc[k], v[k]);
                        rd[k] = _mm512_mask_mov_epi16(rd[k], better, idx[k]);
                        rc[k] = _mm512_min_epi16(rc[k], v[k]);
                        st(rdp.add(32 * k), rd[k], full(k));
                    }
                }
                if (a.step != 1 && (x - r) % a.step != 0) || a.vl[x] == 0 || a.tex[x] < a.tex_min {
                    continue;
                }
                let (mut mn, mut mi) = (max, max);
                for k in 0..m {
                    let better = _mm512_cmpgt_epi16_mask(mn, v[k]);
                    mi = _mm512_mask_mov_epi16(mi, better, idx[k]);
                    mn = _mm512_min_epi16(mn, v[k]);
                }
                let best_cost = hmin(mn);
                let eq = _mm512_cmpeq_epi16_mask(mn, _mm512_set1_epi16(best_cost));
                let best = hmin(_mm512_mask_mov_epi16(max, eq, mi));
                let bi = best as usize;
                if n < 3 || bi == 0 || bi + 1 >= n {
                    continue;
                }
                let (lo, hi) = (_mm512_set1_epi16(best - 1), _mm512_set1_epi16(best + 1));
                let mut s = max;
                for k in 0..m {
                    let far =
                        _mm512_cmpgt_epi16_mask(lo, idx[k]) | _mm512_cmpgt_epi16_mask(idx[k], hi);
                    s = _mm512_min_epi16(s, _mm512_mask_mov_epi16(max, far, v[k]));
                }
                let second = hmin(s);
                if (second as f32) <= best_cost as f32 * a.uniq {
                    continue;
                }
                if a.vr[x - bi] == 0 {
                    continue;
                }
                for k in 0..m {
                    _mm512_storeu_epi16(buf.as_mut_ptr().add(32 * k), v[k]);
                }
                let off = super::subpixel_offset(buf[bi - 1], best_cost, buf[bi + 1], a.equi);
                a.disp[x] = bi as f32 + off;
                a.lbest[x] = best;
            }
        }
    }
}

/// The SIMD kernels (SSE2, which every x86-64 has); slices are multiples of 16 long.
#[cfg(target_arch = "x86_64")]
mod kern {
    use std::arch::x86_64::*;

    /// `c[d] += |a − rn[d]| − |b − ro[d]|`.
    #[inline(always)]
    pub fn update(c: &mut [i16], a: u8, rn: &[u8], b: u8, ro: &[u8]) {
        let n = c.len();
        assert!(n.is_multiple_of(16) && rn.len() >= n && ro.len() >= n);
        // SAFETY: SSE2 is part of x86-64; every access is within the slices (checked above).
        unsafe {
            let (va, vb, z) = (
                _mm_set1_epi8(a as i8),
                _mm_set1_epi8(b as i8),
                _mm_setzero_si128(),
            );
            let mut i = 0;
            while i < n {
                let p = _mm_loadu_si128(rn.as_ptr().add(i) as *const __m128i);
                let q = _mm_loadu_si128(ro.as_ptr().add(i) as *const __m128i);
                let dp = _mm_sub_epi8(_mm_max_epu8(va, p), _mm_min_epu8(va, p));
                let dq = _mm_sub_epi8(_mm_max_epu8(vb, q), _mm_min_epu8(vb, q));
                let cp = c.as_mut_ptr().add(i) as *mut __m128i;
                let lo = _mm_sub_epi16(_mm_unpacklo_epi8(dp, z), _mm_unpacklo_epi8(dq, z));
                let hi = _mm_sub_epi16(_mm_unpackhi_epi8(dp, z), _mm_unpackhi_epi8(dq, z));
                _mm_storeu_si128(cp, _mm_add_epi16(_mm_loadu_si128(cp), lo));
                _mm_storeu_si128(cp.add(1), _mm_add_epi16(_mm_loadu_si128(cp.add(1)), hi));
                i += 16;
            }
        }
    }

    /// `acc += add − sub`.
    #[inline(always)]
    pub fn slide(acc: &mut [i16], add: &[i16], sub: &[i16]) {
        let n = acc.len();
        assert!(n.is_multiple_of(8) && add.len() >= n && sub.len() >= n);
        // SAFETY: as in `update`.
        unsafe {
            let mut i = 0;
            while i < n {
                let ap = acc.as_mut_ptr().add(i) as *mut __m128i;
                let p = _mm_loadu_si128(add.as_ptr().add(i) as *const __m128i);
                let m = _mm_loadu_si128(sub.as_ptr().add(i) as *const __m128i);
                _mm_storeu_si128(ap, _mm_add_epi16(_mm_loadu_si128(ap), _mm_sub_epi16(p, m)));
                i += 8;
            }
        }
    }

    #[inline(always)]
    fn hmin(m: __m128i) -> i16 {
        // SAFETY: SSE2 is part of x86-64.
        unsafe {
            let m = _mm_min_epi16(m, _mm_shuffle_epi32(m, 0x4E));
            let m = _mm_min_epi16(m, _mm_shuffle_epi32(m, 0xB1));
            let m = _mm_min_epi16(m, _mm_shufflelo_epi16(m, 0xB1));
            _mm_extract_epi16(m, 0) as i16
        }
    }

    /// `rc = min(rc, c)`, `rd` the index of the winner (the earlier on a tie).
    #[inline(always)]
    pub fn lr_update(c: &[i16], idx: &[i16], rc: &mut [i16], rd: &mut [i16]) {
        let n = c.len();
        assert!(n.is_multiple_of(8) && idx.len() >= n && rc.len() >= n && rd.len() >= n);
        // SAFETY: as in `update`.
        unsafe {
            let mut i = 0;
            while i < n {
                let v = _mm_loadu_si128(c.as_ptr().add(i) as *const __m128i);
                let d = _mm_loadu_si128(idx.as_ptr().add(i) as *const __m128i);
                let rcp = rc.as_mut_ptr().add(i) as *mut __m128i;
                let rdp = rd.as_mut_ptr().add(i) as *mut __m128i;
                let old = _mm_loadu_si128(rcp);
                let better = _mm_cmpgt_epi16(old, v);
                let od = _mm_loadu_si128(rdp);
                _mm_storeu_si128(
                    rdp,
                    _mm_or_si128(_mm_and_si128(better, d), _mm_andnot_si128(better, od)),
                );
                _mm_storeu_si128(rcp, _mm_min_epi16(old, v));
                i += 8;
            }
        }
    }

    /// (best cost, its smallest index, the best cost more than one index away).
    #[inline(always)]
    pub fn winner(c: &[i16], idx: &[i16]) -> (i16, i16, i16) {
        let n = c.len();
        assert!(n.is_multiple_of(8) && n > 0 && idx.len() >= n);
        // SAFETY: as in `update`.
        unsafe {
            let ld = |s: &[i16], i: usize| _mm_loadu_si128(s.as_ptr().add(i) as *const __m128i);
            let max = _mm_set1_epi16(i16::MAX);
            let mut m = max;
            let mut i = 0;
            while i < n {
                m = _mm_min_epi16(m, ld(c, i));
                i += 8;
            }
            let best_cost = hmin(m);
            let vb = _mm_set1_epi16(best_cost);
            let mut bi = max;
            i = 0;
            while i < n {
                let eq = _mm_cmpeq_epi16(ld(c, i), vb);
                bi = _mm_min_epi16(
                    bi,
                    _mm_or_si128(_mm_and_si128(eq, ld(idx, i)), _mm_andnot_si128(eq, max)),
                );
                i += 8;
            }
            let best = hmin(bi);
            let (lo, hi) = (
                _mm_set1_epi16(best.wrapping_sub(2)),
                _mm_set1_epi16(best.wrapping_add(2)),
            );
            let mut s = max;
            i = 0;
            while i < n {
                let d = ld(idx, i);
                let far = _mm_or_si128(_mm_cmpgt_epi16(lo, d), _mm_cmpgt_epi16(d, hi));
                let far = _mm_or_si128(far, _mm_cmpeq_epi16(d, lo));
                let far = _mm_or_si128(far, _mm_cmpeq_epi16(d, hi));
                s = _mm_min_epi16(
                    s,
                    _mm_or_si128(_mm_and_si128(far, ld(c, i)), _mm_andnot_si128(far, max)),
                );
                i += 8;
            }
            (best_cost, best, hmin(s))
        }
    }
}

/// Portable versions of the kernels.
#[cfg(not(target_arch = "x86_64"))]
mod kern {
    pub fn update(c: &mut [i16], a: u8, rn: &[u8], b: u8, ro: &[u8]) {
        for ((c, p), q) in c.iter_mut().zip(rn).zip(ro) {
            *c = c
                .wrapping_add(a.abs_diff(*p) as i16)
                .wrapping_sub(b.abs_diff(*q) as i16);
        }
    }
    pub fn slide(acc: &mut [i16], add: &[i16], sub: &[i16]) {
        for ((a, p), m) in acc.iter_mut().zip(add).zip(sub) {
            *a = a.wrapping_add(p.wrapping_sub(*m));
        }
    }
    pub fn lr_update(c: &[i16], idx: &[i16], rc: &mut [i16], rd: &mut [i16]) {
        for (((c, d), rc), rd) in c.iter().zip(idx).zip(rc).zip(rd) {
            if *c < *rc {
                *rc = *c;
                *rd = *d;
            }
        }
    }
    pub fn winner(c: &[i16], idx: &[i16]) -> (i16, i16, i16) {
        let best_cost = c.iter().copied().fold(i16::MAX, i16::min);
        let best = c
            .iter()
            .zip(idx)
            .find(|(c, _)| **c == best_cost)
            .map(|(_, i)| *i)
            .unwrap_or(0);
        let second = c
            .iter()
            .zip(idx)
            .filter(|(_, i)| (**i - best).abs() > 1)
            .map(|(c, _)| *c)
            .fold(i16::MAX, i16::min);
        (best_cost, best, second)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 and AVX-512 paths (registers, masked left edge, a half register for odd
    /// multiples of 16) give exactly the portable/SSE2 path's disparities, for every
    /// disparity count they specialise and at a point step.
    #[test]
    fn the_avx2_and_avx512_paths_match_the_base_path() {
        #[cfg(target_arch = "x86_64")]
        if !std::arch::is_x86_feature_detected!("avx2") {
            return;
        }
        let rig = camera::Rig::load(&render::scenes::assets_dir()).unwrap();
        let (l, r) = (
            rig.get("stereo_left").unwrap().model.clone(),
            rig.get("stereo_right").unwrap().model.clone(),
        );
        let (w, h) = (l.intrinsics.width as usize, l.intrinsics.height as usize);
        // A texture with two depths: a near strip (large shift) over a far background.
        let tex = |x: f64, y: f64| {
            128.0 + 60.0 * (x / 3.1).sin() * (y / 4.3).cos() + 40.0 * ((x + 2.0 * y) / 7.7).sin()
        };
        let shift = |x: usize| if (300..420).contains(&x) { 57.4 } else { 11.3 };
        let left: Vec<u8> = (0..w * h)
            .map(|i| tex((i % w) as f64, (i / w) as f64).round() as u8)
            .collect();
        let right: Vec<u8> = (0..w * h)
            .map(|i| {
                let x = i % w;
                tex(x as f64 + shift(x), (i / w) as f64).round() as u8
            })
            .collect();
        let (lf, rf) = (
            Frame::packed(w, h, 1, &left).unwrap(),
            Frame::packed(w, h, 1, &right).unwrap(),
        );
        for (d, step) in [(32, 1), (48, 1), (64, 2), (80, 1), (96, 1), (112, 1)] {
            let cfg = StereoConfig {
                max_disparity: d,
                point_step: step,
                ..Default::default()
            };
            let mut m = StereoMatcher::new(&l, &r, cfg).unwrap();
            m.points(&lf, &rf).unwrap();
            let rows = cfg.block / 2..h - cfg.block / 2;
            m.disparity.fill(f32::NAN);
            m.match_blocks_with::<Base, 0>(rows.clone());
            let base = m.disparity.clone();
            let found = base.iter().filter(|v| v.is_finite()).count();
            assert!(found > 10_000, "d = {d}: {found} disparities");
            for kernel in [Kernel::Avx2, Kernel::Avx512] {
                if !kernel.supported() {
                    eprintln!("no {} on this CPU: not compared", kernel.name());
                    continue;
                }
                m.set_kernel(kernel).unwrap();
                m.disparity.fill(f32::NAN);
                m.match_blocks(rows.clone());
                for (i, (a, b)) in base.iter().zip(&m.disparity).enumerate() {
                    assert!(
                        a.to_bits() == b.to_bits(),
                        "d = {d}, step {step}: pixel ({}, {}): base {a}, {} {b}",
                        i % w,
                        i / w,
                        kernel.name()
                    );
                }
            }
        }
    }

    /// The speckle filter by runs clears exactly what the flood fill clears, on random
    /// disparity fields (blocks of near-equal disparities, steps between them, noise that joins
    /// and splits regions, holes), over several region sizes and row ranges.
    #[test]
    fn the_speckle_filter_by_runs_matches_the_flood_fill() {
        let rig = camera::Rig::load(&render::scenes::assets_dir()).unwrap();
        let (l, r) = (
            &rig.get("stereo_left").unwrap().model,
            &rig.get("stereo_right").unwrap().model,
        );
        let (w, h) = (l.intrinsics.width as usize, l.intrinsics.height as usize);
        let mut m = StereoMatcher::new(l, r, StereoConfig::default()).unwrap();
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut fields = Vec::new();
        for holes in [0.05, 0.3, 0.6] {
            // Blocks of a few px with random levels; within a block a ramp of up to 1 px a
            // step, so that regions join and split in every way.
            let (bw, bh) = (3 + (rnd() * 9.0) as usize, 2 + (rnd() * 7.0) as usize);
            let levels: Vec<f32> = (0..(w / bw + 1) * (h / bh + 1))
                .map(|_| (rnd() * 6.0) as f32)
                .collect();
            let f: Vec<f32> = (0..w * h)
                .map(|i| {
                    let (x, y) = (i % w, i / w);
                    if rnd() < holes {
                        f32::NAN
                    } else {
                        levels[(y / bh) * (w / bw + 1) + x / bw] + (rnd() * 1.2) as f32
                    }
                })
                .collect();
            fields.push(f);
        }
        for (k, f) in fields.iter().enumerate() {
            for need in [2, 5, 40, 400] {
                for rows in [0..h, 37..301] {
                    m.cfg.min_region = need;
                    m.disparity.copy_from_slice(f);
                    for v in m.disparity[..rows.start * w].iter_mut() {
                        *v = f32::NAN;
                    }
                    for v in m.disparity[rows.end * w..].iter_mut() {
                        *v = f32::NAN;
                    }
                    let before = m.disparity.clone();
                    m.despeckle_fill(rows.clone());
                    let fill = m.disparity.clone();
                    m.disparity.copy_from_slice(&before);
                    m.despeckle_runs(rows.clone());
                    let cleared = fill.iter().filter(|v| v.is_nan()).count()
                        - before.iter().filter(|v| v.is_nan()).count();
                    assert!(
                        need < 5 || cleared > 100,
                        "field {k}, {need}: {cleared} cleared"
                    );
                    for (i, (a, b)) in fill.iter().zip(&m.disparity).enumerate() {
                        assert!(
                            a.to_bits() == b.to_bits(),
                            "field {k}, min_region {need}, rows {rows:?}: ({}, {}): fill {a}, runs {b}",
                            i % w,
                            i / w
                        );
                    }
                }
            }
        }
    }

    /// The AVX2 rectification gives the scalar one's bytes, for packed frames and frames with
    /// a stride, over all rows and a band of them (whose other rows it leaves alone).
    #[test]
    fn the_avx2_rectification_matches_the_scalar_one() {
        if !Kernel::Avx2.supported() {
            eprintln!("no avx2 on this CPU: not compared");
            return;
        }
        let rig = camera::Rig::load(&render::scenes::assets_dir()).unwrap();
        let (l, r) = (
            &rig.get("stereo_left").unwrap().model,
            &rig.get("stereo_right").unwrap().model,
        );
        let (w, h) = (l.intrinsics.width as usize, l.intrinsics.height as usize);
        let mut m = StereoMatcher::new(l, r, StereoConfig::default()).unwrap();
        // Two pixels of the band sample the raw image's bottom-right corner, where a gather
        // of 4 bytes would read past a tight frame's end (done one by one).
        for (j, ax, ay) in [(150 * w + 7, 100u16, 200u16), (150 * w + 8, 256, 256)] {
            m.taps[0][j] = Tap {
                x: (w - 2) as u16,
                y: (h - 2) as u16,
                ax,
                ay,
            };
            m.tap_wx[0][j] = (256 - ax as u32) | (ax as u32) << 16;
            m.tap_wy[0][j] = (256 - ay as u32) | (ay as u32) << 16;
            m.valid[0][j] = 1;
        }
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        for stride in [w, w + 13] {
            let raw: Vec<Vec<u8>> = (0..2)
                .map(|_| {
                    (0..stride * h)
                        .map(|_| {
                            seed ^= seed << 13;
                            seed ^= seed >> 7;
                            seed ^= seed << 17;
                            (seed >> 56) as u8
                        })
                        .collect()
                })
                .collect();
            // The frames end right after the last row's pixels (the tightest buffer).
            let len = stride * (h - 1) + w;
            let frame = |px| Frame {
                width: w,
                height: h,
                stride,
                bpp: 1,
                pixels: px,
            };
            let (lf, rf) = (frame(&raw[0][..len]), frame(&raw[1][..len]));
            for rows in [0..h, 101..203] {
                let mut out = Vec::new();
                for k in [Kernel::Portable, Kernel::Avx2] {
                    m.set_kernel(k).unwrap();
                    for e in &mut m.rectified {
                        e.fill(7);
                    }
                    m.remap(0, &lf, rows.clone());
                    m.remap(1, &rf, rows.clone());
                    out.push(m.rectified.clone());
                }
                assert_eq!(m.tap_edge[0], [150 * w as u32 + 7, 150 * w as u32 + 8]);
                for eye in 0..2 {
                    let (a, b) = (&out[0][eye], &out[1][eye]);
                    let differ = a.iter().zip(b).filter(|(a, b)| a != b).count();
                    assert_eq!(differ, 0, "stride {stride}, rows {rows:?}, eye {eye}");
                    let seen = a.iter().filter(|&&v| v != 7).count();
                    assert!(seen > rows.len() * w / 2, "{seen}");
                }
            }
        }
    }

    /// The texture measure is the block's sum of |prefiltered − cap|, by brute force.
    #[test]
    fn the_texture_sums_are_the_blocks_sums() {
        let rig = camera::Rig::load(&render::scenes::assets_dir()).unwrap();
        let (l, r) = (
            &rig.get("stereo_left").unwrap().model,
            &rig.get("stereo_right").unwrap().model,
        );
        let (w, h) = (l.intrinsics.width as usize, l.intrinsics.height as usize);
        let mut m = StereoMatcher::new(l, r, StereoConfig::default()).unwrap();
        let (rb, cap) = (m.cfg.block / 2, m.cfg.prefilter_cap as i32);
        let mut seed = 0x1234_5678_9abc_def1u64;
        for v in m.filt_left.iter_mut() {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            *v = ((seed >> 40) % (2 * cap as u64 + 1)) as u8;
        }
        let rows = 40..120;
        m.texture_sums(rows.clone());
        let mut checked = 0;
        for y in rows.start + rb..rows.end - rb {
            for x in rb..w - rb {
                let mut want = 0u32;
                for j in y - rb..=y + rb {
                    for i in x - rb..=x + rb {
                        want += (m.filt_left[j * w + i] as i32 - cap).unsigned_abs();
                    }
                }
                assert_eq!(m.texture[y * w + x], want, "({x}, {y})");
                checked += 1;
            }
        }
        assert!(checked > 30_000 && h > rows.end);
    }

    /// Another matcher's disparity becomes points exactly as the matcher's own does; a
    /// disparity of the wrong size is an error.
    #[test]
    fn points_from_a_given_disparity_are_the_matchers_own() {
        let rig = camera::Rig::load(&render::scenes::assets_dir()).unwrap();
        let (l, r) = (
            &rig.get("stereo_left").unwrap().model,
            &rig.get("stereo_right").unwrap().model,
        );
        let (w, h) = (l.intrinsics.width as usize, l.intrinsics.height as usize);
        let tex = |x: f64, y: f64| 128.0 + 60.0 * (x / 3.1).sin() * (y / 4.3).cos();
        let left: Vec<u8> = (0..w * h)
            .map(|i| tex((i % w) as f64, (i / w) as f64).round() as u8)
            .collect();
        let right: Vec<u8> = (0..w * h)
            .map(|i| tex((i % w) as f64 + 17.3, (i / w) as f64).round() as u8)
            .collect();
        let (lf, rf) = (
            Frame::packed(w, h, 1, &left).unwrap(),
            Frame::packed(w, h, 1, &right).unwrap(),
        );
        let mut m = StereoMatcher::new(l, r, StereoConfig::default()).unwrap();
        let own = m.points(&lf, &rf).unwrap().to_vec();
        assert!(own.len() > 10_000, "{}", own.len());
        let d = m.disparity().to_vec();
        let mut other = StereoMatcher::new(l, r, StereoConfig::default()).unwrap();
        assert_eq!(other.points_from_disparity(&d).unwrap(), &own[..]);
        assert!(other.points_from_disparity(&d[1..]).is_err());
    }

    /// A kernel the CPU lacks is refused with a message, not run.
    #[test]
    fn a_kernel_the_cpu_lacks_is_refused() {
        let rig = camera::Rig::load(&render::scenes::assets_dir()).unwrap();
        let (l, r) = (
            &rig.get("stereo_left").unwrap().model,
            &rig.get("stereo_right").unwrap().model,
        );
        let mut m = StereoMatcher::new(l, r, StereoConfig::default()).unwrap();
        assert_eq!(m.kernel(), Kernel::best());
        m.set_kernel(Kernel::Portable).unwrap();
        assert_eq!(m.kernel(), Kernel::Portable);
        for k in [Kernel::Avx2, Kernel::Avx512] {
            let res = m.set_kernel(k);
            assert_eq!(res.is_ok(), k.supported(), "{}", k.name());
            if let Err(e) = res {
                assert!(e.to_string().contains(k.name()), "{e}");
            }
        }
    }
}
