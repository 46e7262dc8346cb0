//! Video4Linux2 devices (UVC webcams, CSI cameras on Jetson-class boards) through the `v4l`
//! crate: memory-mapped streaming, the driver's own sequence numbers and timestamps
//! (`CLOCK_MONOTONIC` for UVC and most drivers; mapped like a camera clock).
//!
//! Opening: the device path must be a capture device that streams; the format (fourcc, size)
//! and the frame interval are requested and read back, and what the driver chose instead is an
//! error ([`negotiate`]); exposure (`V4L2_CID_EXPOSURE_AUTO`, `V4L2_CID_EXPOSURE_ABSOLUTE` in
//! 100 µs units) and gain (`V4L2_CID_GAIN`, the device's units) as configured.

use crate::format::{RawImage, SourceFormat};
use crate::{Attached, CameraIoError, Driver, Frame, Got, IdWrap, Settings};
use std::time::Duration;
use v4l::buffer::Type;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};

const CID_EXPOSURE_AUTO: u32 = 0x009a_0901;
const CID_EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
const CID_GAIN: u32 = 0x0098_0913;
/// `V4L2_EXPOSURE_MANUAL` and `V4L2_EXPOSURE_APERTURE_PRIORITY` (UVC's "auto").
const EXPOSURE_MANUAL: i64 = 1;
const EXPOSURE_APERTURE_PRIORITY: i64 = 3;

/// What the driver settled on for a requested format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Negotiated {
    /// Width `[px]`.
    pub width: u32,
    /// Height `[px]`.
    pub height: u32,
    /// Fourcc.
    pub fourcc: [u8; 4],
    /// Bytes per line `[B]`.
    pub stride: u32,
}

/// Checks what the driver chose (`VIDIOC_S_FMT` may change any field) against `s`; returns
/// the stride to read rows with.
pub fn negotiate(s: &Settings, got: Negotiated) -> Result<usize, CameraIoError> {
    let want = s.wire.fourcc();
    if got.fourcc != want {
        return Err(s.mismatch(
            format!("{:?}", String::from_utf8_lossy(&got.fourcc)),
            format!("pixel_format = {:?}", String::from_utf8_lossy(&want)),
        ));
    }
    if (got.width, got.height) != (s.header.width, s.header.height) {
        return Err(s.mismatch(
            format!("{}x{}", got.width, got.height),
            format!("{}x{}", s.header.width, s.header.height),
        ));
    }
    let row = s.wire.row_bytes(got.width as usize);
    Ok((got.stride as usize).max(row))
}

/// A V4L2 device open and streaming.
pub struct V4l2Driver {
    // Declared before the device: dropped first.
    stream: Option<Stream<'static>>,
    _device: Device,
    width: usize,
    height: usize,
    stride: usize,
    wire: SourceFormat,
    describe: String,
}

impl V4l2Driver {
    /// Opens and configures the device of `s`.
    pub fn open(s: &Settings) -> Result<V4l2Driver, CameraIoError> {
        let path = std::path::Path::new(&s.id);
        if !path.exists() {
            return Err(CameraIoError::Absent {
                camera: s.name.clone(),
                backend: "v4l2",
                id: s.id.clone(),
                detail: "no such device node".into(),
            });
        }
        let dev_err = |what: String| s.device_error(what);
        let device = Device::with_path(path).map_err(|e| dev_err(format!("cannot open: {e}")))?;
        let caps = device
            .query_caps()
            .map_err(|e| dev_err(format!("not a V4L2 device (VIDIOC_QUERYCAP: {e})")))?;
        use v4l::capability::Flags;
        if !caps.capabilities.contains(Flags::VIDEO_CAPTURE)
            || !caps.capabilities.contains(Flags::STREAMING)
        {
            return Err(dev_err(format!(
                "{} ({}) is not a single-plane capture device that streams (capabilities {:?})",
                caps.card, caps.driver, caps.capabilities
            )));
        }
        let mut fmt = device
            .format()
            .map_err(|e| dev_err(format!("VIDIOC_G_FMT: {e}")))?;
        fmt.width = s.header.width;
        fmt.height = s.header.height;
        fmt.fourcc = FourCC::new(&s.wire.fourcc());
        let fmt = device
            .set_format(&fmt)
            .map_err(|e| dev_err(format!("VIDIOC_S_FMT: {e}")))?;
        let stride = negotiate(
            s,
            Negotiated {
                width: fmt.width,
                height: fmt.height,
                fourcc: fmt.fourcc.repr,
                stride: fmt.stride,
            },
        )?;
        let params = v4l::video::capture::Parameters::new(v4l::Fraction::new(
            1000,
            (s.rate * 1000.0).round() as u32,
        ));
        let got = device
            .set_params(&params)
            .map_err(|e| dev_err(format!("VIDIOC_S_PARM: {e}")))?;
        let fps = got.interval.denominator as f64 / got.interval.numerator.max(1) as f64;
        if (fps - s.rate).abs() > 0.01 * s.rate {
            return Err(s.mismatch(format!("{fps:.2} frames/s"), format!("rate = {}", s.rate)));
        }
        let set = |id: u32, value: i64, what: &str| {
            device
                .set_control(v4l::Control {
                    id,
                    value: v4l::control::Value::Integer(value),
                })
                .map_err(|e| dev_err(format!("{what}: {e}")))
        };
        if s.auto_exposure {
            set(
                CID_EXPOSURE_AUTO,
                EXPOSURE_APERTURE_PRIORITY,
                "automatic exposure",
            )?;
        } else {
            set(CID_EXPOSURE_AUTO, EXPOSURE_MANUAL, "manual exposure")?;
            set(
                CID_EXPOSURE_ABSOLUTE,
                (s.exposure_us() / 100.0).round().max(1.0) as i64,
                "exposure (100 µs units)",
            )?;
        }
        if let Some(g) = s.gain {
            set(CID_GAIN, g.round() as i64, "gain")?;
        }
        let mut stream = Stream::with_buffers(&device, Type::VideoCapture, s.buffers)
            .map_err(|e| dev_err(format!("memory-mapped buffers: {e}")))?;
        stream.set_timeout(Duration::from_millis(50));
        Ok(V4l2Driver {
            stream: Some(stream),
            _device: device,
            width: s.header.width as usize,
            height: s.header.height as usize,
            stride,
            wire: s.wire,
            describe: format!(
                "{} ({}, {}, {}x{} {} at {fps:.1} frames/s)",
                caps.card,
                caps.driver,
                s.id,
                s.header.width,
                s.header.height,
                String::from_utf8_lossy(&s.wire.fourcc())
            ),
        })
    }
}

impl Drop for V4l2Driver {
    fn drop(&mut self) {
        // v4l's stream panics in its Drop when VIDIOC_STREAMOFF fails for any reason but a
        // vanished device; a camera that failed otherwise must not take the stack down with it.
        if let Some(stream) = self.stream.take() {
            let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || drop(stream)));
        }
    }
}

impl Driver for V4l2Driver {
    fn id_wrap(&self) -> IdWrap {
        IdWrap::U32
    }

    fn next(&mut self, timeout: Duration, on_frame: &mut dyn FnMut(&Frame<'_>)) -> Got {
        let Some(stream) = self.stream.as_mut() else {
            return Got::Lost("the stream is closed".into());
        };
        stream.set_timeout(timeout);
        match stream.next() {
            Ok((data, meta)) => {
                let id = Some(meta.sequence as u64);
                if meta.flags.contains(v4l::buffer::Flags::ERROR) {
                    return Got::Incomplete(id, "the driver flagged the buffer as corrupt".into());
                }
                let used = (meta.bytesused as usize).min(data.len());
                let ts = meta.timestamp;
                let device_ns = (ts.sec * 1_000_000_000 + ts.usec * 1000).max(0) as u64;
                on_frame(&Frame {
                    image: RawImage {
                        data: &data[..used],
                        width: self.width,
                        height: self.height,
                        stride: self.stride,
                        format: self.wire,
                    },
                    id,
                    device_ns: (device_ns > 0).then_some(device_ns),
                    arrival_realtime_ns: None,
                });
                Got::Frame
            }
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => Got::Timeout,
            Err(e) => Got::Lost(format!("VIDIOC_DQBUF: {e}")),
        }
    }

    fn describe(&self) -> String {
        self.describe.clone()
    }
}

/// The V4L2 capture devices under `/dev` (`video*` nodes that answer `VIDIOC_QUERYCAP` as
/// capture devices).
pub fn list() -> Result<Vec<Attached>, String> {
    let mut out = Vec::new();
    for node in v4l::context::enum_devices() {
        let path = node.path().display().to_string();
        let Ok(dev) = Device::with_path(node.path()) else {
            continue;
        };
        let Ok(caps) = dev.query_caps() else { continue };
        if !caps
            .capabilities
            .contains(v4l::capability::Flags::VIDEO_CAPTURE)
        {
            continue;
        }
        let formats = dev
            .enum_formats()
            .map(|f| {
                f.iter()
                    .map(|d| String::from_utf8_lossy(&d.fourcc.repr).into_owned())
                    .collect::<Vec<_>>()
                    .join(" ")
            })
            .unwrap_or_default();
        out.push(Attached {
            backend: "v4l2",
            id: path,
            detail: format!(
                "{} ({}, {}; formats {formats})",
                caps.card, caps.driver, caps.bus
            ),
        });
    }
    Ok(out)
}
