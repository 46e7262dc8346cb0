//! The locator on `down` frames from the project's renderer, against the poses they were
//! rendered from.

use grid_loc::{GridConfig, GridLocator, NoFix, Prior};
use nalgebra::{UnitQuaternion, Vector3};
use render::scenes;
use std::sync::{Mutex, OnceLock};

fn renderer() -> &'static Mutex<(render::Renderer, Vec<render::RenderCamera>)> {
    static R: OnceLock<Mutex<(render::Renderer, Vec<render::RenderCamera>)>> = OnceLock::new();
    R.get_or_init(|| {
        Mutex::new(scenes::asset_renderer(21).expect("a wgpu adapter (mesa-vulkan-drivers)"))
    })
}

/// The `down` frame of a body at `p` (world ENU `[m]`) with attitude (roll, pitch, yaw)
/// `[rad]`, and the locator for that camera.
fn render_down(
    scene: &render::Scene,
    p: [f64; 3],
    rpy: [f64; 3],
    frame: u64,
) -> (Vec<u8>, GridLocator) {
    let mut g = renderer().lock().unwrap_or_else(|e| e.into_inner());
    let (r, cams) = &mut *g;
    let down = cams.iter().position(|c| c.model.name == "down").unwrap();
    let pose = scenes::pose_of(&cams[down], p, rpy[0], rpy[1], rpy[2]);
    let req = render::Request {
        camera: down,
        start: pose,
        end: pose,
        frame,
    };
    let mut px = Vec::new();
    r.render(scene, &[req], false, |f| px = f.pixels.to_vec())
        .unwrap();
    let mut model = cams[down].model.clone();
    model.intrinsics = r.intrinsics(down).unwrap();
    (px, GridLocator::new(model, GridConfig::default()).unwrap())
}

fn header(w: u32, h: u32) -> msgs::FrameHeader {
    msgs::FrameHeader {
        camera_id: msgs::camera_id::DOWN,
        width: w,
        height: h,
        stride: w,
        pixel_format: msgs::pixel_format::MONO8,
        ..Default::default()
    }
}

#[test]
fn fixes_land_on_the_true_pose_from_a_perturbed_prior() {
    let scene = scenes::arena_scene(2, 8.0);
    let cases = [
        // (x, y, z, roll, pitch, yaw) truth; prior error (dx, dy, dyaw deg, dz share).
        ([4.3, 6.7, 0.9, 0.02, -0.03, 0.4], [0.12, -0.08, 2.0, 0.02]),
        ([7.6, 3.2, 1.6, -0.05, 0.04, 1.2], [-0.2, 0.15, -3.0, -0.03]),
        ([13.1, 15.4, 2.6, 0.08, 0.0, -2.0], [0.25, 0.2, 4.0, 0.03]),
        ([16.8, 11.9, 3.8, 0.0, -0.1, 3.0], [-0.1, -0.25, -2.0, 0.0]),
    ];
    for (i, (t, e)) in cases.into_iter().enumerate() {
        let (px, mut loc) = render_down(&scene, [t[0], t[1], t[2]], [t[3], t[4], t[5]], i as u64);
        let k = loc.camera().intrinsics;
        let att = UnitQuaternion::from_euler_angles(t[3], t[4], t[5]);
        let prior = Prior {
            position: Vector3::new(t[0] + e[0], t[1] + e[1], t[2] * (1.0 + e[3])),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, e[2].to_radians()) * att,
        };
        let fix = loc
            .locate(&header(k.width, k.height), &px, &prior)
            .unwrap_or_else(|e| panic!("case {i}: {e}"));
        let err = (fix.position.x - t[0]).hypot(fix.position.y - t[1]);
        let yaw_err = (fix.yaw - t[5]).to_degrees();
        eprintln!(
            "case {i}: error {err:.4} m, yaw {yaw_err:.3} deg, z {:.3} (true {:.3}), points {:?}, lines {:?}, {:.2} px rms, sigma {:.4}",
            fix.position.z,
            t[2],
            fix.points,
            fix.lines,
            fix.residual_px,
            fix.covariance[(0, 0)].sqrt()
        );
        assert!(err < 0.03, "case {i}: {err} m off");
        assert!(yaw_err.abs() < 0.5, "case {i}: yaw {yaw_err} deg off");
        assert!(
            (fix.position.z - t[2]).abs() < 0.05 * t[2],
            "case {i}: z {}",
            fix.position.z
        );
    }
}

#[test]
fn a_prior_half_a_cell_off_is_ambiguous_not_a_wrong_fix() {
    let scene = scenes::arena_scene(2, 8.0);
    let t = [8.3, 7.4, 2.0];
    let (px, mut loc) = render_down(&scene, t, [0.0, 0.0, 0.7], 20);
    let k = loc.camera().intrinsics;
    let prior = Prior {
        position: Vector3::new(t[0] + 0.45, t[1], t[2]),
        attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7),
    };
    match loc.locate(&header(k.width, k.height), &px, &prior) {
        Err(NoFix::Ambiguous { .. } | NoFix::PoorFit(_)) => {}
        Ok(f) => {
            let err = (f.position.x - t[0]).hypot(f.position.y - t[1]);
            assert!(err < 0.03, "a fix {err} m off from a prior 0.45 m off");
        }
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn the_red_edge_sets_the_cell_in_y() {
    // Over the red edge line (y = 0) with a prior a whole cell off in y: the valley line moves
    // the fix to the right cell.
    let scene = scenes::arena_scene(2, 8.0);
    let t = [12.3, 0.6, 2.2];
    let (px, mut loc) = render_down(&scene, t, [0.0, 0.0, 0.2], 21);
    let k = loc.camera().intrinsics;
    let prior = Prior {
        position: Vector3::new(t[0] + 0.1, t[1] + 1.05, t[2]),
        attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2),
    };
    let fix = loc.locate(&header(k.width, k.height), &px, &prior).unwrap();
    assert_eq!(fix.edge, Some(0.0));
    let err = (fix.position.x - t[0]).hypot(fix.position.y - t[1]);
    assert!(err < 0.03, "{err} m off: {fix:?}");
}

#[test]
fn bad_frames_and_priors_are_reasons_not_panics() {
    let scene = scenes::arena_scene(2, 8.0);
    let (px, mut loc) = render_down(&scene, [5.0, 5.0, 1.5], [0.0, 0.0, 0.0], 22);
    let k = loc.camera().intrinsics;
    let good = Prior {
        position: Vector3::new(5.0, 5.0, 1.5),
        attitude: UnitQuaternion::identity(),
    };
    let h = header(k.width, k.height);
    assert!(matches!(
        loc.locate(&h, &px[..1000], &good),
        Err(NoFix::Frame(_))
    ));
    let mut wrong = h;
    wrong.pixel_format = msgs::pixel_format::RGB8;
    assert!(matches!(
        loc.locate(&wrong, &px, &good),
        Err(NoFix::Frame(_))
    ));
    let nan = Prior {
        position: Vector3::new(f64::NAN, 5.0, 1.5),
        ..good
    };
    assert!(matches!(loc.locate(&h, &px, &nan), Err(NoFix::NoPrior)));
    let low = Prior {
        position: Vector3::new(5.0, 5.0, 0.2),
        ..good
    };
    assert!(matches!(loc.locate(&h, &px, &low), Err(NoFix::Height(_))));
    let tilted = Prior {
        attitude: UnitQuaternion::from_euler_angles(0.9, 0.0, 0.0),
        ..good
    };
    assert!(matches!(loc.locate(&h, &px, &tilted), Err(NoFix::Tilt(_))));
    let black = vec![0u8; px.len()];
    assert!(matches!(
        loc.locate(&h, &black, &good),
        Err(NoFix::FewPoints { .. })
    ));
    assert!(loc.locate(&h, &px, &good).is_ok());
    let c = loc.counts();
    assert_eq!(c.iter().sum::<u64>(), 7);
    assert_eq!((c[0], c[1], c[2], c[3], c[4], c[5]), (1, 2, 1, 1, 1, 1));
}

#[test]
fn low_over_the_floor_the_grain_is_no_line() {
    // 0.45-0.75 m up (the camera 0.33-0.63 m): the floor's 2 cm grain is 20-40 px across and
    // would give ridges everywhere; runs under half a line's width are left out, and one or
    // two lines per family fix the pose (height and tilts held at the prior).
    let scene = scenes::arena_scene(2, 8.0);
    for (i, z) in [0.45, 0.55, 0.65, 0.75].into_iter().enumerate() {
        let t = [4.3, 6.7, z];
        let (px, mut loc) = render_down(&scene, t, [0.02, -0.03, 0.4], 40 + i as u64);
        let k = loc.camera().intrinsics;
        let prior = Prior {
            position: Vector3::new(t[0] + 0.05, t[1] - 0.04, t[2]),
            attitude: UnitQuaternion::from_euler_angles(0.02, -0.03, 0.4),
        };
        let fix = loc
            .locate(&header(k.width, k.height), &px, &prior)
            .unwrap_or_else(|e| panic!("{z} m: {e}"));
        let err = (fix.position.x - t[0]).hypot(fix.position.y - t[1]);
        assert!(err < 0.02, "{z} m: {err} m off ({fix:?})");
        assert_eq!(fix.observed, [true, true], "{z} m");
    }
}
