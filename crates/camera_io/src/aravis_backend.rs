//! GenICam cameras (USB3 Vision, GigE Vision) through Aravis 0.8.
//!
//! Opening: `arv_camera_new` on the configured id, which Aravis matches against its device
//! ids (`Vendor-Model-Serial`), physical ids, serial numbers and, for GigE Vision, IP
//! addresses; then pixel format, region (the topic's size, centred on the sensor), frame rate
//! (free-running) or trigger source, exposure and gain as configured, each read back and a
//! difference reported as an error naming the camera. Streaming: `buffers` buffers of the
//! camera's payload size cycle through Aravis's stream thread; a popped buffer is handed over
//! borrowed and pushed back at once. The device's control-lost signal marks it gone.

use crate::format::RawImage;
use crate::{Attached, CameraIoError, Driver, Frame, Got, IdWrap, Settings};
use aravis::glib;
use aravis::prelude::*;
use aravis::{Auto, BufferStatus, Camera, Stream};
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Aravis's device list is global state: one caller at a time.
static LIST_LOCK: Mutex<()> = Mutex::new(());

/// A camera open and acquiring.
pub struct AravisDriver {
    camera: Camera,
    stream: Stream,
    lost: Arc<AtomicBool>,
    width: usize,
    height: usize,
    wire: crate::SourceFormat,
    describe: String,
    gev: bool,
    pixel: aravis::PixelFormat,
    acquiring: bool,
}

fn is_address(id: &str) -> bool {
    id.parse::<std::net::Ipv4Addr>().is_ok()
}

impl AravisDriver {
    /// Opens and configures the camera of `s` and starts acquiring.
    pub fn open(s: &Settings) -> Result<AravisDriver, CameraIoError> {
        let dev_err = |what: String| s.device_error(what);
        let camera = {
            let _g = LIST_LOCK.lock().unwrap_or_else(|e| e.into_inner());
            Camera::new(Some(&s.id)).map_err(|e| CameraIoError::Absent {
                camera: s.name.clone(),
                backend: "aravis",
                id: s.id.clone(),
                detail: if is_address(&s.id) {
                    format!("{e}; nothing answers GigE Vision at {}", s.id)
                } else {
                    e.to_string()
                },
            })?
        };
        let field = |what: &str, e: glib::Error| dev_err(format!("{what}: {e}"));
        camera
            .set_pixel_format_from_string(s.wire.genicam())
            .map_err(|e| {
                let have = camera
                    .dup_available_pixel_formats_as_strings()
                    .map(|v| {
                        v.iter()
                            .map(|g| g.to_string())
                            .collect::<Vec<_>>()
                            .join(", ")
                    })
                    .unwrap_or_default();
                s.mismatch(
                    format!("no {} ({e}; it offers {have})", s.wire.genicam()),
                    format!("pixel_format = {:?}", s.wire.genicam()),
                )
            })?;
        // The format on the wire, as the camera reports it: frames in any other are skipped.
        let pixel = camera.pixel_format().map_err(|e| field("PixelFormat", e))?;
        let (w, h) = (s.header.width as i32, s.header.height as i32);
        let (sw, sh) = camera
            .sensor_size()
            .map_err(|e| field("SensorWidth/Height", e))?;
        if sw < w || sh < h {
            return Err(s.mismatch(format!("a {sw}x{sh} sensor"), format!("{w}x{h}")));
        }
        let (xi, yi) = (
            camera.x_offset_increment().unwrap_or(1).max(1),
            camera.y_offset_increment().unwrap_or(1).max(1),
        );
        let (x0, y0) = (((sw - w) / 2) / xi * xi, ((sh - h) / 2) / yi * yi);
        camera
            .set_region(x0, y0, w, h)
            .map_err(|e| field("region", e))?;
        let (_, _, rw, rh) = camera.region().map_err(|e| field("region", e))?;
        if (rw, rh) != (w, h) {
            return Err(s.mismatch(format!("{rw}x{rh}"), format!("{w}x{h}")));
        }
        if s.trigger.is_empty() {
            let _ = camera.clear_triggers();
            camera
                .set_frame_rate(s.rate)
                .map_err(|e| field("AcquisitionFrameRate", e))?;
            let got = camera
                .frame_rate()
                .map_err(|e| field("AcquisitionFrameRate", e))?;
            if (got - s.rate).abs() > 0.01 * s.rate {
                return Err(s.mismatch(format!("{got:.2} frames/s"), format!("rate = {}", s.rate)));
            }
        } else {
            camera
                .set_trigger(&s.trigger)
                .map_err(|e| field(&format!("trigger source {:?}", s.trigger), e))?;
        }
        if camera.is_exposure_time_available().unwrap_or(false) {
            if s.auto_exposure {
                camera
                    .set_exposure_time_auto(Auto::Continuous)
                    .map_err(|e| field("ExposureAuto", e))?;
            } else {
                let _ = camera.set_exposure_time_auto(Auto::Off);
                camera
                    .set_exposure_time(s.exposure_us())
                    .map_err(|e| field("ExposureTime", e))?;
            }
        } else if !s.auto_exposure {
            return Err(dev_err(
                "it has no ExposureTime to fix the exposure at".into(),
            ));
        }
        match s.gain {
            Some(g) => {
                if camera.is_gain_auto_available().unwrap_or(false) {
                    let _ = camera.set_gain_auto(Auto::Off);
                }
                camera.set_gain(g).map_err(|e| field("Gain", e))?
            }
            None => {
                if camera.is_gain_auto_available().unwrap_or(false) {
                    camera
                        .set_gain_auto(Auto::Continuous)
                        .map_err(|e| field("GainAuto", e))?;
                }
            }
        }
        let stream = camera.create_stream().map_err(|e| field("stream", e))?;
        let payload = camera.payload().map_err(|e| field("PayloadSize", e))? as usize;
        for _ in 0..s.buffers {
            stream.push_buffer(aravis::Buffer::new_allocate(payload));
        }
        let lost = Arc::new(AtomicBool::new(false));
        if let Some(device) = camera.device() {
            let flag = lost.clone();
            device.connect_control_lost(move |_| flag.store(true, Ordering::SeqCst));
        }
        // Acquisition starts at the first wait for a frame ([`Driver::next`]), so that frames
        // do not pile up in the buffers while the rest of the stack starts (a burst the topic's
        // subscribers, four frames deep, would lose).
        let text =
            |r: Result<glib::GString, glib::Error>| r.map(|g| g.to_string()).unwrap_or_default();
        let describe = format!(
            "{} {} serial {} ({}, {}x{} {} at {} frames/s{})",
            text(camera.vendor_name()),
            text(camera.model_name()),
            text(camera.device_serial_number()),
            text(camera.device_id()),
            w,
            h,
            s.wire.genicam(),
            s.rate,
            if s.trigger.is_empty() {
                String::new()
            } else {
                format!(", triggered by {}", s.trigger)
            }
        );
        Ok(AravisDriver {
            gev: camera.is_gv_device(),
            pixel,
            acquiring: false,
            camera,
            stream,
            lost,
            width: w as usize,
            height: h as usize,
            wire: s.wire,
            describe,
        })
    }
}

impl Drop for AravisDriver {
    fn drop(&mut self) {
        if self.acquiring {
            let _ = self.camera.stop_acquisition();
        }
    }
}

impl Driver for AravisDriver {
    fn id_wrap(&self) -> IdWrap {
        if self.gev { IdWrap::Gev16 } else { IdWrap::U64 }
    }

    fn next(&mut self, timeout: Duration, on_frame: &mut dyn FnMut(&Frame<'_>)) -> Got {
        if self.lost.load(Ordering::SeqCst) {
            return Got::Lost("Aravis lost control of the device".into());
        }
        if !self.acquiring {
            if let Err(e) = self.camera.start_acquisition() {
                return Got::Lost(format!("AcquisitionStart: {e}"));
            }
            self.acquiring = true;
        }
        let popped = if timeout.is_zero() {
            self.stream.try_pop_buffer()
        } else {
            self.stream.timeout_pop_buffer(timeout.as_micros() as u64)
        };
        let Some(buf) = popped else {
            return if self.lost.load(Ordering::SeqCst) {
                Got::Lost("Aravis lost control of the device".into())
            } else {
                Got::Timeout
            };
        };
        let id = Some(buf.frame_id());
        let got = match buf.status() {
            BufferStatus::Success if buf.image_pixel_format() != self.pixel => Got::Incomplete(
                id,
                format!(
                    "a frame in pixel format {:#010x}, not the configured {} ({:#010x})",
                    buf.image_pixel_format().raw(),
                    self.wire.genicam(),
                    self.pixel.raw()
                ),
            ),
            BufferStatus::Success => {
                let (ptr, len) = buf.data();
                let (bw, bh) = (
                    buf.image_width().max(0) as usize,
                    buf.image_height().max(0) as usize,
                );
                if ptr.is_null() {
                    Got::Incomplete(id, "a buffer without data".into())
                } else {
                    // SAFETY: Aravis owns the buffer's memory; it stays valid and unwritten
                    // while the buffer is out of the stream (until the push below).
                    let data = unsafe { std::slice::from_raw_parts(ptr as *const u8, len) };
                    let (padding_x, _) = buf.image_padding();
                    let image = RawImage {
                        data,
                        width: if bw > 0 { bw } else { self.width },
                        height: if bh > 0 { bh } else { self.height },
                        stride: self.wire.row_bytes(if bw > 0 { bw } else { self.width })
                            + padding_x.max(0) as usize,
                        format: self.wire,
                    };
                    let ts = buf.timestamp();
                    let sys = buf.system_timestamp();
                    on_frame(&Frame {
                        image,
                        id,
                        device_ns: (ts > 0).then_some(ts),
                        arrival_realtime_ns: (sys > 0).then_some(sys),
                    });
                    Got::Frame
                }
            }
            other => Got::Incomplete(id, format!("buffer status {other:?}")),
        };
        self.stream.push_buffer(buf);
        got
    }

    fn describe(&self) -> String {
        self.describe.clone()
    }
}

/// The GenICam devices Aravis sees (USB3 Vision; GigE Vision by broadcast discovery on every
/// interface, the loopback included).
pub fn list() -> Vec<Attached> {
    let _g = LIST_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    // SAFETY: the lock above serialises this crate's use of Aravis's global device list.
    let devices = unsafe { aravis::get_device_list() };
    devices
        .into_iter()
        .map(|d| {
            let s = |c: &std::ffi::CString| c.to_string_lossy().into_owned();
            Attached {
                backend: "aravis",
                id: s(&d.id),
                detail: format!(
                    "{} {} ({}, {}{})",
                    s(&d.vendor),
                    s(&d.model),
                    s(&d.protocol),
                    s(&d.physical_id),
                    if d.address.as_bytes().is_empty() {
                        String::new()
                    } else {
                        format!(", {}", s(&d.address))
                    }
                ),
            }
        })
        .collect()
}
