//! Configuration: the TOML files in `assets/`, merged with `--set file.key=value` overrides,
//! validated with the file, the key and the allowed range named in every error.

use anyhow::{Context, Result, anyhow, bail};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The arena (`arena.toml`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arena {
    pub seed: u64,
    pub size: f64,
    pub grid_spacing: f64,
    pub grid_line_width: f64,
    pub profile: String,
    pub target_count: u32,
    pub obstacle_count: u32,
    pub target_start_radius: f64,
    pub obstacle_circle_radius: f64,
    /// The drone's launch square: `"south_west"`, `"south_east"`, `"north_west"`,
    /// `"north_east"` (IARC 2017: a corner 1 m × 1 m square) or `"centre"`.
    pub launch_corner: String,
}

impl Arena {
    /// The launch square's centre, world ENU x, y `[m]`.
    pub fn launch_position(&self) -> [f64; 2] {
        let (lo, hi, c) = (0.5, self.size - 0.5, self.size / 2.0);
        match self.launch_corner.as_str() {
            "south_east" => [hi, lo],
            "north_west" => [lo, hi],
            "north_east" => [hi, hi],
            "centre" => [c, c],
            _ => [lo, lo],
        }
    }
}

/// The vehicle (`vehicle.toml`): the simulator's own parameter type, so the file and the
/// simulator cannot disagree.
pub use arena_sim::vehicle::VehicleParams as Vehicle;

/// One camera's table in `cameras.toml` (stream, intrinsics, exposure).
pub use camera::config::CameraFile as Camera;
/// One camera's mount in `vehicle.toml [cameras.NAME]`.
pub use camera::config::MountFile as CameraMount;

/// The renderer and sensor effects (`cameras.toml [render]`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Render {
    pub enabled: bool,
    /// `consumers`: each camera at its configured rate when a companion stage or the log's
    /// raw channel takes its frames, at the log's thumbnail rate when only the thumbnails do;
    /// `configured`: every camera at its configured rate regardless.
    pub rates: String,
    pub distortion: bool,
    pub read_noise: f64,
    pub exposure_variation: f64,
    pub vignetting: f64,
    pub motion_blur: bool,
    pub samples: u32,
    pub ambient: f64,
    pub side: f64,
    pub reflection: f64,
    pub lamp_intensity: f64,
    pub lamp_spacing: f64,
    pub lamp_height: f64,
    pub lamp_exponent: f64,
    pub fresnel_f0: f64,
}

impl Render {
    /// The renderer's effect settings.
    pub fn effects(&self) -> render::Effects {
        render::Effects {
            distortion: self.distortion,
            read_noise: self.read_noise as f32,
            exposure_variation: self.exposure_variation as f32,
            vignetting: self.vignetting as f32,
            motion_blur: self.motion_blur,
            samples: self.samples,
        }
    }
    /// The renderer's lighting.
    pub fn lighting(&self) -> render::Lighting {
        render::Lighting {
            ambient: self.ambient as f32,
            side: self.side as f32,
            reflection: self.reflection as f32,
            lamp_intensity: self.lamp_intensity as f32,
            lamp_spacing: self.lamp_spacing as f32,
            lamp_height: self.lamp_height as f32,
            lamp_exponent: self.lamp_exponent as f32,
            fresnel_f0: self.fresnel_f0 as f32,
        }
    }
}

/// The run (`mission.toml`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mission {
    pub duration: f64,
    pub tick_rate: f64,
    pub status_rate: f64,
    pub log_profile: String,
    /// Chunk compression of the log: `zstd`, `lz4` or `none`.
    pub log_compression: String,
    pub flight: Flight,
    pub traj: TrajSettings,
    pub tracking: TrackingSettings,
    /// `[herding]`: the mission and its planner (validated by the `mission` crate).
    pub herding: mission::MissionConfig,
}

/// The tracker (`[tracking]` in `mission.toml`): the association gates and confirmation.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingSettings {
    /// Association gate on the squared Mahalanobis distance `[-]` (2 dof).
    pub gate: f64,
    /// The gate of a track not detected for 1 s `[-]`.
    pub stale_gate: f64,
    /// Detections that confirm a new track `[-]`.
    pub confirm_hits: u32,
    /// A stale obstacle track with a predicted σ above this takes no detection directly:
    /// a pole found again re-identifies it through a confirmed tentative track `[m]`.
    pub obstacle_direct_sigma: f64,
    /// A target missed in view since its last detection (5 frames at the tracker's P_d 0.9)
    /// publishes an estimate widened by this σ per further missed frame (negative
    /// information; 0 = off) `[m]`.
    pub miss_spread: f64,
    /// An obstacle track missed where the stereo pair looked moves into the gap between
    /// its neighbours on the circle (negative information for obstacles).
    pub obstacle_release: bool,
    /// Probability that one top touch turns the target twice (90°), which a told touch
    /// branches on besides the 45° turn `[-]`.
    pub double_touch: f64,
    /// Start with a confirmed track for each obstacle where the rules place them at the
    /// game's start (equally spaced on `arena.toml`'s obstacle circle): a pole the stereo pair
    /// has not seen yet is still predicted, not unknown.
    pub obstacle_prior: bool,
    /// The targets' shared 20 s timer starts with the game at the run's t = 0 (`m7 sim`; the
    /// rules start it with the game): the tracker knows its phase instead of estimating it
    /// from the spins it sees.
    pub timer_known: bool,
    /// Perfect information: `tracks` are the simulator's truth (the planner's upper bound;
    /// `m7 sim --perfect-info`), and the `ukf` stage does not run. `m7 sim` only.
    pub perfect_info: bool,
}

impl TrackingSettings {
    /// The tracker for `arena` with these settings.
    pub fn tracker(&self, arena: &Arena) -> ukf::tracker::TrackerConfig {
        let mut t = ukf::tracker::TrackerConfig::for_arena(
            arena.size,
            arena.target_count,
            arena.obstacle_count,
        );
        t.gate = self.gate;
        t.stale_gate = self.stale_gate;
        t.confirm_hits = self.confirm_hits;
        t.obstacle_direct_sigma = self.obstacle_direct_sigma;
        t.miss_spread = self.miss_spread;
        t.obstacle_release = self.obstacle_release;
        t.double_touch = self.double_touch;
        t
    }
}

/// Vision (`vision.toml`): where `targets` and `obstacles` come from, which cameras, and the
/// pipeline's settings (validated by the `vision` crate).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionSettings {
    /// `vision`: the vision stage on the rendered frames (m7 sim falls back to `model`
    /// without rendering); `model`: the simulator's stand-in detector on truth.
    pub detections: String,
    /// The colour cameras vision reads (names of `cameras.toml`, rgb8).
    pub cameras: Vec<String>,
    /// Obstacles from the stereo pair.
    pub obstacles: bool,
    /// Frames per second vision takes of each camera `[Hz]` (0: every frame); `m7 sim`
    /// renders only those when nothing else takes the camera.
    pub rate: f64,
    /// Assumed pose σ per axis: position `[m]`.
    pub pose_sigma_position: f64,
    /// … attitude `[deg]`.
    pub pose_sigma_attitude: f64,
    /// Largest pose age at a frame's stamp `[s]`.
    pub max_pose_age: f64,
    /// Merge radius of one plate seen by two cameras `[m]`.
    pub merge_radius: f64,
    /// `[plates]`.
    pub plates: vision::plates::PlateConfig,
    /// `[stereo]`: the stereo matcher.
    pub stereo: vision::stereo::StereoConfig,
    /// `[cluster]`: poles from the point cloud.
    pub cluster: vision::cluster::ClusterConfig,
    /// `[oblique]`: poles in the colour cameras.
    pub oblique: vision::oblique::ObliqueConfig,
    /// `[model]`: the stand-in detector of runs without rendering.
    pub model: DetectorModel,
}

/// The stand-in detector's parameters (`vision.toml [model]`), calibrated to vision.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorModel {
    /// Probability a plate inside the colour cameras' footprint is detected in a frame `[-]`.
    pub plate_probability: f64,
    /// Plate position noise σ per axis `[m]`.
    pub plate_sigma: f64,
    /// Mean false plates per frame `[-]`.
    pub plate_false_alarms: f64,
    /// Range cut of the plate footprint `[m]`.
    pub plate_max_range: f64,
    /// Probability an obstacle inside the stereo footprint is detected in a pair `[-]`.
    pub obstacle_probability: f64,
    /// Obstacle position noise σ per axis `[m]`.
    pub obstacle_sigma: f64,
    /// Mean false obstacles per pair `[-]`.
    pub obstacle_false_alarms: f64,
    /// Probability an obstacle inside the colour cameras' footprint is detected in a frame
    /// (`[oblique]` poles) `[-]`.
    pub oblique_probability: f64,
    /// Their position noise σ per axis `[m]`.
    pub oblique_sigma: f64,
    /// Range cut of the obstacle footprints, the stereo pair's and the colour cameras'
    /// (vision's recall range) `[m]`. Only the stand-in's: the tracker's negative information
    /// keeps `tracking::OBSTACLE_FOOTPRINT_RANGE`.
    #[serde(default = "default_obstacle_max_range")]
    pub obstacle_max_range: f64,
}

fn default_obstacle_max_range() -> f64 {
    crate::tracking::OBSTACLE_FOOTPRINT_RANGE
}

impl VisionSettings {
    /// The pipeline's settings.
    pub fn pipeline(&self) -> vision::pipeline::VisionConfig {
        vision::pipeline::VisionConfig {
            plates: self.plates,
            stereo: self.stereo,
            cluster: self.cluster,
            oblique: self.oblique,
            pose_sigma_position: self.pose_sigma_position,
            pose_sigma_attitude: self.pose_sigma_attitude.to_radians(),
            max_pose_age: self.max_pose_age,
            merge_radius: self.merge_radius,
            rate: self.rate,
        }
    }

    /// Every how many frames of a camera at `camera_rate` `[Hz]` vision takes one.
    pub fn every(&self, camera_rate: f64) -> u64 {
        if self.rate > 0.0 {
            (camera_rate / self.rate).round().max(1.0) as u64
        } else {
            1
        }
    }

    /// Whether the vision stage runs (rather than the stand-in detector).
    pub fn runs(&self) -> bool {
        self.detections == "vision"
    }
}

/// The trajectory stage (`[traj]` in `mission.toml`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajSettings {
    pub setpoint_rate: f64,
    pub force_limits: [f64; 2],
    /// The horizontal specific thrust plans may use `[m/s²]`.
    pub max_accel_xy: f64,
    pub replan_distance: f64,
    pub altitude_limits: [f64; 2],
}

/// The demonstration flight (`[flight]` in `mission.toml`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Flight {
    /// `"mission"` (herd: the `mission` crate), `"square"` (the demonstration flight), `"off"`.
    pub mode: String,
    pub altitude: f64,
    pub half_side: f64,
    pub acceptance_radius: f64,
    pub hover: f64,
}

/// The MAVLink link (`mavlink.toml`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mavlink {
    pub system_id: u8,
    pub component_id: u8,
    pub target_system: u8,
    pub target_component: u8,
    pub heartbeat_period: f64,
    pub setpoint_rate: f64,
    pub setpoint_stale: f64,
    pub offboard_prestream: f64,
    pub link_timeout: f64,
    pub command_timeout: f64,
    pub command_retries: u32,
    pub timesync_period: f64,
    pub fly_url: String,
    pub sitl_onboard_bind: String,
    pub sitl_onboard_remote: String,
    pub sitl_gcs_bind: String,
    pub sitl_gcs_remote: String,
}

/// Everything, merged and validated.
#[derive(Debug, Clone, Serialize)]
pub struct Config {
    pub arena: Arena,
    pub vehicle: Vehicle,
    /// `cameras.toml [render]`.
    pub render: Render,
    /// `cameras.toml`, one table per camera.
    pub cameras: BTreeMap<String, Camera>,
    /// `vehicle.toml [cameras]`.
    pub camera_mounts: BTreeMap<String, CameraMount>,
    /// The rig built from both (checked).
    #[serde(skip)]
    pub rig: camera::Rig,
    pub mission: Mission,
    pub mavlink: Mavlink,
    pub vision: VisionSettings,
    pub grid_loc: GridLocSettings,
    pub vio: VioSettings,
    #[serde(skip)]
    pub dir: PathBuf,
}

/// Grid localization (`grid_loc.toml`): whether the stage runs, how often, the locator's and
/// the filter's settings (validated by the `grid_loc` crate).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridLocSettings {
    /// Run the grid_loc stage on the `down` camera when rendering `[-]`.
    pub enabled: bool,
    /// Frames per second it takes of `down` `[Hz]` (0: every frame, 150 Hz).
    pub rate: f64,
    /// The locator.
    pub locator: grid_loc::GridConfig,
    /// The filter fusing fixes with the vehicle's own motion.
    pub filter: grid_loc::filter::FilterConfig,
}

impl GridLocSettings {
    /// Every how many frames of `down` at `camera_rate` `[Hz]` the stage takes one.
    pub fn every(&self, camera_rate: f64) -> u64 {
        if self.rate > 0.0 {
            (camera_rate / self.rate).round().max(1.0) as u64
        } else {
            1
        }
    }
}

/// Visual-inertial odometry (`vio.toml`): whether the stage runs and the autopilot flies on
/// it, and the pipeline's settings (validated by the `vio` crate).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VioSettings {
    /// Run the vio stage on the `down` camera when rendering, and fly the autopilot on its
    /// estimator (EKF2 fusing the VIO's odometry) instead of the truth `[-]`.
    pub enabled: bool,
    /// With the stage running, the simulated autopilot flies on its EKF2-like estimator fed
    /// by the VIO's odometry (`vehicle.autopilot.estimator = "ekf2"`); false: on the truth,
    /// the VIO running beside it (A/B) `[-]`.
    pub fly_on_estimate: bool,
    /// The pipeline.
    pub pipeline: vio::VioConfig,
}

const FILES: [&str; 8] = [
    "arena", "vehicle", "cameras", "mission", "mavlink", "vision", "grid_loc", "vio",
];

/// The folder holding the TOML files: `--config-dir`, else `./assets`, else the source tree's.
pub fn default_dir() -> PathBuf {
    let local = PathBuf::from("assets");
    if local.join("mission.toml").is_file() {
        local
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets")
    }
}

fn parse_value(s: &str) -> toml::Value {
    match toml::from_str::<toml::Table>(&format!("v = {s}")) {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| toml::Value::String(s.into())),
        Err(_) => toml::Value::String(s.to_string()),
    }
}

/// Applies `file.key[.sub]=value` to the loaded tables; the key must exist in the file (but
/// for cameras.toml's optional `[NAME.device]` tables).
fn apply_override(
    tables: &mut BTreeMap<&'static str, toml::Table>,
    dir: &Path,
    spec: &str,
) -> Result<()> {
    let (path, value) = spec.split_once('=').ok_or_else(|| {
        anyhow!("--set {spec}: expected FILE.KEY=VALUE, for example --set arena.seed=3")
    })?;
    let mut parts = path.trim().split('.');
    let file = parts.next().unwrap_or_default();
    let table = FILES
        .iter()
        .find(|f| **f == file)
        .and_then(|f| tables.get_mut(f))
        .ok_or_else(|| {
            anyhow!(
                "--set {spec}: unknown config file `{file}` (one of: {})",
                FILES.join(", ")
            )
        })?;
    let keys: Vec<&str> = parts.collect();
    if keys.is_empty() {
        bail!("--set {spec}: name a key inside {file}.toml, for example --set {file}.KEY=VALUE");
    }
    let file_path = dir.join(format!("{file}.toml"));
    let mut t = table;
    // cameras.toml's optional `[NAME.device]` tables (the real cameras of `m7 fly`) and their
    // optional keys may be created by --set; the typed check names any key they do not have.
    let optional = |i: usize| file == "cameras" && i >= 1 && keys.get(1) == Some(&"device");
    for (i, k) in keys.iter().enumerate() {
        if optional(i) && !t.contains_key(*k) {
            let v = if i + 1 == keys.len() {
                toml::Value::Boolean(false)
            } else {
                toml::Value::Table(toml::Table::new())
            };
            t.insert(k.to_string(), v);
        }
        let known: Vec<String> = t.keys().cloned().collect();
        if i + 1 == keys.len() {
            let slot = t.get_mut(*k).ok_or_else(|| {
                anyhow!(
                    "--set {spec}: {} has no key `{}` (keys: {})",
                    file_path.display(),
                    keys[..=i].join("."),
                    known.join(", ")
                )
            })?;
            *slot = parse_value(value.trim());
        } else {
            t = t
                .get_mut(*k)
                .and_then(|v| v.as_table_mut())
                .ok_or_else(|| {
                    anyhow!(
                        "--set {spec}: {} has no table `{}` (keys: {})",
                        file_path.display(),
                        keys[..=i].join("."),
                        known.join(", ")
                    )
                })?;
        }
    }
    Ok(())
}

struct Checker<'a> {
    dir: &'a Path,
    errors: Vec<String>,
}

impl Checker<'_> {
    fn range(&mut self, file: &str, key: &str, v: f64, min: f64, max: f64, unit: &str) {
        if !(v.is_finite() && v >= min && v <= max) {
            self.errors.push(format!(
                "{}: `{key}` = {v} is out of range: allowed {min} ..= {max} {unit}",
                self.dir.join(format!("{file}.toml")).display()
            ));
        }
    }
    fn one_of(&mut self, file: &str, key: &str, v: &str, allowed: &[&str]) {
        if !allowed.contains(&v) {
            self.errors.push(format!(
                "{}: `{key}` = \"{v}\" is not allowed: one of {}",
                self.dir.join(format!("{file}.toml")).display(),
                allowed
                    .iter()
                    .map(|a| format!("\"{a}\""))
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
    }
}

impl Config {
    /// Loads the six files from `dir`, applies `overrides`, checks every value.
    pub fn load(dir: &Path, overrides: &[String]) -> Result<Config> {
        let mut tables = BTreeMap::new();
        for f in FILES {
            let p = dir.join(format!("{f}.toml"));
            let text = std::fs::read_to_string(&p).with_context(|| {
                format!(
                    "cannot read config file {} (use --config-dir to point at the assets folder)",
                    p.display()
                )
            })?;
            let table: toml::Table =
                toml::from_str(&text).map_err(|e| anyhow!("{}: {e}", p.display()))?;
            tables.insert(f, table);
        }
        Self::from_tables(tables, dir, overrides)
    }

    /// The configuration a run recorded in its log ([`Config::to_toml`], the `config` field of
    /// the `m7.run` metadata), with `overrides` applied; `origin` names it in errors.
    pub fn from_run_toml(text: &str, origin: &Path, overrides: &[String]) -> Result<Config> {
        let mut all: toml::Table = toml::from_str(text)
            .map_err(|e| anyhow!("{}: the recorded configuration: {e}", origin.display()))?;
        let mut tables = BTreeMap::new();
        for f in FILES {
            match all.remove(f) {
                Some(toml::Value::Table(t)) => {
                    tables.insert(f, t);
                }
                // Logs from before vision.toml (grid_loc.toml) existed: today's defaults.
                None if f == "vision" || f == "grid_loc" || f == "vio" => {
                    let p = default_dir().join(format!("{f}.toml"));
                    let text = std::fs::read_to_string(&p)
                        .with_context(|| format!("cannot read {}", p.display()))?;
                    let t: toml::Table =
                        toml::from_str(&text).map_err(|e| anyhow!("{}: {e}", p.display()))?;
                    tables.insert(f, t);
                }
                _ => bail!(
                    "{}: the recorded configuration has no [{f}] table",
                    origin.display()
                ),
            }
        }
        Self::from_tables(tables, origin, overrides)
    }

    fn from_tables(
        mut tables: BTreeMap<&'static str, toml::Table>,
        dir: &Path,
        overrides: &[String],
    ) -> Result<Config> {
        for o in overrides {
            apply_override(&mut tables, dir, o)?;
        }
        fn typed<T: serde::de::DeserializeOwned>(
            dir: &Path,
            name: &str,
            t: &toml::Table,
        ) -> Result<T> {
            // Round-trip through text so errors carry the key (toml names unknown and missing keys).
            let text = toml::to_string(t)
                .map_err(|e| anyhow!("{}: {e}", dir.join(format!("{name}.toml")).display()))?;
            toml::from_str(&text).map_err(|e| {
                anyhow!(
                    "{}: {}",
                    dir.join(format!("{name}.toml")).display(),
                    e.message()
                )
            })
        }
        // The camera tables of vehicle.toml and cameras.toml are typed apart from the rest.
        let mut vehicle = tables["vehicle"].clone();
        let mounts = match vehicle.remove("cameras") {
            Some(toml::Value::Table(t)) => t,
            Some(_) => bail!(
                "{}: `cameras` must be a table of camera mounts",
                dir.join("vehicle.toml").display()
            ),
            None => toml::Table::new(),
        };
        let mut cams = tables["cameras"].clone();
        let render = match cams.remove("render") {
            Some(toml::Value::Table(t)) => t,
            _ => bail!(
                "{}: missing the [render] table",
                dir.join("cameras.toml").display()
            ),
        };
        let (cameras, camera_mounts) = camera::config::parse_tables(&cams, &mounts, dir)?;
        let rig = camera::Rig::from_files(&cameras, &camera_mounts).map_err(|e| {
            anyhow!(
                "{} / {}: {e}",
                dir.join("cameras.toml").display(),
                dir.join("vehicle.toml").display()
            )
        })?;
        let cfg = Config {
            arena: typed(dir, "arena", &tables["arena"])?,
            vehicle: typed(dir, "vehicle", &vehicle)?,
            render: typed(dir, "cameras", &render)?,
            cameras,
            camera_mounts,
            rig,
            mission: typed(dir, "mission", &tables["mission"])?,
            mavlink: typed(dir, "mavlink", &tables["mavlink"])?,
            vision: typed(dir, "vision", &tables["vision"])?,
            grid_loc: typed(dir, "grid_loc", &tables["grid_loc"])?,
            vio: typed(dir, "vio", &tables["vio"])?,
            dir: dir.to_path_buf(),
        };
        cfg.validate()?;
        Ok(cfg)
    }

    fn validate(&self) -> Result<()> {
        let mut c = Checker {
            dir: &self.dir,
            errors: Vec::new(),
        };
        let a = &self.arena;
        c.range("arena", "size", a.size, 1.0, 100.0, "m");
        c.range("arena", "grid_spacing", a.grid_spacing, 0.1, 10.0, "m");
        c.range(
            "arena",
            "grid_line_width",
            a.grid_line_width,
            0.001,
            0.5,
            "m",
        );
        c.one_of("arena", "profile", &a.profile, &["firmware", "paper"]);
        c.one_of(
            "arena",
            "launch_corner",
            &a.launch_corner,
            &[
                "south_west",
                "south_east",
                "north_west",
                "north_east",
                "centre",
            ],
        );
        c.range(
            "arena",
            "target_count",
            a.target_count as f64,
            0.0,
            msgs::MAX_TARGETS as f64,
            "",
        );
        c.range(
            "arena",
            "obstacle_count",
            a.obstacle_count as f64,
            0.0,
            msgs::MAX_OBSTACLES as f64,
            "",
        );
        c.range(
            "arena",
            "target_start_radius",
            a.target_start_radius,
            0.2,
            a.size / 2.0,
            "m",
        );
        c.range(
            "arena",
            "obstacle_circle_radius",
            a.obstacle_circle_radius,
            0.5,
            a.size / 2.0,
            "m",
        );
        for e in self.vehicle.check(self.mission.tick_rate) {
            c.errors.push(format!(
                "{}: `{}` = {} is out of range: allowed {} ..= {} {}",
                self.dir.join("vehicle.toml").display(),
                e.key,
                e.value,
                e.min,
                e.max,
                e.unit
            ));
        }
        let r = &self.render;
        for (key, v, min, max, unit) in [
            ("render.read_noise", r.read_noise, 0.0, 50.0, "DN"),
            (
                "render.exposure_variation",
                r.exposure_variation,
                0.0,
                1.0,
                "",
            ),
            ("render.vignetting", r.vignetting, 0.0, 1.0, ""),
            ("render.samples", r.samples as f64, 1.0, 16.0, ""),
            ("render.ambient", r.ambient, 0.0, 10.0, ""),
            ("render.side", r.side, 0.0, 1.0, ""),
            ("render.reflection", r.reflection, 0.0, 10.0, ""),
            ("render.lamp_intensity", r.lamp_intensity, 0.0, 100.0, ""),
            ("render.lamp_spacing", r.lamp_spacing, 0.5, 50.0, "m"),
            ("render.lamp_height", r.lamp_height, 2.0, 50.0, "m"),
            ("render.lamp_exponent", r.lamp_exponent, 1.0, 100000.0, ""),
            ("render.fresnel_f0", r.fresnel_f0, 0.0, 1.0, ""),
        ] {
            c.range("cameras", key, v, min, max, unit);
        }
        let m = &self.mission;
        c.range("mission", "duration", m.duration, 0.0, 3600.0, "s");
        c.range("mission", "tick_rate", m.tick_rate, 1.0, 2000.0, "Hz");
        c.range(
            "mission",
            "status_rate",
            m.status_rate,
            0.1,
            m.tick_rate,
            "Hz",
        );
        c.one_of(
            "cameras",
            "render.rates",
            &self.render.rates,
            &["consumers", "configured"],
        );
        c.one_of(
            "mission",
            "log_compression",
            &m.log_compression,
            &["zstd", "lz4", "none"],
        );
        c.one_of(
            "mission",
            "log_profile",
            &m.log_profile,
            &["default", "replay"],
        );
        let f = &m.flight;
        c.one_of(
            "mission",
            "flight.mode",
            &f.mode,
            &["mission", "square", "off"],
        );
        for e in m.herding.check() {
            c.errors
                .push(format!("{}: {e}", self.dir.join("mission.toml").display()));
        }
        c.range("mission", "flight.altitude", f.altitude, 0.5, 10.0, "m");
        c.range(
            "mission",
            "flight.half_side",
            f.half_side,
            0.5,
            self.arena.size / 2.0 - 0.5,
            "m",
        );
        let t = &m.traj;
        c.range(
            "mission",
            "traj.setpoint_rate",
            t.setpoint_rate,
            20.0,
            1000.0,
            "Hz",
        );
        c.range(
            "mission",
            "traj.force_limits[0]",
            t.force_limits[0],
            self.vehicle.airframe.motor_min_thrust,
            self.vehicle.airframe.motor_max_thrust,
            "N",
        );
        c.range(
            "mission",
            "traj.force_limits[1]",
            t.force_limits[1],
            t.force_limits[0],
            self.vehicle.airframe.motor_max_thrust,
            "N",
        );
        c.range(
            "mission",
            "traj.max_accel_xy",
            t.max_accel_xy,
            0.5,
            20.0,
            "m/s^2",
        );
        c.range(
            "mission",
            "traj.replan_distance",
            t.replan_distance,
            0.001,
            5.0,
            "m",
        );
        c.range(
            "mission",
            "traj.altitude_limits[0]",
            t.altitude_limits[0],
            -1.0,
            50.0,
            "m",
        );
        c.range(
            "mission",
            "traj.altitude_limits[1]",
            t.altitude_limits[1],
            t.altitude_limits[0],
            50.0,
            "m",
        );
        c.range(
            "mission",
            "flight.acceptance_radius",
            f.acceptance_radius,
            0.05,
            2.0,
            "m",
        );
        c.range("mission", "flight.hover", f.hover, 0.0, 60.0, "s");
        let tr = &m.tracking;
        c.range("mission", "tracking.gate", tr.gate, 0.5, 100.0, "");
        c.range(
            "mission",
            "tracking.stale_gate",
            tr.stale_gate,
            0.1,
            100.0,
            "",
        );
        c.range(
            "mission",
            "tracking.obstacle_direct_sigma",
            tr.obstacle_direct_sigma,
            0.05,
            100.0,
            "m",
        );
        c.range(
            "mission",
            "tracking.miss_spread",
            tr.miss_spread,
            0.0,
            5.0,
            "m",
        );
        c.range(
            "mission",
            "tracking.double_touch",
            tr.double_touch,
            0.0,
            1.0,
            "",
        );
        c.range(
            "mission",
            "tracking.confirm_hits",
            tr.confirm_hits as f64,
            1.0,
            100.0,
            "",
        );
        let l = &self.mavlink;
        c.range(
            "mavlink",
            "heartbeat_period",
            l.heartbeat_period,
            0.1,
            10.0,
            "s",
        );
        c.range(
            "mavlink",
            "setpoint_rate",
            l.setpoint_rate,
            30.0,
            250.0,
            "Hz",
        );
        c.range(
            "mavlink",
            "setpoint_stale",
            l.setpoint_stale,
            0.05,
            5.0,
            "s",
        );
        c.range(
            "mavlink",
            "offboard_prestream",
            l.offboard_prestream,
            0.0,
            5.0,
            "s",
        );
        c.range("mavlink", "link_timeout", l.link_timeout, 0.2, 30.0, "s");
        c.range(
            "mavlink",
            "timesync_period",
            l.timesync_period,
            0.0,
            60.0,
            "s",
        );
        c.range(
            "mavlink",
            "command_timeout",
            l.command_timeout,
            0.05,
            10.0,
            "s",
        );
        c.range(
            "mavlink",
            "command_retries",
            l.command_retries as f64,
            0.0,
            20.0,
            "",
        );
        for (key, v) in [
            ("sitl_onboard_bind", &l.sitl_onboard_bind),
            ("sitl_onboard_remote", &l.sitl_onboard_remote),
            ("sitl_gcs_bind", &l.sitl_gcs_bind),
            ("sitl_gcs_remote", &l.sitl_gcs_remote),
        ] {
            if v.parse::<std::net::SocketAddr>().is_err() {
                c.errors.push(format!(
                    "{}: `{key}` = \"{v}\" is not an IP:PORT address",
                    self.dir.join("mavlink.toml").display()
                ));
            }
        }
        let v = &self.vision;
        c.one_of("vision", "detections", &v.detections, &["vision", "model"]);
        c.range("vision", "rate", v.rate, 0.0, 1000.0, "Hz");
        let m = &v.model;
        for (k, x, lo, hi, u) in [
            ("model.plate_probability", m.plate_probability, 0.0, 1.0, ""),
            ("model.plate_sigma", m.plate_sigma, 0.0, 2.0, "m"),
            (
                "model.plate_false_alarms",
                m.plate_false_alarms,
                0.0,
                10.0,
                "",
            ),
            ("model.plate_max_range", m.plate_max_range, 0.5, 30.0, "m"),
            (
                "model.obstacle_probability",
                m.obstacle_probability,
                0.0,
                1.0,
                "",
            ),
            ("model.obstacle_sigma", m.obstacle_sigma, 0.0, 2.0, "m"),
            (
                "model.obstacle_false_alarms",
                m.obstacle_false_alarms,
                0.0,
                10.0,
                "",
            ),
            (
                "model.oblique_probability",
                m.oblique_probability,
                0.0,
                1.0,
                "",
            ),
            ("model.oblique_sigma", m.oblique_sigma, 0.0, 2.0, "m"),
            (
                "model.obstacle_max_range",
                m.obstacle_max_range,
                0.5,
                30.0,
                "m",
            ),
        ] {
            c.range("vision", k, x, lo, hi, u);
        }
        for name in &v.cameras {
            match self.rig.get(name) {
                Some(cam) if cam.pixel_format == msgs::pixel_format::RGB8 => {}
                Some(_) => c.errors.push(format!(
                    "{}: `cameras`: \"{name}\" is not a colour (rgb8) camera",
                    self.dir.join("vision.toml").display()
                )),
                None => c.errors.push(format!(
                    "{}: `cameras`: no camera \"{name}\" in cameras.toml",
                    self.dir.join("vision.toml").display()
                )),
            }
        }
        if let Err(e) = v.pipeline().validate() {
            c.errors
                .push(format!("{}: {e}", self.dir.join("vision.toml").display()));
        }
        if let Err(e) = self.vio.pipeline.validate() {
            c.errors.push(format!(
                "{}: [pipeline] {e}",
                self.dir.join("vio.toml").display()
            ));
        }
        let g = &self.grid_loc;
        c.range("grid_loc", "rate", g.rate, 0.0, 1000.0, "Hz");
        if let Err(e) = g.locator.validate() {
            c.errors
                .push(format!("{}: {e}", self.dir.join("grid_loc.toml").display()));
        }
        let f = &g.filter;
        for (k, x, lo, hi, u) in [
            (
                "filter.position_walk",
                f.position_walk,
                1e-6,
                10.0,
                "m/sqrt(s)",
            ),
            (
                "filter.yaw_walk_deg",
                f.yaw_walk_deg,
                1e-6,
                90.0,
                "deg/sqrt(s)",
            ),
            ("filter.commit", f.commit, 0.5, 0.999999, ""),
            ("filter.gate", f.gate, 0.1, 100.0, ""),
            ("filter.spacing", f.spacing, 0.1, 10.0, "m"),
            ("filter.reacquire", f.reacquire as f64, 2.0, 1000.0, ""),
        ] {
            c.range("grid_loc", k, x, lo, hi, u);
        }
        if let Err(e) = l.fly_url.parse::<mavlink_link::Endpoint>() {
            c.errors.push(format!(
                "{}: `fly_url`: {e}",
                self.dir.join("mavlink.toml").display()
            ));
        }
        if c.errors.is_empty() {
            Ok(())
        } else {
            bail!("invalid configuration:\n  {}", c.errors.join("\n  "))
        }
    }

    /// The merged configuration as TOML, one section per file.
    pub fn to_toml(&self) -> Result<String> {
        // Laid out as the files are: the mounts under vehicle.cameras, [render] in cameras.
        let table = |v: toml::Value| match v {
            toml::Value::Table(t) => t,
            _ => toml::Table::new(),
        };
        let mut vehicle = table(toml::Value::try_from(&self.vehicle)?);
        vehicle.insert(
            "cameras".into(),
            toml::Value::try_from(&self.camera_mounts)?,
        );
        let mut cameras = table(toml::Value::try_from(&self.cameras)?);
        cameras.insert("render".into(), toml::Value::try_from(&self.render)?);
        let mut all = toml::Table::new();
        all.insert("arena".into(), toml::Value::try_from(&self.arena)?);
        all.insert("vehicle".into(), toml::Value::Table(vehicle));
        all.insert("cameras".into(), toml::Value::Table(cameras));
        all.insert("mission".into(), toml::Value::try_from(&self.mission)?);
        all.insert("mavlink".into(), toml::Value::try_from(&self.mavlink)?);
        all.insert("vision".into(), toml::Value::try_from(&self.vision)?);
        all.insert("grid_loc".into(), toml::Value::try_from(&self.grid_loc)?);
        all.insert("vio".into(), toml::Value::try_from(&self.vio)?);
        Ok(toml::to_string_pretty(&all)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets")
    }

    #[test]
    fn shipped_config_is_valid() {
        let c = Config::load(&dir(), &[]).unwrap();
        assert_eq!(
            c.vehicle.autopilot,
            arena_sim::AutopilotParams::default_m7()
        );
        assert_eq!(c.arena.size, 20.0);
        assert_eq!(c.vehicle.airframe.motor_max_thrust, 25.0);
    }

    #[test]
    fn override_changes_value_and_unknown_key_is_named() {
        let c = Config::load(
            &dir(),
            &["arena.seed=7".into(), "cameras.down.rate=100".into()],
        )
        .unwrap();
        assert_eq!(c.arena.seed, 7);
        assert_eq!(c.cameras["down"].rate, 100.0);
        assert_eq!(c.rig.get("down").unwrap().rate, 100.0);
        let e = Config::load(&dir(), &["arena.sed=7".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("arena.toml") && e.contains("`sed`"), "{e}");
        let e = Config::load(&dir(), &["mission.tick_rate=0".into()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("mission.toml") && e.contains("tick_rate") && e.contains("1 ..= 2000"),
            "{e}"
        );
        let e = Config::load(&dir(), &["arena.profile=fast".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"firmware\", \"paper\""), "{e}");
        let e = Config::load(&dir(), &["vehicle.imu.rate=5000".into()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("vehicle.toml") && e.contains("`imu.rate`") && e.contains("1 ..= 200"),
            "{e}"
        );
    }

    #[test]
    fn unknown_key_in_file_is_named() {
        let tmp = tempfile::tempdir().unwrap();
        for f in FILES {
            std::fs::copy(
                dir().join(format!("{f}.toml")),
                tmp.path().join(format!("{f}.toml")),
            )
            .unwrap();
        }
        let p = tmp.path().join("vehicle.toml");
        let text = std::fs::read_to_string(&p).unwrap() + "\nmas = 3.0\n";
        std::fs::write(&p, text).unwrap();
        let e = Config::load(tmp.path(), &[]).unwrap_err().to_string();
        assert!(e.contains("vehicle.toml") && e.contains("mas"), "{e}");
    }
}
