"""Compute: the real controller's compute per control period, and a real 100 Hz deadline
loop's timing on this computer. `measure_*` time things; `evaluate_compute` is pure."""

from __future__ import annotations

import math
import time

import numpy as np

from .observations import ComputeObservation
from .result import Check, Status, fmt, grade_high
from .stats import percentile
from .thresholds import ComputeThresholds


def _controllers(kind: str, channels: list[str]):
    from offboard.control import make_channel_controller

    return [make_channel_controller(kind, ch) for ch in channels]


def _error_signal(i: int) -> float:
    """A tracking error that exercises the adaptation (sine plus steps), metres."""
    return 0.5 * math.sin(0.07 * i) + (0.3 if (i // 150) % 2 else -0.3)


def measure_compute(th: ComputeThresholds) -> ComputeObservation:
    """Time `samples` control periods (every channel's update) back to back, then run a
    deadline loop at `loop_rate_hz` for `loop_duration_s` doing the same work."""
    try:
        ctrls = _controllers(th.controller, th.channels)
    except Exception as exc:  # unknown kind/channel, missing gains: say so, do not crash
        return ComputeObservation(th.controller, th.channels, [], [], th.loop_rate_hz, [],
                                  error=f"cannot build controller '{th.controller}': {exc}")
    dt_s = 1.0 / th.loop_rate_hz
    compute_ms = []
    clock = time.perf_counter_ns
    for i in range(th.samples):
        e = _error_signal(i)
        t0 = clock()
        for c in ctrls:
            c.update(e, dt_s)
        compute_ms.append((clock() - t0) / 1e6)
    periods_ms, lateness_ms = run_deadline_loop(ctrls, th.loop_rate_hz, th.loop_duration_s)
    return ComputeObservation(th.controller, th.channels, compute_ms, periods_ms,
                              th.loop_rate_hz, lateness_ms)


def run_deadline_loop(ctrls, rate_hz: float, duration_s: float) -> tuple[list[float], list[float]]:
    """A fixed-rate loop (absolute deadlines, no drift) updating the controllers each
    period. Returns the measured period of each iteration and how late each iteration
    started after its deadline, in ms."""
    period_ns = int(1e9 / rate_hz)
    n = max(2, int(duration_s * rate_hz))
    clock = time.perf_counter_ns
    start = clock()
    stamps, late = [], []
    for k in range(n):
        deadline = start + k * period_ns
        while (left := deadline - clock()) > 0:
            time.sleep(left / 1e9 if left > 200_000 else 0)
        now = clock()
        stamps.append(now)
        late.append((now - deadline) / 1e6)
        e = _error_signal(k)
        for c in ctrls:
            c.update(e, 1.0 / rate_hz)
    return list(np.diff(np.array(stamps, dtype=np.int64)) / 1e6), late


def evaluate_compute(obs: ComputeObservation, th: ComputeThresholds) -> list[Check]:
    names = ("compute.controller", "compute.loop_jitter", "compute.missed_periods")
    if obs.error or not obs.compute_ms or not obs.loop_periods_ms or not obs.loop_lateness_ms:
        why = obs.error or "nothing measured"
        return [Check(n, Status.FAIL, "not measured", "", why) for n in names]
    p50, p99 = percentile(obs.compute_ms, 50), percentile(obs.compute_ms, 99)
    nominal_ms = 1e3 / obs.loop_rate_hz
    periods = np.asarray(obs.loop_periods_ms)
    jitter = np.abs(periods - nominal_ms)
    j99 = percentile(jitter, 99)
    lateness = np.asarray(obs.loop_lateness_ms)
    missed = int(np.sum(lateness > nominal_ms))  # started after the next deadline: skipped
    frac = missed / max(1, lateness.size)
    chans = "+".join(obs.channels)
    return [
        Check("compute.controller", grade_high(p99, th.compute_p99_warn_ms, th.compute_p99_fail_ms),
              fmt(p99, "ms", 3),
              f"p99 <= {th.compute_p99_warn_ms:g} ms PASS, > {th.compute_p99_fail_ms:g} ms FAIL",
              f"{obs.controller} channels {chans}, {len(obs.compute_ms)} periods, "
              f"p50 {p50:.3f} ms"),
        Check("compute.loop_jitter", grade_high(j99, th.loop_jitter_warn_ms, th.loop_jitter_fail_ms),
              fmt(j99, "ms", 2),
              f"p99 <= {th.loop_jitter_warn_ms:g} ms PASS, > {th.loop_jitter_fail_ms:g} ms FAIL",
              f"|period - {nominal_ms:g} ms| over {periods.size} periods at "
              f"{obs.loop_rate_hz:g} Hz, max {float(np.max(jitter)):.2f} ms"),
        Check("compute.missed_periods",
              Status.PASS if missed == 0 else
              Status.FAIL if frac > th.missed_fail_fraction else Status.WARN,
              f"{missed} of {lateness.size} periods",
              f"0 periods PASS, > {th.missed_fail_fraction:.0%} FAIL",
              f"iterations starting more than a period ({nominal_ms:g} ms) after their "
              f"deadline; max lateness {float(np.max(lateness)):.1f} ms"),
    ]
