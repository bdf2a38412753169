"""Wind (NED m/s) per control step for the simulated vehicle, sampled from
``simulator.wind`` in blocks of 2 s (cheap per step). ``simulator.wind`` (and scipy) is
imported only when a wind model is asked for, so a calm simulator starts fast."""

from __future__ import annotations

import numpy as np


class StepWind:
    """``at(t_s)``: the wind velocity (NED, m/s) at a control step of ``dt_s``."""

    BLOCK_S = 2.0

    def __init__(self, model: str, seed: int, dt_s: float) -> None:
        self.model = model
        self.dt_s = dt_s
        self._zero = np.zeros(3)
        self._field = None
        if model != "none":
            from simulator.wind import DrydenConfig, GustConfig, WindConfig, WindField, wind_preset
            cfg = WindConfig(gust=GustConfig(), dryden=DrydenConfig()) if model == "both" else wind_preset(model)
            self._field = WindField(cfg, dt_s=0.01, seed=seed)
        self._t0 = -1.0
        self._block = None

    def at(self, t_s: float):
        if self._field is None:
            return self._zero
        dt = self.dt_s
        if self._block is None or not (self._t0 <= t_s < self._t0 + self.BLOCK_S - dt / 2):
            self._t0 = t_s
            ts = t_s + np.arange(int(round(self.BLOCK_S / dt))) * dt
            self._block = self._field.sample(ts)
        i = min(int(round((t_s - self._t0) / dt)), len(self._block) - 1)
        return self._block[i]
