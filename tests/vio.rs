//! The VIO on a rendered flight (`tests/common/vio_flight.rs`: 2.2 s, a hover then 1 m/s with
//! a 0.2 rad/s yaw rate) against the flight's truth: clean, and with the faults the vehicle
//! sees (10 % of the frames dropped, NaN and spiking IMU samples, rangefinder dropouts and
//! readings off a robot's top): counted, survived, no jump.

#[path = "common/vio_flight.rs"]
mod flight;

use flight::{HOVER, Input, feed, path, record};
use nalgebra::{UnitQuaternion, Vector3};
use vio::VioPipeline;
use vio::pipeline::{LaunchPose, VioConfig};

fn pipeline(model: camera::CameraModel) -> VioPipeline {
    let launch = LaunchPose {
        position: Vector3::new(6.0, 5.0, 0.0),
        yaw: 0.0,
    };
    VioPipeline::new(model, VioConfig::default(), launch).unwrap()
}

/// Position error `[m]` and yaw error `[deg]` at the end; the largest step between two
/// consecutive odometry positions beyond what the true motion explains `[m]`.
fn errors(v: &VioPipeline, end: f64) -> (f64, f64) {
    let (p, q) = v.vio_pose().unwrap();
    let (truth, _, _, yaw, _) = path(end);
    let e = (p - truth).norm();
    let yaw_err = (UnitQuaternion::from_euler_angles(0.0, 0.0, yaw).inverse() * q)
        .euler_angles()
        .2
        .to_degrees();
    (e, yaw_err)
}

#[test]
fn vio_follows_a_rendered_flight_and_survives_its_faults() {
    let end = HOVER + 1.6;
    let (inputs, model) = record(end);
    // Clean.
    let mut clean = pipeline(model.clone());
    for i in &inputs {
        feed(&mut clean, i);
    }
    let c = *clean.counts();
    let (e, yaw) = errors(&clean, end);
    assert_eq!(c.inits, 1, "{c:?}");
    assert_eq!(c.tracking_failures, 0, "{c:?}");
    assert!(c.updates > 150, "{c:?}");
    assert!(
        e < 0.03,
        "clean: position error {e:.4} m after 1.6 m of flight ({c:?})"
    );
    assert!(yaw.abs() < 0.3, "clean: yaw error {yaw:.3} deg");
    // Faults.
    let mut faulty = pipeline(model);
    let (mut frames, mut imus, mut ranges) = (0u32, 0u32, 0u32);
    let mut last: Option<[f32; 3]> = None;
    let mut max_step = 0f64;
    for i in &inputs {
        match i {
            Input::Frame(h, px) => {
                frames += 1;
                if frames % 10 == 0 {
                    continue;
                }
                if let Some(o) = faulty.on_frame(h, px) {
                    if let Some(l) = last {
                        let d = (0..3).map(|k| (o.position[k] - l[k]).powi(2)).sum::<f32>();
                        max_step = max_step.max(f64::from(d.sqrt()));
                    }
                    last = Some(o.position);
                }
            }
            Input::Imu(m) => {
                imus += 1;
                let mut m = *m;
                if imus % 40 == 0 {
                    m.gyro[1] = f32::NAN;
                } else if imus % 53 == 0 {
                    m.accel = [300.0, -250.0, 400.0];
                }
                faulty.on_imu(&m);
            }
            Input::Range(m) => {
                ranges += 1;
                let mut m = *m;
                if ranges % 5 == 0 {
                    m.distance = f32::NAN;
                } else if ranges % 7 == 0 {
                    m.distance -= 0.3;
                }
                faulty.on_range(&m);
            }
        }
    }
    let f = *faulty.counts();
    let (e, yaw) = errors(&faulty, end);
    assert!(f.imu_rejected >= 15, "{f:?}");
    assert!(f.range_rejected >= 15, "{f:?}");
    assert!(f.frame_gaps >= 20, "{f:?}");
    assert_eq!(f.tracking_failures, 0, "{f:?}");
    assert!(e < 0.05, "faults: position error {e:.4} m ({f:?})");
    assert!(yaw.abs() < 0.5, "faults: yaw error {yaw:.3} deg");
    // At 1 m/s a frame gap of 13 ms moves the vehicle 13 mm: no jump beyond that.
    assert!(
        max_step < 0.03,
        "largest step between odometry messages {max_step:.4} m"
    );
    // A frame of the wrong size is counted and skipped.
    let before = faulty.counts().frames_rejected;
    let Input::Frame(h, px) = inputs
        .iter()
        .rev()
        .find(|i| matches!(i, Input::Frame(..)))
        .unwrap()
    else {
        unreachable!()
    };
    let mut bad = *h;
    bad.width = 320;
    assert!(faulty.on_frame(&bad, px).is_none());
    let mut short = *h;
    short.stride = h.width * 2;
    assert!(faulty.on_frame(&short, &px[..1000]).is_none());
    assert_eq!(faulty.counts().frames_rejected, before + 2);
}
