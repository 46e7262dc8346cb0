//! The vision pipeline as the stage runs it: the vehicle's pose and camera frames in,
//! `targets` and `obstacles` out. Pure (no bus, no threads): the stage
//! (`stack::vision_stage`), `m7 eval vision`, replay and the tests drive the same calls.
//!
//! - [`Vision::on_pose`]: the newest body pose (`vehicle_local_position` now, VIO's
//!   `odometry` later). A frame's camera pose is that pose carried to the frame's stamp with
//!   its velocity and angular velocity (at most [`VisionConfig::max_pose_age`] ahead), then
//!   through the camera's mount (`camera::world_from_camera`, the one frame boundary).
//! - [`Vision::on_frame`]: a colour frame → its plates; one eye of the stereo pair → the
//!   poles once both eyes of one stamp are in. Frames are skipped (never a panic) with a
//!   counted reason: wrong size, stride or format, no pose, a camera it was not built for.
//! - [`targets_message`], [`obstacles_message`]: the messages of one stamp, a plate seen by
//!   two cameras merged (the smaller covariance kept).

use crate::cluster::{ClusterConfig, Pole, RejectedCluster, poles, poles_explained};
use crate::oblique::{ObliqueConfig, ObliqueScanner};
use crate::plates::{Plate, PlateConfig, PlateDetector, PoseCovariance};
use crate::stereo::{StereoConfig, StereoMatcher};
use crate::{Frame, VisionError};
use camera::{CameraModel, CameraPose, world_from_camera};
use msgs::{
    FrameHeader, Header, ObstacleDetection, Obstacles, TargetDetection, Targets, pixel_format,
};
use nalgebra::{UnitQuaternion, Vector3};

/// The pipeline's settings (`vision.toml`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisionConfig {
    /// Plates.
    pub plates: PlateConfig,
    /// Stereo matching.
    pub stereo: StereoConfig,
    /// Pole clustering.
    pub cluster: ClusterConfig,
    /// Poles in the colour cameras.
    pub oblique: ObliqueConfig,
    /// Pose uncertainty when the estimate carries none: position σ per axis `[m]`.
    pub pose_sigma_position: f64,
    /// … and attitude σ per axis `[rad]`.
    pub pose_sigma_attitude: f64,
    /// The newest pose may be at most this much older than a frame `[s]`.
    pub max_pose_age: f64,
    /// Plates of one colour from two cameras closer than this are one plate `[m]`.
    pub merge_radius: f64,
    /// Frames per second taken of each camera `[Hz]` (0: all): a frame less than 90 % of
    /// the period after the last one taken of its camera is passed over (counted).
    pub rate: f64,
}

impl Default for VisionConfig {
    fn default() -> Self {
        VisionConfig {
            plates: PlateConfig::default(),
            stereo: StereoConfig::default(),
            cluster: ClusterConfig::default(),
            oblique: ObliqueConfig::default(),
            pose_sigma_position: 0.03,
            pose_sigma_attitude: 0.5f64.to_radians(),
            max_pose_age: 0.1,
            merge_radius: 0.3,
            rate: 0.0,
        }
    }
}

impl VisionConfig {
    /// Checks every field (the error names it).
    pub fn validate(&self) -> Result<(), VisionError> {
        self.plates.validate()?;
        self.stereo.validate()?;
        self.cluster.validate()?;
        self.oblique.validate()?;
        for (f, v) in [
            ("pose_sigma_position", self.pose_sigma_position),
            ("pose_sigma_attitude", self.pose_sigma_attitude),
            ("max_pose_age", self.max_pose_age),
            ("merge_radius", self.merge_radius),
            ("rate", self.rate),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(VisionError::Config(format!(
                    "{f} = {v} must be finite, >= 0"
                )));
            }
        }
        Ok(())
    }
}

/// The vehicle's pose estimate at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyPose {
    /// When it holds `[ns]`.
    pub stamp_ns: u64,
    /// Body origin, world ENU `[m]`.
    pub position: Vector3<f64>,
    /// Body FLU → world ENU.
    pub attitude: UnitQuaternion<f64>,
    /// Velocity, world ENU `[m/s]`.
    pub velocity: Vector3<f64>,
    /// Angular velocity, body FLU `[rad/s]`.
    pub angular_velocity: Vector3<f64>,
}

impl BodyPose {
    /// From the message arrays (`[x, y, z, w]` quaternion); `None` when any value is not
    /// finite (velocities that are not become zero).
    pub fn from_arrays(
        stamp_ns: u64,
        position: [f32; 3],
        orientation: [f32; 4],
        velocity: [f32; 3],
        angular_velocity: [f32; 3],
    ) -> Option<BodyPose> {
        if !position.iter().chain(&orientation).all(|v| v.is_finite()) {
            return None;
        }
        let q = nalgebra::Quaternion::new(
            orientation[3] as f64,
            orientation[0] as f64,
            orientation[1] as f64,
            orientation[2] as f64,
        );
        if q.norm() < 0.5 {
            return None;
        }
        let v = |a: [f32; 3]| {
            let v = Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64);
            if v.iter().all(|x| x.is_finite()) {
                v
            } else {
                Vector3::zeros()
            }
        };
        Some(BodyPose {
            stamp_ns,
            position: v(position),
            attitude: UnitQuaternion::from_quaternion(q),
            velocity: v(velocity),
            angular_velocity: v(angular_velocity),
        })
    }

    /// Carried `dt` `[s]` ahead with constant velocity and angular velocity.
    pub fn predict(&self, dt: f64) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let rot = UnitQuaternion::from_scaled_axis(self.angular_velocity * dt);
        (self.position + self.velocity * dt, self.attitude * rot)
    }
}

/// Why frames were skipped, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Skipped {
    /// Size, stride or format not the calibration's.
    pub bad_frame: u64,
    /// No pose yet, or the newest too old or from the future.
    pub no_pose: u64,
    /// A camera the pipeline has no calibration for.
    pub unknown_camera: u64,
    /// A stereo eye whose mate never came (replaced by a newer one).
    pub unpaired: u64,
    /// Passed over to keep to [`VisionConfig::rate`] (not an error).
    pub rate: u64,
}

/// What one frame gave.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// A colour frame's plates and the obstacle poles in it (possibly none; no poles with
    /// `oblique.enabled` false).
    Colour {
        /// Plates.
        plates: Vec<Plate>,
        /// Poles ([`crate::oblique`]).
        poles: Vec<Pole>,
    },
    /// A complete stereo pair's poles (possibly none).
    Poles(Vec<Pole>),
    /// The first eye of a pair: waiting for the other.
    Waiting,
}

struct StereoRig {
    left: CameraModel,
    right: CameraModel,
    matcher: StereoMatcher,
    /// The eye that came first: (camera id, stamp, pixels).
    pending: Option<(u32, u64, Vec<u8>)>,
}

/// The pipeline.
pub struct Vision {
    cfg: VisionConfig,
    colour: Vec<CameraModel>,
    plates: PlateDetector,
    /// One pole scanner per colour camera (none with `oblique.enabled` false).
    oblique: Vec<ObliqueScanner>,
    stereo: Option<StereoRig>,
    pose: Option<BodyPose>,
    skipped: Skipped,
    /// Frames processed, per kind: colour frames, stereo pairs.
    processed: [u64; 2],
    /// Detections made: plates, poles.
    detections: [u64; 2],
    /// The last skip's reason, for the log.
    last_error: Option<String>,
    /// Stamp of the last frame taken, per camera id `[ns]`.
    last_taken: Vec<(u32, u64)>,
    /// Diagnostics ([`Vision::explain`]): the last pair's clusters that were not poles, and
    /// its point cloud in the world frame.
    explain: Option<(Vec<RejectedCluster>, Vec<[f32; 3]>)>,
}

impl Vision {
    /// A pipeline for the colour cameras `colour` and optionally the stereo pair `(left,
    /// right)`.
    pub fn new(
        colour: Vec<CameraModel>,
        stereo: Option<(CameraModel, CameraModel)>,
        cfg: VisionConfig,
    ) -> Result<Vision, VisionError> {
        cfg.validate()?;
        let stereo = match stereo {
            Some((left, right)) => Some(StereoRig {
                matcher: StereoMatcher::new(&left, &right, cfg.stereo)?,
                left,
                right,
                pending: None,
            }),
            None => None,
        };
        let oblique = if cfg.oblique.enabled {
            colour
                .iter()
                .map(|c| ObliqueScanner::new(c, cfg.oblique))
                .collect::<Result<Vec<_>, _>>()?
        } else {
            Vec::new()
        };
        Ok(Vision {
            plates: PlateDetector::new(cfg.plates)?,
            oblique,
            cfg,
            colour,
            stereo,
            pose: None,
            skipped: Skipped::default(),
            processed: [0; 2],
            detections: [0; 2],
            last_error: None,
            last_taken: Vec::new(),
            explain: None,
        })
    }

    /// The settings.
    pub fn config(&self) -> &VisionConfig {
        &self.cfg
    }

    /// The newest pose's horizontal position, world ENU `[m]`.
    pub fn position(&self) -> Option<[f64; 2]> {
        self.pose.as_ref().map(|p| [p.position.x, p.position.y])
    }

    /// The camera ids it reads.
    pub fn camera_ids(&self) -> Vec<u32> {
        let mut v: Vec<u32> = self.colour.iter().map(|c| c.id).collect();
        if let Some(s) = &self.stereo {
            v.extend([s.left.id, s.right.id]);
        }
        v
    }

    /// A newer pose estimate.
    pub fn on_pose(&mut self, pose: BodyPose) {
        if self.pose.is_none_or(|p| pose.stamp_ns >= p.stamp_ns) {
            self.pose = Some(pose);
        }
    }

    fn camera_pose(&self, stamp_ns: u64, cam: &CameraModel) -> Option<CameraPose> {
        let p = self.pose?;
        let dt = (stamp_ns as f64 - p.stamp_ns as f64) * 1e-9;
        if !(-self.cfg.max_pose_age..=self.cfg.max_pose_age).contains(&dt) {
            return None;
        }
        let (pos, att) = p.predict(dt);
        Some(world_from_camera(pos, att, &cam.mount))
    }

    fn pose_covariance(&self) -> PoseCovariance {
        PoseCovariance::isotropic(self.cfg.pose_sigma_position, self.cfg.pose_sigma_attitude)
    }

    fn skip(&mut self, e: VisionError) -> Option<Output> {
        match e {
            VisionError::UnknownCamera(_) => self.skipped.unknown_camera += 1,
            _ => self.skipped.bad_frame += 1,
        }
        self.last_error = Some(e.to_string());
        None
    }

    /// One camera frame; `None` when it was skipped (counted, [`Vision::skipped`]).
    pub fn on_frame(&mut self, header: &FrameHeader, pixels: &[u8]) -> Option<Output> {
        let id = header.camera_id;
        let stamp = header.header.stamp_ns;
        if self.cfg.rate > 0.0 {
            let min_gap = (0.9e9 / self.cfg.rate) as u64;
            match self.last_taken.iter_mut().find(|(c, _)| *c == id) {
                Some((_, last)) if stamp < last.saturating_add(min_gap) && stamp >= *last => {
                    self.skipped.rate += 1;
                    return None;
                }
                Some((_, last)) => *last = stamp,
                None => self.last_taken.push((id, stamp)),
            }
        }
        if let Some(ci) = self.colour.iter().position(|c| c.id == id) {
            let k = self.colour[ci].intrinsics;
            let frame = match Frame::new(header, pixels, pixel_format::RGB8, (k.width, k.height)) {
                Ok(f) => f,
                Err(e) => return self.skip(e),
            };
            let Some(pose) = self.camera_pose(stamp, &self.colour[ci]) else {
                self.skipped.no_pose += 1;
                return None;
            };
            let cov = self.pose_covariance();
            let cam = &self.colour[ci];
            let plates = match self.plates.detect(&frame, cam, &pose, &cov) {
                Ok(p) => p,
                Err(e) => return self.skip(e),
            };
            let poles = match self.oblique.get(ci).map(|s| s.detect(&frame, &pose)) {
                Some(Ok(p)) => p,
                Some(Err(e)) => return self.skip(e),
                None => Vec::new(),
            };
            self.processed[0] += 1;
            self.detections[0] += plates.len() as u64;
            self.detections[1] += poles.len() as u64;
            return Some(Output::Colour { plates, poles });
        }
        let Some(rig) = self.stereo.as_ref() else {
            return self.skip(VisionError::UnknownCamera(id));
        };
        let (lid, rid) = (rig.left.id, rig.right.id);
        if id != lid && id != rid {
            return self.skip(VisionError::UnknownCamera(id));
        }
        let k = if id == lid {
            rig.left.intrinsics
        } else {
            rig.right.intrinsics
        };
        if let Err(e) = Frame::new(header, pixels, pixel_format::MONO8, (k.width, k.height)) {
            return self.skip(e);
        }
        // Pair the eyes by stamp.
        let pending = self.stereo.as_mut().and_then(|r| r.pending.take());
        let (left_px, right_px): (Vec<u8>, &[u8]);
        match pending {
            Some((pid, pstamp, ppx)) if pstamp == stamp && pid != id => {
                if id == rid {
                    left_px = ppx;
                    right_px = pixels;
                } else {
                    // The right eye came first: swap roles.
                    let left_owned = pack(header, pixels);
                    return self.pair(header, &left_owned, &ppx);
                }
            }
            other => {
                if other.is_some() {
                    self.skipped.unpaired += 1;
                }
                let packed = pack(header, pixels);
                if let Some(r) = self.stereo.as_mut() {
                    r.pending = Some((id, stamp, packed));
                }
                return Some(Output::Waiting);
            }
        }
        self.pair(header, &left_px, right_px)
    }

    /// Both eyes of `header`'s stamp: `left` packed, `right` as received (or packed).
    fn pair(&mut self, header: &FrameHeader, left: &[u8], right: &[u8]) -> Option<Output> {
        let stamp = header.header.stamp_ns;
        let rig = self.stereo.as_ref()?;
        let (kl, kr) = (rig.left.intrinsics, rig.right.intrinsics);
        let Some(pose) = self.camera_pose(stamp, &rig.left) else {
            self.skipped.no_pose += 1;
            return None;
        };
        let lf = match Frame::packed(kl.width as usize, kl.height as usize, 1, left) {
            Ok(f) => f,
            Err(e) => return self.skip(e),
        };
        // The right eye: as received (its own stride) unless it was packed.
        let rh = FrameHeader {
            camera_id: rig.right.id,
            width: kr.width,
            height: kr.height,
            stride: if right.len() == (kr.width * kr.height) as usize {
                kr.width
            } else {
                header.stride
            },
            pixel_format: pixel_format::MONO8,
            ..*header
        };
        let rf = match Frame::new(&rh, right, pixel_format::MONO8, (kr.width, kr.height)) {
            Ok(f) => f,
            Err(e) => return self.skip(e),
        };
        let cluster = self.cfg.cluster;
        let rig = self.stereo.as_mut()?;
        let rows = if rig.matcher.config().crop_rows {
            rig.matcher
                .rows_seeing(&pose, cluster.volume(), rig.matcher.config().crop_margin)
        } else {
            0..kl.height as usize
        };
        let found = match rig.matcher.points_in_rows(&lf, &rf, rows) {
            Ok(points) => match self.explain.as_mut() {
                None => poles(points, &pose, &cluster),
                Some((rejected, world)) => {
                    rejected.clear();
                    world.clear();
                    world.extend(points.iter().map(|p| {
                        let w = pose.rotation * Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
                            + pose.position;
                        [w.x as f32, w.y as f32, w.z as f32]
                    }));
                    poles_explained(points, &pose, &cluster, Some(rejected))
                }
            },
            Err(e) => return self.skip(e),
        };
        self.processed[1] += 1;
        self.detections[1] += found.len() as u64;
        Some(Output::Poles(found))
    }

    /// Keep, per stereo pair, the clusters that were not poles and the point cloud (world
    /// ENU) for [`Vision::explained`]: the evaluation's diagnostics, off by default.
    pub fn explain(&mut self, on: bool) {
        self.explain = on.then(Default::default);
    }

    /// The last pair's clusters that were not poles, and its points (world ENU) `[m]`; empty
    /// unless [`Vision::explain`] is on.
    pub fn explained(&self) -> (&[RejectedCluster], &[[f32; 3]]) {
        self.explain
            .as_ref()
            .map_or((&[], &[]), |(r, w)| (r.as_slice(), w.as_slice()))
    }

    /// The stereo matcher (its last pair's rectified images and disparity), if there is a pair.
    pub fn stereo_matcher(&self) -> Option<&StereoMatcher> {
        self.stereo.as_ref().map(|r| &r.matcher)
    }

    /// Frames skipped so far, by reason.
    pub fn skipped(&self) -> Skipped {
        self.skipped
    }

    /// Colour frames and stereo pairs processed, plates and poles found.
    pub fn counts(&self) -> ([u64; 2], [u64; 2]) {
        (self.processed, self.detections)
    }

    /// Blobs the plate filters turned down, by reason.
    pub fn plate_rejects(&self) -> crate::plates::Rejects {
        self.plates.rejects()
    }

    /// The reason of the last skipped frame.
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }
}

/// A frame's pixels without row padding.
fn pack(h: &FrameHeader, px: &[u8]) -> Vec<u8> {
    let bpp = if h.pixel_format == pixel_format::RGB8 {
        3
    } else {
        1
    };
    let row = h.width as usize * bpp;
    let stride = h.stride as usize;
    if stride == row {
        return px[..row * h.height as usize].to_vec();
    }
    let mut v = Vec::with_capacity(row * h.height as usize);
    for y in 0..h.height as usize {
        v.extend_from_slice(&px[y * stride..y * stride + row]);
    }
    v
}

/// The `targets` message of one stamp from every camera's plates: a plate seen by two cameras
/// (same colour, within `merge_radius` `[m]`) is kept once, from the camera with the smaller
/// covariance; at most [`msgs::MAX_TARGET_DETECTIONS`], the most confident first.
pub fn targets_message(stamp_ns: u64, plates: &[(u32, Plate)], merge_radius: f64) -> Targets {
    let mut kept: Vec<(u32, Plate)> = Vec::new();
    for (cam, p) in plates {
        let trace = p.covariance[0] + p.covariance[3];
        match kept.iter_mut().find(|(_, q)| {
            q.color == p.color
                && (q.position[0] - p.position[0]).hypot(q.position[1] - p.position[1])
                    < merge_radius
        }) {
            Some(k) => {
                if trace < k.1.covariance[0] + k.1.covariance[3] {
                    *k = (*cam, *p);
                }
            }
            None => kept.push((*cam, *p)),
        }
    }
    kept.sort_by(|a, b| b.1.confidence.total_cmp(&a.1.confidence));
    let mut m = Targets {
        header: Header {
            stamp_ns,
            ..Default::default()
        },
        ..Default::default()
    };
    for (cam, p) in kept.iter().take(m.detections.len()) {
        m.detections[m.count as usize] = TargetDetection {
            position: p.position.map(|v| v as f32),
            heading: f32::NAN,
            position_covariance: p.covariance.map(|v| v as f32),
            pixel: p.pixel.map(|v| v as f32),
            color: p.color,
            camera_id: *cam,
            confidence: p.confidence as f32,
            reserved: 0,
        };
        m.count += 1;
    }
    m
}

/// The `obstacles` message of one stereo pair; at most [`msgs::MAX_OBSTACLE_DETECTIONS`], the
/// nearest first (the order [`poles`] returns).
pub fn obstacles_message(stamp_ns: u64, found: &[Pole]) -> Obstacles {
    let mut m = Obstacles {
        header: Header {
            stamp_ns,
            ..Default::default()
        },
        ..Default::default()
    };
    for p in found.iter().take(m.detections.len()) {
        m.detections[m.count as usize] = ObstacleDetection {
            position: p.position.map(|v| v as f32),
            radius: p.radius as f32,
            height: p.height as f32,
            position_covariance: p.covariance.map(|v| v as f32),
            points: p.points,
        };
        m.count += 1;
    }
    m
}

/// The poles of one stamp from several sources (the stereo pair, each colour camera) as one
/// list: of two closer than `radius` `[m]` the one with the smaller covariance is kept (one pole
/// seen twice), sorted by horizontal distance from `from` (world ENU `[m]`).
pub fn merge_poles(mut found: Vec<Pole>, radius: f64, from: [f64; 2]) -> Vec<Pole> {
    let trace = |p: &Pole| p.covariance[0] + p.covariance[3];
    found.sort_by(|a, b| trace(a).total_cmp(&trace(b)));
    let mut kept: Vec<Pole> = Vec::new();
    for p in found {
        if kept
            .iter()
            .all(|q| (q.position[0] - p.position[0]).hypot(q.position[1] - p.position[1]) > radius)
        {
            kept.push(p);
        }
    }
    let d = |p: &Pole| (p.position[0] - from[0]).hypot(p.position[1] - from[1]);
    kept.sort_by(|a, b| d(a).total_cmp(&d(b)));
    kept
}
