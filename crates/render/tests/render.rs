//! The renderer against the geometry: projection of grid nodes and plates for several poses and
//! every camera, stereo disparity against the baseline and the depth buffer, plate colours in
//! their documented HSV ranges, a golden image, determinism, and the errors. Runs on whatever
//! adapter wgpu finds (lavapipe in CI).

use camera::CameraPose;
use render::truth::{disc_image_centroid, grid_nodes_in_view, plates_in_view};
use render::{
    Effects, Lighting, PLATE_HSV_GREEN, PLATE_HSV_RED, RenderCamera, Renderer, Request, RobotShape,
    Scene, id, scenes,
};
use std::f64::consts::FRAC_PI_2;
use std::sync::{Mutex, OnceLock};

fn rig() -> Vec<RenderCamera> {
    scenes::asset_rig().expect("assets rig")
}

/// One renderer per effect set, shared by the tests of this file.
fn with_renderer<T>(effects: Effects, lighting: Lighting, f: impl FnOnce(&mut Renderer) -> T) -> T {
    type Key = (String, String);
    static POOL: OnceLock<Mutex<Vec<(Key, Renderer)>>> = OnceLock::new();
    let key = (format!("{effects:?}"), format!("{lighting:?}"));
    let pool = POOL.get_or_init(|| Mutex::new(Vec::new()));
    let mut g = pool.lock().unwrap_or_else(|e| e.into_inner());
    if !g.iter().any(|(k, _)| *k == key) {
        let r = Renderer::new(rig(), scenes::mission7_look(), effects, lighting, 7)
            .expect("a wgpu adapter (install mesa-vulkan-drivers)");
        g.push((key.clone(), r));
    }
    let r = &mut g.iter_mut().find(|(k, _)| *k == key).unwrap().1;
    f(r)
}

struct Frame {
    pixels: Vec<u8>,
    depth: Vec<f32>,
    ids: Vec<u32>,
}

fn render_all(r: &mut Renderer, scene: &Scene, poses: &[CameraPose], frame: u64) -> Vec<Frame> {
    let reqs: Vec<Request> = poses
        .iter()
        .enumerate()
        .map(|(i, p)| Request {
            camera: i,
            start: *p,
            end: *p,
            frame,
        })
        .collect();
    let mut out: Vec<Option<Frame>> = (0..poses.len()).map(|_| None).collect();
    r.render(scene, &reqs, true, |f| {
        out[f.camera] = Some(Frame {
            pixels: f.pixels.to_vec(),
            depth: f.depth.unwrap().to_vec(),
            ids: f.ids.unwrap().to_vec(),
        });
    })
    .unwrap();
    out.into_iter().map(Option::unwrap).collect()
}

/// Centroid, pixel count and whether the region touches the image border, of pixels with `id`.
fn region(ids: &[u32], w: usize, want: u32) -> Option<([f64; 2], usize, bool)> {
    let h = ids.len() / w;
    let (mut su, mut sv, mut n, mut border) = (0.0, 0.0, 0usize, false);
    for (i, &v) in ids.iter().enumerate() {
        if v == want {
            let (u, vv) = (i % w, i / w);
            su += u as f64;
            sv += vv as f64;
            n += 1;
            border |= u == 0 || vv == 0 || u == w - 1 || vv == h - 1;
        }
    }
    (n > 0).then(|| ([su / n as f64, sv / n as f64], n, border))
}

fn disc_area(k: &camera::Intrinsics, pose: &CameraPose, c: [f64; 3], r: f64) -> f64 {
    // Area of the disc's image from a fine polygon (shoelace) [px²].
    let n = 256;
    let pts: Vec<[f64; 2]> = (0..n)
        .filter_map(|i| {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            let p = nalgebra::Point3::new(c[0] + r * a.cos(), c[1] + r * a.sin(), c[2]);
            k.project(pose.to_camera(p))
        })
        .collect();
    let mut s = 0.0;
    for i in 0..pts.len() {
        let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
        s += a[0] * b[1] - b[0] * a[1];
    }
    0.5 * s.abs()
}

fn test_scene() -> Scene {
    // Hand-placed (independent of the physics): two red plates (both hue variants), two green,
    // one obstacle with a pole.
    let t = |id, color, x, y| RobotShape {
        id,
        kind: msgs::robot_kind::TARGET,
        color,
        position: [x, y],
        radius: 0.17,
        height: 0.10,
        plate_radius: render::PLATE_RADIUS,
        pole_radius: 0.05,
        pole_height: 0.0,
    };
    let mut robots = vec![
        t(0, msgs::color::RED, 10.45, 9.3),
        t(1, msgs::color::GREEN, 11.3, 10.4),
        t(2, msgs::color::RED, 9.4, 10.55),
        t(3, msgs::color::GREEN, 10.6, 11.6),
        t(4, msgs::color::RED, 8.7, 9.6),
    ];
    robots.push(RobotShape {
        id: 10,
        kind: msgs::robot_kind::OBSTACLE,
        color: msgs::color::UNKNOWN,
        position: [12.5, 12.2],
        radius: 0.17,
        height: 0.10,
        plate_radius: 0.0,
        pole_radius: 0.05,
        pole_height: 1.6,
    });
    Scene { robots }
}

/// Body poses: position, roll, pitch, yaw.
const POSES: [([f64; 3], f64, f64, f64); 4] = [
    ([10.5, 8.2, 2.5], 0.0, 0.0, FRAC_PI_2),
    ([9.3, 10.7, 1.6], 0.08, -0.05, 0.4),
    ([11.7, 11.1, 3.2], -0.1, 0.12, 3.6),
    ([10.2, 9.8, 1.1], 0.0, 0.15, -2.2),
];

#[test]
fn grid_nodes_and_plates_project_where_the_camera_model_says() {
    let cams = rig();
    let look = scenes::mission7_look();
    let scene = test_scene();
    let mut checked = vec![0usize; cams.len()];
    let mut plates = 0usize;
    let mut worst: f64 = 0.0;
    with_renderer(Effects::default(), Lighting::default(), |r| {
        for (pos, roll, pitch, yaw) in POSES {
            let poses: Vec<CameraPose> = cams
                .iter()
                .map(|c| scenes::pose_of(c, pos, roll, pitch, yaw))
                .collect();
            let frames = render_all(r, &scene, &poses, 0);
            for (ci, cam) in cams.iter().enumerate() {
                let k = r.intrinsics(ci).unwrap();
                let w = k.width as usize;
                let f = &frames[ci];
                let nodes = grid_nodes_in_view(&look, &cam.model, &k, &poses[ci], &scene, 6.0);
                for n in &nodes {
                    let want = (id::NODE << 24) | (n.ix + n.iy * (look.cells() + 1));
                    let Some((c, count, border)) = region(&f.ids, w, want) else {
                        continue;
                    };
                    let area = disc_area(&k, &poses[ci], n.world, look.node_radius);
                    // Whole, unoccluded and large enough to have a centroid worth comparing.
                    if border || count < 60 || (count as f64) < 0.8 * area {
                        continue;
                    }
                    let exp =
                        disc_image_centroid(&k, &poses[ci], n.world, look.node_radius).unwrap();
                    let e = (c[0] - exp[0]).hypot(c[1] - exp[1]);
                    worst = worst.max(e);
                    assert!(
                        e < 0.5,
                        "{}: node ({}, {}) rendered at {c:?}, model says {exp:?} (projected \
                         centre {:?}), error {e:.3} px",
                        cam.model.name,
                        n.ix,
                        n.iy,
                        n.pixel
                    );
                    checked[ci] += 1;
                }
                for p in plates_in_view(&k, &poses[ci], &scene, 6.0) {
                    let want = (id::PLATE << 24) | p.robot;
                    let Some((c, count, border)) = region(&f.ids, w, want) else {
                        continue;
                    };
                    let area = disc_area(&k, &poses[ci], p.world, render::PLATE_RADIUS);
                    if border || count < 30 || (count as f64) < 0.8 * area {
                        continue;
                    }
                    let exp =
                        disc_image_centroid(&k, &poses[ci], p.world, render::PLATE_RADIUS).unwrap();
                    assert_eq!(exp, p.centroid, "the helper's centroid");
                    let e = (c[0] - exp[0]).hypot(c[1] - exp[1]);
                    worst = worst.max(e);
                    assert!(
                        e < 0.5,
                        "{}: plate {} rendered at {c:?}, model says {exp:?}, error {e:.3} px",
                        cam.model.name,
                        p.robot
                    );
                    plates += 1;
                }
            }
        }
    });
    eprintln!("nodes checked per camera {checked:?}, plates {plates}, worst error {worst:.3} px");
    for (ci, n) in checked.iter().enumerate() {
        assert!(
            *n >= 5,
            "camera {} checked only {n} grid nodes",
            cams[ci].model.name
        );
    }
    assert!(plates >= 10, "only {plates} plates checked");
}

#[test]
fn stereo_disparity_matches_the_baseline_and_the_depth_buffer() {
    let cams = rig();
    let look = scenes::mission7_look();
    let scene = test_scene();
    let (li, ri) = (5, 6);
    assert_eq!(cams[li].model.name, "stereo_left");
    let baseline = (cams[li].model.mount.position - cams[ri].model.mount.position).norm();
    assert!((baseline - 0.10).abs() < 1e-9);
    let mut checked = 0;
    let mut worst: f64 = 0.0;
    with_renderer(Effects::default(), Lighting::default(), |r| {
        for (pos, yaw) in [
            ([10.5, 6.0, 1.5], FRAC_PI_2),
            ([7.0, 9.0, 2.0], 0.3),
            ([4.3, 13.6, 1.0], -0.7),
            ([15.2, 5.5, 1.2], 2.5),
        ] {
            let poses: Vec<CameraPose> = cams
                .iter()
                .map(|c| scenes::pose_of(c, pos, 0.0, 0.0, yaw))
                .collect();
            let frames = render_all(r, &scene, &poses, 0);
            let k = r.intrinsics(li).unwrap();
            let w = k.width as usize;
            let left = grid_nodes_in_view(&look, &cams[li].model, &k, &poses[li], &scene, 6.0);
            let right = grid_nodes_in_view(&look, &cams[ri].model, &k, &poses[ri], &scene, 6.0);
            for n in &left {
                if !right.iter().any(|m| m.ix == n.ix && m.iy == n.iy) {
                    continue;
                }
                let want = (id::NODE << 24) | (n.ix + n.iy * (look.cells() + 1));
                let (Some((cl, nl, bl)), Some((cr, nr, br))) = (
                    region(&frames[li].ids, w, want),
                    region(&frames[ri].ids, w, want),
                ) else {
                    continue;
                };
                if bl || br || nl < 150 || nr < 150 {
                    continue;
                }
                // Rectify the centroids with the model, then d = fx b / z.
                let ul = k.pixel_ray(cl[0], cl[1]).unwrap();
                let ur = k.pixel_ray(cr[0], cr[1]).unwrap();
                let d = k.fx * (ul.x - ur.x);
                let (u, v) = (cl[0].round() as usize, cl[1].round() as usize);
                let z = frames[li].depth[v * w + u] as f64;
                assert!(
                    (z - n.depth).abs() < 0.01 * n.depth,
                    "depth buffer {z} m vs geometry {} m at node ({}, {})",
                    n.depth,
                    n.ix,
                    n.iy
                );
                let expected = k.fx * baseline / n.depth;
                worst = worst.max((d - expected).abs());
                assert!(
                    (d - expected).abs() < 0.5,
                    "node ({}, {}): disparity {d:.3} px, fx b / z = {expected:.3} px",
                    n.ix,
                    n.iy
                );
                checked += 1;
            }
        }
    });
    eprintln!("stereo: {checked} nodes, worst disparity error {worst:.3} px");
    assert!(checked >= 10, "only {checked} nodes seen by both eyes");
}

fn hsv(p: &[u8]) -> (f64, f64, f64) {
    let (r, g, b) = (
        p[0] as f64 / 255.0,
        p[1] as f64 / 255.0,
        p[2] as f64 / 255.0,
    );
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let c = max - min;
    let h = if c == 0.0 {
        0.0
    } else if max == r {
        60.0 * ((g - b) / c).rem_euclid(6.0)
    } else if max == g {
        60.0 * ((b - r) / c + 2.0)
    } else {
        60.0 * ((r - g) / c + 4.0)
    };
    (h, if max > 0.0 { c / max } else { 0.0 }, max)
}

#[test]
fn plates_stay_inside_their_hsv_ranges_under_every_lighting() {
    let cams = rig();
    let scene = test_scene();
    let mut red_hues = Vec::new();
    for ambient in [0.5, 0.9, 1.3] {
        for lamps in [0.0, 3.0, 6.0] {
            let lighting = Lighting {
                ambient,
                lamp_intensity: lamps,
                ..Lighting::default()
            };
            with_renderer(Effects::default(), lighting, |r| {
                for (pos, roll, pitch, yaw) in POSES {
                    let poses: Vec<CameraPose> = cams
                        .iter()
                        .map(|c| scenes::pose_of(c, pos, roll, pitch, yaw))
                        .collect();
                    let frames = render_all(r, &scene, &poses, 3);
                    for (ci, cam) in cams.iter().enumerate() {
                        if cam.pixel_format != msgs::pixel_format::RGB8 {
                            continue;
                        }
                        let w = cam.model.intrinsics.width as usize;
                        let f = &frames[ci];
                        for rb in scene.robots.iter().filter(|r| r.plate_radius > 0.0) {
                            let want = (id::PLATE << 24) | rb.id;
                            let range = if rb.color == msgs::color::RED {
                                PLATE_HSV_RED
                            } else {
                                PLATE_HSV_GREEN
                            };
                            let (mut n, mut inside, mut hues) = (0usize, 0usize, Vec::new());
                            for (i, &v) in f.ids.iter().enumerate() {
                                let (u, y) = (i % w, i / w);
                                let interior = v == want
                                    && u > 0
                                    && y > 0
                                    && u + 1 < w
                                    && i + w < f.ids.len()
                                    && [i - 1, i + 1, i - w, i + w]
                                        .iter()
                                        .all(|&j| f.ids[j] == want);
                                if !interior {
                                    continue;
                                }
                                let (h, s, val) = hsv(&f.pixels[3 * i..3 * i + 3]);
                                n += 1;
                                hues.push(h);
                                if range.contains(h, s, val) {
                                    inside += 1;
                                }
                            }
                            if n < 20 {
                                continue;
                            }
                            assert!(
                                inside as f64 >= 0.95 * n as f64,
                                "{}: plate {} ambient {ambient} lamps {lamps}: {inside}/{n} \
                                 pixels inside {range:?}",
                                cam.model.name,
                                rb.id
                            );
                            if rb.color == msgs::color::RED {
                                hues.sort_by(f64::total_cmp);
                                red_hues.push(hues[hues.len() / 2]);
                            }
                        }
                    }
                }
            });
        }
    }
    assert!(
        red_hues.iter().any(|h| *h > 300.0),
        "no red plate near 360°: {red_hues:?}"
    );
    assert!(
        red_hues.iter().any(|h| *h < 60.0),
        "no red plate near 0°: {red_hues:?}"
    );
}

fn golden_effects() -> Effects {
    Effects {
        read_noise: 0.0,
        exposure_variation: 0.0,
        ..Effects::default()
    }
}

/// 4× box-downscaled copy (mono, or RGB as three planes interleaved).
fn downscale(px: &[u8], w: usize, h: usize, bpp: usize) -> Vec<u8> {
    let (w4, h4) = (w / 4, h / 4);
    let mut out = vec![0u8; w4 * h4 * bpp];
    for y in 0..h4 {
        for x in 0..w4 {
            for c in 0..bpp {
                let mut s = 0u32;
                for dy in 0..4 {
                    for dx in 0..4 {
                        s += px[((4 * y + dy) * w + 4 * x + dx) * bpp + c] as u32;
                    }
                }
                out[(y * w4 + x) * bpp + c] = ((s + 8) / 16) as u8;
            }
        }
    }
    out
}

#[test]
fn golden_images_match_within_tolerance() {
    let cams = rig();
    let scene = test_scene();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let bless = std::env::var_os("M7_BLESS").is_some();
    with_renderer(golden_effects(), Lighting::default(), |r| {
        let (pos, roll, pitch, yaw) = POSES[0];
        let poses: Vec<CameraPose> = cams
            .iter()
            .map(|c| scenes::pose_of(c, pos, roll, pitch, yaw))
            .collect();
        let frames = render_all(r, &scene, &poses, 0);
        for ci in [0usize, 1] {
            let cam = &cams[ci];
            let k = &cam.model.intrinsics;
            let bpp = if cam.pixel_format == msgs::pixel_format::RGB8 {
                3
            } else {
                1
            };
            let small = downscale(&frames[ci].pixels, k.width as usize, k.height as usize, bpp);
            let (w4, h4) = (k.width / 4, k.height / 4);
            let header = format!("P{}\n{w4} {h4}\n255\n", if bpp == 3 { 6 } else { 5 });
            let path = dir.join(format!(
                "{}.p{}m",
                cam.model.name,
                if bpp == 3 { 'p' } else { 'g' }
            ));
            if bless {
                std::fs::create_dir_all(&dir).unwrap();
                let mut data = header.into_bytes();
                data.extend_from_slice(&small);
                std::fs::write(&path, data).unwrap();
                continue;
            }
            let data = std::fs::read(&path)
                .unwrap_or_else(|e| panic!("{}: {e} (M7_BLESS=1 writes it)", path.display()));
            assert!(
                data.starts_with(header.as_bytes()),
                "{}: header",
                path.display()
            );
            let gold = &data[header.len()..];
            assert_eq!(gold.len(), small.len());
            let diffs: Vec<u32> = gold
                .iter()
                .zip(&small)
                .map(|(a, b)| (*a as i32 - *b as i32).unsigned_abs())
                .collect();
            let mean = diffs.iter().sum::<u32>() as f64 / diffs.len() as f64;
            let big = diffs.iter().filter(|d| **d > 12).count() as f64 / diffs.len() as f64;
            eprintln!(
                "golden {}: mean |diff| {mean:.3} DN, {:.3} % of pixels off by > 12 DN",
                cam.model.name,
                100.0 * big
            );
            assert!(
                mean < 1.5 && big < 0.005,
                "{}: mean |diff| {mean:.2} DN, {:.2} % of pixels off by > 12 DN",
                cam.model.name,
                100.0 * big
            );
        }
    });
}

#[test]
fn the_same_seed_gives_the_same_frames() {
    let cams = rig();
    let scene = test_scene();
    let (pos, roll, pitch, yaw) = POSES[1];
    let poses: Vec<CameraPose> = cams
        .iter()
        .map(|c| scenes::pose_of(c, pos, roll, pitch, yaw))
        .collect();
    let a = with_renderer(Effects::default(), Lighting::default(), |r| {
        render_all(r, &scene, &poses, 5)
    });
    let b = with_renderer(Effects::default(), Lighting::default(), |r| {
        render_all(r, &scene, &poses, 5)
    });
    let c = with_renderer(Effects::default(), Lighting::default(), |r| {
        render_all(r, &scene, &poses, 6)
    });
    // A fresh renderer with the same seed.
    let mut fresh = Renderer::new(
        rig(),
        scenes::mission7_look(),
        Effects::default(),
        Lighting::default(),
        7,
    )
    .unwrap();
    let d = render_all(&mut fresh, &scene, &poses, 5);
    for i in 0..cams.len() {
        assert!(
            a[i].pixels == b[i].pixels,
            "{}: rerun differs",
            cams[i].model.name
        );
        assert!(
            a[i].pixels == d[i].pixels,
            "{}: fresh renderer differs",
            cams[i].model.name
        );
        assert!(
            a[i].pixels != c[i].pixels,
            "{}: the next frame has the same noise",
            cams[i].model.name
        );
        assert!(
            a[i].ids == c[i].ids,
            "{}: geometry changed with the frame",
            cams[i].model.name
        );
    }
}

#[test]
fn bad_requests_are_errors_not_panics() {
    let mut cams = rig();
    cams.truncate(1);
    cams[0].model.intrinsics.width = 642;
    cams[0].model.intrinsics.cx = 320.5;
    let e = Renderer::new(
        cams,
        scenes::mission7_look(),
        Effects::default(),
        Lighting::default(),
        1,
    )
    .unwrap_err();
    assert!(e.to_string().contains("multiple of 4"), "{e}");
    let scene = test_scene();
    let cams = rig();
    with_renderer(Effects::default(), Lighting::default(), |r| {
        let p = scenes::pose_of(&cams[0], [10.0, 10.0, 2.0], 0.0, 0.0, 0.0);
        let req = Request {
            camera: 0,
            start: p,
            end: p,
            frame: 0,
        };
        let e = r.render(&scene, &[req, req], false, |_| {}).unwrap_err();
        assert!(e.to_string().contains("twice"), "{e}");
        let e = r
            .render(&scene, &[Request { camera: 99, ..req }], false, |_| {})
            .unwrap_err();
        assert!(e.to_string().contains("out of range"), "{e}");
    });
}

#[test]
fn glare_at_low_altitude_hides_distant_lines() {
    // Line contrast far ahead in the forward (stereo left) camera: at 0.6 m the glossy floor at grazing angles
    // mirrors the hall, at 3 m the same floor distance is seen steeper.
    let cams = rig();
    let look = scenes::mission7_look();
    let scene = Scene::default();
    let contrast = |alt: f64| {
        with_renderer(golden_effects(), Lighting::default(), |r| {
            let poses: Vec<CameraPose> = cams
                .iter()
                .map(|c| scenes::pose_of(c, [10.5, 2.0, alt], 0.0, 0.0, FRAC_PI_2))
                .collect();
            let f = render_all(r, &scene, &poses, 0);
            let (w, fr) = (cams[5].model.intrinsics.width as usize, &f[5]);
            // Mean luminance of line and floor pixels whose depth is 6–9 m.
            let (mut sl, mut nl, mut sf, mut nf) = (0.0, 0.0, 0.0, 0.0);
            for (i, &v) in fr.ids.iter().enumerate() {
                let z = fr.depth[i];
                if !(6.0..9.0).contains(&z) {
                    continue;
                }
                let y = fr.pixels[i] as f64;
                match id::split(v).0 {
                    id::LINE => {
                        sl += y;
                        nl += 1.0;
                    }
                    id::FLOOR => {
                        sf += y;
                        nf += 1.0;
                    }
                    _ => {}
                }
                let _ = w;
            }
            assert!(
                nl > 50.0 && nf > 50.0,
                "alt {alt}: {nl} line, {nf} floor pixels"
            );
            (sl / nl - sf / nf) / (sl / nl + sf / nf)
        })
    };
    let _ = look;
    let (low, high) = (contrast(0.6), contrast(3.0));
    eprintln!("Michelson contrast of lines 6–9 m ahead: {low:.3} at 0.6 m, {high:.3} at 3 m");
    assert!(low < 0.7 * high, "low {low:.3} vs high {high:.3}");
}

#[test]
fn motion_blur_smears_along_the_motion_only() {
    // The down camera moving 8 cm along world x during the exposure; the drone faces east
    // (yaw 0), so the motion runs along the image's columns (image top = forward = +x).
    let cams = rig();
    let scene = Scene::default();
    let blur = Effects {
        motion_blur: true,
        samples: 8,
        ..golden_effects()
    };
    let still = Effects {
        samples: 8,
        ..golden_effects()
    };
    let start = scenes::pose_of(&cams[0], [10.5, 9.5, 1.5], 0.0, 0.0, 0.0);
    let mut end = start;
    end.position.x += 0.08;
    let grab = |effects: Effects| {
        with_renderer(effects, Lighting::default(), |r| {
            let mut px = Vec::new();
            r.render(
                &scene,
                &[Request {
                    camera: 0,
                    start,
                    end,
                    frame: 0,
                }],
                false,
                |f| px = f.pixels.to_vec(),
            )
            .unwrap();
            px
        })
    };
    let (a, b) = (grab(still), grab(blur));
    let w = cams[0].model.intrinsics.width as usize;
    // Gradient energy (squared differences: a blur conserves total variation, not energy)
    // along image rows (u) and columns (v).
    let grad = |p: &[u8]| {
        let (mut gu, mut gv) = (0.0, 0.0);
        for i in w..p.len() - 1 {
            gu += (p[i + 1] as f64 - p[i] as f64).powi(2);
            gv += (p[i] as f64 - p[i - w] as f64).powi(2);
        }
        (gu, gv)
    };
    let ((su, sv), (bu, bv)) = (grad(&a), grad(&b));
    eprintln!("gradient u: still {su:.0}, blurred {bu:.0}; v: still {sv:.0}, blurred {bv:.0}");
    // Moving along +x (the image's up–down): the v gradients soften, the u ones barely change.
    assert!(bv < 0.8 * sv, "v gradients {bv} vs {sv}");
    assert!(bu > 0.8 * su, "u gradients {bu} vs {su}");
    assert!(
        bv / sv < 0.7 * (bu / su),
        "blur not along the motion: u {bu}/{su}, v {bv}/{sv}"
    );
}
