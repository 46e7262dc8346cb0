//! # camera: the rig's geometry, shared by the renderer and every perception crate
//!
//! - [`Intrinsics`]: pinhole (`fx, fy, cx, cy`) with OpenCV's radial-tangential ("plumb bob")
//!   distortion `(k1, k2, p1, p2, k3)`. Pixel coordinates follow OpenCV: the centre of the
//!   top-left pixel is `(0, 0)`, `u` to the right, `v` down.
//! - [`Mount`]: where a camera sits on the vehicle: the optical frame (x right, y down, z along
//!   the optical axis, as ROS's `*_optical_frame`) relative to body FLU.
//! - [`CameraModel`]: both, plus the camera's name and id ([`msgs::camera_id`]-compatible `u32`).
//!
//! The frame boundary of this crate is [`world_from_camera`]: body pose (world ENU, body FLU →
//! world) and mount → camera pose in the world. Everything is `f64`.
#![warn(missing_docs)]

pub mod config;

pub use config::{CAMERA_NAMES, Rig, RigCamera};
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

/// What can be wrong with a camera's parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// A parameter is NaN, infinite or out of its range.
    #[error("camera `{camera}`: {what} = {value} is invalid: {why}")]
    Invalid {
        /// Camera name.
        camera: String,
        /// The parameter.
        what: &'static str,
        /// Its value.
        value: f64,
        /// The rule it breaks.
        why: &'static str,
    },
    /// A camera of the rig has no table in a file.
    #[error("camera `{camera}` is missing from {file}")]
    Missing {
        /// Camera name.
        camera: String,
        /// Where it should be.
        file: &'static str,
    },
    /// A camera table names no camera of the rig.
    #[error(
        "unknown camera `{camera}` (the rig: down, front, left, right, back, stereo_left, stereo_right)"
    )]
    Unknown {
        /// The name found.
        camera: String,
    },
    /// Unsupported pixel format.
    #[error(
        "camera `{camera}`: pixel_format = \"{found}\" is not allowed: one of \"mono8\", \"rgb8\""
    )]
    PixelFormat {
        /// Camera name.
        camera: String,
        /// The value found.
        found: String,
    },
    /// A file could not be read or parsed.
    #[error("{file}: {reason}")]
    File {
        /// Path.
        file: String,
        /// Why.
        reason: String,
    },
    /// The distortion folds over inside the image (two directions map to one pixel).
    #[error(
        "camera `{camera}`: the distortion (k1, k2, p1, p2, k3) = {distortion:?} is not \
         invertible out to the image corner {corner:?} px: the radial map folds over"
    )]
    NotInvertible {
        /// Camera name.
        camera: String,
        /// The coefficients.
        distortion: [f64; 5],
        /// The corner where inversion fails.
        corner: [f64; 2],
    },
}

/// Pinhole intrinsics with radial-tangential distortion (OpenCV convention).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Image width `[px]`.
    pub width: u32,
    /// Image height `[px]`.
    pub height: u32,
    /// Focal length x `[px]`.
    pub fx: f64,
    /// Focal length y `[px]`.
    pub fy: f64,
    /// Principal point x `[px]`.
    pub cx: f64,
    /// Principal point y `[px]`.
    pub cy: f64,
    /// `(k1, k2, p1, p2, k3)` `[-]`.
    pub distortion: [f64; 5],
}

impl Intrinsics {
    /// Normalised undistorted image coordinates `(x, y) = (X/Z, Y/Z)` → distorted ones.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Jacobian of [`Self::distort`] with respect to `(x, y)`, row-major.
    pub fn distort_jacobian(&self, x: f64, y: f64) -> [[f64; 2]; 2] {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        // d radial / d r2
        let dr = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3);
        [
            [
                radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x,
                2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y,
            ],
            [
                2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y,
                radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x,
            ],
        ]
    }

    /// Distorted normalised coordinates → undistorted, by Newton's method on [`Self::distort`]
    /// (to 1e-12); `None` when it does not converge (outside the model's invertible region).
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..50 {
            let (fx, fy) = self.distort(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex.abs() < 1e-12 && ey.abs() < 1e-12 {
                return Some((x, y));
            }
            let [[a, b], [c, d]] = self.distort_jacobian(x, y);
            let det = a * d - b * c;
            if det.abs() <= 1e-12 || det.is_nan() {
                return None;
            }
            x -= (d * ex - b * ey) / det;
            y -= (a * ey - c * ex) / det;
            if !(x.is_finite() && y.is_finite()) {
                return None;
            }
        }
        let (fx, fy) = self.distort(x, y);
        ((fx - xd).abs() < 1e-9 && (fy - yd).abs() < 1e-9).then_some((x, y))
    }

    /// A point in the camera's optical frame `[m]` → pixel `[px]`; `None` behind the camera.
    pub fn project(&self, p: Vector3<f64>) -> Option<[f64; 2]> {
        if p.z <= 1e-9 || p.z.is_nan() {
            return None;
        }
        let (xd, yd) = self.distort(p.x / p.z, p.y / p.z);
        Some([self.fx * xd + self.cx, self.fy * yd + self.cy])
    }

    /// Pixel `[px]` → the ray through it in the optical frame, scaled to `z = 1`.
    pub fn pixel_ray(&self, u: f64, v: f64) -> Option<Vector3<f64>> {
        let (x, y) = self.undistort((u - self.cx) / self.fx, (v - self.cy) / self.fy)?;
        Some(Vector3::new(x, y, 1.0))
    }

    /// Whether a pixel position lies inside the image (pixel centres 0 ..= width − 1).
    pub fn contains(&self, px: [f64; 2]) -> bool {
        px[0] >= -0.5
            && px[1] >= -0.5
            && px[0] <= self.width as f64 - 0.5
            && px[1] <= self.height as f64 - 0.5
    }

    /// The horizontal field of view through the principal point, edge to edge `[deg]`.
    pub fn hfov_deg(&self) -> Option<f64> {
        let l = self.pixel_ray(-0.5, self.cy)?;
        let r = self.pixel_ray(self.width as f64 - 0.5, self.cy)?;
        Some((l.x.atan() - r.x.atan()).abs().to_degrees())
    }

    /// Checks ranges and that the distortion is invertible out to every image corner.
    pub fn validate(&self, camera: &str) -> Result<(), CameraError> {
        let bad = |what, value: f64, why| CameraError::Invalid {
            camera: camera.to_string(),
            what,
            value,
            why,
        };
        for (what, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 1.0) {
                return Err(bad(what, v, "must be a finite focal length > 1 px"));
            }
        }
        for (what, v, max) in [
            ("cx", self.cx, self.width as f64),
            ("cy", self.cy, self.height as f64),
        ] {
            if !(v.is_finite() && v >= 0.0 && v <= max) {
                return Err(bad(
                    what,
                    v,
                    "the principal point must lie inside the image",
                ));
            }
        }
        for (i, d) in self.distortion.iter().enumerate() {
            if !(d.is_finite() && d.abs() < 10.0) {
                let what = ["k1", "k2", "p1", "p2", "k3"][i];
                return Err(bad(
                    what,
                    *d,
                    "distortion coefficients must be finite, |d| < 10",
                ));
            }
        }
        let (w, h) = (self.width as f64 - 0.5, self.height as f64 - 0.5);
        for corner in [[-0.5, -0.5], [w, -0.5], [-0.5, h], [w, h]] {
            // Invertible along the whole diagonal from the centre to the corner: det J > 0.
            for k in 1..=64 {
                let s = k as f64 / 64.0;
                let u = self.cx + s * (corner[0] - self.cx);
                let v = self.cy + s * (corner[1] - self.cy);
                let ok = self.pixel_ray(u, v).is_some_and(|r| {
                    let [[a, b], [c, d]] = self.distort_jacobian(r.x, r.y);
                    a * d - b * c > 0.0
                });
                if !ok {
                    return Err(CameraError::NotInvertible {
                        camera: camera.to_string(),
                        distortion: self.distortion,
                        corner,
                    });
                }
            }
        }
        Ok(())
    }
}

/// Where a camera sits on the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mount {
    /// Optical centre in the body frame, FLU `[m]`.
    pub position: Vector3<f64>,
    /// Rotation optical frame → body FLU (its columns are the camera's x, y, z axes in body).
    pub rotation: Rotation3<f64>,
}

impl Mount {
    /// A camera whose optical axis points at azimuth `yaw` (about body z, 0 = forward, 90° =
    /// left) and `pitch` below the body's horizontal plane (90° = straight down), with its
    /// image rows level (x axis horizontal, to the right of the view direction) `[rad]`.
    /// Straight down (`pitch` = 90°) keeps the image top toward the azimuth `yaw`.
    pub fn from_yaw_pitch(position: Vector3<f64>, yaw: f64, pitch: f64) -> Mount {
        let (sy, cy) = yaw.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let z = Vector3::new(cp * cy, cp * sy, -sp);
        let x = Vector3::new(sy, -cy, 0.0);
        let y = z.cross(&x);
        Mount {
            position,
            rotation: Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z])),
        }
    }
}

/// A camera of the rig: name, id, intrinsics, mount.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    /// Name (`down`, `front`, …, as in `cameras.toml`).
    pub name: String,
    /// Id (`msgs::camera_id`).
    pub id: u32,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Extrinsics.
    pub mount: Mount,
}

/// Pose of a camera in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Rotation optical frame → world ENU.
    pub rotation: Rotation3<f64>,
    /// Optical centre, world ENU `[m]`.
    pub position: Vector3<f64>,
}

impl CameraPose {
    /// A world point `[m]` in the optical frame (`R_cw (p − c)`).
    pub fn to_camera(&self, p: Point3<f64>) -> Vector3<f64> {
        self.rotation.inverse() * (p.coords - self.position)
    }
}

/// The frame boundary: the body's pose (position world ENU `[m]`, attitude body FLU → world
/// ENU) and the camera's mount → the camera's pose in the world.
pub fn world_from_camera(
    body_position: Vector3<f64>,
    body_attitude: UnitQuaternion<f64>,
    mount: &Mount,
) -> CameraPose {
    let r_wb = body_attitude.to_rotation_matrix();
    CameraPose {
        rotation: r_wb * mount.rotation,
        position: body_position + r_wb * mount.position,
    }
}

impl CameraModel {
    /// Projects a world point into this camera for a body pose; `None` behind the camera.
    pub fn project_world(&self, pose: &CameraPose, p: Point3<f64>) -> Option<[f64; 2]> {
        self.intrinsics.project(pose.to_camera(p))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn euroc() -> Intrinsics {
        // EuRoC MAV dataset cam0 (MT9V034, 752×480): its published calibration.
        Intrinsics {
            width: 752,
            height: 480,
            fx: 458.654,
            fy: 457.296,
            cx: 367.215,
            cy: 248.375,
            distortion: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0],
        }
    }

    #[test]
    fn undistort_inverts_distort() {
        let k = euroc();
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.9, 0.6), (1.0, 0.7)] {
            let (xd, yd) = k.distort(x, y);
            let (xu, yu) = k.undistort(xd, yd).unwrap();
            assert!((xu - x).abs() < 1e-10 && (yu - y).abs() < 1e-10, "{x} {y}");
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let k = euroc();
        let (x, y, h) = (0.4, -0.3, 1e-6);
        let j = k.distort_jacobian(x, y);
        let (a, b) = k.distort(x + h, y);
        let (c, d) = k.distort(x - h, y);
        let (e, f) = k.distort(x, y + h);
        let (g, i) = k.distort(x, y - h);
        let num = [
            [(a - c) / (2.0 * h), (e - g) / (2.0 * h)],
            [(b - d) / (2.0 * h), (f - i) / (2.0 * h)],
        ];
        for r in 0..2 {
            for c in 0..2 {
                assert!((j[r][c] - num[r][c]).abs() < 1e-7, "{r}{c}");
            }
        }
    }

    #[test]
    fn pinhole_projection_is_k_times_normalised_point() {
        let mut k = euroc();
        k.distortion = [0.0; 5];
        let p = k.project(Vector3::new(0.5, -0.25, 2.0)).unwrap();
        assert!((p[0] - (458.654 * 0.25 + 367.215)).abs() < 1e-12);
        assert!((p[1] - (457.296 * -0.125 + 248.375)).abs() < 1e-12);
        assert!(k.project(Vector3::new(0.0, 0.0, -1.0)).is_none());
        let r = k.pixel_ray(p[0], p[1]).unwrap();
        assert!((r.x - 0.25).abs() < 1e-12 && (r.y + 0.125).abs() < 1e-12);
    }

    #[test]
    fn mounts_point_where_named() {
        let down = Mount::from_yaw_pitch(Vector3::zeros(), 0.0, 90f64.to_radians());
        let z = down.rotation * Vector3::z();
        let y = down.rotation * Vector3::y();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        // Image down = body backward: the image top is the front.
        assert!((y - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        let front = Mount::from_yaw_pitch(Vector3::zeros(), 0.0, 0.0);
        assert!((front.rotation * Vector3::x() - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        assert!((front.rotation * Vector3::y() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        let left = Mount::from_yaw_pitch(Vector3::zeros(), 90f64.to_radians(), 0.0);
        assert!((left.rotation * Vector3::z() - Vector3::y()).norm() < 1e-12);
        assert!((down.rotation.matrix().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn euroc_calibration_is_valid_and_about_90_degrees_wide() {
        let k = euroc();
        k.validate("cam0").unwrap();
        let h = k.hfov_deg().unwrap();
        assert!((85.0..100.0).contains(&h), "{h}");
        let mut folded = k;
        folded.distortion = [-0.9, 0.0, 0.0, 0.0, 0.0];
        assert!(matches!(
            folded.validate("x"),
            Err(CameraError::NotInvertible { .. })
        ));
    }

    #[test]
    fn a_world_point_ahead_projects_to_the_principal_point() {
        let cam = CameraModel {
            name: "front".into(),
            id: 1,
            intrinsics: euroc(),
            mount: Mount::from_yaw_pitch(Vector3::new(0.1, 0.0, 0.0), 0.0, 0.0),
        };
        // Body at (10, 10, 2) yawed 90° (facing north): the camera looks along +y.
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 90f64.to_radians());
        let pose = world_from_camera(Vector3::new(10.0, 10.0, 2.0), q, &cam.mount);
        assert!((pose.position - Vector3::new(10.0, 10.1, 2.0)).norm() < 1e-12);
        let p = cam
            .project_world(&pose, Point3::new(10.0, 15.0, 2.0))
            .unwrap();
        assert!((p[0] - 367.215).abs() < 1e-9 && (p[1] - 248.375).abs() < 1e-9);
        // A point to the east (the camera's right) lands right of centre.
        let p = cam
            .project_world(&pose, Point3::new(11.0, 15.0, 2.0))
            .unwrap();
        assert!(p[0] > 367.215);
    }
}
