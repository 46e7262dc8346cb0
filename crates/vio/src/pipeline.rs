//! What the stage runs: IMU samples, rangefinder readings, `down` frames and grid fixes in,
//! `odometry` out (one per frame).
//!
//! Two frames: the VIO integrates in its own **odometry frame** (`odom`), initialised at the
//! launch pose and drifting from there; the **arena frame** (`map`, world ENU) is `odom`
//! carried by an offset (x, y, yaw) that a small Kalman filter estimates from `grid_fix`
//! ([`GridOffset`]). `odometry` is published in the arena frame, the offset applied
//! slew-limited (a correction is spread over time the controller can follow).
//!
//! Initialisation: on the launch pad, when the IMU has been still for `init_seconds` (gyro
//! bias from the mean rate, roll and pitch from the mean specific force, position and yaw
//! from the configured launch pose, height from the rangefinder); in flight (a stage started
//! late, or a recovery), from the first accepted grid fix (position, yaw) with the tilt from
//! the mean specific force.
//!
//! Tracking failure: no image update (fewer than `min_features` features agreeing with the
//! prediction) for 0.2 s with the camera at 0.5 m or more. The filter then runs on the IMU,
//! the rangefinder and the grid's offset alone, makes a new keyframe with new features, and
//! is back as soon as they are tracked; each failure is counted. Standing on the floor (no
//! rangefinder return below its minimum while low) it holds its height and vertical velocity,
//! and its horizontal velocity at zero only while the IMU says it stands still
//! (`still_sigma`, PX4's land detector's role): skimming the floor it keeps moving.

use crate::VioError;
use crate::ekf::{Eskf, ImuNoise, idx, skew};
use crate::frontend::{self, DetectConfig, GrayImage, Template};
use camera::{CameraModel, CameraPose};
use nalgebra::{
    DMatrix, DVector, Matrix2, Matrix2x3, Matrix3, SMatrix, UnitQuaternion, Vector2, Vector3,
};
use std::collections::VecDeque;

/// The settings (`vio.toml`). Units and ranges in each field's comment; [`VioConfig::validate`]
/// checks them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VioConfig {
    /// Features kept at most `[-]` (8 ..= 400).
    pub max_features: usize,
    /// Detection grid over the image, columns and rows `[-]` (1 ..= 32 each).
    pub cells: [usize; 2],
    /// No feature closer than this to the image border `[px]` (HALF + 2 ..= 100).
    pub margin: usize,
    /// Smallest Shi–Tomasi score of a new corner `[DN²]` (> 0).
    pub min_score: f32,
    /// Pixel noise of an aligned feature `[px]` (0.01 ..= 5).
    pub pixel_sigma: f64,
    /// Huber threshold of the image update `[sigma]` (0.5 ..= 10).
    pub huber: f64,
    /// A feature whose predicted position is off by more than this normalised innovation
    /// squared (2 degrees of freedom) is an outlier this frame `[-]` (≥ 1).
    pub feature_gate: f64,
    /// Largest RMS photometric residual of an alignment `[DN]` (> 0).
    pub max_rms: f32,
    /// Smallest texture of an aligned window (smaller eigenvalue per pixel) `[DN²/px²]` (≥ 0).
    pub min_texture: f32,
    /// Largest move from the predicted position in an alignment `[px]` (0.5 ..= 50).
    pub max_shift: f32,
    /// Gauss–Newton iterations of the image update `[-]` (1 ..= 10).
    pub iterations: usize,
    /// Fewer features than this in an update is a tracking failure `[-]` (1 ..= 100).
    pub min_features: usize,
    /// No image update below this camera height `[m]` (≥ 0).
    pub min_height: f64,
    /// Parallax between the anchor ray and the current one at which a feature's depth is
    /// checked against the floor `[deg]` (0.5 ..= 30).
    pub depth_parallax_deg: f64,
    /// A triangulated depth further than this plus 3 sigma from the floor's drops the
    /// feature `[m]` (≥ 0).
    pub depth_tolerance: f64,
    /// Rangefinder gate, normalised innovation squared `[-]` (≥ 1).
    pub range_gate: f64,
    /// Floor of the rangefinder's noise `[m]` (> 0).
    pub range_sigma: f64,
    /// Where the rangefinder measures from: this far below the body origin along body −z
    /// (the frame's bottom) `[m]` (0 ..= 1).
    pub range_offset: f64,
    /// IMU noise densities (vehicle.toml's, inflated).
    pub imu: ImuNoise,
    /// A specific force above this is a spike and skipped `[m/s²]` (> 20).
    pub accel_spike: f64,
    /// An angular rate above this is a spike and skipped `[rad/s]` (> 5).
    pub gyro_spike: f64,
    /// Stillness needed on the pad before initialising `[s]` (0.05 ..= 10).
    pub init_seconds: f64,
    /// Launch pose uncertainty: position `[m]` and yaw `[deg]` (> 0).
    pub launch_sigma: [f64; 2],
    /// Grid offset: random walk of the odometry frame's drift, x/y `[m/√s]` and yaw
    /// `[deg/√s]` (> 0).
    pub drift: [f64; 2],
    /// Grid offset: gate on a fix's normalised innovation squared (3 degrees of freedom) `[-]`.
    pub grid_gate: f64,
    /// Grid offset: largest rate at which a correction is applied to the published pose,
    /// position `[m/s]` and yaw `[deg/s]` (> 0).
    pub slew: [f64; 2],
    /// Landed (zero-velocity) detection: the largest standard deviation of the angular rate
    /// `[rad/s]` and of the specific force `[m/s²]` over the last 0.25 s (> 0). Low with no
    /// rangefinder return and this still, the vehicle stands on the floor and its
    /// horizontal velocity is held at zero; low and moving (skimming the floor, pushed),
    /// only its height and vertical velocity are.
    pub still_sigma: [f64; 2],
}

impl Default for VioConfig {
    fn default() -> Self {
        VioConfig {
            max_features: 60,
            cells: [8, 6],
            margin: 20,
            min_score: 6.0,
            pixel_sigma: 0.5,
            huber: 2.0,
            feature_gate: 25.0,
            max_rms: 12.0,
            min_texture: 1.0,
            max_shift: 6.0,
            iterations: 3,
            min_features: 8,
            min_height: 0.25,
            depth_parallax_deg: 4.0,
            depth_tolerance: 0.08,
            range_gate: 9.0,
            range_sigma: 0.025,
            range_offset: 0.15,
            imu: ImuNoise::default(),
            accel_spike: 160.0,
            gyro_spike: 20.0,
            init_seconds: 0.5,
            still_sigma: [0.006, 0.05],
            launch_sigma: [0.3, 5.0],
            drift: [0.03, 0.2],
            grid_gate: 16.0,
            slew: [0.5, 10.0],
        }
    }
}

impl VioConfig {
    /// Checks every value's range; the error names the key.
    pub fn validate(&self) -> Result<(), VioError> {
        let bad = |k: &str, v: String, want: &str| {
            Err(VioError::Config(format!("{k} = {v}: must be {want}")))
        };
        let c = self;
        if !(8..=400).contains(&c.max_features) {
            return bad("max_features", c.max_features.to_string(), "8 ..= 400");
        }
        if !c.cells.iter().all(|n| (1..=32).contains(n)) {
            return bad("cells", format!("{:?}", c.cells), "1 ..= 32 each");
        }
        if !((frontend::HALF as usize + 2)..=100).contains(&c.margin) {
            return bad("margin", c.margin.to_string(), "6 ..= 100 px");
        }
        let pos = |k: &str, v: f64| -> Result<(), VioError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                bad(k, v.to_string(), "a positive number")
            }
        };
        pos("min_score", f64::from(c.min_score))?;
        pos("max_rms", f64::from(c.max_rms))?;
        pos("range_sigma", c.range_sigma)?;
        pos("launch_sigma", c.launch_sigma[0])?;
        pos("launch_sigma", c.launch_sigma[1])?;
        pos("drift", c.drift[0])?;
        pos("drift", c.drift[1])?;
        pos("slew", c.slew[0])?;
        pos("slew", c.slew[1])?;
        for (k, v) in [
            ("imu.accel_noise_density", c.imu.accel_noise_density),
            ("imu.gyro_noise_density", c.imu.gyro_noise_density),
            ("imu.accel_random_walk", c.imu.accel_random_walk),
            ("imu.gyro_random_walk", c.imu.gyro_random_walk),
        ] {
            pos(k, v)?;
        }
        let within = |k: &str, v: f64, lo: f64, hi: f64| -> Result<(), VioError> {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                bad(k, v.to_string(), &format!("{lo} ..= {hi}"))
            }
        };
        within("pixel_sigma", c.pixel_sigma, 0.01, 5.0)?;
        within("huber", c.huber, 0.5, 10.0)?;
        within("feature_gate", c.feature_gate, 1.0, 1e6)?;
        within("min_texture", f64::from(c.min_texture), 0.0, 1e6)?;
        within("max_shift", f64::from(c.max_shift), 0.5, 50.0)?;
        within("iterations", c.iterations as f64, 1.0, 10.0)?;
        within("min_features", c.min_features as f64, 1.0, 100.0)?;
        within("min_height", c.min_height, 0.0, 10.0)?;
        within("depth_parallax_deg", c.depth_parallax_deg, 0.5, 30.0)?;
        within("depth_tolerance", c.depth_tolerance, 0.0, 10.0)?;
        within("range_gate", c.range_gate, 1.0, 1e6)?;
        within("range_offset", c.range_offset, 0.0, 1.0)?;
        within("accel_spike", c.accel_spike, 20.0, 1e4)?;
        within("gyro_spike", c.gyro_spike, 5.0, 1e4)?;
        within("init_seconds", c.init_seconds, 0.05, 10.0)?;
        within("still_sigma[0]", c.still_sigma[0], 1e-5, 1.0)?;
        within("still_sigma[1]", c.still_sigma[1], 1e-4, 10.0)?;
        within("grid_gate", c.grid_gate, 1.0, 1e6)?;
        Ok(())
    }
}

/// Where the vehicle starts: the launch square's pose, world ENU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaunchPose {
    /// Body position on the pad `[m]` (z: the body origin's height when landed).
    pub position: Vector3<f64>,
    /// Yaw of body x about world z (ENU: 0 = east) `[rad]`.
    pub yaw: f64,
}

/// Counters, for the stage's report and the evaluation.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct VioCounts {
    /// IMU samples taken.
    pub imu: u64,
    /// IMU samples skipped (NaN, spikes, out of order).
    pub imu_rejected: u64,
    /// Frames processed.
    pub frames: u64,
    /// Frames skipped as unusable (size, stride, format, before initialisation).
    pub frames_rejected: u64,
    /// Gaps between frames longer than 1.5 nominal periods (dropped frames).
    pub frame_gaps: u64,
    /// Image updates applied.
    pub updates: u64,
    /// Features created.
    pub features_created: u64,
    /// Features lost (all reasons below, and outliers three frames running).
    pub features_lost: u64,
    /// ... of them: left the view.
    pub lost_view: u64,
    /// ... of them: the alignment failed (left the image, singular, moved too far).
    pub lost_align: u64,
    /// ... of them: the alignment's photometric residual was too large.
    pub lost_rms: u64,
    /// ... of them: too little texture in the window.
    pub lost_texture: u64,
    /// Grid offset re-acquisitions (fixes agreeing with each other, not with the offset).
    pub grid_resets: u64,
    /// Keyframes made (the pose cloned, the features anchored again).
    pub keyframes: u64,
    /// Features dropped by their depth filter (not on the floor, or moving).
    pub features_off_plane: u64,
    /// Feature observations gated out as outliers.
    pub feature_outliers: u64,
    /// Tracking failures: 0.2 s without an image update with the camera at 0.5 m or more,
    /// counted at their start.
    pub tracking_failures: u64,
    /// Rangefinder readings fused.
    pub range_fused: u64,
    /// Rangefinder readings gated out (robots' tops, poles) or invalid.
    pub range_rejected: u64,
    /// Height re-acquisitions from the rangefinder (half a second of agreeing rejections).
    pub range_resets: u64,
    /// Updates standing on the floor (no rangefinder return below its minimum, low).
    pub ground_updates: u64,
    /// Of those, standing still (the horizontal velocity held at zero too).
    pub still_updates: u64,
    /// Grid fixes fused into the offset.
    pub grid_fused: u64,
    /// Grid fixes gated out.
    pub grid_rejected: u64,
    /// Initialisations (1 after the pad; more after recoveries).
    pub inits: u64,
    /// Restarts after a divergence (see the watchdog).
    pub divergences: u64,
}

/// A tracked feature, anchored in the keyframe.
#[derive(Debug, Clone)]
struct Feature {
    template: Template,
    /// Unit ray of the keyframe's observation, camera optical frame.
    ray_cam: Vector3<f64>,
    /// Last measured position `[px]`.
    px: [f32; 2],
    /// Consecutive outlier frames.
    outliers: u32,
    /// The depth filter agreed with the floor.
    checked: bool,
}

/// A feature's floor point, its Jacobians over the clone's position and attitude, its depth.
type FloorPoint = (Vector3<f64>, Matrix3<f64>, Matrix3<f64>, f64);

/// A feature's point on the floor from the keyframe clone: where its keyframe ray meets
/// z = 0, with the point's Jacobians over the clone's position and attitude (3 × 3 each), and
/// the depth along the ray `[m]`; `None` if the ray does not point down.
fn feature_point(ekf: &Eskf, cam: &CameraModel, ray_cam: &Vector3<f64>) -> Option<FloorPoint> {
    let rk = ekf.kq.to_rotation_matrix().into_inner();
    let r_bc = cam.mount.rotation.into_inner();
    let m = cam.mount.position;
    let c = ekf.kp + rk * m;
    let rb = r_bc * ray_cam;
    let d = rk * rb;
    if d.z > -0.05 || c.z <= 0.0 {
        return None;
    }
    let s = -c.z / d.z;
    let jc = Matrix3::identity() - d * Vector3::z().transpose() / d.z;
    let j_kt = jc * (-rk * skew(&m)) + s * jc * (-rk * skew(&rb));
    Some((c + s * d, jc, j_kt, s))
}

/// The offset of the odometry frame in the arena's: `p_map = Rz(yaw) p_odom + t`.
#[derive(Debug, Clone, PartialEq)]
pub struct GridOffset {
    /// `(tx, ty [m], yaw [rad])`.
    pub x: Vector3<f64>,
    /// Its covariance.
    pub cov: Matrix3<f64>,
    /// The offset applied to the published pose (slew-limited toward `x`).
    pub applied: Vector3<f64>,
}

impl GridOffset {
    fn rot(yaw: f64) -> Matrix2<f64> {
        let (s, c) = yaw.sin_cos();
        Matrix2::new(c, -s, s, c)
    }

    /// Carries an odometry-frame position to the arena frame with offset `o`.
    pub fn apply(o: &Vector3<f64>, p: &Vector3<f64>) -> Vector3<f64> {
        let xy = Self::rot(o.z) * Vector2::new(p.x, p.y) + Vector2::new(o.x, o.y);
        Vector3::new(xy.x, xy.y, p.z)
    }
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI
}

fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    let x = q * Vector3::x();
    x.y.atan2(x.x)
}

/// The pipeline.
#[derive(Debug, Clone)]
pub struct VioPipeline {
    cfg: VioConfig,
    camera: CameraModel,
    launch: LaunchPose,
    ekf: Option<Eskf>,
    /// Time the filter is propagated to `[ns]`.
    t_ns: u64,
    /// IMU samples not yet integrated: `(stamp, accel, gyro)`.
    imu: VecDeque<(u64, Vector3<f64>, Vector3<f64>)>,
    /// The last IMU sample integrated.
    last_imu: Option<(u64, Vector3<f64>, Vector3<f64>)>,
    /// Samples seen before initialisation (stillness test).
    still: VecDeque<(u64, Vector3<f64>, Vector3<f64>)>,
    /// The accepted samples of the last 0.5 s (the landed test).
    recent: VecDeque<(u64, Vector3<f64>, Vector3<f64>)>,
    range: Option<(u64, f64)>,
    features: Vec<Feature>,
    offset: GridOffset,
    /// Odometry-frame poses of recent frames `(stamp, position, yaw)` for delayed fixes.
    history: VecDeque<(u64, Vector3<f64>, f64)>,
    /// Innovations of the grid fixes rejected in a row.
    rejected: Vec<Vector3<f64>>,
    /// Innovations of the rangefinder readings rejected in a row `[m]`.
    range_rejects: Vec<f64>,
    /// Readings waiting for a frame at or after their stamp: `(stamp, distance, sigma)`.
    pending_ranges: VecDeque<(u64, f64, f64)>,
    last_frame_ns: Option<u64>,
    failing: bool,
    /// Since when no image update was made `[ns]`.
    no_update_since: Option<u64>,
    reset_counter: u32,
    used_last: u32,
    counts: VioCounts,
    /// The last frame's reason for no update, in words.
    last_error: Option<&'static str>,
}

/// The camera's pose for a body pose.
fn camera_pose(ekf: &Eskf, cam: &CameraModel) -> CameraPose {
    camera::world_from_camera(ekf.p, ekf.q, &cam.mount)
}

/// Projection of a world point with its Jacobian over the error state's position and
/// attitude blocks (2 × 6: δp, δθ); `None` behind the camera.
fn project_with_jacobian(
    ekf: &Eskf,
    cam: &CameraModel,
    point: &Vector3<f64>,
) -> Option<([f64; 2], SMatrix<f64, 2, 6>)> {
    let k = &cam.intrinsics;
    let r_wb = ekf.q.to_rotation_matrix().into_inner();
    let r_bc = cam.mount.rotation.into_inner();
    let pb = r_wb.transpose() * (point - ekf.p);
    let pc = r_bc.transpose() * (pb - cam.mount.position);
    if pc.z <= 1e-3 {
        return None;
    }
    let (x, y) = (pc.x / pc.z, pc.y / pc.z);
    let (xd, yd) = k.distort(x, y);
    let [[a, b], [c, d]] = k.distort_jacobian(x, y);
    let kd = Matrix2::new(k.fx * a, k.fx * b, k.fy * c, k.fy * d);
    let dproj = Matrix2x3::new(1.0 / pc.z, 0.0, -x / pc.z, 0.0, 1.0 / pc.z, -y / pc.z);
    let j = kd * dproj;
    let dp = -r_bc.transpose() * r_wb.transpose();
    let dth = r_bc.transpose() * skew(&pb);
    let mut h = SMatrix::<f64, 2, 6>::zeros();
    h.fixed_view_mut::<2, 3>(0, 0).copy_from(&(j * dp));
    h.fixed_view_mut::<2, 3>(0, 3).copy_from(&(j * dth));
    Some(([k.fx * xd + k.cx, k.fy * yd + k.cy], h))
}

/// A feature's 2 × 21 Jacobian: the projection's over the current pose (`h`, 2 × 6) and, through
/// the point, over the keyframe clone (`j_kp`, `j_kt`: the point's Jacobians).
fn jacobian21(
    h: &SMatrix<f64, 2, 6>,
    j_kp: &Matrix3<f64>,
    j_kt: &Matrix3<f64>,
) -> SMatrix<f64, 2, { crate::ekf::N }> {
    let mut h21 = SMatrix::<f64, 2, { crate::ekf::N }>::zeros();
    h21.fixed_view_mut::<2, 3>(0, idx::P)
        .copy_from(&h.fixed_view::<2, 3>(0, 0));
    h21.fixed_view_mut::<2, 3>(0, idx::TH)
        .copy_from(&h.fixed_view::<2, 3>(0, 3));
    // ∂u/∂point = −∂u/∂p.
    let du_dp = -h.fixed_view::<2, 3>(0, 0);
    h21.fixed_view_mut::<2, 3>(0, idx::KP)
        .copy_from(&(du_dp * j_kp));
    h21.fixed_view_mut::<2, 3>(0, idx::KT)
        .copy_from(&(du_dp * j_kt));
    h21
}

/// Pixel of a world point in a camera pose; `None` behind it.
fn project(cam: &CameraModel, pose: &CameraPose, p: &Vector3<f64>) -> Option<Vector2<f64>> {
    cam.intrinsics
        .project(pose.to_camera(nalgebra::Point3::from(*p)))
        .map(|[u, v]| Vector2::new(u, v))
}

impl VioPipeline {
    /// A pipeline for the `down` camera `camera` starting from `launch`.
    pub fn new(
        camera: CameraModel,
        cfg: VioConfig,
        launch: LaunchPose,
    ) -> Result<VioPipeline, VioError> {
        cfg.validate()?;
        let k = &camera.intrinsics;
        if k.width < 64 || k.height < 64 || camera.intrinsics.pixel_ray(k.cx, k.cy).is_none() {
            return Err(VioError::Camera {
                camera: camera.name.clone(),
                why: "the image must be at least 64 × 64 px with a ray through its centre".into(),
            });
        }
        if !(launch.position.iter().all(|v| v.is_finite()) && launch.yaw.is_finite()) {
            return Err(VioError::Config("the launch pose is not finite".into()));
        }
        let s = cfg.launch_sigma;
        Ok(VioPipeline {
            cfg,
            camera,
            launch,
            ekf: None,
            t_ns: 0,
            imu: VecDeque::new(),
            last_imu: None,
            still: VecDeque::new(),
            recent: VecDeque::new(),
            range: None,
            features: Vec::new(),
            offset: GridOffset {
                x: Vector3::zeros(),
                cov: Matrix3::from_diagonal(&Vector3::new(
                    s[0] * s[0],
                    s[0] * s[0],
                    s[1].to_radians().powi(2),
                )),
                applied: Vector3::zeros(),
            },
            history: VecDeque::new(),
            rejected: Vec::new(),
            range_rejects: Vec::new(),
            pending_ranges: VecDeque::new(),
            last_frame_ns: None,
            failing: false,
            no_update_since: None,
            reset_counter: 0,
            used_last: 0,
            counts: VioCounts::default(),
            last_error: None,
        })
    }

    /// The counters.
    pub fn counts(&self) -> &VioCounts {
        &self.counts
    }

    /// The filter (odometry frame), once initialised.
    pub fn filter(&self) -> Option<&Eskf> {
        self.ekf.as_ref()
    }

    /// The grid offset of the odometry frame.
    pub fn offset(&self) -> &GridOffset {
        &self.offset
    }

    /// Features tracked now.
    pub fn features(&self) -> usize {
        self.features.len()
    }

    /// Why the last frame gave no update, in words.
    pub fn last_error(&self) -> Option<&'static str> {
        self.last_error
    }

    /// An IMU sample (body FLU; specific force `[m/s²]`, rate `[rad/s]`).
    pub fn on_imu(&mut self, m: &msgs::Imu) {
        let a = Vector3::from(m.accel.map(f64::from));
        let g = Vector3::from(m.gyro.map(f64::from));
        let t = m.header.stamp_ns;
        let newest = self.imu.back().map(|s| s.0).or(self.last_imu.map(|s| s.0));
        if !(a.iter().all(|v| v.is_finite()) && g.iter().all(|v| v.is_finite()))
            || a.norm() > self.cfg.accel_spike
            || g.norm() > self.cfg.gyro_spike
            || newest.is_some_and(|n| t <= n)
        {
            self.counts.imu_rejected += 1;
            return;
        }
        self.counts.imu += 1;
        if self.ekf.is_none() {
            self.still.push_back((t, a, g));
            let keep = (self.cfg.init_seconds * 1e9) as u64;
            while self.still.front().is_some_and(|s| s.0 + keep < t) {
                self.still.pop_front();
            }
            self.last_imu = Some((t, a, g));
            self.try_init_still();
            return;
        }
        self.imu.push_back((t, a, g));
        self.recent.push_back((t, a, g));
        while self.recent.front().is_some_and(|s| s.0 + 500_000_000 < t) {
            self.recent.pop_front();
        }
    }

    /// Whether the IMU was still over the 0.25 s up to `t` (`still_sigma`): standing on the
    /// floor, not skimming it. At least 0.2 s of samples are needed.
    fn still_at(&self, t: u64) -> bool {
        let w: Vec<_> = self
            .recent
            .iter()
            .filter(|s| s.0 <= t && s.0 + 250_000_000 > t)
            .collect();
        let (Some(first), Some(last)) = (w.first(), w.last()) else {
            return false;
        };
        if last.0 - first.0 < 200_000_000 || w.len() < 10 {
            return false;
        }
        let n = w.len() as f64;
        let ma = w.iter().map(|s| s.1).sum::<Vector3<f64>>() / n;
        let mg = w.iter().map(|s| s.2).sum::<Vector3<f64>>() / n;
        let sa = (w.iter().map(|s| (s.1 - ma).norm_squared()).sum::<f64>() / n).sqrt();
        let sg = (w.iter().map(|s| (s.2 - mg).norm_squared()).sum::<f64>() / n).sqrt();
        sg < self.cfg.still_sigma[0] && sa < self.cfg.still_sigma[1]
    }

    /// A rangefinder reading.
    pub fn on_range(&mut self, m: &msgs::Range) {
        let d = f64::from(m.distance);
        let ok = d.is_finite() && d >= f64::from(m.min_distance) && d <= f64::from(m.max_distance);
        if !ok {
            self.counts.range_rejected += 1;
            // No return below the sensor's minimum while the filter says the vehicle is
            // within 0.3 m of the floor: standing on it (the frame's bottom on the floor, at
            // rest vertically).
            let low = self
                .ekf
                .as_ref()
                .is_some_and(|e| e.p.z < self.cfg.range_offset + 0.3);
            if low && m.distance.is_nan() {
                self.pending_ranges
                    .push_back((m.header.stamp_ns, f64::NAN, 0.0));
                self.flush_ranges_if_stale(m.header.stamp_ns);
            }
            return;
        }
        self.range = Some((m.header.stamp_ns, d));
        let sigma = f64::from(m.sigma).max(self.cfg.range_sigma);
        // Held until a frame at or after its stamp arrives (frames may come a tick after the
        // readings of their time), so the filter moves forward in stamp order; without frames
        // for 0.1 s, fused as they come.
        self.pending_ranges.push_back((m.header.stamp_ns, d, sigma));
        self.flush_ranges_if_stale(m.header.stamp_ns);
    }

    /// Without frames for 0.1 s before `newest`, the held readings are fused as they come.
    fn flush_ranges_if_stale(&mut self, newest: u64) {
        let stale = self.last_frame_ns.is_none_or(|f| newest > f + 100_000_000);
        if stale {
            while let Some((t, d, s)) = self.pending_ranges.pop_front() {
                self.fuse_range(t, d, s);
            }
        }
    }

    fn fuse_range(&mut self, t: u64, d: f64, sigma: f64) {
        let Some(_) = self.ekf else {
            return;
        };
        if d.is_nan() {
            // On the floor: its height and vertical velocity; standing still on it (the IMU
            // says so), no horizontal velocity either (the camera is too close to the floor
            // for features: without this the position would drift on the IMU). Skimming
            // the floor or pushed along it, the horizontal velocity is the IMU's.
            let still = self.still_at(t);
            self.propagate_to(t);
            let ekf = self.ekf.as_mut().expect("initialised");
            let rows = if still { 4 } else { 2 };
            let mut h = DMatrix::zeros(rows, crate::ekf::N);
            h[(0, idx::P + 2)] = 1.0;
            h[(1, idx::V + 2)] = 1.0;
            let mut res = vec![self.cfg.range_offset - ekf.p.z, -ekf.v.z];
            let mut var = vec![0.02f64.powi(2), 0.05f64.powi(2)];
            if still {
                h[(2, idx::V)] = 1.0;
                h[(3, idx::V + 1)] = 1.0;
                res.extend([-ekf.v.x, -ekf.v.y]);
                var.extend([0.05f64.powi(2); 2]);
                self.counts.still_updates += 1;
            }
            let res = DVector::from_vec(res);
            let rc = DMatrix::from_diagonal(&DVector::from_vec(var));
            if ekf.update(&res, &h, &rc, f64::INFINITY).applied {
                self.counts.ground_updates += 1;
            }
            return;
        }
        self.propagate_to(t);
        let ekf = self.ekf.as_mut().expect("initialised");
        let r = ekf.q.to_rotation_matrix().into_inner();
        let r33 = r[(2, 2)];
        if r33 < 0.3 {
            self.counts.range_rejected += 1;
            return;
        }
        let pz = ekf.p.z;
        let pred = pz / r33 - self.cfg.range_offset;
        let ez = Vector3::z();
        // ∂R33/∂δθ = −e_zᵀ R [e_z]×.
        let dr33 = -(ez.transpose() * r * skew(&ez));
        let mut h = DMatrix::zeros(1, crate::ekf::N);
        h[(0, idx::P + 2)] = 1.0 / r33;
        for i in 0..3 {
            h[(0, idx::TH + i)] = -pz / (r33 * r33) * dr33[i];
        }
        let res = DVector::from_element(1, d - pred);
        let rc = DMatrix::from_element(1, 1, sigma * sigma);
        // Readings off a robot's top or a pole are short for a moment (a robot passes under
        // in about 0.3 s at 1 m/s); readings that disagree with the filter for half a second
        // and agree with each other mean the filter's height is wrong: its height variance is
        // reset to the readings' and they are fused.
        if self.range_rejects.len() >= 25 {
            let n = self.range_rejects.len() as f64;
            let mean = self.range_rejects.iter().sum::<f64>() / n;
            if self.range_rejects.iter().all(|r| (r - mean).abs() < 0.1) {
                let zz = ekf.cov[(idx::P + 2, idx::P + 2)];
                let want = (mean * mean).max(zz);
                ekf.cov[(idx::P + 2, idx::P + 2)] = want;
                ekf.cov[(idx::V + 2, idx::V + 2)] += 0.25;
                self.counts.range_resets += 1;
            } else if self.range_rejects.iter().all(|r| r.abs() > 0.3) {
                // Further off than any robot's top for half a second, and moving: the height
                // is lost. It is set from this reading, the vertical velocity left free.
                ekf.p.z = (d + self.cfg.range_offset) * r33;
                ekf.v.z = 0.0;
                for a in [idx::P + 2, idx::V + 2] {
                    for j in 0..crate::ekf::N {
                        ekf.cov[(a, j)] = 0.0;
                        ekf.cov[(j, a)] = 0.0;
                    }
                }
                ekf.cov[(idx::P + 2, idx::P + 2)] = sigma * sigma;
                ekf.cov[(idx::V + 2, idx::V + 2)] = 1.0;
                self.counts.range_resets += 1;
                self.range_rejects.clear();
                return;
            }
            self.range_rejects.clear();
        }
        let s = ekf.update(&res, &h, &rc, self.cfg.range_gate);
        if s.applied {
            self.counts.range_fused += 1;
            self.range_rejects.clear();
        } else {
            self.counts.range_rejected += 1;
            self.range_rejects.push(d - pred);
        }
    }

    /// A grid fix (world ENU, stamped at its frame's exposure).
    pub fn on_grid_fix(&mut self, m: &msgs::GridFix) {
        if m.valid != 1 || !m.position[0].is_finite() || !m.yaw.is_finite() {
            return;
        }
        let c = m.covariance.map(f64::from);
        // Upper triangle of (x, y, z, yaw): [0] xx [1] xy [2] xz [3] x-yaw [4] yy [5] yz
        // [6] y-yaw [7] zz [8] z-yaw [9] yaw-yaw.
        let rc = Matrix3::new(c[0], c[1], c[3], c[1], c[4], c[6], c[3], c[6], c[9]);
        if !rc.iter().all(|v| v.is_finite()) {
            return;
        }
        let z = Vector3::new(
            f64::from(m.position[0]),
            f64::from(m.position[1]),
            f64::from(m.yaw),
        );
        let t = m.header.stamp_ns;
        let Some(ekf) = &self.ekf else {
            self.init_from_fix(t, &z);
            return;
        };
        // The odometry pose at the fix's stamp: the newest frame at or before it, else now.
        let (po, yo) = self
            .history
            .iter()
            .rev()
            .find(|h| h.0 <= t)
            .map(|h| (h.1, h.2))
            .unwrap_or((ekf.p, yaw_of(&ekf.q)));
        let o = &mut self.offset;
        let (s, cs) = o.x.z.sin_cos();
        let pred = Vector3::new(
            cs * po.x - s * po.y + o.x.x,
            s * po.x + cs * po.y + o.x.y,
            yo + o.x.z,
        );
        let mut innov = z - pred;
        innov.z = wrap(innov.z);
        let h = Matrix3::new(
            1.0,
            0.0,
            -s * po.x - cs * po.y,
            0.0,
            1.0,
            cs * po.x - s * po.y,
            0.0,
            0.0,
            1.0,
        );
        let sm = h * o.cov * h.transpose() + rc + Matrix3::from_diagonal_element(1e-6);
        let Some(si) = sm.try_inverse() else {
            return;
        };
        let nis = (innov.transpose() * si * innov)[0];
        let mut si = si;
        if nis.is_nan() || nis > self.cfg.grid_gate {
            self.counts.grid_rejected += 1;
            // Fixes that agree with each other but not with the offset: the odometry frame
            // drifted faster than modelled. After five in a row within 5 cm and 1° of their
            // mean, the offset is re-acquired from them (the grid's own filter has chosen
            // their cell).
            self.rejected.push(innov);
            if self.rejected.len() > 5 {
                self.rejected.remove(0);
            }
            let n = self.rejected.len();
            let mean = self.rejected.iter().sum::<Vector3<f64>>() / n as f64;
            let agree = n == 5
                && self.rejected.iter().all(|r| {
                    (r.xy() - mean.xy()).norm() < 0.05 && (r.z - mean.z).abs() < 1f64.to_radians()
                });
            if !agree {
                return;
            }
            self.rejected.clear();
            self.counts.grid_resets += 1;
            o.cov = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.1));
            let sm = h * o.cov * h.transpose() + rc + Matrix3::from_diagonal_element(1e-6);
            let Some(s2) = sm.try_inverse() else {
                return;
            };
            si = s2;
        } else {
            self.rejected.clear();
        }
        let k = o.cov * h.transpose() * si;
        o.x += k * innov;
        o.x.z = wrap(o.x.z);
        let ikh = Matrix3::identity() - k * h;
        o.cov = ikh * o.cov * ikh.transpose() + k * rc * k.transpose();
        self.counts.grid_fused += 1;
    }

    fn try_init_still(&mut self) {
        let n = self.still.len();
        let (Some(first), Some(last)) = (self.still.front(), self.still.back()) else {
            return;
        };
        if ((last.0 - first.0) as f64) < self.cfg.init_seconds * 1e9 * 0.95 || n < 10 {
            return;
        }
        let mean_a = self.still.iter().map(|s| s.1).sum::<Vector3<f64>>() / n as f64;
        let mean_g = self.still.iter().map(|s| s.2).sum::<Vector3<f64>>() / n as f64;
        let var_g = self
            .still
            .iter()
            .map(|s| (s.2 - mean_g).norm_squared())
            .sum::<f64>()
            / n as f64;
        let var_a = self
            .still
            .iter()
            .map(|s| (s.1 - mean_a).norm_squared())
            .sum::<f64>()
            / n as f64;
        // Still: rates quiet, specific force ≈ g and quiet.
        let still = var_g.sqrt() < 0.02
            && mean_g.norm() < 0.1
            && (mean_a.norm() - msgs::GRAVITY).abs() < 0.5
            && var_a.sqrt() < 0.3;
        if !still {
            return;
        }
        let q = self.level_attitude(&mean_a, self.launch.yaw);
        let mut p = self.launch.position;
        // Standing on the floor: the frame's bottom (the rangefinder) on it.
        p.z = self.cfg.range_offset;
        if let Some((_, d)) = self.range {
            let r33 = (q * Vector3::z()).z;
            p.z = (d + self.cfg.range_offset) * r33;
        }
        let ekf = Eskf::new(
            p,
            Vector3::zeros(),
            q,
            mean_g,
            [
                0.02,
                0.05,
                2f64.to_radians(),
                0.5f64.to_radians(),
                0.3,
                0.005,
            ],
            self.cfg.imu,
        );
        // The launch pose's own uncertainty is the grid offset's prior (`launch_sigma`), not
        // the odometry frame's, which starts exactly at the launch pose by definition.
        self.start(ekf, last.0, (last.0, last.1, last.2));
    }

    /// The attitude whose body z is along the measured specific force, with yaw `yaw`.
    fn level_attitude(&self, f: &Vector3<f64>, yaw: f64) -> UnitQuaternion<f64> {
        let tilt = UnitQuaternion::rotation_between(f, &Vector3::z())
            .unwrap_or_else(UnitQuaternion::identity);
        // tilt maps body → level; yaw first about world z, then the tilt: q = Rz(yaw) · tilt.
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * tilt;
        // Remove the yaw the tilt itself introduced.
        let err = wrap(yaw_of(&q) - yaw);
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -err) * q
    }

    fn init_from_fix(&mut self, t: u64, z: &Vector3<f64>) {
        let Some(&(tl, a, g)) = self.last_imu.as_ref() else {
            return;
        };
        if t.abs_diff(tl) > 100_000_000 {
            return;
        }
        let n = self.still.len().max(1) as f64;
        let mean_a = self.still.iter().map(|s| s.1).sum::<Vector3<f64>>() / n;
        let q = self.level_attitude(&mean_a, z.z);
        let mut p = Vector3::new(z.x, z.y, self.launch.position.z);
        if let Some((_, d)) = self.range {
            p.z = (d + self.cfg.range_offset) * (q * Vector3::z()).z;
        }
        let ekf = Eskf::new(
            p,
            Vector3::zeros(),
            q,
            Vector3::zeros(),
            [0.05, 1.0, 3f64.to_radians(), 2f64.to_radians(), 0.3, 0.02],
            self.cfg.imu,
        );
        // The odometry frame coincides with the arena's at an in-flight start.
        self.offset.x = Vector3::zeros();
        self.offset.applied = Vector3::zeros();
        self.start(ekf, tl, (tl, a, g));
    }

    fn start(&mut self, ekf: Eskf, t_ns: u64, last: (u64, Vector3<f64>, Vector3<f64>)) {
        self.ekf = Some(ekf);
        self.t_ns = t_ns;
        self.last_imu = Some(last);
        self.imu.clear();
        self.still.clear();
        self.features.clear();
        self.history.clear();
        self.counts.inits += 1;
        if self.counts.inits > 1 {
            self.reset_counter += 1;
        }
    }

    /// Integrates the IMU up to `t` `[ns]`: each sample is held over the interval ending at
    /// its stamp; past the newest sample the newest is held (at most 50 ms).
    fn propagate_to(&mut self, t: u64) {
        let Some(ekf) = self.ekf.as_mut() else {
            return;
        };
        let mut offset_dt = 0.0;
        while self.t_ns < t {
            let (end, a, g, pop) = match self.imu.front() {
                Some(&(ts, a, g)) => (ts.min(t), a, g, ts <= t),
                None => match self.last_imu {
                    Some((_, a, g)) => (t.min(self.t_ns + 50_000_000), a, g, false),
                    None => break,
                },
            };
            if end <= self.t_ns {
                if pop {
                    let s = self.imu.pop_front().expect("front exists");
                    self.last_imu = Some(s);
                    continue;
                }
                break;
            }
            let dt = (end - self.t_ns) as f64 * 1e-9;
            ekf.propagate(&a, &g, dt);
            offset_dt += dt;
            self.t_ns = end;
            if pop {
                let s = self.imu.pop_front().expect("front exists");
                self.last_imu = Some(s);
            }
            if self.imu.is_empty() && end < t && self.last_imu.is_some_and(|s| s.0 < end) {
                // Held past the newest sample for the longest allowed: stop.
                if end >= self.last_imu.map_or(end, |s| s.0) + 50_000_000 {
                    break;
                }
            }
        }
        // The odometry frame's drift grows the offset's uncertainty.
        let [dxy, dyaw] = self.cfg.drift;
        self.offset.cov[(0, 0)] += dxy * dxy * offset_dt;
        self.offset.cov[(1, 1)] += dxy * dxy * offset_dt;
        self.offset.cov[(2, 2)] += dyaw.to_radians().powi(2) * offset_dt;
    }

    /// A `down` frame; returns the odometry at its stamp (`None` before initialisation or for
    /// an unusable frame, counted in [`VioCounts::frames_rejected`]).
    pub fn on_frame(&mut self, h: &msgs::FrameHeader, pixels: &[u8]) -> Option<msgs::Odometry> {
        let k = self.camera.intrinsics;
        if h.pixel_format != msgs::pixel_format::MONO8 || h.width != k.width || h.height != k.height
        {
            self.counts.frames_rejected += 1;
            self.last_error = Some("frame: wrong size or format");
            return None;
        }
        let Some(img) = GrayImage::from_frame(
            h.width as usize,
            h.height as usize,
            h.stride as usize,
            pixels,
        ) else {
            self.counts.frames_rejected += 1;
            self.last_error = Some("frame: stride or buffer too short");
            return None;
        };
        if self.ekf.is_none() {
            self.counts.frames_rejected += 1;
            self.last_error = Some("not initialised");
            return None;
        }
        let t = h.header.stamp_ns;
        if t < self.t_ns.saturating_sub(50_000_000) {
            self.counts.frames_rejected += 1;
            self.last_error = Some("frame: older than the filter");
            return None;
        }
        while self.pending_ranges.front().is_some_and(|r| r.0 <= t) {
            let (tr, d, s) = self.pending_ranges.pop_front().expect("front exists");
            self.fuse_range(tr, d, s);
        }
        self.propagate_to(t);
        self.watchdog(t);
        self.counts.frames += 1;
        if let Some(prev) = self.last_frame_ns {
            let dt = t.saturating_sub(prev) as f64 * 1e-9;
            // 1.6 periods of the 150 Hz camera: one frame or more missing.
            if dt > 1.6 / 150.0 {
                self.counts.frame_gaps += 1;
            }
        }
        let dt_frame = self
            .last_frame_ns
            .map_or(0.0, |p| t.saturating_sub(p) as f64 * 1e-9);
        self.last_frame_ns = Some(t);
        self.track(&img);
        self.replenish(&img);
        let ekf = self.ekf.as_ref().expect("initialised");
        self.history.push_back((t, ekf.p, yaw_of(&ekf.q)));
        while self.history.len() > 300 {
            self.history.pop_front();
        }
        self.slew(dt_frame);
        Some(self.odometry(t))
    }

    /// Divergence (faster than 10 m/s, or more than 5 m outside a 20 m field, or more than
    /// 20 m up or down): the filter restarts from its pose of half a second or more ago
    /// (height from the rangefinder), at rest with a wide covariance, the same biases, no
    /// features; the reset is counted and the odometry's reset counter moves.
    fn watchdog(&mut self, t: u64) {
        let Some(ekf) = self.ekf.as_mut() else {
            return;
        };
        let p = ekf.p;
        let bad = !(ekf.v.norm() < 10.0
            && p.x > -5.0
            && p.x < 25.0
            && p.y > -5.0
            && p.y < 25.0
            && p.z.abs() < 20.0
            && p.iter().all(|v| v.is_finite()));
        if !bad {
            return;
        }
        let back = self
            .history
            .iter()
            .rev()
            .find(|h| h.0 + 500_000_000 <= t)
            .map(|h| h.1)
            .unwrap_or(self.launch.position);
        let mut z = back.z.clamp(self.cfg.range_offset, 10.0);
        if let Some((_, d)) = self.range {
            z = d + self.cfg.range_offset;
        }
        let q = ekf.q;
        let (ba, bg) = (ekf.ba, ekf.bg);
        let mut fresh = Eskf::new(
            Vector3::new(back.x, back.y, z),
            Vector3::zeros(),
            q,
            bg,
            [1.0, 2.0, 2f64.to_radians(), 2f64.to_radians(), 0.3, 0.01],
            self.cfg.imu,
        );
        fresh.ba = ba;
        *ekf = fresh;
        self.features.clear();
        self.history.clear();
        self.counts.inits += 1;
        self.counts.divergences += 1;
        self.reset_counter += 1;
    }

    fn slew(&mut self, dt: f64) {
        let o = &mut self.offset;
        let d = o.x - o.applied;
        let max_xy = self.cfg.slew[0] * dt;
        let dxy = Vector2::new(d.x, d.y);
        let n = dxy.norm();
        let step = if n > max_xy { dxy * (max_xy / n) } else { dxy };
        let max_yaw = self.cfg.slew[1].to_radians() * dt;
        let dyaw = wrap(d.z).clamp(-max_yaw, max_yaw);
        o.applied += Vector3::new(step.x, step.y, dyaw);
        o.applied.z = wrap(o.applied.z);
    }

    /// Aligns the features, updates the filter with them, checks their depths; makes a new
    /// keyframe when half the features are gone.
    fn track(&mut self, img: &GrayImage) {
        let cfg = self.cfg;
        let cam = self.camera.clone();
        let k = cam.intrinsics;
        let ekf = self.ekf.as_ref().expect("initialised").clone();
        let pose = camera_pose(&ekf, &cam);
        let kf_pose = camera::world_from_camera(ekf.kp, ekf.kq, &cam.mount);
        let height = pose.position.z;
        let margin = cfg.margin as f64;
        let inside = |u: &Vector2<f64>| {
            u.x >= margin
                && u.y >= margin
                && u.x <= k.width as f64 - 1.0 - margin
                && u.y <= k.height as f64 - 1.0 - margin
        };
        // 1. Alignment of every feature at its predicted position.
        let mut obs: Vec<(usize, Vector2<f64>)> = Vec::with_capacity(self.features.len());
        let mut keep = vec![true; self.features.len()];
        for (i, f) in self.features.iter_mut().enumerate() {
            let Some((point, _, _, depth)) = feature_point(&ekf, &cam, &f.ray_cam) else {
                keep[i] = false;
                self.counts.lost_view += 1;
                continue;
            };
            let Some(u) = project(&cam, &pose, &point).filter(|u| inside(u)) else {
                keep[i] = false;
                self.counts.lost_view += 1;
                continue;
            };
            // The affine map new-frame offsets → anchor-patch offsets, from the floor: two
            // steps along it projected into both views.
            let step = 0.01 * depth.max(0.2);
            let mut ja = Matrix2::zeros();
            let mut jc = Matrix2::zeros();
            let Some(ua) = project(&cam, &kf_pose, &point) else {
                keep[i] = false;
                continue;
            };
            let mut ok = true;
            for (col, e) in [Vector3::x(), Vector3::y()].iter().enumerate() {
                let q = point + e * step;
                match (project(&cam, &kf_pose, &q), project(&cam, &pose, &q)) {
                    (Some(a), Some(c)) => {
                        ja.set_column(col, &(a - ua));
                        jc.set_column(col, &(c - u));
                    }
                    _ => ok = false,
                }
            }
            let Some(a) = jc.try_inverse().map(|ji| ja * ji).filter(|_| ok) else {
                keep[i] = false;
                self.counts.lost_align += 1;
                continue;
            };
            let a32: Matrix2<f32> = a.cast();
            match frontend::align(
                img,
                &f.template,
                &a32,
                [u.x as f32, u.y as f32],
                10,
                cfg.max_shift,
            ) {
                Some(al) if al.rms <= cfg.max_rms && al.min_eig >= cfg.min_texture => {
                    f.px = al.position;
                    obs.push((
                        i,
                        Vector2::new(f64::from(al.position[0]), f64::from(al.position[1])),
                    ));
                }
                Some(al) => {
                    keep[i] = false;
                    if al.rms > cfg.max_rms {
                        self.counts.lost_rms += 1;
                    } else {
                        self.counts.lost_texture += 1;
                    }
                }
                None => {
                    keep[i] = false;
                    self.counts.lost_align += 1;
                }
            }
        }
        // 2. The weighted least-squares update, feature by feature (a sequential EKF: each
        // feature linearised at the state the ones before it left, gated on its normalised
        // innovation, Huber-weighted by inflating its covariance).
        let sigma = cfg.pixel_sigma;
        let mut at = ekf;
        let mut used = 0usize;
        let mut inlier = vec![false; obs.len()];
        // Too few features agreeing with the prediction to outvote one bad one: no update
        // this frame (the IMU, the rangefinder and the grid carry it).
        let agreeing = obs
            .iter()
            .filter(|(i, z)| {
                let f = &self.features[*i];
                let Some((point, j_kp, j_kt, _)) = feature_point(&at, &cam, &f.ray_cam) else {
                    return false;
                };
                let Some((u, h)) = project_with_jacobian(&at, &cam, &point) else {
                    return false;
                };
                let h21 = jacobian21(&h, &j_kp, &j_kt);
                let s = h21 * at.cov * h21.transpose() + Matrix2::identity() * sigma * sigma;
                let r = z - Vector2::new(u[0], u[1]);
                s.try_inverse()
                    .is_some_and(|si| (r.transpose() * si * r)[0] <= cfg.feature_gate)
            })
            .count();
        if height >= cfg.min_height && agreeing >= cfg.min_features {
            for (n, (i, z)) in obs.iter().enumerate() {
                let f = &self.features[*i];
                let Some((point, j_kp, j_kt, _)) = feature_point(&at, &cam, &f.ray_cam) else {
                    continue;
                };
                let Some((u, h)) = project_with_jacobian(&at, &cam, &point) else {
                    continue;
                };
                let r = z - Vector2::new(u[0], u[1]);
                let h21 = jacobian21(&h, &j_kp, &j_kt);
                let ph = at.cov * h21.transpose();
                let r0 = Matrix2::identity() * sigma * sigma;
                let s0 = h21 * ph + r0;
                let Some(si0) = s0.try_inverse() else {
                    continue;
                };
                let nis = (r.transpose() * si0 * r)[0];
                if nis.is_nan() || nis > cfg.feature_gate {
                    continue;
                }
                inlier[n] = true;
                used += 1;
                let e = r.norm() / sigma;
                let (s, si) = if e > cfg.huber {
                    let rr = r0 * (e / cfg.huber);
                    let s = h21 * ph + rr;
                    match s.try_inverse() {
                        Some(si) => (s, si),
                        None => continue,
                    }
                } else {
                    (s0, si0)
                };
                let kg = ph * si;
                let dx = kg * r;
                at.cov -= kg * s * kg.transpose();
                at.inject(&dx);
            }
            at.cov = 0.5 * (at.cov + at.cov.transpose());
        }
        for (n, (i, _)) in obs.iter().enumerate() {
            let f = &mut self.features[*i];
            if inlier[n] {
                f.outliers = 0;
            } else {
                f.outliers += 1;
                self.counts.feature_outliers += 1;
                if f.outliers >= 3 {
                    keep[*i] = false;
                }
            }
        }
        self.used_last = used as u32;
        // A tracking failure: no image update for 0.2 s with the camera at working height
        // (0.5 m and up), counted once until the next update.
        let now = self.last_frame_ns.unwrap_or(0);
        if used > 0 {
            self.no_update_since = None;
            self.failing = false;
        } else {
            let since = *self.no_update_since.get_or_insert(now);
            if !self.failing && height >= 0.5 && now.saturating_sub(since) >= 200_000_000 {
                self.failing = true;
                self.counts.tracking_failures += 1;
            }
        }
        if used > 0 {
            self.counts.updates += 1;
            self.last_error = None;
        } else {
            self.last_error = Some(if height < cfg.min_height {
                "too low for the camera"
            } else {
                "too few features"
            });
        }
        self.ekf = Some(at);
        // 3. Depth filters: once the view has moved enough, triangulate each feature along
        // its keyframe ray and drop it if the depth is not the floor's.
        let ekf = self.ekf.as_ref().expect("initialised");
        let pose = camera_pose(ekf, &cam);
        let kf_pose = camera::world_from_camera(ekf.kp, ekf.kq, &cam.mount);
        let min_par = cfg.depth_parallax_deg.to_radians();
        for (n, (i, z)) in obs.iter().enumerate() {
            let f = &mut self.features[*i];
            if f.checked || !inlier[n] || !keep[*i] {
                continue;
            }
            let Some((_, _, _, depth)) = feature_point(ekf, &cam, &f.ray_cam) else {
                continue;
            };
            let Some(rc) = k.pixel_ray(z.x, z.y) else {
                continue;
            };
            let ray = (kf_pose.rotation * f.ray_cam).normalize();
            let dc = (pose.rotation * rc).normalize();
            let parallax = ray.dot(&dc).clamp(-1.0, 1.0).acos();
            if parallax < min_par {
                continue;
            }
            let tri = |dc: &Vector3<f64>| -> Option<f64> {
                // Closest approach of c_k + s·ray and c + t·dc.
                let w0 = kf_pose.position - pose.position;
                let b = ray.dot(dc);
                let (d, e) = (ray.dot(&w0), dc.dot(&w0));
                let den = 1.0 - b * b;
                (den > 1e-9).then(|| (b * e - d) / den)
            };
            let Some(s) = tri(&dc) else {
                continue;
            };
            // One pixel along the image's x and y changes the depth by about this much.
            let s1 = k
                .pixel_ray(z.x + 1.0, z.y)
                .and_then(|r| tri(&(pose.rotation * r).normalize()))
                .unwrap_or(s);
            let s2 = k
                .pixel_ray(z.x, z.y + 1.0)
                .and_then(|r| tri(&(pose.rotation * r).normalize()))
                .unwrap_or(s);
            let sig = (s1 - s).abs().max((s2 - s).abs()) * sigma.max(0.5);
            if (s - depth).abs() > 3.0 * sig + cfg.depth_tolerance {
                keep[*i] = false;
                self.counts.features_off_plane += 1;
            } else if sig < cfg.depth_tolerance {
                f.checked = true;
            }
        }
        let before = self.features.len();
        let mut it = keep.iter();
        self.features.retain(|_| *it.next().unwrap_or(&false));
        self.counts.features_lost += (before - self.features.len()) as u64;
    }

    /// A new keyframe when half the features are gone (or there is none): the current pose
    /// is cloned, the tracked features are anchored again in this frame (its patch, its ray),
    /// and new corners fill the cells without a feature.
    fn replenish(&mut self, img: &GrayImage) {
        let cfg = self.cfg;
        if self.features.len() * 2 > cfg.max_features {
            return;
        }
        let cam = self.camera.clone();
        let k = cam.intrinsics;
        let ekf = self.ekf.as_mut().expect("initialised");
        let pose = camera_pose(ekf, &cam);
        if pose.position.z < cfg.min_height.max(0.05) {
            return;
        }
        ekf.clone_pose();
        self.counts.keyframes += 1;
        let mut kept = Vec::with_capacity(self.features.len());
        for mut f in std::mem::take(&mut self.features) {
            let (x, y) = (f.px[0], f.px[1]);
            let (Some(rc), Some(t)) = (
                k.pixel_ray(f64::from(x), f64::from(y)),
                Template::grab(img, x, y),
            ) else {
                self.counts.features_lost += 1;
                continue;
            };
            f.ray_cam = rc.normalize();
            f.template = t;
            f.checked = false;
            f.outliers = 0;
            kept.push(f);
        }
        self.features = kept;
        let [cols, rows] = cfg.cells;
        let cell_of = |x: f32, y: f32| {
            let c = ((x / k.width as f32) * cols as f32) as usize;
            let r = ((y / k.height as f32) * rows as f32) as usize;
            c.min(cols - 1) + cols * r.min(rows - 1)
        };
        let mut occupied = vec![false; cols * rows];
        for f in &self.features {
            occupied[cell_of(f.px[0], f.px[1])] = true;
        }
        let half = img.half();
        let det = DetectConfig {
            cells: (cols, rows),
            margin: cfg.margin + frontend::PATCH / 2,
            min_score: cfg.min_score,
        };
        let mut found = frontend::detect(&half, &det, &occupied);
        found.sort_by(|a, b| b.1.total_cmp(&a.1));
        for ([x, y], _) in found {
            if self.features.len() >= cfg.max_features {
                break;
            }
            let Some(rc) = k.pixel_ray(f64::from(x), f64::from(y)) else {
                continue;
            };
            let ray = (pose.rotation * rc).normalize();
            if ray.z > -0.2 {
                continue;
            }
            let Some(template) = Template::grab(img, x, y) else {
                continue;
            };
            self.features.push(Feature {
                template,
                ray_cam: rc.normalize(),
                px: [x, y],
                outliers: 0,
                checked: false,
            });
            self.counts.features_created += 1;
        }
    }

    /// The arena-frame odometry at `t` (the filter's state carried by the applied offset).
    pub fn odometry(&self, t: u64) -> msgs::Odometry {
        let Some(ekf) = &self.ekf else {
            let mut o = msgs::Odometry::default();
            o.header.stamp_ns = t;
            o.position = [f32::NAN; 3];
            o.pose_covariance = [f32::NAN; 21];
            o.velocity_covariance = [f32::NAN; 21];
            return o;
        };
        let off = self.offset.applied;
        let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), off.z);
        let p = GridOffset::apply(&off, &ekf.p);
        let q = rz * ekf.q;
        let v = rz * ekf.v;
        let w = self
            .last_imu
            .map_or(Vector3::zeros(), |(_, _, g)| g - ekf.bg);
        // Pose covariance over (x, y, z, roll, pitch, yaw): the filter's (position, and
        // attitude as a world rotation vector) turned into the arena frame, plus the offset's.
        let r3 = rz.to_rotation_matrix().into_inner();
        let mut pc = SMatrix::<f64, 6, 6>::zeros();
        pc.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(r3 * ekf.position_cov() * r3.transpose()));
        pc.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(r3 * ekf.attitude_cov_world() * r3.transpose()));
        let oc = &self.offset.cov;
        pc[(0, 0)] += oc[(0, 0)];
        pc[(0, 1)] += oc[(0, 1)];
        pc[(1, 0)] += oc[(1, 0)];
        pc[(1, 1)] += oc[(1, 1)];
        pc[(5, 5)] += oc[(2, 2)];
        let mut vc = SMatrix::<f64, 6, 6>::zeros();
        vc.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(r3 * ekf.cov.fixed_view::<3, 3>(idx::V, idx::V) * r3.transpose()));
        let gn = self.cfg.imu.gyro_noise_density.powi(2) * 200.0;
        let bg = ekf.cov.fixed_view::<3, 3>(idx::BG, idx::BG);
        vc.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(bg + Matrix3::identity() * gn));
        let upper = |m: &SMatrix<f64, 6, 6>| {
            let mut u = [0f32; 21];
            let mut n = 0;
            for i in 0..6 {
                for j in i..6 {
                    u[n] = m[(i, j)] as f32;
                    n += 1;
                }
            }
            u
        };
        msgs::Odometry {
            header: msgs::Header {
                stamp_ns: t,
                ..Default::default()
            },
            position: [p.x as f32, p.y as f32, p.z as f32],
            orientation: [q.i as f32, q.j as f32, q.k as f32, q.w as f32],
            velocity: [v.x as f32, v.y as f32, v.z as f32],
            angular_velocity: [w.x as f32, w.y as f32, w.z as f32],
            pose_covariance: upper(&pc),
            velocity_covariance: upper(&vc),
            reset_counter: self.reset_counter,
            features: self.used_last,
            reserved: 0,
        }
    }

    /// The odometry-frame pose (VIO alone, no grid offset): position `[m]` and attitude.
    pub fn vio_pose(&self) -> Option<(Vector3<f64>, UnitQuaternion<f64>)> {
        self.ekf.as_ref().map(|e| (e.p, e.q))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use camera::{Intrinsics, Mount};

    pub(crate) fn down_camera() -> CameraModel {
        CameraModel {
            name: "down".into(),
            id: 0,
            intrinsics: Intrinsics {
                width: 640,
                height: 480,
                fx: 357.0,
                fy: 357.0,
                cx: 319.5,
                cy: 239.5,
                distortion: [-0.28, 0.074, 0.0002, 0.00002, 0.0],
            },
            mount: Mount::from_yaw_pitch(Vector3::new(0.0, 0.0, -0.12), 0.0, 90f64.to_radians()),
        }
    }

    #[test]
    fn the_projection_jacobian_matches_finite_differences() {
        let cam = down_camera();
        let ekf = Eskf::new(
            Vector3::new(3.0, 4.0, 2.5),
            Vector3::zeros(),
            UnitQuaternion::from_euler_angles(0.08, -0.05, 0.9),
            Vector3::zeros(),
            [0.1; 6],
            ImuNoise::default(),
        );
        let p = Vector3::new(3.6, 3.2, 0.0);
        let (u0, h) = project_with_jacobian(&ekf, &cam, &p).unwrap();
        for (col, block) in [(0usize, idx::P), (3, idx::TH)] {
            for i in 0..3 {
                let mut dx = crate::ekf::ErrVec::zeros();
                dx[block + i] = 1e-6;
                let mut e = ekf.clone();
                e.inject(&dx);
                let (u1, _) = project_with_jacobian(&e, &cam, &p).unwrap();
                for r in 0..2 {
                    let fd = (u1[r] - u0[r]) / 1e-6;
                    assert!(
                        (fd - h[(r, col + i)]).abs() < 1e-3 * (1.0 + fd.abs()),
                        "row {r} col {}: {} vs {fd}",
                        col + i,
                        h[(r, col + i)]
                    );
                }
            }
        }
    }

    #[test]
    fn the_keyframe_point_jacobians_match_finite_differences() {
        let cam = down_camera();
        let mut ekf = Eskf::new(
            Vector3::new(3.0, 4.0, 2.5),
            Vector3::zeros(),
            UnitQuaternion::from_euler_angles(0.08, -0.05, 0.9),
            Vector3::zeros(),
            [0.1; 6],
            ImuNoise::default(),
        );
        ekf.kp = Vector3::new(2.5, 4.2, 2.2);
        ekf.kq = UnitQuaternion::from_euler_angles(-0.04, 0.06, 0.7);
        let ray = Vector3::new(0.3, -0.2, 1.0).normalize();
        let (p0, jp, jt, depth) = feature_point(&ekf, &cam, &ray).unwrap();
        assert!(p0.z.abs() < 1e-12 && depth > 2.0);
        for (block, j) in [(idx::KP, jp), (idx::KT, jt)] {
            for i in 0..3 {
                let mut dx = crate::ekf::ErrVec::zeros();
                dx[block + i] = 1e-6;
                let mut e = ekf.clone();
                e.inject(&dx);
                let (p1, ..) = feature_point(&e, &cam, &ray).unwrap();
                let fd = (p1 - p0) / 1e-6;
                for r in 0..3 {
                    assert!(
                        (fd[r] - j[(r, i)]).abs() < 1e-4 * (1.0 + fd[r].abs()),
                        "block {block} row {r} col {i}: {} vs {}",
                        j[(r, i)],
                        fd[r]
                    );
                }
            }
        }
    }

    #[test]
    fn bad_settings_name_their_key() {
        let c = VioConfig {
            pixel_sigma: -1.0,
            ..VioConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("pixel_sigma"), "{e}");
        assert!(VioConfig::default().validate().is_ok());
    }

    /// A pipeline initialised still on the pad (0.6 s of IMU at rest, no rangefinder
    /// return), then `secs` more of IMU samples from `imu(t)` (body FLU specific force and
    /// rate, `t` from the end of the rest) with no rangefinder return at 50 Hz.
    fn on_the_floor(secs: f64, imu: impl Fn(f64) -> (Vector3<f64>, Vector3<f64>)) -> VioPipeline {
        let launch = LaunchPose {
            position: Vector3::new(2.0, 2.0, 0.0),
            yaw: 0.0,
        };
        let mut v = VioPipeline::new(down_camera(), VioConfig::default(), launch).unwrap();
        let rest = 0.6;
        for k in 0..((rest + secs) * 200.0) as u64 {
            let t = k * 5_000_000;
            let ts = t as f64 * 1e-9 - rest;
            let (a, g) = if ts < 0.0 {
                (Vector3::new(0.0, 0.0, msgs::GRAVITY), Vector3::zeros())
            } else {
                imu(ts)
            };
            let mut m = msgs::Imu::default();
            m.header.stamp_ns = t;
            m.accel = [a.x as f32, a.y as f32, a.z as f32];
            m.gyro = [g.x as f32, g.y as f32, g.z as f32];
            v.on_imu(&m);
            if k % 4 == 0 {
                let mut r = msgs::Range::default();
                r.header.stamp_ns = t;
                r.distance = f32::NAN;
                r.min_distance = 0.05;
                r.max_distance = 40.0;
                r.sigma = 0.025;
                v.on_range(&r);
            }
        }
        v
    }

    #[test]
    fn standing_on_the_floor_holds_still_and_skimming_it_keeps_moving() {
        // Standing: the rate and force quiet (a little noise): zero velocity held.
        let noise = |t: f64| 0.004 * (t * 377.0).sin();
        let still = on_the_floor(2.0, |t| {
            (
                Vector3::new(noise(t), -noise(t), msgs::GRAVITY + noise(t)),
                Vector3::new(0.001 * (t * 311.0).sin(), 0.0, 0.0),
            )
        });
        let c = still.counts();
        assert_eq!(c.inits, 1, "{c:?}");
        assert!(c.still_updates > 80, "{c:?}");
        let e = still.filter().unwrap();
        assert!(e.v.norm() < 0.01, "standing: velocity {:?}", e.v);
        // Skimming (pushed or flying low): 1 m/s² east for 1 s, the controller's wobble in
        // the rates (0.05 rad/s at 5 Hz, 1.6 mrad of tilt). The velocity is the IMU's, 1 m/s
        // (the on-floor update held it at zero before the landed test).
        let skim = on_the_floor(1.0, |t| {
            (
                Vector3::new(1.0, 0.0, msgs::GRAVITY),
                Vector3::new(0.05 * (t * std::f64::consts::TAU * 5.0).sin(), 0.0, 0.0),
            )
        });
        let c = skim.counts();
        assert!(c.ground_updates > 40, "{c:?}");
        assert_eq!(c.still_updates, 0, "{c:?}");
        let e = skim.filter().unwrap();
        assert!((e.v.x - 1.0).abs() < 0.1, "skimming: velocity {:?}", e.v);
        assert!(e.v.z.abs() < 0.05, "skimming: velocity {:?}", e.v);
        assert!(
            (e.p.z - VioConfig::default().range_offset).abs() < 0.03,
            "{:?}",
            e.p
        );
    }
}
