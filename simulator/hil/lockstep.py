"""The TCP server PX4's ``simulator_mavlink`` connects to, and the lockstep exchange.

PX4 v1.15.4 (SimulatorMavlink.cpp) connects as a TCP client to port 4560 (retrying every
0.5 ms until we listen), sends a HEARTBEAT and a COMMAND_LONG asking HIL_STATE_QUATERNION at
200 Hz, then waits: its clock only moves when a HIL_SENSOR with id 0 arrives (its
``time_usec`` becomes PX4's time, and one lockstep step is released). After the step its
modules have run, it sends one HIL_ACTUATOR_CONTROLS stamped with that time.

So one step of ours is: send HIL_SENSOR(t_k) (and whatever else is due), wait for the
HIL_ACTUATOR_CONTROLS of t_k, integrate the plant from t_k to t_k + dt with it. Until the first
HIL_ACTUATOR_CONTROLS (PX4's control chain is not up yet while it boots) we do not wait: the
sensor steps run paced by the wall clock, as Gazebo's plugin does. Controls older than t_k (a
duplicate of an earlier step) are dropped and counted, so a backlog never shifts the lock.

Stalls: PX4 silent for ``stall_s`` (wall) is reported, again every ``stall_s``, and after
``abort_s`` the run ends with ``LockstepStall`` (never a hang). Our own side is judged by the
wall time between two HIL_SENSORs (``our_gap_max_s``, reported when above ``stall_s``). A
closed connection ends the run with ``PX4Disconnected``.
"""

from __future__ import annotations

import os
import select
import socket
import time
from dataclasses import dataclass, field
from urllib.parse import urlparse

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

DEFAULT_URL = "tcp://127.0.0.1:4560"


class LockstepError(RuntimeError):
    """The lockstep link ended; ``str()`` says why."""


class LockstepStall(LockstepError):
    pass


class PX4Disconnected(LockstepError):
    pass


def parse_tcp_url(url: str) -> tuple[str, int]:
    """('127.0.0.1', 4560) from 'tcp://127.0.0.1:4560' (also 'tcpin://', ':4560', '4560')."""
    text = url.strip()
    if text.isdigit():
        text = f"tcp://127.0.0.1:{text}"
    elif text.startswith(":"):
        text = f"tcp://127.0.0.1{text}"
    u = urlparse(text)
    if u.scheme not in ("tcp", "tcpin") or u.port is None:
        raise ValueError(f"--px4 wants tcp://HOST:PORT (PX4's simulator_mavlink connects there), got {url!r}")
    return u.hostname or "127.0.0.1", u.port


@dataclass(frozen=True)
class LockstepConfig:
    stall_s: float = 1.0  # wall seconds without HIL_ACTUATOR_CONTROLS before a stall is reported
    abort_s: float = 20.0  # wall seconds of stall after which the run ends
    connect_timeout_s: float = 300.0  # waiting for PX4 to connect

    def validate(self) -> "LockstepConfig":
        if not (0.0 < self.stall_s <= self.abort_s):
            raise ValueError(f"need 0 < stall_s <= abort_s, got {self.stall_s}, {self.abort_s}")
        if not self.connect_timeout_s > 0.0:
            raise ValueError("connect_timeout_s must be > 0")
        return self


@dataclass
class LockstepStats:
    steps: int = 0  # HIL_SENSOR sent
    locked_steps: int = 0  # steps whose controls came from PX4 for exactly that time
    actuator_msgs: int = 0
    stale_dropped: int = 0  # controls older than the step waited for
    time_mismatch_max_us: int = 0  # |controls.time_usec - t_k| over locked steps
    stalls_reported: int = 0
    px4_wait_max_s: float = 0.0  # longest wall wait for PX4's controls
    our_gap_max_s: float = 0.0  # longest wall time between two of our HIL_SENSORs (locked)
    first_lock_sim_s: float | None = None
    other_msgs: dict = field(default_factory=dict)
    bad_bytes: int = 0


class LockstepServer:
    """Listens for PX4, then moves MAVLink bytes both ways on the one TCP connection."""

    def __init__(self, url: str = DEFAULT_URL, cfg: LockstepConfig = LockstepConfig(), log=print) -> None:
        self.cfg = cfg.validate()
        self.host, self.port = parse_tcp_url(url)
        self.log = log
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((self.host, self.port))  # OSError if taken: a start-up error
        self.listener.listen(1)
        self.port = self.listener.getsockname()[1]
        self.conn: socket.socket | None = None
        self.mav = mavlink2.MAVLink(None)
        self.mav.robust_parsing = True
        self.stats = LockstepStats()
        self.inbox: list = []  # messages other than HIL_ACTUATOR_CONTROLS, for the caller
        self.last_controls = None
        self._last_send_wall: float | None = None

    # ------------------------------------------------------------------ connection
    def accept(self, should_stop=lambda: False) -> None:
        """Wait for PX4 to connect (LockstepError after connect_timeout_s)."""
        t0 = time.monotonic()
        next_note = t0 + 10.0
        self.listener.settimeout(0.25)
        while self.conn is None:
            if should_stop():
                raise LockstepError("stopped while waiting for PX4")
            try:
                conn, addr = self.listener.accept()
            except socket.timeout:
                now = time.monotonic()
                if now - t0 > self.cfg.connect_timeout_s:
                    raise LockstepError(f"PX4 did not connect to tcp://{self.host}:{self.port} within "
                                        f"{self.cfg.connect_timeout_s:g} s") from None
                if now >= next_note:
                    next_note = now + 10.0
                    self.log(f"waiting for PX4 to connect to tcp://{self.host}:{self.port} ({now - t0:.0f} s)")
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.setblocking(False)
            self.conn = conn
            self.log(f"PX4 connected from {addr[0]}:{addr[1]}")

    def close(self) -> None:
        for s in (self.conn, self.listener):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self.conn = None

    # ------------------------------------------------------------------ bytes
    def send(self, data: bytes) -> None:
        """Send all of data (blocking briefly if the socket buffer is full)."""
        view = memoryview(data)
        while view:
            try:
                n = self.conn.send(view)
                view = view[n:]
            except BlockingIOError:
                select.select([], [self.conn], [], 0.1)
            except OSError as exc:
                raise PX4Disconnected(f"PX4 closed the simulator connection ({exc})") from None

    def note_sensor_sent(self, locked: bool) -> None:
        """Book-keeping after a HIL_SENSOR: our side's gap between two steps (wall)."""
        now = time.monotonic()
        if locked and self._last_send_wall is not None:
            gap = now - self._last_send_wall
            if gap > self.stats.our_gap_max_s:
                self.stats.our_gap_max_s = gap
            if gap > self.cfg.stall_s:
                self.stats.stalls_reported += 1
                self.log(f"simulator side stalled: {gap:.2f} s wall between two HIL_SENSOR steps")
        self._last_send_wall = now
        self.stats.steps += 1

    def _read(self, timeout_s: float) -> list:
        try:
            ready, _, _ = select.select([self.conn], [], [], max(0.0, timeout_s))
        except InterruptedError:
            return []
        if not ready:
            return []
        try:
            data = self.conn.recv(65536)
        except BlockingIOError:
            return []
        except OSError as exc:
            raise PX4Disconnected(f"PX4 closed the simulator connection ({exc})") from None
        if not data:
            raise PX4Disconnected("PX4 closed the simulator connection")
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # robust_parsing: a bad frame is counted, never raised
            self.stats.bad_bytes += len(data)
            return []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.stats.bad_bytes += len(getattr(m, "data", b""))
        return msgs

    def _sort(self, msgs: list) -> list:
        """HIL_ACTUATOR_CONTROLS of this read (in order); the rest goes to ``inbox``."""
        controls = []
        for m in msgs:
            t = m.get_type()
            if t == "HIL_ACTUATOR_CONTROLS":
                self.stats.actuator_msgs += 1
                controls.append(m)
            elif t != "BAD_DATA":
                self.stats.other_msgs[t] = self.stats.other_msgs.get(t, 0) + 1
                self.inbox.append(m)
        return controls

    # ------------------------------------------------------------------ lockstep
    def poll(self, timeout_s: float = 0.0):
        """Unlocked: the newest HIL_ACTUATOR_CONTROLS that arrived within timeout_s, or None."""
        got = self._sort(self._read(timeout_s))
        if got:
            self.last_controls = got[-1]
        return got[-1] if got else None

    def wait_controls(self, t_usec: int):
        """Locked: block until the HIL_ACTUATOR_CONTROLS for time t_usec (the HIL_SENSOR just
        sent) arrives; report stalls, raise LockstepStall after abort_s."""
        st, cfg = self.stats, self.cfg
        t0 = time.monotonic()
        next_report = t0 + cfg.stall_s
        while True:
            now = time.monotonic()
            for m in self._sort(self._read(min(next_report, t0 + cfg.abort_s) - now)):
                if m.time_usec < t_usec:
                    st.stale_dropped += 1
                    continue
                wait = time.monotonic() - t0
                st.px4_wait_max_s = max(st.px4_wait_max_s, wait)
                st.time_mismatch_max_us = max(st.time_mismatch_max_us, int(m.time_usec) - t_usec)
                st.locked_steps += 1
                self.last_controls = m
                return m
            now = time.monotonic()
            if now - t0 >= cfg.abort_s:
                raise LockstepStall(f"PX4 stalled: no HIL_ACTUATOR_CONTROLS for {now - t0:.1f} s wall after "
                                    f"HIL_SENSOR t={t_usec / 1e6:.3f} s; giving up")
            if now >= next_report:
                next_report = now + cfg.stall_s
                st.stalls_reported += 1
                self.log(f"PX4 side stalled: no HIL_ACTUATOR_CONTROLS for {now - t0:.1f} s wall after "
                         f"HIL_SENSOR t={t_usec / 1e6:.3f} s (still waiting, gives up at {cfg.abort_s:g} s)")
