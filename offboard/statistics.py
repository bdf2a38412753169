"""Paired statistics of ``fqlsni compare``: mean and 95 % CI per cell, paired differences
against the fixed SNI, the Wilcoxon signed-rank test, hit channels, windowed RMSE.

Design: every controller flies the same seeds, and a seed fixes the wind (and nothing else
that differs between controllers), so run i of controller A and run i of the fixed SNI see
the same disturbance: a paired sample. For each adaptive controller and cell we report the
mean paired difference d_i = x_i(A) - x_i(SNI) with its 95 % t interval and the two-sided
**Wilcoxon signed-rank** p-value (``scipy.stats.wilcoxon``, exact for n <= 50 without ties).
Why Wilcoxon and not the paired t-test: RMSE differences are bounded below, often skewed
and, in the scenarios without wind, nearly deterministic with a few outlying seeds; the
signed-rank test needs no normality, only symmetry of the differences about their median.
Its smallest two-sided p-value with n = 20 pairs is 2 / 2^20 = 1.9e-6, so p < 0.01 is
reachable; with n <= 7 it is not (2 / 2^7 = 0.016). All-zero differences (two controllers
identical) give p = 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

ALPHA = 0.01  # cells are marked where the paired p-value is below this
HIT_FACTOR = 1.5  # a channel is "hit" when the fixed SNI's RMSE is >= 1.5 x its nominal RMSE


@dataclass(frozen=True)
class MeanCI:
    """Mean of the finite values with a two-sided 95 % Student-t confidence interval."""

    mean: float
    lo: float
    hi: float
    n: int

    @property
    def half_width(self) -> float:
        return 0.5 * (self.hi - self.lo)

    def text(self, digits: int = 3) -> str:
        if self.n == 0:
            return "n/a"
        if self.n == 1 or self.half_width == 0.0:
            return f"{self.mean:.{digits}g}"
        return f"{self.mean:.{digits}g} ± {self.half_width:.2g}"


def mean_ci(values, level: float = 0.95) -> MeanCI:
    """Mean and t-interval; a sample of one (or a constant one) has a zero-width interval."""
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return MeanCI(math.nan, math.nan, math.nan, 0)
    m = float(a.mean())
    if a.size < 2:
        return MeanCI(m, m, m, 1)
    sem = float(a.std(ddof=1)) / math.sqrt(a.size)
    h = float(stats.t.ppf(0.5 + level / 2.0, a.size - 1)) * sem
    return MeanCI(m, m - h, m + h, int(a.size))


@dataclass(frozen=True)
class PairedResult:
    """Controller A against the reference B on paired samples: d = A - B."""

    diff: MeanCI  # of d (absolute, in the metric's unit)
    rel_change: float  # mean(A) / mean(B) - 1
    p_value: float  # two-sided Wilcoxon signed-rank
    n: int

    @property
    def significant(self) -> bool:
        return self.p_value < ALPHA


def paired_test(a, b) -> PairedResult:
    """Wilcoxon signed-rank of the pairs (a_i, b_i) where both are finite."""
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"paired samples need equal lengths, got {x.size} and {y.size}")
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    d = x - y
    rel = float(x.mean() / y.mean() - 1.0) if x.size and y.mean() != 0 else math.nan
    if d.size == 0:
        return PairedResult(mean_ci(d), rel, math.nan, 0)
    if np.all(d == 0):
        p = 1.0
    else:
        p = float(stats.wilcoxon(x, y, zero_method="wilcox", alternative="two-sided").pvalue)
    return PairedResult(mean_ci(d), rel, p, int(d.size))


def by_seed(rows: list[dict], scenario: str, controller: str, channel: str, metric: str = "rmse") -> dict:
    """{seed: value} of the metrics rows of one cell."""
    return {r["seed"]: float(r[metric]) for r in rows
            if r["scenario"] == scenario and r["controller"] == controller and r["channel"] == channel}


def paired_cell(rows: list[dict], scenario: str, controller: str, reference: str, channel: str,
                metric: str = "rmse") -> PairedResult:
    a, b = by_seed(rows, scenario, controller, channel, metric), by_seed(rows, scenario, reference, channel, metric)
    seeds = sorted(set(a) & set(b))
    return paired_test([a[s] for s in seeds], [b[s] for s in seeds])


def hit_channels(rows: list[dict], scenario: str, channels, nominal: str = "nominal",
                 reference: str = "sni") -> dict[str, float]:
    """{channel: ratio} of the fixed SNI's mean RMSE on ``scenario`` to its mean on ``nominal``
    (same seeds) for the channels where the ratio is >= HIT_FACTOR."""
    out = {}
    for ch in channels:
        s, n = by_seed(rows, scenario, reference, ch), by_seed(rows, nominal, reference, ch)
        seeds = sorted(set(s) & set(n))
        if not seeds:
            continue
        ratio = float(np.mean([s[k] for k in seeds]) / np.mean([n[k] for k in seeds]))
        if ratio >= HIT_FACTOR:
            out[ch] = ratio
    return out


def windowed_rmse(t_s: np.ndarray, error: np.ndarray, window_s: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """RMSE of ``error`` in consecutive windows of ``window_s``: (window centres s, RMSE)."""
    t, e = np.asarray(t_s, dtype=float), np.asarray(error, dtype=float)
    if t.size == 0:
        return np.zeros(0), np.zeros(0)
    edges = np.arange(t[0], t[-1] + 1e-9, window_s)
    centres, vals = [], []
    for lo in edges:
        sel = (t >= lo - 1e-9) & (t < lo + window_s - 1e-9)
        if np.any(sel):
            centres.append(lo + 0.5 * window_s)
            vals.append(float(np.sqrt(np.mean(e[sel] ** 2))))
    return np.asarray(centres), np.asarray(vals)
