//! The simulated cameras of `m7 sim`: which frames are due at a tick, the world at each
//! frame's own time, one batched render call per frame time, and the frames written straight
//! into loaned shared-memory slices on the camera topics.
//!
//! Frame `k` of a camera at `rate` is the exposure centred on `k / rate` exactly (its stamp);
//! it is rendered at the first tick at or after that time, from the tick's truth carried back
//! to the frame's time (the drone at constant velocity and body rate, the robots at constant
//! velocity: over at most one tick, 5 ms at 200 Hz, that is within 0.1 mm for the drone at
//! 10 m/s² and 2 mm for a robot). A 150 Hz camera on a 200 Hz tick gets frames 6.67 ms apart,
//! not 5 or 10.
//!
//! Which frames are rendered ([`Demand`]): a camera whose frames something takes (a companion
//! stage, or the log's raw channel) renders at its configured rate; one that only the log's
//! thumbnails take renders only the frames the thumbnails keep; one that nothing takes is not
//! rendered. `cameras.toml [render] rates = "configured"` renders every camera at its rate.

use crate::config::Config;
use anyhow::{Context, Result};
use arena_sim::Arena;
use bus::Outbox;
use camera::{CameraPose, world_from_camera};
use msgs::{FrameHeader, ImageTopic};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use render::{ArenaLook, RenderCamera, Renderer, Request, Scene};

/// Which frames of a camera are rendered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Demand {
    /// Every frame at the configured rate.
    Full,
    /// Only every n-th frame (the log's thumbnails take one frame per period).
    Every(u64),
    /// None: nothing takes the frames.
    Off,
}

impl Demand {
    /// The demand for a camera at `rate` `[Hz]`: `taken` every how many frames a companion
    /// stage or the log's raw channel takes (`Some(1)`: all; vision at a lower rate takes
    /// every n-th); `thumbnail_ns` the log's thumbnail period when the log keeps thumbnails of
    /// it `[ns]`. Both together: the frames either takes (the greatest common stride).
    pub fn of(rate: f64, taken: Option<u64>, thumbnail_ns: Option<u64>) -> Demand {
        let thumbs = thumbnail_ns.map(|p| {
            // Frames k·n are p or a little more apart; 1e-6 absorbs the rounding of periods
            // that divide p exactly.
            (p as f64 * rate / 1e9 - 1e-6).ceil().max(1.0) as u64
        });
        let gcd = |mut a: u64, mut b: u64| {
            while b != 0 {
                (a, b) = (b, a % b);
            }
            a
        };
        let n = match (taken.map(|n| n.max(1)), thumbs) {
            (Some(a), Some(b)) => gcd(a, b),
            (Some(a), None) | (None, Some(a)) => a,
            (None, None) => return Demand::Off,
        };
        if n == 1 {
            Demand::Full
        } else {
            Demand::Every(n)
        }
    }

    fn stride(self) -> Option<u64> {
        match self {
            Demand::Full => Some(1),
            Demand::Every(n) => Some(n),
            Demand::Off => None,
        }
    }
}

/// The renderer of `cfg`'s rig, arena and effects, seeded from the arena's seed, and its
/// cameras (in the rig's order).
pub fn renderer(cfg: &Config) -> Result<(Renderer, Vec<RenderCamera>)> {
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
    let renderer = Renderer::new(
        cams.clone(),
        look,
        cfg.render.effects(),
        cfg.render.lighting(),
        cfg.arena.seed,
    )
    .context("cannot start the camera renderer")?;
    Ok((renderer, cams))
}

/// The rig in simulation.
pub struct SimCameras {
    renderer: Renderer,
    topics: Vec<ImageTopic>,
    /// Frame period per camera `[ns]`.
    period_ns: Vec<f64>,
    /// Which of its frames each camera renders.
    demand: Vec<Demand>,
    /// Index of the next frame to render per camera.
    next: Vec<u64>,
    headers: Vec<FrameHeader>,
    /// Mount and exposure time `[s]` per camera.
    mounts: Vec<(camera::Mount, f64)>,
    /// Frames rendered per camera.
    pub frames: Vec<u64>,
}

impl SimCameras {
    /// Opens the renderer for the configured rig (a clear error when there is no adapter);
    /// `demand` gives each camera's [`Demand`] from its name and topic (ignored when
    /// `[render] rates = "configured"`).
    pub fn new(
        cfg: &Config,
        demand: impl Fn(&str, &'static msgs::TopicInfo) -> Demand,
    ) -> Result<SimCameras> {
        let (renderer, cams) = renderer(cfg)?;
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
            headers.push(camera_io::frame_header(
                c.model.id,
                &k,
                c.pixel_format,
                c.exposure,
            ));
        }
        let n = cams.len();
        let demand: Vec<Demand> = cams
            .iter()
            .zip(&topics)
            .map(|(c, t)| {
                if cfg.render.rates == "configured" {
                    Demand::Full
                } else {
                    demand(&c.model.name, t.info)
                }
            })
            .collect();
        for (c, d) in cams.iter().zip(&demand) {
            tracing::info!(camera = %c.model.name, ?d, "camera frames rendered");
        }
        Ok(SimCameras {
            renderer,
            topics,
            demand,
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

    /// The time of frame `k` of camera `i`: the middle of its exposure `[ns]`.
    fn frame_ns(&self, i: usize, k: u64) -> u64 {
        (k as f64 * self.period_ns[i]).round() as u64
    }

    /// Renders the frames due at tick time `t` `[ns]` (frame k of a camera is due at the first
    /// tick at or after its time k / rate, is rendered as the world was at that time and is
    /// stamped with it) and publishes them. Does nothing without a drone.
    pub fn tick(&mut self, t: u64, arena: &Arena, outbox: &mut Outbox) -> Result<()> {
        let due: Vec<usize> = (0..self.topics.len())
            .filter(|&i| self.demand[i] != Demand::Off && t >= self.frame_ns(i, self.next[i]))
            .collect();
        if due.is_empty() {
            return Ok(());
        }
        let Some(d) = arena.drone_truth() else {
            return Ok(());
        };
        let truth = arena.truth();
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
        // The body `dt` from the tick (constant velocity and body rate) `[s]`.
        let pose_at = |mount: &camera::Mount, dt: f64| -> CameraPose {
            let qd = q * UnitQuaternion::from_scaled_axis(w * dt);
            world_from_camera(p + v * dt, qd, mount)
        };
        // One render call per distinct frame time (the 30 Hz frames fall on 150 Hz ones).
        let mut times: Vec<u64> = due
            .iter()
            .map(|&i| self.frame_ns(i, self.next[i]))
            .collect();
        times.sort_unstable();
        times.dedup();
        for &stamp in &times {
            let dt = -((t - stamp) as f64) * 1e-9;
            let scene = Scene::from_truth_at(&truth, dt);
            let group: Vec<usize> = due
                .iter()
                .copied()
                .filter(|&i| self.frame_ns(i, self.next[i]) == stamp)
                .collect();
            let reqs: Vec<Request> = group
                .iter()
                .map(|&i| {
                    let (mount, exposure) = &self.mounts[i];
                    Request {
                        camera: i,
                        start: pose_at(mount, dt - 0.5 * exposure),
                        end: pose_at(mount, dt + 0.5 * exposure),
                        frame: self.next[i],
                    }
                })
                .collect();
            self.render_group(stamp, &scene, &reqs, outbox)?;
        }
        for &i in &due {
            self.frames[i] += 1;
            let stride = self.demand[i].stride().unwrap_or(1);
            // Skip frames a long tick stepped over (rate above the tick rate).
            while t >= self.frame_ns(i, self.next[i]) {
                self.next[i] += stride;
            }
        }
        Ok(())
    }

    fn render_group(
        &mut self,
        stamp: u64,
        scene: &Scene,
        reqs: &[Request],
        outbox: &mut Outbox,
    ) -> Result<()> {
        let mut failed = None;
        let (topics, headers) = (&self.topics, &self.headers);
        self.renderer.render(scene, reqs, false, |f| {
            if failed.is_some() {
                return;
            }
            let mut h = headers[f.camera];
            h.header.stamp_ns = stamp;
            if let Err(e) =
                outbox.publish_image(topics[f.camera], &h, |buf| buf.copy_from_slice(f.pixels))
            {
                failed = Some(e);
            }
        })?;
        if let Some(e) = failed {
            return Err(e.into());
        }
        Ok(())
    }
}
