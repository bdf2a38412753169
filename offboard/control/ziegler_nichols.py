"""Ziegler-Nichols tuning from an Astrom-Hagglund relay-feedback experiment.

The relay u = d sign(r - y) (optionally with hysteresis eps) drives the plant into a limit
cycle of amplitude a and period T_u; the describing function of the relay gives the
ultimate gain K_u = 4 d / (pi sqrt(a^2 - eps^2)). The classic Z-N PID rules then give
kp = 0.6 K_u, Ti = T_u / 2, Td = T_u / 8.

A double integrator has no finite ultimate gain (its phase is -180 deg at every
frequency, lags push it below), so for the quadrotor channels the experiment runs on the
channel with a fixed rate-feedback loop v = u - k_v dy/dt closed around it (PX4's
cascade has the same inner rate damping); the resulting PID acts on e alone, with k_v
folded into its derivative gain (k_v de/dt = -k_v dy/dt for a constant reference).
See :func:`offboard.control.tuning.tune_pid`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from offboard.control.pid import PIDGains


@dataclass(frozen=True)
class RelayResult:
    """Outcome of a relay experiment: ultimate gain and period, limit-cycle amplitude."""

    ku: float
    tu_s: float
    amplitude: float
    cycles: int


def relay_experiment(plant_step: Callable[[float], float], dt_s: float, relay_amplitude: float,
                     duration_s: float, hysteresis: float = 0.0, reference: float = 0.0,
                     settle_fraction: float = 0.5) -> RelayResult:
    """Run u = +/-d on e = r - y (with hysteresis) and measure the limit cycle.

    ``plant_step(u)`` advances the plant by ``dt_s`` with input u and returns y. The first
    ``settle_fraction`` of the run is discarded; period and amplitude come from the
    upward zero crossings of y - mean(y) in the rest. Raises ValueError if fewer than
    two full cycles are seen (no sustained oscillation: no finite ultimate gain).
    """
    if not (relay_amplitude > 0 and dt_s > 0 and duration_s > 0 and hysteresis >= 0):
        raise ValueError("relay_experiment needs positive amplitude, dt_s, duration_s")
    n = int(round(duration_s / dt_s))
    ys = np.empty(n)
    u = relay_amplitude
    y = 0.0
    for k in range(n):
        e = reference - y
        if e > hysteresis:
            u = relay_amplitude
        elif e < -hysteresis:
            u = -relay_amplitude
        y = float(plant_step(u))
        if not math.isfinite(y):
            raise ValueError("relay experiment diverged (non-finite output)")
        ys[k] = y
    tail = ys[int(n * settle_fraction):]
    tail = tail - 0.5 * (tail.max() + tail.min())
    up = np.flatnonzero((tail[:-1] < 0.0) & (tail[1:] >= 0.0))
    if up.size < 3:
        raise ValueError("relay experiment: no sustained oscillation (fewer than two cycles)")
    # sub-sample crossing times by linear interpolation
    frac = -tail[up] / (tail[up + 1] - tail[up])
    times = (up + frac) * dt_s
    periods = np.diff(times)
    tu = float(np.mean(periods))
    seg = tail[up[0]:up[-1] + 1]
    a = 0.5 * float(seg.max() - seg.min())
    if a <= hysteresis:
        raise ValueError("relay experiment: oscillation amplitude not above the hysteresis")
    ku = 4.0 * relay_amplitude / (math.pi * math.sqrt(a * a - hysteresis * hysteresis))
    return RelayResult(ku=ku, tu_s=tu, amplitude=a, cycles=int(periods.size))


ZN_RULES = {  # (kp / Ku, Ti / Tu, Td / Tu)
    "classic": (0.6, 0.5, 0.125),
    "no-overshoot": (0.2, 0.5, 1.0 / 3.0),  # the Z-N table's "no overshoot" PID row
    # the relay-feedback (ATV) rule of Tyreus & Luyben (1992): kp = Ku/2.2, Ti = 2.2 Tu, Td = Tu/6.3,
    # far less integral action for loops that Z-N's Ti = Tu/2 makes oscillatory
    "tyreus-luyben": (1.0 / 2.2, 2.2, 1.0 / 6.3),
}


def zn_pid(ku: float, tu_s: float, extra_kd: float = 0.0, rule: str = "classic") -> PIDGains:
    """Z-N PID from Ku, Tu (+ folded rate damping in kd).

    classic: kp = 0.6 Ku, Ti = Tu/2, Td = Tu/8; no-overshoot: kp = 0.2 Ku, Ti = Tu/2, Td = Tu/3;
    tyreus-luyben: kp = Ku/2.2, Ti = 2.2 Tu, Td = Tu/6.3.
    """
    if not (ku > 0 and tu_s > 0 and math.isfinite(ku) and math.isfinite(tu_s)):
        raise ValueError(f"Z-N needs finite Ku > 0 and Tu > 0, got {ku}, {tu_s}")
    if rule not in ZN_RULES:
        raise ValueError(f"unknown Z-N rule {rule!r} (known: {', '.join(ZN_RULES)})")
    f_kp, f_ti, f_td = ZN_RULES[rule]
    kp = f_kp * ku
    return PIDGains(kp=kp, ki=kp / (f_ti * tu_s), kd=kp * f_td * tu_s + extra_kd)
