//! The shipped rig (`assets/cameras.toml`, `assets/vehicle.toml [cameras]`) against the issue's
//! numbers, and the rig files' errors.

use camera::Rig;
use nalgebra::Vector3;
use std::path::Path;

fn assets() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets")
}

#[test]
fn shipped_rig_matches_the_specification() {
    let rig = Rig::load(&assets()).unwrap();
    let names: Vec<&str> = rig.cameras.iter().map(|c| c.model.name.as_str()).collect();
    assert_eq!(names, camera::CAMERA_NAMES);
    let down = rig.get("down").unwrap();
    let k = &down.model.intrinsics;
    assert_eq!(
        (k.width, k.height, down.rate, down.pixel_format),
        (640, 480, 150.0, 1)
    );
    let h = k.hfov_deg().unwrap();
    assert!((95.0..=105.0).contains(&h), "down hfov {h}");
    // Straight down, image top forward.
    let z = down.model.mount.rotation * Vector3::z();
    assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    for name in ["front", "left", "right", "back"] {
        let c = rig.get(name).unwrap();
        let k = &c.model.intrinsics;
        assert_eq!(
            (k.width, k.height, c.rate, c.pixel_format),
            (640, 480, 30.0, 2)
        );
        // Tilted down toward the floor around the drone.
        let axis = c.model.mount.rotation * Vector3::z();
        assert!(axis.z < -0.5, "{name} looks at {axis:?}");
    }
    let (l, r) = (
        rig.get("stereo_left").unwrap(),
        rig.get("stereo_right").unwrap(),
    );
    assert_eq!(
        (l.model.intrinsics.width, l.model.intrinsics.height),
        (752, 480)
    );
    assert_eq!(l.model.intrinsics, r.model.intrinsics);
    assert_eq!(l.model.mount.rotation, r.model.mount.rotation);
    let b = l.model.mount.rotation.inverse() * (r.model.mount.position - l.model.mount.position);
    // The right eye sits 0.10 m along the left eye's image x axis.
    assert!((b - Vector3::new(0.10, 0.0, 0.0)).norm() < 1e-12, "{b:?}");
}

#[test]
fn a_bad_rig_file_is_an_error_that_names_the_camera() {
    let tmp = std::env::temp_dir().join(format!("m7-rig-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    let cams = std::fs::read_to_string(assets().join("cameras.toml")).unwrap();
    let vehicle = std::fs::read_to_string(assets().join("vehicle.toml")).unwrap();
    let case = |cams: &str, vehicle: &str| {
        std::fs::write(tmp.join("cameras.toml"), cams).unwrap();
        std::fs::write(tmp.join("vehicle.toml"), vehicle).unwrap();
        Rig::load(&tmp).unwrap_err().to_string()
    };
    let e = case(&cams.replacen("width = 640", "width = 642", 1), &vehicle);
    assert!(e.contains("down") && e.contains("multiple of 4"), "{e}");
    let e = case(
        &cams.replacen("exposure = 2.0", "exposure = 20.0", 1),
        &vehicle,
    );
    assert!(e.contains("down") && e.contains("exposure"), "{e}");
    let e = case(
        &cams.replacen("distortion = [-0.28,", "distortion = [-0.9,", 1),
        &vehicle,
    );
    assert!(e.contains("down") && e.contains("not invertible"), "{e}");
    let e = case(
        &cams.replacen("pixel_format = \"mono8\"", "pixel_format = \"bgr8\"", 1),
        &vehicle,
    );
    assert!(e.contains("bgr8"), "{e}");
    let e = case(&cams, &vehicle.replace("[cameras.back]", "[cameras.top]"));
    assert!(e.contains("back") && e.contains("missing"), "{e}");
    let e = case(&(cams.clone() + "\n[down2]\nrate = 1.0\n"), &vehicle);
    assert!(e.contains("down2"), "{e}");
    let e = case(&cams.replacen("fx = 357.0", "fxx = 357.0", 1), &vehicle);
    assert!(e.contains("fxx") && e.contains("cameras.toml"), "{e}");
    std::fs::remove_dir_all(&tmp).ok();
}
