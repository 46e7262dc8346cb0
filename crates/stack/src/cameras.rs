//! The simulated cameras of `m7 sim`: which frames are due at a tick, the vehicle's pose over
//! each exposure, one batched render call, and the frames written straight into loaned
//! shared-memory slices on the camera topics.

use crate::config::Config;
use anyhow::{Context, Result};
use arena_sim::Arena;
use bus::Outbox;
use camera::{CameraPose, world_from_camera};
use msgs::{FrameHeader, Header, ImageTopic};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use render::{ArenaLook, RenderCamera, Renderer, Request, Scene};

/// The rig in simulation.
pub struct SimCameras {
    renderer: Renderer,
    topics: Vec<ImageTopic>,
    /// Frame period per camera `[ns]`.
    period_ns: Vec<f64>,
    /// Index of the next frame per camera.
    next: Vec<u64>,
    headers: Vec<FrameHeader>,
    /// Mount and exposure time `[s]` per camera.
    mounts: Vec<(camera::Mount, f64)>,
    /// Frames rendered per camera.
    pub frames: Vec<u64>,
}

impl SimCameras {
    /// Opens the renderer for the configured rig (a clear error when there is no adapter).
    pub fn new(cfg: &Config) -> Result<SimCameras> {
        let cams: Vec<RenderCamera> = cfg
            .rig
            .cameras
            .iter()
            .map(|c| RenderCamera {
                model: c.model.clone(),
                pixel_format: c.pixel_format,
                exposure: c.exposure,
            })
            .collect();
        let mut look = ArenaLook::new(
            cfg.arena.size,
            cfg.arena.grid_spacing,
            cfg.arena.grid_line_width,
        );
        look.pad_half_size = 0.4;
        let effects = cfg.render.effects();
        let renderer = Renderer::new(
            cams.clone(),
            look,
            effects,
            cfg.render.lighting(),
            cfg.arena.seed,
        )
        .context("cannot start the camera renderer")?;
        tracing::info!(
            adapter = renderer.adapter(),
            "rendering {} cameras",
            cams.len()
        );
        let mut topics = Vec::new();
        let mut headers = Vec::new();
        for (i, c) in cams.iter().enumerate() {
            let topic = *msgs::topics::CAMERAS
                .iter()
                .find(|t| t.camera_id == c.model.id)
                .with_context(|| format!("no topic for camera id {}", c.model.id))?;
            topics.push(topic);
            let k = renderer
                .intrinsics(i)
                .with_context(|| format!("camera {i}"))?;
            let bpp = if c.pixel_format == msgs::pixel_format::RGB8 {
                3
            } else {
                1
            };
            let d = k.distortion.map(|x| x as f32);
            headers.push(FrameHeader {
                header: Header::default(),
                camera_id: c.model.id,
                width: k.width,
                height: k.height,
                stride: k.width * bpp,
                pixel_format: c.pixel_format,
                exposure_ns: (c.exposure * 1e9).round() as u32,
                fx: k.fx as f32,
                fy: k.fy as f32,
                cx: k.cx as f32,
                cy: k.cy as f32,
                distortion: d,
                reserved: 0,
            });
        }
        let n = cams.len();
        Ok(SimCameras {
            renderer,
            topics,
            period_ns: cfg.rig.cameras.iter().map(|c| 1e9 / c.rate).collect(),
            next: vec![0; n],
            headers,
            mounts: cams.iter().map(|c| (c.model.mount, c.exposure)).collect(),
            frames: vec![0; n],
        })
    }

    /// The camera topics (outputs of the simulator's source).
    pub fn topics(&self) -> impl Iterator<Item = &'static msgs::TopicInfo> + '_ {
        self.topics.iter().map(|t| t.info)
    }

    /// The adapter in use.
    pub fn adapter(&self) -> &str {
        self.renderer.adapter()
    }

    /// Renders the frames due at tick time `t` `[ns]` (frame k of a camera is due at the first
    /// tick at or after k / rate; it is stamped with the tick, the middle of its exposure) and
    /// publishes them. Does nothing without a drone.
    pub fn tick(&mut self, t: u64, arena: &Arena, outbox: &mut Outbox) -> Result<()> {
        let due: Vec<usize> = (0..self.topics.len())
            .filter(|&i| t as f64 >= self.next[i] as f64 * self.period_ns[i])
            .collect();
        if due.is_empty() {
            return Ok(());
        }
        let Some(d) = arena.drone_truth() else {
            return Ok(());
        };
        let scene = Scene::from_truth(&arena.truth());
        let p = Vector3::new(
            d.position[0] as f64,
            d.position[1] as f64,
            d.position[2] as f64,
        );
        let o = d.orientation;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            o[3] as f64,
            o[0] as f64,
            o[1] as f64,
            o[2] as f64,
        ));
        let v = Vector3::new(
            d.velocity[0] as f64,
            d.velocity[1] as f64,
            d.velocity[2] as f64,
        );
        let w = Vector3::new(
            d.angular_velocity[0] as f64,
            d.angular_velocity[1] as f64,
            d.angular_velocity[2] as f64,
        );
        // The body over the exposure (constant velocity and body rate), ±half of it.
        let pose_at = |mount: &camera::Mount, dt: f64| -> CameraPose {
            let qd = q * UnitQuaternion::from_scaled_axis(w * dt);
            world_from_camera(p + v * dt, qd, mount)
        };
        let reqs: Vec<Request> = due
            .iter()
            .map(|&i| {
                let (mount, exposure) = &self.mounts[i];
                Request {
                    camera: i,
                    start: pose_at(mount, -0.5 * exposure),
                    end: pose_at(mount, 0.5 * exposure),
                    frame: self.next[i],
                }
            })
            .collect();
        let mut failed = None;
        let (topics, headers) = (&self.topics, &self.headers);
        self.renderer.render(&scene, &reqs, false, |f| {
            if failed.is_some() {
                return;
            }
            let mut h = headers[f.camera];
            h.header.stamp_ns = t;
            if let Err(e) =
                outbox.publish_image(topics[f.camera], &h, |buf| buf.copy_from_slice(f.pixels))
            {
                failed = Some(e);
            }
        })?;
        if let Some(e) = failed {
            return Err(e.into());
        }
        for &i in &due {
            self.frames[i] += 1;
            // Skip frames a long tick stepped over (rate above the tick rate).
            while t as f64 >= self.next[i] as f64 * self.period_ns[i] {
                self.next[i] += 1;
            }
        }
        Ok(())
    }
}
