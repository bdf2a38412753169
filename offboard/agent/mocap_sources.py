"""The agent's pose source for motion-capture systems read through libmotioncapture
(``--pose vicon:HOST[:BODY]``, ``optitrack:``, ``qualisys:``, ``vrpn:``, ..., ``mock[:BODY]``;
the optional extra ``fqlsni[mocap]``; docs/mocap.md).

``MotionCaptureSource`` is a ``PoseSource``: ``receive(timeout_s)`` returns the rigid body's
pose in NED / FRD (``offboard.mocap.frames``) stamped with its capture time in the vehicle's
clock: the library gives no frame time, so the capture time is the frame's arrival (when
``waitForNextFrame`` returned) less ``latency_ms`` (the system's own latency, from its
software), mapped through the vehicle link's TIMESYNC. Read (``read``):

* ``thread`` (default): a reader thread waits for frames and hands the newest over through a
  one-slot mailbox (no queue: a frame the agent has not taken is replaced, counted in
  ``overwritten``), so ``receive`` honours its timeout and a stream that stops reads as no
  pose (the agent's pose-loss failsafe). Hand-over delay: ``handover_us``.
* ``loop``: ``waitForNextFrame`` in the caller's thread: no hand-over, but ``receive`` cannot
  time out while the server is silent and ``receive(0)`` cannot peek; measured, not for flight
  (benchmarks/mocap_latency.py).

Rejected at the source and counted in ``rejections`` by reason: ``body_lost`` (the body is
not in the frame: occluded, or the system dropped it), ``frozen`` (the same pose bit for bit
as the frame before: a system repeating its last value; off for the static ``mock``),
``bad_sample`` (NaN, degenerate quaternion), ``no_timesync`` (no vehicle clock yet: fewer than ``MIN_TIMESYNC_SAMPLES`` exchanges),
``ambiguous_body`` (no BODY named and several in the stream), ``read_error``. A marker set
that jumps is the agent's pose gate's (``position_jump`` / ``attitude_jump``).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from offboard.mocap.client import MocapSpec, connect
from offboard.mocap.frames import MocapFrame, parse_frame
from sitl_bridge.mocap import Pose

# TIMESYNC exchanges before the first pose is stamped: with fewer the clock rate is not fitted
# yet, and a stamp taken on the unfitted map would jump when it is (the gate then holds the
# corrected stream off as time_future).
MIN_TIMESYNC_SAMPLES = 3
REASONS = ("body_lost", "frozen", "bad_sample", "no_timesync", "ambiguous_body", "read_error")


@dataclass(frozen=True)
class MocapSourceConfig:
    """``frame``: ``--mocap-frame`` (None: the backend's default); ``options``: the library's
    connection keys (``--mocap-option KEY=VALUE``)."""

    frame: str | None = None
    options: dict = field(default_factory=dict)
    read: str = "thread"
    latency_ms: float = 0.0
    frozen_check: bool | None = None  # None: on, except for the mock (a static pose by design)
    connect_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if self.read not in ("thread", "loop"):
            raise ValueError(f"mocap read must be 'thread' or 'loop', got {self.read!r}")
        if not (math.isfinite(self.latency_ms) and 0 <= self.latency_ms < 1000):
            raise ValueError(f"mocap latency must be in [0, 1000) ms, got {self.latency_ms:g}")


class MotionCaptureSource:
    """One rigid body of a libmotioncapture client as NED/FRD poses in the vehicle's clock.
    ``client``: an object with the library's interface (tests; None: connect ``spec``);
    ``vehicle_link``: the link whose TIMESYNC maps the arrival times (None: stamps stay in
    our monotonic clock, for tools without a vehicle)."""

    forwards_to_vehicle = True  # the vehicle's EKF needs these poses (lab set-up)
    via_link = None

    def __init__(self, spec: MocapSpec, vehicle_link=None, cfg: MocapSourceConfig = MocapSourceConfig(),
                 client=None, frame: MocapFrame | None = None):
        self.spec, self.cfg, self.vehicle_link = spec, cfg, vehicle_link
        self.url = spec.label
        self.frame = frame if frame is not None else parse_frame(cfg.frame, spec.backend)
        self.frozen_check = cfg.frozen_check if cfg.frozen_check is not None else spec.backend != "mock"
        self._latency_ns = int(cfg.latency_ms * 1e6)
        self.body = spec.body
        self.client = client if client is not None else connect(spec, cfg.connect_timeout_s)
        self._rejections = {r: 0 for r in REASONS}
        self._last_raw = None
        self.received = 0
        self.overwritten = 0
        self.error = ""
        self.read_wall_s = math.nan
        self.handover_us: deque[float] = deque(maxlen=4096)
        self._cv = threading.Condition()
        self._slot: tuple[Pose, int] | None = None
        self._closed = False
        self._thread = None
        if cfg.read == "thread":
            self._thread = threading.Thread(target=self._read_loop, name=f"mocap-{spec.backend}", daemon=True)
            self._thread.start()

    # --- PoseSource -------------------------------------------------------------------
    def receive(self, timeout_s: float) -> Pose | None:
        if self._thread is None:
            return self._receive_here(timeout_s)
        with self._cv:
            if self._slot is None and timeout_s > 0:
                self._cv.wait_for(lambda: self._slot is not None or self._closed, timeout_s)
            item, self._slot = self._slot, None
        if item is None:
            return None
        pose, arrival_ns = item
        self.handover_us.append((time.monotonic_ns() - arrival_ns) / 1e3)
        self.read_wall_s = arrival_ns / 1e9
        return pose

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=1.0)  # a reader blocked in a silent server stays a daemon

    @property
    def rejections(self) -> dict[str, int]:
        return {k: v for k, v in self._rejections.items() if v}

    @property
    def bad(self) -> int:
        r = self._rejections
        return r["bad_sample"] + r["no_timesync"] + r["body_lost"] + r["frozen"]

    # --- reading ----------------------------------------------------------------------
    def _receive_here(self, timeout_s: float) -> Pose | None:
        if timeout_s <= 0:
            return None  # the library cannot say whether a frame waits without waiting for it
        got = self._next_frame()
        if got is None:
            return None
        self.handover_us.append(0.0)
        self.read_wall_s = got[1] / 1e9
        return got[0]

    def _read_loop(self) -> None:
        while not self._closed:
            got = self._next_frame()
            if got is None:
                continue
            with self._cv:
                if self._slot is not None:
                    self.overwritten += 1
                self._slot = got
                self._cv.notify()

    def _next_frame(self) -> tuple[Pose, int] | None:
        """The next frame's pose and its arrival (monotonic ns), None if rejected."""
        try:
            self.client.waitForNextFrame()
            arrival_ns = time.monotonic_ns()
            bodies = self.client.rigidBodies
        except Exception as exc:  # a client that fails is no pose, never an exception mid-flight
            self.error = f"{type(exc).__name__}: {exc}"
            self._rejections["read_error"] += 1
            time.sleep(0.01)
            return None
        pose = self._convert(bodies, arrival_ns)
        if pose is None:
            return None
        self.received += 1
        return pose, arrival_ns

    def _convert(self, bodies, arrival_ns: int) -> Pose | None:
        name = self.body or self._only_body(bodies)
        if name is None:
            return None
        rb = bodies.get(name)
        if rb is None:
            self._rejections["body_lost"] += 1
            return None
        try:
            p = rb.position
            r = rb.rotation
            raw = (float(p[0]), float(p[1]), float(p[2]), float(r.w), float(r.x), float(r.y), float(r.z))
        except (AttributeError, TypeError, IndexError, ValueError):
            self._rejections["bad_sample"] += 1
            return None
        if self.frozen_check and raw == self._last_raw:
            self._rejections["frozen"] += 1
            return None
        self._last_raw = raw
        if not all(math.isfinite(v) for v in raw):
            self._rejections["bad_sample"] += 1
            return None
        try:
            q = self.frame.quat_frd_to_ned(raw[3:])
        except ValueError:  # a zero quaternion (some systems' "not tracked")
            self._rejections["bad_sample"] += 1
            return None
        t_usec = self._vehicle_usec(arrival_ns - self._latency_ns)
        if t_usec is None:
            self._rejections["no_timesync"] += 1
            return None
        return Pose(t_usec, self.frame.position_ned(raw[:3]), q)

    def _only_body(self, bodies) -> str | None:
        if len(bodies) == 1:
            self.body = next(iter(bodies))  # the only body: from now on that one
            return self.body
        if not bodies:
            self._rejections["body_lost"] += 1
        else:
            self._rejections["ambiguous_body"] += 1
            self.error = (f"{len(bodies)} rigid bodies in the stream ({', '.join(sorted(bodies))}): "
                          f"name one, {self.spec.backend}:HOST:BODY")
        return None

    def _vehicle_usec(self, capture_local_ns: int) -> int | None:
        if self.vehicle_link is None:
            return capture_local_ns // 1000
        ts = self.vehicle_link.timesync
        if not ts.valid or (ts.fit_rate and len(ts.samples) < MIN_TIMESYNC_SAMPLES):
            return None
        return ts.to_vehicle_usec(capture_local_ns)


def open_mocap_source(spec_text: str, vehicle_link, cfg: MocapSourceConfig = MocapSourceConfig(),
                      client=None) -> MotionCaptureSource:
    """``--pose BACKEND...`` -> the source (MocapError: cannot connect, MocapUnavailable:
    the extra is not installed)."""
    from offboard.mocap.client import parse_spec

    return MotionCaptureSource(parse_spec(spec_text, cfg.options), vehicle_link, cfg, client)
