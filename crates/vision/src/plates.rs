//! Target plates in a colour frame: colour classification (red in both hue bands, through
//! 0°, and green), connected components over pixel runs, filters on the size and shape a
//! plate has at the range the pose predicts, and the plate's world position on the plate
//! plane with a covariance.
//!
//! # Steps
//! 1. **Classification** ([`Classifier`]): a pixel is red or green when its HSV hue lies in
//!    the band, its saturation and value above the minimums; evaluated in integers (no
//!    division: `60 (g − b) ≤ h (max − min)` and so on), exactly the HSV test of the band
//!    (limits in whole degrees and hundredths).
//! 2. **Components** ([`PlateDetector::blobs`]): each row's runs of one class, joined to the
//!    previous row's runs of the same class that touch them (8-connectivity) by union-find;
//!    per component its pixel count, bounding box, first and second moments.
//! 3. **Geometry** ([`PlateDetector::detect`]): the centroid's ray (undistorted with the
//!    camera model) meets the plate plane `z = plate_height`; the area a whole plate has there
//!    (`π r² |det J|`, `J` the plane-to-pixel Jacobian, distortion included) gives the
//!    visible fraction. A whole plate (inside the image, 0.85–1.8 of the expected area and
//!    ellipse-shaped) is placed at its centroid's ray. A plate cut by the image edge or partly
//!    hidden is placed by a robust fit of a circle of the plate's radius to its outline's rays
//!    on the plane (edge pixels left out). Blobs of the wrong size, a poor circle, beyond the
//!    range cut or above the camera are dropped, each with a counted reason ([`Rejects`]).
//! 4. **Covariance**: pixel noise through `J⁻¹`, the pose's covariance through the numerical
//!    Jacobian of the intersection with respect to the camera's position and small rotations,
//!    plus a floor for what the model leaves out (plate height, fit).
//!
//! The plate is a uniform disc, so its image gives no heading: [`Plate::heading`] is NaN.

use crate::{Frame, VisionError};
use camera::{CameraModel, CameraPose};
use msgs::color;
use nalgebra::{Matrix2, Matrix2x3, Rotation3, Vector2, Vector3};

/// An HSV band of plate pixels (8-bit RGB converted to HSV; hue in degrees).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HueBand {
    /// Lowest hue `[deg]`, in [-180, 360); negative for a band through 0° (red: −20).
    pub hue_from: f64,
    /// Highest hue `[deg]` (> `hue_from`, at most 60° from the band's primary).
    pub hue_to: f64,
    /// Minimum saturation `(max − min) / max` `[-]`, in (0, 1].
    pub min_saturation: f64,
    /// Minimum value `max / 255` `[-]`, in [0, 1].
    pub min_value: f64,
}

/// Plate detection settings (`vision.toml [plates]`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlateConfig {
    /// Red plates: hue about 0°, both sides of it `[deg]`.
    pub red: HueBand,
    /// Green plates: hue about 120° `[deg]`.
    pub green: HueBand,
    /// Plate radius `[m]`.
    pub plate_radius: f64,
    /// Height of the plate plane above the floor `[m]`.
    pub plate_height: f64,
    /// Fewest pixels of a plate `[px]`.
    pub min_pixels: u32,
    /// Smallest visible fraction of a plate (area over a whole plate's at that range) `[-]`.
    pub min_visible: f64,
    /// Largest area over a whole plate's `[-]` (merged blobs, other red or green things).
    pub max_area_ratio: f64,
    /// Largest RMS distance of the outline from the fitted circle, on the plane `[m]`.
    pub max_fit_rms: f64,
    /// Range cut from the camera to the plate `[m]`.
    pub max_range: f64,
    /// Centroid noise σ `[px]`.
    pub pixel_sigma: f64,
    /// Position noise σ the model leaves out (plate height, fit), per axis `[m]`.
    pub model_sigma: f64,
}

impl Default for PlateConfig {
    fn default() -> Self {
        PlateConfig {
            red: HueBand {
                hue_from: -25.0,
                hue_to: 25.0,
                min_saturation: 0.45,
                min_value: 0.15,
            },
            green: HueBand {
                hue_from: 95.0,
                hue_to: 175.0,
                min_saturation: 0.40,
                min_value: 0.15,
            },
            plate_radius: 0.15,
            plate_height: 0.10,
            min_pixels: 10,
            min_visible: 0.30,
            max_area_ratio: 1.8,
            max_fit_rms: 0.025,
            max_range: 9.0,
            pixel_sigma: 0.5,
            model_sigma: 0.015,
        }
    }
}

impl PlateConfig {
    /// Checks every field's range; the error names the field.
    pub fn validate(&self) -> Result<(), VisionError> {
        let bad = |f: &str, v: f64| {
            Err(VisionError::Config(format!(
                "plates.{f} = {v} is out of range"
            )))
        };
        for (name, b, primary) in [("red", &self.red, 0.0), ("green", &self.green, 120.0)] {
            if !(b.hue_from < b.hue_to) || b.hue_from < primary - 60.0 || b.hue_to > primary + 60.0
            {
                return bad(&format!("{name}.hue_from/hue_to"), b.hue_from);
            }
            if !(b.min_saturation > 0.0 && b.min_saturation <= 1.0) {
                return bad(&format!("{name}.min_saturation"), b.min_saturation);
            }
            if !(0.0..=1.0).contains(&b.min_value) {
                return bad(&format!("{name}.min_value"), b.min_value);
            }
        }
        for (f, v, ok) in [
            ("plate_radius", self.plate_radius, self.plate_radius > 0.0),
            (
                "plate_height",
                self.plate_height,
                self.plate_height.is_finite(),
            ),
            (
                "min_visible",
                self.min_visible,
                (0.0..=1.0).contains(&self.min_visible),
            ),
            (
                "max_area_ratio",
                self.max_area_ratio,
                self.max_area_ratio > 1.0,
            ),
            ("max_fit_rms", self.max_fit_rms, self.max_fit_rms > 0.0),
            ("max_range", self.max_range, self.max_range > 0.0),
            ("pixel_sigma", self.pixel_sigma, self.pixel_sigma > 0.0),
            ("model_sigma", self.model_sigma, self.model_sigma >= 0.0),
        ] {
            if !ok || !v.is_finite() {
                return bad(f, v);
            }
        }
        if self.min_pixels == 0 {
            return bad("min_pixels", 0.0);
        }
        Ok(())
    }
}

/// The integer form of a [`HueBand`] for one primary (16-bit arithmetic throughout, so that
/// the per-pixel test vectorises).
#[derive(Debug, Clone, Copy)]
struct BandQ {
    /// Hue limits relative to the primary, `[deg]` (−60..60).
    lo: i16,
    hi: i16,
    /// `min_saturation · 100`.
    s: i16,
    /// `min_value · 100 · 255`.
    v: i16,
}

/// The per-pixel colour test of both bands, in integers.
#[derive(Debug, Clone, Copy)]
pub struct Classifier {
    red: BandQ,
    green: BandQ,
}

/// Pixel classes of [`Classifier::classify`].
pub mod class {
    /// Neither colour.
    pub const NONE: u8 = 0;
    /// Red plate colour.
    pub const RED: u8 = 1;
    /// Green plate colour.
    pub const GREEN: u8 = 2;
}

impl Classifier {
    /// The test of `cfg`'s bands (saturation and value limits rounded to hundredths, hue
    /// limits to whole degrees).
    pub fn new(cfg: &PlateConfig) -> Classifier {
        let q = |b: &HueBand, primary: f64| BandQ {
            lo: (b.hue_from - primary).round() as i16,
            hi: (b.hue_to - primary).round() as i16,
            s: (b.min_saturation * 100.0).round() as i16,
            v: ((b.min_value * 100.0).round() * 255.0) as i16,
        };
        Classifier {
            red: q(&cfg.red, 0.0),
            green: q(&cfg.green, 120.0),
        }
    }

    /// The class of one 8-bit RGB pixel ([`class`]).
    #[inline(always)]
    pub fn classify(&self, r: u8, g: u8, b: u8) -> u8 {
        let (r, g, b) = (r as i16, g as i16, b as i16);
        let mx = r.max(g).max(b);
        let mn = r.min(g).min(b);
        let c = mx - mn;
        // Red: max is r, hue = 60 (g − b) / c; green: max is g, hue − 120 = 60 (b − r) / c.
        // `&` rather than `&&`: no branches, so the loop vectorises.
        let (hr, hg) = (60 * (g - b), 60 * (b - r));
        let red = (mx == r)
            & (c > 0)
            & (100 * c >= self.red.s * mx)
            & (100 * mx >= self.red.v)
            & (hr <= self.red.hi * c)
            & (hr >= self.red.lo * c);
        let green = (mx == g)
            & (mx > r)
            & (c > 0)
            & (100 * c >= self.green.s * mx)
            & (100 * mx >= self.green.v)
            & (hg <= self.green.hi * c)
            & (hg >= self.green.lo * c);
        (red as u8) | ((green as u8) << 1)
    }

    /// Classes of a row of RGB pixels into `out` (one byte per pixel).
    #[inline(never)]
    pub fn classify_row(&self, rgb: &[u8], out: &mut [u8]) {
        for (p, o) in rgb.chunks_exact(3).zip(out.iter_mut()) {
            *o = self.classify(p[0], p[1], p[2]);
        }
    }
}

/// A run of same-class pixels in one row.
#[derive(Debug, Clone, Copy)]
struct Run {
    y: u16,
    x0: u16,
    /// Inclusive.
    x1: u16,
    class: u8,
}

/// A connected component of one colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// [`class`] of its pixels.
    pub class: u8,
    /// Pixels `[px]`.
    pub pixels: u32,
    /// Mean pixel position (OpenCV convention: the top-left pixel's centre is (0, 0)) `[px]`.
    pub centroid: [f64; 2],
    /// Central second moments `(μxx, μyy, μxy)` per pixel `[px²]`.
    pub moments: [f64; 3],
    /// Bounding box `(x0, y0, x1, y1)`, inclusive `[px]`.
    pub bbox: [u32; 4],
    /// Touches the image's border.
    pub at_border: bool,
    /// Its index in the detector's blob list (the runs' labels).
    index: u32,
}

/// Why blobs were not plates, counted over the detector's life.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rejects {
    /// Fewer than `min_pixels`.
    pub small: u64,
    /// The centroid's ray does not meet the plate plane ahead (above the horizon, or the
    /// camera below the plates).
    pub no_ground: u64,
    /// Farther than `max_range`.
    pub range: u64,
    /// Larger than `max_area_ratio` of a whole plate.
    pub too_large: u64,
    /// Less visible than `min_visible`.
    pub too_small: u64,
    /// The outline is not the plate's circle.
    pub shape: u64,
    /// A second blob on the same plate (merged into the larger one).
    pub duplicate: u64,
}

/// The pose uncertainty of the camera, for the covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseCovariance {
    /// Position covariance, world ENU `[m²]` (row-major 3×3).
    pub position: [[f64; 3]; 3],
    /// Attitude covariance of small rotations about world ENU x, y, z `[rad²]` (row-major 3×3).
    pub attitude: [[f64; 3]; 3],
}

impl PoseCovariance {
    /// No pose uncertainty (the truth pose).
    pub const EXACT: PoseCovariance = PoseCovariance {
        position: [[0.0; 3]; 3],
        attitude: [[0.0; 3]; 3],
    };

    /// Isotropic position σ `[m]` and attitude σ `[rad]`.
    pub fn isotropic(position_sigma: f64, attitude_sigma: f64) -> PoseCovariance {
        let d = |s: f64| {
            let v = s * s;
            [[v, 0.0, 0.0], [0.0, v, 0.0], [0.0, 0.0, v]]
        };
        PoseCovariance {
            position: d(position_sigma),
            attitude: d(attitude_sigma),
        }
    }
}

/// A detected plate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plate {
    /// `msgs::color`.
    pub color: u32,
    /// Plate centre, world ENU `[m]` (z = the plate plane).
    pub position: [f64; 3],
    /// Heading, world ENU `[rad]`: always NaN (a uniform disc shows none).
    pub heading: f64,
    /// Row-major 2×2 covariance of (x, y), world ENU `[m²]`.
    pub covariance: [f64; 4],
    /// The blob's centroid `[px]`.
    pub pixel: [f64; 2],
    /// Pixels `[px]`.
    pub pixels: u32,
    /// Visible fraction: area over a whole plate's at that range `[-]`.
    pub visible: f64,
    /// Distance from the camera's centre `[m]`.
    pub range: f64,
    /// Placed by the circle fit (cut or hidden plate) rather than the centroid.
    pub fitted: bool,
    /// Confidence in [0, 1] `[-]`: the visible fraction, capped at 1.
    pub confidence: f64,
}

/// The plate detector of one camera size: its buffers are reused frame to frame.
#[derive(Debug, Clone)]
pub struct PlateDetector {
    cfg: PlateConfig,
    classifier: Classifier,
    runs: Vec<Run>,
    parent: Vec<u32>,
    /// Blob index of each run.
    labels: Vec<u32>,
    /// Classes of the row being scanned.
    row_class: Vec<u8>,
    blobs: Vec<Blob>,
    rejects: Rejects,
    width: usize,
    height: usize,
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[i as usize];
        parent[i as usize] = parent[p as usize];
        i = p;
    }
    i
}

impl PlateDetector {
    /// A detector with `cfg` (validated).
    pub fn new(cfg: PlateConfig) -> Result<PlateDetector, VisionError> {
        cfg.validate()?;
        Ok(PlateDetector {
            classifier: Classifier::new(&cfg),
            cfg,
            runs: Vec::with_capacity(4096),
            parent: Vec::with_capacity(4096),
            labels: Vec::with_capacity(4096),
            row_class: Vec::new(),
            blobs: Vec::with_capacity(64),
            rejects: Rejects::default(),
            width: 0,
            height: 0,
        })
    }

    /// The settings.
    pub fn config(&self) -> &PlateConfig {
        &self.cfg
    }

    /// Blobs rejected so far, by reason.
    pub fn rejects(&self) -> Rejects {
        self.rejects
    }

    /// Colour classification and connected components of an RGB frame: every red or green
    /// component (no size filter), in order of first appearance (top to bottom).
    pub fn blobs(&mut self, frame: &Frame<'_>) -> Result<&[Blob], VisionError> {
        if frame.bpp != 3 {
            return Err(VisionError::Format {
                found: msgs::pixel_format::MONO8,
                expected: msgs::pixel_format::RGB8,
            });
        }
        if frame.width > u16::MAX as usize || frame.height > u16::MAX as usize {
            return Err(VisionError::Size {
                found: (frame.width as u32, frame.height as u32),
                expected: (u16::MAX as u32, u16::MAX as u32),
            });
        }
        self.width = frame.width;
        self.height = frame.height;
        self.runs.clear();
        self.parent.clear();
        let cls = self.classifier;
        let mut prev = 0..0;
        self.row_class.resize(frame.width, 0);
        for y in 0..frame.height {
            let start = self.runs.len();
            let mut row_class = std::mem::take(&mut self.row_class);
            cls.classify_row(frame.row(y), &mut row_class);
            // Runs: skip eight background pixels at a time.
            let mut cur = class::NONE;
            let mut x0 = 0usize;
            let mut x = 0usize;
            let w = frame.width;
            while x < w {
                if cur == class::NONE && x + 8 <= w {
                    let word = u64::from_ne_bytes(row_class[x..x + 8].try_into().unwrap());
                    if word == 0 {
                        x += 8;
                        continue;
                    }
                }
                let c = row_class[x];
                if c != cur {
                    if cur != class::NONE {
                        self.push_run(y, x0, x - 1, cur);
                    }
                    cur = c;
                    x0 = x;
                }
                x += 1;
            }
            if cur != class::NONE {
                self.push_run(y, x0, w - 1, cur);
            }
            self.row_class = row_class;
            let this = start..self.runs.len();
            // Join with the previous row's runs that touch (8-connectivity), same class.
            let mut j = prev.start;
            for i in this.clone() {
                let r = self.runs[i];
                while j < prev.end && (self.runs[j].x1 as usize) + 1 < r.x0 as usize {
                    j += 1;
                }
                let mut k = j;
                while k < prev.end && (self.runs[k].x0 as usize) <= r.x1 as usize + 1 {
                    if self.runs[k].class == r.class {
                        let a = find(&mut self.parent, i as u32);
                        let b = find(&mut self.parent, k as u32);
                        if a != b {
                            let (lo, hi) = (a.min(b), a.max(b));
                            self.parent[hi as usize] = lo;
                        }
                    }
                    k += 1;
                }
            }
            prev = this;
        }
        // Moments per root.
        self.blobs.clear();
        let mut acc: Vec<[f64; 6]> = Vec::new();
        let mut index: Vec<u32> = vec![u32::MAX; self.runs.len()];
        self.labels.clear();
        for i in 0..self.runs.len() {
            let root = find(&mut self.parent, i as u32) as usize;
            let r = self.runs[i];
            if index[root] == u32::MAX {
                index[root] = self.blobs.len() as u32;
                self.blobs.push(Blob {
                    class: r.class,
                    pixels: 0,
                    centroid: [0.0; 2],
                    moments: [0.0; 3],
                    bbox: [u32::MAX, u32::MAX, 0, 0],
                    at_border: false,
                    index: self.blobs.len() as u32,
                });
                acc.push([0.0; 6]);
            }
            let b = index[root] as usize;
            self.labels.push(b as u32);
            let (x0, x1, y) = (r.x0 as f64, r.x1 as f64, r.y as f64);
            let n = x1 - x0 + 1.0;
            let sx = n * (x0 + x1) / 2.0;
            let s2 = |m: f64| m * (m + 1.0) * (2.0 * m + 1.0) / 6.0;
            let sxx = s2(x1) - s2(x0 - 1.0);
            let a = &mut acc[b];
            a[0] += n;
            a[1] += sx;
            a[2] += n * y;
            a[3] += sxx;
            a[4] += n * y * y;
            a[5] += sx * y;
            let bl = &mut self.blobs[b];
            bl.bbox[0] = bl.bbox[0].min(r.x0 as u32);
            bl.bbox[1] = bl.bbox[1].min(r.y as u32);
            bl.bbox[2] = bl.bbox[2].max(r.x1 as u32);
            bl.bbox[3] = bl.bbox[3].max(r.y as u32);
        }
        let (w, h) = (frame.width as u32, frame.height as u32);
        for (bl, a) in self.blobs.iter_mut().zip(&acc) {
            let n = a[0];
            let (mx, my) = (a[1] / n, a[2] / n);
            bl.pixels = n as u32;
            bl.centroid = [mx, my];
            bl.moments = [a[3] / n - mx * mx, a[4] / n - my * my, a[5] / n - mx * my];
            bl.at_border =
                bl.bbox[0] == 0 || bl.bbox[1] == 0 || bl.bbox[2] + 1 >= w || bl.bbox[3] + 1 >= h;
        }
        Ok(&self.blobs)
    }

    #[inline]
    fn push_run(&mut self, y: usize, x0: usize, x1: usize, class: u8) {
        let i = self.runs.len() as u32;
        self.runs.push(Run {
            y: y as u16,
            x0: x0 as u16,
            x1: x1 as u16,
            class,
        });
        self.parent.push(i);
    }

    /// The plates of an RGB frame of `camera` at `pose` (the camera's pose in the world, from
    /// the vehicle's estimate), with `pose_cov` the estimate's uncertainty.
    pub fn detect(
        &mut self,
        frame: &Frame<'_>,
        camera: &CameraModel,
        pose: &CameraPose,
        pose_cov: &PoseCovariance,
    ) -> Result<Vec<Plate>, VisionError> {
        let k = &camera.intrinsics;
        if (frame.width as u32, frame.height as u32) != (k.width, k.height) {
            return Err(VisionError::Size {
                found: (frame.width as u32, frame.height as u32),
                expected: (k.width, k.height),
            });
        }
        self.blobs(frame)?;
        let cfg = self.cfg;
        let mut plates: Vec<Plate> = Vec::new();
        let blobs = std::mem::take(&mut self.blobs);
        for bl in &blobs {
            if bl.pixels < cfg.min_pixels {
                self.rejects.small += 1;
                continue;
            }
            let Some(p) = self.plate_of(bl, camera, pose, pose_cov) else {
                continue;
            };
            // The same plate in two blobs (a glare streak through it): keep the larger.
            if let Some(q) = plates.iter_mut().find(|q| {
                q.color == p.color
                    && (q.position[0] - p.position[0]).hypot(q.position[1] - p.position[1])
                        < cfg.plate_radius * 1.5
            }) {
                self.rejects.duplicate += 1;
                if p.pixels > q.pixels {
                    *q = p;
                }
                continue;
            }
            plates.push(p);
        }
        self.blobs = blobs;
        Ok(plates)
    }

    fn plate_of(
        &mut self,
        bl: &Blob,
        camera: &CameraModel,
        pose: &CameraPose,
        pose_cov: &PoseCovariance,
    ) -> Option<Plate> {
        let cfg = self.cfg;
        let k = &camera.intrinsics;
        let h = cfg.plate_height;
        let Some(c0) = on_plane(k, pose, bl.centroid, h) else {
            self.rejects.no_ground += 1;
            return None;
        };
        let range0 = (c0 - pose.position).norm();
        if range0 > cfg.max_range + cfg.plate_radius {
            self.rejects.range += 1;
            return None;
        }
        let Some(j0) = plane_jacobian(k, pose, c0) else {
            self.rejects.no_ground += 1;
            return None;
        };
        let whole = std::f64::consts::PI * cfg.plate_radius.powi(2) * j0.determinant().abs();
        let ratio = bl.pixels as f64 / whole;
        if ratio > cfg.max_area_ratio {
            self.rejects.too_large += 1;
            return None;
        }
        // An ellipse of n pixels has n = 4π √det(Σ); other shapes (lines, corners) do not.
        let det = bl.moments[0] * bl.moments[1] - bl.moments[2] * bl.moments[2];
        let fill = bl.pixels as f64 / (4.0 * std::f64::consts::PI * det.max(1e-9).sqrt());
        // The second moments a whole plate has there: J (r²/4) Jᵀ plus a pixel's 1/12.
        let sig = j0 * j0.transpose() * (cfg.plate_radius * cfg.plate_radius / 4.0)
            + Matrix2::identity() / 12.0;
        let blob_sig = Matrix2::new(bl.moments[0], bl.moments[2], bl.moments[2], bl.moments[1]);
        let shape_ok = sig.try_inverse().is_some_and(|si| {
            let m = si * blob_sig;
            let (tr, det) = (m.trace(), m.determinant());
            let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
            tr / 2.0 - disc >= 0.6 && tr / 2.0 + disc <= 1.6
        });
        let complete = !bl.at_border && ratio >= 0.85 && (0.8..1.25).contains(&fill) && shape_ok;
        let (centre, fitted) = if complete {
            (c0, false)
        } else {
            match self.fit_circle(bl, k, pose, c0) {
                Some(c) => (c, true),
                None => {
                    self.rejects.shape += 1;
                    return None;
                }
            }
        };
        // The visible fraction at the fitted centre's range.
        let j = plane_jacobian(k, pose, centre).unwrap_or(j0);
        let whole = std::f64::consts::PI * cfg.plate_radius.powi(2) * j.determinant().abs();
        let visible = bl.pixels as f64 / whole;
        if visible < cfg.min_visible {
            self.rejects.too_small += 1;
            return None;
        }
        // A fitted plate must fill most of its circle's part inside the image (a strip of a
        // coloured line does not; a plate hidden by more than that is let go).
        if fitted && visible < 0.6 * inside_fraction(k, pose, centre, cfg.plate_radius) {
            self.rejects.shape += 1;
            return None;
        }
        let range = (centre - pose.position).norm();
        if range > cfg.max_range {
            self.rejects.range += 1;
            return None;
        }
        let cov = self.covariance(pose, pose_cov, centre, &j, fitted);
        Some(Plate {
            color: if bl.class == class::RED {
                color::RED
            } else {
                color::GREEN
            },
            position: [centre.x, centre.y, h],
            heading: f64::NAN,
            covariance: cov,
            pixel: bl.centroid,
            pixels: bl.pixels,
            visible,
            range,
            fitted,
            confidence: visible.min(1.0),
        })
    }

    /// Robust (Huber) fit of a circle of the plate's radius to the blob's outline on the
    /// plate plane: the outer edges of its runs, left out where they are the image's border.
    fn fit_circle(
        &self,
        bl: &Blob,
        k: &camera::Intrinsics,
        pose: &CameraPose,
        start: Vector3<f64>,
    ) -> Option<Vector3<f64>> {
        let h = self.cfg.plate_height;
        let r = self.cfg.plate_radius;
        let (w, hgt) = (self.width as u16, self.height as u16);
        let mut pts: Vec<Vector2<f64>> = Vec::new();
        let (mut top, mut bottom) = (u16::MAX, 0u16);
        for (i, run) in self.runs.iter().enumerate() {
            if self.labels[i] != bl.index {
                continue;
            }
            top = top.min(run.y);
            bottom = bottom.max(run.y);
            let y = run.y as f64;
            if run.x0 > 0
                && let Some(p) = on_plane(k, pose, [run.x0 as f64 - 0.5, y], h)
            {
                pts.push(p.xy());
            }
            if run.x1 + 1 < w
                && let Some(p) = on_plane(k, pose, [run.x1 as f64 + 0.5, y], h)
            {
                pts.push(p.xy());
            }
        }
        // The top and bottom rows' pixels, unless on the border.
        for (i, run) in self.runs.iter().enumerate() {
            if self.labels[i] != bl.index {
                continue;
            }
            let edge = if run.y == top && top > 0 {
                -0.5
            } else if run.y == bottom && bottom + 1 < hgt {
                0.5
            } else {
                continue;
            };
            for x in run.x0..=run.x1 {
                if let Some(p) = on_plane(k, pose, [x as f64, run.y as f64 + edge], h) {
                    pts.push(p.xy());
                }
            }
        }
        if pts.len() < 6 {
            return None;
        }
        let mut c = start.xy();
        let delta = 0.01;
        for _ in 0..20 {
            let (mut a, mut g) = (Matrix2::zeros(), Vector2::zeros());
            for p in &pts {
                let d = c - p;
                let n = d.norm().max(1e-9);
                let res = n - r;
                let jr = d / n;
                let wgt = if res.abs() <= delta {
                    1.0
                } else {
                    delta / res.abs()
                };
                a += wgt * jr * jr.transpose();
                g += wgt * jr * res;
            }
            let step = (a + Matrix2::identity() * 1e-9).try_inverse()? * g;
            c -= step;
            if step.norm() < 1e-5 {
                break;
            }
        }
        // Inlier RMS: the outline of an occluded plate has an occluder's edge too, so judge the
        // best 70 % of the points.
        let mut res: Vec<f64> = pts.iter().map(|p| ((c - p).norm() - r).abs()).collect();
        res.sort_by(|a, b| a.total_cmp(b));
        let keep = (res.len() * 7).div_ceil(10);
        let rms = (res[..keep].iter().map(|v| v * v).sum::<f64>() / keep as f64).sqrt();
        // Every outline point must lie on or inside the circle (a line or a bigger object does
        // not), within the fit's tolerance.
        let outside = res
            .iter()
            .zip(&pts)
            .filter(|(_, p)| (c - *p).norm() > r * 1.25)
            .count();
        if rms > self.cfg.max_fit_rms || outside * 10 > pts.len() {
            return None;
        }
        Some(Vector3::new(c.x, c.y, h))
    }

    fn covariance(
        &self,
        pose: &CameraPose,
        pose_cov: &PoseCovariance,
        centre: Vector3<f64>,
        j: &Matrix2<f64>,
        fitted: bool,
    ) -> [f64; 4] {
        let cfg = &self.cfg;
        // Pixel noise on the plane; a fit (fewer, one-sided points) counts double.
        let s = cfg.pixel_sigma * if fitted { 2.0 } else { 1.0 };
        let ji = j.try_inverse().unwrap_or_else(Matrix2::zeros);
        let mut cov = ji * ji.transpose() * (s * s);
        // Pose: numerical Jacobians of the intersection (the centroid's ray, shifted to pass
        // through the centre) with respect to the camera's position and small world rotations.
        let ray = centre - pose.position;
        let hit = |o: Vector3<f64>, d: Vector3<f64>| -> Option<Vector2<f64>> {
            if d.z.abs() < 1e-9 {
                return None;
            }
            let t = (cfg.plate_height - o.z) / d.z;
            Some((o + d * t).xy())
        };
        let base = hit(pose.position, ray);
        if let Some(base) = base {
            let eps = 1e-4;
            let mut jp = Matrix2x3::zeros();
            let mut ja = Matrix2x3::zeros();
            for a in 0..3 {
                let mut dp = Vector3::zeros();
                dp[a] = eps;
                if let Some(q) = hit(pose.position + dp, ray) {
                    jp.set_column(a, &((q - base) / eps));
                }
                let rot = Rotation3::from_scaled_axis(dp);
                if let Some(q) = hit(pose.position, rot * ray) {
                    ja.set_column(a, &((q - base) / eps));
                }
            }
            let m3 = |m: &[[f64; 3]; 3]| nalgebra::Matrix3::from_fn(|r, c| m[r][c]);
            cov += jp * m3(&pose_cov.position) * jp.transpose();
            cov += ja * m3(&pose_cov.attitude) * ja.transpose();
        }
        let m = cfg.model_sigma * cfg.model_sigma;
        [cov[(0, 0)] + m, cov[(0, 1)], cov[(1, 0)], cov[(1, 1)] + m]
    }
}

/// The share of a horizontal disc (centre `c`, radius `r`, world ENU `[m]`) whose image lies
/// inside the frame `[-]`.
fn inside_fraction(k: &camera::Intrinsics, pose: &CameraPose, c: Vector3<f64>, r: f64) -> f64 {
    let n = 12;
    let (mut inside, mut all) = (0u32, 0u32);
    for j in 0..n {
        for i in 0..n {
            let x = -r + (i as f64 + 0.5) * 2.0 * r / n as f64;
            let y = -r + (j as f64 + 0.5) * 2.0 * r / n as f64;
            if x * x + y * y > r * r {
                continue;
            }
            all += 1;
            let p = c + Vector3::new(x, y, 0.0);
            if let Some(px) = k.project(pose.to_camera(p.into()))
                && px[0] >= -0.5
                && px[1] >= -0.5
                && px[0] <= k.width as f64 - 0.5
                && px[1] <= k.height as f64 - 0.5
            {
                inside += 1;
            }
        }
    }
    inside as f64 / all.max(1) as f64
}

/// Where the ray of pixel `px` meets the plane `z = h`, world ENU `[m]`; `None` when it does
/// not ahead of the camera.
pub fn on_plane(
    k: &camera::Intrinsics,
    pose: &CameraPose,
    px: [f64; 2],
    h: f64,
) -> Option<Vector3<f64>> {
    let ray = k.pixel_ray(px[0], px[1])?;
    let d = pose.rotation * ray;
    if d.z >= -1e-9 || pose.position.z <= h {
        return None;
    }
    let t = (h - pose.position.z) / d.z;
    Some(pose.position + d * t)
}

/// The Jacobian of the pixel with respect to (x, y) on the plane at `p` (distortion included)
/// `[px/m]`.
pub fn plane_jacobian(
    k: &camera::Intrinsics,
    pose: &CameraPose,
    p: Vector3<f64>,
) -> Option<Matrix2<f64>> {
    let e = 1e-4;
    let pr = |q: Vector3<f64>| k.project(pose.to_camera(q.into()));
    let c = pr(p)?;
    let x = pr(p + Vector3::new(e, 0.0, 0.0))?;
    let y = pr(p + Vector3::new(0.0, e, 0.0))?;
    Some(Matrix2::new(
        (x[0] - c[0]) / e,
        (y[0] - c[0]) / e,
        (x[1] - c[1]) / e,
        (y[1] - c[1]) / e,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// HSV of 8-bit RGB, hue in degrees (−180, 180] for red's sake, as OpenCV would.
    fn hsv(r: u8, g: u8, b: u8) -> (f64, f64, f64) {
        let (r, g, b) = (r as f64, g as f64, b as f64);
        let mx = r.max(g).max(b);
        let mn = r.min(g).min(b);
        let c = mx - mn;
        let h = if c == 0.0 {
            0.0
        } else if mx == r {
            60.0 * (g - b) / c
        } else if mx == g {
            120.0 + 60.0 * (b - r) / c
        } else {
            240.0 + 60.0 * (r - g) / c
        };
        let s = if mx > 0.0 { c / mx } else { 0.0 };
        (h, s, mx / 255.0)
    }

    #[test]
    fn integer_classifier_is_the_hsv_band_test() {
        let cfg = PlateConfig::default();
        let cls = Classifier::new(&cfg);
        let band = |b: &HueBand, h: f64, s: f64, v: f64| {
            h >= b.hue_from && h <= b.hue_to && s >= b.min_saturation && v >= b.min_value
        };
        let mut n = [0usize; 3];
        // Every 3rd value of each channel: 85³ ≈ 614 000 colours.
        for r in (0..=255u8).step_by(3) {
            for g in (0..=255u8).step_by(3) {
                for b in (0..=255u8).step_by(3) {
                    let (h, s, v) = hsv(r, g, b);
                    let want_red = band(&cfg.red, h, s, v) && s > 0.0;
                    let want_green = band(&cfg.green, h, s, v) && s > 0.0;
                    let got = cls.classify(r, g, b);
                    // On a band's exact edge the integer test and f64 may differ by rounding of
                    // the limits; the defaults are whole degrees, so they agree exactly.
                    assert_eq!(
                        got == class::RED,
                        want_red,
                        "rgb {r} {g} {b} hsv {h} {s} {v}"
                    );
                    assert_eq!(
                        got == class::GREEN,
                        want_green,
                        "rgb {r} {g} {b} hsv {h} {s} {v}"
                    );
                    n[got as usize] += 1;
                }
            }
        }
        assert!(n[1] > 1000 && n[2] > 1000, "{n:?}");
    }

    fn image(w: usize, h: usize, f: impl Fn(usize, usize) -> [u8; 3]) -> Vec<u8> {
        let mut v = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                v.extend_from_slice(&f(x, y));
            }
        }
        v
    }

    #[test]
    fn components_and_moments_match_a_brute_force_count() {
        // Two discs, a ring (one component), a diagonal chain (8-connected), noise pixels.
        let (w, h) = (120, 90);
        let px = image(w, h, |x, y| {
            let (fx, fy) = (x as f64, y as f64);
            let d1 = ((fx - 30.0).powi(2) + (fy - 30.0).powi(2)).sqrt();
            let d2 = ((fx - 80.0).powi(2) + (fy - 50.0).powi(2)).sqrt();
            if d1 <= 12.0 {
                [200, 10, 20]
            } else if (6.0..=10.0).contains(&d2) {
                [20, 160, 40]
            } else if x == y + 40 && x > 90 {
                [200, 10, 20]
            } else {
                [120, 118, 121]
            }
        });
        let frame = Frame::packed(w, h, 3, &px).unwrap();
        let mut det = PlateDetector::new(PlateConfig::default()).unwrap();
        let blobs = det.blobs(&frame).unwrap().to_vec();
        assert_eq!(blobs.len(), 3, "{blobs:?}");
        // Brute force: the disc's pixels.
        let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f64, y as f64);
                if ((fx - 30.0).powi(2) + (fy - 30.0).powi(2)).sqrt() <= 12.0 {
                    n += 1.0;
                    sx += fx;
                    sy += fy;
                }
            }
        }
        let disc = blobs
            .iter()
            .find(|b| b.bbox[0] < 30 && b.class == class::RED)
            .unwrap();
        assert_eq!(disc.pixels as f64, n);
        assert!(
            (disc.centroid[0] - sx / n).abs() < 1e-9 && (disc.centroid[1] - sy / n).abs() < 1e-9
        );
        // A disc's second moment is r²/4 on each axis.
        assert!((disc.moments[0] - 36.0).abs() < 2.0, "{:?}", disc.moments);
        let ring = blobs.iter().find(|b| b.class == class::GREEN).unwrap();
        assert!(!ring.at_border);
        let chain = blobs.iter().find(|b| b.bbox[0] > 90).unwrap();
        assert_eq!(
            chain.pixels,
            119 - 90,
            "8-connected diagonal is one component"
        );
        assert!(chain.at_border);
    }

    #[test]
    fn mono_frames_are_an_error() {
        let px = vec![0u8; 64 * 48];
        let f = Frame::packed(64, 48, 1, &px).unwrap();
        let mut det = PlateDetector::new(PlateConfig::default()).unwrap();
        assert!(matches!(det.blobs(&f), Err(VisionError::Format { .. })));
    }

    #[test]
    fn bad_configs_name_the_field() {
        let mut c = PlateConfig::default();
        c.red.hue_to = 90.0;
        let e = PlateDetector::new(c).unwrap_err().to_string();
        assert!(e.contains("red.hue"), "{e}");
        let mut c = PlateConfig::default();
        c.max_range = f64::NAN;
        assert!(
            PlateDetector::new(c)
                .unwrap_err()
                .to_string()
                .contains("max_range")
        );
    }
}
