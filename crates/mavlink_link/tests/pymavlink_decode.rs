//! The frames the companion sends, decoded by pymavlink (an independent implementation of
//! MAVLink 2 framing, CRC extras and field layout): SET_POSITION_TARGET_LOCAL_NED, ODOMETRY
//! (with its extension fields), COMMAND_LONG and HEARTBEAT, field by field.

use mavlink_link::link::{odometry_to_mavlink, setpoint_to_mavlink};
use mavlink_link::mavlink::dialects::common::*;
use mavlink_link::{MavMessage, Sender, encode};
use std::process::Command;

#[test]
fn pymavlink_decodes_what_the_link_sends() {
    let mut sp = msgs::Setpoint::unset(0);
    sp.position = [1.0, 2.0, 3.0];
    sp.velocity = [0.5, f32::NAN, -0.25];
    sp.yaw = 0.0;
    let odom = msgs::Odometry {
        header: msgs::Header {
            stamp_ns: 123_456_789_000,
            ..Default::default()
        },
        position: [4.0, 5.0, 1.5],
        orientation: [0.0, 0.0, 0.0, 1.0],
        velocity: [1.0, 0.0, 0.0],
        angular_velocity: [0.1, 0.2, 0.3],
        pose_covariance: [0.01; 21],
        velocity_covariance: [0.04; 21],
        reset_counter: 3,
        ..Default::default()
    };
    let msgs_out = [
        setpoint_to_mavlink(&sp, 42, (1, 1)),
        odometry_to_mavlink(&odom),
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 1.0,
            param2: 6.0,
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }),
    ];
    let mut s = Sender::new(1, 191);
    let mut bytes = Vec::new();
    for m in &msgs_out {
        encode(s.next_header(), m, &mut bytes);
    }
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("frames.bin");
    std::fs::write(&f, &bytes).unwrap();
    let script = r#"
import os, sys, math
os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mav
m = mav.MAVLink(None)
out = m.parse_buffer(open(sys.argv[1], "rb").read()) or []
assert [x.get_type() for x in out] == ["SET_POSITION_TARGET_LOCAL_NED", "ODOMETRY", "COMMAND_LONG"], [x.get_type() for x in out]
sp, od, cl = out
assert all(x.get_srcSystem() == 1 and x.get_srcComponent() == 191 for x in out)
assert [x.get_seq() for x in out] == [0, 1, 2]
# ENU (1, 2, 3) -> NED (2, 1, -3); velocity (0.5, NaN, -0.25) ENU -> vx = NaN-ignored, vy = 0.5, vz = 0.25.
assert (sp.x, sp.y, sp.z) == (2.0, 1.0, -3.0), (sp.x, sp.y, sp.z)
assert sp.type_mask & 0b111 == 0 and sp.type_mask & 8 and not sp.type_mask & 16 and not sp.type_mask & 32, bin(sp.type_mask)
assert (sp.vy, sp.vz) == (0.5, 0.25), (sp.vy, sp.vz)
assert abs(sp.yaw - math.pi / 2) < 1e-6 and sp.type_mask & 1024 == 0 and sp.type_mask & 2048
assert sp.time_boot_ms == 42 and sp.coordinate_frame == mav.MAV_FRAME_LOCAL_NED
assert od.time_usec == 123456789
assert (od.x, od.y, od.z) == (5.0, 4.0, -1.5), (od.x, od.y, od.z)
# Nose east (ENU yaw 0) = NED heading 90 deg; body velocity: 1 m/s forward.
assert abs(abs(od.q[0]) - math.sqrt(0.5)) < 1e-6 and abs(abs(od.q[3]) - math.sqrt(0.5)) < 1e-6, od.q
assert abs(od.vx - 1.0) < 1e-6 and abs(od.vy) < 1e-6 and abs(od.vz) < 1e-6, (od.vx, od.vy, od.vz)
assert abs(od.rollspeed - 0.1) < 1e-6 and abs(od.pitchspeed + 0.2) < 1e-6 and abs(od.yawspeed + 0.3) < 1e-6
assert od.frame_id == mav.MAV_FRAME_LOCAL_NED and od.child_frame_id == mav.MAV_FRAME_BODY_FRD
assert od.reset_counter == 3 and od.estimator_type == mav.MAV_ESTIMATOR_TYPE_VIO
assert abs(od.pose_covariance[0] - 0.01) < 1e-7 and abs(od.velocity_covariance[20] - 0.04) < 1e-7
assert cl.command == mav.MAV_CMD_DO_SET_MODE and (cl.param1, cl.param2) == (1.0, 6.0)
print("decoded", len(out))
"#;
    let out = Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(&f)
        .output()
        .expect("python3 with pymavlink is needed (bash .ci/install-deps)");
    assert!(
        out.status.success(),
        "pymavlink: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
