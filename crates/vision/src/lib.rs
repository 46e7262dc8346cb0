//! # m7 vision
//!
//! Target plates from the colour cameras and obstacle poles from the stereo pair, as the
//! paper's sections F and G describe, finished: both red hue bands, stray pixels filtered by
//! the size and shape a plate has at the range the pose predicts, obstacle clusters published.
//!
//! Pure: frames (pixels plus [`msgs::FrameHeader`]) and the vehicle's pose in, detections out;
//! no threads, no IO. The stage around it is `stack::vision_stage`.
//!
//! - [`frame`]: a checked view of a frame (a wrong size, stride or format is an error).
//! - [`plates`]: colour classification, connected components, plate filters, world positions.
//! - [`stereo`]: rectification, block-matching disparity, the point cloud.
//! - [`cluster`]: ground removal, voxel grid, Euclidean clustering on a k-d tree → poles.
//! - [`oblique`]: poles in the oblique colour cameras (a dark body under a grey pole, scanned
//!   along the images of vertical lines).
//! - [`pipeline`]: pose and frames in, `targets` and `obstacles` out (what the stage runs).
//! - [`eval`]: scoring against the renderer's truth (`m7 eval vision`).
#![warn(missing_docs)]
// `!(a <= b)` is how NaN is turned away here (a NaN fails every comparison): deliberate.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod cluster;
pub mod eval;
pub mod frame;
pub mod oblique;
pub mod pipeline;
pub mod plates;
pub mod stereo;

pub use frame::Frame;

/// What can go wrong with a frame or a configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VisionError {
    /// The frame's pixel format is not the one this detector reads.
    #[error("pixel format {found} where {expected} was expected (1 = mono8, 2 = rgb8)")]
    Format {
        /// Found `msgs::pixel_format`.
        found: u32,
        /// Expected one.
        expected: u32,
    },
    /// The frame's size differs from the camera's calibration.
    #[error("frame is {}x{} px where the calibration is {}x{}", found.0, found.1, expected.0, expected.1)]
    Size {
        /// Found (width, height) `[px]`.
        found: (u32, u32),
        /// Calibrated (width, height) `[px]`.
        expected: (u32, u32),
    },
    /// The stride is smaller than a row.
    #[error("stride {stride} B is less than a row of {width} px x {bpp} B")]
    Stride {
        /// Stride `[B]`.
        stride: u32,
        /// Width `[px]`.
        width: u32,
        /// Bytes per pixel.
        bpp: usize,
    },
    /// Fewer bytes than the header describes.
    #[error("{found} B of pixels where the header needs {expected}")]
    Truncated {
        /// Bytes present.
        found: usize,
        /// Bytes needed.
        expected: usize,
    },
    /// A configuration value out of its range.
    #[error("vision config: {0}")]
    Config(String),
    /// A camera the detector was not built for.
    #[error("no calibration for camera id {0}")]
    UnknownCamera(u32),
}
