//! The fit: line points onto the floor from the prior camera pose, aligned to the known grid
//! by a robust point-to-line ICP over (δx, δy, δyaw, δscale).

use crate::GridLocError;
use crate::lines::{LinePoint, ScanConfig, scan};
use camera::{CameraModel, world_from_camera};
use nalgebra::{Matrix4, Matrix6, SMatrix, UnitQuaternion, Vector3, Vector6};
use vision::Frame;

/// Knobs of the locator (`assets/grid_loc.toml`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridConfig {
    /// Distance between grid lines `[m]` (> 0).
    pub spacing: f64,
    /// Field size: lines at 0, spacing, …, size on both axes `[m]` (> spacing).
    pub size: f64,
    /// Width of the painted lines `[m]` (> 0).
    pub line_width: f64,
    /// The scan.
    pub scan: ScanConfig,
    /// No fix with the camera lower than this above the floor `[m]`.
    pub min_height: f64,
    /// …or higher `[m]`.
    pub max_height: f64,
    /// …or the optical axis more than this from straight down `[deg]`.
    pub max_tilt_deg: f64,
    /// Pixel noise of a line point across the line `[px]` (> 0).
    pub pixel_sigma: f64,
    /// Huber threshold of the residuals, in units of each point's sigma `[-]` (> 0).
    pub huber: f64,
    /// Points farther than this from their line after the fit are outliers `[m]` (> 0).
    pub gate: f64,
    /// ICP iterations at most `[-]` (1 ..= 50).
    pub iterations: usize,
    /// Least inlier points of each family (x lines, y lines) for a fix `[-]` (≥ 3).
    pub min_points: usize,
    /// Least share of the ridge points the fit explains (inliers) `[-]` in (0, 1]: a fit
    /// half a cell off explains about half (0.47 in tests/rendered.rs), a right one over 0.9.
    pub min_inlier_share: f64,
    /// Largest correction of the prior's horizontal position; beyond it the prior may lie in
    /// the neighbouring cell and no fix is given `[m]` (< spacing / 2).
    pub max_correction: f64,
    /// Largest correction of the prior's yaw `[deg]` (< 45).
    pub max_yaw_correction_deg: f64,
    /// Height prior's standard deviation (the rangefinder) as a share of the height `[-]` (> 0).
    pub height_sigma: f64,
    /// Attitude (roll, pitch) uncertainty of the prior per axis `[deg]` (≥ 0): the prior of
    /// the fit's tilts (a tilt moves every floor point by about height × angle; the lines'
    /// perspective tells it apart from a shift only in part).
    pub attitude_sigma_deg: f64,
    /// Fit the camera's roll and pitch too (from the lines' perspective, with the attitude's
    /// prior; only with two lines or more of each family) `[-]`; off, they are the
    /// attitude's and their uncertainty is added to the position's. Seed 2, 200 s of `m7 eval
    /// grid_loc`: on, error median 0.7 mm, p99 15 mm, coverage 0.90; off, 15 mm, 59 mm, 0.86.
    pub fit_tilt: bool,
    /// Factor on the fit's covariance for the correlation of points along one line (they
    /// share its rendering and lens-model error) `[-]` (≥ 1).
    pub covariance_inflation: f64,
    /// Least valley points on one edge line for the edge cue `[-]` (≥ 1).
    pub min_edge_points: usize,
    /// Farthest the edge cue may move the fit in y: a valley line is taken for the red or
    /// green edge only where the fit puts it within this of one `[m]` (≥ 0; 0: it confirms,
    /// never moves).
    pub edge_reach: f64,
}

impl Default for GridConfig {
    fn default() -> Self {
        GridConfig {
            spacing: 1.0,
            size: 20.0,
            line_width: 0.08,
            scan: ScanConfig::default(),
            min_height: 0.25,
            max_height: 6.0,
            max_tilt_deg: 35.0,
            pixel_sigma: 0.5,
            huber: 2.0,
            gate: 0.12,
            iterations: 12,
            min_points: 8,
            min_inlier_share: 0.7,
            max_correction: 0.35,
            max_yaw_correction_deg: 15.0,
            height_sigma: 0.03,
            attitude_sigma_deg: 0.3,
            fit_tilt: true,
            covariance_inflation: 6.0,
            min_edge_points: 10,
            edge_reach: 2.0,
        }
    }
}

impl GridConfig {
    /// Checks every field's range (the error names the field).
    pub fn validate(&self) -> Result<(), GridLocError> {
        let bad = |k: &str, v: f64, why: &str| {
            Err(GridLocError::Config(format!("{k} = {v} must be {why}")))
        };
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(self.spacing) {
            return bad("spacing", self.spacing, "> 0 m");
        }
        if !(self.size.is_finite() && self.size > self.spacing) {
            return bad("size", self.size, "> spacing");
        }
        if !pos(self.line_width) || self.line_width >= self.spacing {
            return bad("line_width", self.line_width, "in (0, spacing) m");
        }
        if !(1..=32).contains(&self.scan.step) {
            return bad("scan.step", self.scan.step as f64, "in 1..=32 px");
        }
        if self.scan.min_contrast == 0 {
            return bad("scan.min_contrast", 0.0, "in 1..=255 DN");
        }
        if self.scan.min_valley == 0 {
            return bad("scan.min_valley", 0.0, "in 1..=255 DN");
        }
        if !(self.scan.max_run.is_finite() && self.scan.max_run > 0.0) {
            return bad("scan.max_run", self.scan.max_run as f64, "> 0");
        }
        if !(pos(self.min_height)
            && self.max_height.is_finite()
            && self.max_height > self.min_height)
        {
            return bad("min_height", self.min_height, "> 0 and < max_height m");
        }
        if !(self.max_tilt_deg.is_finite() && (0.0..80.0).contains(&self.max_tilt_deg)) {
            return bad("max_tilt_deg", self.max_tilt_deg, "in [0, 80) deg");
        }
        for (k, v) in [
            ("pixel_sigma", self.pixel_sigma),
            ("huber", self.huber),
            ("gate", self.gate),
            ("height_sigma", self.height_sigma),
        ] {
            if !pos(v) {
                return bad(k, v, "> 0");
            }
        }
        if !(self.min_inlier_share > 0.0 && self.min_inlier_share <= 1.0) {
            return bad("min_inlier_share", self.min_inlier_share, "in (0, 1]");
        }
        if !(1..=50).contains(&self.iterations) {
            return bad("iterations", self.iterations as f64, "in 1..=50");
        }
        if self.min_points < 3 {
            return bad("min_points", self.min_points as f64, ">= 3");
        }
        if !(pos(self.max_correction) && self.max_correction < 0.5 * self.spacing) {
            return bad(
                "max_correction",
                self.max_correction,
                "in (0, spacing / 2) m",
            );
        }
        if !(pos(self.max_yaw_correction_deg) && self.max_yaw_correction_deg < 45.0) {
            return bad(
                "max_yaw_correction_deg",
                self.max_yaw_correction_deg,
                "in (0, 45) deg",
            );
        }
        if !(self.attitude_sigma_deg.is_finite() && self.attitude_sigma_deg >= 0.0) {
            return bad("attitude_sigma_deg", self.attitude_sigma_deg, ">= 0 deg");
        }
        if !(self.covariance_inflation.is_finite() && self.covariance_inflation >= 1.0) {
            return bad("covariance_inflation", self.covariance_inflation, ">= 1");
        }
        if self.min_edge_points == 0 {
            return bad("min_edge_points", 0.0, ">= 1");
        }
        if !(self.edge_reach.is_finite() && self.edge_reach >= 0.0) {
            return bad("edge_reach", self.edge_reach, ">= 0 m");
        }
        Ok(())
    }
}

/// The pose the fit starts from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    /// Body position, world ENU `[m]`; `z` the body's height above the floor (the rangefinder).
    pub position: Vector3<f64>,
    /// Body attitude, body FLU → world ENU.
    pub attitude: UnitQuaternion<f64>,
}

/// A fix: the body's pose from the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fix {
    /// Body position, world ENU `[m]` (z: height above the floor).
    pub position: Vector3<f64>,
    /// Body yaw, ENU (0 = east, counter-clockwise) `[rad]`.
    pub yaw: f64,
    /// Covariance over (x, y, z `[m]`, yaw `[rad]`).
    pub covariance: Matrix4<f64>,
    /// Inlier points on x lines (x = i) and on y lines `[-]`.
    pub points: [usize; 2],
    /// Distinct lines seen per family `[-]`.
    pub lines: [usize; 2],
    /// RMS residual of the inliers in the image `[px]`.
    pub residual_px: f64,
    /// Correction applied to the prior's position (after any edge move), world ENU `[m]`.
    pub correction: [f64; 2],
    /// The edge line seen (its y, world ENU `[m]`: 0 the red one, `size` the green one),
    /// which set the cell in y.
    pub edge: Option<f64>,
    /// Whether x (lines x = i seen, at least `min_points`) and y are fixed; an axis that is
    /// not keeps the prior's value with a variance of 25 m² (a partial fix: one family of
    /// lines in view, as at 0.5-0.8 m).
    pub observed: [bool; 2],
}

/// Why a frame gave no fix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoFix {
    /// The frame could not be read.
    #[error("frame: {0}")]
    Frame(#[from] vision::VisionError),
    /// The prior is not finite.
    #[error("no prior pose")]
    NoPrior,
    /// The camera is lower than `min_height` (or above `max_height`).
    #[error("camera {0:.2} m above the floor, outside the working heights")]
    Height(f64),
    /// The optical axis is tilted more than `max_tilt_deg`.
    #[error("camera tilted {0:.1} deg from straight down")]
    Tilt(f64),
    /// Too few inliers on one family of lines.
    #[error("{x} points on x lines, {y} on y lines: too few")]
    FewPoints {
        /// Inliers on x lines.
        x: usize,
        /// Inliers on y lines.
        y: usize,
    },
    /// The fit moved the prior by more than `max_correction` (or the yaw limit): the prior
    /// may lie in the neighbouring cell.
    #[error("correction of {dxy:.2} m, {dyaw_deg:.1} deg: the cell is ambiguous")]
    Ambiguous {
        /// Horizontal correction `[m]`.
        dxy: f64,
        /// Yaw correction `[deg]`.
        dyaw_deg: f64,
    },
    /// The normal equations were singular or the fit did not settle.
    #[error("the fit did not converge")]
    Diverged,
    /// The fit explains too small a share of the line points (`min_inlier_share`).
    #[error("the fit explains {:.0} % of the line points", 100.0 * .0)]
    PoorFit(f64),
}

impl NoFix {
    /// A stable code for the `grid_fix` message's `reason` field (0 = a fix).
    pub fn code(&self) -> u32 {
        match self {
            NoFix::Frame(_) => 1,
            NoFix::NoPrior => 2,
            NoFix::Height(_) => 3,
            NoFix::Tilt(_) => 4,
            NoFix::FewPoints { .. } => 5,
            NoFix::Ambiguous { .. } => 6,
            NoFix::Diverged => 7,
            NoFix::PoorFit(_) => 8,
        }
    }

    /// The reasons' names, indexed by [`NoFix::code`] − 1.
    pub const NAMES: [&'static str; 8] = [
        "frame",
        "no_prior",
        "height",
        "tilt",
        "few_points",
        "ambiguous",
        "diverged",
        "poor_fit",
    ];
}

/// One floor point of the fit.
#[derive(Debug, Clone, Copy)]
struct FloorPoint {
    /// Horizontal offset from the camera's nadir, world ENU `[m]` (from the prior).
    q: [f64; 2],
    /// Its derivatives by small rotations of the camera about world x and y `[m/rad]`.
    dq: [[f64; 2]; 2],
    /// Its sigma across a line `[m]`.
    sigma: f64,
    /// Metres on the floor per pixel there `[m/px]`.
    m_per_px: f64,
    valley: bool,
}

/// The locator of one `down` camera.
#[derive(Debug, Clone)]
pub struct GridLocator {
    cfg: GridConfig,
    camera: CameraModel,
    /// Undistorted ray (optical frame, z = 1) per pixel, row-major; NaN outside the model.
    rays: Vec<[f32; 2]>,
    points: Vec<LinePoint>,
    floor: Vec<FloorPoint>,
    /// Frames per outcome: fixes, then [`NoFix::code`] 1..=8.
    counts: [u64; 9],
}

impl GridLocator {
    /// A locator for `camera` (the `down` camera's model, intrinsics as its frames come).
    pub fn new(camera: CameraModel, cfg: GridConfig) -> Result<GridLocator, GridLocError> {
        cfg.validate()?;
        let k = camera.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let err = |why: String| GridLocError::Camera {
            camera: camera.name.clone(),
            why,
        };
        if w < 16 || h < 16 {
            return Err(err(format!("{w}x{h} px is too small")));
        }
        if k.pixel_ray(k.cx, k.cy).is_none() {
            return Err(err("no ray through the principal point".into()));
        }
        let mut rays = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                rays.push(match k.pixel_ray(u as f64, v as f64) {
                    Some(r) => [r.x as f32, r.y as f32],
                    None => [f32::NAN; 2],
                });
            }
        }
        Ok(GridLocator {
            cfg,
            camera,
            rays,
            points: Vec::new(),
            floor: Vec::new(),
            counts: [0; 9],
        })
    }

    /// The configuration.
    pub fn config(&self) -> &GridConfig {
        &self.cfg
    }

    /// The camera.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// The last frame's line points (pixels).
    pub fn line_points(&self) -> &[LinePoint] {
        &self.points
    }

    /// Frames so far: fixes, then per [`NoFix::code`] (index = code).
    pub fn counts(&self) -> [u64; 9] {
        self.counts
    }

    /// The undistorted ray (optical frame, z = 1) through a sub-pixel position, bilinear in
    /// the table; `None` outside the image or the model.
    fn ray(&self, u: f32, v: f32) -> Option<[f64; 2]> {
        let k = &self.camera.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        if !(u >= 0.0 && v >= 0.0 && u <= (w - 1) as f32 && v <= (h - 1) as f32) {
            return None;
        }
        let (x0, y0) = ((u as usize).min(w - 2), (v as usize).min(h - 2));
        let (fx, fy) = (u - x0 as f32, v - y0 as f32);
        let at = |x: usize, y: usize| self.rays[y * w + x];
        let (a, b, c, d) = (
            at(x0, y0),
            at(x0 + 1, y0),
            at(x0, y0 + 1),
            at(x0 + 1, y0 + 1),
        );
        let mut r = [0f64; 2];
        for i in 0..2 {
            let top = a[i] + (b[i] - a[i]) * fx;
            let bot = c[i] + (d[i] - c[i]) * fx;
            r[i] = (top + (bot - top) * fy) as f64;
        }
        (r[0].is_finite() && r[1].is_finite()).then_some(r)
    }

    /// One frame (mono8, the camera's size; `header`'s geometry checked) with the prior
    /// pose: the fix, or why there is none. Every outcome is counted ([`Self::counts`]).
    pub fn locate(
        &mut self,
        header: &msgs::FrameHeader,
        pixels: &[u8],
        prior: &Prior,
    ) -> Result<Fix, NoFix> {
        let out = self.locate_inner(header, pixels, prior);
        self.counts[match &out {
            Ok(_) => 0,
            Err(e) => e.code() as usize,
        }] += 1;
        out
    }

    fn locate_inner(
        &mut self,
        header: &msgs::FrameHeader,
        pixels: &[u8],
        prior: &Prior,
    ) -> Result<Fix, NoFix> {
        let k = self.camera.intrinsics;
        let frame = Frame::new(
            header,
            pixels,
            msgs::pixel_format::MONO8,
            (k.width, k.height),
        )?;
        let cfg = self.cfg;
        if !(prior.position.iter().all(|v| v.is_finite())
            && prior.attitude.coords.iter().all(|v| v.is_finite()))
        {
            return Err(NoFix::NoPrior);
        }
        let cam = world_from_camera(prior.position, prior.attitude, &self.camera.mount);
        let c = cam.position;
        if !(c.z >= cfg.min_height && c.z <= cfg.max_height) {
            return Err(NoFix::Height(c.z));
        }
        let axis = cam.rotation * Vector3::z();
        let tilt = (-axis.z).clamp(-1.0, 1.0).acos().to_degrees();
        if tilt > cfg.max_tilt_deg {
            return Err(NoFix::Tilt(tilt));
        }
        // 1. Line points. The half-window: the line's width at the image centre, plus 2 px
        //    (a line at 30° to the scan is twice as wide along it).
        let f = k.fx.min(k.fy);
        let width_px = f * cfg.line_width / c.z;
        let half = (width_px.ceil() as usize + 2).max(3);
        self.points.clear();
        scan(&frame, half, &cfg.scan, &mut self.points);
        // 2. Onto the floor.
        let r = cam.rotation.matrix();
        self.floor.clear();
        // At most `MAX_FIT_POINTS` go into the fit, every n-th (from 4 m a frame has 2500:
        // their information is far beyond what the pose needs, their cost is not).
        let stride = self.points.len().div_ceil(MAX_FIT_POINTS).max(1);
        for p in self.points.iter().step_by(stride) {
            let Some(ray) = self.ray(p.u, p.v) else {
                continue;
            };
            let d = r * Vector3::new(ray[0], ray[1], 1.0);
            if d.z >= -1e-3 {
                continue;
            }
            let t = -c.z / d.z;
            let dist = t * d.norm();
            // Metres per pixel across a line: range over focal length, stretched by the
            // incidence on the floor.
            let incidence = (-d.z / d.norm()).clamp(0.2, 1.0);
            let m_per_px = dist / f / incidence;
            let q = [t * d.x, t * d.y];
            // A rotation ω about world x or y turns the ray (d + ω × d) and moves its floor
            // point: with q = −h d_h / d_z, ∂q/∂ωx = (qx qy / h, h + qy² / h) and
            // ∂q/∂ωy = (−h − qx² / h, −qx qy / h).
            let h = c.z;
            self.floor.push(FloorPoint {
                q,
                dq: [
                    [q[0] * q[1] / h, h + q[1] * q[1] / h],
                    [-h - q[0] * q[0] / h, -q[0] * q[1] / h],
                ],
                sigma: (cfg.pixel_sigma * m_per_px).max(SIGMA_FLOOR),
                m_per_px,
                valley: p.valley,
            });
        }
        // 3. ICP from the prior.
        let prior_yaw = yaw_of(&prior.attitude);
        let ch = [c.x, c.y];
        let theta = self.icp(ch, c.z)?;
        let (dx, dy, dpsi, ds) = (theta.0[0], theta.0[1], theta.0[2], theta.0[3]);
        let theta_fit = theta.0;
        // 4. The edge cue: valley points on one y line set the cell in y.
        let mut edge = None;
        let mut cell_y = 0.0;
        {
            // (line index, points, lowest x, highest x) of valley points on y lines.
            let mut hits: Vec<(i64, usize, f64, f64)> = Vec::new();
            for p in self.floor.iter().filter(|p| p.valley) {
                let w = transform(p, ch, &theta_fit);
                let j = (w[1] / cfg.spacing).round();
                let ry = w[1] - j * cfg.spacing;
                let rx = w[0] - (w[0] / cfg.spacing).round() * cfg.spacing;
                if ry.abs() < cfg.gate && rx.abs() > cfg.gate {
                    match hits.iter_mut().find(|h| h.0 == j as i64) {
                        Some(h) => {
                            h.1 += 1;
                            h.2 = h.2.min(w[0]);
                            h.3 = h.3.max(w[0]);
                        }
                        None => hits.push((j as i64, 1, w[0], w[0])),
                    }
                }
            }
            // An edge line: enough points spread along it, and the nearest edge within
            // `edge_reach` of where the fit puts that line (a prior a cell or two off).
            // A white line bowed by the lens darkens between samples along it: a valley
            // line with more than half as many ridge points on it is white (white lines
            // carry 3-6 times more ridge than valley points in tests/rendered.rs, the red
            // edge a quarter).
            let ridges_on = |j: i64| {
                self.floor
                    .iter()
                    .filter(|p| !p.valley)
                    .filter(|p| {
                        let w = transform(p, ch, &theta_fit);
                        ((w[1] / cfg.spacing).round() as i64) == j
                            && (w[1] - j as f64 * cfg.spacing).abs() < cfg.gate
                    })
                    .count()
            };
            hits.retain(|h| ridges_on(h.0) * 2 <= h.1);
            if let Some(&(j, n, lo, hi)) = hits.iter().max_by_key(|h| h.1)
                && n >= cfg.min_edge_points
                && hi - lo >= 2.0 * cfg.line_width.max(0.25 * cfg.spacing)
            {
                let y = j as f64 * cfg.spacing;
                let target = if y.abs() <= (y - cfg.size).abs() {
                    0.0
                } else {
                    cfg.size
                };
                if (target - y).abs() <= cfg.edge_reach + 1e-9 {
                    cell_y = target - y;
                    edge = Some(target);
                }
            }
        }
        let observed = [theta.2[0] >= cfg.min_points, theta.2[1] >= cfg.min_points];
        if !observed[1] {
            cell_y = 0.0;
            edge = None;
        }
        let (ddx, ddy) = (dx, dy + cell_y);
        // A fit in the wrong place (half a cell off) leaves half the evidence unexplained.
        let ridge_points = self.floor.iter().filter(|p| !p.valley).count();
        let share = (theta.2[0] + theta.2[1]) as f64 / ridge_points.max(1) as f64;
        if share < cfg.min_inlier_share {
            return Err(NoFix::PoorFit(share));
        }
        let dxy = (if observed[0] { ddx } else { 0.0 }).hypot(if observed[1] { dy } else { 0.0 });
        if dxy > cfg.max_correction || dpsi.abs().to_degrees() > cfg.max_yaw_correction_deg {
            return Err(NoFix::Ambiguous {
                dxy,
                dyaw_deg: dpsi.to_degrees(),
            });
        }
        // The camera's corrected pose → the body's.
        let cam_pos = Vector3::new(c.x + ddx, c.y + ddy, c.z * (1.0 + ds));
        let yaw = wrap(prior_yaw + dpsi);
        let tilt = Vector3::new(theta_fit[4], theta_fit[5], dpsi);
        let att = UnitQuaternion::from_scaled_axis(tilt) * prior.attitude;
        let body = cam_pos - att * self.camera.mount.position;
        // Covariance of (x, y, z, yaw) from that of (δx, δy, δψ, δs, ωx, ωy).
        let mut jm = SMatrix::<f64, 4, 6>::zeros();
        jm[(0, 0)] = 1.0;
        jm[(1, 1)] = 1.0;
        jm[(2, 3)] = c.z;
        jm[(3, 2)] = 1.0;
        let mut cov: Matrix4<f64> = jm * theta.1 * jm.transpose();
        if !cfg.fit_tilt {
            // The tilts held at the attitude's: their uncertainty moves every floor point.
            let att_var = (cfg.attitude_sigma_deg.to_radians() * c.z).powi(2);
            cov[(0, 0)] += att_var;
            cov[(1, 1)] += att_var;
        }
        Ok(Fix {
            position: body,
            yaw,
            covariance: cov,
            points: theta.2,
            lines: theta.3,
            residual_px: theta.4,
            correction: [ddx, ddy],
            edge,
            observed,
        })
    }

    /// The ICP: `(θ = (δx, δy, δψ, δs, ωx, ωy), its covariance, inliers per family, lines
    /// per family, RMS residual [px])`. The height scale and the tilts have priors (the
    /// rangefinder's, the autopilot's attitude): they move only as far as the lines tell.
    #[allow(clippy::type_complexity)]
    fn icp(
        &self,
        ch: [f64; 2],
        height: f64,
    ) -> Result<(Vector6<f64>, Matrix6<f64>, [usize; 2], [usize; 2], f64), NoFix> {
        let cfg = &self.cfg;
        let s = cfg.spacing;
        let mut theta = Vector6::zeros();
        // Weak priors on the shifts and the yaw (never binding when their lines are seen; they
        // keep the normal matrix regular when a family is not).
        let prior = Vector6::new(
            1.0 / UNSEEN_SIGMA.powi(2),
            1.0 / UNSEEN_SIGMA.powi(2),
            1.0 / 0.5f64.powi(2),
            1.0 / cfg.height_sigma.powi(2),
            1.0 / cfg.attitude_sigma_deg.to_radians().max(1e-6).powi(2),
            1.0 / cfg.attitude_sigma_deg.to_radians().max(1e-6).powi(2),
        );
        let mut last = (Matrix6::zeros(), [0usize; 2], [0usize; 2], f64::NAN);
        for it in 0..cfg.iterations {
            // The association gate narrows from half a cell to `gate`.
            let gate = (0.45 * s * 0.5f64.powi(it as i32)).max(cfg.gate);
            let mut hm = Matrix6::from_diagonal(&prior);
            let mut g = -prior.component_mul(&theta);
            let mut n = [0usize; 2];
            // (line index, points) per family.
            let mut lines: [Vec<(i64, usize)>; 2] = [Vec::new(), Vec::new()];
            let mut ss_px = 0.0;
            for p in self.floor.iter().filter(|p| !p.valley) {
                let w = transform(p, ch, &theta);
                let (ix, iy) = ((w[0] / s).round(), (w[1] / s).round());
                let (rx, ry) = (w[0] - ix * s, w[1] - iy * s);
                // Near a node a point lies on both families: it tells neither.
                let lw = cfg.line_width;
                if rx.abs() < lw && ry.abs() < lw {
                    continue;
                }
                // Outside the field there are no lines.
                let field = |v: f64| v > -gate && v < cfg.size + gate;
                let (fam, r, idx) = if rx.abs() <= ry.abs() {
                    (0, rx, ix)
                } else {
                    (1, ry, iy)
                };
                if r.abs() > gate || !field(w[0]) || !field(w[1]) || idx < 0.0 || idx * s > cfg.size
                {
                    continue;
                }
                // Rotated and scaled offset from the nadir (the Jacobian's lever).
                let (sn, cs) = theta[2].sin_cos();
                let k = 1.0 + theta[3];
                let q1 = tilted(p, &theta);
                let rot = |v: [f64; 2]| [k * (cs * v[0] - sn * v[1]), k * (sn * v[0] + cs * v[1])];
                let [qx, qy] = rot(q1);
                let (ax, bx) = (rot(p.dq[0]), rot(p.dq[1]));
                let j = if fam == 0 {
                    Vector6::new(1.0, 0.0, -qy, qx / k, ax[0], bx[0])
                } else {
                    Vector6::new(0.0, 1.0, qx, qy / k, ax[1], bx[1])
                };
                let z = r / p.sigma;
                let hw = if z.abs() <= cfg.huber {
                    1.0
                } else {
                    cfg.huber / z.abs()
                };
                let wgt = hw / (p.sigma * p.sigma);
                hm += j * j.transpose() * wgt;
                g -= j * (wgt * r);
                n[fam] += 1;
                ss_px += (r / p.m_per_px).powi(2);
                match lines[fam].iter_mut().find(|l| l.0 == idx as i64) {
                    Some(l) => l.1 += 1,
                    None => lines[fam].push((idx as i64, 1)),
                }
            }
            // Height scale and tilts are told apart from the shifts only by two lines or more
            // of each family (their spacing, the perspective across them); with fewer they
            // are held at the prior (the fit would bend them to the lens model's residuals).
            let seen = |f: usize| lines[f].iter().filter(|l| l.1 >= cfg.min_points).count();
            let held = if !cfg.fit_tilt { 4..6 } else { 6..6 };
            let held = if seen(0) < 2 || seen(1) < 2 {
                3..6
            } else {
                held
            };
            for i in held {
                hm[(i, i)] += HELD;
                g[i] -= HELD * theta[i];
            }
            // One family alone fixes its axis (and the yaw): the other axis stays at the
            // prior's position with the weak prior's variance (a partial fix).
            if n[0] < cfg.min_points && n[1] < cfg.min_points {
                return Err(NoFix::FewPoints { x: n[0], y: n[1] });
            }
            let Some(inv) = hm.try_inverse() else {
                return Err(NoFix::Diverged);
            };
            let step = inv * g;
            if !step.iter().all(|v| v.is_finite()) {
                return Err(NoFix::Diverged);
            }
            theta += step;
            let rms = (ss_px / (n[0] + n[1]) as f64).sqrt();
            let counted = |f: usize| lines[f].iter().filter(|l| l.1 >= cfg.min_points).count();
            last = (inv, n, [counted(0), counted(1)], rms);
            let small = step[0].abs() < 1e-5 && step[1].abs() < 1e-5 && step[2].abs() < 1e-6;
            if small && gate <= cfg.gate {
                break;
            }
        }
        if !theta.iter().all(|v| v.is_finite()) || theta[3].abs() > 0.5 {
            return Err(NoFix::Diverged);
        }
        // The fit's covariance: the inverse normal matrix, scaled by the residuals' variance
        // (at least the model's) and the along-line correlation.
        let (inv, n, lines, rms) = last;
        let dof = ((n[0] + n[1]) as f64 - 4.0).max(1.0);
        let chi = (rms / cfg.pixel_sigma).powi(2) * (n[0] + n[1]) as f64 / dof;
        let cov = inv * chi.max(1.0) * cfg.covariance_inflation;
        let _ = height;
        Ok((theta, cov, n, lines, rms))
    }
}

/// Standard deviation of the weak prior on a shift no line constrains `[m]`.
const UNSEEN_SIGMA: f64 = 5.0;

/// Most line points the fit takes `[-]` (`m7 eval grid_loc` seeds 1-5: error median 0.7 mm
/// with all, 1.0 mm with 800; the 4 m bench frame 1.75 ms with all).
const MAX_FIT_POINTS: usize = 800;

/// Information added to hold a parameter at the prior `[1/unit²]`.
const HELD: f64 = 1e12;

/// Floor of a line point's sigma across its line: the paint's edges, the lens model's
/// residual and the renderer's filtering, which pixel noise at low height understates `[m]`.
const SIGMA_FLOOR: f64 = 0.002;

/// A floor point's offset from the nadir after the tilts (ωx, ωy) of θ (to first order).
fn tilted(p: &FloorPoint, theta: &Vector6<f64>) -> [f64; 2] {
    [
        p.q[0] + theta[4] * p.dq[0][0] + theta[5] * p.dq[1][0],
        p.q[1] + theta[4] * p.dq[0][1] + theta[5] * p.dq[1][1],
    ]
}

/// A floor point's world position under `θ = (δx, δy, δψ, δs, ωx, ωy)`: its offset from the
/// nadir `ch` tilted, rotated by δψ and scaled by 1 + δs about the nadir, shifted by (δx, δy).
fn transform(p: &FloorPoint, ch: [f64; 2], theta: &Vector6<f64>) -> [f64; 2] {
    let q = tilted(p, theta);
    let (sn, cs) = theta[2].sin_cos();
    let k = 1.0 + theta[3];
    [
        ch[0] + theta[0] + k * (cs * q[0] - sn * q[1]),
        ch[1] + theta[1] + k * (sn * q[0] + cs * q[1]),
    ]
}

/// Yaw of body x about world z `[rad]`.
pub fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    let x = q * Vector3::x();
    x.y.atan2(x.x)
}

/// An angle in [−π, π) `[rad]`.
pub fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}
