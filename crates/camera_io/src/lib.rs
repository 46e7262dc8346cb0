//! Real cameras for `m7 fly`: the same `camera/*` topics the renderer fills in simulation,
//! from GenICam cameras (USB3 Vision, GigE Vision) through Aravis and from V4L2 devices.
//!
//! - [`format`]: wire formats and their conversion into the topics' `mono8` / `rgb8` (pure).
//! - [`stamp`]: each frame's stamp, the middle of its exposure, on the companion clock (pure).
//! - [`health`]: frames lost, skipped, stalls, reconnections; `camera_status` (pure).
//! - [`Source`]: one camera's stream: a [`Driver`] with the three above, reopening a device
//!   that went away. The `stack` crate's camera stage publishes what it yields.
//! - The drivers: `aravis` (feature `aravis`) and `v4l2` (feature `v4l2`); [`list`] shows what
//!   is attached to both.
//!
//! Configuration: `[NAME.device]` of `cameras.toml` ([`camera::config::DeviceFile`]), checked
//! by [`Settings::new`].

pub mod format;
pub mod health;
pub mod stamp;

#[cfg(feature = "aravis")]
pub mod aravis_backend;
#[cfg(feature = "v4l2")]
pub mod v4l2_backend;

use camera::RigCamera;
use camera::config::DeviceFile;
pub use format::{FormatError, RawImage, SourceFormat};
pub use health::{Health, IdWrap, Watch};
use msgs::{CameraStatus, FrameHeader, Header, camera_backend, camera_state};
pub use stamp::{StampMapper, StampMode};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use thiserror::Error;

/// Why a camera cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CameraIoError {
    /// A value of `[NAME.device]` is invalid.
    #[error("camera `{camera}`: cameras.toml [{camera}.device] {key} = {value}: {why}")]
    Config {
        /// Camera name.
        camera: String,
        /// The key.
        key: &'static str,
        /// Its value, as written.
        value: String,
        /// What is allowed.
        why: String,
    },
    /// The configured device is not attached.
    #[error(
        "camera `{camera}`: no {backend} device `{id}` is attached ({detail}); `m7 cameras list` shows what is, or set [{camera}.device] required = false to fly without it"
    )]
    Absent {
        /// Camera name.
        camera: String,
        /// Back end.
        backend: &'static str,
        /// The configured id.
        id: String,
        /// The driver's words.
        detail: String,
    },
    /// The device refused a setting or failed.
    #[error("camera `{camera}` ({backend} `{id}`): {what}")]
    Device {
        /// Camera name.
        camera: String,
        /// Back end.
        backend: &'static str,
        /// The configured id.
        id: String,
        /// What went wrong.
        what: String,
    },
    /// The device delivers something else than configured.
    #[error("camera `{camera}` ({backend} `{id}`) delivers {got}, cameras.toml asks for {want}")]
    Mismatch {
        /// Camera name.
        camera: String,
        /// Back end.
        backend: &'static str,
        /// The configured id.
        id: String,
        /// What it delivers.
        got: String,
        /// What was asked for.
        want: String,
    },
    /// The back end was left out of this build.
    #[error(
        "camera `{camera}`: this m7 was built without the `{backend}` back end (build with the `{backend}` feature of m7-camera-io)"
    )]
    NotBuilt {
        /// Camera name.
        camera: String,
        /// Back end.
        backend: &'static str,
    },
}

/// A camera back end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// GenICam through Aravis.
    Aravis,
    /// Video4Linux2.
    V4l2,
}

impl Backend {
    /// Its name in `cameras.toml`.
    pub fn name(self) -> &'static str {
        match self {
            Backend::Aravis => "aravis",
            Backend::V4l2 => "v4l2",
        }
    }

    /// Its code in `camera_status` ([`msgs::camera_backend`]).
    pub fn code(self) -> u8 {
        match self {
            Backend::Aravis => camera_backend::ARAVIS,
            Backend::V4l2 => camera_backend::V4L2,
        }
    }
}

/// One camera's checked settings: the topic's (size, rate, format, exposure, intrinsics) and
/// the device's (`[NAME.device]`).
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Camera name (`down`, `front`, ...).
    pub name: String,
    /// `msgs::camera_id`.
    pub camera_id: u32,
    /// Back end.
    pub backend: Backend,
    /// Device id (serial, Aravis id, IP address, or a V4L2 path).
    pub id: String,
    /// Format on the wire.
    pub wire: SourceFormat,
    /// The topic's header as the renderer fills it (stamp and seq left 0).
    pub header: FrameHeader,
    /// Frame rate `[Hz]`.
    pub rate: f64,
    /// Automatic exposure `[-]`.
    pub auto_exposure: bool,
    /// Fixed gain (`None`: automatic where available).
    pub gain: Option<f64>,
    /// Hardware trigger source; empty: free-running.
    pub trigger: String,
    /// Where stamps come from.
    pub stamps: StampMode,
    /// See [`camera::config::DeviceFile::latency`] `[ns]`.
    pub latency_ns: u64,
    /// Absence at start is an error.
    pub required: bool,
    /// Driver buffers `[-]`.
    pub buffers: u32,
    /// Stall timeout `[ns]`.
    pub stall_ns: u64,
}

impl Settings {
    /// Checks `dev` for the rig camera `cam`.
    pub fn new(cam: &RigCamera, dev: &DeviceFile) -> Result<Settings, CameraIoError> {
        let name = cam.model.name.clone();
        let bad = |key: &'static str, value: String, why: &str| CameraIoError::Config {
            camera: name.clone(),
            key,
            value,
            why: why.to_string(),
        };
        let backend = match dev.backend.as_str() {
            "aravis" => Backend::Aravis,
            "v4l2" => Backend::V4l2,
            other => {
                return Err(bad(
                    "backend",
                    format!("{other:?}"),
                    "one of \"aravis\", \"v4l2\"",
                ));
            }
        };
        if dev.id.trim().is_empty() {
            return Err(bad(
                "id",
                "\"\"".into(),
                match backend {
                    Backend::Aravis => {
                        "a serial number, an Aravis id or an IP address (`m7 cameras list`)"
                    }
                    Backend::V4l2 => "a device path such as /dev/video0 (`m7 cameras list`)",
                },
            ));
        }
        let wire = match backend {
            Backend::Aravis => SourceFormat::from_genicam(&dev.pixel_format),
            Backend::V4l2 => <&[u8; 4]>::try_from(dev.pixel_format.as_bytes())
                .ok()
                .and_then(SourceFormat::from_fourcc),
        }
        .ok_or_else(|| {
            let names: Vec<String> = format::ALL_FORMATS
                .iter()
                .map(|f| match backend {
                    Backend::Aravis => f.genicam().to_string(),
                    Backend::V4l2 => format!("{:?}", String::from_utf8_lossy(&f.fourcc())),
                })
                .collect();
            bad(
                "pixel_format",
                format!("{:?}", dev.pixel_format),
                &format!("one of {}", names.join(", ")),
            )
        })?;
        if !dev.trigger.is_empty() && backend == Backend::V4l2 {
            return Err(bad(
                "trigger",
                format!("{:?}", dev.trigger),
                "V4L2 devices have no trigger setting here: leave it empty",
            ));
        }
        let stamps = StampMode::parse(&dev.timestamps).ok_or_else(|| {
            bad(
                "timestamps",
                format!("{:?}", dev.timestamps),
                "\"device\" or \"arrival\"",
            )
        })?;
        if !(dev.latency.is_finite() && (0.0..=1000.0).contains(&dev.latency)) {
            return Err(bad("latency", dev.latency.to_string(), "0 ..= 1000 ms"));
        }
        if dev.gain.is_some_and(|g| !g.is_finite()) {
            return Err(bad(
                "gain",
                format!("{:?}", dev.gain),
                "a finite number, or absent for automatic gain",
            ));
        }
        if !(2..=64).contains(&dev.buffers) {
            return Err(bad("buffers", dev.buffers.to_string(), "2 ..= 64"));
        }
        let period_ms = 1e3 / cam.rate;
        if !(dev.stall_timeout.is_finite()
            && dev.stall_timeout >= 2.0 * period_ms
            && dev.stall_timeout <= 60_000.0)
        {
            return Err(bad(
                "stall_timeout",
                dev.stall_timeout.to_string(),
                &format!(
                    "at least two frame periods ({:.1} ms) and at most 60000 ms",
                    2.0 * period_ms
                ),
            ));
        }
        let k = &cam.model.intrinsics;
        format::destination_bpp(cam.pixel_format)
            .map_err(|e| bad("pixel_format", cam.pixel_format.to_string(), &e.to_string()))?;
        let header = frame_header(cam.model.id, k, cam.pixel_format, cam.exposure);
        Ok(Settings {
            name,
            camera_id: cam.model.id,
            backend,
            id: dev.id.trim().to_string(),
            wire,
            header,
            rate: cam.rate,
            auto_exposure: dev.auto_exposure,
            gain: dev.gain,
            trigger: dev.trigger.clone(),
            stamps,
            latency_ns: (dev.latency * 1e6).round() as u64,
            required: dev.required,
            buffers: dev.buffers,
            stall_ns: (dev.stall_timeout * 1e6).round() as u64,
        })
    }

    /// The configured exposure `[µs]`.
    pub fn exposure_us(&self) -> f64 {
        self.header.exposure_ns as f64 * 1e-3
    }

    fn device_error(&self, what: impl std::fmt::Display) -> CameraIoError {
        CameraIoError::Device {
            camera: self.name.clone(),
            backend: self.backend.name(),
            id: self.id.clone(),
            what: what.to_string(),
        }
    }

    fn mismatch(&self, got: impl Into<String>, want: impl Into<String>) -> CameraIoError {
        CameraIoError::Mismatch {
            camera: self.name.clone(),
            backend: self.backend.name(),
            id: self.id.clone(),
            got: got.into(),
            want: want.into(),
        }
    }
}

/// The header of camera `camera_id`'s frames (stamp and seq 0), as the renderer and the real
/// cameras both fill it: `intrinsics` (the renderer's, whose distortion is zero when it draws
/// none), packed rows of `pixel_format`, the exposure `[s]`.
pub fn frame_header(
    camera_id: u32,
    intrinsics: &camera::Intrinsics,
    pixel_format: u32,
    exposure_s: f64,
) -> FrameHeader {
    let bpp = if pixel_format == msgs::pixel_format::RGB8 {
        3
    } else {
        1
    };
    let k = intrinsics;
    FrameHeader {
        header: Header::default(),
        camera_id,
        width: k.width,
        height: k.height,
        stride: k.width * bpp,
        pixel_format,
        exposure_ns: (exposure_s * 1e9).round() as u32,
        fx: k.fx as f32,
        fy: k.fy as f32,
        cx: k.cx as f32,
        cy: k.cy as f32,
        distortion: k.distortion.map(|d| d as f32),
        reserved: 0,
    }
}

/// A frame as a driver hands it over.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// The pixels.
    pub image: RawImage<'a>,
    /// The device's frame counter, where it has one.
    pub id: Option<u64>,
    /// The device's timestamp of the exposure's start, its own clock `[ns]`.
    pub device_ns: Option<u64>,
    /// When the driver received it, `CLOCK_REALTIME` `[ns]`; `None`: now.
    pub arrival_realtime_ns: Option<u64>,
}

/// What a driver's wait ended with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Got {
    /// A complete frame, handed to the callback.
    Frame,
    /// A frame that arrived incomplete or malformed (skipped), with its id and why.
    Incomplete(Option<u64>, String),
    /// Nothing within the timeout.
    Timeout,
    /// The device is gone (unplugged, control lost, a failed read): reopen it.
    Lost(String),
}

/// A camera driver: the device open and streaming.
pub trait Driver: Send {
    /// How its frame counter wraps.
    fn id_wrap(&self) -> IdWrap;
    /// Waits up to `timeout` for the next frame; a complete one goes to `on_frame` while the
    /// driver's buffer is borrowed.
    fn next(&mut self, timeout: Duration, on_frame: &mut dyn FnMut(&Frame<'_>)) -> Got;
    /// What the device is (vendor, model, serial, format), for logs.
    fn describe(&self) -> String;
}

/// Opens the device of `s` with its back end.
pub fn open_driver(s: &Settings) -> Result<Box<dyn Driver>, CameraIoError> {
    match s.backend {
        #[cfg(feature = "aravis")]
        Backend::Aravis => Ok(Box::new(aravis_backend::AravisDriver::open(s)?)),
        #[cfg(feature = "v4l2")]
        Backend::V4l2 => Ok(Box::new(v4l2_backend::V4l2Driver::open(s)?)),
        #[allow(unreachable_patterns)]
        b => Err(CameraIoError::NotBuilt {
            camera: s.name.clone(),
            backend: b.name(),
        }),
    }
}

/// One attached device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Attached {
    /// Back end.
    pub backend: &'static str,
    /// The id to put in `[NAME.device] id`.
    pub id: String,
    /// Vendor, model, serial, address or capabilities.
    pub detail: String,
}

/// Every device both back ends see (`m7 cameras list`), and for each back end that could not
/// look, why.
pub fn list() -> (Vec<Attached>, Vec<String>) {
    let mut found = Vec::new();
    let mut notes = Vec::new();
    #[cfg(feature = "aravis")]
    found.extend(aravis_backend::list());
    #[cfg(not(feature = "aravis"))]
    notes.push("aravis: not built in".to_string());
    #[cfg(feature = "v4l2")]
    match v4l2_backend::list() {
        Ok(v) => found.extend(v),
        Err(e) => notes.push(format!("v4l2: {e}")),
    }
    #[cfg(not(feature = "v4l2"))]
    notes.push("v4l2: not built in".to_string());
    (found, notes)
}

/// What one [`Source::poll`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Polled {
    /// A frame was published; `lost` frames were missing before it.
    Published {
        /// Frames lost before this one.
        lost: u64,
    },
    /// A frame was skipped.
    Skipped(String),
    /// Nothing arrived.
    Idle,
    /// The stream just stalled.
    Stalled,
    /// The device went away.
    Lost(String),
    /// The device was opened again.
    Reopened,
}

/// The companion clock `now()` and `CLOCK_REALTIME` at one instant `[ns]`: the realtime clock
/// read on both sides of the companion's, the tightest of three tries (a preemption between two
/// reads would otherwise shift a driver's realtime stamps on the companion clock).
pub fn clock_pair(now: &dyn Fn() -> u64) -> (u64, u64) {
    let mut best = (u64::MAX, 0, 0);
    for _ in 0..3 {
        let r1 = realtime_ns();
        let t = now();
        let r2 = realtime_ns();
        let spread = r2.saturating_sub(r1);
        if spread < best.0 {
            best = (spread, t, r1 + spread / 2);
        }
        if spread < 20_000 {
            break;
        }
    }
    (best.1, best.2)
}

/// `CLOCK_REALTIME` now `[ns]`.
pub fn realtime_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Opens a device for [`Source`] (the back ends' [`open_driver`], or a test's scripted one).
pub type Opener = Box<dyn FnMut(&Settings) -> Result<Box<dyn Driver>, CameraIoError> + Send>;

/// Publishes a frame: its header and the function that writes its pixels into the loan.
pub type Publish<'a> = dyn FnMut(&FrameHeader, &dyn Fn(&mut [u8])) + 'a;

/// One camera's stream: its driver, stamps, health; reopens a lost device once a second.
pub struct Source {
    settings: Settings,
    driver: Option<Box<dyn Driver>>,
    stamps: StampMapper,
    health: Health,
    next_reopen_ns: u64,
    opener: Arc<Mutex<Opener>>,
    pending: Option<std::sync::mpsc::Receiver<Result<Box<dyn Driver>, CameraIoError>>>,
    last_error: Option<String>,
    last_device_ns: Option<u64>,
}

/// How long a lost device waits between attempts to reopen it `[ns]`.
pub const REOPEN_NS: u64 = 1_000_000_000;
/// The least-delay window of the stamps `[ns]`.
pub const STAMP_WINDOW_NS: u64 = 10_000_000_000;

impl Source {
    /// Opens `settings`' device at `now_ns` (companion clock). An absent device is an error if
    /// it is required; otherwise the source starts disconnected and keeps trying.
    pub fn open(settings: Settings, now_ns: u64) -> Result<Source, CameraIoError> {
        Source::with_opener(settings, now_ns, Box::new(open_driver))
    }

    /// As [`Source::open`], with drivers from `opener` (tests drive scripted devices).
    pub fn with_opener(
        settings: Settings,
        now_ns: u64,
        mut opener: Opener,
    ) -> Result<Source, CameraIoError> {
        let (driver, last_error) = match opener(&settings) {
            Ok(d) => (Some(d), None),
            Err(e @ CameraIoError::Absent { .. }) if !settings.required => {
                tracing::warn!("{e}: flying without it until it appears");
                (None, Some(e.to_string()))
            }
            Err(e) => return Err(e),
        };
        let wrap = driver.as_ref().map_or(IdWrap::U64, |d| d.id_wrap());
        let mut health = Health::new(
            settings.camera_id,
            settings.backend.code(),
            wrap,
            settings.stall_ns,
            now_ns,
        );
        if driver.is_none() {
            health.on_lost();
        }
        Ok(Source {
            stamps: StampMapper::new(
                settings.stamps,
                settings.latency_ns,
                settings.header.exposure_ns as u64,
                STAMP_WINDOW_NS,
            ),
            health,
            next_reopen_ns: now_ns + REOPEN_NS,
            opener: Arc::new(Mutex::new(opener)),
            pending: None,
            last_error,
            last_device_ns: None,
            settings,
            driver,
        })
    }

    /// The settings.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// The device, for logs.
    pub fn describe(&self) -> String {
        self.driver
            .as_ref()
            .map_or_else(|| "not attached".to_string(), |d| d.describe())
    }

    /// Waits up to `timeout` for a frame and hands it to `publish` with its header (stamp
    /// set): `publish` loans the topic's slice and calls the fill function on it, which writes
    /// the converted pixels in place. `now` reads the companion clock `[ns]`. Reopens a lost
    /// device when due.
    pub fn poll(
        &mut self,
        now: &dyn Fn() -> u64,
        timeout: Duration,
        publish: &mut Publish<'_>,
    ) -> Polled {
        let Some(driver) = self.driver.as_mut() else {
            return self.reopen(now, timeout);
        };
        let s = &self.settings;
        let mut result = None;
        let (stamps, health, last_device) =
            (&mut self.stamps, &mut self.health, &mut self.last_device_ns);
        let got = driver.next(timeout, &mut |f: &Frame<'_>| {
            let arrival = match f.arrival_realtime_ns {
                Some(a) => {
                    let (t, r) = clock_pair(now);
                    t.saturating_sub(r.saturating_sub(a))
                }
                None => now(),
            };
            if f.image.width != s.header.width as usize
                || f.image.height != s.header.height as usize
            {
                result = Some(Err(format!(
                    "a {}x{} frame on a {}x{} topic",
                    f.image.width, f.image.height, s.header.width, s.header.height
                )));
                return;
            }
            if let Err(e) = f.image.check() {
                result = Some(Err(e.to_string()));
                return;
            }
            let stamp = stamps.stamp(f.device_ns, arrival);
            *last_device = f.device_ns;
            let mut h = s.header;
            h.header.stamp_ns = stamp;
            let image = f.image;
            let fmt = s.header.pixel_format;
            publish(&h, &|dst: &mut [u8]| {
                // Checked above: the conversion cannot fail here.
                let _ = format::convert(&image, fmt, dst);
            });
            result = Some(Ok((f.id, arrival, stamp)));
        });
        match (got, result) {
            (Got::Frame, Some(Ok((id, arrival, stamp)))) => {
                let lost = health.on_frame(id, arrival, stamp);
                Polled::Published { lost }
            }
            (Got::Frame, Some(Err(why))) => {
                health.on_incomplete(None, now());
                Polled::Skipped(why)
            }
            (Got::Frame, None) => Polled::Skipped("the driver handed over no frame".into()),
            (Got::Incomplete(id, why), _) => {
                health.on_incomplete(id, now());
                Polled::Skipped(why)
            }
            (Got::Timeout, _) => match health.poll(now()) {
                Watch::Fine => Polled::Idle,
                Watch::Stalled => Polled::Stalled,
                Watch::Lost => self.lose("no frame for ten stall timeouts".into(), now()),
            },
            (Got::Lost(why), _) => self.lose(why, now()),
        }
    }

    /// A lost device: tries to open it again once a second, on a thread of its own, so that a
    /// driver that blocks while it looks (discovery, timeouts) holds up no other camera of the
    /// stage.
    fn reopen(&mut self, now: &dyn Fn() -> u64, timeout: Duration) -> Polled {
        if let Some(rx) = &self.pending {
            let r = match rx.try_recv() {
                Ok(r) => r,
                Err(std::sync::mpsc::TryRecvError::Empty) => {
                    std::thread::sleep(timeout.min(Duration::from_millis(5)));
                    return Polled::Idle;
                }
                Err(std::sync::mpsc::TryRecvError::Disconnected) => Err(self
                    .settings
                    .device_error("the thread reopening the device ended without an answer")),
            };
            self.pending = None;
            return match r {
                Ok(d) => {
                    tracing::info!(camera = %self.settings.name, "camera back: {}", d.describe());
                    self.health.on_reopened(now());
                    self.driver = Some(d);
                    Polled::Reopened
                }
                Err(e) => {
                    let e = e.to_string();
                    if self.last_error.as_deref() != Some(&e) {
                        tracing::warn!(camera = %self.settings.name, "cannot reopen: {e}");
                    }
                    self.last_error = Some(e);
                    Polled::Idle
                }
            };
        }
        let t = now();
        if t < self.next_reopen_ns {
            std::thread::sleep(timeout.min(Duration::from_nanos(self.next_reopen_ns - t)));
            return Polled::Idle;
        }
        self.next_reopen_ns = t + REOPEN_NS;
        let (tx, rx) = std::sync::mpsc::channel();
        let (opener, settings) = (self.opener.clone(), self.settings.clone());
        let spawned = std::thread::Builder::new()
            .name(format!("reopen-{}", self.settings.name))
            .spawn(move || {
                let mut open = opener.lock().unwrap_or_else(|e| e.into_inner());
                let _ = tx.send(open(&settings));
            });
        match spawned {
            Ok(_) => self.pending = Some(rx),
            Err(e) => self.last_error = Some(format!("cannot start a thread to reopen it: {e}")),
        }
        Polled::Idle
    }

    fn lose(&mut self, why: String, now_ns: u64) -> Polled {
        self.health.on_lost();
        // Closing a device that is gone can block on its timeouts: elsewhere.
        if let Some(d) = self.driver.take() {
            let _ = std::thread::Builder::new()
                .name(format!("close-{}", self.settings.name))
                .spawn(move || drop(d));
        }
        self.next_reopen_ns = now_ns + REOPEN_NS;
        Polled::Lost(why)
    }

    /// A `camera_status` when one is due at `now_ns` (every second and on a change of state).
    pub fn status(&mut self, now_ns: u64) -> Option<CameraStatus> {
        self.health.status(now_ns, 1_000_000_000)
    }

    /// The run's last `camera_status`, at `now_ns`, due or not.
    pub fn final_status(&mut self, now_ns: u64) -> CameraStatus {
        self.health.final_status(now_ns)
    }

    /// The counters: frames, lost, incomplete, stalls, reconnections.
    pub fn counts(&self) -> (u64, u64, u64, u32, u32) {
        self.health.counts()
    }

    /// The device's own timestamp of the last published frame `[ns]` (its clock).
    pub fn last_device_ns(&self) -> Option<u64> {
        self.last_device_ns
    }

    /// The device id of the last frame.
    pub fn last_id(&self) -> Option<u64> {
        self.health.last_id()
    }

    /// The stream's state ([`msgs::camera_state`]).
    pub fn state(&self) -> u8 {
        self.health.state()
    }

    /// Whether a device is open.
    pub fn attached(&self) -> bool {
        self.driver.is_some() && self.health.state() != camera_state::DISCONNECTED
    }

    /// Times the device clock restarted.
    pub fn clock_resets(&self) -> u32 {
        self.stamps.resets()
    }
}
