//! Where the cameras can see robots: the union of each camera's ground footprint, as polygons
//! on a horizontal plane (world ENU `[m]`). The tracker uses it for negative information (a
//! robot predicted inside it but not detected was probably not there) and for "out of view";
//! the evaluation's detection model uses the same polygons, so both agree on what is visible.
//!
//! A camera's footprint: the rays through `samples` points along each side of its image
//! border (lens distortion included, through [`camera::Intrinsics::pixel_ray`]) intersected
//! with the plane `z = height`, each cut at `max_range` horizontal distance from the camera
//! (rays at or above the horizon end at that range in their azimuth). The polygon through
//! those points is exact on the border samples and follows the straight chords between them.

use camera::{CameraModel, world_from_camera};
use nalgebra::{UnitQuaternion, Vector3};

/// The union of ground polygons.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Footprint {
    /// Polygons, vertices in order, world ENU `[m]`.
    pub polygons: Vec<Vec<[f64; 2]>>,
}

impl Footprint {
    /// Nothing in view.
    pub fn empty() -> Footprint {
        Footprint::default()
    }

    /// Whether `p` `[m]` lies inside any polygon (even-odd rule per polygon).
    pub fn contains(&self, p: [f64; 2]) -> bool {
        self.polygons.iter().any(|poly| inside(poly, p))
    }

    /// The footprint of `cameras` on a body at `position` (world ENU `[m]`) with `attitude`
    /// (body FLU → world ENU), on the plane `z = height` `[m]`, cut at `max_range` `[m]`.
    /// To evaluate the same rig at many poses, build a [`FootprintModel`] once.
    pub fn of_cameras<'a>(
        cameras: impl IntoIterator<Item = &'a CameraModel>,
        position: Vector3<f64>,
        attitude: UnitQuaternion<f64>,
        height: f64,
        max_range: f64,
        samples: usize,
    ) -> Footprint {
        FootprintModel::new(cameras, height, max_range, samples).at(position, attitude)
    }

    /// The area covered, counting overlaps twice `[m²]` (shoelace per polygon).
    pub fn summed_area(&self) -> f64 {
        self.polygons
            .iter()
            .map(|p| {
                let mut a = 0.0;
                for i in 0..p.len() {
                    let (q, r) = (p[i], p[(i + 1) % p.len()]);
                    a += q[0] * r[1] - r[0] * q[1];
                }
                0.5 * a.abs()
            })
            .sum()
    }
}

/// A rig's footprint geometry: each camera's mount and the rays (camera frame) through its
/// border samples, undistorted once. [`FootprintModel::at`] gives the footprint at a pose, the
/// same as [`Footprint::of_cameras`] without undistorting every border pixel again.
#[derive(Debug, Clone, PartialEq)]
pub struct FootprintModel {
    cameras: Vec<(camera::Mount, Vec<Vector3<f64>>)>,
    height: f64,
    max_range: f64,
}

impl FootprintModel {
    /// `samples` points per side of each camera's image border, on the plane `z = height`
    /// `[m]`, cut at `max_range` `[m]`.
    pub fn new<'a>(
        cameras: impl IntoIterator<Item = &'a CameraModel>,
        height: f64,
        max_range: f64,
        samples: usize,
    ) -> FootprintModel {
        let samples = samples.max(1);
        let cameras = cameras
            .into_iter()
            .map(|cam| {
                let (w, h) = (cam.intrinsics.width as f64, cam.intrinsics.height as f64);
                let mut border = Vec::with_capacity(4 * samples);
                for i in 0..samples {
                    let s = i as f64 / samples as f64;
                    border.push((s * w, 0.0));
                }
                for i in 0..samples {
                    let s = i as f64 / samples as f64;
                    border.push((w, s * h));
                }
                for i in 0..samples {
                    let s = i as f64 / samples as f64;
                    border.push((w - s * w, h));
                }
                for i in 0..samples {
                    let s = i as f64 / samples as f64;
                    border.push((0.0, h - s * h));
                }
                let rays = border
                    .into_iter()
                    .filter_map(|(u, v)| cam.intrinsics.pixel_ray(u, v))
                    .collect();
                (cam.mount, rays)
            })
            .collect();
        FootprintModel {
            cameras,
            height,
            max_range,
        }
    }

    /// The footprint on a body at `position` (world ENU `[m]`) with `attitude` (body FLU →
    /// world ENU).
    pub fn at(&self, position: Vector3<f64>, attitude: UnitQuaternion<f64>) -> Footprint {
        let (height, max_range) = (self.height, self.max_range);
        let mut polygons = Vec::with_capacity(self.cameras.len());
        for (mount, rays) in &self.cameras {
            let pose = world_from_camera(position, attitude, mount);
            let c = pose.position;
            let mut poly = Vec::with_capacity(rays.len());
            for ray in rays {
                let d = pose.rotation * ray;
                let horiz = d.x.hypot(d.y);
                if horiz < 1e-9 {
                    poly.push([c.x, c.y]);
                    continue;
                }
                let reach = if d.z < -1e-9 {
                    let t = (height - c.z) / d.z;
                    (t * horiz).clamp(0.0, max_range)
                } else {
                    max_range
                };
                poly.push([c.x + d.x / horiz * reach, c.y + d.y / horiz * reach]);
            }
            if poly.len() >= 3 {
                polygons.push(poly);
            }
        }
        Footprint { polygons }
    }
}

fn inside(poly: &[[f64; 2]], p: [f64; 2]) -> bool {
    let mut c = false;
    let n = poly.len();
    let mut j = n.wrapping_sub(1);
    for i in 0..n {
        let (a, b) = (poly[i], poly[j]);
        if (a[1] > p[1]) != (b[1] > p[1])
            && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0]
        {
            c = !c;
        }
        j = i;
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use camera::{Intrinsics, Mount};

    #[test]
    fn a_pinhole_looking_down_sees_its_closed_form_rectangle() {
        // fx = fy = 320 on 640 × 480 looking straight down from 2 m, image top forward (+x):
        // ±1.5 m along x, ±2 m along y.
        let cam = CameraModel {
            name: "down".into(),
            id: 0,
            intrinsics: Intrinsics {
                width: 640,
                height: 480,
                fx: 320.0,
                fy: 320.0,
                cx: 320.0,
                cy: 240.0,
                distortion: [0.0; 5],
            },
            mount: Mount::from_yaw_pitch(Vector3::zeros(), 0.0, std::f64::consts::FRAC_PI_2),
        };
        let f = Footprint::of_cameras(
            [&cam],
            Vector3::new(10.0, 10.0, 2.0),
            UnitQuaternion::identity(),
            0.0,
            50.0,
            8,
        );
        assert!((f.summed_area() - 12.0).abs() < 1e-6, "{}", f.summed_area());
        assert!(f.contains([11.4, 11.9]));
        assert!(f.contains([8.6, 8.1]));
        assert!(!f.contains([10.0, 12.1]));
        assert!(!f.contains([11.6, 10.0]));
        // Cut at 1 m: the reachable border points all lie on the 1 m circle.
        let f = Footprint::of_cameras(
            [&cam],
            Vector3::new(10.0, 10.0, 2.0),
            UnitQuaternion::identity(),
            0.0,
            1.0,
            8,
        );
        assert!(
            f.polygons[0]
                .iter()
                .all(|p| ((p[0] - 10.0).hypot(p[1] - 10.0) - 1.0).abs() < 1e-9),
            "{:?}",
            f.polygons
        );
        assert!(!Footprint::empty().contains([0.0, 0.0]));
    }
}
