//! MAVLink costs on the flight path: encode + decode of the two messages the companion sends
//! most (SET_POSITION_TARGET_LOCAL_NED at 50 Hz, ODOMETRY at the VIO rate), and one step of
//! the simulated autopilot's cascaded controller. `cargo bench --bench mavlink`.

use arena_sim::control::{Controller, State, Target};
use arena_sim::vehicle::VehicleParams;
use criterion::{Criterion, criterion_group, criterion_main};
use mavlink_link::link::{odometry_to_mavlink, setpoint_to_mavlink};
use mavlink_link::{Decoder, Sender, encode};
use std::hint::black_box;

fn codec(c: &mut Criterion) {
    let mut sp = msgs::Setpoint::unset(1_000_000);
    sp.position = [10.0, 11.0, 2.0];
    sp.velocity = [1.5, 0.0, 0.0];
    sp.yaw = 0.3;
    let setpoint = setpoint_to_mavlink(&sp, 1000, (1, 1));
    let odom = odometry_to_mavlink(&msgs::Odometry {
        position: [10.0, 11.0, 2.0],
        orientation: [0.0, 0.0, 0.38, 0.92],
        velocity: [1.0, 0.5, 0.0],
        pose_covariance: [0.01; 21],
        velocity_covariance: [0.02; 21],
        ..Default::default()
    });
    let mut g = c.benchmark_group("mavlink");
    for (name, msg) in [
        ("SET_POSITION_TARGET_LOCAL_NED", setpoint),
        ("ODOMETRY", odom),
    ] {
        let mut sender = Sender::new(1, 191);
        let mut buf = Vec::with_capacity(300);
        let mut dec = Decoder::new();
        g.bench_function(format!("encode + decode {name}"), |b| {
            b.iter(|| {
                buf.clear();
                encode(sender.next_header(), black_box(&msg), &mut buf);
                dec.push(&buf);
                dec.next_message().expect("decodes")
            })
        });
        g.bench_function(format!("encode {name}"), |b| {
            b.iter(|| {
                buf.clear();
                encode(sender.next_header(), black_box(&msg), &mut buf)
            })
        });
    }
    g.finish();
}

fn controller(c: &mut Criterion) {
    let v = VehicleParams::default_m7();
    let mut ctl = Controller::new(v.autopilot.control.clone(), &v.airframe);
    let target = Target {
        position: [Some(11.0), Some(10.5), Some(2.0)],
        velocity: [Some(0.5), None, None],
        yaw: 0.2,
        ..Default::default()
    };
    let s = State {
        position: [10.0, 10.0, 1.8],
        velocity: [0.3, 0.1, 0.0],
        orientation: [0.01, -0.02, 0.1, 0.995],
        rates: [0.01, 0.02, -0.01],
    };
    c.bench_function("autopilot controller step (position to mixer)", |b| {
        b.iter(|| ctl.step(black_box(&target), black_box(&s), 0.005))
    });
}

criterion_group!(benches, codec, controller);
criterion_main!(benches);
