"""Negative-imaginary checks (paper Section II.A, Definitions 1-2, Lemma 2.1) and the NI guard.

* :func:`is_sni` / :func:`is_ni` test the definitions numerically for a SISO rational
  transfer function ``num/den`` (coefficients, highest power first) on a frequency grid.
* :func:`closed_loop_hurwitz` is the Routh test of the SNI loop around a double integrator.
* :class:`NIGuard` is the safe box every adaptation step is projected into, so that
  ``gamma > 0``, ``tau > 0`` and ``beta > gamma`` (N(0) < 0, eq. dc:gain2) hold at every instant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_TOL = 1e-9


@dataclass(frozen=True)
class NICheck:
    """Outcome of a check: ``ok``, the first violated condition (or ""), the worst margin."""

    ok: bool
    reason: str
    margin: float

    def __bool__(self) -> bool:
        return self.ok


def default_grid(n: int = 2000) -> np.ndarray:
    """Log-spaced frequencies 1e-4 .. 1e5 rad/s."""
    return np.logspace(-4, 5, n)


def _freq(num, den, w: np.ndarray) -> np.ndarray:
    s = 1j * w
    return np.polyval(num, s) / np.polyval(den, s)


def _trim(c) -> np.ndarray:
    c = np.atleast_1d(np.asarray(c, dtype=float))
    nz = np.flatnonzero(np.abs(c) > 0)
    return c[nz[0]:] if nz.size else np.zeros(1)


def is_sni(num, den, omega: np.ndarray | None = None) -> NICheck:
    """Definition 2 (SNI): no pole in Re s >= 0 and j(N(jw) - N(jw)*) > 0, i.e. Im N(jw) < 0, w > 0."""
    num, den = _trim(num), _trim(den)
    poles = np.roots(den)
    if poles.size and np.max(poles.real) >= -_TOL:
        return NICheck(False, f"pole at {poles[np.argmax(poles.real)]:.4g} not in Re s < 0",
                       float(-np.max(poles.real)))
    w = default_grid() if omega is None else np.asarray(omega, dtype=float)
    w = w[w > 0]
    neg_im = -_freq(num, den, w).imag  # j(N - N*) = -2 Im N
    worst = float(np.min(neg_im))
    if worst <= 0.0:
        k = int(np.argmin(neg_im))
        return NICheck(False, f"Im N(jw) = {-neg_im[k]:.3g} >= 0 at w = {w[k]:.4g} rad/s", worst)
    return NICheck(True, "", worst)


def is_ni(num, den, omega: np.ndarray | None = None) -> NICheck:
    """Definition 1 (NI) for SISO ``num/den``, conditions 1-4, checked numerically."""
    num, den = _trim(num), _trim(den)
    poles = np.roots(den)
    if poles.size and np.max(poles.real) > 1e-7:
        return NICheck(False, "pole in Re s > 0", float(-np.max(poles.real)))
    axis = poles[np.abs(poles.real) <= 1e-7] if poles.size else poles
    # condition 4: pole at the origin of order <= 2 with lim s^2 P(s) >= 0
    n0 = int(np.sum(np.abs(axis) <= 1e-6))
    if n0 > 2:
        return NICheck(False, f"pole of order {n0} at the origin (lim s^k P != 0 for k >= 3)", -1.0)
    if n0 > 0:
        den_red = den.copy()
        for _ in range(n0):
            den_red, rem = np.polydiv(den_red, [1.0, 0.0])
        # lim s^2 P(s) = num(0) / den_red(0) if n0 == 2, else 0
        lim2 = float(np.polyval(num, 0.0) / np.polyval(den_red, 0.0)) if n0 == 2 else 0.0
        if lim2 < -_TOL:
            return NICheck(False, f"lim s^2 P(s) = {lim2:.3g} < 0", lim2)
    # condition 3: simple imaginary-axis poles with j * residue >= 0
    jw_poles = [p for p in axis if p.imag > 1e-6]
    dden = np.polyder(den)
    for p in jw_poles:
        if np.sum(np.abs(poles - p) < 1e-5) > 1:
            return NICheck(False, f"repeated pole at {p:.4g}", -1.0)
        k = 1j * np.polyval(num, p) / np.polyval(dden, p)
        if abs(k.imag) > 1e-6 * max(1.0, abs(k)) or k.real < -_TOL:
            return NICheck(False, f"residue j*K = {k:.3g} at {p:.4g} not real >= 0", float(k.real))
    # condition 2: Im P(jw) <= 0 away from the poles
    w = default_grid() if omega is None else np.asarray(omega, dtype=float)
    w = w[w > 0]
    for p in jw_poles:
        w = w[np.abs(w - p.imag) > 1e-3 * max(1.0, p.imag)]
    neg_im = -_freq(num, den, w).imag
    worst = float(np.min(neg_im)) if neg_im.size else 0.0
    scale = float(np.max(np.abs(_freq(num, den, w)))) if w.size else 1.0
    if worst < -1e-9 * max(1.0, scale):
        k = int(np.argmin(neg_im))
        return NICheck(False, f"Im P(jw) = {-neg_im[k]:.3g} > 0 at w = {w[k]:.4g} rad/s", worst)
    return NICheck(True, "", worst)


def closed_loop_poly(gamma: float, tau_s: float, beta: float) -> list[float]:
    """Characteristic polynomial of 1/s^2 in positive feedback with N(s) (eq. SNIcontroller1).

    1 - P N = 0 with P = 1/s^2, N = gamma/(tau s + 1) - beta gives
    tau s^3 + s^2 + beta tau s + (beta - gamma).
    """
    return [tau_s, 1.0, beta * tau_s, beta - gamma]


def closed_loop_hurwitz(gamma: float, tau_s: float, beta: float) -> bool:
    """Routh on the cubic above: Hurwitz iff tau > 0, gamma > 0 and beta > gamma."""
    a3, a2, a1, a0 = closed_loop_poly(gamma, tau_s, beta)
    return a3 > 0 and a2 > 0 and a1 > 0 and a0 > 0 and a2 * a1 > a3 * a0


def dc_gain_condition(p0: np.ndarray, n0: np.ndarray) -> bool:
    """Lemma 2.1: lambda_max(P(0) N(0)) < 1 for finite DC gains (square matrices)."""
    lam = np.linalg.eigvals(np.atleast_2d(p0) @ np.atleast_2d(n0))
    return bool(np.max(lam.real) < 1.0)


@dataclass(frozen=True)
class NIGuard:
    """Safe box for the adapted SNI gains (projection, eq. dc:gain2 with margins).

    gamma in [gamma_min, gamma_max] with gamma_min > 0; tau in [tau_min_s, tau_max_s] with
    tau_min_s > 0; and kappa = beta - gamma in [kappa_min, kappa_max], kappa_min > 0
    (kappa_max = inf: no upper bound, the box of the gains files before the [ch.guard] table).
    A non-finite request keeps the last safe value. ``projections`` is not stored here (the guard is immutable); the
    controller counts them.
    """

    gamma_min: float
    gamma_max: float
    tau_min_s: float
    tau_max_s: float
    kappa_min: float
    kappa_max: float = math.inf

    def __post_init__(self) -> None:
        if not (self.kappa_max >= self.kappa_min):  # also rejects NaN
            raise ValueError(f"NI guard needs kappa_max >= kappa_min, got {self.kappa_max}, {self.kappa_min}")
        vals = (self.gamma_min, self.gamma_max, self.tau_min_s, self.tau_max_s, self.kappa_min)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"NI guard bounds must be finite: {vals}")
        if not (0.0 < self.gamma_min <= self.gamma_max):
            raise ValueError(f"NI guard needs 0 < gamma_min <= gamma_max, got {self.gamma_min}, {self.gamma_max}")
        if not (0.0 < self.tau_min_s <= self.tau_max_s):
            raise ValueError(f"NI guard needs 0 < tau_min_s <= tau_max_s, got {self.tau_min_s}, {self.tau_max_s}")
        if not self.kappa_min > 0.0:
            raise ValueError(f"NI guard needs kappa_min > 0, got {self.kappa_min}")

    @classmethod
    def around(cls, gamma0: float, tau0_s: float, kappa0: float, *, span: float = 2.0,
               kappa_margin: float = 0.5) -> "NIGuard":
        """Box [gamma0/span, gamma0*span] x [tau0/span, tau0*span], kappa >= kappa_margin*kappa0."""
        if not (math.isfinite(span) and span >= 1.0):
            raise ValueError(f"NI guard span must be a finite number >= 1, got {span!r}")
        return cls(gamma0 / span, gamma0 * span, tau0_s / span, tau0_s * span, kappa_margin * kappa0)

    def project(self, gamma: float, tau_s: float, kappa: float,
                last: tuple[float, float, float]) -> tuple[float, float, float]:
        """Nearest point of the box (per coordinate); non-finite entries take ``last``."""
        g = gamma if math.isfinite(gamma) else last[0]
        t = tau_s if math.isfinite(tau_s) else last[1]
        k = kappa if math.isfinite(kappa) else last[2]
        g = min(max(g, self.gamma_min), self.gamma_max)
        t = min(max(t, self.tau_min_s), self.tau_max_s)
        k = min(max(k, self.kappa_min), self.kappa_max)
        return g, t, k

    def contains(self, gamma: float, tau_s: float, beta: float) -> bool:
        """True if the gains satisfy the box (and hence tau > 0, gamma > 0, beta > gamma)."""
        k = beta - gamma
        return (self.gamma_min <= gamma <= self.gamma_max and self.tau_min_s <= tau_s <= self.tau_max_s
                and self.kappa_min * (1.0 - 1e-12) <= k <= self.kappa_max * (1.0 + 1e-12))
