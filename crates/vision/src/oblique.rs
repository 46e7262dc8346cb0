//! Obstacle poles in the oblique colour cameras (issue 17: the stereo pair sees 6 m ahead only,
//! and the poles it never saw were what the drone hit; a truth-only campaign with poles seen in
//! the four obliques herded 5.42 targets a game over seeds 1–40 against 4.00).
//!
//! An obstacle robot is a dark grey body (a cylinder of the robots' radius and height) carrying
//! a light grey pole of 1–2 m. Every world-vertical line projects onto an image line through
//! the image of the vertical direction, so with the camera's pose known the search is one
//! dimensional: for each azimuth `α` about the camera's centre (a vertical half-plane), the
//! image is sampled along the elevation `e` of rays in that half-plane, from steep down to
//! above the height a pole reaches. Along it, from near to far, a pole reads
//!
//! floor … **body** (neutral, darker than the floor) → **pole** (neutral, about the floor's
//! brightness, darker than the white grid lines) over at least `min_height` of height … floor,
//!
//! where *neutral* means a small spread of the three channels (the floor is brown, the plates
//! red and green), and *brighter* and *darker* are relative to the floor sampled along the same
//! line just before (vignetting and exposure scale all of them alike). The body-to-pole step
//! gives the range: the pole's foot stands on the body's top at `body_height`, so
//! `ρ = pole_radius + (H − body_height) / tan(−e)` for a camera at height `H`. A target's grey
//! top on a radial white line makes a short step only (it is no taller than the body), and a
//! radial white line alone has no body before it. Hits on adjacent azimuths at one range are one
//! pole (`min_lines` of them); its position is their mean, with a covariance from the sampling
//! steps and the range.
//!
//! Not handled: a pole whose foot is hidden (behind a target, or below the image's lower edge),
//! a pole seen against a pole, a camera lower than the body's top.

use crate::cluster::Pole;
use crate::{Frame, VisionError};
use camera::{CameraModel, CameraPose};
use nalgebra::Vector3;

/// Settings (`vision.toml [oblique]`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObliqueConfig {
    /// Look for poles in the colour cameras `[-]`.
    pub enabled: bool,
    /// Azimuth between two scanned half-planes `[deg]`.
    pub azimuth_step: f64,
    /// Elevation between two samples along one `[deg]`.
    pub elevation_step: f64,
    /// Nearest pole looked for, horizontal from the camera `[m]`.
    pub min_range: f64,
    /// Farthest pole looked for `[m]`.
    pub max_range: f64,
    /// Least height of a pole above the body's top for it to count `[m]` (a target's top
    /// face reads at most about 0.5 m at 1 m range; every pole is at least 1 m tall).
    pub min_height: f64,
    /// … or of a pole cut by the image's edge (low over the floor the obliques see the
    /// body and the pole's foot only) `[m]`.
    pub min_cut_height: f64,
    /// A sample is neutral when `max − min ≤ neutral_chroma + neutral_share · max` `[DN]`.
    pub neutral_chroma: f64,
    /// … `[-]`.
    pub neutral_share: f64,
    /// A neutral sample is the body when its value (`max` of the channels) is within these
    /// shares of the floor's just before it `[-]`.
    pub body_value: [f64; 2],
    /// … and the pole's plateau when within these shares of the floor's `[-]`: about 1.0
    /// (0.88 where the lamps' glare brightens the floor), the white lines 1.2–1.4.
    pub pole_value: [f64; 2],
    /// The pole is at least this many times brighter than the body (its top about 1.2, its
    /// side 1.7) `[-]`.
    pub step: f64,
    /// The pole's samples lie within this share of its first samples' value `[-]`.
    pub plateau: f64,
    /// Least number of adjacent azimuths that see one pole `[-]`.
    pub min_lines: u32,
    /// Body radius `[m]`.
    pub body_radius: f64,
    /// Height of the body's top above the floor `[m]`.
    pub body_height: f64,
    /// Pole radius `[m]`.
    pub pole_radius: f64,
    /// σ of the position along the line of sight at 1 m, growing with range squared `[m]`,
    /// plus …
    pub range_sigma: f64,
    /// … a floor for what the model leaves out, per axis `[m]`.
    pub model_sigma: f64,
}

impl Default for ObliqueConfig {
    fn default() -> Self {
        ObliqueConfig {
            enabled: true,
            azimuth_step: 0.4,
            elevation_step: 0.25,
            min_range: 0.8,
            max_range: 6.5,
            min_height: 0.8,
            min_cut_height: 0.25,
            neutral_chroma: 4.0,
            neutral_share: 0.05,
            body_value: [0.25, 0.95],
            pole_value: [0.75, 1.12],
            step: 1.08,
            plateau: 0.1,
            min_lines: 2,
            body_radius: 0.17,
            body_height: 0.1,
            pole_radius: 0.05,
            range_sigma: 0.01,
            model_sigma: 0.05,
        }
    }
}

impl ObliqueConfig {
    /// Checks every field (the error names it).
    pub fn validate(&self) -> Result<(), VisionError> {
        let bad = |f: &str, v: f64, need: &str| {
            Err(VisionError::Config(format!(
                "oblique.{f} = {v} must be {need}"
            )))
        };
        let pos = [
            ("azimuth_step", self.azimuth_step),
            ("elevation_step", self.elevation_step),
            ("min_range", self.min_range),
            ("max_range", self.max_range),
            ("min_height", self.min_height),
            ("min_cut_height", self.min_cut_height),
            ("body_radius", self.body_radius),
            ("body_height", self.body_height),
            ("pole_radius", self.pole_radius),
        ];
        for (f, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return bad(f, v, "finite, > 0");
            }
        }
        for (f, v) in [
            ("neutral_chroma", self.neutral_chroma),
            ("neutral_share", self.neutral_share),
            ("range_sigma", self.range_sigma),
            ("plateau", self.plateau),
            ("model_sigma", self.model_sigma),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(f, v, "finite, >= 0");
            }
        }
        if !(self.azimuth_step <= 5.0) {
            return bad("azimuth_step", self.azimuth_step, "at most 5 deg");
        }
        if !(self.elevation_step <= 2.0) {
            return bad("elevation_step", self.elevation_step, "at most 2 deg");
        }
        if !(self.max_range > self.min_range && self.max_range <= 30.0) {
            return bad("max_range", self.max_range, "above min_range, at most 30 m");
        }
        for (f, [lo, hi]) in [
            ("body_value", self.body_value),
            ("pole_value", self.pole_value),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo >= 0.0 && hi > lo) {
                return Err(VisionError::Config(format!(
                    "oblique.{f} = [{lo}, {hi}] must be finite, 0 <= low < high"
                )));
            }
        }
        if !(self.step.is_finite() && self.step >= 1.0) {
            return bad("step", self.step, "finite, >= 1");
        }
        if self.min_lines < 1 {
            return bad("min_lines", self.min_lines as f64, ">= 1");
        }
        if !(self.pole_radius < self.body_radius) {
            return bad("pole_radius", self.pole_radius, "less than body_radius");
        }
        Ok(())
    }
}

/// What a sample along a half-plane shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Class {
    /// Outside the image.
    Out,
    /// Anything else (floor, plates, white lines).
    Other,
    /// Neutral (a body, a pole, a white line): told apart by brightness along the line.
    Neutral,
}

/// One half-plane's pole: its azimuth's index, range and top.
#[derive(Debug, Clone, Copy)]
struct Hit {
    line: usize,
    azimuth: f64,
    range: f64,
    top: f64,
}

/// The scanner of one colour camera.
#[derive(Debug, Clone)]
pub struct ObliqueScanner {
    cfg: ObliqueConfig,
    camera: CameraModel,
}

impl ObliqueScanner {
    /// A scanner for `camera` (an rgb8 camera).
    pub fn new(camera: &CameraModel, cfg: ObliqueConfig) -> Result<Self, VisionError> {
        cfg.validate()?;
        Ok(ObliqueScanner {
            cfg,
            camera: camera.clone(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &ObliqueConfig {
        &self.cfg
    }

    /// The poles in one rgb8 `frame` taken from `pose` (the camera's, world ENU), sorted by
    /// horizontal range. `z` of a pole's position is 0 (floor level); its `height` is the
    /// highest point seen (a top above the image is cut off); `points` the azimuths that saw it.
    pub fn detect(&self, frame: &Frame, pose: &CameraPose) -> Result<Vec<Pole>, VisionError> {
        let k = &self.camera.intrinsics;
        if frame.bpp != 3 {
            return Err(VisionError::Format {
                found: msgs::pixel_format::MONO8,
                expected: msgs::pixel_format::RGB8,
            });
        }
        if (frame.width as u32, frame.height as u32) != (k.width, k.height) {
            return Err(VisionError::Size {
                found: (frame.width as u32, frame.height as u32),
                expected: (k.width, k.height),
            });
        }
        let c = &self.cfg;
        let h = pose.position.z;
        if !(h > c.body_height + 0.05) || !pose.position.iter().all(|v| v.is_finite()) {
            return Ok(Vec::new());
        }
        let r_cw = pose.rotation.inverse();
        let axis = pose.rotation * Vector3::z();
        if !(axis.x.hypot(axis.y) > 0.05) {
            // Looking straight down: no azimuth to scan about.
            return Ok(Vec::new());
        }
        let yaw0 = axis.y.atan2(axis.x);
        let f0 = floor_level(frame, c);
        let (w, hh) = (k.width as f64, k.height as f64);
        // A ray in the optical frame → its pixel, `None` outside the image. The normalised
        // coordinates are bounded first (the image's, with a margin for the barrel), so that
        // rays far outside cost no distortion polynomial.
        let (xmax, ymax) = (
            1.5 * (k.cx.max(w - k.cx)) / k.fx,
            1.5 * (k.cy.max(hh - k.cy)) / k.fy,
        );
        let px = |d: Vector3<f64>| -> Option<(usize, usize)> {
            if !(d.z > 1e-6) {
                return None;
            }
            let (x, y) = (d.x / d.z, d.y / d.z);
            if x.abs() > xmax || y.abs() > ymax {
                return None;
            }
            let (xd, yd) = k.distort(x, y);
            let q = [k.fx * xd + k.cx, k.fy * yd + k.cy];
            if q[0] < 0.0 || q[1] < 0.0 || q[0] > w - 1.0 || q[1] > hh - 1.0 {
                return None;
            }
            Some(((q[0] + 0.5) as usize, (q[1] + 0.5) as usize))
        };
        let da = c.azimuth_step.to_radians();
        let de = c.elevation_step.to_radians();
        let near = (c.min_range - c.body_radius).max(0.1);
        let e_lo = -(h.atan2(near)).min(89f64.to_radians());
        // High enough to see `min_height` of a pole at every range (the far end when the
        // camera is above that height, the near end when below).
        let rise = c.body_height + c.min_height + 0.3 - h;
        let e_hi = rise
            .atan2(if rise < 0.0 { c.max_range } else { c.min_range })
            .min(80f64.to_radians());
        let ne = (((e_hi - e_lo) / de).ceil() as usize).max(2);
        // The azimuths the image spans: those of rays through its border.
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..64 {
            let s = i as f64 / 16.0;
            let (u, v) = match i / 16 {
                0 => (s * (w - 1.0), 0.0),
                1 => (w - 1.0, (s - 1.0) * (hh - 1.0)),
                2 => ((3.0 - s) * (w - 1.0), hh - 1.0),
                _ => (0.0, (4.0 - s) * (hh - 1.0)),
            };
            if let Some(r) = k.pixel_ray(u, v) {
                let d = pose.rotation * r;
                if d.x.hypot(d.y) > 1e-6 {
                    let a = (d.y.atan2(d.x) - yaw0 + std::f64::consts::PI)
                        .rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI;
                    lo = lo.min(a);
                    hi = hi.max(a);
                }
            }
        }
        if !(hi > lo) {
            return Ok(Vec::new());
        }
        let na = ((hi - lo) / da).ceil() as usize + 1;
        let mut hits: Vec<Hit> = Vec::new();
        let mut cls = vec![Class::Out; ne];
        let mut val = vec![0f32; ne];
        let mut level = vec![f0; ne];
        let neutral =
            |v: f32, chroma: f32| chroma <= (c.neutral_chroma + c.neutral_share * v as f64) as f32;
        // A ray of the half-plane at azimuth a and elevation e, in the optical frame:
        // cos e · R_cw (cos a, sin a, 0) + sin e · R_cw (0, 0, 1).
        let up = r_cw * Vector3::z();
        let elev: Vec<(f64, f64)> = (0..ne).map(|j| (e_lo + j as f64 * de).sin_cos()).collect();
        for li in 0..na {
            let az = yaw0 + lo + li as f64 * da;
            let (sa, ca) = az.sin_cos();
            let across = r_cw * Vector3::new(ca, sa, 0.0);
            let mut any = false;
            for j in 0..ne {
                let (se, ce) = elev[j];
                let d = across * ce + up * se;
                match px(d) {
                    None => cls[j] = Class::Out,
                    Some((u, v)) => {
                        any = true;
                        let o = v * frame.stride + 3 * u;
                        let p = &frame.pixels[o..o + 3];
                        let mx = p[0].max(p[1]).max(p[2]) as f32;
                        let mn = p[0].min(p[1]).min(p[2]) as f32;
                        val[j] = mx;
                        cls[j] = if neutral(mx, mx - mn) {
                            Class::Neutral
                        } else {
                            Class::Other
                        };
                    }
                }
            }
            if !any {
                continue;
            }
            // Resolve neutral samples against the floor level just before them: an exponential
            // mean of the non-neutral samples from near to far.
            let mut floor = f0;
            for j in 0..ne {
                level[j] = floor;
                if cls[j] == Class::Other {
                    floor = 0.8 * floor + 0.2 * val[j];
                }
            }
            self.scan_line(li, az, e_lo, de, h, &cls, &val, &level, &mut hits);
        }
        Ok(self.group(hits, pose))
    }

    /// The hits of one half-plane's samples: a rising step from a dark neutral run (the
    /// body) onto a neutral plateau (the pole) of the floor's brightness, tall enough.
    #[allow(clippy::too_many_arguments)]
    fn scan_line(
        &self,
        li: usize,
        az: f64,
        e_lo: f64,
        de: f64,
        h: f64,
        cls: &[Class],
        val: &[f32],
        level: &[f32],
        hits: &mut Vec<Hit>,
    ) {
        let c = &self.cfg;
        let n = cls.len();
        let neutral = |j: usize| cls[j] == Class::Neutral;
        let [b_lo, b_hi] = c.body_value;
        let [p_lo, p_hi] = c.pole_value;
        let mut j = 1;
        while j + 2 < n {
            // A rising step onto a neutral sample (one blended sample of slack).
            let rise = neutral(j)
                && ((neutral(j - 1) && val[j] as f64 >= c.step * val[j - 1] as f64)
                    || (j >= 2 && neutral(j - 2) && val[j] as f64 >= c.step * val[j - 2] as f64));
            if !rise {
                j += 1;
                continue;
            }
            let p0 = j;
            // The plateau: neutral samples within `plateau` of its first three's median.
            let mut first = [val[p0], val[p0 + 1], val[p0 + 2]];
            first.sort_by(|a, b| a.total_cmp(b));
            let pole = first[1] as f64;
            let on = |k: usize| neutral(k) && ((val[k] as f64) - pole).abs() <= c.plateau * pole;
            let (mut p1, mut gap, mut k) = (p0, 0, p0);
            while k < n {
                if on(k) {
                    p1 = k + 1;
                    gap = 0;
                } else {
                    gap += 1;
                    if gap > 1 {
                        break;
                    }
                }
                k += 1;
            }
            let cut = p1 >= n || cls[p1.min(n - 1)] == Class::Out;
            // The body before it: neutral, darker than the pole by the step (from the sample
            // before the step, or the one before a blended one).
            let dark = |k: usize| neutral(k) && (val[k] as f64) * c.step <= pole;
            let mut b1 = p0;
            if b1 >= 1 && !dark(b1 - 1) {
                b1 -= 1;
            }
            let mut b0 = b1;
            while b0 >= 1 && dark(b0 - 1) {
                b0 -= 1;
            }
            j = p1.max(p0 + 1);
            if b0 == b1 {
                continue;
            }
            // Against the floor just before the body.
            let f = level[b0].max(1.0) as f64;
            let body_ok = (b0..b1).all(|k| {
                let r = val[k] as f64 / f;
                r >= b_lo && r <= b_hi
            });
            let pole_ok = pole / f >= p_lo && pole / f <= p_hi;
            if !(body_ok && pole_ok) {
                continue;
            }
            let e_t = e_lo + p0 as f64 * de;
            if !(e_t < -1e-3) {
                continue;
            }
            let range = c.pole_radius + (h - c.body_height) / (-e_t).tan();
            if !(range >= c.min_range && range <= c.max_range) {
                continue;
            }
            // The body's expected span in elevation: from its front edge on the floor to the
            // pole's foot (a target's whole top face spans about 1.7 times that).
            let e_front = -(h.atan2(range - c.body_radius));
            let want = e_t - e_front;
            let got = (p0 - b0) as f64 * de;
            if !(got >= 0.4 * want - de && got <= 1.6 * want + de) {
                continue;
            }
            let e_top = e_lo + (p1 - 1) as f64 * de;
            let top = h + (range - c.pole_radius) * e_top.tan();
            let tall = top - c.body_height;
            if !(tall >= c.min_height || (cut && tall >= c.min_cut_height)) {
                continue;
            }
            hits.push(Hit {
                line: li,
                azimuth: az,
                range,
                top,
            });
        }
    }

    /// Hits on adjacent azimuths at one range → poles.
    fn group(&self, mut hits: Vec<Hit>, pose: &CameraPose) -> Vec<Pole> {
        let c = &self.cfg;
        hits.sort_by(|a, b| a.line.cmp(&b.line).then(a.range.total_cmp(&b.range)));
        let mut used = vec![false; hits.len()];
        let mut out = Vec::new();
        for i in 0..hits.len() {
            if used[i] {
                continue;
            }
            used[i] = true;
            let mut group = vec![hits[i]];
            let mut last = hits[i];
            for j in i + 1..hits.len() {
                if hits[j].line > last.line + 2 {
                    break;
                }
                if !used[j] && hits[j].line > last.line && (hits[j].range - last.range).abs() <= 0.3
                {
                    used[j] = true;
                    last = hits[j];
                    group.push(hits[j]);
                }
            }
            if (group.len() as u32) < c.min_lines {
                continue;
            }
            let n = group.len() as f64;
            let az = group.iter().map(|g| g.azimuth).sum::<f64>() / n;
            let mut ranges: Vec<f64> = group.iter().map(|g| g.range).collect();
            ranges.sort_by(|a, b| a.total_cmp(b));
            let range = ranges[ranges.len() / 2];
            let top = group.iter().map(|g| g.top).fold(f64::MIN, f64::max);
            let (sa, ca) = az.sin_cos();
            let x = pose.position.x + range * ca;
            let y = pose.position.y + range * sa;
            // Along the line of sight: the elevation step through dρ/de, and the range term;
            // across it: the azimuth step.
            let h = pose.position.z - c.body_height;
            let drde = (range * range + h * h) / h.max(0.05);
            let de = c.elevation_step.to_radians();
            let s_r = (0.5 * de * drde)
                .hypot(c.range_sigma * range * range)
                .hypot(c.model_sigma);
            let s_t = (0.5 * c.azimuth_step.to_radians() * range).hypot(c.model_sigma);
            let (a, b) = (s_r * s_r, s_t * s_t);
            let cov = [
                a * ca * ca + b * sa * sa,
                (a - b) * ca * sa,
                (a - b) * ca * sa,
                a * sa * sa + b * ca * ca,
            ];
            out.push(Pole {
                position: [x, y, 0.0],
                radius: c.pole_radius,
                height: top,
                covariance: cov,
                points: group.len() as u32,
            });
        }
        // One pole seen by overlapping groups (two ranges on one azimuth): keep the best seen.
        out.sort_by(|a, b| b.points.cmp(&a.points));
        let mut kept: Vec<Pole> = Vec::new();
        for p in out {
            if kept
                .iter()
                .all(|q| (q.position[0] - p.position[0]).hypot(q.position[1] - p.position[1]) > 0.4)
            {
                kept.push(p);
            }
        }
        let d = |p: &Pole| (p.position[0] - pose.position.x).hypot(p.position[1] - pose.position.y);
        kept.sort_by(|a, b| d(a).total_cmp(&d(b)));
        kept
    }
}

/// The floor's brightness in `frame`: the median `max` channel of the non-neutral pixels on a
/// sparse grid (the floor fills most of an oblique frame) `[DN]`.
fn floor_level(frame: &Frame, c: &ObliqueConfig) -> f32 {
    let mut v: Vec<u8> = Vec::with_capacity(1200);
    for y in (4..frame.height).step_by(16) {
        for x in (4..frame.width).step_by(16) {
            let o = y * frame.stride + 3 * x;
            let p = &frame.pixels[o..o + 3];
            let mx = p[0].max(p[1]).max(p[2]);
            let mn = p[0].min(p[1]).min(p[2]);
            if (mx - mn) as f64 > c.neutral_chroma + c.neutral_share * mx as f64 {
                v.push(mx);
            }
        }
    }
    if v.is_empty() {
        return 128.0;
    }
    let m = v.len() / 2;
    *v.select_nth_unstable(m).1 as f32
}
