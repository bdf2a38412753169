"""FQL-SNI: the SNI controller whose gamma and tau are adapted online by fuzzy Q-learning.

Per control period (paper Section III.C, Fig. "proposed strategy"):
  the agent sees e, learns from the last transition, picks the global actions
  a_gamma, a_tau (percent), the gains become gamma0 (1 + a_gamma/100) and
  tau0 (1 + a_tau/100) (``apply = "initial"``, the paper's "percentage variation of each
  gain according to its initial value"; ``"accumulate"`` multiplies the current gain
  instead), beta = gamma + kappa follows gamma (the paper's adaptive feed-forward gain),
  and every request is projected by the NI guard before the SNI law runs.
"""

from __future__ import annotations

import math

from offboard.control.base import AdaptedSNIMixin, InputGuard
from offboard.control.fql import FQLConfig, FuzzyQAgent
from offboard.control.ni_check import NIGuard
from offboard.control.sni import SNIController, SNIGains


class FQLSNIController(AdaptedSNIMixin):
    """The ``fql-sni`` kind: SNI (eq. SNIcontroller1) + FQL adaptation (3.2.23)/(3.2.24)."""

    def __init__(self, gains: SNIGains, cfg: FQLConfig = FQLConfig(), seed: int = 0,
                 guard: NIGuard | None = None, v_limit: float = math.inf) -> None:
        self.cfg = cfg
        self.sni = SNIController(gains, guard=guard, v_limit=v_limit)
        self.agent = FuzzyQAgent(cfg, seed=seed)
        self.input_guard = InputGuard()
        self._a = (0.0, 0.0)
        self.abs_action_sum = 0.0  # sum of |a_gamma| (%), for the diagnostics only
        self.steps = 0

    def reset(self) -> None:
        self.sni.reset()
        self.agent.reset()
        self._a = (0.0, 0.0)
        self.abs_action_sum = 0.0
        self.steps = 0

    def update(self, error: float, dt_s: float) -> float:
        if self.input_guard.bad(error, dt_s):
            return 0.0
        a_gamma, a_tau = self.agent.step(error, dt_s)
        self._a = (a_gamma, a_tau)
        self.abs_action_sum += abs(a_gamma)
        self.steps += 1
        s = self.sni
        if self.cfg.apply == "initial":
            g0, t0 = s.initial.gamma, s.initial.tau_s
        else:
            g0, t0 = s.gamma, s.tau_s
        s.set_gains(g0 * (1.0 + 0.01 * a_gamma), t0 * (1.0 + 0.01 * a_tau))
        return s.update(error, dt_s)

    def gains(self) -> dict[str, float]:
        g = self.sni.gains()
        g["a_gamma_pct"], g["a_tau_pct"] = self._a
        return g
