"""Constant-size statistics of a flight of any length (the agent's memory must not grow with
the flight: the 30-minute soak, docs/reliability.md).

* ``TimingSeries``: per-period durations (ms). Percentiles of the whole flight from a
  log-binned histogram (bins 1 % wide: a percentile is exact to 1 %), the exact maximum,
  and the last ``keep`` samples exactly (``recent()``, for benchmarks).
* ``ErrorRecord``: the tracking error e = ref - meas of the track and hold periods, the one
  thing the metrics need, as float32 (24 bytes a period for six channels plus the time),
  with each reference's running min/max for the settling band
  (``offboard.metrics.error_summary``).
"""

from __future__ import annotations

import math
from array import array

import numpy as np

from offboard.metrics import error_summary, wrap_pi

_LO_MS = 1e-3  # the first bin's lower edge: 1 us
_STEP = math.log(1.01)  # 1 % wide bins
_BINS = int(math.log(1e5 / _LO_MS) / _STEP) + 2  # up to 100 s


class TimingSeries:
    def __init__(self, keep: int = 65536):
        self._hist = np.zeros(_BINS, dtype=np.int64)
        self._ring = array("d", [0.0]) * keep
        self._keep = keep
        self.count = 0
        self.max = 0.0
        self.last = math.nan

    def append(self, v_ms: float) -> None:
        self._ring[self.count % self._keep] = v_ms
        self.count += 1
        self.last = v_ms
        if v_ms > self.max:
            self.max = v_ms
        k = 0 if v_ms <= _LO_MS else min(_BINS - 1, int(math.log(v_ms / _LO_MS) / _STEP) + 1)
        self._hist[k] += 1

    def __len__(self) -> int:
        return self.count

    def percentile(self, q: float) -> float:
        """The q-th percentile (0..100) of every sample, to 1 %: the upper edge of its bin,
        capped by the maximum."""
        if self.count == 0:
            return 0.0
        rank = max(1, math.ceil(q / 100.0 * self.count))
        k = int(np.searchsorted(np.cumsum(self._hist), rank))
        edge = _LO_MS * math.exp(_STEP * k)
        return min(edge, self.max)

    def recent(self) -> np.ndarray:
        """The last min(count, keep) samples, oldest first."""
        n = min(self.count, self._keep)
        a = np.frombuffer(self._ring, dtype=np.float64)
        if self.count <= self._keep:
            return a[:n].copy()
        i = self.count % self._keep
        return np.concatenate([a[i:], a[:i]])


class ErrorRecord:
    """Tracking errors of the periods the metrics cover, in float32."""

    def __init__(self, channels: tuple[str, ...]):
        self.channels = channels
        self.t = array("d")
        self.e = {c: array("f") for c in channels}
        self.ref_min = {c: math.inf for c in channels}
        self.ref_max = {c: -math.inf for c in channels}

    def append(self, t_s: float, refs, meas) -> None:
        self.t.append(t_s)
        for c, r, m in zip(self.channels, refs, meas):
            err = r - m
            if c == "yaw":
                err = float(wrap_pi(err))
            self.e[c].append(err)
            if r < self.ref_min[c]:
                self.ref_min[c] = r
            if r > self.ref_max[c]:
                self.ref_max[c] = r

    def __len__(self) -> int:
        return len(self.t)

    def summary(self) -> dict:
        t = np.frombuffer(self.t, dtype=np.float64)
        out = {}
        for c in self.channels:
            e = np.frombuffer(self.e[c], dtype=np.float32).astype(np.float64)
            out[c] = error_summary(t, e, self.ref_max[c] - self.ref_min[c], c)
        return out
