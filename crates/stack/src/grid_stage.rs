//! The `grid_loc` stage: `grid_loc::pipeline::GridPipeline` on the bus.
//!
//! Reads the pose stream predicting the filter: `odometry` (the VIO's) when the vio stage runs,
//! else `vehicle_local_position` (the autopilot's estimate), `range` (the height) and `camera/down` at
//! `grid_loc.rate`; publishes one `grid_fix` per frame taken, valid or with its reason. The
//! first bad frame is logged as a warning; every outcome is counted in the report.

use crate::config::Config;
use anyhow::{Context, Result};
use bus::{Inbox, Outbox, Stage, StageError};
use grid_loc::pipeline::GridPipeline;
use msgs::TopicInfo;
use msgs::topics::*;
use serde_json::{Value, json};

/// The stage.
pub struct GridStage {
    core: GridPipeline,
    warned: bool,
    /// The pose stream: `odometry` (the VIO's) when the vio stage runs, else
    /// `vehicle_local_position`.
    on_vio: bool,
}

impl GridStage {
    /// The pipeline for the rig's `down` camera.
    pub fn new(cfg: &Config) -> Result<GridStage> {
        let cam = cfg
            .rig
            .get("down")
            .context("grid_loc needs the down camera in cameras.toml")?;
        let g = &cfg.grid_loc;
        let core = GridPipeline::new(cam.model.clone(), g.locator, g.filter, g.rate)
            .context("grid_loc.toml")?;
        Ok(GridStage {
            core,
            warned: false,
            on_vio: cfg.vio.enabled,
        })
    }

    /// The pipeline (tests, tools).
    pub fn core(&self) -> &GridPipeline {
        &self.core
    }
}

impl Stage for GridStage {
    fn name(&self) -> String {
        "grid_loc".into()
    }

    fn inputs(&self) -> Vec<&'static TopicInfo> {
        let pose = if self.on_vio {
            ODOMETRY.info
        } else {
            VEHICLE_LOCAL_POSITION.info
        };
        vec![pose, RANGE.info, CAMERA_DOWN.info]
    }

    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![GRID_FIX.info]
    }

    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        for r in inbox.iter() {
            let pose = r
                .get(VEHICLE_LOCAL_POSITION)
                .map(|p| {
                    (
                        p.header.stamp_ns,
                        p.position,
                        p.orientation,
                        p.velocity,
                        p.angular_velocity,
                    )
                })
                .or_else(|| {
                    r.get(ODOMETRY).map(|p| {
                        (
                            p.header.stamp_ns,
                            p.position,
                            p.orientation,
                            p.velocity,
                            p.angular_velocity,
                        )
                    })
                });
            if let Some((stamp, position, orientation, velocity, rates)) = pose {
                // The one conversion from the message's arrays (non-finite poses dropped).
                if let Some(b) = vision::pipeline::BodyPose::from_arrays(
                    stamp,
                    position,
                    orientation,
                    velocity,
                    rates,
                ) {
                    self.core
                        .on_pose(b.stamp_ns, b.position, b.attitude, b.velocity);
                }
                continue;
            }
            if let Some(g) = r.get(RANGE) {
                self.core.on_range(g.header.stamp_ns, g.distance as f64);
                continue;
            }
            let Some((header, pixels)) = r.image() else {
                continue;
            };
            if let Some(fix) = self.core.on_frame(header, pixels) {
                // Reason 1: the frame could not be read (`NoFix::Frame`).
                if fix.reason == 1 && !self.warned {
                    self.warned = true;
                    tracing::warn!(camera = header.camera_id, "grid_loc skipped a bad frame");
                }
                out.publish(GRID_FIX, &fix)?;
            }
        }
        Ok(())
    }

    fn report(&self) -> Value {
        let c = self.core.locator().counts();
        let mut why = serde_json::Map::new();
        for (i, n) in grid_loc::NoFix::NAMES.iter().enumerate() {
            why.insert((*n).into(), json!(c[i + 1]));
        }
        json!({
            "pipeline": self.core.counts(),
            "located": c[0],
            "no_fix": why,
        })
    }
}
