"""offboard.statistics against scipy on a hand-made paired sample."""

import math

import numpy as np
import pytest
from scipy import stats

from offboard import statistics as st

# 12 paired RMSEs (controller A, fixed SNI), made up so that A is lower in 11 of 12 pairs
A = [0.061, 0.058, 0.070, 0.052, 0.066, 0.059, 0.071, 0.064, 0.055, 0.090, 0.062, 0.057]
B = [0.082, 0.079, 0.088, 0.075, 0.081, 0.084, 0.091, 0.083, 0.076, 0.085, 0.080, 0.078]


def test_mean_ci_is_the_student_t_interval():
    ci = st.mean_ci(A)
    lo, hi = stats.t.interval(0.95, len(A) - 1, loc=np.mean(A), scale=stats.sem(A))
    assert (ci.mean, ci.lo, ci.hi, ci.n) == pytest.approx((np.mean(A), lo, hi, 12))
    assert st.mean_ci([1.0, math.nan]).n == 1 and st.mean_ci([]).n == 0


def test_paired_test_is_scipys_wilcoxon_on_the_pairs():
    r = st.paired_test(A, B)
    ref = stats.wilcoxon(A, B)
    assert r.p_value == pytest.approx(ref.pvalue)
    # by hand: the one positive difference (0.005) has rank 1, so W+ = 1 and, exact for n = 12,
    # p = 2 P(W <= 1) = 2 * 2 / 2^12
    assert r.p_value == pytest.approx(4 / 4096)
    assert r.significant
    d = np.subtract(A, B)
    assert r.diff.mean == pytest.approx(d.mean())
    assert r.rel_change == pytest.approx(np.mean(A) / np.mean(B) - 1)
    assert st.paired_test(B, B).p_value == 1.0  # identical controllers
    with pytest.raises(ValueError, match="equal lengths"):
        st.paired_test(A, B[:-1])


def _rows(values, scenario, controller, channel="roll"):
    return [{"scenario": scenario, "controller": controller, "channel": channel, "seed": i, "rmse": v}
            for i, v in enumerate(values)]


def test_hit_channels_and_cells_from_metrics_rows():
    rows = _rows(B, "nominal", "sni") + _rows([1.6 * b for b in B], "fault", "sni") + _rows(A, "fault", "x")
    rows += _rows(B, "nominal", "sni", "z") + _rows([1.2 * b for b in B], "fault", "sni", "z")
    assert st.hit_channels(rows, "fault", ("roll", "z")) == {"roll": pytest.approx(1.6)}
    pr = st.paired_cell(rows, "fault", "x", "sni", "roll")
    assert pr.p_value == pytest.approx(stats.wilcoxon(A, [1.6 * b for b in B]).pvalue)


def test_windowed_rmse():
    t = np.arange(0, 4.0, 0.01)
    e = np.where(t < 2.0, 1.0, 3.0)
    c, v = st.windowed_rmse(t, e, 2.0)
    assert c.tolist() == pytest.approx([1.0, 3.0]) and v.tolist() == pytest.approx([1.0, 3.0])
