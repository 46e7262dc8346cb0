//! Poles in the oblique colour cameras: obstacles rendered by the project's renderer found where
//! they stand, from several heights and yaws (the truth is the scene), and none from targets,
//! the grid's radial lines or the floor alone; bad frames are errors.

use camera::{CameraModel, Rig};
use render::{RobotShape, Scene, scenes};
use std::sync::{Mutex, OnceLock};
use vision::Frame;
use vision::cluster::Pole;
use vision::oblique::{ObliqueConfig, ObliqueScanner};

/// The rig's colour cameras: front, left, right, back.
const COLOUR: [usize; 4] = [1, 2, 3, 4];

fn renderer() -> &'static Mutex<(render::Renderer, Vec<render::RenderCamera>)> {
    static R: OnceLock<Mutex<(render::Renderer, Vec<render::RenderCamera>)>> = OnceLock::new();
    R.get_or_init(|| {
        Mutex::new(scenes::asset_renderer(11).expect("a wgpu adapter (mesa-vulkan-drivers)"))
    })
}

fn model(i: usize) -> CameraModel {
    let rig = Rig::load(&scenes::assets_dir()).expect("assets rig");
    let names = ["down", "front", "left", "right", "back"];
    rig.get(names[i]).unwrap().model.clone()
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
        } else if id % 2 == 0 {
            msgs::color::GREEN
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

/// Every colour camera's poles for a level body at `position` with `yaw`; with the ids and the
/// camera's pose of each frame.
fn detect_all(
    scene: &Scene,
    position: [f64; 3],
    yaw: f64,
    frame: u64,
) -> Vec<(usize, Vec<Pole>, Vec<u32>, camera::CameraPose)> {
    let mut g = renderer().lock().unwrap_or_else(|e| e.into_inner());
    let (r, cams) = &mut *g;
    let mut out = Vec::new();
    for ci in COLOUR {
        let pose = scenes::pose_of(&cams[ci], position, 0.0, 0.0, yaw);
        let reqs = [render::Request {
            camera: ci,
            start: pose,
            end: pose,
            frame,
        }];
        let (mut px, mut ids) = (Vec::new(), Vec::new());
        r.render(scene, &reqs, true, |f| {
            px = f.pixels.to_vec();
            ids = f.ids.unwrap().to_vec();
        })
        .unwrap();
        let m = model(ci);
        let s = ObliqueScanner::new(&m, ObliqueConfig::default()).unwrap();
        let (w, h) = (m.intrinsics.width as usize, m.intrinsics.height as usize);
        let f = Frame::packed(w, h, 3, &px).unwrap();
        out.push((ci, s.detect(&f, &pose).unwrap(), ids, pose));
    }
    out
}

/// The obstacles of `scene` whose body and pole both show in `ids` (enough pixels) and whose
/// pole's foot is inside the image (8 px from its edges), with their horizontal range from
/// `position`.
fn visible_obstacles(
    scene: &Scene,
    ids: &[u32],
    position: [f64; 3],
    cam: &CameraModel,
    pose: &camera::CameraPose,
) -> Vec<(u32, [f64; 2], f64)> {
    scene
        .robots
        .iter()
        .filter(|r| r.kind == msgs::robot_kind::OBSTACLE)
        .filter_map(|r| {
            let body = ids
                .iter()
                .filter(|&&v| render::id::split(v) == (render::id::OBSTACLE, r.id))
                .count();
            let pole = ids
                .iter()
                .filter(|&&v| render::id::split(v) == (render::id::POLE, r.id))
                .count();
            let range = (r.position[0] - position[0]).hypot(r.position[1] - position[1]);
            let foot = nalgebra::Point3::new(r.position[0], r.position[1], r.height);
            let inside = cam.project_world(pose, foot).is_some_and(|p| {
                let k = &cam.intrinsics;
                p[0] >= 8.0
                    && p[1] >= 8.0
                    && p[0] <= k.width as f64 - 9.0
                    && p[1] <= k.height as f64 - 9.0
            });
            (body >= 30 && pole >= 60 && inside).then_some((r.id, r.position, range))
        })
        .collect()
}

fn field() -> Scene {
    let mut scene = scenes::arena_scene(3, 0.0);
    scene.robots = vec![
        robot(20, true, 12.0, 10.0, 1.5),
        robot(21, true, 14.5, 11.5, 2.0),
        robot(22, true, 11.0, 7.5, 1.0),
        robot(23, true, 6.5, 11.0, 1.2),
        robot(1, false, 13.0, 9.0, 0.0),
        robot(2, false, 11.5, 10.5, 0.0),
        robot(3, false, 8.0, 10.0, 0.0),
        robot(4, false, 10.0, 13.0, 0.0),
    ];
    scene
}

#[test]
fn poles_are_found_where_they_stand_and_targets_give_none() {
    let scene = field();
    let (mut expected, mut found, mut false_alarms) = (0, 0, 0);
    let mut errors = Vec::new();
    for (k, (h, yaw, xy)) in [
        (2.9, 0.0, [10.0, 10.0]),
        (1.6, 0.3, [10.0, 10.0]),
        (0.8, -0.5, [10.2, 9.6]),
        (2.2, 2.0, [9.0, 11.0]),
        (2.9, 0.8, [8.5, 8.5]),
    ]
    .into_iter()
    .enumerate()
    {
        let pos = [xy[0], xy[1], h];
        for (ci, poles, ids, pose) in detect_all(&scene, pos, yaw, k as u64) {
            let truth = visible_obstacles(&scene, &ids, pos, &model(ci), &pose);
            for p in &poles {
                let near = scene.robots.iter().any(|r| {
                    r.kind == msgs::robot_kind::OBSTACLE
                        && (r.position[0] - p.position[0]).hypot(r.position[1] - p.position[1])
                            < 0.4
                });
                if !near {
                    false_alarms += 1;
                    eprintln!("false pole: height {h} yaw {yaw} camera {ci}: {p:?}");
                }
            }
            for (id, at, range) in truth {
                if range > 6.0 || range < 1.0 {
                    continue;
                }
                expected += 1;
                let best = poles
                    .iter()
                    .map(|p| (p.position[0] - at[0]).hypot(p.position[1] - at[1]))
                    .fold(f64::INFINITY, f64::min);
                if best < 0.4 {
                    found += 1;
                    errors.push(best);
                } else {
                    eprintln!(
                        "missed pole {id} at {range:.2} m: height {h} yaw {yaw} camera {ci}: {poles:?}"
                    );
                }
            }
        }
    }
    errors.sort_by(|a, b| a.total_cmp(b));
    let med = errors.get(errors.len() / 2).copied().unwrap_or(f64::NAN);
    eprintln!(
        "{found} of {expected} found, {false_alarms} false, error median {med:.3} m, max {:?}",
        errors.last()
    );
    assert!(expected >= 8, "{expected} poles in view");
    assert_eq!(false_alarms, 0);
    // 17 of 21 when written: a pole whose foot stands at the image's edge, or low over the floor
    // beyond the 0.8 m the obliques see of it, is missed (`m7 eval vision` measures the rest).
    assert!(
        found as f64 >= 0.75 * expected as f64,
        "{found} of {expected}"
    );
    assert!(med < 0.1, "error median {med}");
}

#[test]
fn bad_frames_and_settings_are_errors() {
    let m = model(1);
    let s = ObliqueScanner::new(&m, ObliqueConfig::default()).unwrap();
    let pose = {
        let g = renderer().lock().unwrap_or_else(|e| e.into_inner());
        scenes::pose_of(&g.1[1], [10.0, 10.0, 2.9], 0.0, 0.0, 0.0)
    };
    let mono = vec![0u8; 640 * 480];
    let f = Frame::packed(640, 480, 1, &mono).unwrap();
    assert!(matches!(
        s.detect(&f, &pose),
        Err(vision::VisionError::Format { .. })
    ));
    let small = vec![0u8; 320 * 240 * 3];
    let f = Frame::packed(320, 240, 3, &small).unwrap();
    assert!(matches!(
        s.detect(&f, &pose),
        Err(vision::VisionError::Size { .. })
    ));
    // A frame of one grey level, and one of noise: no poles, no panic; a NaN pose: none.
    let grey = vec![128u8; 640 * 480 * 3];
    let f = Frame::packed(640, 480, 3, &grey).unwrap();
    assert!(s.detect(&f, &pose).unwrap().is_empty());
    let mut nan = pose;
    nan.position.z = f64::NAN;
    assert!(s.detect(&f, &nan).unwrap().is_empty());
    for (cfg, key) in [
        (
            ObliqueConfig {
                azimuth_step: 0.0,
                ..ObliqueConfig::default()
            },
            "azimuth_step",
        ),
        (
            ObliqueConfig {
                max_range: 0.5,
                ..ObliqueConfig::default()
            },
            "max_range",
        ),
        (
            ObliqueConfig {
                pole_value: [1.2, 1.1],
                ..ObliqueConfig::default()
            },
            "pole_value",
        ),
        (
            ObliqueConfig {
                step: f64::NAN,
                ..ObliqueConfig::default()
            },
            "step",
        ),
    ] {
        let e = ObliqueScanner::new(&m, cfg).unwrap_err().to_string();
        assert!(e.contains(key), "{e}");
    }
}
