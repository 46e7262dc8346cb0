//! A short rendered flight for the VIO's bench and tests: the renderer's `down` frames at
//! 150 Hz (seed 1's arena at 10 s, robots standing), the IMU at 200 Hz and the rangefinder at
//! 50 Hz synthesised from the same path: 0.6 s hovering at 2.5 m (the pipeline initialises),
//! then a smooth start to 1 m/s east with a 0.2 rad/s yaw rate.
#![allow(dead_code)]

use nalgebra::{UnitQuaternion, Vector3};
use render::scenes;
use std::hint::black_box;
use vio::VioPipeline;

/// The `down` camera's rate `[Hz]`.
pub const FRAME_HZ: f64 = 150.0;
/// The hover before the flight `[s]`.
pub const HOVER: f64 = 0.6;

/// Position `[m]`, velocity `[m/s]`, acceleration `[m/s²]` (world ENU) and yaw `[rad]`, yaw
/// rate `[rad/s]` at `t` `[s]`.
pub fn path(t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>, f64, f64) {
    let p0 = Vector3::new(6.0, 5.0, 2.5);
    let (v, w) = (1.0, 0.2);
    let tau = ((t - HOVER) / 1.0).clamp(0.0, 1.0);
    let (x, vx, ax) = if t < HOVER {
        (0.0, 0.0, 0.0)
    } else if tau < 1.0 {
        (
            v * (tau.powi(3) - 0.5 * tau.powi(4)),
            v * (3.0 * tau * tau - 2.0 * tau.powi(3)),
            v * (6.0 * tau - 6.0 * tau * tau),
        )
    } else {
        (v * (0.5 + (t - HOVER - 1.0)), v, 0.0)
    };
    // Yaw follows the same smooth start at w.
    let (yaw, rate) = if t < HOVER {
        (0.0, 0.0)
    } else if tau < 1.0 {
        (
            w * (tau.powi(3) - 0.5 * tau.powi(4)),
            w * (3.0 * tau * tau - 2.0 * tau.powi(3)),
        )
    } else {
        (w * (0.5 + (t - HOVER - 1.0)), w)
    };
    (
        p0 + Vector3::new(x, 0.0, 0.0),
        Vector3::new(vx, 0.0, 0.0),
        Vector3::new(ax, 0.0, 0.0),
        yaw,
        rate,
    )
}

/// One recorded input.
pub enum Input {
    /// An IMU sample.
    Imu(msgs::Imu),
    /// A rangefinder reading.
    Range(msgs::Range),
    /// A frame.
    Frame(msgs::FrameHeader, Vec<u8>),
}

/// Renders the flight up to `end` `[s]`.
pub fn record(end: f64) -> (Vec<Input>, camera::CameraModel) {
    let (mut r, cams) = scenes::asset_renderer(1).expect("a wgpu adapter to render the frames");
    let down = cams.iter().position(|c| c.model.name == "down").unwrap();
    let model = cams[down].model.clone();
    let k = model.intrinsics;
    let scene = scenes::arena_scene(1, 10.0);
    let mut inputs = Vec::new();
    // Events on a 1 kHz grid: IMU every 5 ms, range every 20 ms, a frame at each k / 150 s.
    let mut next_frame = 0.0;
    let mut frame = 0u64;
    for ms in 0..=((end * 1000.0) as u64) {
        let t = ms as f64 * 1e-3;
        let ns = ms * 1_000_000;
        let (p, _, a, yaw, rate) = path(t);
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        if ms % 5 == 0 {
            let f = q.inverse() * (a + Vector3::new(0.0, 0.0, msgs::GRAVITY));
            inputs.push(Input::Imu(msgs::Imu {
                header: msgs::Header {
                    stamp_ns: ns,
                    ..Default::default()
                },
                accel: [f.x as f32, f.y as f32, f.z as f32],
                gyro: [0.0, 0.0, rate as f32],
                temperature: f32::NAN,
                reserved: 0,
            }));
        }
        if ms % 20 == 0 {
            inputs.push(Input::Range(msgs::Range {
                header: msgs::Header {
                    stamp_ns: ns,
                    ..Default::default()
                },
                distance: (p.z - 0.15) as f32,
                min_distance: 0.05,
                max_distance: 40.0,
                sigma: 0.025,
            }));
        }
        if t + 1e-9 >= next_frame {
            next_frame += 1.0 / FRAME_HZ;
            let pose = scenes::pose_of(&cams[down], [p.x, p.y, p.z], 0.0, 0.0, yaw);
            let req = render::Request {
                camera: down,
                start: pose,
                end: pose,
                frame,
            };
            frame += 1;
            let mut px = Vec::new();
            r.render(&scene, &[req], false, |f| px = f.pixels.to_vec())
                .unwrap();
            let header = msgs::FrameHeader {
                header: msgs::Header {
                    stamp_ns: ns,
                    ..Default::default()
                },
                camera_id: msgs::camera_id::DOWN,
                width: k.width,
                height: k.height,
                stride: k.width,
                pixel_format: msgs::pixel_format::MONO8,
                ..Default::default()
            };
            inputs.push(Input::Frame(header, px));
        }
    }
    (inputs, model)
}

/// Feeds one input; true for a frame.
pub fn feed(vio: &mut VioPipeline, input: &Input) -> bool {
    match input {
        Input::Imu(m) => vio.on_imu(m),
        Input::Range(m) => vio.on_range(m),
        Input::Frame(h, px) => {
            black_box(vio.on_frame(h, px));
            return true;
        }
    }
    false
}
