"""The ``[ch.guard]`` box of gains.toml: how far any learner may move a channel's SNI gains.

Written by ``fqlsni tune`` (``tuning.tune_channel``), read by ``gains.load_gains`` into an
:class:`~offboard.control.ni_check.NIGuard`. Around the tuned gains (gamma0, tau0, kappa0):

* gamma in [0.75 gamma0, 1.5 gamma0]: 0.75 is the floor of the fuzzy-SNI schedule (fql-sni
  moves gamma by +-20 %), and a low gamma with a high kappa is the corner that loses phase
  margin first (the derivative-like gain gamma tau falls while the stiffness rises);
* tau in [tau0 / 1.05, 1.05 tau0]: no learner moves tau by more than the paper's 0.002 %;
* kappa in [0.75 kappa0, f kappa0], f the largest multiple of 0.25 in [1.25, 4] for which

  1. all 8 corners keep the sampled, lagged tuning loop stable and decaying at >= 0.1 p0, and
  2. every point of a grid over the box (corners, edges, faces and inside: gamma x tau x kappa,
     ``GRID``) keeps the phase margin of the SNI law on the sampled tuning model (the
     identified loop for x, y, h and the rates-mode channels) at or above the channel's floor

     floor = (the channel's phase-margin requirement, or its tuned margin if it has none)
             - ``PM_RELIEF_DEG`` (15 deg, the relief the tuning grants the fuzzy-SNI corners):
     30 deg for x, y, h and rates mode (required 45), 11.5-14.7 deg for roll, pitch, yaw, z
     (not tuned to a margin; tuned at 26.5-29.7 deg).

If even f = 1.25 misses the floor the box keeps f = 1.25 (what fuzzy-SNI schedules) and
records the shortfall: ``min_phase_margin_deg`` < ``phase_margin_floor_deg`` in the file.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from offboard.control.channels import ChannelSpec
from offboard.control.sni import SNIGains
from offboard.control.tuning import (CONTROL_DT_S, KAPPA_MARGIN, MARGIN_GRID, MIN_DECAY_FRACTION,
                                     closed_loop_radius, p0_of, plant_frequency_response, sni_margins)

GAMMA_MIN_FACTOR = 0.75
GAMMA_MAX_FACTOR = 1.5
TAU_FACTOR = 1.05
KAPPA_MAX_FACTORS = tuple(1.25 + 0.25 * k for k in range(12))
PM_RELIEF_DEG = 15.0
GRID = (5, 3, 9)  # points along gamma, tau (linear) and kappa (geometric), ends included


def phase_margin_floor_deg(spec: ChannelSpec, tuned_pm_deg: float) -> float:
    """The channel's floor (module docstring)."""
    base = spec.min_phase_margin_deg if spec.min_phase_margin_deg > 0 else tuned_pm_deg
    return base - PM_RELIEF_DEG


def box_points(gamma: tuple[float, float], tau_s: tuple[float, float], kappa: tuple[float, float],
               grid: tuple[int, int, int] = GRID):
    """(gamma, tau_s, kappa) on a grid over the box, its 8 corners included."""
    gs = np.linspace(gamma[0], gamma[1], grid[0])
    ts = np.linspace(tau_s[0], tau_s[1], grid[1])
    ks = np.geomspace(kappa[0], kappa[1], grid[2])
    return itertools.product(gs.tolist(), ts.tolist(), ks.tolist())


def box_min_phase_margin(gamma, tau_s, kappa, spec: ChannelSpec, dt_s: float = CONTROL_DT_S,
                         grid: tuple[int, int, int] = GRID, plant: np.ndarray | None = None
                         ) -> tuple[float, tuple[float, float, float]]:
    """Smallest phase margin of the SNI law over ``box_points`` and where it is taken."""
    p = plant_frequency_response(spec, MARGIN_GRID, dt_s) if plant is None else plant
    worst, at = math.inf, (math.nan, math.nan, math.nan)
    for g, t, k in box_points(gamma, tau_s, kappa, grid):
        pm = sni_margins(SNIGains(g, t, k), spec, dt_s, p).phase_margin_deg
        if pm < worst:
            worst, at = pm, (g, t, k)
    return worst, at


def _corners_radius(gamma, tau_s, kappa, spec: ChannelSpec, dt_s: float) -> float:
    return max(closed_loop_radius(SNIGains(g, t, k), spec, dt_s)
               for g, t, k in itertools.product(gamma, tau_s, kappa))


def guard_box(gains: SNIGains, spec: ChannelSpec, tuned_pm_deg: float, dt_s: float = CONTROL_DT_S) -> dict:
    """The [ch.guard] table: the box, its kappa factor, its worst corner radius, its phase-margin
    floor and the smallest margin over the grid (module docstring)."""
    p0 = p0_of(spec, dt_s)
    plant = plant_frequency_response(spec, MARGIN_GRID, dt_s)
    floor = phase_margin_floor_deg(spec, tuned_pm_deg)
    gamma = (GAMMA_MIN_FACTOR * gains.gamma, GAMMA_MAX_FACTOR * gains.gamma)
    tau = (gains.tau_s / TAU_FACTOR, gains.tau_s * TAU_FACTOR)
    chosen = None
    for f in KAPPA_MAX_FACTORS:
        kappa = (KAPPA_MARGIN * gains.kappa, f * gains.kappa)
        radius = _corners_radius(gamma, tau, kappa, spec, dt_s)
        pm, _ = box_min_phase_margin(gamma, tau, kappa, spec, dt_s, plant=plant)
        if chosen is not None and (radius >= 1.0 or -math.log(radius) / dt_s < MIN_DECAY_FRACTION * p0
                                   or pm < floor):
            break
        if chosen is None and radius >= 1.0:
            raise ValueError(f"{spec.name}: the guard box around {gains} is unstable at a corner")
        chosen = (f, radius, pm)  # f = 1.25 is kept even below the floor (recorded below)
    f, radius, pm = chosen
    return {"gamma_min": gamma[0], "gamma_max": gamma[1], "tau_min_s": tau[0], "tau_max_s": tau[1],
            "kappa_min": KAPPA_MARGIN * gains.kappa, "kappa_max": f * gains.kappa,
            "kappa_max_factor": f, "worst_corner_radius": radius,
            "phase_margin_floor_deg": floor, "min_phase_margin_deg": pm}
