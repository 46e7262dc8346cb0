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
    /// Yaw rate of the pose stream between its last two samples `[rad/s]`.
    yaw_rate: f64,
    /// Yaw the filter was carried by extrapolation (at `yaw_rate`, to a frame's stamp) since
    /// the last pose `[rad]`: the next pose's yaw change is applied less this, so no turn is
    /// lost or counted twice whichever of a frame and the pose of its time comes first.
    yaw_extrapolated: f64,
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
    /// Fixes the filter was re-acquired from (after `reacquire` agreeing outliers; published
    /// as valid).
    pub reacquired: u64,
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
            yaw_rate: 0.0,
            yaw_extrapolated: 0.0,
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
            (Some(f), Some(last)) if stamp_ns > last.stamp_ns => {
                // Position: by the last velocity over the time not yet predicted (a frame may
                // have carried the filter past this pose's stamp already). Yaw: the stream's
                // whole turn since the last pose, less what a frame's extrapolation applied.
                let span = (stamp_ns - last.stamp_ns) as f64 * 1e-9;
                let turn = wrap(crate::fit::yaw_of(&attitude) - crate::fit::yaw_of(&last.attitude));
                let dt = stamp_ns.saturating_sub(self.filter_ns) as f64 * 1e-9;
                f.predict(dt, [last.velocity.x, last.velocity.y], 0.0);
                f.turn(turn - self.yaw_extrapolated, span);
                self.yaw_extrapolated = 0.0;
                self.yaw_rate = turn / span;
                self.filter_ns = self.filter_ns.max(stamp_ns);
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
            // A tenth of a period of slack, at most 1 ms (frames at exactly the rate are
            // all taken; of a faster camera's, the first at least a period after the last).
            let period = (1e9 / self.rate) as u64;
            if stamp + (period / 10).min(1_000_000) < last + period {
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
            let turn = self.yaw_rate * dt;
            filter.turn(turn, 0.0);
            self.yaw_extrapolated += turn;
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
                Update::Reacquired => {
                    self.counts.reacquired += 1;
                    fill(&mut msg, &fix);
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

#[cfg(test)]
mod tests {
    use super::*;
    use camera::{Intrinsics, Mount};

    fn pipeline(rate: f64) -> GridPipeline {
        let cam = CameraModel {
            name: "down".into(),
            id: msgs::camera_id::DOWN,
            intrinsics: Intrinsics {
                width: 64,
                height: 48,
                fx: 36.0,
                fy: 36.0,
                cx: 31.5,
                cy: 23.5,
                distortion: [0.0; 5],
            },
            mount: Mount::from_yaw_pitch(Vector3::new(0.0, 0.0, -0.12), 0.0, 90f64.to_radians()),
        };
        GridPipeline::new(cam, GridConfig::default(), FilterConfig::default(), rate).unwrap()
    }

    fn frame(t: u64) -> msgs::FrameHeader {
        msgs::FrameHeader {
            header: msgs::Header {
                stamp_ns: t,
                ..Default::default()
            },
            camera_id: msgs::camera_id::DOWN,
            width: 64,
            height: 48,
            stride: 64,
            pixel_format: msgs::pixel_format::MONO8,
            ..Default::default()
        }
    }

    /// A pose stream turning at `rate` `[rad/s]` and moving east at 1 m/s, 150 Hz, with a
    /// (blank: no fix) frame at every pose's stamp, taken before or after that pose.
    fn spin(frame_first: bool, rate: f64) -> (GridPipeline, f64, f64) {
        let mut g = pipeline(10.0);
        let px = vec![128u8; 64 * 48];
        let (mut yaw, mut x) = (0.0, 5.0);
        for k in 0..300u64 {
            let t = k * 1_000_000_000 / 150;
            yaw = rate * t as f64 * 1e-9;
            x = 5.0 + t as f64 * 1e-9;
            let att = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
            let v = Vector3::new(1.0, 0.0, 0.0);
            if frame_first {
                g.on_frame(&frame(t), &px);
                g.on_pose(t, Vector3::new(x, 5.0, 2.0), att, v);
            } else {
                g.on_pose(t, Vector3::new(x, 5.0, 2.0), att, v);
                g.on_frame(&frame(t), &px);
            }
        }
        (g, wrap(yaw), x)
    }

    #[test]
    fn the_filter_turns_with_the_pose_stream_whatever_comes_first() {
        // 2 s at 0.8 rad/s: before the fix, a frame taken before the pose of its stamp lost
        // that pose's turn (one 150 Hz step per frame taken: 4.5° over these 2 s).
        for first in [true, false] {
            let (g, yaw, x) = spin(first, 0.8);
            let (s, _) = g.fused().unwrap();
            assert!(
                wrap(s[2] - yaw).abs() < 1e-9,
                "frame first {first}: filter yaw {} vs the stream's {yaw}",
                s[2]
            );
            // Position integrates the last velocity: exact for a constant one.
            assert!(
                (s[0] - x).abs() < 1e-9,
                "frame first {first}: x {} vs {x}",
                s[0]
            );
            // No fix from a blank frame: every taken frame has a reason, none fused.
            assert_eq!(g.counts().fused, 0);
        }
    }

    #[test]
    fn frames_are_taken_at_the_rate_not_twice_it() {
        // 150 Hz frames for 2 s at rate 10: one every 15 frames (before the fix, half a
        // period of slack took one every 8, 19 a second).
        let (g, _, _) = spin(false, 0.0);
        assert_eq!(g.counts().frames, 20);
        assert_eq!(g.counts().rate_skipped, 280);
    }
}
