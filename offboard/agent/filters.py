"""Per-sample IIR low-pass filters (Butterworth, SOS form).

The agent differentiates pose samples to get velocities, accelerations and body rates;
differences amplify mocap noise, so each derivative passes through a Butterworth
low-pass designed once for the nominal pose rate and then run sample by sample (direct
form II transposed) in plain Python, which is cheaper per sample than calling
``scipy.signal.sosfilt`` on one value.

The design is the textbook one that ``scipy.signal.butter(N, fc, fs=fs, output='sos')``
makes (analog Butterworth poles, frequency pre-warped, bilinear transform, zeros at z = -1),
written out here because importing ``scipy.signal`` costs about 1 s of every agent start
(measured: 0.95 of the agent's 1.31 s of imports) for one call. tests/test_agent_units.py checks
it against scipy's design (same response to 1e-12) for orders 1-6.
"""

from __future__ import annotations

import cmath
import math


def butter_lowpass_sos(order: int, cutoff_hz: float, rate_hz: float) -> list[tuple[float, ...]]:
    """Digital Butterworth low-pass as second-order sections ``(b0, b1, b2, 1, a1, a2)``,
    each with unit DC gain (a real pole, for odd orders, as a first-order section last)."""
    if order < 1:
        raise ValueError(f"order {order} must be >= 1")
    fs2 = 2.0 * rate_hz
    warped = fs2 * math.tan(math.pi * cutoff_hz / rate_hz)  # rad/s: the analog prototype's cutoff
    sos = []
    for k in range(order // 2):  # one pole of each conjugate pair, upper half plane
        p = warped * cmath.exp(1j * math.pi * (2 * k + 1 + order) / (2 * order))
        z = (fs2 + p) / (fs2 - p)
        a1, a2 = -2.0 * z.real, abs(z) ** 2
        g = (1.0 + a1 + a2) / 4.0
        sos.append((g, 2.0 * g, g, 1.0, a1, a2))
    if order % 2:
        z = (fs2 - warped) / (fs2 + warped)
        g = (1.0 - z) / 2.0
        sos.append((g, g, 0.0, 1.0, -z, 0.0))
    return sos


class LowPass:
    """Butterworth low-pass for a vector of ``n`` channels, one sample per ``step``."""

    def __init__(self, cutoff_hz: float, rate_hz: float, order: int = 2, n: int = 3):
        if not 0 < cutoff_hz < rate_hz / 2:
            raise ValueError(f"cutoff {cutoff_hz} Hz must be in (0, {rate_hz / 2}) Hz")
        self.sos = butter_lowpass_sos(order, cutoff_hz, rate_hz)
        self.n = n
        self._z = [[[0.0, 0.0] for _ in self.sos] for _ in range(n)]
        self.primed = False

    def reset(self, value: tuple[float, ...] | None = None) -> None:
        """Start at rest at ``value`` (the DC steady state), or at zero."""
        self._z = [[[0.0, 0.0] for _ in self.sos] for _ in range(self.n)]
        self.primed = False
        if value is not None:
            for _ in range(200):  # settle the states onto the constant input
                self.step(value)
            self.primed = True

    def step(self, x: tuple[float, ...]) -> tuple[float, ...]:
        out = []
        for ch in range(self.n):
            v = x[ch]
            if not math.isfinite(v):
                v = 0.0
            for (b0, b1, b2, _a0, a1, a2), z in zip(self.sos, self._z[ch]):
                y = b0 * v + z[0]
                z[0] = b1 * v - a1 * y + z[1]
                z[1] = b2 * v - a2 * y
                v = y
            out.append(v)
        self.primed = True
        return tuple(out)
