//! The rig's files: `cameras.toml` (one table per camera: rate, size, pixel format, intrinsics,
//! exposure) and the `[cameras.*]` tables of `vehicle.toml` (mounts). Unknown keys are errors.

use crate::{CameraError, CameraModel, Intrinsics, Mount};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The rig's cameras in `msgs::camera_id` order.
pub const CAMERA_NAMES: [&str; 7] = [
    "down",
    "front",
    "left",
    "right",
    "back",
    "stereo_left",
    "stereo_right",
];

/// One camera's table in `cameras.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraFile {
    /// Frame rate `[Hz]`.
    pub rate: f64,
    /// Width `[px]` (a multiple of 4).
    pub width: u32,
    /// Height `[px]`.
    pub height: u32,
    /// `"mono8"` or `"rgb8"`.
    pub pixel_format: String,
    /// Focal length x `[px]`.
    pub fx: f64,
    /// Focal length y `[px]`.
    pub fy: f64,
    /// Principal point x `[px]`.
    pub cx: f64,
    /// Principal point y `[px]`.
    pub cy: f64,
    /// Radial-tangential distortion `[k1, k2, p1, p2, k3]` (OpenCV) `[-]`.
    pub distortion: [f64; 5],
    /// Exposure time `[ms]` (also the real camera's fixed exposure, see [`DeviceFile`]).
    pub exposure: f64,
    /// The real camera behind this topic on the vehicle (`m7 fly`); absent: `m7 fly` has no
    /// such camera and does not publish its topic. `m7 sim` ignores it (it renders).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<DeviceFile>,
}

/// `[NAME.device]` of `cameras.toml`: which real camera `m7 fly` reads for this topic and how.
/// The table's `rate`, `width`, `height`, `exposure` and intrinsics apply to it as they are;
/// its frames are converted to the table's `pixel_format`. Checked by `camera_io`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceFile {
    /// `"aravis"` (GenICam: USB3 Vision and GigE Vision cameras) or `"v4l2"` (UVC webcams,
    /// CSI cameras).
    pub backend: String,
    /// Which device: for `aravis` its Aravis id as `m7 cameras list` prints it, `Vendor-Serial`,
    /// its user-defined name, or a GigE Vision camera's IP or MAC address; for `v4l2` a device
    /// path (`/dev/video0`, or a stable `/dev/v4l/by-id/...` link).
    pub id: String,
    /// Pixel format on the wire: a GenICam PFNC name for `aravis` (`Mono8`, `Mono16`, `RGB8`,
    /// `BGR8`, `BayerRG8`, `BayerGB8`, `BayerGR8`, `BayerBG8`, `YUV422_8`, `YUV422_8_UYVY`) or a
    /// V4L2 fourcc for `v4l2` (`GREY`, `Y16 `, `RGB3`, `BGR3`, `RGGB`, `GBRG`, `GRBG`, `BGGR`,
    /// `YUYV`, `UYVY`).
    pub pixel_format: String,
    /// Automatic exposure (`false`: fixed at the table's `exposure`) `[-]`.
    #[serde(default)]
    pub auto_exposure: bool,
    /// Gain: a fixed value `[dB]` (aravis) or the device's own units (v4l2); absent: automatic
    /// gain where the camera has it, else the camera's current gain.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain: Option<f64>,
    /// Hardware trigger source (GenICam `TriggerSource`, e.g. `"Line0"`); empty: free-running
    /// at the table's `rate` `[-]`. Aravis only.
    #[serde(default)]
    pub trigger: String,
    /// Where a frame's stamp comes from: `"device"` (the camera's own timestamp of the
    /// exposure's start, mapped onto the companion clock by the least observed delay) or
    /// `"arrival"` (the frame's arrival minus `latency`) `[-]`.
    #[serde(default = "default_timestamps")]
    pub timestamps: String,
    /// `"device"`: the least delay from the camera's timestamp to the frame's arrival
    /// (exposure, readout, transfer of the quickest frame); `"arrival"`: the delay from the
    /// middle of the exposure to the arrival `[ms]`.
    #[serde(default = "default_latency")]
    pub latency: f64,
    /// `false`: `m7 fly` runs on without this camera when it is absent at start (a warning),
    /// `true`: its absence is an error `[-]`.
    #[serde(default = "default_true")]
    pub required: bool,
    /// Driver buffers in flight `[-]` (2 ..= 64).
    #[serde(default = "default_buffers")]
    pub buffers: u32,
    /// No frame for this long counts as a stall `[ms]` (four times as long before the first
    /// frame); ten times as long (or the device's own loss signal) as a lost device, which is
    /// then reopened once a second.
    #[serde(default = "default_stall")]
    pub stall_timeout: f64,
}

fn default_timestamps() -> String {
    "device".into()
}
fn default_latency() -> f64 {
    1.0
}
fn default_true() -> bool {
    true
}
fn default_buffers() -> u32 {
    8
}
fn default_stall() -> f64 {
    500.0
}

/// One camera's mount in `vehicle.toml` (`[cameras.NAME]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MountFile {
    /// Optical centre, body FLU `[m]`.
    pub position: [f64; 3],
    /// Azimuth of the optical axis about body z (0 = forward, 90 = left) `[deg]`.
    pub yaw: f64,
    /// Depression of the optical axis below the body's horizontal plane (90 = down) `[deg]`.
    pub pitch: f64,
}

/// A camera of the rig with its stream settings.
#[derive(Debug, Clone, PartialEq)]
pub struct RigCamera {
    /// Geometry.
    pub model: CameraModel,
    /// Frame rate `[Hz]`.
    pub rate: f64,
    /// `msgs`-compatible pixel format: 1 mono8, 2 rgb8.
    pub pixel_format: u32,
    /// Exposure time `[s]`.
    pub exposure: f64,
}

/// The whole rig, in [`CAMERA_NAMES`] order.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// The cameras.
    pub cameras: Vec<RigCamera>,
}

impl Rig {
    /// Builds and checks the rig from the parsed tables: every camera of [`CAMERA_NAMES`] needs
    /// both a `cameras.toml` table and a mount.
    pub fn from_files(
        cameras: &BTreeMap<String, CameraFile>,
        mounts: &BTreeMap<String, MountFile>,
    ) -> Result<Rig, CameraError> {
        let bad = |camera: &str, what, value, why| CameraError::Invalid {
            camera: camera.to_string(),
            what,
            value,
            why,
        };
        let mut out = Vec::new();
        for (id, name) in CAMERA_NAMES.iter().enumerate() {
            let c = cameras.get(*name).ok_or_else(|| CameraError::Missing {
                camera: name.to_string(),
                file: "cameras.toml",
            })?;
            let m = mounts.get(*name).ok_or_else(|| CameraError::Missing {
                camera: name.to_string(),
                file: "vehicle.toml [cameras]",
            })?;
            if !(c.rate.is_finite() && c.rate >= 1.0 && c.rate <= 1000.0) {
                return Err(bad(name, "rate", c.rate, "allowed 1 ..= 1000 Hz"));
            }
            if c.width % 4 != 0 || !(16..=4096).contains(&c.width) {
                return Err(bad(
                    name,
                    "width",
                    c.width as f64,
                    "a multiple of 4 in 16 ..= 4096 px",
                ));
            }
            if !(16..=4096).contains(&c.height) {
                return Err(bad(
                    name,
                    "height",
                    c.height as f64,
                    "allowed 16 ..= 4096 px",
                ));
            }
            if !(c.exposure.is_finite() && c.exposure > 0.0 && c.exposure * 1e-3 < 1.0 / c.rate) {
                return Err(bad(
                    name,
                    "exposure",
                    c.exposure,
                    "must be positive and shorter than the frame period [ms]",
                ));
            }
            let pixel_format = match c.pixel_format.as_str() {
                "mono8" => 1,
                "rgb8" => 2,
                _ => {
                    return Err(CameraError::PixelFormat {
                        camera: name.to_string(),
                        found: c.pixel_format.clone(),
                    });
                }
            };
            for (what, v, lim) in [
                (
                    "position",
                    m.position.iter().map(|x| x.abs()).fold(0.0, f64::max),
                    2.0,
                ),
                ("yaw", m.yaw.abs(), 360.0),
                ("pitch", m.pitch.abs(), 90.0),
            ] {
                if !(v.is_finite() && v <= lim) {
                    return Err(bad(
                        name,
                        what,
                        v,
                        "mount out of range (|position| ≤ 2 m, |yaw| ≤ 360°, |pitch| ≤ 90°)",
                    ));
                }
            }
            let intrinsics = Intrinsics {
                width: c.width,
                height: c.height,
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
                distortion: c.distortion,
            };
            intrinsics.validate(name)?;
            out.push(RigCamera {
                model: CameraModel {
                    name: name.to_string(),
                    id: id as u32,
                    intrinsics,
                    mount: Mount::from_yaw_pitch(
                        Vector3::from(m.position),
                        m.yaw.to_radians(),
                        m.pitch.to_radians(),
                    ),
                },
                rate: c.rate,
                pixel_format,
                exposure: c.exposure * 1e-3,
            });
        }
        for name in cameras.keys().chain(mounts.keys()) {
            if !CAMERA_NAMES.contains(&name.as_str()) {
                return Err(CameraError::Unknown {
                    camera: name.clone(),
                });
            }
        }
        Ok(Rig { cameras: out })
    }

    /// Reads the rig from `cameras.toml` and the `[cameras]` table of `vehicle.toml` in `dir`
    /// (tests, tools; the binary goes through its own config loader with overrides).
    pub fn load(dir: &std::path::Path) -> Result<Rig, CameraError> {
        let read = |f: &str| -> Result<toml::Table, CameraError> {
            let p = dir.join(f);
            let text = std::fs::read_to_string(&p).map_err(|e| CameraError::File {
                file: p.display().to_string(),
                reason: e.to_string(),
            })?;
            toml::from_str(&text).map_err(|e| CameraError::File {
                file: p.display().to_string(),
                reason: e.to_string(),
            })
        };
        let mut cams = read("cameras.toml")?;
        cams.remove("render");
        let vehicle = read("vehicle.toml")?;
        let mounts = match vehicle.get("cameras") {
            Some(toml::Value::Table(t)) => t.clone(),
            _ => toml::Table::new(),
        };
        let (cameras, mounts) = parse_tables(&cams, &mounts, dir)?;
        Rig::from_files(&cameras, &mounts)
    }

    /// A camera by name.
    pub fn get(&self, name: &str) -> Option<&RigCamera> {
        self.cameras.iter().find(|c| c.model.name == name)
    }
}

/// The typed camera tables of both files: `cameras.toml`'s and `vehicle.toml [cameras]`.
pub type RigTables = (BTreeMap<String, CameraFile>, BTreeMap<String, MountFile>);

/// Types the camera tables of `cameras.toml` (without `[render]`) and the `[cameras]` table of
/// `vehicle.toml` one camera at a time, so that an error names the file, the camera and the key.
pub fn parse_tables(
    cameras: &toml::Table,
    mounts: &toml::Table,
    dir: &std::path::Path,
) -> Result<RigTables, CameraError> {
    fn each<T: serde::de::DeserializeOwned>(
        t: &toml::Table,
        file: String,
        prefix: &str,
    ) -> Result<BTreeMap<String, T>, CameraError> {
        let mut out = BTreeMap::new();
        for (name, v) in t {
            let typed = v
                .clone()
                .try_into()
                .map_err(|e: toml::de::Error| CameraError::File {
                    file: file.clone(),
                    reason: format!("[{prefix}{name}]: {}", e.message()),
                })?;
            out.insert(name.clone(), typed);
        }
        Ok(out)
    }
    Ok((
        each(cameras, dir.join("cameras.toml").display().to_string(), "")?,
        each(
            mounts,
            dir.join("vehicle.toml").display().to_string(),
            "cameras.",
        )?,
    ))
}
