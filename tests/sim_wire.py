"""Test helper: a MAVLink client on a raw UDP socket, for the simulator's security and
truth-log tests. Every byte it sends is a real MAVLink frame we packed (optionally signed
with a ``sitl_bridge.signing.SigningState``), so a test can also resend, corrupt or
re-sign exact frames; everything it receives is parsed and kept with its raw bytes."""

from __future__ import annotations

import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from sitl_bridge.px4_modes import custom_mode_of, decode, name_of  # noqa: E402


class WireClient:
    """One UDP socket bound to 127.0.0.1:bind_port (0: any) talking to vehicle_addr."""

    def __init__(self, vehicle_addr: tuple, bind_port: int = 0, sysid: int = 245, compid: int = 190,
                 signing=None, link_id: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", bind_port))
        self.sock.settimeout(0.01)
        self.addr = self.sock.getsockname()
        self.vehicle_addr = vehicle_addr
        self.mav = M.MAVLink(None, sysid, compid)
        if signing is not None:
            self.mav.signing = signing.mavlink_signing(link_id)  # None: the state's link id
        self.parser = M.MAVLink(None)  # no key: signed frames parse, the test checks signatures
        self.parser.robust_parsing = True
        self.received: list[tuple[float, object]] = []  # (wall, msg); msg.get_msgbuf() = raw frame
        self.vehicle_s = 0.0
        # a HEARTBEAT of this MAV_TYPE every 0.5 s while pumping (None: none); MAV_TYPE_GCS to hear
        # STATUSTEXT, which the vehicle (as PX4) sends only where a ground station is connected
        self.keepalive_type: int | None = None
        self._last_keepalive = 0.0

    def frame(self, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(buf)

    def send(self, msg) -> bytes:
        """Pack (and sign, if signing), send; returns the exact bytes sent."""
        buf = self.frame(msg)
        self.sock.sendto(buf, self.vehicle_addr)
        return buf

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.vehicle_addr)

    def pump(self, wall_s: float, until=None) -> bool:
        end = time.monotonic() + wall_s
        while True:
            if until is not None and until():
                return True
            if time.monotonic() >= end:
                return False
            if self.keepalive_type is not None and time.monotonic() - self._last_keepalive >= 0.5:
                self._last_keepalive = time.monotonic()
                self.send(self.heartbeat_msg(self.keepalive_type))
            try:
                data = self.sock.recv(65535)
            except (socket.timeout, BlockingIOError, ConnectionRefusedError):
                continue
            now = time.monotonic()
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA":
                    continue
                tb = getattr(m, "time_boot_ms", None)
                if tb is not None and m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED", "SYSTEM_TIME"):
                    self.vehicle_s = max(self.vehicle_s, tb * 1e-3)
                self.received.append((now, m))

    def messages(self, mtype: str, since: int = 0) -> list:
        return [m for _, m in self.received[since:] if m.get_type() == mtype]

    def wait(self, mtype: str, pred=lambda m: True, wall_s: float = 3.0):
        """The first mtype message (received from now on) satisfying pred, or None."""
        n0 = len(self.received)
        found = []

        def got():
            found[:] = [m for m in self.messages(mtype, n0) if pred(m)]
            return bool(found)
        self.pump(wall_s, got)
        return found[0] if found else None

    def wait_vehicle_time(self, t_s: float, wall_s: float = 20.0) -> bool:
        return self.pump(wall_s, lambda: self.vehicle_s >= t_s)

    def heartbeat(self):
        hb = self.messages("HEARTBEAT")
        return hb[-1] if hb else None

    def mode(self) -> str:
        hb = self.heartbeat()
        return name_of(hb.custom_mode) if hb is not None else "?"

    def armed(self) -> bool:
        hb = self.heartbeat()
        return bool(hb is not None and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    # ---------------------------------------------------------------- messages
    def command_msg(self, command: int, *params: float, target=(1, 1)):
        p = list(params) + [0.0] * (7 - len(params))
        return M.MAVLink_command_long_message(target[0], target[1], command, 0, *p)

    def command(self, command: int, *params: float, wall_s: float = 2.0, target=(1, 1)) -> int | None:
        """Send COMMAND_LONG; the MAV_RESULT of its COMMAND_ACK to us, None without one."""
        n0 = len(self.received)
        self.send(self.command_msg(command, *params, target=target))
        sysid, compid = self.mav.srcSystem, self.mav.srcComponent
        ok = self.pump(wall_s, lambda: any(a.command == command and a.target_system == sysid
                                           and a.target_component == compid
                                           for a in self.messages("COMMAND_ACK", n0)))
        if not ok:
            return None
        return next(a.result for a in self.messages("COMMAND_ACK", n0) if a.command == command)

    def set_mode_msg(self, name: str):
        main, sub = decode(custom_mode_of(name))
        return self.command_msg(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def set_mode(self, name: str) -> int | None:
        main, sub = decode(custom_mode_of(name))
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def read_param(self, name: str, wall_s: float = 2.0) -> float | None:
        self.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
        pv = self.wait("PARAM_VALUE", lambda m: m.param_id == name, wall_s)
        return None if pv is None else pv.param_value

    def heartbeat_msg(self, mav_type: int = M.MAV_TYPE_ONBOARD_CONTROLLER):
        return M.MAVLink_heartbeat_message(mav_type, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 4)

    def close(self) -> None:
        self.sock.close()
