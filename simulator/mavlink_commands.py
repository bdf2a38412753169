"""Command handling: COMMAND_LONG / COMMAND_INT -> the firmware, COMMAND_ACK back.

As PX4's ``MavlinkReceiver::handle_message_command_*`` with the commander behind it: the
command is checked for its target (0 or ours, else counted as foreign), run, acknowledged
to its sender on the link it came from, and logged with its sender (``simulator.event_log``)
before the firmware's own STATUSTEXTs go out (so "Arming denied: <reason>" stays the last
text a client sees). COMMAND_INT's x, y are degrees * 1e7 (as param5/6 / 1e7), z metres.
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from simulator.event_log import sender_of  # noqa: E402
from simulator.firmware import ACCEPTED, DENIED, FAILED, FORCE_DISARM_MAGIC, UNSUPPORTED  # noqa: E402
from simulator.mavlink_link import Address, Link, for_vehicle  # noqa: E402

if TYPE_CHECKING:
    from simulator.vehicle import SimVehicle


class CommandHandler:
    """Runs COMMAND_LONG / COMMAND_INT on the simulated vehicle."""

    def __init__(self, vehicle: "SimVehicle") -> None:
        self.v = vehicle

    def handle_command_long(self, m, addr: Address, link: Link) -> None:
        if not self._for_us(m):
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self.run(m.command, params, link, m, addr)

    def handle_command_int(self, m, addr: Address, link: Link) -> None:
        if not self._for_us(m):
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.x * 1e-7, m.y * 1e-7, m.z)
        self.run(m.command, params, link, m, addr)

    def _for_us(self, m) -> bool:
        return for_vehicle(self.v, m)

    def _ack(self, link: Link, command: int, result: int, m, param2: int = 0) -> None:
        self.v.linkset.send(link, M.MAVLink_command_ack_message(command, result, 0, param2, m.get_srcSystem(),
                                                                m.get_srcComponent()))

    def run(self, cmd: int, p: tuple, link: Link, m, addr: Address) -> None:
        """Execute one command (params p = param1..7), acknowledge, log with its sender."""
        v = self.v
        sender = sender_of(m, addr)
        v.events.cause = sender  # mode / arming changes from here on are this sender's
        try:
            result = self._execute(cmd, p, link, m)
            if result is not None:
                self._ack(link, cmd, result, m)
            v.events.command(cmd, p, ACCEPTED if result is None else result, sender)
            v.flush_firmware()
        finally:
            v.events.cause = None

    def _execute(self, cmd: int, p: tuple, link: Link, m) -> int | None:
        """The MAV_RESULT to acknowledge, or None when the ack was already sent (ACCEPTED)."""
        v = self.v
        fw, est, now = v.firmware, v.estimator.est, v.clock.now_s
        result = UNSUPPORTED
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(p[0]):
                result = DENIED
            else:
                forced = math.isfinite(p[1]) and int(round(p[1])) == FORCE_DISARM_MAGIC
                result = fw.arm(now, est, p[0] > 0.5, forced=forced)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(x) for x in p[:3]):
                result = DENIED
            elif int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                main, sub = int(p[1]), int(p[2])
                if main != 4:
                    sub = 0
                elif sub == 0:
                    sub = 4  # PX4: AUTO without sub mode means MISSION
                result = fw.set_mode(now, est, (main, sub))
            else:
                result = DENIED
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            result = fw.takeoff(now, est, p[6])
        elif cmd == M.MAV_CMD_NAV_LAND:
            result = fw.land(now, est)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = fw.set_mode(now, est, (4, 5))
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, p[0], p[1])
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            if math.isfinite(p[0]) and v.streams.has(int(p[0])):
                v.linkset.send(link, M.MAVLink_message_interval_message(int(p[0]), link.interval_us(int(p[0]))))
                result = ACCEPTED
            else:
                result = DENIED
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(p[0])
            if result == ACCEPTED:
                self._ack(link, cmd, result, m)  # ack first, then the message (PX4 order)
                msg = v.streams.build(int(p[0]))
                if msg is not None:
                    v.linkset.send(link, msg)
                return None
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(link, cmd, ACCEPTED, m)
            v.linkset.send(link, v.streams.autopilot_version())
            return None
        return result

    def _set_interval(self, link: Link, msg_id: float, interval_us: float) -> int:
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return DENIED
        mid = int(msg_id)
        if not self.v.streams.has(mid) or mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return DENIED
        now = self.v.clock.now_s
        iv = int(interval_us)
        if iv == -1:
            link.set_interval(mid, math.inf, now)
        elif iv == 0:
            link.set_interval(mid, None, now)
        elif iv > 0:
            link.set_interval(mid, iv * 1e-6, now)
        else:
            return DENIED
        return ACCEPTED

    def _request_message(self, msg_id: float) -> int:
        if not math.isfinite(msg_id):
            return DENIED
        mid = int(msg_id)
        if not self.v.streams.has(mid):
            return UNSUPPORTED
        if self.v.streams.build(mid) is None:
            return FAILED if mid != M.MAVLINK_MSG_ID_HEARTBEAT else DENIED
        return ACCEPTED
