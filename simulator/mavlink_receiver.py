"""Message dispatch, and the setpoint and vision handlers.

As PX4's ``MavlinkReceiver``: an accepted message (past pinning and the receive policy,
``simulator.mavlink_link``) goes to its handler by type; commands to
``simulator.mavlink_commands``, PARAM_* to ``simulator.mavlink_params``, SETUP_SIGNING to
``simulator.mavlink_signing``; the offboard setpoints and the external vision input are
handled here. Other types (heartbeats of other systems, companions' telemetry) are ignored.

Frames: SET_ATTITUDE_TARGET q is FRD body -> NED, rates FRD rad/s, thrust 0..1;
SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED (m, m/s, rad); VISION_POSITION_ESTIMATE
and ODOMETRY (LOCAL_NED or LOCAL_FRD, treated as NED) m and quaternion w, x, y, z.
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from simulator.attitude_control import q_from_euler, q_normalise, q_rotate  # noqa: E402
from simulator.estimator import VisionSample  # noqa: E402
from simulator.firmware import SEV_WARNING, AttitudeSetpoint, PositionSetpoint  # noqa: E402
from simulator.mavlink_link import Address, Link, for_vehicle  # noqa: E402

if TYPE_CHECKING:
    from simulator.vehicle import SimVehicle

# SET_ATTITUDE_TARGET type_mask bits
ATT_IGNORE_ROLL_RATE, ATT_IGNORE_PITCH_RATE, ATT_IGNORE_YAW_RATE = 1, 2, 4
ATT_IGNORE_THRUST, ATT_IGNORE_ATTITUDE = 64, 128
# SET_POSITION_TARGET_LOCAL_NED type_mask bits
POS_IGNORE_X, POS_IGNORE_Y, POS_IGNORE_Z = 1, 2, 4
POS_IGNORE_VX, POS_IGNORE_VY, POS_IGNORE_VZ = 8, 16, 32
POS_IGNORE_YAW, POS_IGNORE_YAW_RATE = 1024, 2048
# MAV_FRAME_MOCAP_NED (14): removed from common.xml, still sent by older mocap bridges
MAV_FRAME_MOCAP_NED = 14


class MavlinkReceiver:
    """Dispatches accepted messages; handles setpoints, vision, mocap, TIMESYNC."""

    def __init__(self, vehicle: "SimVehicle") -> None:
        self.v = vehicle
        self._mocap_warned = False
        c, p = vehicle.commands, vehicle.param_service
        self._handlers = {
            "COMMAND_LONG": c.handle_command_long,
            "COMMAND_INT": c.handle_command_int,
            "PARAM_REQUEST_LIST": p.handle_param_request_list,
            "PARAM_REQUEST_READ": p.handle_param_request_read,
            "PARAM_SET": p.handle_param_set,
            "SET_ATTITUDE_TARGET": self.handle_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self.handle_set_position_target_local_ned,
            "VISION_POSITION_ESTIMATE": self.handle_vision_position_estimate,
            "ODOMETRY": self.handle_odometry,
            "ATT_POS_MOCAP": self.handle_att_pos_mocap,
            "TIMESYNC": self.handle_timesync,
        }

    def add_handler(self, msg_type: str, handler) -> None:
        self._handlers[msg_type] = handler

    def dispatch(self, m, addr: Address, link: Link) -> None:
        h = self._handlers.get(m.get_type())
        if h is not None:
            h(m, addr, link)

    def _for_us(self, m) -> bool:
        return for_vehicle(self.v, m)

    # ------------------------------------------------------------------ offboard setpoints
    def handle_set_attitude_target(self, m, addr: Address, link: Link) -> None:
        if not self._for_us(m):
            return
        mask = m.type_mask
        if mask & ATT_IGNORE_THRUST:
            return  # no thrust: not an offboard setpoint PX4 accepts for attitude/rate control
        q = None if mask & ATT_IGNORE_ATTITUDE else tuple(float(c) for c in m.q)
        rates = (0.0 if mask & ATT_IGNORE_ROLL_RATE else float(m.body_roll_rate),
                 0.0 if mask & ATT_IGNORE_PITCH_RATE else float(m.body_pitch_rate),
                 0.0 if mask & ATT_IGNORE_YAW_RATE else float(m.body_yaw_rate))
        if q is None and (mask & 7) == 7:
            return  # neither attitude nor any rate: nothing to control
        v = self.v
        if not v.firmware.on_attitude_setpoint(AttitudeSetpoint(v.clock.now_s, q, rates, float(m.thrust))):
            v.rx.rejected_setpoints += 1

    def handle_set_position_target_local_ned(self, m, addr: Address, link: Link) -> None:
        if not self._for_us(m):
            return
        v = self.v
        if m.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            v.rx.rejected_setpoints += 1
            return
        mask = m.type_mask
        pos = tuple(None if mask & b else float(x) for b, x in
                    ((POS_IGNORE_X, m.x), (POS_IGNORE_Y, m.y), (POS_IGNORE_Z, m.z)))
        vel = tuple(None if mask & b else float(x) for b, x in
                    ((POS_IGNORE_VX, m.vx), (POS_IGNORE_VY, m.vy), (POS_IGNORE_VZ, m.vz)))
        pos = None if all(c is None for c in pos) else pos
        vel = None if all(c is None for c in vel) else vel
        sp = PositionSetpoint(v.clock.now_s, pos, vel,
                              None if mask & POS_IGNORE_YAW else float(m.yaw),
                              None if mask & POS_IGNORE_YAW_RATE else float(m.yaw_rate))
        if not v.firmware.on_position_setpoint(sp):
            v.rx.rejected_setpoints += 1

    # ------------------------------------------------------------------ external vision
    def _vision(self, sample: VisionSample) -> None:
        self.v.estimator.on_vision(self.v.clock.now_s, sample)

    def handle_vision_position_estimate(self, m, addr: Address, link: Link) -> None:
        q = q_from_euler(m.roll, m.pitch, m.yaw) if all(math.isfinite(c) for c in (m.roll, m.pitch, m.yaw)) \
            else None
        self._vision(VisionSample((m.x, m.y, m.z), q))

    def handle_odometry(self, m, addr: Address, link: Link) -> None:
        est_type = getattr(m, "estimator_type", 0)
        if est_type == M.MAV_ESTIMATOR_TYPE_MOCAP or m.frame_id == MAV_FRAME_MOCAP_NED:
            self._mocap_not_fused("ODOMETRY (MOCAP)")
            return
        if est_type not in (M.MAV_ESTIMATOR_TYPE_UNKNOWN, M.MAV_ESTIMATOR_TYPE_VISION, M.MAV_ESTIMATOR_TYPE_VIO):
            return  # PX4 ignores other estimator types for EV
        if m.frame_id not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_FRD):
            self.v.rx.rejected_setpoints += 1
            return
        vel = None
        if m.child_frame_id in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_FRD):
            vel = (m.vx, m.vy, m.vz)
        elif m.child_frame_id == M.MAV_FRAME_BODY_FRD and all(math.isfinite(c) for c in m.q):
            try:
                vel = q_rotate(q_normalise(tuple(m.q)), (m.vx, m.vy, m.vz))
            except ValueError:
                vel = None
        quality = getattr(m, "quality", 0)  # -1 failed, 0 unknown, 1..100
        if quality < 0:
            self.v.estimator.stats.rejected_quality += 1
            return
        self._vision(VisionSample((m.x, m.y, m.z), tuple(m.q), vel, quality))

    def handle_att_pos_mocap(self, m, addr: Address, link: Link) -> None:
        self._mocap_not_fused("ATT_POS_MOCAP")

    def _mocap_not_fused(self, what: str) -> None:
        self.v.rx.mocap_not_fused += 1
        if not self._mocap_warned:
            self._mocap_warned = True
            self.v.statustext(SEV_WARNING, f"{what} received: not fused by EKF2, send VISION")

    # ------------------------------------------------------------------ time
    def handle_timesync(self, m, addr: Address, link: Link) -> None:
        if m.tc1 == 0:
            self.v.linkset.send(link, M.MAVLink_timesync_message(self.v.clock.now_usec * 1000, m.ts1))
