"""PID baseline: parallel form with a filtered derivative and a clamped integrator.

v = kp e + ki (integral of e dt) + kd de/dt, the derivative low-passed with time constant
Td / n_filter (Td = kd / kp), the integrator clamped so that ki * I stays within the
output limit (anti-windup). Backward-Euler discretisation, pure-Python floats.

Downstream saturation (conditional integration, Astrom & Hagglund, "Advanced PID control",
3.5): when what the output asked for was limited further down the cascade (the tilt or the
thrust of the attitude setpoint, the rate command of the rates mode), the caller reports it
with ``hold_integration(sign)``, and the last period's integration is taken back if it pushed
in the limited direction. Without it the integrator of a channel whose command is clipped
downstream winds up on the error it cannot act on (the rates-mode Z-N PID swung to 45 deg of
roll after a tilt-limited leg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.control.base import InputGuard, clamp


@dataclass(frozen=True)
class PIDGains:
    """Parallel PID gains (units: v per e, per e s, per e/s)."""

    kp: float
    ki: float
    kd: float
    n_filter: float = 10.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "n_filter"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"PID gain {name} must be a finite number >= 0, got {v!r}")
        if self.kp <= 0 or self.n_filter <= 0:
            raise ValueError("PID kp and n_filter must be > 0")


class PIDController:
    """The ``pid`` kind (gains from the Ziegler-Nichols procedure, see ziegler_nichols.py)."""

    def __init__(self, gains: PIDGains, v_limit: float = math.inf) -> None:
        self.g = gains
        self.v_limit = float(v_limit)
        self.tau_f_s = gains.kd / (gains.kp * gains.n_filter)
        self.input_guard = InputGuard()
        self.reset()

    @property
    def nonfinite_events(self) -> int:
        """Non-finite errors or periods received (each answered with v = 0)."""
        return self.input_guard.nonfinite_events

    def reset(self) -> None:
        self._i = 0.0
        self._di = 0.0
        self._d = 0.0
        self._e_prev = None

    def update(self, error: float, dt_s: float) -> float:
        if self.input_guard.bad(error, dt_s):
            return 0.0
        g = self.g
        e_prev = error if self._e_prev is None else self._e_prev
        self._e_prev = error
        self._d = (self.tau_f_s * self._d + g.kd * (error - e_prev)) / (self.tau_f_s + dt_s)
        self._di = error * dt_s
        self._i += self._di
        if g.ki > 0.0 and self.v_limit != math.inf:
            lim = self.v_limit / g.ki
            self._i = min(max(self._i, -lim), lim)
        return clamp(g.kp * error + g.ki * self._i + self._d, self.v_limit)

    def hold_integration(self, limited_sign: float) -> None:
        """The last output was limited downstream in the direction ``limited_sign`` (> 0: it
        asked for more than it got, < 0: less): take back the last period's integration if
        it pushed that way (conditional integration). Returns nothing; idempotent per period."""
        if self._di * limited_sign > 0.0:
            self._i -= self._di
            self._di = 0.0

    def gains(self) -> dict[str, float]:
        return {"kp": self.g.kp, "ki": self.g.ki, "kd": self.g.kd}
