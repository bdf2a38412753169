"""A small PX4 ``simulator_mavlink`` stand-in for the lockstep tests: real TCP, real MAVLink bytes.

It connects to our server as PX4 does, sends a HEARTBEAT and the COMMAND_LONG asking
HIL_STATE_QUATERNION at 200 Hz, then answers every HIL_SENSOR (id 0) with one
HIL_ACTUATOR_CONTROLS stamped with the sensor's time, as PX4's lockstep does. Knobs: the
controls sent, stop answering after N sensors (a stall), close after N (a disconnect), send a
duplicate of an earlier step's controls (a backlog).
"""

from __future__ import annotations

import os
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402


class FakePX4(threading.Thread):
    def __init__(self, port: int, controls=(0.0, 0.0, 0.0, 0.0), armed: bool = True,
                 stall_after: int | None = None, close_after: int | None = None,
                 duplicate_every: int | None = None, first_controls_after: int = 3) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.controls = list(controls) + [0.0] * (16 - len(controls))
        self.armed = armed
        self.stall_after, self.close_after = stall_after, close_after
        self.duplicate_every = duplicate_every
        self.first_controls_after = first_controls_after  # PX4 booting: no controls for the first sensors
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = True
        self.received: list = []  # (type, msg) in arrival order
        self.sensor_times: list[int] = []
        self.connected = threading.Event()
        self.done = threading.Event()
        self._halt = threading.Event()

    def stop(self) -> None:
        self._halt.set()

    def run(self) -> None:
        deadline = time.monotonic() + 10.0
        while not self._halt.is_set():  # PX4 retries until the simulator listens
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            try:
                s.connect(("127.0.0.1", self.port))
                break
            except OSError:
                s.close()
                if time.monotonic() > deadline:
                    return
                time.sleep(0.01)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.settimeout(0.1)
        self.connected.set()
        s.sendall(self.mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 0)
                  .pack(self.mav))
        s.sendall(self.mav.command_long_encode(0, 0, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115, 5000.0,
                                               0, 0, 0, 0, 0).pack(self.mav))
        try:
            while not self._halt.is_set():
                try:
                    data = s.recv(65536)
                except socket.timeout:
                    continue
                if not data:
                    break
                for m in self.rx.parse_buffer(data) or []:
                    self.received.append((m.get_type(), m))
                    if m.get_type() == "HIL_SENSOR" and m.id == 0:
                        if self._on_sensor(s, m):
                            return
        except OSError:
            pass
        finally:
            s.close()
            self.done.set()

    def _on_sensor(self, s, m) -> bool:
        self.sensor_times.append(m.time_usec)
        n = len(self.sensor_times)
        if self.close_after is not None and n >= self.close_after:
            return True
        if (self.stall_after is not None and n > self.stall_after) or n <= self.first_controls_after:
            return False
        out = b""
        if self.duplicate_every and n % self.duplicate_every == 0 and n > 1:
            out += self._controls(self.sensor_times[-2])  # an old step's controls first
        out += self._controls(m.time_usec)
        s.sendall(out)
        return False

    def _controls(self, t_usec: int) -> bytes:
        mode = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        return self.mav.hil_actuator_controls_encode(t_usec, self.controls, mode, 1).pack(self.mav)

    def of_type(self, t: str) -> list:
        return [m for k, m in self.received if k == t]
