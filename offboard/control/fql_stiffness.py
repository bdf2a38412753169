"""FQL-stiffness: fuzzy Q-learning of the SNI stiffness kappa and gain gamma from windowed tracking quality.

The ``fql-stiffness`` kind. Same SNI law and NI guard as ``fql-sni``; what differs
(each choice, its reason and its ablation switch in :class:`StiffnessConfig`;
docs/controllers.md "FQL-stiffness", numbers in docs/results.md):

* **State: offset and variation over a window**, not the instantaneous error. x1 = |e_bar| /
  e_n with e_bar the error low-passed over ``window_s`` (the steady offset a load or a
  fault leaves, ``d / kappa``), x2 = sqrt(low-passed (e - e_bar)^2) / e_n (what moves: steps,
  turbulence, oscillation). e_n = ``offset_fraction`` x the channel's e_scale. Three
  triangular sets Z, S, B on [0, 2] each, 9 rules, product inference.
* **Actions on kappa and gamma** (``adapt_kappa``, ``adapt_gamma``): kappa is the DC stiffness
  that sets the offset under a load; gamma the high-frequency gain beta - kappa that restores
  the loop gain when the plant is heavier than the model. tau is not adapted (the paper's
  +-0.002 % is no lever).
* **Rates, accumulated** (``rate_per_s``): each output's global action a in [-1, 1] moves its
  gain by ``exp(a rate dt)`` per period, so a held action walks the gain across the guard box
  in about a second and releases it where the offset vanished (a percentage of the initial
  value, as the paper applies, would snap back the moment the rule changes).
* **Decisions every ``decision_s``, reward over that window** (``windowed_reward``): R = the
  relative decrease of the mean squared error between the last two decision windows,
  (J_prev - J) / max(J_prev, J, J_floor) in [-1, 1]; ``False`` = the paper's one-step reward
  1/(1+|e'|) - 1/(1+|e|) with a decision every period.
* **A prior q-table** (``prior``): rules with a persistent offset and little variation start
  with q = +``prior_q`` on "raise" for both outputs, every other rule on "hold"; learning
  (``eta``, discount ``sigma``, exploration ``epsilon`` per decision, no pure-exploration
  phase: exploring with a load on would cost the flight) then keeps or unlearns it.
  ``eta = 0`` is the fuzzy rules alone.
* **The FL's mass re-estimated** (``adapt_hover``, in ``fqlsni compare``): a heavier vehicle
  than the model takes a steady ``(m / m_hat - 1) g`` of the z channel's authority just to
  hover and leaves it as an offset; the agent's hover-thrust estimator
  (:mod:`offboard.control.hover_model`) removes both. A model estimate, not a gain: the guard
  boxes and limits are untouched. In flight the agent's hover estimate does this for every kind.
* Every request goes through ``SNIController.set_gains`` -> the NI guard box of gains.toml
  ``[ch.guard]``, the one place that bounds every learner.

Non-finite errors answer v = 0 and leave the learner untouched; finite errors are clipped to
+-1000 e_n before the statistics, so +-1e9 cannot overflow them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offboard.control.base import AdaptedSNIMixin, InputGuard
from offboard.control.ni_check import NIGuard
from offboard.control.sni import SNIController, SNIGains

ACTIONS = (-1.0, 0.0, 1.0)  # lower, hold, raise (x rate_per_s, on ln gain)
HOLD, RAISE = 1, 2
SETS = 3  # Z, S, B on [0, 2]


@dataclass(frozen=True)
class StiffnessConfig:
    """Settings of ``fql-stiffness``; the booleans are the ablation switches."""

    window_s: float = 0.5  # time constant of e_bar and of the variation estimate
    decision_s: float = 0.1  # one decision (and one learning step) per window of this length
    rate_per_s: float = 2.0  # |d ln(gain) / dt| at a full action
    offset_fraction: float = 0.05  # e_n = offset_fraction x e_scale (unit offset of the state)
    eta: float = 0.05  # learning rate (0: the prior rules alone)
    sigma: float = 0.8  # discount per decision
    epsilon: float = 0.05  # exploration probability per rule and decision
    prior_q: float = 0.3  # initial q of the preferred action of a rule
    j_floor_fraction: float = 0.1  # J_floor = (j_floor_fraction e_n)^2: no reward out of noise
    adapt_kappa: bool = True
    adapt_gamma: bool = True
    prior: bool = True
    windowed_reward: bool = True
    # `fqlsni compare`: the FL's mass re-estimated in flight (offboard.control.hover_model, the
    # agent's hover-thrust estimator). In `fqlsni fly` the agent's own hover estimate does this
    # for every controller, so the switch has no effect there.
    adapt_hover: bool = True

    def __post_init__(self) -> None:
        for name in ("window_s", "decision_s", "rate_per_s", "offset_fraction", "prior_q", "j_floor_fraction"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"fql-stiffness {name} must be a finite number > 0, got {v!r}")
        if not (0.0 <= self.eta <= 1.0 and 0.0 <= self.sigma < 1.0 and 0.0 <= self.epsilon <= 1.0):
            raise ValueError("fql-stiffness needs eta in [0, 1], sigma in [0, 1), epsilon in [0, 1]")


def triangular3(x: float) -> tuple[float, float, float]:
    """Memberships of x in Z, S, B centred at 0, 1, 2 (outer sets saturate); they sum to 1."""
    if x <= 0.0:
        return (1.0, 0.0, 0.0)
    if x >= 2.0:
        return (0.0, 0.0, 1.0)
    if x < 1.0:
        return (1.0 - x, x, 0.0)
    return (0.0, 2.0 - x, x - 1.0)


def firing(x1: float, x2: float) -> list[float]:
    """Normalised firing of the 9 rules (i = 3 * set(x1) + set(x2)); product inference."""
    a, b = triangular3(x1), triangular3(x2)
    return [p * q for p in a for q in b]


def prior_table(prior_q: float) -> list[list[float]]:
    """Initial q[rule][action]: "raise" where the offset is S/B and the variation Z/S, else "hold"."""
    q = []
    for i in range(SETS * SETS):
        offset, variation = divmod(i, SETS)
        row = [0.0, 0.0, 0.0]
        row[RAISE if offset >= 1 and variation <= 1 else HOLD] = prior_q
        q.append(row)
    return q


class StiffnessLearner:
    """The fuzzy Q-learner of one channel: two outputs (kappa rate, gamma rate), 9 rules."""

    def __init__(self, cfg: StiffnessConfig, e_n: float, seed: int = 0) -> None:
        if not (math.isfinite(e_n) and e_n > 0):
            raise ValueError(f"fql-stiffness needs e_n > 0, got {e_n!r}")
        self.cfg = cfg
        self.e_n = float(e_n)
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        cfg = self.cfg
        base = prior_table(cfg.prior_q) if cfg.prior else [[0.0, 0.0, 0.0] for _ in range(SETS * SETS)]
        self.q = {"kappa": [r[:] for r in base], "gamma": [r[:] for r in base]}
        self.rng = np.random.default_rng(self.seed)
        self._u = self.rng.random(4096).tolist()
        self._k = self.rng.integers(0, len(ACTIONS), 4096).tolist()
        self._i = 0
        self.e_bar = 0.0
        self.var = 0.0
        self._acc_e2 = 0.0
        self._n = 0
        self._j_prev = None
        self._t_since = 0.0
        self._prev = None  # (phi, chosen per output, Q per output)
        self.action = {"kappa": 0.0, "gamma": 0.0}
        self.abs_action_sum = 0.0
        self.steps = 0
        self.decisions = 0

    # ------------------------------------------------------------------ helpers
    def _draw(self) -> tuple[float, int]:
        if self._i >= len(self._u):
            self._u = self.rng.random(4096).tolist()
            self._k = self.rng.integers(0, len(ACTIONS), 4096).tolist()
            self._i = 0
        u, k = self._u[self._i], self._k[self._i]
        self._i += 1
        return u, k

    def _choose(self, table: list[list[float]], phi: list[float]) -> tuple[list[int], float, float]:
        eps = self.cfg.epsilon
        chosen, a, qv = [], 0.0, 0.0
        for i, p in enumerate(phi):
            row = table[i]
            u, k = self._draw()
            if u < eps:
                c = k
            else:
                c = HOLD  # ties go to "hold"
                for j in (0, 2):
                    if row[j] > row[c]:
                        c = j
            chosen.append(c)
            a += p * ACTIONS[c]
            qv += p * row[c]
        return chosen, a, qv

    def _learn(self, r: float, phi: list[float]) -> None:
        cfg = self.cfg
        if self._prev is None or cfg.eta == 0.0:
            return
        phi0, chosen0, q0 = self._prev
        for name, table in self.q.items():
            best = sum(p * max(row) for p, row in zip(phi, table))
            dq = r + cfg.sigma * best - q0[name]
            k = cfg.eta * dq
            for i, p in enumerate(phi0):
                if p > 0.0:
                    table[i][chosen0[name][i]] += k * p

    # ------------------------------------------------------------------ the step
    def step(self, error: float, dt_s: float) -> tuple[float, float]:
        """Update the statistics with a finite ``error``; returns the (kappa, gamma) global actions."""
        cfg = self.cfg
        lim = 1000.0 * self.e_n
        e = -lim if error < -lim else (lim if error > lim else error)
        a = dt_s / (cfg.window_s + dt_s)
        e_prev_bar = self.e_bar
        self.e_bar += a * (e - self.e_bar)
        d = e - e_prev_bar
        self.var += a * (d * d - self.var)
        self._acc_e2 += e * e
        self._n += 1
        self._t_since += dt_s
        self.steps += 1
        due = self._t_since >= cfg.decision_s - 1e-9 if cfg.windowed_reward else True
        if due:
            x1 = abs(self.e_bar) / self.e_n
            x2 = math.sqrt(self.var) / self.e_n
            phi = firing(x1, x2)
            if cfg.windowed_reward:
                j = self._acc_e2 / self._n
                floor = (cfg.j_floor_fraction * self.e_n) ** 2
                r = 0.0 if self._j_prev is None else (self._j_prev - j) / max(self._j_prev, j, floor)
                self._j_prev = j
            else:
                e0 = self._last_e if hasattr(self, "_last_e") else e
                r = 1.0 / (1.0 + abs(e)) - 1.0 / (1.0 + abs(e0))
            self._learn(r, phi)
            chosen, q_now, act = {}, {}, {}
            for name, table in self.q.items():
                chosen[name], act[name], q_now[name] = self._choose(table, phi)
            self._prev = (phi, chosen, q_now)
            self.action = act
            self._acc_e2, self._n, self._t_since = 0.0, 0, 0.0
            self.decisions += 1
        self._last_e = e
        ak = self.action["kappa"] if cfg.adapt_kappa else 0.0
        ag = self.action["gamma"] if cfg.adapt_gamma else 0.0
        self.abs_action_sum += 0.5 * (abs(ak) + abs(ag))
        return ak, ag

    @property
    def mean_abs_action(self) -> float:
        return self.abs_action_sum / self.steps if self.steps else 0.0


class StiffnessFQLController(AdaptedSNIMixin):
    """The ``fql-stiffness`` kind (module docstring)."""

    def __init__(self, gains: SNIGains, e_scale: float, cfg: StiffnessConfig = StiffnessConfig(), seed: int = 0,
                 guard: NIGuard | None = None, v_limit: float = math.inf) -> None:
        self.cfg = cfg
        self.sni = SNIController(gains, guard=guard, v_limit=v_limit)
        self.learner = StiffnessLearner(cfg, cfg.offset_fraction * e_scale, seed=seed)
        self.input_guard = InputGuard()

    def reset(self) -> None:
        self.sni.reset()
        self.learner.reset()

    def update(self, error: float, dt_s: float) -> float:
        if self.input_guard.bad(error, dt_s):
            return 0.0
        ak, ag = self.learner.step(error, dt_s)
        s = self.sni
        r = self.cfg.rate_per_s * dt_s
        if ak != 0.0 or ag != 0.0:
            s.set_gains(s.gamma * math.exp(ag * r), s.tau_s, s.kappa * math.exp(ak * r))
        return s.update(error, dt_s)

    def gains(self) -> dict[str, float]:
        g = self.sni.gains()
        g["a_kappa"] = self.learner.action["kappa"] if self.cfg.adapt_kappa else 0.0
        g["a_gamma"] = self.learner.action["gamma"] if self.cfg.adapt_gamma else 0.0
        return g

    def diagnostics(self) -> dict[str, float]:
        """For metrics.csv: guard projections and the mean |action| over the run."""
        return {"projections": self.sni.projections, "mean_abs_action": self.learner.mean_abs_action}
