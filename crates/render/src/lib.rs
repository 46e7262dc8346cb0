//! # render: the simulated vehicle's cameras, headless on wgpu
//!
//! A compute shader (`camera.wgsl`, beside this file) ray casts the Mission 7 arena for each
//! camera of the rig: the floor with 1 m grid lines (box-filtered over each pixel's footprint),
//! the green and red edges, a mildly noisy floor texture, specular glare from the ceiling lamps
//! and the walls (Fresnel: it grows toward grazing angles, so at low altitude it washes out the
//! distant lines), the start pad, target robots with red or green top plates, obstacle robots
//! and their poles. The geometry comes from the simulator's [`msgs::Truth`] of the tick
//! ([`Scene::from_truth`]): one source of truth for physics and pictures.
//!
//! The sensor model ([`Effects`]): radial-tangential lens distortion exactly as published in
//! the frame header (the shader inverts the model per pixel, checked against
//! [`camera::Intrinsics::undistort`] at every pixel when the renderer starts: [`lens`]), vignetting, per-frame exposure variation, Gaussian read
//! noise after a gamma-1/2 response, and optional motion blur (samples spread over the
//! exposure, the camera moving from its start to its end pose).
//!
//! Several cameras per call are one submission; their pixels come back through one mapped
//! buffer and are handed to the caller's sink, which writes them into its loaned shared-memory
//! slice: the only copy after the GPU's. Ground truth (metric depth along the optical axis and
//! object ids, [`id`]) is written only when asked.
//!
//! Not modelled: shadows, robot motion during the exposure (only the camera's), rolling
//! shutter (every camera of the rig is global shutter), Bayer demosaicing.
#![warn(missing_docs)]

pub mod lens;
pub mod scenes;
pub mod truth;

use bytemuck::{Pod, Zeroable};
use camera::{CameraModel, CameraPose};
use nalgebra::Vector3;

/// Object-id classes of the id buffer: `id = class << 24 | index`.
pub mod id {
    /// Nothing hit (walls, beyond the floor).
    pub const BACKGROUND: u32 = 0;
    /// Floor between the lines.
    pub const FLOOR: u32 = 1;
    /// A grid line (or an edge line).
    pub const LINE: u32 = 2;
    /// Within the node radius of grid intersection `index = ix + iy · (n + 1)`.
    pub const NODE: u32 = 3;
    /// The start pad.
    pub const PAD: u32 = 4;
    /// A target robot's body (`index` = robot id).
    pub const TARGET: u32 = 5;
    /// A target's top plate (`index` = robot id).
    pub const PLATE: u32 = 6;
    /// An obstacle robot's body (`index` = robot id).
    pub const OBSTACLE: u32 = 7;
    /// An obstacle's pole (`index` = robot id).
    pub const POLE: u32 = 8;
    /// `(class, index)` of an id.
    pub fn split(id: u32) -> (u32, u32) {
        (id >> 24, id & 0x00ff_ffff)
    }
}

/// What can go wrong.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No GPU adapter (not even a software one).
    #[error(
        "no GPU adapter for the renderer ({0}). On a machine without a GPU install Mesa's \
         software Vulkan driver (Debian/Ubuntu: `apt-get install -y mesa-vulkan-drivers`), \
         or run without cameras: `m7 sim --no-render`"
    )]
    NoAdapter(String),
    /// The adapter refused a device.
    #[error("the GPU adapter `{adapter}` refused a device: {reason}")]
    Device {
        /// Adapter name.
        adapter: String,
        /// wgpu's reason.
        reason: String,
    },
    /// A camera cannot be rendered as configured.
    #[error("camera `{camera}`: {why}")]
    Camera {
        /// Camera name.
        camera: String,
        /// What is wrong.
        why: String,
    },
    /// A render call was malformed.
    #[error("render request: {0}")]
    Request(String),
    /// The GPU failed (device lost, mapping failed, validation).
    #[error("GPU error: {0}")]
    Gpu(String),
}

/// Sensor effects, each configurable (`cameras.toml [render]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Effects {
    /// Apply the lens distortion of the intrinsics (false: ideal pinhole, and the header says
    /// zero distortion).
    pub distortion: bool,
    /// Gaussian read noise σ `[DN]` (of 255).
    pub read_noise: f32,
    /// σ of the per-frame exposure gain's logarithm `[-]` (0.05 ≈ ±5 % brightness).
    pub exposure_variation: f32,
    /// Vignetting: blend toward cos⁴ of the angle off axis `[-]` in [0, 1].
    pub vignetting: f32,
    /// Motion blur: samples spread over the exposure while the camera moves.
    pub motion_blur: bool,
    /// Rays per pixel `[-]` (anti-aliasing of object edges; ≥ 2 for motion blur).
    pub samples: u32,
}

impl Default for Effects {
    fn default() -> Self {
        Effects {
            distortion: true,
            read_noise: 2.0,
            exposure_variation: 0.05,
            vignetting: 0.35,
            motion_blur: false,
            samples: 1,
        }
    }
}

/// Lighting of the hall (`cameras.toml [render]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    /// Irradiance of upward-facing surfaces `[-]` (1 = albedo maps to full scale).
    pub ambient: f32,
    /// Irradiance of vertical surfaces relative to upward ones `[-]`.
    pub side: f32,
    /// Brightness of the walls mirrored by the floor (times Fresnel) `[-]`.
    pub reflection: f32,
    /// Brightness of the ceiling lamps' specular lobe `[-]`.
    pub lamp_intensity: f32,
    /// Lamp grid spacing `[m]`.
    pub lamp_spacing: f32,
    /// Ceiling height `[m]`.
    pub lamp_height: f32,
    /// Floor gloss: the specular lobe is `1 / (1 + 0.598 n (1 − cos))²`, as wide at half
    /// maximum as `cosⁿ` `[-]`.
    pub lamp_exponent: f32,
    /// Floor reflectance at normal incidence (Schlick's F0) `[-]`.
    pub fresnel_f0: f32,
}

impl Default for Lighting {
    fn default() -> Self {
        Lighting {
            ambient: 0.9,
            side: 0.55,
            reflection: 0.35,
            lamp_intensity: 3.0,
            lamp_spacing: 4.0,
            lamp_height: 8.0,
            lamp_exponent: 400.0,
            fresnel_f0: 0.04,
        }
    }
}

/// The arena's look (from `arena.toml`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArenaLook {
    /// Side of the field `[m]`.
    pub size: f64,
    /// Grid spacing `[m]`.
    pub grid_spacing: f64,
    /// Line width `[m]`.
    pub line_width: f64,
    /// Half the side of the square start pad at the centre `[m]`.
    pub pad_half_size: f64,
    /// Radius of a grid node's neighbourhood in the id buffer `[m]`.
    pub node_radius: f64,
    /// Amplitude of the floor texture `[-]`.
    pub floor_noise: f64,
}

impl ArenaLook {
    /// Mission 7 defaults for a field of `size` with lines of `line_width` every `spacing`.
    pub fn new(size: f64, grid_spacing: f64, line_width: f64) -> ArenaLook {
        ArenaLook {
            size,
            grid_spacing,
            line_width,
            pad_half_size: 0.4,
            node_radius: 0.10,
            floor_noise: 0.08,
        }
    }
    /// Grid lines per axis minus one (nodes per axis − 1).
    pub fn cells(&self) -> u32 {
        (self.size / self.grid_spacing).round() as u32
    }
}

/// One camera as the renderer sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderCamera {
    /// Geometry (intrinsics and mount).
    pub model: CameraModel,
    /// `msgs::pixel_format` (MONO8 or RGB8).
    pub pixel_format: u32,
    /// Exposure time `[s]`.
    pub exposure: f64,
}

impl RenderCamera {
    /// Bytes per frame `[B]`.
    pub fn frame_bytes(&self) -> usize {
        let bpp = if self.pixel_format == msgs::pixel_format::RGB8 {
            3
        } else {
            1
        };
        self.model.intrinsics.width as usize * self.model.intrinsics.height as usize * bpp
    }
}

/// Plate colours (linear RGB). Red plates alternate between a slightly bluish and a slightly
/// yellowish red, so that detectors meet both ends of the hue circle (≈ 356° and ≈ 4°).
pub const RED_PLATES: [[f32; 3]; 2] = [[0.78, 0.03, 0.07], [0.78, 0.08, 0.03]];
/// Green plate (linear RGB), hue ≈ 135°.
pub const GREEN_PLATE: [f32; 3] = [0.06, 0.52, 0.14];
/// A documented HSV range for plate pixels (8-bit output converted to HSV, `h` in degrees).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HsvRange {
    /// Hue from `[deg]` (may exceed `hue_to` when the range wraps through 0°).
    pub hue_from: f64,
    /// Hue to `[deg]`.
    pub hue_to: f64,
    /// Minimum saturation `[-]`.
    pub min_saturation: f64,
    /// Minimum value `[-]`.
    pub min_value: f64,
}

impl HsvRange {
    /// Whether a pixel's `(h [deg], s, v)` lies in the range.
    pub fn contains(&self, h: f64, s: f64, v: f64) -> bool {
        let hue = if self.hue_from <= self.hue_to {
            h >= self.hue_from && h <= self.hue_to
        } else {
            h >= self.hue_from || h <= self.hue_to
        };
        hue && s >= self.min_saturation && v >= self.min_value
    }
}

/// Red plates render inside H ∈ [340°, 360°) ∪ [0°, 22°], S ≥ 0.5, V ≥ 0.25 under every
/// lighting from ambient 0.5 to 1.3 with glare (the `plates_stay_inside…` test).
pub const PLATE_HSV_RED: HsvRange = HsvRange {
    hue_from: 340.0,
    hue_to: 22.0,
    min_saturation: 0.5,
    min_value: 0.25,
};
/// Green plates: H ∈ [100°, 170°], S ≥ 0.5, V ≥ 0.25.
pub const PLATE_HSV_GREEN: HsvRange = HsvRange {
    hue_from: 100.0,
    hue_to: 170.0,
    min_saturation: 0.5,
    min_value: 0.25,
};

/// Radius of a target's top plate `[m]`.
pub const PLATE_RADIUS: f64 = 0.15;

/// One robot as drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotShape {
    /// Robot id.
    pub id: u32,
    /// `msgs::robot_kind`.
    pub kind: u32,
    /// `msgs::color`.
    pub color: u32,
    /// Centre, world ENU `[m]`.
    pub position: [f64; 2],
    /// Body radius `[m]`.
    pub radius: f64,
    /// Height of the top `[m]`.
    pub height: f64,
    /// Plate radius `[m]` (0: none).
    pub plate_radius: f64,
    /// Pole radius `[m]`.
    pub pole_radius: f64,
    /// Height of the pole's top above the floor `[m]` (0: no pole).
    pub pole_height: f64,
}

/// What is on the field at one instant.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scene {
    /// The robots still on the field.
    pub robots: Vec<RobotShape>,
}

impl Scene {
    /// The robots of a truth message (removed ones left out), with the simulator's dimensions.
    pub fn from_truth(t: &msgs::Truth) -> Scene {
        Scene::from_truth_at(t, 0.0)
    }

    /// As [`Scene::from_truth`], each robot carried `dt` `[s]` along its velocity (negative:
    /// back in time), for a frame whose time falls between two ticks.
    pub fn from_truth_at(t: &msgs::Truth, dt: f64) -> Scene {
        let n = (t.robot_count as usize).min(t.robots.len());
        let robots = t.robots[..n]
            .iter()
            .filter(|r| r.mode != msgs::robot_mode::LEFT_FIELD)
            .map(|r| {
                let target = r.kind == msgs::robot_kind::TARGET;
                RobotShape {
                    id: r.id,
                    kind: r.kind,
                    color: r.color,
                    position: [
                        r.position[0] as f64 + r.velocity[0] as f64 * dt,
                        r.position[1] as f64 + r.velocity[1] as f64 * dt,
                    ],
                    radius: arena_sim::world::ROBOT_RADIUS as f64,
                    height: arena_sim::world::ROBOT_TOP as f64,
                    plate_radius: if target { PLATE_RADIUS } else { 0.0 },
                    pole_radius: arena_sim::world::POLE_RADIUS as f64,
                    pole_height: if target { 0.0 } else { r.pole_height as f64 },
                }
            })
            .collect();
        Scene { robots }
    }
}

/// One frame to render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Request {
    /// Index of the camera in the renderer's list.
    pub camera: usize,
    /// Camera pose at the start of the exposure.
    pub start: CameraPose,
    /// Camera pose at its end (the same as `start` for a still camera).
    pub end: CameraPose,
    /// Frame counter of this camera (seeds its noise and exposure) `[-]`.
    pub frame: u64,
}

/// A rendered frame, borrowed from the mapped readback buffer.
#[derive(Debug)]
pub struct FrameView<'a> {
    /// Index of the request it answers.
    pub request: usize,
    /// Index of the camera.
    pub camera: usize,
    /// Pixels, rows top to bottom, tightly packed (`width × bpp` per row).
    pub pixels: &'a [u8],
    /// Exposure gain applied to this frame `[-]`.
    pub gain: f32,
    /// Depth along the optical axis per pixel `[m]` (+∞: nothing hit), when asked.
    pub depth: Option<&'a [f32]>,
    /// Object id per pixel ([`id`]), when asked.
    pub ids: Option<&'a [u32]>,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    r0x: [f32; 4],
    r0y: [f32; 4],
    r0z: [f32; 4],
    p0: [f32; 4],
    r1x: [f32; 4],
    r1y: [f32; 4],
    r1z: [f32; 4],
    p1: [f32; 4],
    size: [u32; 4],
    offsets: [u32; 4],
    effects: [f32; 4],
    light: [f32; 4],
    lamps: [f32; 4],
    arena: [f32; 4],
    arena2: [f32; 4],
    seeds: [u32; 4],
    intrinsics: [f32; 4],
    distortion: [f32; 4],
    distortion2: [f32; 4],
    inverse: [f32; 4],
    boxes: [[u32; 4]; 16],
    robots: [GpuRobot; MAX_CULL],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GpuRobot {
    body: [f32; 4],
    plate: [f32; 4],
    pole: [f32; 4],
    color: [f32; 4],
}

const PARAMS_STRIDE: u64 = 2048;
/// Bytes of tile masks per camera (one `u32` per 16 × 16 pixel tile; a uniform binding).
const TILE_STRIDE: u64 = 32768;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    All,
    Shade,
    Readback,
}
const MAX_CULL: usize = 16;
const NO_TRUTH: u32 = u32::MAX;

struct CameraSlot {
    cam: RenderCamera,
    lens: lens::Lens,
    /// First row of this camera in the ray table.
    lut_row: u32,
    out_offset: u64,
    truth_offset: u64,
    tile_offset: u32,
    /// Half-angle of the cone holding every ray of the camera `[rad]`.
    half_angle: f64,
}

/// The renderer: a wgpu device, the ray-casting pipeline and the rig's buffers.
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter: String,
    software: bool,
    /// Mono without and with the truth buffers, then colour without and with.
    pipelines: [wgpu::ComputePipeline; 4],
    layout: wgpu::BindGroupLayout,
    params: wgpu::Buffer,
    out: wgpu::Buffer,
    lut_view: wgpu::TextureView,
    tiles: wgpu::Buffer,
    tile_masks: Vec<u32>,
    readback: wgpu::Buffer,
    truth: Option<TruthBuffers>,
    bind: wgpu::BindGroup,
    errors: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
    slots: Vec<CameraSlot>,
    arena: ArenaLook,
    effects: Effects,
    lighting: Lighting,
    seed: u64,
}

struct TruthBuffers {
    bind: wgpu::BindGroup,
    depth: wgpu::Buffer,
    ids: wgpu::Buffer,
    depth_rb: wgpu::Buffer,
    ids_rb: wgpu::Buffer,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("adapter", &self.adapter)
            .field("cameras", &self.slots.len())
            .finish()
    }
}

fn check(errors: &std::sync::Mutex<Vec<String>>) -> Result<(), RenderError> {
    let mut g = errors
        .lock()
        .map_err(|_| RenderError::Gpu("error log poisoned".into()))?;
    if g.is_empty() {
        Ok(())
    } else {
        Err(RenderError::Gpu(std::mem::take(&mut *g).join("; ")))
    }
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn v4(v: Vector3<f64>, w: f32) -> [f32; 4] {
    [v.x as f32, v.y as f32, v.z as f32, w]
}

impl Renderer {
    /// Opens the first adapter wgpu offers (a real GPU when present, else lavapipe) and
    /// prepares the rig. `seed` seeds the sensor noise. Widths must be multiples of 4.
    pub fn new(
        cameras: Vec<RenderCamera>,
        arena: ArenaLook,
        effects: Effects,
        lighting: Lighting,
        seed: u64,
    ) -> Result<Renderer, RenderError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends: wgpu::Backends::VULKAN,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
            ..Default::default()
        }))
        .map_err(|e| RenderError::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        let name = format!("{} ({:?}, {})", info.name, info.device_type, info.driver);
        let software = info.device_type == wgpu::DeviceType::Cpu;
        let mut slots = Vec::new();
        let (mut out_len, mut px_len) = (0u64, 0u64);
        let mut tile_len = 0u32;
        let (mut lut_rows, mut lut_width) = (0u32, 0u32);
        for cam in cameras {
            let k = Self::effective_intrinsics(&cam, &effects);
            let name = cam.model.name.clone();
            if k.width % 4 != 0 || k.width == 0 || k.height == 0 {
                return Err(RenderError::Camera {
                    camera: name,
                    why: format!("width {} px must be a positive multiple of 4", k.width),
                });
            }
            if cam.pixel_format != msgs::pixel_format::MONO8
                && cam.pixel_format != msgs::pixel_format::RGB8
            {
                return Err(RenderError::Camera {
                    camera: name,
                    why: format!("pixel format {} is not mono8 or rgb8", cam.pixel_format),
                });
            }
            k.validate(&name).map_err(|e| RenderError::Camera {
                camera: name.clone(),
                why: e.to_string(),
            })?;
            let (lens, half_angle) =
                lens::Lens::fit(&k, effects.vignetting).map_err(|e| RenderError::Camera {
                    camera: name.clone(),
                    why: e.to_string(),
                })?;
            let tiles = k.width.div_ceil(16) * k.height.div_ceil(16);
            if tiles as u64 * 4 > TILE_STRIDE {
                return Err(RenderError::Camera {
                    camera: name,
                    why: format!(
                        "{} x {} px is {tiles} tiles of 16 x 16, the renderer holds {}",
                        k.width,
                        k.height,
                        TILE_STRIDE / 4
                    ),
                });
            }
            let bytes = cam.frame_bytes() as u64;
            let px = k.width as u64 * k.height as u64;
            slots.push(CameraSlot {
                cam,
                lens,
                lut_row: lut_rows,
                out_offset: out_len,
                truth_offset: px_len,
                tile_offset: tile_len,
                half_angle,
            });
            out_len += bytes;
            px_len += px;
            lut_rows += k.height;
            lut_width = lut_width.max(k.width);
            tile_len += (TILE_STRIDE / 4) as u32;
        }
        if slots.is_empty() {
            return Err(RenderError::Request("no cameras to render".into()));
        }
        let limits = adapter.limits();
        if limits.max_storage_buffers_per_shader_stage < 3 {
            return Err(RenderError::Device {
                adapter: name,
                reason: format!(
                    "it allows {} storage buffers per compute shader, the renderer needs 3",
                    limits.max_storage_buffers_per_shader_stage
                ),
            });
        }
        if (limits.max_uniform_buffer_binding_size as u64) < TILE_STRIDE {
            return Err(RenderError::Device {
                adapter: name,
                reason: format!(
                    "it allows uniform bindings of {} bytes, the renderer needs {TILE_STRIDE}",
                    limits.max_uniform_buffer_binding_size
                ),
            });
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("m7 render"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| RenderError::Device {
            adapter: name.clone(),
            reason: e.to_string(),
        })?;
        // Validation errors land here instead of wgpu's default panic; checked after each step.
        let errors = std::sync::Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
        let sink = errors.clone();
        device.on_uncaptured_error(std::sync::Arc::new(move |e: wgpu::Error| {
            if let Ok(mut g) = sink.lock() {
                g.push(e.to_string());
            }
        }));
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("camera.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("camera.wgsl").into()),
        });
        let storage = |binding, read_only| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("camera"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: true,
                        min_binding_size: wgpu::BufferSize::new(
                            std::mem::size_of::<Params>() as u64
                        ),
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: true,
                        min_binding_size: wgpu::BufferSize::new(TILE_STRIDE),
                    },
                    count: None,
                },
                storage(2, false),
                storage(3, false),
                storage(4, false),
                wgpu::BindGroupLayoutEntry {
                    binding: 5,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
            ],
        });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("camera"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let multi = if effects.motion_blur || effects.samples > 1 {
            1.0
        } else {
            0.0
        };
        let pipelines = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)].map(|(truth, rgb)| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some("camera"),
                layout: Some(&pl),
                module: &shader,
                entry_point: Some("main"),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &[("MULTI_SAMPLE", multi), ("TRUTH", truth), ("RGB", rgb)],
                    ..Default::default()
                },
                cache: None,
            })
        });
        check(&errors)?;
        let buffer = |label, size: u64, usage| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: size.max(16).next_multiple_of(4),
                usage,
                mapped_at_creation: false,
            })
        };
        use wgpu::BufferUsages as U;
        let params = buffer(
            "params",
            PARAMS_STRIDE * slots.len() as u64,
            U::UNIFORM | U::COPY_DST,
        );

        let out = buffer("pixels", out_len, U::STORAGE | U::COPY_SRC);
        let tiles = buffer("tiles", tile_len as u64 * 4, U::UNIFORM | U::COPY_DST);
        // The per-pixel rays (x, y, angular size, vignetting) of every camera, one row block per
        // camera: a texture, because on a CPU driver texel fetches are gathers while
        // storage-buffer reads are a loop over the lanes.
        if lut_rows > limits.max_texture_dimension_2d || lut_width > limits.max_texture_dimension_2d
        {
            return Err(RenderError::Device {
                adapter: name,
                reason: format!(
                    "the rig's ray table is {lut_width} x {lut_rows} texels, textures may have {} a side",
                    limits.max_texture_dimension_2d
                ),
            });
        }
        let lut_tex = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("rays"),
            size: wgpu::Extent3d {
                width: lut_width,
                height: lut_rows,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba32Float,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        for slot in &slots {
            let k = &slot.cam.model.intrinsics;
            let mut rows = vec![[0f32; 4]; (k.width * k.height) as usize];
            for v in 0..k.height {
                for u in 0..k.width {
                    let r = slot.lens.ray(u, v);
                    rows[(v * k.width + u) as usize] = [r.n[0], r.n[1], r.alpha, r.vignetting];
                }
            }
            queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture: &lut_tex,
                    mip_level: 0,
                    origin: wgpu::Origin3d {
                        x: 0,
                        y: slot.lut_row,
                        z: 0,
                    },
                    aspect: wgpu::TextureAspect::All,
                },
                bytemuck::cast_slice(&rows),
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(k.width * 16),
                    rows_per_image: Some(k.height),
                },
                wgpu::Extent3d {
                    width: k.width,
                    height: k.height,
                    depth_or_array_layers: 1,
                },
            );
        }
        let lut_view = lut_tex.create_view(&wgpu::TextureViewDescriptor::default());
        let readback = buffer("readback", out_len, U::MAP_READ | U::COPY_DST);
        // Depth and ids are bound to a stub until truth is first asked for.
        let stub = buffer("no truth", 16, U::STORAGE);
        let bind = Self::bind_group(
            &device, &layout, &params, &tiles, &out, &stub, &stub, &lut_view,
        );
        check(&errors)?;
        Ok(Renderer {
            bind,
            device,
            queue,
            adapter: name,
            software,
            pipelines,
            layout,
            params,
            out,
            lut_view,
            tiles,
            tile_masks: vec![0; tile_len as usize],
            readback,
            truth: None,
            errors,
            slots,
            arena,
            effects,
            lighting,
            seed,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn bind_group(
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        params: &wgpu::Buffer,
        tiles: &wgpu::Buffer,
        out: &wgpu::Buffer,
        depth: &wgpu::Buffer,
        ids: &wgpu::Buffer,
        lut: &wgpu::TextureView,
    ) -> wgpu::BindGroup {
        fn entry(binding: u32, buffer: &wgpu::Buffer) -> wgpu::BindGroupEntry<'_> {
            wgpu::BindGroupEntry {
                binding,
                resource: buffer.as_entire_binding(),
            }
        }
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("camera"),
            layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: params,
                        offset: 0,
                        size: wgpu::BufferSize::new(std::mem::size_of::<Params>() as u64),
                    }),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: tiles,
                        offset: 0,
                        size: wgpu::BufferSize::new(TILE_STRIDE),
                    }),
                },
                entry(2, out),
                entry(3, depth),
                entry(4, ids),
                wgpu::BindGroupEntry {
                    binding: 5,
                    resource: wgpu::BindingResource::TextureView(lut),
                },
            ],
        })
    }

    /// The intrinsics a camera renders with: its own, without distortion when that effect is
    /// off. Frame headers must publish these.
    pub fn effective_intrinsics(cam: &RenderCamera, effects: &Effects) -> camera::Intrinsics {
        let mut k = cam.model.intrinsics;
        if !effects.distortion {
            k.distortion = [0.0; 5];
        }
        k
    }

    /// The intrinsics camera `i` renders with.
    pub fn intrinsics(&self, i: usize) -> Option<camera::Intrinsics> {
        self.slots
            .get(i)
            .map(|s| Self::effective_intrinsics(&s.cam, &self.effects))
    }

    /// The cameras, in order.
    pub fn cameras(&self) -> impl Iterator<Item = &RenderCamera> {
        self.slots.iter().map(|s| &s.cam)
    }

    /// Whether the adapter is a CPU (software) one, such as lavapipe.
    pub fn is_software(&self) -> bool {
        self.software
    }

    /// The adapter in use (name, type, driver).
    pub fn adapter(&self) -> &str {
        &self.adapter
    }

    /// The exposure gain of frame `frame` of camera `i` (log-normal, seeded) `[-]`.
    pub fn gain(&self, i: usize, frame: u64) -> f32 {
        let s = self.effects.exposure_variation as f64;
        if s == 0.0 {
            return 1.0;
        }
        let h = splitmix(self.seed ^ splitmix(((i as u64) << 48) ^ frame ^ 0xA5A5));
        let h2 = splitmix(h);
        let u1 = ((h >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        let u2 = (h2 >> 11) as f64 / (1u64 << 53) as f64;
        let n = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        (s * n).exp() as f32
    }

    fn cull(&self, slot: &CameraSlot, poses: [&CameraPose; 2], scene: &Scene) -> Vec<u32> {
        let mut list = Vec::new();
        for (k, r) in scene.robots.iter().enumerate() {
            let top = r.height.max(r.pole_height);
            let centre = nalgebra::Point3::new(r.position[0], r.position[1], 0.5 * top);
            let radius = (r.radius * r.radius + 0.25 * top * top).sqrt();
            let visible = poses.iter().any(|pose| {
                let c = pose.to_camera(centre);
                let dist = c.norm();
                if dist <= radius {
                    return true;
                }
                let off_axis = (c.z / dist).clamp(-1.0, 1.0).acos();
                off_axis <= slot.half_angle + (radius / dist).asin() + 1e-3
            });
            if visible {
                list.push(k as u32);
            }
        }
        list
    }

    /// A conservative pixel box of a robot (body and pole) in a camera for both poses: the
    /// projections of points around its top and bottom rims, plus 2 px; the whole image when a
    /// point falls behind the camera or outside the model's invertible region.
    fn pixel_box(k: &camera::Intrinsics, poses: [&CameraPose; 2], r: &RobotShape) -> [u32; 4] {
        let full = [0, 0, k.width - 1, k.height - 1];
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        let top = r.height.max(r.pole_height);
        for pose in poses {
            for z in [0.0, r.height, top] {
                for i in 0..24 {
                    let a = std::f64::consts::TAU * i as f64 / 24.0;
                    // The polygon circumscribes the circle: radius / cos(π / 24).
                    let rad = r.radius / (std::f64::consts::PI / 24.0).cos();
                    let p = nalgebra::Point3::new(
                        r.position[0] + rad * a.cos(),
                        r.position[1] + rad * a.sin(),
                        z,
                    );
                    let c = pose.to_camera(p);
                    if c.z < 1e-3 {
                        return full;
                    }
                    let (xn, yn) = (c.x / c.z, c.y / c.z);
                    // Beyond the image's ray cone the radial model may fold: be conservative.
                    if (xn * xn + yn * yn).sqrt().atan()
                        > 1.2 * k.hfov_deg().unwrap_or(180.0).to_radians()
                    {
                        return full;
                    }
                    let Some(px) = k.project(c) else { return full };
                    x0 = x0.min(px[0]);
                    y0 = y0.min(px[1]);
                    x1 = x1.max(px[0]);
                    y1 = y1.max(px[1]);
                }
            }
        }
        let clamp = |v: f64, hi: u32| v.clamp(0.0, hi as f64) as u32;
        if x1 < -2.0 || y1 < -2.0 || x0 > k.width as f64 + 1.0 || y0 > k.height as f64 + 1.0 {
            // Entirely outside: an empty box.
            return [1, 1, 0, 0];
        }
        [
            clamp((x0 - 2.0).floor(), k.width - 1),
            clamp((y0 - 2.0).floor(), k.height - 1),
            clamp((x1 + 2.0).ceil(), k.width - 1),
            clamp((y1 + 2.0).ceil(), k.height - 1),
        ]
    }

    fn ensure_truth(&mut self) {
        if self.truth.is_some() {
            return;
        }
        let px: u64 = self
            .slots
            .iter()
            .map(|s| {
                let k = &s.cam.model.intrinsics;
                k.width as u64 * k.height as u64
            })
            .sum();
        use wgpu::BufferUsages as U;
        let make = |label, usage| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: (px * 4).max(16),
                usage,
                mapped_at_creation: false,
            })
        };
        let depth = make("depth", U::STORAGE | U::COPY_SRC);
        let ids = make("ids", U::STORAGE | U::COPY_SRC);
        let bind = Self::bind_group(
            &self.device,
            &self.layout,
            &self.params,
            &self.tiles,
            &self.out,
            &depth,
            &ids,
            &self.lut_view,
        );
        self.truth = Some(TruthBuffers {
            bind,
            depth,
            ids,
            depth_rb: make("depth readback", U::MAP_READ | U::COPY_DST),
            ids_rb: make("ids readback", U::MAP_READ | U::COPY_DST),
        });
    }

    /// Renders `requests` (each camera at most once) of `scene` in one submission and hands
    /// every frame to `sink`, in request order; with `truth`, depth and ids too.
    pub fn render(
        &mut self,
        scene: &Scene,
        requests: &[Request],
        truth: bool,
        sink: impl FnMut(FrameView<'_>),
    ) -> Result<(), RenderError> {
        self.run(scene, requests, truth, Phase::All, sink)
    }

    /// Benchmarks: only the shading of `requests` (dispatch and wait, nothing read back).
    pub fn shade_only(&mut self, scene: &Scene, requests: &[Request]) -> Result<(), RenderError> {
        self.run(scene, requests, false, Phase::Shade, |_| {})
    }

    /// Benchmarks: only the readback of the cameras of `requests` (copy, map, hand to `sink`)
    /// of whatever was shaded last.
    pub fn readback_only(
        &mut self,
        requests: &[Request],
        sink: impl FnMut(FrameView<'_>),
    ) -> Result<(), RenderError> {
        self.run(&Scene::default(), requests, false, Phase::Readback, sink)
    }

    fn run(
        &mut self,
        scene: &Scene,
        requests: &[Request],
        truth: bool,
        phase: Phase,
        mut sink: impl FnMut(FrameView<'_>),
    ) -> Result<(), RenderError> {
        if requests.is_empty() {
            return Ok(());
        }
        let mut seen = vec![false; self.slots.len()];
        for r in requests {
            if r.camera >= self.slots.len() {
                return Err(RenderError::Request(format!(
                    "camera index {} out of range (the rig has {})",
                    r.camera,
                    self.slots.len()
                )));
            }
            if std::mem::replace(&mut seen[r.camera], true) {
                return Err(RenderError::Request(format!(
                    "camera `{}` requested twice in one call",
                    self.slots[r.camera].cam.model.name
                )));
            }
        }
        if scene.robots.len() > msgs::MAX_ROBOTS {
            return Err(RenderError::Request(format!(
                "{} robots in the scene, at most {}",
                scene.robots.len(),
                msgs::MAX_ROBOTS
            )));
        }
        if truth {
            self.ensure_truth();
        }
        // Robots.
        let gpu: Vec<GpuRobot> = scene
            .robots
            .iter()
            .map(|r| {
                let plate = match r.color {
                    msgs::color::RED => RED_PLATES[((r.id / 2) % 2) as usize],
                    msgs::color::GREEN => GREEN_PLATE,
                    _ => [0.0; 3],
                };
                let body = if r.kind == msgs::robot_kind::TARGET {
                    [0.62, 0.62, 0.60]
                } else {
                    [0.33, 0.33, 0.35]
                };
                GpuRobot {
                    body: [
                        r.position[0] as f32,
                        r.position[1] as f32,
                        r.radius as f32,
                        r.height as f32,
                    ],
                    plate: [plate[0], plate[1], plate[2], r.plate_radius as f32],
                    pole: [
                        r.pole_radius as f32,
                        r.pole_height as f32,
                        if r.kind == msgs::robot_kind::TARGET {
                            1.0
                        } else {
                            2.0
                        },
                        r.id as f32,
                    ],
                    color: [body[0], body[1], body[2], 0.0],
                }
            })
            .collect();
        // Per-request parameters.
        let mut params = vec![0u8; PARAMS_STRIDE as usize * requests.len()];
        let mut tiles = std::mem::take(&mut self.tile_masks);
        let mut touched = Vec::with_capacity(requests.len());
        let mut gains = Vec::with_capacity(requests.len());
        let (e, l, a) = (self.effects, self.lighting, self.arena);
        for (n, r) in requests.iter().enumerate() {
            let slot = &self.slots[r.camera];
            let k = &slot.cam.model.intrinsics;
            let mut cull = self.cull(slot, [&r.start, &r.end], scene);
            if cull.len() > MAX_CULL {
                // More robots in view than the shader's list holds: keep the nearest.
                let c = r.start.position;
                cull.sort_by(|&x, &y| {
                    let d = |i: u32| {
                        let p = scene.robots[i as usize].position;
                        (p[0] - c.x).hypot(p[1] - c.y)
                    };
                    d(x).total_cmp(&d(y))
                });
                cull.truncate(MAX_CULL);
            }
            let mut boxes = [[0u32; 4]; 16];
            let mut robots = [GpuRobot::zeroed(); MAX_CULL];
            for (i, c) in cull.iter().enumerate() {
                robots[i] = gpu[*c as usize];
                boxes[i] = Self::pixel_box(k, [&r.start, &r.end], &scene.robots[*c as usize]);
            }
            // Tile masks: bit i where culled robot i's box meets the tile.
            let (tw, th) = (k.width.div_ceil(16), k.height.div_ceil(16));
            let base = slot.tile_offset as usize;
            tiles[base..base + (tw * th) as usize].fill(0);
            for (i, b) in boxes.iter().take(cull.len()).enumerate() {
                if b[0] > b[2] || b[1] > b[3] {
                    continue;
                }
                for ty in b[1] / 16..=b[3] / 16 {
                    for tx in b[0] / 16..=b[2] / 16 {
                        tiles[base + (ty * tw + tx) as usize] |= 1 << i;
                    }
                }
            }
            touched.push((base, (tw * th) as usize));
            let gain = self.gain(r.camera, r.frame);
            gains.push(gain);
            let (end_r, end_p) = if e.motion_blur {
                (r.end.rotation, r.end.position)
            } else {
                (r.start.rotation, r.start.position)
            };
            let m0 = r.start.rotation.matrix();
            let m1 = end_r.matrix();
            let samples = if e.motion_blur {
                e.samples.max(2)
            } else {
                e.samples.max(1)
            };
            let noise_seed =
                splitmix(self.seed ^ splitmix(((r.camera as u64) << 40) ^ r.frame)) as u32;
            let p = Params {
                r0x: v4(m0.column(0).into(), 0.0),
                r0y: v4(m0.column(1).into(), 0.0),
                r0z: v4(m0.column(2).into(), 0.0),
                p0: v4(r.start.position, 0.0),
                r1x: v4(m1.column(0).into(), 0.0),
                r1y: v4(m1.column(1).into(), 0.0),
                r1z: v4(m1.column(2).into(), 0.0),
                p1: v4(end_p, 0.0),
                size: [k.width, k.height, slot.cam.pixel_format, samples],
                offsets: [
                    slot.lut_row,
                    (slot.out_offset / 4) as u32,
                    if truth {
                        slot.truth_offset as u32
                    } else {
                        NO_TRUTH
                    },
                    cull.len() as u32,
                ],
                effects: [gain, e.vignetting, e.read_noise, 0.0],
                light: [l.ambient, l.side, l.reflection, l.lamp_intensity],
                lamps: [l.lamp_spacing, l.lamp_height, l.lamp_exponent, l.fresnel_f0],
                arena: [
                    a.size as f32,
                    a.grid_spacing as f32,
                    0.5 * a.line_width as f32,
                    a.pad_half_size as f32,
                ],
                arena2: [a.node_radius as f32, a.floor_noise as f32, 0.0, 0.0],
                seeds: [noise_seed, tw, 0, 0],
                intrinsics: slot.lens.intrinsics,
                distortion: [
                    slot.lens.distortion[0],
                    slot.lens.distortion[1],
                    slot.lens.distortion[2],
                    slot.lens.distortion[3],
                ],
                distortion2: [slot.lens.distortion[4], slot.lens.vignetting, 0.0, 0.0],
                inverse: slot.lens.inverse,
                boxes,
                robots,
            };
            let at = n * PARAMS_STRIDE as usize;
            params[at..at + std::mem::size_of::<Params>()].copy_from_slice(bytemuck::bytes_of(&p));
        }
        self.queue.write_buffer(&self.params, 0, &params);
        for (base, n) in touched {
            self.queue.write_buffer(
                &self.tiles,
                base as u64 * 4,
                bytemuck::cast_slice(&tiles[base..base + n]),
            );
        }
        self.tile_masks = tiles;
        let bind = match &self.truth {
            Some(t) => &t.bind,
            None => &self.bind,
        };
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("cameras"),
            });
        if phase != Phase::Readback {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("cameras"),
                timestamp_writes: None,
            });
            for (n, r) in requests.iter().enumerate() {
                let slot = &self.slots[r.camera];
                let rgb = slot.cam.pixel_format == msgs::pixel_format::RGB8;
                pass.set_pipeline(&self.pipelines[usize::from(truth) + 2 * usize::from(rgb)]);
                let k = &slot.cam.model.intrinsics;
                pass.set_bind_group(
                    0,
                    bind,
                    &[
                        (n as u64 * PARAMS_STRIDE) as u32,
                        (slot.tile_offset as u64 * 4) as u32,
                    ],
                );
                // One workgroup per 16 × 16 tile (4 × 16 invocations of 4 pixels).
                pass.dispatch_workgroups(k.width.div_ceil(16), k.height.div_ceil(16), 1);
            }
        }
        for r in requests.iter().filter(|_| phase != Phase::Shade) {
            let s = &self.slots[r.camera];
            let bytes = s.cam.frame_bytes() as u64;
            enc.copy_buffer_to_buffer(&self.out, s.out_offset, &self.readback, s.out_offset, bytes);
            if let Some(t) = &self.truth
                && truth
            {
                let k = &s.cam.model.intrinsics;
                let n = k.width as u64 * k.height as u64 * 4;
                let o = s.truth_offset * 4;
                enc.copy_buffer_to_buffer(&t.depth, o, &t.depth_rb, o, n);
                enc.copy_buffer_to_buffer(&t.ids, o, &t.ids_rb, o, n);
            }
        }
        self.queue.submit([enc.finish()]);
        check(&self.errors)?;
        if phase == Phase::Shade {
            self.device
                .poll(wgpu::PollType::wait_indefinitely())
                .map_err(|e| RenderError::Gpu(e.to_string()))?;
            return Ok(());
        }
        let mut maps = vec![&self.readback];
        if truth && let Some(t) = &self.truth {
            maps.push(&t.depth_rb);
            maps.push(&t.ids_rb);
        }
        let failed = std::sync::Arc::new(std::sync::Mutex::new(None::<String>));
        for b in &maps {
            let f = failed.clone();
            b.slice(..).map_async(wgpu::MapMode::Read, move |r| {
                if let Err(e) = r
                    && let Ok(mut g) = f.lock()
                {
                    *g = Some(e.to_string());
                }
            });
        }
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| RenderError::Gpu(e.to_string()))?;
        if let Some(e) = failed.lock().ok().and_then(|g| g.clone()) {
            for b in &maps {
                b.unmap();
            }
            return Err(RenderError::Gpu(format!(
                "reading the frames back failed: {e}"
            )));
        }
        let handed = (|| -> Result<(), RenderError> {
            let gpu = |e: wgpu::MapRangeError| RenderError::Gpu(format!("mapped range: {e}"));
            let px = self.readback.slice(..).get_mapped_range().map_err(gpu)?;
            let tv = match (&self.truth, truth) {
                (Some(t), true) => Some((
                    t.depth_rb.slice(..).get_mapped_range().map_err(gpu)?,
                    t.ids_rb.slice(..).get_mapped_range().map_err(gpu)?,
                )),
                _ => None,
            };
            for (n, r) in requests.iter().enumerate() {
                let s = &self.slots[r.camera];
                let o = s.out_offset as usize;
                let k = &s.cam.model.intrinsics;
                let npx = k.width as usize * k.height as usize;
                let to = s.truth_offset as usize * 4;
                let (depth, ids) = match &tv {
                    Some((d, i)) => (
                        Some(bytemuck::cast_slice::<u8, f32>(&d[to..to + npx * 4])),
                        Some(bytemuck::cast_slice::<u8, u32>(&i[to..to + npx * 4])),
                    ),
                    None => (None, None),
                };
                sink(FrameView {
                    request: n,
                    camera: r.camera,
                    pixels: &px[o..o + s.cam.frame_bytes()],
                    gain: gains[n],
                    depth,
                    ids,
                });
            }
            Ok(())
        })();
        for b in &maps {
            b.unmap();
        }
        handed
    }
}
