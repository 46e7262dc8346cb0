//! What the stage runs: the vehicle's pose stream, the rangefinder and the `down` frames in,
//! `grid_fix` out, with the filter between (predicted by the pose stream's velocity and yaw
//! changes, corrected by the fixes, choosing their cells).
//!
//! The prior of each frame is the filter's x, y and yaw, the pose stream's roll and pitch, and
//! the height from the rangefinder (along the body's down axis, levelled by the tilt) when a
//! reading is fresh, else the pose stream's height.

use crate::filter::{FilterConfig, GridFilter, Update};
use crate::fit::wrap;
use crate::{Fix, GridConfig, GridLocError, GridLocator, NoFix, Prior};
use camera::CameraModel;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// `grid_fix.reason` when the filter found the cell ambiguous.
pub const REASON_CELL_AMBIGUOUS: u32 = 9;
/// `grid_fix.reason` when the filter gated the fix out.
pub const REASON_OUTLIER: u32 = 10;
/// A rangefinder reading older than this is not used `[s]`.
const RANGE_MAX_AGE: f64 = 0.1;

/// The last pose of the stream.
#[derive(Debug, Clone, Copy)]
struct PoseSample {
    stamp_ns: u64,
    position: Vector3<f64>,
    attitude: UnitQuaternion<f64>,
    velocity: Vector3<f64>,
}

/// The pipeline.
#[derive(Debug, Clone)]
pub struct GridPipeline {
    locator: GridLocator,
    filter_cfg: FilterConfig,
    filter: Option<GridFilter>,
    /// Stamp the filter is predicted to `[ns]`.
    filter_ns: u64,
    pose: Option<PoseSample>,
    range: Option<(u64, f64)>,
    /// Frames per second taken (0: all) `[Hz]`.
    rate: f64,
    last_frame_ns: Option<u64>,
    /// Frames skipped by the rate, fixes fused, cells moved by the filter.
    counts: PipelineCounts,
    /// The last frame's reason for no fix, in words.
    last_error: Option<String>,
}

/// Counters of the pipeline.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct PipelineCounts {
    /// Frames taken.
    pub frames: u64,
    /// Frames left out by the rate.
    pub rate_skipped: u64,
    /// Fixes fused.
    pub fused: u64,
    /// Fused fixes the filter moved by whole cells.
    pub cell_moves: u64,
    /// Fixes held back as ambiguous in their cell.
    pub ambiguous: u64,
    /// Fixes gated out.
    pub outliers: u64,
}

impl GridPipeline {
    /// A pipeline for the `down` camera `camera`, taking `rate` frames per second (0: all).
    pub fn new(
        camera: CameraModel,
        locator: GridConfig,
        filter: FilterConfig,
        rate: f64,
    ) -> Result<GridPipeline, GridLocError> {
        if !(rate.is_finite() && rate >= 0.0) {
            return Err(GridLocError::Config(format!(
                "rate = {rate} must be >= 0 Hz"
            )));
        }
        Ok(GridPipeline {
            locator: GridLocator::new(camera, locator)?,
            filter_cfg: filter,
            filter: None,
            filter_ns: 0,
            pose: None,
            range: None,
            rate,
            last_frame_ns: None,
            counts: PipelineCounts::default(),
            last_error: None,
        })
    }

    /// The locator (its counters, its last points).
    pub fn locator(&self) -> &GridLocator {
        &self.locator
    }

    /// Why the last frame without a fix from the locator had none, in words.
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    /// The counters.
    pub fn counts(&self) -> PipelineCounts {
        self.counts
    }

    /// The filter's state (x, y `[m]`, yaw `[rad]`) and covariance, once it has started.
    pub fn fused(&self) -> Option<(Vector3<f64>, Matrix3<f64>)> {
        self.filter.as_ref().map(|f| (f.state(), f.covariance()))
    }

    /// A pose of the vehicle (position world ENU `[m]`, attitude body FLU → ENU, velocity
    /// world ENU `[m/s]`) at `stamp_ns`: the first starts the filter there (the launch pose is
    /// known); the next ones predict it. Non-finite poses are ignored.
    pub fn on_pose(
        &mut self,
        stamp_ns: u64,
        position: Vector3<f64>,
        attitude: UnitQuaternion<f64>,
        velocity: Vector3<f64>,
    ) {
        if !(position.iter().all(|v| v.is_finite())
            && velocity.iter().all(|v| v.is_finite())
            && attitude.coords.iter().all(|v| v.is_finite()))
        {
            return;
        }
        let sample = PoseSample {
            stamp_ns,
            position,
            attitude,
            velocity,
        };
        match (&mut self.filter, self.pose) {
            (None, _) => {
                let yaw = crate::fit::yaw_of(&attitude);
                self.filter = Some(GridFilter::new(
                    self.filter_cfg,
                    Vector3::new(position.x, position.y, yaw),
                    Vector3::new(0.02, 0.02, 0.5f64.to_radians()),
                ));
                self.filter_ns = stamp_ns;
            }
            (Some(f), Some(last)) if stamp_ns > self.filter_ns => {
                let dt = (stamp_ns - self.filter_ns) as f64 * 1e-9;
                let span = (stamp_ns.saturating_sub(last.stamp_ns)) as f64 * 1e-9;
                let rate = if span > 0.0 {
                    wrap(crate::fit::yaw_of(&attitude) - crate::fit::yaw_of(&last.attitude)) / span
                } else {
                    0.0
                };
                f.predict(dt, [last.velocity.x, last.velocity.y], rate);
                self.filter_ns = stamp_ns;
            }
            _ => {}
        }
        self.pose = Some(sample);
    }

    /// A rangefinder reading along the body's down axis `[m]` (NaN: nothing in range).
    pub fn on_range(&mut self, stamp_ns: u64, distance: f64) {
        self.range = distance.is_finite().then_some((stamp_ns, distance));
    }

    /// A `down` frame: `None` when the rate leaves it out, else the `grid_fix` message
    /// (valid or with its reason).
    pub fn on_frame(&mut self, header: &msgs::FrameHeader, pixels: &[u8]) -> Option<msgs::GridFix> {
        let stamp = header.header.stamp_ns;
        if self.rate > 0.0
            && let Some(last) = self.last_frame_ns
        {
            // Half a period of slack: frames at exactly the rate are all taken.
            let period = (1e9 / self.rate) as u64;
            if stamp < last + period - period / 2 {
                self.counts.rate_skipped += 1;
                return None;
            }
        }
        self.last_frame_ns = Some(stamp);
        self.counts.frames += 1;
        let mut msg = msgs::GridFix {
            header: msgs::Header {
                stamp_ns: stamp,
                ..Default::default()
            },
            position: [f32::NAN; 3],
            yaw: f32::NAN,
            covariance: [f32::NAN; 10],
            ..Default::default()
        };
        let (Some(pose), Some(filter)) = (self.pose, self.filter.as_mut()) else {
            msg.reason = NoFix::NoPrior.code();
            return Some(msg);
        };
        // The filter carried to the frame's stamp.
        if stamp > self.filter_ns {
            let dt = (stamp - self.filter_ns) as f64 * 1e-9;
            filter.predict(dt, [pose.velocity.x, pose.velocity.y], 0.0);
            self.filter_ns = stamp;
        }
        let s = filter.state();
        let (roll, pitch, _) = pose.attitude.euler_angles();
        let attitude = UnitQuaternion::from_euler_angles(roll, pitch, s[2]);
        let height = match self.range {
            Some((t, d)) if (stamp as f64 - t as f64).abs() * 1e-9 <= RANGE_MAX_AGE => {
                d * (roll.cos() * pitch.cos())
            }
            _ => pose.position.z,
        };
        let prior = Prior {
            position: Vector3::new(s[0], s[1], height),
            attitude,
        };
        match self.locator.locate(header, pixels, &prior) {
            Err(e) => {
                msg.reason = e.code();
                self.last_error = Some(format!(
                    "{e}; prior ({:.3}, {:.3}, {:.3}) yaw {:.3} rad",
                    prior.position.x, prior.position.y, prior.position.z, s[2]
                ));
            }
            Ok(mut fix) => match filter.update(&fix) {
                Update::Fused(cell) => {
                    self.counts.fused += 1;
                    if cell != [0, 0] {
                        self.counts.cell_moves += 1;
                    }
                    let sp = self.filter_cfg.spacing;
                    fix.position.x += cell[0] as f64 * sp;
                    fix.position.y += cell[1] as f64 * sp;
                    fill(&mut msg, &fix);
                }
                Update::Ambiguous(_) => {
                    self.counts.ambiguous += 1;
                    msg.reason = REASON_CELL_AMBIGUOUS;
                }
                Update::Outlier(_) => {
                    self.counts.outliers += 1;
                    msg.reason = REASON_OUTLIER;
                }
            },
        }
        Some(msg)
    }
}

/// A valid message of `fix`.
fn fill(msg: &mut msgs::GridFix, fix: &Fix) {
    msg.position = [
        fix.position.x as f32,
        fix.position.y as f32,
        fix.position.z as f32,
    ];
    msg.yaw = fix.yaw as f32;
    let mut k = 0;
    for i in 0..4 {
        for j in i..4 {
            msg.covariance[k] = fix.covariance[(i, j)] as f32;
            k += 1;
        }
    }
    msg.nodes_matched = (fix.points[0] + fix.points[1]) as u32;
    msg.residual_px = fix.residual_px as f32;
    msg.valid = 1;
    msg.reason = 0;
}
