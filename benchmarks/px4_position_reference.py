"""A reference for the agent's tracking on PX4 SITL: the same mission flown by PX4's own position
controller (offboard position + velocity + acceleration setpoints, SET_POSITION_TARGET_LOCAL_NED),
RMSE x/y/z in PX4's own estimate over the same track and hold phases the agent's metrics use.

    python benchmarks/px4_position_reference.py [--mission square] [--url udpin://0.0.0.0:14540]

PX4 must be running and ready (start.sh); COM_OBL_RC_ACT is set to 4 (Land) first, as the agent's
--offboard-loss-land does. It answers: what does PX4's own cascade achieve on this vehicle, this
estimate and this reference, so the agent's RMSE has something to be compared with.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from offboard.mission import Trajectory, resolve  # noqa: E402
from sitl_bridge import connect  # noqa: E402

RATE_HZ = 50.0
# position, velocity and acceleration used; yaw used, yaw rate ignored (POSITION_TARGET_TYPEMASK)
MASK = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mission", default="square")
    ap.add_argument("--url", default="udpin://0.0.0.0:14540")
    a = ap.parse_args()
    mission = resolve(a.mission)
    traj = Trajectory(mission)
    with connect(a.url, wait_heartbeat_s=30, heartbeat_rate_hz=2, timesync_rate_hz=1) as link:
        link.get_param("COM_OBL_RC_ACT")
        link.set_param("COM_OBL_RC_ACT", 4)
        link.set_message_interval("LOCAL_POSITION_NED", 100.0)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            ss = link.latest.get("SYS_STATUS")
            if ss is not None and ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK \
                    and "LOCAL_POSITION_NED" in link.latest:
                break
            time.sleep(0.2)
        p0 = link.latest["LOCAL_POSITION_NED"]
        origin = (p0.x, p0.y, p0.z)
        yaw0 = link.latest["ATTITUDE"].yaw if "ATTITUDE" in link.latest else 0.0

        def send(ref):  # references are NED offsets from the arming pose (as the agent's cascade)
            x, y, z = origin[0] + ref.x, origin[1] + ref.y, origin[2] - ref.h
            link.send_msg("set_position_target_local_ned", int(time.monotonic() * 1e3) & 0xFFFFFFFF,
                          link.target_system, link.target_component, mavlink.MAV_FRAME_LOCAL_NED, MASK,
                          x, y, z, ref.dx, ref.dy, -ref.dh, ref.ddx, ref.ddy, -ref.ddh, yaw0 + ref.yaw, 0.0)
            return x, y, z

        start = traj(0.0)
        for _ in range(int(RATE_HZ)):  # a second of setpoints before OFFBOARD, as PX4 requires
            send(start)
            time.sleep(1 / RATE_HZ)
        link.set_mode("OFFBOARD")
        link.arm()
        t0 = time.monotonic()
        errs = {"x": [], "y": [], "z": []}
        while True:
            tm = time.monotonic() - t0
            ref = traj(tm)
            target = send(ref)
            kind = mission.phases[ref.phase_index].kind if ref.phase_index < len(mission.phases) else "land"
            lp = link.latest["LOCAL_POSITION_NED"]
            if kind in ("track", "hold"):
                for k, tv, mv in zip("xyz", target, (lp.x, lp.y, lp.z)):
                    errs[k].append(tv - mv)
            if ref.done and tm > traj.end_s + 1.0:
                break
            time.sleep(1 / RATE_HZ)
        link.set_mode("AUTO.LAND")
        for _ in range(200):
            if not link.status.armed:
                break
            time.sleep(0.1)
    rm = {k: math.sqrt(sum(e * e for e in v) / len(v)) for k, v in errs.items()}
    print(f"PX4 position control, {a.mission}: RMSE x {rm['x']:.3f} m, y {rm['y']:.3f} m, z {rm['z']:.3f} m "
          f"({len(errs['x'])} samples at {RATE_HZ:g} Hz, PX4's own estimate)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
