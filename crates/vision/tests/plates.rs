//! Plates on rendered frames, scored against the renderer's per-pixel ids and the scene: the
//! issue's targets (precision ≥ 0.99, recall ≥ 0.95 for plates at least half visible within
//! 6 m, position error median ≤ 5 cm and p95 ≤ 15 cm with the truth pose) on the four
//! obliques over poses from 0.8 m to 3.5 m, tilted and yawed, with the default effects, and
//! again with motion blur and extreme exposure.

use camera::CameraPose;
use render::{Effects, Lighting, RenderCamera, Renderer, Request, Scene, scenes};
use vision::Frame;
use vision::eval::{Scored, Scorer, TruthPlate};
use vision::plates::{PlateConfig, PlateDetector, PoseCovariance};

/// Every oblique frame of each pose `(x, y, z, roll, pitch, yaw)` scored.
fn score(
    r: &mut Renderer,
    cams: &[RenderCamera],
    scene: &Scene,
    poses: &[[f64; 6]],
    moving: bool,
) -> Scorer {
    let mut det = PlateDetector::new(PlateConfig::default()).unwrap();
    let mut s = Scorer::default();
    let obliques = [1usize, 2, 3, 4];
    for (fi, p) in poses.iter().enumerate() {
        let reqs: Vec<Request> = obliques
            .iter()
            .map(|&i| {
                let start = scenes::pose_of(&cams[i], [p[0], p[1], p[2]], p[3], p[4], p[5]);
                // Moving: 1.5 m/s forward and 90°/s of yaw over the exposure.
                let end = if moving {
                    let dt = cams[i].exposure;
                    let (c, sn) = (p[5].cos(), p[5].sin());
                    scenes::pose_of(
                        &cams[i],
                        [p[0] + 1.5 * dt * c, p[1] + 1.5 * dt * sn, p[2]],
                        p[3],
                        p[4],
                        p[5] + 1.57 * dt,
                    )
                } else {
                    start
                };
                Request {
                    camera: i,
                    start,
                    end,
                    frame: fi as u64,
                }
            })
            .collect();
        let mut frames: Vec<(usize, Vec<u8>, Vec<u32>)> = Vec::new();
        r.render(scene, &reqs, true, |f| {
            frames.push((f.camera, f.pixels.to_vec(), f.ids.unwrap().to_vec()));
        })
        .unwrap();
        for (ci, px, ids) in frames {
            let k = r.intrinsics(ci).unwrap();
            let mut model = cams[ci].model.clone();
            model.intrinsics = k;
            let req = reqs.iter().find(|q| q.camera == ci).unwrap();
            // The pose at mid-exposure is what a frame's stamp refers to.
            let pose: CameraPose = if moving {
                CameraPose {
                    rotation: req.start.rotation.slerp(&req.end.rotation, 0.5),
                    position: (req.start.position + req.end.position) / 2.0,
                }
            } else {
                req.start
            };
            let frame = Frame::packed(k.width as usize, k.height as usize, 3, &px).unwrap();
            let plates = det
                .detect(&frame, &model, &pose, &PoseCovariance::EXACT)
                .unwrap();
            let truth: Vec<TruthPlate> = render::truth::plate_visibility(&ids, &k, &pose, scene)
                .into_iter()
                .map(|v| TruthPlate {
                    robot: v.robot,
                    color: v.color,
                    world: v.world,
                    visible: v.visible,
                    range: v.range,
                    pixels: v.pixels,
                })
                .collect();
            let dets: Vec<Scored> = plates
                .iter()
                .map(|p| Scored {
                    color: p.color,
                    position: [p.position[0], p.position[1]],
                })
                .collect();
            s.plates(fi as f64, &model.name, &truth, &dets);
        }
    }
    s
}

fn poses() -> Vec<[f64; 6]> {
    let mut v = Vec::new();
    for (i, &z) in [0.8, 1.5, 2.5, 3.5].iter().enumerate() {
        for j in 0..3 {
            let a = (i * 3 + j) as f64 * 0.9;
            let (x, y) = (10.0 + 2.5 * a.cos(), 10.0 + 2.5 * a.sin());
            let tilt = [0.0, 0.12, -0.15][j];
            v.push([x, y, z, tilt, -tilt * 0.7, a * 1.3]);
        }
    }
    v
}

fn check(s: &Scorer, what: &str, recall_min: f64) {
    let f = s.figures("plate", None, None);
    eprintln!("{what}: {f:?}");
    for c in ["front", "left", "right", "back"] {
        eprintln!("  {c}: {:?}", s.figures("plate", Some(c), None));
    }
    assert!(
        f.recall_count >= 40,
        "{what}: only {} plates in the recall",
        f.recall_count
    );
    assert!(f.precision >= 0.99, "{what}: precision {}", f.precision);
    assert!(f.recall >= recall_min, "{what}: recall {}", f.recall);
    assert!(
        f.error_median <= 0.05,
        "{what}: median error {} m",
        f.error_median
    );
    assert!(f.error_p95 <= 0.15, "{what}: p95 error {} m", f.error_p95);
}

#[test]
fn plates_meet_the_targets_on_rendered_frames() {
    let (mut r, cams) = scenes::asset_renderer(3).expect("a wgpu adapter (mesa-vulkan-drivers)");
    let mut s = Scorer::default();
    for (seed, t) in [(1u64, 4.0), (2, 12.0), (5, 25.0)] {
        let scene = scenes::arena_scene(seed, t);
        let one = score(&mut r, &cams, &scene, &poses(), false);
        s.rows.extend(one.rows);
        for (c, n) in one.plate_frames {
            match s.plate_frames.iter_mut().find(|(x, _)| *x == c) {
                Some(e) => e.1 += n,
                None => s.plate_frames.push((c, n)),
            }
        }
    }
    check(&s, "default effects", 0.95);
}

#[test]
fn plates_survive_motion_blur_and_exposure_extremes() {
    let cams = scenes::asset_rig().unwrap();
    let effects = Effects {
        motion_blur: true,
        samples: 4,
        exposure_variation: 0.25,
        ..Effects::default()
    };
    for (ambient, lamp) in [(0.55, 5.0), (1.25, 3.0)] {
        let lighting = Lighting {
            ambient,
            lamp_intensity: lamp,
            ..Lighting::default()
        };
        let mut r =
            Renderer::new(cams.clone(), scenes::mission7_look(), effects, lighting, 11).unwrap();
        let scene = scenes::arena_scene(4, 8.0);
        let s = score(&mut r, &cams, &scene, &poses(), true);
        check(&s, &format!("blur, ambient {ambient}, lamps {lamp}"), 0.95);
    }
}

#[test]
fn wrong_frames_are_errors_not_panics() {
    let cams = scenes::asset_rig().unwrap();
    let mut det = PlateDetector::new(PlateConfig::default()).unwrap();
    let pose = scenes::pose_of(&cams[1], [10.0, 10.0, 2.0], 0.0, 0.0, 0.0);
    let small = vec![0u8; 320 * 240 * 3];
    let f = Frame::packed(320, 240, 3, &small).unwrap();
    assert!(
        det.detect(&f, &cams[1].model, &pose, &PoseCovariance::EXACT)
            .is_err()
    );
    let header = msgs::FrameHeader {
        width: 640,
        height: 480,
        stride: 640 * 3,
        pixel_format: msgs::pixel_format::RGB8,
        ..Default::default()
    };
    let short = vec![0u8; 640 * 3 * 100];
    assert!(Frame::new(&header, &short, msgs::pixel_format::RGB8, (640, 480)).is_err());
    let mono = msgs::FrameHeader {
        pixel_format: msgs::pixel_format::MONO8,
        stride: 640,
        ..header
    };
    assert!(Frame::new(&mono, &short, msgs::pixel_format::RGB8, (640, 480)).is_err());
    let narrow = msgs::FrameHeader {
        stride: 100,
        ..header
    };
    assert!(Frame::new(&narrow, &short, msgs::pixel_format::RGB8, (640, 480)).is_err());
}

#[test]
fn the_red_and_green_edge_lines_are_not_plates() {
    // Above each edge (the red one at y = 0, the green at y = 20, the white sides), low and
    // high, looking along and across it: the coloured lines fill the obliques, no robot near.
    let (mut r, cams) = scenes::asset_renderer(9).unwrap();
    let scene = Scene::default();
    let mut poses = Vec::new();
    for &(x, y) in &[
        (10.0, 0.6),
        (10.0, 19.4),
        (0.6, 10.0),
        (19.4, 10.0),
        (0.5, 0.5),
        (19.5, 19.5),
    ] {
        for &z in &[0.6, 1.5, 3.0] {
            for yaw in [0.0, 0.7, 1.9] {
                poses.push([x, y, z, 0.05, -0.08, yaw]);
            }
        }
    }
    let s = score(&mut r, &cams, &scene, &poses, false);
    let f = s.figures("plate", None, None);
    assert!(f.frames >= 200);
    assert_eq!(
        f.false_alarms,
        0,
        "{f:?}: {:?}",
        s.rows
            .iter()
            .filter(|r| r.robot == u32::MAX)
            .collect::<Vec<_>>()
    );
}
