//! Fixed scenes and poses for tests, benches and snapshots: the rig from the repository's
//! `assets/`, the standard start of the arena, and a body pose above the field.

use crate::{ArenaLook, Effects, Lighting, RenderCamera, RenderError, Renderer, Request, Scene};
use camera::{CameraPose, Rig, world_from_camera};
use nalgebra::{UnitQuaternion, Vector3};

/// The repository's `assets/` folder.
pub fn assets_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets")
}

/// The rig of `assets/` as render cameras.
pub fn asset_rig() -> Result<Vec<RenderCamera>, camera::CameraError> {
    Ok(render_cameras(&Rig::load(&assets_dir())?))
}

/// Render cameras for a rig.
pub fn render_cameras(rig: &Rig) -> Vec<RenderCamera> {
    rig.cameras
        .iter()
        .map(|c| RenderCamera {
            model: c.model.clone(),
            pixel_format: c.pixel_format,
            exposure: c.exposure,
        })
        .collect()
}

/// The Mission 7 arena with the default line width (`arena.toml`).
pub fn mission7_look() -> ArenaLook {
    ArenaLook::new(20.0, 1.0, 0.08)
}

/// The standard start (10 targets on the 1 m circle, 4 obstacles on the 5 m circle) of seed
/// `seed`, after `seconds` of play, from the simulator itself.
pub fn arena_scene(seed: u64, seconds: f64) -> Scene {
    let mut cfg = arena_sim::ArenaConfig::mission7(seed);
    cfg.drone = false;
    let ticks = (seconds * 1e9 / cfg.tick_ns as f64).round() as u64;
    let mut a = arena_sim::Arena::new(cfg);
    for _ in 0..ticks {
        a.step();
    }
    Scene::from_truth(&a.truth())
}

/// Camera pose for a body at `position` (world ENU `[m]`) with `yaw` (ENU, `[rad]`) and small
/// `roll`, `pitch` `[rad]`.
pub fn pose_of(
    cam: &RenderCamera,
    position: [f64; 3],
    roll: f64,
    pitch: f64,
    yaw: f64,
) -> CameraPose {
    let q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
    world_from_camera(Vector3::from(position), q, &cam.model.mount)
}

/// A renderer for the asset rig with default effects and lighting, seed `seed`.
pub fn asset_renderer(seed: u64) -> Result<(Renderer, Vec<RenderCamera>), RenderError> {
    let cams = asset_rig().map_err(|e| RenderError::Camera {
        camera: "assets".into(),
        why: e.to_string(),
    })?;
    let r = Renderer::new(
        cams.clone(),
        mission7_look(),
        Effects::default(),
        Lighting::default(),
        seed,
    )?;
    Ok((r, cams))
}

/// One still frame of every camera for a level body at `position` (world ENU `[m]`) with `yaw`
/// `[rad]`.
pub fn rig_requests(cams: &[RenderCamera], position: [f64; 3], yaw: f64) -> Vec<Request> {
    cams.iter()
        .enumerate()
        .map(|(i, c)| {
            let p = pose_of(c, position, 0.0, 0.0, yaw);
            Request {
                camera: i,
                start: p,
                end: p,
                frame: 0,
            }
        })
        .collect()
}
