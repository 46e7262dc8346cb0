//! The stereo obstacle pipeline: rectification (closed form), disparity of a synthetic pair,
//! frame checks, and poles in pairs rendered by the project's renderer (obstacles found where
//! they stand; targets and the floor grid give none).

use camera::{CameraModel, CameraPose, Rig};
use nalgebra::Vector3;
use render::{RobotShape, Scene, id, scenes};
use std::sync::{Mutex, OnceLock};
use vision::Frame;
use vision::cluster::{ClusterConfig, Pole, poles};
use vision::stereo::{Eye, StereoConfig, StereoMatcher, Subpixel, Volume};

fn rig_pair() -> (CameraModel, CameraModel) {
    let rig = Rig::load(&scenes::assets_dir()).expect("assets rig");
    (
        rig.get("stereo_left").unwrap().model.clone(),
        rig.get("stereo_right").unwrap().model.clone(),
    )
}

// ---------------------------------------------------------------------------------------------
// Rectification.

#[test]
fn a_world_point_lands_on_one_row_of_both_rectified_images() {
    let (l, r) = rig_pair();
    let m = StereoMatcher::new(&l, &r, StereoConfig::default()).unwrap();
    let (fx, _, _, _) = m.rectified_intrinsics();
    assert!((m.baseline() - 0.10).abs() < 1e-9);
    let mut n = 0;
    for i in 0..15 {
        for j in 0..9 {
            // Body FLU points ahead, across most of the field of view.
            let depth = 1.0 + 0.7 * ((i * 3 + j) % 8) as f64;
            let p = Vector3::new(
                0.2 + depth,
                depth * (-0.8 + 0.114 * i as f64),
                depth * (-0.45 + 0.1 * j as f64),
            );
            let eye = |c: &CameraModel| c.mount.rotation.inverse() * (p - c.mount.position);
            let (pl, pr) = (eye(&l), eye(&r));
            let (Some(ul), Some(ur)) = (l.intrinsics.project(pl), r.intrinsics.project(pr)) else {
                continue;
            };
            if !(l.intrinsics.contains(ul) && r.intrinsics.contains(ur)) {
                continue;
            }
            let ql = m.rectify_pixel(Eye::Left, ul).unwrap();
            let qr = m.rectify_pixel(Eye::Right, ur).unwrap();
            assert!((ql[1] - qr[1]).abs() < 1e-6, "rows {ql:?} {qr:?}");
            let z = (m.rectified_to_left().transpose() * pl).z;
            let d = ql[0] - qr[0];
            assert!((d - fx * 0.10 / z).abs() < 1e-6, "disparity {d} at {z} m");
            n += 1;
        }
    }
    assert!(n > 60, "{n} points in view");
}

#[test]
fn the_remap_table_samples_where_the_rectification_says() {
    // A smooth raw image f(u, v): the rectified image at the rectified position of a raw pixel
    // holds f of that raw pixel (bilinear, ±0.5 px of rounding at a gentle gradient).
    let (l, r) = rig_pair();
    let mut m = StereoMatcher::new(&l, &r, StereoConfig::default()).unwrap();
    let (w, h) = m.size();
    let f = |u: f64, v: f64| 128.0 + 100.0 * (u / 40.0).sin() * (v / 35.0).cos();
    let raw: Vec<u8> = (0..w * h)
        .map(|i| f((i % w) as f64, (i / w) as f64).round() as u8)
        .collect();
    let frame = Frame::packed(w, h, 1, &raw).unwrap();
    m.points(&frame, &frame).unwrap();
    for eye in [Eye::Left, Eye::Right] {
        let img = match eye {
            Eye::Left => m.rectified().0,
            Eye::Right => m.rectified().1,
        };
        let mut worst: f64 = 0.0;
        for v in (20..h - 20).step_by(23) {
            for u in (40..w - 40).step_by(31) {
                let q = m.rectify_pixel(eye, [u as f64, v as f64]).unwrap();
                let (x, y) = (q[0].round(), q[1].round());
                if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 {
                    continue;
                }
                let got = img[y as usize * w + x as usize] as f64;
                // The rectified pixel (x, y) comes from a raw point up to ~0.6 px from (u, v).
                worst = worst.max((got - f(u as f64, v as f64)).abs());
            }
        }
        assert!(worst < 4.5, "{eye:?}: {worst} DN");
    }
}

// ---------------------------------------------------------------------------------------------
// Disparity of a synthetic pair.

fn hash(x: i64, y: i64) -> f64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h ^= h >> 29;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 32;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise of 3 px cells plus a broad one, at a continuous position `[px]`; mild
/// enough that the prefilter seldom clamps (a clamped gradient keeps no subpixel shift).
fn texture(x: f64, y: f64) -> f64 {
    let noise = |x: f64, y: f64, s: f64, salt: i64| {
        let (qx, qy) = (x / s, y / s);
        let (ix, iy) = (qx.floor(), qy.floor());
        let (fx, fy) = (qx - ix, qy - iy);
        let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
        let (i, j) = (ix as i64 + salt, iy as i64);
        let a = hash(i, j) + (hash(i + 1, j) - hash(i, j)) * sx;
        let b = hash(i, j + 1) + (hash(i + 1, j + 1) - hash(i, j + 1)) * sx;
        a + (b - a) * sy
    };
    60.0 + 60.0 * (0.75 * noise(x, y, 3.0, 0) + 0.25 * noise(x, y, 23.0, 1000))
}

#[test]
fn disparity_of_a_shifted_texture_is_exact_to_a_quarter_pixel() {
    let (mut l, mut r) = rig_pair();
    l.intrinsics.distortion = [0.0; 5];
    r.intrinsics.distortion = [0.0; 5];
    for (subpixel, truth) in [9.0, 17.3, 31.75, 52.5, 40.25]
        .into_iter()
        .map(|d| (Subpixel::Equiangular, d))
        .chain([(Subpixel::Parabola, 17.3), (Subpixel::Parabola, 31.0)])
    {
        let mut m = StereoMatcher::new(
            &l,
            &r,
            StereoConfig {
                subpixel,
                ..Default::default()
            },
        )
        .unwrap();
        let (w, h) = m.size();
        // The right eye sees the left's x at x − d: right(x) = left(x + d).
        let left: Vec<u8> = (0..w * h)
            .map(|i| texture((i % w) as f64, (i / w) as f64).round() as u8)
            .collect();
        let right: Vec<u8> = (0..w * h)
            .map(|i| texture((i % w) as f64 + truth, (i / w) as f64).round() as u8)
            .collect();
        let (lf, rf) = (
            Frame::packed(w, h, 1, &left).unwrap(),
            Frame::packed(w, h, 1, &right).unwrap(),
        );
        let pts = m.points(&lf, &rf).unwrap().len();
        let mut errs: Vec<f64> = Vec::new();
        let mut interior = 0;
        for y in 10..h - 10 {
            for x in (70 + truth as usize)..w - 10 {
                interior += 1;
                let d = m.disparity()[y * w + x];
                if d.is_finite() {
                    errs.push((d as f64 - truth).abs());
                }
            }
        }
        errs.sort_by(f64::total_cmp);
        let cover = errs.len() as f64 / interior as f64;
        let median = errs[errs.len() / 2];
        let p95 = errs[errs.len() * 95 / 100];
        assert!(cover > 0.8, "d = {truth}: {cover} of the interior matched");
        assert!(
            median < 0.12 && p95 < 0.25,
            "{subpixel:?} d = {truth}: median {median}, p95 {p95} px"
        );
        // Every point at the depth of the disparity: z = fx b / d.
        assert!(pts > 100_000);
        let z = m.rectified_intrinsics().0 * 0.10 / truth;
        let pts = m.points(&lf, &rf).unwrap();
        let bad = pts
            .iter()
            .filter(|p| (p[2] as f64 - z).abs() > z * 0.25 / truth + 1e-4)
            .count();
        assert!(
            (bad as f64) < 0.05 * pts.len() as f64,
            "d = {truth}: {bad} of {} points off",
            pts.len()
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Frames and configurations.

#[test]
fn wrong_frames_and_configs_are_errors() {
    use vision::VisionError;
    let (l, r) = rig_pair();
    let mut m = StereoMatcher::new(&l, &r, StereoConfig::default()).unwrap();
    let (w, h) = m.size();
    let good = vec![100u8; w * h];
    let small = vec![100u8; 640 * 480];
    let rgb = vec![100u8; w * h * 3];
    let ok = Frame::packed(w, h, 1, &good).unwrap();
    let wrong_size = Frame::packed(640, 480, 1, &small).unwrap();
    let wrong_format = Frame::packed(w, h, 3, &rgb).unwrap();
    let truncated = Frame {
        width: w,
        height: h,
        stride: w,
        bpp: 1,
        pixels: &good[..w * h - 1],
    };
    let thin = Frame {
        width: w,
        height: h,
        stride: w - 1,
        bpp: 1,
        pixels: &good,
    };
    assert!(matches!(
        m.points(&wrong_size, &ok),
        Err(VisionError::Size {
            found: (640, 480),
            ..
        })
    ));
    assert!(matches!(
        m.points(&ok, &wrong_size),
        Err(VisionError::Size { .. })
    ));
    assert!(matches!(
        m.points(&ok, &wrong_format),
        Err(VisionError::Format { .. })
    ));
    assert!(matches!(
        m.points(&truncated, &ok),
        Err(VisionError::Truncated { .. })
    ));
    assert!(matches!(
        m.points(&ok, &thin),
        Err(VisionError::Stride { .. })
    ));
    // A flat pair: no texture, no points.
    assert!(m.points(&ok, &ok).unwrap().is_empty());
    // Strided frames read like packed ones.
    let mut padded = vec![0u8; (w + 16) * h];
    for y in 0..h {
        padded[y * (w + 16)..][..w].copy_from_slice(&good[y * w..][..w]);
    }
    let strided = Frame {
        width: w,
        height: h,
        stride: w + 16,
        bpp: 1,
        pixels: &padded,
    };
    assert!(m.points(&strided, &ok).is_ok());

    for (cfg, field) in [
        (
            StereoConfig {
                max_disparity: 60,
                ..Default::default()
            },
            "max_disparity",
        ),
        (
            StereoConfig {
                block: 8,
                ..Default::default()
            },
            "block",
        ),
        (
            StereoConfig {
                uniqueness: 1.5,
                ..Default::default()
            },
            "uniqueness",
        ),
        (
            StereoConfig {
                min_texture: f32::NAN,
                ..Default::default()
            },
            "min_texture",
        ),
        (
            StereoConfig {
                point_step: 0,
                ..Default::default()
            },
            "point_step",
        ),
        (
            StereoConfig {
                max_range: -1.0,
                ..Default::default()
            },
            "max_range",
        ),
    ] {
        let e = StereoMatcher::new(&l, &r, cfg).unwrap_err();
        assert!(
            matches!(&e, VisionError::Config(s) if s.contains(field)),
            "{e}"
        );
    }
    let mut small_cam = r.clone();
    small_cam.intrinsics.width = 640;
    assert!(StereoMatcher::new(&l, &small_cam, StereoConfig::default()).is_err());
    // No baseline.
    assert!(StereoMatcher::new(&l, &l, StereoConfig::default()).is_err());
}

// ---------------------------------------------------------------------------------------------
// Rendered pairs.

const LEFT: usize = 5;
const RIGHT: usize = 6;

fn renderer() -> &'static Mutex<(render::Renderer, Vec<render::RenderCamera>)> {
    static R: OnceLock<Mutex<(render::Renderer, Vec<render::RenderCamera>)>> = OnceLock::new();
    R.get_or_init(|| {
        Mutex::new(scenes::asset_renderer(11).expect("a wgpu adapter (mesa-vulkan-drivers)"))
    })
}

/// The stereo pair of `scene` for a body at `position` (world ENU `[m]`) with `yaw` `[rad]`:
/// left pixels, right pixels, the left camera's pose, the left ids.
fn render_pair(
    scene: &Scene,
    position: [f64; 3],
    yaw: f64,
    frame: u64,
) -> (Vec<u8>, Vec<u8>, CameraPose, Vec<u32>) {
    let mut g = renderer().lock().unwrap_or_else(|e| e.into_inner());
    let (r, cams) = &mut *g;
    let pl = scenes::pose_of(&cams[LEFT], position, 0.0, 0.0, yaw);
    let pr = scenes::pose_of(&cams[RIGHT], position, 0.0, 0.0, yaw);
    let reqs = [
        render::Request {
            camera: LEFT,
            start: pl,
            end: pl,
            frame,
        },
        render::Request {
            camera: RIGHT,
            start: pr,
            end: pr,
            frame,
        },
    ];
    let (mut left, mut right, mut ids) = (Vec::new(), Vec::new(), Vec::new());
    r.render(scene, &reqs, true, |f| {
        if f.camera == LEFT {
            left = f.pixels.to_vec();
            ids = f.ids.unwrap().to_vec();
        } else {
            right = f.pixels.to_vec();
        }
    })
    .unwrap();
    (left, right, pl, ids)
}

fn robot(id: u32, obstacle: bool, x: f64, y: f64, pole_height: f64) -> RobotShape {
    RobotShape {
        id,
        kind: if obstacle {
            msgs::robot_kind::OBSTACLE
        } else {
            msgs::robot_kind::TARGET
        },
        color: if obstacle {
            msgs::color::UNKNOWN
        } else {
            msgs::color::RED
        },
        position: [x, y],
        radius: arena_sim::world::ROBOT_RADIUS as f64,
        height: arena_sim::world::ROBOT_TOP as f64,
        plate_radius: if obstacle { 0.0 } else { render::PLATE_RADIUS },
        pole_radius: arena_sim::world::POLE_RADIUS as f64,
        pole_height: if obstacle { pole_height } else { 0.0 },
    }
}

fn detect(scene: &Scene, position: [f64; 3], yaw: f64, frame: u64) -> (Vec<Pole>, Vec<u32>) {
    let (l, r) = rig_pair();
    let mut m = StereoMatcher::new(&l, &r, StereoConfig::default()).unwrap();
    let (w, h) = m.size();
    let (left, right, pose, ids) = render_pair(scene, position, yaw, frame);
    let (lf, rf) = (
        Frame::packed(w, h, 1, &left).unwrap(),
        Frame::packed(w, h, 1, &right).unwrap(),
    );
    let pts = m.points(&lf, &rf).unwrap();
    (poles(pts, &pose, &ClusterConfig::default()), ids)
}

/// Pixels of pole `index` in the left image (its visibility).
fn pole_pixels(ids: &[u32], index: u32) -> usize {
    ids.iter()
        .filter(|&&i| id::split(i) == (id::POLE, index))
        .count()
}

#[test]
fn obstacle_poles_are_found_where_they_stand() {
    // Body at (4, 10, 1.5) looking east (+x); obstacles 1.5 .. 6 m ahead, targets between.
    let body = [4.0, 10.0, 1.5];
    let truth = [
        (1, 5.6, 10.3, 1.4),
        (2, 7.0, 9.2, 2.0),
        (3, 8.5, 11.6, 1.2),
        (4, 9.9, 9.6, 1.7),
    ];
    let mut robots: Vec<RobotShape> = truth
        .iter()
        .map(|&(i, x, y, hgt)| robot(i, true, x, y, hgt))
        .collect();
    robots.push(robot(20, false, 6.2, 9.6, 0.0));
    robots.push(robot(21, false, 7.5, 10.6, 0.0));
    let scene = Scene { robots };
    for (frame, (yaw, dy)) in [(0.0, 0.0), (-0.1, 0.3)].into_iter().enumerate() {
        let pos = [body[0], body[1] + dy, body[2]];
        let (found, ids) = detect(&scene, pos, yaw, frame as u64);
        for &(i, x, y, hgt) in &truth {
            let seen = pole_pixels(&ids, i);
            // Within 15 cm (the 11 px block puts the 4.7 m pole 0.11 m off; the evaluation's
            // median over 1500 pairs is 0.085 m).
            let near = found.iter().find(|p| {
                ((p.position[0] - x).powi(2) + (p.position[1] - y).powi(2)).sqrt() < 0.15
            });
            let range = ((x - pos[0]).powi(2) + (y - pos[1]).powi(2)).sqrt();
            if seen < 400 {
                continue; // (mostly) out of view
            }
            let p = near.unwrap_or_else(|| {
                panic!("pole {i} at ({x}, {y}), {range:.1} m, missing: {found:?}")
            });
            assert!(
                (p.height - hgt).abs() < 0.2 || p.height < hgt,
                "pole {i}: {p:?}"
            );
            assert!(p.height > hgt - 0.4, "pole {i}: {p:?}");
            assert!(p.radius < 0.2, "{p:?}");
        }
        // Nothing else: every pole found is one of the obstacles.
        for p in &found {
            assert!(
                truth
                    .iter()
                    .any(|&(_, x, y, _)| ((p.position[0] - x).powi(2)
                        + (p.position[1] - y).powi(2))
                    .sqrt()
                        < 0.3),
                "false pole {p:?}"
            );
        }
    }
}

#[test]
fn targets_and_the_floor_grid_give_no_pole() {
    let mut robots = Vec::new();
    for (k, (x, y)) in [
        (5.5, 10.2),
        (6.3, 9.1),
        (7.0, 11.0),
        (8.2, 9.9),
        (9.5, 10.8),
        (5.0, 9.5),
    ]
    .into_iter()
    .enumerate()
    {
        robots.push(robot(k as u32, false, x, y, 0.0));
    }
    let scene = Scene { robots };
    // Level at 1.5 m, low at 0.8 m across the grid lines, and diagonal to them.
    for (frame, (pos, yaw)) in [
        ([4.0, 10.0, 1.5], 0.0),
        ([4.0, 10.0, 0.8], 0.0),
        ([3.3, 8.7, 1.2], 0.6),
    ]
    .into_iter()
    .enumerate()
    {
        let (found, _) = detect(&scene, pos, yaw, frame as u64);
        assert!(found.is_empty(), "at {pos:?}: {found:?}");
    }
}

#[test]
fn obstacles_of_the_simulated_arena() {
    // The simulator's start after 5 s: look at each obstacle in turn from 3.5 m.
    let scene = scenes::arena_scene(3, 5.0);
    let obstacles: Vec<RobotShape> = scene
        .robots
        .iter()
        .copied()
        .filter(|r| r.kind == msgs::robot_kind::OBSTACLE && r.pole_height > 0.0)
        .collect();
    assert!(!obstacles.is_empty());
    for (k, o) in obstacles.iter().take(2).enumerate() {
        let yaw = 0.4 + k as f64;
        let pos = [
            o.position[0] - 3.5 * yaw.cos(),
            o.position[1] - 3.5 * yaw.sin(),
            1.4,
        ];
        let (found, _) = detect(&scene, pos, yaw, 10 + k as u64);
        let e = found
            .iter()
            .map(|p| {
                ((p.position[0] - o.position[0]).powi(2) + (p.position[1] - o.position[1]).powi(2))
                    .sqrt()
            })
            .fold(f64::MAX, f64::min);
        assert!(
            e < 0.10,
            "obstacle {} at {:?}: nearest pole {e} m off, {found:?}",
            o.id,
            o.position
        );
    }
}

#[test]
fn near_poles_are_found_even_over_their_top() {
    // One obstacle; the body 0.7 m short of it (the left camera 0.5 m: ~70 px of disparity)
    // and 1.3 m short, 0.45 m above its top (the edges barely stand out from the floor, the
    // top disc carries the match).
    let (x, y) = (7.0, 10.0);
    let scene = Scene {
        robots: vec![robot(1, true, x, y, 1.05), robot(20, false, 9.0, 11.0, 0.0)],
    };
    for (frame, (back, height, yaw)) in [(0.7, 1.2, -0.2), (1.3, 1.5, 0.15)].into_iter().enumerate()
    {
        let pos = [x - back, y, height];
        let (found, ids) = detect(&scene, pos, yaw, 30 + frame as u64);
        assert!(pole_pixels(&ids, 1) > 2000, "pole in view");
        let e = found
            .iter()
            .map(|p| (p.position[0] - x).hypot(p.position[1] - y))
            .fold(f64::MAX, f64::min);
        assert!(e < 0.10, "{back} m back: nearest pole {e} m off, {found:?}");
        assert_eq!(found.len(), 1, "{found:?}");
    }
}

/// Whether the ray through rectified pixel `(u, v)` reaches the volume, by marching along it
/// in 1 cm steps (the reference for `rows_seeing`'s closed form).
fn marches_into(m: &StereoMatcher, pose: &CameraPose, v: &Volume, u: f64, y: f64) -> bool {
    let (fx, fy, cx, cy) = m.rectified_intrinsics();
    let d = pose.rotation * m.rectified_to_left() * Vector3::new((u - cx) / fx, (y - cy) / fy, 1.0);
    let d = d.normalize();
    (1..2000).any(|k| {
        let p = pose.position + d * (k as f64 * 0.01);
        let dh = (p.x - pose.position.x).hypot(p.y - pose.position.y);
        p.z >= v.z_min && p.z <= v.z_max && dh <= v.range
    })
}

#[test]
fn rows_over_the_poles_are_left_out_and_the_rest_match_as_the_full_frame() {
    let (l, r) = rig_pair();
    let cfg = StereoConfig::default();
    let mut m = StereoMatcher::new(&l, &r, cfg).unwrap();
    let (w, h) = m.size();
    let cl = ClusterConfig::default();
    let vol = cl.volume();
    let scene = scenes::arena_scene(3, 5.0);
    // Cruising over the poles (2.9 m, the default cruise height): the rows over the horizon
    // go. Low (1.2 m): a near pole can reach any row, all stay.
    for (frame, (z, yaw)) in [(2.9, 0.3), (1.2, 2.0)].into_iter().enumerate() {
        let (left, right, pose, _) = render_pair(&scene, [9.0, 8.0, z], yaw, 60 + frame as u64);
        let rows = m.rows_seeing(&pose, vol, 0);
        // The reference: every row with a ray (17 columns) marching into the volume.
        let first = (0..h).find(|&y| {
            (0..17)
                .any(|i| marches_into(&m, &pose, &vol, (w - 1) as f64 * i as f64 / 16.0, y as f64))
        });
        let first = first.expect("some row sees the volume");
        assert!(
            rows.start.abs_diff(first) <= 1 && rows.end == h,
            "at {z} m: rows {rows:?}, marching says {first}..{h}"
        );
        if z > 2.0 {
            assert!(
                rows.start > h / 3,
                "at {z} m only {} rows left out",
                rows.start
            );
        } else {
            assert_eq!(rows, 0..h);
        }
        let (lf, rf) = (
            Frame::packed(w, h, 1, &left).unwrap(),
            Frame::packed(w, h, 1, &right).unwrap(),
        );
        m.points(&lf, &rf).unwrap();
        let full = m.disparity().to_vec();
        let crop = m.rows_seeing(&pose, vol, cfg.crop_margin);
        m.points_in_rows(&lf, &rf, crop.clone()).unwrap();
        let r = cfg.block / 2;
        assert_eq!(m.rows(), crop.start.max(r)..crop.end.min(h - r));
        let part = m.disparity();
        // Outside the rows: nothing; inside: the full frame's values, but for speckle regions
        // cut by the range's ends (a few near the first row).
        let (mut same, mut lost) = (0usize, 0usize);
        for y in 0..h {
            for x in 0..w {
                let (a, b) = (full[y * w + x], part[y * w + x]);
                if !m.rows().contains(&y) {
                    assert!(b.is_nan());
                } else if a.to_bits() == b.to_bits() {
                    same += a.is_finite() as usize;
                } else {
                    assert!(
                        b.is_nan() && y < m.rows().start + 40,
                        "({x}, {y}): {a} vs {b}"
                    );
                    lost += 1;
                }
            }
        }
        assert!(same > 10_000, "{same} disparities");
        assert!(lost * 100 <= same, "{lost} lost of {same}");
    }
}
