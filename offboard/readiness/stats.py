"""Pure statistics of message streams: rate, period jitter, gaps, dropouts, monotonicity,
MAVLink sequence loss, percentiles, tracking error. No I/O, no clocks: arrays in, numbers out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np


def percentile(values: Sequence[float] | np.ndarray, q: float) -> float:
    """q-th percentile (0..100) by linear interpolation; NaN for an empty input."""
    arr = np.asarray(values, dtype=float)
    arr = arr[np.isfinite(arr)]
    return float(np.percentile(arr, q)) if arr.size else float("nan")


@dataclass(frozen=True)
class StreamStats:
    """Timing of one stream over a window, in the clock of its timestamps (seconds)."""

    count: int
    span_s: float  # last minus first timestamp
    rate_hz: float  # (count - 1) / span, NaN with fewer than 2 samples
    nominal_period_s: float  # the source's own clock tick (median of undropped periods)
    jitter_p99_ms: float  # p99 of |period - k * nominal| (k = periods the interval spans)
    max_gap_s: float  # longest interval between samples, window edges included
    dropped: int  # samples missing at the nominal period (sum of k - 1)
    dropout_fraction: float  # dropped / (count + dropped)
    non_monotonic: int  # samples whose timestamp is not after the previous one's
    on_tick_fraction: float  # periods within 25 % of a tick of a whole number of ticks
    period_p1_ms: float = float("nan")  # the spread of the intervals themselves
    period_p99_ms: float = float("nan")


def stream_stats(timestamps_s: Sequence[float] | np.ndarray,
                 window_start_s: float | None = None,
                 window_end_s: float | None = None) -> StreamStats:
    """Statistics of a stream from its timestamps in arrival order.

    Non-monotonic timestamps (equal or going back) are counted and left out of the period
    statistics. Dropouts are counted against the stream's own tick, so that a
    stream that is merely slow is a rate problem, not a dropout problem. Gaps include the
    edges of the observation window when it is given (a stream that stops counts).
    """
    t = np.asarray(timestamps_s, dtype=float)
    t = t[np.isfinite(t)]
    n = int(t.size)
    non_mono = int(np.sum(np.diff(t) <= 0)) if n > 1 else 0
    mono = _monotone_subsequence(t)
    edges = [x for x in (window_start_s, window_end_s) if x is not None]
    if mono.size < 2:
        if edges:
            lo = window_start_s if window_start_s is not None else (mono[0] if mono.size else 0.0)
            hi = window_end_s if window_end_s is not None else lo
            gap = float(hi - lo)
        else:
            gap = float("inf") if n == 0 else 0.0
        return StreamStats(n, 0.0, float("nan"), float("nan"), float("nan"), gap, 0,
                           float("nan") if n == 0 else 0.0, non_mono, float("nan"))
    periods = np.diff(mono)
    span = float(mono[-1] - mono[0])
    # The source's tick: the median of the single periods (those under 1.5x the 10th
    # percentile), robust to dropouts up to ~90 % and to jitter.
    p10 = float(np.percentile(periods, 10))
    nominal = float(np.median(periods[periods <= 1.5 * p10]))
    k = np.maximum(np.rint(periods / nominal), 1.0)
    residual = np.abs(periods - k * nominal)
    dropped = int(np.sum(k - 1.0))
    gaps = list(periods)
    if window_start_s is not None:
        gaps.append(mono[0] - window_start_s)
    if window_end_s is not None:
        gaps.append(window_end_s - mono[-1])
    return StreamStats(
        count=n,
        span_s=span,
        rate_hz=(mono.size - 1) / span if span > 0 else float("nan"),
        nominal_period_s=nominal,
        jitter_p99_ms=percentile(residual, 99) * 1e3,
        max_gap_s=float(max(gaps)),
        dropped=dropped,
        dropout_fraction=dropped / (n + dropped) if n + dropped else float("nan"),
        non_monotonic=non_mono,
        on_tick_fraction=float(np.mean(residual <= 0.25 * nominal)),
        period_p1_ms=percentile(periods, 1) * 1e3,
        period_p99_ms=percentile(periods, 99) * 1e3,
    )


@dataclass(frozen=True)
class PromisedLoss:
    """Samples missing from a stream against the period it is promised at."""

    period_s: float  # the promised period
    gap_periods: float  # an interval longer than this many periods holds missing samples
    holes: int  # intervals longer than gap_periods * period_s
    missing: int  # samples missing in them: max(1, round(interval / period) - 1) each
    fraction: float  # missing / (received + missing); NaN with no samples


def promised_loss(timestamps_s: Sequence[float] | np.ndarray, period_s: float,
                  gap_periods: float) -> PromisedLoss:
    """Dropouts judged against the promised period, not the spacing of the stamps: a source
    whose stamps sit on a finer clock (PX4: a 125 Hz estimate sent at 100 Hz, stamps 8 or
    16 ms apart) loses nothing while every interval stays under ``gap_periods`` periods.
    Non-monotonic stamps are left out (counted by :func:`stream_stats`)."""
    mono = _monotone_subsequence(np.asarray(timestamps_s, dtype=float))
    mono = mono[np.isfinite(mono)]
    if mono.size < 2 or not period_s > 0:
        return PromisedLoss(period_s, gap_periods, 0, 0,
                            float("nan") if mono.size == 0 else 0.0)
    periods = np.diff(mono) / period_s
    long_ = periods[periods > gap_periods]
    missing = int(np.sum(np.maximum(1.0, np.rint(long_) - 1.0)))
    return PromisedLoss(period_s, gap_periods, int(long_.size), missing,
                        missing / (mono.size + missing))


def deviation_p99_ms(timestamps_s: Sequence[float] | np.ndarray, period_s: float) -> float:
    """p99 of |interval - k * period_s| (k = the whole periods it spans, at least 1), ms: the
    jitter of a stream measured against a given period instead of its own tick."""
    mono = _monotone_subsequence(np.asarray(timestamps_s, dtype=float))
    if mono.size < 2 or not period_s > 0:
        return float("nan")
    periods = np.diff(mono)
    k = np.maximum(np.rint(periods / period_s), 1.0)
    return percentile(np.abs(periods - k * period_s), 99) * 1e3


def _monotone_subsequence(t: np.ndarray) -> np.ndarray:
    """The samples that are strictly later than every earlier kept sample."""
    if t.size == 0:
        return t
    keep = np.empty(t.size, dtype=bool)
    keep[0] = True
    keep[1:] = t[1:] > np.maximum.accumulate(t)[:-1]
    return t[keep]


def max_gap_s(times_s: Sequence[float] | np.ndarray, window_start_s: float,
              window_end_s: float) -> float:
    """Longest silence in [window_start, window_end] given event times (sorted or not)."""
    t = np.sort(np.asarray(times_s, dtype=float))
    points = np.concatenate(([window_start_s], t[(t >= window_start_s) & (t <= window_end_s)],
                             [window_end_s]))
    return float(np.max(np.diff(points)))


@dataclass(frozen=True)
class SequenceLoss:
    """Packets received and inferred lost from MAVLink's 8-bit sequence numbers."""

    received: int
    lost: int
    duplicates: int  # repeated or reordered packets (no loss counted for them)

    @property
    def loss_fraction(self) -> float:
        total = self.received + self.lost
        return self.lost / total if total else float("nan")

    def __add__(self, other: "SequenceLoss") -> "SequenceLoss":
        return SequenceLoss(self.received + other.received, self.lost + other.lost,
                            self.duplicates + other.duplicates)


def sequence_loss(seqs: Sequence[int]) -> SequenceLoss:
    """Loss of one sender's packets (one system/component) from their sequence numbers.

    A forward step d (mod 256) means d - 1 packets were lost. A step of 0 or a backward
    step (d > 128, i.e. an old packet arriving late) is a duplicate or reorder, not loss.
    """
    if not seqs:
        return SequenceLoss(0, 0, 0)
    lost = dup = 0
    prev = int(seqs[0]) & 0xFF
    for s in seqs[1:]:
        s = int(s) & 0xFF
        d = (s - prev) & 0xFF
        if d == 0 or d > 128:
            dup += 1
            continue
        lost += d - 1
        prev = s
    return SequenceLoss(len(seqs), lost, dup)


def tracking_error_m(ref_t_s: Sequence[float] | np.ndarray, ref_xyz: np.ndarray,
                     est_t_s: Sequence[float] | np.ndarray, est_xyz: np.ndarray) -> np.ndarray:
    """|estimate - reference| (m) at each estimate time inside the reference's time span.

    The reference (the pose we forwarded) is interpolated linearly per axis; estimates
    outside its span are left out rather than extrapolated.
    """
    rt = np.asarray(ref_t_s, dtype=float)
    et = np.asarray(est_t_s, dtype=float)
    rx = np.asarray(ref_xyz, dtype=float).reshape(-1, 3)
    ex = np.asarray(est_xyz, dtype=float).reshape(-1, 3)
    if rt.size < 2 or et.size == 0:
        return np.empty(0)
    order = np.argsort(rt, kind="stable")
    rt, rx = rt[order], rx[order]
    inside = (et >= rt[0]) & (et <= rt[-1])
    et, ex = et[inside], ex[inside]
    ref_at = np.column_stack([np.interp(et, rt, rx[:, i]) for i in range(3)])
    return np.linalg.norm(ex - ref_at, axis=1)


def finite(x: float | None) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)
