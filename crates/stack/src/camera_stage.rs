//! The real cameras of `m7 fly` on the bus: every camera with a `[NAME.device]` table in
//! `cameras.toml`, through `camera_io::Source`, into the same `camera/*` topics (and frame
//! headers) the renderer fills in `m7 sim`, and each stream's health on `camera_status`.
//!
//! One stage serves every camera (a topic has one writer, and `camera_status` is one topic):
//! with one camera it waits on it (20 ms at most), with several it polls each without waiting
//! and sleeps 0.5 ms when none had a frame, so a frame waits at most that plus the conversion
//! of the others' frames in the same round. Pixels are converted straight into the loaned
//! shared-memory slice: one pass from the driver's buffer, no copy in between.

use crate::config::Config;
use anyhow::{Context, Result};
use bus::{Clock, Inbox, Outbox, Stage, StageError};
use camera_io::{Polled, Settings, Source};
use msgs::topics::{CAMERA_STATUS, CAMERAS};
use msgs::{ImageTopic, TopicInfo};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

struct Camera {
    source: Source,
    topic: ImageTopic,
    skipped: BTreeMap<String, u64>,
}

/// The stage.
pub struct CameraStage {
    cameras: Vec<Camera>,
    clock: Arc<dyn Clock>,
}

/// The settings of every camera of `cfg` with a `[NAME.device]` table, in rig order.
pub fn configured(cfg: &Config) -> Result<Vec<Settings>> {
    let mut out = Vec::new();
    for cam in &cfg.rig.cameras {
        let name = &cam.model.name;
        if let Some(dev) = cfg.cameras.get(name).and_then(|c| c.device.as_ref()) {
            out.push(
                Settings::new(cam, dev)
                    .with_context(|| format!("{}", cfg.dir.join("cameras.toml").display()))?,
            );
        }
    }
    Ok(out)
}

impl CameraStage {
    /// Opens every configured camera (`None`: no camera configured). A required camera that
    /// is absent, or any camera that refuses its settings, is an error naming it.
    pub fn new(cfg: &Config, clock: Arc<dyn Clock>) -> Result<Option<CameraStage>> {
        let settings = configured(cfg)?;
        if settings.is_empty() {
            return Ok(None);
        }
        let mut cameras = Vec::new();
        for s in settings {
            let topic = CAMERAS[s.camera_id as usize];
            let source = Source::open(s, clock.now_ns())?;
            tracing::info!(camera = %source.settings().name, "camera: {}", source.describe());
            cameras.push(Camera {
                source,
                topic,
                skipped: BTreeMap::new(),
            });
        }
        Ok(Some(CameraStage { cameras, clock }))
    }

    /// The cameras' names.
    pub fn names(&self) -> Vec<String> {
        self.cameras
            .iter()
            .map(|c| c.source.settings().name.clone())
            .collect()
    }
}

impl Stage for CameraStage {
    fn name(&self) -> String {
        "cameras".into()
    }

    fn inputs(&self) -> Vec<&'static TopicInfo> {
        Vec::new()
    }

    fn outputs(&self) -> Vec<&'static TopicInfo> {
        let mut v: Vec<_> = self.cameras.iter().map(|c| c.topic.info).collect();
        v.push(CAMERA_STATUS.info);
        v
    }

    fn deadline_ns(&self) -> Option<u64> {
        // Always due: the step itself waits on the devices.
        Some(0)
    }

    fn step(&mut self, _inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        let timeout = if self.cameras.len() == 1 {
            Duration::from_millis(20)
        } else {
            Duration::ZERO
        };
        let clock = self.clock.clone();
        let now = move || clock.now_ns();
        let mut any = false;
        for cam in &mut self.cameras {
            let mut failed = None;
            let topic = cam.topic;
            let polled = cam.source.poll(&now, timeout, &mut |h, fill| {
                if let Err(e) = out.publish_image(topic, h, |dst| fill(dst)) {
                    failed = Some(e);
                }
            });
            if let Some(e) = failed {
                return Err(e);
            }
            let name = &cam.source.settings().name;
            match &polled {
                Polled::Published { lost } => {
                    any = true;
                    if *lost > 0 {
                        tracing::debug!(camera = %name, "{lost} frames lost before this one");
                    }
                }
                Polled::Idle => {}
                Polled::Skipped(why) => {
                    any = true;
                    let n = cam.skipped.entry(why.clone()).or_default();
                    if *n == 0 {
                        tracing::warn!(camera = %name, "frame skipped: {why} (counted; logged once)");
                    }
                    *n += 1;
                }
                Polled::Stalled => {
                    tracing::warn!(camera = %name, "stream stalled: no frame for {} ms", cam.source.settings().stall_ns / 1_000_000)
                }
                Polled::Lost(why) => {
                    tracing::error!(camera = %name, "camera lost ({why}); reopening it once a second")
                }
                Polled::Reopened => {
                    tracing::info!(camera = %name, "camera reopened: {}", cam.source.describe())
                }
            }
            if let Some(st) = cam.source.status(now()) {
                out.publish(CAMERA_STATUS, &st)?;
            }
        }
        if !any && timeout.is_zero() {
            std::thread::sleep(Duration::from_micros(500));
        }
        Ok(())
    }

    fn finish(&mut self, out: &mut Outbox) -> Result<(), StageError> {
        // A last status with the final counts.
        let t = self.clock.now_ns();
        for cam in &mut self.cameras {
            let st = cam.source.final_status(t);
            out.publish(CAMERA_STATUS, &st)?;
        }
        Ok(())
    }

    fn report(&self) -> Value {
        let mut m = serde_json::Map::new();
        for cam in &self.cameras {
            let (frames, lost, incomplete, stalls, reconnects) = cam.source.counts();
            m.insert(
                cam.source.settings().name.clone(),
                json!({
                    "device": cam.source.describe(),
                    "frames": frames,
                    "lost": lost,
                    "incomplete": incomplete,
                    "stalls": stalls,
                    "reconnects": reconnects,
                    "clock_resets": cam.source.clock_resets(),
                    "skipped": cam.skipped,
                }),
            );
        }
        Value::Object(m)
    }
}
