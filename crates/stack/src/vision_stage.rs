//! The `vision` stage: `vision::pipeline::Vision` on the bus.
//!
//! Reads `vehicle_local_position` (the pose, carried to each frame's stamp) and the camera
//! topics of `vision.toml` (the colour cameras, and the stereo pair with `obstacles = true`);
//! publishes one `targets` message per stamp of colour frames (every camera of that stamp
//! together, even when nothing was seen: the tracker learns from empty frames too) and one
//! `obstacles` message per complete stereo pair. Skipped frames are counted in the report
//! with the last reason; the first bad frame (wrong size, stride, format or camera) is logged
//! as a warning.

use crate::config::Config;
use anyhow::{Context, Result};
use bus::{Inbox, Outbox, Stage, StageError};
use msgs::TopicInfo;
use msgs::topics::*;
use serde_json::{Value, json};
use vision::cluster::Pole;
use vision::pipeline::{BodyPose, Output, Vision, merge_poles, obstacles_message, targets_message};

/// Poles from two sources of one stamp closer than this are one pole `[m]`.
pub const POLE_MERGE_RADIUS: f64 = 0.5;

/// What the frames of one stamp found.
struct Cycle {
    stamp: u64,
    /// The vehicle's position then, world ENU `[m]` (poles sorted by distance from it).
    from: [f64; 2],
    colour: bool,
    stereo: bool,
    plates: Vec<(u32, Plate)>,
    poles: Vec<Pole>,
}

impl Cycle {
    fn new(stamp: u64, from: [f64; 2]) -> Self {
        Cycle {
            stamp,
            from,
            colour: false,
            stereo: false,
            plates: Vec::new(),
            poles: Vec::new(),
        }
    }
}
use vision::plates::Plate;

/// The stage.
pub struct VisionStage {
    core: Vision,
    inputs: Vec<&'static TopicInfo>,
    merge_radius: f64,
    published: [u64; 2],
    warned: bool,
}

impl VisionStage {
    /// The pipeline for the configured cameras.
    pub fn new(cfg: &Config) -> Result<VisionStage> {
        let v = &cfg.vision;
        let colour: Vec<camera::CameraModel> = v
            .cameras
            .iter()
            .filter_map(|n| cfg.rig.get(n).map(|c| c.model.clone()))
            .collect();
        let stereo = if v.obstacles {
            match (cfg.rig.get("stereo_left"), cfg.rig.get("stereo_right")) {
                (Some(l), Some(r)) => Some((l.model.clone(), r.model.clone())),
                _ => anyhow::bail!(
                    "vision.obstacles needs stereo_left and stereo_right in cameras.toml"
                ),
            }
        } else {
            None
        };
        let core = Vision::new(colour, stereo, v.pipeline()).context("vision.toml")?;
        let mut inputs = vec![VEHICLE_LOCAL_POSITION.info];
        for id in core.camera_ids() {
            if let Some(t) = CAMERAS.get(id as usize) {
                inputs.push(t.info);
            }
        }
        Ok(VisionStage {
            core,
            inputs,
            merge_radius: v.merge_radius,
            published: [0; 2],
            warned: false,
        })
    }

    /// The pipeline (tests, tools).
    pub fn core(&self) -> &Vision {
        &self.core
    }
}

impl Stage for VisionStage {
    fn name(&self) -> String {
        "vision".into()
    }

    fn inputs(&self) -> Vec<&'static TopicInfo> {
        self.inputs.clone()
    }

    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![TARGETS.info, OBSTACLES.info]
    }

    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        // Colour frames of one stamp make one `targets` message (the inbox is in stamp order),
        // and with the stereo pair's poles of that stamp one `obstacles` message.
        let mut cycle: Option<Cycle> = None;
        let oblique = self.core.config().oblique.enabled;
        let flush = |cycle: &mut Option<Cycle>,
                     out: &mut Outbox,
                     published: &mut [u64; 2],
                     merge: f64|
         -> Result<(), StageError> {
            if let Some(c) = cycle.take() {
                if c.colour {
                    out.publish(TARGETS, &targets_message(c.stamp, &c.plates, merge))?;
                    published[0] += 1;
                }
                if c.stereo || (c.colour && oblique) {
                    let poles = merge_poles(c.poles, POLE_MERGE_RADIUS, c.from);
                    out.publish(OBSTACLES, &obstacles_message(c.stamp, &poles))?;
                    published[1] += 1;
                }
            }
            Ok(())
        };
        for r in inbox.iter() {
            if let Some(p) = r.get(VEHICLE_LOCAL_POSITION) {
                if let Some(pose) = BodyPose::from_arrays(
                    p.header.stamp_ns,
                    p.position,
                    p.orientation,
                    p.velocity,
                    p.angular_velocity,
                ) {
                    self.core.on_pose(pose);
                }
                continue;
            }
            let Some((header, pixels)) = r.image() else {
                continue;
            };
            let stamp = header.header.stamp_ns;
            // A frame before the first pose is expected at start; bad frames are not.
            let faults = |s: vision::pipeline::Skipped| s.bad_frame + s.unknown_camera;
            let before = faults(self.core.skipped());
            match self.core.on_frame(header, pixels) {
                Some(out_frame @ (Output::Colour { .. } | Output::Poles(_))) => {
                    if cycle.as_ref().is_some_and(|c| c.stamp != stamp) {
                        flush(&mut cycle, out, &mut self.published, self.merge_radius)?;
                    }
                    let from = self.core.position().unwrap_or([0.0; 2]);
                    let c = cycle.get_or_insert_with(|| Cycle::new(stamp, from));
                    match out_frame {
                        Output::Colour { plates, poles } => {
                            c.colour = true;
                            c.plates
                                .extend(plates.into_iter().map(|p| (header.camera_id, p)));
                            c.poles.extend(poles);
                        }
                        Output::Poles(poles) => {
                            c.stereo = true;
                            c.poles.extend(poles);
                        }
                        Output::Waiting => {}
                    }
                }
                Some(Output::Waiting) => {}
                None => {
                    if !self.warned && faults(self.core.skipped()) != before {
                        self.warned = true;
                        tracing::warn!(
                            camera = header.camera_id,
                            "vision skipped a frame: {}",
                            self.core
                                .last_error()
                                .unwrap_or("no pose estimate near its stamp")
                        );
                    }
                }
            }
        }
        flush(&mut cycle, out, &mut self.published, self.merge_radius)
    }

    fn report(&self) -> Value {
        let s = self.core.skipped();
        let r = self.core.plate_rejects();
        let (processed, found) = self.core.counts();
        json!({
            "colour_frames": processed[0],
            "stereo_pairs": processed[1],
            "plates": found[0],
            "poles": found[1],
            "targets_messages": self.published[0],
            "obstacles_messages": self.published[1],
            "skipped": {
                "bad_frame": s.bad_frame,
                "no_pose": s.no_pose,
                "unknown_camera": s.unknown_camera,
                "unpaired": s.unpaired,
                "rate": s.rate,
                "last_reason": self.core.last_error(),
            },
            "plate_rejects": {
                "small": r.small,
                "no_ground": r.no_ground,
                "range": r.range,
                "too_large": r.too_large,
                "too_small": r.too_small,
                "shape": r.shape,
                "duplicate": r.duplicate,
            },
        })
    }
}
