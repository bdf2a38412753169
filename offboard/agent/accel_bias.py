"""Horizontal acceleration-bias estimate: the steady x/y acceleration the vehicle makes that the
agent did not ask for, fed forward as the hover-thrust estimate is for height.

Why: the x and y SNI channels have no integral action (N(s) = gamma/(tau s + 1) - beta), so a
steady horizontal acceleration disturbance d (an attitude estimate a degree or two off the
truth, a CG offset or trim, a steady wind's drag) leaves a steady position offset d / kappa.
PX4 SITL SIH showed it: the square flown 0.17-0.23 m short in x (PX4's attitude estimate about
1.9 deg off the truth). The channels' structure stays as the paper has it; the bias is
removed in front of them, as a disturbance observer:

    a_cmd  = horizontal NED acceleration the sent attitude and thrust ask for (FL model)
    d_meas = LP(a_meas) - LP(lag(a_cmd))      (same low-pass on both: equal delay; the
                                               command lagged by the inner loop's lag)
    d     <- d + dt / tau_s (d_meas - d)      only while airborne, unsaturated, nearly level
    v_x   <- v_x + ff_x - d_x,  v_y likewise  (offboard.agent.cascade)

bounded to ``max_m_s2`` (per axis), frozen on the ground and while the command is limited,
and logged in flight.csv (``bias_x_m_s2``, ``bias_y_m_s2``). In steady state the channels see
no disturbance, so the offset d / kappa goes to zero while their dynamics are unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.agent.filters import LowPass


@dataclass(frozen=True)
class AccelBiasConfig:
    enabled: bool = True
    tau_s: float = 2.0  # time constant of the estimate (slow against the x/y channels: 0.4 Hz crossover)
    max_m_s2: float = 0.85  # per axis, about g tan(5 deg)
    cutoff_hz: float = 1.0  # low-pass of measurement and command (equal delay)
    lag_s: float = 0.15  # inner-loop lag applied to the command (attitude -> acceleration)
    rate_hz: float = 100.0
    max_tilt_rad: float = math.radians(25.0)


def commanded_accel_ned(roll_rad: float, pitch_rad: float, yaw_rad: float, thrust_n: float,
                        mass_kg: float) -> tuple[float, float]:
    """Horizontal NED acceleration (m/s^2) of thrust ``thrust_n`` along body -z (FRD) at the
    attitude (ZYX Euler angles): the translational FL model (3.1.17) read forwards."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    sp = math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    k = thrust_n / mass_kg
    return (-k * (cr * sp * cy + sr * sy), -k * (cr * sp * sy - sr * cy))


class AccelBiasEstimator:
    """The bias ``value`` (x, y NED, m/s^2) subtracted from the x/y channel outputs."""

    def __init__(self, cfg: AccelBiasConfig = AccelBiasConfig()):
        self.cfg = cfg
        self.value = (0.0, 0.0)
        self.lp = LowPass(cfg.cutoff_hz, cfg.rate_hz, n=4)
        self._lag = (0.0, 0.0)
        self.updates = 0
        self._primed = False

    def update(self, acc_cmd: tuple[float, float], acc_meas: tuple[float, float], dt_s: float,
               airborne: bool, limited: bool, tilt_rad: float) -> tuple[float, float]:
        """One period after the setpoint left: command asked, acceleration measured (NED)."""
        cfg = self.cfg
        if not cfg.enabled or not (dt_s > 0 and all(map(math.isfinite, (*acc_cmd, *acc_meas)))):
            return self.value
        if not self._primed:
            self._lag = acc_cmd
            self.lp.reset((acc_cmd[0], acc_cmd[1], acc_meas[0], acc_meas[1]))
            self._primed = True
        k_lag = min(dt_s / cfg.lag_s, 1.0) if cfg.lag_s > 0 else 1.0
        self._lag = (self._lag[0] + k_lag * (acc_cmd[0] - self._lag[0]),
                     self._lag[1] + k_lag * (acc_cmd[1] - self._lag[1]))
        cx, cy, mx, my = self.lp.step((self._lag[0], self._lag[1], acc_meas[0], acc_meas[1]))
        if airborne and not limited and abs(tilt_rad) < cfg.max_tilt_rad:
            k = min(dt_s / cfg.tau_s, 1.0)
            lim = cfg.max_m_s2
            self.value = tuple(max(-lim, min(lim, b + k * ((m - c) - b)))
                               for b, m, c in zip(self.value, (mx, my), (cx, cy)))
            self.updates += 1
        return self.value
