"""TIMESYNC: the vehicle's clock as seen from ours (offset, rate, round-trip time).

Protocol (MAVLink TIMESYNC): we send ``tc1 = 0, ts1 = our ns``; the vehicle answers with
``tc1 = its ns, ts1 = ours echoed``. One exchange gives RTT = now - ts1 and a clock sample
(vehicle ns at the midpoint of the exchange). A simulated vehicle running at ``--speed K``
has a clock that runs K times ours, so we fit ``vehicle = a + b * local`` by least squares
over the recent samples (b = 1 for a real-time vehicle) instead of a bare offset. Samples
whose RTT exceeds 3x the best recent RTT are rejected: they carry queueing delay.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TimeSyncSample:
    local_ns: int  # midpoint of the exchange in our clock (time.monotonic_ns)
    remote_ns: int  # the vehicle's clock at that moment
    rtt_ns: int


class TimeSyncEstimator:
    """Map our monotonic clock to the vehicle's clock from TIMESYNC exchanges."""

    def __init__(self, window: int = 20, max_rtt_s: float = 0.5, fit_rate: bool = True):
        self.samples: deque[TimeSyncSample] = deque(maxlen=window)
        self.max_rtt_ns = int(max_rtt_s * 1e9)
        self.fit_rate = fit_rate
        self.rejected = 0
        self._a = 0.0  # vehicle_ns = a + b * (local_ns - t0)
        self._b = 1.0
        self._t0 = 0

    @property
    def valid(self) -> bool:
        return len(self.samples) > 0

    def add_exchange(self, sent_local_ns: int, remote_ns: int, recv_local_ns: int) -> bool:
        """Feed one request/response pair; False if the sample was rejected."""
        rtt = recv_local_ns - sent_local_ns
        if rtt < 0 or rtt > self.max_rtt_ns or remote_ns <= 0:
            self.rejected += 1
            return False
        best = min((s.rtt_ns for s in self.samples), default=rtt)
        if len(self.samples) >= 3 and rtt > 3 * max(best, 200_000):
            self.rejected += 1
            return False
        self.samples.append(TimeSyncSample((sent_local_ns + recv_local_ns) // 2, remote_ns, rtt))
        self._refit()
        return True

    def _refit(self) -> None:
        loc = np.array([s.local_ns for s in self.samples], dtype=np.int64)
        rem = np.array([s.remote_ns for s in self.samples], dtype=np.int64)
        self._t0 = int(loc[-1])
        x = (loc - self._t0).astype(float)
        y = (rem - rem[-1]).astype(float)
        if self.fit_rate and len(x) >= 3 and np.ptp(x) > 0:
            b, a = np.polyfit(x, y, 1)
        else:
            b, a = 1.0, float(np.mean(y - x))
        self._b = float(b)
        self._a = float(a) + float(rem[-1])

    @property
    def rate(self) -> float:
        """Vehicle clock seconds per local second (the simulator's speed factor)."""
        return self._b

    @property
    def offset_ns(self) -> int:
        """vehicle_ns - local_ns at the latest sample."""
        return int(self._a) - self._t0

    @property
    def rtt_ms(self) -> float:
        return self.samples[-1].rtt_ns / 1e6 if self.samples else float("nan")

    def to_vehicle_ns(self, local_ns: int) -> int:
        if not self.samples:
            raise RuntimeError("TIMESYNC has no sample yet: the vehicle clock is unknown")
        return int(self._a + self._b * (local_ns - self._t0))

    def to_vehicle_usec(self, local_ns: int) -> int:
        return self.to_vehicle_ns(local_ns) // 1000

    def to_local_ns(self, vehicle_ns: int) -> int:
        """The inverse of to_vehicle_ns: our clock when the vehicle's read vehicle_ns."""
        if not self.samples:
            raise RuntimeError("TIMESYNC has no sample yet: the vehicle clock is unknown")
        return int(self._t0 + (vehicle_ns - self._a) / self._b)


def stamp_for_vehicle_usec(link, vehicle_usec: int) -> int:
    """time_usec of a pose sent to the vehicle (ODOMETRY, VISION_POSITION_ESTIMATE): in OUR clock,
    the one our answers to its TIMESYNC requests carry. PX4 maps such a stamp into its own clock
    (Timesync::sync_stamp: stamp + its offset estimate, once converged after ~50 s of exchanges;
    before that it stamps the arrival). Sent in the vehicle's clock the offset was added twice,
    and EKF2 stopped fusing vision ~50 s in wherever the two clocks differ (real hardware; our
    HIL backend). ``vehicle_usec``: the capture time in the vehicle's clock; without a TIMESYNC
    fit: now (what PX4 would use anyway)."""
    ts = getattr(link, "timesync", None)
    if ts is None or not ts.valid:
        return time.monotonic_ns() // 1000
    return ts.to_local_ns(vehicle_usec * 1000) // 1000
