"""Test helper: a small PX4-like vehicle on loopback UDP that signs as PX4 v1.17+ does.

It sends HEARTBEATs (20 Hz), ACKs COMMAND_LONG, handles SETUP_SIGNING with
``SigningState.handle_setup_signing`` and judges every frame with a ``ReceivePolicy``: the
same modules the simulator uses. Real sockets, real MAVLink bytes.
"""

from __future__ import annotations

import socket
import threading
import time

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.rx_policy import ReceivePolicy, is_authenticated
from sitl_bridge.signing import SigningConfig, SigningState


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SigningPeer:
    """A vehicle (sysid 1, compid 1) sending to 127.0.0.1:link_port from its own port."""

    def __init__(self, link_port: int, key: bytes | None = None, key_path=None, armed: bool = False,
                 hb_period_s: float = 0.05):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self.dest = ("127.0.0.1", link_port)
        self.state = SigningState(SigningConfig(key, 0, None, key_path))
        self.policy = ReceivePolicy(self.state, name="offboard")
        self.mav = mavlink.MAVLink(self, 1, 1)
        self.mav.signing = self.state.mavlink_signing()
        self.parser = mavlink.MAVLink(None, 1, 1)
        self.parser.robust_parsing = True
        self.armed = armed
        self.hb_period_s = hb_period_s
        self.accepted: list = []
        self.setup_results: list = []
        self.senders: set = set()
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def write(self, data: bytes) -> None:
        self.sock.sendto(data, self.dest)

    def run(self) -> None:
        next_hb = 0.0
        while not self.stop.is_set():
            if time.monotonic() >= next_hb:
                with self.lock:
                    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                        mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                    self.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                            0, mavlink.MAV_STATE_STANDBY)
                next_hb = time.monotonic() + self.hb_period_s
            try:
                data, addr = self.sock.recvfrom(65535)
            except (socket.timeout, ConnectionRefusedError, OSError):
                continue
            self.senders.add(addr)
            for m in self.parser.parse_buffer(data) or []:
                if self.policy.accept(m, addr) is None:
                    self.accepted.append(m)
                    self.handle(m)

    def handle(self, m) -> None:
        t = m.get_type()
        with self.lock:
            if t == "COMMAND_LONG":
                self.mav.command_ack_send(m.command, mavlink.MAV_RESULT_ACCEPTED)
            elif t == "SETUP_SIGNING":
                self.setup_results.append(self.state.handle_setup_signing(
                    m, signed=is_authenticated(m), armed=self.armed, own_sysid=1, own_compid=1))

    def of_type(self, t: str) -> list:
        return [m for m in list(self.accepted) if m.get_type() == t]

    def close(self) -> None:
        self.stop.set()
        self.thread.join(1)
        self.sock.close()
