//! `m7._m7`: the Rust side of the `m7` Python package (`python/m7`, built by maturin).
//!
//! Thin: every function here calls the code the `m7` binary runs (the log reader of
//! `m7 info`/`m7 replay`, `m7 sim`'s game, `m7 traj`'s planner, the camera model of every
//! perception stage) and hands bytes, JSON text or plain numbers to the Python layer, which
//! makes NumPy arrays and dicts of them. Long work (reading a log, a game, a plan) runs with
//! the GIL released. Errors become `m7.M7Error` (a `RuntimeError`) carrying the message the
//! CLI would print; a missing file is `FileNotFoundError`.

use camera::{CameraModel, Intrinsics, Mount};
use nalgebra::Vector3;
use pyo3::create_exception;
use pyo3::exceptions::{PyFileNotFoundError, PyKeyError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use std::collections::HashMap;
use std::path::PathBuf;

create_exception!(
    _m7,
    M7Error,
    PyRuntimeError,
    "An error of the m7 core (configuration, log, planner), with the CLI's message."
);

fn err(e: anyhow::Error) -> PyErr {
    M7Error::new_err(format!("{e:#}"))
}

fn log_err(e: log::LogError) -> PyErr {
    match &e {
        log::LogError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(e.to_string())
        }
        _ => M7Error::new_err(e.to_string()),
    }
}

/// One topic's messages, gathered in one pass over the file.
struct Gathered {
    data: Vec<u8>,
    /// `offsets[i]..offsets[i + 1]` is message `i` in `data`.
    offsets: Vec<u64>,
    log_times: Vec<u64>,
}

impl Default for Gathered {
    fn default() -> Self {
        Gathered {
            data: Vec::new(),
            offsets: vec![0],
            log_times: Vec::new(),
        }
    }
}

/// Gathers the messages of the channels `want` accepts (decided once per channel id).
#[derive(Default)]
struct Gatherer {
    by_id: HashMap<u16, Option<usize>>,
    out: Vec<(String, Gathered)>,
}

impl Gatherer {
    fn push(
        &mut self,
        ch: &mcap::Channel<'_>,
        t: u64,
        data: &[u8],
        want: impl FnOnce(&mcap::Channel<'_>) -> bool,
    ) {
        let out = &mut self.out;
        let slot = *self.by_id.entry(ch.id).or_insert_with(|| {
            want(ch).then(|| {
                out.push((ch.topic.clone(), Gathered::default()));
                out.len() - 1
            })
        });
        if let Some(i) = slot {
            let g = &mut self.out[i].1;
            g.data.extend_from_slice(data);
            g.offsets.push(g.data.len() as u64);
            g.log_times.push(t);
        }
    }
}

fn le_bytes(v: &[u64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// An opened MCAP log (`m7.Log` wraps it). A file cut short (a killed run) opens up to its
/// last complete chunk.
#[pyclass(module = "m7._m7", frozen)]
struct LogFile {
    reader: log::LogReader,
    /// The data topics (m7 payloads but camera frames), gathered while the file was scanned;
    /// taken by the first `read` that asks for them.
    gathered: std::sync::Mutex<HashMap<String, Gathered>>,
    /// Topic → (schema name, schema encoding, schema, message encoding).
    meta: HashMap<String, (String, String, Vec<u8>, String)>,
}

/// Whether the scan gathers a channel's messages: m7 payloads, not camera frames (those can
/// be gigabytes; they are read when asked for), not the JSON mirrors.
fn gather_on_open(ch: &mcap::Channel<'_>) -> bool {
    ch.message_encoding == log::M7_ENCODING
        && ch
            .schema
            .as_ref()
            .is_none_or(|s| s.name != "m7_msgs/FrameHeader")
        && !ch.topic.starts_with("camera/")
}

#[pymethods]
impl LogFile {
    #[new]
    fn new(py: Python<'_>, path: PathBuf) -> PyResult<LogFile> {
        let (reader, gathered, meta) = py
            .detach(|| {
                let mut g = Gatherer::default();
                let mut meta = HashMap::new();
                let reader = log::LogReader::open_with(&path, |ch, t, data| {
                    g.push(ch, t, data, |ch| {
                        let (sn, se, sd) = ch.schema.as_ref().map_or_else(
                            || (String::new(), String::new(), Vec::new()),
                            |s| (s.name.clone(), s.encoding.clone(), s.data.to_vec()),
                        );
                        meta.insert(ch.topic.clone(), (sn, se, sd, ch.message_encoding.clone()));
                        gather_on_open(ch)
                    });
                })?;
                Ok::<_, log::LogError>((reader, g.out.into_iter().collect(), meta))
            })
            .map_err(log_err)?;
        Ok(LogFile {
            reader,
            gathered: std::sync::Mutex::new(gathered),
            meta,
        })
    }

    /// What the log contains, as JSON text: path, file_bytes, metadata, summary (JSON text or
    /// null), channels (topic, schema_name, schema_encoding, message_encoding, messages,
    /// bytes, first_ns, last_ns), messages, start_ns, end_ns, chunks, complete.
    fn info_json(&self) -> String {
        let i = self.reader.info();
        let channels: Vec<_> = i
            .channels
            .iter()
            .map(|c| {
                serde_json::json!({
                    "topic": c.topic,
                    "schema_name": c.schema_name,
                    "schema_encoding": c.schema_encoding,
                    "message_encoding": c.message_encoding,
                    "messages": c.messages,
                    "bytes": c.bytes,
                    "first_ns": c.first_ns,
                    "last_ns": c.last_ns,
                })
            })
            .collect();
        serde_json::json!({
            "path": i.path,
            "file_bytes": i.file_bytes,
            "metadata": i.metadata,
            "summary": i.summary,
            "channels": channels,
            "messages": i.messages,
            "start_ns": i.start_ns,
            "end_ns": i.end_ns,
            "chunks": i.chunks,
            "complete": i.complete,
        })
        .to_string()
    }

    /// The messages of `topics` (all when `None`), in one pass over the file: per topic a
    /// dict with `data` (the payloads back to back), `offsets` (little-endian u64, one more
    /// than the messages: message i is `data[offsets[i]:offsets[i+1]]`), `log_times`
    /// (little-endian u64 `[ns]`), `schema` (bytes), `schema_name`, `schema_encoding`,
    /// `message_encoding`. A topic the log does not have is a `KeyError`. The data topics
    /// (m7 payloads but camera frames) were gathered while the file was opened and are
    /// handed over once; the others take a pass over the file.
    #[pyo3(signature = (topics=None))]
    fn read<'py>(
        &self,
        py: Python<'py>,
        topics: Option<Vec<String>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let info = self.reader.info();
        if let Some(ts) = &topics {
            for t in ts {
                if !info.channels.iter().any(|c| &c.topic == t) {
                    return Err(PyKeyError::new_err(format!(
                        "{}: no topic `{t}` (topics: {})",
                        info.path.display(),
                        info.channels
                            .iter()
                            .map(|c| c.topic.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )));
                }
            }
        }
        let wanted: Vec<String> = match &topics {
            Some(ts) => ts.clone(),
            None => info.channels.iter().map(|c| c.topic.clone()).collect(),
        };
        // The topics gathered when the file was opened are handed over (once: a Log caches
        // them); the others need a pass over the file.
        let mut gathered: Vec<(String, Gathered)> = Vec::new();
        {
            let mut g = self.gathered.lock().unwrap_or_else(|p| p.into_inner());
            for t in &wanted {
                if let Some(x) = g.remove(t) {
                    gathered.push((t.clone(), x));
                }
            }
        }
        let rest: Vec<String> = wanted
            .iter()
            .filter(|t| !gathered.iter().any(|(g, _)| g == *t))
            .cloned()
            .collect();
        if !rest.is_empty() {
            let more = py
                .detach(|| {
                    let mut g = Gatherer::default();
                    let r = self.reader.for_each_raw(|ch, t, data| {
                        g.push(ch, t, data, |ch| rest.contains(&ch.topic))
                    });
                    r.map(|()| g.out)
                })
                .map_err(log_err)?;
            gathered.extend(more);
        }
        let d = PyDict::new(py);
        for (topic, g) in gathered {
            let (sn, se, sd, me) = self.meta.get(&topic).cloned().unwrap_or_default();
            let e = PyDict::new(py);
            e.set_item("data", PyBytes::new(py, &g.data))?;
            e.set_item("offsets", PyBytes::new(py, &le_bytes(&g.offsets)))?;
            e.set_item("log_times", PyBytes::new(py, &le_bytes(&g.log_times)))?;
            e.set_item("schema", PyBytes::new(py, &sd))?;
            e.set_item("schema_name", sn)?;
            e.set_item("schema_encoding", se)?;
            e.set_item("message_encoding", me)?;
            d.set_item(topic, e)?;
        }
        Ok(d)
    }
}

/// Plays one game as `m7 sim` does, in this process, and returns its summary (JSON text: what
/// `--summary-json` writes). `overrides` are `FILE.KEY=VALUE` strings (`--set`); `render`
/// false is `--no-render`; `log` None writes the log into a temporary folder that is deleted.
#[pyfunction]
#[pyo3(signature = (seed=None, duration=None, perfect_info=false, overrides=Vec::new(), log=None, render=false, config_dir=None))]
#[allow(clippy::too_many_arguments)]
fn sim(
    py: Python<'_>,
    seed: Option<u64>,
    duration: Option<f64>,
    perfect_info: bool,
    overrides: Vec<String>,
    log: Option<PathBuf>,
    render: bool,
    config_dir: Option<PathBuf>,
) -> PyResult<String> {
    if let Some(d) = duration
        && !(d.is_finite() && d > 0.0)
    {
        return Err(PyValueError::new_err(format!(
            "duration must be a positive number of seconds, got {d}"
        )));
    }
    py.detach(|| {
        let tmp = match &log {
            Some(_) => None,
            None => Some(
                tempdir().map_err(|e| anyhow::anyhow!("cannot make a folder for the log: {e}"))?,
            ),
        };
        let log_path = log
            .clone()
            .or_else(|| tmp.as_ref().map(|d| d.join("game.mcap")));
        let args = m7::RunArgs {
            log: log_path,
            seed,
            duration,
            no_render: !render,
            perfect_info,
            config: m7::ConfigArgs {
                config_dir,
                overrides,
            },
            quiet: true,
            ..Default::default()
        };
        let r = m7::sim::game(args);
        if let Some(d) = tmp {
            let _ = std::fs::remove_dir_all(&d);
        }
        let mut s = r?;
        if log.is_none() {
            s["log_path"] = serde_json::Value::Null;
        }
        Ok(s.to_string())
    })
    .map_err(err)
}

/// A fresh folder under the system's temporary directory.
fn tempdir() -> std::io::Result<PathBuf> {
    static N: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
    let d = std::env::temp_dir().join(format!("m7-py-{}-{n}", std::process::id()));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

/// Plans as `m7 traj` does: the arguments are its options' texts (`waypoints` as
/// "x,y,z[,yaw]; ..."). Returns (the `--json` summary as JSON text, the samples every
/// `step` seconds as little-endian f64 rows of `columns`, `columns` comma-separated).
#[pyfunction]
#[pyo3(signature = (waypoints, start_velocity=None, end_velocity=None, free_end=false, altitude=None, unbounded=false, keep_out=None, margin=0.3, force_limits=None, max_accel_xy=None, initial_time=None, step=0.01, config_dir=None, overrides=Vec::new()))]
#[allow(clippy::too_many_arguments)]
fn traj_plan<'py>(
    py: Python<'py>,
    waypoints: String,
    start_velocity: Option<String>,
    end_velocity: Option<String>,
    free_end: bool,
    altitude: Option<String>,
    unbounded: bool,
    keep_out: Option<String>,
    margin: f64,
    force_limits: Option<String>,
    max_accel_xy: Option<f64>,
    initial_time: Option<f64>,
    step: f64,
    config_dir: Option<PathBuf>,
    overrides: Vec<String>,
) -> PyResult<(String, Bound<'py, PyBytes>, &'static str)> {
    let a = m7::traj_cmd::TrajArgs {
        waypoints,
        start_velocity,
        end_velocity,
        free_end,
        altitude,
        unbounded,
        keep_out,
        margin,
        force_limits,
        max_accel_xy,
        initial_time,
        json: true,
        csv: None,
        csv_step: step,
        config: m7::ConfigArgs {
            config_dir,
            overrides,
        },
    };
    let (summary, rows) = py
        .detach(|| {
            let s = m7::traj_cmd::solve(&a)?;
            let rows = m7::traj_cmd::samples(&s.trajectory, &s.model, step);
            anyhow::Ok((s.summary.to_string(), rows))
        })
        .map_err(err)?;
    let bytes: Vec<u8> = rows
        .iter()
        .flat_map(|r| r.iter().flat_map(|x| x.to_le_bytes()))
        .collect();
    Ok((
        summary,
        PyBytes::new(py, &bytes),
        m7::traj_cmd::SAMPLE_COLUMNS,
    ))
}

/// A camera: intrinsics (pinhole with OpenCV's radial-tangential distortion) and its mount on
/// the body, the model every perception stage uses.
#[pyclass(module = "m7._m7", frozen)]
struct Camera {
    model: CameraModel,
}

fn f64s(b: &[u8], what: &str, per: usize) -> PyResult<Vec<f64>> {
    if b.len() % (8 * per) != 0 {
        return Err(PyValueError::new_err(format!(
            "{what}: {} bytes is not a whole number of rows of {per} float64",
            b.len()
        )));
    }
    Ok(b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect())
}

fn to_bytes(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[pymethods]
impl Camera {
    /// A camera from intrinsics; the mount at the body origin looking along body x.
    #[new]
    #[pyo3(signature = (width, height, fx, fy, cx, cy, distortion=[0.0; 5], name="camera".to_string()))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        distortion: [f64; 5],
        name: String,
    ) -> PyResult<Camera> {
        let model = CameraModel {
            name: name.clone(),
            id: 0,
            intrinsics: Intrinsics {
                width,
                height,
                fx,
                fy,
                cx,
                cy,
                distortion,
            },
            mount: Mount::from_yaw_pitch(Vector3::zeros(), 0.0, 0.0),
        };
        model
            .intrinsics
            .validate(&name)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(Camera { model })
    }

    /// The rig's camera `name` from `cameras.toml` and `vehicle.toml` in `config_dir`
    /// (default: ./assets).
    #[staticmethod]
    #[pyo3(signature = (name, config_dir=None))]
    fn from_rig(name: &str, config_dir: Option<PathBuf>) -> PyResult<Camera> {
        let dir = config_dir.unwrap_or_else(stack_default_dir);
        let rig = camera::config::Rig::load(&dir).map_err(|e| M7Error::new_err(e.to_string()))?;
        let c = rig.get(name).ok_or_else(|| {
            PyKeyError::new_err(format!(
                "no camera `{name}` in the rig (cameras: {})",
                rig.cameras
                    .iter()
                    .map(|c| c.model.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?;
        Ok(Camera {
            model: c.model.clone(),
        })
    }

    /// `(width, height, fx, fy, cx, cy, (k1, k2, p1, p2, k3))`.
    fn intrinsics(&self) -> (u32, u32, f64, f64, f64, f64, [f64; 5]) {
        let i = &self.model.intrinsics;
        (i.width, i.height, i.fx, i.fy, i.cx, i.cy, i.distortion)
    }

    /// The mount: position in the body frame (FLU) `[m]` and the rotation camera optical
    /// frame → body, row-major 3×3.
    fn mount(&self) -> ([f64; 3], [f64; 9]) {
        let m = &self.model.mount;
        let r = m.rotation.matrix();
        let mut rot = [0.0; 9];
        for i in 0..3 {
            for j in 0..3 {
                rot[3 * i + j] = r[(i, j)];
            }
        }
        ([m.position.x, m.position.y, m.position.z], rot)
    }

    /// Points in the optical frame (rows of x, y, z `[m]`, f64 bytes) → pixels (rows of
    /// u, v `[px]`; NaN behind the camera).
    fn project<'py>(&self, py: Python<'py>, points: &[u8]) -> PyResult<Bound<'py, PyBytes>> {
        let p = f64s(points, "points", 3)?;
        let mut out = Vec::with_capacity(p.len() / 3 * 2);
        for c in p.chunks_exact(3) {
            match self
                .model
                .intrinsics
                .project(Vector3::new(c[0], c[1], c[2]))
            {
                Some(px) => out.extend(px),
                None => out.extend([f64::NAN; 2]),
            }
        }
        Ok(PyBytes::new(py, &to_bytes(&out)))
    }

    /// Pixels (rows of u, v `[px]`) → undistorted normalised coordinates (rows of x, y: the
    /// ray through the pixel is (x, y, 1) in the optical frame; NaN where the model does not
    /// invert).
    fn undistort<'py>(&self, py: Python<'py>, pixels: &[u8]) -> PyResult<Bound<'py, PyBytes>> {
        let p = f64s(pixels, "pixels", 2)?;
        let mut out = Vec::with_capacity(p.len());
        for c in p.chunks_exact(2) {
            match self.model.intrinsics.pixel_ray(c[0], c[1]) {
                Some(r) => out.extend([r.x, r.y]),
                None => out.extend([f64::NAN; 2]),
            }
        }
        Ok(PyBytes::new(py, &to_bytes(&out)))
    }
}

/// The target tracker (`ukf::tracker::Tracker`, the `ukf` stage's), configured as the mission
/// configures it (`mission.toml [tracking]`, `arena.toml`), stepped on detections by hand.
#[pyclass(module = "m7._m7")]
struct Tracker {
    tracker: ukf::tracker::Tracker,
}

fn class_of(c: &str) -> PyResult<ukf::tracker::Class> {
    use ukf::tracker::Class;
    match c {
        "red" => Ok(Class::Red),
        "green" => Ok(Class::Green),
        "obstacle" => Ok(Class::Obstacle),
        _ => Err(PyValueError::new_err(format!(
            "class `{c}`: expected red, green or obstacle"
        ))),
    }
}

#[pymethods]
impl Tracker {
    /// An empty tracker at time `t` `[s]`; `overrides` are `FILE.KEY=VALUE` strings.
    #[new]
    #[pyo3(signature = (t=0.0, config_dir=None, overrides=Vec::new()))]
    fn new(t: f64, config_dir: Option<PathBuf>, overrides: Vec<String>) -> PyResult<Tracker> {
        let dir = config_dir.unwrap_or_else(stack_default_dir);
        let cfg = stack::config::Config::load(&dir, &overrides).map_err(err)?;
        Ok(Tracker {
            tracker: ukf::tracker::Tracker::new(cfg.mission.tracking.tracker(&cfg.arena), t),
        })
    }

    /// The tracker's time `[s]`.
    fn time(&self) -> f64 {
        self.tracker.time()
    }

    /// Predicts every track `dt` seconds ahead.
    fn predict(&mut self, dt: f64) -> PyResult<()> {
        if !(dt.is_finite() && dt >= 0.0) {
            return Err(PyValueError::new_err(format!(
                "dt must be >= 0 s, got {dt}"
            )));
        }
        self.tracker.predict(dt);
        Ok(())
    }

    /// Fuses one perception cycle: detections `(class, x, y, covariance xx, xy, yx, yy)`
    /// (world ENU `[m]`, `[m²]`) of the `classes` it looked for. No footprint: tracks not
    /// detected are not counted as missed (the stage computes the cameras' footprint from the
    /// vehicle's pose; this stepper leaves it empty).
    fn update(
        &mut self,
        detections: Vec<(String, f64, f64, [f64; 4])>,
        classes: Vec<String>,
    ) -> PyResult<()> {
        let mut d = Vec::with_capacity(detections.len());
        for (c, x, y, cov) in detections {
            if !(x.is_finite() && y.is_finite() && cov.iter().all(|v| v.is_finite())) {
                return Err(PyValueError::new_err(format!(
                    "detection ({x}, {y}) with covariance {cov:?}: not finite"
                )));
            }
            d.push(ukf::tracker::Detection {
                class: class_of(&c)?,
                position: [x, y],
                covariance: cov,
            });
        }
        let classes = classes
            .iter()
            .map(|c| class_of(c))
            .collect::<PyResult<Vec<_>>>()?;
        let empty = ukf::footprint::Footprint::empty();
        self.tracker.update(ukf::tracker::Frame {
            detections: &d,
            footprint: &empty,
            classes: &classes,
        });
        Ok(())
    }

    /// The published estimates as JSON text: a list of id, class, status, mean (x, y
    /// `[m]`, heading `[rad]`), cov (3×3 row-major), speed `[m/s]`, mode_probabilities (the
    /// 7 of `msgs::robot_mode`), time_in_mode `[s]`, last_seen `[s]`, components.
    fn estimates_json(&self) -> String {
        let v: Vec<_> = self
            .tracker
            .estimates()
            .iter()
            .map(|e| {
                serde_json::json!({
                    "id": e.id,
                    "class": format!("{:?}", e.class).to_lowercase(),
                    "status": format!("{:?}", e.status),
                    "mean": e.mean,
                    "cov": e.cov,
                    "speed": e.speed,
                    "mode_probabilities": e.mode_probabilities,
                    "time_in_mode": e.time_in_mode,
                    "last_seen": e.last_seen,
                    "components": e.components,
                })
            })
            .collect();
        serde_json::Value::from(v).to_string()
    }
}

/// The `vision` stage's plate detector for one colour camera of the rig (`vision.toml
/// [plates]`), on frames given by hand with the body's pose.
#[pyclass(module = "m7._m7")]
struct PlateDetector {
    detector: vision::plates::PlateDetector,
    camera: CameraModel,
    pose_cov: vision::plates::PoseCovariance,
}

#[pymethods]
impl PlateDetector {
    /// The detector of the rig's camera `camera`; `overrides` are `FILE.KEY=VALUE` strings.
    #[new]
    #[pyo3(signature = (camera, config_dir=None, overrides=Vec::new()))]
    fn new(
        camera: &str,
        config_dir: Option<PathBuf>,
        overrides: Vec<String>,
    ) -> PyResult<PlateDetector> {
        let dir = config_dir.unwrap_or_else(stack_default_dir);
        let cfg = stack::config::Config::load(&dir, &overrides).map_err(err)?;
        let cam = cfg
            .rig
            .get(camera)
            .ok_or_else(|| PyKeyError::new_err(format!("no camera `{camera}` in the rig")))?;
        let v = cfg.vision.pipeline();
        let detector = vision::plates::PlateDetector::new(v.plates)
            .map_err(|e| M7Error::new_err(e.to_string()))?;
        Ok(PlateDetector {
            detector,
            camera: cam.model.clone(),
            pose_cov: vision::plates::PoseCovariance::isotropic(
                v.pose_sigma_position,
                v.pose_sigma_attitude,
            ),
        })
    }

    /// The plates in a packed frame (`height` rows of `width` pixels of `channels` bytes: 3
    /// for RGB) seen with the body at `position` (world ENU `[m]`) and `orientation` (body
    /// FLU → ENU, `[x, y, z, w]`), as JSON text: a list of color (`msgs::color`: 1 red, 2
    /// green), position (world ENU `[m]`), covariance (2×2 row-major `[m²]`), pixel `[px]`,
    /// pixels, visible, range `[m]`, fitted, confidence. A frame of the wrong size is an error.
    #[allow(clippy::too_many_arguments)]
    fn detect(
        &mut self,
        py: Python<'_>,
        pixels: &[u8],
        width: usize,
        height: usize,
        channels: usize,
        position: [f64; 3],
        orientation: [f64; 4],
    ) -> PyResult<String> {
        let q = nalgebra::Quaternion::new(
            orientation[3],
            orientation[0],
            orientation[1],
            orientation[2],
        );
        if !(q.norm() > 0.5 && position.iter().all(|v| v.is_finite())) {
            return Err(PyValueError::new_err(format!(
                "pose ({position:?}, {orientation:?}): not a position and a unit quaternion"
            )));
        }
        let att = nalgebra::UnitQuaternion::from_quaternion(q);
        let pose = camera::world_from_camera(Vector3::from(position), att, &self.camera.mount);
        let frame = vision::frame::Frame::packed(width, height, channels, pixels)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        let (det, cam, cov) = (&mut self.detector, &self.camera, &self.pose_cov);
        let plates = py
            .detach(|| det.detect(&frame, cam, &pose, cov))
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        let v: Vec<_> = plates
            .iter()
            .map(|p| {
                serde_json::json!({
                    "color": p.color,
                    "position": p.position,
                    "covariance": p.covariance,
                    "pixel": p.pixel,
                    "pixels": p.pixels,
                    "visible": p.visible,
                    "range": p.range,
                    "fitted": p.fitted,
                    "confidence": p.confidence,
                })
            })
            .collect();
        Ok(serde_json::Value::from(v).to_string())
    }
}

fn stack_default_dir() -> PathBuf {
    stack::config::default_dir()
}

#[pymodule]
fn _m7(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("M7Error", m.py().get_type::<M7Error>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<LogFile>()?;
    m.add_class::<Camera>()?;
    m.add_class::<Tracker>()?;
    m.add_class::<PlateDetector>()?;
    m.add_function(wrap_pyfunction!(sim, m)?)?;
    m.add_function(wrap_pyfunction!(traj_plan, m)?)?;
    Ok(())
}
