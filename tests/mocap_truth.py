"""Test helper: an object with libmotioncapture's client interface (``rigidBodies``,
``waitForNextFrame``) that serves the built-in simulator's pose stream (ATT_POS_MOCAP, NED /
FRD, 100 Hz) re-expressed in a motion-capture system's own convention, written out per
convention here (not with offboard.mocap.frames), so the pose source's transform is tested
against an independent inverse."""

from __future__ import annotations

import socket
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink


def to_zup(pos_ned, q_wxyz):
    """Vicon / Qualisys: X forward (north), Y left, Z up; body X forward, Y left, Z up."""
    n, e, d = pos_ned
    w, x, y, z = q_wxyz
    return (n, -e, -d), (w, x, -y, -z)


def to_yup(pos_ned, q_wxyz):
    """OptiTrack Motive: X forward (north), Y up, Z right (east); body likewise."""
    n, e, d = pos_ned
    w, x, y, z = q_wxyz
    return (n, -d, e), (w, x, -z, y)


def to_enu(pos_ned, q_wxyz):
    """ROS: X east, Y north, Z up; body X forward, Y left, Z up (FLU)."""
    n, e, d = pos_ned
    w, x, y, z = q_wxyz
    # R_src = W^T R B with W: (E, N, -D) axis swap and B = diag(1, -1, -1)
    r = _matrix((w, x, y, z))
    wt = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], dtype=float)  # NED -> ENU (its own inverse)
    b = np.diag([1.0, -1.0, -1.0])
    return (e, n, -d), _quat(wt @ r @ b)


CONVENTIONS = {"zup": to_zup, "yup": to_yup, "enu": to_enu}


@dataclass
class _Quat:
    w: float
    x: float
    y: float
    z: float


@dataclass
class _Body:
    name: str
    position: np.ndarray
    rotation: _Quat


class TruthClient:
    """Receives the simulator's ATT_POS_MOCAP on ``port`` and serves it as rigid body
    ``body`` in ``convention`` (a key of CONVENTIONS)."""

    def __init__(self, port: int, body: str = "quad", convention: str = "zup"):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.5)
        self.body, self.convert = body, CONVENTIONS[convention]
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True
        self._bodies: dict = {}
        self.frames = 0

    def waitForNextFrame(self) -> None:  # noqa: N802 (the library's name)
        while True:
            try:
                data = self.sock.recv(2048)
            except (socket.timeout, OSError):
                return  # a silent stream: the last frame again (the source calls it frozen)
            for m in self._mav.parse_buffer(data) or []:
                if m.get_type() == "ATT_POS_MOCAP":
                    p, q = self.convert((m.x, m.y, m.z), tuple(m.q))
                    self._bodies = {self.body: _Body(self.body, np.array(p, dtype=np.float32), _Quat(*q))}
                    self.frames += 1
                    return

    @property
    def rigidBodies(self) -> dict:  # noqa: N802
        return dict(self._bodies)

    def close(self) -> None:
        self.sock.close()


def _matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _quat(r):
    w = np.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    if w > 1e-3:
        return (w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w))
    x = np.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2
    return ((r[2, 1] - r[1, 2]) / (4 * x), x, (r[0, 1] + r[1, 0]) / (4 * x), (r[0, 2] + r[2, 0]) / (4 * x))
