"""The FL's mass, re-estimated in flight: the hover-thrust estimate of the agent, for (3.1.17).

The paper's FL ``U1 = m (g + v_z) / (cos(roll) cos(pitch))`` uses the nominal mass. On a
heavier vehicle (a payload, the `mistuned-heavy` plant) the loop then sees the plant
``h'' = (m_hat / m)(g + v_z) - g``: a steady ``v_z = (m / m_hat - 1) g`` is needed just to hover
(taken from the z channel's limited authority, and left as the offset ``v_z / kappa``: the SNI
has no integral action), and the loop gain is ``m_hat / m`` of the one the guard verified.
Estimating ``m_hat`` from the vertical balance, as PX4's hover-thrust estimator and our agent
(:mod:`offboard.agent.hover`) do, moves both back: the offset and the authority it takes go
to zero and the loop gain to the designed one. It is a model estimate, not a gain: the
channel controllers, their guard boxes and their limits are untouched.

The z channel's authority stays the declared one, in newtons: its limit ``v_limit`` was
set as a share of the nominal vehicle's thrust (``[z.limits]``, the split between thrust and
the attitude torques), so with the estimate the thrust asked for is capped at what the
nominal FL gives at ``v_limit``, ``m_nom (g + v_limit)``: ``v_z <= (m_nom / m_hat)(g + v_limit) - g``
(:meth:`HoverModel.limit_v_z`). Without the cap a heavier vehicle climbing takes the rotors to
their maximum and the mixer cuts the yaw torque (measured: +7.7 % yaw RMSE on ``disturbed``).

Measurement per control period (the estimator of :mod:`offboard.agent.hover` on a normalised
thrust whose nominal hover value is 0.5): ``u = U1 / (m_nom g) 0.5`` and the measured vertical
acceleration; ``m_hat = m_nom u_hover / 0.5``, bounded to ``1 +- max_change`` of the nominal,
not updated while the mixer saturates or beyond ``max_tilt_rad``.
"""

from __future__ import annotations

import math

from offboard.agent.hover import HoverConfig, HoverThrustEstimator
from simulator.params import VehicleParams

NOMINAL_HOVER_NORM = 0.5  # any value in (0.05, 0.95): only the ratio u_hover / initial is used


class HoverModel:
    """m_hat of the FL from (U1, attitude, measured vertical acceleration), one call per period."""

    def __init__(self, nominal: VehicleParams, cfg: HoverConfig = HoverConfig(),
                 v_limit_m_s2: float = math.inf) -> None:
        self.m_nom_kg, self.g = nominal.mass_kg, nominal.g_m_s2
        self.v_limit_m_s2 = float(v_limit_m_s2)
        self.estimator = HoverThrustEstimator(NOMINAL_HOVER_NORM, g_m_s2=self.g, cfg=cfg)
        self.capped = 0  # periods whose v_z the thrust budget lowered

    def limit_v_z(self, v_z_m_s2: float) -> float:
        """v_z such that ``m_hat (g + v_z) <= m_nom (g + v_limit)``: the declared thrust budget."""
        cap = self.m_nom_kg / self.mass_kg * (self.g + self.v_limit_m_s2) - self.g
        if v_z_m_s2 > cap:
            self.capped += 1
            return cap
        return v_z_m_s2

    @property
    def mass_kg(self) -> float:
        return self.m_nom_kg * self.estimator.value / NOMINAL_HOVER_NORM

    def update(self, thrust_n: float, roll_rad: float, pitch_rad: float, acc_up_m_s2: float,
               dt_s: float, saturated: bool) -> float:
        """One period: returns the FL mass (kg) for the next one."""
        c = max(-1.0, min(1.0, math.cos(roll_rad) * math.cos(pitch_rad)))
        u = thrust_n / (self.m_nom_kg * self.g) * NOMINAL_HOVER_NORM
        self.estimator.update(u, math.acos(c), acc_up_m_s2, dt_s, airborne=True, saturated=saturated)
        return self.mass_kg
