"""VICON-style motion-capture pose stream: MAVLink 2 ATT_POS_MOCAP over UDP.

Each frame is captured on the simulated clock at ``rate_hz`` (capture instants are on the
1 ms physics grid), corrupted by ``simulator.sensors.MocapNoise`` (noise, dropouts), and
delivered ``latency`` later. The message carries:
  time_usec  capture time, simulated microseconds since vehicle boot
  q          attitude (w, x, y, z), FRD body -> NED
  x, y, z    position NED, m
  covariance [0] = NaN (unknown), as MAVLink specifies
sent from system id 200, component 1 (MAV_COMP_ID_AUTOPILOT1 of the "mocap system").
The consumer (the agent) forwards it to the vehicle in a form EKF2 fuses.
"""

from __future__ import annotations

import math
import os
import socket
from collections import deque
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from simulator.sensors import MocapConfig, MocapNoise  # noqa: E402
from simulator.telemetry_guard import TxGuardCounters, pack_guarded  # noqa: E402

MOCAP_SYSID = 200
MOCAP_COMPID = 1
_NAN_COV = [math.nan] + [0.0] * 20


@dataclass(frozen=True)
class PoseStreamConfig:
    """Rate, destination and measurement model of the mocap stream."""

    rate_hz: float = 100.0
    host: str = "127.0.0.1"
    port: int = 14560
    mocap: MocapConfig = MocapConfig()

    def validate(self) -> "PoseStreamConfig":
        if not (math.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= 1000.0):
            raise ValueError(f"pose rate must be in (0, 1000] Hz, got {self.rate_hz!r}")
        if not (0 <= self.port <= 65535):
            raise ValueError(f"pose port out of range: {self.port}")
        self.mocap.validate()
        return self


class PoseStream:
    """Captures frames on the simulated clock and sends them when their latency has passed."""

    def __init__(self, cfg: PoseStreamConfig, seed: int = 0, sock: socket.socket | None = None) -> None:
        self.cfg = cfg.validate()
        self.noise = MocapNoise(cfg.mocap, seed=seed + 104729)
        self._period_s = 1.0 / cfg.rate_hz
        self._next_k = 0
        self.pending: deque = deque()  # (delivery_s, bytes)
        self.mav = mavlink2.MAVLink(None, srcSystem=MOCAP_SYSID, srcComponent=MOCAP_COMPID)
        self.sock = sock or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.dest = (cfg.host, cfg.port)
        self.sent = 0
        self.send_errors = 0
        self.tx_guard = TxGuardCounters()

    def next_capture_s(self) -> float:
        """Simulated time of the next capture, rounded to the 1 ms physics grid."""
        return round(self._next_k * self._period_s, 3)

    def capture(self, t_s: float, pos_ned_m, quat_wxyz) -> None:
        """Record the frame due at t_s (call when the plant is exactly at next_capture_s)."""
        self._next_k += 1
        m = self.noise.measure(t_s, pos_ned_m, quat_wxyz)
        if m is None:
            return
        q = [float(c) for c in m.quat_wxyz]
        p = m.pos_ned_m
        msg = self.mav.att_pos_mocap_encode(int(round(t_s * 1e6)), q, float(p[0]), float(p[1]),
                                            float(p[2]), _NAN_COV)
        buf = pack_guarded(msg, self.mav, self.tx_guard)  # a diverged plant: saturated, never a crash
        if buf is None:
            return
        self.mav.seq = (self.mav.seq + 1) % 256
        self.pending.append((self.noise.delivery_time_s(t_s), buf))

    def next_delivery_s(self) -> float:
        return self.pending[0][0] if self.pending else math.inf

    def deliver_due(self, now_s: float) -> int:
        """Send every frame whose delivery time has come; returns how many were sent."""
        n = 0
        while self.pending and self.pending[0][0] <= now_s + 1e-9:
            _, buf = self.pending.popleft()
            try:
                self.sock.sendto(buf, self.dest)
                self.sent += 1
            except OSError:
                self.send_errors += 1
            n += 1
        return n

    def close(self) -> None:
        self.sock.close()
