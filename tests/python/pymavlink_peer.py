"""pymavlink (PyPI) as the independent peer of both ends of m7's MAVLink.

Usage: python3 pymavlink_peer.py M7_BINARY WORKDIR

1. Against `m7 sitl` (the simulated autopilot): decodes every message it sends on the onboard
   link (MAVLink 2 framing and CRC extra checked by pymavlink), checks field values and rates,
   then acts as a ground station on the GCS link: AUTOPILOT_VERSION on request, arming,
   OFFBOARD refused without setpoints, take-off, land, auto-disarm.
2. Against `m7 fly` (our companion link): pymavlink plays PX4 (heartbeats as
   MAV_AUTOPILOT_PX4, COMMAND_ACKs) and decodes every message the link sends.
Exits non-zero with a message on the first failed check.
"""

import os
import socket
import subprocess
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

M7, WORK = sys.argv[1], sys.argv[2]


def free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def check(cond, what):
    if not cond:
        raise SystemExit(f"FAIL: {what}")
    print(f"ok: {what}")


def recv(conn, types, timeout):
    m = conn.recv_match(type=types, blocking=True, timeout=timeout)
    return m


def command(conn, cmd, p1=0.0, p2=0.0, p3=0.0, p7=0.0, timeout=3.0):
    conn.mav.command_long_send(1, 1, cmd, 0, p1, p2, p3, 0, 0, 0, p7)
    end = time.time() + timeout
    while time.time() < end:
        m = recv(conn, ["COMMAND_ACK"], end - time.time())
        if m is not None and m.command == cmd:
            return m.result
    return None


def wait_for(conn, pred, types, timeout, what):
    end = time.time() + timeout
    while time.time() < end:
        m = recv(conn, types, end - time.time())
        if m is not None and pred(m):
            return m
    raise SystemExit(f"FAIL: {what} (timed out after {timeout} s)")


def sitl_part():
    onboard_port, gcs_port = free_udp_port(), free_udp_port()
    onboard = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{onboard_port}", source_system=1, source_component=191
    )
    gcs = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190
    )
    proc = subprocess.Popen(
        [
            M7, "sitl", "--duration", "90", "--log", os.path.join(WORK, "sitl.mcap"),
            "--set", "mavlink.sitl_onboard_bind=127.0.0.1:0",
            "--set", f"mavlink.sitl_onboard_remote=127.0.0.1:{onboard_port}",
            "--set", "mavlink.sitl_gcs_bind=127.0.0.1:0",
            "--set", f"mavlink.sitl_gcs_remote=127.0.0.1:{gcs_port}",
        ],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )
    try:
        hb = onboard.wait_heartbeat(timeout=20)
        check(hb is not None, "the simulated autopilot sends HEARTBEAT on the onboard link")
        check(hb.autopilot == mav.MAV_AUTOPILOT_PX4 and hb.type == mav.MAV_TYPE_QUADROTOR,
              "HEARTBEAT says PX4 quadrotor")
        check(hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1, "from system 1, component 1")
        main, sub = (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF
        check((main, sub) == (4, 3), f"boots in AUTO.LOITER (custom_mode main {main}, sub {sub})")
        check(onboard.mavlink20(), "frames are MAVLink 2")

        # Every stream, decoded by pymavlink, over 3 s.
        counts, last = {}, {}
        end = time.time() + 3.0
        while time.time() < end:
            m = onboard.recv_match(blocking=True, timeout=0.5)
            if m is None:
                continue
            t = m.get_type()
            counts[t] = counts.get(t, 0) + 1
            last[t] = m
        check("BAD_DATA" not in counts, f"no undecodable bytes ({counts.get('BAD_DATA', 0)})")
        for t in ["HEARTBEAT", "HIGHRES_IMU", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
                  "DISTANCE_SENSOR", "EXTENDED_SYS_STATE", "SYS_STATUS"]:
            check(t in counts, f"{t} decoded ({counts.get(t, 0)} in 3 s)")
        for t, hz in [("HIGHRES_IMU", 50), ("ATTITUDE_QUATERNION", 50), ("LOCAL_POSITION_NED", 50),
                      ("DISTANCE_SENSOR", 50), ("SYS_STATUS", 5), ("EXTENDED_SYS_STATE", 5)]:
            rate = counts[t] / 3.0
            check(0.7 * hz <= rate <= 1.3 * hz, f"{t} at {rate:.1f} Hz (PX4-like {hz} Hz)")
        p = last["LOCAL_POSITION_NED"]
        check(abs(p.x - 0.5) < 0.05 and abs(p.y - 0.5) < 0.05 and -0.3 < p.z < 0,
              f"LOCAL_POSITION_NED on the launch pad, the south-west corner square: ({p.x:.3f}, {p.y:.3f}, {p.z:.3f})")
        imu = last["HIGHRES_IMU"]
        check(abs(imu.zacc + 9.81) < 0.6 and abs(imu.xacc) < 0.6 and abs(imu.yacc) < 0.6,
              f"HIGHRES_IMU at rest: specific force ({imu.xacc:.2f}, {imu.yacc:.2f}, {imu.zacc:.2f}) m/s^2 FRD")
        q = last["ATTITUDE_QUATERNION"]
        # The drone faces arena east (ENU yaw 0) = NED heading +90 deg: q = (cos 45, 0, 0, sin 45).
        check(abs(abs(q.q1) - 0.7071) < 0.02 and abs(abs(q.q4) - 0.7071) < 0.02,
              f"ATTITUDE_QUATERNION heading 90 deg NED: ({q.q1:.3f}, {q.q2:.3f}, {q.q3:.3f}, {q.q4:.3f})")
        d = last["DISTANCE_SENSOR"]
        check(d.orientation == mav.MAV_SENSOR_ROTATION_PITCH_270 and d.max_distance == 4000,
              f"DISTANCE_SENSOR downward, max 40 m (current {d.current_distance} cm)")
        s = last["SYS_STATUS"]
        check(20000 < s.voltage_battery < 26000 and 0 < s.battery_remaining <= 100,
              f"SYS_STATUS battery {s.voltage_battery} mV, {s.battery_remaining} %")
        e = last["EXTENDED_SYS_STATE"]
        check(e.landed_state == mav.MAV_LANDED_STATE_ON_GROUND, "EXTENDED_SYS_STATE on ground")

        # Ground station on the GCS link.
        gcs.wait_heartbeat(timeout=5)
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        v = recv(gcs, ["AUTOPILOT_VERSION"], 3)
        check(v is not None and v.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
              "AUTOPILOT_VERSION on MAV_CMD_REQUEST_MESSAGE, MAVLink 2 capable")
        check(command(gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED,
              "arming accepted")
        wait_for(gcs, lambda m: m.get_srcComponent() == 1 and m.base_mode & 128, ["HEARTBEAT"], 3,
                 "HEARTBEAT reports armed")
        r = command(gcs, mav.MAV_CMD_DO_SET_MODE, 1, 6)
        check(r == mav.MAV_RESULT_TEMPORARILY_REJECTED, f"OFFBOARD refused without setpoints ({r})")
        check(command(gcs, mav.MAV_CMD_NAV_TAKEOFF, p7=2.0) == mav.MAV_RESULT_ACCEPTED, "take-off accepted")
        up = wait_for(gcs, lambda m: m.z < -1.9, ["LOCAL_POSITION_NED"], 15, "climbs to 2 m")
        check(True, f"reached z = {up.z:.2f} m NED")
        wait_for(gcs, lambda m: m.get_srcComponent() == 1 and (m.custom_mode >> 24) & 0xFF == 3,
                 ["HEARTBEAT"], 5, "back in AUTO.LOITER after take-off")
        check(command(gcs, mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED, "land accepted")
        wait_for(gcs, lambda m: m.landed_state == mav.MAV_LANDED_STATE_ON_GROUND, ["EXTENDED_SYS_STATE"],
                 20, "lands")
        wait_for(gcs, lambda m: m.get_srcComponent() == 1 and not m.base_mode & 128, ["HEARTBEAT"], 6,
                 "disarms itself after landing")
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
        if proc.returncode not in (0, -15):
            print(out.decode(errors="replace"))
            raise SystemExit(f"FAIL: m7 sitl exited with {proc.returncode}")


def fly_part():
    port = free_udp_port()
    px4 = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
    proc = subprocess.Popen(
        [M7, "fly", "--mavlink", f"udpout://127.0.0.1:{port}", "--duration", "6",
         "--log", os.path.join(WORK, "fly.mcap")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )
    try:
        seen = {}
        armed = False
        last_hb = 0.0
        end = time.time() + 5.0
        while time.time() < end:
            now = time.time()
            if now - last_hb > 0.5 and px4.target_system:
                px4.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4,
                                       1 | (128 if armed else 0), (4 << 16) | (3 << 24),
                                       mav.MAV_STATE_STANDBY)
                px4.mav.local_position_ned_send(int(now * 1000) & 0xFFFFFFFF, 10, 10, -0.15, 0, 0, 0)
                px4.mav.attitude_quaternion_send(0, 0.7071, 0, 0, 0.7071, 0, 0, 0)
                last_hb = now
            m = px4.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            t = m.get_type()
            seen.setdefault(t, []).append(m)
            if t == "HEARTBEAT" and not px4.target_system:
                px4.target_system, px4.target_component = 1, 191
            if t == "COMMAND_LONG":
                if m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 == 1:
                    armed = True
                px4.mav.command_ack_send(m.command, mav.MAV_RESULT_ACCEPTED)
        check("BAD_DATA" not in seen, "every byte m7 fly sent decodes")
        hb = seen.get("HEARTBEAT", [None])[0]
        check(hb is not None and hb.type == mav.MAV_TYPE_ONBOARD_CONTROLLER
              and hb.get_srcSystem() == 1 and hb.get_srcComponent() == 191,
              "m7 fly sends HEARTBEAT as an onboard controller (1, 191)")
        sps = seen.get("SET_POSITION_TARGET_LOCAL_NED", [])
        check(len(sps) > 20, f"setpoints streamed ({len(sps)})")
        sp = sps[0]
        check(sp.coordinate_frame == mav.MAV_FRAME_LOCAL_NED and sp.type_mask == 0b110111000000
              and abs(sp.x - 10) < 1e-3 and abs(sp.y - 10) < 1e-3 and abs(sp.z + 0.15) < 1e-3,
              f"setpoint at the pad in NED, position and velocity (mask {sp.type_mask:#x})")
        cmds = [c.command for c in seen.get("COMMAND_LONG", [])]
        check(mav.MAV_CMD_COMPONENT_ARM_DISARM in cmds and mav.MAV_CMD_DO_SET_MODE in cmds,
              f"COMMAND_LONG arm then OFFBOARD ({cmds})")
        first_mode = next(c for c in seen["COMMAND_LONG"] if c.command == mav.MAV_CMD_DO_SET_MODE)
        check((first_mode.param1, first_mode.param2) == (1.0, 6.0), "DO_SET_MODE custom OFFBOARD")
        t_sp = [s._timestamp for s in sps]
        gaps = [b - a for a, b in zip(t_sp, t_sp[1:])]
        check(max(gaps) < 0.5, f"setpoint stream never below 2 Hz (largest gap {max(gaps) * 1000:.0f} ms)")
        check(len(sps) / (t_sp[-1] - t_sp[0]) >= 30, f"setpoint rate {len(sps) / (t_sp[-1] - t_sp[0]):.0f} Hz")
    finally:
        proc.terminate()
        proc.communicate(timeout=20)


if __name__ == "__main__":
    sitl_part()
    fly_part()
    print("pymavlink peer: all checks passed")
