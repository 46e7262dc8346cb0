//! Ground truth from the geometry, for perception tests and evaluation: where each visible grid
//! intersection and each visible target plate's centre appears in a frame, computed on the CPU
//! (`f64`) from the camera model and the scene, independently of the shader.

use crate::{ArenaLook, Scene};
use camera::{CameraModel, CameraPose, Intrinsics};
use nalgebra::{Point3, Vector3};

/// A grid intersection in view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridNodeView {
    /// Column and row of the node (x = ix · spacing, y = iy · spacing) `[-]`.
    pub ix: u32,
    /// Row `[-]`.
    pub iy: u32,
    /// The node, world ENU `[m]`.
    pub world: [f64; 3],
    /// Its pixel `[px]`.
    pub pixel: [f64; 2],
    /// Depth along the optical axis `[m]`.
    pub depth: f64,
}

/// A target plate in view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlateView {
    /// Robot id.
    pub robot: u32,
    /// `msgs::color`.
    pub color: u32,
    /// Plate centre, world ENU `[m]`.
    pub world: [f64; 3],
    /// The projection of its centre `[px]`.
    pub pixel: [f64; 2],
    /// The centroid of the plate's image (perspective and distortion included) `[px]`: what
    /// a detector measures.
    pub centroid: [f64; 2],
    /// Depth along the optical axis `[m]`.
    pub depth: f64,
}

/// First hit of the ray `o + t d` (t in (0, t_max)) with a robot body or pole of the scene.
pub fn blocked(scene: &Scene, o: Vector3<f64>, d: Vector3<f64>, t_max: f64) -> bool {
    let cyl = |c: [f64; 2], r: f64, z0: f64, z1: f64| -> bool {
        let (ox, oy) = (o.x - c[0], o.y - c[1]);
        let a = d.x * d.x + d.y * d.y;
        let b = ox * d.x + oy * d.y;
        let cc = ox * ox + oy * oy - r * r;
        if a > 1e-15 {
            let disc = b * b - a * cc;
            if disc >= 0.0 {
                for t in [(-b - disc.sqrt()) / a, (-b + disc.sqrt()) / a] {
                    let z = o.z + t * d.z;
                    if t > 1e-9 && t < t_max && z >= z0 && z <= z1 {
                        return true;
                    }
                }
            }
        }
        if d.z.abs() > 1e-15 {
            for zc in [z0, z1] {
                let t = (zc - o.z) / d.z;
                let (x, y) = (ox + t * d.x, oy + t * d.y);
                if t > 1e-9 && t < t_max && x * x + y * y <= r * r {
                    return true;
                }
            }
        }
        false
    };
    scene.robots.iter().any(|r| {
        cyl(r.position, r.radius, 0.0, r.height)
            || (r.pole_height > 0.0 && cyl(r.position, r.pole_radius, r.height, r.pole_height))
    })
}

fn view(
    k: &Intrinsics,
    pose: &CameraPose,
    scene: &Scene,
    p: Point3<f64>,
    margin: f64,
) -> Option<([f64; 2], f64)> {
    let c = pose.to_camera(p);
    let px = k.project(c)?;
    let inside = px[0] >= margin
        && px[1] >= margin
        && px[0] <= k.width as f64 - 1.0 - margin
        && px[1] <= k.height as f64 - 1.0 - margin;
    // Only the model's invertible region: the pixel's ray must come back to the point.
    let back = k.pixel_ray(px[0], px[1])?;
    let ok = (back.x - c.x / c.z).abs() < 1e-6 && (back.y - c.y / c.z).abs() < 1e-6;
    if !(inside && ok) {
        return None;
    }
    let to = p.coords - pose.position;
    let dist = to.norm();
    // Stop just short of the point so that its own surface does not count.
    if blocked(scene, pose.position, to / dist, dist - 1e-6) {
        return None;
    }
    Some((px, c.z))
}

/// Grid intersections visible in a frame (in front, inside the image by `margin` px, not under
/// the pad, not hidden behind a robot or a pole).
pub fn grid_nodes_in_view(
    arena: &ArenaLook,
    cam: &CameraModel,
    k: &Intrinsics,
    pose: &CameraPose,
    scene: &Scene,
    margin: f64,
) -> Vec<GridNodeView> {
    let n = arena.cells();
    let c = arena.size / 2.0;
    let mut out = Vec::new();
    let _ = cam;
    for iy in 0..=n {
        for ix in 0..=n {
            let (x, y) = (
                ix as f64 * arena.grid_spacing,
                iy as f64 * arena.grid_spacing,
            );
            let pad = arena.pad_half_size + arena.node_radius;
            if (x - c).abs() <= pad && (y - c).abs() <= pad {
                continue;
            }
            if scene.robots.iter().any(|r| {
                (r.position[0] - x).hypot(r.position[1] - y) <= r.radius + arena.node_radius
            }) {
                continue;
            }
            let p = Point3::new(x, y, 0.0);
            if let Some((pixel, depth)) = view(k, pose, scene, p, margin) {
                out.push(GridNodeView {
                    ix,
                    iy,
                    world: [x, y, 0.0],
                    pixel,
                    depth,
                });
            }
        }
    }
    out
}

/// Target plates whose centre is visible in a frame, with the pixel of the centre and the
/// centroid of the plate's image (camera above the plate, inside the image
/// by `margin` px, not hidden).
pub fn plates_in_view(
    k: &Intrinsics,
    pose: &CameraPose,
    scene: &Scene,
    margin: f64,
) -> Vec<PlateView> {
    scene
        .robots
        .iter()
        .filter(|r| r.plate_radius > 0.0 && pose.position.z > r.height)
        .filter_map(|r| {
            // A hair above the plate, so the robot's own top does not hide it.
            let p = Point3::new(r.position[0], r.position[1], r.height + 1e-5);
            let (pixel, depth) = view(k, pose, scene, p, margin)?;
            let world = [p.x, p.y, r.height];
            let centroid = disc_image_centroid(k, pose, world, r.plate_radius).unwrap_or(pixel);
            Some(PlateView {
                robot: r.id,
                color: r.color,
                world,
                pixel,
                centroid,
                depth,
            })
        })
        .collect()
}

/// The centroid of the image of a horizontal disc (centre `c`, radius `r`, world ENU `[m]`)
/// `[px]`: the area-weighted mean of its projection (dense sampling of the disc, each sample
/// weighted by the local image-area Jacobian). Differs from the projected centre by the
/// perspective and distortion bias; rendered region centroids are compared with this.
pub fn disc_image_centroid(
    k: &Intrinsics,
    pose: &CameraPose,
    c: [f64; 3],
    r: f64,
) -> Option<[f64; 2]> {
    let (mut su, mut sv, mut sw) = (0.0, 0.0, 0.0);
    disc_samples(k, pose, c, r, 64, |p, w| {
        su += w * p[0];
        sv += w * p[1];
        sw += w;
    })?;
    (sw > 0.0).then(|| [su / sw, sv / sw])
}

/// Samples a horizontal disc (centre `c`, radius `r`, world ENU `[m]`) on an `n` × `n` grid:
/// hands `f` each sample's pixel and the local image-area Jacobian `|det|` `[px²/m²]`; `None`
/// when a sample does not project.
fn disc_samples(
    k: &Intrinsics,
    pose: &CameraPose,
    c: [f64; 3],
    r: f64,
    n: usize,
    mut f: impl FnMut([f64; 2], f64),
) -> Option<()> {
    let h = 2.0 * r / n as f64;
    for j in 0..n {
        for i in 0..n {
            let x = -r + (i as f64 + 0.5) * h;
            let y = -r + (j as f64 + 0.5) * h;
            if x * x + y * y > r * r {
                continue;
            }
            let proj = |dx: f64, dy: f64| {
                k.project(pose.to_camera(Point3::new(c[0] + x + dx, c[1] + y + dy, c[2])))
            };
            let (p, px, py) = (proj(0.0, 0.0)?, proj(1e-5, 0.0)?, proj(0.0, 1e-5)?);
            let (a, b) = ((px[0] - p[0]) / 1e-5, (px[1] - p[1]) / 1e-5);
            let (cc, d) = ((py[0] - p[0]) / 1e-5, (py[1] - p[1]) / 1e-5);
            f(p, (a * d - b * cc).abs());
        }
    }
    Some(())
}

/// How much of a target's plate a frame shows, from the frame's id buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlateVisibility {
    /// Robot id.
    pub robot: u32,
    /// `msgs::color`.
    pub color: u32,
    /// Plate centre, world ENU `[m]`.
    pub world: [f64; 3],
    /// Pixels of the plate in the id buffer `[px]`.
    pub pixels: u32,
    /// `pixels` over the image area of the whole disc at its place (perspective and
    /// distortion included, as if the image had no border and nothing hid it) `[-]`.
    pub visible: f64,
    /// Distance from the camera's centre to the plate's centre `[m]`.
    pub range: f64,
}

/// The image area of a horizontal disc (centre `c`, radius `r`, world ENU `[m]`) `[px²]`,
/// integrated over the disc with the local Jacobian (no image border, no occlusion); `None`
/// when part of it is behind the camera.
pub fn disc_image_area(k: &Intrinsics, pose: &CameraPose, c: [f64; 3], r: f64) -> Option<f64> {
    let n = 48;
    let cell = (2.0 * r / n as f64).powi(2);
    let mut area = 0.0;
    disc_samples(k, pose, c, r, n, |_, w| area += w * cell)?;
    Some(area)
}

/// Every target plate with at least one pixel in a frame's id buffer (`ids`, row-major, the
/// camera's size), with its visible fraction: the truth a plate detector is scored against.
pub fn plate_visibility(
    ids: &[u32],
    k: &Intrinsics,
    pose: &CameraPose,
    scene: &Scene,
) -> Vec<PlateVisibility> {
    let mut counts: Vec<(u32, u32)> = Vec::new();
    for &v in ids {
        let (class, index) = crate::id::split(v);
        if class != crate::id::PLATE {
            continue;
        }
        match counts.iter_mut().find(|(r, _)| *r == index) {
            Some(c) => c.1 += 1,
            None => counts.push((index, 1)),
        }
    }
    let mut out = Vec::new();
    for (robot, pixels) in counts {
        let Some(r) = scene.robots.iter().find(|r| r.id == robot) else {
            continue;
        };
        let world = [r.position[0], r.position[1], r.height];
        let Some(area) = disc_image_area(k, pose, world, r.plate_radius) else {
            continue;
        };
        let range = (Vector3::from(world) - pose.position).norm();
        out.push(PlateVisibility {
            robot,
            color: r.color,
            world,
            pixels,
            visible: pixels as f64 / area.max(1e-9),
            range,
        });
    }
    out.sort_by_key(|p| p.robot);
    out
}

/// An obstacle's pole as a frame shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoleVisibility {
    /// Robot id.
    pub robot: u32,
    /// The pole's axis at floor level, world ENU `[m]`.
    pub world: [f64; 3],
    /// Pole height `[m]`.
    pub height: f64,
    /// Pixels of the pole in the id buffer `[px]`.
    pub pixels: u32,
    /// Horizontal distance from the camera's centre to the pole's axis `[m]`.
    pub range: f64,
}

/// Every obstacle pole with at least one pixel in a frame's id buffer.
pub fn pole_visibility(ids: &[u32], pose: &CameraPose, scene: &Scene) -> Vec<PoleVisibility> {
    let mut counts: Vec<(u32, u32)> = Vec::new();
    for &v in ids {
        let (class, index) = crate::id::split(v);
        if class != crate::id::POLE {
            continue;
        }
        match counts.iter_mut().find(|(r, _)| *r == index) {
            Some(c) => c.1 += 1,
            None => counts.push((index, 1)),
        }
    }
    let mut out: Vec<PoleVisibility> = counts
        .into_iter()
        .filter_map(|(robot, pixels)| {
            let r = scene.robots.iter().find(|r| r.id == robot)?;
            Some(PoleVisibility {
                robot,
                world: [r.position[0], r.position[1], 0.0],
                height: r.pole_height,
                pixels,
                range: (r.position[0] - pose.position.x).hypot(r.position[1] - pose.position.y),
            })
        })
        .collect();
    out.sort_by_key(|p| p.robot);
    out
}
