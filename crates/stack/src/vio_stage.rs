//! The `vio` stage: `vio::VioPipeline` on the bus.
//!
//! Reads `imu`, `range`, `camera/down` (every frame, 150 Hz) and `grid_fix`; publishes one
//! `odometry` per frame once initialised (world ENU, the grid's offset applied), which
//! `mavlink_link` forwards to the autopilot's EKF2 as external vision. Within a step the IMU
//! samples are queued first, then the rangefinder readings and frames are taken in stamp
//! order, then the grid fixes (which refer to frames already taken). The launch pose is the
//! configured launch square's centre (`arena.launch_corner`), yaw 0 (east), as the rules fix.

use crate::config::Config;
use anyhow::{Context, Result};
use bus::{Inbox, Outbox, Stage, StageError};
use msgs::TopicInfo;
use msgs::topics::*;
use nalgebra::Vector3;
use serde_json::{Value, json};
use vio::VioPipeline;
use vio::pipeline::LaunchPose;

/// The stage.
pub struct VioStage {
    core: VioPipeline,
    warned: bool,
}

impl VioStage {
    /// The pipeline for the rig's `down` camera, starting on the launch pad.
    pub fn new(cfg: &Config) -> Result<VioStage> {
        let cam = cfg
            .rig
            .get("down")
            .context("vio needs the down camera in cameras.toml")?;
        let [x, y] = cfg.arena.launch_position();
        let launch = LaunchPose {
            position: Vector3::new(x, y, 0.0),
            yaw: 0.0,
        };
        let core =
            VioPipeline::new(cam.model.clone(), cfg.vio.pipeline, launch).context("vio.toml")?;
        Ok(VioStage {
            core,
            warned: false,
        })
    }

    /// The pipeline (tests, tools).
    pub fn core(&self) -> &VioPipeline {
        &self.core
    }
}

impl Stage for VioStage {
    fn name(&self) -> String {
        "vio".into()
    }

    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![IMU.info, RANGE.info, CAMERA_DOWN.info, GRID_FIX.info]
    }

    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![ODOMETRY.info]
    }

    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        // 0: range, 1: frame (stamp order), then the grid fixes.
        let mut events = Vec::new();
        let mut fixes = Vec::new();
        for (i, r) in inbox.iter().enumerate() {
            if let Some(m) = r.get(IMU) {
                self.core.on_imu(&m);
            } else if let Some(m) = r.get(RANGE) {
                events.push((m.header.stamp_ns, 0u8, i));
            } else if let Some(m) = r.get(GRID_FIX) {
                fixes.push(m);
            } else if let Some((h, _)) = r.image() {
                events.push((h.header.stamp_ns, 1u8, i));
            }
        }
        events.sort();
        let all: Vec<_> = inbox.iter().collect();
        for (_, kind, i) in events {
            let r = &all[i];
            if kind == 0 {
                if let Some(m) = r.get(RANGE) {
                    self.core.on_range(&m);
                }
                continue;
            }
            let Some((header, pixels)) = r.image() else {
                continue;
            };
            let rejected = self.core.counts().frames_rejected;
            if let Some(o) = self.core.on_frame(header, pixels) {
                out.publish(ODOMETRY, &o)?;
            } else if self.core.counts().frames_rejected > rejected
                && !self.warned
                && self.core.filter().is_some()
            {
                self.warned = true;
                tracing::warn!(
                    camera = header.camera_id,
                    why = self.core.last_error().unwrap_or(""),
                    "vio skipped a bad frame"
                );
            }
        }
        for f in fixes {
            self.core.on_grid_fix(&f);
        }
        Ok(())
    }

    fn report(&self) -> Value {
        json!({
            "pipeline": self.core.counts(),
            "features": self.core.features(),
        })
    }
}
