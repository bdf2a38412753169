"""The motion-capture bridge alone (``fqlsni mocap``): every pose of a source that passes
the agent's plausibility gate goes to the vehicle as ODOMETRY (estimator VISION, LOCAL_NED,
capture time in the vehicle's clock) at the source's rate, for PX4's own position control.

``MocapBridge.step(timeout_s)`` handles one pose; ``status()`` is the live line's numbers
over the last second: rate (Hz of forwarded poses), age (vehicle now minus capture, ms, via
TIMESYNC) and rejected frames (at the source and by the gate, by reason)."""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, replace

from offboard.agent.estimator import StateEstimator
from offboard.agent.fast_mavlink import OdometryForwarder
from offboard.agent.pose_gate import PoseGate, PoseGateConfig


@dataclass(frozen=True)
class BridgeStatus:
    rate_hz: float
    age_ms: float  # p50 over the last second (NaN: no TIMESYNC yet)
    forwarded: int
    rejected: dict

    def line(self) -> str:
        rej = ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items())) or "none"
        age = "unknown" if math.isnan(self.age_ms) else f"{self.age_ms:.1f} ms"
        return f"rate {self.rate_hz:5.1f} Hz  age {age}  forwarded {self.forwarded}  rejected: {rej}"


class MocapBridge:
    def __init__(self, source, link, rate_hz: float = 100.0):
        self.source, self.link = source, link
        self.forwarder = OdometryForwarder(link)
        self.gate = PoseGate(replace(PoseGateConfig(), min_dt_s=0.4 / rate_hz))
        self.estimator = StateEstimator()
        self._sent_s: deque[float] = deque()
        self._ages_ms: deque[tuple[float, float]] = deque()

    def step(self, timeout_s: float) -> bool:
        """Forward the next pose if the gate accepts it; False if none came or it was rejected."""
        pose = self.source.receive(timeout_s)
        if pose is None:
            return False
        now = time.monotonic()
        if self.gate.check(pose, now, self.estimator.state) is not None:
            return False
        self.estimator.update(pose)
        self.forwarder.forward(pose)
        ts = self.link.timesync
        if ts.valid:
            self._ages_ms.append((now, (ts.to_vehicle_usec(time.monotonic_ns()) - pose.time_usec) / 1e3))
        self._sent_s.append(now)
        return True

    def status(self, window_s: float = 1.0) -> BridgeStatus:
        now = time.monotonic()
        while self._sent_s and self._sent_s[0] < now - window_s:
            self._sent_s.popleft()
        while self._ages_ms and self._ages_ms[0][0] < now - window_s:
            self._ages_ms.popleft()
        ages = sorted(a for _, a in self._ages_ms)
        rejected = dict(getattr(self.source, "rejections", {}) or {})
        for k, v in self.gate.counts.items():
            if v and k != "acquiring":
                rejected[f"gate.{k}"] = v
        return BridgeStatus(len(self._sent_s) / window_s, ages[len(ages) // 2] if ages else math.nan,
                            self.forwarder.sent, rejected)
