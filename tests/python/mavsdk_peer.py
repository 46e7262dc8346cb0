"""MAVSDK (PyPI `mavsdk`, with its bundled mavsdk_server) against `m7 sitl`, as a MAVSDK user
would fly PX4 SITL: connect, arm, start offboard with position setpoints, read
position_velocity_ned, land, wait for disarm.

Usage: python3 mavsdk_peer.py M7_BINARY WORKDIR
"""

import asyncio
import warnings

warnings.simplefilter("ignore", FutureWarning)
import os
import socket
import subprocess
import sys

from mavsdk import System
from mavsdk.offboard import OffboardError, PositionNedYaw

M7, WORK = sys.argv[1], sys.argv[2]


def free_port(kind):
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def check(cond, what):
    if not cond:
        raise SystemExit(f"FAIL: {what}")
    print(f"ok: {what}", flush=True)


async def first(aiter, pred, timeout, what):
    async def go():
        async for x in aiter:
            if pred(x):
                return x
    try:
        return await asyncio.wait_for(go(), timeout)
    except asyncio.TimeoutError:
        raise SystemExit(f"FAIL: {what} (timed out after {timeout} s)")


async def main():
    udp, grpc = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    sitl = subprocess.Popen(
        [M7, "sitl", "--duration", "120", "--log", os.path.join(WORK, "mavsdk.mcap"),
         "--set", "mavlink.sitl_onboard_bind=127.0.0.1:0",
         "--set", f"mavlink.sitl_onboard_remote=127.0.0.1:{udp}",
         "--set", "mavlink.sitl_gcs_bind=127.0.0.1:0",
         "--set", "mavlink.sitl_gcs_remote=127.0.0.1:9"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )
    try:
        drone = System(port=grpc)
        await drone.connect(system_address=f"udpin://127.0.0.1:{udp}")
        await first(drone.core.connection_state(), lambda s: s.is_connected, 30, "MAVSDK connects")
        check(True, "MAVSDK discovered the simulated autopilot")
        await asyncio.sleep(1.5)  # the estimator becomes valid 1 s after boot
        await drone.action.arm()
        await first(drone.telemetry.armed(), lambda a: a, 5, "telemetry reports armed")
        check(True, "action.arm() accepted")
        pv = await first(drone.telemetry.position_velocity_ned(), lambda p: True, 5, "position")
        n0, e0 = pv.position.north_m, pv.position.east_m
        check(abs(n0 - 0.5) < 0.1 and abs(e0 - 0.5) < 0.1,
              f"position_velocity_ned on the south-west corner pad: N {n0:.2f} E {e0:.2f} D {pv.position.down_m:.2f}")
        target = PositionNedYaw(n0, e0 + 1.0, -2.0, 90.0)
        await drone.offboard.set_position_ned(target)
        try:
            await drone.offboard.start()
        except OffboardError as e:
            raise SystemExit(f"FAIL: offboard.start(): {e._result.result}")
        check(True, "offboard.start() accepted with a position setpoint stream")
        pv = await first(
            drone.telemetry.position_velocity_ned(),
            lambda p: abs(p.position.down_m + 2.0) < 0.1 and abs(p.position.east_m - (e0 + 1.0)) < 0.1
            and abs(p.velocity.down_m_s) < 0.1,
            20, "reaches the setpoint (1 m east, 2 m up)")
        check(True, f"at N {pv.position.north_m:.2f} E {pv.position.east_m:.2f} D {pv.position.down_m:.2f}")
        await drone.action.land()
        await first(drone.telemetry.in_air(), lambda a: not a, 20, "lands (in_air false)")
        check(True, "action.land(): landed")
        await first(drone.telemetry.armed(), lambda a: not a, 10, "disarms after landing")
        check(True, "disarmed itself after landing")
    finally:
        sitl.terminate()
        out, _ = sitl.communicate(timeout=20)
        if sitl.returncode not in (0, -15):
            print(out.decode(errors="replace"))
            raise SystemExit(f"FAIL: m7 sitl exited with {sitl.returncode}")
    print("MAVSDK peer: all checks passed")


if __name__ == "__main__":
    # mavsdk_server's gRPC threads can keep the interpreter alive: leave with os._exit, on a
    # failed check too (a SystemExit alone hung the test until its timeout).
    try:
        asyncio.run(main())
    except SystemExit as e:
        print(e, flush=True)
        os._exit(1)
    os._exit(0)
