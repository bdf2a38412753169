"""The conformance suite's client: plain pymavlink, plus the state the tests look at.

Endpoint: the environment variable FQLSNI_PX4_URL (e.g. ``udpin://0.0.0.0:14540`` for PX4
SITL's offboard-API link). Unset, each test starts our simulator (``simulator.launch``) on
free loopback ports with its own position estimate (as SITL's simulated GPS), at
FQLSNI_SIM_SPEED (default 4) x real time. The tests only assert what PX4 v1.15 does, and
measure durations in the vehicle's own clock (time_boot_ms), so they hold at any speed.

A client must wait for the vehicle to be ready before it arms (PX4 v1.15.4 SIH refuses for
~36 s after boot): ``wait_ready`` waits, bounded, for HEARTBEAT MAV_STATE_STANDBY, the
SYS_STATUS PREARM_CHECK health bit and ATTITUDE, saying what is still missing. PX4 sends
STATUSTEXT only to a link where a ground station (HEARTBEAT MAV_TYPE_GCS) is connected: the
client's heartbeat type is ``hb_type`` (an offboard computer's by default).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from sitl_bridge.px4_modes import custom_mode_of, decode, name_of  # noqa: E402

EXTERNAL_URL = os.environ.get("FQLSNI_PX4_URL", "").strip()
READY_TIMEOUT_S = 90.0  # wall: PX4 SIH is ready ~37 s after boot
HASH_CHECK = "_HASH_CHECK"  # PX4's parameter-cache hash: param_index 65535, not counted in param_count
PREARM_BIT = M.MAV_SYS_STATUS_PREARM_CHECK
SIM_SPEED = float(os.environ.get("FQLSNI_SIM_SPEED", "4"))
# wall-clock allowances: generous, PX4 SITL at speed 1 must fit in them too
WALL_SLACK = 1.0 if EXTERNAL_URL else max(0.25, 1.0 / SIM_SPEED)


def to_pymavlink(url: str) -> str:
    """'udpin://0.0.0.0:14540' -> 'udpin:0.0.0.0:14540' (pymavlink's spelling)."""
    for scheme in ("udpin", "udpout", "udp", "tcp", "tcpin"):
        if url.startswith(scheme + "://"):
            return f"{scheme}:{url[len(scheme) + 3:]}"
    return url


@dataclass
class Ack:
    command: int
    result: int | None  # None: no ack within the timeout


class Px4Client:
    """pymavlink connection + the bits of state the tests look at."""

    def __init__(self, url: str) -> None:
        self.conn = mavutil.mavlink_connection(to_pymavlink(url), source_system=245, source_component=190,
                                               dialect="common")
        self.target = (1, 1)
        self.heartbeat = None
        self.heartbeats: list[tuple[float, float, object]] = []  # (wall, vehicle_s, msg)
        self.vehicle_s = 0.0  # latest vehicle time seen (time_boot_ms / time_usec)
        self.statustexts: list[str] = []  # texts joined from their chunks (id, chunk_seq), trailing tab kept
        self.statustext_chunks: list = []  # every STATUSTEXT as received
        self.hb_type = M.MAV_TYPE_ONBOARD_CONTROLLER  # M.MAV_TYPE_GCS to hear STATUSTEXT from PX4
        self.latest: dict[str, object] = {}  # type -> newest message
        self.first_seen: dict[str, float] = {}  # type -> vehicle time (s) when first received
        self.param_order: list[str] = []  # PARAM_VALUE ids in arrival order
        self.acks: list = []
        self.params: dict[str, tuple[float, int, int, int]] = {}
        self.received: list = []  # (wall, msg) of messages we were asked to record
        self.record_types: set[str] = set()
        self._stream = None  # (period_vehicle_s, builder) of a setpoint stream
        self._last_sp_vehicle_s = -math.inf
        self.last_setpoint_vehicle_s = -math.inf
        self._last_own_hb = 0.0

    # ---------------------------------------------------------------- receive
    def _on(self, msg) -> None:
        t = msg.get_type()
        if t == "BAD_DATA":
            return
        if msg.get_srcSystem() != self.target[0] or msg.get_srcComponent() != self.target[1]:
            return
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None and t in ("ATTITUDE", "ATTITUDE_QUATERNION", "SYSTEM_TIME", "LOCAL_POSITION_NED",
                                    "GLOBAL_POSITION_INT"):
            self.vehicle_s = max(self.vehicle_s, tb * 1e-3)
        self.latest[t] = msg
        self.first_seen.setdefault(t, self.vehicle_s)
        if t == "HEARTBEAT":
            self.heartbeat = msg
            self.heartbeats.append((time.monotonic(), self.vehicle_s, msg))
        elif t == "STATUSTEXT":
            self._on_statustext(msg)
        elif t == "COMMAND_ACK":
            self.acks.append(msg)
        elif t == "PARAM_VALUE":
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            self.params[pid] = (msg.param_value, msg.param_type, msg.param_count, msg.param_index)
            self.param_order.append(pid)
        if t in self.record_types:
            self.received.append((time.monotonic(), msg))

    def _on_statustext(self, msg) -> None:
        """Join PX4's chunks: one ``id``, ``chunk_seq`` 0, 1, ...; a chunk under 50 characters ends it."""
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        prev = self.statustext_chunks[-1] if self.statustext_chunks else None
        self.statustext_chunks.append(msg)
        if msg.chunk_seq > 0 and prev is not None and prev.id == msg.id and self.statustexts:
            self.statustexts[-1] += text
        else:
            self.statustexts.append(text)

    def pump(self, wall_s: float, until=None) -> bool:
        """Read for up to wall_s seconds (feeding the setpoint stream); True if until() held."""
        end = time.monotonic() + wall_s
        while True:
            if until is not None and until():
                return True
            now = time.monotonic()
            if now >= end:
                return False
            if now - self._last_own_hb > 0.5:
                self._last_own_hb = now
                self.conn.mav.heartbeat_send(self.hb_type, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._feed_stream()
            msg = self.conn.recv_match(blocking=True, timeout=0.005)
            while msg is not None:
                self._on(msg)
                msg = self.conn.recv_match(blocking=False)

    def connect(self, timeout_s: float = 20.0) -> "Px4Client":
        def got():
            return self.heartbeat is not None and self.vehicle_s > 0

        if not self.pump(timeout_s, got):
            raise AssertionError("no HEARTBEAT/telemetry from the autopilot")
        self.target = (self.heartbeat.get_srcSystem(), self.heartbeat.get_srcComponent())
        return self

    # ---------------------------------------------------------------- readiness
    def system_status(self) -> int | None:
        return self.heartbeat.system_status if self.heartbeat is not None else None

    def prearm_ok(self) -> bool:
        ss = self.latest.get("SYS_STATUS")
        return bool(ss is not None and ss.onboard_control_sensors_health & PREARM_BIT)

    def landed_state(self) -> int | None:
        ext = self.latest.get("EXTENDED_SYS_STATE")
        return None if ext is None else ext.landed_state

    def not_ready(self) -> list[str]:
        """What a client still waits for before arming (empty: ready)."""
        missing = []
        if self.system_status() != M.MAV_STATE_STANDBY:
            missing.append(f"HEARTBEAT system_status STANDBY (now {self.system_status()})")
        if not self.prearm_ok():
            missing.append("SYS_STATUS PREARM_CHECK health bit")
        if "ATTITUDE" not in self.latest:
            missing.append("ATTITUDE (attitude estimate)")
        return missing

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> float:
        """Wait until the vehicle can arm in its current mode; the wall seconds waited.
        Put the vehicle in a mode that can arm first (PX4 boots in AUTO.LOITER)."""
        t0 = time.monotonic()
        if not self.pump(timeout_s, lambda: not self.not_ready()):
            raise AssertionError(f"vehicle not ready to arm after {timeout_s:g} s, waiting for: "
                                 + "; ".join(self.not_ready()))
        return time.monotonic() - t0

    # ---------------------------------------------------------------- setpoint stream
    def stream_attitude(self, rate_hz: float | None, thrust: float = 0.25, q=(1.0, 0.0, 0.0, 0.0),
                        type_mask: int = 0b0000_0111) -> None:
        """Send SET_ATTITUDE_TARGET at rate_hz of vehicle time while pumping (None stops)."""
        if rate_hz is None:
            self._stream = None
            return
        self._stream = (1.0 / rate_hz, lambda: self.conn.mav.set_attitude_target_send(
            int(self.vehicle_s * 1e3) & 0xFFFFFFFF, self.target[0], self.target[1], type_mask,
            list(q), 0.0, 0.0, 0.0, thrust))

    def _feed_stream(self) -> None:
        if self._stream is None:
            return
        period, send = self._stream
        if self.vehicle_s - self._last_sp_vehicle_s >= period or self.vehicle_s < self._last_sp_vehicle_s:
            send()
            self._last_sp_vehicle_s = self.vehicle_s
            self.last_setpoint_vehicle_s = self.vehicle_s

    # ---------------------------------------------------------------- commands
    def command(self, command: int, *params: float, timeout_s: float = 3.0, retries: int = 3) -> Ack:
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries):
            n0 = len(self.acks)
            self.conn.mav.command_long_send(self.target[0], self.target[1], command, attempt, *p)

            def acked():
                return any(a.command == command for a in self.acks[n0:])

            if self.pump(timeout_s, acked):
                a = next(a for a in self.acks[n0:] if a.command == command)
                if a.result == M.MAV_RESULT_IN_PROGRESS:
                    continue
                return Ack(command, a.result)
        return Ack(command, None)

    def set_mode(self, name: str) -> Ack:
        main, sub = decode(custom_mode_of(name))
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def arm(self, arm: bool = True, force: bool = False) -> Ack:
        return self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, 21196.0 if force else 0.0)

    def mode(self) -> str:
        return name_of(self.heartbeat.custom_mode) if self.heartbeat is not None else "?"

    def armed(self) -> bool:
        return bool(self.heartbeat is not None and self.heartbeat.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def wait_mode(self, name: str, wall_s: float) -> bool:
        cm = custom_mode_of(name)
        return self.pump(wall_s, lambda: self.heartbeat is not None and self.heartbeat.custom_mode == cm)

    def wait_armed(self, armed: bool, wall_s: float) -> bool:
        return self.pump(wall_s, lambda: self.armed() == armed)

    def wait_vehicle_time(self, seconds: float, wall_s: float | None = None) -> None:
        """Pump until the vehicle's clock has advanced by seconds."""
        t0 = self.vehicle_s
        self.pump(wall_s if wall_s is not None else seconds * 3 + 5, lambda: self.vehicle_s >= t0 + seconds)

    # ---------------------------------------------------------------- params
    def get_param(self, name: str, timeout_s: float = 3.0):
        for _ in range(3):
            self.params.pop(name, None)
            self.conn.mav.param_request_read_send(self.target[0], self.target[1], name.encode(), -1)
            if self.pump(timeout_s, lambda: name in self.params):
                return self.params[name]
        return None

    def set_param(self, name: str, value: float, param_type: int, timeout_s: float = 3.0):
        import struct
        wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] \
            if param_type == M.MAV_PARAM_TYPE_INT32 else float(value)
        for _ in range(3):
            self.params.pop(name, None)
            self.conn.mav.param_set_send(self.target[0], self.target[1], name.encode(), wire, param_type)
            if self.pump(timeout_s, lambda: name in self.params):
                return self.params[name]
        return None

    def close(self) -> None:
        self.conn.close()


def param_as_number(entry) -> float:
    """A PARAM_VALUE's value, decoding PX4's bytewise INT32 encoding."""
    import struct
    value, ptype = entry[0], entry[1]
    if ptype == M.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return float(value)


def _leave_safe(c: Px4Client) -> None:
    """Leave a real autopilot disarmed and in a position mode for the next test."""
    c.stream_attitude(None)
    if c.armed():
        c.command(M.MAV_CMD_NAV_LAND)
        c.wait_armed(False, 60.0)
    c.set_mode("AUTO.LOITER")


def ready_client(url: str) -> Px4Client:
    """Connected, in AUTO.LOITER (PX4's boot mode, one that can arm), ready to arm."""
    client = Px4Client(url).connect()
    try:
        client.set_mode("AUTO.LOITER")
        client.wait_ready()
    except BaseException:
        client.close()
        raise
    return client
